#!/usr/bin/env python3
"""A small host for the extension CAL (docs/protocol.md §15), standard library only, for the
QEMU check of `.ci/board` (the loop-back build: its sense channels model the trilayer).

    cal_host.py hold PORT     TEST_HOLD refused beyond the range; a 300-ms hold at 1 V with
                              HEARTBEATs: ACK, SENSE every 10 ms (the readback within 10 mV of
                              the command once on), HOLD_END (TIME) at its limit; a hold left
                              silent: HOLD_END (SILENCE) at 250 ms; a frame ends one first
    cal_host.py set PORT      CAL_SET of a record within board.h's bounds: ACK, the session
                              ended, the next ID with the range §15.1 computes from the DAC's
                              codes (--code-min, --code-max), CAL_GET source 1
    cal_host.py get PORT --seq N --dac-zero CODE
                              CAL_GET after a reset: the stored record in effect

It prints `key=value` lines and exits 1 when a check fails.
"""
import argparse
import os
import struct
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from loop_host import Link, fail, is_ack, is_type, error_of  # noqa: E402

HELLO, STOP, HEARTBEAT, CAPS = 0x01, 0x04, 0x06, 0x07
CAL_GET, CAL_SET, TEST_HOLD = 0x0C, 0x0D, 0x0E
ID, ERROR, CAPS_INFO, CAL_INFO, SENSE, HOLD_END = 0x81, 0x85, 0x86, 0x8A, 0x8B, 0x8C
BAD_VALUE = 0x09
NONE = -0x80000000
# stamp, y_zero, y_pm_per_count, dac_zero_code, dac_span_uv, vsense_zero, vsense_nv_per_count,
# isense_zero, isense_na_per_count: within the reference board's bounds (board.h; the stage of
# gain 9.53/11 spans 2.859 V, the voltage sense 2 x 3.3 V over a conversion's codes).
RECORD = (1798156800, 32711, 163810, 2051, 2850000, 32770, 100500, 32544, 5040)
RECORD_FMT = "<IiIHIiIiI"


def hello(link):
    link.send(b"")
    ident = link.ask(bytes([HELLO, 1]), is_type(ID), tries=50)
    if ident is None:
        fail("no ID: the device does not answer HELLO")
    v_min, v_max, pm = struct.unpack("<iiI", ident[25:37])
    return v_min, v_max, pm


def cal_info(link):
    f = link.ask(bytes([CAL_GET]), is_type(CAL_INFO))
    if f is None:
        fail("no CAL_INFO")
    source, layout, features, seq = struct.unpack("<BBBI", f[1:8])
    rec = struct.unpack(RECORD_FMT, f[8:42])
    print(f"cal_info source={source} layout={layout} features={features} seq={seq} "
          f"dac_zero_code={rec[3]} dac_span_uv={rec[4]}")
    return source, layout, features, seq, rec


def sense_of(f):
    origin, seq, elapsed, code, v_cmd, v, i, flags = struct.unpack("<BIIHiiiB", f[1:25])
    return origin, seq, elapsed, code, v_cmd, v, i, flags


def hold(link, v_uv, ms, heartbeat_s, stop_after_s=None):
    """TEST_HOLD; the SENSE frames and the HOLD_END (None if none came in ms + 1 s)."""
    ack = link.ask(bytes([TEST_HOLD]) + struct.pack("<iI", v_uv, ms), is_ack(TEST_HOLD), tries=1,
                   every=0.5)
    if ack is None:
        fail("TEST_HOLD not acknowledged")
    t0 = time.monotonic()
    senses, end, beat = [], None, t0
    while end is None and time.monotonic() - t0 < ms / 1000 + 1.0:
        now = time.monotonic()
        if heartbeat_s is not None and now - beat >= heartbeat_s:
            link.send(bytes([HEARTBEAT]) + struct.pack("<I", 7))
            beat = now
        if stop_after_s is not None and now - t0 >= stop_after_s:
            link.send(bytes([STOP]))
            stop_after_s = None
        for f in link.frames(0.005):
            if f[0] == SENSE:
                senses.append(sense_of(f))
            elif f[0] == HOLD_END:
                end = struct.unpack("<BBI", f[1:7])
    return senses, end


def cmd_hold(port):
    link = Link(port)
    v_min, v_max, _ = hello(link)
    print(f"range v_min_uv={v_min} v_max_uv={v_max}")
    source, layout, features, seq, _ = cal_info(link)
    if layout != 1 or features != 3:
        fail("CAL_INFO: layout 1 and features 3 (voltage, current) expected")
    # Beyond the range: refused, never clamped.
    e = link.ask(bytes([TEST_HOLD]) + struct.pack("<iI", v_max + 1, 100), is_type(ERROR))
    if e is None or error_of(e) != (BAD_VALUE, TEST_HOLD, 1):
        fail(f"TEST_HOLD beyond v_max: BAD_VALUE detail 1 expected, got {e and error_of(e)}")
    e = link.ask(bytes([TEST_HOLD]) + struct.pack("<iI", 0, 5001), is_type(ERROR))
    if e is None or error_of(e) != (BAD_VALUE, TEST_HOLD, 5):
        fail("TEST_HOLD of 5001 ms: BAD_VALUE detail 5 expected")
    # 300 ms at 1 V with HEARTBEATs every 50 ms: ends by its time.
    senses, end = hold(link, 1000000, 300, 0.05)
    if end is None or end[0] != 1:
        fail(f"the 300-ms hold did not end by its time: {end}")
    on = [s for s in senses if s[4] != 0]
    # v + i·1 Ω against the command, from the second report on (the first one's mean spans
    # the shunt's opening at 0 V).
    worst = max((abs(s[5] + s[6] - s[4]) for s in on[1:]), default=None)
    print(f"hold senses={len(senses)} on={len(on)} end_reason={end[0]} end_elapsed_us={end[2]} "
          f"first_on_us={on[0][2] if on else -1} worst_readback_uv={worst}")
    if not 25 <= len(senses) <= 31 or [s[1] for s in senses] != sorted(set(s[1] for s in senses)):
        fail("SENSE every 10 ms of the hold, numbered in order, expected")
    if not 299000 <= end[2] <= 310000:
        fail("HOLD_END (TIME) at 300 ms after the ACK expected")
    if not on or worst is None or worst > 10000 or any(s[5] == NONE or s[6] == NONE for s in on):
        fail("the readback of a held 1 V within 10 mV (terminal + R7's drop) expected")
    if any(s[4] not in (0, 1000000) for s in senses) or not all(s[7] & 4 for s in senses[:1]):
        fail("v_cmd 0 V until the shunt opened, then 1 V; the first SENSE with STAGE_OFF")
    # Left silent: ends at 250 ms whatever its ms.
    senses, end = hold(link, -500000, 5000, None)
    print(f"silent hold end_reason={end and end[0]} end_elapsed_us={end and end[2]}")
    if end is None or end[0] != 3 or not 249000 <= end[2] <= 270000:
        fail("a silent hold: HOLD_END (SILENCE) at 250 ms expected")
    # A frame ends it first (STOP: HOLD_END FRAME about STOP, then the ACK).
    senses, end = hold(link, 200000, 2000, 0.05, stop_after_s=0.1)
    print(f"stopped hold end_reason={end and end[0]} about={end and end[1]}")
    if end is None or end[0] != 2 or end[1] != STOP:
        fail("STOP in a hold: HOLD_END (FRAME, about STOP) expected")
    print("hold checks passed")


def reach(zero, span, code_min, code_max):
    """§15.1's range: the codes through zero and span, truncated towards 0, within ±1.6 V."""
    def trunc(n):
        return n // 4096 if n >= 0 else -(-n // 4096)
    lo = trunc((code_min - zero) * span)
    hi = trunc((code_max - zero) * span)
    return max(lo, -1600000), min(hi, 1600000)


def cmd_set(port, code_min, code_max):
    link = Link(port)
    hello(link)
    ack = link.ask(bytes([CAL_SET]) + struct.pack(RECORD_FMT, *RECORD), is_ack(CAL_SET), tries=1,
                   every=5.0)
    if ack is None:
        fail("CAL_SET not acknowledged within 5 s")
    v_min, v_max, pm = hello(link)
    print(f"after CAL_SET range v_min_uv={v_min} v_max_uv={v_max} y_pm_per_count={pm}")
    want = reach(RECORD[3], RECORD[4], code_min, code_max) + (RECORD[2],)
    if (v_min, v_max, pm) != want:
        fail(f"the ID after CAL_SET: {want} (§15.1's range) expected")
    source, _, _, seq, rec = cal_info(link)
    if source != 1 or seq < 1 or rec != RECORD:
        fail("CAL_GET after CAL_SET: the record stored (source 1) expected")
    print(f"set seq={seq}")


def cmd_get(port, want_seq, want_zero):
    link = Link(port)
    v_min, v_max, _ = hello(link)
    source, _, _, seq, rec = cal_info(link)
    print(f"after reset range v_min_uv={v_min} v_max_uv={v_max}")
    if source != 1 or seq != want_seq or rec[3] != want_zero:
        fail(f"after the reset: record {want_seq} with DAC zero {want_zero} expected")
    print("the stored record survived the reset")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("cmd", choices=["hold", "set", "get"])
    ap.add_argument("port")
    ap.add_argument("--seq", type=int, default=1)
    ap.add_argument("--dac-zero", type=int, default=RECORD[3])
    ap.add_argument("--code-min", type=int, default=63)
    ap.add_argument("--code-max", type=int, default=4033)
    a = ap.parse_args()
    if a.cmd == "hold":
        cmd_hold(a.port)
    elif a.cmd == "set":
        cmd_set(a.port, a.code_min, a.code_max)
    else:
        cmd_get(a.port, a.seq, a.dac_zero)


if __name__ == "__main__":
    main()
