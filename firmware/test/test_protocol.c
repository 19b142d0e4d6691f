/*
 * Host-built unit test of the C protocol core against firmware/test/vectors.txt, the same
 * vectors the Rust tests (tests/serial.rs) check the host side and its device twin against.
 *
 *   test_protocol [path/to/vectors.txt]
 *
 * The `dev` scenarios run on the LOOP device (ppy_ld_*, ppy_loop.h), which is the v1 device for
 * every v1 frame: the v1 scenarios check that nothing of v1 changed under the extension.
 *
 * Prints one line per failure and ends with "N passed, M failed"; exits 1 on any failure.
 */
#include "ppy_loop.h"
#include "ppy_protocol.h"

#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define MAX_TOKENS 64
#define MAX_LINE 4096
#define MAX_BYTES 1024

static int passed, failed;
static int line_no;

static void fail(const char *what)
{
    failed++;
    printf("FAIL line %d: %s\n", line_no, what);
}

static void check(int ok, const char *what)
{
    if (ok) {
        passed++;
    } else {
        fail(what);
    }
}

typedef struct {
    char *tok[MAX_TOKENS];
    int n;
} tokens_t;

static const char *field(const tokens_t *t, int from, int to, const char *key)
{
    size_t k = strlen(key);
    int i;
    for (i = from; i < to; i++) {
        if (strncmp(t->tok[i], key, k) == 0 && t->tok[i][k] == '=') {
            return t->tok[i] + k + 1;
        }
    }
    return NULL;
}

/* A decimal or 0x-hex number, possibly negative; a missing field is a failure. */
static long long number(const tokens_t *t, int from, int to, const char *key, int *ok)
{
    const char *s = field(t, from, to, key);
    char *end;
    long long v;
    if (!s) {
        *ok = 0;
        return 0;
    }
    errno = 0;
    if (s[0] == '-') {
        v = strtoll(s, &end, 0);
    } else {
        v = (long long)strtoull(s, &end, 0);
    }
    if (errno || *end != '\0' || end == s) {
        *ok = 0;
    }
    return v;
}

/* A decimal floating-point number (LOOP's f64 and f32 fields); a missing field is a failure. */
static double real(const tokens_t *t, int from, int to, const char *key, int *ok)
{
    const char *s = field(t, from, to, key);
    char *end;
    double v;
    if (!s) {
        *ok = 0;
        return 0.0;
    }
    v = strtod(s, &end);
    if (*end != '\0' || end == s) {
        *ok = 0;
    }
    return v;
}

/* An f32 field: read as f32 directly (through double it could round twice). */
static float real32(const tokens_t *t, int from, int to, const char *key, int *ok)
{
    const char *s = field(t, from, to, key);
    char *end;
    float v;
    if (!s) {
        *ok = 0;
        return 0.0f;
    }
    v = strtof(s, &end);
    if (*end != '\0' || end == s) {
        *ok = 0;
    }
    return v;
}

static int hexval(char c)
{
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

/* Hex text to bytes; -1 on a malformed string. */
static long unhex(const char *s, uint8_t *out, size_t cap)
{
    size_t n = 0;
    if (!s) {
        return -1;
    }
    while (s[0] && s[1]) {
        int hi = hexval(s[0]), lo = hexval(s[1]);
        if (hi < 0 || lo < 0 || n >= cap) {
            return -1;
        }
        out[n++] = (uint8_t)(hi << 4 | lo);
        s += 2;
    }
    return s[0] ? -1 : (long)n;
}

static int identity(const tokens_t *t, int from, int to, ppy_identity_t *id)
{
    int ok = 1;
    const char *serial = field(t, from, to, "serial");
    memset(id, 0, sizeof *id);
    id->version = (uint8_t)number(t, from, to, "version", &ok);
    id->firmware[0] = (uint8_t)number(t, from, to, "fw_major", &ok);
    id->firmware[1] = (uint8_t)number(t, from, to, "fw_minor", &ok);
    id->firmware[2] = (uint8_t)number(t, from, to, "fw_patch", &ok);
    if (!serial) {
        return 0;
    }
    {
        size_t k = strlen(serial);
        memcpy(id->serial, serial, k < PPY_SERIAL_LEN ? k : PPY_SERIAL_LEN);
    }
    id->max_rate_hz = (uint32_t)number(t, from, to, "max_rate_hz", &ok);
    id->v_min_uv = (int32_t)number(t, from, to, "v_min_uv", &ok);
    id->v_max_uv = (int32_t)number(t, from, to, "v_max_uv", &ok);
    id->y_pm_per_count = (uint32_t)number(t, from, to, "y_pm_per_count", &ok);
    return ok;
}

/* The calibration record's fields (§15.1). */
static int record_of(const tokens_t *t, int from, int to, ppy_cal_record_t *r)
{
    int ok = 1;
    r->stamp = (uint32_t)number(t, from, to, "stamp", &ok);
    r->y_zero = (int32_t)number(t, from, to, "y_zero", &ok);
    r->y_pm_per_count = (uint32_t)number(t, from, to, "y_pm_per_count", &ok);
    r->dac_zero_code = (uint16_t)number(t, from, to, "dac_zero_code", &ok);
    r->dac_span_uv = (uint32_t)number(t, from, to, "dac_span_uv", &ok);
    r->vsense_zero = (int32_t)number(t, from, to, "vsense_zero", &ok);
    r->vsense_nv_per_count = (uint32_t)number(t, from, to, "vsense_nv_per_count", &ok);
    r->isense_zero = (int32_t)number(t, from, to, "isense_zero", &ok);
    r->isense_na_per_count = (uint32_t)number(t, from, to, "isense_na_per_count", &ok);
    return ok;
}

/* tokens [from, to): KIND k=v ... -> frame; 0 on an unknown kind or a missing field. */
static int frame_of(const tokens_t *t, int from, int to, ppy_frame_t *f)
{
    const char *kind = t->tok[from];
    int ok = 1;
    from++;
    memset(f, 0, sizeof *f);
    if (strcmp(kind, "hello") == 0) {
        f->type = PPY_HELLO;
        f->u.version = (uint8_t)number(t, from, to, "version", &ok);
    } else if (strcmp(kind, "configure") == 0) {
        f->type = PPY_CONFIGURE;
        f->u.period_us = (uint32_t)number(t, from, to, "period_us", &ok);
    } else if (strcmp(kind, "start") == 0) {
        f->type = PPY_START;
    } else if (strcmp(kind, "stop") == 0) {
        f->type = PPY_STOP;
    } else if (strcmp(kind, "set") == 0) {
        f->type = PPY_SET_VOLTAGE;
        f->u.set.seq = (uint32_t)number(t, from, to, "seq", &ok);
        f->u.set.v_uv = (int32_t)number(t, from, to, "v_uv", &ok);
    } else if (strcmp(kind, "heartbeat") == 0) {
        f->type = PPY_HEARTBEAT;
        f->u.nonce = (uint32_t)number(t, from, to, "nonce", &ok);
    } else if (strcmp(kind, "id") == 0) {
        f->type = PPY_ID;
        ok = identity(t, from, to, &f->u.id);
    } else if (strcmp(kind, "ack") == 0) {
        f->type = PPY_ACK;
        f->u.ack_of = (uint8_t)number(t, from, to, "of", &ok);
    } else if (strcmp(kind, "sample") == 0) {
        f->type = PPY_SAMPLE;
        f->u.sample.seq = (uint32_t)number(t, from, to, "seq", &ok);
        f->u.sample.t_us = (uint64_t)number(t, from, to, "t_us", &ok);
        f->u.sample.y = (int32_t)number(t, from, to, "y", &ok);
        f->u.sample.v_uv = (int32_t)number(t, from, to, "v_uv", &ok);
        f->u.sample.status = (uint16_t)number(t, from, to, "status", &ok);
    } else if (strcmp(kind, "heartbeat-echo") == 0) {
        f->type = PPY_HEARTBEAT_ECHO;
        f->u.nonce = (uint32_t)number(t, from, to, "nonce", &ok);
    } else if (strcmp(kind, "error") == 0) {
        f->type = PPY_ERROR;
        f->u.error.code = (uint8_t)number(t, from, to, "code", &ok);
        f->u.error.about = (uint8_t)number(t, from, to, "about", &ok);
        f->u.error.detail = (uint32_t)number(t, from, to, "detail", &ok);
    } else if (strcmp(kind, "caps") == 0) {
        f->type = PPY_CAPS;
    } else if (strcmp(kind, "loop-param") == 0) {
        f->type = PPY_LOOP_PARAM;
        f->u.param.index = (uint16_t)number(t, from, to, "index", &ok);
        f->u.param.value = real(t, from, to, "value", &ok);
    } else if (strcmp(kind, "loop-start") == 0) {
        f->type = PPY_LOOP_START;
    } else if (strcmp(kind, "loop-ack") == 0) {
        f->type = PPY_LOOP_ACK;
        f->u.loop_ack.next = (uint32_t)number(t, from, to, "next", &ok);
        f->u.loop_ack.resend = (uint8_t)number(t, from, to, "resend", &ok);
    } else if (strcmp(kind, "loop-status?") == 0) {
        f->type = PPY_LOOP_STATUS_Q;
    } else if (strcmp(kind, "caps-info") == 0) {
        f->type = PPY_CAPS_INFO;
        f->u.caps.caps = (uint32_t)number(t, from, to, "caps", &ok);
        f->u.caps.ring_samples = (uint32_t)number(t, from, to, "ring_samples", &ok);
        f->u.caps.max_loop_rate_hz = (uint32_t)number(t, from, to, "max_loop_rate_hz", &ok);
        f->u.caps.n_params = (uint16_t)number(t, from, to, "n_params", &ok);
    } else if (strcmp(kind, "loop-sample") == 0 || strcmp(kind, "loop-sample-est") == 0) {
        ppy_sample_t *smp = &f->u.loop.s;
        f->type = kind[11] == '\0' ? PPY_LOOP_SAMPLE : PPY_LOOP_SAMPLE_EST;
        smp->seq = (uint32_t)number(t, from, to, "seq", &ok);
        smp->t_us = (uint64_t)number(t, from, to, "t_us", &ok);
        smp->y = (int32_t)number(t, from, to, "y", &ok);
        smp->v_uv = (int32_t)number(t, from, to, "v_uv", &ok);
        smp->status = (uint16_t)number(t, from, to, "status", &ok);
        if (f->type == PPY_LOOP_SAMPLE_EST) {
            f->u.loop.theta[0] = real32(t, from, to, "theta0", &ok);
            f->u.loop.theta[1] = real32(t, from, to, "theta1", &ok);
            f->u.loop.theta[2] = real32(t, from, to, "theta2", &ok);
            f->u.loop.theta[3] = real32(t, from, to, "theta3", &ok);
            f->u.loop.trace_p = real32(t, from, to, "trace_p", &ok);
        }
    } else if (strcmp(kind, "loop-status") == 0) {
        f->type = PPY_LOOP_STATUS;
        f->u.status.state = (uint8_t)number(t, from, to, "state", &ok);
        f->u.status.reason = (uint8_t)number(t, from, to, "reason", &ok);
        f->u.status.oldest = (uint32_t)number(t, from, to, "oldest", &ok);
        f->u.status.next = (uint32_t)number(t, from, to, "next", &ok);
        f->u.status.link_loss_ms = (uint32_t)number(t, from, to, "link_loss_ms", &ok);
    } else if (strcmp(kind, "cal-get") == 0) {
        f->type = PPY_CAL_GET;
    } else if (strcmp(kind, "cal-set") == 0) {
        f->type = PPY_CAL_SET;
        ok = record_of(t, from, to, &f->u.cal_set);
    } else if (strcmp(kind, "test-hold") == 0) {
        f->type = PPY_TEST_HOLD;
        f->u.hold.v_uv = (int32_t)number(t, from, to, "v_uv", &ok);
        f->u.hold.ms = (uint32_t)number(t, from, to, "ms", &ok);
    } else if (strcmp(kind, "sense-every") == 0) {
        f->type = PPY_SENSE_EVERY;
        f->u.every = (uint16_t)number(t, from, to, "every", &ok);
    } else if (strcmp(kind, "cal-info") == 0) {
        f->type = PPY_CAL_INFO;
        f->u.cal_info.source = (uint8_t)number(t, from, to, "source", &ok);
        f->u.cal_info.layout = (uint8_t)number(t, from, to, "layout", &ok);
        f->u.cal_info.features = (uint8_t)number(t, from, to, "features", &ok);
        f->u.cal_info.seq = (uint32_t)number(t, from, to, "seq", &ok);
        ok = ok && record_of(t, from, to, &f->u.cal_info.rec);
    } else if (strcmp(kind, "sense") == 0) {
        f->type = PPY_SENSE;
        f->u.sense.origin = (uint8_t)number(t, from, to, "origin", &ok);
        f->u.sense.seq = (uint32_t)number(t, from, to, "seq", &ok);
        f->u.sense.elapsed_us = (uint32_t)number(t, from, to, "elapsed_us", &ok);
        f->u.sense.dac_code = (uint16_t)number(t, from, to, "dac_code", &ok);
        f->u.sense.v_cmd_uv = (int32_t)number(t, from, to, "v_cmd_uv", &ok);
        f->u.sense.v_sense_uv = (int32_t)number(t, from, to, "v_sense_uv", &ok);
        f->u.sense.i_sense_ua = (int32_t)number(t, from, to, "i_sense_ua", &ok);
        f->u.sense.flags = (uint8_t)number(t, from, to, "flags", &ok);
    } else if (strcmp(kind, "hold-end") == 0) {
        f->type = PPY_HOLD_END;
        f->u.hold_end.reason = (uint8_t)number(t, from, to, "reason", &ok);
        f->u.hold_end.about = (uint8_t)number(t, from, to, "about", &ok);
        f->u.hold_end.elapsed_us = (uint32_t)number(t, from, to, "elapsed_us", &ok);
    } else {
        return 0;
    }
    return ok;
}

/* Frames are equal when their payloads are. */
static int same_frame(const ppy_frame_t *a, const ppy_frame_t *b)
{
    uint8_t pa[PPY_MAX_PAYLOAD], pb[PPY_MAX_PAYLOAD];
    size_t na = ppy_frame_payload(a, pa), nb = ppy_frame_payload(b, pb);
    return na != 0 && na == nb && memcmp(pa, pb, na) == 0;
}

static int find(const tokens_t *t, const char *word)
{
    int i;
    for (i = 0; i < t->n; i++) {
        if (strcmp(t->tok[i], word) == 0) {
            return i;
        }
    }
    return -1;
}

static int find_prefix(const tokens_t *t, const char *prefix)
{
    int i;
    for (i = 0; i < t->n; i++) {
        if (strncmp(t->tok[i], prefix, strlen(prefix)) == 0) {
            return i;
        }
    }
    return -1;
}

static void do_crc(const tokens_t *t)
{
    uint8_t buf[MAX_BYTES];
    const char *ascii = field(t, 1, t->n, "ascii");
    long n;
    int ok = 1;
    uint32_t want = (uint32_t)number(t, 1, t->n, "crc", &ok);
    if (ascii) {
        n = (long)strlen(ascii);
        memcpy(buf, ascii, (size_t)n);
    } else {
        n = unhex(field(t, 1, t->n, "hex"), buf, sizeof buf);
    }
    check(ok && n >= 0 && ppy_crc32c(buf, (size_t)n) == want, "crc32c");
}

static void do_cobs(const tokens_t *t)
{
    uint8_t raw[MAX_BYTES], enc[MAX_BYTES], out[MAX_BYTES];
    long nr = unhex(field(t, 1, t->n, "raw"), raw, sizeof raw);
    long ne = unhex(field(t, 1, t->n, "enc"), enc, sizeof enc);
    size_t w;
    long d;
    if (nr < 0 || ne < 0) {
        fail("cobs: bad hex");
        return;
    }
    w = ppy_cobs_encode(raw, (size_t)nr, out, sizeof out);
    check(w == (size_t)ne && memcmp(out, enc, w) == 0, "cobs encode");
    d = ppy_cobs_decode(enc, (size_t)ne, out, sizeof out);
    check(d == nr && memcmp(out, raw, (size_t)nr) == 0, "cobs decode");
    /* Too small an output buffer is refused, never overrun. */
    if (ne > 1) {
        check(ppy_cobs_encode(raw, (size_t)nr, out, (size_t)ne - 1) == 0, "cobs encode cap");
    }
}

static void do_frame(const tokens_t *t)
{
    uint8_t want[MAX_BYTES], wire[PPY_MAX_WIRE];
    ppy_frame_t f, g;
    int at = find_prefix(t, "wire=");
    long n;
    size_t w;
    if (at < 0 || !frame_of(t, 1, at, &f)) {
        fail("frame: cannot parse");
        return;
    }
    n = unhex(t->tok[at] + 5, want, sizeof want);
    w = ppy_frame_encode(&f, wire);
    check(n > 0 && w == (size_t)n && memcmp(wire, want, w) == 0, "frame encode");
    check(n > 0 && ppy_frame_decode(want, (size_t)n - 1, &g, NULL, NULL) == 0 && same_frame(&f, &g),
          "frame decode");
}

/* Run bytes through the stream decoder; count frames and rejects, remember the last reject. */
static void run_stream(const uint8_t *b, long n, int *frames, int *rejects, int *last)
{
    ppy_rx_t rx;
    ppy_frame_t f;
    long i;
    ppy_rx_init(&rx);
    *frames = *rejects = 0;
    *last = 0;
    for (i = 0; i < n; i++) {
        int r = ppy_rx_push(&rx, b[i], &f);
        if (r == 1) {
            (*frames)++;
        } else if (r < 0) {
            (*rejects)++;
            *last = r;
        }
    }
}

static void do_reject(const tokens_t *t)
{
    uint8_t b[MAX_BYTES];
    long n = unhex(field(t, 1, t->n, "wire"), b, sizeof b);
    const char *why = field(t, 1, t->n, "why");
    int frames, rejects, last, want;
    if (n < 0 || !why) {
        fail("reject: cannot parse");
        return;
    }
    want = strcmp(why, "crc") == 0       ? PPY_REJ_CRC
           : strcmp(why, "cobs") == 0    ? PPY_REJ_COBS
           : strcmp(why, "short") == 0   ? PPY_REJ_SHORT
           : strcmp(why, "long") == 0    ? PPY_REJ_TOO_LONG
           : strcmp(why, "unknown") == 0 ? PPY_REJ_UNKNOWN
           : strcmp(why, "length") == 0  ? PPY_REJ_LENGTH
                                         : 0;
    run_stream(b, n, &frames, &rejects, &last);
    check(want != 0 && frames == 0 && rejects == 1 && last == want, "reject");
}

static void do_stream(const tokens_t *t)
{
    static uint8_t b[MAX_LINE];
    long n = unhex(field(t, 1, t->n, "hex"), b, sizeof b);
    int ok = 1, frames, rejects, last;
    long want_frames = (long)number(t, 1, t->n, "frames", &ok);
    long want_errors = (long)number(t, 1, t->n, "errors", &ok);
    run_stream(b, n, &frames, &rejects, &last);
    check(ok && n >= 0 && frames == want_frames && rejects == want_errors, "stream");
}

/* `dev-init`: a v1 device (ppy_device_t) — and, for every event but the frames of §14, the
 * LOOP device beside it, which must answer v1 exactly as v1 does. `dev-init-loop`: the LOOP
 * device alone, its ring of `ring=` samples. */
static ppy_device_t v1dev;
static ppy_ld_t dev; /* large (the ring): static */
static int dev_ready, dev_loop;

#define MAX_ANSWERS 16

typedef struct {
    ppy_frame_t f[MAX_ANSWERS];
    int n;
} answers_t;

static void add(answers_t *a, const ppy_frame_t *f)
{
    if (a->n < MAX_ANSWERS) {
        a->f[a->n++] = *f;
    }
}

/* The ring's samples from the cursor as far as `room` wire bytes take whole frames. */
static void transmit(ppy_ld_t *d, long long room, answers_t *a)
{
    ppy_frame_t f;
    uint8_t wire[PPY_MAX_WIRE];
    while (ppy_ld_pending(d, &f)) {
        long long n = (long long)ppy_frame_encode(&f, wire);
        if (n > room) {
            break;
        }
        room -= n;
        add(a, &f);
        ppy_ld_sent(d);
    }
}

static int is_loop_frame(uint8_t type)
{
    return (type >= PPY_CAPS && type <= PPY_SENSE_EVERY) ||
           (type >= PPY_CAPS_INFO && type <= PPY_HOLD_END);
}

/* `dev-init-cal`: the LOOP device with CAL (§15), the reference board's bounds and build
 * record (§15.1's table), features 3, and a store that succeeds (each record one sequence
 * number up, the range recomputed by §15.1's formula) until a `flash ok=0` event. */
static const ppy_cal_bounds_t REF_BOUNDS = {
    {0, 1, 1984, 2773230, 32256, 97686, 28672, 4782},
    {65520, 100000000, 2112, 2944770, 33280, 103730, 36864, 5286},
};
static const ppy_cal_record_t REF_BUILD = {0, 32686, 163810, 2048, 2859000, 32768, 100708, 32544, 5033};
static int flash_ok = 1;
static uint32_t flash_seq;

static int ref_store(void *ctx, const ppy_cal_record_t *r, uint32_t *seq, ppy_identity_t *id)
{
    int64_t lo = (63 - (int64_t)r->dac_zero_code) * (int64_t)r->dac_span_uv / 4096;
    int64_t hi = (4033 - (int64_t)r->dac_zero_code) * (int64_t)r->dac_span_uv / 4096;
    (void)ctx;
    if (!flash_ok) {
        return 0;
    }
    *seq = ++flash_seq;
    id->v_min_uv = (int32_t)(lo < -1600000 ? -1600000 : lo);
    id->v_max_uv = (int32_t)(hi > 1600000 ? 1600000 : hi);
    id->y_pm_per_count = r->y_pm_per_count;
    return 1;
}

/* One event on the v1 device (ld NULL) or the LOOP device; its answers, in order: a tick's or
 * a send's samples from the ring, then a tick's own answer. 0 on a parse error. */
static int run_event(ppy_device_t *v1, ppy_ld_t *ld, const tokens_t *t, int arrow, uint32_t now,
                     answers_t *a)
{
    const char *ev = t->tok[2];
    ppy_frame_t in, out, note;
    int ok = 1, got = 0;
    long long room = field(t, 3, arrow, "room") ? number(t, 3, arrow, "room", &ok) : (1LL << 62);
    a->n = 0;
    if (strcmp(ev, "rx") == 0) {
        if (!frame_of(t, 3, arrow, &in)) {
            return 0;
        }
        got = ld ? ppy_ld_on_frame(ld, now, &in, &out) : ppy_device_on_frame(v1, now, &in, &out);
        if (ld && ppy_ld_take_note(ld, &note)) {
            add(a, &note); /* a hold's HOLD_END comes before the frame's answer */
        }
    } else if (strcmp(ev, "flash") == 0) {
        flash_ok = (int)number(t, 3, arrow, "ok", &ok);
    } else if (strcmp(ev, "bad") == 0) {
        if (ld) {
            ppy_ld_on_bad_frame(ld);
        } else {
            ppy_device_on_bad_frame(v1);
        }
    } else if (strcmp(ev, "malformed") == 0) {
        uint8_t type = (uint8_t)number(t, 3, arrow, "kind", &ok);
        size_t len = (size_t)number(t, 3, arrow, "len", &ok);
        got = ld ? ppy_ld_on_malformed(ld, type, len, &out) : ppy_device_on_malformed(v1, type, len, &out);
        if (ld && ppy_ld_take_note(ld, &note)) {
            add(a, &note);
        }
    } else if (strcmp(ev, "tick") == 0) {
        int32_t y = (int32_t)number(t, 3, arrow, "y", &ok);
        int over = (int)number(t, 3, arrow, "over", &ok);
        if (ld) {
            got = ppy_ld_tick(ld, now, y, over, &out);
            transmit(ld, room, a);
        } else {
            got = ppy_device_tick(v1, now, y, over, &out);
        }
    } else if (strcmp(ev, "send") == 0) {
        if (ld) {
            transmit(ld, room, a);
        }
    } else if (strcmp(ev, "service") == 0) {
        got = ld ? ppy_ld_service(ld, now, &out) : ppy_device_service(v1, now, &out);
    } else if (strcmp(ev, "seek") == 0) {
        uint32_t seq = (uint32_t)number(t, 3, arrow, "seq", &ok);
        if (ld) {
            ppy_ld_seek_seq(ld, seq);
        } else {
            ppy_device_seek_seq(v1, seq);
        }
    } else if (strcmp(ev, "fault") == 0) {
        uint8_t code = (uint8_t)number(t, 3, arrow, "code", &ok);
        uint32_t detail = (uint32_t)number(t, 3, arrow, "detail", &ok);
        if (ld) {
            ppy_ld_fault(ld, code, detail, &out);
        } else {
            ppy_device_fault(v1, code, detail, &out);
        }
        got = 1;
    } else {
        return 0;
    }
    if (got) {
        add(a, &out);
    }
    return ok;
}

static int same_answers(const answers_t *a, const answers_t *b)
{
    int i;
    if (a->n != b->n) {
        return 0;
    }
    for (i = 0; i < a->n; i++) {
        if (!same_frame(&a->f[i], &b->f[i])) {
            return 0;
        }
    }
    return 1;
}

static void do_dev(const tokens_t *t)
{
    answers_t want, got;
    int arrow = find(t, "=>");
    int i, from;
    uint32_t now;
    ppy_frame_t in;
    if (!dev_ready || arrow < 3 || arrow + 1 >= t->n || strncmp(t->tok[1], "now=", 4) != 0) {
        fail("dev: cannot parse");
        return;
    }
    now = (uint32_t)strtoul(t->tok[1] + 4, NULL, 0);
    /* The answers: `none`, or frames separated by `;`. */
    want.n = 0;
    if (strcmp(t->tok[arrow + 1], "none") != 0) {
        for (from = arrow + 1, i = from; i <= t->n; i++) {
            if (i == t->n || strcmp(t->tok[i], ";") == 0) {
                if (want.n == MAX_ANSWERS || !frame_of(t, from, i, &want.f[want.n])) {
                    fail("dev: cannot parse the expected frame");
                    return;
                }
                want.n++;
                from = i + 1;
            }
        }
    }
    if (!dev_loop) {
        if (!run_event(&v1dev, NULL, t, arrow, now, &got)) {
            fail("dev: unknown event or missing field");
            return;
        }
        check(same_answers(&got, &want), "dev: wrong answer (v1 device)");
        /* The LOOP device answers v1 as v1 does. */
        if (strcmp(t->tok[2], "rx") == 0 && frame_of(t, 3, arrow, &in) && is_loop_frame(in.type)) {
            return;
        }
        if (run_event(NULL, &dev, t, arrow, now, &got)) {
            check(same_answers(&got, &want), "dev: wrong answer (the LOOP device in v1)");
        }
        return;
    }
    if (!run_event(NULL, &dev, t, arrow, now, &got)) {
        fail("dev: unknown event or missing field");
        return;
    }
    check(same_answers(&got, &want), "dev: wrong answer");
    if (!same_answers(&got, &want)) {
        for (i = 0; i < got.n; i++) {
            uint8_t p[PPY_MAX_PAYLOAD];
            size_t k, n = ppy_frame_payload(&got.f[i], p);
            printf("     got:");
            for (k = 0; k < n; k++) {
                printf(" %02x", p[k]);
            }
            printf("\n");
        }
    }
}

/* The device fed the wire bytes of the scenario's first HELLO answers with the ID frame. */
static void do_dev_wire_check(void)
{
    ppy_identity_t id;
    ppy_device_t d;
    ppy_rx_t rx;
    ppy_frame_t hello, out, back;
    uint8_t wire[PPY_MAX_WIRE];
    size_t n, i;
    int answers = 0;
    memset(&id, 0, sizeof id);
    id.version = 1;
    id.max_rate_hz = 1000;
    id.v_min_uv = -1;
    id.v_max_uv = 1;
    id.y_pm_per_count = 1;
    ppy_device_init(&d, &id);
    ppy_rx_init(&rx);
    memset(&hello, 0, sizeof hello);
    hello.type = PPY_HELLO;
    hello.u.version = 1;
    n = ppy_frame_encode(&hello, wire);
    /* Garbage first: the decoder must resync on the delimiter and note a bad frame. */
    ppy_device_rx_byte(&d, &rx, 0x42, 0, &out);
    ppy_device_rx_byte(&d, &rx, 0x00, 0, &out);
    for (i = 0; i < n; i++) {
        if (ppy_device_rx_byte(&d, &rx, wire[i], 0, &out)) {
            answers++;
        }
    }
    check(answers == 1 && out.type == PPY_ID && d.rx_error == 1, "device rx_byte path");
    n = ppy_frame_encode(&out, wire);
    check(n > 1 && ppy_frame_decode(wire, n - 1, &back, NULL, NULL) == 0 && same_frame(&out, &back),
          "ID round trip");
}

static int tokenize(char *line, tokens_t *t)
{
    char *hash = strchr(line, '#');
    char *p;
    if (hash) {
        *hash = '\0';
    }
    t->n = 0;
    for (p = strtok(line, " \t\r\n"); p; p = strtok(NULL, " \t\r\n")) {
        if (t->n == MAX_TOKENS) {
            return 0;
        }
        t->tok[t->n++] = p;
    }
    return 1;
}

int main(int argc, char **argv)
{
    const char *path = argc > 1 ? argv[1] : "firmware/test/vectors.txt";
    static char line[MAX_LINE * 3];
    FILE *f = fopen(path, "r");
    tokens_t t;
    int frames = 0, devs = 0;
    if (!f) {
        printf("cannot open %s\n", path);
        return 2;
    }
    while (fgets(line, sizeof line, f)) {
        line_no++;
        if (!tokenize(line, &t)) {
            fail("too many tokens");
            continue;
        }
        if (t.n == 0) {
            continue;
        }
        if (strcmp(t.tok[0], "crc32c") == 0) {
            do_crc(&t);
        } else if (strcmp(t.tok[0], "cobs") == 0) {
            do_cobs(&t);
        } else if (strcmp(t.tok[0], "frame") == 0 || strcmp(t.tok[0], "frame-cal") == 0) {
            do_frame(&t);
            frames++;
        } else if (strcmp(t.tok[0], "reject") == 0) {
            do_reject(&t);
        } else if (strcmp(t.tok[0], "stream") == 0) {
            do_stream(&t);
        } else if (strcmp(t.tok[0], "dev-init") == 0 || strcmp(t.tok[0], "dev-init-loop") == 0 ||
                   strcmp(t.tok[0], "dev-init-cal") == 0) {
            ppy_identity_t id;
            int ok = 1;
            dev_loop = t.tok[0][8] != '\0';
            if (identity(&t, 1, t.n, &id)) {
                uint32_t ring = dev_loop ? (uint32_t)number(&t, 1, t.n, "ring", &ok) : PPY_LOOP_RING;
                ppy_device_init(&v1dev, &id);
                ppy_ld_init_ring(&dev, &id, ring);
                if (strcmp(t.tok[0], "dev-init-cal") == 0) {
                    flash_ok = 1;
                    flash_seq = 0;
                    ppy_ld_enable_cal(&dev, &REF_BOUNDS, &REF_BUILD, PPY_CAL_SOURCE_BUILD, 0,
                                      PPY_CAL_FEAT_VOLTAGE | PPY_CAL_FEAT_CURRENT, 5000, ref_store,
                                      NULL);
                }
                dev_ready = ok;
            }
            if (!dev_ready) {
                fail("dev-init: cannot parse");
            }
        } else if (strcmp(t.tok[0], "dev") == 0) {
            do_dev(&t);
            devs++;
        } else if (strcmp(t.tok[0], "dev-check") == 0) {
            int ok = 1;
            long long dac = number(&t, 1, t.n, "dac_uv", &ok);
            long long streaming = number(&t, 1, t.n, "streaming", &ok);
            int v1_ok = dev_loop || (ppy_device_dac_uv(&v1dev) == dac &&
                                     ppy_device_streaming(&v1dev) == streaming);
            check(ok && v1_ok && ppy_ld_dac_uv(&dev) == dac &&
                      ppy_device_streaming(&dev.dev) == streaming &&
                      (!field(&t, 1, t.n, "looping") ||
                       ppy_ld_looping(&dev) == number(&t, 1, t.n, "looping", &ok)),
                  "dev-check");
        } else {
            fail("unknown directive");
        }
    }
    fclose(f);
    line_no = 0;
    do_dev_wire_check();
    {
        static const uint8_t check_text[] = "123456789";
        check(ppy_crc32c(check_text, 9) == 0xE3069283u, "CRC-32C check value");
    }
    check(frames >= 11 && devs >= 40, "the vectors file has its frame and device sections");
    printf("%d passed, %d failed\n", passed, failed);
    return failed ? 1 : 0;
}
