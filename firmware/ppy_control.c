/*
 * The control loop of the Rust core in portable C99 (see ppy_control.h). Each function mirrors
 * the Rust one it names, operation for operation where the order matters for rounding, so
 * that firmware/test/control_vectors.bin holds both to 1e-9.
 */
#include "ppy_control.h"

#include <math.h>
#include <stddef.h>

#define PPY_PI 3.14159265358979323846
#define R(x) ((ppy_real)(x))

#ifdef PPY_CONTROL_FLOAT
#define REXP expf
#else
#define REXP exp
#endif
#define E(x) ((ppy_est_real)(x))
#if defined(PPY_CONTROL_FLOAT) && defined(PPY_CONTROL_FLOAT_ESTIMATOR)
#define ESQRT sqrtf
#else
#define ESQRT sqrt
#endif
#define EINF ((ppy_est_real)INFINITY)

/* Samples between two steps of the prior, and between two checks of the bound (estimator.rs). */
#define PRIOR_EVERY 16u
#define BOUND_CHECK_EVERY 128u
#define CHECK_AT (PRIOR_EVERY / 2u) /* the bound check's sample: never a prior step's */

static int finite_r(ppy_real x) { return x - x == x - x; }
static int finite_e(ppy_est_real x) { return x - x == x - x; }
static int finite_d(double x) { return x - x == x - x; }

/* Rust's f64::clamp: NaN stays NaN. */
static ppy_real clamp_r(ppy_real x, ppy_real lo, ppy_real hi)
{
    if (x < lo) {
        return lo;
    }
    if (x > hi) {
        return hi;
    }
    return x;
}

static ppy_est_real clamp_e(ppy_est_real x, ppy_est_real lo, ppy_est_real hi)
{
    if (x < lo) {
        return lo;
    }
    if (x > hi) {
        return hi;
    }
    return x;
}

/* e^x − 1 without cancellation near 0: the series below 1/2, exp above (its cancellation
 * costs under two bits there). Only sqrt, exp, sin and cos come from libm. */
static double expm1_d(double x)
{
    if (fabs(x) < 0.5) {
        double term = x, sum = 0.0;
        int j;
        for (j = 2; j <= 24; j++) {
            sum += term;
            term *= x / (double)j;
        }
        return sum;
    }
    return exp(x) - 1.0;
}

static ppy_real expm1_r(ppy_real x)
{
#ifdef PPY_CONTROL_FLOAT
    if (fabsf(x) < 0.5f) {
        ppy_real term = x, sum = 0.0f;
        int j;
        for (j = 2; j <= 12; j++) {
            sum += term;
            term *= x / (ppy_real)j;
        }
        return sum;
    }
    return REXP(x) - 1.0f;
#else
    return expm1_d(x);
#endif
}

/* φ₁(x) = (1 − e^{−x})/x, x ≥ 0 (filters.rs). */
static double phi1_d(double x)
{
    if (x < 1e-300) {
        return 1.0;
    }
    return -expm1_d(-x) / x;
}

/* ψ and φ₂'s series (filters.rs, PSI and PHI2). */
static const ppy_real PSI[11] = {
    R(1.0 / 2.0),      R(1.0 / 6.0),        R(1.0 / 24.0),        R(1.0 / 120.0),
    R(1.0 / 720.0),    R(1.0 / 5040.0),     R(1.0 / 40320.0),     R(1.0 / 362880.0),
    R(1.0 / 3628800.0), R(1.0 / 39916800.0), R(1.0 / 479001600.0),
};
static const ppy_real PHI2[11] = {
    R(1.0 / 2.0),       R(2.0 / 6.0),         R(3.0 / 24.0),         R(4.0 / 120.0),
    R(5.0 / 720.0),     R(6.0 / 5040.0),      R(7.0 / 40320.0),      R(8.0 / 362880.0),
    R(9.0 / 3628800.0), R(10.0 / 39916800.0), R(11.0 / 479001600.0),
};

static ppy_real estrin11(ppy_real y, const ppy_real *c)
{
    ppy_real y2 = y * y, y4 = y2 * y2, y8 = y4 * y4;
    ppy_real r0 = (c[0] + c[1] * y) + (c[2] + c[3] * y) * y2;
    ppy_real r1 = (c[4] + c[5] * y) + (c[6] + c[7] * y) * y2;
    ppy_real r2 = (c[8] + c[9] * y) + c[10] * y2;
    return (r0 + r1 * y4) + r2 * y8;
}

static ppy_real estrin7(ppy_real y, const ppy_real *c)
{
    ppy_real y2 = y * y, y4 = y2 * y2;
    ppy_real r0 = (c[0] + c[1] * y) + (c[2] + c[3] * y) * y2;
    ppy_real r1 = (c[4] + c[5] * y) + c[6] * y2;
    return r0 + r1 * y4;
}

/* (e^{−x}, φ₁(x), φ₂(x)), x ≥ 0: the lag's one-step weights (filters.rs, lag_weights). */
static void lag_weights(ppy_real x, ppy_real *a, ppy_real *p1, ppy_real *p2)
{
    if (x < R(0.0625)) {
        ppy_real y = -x, psi;
        if (x < R(1.0 / 128.0)) {
            psi = estrin7(y, PSI);
            *p2 = estrin7(y, PHI2);
        } else {
            psi = estrin11(y, PSI);
            *p2 = estrin11(y, PHI2);
        }
        *p1 = R(1.0) - x * psi;
        *a = R(1.0) - x * *p1;
    } else {
        ppy_real em1 = expm1_r(-x);
        *a = R(1.0) + em1;
        *p1 = -em1 / x;
        *p2 = (-em1 - x * *a) / (x * x);
    }
}

/* e^M of a 4×4 matrix by scaling and squaring with a Taylor series (‖M/2^s‖ ≤ 1/2: 20 terms
 * leave under 1e-25); the filters' augmented matrices (Van Loan) have norms near h·λ. */
static void expm4(const double m[4][4], double out[4][4])
{
    double a[4][4], t[4][4], e[4][4], norm = 0.0;
    int i, j, k, n, s = 0;
    for (i = 0; i < 4; i++) {
        double row = 0.0;
        for (j = 0; j < 4; j++) {
            row += fabs(m[i][j]);
        }
        norm = row > norm ? row : norm;
    }
    while (norm > 0.5 && s < 200) {
        norm *= 0.5;
        s++;
    }
    for (i = 0; i < 4; i++) {
        for (j = 0; j < 4; j++) {
            a[i][j] = ldexp(m[i][j], -s);
        }
    }
    /* Horner: e = I + a(I + a/2(I + a/3(…))). */
    for (i = 0; i < 4; i++) {
        for (j = 0; j < 4; j++) {
            e[i][j] = i == j ? 1.0 : 0.0;
        }
    }
    for (n = 20; n >= 1; n--) {
        for (i = 0; i < 4; i++) {
            for (j = 0; j < 4; j++) {
                double sum = 0.0;
                for (k = 0; k < 4; k++) {
                    sum += a[i][k] * e[k][j];
                }
                t[i][j] = sum / (double)n + (i == j ? 1.0 : 0.0);
            }
        }
        for (i = 0; i < 4; i++) {
            for (j = 0; j < 4; j++) {
                e[i][j] = t[i][j];
            }
        }
    }
    for (; s > 0; s--) {
        for (i = 0; i < 4; i++) {
            for (j = 0; j < 4; j++) {
                double sum = 0.0;
                for (k = 0; k < 4; k++) {
                    sum += e[i][k] * e[k][j];
                }
                t[i][j] = sum;
            }
        }
        for (i = 0; i < 4; i++) {
            for (j = 0; j < 4; j++) {
                e[i][j] = t[i][j];
            }
        }
    }
    for (i = 0; i < 4; i++) {
        for (j = 0; j < 4; j++) {
            out[i][j] = e[i][j];
        }
    }
}

/* ---- filters.rs: Lti2, LowPass1 ---- */

void ppy_lti2_init(ppy_lti2_t *f, double n1, double n2, double d1, double d2, double h)
{
    const double m[4][4] = {
        {0.0, h, 0.0, 0.0},
        {-d2 * h, -d1 * h, h, 0.0},
        {0.0, 0.0, 0.0, 1.0},
        {0.0, 0.0, 0.0, 0.0},
    };
    double e[4][4];
    int i;
    expm4(m, e);
    f->n1 = R(n1);
    f->n2 = R(n2);
    for (i = 0; i < 2; i++) {
        f->phi[i][0] = R(e[i][0]);
        f->phi[i][1] = R(e[i][1]);
        f->gamma[i] = R(e[i][2]);
        f->ramp[i] = R(e[i][3]);
        f->x[i] = R(0.0);
    }
    f->u_last = R(0.0);
}

ppy_real ppy_lti2_step(ppy_lti2_t *f, ppy_real u)
{
    ppy_real x1 = f->x[0], x2 = f->x[1];
    f->x[0] = f->phi[0][0] * x1 + f->phi[0][1] * x2 + f->gamma[0] * u;
    f->x[1] = f->phi[1][0] * x1 + f->phi[1][1] * x2 + f->gamma[1] * u;
    f->u_last = u;
    return f->n2 * f->x[0] + f->n1 * f->x[1];
}

ppy_real ppy_lti2_step_ramp(ppy_lti2_t *f, ppy_real u)
{
    ppy_real x1 = f->x[0], x2 = f->x[1];
    ppy_real u0 = f->u_last, du = u - f->u_last;
    f->x[0] = f->phi[0][0] * x1 + f->phi[0][1] * x2 + f->gamma[0] * u0 + f->ramp[0] * du;
    f->x[1] = f->phi[1][0] * x1 + f->phi[1][1] * x2 + f->gamma[1] * u0 + f->ramp[1] * du;
    f->u_last = u;
    return f->n2 * f->x[0] + f->n1 * f->x[1];
}

void ppy_lowpass_init(ppy_lowpass_t *f, double corner_hz, double h)
{
    double wh = 2.0 * PPY_PI * corner_hz * h;
    f->a = R(exp(-wh));
    f->ramp = R(1.0 - phi1_d(wh));
    f->y = R(0.0);
    f->u_last = R(0.0);
}

ppy_real ppy_lowpass_step(ppy_lowpass_t *f, ppy_real u)
{
    f->y = f->a * f->y + (R(1.0) - f->a) * u;
    f->u_last = u;
    return f->y;
}

ppy_real ppy_lowpass_step_ramp(ppy_lowpass_t *f, ppy_real u)
{
    ppy_real u0 = f->u_last;
    f->y = f->a * f->y + (R(1.0) - f->a) * u0 + f->ramp * (u - u0);
    f->u_last = u;
    return f->y;
}

static void lowpass_settle_at(ppy_lowpass_t *f, ppy_real u)
{
    f->y = u;
    f->u_last = u;
}

/* ---- signal.rs: SignalGen ---- */

void ppy_refgen_init(ppy_refgen_t *g, const ppy_term_t *terms, uint32_t n, double h)
{
    uint32_t i;
    g->h = h;
    g->k = 0;
    g->constant = 0.0;
    g->n_sines = 0;
    for (i = 0; i < n && i < PPY_REF_MAX_TERMS; i++) {
        if (terms[i].kind == PPY_TERM_STEP) {
            g->constant += terms[i].amp;
        } else {
            uint32_t j = g->n_sines++;
            double wh = 2.0 * PPY_PI * terms[i].freq_hz * h;
            g->amp[j] = terms[i].amp;
            g->freq_hz[j] = terms[i].freq_hz;
            g->c[j] = 1.0;
            g->s[j] = 0.0;
            g->cr[j] = cos(wh);
            g->sr[j] = sin(wh);
        }
    }
}

double ppy_refgen_next(ppy_refgen_t *g)
{
    double value = g->constant;
    uint32_t j;
    if (g->k % PPY_REF_REANCHOR == 0 && g->k > 0) {
        double t = (double)g->k * g->h;
        for (j = 0; j < g->n_sines; j++) {
            double phase = 2.0 * PPY_PI * g->freq_hz[j] * t;
            g->c[j] = cos(phase);
            g->s[j] = sin(phase);
        }
    }
    for (j = 0; j < g->n_sines; j++) {
        double c = g->c[j], s = g->s[j];
        value += g->amp[j] * s;
        g->c[j] = c * g->cr[j] - s * g->sr[j];
        g->s[j] = s * g->cr[j] + c * g->sr[j];
    }
    g->k++;
    return value;
}

/* ---- estimator.rs: Regressor, Estimator ---- */

static void regressor_init(ppy_regressor_t *r, double l1, double l2, double h, double out_hz)
{
    r->lambda1 = R(l1);
    r->lambda2 = R(l2);
    ppy_lti2_init(&r->hy, 0.0, 1.0, l1, l2, h);
    ppy_lti2_init(&r->hv, 0.0, 1.0, l1, l2, h);
    ppy_lowpass_init(&r->v_filter, out_hz, h);
    r->y_last = R(0.0);
    r->v_last = R(0.0);
}

/* (φ, z) for the step that ended with y, V held over it (V filtered like y, then ramping). */
static ppy_real regressor_push(ppy_regressor_t *r, ppy_real v_applied, ppy_real y, ppy_real phi[4])
{
    ppy_real v = finite_r(v_applied) ? v_applied : r->v_last;
    ppy_real hy, shy;
    if (!finite_r(y)) {
        y = r->y_last;
    }
    r->y_last = y;
    r->v_last = v;
    (void)ppy_lti2_step_ramp(&r->hy, y);
    (void)ppy_lti2_step_ramp(&r->hv, ppy_lowpass_step(&r->v_filter, v));
    hy = r->hy.x[0];
    shy = r->hy.x[1];
    phi[0] = -shy;
    phi[1] = -hy;
    phi[2] = r->hv.x[1];
    phi[3] = r->hv.x[0];
    return y - r->lambda1 * shy - r->lambda2 * hy;
}

/* P·x for a symmetric P, as the sum of P's rows weighted by x (estimator.rs, mat_vec). */
static void mat_vec(ppy_est_real (*p)[4], const ppy_est_real x[4], ppy_est_real out[4])
{
    int k, j;
    for (j = 0; j < 4; j++) {
        out[j] = E(0.0);
    }
    for (k = 0; k < 4; k++) {
        for (j = 0; j < 4; j++) {
            out[j] += p[k][j] * x[k];
        }
    }
}

static ppy_est_real dot4(const ppy_est_real a[4], const ppy_est_real b[4])
{
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3];
}

static ppy_est_real trace_p(const ppy_estimator_t *e)
{
    return e->p[0][0] + e->p[1][1] + e->p[2][2] + e->p[3][3];
}

static void cap_trace(ppy_estimator_t *e)
{
    ppy_est_real tr = trace_p(e);
    if (tr > e->trace_max) {
        ppy_est_real s = e->trace_max / tr;
        int i, j;
        for (i = 0; i < 4; i++) {
            for (j = 0; j < 4; j++) {
                e->p[i][j] *= s;
            }
        }
        e->trace_caps++;
        e->bound_active = 1;
    }
}

static void reset_p(ppy_estimator_t *e)
{
    int i, j;
    for (i = 0; i < 4; i++) {
        for (j = 0; j < 4; j++) {
            e->p[i][j] = i == j ? e->p0 : E(0.0);
        }
    }
    cap_trace(e);
}

void ppy_estimator_init(ppy_estimator_t *e, const ppy_estimator_cfg_t *cfg, double h)
{
    double lambda = exp(-cfg->beta * h);
    int i;
    e->lambda = E(lambda);
    e->c = E(h * phi1_d(cfg->beta * h));
    e->inv_lambda = E(1.0 / lambda);
    e->theta_min = E(cfg->theta_min);
    e->theta_max = E(cfg->theta_max);
    if (cfg->bound == PPY_BOUND_STABILIZED) {
        double nh = (double)PRIOR_EVERY * h;
        double one_minus = cfg->beta * nh * phi1_d(cfg->beta * nh);
        e->delta = E(one_minus / cfg->p_max);
        e->trace_max = EINF;
        e->trace_cap = 0;
    } else {
        e->delta = E(0.0);
        e->trace_max = E(cfg->trace_max);
        e->trace_cap = 1;
    }
    e->held_above = E(0.5 * cfg->p_max);
    e->p0 = E(cfg->p0);
    for (i = 0; i < 4; i++) {
        e->theta0[i] = clamp_e(E(cfg->theta0[i]), e->theta_min, e->theta_max);
        e->theta[i] = e->theta0[i];
        e->u[i] = E(0.5);
    }
    e->p_resets = 0;
    e->trace_caps = 0;
    e->lambda_max = e->p0;
    e->prior_in = PRIOR_EVERY;
    e->check_in = BOUND_CHECK_EVERY / PRIOR_EVERY;
    e->bound_active = 0;
    reset_p(e);
}

/* One power-iteration step towards λ_max(P); the stabilized bound acts above p_max/2. */
static void check_bound(ppy_estimator_t *e)
{
    ppy_est_real w[4], norm;
    int i;
    mat_vec(e->p, e->u, w);
    norm = ESQRT(dot4(w, w));
    if (norm > E(0.0) && finite_e(norm)) {
        e->lambda_max = norm;
        for (i = 0; i < 4; i++) {
            e->u[i] = w[i] / norm;
        }
    }
    if (e->delta > E(0.0)) {
        e->bound_active = e->lambda_max > e->held_above;
    }
}

/* Every PRIOR_EVERY samples: P ← P − δP², θ̂ ← Π[θ̂ + δ·P(θ0 − θ̂)]; every 8th makes the bound check due. */
static void prior_step(ppy_estimator_t *e)
{
    int i, j;
    e->prior_in = PRIOR_EVERY;
    if (e->delta > E(0.0)) {
        ppy_est_real q[4][4], to_prior[4], pull[4];
        int m;
        for (i = 0; i < 4; i++) {
            for (j = 0; j < 4; j++) {
                q[i][j] = e->p[i][j];
            }
        }
        /* (P²)_ij = Σ_k P_kj·P_ik in the order of estimator.rs's row sums; P_kj·P_ik is
         * P_ki·P_jk, so (P²)_ji is the same number: the upper triangle, mirrored. */
        for (i = 0; i < 4; i++) {
            for (j = i; j < 4; j++) {
                ppy_est_real sum = E(0.0);
                for (m = 0; m < 4; m++) {
                    sum += q[m][j] * q[i][m];
                }
                e->p[i][j] -= e->delta * sum;
                e->p[j][i] = e->p[i][j];
            }
        }
        for (i = 0; i < 4; i++) {
            to_prior[i] = e->theta0[i] - e->theta[i];
        }
        mat_vec(e->p, to_prior, pull);
        for (i = 0; i < 4; i++) {
            e->theta[i] = clamp_e(e->theta[i] + e->delta * pull[i], e->theta_min, e->theta_max);
        }
    }
    /* Due now; run CHECK_AT samples before the next prior step (estimator.rs). */
    e->check_in--;
}

ppy_est_real ppy_estimator_update(ppy_estimator_t *e, const ppy_est_real phi[4], ppy_est_real z)
{
    ppy_est_real err = z - dot4(phi, e->theta);
    ppy_est_real g[4], np[4][4], d[4], den, k, tr, ke;
    int i, j, ok;
    if (!finite_e(err)) {
        return E(NAN);
    }
    mat_vec(e->p, phi, g);
    den = e->lambda + e->c * dot4(phi, g);
    k = e->c / den;
    /* P is exactly symmetric (estimator.rs builds it so) and g_i·g_j is g_j·g_i: the lower
     * triangle is the upper one's numbers, bit for bit, at 10 of 16 entries' cost. */
    for (i = 0; i < 4; i++) {
        for (j = i; j < 4; j++) {
            np[i][j] = (e->p[i][j] - k * (g[i] * g[j])) * e->inv_lambda;
            np[j][i] = np[i][j];
        }
    }
    if (e->delta == E(0.0)) {
        e->bound_active = 0;
    }
    for (i = 0; i < 4; i++) {
        d[i] = np[i][i];
    }
    tr = d[0] + d[1] + d[2] + d[3];
    ok = d[0] > E(0.0) && d[1] > E(0.0) && d[2] > E(0.0) && d[3] > E(0.0) && tr < EINF;
    for (i = 0; i < 4; i++) {
        for (j = 0; j < 4; j++) {
            e->p[i][j] = np[i][j];
        }
    }
    if (!ok) {
        e->p_resets++;
        reset_p(e);
    } else if (tr > e->trace_max) {
        cap_trace(e);
    }
    ke = k * err;
    for (i = 0; i < 4; i++) {
        e->theta[i] = clamp_e(e->theta[i] + g[i] * ke, e->theta_min, e->theta_max);
    }
    e->prior_in--;
    if (e->prior_in == 0) {
        prior_step(e);
    } else if (e->check_in == 0 && e->prior_in == CHECK_AT) {
        e->check_in = BOUND_CHECK_EVERY / PRIOR_EVERY;
        check_bound(e);
    }
    return err;
}

/* ---- fixed_mf.rs: ModelFollowingLaw (30) ---- */

static void law_init(ppy_mf_law_t *l, const ppy_refmodel_cfg_t *rm)
{
    l->b1m = R(rm->b1m);
    l->b2m = R(rm->b2m);
    l->a1m = R(rm->a1m);
    l->a2m = R(rm->a2m);
    l->x = R(0.0);
    l->r_last = R(0.0);
    l->y_last = R(0.0);
    l->last_command = R(0.0);
    l->has_last = 0;
}

static ppy_real law_update(ppy_mf_law_t *l, const ppy_real theta[4], ppy_real r, ppy_real y,
                           ppy_real v_applied, ppy_real h)
{
    ppy_real a1 = theta[0], a2 = theta[1], b1 = theta[2], b2 = theta[3];
    ppy_real p, inv_b1, hb, a, phi1, phi2, w_old, w_new, c_r, c_y, u_old, u_new, x, v;
    if (l->has_last) {
        ppy_real excess = l->last_command - v_applied;
        if (finite_r(excess)) {
            l->x -= excess;
        }
    }
    p = b2 / b1;
    inv_b1 = R(1.0) / b1;
    hb = h * inv_b1;
    lag_weights(p * h, &a, &phi1, &phi2);
    w_old = phi2 * hb;
    w_new = phi1 * hb - w_old;
    c_r = l->b2m - l->b1m * p;
    c_y = (l->a2m - a2) - (l->a1m - a1) * p;
    u_old = c_r * l->r_last - c_y * l->y_last;
    u_new = c_r * r - c_y * y;
    x = a * l->x + w_old * u_old + w_new * u_new;
    v = (l->b1m * r - (l->a1m - a1) * y) * inv_b1 + x;
    l->has_last = 1;
    if (finite_r(v)) {
        l->x = x;
        l->r_last = r;
        l->y_last = y;
        l->last_command = v;
        return v;
    }
    l->last_command = R(0.0);
    return R(0.0);
}

/* ---- pid.rs ---- */

static void pid_init(ppy_pid_t *c, const ppy_pid_cfg_t *cfg, double v_limit, double h)
{
    c->kp = R(cfg->kp);
    c->ki = R(cfg->ki);
    c->kd = R(cfg->kd);
    c->wd = R(2.0 * PPY_PI * cfg->derivative_filter_hz);
    c->v_limit = R(v_limit);
    c->h = R(h);
    ppy_lowpass_init(&c->lp, cfg->derivative_filter_hz, h);
    c->integral = R(0.0);
    c->e_last = R(0.0);
    c->has_e_last = 0;
    c->last_command = R(0.0);
    c->frozen_steps = 0;
}

static ppy_real pid_update(ppy_pid_t *c, ppy_real ym, ppy_real y, ppy_real v_applied)
{
    ppy_real e = ym - y, e_prev, deriv, prop, step, candidate, cut, limited, v;
    if (!finite_r(e)) {
        return c->last_command;
    }
    if (c->has_e_last) {
        e_prev = c->e_last;
    } else {
        lowpass_settle_at(&c->lp, e);
        e_prev = e;
    }
    deriv = c->kd * c->wd * (e - ppy_lowpass_step_ramp(&c->lp, e));
    prop = c->kp * e;
    step = c->ki * c->h * R(0.5) * (e + e_prev);
    candidate = prop + c->integral + step + deriv;
    cut = c->last_command - v_applied;
    if (candidate > c->v_limit) {
        limited = R(1.0);
    } else if (candidate < -c->v_limit) {
        limited = R(-1.0);
    } else if ((cut < R(0.0) ? -cut : cut) >
               R(1e-9) * (R(1.0) + (c->last_command < R(0.0) ? -c->last_command : c->last_command))) {
        limited = cut > R(0.0) ? R(1.0) : R(-1.0);
    } else {
        limited = R(0.0);
    }
    if (limited * step > R(0.0)) {
        c->frozen_steps++;
    } else {
        c->integral = clamp_r(c->integral + step, -c->v_limit, c->v_limit);
    }
    c->e_last = e;
    c->has_e_last = 1;
    v = prop + c->integral + deriv;
    c->last_command = v;
    return v;
}

/* ---- the configuration's checks (the profile's ranges, keys.rs) ---- */

static int in_range(double x, double lo, double hi) { return finite_d(x) && lo <= x && x <= hi; }

static const char *check_cfg(const ppy_loop_cfg_t *c)
{
    const ppy_estimator_cfg_t *e = &c->estimator;
    const ppy_refmodel_cfg_t *m = &c->reference_model;
    double peak = 0.0;
    uint32_t i;
    if (!in_range(c->sample_rate_hz, 10.0, 10000.0)) {
        return "plant.sample_rate_hz";
    }
    if (!in_range(c->output_filter_hz, 0.1, 1000.0) || !(c->output_filter_hz < c->sample_rate_hz / 2.0)) {
        return "experiment.output_filter_hz";
    }
    if (!in_range(c->v_limit, 0.01, 10.0)) {
        return "guard.v_limit";
    }
    if (!in_range(c->v_warn, 0.01, 10.0) || c->v_warn > c->v_limit) {
        return "guard.v_warn";
    }
    if (!in_range(c->above_warn_budget_s, 0.0, 1e7)) {
        return "guard.above_warn_budget_s";
    }
    if (c->n_terms < 1 || c->n_terms > PPY_REF_MAX_TERMS) {
        return "experiment.reference";
    }
    for (i = 0; i < c->n_terms; i++) {
        const ppy_term_t *t = &c->terms[i];
        if ((t->kind != PPY_TERM_STEP && t->kind != PPY_TERM_SINE) || !finite_d(t->amp)) {
            return "experiment.reference";
        }
        if (t->kind == PPY_TERM_SINE &&
            !(in_range(t->freq_hz, 0.0, 1000.0) && t->freq_hz > 0.0 && t->freq_hz < c->sample_rate_hz / 2.0)) {
            return "experiment.reference";
        }
        peak += fabs(t->amp);
    }
    if (!(peak <= 100.0)) {
        return "experiment.reference";
    }
    if (!in_range(m->a1m, 0.01, 1000.0)) {
        return "controller.reference_model.a1m";
    }
    if (!in_range(m->a2m, 1e-4, 1e6)) {
        return "controller.reference_model.a2m";
    }
    if (!in_range(m->b2m, 1e-4, 1e6)) {
        return "controller.reference_model.b2m";
    }
    if (!in_range(m->b1m, 0.0, 1000.0)) {
        return "controller.reference_model.b1m";
    }
    switch (c->kind) {
    case PPY_CTRL_ADAPTIVE:
        if (!in_range(e->beta, 1e-6, 10.0)) {
            return "controller.estimator.beta";
        }
        if (!in_range(e->lambda1, 0.01, 1000.0)) {
            return "controller.estimator.lambda1";
        }
        if (!in_range(e->lambda2, 1e-4, 1e6)) {
            return "controller.estimator.lambda2";
        }
        if (!in_range(e->theta_min, 1e-12, 100.0) || !(e->theta_min < e->theta_max)) {
            return "controller.estimator.theta_min";
        }
        if (!in_range(e->theta_max, 1.0, 1e12)) {
            return "controller.estimator.theta_max";
        }
        for (i = 0; i < 4; i++) {
            if (!in_range(e->theta0[i], e->theta_min, e->theta_max)) {
                return "controller.estimator.theta0";
            }
        }
        if (!in_range(e->p0, 1e-6, 1e9)) {
            return "controller.estimator.p0";
        }
        if (!in_range(e->p_max, 1e-6, 1e10)) {
            return "controller.estimator.p_max";
        }
        if (!in_range(e->trace_max, 1e-6, 1e11)) {
            return "controller.estimator.trace_max";
        }
        if (e->bound != PPY_BOUND_STABILIZED && e->bound != PPY_BOUND_TRACE) {
            return "controller.estimator.bound";
        }
        /* P starts inside its bound (estimator.rs, validate). */
        if (e->bound == PPY_BOUND_STABILIZED ? e->p0 > e->p_max : 4.0 * e->p0 > e->trace_max) {
            return "controller.estimator.p0";
        }
        break;
    case PPY_CTRL_PID:
        if (!in_range(c->pid.kp, 0.0, 1000.0)) {
            return "controller.pid.kp";
        }
        if (!in_range(c->pid.ki, 0.0, 1e4)) {
            return "controller.pid.ki";
        }
        if (!in_range(c->pid.kd, 0.0, 100.0)) {
            return "controller.pid.kd";
        }
        if (!in_range(c->pid.derivative_filter_hz, 0.1, 1e4)) {
            return "controller.pid.derivative_filter_hz";
        }
        break;
    case PPY_CTRL_FIXED_MF:
        for (i = 0; i < 4; i++) {
            if (!(finite_d(c->fixed_theta[i]) && c->fixed_theta[i] > 0.0)) {
                return "controller.fixed_mf.theta";
            }
        }
        break;
    default:
        return "controller.kind";
    }
    return NULL;
}

/* ---- the run loop's step (runner.rs, drive) ---- */

const char *ppy_loop_init(ppy_loop_t *loop, const ppy_loop_cfg_t *cfg)
{
    const char *bad = check_cfg(cfg);
    const ppy_refmodel_cfg_t *rm = &cfg->reference_model;
    double h;
    int i;
    if (bad != NULL) {
        return bad;
    }
    h = 1.0 / cfg->sample_rate_hz;
    loop->kind = cfg->kind;
    loop->h = R(h);
    loop->h_d = h;
    ppy_refgen_init(&loop->ref, cfg->terms, cfg->n_terms, h);
    ppy_lti2_init(&loop->gm, rm->b1m, rm->b2m, rm->a1m, rm->a2m, h);
    ppy_lowpass_init(&loop->out_filter, cfg->output_filter_hz, h);
    loop->filter_started = 0;
    loop->y_held = R(0.0);
    loop->v_applied = R(0.0);
    loop->v_limit = R(cfg->v_limit);
    loop->v_warn = R(cfg->v_warn);
    loop->budget_s = cfg->above_warn_budget_s;
    loop->above_warn_s = 0.0;
    regressor_init(&loop->reg, cfg->estimator.lambda1, cfg->estimator.lambda2, h, cfg->output_filter_hz);
    ppy_estimator_init(&loop->est, &cfg->estimator, h);
    law_init(&loop->law, rm);
    for (i = 0; i < 4; i++) {
        loop->fixed_theta[i] = R(cfg->fixed_theta[i]);
    }
    pid_init(&loop->pid, &cfg->pid, cfg->v_limit, h);
    return NULL;
}

void ppy_loop_step(ppy_loop_t *loop, double y_mm, int valid, ppy_step_t *out)
{
    double r = ppy_refgen_next(&loop->ref);
    ppy_real rr = R(r);
    ppy_real ym = ppy_lti2_step_ramp(&loop->gm, rr);
    ppy_real v_req, v, av;
    uint32_t flags = 0;
    int i;
    if (valid) {
        if (!loop->filter_started) {
            loop->filter_started = 1;
            lowpass_settle_at(&loop->out_filter, R(y_mm));
        }
        loop->y_held = ppy_lowpass_step_ramp(&loop->out_filter, R(y_mm));
    }
    switch (loop->kind) {
    case PPY_CTRL_ADAPTIVE: {
        ppy_real phi[4], theta[4];
        ppy_est_real phi_e[4];
        ppy_real z = regressor_push(&loop->reg, loop->v_applied, loop->y_held, phi);
        for (i = 0; i < 4; i++) {
            phi_e[i] = phi[i];
        }
        (void)ppy_estimator_update(&loop->est, phi_e, z);
        for (i = 0; i < 4; i++) {
            theta[i] = (ppy_real)loop->est.theta[i];
            out->theta[i] = (double)loop->est.theta[i];
        }
        v_req = law_update(&loop->law, theta, rr, loop->y_held, loop->v_applied, loop->h);
        if (loop->est.bound_active) {
            flags |= PPY_CF_P_BOUND;
        }
        break;
    }
    case PPY_CTRL_FIXED_MF:
        v_req = law_update(&loop->law, loop->fixed_theta, rr, loop->y_held, loop->v_applied, loop->h);
        for (i = 0; i < 4; i++) {
            out->theta[i] = (double)loop->fixed_theta[i];
        }
        break;
    default:
        v_req = pid_update(&loop->pid, ym, loop->y_held, loop->v_applied);
        for (i = 0; i < 4; i++) {
            out->theta[i] = 0.0;
        }
        break;
    }
    /* The guard (guard.rs, clip): a non-finite command is 0 V and counts as saturated. */
    if (!finite_r(v_req)) {
        flags |= PPY_CF_SATURATED;
        v = R(0.0);
    } else if (v_req > loop->v_limit || v_req < -loop->v_limit) {
        flags |= PPY_CF_SATURATED;
        v = v_req > R(0.0) ? loop->v_limit : -loop->v_limit;
    } else {
        v = v_req;
    }
    av = v < R(0.0) ? -v : v;
    if (av > loop->v_warn) {
        flags |= PPY_CF_ABOVE_WARN;
        loop->above_warn_s += loop->h_d;
    }
    loop->v_applied = v;
    out->r = r;
    out->ym = ym;
    out->y = loop->y_held;
    out->v_request = v_req;
    out->v = v;
    out->flags = flags;
    out->budget_used_up = loop->budget_s > 0.0 && loop->above_warn_s > loop->budget_s;
}
