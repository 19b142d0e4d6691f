//! The checks of the extension CAL (docs/protocol.md §15), run when CAPS_INFO announces it;
//! each SKIPs on a device without it. Their holds are 10 mV (or less, within the range): harmless
//! with an actuator mounted. `cal-set` writes the record it read back to the device, with a new
//! stamp: one flash record on a board.

use std::time::{Duration, Instant};

use anyhow::{bail, Result};

use super::{expect_error, Cx, Verdict, Verdict::*};
use crate::plant::serial::protocol::{
    cal, kind, CalInfo, CalRecord, Frame, HoldEnd, SampleFrame, Sense,
};

const NO_CAL: &str = "device has no CAL capability";
/// The checks' hold voltage, µV.
const HOLD_UV: i32 = 10_000;
/// How long a CAL_SET may take to be acknowledged (§15.6: 4 s for a flash erase, and margin).
const CAL_SET_WAIT: Duration = Duration::from_secs(5);

/// A SENSE reading is plausible: the voltage within 20 mV + 5 % of the command, the current
/// within ±250 mA (beyond the stage's current limit); a channel not measured passes.
fn implausible(s: &Sense) -> Option<String> {
    if s.v_sense_uv != cal::NOT_MEASURED {
        let tol = 20_000.0 + 0.05 * f64::from(s.v_cmd_uv).abs();
        if (f64::from(s.v_sense_uv) - f64::from(s.v_cmd_uv)).abs() > tol {
            return Some(format!(
                "SENSE {}: v_sense_uv {} is not within {tol:.0} µV of v_cmd_uv {}",
                s.seq, s.v_sense_uv, s.v_cmd_uv
            ));
        }
    }
    if s.i_sense_ua != cal::NOT_MEASURED && s.i_sense_ua.unsigned_abs() > 250_000 {
        return Some(format!(
            "SENSE {}: i_sense_ua {} beyond ±250 mA",
            s.seq, s.i_sense_ua
        ));
    }
    None
}

/// What a hold showed: its SENSE reports, HOLD_END with the host's time since the ACK, the
/// other frames.
type HoldSeen = (Vec<Sense>, Option<(HoldEnd, Duration)>, Vec<Frame>);

impl Cx {
    /// A new session and CAPS: whether CAPS_INFO announces CAL.
    fn has_cal(&mut self) -> Result<bool> {
        self.link.hello(Duration::from_secs(2))?;
        self.link.send(&Frame::Caps)?;
        Ok(matches!(
            self.cal_answer(Duration::from_millis(500))?,
            Some(Frame::CapsInfo(c)) if c.has_cal()
        ))
    }

    /// The first frame within `d` that is no sample and no SENSE.
    fn cal_answer(&mut self, d: Duration) -> Result<Option<Frame>> {
        let until = Instant::now() + d;
        while let Some((f, _)) = self.link.recv(until)? {
            if !matches!(
                f,
                Frame::Sample(_)
                    | Frame::LoopSample(_)
                    | Frame::LoopSampleEst(..)
                    | Frame::Sense(_)
            ) {
                return Ok(Some(f));
            }
        }
        Ok(None)
    }

    fn cal_ask(&mut self, f: &Frame) -> Result<Option<Frame>> {
        self.link.send(f)?;
        self.cal_answer(Duration::from_millis(500))
    }

    fn cal_get(&mut self) -> Result<CalInfo> {
        match self.cal_ask(&Frame::CalGet)? {
            Some(Frame::CalInfo(i)) => Ok(i),
            other => bail!("CAL_GET answered with {other:?}"),
        }
    }

    fn configure(&mut self) -> Result<()> {
        let period_us = self.period_us;
        match self.cal_ask(&Frame::Configure { period_us })? {
            Some(Frame::Ack { of }) if of == kind::CONFIGURE => Ok(()),
            other => bail!("CONFIGURE {period_us} answered with {other:?}"),
        }
    }

    /// The checks' hold voltage, within the range.
    fn hold_uv(&self) -> i32 {
        HOLD_UV.min(self.id().v_max_uv)
    }

    /// TEST_HOLD (v, ms) acknowledged; then every frame until HOLD_END or `within`, sending
    /// HEARTBEAT every 100 ms when `heartbeat`, and `then` once after `at` (a frame that ends
    /// the hold). Returns the SENSE reports, HOLD_END with its host time since the ACK, and
    /// the other frames.
    fn hold(
        &mut self,
        v_uv: i32,
        ms: u32,
        heartbeat: bool,
        then: Option<(Duration, Frame)>,
        within: Duration,
    ) -> Result<HoldSeen> {
        self.link.send(&Frame::TestHold { v_uv, ms })?;
        let acked = loop {
            match self
                .link
                .recv(Instant::now() + Duration::from_millis(500))?
            {
                Some((Frame::Ack { of }, at)) if of == kind::TEST_HOLD => break at,
                Some((Frame::Sense(_), _)) => bail!("a SENSE before the ACK of TEST_HOLD"),
                Some((Frame::Sample(_), _)) => {}
                other => bail!(
                    "TEST_HOLD ({v_uv} µV, {ms} ms) answered with {:?}",
                    other.map(|o| o.0)
                ),
            }
        };
        let (mut senses, mut others) = (Vec::new(), Vec::new());
        let end = acked + within;
        let mut beat = acked + Duration::from_millis(100);
        let mut then = then;
        let mut nonce = 0xCA1_0000u32;
        loop {
            let mut until = if heartbeat { end.min(beat) } else { end };
            if let Some((at, _)) = &then {
                until = until.min(acked + *at);
            }
            match self.link.recv(until)? {
                Some((Frame::Sense(s), _)) => senses.push(s),
                Some((Frame::HoldEnd(h), at)) => {
                    others.extend(self.link.collect(Duration::from_millis(100))?);
                    return Ok((
                        senses,
                        Some((h, at.saturating_duration_since(acked))),
                        others,
                    ));
                }
                Some((f, _)) => others.push(f),
                None if Instant::now() >= end => return Ok((senses, None, others)),
                None => {}
            }
            let now = Instant::now();
            if heartbeat && now >= beat {
                nonce += 1;
                self.link.send(&Frame::Heartbeat { nonce })?;
                beat = now + Duration::from_millis(100);
            }
            if let Some((at, f)) = then.take() {
                if now >= acked + at {
                    self.link.send(&f)?;
                } else {
                    then = Some((at, f));
                }
            }
        }
    }
}

pub(super) fn check_cal_info(cx: &mut Cx) -> Result<Verdict> {
    if !cx.has_cal()? {
        return Ok(Skip(NO_CAL.into()));
    }
    let i = cx.cal_get()?;
    let mut bad = Vec::new();
    if i.layout != cal::LAYOUT {
        bad.push(format!(
            "layout {} (this host knows {})",
            i.layout,
            cal::LAYOUT
        ));
    }
    match i.source {
        cal::SOURCE_BUILD if i.seq != 0 => bad.push(format!("source build with seq {}", i.seq)),
        cal::SOURCE_BUILD | cal::SOURCE_FLASH => {}
        other => bad.push(format!("source {other} (0 build or 1 flash)")),
    }
    if let Some(f) = i.record.first_out_of_bounds() {
        bad.push(format!(
            "{} out of its bounds {} … {}",
            f.name, f.min, f.max
        ));
    }
    Ok(if bad.is_empty() {
        Pass(format!(
            "record from {}{}, features {:#04x}",
            if i.source == cal::SOURCE_FLASH {
                "flash"
            } else {
                "the build"
            },
            if i.seq > 0 {
                format!(" (seq {})", i.seq)
            } else {
                String::new()
            },
            i.features
        ))
    } else {
        Fail(bad.join("; "))
    })
}

pub(super) fn check_cal_set(cx: &mut Cx) -> Result<Verdict> {
    if !cx.has_cal()? {
        return Ok(Skip(NO_CAL.into()));
    }
    let before = cx.cal_get()?;
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(1, |d| d.as_secs() as u32);
    let record = CalRecord {
        stamp: if stamp == before.record.stamp {
            stamp ^ 1
        } else {
            stamp
        },
        ..before.record
    };
    cx.link.send(&Frame::CalSet(record))?;
    match cx.cal_answer(CAL_SET_WAIT)? {
        Some(Frame::Ack { of }) if of == kind::CAL_SET => {}
        other => {
            return Ok(Fail(format!(
                "CAL_SET of the record read answered with {other:?}"
            )))
        }
    }
    let mut bad = Vec::new();
    bad.extend(
        expect_error(
            cx.cal_ask(&Frame::Start)?,
            crate::plant::serial::protocol::error_code::NOT_CONFIGURED,
            kind::START,
            None,
        )
        .map(|e| format!("after CAL_SET the session must end (START: NOT_CONFIGURED): {e}")),
    );
    let after = cx.cal_get()?;
    let want_seq = if before.source == cal::SOURCE_FLASH {
        before.seq.wrapping_add(1)
    } else {
        1
    };
    if after.source != cal::SOURCE_FLASH || after.seq != want_seq || after.record != record {
        bad.push(format!(
            "CAL_GET after CAL_SET: source {}, seq {} (want 1 and {want_seq}), record {}",
            after.source,
            after.seq,
            if after.record == record {
                "as sent"
            } else {
                "not as sent"
            }
        ));
    }
    let id = cx.link.hello(Duration::from_secs(2))?;
    cx.id = Some(id);
    let (lo, hi) = record.range_uv((i32::MIN, i32::MAX));
    if id.v_min_uv < lo || id.v_max_uv > hi || id.v_min_uv > 0 || id.v_max_uv < 0 {
        bad.push(format!(
            "the new ID's range {} … {} µV is not within the record's {lo} … {hi} µV",
            id.v_min_uv, id.v_max_uv
        ));
    }
    if id.y_pm_per_count != record.y_pm_per_count {
        bad.push(format!(
            "the new ID's y_pm_per_count {} is not the record's {}",
            id.y_pm_per_count, record.y_pm_per_count
        ));
    }
    Ok(if bad.is_empty() {
        Pass(format!(
            "stored as seq {want_seq}, read back, the ID follows it"
        ))
    } else {
        Fail(bad.join("; "))
    })
}

pub(super) fn check_cal_refusals(cx: &mut Cx) -> Result<Verdict> {
    if !cx.has_cal()? {
        return Ok(Skip(NO_CAL.into()));
    }
    let before = cx.cal_get()?;
    let mut bad = Vec::new();
    for (i, f) in cal::FIELDS.iter().enumerate() {
        let r = before.record.with_value(i, f.max + 1);
        let got = cx.cal_ask(&Frame::CalSet(r))?;
        if let Some(e) = expect_error(
            got,
            crate::plant::serial::protocol::error_code::BAD_VALUE,
            kind::CAL_SET,
            Some(f.offset),
        ) {
            bad.push(format!("{} = {}: {e}", f.name, f.max + 1));
        }
    }
    let after = cx.cal_get()?;
    if (after.seq, after.record) != (before.seq, before.record) {
        bad.push("a refused CAL_SET changed the record".into());
    }
    Ok(if bad.is_empty() {
        Pass(format!(
            "each of {} fields one past its bound: BAD_VALUE naming it",
            cal::FIELDS.len()
        ))
    } else {
        Fail(bad.join("; "))
    })
}

pub(super) fn check_hold_refusals(cx: &mut Cx) -> Result<Verdict> {
    use crate::plant::serial::protocol::error_code::{BAD_VALUE, BUSY};
    if !cx.has_cal()? {
        return Ok(Skip(NO_CAL.into()));
    }
    let id = cx.link.hello(Duration::from_secs(2))?;
    cx.configure()?;
    let mut bad = Vec::new();
    let mut cases = vec![
        (id.v_max_uv.saturating_add(1), 100, 1),
        (0, 0, 5),
        (0, 5001, 5),
    ];
    if id.v_min_uv > i32::MIN {
        cases.push((id.v_min_uv - 1, 100, 1));
    }
    for (v_uv, ms, detail) in cases {
        let got = cx.cal_ask(&Frame::TestHold { v_uv, ms })?;
        if let Some(e) = expect_error(got, BAD_VALUE, kind::TEST_HOLD, Some(detail)) {
            bad.push(format!("TEST_HOLD ({v_uv} µV, {ms} ms): {e}"));
        }
    }
    // While streaming: BUSY, and the stream goes on.
    cx.link.send(&Frame::Start)?;
    let s0 = cx.sample()?;
    let got = cx.cal_ask(&Frame::TestHold { v_uv: 0, ms: 100 })?;
    if let Some(e) = expect_error(got, BUSY, kind::TEST_HOLD, None) {
        bad.push(format!("TEST_HOLD while streaming: {e}"));
    }
    let mut later: Option<SampleFrame> = None;
    let until = Instant::now() + cx.sample_wait();
    let mut stray = Vec::new();
    while let Some((f, _)) = cx.link.recv(until)? {
        match f {
            Frame::Sample(s) => {
                cx.set(s.seq, 0)?;
                later = Some(s);
                if s0.is_some_and(|s0| s.seq > s0.seq + 2) {
                    break;
                }
            }
            Frame::Sense(_) | Frame::HoldEnd(_) => stray.push(f),
            _ => {}
        }
    }
    if later.is_none() {
        bad.push("the stream stopped after TEST_HOLD was refused".into());
    }
    cx.link.send(&Frame::Stop)?;
    stray.extend(
        cx.link
            .collect(Duration::from_millis(100))?
            .into_iter()
            .filter(|f| matches!(f, Frame::Sense(_) | Frame::HoldEnd(_))),
    );
    if !stray.is_empty() {
        bad.push(format!("a refused hold sent {:?}", stray[0]));
    }
    Ok(if bad.is_empty() {
        Pass("beyond the range both ways, 0 ms, 5001 ms: BAD_VALUE naming the field; while streaming: BUSY".into())
    } else {
        Fail(bad.join("; "))
    })
}

pub(super) fn check_hold_time(cx: &mut Cx) -> Result<Verdict> {
    if !cx.has_cal()? {
        return Ok(Skip(NO_CAL.into()));
    }
    cx.link.hello(Duration::from_secs(2))?;
    cx.configure()?;
    let v = cx.hold_uv();
    let (senses, end, others) = cx.hold(v, 300, true, None, Duration::from_secs(1))?;
    let mut bad = Vec::new();
    let Some((h, host)) = end else {
        return Ok(Fail(format!(
            "no HOLD_END within 1 s of a 300 ms hold ({} SENSE)",
            senses.len()
        )));
    };
    if h.reason != cal::hold_end::TIME || !(299_000..=302_000).contains(&h.elapsed_us) {
        bad.push(format!(
            "HOLD_END {} after {} µs (want TIME after 299 … 302 ms)",
            cal::hold_end::name(h.reason),
            h.elapsed_us
        ));
    }
    if host.abs_diff(Duration::from_millis(300)) > Duration::from_millis(50) {
        bad.push(format!(
            "HOLD_END came {} ms after the ACK by the host's clock",
            host.as_millis()
        ));
    }
    if senses.len() < 28 {
        bad.push(format!(
            "{} SENSE in 300 ms (every 10 ms: 30)",
            senses.len()
        ));
    }
    let mut last: Option<u32> = None;
    for s in &senses {
        if s.origin != cal::ORIGIN_HOLD {
            bad.push(format!("SENSE {} of origin {}", s.seq, s.origin));
        }
        if last.is_some_and(|l| s.seq <= l) {
            bad.push(format!("SENSE {} after {}", s.seq, last.unwrap_or(0)));
        }
        last = Some(s.seq);
        if (i64::from(s.elapsed_us) - 10_000 * i64::from(s.seq)).abs() > 2000 {
            bad.push(format!(
                "SENSE {} at {} µs (want 10 ms × seq within 2 ms)",
                s.seq, s.elapsed_us
            ));
        }
        if s.elapsed_us >= 10_000 && s.v_cmd_uv != v {
            bad.push(format!("SENSE {} drives {} µV, not {v}", s.seq, s.v_cmd_uv));
        }
        if s.v_cmd_uv == v {
            bad.extend(implausible(s));
        }
        if bad.len() > 4 {
            break;
        }
    }
    if others.iter().any(|f| matches!(f, Frame::Sense(_))) {
        bad.push("a SENSE after HOLD_END".into());
    }
    match cx.cal_ask(&Frame::Start)? {
        Some(Frame::Ack { of }) if of == kind::START => {}
        other => bad.push(format!(
            "START after the hold (READY again) answered with {other:?}"
        )),
    }
    cx.link.send(&Frame::Stop)?;
    cx.link.collect(Duration::from_millis(50))?;
    Ok(if bad.is_empty() {
        let measured = senses
            .iter()
            .filter(|s| s.v_sense_uv != cal::NOT_MEASURED)
            .count();
        Pass(format!(
            "{} µV for 300 ms: {} SENSE ({measured} measured), HOLD_END TIME after {} µs",
            v,
            senses.len(),
            h.elapsed_us
        ))
    } else {
        Fail(bad.join("; "))
    })
}

pub(super) fn check_hold_frame(cx: &mut Cx) -> Result<Verdict> {
    if !cx.has_cal()? {
        return Ok(Skip(NO_CAL.into()));
    }
    let v = cx.hold_uv();
    let (_, end, others) = cx.hold(
        v,
        2000,
        true,
        Some((Duration::from_millis(100), Frame::CalGet)),
        Duration::from_secs(1),
    )?;
    let mut bad = Vec::new();
    match end {
        Some((h, _))
            if h.reason == cal::hold_end::FRAME
                && h.about == kind::CAL_GET
                && h.elapsed_us < 150_000 => {}
        Some((h, _)) => bad.push(format!(
            "HOLD_END {} about {:#04x} after {} µs (want FRAME about CAL_GET before 150 ms)",
            cal::hold_end::name(h.reason),
            h.about,
            h.elapsed_us
        )),
        None => bad.push("CAL_GET did not end a 2 s hold within 1 s".into()),
    }
    if !others.iter().any(|f| matches!(f, Frame::CalInfo(_))) {
        bad.push("no CAL_INFO after HOLD_END".into());
    }
    if others.iter().any(|f| matches!(f, Frame::Sense(_))) {
        bad.push("a SENSE after HOLD_END".into());
    }
    Ok(if bad.is_empty() {
        Pass("CAL_GET ended the hold (HOLD_END FRAME), then CAL_INFO".into())
    } else {
        Fail(bad.join("; "))
    })
}

pub(super) fn check_hold_silence(cx: &mut Cx) -> Result<Verdict> {
    if !cx.has_cal()? {
        return Ok(Skip(NO_CAL.into()));
    }
    let v = cx.hold_uv();
    let (_, end, _) = cx.hold(v, 2000, false, None, Duration::from_secs(1))?;
    Ok(match end {
        Some((h, _))
            if h.reason == cal::hold_end::SILENCE
                && (240_000..=262_000).contains(&h.elapsed_us) =>
        {
            Pass(format!(
                "a silent host: HOLD_END SILENCE after {} µs",
                h.elapsed_us
            ))
        }
        Some((h, _)) => Fail(format!(
            "HOLD_END {} after {} µs (want SILENCE after 240 … 262 ms)",
            cal::hold_end::name(h.reason),
            h.elapsed_us
        )),
        None => Fail("a 2 s hold without a host frame did not end within 1 s".into()),
    })
}

/// Stream for `d` answering every sample with 0 V; the samples and the SENSE, in order.
fn stream_senses(cx: &mut Cx, d: Duration) -> Result<Vec<Frame>> {
    let until = Instant::now() + d;
    let mut got = Vec::new();
    while let Some((f, _)) = cx.link.recv(until)? {
        match f {
            Frame::Sample(s) => {
                cx.set(s.seq, 0)?;
                got.push(f);
            }
            Frame::Sense(_) => got.push(f),
            _ => {}
        }
    }
    Ok(got)
}

pub(super) fn check_sense_stream(cx: &mut Cx) -> Result<Verdict> {
    use crate::plant::serial::protocol::error_code::BAD_VALUE;
    if !cx.has_cal()? {
        return Ok(Skip(NO_CAL.into()));
    }
    let mut bad = Vec::new();
    bad.extend(
        expect_error(
            cx.cal_ask(&Frame::SenseEvery { every: 1001 })?,
            BAD_VALUE,
            kind::SENSE_EVERY,
            Some(1),
        )
        .map(|e| format!("SENSE_EVERY 1001: {e}")),
    );
    match cx.cal_ask(&Frame::SenseEvery { every: 10 })? {
        Some(Frame::Ack { of }) if of == kind::SENSE_EVERY => {}
        other => return Ok(Fail(format!("SENSE_EVERY 10 answered with {other:?}"))),
    }
    cx.configure()?;
    cx.link.send(&Frame::Start)?;
    let got = stream_senses(cx, Duration::from_millis(500))?;
    let mut last: Option<SampleFrame> = None;
    let mut n = 0;
    let mut samples = 0;
    for f in &got {
        match f {
            Frame::Sample(s) => {
                samples += 1;
                last = Some(*s);
            }
            Frame::Sense(x) => {
                n += 1;
                match last {
                    Some(s) if s.seq == x.seq && x.seq % 10 == 0 && x.origin == cal::ORIGIN_STREAM => {
                        if x.v_cmd_uv != s.v_uv {
                            bad.push(format!("SENSE {}: v_cmd_uv {} but the sample held {}", x.seq, x.v_cmd_uv, s.v_uv));
                        }
                        bad.extend(implausible(x));
                    }
                    _ => bad.push(format!(
                        "SENSE {} (origin {}) after sample {:?}: want one after each sample whose seq is a multiple of 10",
                        x.seq,
                        x.origin,
                        last.map(|s| s.seq)
                    )),
                }
            }
            _ => {}
        }
        if bad.len() > 4 {
            break;
        }
    }
    if samples >= 20 && n * 10 + 20 < samples {
        bad.push(format!("{n} SENSE for {samples} samples at every 10"));
    }
    // Off again: none after the ACK (and the frames already on the way).
    cx.link.send(&Frame::SenseEvery { every: 0 })?;
    let _ = stream_senses(cx, cx.grace())?;
    let off = stream_senses(cx, Duration::from_millis(200))?;
    if off.iter().any(|f| matches!(f, Frame::Sense(_))) {
        bad.push("a SENSE after SENSE_EVERY 0".into());
    }
    cx.link.send(&Frame::Stop)?;
    // After HELLO it is off.
    cx.session()?;
    let fresh = stream_senses(cx, Duration::from_millis(200))?;
    if fresh.iter().any(|f| matches!(f, Frame::Sense(_))) {
        bad.push("a SENSE after HELLO without SENSE_EVERY".into());
    }
    cx.link.send(&Frame::Stop)?;
    Ok(if bad.is_empty() {
        Pass(format!("{n} SENSE over {samples} samples, each after its sample; off after SENSE_EVERY 0 and HELLO"))
    } else {
        Fail(bad.join("; "))
    })
}
