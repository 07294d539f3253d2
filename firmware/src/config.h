/* Build-time configuration of the tcawrist firmware. Override with
 * `make CFLAGS_EXTRA='-DHOST_BAUD=500000UL'` etc. */
#ifndef TCAWRIST_CONFIG_H
#define TCAWRIST_CONFIG_H

#ifndef F_CPU
#define F_CPU 16000000UL
#endif

#define FW_VERSION_MAJOR 0
#define FW_VERSION_MINOR 3
#define FW_VERSION_PATCH 1

/* USART0 <-> host through the Mega's ATmega16U2 USB bridge. 250000 baud is
 * exact with U2X at 16 MHz (UBRR = 7); 500000 (UBRR = 3) is also exact.
 * 115200 would be +2.1 %. */
#ifndef HOST_BAUD
#define HOST_BAUD 250000UL
#endif

/* USART1 <-> Wheeltec N100. 921600 and 460800 both come out at +8.5 % from a
 * 16 MHz clock (UBRR = 1 / 3 with U2X) and do not work; 115200 is +2.1 %
 * (UBRR = 16, U2X). The N100 must be reconfigured to 115200 8N1. */
#ifndef IMU_BAUD
#define IMU_BAUD 115200UL
#endif

/* Largest baud-rate error (per mille) accepted at build time. */
#ifndef MAX_BAUD_ERROR_PERMILLE
#define MAX_BAUD_ERROR_PERMILLE 25
#endif

/* Software command watchdog: outputs go to zero when no SET_POWERS/HEARTBEAT
 * arrived for this long while outputs are armed. */
#ifndef CMD_TIMEOUT_MS
#define CMD_TIMEOUT_MS 500u
#endif

#ifndef TELEMETRY_PERIOD_MS
#define TELEMETRY_PERIOD_MS 10u
#endif

/* IMU_STALE is raised when no valid AHRS frame arrived for this long. */
#ifndef IMU_STALE_MS
#define IMU_STALE_MS 100u
#endif

/* Hard duty limit (0..65535) no command can exceed; per-channel caps set with
 * SET_CAPS are clamped to it. Default 80 %. */
#ifndef HARD_DUTY_CAP
#define HARD_DUTY_CAP 52428u
#endif

/* Phase-correct PWM, TOP = ICRn, prescaler 8: f = F_CPU / (2 * 8 * PWM_TOP). */
#ifndef PWM_TOP
#define PWM_TOP 1000u /* 1 kHz at 16 MHz */
#endif

#define N_CHANNELS 12u

/* Channel 11 is OC1C = PB7 = D13, the pin the Mega's stk500v2 bootloader drives as
 * its LED output for about a second after every reset (docs/hardware.md, "Pins to
 * avoid"). It is disabled unless built with -DPB7_CHANNEL_ENABLE=1: its cap is 0, the
 * timer output is not connected and PB7 is driven low (LED off). Never wire a TCA to
 * D13, enabled or not: the bootloader switches it on before this firmware runs. */
#ifndef PB7_CHANNEL_ENABLE
#define PB7_CHANNEL_ENABLE 0
#endif

/* ---- fans (docs/hardware.md, "Fans") ------------------------------------------------
 * A channel named in CONFIGURE's fan mask drives the PWM wire of a 4-pin fan through an
 * open-drain N-MOSFET buffer (gate pull-down): pin low or undriven = buffer off = the
 * fan's own pull-up = full speed. Its timer runs at 25 kHz (Intel's 4-pin fan
 * specification: 21-28 kHz) and the pin's on-fraction is 1 - fan duty; the timer's other
 * channels are held off while it drives a fan. Every zeroing of the outputs (boot, STOP,
 * HELLO, a rejected frame, the command watchdog) leaves the fan pins low: fans at full
 * speed. Only channels in FAN_ALLOWED_MASK may be fans (default 3, 4, 5 on Timer 3 and 9,
 * 10 on Timer 1); build an arm rig's firmware with -DFAN_ALLOWED_MASK=0x0600u (or 0) so
 * that no TCA channel can ever be switched to fan mode. */
#ifndef FAN_PWM_TOP
#define FAN_PWM_TOP 320u /* phase-correct, prescaler 1: 16 MHz / (2 * 320) = 25 kHz */
#endif
#ifndef FAN_ALLOWED_MASK
#define FAN_ALLOWED_MASK 0x0638u /* channels 3, 4, 5, 9, 10 */
#endif
/* Tachometer: open-collector, 2 pulses per revolution, on PK0..PK4 (A8..A12) for fan
 * channels 3, 4, 5, 9, 10 (10 kOhm pull-up to 5 V); counted over TACH_WINDOW_MS. */
#ifndef TACH_WINDOW_MS
#define TACH_WINDOW_MS 500u
#endif
#ifndef TACH_PULSES_PER_REV
#define TACH_PULSES_PER_REV 2u
#endif

/* ---- device-side thermal limit (firmware/src/therm.h, docs/hardware.md) ----------
 * A per-channel upper bound of the TCA temperature, computed from the applied duty
 * with the first-order model C dT/dt = P - lambda (T - T_amb), P = duty * V^2 / R,
 * and the worst case of every parameter: the bound heats with the lowest thermal mass
 * and cools with the highest, always with the lowest conductance, the highest supply
 * voltage, the lowest TCA resistance (per TCA: TCAs in parallel on one channel each
 * see V) and the highest ambient. A channel whose bound reaches T_MAX - MARGIN is cut
 * (held at zero, THERMAL_LIMIT) until its bound has fallen HYST below that.
 * Defaults: the presets' lambda 0.0235 W/K - 30 %, C from the calibrated 0.423 J/K
 * - 31 % to the paper's 0.824 J/K + 34 %, 12 V + 5 %, 20 ohm - 5 %, 35 C ambient,
 * T_max 150 C. Set them for a rig with e.g.
 *   make -B all CFLAGS_EXTRA='-DTHERM_LAMBDA_MIN_UW_PER_K=20000u -DTHERM_V_MAX_MV=24500u' */
#ifndef THERM_LAMBDA_MIN_UW_PER_K
#define THERM_LAMBDA_MIN_UW_PER_K 16450u /* lowest conductance to ambient, uW/K */
#endif
#ifndef THERM_C_MIN_MJ_PER_K
#define THERM_C_MIN_MJ_PER_K 290u /* lowest thermal mass, mJ/K (heating) */
#endif
#ifndef THERM_C_MAX_MJ_PER_K
#define THERM_C_MAX_MJ_PER_K 1100u /* highest thermal mass, mJ/K (cooling) */
#endif
#ifndef THERM_V_MAX_MV
#define THERM_V_MAX_MV 12600u /* highest TCA supply voltage, mV */
#endif
#ifndef THERM_R_MIN_MOHM
#define THERM_R_MIN_MOHM 19000u /* lowest resistance of one TCA, mOhm */
#endif
#ifndef THERM_T_AMB_MAX_C
#define THERM_T_AMB_MAX_C 35u /* highest ambient, C */
#endif
#ifndef THERM_T_MAX_C
#define THERM_T_MAX_C 150u /* temperature the bound must never reach, C */
#endif
#ifndef THERM_MARGIN_K
#define THERM_MARGIN_K 10u /* cut at T_MAX - MARGIN */
#endif
#ifndef THERM_HYST_K
#define THERM_HYST_K 20u /* re-arm a cut channel below T_MAX - MARGIN - HYST */
#endif
#ifndef THERM_STEP_MS
#define THERM_STEP_MS 10u /* integration step */
#endif
/* Bound at boot when no valid state survived the reset (power-on): the TCAs are
 * assumed at the highest ambient. After any other reset (DTR, watchdog, brown-out)
 * the bound continues from the value kept in .noinit RAM; the time spent in reset and
 * in the bootloader is not counted as cooling. */
#ifndef THERM_BOOT_C
#define THERM_BOOT_C THERM_T_AMB_MAX_C
#endif

#endif
