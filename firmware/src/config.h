/* Build-time configuration of the tcawrist firmware. Override with
 * `make CFLAGS_EXTRA='-DHOST_BAUD=500000UL'` etc. */
#ifndef TCAWRIST_CONFIG_H
#define TCAWRIST_CONFIG_H

#ifndef F_CPU
#define F_CPU 16000000UL
#endif

#define FW_VERSION_MAJOR 0
#define FW_VERSION_MINOR 1
#define FW_VERSION_PATCH 0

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

#endif
