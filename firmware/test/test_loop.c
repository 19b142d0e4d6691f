/*
 * Host-built unit tests of the LOOP extension's device side (firmware/ppy_loop.c) against
 * docs/protocol.md §14: one test or more for each row of §14.5's state table, the ring and its
 * send cursor, link loss, the guard's budget, and the loop's samples against ppy_loop_step run
 * directly on the same configuration (so the §14.2 index table is checked end to end).
 *
 *   test_loop
 *
 * Prints one line per failure and ends with "N passed, M failed"; exits 1 on any failure.
 */
#include "ppy_loop.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

static int passed, failed;
static const char *test_name;

#define CHECK(cond)                                                                              \
    do {                                                                                         \
        if (cond) {                                                                              \
            passed++;                                                                            \
        } else {                                                                                 \
            failed++;                                                                            \
            printf("FAIL %s, line %d: %s\n", test_name, __LINE__, #cond);                        \
        }                                                                                        \
    } while (0)

static const ppy_identity_t ID = {
    PPY_PROTOCOL_VERSION, {1, 2, 0}, "PPY-LOOP-TEST", 1000, -2000000, 2000000, 10000,
};

static ppy_ld_t D;     /* about 100 kB: static */
static ppy_frame_t A;  /* the last answer */
static uint32_t NOW;   /* the device's clock, µs */

/* ---- frames ---- */

static int rx(const ppy_frame_t *f)
{
    return ppy_ld_on_frame(&D, NOW, f, &A);
}

static int rx_type(uint8_t type)
{
    ppy_frame_t f;
    memset(&f, 0, sizeof f);
    f.type = type;
    return rx(&f);
}

static int rx_param(uint16_t index, double value)
{
    ppy_frame_t f;
    memset(&f, 0, sizeof f);
    f.type = PPY_LOOP_PARAM;
    f.u.param.index = index;
    f.u.param.value = value;
    return rx(&f);
}

static int rx_configure(uint32_t period_us)
{
    ppy_frame_t f;
    memset(&f, 0, sizeof f);
    f.type = PPY_CONFIGURE;
    f.u.period_us = period_us;
    return rx(&f);
}

static int rx_hello(void)
{
    ppy_frame_t f;
    memset(&f, 0, sizeof f);
    f.type = PPY_HELLO;
    f.u.version = 1;
    return rx(&f);
}

static int rx_ack(uint32_t next, int resend)
{
    ppy_frame_t f;
    memset(&f, 0, sizeof f);
    f.type = PPY_LOOP_ACK;
    f.u.loop_ack.next = next;
    f.u.loop_ack.resend = (uint8_t)resend;
    return rx(&f);
}

static int is_error(uint8_t code, uint8_t about, uint32_t detail)
{
    return A.type == PPY_ERROR && A.u.error.code == code && A.u.error.about == about &&
           A.u.error.detail == detail;
}

static int is_ack(uint8_t of)
{
    return A.type == PPY_ACK && A.u.ack_of == of;
}

static ppy_frame_t status(void)
{
    (void)rx_type(PPY_LOOP_STATUS_Q);
    return A;
}

/* ---- the configuration: batch one's profile values, sent by the §14.2 index table ---- */

static void batch_one(ppy_loop_cfg_t *c)
{
    memset(c, 0, sizeof *c);
    c->kind = PPY_CTRL_ADAPTIVE;
    c->sample_rate_hz = 1000.0;
    c->output_filter_hz = 30.0;
    c->v_limit = 1.6;
    c->v_warn = 1.5;
    c->above_warn_budget_s = 0.0;
    c->reference_model.b1m = 1.0;
    c->reference_model.b2m = 1.5;
    c->reference_model.a1m = 4.0;
    c->reference_model.a2m = 4.0;
    c->estimator.beta = 0.05;
    c->estimator.lambda1 = 4.0;
    c->estimator.lambda2 = 4.0;
    c->estimator.theta_min = 0.001;
    c->estimator.theta_max = 10000.0;
    c->estimator.theta0[0] = 4.0;
    c->estimator.theta0[1] = 2.0;
    c->estimator.theta0[2] = 1.0;
    c->estimator.theta0[3] = 3.0;
    c->estimator.p0 = 10000.0;
    c->estimator.bound = PPY_BOUND_STABILIZED;
    c->estimator.p_max = 500000.0;
    c->estimator.trace_max = 1000000.0;
    c->pid.kp = 6.0;
    c->pid.ki = 6.0;
    c->pid.kd = 0.02;
    c->pid.derivative_filter_hz = 30.0;
    c->fixed_theta[0] = 3.0;
    c->fixed_theta[1] = 5.0;
    c->fixed_theta[2] = 1.2;
    c->fixed_theta[3] = 2.4;
    c->n_terms = 2;
    c->terms[0].kind = PPY_TERM_SINE;
    c->terms[0].amp = 0.5;
    c->terms[0].freq_hz = 0.5;
    c->terms[1].kind = PPY_TERM_SINE;
    c->terms[1].amp = 0.5;
    c->terms[1].freq_hz = 0.1;
}

/* Every parameter of c; skip one index (-1: none). 1 if each was acknowledged. */
static int send_cfg(const ppy_loop_cfg_t *c, int skip, double link_loss_s)
{
    double v[PPY_LOOP_PARAM_SLOTS];
    int set[PPY_LOOP_PARAM_SLOTS];
    uint32_t i;
    int ok = 1;
    memset(set, 0, sizeof set);
#define P(i_, x_) (v[i_] = (x_), set[i_] = 1)
    P(0, (double)c->kind);
    P(1, c->output_filter_hz);
    P(2, c->v_limit);
    P(3, c->v_warn);
    P(4, c->above_warn_budget_s);
    if (link_loss_s > 0.0) {
        P(5, link_loss_s);
    }
    P(10, c->reference_model.b1m);
    P(11, c->reference_model.b2m);
    P(12, c->reference_model.a1m);
    P(13, c->reference_model.a2m);
    P(20, c->estimator.beta);
    P(21, c->estimator.lambda1);
    P(22, c->estimator.lambda2);
    P(23, c->estimator.theta_min);
    P(24, c->estimator.theta_max);
    for (i = 0; i < 4; i++) {
        P(25 + i, c->estimator.theta0[i]);
        P(50 + i, c->fixed_theta[i]);
    }
    P(29, c->estimator.p0);
    P(30, (double)c->estimator.bound);
    P(31, c->estimator.p_max);
    P(32, c->estimator.trace_max);
    P(40, c->pid.kp);
    P(41, c->pid.ki);
    P(42, c->pid.kd);
    P(43, c->pid.derivative_filter_hz);
    P(60, (double)c->n_terms);
    for (i = 0; i < c->n_terms && i < PPY_REF_MAX_TERMS; i++) {
        P(61 + 3 * i, (double)c->terms[i].kind);
        P(62 + 3 * i, c->terms[i].amp);
        P(63 + 3 * i, c->terms[i].freq_hz);
    }
#undef P
    for (i = 0; i < PPY_LOOP_PARAM_SLOTS; i++) {
        if (set[i] && (int)i != skip) {
            ok = ok && rx_param((uint16_t)i, v[i]) && is_ack(PPY_LOOP_PARAM);
        }
    }
    return ok;
}

/* HELLO, CONFIGURE at period_us: READY. */
static void ready(uint32_t period_us)
{
    ppy_ld_init(&D, &ID);
    NOW = 1000;
    (void)rx_hello();
    (void)rx_configure(period_us);
}

/* READY, c sent, LOOP_START acknowledged. */
static int looping(const ppy_loop_cfg_t *c, double link_loss_s)
{
    ready((uint32_t)(1e6 / c->sample_rate_hz + 0.5));
    return send_cfg(c, -1, link_loss_s) && rx_type(PPY_LOOP_START) && is_ack(PPY_LOOP_START) &&
           ppy_ld_looping(&D);
}

/* ---- a plant for the ticks: y' = (2 mm/V · v − y)/20 ms, 10 nm a count ---- */

static double plant_y_mm;

static int32_t plant_counts(void)
{
    return (int32_t)floor(plant_y_mm / 1e-5 + 0.5);
}

static void plant_hold(int32_t v_uv, double h)
{
    plant_y_mm += (2.0 * (double)v_uv * 1e-6 - plant_y_mm) * (1.0 - exp(-h / 0.02));
}

/* One tick at NOW with the plant's reading; the plant then holds what the device drives. */
static int tick(ppy_frame_t *out)
{
    int r = ppy_ld_tick(&D, NOW, plant_counts(), 0, out);
    plant_hold(ppy_ld_dac_uv(&D), (double)ppy_ld_period_us(&D) * 1e-6);
    NOW += ppy_ld_period_us(&D);
    return r;
}

/* Send what the window lets out, acknowledging nothing; how many. */
static uint32_t send_window(ppy_frame_t *last)
{
    uint32_t n = 0;
    while (ppy_ld_pending(&D, last)) {
        ppy_ld_sent(&D);
        n++;
    }
    return n;
}

/* As a host reads: every pending sample, a LOOP_ACK after each 100 (it feeds the link-loss
 * timer); how many. */
static uint32_t drain(ppy_frame_t *last)
{
    uint32_t n = 0;
    while (ppy_ld_pending(&D, last)) {
        ppy_ld_sent(&D);
        n++;
        if (n % 100u == 0u) {
            (void)rx_ack(last->u.loop.s.seq + 1u, 0);
        }
    }
    return n;
}

/* The status bits of the newest sample in the ring. */
static uint16_t newest_status(void)
{
    return D.status[(D.wpos + PPY_LOOP_RING - 1u) % PPY_LOOP_RING];
}

/* ---- the tests ---- */

static void test_caps(void)
{
    ppy_loop_cfg_t c;
    int i;
    test_name = "CAPS in any state";
    batch_one(&c);
    for (i = 0; i < 3; i++) {
        if (i == 0) {
            ppy_ld_init(&D, &ID);
        } else if (i == 1) {
            ready(1000);
        } else {
            CHECK(looping(&c, 0.0));
        }
        CHECK(rx_type(PPY_CAPS) == 1 && A.type == PPY_CAPS_INFO);
        CHECK(A.u.caps.caps == 1u && A.u.caps.max_loop_rate_hz == 1000u);
        /* At least 5 s at the fastest rate it announces. */
        CHECK(A.u.caps.ring_samples >= 5u * A.u.caps.max_loop_rate_hz);
        CHECK(A.u.caps.n_params == 56u);
    }
    CHECK(ppy_ld_looping(&D));
}

static void test_status(void)
{
    ppy_loop_cfg_t c;
    ppy_frame_t s, f;
    int k;
    test_name = "LOOP_STATUS? in any state";
    ppy_ld_init(&D, &ID);
    s = status();
    CHECK(s.type == PPY_LOOP_STATUS && s.u.status.state == 0 && s.u.status.reason == 0 &&
          s.u.status.oldest == 0 && s.u.status.next == 0 && s.u.status.link_loss_ms == 0);
    batch_one(&c);
    CHECK(looping(&c, 0.0));
    for (k = 0; k < 25; k++) {
        CHECK(tick(&f) == 0);
    }
    NOW += 500000; /* half a second without a host frame */
    CHECK(ppy_ld_service(&D, NOW, &f) == 0);
    s = status(); /* the time left as of this frame, which then feeds the timer */
    CHECK(s.u.status.state == 1 && s.u.status.reason == 0 && s.u.status.oldest == 0 &&
          s.u.status.next == 25 && s.u.status.link_loss_ms == 59475); /* 25 + 500 ms quiet */
    s = status();
    CHECK(s.u.status.link_loss_ms == 60000);
    (void)rx_type(PPY_STOP);
    s = status();
    CHECK(s.u.status.state == 2 && s.u.status.reason == PPY_LOOP_END_STOP &&
          s.u.status.next == 25 && s.u.status.link_loss_ms == 0);
}

static void test_params(void)
{
    static const uint16_t unknown[] = {6, 9, 14, 19, 33, 39, 44, 49, 54, 59, 85, 1000, 65535};
    ppy_loop_cfg_t c;
    unsigned i, known = 0;
    test_name = "LOOP_PARAM in IDLE, READY; unknown index; STREAMING, LOOPING";
    ppy_ld_init(&D, &ID);
    CHECK(rx_param(2, 1.6) && is_ack(PPY_LOOP_PARAM)); /* IDLE */
    for (i = 0; i < 100; i++) {
        if (rx_param((uint16_t)i, 0.0) && is_ack(PPY_LOOP_PARAM)) {
            known++;
        }
    }
    CHECK(known == 56u);
    for (i = 0; i < sizeof unknown / sizeof unknown[0]; i++) {
        CHECK(rx_param(unknown[i], 1.0) && is_error(PPY_E_BAD_PARAM, PPY_LOOP_PARAM, unknown[i]));
    }
    ready(1000);
    CHECK(rx_param(20, 0.05) && is_ack(PPY_LOOP_PARAM)); /* READY */
    CHECK(rx_type(PPY_START) && is_ack(PPY_START));        /* v1 streaming */
    CHECK(rx_param(20, 0.05) && is_error(PPY_E_BUSY, PPY_LOOP_PARAM, 0));
    batch_one(&c);
    CHECK(looping(&c, 0.0));
    CHECK(rx_param(20, 0.05) && is_error(PPY_E_BUSY, PPY_LOOP_PARAM, 0));
    CHECK(rx_param(7, 0.05) && is_error(PPY_E_BUSY, PPY_LOOP_PARAM, 0));
}

/* LOOP_START refused with the index `want` after sending c (skipping `skip`); still READY. */
static void refused(const ppy_loop_cfg_t *c, int skip, double link_loss_s, uint32_t want)
{
    ready(1000);
    CHECK(send_cfg(c, skip, link_loss_s));
    CHECK(rx_type(PPY_LOOP_START) && is_error(PPY_E_BAD_PARAM, PPY_LOOP_START, want));
    if (!is_error(PPY_E_BAD_PARAM, PPY_LOOP_START, want) && A.type == PPY_ERROR) {
        printf("     (got code %u detail %u, want %u, skip %d)\n", A.u.error.code, A.u.error.detail, want, skip);
    }
    CHECK(!ppy_ld_active(&D) && ppy_ld_dac_uv(&D) == 0 && status().u.status.state == 0);
    /* Nothing started: a v1 START is still taken, so the device is READY. */
    CHECK(rx_type(PPY_START) && is_ack(PPY_START));
}

static void test_loop_start(void)
{
    ppy_loop_cfg_t c, b;
    test_name = "LOOP_START in IDLE";
    batch_one(&b);
    ppy_ld_init(&D, &ID);
    CHECK(send_cfg(&b, -1, 0.0));
    CHECK(rx_type(PPY_LOOP_START) && is_error(PPY_E_NOT_CONFIGURED, PPY_LOOP_START, 0));
    CHECK(!ppy_ld_active(&D));

    test_name = "LOOP_START, parameters refused";
    refused(&b, 22, 0.0, 22);  /* missing: estimator.lambda2 */
    refused(&b, 0, 0.0, 0);    /* missing: controller.kind */
    refused(&b, 64, 0.0, 64);  /* missing: term 1's kind */
    c = b;
    c.estimator.beta = 0.0;
    refused(&c, -1, 0.0, 20);
    c = b;
    c.kind = (ppy_ctrl_kind_t)3;
    refused(&c, -1, 0.0, 0);
    c = b;
    c.estimator.theta0[2] = 1e-6; /* below theta_min */
    refused(&c, -1, 0.0, 27);
    c = b;
    c.v_limit = 2.5; /* beyond the device's ±2 V */
    c.v_warn = 2.0;
    refused(&c, -1, 0.0, 2);
    c = b;
    c.v_warn = 1.7; /* above v_limit */
    refused(&c, -1, 0.0, 3);
    refused(&b, -1, 0.5, 5);    /* link_loss_s below 1 s */
    refused(&b, -1, 3601.0, 5); /* and above 3600 */
    c = b;
    c.n_terms = 9;
    refused(&c, -1, 0.0, 60);
    c = b;
    c.terms[1].freq_hz = 600.0; /* above the Nyquist frequency of 1 kHz: the reference, 60 */
    refused(&c, -1, 0.0, 60);
    c = b;
    c.reference_model.a2m = 0.0;
    refused(&c, -1, 0.0, 13);
    c = b;
    c.kind = PPY_CTRL_PID;
    c.pid.derivative_filter_hz = 0.0;
    refused(&c, -1, 0.0, 43);
    c = b;
    c.kind = PPY_CTRL_FIXED_MF;
    c.fixed_theta[1] = -1.0;
    refused(&c, -1, 0.0, 51);
    /* A parameter the kind does not use is not needed: PID without the estimator's. */
    c = b;
    c.kind = PPY_CTRL_PID;
    ready(1000);
    CHECK(send_cfg(&c, 22, 0.0) && rx_type(PPY_LOOP_START) && is_ack(PPY_LOOP_START));

    test_name = "LOOP_START on a device of the full int32 range";
    {
        /* -INT32_MIN overflowed an int (UB; wrapped, the range came out negative and every
         * v_limit was refused). */
        ppy_identity_t wide = ID;
        wide.v_min_uv = INT32_MIN;
        wide.v_max_uv = INT32_MAX;
        ppy_ld_init(&D, &wide);
        NOW = 1000;
        (void)rx_hello();
        (void)rx_configure(1000);
        CHECK(send_cfg(&b, -1, 0.0) && rx_type(PPY_LOOP_START) && is_ack(PPY_LOOP_START));
    }

    test_name = "LOOP_START in READY";
    CHECK(looping(&b, 0.0));
    CHECK(ppy_ld_active(&D) && ppy_ld_dac_uv(&D) == 0);
    {
        ppy_frame_t f;
        CHECK(ppy_ld_pending(&D, &f) == 0); /* no sample before the first tick */
        CHECK(tick(&f) == 0);
        CHECK(ppy_ld_pending(&D, &f) && f.type == PPY_LOOP_SAMPLE_EST && f.u.loop.s.seq == 0 &&
              f.u.loop.s.t_us == 0);
    }

    test_name = "LOOP_START or START while STREAMING, LOOPING";
    CHECK(rx_type(PPY_LOOP_START) && is_error(PPY_E_BUSY, PPY_LOOP_START, 0));
    CHECK(rx_type(PPY_START) && is_error(PPY_E_BUSY, PPY_START, 0));
    CHECK(rx_configure(1000) && is_error(PPY_E_BUSY, PPY_CONFIGURE, 0));
    CHECK(ppy_ld_looping(&D));
    ready(1000);
    CHECK(send_cfg(&b, -1, 0.0));
    CHECK(rx_type(PPY_START) && is_ack(PPY_START));
    CHECK(rx_type(PPY_LOOP_START) && is_error(PPY_E_BUSY, PPY_LOOP_START, 0));
    CHECK(!ppy_ld_looping(&D) && ppy_ld_active(&D));
}

/* The sample tick: measure, step, drive, ring, sent from the cursor — the same voltages and
 * θ̂ as ppy_loop_step run on the same configuration and readings, for each kind. */
static void test_tick(void)
{
    static ppy_loop_t ref;
    ppy_loop_cfg_t c;
    ppy_frame_t f;
    ppy_step_t st;
    int kind, k, est = 0, same = 1, seq_ok = 1, theta_ok = 1, time_ok = 1, moved = 0;
    test_name = "LOOPING, sample tick";
    for (kind = 0; kind < 3; kind++) {
        batch_one(&c);
        c.kind = (ppy_ctrl_kind_t)kind;
        CHECK(looping(&c, 0.0));
        CHECK(ppy_loop_init(&ref, &c) == NULL);
        plant_y_mm = 0.0;
        NOW = 4294967296u - 2500u; /* the 32-bit µs clock wraps during the run */
        for (k = 0; k < 3000; k++) {
            int32_t y = plant_counts();
            CHECK(tick(&f) == 0);
            ppy_loop_step(&ref, (double)y * 1e-5, 1, &st);
            CHECK(ppy_ld_pending(&D, &f));
            ppy_ld_sent(&D);
            if (k % 50 == 0) {
                (void)rx_ack((uint32_t)k + 1u, 0);
            }
            seq_ok = seq_ok && f.u.loop.s.seq == (uint32_t)k && f.u.loop.s.y == y &&
                     f.type == (k % 10 == 0 ? PPY_LOOP_SAMPLE_EST : PPY_LOOP_SAMPLE);
            time_ok = time_ok && f.u.loop.s.t_us == (uint64_t)k * 1000u;
            same = same && f.u.loop.s.v_uv == (int32_t)floor(st.v * 1e6 + 0.5) &&
                   ppy_ld_dac_uv(&D) == f.u.loop.s.v_uv;
            moved = moved || f.u.loop.s.v_uv != 0;
            if (f.type == PPY_LOOP_SAMPLE_EST) {
                int i;
                est++;
                for (i = 0; i < 4; i++) {
                    theta_ok = theta_ok && f.u.loop.theta[i] == (float)st.theta[i];
                }
                if (kind == 0) {
                    float tr = (float)ref.est.p[0][0] + (float)ref.est.p[1][1] +
                               (float)ref.est.p[2][2] + (float)ref.est.p[3][3];
                    theta_ok = theta_ok && f.u.loop.trace_p == tr && tr > 0.0f;
                } else {
                    theta_ok = theta_ok && f.u.loop.trace_p == 0.0f;
                }
            }
        }
    }
    CHECK(seq_ok);
    CHECK(time_ok);
    CHECK(same);
    CHECK(moved);
    CHECK(theta_ok);
    CHECK(est == 900);
}

static void test_status_bits(void)
{
    ppy_loop_cfg_t c;
    ppy_frame_t f;
    int k, clamped = 0, bits_ok = 1;
    test_name = "LOOPING, status bits";
    batch_one(&c);
    c.kind = PPY_CTRL_PID; /* y_m to 1.1 mm: 0.56 V on the test plant, beyond 0.3 V */
    c.v_limit = 0.3;
    c.v_warn = 0.2;
    c.n_terms = 1;
    c.terms[0].kind = PPY_TERM_STEP;
    c.terms[0].amp = 3.0;
    CHECK(looping(&c, 0.0));
    ppy_ld_on_bad_frame(&D);
    CHECK(ppy_ld_tick(&D, NOW, 5, 1, &f) == 0);
    CHECK(ppy_ld_pending(&D, &f) && (f.u.loop.s.status & (PPY_ST_RX_ERROR | PPY_ST_OVERRANGE)) ==
                                        (PPY_ST_RX_ERROR | PPY_ST_OVERRANGE));
    ppy_ld_sent(&D);
    NOW += 1000;
    for (k = 0; k < 3000; k++) {
        CHECK(tick(&f) == 0);
        CHECK(ppy_ld_pending(&D, &f));
        ppy_ld_sent(&D);
        if (k % 40 == 0) {
            (void)rx_ack(D.next, 0);
        }
        /* CLAMPED exactly where the guard clipped to ±0.3 V, ABOVE_WARN where |v| > 0.2 V. */
        clamped += (f.u.loop.s.status & PPY_ST_CLAMPED) != 0;
        bits_ok = bits_ok &&
                  ((f.u.loop.s.status & PPY_ST_CLAMPED) != 0) ==
                      (f.u.loop.s.v_uv == 300000 || f.u.loop.s.v_uv == -300000) &&
                  ((f.u.loop.s.status & PPY_ST_ABOVE_WARN) != 0) ==
                      (f.u.loop.s.v_uv > 200000 || f.u.loop.s.v_uv < -200000) &&
                  (f.u.loop.s.status & (PPY_ST_RX_ERROR | PPY_ST_OVERRANGE | PPY_ST_STALE |
                                        PPY_ST_WATCHDOG | PPY_ST_HOST_QUIET)) == 0;
    }
    CHECK(bits_ok);
    CHECK(clamped > 100);
    /* No host frame for 1.2 s: HOST_QUIET from the first tick more than 1 s after the last
     * frame; a HEARTBEAT clears it. */
    (void)rx_type(PPY_HEARTBEAT);
    for (k = 0; k < 1200; k++) {
        (void)tick(&f);
        CHECK(((newest_status() & PPY_ST_HOST_QUIET) != 0) == (k > 1000));
    }
    (void)rx_type(PPY_HEARTBEAT);
    CHECK(tick(&f) == 0);
    CHECK((newest_status() & PPY_ST_HOST_QUIET) == 0);
}

static void test_p_bound(void)
{
    ppy_loop_cfg_t c;
    ppy_frame_t f;
    int k, bound = 0;
    test_name = "LOOPING, P_BOUND";
    batch_one(&c);
    /* A constant reference excites nothing: P grows to its bound (the non-pe profile's case,
     * with a small bound to reach it within a few seconds). */
    c.n_terms = 1;
    c.terms[0].kind = PPY_TERM_STEP;
    c.terms[0].amp = 0.0;
    c.estimator.beta = 2.0;
    c.estimator.p0 = 100.0;
    c.estimator.p_max = 1000.0;
    CHECK(looping(&c, 0.0));
    for (k = 0; k < 5000; k++) {
        (void)tick(&f);
        if (ppy_ld_pending(&D, &f)) {
            bound += (f.u.loop.s.status & PPY_ST_P_BOUND) != 0;
            ppy_ld_sent(&D);
        }
        if (k % 40 == 0) {
            (void)rx_ack(D.next, 0);
        }
    }
    CHECK(bound > 0);
}

static void test_set_voltage_stop(void)
{
    ppy_loop_cfg_t c;
    ppy_frame_t f, set;
    int k;
    int32_t before;
    test_name = "LOOPING, SET_VOLTAGE";
    batch_one(&c);
    CHECK(looping(&c, 0.0));
    for (k = 0; k < 300; k++) {
        (void)tick(&f);
    }
    before = ppy_ld_dac_uv(&D);
    CHECK(before != 0);
    memset(&set, 0, sizeof set);
    set.type = PPY_SET_VOLTAGE;
    set.u.set.seq = 299;
    set.u.set.v_uv = 123;
    CHECK(rx(&set) && is_error(PPY_E_BUSY, PPY_SET_VOLTAGE, 0));
    CHECK(ppy_ld_dac_uv(&D) == before && ppy_ld_looping(&D));

    test_name = "LOOPING, STOP";
    CHECK(rx_type(PPY_STOP) && is_ack(PPY_STOP));
    CHECK(ppy_ld_dac_uv(&D) == 0 && !ppy_ld_active(&D)); /* 0 V at once */
    CHECK(tick(&f) == 0 && ppy_ld_dac_uv(&D) == 0);       /* and no more samples */
    /* The ring is kept: every sample is still there to send, then nothing more. */
    CHECK(drain(&f) == 300 && f.u.loop.s.seq == 299);
    CHECK(status().u.status.state == 2 && A.u.status.reason == PPY_LOOP_END_STOP);
    /* READY: CONFIGURE and a new LOOP_START are taken; the parameters were kept. */
    CHECK(rx_configure(1000) && is_ack(PPY_CONFIGURE));
    CHECK(rx_type(PPY_LOOP_START) && is_ack(PPY_LOOP_START));
    CHECK(status().u.status.state == 1 && A.u.status.next == 0);
}

static void test_link_loss(void)
{
    ppy_loop_cfg_t c;
    ppy_frame_t f, echo;
    int k, stopped = -1;
    test_name = "LOOPING, any valid host frame feeds the link-loss timer";
    batch_one(&c);
    CHECK(looping(&c, 2.0));
    for (k = 0; k < 5000 && stopped < 0; k++) {
        /* A host frame every 1.5 s: never 2 s without one. Line noise, a malformed frame
         * and a device's frame echoed back feed nothing. */
        if (k % 1500 == 1499) {
            (void)rx_type(PPY_LOOP_STATUS_Q);
        }
        if (k % 100 == 50) {
            ppy_ld_on_bad_frame(&D);
            (void)ppy_ld_on_malformed(&D, 0x7f, 3, &f);
            memset(&echo, 0, sizeof echo);
            echo.type = PPY_LOOP_SAMPLE;
            (void)ppy_ld_on_frame(&D, NOW, &echo, &f);
            CHECK(f.type == PPY_ERROR && f.u.error.code == PPY_E_BAD_FRAME);
        }
        if (tick(&f)) {
            stopped = k;
        }
        (void)send_window(&f);
    }
    /* Fed last at k = 4499 (its time 4499 ms after the first tick): 2 s later. */
    CHECK(stopped == -1);
    test_name = "LOOPING, link_loss_s without a valid host frame";
    for (k = 5000; k < 8000 && stopped < 0; k++) {
        if (k % 100 == 50) {
            ppy_ld_on_bad_frame(&D);
        }
        if (tick(&f)) {
            stopped = k;
        }
    }
    CHECK(stopped == 4499 + 2000);
    CHECK(f.type == PPY_ERROR && f.u.error.code == PPY_E_LINK_LOSS && f.u.error.detail == 2000);
    CHECK(ppy_ld_dac_uv(&D) == 0 && !ppy_ld_active(&D));
    CHECK(status().u.status.state == 2 && A.u.status.reason == PPY_LOOP_END_LINK_LOSS &&
          A.u.status.link_loss_ms == 0);
    CHECK(rx_type(PPY_LOOP_START) && is_ack(PPY_LOOP_START)); /* READY */

    /* The service between ticks strikes too, and link_loss_s beyond 2^31 µs (35.8 min) works:
     * 3600 s, with the main loop's service every 10 ms and no tick at all. */
    CHECK(looping(&c, 3600.0));
    for (k = 1; k <= 360000 && stopped != -2; k++) {
        NOW += 10000;
        if (ppy_ld_service(&D, NOW, &f)) {
            stopped = -2;
        }
    }
    CHECK(stopped == -2 && k - 1 == 360000);
    CHECK(f.u.error.code == PPY_E_LINK_LOSS && f.u.error.detail == 3600000);
    /* Default 60 s when link_loss_s was not sent. */
    CHECK(looping(&c, 0.0));
    for (k = 1; k <= 7000; k++) {
        NOW += 10000;
        if (ppy_ld_service(&D, NOW, &f)) {
            break;
        }
    }
    CHECK(k == 6000 && f.u.error.code == PPY_E_LINK_LOSS);
}

static void test_budget(void)
{
    ppy_loop_cfg_t c;
    ppy_frame_t f;
    int k, above = 0, stopped = -1;
    test_name = "LOOPING, time above v_warn beyond its budget";
    batch_one(&c);
    c.v_limit = 0.5;
    c.v_warn = 0.1;
    c.above_warn_budget_s = 0.05;
    c.n_terms = 1;
    c.terms[0].kind = PPY_TERM_STEP;
    c.terms[0].amp = 1.0;
    CHECK(looping(&c, 0.0));
    for (k = 0; k < 2000 && stopped < 0; k++) {
        if (tick(&f)) {
            stopped = k;
        }
        if (stopped < 0 && (ppy_ld_dac_uv(&D) > 100000 || ppy_ld_dac_uv(&D) < -100000)) {
            above++;
        }
    }
    /* 0.05 s is 50 samples above v_warn; the sum of 50 periods in floating point lands on
     * either side of it, so the 50th or the 51st stops, at once. */
    CHECK(stopped > 0 && (above == 49 || above == 50));
    CHECK(f.type == PPY_ERROR && f.u.error.code == PPY_E_BUDGET_STOP && f.u.error.about == 0 &&
          f.u.error.detail == 0);
    CHECK(ppy_ld_dac_uv(&D) == 0 && !ppy_ld_active(&D));
    drain(&f);
    /* The last sample goes out as computed (above v_warn); the output is at 0 V. */
    CHECK(f.u.loop.s.seq == (uint32_t)stopped && (f.u.loop.s.status & PPY_ST_ABOVE_WARN) &&
          (f.u.loop.s.v_uv > 100000 || f.u.loop.s.v_uv < -100000));
    CHECK(status().u.status.state == 2 && A.u.status.reason == PPY_LOOP_END_BUDGET_STOP);
}

static void test_fault(void)
{
    ppy_loop_cfg_t c;
    ppy_frame_t f;
    int k;
    test_name = "LOOPING, a board fault";
    batch_one(&c);
    CHECK(looping(&c, 0.0));
    for (k = 0; k < 300; k++) {
        (void)tick(&f);
    }
    CHECK(ppy_ld_dac_uv(&D) != 0);
    ppy_ld_fault(&D, PPY_E_SENSOR_FAULT, 7, &f);
    CHECK(f.type == PPY_ERROR && f.u.error.code == PPY_E_SENSOR_FAULT && f.u.error.detail == 7);
    CHECK(ppy_ld_dac_uv(&D) == 0 && !ppy_ld_active(&D));
    CHECK(status().u.status.state == 2 && A.u.status.reason == PPY_LOOP_END_FAULT);
    CHECK(rx_type(PPY_LOOP_START) && is_ack(PPY_LOOP_START)); /* READY */
}

static void test_ack_and_cursor(void)
{
    ppy_loop_cfg_t c;
    ppy_frame_t f;
    int k;
    uint32_t n;
    test_name = "IDLE, READY without a ring: LOOP_ACK";
    ppy_ld_init(&D, &ID);
    CHECK(rx_ack(0, 0) == 0 && rx_ack(5, 1) == 0 && !ppy_ld_pending(&D, &f));
    ready(1000);
    CHECK(rx_ack(0, 1) == 0 && !ppy_ld_pending(&D, &f));

    test_name = "the cursor waits for transmit room and never drops a sample";
    batch_one(&c);
    CHECK(looping(&c, 0.0));
    for (k = 0; k < 5000; k++) { /* 5 s without room */
        CHECK(tick(&f) == 0);
        if (k % 50 == 0) {
            (void)rx_ack(0, 0); /* the host is there but cannot take anything */
        }
    }
    CHECK(ppy_ld_pending(&D, &f) && f.u.loop.s.seq == 0);
    n = 0;
    while (ppy_ld_pending(&D, &f) && f.u.loop.s.seq == n) {
        ppy_ld_sent(&D);
        n++;
    }
    /* The window: 500 samples past the last acknowledged `next`, then the cursor waits for
     * the host; each LOOP_ACK lets the next ones out, in order, none missing. */
    CHECK(n == PPY_LOOP_WINDOW && !ppy_ld_pending(&D, &f));
    CHECK(rx_ack(200, 0) == 0 && send_window(&f) == 200 && f.u.loop.s.seq == 699);
    n = 700;
    while (n < 5000) {
        (void)rx_ack(n, 0);
        while (ppy_ld_pending(&D, &f) && f.u.loop.s.seq == n) {
            ppy_ld_sent(&D);
            n++;
        }
        if (f.u.loop.s.seq != n - 1u) {
            break;
        }
    }
    CHECK(n == 5000 && !ppy_ld_pending(&D, &f));

    test_name = "any: LOOP_ACK, resend 0";
    /* The host holds what it acknowledges: the ring forgets it (never beyond the cursor), the
     * cursor stays. */
    CHECK(status().u.status.next == 5000 && A.u.status.oldest < 4900);
    n = A.u.status.oldest; /* the last acknowledged */
    CHECK(rx_ack(n + 100u, 0) == 0 && status().u.status.oldest == n + 100u);
    CHECK(rx_ack(n, 0) == 0 && status().u.status.oldest == n + 100u); /* already forgotten */
    CHECK(rx_ack(7000, 0) == 0 && status().u.status.oldest == 5000 && !ppy_ld_pending(&D, &f));

    test_name = "any with a ring: LOOP_ACK, resend 1";
    for (k = 0; k < 2000; k++) {
        CHECK(tick(&f) == 0);
    }
    CHECK(send_window(&f) == PPY_LOOP_WINDOW && f.u.loop.s.seq == 5499);
    CHECK(rx_ack(5200, 1) == 0 && ppy_ld_pending(&D, &f) && f.u.loop.s.seq == 5200 &&
          f.type == PPY_LOOP_SAMPLE_EST);
    CHECK(drain(&f) == 1800 && f.u.loop.s.seq == 6999);
    /* The ring overruns after 6000 unsent samples: the oldest go, the cursor with them. */
    for (k = 0; k < 7000; k++) { /* no host at all: nothing acknowledged */
        CHECK(tick(&f) == 0);
    }
    CHECK(status().u.status.oldest == 8000 && A.u.status.next == 14000);
    CHECK(ppy_ld_pending(&D, &f) && f.u.loop.s.seq == 8000);
    CHECK(rx_ack(7500, 1) && is_error(PPY_E_LOST, PPY_LOOP_ACK, 8000));
    CHECK(ppy_ld_pending(&D, &f) && f.u.loop.s.seq == 8000 && f.type == PPY_LOOP_SAMPLE_EST);
    CHECK(send_window(&f) == PPY_LOOP_WINDOW);
    /* After the loop ends the ring still answers (a returning host fetches the tail). */
    (void)rx_type(PPY_STOP);
    CHECK(rx_ack(13000, 1) == 0 && drain(&f) == 1000 && f.u.loop.s.seq == 13999);
    CHECK(rx_ack(0, 1) && is_error(PPY_E_LOST, PPY_LOOP_ACK, 14000));
}

/* θ̂ reports across the wrap of seq, where multiples of 10 are 6 apart: each comes back with
 * its own θ̂ when the ring is read again. */
static void test_seq_wrap(void)
{
    static ppy_loop_t ref;
    static float theta_of[200];
    ppy_loop_cfg_t c;
    ppy_frame_t f;
    ppy_step_t st;
    int k, ok = 1, reports = 0;
    uint32_t first = 0xFFFFFFFFu - 88u; /* 4294967207: sample 3 is 4294967210 */
    test_name = "θ̂ across the wrap of seq";
    batch_one(&c);
    CHECK(looping(&c, 0.0));
    CHECK(ppy_loop_init(&ref, &c) == NULL);
    ppy_ld_seek_seq(&D, first);
    plant_y_mm = 0.0;
    for (k = 0; k < 200; k++) {
        int32_t y = plant_counts();
        (void)tick(&f);
        ppy_loop_step(&ref, (double)y * 1e-5, 1, &st);
        theta_of[k] = (float)st.theta[0];
    }
    CHECK(rx_ack(first, 1) == 0);
    for (k = 0; k < 200 && ppy_ld_pending(&D, &f); k++) {
        uint32_t seq = first + (uint32_t)k;
        ok = ok && f.u.loop.s.seq == seq &&
             f.type == (seq % 10u == 0u ? PPY_LOOP_SAMPLE_EST : PPY_LOOP_SAMPLE);
        if (f.type == PPY_LOOP_SAMPLE_EST) {
            reports++;
            ok = ok && f.u.loop.theta[0] == theta_of[k];
        }
        ppy_ld_sent(&D);
    }
    CHECK(ok && k == 200);
    /* 4294967210 … 4294967290 (9), then 0 … 110 (12). */
    CHECK(reports == 21);
}

static void test_hello_start_forget(void)
{
    ppy_loop_cfg_t c;
    ppy_frame_t f;
    int k;
    test_name = "HELLO forgets the loop, its ring and its parameters";
    batch_one(&c);
    CHECK(looping(&c, 0.0));
    for (k = 0; k < 300; k++) {
        (void)tick(&f);
    }
    CHECK(ppy_ld_dac_uv(&D) != 0);
    CHECK(rx_hello() && A.type == PPY_ID);
    CHECK(ppy_ld_dac_uv(&D) == 0 && !ppy_ld_active(&D) && !ppy_ld_pending(&D, &f));
    CHECK(status().u.status.state == 0 && A.u.status.next == 0);
    CHECK(rx_configure(1000) && rx_type(PPY_LOOP_START) &&
          is_error(PPY_E_BAD_PARAM, PPY_LOOP_START, 0));

    test_name = "START forgets the ring, keeps the parameters";
    CHECK(looping(&c, 0.0));
    for (k = 0; k < 30; k++) {
        (void)tick(&f);
    }
    (void)rx_type(PPY_STOP);
    CHECK(rx_type(PPY_START) && is_ack(PPY_START) && !ppy_ld_pending(&D, &f));
    CHECK(status().u.status.state == 0);
    CHECK(tick(&f) == 1 && f.type == PPY_SAMPLE && f.u.sample.seq == 0); /* v1 as ever */
    (void)rx_type(PPY_STOP);
    CHECK(rx_type(PPY_LOOP_START) && is_ack(PPY_LOOP_START));
}

/* Bytes on the wire through the stream decoder: a LOOP_PARAM answered, a torn frame noted as
 * RX_ERROR in the next loop sample, a good-CRC frame of a wrong length answered BAD_FRAME. */
static void test_wire(void)
{
    ppy_loop_cfg_t c;
    ppy_frame_t f, out;
    ppy_rx_t rx;
    uint8_t wire[PPY_MAX_WIRE];
    size_t n, i;
    int answers = 0;
    test_name = "bytes through ppy_ld_rx_byte";
    batch_one(&c);
    ready(1000);
    ppy_rx_init(&rx);
    memset(&f, 0, sizeof f);
    f.type = PPY_LOOP_PARAM;
    f.u.param.index = 21;
    f.u.param.value = 4.0;
    n = ppy_frame_encode(&f, wire);
    for (i = 0; i < n; i++) {
        answers += ppy_ld_rx_byte(&D, &rx, wire[i], NOW, &out);
    }
    CHECK(answers == 1 && out.type == PPY_ACK && out.u.ack_of == PPY_LOOP_PARAM);
    CHECK(D.param_set[21] && D.param[21] == 4.0);
    CHECK(looping(&c, 0.0));
    ppy_rx_init(&rx);
    /* A LOOP_ACK cut short by a flipped byte: no answer, RX_ERROR in the next sample. */
    memset(&f, 0, sizeof f);
    f.type = PPY_LOOP_ACK;
    n = ppy_frame_encode(&f, wire);
    wire[1] ^= 0x40;
    answers = 0;
    for (i = 0; i < n; i++) {
        answers += ppy_ld_rx_byte(&D, &rx, wire[i], NOW, &out);
    }
    CHECK(answers == 0);
    CHECK(tick(&out) == 0 && ppy_ld_pending(&D, &f) && (f.u.loop.s.status & PPY_ST_RX_ERROR));
    /* A CAPS with a byte too many (CRC good): BAD_FRAME about CAPS, detail its length. */
    {
        uint8_t raw[6] = {PPY_CAPS, 0x55, 0, 0, 0, 0};
        uint32_t crc = ppy_crc32c(raw, 2);
        raw[2] = (uint8_t)crc;
        raw[3] = (uint8_t)(crc >> 8);
        raw[4] = (uint8_t)(crc >> 16);
        raw[5] = (uint8_t)(crc >> 24);
        n = ppy_cobs_encode(raw, sizeof raw, wire, sizeof wire - 1u);
        wire[n++] = 0;
        answers = 0;
        for (i = 0; i < n; i++) {
            answers += ppy_ld_rx_byte(&D, &rx, wire[i], NOW, &out);
        }
        CHECK(answers == 1 && out.type == PPY_ERROR && out.u.error.code == PPY_E_BAD_FRAME &&
              out.u.error.about == PPY_CAPS && out.u.error.detail == 2);
    }
}

/* ---- extension CAL (§15) ---- */

/* The reference board's bounds (docs/protocol.md §15.1) and a store that can be made to fail. */
static const ppy_cal_bounds_t CAL_BOUNDS = {
    {0, 1, 1984, 2900000, 31736, 49400, 31736, 4780},
    {65520, 100000000, 2112, 3100000, 33784, 54600, 33784, 5290},
};
static const ppy_cal_record_t CAL_BUILD = {0, 32686, 163810, 2048, 3000000, 32760, 51975, 32760, 5035};
static int store_fails, stores;
static uint32_t store_seq;

static int test_store(void *ctx, const ppy_cal_record_t *r, uint32_t *seq, ppy_identity_t *id)
{
    (void)ctx;
    stores++;
    if (store_fails) {
        return 0;
    }
    *seq = ++store_seq;
    /* As the board does: the range from the new zero and span (§15.1's formula). */
    id->v_min_uv = (int32_t)((249 - (int64_t)r->dac_zero_code) * (int64_t)r->dac_span_uv / 4096);
    id->v_max_uv = (int32_t)((3847 - (int64_t)r->dac_zero_code) * (int64_t)r->dac_span_uv / 4096);
    id->y_pm_per_count = r->y_pm_per_count;
    return 1;
}

static void cal_device(void)
{
    ppy_ld_init(&D, &ID);
    ppy_ld_enable_cal(&D, &CAL_BOUNDS, &CAL_BUILD, PPY_CAL_SOURCE_BUILD, 0,
                      PPY_CAL_FEAT_VOLTAGE | PPY_CAL_FEAT_CURRENT, 5000, test_store, NULL);
    store_fails = stores = 0;
    store_seq = 0;
    NOW = 1000;
    (void)rx_hello();
}

static int rx_hold(int32_t v_uv, uint32_t ms)
{
    ppy_frame_t f;
    memset(&f, 0, sizeof f);
    f.type = PPY_TEST_HOLD;
    f.u.hold.v_uv = v_uv;
    f.u.hold.ms = ms;
    return rx(&f);
}

static int rx_cal_set(const ppy_cal_record_t *r)
{
    ppy_frame_t f;
    memset(&f, 0, sizeof f);
    f.type = PPY_CAL_SET;
    f.u.cal_set = *r;
    return rx(&f);
}

static int rx_every(uint16_t every)
{
    ppy_frame_t f;
    memset(&f, 0, sizeof f);
    f.type = PPY_SENSE_EVERY;
    f.u.every = every;
    return rx(&f);
}

static int service(ppy_frame_t *out)
{
    return ppy_ld_service(&D, NOW, out);
}

static void test_cal_without_cal(void)
{
    ppy_frame_t n;
    test_name = "CAL frames on a device without CAL";
    ready(1000);
    CHECK(rx_type(PPY_CAL_GET) && is_error(PPY_E_BAD_FRAME, PPY_CAL_GET, 1));
    CHECK(rx_hold(0, 10) && is_error(PPY_E_BAD_FRAME, PPY_TEST_HOLD, 9));
    CHECK(!ppy_ld_holding(&D) && !ppy_ld_take_note(&D, &n));
    CHECK(rx_type(PPY_CAPS) && A.u.caps.caps == PPY_LOOP_CAPS);
}

static void test_cal_get_set(void)
{
    ppy_cal_record_t r = CAL_BUILD;
    ppy_frame_t id;
    unsigned i;
    test_name = "CAL_GET and CAL_SET";
    cal_device();
    CHECK(rx_type(PPY_CAPS) && A.u.caps.caps == (PPY_LOOP_CAPS | PPY_CAL_CAPS));
    CHECK(rx_type(PPY_CAL_GET) && A.type == PPY_CAL_INFO && A.u.cal_info.source == 0 &&
          A.u.cal_info.seq == 0 && A.u.cal_info.layout == 1 && A.u.cal_info.features == 3 &&
          A.u.cal_info.rec.y_zero == 32686);
    /* Every field's bounds, in offset order: the first refused is named, nothing stored. */
    for (i = 0; i < PPY_CAL_N_FIELDS; i++) {
        ppy_cal_record_t bad = CAL_BUILD;
        switch (i) {
        case 0: bad.y_zero = 65521; break;
        case 1: bad.y_pm_per_count = 0; break;
        case 2: bad.dac_zero_code = 1983; break;
        case 3: bad.dac_span_uv = 3100001; break;
        case 4: bad.vsense_zero = 31735; break;
        case 5: bad.vsense_nv_per_count = 54601; break;
        case 6: bad.isense_zero = 33785; break;
        default: bad.isense_na_per_count = 4779; break;
        }
        bad.isense_na_per_count = i == 7 ? bad.isense_na_per_count : 6000; /* a later one too */
        CHECK(rx_cal_set(&bad) &&
              is_error(PPY_E_BAD_VALUE, PPY_CAL_SET, PPY_CAL_FIELD_OFFSET[i]));
    }
    CHECK(stores == 0);
    /* A write that fails: FLASH_FAILED, the record before in effect, the session kept. */
    (void)rx_configure(1000);
    store_fails = 1;
    r.dac_zero_code = 2051;
    CHECK(rx_cal_set(&r) && is_error(PPY_E_FLASH_FAILED, PPY_CAL_SET, 0));
    CHECK(rx_type(PPY_CAL_GET) && A.u.cal_info.source == 0 && A.u.cal_info.rec.dac_zero_code == 2048);
    CHECK(ppy_ld_period_us(&D) == 1000u);
    /* Written: ACK, in effect, the session ended (period forgotten), the next ID the new range. */
    store_fails = 0;
    r.stamp = 1798156800u;
    r.dac_span_uv = 2991000;
    r.y_pm_per_count = 150000;
    CHECK(rx_cal_set(&r) && is_ack(PPY_CAL_SET) && stores == 2);
    CHECK(ppy_ld_period_us(&D) == 0u);
    CHECK(rx_type(PPY_START) && is_error(PPY_E_NOT_CONFIGURED, PPY_START, 0));
    CHECK(rx_type(PPY_CAL_GET) && A.u.cal_info.source == 1 && A.u.cal_info.seq == 1 &&
          A.u.cal_info.rec.stamp == 1798156800u && A.u.cal_info.rec.dac_zero_code == 2051);
    CHECK(rx_hello() && A.type == PPY_ID);
    id = A;
    CHECK(id.u.id.v_min_uv == -1315864 && id.u.id.v_max_uv == 1311483 &&
          id.u.id.y_pm_per_count == 150000u);
    /* BUSY while streaming, nothing stored. */
    (void)rx_configure(1000);
    (void)rx_type(PPY_START);
    CHECK(rx_cal_set(&r) && is_error(PPY_E_BUSY, PPY_CAL_SET, 0) && stores == 2);
    CHECK(rx_hold(0, 100) && is_error(PPY_E_BUSY, PPY_TEST_HOLD, 0) && !ppy_ld_holding(&D));
}

static void test_hold_bounds_and_time(void)
{
    ppy_frame_t out, n;
    uint32_t senses = 0, last_seq = 0, t0;
    int ended = 0;
    test_name = "TEST_HOLD: range refused never clamped, ms bounded, ends at its time at 0 V";
    cal_device();
    CHECK(rx_hold(2000001, 100) && is_error(PPY_E_BAD_VALUE, PPY_TEST_HOLD, 1));
    CHECK(rx_hold(-2000001, 0) && is_error(PPY_E_BAD_VALUE, PPY_TEST_HOLD, 1)); /* v_uv first */
    CHECK(rx_hold(0, 0) && is_error(PPY_E_BAD_VALUE, PPY_TEST_HOLD, 5));
    CHECK(rx_hold(0, 5001) && is_error(PPY_E_BAD_VALUE, PPY_TEST_HOLD, 5));
    CHECK(!ppy_ld_holding(&D) && ppy_ld_dac_uv(&D) == 0);
    CHECK(rx_hold(2000000, 5000) && is_ack(PPY_TEST_HOLD) && ppy_ld_holding(&D));
    /* 0 V through the on-sequence (5 ms here), then the hold's voltage. */
    CHECK(ppy_ld_dac_uv(&D) == 0 && !ppy_ld_active(&D));
    /* 5 s with HEARTBEATs every 50 ms: SENSE every 10 ms, then HOLD_END TIME and 0 V. */
    t0 = NOW;
    while (!ended && NOW - t0 < 6000000u) {
        if ((NOW - t0) % 50000u == 0u) {
            CHECK(rx_type(PPY_HEARTBEAT) && A.type == PPY_HEARTBEAT_ECHO);
            CHECK(ppy_ld_holding(&D) && !ppy_ld_take_note(&D, &n));
        }
        while (service(&out)) {
            if (out.type == PPY_SENSE) {
                CHECK(out.u.sense.origin == 2 && out.u.sense.seq == senses &&
                      out.u.sense.elapsed_us == NOW - t0 &&
                      out.u.sense.v_cmd_uv == (senses == 0 ? 0 : 2000000) &&
                      out.u.sense.dac_code == (senses == 0 ? 2048 : 4095) && /* 2048 + 2731 */
                      out.u.sense.v_sense_uv == PPY_SENSE_NONE);
                CHECK(ppy_ld_dac_uv(&D) == (NOW - t0 < 5000u ? 0 : 2000000));
                last_seq = out.u.sense.seq;
                senses++;
            } else {
                CHECK(out.type == PPY_HOLD_END && out.u.hold_end.reason == PPY_HOLD_TIME &&
                      out.u.hold_end.elapsed_us == 5000000u && NOW - t0 == 5000000u);
                ended = 1;
            }
        }
        NOW += 1000;
    }
    CHECK(ended && !ppy_ld_holding(&D) && ppy_ld_dac_uv(&D) == 0);
    CHECK(senses == 500u && last_seq == 499u);
    CHECK(!service(&out));
}

static void test_hold_silence_frame_fault(void)
{
    ppy_frame_t out, n;
    uint32_t t0;
    test_name = "TEST_HOLD ends at 250 ms of silence, at any frame first, on a fault";
    cal_device();
    (void)rx_configure(2000); /* READY: the hold returns there */
    CHECK(rx_hold(-500000, 5000) && is_ack(PPY_TEST_HOLD));
    t0 = NOW;
    for (;;) {
        NOW += 1000;
        if (service(&out) && out.type == PPY_HOLD_END) {
            break;
        }
    }
    CHECK(out.u.hold_end.reason == PPY_HOLD_SILENCE && NOW - t0 == 250000u);
    CHECK(ppy_ld_dac_uv(&D) == 0 && ppy_ld_period_us(&D) == 2000u);
    /* A frame: HOLD_END (FRAME, about its type) first, then that frame's own answer. */
    CHECK(rx_hold(100000, 1000) && is_ack(PPY_TEST_HOLD));
    NOW += 30000;
    CHECK(rx_type(PPY_STOP) && is_ack(PPY_STOP));
    CHECK(ppy_ld_take_note(&D, &n) && n.type == PPY_HOLD_END &&
          n.u.hold_end.reason == PPY_HOLD_FRAME && n.u.hold_end.about == PPY_STOP &&
          n.u.hold_end.elapsed_us == 30000u);
    CHECK(!ppy_ld_take_note(&D, &n) && !ppy_ld_holding(&D) && ppy_ld_dac_uv(&D) == 0);
    /* START from the hold begun in READY starts the stream. */
    CHECK(rx_hold(100000, 1000) && is_ack(PPY_TEST_HOLD));
    CHECK(rx_type(PPY_START) && is_ack(PPY_START) && ppy_ld_active(&D));
    CHECK(ppy_ld_take_note(&D, &n) && n.u.hold_end.about == PPY_START);
    (void)rx_type(PPY_STOP);
    /* A frame answered BAD_FRAME ends it too; line noise does not. */
    CHECK(rx_hold(100000, 1000) && is_ack(PPY_TEST_HOLD));
    ppy_ld_on_bad_frame(&D);
    CHECK(ppy_ld_holding(&D));
    CHECK(ppy_ld_on_malformed(&D, 0x77, 3, &A) && is_error(PPY_E_BAD_FRAME, 0x77, 3));
    CHECK(ppy_ld_take_note(&D, &n) && n.u.hold_end.reason == PPY_HOLD_FRAME &&
          n.u.hold_end.about == 0x77 && !ppy_ld_holding(&D));
    /* Another TEST_HOLD ends this one and begins its own. */
    CHECK(rx_hold(100000, 1000) && rx_hold(-100000, 1000) && is_ack(PPY_TEST_HOLD));
    CHECK(ppy_ld_take_note(&D, &n) && n.u.hold_end.about == PPY_TEST_HOLD);
    CHECK(ppy_ld_holding(&D) && ppy_ld_dac_uv(&D) == 0); /* the new one's on-sequence */
    NOW += 5000;
    CHECK(!service(&out) || out.type == PPY_SENSE);
    CHECK(ppy_ld_dac_uv(&D) == -100000);
    /* A board fault: HOLD_END FAULT about the fatal code, 0 V. */
    ppy_ld_fault(&D, PPY_E_SENSOR_FAULT, 5, &out);
    CHECK(out.type == PPY_HOLD_END && out.u.hold_end.reason == PPY_HOLD_FAULT &&
          out.u.hold_end.about == PPY_E_SENSOR_FAULT && !ppy_ld_holding(&D) &&
          ppy_ld_dac_uv(&D) == 0);
    /* HELLO ends it and turns SENSE_EVERY off. */
    CHECK(rx_every(10) && is_ack(PPY_SENSE_EVERY) && ppy_ld_sense_due(&D, 20));
    CHECK(rx_hold(100000, 1000) && rx_hello() && A.type == PPY_ID);
    CHECK(ppy_ld_take_note(&D, &n) && n.u.hold_end.about == PPY_HELLO);
    CHECK(!ppy_ld_sense_due(&D, 20) && !ppy_ld_holding(&D));
}

static void test_sense_every(void)
{
    test_name = "SENSE_EVERY";
    cal_device();
    CHECK(rx_every(1001) && is_error(PPY_E_BAD_VALUE, PPY_SENSE_EVERY, 1));
    CHECK(!ppy_ld_sense_due(&D, 0));
    CHECK(rx_every(10) && is_ack(PPY_SENSE_EVERY));
    CHECK(ppy_ld_sense_due(&D, 0) && ppy_ld_sense_due(&D, 30) && !ppy_ld_sense_due(&D, 31));
    (void)rx_configure(1000);
    (void)rx_type(PPY_START);
    CHECK(rx_every(1) && is_ack(PPY_SENSE_EVERY) && ppy_ld_sense_due(&D, 7)); /* streaming too */
    CHECK(rx_every(0) && !ppy_ld_sense_due(&D, 0));
}

int main(void)
{
    test_caps();
    test_status();
    test_params();
    test_loop_start();
    test_tick();
    test_status_bits();
    test_p_bound();
    test_set_voltage_stop();
    test_link_loss();
    test_budget();
    test_fault();
    test_ack_and_cursor();
    test_seq_wrap();
    test_hello_start_forget();
    test_wire();
    test_cal_without_cal();
    test_cal_get_set();
    test_hold_bounds_and_time();
    test_hold_silence_frame_fault();
    test_sense_every();
    printf("test_loop: %d passed, %d failed\n", passed, failed);
    return failed ? 1 : 0;
}
