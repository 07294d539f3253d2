#include "n100.h"

#include <string.h>

#include "crc.h"

static uint32_t rd_u32(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) |
           ((uint32_t)p[3] << 24);
}

static float rd_f32(const uint8_t *p)
{
    uint32_t v = rd_u32(p);
    float f;
    memcpy(&f, &v, sizeof f);
    return f;
}

static int64_t rd_i64(const uint8_t *p)
{
    return (int64_t)((uint64_t)rd_u32(p) | ((uint64_t)rd_u32(p + 4) << 32));
}

static void wr_u32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
    p[2] = (uint8_t)(v >> 16);
    p[3] = (uint8_t)(v >> 24);
}

static void wr_f32(uint8_t *p, float f)
{
    uint32_t v;
    memcpy(&v, &f, sizeof v);
    wr_u32(p, v);
}

static void wr_i64(uint8_t *p, int64_t v)
{
    wr_u32(p, (uint32_t)(uint64_t)v);
    wr_u32(p + 4, (uint32_t)((uint64_t)v >> 32));
}

void n100_init(n100_parser_t *p)
{
    memset(p, 0, sizeof *p);
}

uint32_t n100_rejected(const n100_parser_t *p)
{
    return p->hdr_crc_err + p->pay_crc_err + p->end_err + p->len_err;
}

/* Reject the candidate at buf[start]: resume at the next byte. */
static void reject(n100_parser_t *p)
{
    p->start++;
    p->hdr_ok = 0;
}

static void decode_payload(uint8_t type, const uint8_t *pl, n100_frame_t *f)
{
    if (type == N100_TYPE_IMU) {
        float *v[12] = {&f->u.imu.gyro[0], &f->u.imu.gyro[1], &f->u.imu.gyro[2],
                        &f->u.imu.acc[0],  &f->u.imu.acc[1],  &f->u.imu.acc[2],
                        &f->u.imu.mag[0],  &f->u.imu.mag[1],  &f->u.imu.mag[2],
                        &f->u.imu.temperature, &f->u.imu.pressure,
                        &f->u.imu.pressure_temperature};
        for (uint8_t i = 0; i < 12; i++)
            *v[i] = rd_f32(pl + 4 * i);
        f->u.imu.timestamp_us = rd_i64(pl + 48);
    } else {
        float *v[10] = {&f->u.ahrs.roll_speed, &f->u.ahrs.pitch_speed,
                        &f->u.ahrs.heading_speed, &f->u.ahrs.roll, &f->u.ahrs.pitch,
                        &f->u.ahrs.heading, &f->u.ahrs.q[0], &f->u.ahrs.q[1],
                        &f->u.ahrs.q[2], &f->u.ahrs.q[3]};
        for (uint8_t i = 0; i < 10; i++)
            *v[i] = rd_f32(pl + 4 * i);
        f->u.ahrs.timestamp_us = rd_i64(pl + 40);
    }
}

/* Consume as many complete candidates from buf[start..len) as possible. */
static size_t process(n100_parser_t *p, n100_callback_t cb, void *ctx)
{
    size_t found = 0;
    for (;;) {
        uint16_t avail = (uint16_t)(p->len - p->start);
        const uint8_t *c = p->buf + p->start;
        if (avail == 0) {
            p->start = p->len = 0;
            return found;
        }
        if (c[0] != N100_HEADER) {
            uint16_t k = 1;
            while (k < avail && c[k] != N100_HEADER)
                k++;
            p->discarded += k;
            p->start = (uint16_t)(p->start + k);
            p->hdr_ok = 0;
            continue;
        }
        if (avail < N100_HEADER_SIZE)
            return found;
        uint8_t type = c[1], len = c[2];
        if (!p->hdr_ok) {
            if (crc8_maxim(c, 4) != c[4]) {
                p->hdr_crc_err++;
                reject(p);
                continue;
            }
            if ((type == N100_TYPE_IMU && len != N100_IMU_LEN) ||
                (type == N100_TYPE_AHRS && len != N100_AHRS_LEN)) {
                p->len_err++;
                reject(p);
                continue;
            }
            p->hdr_ok = 1;
        }
        uint16_t total = (uint16_t)(N100_HEADER_SIZE + len + 1u);
        if (avail < total)
            return found;
        if (c[total - 1] != N100_END) {
            p->end_err++;
            reject(p);
            continue;
        }
        uint16_t crc = (uint16_t)(((uint16_t)c[5] << 8) | c[6]);
        if (crc16_xmodem(c + N100_HEADER_SIZE, len) != crc) {
            p->pay_crc_err++;
            reject(p);
            continue;
        }
        if (type == N100_TYPE_IMU || type == N100_TYPE_AHRS) {
            n100_frame_t f;
            memset(&f, 0, sizeof f);
            f.type = type;
            f.seq = c[3];
            decode_payload(type, c + N100_HEADER_SIZE, &f);
            p->ok++;
            found++;
            if (cb)
                cb(&f, ctx);
        } else {
            p->skipped++;
        }
        p->start = (uint16_t)(p->start + total);
        p->hdr_ok = 0;
    }
}

size_t n100_feed(n100_parser_t *p, const uint8_t *data, size_t n, n100_callback_t cb,
                 void *ctx)
{
    size_t found = 0;
    for (size_t i = 0; i < n; i++) {
        if (p->len == p->start && data[i] != N100_HEADER) {
            p->discarded++; /* fast path while hunting for a header */
            continue;
        }
        if (p->len == sizeof p->buf) {
            /* full: the candidate at start is incomplete, so start > 0 (a candidate
             * is at most N100_MAX_FRAME bytes); move it to the front */
            if (p->start == 0) { /* cannot happen; never overflow buf if it did */
                p->len_err++;
                reject(p);
            }
            uint16_t keep = (uint16_t)(p->len - p->start);
            memmove(p->buf, p->buf + p->start, keep);
            p->moved += keep;
            p->start = 0;
            p->len = keep;
        }
        p->buf[p->len++] = data[i];
        found += process(p, cb, ctx);
    }
    return found;
}

size_t n100_build_raw(uint8_t type, uint8_t seq, const uint8_t *payload, uint8_t len,
                      uint8_t *out, size_t cap)
{
    size_t total = N100_HEADER_SIZE + (size_t)len + 1u;
    if (cap < total)
        return 0;
    uint16_t crc = crc16_xmodem(payload, len);
    out[0] = N100_HEADER;
    out[1] = type;
    out[2] = len;
    out[3] = seq;
    out[4] = crc8_maxim(out, 4);
    out[5] = (uint8_t)(crc >> 8);
    out[6] = (uint8_t)crc;
    memcpy(out + N100_HEADER_SIZE, payload, len);
    out[total - 1] = N100_END;
    return total;
}

size_t n100_build(const n100_frame_t *f, uint8_t *out, size_t cap)
{
    uint8_t pl[N100_IMU_LEN];
    if (f->type == N100_TYPE_IMU) {
        const float v[12] = {f->u.imu.gyro[0], f->u.imu.gyro[1], f->u.imu.gyro[2],
                             f->u.imu.acc[0],  f->u.imu.acc[1],  f->u.imu.acc[2],
                             f->u.imu.mag[0],  f->u.imu.mag[1],  f->u.imu.mag[2],
                             f->u.imu.temperature, f->u.imu.pressure,
                             f->u.imu.pressure_temperature};
        for (uint8_t i = 0; i < 12; i++)
            wr_f32(pl + 4 * i, v[i]);
        wr_i64(pl + 48, f->u.imu.timestamp_us);
        return n100_build_raw(f->type, f->seq, pl, N100_IMU_LEN, out, cap);
    }
    if (f->type == N100_TYPE_AHRS) {
        const float v[10] = {f->u.ahrs.roll_speed, f->u.ahrs.pitch_speed,
                             f->u.ahrs.heading_speed, f->u.ahrs.roll, f->u.ahrs.pitch,
                             f->u.ahrs.heading, f->u.ahrs.q[0], f->u.ahrs.q[1],
                             f->u.ahrs.q[2], f->u.ahrs.q[3]};
        for (uint8_t i = 0; i < 10; i++)
            wr_f32(pl + 4 * i, v[i]);
        wr_i64(pl + 40, f->u.ahrs.timestamp_us);
        return n100_build_raw(f->type, f->seq, pl, N100_AHRS_LEN, out, cap);
    }
    return 0;
}
