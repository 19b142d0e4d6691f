//! `points.json` ([`PointsFile`]): a sweep's grid and its points as run, and whether a point
//! summary file is the summary of its point.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

use super::grid::{Grid, Point};
use crate::experiment::summary::Summary;

/// A point as `points.json` records it: where it is in the grid, and what it runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(from = "PointEntryFields")]
pub struct PointEntry {
    #[serde(flatten)]
    pub point: Point,
    /// Its run length, s (`--duration`, or the profile's).
    pub duration_s: f64,
    /// The fingerprint of its resolved profile (`setup::profile_hash`): what its summary must
    /// carry to be its summary.
    pub profile_hash: String,
}

/// [`PointEntry`] read field by field (its `point` flattened, as it is written): serde's
/// `flatten` reads through a buffer, and an error of a field inside it would name only the
/// entry (`points[1]`), not the field (`points[1].seed`).
#[derive(Deserialize)]
struct PointEntryFields {
    index: usize,
    name: String,
    controller: crate::control::ControllerKind,
    seed: u64,
    vary: std::collections::BTreeMap<String, String>,
    duration_s: f64,
    profile_hash: String,
}

impl From<PointEntryFields> for PointEntry {
    fn from(f: PointEntryFields) -> Self {
        PointEntry {
            point: Point {
                index: f.index,
                name: f.name,
                controller: f.controller,
                seed: f.seed,
                vary: f.vary,
            },
            duration_s: f.duration_s,
            profile_hash: f.profile_hash,
        }
    }
}

/// `points.json`, written by `sweep --list` and at the start of every sweep: the grid and its
/// points, so that `--merge` and `--resume` need only the directory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PointsFile {
    pub version: String,
    /// The resolved profile's name (the `profile` of the points' summaries).
    pub profile: String,
    pub grid: Grid,
    /// Where the points' logs go, if they are logged: relative to the sweep's directory when
    /// it is inside it (so a sweep copied or moved with its logs resumes into its own), else
    /// absolute. [`PointsFile::log_dir_of`] resolves it.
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
    /// `log_dir` as the sweep whose directory is `sweep_dir` writes to: absolute, a relative
    /// one below `sweep_dir`.
    pub fn log_dir_of(&self, sweep_dir: &std::path::Path) -> Option<std::path::PathBuf> {
        let dir = self.log_dir.as_ref()?;
        let joined = sweep_dir.join(dir);
        Some(std::path::absolute(&joined).unwrap_or(joined))
    }

    /// `log_dir` as a points file keeps it for a sweep in `sweep_dir`: relative to it when
    /// inside it, else absolute.
    pub fn kept_log_dir(
        log_dir: &std::path::Path,
        sweep_dir: &std::path::Path,
    ) -> std::io::Result<std::path::PathBuf> {
        let log_dir = std::path::absolute(log_dir)?;
        let inside = std::path::absolute(sweep_dir).ok().and_then(|d| {
            log_dir
                .strip_prefix(d)
                .ok()
                .map(std::path::Path::to_path_buf)
        });
        Ok(match inside {
            // The sweep's directory itself is "." (an empty path would read as no log_dir).
            Some(rel) if rel.as_os_str().is_empty() => ".".into(),
            Some(rel) => rel,
            None => log_dir,
        })
    }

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
                    crate::config::short(e.duration_s)
                );
            }
            if let Some(d) = self.grid.duration_s.filter(|&d| d != e.duration_s) {
                bail!(
                    "{}: duration_s {}, but its grid's duration_s is {}",
                    p.name,
                    crate::config::short(e.duration_s),
                    crate::config::short(d)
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
                crate::config::short(summary.duration_s),
                crate::config::short(entry.duration_s)
            );
        }
        // Its checkpoints are its run's: in plant time, each after the one before (the last T
        // before the end may start where the last checkpoint did).
        let mut before = f64::NEG_INFINITY;
        for (k, c) in summary.checkpoints.iter().enumerate() {
            let t_s = c.t_h * 3600.0;
            let in_run = t_s >= 0.0 && t_s <= summary.duration_s * (1.0 + 1e-9) + 1e-6;
            let after = c.t_h > before || (c.final_window && c.t_h >= before);
            if !(in_run && after) {
                bail!(
                    "its checkpoint {} has t_h {}, not a time of its run after the one before \
                     (0 … {} h, ascending)",
                    k + 1,
                    crate::config::short(c.t_h),
                    crate::config::short(summary.duration_s / 3600.0)
                );
            }
            before = c.t_h;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::sweep::fixtures::{points_file, result};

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
        // Checkpoints outside the run, or out of order (an edited file).
        for t_h in [-5.0, 1e9, f64::NAN] {
            let mut other = summary.clone();
            other.checkpoints[0].t_h = t_h;
            assert!(
                err(&other).contains("its checkpoint 1 has t_h"),
                "{}",
                err(&other)
            );
        }
        let mut other = summary.clone();
        other.checkpoints.push(other.checkpoints[0]);
        assert!(err(&other).contains("its checkpoint 2"), "{}", err(&other));
    }
}
