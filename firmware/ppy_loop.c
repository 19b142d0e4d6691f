/*
 * Extension LOOP (docs/protocol.md §14), the device side (see ppy_loop.h): the v1 device with
 * the controller of ppy_control.c run at the sample tick, its ring and send cursor.
 */
#include "ppy_loop.h"

#include <string.h>

/* ---- parameters (§14.2) ---- */

static int param_known(uint32_t i)
{
    return i <= 5u || (i >= 10u && i <= 13u) || (i >= 20u && i <= 32u) ||
           (i >= 40u && i <= 43u) || (i >= 50u && i <= 53u) || (i >= 60u && i <= 84u);
}

/* An exact small integer (enums and counts are sent as exact doubles). -1 if not. */
static int as_int(double x, int lo, int hi)
{
    int i;
    if (!(x >= (double)lo && x <= (double)hi)) {
        return -1;
    }
    i = (int)x;
    return (double)i == x ? i : -1;
}

/* The first index of [lo, hi] not sent, or -1. */
static int missing(const ppy_ld_t *d, uint32_t lo, uint32_t hi)
{
    uint32_t i;
    for (i = lo; i <= hi; i++) {
        if (!d->param_set[i]) {
            return (int)i;
        }
    }
    return -1;
}

/* The index of a key ppy_loop_init refused (check_cfg's keys); for θ0 and fixed-mf's θ the
 * first element that fails the same test, for the reference 60 (as the Rust twin names it). */
static uint32_t index_of_key(const ppy_ld_t *d, const char *key)
{
    static const struct {
        const char *key;
        uint16_t index;
    } keys[] = {
        {"controller.kind", 0},
        {"experiment.output_filter_hz", 1},
        {"plant.sample_rate_hz", 1}, /* CONFIGURE's period is always in range; the filter's
                                        corner is what a rate limit would refuse */
        {"guard.v_limit", 2},
        {"guard.v_warn", 3},
        {"guard.above_warn_budget_s", 4},
        {"controller.reference_model.b1m", 10},
        {"controller.reference_model.b2m", 11},
        {"controller.reference_model.a1m", 12},
        {"controller.reference_model.a2m", 13},
        {"controller.estimator.beta", 20},
        {"controller.estimator.lambda1", 21},
        {"controller.estimator.lambda2", 22},
        {"controller.estimator.theta_min", 23},
        {"controller.estimator.theta_max", 24},
        {"controller.estimator.p0", 29},
        {"controller.estimator.bound", 30},
        {"controller.estimator.p_max", 31},
        {"controller.estimator.trace_max", 32},
        {"controller.pid.kp", 40},
        {"controller.pid.ki", 41},
        {"controller.pid.kd", 42},
        {"controller.pid.derivative_filter_hz", 43},
    };
    const ppy_loop_cfg_t *c = &d->cfg;
    uint32_t i;
    for (i = 0; i < sizeof keys / sizeof keys[0]; i++) {
        if (strcmp(key, keys[i].key) == 0) {
            return keys[i].index;
        }
    }
    if (strcmp(key, "controller.estimator.theta0") == 0) {
        for (i = 0; i < 4u; i++) {
            double x = c->estimator.theta0[i];
            if (!(x >= c->estimator.theta_min && x <= c->estimator.theta_max)) {
                return 25u + i;
            }
        }
        return 25u;
    }
    if (strcmp(key, "controller.fixed_mf.theta") == 0) {
        for (i = 0; i < 4u; i++) {
            if (!(c->fixed_theta[i] > 0.0 && c->fixed_theta[i] - c->fixed_theta[i] == 0.0)) {
                return 50u + i;
            }
        }
        return 50u;
    }
    if (strcmp(key, "experiment.reference") == 0) {
        return 60u; /* the reference as a whole (a missing term's value is named before) */
    }
    return 0xFFFFu;
}

/* The parameters as a ppy_loop_cfg_t and the loop set up at rest: -1, or the index refused. */
static int build_loop(ppy_ld_t *d)
{
    ppy_loop_cfg_t *c = &d->cfg;
    const double *p = d->param;
    int kind, m, n, i;
    double v_range;
    const char *bad;
    memset(c, 0, sizeof *c);
    if (!d->param_set[0]) {
        return 0;
    }
    kind = as_int(p[0], 0, 2);
    if (kind < 0) {
        return 0;
    }
    /* Every parameter the chosen kind uses must have been sent, but link_loss_s (default). */
    if ((m = missing(d, 1, 4)) >= 0 || (m = missing(d, 10, 13)) >= 0 ||
        (kind == 0 && (m = missing(d, 20, 32)) >= 0) || (kind == 1 && (m = missing(d, 40, 43)) >= 0) ||
        (kind == 2 && (m = missing(d, 50, 53)) >= 0) || (m = missing(d, 60, 60)) >= 0) {
        return m;
    }
    n = as_int(p[60], 1, PPY_REF_MAX_TERMS);
    if (n < 0) {
        return 60;
    }
    for (i = 0; i < n; i++) {
        uint32_t at = 61u + 3u * (uint32_t)i;
        int tk;
        if ((m = missing(d, at, at + 1u)) >= 0) {
            return m;
        }
        tk = as_int(p[at], 0, 1);
        if (tk < 0) {
            return (int)at;
        }
        if (tk == 1 && !d->param_set[at + 2u]) {
            return (int)at + 2;
        }
        c->terms[i].kind = tk == 0 ? PPY_TERM_STEP : PPY_TERM_SINE;
        c->terms[i].amp = p[at + 1u];
        c->terms[i].freq_hz = tk == 1 ? p[at + 2u] : 0.0;
    }
    c->n_terms = (uint32_t)n;
    c->kind = kind == 0 ? PPY_CTRL_ADAPTIVE : kind == 1 ? PPY_CTRL_PID : PPY_CTRL_FIXED_MF;
    c->sample_rate_hz = 1e6 / (double)ppy_device_period_us(&d->dev);
    c->output_filter_hz = p[1];
    c->v_limit = p[2];
    c->v_warn = p[3];
    c->above_warn_budget_s = p[4];
    /* The guard's clip must be one the output stage can drive: otherwise the loop would take
     * as applied a voltage the device clamps to something else. */
    /* In 64 bits: -INT32_MIN does not fit an int32 (an identity of the full range). */
    {
        int64_t below = -(int64_t)d->dev.id.v_min_uv;
        int64_t above = (int64_t)d->dev.id.v_max_uv;
        v_range = (double)(below < above ? below : above) * 1e-6;
    }
    if (!(c->v_limit <= v_range)) {
        return 2;
    }
    c->reference_model.b1m = p[10];
    c->reference_model.b2m = p[11];
    c->reference_model.a1m = p[12];
    c->reference_model.a2m = p[13];
    c->estimator.beta = p[20];
    c->estimator.lambda1 = p[21];
    c->estimator.lambda2 = p[22];
    c->estimator.theta_min = p[23];
    c->estimator.theta_max = p[24];
    for (i = 0; i < 4; i++) {
        c->estimator.theta0[i] = p[25 + i];
        c->fixed_theta[i] = p[50 + i];
    }
    c->estimator.p0 = p[29];
    if (kind == 0) {
        int b = as_int(p[30], 0, 1);
        if (b < 0) {
            return 30;
        }
        c->estimator.bound = b == 0 ? PPY_BOUND_STABILIZED : PPY_BOUND_TRACE;
    }
    c->estimator.p_max = p[31];
    c->estimator.trace_max = p[32];
    c->pid.kp = p[40];
    c->pid.ki = p[41];
    c->pid.kd = p[42];
    c->pid.derivative_filter_hz = p[43];
    if (d->param_set[5]) {
        if (!(p[5] >= 1.0 && p[5] <= 3600.0)) {
            return 5;
        }
        d->link_loss_us = (uint64_t)(p[5] * 1e6 + 0.5);
    } else {
        d->link_loss_us = (uint64_t)(PPY_LOOP_LINK_LOSS_DEFAULT_S * 1e6);
    }
    bad = ppy_loop_init(&d->loop, c);
    return bad == NULL ? -1 : (int)index_of_key(d, bad);
}

/* ---- the ring ---- */

/* The ring position of a held sample `back` samples before `next` (1 … held). */
static uint32_t ring_pos(const ppy_ld_t *d, uint32_t back)
{
    return (d->wpos + d->ring_n - back) % d->ring_n;
}

/* The θ̂ reports (seq a multiple of 10) in (s, e], e not before s: e/10 − s/10 without a wrap
 * of seq in between, and the multiples up to 2^32 − 1 and from 0 with one. */
static uint32_t reports_between(uint32_t s, uint32_t e)
{
    if (e >= s) {
        return e / 10u - s / 10u;
    }
    return (0xFFFFFFFFu / 10u - s / 10u) + e / 10u + 1u;
}

/* The slot of the θ̂ report of held sample s (seq a multiple of 10): the reports are written
 * in seq order, so it is the newest report's slot less the reports after s. */
static uint32_t est_slot(const ppy_ld_t *d, uint32_t s)
{
    uint32_t after = reports_between(s, d->next - 1u);
    return (d->est_w + d->est_n - 1u - after) % d->est_n;
}

static int in_ring(const ppy_ld_t *d, uint32_t seq)
{
    uint32_t back = d->next - seq;
    return back >= 1u && back <= d->held;
}

static uint32_t oldest(const ppy_ld_t *d)
{
    return d->next - d->held;
}

static void ring_put(ppy_ld_t *d, uint32_t t_lo, int32_t y, int32_t v_uv, uint16_t status,
                     const ppy_step_t *st)
{
    uint32_t seq = d->next;
    if (d->held == d->ring_n) {
        /* The oldest leaves the ring: if the cursor had not sent it, that sample is lost to
         * the host (it finds the gap, asks, and is told LOST). */
        if (d->cursor == oldest(d)) {
            d->cursor++;
        }
        if (d->acked == oldest(d)) {
            d->acked++; /* the window starts no earlier than the ring */
        }
        d->held--;
    }
    d->t_lo[d->wpos] = t_lo;
    d->y[d->wpos] = y;
    d->v_uv[d->wpos] = v_uv;
    d->status[d->wpos] = status;
    if (seq % 10u == 0u) {
        float *e = d->est[d->est_w];
        int i;
        for (i = 0; i < 4; i++) {
            e[i] = (float)st->theta[i];
        }
        e[4] = 0.0f;
        if (d->loop.kind == PPY_CTRL_ADAPTIVE) {
            for (i = 0; i < 4; i++) {
                e[4] += (float)d->loop.est.p[i][i];
            }
        }
        d->est_w = (d->est_w + 1u) % d->est_n;
    }
    d->wpos = (d->wpos + 1u) % d->ring_n;
    d->held++;
    d->next = seq + 1u;
}

int ppy_ld_pending(const ppy_ld_t *d, ppy_frame_t *out)
{
    uint32_t seq = d->cursor, pos, lo;
    if (!d->has_ring || !in_ring(d, seq) || seq - d->acked >= PPY_LOOP_WINDOW) {
        return 0;
    }
    pos = ring_pos(d, d->next - seq);
    memset(out, 0, sizeof *out);
    out->type = seq % 10u == 0u ? PPY_LOOP_SAMPLE_EST : PPY_LOOP_SAMPLE;
    out->u.loop.s.seq = seq;
    /* The newest sample's time is d->t_us; the ring spans far less than 2^32 µs. */
    lo = d->t_lo[ring_pos(d, 1u)];
    out->u.loop.s.t_us = d->t_us - (uint32_t)(lo - d->t_lo[pos]);
    out->u.loop.s.y = d->y[pos];
    out->u.loop.s.v_uv = d->v_uv[pos];
    out->u.loop.s.status = d->status[pos];
    if (out->type == PPY_LOOP_SAMPLE_EST) {
        const float *e = d->est[est_slot(d, seq)];
        out->u.loop.theta[0] = e[0];
        out->u.loop.theta[1] = e[1];
        out->u.loop.theta[2] = e[2];
        out->u.loop.theta[3] = e[3];
        out->u.loop.trace_p = e[4];
    }
    return 1;
}

void ppy_ld_sent(ppy_ld_t *d)
{
    if (d->has_ring && in_ring(d, d->cursor)) {
        d->cursor++;
    }
}

/* ---- the state machine ---- */

static int answer_error(ppy_frame_t *out, uint8_t code, uint8_t about, uint32_t detail)
{
    memset(out, 0, sizeof *out);
    out->type = PPY_ERROR;
    out->u.error.code = code;
    out->u.error.about = about;
    out->u.error.detail = detail;
    return 1;
}

static int answer_ack(ppy_frame_t *out, uint8_t of)
{
    memset(out, 0, sizeof *out);
    out->type = PPY_ACK;
    out->u.ack_of = of;
    return 1;
}

/* The loop ends: 0 V at once, the ring kept. */
static void end_loop(ppy_ld_t *d, uint8_t reason)
{
    d->looping = 0;
    d->dac_uv = 0;
    d->reason = reason;
}

static void forget_ring(ppy_ld_t *d)
{
    d->has_ring = 0;
    d->reason = PPY_LOOP_END_NONE;
    d->next = d->held = d->wpos = d->cursor = d->est_w = d->acked = 0;
}

void ppy_ld_init_ring(ppy_ld_t *d, const ppy_identity_t *id, uint32_t ring_samples)
{
    memset(d, 0, sizeof *d);
    ppy_device_init(&d->dev, id);
    d->mm_per_count = (double)id->y_pm_per_count * 1e-9;
    d->ring_n = ring_samples >= 1u && ring_samples <= PPY_LOOP_RING ? ring_samples : PPY_LOOP_RING;
    d->est_n = d->ring_n / 10u + 2u;
}

void ppy_ld_init(ppy_ld_t *d, const ppy_identity_t *id)
{
    ppy_ld_init_ring(d, id, PPY_LOOP_RING);
}

/* now − then on the wrapping clock; 0 if then is (slightly) after now. */
static uint32_t elapsed_us(uint32_t now, uint32_t then)
{
    uint32_t e = now - then;
    return e > 0x7FFFFFFFu ? 0u : e;
}

static void feed_link(ppy_ld_t *d, uint32_t now_us)
{
    d->quiet_us = 0;
    d->quiet_from_us = now_us;
}

/* quiet_us: the host's silence up to this frame (the frame itself feeds the timer after). */
static void status_of(const ppy_ld_t *d, uint64_t quiet_us, ppy_frame_t *out)
{
    memset(out, 0, sizeof *out);
    out->type = PPY_LOOP_STATUS;
    out->u.status.state = (uint8_t)(d->looping ? PPY_LOOP_STATE_LOOPING
                                    : d->has_ring ? PPY_LOOP_STATE_ENDED
                                                  : PPY_LOOP_STATE_NONE);
    out->u.status.reason = d->reason;
    out->u.status.oldest = d->has_ring ? oldest(d) : 0u;
    out->u.status.next = d->has_ring ? d->next : 0u;
    if (d->looping) {
        uint64_t left = d->link_loss_us > quiet_us ? d->link_loss_us - quiet_us : 0u;
        out->u.status.link_loss_ms = (uint32_t)(left / 1000u);
    }
}

static int on_loop_ack(ppy_ld_t *d, const ppy_frame_t *in, ppy_frame_t *out)
{
    uint32_t next = in->u.loop_ack.next;
    if (!d->has_ring) {
        return 0;
    }
    /* `next` after the newest sample: nothing the device has; the cursor goes no further
     * than the newest. */
    if ((uint32_t)(next - d->next) < 0x80000000u && next != d->next) {
        next = d->next;
    }
    if (in->u.loop_ack.resend) {
        if (next == d->next || in_ring(d, next)) {
            d->cursor = d->acked = next;
            return 0;
        }
        d->cursor = d->acked = oldest(d);
        return answer_error(out, PPY_E_LOST, PPY_LOOP_ACK, oldest(d));
    }
    /* The host holds every sample before `next`: those it has been sent are forgotten (never
     * beyond the cursor: it cannot hold what was not sent), and the window starts there. */
    if ((uint32_t)(next - d->cursor) < 0x80000000u) {
        next = d->cursor;
    }
    if ((uint32_t)(next - oldest(d)) < 0x80000000u) {
        d->held = d->next - next;
        d->acked = next;
    }
    return 0;
}

void ppy_ld_enable_cal(ppy_ld_t *d, const ppy_cal_bounds_t *b, const ppy_cal_record_t *rec,
                       uint8_t source, uint32_t seq, uint8_t features, uint32_t hold_on_us,
                       ppy_cal_store_fn store, void *ctx)
{
    d->cal = 1;
    d->hold_on_us = hold_on_us;
    d->cal_bounds = *b;
    d->cal_rec = *rec;
    d->cal_source = source;
    d->cal_seq = seq;
    d->cal_features = features;
    d->cal_store = store;
    d->cal_ctx = ctx;
}

static void hold_end_frame(uint8_t reason, uint8_t about, uint32_t elapsed, ppy_frame_t *out)
{
    memset(out, 0, sizeof *out);
    out->type = PPY_HOLD_END;
    out->u.hold_end.reason = reason;
    out->u.hold_end.about = about;
    out->u.hold_end.elapsed_us = elapsed;
}

/* The hold ends: 0 V at once (the board's stage then goes off STAGE_OFF_MS later). */
static void end_hold(ppy_ld_t *d, uint32_t now_us, uint8_t reason, uint8_t about,
                     ppy_frame_t *out)
{
    d->holding = 0;
    d->hold_uv = 0;
    d->hold_on = 0;
    hold_end_frame(reason, about, now_us - d->hold_t0_us, out);
}

void ppy_ld_sense_frame(uint8_t origin, uint32_t seq, uint32_t elapsed_us, uint16_t dac_code,
                        int32_t v_cmd_uv, ppy_frame_t *out)
{
    memset(out, 0, sizeof *out);
    out->type = PPY_SENSE;
    out->u.sense.origin = origin;
    out->u.sense.seq = seq;
    out->u.sense.elapsed_us = elapsed_us;
    out->u.sense.dac_code = dac_code;
    out->u.sense.v_cmd_uv = v_cmd_uv;
    out->u.sense.v_sense_uv = PPY_SENSE_NONE;
    out->u.sense.i_sense_ua = PPY_SENSE_NONE;
}

/* A frame whose CRC holds, other than HEARTBEAT, ends a hold; its HOLD_END goes first. */
static void frame_ends_hold(ppy_ld_t *d, uint32_t now_us, uint8_t type)
{
    if (d->holding) {
        end_hold(d, now_us, PPY_HOLD_FRAME, type, &d->note);
        d->has_note = 1;
    }
}

static int cal_info(const ppy_ld_t *d, ppy_frame_t *out)
{
    memset(out, 0, sizeof *out);
    out->type = PPY_CAL_INFO;
    out->u.cal_info.source = d->cal_source;
    out->u.cal_info.layout = PPY_CAL_LAYOUT;
    out->u.cal_info.features = d->cal_features;
    out->u.cal_info.seq = d->cal_seq;
    out->u.cal_info.rec = d->cal_rec;
    return 1;
}

/* The frames of §15 on a CAL device; -1: not one of them (or no CAL). */
static int on_cal_frame(ppy_ld_t *d, uint32_t now_us, const ppy_frame_t *in, ppy_frame_t *out)
{
    int busy = d->looping || ppy_device_streaming(&d->dev);
    if (!d->cal) {
        return -1;
    }
    switch (in->type) {
    case PPY_CAL_GET:
        return cal_info(d, out);
    case PPY_CAL_SET: {
        ppy_identity_t id = d->dev.id;
        ppy_frame_t hello, ignored;
        uint32_t bad, seq = 0;
        if (busy) {
            return answer_error(out, PPY_E_BUSY, PPY_CAL_SET, 0);
        }
        bad = ppy_cal_check(&in->u.cal_set, &d->cal_bounds);
        if (bad != 0u) {
            return answer_error(out, PPY_E_BAD_VALUE, PPY_CAL_SET, bad);
        }
        if (d->cal_store == NULL || !d->cal_store(d->cal_ctx, &in->u.cal_set, &seq, &id)) {
            return answer_error(out, PPY_E_FLASH_FAILED, PPY_CAL_SET, 0);
        }
        d->cal_rec = in->u.cal_set;
        d->cal_source = PPY_CAL_SOURCE_STORED;
        d->cal_seq = seq;
        /* The session ends as at HELLO (the host's ID is out of date), with the new identity. */
        end_loop(d, PPY_LOOP_END_NONE);
        forget_ring(d);
        memset(d->param_set, 0, sizeof d->param_set);
        d->sense_every = 0;
        d->dev.id = id;
        d->mm_per_count = (double)id.y_pm_per_count * 1e-9;
        memset(&hello, 0, sizeof hello);
        hello.type = PPY_HELLO;
        hello.u.version = PPY_PROTOCOL_VERSION;
        (void)ppy_device_on_frame(&d->dev, now_us, &hello, &ignored);
        return answer_ack(out, PPY_CAL_SET);
    }
    case PPY_TEST_HOLD:
        if (busy) {
            return answer_error(out, PPY_E_BUSY, PPY_TEST_HOLD, 0);
        }
        if (in->u.hold.v_uv < d->dev.id.v_min_uv || in->u.hold.v_uv > d->dev.id.v_max_uv) {
            return answer_error(out, PPY_E_BAD_VALUE, PPY_TEST_HOLD, 1); /* never clamped */
        }
        if (in->u.hold.ms < 1u || in->u.hold.ms > PPY_HOLD_MAX_MS) {
            return answer_error(out, PPY_E_BAD_VALUE, PPY_TEST_HOLD, 5);
        }
        d->holding = 1;
        d->hold_uv = in->u.hold.v_uv;
        d->hold_us = in->u.hold.ms * 1000u;
        d->hold_t0_us = d->hold_host_us = d->hold_now_us = now_us;
        d->hold_next = 0;
        d->hold_on = 0;
        return answer_ack(out, PPY_TEST_HOLD);
    case PPY_SENSE_EVERY:
        if (in->u.every > PPY_SENSE_EVERY_MAX) {
            return answer_error(out, PPY_E_BAD_VALUE, PPY_SENSE_EVERY, 1);
        }
        d->sense_every = in->u.every;
        return answer_ack(out, PPY_SENSE_EVERY);
    default:
        return -1;
    }
}

int ppy_ld_holding(const ppy_ld_t *d)
{
    return d->holding;
}

int ppy_ld_take_note(ppy_ld_t *d, ppy_frame_t *out)
{
    if (!d->has_note) {
        return 0;
    }
    d->has_note = 0;
    *out = d->note;
    return 1;
}

int ppy_ld_sense_due(const ppy_ld_t *d, uint32_t seq)
{
    return d->cal && d->sense_every != 0u && seq % d->sense_every == 0u;
}

int ppy_ld_on_frame(ppy_ld_t *d, uint32_t now_us, const ppy_frame_t *in, ppy_frame_t *out)
{
    int busy = d->looping || ppy_device_streaming(&d->dev);
    uint64_t quiet_us = d->quiet_us;
    if (d->looping) {
        uint32_t e = now_us - d->quiet_from_us;
        quiet_us += e <= 0x7FFFFFFFu ? e : 0u;
    }
    if (in->type < 0x80u) {
        feed_link(d, now_us);
    }
    if (d->holding) {
        d->hold_host_us = d->hold_now_us = now_us; /* a valid host frame feeds the silence timer */
        if (in->type == PPY_HEARTBEAT) {
            return ppy_device_on_frame(&d->dev, now_us, in, out);
        }
        frame_ends_hold(d, now_us, in->type);
    }
    {
        int r = on_cal_frame(d, now_us, in, out);
        if (r >= 0) {
            return r;
        }
    }
    switch (in->type) {
    case PPY_HELLO:
        d->sense_every = 0;
        /* A new session: the loop, its ring and its parameters are forgotten. */
        end_loop(d, PPY_LOOP_END_NONE);
        forget_ring(d);
        memset(d->param_set, 0, sizeof d->param_set);
        return ppy_device_on_frame(&d->dev, now_us, in, out);
    case PPY_CONFIGURE:
    case PPY_START:
        if (d->looping) {
            return answer_error(out, PPY_E_BUSY, in->type, 0);
        }
        if (in->type == PPY_START && !busy && ppy_device_period_us(&d->dev) != 0u) {
            forget_ring(d);
        }
        return ppy_device_on_frame(&d->dev, now_us, in, out);
    case PPY_SET_VOLTAGE:
        if (d->looping) {
            return answer_error(out, PPY_E_BUSY, PPY_SET_VOLTAGE, 0);
        }
        return ppy_device_on_frame(&d->dev, now_us, in, out);
    case PPY_STOP:
        if (d->looping) {
            end_loop(d, PPY_LOOP_END_STOP);
        }
        return ppy_device_on_frame(&d->dev, now_us, in, out);
    case PPY_CAPS:
        memset(out, 0, sizeof *out);
        out->type = PPY_CAPS_INFO;
        out->u.caps.caps = PPY_LOOP_CAPS | (d->cal ? PPY_CAL_CAPS : 0u);
        out->u.caps.ring_samples = d->ring_n;
        out->u.caps.max_loop_rate_hz = PPY_LOOP_MAX_RATE_HZ;
        out->u.caps.n_params = PPY_LOOP_N_PARAMS;
        return 1;
    case PPY_LOOP_STATUS_Q:
        status_of(d, quiet_us, out);
        return 1;
    case PPY_LOOP_PARAM: {
        uint16_t i = in->u.param.index;
        if (busy) {
            return answer_error(out, PPY_E_BUSY, PPY_LOOP_PARAM, 0);
        }
        if (!param_known(i)) {
            return answer_error(out, PPY_E_BAD_PARAM, PPY_LOOP_PARAM, i);
        }
        d->param[i] = in->u.param.value;
        d->param_set[i] = 1;
        return answer_ack(out, PPY_LOOP_PARAM);
    }
    case PPY_LOOP_START: {
        int bad;
        if (busy) {
            return answer_error(out, PPY_E_BUSY, PPY_LOOP_START, 0);
        }
        if (ppy_device_period_us(&d->dev) == 0u) {
            return answer_error(out, PPY_E_NOT_CONFIGURED, PPY_LOOP_START, 0);
        }
        bad = build_loop(d);
        if (bad >= 0) {
            return answer_error(out, PPY_E_BAD_PARAM, PPY_LOOP_START, (uint32_t)bad);
        }
        forget_ring(d);
        d->has_ring = 1;
        d->looping = 1;
        d->dac_uv = 0;
        d->ticked = 0;
        d->t_us = 0;
        d->dev.rx_error = 0;
        feed_link(d, now_us);
        return answer_ack(out, PPY_LOOP_START);
    }
    case PPY_LOOP_ACK:
        return on_loop_ack(d, in, out);
    default:
        return ppy_device_on_frame(&d->dev, now_us, in, out);
    }
}

void ppy_ld_on_bad_frame(ppy_ld_t *d)
{
    ppy_device_on_bad_frame(&d->dev);
}

int ppy_ld_on_malformed(ppy_ld_t *d, uint8_t type, size_t len, ppy_frame_t *out)
{
    /* Its CRC holds: a host is there, and the hold ends as at any frame (§15.3). */
    frame_ends_hold(d, d->hold_now_us, type);
    return ppy_device_on_malformed(&d->dev, type, len, out);
}

int ppy_ld_rx_byte(ppy_ld_t *d, ppy_rx_t *rx, uint8_t byte, uint32_t now_us, ppy_frame_t *out)
{
    ppy_frame_t in;
    int r = ppy_rx_push(rx, byte, &in);
    if (r == 1) {
        return ppy_ld_on_frame(d, now_us, &in, out);
    }
    if (r == PPY_REJ_UNKNOWN || r == PPY_REJ_LENGTH) {
        return ppy_ld_on_malformed(d, rx->bad_type, rx->bad_len, out);
    }
    if (r < 0) {
        ppy_ld_on_bad_frame(d);
    }
    return 0;
}

int ppy_ld_service(ppy_ld_t *d, uint32_t now_us, ppy_frame_t *out)
{
    uint32_t e;
    if (d->holding) {
        uint32_t t = now_us - d->hold_t0_us;
        d->hold_now_us = now_us;
        if (t >= d->hold_us) {
            end_hold(d, now_us, PPY_HOLD_TIME, 0, out);
            return 1;
        }
        if (now_us - d->hold_host_us >= PPY_HOLD_SILENCE_US) {
            end_hold(d, now_us, PPY_HOLD_SILENCE, 0, out);
            return 1;
        }
        if (t >= d->hold_on_us) {
            d->hold_on = 1; /* the on-sequence is over: the hold's voltage */
        }
        if (t >= d->hold_next * PPY_HOLD_SENSE_US) {
            /* Every 10 ms from the ACK, numbered by its slot; a late one is not repeated. */
            int32_t v = ppy_ld_dac_uv(d);
            int64_t code = ppy_cal_code(&d->cal_rec, v);
            code = code < 0 ? 0 : code > 4095 ? 4095 : code;
            ppy_ld_sense_frame(PPY_SENSE_HOLD, t / PPY_HOLD_SENSE_US, t, (uint16_t)code, v, out);
            d->hold_next = t / PPY_HOLD_SENSE_US + 1u;
            return 1;
        }
        return 0;
    }
    if (!d->looping) {
        return ppy_device_service(&d->dev, now_us, out);
    }
    e = now_us - d->quiet_from_us;
    if (e <= 0x7FFFFFFFu) { /* a time before the last one (an ISR's instant) adds nothing */
        d->quiet_us += e;
        d->quiet_from_us = now_us;
    }
    if (d->quiet_us >= d->link_loss_us) {
        end_loop(d, PPY_LOOP_END_LINK_LOSS);
        return answer_error(out, PPY_E_LINK_LOSS, 0, (uint32_t)(d->quiet_us / 1000u));
    }
    return 0;
}

/* V to µV, rounded half away from zero; |v| ≤ v_limit ≤ 10 V. */
static int32_t to_uv(double v)
{
    double x = v * 1e6;
    return (int32_t)(x >= 0.0 ? x + 0.5 : x - 0.5);
}

int ppy_ld_tick(ppy_ld_t *d, uint32_t now_us, int32_t y, int overrange, ppy_frame_t *out)
{
    ppy_step_t st;
    uint16_t status = 0;
    int32_t v_uv;
    if (!d->looping) {
        return ppy_device_tick(&d->dev, now_us, y, overrange, out);
    }
    if (ppy_ld_service(d, now_us, out)) {
        return 1;
    }
    /* Device time as v1's (§5.3): t_0 = 0, then the sum of tick-to-tick differences. */
    if (d->ticked) {
        d->t_us += elapsed_us(now_us, d->last_tick_us);
    }
    d->ticked = 1;
    d->last_tick_us = now_us;
    ppy_loop_step(&d->loop, (double)y * d->mm_per_count, !overrange, &st);
    v_uv = to_uv((double)st.v);
    if (st.flags & PPY_CF_SATURATED) {
        status |= PPY_ST_CLAMPED;
    }
    if (st.flags & PPY_CF_P_BOUND) {
        status |= PPY_ST_P_BOUND;
    }
    if (st.flags & PPY_CF_ABOVE_WARN) {
        status |= PPY_ST_ABOVE_WARN;
    }
    if (d->dev.rx_error) {
        status |= PPY_ST_RX_ERROR;
        d->dev.rx_error = 0;
    }
    if (overrange) {
        status |= PPY_ST_OVERRANGE;
    }
    if (d->quiet_us > PPY_LOOP_QUIET_US) {
        status |= PPY_ST_HOST_QUIET;
    }
    d->dac_uv = v_uv;
    ring_put(d, now_us, y, v_uv, status, &st);
    if (st.budget_used_up) {
        /* The guard's budget: the sample goes out as computed, the output to 0 V at once. */
        end_loop(d, PPY_LOOP_END_BUDGET_STOP);
        return answer_error(out, PPY_E_BUDGET_STOP, 0, 0);
    }
    return 0;
}

void ppy_ld_fault(ppy_ld_t *d, uint8_t code, uint32_t detail, ppy_frame_t *out)
{
    if (d->holding) {
        (void)detail;
        end_hold(d, d->hold_now_us, PPY_HOLD_FAULT, (uint8_t)(code | 0x80u), out);
        return;
    }
    if (d->looping) {
        end_loop(d, PPY_LOOP_END_FAULT);
    }
    ppy_device_fault(&d->dev, code, detail, out);
}

void ppy_ld_seek_seq(ppy_ld_t *d, uint32_t seq)
{
    if (!d->looping) {
        ppy_device_seek_seq(&d->dev, seq);
        return;
    }
    d->next = d->cursor = d->acked = seq;
    d->held = 0;
}

int32_t ppy_ld_dac_uv(const ppy_ld_t *d)
{
    if (d->holding) {
        return d->hold_on ? d->hold_uv : 0;
    }
    return d->looping ? d->dac_uv : ppy_device_dac_uv(&d->dev);
}

int ppy_ld_looping(const ppy_ld_t *d)
{
    return d->looping;
}

int ppy_ld_active(const ppy_ld_t *d)
{
    return d->looping || ppy_device_streaming(&d->dev);
}

uint32_t ppy_ld_period_us(const ppy_ld_t *d)
{
    return ppy_device_period_us(&d->dev);
}
