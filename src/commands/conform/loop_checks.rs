//! The checks of the extension LOOP (docs/protocol.md §14), run when CAPS_INFO announces it;
//! each SKIPs on a device without it. Their loop is a PID on a zero reference with a gain of
//! 0.01 V/mm behind a 50 mV guard: what they drive is harmless with an actuator mounted.

use std::time::{Duration, Instant};

use anyhow::{bail, Result};

use super::{expect_error, Cx, Verdict, Verdict::*};
use crate::plant::serial::protocol::{
    error_code, kind, loop_reason, loop_state, Capabilities, Frame, LoopStatus, SampleFrame,
};

/// The guard of the checks' loop, V.
const V_LIMIT: f64 = 0.05;
/// Link loss of the checks' loop, s.
const LINK_LOSS_S: f64 = 5.0;
/// The host's LOOP_ACK interval (§14.4: at least every 50 ms).
const ACK_EVERY: Duration = Duration::from_millis(40);

const NO_LOOP: &str = "device has no LOOP capability";

/// The parameters of the checks' loop at `rate_hz` (filters below a quarter of the rate).
fn params(rate_hz: f64) -> Vec<(u16, f64)> {
    let corner = (rate_hz / 4.0).min(30.0);
    vec![
        (0, 1.0),
        (1, corner),
        (2, V_LIMIT),
        (3, V_LIMIT),
        (4, 0.0),
        (5, LINK_LOSS_S),
        (10, 1.0),
        (11, 1.5),
        (12, 4.0),
        (13, 4.0),
        (40, 0.01),
        (41, 0.0),
        (42, 0.0),
        (43, corner.min(10.0)),
        (60, 1.0),
        (61, 0.0),
        (62, 0.0),
        (63, 0.0),
    ]
}

fn sample_of(f: &Frame) -> Option<SampleFrame> {
    match *f {
        Frame::LoopSample(s) | Frame::LoopSampleEst(s, _) => Some(s),
        _ => None,
    }
}

impl Cx {
    /// CAPS_INFO of a new session, `None` for a device without LOOP (BAD_FRAME, or nothing).
    fn caps(&mut self) -> Result<Option<Capabilities>> {
        self.link.hello(Duration::from_secs(2))?;
        self.link.send(&Frame::Caps)?;
        Ok(match self.loop_answer(Duration::from_millis(500))? {
            Some(Frame::CapsInfo(c)) if c.has_loop() => Some(c),
            _ => None,
        })
    }

    /// The first frame that is no (loop) sample within `d`.
    fn loop_answer(&mut self, d: Duration) -> Result<Option<Frame>> {
        let until = Instant::now() + d;
        while let Some((f, _)) = self.link.recv(until)? {
            if sample_of(&f).is_none() && !matches!(f, Frame::Sample(_)) {
                return Ok(Some(f));
            }
        }
        Ok(None)
    }

    /// A frame, then its answer (resent once after 200 ms without one, as the host does).
    fn ask(&mut self, f: &Frame) -> Result<Option<Frame>> {
        for _ in 0..2 {
            self.link.send(f)?;
            if let Some(a) = self.loop_answer(Duration::from_millis(200))? {
                return Ok(Some(a));
            }
        }
        Ok(None)
    }

    /// HELLO, CONFIGURE, the checks' parameters, each acknowledged.
    fn loop_ready(&mut self) -> Result<()> {
        self.link.hello(Duration::from_secs(2))?;
        let period_us = self.period_us;
        match self.ask(&Frame::Configure { period_us })? {
            Some(Frame::Ack { of }) if of == kind::CONFIGURE => {}
            other => bail!("CONFIGURE {period_us} answered with {other:?}"),
        }
        for (index, value) in params(1e6 / f64::from(period_us)) {
            match self.ask(&Frame::LoopParam { index, value })? {
                Some(Frame::Ack { of }) if of == kind::LOOP_PARAM => {}
                other => bail!("LOOP_PARAM {index} = {value} answered with {other:?}"),
            }
        }
        Ok(())
    }

    /// [`Cx::loop_ready`] and LOOP_START, acknowledged.
    fn loop_session(&mut self) -> Result<()> {
        self.loop_ready()?;
        match self.ask(&Frame::LoopStart)? {
            Some(Frame::Ack { of }) if of == kind::LOOP_START => Ok(()),
            other => bail!("LOOP_START answered with {other:?}"),
        }
    }

    /// Loop frames for `d`, acknowledged every 40 ms (with `ack`; without, LOOP_ACK (0, 0)
    /// feeds the link-loss timer and the device forgets nothing); other frames go to
    /// `others`.
    fn loop_read(&mut self, d: Duration, ack: bool, others: &mut Vec<Frame>) -> Result<Vec<Frame>> {
        let end = Instant::now() + d;
        let mut got: Vec<Frame> = Vec::new();
        let mut next_ack = Instant::now() + ACK_EVERY;
        loop {
            let until = end.min(next_ack);
            match self.link.recv(until)? {
                Some((f, _)) if sample_of(&f).is_some() => got.push(f),
                Some((f, _)) => others.push(f),
                None if Instant::now() >= end => return Ok(got),
                None => {}
            }
            if Instant::now() >= next_ack {
                let last = got.last().and_then(sample_of).filter(|_| ack);
                let next = last.map_or(0, |s| s.seq.wrapping_add(1));
                self.link.send(&Frame::LoopAck { next, resend: 0 })?;
                next_ack = Instant::now() + ACK_EVERY;
            }
        }
    }

    fn loop_status(&mut self) -> Result<LoopStatus> {
        match self.ask(&Frame::LoopStatusQuery)? {
            Some(Frame::LoopStatus(s)) => Ok(s),
            other => bail!("LOOP_STATUS? answered with {other:?}"),
        }
    }

    /// STOP, answered (samples on the way are passed over).
    fn loop_stop(&mut self) -> Result<Option<Frame>> {
        self.ask(&Frame::Stop)
    }
}

pub(super) fn check_caps_info(cx: &mut Cx) -> Result<Verdict> {
    let Some(c) = cx.caps()? else {
        return Ok(Skip(NO_LOOP.into()));
    };
    let mut bad = Vec::new();
    if c.max_loop_rate_hz < 20 {
        bad.push(format!("max_loop_rate_hz {} below 20", c.max_loop_rate_hz));
    }
    if u64::from(c.ring_samples) < 5 * u64::from(c.max_loop_rate_hz) {
        bad.push(format!(
            "a ring of {} samples holds less than 5 s at {} Hz",
            c.ring_samples, c.max_loop_rate_hz
        ));
    }
    if c.n_params == 0 {
        bad.push("n_params 0".into());
    }
    Ok(if bad.is_empty() {
        Pass(format!(
            "LOOP, a ring of {} samples ({:.1} s at {} Hz), {} parameters",
            c.ring_samples,
            f64::from(c.ring_samples) / f64::from(c.max_loop_rate_hz),
            c.max_loop_rate_hz,
            c.n_params
        ))
    } else {
        Fail(bad.join("; "))
    })
}

pub(super) fn check_loop_param(cx: &mut Cx) -> Result<Verdict> {
    if cx.caps()?.is_none() {
        return Ok(Skip(NO_LOOP.into()));
    }
    let mut bad = Vec::new();
    match cx.ask(&Frame::LoopParam {
        index: 2,
        value: V_LIMIT,
    })? {
        Some(Frame::Ack { of }) if of == kind::LOOP_PARAM => {}
        other => bad.push(format!(
            "a known index (2, v_limit) answered with {other:?}"
        )),
    }
    let a = cx.ask(&Frame::LoopParam {
        index: 7,
        value: 1.0,
    })?;
    bad.extend(
        expect_error(a, error_code::BAD_PARAM, kind::LOOP_PARAM, Some(7))
            .map(|w| format!("an unknown index (7): {w}")),
    );
    Ok(if bad.is_empty() {
        Pass("a known index ACKed, an unknown one (7) BAD_PARAM naming it".into())
    } else {
        Fail(bad.join("; "))
    })
}

pub(super) fn check_loop_start_refused(cx: &mut Cx) -> Result<Verdict> {
    if cx.caps()?.is_none() {
        return Ok(Skip(NO_LOOP.into()));
    }
    let period_us = cx.period_us;
    match cx.ask(&Frame::Configure { period_us })? {
        Some(Frame::Ack { of }) if of == kind::CONFIGURE => {}
        other => bail!("CONFIGURE {period_us} answered with {other:?}"),
    }
    let mut bad = Vec::new();
    let a = cx.ask(&Frame::LoopStart)?;
    bad.extend(
        expect_error(a, error_code::BAD_PARAM, kind::LOOP_START, None)
            .map(|w| format!("LOOP_START without parameters: {w}")),
    );
    let after = cx.link.collect(cx.grace())?;
    if after.iter().any(|f| sample_of(f).is_some()) {
        bad.push("loop samples after a refused LOOP_START".into());
    }
    Ok(if bad.is_empty() {
        Pass("LOOP_START without parameters: BAD_PARAM, nothing starts".into())
    } else {
        Fail(bad.join("; "))
    })
}

/// Loop samples in order: each at its wrapping sequence number, EST exactly every tenth,
/// within the guard and the device-time rule; what is wrong, if anything.
fn judge_run(frames: &[Frame], period_us: u32) -> Vec<String> {
    let mut bad = Vec::new();
    let mut prev: Option<SampleFrame> = None;
    for f in frames {
        let s = sample_of(f).expect("loop samples only");
        let want = prev.map_or(0, |p| p.seq.wrapping_add(1));
        if s.seq != want {
            bad.push(format!("sample {} where {want} was due", s.seq));
            break;
        }
        let est = matches!(f, Frame::LoopSampleEst(..));
        if est != s.seq.is_multiple_of(10) {
            bad.push(format!(
                "sample {}: θ̂ {}",
                s.seq,
                if est { "not due" } else { "missing" }
            ));
        }
        if f64::from(s.v_uv.unsigned_abs()) > V_LIMIT * 1e6 + 0.5 {
            bad.push(format!(
                "sample {}: {} µV beyond ±{V_LIMIT} V",
                s.seq, s.v_uv
            ));
        }
        match prev {
            None if s.t_us != 0 => bad.push(format!("sample 0 at t_us {}", s.t_us)),
            Some(p) => bad.extend(super::time_rule(&p, &s, period_us)),
            None => {}
        }
        prev = Some(s);
        if bad.len() > 3 {
            break;
        }
    }
    bad
}

pub(super) fn check_loop_run(cx: &mut Cx) -> Result<Verdict> {
    if cx.caps()?.is_none() {
        return Ok(Skip(NO_LOOP.into()));
    }
    cx.loop_session()?;
    let mut others = Vec::new();
    let frames = cx.loop_read(Duration::from_secs(1), true, &mut others)?;
    cx.loop_stop()?;
    let mut bad = judge_run(&frames, cx.period_us);
    let want = 1_000_000 / cx.period_us as usize;
    if frames.len() < want * 9 / 10 {
        bad.push(format!(
            "{} samples in 1 s at {} µs",
            frames.len(),
            cx.period_us
        ));
    }
    if let Some(e) = others.iter().find(|f| matches!(f, Frame::Error { .. })) {
        bad.push(format!("while looping: {e:?}"));
    }
    Ok(if bad.is_empty() {
        Pass(format!(
            "{} samples in 1 s in order from 0, θ̂ every tenth, within ±{V_LIMIT} V and the \
             device-time rule",
            frames.len()
        ))
    } else {
        Fail(bad.join("; "))
    })
}

pub(super) fn check_loop_stop(cx: &mut Cx) -> Result<Verdict> {
    if cx.caps()?.is_none() {
        return Ok(Skip(NO_LOOP.into()));
    }
    cx.loop_session()?;
    let mut others = Vec::new();
    cx.loop_read(Duration::from_millis(200), true, &mut others)?;
    let mut bad = Vec::new();
    match cx.loop_stop()? {
        Some(Frame::Ack { of }) if of == kind::STOP => {}
        other => bad.push(format!("STOP while looping answered with {other:?}")),
    }
    let s1 = cx.loop_status()?;
    if (s1.state, s1.reason) != (loop_state::ENDED, loop_reason::STOP) {
        bad.push(format!(
            "after STOP, LOOP_STATUS state {} reason {} (want 2, STOP)",
            s1.state,
            loop_reason::name(s1.reason)
        ));
    }
    // The loop no longer ticks: no sample is taken after the STOP (the ring's tail may
    // still come).
    let tail = cx.link.collect(cx.grace())?;
    let s2 = cx.loop_status()?;
    if s2.next != s1.next {
        bad.push(format!(
            "samples still taken after STOP ({} then {})",
            s1.next, s2.next
        ));
    }
    if let Some(s) = tail
        .iter()
        .filter_map(sample_of)
        .find(|s| (s.seq.wrapping_sub(s1.next) as i32) >= 0)
    {
        bad.push(format!(
            "sample {} sent, taken after STOP (next was {})",
            s.seq, s1.next
        ));
    }
    Ok(if bad.is_empty() {
        Pass(format!(
            "STOP acknowledged; the loop ended (reason STOP) at sample {}, no sample taken after",
            s1.next
        ))
    } else {
        Fail(bad.join("; "))
    })
}

pub(super) fn check_loop_resend(cx: &mut Cx) -> Result<Verdict> {
    if cx.caps()?.is_none() {
        return Ok(Skip(NO_LOOP.into()));
    }
    cx.loop_session()?;
    let mut others = Vec::new();
    // Not acknowledged: a sample acknowledged may be forgotten (and a resend is then LOST).
    let first = cx.loop_read(Duration::from_millis(300), false, &mut others)?;
    let from = 5u32;
    if first.len() < 30 {
        cx.loop_stop()?;
        bail!("only {} loop samples in 300 ms", first.len());
    }
    cx.link.send(&Frame::LoopAck {
        next: from,
        resend: 1,
    })?;
    let again = cx.loop_read(Duration::from_millis(200), false, &mut others)?;
    cx.loop_stop()?;
    let mut bad = Vec::new();
    // Among what comes after the resend, the run from `from` on: the same bytes.
    let start = again
        .iter()
        .position(|f| sample_of(f).is_some_and(|s| s.seq == from));
    let Some(start) = start else {
        return Ok(Fail(format!(
            "no sample {from} again after LOOP_ACK ({from}, resend)"
        )));
    };
    for (k, f) in again[start..].iter().take(20).enumerate() {
        let seq = from + k as u32;
        let Some(old) = first
            .iter()
            .find(|o| sample_of(o).is_some_and(|s| s.seq == seq))
        else {
            bad.push(format!("sample {seq} came only the second time"));
            break;
        };
        if f.to_wire() != old.to_wire() {
            bad.push(format!(
                "sample {seq} differs the second time: {f:?} after {old:?}"
            ));
            break;
        }
    }
    if let Some(e) = others.iter().find(|f| matches!(f, Frame::Error { .. })) {
        bad.push(format!("while looping: {e:?}"));
    }
    Ok(if bad.is_empty() {
        Pass(format!(
            "LOOP_ACK ({from}, resend): samples {from} … {} again, byte-identical",
            from + 19
        ))
    } else {
        Fail(bad.join("; "))
    })
}

pub(super) fn check_loop_status(cx: &mut Cx) -> Result<Verdict> {
    if cx.caps()?.is_none() {
        return Ok(Skip(NO_LOOP.into()));
    }
    let idle = cx.loop_status()?;
    cx.loop_session()?;
    let mut others = Vec::new();
    let got = cx.loop_read(Duration::from_millis(200), true, &mut others)?;
    let s = cx.loop_status()?;
    cx.loop_stop()?;
    let mut bad = Vec::new();
    if idle.state != loop_state::NOT_LOOPING {
        bad.push(format!("after HELLO, state {} (want 0)", idle.state));
    }
    let last = got.last().and_then(sample_of).map_or(0, |l| l.seq);
    if (s.state, s.reason) != (loop_state::LOOPING, loop_reason::NONE) {
        bad.push(format!(
            "looping, state {} reason {} (want 1, 0)",
            s.state, s.reason
        ));
    }
    if (s.next.wrapping_sub(last) as i32) <= 0 || (s.next.wrapping_sub(s.oldest) as i32) < 0 {
        bad.push(format!(
            "ring span {} … {} after sample {last} was received",
            s.oldest, s.next
        ));
    }
    let full_ms = (LINK_LOSS_S * 1000.0) as u32;
    if s.link_loss_ms == 0 || s.link_loss_ms > full_ms {
        bad.push(format!(
            "link_loss_ms {} with link_loss_s {LINK_LOSS_S}",
            s.link_loss_ms
        ));
    }
    Ok(if bad.is_empty() {
        Pass(format!(
            "not looping after HELLO; looping: ring {} … {}, {} ms to link loss",
            s.oldest, s.next, s.link_loss_ms
        ))
    } else {
        Fail(bad.join("; "))
    })
}
