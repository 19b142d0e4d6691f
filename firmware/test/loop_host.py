#!/usr/bin/env python3
"""A small host for the extension LOOP (docs/protocol.md §14), standard library only: it runs the
device's loop over a serial port or pty and checks that every sample arrives.

    loop_host.py run PORT --kind adaptive --seconds 30 [--link-loss-s 60] [--leave]
    loop_host.py attach PORT --expect-reason 2

`run`: HELLO, CONFIGURE (1 ms), CAPS, the batch-one profile's parameters for the kind,
LOOP_START; then it reads every sample in order, sends LOOP_ACK (next, 0) every 40 ms and
LOOP_ACK (next, 1) on a gap, until `--seconds` of samples have come, then STOP and
LOOP_STATUS?. A stop of this process (SIGSTOP, then SIGCONT) shows as a jump of its clock: the
samples the device took meanwhile are checked to have come all the same, with the loop's
voltage changing among them and HOST_QUIET set from 1 s into the pause. With `--leave` it ends
without STOP, for `attach`: CAPS and LOOP_STATUS? without HELLO (a returning host), the
reason the loop ended, and the ring's tail fetched with LOOP_ACK (oldest, 1).

It prints `key=value` lines and exits 1 when a check fails.
"""
import argparse
import os
import select
import struct
import sys
import time
import tty

# ---- framing: CRC-32C, COBS (§3) ----

_CRC = []
for _n in range(256):
    _c = _n
    for _ in range(8):
        _c = (_c >> 1) ^ 0x82F63B78 if _c & 1 else _c >> 1
    _CRC.append(_c)


def crc32c(data):
    c = 0xFFFFFFFF
    for b in data:
        c = (c >> 8) ^ _CRC[(c ^ b) & 0xFF]
    return c ^ 0xFFFFFFFF


assert crc32c(b"123456789") == 0xE3069283


def cobs_encode(data):
    out, block = bytearray(), bytearray()
    for b in data:
        if b == 0:
            out += bytes([len(block) + 1]) + block
            block = bytearray()
        else:
            block.append(b)
            if len(block) == 254:
                out += b"\xff" + block
                block = bytearray()
    out += bytes([len(block) + 1]) + block
    return bytes(out)


def cobs_decode(data):
    out, i = bytearray(), 0
    while i < len(data):
        code = data[i]
        if code == 0 or i + code > len(data):
            return None
        out += data[i + 1:i + code]
        i += code
        if code < 0xFF and i < len(data):
            out.append(0)
    return bytes(out)


def wire(payload):
    return cobs_encode(payload + struct.pack("<I", crc32c(payload))) + b"\x00"


HELLO, CONFIGURE, STOP, CAPS, LOOP_PARAM, LOOP_START, LOOP_ACK, LOOP_STATUS_Q = (
    0x01, 0x02, 0x04, 0x07, 0x08, 0x09, 0x0A, 0x0B)
ID, ACK, ERROR, CAPS_INFO, LOOP_SAMPLE, LOOP_SAMPLE_EST, LOOP_STATUS = (
    0x81, 0x82, 0x85, 0x86, 0x87, 0x88, 0x89)
ST_OVERRANGE, ST_HOST_QUIET = 0x10, 0x80

# ---- parameters (§14.2): the batch-one profile, and its PID and fixed-mf variants ----


def params(kind, link_loss_s, v_range):
    p = {
        0: {"adaptive": 0, "pid": 1, "fixed-mf": 2}[kind],
        1: 30.0, 2: 1.6, 3: 1.5, 4: 0.0,
        10: 1.0, 11: 1.5, 12: 4.0, 13: 4.0,
        20: 0.05, 21: 4.0, 22: 4.0, 23: 0.001, 24: 10000.0,
        25: 4.0, 26: 2.0, 27: 1.0, 28: 3.0, 29: 10000.0, 30: 0, 31: 500000.0, 32: 1000000.0,
        40: 6.0, 41: 6.0, 42: 0.02, 43: 30.0,
        50: 4.21948, 51: 1.45959, 52: 1.83349, 53: 5.01834,
        60: 2, 61: 1, 62: 0.5, 63: 0.5, 64: 1, 65: 0.5, 66: 0.1,
    }
    if link_loss_s is not None:
        p[5] = link_loss_s
    # The guard's clip within what the stage drives (the device refuses a wider one), as
    # ppybench sends it; v_warn no higher than the clip.
    p[2] = min(p[2], v_range)
    p[3] = min(p[3], p[2])
    return p


class Link:
    def __init__(self, port):
        self.fd = os.open(port, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        tty.setraw(self.fd)
        self.buf = bytearray()
        self.bad = 0
        self.held = []  # frames that came after the one ask() waited for

    def send(self, payload):
        data = wire(payload)
        while data:
            try:
                data = data[os.write(self.fd, data):]
            except BlockingIOError:
                select.select([], [self.fd], [], 0.1)

    def frames(self, timeout):
        """The frames that came within timeout s (at least one read)."""
        out, self.held = self.held, []
        if out:
            timeout = 0
        r, _, _ = select.select([self.fd], [], [], timeout)
        if not r:
            return out
        try:
            self.buf += os.read(self.fd, 65536)
        except BlockingIOError:
            return out
        while True:
            i = self.buf.find(0)
            if i < 0:
                break
            enc, self.buf = bytes(self.buf[:i]), self.buf[i + 1:]
            if not enc:
                continue
            dec = cobs_decode(enc)
            if dec is None or len(dec) < 5 or struct.unpack("<I", dec[-4:])[0] != crc32c(dec[:-4]):
                self.bad += 1
                continue
            out.append(dec[:-4])
        return out

    def ask(self, payload, want, tries=25, every=0.2):
        """Send payload until a frame for which want(frame) holds comes; that frame."""
        for _ in range(tries):
            self.send(payload)
            deadline = time.monotonic() + every
            while time.monotonic() < deadline:
                got = self.frames(max(deadline - time.monotonic(), 0))
                for k, f in enumerate(got):
                    if want(f):
                        self.held = got[k + 1:]  # sample 0 may come with LOOP_START's ACK
                        return f
        return None


def is_ack(of):
    return lambda f: f[0] == ACK and f[1] == of


def is_type(t):
    return lambda f: f[0] == t


def error_of(f):
    return struct.unpack("<BBI", f[1:7])


def sample_of(f):
    seq, t_us, y, v_uv, status = struct.unpack("<IQiiH", f[1:23])
    return seq, t_us, y, v_uv, status


def fail(why):
    print("FAIL " + why)
    sys.exit(1)


def handshake(link, period_us):
    link.send(b"")  # a lone delimiter ends whatever the device holds
    ident = link.ask(bytes([HELLO, 1]), is_type(ID), tries=50)
    if ident is None:
        fail("no ID: the device does not answer HELLO")
    v_min_uv, v_max_uv = struct.unpack("<ii", ident[25:33])
    if link.ask(bytes([CONFIGURE]) + struct.pack("<I", period_us), is_ack(CONFIGURE)) is None:
        fail("CONFIGURE not acknowledged")
    caps = link.ask(bytes([CAPS]), is_type(CAPS_INFO))
    if caps is None:
        fail("no CAPS_INFO: the device has no LOOP")
    bits, ring, rate, n_params = struct.unpack("<IIIH", caps[1:15])
    print(f"caps={bits} ring_samples={ring} max_loop_rate_hz={rate} n_params={n_params}")
    if not bits & 1 or ring < 5 * rate:
        fail("the device has no LOOP or a ring under 5 s")
    return min(-v_min_uv, v_max_uv) * 1e-6


def run(a):
    link = Link(a.port)
    v_range = handshake(link, 1000)
    for index, value in sorted(params(a.kind, a.link_loss_s, v_range).items()):
        body = bytes([LOOP_PARAM]) + struct.pack("<Hd", index, float(value))
        answer = link.ask(body, lambda f: f[0] in (ACK, ERROR))
        if answer is None or answer[0] != ACK:
            fail(f"LOOP_PARAM {index}: {error_of(answer) if answer else 'no answer'}")
    start = link.ask(bytes([LOOP_START]), lambda f: f[0] in (ACK, ERROR) and
                     (f[0] == ERROR or f[1] == LOOP_START))
    if start is None or start[0] != ACK:
        fail(f"LOOP_START refused: {error_of(start) if start else 'no answer'}")
    print("looping", flush=True)
    want = int(a.seconds * 1000)
    nxt, last_ack, last_resend = 0, 0.0, 0.0
    samples = []  # (t_us, v_uv, status) by seq
    resends = lost = errors = 0
    pause = None  # (seq received last before the pause, the pause's length, s)
    last_turn = time.monotonic()
    while nxt < want:
        got = link.frames(0.01)
        now = time.monotonic()
        # A stop of this process shows as its clock jumping, inside the read or between two:
        # the samples it had then end before the pause.
        if now - last_turn > 1.0 and nxt > 0 and (pause is None or now - last_turn > pause[1]):
            pause = (nxt, now - last_turn)  # the longest such jump
        last_turn = now
        for f in got:
            if f[0] in (LOOP_SAMPLE, LOOP_SAMPLE_EST):
                seq, t_us, _y, v_uv, status = sample_of(f)
                d = (seq - nxt) & 0xFFFFFFFF
                if d == 0:
                    samples.append((t_us, v_uv, status))
                    nxt += 1
                elif d < 0x80000000 and now - last_resend >= 0.05:
                    # A gap: what came after it is dropped and asked for again.
                    link.send(bytes([LOOP_ACK]) + struct.pack("<IB", nxt, 1))
                    last_resend = now
                    resends += 1
                    print(f"gap: sample {seq} where {nxt} was due; resend from {nxt}", flush=True)
            elif f[0] == ERROR:
                code, about, detail = error_of(f)
                errors += 1
                if code == 0x08:
                    lost += 1
                print(f"error code=0x{code:02x} about=0x{about:02x} detail={detail}")
                if code & 0x80:
                    fail("the loop ended by itself")
        if time.monotonic() - last_ack >= 0.04:
            link.send(bytes([LOOP_ACK]) + struct.pack("<IB", nxt, 0))
            last_ack = time.monotonic()
    if not a.leave:
        if link.ask(bytes([STOP]), is_ack(STOP)) is None:
            fail("STOP not acknowledged")
        st = link.ask(bytes([LOOP_STATUS_Q]), is_type(LOOP_STATUS))
        state, reason, oldest, snext, left = struct.unpack("<BBIII", st[1:15])
        print(f"status state={state} reason={reason} oldest={oldest} next={snext}")
        if state != 2 or reason != 1:
            fail("after STOP the loop is not ended by STOP")
    t_ok = all(samples[k + 1][0] > samples[k][0] for k in range(len(samples) - 1))
    over = [k for k, s in enumerate(samples) if s[2] & ST_OVERRANGE]
    print(f"samples={len(samples)} wanted={want} resends={resends} lost={lost} "
          f"errors={errors} crc_errors={link.bad} times_increasing={int(t_ok)} "
          f"overrange={len(over)} first_overrange={over[0] if over else -1} pause_at={pause[0] if pause else -1}")
    print(f"device_time_s={samples[-1][0] / 1e6:.3f}")
    runs, start = [], None
    for k, smp in enumerate(samples):
        q = bool(smp[2] & ST_HOST_QUIET)
        if q and start is None:
            start = k
        if not q and start is not None:
            runs.append((start, k - 1))
            start = None
    print("host_quiet_runs=" + ",".join(f"{a}-{b}" for a, b in runs))
    if len(samples) < want or lost or not t_ok:
        fail("samples missing, lost or out of order")
    if over:
        fail("samples without a reading (OVERRANGE: the board's latch missed them)")
    if a.pause_s:
        if pause is None:
            fail("no pause of this process was seen")
        seq0, length = pause
        t0 = samples[seq0 - 1][0]
        # The samples the device took while this process was stopped.
        during = [s for s in samples[seq0:] if s[0] - t0 < (length - 0.1) * 1e6]
        volts = [s[1] for s in during]
        quiet = [s for s in during if s[2] & ST_HOST_QUIET]
        span = (max(volts) - min(volts)) if volts else 0
        over = sum(1 for s in during if s[2] & ST_OVERRANGE)
        print(f"pause_s={length:.2f} samples_in_pause={len(during)} "
              f"distinct_v={len(set(volts))} v_span_uv={span} host_quiet={len(quiet)} "
              f"quiet_s={(quiet[0][0] - t0) / 1e6 if quiet else -1:.3f}..{(quiet[-1][0] - t0) / 1e6 if quiet else -1:.3f} "
              f"overrange={over}")
        if length < a.pause_s * 0.9 or len(during) < (a.pause_s - 0.5) * 1000:
            fail("the pause was shorter than asked, or its samples did not come")
        if len(set(volts)) < 100 or span < 10000:
            fail("the loop's voltage did not change during the pause")
        # The device's newest sample was at most the window ahead of t0 when the host stopped:
        # HOST_QUIET from 1 s after its last LOOP_ACK, for the rest of the pause.
        # (Its end is not checked: QEMU has been seen to hand the device the host's last bytes
        # up to 1.6 s late, which clears it early.)
        if not quiet or not 0.9e6 <= quiet[0][0] - t0 <= 1.6e6:
            fail("HOST_QUIET was not set from 1 s into the pause")
    print("ok")


def attach(a):
    link = Link(a.port)
    # A returning host: no HELLO (it would end the loop and forget the ring).
    link.send(b"")
    caps = link.ask(bytes([CAPS]), is_type(CAPS_INFO), tries=50)
    if caps is None:
        fail("no CAPS_INFO")
    st = link.ask(bytes([LOOP_STATUS_Q]), is_type(LOOP_STATUS))
    state, reason, oldest, nxt, left = struct.unpack("<BBIII", st[1:15])
    print(f"status state={state} reason={reason} oldest={oldest} next={nxt} link_loss_ms={left}")
    if state != 2 or reason != a.expect_reason:
        fail(f"the loop did not end with reason {a.expect_reason}")
    # The ring's tail, in order, from its oldest sample.
    link.send(bytes([LOOP_ACK]) + struct.pack("<IB", oldest, 1))
    got, expect, deadline, last_ack = 0, oldest, time.monotonic() + 20, time.monotonic()
    while expect != nxt and time.monotonic() < deadline:
        for f in link.frames(0.01):
            if f[0] in (LOOP_SAMPLE, LOOP_SAMPLE_EST) and sample_of(f)[0] == expect:
                expect = (expect + 1) & 0xFFFFFFFF
                got += 1
        if time.monotonic() - last_ack >= 0.04:
            link.send(bytes([LOOP_ACK]) + struct.pack("<IB", expect, 0))
            last_ack = time.monotonic()
    print(f"tail={got} of {(nxt - oldest) & 0xFFFFFFFF}")
    if expect != nxt:
        fail("the ring's tail did not come whole")
    print("ok")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("port")
    r.add_argument("--kind", default="adaptive", choices=["adaptive", "pid", "fixed-mf"])
    r.add_argument("--seconds", type=float, default=30.0)
    r.add_argument("--link-loss-s", type=float, default=None)
    r.add_argument("--pause-s", type=float, default=0.0,
                   help="expect a stop of this process of about this long, and check it")
    r.add_argument("--leave", action="store_true", help="end without STOP")
    t = sub.add_parser("attach")
    t.add_argument("port")
    t.add_argument("--expect-reason", type=int, default=2)
    a = ap.parse_args()
    run(a) if a.cmd == "run" else attach(a)


if __name__ == "__main__":
    main()
