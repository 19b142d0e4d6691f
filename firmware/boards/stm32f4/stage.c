#include "stage.h"

void ppy_stage_init(ppy_stage_t *s, uint32_t now_us, uint32_t settle_us, uint32_t open_us,
                    uint32_t off_after_us)
{
    s->enabled = 0;
    s->dac_uv = 0;
    s->zero_since_us = now_us;
    s->on_since_us = now_us;
    s->shunt_open = 0;
    s->armed = 0;
    s->armed_us = now_us;
    s->settle_us = settle_us;
    s->open_us = open_us;
    s->off_after_us = off_after_us;
}

/* How long the DAC has held 0 V; 0 while it holds anything else. */
static uint32_t zero_for_us(const ppy_stage_t *s, uint32_t now_us)
{
    return s->dac_uv == 0 ? now_us - s->zero_since_us : 0u;
}

void ppy_stage_arm(ppy_stage_t *s, uint32_t now_us)
{
    s->armed = 1;
    s->armed_us = now_us;
}

int ppy_stage_step(ppy_stage_t *s, uint32_t now_us, int streaming, int32_t want_uv)
{
    int32_t dac = s->dac_uv;
    int was = s->enabled;
    if (s->armed && now_us - s->armed_us >= s->off_after_us) {
        s->armed = 0; /* no START came: off as after a stop */
    }
    /* The shunt has opened once the enable has been high for open_us, whatever streams. */
    if (s->enabled && !s->shunt_open && now_us - s->on_since_us >= s->open_us) {
        s->shunt_open = 1;
    }
    if (streaming || s->armed) {
        if (!s->enabled && dac == 0 && zero_for_us(s, now_us) >= s->settle_us) {
            s->enabled = 1; /* the DAC stays at 0 V for this pass, and until the shunt opens */
            s->on_since_us = now_us;
        }
        /* Armed but not streaming (READY after CONFIGURE): on, the shunt open, 0 V driven. */
        dac = streaming && s->shunt_open ? want_uv : 0;
    } else if (dac != 0) {
        dac = 0; /* the stage brings the actuator to 0 V before it goes off */
    } else if (s->enabled && zero_for_us(s, now_us) >= s->off_after_us) {
        s->enabled = 0;
        s->shunt_open = 0;
    }
    if (dac == 0 && s->dac_uv != 0) {
        s->zero_since_us = now_us;
    } else if (zero_for_us(s, now_us) > PPY_STAGE_ZERO_CAP_US) {
        /* Held long enough for any limit: keep the span short of the clock's wrap. */
        s->zero_since_us = now_us - PPY_STAGE_ZERO_CAP_US;
    }
    s->dac_uv = dac;
    return s->enabled != was;
}

int32_t ppy_stage_will_drive(const ppy_stage_t *s, int32_t want_uv)
{
    return s->enabled && s->shunt_open ? want_uv : 0;
}
