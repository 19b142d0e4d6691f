/*
 * The time of a piece of the main loop's work (handling one frame, turning a reading into
 * its SAMPLE frame), net of the sample interrupt's time in between: two reads of the cycle
 * counter and of the interrupt's running total of cycles (board_isr_cycles_total).
 *
 * The two reads of one end must be a pair: an interrupt that completes between them would be
 * counted in one and not in the other. Read as "counter, then total" at the end of a span, an
 * interrupt after the counter read was subtracted although the span did not contain it: under
 * -icount a SET_VOLTAGE of 861 counts with the 1 kHz sample interrupt's 1475 after it read
 * 861 - 1475 = 2^32 - 614 (the timing table's 2^31 - 1, the most mawk's %d prints). ppy_span_take re-reads until no interrupt came in between.
 * Host-tested in test/test_board.c.
 */
#ifndef PPY_SPAN_H
#define PPY_SPAN_H

#include <stdint.h>

typedef struct {
    uint32_t cycles; /* the cycle counter (wraps) */
    uint32_t isr;    /* the sample interrupt's total of cycles at that instant (wraps) */
} ppy_span_t;

/* One end of a span: the counter read between two equal reads of *isr_total (which only an
 * interrupt changes), so that no interrupt completed between the pair's two values. Inline, so
 * that the firmware's call of its counter is a direct one (and in the stack figure's graph). */
static inline ppy_span_t ppy_span_take(uint32_t (*cycles)(void),
                                       const volatile uint32_t *isr_total)
{
    ppy_span_t s;
    do {
        s.isr = *isr_total;
        s.cycles = cycles();
    } while (s.isr != *isr_total);
    return s;
}

/* The cycles from a to b less the interrupts' cycles in between, on the wrapping counters.
 * A pair of ends that says the interrupts took more than all of the span cannot come from
 * ppy_span_take on a counter that only goes forward: 0 then, and *faults counts it. */
uint32_t ppy_span_cycles(ppy_span_t a, ppy_span_t b, uint32_t *faults);

/* *max = v if v is larger. */
void ppy_span_max(uint32_t *max, uint32_t v);

#endif
