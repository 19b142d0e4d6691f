# The loop's timing table (.ci/board-loop), from the debug port of the loop-back image run under
# QEMU's -icount shift=3: SysTick counts to instructions by the boot line's loops (as
# .ci/board-timing.awk), and for each controller's run (a `loop stats` line, the `frame_max`
# line before it) one 1 kHz period: the sample interrupt, the worst tick (ppy_loop_step, the
# guard, the ring), the worst telemetry frame into the TX ring, and the longest host frame a
# period may bring (LOOP_ACK, HEARTBEAT, LOOP_STATUS?, CAPS; not the one-time LOOP_PARAM and
# LOOP_START). Prints it against the 25 % of 168 000 cycles at CPI 1.5 target; exits 1 if a
# period does not fit 1 ms at CPI 3, if a run missed readings or measured a span wrong, or if
# SysTick does not count instructions.
#   awk -v budget=168000 -f .ci/board-loop-timing.awk measure.log
function fail(why) {
    print ".ci/board-loop: " why > "/dev/stderr"
    failed = 1
    exit 1
}
function field(name,   i) {
    for (i = 1; i <= NF; i++) if (index($i, name "=") == 1) return substr($i, length(name) + 2) + 0
    return -1
}
function ins(x) {
    x = (x - cost) / slope
    return x < 0 ? 0 : x
}
{ sub(/\r$/, "") }
/^cycle calibration:/ {
    for (i = 1; i <= NF; i++) {
        if ($i ~ /^instructions=/) {
            sub(/instructions=/, "", $i)
            c[++n] = $i
        }
    }
}
/^frame_max / {
    fmax = 0
    split("LOOP_ACK HEARTBEAT LOOP_STATUS? CAPS", per_period, " ")
    for (k in per_period) {
        v = field(per_period[k])
        if (v > fmax) { fmax = v; fname = per_period[k] }
    }
    ack = field("LOOP_ACK")
    if (field("LOOP_START") > start_max) start_max = field("LOOP_START")
    if (field("LOOP_PARAM") > param_max) param_max = field("LOOP_PARAM")
}
/^loop stats / {
    kind = substr($3, 6)
    order[++m] = kind
    isr[kind] = field("isr_max"); mean[kind] = field("step_mean"); step[kind] = field("step_max")
    send[kind] = field("send_max"); fr[kind] = fmax; frn[kind] = fname; ticks[kind] = field("ticks")
    if (field("latch_missed") != 0) fail(kind ": the latch missed " field("latch_missed") " readings")
    if (field("span_faults") != 0) fail(kind ": span_faults=" field("span_faults"))
}
END {
    if (failed) exit 1
    if (n != 3 || m == 0) fail("no calibration or loop stats lines on the debug port")
    slope = (c[3] - c[2]) / 8000
    cost = c[2] - 2000 * slope
    if (slope < 1.344 * 0.995 || slope > 1.344 * 1.005) fail("SysTick under -icount does not count instructions")
    printf "   %-9s %6s %9s %9s %9s %9s %11s %9s %9s\n", "loop", "ticks", "ISR", "step mean", "step max",
        "telemetry", "host frame", "period", "CPI 1.5"
    for (k = 1; k <= m; k++) {
        x = order[k]
        period = ins(isr[x]) + ins(step[x]) + ins(send[x]) + ins(fr[x])
        printf "   %-9s %6d %9.0f %9.0f %9.0f %9.0f %11.0f %9.0f %8.1f %%\n", x, ticks[x], ins(isr[x]),
            ins(mean[x]), ins(step[x]), ins(send[x]), ins(fr[x]), period, 100 * 1.5 * period / budget
        typical = ins(isr[x]) + ins(mean[x]) + ins(send[x])
        printf "   %-9s mean period (ISR + mean step + telemetry): %.0f instructions, %.1f %% at CPI 1.5\n",
            "", typical, 100 * 1.5 * typical / budget
        if (3 * period > budget) fail(x ": a 1 kHz period does not fit 1 ms at 3 cycles an instruction")
        if (1.5 * period > budget / 4) over = over " " x
    }
    printf "   once, before the sample clock starts: LOOP_START (the configuration checked, the filters \
discretised) %.0f instructions, a LOOP_PARAM %.0f\n", ins(start_max), ins(param_max)
    printf "   target: 25 %% of %d cycles at CPI 1.5 = %d instructions;%s\n", budget, budget / 4 / 1.5,
        over == "" ? " every controller's worst period meets it" : " the worst period misses it:" over
}
