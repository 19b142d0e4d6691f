#include "sense.h"

#include <stddef.h>

void ppy_sense_add(ppy_sense_acc_t *a, int32_t v_raw, int32_t i_raw, uint8_t flags)
{
    a->v_sum += v_raw;
    a->i_sum += i_raw;
    a->n++;
    a->flags |= flags;
}

uint32_t ppy_sense_take(ppy_sense_acc_t *a, int32_t *v_raw, int32_t *i_raw, uint8_t *flags)
{
    uint32_t n = a->n;
    if (n == 0u) {
        return 0;
    }
    *v_raw = (int32_t)(a->v_sum / (int64_t)n);
    *i_raw = (int32_t)(a->i_sum / (int64_t)n);
    *flags = a->flags;
    a->v_sum = a->i_sum = 0;
    a->n = 0;
    a->flags = 0;
    return n;
}

int32_t ppy_sense_scale(int32_t raw, int32_t zero, uint32_t n_per_count)
{
    int64_t x = ((int64_t)raw - zero) * (int64_t)n_per_count / 1000;
    if (x > INT32_MAX) {
        return INT32_MAX;
    }
    return x <= INT32_MIN ? INT32_MIN + 1 : (int32_t)x;
}

int32_t ppy_sense_sum16(const volatile uint16_t *conv, uint32_t n, uint32_t stride,
                        uint16_t margin, int *at_rail)
{
    uint32_t k, sum = 0;
    int rail = 0;
    for (k = 0; k < n; k++) {
        uint16_t c = conv[k * stride];
        sum += c;
        rail |= c < margin || c > 4095u - margin;
    }
    *at_rail = rail;
    return n == 0u ? 0 : (int32_t)(sum * 16u / n);
}

void ppy_outcheck_init(ppy_outcheck_t *c, int32_t margin_uv, uint32_t hold_us, int32_t r_iso_mohm)
{
    c->margin_uv = margin_uv;
    c->hold_us = hold_us;
    c->r_iso_mohm = r_iso_mohm;
    c->beyond = 0;
    c->since_us = 0;
}

int ppy_outcheck_step(ppy_outcheck_t *c, uint32_t now_us, int32_t v_driven_uv, int32_t v_sense_uv,
                      int32_t i_sense_ua)
{
    /* µA · mΩ / 1000 = µV: the drop across the isolation resistor. */
    int64_t out = (int64_t)v_sense_uv + (int64_t)i_sense_ua * c->r_iso_mohm / 1000;
    int64_t err = out - v_driven_uv;
    if (err <= c->margin_uv && err >= -(int64_t)c->margin_uv) {
        c->beyond = 0;
        return 0;
    }
    if (!c->beyond) {
        c->beyond = 1;
        c->since_us = now_us;
    }
    return now_us - c->since_us >= c->hold_us;
}
