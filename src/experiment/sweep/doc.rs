//! `sweep.json` ([`SweepDoc`]), `sweep.csv` and the table a sweep prints.

use std::fmt::Write as _;

use serde::{Deserialize, Serialize};

use super::grid::{Grid, PointResult};
use super::stats::{aggregate, ControllerAggregate};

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
            self.checkpoint_rows(&mut out, a);
            self.points_of_note(&mut out, a);
        }
        out
    }

    /// A controller's heading and its row per checkpoint (median, p90 and max of e_a, e_m and
    /// max |V|).
    fn checkpoint_rows(&self, out: &mut String, a: &ControllerAggregate) {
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
    }

    /// The points of a controller that saturated, did not complete or have not run, and its
    /// worst point.
    fn points_of_note(&self, out: &mut String, a: &ControllerAggregate) {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::sweep::fixtures::small;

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
}
