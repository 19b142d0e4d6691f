//! Sweeps (`ppybench sweep`): a grid of runs over seeds, controllers and profile keys, and the
//! spread of their results. This module is the pure part — parsing the grid, naming its points,
//! aggregating the points' summaries (median, percentiles, worst), the sweep's `--fail-if`, the
//! CSV rows and the table. Running the points and reading or writing files is
//! `commands::sweep`'s.
//!
//! # The grid
//!
//! Points are numbered from 1 (`point-0001`, …), so that line N of `sweep --list` is point N
//! (a Slurm array task id picks its line with `sed -n "${ID}p"`). The order is controller
//! (outermost), then the `--vary` keys in the order given (the first outermost), then the seed.
//!
//! # Percentiles
//!
//! `p`-th percentile by linear interpolation between the closest ranks (Hyndman and Fan's
//! type 7, numpy's and R's default): for the n values sorted ascending x₀ ≤ … ≤ xₙ₋₁, the
//! position is h = (n − 1)·p and the value x⌊h⌋ + (h − ⌊h⌋)(x⌊h⌋₊₁ − x⌊h⌋). So p = 0 is the
//! minimum, p = 1 the maximum, p = 0.5 the median (the mean of the two middle values for
//! even n); with one value every percentile is that value.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

use crate::control::ControllerKind;
use crate::experiment::summary::{parse_threshold, CheckpointRow, Op, Summary};

/// Refuse grids larger than this (a typo such as `--seeds 1..1000000000` must not start).
pub const MAX_POINTS: usize = 100_000;

pub const SEEDS_FORMS: &str = "an inclusive range LO..HI (1..16 is 16 seeds), a list 1,2,5, \
or one seed 3";
pub const VARY_FORMS: &str = "SECTION.KEY=V1,V2,... (values as for --set) or \
SECTION.KEY=LO..HI:N (N >= 2 numbers evenly spaced from LO to HI, both included)";
/// What `--controllers` takes: a list of the core's controllers.
pub fn controllers_forms() -> String {
    format!("a list of {} (e.g. adaptive,pid)", ControllerKind::names())
}

/// `--seeds`: `1..16` (inclusive), `1,2,5` or `3`.
pub fn parse_seeds(text: &str) -> Result<Vec<u64>> {
    let t = text.trim();
    let num = |s: &str| -> Result<u64> {
        s.trim().parse::<u64>().with_context(|| {
            format!(
                "'{}' is not a seed (a whole number >= 0); expected {SEEDS_FORMS}",
                s.trim()
            )
        })
    };
    let seeds: Vec<u64> = if let Some((lo, hi)) = t.split_once("..") {
        let (lo, hi) = (num(lo)?, num(hi)?);
        if lo > hi {
            bail!("'{t}' is an empty range ({lo} > {hi}); expected {SEEDS_FORMS}");
        }
        if hi - lo >= MAX_POINTS as u64 {
            bail!("'{t}' has more than {MAX_POINTS} seeds");
        }
        (lo..=hi).collect()
    } else {
        t.split(',').map(num).collect::<Result<_>>()?
    };
    no_repeats(&seeds, "seed")?;
    Ok(seeds)
}

/// `--controllers`: `adaptive,pid,fixed-mf`.
pub fn parse_controllers(text: &str) -> Result<Vec<ControllerKind>> {
    let kinds = text
        .split(',')
        .map(|c| {
            let c = c.trim();
            c.parse::<ControllerKind>().map_err(|_| {
                anyhow::anyhow!("unknown controller '{c}'; expected {}", controllers_forms())
            })
        })
        .collect::<Result<Vec<_>>>()?;
    no_repeats(
        &kinds.iter().map(|k| k.as_str()).collect::<Vec<_>>(),
        "controller",
    )?;
    Ok(kinds)
}

/// The first item given twice, if any: in O(n) (a range of 100 000 seeds or values is checked
/// at once, where comparing each with all before it took seconds).
fn no_repeats<T: Eq + std::hash::Hash + std::fmt::Debug>(items: &[T], what: &str) -> Result<()> {
    let mut seen = std::collections::HashSet::with_capacity(items.len());
    if let Some(x) = items.iter().find(|x| !seen.insert(*x)) {
        bail!("{what} {x:?} is given twice");
    }
    Ok(())
}

/// One `--vary KEY=…`: a profile key and the values it takes (as `--set` would write them).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Vary {
    pub key: String,
    pub values: Vec<String>,
}

/// Keys the sweep sets itself.
const OWN_KEYS: [(&str, &str); 3] = [
    ("experiment.seed", "--seeds"),
    ("controller.kind", "--controllers"),
    (
        "experiment.speed",
        "nothing (sweep points always run as fast as they can)",
    ),
];

impl std::str::FromStr for Vary {
    type Err = anyhow::Error;

    fn from_str(text: &str) -> Result<Vary> {
        let Some((key, spec)) = text.split_once('=') else {
            bail!("no '=' in '{text}'; expected {VARY_FORMS}");
        };
        let key = key.trim();
        check_vary_key(key)?;
        let spec = spec.trim();
        let values = match spec.rsplit_once(':') {
            Some((range, n)) if range.contains("..") => linspace(range, n)?,
            _ => spec
                .split(',')
                .map(|v| {
                    let v = v.trim();
                    if v.is_empty() {
                        bail!("an empty value in '{spec}'; expected {VARY_FORMS}");
                    }
                    Ok(v.to_string())
                })
                .collect::<Result<Vec<_>>>()?,
        };
        no_repeats(&values, "value")?;
        Ok(Vary {
            key: key.to_string(),
            values,
        })
    }
}

/// A `--vary` key: dotted words, and none the sweep sets itself.
fn check_vary_key(key: &str) -> Result<()> {
    let good_key = !key.is_empty()
        && key.split('.').all(|part| {
            !part.is_empty()
                && part
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        });
    if !good_key {
        bail!("'{key}' is not a profile key (section.key); expected {VARY_FORMS}");
    }
    if let Some((_, instead)) = OWN_KEYS.iter().find(|(k, _)| *k == key) {
        bail!("{key} is set by the sweep: use {instead}");
    }
    Ok(())
}

/// `LO..HI` and `N`: N numbers evenly spaced from LO to HI, both ends included, written as TOML
/// floats (`0.2`, `1.0`, `1e-5`) rounded to 12 significant digits (so 0.1..0.3:3 gives 0.2, not
/// 0.20000000000000004).
fn linspace(range: &str, n: &str) -> Result<Vec<String>> {
    let (lo, hi) = range.split_once("..").unwrap_or((range, ""));
    let num = |s: &str| -> Result<f64> {
        match s.trim().parse::<f64>() {
            Ok(x) if x.is_finite() => Ok(x),
            _ => bail!("'{}' is not a number; expected {VARY_FORMS}", s.trim()),
        }
    };
    let (lo, hi) = (num(lo)?, num(hi)?);
    let n: usize = n.trim().parse().with_context(|| {
        format!(
            "'{}' is not a count of points; expected {VARY_FORMS}",
            n.trim()
        )
    })?;
    if n == 0 {
        bail!("'{range}:0' is an empty range (0 points); expected {VARY_FORMS}");
    }
    if lo > hi {
        bail!("'{range}' is an empty range ({lo} > {hi}); expected {VARY_FORMS}");
    }
    if n == 1 && lo != hi {
        bail!("'{range}:1' cannot hold both ends with one point: give N >= 2");
    }
    if n > MAX_POINTS {
        bail!("'{range}:{n}' has more than {MAX_POINTS} points");
    }
    Ok((0..n)
        .map(|i| {
            let t = if n == 1 {
                0.0
            } else {
                i as f64 / (n - 1) as f64
            };
            // Both ends exactly: lo·(1 − t) + hi·t.
            let x = lo * (1.0 - t) + hi * t;
            let x: f64 = format!("{x:.11e}").parse().unwrap_or(x);
            format!("{x:?}")
        })
        .collect())
}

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
    sorted[lo] + (h - lo as f64) * (sorted[hi] - sorted[lo])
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
    /// The spread of the finite values; None if there are none.
    pub fn of(values: &[f64]) -> Option<Spread> {
        let sorted = sorted_finite(values);
        (!sorted.is_empty()).then(|| Spread {
            min: sorted[0],
            p10: percentile(&sorted, 0.1),
            median: percentile(&sorted, 0.5),
            p90: percentile(&sorted, 0.9),
            max: sorted[sorted.len() - 1],
        })
    }
}

fn sorted_finite(values: &[f64]) -> Vec<f64> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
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
fn by_checkpoint(points: &[PointResult], c: ControllerKind) -> Vec<(f64, Vec<CheckpointRow>)> {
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
                    if row.e_a.is_finite() && worst.as_ref().is_none_or(|w| row.e_a > w.e_a) {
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

/// `sweep.json`: the grid, every point with its summary, and the aggregates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepDoc {
    /// ppybench's version that wrote it.
    pub version: String,
    /// The resolved profile's name (the `profile` of the points' summaries).
    pub profile: String,
    pub grid: Grid,
    pub points: Vec<PointResult>,
    /// False when points have no result yet (the sweep was stopped, or a merge is missing
    /// summaries): the aggregates are over the points done only. (Files written before this
    /// field existed were always complete.)
    #[serde(default = "complete_by_default")]
    pub complete: bool,
    /// Points with a result (a summary, or the error that kept one from running), and points
    /// without one ([`PointResult::not_run`]).
    #[serde(default)]
    pub points_done: usize,
    #[serde(default)]
    pub points_not_run: usize,
    pub aggregates: Vec<ControllerAggregate>,
    /// Wall-clock time of the whole sweep, s (a merge or a resumed sweep has none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wall_s: Option<f64>,
}

fn complete_by_default() -> bool {
    true
}

impl SweepDoc {
    pub fn new(
        profile: String,
        grid: Grid,
        points: Vec<PointResult>,
        wall_s: Option<f64>,
    ) -> SweepDoc {
        let aggregates = aggregate(&grid, &points);
        let points_not_run = points.iter().filter(|p| p.not_run).count();
        SweepDoc {
            version: env!("CARGO_PKG_VERSION").to_string(),
            profile,
            grid,
            complete: points_not_run == 0,
            points_done: points.len() - points_not_run,
            points_not_run,
            points,
            aggregates,
            wall_s,
        }
    }

    /// Per controller: e_a, e_m and max |V| at every checkpoint (median, p90, max over the
    /// points), then the points that saturated or did not complete, and the worst point.
    pub fn table(&self) -> String {
        let mut out = String::new();
        let count = |n: usize, what: &str| format!("{n} {what}{}", if n == 1 { "" } else { "s" });
        let _ = writeln!(
            out,
            "\n{} sweep: {} ({} × {}{})",
            self.profile,
            count(self.points.len(), "point"),
            count(self.grid.seeds.len(), "seed"),
            count(self.grid.controllers.len(), "controller"),
            self.grid
                .vary
                .iter()
                .map(|v| format!(" × {} values of {}", v.values.len(), v.key))
                .collect::<String>()
        );
        for a in &self.aggregates {
            let _ = writeln!(
                out,
                "\n{}: {} points ({} with a summary); e_a, e_m [%] and max|V| [V] over the points at each checkpoint",
                a.controller.as_str(),
                a.points,
                a.with_summary
            );
            let _ = writeln!(
                out,
                "{:>7} {:>4} | {:>24} | {:>24} | {:>24}",
                "t0 [h]", "n", "e_a [%]", "e_m [%]", "max|V| [V]"
            );
            let _ = writeln!(
                out,
                "{:>7} {:>4} | {:>7} {:>8} {:>7} | {:>7} {:>8} {:>7} | {:>7} {:>8} {:>7}",
                "", "", "median", "p90", "max", "median", "p90", "max", "median", "p90", "max"
            );
            for c in &a.checkpoints {
                let _ = writeln!(
                    out,
                    "{:>7.3} {:>4} | {:>7.2} {:>8.2} {:>7.2} | {:>7.2} {:>8.2} {:>7.2} | {:>7.3} {:>8.3} {:>7.3}",
                    c.t_h,
                    c.points,
                    100.0 * c.e_a.median,
                    100.0 * c.e_a.p90,
                    100.0 * c.e_a.max,
                    100.0 * c.e_m.median,
                    100.0 * c.e_m.p90,
                    100.0 * c.e_m.max,
                    c.v_max.median,
                    c.v_max.p90,
                    c.v_max.max
                );
            }
            let name_settings = |name: &str| {
                self.points
                    .iter()
                    .find(|p| p.point.name == name)
                    .map(|p| self.grid.describe(&p.point))
                    .unwrap_or_default()
            };
            if a.saturated.is_empty() {
                let _ = writeln!(out, "saturated: none");
            }
            for (name, n) in &a.saturated {
                let _ = writeln!(
                    out,
                    "saturated: {name} ({}): {n} samples",
                    name_settings(name)
                );
            }
            let not_run = self
                .points
                .iter()
                .filter(|p| p.point.controller == a.controller && p.not_run)
                .count();
            let stopped: Vec<&(String, String)> = a
                .stopped
                .iter()
                .filter(|(name, _)| {
                    self.points
                        .iter()
                        .any(|p| &p.point.name == name && !p.not_run)
                })
                .collect();
            if stopped.is_empty() {
                let _ = writeln!(out, "did not complete: none");
            }
            for (name, why) in stopped {
                let _ = writeln!(
                    out,
                    "did not complete: {name} ({}): {why}",
                    name_settings(name)
                );
            }
            if not_run > 0 {
                let _ = writeln!(
                    out,
                    "not run: {not_run} of {} points (no result yet; sweep --resume runs them)",
                    a.points
                );
            }
            if let Some(w) = &a.worst {
                let _ = writeln!(
                    out,
                    "worst: {} ({}): e_a {:.2} % at t0 = {:.3} h",
                    w.point,
                    w.settings,
                    100.0 * w.e_a,
                    w.t_h
                );
            }
        }
        out
    }

    /// `sweep.csv`: one row per point and checkpoint (a point without checkpoints has one row
    /// with those cells empty), a plain header on line 1. e_a and e_m are fractions, as in the
    /// summaries.
    pub fn csv(&self) -> String {
        let mut out = String::from("point,controller,seed");
        for v in &self.grid.vary {
            out.push(',');
            out.push_str(&csv_cell(&v.key));
        }
        out.push_str(",t_h,e_a,e_m,v_max,v_rms,saturated_samples,stop_reason\n");
        for p in &self.points {
            let mut lead = format!(
                "{},{},{}",
                p.point.name,
                p.point.controller.as_str(),
                p.point.seed
            );
            for v in &self.grid.vary {
                lead.push(',');
                lead.push_str(&csv_cell(
                    p.point.vary.get(&v.key).map_or("", |s| s.as_str()),
                ));
            }
            let tail = format!("{},{}", p.saturated_samples(), csv_cell(&p.stop_reason()));
            let rows = p.summary.as_ref().map_or(&[][..], |s| &s.checkpoints[..]);
            if rows.is_empty() {
                let _ = writeln!(out, "{lead},,,,,,{tail}");
            }
            for r in rows {
                let _ = writeln!(
                    out,
                    "{lead},{},{},{},{},{},{tail}",
                    r.t_h, r.e_a, r.e_m, r.v_max, r.v_rms
                );
            }
        }
        out
    }
}

/// A CSV cell, quoted when it holds a comma, a quote or a line break (RFC 4180).
fn csv_cell(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// A point as `points.json` records it: where it is in the grid, and what it runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PointEntry {
    #[serde(flatten)]
    pub point: Point,
    /// Its run length, s (`--duration`, or the profile's).
    pub duration_s: f64,
    /// The fingerprint of its resolved profile (`setup::profile_hash`): what its summary must
    /// carry to be its summary.
    pub profile_hash: String,
}

/// `points.json`, written by `sweep --list` and at the start of every sweep: the grid and its
/// points, so that `--merge` and `--resume` need only the directory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PointsFile {
    pub version: String,
    /// The resolved profile's name (the `profile` of the points' summaries).
    pub profile: String,
    pub grid: Grid,
    /// Where the points' logs go (absolute), if they are logged.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub log_dir: Option<std::path::PathBuf>,
    pub points: Vec<PointEntry>,
}

/// `adaptive, seed 3, controller.estimator.beta=0.1`: a point by what it says of itself (its
/// own `vary`, whatever the grid's keys), for messages about a file that may not agree with
/// its grid.
fn describe_entry(p: &Point) -> String {
    let mut s = format!("{}, seed {}", p.controller.as_str(), p.seed);
    for (k, v) in &p.vary {
        let _ = write!(s, ", {k}={v}");
    }
    s
}

impl PointsFile {
    /// A points file that is its grid: the grid valid ([`Grid::check`]), its points exactly
    /// the grid's points (each index once, in 1..=N, each entry the grid's point of that
    /// index), every duration positive (the grid's, if it sets one), every fingerprint 16 hex
    /// digits and none twice. The message says what is wrong (the caller names the file).
    pub fn check(&self) -> Result<()> {
        let n = self.grid.check().context("its grid")?;
        if self.points.is_empty() {
            bail!("lists no points, but its grid has {n}");
        }
        let mut seen: Vec<Option<&str>> = vec![None; n];
        for e in &self.points {
            let p = &e.point;
            let Some(slot) = p.index.checked_sub(1).and_then(|i| seen.get_mut(i)) else {
                bail!(
                    "{} has index {}, not one of 1..={n} (its grid has {n} points)",
                    p.name,
                    p.index
                );
            };
            if let Some(first) = slot {
                bail!(
                    "index {} is given twice ({first} and {}): each point once",
                    p.index,
                    p.name
                );
            }
            *slot = Some(&p.name);
        }
        if self.points.len() != n {
            bail!("lists {} points, but its grid has {n}", self.points.len());
        }
        let grid_points = self.grid.points();
        let mut hashes: BTreeMap<&str, &str> = BTreeMap::new();
        for e in &self.points {
            let p = &e.point;
            let want = &grid_points[p.index - 1];
            if p != want {
                bail!(
                    "point {} is {} ({}), but point {} of its grid is {} ({})",
                    p.index,
                    p.name,
                    describe_entry(p),
                    want.index,
                    want.name,
                    describe_entry(want)
                );
            }
            if !(e.duration_s.is_finite() && e.duration_s > 0.0) {
                bail!(
                    "{}: duration_s {} is not a run length (a positive number of seconds)",
                    p.name,
                    e.duration_s
                );
            }
            if let Some(d) = self.grid.duration_s.filter(|&d| d != e.duration_s) {
                bail!(
                    "{}: duration_s {}, but its grid's duration_s is {d}",
                    p.name,
                    e.duration_s
                );
            }
            let hex =
                e.profile_hash.len() == 16 && e.profile_hash.bytes().all(|b| b.is_ascii_hexdigit());
            if !hex {
                bail!(
                    "{}: profile_hash '{}' is not a fingerprint (16 hex digits)",
                    p.name,
                    e.profile_hash
                );
            }
            if let Some(other) = hashes.insert(&e.profile_hash, &p.name) {
                bail!(
                    "{other} and {} have the same profile_hash: two points of a grid never run \
                     the same settings",
                    p.name
                );
            }
        }
        Ok(())
    }

    /// Whether `summary` is the summary of `entry`: its seed, controller and fingerprint
    /// (which stands for every setting: each `--vary` value, the duration, the `--set`s), and
    /// no more plant time than the point runs. The message says how it differs (and whose
    /// summary it is, if it is another point's of this grid); the caller names the files.
    pub fn check_summary(&self, entry: &PointEntry, summary: &Summary) -> Result<()> {
        let p = &entry.point;
        let this = format!("{} ({})", p.name, describe_entry(p));
        if summary.seed != p.seed || summary.controller != p.controller.as_str() {
            bail!(
                "it is of seed {} and controller {}, not of {this}",
                summary.seed,
                summary.controller
            );
        }
        let Some(hash) = &summary.profile_hash else {
            bail!(
                "it has no profile_hash (written by an older ppybench, or not by a run), so \
                 nothing says it is of {this}: run the point again"
            );
        };
        if hash != &entry.profile_hash {
            if let Some(other) = self.points.iter().find(|e| &e.profile_hash == hash) {
                bail!(
                    "it is the summary of {} ({}), not of {this}: files swapped or renamed?",
                    other.point.name,
                    describe_entry(&other.point)
                );
            }
            bail!(
                "it was run with other settings than {this} (profile_hash {hash}, the point's \
                 is {}): is it from another sweep?",
                entry.profile_hash
            );
        }
        // Plant time is samples × h: equal to the duration up to rounding when complete.
        if summary.duration_s > entry.duration_s * (1.0 + 1e-9) + 1e-9 {
            bail!(
                "it covers {} s of plant time, more than the {} s {this} runs",
                summary.duration_s,
                entry.duration_s
            );
        }
        Ok(())
    }
}

pub const SWEEP_FAIL_IF_FORMS: &str = "AGG(QUANTITY) OP NUMBER, AGG one of median, max, min, \
pNN (the NN-th percentile, 0..100, e.g. p90), QUANTITY one of e_a, e_m, v_max, v_rms, OP one of \
> >= < <=, NUMBER a fraction or, for e_a and e_m, a percentage (p90(e_a)>0.05 or p90(e_a)>5%); \
or any(saturated), any(stopped)";

/// A sweep's `--fail-if`: an aggregate over the points of a controller at a checkpoint,
/// compared with a threshold (holding if it holds at any checkpoint of any controller), or
/// `any(saturated)` / `any(stopped)` over all points.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepFailIf {
    text: String,
    test: Test,
}

#[derive(Debug, Clone, PartialEq)]
enum Test {
    Spread {
        /// The percentile, 0..=1 (median 0.5, max 1, min 0).
        p: f64,
        quantity: Qty,
        op: Op,
        threshold: f64,
    },
    AnySaturated,
    AnyStopped,
}

/// A checkpoint quantity of a sweep's `--fail-if`.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Qty {
    Ea,
    Em,
    VMax,
    VRms,
}

impl Qty {
    fn of(self, r: &CheckpointRow) -> f64 {
        match self {
            Qty::Ea => r.e_a,
            Qty::Em => r.e_m,
            Qty::VMax => r.v_max,
            Qty::VRms => r.v_rms,
        }
    }
}

impl std::str::FromStr for SweepFailIf {
    type Err = anyhow::Error;

    fn from_str(text: &str) -> Result<SweepFailIf> {
        let compact: String = text.chars().filter(|c| !c.is_whitespace()).collect();
        let bad = |why: String| anyhow::anyhow!("{why}; expected {SWEEP_FAIL_IF_FORMS}");
        let test = match compact.as_str() {
            "any(saturated)" => Test::AnySaturated,
            "any(stopped)" => Test::AnyStopped,
            _ => {
                let Some((lhs, op, rhs)) = Op::split(&compact) else {
                    return Err(bad(format!("'{text}' has no comparison")));
                };
                let Some((agg, name)) = lhs.strip_suffix(')').and_then(|l| l.split_once('('))
                else {
                    return Err(bad(format!(
                        "'{lhs}' is not an aggregate over the points (such as p90(e_a))"
                    )));
                };
                let p = match agg {
                    "median" => 0.5,
                    "max" => 1.0,
                    "min" => 0.0,
                    _ => match agg.strip_prefix('p').map(str::parse::<f64>) {
                        Some(Ok(nn)) if (0.0..=100.0).contains(&nn) => nn / 100.0,
                        _ => return Err(bad(format!("unknown aggregate '{agg}'"))),
                    },
                };
                let quantity = match name {
                    "e_a" => Qty::Ea,
                    "e_m" => Qty::Em,
                    "v_max" => Qty::VMax,
                    "v_rms" => Qty::VRms,
                    _ => return Err(bad(format!("unknown quantity '{name}'"))),
                };
                let threshold = parse_threshold(rhs, matches!(name, "e_a" | "e_m"))
                    .map_err(|why| bad(why.to_string()))?;
                Test::Spread {
                    p,
                    quantity,
                    op,
                    threshold,
                }
            }
        };
        Ok(SweepFailIf {
            text: text.trim().to_string(),
            test,
        })
    }
}

impl SweepFailIf {
    /// Messages for where the condition holds (empty when it holds nowhere).
    pub fn check(&self, grid: &Grid, points: &[PointResult]) -> Vec<String> {
        let text = &self.text;
        match &self.test {
            Test::AnySaturated => points
                .iter()
                .filter(|p| p.saturated_samples() > 0)
                .map(|p| {
                    format!(
                        "--fail-if '{text}' holds: {} saturated {} samples",
                        p.point.name,
                        p.saturated_samples()
                    )
                })
                .collect(),
            Test::AnyStopped => points
                .iter()
                .filter(|p| !p.completed())
                .map(|p| {
                    format!(
                        "--fail-if '{text}' holds: {} did not complete: {}",
                        p.point.name,
                        p.stop_reason()
                    )
                })
                .collect(),
            Test::Spread {
                p,
                quantity,
                op,
                threshold,
            } => {
                let mut found = Vec::new();
                for &c in &grid.controllers {
                    let groups = by_checkpoint(points, c);
                    // A controller without any checkpoint cannot show it met the condition.
                    if groups.is_empty() && points.iter().any(|q| q.point.controller == c) {
                        found.push(format!(
                            "--fail-if '{text}': {} has no checkpoint to test",
                            c.as_str()
                        ));
                    }
                    for (t_h, rows) in groups {
                        let values: Vec<f64> = rows.iter().map(|r| quantity.of(r)).collect();
                        let value = percentile(&sorted_finite(&values), *p);
                        if value.is_nan() {
                            found.push(format!(
                                "--fail-if '{text}': {} at t0 = {t_h:.3} h has no finite value",
                                c.as_str()
                            ));
                        } else if op.holds(value, *threshold) {
                            let percent = match quantity {
                                Qty::Ea | Qty::Em => format!(" ({:.3} %)", 100.0 * value),
                                _ => String::new(),
                            };
                            found.push(format!(
                                "--fail-if '{text}' holds for {} at t0 = {t_h:.3} h: the value is {value:.6}{percent}",
                                c.as_str()
                            ));
                        }
                    }
                }
                found
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_ranges_lists_and_one() {
        assert_eq!(parse_seeds("1..16").unwrap(), (1..=16).collect::<Vec<_>>());
        assert_eq!(parse_seeds("1,3").unwrap(), vec![1, 3]);
        assert_eq!(parse_seeds(" 1, 2,5 ").unwrap(), vec![1, 2, 5]);
        assert_eq!(parse_seeds("3").unwrap(), vec![3]);
        assert_eq!(parse_seeds("4..4").unwrap(), vec![4]);
        for (bad, says) in [
            ("1..0", "empty range"),
            ("", "not a seed"),
            ("1,,2", "not a seed"),
            ("a..3", "not a seed"),
            ("-1", "not a seed"),
            ("1,1", "twice"),
            ("0..999999999", "more than"),
        ] {
            let err = format!("{:#}", parse_seeds(bad).unwrap_err());
            assert!(err.contains(says), "{bad}: {err}");
        }
    }

    #[test]
    fn vary_lists_and_evenly_spaced_ranges() {
        let v: Vary = "controller.estimator.beta=0.1,0.2".parse().unwrap();
        assert_eq!(v.key, "controller.estimator.beta");
        assert_eq!(v.values, ["0.1", "0.2"]);
        let v: Vary = "actuator.r_ohm=10..20:3".parse().unwrap();
        assert_eq!(v.values, ["10.0", "15.0", "20.0"]);
        let v: Vary = "x.y=0.1..0.3:3".parse().unwrap();
        assert_eq!(v.values, ["0.1", "0.2", "0.3"]);
        let v: Vary = "x.y=0..1:5".parse().unwrap();
        assert_eq!(v.values, ["0.0", "0.25", "0.5", "0.75", "1.0"]);
        let v: Vary = "x.y=1e-5..3e-5:2".parse().unwrap();
        assert_eq!(v.values, ["1e-5", "3e-5"]);
        let v: Vary = "x.y=2..2:1".parse().unwrap();
        assert_eq!(v.values, ["2.0"]);
        // A colon without a range is a plain value.
        let v: Vary = "experiment.reference=sine:0.5@0.5,step:1".parse().unwrap();
        assert_eq!(v.values, ["sine:0.5@0.5", "step:1"]);
        for (bad, says) in [
            ("x.y=1..2:0", "empty range"),
            ("x.y=2..1:3", "empty range"),
            ("x.y=1..2:1", "N >= 2"),
            ("x.y=1..2:x", "count"),
            ("x.y=a..2:3", "not a number"),
            ("x.y=1,,2", "empty value"),
            ("x.y=", "empty value"),
            ("x.y=1,1", "twice"),
            ("noequals", "no '='"),
            ("=1", "not a profile key"),
            ("x..y=1", "not a profile key"),
            ("experiment.seed=1,2", "--seeds"),
            ("controller.kind=pid", "--controllers"),
        ] {
            let err = format!("{:#}", bad.parse::<Vary>().unwrap_err());
            assert!(err.contains(says), "{bad}: {err}");
        }
    }

    #[test]
    fn controllers_parse_and_refuse_unknown() {
        assert_eq!(
            parse_controllers("adaptive,pid,fixed-mf").unwrap(),
            [
                ControllerKind::Adaptive,
                ControllerKind::Pid,
                ControllerKind::FixedMf
            ]
        );
        let err = parse_controllers("adaptive,lqr").unwrap_err().to_string();
        assert_eq!(
            err,
            format!("unknown controller 'lqr'; expected {}", controllers_forms())
        );
        assert!(
            controllers_forms().starts_with("a list of adaptive, pid, fixed-mf"),
            "{err}"
        );
        assert!(parse_controllers("pid,pid").is_err());
    }

    fn grid() -> Grid {
        Grid {
            profile: "batch-one".into(),
            duration_s: Some(60.0),
            sets: vec!["sim.sensor.noise_sd_mm=0.001".into()],
            seeds: vec![1, 2],
            controllers: vec![ControllerKind::Adaptive, ControllerKind::Pid],
            vary: vec!["a.x=1,2,3".parse().unwrap(), "b.y=0..1:2".parse().unwrap()],
        }
    }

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

    /// The points file of `grid()` with made-up fingerprints (point i: i as 16 hex digits).
    fn points_file() -> PointsFile {
        let g = grid();
        PointsFile {
            version: "0".into(),
            profile: "batch-one".into(),
            points: g
                .points()
                .into_iter()
                .map(|point| PointEntry {
                    duration_s: 60.0,
                    profile_hash: format!("{:016x}", point.index),
                    point,
                })
                .collect(),
            grid: g,
            log_dir: None,
        }
    }

    #[test]
    fn a_points_file_must_be_its_grid() {
        assert!(points_file().check().is_ok());
        type Edit = fn(&mut PointsFile);
        let cases: [(Edit, &str); 13] = [
            (|f| f.points[1].point.index = 1, "index 1 is given twice"),
            (
                |f| f.points[0].point.index = 0,
                "index 0, not one of 1..=24",
            ),
            (
                |f| f.points[0].point.index = usize::MAX,
                "not one of 1..=24",
            ),
            (|f| f.points.clear(), "lists no points, but its grid has 24"),
            (|f| drop(f.points.pop()), "lists 23 points"),
            (|f| f.grid.duration_s = Some(-5.0), "duration_s -5"),
            (|f| f.grid.duration_s = Some(f64::NAN), "duration_s NaN"),
            (|f| f.points[3].duration_s = 0.0, "point-0004: duration_s 0"),
            (|f| f.grid.seeds = vec![1, 5], "seed 5"),
            (|f| f.grid.seeds.clear(), "no seeds"),
            (
                |f| drop(f.points[4].point.vary.insert("a.x".into(), "9".into())),
                "a.x=9",
            ),
            (|f| f.points[5].profile_hash = "xyz".into(), "16 hex digits"),
            (
                |f| f.points[6].profile_hash = f.points[7].profile_hash.clone(),
                "the same profile_hash",
            ),
        ];
        for (edit, says) in cases {
            let mut f = points_file();
            edit(&mut f);
            let err = format!("{:#}", f.check().unwrap_err());
            assert!(err.contains(says), "{says}: {err}");
        }
        // Entries in another order are still the grid's points.
        let mut f = points_file();
        f.points.swap(2, 9);
        assert!(f.check().is_ok());
    }

    #[test]
    fn a_summary_must_be_its_points() {
        let f = points_file();
        let entry = &f.points[4];
        let mut summary = result(&entry.point, &[0.01], 0, "completed")
            .summary
            .unwrap();
        summary.duration_s = 60.0;
        summary.profile_hash = Some(entry.profile_hash.clone());
        assert!(f.check_summary(entry, &summary).is_ok());
        let err = |s: &Summary| format!("{:#}", f.check_summary(entry, s).unwrap_err());
        let mut other = summary.clone();
        other.profile_hash = Some(f.points[6].profile_hash.clone());
        assert!(
            err(&other).contains("the summary of point-0007 (adaptive, seed 1, a.x=2, b.y=1.0)"),
            "{}",
            err(&other)
        );
        other.profile_hash = Some("00000000000000ff".into());
        assert!(err(&other).contains("another sweep"), "{}", err(&other));
        other.profile_hash = None;
        assert!(err(&other).contains("no profile_hash"), "{}", err(&other));
        let mut other = summary.clone();
        other.seed = 2;
        assert!(err(&other).contains("of seed 2"), "{}", err(&other));
        let mut other = summary.clone();
        other.controller = "pid".into();
        assert!(err(&other).contains("controller pid"), "{}", err(&other));
        let mut other = summary.clone();
        other.duration_s = 61.0;
        assert!(
            err(&other).contains("more than the 60 s"),
            "{}",
            err(&other)
        );
        // Stopped early: less plant time is a result.
        other.duration_s = 12.0;
        assert!(f.check_summary(entry, &other).is_ok());
    }

    #[test]
    fn an_incomplete_sweep_says_so() {
        let (g, mut results) = small();
        let p = results[3].point.clone();
        results[3] = PointResult::not_run(p, "not run: the sweep was stopped first".into());
        let doc = SweepDoc::new("batch-one".into(), g, results, None);
        assert!(!doc.complete);
        assert_eq!((doc.points_done, doc.points_not_run), (3, 1));
        let table = doc.table();
        assert!(table.contains("not run: 1 of 4 points"), "{table}");
        assert!(!table.contains("did not complete: point-0004"), "{table}");
        let csv = doc.csv();
        assert!(
            csv.lines()
                .last()
                .unwrap()
                .ends_with(",0,not run: the sweep was stopped first"),
            "{csv}"
        );
        let back: SweepDoc = serde_json::from_str(&serde_json::to_string(&doc).unwrap()).unwrap();
        assert_eq!(back, doc);
        // sweep.json before `complete` existed: always complete.
        let mut old = serde_json::to_value(&doc).unwrap();
        for k in ["complete", "points_done", "points_not_run"] {
            old.as_object_mut().unwrap().remove(k);
        }
        let old: SweepDoc = serde_json::from_value(old).unwrap();
        assert!(old.complete);
    }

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
        let s = Spread::of(&[3.0, f64::NAN, 1.0, 2.0]).unwrap();
        assert_eq!((s.min, s.median, s.max), (1.0, 2.0, 3.0));
        assert!(Spread::of(&[f64::NAN]).is_none());
    }

    fn result(p: &Point, e_a: &[f64], saturated: u64, stop: &str) -> PointResult {
        let checkpoints = e_a
            .iter()
            .enumerate()
            .map(|(i, &e)| CheckpointRow {
                t_h: 0.5 * i as f64,
                e_a: e,
                // Powers of two: exact, so the test can compare for equality.
                e_m: 2.0 * e,
                v_max: 4.0 * e,
                v_rms: 0.5,
                final_window: false,
            })
            .collect();
        PointResult {
            point: p.clone(),
            summary: Some(Summary {
                profile: "batch-one".into(),
                controller: p.controller.as_str().into(),
                plant: "sim".into(),
                seed: p.seed,
                samples: 10,
                duration_s: 1.0,
                wall_s: 0.1,
                checkpoints,
                saturated_samples: saturated,
                dropped_samples: 0,
                p_bound_samples: 0,
                overrange_samples: 0,
                link: Default::default(),
                above_warn_s: 0.0,
                longest_above_warn_s: 0.0,
                v_max: 1.0,
                stop_reason: stop.into(),
                achieved_hz: None,
                jitter_p99_s: None,
                log: None,
                observer: None,
                profile_hash: None,
            }),
            error: None,
            not_run: false,
        }
    }

    fn small() -> (Grid, Vec<PointResult>) {
        let g = Grid {
            seeds: vec![1, 2, 3, 4],
            controllers: vec![ControllerKind::Adaptive],
            vary: vec![],
            ..grid()
        };
        let pts = g.points();
        let results = vec![
            result(&pts[0], &[0.04, 0.01], 0, "completed"),
            result(&pts[1], &[0.02, 0.02], 5, "completed"),
            result(&pts[2], &[0.03, 0.03], 0, "completed"),
            result(&pts[3], &[0.01], 0, "plant stopped: damaged"),
        ];
        (g, results)
    }

    #[test]
    fn aggregates_per_checkpoint_saturated_stopped_worst() {
        let (g, results) = small();
        let doc = SweepDoc::new("batch-one".into(), g, results, None);
        let a = &doc.aggregates[0];
        assert_eq!((a.points, a.with_summary), (4, 4));
        assert_eq!(a.checkpoints.len(), 2);
        assert_eq!(a.checkpoints[0].points, 4);
        assert_eq!(a.checkpoints[1].points, 3);
        assert!((a.checkpoints[0].e_a.median - 0.025).abs() < 1e-15);
        assert_eq!(a.checkpoints[0].e_a.max, 0.04);
        assert_eq!(a.checkpoints[1].e_m.max, 0.06);
        assert_eq!(a.saturated, [("point-0002".to_string(), 5)]);
        assert_eq!(a.stopped.len(), 1);
        assert_eq!(a.stopped[0].0, "point-0004");
        let w = a.worst.as_ref().unwrap();
        assert_eq!((w.point.as_str(), w.e_a, w.t_h), ("point-0001", 0.04, 0.0));
        let table = doc.table();
        assert!(
            table.contains("saturated: point-0002 (adaptive, seed 2): 5 samples"),
            "{table}"
        );
        assert!(table.contains("did not complete: point-0004"), "{table}");
        assert!(
            table.contains("worst: point-0001 (adaptive, seed 1): e_a 4.00 %"),
            "{table}"
        );
        let csv = doc.csv();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(
            lines[0],
            "point,controller,seed,t_h,e_a,e_m,v_max,v_rms,saturated_samples,stop_reason"
        );
        assert_eq!(lines.len(), 1 + 7);
        assert_eq!(
            lines[1],
            "point-0001,adaptive,1,0,0.04,0.08,0.16,0.5,0,completed"
        );
        assert!(
            lines[7].ends_with(",0,plant stopped: damaged"),
            "{}",
            lines[7]
        );
        let back: SweepDoc = serde_json::from_str(&serde_json::to_string(&doc).unwrap()).unwrap();
        assert_eq!(back, doc);
    }

    #[test]
    fn sweep_fail_if_forms_and_semantics() {
        let (g, results) = small();
        let holds = |t: &str| {
            !t.parse::<SweepFailIf>()
                .unwrap()
                .check(&g, &results)
                .is_empty()
        };
        // p90 of e_a at t0 = 0 over 0.01, 0.02, 0.03, 0.04 is 0.037.
        assert!(holds("p90(e_a)>0.036"));
        assert!(!holds("p90(e_a)>0.038"));
        assert!(holds("p90(e_a)>3.6%"));
        assert!(!holds("p90(e_a) > 3.8 %"));
        assert!(holds("median(e_a)>=0.025"));
        assert!(!holds("median(e_a)>0.025"));
        assert!(holds("max(e_m)>0.07"));
        assert!(!holds("max(e_m)>8%"));
        assert!(holds("min(v_max)<0.05"));
        assert!(!holds("min(v_max)<0.04"));
        assert!(holds("any(saturated)"));
        assert!(holds("any(stopped)"));
        let ok: Vec<PointResult> = results[..1].to_vec();
        let f: SweepFailIf = "any(stopped)".parse().unwrap();
        assert!(f.check(&g, &ok).is_empty());
        let f: SweepFailIf = "any(saturated)".parse().unwrap();
        assert!(f.check(&g, &ok).is_empty());
        for bad in [
            "e_a>0.05",
            "p90(e_x)>1",
            "q90(e_a)>1",
            "p101(e_a)>1",
            "p90(e_a)",
            "p90(v_max)>5%",
            "any(nothing)",
            "median(e_a)>x",
        ] {
            let err = bad.parse::<SweepFailIf>().unwrap_err().to_string();
            assert!(err.contains("AGG(QUANTITY) OP NUMBER"), "{bad}: {err}");
        }
    }
}
