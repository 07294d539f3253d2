/* Host <-> firmware protocol codec (portable C99, no AVR headers, no malloc).
 * Specification: docs/protocol.md. Reference implementation:
 * src/tcawrist/hardware/protocol.py. Both are checked against
 * tests/vectors/protocol_vectors.json.
 *
 * Wire: COBS(body) 0x00, body = ver type seq len payload[len] crc16le,
 * crc16 = CRC-16/CCITT-FALSE over ver..payload.
 */
#ifndef TCAWRIST_PROTO_H
#define TCAWRIST_PROTO_H

#include <stddef.h>
#include <stdint.h>

#define PROTO_VERSION 1u
#define PROTO_HEADER_SIZE 4u
#define PROTO_CRC_SIZE 2u
#define PROTO_MAX_PAYLOAD 96u
#define PROTO_MAX_BODY (PROTO_HEADER_SIZE + PROTO_MAX_PAYLOAD + PROTO_CRC_SIZE) /* 102 */
#define PROTO_MAX_ENCODED (PROTO_MAX_BODY + (PROTO_MAX_BODY + 253u) / 254u)     /* 103 */
#define PROTO_MAX_FRAME (PROTO_MAX_ENCODED + 1u)                                 /* 104 */
#define PROTO_MAX_CHANNELS 16u
#define PROTO_TELEMETRY_FIXED 47u /* bytes before the channel count */
#define PROTO_MAX_IMUS 3u         /* IMU samples in one IMU_TELEMETRY */
#define PROTO_IMU_ENTRY 27u       /* index u8, age u16, timestamp i64, quaternion 4 f32 */
#define PROTO_FAN_FIXED 6u        /* FAN_TELEMETRY: time u32, fan mask u16 */

/* Buffer-size relations the codec relies on (proto_encode_body writes a message into
 * a PROTO_MAX_BODY buffer before it checks the length; the streaming decoder counts
 * bytes in a uint8_t). */
_Static_assert(PROTO_TELEMETRY_FIXED + 1u + 2u * PROTO_MAX_CHANNELS <= PROTO_MAX_PAYLOAD,
               "the largest TELEMETRY must fit PROTO_MAX_PAYLOAD");
_Static_assert(1u + 2u * PROTO_MAX_CHANNELS <= PROTO_MAX_PAYLOAD,
               "the largest SET_POWERS/SET_CAPS must fit PROTO_MAX_PAYLOAD");
_Static_assert(12u <= PROTO_MAX_PAYLOAD, "HELLO_REPLY must fit PROTO_MAX_PAYLOAD");
_Static_assert(5u + PROTO_IMU_ENTRY * PROTO_MAX_IMUS <= PROTO_MAX_PAYLOAD,
               "the largest IMU_TELEMETRY must fit PROTO_MAX_PAYLOAD");
_Static_assert(PROTO_FAN_FIXED + 4u * PROTO_MAX_CHANNELS <= PROTO_MAX_PAYLOAD,
               "the largest FAN_TELEMETRY must fit PROTO_MAX_PAYLOAD");
_Static_assert(PROTO_MAX_PAYLOAD <= 255u, "the length byte is a u8");
_Static_assert(PROTO_MAX_ENCODED <= 255u, "proto_decoder_t.len is a uint8_t");
_Static_assert(PROTO_MAX_FRAME == PROTO_MAX_ENCODED + 1u, "frame = COBS body + delimiter");
_Static_assert(PROTO_MAX_ENCODED >= PROTO_MAX_BODY + (PROTO_MAX_BODY + 253u) / 254u,
               "COBS worst-case overhead");

enum proto_type {
    PROTO_HELLO = 0x01,
    PROTO_SET_POWERS = 0x02,
    PROTO_HEARTBEAT = 0x03,
    PROTO_STOP = 0x04,
    PROTO_CLEAR_FAULTS = 0x05,
    PROTO_SET_CAPS = 0x06,
    PROTO_CONFIGURE = 0x07,
    PROTO_SET_FANS = 0x08,
    PROTO_HELLO_REPLY = 0x81,
    PROTO_ACK = 0x82,
    PROTO_TELEMETRY = 0x83,
    PROTO_NAK = 0x84,
    PROTO_FAN_TELEMETRY = 0x85,
    PROTO_IMU_TELEMETRY = 0x86
};

enum proto_nak {
    PROTO_OK = 0,
    PROTO_BAD_CRC = 1,
    PROTO_BAD_FRAMING = 2,
    PROTO_BAD_LENGTH = 3,
    PROTO_BAD_VERSION = 4,
    PROTO_UNKNOWN_TYPE = 5,
    PROTO_FRAME_TOO_LONG = 6,
    PROTO_BAD_CHANNEL_COUNT = 7,
    PROTO_BAD_VALUE = 8
};

/* Telemetry fault bits; all but IMU_STALE latch until CLEAR_FAULTS. */
#define FAULT_WATCHDOG_TRIPPED (1u << 0)
#define FAULT_PROTOCOL_ERROR (1u << 1)
#define FAULT_IMU_STALE (1u << 2)
#define FAULT_DUTY_CAPPED (1u << 3)
#define FAULT_HW_WATCHDOG_RESET (1u << 4)
#define FAULT_BROWNOUT_RESET (1u << 5)
#define FAULT_RX_OVERFLOW (1u << 6)
#define FAULT_IMU_CRC_ERROR (1u << 7)
#define FAULT_THERMAL_LIMIT (1u << 8) /* a channel's device-side thermal bound hit its limit */

typedef struct {
    uint8_t n;
    uint16_t duty[PROTO_MAX_CHANNELS];
} proto_channels_t;

typedef struct {
    uint8_t protocol_version;
    uint8_t fw[3];
    uint8_t n_channels;
    uint16_t max_duty;
    uint16_t cmd_timeout_ms;
    uint16_t telemetry_period_ms;
    uint8_t reset_cause;
} proto_hello_reply_t;

typedef struct {
    uint32_t time_ms;
    uint16_t faults;
    uint8_t last_rx_seq;
    uint16_t rx_rejected;
    uint16_t imu_age_ms;
    int64_t imu_timestamp_us;
    float quat[4];  /* w x y z */
    float euler[3]; /* roll pitch heading, rad */
    proto_channels_t ch;
} proto_telemetry_t;

typedef struct {
    uint16_t fan_mask; /* channels driving fans (bit i = channel i) */
    uint8_t n_imus;    /* N100 streams read and forwarded: Serial1 .. Serial<n_imus> */
} proto_configure_t;

typedef struct {
    uint32_t time_ms;
    uint16_t fan_mask;
    uint8_t n; /* popcount(fan_mask), derived by the decoder, checked by the encoder */
    uint16_t duty[PROTO_MAX_CHANNELS]; /* applied fan duty, ascending channel order */
    uint16_t rpm[PROTO_MAX_CHANNELS];  /* tachometer, revolutions per minute */
} proto_fan_telemetry_t;

typedef struct {
    uint8_t index; /* 0: Serial1, 1: Serial2, 2: Serial3 */
    uint16_t age_ms;
    int64_t timestamp_us;
    float quat[4]; /* w x y z */
} proto_imu_sample_t;

typedef struct {
    uint32_t time_ms;
    uint8_t n;
    proto_imu_sample_t imu[PROTO_MAX_IMUS];
} proto_imu_telemetry_t;

typedef struct {
    uint8_t version;
    uint8_t type;
    uint8_t seq;
    union {
        proto_channels_t ch; /* SET_POWERS, SET_CAPS, SET_FANS */
        proto_configure_t cfg;
        proto_fan_telemetry_t fan;
        proto_imu_telemetry_t imu;
        proto_hello_reply_t hello_reply;
        struct { uint8_t acked_seq, acked_type; } ack;
        struct { uint8_t nak_seq, nak_type, code; } nak;
        proto_telemetry_t tel;
    } u;
} proto_msg_t;

typedef struct {
    uint8_t buf[PROTO_MAX_ENCODED];
    uint8_t len;
    uint8_t overflow;
    uint8_t last_error; /* enum proto_nak of the last rejected frame */
    uint8_t err_seq;    /* seq/type bytes of that frame (untrusted for CRC errors) */
    uint8_t err_type;
    uint16_t rejected;  /* saturating */
    uint32_t ok;
} proto_decoder_t;

/* COBS encode: returns output length (no delimiter), 0 if cap is too small. */
size_t cobs_encode(const uint8_t *in, size_t n, uint8_t *out, size_t cap);
/* Strict COBS decode of one frame without delimiter: returns the decoded length
 * (may be 0) or -1 if the input is empty, holds a zero or a block overruns. */
long cobs_decode(const uint8_t *in, size_t n, uint8_t *out, size_t cap);

/* Build the un-stuffed body of m (version taken from m->version).
 * Returns body length, or 0 if a field is invalid (e.g. too many channels). */
size_t proto_encode_body(const proto_msg_t *m, uint8_t *body, size_t cap);
/* Build the complete wire frame (COBS + 0x00). Returns its length or 0. */
size_t proto_encode(const proto_msg_t *m, uint8_t *out, size_t cap);

/* Verify and parse an un-stuffed body / a COBS frame without delimiter.
 * Return PROTO_OK or an enum proto_nak code; seq/type bytes go to *err_seq,
 * *err_type (may be NULL) when the body is at least 4 bytes long. */
uint8_t proto_decode_body(const uint8_t *body, size_t n, proto_msg_t *out);
uint8_t proto_decode_frame(const uint8_t *enc, size_t n, proto_msg_t *out,
                           uint8_t *err_seq, uint8_t *err_type);

/* Number of set bits (fan channels in a fan mask). */
uint8_t proto_popcount16(uint16_t v);

void proto_decoder_init(proto_decoder_t *d);
/* Feed one received byte. Returns 1 when *out holds a new message, -1 when a
 * frame was rejected (see d->last_error, d->err_seq, d->err_type), else 0. */
int proto_decoder_feed(proto_decoder_t *d, uint8_t byte, proto_msg_t *out);

#endif
