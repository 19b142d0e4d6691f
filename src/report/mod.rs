//! Figures of the paper from logs (`ppybench report`) and from the model (`model --plot`):
//! tracking and error at the start and end of a run (Fig. 9, 10, 12), e_a and e_m over time
//! (Fig. 11, 13), voltage magnitude (Fig. 14), the estimate's poles and zero (Fig. 15), the
//! separation ratio (Fig. 5) and the Bode plots of (16), (18), (24) (Fig. 6); and the spread of
//! a sweep (`report sweep.json`).

pub mod plot;

use std::collections::VecDeque;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use crate::experiment::drying::{DryingState, DryingStatus, Forecast, HoldReason};
use crate::experiment::log::LogReader;
use crate::experiment::replay::{log_info, log_profile, Recompute};
use crate::experiment::summary::Summary;
use crate::experiment::sweep::{CheckpointSpread, Spread, SweepDoc};
use crate::model::report::{bode_rows, ratio_rows, ModelReport};
use crate::model::{Actuator, SecondOrder};
use crate::units::{format_duration, DurationStyle};
use plot::{Figure, Panel, Series, TimeAxis};

/// Seconds of tracking shown at the start and at the end of a run.
pub const TRACKING_WINDOW_S: f64 = 20.0;
/// Plant time per point of the slow traces (|V|, poles and zero), s.
pub const SLOW_STEP_S: f64 = 10.0;

/// What one pass over a log keeps for the figures (bounded: nothing holds the whole run).
pub struct LogDigest {
    pub path: PathBuf,
    pub label: String,
    pub summary: Summary,
    /// (t, y_m, y) over the first and the last [`TRACKING_WINDOW_S`].
    pub start: Vec<(f64, f64, f64)>,
    pub end: VecDeque<(f64, f64, f64)>,
    /// (t_h, max |V|) per [`SLOW_STEP_S`].
    pub v_abs: Vec<(f64, f64)>,
    /// (t_h, θ̂) every [`SLOW_STEP_S`], for logs with an estimate.
    pub theta: Vec<(f64, [f64; 4])>,
    /// The drying observer replayed from the logged θ̂, every [`SLOW_STEP_S`] while it tracks
    /// or holds figures.
    pub drying: Vec<DryingPoint>,
    /// The first logged |V| above `guard.v_warn`, h (the moment the forecast is of).
    pub first_over_warn_h: Option<f64>,
    /// `guard.v_warn` of the run, V.
    pub v_warn: f64,
    /// `observer.trend_window_s` of the run, s (the forecasts made before one such window of
    /// trend are provisional).
    pub trend_window_s: f64,
    /// The simulated trilayer's true (t_h, D/D0, C_m/C_m0) at the checkpoints, from the run's
    /// own summary in the footer (empty for a serial DAQ's log, or a log without footer).
    pub truth: Vec<(f64, f64, f64)>,
}

/// The drying observer at one moment of a replayed log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DryingPoint {
    pub t_h: f64,
    pub d_ratio: f64,
    pub cm_ratio: f64,
    /// Why the observer holds the last good figures (it cannot read θ̂ now:
    /// `DryingStatus::Held`), None while it tracks.
    pub held: Option<HoldReason>,
    /// The forecast made while tracking (None: none within the horizon, or held).
    pub forecast_h: Option<ForecastMoment>,
    /// The trend behind the forecast spans the observer's whole trend window (before, the
    /// forecast may jump between the trend's laws: provisional).
    pub trend_full: bool,
}

/// The moment a forecast puts |V| reaching v_warn at, and its band's edges, h of plant time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForecastMoment {
    pub at: f64,
    pub early: f64,
    /// None: beyond the forecast's horizon.
    pub late: Option<f64>,
}

/// Read a log once and keep what the figures need.
/// One pass over the log's rows, every figure's series filled in the same loop (a log of
/// hours is read once).
pub fn digest(path: &Path) -> Result<LogDigest> {
    let mut reader = LogReader::open(path, false)?;
    let header = reader.header().clone();
    let profile = log_profile(&header).with_context(|| path.display().to_string())?;
    let info = log_info(&header, &profile, path);
    let h = info.h;
    let label = format!("{} ({})", info.controller, header.profile_name);
    let v_warn = info.v_warn;
    let mut re = Recompute::new(info, &profile)?;
    // Keep about 4000 points per tracking window whatever the sample rate.
    let keep_every = ((TRACKING_WINDOW_S / h) / 4000.0).ceil().max(1.0) as u64;
    let (mut start, mut end) = (Vec::new(), VecDeque::new());
    let (mut v_abs, mut theta, mut drying) = (Vec::new(), Vec::new(), Vec::new());
    let mut first_over_warn_h = None;
    let mut trend_window_s = f64::NAN;
    let (mut bucket_end, mut bucket_max) = (SLOW_STEP_S, 0.0f64);
    let mut k = 0u64;
    while let Some(rec) = reader.next_record()? {
        re.push(&rec);
        if k.is_multiple_of(keep_every) {
            let p = (rec.t_s, rec.ym_mm, rec.y_mm);
            if rec.t_s < TRACKING_WINDOW_S {
                start.push(p);
            }
            end.push_back(p);
            while end
                .front()
                .is_some_and(|f| f.0 < rec.t_s - TRACKING_WINDOW_S)
            {
                end.pop_front();
            }
        }
        k += 1;
        bucket_max = bucket_max.max(rec.v_V.abs());
        if first_over_warn_h.is_none() && rec.v_V.abs() > v_warn {
            first_over_warn_h = Some(rec.t_s / 3600.0);
        }
        if rec.t_s + 0.5 * h >= bucket_end {
            v_abs.push((bucket_end / 3600.0, bucket_max));
            if rec.theta[0].is_finite() {
                theta.push((rec.t_s / 3600.0, rec.theta));
            }
            if let Some(o) = re.drying() {
                trend_window_s = o.config().trend_window_s;
                if let Some(p) = drying_point(o.state(), o.trend_window_full()) {
                    drying.push(p);
                }
            }
            bucket_max = 0.0;
            bucket_end += SLOW_STEP_S;
        }
    }
    for w in reader.warnings() {
        crate::errln!("ppybench: {}: {w}", path.display());
    }
    let summary = re.finish(&reader, 0.0);
    let truth = crate::experiment::replay::footer_summary(&reader)
        .and_then(|own| own.observer)
        .map(|o| {
            o.checkpoints
                .iter()
                .filter_map(|r| match (r.true_d_ratio, r.true_cm_ratio) {
                    (Some(d), Some(c)) if d.is_finite() && c.is_finite() => Some((r.t_h, d, c)),
                    _ => None,
                })
                .collect()
        })
        .unwrap_or_default();
    Ok(LogDigest {
        path: path.to_path_buf(),
        label,
        summary,
        start,
        end,
        v_abs,
        theta,
        drying,
        first_over_warn_h,
        v_warn,
        trend_window_s,
        truth,
    })
}

/// The observer's figures while it tracks or holds them (None before, or when it has none).
fn drying_point(s: &DryingState, trend_full: bool) -> Option<DryingPoint> {
    let held = match s.status {
        DryingStatus::Held(why) if s.d_ratio.is_finite() => Some(why),
        DryingStatus::Tracking => None,
        _ => return None,
    };
    let t_h = s.t_s / 3600.0;
    let forecast_h = match s.forecast {
        _ if held.is_some() => None,
        Forecast::In {
            in_s,
            early_s,
            late_s,
        } => Some(ForecastMoment {
            at: t_h + in_s / 3600.0,
            early: t_h + early_s / 3600.0,
            late: late_s.is_finite().then(|| t_h + late_s / 3600.0),
        }),
        _ => None,
    };
    Some(DryingPoint {
        t_h,
        d_ratio: s.d_ratio,
        cm_ratio: s.cm_ratio,
        held,
        forecast_h,
        trend_full,
    })
}

/// `run.csv.zst` → `run`, as `run.csv` and `sweep.json` → `sweep`.
pub fn stem(path: &Path) -> String {
    use crate::experiment::log::{is_log_name, log_stem};
    if is_log_name(path) {
        return log_stem(path);
    }
    path.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "log".into())
}

fn tracking_figure(d: &LogDigest, at_end: bool) -> Figure {
    let pts: Vec<(f64, f64, f64)> = if at_end {
        d.end.iter().copied().collect()
    } else {
        d.start.clone()
    };
    let when = if at_end {
        format!(
            "end of run (from {})",
            format_duration(
                pts.first().map_or(0.0, |p| p.0),
                DurationStyle::ClockSeconds
            )
        )
    } else {
        "start of run".to_string()
    };
    let xs = |f: fn(&(f64, f64, f64)) -> f64| pts.iter().map(|p| (p.0, f(p))).collect();
    Figure {
        title: format!("Tracking, {}: {}", d.label, when),
        size: (1100, 760),
        panels: vec![
            Panel {
                title: "desired y_m and measured y".into(),
                x_label: "t [h:mm:ss]".into(),
                x_time: TimeAxis::Seconds,
                y_label: "displacement [mm]".into(),
                // y_m on top of y, as thin and dashed with long gaps, so that where the two
                // agree both show: y_m's dashes and y between them.
                series: vec![
                    Series::line("y, measured (solid)", 1, xs(|p| p.2)),
                    Series::line("y_m, desired (dashed, on top)", 0, xs(|p| p.1))
                        .with_dash(6, 6)
                        .thin(),
                ],
                ..Panel::default()
            },
            Panel {
                title: "tracking error y - y_m".into(),
                x_label: "t [h:mm:ss]".into(),
                x_time: TimeAxis::Seconds,
                y_label: "error [mm]".into(),
                series: vec![Series::line("y - y_m", 2, xs(|p| p.2 - p.1))],
                ..Panel::default()
            },
        ],
    }
}

fn metrics_figure(all: &[LogDigest]) -> Figure {
    let per = |f: fn(&crate::experiment::summary::CheckpointRow) -> f64| -> Vec<Series> {
        all.iter()
            .enumerate()
            .map(|(i, d)| {
                let pts = d
                    .summary
                    .checkpoints
                    .iter()
                    .map(|c| (c.t_h, 100.0 * f(c)))
                    .collect();
                Series::line(d.label.clone(), i, pts).with_markers()
            })
            .collect()
    };
    Figure {
        title: "Normalized errors every checkpoint (eq. 34, 35)".into(),
        size: (1000, 800),
        panels: vec![
            Panel {
                title: "normalized average error e_a".into(),
                x_label: "t0 [h:mm]".into(),
                x_time: TimeAxis::Hours,
                y_label: "e_a [%]".into(),
                series: per(|c| c.e_a),
                legend_left: true,
                ..Panel::default()
            },
            Panel {
                title: "normalized maximum error e_m".into(),
                x_label: "t0 [h:mm]".into(),
                x_time: TimeAxis::Hours,
                y_label: "e_m [%]".into(),
                series: per(|c| c.e_m),
                legend_left: true,
                ..Panel::default()
            },
        ],
    }
}

fn voltage_figure(all: &[LogDigest]) -> Figure {
    Figure {
        title: "Voltage magnitude over the run".into(),
        size: (1000, 500),
        panels: vec![Panel {
            title: format!("max |V| per {SLOW_STEP_S} s"),
            legend_left: true,
            x_label: "t [h:mm]".into(),
            x_time: TimeAxis::Hours,
            y_label: "|V| [V]".into(),
            series: all
                .iter()
                .enumerate()
                .map(|(i, d)| Series::line(d.label.clone(), i, d.v_abs.clone()))
                .collect(),
            ..Panel::default()
        }],
    }
}

fn poles_zero_figure(d: &LogDigest) -> Figure {
    let (mut p1, mut p2, mut z) = (Vec::new(), Vec::new(), Vec::new());
    for &(t, theta) in &d.theta {
        let m = SecondOrder::from_theta(theta);
        let [a, b] = m.poles();
        // Magnitudes on a log axis: the poles and the zero of (24) are in the left half-plane.
        p1.push((t, a.norm().min(b.norm())));
        p2.push((t, a.norm().max(b.norm())));
        z.push((t, m.zero().abs()));
    }
    Figure {
        title: format!("Estimated model (24) over the run: {}", d.label),
        size: (1000, 560),
        panels: vec![Panel {
            title: "|pole| and |zero| of the estimate (all in the left half-plane)".into(),
            x_label: "t [h:mm]".into(),
            x_time: TimeAxis::Hours,
            y_label: "magnitude [rad/s]".into(),
            log_y: true,
            series: vec![
                Series::line("slow pole", 0, p1),
                Series::line("fast pole", 1, p2),
                Series::line("zero", 2, z).dashed(),
            ],
            ..Panel::default()
        }],
    }
}

/// The points of `d` in runs of one kind (tracking, or held for one reason), each run its own
/// line so that none is drawn across another's stretch.
fn drying_runs(d: &LogDigest, held: Option<HoldReason>) -> Vec<&[DryingPoint]> {
    d.drying
        .chunk_by(|a, b| a.held == b.held)
        .filter(|run| run[0].held == held)
        .collect()
}

/// One line per run of `runs`, named once (the legend shows a name one time).
fn run_lines(
    name: &str,
    color: usize,
    runs: &[&[DryingPoint]],
    value: fn(&DryingPoint) -> f64,
    dashed: bool,
) -> Vec<Series> {
    runs.iter()
        .enumerate()
        .map(|(i, run)| {
            let line = Series::line(
                if i == 0 { name } else { "" },
                color,
                run.iter().map(|p| (p.t_h, value(p))).collect(),
            );
            if dashed {
                line.dashed()
            } else {
                line
            }
        })
        .collect()
}

/// The drying observer over the run (`{stem}_drying`): D̂/D0 and Ĉ_m/C_m0 replayed from the
/// logged θ̂ against the simulated trilayer's truth (its values at the checkpoints, from the
/// run's own summary; a serial DAQ's log has none), the figures it held where it could not
/// read θ̂ (a saturated loop, too little excitation: `docs/observer.md`), and the forecast of
/// the first |V| above v_warn with its band, as made over the run, against the moment the log
/// shows it.
fn drying_figure(d: &LogDigest) -> Figure {
    let tracking = drying_runs(d, None);
    let mut ratio_series = run_lines("D/D0 (observer)", 0, &tracking, |p| p.d_ratio, false);
    ratio_series.extend(run_lines(
        "C_m/C_m0 (observer)",
        1,
        &tracking,
        |p| p.cm_ratio,
        false,
    ));
    // Held figures in a colour of their own, named with the reason: the last good values,
    // not the actuator now.
    for why in HoldReason::ALL {
        let held = drying_runs(d, Some(why));
        let name = format!("held: last good D/D0, C_m/C_m0 ({})", why.short());
        ratio_series.extend(run_lines(&name, 4, &held, |p| p.d_ratio, true));
        ratio_series.extend(run_lines("", 4, &held, |p| p.cm_ratio, true));
    }
    // The truth on top, in black, thin and finely dashed with open circles: where the
    // observer is right it lies on the observer's lines, which must still show through.
    if !d.truth.is_empty() {
        let true_d = d.truth.iter().map(|&(t, x, _)| (t, x)).collect();
        let true_cm = d.truth.iter().map(|&(t, _, x)| (t, x)).collect();
        for (name, pts) in [
            ("true D/D0 (simulator, open circles)", true_d),
            ("true C_m/C_m0 (simulator, open circles)", true_cm),
        ] {
            ratio_series.push(
                Series::line(name, plot::INK, pts)
                    .with_dash(2, 6)
                    .thin()
                    .with_open_markers(1),
            );
        }
    }
    let forecast_series = forecast_series(d);
    Figure {
        title: format!("Drying observer: {}", d.label),
        size: (1000, 800),
        panels: vec![
            Panel {
                title: "the actuator's state from the estimates (eq. 16 fitted at the reference's frequencies)"
                    .into(),
                x_label: "t [h:mm]".into(),
                x_time: TimeAxis::Hours,
                y_label: "ratio to t = 0".into(),
                series: ratio_series,
                ..Panel::default()
            },
            Panel {
                title: format!(
                    "when the reference will need more than {} V, as forecast at t",
                    d.v_warn
                ),
                x_label: "forecast made at t [h:mm]".into(),
                x_time: TimeAxis::Hours,
                y_label: "forecast moment [h]".into(),
                series: forecast_series,
                ..Panel::default()
            },
        ],
    }
}

/// The forecast panel of the drying figure: the forecast as made over the run, its band and
/// the moment the log shows. A forecast made before the observer's trend spans a whole trend
/// window may jump from one law of the trend (linear, exponential) to the other, and its band
/// spans both: drawn thin and dotted as provisional. Where no band is drawn a legend line
/// says why.
fn forecast_series(d: &LogDigest) -> Vec<Series> {
    let p = &d.drying;
    let made = |i: usize| p[i].forecast_h.is_some();
    let late = |i: usize| p[i].forecast_h.and_then(|f| f.late).is_some();
    let mut series = Vec::new();
    // The band where its late edge lies within the horizon.
    for (k, run) in joined_runs(p.len(), late, late).into_iter().enumerate() {
        let band = p[run]
            .iter()
            .filter_map(|q| q.forecast_h.and_then(|f| Some((q.t_h, f.early, f.late?))))
            .collect();
        let name = if k == 0 {
            "band: early to late edge"
        } else {
            ""
        };
        series.push(Series::band_only(name, 0, band));
    }
    let (mut named_final, mut named_provisional) = (false, false);
    for run in joined_runs(p.len(), |i| (made(i), p[i].trend_full), made) {
        let full = p[run.end - 1].trend_full;
        let pts: Vec<(f64, f64)> = p[run]
            .iter()
            .filter_map(|q| q.forecast_h.map(|f| (q.t_h, f.at)))
            .collect();
        if full {
            let name = if named_final {
                ""
            } else {
                "forecast, made at t"
            };
            named_final = true;
            series.push(Series::line(name, 0, pts));
        } else {
            let name = if named_provisional {
                String::new()
            } else {
                format!(
                    "provisional: before a {} trend window",
                    window_text(d.trend_window_s)
                )
            };
            named_provisional = true;
            // Dotted rather than dashed: told apart from the solid line at any scale.
            series.push(Series::line(name, 0, pts).with_dash(2, 4).thin());
        }
    }
    let beyond = (0..p.len()).any(|i| made(i) && !late(i));
    let made_at: Vec<f64> = (0..p.len())
        .filter(|&i| made(i))
        .map(|i| p[i].t_h)
        .collect();
    if let (Some(at), Some(first), Some(last)) =
        (d.first_over_warn_h, made_at.first(), made_at.last())
    {
        series.push(
            Series::line(
                format!("first |V| > {} V in the log", d.v_warn),
                1,
                vec![(*first, at), (*last, at)],
            )
            .dashed(),
        );
    }
    if beyond {
        series.push(Series::note(
            "no band where its late edge lies beyond the forecast horizon",
        ));
    }
    if d.drying.iter().any(|p| p.held.is_some()) {
        series.push(Series::note("no forecast while the observer holds"));
    }
    series
}

/// A trend window as a legend says it: `1 h`, `15 min`, `1 h 30 min`.
fn window_text(s: f64) -> String {
    if s >= 3600.0 && (s / 3600.0).fract() == 0.0 {
        format!("{} h", s / 3600.0)
    } else {
        format_duration(s, DurationStyle::Words)
    }
}

/// Index ranges of the runs of consecutive points alike by `key` whose first point `keep`s;
/// a run starts at the last point of the run before it when that one `keep`s too, so that
/// neighbouring runs join.
fn joined_runs<K: PartialEq>(
    n: usize,
    key: impl Fn(usize) -> K,
    keep: impl Fn(usize) -> bool,
) -> Vec<std::ops::Range<usize>> {
    let mut out = Vec::new();
    let mut start = 0;
    while start < n {
        let mut end = start + 1;
        while end < n && key(end) == key(start) {
            end += 1;
        }
        if keep(start) {
            let from = if start > 0 && keep(start - 1) {
                start - 1
            } else {
                start
            };
            out.push(from..end);
        }
        start = end;
    }
    out
}

/// Runs whose labels coincide (one profile and controller) get their seed in the legend when
/// the seeds differ, their file name otherwise.
fn tell_apart(digests: &mut [LogDigest]) {
    let labels: Vec<String> = digests.iter().map(|d| d.label.clone()).collect();
    let mut unique = labels.clone();
    unique.sort();
    unique.dedup();
    for label in &unique {
        let same: Vec<usize> = (0..digests.len())
            .filter(|&i| &labels[i] == label)
            .collect();
        if same.len() < 2 {
            continue;
        }
        let mut seeds: Vec<u64> = same.iter().map(|&i| digests[i].summary.seed).collect();
        seeds.sort_unstable();
        seeds.dedup();
        let by_seed = seeds.len() == same.len();
        for &i in &same {
            let d = &mut digests[i];
            let what = if by_seed {
                format!("seed {}", d.summary.seed)
            } else {
                stem(&d.path)
            };
            d.label = format!("{}, {what}", d.label.trim_end_matches(')')) + ")";
        }
    }
}

/// `ppybench report`: every figure for the given logs into `dir`. Returns the files written.
pub fn report(logs: &[PathBuf], dir: &Path) -> Result<Vec<PathBuf>> {
    let mut digests: Vec<LogDigest> = logs.iter().map(|p| digest(p)).collect::<Result<_>>()?;
    tell_apart(&mut digests);
    let mut figures = Vec::new();
    for d in &digests {
        let s = stem(&d.path);
        figures.push((tracking_figure(d, false), format!("{s}_tracking_start")));
        figures.push((tracking_figure(d, true), format!("{s}_tracking_end")));
        // Only the adaptive controller's estimate moves; a fixed θ is a flat line.
        if !d.theta.is_empty() && d.summary.controller == "adaptive" {
            figures.push((poles_zero_figure(d), format!("{s}_poles_zero")));
        }
        // Once the observer has tracked (an adaptive run past observer.settle_s).
        if !d.drying.is_empty() {
            figures.push((drying_figure(d), format!("{s}_drying")));
        }
    }
    figures.push((metrics_figure(&digests), "errors".into()));
    figures.push((voltage_figure(&digests), "voltage".into()));
    plot::save_all(dir, &figures)
}

/// `ppybench report sweep.json`: the spread over a sweep's points per controller — e_a and e_m
/// (`{stem}_errors`) and max |V| (`{stem}_voltage`) at every checkpoint as the median line with
/// a p10–p90 band. Returns the files written.
///
/// One piece: reading `sweep.json`, grouping its points per controller and the two figures'
/// median/band series are one pass over the document.
pub fn sweep_report(path: &Path, dir: &Path) -> Result<Vec<PathBuf>> {
    let text = ppybench_core::config::read_text(path)
        .with_context(|| format!("reading {}", path.display()))?;
    let doc: SweepDoc = crate::json::from_str(&text).map_err(|e| {
        anyhow::anyhow!(
            "{} is not a sweep.json (written by `ppybench sweep`): {e}",
            path.display()
        )
    })?;
    let s = stem(path);
    let per = |f: fn(&CheckpointSpread) -> Spread, scale: f64| -> Vec<Series> {
        doc.aggregates
            .iter()
            .enumerate()
            .map(|(i, a)| {
                let line = a
                    .checkpoints
                    .iter()
                    .map(|c| (c.t_h, scale * f(c).median))
                    .collect();
                let band = a
                    .checkpoints
                    .iter()
                    .map(|c| (c.t_h, scale * f(c).p10, scale * f(c).p90))
                    .collect();
                Series::line(
                    format!(
                        "{} (median, p10-p90; {} points)",
                        a.controller.as_str(),
                        a.with_summary
                    ),
                    i,
                    line,
                )
                .with_markers()
                .with_band(band)
            })
            .collect()
    };
    let errors = Figure {
        title: format!(
            "Normalized errors over the {} points of sweep {} (eq. 34, 35)",
            doc.points.len(),
            doc.profile
        ),
        size: (1000, 800),
        panels: vec![
            Panel {
                title: "normalized average error e_a: median and p10-p90 over the points".into(),
                x_label: "t0 [h:mm]".into(),
                x_time: TimeAxis::Hours,
                y_label: "e_a [%]".into(),
                series: per(|c| c.e_a, 100.0),
                legend_left: true,
                ..Panel::default()
            },
            Panel {
                title: "normalized maximum error e_m: median and p10-p90 over the points".into(),
                x_label: "t0 [h:mm]".into(),
                x_time: TimeAxis::Hours,
                y_label: "e_m [%]".into(),
                series: per(|c| c.e_m, 100.0),
                legend_left: true,
                ..Panel::default()
            },
        ],
    };
    let voltage = Figure {
        title: format!(
            "Voltage magnitude over the {} points of sweep {}",
            doc.points.len(),
            doc.profile
        ),
        size: (1000, 500),
        panels: vec![Panel {
            title: "max |V| per checkpoint window: median and p10-p90 over the points".into(),
            x_label: "t0 [h:mm]".into(),
            x_time: TimeAxis::Hours,
            y_label: "max |V| [V]".into(),
            series: per(|c| c.v_max, 1.0),
            legend_left: true,
            ..Panel::default()
        }],
    };
    plot::save_all(
        dir,
        &[
            (errors, format!("{s}_errors")),
            (voltage, format!("{s}_voltage")),
        ],
    )
}

/// `ppybench model --plot DIR`: Fig. 5 and Fig. 6 of the paper.
pub fn model_figures(actuator: &Actuator, dir: &Path) -> Result<Vec<PathBuf>> {
    let ratio: Vec<(f64, f64)> = ratio_rows(actuator, 201)
        .iter()
        .map(|r| (r[0], r[1]))
        .collect();
    let fig5 = Figure {
        title: "Fig. 5: pole-zero separation of (18) against D".into(),
        size: (900, 560),
        panels: vec![Panel {
            title: "min(|p2|, |z1|) / max(|p1|, |p3|, |z2|)".into(),
            x_label: "diffusion coefficient D [m^2/s]".into(),
            y_label: "ratio [-]".into(),
            log_x: true,
            log_y: true,
            series: vec![Series::line("ratio", 0, ratio)],
            ..Panel::default()
        }],
    };
    let report = ModelReport::new(*actuator);
    let rows = bode_rows(&report, 601);
    let col = |i: usize| -> Vec<(f64, f64)> { rows.iter().map(|r| (r[0], r[i])).collect() };
    let fig6 = Figure {
        title: "Fig. 6: Bode plots of the full (16), third-order (18) and reduced (24) models"
            .into(),
        size: (1000, 800),
        panels: vec![
            Panel {
                title: "magnitude".into(),
                x_label: "frequency [Hz]".into(),
                y_label: "|G| [dB re 1 mm/V]".into(),
                log_x: true,
                series: vec![
                    Series::line("full (16)", 0, col(1)),
                    Series::line("third order (18)", 1, col(3)).dashed(),
                    Series::line("second order (24)", 2, col(5)).dashed(),
                ],
                ..Panel::default()
            },
            Panel {
                title: "phase".into(),
                x_label: "frequency [Hz]".into(),
                y_label: "phase [deg]".into(),
                log_x: true,
                series: vec![
                    Series::line("full (16)", 0, col(2)),
                    Series::line("third order (18)", 1, col(4)).dashed(),
                    Series::line("second order (24)", 2, col(6)).dashed(),
                ],
                ..Panel::default()
            },
        ],
    };
    plot::save_all(
        dir,
        &[
            (fig5, "fig5_separation_ratio".into()),
            (fig6, "fig6_bode".into()),
        ],
    )
}
