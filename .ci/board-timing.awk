# The table of .ci/board's timing step, from the debug port of the loop-back image run under
# QEMU's -icount shift=3 (docs/firmware.md, "Timing against the 1 ms budget"). SysTick counts
# to instructions by the boot line's loops (their slope, and the measurement's own cost);
# instructions to Cortex-M4 cycles at 1, 1.5 and 3 cycles an instruction. The ISR at 1 kHz is
# the last stats line's (the 1 kHz run); the rest is the worst of all stats lines (the
# conformance checks send every frame type, bad ones too, and stream at 5 ms). Exits 1 if a
# 1 kHz period does not fit the budget at 3 cycles an instruction, if SysTick does not count
# instructions, if the firmware counted a span it measured wrong (span_faults, span.h), or if
# the 1 kHz run measured no sample-to-output latency (answer_max_us, main.c).
#   awk -v budget=168000 -f .ci/board-timing.awk measure.log
function fail(why) {
    print ".ci/board: " why > "/dev/stderr"
    failed = 1
    exit 1
}
{ sub(/\r$/, "") } # the debug port's lines end in CR LF
/^cycle calibration:/ {
    for (i = 1; i <= NF; i++) {
        if ($i ~ /^instructions=/) {
            sub(/instructions=/, "", $i)
            c[++n] = $i
        }
    }
}
/^stats / {
    for (i = 1; i <= NF; i++) {
        split($i, kv, "=")
        v[kv[1]] = kv[2]
    }
    isr1k = v["isr_max"]
    # The sample-to-output latency (main.c): the 1 kHz run's, and the worst of all lines.
    lat1k = ("answer_max_us" in v) ? v["answer_max_us"] : "missing"
    ans1k = v["answers"] + 0
    mean1k = v["answer_mean_us"] + 0
    if (v["answer_max_us"] + 0 > latmax) latmax = v["answer_max_us"] + 0
    faults = ("span_faults" in v) ? v["span_faults"] : "missing"
    if (v["isr_max"] + 0 > isr) isr = v["isr_max"] + 0
    if (v["sample_max"] + 0 > smp) smp = v["sample_max"] + 0
    lines++
}
/^frame_max / {
    for (i = 2; i <= NF; i++) {
        split($i, kv, "=")
        # LOOP_PARAM, LOOP_START and a stored CAL_SET come only while no sample clock runs
        # (§14.5, §15.2; a flash erase takes seconds): never inside a period.
        if (kv[1] == "LOOP_PARAM" || kv[1] == "LOOP_START" || kv[1] == "CAL_SET") continue
        if (!(kv[1] in fr)) order[++m] = kv[1]
        if (kv[2] + 0 > fr[kv[1]]) fr[kv[1]] = kv[2] + 0
    }
}
function ins(x) {
    x = (x - cost) / slope
    return x < 0 ? 0 : x
}
function row(what, x,   i) {
    i = ins(x)
    printf "   %-30s %7.0f %9.0f %9.0f %9.0f  %5.2f %%\n", what, i, i, 1.5 * i, 3 * i,
        100 * 1.5 * i / budget
}
END {
    if (failed) exit 1
    if (n != 3 || lines == 0 || m == 0) fail("no calibration or stats lines on the debug port")
    # A span whose ends said the sample interrupt took more than all of it (span.h): since
    # reset, so the last line's count is every one.
    if (faults == "missing") fail("the stats lines have no span_faults (an older firmware?)")
    if (faults != "0") fail("span_faults=" faults " on the last stats line (a span measured wrong)")
    slope = (c[3] - c[2]) / 8000
    cost = c[2] - 2000 * slope
    predicted = cost + 200 * slope
    printf "   SysTick counts %.4f an instruction (8 ns x 168 MHz = 1.344); ", slope
    printf "a measurement costs %.0f instructions;\n", cost / slope
    printf "   200 instructions read %d counts (%.1f predicted from 2000 and 10000)\n", c[1],
        predicted
    off = c[1] - predicted
    if (slope < 1.344 * 0.995 || slope > 1.344 * 1.005 || off > 2 || off < -2)
        fail("SysTick under -icount does not count instructions")
    printf "   %-30s %7s %9s %9s %9s  %s\n", "worst case", "instr", "CPI 1", "CPI 1.5", "CPI 3",
        "of 1 ms at CPI 1.5"
    row("sample interrupt, 1 kHz", isr1k)
    row("sample interrupt, 5 ms period", isr)
    row("reading to SAMPLE frame", smp)
    for (k = 1; k <= m; k++) {
        row("frame " order[k], fr[order[k]])
        if (fr[order[k]] > fmax) fmax = fr[order[k]]
    }
    period = ins(isr1k) + ins(smp) + ins(fmax)
    printf "   one 1 kHz period (ISR + SAMPLE + the longest frame): %.0f instructions, ", period
    printf "%.1f %% of %d cycles at CPI 1.5, %.1f %% at CPI 3\n", 100 * 1.5 * period / budget,
        budget, 100 * 3 * period / budget
    if (3 * period > budget) fail("a 1 kHz period does not fit 1 ms at 3 cycles an instruction")
    if (lat1k == "missing" || ans1k == 0) fail("no sample-to-output latency measured in the 1 kHz run")
    printf "   sample-to-output latency (the sample's instant to the DAC holding its answer): "
    printf "%d us at worst, %d us on average, over the 1 kHz run's %d answers in time (%d us at\n", lat1k,
        mean1k, ans1k, latmax
    printf "   worst over every line); an answer after the next sample is the host's lateness, not counted\n"
}
