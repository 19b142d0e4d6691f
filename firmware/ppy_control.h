/*
 * ppybench's control loop in portable C99: the controllers of the Rust core
 * (crates/ppybench-core/src/control) and the per-sample work of its run loop around them
 * (experiment/runner.rs): the reference generator, the reference model G_m, the output
 * low-pass and the voltage guard.
 *
 * - adaptive: the robust self-tuning regulator, eq. (25)-(31): the regressor filters H_f, RLS
 *   with forgetting and the stabilized bound (or the trace cap), projection into [m, M], the
 *   model-following law (30) on θ̂, and V filtered like y for the regressor;
 * - pid: (33) with its filtered derivative, trapezoidal integral and anti-windup;
 * - fixed-mf: law (30) with a given θ.
 *
 * No heap, no board header, no I/O. The libm functions used are sqrt, exp, sin and cos (sqrt
 * is exact in IEEE 754; the others differ by at most an ulp between C libraries, far below
 * the tolerance the vectors are held to). The configuration is a plain struct holding the
 * profile's own parameters, in its units, so a host can fill it from a profile.
 *
 * Precision: every per-sample quantity is a ppy_real, double unless PPY_CONTROL_FLOAT is
 * defined (then float, the Cortex-M4F's FPU precision), except the estimator's (ppy_est_real,
 * double in both builds); the one-time coefficients (filter discretisations) are computed in
 * double either way, and the reference generator runs in double either way (a phase of
 * 10^4 rad in float is off by 10^-3 rad). docs/firmware.md says which the board uses and why.
 *
 * Checked against the Rust core by firmware/test/control_vectors.bin (test_control.c).
 */
#ifndef PPY_CONTROL_H
#define PPY_CONTROL_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#ifdef PPY_CONTROL_FLOAT
typedef float ppy_real;
#else
typedef double ppy_real;
#endif
/* The estimator's P and θ̂ stay double in the float build: in float, P's update loses positive
 * definiteness over hours (docs/firmware.md). PPY_CONTROL_FLOAT_ESTIMATOR puts them in float
 * too, for that comparison only. */
#if defined(PPY_CONTROL_FLOAT) && defined(PPY_CONTROL_FLOAT_ESTIMATOR)
typedef float ppy_est_real;
#else
typedef double ppy_est_real;
#endif

/* Sample flags the loop sets, the same bits as the Rust core's plant::flags. */
#define PPY_CF_SATURATED 0x08u  /* the guard clipped the command (or it was not finite) */
#define PPY_CF_ABOVE_WARN 0x10u /* |V| applied > v_warn */
#define PPY_CF_P_BOUND 0x80u    /* the estimator's bound on P acts at this sample */

#define PPY_REF_MAX_TERMS 8

typedef enum { PPY_CTRL_ADAPTIVE = 0, PPY_CTRL_PID = 1, PPY_CTRL_FIXED_MF = 2 } ppy_ctrl_kind_t;
typedef enum { PPY_BOUND_STABILIZED = 0, PPY_BOUND_TRACE = 1 } ppy_bound_t;
typedef enum { PPY_TERM_STEP = 0, PPY_TERM_SINE = 1 } ppy_term_kind_t;

/* One term of the reference: a step (amp from t = 0) or amp·sin(2π·freq_hz·t). mm, Hz. */
typedef struct {
    ppy_term_kind_t kind;
    double amp;
    double freq_hz;
} ppy_term_t;

/* [controller.estimator] */
typedef struct {
    double beta, lambda1, lambda2;
    double theta_min, theta_max;
    double theta0[4];
    double p0;
    ppy_bound_t bound;
    double p_max, trace_max;
} ppy_estimator_cfg_t;

/* [controller.reference_model]: G_m = (b1m s + b2m)/(s² + a1m s + a2m). */
typedef struct {
    double b1m, b2m, a1m, a2m;
} ppy_refmodel_cfg_t;

/* [controller.pid] */
typedef struct {
    double kp, ki, kd, derivative_filter_hz;
} ppy_pid_cfg_t;

/* Everything one run of the loop needs: the profile's values, in its units. */
typedef struct {
    ppy_ctrl_kind_t kind;
    double sample_rate_hz;     /* plant.sample_rate_hz */
    double output_filter_hz;   /* experiment.output_filter_hz */
    double v_limit, v_warn;    /* guard.v_limit, guard.v_warn, V */
    double above_warn_budget_s; /* guard.above_warn_budget_s (0 = none) */
    ppy_refmodel_cfg_t reference_model;
    ppy_estimator_cfg_t estimator;
    ppy_pid_cfg_t pid;
    double fixed_theta[4];     /* fixed-mf: θ = (a1, a2, b1, b2), each > 0 */
    uint32_t n_terms;          /* experiment.reference as terms, 1 … PPY_REF_MAX_TERMS */
    ppy_term_t terms[PPY_REF_MAX_TERMS];
} ppy_loop_cfg_t;

/* A second-order filter (n1 s + n2)/(s² + d1 s + d2), exactly discretised (state = [H[u], sH[u]]). */
typedef struct {
    ppy_real n1, n2;
    ppy_real phi[2][2], gamma[2], ramp[2];
    ppy_real x[2];
    ppy_real u_last;
} ppy_lti2_t;

/* First-order low-pass 1/(1 + s/ω). */
typedef struct {
    ppy_real a, ramp;
    ppy_real y, u_last;
} ppy_lowpass_t;

typedef struct {
    ppy_real lambda1, lambda2;
    ppy_lti2_t hy, hv;
    ppy_lowpass_t v_filter;
    ppy_real y_last, v_last;
} ppy_regressor_t;

typedef struct {
    ppy_est_real theta[4];
    ppy_est_real p[4][4];
    ppy_est_real lambda, c, inv_lambda;
    ppy_est_real theta_min, theta_max;
    ppy_est_real delta;      /* stabilized: the prior's information per PRIOR_EVERY steps; 0 with trace */
    ppy_est_real held_above; /* p_max/2 */
    ppy_est_real trace_max;  /* the trace cap; +inf with stabilized forgetting */
    int trace_cap;       /* bound = trace */
    ppy_est_real p0;
    ppy_est_real theta0[4];
    uint32_t p_resets, trace_caps;
    ppy_est_real u[4];
    ppy_est_real lambda_max;
    uint32_t prior_in, check_in;
    int bound_active;
} ppy_estimator_t;

typedef struct {
    ppy_real b1m, b2m, a1m, a2m;
    ppy_real x, r_last, y_last;
    ppy_real last_command;
    int has_last;
} ppy_mf_law_t;

typedef struct {
    ppy_real kp, ki, kd, wd, v_limit, h;
    ppy_lowpass_t lp;
    ppy_real integral, e_last;
    int has_e_last;
    ppy_real last_command;
    uint32_t frozen_steps;
} ppy_pid_t;

/* The reference: a constant and phasors rotated every step, re-anchored on the exact phase
 * every PPY_REF_REANCHOR steps (as the Rust core's SignalGen). */
#define PPY_REF_REANCHOR 1024u
typedef struct {
    double h;
    uint64_t k;
    double constant;
    uint32_t n_sines;
    double amp[PPY_REF_MAX_TERMS], freq_hz[PPY_REF_MAX_TERMS];
    double c[PPY_REF_MAX_TERMS], s[PPY_REF_MAX_TERMS];
    double cr[PPY_REF_MAX_TERMS], sr[PPY_REF_MAX_TERMS];
} ppy_refgen_t;

typedef struct {
    ppy_ctrl_kind_t kind;
    ppy_real h;
    double h_d;
    ppy_refgen_t ref;
    ppy_lti2_t gm;           /* y_m = G_m[r] */
    ppy_lowpass_t out_filter; /* on the measured y */
    int filter_started;
    ppy_real y_held;
    ppy_real v_applied;
    ppy_real v_limit, v_warn;
    double budget_s, above_warn_s;
    ppy_regressor_t reg;
    ppy_estimator_t est;
    ppy_mf_law_t law;
    ppy_real fixed_theta[4];
    ppy_pid_t pid;
} ppy_loop_t;

/* What one step gives. */
typedef struct {
    double r;           /* reference, mm */
    ppy_real ym;        /* G_m[r], mm */
    ppy_real y;         /* the filtered y the controller used, mm */
    ppy_real v_request; /* the controller's command before the guard, V */
    ppy_real v;         /* the voltage to apply, V (within ±v_limit; 0 for a non-finite command) */
    double theta[4];    /* θ̂ (adaptive), θ (fixed-mf), 0 (pid) */
    uint32_t flags;     /* PPY_CF_* */
    int budget_used_up; /* the time above v_warn exceeded guard.above_warn_budget_s: stop */
} ppy_step_t;

/* Checks cfg (the profile's ranges) and sets the loop up at rest. NULL on success, else the
 * refused key ("controller.estimator.beta") — the loop is then unusable. */
const char *ppy_loop_init(ppy_loop_t *loop, const ppy_loop_cfg_t *cfg);

/* One sample: y_mm the sensor's reading (mm), valid = 0 for a missing or overrange sample
 * (the loop then holds the last filtered output, as the Rust runner does). The voltage in
 * out->v is the one to hold until the next sample; the loop takes it as applied. */
void ppy_loop_step(ppy_loop_t *loop, double y_mm, int valid, ppy_step_t *out);

/* The parts, for tests and benches. */
void ppy_refgen_init(ppy_refgen_t *g, const ppy_term_t *terms, uint32_t n, double h);
double ppy_refgen_next(ppy_refgen_t *g);
void ppy_lti2_init(ppy_lti2_t *f, double n1, double n2, double d1, double d2, double h);
ppy_real ppy_lti2_step(ppy_lti2_t *f, ppy_real u);
ppy_real ppy_lti2_step_ramp(ppy_lti2_t *f, ppy_real u);
void ppy_lowpass_init(ppy_lowpass_t *f, double corner_hz, double h);
ppy_real ppy_lowpass_step(ppy_lowpass_t *f, ppy_real u);
ppy_real ppy_lowpass_step_ramp(ppy_lowpass_t *f, ppy_real u);
void ppy_estimator_init(ppy_estimator_t *e, const ppy_estimator_cfg_t *cfg, double h);
ppy_est_real ppy_estimator_update(ppy_estimator_t *e, const ppy_est_real phi[4], ppy_est_real z);

#ifdef __cplusplus
}
#endif
#endif
