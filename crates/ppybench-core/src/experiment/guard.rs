//! The one voltage safety gate (see `docs/architecture.md`): every command passes here before the plant.
//!
//! It clips to ±v_limit, counts saturated samples, accumulates time above v_warn (the level
//! above which the paper damaged an actuator) and its longest stretch, and says when that
//! time has used up the profile's budget so the runner can stop safely.

use crate::config::{check, in_range, Invalid};
use crate::plant::flags;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq)]
pub struct Guard {
    v_limit: f64,
    v_warn: f64,
    budget_s: f64,
    forecast_stop_s: f64,
}

/// Counters shown live and in the summary.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct GuardStats {
    /// Samples whose command was clipped to ±v_limit.
    pub saturated_samples: u64,
    /// Total time with |V| > v_warn, s.
    pub above_warn_s: f64,
    /// Longest uninterrupted stretch with |V| > v_warn, s.
    pub longest_above_warn_s: f64,
    /// The present stretch above v_warn, s (0 when below).
    pub current_above_warn_s: f64,
    /// Largest |V| applied, V.
    pub v_max_abs: f64,
    /// Samples on which the estimator's bound on P acted (flag `P_BOUND`).
    pub p_bound_samples: u64,
}

impl GuardStats {
    /// Account for one step of `h` s with `v` applied and the sample's `flags`. The live
    /// guard and a replay of its log both count through here, so their figures agree.
    pub fn record(&mut self, v: f64, sample_flags: u32, v_warn: f64, h: f64) {
        self.saturated_samples += u64::from(sample_flags & flags::SATURATED != 0);
        self.p_bound_samples += u64::from(sample_flags & flags::P_BOUND != 0);
        self.v_max_abs = self.v_max_abs.max(v.abs());
        if v.abs() > v_warn {
            self.above_warn_s += h;
            self.current_above_warn_s += h;
            self.longest_above_warn_s = self.longest_above_warn_s.max(self.current_above_warn_s);
        } else {
            self.current_above_warn_s = 0.0;
        }
    }
}

impl Guard {
    pub fn new(cfg: &GuardConfig) -> Guard {
        Guard {
            v_limit: cfg.v_limit,
            v_warn: cfg.v_warn,
            budget_s: cfg.above_warn_budget_s,
            forecast_stop_s: cfg.forecast_stop_s,
        }
    }

    /// Some(reason) when the drying observer forecasts |V| above v_warn sooner than
    /// `forecast_stop_s` (the early edge of its band, `early_s` from now; 0 = never stop).
    pub fn forecast_stop(&self, early_s: Option<f64>) -> Option<String> {
        let early = early_s.filter(|_| self.forecast_stop_s > 0.0)?;
        (early < self.forecast_stop_s).then(|| {
            format!(
                "forecast: the reference needs more than {} V in {:.0} s or less \
                 (guard.forecast_stop_s = {} s)",
                self.v_warn, early, self.forecast_stop_s
            )
        })
    }

    /// The voltage to apply for a command, and the sample flags it earns. The runner then
    /// accounts for what was applied, as logged, with [`GuardStats::record`]. A non-finite
    /// command (a controller fault) becomes 0 V and counts as saturated, so it is visible
    /// rather than silently passed on.
    pub fn clip(&self, v_cmd: f64) -> (f64, u32) {
        let mut sample_flags = 0;
        let v = if !v_cmd.is_finite() {
            sample_flags |= flags::SATURATED;
            0.0
        } else if v_cmd.abs() > self.v_limit {
            sample_flags |= flags::SATURATED;
            self.v_limit.copysign(v_cmd)
        } else {
            v_cmd
        };
        if v.abs() > self.v_warn {
            sample_flags |= flags::ABOVE_WARN;
        }
        (v, sample_flags)
    }

    /// Some(reason) once the time above v_warn in `stats` exceeds the budget (0 = no budget).
    pub fn budget_exceeded(&self, stats: &GuardStats) -> Option<String> {
        (self.budget_s > 0.0 && stats.above_warn_s > self.budget_s).then(|| {
            format!(
                "voltage budget used up: {:.3} s above {} V (budget {} s)",
                stats.above_warn_s, self.v_warn, self.budget_s
            )
        })
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GuardConfig {
    /// Commands are clipped to ±v_limit, V, 0.01 … 10 (a trilayer is damaged above ~1.5 V).
    pub v_limit: f64,
    /// Level above which sustained voltage damages an actuator, V, 0.01 … 10 (at most v_limit).
    pub v_warn: f64,
    /// Stop the run safely once the total time above v_warn exceeds this, s (0 = never),
    /// 0 … 1e7.
    pub above_warn_budget_s: f64,
    /// Stop the run safely once the drying observer forecasts that the reference needs more
    /// than v_warn within this many seconds (the early edge of its band), s (0 = never),
    /// 0 … 1e7.
    pub forecast_stop_s: f64,
}

impl Default for GuardConfig {
    fn default() -> Self {
        GuardConfig {
            v_limit: 1.6,
            v_warn: 1.5,
            above_warn_budget_s: 0.0,
            forecast_stop_s: 0.0,
        }
    }
}

impl GuardConfig {
    /// Levels within 0.01 … 10 V with v_warn ≤ v_limit, a budget within 0 … 1e7 s.
    pub fn validate(&self) -> Result<(), Invalid> {
        in_range("v_limit", self.v_limit, 0.01, 10.0, "V")?;
        in_range("v_warn", self.v_warn, 0.01, 10.0, "V")?;
        in_range(
            "above_warn_budget_s",
            self.above_warn_budget_s,
            0.0,
            1e7,
            "s",
        )?;
        in_range("forecast_stop_s", self.forecast_stop_s, 0.0, 1e7, "s")?;
        check(
            self.v_warn <= self.v_limit,
            "v_warn",
            format!(
                "must be <= guard.v_limit ({} > {})",
                self.v_warn, self.v_limit
            ),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn guard(budget: f64) -> Guard {
        Guard::new(&GuardConfig {
            v_limit: 1.6,
            v_warn: 1.5,
            above_warn_budget_s: budget,
            forecast_stop_s: 0.0,
        })
    }

    /// Clip a command and count what was applied, as the runner does.
    fn step(g: &Guard, stats: &mut GuardStats, cmd: f64) -> (f64, u32) {
        let (v, f) = g.clip(cmd);
        stats.record(v, f, 1.5, 1e-3);
        (v, f)
    }

    #[test]
    fn clips_and_counts() {
        let (g, mut stats) = (guard(0.0), GuardStats::default());
        assert_eq!(step(&g, &mut stats, 1.0), (1.0, 0));
        let (v, f) = step(&g, &mut stats, -3.0);
        assert_eq!(v, -1.6);
        assert_eq!(f, flags::SATURATED | flags::ABOVE_WARN);
        let (v, f) = step(&g, &mut stats, f64::NAN);
        assert_eq!((v, f), (0.0, flags::SATURATED));
        assert_eq!(stats.saturated_samples, 2);
        assert_eq!(stats.v_max_abs, 1.6);
    }

    #[test]
    fn stretches_above_warning_and_budget() {
        let (g, mut stats) = (guard(0.0045), GuardStats::default());
        for _ in 0..3 {
            step(&g, &mut stats, 1.55);
        }
        step(&g, &mut stats, 0.0);
        assert!(g.budget_exceeded(&stats).is_none());
        for _ in 0..2 {
            step(&g, &mut stats, 1.55);
        }
        assert!((stats.above_warn_s - 5e-3).abs() < 1e-12);
        assert!((stats.longest_above_warn_s - 3e-3).abs() < 1e-12);
        assert!(g.budget_exceeded(&stats).unwrap().contains("budget"));
        assert!(guard(0.0).budget_exceeded(&stats).is_none());
    }
}
