//! The grid of a sweep: its points in order, each point's overrides and description, and what
//! became of a point ([`PointResult`]).
//!
//! Points are numbered from 1 (`point-0001`, …), so that line N of `sweep --list` is point N
//! (a Slurm array task id picks its line with `sed -n "${ID}p"`). The order is controller
//! (outermost), then the `--vary` keys in the order given (the first outermost), then the seed.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

use super::args::{check_vary_key, no_repeats, Vary, MAX_POINTS};
use crate::control::ControllerKind;
use crate::experiment::summary::Summary;

/// What a sweep runs: the profile and overrides common to all points, and the grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Grid {
    /// `--profile` as given (a built-in name or a path).
    pub profile: String,
    /// `--duration`, s (None: the profile's).
    pub duration_s: Option<f64>,
    /// `--set` overrides for every point, in order (a point's `--vary` values come after).
    pub sets: Vec<String>,
    pub seeds: Vec<u64>,
    pub controllers: Vec<ControllerKind>,
    pub vary: Vec<Vary>,
}

/// One point of a grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Point {
    /// From 1, in grid order.
    pub index: usize,
    /// `point-0001`: names its summary file, its log and its rows.
    pub name: String,
    pub controller: ControllerKind,
    pub seed: u64,
    /// The varied keys and this point's values.
    pub vary: BTreeMap<String, String>,
}

impl Grid {
    /// Points in the grid, or an error when there are more than [`MAX_POINTS`].
    pub fn size(&self) -> Result<usize> {
        let mut n = self.seeds.len().max(1);
        for count in std::iter::once(self.controllers.len().max(1))
            .chain(self.vary.iter().map(|v| v.values.len()))
        {
            n = n
                .checked_mul(count)
                .filter(|&n| n <= MAX_POINTS)
                .with_context(|| format!("the grid has more than {MAX_POINTS} points"))?;
        }
        Ok(n)
    }

    /// What the command line's parsers make sure of, checked again for a grid read from a
    /// file (`points.json`): seeds, controllers and every `--vary` present, none repeated, a
    /// positive duration, at most [`MAX_POINTS`] points. The number of points.
    pub fn check(&self) -> Result<usize> {
        if self.seeds.is_empty() {
            bail!("no seeds");
        }
        no_repeats(&self.seeds, "seed")?;
        if self.controllers.is_empty() {
            bail!("no controllers");
        }
        no_repeats(
            &self
                .controllers
                .iter()
                .map(|k| k.as_str())
                .collect::<Vec<_>>(),
            "controller",
        )?;
        let keys: Vec<&String> = self.vary.iter().map(|v| &v.key).collect();
        no_repeats(&keys, "--vary key")?;
        for v in &self.vary {
            check_vary_key(&v.key)?;
            if v.values.is_empty() {
                bail!("--vary {} has no values", v.key);
            }
            if v.values.iter().any(|x| x.trim().is_empty()) {
                bail!("--vary {} has an empty value", v.key);
            }
            no_repeats(&v.values, &format!("--vary {} value", v.key))?;
        }
        if let Some(d) = self.duration_s {
            if !(d.is_finite() && d > 0.0) {
                bail!("duration_s {d} is not a run length (a positive number of seconds)");
            }
        }
        self.size()
    }

    /// Every point, in grid order (see the module doc).
    pub fn points(&self) -> Vec<Point> {
        let mut combos: Vec<BTreeMap<String, String>> = vec![BTreeMap::new()];
        for v in &self.vary {
            combos = combos
                .iter()
                .flat_map(|c| {
                    v.values.iter().map(move |value| {
                        let mut c = c.clone();
                        c.insert(v.key.clone(), value.clone());
                        c
                    })
                })
                .collect();
        }
        let mut points = Vec::new();
        for &controller in &self.controllers {
            for combo in &combos {
                for &seed in &self.seeds {
                    let index = points.len() + 1;
                    points.push(Point {
                        index,
                        name: point_name(index),
                        controller,
                        seed,
                        vary: combo.clone(),
                    });
                }
            }
        }
        points
    }

    /// The `--set` overrides of a point: the common ones, then its `--vary` values.
    pub fn sets_of(&self, p: &Point) -> Vec<String> {
        let mut sets = self.sets.clone();
        for v in &self.vary {
            if let Some(value) = p.vary.get(&v.key) {
                sets.push(format!("{}={value}", v.key));
            }
        }
        sets
    }

    /// `adaptive, seed 3, controller.estimator.beta=0.1` (the varied keys in grid order).
    pub fn describe(&self, p: &Point) -> String {
        let mut s = format!("{}, seed {}", p.controller.as_str(), p.seed);
        for v in &self.vary {
            if let Some(value) = p.vary.get(&v.key) {
                let _ = write!(s, ", {}={value}", v.key);
            }
        }
        s
    }
}

pub fn point_name(index: usize) -> String {
    format!("point-{index:04}")
}

/// A point and what became of it: its summary, or why there is none.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PointResult {
    #[serde(flatten)]
    pub point: Point,
    pub summary: Option<Summary>,
    /// Why there is no summary (the run could not start, or its file is missing at a merge).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// The point has no result yet: the sweep was stopped before it ran or while it ran, or
    /// its summary is missing at a merge. `sweep --resume` runs it.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub not_run: bool,
}

impl PointResult {
    /// A point that ran (to its end or not: a point that stops early is a result).
    pub fn ran(point: Point, summary: Summary) -> PointResult {
        PointResult {
            point,
            summary: Some(summary),
            error: None,
            not_run: false,
        }
    }

    /// A point whose run failed before it had a summary.
    pub fn failed(point: Point, error: String) -> PointResult {
        PointResult {
            point,
            summary: None,
            error: Some(error),
            not_run: false,
        }
    }

    /// A point without a result yet, and why; `why` starts with "not run", which is also its
    /// row's stop_reason in sweep.csv.
    pub fn not_run(point: Point, why: String) -> PointResult {
        PointResult {
            point,
            summary: None,
            error: Some(why),
            not_run: true,
        }
    }

    /// True when the point ran to its planned end.
    pub fn completed(&self) -> bool {
        self.summary.as_ref().is_some_and(Summary::completed)
    }

    pub fn stop_reason(&self) -> String {
        match (&self.summary, &self.error) {
            (Some(s), _) => s.stop_reason.to_string(),
            (None, Some(e)) => e.clone(),
            (None, None) => "not run".into(),
        }
    }

    pub fn saturated_samples(&self) -> u64 {
        self.summary.as_ref().map_or(0, |s| s.saturated_samples)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::sweep::fixtures::grid;

    #[test]
    fn grid_is_the_product_in_order() {
        let g = grid();
        assert_eq!(g.size().unwrap(), 2 * 2 * 3 * 2);
        let pts = g.points();
        assert_eq!(pts.len(), 24);
        assert_eq!(pts[0].name, "point-0001");
        assert_eq!(pts[23].index, 24);
        // Seed innermost, then the last --vary, the first, the controller outermost.
        assert_eq!((pts[0].seed, pts[1].seed), (1, 2));
        assert_eq!(pts[1].vary["b.y"], "0.0");
        assert_eq!(pts[2].vary["b.y"], "1.0");
        assert_eq!(pts[3].vary["a.x"], "1");
        assert_eq!(pts[4].vary["a.x"], "2");
        assert_eq!(pts[11].controller, ControllerKind::Adaptive);
        assert_eq!(pts[12].controller, ControllerKind::Pid);
        assert_eq!(
            g.sets_of(&pts[5]),
            ["sim.sensor.noise_sd_mm=0.001", "a.x=2", "b.y=0.0"]
        );
        assert_eq!(g.describe(&pts[5]), "adaptive, seed 2, a.x=2, b.y=0.0");
        let mut big = grid();
        big.seeds = (0..50_000).collect();
        assert!(big.size().unwrap_err().to_string().contains("more than"));
    }
}
