/*
 * The DAC's code for a voltage at the actuator, clipped to the codes the follower after it
 * really follows, and the voltage that code drives: what SAMPLE reports (board.h has the stage
 * and the range; docs/firmware.md, "Output stage"). Pure integer logic; host-tested in
 * test/test_board.c.
 */
#ifndef PPY_DAC_H
#define PPY_DAC_H

#include <stdint.h>

/* DAC_CR's channel-1 bits (RM0090, "DAC control register"): the channel on with its output
 * buffer off. Buffered, PA4 swings only 0.2 ... VDDA - 0.2 V; unbuffered it swings to the
 * rails with an output impedance of up to 15 kOhm (the F4 datasheets' R_O), which the rig's
 * follower U4B (MCP6002: 1 pA, 10^13 Ohm) takes with no error and which the stage's R1 could
 * not (docs/firmware.md, "Output stage"). The value board_init is to write to DAC_CR. */
#define PPY_DAC_CR_EN1 (1u << 0)
#define PPY_DAC_CR_BOFF1 (1u << 1)
#define PPY_DAC_CR_CH1 (PPY_DAC_CR_EN1 | PPY_DAC_CR_BOFF1)

typedef struct {
    int32_t zero_code; /* the code that makes 0 V at the actuator */
    int32_t span_uv;   /* the stage's output over the DAC's 4096 codes, µV (> 0) */
    int32_t code_min;  /* the lowest and highest code the stage's input follows */
    int32_t code_max;
    int32_t v_min_uv;  /* the range the board drives: within what code_min ... code_max give */
    int32_t v_max_uv;
} ppy_dac_t;

/* The voltage code drives at the actuator, µV, rounded to nearest (half away from zero). */
int32_t ppy_dac_uv_of_code(const ppy_dac_t *d, int32_t code);
/* uv clipped to [v_min_uv, v_max_uv], what the board drives for it (to the DAC's half a
 * code); *clipped (if not NULL) 1 if it clipped. No division: SAMPLE's figure, every sample. */
int32_t ppy_dac_clip(const ppy_dac_t *d, int32_t uv, int *clipped);
/* The code for uv, after clipping uv to [v_min_uv, v_max_uv]; *driven_uv (if not NULL) is the
 * clipped voltage. Returns the code (within code_min ... code_max); *clipped 1 if uv was out. */
uint32_t ppy_dac_code(const ppy_dac_t *d, int32_t uv, int32_t *driven_uv, int *clipped);

/* The range a calibration gives (docs/protocol.md §15.1): codes code_min ... code_max through
 * zero_code and span_uv, truncated towards zero as board.h's V_REACH_*_UV, within ±safe_uv
 * and within [set_lo, set_hi] (a range the build set; the reach's own ends otherwise). */
void ppy_dac_range(int32_t zero_code, int32_t span_uv, int32_t code_min, int32_t code_max,
                   int32_t safe_uv, int64_t set_lo, int64_t set_hi, int32_t *lo, int32_t *hi);

#endif
