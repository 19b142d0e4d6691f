//! Recompute a run's figures from its log: the e_a / e_m checkpoints, the guard's counters and
//! the summary, counted by the live run's own [`Tally`] from the logged values, so a complete
//! log reproduces the run's own summary exactly. [`Player`] plays a log through them, for
//! `replay --batch` and the TUI's player alike.

mod player;
pub use player::{Command, PlaySink, Player, Source, Status, Step, CHECK_EVERY, NAP};

use anyhow::{bail, Context, Result};

use crate::control::estimator::{Estimator, EstimatorConfig, PBound, Regressor};
use crate::control::Estimate;
use crate::experiment::drying::DryingObserver;
use crate::experiment::log::CONTROLLER_KIND_KEY;
use crate::experiment::log::{LogHeader, LogReader, Record};
use crate::experiment::metrics::Metrics;
use crate::experiment::runner::{Live, RunInfo};
use crate::experiment::stop::StopReason;
use crate::experiment::summary::{CheckpointRow, Summary};
use crate::experiment::tally::Tally;
use crate::experiment::Profile;
use crate::plant::{flags, LinkCounters};
use crate::signal::Signal;

/// The profile a log was recorded with (from its header).
pub fn log_profile(header: &LogHeader) -> Result<Profile> {
    if header.profile_toml.trim().is_empty() {
        bail!("the log's header holds no profile (`# profile.toml | …` lines)");
    }
    let profile = profile_of_log(&header.profile_toml)?;
    // The header's rate sizes everything replay builds (metric windows, totals): one that
    // disagrees with the profile it ran is an edited or damaged header, not a sample rate.
    let (said, ran) = (header.sample_rate_hz, profile.plant.sample_rate_hz);
    let agree = (said / ran - 1.0).abs() <= 1e-9;
    if !agree {
        bail!(
            "the log's header says sample_rate_hz: {said:?} but its profile ran at \
             plant.sample_rate_hz = {ran:?}: an edited or damaged header"
        );
    }
    Ok(profile)
}

/// Open a log for replay: its reader and the profile it ran with (errors name the file).
pub fn open_log(path: &std::path::Path, lenient: bool) -> Result<(LogReader, Profile)> {
    let reader = LogReader::open(path, lenient)?;
    let profile = log_profile(reader.header()).map_err(|e| at_file_line(path, e))?;
    Ok((reader, profile))
}

/// How profile errors name the header's profile (`PROFILE_HEADER:LINE:…`, LINE counted in
/// the profile's own text).
const PROFILE_HEADER: &str = "the log's profile header";

/// A profile error as `FILE:LINE: …` with the line of the log it is on (the profile's line
/// N is the log's Nth `# profile.toml |` line); other errors as `FILE: …`.
fn at_file_line(path: &std::path::Path, e: anyhow::Error) -> anyhow::Error {
    let msg = format!("{e:#}");
    let shown = path.display();
    let located = msg.strip_prefix(PROFILE_HEADER).and_then(|rest| {
        let rest = rest.strip_prefix(':')?;
        let digits = rest.find(|c: char| !c.is_ascii_digit())?;
        let n: usize = rest[..digits].parse().ok()?;
        let after = rest[digits..].strip_prefix(':')?;
        let line = profile_line_in_file(path, n)?;
        Some(anyhow::anyhow!(
            "{shown}:{line}: the profile in the header, line {n}{}{after}",
            if after.starts_with(|c: char| c.is_ascii_digit()) {
                ", column "
            } else {
                ":"
            }
        ))
    });
    located.unwrap_or_else(|| anyhow::anyhow!("{shown}: {msg}"))
}

/// The line number in the log of the profile's line `n` (1-based), reading the header again
/// (its lines are known to be short: the reader has read them).
fn profile_line_in_file(path: &std::path::Path, n: usize) -> Option<u64> {
    use std::io::BufRead;
    let file = std::io::BufReader::new(std::fs::File::open(path).ok()?);
    let mut seen = 0;
    for (i, line) in file.split(b'\n').enumerate() {
        let line = line.ok()?;
        if i > 0 && !line.starts_with(b"#") {
            return None;
        }
        if line.starts_with(b"# profile.toml |") {
            seen += 1;
            if seen == n {
                return Some(i as u64 + 1);
            }
        }
    }
    None
}

/// A log's resolved profile, as it ran. A header holds every key of its profile, so one whose
/// estimator has no `bound` was recorded before that choice existed, with the trace cap: a
/// re-estimate of it with its own settings then repeats what ran.
fn profile_of_log(text: &str) -> Result<Profile> {
    let mut profile = Profile::from_toml(text, PROFILE_HEADER)?;
    let table: toml::Table = toml::from_str(text)?;
    let estimator = table.get("controller").and_then(|c| c.get("estimator"));
    if estimator.is_some_and(|e| e.get("bound").is_none()) {
        profile.controller.estimator.bound = PBound::Trace;
    }
    Ok(profile)
}

/// The controller's short name recorded in a header.
pub fn log_controller(header: &LogHeader) -> String {
    header
        .extra
        .iter()
        .find(|(k, _)| k == CONTROLLER_KIND_KEY)
        .map(|(_, v)| v.clone())
        .unwrap_or_else(|| header.controller.clone())
}

/// Static run facts from a log, as a live run would have them.
pub fn log_info(header: &LogHeader, profile: &Profile, path: &std::path::Path) -> RunInfo {
    RunInfo {
        profile: header.profile_name.clone(),
        controller: log_controller(header),
        plant: header.plant.clone(),
        seed: header.seed,
        h: 1.0 / header.sample_rate_hz,
        duration_s: profile.experiment.duration_s,
        v_limit: profile.guard.v_limit,
        v_warn: profile.guard.v_warn,
        theta_bounds: (
            profile.controller.estimator.theta_min,
            profile.controller.estimator.theta_max,
        ),
        log_path: Some(path.to_path_buf()),
        metric_window_s: profile.experiment.metric_window_s,
        checkpoint_every_s: profile.experiment.checkpoint_every_s,
    }
}

/// Figures rebuilt sample by sample from logged records, counted by the runner's own
/// [`Tally`].
pub struct Recompute {
    pub info: RunInfo,
    tally: Tally,
    total: u64,
}

impl Recompute {
    pub fn new(info: RunInfo, profile: &Profile) -> Result<Recompute> {
        let x = &profile.experiment;
        if !(info.h.is_finite() && info.h > 0.0) {
            bail!("the log's header has no valid sample_rate_hz");
        }
        let metrics = Metrics::try_new(
            x.metric_window_s,
            x.checkpoint_every_s,
            x.duration_s,
            info.h,
        )
        .context("metric settings of the log's profile")?;
        let reference: Signal = x
            .reference
            .parse()
            .context("experiment.reference of the log's profile")?;
        // The observer reads θ̂ as the run did: only an adaptive run's θ̂ is an estimate.
        let drying =
            DryingObserver::for_profile(profile, &reference, info.controller == "adaptive");
        Ok(Recompute {
            total: (x.duration_s / info.h).round() as u64,
            tally: Tally::new(metrics, info.v_warn, info.h).with_drying(drying),
            info,
        })
    }

    /// One logged sample; returns the live figures as the run showed them at that sample.
    pub fn push(&mut self, rec: &Record) -> Live {
        self.record(rec);
        self.live(rec)
    }

    /// One logged sample counted, without the live figures (what only a screen needs).
    #[inline]
    pub fn record(&mut self, rec: &Record) {
        let t = &mut self.tally;
        t.record(rec);
        if t.drying_due(rec.t_s) {
            // A log holds no truth: the observer's own figures only.
            t.observe(rec, [f64::NAN; 2]);
        }
    }

    /// The live figures as the run showed them at `rec`, the last sample counted.
    pub fn live(&self, rec: &Record) -> Live {
        let t = &self.tally;
        let estimate = rec.theta[0].is_finite().then_some(Estimate {
            theta: rec.theta,
            trace_p: rec.trace_p,
            p_bound: rec.flags & flags::P_BOUND != 0,
        });
        Live {
            k: t.samples,
            total: self.total.max(t.samples),
            h: self.info.h,
            guard: t.guard,
            v_requested: rec.v_V,
            rolling: t.metrics.rolling(),
            estimate,
            counters: LinkCounters::default(),
            dropped: t.dropped,
            timing: Default::default(),
            drying: t.drying.as_ref().map(DryingObserver::glance),
        }
    }

    pub fn metrics(&self) -> &Metrics {
        &self.tally.metrics
    }

    /// The drying observer, fed from the log's records as the run fed it.
    pub fn drying(&self) -> Option<&DryingObserver> {
        self.tally.drying.as_ref()
    }

    /// The drying observer's rows at the checkpoints so far.
    pub fn drying_rows(&self) -> &[crate::experiment::drying::ObserverRow] {
        &self.tally.drying_rows
    }

    /// Close the run the way the live runner did and build its summary.
    /// The summary of the log read by `reader`: its stop reason and the link's counters
    /// (CRC errors, gaps, late answers… happen between samples and are not in the rows) come
    /// from the run's own footer, everything else is recounted.
    pub fn finish(&mut self, reader: &LogReader, wall_s: f64) -> Summary {
        self.tally.finish();
        let mut summary = self.tally.summary(&self.info, stop_reason(reader), wall_s);
        summary.log = self.info.log_path.as_ref().map(|p| p.display().to_string());
        if let Some(own) = footer_summary(reader) {
            summary.link = own.link;
        }
        summary
    }
}

/// The stop reason a log's footer gives, or why there is none.
pub fn stop_reason(reader: &LogReader) -> StopReason {
    match reader.footer() {
        Some(f) => f.stop_reason.clone(),
        None => {
            StopReason::Other("log ends without a footer (the run did not finish cleanly)".into())
        }
    }
}

/// The summary a run wrote into its own footer, if any.
pub fn footer_summary(reader: &LogReader) -> Option<Summary> {
    crate::experiment::log::footer_summary(reader.footer()?)
}

/// Whether recomputed checkpoints are the run's own: equal numbers, where a number the run
/// could not write as JSON (NaN, ±inf: `null`) matches any such number.
pub fn same_checkpoints(own: &[CheckpointRow], recomputed: &[CheckpointRow]) -> bool {
    let same =
        |a: f64, b: f64| a == b || (a.is_nan() && !b.is_finite()) || (b.is_nan() && !a.is_finite());
    own.len() == recomputed.len()
        && own.iter().zip(recomputed).all(|(a, b)| {
            same(a.t_h, b.t_h)
                && same(a.e_a, b.e_a)
                && same(a.e_m, b.e_m)
                && same(a.v_max, b.v_max)
                && same(a.v_rms, b.v_rms)
        })
}

/// The estimator run again over a log's applied voltage and output, with other settings.
pub struct Reestimator {
    regressor: Regressor,
    estimator: Estimator,
    v_prev: f64,
}

impl Reestimator {
    /// `output_filter_hz`: the run's output low-pass, which the live estimator matched.
    pub fn new(cfg: &EstimatorConfig, h: f64, output_filter_hz: f64) -> Reestimator {
        Reestimator {
            regressor: Regressor::new(cfg.lambda1, cfg.lambda2, h, Some(output_filter_hz)),
            estimator: Estimator::new(cfg, h),
            v_prev: 0.0,
        }
    }

    /// One logged sample: as live, the estimator sees this sample's output and the voltage
    /// held over the step that led to it (the previous row's `v_V`).
    #[inline(always)]
    pub fn push(&mut self, rec: &Record) -> Estimate {
        let (phi, z) = self.regressor.push(self.v_prev, rec.y_mm);
        self.estimator.update(phi, z);
        self.v_prev = rec.v_V;
        self.estimator.estimate()
    }

    /// [`Reestimator::push`] over `recs` in order, the estimates into `out` (cleared first).
    /// Compiled a second time for CPUs with AVX, as the live loop is: the same operations (AVX
    /// brings no fused multiply-add), so the same bits, in fewer instructions.
    #[allow(unsafe_code)] // the AVX dispatch below
    pub fn push_all(&mut self, recs: &[Record], out: &mut Vec<Estimate>) {
        out.clear();
        #[cfg(target_arch = "x86_64")]
        if crate::numeric::use_avx() {
            // SAFETY: `use_avx` is true only on a CPU with AVX, the only requirement.
            return unsafe { self.push_all_avx(recs, out) };
        }
        out.extend(recs.iter().map(|rec| self.push(rec)));
    }

    /// # Safety
    /// The CPU must support AVX.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    #[allow(unsafe_code)] // a target-feature function is unsafe to call
    unsafe fn push_all_avx(&mut self, recs: &[Record], out: &mut Vec<Estimate>) {
        out.extend(recs.iter().map(|rec| self.push(rec)));
    }
}

/// A `--reestimate --set` as the full `controller.estimator.KEY=VALUE`, the key every other
/// command takes; the older short form `estimator.beta=…` still means
/// `controller.estimator.beta=…` ([`short_estimator_note`] says so). Any other key is refused
/// by name (the log's plant, reference and controller are what was recorded; re-estimating
/// cannot change them).
pub fn estimator_set(set: &str) -> std::result::Result<String, String> {
    let t = set.trim_start();
    if t.starts_with("estimator.") {
        Ok(format!("controller.{t}"))
    } else if t.starts_with("controller.estimator.") {
        Ok(t.to_string())
    } else {
        let key = crate::experiment::profile::set_key(t);
        Err(format!(
            "--set '{set}': {key}: --reestimate takes estimator keys only \
             (--set controller.estimator.KEY=VALUE, e.g. controller.estimator.beta=0.1)"
        ))
    }
}

/// The one-line deprecation note for a `--set` in the short form (`estimator.beta=0.2`), or
/// None for the full form.
pub fn short_estimator_note(set: &str) -> Option<String> {
    let t = set.trim_start();
    t.starts_with("estimator.").then(|| {
        format!(
            "ppybench: --set '{set}': the short form is deprecated; write --set 'controller.{t}' \
             (the key as every command takes it)"
        )
    })
}

/// Apply `--set` overrides of the estimator's settings to a log's profile ([`estimator_set`]).
/// An error names each `--set` as the user typed it (`estimator.beta=5`, not the full key).
pub fn with_sets(profile: &Profile, sets: &[String]) -> Result<Profile> {
    let full = sets
        .iter()
        .map(|s| {
            let set = estimator_set(s).map_err(anyhow::Error::msg)?;
            Ok(crate::experiment::profile::Override::option(
                set,
                format!("--set '{s}'"),
            ))
        })
        .collect::<Result<Vec<_>>>()?;
    profile.with_typed_overrides(&full)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The AVX copy (on a CPU with it) gives the bits of the plain one, sample by sample,
    /// over a rich enough input that the estimator moves, and bound and projection act.
    #[test]
    fn the_estimates_in_blocks_are_the_ones_sample_by_sample() {
        let profile = Profile::default();
        let cfg = &profile.controller.estimator;
        let (h, fc) = (1e-3, profile.experiment.output_filter_hz);
        let recs: Vec<Record> = (0..20_000)
            .map(|k| {
                let t = k as f64 * h;
                let v = 0.5 * (2.0 * std::f64::consts::PI * 0.5 * t).sin()
                    + 0.3 * (2.0 * std::f64::consts::PI * 3.1 * t).sin();
                Record {
                    t_s: t,
                    v_V: v,
                    // A lagged, scaled voltage and a step: the estimator has work to do.
                    y_mm: 4.0 * (v - 0.1).tanh() + if k > 9_000 { 0.7 } else { 0.0 },
                    ..Record::default()
                }
            })
            .collect();
        let mut one_by_one = Reestimator::new(cfg, h, fc);
        let want: Vec<Estimate> = recs.iter().map(|r| one_by_one.push(r)).collect();
        let mut blocks = Reestimator::new(cfg, h, fc);
        let (mut got, mut block) = (Vec::new(), Vec::new());
        for chunk in recs.chunks(64) {
            blocks.push_all(chunk, &mut block);
            got.extend_from_slice(&block);
        }
        assert_eq!(got.len(), want.len());
        for (k, (g, w)) in got.iter().zip(&want).enumerate() {
            let bits = |e: &Estimate| e.theta.map(f64::to_bits);
            assert_eq!(
                (bits(g), g.trace_p.to_bits(), g.p_bound),
                (bits(w), w.trace_p.to_bits(), w.p_bound),
                "sample {k}"
            );
        }
        assert_ne!(
            want[0].theta, want[19_999].theta,
            "the estimator never moved"
        );
    }

    #[test]
    fn a_log_from_before_the_bound_choice_reestimates_with_the_trace_cap() {
        let now = Profile::default().resolved_toml();
        assert_eq!(
            profile_of_log(&now).unwrap().controller.estimator.bound,
            PBound::Stabilized
        );
        let before: String = now
            .lines()
            .filter(|l| !l.starts_with("bound =") && !l.starts_with("p_max ="))
            .map(|l| format!("{l}\n"))
            .collect();
        assert!(before.len() < now.len(), "{now}");
        assert_eq!(
            profile_of_log(&before).unwrap().controller.estimator.bound,
            PBound::Trace
        );
    }
}
