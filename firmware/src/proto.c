#include "proto.h"

#include <string.h>

#include "crc.h"

_Static_assert(sizeof(float) == 4, "telemetry floats are IEEE-754 binary32");

/* ---- little-endian helpers ------------------------------------------- */

static uint8_t *put_u16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
    return p + 2;
}

static uint8_t *put_u32(uint8_t *p, uint32_t v)
{
    p = put_u16(p, (uint16_t)v);
    return put_u16(p, (uint16_t)(v >> 16));
}

static uint8_t *put_u64(uint8_t *p, uint64_t v)
{
    p = put_u32(p, (uint32_t)v);
    return put_u32(p, (uint32_t)(v >> 32));
}

static uint8_t *put_f32(uint8_t *p, float f)
{
    uint32_t v;
    memcpy(&v, &f, sizeof v);
    return put_u32(p, v);
}

static uint16_t get_u16(const uint8_t *p)
{
    return (uint16_t)(p[0] | ((uint16_t)p[1] << 8));
}

static uint32_t get_u32(const uint8_t *p)
{
    return (uint32_t)get_u16(p) | ((uint32_t)get_u16(p + 2) << 16);
}

static uint64_t get_u64(const uint8_t *p)
{
    return (uint64_t)get_u32(p) | ((uint64_t)get_u32(p + 4) << 32);
}

static float get_f32(const uint8_t *p)
{
    uint32_t v = get_u32(p);
    float f;
    memcpy(&f, &v, sizeof f);
    return f;
}

/* ---- COBS ---------------------------------------------------------------- */

size_t cobs_encode(const uint8_t *in, size_t n, uint8_t *out, size_t cap)
{
    size_t o = 1, code_idx = 0;
    uint8_t code = 1;
    if (cap < 1)
        return 0;
    for (size_t i = 0; i < n; i++) {
        if (in[i] == 0) {
            out[code_idx] = code;
            if (o >= cap)
                return 0;
            code_idx = o++;
            code = 1;
            continue;
        }
        if (o >= cap)
            return 0;
        out[o++] = in[i];
        if (++code == 0xFF) {
            out[code_idx] = code;
            if (o >= cap)
                return 0;
            code_idx = o++;
            code = 1;
        }
    }
    out[code_idx] = code;
    return o;
}

long cobs_decode(const uint8_t *in, size_t n, uint8_t *out, size_t cap)
{
    size_t i = 0, o = 0;
    if (n == 0)
        return -1;
    while (i < n) {
        uint8_t code = in[i];
        if (code == 0 || i + code > n)
            return -1;
        for (size_t k = i + 1; k < i + code; k++) {
            if (in[k] == 0 || o >= cap)
                return -1;
            out[o++] = in[k];
        }
        i += code;
        if (code != 0xFF && i < n) {
            if (o >= cap)
                return -1;
            out[o++] = 0;
        }
    }
    return (long)o;
}

uint8_t proto_popcount16(uint16_t v)
{
    uint8_t n = 0;
    for (; v; v &= (uint16_t)(v - 1u))
        n++;
    return n;
}

/* ---- body encoder ------------------------------------------------------ */

static uint8_t *put_channels(uint8_t *p, const proto_channels_t *c)
{
    *p++ = c->n;
    for (uint8_t i = 0; i < c->n; i++)
        p = put_u16(p, c->duty[i]);
    return p;
}

size_t proto_encode_body(const proto_msg_t *m, uint8_t *body, size_t cap)
{
    /* Every case below writes at most PROTO_MAX_PAYLOAD bytes after the header (the
     * asserts in proto.h), and the CRC after them, so tmp cannot overflow before
     * the length check at the end. */
    uint8_t tmp[PROTO_MAX_BODY];
    _Static_assert(sizeof tmp == PROTO_HEADER_SIZE + PROTO_MAX_PAYLOAD + PROTO_CRC_SIZE,
                   "tmp holds header, the largest payload and the CRC");
    uint8_t *p = tmp + PROTO_HEADER_SIZE;
    switch (m->type) {
    case PROTO_HELLO:
    case PROTO_HEARTBEAT:
    case PROTO_STOP:
    case PROTO_CLEAR_FAULTS:
        break;
    case PROTO_SET_POWERS:
    case PROTO_SET_CAPS:
    case PROTO_SET_FANS:
        if (m->u.ch.n > PROTO_MAX_CHANNELS)
            return 0;
        p = put_channels(p, &m->u.ch);
        break;
    case PROTO_CONFIGURE:
        p = put_u16(p, m->u.cfg.fan_mask);
        *p++ = m->u.cfg.n_imus;
        break;
    case PROTO_FAN_TELEMETRY: {
        const proto_fan_telemetry_t *f = &m->u.fan;
        if (f->n != proto_popcount16(f->fan_mask))
            return 0;
        p = put_u32(p, f->time_ms);
        p = put_u16(p, f->fan_mask);
        for (uint8_t i = 0; i < f->n; i++) {
            p = put_u16(p, f->duty[i]);
            p = put_u16(p, f->rpm[i]);
        }
        break;
    }
    case PROTO_IMU_TELEMETRY: {
        const proto_imu_telemetry_t *t = &m->u.imu;
        if (t->n > PROTO_MAX_IMUS)
            return 0;
        p = put_u32(p, t->time_ms);
        *p++ = t->n;
        for (uint8_t i = 0; i < t->n; i++) {
            const proto_imu_sample_t *s = &t->imu[i];
            *p++ = s->index;
            p = put_u16(p, s->age_ms);
            p = put_u64(p, (uint64_t)s->timestamp_us);
            for (uint8_t k = 0; k < 4; k++)
                p = put_f32(p, s->quat[k]);
        }
        break;
    }
    case PROTO_HELLO_REPLY: {
        const proto_hello_reply_t *h = &m->u.hello_reply;
        *p++ = h->protocol_version;
        *p++ = h->fw[0];
        *p++ = h->fw[1];
        *p++ = h->fw[2];
        *p++ = h->n_channels;
        p = put_u16(p, h->max_duty);
        p = put_u16(p, h->cmd_timeout_ms);
        p = put_u16(p, h->telemetry_period_ms);
        *p++ = h->reset_cause;
        break;
    }
    case PROTO_ACK:
        *p++ = m->u.ack.acked_seq;
        *p++ = m->u.ack.acked_type;
        break;
    case PROTO_NAK:
        *p++ = m->u.nak.nak_seq;
        *p++ = m->u.nak.nak_type;
        *p++ = m->u.nak.code;
        break;
    case PROTO_TELEMETRY: {
        const proto_telemetry_t *t = &m->u.tel;
        if (t->ch.n > PROTO_MAX_CHANNELS)
            return 0;
        p = put_u32(p, t->time_ms);
        p = put_u16(p, t->faults);
        *p++ = t->last_rx_seq;
        p = put_u16(p, t->rx_rejected);
        p = put_u16(p, t->imu_age_ms);
        p = put_u64(p, (uint64_t)t->imu_timestamp_us);
        for (uint8_t i = 0; i < 4; i++)
            p = put_f32(p, t->quat[i]);
        for (uint8_t i = 0; i < 3; i++)
            p = put_f32(p, t->euler[i]);
        p = put_channels(p, &t->ch);
        break;
    }
    default:
        return 0;
    }
    size_t plen = (size_t)(p - tmp) - PROTO_HEADER_SIZE;
    size_t total = PROTO_HEADER_SIZE + plen + PROTO_CRC_SIZE;
    if (plen > PROTO_MAX_PAYLOAD || total > cap)
        return 0;
    tmp[0] = m->version;
    tmp[1] = m->type;
    tmp[2] = m->seq;
    tmp[3] = (uint8_t)plen;
    put_u16(p, crc16_ccitt_false(tmp, PROTO_HEADER_SIZE + plen));
    memcpy(body, tmp, total);
    return total;
}

size_t proto_encode(const proto_msg_t *m, uint8_t *out, size_t cap)
{
    uint8_t body[PROTO_MAX_BODY];
    _Static_assert(PROTO_MAX_FRAME >= PROTO_MAX_ENCODED + 1u, "COBS output + delimiter");
    size_t n = proto_encode_body(m, body, sizeof body);
    if (n == 0 || cap < 2)
        return 0;
    size_t e = cobs_encode(body, n, out, cap - 1);
    if (e == 0)
        return 0;
    out[e] = 0;
    return e + 1;
}

/* ---- body decoder ------------------------------------------------------ */

static uint8_t get_channels(const uint8_t *p, size_t plen, proto_channels_t *c)
{
    if (plen < 1)
        return PROTO_BAD_LENGTH;
    if (p[0] > PROTO_MAX_CHANNELS)
        return PROTO_BAD_CHANNEL_COUNT;
    if (plen != 1u + 2u * p[0])
        return PROTO_BAD_LENGTH;
    c->n = p[0];
    for (uint8_t i = 0; i < c->n; i++)
        c->duty[i] = get_u16(p + 1 + 2 * i);
    return PROTO_OK;
}

uint8_t proto_decode_body(const uint8_t *body, size_t n, proto_msg_t *out)
{
    if (n < PROTO_HEADER_SIZE + PROTO_CRC_SIZE)
        return PROTO_BAD_LENGTH;
    if (n > PROTO_MAX_BODY)
        return PROTO_FRAME_TOO_LONG;
    if (crc16_ccitt_false(body, n - 2) != get_u16(body + n - 2))
        return PROTO_BAD_CRC;
    size_t plen = n - PROTO_HEADER_SIZE - PROTO_CRC_SIZE;
    if (body[3] != plen)
        return PROTO_BAD_LENGTH;
    uint8_t type = body[1];
    switch (type) {
    case PROTO_HELLO: case PROTO_SET_POWERS: case PROTO_HEARTBEAT: case PROTO_STOP:
    case PROTO_CLEAR_FAULTS: case PROTO_SET_CAPS: case PROTO_CONFIGURE: case PROTO_SET_FANS:
    case PROTO_HELLO_REPLY: case PROTO_ACK: case PROTO_TELEMETRY: case PROTO_NAK:
    case PROTO_FAN_TELEMETRY: case PROTO_IMU_TELEMETRY:
        break;
    default:
        return PROTO_UNKNOWN_TYPE;
    }
    if (body[0] != PROTO_VERSION && type != PROTO_HELLO && type != PROTO_HELLO_REPLY)
        return PROTO_BAD_VERSION;
    const uint8_t *p = body + PROTO_HEADER_SIZE;
    proto_msg_t m;
    memset(&m, 0, sizeof m);
    m.version = body[0];
    m.type = type;
    m.seq = body[2];
    uint8_t rc = PROTO_OK;
    switch (type) {
    case PROTO_HELLO: case PROTO_HEARTBEAT: case PROTO_STOP: case PROTO_CLEAR_FAULTS:
        if (plen != 0)
            rc = PROTO_BAD_LENGTH;
        break;
    case PROTO_SET_POWERS: case PROTO_SET_CAPS: case PROTO_SET_FANS:
        rc = get_channels(p, plen, &m.u.ch);
        break;
    case PROTO_CONFIGURE:
        if (plen != 3) {
            rc = PROTO_BAD_LENGTH;
            break;
        }
        m.u.cfg.fan_mask = get_u16(p);
        m.u.cfg.n_imus = p[2];
        break;
    case PROTO_FAN_TELEMETRY: {
        proto_fan_telemetry_t *f = &m.u.fan;
        if (plen < PROTO_FAN_FIXED) {
            rc = PROTO_BAD_LENGTH;
            break;
        }
        f->time_ms = get_u32(p);
        f->fan_mask = get_u16(p + 4);
        f->n = proto_popcount16(f->fan_mask);
        if (plen != PROTO_FAN_FIXED + 4u * f->n) {
            rc = PROTO_BAD_LENGTH;
            break;
        }
        for (uint8_t i = 0; i < f->n; i++) {
            f->duty[i] = get_u16(p + PROTO_FAN_FIXED + 4 * i);
            f->rpm[i] = get_u16(p + PROTO_FAN_FIXED + 4 * i + 2);
        }
        break;
    }
    case PROTO_IMU_TELEMETRY: {
        proto_imu_telemetry_t *t = &m.u.imu;
        if (plen < 5) {
            rc = PROTO_BAD_LENGTH;
            break;
        }
        t->time_ms = get_u32(p);
        t->n = p[4];
        if (t->n > PROTO_MAX_IMUS) {
            rc = PROTO_BAD_CHANNEL_COUNT;
            break;
        }
        if (plen != 5u + PROTO_IMU_ENTRY * t->n) {
            rc = PROTO_BAD_LENGTH;
            break;
        }
        for (uint8_t i = 0; i < t->n; i++) {
            const uint8_t *e = p + 5 + PROTO_IMU_ENTRY * i;
            proto_imu_sample_t *s = &t->imu[i];
            s->index = e[0];
            s->age_ms = get_u16(e + 1);
            s->timestamp_us = (int64_t)get_u64(e + 3);
            for (uint8_t k = 0; k < 4; k++)
                s->quat[k] = get_f32(e + 11 + 4 * k);
        }
        break;
    }
    case PROTO_HELLO_REPLY: {
        proto_hello_reply_t *h = &m.u.hello_reply;
        if (plen != 12) {
            rc = PROTO_BAD_LENGTH;
            break;
        }
        h->protocol_version = p[0];
        h->fw[0] = p[1];
        h->fw[1] = p[2];
        h->fw[2] = p[3];
        h->n_channels = p[4];
        h->max_duty = get_u16(p + 5);
        h->cmd_timeout_ms = get_u16(p + 7);
        h->telemetry_period_ms = get_u16(p + 9);
        h->reset_cause = p[11];
        break;
    }
    case PROTO_ACK:
        if (plen != 2) {
            rc = PROTO_BAD_LENGTH;
            break;
        }
        m.u.ack.acked_seq = p[0];
        m.u.ack.acked_type = p[1];
        break;
    case PROTO_NAK:
        if (plen != 3) {
            rc = PROTO_BAD_LENGTH;
            break;
        }
        m.u.nak.nak_seq = p[0];
        m.u.nak.nak_type = p[1];
        m.u.nak.code = p[2];
        break;
    default: { /* PROTO_TELEMETRY */
        proto_telemetry_t *t = &m.u.tel;
        if (plen < PROTO_TELEMETRY_FIXED + 1u) {
            rc = PROTO_BAD_LENGTH;
            break;
        }
        t->time_ms = get_u32(p);
        t->faults = get_u16(p + 4);
        t->last_rx_seq = p[6];
        t->rx_rejected = get_u16(p + 7);
        t->imu_age_ms = get_u16(p + 9);
        t->imu_timestamp_us = (int64_t)get_u64(p + 11);
        for (uint8_t i = 0; i < 4; i++)
            t->quat[i] = get_f32(p + 19 + 4 * i);
        for (uint8_t i = 0; i < 3; i++)
            t->euler[i] = get_f32(p + 35 + 4 * i);
        rc = get_channels(p + PROTO_TELEMETRY_FIXED, plen - PROTO_TELEMETRY_FIXED, &t->ch);
        break;
    }
    }
    if (rc == PROTO_OK)
        *out = m;
    return rc;
}

uint8_t proto_decode_frame(const uint8_t *enc, size_t n, proto_msg_t *out,
                           uint8_t *err_seq, uint8_t *err_type)
{
    uint8_t body[PROTO_MAX_BODY];
    if (err_seq)
        *err_seq = 0;
    if (err_type)
        *err_type = 0;
    if (n > PROTO_MAX_ENCODED)
        return PROTO_FRAME_TOO_LONG;
    long r = cobs_decode(enc, n, body, sizeof body);
    if (r < 0)
        return PROTO_BAD_FRAMING;
    size_t bn = (size_t)r;
    if (bn >= PROTO_HEADER_SIZE) {
        if (err_seq)
            *err_seq = body[2];
        if (err_type)
            *err_type = body[1];
    }
    return proto_decode_body(body, bn, out);
}

/* ---- streaming decoder ------------------------------------------------- */

void proto_decoder_init(proto_decoder_t *d)
{
    memset(d, 0, sizeof *d);
}

static int reject(proto_decoder_t *d, uint8_t code)
{
    d->last_error = code;
    if (d->rejected != 0xFFFFu)
        d->rejected++;
    return -1;
}

int proto_decoder_feed(proto_decoder_t *d, uint8_t byte, proto_msg_t *out)
{
    if (byte != 0) {
        if (d->overflow)
            return 0;
        if (d->len >= PROTO_MAX_ENCODED) {
            d->overflow = 1;
            d->len = 0;
            return 0;
        }
        d->buf[d->len++] = byte;
        return 0;
    }
    if (d->overflow) {
        d->overflow = 0;
        d->err_seq = 0;
        d->err_type = 0;
        return reject(d, PROTO_FRAME_TOO_LONG);
    }
    if (d->len == 0)
        return 0; /* idle delimiter */
    uint8_t n = d->len;
    d->len = 0;
    uint8_t rc = proto_decode_frame(d->buf, n, out, &d->err_seq, &d->err_type);
    if (rc != PROTO_OK)
        return reject(d, rc);
    d->ok++;
    return 1;
}
