/*
 * The C core fed the corpus of tests/corpus/serial/: each NAME.bin, byte by byte, through the
 * stream decoder into the device core, the way tests/properties/serial.rs feeds the Rust twin.
 * What comes out (frames accepted, rejects and why, the device's answers and samples, its
 * final state) must be NAME.txt line for line, the transcript the Rust side wrote: the two
 * decoders accept the same frames and the two devices answer alike. Checked on every byte:
 * the output within the device's range, 0 V when idle and when the watchdog holds it;
 * samples numbered one after another.
 *
 *   feed_corpus tests/corpus/serial/NAME.bin ...   (the shell expands a glob)
 *
 * Byte i arrives at i * 100 us; before every 10th byte the device takes a sample (y = i,
 * overrange on every 17th sample). Ends with "N passed, M failed"; exits 1 on any failure.
 */
#include "ppy_protocol.h"

#include <inttypes.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define BYTE_US 100u
#define TICK_EVERY 10u
#define MAX_FILE (1L << 20)
#define LINE_CAP 512

static uint8_t data[MAX_FILE];

typedef struct {
    const char *path;
    FILE *want;
    long want_line;
    int failed;
} transcript_t;

/* The next line of the expected transcript (comments skipped) must be `got`. */
static void expect(transcript_t *t, const char *got)
{
    char line[LINE_CAP];
    size_t n;
    if (t->failed) {
        return;
    }
    for (;;) {
        if (!fgets(line, sizeof line, t->want)) {
            printf("FAIL %s: the transcript ends after line %ld; the C core goes on with '%s'\n",
                   t->path, t->want_line, got);
            t->failed = 1;
            return;
        }
        t->want_line++;
        if (line[0] != '#') {
            break;
        }
    }
    n = strlen(line);
    if (n > 0 && line[n - 1] == '\n') {
        line[n - 1] = '\0';
    }
    if (strcmp(line, got) != 0) {
        printf("FAIL %s: transcript line %ld is '%s'; the C core gives '%s'\n", t->path,
               t->want_line, line, got);
        t->failed = 1;
    }
}

static void hex(char *out, const uint8_t *p, size_t n)
{
    static const char digits[] = "0123456789abcdef";
    size_t i;
    for (i = 0; i < n; i++) {
        out[2 * i] = digits[p[i] >> 4];
        out[2 * i + 1] = digits[p[i] & 15u];
    }
    out[2 * n] = '\0';
}

/* "tx I PAYLOAD" or "rx I frame PAYLOAD" (tag "frame "). */
static void frame_line(transcript_t *t, const char *what, size_t i, const ppy_frame_t *f,
                       const char *tag)
{
    uint8_t p[PPY_MAX_PAYLOAD];
    char h[2 * PPY_MAX_PAYLOAD + 1];
    char line[LINE_CAP];
    size_t n = ppy_frame_payload(f, p);
    hex(h, p, n);
    sprintf(line, "%s %lu %s%s", what, (unsigned long)i, tag, h);
    expect(t, line);
}

static const char *reject_name(int r)
{
    switch (r) {
    case PPY_REJ_TOO_LONG: return "long";
    case PPY_REJ_COBS: return "cobs";
    case PPY_REJ_SHORT: return "short";
    case PPY_REJ_CRC: return "crc";
    case PPY_REJ_UNKNOWN: return "unknown";
    case PPY_REJ_LENGTH: return "length";
    default: return "?";
    }
}

static void violation(transcript_t *t, size_t i, const char *what, long v)
{
    if (!t->failed) {
        printf("FAIL %s: byte %lu: %s (%ld)\n", t->path, (unsigned long)i, what, v);
        t->failed = 1;
    }
}

static int feed(const char *path)
{
    transcript_t t;
    char txt[4096];
    char line[LINE_CAP];
    size_t len, i, n;
    FILE *in;
    ppy_identity_t id;
    ppy_device_t dev;
    ppy_rx_t rx;
    uint32_t next_seq = 0;
    int have_seq = 0;

    n = strlen(path);
    if (n < 4 || n + 1 > sizeof txt || strcmp(path + n - 4, ".bin") != 0) {
        printf("FAIL %s: not a .bin corpus file\n", path);
        return 0;
    }
    memcpy(txt, path, n - 4);
    strcpy(txt + n - 4, ".txt");
    in = fopen(path, "rb");
    if (!in) {
        printf("FAIL %s: cannot open\n", path);
        return 0;
    }
    len = fread(data, 1, sizeof data, in);
    if (len == sizeof data && fgetc(in) != EOF) {
        printf("FAIL %s: longer than %ld bytes\n", path, MAX_FILE);
        fclose(in);
        return 0;
    }
    fclose(in);
    t.path = path;
    t.want_line = 0;
    t.failed = 0;
    t.want = fopen(txt, "r");
    if (!t.want) {
        printf("FAIL %s: no transcript %s\n", path, txt);
        return 0;
    }

    memset(&id, 0, sizeof id);
    id.version = 1;
    id.firmware[0] = 1;
    memcpy(id.serial, "CORPUS", 6);
    id.max_rate_hz = 1000;
    id.v_min_uv = -2000000;
    id.v_max_uv = 1500000;
    id.y_pm_per_count = 1000;
    ppy_device_init(&dev, &id);
    ppy_rx_init(&rx);

    for (i = 0; i < len && !t.failed; i++) {
        uint32_t now = (uint32_t)i * BYTE_US;
        ppy_frame_t f, out;
        int r;
        int32_t v;
        if (i % TICK_EVERY == 0) {
            uint32_t k = (uint32_t)(i / TICK_EVERY);
            if (ppy_device_tick(&dev, now, (int32_t)i, k % 17u == 16u, &out)) {
                frame_line(&t, "tx", i, &out, "");
                if (out.type == PPY_SAMPLE) {
                    if (out.u.sample.seq != 0 && (!have_seq || out.u.sample.seq != next_seq)) {
                        violation(&t, i, "sample out of sequence", (long)out.u.sample.seq);
                    }
                    next_seq = out.u.sample.seq + 1u;
                    have_seq = 1;
                }
            }
        }
        r = ppy_rx_push(&rx, data[i], &f);
        if (r == 1) {
            frame_line(&t, "rx", i, &f, "frame ");
            if (ppy_device_on_frame(&dev, now, &f, &out)) {
                frame_line(&t, "tx", i, &out, "");
            }
        } else if (r < 0) {
            sprintf(line, "rx %lu reject %s", (unsigned long)i, reject_name(r));
            expect(&t, line);
            if (r == PPY_REJ_UNKNOWN || r == PPY_REJ_LENGTH) {
                if (ppy_device_on_malformed(&dev, rx.bad_type, rx.bad_len, &out)) {
                    frame_line(&t, "tx", i, &out, "");
                }
            } else {
                ppy_device_on_bad_frame(&dev);
            }
        }
        v = ppy_device_dac_uv(&dev);
        if (v < id.v_min_uv || v > id.v_max_uv) {
            violation(&t, i, "output outside the device's range, uV", (long)v);
        }
        if (!ppy_device_streaming(&dev) && v != 0) {
            violation(&t, i, "output while idle, uV", (long)v);
        }
        if (dev.wd_tripped && v != 0) {
            violation(&t, i, "output while the watchdog holds 0 V, uV", (long)v);
        }
        if (rx.n > PPY_MAX_ENCODED) {
            violation(&t, i, "decoder holds more than a frame", (long)rx.n);
        }
    }
    sprintf(line, "end seq=%" PRIu32 " dac_uv=%ld streaming=%d period_us=%" PRIu32, dev.seq,
            (long)dev.dac_uv, dev.streaming ? 1 : 0, dev.period_us);
    expect(&t, line);
    if (!t.failed) {
        while (fgets(line, sizeof line, t.want)) {
            t.want_line++;
            if (line[0] != '#') {
                printf("FAIL %s: the C core ends before transcript line %ld\n", path,
                       t.want_line);
                t.failed = 1;
                break;
            }
        }
    }
    fclose(t.want);
    return !t.failed;
}

int main(int argc, char **argv)
{
    int k, passed = 0, failed = 0;
    if (argc < 2) {
        fprintf(stderr, "usage: feed_corpus FILE.bin...\n");
        return 2;
    }
    for (k = 1; k < argc; k++) {
        if (feed(argv[k])) {
            passed++;
        } else {
            failed++;
        }
    }
    printf("feed_corpus: %d passed, %d failed\n", passed, failed);
    return failed ? 1 : 0;
}
