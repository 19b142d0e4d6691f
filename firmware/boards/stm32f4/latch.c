#include "latch.h"

#include "ring.h" /* PPY_COMPILER_BARRIER */

void ppy_latch_arm(ppy_latch_t *l, uint32_t start_us, uint32_t period_us)
{
    l->head = 0;
    l->tail = 0;
    l->period_us = period_us;
    l->next_us = start_us + period_us;
    l->pending_missed = 0;
    l->missed_total = 0;
}

uint32_t ppy_latch_isr(ppy_latch_t *l, int32_t y, int overrange, uint32_t now_us)
{
    uint32_t h = l->head;
    uint32_t t = l->next_us;
    uint32_t late = now_us - t;
    ppy_latched_t *s;
    /* A clock read just before the nominal instant (rounding) is not late. */
    late = late > 0x7FFFFFFFu ? 0u : late;
    l->next_us = t + l->period_us;
    if (h - l->tail >= PPY_LATCH_DEPTH) {
        l->pending_missed++;
        l->missed_total++;
        return late;
    }
    s = &l->slot[h & (PPY_LATCH_DEPTH - 1u)];
    s->t_us = t;
    s->y = y;
    s->overrange = (uint8_t)(overrange != 0);
    s->missed_before = l->pending_missed;
    s->late_us = late;
    l->pending_missed = 0;
    PPY_COMPILER_BARRIER();
    l->head = h + 1u;
    return late;
}

int ppy_latch_take(ppy_latch_t *l, ppy_latched_t *out)
{
    uint32_t t = l->tail;
    if (l->head == t) {
        return 0;
    }
    *out = l->slot[t & (PPY_LATCH_DEPTH - 1u)];
    PPY_COMPILER_BARRIER();
    l->tail = t + 1u;
    return 1;
}
