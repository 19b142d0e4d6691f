//! The host's sequence rules (docs/protocol.md §5.3 and §8), without I/O or a clock: sample
//! frames in, in the order they arrived, samples out in sequence order. A sample ahead of
//! the one expected opens a gap, delivered as that many MISSING samples (CORRUPT as far as
//! rejected frames arrived in it) before it, never interpolated; an older one is a duplicate,
//! dropped; device time must follow the sequence numbers. What the host cannot account for —
//! a gap or step back longer than the stall timeout, device time off the rule, more samples
//! in a row without a reading than `plant.max_missing_run` — is [`Lost`], a blind stop.
//! A loop on the device (§14) has rules of its own, [`LoopSequencer`]: a gap is asked for
//! again from the device's ring instead of becoming MISSING.
//!
//! The driver (`ppybench::plant::serial::driver`) feeds it from the link; the arrival stamp
//! `A` is carried through untouched (the driver's `Instant`, for its answer latency).

use super::protocol::{status, LoopEstimate, SampleFrame};
use crate::plant::{flags, DeviceStep, Sample};

/// What the device last reported with a sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeviceReport {
    pub seq: u32,
    /// Voltage the device held over the interval that ended at this sample, V.
    pub v_applied: f64,
    /// Bits from `protocol::status`.
    pub status: u16,
}

/// The host has lost track of the stream: why, for a blind stop (the port's name is the
/// caller's to add).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Lost(pub String);

/// The sample the next answer is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Current<A> {
    pub seq: u32,
    /// When it arrived (None: a MISSING sample, which never did).
    pub arrived: Option<A>,
}

/// The counts the sequence rules keep (the `LinkCounters` fields of the same names).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SequenceCounts {
    /// Gaps (lost samples) and duplicates.
    pub sequence_gaps: u64,
    /// Samples flagged STALE or WATCHDOG.
    pub late_answers: u64,
    /// MISSING samples delivered.
    pub missing_samples: u64,
}

pub struct Sequencer<A> {
    period_us: u32,
    /// The stall timeout in sample periods: the longest gap taken as lost samples.
    stall_samples: u64,
    max_missing_run: u64,
    y_pm_per_count: u32,
    /// Next sequence number to deliver.
    expected: u32,
    /// A sample that arrived after a gap, delivered once the gap is filled with MISSING ones.
    pending: Option<(SampleFrame, A)>,
    /// Of the missing samples still to deliver, how many to flag CORRUPT.
    corrupt_budget: u64,
    /// Frames rejected as line noise since the last sample.
    corrupt_since_sample: u64,
    /// Sequence number and device time of the last sample received (None before the first).
    base: Option<(u32, u64)>,
    /// Missing or overrange samples delivered in a row.
    unusable_run: u64,
    current: Option<Current<A>>,
    report: Option<DeviceReport>,
    counts: SequenceCounts,
}

impl<A: Copy> Sequencer<A> {
    /// For a stream of period `period_us` (> 0), a stall timeout of `stall_samples` periods,
    /// at most `max_missing_run` unusable samples in a row, `y_pm_per_count` the sensor scale.
    pub fn new(
        period_us: u32,
        stall_samples: u64,
        max_missing_run: u64,
        y_pm_per_count: u32,
    ) -> Sequencer<A> {
        Sequencer {
            period_us,
            stall_samples,
            max_missing_run,
            y_pm_per_count,
            expected: 0,
            pending: None,
            corrupt_budget: 0,
            corrupt_since_sample: 0,
            base: None,
            unusable_run: 0,
            current: None,
            report: None,
            counts: SequenceCounts::default(),
        }
    }

    /// `n` frames rejected as line noise (CRC, COBS, length): the samples of a gap that
    /// opens at the next sample are flagged CORRUPT as far as these go.
    pub fn corrupt_frames(&mut self, n: u64) {
        self.corrupt_since_sample += n;
    }

    /// The sample the next answer is for (None before the first).
    pub fn current(&self) -> Option<Current<A>> {
        self.current
    }

    /// What the device reported with the last sample delivered.
    pub fn report(&self) -> Option<DeviceReport> {
        self.report
    }

    pub fn counts(&self) -> SequenceCounts {
        self.counts
    }

    /// The next sample owed without a new frame: a MISSING one of an open gap, or the sample
    /// that closes it. None: the next must come off the wire.
    pub fn next_owed(&mut self) -> Option<Result<Sample, Lost>> {
        let (s, arrived) = self.pending?;
        if s.seq == self.expected {
            self.pending = None;
            return Some(self.deliver(s, arrived));
        }
        Some(Ok(self.missing()))
    }

    /// A sample frame off the wire: the sample to deliver now (the frame itself, or the first
    /// MISSING one of the gap before it), None for a duplicate, or `Lost`.
    pub fn arrive(&mut self, s: SampleFrame, arrived: A) -> Result<Option<Sample>, Lost> {
        let ahead = s.seq.wrapping_sub(self.expected) as i32;
        let bad = std::mem::take(&mut self.corrupt_since_sample);
        if ahead < 0 {
            let back = ahead.unsigned_abs() as u64;
            if back > self.stall_samples {
                return Err(Lost(format!(
                    "the sequence number went back by {back} (sample {} after {}): the device \
                     restarted or lost count",
                    s.seq,
                    self.expected.wrapping_sub(1)
                )));
            }
            // Older than what was delivered: a duplicate; never deliver time backwards.
            self.counts.sequence_gaps += 1;
            return Ok(None);
        }
        let ahead = ahead as u64;
        if ahead > self.stall_samples {
            return Err(Lost(format!(
                "the sequence number jumped by {} (sample {} after {}), more than the stall \
                 timeout covers ({} samples of {} µs): the device lost count, or the host lost \
                 that much of the stream",
                ahead + 1,
                s.seq,
                self.expected.wrapping_sub(1),
                self.stall_samples,
                self.period_us
            )));
        }
        self.check_time(&s)?;
        if ahead == 0 {
            return self.deliver(s, arrived).map(Some);
        }
        if self.unusable_run + ahead > self.max_missing_run {
            return Err(Lost(format!(
                "{ahead} samples lost before sample {}{}: more than plant.max_missing_run = {} \
                 samples in a row without a reading",
                s.seq,
                if self.unusable_run > 0 {
                    format!(" after {} already missing or overrange", self.unusable_run)
                } else {
                    String::new()
                },
                self.max_missing_run
            )));
        }
        self.counts.sequence_gaps += 1;
        self.corrupt_budget = bad.min(ahead);
        self.pending = Some((s, arrived));
        Ok(Some(self.missing()))
    }

    fn missing(&mut self) -> Sample {
        let seq = self.expected;
        self.expected = self.expected.wrapping_add(1);
        self.counts.missing_samples += 1;
        self.unusable_run += 1;
        let mut f = flags::MISSING;
        if self.corrupt_budget > 0 {
            self.corrupt_budget -= 1;
            f |= flags::CORRUPT;
        }
        self.current = Some(Current { seq, arrived: None });
        // From the last sample received (sample 0 at device time 0 before the first).
        let (base_seq, base_t) = self.base.unwrap_or((0, 0));
        let t_us = base_t + seq.wrapping_sub(base_seq) as u64 * self.period_us as u64;
        Sample {
            t_s: t_us as f64 * 1e-6,
            y_mm: f64::NAN,
            flags: f,
        }
    }

    fn deliver(&mut self, s: SampleFrame, arrived: A) -> Result<Sample, Lost> {
        self.expected = s.seq.wrapping_add(1);
        self.base = Some((s.seq, s.t_us));
        self.current = Some(Current {
            seq: s.seq,
            arrived: Some(arrived),
        });
        let mut f = 0;
        if s.status & (status::STALE | status::WATCHDOG) != 0 {
            f |= flags::LATE;
            self.counts.late_answers += 1;
        }
        if s.status & status::CLAMPED != 0 {
            f |= flags::INPUT_CLAMPED;
        }
        self.report = Some(DeviceReport {
            seq: s.seq,
            v_applied: s.v_uv as f64 * 1e-6,
            status: s.status,
        });
        if s.status & status::OVERRANGE != 0 {
            f |= flags::OVERRANGE;
            self.unusable_run += 1;
            if self.unusable_run > self.max_missing_run {
                return Err(Lost(format!(
                    "{} samples in a row without a usable reading (sample {} overrange: the \
                     sensor at the end of its range): more than plant.max_missing_run = {}",
                    self.unusable_run, s.seq, self.max_missing_run
                )));
            }
        } else {
            self.unusable_run = 0;
        }
        Ok(Sample {
            t_s: s.t_us as f64 * 1e-6,
            y_mm: s.y as f64 * self.y_pm_per_count as f64 * 1e-9,
            flags: f,
        })
    }

    /// Device time must follow the sequence numbers (against the last sample received, or
    /// sample 0 at device time 0 before the first).
    fn check_time(&self, s: &SampleFrame) -> Result<(), Lost> {
        let (base_seq, base_t, first) = match self.base {
            Some((q, t)) => (q, t, false),
            None => (0, 0, true),
        };
        let Err(why) = time_rule(base_seq, base_t, s, self.period_us, first) else {
            return Ok(());
        };
        let after = if first {
            "the start (sample 0 is at device time 0)".to_string()
        } else {
            format!("sample {base_seq} at {base_t} µs")
        };
        Err(Lost(format!(
            "device time jumped: sample {} at t = {} µs, {} periods of {} µs after {after}, \
             should be {} ± {} µs after it: the device's clock disagrees with its sequence \
             numbers",
            s.seq, s.t_us, why.periods, self.period_us, why.want_us, why.tol_us
        )))
    }
}

/// How a pair of samples breaks the device-time rule.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TimeOff {
    /// Wrapping sequence difference from the earlier sample.
    pub periods: i128,
    /// Device time the later one should be after the earlier, and the tolerance, µs.
    pub want_us: i128,
    pub tol_us: i128,
    /// Device time it is after it, µs.
    pub got_us: i128,
}

/// The device-time rule of docs/protocol.md §5.3 between a sample received (`seq`, `t_us`)
/// and a later one `s`: `Δt = Δseq · period` within half a period plus 0.1 %, and time moving
/// forward (`from_start`: the earlier one is the start, sample 0 at 0 µs, and `s` may be
/// sample 0 itself).
pub fn time_rule(
    seq: u32,
    t_us: u64,
    s: &SampleFrame,
    period_us: u32,
    from_start: bool,
) -> Result<(), TimeOff> {
    let period = period_us as i128;
    let periods = s.seq.wrapping_sub(seq) as i128;
    let want_us = periods * period;
    let got_us = s.t_us as i128 - t_us as i128;
    let tol_us = period / 2 + want_us / 1000;
    if (got_us - want_us).abs() <= tol_us && (from_start || got_us > 0) {
        return Ok(());
    }
    Err(TimeOff {
        periods,
        want_us,
        tol_us,
        got_us,
    })
}

/// The sequence rules of a loop on the device (docs/protocol.md §14.4), without I/O or a
/// clock. Unlike a v1 stream, a gap is not lost: the device holds the samples in its ring, so
/// what came after the gap is dropped and [`LoopSequencer::resend_from`] says where to ask
/// again (LOOP_ACK with resend); samples come out once each, in order, complete. Only ERROR
/// LOST ([`LoopSequencer::lost`]: the ring no longer holds them) makes MISSING samples, and
/// never more in a row than `max_missing_run` (a blind stop instead). Device time must follow
/// the sequence numbers as in a stream.
pub struct LoopSequencer<A> {
    period_us: u32,
    max_missing_run: u64,
    y_pm_per_count: u32,
    /// Next sequence number to deliver (the `next` of LOOP_ACK).
    expected: u32,
    /// MISSING samples still owed before `expected` moves on (after ERROR LOST).
    owed: u64,
    /// A sample after `expected` came: the stream has a gap until `expected` comes again.
    gap: bool,
    /// Sequence number and device time of the last sample delivered.
    base: Option<(u32, u64)>,
    unusable_run: u64,
    current: Option<Current<A>>,
    step: DeviceStep,
    counts: LoopCounts,
}

/// What a loop's sequence rules count.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LoopCounts {
    /// Gaps seen (each asked for again), and samples that came twice (resent, dropped).
    pub sequence_gaps: u64,
    pub duplicates: u64,
    /// MISSING samples delivered (ERROR LOST: the ring no longer held them).
    pub missing_samples: u64,
}

impl<A: Copy> LoopSequencer<A> {
    /// For a loop of period `period_us` (> 0), at most `max_missing_run` unusable samples in a
    /// row, `y_pm_per_count` the sensor scale; `theta0`, `trace0` what the estimate is before
    /// the device's first report.
    pub fn new(
        period_us: u32,
        max_missing_run: u64,
        y_pm_per_count: u32,
        theta0: [f64; 4],
        trace0: f64,
    ) -> LoopSequencer<A> {
        LoopSequencer {
            period_us,
            max_missing_run,
            y_pm_per_count,
            expected: 0,
            owed: 0,
            gap: false,
            base: None,
            unusable_run: 0,
            current: None,
            step: DeviceStep {
                v: 0.0,
                theta: theta0,
                trace_p: trace0,
                p_bound: false,
            },
            counts: LoopCounts::default(),
        }
    }

    /// The first sequence number not yet delivered: LOOP_ACK's `next`.
    pub fn next(&self) -> u32 {
        self.expected
    }

    /// The sample the last delivery was (None before the first).
    pub fn current(&self) -> Option<Current<A>> {
        self.current
    }

    /// What the device did at the sample last delivered.
    pub fn step(&self) -> DeviceStep {
        self.step
    }

    pub fn counts(&self) -> LoopCounts {
        self.counts
    }

    /// Where to ask the device to send again from (LOOP_ACK with resend), while a gap is
    /// open; None while the stream is in order.
    pub fn resend_from(&self) -> Option<u32> {
        (self.gap && self.owed == 0).then_some(self.expected)
    }

    /// A MISSING sample owed after ERROR LOST, without a new frame (None: the next must come
    /// off the wire).
    pub fn next_owed(&mut self) -> Option<Sample> {
        if self.owed == 0 {
            return None;
        }
        self.owed -= 1;
        let seq = self.expected;
        self.expected = self.expected.wrapping_add(1);
        self.counts.missing_samples += 1;
        self.current = Some(Current { seq, arrived: None });
        let (base_seq, base_t) = self.base.unwrap_or((0, 0));
        let t_us = base_t + seq.wrapping_sub(base_seq) as u64 * self.period_us as u64;
        // The host knows neither y nor what the device applied: v held as last reported.
        self.step.p_bound = false;
        Some(Sample {
            t_s: t_us as f64 * 1e-6,
            y_mm: f64::NAN,
            flags: flags::MISSING,
        })
    }

    /// ERROR LOST: the ring's oldest sample is `oldest`, so every sample from the next owed up
    /// to it is gone, delivered as MISSING (by [`LoopSequencer::next_owed`]); a LOST older
    /// than what was delivered changes nothing. Lost when that is more in a row than the
    /// bound.
    pub fn lost(&mut self, oldest: u32) -> Result<(), Lost> {
        let gone = oldest.wrapping_sub(self.expected) as i32;
        if gone <= 0 || self.owed > 0 {
            return Ok(());
        }
        let gone = gone as u64;
        if self.unusable_run + gone > self.max_missing_run {
            return Err(Lost(format!(
                "the device's ring no longer holds samples {} to {} ({gone} samples, sent \
                 again too late): more than plant.max_missing_run = {} samples in a row \
                 without a reading",
                self.expected,
                oldest.wrapping_sub(1),
                self.max_missing_run
            )));
        }
        self.unusable_run += gone;
        self.owed = gone;
        self.gap = true;
        Ok(())
    }

    /// A loop sample off the wire (`est`: the θ̂ of a LOOP_SAMPLE_EST): the sample to deliver
    /// now, None for one already delivered or one after a gap (dropped; ask again from
    /// [`LoopSequencer::resend_from`]), or Lost for device time off the rule.
    pub fn arrive(
        &mut self,
        s: SampleFrame,
        est: Option<LoopEstimate>,
        arrived: A,
    ) -> Result<Option<Sample>, Lost> {
        let ahead = s.seq.wrapping_sub(self.expected) as i32;
        if ahead < 0 || self.owed > 0 {
            self.counts.duplicates += 1;
            return Ok(None);
        }
        if ahead > 0 {
            if !self.gap {
                self.gap = true;
                self.counts.sequence_gaps += 1;
            }
            return Ok(None);
        }
        self.gap = false;
        let (base_seq, base_t, first) = match self.base {
            Some((q, t)) => (q, t, false),
            None => (0, 0, true),
        };
        if let Err(why) = time_rule(base_seq, base_t, &s, self.period_us, first) {
            return Err(Lost(format!(
                "device time jumped in the loop's telemetry: sample {} at t = {} µs, {} periods \
                 of {} µs after sample {base_seq} at {base_t} µs, should be {} ± {} µs after \
                 it: the device's clock disagrees with its sequence numbers",
                s.seq, s.t_us, why.periods, self.period_us, why.want_us, why.tol_us
            )));
        }
        self.expected = s.seq.wrapping_add(1);
        self.base = Some((s.seq, s.t_us));
        self.current = Some(Current {
            seq: s.seq,
            arrived: Some(arrived),
        });
        self.step.v = s.v_uv as f64 * 1e-6;
        self.step.p_bound = s.status & status::P_BOUND != 0;
        if let Some(e) = est {
            self.step.theta = e.theta.map(f64::from);
            self.step.trace_p = f64::from(e.trace_p);
        }
        // The device's guard clipped its command: what the host's guard flags SATURATED.
        let mut f = 0;
        if s.status & status::CLAMPED != 0 {
            f |= flags::SATURATED;
        }
        if s.status & status::ABOVE_WARN != 0 {
            f |= flags::ABOVE_WARN;
        }
        if s.status & status::OVERRANGE != 0 {
            f |= flags::OVERRANGE;
            self.unusable_run += 1;
            if self.unusable_run > self.max_missing_run {
                return Err(Lost(format!(
                    "{} samples in a row without a usable reading (sample {} overrange: the \
                     sensor at the end of its range): more than plant.max_missing_run = {}",
                    self.unusable_run, s.seq, self.max_missing_run
                )));
            }
        } else {
            self.unusable_run = 0;
        }
        Ok(Some(Sample {
            t_s: s.t_us as f64 * 1e-6,
            y_mm: s.y as f64 * self.y_pm_per_count as f64 * 1e-9,
            flags: f,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const P: u32 = 1000;

    fn frame(seq: u32, t_us: u64, status: u16) -> SampleFrame {
        SampleFrame {
            seq,
            t_us,
            y: 100,
            v_uv: 0,
            status,
        }
    }

    /// Sample `seq` on time.
    fn on_time(seq: u32) -> SampleFrame {
        frame(seq, seq as u64 * P as u64, 0)
    }

    /// 1 kHz, a stall timeout of 100 samples, at most 5 unusable in a row, 10 nm per count.
    fn sequencer() -> Sequencer<u32> {
        Sequencer::new(P, 100, 5, 10_000)
    }

    fn lost(r: Result<Option<Sample>, Lost>) -> String {
        r.expect_err("a blind stop").0
    }

    #[test]
    fn samples_in_order_are_delivered_as_they_are() {
        let mut q = sequencer();
        for n in 0..3 {
            let s = q.arrive(on_time(n), n * 7).unwrap().unwrap();
            assert_eq!(s.flags, 0);
            assert_eq!(s.t_s, n as f64 * 1e-3);
            assert!((s.y_mm - 100.0 * 10_000.0 * 1e-9).abs() < 1e-15);
            assert_eq!(
                q.current(),
                Some(Current {
                    seq: n,
                    arrived: Some(n * 7)
                })
            );
            assert!(q.next_owed().is_none());
        }
        assert_eq!(q.counts(), SequenceCounts::default());
    }

    #[test]
    fn a_gap_is_delivered_as_missing_samples_on_the_device_clock_then_the_sample() {
        let mut q = sequencer();
        q.arrive(on_time(0), 0).unwrap();
        let first = q.arrive(on_time(3), 3).unwrap().unwrap();
        let second = q.next_owed().unwrap().unwrap();
        let closing = q.next_owed().unwrap().unwrap();
        for (s, t) in [(first, 1e-3), (second, 2e-3)] {
            assert_eq!(s.flags, flags::MISSING);
            assert!(s.y_mm.is_nan(), "never interpolated");
            assert!((s.t_s - t).abs() < 1e-12);
        }
        assert_eq!(closing.flags, 0);
        assert!((closing.t_s - 3e-3).abs() < 1e-12);
        assert_eq!(q.current().unwrap().arrived, Some(3));
        assert!(q.next_owed().is_none());
        let c = q.counts();
        assert_eq!((c.sequence_gaps, c.missing_samples), (1, 2));
    }

    #[test]
    fn missing_samples_are_corrupt_as_far_as_rejected_frames_came_in_the_gap() {
        let mut q = sequencer();
        q.arrive(on_time(0), 0).unwrap();
        q.corrupt_frames(1);
        let a = q.arrive(on_time(3), 0).unwrap().unwrap();
        let b = q.next_owed().unwrap().unwrap();
        assert_eq!(a.flags, flags::MISSING | flags::CORRUPT);
        assert_eq!(b.flags, flags::MISSING);
        // The count starts again at each sample.
        q.next_owed().unwrap().unwrap();
        q.arrive(on_time(5), 0).unwrap().unwrap();
        assert_eq!(q.next_owed().unwrap().unwrap().flags, 0);
    }

    #[test]
    fn a_duplicate_is_dropped_and_counted() {
        let mut q = sequencer();
        q.arrive(on_time(0), 0).unwrap();
        q.arrive(on_time(1), 1).unwrap();
        assert_eq!(q.arrive(on_time(0), 2).unwrap(), None);
        assert_eq!(q.current().unwrap().seq, 1);
        assert_eq!(q.counts().sequence_gaps, 1);
        assert!(q.arrive(on_time(2), 3).unwrap().is_some());
    }

    #[test]
    fn jumps_beyond_the_stall_timeout_are_blind() {
        let mut q = sequencer();
        q.arrive(on_time(0), 0).unwrap();
        // 100 samples of stall timeout: a gap of 100 is taken, 101 is not.
        let why = lost(q.arrive(on_time(102), 0));
        assert!(why.contains("jumped by 102"), "{why}");
        let mut q = Sequencer::<u32>::new(P, 100, 200, 1);
        q.arrive(on_time(0), 0).unwrap();
        assert!(q.arrive(on_time(101), 0).unwrap().is_some());
        let mut q = sequencer();
        for n in 0..=200 {
            q.arrive(on_time(n), 0).unwrap();
        }
        let why = lost(q.arrive(on_time(99), 0));
        assert!(why.contains("went back by 102"), "{why}");
        assert_eq!(q.arrive(on_time(101), 0).unwrap(), None);
    }

    #[test]
    fn more_unusable_samples_in_a_row_than_the_bound_are_blind() {
        let mut q = sequencer();
        q.arrive(on_time(0), 0).unwrap();
        // 5 missing are allowed, 6 are not.
        let why = lost(q.arrive(on_time(7), 0));
        assert!(why.contains("6 samples lost before sample 7"), "{why}");
        let mut q = sequencer();
        q.arrive(on_time(0), 0).unwrap();
        q.arrive(on_time(6), 0).unwrap();
        for _ in 0..4 {
            q.next_owed().unwrap().unwrap();
        }
        assert_eq!(
            q.next_owed().unwrap().unwrap().flags,
            0,
            "sample 6 closes the gap"
        );
        assert!(q.next_owed().is_none());
        // Overrange counts as unusable, like a missing sample.
        let mut q = sequencer();
        for n in 0..5 {
            let s = q.arrive(frame(n, n as u64 * 1000, status::OVERRANGE), 0);
            assert_eq!(s.unwrap().unwrap().flags, flags::OVERRANGE);
        }
        let why = lost(q.arrive(frame(5, 5000, status::OVERRANGE), 0));
        assert!(
            why.contains("6 samples in a row without a usable reading"),
            "{why}"
        );
        // A usable reading ends the run.
        let mut q = sequencer();
        for n in 0..20 {
            let st = if n % 5 == 4 { 0 } else { status::OVERRANGE };
            q.arrive(frame(n, n as u64 * 1000, st), 0).unwrap().unwrap();
        }
    }

    #[test]
    fn device_time_must_follow_the_sequence_numbers() {
        let mut q = sequencer();
        let why = lost(q.arrive(frame(0, 600, 0), 0));
        assert!(why.contains("after the start"), "{why}");
        let mut q = sequencer();
        q.arrive(frame(0, 0, 0), 0).unwrap();
        // Half a period of jitter (and 0.1 %) passes; more does not.
        q.arrive(frame(1, 1500, 0), 0).unwrap().unwrap();
        let why = lost(q.arrive(frame(2, 3002, 0), 0));
        assert!(
            why.contains("device time jumped: sample 2 at t = 3002 µs, 1 periods of 1000 µs after sample 1 at 1500 µs, should be 1000 ± 501 µs"),
            "{why}"
        );
        // Time must move forward: the same sample twice (conform's pairs) is within the
        // tolerance of no period at all, and still refused.
        assert_eq!(
            time_rule(5, 5000, &frame(5, 5000, 0), 1000, false)
                .unwrap_err()
                .got_us,
            0
        );
        assert!(time_rule(0, 0, &frame(0, 0, 0), 1000, true).is_ok());
        // Over a gap the tolerance grows by 0.1 % of the gap.
        assert!(time_rule(0, 0, &frame(10_000, 10_000_000 + 10_400, 0), 1000, false).is_ok());
        assert!(time_rule(0, 0, &frame(10_000, 10_000_000 + 10_600, 0), 1000, false).is_err());
    }

    #[test]
    fn late_and_clamped_samples_are_flagged_and_reported() {
        let mut q = sequencer();
        let s = q.arrive(frame(0, 0, status::STALE | status::CLAMPED), 0);
        assert_eq!(
            s.unwrap().unwrap().flags,
            flags::LATE | flags::INPUT_CLAMPED
        );
        let s = q.arrive(frame(1, 1000, status::WATCHDOG), 0);
        assert_eq!(s.unwrap().unwrap().flags, flags::LATE);
        assert_eq!(q.counts().late_answers, 2);
        assert_eq!(q.report().unwrap().status, status::WATCHDOG);
    }

    #[test]
    fn the_sequence_number_wraps_with_device_time_running_on() {
        // Three samples before the wrap, as the device numbers them (u32) while its clock runs
        // on (u64): the wrapping differences carry the rules across.
        let start = u32::MAX - 2;
        let t0 = start as u64 * P as u64;
        let mut q = Sequencer::<u32>::new(P, 100, 5, 1);
        q.base = Some((start - 1, t0 - P as u64));
        q.expected = start;
        for k in 0..6u32 {
            let seq = start.wrapping_add(k);
            let s = q.arrive(frame(seq, t0 + k as u64 * P as u64, 0), 0);
            assert_eq!(s.unwrap().unwrap().flags, 0, "sample {seq}");
        }
        assert_eq!(q.current().unwrap().seq, 2);
        // A gap across the wrap is a gap, not a jump of 2^32.
        let s = q.arrive(frame(5, t0 + 8 * P as u64, 0), 0);
        assert_eq!(s.unwrap().unwrap().flags, flags::MISSING);
    }

    /// A device that sends samples 0..n on time, some lost (`kept`), some twice (`again`).
    fn stream(kept: &[bool], again: &[bool]) -> Vec<SampleFrame> {
        let mut out = Vec::new();
        for (n, (&k, &a)) in kept.iter().zip(again).enumerate() {
            if k {
                out.push(on_time(n as u32));
                if a {
                    out.push(on_time(n as u32));
                }
            }
        }
        out
    }

    proptest! {
        /// Whatever is lost or repeated, the samples come out once each, in sequence order, on
        /// the device's clock, the lost ones MISSING and never invented, and never more
        /// unusable ones in a row than the bound (a blind stop instead).
        #[test]
        fn delivered_samples_are_the_sequence_in_order(
            kept in proptest::collection::vec(proptest::bool::weighted(0.8), 1..300),
            again in proptest::collection::vec(proptest::bool::weighted(0.1), 300),
            max_run in 0u64..8,
        ) {
            let frames = stream(&kept, &again);
            let mut q = Sequencer::<usize>::new(P, 100, max_run, 1);
            let mut out = Vec::new();
            let mut stopped = false;
            'frames: for (i, f) in frames.iter().enumerate() {
                match q.arrive(*f, i) {
                    Ok(Some(s)) => out.push(s),
                    Ok(None) => continue,
                    Err(_) => { stopped = true; break; }
                }
                while let Some(r) = q.next_owed() {
                    match r {
                        Ok(s) => out.push(s),
                        Err(_) => { stopped = true; break 'frames; }
                    }
                }
            }
            let mut run = 0;
            for (n, s) in out.iter().enumerate() {
                prop_assert!((s.t_s - n as f64 * 1e-3).abs() < 1e-9, "sample {n} at {}", s.t_s);
                let was_sent = kept[n];
                prop_assert_eq!(s.flags & flags::MISSING != 0, !was_sent, "sample {}", n);
                prop_assert_eq!(s.y_mm.is_nan(), !was_sent);
                run = if was_sent { 0 } else { run + 1 };
                prop_assert!(run <= max_run, "{run} missing in a row delivered");
            }
            let last_sent = kept.iter().rposition(|&k| k).unwrap_or(0);
            if !stopped && kept.iter().any(|&k| k) {
                prop_assert_eq!(out.len(), last_sent + 1);
            }
            if stopped {
                // Blind only where the bound would have been broken.
                let next_sent = kept[out.len()..].iter().position(|&k| k).unwrap_or(0);
                prop_assert!(run + next_sent as u64 > max_run, "stopped after {} with a run of {run}", out.len());
            }
            let c = q.counts();
            prop_assert_eq!(c.missing_samples as usize, out.iter().filter(|s| s.is_missing()).count());
        }

        /// Device time off by more than half a period (plus 0.1 % of the gap) is a blind stop;
        /// within it, the sample is delivered.
        #[test]
        fn device_time_off_the_rule_is_blind(
            gap in 1u32..50,
            off in -3000i64..3000,
        ) {
            let mut q = Sequencer::<()>::new(P, 100, 100, 1);
            q.arrive(on_time(0), ()).unwrap();
            let want = gap as i64 * P as i64;
            let t = (want + off).max(0) as u64;
            let got = t as i64;
            let tol = P as i64 / 2 + want / 1000;
            let r = q.arrive(frame(gap, t, 0), ());
            if (got - want).abs() <= tol && got > 0 {
                prop_assert!(r.is_ok(), "{:?}", r);
            } else {
                let why = r.unwrap_err().0;
                prop_assert!(why.contains("device time jumped"), "{}", why);
            }
        }
    }
    /// A loop of 1 kHz, at most 5 unusable samples in a row, 10 nm per count.
    fn looper() -> LoopSequencer<u32> {
        LoopSequencer::new(P, 5, 10_000, [1.0, 2.0, 3.0, 4.0], 40.0)
    }

    fn loop_frame(seq: u32, v_uv: i32, status: u16) -> SampleFrame {
        SampleFrame {
            seq,
            t_us: seq as u64 * P as u64,
            y: 100,
            v_uv,
            status,
        }
    }

    #[test]
    fn loop_samples_in_order_carry_the_devices_step() {
        let mut q = looper();
        assert_eq!(q.step().theta, [1.0, 2.0, 3.0, 4.0], "θ0 before a report");
        let est = Some(LoopEstimate {
            theta: [0.5, 0.25, 2.0, 8.0],
            trace_p: 3.5,
        });
        let s = q
            .arrive(loop_frame(0, 250_000, 0), est, 7)
            .unwrap()
            .unwrap();
        assert_eq!((s.flags, s.t_s), (0, 0.0));
        assert_eq!(q.step().v, 0.25);
        assert_eq!(q.step().theta, [0.5, 0.25, 2.0, 8.0]);
        assert_eq!(q.step().trace_p, 3.5);
        // θ̂ is held between reports; the guard's bits become the log's flags.
        let st = status::CLAMPED | status::ABOVE_WARN | status::P_BOUND;
        let s = q
            .arrive(loop_frame(1, -1_000_000, st), None, 8)
            .unwrap()
            .unwrap();
        assert_eq!(s.flags, flags::SATURATED | flags::ABOVE_WARN);
        let step = q.step();
        assert_eq!((step.v, step.p_bound, step.theta[3]), (-1.0, true, 8.0));
        assert_eq!(q.next(), 2);
        assert_eq!(
            q.current(),
            Some(Current {
                seq: 1,
                arrived: Some(8)
            })
        );
        assert_eq!(q.resend_from(), None);
    }

    #[test]
    fn a_loop_gap_is_asked_for_again_not_missing() {
        let mut q = looper();
        q.arrive(loop_frame(0, 0, 0), None, 0).unwrap().unwrap();
        // Samples 1 and 2 lost on the line: 3 and 4 are dropped and 1 is asked for again.
        assert_eq!(q.arrive(loop_frame(3, 0, 0), None, 0).unwrap(), None);
        assert_eq!(q.arrive(loop_frame(4, 0, 0), None, 0).unwrap(), None);
        assert_eq!(q.resend_from(), Some(1));
        assert_eq!(
            q.counts().sequence_gaps,
            1,
            "one gap, however many came after it"
        );
        for n in 1..=4 {
            let s = q.arrive(loop_frame(n, 0, 0), None, n).unwrap().unwrap();
            assert_eq!(s.flags, 0);
            assert!((s.t_s - n as f64 * 1e-3).abs() < 1e-12);
        }
        assert_eq!(q.resend_from(), None);
        // What comes again after the resend (in flight before it) is dropped once delivered.
        assert_eq!(q.arrive(loop_frame(3, 0, 0), None, 0).unwrap(), None);
        assert_eq!(q.counts().duplicates, 1);
        assert_eq!(q.counts().missing_samples, 0);
        assert!(q.next_owed().is_none());
    }

    #[test]
    fn only_error_lost_makes_missing_loop_samples() {
        let mut q = looper();
        q.arrive(loop_frame(0, 500_000, 0), None, 0)
            .unwrap()
            .unwrap();
        assert_eq!(q.arrive(loop_frame(9, 0, 0), None, 0).unwrap(), None);
        // The ring holds 4 on: 1, 2, 3 are gone.
        q.lost(4).unwrap();
        assert_eq!(
            q.resend_from(),
            None,
            "no resend while MISSING samples are owed"
        );
        for n in 1..=3u32 {
            let m = q.next_owed().unwrap();
            assert_eq!(m.flags, flags::MISSING);
            assert!(m.y_mm.is_nan());
            assert!((m.t_s - n as f64 * 1e-3).abs() < 1e-12);
            assert_eq!(
                q.current().unwrap(),
                Current {
                    seq: n,
                    arrived: None
                }
            );
            assert_eq!(q.step().v, 0.5, "v as last reported");
        }
        assert!(q.next_owed().is_none());
        assert_eq!(q.resend_from(), Some(4));
        assert_eq!(
            q.arrive(loop_frame(4, 0, 0), None, 4)
                .unwrap()
                .unwrap()
                .flags,
            0
        );
        assert_eq!(q.counts().missing_samples, 3);
        // A LOST about what was delivered already changes nothing.
        q.lost(2).unwrap();
        assert!(q.next_owed().is_none());
        // More than the bound in a row: blind.
        let why = q.lost(11).unwrap_err().0;
        assert!(why.contains("samples 5 to 10 (6 samples"), "{why}");
        assert!(why.contains("plant.max_missing_run = 5"), "{why}");
    }

    #[test]
    fn loop_device_time_must_follow_the_sequence_numbers() {
        let mut q = looper();
        q.arrive(loop_frame(0, 0, 0), None, 0).unwrap().unwrap();
        let mut late = loop_frame(1, 0, 0);
        late.t_us = 2600;
        let why = q.arrive(late, None, 0).unwrap_err().0;
        assert!(why.contains("device time jumped"), "{why}");
        // Overrange readings count as unusable, as in a stream.
        let mut q = looper();
        for n in 0..5 {
            let s = q.arrive(loop_frame(n, 0, status::OVERRANGE), None, 0);
            assert_eq!(s.unwrap().unwrap().flags, flags::OVERRANGE);
        }
        assert!(q
            .arrive(loop_frame(5, 0, status::OVERRANGE), None, 0)
            .is_err());
    }

    proptest! {
        /// A device that sends from a cursor and goes back to it on a resend, over a line that
        /// loses frames: the host gets every sample once, in order, none MISSING.
        #[test]
        fn a_loop_over_a_lossy_line_delivers_every_sample(
            lost in proptest::collection::vec(proptest::bool::weighted(0.2), 400),
            in_flight in 0usize..6,
            n in 1u32..200,
        ) {
            let mut q = LoopSequencer::<()>::new(P, 0, 1, [1.0; 4], 4.0);
            let mut cursor = 0u32;
            // Resends take effect `in_flight` frames after they are asked for.
            let mut asked: Option<(u32, usize)> = None;
            let mut out = Vec::new();
            let mut sent = 0usize;
            while q.next() < n {
                prop_assert!(sent < 100_000, "no progress");
                if let Some((from, at)) = asked {
                    if sent >= at {
                        cursor = from;
                        asked = None;
                    }
                }
                let s = cursor;
                cursor += 1;
                let dropped = lost[sent % lost.len()];
                sent += 1;
                if s >= n + 10 {
                    // The device is ahead; only a resend brings it back.
                    cursor = q.next();
                    continue;
                }
                if dropped {
                    continue;
                }
                if let Some(sample) = q.arrive(loop_frame(s, 0, 0), None, ()).unwrap() {
                    out.push(sample);
                }
                if let (Some(from), None) = (q.resend_from(), asked) {
                    asked = Some((from, sent + in_flight));
                }
            }
            prop_assert_eq!(out.len(), n as usize);
            for (k, s) in out.iter().enumerate() {
                prop_assert_eq!(s.flags, 0);
                prop_assert!((s.t_s - k as f64 * 1e-3).abs() < 1e-9);
            }
            prop_assert_eq!(q.counts().missing_samples, 0);
        }
    }
}
