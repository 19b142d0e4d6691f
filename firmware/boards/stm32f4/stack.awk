# The worst-case stack of each entry point from GCC's call graphs (-fcallgraph-info=su, the
# *.ci files of a build): the deepest path of static frames from main and from each interrupt
# handler, and the total if every interrupt priority nests once on top of main (each level
# adds the Cortex-M4's exception frame, `-v frame=`: 32 bytes, or 104 with the FPU's context,
# which a hard-float build's interrupts stack when the code they interrupt used the FPU). A callee with no
# frame in the graphs (newlib: memcpy, memset, __aeabi_*divmod) is named, not counted.
#   awk -v roots="main SysTick_Handler ..." -v levels="SysTick_Handler TIM2_IRQHandler|..." \
#       -v frame=104 -f stack.awk build/*.ci
/^node:/ {
    title = $0; sub(/.*title: "/, "", title); sub(/".*/, "", title)
    if (match($0, /[0-9]+ bytes/)) {
        size[title] = substr($0, RSTART, RLENGTH) + 0
        short = title; sub(/.*:/, "", short); name[title] = short
    }
}
/^edge:/ {
    from = $0; sub(/.*sourcename: "/, "", from); sub(/".*/, "", from)
    to = $0; sub(/.*targetname: "/, "", to); sub(/".*/, "", to)
    callees[from] = callees[from] " " to
}
# The title under which a callee's frame is known (a static function's carries its file).
function resolve(t, k) {
    if (t in size) return t
    for (k in name) if (name[k] == t) return k
    return t
}
function depth(f, seen, n, list, i, c, d, best, bestpath) {
    f = resolve(f)
    if (f in memo) return memo[f]
    if (!(f in size)) { unknown[f] = 1; path[f] = ""; return 0 }
    if (f in seen) { print "stack.awk: recursion through " f > "/dev/stderr"; exit 1 }
    seen[f] = 1
    best = 0; bestpath = ""
    n = split(callees[f], list, " ")
    for (i = 1; i <= n; i++) {
        c = resolve(list[i]); d = depth(c, seen)
        if (d > best || bestpath == "") {
            best = d
            bestpath = (c in size) ? " > " name[c] path[c] : path[c]
        }
    }
    delete seen[f]
    memo[f] = size[f] + best; path[f] = bestpath
    return memo[f]
}
END {
    n = split(roots, r, " ")
    for (i = 1; i <= n; i++) {
        f = resolve(r[i])
        if (!(f in size)) continue
        printf "  %-24s %5d bytes: %s%s\n", r[i], depth(f), r[i], path[f]
    }
    total = depth("main")
    m = split(levels, lv, " ")
    for (i = 1; i <= m; i++) {
        k = split(lv[i], alt, "|"); worst = -1
        for (j = 1; j <= k; j++) {
            f = resolve(alt[j])
            if (f in size && depth(f) > worst) worst = depth(f)
        }
        if (worst >= 0) total += (frame ? frame : 32) + worst
    }
    printf "  %-24s %5d bytes: main + a handler of each priority nested + exception frames\n", \
        "worst case", total
    u = ""; for (f in unknown) u = u " " f
    if (u != "") printf "  not counted (no frame in the graphs, library):%s\n", u
}
