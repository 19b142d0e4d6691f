/*
 * The power stage's enable, sequenced with the DAC. The stage is switched on when the device
 * is configured (ppy_stage_arm) or streaming starts, and only while the DAC holds 0 V (and has
 * for settle_us); once streaming
 * stops (STOP, a new HELLO, the protocol watchdog's stop, a sensor fault) the DAC goes to 0 V
 * at once and the stage is switched off when it has held 0 V for off_after_us, so the stage
 * first brings the actuator to 0 V and is then left off while the device is idle. While the
 * stage is off the DAC holds 0 V whatever the core asks, and no step changes the enable and
 * the DAC together: the enable only ever changes with the DAC at 0 V, whatever order the
 * board applies them in. The enable also opens the normally-closed shunt across the actuator
 * (docs/firmware.md, "Output stage"), which takes open_us (a relay's operate time and its
 * bounce): the DAC holds 0 V until the stage has been on that long, so the amplifier never
 * drives a voltage into the closing or still-closed shunt, and what SAMPLE reports (dac_uv) is
 * what the actuator sees. Pure logic; host-tested in test/test_board.c.
 */
#ifndef PPY_STAGE_H
#define PPY_STAGE_H

#include <stdint.h>

/* settle_us, open_us and off_after_us are at most this (about 17 minutes). */
#define PPY_STAGE_ZERO_CAP_US 0x40000000u

typedef struct {
    int enabled;            /* the enable pin */
    int32_t dac_uv;         /* what the DAC is to hold */
    uint32_t zero_since_us; /* since when it has held 0 V (valid while dac_uv == 0) */
    uint32_t on_since_us;   /* since when the enable has been high (valid while enabled) */
    int shunt_open;         /* on for open_us: the shunt is open, the DAC may follow */
    int armed;              /* ppy_stage_arm: on at 0 V until off_after_us from armed_us */
    uint32_t armed_us;
    uint32_t settle_us;
    uint32_t open_us;
    uint32_t off_after_us;
} ppy_stage_t;

/* Stage off, DAC at 0 V since now_us. */
void ppy_stage_init(ppy_stage_t *s, uint32_t now_us, uint32_t settle_us, uint32_t open_us,
                    uint32_t off_after_us);
/* CONFIGURE came (the device READY): the stage goes on at 0 V now, as for a stream, so that
 * its shunt has opened by the START that follows; with no stream within off_after_us it goes
 * off again as after a stop. The DAC holds 0 V until streaming, the enable changes only at
 * 0 V, and nothing but 0 V is driven before the shunt has been open open_us. */
void ppy_stage_arm(ppy_stage_t *s, uint32_t now_us);
/* One pass of the loop: whether the core streams and the voltage it holds, at now_us (the
 * wrapping µs clock). Updates s->enabled and s->dac_uv; returns 1 if the enable changed. */
int ppy_stage_step(ppy_stage_t *s, uint32_t now_us, int streaming, int32_t want_uv);

/* What the stage drives once this turn's step has seen want_uv, while streaming: want_uv
 * through an open shunt, else 0 V. What a SAMPLE taken now reports. */
int32_t ppy_stage_will_drive(const ppy_stage_t *s, int32_t want_uv);

#endif
