/*
 * The sample-time latch: the sample interrupt stamps each reading with the instant of the
 * timer event that started it, and the main loop takes the readings in order. The instant is
 * t_start + (n + 1) * period, counted from the timer's own events: it carries neither the
 * interrupt's latency nor the main loop's, and it is on the same clock as board_micros().
 *
 * A reading the loop has not taken yet when DEPTH more have come is not overwritten: the
 * interrupt counts it as missed and the next stored reading says how many went before it, so
 * the loop can still give them sequence numbers (the host then sees a gap, never a shifted
 * time). Host-tested in test/test_board.c.
 */
#ifndef PPY_LATCH_H
#define PPY_LATCH_H

#include <stdint.h>

#define PPY_LATCH_DEPTH 16u /* a power of two: 16 periods of main-loop delay absorbed */

typedef struct {
    uint32_t t_us;          /* the sample instant on the board_micros() clock */
    int32_t y;              /* sensor counts */
    uint8_t overrange;
    uint32_t missed_before; /* readings dropped just before this one (the latch was full) */
    uint32_t late_us;       /* how long after t_us the interrupt ran (for the statistics) */
} ppy_latched_t;

typedef struct {
    ppy_latched_t slot[PPY_LATCH_DEPTH];
    volatile uint32_t head; /* the interrupt's */
    volatile uint32_t tail; /* the loop's */
    uint32_t period_us;
    uint32_t next_us;       /* instant of the next timer event (interrupt-owned once armed) */
    uint32_t pending_missed;
    uint32_t missed_total;
} ppy_latch_t;

/* With the timer stopped: empty the latch; the first event will come at start_us + period. */
void ppy_latch_arm(ppy_latch_t *l, uint32_t start_us, uint32_t period_us);
/* In the sample interrupt, once per timer event: now_us is board_micros() (statistics only).
 * Returns how late the interrupt ran after the event, µs. */
uint32_t ppy_latch_isr(ppy_latch_t *l, int32_t y, int overrange, uint32_t now_us);
/* In the loop: 1 and *out when a reading was waiting, oldest first. */
int ppy_latch_take(ppy_latch_t *l, ppy_latched_t *out);

#endif
