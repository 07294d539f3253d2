/* Host unit test for the portable firmware code (proto, crc, n100).
 *
 *   test_host [path/to/protocol_vectors.json]
 *
 * 1. CRC check values; 2. every protocol vector encoded byte for byte and
 * decoded back; 3. every invalid frame rejected with the expected NAK code;
 * 4. N100 vectors, invalid frames and the mixed stream; 5. seeded fuzzing of
 * both parsers (>= 100000 mutated frames each) with an oracle: any accepted
 * frame must re-encode to exactly the bytes it was decoded from; 6. the N100 resync
 * against the previous (memmove) parser on streams with bursts of 0xFC: same frames,
 * same counters, bounded work; 7. the thermal bound: above every plausible TCA,
 * close to the worst-case model, cut and re-arm times; 8. the fault-flag table.
 * Built with -fsanitize=address,undefined by `make test` when available.
 */
#define _GNU_SOURCE /* memmem */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <math.h>

#include "../src/crc.h"
#include "../src/n100.h"
#include "../src/proto.h"
#include "../src/therm.h"
#include "json_mini.h"
#include "n100_ref.h"

#define FUZZ_CASES 150000L

static int failures, checks;

#define CHECK(cond, ...)                                                        \
    do {                                                                        \
        checks++;                                                               \
        if (!(cond)) {                                                          \
            failures++;                                                         \
            fprintf(stderr, "FAIL %s:%d: ", __FILE__, __LINE__);                \
            fprintf(stderr, __VA_ARGS__);                                       \
            fputc('\n', stderr);                                                \
        }                                                                       \
    } while (0)

static jnode_t pool[60000];

/* ---- helpers ----------------------------------------------------------- */

static size_t unhex(const jnode_t *n, uint8_t *out, size_t cap)
{
    size_t len = (size_t)n->len / 2;
    if (n->type != J_STR || len > cap)
        return 0;
    for (size_t i = 0; i < len; i++) {
        unsigned v;
        sscanf(n->str + 2 * i, "%2x", &v);
        out[i] = (uint8_t)v;
    }
    return len;
}

static long long num(int obj, const char *key)
{
    int k = json_get(pool, obj, key);
    if (k < 0) {
        fprintf(stderr, "missing key %s\n", key);
        exit(2);
    }
    return pool[k].inum;
}

static float fnum_at(int arr, int i)
{
    return (float)pool[json_at(pool, arr, i)].num;
}

static void get_channels(int fields, proto_channels_t *ch)
{
    int arr = json_get(pool, fields, "duties");
    ch->n = (uint8_t)pool[arr].len;
    for (int i = 0; i < pool[arr].len && i < (int)PROTO_MAX_CHANNELS; i++)
        ch->duty[i] = (uint16_t)pool[json_at(pool, arr, i)].inum;
}

static const struct { const char *name; uint8_t id; } TYPES[] = {
    {"HELLO", PROTO_HELLO}, {"SET_POWERS", PROTO_SET_POWERS},
    {"HEARTBEAT", PROTO_HEARTBEAT}, {"STOP", PROTO_STOP},
    {"CLEAR_FAULTS", PROTO_CLEAR_FAULTS}, {"SET_CAPS", PROTO_SET_CAPS},
    {"HELLO_REPLY", PROTO_HELLO_REPLY}, {"ACK", PROTO_ACK},
    {"TELEMETRY", PROTO_TELEMETRY}, {"NAK", PROTO_NAK},
    {"CONFIGURE", PROTO_CONFIGURE}, {"SET_FANS", PROTO_SET_FANS},
    {"FAN_TELEMETRY", PROTO_FAN_TELEMETRY}, {"IMU_TELEMETRY", PROTO_IMU_TELEMETRY},
};
#define N_TYPES (sizeof TYPES / sizeof TYPES[0])

static void msg_from_json(int v, proto_msg_t *m)
{
    memset(m, 0, sizeof *m);
    int tn = json_get(pool, v, "type");
    m->type = 0;
    for (size_t i = 0; i < sizeof TYPES / sizeof TYPES[0]; i++)
        if (json_streq(pool, tn, TYPES[i].name))
            m->type = TYPES[i].id;
    CHECK(m->type == num(v, "type_id"), "type name/id mismatch");
    m->version = PROTO_VERSION;
    m->seq = (uint8_t)num(v, "seq");
    int f = json_get(pool, v, "fields");
    switch (m->type) {
    case PROTO_SET_POWERS:
    case PROTO_SET_CAPS:
    case PROTO_SET_FANS:
        get_channels(f, &m->u.ch);
        break;
    case PROTO_CONFIGURE:
        m->u.cfg.fan_mask = (uint16_t)num(f, "fan_mask");
        m->u.cfg.n_imus = (uint8_t)num(f, "n_imus");
        break;
    case PROTO_FAN_TELEMETRY: {
        proto_fan_telemetry_t *ft = &m->u.fan;
        int d = json_get(pool, f, "duties"), r = json_get(pool, f, "rpm");
        ft->time_ms = (uint32_t)num(f, "time_ms");
        ft->fan_mask = (uint16_t)num(f, "fan_mask");
        ft->n = (uint8_t)pool[d].len;
        CHECK(pool[r].len == pool[d].len, "fan telemetry: duties/rpm lengths");
        for (int i = 0; i < ft->n && i < (int)PROTO_MAX_CHANNELS; i++) {
            ft->duty[i] = (uint16_t)pool[json_at(pool, d, i)].inum;
            ft->rpm[i] = (uint16_t)pool[json_at(pool, r, i)].inum;
        }
        break;
    }
    case PROTO_IMU_TELEMETRY: {
        proto_imu_telemetry_t *it = &m->u.imu;
        int ix = json_get(pool, f, "indices"), ag = json_get(pool, f, "ages_ms"),
            ts = json_get(pool, f, "timestamps_us"), qs = json_get(pool, f, "quaternions");
        it->time_ms = (uint32_t)num(f, "time_ms");
        it->n = (uint8_t)pool[ix].len;
        for (int i = 0; i < it->n && i < (int)PROTO_MAX_IMUS; i++) {
            proto_imu_sample_t *smp = &it->imu[i];
            int q = json_at(pool, qs, i);
            smp->index = (uint8_t)pool[json_at(pool, ix, i)].inum;
            smp->age_ms = (uint16_t)pool[json_at(pool, ag, i)].inum;
            smp->timestamp_us = (int64_t)pool[json_at(pool, ts, i)].inum;
            for (int k = 0; k < 4; k++)
                smp->quat[k] = fnum_at(q, k);
        }
        break;
    }
    case PROTO_HELLO_REPLY: {
        proto_hello_reply_t *h = &m->u.hello_reply;
        int fw = json_get(pool, f, "firmware_version");
        h->protocol_version = (uint8_t)num(f, "protocol_version");
        for (int i = 0; i < 3; i++)
            h->fw[i] = (uint8_t)pool[json_at(pool, fw, i)].inum;
        h->n_channels = (uint8_t)num(f, "n_channels");
        h->max_duty = (uint16_t)num(f, "max_duty");
        h->cmd_timeout_ms = (uint16_t)num(f, "cmd_timeout_ms");
        h->telemetry_period_ms = (uint16_t)num(f, "telemetry_period_ms");
        h->reset_cause = (uint8_t)num(f, "reset_cause");
        break;
    }
    case PROTO_ACK:
        m->u.ack.acked_seq = (uint8_t)num(f, "acked_seq");
        m->u.ack.acked_type = (uint8_t)num(f, "acked_type");
        break;
    case PROTO_NAK:
        m->u.nak.nak_seq = (uint8_t)num(f, "nak_seq");
        m->u.nak.nak_type = (uint8_t)num(f, "nak_type");
        m->u.nak.code = (uint8_t)num(f, "code");
        break;
    case PROTO_TELEMETRY: {
        proto_telemetry_t *t = &m->u.tel;
        int q = json_get(pool, f, "quaternion"), e = json_get(pool, f, "euler");
        t->time_ms = (uint32_t)num(f, "time_ms");
        t->faults = (uint16_t)num(f, "faults");
        t->last_rx_seq = (uint8_t)num(f, "last_rx_seq");
        t->rx_rejected = (uint16_t)num(f, "rx_rejected");
        t->imu_age_ms = (uint16_t)num(f, "imu_age_ms");
        t->imu_timestamp_us = (int64_t)num(f, "imu_timestamp_us");
        for (int i = 0; i < 4; i++)
            t->quat[i] = fnum_at(q, i);
        for (int i = 0; i < 3; i++)
            t->euler[i] = fnum_at(e, i);
        get_channels(f, &t->ch);
        break;
    }
    default:
        break;
    }
}

static int channels_eq(const proto_channels_t *a, const proto_channels_t *b)
{
    if (a->n != b->n)
        return 0;
    for (uint8_t i = 0; i < a->n; i++)
        if (a->duty[i] != b->duty[i])
            return 0;
    return 1;
}

static int msg_eq(const proto_msg_t *a, const proto_msg_t *b)
{
    if (a->type != b->type || a->seq != b->seq || a->version != b->version)
        return 0;
    switch (a->type) {
    case PROTO_SET_POWERS:
    case PROTO_SET_CAPS:
    case PROTO_SET_FANS:
        return channels_eq(&a->u.ch, &b->u.ch);
    case PROTO_CONFIGURE:
        return a->u.cfg.fan_mask == b->u.cfg.fan_mask && a->u.cfg.n_imus == b->u.cfg.n_imus;
    case PROTO_FAN_TELEMETRY: {
        const proto_fan_telemetry_t *x = &a->u.fan, *y = &b->u.fan;
        if (x->time_ms != y->time_ms || x->fan_mask != y->fan_mask || x->n != y->n)
            return 0;
        for (uint8_t i = 0; i < x->n; i++)
            if (x->duty[i] != y->duty[i] || x->rpm[i] != y->rpm[i])
                return 0;
        return 1;
    }
    case PROTO_IMU_TELEMETRY: {
        const proto_imu_telemetry_t *x = &a->u.imu, *y = &b->u.imu;
        if (x->time_ms != y->time_ms || x->n != y->n)
            return 0;
        for (uint8_t i = 0; i < x->n; i++) {
            const proto_imu_sample_t *p = &x->imu[i], *q = &y->imu[i];
            if (p->index != q->index || p->age_ms != q->age_ms ||
                p->timestamp_us != q->timestamp_us || memcmp(p->quat, q->quat, sizeof p->quat))
                return 0;
        }
        return 1;
    }
    case PROTO_HELLO_REPLY:
        return memcmp(a->u.hello_reply.fw, b->u.hello_reply.fw, 3) == 0 &&
               a->u.hello_reply.protocol_version == b->u.hello_reply.protocol_version &&
               a->u.hello_reply.n_channels == b->u.hello_reply.n_channels &&
               a->u.hello_reply.max_duty == b->u.hello_reply.max_duty &&
               a->u.hello_reply.cmd_timeout_ms == b->u.hello_reply.cmd_timeout_ms &&
               a->u.hello_reply.telemetry_period_ms == b->u.hello_reply.telemetry_period_ms &&
               a->u.hello_reply.reset_cause == b->u.hello_reply.reset_cause;
    case PROTO_ACK:
        return a->u.ack.acked_seq == b->u.ack.acked_seq &&
               a->u.ack.acked_type == b->u.ack.acked_type;
    case PROTO_NAK:
        return a->u.nak.nak_seq == b->u.nak.nak_seq &&
               a->u.nak.nak_type == b->u.nak.nak_type && a->u.nak.code == b->u.nak.code;
    case PROTO_TELEMETRY: {
        const proto_telemetry_t *x = &a->u.tel, *y = &b->u.tel;
        return x->time_ms == y->time_ms && x->faults == y->faults &&
               x->last_rx_seq == y->last_rx_seq && x->rx_rejected == y->rx_rejected &&
               x->imu_age_ms == y->imu_age_ms && x->imu_timestamp_us == y->imu_timestamp_us &&
               memcmp(x->quat, y->quat, sizeof x->quat) == 0 &&
               memcmp(x->euler, y->euler, sizeof x->euler) == 0 && channels_eq(&x->ch, &y->ch);
    }
    default:
        return 1;
    }
}

/* Feed a byte string, collecting at most `cap` messages. Returns count. */
static int feed_all(proto_decoder_t *d, const uint8_t *b, size_t n, proto_msg_t *out, int cap)
{
    int got = 0;
    proto_msg_t m;
    for (size_t i = 0; i < n; i++)
        if (proto_decoder_feed(d, b[i], &m) == 1 && got < cap)
            out[got++] = m;
    return got;
}

/* ---- vector tests ------------------------------------------------------- */

static void test_crc(int root)
{
    int c = json_get(pool, root, "crc_checks");
    const uint8_t *s = (const uint8_t *)"123456789";
    CHECK(crc16_ccitt_false(s, 9) == 0x29B1, "ccitt-false check");
    CHECK(crc16_xmodem(s, 9) == 0x31C3, "xmodem check");
    CHECK(crc8_maxim(s, 9) == 0xA1, "crc8 maxim check");
    CHECK(crc16_ccitt_false(s, 9) == num(c, "crc16_ccitt_false"), "vector ccitt");
    CHECK(crc16_xmodem(s, 9) == num(c, "crc16_xmodem"), "vector xmodem");
    CHECK(crc8_maxim(s, 9) == num(c, "crc8_maxim"), "vector crc8");
}

static int test_messages(int root)
{
    int arr = json_get(pool, root, "messages"), count = 0;
    CHECK(num(root, "protocol_version") == PROTO_VERSION, "protocol version");
    CHECK(num(root, "max_frame") == PROTO_MAX_FRAME, "max frame");
    for (int v = pool[arr].first; v >= 0; v = pool[v].next, count++) {
        const char *name = pool[json_get(pool, v, "name")].str;
        proto_msg_t m, got[2];
        uint8_t want[PROTO_MAX_FRAME + 8], wbody[PROTO_MAX_BODY + 8];
        uint8_t out[PROTO_MAX_FRAME], body[PROTO_MAX_BODY];
        msg_from_json(v, &m);
        size_t wn = unhex(&pool[json_get(pool, v, "frame")], want, sizeof want);
        size_t wb = unhex(&pool[json_get(pool, v, "body")], wbody, sizeof wbody);
        size_t bn = proto_encode_body(&m, body, sizeof body);
        size_t n = proto_encode(&m, out, sizeof out);
        CHECK(bn == wb && memcmp(body, wbody, bn) == 0, "%.20s: body differs", name);
        CHECK(n == wn && memcmp(out, want, n) == 0, "%.20s: frame differs", name);
        proto_decoder_t d;
        proto_decoder_init(&d);
        int k = feed_all(&d, want, wn, got, 2);
        CHECK(k == 1 && msg_eq(&got[0], &m), "%.20s: decode mismatch", name);
        CHECK(d.rejected == 0, "%.20s: rejected", name);
    }
    return count;
}

static int test_invalid(int root)
{
    int arr = json_get(pool, root, "invalid_frames"), count = 0;
    for (int v = pool[arr].first; v >= 0; v = pool[v].next, count++) {
        uint8_t fr[512];
        proto_msg_t got[2];
        size_t n = unhex(&pool[json_get(pool, v, "frame")], fr, sizeof fr);
        proto_decoder_t d;
        proto_decoder_init(&d);
        int k = feed_all(&d, fr, n, got, 2);
        CHECK(k == 0 && d.rejected == 1 && d.last_error == num(v, "code_id"),
              "invalid %.24s: got %d msgs, %u rejected, code %u", pool[json_get(pool, v, "name")].str,
              k, d.rejected, d.last_error);
    }
    return count;
}

static int ftype(int v)
{
    return json_streq(pool, json_get(pool, v, "type"), "IMU") ? N100_TYPE_IMU : N100_TYPE_AHRS;
}

static n100_frame_t last_frames[16];
static int n_last;

static void collect(const n100_frame_t *f, void *ctx)
{
    (void)ctx;
    if (n_last < 16)
        last_frames[n_last] = *f;
    n_last++;
}

static void n100_from_json(int v, n100_frame_t *f)
{
    int fl = json_get(pool, v, "fields");
    memset(f, 0, sizeof *f);
    f->type = (uint8_t)ftype(v);
    f->seq = (uint8_t)num(v, "seq");
    if (f->type == N100_TYPE_IMU) {
        int g = json_get(pool, fl, "gyro"), a = json_get(pool, fl, "accel"),
            mg = json_get(pool, fl, "mag");
        for (int i = 0; i < 3; i++) {
            f->u.imu.gyro[i] = fnum_at(g, i);
            f->u.imu.acc[i] = fnum_at(a, i);
            f->u.imu.mag[i] = fnum_at(mg, i);
        }
        f->u.imu.temperature = (float)pool[json_get(pool, fl, "temperature")].num;
        f->u.imu.pressure = (float)pool[json_get(pool, fl, "pressure")].num;
        f->u.imu.pressure_temperature =
            (float)pool[json_get(pool, fl, "pressure_temperature")].num;
        f->u.imu.timestamp_us = num(fl, "timestamp_us");
    } else {
        int q = json_get(pool, fl, "quaternion");
        f->u.ahrs.roll_speed = (float)pool[json_get(pool, fl, "roll_speed")].num;
        f->u.ahrs.pitch_speed = (float)pool[json_get(pool, fl, "pitch_speed")].num;
        f->u.ahrs.heading_speed = (float)pool[json_get(pool, fl, "heading_speed")].num;
        f->u.ahrs.roll = (float)pool[json_get(pool, fl, "roll")].num;
        f->u.ahrs.pitch = (float)pool[json_get(pool, fl, "pitch")].num;
        f->u.ahrs.heading = (float)pool[json_get(pool, fl, "heading")].num;
        for (int i = 0; i < 4; i++)
            f->u.ahrs.q[i] = fnum_at(q, i);
        f->u.ahrs.timestamp_us = num(fl, "timestamp_us");
    }
}

static int n100_eq(const n100_frame_t *a, const n100_frame_t *b)
{
    uint8_t x[N100_MAX_FRAME], y[N100_MAX_FRAME];
    size_t nx = n100_build(a, x, sizeof x), ny = n100_build(b, y, sizeof y);
    return a->type == b->type && a->seq == b->seq && nx == ny && nx && !memcmp(x, y, nx);
}

static int test_n100(int root)
{
    int arr = json_get(pool, root, "n100_frames"), count = 0;
    n100_parser_t p;
    for (int v = pool[arr].first; v >= 0; v = pool[v].next, count++) {
        uint8_t want[N100_MAX_FRAME], out[N100_MAX_FRAME];
        n100_frame_t f;
        n100_from_json(v, &f);
        size_t wn = unhex(&pool[json_get(pool, v, "frame")], want, sizeof want);
        size_t n = n100_build(&f, out, sizeof out);
        CHECK(n == wn && memcmp(out, want, n) == 0, "n100 build differs");
        n100_init(&p);
        n_last = 0;
        n100_feed(&p, want, wn, collect, NULL);
        CHECK(n_last == 1 && n100_eq(&last_frames[0], &f), "n100 parse differs");
        /* field-level spot checks against the JSON numbers */
        int fl = json_get(pool, v, "fields");
        if (f.type == N100_TYPE_AHRS && n_last == 1) {
            CHECK(last_frames[0].u.ahrs.roll == (float)pool[json_get(pool, fl, "roll")].num,
                  "ahrs roll");
            CHECK(last_frames[0].u.ahrs.timestamp_us == num(fl, "timestamp_us"), "ahrs ts");
        }
        if (f.type == N100_TYPE_IMU && n_last == 1)
            CHECK(last_frames[0].u.imu.pressure == (float)pool[json_get(pool, fl, "pressure")].num,
                  "imu pressure");
    }
    arr = json_get(pool, root, "n100_invalid");
    uint8_t good[N100_MAX_FRAME];
    size_t gn = unhex(&pool[json_get(pool, pool[json_get(pool, root, "n100_frames")].first,
                                     "frame")], good, sizeof good);
    for (int v = pool[arr].first; v >= 0; v = pool[v].next, count++) {
        uint8_t fr[2 * N100_MAX_FRAME];
        size_t n = unhex(&pool[json_get(pool, v, "frame")], fr, sizeof fr);
        n100_init(&p);
        n_last = 0;
        n100_feed(&p, fr, n, collect, NULL);
        CHECK(n_last == 0, "n100 invalid accepted");
        n100_feed(&p, good, gn, collect, NULL); /* parser recovers on the next frame */
        CHECK(n_last == 1 && last_frames[0].seq == good[3], "n100 no recovery after invalid");
    }
    int s = json_get(pool, root, "n100_stream");
    static uint8_t stream[4096];
    size_t sn = unhex(&pool[json_get(pool, s, "stream")], stream, sizeof stream);
    int seqs = json_get(pool, s, "expected_seqs"), types = json_get(pool, s, "expected_types");
    n100_init(&p);
    n_last = 0;
    for (size_t i = 0; i < sn; i += 7) /* odd chunking */
        n100_feed(&p, stream + i, (sn - i < 7) ? sn - i : 7, collect, NULL);
    CHECK(n_last == pool[seqs].len, "stream: %d frames, want %d", n_last, pool[seqs].len);
    for (int i = 0; i < n_last && i < pool[seqs].len; i++) {
        int want_t = json_streq(pool, json_at(pool, types, i), "IMU") ? N100_TYPE_IMU
                                                                       : N100_TYPE_AHRS;
        CHECK(last_frames[i].seq == pool[json_at(pool, seqs, i)].inum &&
                  last_frames[i].type == want_t, "stream frame %d", i);
    }
    CHECK(p.skipped == (uint32_t)num(s, "skipped"), "stream skipped %u", p.skipped);
    CHECK(n100_rejected(&p) > 0, "stream rejections counted");
    return count + 1;
}

/* ---- fuzzing ------------------------------------------------------------ */

static uint64_t rng_state = 0x9E3779B97F4A7C15ull;

static uint32_t rnd(void)
{
    rng_state ^= rng_state >> 12;
    rng_state ^= rng_state << 25;
    rng_state ^= rng_state >> 27;
    return (uint32_t)((rng_state * 0x2545F4914F6CDD1Dull) >> 32);
}

static void random_msg(proto_msg_t *m)
{
    memset(m, 0, sizeof *m);
    m->version = PROTO_VERSION;
    m->type = TYPES[rnd() % N_TYPES].id;
    m->seq = (uint8_t)rnd();
    proto_channels_t *ch = (m->type == PROTO_TELEMETRY) ? &m->u.tel.ch : &m->u.ch;
    ch->n = (uint8_t)(rnd() % (PROTO_MAX_CHANNELS + 1));
    for (int i = 0; i < ch->n; i++)
        ch->duty[i] = (rnd() & 1) ? (uint16_t)rnd() : (uint16_t)(rnd() & 0x0101);
    switch (m->type) {
    case PROTO_HELLO_REPLY:
        m->u.hello_reply.fw[1] = (uint8_t)rnd();
        m->u.hello_reply.max_duty = (uint16_t)rnd();
        m->u.hello_reply.reset_cause = (uint8_t)rnd();
        break;
    case PROTO_ACK:
        m->u.ack.acked_seq = (uint8_t)rnd();
        break;
    case PROTO_NAK:
        m->u.nak.code = (uint8_t)rnd();
        break;
    case PROTO_CONFIGURE:
        m->u.cfg.fan_mask = (uint16_t)rnd();
        m->u.cfg.n_imus = (uint8_t)rnd();
        break;
    case PROTO_FAN_TELEMETRY: {
        proto_fan_telemetry_t *f = &m->u.fan;
        f->time_ms = rnd();
        f->fan_mask = (uint16_t)rnd();
        f->n = proto_popcount16(f->fan_mask);
        for (int i = 0; i < f->n; i++) {
            f->duty[i] = (uint16_t)rnd();
            f->rpm[i] = (uint16_t)(rnd() & 0x1FFF);
        }
        break;
    }
    case PROTO_IMU_TELEMETRY: {
        proto_imu_telemetry_t *t = &m->u.imu;
        t->time_ms = rnd();
        t->n = (uint8_t)(rnd() % (PROTO_MAX_IMUS + 1));
        for (int i = 0; i < t->n; i++) {
            t->imu[i].index = (uint8_t)(rnd() % 3);
            t->imu[i].age_ms = (uint16_t)rnd();
            t->imu[i].timestamp_us = (int64_t)(((uint64_t)rnd() << 32) | rnd());
            for (int k = 0; k < 4; k++)
                t->imu[i].quat[k] = (float)(int32_t)rnd() / 2147483648.0f;
        }
        break;
    }
    case PROTO_TELEMETRY:
        m->u.tel.time_ms = rnd();
        m->u.tel.faults = (uint16_t)rnd();
        m->u.tel.imu_timestamp_us = (int64_t)(((uint64_t)rnd() << 32) | rnd());
        for (int i = 0; i < 4; i++)
            m->u.tel.quat[i] = (float)(int32_t)rnd() / 2147483648.0f;
        break;
    default:
        break;
    }
}

/* Oracle: feed `n` bytes; each accepted message must re-encode to exactly the
 * wire bytes of its frame. Returns the number of accepted messages. */
static long oracle_feed(proto_decoder_t *d, const uint8_t *b, size_t n, proto_msg_t *last)
{
    static uint8_t seg[4096];
    static size_t seg_len;
    long acc = 0;
    for (size_t i = 0; i < n; i++) {
        proto_msg_t m;
        if (seg_len < sizeof seg)
            seg[seg_len++] = b[i];
        int r = proto_decoder_feed(d, b[i], &m);
        if (r == 1) {
            uint8_t re[PROTO_MAX_FRAME];
            size_t rn = proto_encode(&m, re, sizeof re);
            CHECK(rn == seg_len && memcmp(re, seg, rn) == 0, "fuzz: accepted a non-canonical frame");
            acc++;
            if (last)
                *last = m;
        }
        if (b[i] == 0)
            seg_len = 0;
    }
    return acc;
}

static void fuzz_proto(void)
{
    proto_decoder_t d;
    proto_decoder_init(&d);
    long cases = 0, must_reject = 0, wrongly_accepted = 0, valid_ok = 0, valid_total = 0;
    static const uint8_t zero = 0;
    for (long it = 0; it < FUZZ_CASES; it++) {
        proto_msg_t m, got;
        uint8_t body[PROTO_MAX_BODY], fr[PROTO_MAX_FRAME * 2 + 8];
        random_msg(&m);
        size_t bn = proto_encode_body(&m, body, sizeof body);
        size_t fn = proto_encode(&m, fr, sizeof fr);
        CHECK(bn && fn, "fuzz: encode failed");
        oracle_feed(&d, &zero, 1, NULL); /* terminate whatever came before */
        int kind = (int)(rnd() % 7);
        long acc;
        switch (kind) {
        case 0: { /* 1..3 bit flips in the body: CRC-16 (HD 4) must catch them */
            int flips = 1 + (int)(rnd() % 3);
            uint32_t pos[3];
            for (int k = 0; k < flips; k++) {
                uint32_t p;
                int dup;
                do {
                    p = rnd() % (uint32_t)(bn * 8);
                    dup = 0;
                    for (int j = 0; j < k; j++)
                        dup |= pos[j] == p;
                } while (dup);
                pos[k] = p;
                body[p / 8] ^= (uint8_t)(1u << (p % 8));
            }
            fn = cobs_encode(body, bn, fr, sizeof fr - 1);
            fr[fn++] = 0;
            acc = oracle_feed(&d, fr, fn, NULL);
            must_reject++;
            wrongly_accepted += acc;
            break;
        }
        case 1: { /* truncation of the wire frame: always invalid */
            size_t cut = 1 + rnd() % (fn - 1);
            fr[fn - 1 - cut] = 0;
            acc = oracle_feed(&d, fr, fn - cut, NULL);
            must_reject++;
            wrongly_accepted += acc;
            break;
        }
        case 2: /* random byte replacement */
            fr[rnd() % (fn - 1)] = (uint8_t)rnd();
            oracle_feed(&d, fr, fn, NULL);
            break;
        case 3: { /* random insertion */
            size_t at = rnd() % fn;
            memmove(fr + at + 1, fr + at, fn - at);
            fr[at] = (uint8_t)rnd();
            oracle_feed(&d, fr, fn + 1, NULL);
            break;
        }
        case 4: { /* pure garbage, sometimes longer than the frame limit */
            size_t n = 1 + rnd() % (sizeof fr - 1);
            for (size_t k = 0; k < n; k++)
                fr[k] = (uint8_t)rnd();
            oracle_feed(&d, fr, n, NULL);
            break;
        }
        case 5: { /* garbage without delimiter glued before a valid frame */
            uint8_t g[40];
            size_t gn = 1 + rnd() % sizeof g;
            for (size_t k = 0; k < gn; k++)
                g[k] = (uint8_t)(rnd() | 1);
            oracle_feed(&d, g, gn, NULL);
            oracle_feed(&d, &zero, 1, NULL);
            valid_total++;
            if (oracle_feed(&d, fr, fn, &got) == 1 && msg_eq(&got, &m))
                valid_ok++;
            break;
        }
        default: /* valid frame */
            valid_total++;
            if (oracle_feed(&d, fr, fn, &got) == 1 && msg_eq(&got, &m))
                valid_ok++;
            break;
        }
        cases++;
    }
    CHECK(wrongly_accepted == 0, "fuzz: %ld invalid frames accepted", wrongly_accepted);
    CHECK(valid_ok == valid_total, "fuzz: %ld of %ld valid frames decoded", valid_ok, valid_total);
    printf("fuzz proto: %ld cases (%ld must-reject, %ld valid), %u rejected\n", cases,
           must_reject, valid_total, d.rejected);
}

static size_t n100_random(uint8_t *fr, n100_frame_t *f)
{
    uint8_t pl[N100_IMU_LEN];
    uint8_t type = (rnd() & 1) ? N100_TYPE_IMU : N100_TYPE_AHRS;
    uint8_t len = type == N100_TYPE_IMU ? N100_IMU_LEN : N100_AHRS_LEN;
    for (int i = 0; i < len; i++)
        pl[i] = (uint8_t)rnd();
    if (rnd() & 1) /* sprinkle header/end bytes into the payload */
        pl[rnd() % len] = N100_HEADER;
    size_t n = n100_build_raw(type, (uint8_t)rnd(), pl, len, fr, N100_MAX_FRAME);
    if (f) {
        n100_parser_t p;
        n100_init(&p);
        n_last = 0;
        n100_feed(&p, fr, n, collect, NULL);
        *f = last_frames[0];
    }
    return n;
}

/* Every frame emitted while parsing buf must occur verbatim inside buf. */
static void n100_oracle(const uint8_t *buf, size_t n)
{
    int k = n_last < 16 ? n_last : 16;
    for (int i = 0; i < k; i++) {
        uint8_t re[N100_MAX_FRAME];
        size_t rn = n100_build(&last_frames[i], re, sizeof re);
        CHECK(memmem(buf, n, re, rn) != NULL, "n100 fuzz: emitted frame not in input");
    }
}

/* Bytes that cannot start a frame: completes any false candidate in the buffer. */
static void n100_flush(n100_parser_t *p)
{
    static const uint8_t z[N100_MAX_FRAME] = {0};
    n100_feed(p, z, sizeof z, collect, NULL);
}

static void fuzz_n100(void)
{
    static uint8_t buf[4 * N100_MAX_FRAME];
    long wrongly = 0, valid_ok = 0, valid_total = 0, must_reject = 0;
    n100_parser_t p;
    for (long it = 0; it < FUZZ_CASES; it++) {
        n100_frame_t f;
        size_t n = n100_random(buf, &f);
        int kind = (int)(rnd() % 6);
        n100_init(&p);
        n_last = 0;
        switch (kind) {
        case 0: { /* 1..3 payload bit flips: must be rejected */
            int flips = 1 + (int)(rnd() % 3);
            size_t plen = n - N100_HEADER_SIZE - 1;
            uint32_t pos[3];
            for (int k = 0; k < flips; k++) {
                uint32_t q;
                int dup;
                do {
                    q = rnd() % (uint32_t)(plen * 8);
                    dup = 0;
                    for (int j = 0; j < k; j++)
                        dup |= pos[j] == q;
                } while (dup);
                pos[k] = q;
                buf[N100_HEADER_SIZE + q / 8] ^= (uint8_t)(1u << (q % 8));
            }
            n100_feed(&p, buf, n, collect, NULL);
            must_reject++;
            wrongly += n_last;
            break;
        }
        case 1: { /* corrupt one header/CRC/end byte, then a valid frame */
            static const int at[] = {0, 1, 2, 3, 4, 5, 6};
            size_t k = (rnd() & 1) ? (size_t)at[rnd() % 7] : n - 1;
            buf[k] ^= (uint8_t)(1 + rnd() % 255);
            n100_feed(&p, buf, n, collect, NULL);
            must_reject++;
            wrongly += n_last;
            size_t m = n100_random(buf + n, NULL);
            n_last = 0;
            n100_feed(&p, buf + n, m, collect, NULL);
            n100_flush(&p);
            n100_oracle(buf, n + m);
            valid_total++;
            valid_ok += n_last >= 1;
            break;
        }
        case 2: { /* truncated frame followed by a valid one */
            size_t cut = 1 + rnd() % (n - 1);
            size_t m = n100_random(buf + n - cut, NULL);
            n100_feed(&p, buf, n - cut + m, collect, NULL);
            n100_flush(&p);
            n100_oracle(buf, n - cut + m);
            valid_total++;
            valid_ok += n_last >= 1;
            break;
        }
        case 3: { /* random garbage */
            size_t g = 1 + rnd() % sizeof buf;
            for (size_t k = 0; k < g; k++)
                buf[k] = (rnd() % 8 == 0) ? N100_HEADER : (uint8_t)rnd();
            n100_feed(&p, buf, g, collect, NULL);
            n100_oracle(buf, g);
            break;
        }
        default: { /* valid frame, byte by byte */
            for (size_t k = 0; k < n; k++)
                n100_feed(&p, buf + k, 1, collect, NULL);
            valid_total++;
            valid_ok += (n_last == 1 && n100_eq(&last_frames[0], &f));
            break;
        }
        }
    }
    CHECK(wrongly == 0, "n100 fuzz: %ld invalid frames accepted", wrongly);
    CHECK(valid_ok == valid_total, "n100 fuzz: %ld of %ld valid frames", valid_ok, valid_total);
    printf("fuzz n100: %ld cases (%ld must-reject, %ld valid)\n", FUZZ_CASES, must_reject,
           valid_total);
}

/* ---- N100 resync: new parser vs the reference, bursts of 0xFC --------------- */

typedef struct {
    uint8_t *b;
    size_t n, cap;
} bytelog_t;

static void log_put(bytelog_t *l, const uint8_t *d, size_t n)
{
    if (l->n + n > l->cap) {
        l->cap = 2 * (l->n + n);
        l->b = realloc(l->b, l->cap);
        if (!l->b)
            exit(3);
    }
    memcpy(l->b + l->n, d, n);
    l->n += n;
}

static void new_cb(const n100_frame_t *f, void *ctx)
{
    uint8_t re[N100_MAX_FRAME];
    size_t n = n100_build(f, re, sizeof re);
    log_put((bytelog_t *)ctx, re, n);
}

static void ref_cb(const uint8_t *frame, size_t n, void *ctx)
{
    log_put((bytelog_t *)ctx, frame, n);
}

/* A header that passes CRC-8 for an unknown type and the longest payload, so the
 * parser buffers 263 bytes before it can reject the candidate. */
static size_t fake_long_header(uint8_t *out)
{
    out[0] = N100_HEADER;
    out[1] = 0x77;
    out[2] = 255;
    out[3] = (uint8_t)rnd();
    out[4] = crc8_maxim(out, 4);
    out[5] = (uint8_t)rnd();
    out[6] = (uint8_t)rnd();
    return 7;
}

/* Append one random segment to s (at most 2 * N100_MAX_FRAME + 700 bytes). */
static size_t stream_segment(uint8_t *s, long *frames)
{
    size_t n = 0, k;
    switch (rnd() % 8) {
    case 0: /* burst of 0xFC */
    case 1:
        k = 1 + rnd() % 700;
        memset(s, N100_HEADER, k);
        return k;
    case 2: /* fake long header, a payload of 0xFC, wrong end byte */
        n = fake_long_header(s);
        memset(s + n, N100_HEADER, 256);
        return n + 256;
    case 3: { /* garbage with many 0xFC */
        k = 1 + rnd() % 300;
        for (size_t i = 0; i < k; i++)
            s[i] = (rnd() & 3) ? N100_HEADER : (uint8_t)rnd();
        return k;
    }
    case 4: { /* corrupted or truncated frame */
        n = n100_random(s, NULL);
        if (rnd() & 1)
            s[rnd() % n] ^= (uint8_t)(1u + rnd() % 255u);
        else
            n = 1 + rnd() % (n - 1);
        return n;
    }
    case 5: { /* valid frame of an unknown type (skipped), payload of 0xFC */
        uint8_t pl[255];
        uint8_t len = (uint8_t)rnd();
        memset(pl, N100_HEADER, len);
        return n100_build_raw(0x50, (uint8_t)rnd(), pl, len, s, N100_MAX_FRAME);
    }
    default: /* valid frame */
        (*frames)++;
        return n100_random(s, NULL);
    }
}

static void test_n100_resync(void)
{
    enum { STREAM = 1 << 21 };
    uint8_t *s = malloc(STREAM + 4096);
    long frames = 0;
    size_t n = 0;
    if (!s)
        exit(3);
    while (n < STREAM)
        n += stream_segment(s + n, &frames);
    n100_parser_t p;
    n100_ref_t r;
    bytelog_t got = {0}, want = {0};
    n100_init(&p);
    n100_ref_init(&r);
    for (size_t i = 0; i < n;) { /* random chunking, the same for both */
        size_t c = 1 + rnd() % 97;
        if (c > n - i)
            c = n - i;
        n100_feed(&p, s + i, c, new_cb, &got);
        n100_ref_feed(&r, s + i, c, ref_cb, &want);
        i += c;
    }
    CHECK(got.n == want.n && memcmp(got.b, want.b, got.n) == 0,
          "n100 resync: frames differ from the reference parser");
    CHECK(p.ok == r.ok && p.skipped == r.skipped && p.hdr_crc_err == r.hdr_crc_err &&
              p.pay_crc_err == r.pay_crc_err && p.end_err == r.end_err &&
              p.len_err == r.len_err && p.discarded == r.discarded,
          "n100 resync: counters differ from the reference parser");
    CHECK(p.ok >= (uint32_t)frames, "n100 resync: %u of %ld frames", p.ok, frames);
    /* linear work: never more bytes moved than fed */
    CHECK(p.moved <= n, "n100 resync: %u bytes moved for %zu fed", p.moved, n);
    printf("n100 resync: %zu bytes, %ld frames, %u found, %u header rejects; "
           "bytes moved %u (reference parser %llu)\n",
           n, frames, p.ok, p.hdr_crc_err, p.moved, (unsigned long long)r.moved);

    /* the worst case of the old parser: every candidate inside a buffered 263 bytes */
    n = 0;
    frames = 0;
    while (n < STREAM / 4) {
        n += fake_long_header(s + n);
        memset(s + n, N100_HEADER, 256);
        n += 256;
    }
    n += n100_random(s + n, NULL);
    n100_init(&p);
    n100_ref_init(&r);
    free(got.b);
    memset(&got, 0, sizeof got);
    n100_feed(&p, s, n, new_cb, &got);
    n100_ref_feed(&r, s, n, NULL, NULL);
    CHECK(p.ok == 1 && r.ok == 1 && p.hdr_crc_err == r.hdr_crc_err && p.end_err == r.end_err,
          "n100 0xFC bursts: frame after the bursts not found");
    /* each byte is moved at most once (the candidate it belongs to needs 263
     * contiguous bytes); the reference moved ~262 bytes per rejected candidate */
    CHECK(p.moved <= n, "n100 0xFC bursts: %u bytes moved for %zu fed", p.moved, n);
    CHECK(r.moved > 50u * (uint64_t)n, "n100 0xFC bursts: reference did not show its cost");
    printf("n100 0xFC bursts: %zu bytes; bytes moved %u (%.2f/byte), reference %llu (%.0f/byte)\n",
           n, p.moved, (double)p.moved / (double)n, (unsigned long long)r.moved,
           (double)r.moved / (double)n);
    free(got.b);
    free(want.b);
    free(s);
}

/* ---- thermal bound ----------------------------------------------------------- */

static double urand(void)
{
    return (double)rnd() / 4294967296.0;
}

static double bound_c(uint32_t rise)
{
    return (double)THERM_T_AMB_MAX_C + (double)rise / (double)THERM_ONE_K;
}

/* Exact step of the first-order model in double precision. */
static double model_step(double T, double f, double V, double R, double lam, double C, double Ta)
{
    double h = THERM_STEP_MS / 1000.0, P = f * V * V / R;
    double ss = Ta + P / lam, a = exp(-h * lam / C);
    return ss + (T - ss) * a;
}

static void test_therm(void)
{
    const double lam = THERM_LAMBDA_MIN_UW_PER_K * 1e-6, cmin = THERM_C_MIN_MJ_PER_K * 1e-3,
                 cmax = THERM_C_MAX_MJ_PER_K * 1e-3, vmax = THERM_V_MAX_MV * 1e-3,
                 rmin = THERM_R_MIN_MOHM * 1e-3, tamb = THERM_T_AMB_MAX_C;
    /* 1. above every plausible TCA: random rigs inside the box, random duty */
    long violations = 0, steps = 0;
    double worst = 1e9;
    for (int rig = 0; rig < 400; rig++) {
        double l = lam * (1.0 + 2.0 * urand()), C = cmin + (cmax - cmin) * urand();
        double V = vmax * (0.7 + 0.3 * urand()), R = rmin * (1.0 + urand());
        double Ta = tamb - 30.0 * urand(), T = Ta + (rig % 4 == 0 ? 0.0 : 0.0);
        if (rig % 5 == 0) { /* corners */
            l = lam;
            C = (rig % 10 == 0) ? cmin : cmax;
            V = vmax;
            R = rmin;
            Ta = tamb;
        }
        uint32_t rise = 0;
        uint16_t ocr = 0;
        for (int k = 0; k < 30000; k++, steps++) {
            if (rnd() % 300 == 0)
                ocr = (rnd() & 1) ? (uint16_t)(rnd() % (PWM_TOP + 1)) : 0;
            T = model_step(T, (double)ocr / PWM_TOP, V, R, l, C, Ta);
            rise = therm_advance(rise, ocr);
            double margin = bound_c(rise) - T;
            if (margin < -1e-9)
                violations++;
            if (margin < worst)
                worst = margin;
        }
    }
    CHECK(violations == 0, "therm: bound below a plausible TCA in %ld of %ld steps (min %.6f K)",
          violations, steps, worst);
    /* 2. close to the exact worst-case model (heating with C_min, cooling with C_max) */
    double T = tamb, maxerr = 0, minerr = 1e9;
    uint32_t rise = 0;
    for (int k = 0; k < 60000; k++) {
        uint16_t ocr = (k / 6000) % 2 == 0 ? (uint16_t)(PWM_TOP * 4 / 5) : 0;
        if (k >= 30000)
            ocr = (uint16_t)((k / 1500) % 3 * PWM_TOP / 4);
        double ss = tamb + (double)ocr / PWM_TOP * vmax * vmax / rmin / lam;
        T = model_step(T, (double)ocr / PWM_TOP, vmax, rmin, lam, T < ss ? cmin : cmax, tamb);
        rise = therm_advance(rise, ocr);
        double e = bound_c(rise) - T;
        maxerr = e > maxerr ? e : maxerr;
        minerr = e < minerr ? e : minerr;
    }
    CHECK(minerr > -1e-9 && maxerr < 0.25, "therm: bound vs worst-case model %.4f .. %.4f K",
          minerr, maxerr);
    /* 3. cut at full duty (the 80 % hard cap) from the boot value, vs the closed form */
    therm_t t;
    therm_init(&t, THERM_BOOT_RISE);
    uint16_t full[THERM_CHANNELS] = {0};
    full[0] = (uint16_t)(((uint32_t)HARD_DUTY_CAP * PWM_TOP + 32767u) / 65535u);
    long k_cut = -1;
    for (long k = 1; k < 1000000 && k_cut < 0; k++)
        if (therm_step(&t, full, THERM_CHANNELS) & 1u)
            k_cut = k;
    double f = full[0] / (double)PWM_TOP, ss = f * vmax * vmax / rmin / lam;
    double t_pred = -(cmin / lam) * log(1.0 - ((double)THERM_CUT_C - tamb) / ss);
    double t_cut = k_cut * (THERM_STEP_MS / 1000.0);
    CHECK(k_cut > 0 && fabs(t_cut - t_pred) <= 2.0 * THERM_STEP_MS / 1000.0,
          "therm: cut after %.3f s, closed form %.3f s", t_cut, t_pred);
    CHECK(t.held == 1u && bound_c(t.rise[0]) < THERM_T_MAX_C, "therm: held mask / bound at cut");
    /* 4. re-arm after cooling with C_max below CUT - HYST */
    uint16_t zero[THERM_CHANNELS] = {0};
    long k_rearm = -1;
    double from = t.rise[0] / (double)THERM_ONE_K;
    for (long k = 1; k < 10000000 && k_rearm < 0; k++) {
        therm_step(&t, zero, THERM_CHANNELS);
        if (!(t.held & 1u))
            k_rearm = k;
    }
    double t_re = -(cmax / lam) * log(((double)THERM_CUT_C - THERM_HYST_K - tamb) / from);
    CHECK(k_rearm > 0 && k_rearm * (THERM_STEP_MS / 1000.0) >= t_re - 0.02 &&
              k_rearm * (THERM_STEP_MS / 1000.0) <= t_re * 1.01 + 0.05,
          "therm: re-armed after %.3f s, closed form %.3f s", k_rearm * (THERM_STEP_MS / 1000.0),
          t_re);
    printf("therm: cut at full duty (OCR %u/%u) after %.2f s (closed form %.3f s); "
           "re-armed after %.1f s; bound - plausible TCA >= %.6f K over %ld steps\n",
           full[0], (unsigned)PWM_TOP, t_cut, t_pred, k_rearm * (THERM_STEP_MS / 1000.0), worst,
           steps);
}

/* ---- fault flags: C macros == the shared table ----------------------------------- */

static void test_fault_flags(int root)
{
    static const struct { const char *name; unsigned bit; } F[] = {
        {"WATCHDOG_TRIPPED", FAULT_WATCHDOG_TRIPPED}, {"PROTOCOL_ERROR", FAULT_PROTOCOL_ERROR},
        {"IMU_STALE", FAULT_IMU_STALE}, {"DUTY_CAPPED", FAULT_DUTY_CAPPED},
        {"HW_WATCHDOG_RESET", FAULT_HW_WATCHDOG_RESET}, {"BROWNOUT_RESET", FAULT_BROWNOUT_RESET},
        {"RX_OVERFLOW", FAULT_RX_OVERFLOW}, {"IMU_CRC_ERROR", FAULT_IMU_CRC_ERROR},
        {"THERMAL_LIMIT", FAULT_THERMAL_LIMIT},
    };
    int tab = json_get(pool, root, "fault_flags");
    CHECK(tab >= 0, "vectors: no fault_flags table");
    if (tab < 0)
        return;
    int count = 0;
    for (int v = pool[tab].first; v >= 0; v = pool[v].next)
        count++;
    CHECK(count == (int)(sizeof F / sizeof F[0]), "fault_flags: %d names in the table", count);
    for (size_t i = 0; i < sizeof F / sizeof F[0]; i++) {
        int k = json_get(pool, tab, F[i].name);
        CHECK(k >= 0 && pool[k].inum == (long long)F[i].bit, "fault flag %s", F[i].name);
    }
}

int main(int argc, char **argv)
{
    const char *path = argc > 1 ? argv[1] : "../tests/vectors/protocol_vectors.json";
    FILE *fp = fopen(path, "rb");
    if (!fp) {
        fprintf(stderr, "cannot open %s\n", path);
        return 2;
    }
    static char text[1 << 20];
    size_t tn = fread(text, 1, sizeof text - 1, fp);
    fclose(fp);
    text[tn] = 0;
    int root = json_parse(text, pool, (int)(sizeof pool / sizeof pool[0]));
    if (root < 0) {
        fprintf(stderr, "cannot parse %s\n", path);
        return 2;
    }
    test_crc(root);
    int nm = test_messages(root);
    int ni = test_invalid(root);
    int nn = test_n100(root);
    printf("vectors: %d messages, %d invalid frames, %d n100 cases\n", nm, ni, nn);
    test_fault_flags(root);
    fuzz_proto();
    fuzz_n100();
    test_n100_resync();
    test_therm();
    printf("%s: %d checks, %d failures\n", failures ? "FAILED" : "OK", checks, failures);
    return failures ? 1 : 0;
}
