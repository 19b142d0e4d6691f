//! The experiment log: one CSV row per sample, `#` metadata lines above and below.
//!
//! ```text
//! # ppybench 0.1.0
//! # started_utc: 2025-01-01T12:00:00.000000Z
//! # profile: batch-one
//! # plant: …
//! # controller: …
//! # seed: 1
//! # sample_rate_hz: 1000
//! # controller_kind: adaptive
//! # command_line: ppybench --batch --log run.csv
//! # git_commit: 0123456789abcdef0123456789abcdef01234567
//! # host: lab-pc
//! # os: linux 6.1.0 x86_64
//! # <extra key>: <value>
//! # profile.toml | <each line of the resolved profile>
//! t_s,r_mm,ym_mm,y_mm,yraw_mm,v_V,a1,a2,b1,b2,trace_p,flags
//! 0.000000,0.00000,0.00000,0.00120,0.00000,0.00000,4,2,1,3,400,0
//! …
//! # ended_utc: 2025-01-01T16:00:00.000000Z
//! # samples: 14400000
//! # saturated_samples: 0
//! # dropped_samples: 0
//! # stop_reason: completed
//! # <extra key>: <value>
//! ```
//!
//! `pandas.read_csv(path, comment='#')` reads it as is: metadata lines start with `#`, data
//! rows never contain `#`, there are no blank lines. A log without a footer (crash, power loss)
//! is still valid: every complete row parses, and [`LogReader`] ends with a warning at a line
//! cut off mid-row.
//!
//! A `.csv.zst` log is the same text as a zstd stream (`compress`): the writer compresses on
//! its thread, the reader decodes whatever file starts with the zstd magic number.
//!
//! The columns are one table, [`LOG_COLUMNS`]: name, unit, format, required or optional, made
//! with [`Record`], its row writer and the fast reader's cells from the core's one declaration
//! of the columns (`ppybench_core::log_record_fields`; see [`columns`] for what follows).
//! Numbers are written with fixed precision ([`Record::rounded`] gives exactly the values read
//! back): `t_s` 6 decimals (1 µs), the mm columns 5 (0.01 µm, the sensor resolves 5 µm),
//! `v_V` 5 (10 µV), θ̂ and trace(P) 6 significant digits, flags as an integer; `NaN`, `inf`.

mod compress;
mod parallel;
mod reader;
mod writer;

use std::path::{Path, PathBuf};

use anyhow::{bail, Result};
use chrono::{DateTime, SecondsFormat, Utc};

use crate::experiment::drying::ObserverRow;
use crate::experiment::stop::StopReason;
use crate::experiment::summary::{CheckpointRow, Summary};

// The record and its text form are the core's (the runner rounds as the log writes);
// re-exported so that a log's reader and writer name them from here.
pub use crate::experiment::record::columns::{
    self, Column, Format, COLUMNS, FLAGS_COLUMN, LOG_COLUMNS, N_COLUMNS, ROW_MAX,
};

pub use crate::experiment::record::format::{
    parse_f64, parse_u32, round_like_log, round_sig_like_log, NumWriter,
};
pub use crate::experiment::record::{
    put_row, Compression, Record, DEFAULT_ZSTD_LEVEL, EST_SIG_DIGITS, MM_DECIMALS, T_DECIMALS,
    V_DECIMALS,
};
pub use compress::{is_log_name, is_zstd_name, log_stem, WINDOW_LOG_MAX};
pub use reader::{LogReader, ResumePoint};
pub use writer::{Backpressure, LogWriter};

/// Header key naming the controller (`adaptive`, `pid`, `fixed-mf`, `excitation`).
pub const CONTROLLER_KIND_KEY: &str = "controller_kind";

/// Header key of a run whose loop ran on the device (`device`, protocol §14); a run of the
/// host's loop has none.
pub const LOCATION_KEY: &str = "controller_location";

/// Header key saying where a fixed model-following θ came from.
pub const THETA_SOURCE_KEY: &str = "theta_source";

/// Metadata written above the rows.
#[derive(Debug, Clone, PartialEq)]
pub struct LogHeader {
    /// ppybench version that wrote the log.
    pub version: String,
    pub profile_name: String,
    /// The resolved profile (every setting), as TOML.
    pub profile_toml: String,
    /// One line describing the plant.
    pub plant: String,
    /// One line describing the controller.
    pub controller: String,
    pub seed: u64,
    pub sample_rate_hz: f64,
    pub started_utc: DateTime<Utc>,
    /// Further `# key: value` lines, in order.
    pub extra: Vec<(String, String)>,
}

#[cfg(test)]
impl LogHeader {
    /// A plain header for the log modules' tests: 1 kHz, seed 1, started 2025-01-01.
    pub(crate) fn for_tests() -> LogHeader {
        use chrono::TimeZone;
        LogHeader {
            version: "test".into(),
            profile_name: "p".into(),
            profile_toml: String::new(),
            plant: "plant".into(),
            controller: "controller".into(),
            seed: 1,
            sample_rate_hz: 1000.0,
            started_utc: Utc.with_ymd_and_hms(2025, 1, 1, 0, 0, 0).unwrap(),
            extra: Vec::new(),
        }
    }
}

/// Metadata written below the rows when a run ends.
#[derive(Debug, Clone, PartialEq)]
pub struct LogFooter {
    pub ended_utc: DateTime<Utc>,
    pub samples: u64,
    pub saturated_samples: u64,
    pub dropped_samples: u64,
    /// Why the run ended, written as its text (`completed`, `stopped by user`, …).
    pub stop_reason: StopReason,
    /// Further `# key: value` lines, e.g. `("summary_json", "{…}")` (one line).
    pub extra: Vec<(String, String)>,
}

const HEADER_KEYS: [&str; 6] = [
    "started_utc",
    "profile",
    "plant",
    "controller",
    "seed",
    "sample_rate_hz",
];
const FOOTER_KEYS: [&str; 5] = [
    "ended_utc",
    "samples",
    "saturated_samples",
    "dropped_samples",
    "stop_reason",
];
const MAGIC: &str = "# ppybench";

/// Whether the regular file at `path` begins as a ppybench log does — its first line's magic,
/// as written or in a zstd stream (read as the reader reads one: `compress::Source`) —
/// what computed data may never replace.
pub fn is_log_file(path: &Path) -> bool {
    use std::io::Read;
    let Ok(file) = std::fs::File::open(path) else {
        return false;
    };
    let Ok(mut source) = compress::Source::new(file, path) else {
        return false;
    };
    let mut start = [0u8; MAGIC.len() + 1];
    source.read_exact(&mut start).is_ok() && start == *format!("{MAGIC} ").as_bytes()
}
const TOML_PREFIX: &str = "# profile.toml |";

fn iso8601(t: &DateTime<Utc>) -> String {
    t.to_rfc3339_opts(SecondsFormat::Micros, true)
}

/// One line, no matter what the caller passed: newlines would break the format.
fn one_line(s: &str) -> String {
    s.replace(['\r', '\n'], " ")
}

fn check_extra_key(key: &str, reserved: &[&str]) -> Result<()> {
    let bad = key.is_empty()
        || key.trim() != key
        || key.contains([':', '\r', '\n', ','])
        || key.starts_with('#')
        || key.starts_with("profile.toml")
        || key.starts_with("ppybench")
        || reserved.contains(&key);
    if bad {
        bail!(
            "log metadata key '{}' is not allowed (it must be non-empty, without ':', ',', \
             newlines or surrounding spaces, and not one of {})",
            key.escape_debug(),
            reserved.join(", ")
        );
    }
    Ok(())
}

impl LogHeader {
    /// The header lines, ending with the column row.
    pub fn to_text(&self) -> Result<String> {
        let mut s = String::with_capacity(1024 + self.profile_toml.len() * 2);
        let line = |s: &mut String, k: &str, v: &str| {
            s.push_str("# ");
            s.push_str(k);
            s.push_str(": ");
            s.push_str(&one_line(v));
            s.push('\n');
        };
        s.push_str(MAGIC);
        s.push(' ');
        s.push_str(&one_line(&self.version));
        s.push('\n');
        line(&mut s, "started_utc", &iso8601(&self.started_utc));
        line(&mut s, "profile", &self.profile_name);
        line(&mut s, "plant", &self.plant);
        line(&mut s, "controller", &self.controller);
        line(&mut s, "seed", &self.seed.to_string());
        if !(self.sample_rate_hz.is_finite() && self.sample_rate_hz > 0.0) {
            bail!(
                "log header: sample_rate_hz must be a finite number > 0 (got {})",
                self.sample_rate_hz
            );
        }
        // Shortest round-trip form: the reader gets the same f64 back.
        line(&mut s, "sample_rate_hz", &self.sample_rate_hz.to_string());
        for (k, v) in &self.extra {
            check_extra_key(k, &HEADER_KEYS)?;
            line(&mut s, k, v);
        }
        for l in self.profile_toml.lines() {
            s.push_str(TOML_PREFIX);
            s.push(' ');
            s.push_str(l);
            s.push('\n');
        }
        s.push_str(COLUMNS);
        s.push('\n');
        Ok(s)
    }
}

impl LogFooter {
    /// The footer lines.
    pub fn to_text(&self) -> Result<String> {
        let mut s = String::with_capacity(256);
        let mut line = |k: &str, v: &str| {
            s.push_str("# ");
            s.push_str(k);
            s.push_str(": ");
            s.push_str(&one_line(v));
            s.push('\n');
        };
        line("ended_utc", &iso8601(&self.ended_utc));
        line("samples", &self.samples.to_string());
        line("saturated_samples", &self.saturated_samples.to_string());
        line("dropped_samples", &self.dropped_samples.to_string());
        line("stop_reason", &self.stop_reason.to_string());
        for (k, v) in &self.extra {
            check_extra_key(k, &FOOTER_KEYS)?;
            line(k, v);
        }
        Ok(s)
    }
}

/// Footer key of the run's summary as one line of JSON.
pub const SUMMARY_KEY: &str = "summary_json";
/// Footer key of further lines of the summary's checkpoints (a JSON array each), in order.
pub const CHECKPOINTS_KEY: &str = "summary_checkpoints";
/// Footer key of further lines of the drying observer's checkpoints (`observer.checkpoints`
/// of the summary; a JSON array each), in order.
pub const OBSERVER_CHECKPOINTS_KEY: &str = "summary_observer_checkpoints";
/// Longest summary line written: a summary longer than this (a run with thousands of
/// checkpoints) keeps its checkpoints in `summary_checkpoints` (and the observer's in
/// `summary_observer_checkpoints`) lines of at most this much, so that every line stays well
/// under what line-based readers take (this one's: 1 MiB).
pub const SUMMARY_LINE_MAX: usize = 256 * 1024;

/// The footer lines of a run's summary: `summary_json`, and for a long one its checkpoints
/// (and the observer's) split over further lines.
pub fn summary_footer_lines(summary: &Summary) -> Result<Vec<(String, String)>> {
    let json = serde_json::to_string(summary)?;
    if json.len() <= SUMMARY_LINE_MAX {
        return Ok(vec![(SUMMARY_KEY.into(), json)]);
    }
    let mut head = Summary {
        checkpoints: Vec::new(),
        ..summary.clone()
    };
    if let Some(o) = &mut head.observer {
        o.checkpoints.clear();
    }
    let mut lines = vec![(SUMMARY_KEY.to_string(), serde_json::to_string(&head)?)];
    array_lines(&mut lines, CHECKPOINTS_KEY, &summary.checkpoints)?;
    if let Some(o) = &summary.observer {
        array_lines(&mut lines, OBSERVER_CHECKPOINTS_KEY, &o.checkpoints)?;
    }
    Ok(lines)
}

/// `rows` as JSON arrays under `key`, each line at most [`SUMMARY_LINE_MAX`] (unless one row
/// is longer).
fn array_lines<T: serde::Serialize>(
    lines: &mut Vec<(String, String)>,
    key: &str,
    rows: &[T],
) -> Result<()> {
    let mut line = String::from("[");
    for row in rows {
        let cell = serde_json::to_string(row)?;
        if line.len() + cell.len() + 2 > SUMMARY_LINE_MAX && line.len() > 1 {
            line.push(']');
            lines.push((key.into(), std::mem::replace(&mut line, "[".into())));
        }
        if line.len() > 1 {
            line.push(',');
        }
        line.push_str(&cell);
    }
    line.push(']');
    lines.push((key.into(), line));
    Ok(())
}

/// The summary a footer holds (one `summary_json` line, or with its checkpoints in further
/// lines); None without one, or if it does not read (the log's reader warns of that:
/// [`read_footer_summary`]).
pub fn footer_summary(footer: &LogFooter) -> Option<Summary> {
    read_footer_summary(footer).ok().flatten()
}

/// The summary a footer holds: None without one, an error naming the line that does not read.
pub fn read_footer_summary(footer: &LogFooter) -> Result<Option<Summary>, String> {
    let Some((_, json)) = footer.extra.iter().find(|(k, _)| k == SUMMARY_KEY) else {
        return Ok(None);
    };
    let mut summary: Summary =
        crate::json::from_str(json).map_err(|e| format!("its {SUMMARY_KEY} line: {e}"))?;
    for (key, rows) in &footer.extra {
        if key == CHECKPOINTS_KEY {
            let rows: Vec<CheckpointRow> =
                crate::json::from_str(rows).map_err(|e| format!("a {key} line: {e}"))?;
            summary.checkpoints.extend(rows);
        } else if key == OBSERVER_CHECKPOINTS_KEY {
            let rows: Vec<ObserverRow> =
                crate::json::from_str(rows).map_err(|e| format!("a {key} line: {e}"))?;
            let Some(observer) = summary.observer.as_mut() else {
                return Err(format!("a {key} line, for a run without the observer"));
            };
            observer.checkpoints.extend(rows);
        }
    }
    Ok(Some(summary))
}

/// `dir/<UTC start>_<profile>_<controller>.csv`, e.g.
/// `logs/20250101T120000.000Z_batch-one_adaptive.csv`: milliseconds keep two quick runs apart,
/// and anything but letters, digits, `-`, `_` and `.` in the names becomes `-`.
pub fn default_log_path(
    dir: &Path,
    profile: &str,
    controller: &str,
    start: DateTime<Utc>,
) -> PathBuf {
    fn safe(s: &str) -> String {
        let t: String = s
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.') {
                    c
                } else {
                    '-'
                }
            })
            .collect();
        let t = t.trim_matches('.');
        if t.is_empty() {
            "unnamed".to_string()
        } else {
            t.to_string()
        }
    }
    dir.join(format!(
        "{}_{}_{}.csv",
        start.format("%Y%m%dT%H%M%S%.3fZ"),
        safe(profile),
        safe(controller)
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use chrono::TimeZone;

    #[test]
    fn default_path_is_filename_safe() {
        let t = Utc.with_ymd_and_hms(2025, 3, 4, 5, 6, 7).unwrap();
        let p = default_log_path(Path::new("logs"), "batch one/../x", "fixed-mf", t);
        assert_eq!(
            p,
            Path::new("logs").join("20250304T050607.000Z_batch-one-..-x_fixed-mf.csv")
        );
        let p = default_log_path(Path::new("d"), "", "..", t);
        assert_eq!(
            p,
            Path::new("d").join("20250304T050607.000Z_unnamed_unnamed.csv")
        );
    }

    #[test]
    fn reserved_extra_keys_are_refused() {
        let mut f = LogFooter {
            ended_utc: Utc.with_ymd_and_hms(2025, 1, 1, 0, 0, 0).unwrap(),
            samples: 1,
            saturated_samples: 0,
            dropped_samples: 0,
            stop_reason: "done\nagain".into(),
            extra: vec![("summary_json".into(), "{\"a\": 1}".into())],
        };
        let text = f.to_text().unwrap();
        assert!(text.contains("# stop_reason: done again\n"), "{text}");
        assert!(text.contains("# summary_json: {\"a\": 1}\n"));
        for bad in ["samples", "", "a:b", " x", "# y", "a\nb"] {
            f.extra = vec![(bad.into(), "v".into())];
            assert!(f.to_text().is_err(), "key {bad:?} accepted");
        }
    }
}
