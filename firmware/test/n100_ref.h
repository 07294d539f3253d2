/* The N100 parser as it was before the linear-time resync (memmove of the whole
 * buffer per rejected candidate), kept as the oracle for the new one: both must emit
 * the same frames and the same counters for any input. Test code only. */
#ifndef TCAWRIST_N100_REF_H
#define TCAWRIST_N100_REF_H

#include <stddef.h>
#include <stdint.h>

#include "../src/n100.h"

typedef struct {
    uint8_t buf[N100_MAX_FRAME];
    uint16_t len;
    uint8_t hdr_ok;
    uint32_t ok, skipped, hdr_crc_err, pay_crc_err, end_err, len_err, discarded;
    uint64_t moved; /* bytes moved by memmove */
} n100_ref_t;

/* Called with each accepted frame's raw bytes (IMU/AHRS only). */
typedef void (*n100_ref_cb_t)(const uint8_t *frame, size_t n, void *ctx);

void n100_ref_init(n100_ref_t *p);
size_t n100_ref_feed(n100_ref_t *p, const uint8_t *data, size_t n, n100_ref_cb_t cb, void *ctx);

#endif
