//! The device side of protocol v1 as a pure state machine: frames and ticks in, frames out;
//! with the extension LOOP (§14) when built [`Device::with_loop`]: parameters, the loop run at
//! each tick by a [`LoopProgram`] (the core's, `experiment::onboard::CoreProgram`), the ring
//! and its cursor, LOOP_ACK, LOOP_STATUS and link loss. A device built [`Device::new`] is a
//! v1.1 device and answers the frames of §14 with BAD_FRAME. [`Device::with_cal`] adds the
//! extension CAL (§15): the calibration record, kept through a [`CalStore`] (a board's flash, an
//! emulator's file), the DC test state TEST_HOLD and the output's readback (SENSE), whose
//! readings the caller measures ([`OutputReading`]).
//!
//! This is the Rust twin of `firmware/ppy_protocol.c` (`ppy_device_*`, and of the C loop's
//! protocol side): the same states, the same answers, checked against the same scenarios in
//! `firmware/test/vectors.txt`. The emulator wraps it with a pseudo-terminal, a pacer and a
//! plant. What goes out of a loop's ring depends on the transmit room the caller has
//! ([`Device::transmit`]): no I/O here.
//!
//! Time is a free-running 32-bit µs counter that may wrap (as on a microcontroller); intervals
//! are taken as wrapping differences, and a "negative" one counts as zero. Sequence numbers
//! wrap too (after 2³² samples, 49.7 days at 1 kHz): they are compared as wrapping
//! differences (docs/protocol.md, "Sequence numbers and device time").

use super::protocol::{
    cal, caps, error_code, kind, loop_param, loop_reason, loop_state, status, CalInfo,
    Capabilities, Frame, HoldEnd, Identity, LoopEstimate, LoopStatus, SampleFrame, Sense,
    MAX_PERIOD_US, SILENCE_STOP_US, WATCHDOG_US,
};
use super::ring::Ring;

/// No host frame for longer than this: HOST_QUIET in loop samples (§14.1).
pub const HOST_QUIET_US: u32 = 1_000_000;

/// The LOOP_PARAM values a device holds (§14.2), by index; only the table's indices.
#[derive(Debug, Clone)]
pub struct LoopParams {
    values: Vec<Option<f64>>,
}

impl Default for LoopParams {
    fn default() -> Self {
        LoopParams::new()
    }
}

impl LoopParams {
    pub fn new() -> LoopParams {
        let top = loop_param::REFERENCE_TERM0 + 3 * loop_param::MAX_TERMS;
        LoopParams {
            values: vec![None; usize::from(top)],
        }
    }

    /// Store one; false (nothing stored) for an index the table does not have.
    pub fn set(&mut self, index: u16, value: f64) -> bool {
        if loop_param::lookup(index).is_none() {
            return false;
        }
        self.values[usize::from(index)] = Some(value);
        true
    }

    pub fn get(&self, index: u16) -> Option<f64> {
        self.values.get(usize::from(index)).copied().flatten()
    }

    pub fn clear(&mut self) {
        self.values.iter_mut().for_each(|v| *v = None);
    }
}

/// What one loop step drives (the device makes the loop sample of it).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LoopOutput {
    /// The voltage applied from this tick on, after the guard, V.
    pub v: f64,
    /// The guard clipped the command to ±v_limit (or replaced a non-finite one by 0 V).
    pub clamped: bool,
    /// |v| > v_warn.
    pub above_warn: bool,
    /// The estimator's bound on P acts.
    pub p_bound: bool,
    /// The time above v_warn has used up its budget: the loop ends at 0 V.
    pub budget_exceeded: bool,
    /// θ̂ (â1, â2, b̂1, b̂2) and trace(P), where the controller has them.
    pub estimate: Option<([f64; 4], f64)>,
}

/// The control loop a device runs (the core's in the emulator, the C loop on a board).
pub trait LoopProgram: Send {
    /// Set up at rest from the parameters held, for a period of `period_us` and an output
    /// range of ±`v_range` V; `Err(index)` names the parameter missing or refused.
    fn start(&mut self, params: &LoopParams, period_us: u32, v_range: f64) -> Result<(), u16>;
    /// One tick: the reading in mm (NaN: none usable) → what to drive.
    fn step(&mut self, y_mm: f64) -> LoopOutput;
    /// The loop has ended.
    fn stop(&mut self);
}

/// The extension's state: parameters, the program, the ring, the link-loss timer.
struct LoopSide {
    program: Box<dyn LoopProgram>,
    params: LoopParams,
    ring: Ring,
    looping: bool,
    /// A ring is held (from LOOP_START until HELLO, START or the next LOOP_START).
    has_ring: bool,
    reason: u8,
    /// Time since the last host frame, µs, summed from the wrapping clock's differences at
    /// every call (a `link_loss_s` of up to 3600 s is beyond what one wrapping difference
    /// spans), and the clock at the last sum.
    quiet_us: u64,
    clock_us: u32,
    link_loss_us: u64,
}

impl LoopSide {
    fn advance(&mut self, now_us: u32) {
        self.quiet_us += u64::from(elapsed_us(now_us, self.clock_us));
        self.clock_us = now_us;
    }

    fn status(&self, quiet_us: u64) -> LoopStatus {
        let state = if self.looping {
            loop_state::LOOPING
        } else if self.has_ring {
            loop_state::ENDED
        } else {
            loop_state::NOT_LOOPING
        };
        let left_ms = if self.looping {
            (self.link_loss_us.saturating_sub(quiet_us) / 1000) as u32
        } else {
            0
        };
        LoopStatus {
            state,
            reason: self.reason,
            oldest: self.ring.oldest(),
            next: self.ring.next(),
            link_loss_ms: left_ms,
        }
    }
}

/// Where a CAL device keeps its record (a board's flash sector, an emulator's file): `store`
/// writes it and reads it back, `Err` with why when it could not (FLASH_FAILED).
pub trait CalStore: Send {
    fn store(&mut self, info: &CalInfo) -> Result<(), String>;
}

/// What the output-sense channel measured, in the record's calibration (µV, µA;
/// [`cal::NOT_MEASURED`] for a channel the device does not have), and SENSE's flags.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OutputReading {
    pub v_sense_uv: i32,
    pub i_sense_ua: i32,
    pub flags: u8,
}

/// The stage's on-sequence before a hold's voltage (§15.3): the zero code held 1 ms before the
/// enable, then the shunt's `SHUNT_OPEN_US` (4 ms on the reference board). The twin's stage is
/// always off when a hold begins (it has no `STAGE_OFF_MS`).
pub const HOLD_ON_SEQUENCE_US: u32 = 5_000;

struct Hold {
    v_uv: i32,
    ms: u32,
    /// Since the ACK, and since the last valid host frame, µs (summed, as device time is).
    elapsed_us: u64,
    quiet_us: u64,
    clock_us: u32,
    /// The next report's number; it is due at `reports × 10 ms`.
    reports: u32,
}

struct CalSide {
    info: CalInfo,
    /// The build's range (a narrower one than the DAC reaches caps the record's).
    build_range: (i32, i32),
    store: Box<dyn CalStore>,
    sense_every: u16,
    hold: Option<Hold>,
}

/// `now − then` on a wrapping µs clock; 0 if `then` is (slightly) after `now`.
pub fn elapsed_us(now: u32, then: u32) -> u32 {
    let d = now.wrapping_sub(then);
    if (d as i32) < 0 {
        0
    } else {
        d
    }
}

pub struct Device {
    id: Identity,
    /// The extension LOOP, on a device that has it.
    lp: Option<LoopSide>,
    period_us: u32,
    streaming: bool,
    seq: u32,
    t_us: u64,
    last_tick_us: u32,
    dac_uv: i32,
    clamped: bool,
    answered: bool,
    last_answer: u32,
    last_cmd_us: u32,
    wd_tripped: bool,
    rx_error: bool,
    /// A sample has been taken since START (sample 0 is not STALE and is at device time 0).
    ticked: bool,
    /// The extension CAL, on a device that has it.
    cal: Option<CalSide>,
    /// Frames to send before the answer `on_frame` returns (a hold's HOLD_END).
    before: Vec<Frame>,
}

impl Device {
    pub fn new(id: Identity) -> Device {
        Device {
            id,
            lp: None,
            period_us: 0,
            streaming: false,
            seq: 0,
            t_us: 0,
            last_tick_us: 0,
            dac_uv: 0,
            clamped: false,
            answered: false,
            last_answer: 0,
            last_cmd_us: 0,
            wd_tripped: false,
            rx_error: false,
            ticked: false,
            cal: None,
            before: Vec::new(),
        }
    }

    /// The same device with the extension CAL (§15): `info` is the record in effect at boot
    /// (a stored one that passes the bounds, or the build's), `store` keeps the ones CAL_SET
    /// writes. The ID's range and scale follow the record; `id`'s range is the build's.
    pub fn with_cal(mut self, info: CalInfo, store: Box<dyn CalStore>) -> Device {
        let build_range = (self.id.v_min_uv, self.id.v_max_uv);
        self.cal = Some(CalSide {
            info,
            build_range,
            store,
            sense_every: 0,
            hold: None,
        });
        self.apply_record();
        self
    }

    /// The ID's range and scale from the record in effect (§15.1).
    fn apply_record(&mut self) {
        if let Some(c) = &self.cal {
            let (lo, hi) = c.info.record.range_uv(c.build_range);
            self.id.v_min_uv = lo;
            self.id.v_max_uv = hi;
            self.id.y_pm_per_count = c.info.record.y_pm_per_count;
        }
    }

    /// CAL_INFO now (`None`: a device without CAL).
    pub fn cal_info(&self) -> Option<CalInfo> {
        self.cal.as_ref().map(|c| c.info)
    }

    /// A TEST_HOLD holds the output (state HOLDING).
    pub fn holding(&self) -> bool {
        self.cal.as_ref().is_some_and(|c| c.hold.is_some())
    }

    /// The frames to send before the answer of the last `on_frame` or `on_malformed`.
    pub fn take_before(&mut self, out: &mut Vec<Frame>) {
        out.append(&mut self.before);
    }

    /// A SENSE is due after the sample `seq` of a stream or loop (SENSE_EVERY).
    pub fn sense_due(&self, seq: u32) -> bool {
        match &self.cal {
            Some(c) if c.sense_every > 0 && self.busy() => {
                seq.is_multiple_of(u32::from(c.sense_every))
            }
            _ => false,
        }
    }

    /// The SENSE of a stream's or loop's sample `seq`, with what the channel measured.
    pub fn stream_sense(&self, seq: u32, reading: OutputReading) -> Option<Frame> {
        self.sense(cal::ORIGIN_STREAM, seq, 0, reading)
    }

    fn sense(&self, origin: u8, seq: u32, elapsed_us: u32, r: OutputReading) -> Option<Frame> {
        let c = self.cal.as_ref()?;
        Some(Frame::Sense(Sense {
            origin,
            seq,
            elapsed_us,
            dac_code: c.info.record.code(self.dac_uv).clamp(0, 4095) as u16,
            v_cmd_uv: self.dac_uv,
            v_sense_uv: r.v_sense_uv,
            i_sense_ua: r.i_sense_ua,
            flags: r.flags,
        }))
    }

    /// The hold ends: 0 V at once, HOLD_END queued; the state it began in (IDLE or READY).
    fn end_hold(&mut self, reason: u8, about: u8) -> Option<Frame> {
        let hold = self.cal.as_mut()?.hold.take()?;
        self.dac_uv = 0;
        Some(Frame::HoldEnd(HoldEnd {
            reason,
            about,
            elapsed_us: hold.elapsed_us.min(u64::from(u32::MAX)) as u32,
        }))
    }

    /// A hold's clock: its time limit, its silence timer, the stage's on-sequence and the
    /// SENSE reports due (every 10 ms), each measured by `read` at the voltage the device
    /// drives then. Call it at least every millisecond while [`Device::holding`]; the frames
    /// to send are appended to `out` in order.
    pub fn service_hold(
        &mut self,
        now_us: u32,
        mut read: impl FnMut(i32) -> OutputReading,
        out: &mut Vec<Frame>,
    ) {
        let Some(h) = self.cal.as_mut().and_then(|c| c.hold.as_mut()) else {
            return;
        };
        let d = u64::from(elapsed_us(now_us, h.clock_us));
        h.clock_us = now_us;
        h.elapsed_us += d;
        h.quiet_us += d;
        let (elapsed, limit) = (h.elapsed_us, u64::from(h.ms) * 1000);
        let silent = h.quiet_us >= u64::from(cal::HOLD_SILENCE_US);
        let due = u64::from(h.reports) * u64::from(cal::HOLD_SENSE_US);
        let report = (elapsed >= due && due < limit && !silent).then(|| {
            let n = h.reports;
            // A report missed (a late call) is skipped, not sent late in a burst.
            h.reports = (elapsed / u64::from(cal::HOLD_SENSE_US)) as u32 + 1;
            n
        });
        let v = if elapsed >= u64::from(HOLD_ON_SEQUENCE_US) {
            h.v_uv
        } else {
            0
        };
        self.dac_uv = if elapsed >= limit { 0 } else { v };
        if let Some(n) = report {
            let r = read(self.dac_uv);
            out.extend(self.sense(cal::ORIGIN_HOLD, n, elapsed as u32, r));
        }
        if elapsed >= limit {
            out.extend(self.end_hold(cal::hold_end::TIME, 0));
        } else if silent {
            out.extend(self.end_hold(cal::hold_end::SILENCE, 0));
        }
    }

    /// The frames of §15 sent to a device that has the extension.
    fn on_cal_frame(&mut self, now_us: u32, frame: &Frame) -> Option<Frame> {
        let busy = self.busy();
        let (v_min, v_max) = (self.id.v_min_uv, self.id.v_max_uv);
        let c = self.cal.as_mut()?;
        match *frame {
            Frame::CalGet => Some(Frame::CalInfo(c.info)),
            Frame::SenseEvery { every } => {
                if every > cal::SENSE_EVERY_MAX {
                    return Device::error(
                        error_code::BAD_VALUE,
                        kind::SENSE_EVERY,
                        cal::SENSE_EVERY_OFFSET,
                    );
                }
                c.sense_every = every;
                Some(Frame::Ack {
                    of: kind::SENSE_EVERY,
                })
            }
            Frame::CalSet(record) => {
                if busy {
                    return Device::error(error_code::BUSY, kind::CAL_SET, 0);
                }
                if let Some(f) = record.first_out_of_bounds() {
                    return Device::error(error_code::BAD_VALUE, kind::CAL_SET, f.offset);
                }
                let info = CalInfo {
                    source: cal::SOURCE_FLASH,
                    layout: cal::LAYOUT,
                    features: c.info.features,
                    seq: if c.info.source == cal::SOURCE_FLASH {
                        c.info.seq.wrapping_add(1)
                    } else {
                        1
                    },
                    record,
                };
                if c.store.store(&info).is_err() {
                    return Device::error(error_code::FLASH_FAILED, kind::CAL_SET, 0);
                }
                c.info = info;
                // A new record ends the session as HELLO does: the ID the host holds is out
                // of date (§15.2).
                c.sense_every = 0;
                self.forget_loop(true);
                self.period_us = 0;
                self.apply_record();
                Some(Frame::Ack { of: kind::CAL_SET })
            }
            Frame::TestHold { v_uv, ms } => {
                if busy {
                    return Device::error(error_code::BUSY, kind::TEST_HOLD, 0);
                }
                if v_uv < v_min || v_uv > v_max {
                    return Device::error(
                        error_code::BAD_VALUE,
                        kind::TEST_HOLD,
                        cal::HOLD_V_OFFSET,
                    );
                }
                if ms == 0 || ms > cal::HOLD_MAX_MS {
                    return Device::error(
                        error_code::BAD_VALUE,
                        kind::TEST_HOLD,
                        cal::HOLD_MS_OFFSET,
                    );
                }
                c.hold = Some(Hold {
                    v_uv,
                    ms,
                    elapsed_us: 0,
                    quiet_us: 0,
                    clock_us: now_us,
                    reports: 0,
                });
                self.dac_uv = 0;
                Some(Frame::Ack {
                    of: kind::TEST_HOLD,
                })
            }
            _ => unreachable!("on_frame hands over only the host frames of §15"),
        }
    }

    /// While holding: every frame whose CRC holds but HEARTBEAT ends the hold (HOLD_END
    /// before its answer); HEARTBEAT feeds the silence timer.
    fn hold_sees(&mut self, now_us: u32, kind: u8) {
        let Some(h) = self.cal.as_mut().and_then(|c| c.hold.as_mut()) else {
            return;
        };
        let d = u64::from(elapsed_us(now_us, h.clock_us));
        h.clock_us = now_us;
        h.elapsed_us += d;
        h.quiet_us = 0;
        if kind != super::protocol::kind::HEARTBEAT {
            let end = self.end_hold(cal::hold_end::FRAME, kind);
            self.before.extend(end);
        }
    }

    /// A device with the extension LOOP: `program` runs the loop, the ring holds
    /// `ring_samples` (at least 5 s at the fastest rate, §14.4; a test may choose fewer).
    pub fn with_loop(id: Identity, program: Box<dyn LoopProgram>, ring_samples: u32) -> Device {
        let mut d = Device::new(id);
        d.lp = Some(LoopSide {
            program,
            params: LoopParams::new(),
            ring: Ring::new(ring_samples),
            looping: false,
            has_ring: false,
            reason: loop_reason::NONE,
            quiet_us: 0,
            clock_us: 0,
            link_loss_us: 0,
        });
        d
    }

    /// What CAPS_INFO says (`None`: a v1.1 device, without LOOP and CAL).
    pub fn capabilities(&self) -> Option<Capabilities> {
        let cal_bit = if self.cal.is_some() { caps::CAL } else { 0 };
        match &self.lp {
            Some(lp) => Some(Capabilities {
                caps: caps::LOOP | cal_bit,
                ring_samples: lp.ring.capacity(),
                max_loop_rate_hz: self.id.max_rate_hz,
                n_params: loop_param::COUNT,
            }),
            None if cal_bit != 0 => Some(Capabilities {
                caps: cal_bit,
                ring_samples: 0,
                max_loop_rate_hz: 0,
                n_params: 0,
            }),
            None => None,
        }
    }

    /// The loop runs (state LOOPING).
    pub fn looping(&self) -> bool {
        self.lp.as_ref().is_some_and(|l| l.looping)
    }

    pub fn identity(&self) -> &Identity {
        &self.id
    }

    /// The voltage the DAC must hold now, µV.
    pub fn dac_uv(&self) -> i32 {
        self.dac_uv
    }

    pub fn streaming(&self) -> bool {
        self.streaming
    }

    /// Configured sample period, µs (0 before CONFIGURE).
    pub fn period_us(&self) -> u32 {
        self.period_us
    }

    /// Sequence number the next sample will carry.
    pub fn next_seq(&self) -> u32 {
        self.seq
    }

    pub fn watchdog_tripped(&self) -> bool {
        self.wd_tripped
    }

    /// Set the sequence number of the next sample, as if that many ticks had passed unseen.
    /// For the shared vectors (the wrap of the sequence number) and the emulator's fault
    /// injection (a device that loses count); a real device never needs it.
    pub fn seek_seq(&mut self, seq: u32) {
        self.seq = seq;
    }

    fn error(code: u8, about: u8, detail: u32) -> Option<Frame> {
        Some(Frame::Error {
            code,
            about,
            detail,
        })
    }

    fn go_idle(&mut self) {
        self.streaming = false;
        self.dac_uv = 0;
        self.clamped = false;
        self.wd_tripped = false;
    }

    /// Streaming or looping: what v1 calls busy.
    fn busy(&self) -> bool {
        self.streaming || self.looping()
    }

    /// The loop ends (0 V at once), its ring kept; READY.
    fn end_loop(&mut self, reason: u8) {
        if let Some(lp) = self.lp.as_mut().filter(|l| l.looping) {
            lp.looping = false;
            lp.reason = reason;
            lp.program.stop();
        }
        self.go_idle();
    }

    /// The ring and the loop's state forgotten (HELLO, START); `params` too for HELLO.
    fn forget_loop(&mut self, params: bool) {
        self.end_loop(loop_reason::NONE);
        if let Some(lp) = self.lp.as_mut() {
            lp.has_ring = false;
            lp.reason = loop_reason::NONE;
            lp.ring.clear(0);
            if params {
                lp.params.clear();
            }
        }
    }

    /// A frame that failed its CRC or framing: noted in the next sample's status.
    pub fn on_bad_frame(&mut self) {
        self.rx_error = true;
    }

    /// A frame whose CRC held but whose type or length is wrong.
    pub fn on_malformed(&mut self, kind: u8, len: usize) -> Option<Frame> {
        if self.holding() {
            // The twin has no clock here: the hold's time since the last call stands.
            let end = self.end_hold(cal::hold_end::FRAME, kind);
            self.before.extend(end);
        }
        Device::error(error_code::BAD_FRAME, kind, len as u32)
    }

    /// A valid frame; returns the answer to send, if any. Every host frame (a type below
    /// 0x80) feeds the link-loss timer of a loop; a device frame echoed back by a looped-back
    /// line does not (§14.3), as line noise and malformed frames do not.
    pub fn on_frame(&mut self, now_us: u32, frame: &Frame) -> Option<Frame> {
        let mut quiet_us = 0;
        if let Some(lp) = self.lp.as_mut() {
            lp.advance(now_us);
            quiet_us = lp.quiet_us;
            if frame.kind() < 0x80 {
                lp.quiet_us = 0;
            }
        }
        self.hold_sees(now_us, frame.kind());
        if self.lp.is_some() && kind::is_loop(frame.kind()) && frame.kind() < 0x80 {
            return self.on_loop_frame(now_us, quiet_us, frame);
        }
        if self.cal.is_some() && kind::is_cal(frame.kind()) && frame.kind() < 0x80 {
            return self.on_cal_frame(now_us, frame);
        }
        if let (Frame::Caps, Some(c)) = (frame, self.capabilities()) {
            // A CAL device without LOOP (§15: CAPS_INFO with `caps` 2).
            return Some(Frame::CapsInfo(c));
        }
        match *frame {
            Frame::Hello { .. } => {
                if let Some(c) = self.cal.as_mut() {
                    c.sense_every = 0;
                }
                // A HELLO opens a new session: whatever ran before stops, a loop's ring and
                // parameters included.
                self.forget_loop(true);
                self.period_us = 0;
                Some(Frame::Id(self.id))
            }
            Frame::Configure { period_us } => {
                if self.busy() {
                    return Device::error(error_code::BUSY, kind::CONFIGURE, 0);
                }
                if period_us < self.id.min_period_us() || period_us > MAX_PERIOD_US {
                    return Device::error(error_code::BAD_RATE, kind::CONFIGURE, period_us);
                }
                self.period_us = period_us;
                Some(Frame::Ack {
                    of: kind::CONFIGURE,
                })
            }
            Frame::Start => {
                if self.busy() {
                    return Device::error(error_code::BUSY, kind::START, 0);
                }
                if self.period_us == 0 {
                    return Device::error(error_code::NOT_CONFIGURED, kind::START, 0);
                }
                self.forget_loop(false);
                self.begin(now_us);
                self.streaming = true;
                Some(Frame::Ack { of: kind::START })
            }
            Frame::Stop => {
                self.end_loop(loop_reason::STOP);
                Some(Frame::Ack { of: kind::STOP })
            }
            Frame::SetVoltage { seq, v_uv } => self.set_voltage(now_us, seq, v_uv),
            Frame::Heartbeat { nonce } => Some(Frame::HeartbeatEcho { nonce }),
            // A device frame, or (on a device without LOOP) a frame of §14: unknown here.
            Frame::Id(_)
            | Frame::Ack { .. }
            | Frame::Sample(_)
            | Frame::HeartbeatEcho { .. }
            | Frame::Error { .. }
            | Frame::Caps
            | Frame::LoopParam { .. }
            | Frame::LoopStart
            | Frame::LoopAck { .. }
            | Frame::LoopStatusQuery
            | Frame::CapsInfo(_)
            | Frame::LoopSample(_)
            | Frame::LoopSampleEst(..)
            | Frame::LoopStatus(_)
            | Frame::CalGet
            | Frame::CalSet(_)
            | Frame::TestHold { .. }
            | Frame::SenseEvery { .. }
            | Frame::CalInfo(_)
            | Frame::Sense(_)
            | Frame::HoldEnd(_) => {
                let len = Frame::payload_len(frame.kind()).unwrap_or(0);
                Device::error(error_code::BAD_FRAME, frame.kind(), len as u32)
            }
        }
    }

    /// Sequence and device time from 0, 0 V, RX_ERROR cleared, the watchdog armed (START and
    /// LOOP_START).
    fn begin(&mut self, now_us: u32) {
        self.go_idle();
        self.seq = 0;
        self.t_us = 0;
        self.ticked = false;
        self.answered = false;
        self.rx_error = false;
        self.last_cmd_us = now_us;
    }

    fn set_voltage(&mut self, now_us: u32, seq: u32, v_uv: i32) -> Option<Frame> {
        if self.looping() {
            // The loop drives the output itself (§14.3).
            return Device::error(error_code::BUSY, kind::SET_VOLTAGE, 0);
        }
        if !self.streaming {
            return Device::error(error_code::NOT_STREAMING, kind::SET_VOLTAGE, seq);
        }
        // Wrapping comparisons: "not sent yet" is at or ahead of the next sequence number.
        if !self.ticked || seq.wrapping_sub(self.seq) as i32 >= 0 {
            return Device::error(error_code::BAD_SEQUENCE, kind::SET_VOLTAGE, seq);
        }
        if self.answered && (seq.wrapping_sub(self.last_answer) as i32) < 0 {
            // Overtaken by a newer answer: the newest command wins. An answer with the
            // same sequence number as the one held replaces it (the host's exit 0 V).
            return None;
        }
        let held = v_uv.clamp(self.id.v_min_uv, self.id.v_max_uv);
        self.dac_uv = held;
        self.clamped = held != v_uv;
        self.answered = true;
        self.last_answer = seq;
        self.last_cmd_us = now_us;
        self.wd_tripped = false;
        None
    }

    /// The frames of §14 sent to a device that has the extension (`quiet_us`: the host's
    /// silence before this frame, for LOOP_STATUS).
    fn on_loop_frame(&mut self, now_us: u32, quiet_us: u64, frame: &Frame) -> Option<Frame> {
        let busy = self.busy();
        let caps = self.capabilities();
        let (period_us, v_range) = (self.period_us, self.v_range());
        let lp = self.lp.as_mut()?;
        match *frame {
            Frame::Caps => caps.map(Frame::CapsInfo),
            Frame::LoopStatusQuery => Some(Frame::LoopStatus(lp.status(quiet_us))),
            Frame::LoopParam { index, value } => {
                if busy {
                    Device::error(error_code::BUSY, kind::LOOP_PARAM, 0)
                } else if lp.params.set(index, value) {
                    Some(Frame::Ack {
                        of: kind::LOOP_PARAM,
                    })
                } else {
                    Device::error(error_code::BAD_PARAM, kind::LOOP_PARAM, u32::from(index))
                }
            }
            Frame::LoopStart => {
                if busy {
                    return Device::error(error_code::BUSY, kind::LOOP_START, 0);
                }
                if period_us == 0 {
                    return Device::error(error_code::NOT_CONFIGURED, kind::LOOP_START, 0);
                }
                if let Err(index) = lp.program.start(&lp.params, period_us, v_range) {
                    return Device::error(error_code::BAD_PARAM, kind::LOOP_START, index.into());
                }
                let link_loss_s = lp
                    .params
                    .get(loop_param::LINK_LOSS_S)
                    .unwrap_or(loop_param::LINK_LOSS_DEFAULT_S);
                lp.link_loss_us = (link_loss_s * 1e6) as u64;
                lp.ring.clear(0);
                lp.has_ring = true;
                lp.looping = true;
                lp.reason = loop_reason::NONE;
                self.begin(now_us);
                Some(Frame::Ack {
                    of: kind::LOOP_START,
                })
            }
            Frame::LoopAck { next, resend } => {
                if !lp.has_ring {
                    return None;
                }
                if resend == 0 {
                    lp.ring.forget_before(next);
                    return None;
                }
                match lp.ring.rewind(next) {
                    Ok(()) => None,
                    Err(oldest) => Device::error(error_code::LOST, kind::LOOP_ACK, oldest),
                }
            }
            _ => unreachable!("on_frame hands over only the host frames of §14"),
        }
    }

    /// ±V the output reaches both ways (the loop's v_limit must be within it).
    fn v_range(&self) -> f64 {
        f64::from(self.id.v_max_uv.min(self.id.v_min_uv.saturating_neg())) * 1e-6
    }

    /// A fault the board detects (the sensor, the plant): stop streaming (or end the loop),
    /// drive 0 V and say why with a fatal ERROR (bit 7 of the code is set here).
    pub fn fault(&mut self, code: u8, detail: u32) -> Frame {
        self.end_loop(loop_reason::FAULT);
        Frame::Error {
            code: code | 0x80,
            about: 0,
            detail,
        }
    }

    /// The watchdog (v1) or the link-loss timer (a loop); call it often (the firmware's main
    /// loop, the emulator's every wake-up). Returns a fatal ERROR when the host has been silent
    /// so long that streaming, or the loop, stops.
    pub fn service(&mut self, now_us: u32) -> Option<Frame> {
        if let Some(lp) = self.lp.as_mut().filter(|l| l.looping) {
            lp.advance(now_us);
            if lp.quiet_us >= lp.link_loss_us {
                let ms = (lp.quiet_us / 1000).min(u64::from(u32::MAX)) as u32;
                self.end_loop(loop_reason::LINK_LOSS);
                return Device::error(error_code::LINK_LOSS, 0, ms);
            }
            return None;
        }
        if !self.streaming {
            return None;
        }
        let quiet = elapsed_us(now_us, self.last_cmd_us);
        if quiet >= SILENCE_STOP_US {
            self.go_idle();
            return Device::error(error_code::WATCHDOG_STOP, 0, quiet / 1000);
        }
        if quiet >= WATCHDOG_US {
            self.dac_uv = 0;
            self.clamped = false;
            self.wd_tripped = true;
        }
        None
    }

    /// Device time in 64 bits from the wrapping 32-bit clock: the sum of tick-to-tick
    /// differences, each far below 2³¹ µs. Returns whether this is sample 0.
    fn clock_tick(&mut self, now_us: u32) -> bool {
        let first = !self.ticked;
        if first {
            self.t_us = 0;
        } else {
            self.t_us += elapsed_us(now_us, self.last_tick_us) as u64;
        }
        self.ticked = true;
        self.last_tick_us = now_us;
        first
    }

    /// The sample instant: `y` is the sensor reading taken now. Streaming, returns the SAMPLE
    /// to send (or the fatal ERROR if the watchdog just stopped streaming); looping, the loop
    /// steps and its sample goes into the ring — [`Device::transmit`] sends it — and the
    /// answer is the fatal ERROR of a loop that ends at this tick. `None` when idle.
    pub fn tick(&mut self, now_us: u32, y: i32, overrange: bool) -> Option<Frame> {
        if let Some(stop) = self.service(now_us) {
            return Some(stop);
        }
        if self.looping() {
            return self.loop_tick(now_us, y, overrange);
        }
        if !self.streaming {
            return None;
        }
        let first = self.clock_tick(now_us);
        let mut st = 0u16;
        let answered_previous = self.answered && self.last_answer == self.seq.wrapping_sub(1);
        if !first && !answered_previous {
            st |= status::STALE;
        }
        if self.wd_tripped {
            st |= status::WATCHDOG;
        }
        if self.clamped {
            st |= status::CLAMPED;
        }
        if self.rx_error {
            st |= status::RX_ERROR;
            self.rx_error = false;
        }
        if overrange {
            st |= status::OVERRANGE;
        }
        let frame = Frame::Sample(SampleFrame {
            seq: self.seq,
            t_us: self.t_us,
            y,
            v_uv: self.dac_uv,
            status: st,
        });
        self.seq = self.seq.wrapping_add(1);
        Some(frame)
    }

    /// One loop tick: measure, step, drive, into the ring (§14.3).
    fn loop_tick(&mut self, now_us: u32, y: i32, overrange: bool) -> Option<Frame> {
        self.clock_tick(now_us);
        let y_mm = if overrange {
            f64::NAN
        } else {
            f64::from(y) * f64::from(self.id.y_pm_per_count) * 1e-9
        };
        let (v_min, v_max) = (self.id.v_min_uv, self.id.v_max_uv);
        let lp = self.lp.as_mut()?;
        let out = lp.program.step(y_mm);
        let v_uv = (out.v * 1e6)
            .round()
            .clamp(f64::from(v_min), f64::from(v_max)) as i32;
        let mut st = 0u16;
        for (on, bit) in [
            (out.clamped, status::CLAMPED),
            (self.rx_error, status::RX_ERROR),
            (overrange, status::OVERRANGE),
            (out.p_bound, status::P_BOUND),
            (out.above_warn, status::ABOVE_WARN),
            (lp.quiet_us > u64::from(HOST_QUIET_US), status::HOST_QUIET),
        ] {
            if on {
                st |= bit;
            }
        }
        self.rx_error = false;
        self.dac_uv = v_uv;
        let sample = SampleFrame {
            seq: self.seq,
            t_us: self.t_us,
            y,
            v_uv,
            status: st,
        };
        // θ̂ in every tenth sample (§14.1); a controller without an estimate reports zeros.
        lp.ring.push(if self.seq.is_multiple_of(10) {
            let (theta, trace_p) = out.estimate.unwrap_or(([0.0; 4], 0.0));
            Frame::LoopSampleEst(
                sample,
                LoopEstimate {
                    theta: theta.map(|t| t as f32),
                    trace_p: trace_p as f32,
                },
            )
        } else {
            Frame::LoopSample(sample)
        });
        self.seq = self.seq.wrapping_add(1);
        if out.budget_exceeded {
            self.end_loop(loop_reason::BUDGET_STOP);
            return Device::error(error_code::BUDGET_STOP, 0, 0);
        }
        None
    }

    /// The ring's samples from the cursor on that fit `room` bytes on the wire (whole frames,
    /// in order; the cursor waits for the rest). Call it at every tick and whenever the
    /// transmit buffer has room again; a device without a ring sends nothing.
    pub fn transmit(&mut self, room: usize, out: &mut Vec<Frame>) {
        if let Some(lp) = self.lp.as_mut().filter(|l| l.has_ring) {
            lp.ring.take(room, out);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn device() -> Device {
        Device::new(Identity {
            version: 1,
            firmware: [1, 0, 0],
            serial: Identity::serial_field("T"),
            max_rate_hz: 1000,
            v_min_uv: -1_000_000,
            v_max_uv: 1_000_000,
            y_pm_per_count: 1000,
        })
    }

    #[test]
    fn elapsed_handles_wrap_and_reordering() {
        assert_eq!(elapsed_us(5, u32::MAX - 4), 10);
        assert_eq!(elapsed_us(100, 200), 0);
    }

    #[test]
    fn watchdog_zeroes_then_stops() {
        let mut d = device();
        d.on_frame(0, &Frame::Hello { version: 1 });
        d.on_frame(0, &Frame::Configure { period_us: 1000 });
        d.on_frame(0, &Frame::Start);
        assert!(matches!(d.tick(0, 0, false), Some(Frame::Sample(_))));
        d.on_frame(
            500,
            &Frame::SetVoltage {
                seq: 0,
                v_uv: 2_000_000,
            },
        );
        assert_eq!(d.dac_uv(), 1_000_000, "clamped to the range");
        let Some(Frame::Sample(s)) = d.tick(1000, 0, false) else {
            panic!()
        };
        assert_eq!(s.status, status::CLAMPED);
        assert_eq!(d.service(100_499), None);
        assert_eq!(d.dac_uv(), 1_000_000);
        d.service(100_500);
        assert_eq!(d.dac_uv(), 0);
        assert!(d.watchdog_tripped());
        assert!(matches!(
            d.service(1_000_500),
            Some(Frame::Error {
                code: error_code::WATCHDOG_STOP,
                ..
            })
        ));
        assert!(!d.streaming());
        assert_eq!(d.tick(1_001_000, 0, false), None);
    }

    // ------------------------------------------------------------ the extension LOOP (§14.5)

    /// A loop that drives `y_mm` + 1 mV per step, clipped at v_limit (index 2, required), with
    /// v_warn (index 3) and a budget of index 4 steps above it.
    struct Ramp {
        n: u32,
        v_limit: f64,
        v_warn: f64,
        budget_steps: u32,
        above: u32,
    }

    impl LoopProgram for Ramp {
        fn start(&mut self, p: &LoopParams, _period_us: u32, v_range: f64) -> Result<(), u16> {
            self.v_limit = p.get(2).filter(|v| *v <= v_range).ok_or(2u16)?;
            self.v_warn = p.get(3).unwrap_or(f64::INFINITY);
            self.budget_steps = p.get(4).unwrap_or(0.0) as u32;
            (self.n, self.above) = (0, 0);
            Ok(())
        }

        fn step(&mut self, y_mm: f64) -> LoopOutput {
            self.n += 1;
            let want = if y_mm.is_finite() { y_mm } else { 0.0 } + 0.001 * f64::from(self.n);
            let v = want.min(self.v_limit);
            self.above += u32::from(v > self.v_warn);
            LoopOutput {
                v,
                clamped: v < want,
                above_warn: v > self.v_warn,
                p_bound: self.n == 3,
                budget_exceeded: self.budget_steps > 0 && self.above > self.budget_steps,
                estimate: Some(([1.0, 2.0, 3.0, f64::from(self.n)], 0.5)),
            }
        }

        fn stop(&mut self) {}
    }

    fn loop_device(ring: u32) -> Device {
        let ramp = Ramp {
            n: 0,
            v_limit: 0.0,
            v_warn: 0.0,
            budget_steps: 0,
            above: 0,
        };
        Device::with_loop(device().id, Box::new(ramp), ring)
    }

    fn ready(ring: u32) -> Device {
        let mut d = loop_device(ring);
        d.on_frame(0, &Frame::Hello { version: 1 });
        d.on_frame(0, &Frame::Configure { period_us: 1000 });
        d
    }

    fn param(d: &mut Device, index: u16, value: f64) -> Option<Frame> {
        d.on_frame(0, &Frame::LoopParam { index, value })
    }

    fn err(code: u8, about: u8, detail: u32) -> Option<Frame> {
        Device::error(code, about, detail)
    }

    /// READY with v_limit 0.5 V, LOOP_START acknowledged at `now`.
    fn looping(ring: u32, now: u32) -> Device {
        let mut d = ready(ring);
        param(&mut d, 2, 0.5);
        assert_eq!(
            d.on_frame(now, &Frame::LoopStart),
            Some(Frame::Ack {
                of: kind::LOOP_START
            })
        );
        d
    }

    fn sent(d: &mut Device, room: usize) -> Vec<(u8, u32, i32, u16)> {
        let mut out = Vec::new();
        d.transmit(room, &mut out);
        out.iter()
            .map(|f| match *f {
                Frame::LoopSample(s) | Frame::LoopSampleEst(s, _) => {
                    (f.kind(), s.seq, s.v_uv, s.status)
                }
                other => panic!("not a loop sample: {other:?}"),
            })
            .collect()
    }

    fn status(d: &mut Device, now: u32) -> LoopStatus {
        match d.on_frame(now, &Frame::LoopStatusQuery) {
            Some(Frame::LoopStatus(s)) => s,
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn a_device_without_loop_answers_the_frames_of_section_14_bad_frame() {
        let mut d = device();
        for f in [
            Frame::Caps,
            Frame::LoopStart,
            Frame::LoopStatusQuery,
            Frame::LoopParam {
                index: 0,
                value: 0.0,
            },
            Frame::LoopAck { next: 0, resend: 1 },
        ] {
            let len = Frame::payload_len(f.kind()).unwrap() as u32;
            assert_eq!(d.on_frame(0, &f), err(error_code::BAD_FRAME, f.kind(), len));
        }
        assert_eq!(d.capabilities(), None);
    }

    #[test]
    fn caps_and_loop_status_are_answered_in_any_state() {
        let mut d = loop_device(64);
        let caps = Some(Frame::CapsInfo(Capabilities {
            caps: caps::LOOP,
            ring_samples: 64,
            max_loop_rate_hz: 1000,
            n_params: loop_param::COUNT,
        }));
        assert_eq!(d.on_frame(0, &Frame::Caps), caps);
        assert_eq!(status(&mut d, 0).state, loop_state::NOT_LOOPING);
        let mut d = looping(64, 0);
        assert_eq!(d.on_frame(0, &Frame::Caps), caps);
        let s = status(&mut d, 0);
        assert_eq!((s.state, s.reason, s.next), (loop_state::LOOPING, 0, 0));
        assert_eq!(s.link_loss_ms, 60_000, "the default link loss, 60 s");
    }

    #[test]
    fn loop_param_is_stored_refused_when_unknown_and_busy_while_running() {
        let mut d = loop_device(64);
        let ack = Some(Frame::Ack {
            of: kind::LOOP_PARAM,
        });
        assert_eq!(param(&mut d, 2, 0.5), ack, "IDLE takes parameters");
        assert_eq!(
            param(&mut d, 7, 1.0),
            err(error_code::BAD_PARAM, kind::LOOP_PARAM, 7)
        );
        assert_eq!(
            param(&mut d, 85, 1.0),
            err(error_code::BAD_PARAM, kind::LOOP_PARAM, 85)
        );
        d.on_frame(0, &Frame::Configure { period_us: 1000 });
        assert_eq!(param(&mut d, 3, 0.4), ack, "READY takes parameters");
        d.on_frame(0, &Frame::Start);
        assert_eq!(
            param(&mut d, 3, 0.4),
            err(error_code::BUSY, kind::LOOP_PARAM, 0)
        );
        let mut d = looping(64, 0);
        assert_eq!(
            param(&mut d, 3, 0.4),
            err(error_code::BUSY, kind::LOOP_PARAM, 0)
        );
    }

    #[test]
    fn loop_start_needs_a_period_and_its_parameters() {
        let mut d = loop_device(64);
        param(&mut d, 2, 0.5);
        assert_eq!(
            d.on_frame(0, &Frame::LoopStart),
            err(error_code::NOT_CONFIGURED, kind::LOOP_START, 0)
        );
        let mut d = ready(64);
        assert_eq!(
            d.on_frame(0, &Frame::LoopStart),
            err(error_code::BAD_PARAM, kind::LOOP_START, 2),
            "v_limit missing"
        );
        // Beyond the device's ±1 V: refused, not clamped behind the guard's back.
        param(&mut d, 2, 1.5);
        assert_eq!(
            d.on_frame(0, &Frame::LoopStart),
            err(error_code::BAD_PARAM, kind::LOOP_START, 2)
        );
        assert!(!d.looping());
        assert_eq!(d.tick(0, 0, false), None, "nothing started");
    }

    #[test]
    fn start_and_loop_start_while_running_are_busy() {
        let mut d = looping(64, 0);
        for f in [
            Frame::LoopStart,
            Frame::Start,
            Frame::Configure { period_us: 1000 },
        ] {
            assert_eq!(d.on_frame(0, &f), err(error_code::BUSY, f.kind(), 0));
        }
        assert!(d.looping());
        let mut d = ready(64);
        param(&mut d, 2, 0.5);
        d.on_frame(0, &Frame::Start);
        assert_eq!(
            d.on_frame(0, &Frame::LoopStart),
            err(error_code::BUSY, kind::LOOP_START, 0)
        );
        assert_eq!(
            d.on_frame(0, &Frame::SetVoltage { seq: 0, v_uv: 1 }),
            err(error_code::BAD_SEQUENCE, kind::SET_VOLTAGE, 0),
            "a v1 stream runs on"
        );
    }

    #[test]
    fn looping_ticks_step_the_loop_and_send_theta_every_tenth_sample() {
        let mut d = looping(64, 5000);
        for k in 0..12u32 {
            assert_eq!(d.tick(5000 + 1000 * k, 100_000, false), None);
        }
        let got = sent(&mut d, usize::MAX);
        assert_eq!(got.len(), 12);
        for (k, &(kind_byte, seq, v_uv, _)) in got.iter().enumerate() {
            let want = if k % 10 == 0 {
                kind::LOOP_SAMPLE_EST
            } else {
                kind::LOOP_SAMPLE
            };
            assert_eq!((kind_byte, seq), (want, k as u32));
            // y = 100 000 counts × 1000 pm = 0.1 mm; the ramp adds 1 mV per step.
            assert_eq!(v_uv, 100_000 + 1000 * (k as i32 + 1));
        }
        assert_eq!(got[2].3, status::P_BOUND, "the program's bound flag");
        assert_eq!(d.dac_uv(), 112_000, "driven from the tick on");
        // v_uv is the voltage applied from the tick on: device time from 0 at LOOP_START.
        let mut out = Vec::new();
        d.on_frame(20_000, &Frame::LoopAck { next: 0, resend: 1 });
        d.transmit(usize::MAX, &mut out);
        let Frame::LoopSampleEst(s, e) = out[10] else {
            panic!("{:?}", out[10])
        };
        assert_eq!((s.seq, s.t_us), (10, 10_000));
        assert_eq!(e.theta, [1.0, 2.0, 3.0, 11.0]);
        assert_eq!(e.trace_p, 0.5);
    }

    #[test]
    fn loop_samples_flag_the_guard_the_sensor_and_a_quiet_host() {
        let mut d = ready(64);
        param(&mut d, 2, 0.0015);
        param(&mut d, 3, 0.0012);
        d.on_frame(0, &Frame::LoopStart);
        d.tick(0, 0, false);
        d.on_bad_frame();
        d.tick(1000, 0, true);
        d.tick(1_002_000, 0, false);
        let st: Vec<u16> = sent(&mut d, usize::MAX).iter().map(|s| s.3).collect();
        assert_eq!(st[0], 0);
        assert_eq!(
            st[1],
            status::RX_ERROR | status::OVERRANGE | status::ABOVE_WARN | status::CLAMPED
        );
        assert_eq!(
            st[2],
            status::HOST_QUIET | status::ABOVE_WARN | status::CLAMPED | status::P_BOUND
        );
    }

    #[test]
    fn set_voltage_while_looping_is_busy_and_stop_ends_the_loop_at_0v() {
        let mut d = looping(64, 0);
        d.tick(0, 0, false);
        assert_eq!(
            d.on_frame(10, &Frame::SetVoltage { seq: 0, v_uv: 5 }),
            err(error_code::BUSY, kind::SET_VOLTAGE, 0)
        );
        assert_eq!(d.dac_uv(), 1000);
        assert_eq!(
            d.on_frame(20, &Frame::Stop),
            Some(Frame::Ack { of: kind::STOP })
        );
        assert_eq!((d.dac_uv(), d.looping()), (0, false));
        assert_eq!(d.tick(1000, 0, false), None);
        let s = status(&mut d, 30);
        assert_eq!(
            (s.state, s.reason, s.oldest, s.next, s.link_loss_ms),
            (loop_state::ENDED, loop_reason::STOP, 0, 1, 0)
        );
        // READY: the ring is kept and a returning host fetches it; a new loop may start.
        assert_eq!(sent(&mut d, usize::MAX).len(), 1);
        assert_eq!(
            d.on_frame(40, &Frame::LoopStart),
            Some(Frame::Ack {
                of: kind::LOOP_START
            })
        );
        assert_eq!(status(&mut d, 50).next, 0, "the ring cleared");
    }

    #[test]
    fn host_frames_feed_the_link_loss_timer_and_its_silence_ends_the_loop() {
        let mut d = ready(64);
        param(&mut d, 2, 0.5);
        param(&mut d, loop_param::LINK_LOSS_S, 2.0);
        d.on_frame(0, &Frame::LoopStart);
        // Ticks every 50 ms for 6 s, the host's frames only up to 3 s: link loss at 5 s. The
        // 32-bit clock wraps on the way.
        let t0 = u32::MAX - 2_000_000;
        let mut stop = None;
        for k in 0..120u32 {
            let now = t0.wrapping_add(50_000 * k);
            if k <= 60 {
                d.on_frame(now, &Frame::Heartbeat { nonce: k });
            } else {
                // A device frame echoed back by a looped-back line is no host.
                d.on_frame(now, &Frame::Ack { of: kind::START });
            }
            if let Some(f) = d.tick(now, 0, false) {
                stop = Some((k, f));
                break;
            }
        }
        assert_eq!(
            stop,
            Some((
                100,
                Frame::Error {
                    code: error_code::LINK_LOSS,
                    about: 0,
                    detail: 2000
                }
            ))
        );
        assert_eq!((d.dac_uv(), d.looping()), (0, false));
        let s = status(&mut d, t0.wrapping_add(5_100_000));
        assert_eq!(
            (s.state, s.reason, s.link_loss_ms),
            (loop_state::ENDED, loop_reason::LINK_LOSS, 0)
        );
        assert_eq!(s.next, 100, "samples 0 … 99 taken");
    }

    #[test]
    fn the_budget_and_a_board_fault_end_the_loop_with_their_fatal_errors() {
        let mut d = ready(64);
        param(&mut d, 2, 0.5);
        param(&mut d, 3, 0.0015);
        param(&mut d, 4, 2.0);
        d.on_frame(0, &Frame::LoopStart);
        let answers: Vec<_> = (0..4u32).map(|k| d.tick(1000 * k, 0, false)).collect();
        // Above 1.5 mV from the second step on (v = 2, 3, 4 mV): the third above, at the
        // fourth step, exceeds the 2 allowed.
        assert_eq!(answers[..3], [None, None, None]);
        assert_eq!(answers[3], err(error_code::BUDGET_STOP, 0, 0));
        assert_eq!((d.dac_uv(), d.looping()), (0, false));
        assert_eq!(d.tick(4000, 0, false), None, "the loop has ended");
        assert_eq!(
            sent(&mut d, usize::MAX).len(),
            4,
            "the last sample is kept and sent"
        );
        assert_eq!(status(&mut d, 5000).reason, loop_reason::BUDGET_STOP);

        let mut d = looping(64, 0);
        d.tick(0, 0, false);
        assert_eq!(
            d.fault(0x02, 9),
            Frame::Error {
                code: 0x82,
                about: 0,
                detail: 9
            }
        );
        assert_eq!((d.dac_uv(), d.looping()), (0, false));
        assert_eq!(status(&mut d, 10).reason, loop_reason::FAULT);
    }

    #[test]
    fn the_cursor_waits_for_room_and_loop_ack_rewinds_or_says_lost() {
        let mut d = looping(4, 0);
        // A host without a ring's worth of reading: nothing fits, the loop runs on.
        for k in 0..3u32 {
            d.tick(1000 * k, 0, false);
            assert!(
                sent(&mut d, 48).is_empty(),
                "an EST (49 bytes) does not fit 48"
            );
        }
        let got = sent(&mut d, 49 + 29);
        assert_eq!(got.iter().map(|s| s.1).collect::<Vec<_>>(), [0, 1]);
        for k in 3..6u32 {
            d.tick(1000 * k, 0, false);
        }
        // Ring of 4: samples 2 … 5 held; 2 was never sent and is still next.
        assert_eq!(
            sent(&mut d, usize::MAX)
                .iter()
                .map(|s| s.1)
                .collect::<Vec<_>>(),
            [2, 3, 4, 5]
        );
        assert_eq!(
            d.on_frame(6000, &Frame::LoopAck { next: 3, resend: 1 }),
            None
        );
        assert_eq!(
            sent(&mut d, usize::MAX)
                .iter()
                .map(|s| s.1)
                .collect::<Vec<_>>(),
            [3, 4, 5]
        );
        assert_eq!(
            d.on_frame(6000, &Frame::LoopAck { next: 1, resend: 1 }),
            err(error_code::LOST, kind::LOOP_ACK, 2)
        );
        assert_eq!(
            sent(&mut d, usize::MAX)
                .iter()
                .map(|s| s.1)
                .collect::<Vec<_>>(),
            [2, 3, 4, 5]
        );
        // resend 0 forgets: the ring's span starts at `next`.
        assert_eq!(
            d.on_frame(6000, &Frame::LoopAck { next: 5, resend: 0 }),
            None
        );
        assert_eq!(status(&mut d, 6000).oldest, 5);
    }

    #[test]
    fn loop_ack_without_a_ring_is_ignored_and_hello_forgets_the_loop() {
        let mut d = ready(64);
        assert_eq!(d.on_frame(0, &Frame::LoopAck { next: 0, resend: 1 }), None);
        let mut d = looping(64, 0);
        d.tick(0, 0, false);
        assert!(matches!(
            d.on_frame(10, &Frame::Hello { version: 1 }),
            Some(Frame::Id(_))
        ));
        assert_eq!((d.dac_uv(), d.looping()), (0, false));
        assert_eq!(status(&mut d, 20).state, loop_state::NOT_LOOPING);
        assert_eq!(d.on_frame(30, &Frame::LoopAck { next: 0, resend: 1 }), None);
        assert!(sent(&mut d, usize::MAX).is_empty());
        d.on_frame(40, &Frame::Configure { period_us: 1000 });
        assert_eq!(
            d.on_frame(50, &Frame::LoopStart),
            err(error_code::BAD_PARAM, kind::LOOP_START, 2),
            "the parameters forgotten"
        );
        // START (v1) forgets a ring too.
        let mut d = looping(64, 0);
        d.tick(0, 0, false);
        d.on_frame(10, &Frame::Stop);
        d.on_frame(20, &Frame::Start);
        assert_eq!(status(&mut d, 30).state, loop_state::NOT_LOOPING);
    }

    // ----- the extension CAL (§15) -----

    use crate::plant::serial::protocol::{CalRecord, HoldEnd};
    use std::sync::{Arc, Mutex};

    /// A store that keeps what it was given, or refuses every write.
    struct Kept(Arc<Mutex<Vec<CalInfo>>>, bool);

    impl CalStore for Kept {
        fn store(&mut self, info: &CalInfo) -> Result<(), String> {
            if self.1 {
                return Err("worn out".into());
            }
            self.0.lock().unwrap().push(*info);
            Ok(())
        }
    }

    fn build_info() -> CalInfo {
        CalInfo {
            source: cal::SOURCE_BUILD,
            layout: cal::LAYOUT,
            features: cal::FEATURE_VOLTAGE | cal::FEATURE_CURRENT,
            seq: 0,
            record: CalRecord::build_default(),
        }
    }

    fn cal_device(fail: bool) -> (Device, Arc<Mutex<Vec<CalInfo>>>) {
        let kept = Arc::new(Mutex::new(Vec::new()));
        let mut id = *device().identity();
        (id.v_min_uv, id.v_max_uv) = (-1_600_000, 1_600_000);
        let d = Device::new(id).with_cal(build_info(), Box::new(Kept(kept.clone(), fail)));
        (d, kept)
    }

    fn reading() -> OutputReading {
        OutputReading {
            v_sense_uv: 7,
            i_sense_ua: -3,
            flags: 0,
        }
    }

    fn hold_frames(d: &mut Device, now: u32) -> Vec<Frame> {
        let mut out = Vec::new();
        d.service_hold(now, |_| reading(), &mut out);
        out
    }

    #[test]
    fn a_device_without_cal_answers_the_frames_of_section_15_bad_frame() {
        let mut d = device();
        for f in [
            Frame::CalGet,
            Frame::CalSet(CalRecord::build_default()),
            Frame::TestHold { v_uv: 0, ms: 10 },
            Frame::SenseEvery { every: 1 },
        ] {
            let len = Frame::payload_len(f.kind()).unwrap() as u32;
            assert_eq!(d.on_frame(0, &f), err(error_code::BAD_FRAME, f.kind(), len));
        }
        assert_eq!(d.capabilities(), None);
    }

    #[test]
    fn caps_announces_cal_and_the_record_sets_the_id() {
        let (mut d, _) = cal_device(false);
        match d.on_frame(0, &Frame::Caps) {
            Some(Frame::CapsInfo(c)) => {
                assert!(c.has_cal() && !c.has_loop());
                assert_eq!((c.ring_samples, c.max_loop_rate_hz, c.n_params), (0, 0, 0));
            }
            other => panic!("{other:?}"),
        }
        // The build's record: board.h's reach, ±1.3855 V, and its scale.
        let id = *d.identity();
        assert_eq!((id.v_min_uv, id.v_max_uv), (-1_385_526, 1_385_526));
        assert_eq!(id.y_pm_per_count, 163_810);
        assert_eq!(
            d.on_frame(0, &Frame::CalGet),
            Some(Frame::CalInfo(build_info()))
        );
    }

    #[test]
    fn cal_set_is_checked_stored_and_ends_the_session() {
        let (mut d, kept) = cal_device(false);
        d.on_frame(0, &Frame::Configure { period_us: 1000 });
        let good = CalRecord {
            stamp: 9,
            dac_zero_code: 2051,
            dac_span_uv: 2_851_000,
            y_pm_per_count: 10_000,
            ..CalRecord::build_default()
        };
        // Each bound, one past: refused naming the field's offset, nothing stored.
        for (i, f) in cal::FIELDS.iter().enumerate() {
            for v in [f.min - 1, f.max + 1] {
                let r = good.with_value(i, v);
                if r.values()[i] != v {
                    continue; // below an unsigned field's 0: not expressible
                }
                assert_eq!(
                    d.on_frame(0, &Frame::CalSet(r)),
                    err(error_code::BAD_VALUE, kind::CAL_SET, f.offset),
                    "{}",
                    f.name
                );
            }
        }
        assert!(kept.lock().unwrap().is_empty());
        assert_eq!(d.period_us(), 1000);
        assert_eq!(
            d.on_frame(0, &Frame::CalSet(good)),
            Some(Frame::Ack { of: kind::CAL_SET })
        );
        let info = d.cal_info().unwrap();
        assert_eq!(
            (info.source, info.seq, info.record),
            (cal::SOURCE_FLASH, 1, good)
        );
        assert_eq!(kept.lock().unwrap().as_slice(), &[info]);
        // Session ended: START is NOT_CONFIGURED; the ID follows the record.
        assert_eq!(
            d.on_frame(0, &Frame::Start),
            err(error_code::NOT_CONFIGURED, kind::START, 0)
        );
        let id = *d.identity();
        assert_eq!(
            (id.v_min_uv, id.v_max_uv),
            good.range_uv((-1_600_000, 1_600_000))
        );
        assert_eq!(id.y_pm_per_count, 10_000);
        d.on_frame(0, &Frame::CalSet(good));
        assert_eq!(d.cal_info().unwrap().seq, 2);
        // Busy while streaming.
        d.on_frame(0, &Frame::Configure { period_us: 1000 });
        d.on_frame(0, &Frame::Start);
        assert_eq!(
            d.on_frame(0, &Frame::CalSet(good)),
            err(error_code::BUSY, kind::CAL_SET, 0)
        );
        assert_eq!(
            d.on_frame(0, &Frame::TestHold { v_uv: 0, ms: 10 }),
            err(error_code::BUSY, kind::TEST_HOLD, 0)
        );
        assert!(d.streaming());
    }

    #[test]
    fn a_failed_write_is_flash_failed_and_changes_nothing() {
        let (mut d, _) = cal_device(true);
        d.on_frame(0, &Frame::Configure { period_us: 1000 });
        let r = CalRecord {
            dac_zero_code: 2000,
            ..CalRecord::build_default()
        };
        assert_eq!(
            d.on_frame(0, &Frame::CalSet(r)),
            err(error_code::FLASH_FAILED, kind::CAL_SET, 0)
        );
        assert_eq!(d.cal_info(), Some(build_info()));
        assert_eq!(d.period_us(), 1000);
    }

    #[test]
    fn test_hold_refuses_what_it_cannot_do_and_never_clamps() {
        let (mut d, _) = cal_device(false);
        let (lo, hi) = (d.identity().v_min_uv, d.identity().v_max_uv);
        for (v_uv, ms, detail) in [
            (hi + 1, 100, 1),
            (lo - 1, 100, 1),
            (0, 0, 5),
            (0, 5001, 5),
            (hi + 1, 5001, 1),
        ] {
            assert_eq!(
                d.on_frame(0, &Frame::TestHold { v_uv, ms }),
                err(error_code::BAD_VALUE, kind::TEST_HOLD, detail)
            );
            assert!(!d.holding());
            assert_eq!(d.dac_uv(), 0);
        }
        assert_eq!(
            d.on_frame(0, &Frame::SenseEvery { every: 1001 }),
            err(error_code::BAD_VALUE, kind::SENSE_EVERY, 1)
        );
    }

    #[test]
    fn a_hold_reports_every_10_ms_and_ends_at_its_time_at_0v() {
        let (mut d, _) = cal_device(false);
        let t0 = u32::MAX - 50_000; // across the clock's wrap
        assert_eq!(
            d.on_frame(
                t0,
                &Frame::TestHold {
                    v_uv: 10_000,
                    ms: 300
                }
            ),
            Some(Frame::Ack {
                of: kind::TEST_HOLD
            })
        );
        let mut reports = Vec::new();
        let mut end = None;
        for ms in 0..=310u32 {
            let now = t0.wrapping_add(ms * 1000);
            if ms % 100 == 50 {
                assert_eq!(
                    d.on_frame(now, &Frame::Heartbeat { nonce: ms }),
                    Some(Frame::HeartbeatEcho { nonce: ms })
                );
            }
            for f in hold_frames(&mut d, now) {
                match f {
                    Frame::Sense(s) => reports.push((ms, s)),
                    Frame::HoldEnd(h) => end = Some((ms, h)),
                    other => panic!("{other:?}"),
                }
            }
            // On the actuator after the on-sequence, until the limit, never after.
            let want = if (5..300).contains(&ms) { 10_000 } else { 0 };
            assert_eq!(d.dac_uv(), want, "at {ms} ms");
        }
        assert_eq!(reports.len(), 30);
        for (n, (ms, s)) in reports.iter().enumerate() {
            assert_eq!(
                (s.origin, s.seq, *ms),
                (cal::ORIGIN_HOLD, n as u32, 10 * n as u32)
            );
            assert_eq!(s.elapsed_us, 10_000 * n as u32);
            assert_eq!((s.v_sense_uv, s.i_sense_ua), (7, -3));
            let v = if n == 0 { 0 } else { 10_000 };
            assert_eq!(s.v_cmd_uv, v);
            assert_eq!(i64::from(s.dac_code), CalRecord::build_default().code(v));
        }
        let (at, h) = end.expect("HOLD_END");
        assert_eq!(
            (at, h.reason, h.about, h.elapsed_us),
            (300, cal::hold_end::TIME, 0, 300_000)
        );
        assert!(!d.holding());
        assert!(hold_frames(&mut d, t0.wrapping_add(400_000)).is_empty());
    }

    #[test]
    fn silence_or_any_frame_but_heartbeat_ends_a_hold_first() {
        let (mut d, _) = cal_device(false);
        d.on_frame(
            0,
            &Frame::TestHold {
                v_uv: 20_000,
                ms: 2000,
            },
        );
        // 250 ms of silence.
        let mut end = None;
        for ms in 0..=260u32 {
            for f in hold_frames(&mut d, ms * 1000) {
                if let Frame::HoldEnd(h) = f {
                    end = Some((ms, h));
                }
            }
        }
        assert_eq!(
            end.map(|(ms, h)| (ms, h.reason)),
            Some((250, cal::hold_end::SILENCE))
        );
        assert_eq!(d.dac_uv(), 0);
        // A frame ends it, HOLD_END before the frame's own answer; a new hold may follow.
        for (frame, answer) in [
            (Frame::CalGet, Some(Frame::CalInfo(build_info()))),
            (Frame::Stop, Some(Frame::Ack { of: kind::STOP })),
            (
                Frame::TestHold { v_uv: 0, ms: 5 },
                Some(Frame::Ack {
                    of: kind::TEST_HOLD,
                }),
            ),
        ] {
            d.on_frame(
                0,
                &Frame::TestHold {
                    v_uv: 20_000,
                    ms: 2000,
                },
            );
            hold_frames(&mut d, 100_000);
            assert_eq!(d.dac_uv(), 20_000);
            assert_eq!(d.on_frame(120_000, &frame), answer);
            let mut before = Vec::new();
            d.take_before(&mut before);
            assert_eq!(
                before,
                vec![Frame::HoldEnd(HoldEnd {
                    reason: cal::hold_end::FRAME,
                    about: frame.kind(),
                    elapsed_us: 120_000,
                })]
            );
            d.on_frame(0, &Frame::Hello { version: 1 });
            d.take_before(&mut Vec::new());
        }
        // A malformed frame too; line noise does not.
        d.on_frame(
            0,
            &Frame::TestHold {
                v_uv: 20_000,
                ms: 2000,
            },
        );
        d.on_bad_frame();
        assert!(d.holding());
        assert_eq!(d.on_malformed(0x7E, 3), err(error_code::BAD_FRAME, 0x7E, 3));
        let mut before = Vec::new();
        d.take_before(&mut before);
        assert!(matches!(
            before[..],
            [Frame::HoldEnd(HoldEnd {
                reason: cal::hold_end::FRAME,
                about: 0x7E,
                ..
            })]
        ));
        assert!(!d.holding());
    }

    #[test]
    fn sense_every_asks_for_stream_readbacks_and_hello_turns_it_off() {
        let (mut d, _) = cal_device(false);
        d.on_frame(0, &Frame::Configure { period_us: 1000 });
        assert!(!d.sense_due(0));
        assert_eq!(
            d.on_frame(0, &Frame::SenseEvery { every: 10 }),
            Some(Frame::Ack {
                of: kind::SENSE_EVERY
            })
        );
        assert!(!d.sense_due(0), "not streaming");
        d.on_frame(0, &Frame::Start);
        let due: Vec<u32> = (0..35).filter(|&q| d.sense_due(q)).collect();
        assert_eq!(due, vec![0, 10, 20, 30]);
        match d.stream_sense(20, reading()) {
            Some(Frame::Sense(s)) => {
                assert_eq!((s.origin, s.seq, s.elapsed_us), (cal::ORIGIN_STREAM, 20, 0))
            }
            other => panic!("{other:?}"),
        }
        d.on_frame(0, &Frame::Hello { version: 1 });
        d.on_frame(0, &Frame::Configure { period_us: 1000 });
        d.on_frame(0, &Frame::Start);
        assert!(!d.sense_due(0));
    }
}
