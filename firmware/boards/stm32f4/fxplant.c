#include "fxplant.h"

/* x / 2^n rounded half away from zero, without shifting a negative number (whose right
 * shift C99 leaves to the implementation). */
static int64_t div_pow2_round(int64_t x, unsigned n)
{
    int64_t half = (int64_t)1 << (n - 1u);
    if (x >= 0) {
        return (x + half) >> n;
    }
    return -((-x + half) >> n);
}

/* d * k / 2^32 rounded half away from zero, for |d| < 2^44 and 0 < k <= 2^28, in two
 * partial products that each fit 64 bits. */
static int64_t mul_q32(int64_t d, int32_t k)
{
    uint64_t m = (uint64_t)(d < 0 ? -d : d);
    uint64_t hi = (m >> 16) * (uint64_t)k; /* < 2^56 */
    uint64_t lo = (m & 0xFFFFu) * (uint64_t)k; /* < 2^44 */
    uint64_t r = (hi >> 16) + ((((hi & 0xFFFFu) << 16) + lo + 0x80000000u) >> 32);
    return d < 0 ? -(int64_t)r : (int64_t)r;
}

int ppy_fxplant_init(ppy_fxplant_t *m, const ppy_fxplant_params_t *p)
{
    int i;
    for (i = 0; i < 2; i++) {
        if (p->gain_q20[i] > PPY_FX_GAIN_MAX_Q20 || p->gain_q20[i] < -PPY_FX_GAIN_MAX_Q20 ||
            p->k_q32[i] <= 0 || p->k_q32[i] > PPY_FX_K_MAX_Q32) {
            return 0;
        }
        m->z[i] = 0;
    }
    if (p->range_nm <= 0) {
        return 0;
    }
    m->p = *p;
    m->carry_us = 0;
    return 1;
}

void ppy_fxplant_advance(ppy_fxplant_t *m, int32_t v_uv, uint32_t dt_us)
{
    int64_t v = v_uv > PPY_FX_V_LIMIT_UV ? PPY_FX_V_LIMIT_UV
                : v_uv < -PPY_FX_V_LIMIT_UV ? -PPY_FX_V_LIMIT_UV : v_uv;
    /* g V in nm, Q16 (the gains are Q20). */
    int64_t target0 = div_pow2_round((int64_t)m->p.gain_q20[0] * v, 4);
    int64_t target1 = div_pow2_round((int64_t)m->p.gain_q20[1] * v, 4);
    uint32_t t = m->carry_us + dt_us;
    /* The carry is below one step, so this cannot wrap for any dt the core accepts. */
    while (t >= PPY_FX_STEP_US) {
        m->z[0] += mul_q32(target0 - m->z[0], m->p.k_q32[0]);
        m->z[1] += mul_q32(target1 - m->z[1], m->p.k_q32[1]);
        t -= PPY_FX_STEP_US;
    }
    m->carry_us = t;
}

int32_t ppy_fxplant_y_nm(const ppy_fxplant_t *m)
{
    return (int32_t)div_pow2_round(m->z[0] + m->z[1], 16);
}

int32_t ppy_fxplant_counts(const ppy_fxplant_t *m, uint32_t pm_per_count, int *overrange)
{
    int64_t y = ppy_fxplant_y_nm(m);
    int64_t pm;
    int64_t q = (int64_t)pm_per_count;
    *overrange = 0;
    if (y > m->p.range_nm) {
        y = m->p.range_nm;
        *overrange = 1;
    } else if (y < -m->p.range_nm) {
        y = -m->p.range_nm;
        *overrange = 1;
    }
    pm = y * 1000;
    return (int32_t)(pm >= 0 ? (pm + q / 2) / q : -((-pm + q / 2) / q));
}
