/*
 * One sample's 16 conversions from the sensor's front end (docs/firmware.md, "Analog front
 * end"): their sum, whether the reading is beyond the range (a conversion within a margin of
 * the buffer's rails, or past the network's window), and whether the input is open (a
 * 4-20 mA loop below 3.8 mA). Pure logic; host-tested in test/test_board.c.
 */
#ifndef PPY_FRONTEND_H
#define PPY_FRONTEND_H

#include <stdint.h>

typedef struct {
    uint16_t code_lo;   /* a conversion below this (or above code_hi) is beyond the range */
    uint16_t code_hi;
    uint32_t open_below_sum; /* a sum below this is an open input (0: not detectable) */
} ppy_frontend_t;

#define PPY_FE_OK 0
#define PPY_FE_OPEN 1 /* the input is open: a sensor fault, not a reading */

/* Sums the n conversions into *sum; *over = 1 if any is outside [code_lo, code_hi]. */
int ppy_frontend_read(const ppy_frontend_t *fe, const volatile uint16_t *conv, uint32_t n,
                      uint32_t *sum, int *over);

/* The sensor faults the interrupts raise (an ADC overrun, a DMA error, an open input) for the
 * loop: the first since the sampling was armed is the one reported (the others followed from
 * it), every one is counted; while one is held no reading is latched, and arming the ADC and
 * DMA again (the next START) is the recovery. */
typedef struct {
    uint32_t first; /* 0: none since the arm */
    uint32_t count; /* since reset */
} ppy_fault_t;

void ppy_fault_raise(volatile ppy_fault_t *f, uint32_t why);
void ppy_fault_arm(volatile ppy_fault_t *f);

#endif
