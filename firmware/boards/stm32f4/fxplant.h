/*
 * A fixed-point model of the trilayer actuator for the loop-back build, in integer
 * arithmetic like the protocol core: the second-order model (24) of the paper,
 * y/V = (b1 s + b2) / ((s + p1)(s + p2)), as the sum of two first-order lags
 * y_i' = p_i (g_i V - y_i), each advanced in exact steps of 100 µs (the gap to g_i V shrinks by e^{-p h} a step).
 * Units: V in µV, y in nm (1 mm/V is 1 nm/µV, so the gains g_i are in mm/V).
 * Host-tested against the same model in double precision in test/test_board.c.
 */
#ifndef PPY_FXPLANT_H
#define PPY_FXPLANT_H

#include <stdint.h>

#define PPY_FX_STEP_US 100u
/* The largest |V| the model takes, µV (beyond: clamped); keeps every product within 63 bits. */
#define PPY_FX_V_LIMIT_UV 4000000
/* The largest gain (Q20) and step constant (Q32: 1/16, a pole of 625/s) ppy_fxplant_init
 * accepts. */
#define PPY_FX_GAIN_MAX_Q20 (8 * 1048576)
#define PPY_FX_K_MAX_Q32 (1 << 28)

/* 1 - e^{-x} for x = p * 100 µs by its series to x^5 (the x^6 term is < 2^-33 for x <= 1/16),
 * in Q32 (a slow pole of 0.5/s needs the resolution): a constant expression the compiler
 * folds, so no floating point reaches the target. */
#define PPY_FX_X(p) ((double)(p) * 1e-4)
#define PPY_FX_K_Q32(p)                                                                        \
    ((int32_t)(4294967296.0 * (PPY_FX_X(p) - PPY_FX_X(p) * PPY_FX_X(p) / 2.0 +                  \
                             PPY_FX_X(p) * PPY_FX_X(p) * PPY_FX_X(p) / 6.0 -                  \
                             PPY_FX_X(p) * PPY_FX_X(p) * PPY_FX_X(p) * PPY_FX_X(p) / 24.0 +   \
                             PPY_FX_X(p) * PPY_FX_X(p) * PPY_FX_X(p) * PPY_FX_X(p) *          \
                                 PPY_FX_X(p) / 120.0) +                                        \
               0.5))
#define PPY_FX_GAIN_Q20(g) ((int32_t)((g) * 1048576.0 + ((g) < 0 ? -0.5 : 0.5)))

typedef struct {
    int32_t gain_q20[2]; /* g_i, mm/V in Q20 */
    int32_t k_q32[2];    /* 1 - e^{-p_i * 100 µs}, Q32 */
    int32_t range_nm;    /* the simulated sensor's range, ±; beyond it a reading is overrange */
} ppy_fxplant_params_t;

typedef struct {
    ppy_fxplant_params_t p;
    int64_t z[2];      /* the lags' outputs, nm in Q16 */
    uint32_t carry_us; /* time not yet stepped (below one step) */
} ppy_fxplant_t;

/* 1, or 0 when a parameter is outside the ranges above (the model would overflow). */
int ppy_fxplant_init(ppy_fxplant_t *m, const ppy_fxplant_params_t *p);
/* Hold v_uv for dt_us: whole 100 µs steps, the remainder carried into the next call. */
void ppy_fxplant_advance(ppy_fxplant_t *m, int32_t v_uv, uint32_t dt_us);
/* The displacement now, nm. */
int32_t ppy_fxplant_y_nm(const ppy_fxplant_t *m);
/* The sensor's reading in counts of pm_per_count (> 0), rounded; clipped at the sensor's
 * range with *overrange = 1 there. */
int32_t ppy_fxplant_counts(const ppy_fxplant_t *m, uint32_t pm_per_count, int *overrange);

#endif
