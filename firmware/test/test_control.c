/*
 * The C control loop (ppy_control.c) against the Rust core: every step of every run in
 * control_vectors.bin (written by crates/ppybench-core/tests/core/firmware_vectors.rs; its
 * format is described there) is reproduced from the run's configuration and its recorded
 * sensor readings y, and the C loop's voltage v, θ̂, flags and reference r must match:
 *
 *   |c − rust| ≤ TOL · max(|rust|, FLOOR),  TOL = 1e-9, FLOOR = 1e-3 (V, mm, θ's units)
 *
 * (relative 1e-9, and an absolute 1e-12 near zero), the flags exactly. Then the
 * configuration checks: a refused value is named by its key.
 *
 * Built with PPY_CONTROL_FLOAT (the board's precision, docs/firmware.md) it holds the float
 * loop to the same double vectors by what float can keep: v within FLOAT_V_ABS (a fifth of a
 * 12-bit DAC's 1 mV code; 57 µV measured), θ̂ within FLOAT_THETA relative (2.4e-4 measured),
 * r (double in both builds) within 1e-9, the flags on all but FLOAT_FLAG_STEPS steps of a run
 * (a command that rounds to the other side of the guard's limit; 2 measured).
 *
 *   test_control FILE            the check; exit 1 on any mismatch
 *   test_control --report FILE   print the largest errors per run, never fail
 */
#include "ppy_control.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define TOL 1e-9
#define FLOOR 1e-3
#define MAX_FILE (64L * 1024 * 1024)
#define FLOAT_V_ABS 2e-4
#define FLOAT_THETA 2e-3
#define FLOAT_FLAG_STEPS 10

static int failures;

static void fail(const char *what)
{
    printf("FAIL %s\n", what);
    failures++;
}

typedef struct {
    char name[64];
    ppy_loop_cfg_t cfg;
    long steps;
    long r_every;
    int has_theta;
} run_t;

/* The next line of the header (NUL-terminated in place); NULL at the end of the buffer. */
static char *next_line(char **pos, char *end)
{
    char *start = *pos, *nl;
    if (start >= end) {
        return NULL;
    }
    nl = memchr(start, '\n', (size_t)(end - start));
    if (nl == NULL) {
        return NULL;
    }
    *nl = '\0';
    *pos = nl + 1;
    return start;
}

static int read_numbers(const char *text, double *out, int n)
{
    int i;
    char *endp;
    for (i = 0; i < n; i++) {
        out[i] = strtod(text, &endp);
        if (endp == text) {
            return 0;
        }
        text = endp;
    }
    return 1;
}

/* One `key value` line of a run's block into the run; 0 if it cannot be read. */
static int parse_line(run_t *run, const char *line)
{
    ppy_loop_cfg_t *c = &run->cfg;
    double v[5];
    const char *sp = strchr(line, ' ');
    size_t klen = sp ? (size_t)(sp - line) : strlen(line);
    const char *val = sp ? sp + 1 : "";
#define KEY(k) (klen == strlen(k) && strncmp(line, k, klen) == 0)
    if (line[0] == '#' || KEY("profile") || KEY("sets") || KEY("seed") || KEY("reference") ||
        KEY("bound_steps") || KEY("saturated_steps") || KEY("missing_every")) {
        return 1;
    }
    if (KEY("controller")) {
        if (strcmp(val, "adaptive") == 0) {
            c->kind = PPY_CTRL_ADAPTIVE;
        } else if (strcmp(val, "pid") == 0) {
            c->kind = PPY_CTRL_PID;
        } else if (strcmp(val, "fixed-mf") == 0) {
            c->kind = PPY_CTRL_FIXED_MF;
        } else {
            return 0;
        }
        return 1;
    }
    if (KEY("steps")) {
        run->steps = strtol(val, NULL, 10);
        return run->steps > 0 && run->steps <= 10000000L;
    }
    if (KEY("r_every")) {
        run->r_every = strtol(val, NULL, 10);
        return run->r_every > 0;
    }
    if (KEY("record")) {
        run->has_theta = strstr(val, "theta") != NULL;
        return 1;
    }
    if (KEY("term")) {
        ppy_term_t *t;
        if (c->n_terms >= PPY_REF_MAX_TERMS) {
            return 0;
        }
        t = &c->terms[c->n_terms++];
        if (strncmp(val, "step ", 5) == 0) {
            t->kind = PPY_TERM_STEP;
        } else if (strncmp(val, "sine ", 5) == 0) {
            t->kind = PPY_TERM_SINE;
        } else {
            return 0;
        }
        if (!read_numbers(val + 5, v, 2)) {
            return 0;
        }
        t->amp = v[0];
        t->freq_hz = v[1];
        return 1;
    }
    if (KEY("bound")) {
        if (strncmp(val, "stabilized ", 11) == 0) {
            c->estimator.bound = PPY_BOUND_STABILIZED;
            val += 11;
        } else if (strncmp(val, "trace ", 6) == 0) {
            c->estimator.bound = PPY_BOUND_TRACE;
            val += 6;
        } else {
            return 0;
        }
        if (!read_numbers(val, v, 3)) {
            return 0;
        }
        c->estimator.p0 = v[0];
        c->estimator.p_max = v[1];
        c->estimator.trace_max = v[2];
        return 1;
    }
#define SCALAR(k, dst)                        \
    if (KEY(k)) {                             \
        if (!read_numbers(val, v, 1)) {       \
            return 0;                         \
        }                                     \
        dst = v[0];                           \
        return 1;                             \
    }
    SCALAR("sample_rate_hz", c->sample_rate_hz)
    SCALAR("output_filter_hz", c->output_filter_hz)
    SCALAR("v_limit", c->v_limit)
    SCALAR("v_warn", c->v_warn)
    SCALAR("above_warn_budget_s", c->above_warn_budget_s)
    if (KEY("reference_model")) {
        if (!read_numbers(val, v, 4)) {
            return 0;
        }
        c->reference_model.b1m = v[0];
        c->reference_model.b2m = v[1];
        c->reference_model.a1m = v[2];
        c->reference_model.a2m = v[3];
        return 1;
    }
    if (KEY("estimator")) {
        if (!read_numbers(val, v, 5)) {
            return 0;
        }
        c->estimator.beta = v[0];
        c->estimator.lambda1 = v[1];
        c->estimator.lambda2 = v[2];
        c->estimator.theta_min = v[3];
        c->estimator.theta_max = v[4];
        return 1;
    }
    if (KEY("theta0")) {
        return read_numbers(val, c->estimator.theta0, 4);
    }
    if (KEY("fixed_theta")) {
        return read_numbers(val, c->fixed_theta, 4);
    }
    if (KEY("pid")) {
        if (!read_numbers(val, v, 4)) {
            return 0;
        }
        c->pid.kp = v[0];
        c->pid.ki = v[1];
        c->pid.kd = v[2];
        c->pid.derivative_filter_hz = v[3];
        return 1;
    }
#undef SCALAR
#undef KEY
    return 0;
}

static double rel_err(double c, double rust)
{
    double scale = fabs(rust) > FLOOR ? fabs(rust) : FLOOR;
    double d = fabs(c - rust) / scale;
    return d == d ? d : INFINITY; /* NaN on either side is a mismatch */
}

static double get_f64(const unsigned char *p)
{
    double x;
    memcpy(&x, p, sizeof x);
    return x;
}

static float get_f32(const unsigned char *p)
{
    float x;
    memcpy(&x, p, sizeof x);
    return x;
}

/* Reproduce one run from its data; 0 if the run does not match (always 1 with report). */
static int check_run(const run_t *run, const unsigned char *data, int report)
{
    static ppy_loop_t loop;
    ppy_step_t out;
    size_t rec = 4 + 8 + (run->has_theta ? 32u : 0u) + 1;
    const unsigned char *rs = data + rec * (size_t)run->steps;
    double max_v = 0, max_theta = 0, max_r = 0, max_dv = 0;
    long k, worst_v = 0, worst_theta = 0, flag_mismatches = 0, first_flag = -1;
    const char *bad = ppy_loop_init(&loop, &run->cfg);
    int i, ok;
    if (bad != NULL) {
        printf("FAIL %s: the configuration is refused at %s\n", run->name, bad);
        return 0;
    }
    for (k = 0; k < run->steps; k++) {
        const unsigned char *p = data + rec * (size_t)k;
        double e, y = (double)get_f32(p);
        /* A NaN reading is a lost sample: the loop holds its filtered output. */
        ppy_loop_step(&loop, y, y == y, &out);
        e = rel_err((double)out.v, get_f64(p + 4));
        max_dv = fabs((double)out.v - get_f64(p + 4)) > max_dv ? fabs((double)out.v - get_f64(p + 4)) : max_dv;
        if (e > max_v) {
            max_v = e;
            worst_v = k;
        }
        if (run->has_theta) {
            for (i = 0; i < 4; i++) {
                e = rel_err((double)out.theta[i], get_f64(p + 12 + 8 * i));
                if (e > max_theta) {
                    max_theta = e;
                    worst_theta = k;
                }
            }
        }
        if (out.flags != (uint32_t)p[rec - 1]) {
            if (first_flag < 0) {
                first_flag = k;
            }
            flag_mismatches++;
        }
        if (k % run->r_every == 0) {
            e = rel_err(out.r, get_f64(rs + 8 * (size_t)(k / run->r_every)));
            max_r = e > max_r ? e : max_r;
        }
    }
#ifdef PPY_CONTROL_FLOAT
    ok = max_dv <= FLOAT_V_ABS && max_theta <= FLOAT_THETA && max_r <= TOL &&
         flag_mismatches <= FLOAT_FLAG_STEPS;
#else
    ok = max_v <= TOL && max_theta <= TOL && max_r <= TOL && flag_mismatches == 0;
#endif
    printf("%s %-11s %6ld steps: max error v %.2e (step %ld; %.1e V), theta %.2e (step %ld), "
           "r %.2e; flags differ on %ld steps",
           report ? "    " : (ok ? "ok  " : "FAIL"), run->name, run->steps, max_v, worst_v, max_dv,
           max_theta, worst_theta, max_r, flag_mismatches);
    if (first_flag >= 0) {
        printf(" (first %ld)", first_flag);
    }
    printf("\n");
    return report || ok;
}

/* A refused value is named by its key, and the loop accepts the value next to it. */
static void check_refusals(const ppy_loop_cfg_t *good)
{
    static ppy_loop_t loop;
    ppy_loop_cfg_t c;
    struct {
        const char *key;
        double *field;
        double bad;
    } cases[8];
    size_t i, n = 0;
    c = *good;
    if (ppy_loop_init(&loop, &c) != NULL) {
        fail("the first run's configuration is refused");
        return;
    }
#define CASE(k, f, b)            \
    cases[n].key = k;            \
    cases[n].field = &c.f;       \
    cases[n].bad = b;            \
    n++;
    CASE("controller.estimator.beta", estimator.beta, -1.0)
    CASE("controller.estimator.p0", estimator.p0, 1e8)
    CASE("controller.estimator.theta0", estimator.theta0[2], 1e6)
    CASE("guard.v_warn", v_warn, 5.0)
    CASE("experiment.output_filter_hz", output_filter_hz, 600.0)
    CASE("controller.reference_model.a1m", reference_model.a1m, NAN)
    CASE("plant.sample_rate_hz", sample_rate_hz, 1e9)
    CASE("experiment.reference", terms[0].freq_hz, 0.0)
#undef CASE
    for (i = 0; i < n; i++) {
        double keep = *cases[i].field;
        const char *got;
        *cases[i].field = cases[i].bad;
        got = ppy_loop_init(&loop, &c);
        if (got == NULL || strcmp(got, cases[i].key) != 0) {
            printf("FAIL a bad %s was refused as %s\n", cases[i].key, got ? got : "(accepted)");
            failures++;
        }
        *cases[i].field = keep;
    }
    c.kind = PPY_CTRL_FIXED_MF;
    c.fixed_theta[1] = 0.0;
    if (ppy_loop_init(&loop, &c) == NULL) {
        fail("fixed-mf accepted a θ with a zero component");
    }
    printf("ok   %u bad configurations refused by their keys\n", (unsigned)(n + 1));
}

int main(int argc, char **argv)
{
    const char *path;
    FILE *fp;
    long size;
    char *buf, *pos, *end, *line;
    run_t runs[16];
    int n_runs = 0, in_run = 0, report = 0, i;
    const unsigned char *data;
    const uint16_t one = 1;
    if (argc == 3 && strcmp(argv[1], "--report") == 0) {
        report = 1;
    } else if (argc != 2) {
        fprintf(stderr, "usage: test_control [--report] control_vectors.bin\n");
        return 2;
    }
    if (*(const unsigned char *)&one != 1) {
        fprintf(stderr, "test_control: the vectors are little-endian and this host is not\n");
        return 2;
    }
    path = argv[argc - 1];
    fp = fopen(path, "rb");
    if (fp == NULL || fseek(fp, 0, SEEK_END) != 0 || (size = ftell(fp)) <= 0 || size > MAX_FILE ||
        fseek(fp, 0, SEEK_SET) != 0) {
        fprintf(stderr, "test_control: %s: cannot be read, or is empty or over 64 MiB\n", path);
        return 2;
    }
    buf = malloc((size_t)size);
    if (buf == NULL || fread(buf, 1, (size_t)size, fp) != (size_t)size) {
        fprintf(stderr, "test_control: %s: read failed\n", path);
        return 2;
    }
    fclose(fp);
    pos = buf;
    end = buf + size;
    line = next_line(&pos, end);
    if (line == NULL || strcmp(line, "ppybench control vectors 1") != 0) {
        fprintf(stderr, "test_control: %s: not a control vector file of version 1\n", path);
        return 2;
    }
    for (;;) {
        line = next_line(&pos, end);
        if (line == NULL) {
            fprintf(stderr, "test_control: %s: the header has no 'data' line\n", path);
            return 2;
        }
        if (strcmp(line, "data") == 0) {
            break;
        }
        if (!in_run) {
            if (line[0] == '#') {
                continue;
            }
            if (strncmp(line, "run ", 4) != 0 || n_runs == 16) {
                fprintf(stderr, "test_control: %s: expected 'run NAME', got '%s'\n", path, line);
                return 2;
            }
            memset(&runs[n_runs], 0, sizeof runs[n_runs]);
            snprintf(runs[n_runs].name, sizeof runs[n_runs].name, "%s", line + 4);
            in_run = 1;
        } else if (strcmp(line, "end") == 0) {
            if (runs[n_runs].steps == 0 || runs[n_runs].r_every == 0) {
                fprintf(stderr, "test_control: %s: run %s lacks steps or r_every\n", path,
                        runs[n_runs].name);
                return 2;
            }
            n_runs++;
            in_run = 0;
        } else if (!parse_line(&runs[n_runs], line)) {
            fprintf(stderr, "test_control: %s: run %s: cannot read '%s'\n", path, runs[n_runs].name,
                    line);
            return 2;
        }
    }
    data = (const unsigned char *)pos;
    for (i = 0; i < n_runs; i++) {
        size_t rec = 4 + 8 + (runs[i].has_theta ? 32u : 0u) + 1;
        size_t need = rec * (size_t)runs[i].steps +
                      8 * (size_t)((runs[i].steps + runs[i].r_every - 1) / runs[i].r_every);
        if ((size_t)((const unsigned char *)end - data) < need) {
            fprintf(stderr, "test_control: %s: run %s: the data are cut short\n", path, runs[i].name);
            return 2;
        }
        if (!check_run(&runs[i], data, report)) {
            failures++;
        }
        data += need;
    }
    if (data != (const unsigned char *)end) {
        fail("bytes after the last run's data");
    }
    if (n_runs == 0) {
        fail("no runs");
    } else if (!report) {
        check_refusals(&runs[0].cfg);
    }
    free(buf);
    if (report) {
        return 0;
    }
#ifdef PPY_CONTROL_FLOAT
    printf("%s: %d runs, float build, %s\n", path, n_runs,
           failures ? "FAILED" : "every step within the float tolerances");
#else
    printf("%s: %d runs, %s\n", path, n_runs, failures ? "FAILED" : "every step within 1e-9");
#endif
    return failures ? 1 : 0;
}
