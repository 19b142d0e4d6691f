#include "dac.h"

#include <stddef.h>

/* num / den rounded half away from zero; den > 0. */
static int64_t div_round(int64_t num, int64_t den)
{
    return num >= 0 ? (num + den / 2) / den : -((-num + den / 2) / den);
}

int32_t ppy_dac_uv_of_code(const ppy_dac_t *d, int32_t code)
{
    return (int32_t)div_round((int64_t)(code - d->zero_code) * d->span_uv, 4096);
}

int32_t ppy_dac_clip(const ppy_dac_t *d, int32_t uv, int *clipped)
{
    int32_t v = uv < d->v_min_uv ? d->v_min_uv : uv > d->v_max_uv ? d->v_max_uv : uv;
    if (clipped != NULL) {
        *clipped = v != uv;
    }
    return v;
}

uint32_t ppy_dac_code(const ppy_dac_t *d, int32_t uv, int32_t *driven_uv, int *clipped)
{
    int32_t v = ppy_dac_clip(d, uv, clipped);
    int64_t code = d->zero_code + div_round((int64_t)v * 4096, d->span_uv);
    /* The range lies within the follower's codes (board.h checks it at build time); this clip
     * only guards a table built wrong. */
    code = code < d->code_min ? d->code_min : code > d->code_max ? d->code_max : code;
    if (driven_uv != NULL) {
        *driven_uv = v;
    }
    return (uint32_t)code;
}

void ppy_dac_range(int32_t zero_code, int32_t span_uv, int32_t code_min, int32_t code_max,
                   int32_t safe_uv, int64_t set_lo, int64_t set_hi, int32_t *lo, int32_t *hi)
{
    int64_t rmin = (int64_t)(code_min - zero_code) * span_uv / 4096;
    int64_t rmax = (int64_t)(code_max - zero_code) * span_uv / 4096;
    rmin = rmin < -(int64_t)safe_uv ? -(int64_t)safe_uv : rmin;
    rmax = rmax > safe_uv ? safe_uv : rmax;
    rmin = rmin < set_lo ? set_lo : rmin;
    rmax = rmax > set_hi ? set_hi : rmax;
    *lo = (int32_t)rmin;
    *hi = (int32_t)rmax;
}
