/* The net time of a span of the loop's work (span.h). */
#include "span.h"

uint32_t ppy_span_cycles(ppy_span_t a, ppy_span_t b, uint32_t *faults)
{
    uint32_t all = b.cycles - a.cycles, isr = b.isr - a.isr;
    if (isr > all) {
        (*faults)++;
        return 0;
    }
    return all - isr;
}

void ppy_span_max(uint32_t *max, uint32_t v)
{
    if (v > *max) {
        *max = v;
    }
}
