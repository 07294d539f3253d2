#include "therm.h"

#include <string.h>

void therm_init(therm_t *t, uint32_t rise0)
{
    memset(t, 0, sizeof *t);
    for (uint8_t i = 0; i < THERM_CHANNELS; i++)
        t->rise[i] = rise0;
}

uint32_t therm_ss(uint16_t ocr)
{
    if (ocr > PWM_TOP)
        ocr = PWM_TOP;
    return (uint32_t)ocr * (uint32_t)THERM_SS_PER_COUNT;
}

uint32_t therm_advance(uint32_t rise, uint16_t ocr)
{
    uint32_t ss = therm_ss(ocr);
    if (rise < ss) { /* heating with C_min, increment rounded up, never past ss */
        uint64_t p = (uint64_t)(ss - rise) * (uint32_t)THERM_B_HEAT;
        uint32_t inc = (uint32_t)((p + ((1ul << 24) - 1u)) >> 24);
        rise += inc;
        return rise > ss ? ss : rise;
    }
    /* cooling (or at steady state) with C_max, decrement rounded down */
    uint64_t p = (uint64_t)(rise - ss) * (uint32_t)THERM_B_COOL;
    return rise - (uint32_t)(p >> 24);
}

uint16_t therm_step(therm_t *t, const uint16_t *ocr_peak, uint8_t n)
{
    uint16_t cut = 0;
    if (n > THERM_CHANNELS)
        n = THERM_CHANNELS;
    for (uint8_t i = 0; i < n; i++) {
        uint16_t bit = (uint16_t)(1u << i);
        t->rise[i] = therm_advance(t->rise[i], ocr_peak[i]);
        if (t->rise[i] >= THERM_CUT) {
            if (!(t->held & bit))
                cut |= bit;
            t->held |= bit;
        } else if ((t->held & bit) && t->rise[i] < THERM_REARM) {
            t->held &= (uint16_t)~bit;
        }
    }
    return cut;
}

int32_t therm_deci_c(const therm_t *t, uint8_t ch)
{
    uint32_t r = ch < THERM_CHANNELS ? t->rise[ch] : 0;
    return (int32_t)(THERM_T_AMB_MAX_C * 10u) + (int32_t)(((uint64_t)r * 10u) >> THERM_Q);
}
