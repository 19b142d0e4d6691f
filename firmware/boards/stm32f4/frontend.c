#include "frontend.h"

int ppy_frontend_read(const ppy_frontend_t *fe, const volatile uint16_t *conv, uint32_t n,
                      uint32_t *sum, int *over)
{
    uint32_t i, s = 0;
    int o = 0;
    for (i = 0; i < n; i++) {
        uint16_t v = conv[i];
        if (v < fe->code_lo || v > fe->code_hi) {
            o = 1;
        }
        s += v;
    }
    *sum = s;
    *over = o;
    return s < fe->open_below_sum ? PPY_FE_OPEN : PPY_FE_OK;
}

void ppy_fault_raise(volatile ppy_fault_t *f, uint32_t why)
{
    f->count++;
    if (f->first == 0u) {
        f->first = why;
    }
}

void ppy_fault_arm(volatile ppy_fault_t *f)
{
    f->first = 0u;
}
