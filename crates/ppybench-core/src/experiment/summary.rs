//! The end-of-run summary (`--batch --summary FILE.json`, `compare.json`, the log footer),
//! its paper-style table, and `--fail-if` conditions for CI.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};

use crate::experiment::drying::ObserverSummary;
use crate::experiment::stop::StopReason;
use crate::plant::serial::protocol::error_code;
use crate::plant::LinkCounters;

/// A number of a summary: JSON has no NaN, so serde_json writes it as `null` (an e_a with
/// r ≡ 0, a figure of a run without samples); read back, `null` is NaN again, and the summary
/// still reads.
fn nan_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// One row of the e_a / e_m table (eq. 34–35 over [t0, t0 + T]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CheckpointRow {
    /// Window start t0, hours.
    #[serde(deserialize_with = "nan_if_null")]
    pub t_h: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub e_a: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub e_m: f64,
    /// max |V| over the window, V.
    #[serde(deserialize_with = "nan_if_null")]
    pub v_max: f64,
    /// RMS V over the window, V.
    #[serde(deserialize_with = "nan_if_null")]
    pub v_rms: f64,
    /// The last T before the end rather than a window on the checkpoint spacing (written
    /// only when true: `"final_window": true` on the last row).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub final_window: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub profile: String,
    pub controller: String,
    pub plant: String,
    pub seed: u64,
    /// Samples taken (including missing ones).
    pub samples: u64,
    /// Plant time covered, s.
    #[serde(deserialize_with = "nan_if_null")]
    pub duration_s: f64,
    /// Wall-clock time of the run, s.
    #[serde(deserialize_with = "nan_if_null")]
    pub wall_s: f64,
    pub checkpoints: Vec<CheckpointRow>,
    pub saturated_samples: u64,
    /// Samples missing or corrupt on the link.
    pub dropped_samples: u64,
    /// Samples on which the estimator's bound on P acted (log flag 128): a direction of θ̂
    /// the reference does not excite, held by the prior.
    #[serde(default)]
    pub p_bound_samples: u64,
    /// Samples flagged overrange (log flag 256): the sensor at the end of its range, used by
    /// the controller like missing ones.
    #[serde(default)]
    pub overrange_samples: u64,
    /// What the serial link counted (all zero for the simulated plant).
    #[serde(flatten)]
    pub link: LinkSummary,
    /// Time with |V| above the warning level, s, and its longest stretch.
    #[serde(deserialize_with = "nan_if_null")]
    pub above_warn_s: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub longest_above_warn_s: f64,
    /// Largest |V| applied over the whole run, V.
    #[serde(deserialize_with = "nan_if_null")]
    pub v_max: f64,
    /// Serialised as its text (`completed`, `stopped by user`, …), as in the log footer.
    pub stop_reason: StopReason,
    /// Samples per wall second, and the 99th percentile of |sample period − nominal| (s):
    /// the loop's timing when paced. `null` (None) where they do not apply: a run as fast as
    /// it goes, a replay. (Summaries before this version wrote 0 there; they read as 0.)
    #[serde(default)]
    pub achieved_hz: Option<f64>,
    #[serde(default)]
    pub jitter_p99_s: Option<f64>,
    /// The log file, if one was written.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub log: Option<String>,
    /// The drying observer (`docs/observer.md`): D̂/D0, Ĉ_m/C_m0 and the forecast at each
    /// checkpoint and at the end; absent from summaries written before it existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub observer: Option<ObserverSummary>,
    /// A fingerprint of the resolved profile the run used (16 hex digits, set by the front
    /// end that ran it: `setup::profile_hash`), so that a sweep can tell which of its points a
    /// summary is. Absent where the profile is not known (a replay) and in summaries written
    /// before it existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub profile_hash: Option<String>,
}

/// The serial link's counters in a summary (keys at the summary's top level; each defaults to
/// zero, so summaries written before they existed still read).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LinkSummary {
    /// Frames discarded as line noise (CRC, COBS, length).
    #[serde(default)]
    pub crc_errors: u64,
    /// Frames whose CRC held but whose type or length was wrong.
    #[serde(default)]
    pub protocol_errors: u64,
    /// Breaks in the sequence numbers (gaps of lost samples, stale duplicates).
    #[serde(default)]
    pub sequence_gaps: u64,
    /// Samples the device flagged STALE or WATCHDOG (log flag 32).
    #[serde(default)]
    pub late_answers: u64,
    /// Non-fatal ERROR frames from the device, by code name (`BAD_SEQUENCE`, …).
    #[serde(default)]
    pub device_errors: BTreeMap<String, u64>,
    /// Commands the host clamped to the device's output range (counted as saturated too).
    #[serde(default)]
    pub clamped_commands: u64,
    /// The device did not acknowledge STOP at the end of the run.
    #[serde(default)]
    pub stop_ack_missing: bool,
    /// Host answer latency (sample decoded → SET_VOLTAGE written): 99th percentile and
    /// largest, µs.
    #[serde(default)]
    pub answer_p99_us: u64,
    #[serde(default)]
    pub answer_max_us: u64,
}

impl LinkSummary {
    pub fn from_counters(c: &LinkCounters) -> LinkSummary {
        let device_errors = c
            .device_errors
            .iter()
            .enumerate()
            .filter(|(_, &n)| n > 0)
            .map(|(code, &n)| {
                let name = if code == 0 {
                    "other".to_string()
                } else {
                    error_code::name(code as u8)
                };
                (name, n)
            })
            .collect();
        LinkSummary {
            crc_errors: c.crc_errors,
            protocol_errors: c.protocol_errors,
            sequence_gaps: c.sequence_gaps,
            late_answers: c.late_answers,
            device_errors,
            clamped_commands: c.clamped_commands,
            stop_ack_missing: c.stop_ack_missing,
            answer_p99_us: c.answer_p99_us,
            answer_max_us: c.answer_max_us,
        }
    }

    /// Non-fatal device errors of every code together.
    pub fn device_errors_total(&self) -> u64 {
        self.device_errors.values().sum()
    }
}

impl CheckpointRow {
    /// The row's t0 in hours as the tables show it: `3.500`, or `final T 3.972` for the last
    /// T before the end.
    pub fn t0_label(&self) -> String {
        if self.final_window {
            format!("final T {:.3}", self.t_h)
        } else {
            format!("{:.3}", self.t_h)
        }
    }
}

impl Summary {
    /// Take the plant's link counters (after its shutdown, so that a missing STOP ACK shows).
    pub fn add_link(&mut self, c: &LinkCounters) {
        self.link = LinkSummary::from_counters(c);
    }

    /// True when the run went to its planned end.
    pub fn completed(&self) -> bool {
        self.stop_reason.completed()
    }

    /// The paper-style table: e_a and e_m per checkpoint, max and RMS |V|.
    pub fn table(&self) -> String {
        let mut out = String::new();
        let _ = writeln!(
            out,
            "{} / {} on {}: {} samples, {:.1} s of plant time in {:.2} s wall; stop: {}",
            self.profile,
            self.controller,
            self.plant,
            self.samples,
            self.duration_s,
            self.wall_s,
            self.stop_reason
        );
        let _ = writeln!(
            out,
            "{:>14} {:>9} {:>9} {:>10} {:>10}",
            "t0 [h]", "e_a [%]", "e_m [%]", "max|V| [V]", "RMS V [V]"
        );
        for c in &self.checkpoints {
            let _ = writeln!(
                out,
                "{:>14} {:>9.2} {:>9.2} {:>10.4} {:>10.4}",
                c.t0_label(),
                100.0 * c.e_a,
                100.0 * c.e_m,
                c.v_max,
                c.v_rms
            );
        }
        let _ = writeln!(
            out,
            "saturated samples: {}   dropped samples: {}   time above warning: {:.3} s (longest {:.3} s)   max |V|: {:.4} V",
            self.saturated_samples,
            self.dropped_samples,
            self.above_warn_s,
            self.longest_above_warn_s,
            self.v_max
        );
        if self.plant.starts_with("serial") || self.link != LinkSummary::default() {
            self.link_line(&mut out);
        }
        if self.p_bound_samples > 0 {
            let _ = writeln!(
                out,
                "estimator's bound on P acted on {} samples ({:.1} %): a direction of θ the \
                 reference does not excite was held by the prior",
                self.p_bound_samples,
                100.0 * self.p_bound_samples as f64 / self.samples.max(1) as f64
            );
        }
        // A summary from before null (0 for an unpaced run) shows no timing either.
        if let (Some(hz), Some(jitter)) =
            (self.achieved_hz.filter(|hz| *hz > 0.0), self.jitter_p99_s)
        {
            let _ = writeln!(
                out,
                "loop timing: {hz:.3} samples/s achieved, p99 period jitter {:.3} ms",
                1e3 * jitter
            );
        }
        if let Some(log) = &self.log {
            let _ = writeln!(out, "log: {log}");
        }
        out
    }

    /// The table's line on the serial link: its errors, late answers, answer times and STOP.
    fn link_line(&self, out: &mut String) {
        let l = &self.link;
        let errors = if l.device_errors.is_empty() {
            "none".to_string()
        } else {
            l.device_errors
                .iter()
                .map(|(k, n)| format!("{k} {n}"))
                .collect::<Vec<_>>()
                .join(", ")
        };
        let _ = writeln!(
            out,
            "link: crc errors {}   protocol errors {}   sequence gaps {}   late answers {} \
             ({:.2} %)   device errors {}   clamped commands {}   overrange samples {}   \
             answer p99 {:.3} ms (max {:.3} ms)   STOP {}",
            l.crc_errors,
            l.protocol_errors,
            l.sequence_gaps,
            l.late_answers,
            100.0 * l.late_answers as f64 / self.samples.max(1) as f64,
            errors,
            l.clamped_commands,
            self.overrange_samples,
            l.answer_p99_us as f64 * 1e-3,
            l.answer_max_us as f64 * 1e-3,
            if l.stop_ack_missing {
                "not acknowledged"
            } else {
                "acknowledged"
            }
        );
    }
}

/// A `--fail-if` condition: `e_a>0.05`, `max(e_m)>=0.1`, `v_max>1.5`, `saturated_samples>0`.
#[derive(Debug, Clone, PartialEq)]
pub struct FailIf {
    text: String,
    quantity: Quantity,
    over_all: bool,
    op: Op,
    threshold: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Quantity {
    Ea,
    Em,
    VMax,
    VRms,
    Saturated,
    Dropped,
    AboveWarn,
    Overrange,
    CrcErrors,
    ProtocolErrors,
    SequenceGaps,
    LateAnswers,
    DeviceErrors,
    ClampedCommands,
    StopAckMissing,
    AnswerP99,
}

/// The comparison of a `--fail-if` condition.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Op {
    Gt,
    Ge,
    Lt,
    Le,
}

impl Op {
    /// Split `lhs OP rhs` (whitespace already removed) at its comparison; None without one.
    pub fn split(compact: &str) -> Option<(&str, Op, &str)> {
        let at = compact.find(['>', '<'])?;
        let (lhs, rest) = compact.split_at(at);
        let (op, rhs) = if let Some(r) = rest.strip_prefix(">=") {
            (Op::Ge, r)
        } else if let Some(r) = rest.strip_prefix("<=") {
            (Op::Le, r)
        } else if let Some(r) = rest.strip_prefix('>') {
            (Op::Gt, r)
        } else {
            (Op::Lt, &rest[1..])
        };
        Some((lhs, op, rhs))
    }

    /// Why `compact` has no comparison, for the error: what it holds in its place, if
    /// anything looks like one (`==`, `≥`).
    pub fn why_none(compact: &str) -> String {
        const LOOK_ALIKES: [(&str, &str); 5] = [
            ("==", ">= or <="),
            ("!=", "> or <"),
            ("≥", ">="),
            ("≤", "<="),
            ("=", ">= or <="),
        ];
        match LOOK_ALIKES
            .iter()
            .find(|(typed, _)| compact.contains(typed))
        {
            Some((typed, instead)) => format!(
                "'{typed}' is no comparison here (write {instead}: the comparisons are >, >=, < \
                 and <=)"
            ),
            None => "no comparison (>, >=, < or <=)".to_string(),
        }
    }

    pub fn holds(self, value: f64, threshold: f64) -> bool {
        match self {
            Op::Gt => value > threshold,
            Op::Ge => value >= threshold,
            Op::Lt => value < threshold,
            Op::Le => value <= threshold,
        }
    }
}

pub const FAIL_IF_FORMS: &str = "QUANTITY OP NUMBER, QUANTITY one of e_a, e_m, v_max, v_rms \
(last checkpoint), max(e_a), max(e_m), max(v_max), max(v_rms) (over all checkpoints), \
saturated_samples, dropped_samples, above_warn_s, overrange_samples and the serial link's \
crc_errors, protocol_errors, sequence_gaps, late_answers, device_errors (all codes), \
clamped_commands, stop_ack_missing (0 or 1), answer_p99_us; OP one of > >= < <=; NUMBER a \
fraction or, for e_a and e_m, a percentage (e.g. 'e_a>0.05' or 'e_a>5%')";

/// The number of a `--fail-if` condition: a plain number, or for a fraction (`e_a`, `e_m`) a
/// percentage with an explicit `%` (`5%` is 0.05). Returns the number as a fraction; the error
/// says what is wrong with `rhs` (the caller adds which condition it was and its forms).
pub fn parse_threshold(rhs: &str, is_fraction: bool) -> Result<f64> {
    let rhs = rhs.trim();
    let (num, per) = match rhs.strip_suffix('%') {
        Some(n) if is_fraction => (n.trim_end(), 100.0),
        Some(_) => bail!("'%' is only for e_a and e_m (fractions); this quantity has units"),
        None => (rhs, 1.0),
    };
    // Divided (not multiplied by 0.01): 5 / 100 is exactly the double nearest 0.05.
    match num.parse::<f64>() {
        Ok(x) if x.is_finite() => Ok(x / per),
        _ => bail!("'{rhs}' is not a number"),
    }
}

impl std::str::FromStr for FailIf {
    type Err = anyhow::Error;

    fn from_str(text: &str) -> Result<FailIf> {
        let compact: String = text.chars().filter(|c| !c.is_whitespace()).collect();
        let Some((lhs, op, rhs)) = Op::split(&compact) else {
            bail!(
                "bad --fail-if '{text}': {}; expected {FAIL_IF_FORMS}",
                Op::why_none(&compact)
            );
        };
        let (name, over_all) = match lhs.strip_prefix("max(").and_then(|s| s.strip_suffix(')')) {
            Some(inner) => (inner, true),
            None => (lhs, false),
        };
        let quantity = match name {
            "e_a" => Quantity::Ea,
            "e_m" => Quantity::Em,
            "v_max" => Quantity::VMax,
            "v_rms" => Quantity::VRms,
            "saturated_samples" if !over_all => Quantity::Saturated,
            "dropped_samples" if !over_all => Quantity::Dropped,
            "above_warn_s" if !over_all => Quantity::AboveWarn,
            "overrange_samples" if !over_all => Quantity::Overrange,
            "crc_errors" if !over_all => Quantity::CrcErrors,
            "protocol_errors" if !over_all => Quantity::ProtocolErrors,
            "sequence_gaps" if !over_all => Quantity::SequenceGaps,
            "late_answers" if !over_all => Quantity::LateAnswers,
            "device_errors" if !over_all => Quantity::DeviceErrors,
            "clamped_commands" if !over_all => Quantity::ClampedCommands,
            "stop_ack_missing" if !over_all => Quantity::StopAckMissing,
            "answer_p99_us" if !over_all => Quantity::AnswerP99,
            _ => {
                bail!("bad --fail-if '{text}': unknown quantity '{lhs}'; expected {FAIL_IF_FORMS}")
            }
        };
        let is_fraction = matches!(quantity, Quantity::Ea | Quantity::Em);
        let threshold = match parse_threshold(rhs, is_fraction) {
            Ok(x) => x,
            Err(why) => bail!("bad --fail-if '{text}': {why}; expected {FAIL_IF_FORMS}"),
        };
        Ok(FailIf {
            text: text.trim().to_string(),
            quantity,
            over_all,
            op,
            threshold,
        })
    }
}

impl FailIf {
    /// Some(message) when the condition holds for this summary.
    pub fn check(&self, s: &Summary) -> Option<String> {
        let of = |c: &CheckpointRow| match self.quantity {
            Quantity::Ea => c.e_a,
            Quantity::Em => c.e_m,
            Quantity::VMax => c.v_max,
            _ => c.v_rms,
        };
        let value = match self.quantity {
            Quantity::Saturated => s.saturated_samples as f64,
            Quantity::Dropped => s.dropped_samples as f64,
            Quantity::AboveWarn => s.above_warn_s,
            Quantity::Overrange => s.overrange_samples as f64,
            Quantity::CrcErrors => s.link.crc_errors as f64,
            Quantity::ProtocolErrors => s.link.protocol_errors as f64,
            Quantity::SequenceGaps => s.link.sequence_gaps as f64,
            Quantity::LateAnswers => s.link.late_answers as f64,
            Quantity::DeviceErrors => s.link.device_errors_total() as f64,
            Quantity::ClampedCommands => s.link.clamped_commands as f64,
            Quantity::StopAckMissing => f64::from(u8::from(s.link.stop_ack_missing)),
            Quantity::AnswerP99 => s.link.answer_p99_us as f64,
            _ if self.over_all => s.checkpoints.iter().map(of).fold(f64::NAN, f64::max),
            _ => s.checkpoints.last().map(of).unwrap_or(f64::NAN),
        };
        // A run without any checkpoint cannot show it met the condition: fail loudly.
        if value.is_nan() {
            return Some(format!("--fail-if '{}': no checkpoint to test", self.text));
        }
        self.op
            .holds(value, self.threshold)
            .then(|| format!("--fail-if '{}' holds: value is {value:.6}", self.text))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn summary() -> Summary {
        let row = |t_h, e_a| CheckpointRow {
            t_h,
            e_a,
            e_m: 2.0 * e_a,
            v_max: 1.2,
            v_rms: 0.5,
            final_window: false,
        };
        Summary {
            profile: "batch-one".into(),
            controller: "adaptive".into(),
            plant: "sim".into(),
            seed: 1,
            samples: 10,
            duration_s: 0.01,
            wall_s: 0.0,
            checkpoints: vec![row(0.0, 0.08), row(0.5, 0.03)],
            saturated_samples: 3,
            dropped_samples: 0,
            p_bound_samples: 0,
            overrange_samples: 0,
            link: LinkSummary::default(),
            above_warn_s: 0.0,
            longest_above_warn_s: 0.0,
            v_max: 1.2,
            stop_reason: StopReason::Completed,
            achieved_hz: None,
            jitter_p99_s: None,
            log: None,
            observer: None,
            profile_hash: None,
        }
    }

    /// Issue 17: the last T before the end is labelled in the table, and marked in the JSON.
    #[test]
    fn the_final_window_is_labelled() {
        let mut s = summary();
        s.checkpoints[1].t_h = 0.0294;
        s.checkpoints[1].final_window = true;
        let table = s.table();
        assert!(table.contains("\n final T 0.029 "), "{table}");
        assert!(table.contains("\n         0.000 "), "{table}");
        let v = serde_json::to_value(&s).unwrap();
        assert_eq!(v["checkpoints"][1]["final_window"], true);
        assert!(v["checkpoints"][0].get("final_window").is_none(), "{v}");
    }

    /// Issue 17: figures that do not apply are `null`, not 0, and the keys stay.
    #[test]
    fn timing_of_an_unpaced_run_is_null() {
        let mut s = summary();
        let v = serde_json::to_value(&s).unwrap();
        assert!(
            v["achieved_hz"].is_null() && v["jitter_p99_s"].is_null(),
            "{v}"
        );
        assert!(!s.table().contains("loop timing"));
        s.achieved_hz = Some(1000.0);
        s.jitter_p99_s = Some(1.3e-4);
        let v = serde_json::to_value(&s).unwrap();
        assert_eq!(v["achieved_hz"], 1000.0);
        assert!(s.table().contains("loop timing: 1000.000 samples/s"));
        let back: Summary = serde_json::from_value(v).unwrap();
        assert_eq!(back, s);
    }

    #[test]
    fn fail_if_last_and_max() {
        let s = summary();
        let f = |t: &str| t.parse::<FailIf>().unwrap().check(&s);
        assert!(f("e_a>0.05").is_none());
        assert!(f("max(e_a) > 0.05").is_some());
        assert!(f("e_m>=0.06").is_some());
        assert!(f("v_max<1.0").is_none());
        assert!(f("saturated_samples>0").is_some());
        assert!(f("dropped_samples>0").is_none());
    }

    #[test]
    fn fail_if_percent_is_the_fraction() {
        let s = summary();
        for (pct, frac) in [
            ("e_a>5%", "e_a>0.05"),
            ("max(e_a) > 5 %", "max(e_a)>0.05"),
            ("e_m>=6%", "e_m>=0.06"),
            ("max(e_m)<16.5%", "max(e_m)<0.165"),
        ] {
            let (p, f) = (
                pct.parse::<FailIf>().unwrap(),
                frac.parse::<FailIf>().unwrap(),
            );
            assert!((p.threshold - f.threshold).abs() < 1e-15, "{pct} vs {frac}");
            assert_eq!(p.check(&s).is_some(), f.check(&s).is_some(), "{pct}");
        }
        assert!("max(e_a)>5%".parse::<FailIf>().unwrap().check(&s).is_some());
        assert!("max(e_a)>9%".parse::<FailIf>().unwrap().check(&s).is_none());
        assert_eq!(parse_threshold("12.5%", true).unwrap(), 0.125);
    }

    #[test]
    fn fail_if_errors_show_forms() {
        for bad in [
            "e_a",
            "e_x>1",
            "e_a>abc",
            "max(saturated_samples)>1",
            "v_max>50%",
            "saturated_samples>1%",
            "e_a>%",
            "e_a>5%%",
        ] {
            let err = bad.parse::<FailIf>().unwrap_err().to_string();
            assert!(err.contains("QUANTITY OP NUMBER"), "{err}");
        }
        // A look-alike of a comparison is named, with the one to write.
        for (bad, says) in [
            ("e_a==0.05", "'==' is no comparison here (write >= or <="),
            ("e_a≤0.05", "'≤' is no comparison here (write <="),
            ("e_a", "no comparison (>, >=, < or <=)"),
        ] {
            let err = bad.parse::<FailIf>().unwrap_err().to_string();
            assert!(err.contains(says), "{err}");
        }
    }

    #[test]
    fn fail_if_tests_the_link_counters() {
        let mut s = summary();
        let f = |s: &Summary, t: &str| t.parse::<FailIf>().unwrap().check(s).is_some();
        for q in [
            "crc_errors>0",
            "protocol_errors>0",
            "sequence_gaps>0",
            "late_answers>0",
            "device_errors>0",
            "clamped_commands>0",
            "stop_ack_missing>0",
            "overrange_samples>0",
            "answer_p99_us>1000",
        ] {
            assert!(!f(&s, q), "{q} held on a clean run");
        }
        s.link.crc_errors = 3;
        s.link.late_answers = 12;
        s.link.device_errors.insert("BAD_SEQUENCE".into(), 2);
        s.link.device_errors.insert("BUSY".into(), 1);
        s.link.stop_ack_missing = true;
        s.link.answer_p99_us = 1500;
        s.overrange_samples = 4;
        assert!(f(&s, "crc_errors>2") && !f(&s, "crc_errors>3"));
        assert!(f(&s, "late_answers>=12"));
        assert!(f(&s, "device_errors>=3") && !f(&s, "device_errors>3"));
        assert!(f(&s, "stop_ack_missing>0"));
        assert!(f(&s, "overrange_samples>3"));
        assert!(f(&s, "answer_p99_us>1000"));
        assert!("max(crc_errors)>0".parse::<FailIf>().is_err());
        let table = s.table();
        assert!(
            table.contains("crc errors 3") && table.contains("BAD_SEQUENCE 2, BUSY 1"),
            "{table}"
        );
        assert!(table.contains("STOP not acknowledged"), "{table}");
        let text = serde_json::to_string(&s).unwrap();
        assert!(
            text.contains(r#""device_errors":{"BAD_SEQUENCE":2,"BUSY":1}"#),
            "{text}"
        );
        assert_eq!(serde_json::from_str::<Summary>(&text).unwrap(), s);
    }

    #[test]
    fn a_summary_without_the_link_keys_still_reads() {
        let mut v = serde_json::to_value(summary()).unwrap();
        let o = v.as_object_mut().unwrap();
        for k in [
            "crc_errors",
            "protocol_errors",
            "sequence_gaps",
            "late_answers",
            "device_errors",
            "clamped_commands",
            "stop_ack_missing",
            "answer_p99_us",
            "answer_max_us",
            "overrange_samples",
        ] {
            assert!(o.remove(k).is_some(), "{k} not written");
        }
        let back: Summary = serde_json::from_value(v).unwrap();
        assert_eq!(back, summary());
        // A sim run's table has no link line.
        assert!(!summary().table().contains("link:"));
    }

    #[test]
    fn a_nan_written_as_null_reads_back_as_nan() {
        let mut s = summary();
        s.checkpoints[0].e_a = f64::NAN;
        s.v_max = f64::NAN;
        let text = serde_json::to_string(&s).unwrap();
        assert!(text.contains(r#""e_a":null"#), "{text}");
        let back: Summary = serde_json::from_str(&text).unwrap();
        assert!(back.checkpoints[0].e_a.is_nan() && back.v_max.is_nan());
        assert_eq!(back.checkpoints[1], s.checkpoints[1]);
    }

    #[test]
    fn summary_json_round_trips_and_table_lists_rows() {
        let s = summary();
        let text = serde_json::to_string(&s).unwrap();
        assert_eq!(serde_json::from_str::<Summary>(&text).unwrap(), s);
        let table = s.table();
        assert!(table.contains("   0.500      3.00      6.00"), "{table}");
    }
}
