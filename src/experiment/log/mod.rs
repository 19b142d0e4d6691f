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
//! The columns are one table, [`LOG_COLUMNS`]: name, unit, format, required or optional (see
//! [`columns`] for what follows from it and the two hot paths that spell it out again).
//! Numbers are written with fixed precision ([`Record::rounded`] gives exactly the values read
//! back): `t_s` 6 decimals (1 µs), the mm columns 5 (0.01 µm, the sensor resolves 5 µm),
//! `v_V` 5 (10 µV), θ̂ and trace(P) 6 significant digits, flags as an integer; `NaN`, `inf`.

pub mod columns;
mod format;
mod reader;
mod writer;

use std::path::{Path, PathBuf};

use anyhow::{bail, Result};
use chrono::{DateTime, SecondsFormat, Utc};

use crate::experiment::stop::StopReason;
use columns::write_row_exact;
use format::Cursor;

pub use columns::{Column, Format, COLUMNS, LOG_COLUMNS, N_COLUMNS, ROW_MAX};
pub use format::{parse_f64, parse_u32, round_like_log, round_sig_like_log, NumWriter};
pub use reader::{LogReader, ResumePoint};
pub use writer::{Backpressure, LogWriter};

/// Decimals of `t_s`.
pub const T_DECIMALS: u32 = 6;
/// Decimals of the displacement columns (`r_mm`, `ym_mm`, `y_mm`, `yraw_mm`).
pub const MM_DECIMALS: u32 = 5;
/// Decimals of `v_V`.
pub const V_DECIMALS: u32 = 5;
/// Significant digits of θ̂ (`a1`, `a2`, `b1`, `b2`) and `trace_p`.
pub const EST_SIG_DIGITS: u32 = 6;

/// One logged sample: a row of the log (its columns: [`LOG_COLUMNS`]).
#[allow(non_snake_case)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Record {
    /// Plant time, s.
    pub t_s: f64,
    /// Reference r(t), mm.
    pub r_mm: f64,
    /// Desired output y_m = G_m r, mm.
    pub ym_mm: f64,
    /// Filtered output the controller saw, mm (NaN for a missing sample).
    pub y_mm: f64,
    /// Sensor reading before the output filter, mm.
    pub yraw_mm: f64,
    /// Voltage applied over the next step (after every limit), V.
    pub v_V: f64,
    /// θ̂ = (â1, â2, b̂1, b̂2); NaN for controllers without an estimate.
    pub theta: [f64; 4],
    /// trace(P) of the estimator.
    pub trace_p: f64,
    /// Bits of [`crate::plant::flags`].
    pub flags: u32,
}

impl Record {
    /// A record from its eleven numeric cells in [`COLUMNS`] order, and the flags: the
    /// reader's straight-line parser builds rows with this (a test checks it against
    /// [`LOG_COLUMNS`]).
    pub fn from_cells(v: [f64; 11], flags: u32) -> Record {
        Record {
            t_s: v[0],
            r_mm: v[1],
            ym_mm: v[2],
            y_mm: v[3],
            yraw_mm: v[4],
            v_V: v[5],
            theta: [v[6], v[7], v[8], v[9]],
            trace_p: v[10],
            flags,
        }
    }

    /// Append this record as one CSV row (with its newline) to `out`.
    pub fn write_row(&self, out: &mut Vec<u8>) {
        let mut buf = [0u8; ROW_MAX];
        match put_row(&mut buf, 0, self) {
            Some(n) => out.extend_from_slice(&buf[..n]),
            None => write_row_exact(self, out),
        }
    }
}

/// Format `rec` as one CSV row (with its newline) at `buf[pos..]`, which must have
/// [`ROW_MAX`] bytes of room (bytes past the row may be overwritten). Returns the end of the
/// row, or None when a value needs the exact form ([`Record::write_row`] handles that).
///
/// The writer's hot path: [`LOG_COLUMNS`] spelled out, straight-line, with no dispatch per
/// cell. A test checks that it writes what the table says, byte for byte.
#[inline]
pub fn put_row(buf: &mut [u8], pos: usize, rec: &Record) -> Option<usize> {
    let mut c = Cursor { buf, pos, ok: true };
    c.fixed(rec.t_s, T_DECIMALS);
    for x in [rec.r_mm, rec.ym_mm, rec.y_mm, rec.yraw_mm] {
        c.byte(b',');
        c.fixed(x, MM_DECIMALS);
    }
    c.byte(b',');
    c.fixed(rec.v_V, V_DECIMALS);
    for x in rec.theta {
        c.byte(b',');
        c.sig(x, EST_SIG_DIGITS);
    }
    c.byte(b',');
    c.sig(rec.trace_p, EST_SIG_DIGITS);
    c.byte(b',');
    c.uint(rec.flags as u64);
    c.byte(b'\n');
    c.ok.then_some(c.pos)
}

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
