/*
 * The output sense (docs/firmware.md, "Output sense"): the voltage at the actuator's terminal
 * and the current into it, each a raw reading on the scale of a sum of 16 conversions, averaged
 * between two reports (SENSE, docs/protocol.md §15.1), converted with the record's zero and
 * scale; and the output-stage check: the stage's output as sensed (the terminal's voltage plus
 * the drop across the 1 Ω isolation resistor) against what the board drives, beyond a margin
 * for a time a fault. Pure integer logic; host-tested in test/test_board.c.
 */
#ifndef PPY_SENSE_H
#define PPY_SENSE_H

#include <stdint.h>

/* The readings since the last report (the sample interrupt adds, the loop takes). */
typedef struct {
    int64_t v_sum, i_sum;
    uint32_t n;
    uint8_t flags; /* PPY_SENSE_V_OVERRANGE / I_OVERRANGE of any reading since the last */
} ppy_sense_acc_t;

void ppy_sense_add(ppy_sense_acc_t *a, int32_t v_raw, int32_t i_raw, uint8_t flags);
/* The means (truncated) and flags since the last take, and starts again; 0 if none came. */
uint32_t ppy_sense_take(ppy_sense_acc_t *a, int32_t *v_raw, int32_t *i_raw, uint8_t *flags);

/* (raw - zero) * n_per_count / 1000, truncated towards zero (§15.1): µV from nV a count, µA
 * from nA a count; clipped to the int32 range short of i32::MIN (which means "not measured"). */
int32_t ppy_sense_scale(int32_t raw, int32_t zero, uint32_t n_per_count);

/* The 16-conversion sum of n conversions (n of 1 ... 16, each 0 ... 4095), scaled to 16;
 * *at_rail 1 if any conversion lies within margin codes of either rail. */
int32_t ppy_sense_sum16(const volatile uint16_t *conv, uint32_t n, uint32_t stride,
                        uint16_t margin, int *at_rail);

/* The output-stage check: a fault when |v_sense + i_sense·r_iso − v_driven| > margin_uv on
 * every check for at least hold_us. */
typedef struct {
    int32_t margin_uv;
    uint32_t hold_us;
    int32_t r_iso_mohm; /* the isolation resistor between the stage's output and the terminal */
    int beyond;         /* the last check was beyond the margin */
    uint32_t since_us;  /* since when, while beyond */
} ppy_outcheck_t;

void ppy_outcheck_init(ppy_outcheck_t *c, int32_t margin_uv, uint32_t hold_us, int32_t r_iso_mohm);
/* One check at now_us (a wrapping µs clock); 1 when the mismatch has lasted hold_us. A check
 * within the margin starts the time again; so does ppy_outcheck_init. */
int ppy_outcheck_step(ppy_outcheck_t *c, uint32_t now_us, int32_t v_driven_uv, int32_t v_sense_uv,
                      int32_t i_sense_ua);

#endif
