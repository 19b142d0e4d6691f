//! The spread of the points' results: percentiles, the spread of each checkpoint quantity and
//! the aggregates per controller.
//!
//! `p`-th percentile by linear interpolation between the closest ranks (Hyndman and Fan's
//! type 7, numpy's and R's default): for the n values sorted ascending x₀ ≤ … ≤ xₙ₋₁, the
//! position is h = (n − 1)·p and the value x⌊h⌋ + (h − ⌊h⌋)(x⌊h⌋₊₁ − x⌊h⌋). So p = 0 is the
//! minimum, p = 1 the maximum, p = 0.5 the median (the mean of the two middle values for
//! even n); with one value every percentile is that value.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::grid::{Grid, PointResult};
use crate::control::ControllerKind;
use crate::experiment::summary::CheckpointRow;

/// The `p`-th percentile (0 ≤ p ≤ 1) of values sorted ascending, by linear interpolation
/// between the closest ranks (see the module doc). NaN for no values.
pub fn percentile(sorted: &[f64], p: f64) -> f64 {
    let n = sorted.len();
    if n == 0 {
        return f64::NAN;
    }
    let h = (n - 1) as f64 * p.clamp(0.0, 1.0);
    let lo = h.floor() as usize;
    let hi = (lo + 1).min(n - 1);
    let (a, b, f) = (sorted[lo], sorted[hi], h - lo as f64);
    // On a rank, or between equal values, the value itself: so an infinite one is taken as it
    // is (0 · ∞ would make it NaN). Elsewhere the same sum as ever, the same bits.
    if f == 0.0 || a == b {
        a
    } else {
        a + f * (b - a)
    }
}

/// How one quantity spreads over the points at one checkpoint.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Spread {
    pub min: f64,
    pub p10: f64,
    pub median: f64,
    pub p90: f64,
    pub max: f64,
}

impl Spread {
    /// The spread of the values that are numbers (an infinite e_a, of a point whose reference
    /// had no amplitude, counts: it is the worst); None if there are none.
    pub fn of(values: &[f64]) -> Option<Spread> {
        let sorted = sorted_numbers(values);
        (!sorted.is_empty()).then(|| Spread {
            min: sorted[0],
            p10: percentile(&sorted, 0.1),
            median: percentile(&sorted, 0.5),
            p90: percentile(&sorted, 0.9),
            max: sorted[sorted.len() - 1],
        })
    }
}

/// The values but NaN, sorted ascending (±∞ at the ends).
pub(super) fn sorted_numbers(values: &[f64]) -> Vec<f64> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| !x.is_nan()).collect();
    v.sort_by(f64::total_cmp);
    v
}

/// One row of a controller's table: the spread over the points at checkpoint t0.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckpointSpread {
    /// Window start t0, hours.
    pub t_h: f64,
    /// Points with this checkpoint.
    pub points: usize,
    pub e_a: Spread,
    pub e_m: Spread,
    /// Of each point's max |V| over the window, V.
    pub v_max: Spread,
    /// Of each point's RMS V over the window, V.
    pub v_rms: Spread,
}

/// The worst point of a controller: the largest e_a at any checkpoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Worst {
    pub point: String,
    pub settings: String,
    pub e_a: f64,
    pub t_h: f64,
}

/// Everything the sweep says about one controller.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControllerAggregate {
    pub controller: ControllerKind,
    /// Points of this controller, and those of them with a summary.
    pub points: usize,
    pub with_summary: usize,
    pub checkpoints: Vec<CheckpointSpread>,
    /// Points with saturated_samples > 0, and the count.
    pub saturated: Vec<(String, u64)>,
    /// Points that did not complete, and why.
    pub stopped: Vec<(String, String)>,
    pub worst: Option<Worst>,
}

/// The checkpoints of a controller's points, grouped by t0 (to the microhour), ascending.
pub(super) fn by_checkpoint(
    points: &[PointResult],
    c: ControllerKind,
) -> Vec<(f64, Vec<CheckpointRow>)> {
    let mut groups: BTreeMap<i64, (f64, Vec<CheckpointRow>)> = BTreeMap::new();
    for p in points.iter().filter(|p| p.point.controller == c) {
        for row in p.summary.iter().flat_map(|s| &s.checkpoints) {
            groups
                .entry((row.t_h * 1e6).round() as i64)
                .or_insert_with(|| (row.t_h, Vec::new()))
                .1
                .push(*row);
        }
    }
    groups.into_values().collect()
}

/// The sweep's aggregates, one per controller of the grid.
pub fn aggregate(grid: &Grid, points: &[PointResult]) -> Vec<ControllerAggregate> {
    grid.controllers
        .iter()
        .map(|&c| {
            let mine: Vec<&PointResult> =
                points.iter().filter(|p| p.point.controller == c).collect();
            let checkpoints = by_checkpoint(points, c)
                .into_iter()
                .filter_map(|(t_h, rows)| {
                    let col =
                        |f: fn(&CheckpointRow) -> f64| -> Vec<f64> { rows.iter().map(f).collect() };
                    Some(CheckpointSpread {
                        t_h,
                        points: rows.len(),
                        e_a: Spread::of(&col(|r| r.e_a))?,
                        e_m: Spread::of(&col(|r| r.e_m))?,
                        v_max: Spread::of(&col(|r| r.v_max))?,
                        v_rms: Spread::of(&col(|r| r.v_rms))?,
                    })
                })
                .collect();
            let mut worst: Option<Worst> = None;
            for p in &mine {
                for row in p.summary.iter().flat_map(|s| &s.checkpoints) {
                    if !row.e_a.is_nan() && worst.as_ref().is_none_or(|w| row.e_a > w.e_a) {
                        worst = Some(Worst {
                            point: p.point.name.clone(),
                            settings: grid.describe(&p.point),
                            e_a: row.e_a,
                            t_h: row.t_h,
                        });
                    }
                }
            }
            ControllerAggregate {
                controller: c,
                points: mine.len(),
                with_summary: mine.iter().filter(|p| p.summary.is_some()).count(),
                checkpoints,
                saturated: mine
                    .iter()
                    .filter(|p| p.saturated_samples() > 0)
                    .map(|p| (p.point.name.clone(), p.saturated_samples()))
                    .collect(),
                stopped: mine
                    .iter()
                    .filter(|p| !p.completed())
                    .map(|p| (p.point.name.clone(), p.stop_reason()))
                    .collect(),
                worst,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentile_interpolates_between_ranks() {
        let x = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(percentile(&x, 0.0), 1.0);
        assert_eq!(percentile(&x, 1.0), 4.0);
        assert_eq!(percentile(&x, 0.5), 2.5);
        // h = 3 · 0.9 = 2.7: 3 + 0.7 · (4 − 3).
        assert!((percentile(&x, 0.9) - 3.7).abs() < 1e-12);
        // h = 3 · 0.1 = 0.3.
        assert!((percentile(&x, 0.1) - 1.3).abs() < 1e-12);
        assert_eq!(percentile(&[5.0], 0.9), 5.0);
        assert!(percentile(&[], 0.5).is_nan());
        let ten: Vec<f64> = (1..=10).map(f64::from).collect();
        assert!((percentile(&ten, 0.9) - 9.1).abs() < 1e-12);
        assert_eq!(percentile(&ten, 0.5), 5.5);
        // An infinite value is the top of the spread, not dropped, nor made NaN.
        let inf = [1.0, 2.0, f64::INFINITY];
        assert_eq!(percentile(&inf, 1.0), f64::INFINITY);
        assert_eq!(percentile(&inf, 0.9), f64::INFINITY);
        assert_eq!(percentile(&inf, 0.5), 2.0);
        assert_eq!(Spread::of(&inf).unwrap().max, f64::INFINITY);
        let s = Spread::of(&[3.0, f64::NAN, 1.0, 2.0]).unwrap();
        assert_eq!((s.min, s.median, s.max), (1.0, 2.0, 3.0));
        assert!(Spread::of(&[f64::NAN]).is_none());
    }
}
