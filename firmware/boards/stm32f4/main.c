/*
 * The ppybench DAQ on an STM32F4: the board code of docs/firmware.md on this board's
 * hardware (board.c). The sample interrupt latches each reading with its instant; this loop
 * turns readings into SAMPLE frames, feeds host bytes to the protocol core, services the
 * protocol watchdog, drives the DAC to what the core holds and kicks the hardware watchdog.
 * USART1 gets one text line per change of state (the safe state above all) and statistics.
 */
#include "board.h"
#include "ppy_protocol.h"

#define FW_MAJOR 1u
#define FW_MINOR 0u
#define FW_PATCH 0u

/* The serial number fills at most the ID frame's 16 bytes. */
typedef char serial_fits_the_id_frame[(sizeof(SERIAL) - 1u <= PPY_SERIAL_LEN) ? 1 : -1];

static const ppy_identity_t ID = {
    PPY_PROTOCOL_VERSION,
    {FW_MAJOR, FW_MINOR, FW_PATCH},
    SERIAL,
    PPY_MAX_RATE_HZ,
    V_MIN_UV,
    V_MAX_UV,
    Y_PM_PER_COUNT,
};

static ppy_device_t dev;
static ppy_rx_t rx;
static uint32_t frame_max_cycles, sample_max_cycles, samples_sent, samples_unsent;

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

/* "t=<µs> <what> dac_uv=<held> enable=<0|1>" */
static void log_state(const char *what, int enabled)
{
    char line[160], *p = line;
    p = put_str(p, "t=");
    p = put_u32(p, board_micros());
    p = put_str(p, " ");
    p = put_str(p, what);
    p = put_str(p, " dac_uv=");
    p = put_i32(p, ppy_device_dac_uv(&dev));
    p = put_str(p, " enable=");
    p = put_u32(p, (uint32_t)(enabled != 0));
    p = put_str(p, "\r\n");
    *p = '\0';
    board_debug(line);
}

static void log_stats(void)
{
    board_stats_t s;
    char line[320], *p = line;
    board_stats(&s);
    p = put_str(p, "stats cycles=");
    p = put_str(p, board_cycles_from_dwt() ? "dwt" : "systick");
    p = put_str(p, " isr_max=");
    p = put_u32(p, s.isr_max_cycles);
    p = put_str(p, " frame_max=");
    p = put_u32(p, frame_max_cycles);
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

static void settle_us(uint32_t us)
{
    uint32_t t0 = board_micros();
    while (board_micros() - t0 < us) {
        board_watchdog_kick();
    }
}

int main(void)
{
    ppy_frame_t out;
    uint8_t byte;
    int streaming = 0, tripped = 0;
    int32_t dac = 0;
    const char *stop_why = "stopped";

    board_init();
    board_dac_write_uv(0);
    settle_us(1000u); /* the DAC and the stage's input settle at 0 V before the stage is on */
    board_output_enable(1);
    board_debug("ppybench DAQ " SERIAL ", protocol v1 (rev 1.1), " BOARD_NAME "\r\n");
    board_debug(board_on_hse() ? "clock: HSE, 168 MHz\r\n"
                               : "clock: HSE did not start, on the HSI (1 %), 168 MHz\r\n");
    board_debug("reset cause: ");
    board_debug(board_reset_cause());
    board_debug(board_cycles_from_dwt() ? "\r\ncycles: DWT CYCCNT\r\n"
                                        : "\r\ncycles: SysTick (no DWT cycle counter)\r\n");
    ppy_device_init(&dev, &ID);
    ppy_rx_init(&rx);
    log_state("idle 0V", 1);

    for (;;) {
        uint32_t t_us, missed;
        int32_t y;
        int over;

        while (board_rx(&byte)) {
            uint32_t c0 = board_cycles();
            int answer = ppy_device_rx_byte(&dev, &rx, byte, board_micros(), &out);
            if (answer) {
                (void)send(&out);
            }
            if (byte == 0u) {
                /* The delimiter is where a frame is decoded, checked and acted on. */
                uint32_t c = board_cycles() - c0;
                frame_max_cycles = c > frame_max_cycles ? c : frame_max_cycles;
                if (answer && out.type == PPY_ACK && out.u.ack_of == PPY_STOP) {
                    stop_why = "stopped by STOP";
                } else if (answer && out.type == PPY_ID) {
                    stop_why = "stopped by HELLO (new session)";
                }
            }
        }

        while (board_take_sample(&t_us, &y, &over, &missed)) {
            uint32_t c0 = board_cycles(), c;
            uint32_t period = ppy_device_period_us(&dev);
            /* Readings the latch could not keep still take their sequence numbers (the host
             * sees the gap); their frames are not sent. */
            for (; missed > 0u; missed--) {
                if (ppy_device_tick(&dev, t_us - missed * period, 0, 1, &out)) {
                    if (out.type == PPY_ERROR) {
                        (void)send(&out);
                    }
                    samples_unsent++;
                }
            }
            if (ppy_device_tick(&dev, t_us, y, over, &out)) {
                if (out.type == PPY_SAMPLE) {
                    if (send(&out)) {
                        samples_sent++;
                    } else {
                        samples_unsent++;
                    }
                } else {
                    (void)send(&out);
                    stop_why = "stopped by the watchdog: 1 s without SET_VOLTAGE";
                }
            }
            c = board_cycles() - c0;
            sample_max_cycles = c > sample_max_cycles ? c : sample_max_cycles;
        }

        if (ppy_device_service(&dev, board_micros(), &out)) {
            (void)send(&out);
            stop_why = "stopped by the watchdog: 1 s without SET_VOLTAGE";
        }
        if (ppy_device_streaming(&dev) && board_sensor_alarm()) {
            ppy_device_fault(&dev, PPY_E_SENSOR_FAULT, 0, &out);
            (void)send(&out);
            stop_why = "stopped: sensor alarm";
        }

        if (ppy_device_dac_uv(&dev) != dac) {
            dac = ppy_device_dac_uv(&dev);
            board_dac_write_uv(dac);
        }
        if (dev.wd_tripped != tripped) {
            tripped = dev.wd_tripped;
            if (tripped) {
                log_state("watchdog 0V: 100 ms without SET_VOLTAGE", 1);
            }
        }
        if (ppy_device_streaming(&dev) != streaming) {
            streaming = ppy_device_streaming(&dev);
            if (streaming) {
                board_timer_start(ppy_device_period_us(&dev));
                board_led(1);
                stop_why = "stopped";
                log_state("streaming", 1);
            } else {
                board_timer_stop();
                board_led(0);
                log_state(stop_why, 1);
                log_stats();
            }
        }
        board_watchdog_kick();
        board_idle();
    }
}
