//! The per-sample accounting of a run: samples, missing samples, the guard's voltage figures
//! and the e_a / e_m metrics, all counted from the record as the log holds it. The live runner
//! and replay's recompute both feed their records through [`Tally::record`], so a replay of a
//! complete log reproduces the run's figures by construction, not by keeping two copies alike.

use crate::experiment::drying::{Counted, DryingObserver, ObserverRow, ObserverSummary};
use crate::experiment::guard::GuardStats;
use crate::experiment::info::RunInfo;
use crate::experiment::metrics::Metrics;
use crate::experiment::record::Record;
use crate::experiment::stop::StopReason;
use crate::experiment::summary::{CheckpointRow, Summary};
use crate::plant::flags;

/// What a run has counted so far.
#[derive(Debug, Clone)]
pub struct Tally {
    pub samples: u64,
    /// Samples the plant flagged missing or corrupt.
    pub dropped: u64,
    /// Samples the plant flagged overrange (the sensor at the end of its range).
    pub overrange: u64,
    pub guard: GuardStats,
    pub metrics: Metrics,
    /// Plant time of the last record, s.
    pub last_t: f64,
    /// The drying observer, fed from the same records (None: not asked for).
    pub drying: Option<DryingObserver>,
    /// The observer's state at each checkpoint (taken at its first update after the
    /// checkpoint's window closed, or at the end).
    pub drying_rows: Vec<ObserverRow>,
    v_warn: f64,
    h: f64,
    /// False: [`Tally::record`] leaves the metric windows alone (see [`Tally::without_metrics`]).
    count_metrics: bool,
    /// Counted only when asked ([`Tally::with_output_range`]).
    pub output_range: Option<OutputRange>,
}

/// The sensor's readings' range and the samples held at a range (the guard's limit or the
/// plant's own input range): what an open-loop run reports of its output.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OutputRange {
    /// Least and greatest finite reading (`yraw_mm`), mm; ±infinity before the first.
    pub y_min: f64,
    pub y_max: f64,
    /// Samples flagged saturated or input-clamped.
    pub clamped: u64,
}

impl OutputRange {
    fn new() -> OutputRange {
        OutputRange {
            y_min: f64::INFINITY,
            y_max: f64::NEG_INFINITY,
            clamped: 0,
        }
    }

    #[inline(always)]
    fn record(&mut self, rec: &Record) {
        // The sensor's reading, not the 30 Hz-filtered output the loop would feed back.
        if rec.yraw_mm.is_finite() {
            self.y_min = self.y_min.min(rec.yraw_mm);
            self.y_max = self.y_max.max(rec.yraw_mm);
        }
        self.clamped += u64::from(rec.flags & (flags::SATURATED | flags::INPUT_CLAMPED) != 0);
    }
}

impl Tally {
    /// Counting for a run sampled every `h` s whose warning level is `v_warn`.
    pub fn new(metrics: Metrics, v_warn: f64, h: f64) -> Tally {
        Tally {
            samples: 0,
            dropped: 0,
            overrange: 0,
            guard: GuardStats::default(),
            metrics,
            last_t: 0.0,
            drying: None,
            drying_rows: Vec::new(),
            v_warn,
            h,
            count_metrics: true,
            output_range: None,
        }
    }

    /// Count everything but the e_a / e_m windows: for a run whose front end shows none of
    /// them and that writes no log (the open loop without `--csv`, where they were a seventh of
    /// the loop's instructions). Its summary has no checkpoints, and the drying observer no
    /// checkpoint rows.
    pub fn without_metrics(mut self) -> Tally {
        self.count_metrics = false;
        self
    }

    /// Count the output's range as well ([`OutputRange`]). In the tally rather than in a
    /// front end's observer: an observer called for every sample costs the loop a [`Live`]
    /// view and a dynamic call (~55 instructions a sample in the open loop; this, ~10).
    ///
    /// [`Live`]: crate::experiment::runner::Live
    pub fn with_output_range(mut self) -> Tally {
        self.output_range = Some(OutputRange::new());
        self
    }

    /// Feed `observer` from the records too.
    pub fn with_drying(mut self, observer: DryingObserver) -> Tally {
        self.drying = Some(observer);
        self
    }

    /// True when the drying observer works on the record at `t_s` (then call
    /// [`Tally::observe`] with it): one comparison on the other samples.
    #[inline(always)]
    pub fn drying_due(&self, t_s: f64) -> bool {
        self.drying.as_ref().is_some_and(|d| d.due(t_s))
    }

    /// The drying observer's update on `rec` (already counted by [`Tally::record`]) with the
    /// plant's truth (NaN where unknown) and the guard's counts so far (whether it clipped,
    /// whether the estimator's bound acted since the last update: counted per sample anyway).
    /// Returns true when a checkpoint row was added.
    #[cold]
    pub fn observe(&mut self, rec: &Record, truth: [f64; 2]) -> bool {
        let Some(d) = &mut self.drying else {
            return false;
        };
        let counted = Counted {
            saturated: self.guard.saturated_samples,
            p_bound: self.guard.p_bound_samples,
        };
        d.update(rec, truth, counted);
        self.catch_up_rows()
    }

    fn catch_up_rows(&mut self) -> bool {
        let Some(d) = &self.drying else {
            return false;
        };
        let due = self.metrics.checkpoints().len();
        let added = self.drying_rows.len() < due;
        while self.drying_rows.len() < due {
            self.drying_rows
                .push(ObserverRow::new(d.state(), d.v_warn()));
        }
        added
    }

    /// Account for one record, rounded as the log holds it.
    #[inline(always)]
    pub fn record(&mut self, rec: &Record) {
        self.samples += 1;
        self.last_t = rec.t_s;
        self.dropped += u64::from(rec.flags & (flags::MISSING | flags::CORRUPT) != 0);
        self.overrange += u64::from(rec.flags & flags::OVERRANGE != 0);
        self.guard.record(rec.v_V, rec.flags, self.v_warn, self.h);
        if self.count_metrics {
            self.metrics.push(rec.t_s, rec.ym_mm, rec.y_mm, rec.v_V);
        }
        if let Some(range) = &mut self.output_range {
            range.record(rec);
        }
    }

    /// Close the last metric window at the end of the last sample's step.
    pub fn finish(&mut self) {
        self.metrics.finish(self.last_t + self.h);
        self.catch_up_rows();
    }

    /// The summary of a run from its facts and these counts (no pacing figures, no log path:
    /// the front end adds what it knows).
    pub fn summary(&self, info: &RunInfo, stop_reason: StopReason, wall_s: f64) -> Summary {
        let g = &self.guard;
        Summary {
            profile: info.profile.clone(),
            controller: info.controller.clone(),
            plant: info.plant.clone(),
            seed: info.seed,
            samples: self.samples,
            duration_s: self.samples as f64 * info.h,
            wall_s,
            checkpoints: self
                .metrics
                .checkpoints()
                .iter()
                .map(CheckpointRow::from)
                .collect(),
            saturated_samples: g.saturated_samples,
            dropped_samples: self.dropped,
            p_bound_samples: g.p_bound_samples,
            overrange_samples: self.overrange,
            above_warn_s: g.above_warn_s,
            longest_above_warn_s: g.longest_above_warn_s,
            v_max: g.v_max_abs,
            stop_reason,
            achieved_hz: None,
            jitter_p99_s: None,
            log: None,
            link: Default::default(),
            observer: self.drying.as_ref().map(|d| ObserverSummary {
                method: d.config().method,
                v_warn: d.v_warn(),
                checkpoints: self.drying_rows.clone(),
                at_end: ObserverRow::new(d.state(), d.v_warn()),
            }),
            profile_hash: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(yraw_mm: f64, flags: u32) -> Record {
        Record {
            yraw_mm,
            flags,
            ..Record::default()
        }
    }

    /// The range is of finite readings only (a missing sample's NaN, an infinity never
    /// widen it), and a sample counts once as held however many of the two flags it has.
    #[test]
    fn the_output_range_is_of_finite_readings_and_counts_each_held_sample_once() {
        let h = 1e-3;
        let metrics = Metrics::new(100.0, 1800.0, 10.0, h);
        let mut plain = Tally::new(metrics.clone(), 1.5, h);
        let mut tally = Tally::new(metrics, 1.5, h).with_output_range();
        let recs = [
            rec(f64::NAN, flags::MISSING),
            rec(0.25, 0),
            rec(-0.5, flags::SATURATED),
            rec(f64::INFINITY, flags::INPUT_CLAMPED),
            rec(1.75, flags::SATURATED | flags::INPUT_CLAMPED),
            rec(f64::NEG_INFINITY, flags::OVERRANGE),
        ];
        for r in &recs {
            plain.record(r);
            tally.record(r);
        }
        assert_eq!(plain.output_range, None, "counted without being asked");
        let range = tally.output_range.unwrap();
        assert_eq!((range.y_min, range.y_max, range.clamped), (-0.5, 1.75, 3));
        assert_eq!(tally.samples, 6);
    }
}
