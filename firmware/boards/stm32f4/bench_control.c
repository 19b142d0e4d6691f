/*
 * The control loop's cost on the Cortex-M4F (docs/firmware.md, "The control loop on the
 * board: precision"): an image for QEMU's netduinoplus2 under -icount that runs each
 * controller of firmware/ppy_control.c in the closed loop with the loop-back build's
 * fixed-point trilayer (fxplant.c, its gains scaled to the typical actuator's 4.3 mm/V) and
 * counts the instructions of every ppy_loop_step with SysTick, interrupts masked. Built twice
 * (`make bench`): double in software (-mfloat-abi=soft) and the board's float build on the FPU
 * (-mfloat-abi=hard -mfpu=fpv4-sp-d16 -DPPY_CONTROL_FLOAT: the estimator stays double). Each
 * run also reports e_a over its last 10 s, so the precisions can be compared on the same plant.
 *
 * With -icount shift=3 QEMU's virtual clock advances 8 ns an instruction and SysTick counts
 * the 168 MHz core clock on it: 1.344 counts an instruction. The boot lines give the counts
 * of two loops of known length, the check of that figure.
 *
 * Built for the host (no __arm__), the same runs print e_a only, for as long as asked:
 * `bench_control SECONDS`, to compare the two precisions over hours (docs/firmware.md).
 */
#include <stdint.h>

#include "fxplant.h"
#include "ppy_control.h"

#define WINDOW 10000u /* e_a over the last 10 s at 1 kHz */

static uint32_t steps = 30000u;

#ifdef __arm__
#include "regs.h"
#define CPACR REG32(0xE000ED88u)

void board_fault_handler(void);
int main(void);

static void put(const char *s)
{
    while (*s != '\0') {
        while ((USART_SR(USART1_BASE) & USART_SR_TXE) == 0) {
        }
        USART_DR(USART1_BASE) = (uint32_t)(uint8_t)*s++;
    }
}
#else
#include <stdio.h>
#include <stdlib.h>
static void put(const char *s) { fputs(s, stdout); }
#endif

static void put_u32(uint32_t v)
{
    char buf[11];
    int i = 10;
    buf[i] = '\0';
    do {
        buf[--i] = (char)('0' + v % 10u);
        v /= 10u;
    } while (v != 0u && i > 0);
    put(&buf[i]);
}

static void put_kv(const char *key, uint32_t v)
{
    put(" ");
    put(key);
    put("=");
    put_u32(v);
}

#ifdef __arm__
void board_fault_handler(void)
{
    put("bench: fault\r\n");
    for (;;) {
    }
}

/* SysTick as a free-running 24-bit down-counter of core clocks. */
static uint32_t ticks(void)
{
    return SYST_CVR;
}
#else
static uint32_t ticks(void) { return 0; }
#endif

static uint32_t elapsed(uint32_t t0, uint32_t t1)
{
    return (t0 - t1) & 0xFFFFFFu;
}

#ifdef __arm__
static uint32_t loop_counts(uint32_t n)
{
    uint32_t t0 = ticks(), t1;
    __asm__ __volatile__("1: subs %0, %0, #1\n\t"
                         "bne 1b"
                         : "+r"(n)
                         :
                         : "cc");
    t1 = ticks();
    return elapsed(t0, t1);
}
#endif

static const ppy_loop_cfg_t BASE = {
    PPY_CTRL_ADAPTIVE,
    1000.0,
    30.0,
    1.6,
    1.5,
    0.0,
    {1.0, 1.5, 4.0, 4.0},
    {0.05, 4.0, 4.0, 0.001, 1.0e4, {4.0, 2.0, 1.0, 3.0}, 1.0e4, PPY_BOUND_STABILIZED, 5.0e5, 1.0e6},
    {6.0, 6.0, 0.02, 30.0},
    {0.0, 0.0, 0.0, 0.0},
    2,
    {{PPY_TERM_SINE, 0.5, 0.5}, {PPY_TERM_SINE, 0.5, 0.1}},
};

/* The plant: (24) as two lags, 3.65/(1 + s/0.558) + 0.66/(1 + s/21.5) mm/V. */
#define P1 0.558
#define P2 21.5
#define G1 3.65
#define G2 0.66

static ppy_loop_t loop;
static ppy_fxplant_t plant;

static void run(const char *name, const ppy_loop_cfg_t *cfg)
{
    static const ppy_fxplant_params_t params = {
        {PPY_FX_GAIN_Q20(G1), PPY_FX_GAIN_Q20(G2)},
        {PPY_FX_K_Q32(P1), PPY_FX_K_Q32(P2)},
        100000000, /* ±100 mm: never overrange here */
    };
    ppy_step_t out;
    uint32_t k, ovh, worst = 0, best = 0xFFFFFFFFu, saturated = 0, bound = 0, v_max_k = 0;
    uint32_t worst_k = 0, worst_other = 0;
    uint64_t sum = 0;
    double err = 0.0, ref = 0.0, v_max = 0.0;
    const char *bad = ppy_loop_init(&loop, cfg);
    if (bad != 0 || !ppy_fxplant_init(&plant, &params)) {
        put("bench: refused ");
        put(bad != 0 ? bad : "plant");
        put("\r\n");
        return;
    }
    {
        uint32_t t0 = ticks(), t1 = ticks();
        ovh = elapsed(t0, t1);
    }
    for (k = 0; k < steps; k++) {
        double y = (double)ppy_fxplant_y_nm(&plant) * 1e-6;
        uint32_t t0 = ticks(), t1, c;
        double v;
        ppy_loop_step(&loop, y, 1, &out);
        t1 = ticks();
        c = elapsed(t0, t1) - ovh;
        sum += c;
        if (c > worst) {
            worst = c;
            worst_k = k;
        }
        /* The estimator's bound check comes with every 128th sample's prior step (k + 1 ≡ 0). */
        if ((k + 1u) % 128u != 0u && c > worst_other) {
            worst_other = c;
        }
        best = c < best ? c : best;
        v = (double)out.v;
        ppy_fxplant_advance(&plant, (int32_t)(v * 1e6 + (v < 0 ? -0.5 : 0.5)), 1000u);
        saturated += (out.flags & PPY_CF_SATURATED) != 0;
        bound += (out.flags & PPY_CF_P_BOUND) != 0;
        v = v < 0 ? -v : v;
        if (v > v_max) {
            v_max = v;
            v_max_k = k;
        }
        if (k >= steps - WINDOW) {
            double e = (double)out.y - (double)out.ym, m = (double)out.ym;
            err += e < 0 ? -e : e;
            ref += m < 0 ? -m : m;
        }
    }
    put("bench ");
    put(name);
#ifdef PPY_CONTROL_FLOAT
    put(" float");
#else
    put(" double");
#endif
    put_kv("steps", steps);
    /* counts to instructions: × 1000/1344, rounded */
    put_kv("instr_min", (uint32_t)(((uint64_t)best * 1000u + 672u) / 1344u));
    put_kv("instr_mean", (uint32_t)((sum * 1000u / steps + 672u) / 1344u));
    put_kv("instr_max", (uint32_t)(((uint64_t)worst * 1000u + 672u) / 1344u));
    put_kv("instr_max_other", (uint32_t)(((uint64_t)worst_other * 1000u + 672u) / 1344u));
    put_kv("worst_at", worst_k);
    put_kv("e_a_ppm", (uint32_t)(err / ref * 1e6 + 0.5));
    put_kv("v_max_uv", (uint32_t)(v_max * 1e6 + 0.5));
    put_kv("saturated", saturated);
    put_kv("bound", bound);
    put_kv("p_resets", loop.est.p_resets);
    put_kv("v_max_at_s", v_max_k / 1000u);
    put("\r\n");
}

#ifdef __arm__
int main(void)
{
    ppy_loop_cfg_t c;
    /* The FPU (CP10, CP11) on before any floating-point instruction runs. */
    CPACR |= 0xFu << 20;
    __asm__ __volatile__("dsb\n\tisb" ::: "memory");
    __asm__ __volatile__("cpsid i" ::: "memory");
    RCC_APB2ENR |= RCC_APB2ENR_USART1EN;
    USART_CR1(USART1_BASE) = USART_CR1_UE | USART_CR1_TE;
    SYST_RVR = 0xFFFFFFu;
    SYST_CVR = 0u;
    SYST_CSR = SYST_CSR_ENABLE | SYST_CSR_CLKSOURCE_CPU;

    put("\r\nbench: counts of loops of 2000 and 10000 instructions:");
    put_kv("n2000", loop_counts(1000u));
    put_kv("n10000", loop_counts(5000u));
    put("\r\n");
#else
int main(int argc, char **argv)
{
    ppy_loop_cfg_t c;
    long seconds = argc == 2 ? strtol(argv[1], NULL, 10) : 30;
    if (argc > 2 || seconds < 10 || seconds > 100000) {
        fprintf(stderr, "usage: bench_control [SECONDS, 10 … 100000; default 30]\n");
        return 2;
    }
    steps = (uint32_t)seconds * 1000u;
#endif

    run("adaptive-batch-one", &BASE);
    c = BASE;
    c.terms[0].amp = 2.1;
    c.terms[0].freq_hz = 0.2;
    c.terms[1].amp = 2.2;
    c.terms[1].freq_hz = 0.05;
    run("adaptive-batch-two", &c);
    c.v_limit = 0.6;
    c.v_warn = 0.5;
    run("adaptive-saturating", &c);
    c = BASE;
    c.n_terms = 1;
    c.terms[0].amp = 2.0;
    c.terms[0].freq_hz = 0.5;
    c.estimator.beta = 0.5;
    run("adaptive-non-pe", &c);
    c.estimator.bound = PPY_BOUND_TRACE;
    c.estimator.trace_max = 4.0e4;
    c.estimator.beta = 2.0;
    run("adaptive-trace", &c);
    c = BASE;
    c.kind = PPY_CTRL_PID;
    run("pid-batch-one", &c);
    c.kind = PPY_CTRL_FIXED_MF;
    /* θ of the plant itself: (b1 s + b2)/(s² + a1 s + a2) of the two lags. */
    c.fixed_theta[0] = P1 + P2;
    c.fixed_theta[1] = P1 * P2;
    c.fixed_theta[2] = G1 * P1 + G2 * P2;
    c.fixed_theta[3] = P1 * P2 * (G1 + G2);
    run("fixed-mf-batch-one", &c);
    put("bench: done\r\n");
#ifdef __arm__
    for (;;) {
    }
#else
    return 0;
#endif
}
