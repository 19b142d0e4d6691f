/*
 * The ppybench DAQ on an STM32F4: the board code of docs/firmware.md on this board's
 * hardware (board.c). The sample interrupt latches each reading with its instant; this loop
 * turns readings into SAMPLE frames (v1) or runs the controller on them (extension LOOP,
 * ppy_loop.h: the step, the DAC, the ring), sends the ring's samples from its cursor while the
 * transmit ring takes them, feeds host bytes to the protocol core, services the protocol
 * watchdog or the link-loss timer, drives the DAC to what the core holds and kicks the hardware
 * watchdog. USART1 gets one text line per change of state (the safe state above all) and
 * statistics.
 */
#include "board.h"
#include "ppy_loop.h"
#include "ppy_protocol.h"
#include "sense.h"
#include "span.h"
#include "stage.h"

#define STRINGIFY_(x) #x
#define STRINGIFY(x) STRINGIFY_(x)

#define FW_MAJOR 1u
#define FW_MINOR 0u
#define FW_PATCH 0u

/* The serial number fills at most the ID frame's 16 bytes. */
typedef char serial_fits_the_id_frame[(sizeof(SERIAL) - 1u <= PPY_SERIAL_LEN) ? 1 : -1];

/* The range and the scale are the calibration's in force (board_range, board_cal), set at
 * boot and again when a CAL_SET puts a new record into effect. */
static ppy_identity_t ID = {
    PPY_PROTOCOL_VERSION,
    {FW_MAJOR, FW_MINOR, FW_PATCH},
    SERIAL,
    PPY_MAX_RATE_HZ,
    V_MIN_UV,
    V_MAX_UV,
    Y_PM_PER_COUNT,
};

static void identity_from_calibration(void)
{
    board_range(&ID.v_min_uv, &ID.v_max_uv);
    ID.y_pm_per_count = board_cal()->y_pm_per_count;
}

/* The v1 device inside the LOOP device; the ring makes it most of the RAM (ppy_loop.h). */
static ppy_ld_t dev;
static ppy_rx_t rx;
static ppy_stage_t stage;
/* The worst case of turning a reading into its SAMPLE frame (the core's tick, the encoding,
 * the frame into the TX ring), since the last stats line, without the sample interrupt. */
static uint32_t sample_max_cycles, samples_sent, samples_unsent;
/* Spans whose ends said the interrupts took more than the span (span.h): none, unless the
 * cycle counter went backwards. Since reset. */
static uint32_t span_faults;
/* The sample-to-output latency: from a sample's instant (the burst's midpoint,
 * SAMPLE_MIDPOINT_US after the latched timer instant) to the loop pass that has applied the
 * answer to that sample (the DAC written), µs; the worst and the count since the last stats
 * line. Only answers to the newest sample sent count (a late answer is the host's). */
static uint32_t answer_max_us, answer_n, last_sent_seq, last_sent_t_us, applied_seq;
static uint64_t answer_sum_us;
static int sent_any, applied_any;

/* The worst case, in cycles, of handling one received frame (its delimiter: decode, CRC, the
 * core's action, the answer into the TX ring), by type since the last stats line; index 0 is
 * every frame the decoder rejected or that is not a host frame. The sample interrupt's own
 * time in between is not counted (isr_max is). */
#define FRAME_KINDS 16u
static const char *const FRAME_KIND_NAME[FRAME_KINDS] = {
    "other", "HELLO", "CONFIGURE", "START", "STOP", "SET_VOLTAGE", "HEARTBEAT",
    "CAPS", "LOOP_PARAM", "LOOP_START", "LOOP_ACK", "LOOP_STATUS?",
    "CAL_GET", "CAL_SET", "TEST_HOLD", "SENSE_EVERY",
};
static uint32_t frame_max_cycles[FRAME_KINDS];

/* Extension CAL (§15): the output-stage check on every sense reading while the stage may
 * drive, and a stream's SENSE for a loop sample, sent after that sample leaves the cursor. */
static ppy_outcheck_t outcheck;
static uint32_t sense_seen;
static int sense_pending;
static ppy_frame_t sense_frame;

/* The loop's own figures, since its LOOP_START: a tick (the controller's step, the guard, the
 * ring), one sample's frame from the cursor into the TX ring, and the cursor's turns the TX
 * ring had no room (the frame waits; board_tx counts its bytes in tx_dropped all the same). */
static uint32_t loop_ticks, step_max_cycles, send_max_cycles, loop_sent, tx_waits;
static uint64_t step_sum_cycles;
static const char *const KIND_NAME[3] = {"adaptive", "pid", "fixed-mf"};
static const char *const END_NAME[5] = {"none", "STOP", "LINK_LOSS", "BUDGET_STOP", "fault"};

/* ------------------------------------------------------------------ debug text */

static char *put_str(char *p, const char *s)
{
    while (*s != '\0') {
        *p++ = *s++;
    }
    return p;
}

static char *put_u32(char *p, uint32_t v)
{
    char tmp[10];
    int n = 0;
    do {
        tmp[n++] = (char)('0' + v % 10u);
        v /= 10u;
    } while (v != 0u);
    while (n > 0) {
        *p++ = tmp[--n];
    }
    return p;
}

static char *put_i32(char *p, int32_t v)
{
    if (v < 0) {
        *p++ = '-';
        return put_u32(p, 0u - (uint32_t)v);
    }
    return put_u32(p, (uint32_t)v);
}

/* "t=<µs> <what> dac_uv=<what the DAC holds> enable=<the stage's enable pin>" */
static void log_state(const char *what)
{
    char line[160], *p = line;
    p = put_str(p, "t=");
    p = put_u32(p, board_micros());
    p = put_str(p, " ");
    p = put_str(p, what);
    p = put_str(p, " dac_uv=");
    p = put_i32(p, stage.dac_uv);
    p = put_str(p, " enable=");
    p = put_u32(p, (uint32_t)(stage.enabled != 0));
    p = put_str(p, "\r\n");
    *p = '\0';
    board_debug(line);
}

/* "range: <v_min_uv> ... <v_max_uv> uV, <pm> pm/count, DAC zero <code> span <uv> uV" */
static void log_range(void)
{
    char line[160], *p = line;
    const ppy_cal_record_t *c = board_cal();
    p = put_str(p, "range: ");
    p = put_i32(p, ID.v_min_uv);
    p = put_str(p, " ... ");
    p = put_i32(p, ID.v_max_uv);
    p = put_str(p, " uV, ");
    p = put_u32(p, ID.y_pm_per_count);
    p = put_str(p, " pm/count, y_zero ");
    p = put_i32(p, c->y_zero);
    p = put_str(p, ", DAC zero ");
    p = put_u32(p, c->dac_zero_code);
    p = put_str(p, " span ");
    p = put_u32(p, c->dac_span_uv);
    p = put_str(p, " uV\r\n");
    *p = '\0';
    board_debug(line);
}

/* Two lines: the worst cases since the last stats line (they then start again) and the
 * counters since reset; then the worst frame of each type. */
static void log_stats(const board_stats_t *sp)
{
    board_stats_t s = *sp;
    char line[320], *p = line;
    uint32_t frame_max = 0;
    unsigned k;
    for (k = 0; k < FRAME_KINDS; k++) {
        frame_max = frame_max_cycles[k] > frame_max ? frame_max_cycles[k] : frame_max;
    }
    p = put_str(p, "stats cycles=");
    p = put_str(p, board_cycles_from_dwt() ? "dwt" : "systick");
    p = put_str(p, " isr_max=");
    p = put_u32(p, s.isr_max_cycles);
    p = put_str(p, " frame_max=");
    p = put_u32(p, frame_max);
    p = put_str(p, " sample_max=");
    p = put_u32(p, sample_max_cycles);
    p = put_str(p, " late_max_us=");
    p = put_u32(p, s.isr_late_max_us);
    p = put_str(p, " sent=");
    p = put_u32(p, samples_sent);
    p = put_str(p, " unsent=");
    p = put_u32(p, samples_unsent);
    p = put_str(p, " latch_missed=");
    p = put_u32(p, s.latch_missed);
    p = put_str(p, " rx_overruns=");
    p = put_u32(p, s.rx_overruns);
    p = put_str(p, " rx_errors=");
    p = put_u32(p, s.rx_line_errors);
    p = put_str(p, " tx_dropped=");
    p = put_u32(p, s.tx_dropped);
    p = put_str(p, " adc_faults=");
    p = put_u32(p, s.adc_faults);
    p = put_str(p, " answer_max_us=");
    p = put_u32(p, answer_max_us);
    p = put_str(p, " answer_mean_us=");
    p = put_u32(p, answer_n > 0u ? (uint32_t)(answer_sum_us / answer_n) : 0u);
    p = put_str(p, " answers=");
    p = put_u32(p, answer_n);
    p = put_str(p, " span_faults=");
    p = put_u32(p, span_faults);
    p = put_str(p, "\r\n");
    *p = '\0';
    board_debug(line);

    p = put_str(line, "frame_max");
    for (k = 0; k < FRAME_KINDS; k++) {
        p = put_str(p, " ");
        p = put_str(p, FRAME_KIND_NAME[k]);
        p = put_str(p, "=");
        p = put_u32(p, frame_max_cycles[k]);
        frame_max_cycles[k] = 0;
    }
    p = put_str(p, "\r\n");
    *p = '\0';
    board_debug(line);
    sample_max_cycles = 0;
    answer_max_us = 0;
    answer_sum_us = 0;
    answer_n = 0;
}

/* One line when a loop ends: its controller, why it ended, its ticks and worst cases. */
static void log_loop_stats(const board_stats_t *sp)
{
    char line[320], *p = line;
    board_stats_t s = *sp;
    p = put_str(p, "loop stats kind=");
    p = put_str(p, KIND_NAME[dev.loop.kind <= PPY_CTRL_FIXED_MF ? dev.loop.kind : 0]);
    p = put_str(p, " end=");
    p = put_str(p, END_NAME[dev.reason <= PPY_LOOP_END_FAULT ? dev.reason : 0]);
    p = put_str(p, " ticks=");
    p = put_u32(p, loop_ticks);
    p = put_str(p, " isr_max=");
    p = put_u32(p, s.isr_max_cycles);
    p = put_str(p, " step_mean=");
    p = put_u32(p, loop_ticks ? (uint32_t)(step_sum_cycles / loop_ticks) : 0u);
    p = put_str(p, " step_max=");
    p = put_u32(p, step_max_cycles);
    p = put_str(p, " send_max=");
    p = put_u32(p, send_max_cycles);
    p = put_str(p, " sent=");
    p = put_u32(p, loop_sent);
    p = put_str(p, " tx_waits=");
    p = put_u32(p, tx_waits);
    p = put_str(p, " latch_missed=");
    p = put_u32(p, s.latch_missed);
    p = put_str(p, " span_faults=");
    p = put_u32(p, span_faults);
    p = put_str(p, "\r\n");
    *p = '\0';
    board_debug(line);
}

/* How the cycle counter relates to instructions (board_cycles_of_loop), for the debug port:
 * on a board the CPI of a tight loop, in QEMU with -icount the counts an instruction makes. */
static void log_cycle_calibration(void)
{
    static const uint32_t loops[] = {100u, 1000u, 5000u};
    char line[120], *p = line;
    unsigned i;
    p = put_str(p, "cycle calibration:");
    for (i = 0; i < sizeof loops / sizeof loops[0]; i++) {
        p = put_str(p, " ");
        p = put_u32(p, 2u * loops[i]);
        p = put_str(p, " instructions=");
        p = put_u32(p, board_cycles_of_loop(loops[i]));
    }
    p = put_str(p, "\r\n");
    *p = '\0';
    board_debug(line);
}

/* ------------------------------------------------------------------ the loop */

static int send(const ppy_frame_t *f)
{
    uint8_t wire[PPY_MAX_WIRE];
    size_t n = ppy_frame_encode(f, wire);
    /* A full transmit ring drops the whole frame: the sequence number still counts, the host
     * sees the gap, and the loop never waits for a host that stopped reading. */
    return board_tx(wire, n);
}

/* What the stage drives now (0 V until its shunt has opened) after the board's clip. */
static int32_t driven_now(void)
{
    return board_dac_driven_uv(ppy_stage_will_drive(&stage, stage.dac_uv), NULL);
}

/* A SENSE of the core's (ppy_ld_sense_frame) with what the board measured since the last:
 * the DAC's code, the voltage and current converted by the record in force, the flags. The
 * readings of the last report stand if no sample came since (not at 1 kHz sampling). */
static void fill_sense(ppy_frame_t *f)
{
    static int32_t v_uv = PPY_SENSE_NONE, i_ua = PPY_SENSE_NONE;
    static uint8_t flags;
    const ppy_cal_record_t *c = board_cal();
    int32_t v_raw, i_raw;
    if (board_sense_take(&v_raw, &i_raw, &flags)) {
        v_uv = ppy_sense_scale(v_raw, c->vsense_zero, c->vsense_nv_per_count);
        i_ua = ppy_sense_scale(i_raw, c->isense_zero, c->isense_na_per_count);
    }
    f->u.sense.dac_code = board_dac_code();
    f->u.sense.v_sense_uv = v_uv;
    f->u.sense.i_sense_ua = i_ua;
    f->u.sense.flags = (uint8_t)(flags | (stage.enabled ? 0u : PPY_SENSE_STAGE_OFF));
}

/* A hold's end, logged once this turn's stage step has taken the DAC to 0 V. */
static const char *hold_end_log;

static void log_hold_end(const ppy_frame_t *f)
{
    static const char *const why[] = {
        "test hold ended", "test hold ended: its time", "test hold ended by a host frame",
        "test hold ended: 250 ms of host silence", "test hold ended: a fault",
    };
    hold_end_log = why[f->u.hold_end.reason < 5u ? f->u.hold_end.reason : 0u];
}

/* CAL_SET's store (ppy_ld_enable_cal): the stage off first — 0 V, then the enable, the
 * shunt closing — since an erase holds the CPU for seconds; the record written and read back;
 * in effect, the identity it gives for the core. */
static int cal_store(void *ctx, const ppy_cal_record_t *r, uint32_t *seq, ppy_identity_t *id)
{
    int rc;
    (void)ctx;
    board_dac_write_uv(0);
    board_output_enable(0);
    ppy_stage_init(&stage, board_micros(), STAGE_SETTLE_US, (uint32_t)SHUNT_OPEN_US,
                   (uint32_t)STAGE_OFF_MS * 1000u);
    log_state("calibration: writing a record, output stage off");
    rc = board_cal_store(r, seq);
    if (rc < 0) {
        board_debug(rc == PPY_CALREC_E_ERASE ? "calibration: the erase FAILED, the record before stays\r\n"
                                             : "calibration: the write FAILED, the record before stays\r\n");
        return 0;
    }
    identity_from_calibration();
    *id = ID;
    board_debug("calibration: ");
    board_debug(board_cal_state());
    board_debug(rc == PPY_CALREC_STORED_ERASED ? " written (the sector erased first)\r\n"
                                               : " written\r\n");
    log_range();
    return 1;
}

/* One received byte into the core; at a delimiter the frame is handled (this is
 * ppy_device_rx_byte spelled out, to know the frame's type for its timing). Any other byte is
 * only stored (ppy_rx_push returns 0 for it): nothing to time, and in QEMU each read of the
 * cycle counter is three accesses to SysTick that hold up the next host byte. */
static void on_byte(uint8_t byte, const char **stop_why)
{
    ppy_span_t s0;
    ppy_frame_t in, out;
    int r, answer = 0;
    unsigned kind = 0;
    if (byte != 0u) {
        (void)ppy_rx_push(&rx, byte, &in);
        return;
    }
    s0 = board_span_now();
    r = ppy_rx_push(&rx, byte, &in);
    if (r == 0) {
        return; /* an empty frame */
    }
    if (r == 1) {
        answer = ppy_ld_on_frame(&dev, board_micros(), &in, &out);
        kind = in.type < FRAME_KINDS ? in.type : 0u;
    } else if (r == PPY_REJ_UNKNOWN || r == PPY_REJ_LENGTH) {
        answer = ppy_ld_on_malformed(&dev, rx.bad_type, rx.bad_len, &out);
    } else {
        ppy_ld_on_bad_frame(&dev);
    }
    {
        ppy_frame_t note;
        if (ppy_ld_take_note(&dev, &note)) {
            (void)send(&note); /* the hold this frame ended, before the frame's answer */
            log_hold_end(&note);
        }
    }
    if (answer) {
        (void)send(&out);
    }
    ppy_span_max(&frame_max_cycles[kind], ppy_span_cycles(s0, board_span_now(), &span_faults));
    if (answer && out.type == PPY_ACK && out.u.ack_of == PPY_CONFIGURE &&
        !ppy_ld_active(&dev)) {
        /* READY: the stage on at 0 V now, so that its shunt has opened by the START (stage.h). */
        ppy_stage_arm(&stage, board_micros());
    }
    if (answer && out.type == PPY_ACK && out.u.ack_of == PPY_STOP) {
        *stop_why = "stopped by STOP";
    } else if (answer && out.type == PPY_ID) {
        *stop_why = "stopped by HELLO (new session)";
    } else if (answer && out.type == PPY_ACK && out.u.ack_of == PPY_LOOP_START) {
        loop_ticks = loop_sent = tx_waits = step_max_cycles = send_max_cycles = 0u;
        step_sum_cycles = 0u;
        board_stats_t s;
        board_stats(&s); /* the ISR's worst case starts again with the loop */
    }
}

/* The ring's samples from the cursor, as far as the TX ring takes whole frames: the cursor
 * waits for room (and for the host's window, ppy_loop.h), never drops. At most
 * SEND_PER_TURN frames a turn, so that a catch-up never holds up the next reading: in QEMU a
 * DR write completes at once and the TX ring never fills, and 500 frames in one turn (15 kB,
 * a byte a system call) held the loop for longer than the latch's 16 periods. The loop then
 * turns again at once (no sleep) while samples wait and the TX ring has room. 1: more wait,
 * and there was room. */
#define SEND_PER_TURN 8u
static int send_from_cursor(void)
{
    ppy_frame_t f;
    unsigned k;
    for (k = 0; k < SEND_PER_TURN; k++) {
        if (!ppy_ld_pending(&dev, &f)) {
            return 0;
        }
        ppy_span_t s0 = board_span_now();
        int ok = send(&f);
        ppy_span_max(&send_max_cycles, ppy_span_cycles(s0, board_span_now(), &span_faults));
        if (!ok) {
            tx_waits++;
            return 0; /* the TX interrupt that frees room wakes the loop */
        }
        ppy_ld_sent(&dev);
        loop_sent++;
        if (sense_pending && sense_frame.u.sense.seq == f.u.loop.s.seq) {
            sense_pending = 0;
            (void)send(&sense_frame); /* dropped, not waited for, when there is no room */
        }
    }
    return ppy_ld_pending(&dev, &f);
}

static void settle_us(uint32_t us)
{
    uint32_t t0 = board_micros();
    while (board_micros() - t0 < us) {
        board_watchdog_kick();
    }
}

/* The FPU (CP10 and CP11, full access) on, before the first floating-point instruction: the
 * loop's controller runs in float on it (docs/firmware.md, "Precision on the Cortex-M4F"). */
#define CPACR (*(volatile uint32_t *)0xE000ED88u)

static void run(void) __attribute__((noinline, noreturn));

int main(void)
{
    CPACR |= 0xFu << 20;
    __asm__ __volatile__("dsb\n\tisb" ::: "memory");
    run();
}

static void run(void)
{
    ppy_frame_t out;
    uint8_t byte;
    int streaming = 0, tripped = 0, was_looping = 0, more = 0, hold_sampling = 0;
    int32_t dac = 0;
    const char *stop_why = "stopped";

    board_init(); /* the stage's enable low, the DAC at 0 V */
    ppy_stage_init(&stage, board_micros(), STAGE_SETTLE_US, (uint32_t)SHUNT_OPEN_US,
                   (uint32_t)STAGE_OFF_MS * 1000u);
    /* The DAC and the stage's input settle at 0 V before any START can switch the stage on. */
    settle_us(STAGE_SETTLE_US);
    board_debug("ppybench DAQ " SERIAL ", protocol v1 (rev 1.3) with LOOP and CAL, " BOARD_NAME "\r\n");
    board_debug(board_on_hse() ? "clock: HSE, 168 MHz\r\n"
                               : "clock: HSE did not start, on the HSI (1 %), 168 MHz\r\n");
    board_debug("reset cause: ");
    board_debug(board_reset_cause());
    board_debug("\r\nbrown-out reset: ");
    board_debug(board_bor_state());
    board_debug(board_cycles_from_dwt() ? "\r\ncycles: DWT CYCCNT\r\n"
                                        : "\r\ncycles: SysTick (no DWT cycle counter)\r\n");
    log_cycle_calibration();
    board_debug("calibration: ");
    board_debug(board_cal_state());
    board_debug("\r\n");
    identity_from_calibration();
    log_range();
    ppy_ld_init(&dev, &ID);
    {
        ppy_cal_bounds_t b;
        board_cal_bounds(&b);
        ppy_ld_enable_cal(&dev, &b, board_cal(),
                          board_cal_seq() ? PPY_CAL_SOURCE_STORED : PPY_CAL_SOURCE_BUILD,
                          board_cal_seq(), BOARD_SENSE_FEATURES, 0u /* stage.c sequences */,
                          cal_store, NULL);
    }
    ppy_outcheck_init(&outcheck, SENSE_FAULT_MARGIN_UV, SENSE_FAULT_US, 1000);
    ppy_rx_init(&rx);
    log_state("idle 0V, output stage off");

    for (;;) {
        uint32_t t_us, missed, now, fault;
        int32_t y;
        int over;

        while (board_rx(&byte)) {
            on_byte(byte, &stop_why);
        }

        while (board_take_sample(&t_us, &y, &over, &missed)) {
            ppy_span_t s0 = board_span_now();
            uint32_t period = ppy_ld_period_us(&dev);
            /* Readings the latch could not keep still take their sequence numbers (the host
             * sees the gap); their frames are not sent. */
            for (; missed > 0u; missed--) {
                if (ppy_ld_tick(&dev, t_us - missed * period, 0, 1, &out)) {
                    if (out.type == PPY_ERROR) {
                        (void)send(&out);
                    }
                    samples_unsent++;
                }
            }
            if (ppy_ld_looping(&dev)) {
                /* Measure, step, drive, ring (ppy_ld_tick); the DAC is written below, in this
                 * turn. A fatal ERROR (BUDGET_STOP, LINK_LOSS) has already set 0 V. */
                uint32_t seq = dev.next; /* the seq this tick's sample takes */
                int fatal = ppy_ld_tick(&dev, t_us, y, over, &out);
                uint32_t c = ppy_span_cycles(s0, board_span_now(), &span_faults);
                if (ppy_ld_sense_due(&dev, seq)) {
                    ppy_ld_sense_frame(PPY_SENSE_STREAM, seq, 0, 0, driven_now(), &sense_frame);
                    fill_sense(&sense_frame);
                    sense_pending = 1;
                }
                loop_ticks++;
                step_sum_cycles += c;
                ppy_span_max(&step_max_cycles, c);
                if (fatal) {
                    (void)send(&out);
                    stop_why = out.u.error.code == PPY_E_BUDGET_STOP
                                   ? "loop stopped: time above v_warn beyond its budget"
                                   : "loop stopped: link loss (no host frame for link_loss_s)";
                }
                continue;
            }
            if (ppy_ld_tick(&dev, t_us, y, over, &out)) {
                if (out.type == PPY_SAMPLE) {
                    /* The voltage the board drives from this tick on (this turn's stage step
                     * applies it), not the core's: 0 V until the shunt has opened, and the
                     * board's own clip. CLAMPED when that is not the core's value, as the
                     * core sets it for its own clamp. */
                    int32_t driven = board_dac_driven_uv(
                        ppy_stage_will_drive(&stage, out.u.sample.v_uv), NULL);
                    if (driven != out.u.sample.v_uv) {
                        out.u.sample.v_uv = driven;
                        out.u.sample.status |= PPY_ST_CLAMPED;
                    }
                    if (send(&out)) {
                        samples_sent++;
                        last_sent_seq = out.u.sample.seq;
                        last_sent_t_us = t_us;
                        sent_any = 1;
                    } else {
                        samples_unsent++;
                    }
                    if (ppy_ld_sense_due(&dev, out.u.sample.seq)) {
                        ppy_frame_t sf;
                        ppy_ld_sense_frame(PPY_SENSE_STREAM, out.u.sample.seq, 0, 0, driven, &sf);
                        fill_sense(&sf);
                        (void)send(&sf);
                    }
                } else {
                    (void)send(&out);
                    stop_why = "stopped by the watchdog: 1 s without SET_VOLTAGE";
                }
            }
            ppy_span_max(&sample_max_cycles, ppy_span_cycles(s0, board_span_now(), &span_faults));
        }

        /* One reading of the clock a turn: in QEMU the loop turns once for each host byte. */
        now = board_micros();
        {
            int looping = ppy_ld_looping(&dev);
            if (ppy_ld_service(&dev, now, &out)) {
                if (out.type == PPY_SENSE) {
                    out.u.sense.v_cmd_uv = driven_now(); /* 0 V until the shunt has opened */
                    fill_sense(&out);
                    (void)send(&out);
                } else if (out.type == PPY_HOLD_END) {
                    (void)send(&out);
                    log_hold_end(&out);
                } else {
                    (void)send(&out);
                    stop_why = looping ? "loop stopped: link loss (no host frame for link_loss_s)"
                                       : "stopped by the watchdog: 1 s without SET_VOLTAGE";
                }
            }
        }
        /* The output-stage check on each new sense reading while the stage may drive. A hold
         * uses no sensor, so there only this check ends it (the alarm input may be unwired). */
        if (ppy_ld_active(&dev) || ppy_ld_holding(&dev)) {
            int32_t v_raw, i_raw;
            if (board_sense_last(&v_raw, &i_raw, &sense_seen)) {
                const ppy_cal_record_t *c = board_cal();
                if (ppy_outcheck_step(&outcheck, now, driven_now(),
                                      ppy_sense_scale(v_raw, c->vsense_zero, c->vsense_nv_per_count),
                                      ppy_sense_scale(i_raw, c->isense_zero, c->isense_na_per_count))) {
                    ppy_ld_fault(&dev, PPY_E_SENSOR_FAULT, SENSOR_FAULT_OUTPUT, &out);
                    (void)send(&out);
                    /* A stage that does not follow its input is not brought to 0 V by it: the
                     * enable drops now, not STAGE_OFF_MS later (the DAC at zero first). */
                    board_dac_write_uv(0);
                    dac = 0;
                    board_output_enable(0);
                    ppy_stage_init(&stage, now, STAGE_SETTLE_US, (uint32_t)SHUNT_OPEN_US,
                                   (uint32_t)STAGE_OFF_MS * 1000u);
                    log_state("output stage off at once: it did not follow its command");
                    if (out.type == PPY_HOLD_END) {
                        log_hold_end(&out);
                    }
                    stop_why = "stopped: the output stage does not follow its command (sense)";
                    ppy_outcheck_init(&outcheck, SENSE_FAULT_MARGIN_UV, SENSE_FAULT_US, 1000);
                }
            }
        } else {
            ppy_outcheck_init(&outcheck, SENSE_FAULT_MARGIN_UV, SENSE_FAULT_US, 1000);
        }
        if (ppy_ld_active(&dev) && board_sensor_fault(&fault)) {
            static const char *const why[] = {
                "stopped: sensor fault", "stopped: sensor alarm (or the alarm input unwired)",
                "stopped: sensor fault, ADC overrun", "stopped: sensor fault, DMA error",
                "stopped: sensor fault, open input",
                "stopped: the output stage does not follow its command (sense)",
            };
            ppy_ld_fault(&dev, PPY_E_SENSOR_FAULT, fault, &out);
            (void)send(&out);
            stop_why = why[fault < sizeof why / sizeof why[0] ? fault : 0u];
        }

        /* A step changes the enable or the DAC, never both: the enable only ever changes
         * with the DAC at 0 V. */
        if (ppy_stage_step(&stage, now, ppy_ld_active(&dev) || ppy_ld_holding(&dev),
                           ppy_ld_dac_uv(&dev))) {
            board_output_enable(stage.enabled);
            log_state(stage.enabled ? "output stage on at 0V"
                                    : "output stage off: 0V held " STRINGIFY(STAGE_OFF_MS) " ms");
        }
        if (stage.dac_uv != dac) {
            dac = stage.dac_uv;
            board_dac_write_uv(dac);
        }
        if (hold_end_log != NULL) {
            log_state(hold_end_log);
            hold_end_log = NULL;
        }
        /* The telemetry after the DAC: a loop's voltage is out before its samples are sent. */
        more = send_from_cursor();
        if (dev.dev.answered && (!applied_any || dev.dev.last_answer != applied_seq)) {
            applied_any = 1;
            applied_seq = dev.dev.last_answer;
            if (sent_any && applied_seq == last_sent_seq && ppy_device_streaming(&dev.dev)) {
                uint32_t lat = board_micros() - (last_sent_t_us + SAMPLE_MIDPOINT_US);
                /* The latched instant is the nominal one (latch.h); the QEMU build's SysTick
                 * events come a few µs before it (the latch is armed after SysTick starts),
                 * which reads as a wrapped difference: that is no latency at all. */
                if (lat >= 0x80000000u) {
                    lat = 0;
                }
                answer_max_us = lat > answer_max_us ? lat : answer_max_us;
                answer_sum_us += lat;
                answer_n++;
            }
        }
        if (dev.dev.wd_tripped != tripped) {
            tripped = dev.dev.wd_tripped;
            if (tripped) {
                log_state("watchdog 0V: 100 ms without SET_VOLTAGE");
            }
        }
        /* A hold samples at 1 kHz for the sense channels alone (no SAMPLE is sent). */
        if (ppy_ld_holding(&dev) != hold_sampling) {
            hold_sampling = ppy_ld_holding(&dev);
            if (hold_sampling) {
                board_timer_start(1000u);
                log_state("test hold");
            } else if (!ppy_ld_active(&dev)) {
                board_timer_stop();
            }
        }
        if (ppy_ld_active(&dev) != streaming) {
            streaming = ppy_ld_active(&dev);
            if (streaming) {
                sent_any = applied_any = 0; /* sequence numbers start again at 0 */
                board_timer_start(ppy_ld_period_us(&dev));
                board_led(1);
                stop_why = "stopped";
                log_state(ppy_ld_looping(&dev) ? "looping" : "streaming");
                was_looping = ppy_ld_looping(&dev);
            } else {
                board_timer_stop();
                board_led(0);
                board_stats_t s;
                board_stats(&s); /* its worst cases start again */
                log_state(stop_why);
                log_stats(&s);
                if (was_looping) {
                    log_loop_stats(&s);
                }
            }
        }
        board_watchdog_kick();
        if (!more) {
            board_idle();
        }
    }
}
