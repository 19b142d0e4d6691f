# The rig's netlist against the firmware and the docs: recomputes the output stage's gain and
# worst case (every corner of its resistors' tolerance), its follower's wiring, its reach, the
# current limit, each sensor network's node, counts, pm per count, zero sum, windows and
# anti-alias corner, and the output sense's scaling, common mode and corners from
# docs/rig/netlist.txt's values, and fails where firmware/boards/stm32f4/board.h or
# docs/firmware.md's tables say otherwise.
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
FILENAME ~ /netlist.txt$/ && $0 !~ /^#/ && NF >= 4 {
    v[$1] = val($2)
    for (i = 5; i <= NF; i++) { split($i, pn, ":"); pin[$1, pn[1]] = pn[2] }
}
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
# The first number in a table cell (the cell may name parts after it).
function first_number(x) { return match(x, /[0-9]+(\.[0-9]+)?/) ? substr(x, RSTART, RLENGTH) + 0 : -1 }
# The output sense's table: its corners and its scale a code.
FILENAME ~ /firmware.md$/ && /^\| sense corner/ {
    n = split($0, f, "|")
    for (i = 3; i <= 4; i++) scorner[i - 2] = first_number(f[i])
}
FILENAME ~ /firmware.md$/ && /^\| a code of one conversion/ {
    n = split($0, f, "|")
    for (i = 3; i <= 4; i++) sper[i - 2] = first_number(f[i])
}
function strip(x) { gsub(/[u()]/, "", x); return x + 0 }
# The stage's output with the follower at vd, the five resistors of the difference amplifier
# each at its value times (1 + s_i t), VDDA = vdda.
function stage_out(vd, vdda, t, s1, s2, s3, s4, s5,   r1, r2, r3, r4, r5, rth, vp) {
    r1 = v["R1"] * (1 + s1 * t); r2 = v["R2"] * (1 + s2 * t); r3 = v["R3"] * (1 + s3 * t)
    r4 = v["R4"] * (1 + s4 * t); r5 = v["R5"] * (1 + s5 * t)
    rth = r3 * r4 / (r3 + r4)
    vp = vdda * r4 / (r3 + r4) * r5 / (rth + r5)
    return vp * (1 + r2 / r1) - vd * r2 / r1
}
# U5B's output for a current i through R7 with ACT+ at vcm (VDDA = vdda); vp_out its inputs'
# common mode.
function isense(i, vcm, vdda,   v1, v2, vp) {
    v1 = vcm + i * v["R7"]; v2 = vcm
    vp = (v1 / v["R22"] + vdda / v["R26"]) / (1 / v["R22"] + 1 / v["R26"] + 1 / v["R27"])
    vp_out = vp
    return vp + v["R24"] * ((vp - v2) / v["R23"] + (vp - vdda) / v["R25"])
}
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
    # The follower: PA4 into U4B's +In (5), its output (7) fed back (6) and driving R1.
    if (pin["U4", "5"] != "PA4_DAC" || pin["U4", "6"] != pin["U4", "7"] || pin["R1", "1"] != pin["U4", "7"])
        bad("R1 must be driven by U4B's follower of PA4 (U4 5: PA4_DAC, 6 = 7 = R1's pin 1)")
    checks++
    # The worst case at either rail of the follower with VDDA at its maximum: every corner of
    # the five resistors' 0.1 %, then the op-amp's offset voltage through 1 + G and its offset
    # current through R2 (board.h's named constants).
    vmax = strip(d["STAGE_VDDA_MAX_MV"]) / 1000
    near("VDDA's maximum (board.h STAGE_VDDA_MAX_MV), the F4's 3.6 V", vmax, 3.6, 0)
    wres = 0
    for (cc = 0; cc < 32; cc++) {
        for (k = 0; k < 5; k++) sg[k] = int(cc / 2 ^ k) % 2 ? 1 : -1
        for (rail = 0; rail <= 1; rail++) {
            o = stage_out(rail * vmax, vmax, 0.001, sg[0], sg[1], sg[2], sg[3], sg[4])
            if (o < 0) o = -o
            if (o > wres) wres = o
        }
    }
    ideal = g * vmax / 2
    ppm = strip(d["STAGE_RES_WORST_PPM"])
    if (wres > ideal * (1 + ppm / 1e6)) bad("STAGE_RES_WORST_PPM (board.h) is short of the resistors' worst corner: " (wres / ideal - 1) * 1e6 " ppm")
    checks++
    worst = wres + strip(d["STAGE_VOS_MAX_UV"]) / 1e6 * (1 + g) + strip(d["STAGE_IOS_MAX_NA"]) * 1e-9 * v["R2"]
    if (worst > 1.6) bad("the stage can exceed 1.6 V: " worst " V")
    checks++
    printf "   stage: G = %.5f, %.4f V at a rail with VDDA %.1f V (resistors' worst corner %.0f ppm), span %.0f uV over 4096 codes\n", g,
        worst, vmax, (wres / ideal - 1) * 1e6, g * vdda * 1e6
    near("DAC_SPAN_UV (board.h) = G x VDDA", strip(d["DAC_SPAN_UV"]), g * vdda * 1e6, 1)
    # The reach: the follower's codes, STAGE_RAIL_MARGIN_MV from either rail at 3.3 V.
    cmin = int((strip(d["STAGE_RAIL_MARGIN_MV"]) * 4096 + 3299) / 3300)
    if (cmin * vdda / 4096 < 0.025 * 2) bad("the DAC's codes reach into the follower's 25 mV from its rails")
    checks++
    reach = (2048 - cmin) * g * vdda / 4096
    printf "   reach: codes %d ... %d, +-%.4f V\n", cmin, 4096 - cmin, reach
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
    # The output sense. Voltage: node = a V_act + b into U5A, a code of one conversion.
    sa = v["R21"] / (v["R20"] + v["R21"]); sb = vdda * v["R20"] / (v["R20"] + v["R21"])
    vs_lo = sb - 1.6 * sa; vs_hi = sb + 1.6 * sa
    if (vs_lo < 0.1 || vs_hi > 3.2) bad("the voltage sense puts +-1.6 V outside 0.1 ... 3.2 V")
    checks++
    vspan = vdda / sa * 1e6; vzero = sb / vdda * 4096
    vfc = 1 / (2 * pi * v["R20"] * v["R21"] / (v["R20"] + v["R21"]) * v["C11"])
    printf "   voltage sense: +-1.6 V -> %.3f ... %.3f V, %.1f uV a code, zero code %.1f, corner %.1f Hz\n",
        vs_lo, vs_hi, vspan / 4096, vzero, vfc
    near("SENSE_V_SPAN_UV (board.h)", strip(d["SENSE_V_SPAN_UV"]), vspan, 1)
    near("SENSE_V_ZERO_CODE (board.h)", strip(d["SENSE_V_ZERO_CODE"]), vzero, 0.5)
    # Current: U5B's gain, zero and common-mode rejection; its inputs within its rails.
    near("U5B's arms: R22 = R23", v["R22"], v["R23"], 0.5)
    near("U5B's common-mode shift: R25 = R23", v["R25"], v["R23"], 0.5)
    near("U5B's corner: C13 = C12", v["C13"], v["C12"], 1e-12)
    near("U5B's + arm: R26 || R27 = R24 || R25 within 0.2 %", v["R26"] * v["R27"] / (v["R26"] + v["R27"]) / (v["R24"] * v["R25"] / (v["R24"] + v["R25"])), 1, 0.002)
    iz = isense(0, 0, vdda)
    ig = (isense(0.1, 0, vdda) - isense(-0.1, 0, vdda)) / 0.2
    icm = (isense(0, 1.6, vdda) - isense(0, -1.6, vdda)) / 3.2
    isense(0, -1.6, vdda); cm_lo = vp_out
    isense(0, 1.6, vdda); cm_hi = vp_out
    if (cm_lo < 0.1 || cm_hi > 3.2) bad("U5B's inputs leave 0.1 ... 3.2 V for ACT+ within +-1.6 V")
    checks++
    i_lo = isense(-0.087, 0, vdda); i_hi = isense(0.087, 0, vdda)
    if (i_lo < 0.1 || i_hi > 3.2) bad("the current sense puts +-87 mA outside 0.1 ... 3.2 V")
    checks++
    ispan = vdda / ig * 1e6; izero = iz / vdda * 4096
    ifc = 1 / (2 * pi * v["R24"] * v["C12"])
    printf "   current sense: gain %.4f V/A, zero %.4f V (code %.1f), %.2f uA a code, common mode %.2f mV/V, inputs %.3f ... %.3f V, corner %.1f Hz\n",
        ig, iz, izero, ispan / 4096, icm * 1e3, cm_lo, cm_hi, ifc
    near("SENSE_I_SPAN_UA (board.h)", strip(d["SENSE_I_SPAN_UA"]), ispan, 1)
    near("SENSE_I_ZERO_CODE (board.h)", strip(d["SENSE_I_ZERO_CODE"]), izero, 0.5)
    near("voltage sense corner (docs/firmware.md)", scorner[1], vfc, 0.06)
    near("current sense corner (docs/firmware.md)", scorner[2], ifc, 0.06)
    near("voltage sense uV a code (docs/firmware.md)", sper[1], vspan / 4096, 0.006)
    near("current sense uA a code (docs/firmware.md)", sper[2], ispan / 4096, 0.006)
    if (failed) exit 1
    printf "   docs/rig/netlist.txt agrees with board.h and docs/firmware.md (%d checks)\n", checks
}
