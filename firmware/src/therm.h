/* Device-side thermal bound (portable C11, integer arithmetic only, no AVR headers).
 *
 * Per channel, `rise` is an upper bound of (T_TCA - THERM_T_AMB_MAX_C) in K * 2^16.
 * One step of THERM_STEP_MS with the on-fraction f = ocr / PWM_TOP is the exact
 * solution of the first-order model with the worst-case parameters of config.h:
 *
 *   ss    = f * V_max^2 / (R_min * lambda_min)          steady-state rise
 *   rise' = ss + (rise - ss) * a,  a = exp(-h lambda_min / C)
 *   C     = C_min if rise < ss (heating), C_max otherwise (cooling)
 *
 * Why it bounds every plausible TCA: at a temperature x >= T_amb_max the true rate
 * (P - lambda (x - T_amb)) / C is at most N / C with N = P_max - lambda_min (x -
 * T_amb_max); N / C <= N / C_min when N >= 0 and <= N / C_max when N < 0. The bound's
 * rate is exactly that maximum, so a TCA that starts at or below the bound stays at or
 * below it (comparison principle). The integer coefficients are rounded so that the
 * rounding errs on the hot side: 1 - a is over-estimated for heating (by x >= 1 - e^-x)
 * and under-estimated for cooling (by x - x^2/2 <= 1 - e^-x), each step's increment is
 * rounded up and each decrement rounded down, and ss is rounded up.
 */
#ifndef TCAWRIST_THERM_H
#define TCAWRIST_THERM_H

#include <stdint.h>

#include "config.h"

#define THERM_Q 16u /* fractional bits of rise */
#define THERM_ONE_K (1ul << THERM_Q)

/* full-on power of one TCA in uW, rounded up */
#define THERM_P_FULL_UW \
    ((uint64_t)(THERM_V_MAX_MV) * (THERM_V_MAX_MV) * 1000u / (THERM_R_MIN_MOHM) + 1u)
/* steady-state rise per PWM count (f = 1 / PWM_TOP), K * 2^16, rounded up */
#define THERM_SS_PER_COUNT \
    ((THERM_P_FULL_UW * THERM_ONE_K + (uint64_t)(THERM_LAMBDA_MIN_UW_PER_K) * (PWM_TOP) - 1u) / \
     ((uint64_t)(THERM_LAMBDA_MIN_UW_PER_K) * (PWM_TOP)))
/* x = h lambda / C as a Q24 fraction:  h[ms] lambda[uW/K] / (C[mJ/K] * 1e6) */
#define THERM_X_NUM ((uint64_t)(THERM_STEP_MS) * (THERM_LAMBDA_MIN_UW_PER_K) << 24)
#define THERM_X_DEN(cmj) ((uint64_t)(cmj) * 1000000u)
/* heating: 1 - a <= x, rounded up */
#define THERM_B_HEAT \
    ((THERM_X_NUM + THERM_X_DEN(THERM_C_MIN_MJ_PER_K) - 1u) / \
     THERM_X_DEN(THERM_C_MIN_MJ_PER_K))
/* cooling: 1 - a >= x - x^2/2, floor(x) minus ceil(x^2/2) (x^2/2 < 1 LSB for small x) */
#define THERM_B_COOL_X (THERM_X_NUM / THERM_X_DEN(THERM_C_MAX_MJ_PER_K))
#define THERM_B_COOL (THERM_B_COOL_X - ((THERM_B_COOL_X + 1u) * (THERM_B_COOL_X + 1u) / 2u >> 24) - 1u)

#define THERM_CUT_C ((THERM_T_MAX_C) - (THERM_MARGIN_K))
#define THERM_CUT ((uint32_t)((THERM_CUT_C) - (THERM_T_AMB_MAX_C)) << THERM_Q)
#define THERM_REARM ((uint32_t)((THERM_CUT_C) - (THERM_HYST_K) - (THERM_T_AMB_MAX_C)) << THERM_Q)
#define THERM_BOOT_RISE \
    ((THERM_BOOT_C) > (THERM_T_AMB_MAX_C) ? (uint32_t)((THERM_BOOT_C) - (THERM_T_AMB_MAX_C)) << THERM_Q \
                                          : 0u)
/* largest increase of the bound in one step (heating from 0 at full on) */
#define THERM_MAX_STEP_RISE \
    (((uint64_t)(THERM_SS_PER_COUNT) * (PWM_TOP) * THERM_B_HEAT >> 24) + 1u)

#define THERM_CHANNELS 16u

_Static_assert(THERM_LAMBDA_MIN_UW_PER_K > 0 && THERM_C_MIN_MJ_PER_K > 0 && THERM_R_MIN_MOHM > 0,
               "thermal worst-case parameters must be positive");
_Static_assert(THERM_C_MIN_MJ_PER_K <= THERM_C_MAX_MJ_PER_K, "THERM_C_MIN must not exceed THERM_C_MAX");
_Static_assert(THERM_T_AMB_MAX_C + THERM_HYST_K < THERM_CUT_C,
               "the re-arm level T_MAX - MARGIN - HYST must lie above the highest ambient");
_Static_assert(THERM_CUT_C < THERM_T_MAX_C, "THERM_MARGIN_K must be > 0");
_Static_assert((uint64_t)THERM_SS_PER_COUNT * PWM_TOP < (1ull << 31),
               "steady-state rise at full on overflows the Q16 bound (rise > 32767 K)");
_Static_assert(THERM_B_HEAT < (1ul << 23) && THERM_B_COOL_X < (1ul << 23),
               "THERM_STEP_MS is too long for the thermal time constant");
_Static_assert(THERM_B_COOL >= 1, "cooling coefficient rounds to zero: raise THERM_STEP_MS");
_Static_assert(THERM_MAX_STEP_RISE < ((uint32_t)THERM_MARGIN_K << THERM_Q),
               "one step can heat past THERM_MARGIN_K: shorten THERM_STEP_MS");
_Static_assert(THERM_BOOT_RISE < THERM_CUT, "THERM_BOOT_C must lie below the cut level");

typedef struct {
    uint32_t rise[THERM_CHANNELS]; /* bound - T_amb_max, K * 2^16 */
    uint16_t held;                 /* channels cut: held at zero until rise < THERM_REARM */
} therm_t;

_Static_assert(THERM_CHANNELS <= 16, "therm_t.held is a 16-bit mask");

/* All channels at `rise0` (K * 2^16 above T_amb_max), none held. */
void therm_init(therm_t *t, uint32_t rise0);
/* Steady-state rise for `ocr` PWM counts out of PWM_TOP (rounded up). */
uint32_t therm_ss(uint16_t ocr);
/* One THERM_STEP_MS step of one channel at `ocr` counts. */
uint32_t therm_advance(uint32_t rise, uint16_t ocr);
/* One step of channels 0..n-1, each at the highest on-count it had during the step.
 * Updates `held`; returns the channels cut by this step (newly held). */
uint16_t therm_step(therm_t *t, const uint16_t *ocr_peak, uint8_t n);
/* Bound of channel ch in 1/10 C (for tests and diagnostics). */
int32_t therm_deci_c(const therm_t *t, uint8_t ch);

#endif
