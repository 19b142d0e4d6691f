/*
 * ppybench serial DAQ, extension LOOP (docs/protocol.md §14, revision 1.2): the device side in
 * portable C99. The controller runs on the device (ppy_control.h) at its own sample clock; the
 * host configures it (LOOP_PARAM), starts it (LOOP_START), stops it (STOP) and reads every
 * sample from a ring that outlives the host's absence, through a send cursor that waits for
 * transmit room and never drops a sample.
 *
 * ppy_ld_t wraps the v1 device (ppy_device_t): every v1 frame and state keeps its v1 meaning,
 * and a v1 host never sees a difference. No heap, no hardware: the board feeds it frames, a
 * free-running 32-bit µs clock and sensor readings, drives the DAC to ppy_ld_dac_uv(), and
 * sends the frames ppy_ld_pending() gives while its transmit buffer takes them.
 */
#ifndef PPY_LOOP_H
#define PPY_LOOP_H

#include <stdint.h>

#include "ppy_control.h"
#include "ppy_protocol.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Samples the ring keeps: 6 s at the fastest loop rate (§14.4 asks for at least 5 s). A
 * sample is 14 bytes (t_us low word, y, v_uv, status; its seq is its place), θ̂ 20 bytes for
 * every tenth: 6000 · 14 + 602 · 20 = 96 040 bytes. */
#ifndef PPY_LOOP_RING
#define PPY_LOOP_RING 6000u
#endif
/* The θ̂ reports the ring holds: one every 10 samples, and one more where seq wraps (the
 * multiples of 10 are 6 apart across 2^32), and one spare. */
#define PPY_LOOP_EST_SLOTS (PPY_LOOP_RING / 10u + 2u)
#define PPY_LOOP_MAX_RATE_HZ 1000u
#define PPY_LOOP_CAPS 0x00000001u /* bit 0: LOOP */
#define PPY_CAL_CAPS 0x00000002u  /* bit 1: CAL (§15), once ppy_ld_enable_cal is called */
/* Parameter indices 0 … 84 (§14.2), of which PPY_LOOP_N_PARAMS are defined. */
#define PPY_LOOP_PARAM_SLOTS 85u
#define PPY_LOOP_N_PARAMS 56u
#define PPY_LOOP_LINK_LOSS_DEFAULT_S 60.0
/* The send window: no sample goes out more than this many past the last `next` the host
 * acknowledged. A host that stops reading stops the flow, not the loop: what a USB-serial
 * bridge or a pty cannot hold (a Linux pty about 20 kB, 650 samples) would otherwise be lost
 * (or, in QEMU, block the emulated board). 500 samples are 15.5 kB. */
#define PPY_LOOP_WINDOW 500u
/* HOST_QUIET in a sample: no host frame for more than this. */
#define PPY_LOOP_QUIET_US 1000000u

/* LOOP_STATUS `state` and `reason`. */
#define PPY_LOOP_STATE_NONE 0u
#define PPY_LOOP_STATE_LOOPING 1u
#define PPY_LOOP_STATE_ENDED 2u
#define PPY_LOOP_END_NONE 0u
#define PPY_LOOP_END_STOP 1u
#define PPY_LOOP_END_LINK_LOSS 2u
#define PPY_LOOP_END_BUDGET_STOP 3u
#define PPY_LOOP_END_FAULT 4u

/* The board's store for CAL_SET: write *r (its fields already checked against the bounds),
 * read it back, put it into effect and fill *id with the identity it gives (the range and
 * scale recomputed, §15.1); 1 and *seq on success, 0 if the write failed (nothing changed). */
typedef int (*ppy_cal_store_fn)(void *ctx, const ppy_cal_record_t *r, uint32_t *seq,
                                ppy_identity_t *id);

typedef struct {
    ppy_device_t dev; /* the v1 device: session, period, v1 streaming and its watchdog */
    double param[PPY_LOOP_PARAM_SLOTS];
    uint8_t param_set[PPY_LOOP_PARAM_SLOTS];
    ppy_loop_cfg_t cfg;
    ppy_loop_t loop;
    double mm_per_count;
    int looping;
    int has_ring;   /* a loop ran since the last HELLO, START or LOOP_START: its ring is kept */
    uint8_t reason; /* PPY_LOOP_END_* of the loop that ended */
    int32_t dac_uv; /* what the loop drives */
    /* Time: device time as in v1 (§5.3); the host's silence summed in 64 bits, since
     * link_loss_s may exceed the 2^31 µs a wrapping difference can span. */
    uint64_t t_us;
    uint32_t last_tick_us;
    int ticked;
    uint64_t quiet_us, link_loss_us;
    uint32_t quiet_from_us;
    /* The ring: `next` the seq of the next sample, `held` samples before it, written at
     * `wpos`; the send cursor, the seq of the next sample to send. */
    uint32_t next, held, wpos, cursor;
    uint32_t acked; /* the last `next` the host acknowledged: the window's start */
    uint32_t est_w; /* the θ̂ slot the next report goes to */
    uint32_t ring_n, est_n; /* the ring's samples and θ̂ slots in use (a test may use fewer) */
    uint32_t t_lo[PPY_LOOP_RING];
    int32_t y[PPY_LOOP_RING];
    int32_t v_uv[PPY_LOOP_RING];
    uint16_t status[PPY_LOOP_RING];
    float est[PPY_LOOP_EST_SLOTS][5]; /* â1, â2, b̂1, b̂2, trace P */
    /* Extension CAL (§15): the record in effect, the bounds CAL_SET is checked against, the
     * board's store, SENSE_EVERY, a hold, and a HOLD_END to send before a frame's answer. */
    int cal;
    ppy_cal_bounds_t cal_bounds;
    ppy_cal_record_t cal_rec;
    uint8_t cal_source, cal_features;
    uint32_t cal_seq;
    ppy_cal_store_fn cal_store;
    void *cal_ctx;
    uint16_t sense_every;
    int holding;
    int32_t hold_uv;
    uint32_t hold_us, hold_t0_us, hold_host_us, hold_next;
    uint32_t hold_now_us; /* the last service's clock: the instant of an end without one */
    uint32_t hold_on_us;  /* the hold's voltage from this long after its ACK (0 V before) */
    int hold_on;
    int has_note;
    ppy_frame_t note;
} ppy_ld_t;

void ppy_ld_init(ppy_ld_t *d, const ppy_identity_t *id);
/* As ppy_ld_init with a ring of ring_samples (1 … PPY_LOOP_RING; others: PPY_LOOP_RING), for
 * the shared scenarios' tiny rings. */
void ppy_ld_init_ring(ppy_ld_t *d, const ppy_identity_t *id, uint32_t ring_samples);
/* A valid frame from the host; 1 if *out holds the answer to send. */
int ppy_ld_on_frame(ppy_ld_t *d, uint32_t now_us, const ppy_frame_t *in, ppy_frame_t *out);
/* A frame that failed COBS, length or CRC (RX_ERROR in the next sample). */
void ppy_ld_on_bad_frame(ppy_ld_t *d);
/* A good-CRC frame of an unknown type or the wrong length: *out the ERROR BAD_FRAME. */
int ppy_ld_on_malformed(ppy_ld_t *d, uint8_t type, size_t len, ppy_frame_t *out);
/* One received byte through the stream decoder; 1 if *out must be sent. */
int ppy_ld_rx_byte(ppy_ld_t *d, ppy_rx_t *rx, uint8_t byte, uint32_t now_us, ppy_frame_t *out);
/* The v1 watchdog or, while looping, the link-loss timer: call it from the main loop as often
 * as possible. 1 if *out (a fatal ERROR: the output is at 0 V) must be sent. In a hold: its
 * end (HOLD_END, TIME or SILENCE: 0 V) or the SENSE due every 10 ms (origin 2, for the board
 * to fill, ppy_ld_sense_frame); call it again while it returns 1. */
int ppy_ld_service(ppy_ld_t *d, uint32_t now_us, ppy_frame_t *out);
/* The sample instant. Streaming (v1): as ppy_device_tick, *out the SAMPLE. Looping: measure,
 * step, drive, ring — the sample waits in the ring for ppy_ld_pending; 1 only for a fatal
 * ERROR in *out (LINK_LOSS, BUDGET_STOP). */
int ppy_ld_tick(ppy_ld_t *d, uint32_t now_us, int32_t y, int overrange, ppy_frame_t *out);
/* The loop sample at the send cursor, if one is waiting: 1 and *out. It stays at the cursor
 * until ppy_ld_sent() says the board's transmit buffer took it. */
int ppy_ld_pending(const ppy_ld_t *d, ppy_frame_t *out);
void ppy_ld_sent(ppy_ld_t *d);
/* A fault the board detected: 0 V, the loop or stream ends; *out the fatal ERROR. In a hold:
 * the hold ends, *out HOLD_END (FAULT, about the fatal code). */
void ppy_ld_fault(ppy_ld_t *d, uint8_t code, uint32_t detail, ppy_frame_t *out);
/* The seq of the next loop's sample 0 is seq instead of 0 (the wrap in the tests). */
void ppy_ld_seek_seq(ppy_ld_t *d, uint32_t seq);

/* Extension CAL (§15): from now on the device answers CAPS with bit 1 and the CAL frames. rec,
 * source (PPY_CAL_SOURCE_*) and seq: the record in effect; features PPY_CAL_FEAT_*. A hold
 * gives its voltage from hold_on_us after its ACK on (a service at or after it), 0 V before:
 * the stage's on-sequence where the core models it (the shared scenarios' and the Rust
 * twin's 5 000 µs); a board whose stage sequences the enable itself passes 0. */
void ppy_ld_enable_cal(ppy_ld_t *d, const ppy_cal_bounds_t *b, const ppy_cal_record_t *rec,
                       uint8_t source, uint32_t seq, uint8_t features, uint32_t hold_on_us,
                       ppy_cal_store_fn store, void *ctx);
/* In a hold (TEST_HOLD, §15.3): the stage on, ppy_ld_dac_uv the hold's voltage. */
int ppy_ld_holding(const ppy_ld_t *d);
/* A HOLD_END a frame's arrival caused, to be sent before that frame's answer: 1 and *out
 * once (after ppy_ld_on_frame / ppy_ld_on_malformed). */
int ppy_ld_take_note(ppy_ld_t *d, ppy_frame_t *out);
/* 1 if a SENSE (origin 1) follows the sample of this seq (SENSE_EVERY). */
int ppy_ld_sense_due(const ppy_ld_t *d, uint32_t seq);
/* A SENSE of this origin, seq and elapsed time with v_cmd_uv and dac_code as given and both
 * readings PPY_SENSE_NONE: the board puts in what it measured (and its flags). The core's own
 * (a hold's, from ppy_ld_service) has the voltage it holds and that voltage's code by the
 * record in effect (0 ... 4095). */
void ppy_ld_sense_frame(uint8_t origin, uint32_t seq, uint32_t elapsed_us, uint16_t dac_code,
                        int32_t v_cmd_uv, ppy_frame_t *out);

int32_t ppy_ld_dac_uv(const ppy_ld_t *d);
int ppy_ld_looping(const ppy_ld_t *d);
/* Streaming or looping: the sample clock runs and the output stage is on. */
int ppy_ld_active(const ppy_ld_t *d);
uint32_t ppy_ld_period_us(const ppy_ld_t *d);

#ifdef __cplusplus
}
#endif
#endif
