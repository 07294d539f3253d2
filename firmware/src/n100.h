/* Wheeltec N100 FDILink parser (portable C99, no AVR headers, no malloc).
 *
 *   0xFC | type | len | seq | crc8 | crc16_hi | crc16_lo | payload[len] | 0xFD
 *   crc8  = CRC-8/MAXIM over FC type len seq
 *   crc16 = CRC-16/XMODEM over payload, big-endian
 * Types: 0x40 IMU (56 B payload), 0x41 AHRS (48 B payload); other valid frames
 * are skipped. Reference implementation: src/tcawrist/hardware/n100.py.
 */
#ifndef TCAWRIST_N100_H
#define TCAWRIST_N100_H

#include <stddef.h>
#include <stdint.h>

#define N100_HEADER 0xFCu
#define N100_END 0xFDu
#define N100_TYPE_IMU 0x40u
#define N100_TYPE_AHRS 0x41u
#define N100_IMU_LEN 56u
#define N100_AHRS_LEN 48u
#define N100_HEADER_SIZE 7u
#define N100_MAX_FRAME (N100_HEADER_SIZE + 255u + 1u)

_Static_assert(N100_IMU_LEN == 12u * 4u + 8u && N100_AHRS_LEN == 10u * 4u + 8u,
               "payload layouts: float32 fields + int64 timestamp");
_Static_assert(N100_IMU_LEN >= N100_AHRS_LEN, "n100_build's payload buffer is N100_IMU_LEN");
_Static_assert(N100_MAX_FRAME <= 0xFFFFu, "n100_parser_t offsets are uint16_t");

typedef struct {
    float gyro[3], acc[3], mag[3];
    float temperature, pressure, pressure_temperature;
    int64_t timestamp_us;
} n100_imu_t;

typedef struct {
    float roll_speed, pitch_speed, heading_speed;
    float roll, pitch, heading;
    float q[4]; /* w x y z */
    int64_t timestamp_us;
} n100_ahrs_t;

typedef struct {
    uint8_t type;
    uint8_t seq;
    union {
        n100_imu_t imu;
        n100_ahrs_t ahrs;
    } u;
} n100_frame_t;

/* The candidate frame is buf[start..len). A rejected candidate advances `start` by
 * one byte (no copying); the bytes are moved to the front of buf only when buf is full
 * and the candidate still needs more, so resynchronising costs O(1) per rejected
 * header, and each candidate whose header passes costs O(its length) once. */
typedef struct {
    uint8_t buf[N100_MAX_FRAME];
    uint16_t start, len;
    uint8_t hdr_ok; /* header of the candidate at buf[start] already verified */
    uint32_t ok, skipped;
    uint32_t hdr_crc_err, pay_crc_err, end_err, len_err;
    uint32_t discarded;
    uint32_t moved; /* bytes moved by compaction (a work counter for the tests) */
} n100_parser_t;

typedef void (*n100_callback_t)(const n100_frame_t *frame, void *ctx);

void n100_init(n100_parser_t *p);
/* Feed n bytes; cb is called once per valid IMU/AHRS frame. Returns frames found. */
size_t n100_feed(n100_parser_t *p, const uint8_t *data, size_t n, n100_callback_t cb,
                 void *ctx);
uint32_t n100_rejected(const n100_parser_t *p);

/* Build a frame around a raw payload; returns its length or 0 if cap too small. */
size_t n100_build_raw(uint8_t type, uint8_t seq, const uint8_t *payload, uint8_t len,
                      uint8_t *out, size_t cap);
/* Build the frame for an IMU/AHRS record (f->type selects the payload). */
size_t n100_build(const n100_frame_t *f, uint8_t *out, size_t cap);

#endif
