/* tcawrist firmware for the Arduino Mega2560 (ATmega2560 @ 16 MHz), avr-libc only.
 *
 * USART0  host link, COBS-framed protocol (docs/protocol.md), HOST_BAUD 8N1
 * USART1  Wheeltec N100 IMU, FDILink frames, IMU_BAUD 8N1 (RX1 = D19)
 * USART2/3  the IMUs of an arm's modules 2 and 3 (RX2 = D17, RX3 = D15), read and
 *         forwarded in IMU_TELEMETRY when CONFIGURE asks for n_imus = 2 or 3
 * Timer0  1 ms tick
 * Timer1/3/4/5  phase-correct PWM on OCnA/B/C = 12 channels:
 *   ch 0..2  OC4A/B/C  PH3/PH4/PH5  D6/D7/D8     (TCA 1, 2, 3 by default)
 *   ch 3..5  OC3A/B/C  PE3/PE4/PE5  D5/D2/D3
 *   ch 6..8  OC5A/B/C  PL3/PL4/PL5  D46/D45/D44
 *   ch 9,10  OC1A/B    PB5/PB6      D11/D12
 *   ch 11    OC1C      PB7          D13: disabled unless PB7_CHANNEL_ENABLE (the
 *            stk500v2 bootloader drives PB7 as its LED after every reset)
 *
 * Fans: CONFIGURE switches channels (FAN_ALLOWED_MASK: 3, 4, 5, 9, 10) to fan outputs,
 * their timer to 25 kHz; SET_FANS sets their duty (pin on-fraction = 1 - duty, through
 * an open-drain buffer: pin low = fan at full speed); tach on PK0..PK4, sampled every 1 ms.
 *
 * Safety: outputs are zero at boot, on STOP, on HELLO, on any rejected host frame
 * or RX overflow, and when the command watchdog (CMD_TIMEOUT_MS) expires (zero for a
 * fan channel: pin low, the fan at full speed, cooling); every
 * duty is clamped to its channel cap (<= HARD_DUTY_CAP); a channel whose worst-case
 * thermal bound (therm.h) reaches THERM_T_MAX_C - THERM_MARGIN_K is cut; the hardware
 * watchdog (120 ms) is fed only when the 1 ms tick has advanced and the command
 * watchdog has been checked, so a stalled main loop or a stopped tick resets the MCU.
 */
#include "config.h"

#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/wdt.h>
#include <stddef.h>
#include <string.h>
#include <util/atomic.h>

#include "crc.h"
#include "n100.h"
#include "proto.h"
#include "therm.h"

/* ---- baud-rate arithmetic, checked at compile time ---------------------- */

#define UBRR_U2X(baud) (((F_CPU) + 4UL * (baud)) / (8UL * (baud)) - 1UL)
#define BAUD_ACTUAL(baud) ((F_CPU) / (8UL * (UBRR_U2X(baud) + 1UL)))
#define BAUD_ERR_PERMILLE(baud) \
    ((BAUD_ACTUAL(baud) > (baud) ? BAUD_ACTUAL(baud) - (baud) \
                                 : (baud) - BAUD_ACTUAL(baud)) * 1000UL / (baud))

#if BAUD_ERR_PERMILLE(HOST_BAUD) > MAX_BAUD_ERROR_PERMILLE
#error "HOST_BAUD cannot be generated accurately from F_CPU"
#endif
#if BAUD_ERR_PERMILLE(IMU_BAUD) > MAX_BAUD_ERROR_PERMILLE
#error "IMU_BAUD cannot be generated accurately from F_CPU (921600/460800 are +8.5 % at 16 MHz)"
#endif
#if N_CHANNELS > PROTO_MAX_CHANNELS
#error "N_CHANNELS exceeds the protocol limit"
#endif
_Static_assert(N_CHANNELS == 12, "the pin map below has exactly 12 channels");
_Static_assert(N_CHANNELS <= THERM_CHANNELS, "more channels than the thermal bound tracks");
_Static_assert(HARD_DUTY_CAP <= 0xFFFFu, "HARD_DUTY_CAP is a 16-bit duty");
_Static_assert(PWM_TOP >= 100u && PWM_TOP <= 0xFFFFu, "PWM_TOP out of range");
_Static_assert((uint64_t)0xFFFFu * PWM_TOP + 32767u <= 0xFFFFFFFFu, "apply(): duty * PWM_TOP overflows");
_Static_assert(CMD_TIMEOUT_MS <= 0xFFFFu && TELEMETRY_PERIOD_MS <= 0xFFFFu,
               "HELLO_REPLY carries these as u16");
_Static_assert(THERM_STEP_MS >= 1u && THERM_STEP_MS < CMD_TIMEOUT_MS, "THERM_STEP_MS out of range");
/* channels with a tachometer input (PK0..PK4): the only ones that may be fans */
#define TACH_CAPABLE_MASK 0x0638u
_Static_assert((FAN_ALLOWED_MASK & ~TACH_CAPABLE_MASK) == 0u,
               "FAN_ALLOWED_MASK: fans only on channels 3, 4, 5, 9, 10 (tach on PK0..PK4)");
_Static_assert(FAN_PWM_TOP >= 100u && FAN_PWM_TOP <= 0xFFFFu, "FAN_PWM_TOP out of range");
_Static_assert(TACH_WINDOW_MS >= 100u && TACH_WINDOW_MS <= 5000u, "TACH_WINDOW_MS out of range");

/* Compiler barrier: the AVR has no memory reordering, but the compiler may move
 * non-volatile buffer accesses across the volatile head/tail accesses. */
#define BARRIER() __asm__ __volatile__("" ::: "memory")

#define LATCHED_FAULTS (0xFFFFu & ~FAULT_IMU_STALE)

/* ---- reset cause, captured before anything else runs -------------------- */

uint8_t mcusr_mirror __attribute__((section(".noinit")));
void early_init(void) __attribute__((naked, used, section(".init3")));
void early_init(void)
{
    mcusr_mirror = MCUSR;
    MCUSR = 0;
    wdt_disable(); /* a watchdog reset leaves the WDT running */
}

/* ---- ring buffers -------------------------------------------------------
 * Single producer, single consumer; one side is an ISR. The producer writes the
 * data byte, then (after a barrier) publishes `head`; the consumer reads `head`,
 * then (after a barrier) the data, then (after a barrier) releases `tail`. uint8_t
 * head/tail are read and written in one instruction, so no ATOMIC_BLOCK is needed
 * for them. */

#define RING_SIZE 256u
typedef struct {
    volatile uint8_t head, tail; /* 256-entry buffers: uint8_t wraps for free */
    uint8_t data[RING_SIZE];
} ring_t;
_Static_assert(RING_SIZE == 256u && sizeof(((ring_t *)0)->data) == 256u,
               "ring indices are uint8_t and wrap at 256");
_Static_assert(PROTO_MAX_FRAME <= RING_SIZE - 1u, "a whole frame must fit in the TX ring");
_Static_assert(PROTO_MAX_FRAME <= 255u, "tx_frame() takes the frame length as uint8_t");

static ring_t rx0, tx0, rx1, rx2, rx3;
static volatile uint8_t rx_overflow;
static volatile uint32_t ms_ticks;
static volatile uint16_t tach_count[5]; /* falling tach edges in the window, per PK bit */
static volatile uint8_t tach_mask;      /* PK bits of the configured fans */
static uint8_t tach_prev;               /* their level at the previous tick */

/* 1 ms tick; it also samples the fans' tachometer inputs (PK0..PK4) and counts falling
 * edges: up to 500 pulses/s, 15000 rpm at 2 pulses per revolution. */
ISR(TIMER0_COMPA_vect)
{
    ms_ticks++;
    uint8_t now = (uint8_t)(PINK & tach_mask);
    uint8_t fell = (uint8_t)(tach_prev & (uint8_t)~now);
    tach_prev = now;
    for (uint8_t b = 0; fell; b++, fell >>= 1)
        if ((fell & 1u) && tach_count[b] != 0xFFFFu)
            tach_count[b]++;
}

ISR(USART0_RX_vect)
{
    uint8_t st = UCSR0A, b = UDR0;
    uint8_t next = (uint8_t)(rx0.head + 1);
    if ((st & _BV(DOR0)) || next == rx0.tail) {
        rx_overflow = 1;
        if (next == rx0.tail)
            return;
    }
    rx0.data[rx0.head] = b;
    BARRIER();
    rx0.head = next;
}

/* IMU bytes into their ring; a full ring drops them (the FDILink CRCs reject the
 * broken frame) */
static inline void imu_rx(ring_t *r, uint8_t b)
{
    uint8_t next = (uint8_t)(r->head + 1);
    if (next == r->tail)
        return;
    r->data[r->head] = b;
    BARRIER();
    r->head = next;
}

ISR(USART1_RX_vect)
{
    imu_rx(&rx1, UDR1);
}

ISR(USART2_RX_vect)
{
    imu_rx(&rx2, UDR2);
}

ISR(USART3_RX_vect)
{
    imu_rx(&rx3, UDR3);
}

ISR(USART0_UDRE_vect)
{
    if (tx0.tail == tx0.head) {
        UCSR0B &= (uint8_t)~_BV(UDRIE0);
        return;
    }
    BARRIER();
    UDR0 = tx0.data[tx0.tail];
    BARRIER();
    tx0.tail++;
}

static uint32_t millis(void)
{
    uint32_t t;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { t = ms_ticks; }
    return t;
}

/* Queue a whole frame or nothing (a dropped telemetry frame is harmless). */
static uint8_t tx_frame(const uint8_t *p, uint8_t n)
{
    uint8_t head = tx0.head;
    uint8_t used = (uint8_t)(head - tx0.tail);
    if ((uint16_t)used + n > RING_SIZE - 1u)
        return 0;
    for (uint8_t i = 0; i < n; i++)
        tx0.data[(uint8_t)(head + i)] = p[i];
    BARRIER(); /* the bytes are in the buffer before the ISR can see the new head */
    tx0.head = (uint8_t)(head + n);
    /* UCSR0B is outside the sbi/cbi range: |= is a load-modify-store that the UDRE
     * ISR (which clears UDRIE0) must not interrupt */
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { UCSR0B |= _BV(UDRIE0); }
    return 1;
}

/* Take one byte from an ISR-filled ring; returns 0 if it is empty. */
static uint8_t ring_get(ring_t *r, uint8_t *b)
{
    uint8_t tail = r->tail;
    if (tail == r->head)
        return 0;
    BARRIER(); /* read the data only after seeing the head that published it */
    *b = r->data[tail];
    BARRIER(); /* and before handing the slot back to the ISR */
    r->tail = (uint8_t)(tail + 1u);
    return 1;
}

/* ---- PWM outputs --------------------------------------------------------
 * Default channel map: no pin that the stk500v2 bootloader or any boot-time code
 * drives (docs/hardware.md, "Pins to avoid"). PB7 (OC1C, D13, the LED) is channel 11
 * and disabled unless PB7_CHANNEL_ENABLE. */

static volatile uint16_t *const OCR[N_CHANNELS] = {
    &OCR4A, &OCR4B, &OCR4C, /* ch 0..2  D6 D7 D8 */
    &OCR3A, &OCR3B, &OCR3C, /* ch 3..5  D5 D2 D3 */
    &OCR5A, &OCR5B, &OCR5C, /* ch 6..8  D46 D45 D44 */
    &OCR1A, &OCR1B,         /* ch 9, 10 D11 D12 */
    &OCR1C,                 /* ch 11    D13 (PB7) */
};
#define PB7_CHANNEL 11u

/* the four 16-bit timers, channel group g = channels 3g .. 3g+2 */
typedef struct {
    volatile uint8_t *tccra, *tccrb;
    volatile uint16_t *icr, *tcnt;
} pwm_timer_t;
static const pwm_timer_t TIMERS[4] = {
    {&TCCR4A, &TCCR4B, &ICR4, &TCNT4}, /* ch 0..2 */
    {&TCCR3A, &TCCR3B, &ICR3, &TCNT3}, /* ch 3..5 */
    {&TCCR5A, &TCCR5B, &ICR5, &TCNT5}, /* ch 6..8 */
    {&TCCR1A, &TCCR1B, &ICR1, &TCNT1}, /* ch 9..11 */
};
/* the same bit positions in every timer: COMnA1/B1/C1, WGMn1 (A), WGMn3, CSn0, CSn1 (B) */
#define COMS_ALL (_BV(COM1A1) | _BV(COM1B1) | _BV(COM1C1))
#define WGM_A _BV(WGM11)
#define WGM_B _BV(WGM13) /* mode 10: phase-correct PWM, TOP = ICRn */
#define CLK_HEATER _BV(CS11) /* clk/8: 1 kHz at PWM_TOP 1000 */
#define CLK_FAN _BV(CS10)    /* clk/1: 25 kHz at FAN_PWM_TOP 320 */
/* PK bit of each fan-capable channel's tachometer input (0xFF: none) */
static const uint8_t TACH_BIT[N_CHANNELS] = {0xFF, 0xFF, 0xFF, 0, 1, 2,
                                             0xFF, 0xFF, 0xFF, 3, 4, 0xFF};
#define FAN_FULL 0xFFFFu

static uint16_t duty[N_CHANNELS]; /* applied heater duty (after capping), 0..65535 */
static uint16_t ocr_now[N_CHANNELS], ocr_peak[N_CHANNELS]; /* heater on-counts (therm) */
static uint16_t cap[N_CHANNELS];
static uint16_t fan_mask;                /* channels driving fans (CONFIGURE) */
static uint16_t fan_off_mask;            /* heater channels sharing a fan's timer: held off */
static uint16_t fan_duty[N_CHANNELS];    /* applied fan duty, 65535 = full speed */
static uint16_t tach_rpm[5];
static uint32_t tach_last_ms;
static uint16_t faults;
static uint8_t armed;
static uint32_t last_cmd_ms;
static therm_t therm;

static uint16_t hard_cap(uint8_t ch)
{
    if (ch == PB7_CHANNEL && !PB7_CHANNEL_ENABLE)
        return 0;
    return HARD_DUTY_CAP;
}

/* the cap of a heater channel: 0 for a fan channel and for the other channels of its
 * timer (they run at the fans' 25 kHz and are not heaters while it does) */
static uint16_t heater_cap(uint8_t ch)
{
    return ((fan_mask | fan_off_mask) >> ch) & 1u ? 0u : cap[ch];
}

/* fan duty d (65535 = full speed) -> pin on-fraction 1 - d (open-drain buffer) */
static void apply_fan(uint8_t ch, uint16_t d)
{
    fan_duty[ch] = d;
    duty[ch] = 0;
    ocr_now[ch] = 0; /* not a TCA: the thermal bound cools */
    *OCR[ch] = (uint16_t)(((uint32_t)(FAN_FULL - d) * FAN_PWM_TOP + 32767UL) / 65535UL);
}

static void apply(uint8_t ch, uint16_t d)
{
    if ((fan_mask >> ch) & 1u) { /* a fan channel is never a heater */
        apply_fan(ch, FAN_FULL);
        return;
    }
    if (therm.held & (1u << ch)) { /* thermally cut: zero until the bound has cooled */
        if (d)
            faults |= FAULT_THERMAL_LIMIT;
        d = 0;
    }
    duty[ch] = d;
    /* phase-correct PWM: OCR = 0 is constantly low, OCR = TOP constantly high */
    uint16_t ocr = (uint16_t)(((uint32_t)d * PWM_TOP + 32767UL) / 65535UL);
    ocr_now[ch] = ocr;
    if (ocr > ocr_peak[ch])
        ocr_peak[ch] = ocr; /* the thermal step uses the highest on-time it saw */
    *OCR[ch] = ocr;
}

/* heaters off, fans at full speed (every fan pin low) */
static void outputs_zero(void)
{
    for (uint8_t i = 0; i < N_CHANNELS; i++)
        apply(i, 0); /* a fan channel: full speed */
    armed = 0;
}

static uint8_t group_coms(uint8_t g)
{
    /* OC1C stays a plain output (driven low) unless the PB7 channel is enabled */
    return (g == 3 && !PB7_CHANNEL_ENABLE) ? (uint8_t)(COMS_ALL & ~_BV(COM1C1)) : COMS_ALL;
}

/* Switch timer group g between heater PWM (1 kHz) and fan PWM (25 kHz). The outputs are
 * disconnected while the timer is reprogrammed: the pins follow their PORT bit, low. */
static void timer_mode(uint8_t g, uint8_t fan)
{
    const pwm_timer_t *t = &TIMERS[g];
    *t->tccra = WGM_A;
    *t->tccrb = 0;
    *t->tcnt = 0;
    *t->icr = fan ? FAN_PWM_TOP : PWM_TOP;
    for (uint8_t k = 0; k < 3; k++)
        *OCR[3 * g + k] = 0;
    *t->tccrb = (uint8_t)(WGM_B | (fan ? CLK_FAN : CLK_HEATER));
    *t->tccra = (uint8_t)(WGM_A | group_coms(g));
}

static void pwm_init(void)
{
    /* pins low and outputs before the timers drive them */
    PORTB &= (uint8_t)~(_BV(PB5) | _BV(PB6) | _BV(PB7));
    PORTE &= (uint8_t)~(_BV(PE3) | _BV(PE4) | _BV(PE5));
    PORTH &= (uint8_t)~(_BV(PH3) | _BV(PH4) | _BV(PH5));
    PORTL &= (uint8_t)~(_BV(PL3) | _BV(PL4) | _BV(PL5));
    for (uint8_t i = 0; i < N_CHANNELS; i++)
        *OCR[i] = 0;
    const uint8_t coms = _BV(COM1A1) | _BV(COM1B1) | _BV(COM1C1) | _BV(WGM11);
    const uint8_t clk = _BV(WGM13) | _BV(CS11); /* mode 10, clk/8 */
    ICR1 = PWM_TOP;
    ICR3 = PWM_TOP;
    ICR4 = PWM_TOP;
    ICR5 = PWM_TOP;
    /* OC1C stays a plain output (driven low) unless the PB7 channel is enabled */
    TCCR1A = PB7_CHANNEL_ENABLE ? coms : (uint8_t)(coms & ~_BV(COM1C1));
    TCCR3A = coms;
    TCCR4A = coms;
    TCCR5A = coms;
    TCCR1B = clk;
    TCCR3B = clk;
    TCCR4B = clk;
    TCCR5B = clk;
    DDRB |= _BV(PB5) | _BV(PB6) | _BV(PB7);
    DDRE |= _BV(PE3) | _BV(PE4) | _BV(PE5);
    DDRH |= _BV(PH3) | _BV(PH4) | _BV(PH5);
    DDRL |= _BV(PL3) | _BV(PL4) | _BV(PL5);
}

/* ---- thermal bound, kept across resets that keep the SRAM --------------------- */

#define THERM_KEEP_MAGIC 0x7CA1u
typedef struct {
    uint16_t magic;
    uint16_t held;
    uint32_t rise[N_CHANNELS];
    uint16_t crc;
} therm_keep_t;
therm_keep_t therm_keep __attribute__((section(".noinit")));
static uint32_t therm_last_ms;

static void therm_save(void)
{
    therm_keep.magic = THERM_KEEP_MAGIC;
    therm_keep.held = therm.held;
    memcpy(therm_keep.rise, therm.rise, sizeof therm_keep.rise);
    therm_keep.crc = crc16_ccitt_false((const uint8_t *)&therm_keep, offsetof(therm_keep_t, crc));
}

static void therm_restore(void)
{
    therm_init(&therm, THERM_BOOT_RISE);
    if (therm_keep.magic == THERM_KEEP_MAGIC &&
        therm_keep.crc == crc16_ccitt_false((const uint8_t *)&therm_keep,
                                            offsetof(therm_keep_t, crc))) {
        memcpy(therm.rise, therm_keep.rise, sizeof therm_keep.rise);
        therm.held = therm_keep.held;
        if (therm.held)
            faults |= FAULT_THERMAL_LIMIT;
    }
    therm_save();
}

/* Advance the bounds by every whole step since the last call; cut channels whose
 * bound reached the limit. */
static void therm_run(uint32_t now)
{
    while ((uint32_t)(now - therm_last_ms) >= THERM_STEP_MS) {
        therm_last_ms += THERM_STEP_MS;
        uint16_t cut = therm_step(&therm, ocr_peak, N_CHANNELS);
        memcpy(ocr_peak, ocr_now, sizeof ocr_peak);
        if (cut) {
            faults |= FAULT_THERMAL_LIMIT;
            for (uint8_t i = 0; i < N_CHANNELS; i++)
                if (cut & (1u << i))
                    apply(i, 0);
        }
        therm_save();
    }
}

static void hw_init(void)
{
    pwm_init();
    /* Timer0: CTC, clk/64, 250 counts = 1 ms */
    TCCR0A = _BV(WGM01);
    TCCR0B = _BV(CS01) | _BV(CS00);
    OCR0A = (uint8_t)(F_CPU / 64UL / 1000UL - 1UL);
    TIMSK0 = _BV(OCIE0A);
    /* USART0: host */
    UBRR0 = (uint16_t)UBRR_U2X(HOST_BAUD);
    UCSR0A = _BV(U2X0);
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00);
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
    /* USART1: N100 (receive only is enough; TX enabled for configuration) */
    UBRR1 = (uint16_t)UBRR_U2X(IMU_BAUD);
    UCSR1A = _BV(U2X1);
    UCSR1C = _BV(UCSZ11) | _BV(UCSZ10);
    UCSR1B = _BV(RXEN1) | _BV(TXEN1) | _BV(RXCIE1);
    /* USART2, USART3: the IMUs of an arm's modules 2 and 3, receive only; pull-ups on
     * RX2 = PH0 and RX3 = PJ0 so that an unwired input idles high (no spurious bytes) */
    PORTH |= _BV(PH0);
    PORTJ |= _BV(PJ0);
    UBRR2 = (uint16_t)UBRR_U2X(IMU_BAUD);
    UCSR2A = _BV(U2X2);
    UCSR2C = _BV(UCSZ21) | _BV(UCSZ20);
    UCSR2B = _BV(RXEN2) | _BV(RXCIE2);
    UBRR3 = (uint16_t)UBRR_U2X(IMU_BAUD);
    UCSR3A = _BV(U2X3);
    UCSR3C = _BV(UCSZ31) | _BV(UCSZ30);
    UCSR3B = _BV(RXEN3) | _BV(RXCIE3);
}

/* ---- IMU state ------------------------------------------------------------ */

#define IMU_MAX 3u /* Serial1..Serial3 */
_Static_assert(IMU_MAX - 1u <= PROTO_MAX_IMUS, "IMU_TELEMETRY carries IMUs 2..IMU_MAX");
static n100_parser_t imu[IMU_MAX];
static n100_ahrs_t imu_last[IMU_MAX];
static uint8_t imu_valid[IMU_MAX];
static uint32_t imu_last_ms[IMU_MAX];
static uint32_t imu_rejected_seen;
static uint8_t n_imus = 1; /* IMUs read and forwarded (CONFIGURE) */
static ring_t *const IMU_RX[IMU_MAX] = {&rx1, &rx2, &rx3};

static void on_imu(const n100_frame_t *f, void *ctx)
{
    uint8_t i = *(const uint8_t *)ctx;
    if (f->type != N100_TYPE_AHRS)
        return;
    imu_last[i] = f->u.ahrs;
    imu_valid[i] = 1;
    imu_last_ms[i] = millis();
}

static uint16_t imu_age(uint8_t i, uint32_t now)
{
    if (!imu_valid[i])
        return 0xFFFFu;
    uint32_t age = now - imu_last_ms[i];
    return age > 0xFFFEu ? 0xFFFEu : (uint16_t)age;
}

/* ---- host messages -------------------------------------------------------- */

static proto_decoder_t dec;
static uint8_t tx_seq, last_rx_seq;

static void send(proto_msg_t *m)
{
    uint8_t buf[PROTO_MAX_FRAME];
    m->version = PROTO_VERSION;
    m->seq = tx_seq;
    uint8_t n = (uint8_t)proto_encode(m, buf, sizeof buf);
    if (n) {
        /* a frame dropped for a full transmit buffer still uses up its seq: the host sees
           the gap and counts the frame as lost (docs/protocol.md section 4) */
        (void)tx_frame(buf, n);
        tx_seq++;
    }
}

static void send_hello_reply(void)
{
    proto_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = PROTO_HELLO_REPLY;
    m.u.hello_reply.protocol_version = PROTO_VERSION;
    m.u.hello_reply.fw[0] = FW_VERSION_MAJOR;
    m.u.hello_reply.fw[1] = FW_VERSION_MINOR;
    m.u.hello_reply.fw[2] = FW_VERSION_PATCH;
    m.u.hello_reply.n_channels = N_CHANNELS;
    m.u.hello_reply.max_duty = HARD_DUTY_CAP;
    m.u.hello_reply.cmd_timeout_ms = CMD_TIMEOUT_MS;
    m.u.hello_reply.telemetry_period_ms = TELEMETRY_PERIOD_MS;
    m.u.hello_reply.reset_cause = mcusr_mirror;
    send(&m);
}

static void send_ack(uint8_t seq, uint8_t type)
{
    proto_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = PROTO_ACK;
    m.u.ack.acked_seq = seq;
    m.u.ack.acked_type = type;
    send(&m);
}

static void fault_nak(uint8_t seq, uint8_t type, uint8_t code)
{
    proto_msg_t m;
    outputs_zero();
    faults |= FAULT_PROTOCOL_ERROR;
    memset(&m, 0, sizeof m);
    m.type = PROTO_NAK;
    m.u.nak.nak_seq = seq;
    m.u.nak.nak_type = type;
    m.u.nak.code = code;
    send(&m);
}

static void send_telemetry(uint32_t now)
{
    proto_msg_t m;
    proto_telemetry_t *t = &m.u.tel;
    memset(&m, 0, sizeof m);
    m.type = PROTO_TELEMETRY;
    t->time_ms = now;
    t->faults = faults;
    t->last_rx_seq = last_rx_seq;
    t->rx_rejected = dec.rejected;
    if (imu_valid[0]) {
        t->imu_age_ms = imu_age(0, now);
        t->imu_timestamp_us = imu_last[0].timestamp_us;
        memcpy(t->quat, imu_last[0].q, sizeof t->quat);
        t->euler[0] = imu_last[0].roll;
        t->euler[1] = imu_last[0].pitch;
        t->euler[2] = imu_last[0].heading;
    } else {
        t->imu_age_ms = 0xFFFFu;
        t->quat[0] = 1.0f;
    }
    t->ch.n = N_CHANNELS;
    _Static_assert(sizeof duty <= sizeof t->ch.duty, "telemetry duty array too small");
    memcpy(t->ch.duty, duty, sizeof duty);
    send(&m);
}

/* The IMUs of modules 2 .. n_imus (Serial2, Serial3). */
static void send_imu_telemetry(uint32_t now)
{
    proto_msg_t m;
    proto_imu_telemetry_t *t = &m.u.imu;
    memset(&m, 0, sizeof m);
    m.type = PROTO_IMU_TELEMETRY;
    t->time_ms = now;
    for (uint8_t i = 1; i < n_imus; i++) {
        proto_imu_sample_t *e = &t->imu[t->n++];
        e->index = i;
        e->age_ms = imu_age(i, now);
        if (imu_valid[i]) {
            e->timestamp_us = imu_last[i].timestamp_us;
            memcpy(e->quat, imu_last[i].q, sizeof e->quat);
        } else {
            e->quat[0] = 1.0f;
        }
    }
    send(&m);
}

static void send_fan_telemetry(uint32_t now)
{
    proto_msg_t m;
    proto_fan_telemetry_t *f = &m.u.fan;
    memset(&m, 0, sizeof m);
    m.type = PROTO_FAN_TELEMETRY;
    f->time_ms = now;
    f->fan_mask = fan_mask;
    for (uint8_t i = 0; i < N_CHANNELS; i++) {
        if (!((fan_mask >> i) & 1u))
            continue;
        f->duty[f->n] = fan_duty[i];
        f->rpm[f->n] = tach_rpm[TACH_BIT[i]];
        f->n++;
    }
    send(&m);
}

static void set_powers(const proto_channels_t *c)
{
    for (uint8_t i = 0; i < N_CHANNELS; i++) {
        uint16_t want = i < c->n ? c->duty[i] : 0;
        if ((fan_mask >> i) & 1u) { /* SET_FANS drives a fan channel, not SET_POWERS */
            if (want)
                faults |= FAULT_DUTY_CAPPED;
            continue;
        }
        uint16_t limit = heater_cap(i);
        if (want > limit) {
            want = limit;
            faults |= FAULT_DUTY_CAPPED;
        }
        apply(i, want);
    }
    armed = 1;
    last_cmd_ms = millis();
}

static void set_fans(const proto_channels_t *c)
{
    uint8_t k = 0;
    for (uint8_t i = 0; i < N_CHANNELS; i++)
        if ((fan_mask >> i) & 1u)
            apply_fan(i, c->duty[k++]);
    armed = 1;
    last_cmd_ms = millis();
}

/* Apply a fan mask: heaters off, every timer holding a fan at 25 kHz (the others back at
 * 1 kHz), every fan at full speed, their tach inputs (with pull-ups) watched. */
static void configure(uint16_t mask)
{
    outputs_zero();
    uint8_t was = 0, now = 0;
    for (uint8_t g = 0; g < 4; g++) {
        if ((fan_mask >> (3 * g)) & 7u)
            was |= (uint8_t)(1u << g);
        if ((mask >> (3 * g)) & 7u)
            now |= (uint8_t)(1u << g);
    }
    fan_mask = mask;
    fan_off_mask = 0;
    for (uint8_t g = 0; g < 4; g++) {
        if (((was ^ now) >> g) & 1u)
            timer_mode(g, (now >> g) & 1u);
        if ((now >> g) & 1u)
            fan_off_mask |= (uint16_t)((7u << (3 * g)) & ~mask);
    }
    uint8_t pk = 0;
    for (uint8_t i = 0; i < N_CHANNELS; i++) {
        if ((mask >> i) & 1u) {
            apply_fan(i, FAN_FULL);
            pk |= (uint8_t)(1u << TACH_BIT[i]);
        } else {
            fan_duty[i] = 0;
        }
    }
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE)
    {
        PORTK = (uint8_t)((PORTK & ~0x1Fu) | pk); /* pull-ups on the tach inputs in use */
        tach_mask = pk;
        tach_prev = (uint8_t)(PINK & pk);
        memset((void *)tach_count, 0, sizeof tach_count);
    }
    memset(tach_rpm, 0, sizeof tach_rpm);
    tach_last_ms = millis();
}

/* RPM of each tach input over the window that just ended. */
static void tach_run(uint32_t now)
{
    uint32_t span = now - tach_last_ms;
    if (span < TACH_WINDOW_MS)
        return;
    uint16_t counts[5];
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE)
    {
        memcpy(counts, (const void *)tach_count, sizeof counts);
        memset((void *)tach_count, 0, sizeof tach_count);
    }
    tach_last_ms = now;
    for (uint8_t b = 0; b < 5; b++) {
        uint32_t rpm = (uint32_t)counts[b] * 60000UL / (TACH_PULSES_PER_REV * span);
        tach_rpm[b] = rpm > 0xFFFFu ? 0xFFFFu : (uint16_t)rpm;
    }
}

static void handle(const proto_msg_t *m)
{
    last_rx_seq = m->seq;
    switch (m->type) {
    case PROTO_HELLO:
        outputs_zero(); /* a new session starts from zero */
        send_hello_reply();
        break;
    case PROTO_SET_POWERS:
        if (m->u.ch.n > N_CHANNELS) {
            fault_nak(m->seq, m->type, PROTO_BAD_CHANNEL_COUNT);
            break;
        }
        set_powers(&m->u.ch);
        break;
    case PROTO_HEARTBEAT:
        if (armed)
            last_cmd_ms = millis();
        break;
    case PROTO_STOP:
        outputs_zero();
        send_ack(m->seq, m->type);
        break;
    case PROTO_CLEAR_FAULTS:
        faults &= (uint16_t)~LATCHED_FAULTS;
        send_ack(m->seq, m->type);
        break;
    case PROTO_CONFIGURE:
        if ((m->u.cfg.fan_mask & ~FAN_ALLOWED_MASK) || m->u.cfg.n_imus < 1 ||
            m->u.cfg.n_imus > IMU_MAX) {
            fault_nak(m->seq, m->type, PROTO_BAD_VALUE);
            break;
        }
        configure(m->u.cfg.fan_mask);
        n_imus = m->u.cfg.n_imus;
        send_ack(m->seq, m->type);
        break;
    case PROTO_SET_FANS:
        if (m->u.ch.n != proto_popcount16(fan_mask)) {
            fault_nak(m->seq, m->type, PROTO_BAD_CHANNEL_COUNT);
            break;
        }
        set_fans(&m->u.ch);
        break;
    case PROTO_SET_CAPS:
        if (m->u.ch.n > N_CHANNELS) {
            fault_nak(m->seq, m->type, PROTO_BAD_CHANNEL_COUNT);
            break;
        }
        for (uint8_t i = 0; i < m->u.ch.n; i++) {
            cap[i] = m->u.ch.duty[i] < hard_cap(i) ? m->u.ch.duty[i] : hard_cap(i);
            if (duty[i] > cap[i])
                apply(i, cap[i]);
        }
        send_ack(m->seq, m->type);
        break;
    default: /* device-to-host types are not accepted from the host */
        fault_nak(m->seq, m->type, PROTO_UNKNOWN_TYPE);
        break;
    }
}

/* ---- main ------------------------------------------------------------------ */

int main(void)
{
    for (uint8_t i = 0; i < N_CHANNELS; i++)
        cap[i] = hard_cap(i);
    therm_restore(); /* before the first apply(): a cut channel stays cut */
    hw_init();
    outputs_zero();
    proto_decoder_init(&dec);
    static const uint8_t IMU_INDEX[IMU_MAX] = {0, 1, 2};
    for (uint8_t i = 0; i < IMU_MAX; i++)
        n100_init(&imu[i]);
    if (mcusr_mirror & _BV(WDRF))
        faults |= FAULT_HW_WATCHDOG_RESET;
    if (mcusr_mirror & _BV(BORF))
        faults |= FAULT_BROWNOUT_RESET;
    wdt_enable(WDTO_120MS);
    sei();
    send_hello_reply(); /* boot announcement: tells the host the MCU (re)started */
    uint32_t last_tel = millis(), wdt_fed_ms = last_tel;
    therm_last_ms = last_tel;

    tach_last_ms = last_tel;
    for (;;) {
        uint8_t b;
        while (ring_get(&rx0, &b)) {
            proto_msg_t m;
            int r = proto_decoder_feed(&dec, b, &m);
            if (r == 1)
                handle(&m);
            else if (r < 0)
                fault_nak(dec.err_seq, dec.err_type, dec.last_error);
        }
        uint8_t ovf;
        ATOMIC_BLOCK(ATOMIC_RESTORESTATE)
        {
            ovf = rx_overflow;
            rx_overflow = 0;
        }
        if (ovf) {
            faults |= FAULT_RX_OVERFLOW;
            outputs_zero();
        }
        uint32_t imu_bad = 0;
        for (uint8_t i = 0; i < IMU_MAX; i++) {
            for (;;) {
                uint8_t chunk[32], n = 0;
                _Static_assert(sizeof chunk <= 255u, "chunk length is uint8_t");
                while (n < sizeof chunk && ring_get(IMU_RX[i], &chunk[n]))
                    n++;
                if (n == 0)
                    break;
                if (i < n_imus) /* an IMU not asked for is drained, not parsed */
                    n100_feed(&imu[i], chunk, n, on_imu, (void *)&IMU_INDEX[i]);
            }
            /* header-CRC misses are normal while locking on mid-stream; a frame
             * whose header was valid but whose payload CRC / end byte is wrong is not */
            imu_bad += imu[i].pay_crc_err + imu[i].end_err;
        }
        if (imu_bad != imu_rejected_seen) {
            imu_rejected_seen = imu_bad;
            faults |= FAULT_IMU_CRC_ERROR;
        }
        uint32_t now = millis();
        if (armed && (now - last_cmd_ms) >= CMD_TIMEOUT_MS) {
            outputs_zero();
            faults |= FAULT_WATCHDOG_TRIPPED;
        }
        therm_run(now);
        uint8_t stale = 0;
        for (uint8_t i = 0; i < n_imus; i++)
            stale |= (uint8_t)(!imu_valid[i] || (now - imu_last_ms[i]) > IMU_STALE_MS);
        if (stale)
            faults |= FAULT_IMU_STALE;
        else
            faults &= (uint16_t)~FAULT_IMU_STALE;
        tach_run(now);
        if ((now - last_tel) >= TELEMETRY_PERIOD_MS) {
            last_tel = now;
            send_telemetry(now);
            if (n_imus > 1)
                send_imu_telemetry(now);
            if (fan_mask)
                send_fan_telemetry(now);
        }
        /* Feed the hardware watchdog only when the tick has advanced since the last
         * feed, after the command watchdog and the thermal bound were checked against
         * it: a stopped Timer0 (frozen millis()) would silence both, so it must end in
         * a reset rather than in a main loop that keeps running with the outputs on. */
        if (now != wdt_fed_ms) {
            wdt_fed_ms = now;
            wdt_reset();
        }
    }
}
