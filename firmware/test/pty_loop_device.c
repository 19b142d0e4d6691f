/*
 * The LOOP device (firmware/ppy_loop.c, docs/protocol.md §14) on a pseudo-terminal, for hosts
 * to talk to: the board's main loop of docs/firmware.md ("The loop on the board") with the
 * hardware replaced by the host's clock and a simulated actuator (y' = (K v - y) / tau,
 * K = 2 mm/V, tau = 20 ms, 10 nm per count). A v1 host sees the v1 device.
 *
 *   pty_loop_device LINK   makes LINK a symbolic link to the terminal; runs until SIGINT/SIGTERM
 *
 * Frames go out through a transmit buffer of its own, whole or not at all, as a board's TX ring:
 * the ring's cursor waits while it is full. .ci/firmware runs firmware/test/loop_host.py on it.
 */
#define _DEFAULT_SOURCE
#define _XOPEN_SOURCE 600

#include "ppy_loop.h"

#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

static volatile sig_atomic_t stop;

static void on_signal(int sig)
{
    (void)sig;
    stop = 1;
}

static uint32_t micros(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint32_t)((uint64_t)ts.tv_sec * 1000000u + (uint64_t)ts.tv_nsec / 1000u);
}

static int master = -1;
static uint8_t txbuf[2048]; /* a board's TX ring: bytes not yet taken by the pty */
static size_t tx_n;

/* Queue a whole frame, or nothing (0) when the buffer lacks room. */
static int send(const ppy_frame_t *f)
{
    uint8_t wire[PPY_MAX_WIRE];
    size_t n = ppy_frame_encode(f, wire);
    if (n == 0 || tx_n + n > sizeof txbuf) {
        return 0;
    }
    memcpy(txbuf + tx_n, wire, n);
    tx_n += n;
    return 1;
}

/* As much of the buffer as the pty takes now. */
static void flush(void)
{
    ssize_t w;
    if (tx_n == 0) {
        return;
    }
    w = write(master, txbuf, tx_n);
    if (w > 0) {
        memmove(txbuf, txbuf + w, tx_n - (size_t)w);
        tx_n -= (size_t)w;
    }
}

int main(int argc, char **argv)
{
    static const ppy_identity_t id = {
        PPY_PROTOCOL_VERSION, {1, 2, 0}, "PPY-C-LOOP", 1000, -2000000, 2000000, 10000,
    };
    static ppy_ld_t dev; /* the ring: about 100 kB */
    ppy_rx_t rx;
    ppy_frame_t out;
    struct termios t;
    struct sigaction sa;
    const char *name;
    int slave, active = 0, first = 0;
    uint32_t next_tick = 0;
    double y_mm = 0.0;

    if (argc != 2) {
        fprintf(stderr, "usage: pty_loop_device LINK\n");
        return 2;
    }
    master = posix_openpt(O_RDWR | O_NOCTTY);
    if (master < 0 || grantpt(master) != 0 || unlockpt(master) != 0) {
        perror("pty");
        return 1;
    }
    name = ptsname(master);
    /* Raw mode, and held open so that the master never reads end-of-file between hosts. */
    slave = open(name, O_RDWR | O_NOCTTY);
    if (slave < 0 || tcgetattr(slave, &t) != 0) {
        perror(name);
        return 1;
    }
    cfmakeraw(&t);
    tcsetattr(slave, TCSANOW, &t);
    fcntl(master, F_SETFL, fcntl(master, F_GETFL) | O_NONBLOCK);
    unlink(argv[1]);
    if (symlink(name, argv[1]) != 0) {
        perror(argv[1]);
        return 1;
    }
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);

    ppy_ld_init(&dev, &id);
    ppy_rx_init(&rx);
    while (!stop) {
        uint8_t buf[256];
        struct pollfd p;
        uint32_t now = micros();
        ssize_t n, i;
        if (ppy_ld_active(&dev)) {
            uint32_t period = ppy_ld_period_us(&dev);
            if (!active) {
                active = 1;
                first = 1;
                y_mm = 0.0;
                next_tick = now; /* sample 0 at once */
            }
            while ((uint32_t)(now - next_tick) < 0x80000000u && ppy_ld_active(&dev)) {
                /* The actuator over the period that ends at this tick, then the reading. */
                double v = ppy_ld_dac_uv(&dev) * 1e-6;
                double a = exp(-(double)period * 1e-6 / 0.02);
                int32_t counts;
                if (!first) {
                    y_mm = a * y_mm + (1.0 - a) * 2.0 * v;
                }
                first = 0;
                counts = (int32_t)lround(y_mm * 1e9 / id.y_pm_per_count);
                if (ppy_ld_tick(&dev, next_tick, counts, 0, &out)) {
                    (void)send(&out); /* a v1 SAMPLE, or a loop's fatal ERROR */
                }
                next_tick += period;
            }
        } else {
            active = 0;
        }
        if (ppy_ld_service(&dev, micros(), &out)) {
            (void)send(&out);
        }
        /* The ring's samples from the cursor while whole frames fit. */
        while (ppy_ld_pending(&dev, &out) && send(&out)) {
            ppy_ld_sent(&dev);
        }
        flush();
        p.fd = master;
        p.events = POLLIN;
        p.revents = 0;
        if (poll(&p, 1, 1) > 0 && (p.revents & POLLIN)) {
            n = read(master, buf, sizeof buf);
            for (i = 0; i < n; i++) {
                if (ppy_ld_rx_byte(&dev, &rx, buf[i], micros(), &out)) {
                    (void)send(&out);
                }
            }
        }
    }
    unlink(argv[1]);
    return 0;
}
