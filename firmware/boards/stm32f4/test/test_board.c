/*
 * Host unit tests of the STM32F4 port's hardware-independent parts: the ring buffers, the
 * sample-time latch, the fixed-point actuator of the loop-back build, the power stage's
 * enable sequencing and the timing statistics' spans, the DAC's code and clip with board.h's
 * stage, the reset cause and brown-out level, the sensor front end's range checks and faults.
 *   make -C firmware/boards/stm32f4 test
 */
#include "board.h"
#include "calrec.h"
#include "dac.h"
#include "frontend.h"
#include "fxplant.h"
#include "latch.h"
#include "ring.h"
#include "sense.h"
#include "span.h"
#include "power.h"
#include "stage.h"
#include "ppy_protocol.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static int failures, checks;

#define CHECK(cond)                                                                            \
    do {                                                                                       \
        checks++;                                                                              \
        if (!(cond)) {                                                                         \
            failures++;                                                                        \
            fprintf(stderr, "%s:%d: failed: %s\n", __FILE__, __LINE__, #cond);                \
        }                                                                                      \
    } while (0)

/* ------------------------------------------------------------------ ring */

static void test_ring_sizes(void)
{
    uint8_t mem[256];
    ppy_ring_t r;
    CHECK(!ppy_ring_init(&r, mem, 0));
    CHECK(!ppy_ring_init(&r, mem, 1));
    CHECK(!ppy_ring_init(&r, mem, 3));
    CHECK(!ppy_ring_init(&r, mem, 100));
    CHECK(ppy_ring_init(&r, mem, 2));
    CHECK(ppy_ring_init(&r, mem, 256));
    CHECK(ppy_ring_used(&r) == 0 && ppy_ring_free(&r) == 256);
}

static void test_ring_fifo_and_full(void)
{
    uint8_t mem[8], b = 0;
    ppy_ring_t r;
    unsigned i;
    CHECK(ppy_ring_init(&r, mem, sizeof mem));
    for (i = 0; i < 8; i++) {
        CHECK(ppy_ring_put(&r, (uint8_t)(10 + i)));
    }
    CHECK(!ppy_ring_put(&r, 99)); /* full: refused, counted, nothing overwritten */
    CHECK(r.dropped == 1);
    CHECK(ppy_ring_used(&r) == 8 && ppy_ring_free(&r) == 0);
    for (i = 0; i < 8; i++) {
        CHECK(ppy_ring_get(&r, &b) && b == 10 + i);
    }
    CHECK(!ppy_ring_get(&r, &b));
}

static void test_ring_put_all_is_all_or_nothing(void)
{
    uint8_t mem[16], frame[10], b;
    ppy_ring_t r;
    unsigned i;
    for (i = 0; i < sizeof frame; i++) {
        frame[i] = (uint8_t)(i + 1);
    }
    CHECK(ppy_ring_init(&r, mem, sizeof mem));
    CHECK(ppy_ring_put_all(&r, frame, sizeof frame));
    CHECK(!ppy_ring_put_all(&r, frame, sizeof frame)); /* 6 free: the frame is not cut */
    CHECK(ppy_ring_used(&r) == 10 && r.dropped == 10);
    CHECK(ppy_ring_put_all(&r, frame, 6)); /* exactly the room left */
    CHECK(ppy_ring_free(&r) == 0);
    for (i = 0; i < 10; i++) {
        CHECK(ppy_ring_get(&r, &b) && b == i + 1);
    }
    for (i = 0; i < 6; i++) {
        CHECK(ppy_ring_get(&r, &b) && b == i + 1);
    }
    CHECK(ppy_ring_put_all(&r, frame, 0)); /* nothing is always room */
}

static void test_ring_index_wrap(void)
{
    uint8_t mem[4], b;
    ppy_ring_t r;
    uint32_t i;
    CHECK(ppy_ring_init(&r, mem, sizeof mem));
    /* The free-running indices just short of 2^32: they wrap while the ring holds data. */
    r.head = r.tail = 0xFFFFFFFEu;
    for (i = 0; i < 4; i++) {
        CHECK(ppy_ring_put(&r, (uint8_t)(0xA0 + i)));
    }
    CHECK(r.head == 2u && ppy_ring_used(&r) == 4 && !ppy_ring_put(&r, 0));
    for (i = 0; i < 4; i++) {
        CHECK(ppy_ring_get(&r, &b) && b == 0xA0 + i);
    }
    CHECK(ppy_ring_used(&r) == 0);
}

/* ------------------------------------------------------------------ latch */

static void test_latch_stamps_timer_instants(void)
{
    ppy_latch_t l;
    ppy_latched_t s;
    ppy_latch_arm(&l, 5000, 1000);
    CHECK(!ppy_latch_take(&l, &s));
    /* The interrupt ran 3, 0 and 40 µs after the events, and once (clock rounding) 1 µs early. */
    CHECK(ppy_latch_isr(&l, 11, 0, 6003) == 3);
    CHECK(ppy_latch_isr(&l, -12, 1, 7000) == 0);
    CHECK(ppy_latch_isr(&l, 13, 0, 8040) == 40);
    CHECK(ppy_latch_isr(&l, 14, 0, 8999) == 0);
    CHECK(ppy_latch_take(&l, &s) && s.t_us == 6000 && s.y == 11 && !s.overrange &&
          s.missed_before == 0 && s.late_us == 3);
    CHECK(ppy_latch_take(&l, &s) && s.t_us == 7000 && s.y == -12 && s.overrange);
    CHECK(ppy_latch_take(&l, &s) && s.t_us == 8000 && s.late_us == 40);
    CHECK(ppy_latch_take(&l, &s) && s.t_us == 9000 && s.late_us == 0);
    CHECK(!ppy_latch_take(&l, &s));
}

static void test_latch_counts_what_it_could_not_keep(void)
{
    ppy_latch_t l;
    ppy_latched_t s;
    uint32_t i, k;
    ppy_latch_arm(&l, 0, 2000);
    /* The loop stalls for DEPTH + 3 events: the first DEPTH are kept, 3 are missed. */
    for (i = 0; i < PPY_LATCH_DEPTH + 3u; i++) {
        ppy_latch_isr(&l, (int32_t)i, 0, (i + 1u) * 2000u);
    }
    CHECK(l.missed_total == 3);
    for (i = 0; i < PPY_LATCH_DEPTH; i++) {
        CHECK(ppy_latch_take(&l, &s) && s.y == (int32_t)i && s.missed_before == 0);
    }
    /* The next reading says 3 went before it; their instants follow from its own. */
    k = PPY_LATCH_DEPTH + 3u;
    ppy_latch_isr(&l, 777, 0, (k + 1u) * 2000u);
    CHECK(ppy_latch_take(&l, &s) && s.y == 777 && s.missed_before == 3 &&
          s.t_us == (k + 1u) * 2000u);
    for (i = 1; i <= s.missed_before; i++) {
        CHECK(s.t_us - i * l.period_us == (k + 1u - i) * 2000u);
    }
    ppy_latch_isr(&l, 778, 0, (k + 2u) * 2000u);
    CHECK(ppy_latch_take(&l, &s) && s.missed_before == 0);
    /* Arming again forgets everything. */
    ppy_latch_arm(&l, 0, 1000);
    CHECK(!ppy_latch_take(&l, &s) && l.missed_total == 0);
}

static void test_latch_across_the_clock_wrap(void)
{
    ppy_latch_t l;
    ppy_latched_t s;
    ppy_latch_arm(&l, 0xFFFFF000u, 1000);
    ppy_latch_isr(&l, 1, 0, 0xFFFFF3E8u + 5u);
    ppy_latch_isr(&l, 2, 0, 0xFFFFF7D0u);
    ppy_latch_isr(&l, 3, 0, 0xFFFFFBB8u);
    ppy_latch_isr(&l, 4, 0, 0xFFFFFFA0u);
    ppy_latch_isr(&l, 5, 0, 0x0000038Au); /* 0xFFFFFFA0 + 1000, wrapped, read 2 µs late */
    CHECK(ppy_latch_take(&l, &s) && s.t_us == 0xFFFFF3E8u && s.late_us == 5);
    CHECK(ppy_latch_take(&l, &s) && s.t_us == 0xFFFFF7D0u);
    CHECK(ppy_latch_take(&l, &s) && s.t_us == 0xFFFFFBB8u);
    CHECK(ppy_latch_take(&l, &s) && s.t_us == 0xFFFFFFA0u && s.late_us == 0);
    CHECK(ppy_latch_take(&l, &s) && s.t_us == 0x00000388u && s.late_us == 2);
}

/* ------------------------------------------------------------------ fixed-point plant */

static const double P1 = 0.558, P2 = 21.5, G1 = 1.0, G2 = 0.18;

static ppy_fxplant_params_t params(void)
{
    ppy_fxplant_params_t p = {
        {PPY_FX_GAIN_Q20(1.0), PPY_FX_GAIN_Q20(0.18)},
        {PPY_FX_K_Q32(0.558), PPY_FX_K_Q32(21.5)},
        10000000,
    };
    return p;
}

static void test_fx_constants(void)
{
    double poles[] = {0.01, 0.558, 21.5, 100.0, 625.0};
    unsigned i;
    for (i = 0; i < sizeof poles / sizeof poles[0]; i++) {
        double want = 4294967296.0 * (1.0 - exp(-poles[i] * 1e-4));
        CHECK(fabs((double)PPY_FX_K_Q32(poles[i]) - want) <= 1.0);
    }
    CHECK(PPY_FX_GAIN_Q20(1.5) == 1572864 && PPY_FX_GAIN_Q20(-0.25) == -262144);
}

static void test_fx_refuses_what_would_overflow(void)
{
    ppy_fxplant_t m;
    ppy_fxplant_params_t p = params();
    CHECK(ppy_fxplant_init(&m, &p));
    p.k_q32[0] = 0;
    CHECK(!ppy_fxplant_init(&m, &p));
    p = params();
    p.k_q32[1] = PPY_FX_K_MAX_Q32 + 1;
    CHECK(!ppy_fxplant_init(&m, &p));
    p = params();
    p.gain_q20[0] = PPY_FX_GAIN_MAX_Q20 + 1;
    CHECK(!ppy_fxplant_init(&m, &p));
    p = params();
    p.range_nm = 0;
    CHECK(!ppy_fxplant_init(&m, &p));
}

/* The model in double precision: y(t) for a step of v volts from rest, nm. */
static double exact_step_nm(double v, double t)
{
    return 1e6 * v * (G1 * (1.0 - exp(-P1 * t)) + G2 * (1.0 - exp(-P2 * t)));
}

static void test_fx_follows_the_model(void)
{
    ppy_fxplant_t m;
    ppy_fxplant_params_t p = params();
    double worst = 0.0;
    int k;
    CHECK(ppy_fxplant_init(&m, &p));
    for (k = 1; k <= 3000; k++) { /* 3 s at 1 kHz, 0.8 V */
        double e;
        ppy_fxplant_advance(&m, 800000, 1000);
        e = fabs(ppy_fxplant_y_nm(&m) - exact_step_nm(0.8, k * 1e-3));
        worst = e > worst ? e : worst;
    }
    /* Q16 states, Q20 gains, Q32 constants: within 2 nm of 0.94 mm over 30 000 steps. */
    CHECK(worst < 2.0);
    if (worst >= 2.0) {
        fprintf(stderr, "fixed-point plant off the model by %.2f nm\n", worst);
    }
}

static void test_fx_periods_that_are_not_whole_steps(void)
{
    ppy_fxplant_t a, b;
    ppy_fxplant_params_t p = params();
    int k;
    CHECK(ppy_fxplant_init(&a, &p) && ppy_fxplant_init(&b, &p));
    /* 1050 µs periods: the remainder is carried, so after 20 periods (21 ms) both agree. */
    for (k = 0; k < 20; k++) {
        ppy_fxplant_advance(&a, 500000, 1050);
    }
    for (k = 0; k < 21; k++) {
        ppy_fxplant_advance(&b, 500000, 1000);
    }
    CHECK(a.carry_us == 0 && ppy_fxplant_y_nm(&a) == ppy_fxplant_y_nm(&b));
    ppy_fxplant_advance(&a, 500000, 50);
    CHECK(a.carry_us == 50 && ppy_fxplant_y_nm(&a) == ppy_fxplant_y_nm(&b));
}

static void test_fx_symmetry_limits_and_counts(void)
{
    ppy_fxplant_t up, down, big;
    ppy_fxplant_params_t p = params();
    int k, over = 0;
    int32_t c;
    CHECK(ppy_fxplant_init(&up, &p) && ppy_fxplant_init(&down, &p) && ppy_fxplant_init(&big, &p));
    for (k = 0; k < 500; k++) {
        ppy_fxplant_advance(&up, 1234567, 1000);
        ppy_fxplant_advance(&down, -1234567, 1000);
    }
    CHECK(ppy_fxplant_y_nm(&up) == -ppy_fxplant_y_nm(&down) && ppy_fxplant_y_nm(&up) > 0);
    /* 10 nm counts, rounded half away from zero. */
    c = ppy_fxplant_counts(&up, 10000, &over);
    CHECK(!over && c == (ppy_fxplant_y_nm(&up) + 5) / 10);
    CHECK(ppy_fxplant_counts(&down, 10000, &over) == -c && !over);
    /* Beyond the model's voltage limit it is clamped; at the largest gain and step constant
     * nothing overflows and the output settles at g V, clipped at the sensor's range. */
    p.gain_q20[0] = PPY_FX_GAIN_MAX_Q20;
    p.gain_q20[1] = -PPY_FX_GAIN_MAX_Q20 / 2;
    p.k_q32[0] = p.k_q32[1] = PPY_FX_K_MAX_Q32;
    p.range_nm = 2000000000;
    CHECK(ppy_fxplant_init(&big, &p));
    for (k = 0; k < 100; k++) {
        ppy_fxplant_advance(&big, 2000000000, 1000);
    }
    CHECK(llabs((long long)ppy_fxplant_y_nm(&big) - 4LL * PPY_FX_V_LIMIT_UV) <= 1);
    p = params();
    p.range_nm = 100000; /* a ±0.1 mm sensor */
    CHECK(ppy_fxplant_init(&big, &p));
    for (k = 0; k < 3000; k++) {
        ppy_fxplant_advance(&big, -1000000, 1000);
    }
    CHECK(ppy_fxplant_counts(&big, 10000, &over) == -10000 && over);
}

/* ------------------------------------------------------------------ stage */

#define SETTLE_US 1000u
#define OFF_AFTER_US 2000000u

static void test_stage_on_at_start_only_with_the_dac_settled_at_zero(void)
{
    ppy_stage_t s;
    ppy_stage_init(&s, 0, SETTLE_US, 0, OFF_AFTER_US);
    CHECK(!ppy_stage_step(&s, 10, 0, 0) && !s.enabled && s.dac_uv == 0); /* idle: off */
    /* START (and a SET_VOLTAGE in the same burst) before the DAC has held 0 V for 1 ms. */
    CHECK(!ppy_stage_step(&s, 500, 1, 700000) && !s.enabled && s.dac_uv == 0);
    CHECK(!ppy_stage_step(&s, 999, 1, 700000) && !s.enabled && s.dac_uv == 0);
    /* On, with the DAC still at 0 V in that pass; the voltage follows on the next. */
    CHECK(ppy_stage_step(&s, 1000, 1, 700000) && s.enabled && s.dac_uv == 0);
    CHECK(!ppy_stage_step(&s, 1001, 1, 700000) && s.enabled && s.dac_uv == 700000);
    CHECK(!ppy_stage_step(&s, 1002, 1, -300000) && s.enabled && s.dac_uv == -300000);
}

static void test_stage_off_once_the_dac_has_held_zero(void)
{
    ppy_stage_t s;
    ppy_stage_init(&s, 0, SETTLE_US, 0, OFF_AFTER_US);
    (void)ppy_stage_step(&s, 5000, 1, 0);
    (void)ppy_stage_step(&s, 6000, 1, 900000);
    CHECK(s.enabled && s.dac_uv == 900000);
    /* STOP: 0 V at once, the stage still on and holding it. */
    CHECK(!ppy_stage_step(&s, 10000, 0, 0) && s.enabled && s.dac_uv == 0);
    CHECK(!ppy_stage_step(&s, 10000 + OFF_AFTER_US - 1u, 0, 0) && s.enabled && s.dac_uv == 0);
    CHECK(ppy_stage_step(&s, 10000 + OFF_AFTER_US, 0, 0) && !s.enabled && s.dac_uv == 0);
    CHECK(!ppy_stage_step(&s, 20000000, 0, 0) && !s.enabled);
    /* The next START: the DAC has held 0 V for long, the stage comes on in one pass. */
    CHECK(ppy_stage_step(&s, 30000000, 1, 400000) && s.enabled && s.dac_uv == 0);
    CHECK(!ppy_stage_step(&s, 30000001, 1, 400000) && s.dac_uv == 400000);
}

static void test_stage_stays_on_through_a_quick_restart_and_the_watchdogs_zero(void)
{
    ppy_stage_t s;
    ppy_stage_init(&s, 0, SETTLE_US, 0, OFF_AFTER_US);
    (void)ppy_stage_step(&s, 2000, 1, 0);
    (void)ppy_stage_step(&s, 3000, 1, 500000);
    (void)ppy_stage_step(&s, 4000, 0, 0);              /* STOP */
    CHECK(!ppy_stage_step(&s, 500000, 1, 600000) && s.enabled); /* START within the delay */
    CHECK(s.dac_uv == 600000);
    /* The protocol watchdog's 0 V while streaming: the stage holds it, on. */
    CHECK(!ppy_stage_step(&s, 600000, 1, 0) && s.enabled && s.dac_uv == 0);
    CHECK(!ppy_stage_step(&s, 600000 + 3u * OFF_AFTER_US, 1, 0) && s.enabled);
    /* Its stop after that: 0 V has been held longer than the delay, so off at once. */
    CHECK(ppy_stage_step(&s, 600000 + 3u * OFF_AFTER_US + 1u, 0, 0) && !s.enabled);
}

static void test_stage_enable_changes_only_at_zero_volts(void)
{
    ppy_stage_t s;
    uint32_t now = 0xFFFF0000u, k, changes = 0, on_passes = 0; /* across the clock's wrap */
    srand(7);
    ppy_stage_init(&s, now, SETTLE_US, 0, OFF_AFTER_US);
    for (k = 0; k < 200000u; k++) {
        int32_t before = s.dac_uv;
        /* ~3 s of streaming with brief stops in it, then ~3 s idle, and so on. */
        int streaming = (k / 3000u) % 2u == 0u && rand() % 50 != 0;
        int32_t want = streaming && rand() % 4 != 0 ? rand() % 4000001 - 2000000 : 0;
        int changed;
        now += (uint32_t)(rand() % 2000);
        changed = ppy_stage_step(&s, now, streaming, want);
        if (changed) {
            changes++;
            CHECK(before == 0 && s.dac_uv == 0);
        }
        CHECK(s.enabled || s.dac_uv == 0);
        CHECK(streaming || s.dac_uv == 0);
        on_passes += s.enabled ? 1u : 0u;
    }
    CHECK(changes > 10u && on_passes > 1000u && on_passes < 200000u); /* both states seen */
}

static void test_stage_after_an_idle_longer_than_the_clock_wraps(void)
{
    ppy_stage_t s;
    uint32_t now = 0, k;
    ppy_stage_init(&s, now, SETTLE_US, 0, OFF_AFTER_US);
    /* Idle for 2^32 µs and 0.5 ms: a plain difference on the wrapping clock would say 0.5 ms. */
    for (k = 0; k < 4294u; k++) {
        now += 1000000u;
        (void)ppy_stage_step(&s, now, 0, 0);
    }
    now += 967296u + 500u;
    CHECK(ppy_stage_step(&s, now, 1, 0) && s.enabled);
}


/* The shunt's opening time: once on, the DAC holds 0 V until the stage has been on for
 * OPEN_US, then follows; a stop and a quick restart find the shunt open still. */
#define OPEN_US 4000u

static void test_stage_holds_zero_until_the_shunt_has_opened(void)
{
    ppy_stage_t s;
    ppy_stage_init(&s, 0, SETTLE_US, OPEN_US, OFF_AFTER_US);
    CHECK(ppy_stage_step(&s, 5000, 1, 800000) && s.enabled && s.dac_uv == 0);
    CHECK(!ppy_stage_step(&s, 5001, 1, 800000) && s.dac_uv == 0 && !s.shunt_open);
    CHECK(!ppy_stage_step(&s, 5000 + OPEN_US - 1u, 1, 800000) && s.dac_uv == 0);
    CHECK(!ppy_stage_step(&s, 5000 + OPEN_US, 1, 800000) && s.dac_uv == 800000 && s.shunt_open);
    /* STOP, START within STAGE_OFF_MS: the stage never went off, the shunt is still open. */
    CHECK(!ppy_stage_step(&s, 20000, 0, 0) && s.enabled && s.dac_uv == 0);
    CHECK(!ppy_stage_step(&s, 30000, 1, -500000) && s.dac_uv == -500000);
    /* Off after the delay: the shunt closes with the enable, and the next START waits again. */
    (void)ppy_stage_step(&s, 40000, 0, 0);
    CHECK(ppy_stage_step(&s, 40000 + OFF_AFTER_US, 0, 0) && !s.enabled && !s.shunt_open);
    CHECK(ppy_stage_step(&s, 50000000, 1, 300000) && s.enabled && s.dac_uv == 0);
    CHECK(!ppy_stage_step(&s, 50000000 + OPEN_US - 1u, 1, 300000) && s.dac_uv == 0);
    CHECK(!ppy_stage_step(&s, 50000000 + OPEN_US, 1, 300000) && s.dac_uv == 300000);
}

/* The invariant the shunt needs, on random traffic across the clock's wrap: the DAC holds
 * anything but 0 V only while the enable has been high for OPEN_US, and the enable changes only
 * with the DAC at 0 V. */
static void test_stage_drives_only_through_an_open_shunt(void)
{
    ppy_stage_t s;
    uint32_t now = 0xFFFF8000u, k, on_at = 0, driven = 0;
    int was_on = 0;
    srand(11);
    ppy_stage_init(&s, now, SETTLE_US, OPEN_US, OFF_AFTER_US);
    for (k = 0; k < 200000u; k++) {
        int32_t before = s.dac_uv;
        int streaming = (k / 2500u) % 2u == 0u && rand() % 40 != 0;
        int32_t want = streaming && rand() % 4 != 0 ? rand() % 2600001 - 1300000 : 0;
        now += (uint32_t)(rand() % 1500);
        if (ppy_stage_step(&s, now, streaming, want)) {
            CHECK(before == 0 && s.dac_uv == 0);
        }
        if (s.enabled && !was_on) {
            on_at = now;
        }
        was_on = s.enabled;
        if (s.dac_uv != 0) {
            CHECK(s.enabled && now - on_at >= OPEN_US);
            driven++;
        }
    }
    CHECK(driven > 10000u); /* the voltage did follow */
}


/* ------------------------------------------------------------------ dac, board.h's stage */

static ppy_dac_t board_dac(void)
{
    ppy_dac_t d = {DAC_ZERO_CODE, DAC_SPAN_UV, DAC_CODE_MIN, DAC_CODE_MAX, V_MIN_UV, V_MAX_UV};
    return d;
}

static void test_board_range_is_what_the_stage_reaches(void)
{
    ppy_dac_t d = board_dac();
    /* The defaults: the follower's codes 63 ... 4033 through gain 9.53/11.0, ±1.3855 V; the
     * worst case at a rail with VDDA at 3.6 V 1.590 V; none wider than the host's ±1.6 V. */
    CHECK(DAC_CODE_MIN == 63 && DAC_CODE_MAX == 4033);
    CHECK(V_MIN_UV == -1385526 && V_MAX_UV == 1385526);
    CHECK(STAGE_SPAN_UV == 2859000 && DAC_SPAN_UV == STAGE_SPAN_UV);
    CHECK(STAGE_ABS_MAX_UV == 1590123 && STAGE_ABS_MAX_UV <= STAGE_SAFE_UV);
    /* The same sum by its terms: the rail 1559454, the resistors' 0.5 % of it 7797, the
     * OPA548's 12 mV through 1 + G 22396 and 50 nA through R2 476. */
    CHECK(1559454 * 1005LL / 1000 + 22396 + 476 == STAGE_ABS_MAX_UV);
    /* The range's ends are within one code of the follower's ends, inwards. */
    CHECK(ppy_dac_uv_of_code(&d, DAC_CODE_MIN) <= V_MIN_UV &&
          ppy_dac_uv_of_code(&d, DAC_CODE_MIN + 1) > V_MIN_UV);
    CHECK(ppy_dac_uv_of_code(&d, DAC_CODE_MAX) >= V_MAX_UV &&
          ppy_dac_uv_of_code(&d, DAC_CODE_MAX - 1) < V_MAX_UV);
    /* 50 mV from either rail of 3.3 V: codes 62.06 and 4033.94, so 63 and 4033 are inside. */
    CHECK(DAC_CODE_MIN * 3300 >= 50 * 4096 && (DAC_CODE_MIN - 1) * 3300 < 50 * 4096);
    CHECK((4096 - DAC_CODE_MAX) * 3300 >= 50 * 4096 && (4095 - DAC_CODE_MAX) * 3300 < 50 * 4096);
    /* More than the buffered DAC reached (249 ... 3847 gave ±1.3176 V at gain 10/11). */
    CHECK(V_MAX_UV > 1317626 && V_MIN_UV < -1317626);
    /* The DAC's channel on with its output buffer off: the follower buffers PA4. */
    CHECK(PPY_DAC_CR_CH1 == 3u && (PPY_DAC_CR_CH1 & PPY_DAC_CR_BOFF1) != 0u);
}

static void test_sense_scaling(void)
{
    /* Voltage: ±1.6 V at ACT+ puts the node at 0.85 ... 2.45 V, codes 1055 ... 3041; a code is
     * 1611.328 µV of actuator voltage. */
    CHECK(SENSE_V_NV_PER_COUNT == 1611328);
    CHECK((3041 - SENSE_V_ZERO_CODE) * SENSE_V_NV_PER_COUNT / 1000 / 1000 == 1600);
    CHECK((1055 - SENSE_V_ZERO_CODE) * SENSE_V_NV_PER_COUNT / 1000 / 1000 == -1600);
    /* Current: a code is 80.54 µA; the 87 mA of a 1.39 V step into 16 Ω is 1080 codes. */
    CHECK(SENSE_I_NA_PER_COUNT == 80540);
    CHECK(87000000 / SENSE_I_NA_PER_COUNT == 1080);
    /* Both channels free of the pins in use, and on ADC1. */
    CHECK(SENSE_V_ADC_CHANNEL == 1u && SENSE_V_GPIO_PIN == 1u);
    CHECK(SENSE_I_ADC_CHANNEL == 8u && SENSE_I_GPIO_PIN == 0u && SENSE_I_GPIO_PIN != PIN_ALARM);
}

static void test_dac_clips_and_says_what_it_drives(void)
{
    ppy_dac_t d = board_dac();
    int32_t driven = 1;
    int clipped = 1;
    CHECK(ppy_dac_code(&d, 0, &driven, &clipped) == 2048u && driven == 0 && !clipped);
    /* 1 V: 4096/2.859 V a volt, 1432.67 codes. */
    CHECK(ppy_dac_code(&d, 1000000, &driven, &clipped) == 2048u + 1433u && driven == 1000000 &&
          !clipped);
    CHECK(ppy_dac_code(&d, -1000000, &driven, &clipped) == 2048u - 1433u && !clipped);
    /* Beyond the range: the end, and said so; a 2 V or an i32 extreme never leaves the codes. */
    CHECK(ppy_dac_code(&d, 1600000, &driven, &clipped) == 4033u && driven == V_MAX_UV && clipped);
    CHECK(ppy_dac_code(&d, -2000000, &driven, &clipped) == 63u && driven == V_MIN_UV && clipped);
    CHECK(ppy_dac_code(&d, INT32_MAX, &driven, &clipped) == 4033u && clipped);
    CHECK(ppy_dac_code(&d, INT32_MIN, &driven, &clipped) == 63u && clipped);
    CHECK(ppy_dac_code(&d, V_MAX_UV, &driven, &clipped) == 4033u && !clipped);
    /* The clip alone, as SAMPLE reports it, agrees with the code's. */
    CHECK(ppy_dac_clip(&d, 1600000, &clipped) == V_MAX_UV && clipped);
    CHECK(ppy_dac_clip(&d, -700000, &clipped) == -700000 && !clipped);
    CHECK(ppy_dac_clip(&d, INT32_MIN, NULL) == V_MIN_UV);
    /* A table built wrong (a range past the follower's codes) still never writes outside them. */
    d.v_max_uv = 1600000;
    CHECK(ppy_dac_code(&d, 1600000, &driven, &clipped) == 4033u);
}

static void test_dac_round_trip_within_half_a_code(void)
{
    ppy_dac_t d = board_dac();
    int32_t uv;
    for (uv = V_MIN_UV; uv <= V_MAX_UV; uv += 997) {
        int32_t back = ppy_dac_uv_of_code(&d, (int32_t)ppy_dac_code(&d, uv, NULL, NULL));
        CHECK(abs(back - uv) <= DAC_SPAN_UV / 4096 / 2 + 1); /* 366 µV */
    }
}

static void test_stage_armed_at_configure_drives_from_the_first_sample(void)
{
    ppy_stage_t s;
    int k;
    ppy_stage_init(&s, 0, SETTLE_US, 4000u, OFF_AFTER_US);
    /* CONFIGURE at 10 ms: on once the DAC has held 0 V for the settle time (long since). */
    ppy_stage_arm(&s, 10000);
    CHECK(ppy_stage_step(&s, 10000, 0, 0) && s.enabled && s.dac_uv == 0);
    CHECK(ppy_stage_will_drive(&s, 300000) == 0); /* the shunt still opening */
    (void)ppy_stage_step(&s, 13999, 0, 0);
    CHECK(!s.shunt_open);
    (void)ppy_stage_step(&s, 14000, 0, 700000); /* not streaming: 0 V whatever is asked */
    CHECK(s.shunt_open && s.dac_uv == 0);
    /* START 20 ms after CONFIGURE: the first sample's command is driven at once, no CLAMPED. */
    CHECK(ppy_stage_will_drive(&s, 300000) == 300000);
    CHECK(!ppy_stage_step(&s, 30000, 1, 300000) && s.dac_uv == 300000);
    /* STOP: 0 V at once, off after off_after_us at zero as before. */
    (void)ppy_stage_step(&s, 40000, 0, 0);
    CHECK(s.dac_uv == 0 && s.enabled);
    CHECK(!ppy_stage_step(&s, 40000 + OFF_AFTER_US - 1u, 0, 0) && s.enabled);
    CHECK(ppy_stage_step(&s, 40000 + OFF_AFTER_US, 0, 0) && !s.enabled && !s.shunt_open);
    /* Armed with no START: off again off_after_us after CONFIGURE, the enable at 0 V. */
    ppy_stage_init(&s, 0, SETTLE_US, 4000u, OFF_AFTER_US);
    ppy_stage_arm(&s, 5000);
    for (k = 0; k < 10; k++) {
        (void)ppy_stage_step(&s, 5000u + (uint32_t)k * (OFF_AFTER_US / 10u), 0, 0);
        CHECK(s.enabled && s.dac_uv == 0);
    }
    CHECK(ppy_stage_step(&s, 5000u + OFF_AFTER_US, 0, 0) && !s.enabled && !s.armed);
    /* A START within the settle time after an arm: the DAC at 0 V until the shunt opens. */
    ppy_stage_init(&s, 0, SETTLE_US, 4000u, OFF_AFTER_US);
    ppy_stage_arm(&s, 2000);
    (void)ppy_stage_step(&s, 2000, 0, 0);
    (void)ppy_stage_step(&s, 3000, 1, 500000);
    CHECK(s.enabled && s.dac_uv == 0 && ppy_stage_will_drive(&s, 500000) == 0);
    (void)ppy_stage_step(&s, 6000, 1, 500000);
    CHECK(s.dac_uv == 500000);
}

static void test_stage_armed_never_drives_into_a_closed_shunt(void)
{
    ppy_stage_t s;
    uint32_t now = 0xFFF00000u, k, changes = 0, on_passes = 0;
    srand(11);
    ppy_stage_init(&s, now, SETTLE_US, 4000u, OFF_AFTER_US);
    for (k = 0; k < 200000u; k++) {
        int32_t before = s.dac_uv;
        int streaming = (k / 2000u) % 3u == 0u && rand() % 40 != 0;
        int32_t want = streaming && rand() % 4 != 0 ? rand() % 4000001 - 2000000 : 0;
        int changed;
        if (rand() % 500 == 0) {
            ppy_stage_arm(&s, now); /* a CONFIGURE, in any state */
        }
        now += (uint32_t)(rand() % 3000);
        changed = ppy_stage_step(&s, now, streaming, want);
        if (changed) {
            changes++;
            CHECK(before == 0 && s.dac_uv == 0); /* the enable changes only at 0 V */
        }
        /* Anything but 0 V only with the stage on and its shunt open for open_us. */
        CHECK(s.dac_uv == 0 || (s.enabled && s.shunt_open && now - s.on_since_us >= 4000u));
        CHECK(streaming || s.dac_uv == 0);
        on_passes += s.enabled ? 1u : 0u;
    }
    CHECK(changes > 10u && on_passes > 1000u && on_passes < 200000u);
}

static void test_sample_reports_zero_until_the_shunt_opens(void)
{
    ppy_stage_t s;
    ppy_stage_init(&s, 0, SETTLE_US, 4000u, OFF_AFTER_US);
    CHECK(ppy_stage_will_drive(&s, 500000) == 0); /* off */
    (void)ppy_stage_step(&s, 2000, 1, 500000);
    CHECK(s.enabled && ppy_stage_will_drive(&s, 500000) == 0); /* on, the shunt opening */
    (void)ppy_stage_step(&s, 6000, 1, 500000);
    CHECK(ppy_stage_will_drive(&s, 500000) == 500000 && s.dac_uv == 500000);
    CHECK(ppy_stage_will_drive(&s, -700000) == -700000); /* the next command, as the step will */
}

/* ------------------------------------------------------------------ power, reset cause */

static void test_reset_cause_power_on_is_not_a_brown_out(void)
{
    CHECK(strcmp(ppy_reset_cause(PPY_CSR_PORRSTF | PPY_CSR_BORRSTF | PPY_CSR_PINRSTF),
                 "power-on") == 0);
    CHECK(strcmp(ppy_reset_cause(PPY_CSR_BORRSTF | PPY_CSR_PINRSTF), "brown-out") == 0);
    CHECK(strcmp(ppy_reset_cause(PPY_CSR_IWDGRSTF | PPY_CSR_PINRSTF), "independent watchdog") ==
          0);
    CHECK(strncmp(ppy_reset_cause(PPY_CSR_SFTRSTF | PPY_CSR_PINRSTF), "software", 8) == 0);
    CHECK(strcmp(ppy_reset_cause(PPY_CSR_PINRSTF), "reset pin") == 0);
    CHECK(strncmp(ppy_reset_cause(0), "unknown", 7) == 0);
}

static void test_bor_level_3_is_recognised_and_programmed(void)
{
    uint32_t want;
    /* The factory option bytes (RM0090: 0x0FFFAAED, BOR_LEV = 11, off): program level 3, every
     * other bit kept; level 3 already there: nothing to do. */
    CHECK(!ppy_bor_is_level3(0x0FFFAAEDu, &want) && want == 0x0FFFAAE1u);
    CHECK(ppy_bor_is_level3(want, &want) && want == 0x0FFFAAE1u);
    CHECK(!ppy_bor_is_level3(0x0FFFAAE5u, &want) && want == 0x0FFFAAE1u); /* level 2 */
}

/* ------------------------------------------------------------------ sensor front end */

static void fill(uint16_t *c, uint16_t v)
{
    unsigned i;
    for (i = 0; i < 16u; i++) {
        c[i] = v;
    }
}

static void test_frontend_rails_with_a_margin(void)
{
    ppy_frontend_t pm10 = {40, 4055, 0};
    uint16_t c[16];
    uint32_t sum;
    int over;
    fill(c, 2048);
    CHECK(ppy_frontend_read(&pm10, c, 16, &sum, &over) == PPY_FE_OK && sum == 32768u && !over);
    /* A rail-to-rail buffer at its rail reads 25 mV (31 codes) from it, never 0: flagged. */
    c[7] = 31;
    CHECK(ppy_frontend_read(&pm10, c, 16, &sum, &over) == PPY_FE_OK && over);
    fill(c, 40);
    CHECK(ppy_frontend_read(&pm10, c, 16, &sum, &over) == PPY_FE_OK && !over);
    c[15] = 4064;
    CHECK(ppy_frontend_read(&pm10, c, 16, &sum, &over) == PPY_FE_OK && over);
    /* The ±10 V network's ends (0.109 and 3.183 V: codes 135 and 3951) are inside. */
    fill(c, 135);
    CHECK(ppy_frontend_read(&pm10, c, 16, &sum, &over) == PPY_FE_OK && !over);
    fill(c, 3951);
    CHECK(ppy_frontend_read(&pm10, c, 16, &sum, &over) == PPY_FE_OK && !over);
}

static void test_frontend_4_20_ma_open_loop(void)
{
    /* 150 Ω: 4 mA 745 codes, 3.8 mA 707.5, 20 mA 3724, 20.5 mA 3816.7. */
    ppy_frontend_t ma = {708, 3816, 16u * 708u};
    uint16_t c[16];
    uint32_t sum;
    int over;
    fill(c, 745);
    CHECK(ppy_frontend_read(&ma, c, 16, &sum, &over) == PPY_FE_OK && !over);
    fill(c, 3724);
    CHECK(ppy_frontend_read(&ma, c, 16, &sum, &over) == PPY_FE_OK && !over);
    fill(c, 3817);
    CHECK(ppy_frontend_read(&ma, c, 16, &sum, &over) == PPY_FE_OK && over);
    /* 3.79 mA on average: the loop is open (a broken wire reads 0 mA); one noisy conversion
     * below 3.8 mA with the average above is only overrange. */
    fill(c, 706);
    CHECK(ppy_frontend_read(&ma, c, 16, &sum, &over) == PPY_FE_OPEN && over);
    fill(c, 0);
    CHECK(ppy_frontend_read(&ma, c, 16, &sum, &over) == PPY_FE_OPEN);
    fill(c, 720);
    c[3] = 690;
    CHECK(ppy_frontend_read(&ma, c, 16, &sum, &over) == PPY_FE_OK && over);
}

static void test_fault_first_kept_all_counted_and_recovered_by_arming(void)
{
    ppy_fault_t f = {0, 0};
    ppy_fault_raise(&f, SENSOR_FAULT_ADC_OVERRUN);
    ppy_fault_raise(&f, SENSOR_FAULT_DMA_ERROR); /* what followed from the overrun */
    CHECK(f.first == SENSOR_FAULT_ADC_OVERRUN && f.count == 2);
    ppy_fault_arm(&f); /* the next START re-arms the ADC and DMA */
    CHECK(f.first == 0 && f.count == 2);
    ppy_fault_raise(&f, SENSOR_FAULT_OPEN_INPUT);
    CHECK(f.first == SENSOR_FAULT_OPEN_INPUT && f.count == 3);
}

/* ------------------------------------------------------------------ span */

/* A simulated core: the cycle counter, the sample interrupt's running total, and interrupts
 * that come at chosen reads of the counter, just before it is sampled (so between the read of
 * the total before it and the counter's value). Each takes isr_len cycles and counts them all
 * in the total. */
static uint32_t sim_now;
static volatile uint32_t sim_isr_total;
static unsigned sim_reads, sim_isr_at_read[4], sim_isrs;
static uint32_t sim_isr_len;

static void sim_reset(uint32_t now, uint32_t isr_total, uint32_t isr_len)
{
    sim_now = now;
    sim_isr_total = isr_total;
    sim_reads = 0;
    sim_isrs = 0;
    sim_isr_len = isr_len;
}

static void sim_interrupt(void)
{
    sim_now += sim_isr_len;
    sim_isr_total += sim_isr_len;
}

static uint32_t sim_cycles(void)
{
    unsigned i;
    sim_reads++;
    for (i = 0; i < sim_isrs; i++) {
        if (sim_isr_at_read[i] == sim_reads) {
            sim_interrupt();
        }
    }
    return sim_now;
}

static void sim_work(uint32_t cycles)
{
    sim_now += cycles;
}

static void test_span_an_interrupt_between_the_end_reads_is_not_subtracted(void)
{
    /* The timing table's 2^31 - 1: a SET_VOLTAGE of 861 counts, and the 1 kHz sample interrupt
     * (1475 counts) between the two reads of the span's end. */
    ppy_span_t a, b;
    uint32_t faults = 0, naive;
    sim_reset(5000u, 70000u, 1475u);
    sim_isrs = 1;
    sim_isr_at_read[0] = 2; /* the end's first counter read */
    a = ppy_span_take(sim_cycles, &sim_isr_total);
    sim_work(861u);
    b = ppy_span_take(sim_cycles, &sim_isr_total);
    CHECK(ppy_span_cycles(a, b, &faults) == 861u && faults == 0);
    CHECK(sim_reads == 3); /* the end was read again, once */
    CHECK(b.cycles == 5000u + 861u + 1475u && b.isr == 70000u + 1475u);
    /* The old order (the counter, then the total, no re-read) read that end as (5861, 71475):
     * the stats line's SET_VOLTAGE=4294966682 with isr_max=1475. */
    naive = (5861u - a.cycles) - (71475u - a.isr);
    CHECK(naive == 4294966682u);
}

static void test_span_an_interrupt_between_the_start_reads_is_not_counted(void)
{
    ppy_span_t a, b;
    uint32_t faults = 0;
    sim_reset(100u, 0u, 2000u);
    sim_isrs = 1;
    sim_isr_at_read[0] = 1;
    a = ppy_span_take(sim_cycles, &sim_isr_total);
    sim_work(700u);
    b = ppy_span_take(sim_cycles, &sim_isr_total);
    CHECK(ppy_span_cycles(a, b, &faults) == 700u && faults == 0);
    CHECK(a.cycles == 2100u && a.isr == 2000u);
}

static void test_span_interrupts_inside_and_the_counters_wrap(void)
{
    /* Work of 0x300 cycles around the counter's wrap, two interrupts of 0x100 inside it (each
     * at a read the work makes, here simulated as plain interrupts), the total wrapping too. */
    ppy_span_t a, b;
    uint32_t faults = 0;
    sim_reset(0xFFFFFE00u, 0xFFFFFF80u, 0x100u);
    a = ppy_span_take(sim_cycles, &sim_isr_total);
    sim_work(0x100u);
    sim_interrupt();
    sim_work(0x100u);
    sim_interrupt();
    sim_work(0x100u);
    b = ppy_span_take(sim_cycles, &sim_isr_total);
    CHECK(b.cycles < a.cycles && b.isr < a.isr); /* both wrapped */
    CHECK(ppy_span_cycles(a, b, &faults) == 0x300u && faults == 0);
}

static void test_span_that_cannot_be_is_zero_and_counted(void)
{
    ppy_span_t a = {1000u, 500u}, b = {1100u, 700u};
    uint32_t faults = 0, max = 0;
    CHECK(ppy_span_cycles(a, b, &faults) == 0u && faults == 1);
    CHECK(ppy_span_cycles(a, a, &faults) == 0u && faults == 1); /* an empty span is no fault */
    b.isr = 600u;
    CHECK(ppy_span_cycles(a, b, &faults) == 0u && faults == 1); /* all of it the interrupt's */
    ppy_span_max(&max, 30u);
    ppy_span_max(&max, 20u);
    CHECK(max == 30u);
    ppy_span_max(&max, 4000000000u);
    CHECK(max == 4000000000u);
}

/* ------------------------------------------------------------------ calibration record */

/* A NOR flash sector: erased bytes are 0xFF, programming only clears bits (a byte programmed
 * twice holds the AND), and a write can be cut short after `tear_at` bytes (a power loss). */
#define SIM_SECTOR 1024u
typedef struct {
    uint8_t mem[SIM_SECTOR];
    long tear_at;   /* < 0: never */
    int fail_erase, fail_program, programs, erases;
    int stuck_byte; /* >= 0: that byte of the sector keeps its 0xFF bits (a worn cell) */
} sim_flash_t;

static int sim_program(void *ctx, uint32_t off, const uint8_t *p, uint32_t n)
{
    sim_flash_t *f = ctx;
    uint32_t i;
    f->programs++;
    if (f->fail_program || off + n > SIM_SECTOR || n % 4u != 0u) {
        return 0;
    }
    for (i = 0; i < n; i++) {
        if (f->tear_at >= 0 && (long)i >= f->tear_at) {
            return 0; /* the power went */
        }
        if ((long)(off + i) != f->stuck_byte) {
            f->mem[off + i] &= p[i];
        }
    }
    return 1;
}

static int sim_erase(void *ctx)
{
    sim_flash_t *f = ctx;
    f->erases++;
    if (f->fail_erase) {
        return 0;
    }
    memset(f->mem, 0xFF, SIM_SECTOR);
    return 1;
}

static void sim_init(sim_flash_t *f, ppy_cal_flash_t *ops)
{
    memset(f, 0, sizeof *f);
    memset(f->mem, 0xFF, SIM_SECTOR);
    f->tear_at = -1;
    f->stuck_byte = -1;
    ops->sector = f->mem;
    ops->sector_bytes = SIM_SECTOR;
    ops->ctx = f;
    ops->program = sim_program;
    ops->erase = sim_erase;
}

/* board.h's bounds and defaults, as board.c builds them (board_cal_bounds). */
static const ppy_cal_bounds_t CAL_BOUNDS = {
    {CAL_Y_ZERO_SUM_MIN, CAL_Y_PM_PER_COUNT_MIN, CAL_DAC_ZERO_CODE_MIN, CAL_DAC_SPAN_UV_MIN,
     CAL_VSENSE_ZERO_MIN, CAL_VSENSE_NV_PER_COUNT_MIN, CAL_ISENSE_ZERO_MIN,
     CAL_ISENSE_NA_PER_COUNT_MIN},
    {CAL_Y_ZERO_SUM_MAX, CAL_Y_PM_PER_COUNT_MAX, CAL_DAC_ZERO_CODE_MAX, CAL_DAC_SPAN_UV_MAX,
     CAL_VSENSE_ZERO_MAX, CAL_VSENSE_NV_PER_COUNT_MAX, CAL_ISENSE_ZERO_MAX,
     CAL_ISENSE_NA_PER_COUNT_MAX},
};
static const ppy_cal_record_t CAL_BUILD = CAL_BUILD_RECORD;

static ppy_cal_record_t cal_with(uint16_t dac_zero)
{
    ppy_cal_record_t v = CAL_BUILD;
    v.dac_zero_code = dac_zero;
    return v;
}

static int same_record(const ppy_cal_record_t *a, const ppy_cal_record_t *b)
{
    uint8_t x[PPY_CAL_RECORD_LEN], y[PPY_CAL_RECORD_LEN];
    ppy_cal_record_put(x, a);
    ppy_cal_record_put(y, b);
    return memcmp(x, y, sizeof x) == 0;
}

static void test_cal_record_round_trip_and_crc(void)
{
    uint8_t rec[PPY_CALREC_BYTES];
    ppy_cal_record_t v = {1798156800u, 32711, 163810, 2051, 2991000, 32744, 52110, 32771, 5035}, w;
    uint32_t seq = 0, i, crc;
    int all_caught = 1;
    ppy_calrec_encode(&v, 77, rec);
    CHECK(ppy_calrec_decode(rec, &w, &seq) && seq == 77 && same_record(&v, &w));
    CHECK(rec[0] == 'P' && rec[1] == 'P' && rec[2] == 'Y' && rec[3] == 'C');
    /* The record's bytes are CAL_SET's body (docs/protocol.md §15.8: stamp, then y_zero). */
    CHECK(rec[12] == 0x00 && rec[13] == 0xb2 && rec[16] == 0xc7 && rec[17] == 0x7f);
    for (i = 0; i < PPY_CALREC_BYTES; i++) { /* any one bit flipped is caught */
        rec[i] ^= 0x10u;
        all_caught &= !ppy_calrec_decode(rec, &w, &seq);
        rec[i] ^= 0x10u;
    }
    CHECK(all_caught);
    rec[4] = 2; /* another layout is not read, even with its CRC right */
    crc = ppy_crc32c(rec, PPY_CALREC_BYTES - 4u);
    rec[60] = (uint8_t)crc;
    rec[61] = (uint8_t)(crc >> 8);
    rec[62] = (uint8_t)(crc >> 16);
    rec[63] = (uint8_t)(crc >> 24);
    CHECK(!ppy_calrec_decode(rec, &w, &seq));
}

static void test_cal_build_values_pass_their_own_bounds(void)
{
    unsigned i;
    CHECK(ppy_cal_check(&CAL_BUILD, &CAL_BOUNDS) == 0u);
    /* Each bound is inclusive, and a refusal names the field's offset in CAL_SET. */
    for (i = 0; i < PPY_CAL_N_FIELDS; i++) {
        ppy_cal_record_t v = CAL_BUILD;
        int64_t lo = CAL_BOUNDS.lo[i], hi = CAL_BOUNDS.hi[i];
        int64_t tries[4];
        unsigned k;
        tries[0] = lo;
        tries[1] = hi;
        tries[2] = hi + 1;
        tries[3] = lo - 1;
        for (k = 0; k < 4; k++) {
            int64_t x = tries[k];
            switch (i) {
            case 0: v.y_zero = (int32_t)x; break;
            case 1: v.y_pm_per_count = (uint32_t)x; break;
            case 2: v.dac_zero_code = (uint16_t)x; break;
            case 3: v.dac_span_uv = (uint32_t)x; break;
            case 4: v.vsense_zero = (int32_t)x; break;
            case 5: v.vsense_nv_per_count = (uint32_t)x; break;
            case 6: v.isense_zero = (int32_t)x; break;
            default: v.isense_na_per_count = (uint32_t)x; break;
            }
            CHECK(ppy_cal_check(&v, &CAL_BOUNDS) == (k < 2 ? 0u : PPY_CAL_FIELD_OFFSET[i]));
        }
    }
    CHECK(PPY_CAL_FIELD_OFFSET[2] == 13 && PPY_CAL_FIELD_OFFSET[7] == 31);
}

static void test_cal_newest_wins_and_an_empty_sector_gives_the_build(void)
{
    sim_flash_t f;
    ppy_cal_flash_t ops;
    ppy_cal_scan_t sc;
    ppy_cal_record_t v, in_force;
    uint32_t seq = 0;
    sim_init(&f, &ops);
    ppy_calrec_scan(f.mem, SIM_SECTOR, &sc);
    CHECK(!sc.found && sc.next_free == 0 && sc.slots == SIM_SECTOR / 64u);
    CHECK(ppy_calrec_load(&sc, &CAL_BOUNDS, &CAL_BUILD, &in_force) == PPY_CALREC_NO_RECORD);
    CHECK(same_record(&in_force, &CAL_BUILD));
    v = cal_with(2050);
    CHECK(ppy_calrec_store(&ops, &v, &CAL_BOUNDS, &seq) == PPY_CALREC_STORED && seq == 1);
    v = cal_with(2053);
    CHECK(ppy_calrec_store(&ops, &v, &CAL_BOUNDS, &seq) == PPY_CALREC_STORED && seq == 2);
    ppy_calrec_scan(f.mem, SIM_SECTOR, &sc);
    CHECK(sc.found && sc.seq == 2 && sc.slot == 1 && sc.valid == 2 && sc.next_free == 2);
    CHECK(ppy_calrec_load(&sc, &CAL_BOUNDS, &CAL_BUILD, &in_force) == PPY_CALREC_FROM_RECORD);
    CHECK(in_force.dac_zero_code == 2053);
}

static void test_cal_a_torn_write_leaves_the_one_before(void)
{
    static const long tears[] = {0, 4, 12, 32, 60};
    unsigned k;
    for (k = 0; k < sizeof tears / sizeof tears[0]; k++) {
        sim_flash_t f;
        ppy_cal_flash_t ops;
        ppy_cal_scan_t sc;
        ppy_cal_record_t v = cal_with(2040), in_force;
        uint32_t seq = 0;
        sim_init(&f, &ops);
        CHECK(ppy_calrec_store(&ops, &v, &CAL_BOUNDS, &seq) == PPY_CALREC_STORED);
        f.tear_at = tears[k];
        v = cal_with(2060);
        CHECK(ppy_calrec_store(&ops, &v, &CAL_BOUNDS, &seq) == PPY_CALREC_E_PROGRAM);
        ppy_calrec_scan(f.mem, SIM_SECTOR, &sc);
        CHECK(sc.found && sc.seq == 1 && sc.v.dac_zero_code == 2040);
        CHECK(sc.damaged == (tears[k] > 0 ? 1u : 0u)); /* 0 bytes in: the slot is still blank */
        CHECK(ppy_calrec_load(&sc, &CAL_BOUNDS, &CAL_BUILD, &in_force) ==
                  PPY_CALREC_FROM_RECORD &&
              in_force.dac_zero_code == 2040);
        /* The next write goes past the torn slot (it cannot be programmed again unerased). */
        f.tear_at = -1;
        CHECK(ppy_calrec_store(&ops, &v, &CAL_BOUNDS, &seq) == PPY_CALREC_STORED && seq == 2);
        ppy_calrec_scan(f.mem, SIM_SECTOR, &sc);
        CHECK(sc.v.dac_zero_code == 2060 && sc.slot == (tears[k] > 0 ? 2u : 1u));
    }
}

static void test_cal_a_full_sector_is_erased_and_the_newest_written_first(void)
{
    sim_flash_t f;
    ppy_cal_flash_t ops;
    ppy_cal_scan_t sc;
    ppy_cal_record_t v;
    uint32_t seq = 0, i, n = SIM_SECTOR / 64u;
    int ok = 1;
    sim_init(&f, &ops);
    for (i = 0; i < n; i++) {
        v = cal_with((uint16_t)(2000u + i));
        ok &= ppy_calrec_store(&ops, &v, &CAL_BOUNDS, &seq) == PPY_CALREC_STORED && seq == i + 1u;
    }
    CHECK(ok && f.erases == 0);
    ppy_calrec_scan(f.mem, SIM_SECTOR, &sc);
    CHECK(sc.next_free == n && sc.seq == n && sc.slot == n - 1u);
    v = cal_with(2100);
    CHECK(ppy_calrec_store(&ops, &v, &CAL_BOUNDS, &seq) == PPY_CALREC_STORED_ERASED &&
          seq == n + 1u);
    CHECK(f.erases == 1);
    ppy_calrec_scan(f.mem, SIM_SECTOR, &sc);
    CHECK(sc.found && sc.slot == 0 && sc.valid == 1 && sc.seq == n + 1u &&
          sc.v.dac_zero_code == 2100 && sc.next_free == 1);
}

static void test_cal_out_of_bounds_is_neither_written_nor_used(void)
{
    sim_flash_t f;
    ppy_cal_flash_t ops;
    ppy_cal_scan_t sc;
    ppy_cal_record_t v = cal_with(2300), in_force;
    uint8_t rec[PPY_CALREC_BYTES];
    sim_init(&f, &ops);
    CHECK(ppy_calrec_store(&ops, &v, &CAL_BOUNDS, NULL) == PPY_CALREC_E_BOUNDS && f.programs == 0);
    /* A record written by other means (another firmware's bounds) whose CRC holds: ignored as
     * a whole, the build's values apply, and which field failed is said. */
    v = cal_with(2048);
    v.dac_span_uv = 4000000;
    ppy_calrec_encode(&v, 5, rec);
    memcpy(f.mem, rec, sizeof rec);
    ppy_calrec_scan(f.mem, SIM_SECTOR, &sc);
    CHECK(sc.found && sc.seq == 5);
    CHECK(ppy_calrec_load(&sc, &CAL_BOUNDS, &CAL_BUILD, &in_force) == 15u);
    CHECK(same_record(&in_force, &CAL_BUILD));
    /* A good record after it replaces it. */
    v.dac_span_uv = 2900000;
    CHECK(ppy_calrec_store(&ops, &v, &CAL_BOUNDS, NULL) == PPY_CALREC_STORED);
    ppy_calrec_scan(f.mem, SIM_SECTOR, &sc);
    CHECK(sc.seq == 6 && ppy_calrec_load(&sc, &CAL_BOUNDS, &CAL_BUILD, &in_force) == 0u &&
          in_force.dac_span_uv == 2900000);
}

static void test_cal_range_at_run_time_is_the_builds_formula(void)
{
    int32_t lo, hi;
    /* The build's values give exactly board.h's compile-time range. */
    ppy_dac_range(DAC_ZERO_CODE, DAC_SPAN_UV, DAC_CODE_MIN, DAC_CODE_MAX, STAGE_SAFE_UV,
                  INT32_MIN, INT32_MAX, &lo, &hi);
    CHECK(lo == V_MIN_UV && hi == V_MAX_UV);
    /* A stored calibration moves it: zero 2051, span 2.85 V; truncated towards zero. */
    ppy_dac_range(2051, 2850000, DAC_CODE_MIN, DAC_CODE_MAX, STAGE_SAFE_UV, INT32_MIN, INT32_MAX,
                  &lo, &hi);
    CHECK(lo == (int32_t)((DAC_CODE_MIN - 2051LL) * 2850000 / 4096) &&
          hi == (int32_t)((DAC_CODE_MAX - 2051LL) * 2850000 / 4096));
    CHECK(DAC_CODE_MIN != 63 || (lo == -1383251 && hi == 1379077));
    /* Never wider than ±1.6 V, nor than a range the build set. */
    ppy_dac_range(2048, 4000000, 0, 4095, 1600000, INT32_MIN, INT32_MAX, &lo, &hi);
    CHECK(lo == -1600000 && hi == 1600000);
    ppy_dac_range(2048, 3000000, DAC_CODE_MIN, DAC_CODE_MAX, 1600000, -1000000, 900000, &lo, &hi);
    CHECK(lo == -1000000 && hi == 900000);
    /* The widest calibration board.h accepts still stays inside ±1.6 V by the reach. */
    ppy_dac_range(CAL_DAC_ZERO_CODE_MIN, CAL_DAC_SPAN_UV_MAX, DAC_CODE_MIN, DAC_CODE_MAX,
                  STAGE_SAFE_UV, INT32_MIN, INT32_MAX, &lo, &hi);
    CHECK(lo <= 0 && hi > 0 && hi < STAGE_SAFE_UV && lo > -STAGE_SAFE_UV);
}

static void test_cal_flash_errors_are_reported(void)
{
    sim_flash_t f;
    ppy_cal_flash_t ops;
    ppy_cal_record_t v = cal_with(2048);
    uint32_t i;
    sim_init(&f, &ops);
    f.fail_program = 1;
    CHECK(ppy_calrec_store(&ops, &v, &CAL_BOUNDS, NULL) == PPY_CALREC_E_PROGRAM);
    f.fail_program = 0;
    for (i = 0; i < SIM_SECTOR / 64u; i++) {
        (void)ppy_calrec_store(&ops, &v, &CAL_BOUNDS, NULL);
    }
    f.fail_erase = 1;
    CHECK(ppy_calrec_store(&ops, &v, &CAL_BOUNDS, NULL) == PPY_CALREC_E_ERASE);
    /* A programmed byte that does not read back (a worn cell) is a failed write. */
    sim_init(&f, &ops);
    f.stuck_byte = 16; /* where y_zero goes: the flash says done, the cell is not */
    CHECK(ppy_calrec_store(&ops, &v, &CAL_BOUNDS, NULL) == PPY_CALREC_E_PROGRAM);
}

/* ------------------------------------------------------------------ output sense */

static void test_sense_scale_is_the_records_formula(void)
{
    /* §15.1: (raw - zero) * nV per count / 1000, truncated; the defaults' full swing. */
    CHECK(ppy_sense_scale(VSENSE_ZERO_DEFAULT, VSENSE_ZERO_DEFAULT, VSENSE_NV_PER_COUNT_DEFAULT) == 0);
    CHECK(ppy_sense_scale(32760 + 1000, 32760, 51975) == 51975);
    CHECK(ppy_sense_scale(32760 - 1, 32760, 51975) == -51); /* -51.975 towards zero */
    CHECK(ppy_sense_scale(65520, 32760, 51975) == 1702701); /* a rail: beyond ±1.6 V */
    CHECK(ppy_sense_scale(32760 + 100, 32760, ISENSE_NA_PER_COUNT_DEFAULT) == 503);
    /* Never i32::MIN, the "not measured" of SENSE. */
    CHECK(ppy_sense_scale(INT32_MIN, INT32_MAX, 100000) == INT32_MIN + 1);
    CHECK(ppy_sense_scale(INT32_MAX, INT32_MIN, 100000) == INT32_MAX);
}

static void test_sense_sums_and_means(void)
{
    uint16_t conv[16];
    ppy_sense_acc_t a;
    int32_t v, i;
    uint8_t flags;
    int rail;
    unsigned k;
    for (k = 0; k < 16; k++) {
        conv[k] = (uint16_t)(k % 2u == 0u ? 2000u + k : 100u); /* V, I alternating */
    }
    /* 8 conversions each, every second one, scaled to a 16-sum. */
    CHECK(ppy_sense_sum16(conv, 8, 2, 40, &rail) == (int32_t)(2u * (8u * 2000u + 56u)) && !rail);
    CHECK(ppy_sense_sum16(conv + 1, 8, 2, 40, &rail) == 1600 && !rail);
    conv[3] = 30; /* within 40 codes of the rail */
    (void)ppy_sense_sum16(conv + 1, 8, 2, 40, &rail);
    CHECK(rail);
    conv[3] = 4060;
    (void)ppy_sense_sum16(conv + 1, 8, 2, 40, &rail);
    CHECK(rail);
    memset(&a, 0, sizeof a);
    CHECK(ppy_sense_take(&a, &v, &i, &flags) == 0);
    ppy_sense_add(&a, 32000, 32770, 0);
    ppy_sense_add(&a, 32003, 32771, PPY_SENSE_I_OVERRANGE);
    CHECK(ppy_sense_take(&a, &v, &i, &flags) == 2 && v == 32001 && i == 32770 &&
          flags == PPY_SENSE_I_OVERRANGE);
    CHECK(ppy_sense_take(&a, &v, &i, &flags) == 0); /* started again */
}

static void test_outcheck_needs_the_mismatch_for_its_whole_time(void)
{
    ppy_outcheck_t c;
    uint32_t t;
    int tripped = 0;
    ppy_outcheck_init(&c, SENSE_FAULT_MARGIN_UV, SENSE_FAULT_US, 1000);
    /* Within the margin, counting the drop across R7 (82 mA: 82 mV less at the terminal). */
    CHECK(!ppy_outcheck_step(&c, 0, 1318000, 1318000 - 82000, 82000));
    CHECK(!ppy_outcheck_step(&c, 1000, 1000000, 1000000 + SENSE_FAULT_MARGIN_UV, 0));
    /* A stage stuck at +3.7 V while 0 V is driven: a fault once it has lasted 20 ms. */
    for (t = 2000; t < 2000u + SENSE_FAULT_US; t += 1000) {
        tripped |= ppy_outcheck_step(&c, t, 0, 1700000, 0);
    }
    CHECK(!tripped);
    CHECK(ppy_outcheck_step(&c, 2000u + SENSE_FAULT_US, 0, 1700000, 0));
    /* One sample within the margin starts the time again (a step's one-sample lag). */
    ppy_outcheck_init(&c, SENSE_FAULT_MARGIN_UV, SENSE_FAULT_US, 1000);
    CHECK(!ppy_outcheck_step(&c, 0, 0, -900000, 0));
    CHECK(!ppy_outcheck_step(&c, 15000, 0, -900000, 0));
    CHECK(!ppy_outcheck_step(&c, 16000, 0, 0, 0));
    CHECK(!ppy_outcheck_step(&c, 30000, 0, -900000, 0));
    CHECK(!ppy_outcheck_step(&c, 49999, 0, -900000, 0));
    CHECK(ppy_outcheck_step(&c, 50000, 0, -900000, 0));
    /* Across the clock's wrap. */
    ppy_outcheck_init(&c, SENSE_FAULT_MARGIN_UV, SENSE_FAULT_US, 1000);
    CHECK(!ppy_outcheck_step(&c, 0xFFFFF000u, 500000, 0, 0));
    CHECK(ppy_outcheck_step(&c, 0xFFFFF000u + SENSE_FAULT_US, 500000, 0, 0));
}

int main(void)
{
    test_ring_sizes();
    test_ring_fifo_and_full();
    test_ring_put_all_is_all_or_nothing();
    test_ring_index_wrap();
    test_latch_stamps_timer_instants();
    test_latch_counts_what_it_could_not_keep();
    test_latch_across_the_clock_wrap();
    test_fx_constants();
    test_fx_refuses_what_would_overflow();
    test_fx_follows_the_model();
    test_fx_periods_that_are_not_whole_steps();
    test_fx_symmetry_limits_and_counts();
    test_stage_on_at_start_only_with_the_dac_settled_at_zero();
    test_stage_off_once_the_dac_has_held_zero();
    test_stage_stays_on_through_a_quick_restart_and_the_watchdogs_zero();
    test_stage_enable_changes_only_at_zero_volts();
    test_stage_after_an_idle_longer_than_the_clock_wraps();
    test_stage_holds_zero_until_the_shunt_has_opened();
    test_stage_drives_only_through_an_open_shunt();
    test_board_range_is_what_the_stage_reaches();
    test_sense_scaling();
    test_dac_clips_and_says_what_it_drives();
    test_dac_round_trip_within_half_a_code();
    test_sample_reports_zero_until_the_shunt_opens();
    test_stage_armed_at_configure_drives_from_the_first_sample();
    test_stage_armed_never_drives_into_a_closed_shunt();
    test_reset_cause_power_on_is_not_a_brown_out();
    test_bor_level_3_is_recognised_and_programmed();
    test_frontend_rails_with_a_margin();
    test_frontend_4_20_ma_open_loop();
    test_fault_first_kept_all_counted_and_recovered_by_arming();
    test_span_an_interrupt_between_the_end_reads_is_not_subtracted();
    test_span_an_interrupt_between_the_start_reads_is_not_counted();
    test_span_interrupts_inside_and_the_counters_wrap();
    test_span_that_cannot_be_is_zero_and_counted();
    test_cal_record_round_trip_and_crc();
    test_cal_build_values_pass_their_own_bounds();
    test_cal_newest_wins_and_an_empty_sector_gives_the_build();
    test_cal_a_torn_write_leaves_the_one_before();
    test_cal_a_full_sector_is_erased_and_the_newest_written_first();
    test_cal_out_of_bounds_is_neither_written_nor_used();
    test_cal_flash_errors_are_reported();
    test_cal_range_at_run_time_is_the_builds_formula();
    test_sense_scale_is_the_records_formula();
    test_sense_sums_and_means();
    test_outcheck_needs_the_mismatch_for_its_whole_time();
    printf("%d passed, %d failed\n", checks - failures, failures);
    return failures == 0 ? 0 : 1;
}
