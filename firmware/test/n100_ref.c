#include "n100_ref.h"

#include <string.h>

#include "../src/crc.h"

void n100_ref_init(n100_ref_t *p)
{
    memset(p, 0, sizeof *p);
}

static void drop(n100_ref_t *p, uint16_t k)
{
    memmove(p->buf, p->buf + k, (size_t)(p->len - k));
    p->moved += (uint64_t)(p->len - k);
    p->len = (uint16_t)(p->len - k);
    p->hdr_ok = 0;
}

static size_t process(n100_ref_t *p, n100_ref_cb_t cb, void *ctx)
{
    size_t found = 0;
    for (;;) {
        if (p->len == 0)
            return found;
        if (p->buf[0] != N100_HEADER) {
            uint16_t k = 1;
            while (k < p->len && p->buf[k] != N100_HEADER)
                k++;
            p->discarded += k;
            drop(p, k);
            continue;
        }
        if (p->len < N100_HEADER_SIZE)
            return found;
        uint8_t type = p->buf[1], len = p->buf[2];
        if (!p->hdr_ok) {
            if (crc8_maxim(p->buf, 4) != p->buf[4]) {
                p->hdr_crc_err++;
                drop(p, 1);
                continue;
            }
            if ((type == N100_TYPE_IMU && len != N100_IMU_LEN) ||
                (type == N100_TYPE_AHRS && len != N100_AHRS_LEN)) {
                p->len_err++;
                drop(p, 1);
                continue;
            }
            p->hdr_ok = 1;
        }
        uint16_t total = (uint16_t)(N100_HEADER_SIZE + len + 1u);
        if (p->len < total)
            return found;
        if (p->buf[total - 1] != N100_END) {
            p->end_err++;
            drop(p, 1);
            continue;
        }
        uint16_t crc = (uint16_t)(((uint16_t)p->buf[5] << 8) | p->buf[6]);
        if (crc16_xmodem(p->buf + N100_HEADER_SIZE, len) != crc) {
            p->pay_crc_err++;
            drop(p, 1);
            continue;
        }
        if (type == N100_TYPE_IMU || type == N100_TYPE_AHRS) {
            p->ok++;
            found++;
            if (cb)
                cb(p->buf, total, ctx);
        } else {
            p->skipped++;
        }
        drop(p, total);
    }
}

size_t n100_ref_feed(n100_ref_t *p, const uint8_t *data, size_t n, n100_ref_cb_t cb, void *ctx)
{
    size_t found = 0;
    for (size_t i = 0; i < n; i++) {
        if (p->len == 0 && data[i] != N100_HEADER) {
            p->discarded++;
            continue;
        }
        p->buf[p->len++] = data[i];
        found += process(p, cb, ctx);
    }
    return found;
}
