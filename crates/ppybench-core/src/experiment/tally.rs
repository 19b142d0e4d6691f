//! The per-sample accounting of a run: samples, missing samples, the guard's voltage figures
//! and the e_a / e_m metrics, all counted from the record as the log holds it. The live runner
//! and replay's recompute both feed their records through [`Tally::record`], so a replay of a
//! complete log reproduces the run's figures by construction, not by keeping two copies alike.

use crate::experiment::guard::GuardStats;
use crate::experiment::metrics::Metrics;
use crate::experiment::record::Record;
use crate::experiment::runner::RunInfo;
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
    v_warn: f64,
    h: f64,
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
            v_warn,
            h,
        }
    }

    /// Account for one record, rounded as the log holds it.
    #[inline(always)]
    pub fn record(&mut self, rec: &Record) {
        self.samples += 1;
        self.last_t = rec.t_s;
        self.dropped += u64::from(rec.flags & (flags::MISSING | flags::CORRUPT) != 0);
        self.overrange += u64::from(rec.flags & flags::OVERRANGE != 0);
        self.guard.record(rec.v_V, rec.flags, self.v_warn, self.h);
        self.metrics.push(rec.t_s, rec.ym_mm, rec.y_mm, rec.v_V);
    }

    /// Close the last metric window at the end of the last sample's step.
    pub fn finish(&mut self) {
        self.metrics.finish(self.last_t + self.h);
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
        }
    }
}
