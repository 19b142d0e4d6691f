# The rig's netlist against the firmware and the docs: recomputes the output stage's gain and
# worst case, the current limit, and each sensor network's node, counts, pm per count, zero
# sum, windows and anti-alias corner from docs/rig/netlist.txt's values, and fails where
# firmware/boards/stm32f4/board.h or docs/firmware.md's table says otherwise.
#   awk -f .ci/rig-check.awk docs/rig/netlist.txt firmware/boards/stm32f4/board.h docs/firmware.md
function val(s,   m, x) { # "64.9k" -> 64900, "100n" -> 1e-7
    m = 1
    if (s ~ /k$/) m = 1e3
    else if (s ~ /M$/) m = 1e6
    else if (s ~ /m$/) m = 1e-3
    else if (s ~ /u$/) m = 1e-6
    else if (s ~ /n$/) m = 1e-9
    else if (s ~ /p$/) m = 1e-12
    x = s
    sub(/[kMmunp]$/, "", x)
    return x * m
}
function bad(why) { print ".ci/rig-check: " why > "/dev/stderr"; failed = 1 }
function near(what, got, want, tol) {
    if (got - want > tol || want - got > tol) bad(what ": " got " where " want " was computed")
    checks++
}
FILENAME ~ /netlist.txt$/ && $0 !~ /^#/ && NF >= 4 { v[$1] = val($2) }
FILENAME ~ /board.h$/ && $1 == "#define" { d[$2] = $3 }
# board.h's per-network defaults sit under #if SENSOR_INPUT == n
FILENAME ~ /board.h$/ && /^#(el)?if SENSOR_INPUT == [123]/ { net = $NF }
FILENAME ~ /board.h$/ && $1 == "#define" && net != "" { dn[net, $2] = $3 }
FILENAME ~ /board.h$/ && /^#endif/ { net = "" }
FILENAME ~ /firmware.md$/ && /^\| corner 1\/\(2π R_s C\)/ {
    n = split($0, f, "|")
    for (i = 3; i <= 5; i++) { x = f[i]; gsub(/[^0-9.]/, "", x); corner[i - 2] = x + 0 }
}
FILENAME ~ /firmware.md$/ && /^\| `Y_PM_PER_COUNT`, a 10 mm sensor/ {
    n = split($0, f, "|")
    for (i = 3; i <= 5; i++) { x = f[i]; gsub(/[^0-9]/, "", x); pm_doc[i - 2] = x + 0 }
}
function strip(x) { gsub(/[u()]/, "", x); return x + 0 }
END {
    pi = atan2(0, -1)
    vdda = 3.3
    # The stage: gain, the divider's match with R1, the worst case at a DAC rail, the limit.
    near("stage R1 (board.h STAGE_R1_OHM)", v["R1"], strip(d["STAGE_R1_OHM"]), 0.5)
    near("stage R2 (board.h STAGE_R2_OHM)", v["R2"], strip(d["STAGE_R2_OHM"]), 0.5)
    near("R2' = R2", v["R5"], v["R2"], 0.5)
    near("the divider's halves", v["R3"], v["R4"], 0.5)
    near("the divider's Thevenin = R1", v["R3"] * v["R4"] / (v["R3"] + v["R4"]), v["R1"], 0.5)
    g = v["R2"] / v["R1"]
    worst = g * 3.366 / 2 * 1.002 + 0.015
    if (worst > 1.6) bad("the stage can exceed 1.6 V: " worst " V")
    printf "   stage: G = %.4f, %.4f V at a DAC rail (worst), span %.0f uV over 4096 codes\n", g,
        worst, g * vdda * 1e6
    near("DAC_SPAN_UV (board.h) = G x VDDA", strip(d["DAC_SPAN_UV"]), g * vdda * 1e6, 1)
    ilim = 5000 * 4.75 / (31600 + v["R6"]) # OPA547 (docs/firmware.md)
    printf "   current limit: %.1f mA (OPA547, R_CL %.0f)\n", 1e3 * ilim, v["R6"]
    near("the current limit, mA", 1e3 * ilim, 200, 5)
    # The networks: the node's gain a and offset b, the counts of the 16-sum over the span.
    # pm10: -10 ... +10 V; v10: 0 ... 10 V; ma20: 4 ... 20 mA.
    gs = 1 / v["R13"]; gp = 1 / v["R14"]; gg = 1 / v["R15"]
    a[1] = gs / (gs + gp + gg); b[1] = vdda * gp / (gs + gp + gg)
    span[1] = 20 * a[1]; zero[1] = b[1]; rs[1] = 1 / (gs + gp + gg); c[1] = v["C6"]
    lo[1] = b[1] - 10 * a[1]; hi[1] = b[1] + 10 * a[1]
    a[2] = v["R17"] / (v["R16"] + v["R17"]); b[2] = 0
    span[2] = 10 * a[2]; zero[2] = 5 * a[2]; rs[2] = v["R16"] * v["R17"] / (v["R16"] + v["R17"])
    c[2] = v["C8"]; lo[2] = 0; hi[2] = span[2]
    span[3] = 0.016 * v["R18"]; zero[3] = 0.012 * v["R18"]; rs[3] = v["R19"] + v["R18"]
    c[3] = v["C9"]; lo[3] = 0.004 * v["R18"]; hi[3] = 0.020 * v["R18"]
    for (k = 1; k <= 3; k++) {
        counts = span[k] / vdda * 65536
        pm = 1e10 / counts
        zs = zero[k] / vdda * 65536
        fc = 1 / (2 * pi * rs[k] * c[k])
        printf "   network %d: %.4f ... %.4f V, %.0f counts, %.0f pm/count, zero sum %.0f, R_s %.0f, corner %.1f Hz\n",
            k, lo[k], hi[k], counts, pm, zs, rs[k], fc
        near("network " k ": Y_PM_PER_COUNT default (board.h)", strip(dn[k, "Y_PM_PER_COUNT_DEFAULT"]), pm, 1)
        near("network " k ": Y_ZERO_SUM default (board.h)", strip(dn[k, "Y_ZERO_SUM_DEFAULT"]), zs, 1)
        near("network " k ": pm per count (docs/firmware.md)", pm_doc[k], pm, 1)
        near("network " k ": corner (docs/firmware.md)", corner[k], fc, 0.06)
        if (k < 3 && (lo[k] / vdda * 4096 < 0 || hi[k] / vdda * 4096 > 4095 - strip(d["FE_RAIL_MARGIN"])))
            bad("network " k ": its span reaches into the rails' margin")
    }
    # The 4-20 mA window in codes of one conversion: 3.8 mA up, 20.5 mA down.
    near("4-20 mA: FE_CODE_LO (3.8 mA)", strip(dn[3, "FE_CODE_LO"]), int(0.0038 * v["R18"] / vdda * 4096) + 1, 0)
    near("4-20 mA: FE_CODE_HI (20.5 mA)", strip(dn[3, "FE_CODE_HI"]), int(0.0205 * v["R18"] / vdda * 4096), 0)
    near("0-10 V: FE_CODE_HI (10.2 V)", strip(dn[2, "FE_CODE_HI"]), int(10.2 * a[2] / vdda * 4096), 0)
    if (failed) exit 1
    printf "   docs/rig/netlist.txt agrees with board.h and docs/firmware.md (%d checks)\n", checks
}
