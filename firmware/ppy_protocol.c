/*
 * ppybench serial DAQ, protocol v1 (document revision 1.2): the device side in portable C99 (see ppy_protocol.h).
 * The twin of src/plant/serial/{protocol,device}.rs; both follow firmware/test/vectors.txt.
 */
#include "ppy_protocol.h"

#include <string.h>

/* CRC-32C four bits at a time: 64 bytes of table, fast enough for 1 kHz on any MCU. */
static const uint32_t crc_nibble[16] = {
    0x00000000u, 0x105ec76fu, 0x20bd8edeu, 0x30e349b1u,
    0x417b1dbcu, 0x5125dad3u, 0x61c69362u, 0x7198540du,
    0x82f63b78u, 0x92a8fc17u, 0xa24bb5a6u, 0xb21572c9u,
    0xc38d26c4u, 0xd3d3e1abu, 0xe330a81au, 0xf36e6f75u,
};

uint32_t ppy_crc32c(const uint8_t *data, size_t len)
{
    uint32_t c = 0xFFFFFFFFu;
    size_t i;
    for (i = 0; i < len; i++) {
        c ^= data[i];
        c = (c >> 4) ^ crc_nibble[c & 15u];
        c = (c >> 4) ^ crc_nibble[c & 15u];
    }
    return c ^ 0xFFFFFFFFu;
}

size_t ppy_cobs_encode(const uint8_t *in, size_t len, uint8_t *out, size_t cap)
{
    size_t code_at = 0, n = 1, i;
    uint8_t code = 1;
    if (cap < 1) {
        return 0;
    }
    for (i = 0; i < len; i++) {
        if (in[i] != 0) {
            if (n >= cap) {
                return 0;
            }
            out[n++] = in[i];
            code++;
        }
        if (in[i] == 0 || code == 0xFF) {
            out[code_at] = code;
            code = 1;
            /* A block that ends exactly at the end of the data needs no further code. */
            if (in[i] != 0 && i + 1 == len) {
                return n;
            }
            if (n >= cap) {
                return 0;
            }
            code_at = n++;
        }
    }
    out[code_at] = code;
    return n;
}

long ppy_cobs_decode(const uint8_t *in, size_t len, uint8_t *out, size_t cap)
{
    size_t i = 0, n = 0, j;
    while (i < len) {
        size_t code = in[i];
        size_t end = i + code;
        if (code == 0 || end > len) {
            return -1;
        }
        for (j = i + 1; j < end; j++) {
            if (in[j] == 0 || n >= cap) {
                return -1;
            }
            out[n++] = in[j];
        }
        i = end;
        if (code < 0xFF && i < len) {
            if (n >= cap) {
                return -1;
            }
            out[n++] = 0;
        }
    }
    return (long)n;
}

int ppy_payload_len(uint8_t type)
{
    switch (type) {
    case PPY_HELLO: return 2;
    case PPY_CONFIGURE: return 5;
    case PPY_START: return 1;
    case PPY_STOP: return 1;
    case PPY_SET_VOLTAGE: return 9;
    case PPY_HEARTBEAT: return 5;
    case PPY_ID: return 37;
    case PPY_ACK: return 2;
    case PPY_SAMPLE: return 23;
    case PPY_HEARTBEAT_ECHO: return 5;
    case PPY_ERROR: return 7;
    case PPY_CAPS: return 1;
    case PPY_LOOP_PARAM: return 11;
    case PPY_LOOP_START: return 1;
    case PPY_LOOP_ACK: return 6;
    case PPY_LOOP_STATUS_Q: return 1;
    case PPY_CAPS_INFO: return 15;
    case PPY_LOOP_SAMPLE: return 23;
    case PPY_LOOP_SAMPLE_EST: return 43;
    case PPY_LOOP_STATUS: return 15;
    case PPY_CAL_GET: return 1;
    case PPY_CAL_SET: return 35;
    case PPY_TEST_HOLD: return 9;
    case PPY_SENSE_EVERY: return 3;
    case PPY_CAL_INFO: return 42;
    case PPY_SENSE: return 25;
    case PPY_HOLD_END: return 7;
    default: return -1;
    }
}

static void put_u16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
}

static void put_u32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
    p[2] = (uint8_t)(v >> 16);
    p[3] = (uint8_t)(v >> 24);
}

static void put_u64(uint8_t *p, uint64_t v)
{
    put_u32(p, (uint32_t)v);
    put_u32(p + 4, (uint32_t)(v >> 32));
}

static uint16_t get_u16(const uint8_t *p)
{
    return (uint16_t)(p[0] | (uint16_t)p[1] << 8);
}

static uint32_t get_u32(const uint8_t *p)
{
    return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}

static uint64_t get_u64(const uint8_t *p)
{
    return (uint64_t)get_u32(p) | (uint64_t)get_u32(p + 4) << 32;
}

/* IEEE 754 values as their bit patterns (both ends of the link are IEEE 754 machines). */
static uint64_t bits_f64(double x)
{
    uint64_t b;
    memcpy(&b, &x, sizeof b);
    return b;
}

static uint32_t bits_f32(float x)
{
    uint32_t b;
    memcpy(&b, &x, sizeof b);
    return b;
}

static double f64_bits(uint64_t b)
{
    double x;
    memcpy(&x, &b, sizeof x);
    return x;
}

static float f32_bits(uint32_t b)
{
    float x;
    memcpy(&x, &b, sizeof x);
    return x;
}

static void put_sample(uint8_t *out, const ppy_sample_t *s)
{
    put_u32(out + 1, s->seq);
    put_u64(out + 5, s->t_us);
    put_u32(out + 13, (uint32_t)s->y);
    put_u32(out + 17, (uint32_t)s->v_uv);
    put_u16(out + 21, s->status);
}

/* Two's complement without relying on implementation-defined conversions. */
static int32_t as_i32(uint32_t v)
{
    if (v <= 0x7FFFFFFFu) {
        return (int32_t)v;
    }
    return (int32_t)(v - 0x80000000u) - (int32_t)0x7FFFFFFF - 1;
}

static void get_sample(const uint8_t *p, ppy_sample_t *s)
{
    s->seq = get_u32(p + 1);
    s->t_us = get_u64(p + 5);
    s->y = as_i32(get_u32(p + 13));
    s->v_uv = as_i32(get_u32(p + 17));
    s->status = get_u16(p + 21);
}

const uint8_t PPY_CAL_FIELD_OFFSET[PPY_CAL_N_FIELDS] = {5, 9, 13, 15, 19, 23, 27, 31};

int64_t ppy_cal_field(const ppy_cal_record_t *r, unsigned i)
{
    switch (i) {
    case 0: return r->y_zero;
    case 1: return r->y_pm_per_count;
    case 2: return r->dac_zero_code;
    case 3: return r->dac_span_uv;
    case 4: return r->vsense_zero;
    case 5: return r->vsense_nv_per_count;
    case 6: return r->isense_zero;
    default: return r->isense_na_per_count;
    }
}

uint32_t ppy_cal_check(const ppy_cal_record_t *r, const ppy_cal_bounds_t *b)
{
    unsigned i;
    for (i = 0; i < PPY_CAL_N_FIELDS; i++) {
        int64_t x = ppy_cal_field(r, i);
        if (x < b->lo[i] || x > b->hi[i]) {
            return PPY_CAL_FIELD_OFFSET[i];
        }
    }
    return 0;
}

int64_t ppy_cal_code(const ppy_cal_record_t *r, int32_t v_uv)
{
    int64_t num = (int64_t)v_uv * 4096;
    int64_t den = r->dac_span_uv > 0u ? (int64_t)r->dac_span_uv : 1;
    int64_t q = ((num < 0 ? -num : num) * 2 + den) / (2 * den);
    return (int64_t)r->dac_zero_code + (num < 0 ? -q : q);
}

void ppy_cal_record_put(uint8_t out[PPY_CAL_RECORD_LEN], const ppy_cal_record_t *r)
{
    put_u32(out, r->stamp);
    put_u32(out + 4, (uint32_t)r->y_zero);
    put_u32(out + 8, r->y_pm_per_count);
    put_u16(out + 12, r->dac_zero_code);
    put_u32(out + 14, r->dac_span_uv);
    put_u32(out + 18, (uint32_t)r->vsense_zero);
    put_u32(out + 22, r->vsense_nv_per_count);
    put_u32(out + 26, (uint32_t)r->isense_zero);
    put_u32(out + 30, r->isense_na_per_count);
}

void ppy_cal_record_get(const uint8_t in[PPY_CAL_RECORD_LEN], ppy_cal_record_t *r)
{
    r->stamp = get_u32(in);
    r->y_zero = as_i32(get_u32(in + 4));
    r->y_pm_per_count = get_u32(in + 8);
    r->dac_zero_code = get_u16(in + 12);
    r->dac_span_uv = get_u32(in + 14);
    r->vsense_zero = as_i32(get_u32(in + 18));
    r->vsense_nv_per_count = get_u32(in + 22);
    r->isense_zero = as_i32(get_u32(in + 26));
    r->isense_na_per_count = get_u32(in + 30);
}

size_t ppy_frame_payload(const ppy_frame_t *f, uint8_t out[PPY_MAX_PAYLOAD])
{
    int len = ppy_payload_len(f->type);
    if (len < 0) {
        return 0;
    }
    out[0] = f->type;
    switch (f->type) {
    case PPY_HELLO:
        out[1] = f->u.version;
        break;
    case PPY_CONFIGURE:
        put_u32(out + 1, f->u.period_us);
        break;
    case PPY_SET_VOLTAGE:
        put_u32(out + 1, f->u.set.seq);
        put_u32(out + 5, (uint32_t)f->u.set.v_uv);
        break;
    case PPY_HEARTBEAT:
    case PPY_HEARTBEAT_ECHO:
        put_u32(out + 1, f->u.nonce);
        break;
    case PPY_ID:
        out[1] = f->u.id.version;
        memcpy(out + 2, f->u.id.firmware, 3);
        memcpy(out + 5, f->u.id.serial, PPY_SERIAL_LEN);
        put_u32(out + 21, f->u.id.max_rate_hz);
        put_u32(out + 25, (uint32_t)f->u.id.v_min_uv);
        put_u32(out + 29, (uint32_t)f->u.id.v_max_uv);
        put_u32(out + 33, f->u.id.y_pm_per_count);
        break;
    case PPY_ACK:
        out[1] = f->u.ack_of;
        break;
    case PPY_SAMPLE:
        put_sample(out, &f->u.sample);
        break;
    case PPY_ERROR:
        out[1] = f->u.error.code;
        out[2] = f->u.error.about;
        put_u32(out + 3, f->u.error.detail);
        break;
    case PPY_LOOP_PARAM:
        put_u16(out + 1, f->u.param.index);
        put_u64(out + 3, bits_f64(f->u.param.value));
        break;
    case PPY_LOOP_ACK:
        put_u32(out + 1, f->u.loop_ack.next);
        out[5] = f->u.loop_ack.resend;
        break;
    case PPY_CAPS_INFO:
        put_u32(out + 1, f->u.caps.caps);
        put_u32(out + 5, f->u.caps.ring_samples);
        put_u32(out + 9, f->u.caps.max_loop_rate_hz);
        put_u16(out + 13, f->u.caps.n_params);
        break;
    case PPY_LOOP_SAMPLE_EST: {
        int i;
        for (i = 0; i < 4; i++) {
            put_u32(out + 23 + 4 * i, bits_f32(f->u.loop.theta[i]));
        }
        put_u32(out + 39, bits_f32(f->u.loop.trace_p));
        put_sample(out, &f->u.loop.s); /* the first 22 bytes of the body are a LOOP_SAMPLE's */
        break;
    }
    case PPY_LOOP_SAMPLE:
        put_sample(out, &f->u.loop.s);
        break;
    case PPY_LOOP_STATUS:
        out[1] = f->u.status.state;
        out[2] = f->u.status.reason;
        put_u32(out + 3, f->u.status.oldest);
        put_u32(out + 7, f->u.status.next);
        put_u32(out + 11, f->u.status.link_loss_ms);
        break;
    case PPY_CAL_SET:
        ppy_cal_record_put(out + 1, &f->u.cal_set);
        break;
    case PPY_TEST_HOLD:
        put_u32(out + 1, (uint32_t)f->u.hold.v_uv);
        put_u32(out + 5, f->u.hold.ms);
        break;
    case PPY_SENSE_EVERY:
        put_u16(out + 1, f->u.every);
        break;
    case PPY_CAL_INFO:
        out[1] = f->u.cal_info.source;
        out[2] = f->u.cal_info.layout;
        out[3] = f->u.cal_info.features;
        put_u32(out + 4, f->u.cal_info.seq);
        ppy_cal_record_put(out + 8, &f->u.cal_info.rec);
        break;
    case PPY_SENSE:
        out[1] = f->u.sense.origin;
        put_u32(out + 2, f->u.sense.seq);
        put_u32(out + 6, f->u.sense.elapsed_us);
        put_u16(out + 10, f->u.sense.dac_code);
        put_u32(out + 12, (uint32_t)f->u.sense.v_cmd_uv);
        put_u32(out + 16, (uint32_t)f->u.sense.v_sense_uv);
        put_u32(out + 20, (uint32_t)f->u.sense.i_sense_ua);
        out[24] = f->u.sense.flags;
        break;
    case PPY_HOLD_END:
        out[1] = f->u.hold_end.reason;
        out[2] = f->u.hold_end.about;
        put_u32(out + 3, f->u.hold_end.elapsed_us);
        break;
    default: /* START, STOP, CAPS, LOOP_START, LOOP_STATUS?, CAL_GET: the type byte alone */
        break;
    }
    return (size_t)len;
}

size_t ppy_frame_encode(const ppy_frame_t *f, uint8_t out[PPY_MAX_WIRE])
{
    uint8_t raw[PPY_MAX_PAYLOAD + 4];
    size_t n = ppy_frame_payload(f, raw), w;
    if (n == 0) {
        return 0;
    }
    put_u32(raw + n, ppy_crc32c(raw, n));
    w = ppy_cobs_encode(raw, n + 4, out, PPY_MAX_WIRE - 1);
    if (w == 0) {
        return 0;
    }
    out[w] = 0;
    return w + 1;
}

int ppy_frame_decode(const uint8_t *enc, size_t len, ppy_frame_t *f, uint8_t *bad_type,
                     size_t *bad_len)
{
    uint8_t p[PPY_MAX_ENCODED];
    long dn;
    size_t n;
    int want;
    if (len > PPY_MAX_ENCODED) {
        return PPY_REJ_TOO_LONG;
    }
    dn = ppy_cobs_decode(enc, len, p, sizeof p);
    if (dn < 0) {
        return PPY_REJ_COBS;
    }
    if (dn < 5) {
        return PPY_REJ_SHORT;
    }
    n = (size_t)dn - 4;
    if (get_u32(p + n) != ppy_crc32c(p, n)) {
        return PPY_REJ_CRC;
    }
    want = ppy_payload_len(p[0]);
    if (want < 0 || (size_t)want != n) {
        if (bad_type) {
            *bad_type = p[0];
        }
        if (bad_len) {
            *bad_len = n;
        }
        return want < 0 ? PPY_REJ_UNKNOWN : PPY_REJ_LENGTH;
    }
    memset(f, 0, sizeof *f);
    f->type = p[0];
    switch (p[0]) {
    case PPY_HELLO:
        f->u.version = p[1];
        break;
    case PPY_CONFIGURE:
        f->u.period_us = get_u32(p + 1);
        break;
    case PPY_SET_VOLTAGE:
        f->u.set.seq = get_u32(p + 1);
        f->u.set.v_uv = as_i32(get_u32(p + 5));
        break;
    case PPY_HEARTBEAT:
    case PPY_HEARTBEAT_ECHO:
        f->u.nonce = get_u32(p + 1);
        break;
    case PPY_ID:
        f->u.id.version = p[1];
        memcpy(f->u.id.firmware, p + 2, 3);
        memcpy(f->u.id.serial, p + 5, PPY_SERIAL_LEN);
        f->u.id.max_rate_hz = get_u32(p + 21);
        f->u.id.v_min_uv = as_i32(get_u32(p + 25));
        f->u.id.v_max_uv = as_i32(get_u32(p + 29));
        f->u.id.y_pm_per_count = get_u32(p + 33);
        break;
    case PPY_ACK:
        f->u.ack_of = p[1];
        break;
    case PPY_SAMPLE:
        get_sample(p, &f->u.sample);
        break;
    case PPY_ERROR:
        f->u.error.code = p[1];
        f->u.error.about = p[2];
        f->u.error.detail = get_u32(p + 3);
        break;
    case PPY_LOOP_PARAM:
        f->u.param.index = get_u16(p + 1);
        f->u.param.value = f64_bits(get_u64(p + 3));
        break;
    case PPY_LOOP_ACK:
        f->u.loop_ack.next = get_u32(p + 1);
        f->u.loop_ack.resend = p[5];
        break;
    case PPY_CAPS_INFO:
        f->u.caps.caps = get_u32(p + 1);
        f->u.caps.ring_samples = get_u32(p + 5);
        f->u.caps.max_loop_rate_hz = get_u32(p + 9);
        f->u.caps.n_params = get_u16(p + 13);
        break;
    case PPY_LOOP_SAMPLE_EST: {
        int i;
        for (i = 0; i < 4; i++) {
            f->u.loop.theta[i] = f32_bits(get_u32(p + 23 + 4 * i));
        }
        f->u.loop.trace_p = f32_bits(get_u32(p + 39));
        get_sample(p, &f->u.loop.s);
        break;
    }
    case PPY_LOOP_SAMPLE:
        get_sample(p, &f->u.loop.s);
        break;
    case PPY_LOOP_STATUS:
        f->u.status.state = p[1];
        f->u.status.reason = p[2];
        f->u.status.oldest = get_u32(p + 3);
        f->u.status.next = get_u32(p + 7);
        f->u.status.link_loss_ms = get_u32(p + 11);
        break;
    case PPY_CAL_SET:
        ppy_cal_record_get(p + 1, &f->u.cal_set);
        break;
    case PPY_TEST_HOLD:
        f->u.hold.v_uv = as_i32(get_u32(p + 1));
        f->u.hold.ms = get_u32(p + 5);
        break;
    case PPY_SENSE_EVERY:
        f->u.every = get_u16(p + 1);
        break;
    case PPY_CAL_INFO:
        f->u.cal_info.source = p[1];
        f->u.cal_info.layout = p[2];
        f->u.cal_info.features = p[3];
        f->u.cal_info.seq = get_u32(p + 4);
        ppy_cal_record_get(p + 8, &f->u.cal_info.rec);
        break;
    case PPY_SENSE:
        f->u.sense.origin = p[1];
        f->u.sense.seq = get_u32(p + 2);
        f->u.sense.elapsed_us = get_u32(p + 6);
        f->u.sense.dac_code = get_u16(p + 10);
        f->u.sense.v_cmd_uv = as_i32(get_u32(p + 12));
        f->u.sense.v_sense_uv = as_i32(get_u32(p + 16));
        f->u.sense.i_sense_ua = as_i32(get_u32(p + 20));
        f->u.sense.flags = p[24];
        break;
    case PPY_HOLD_END:
        f->u.hold_end.reason = p[1];
        f->u.hold_end.about = p[2];
        f->u.hold_end.elapsed_us = get_u32(p + 3);
        break;
    default: /* START, STOP, CAPS, LOOP_START, LOOP_STATUS?, CAL_GET */
        break;
    }
    return 0;
}

void ppy_rx_init(ppy_rx_t *rx)
{
    memset(rx, 0, sizeof *rx);
}

int ppy_rx_push(ppy_rx_t *rx, uint8_t byte, ppy_frame_t *out)
{
    int r;
    if (byte != 0) {
        if (rx->n < PPY_MAX_ENCODED) {
            rx->buf[rx->n++] = byte;
        } else {
            rx->overflow = 1;
        }
        return 0;
    }
    if (rx->overflow) {
        r = PPY_REJ_TOO_LONG;
    } else if (rx->n == 0) {
        r = 0; /* an empty frame: a delimiter sent to flush the line */
    } else {
        r = ppy_frame_decode(rx->buf, rx->n, out, &rx->bad_type, &rx->bad_len);
        if (r == 0) {
            r = 1;
        }
    }
    rx->n = 0;
    rx->overflow = 0;
    return r;
}

/* now - then on the wrapping clock; 0 if then is (slightly) after now. */
static uint32_t elapsed_us(uint32_t now, uint32_t then)
{
    uint32_t d = now - then;
    return d > 0x7FFFFFFFu ? 0u : d;
}

static int error(ppy_frame_t *out, uint8_t code, uint8_t about, uint32_t detail)
{
    memset(out, 0, sizeof *out);
    out->type = PPY_ERROR;
    out->u.error.code = code;
    out->u.error.about = about;
    out->u.error.detail = detail;
    return 1;
}

static int ack(ppy_frame_t *out, uint8_t of)
{
    memset(out, 0, sizeof *out);
    out->type = PPY_ACK;
    out->u.ack_of = of;
    return 1;
}

static void go_idle(ppy_device_t *d)
{
    d->streaming = 0;
    d->dac_uv = 0;
    d->clamped = 0;
    d->wd_tripped = 0;
}

static uint32_t min_period_us(const ppy_identity_t *id)
{
    uint32_t p;
    if (id->max_rate_hz == 0) {
        return 0xFFFFFFFFu;
    }
    p = (1000000u + id->max_rate_hz - 1u) / id->max_rate_hz;
    return p < PPY_MIN_PERIOD_US ? PPY_MIN_PERIOD_US : p;
}

void ppy_device_init(ppy_device_t *d, const ppy_identity_t *id)
{
    memset(d, 0, sizeof *d);
    d->id = *id;
}

int ppy_device_on_frame(ppy_device_t *d, uint32_t now_us, const ppy_frame_t *in, ppy_frame_t *out)
{
    switch (in->type) {
    case PPY_HELLO:
        /* A HELLO opens a new session: whatever ran before stops. */
        go_idle(d);
        d->period_us = 0;
        memset(out, 0, sizeof *out);
        out->type = PPY_ID;
        out->u.id = d->id;
        return 1;
    case PPY_CONFIGURE:
        if (d->streaming) {
            return error(out, PPY_E_BUSY, PPY_CONFIGURE, 0);
        }
        if (in->u.period_us < min_period_us(&d->id) || in->u.period_us > PPY_MAX_PERIOD_US) {
            return error(out, PPY_E_BAD_RATE, PPY_CONFIGURE, in->u.period_us);
        }
        d->period_us = in->u.period_us;
        return ack(out, PPY_CONFIGURE);
    case PPY_START:
        if (d->streaming) {
            return error(out, PPY_E_BUSY, PPY_START, 0);
        }
        if (d->period_us == 0) {
            return error(out, PPY_E_NOT_CONFIGURED, PPY_START, 0);
        }
        go_idle(d);
        d->streaming = 1;
        d->seq = 0;
        d->t_us = 0;
        d->ticked = 0;
        d->answered = 0;
        d->rx_error = 0;
        d->last_cmd_us = now_us;
        return ack(out, PPY_START);
    case PPY_STOP:
        go_idle(d);
        return ack(out, PPY_STOP);
    case PPY_SET_VOLTAGE: {
        uint32_t seq = in->u.set.seq;
        int32_t v = in->u.set.v_uv;
        int32_t held;
        if (!d->streaming) {
            return error(out, PPY_E_NOT_STREAMING, PPY_SET_VOLTAGE, seq);
        }
        /* Sequence numbers wrap: compare them as wrapping differences. Not sent yet: at or
         * ahead of the next sequence number. */
        if (!d->ticked || (uint32_t)(seq - d->seq) < 0x80000000u) {
            return error(out, PPY_E_BAD_SEQUENCE, PPY_SET_VOLTAGE, seq);
        }
        if (d->answered && (uint32_t)(seq - d->last_answer) >= 0x80000000u) {
            /* Overtaken by a newer answer: the newest command wins. The same sequence
             * number as the answer held replaces it (the host's exit 0 V). */
            return 0;
        }
        held = v < d->id.v_min_uv ? d->id.v_min_uv : v > d->id.v_max_uv ? d->id.v_max_uv : v;
        d->dac_uv = held;
        d->clamped = held != v;
        d->answered = 1;
        d->last_answer = seq;
        d->last_cmd_us = now_us;
        d->wd_tripped = 0;
        return 0;
    }
    case PPY_HEARTBEAT:
        memset(out, 0, sizeof *out);
        out->type = PPY_HEARTBEAT_ECHO;
        out->u.nonce = in->u.nonce;
        return 1;
    default: {
        int len = ppy_payload_len(in->type);
        return error(out, PPY_E_BAD_FRAME, in->type, len < 0 ? 0u : (uint32_t)len);
    }
    }
}

void ppy_device_on_bad_frame(ppy_device_t *d)
{
    d->rx_error = 1;
}

int ppy_device_on_malformed(ppy_device_t *d, uint8_t type, size_t len, ppy_frame_t *out)
{
    (void)d;
    return error(out, PPY_E_BAD_FRAME, type, (uint32_t)len);
}

int ppy_device_rx_byte(ppy_device_t *d, ppy_rx_t *rx, uint8_t byte, uint32_t now_us,
                       ppy_frame_t *out)
{
    ppy_frame_t in;
    int r = ppy_rx_push(rx, byte, &in);
    if (r == 1) {
        return ppy_device_on_frame(d, now_us, &in, out);
    }
    if (r == PPY_REJ_UNKNOWN || r == PPY_REJ_LENGTH) {
        return ppy_device_on_malformed(d, rx->bad_type, rx->bad_len, out);
    }
    if (r < 0) {
        ppy_device_on_bad_frame(d);
    }
    return 0;
}

int ppy_device_service(ppy_device_t *d, uint32_t now_us, ppy_frame_t *out)
{
    uint32_t quiet;
    if (!d->streaming) {
        return 0;
    }
    quiet = elapsed_us(now_us, d->last_cmd_us);
    if (quiet >= PPY_SILENCE_STOP_US) {
        go_idle(d);
        return error(out, PPY_E_WATCHDOG_STOP, 0, quiet / 1000u);
    }
    if (quiet >= PPY_WATCHDOG_US) {
        d->dac_uv = 0;
        d->clamped = 0;
        d->wd_tripped = 1;
    }
    return 0;
}

int ppy_device_tick(ppy_device_t *d, uint32_t now_us, int32_t y, int overrange, ppy_frame_t *out)
{
    uint16_t st = 0;
    if (ppy_device_service(d, now_us, out)) {
        return 1;
    }
    if (!d->streaming) {
        return 0;
    }
    /* 64-bit device time from the wrapping 32-bit clock: the sum of tick-to-tick
     * differences, each far below 2^31 us. */
    if (!d->ticked) {
        d->t_us = 0;
    } else {
        d->t_us += elapsed_us(now_us, d->last_tick_us);
        if (!(d->answered && d->last_answer == d->seq - 1u)) {
            st |= PPY_ST_STALE;
        }
    }
    d->ticked = 1;
    d->last_tick_us = now_us;
    if (d->wd_tripped) {
        st |= PPY_ST_WATCHDOG;
    }
    if (d->clamped) {
        st |= PPY_ST_CLAMPED;
    }
    if (d->rx_error) {
        st |= PPY_ST_RX_ERROR;
        d->rx_error = 0;
    }
    if (overrange) {
        st |= PPY_ST_OVERRANGE;
    }
    memset(out, 0, sizeof *out);
    out->type = PPY_SAMPLE;
    out->u.sample.seq = d->seq;
    out->u.sample.t_us = d->t_us;
    out->u.sample.y = y;
    out->u.sample.v_uv = d->dac_uv;
    out->u.sample.status = st;
    d->seq++;
    return 1;
}

void ppy_device_seek_seq(ppy_device_t *d, uint32_t seq)
{
    d->seq = seq;
}

void ppy_device_fault(ppy_device_t *d, uint8_t code, uint32_t detail, ppy_frame_t *out)
{
    go_idle(d);
    error(out, (uint8_t)(code | 0x80u), 0, detail);
}

int32_t ppy_device_dac_uv(const ppy_device_t *d)
{
    return d->dac_uv;
}

int ppy_device_streaming(const ppy_device_t *d)
{
    return d->streaming;
}

uint32_t ppy_device_period_us(const ppy_device_t *d)
{
    return d->period_us;
}
