//! One logged sample, [`Record`], and its text form: the columns ([`columns::LOG_COLUMNS`]),
//! their precision and the number writer and reader ([`format`](mod@format)). Pure: the runner rounds each
//! record as the log will hold it, so its figures are exactly what a replay reads back; the
//! log's files, threads and header/footer are at the edge (`ppybench::experiment::log`).

pub mod columns;
pub mod format;

use serde::{Deserialize, Serialize};

use crate::config::{in_range, Invalid};

use columns::{write_row_exact, ROW_MAX};
use format::Cursor;

/// Decimals of `t_s`.
pub const T_DECIMALS: u32 = 6;
/// Decimals of the displacement columns (`r_mm`, `ym_mm`, `y_mm`, `yraw_mm`).
pub const MM_DECIMALS: u32 = 5;
/// Decimals of `v_V`.
pub const V_DECIMALS: u32 = 5;
/// Significant digits of θ̂ (`a1`, `a2`, `b1`, `b2`) and `trace_p`.
pub const EST_SIG_DIGITS: u32 = 6;

/// One logged sample: a row of the log (its columns: [`LOG_COLUMNS`](columns::LOG_COLUMNS)).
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
    /// A record from its eleven numeric cells in [`COLUMNS`](columns::COLUMNS) order, and the flags: the
    /// reader's straight-line parser builds rows with this (a test checks it against
    /// [`LOG_COLUMNS`](columns::LOG_COLUMNS)).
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
/// The writer's hot path: [`LOG_COLUMNS`](columns::LOG_COLUMNS) spelled out, straight-line, with no dispatch per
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

/// Where runs keep their logs (`[logging]`). The log writer at the edge consumes it; the type
/// is here, with the record, because the profile that holds it is the core's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LoggingConfig {
    /// Log every run unless `--no-log` (a path given with `--log` is always written).
    pub enabled: bool,
    /// Directory of the default log files, relative to the working directory.
    pub dir: String,
    /// How the default log files (and a sweep's `--log-dir` logs, `compare`'s logs) are
    /// written: `"none"`, plain `.csv`; `"zstd"`, a zstd-compressed `.csv.zst`; or `"auto"`
    /// (the default), compressed where it costs nothing measurable (see [`Compression::Auto`]).
    /// A `--log FILE` is compressed when its name ends in `.zst`, whatever this says.
    pub compression: Compression,
    /// zstd level of `.csv.zst` logs, `1 … 19` (higher: smaller and slower; see the README's
    /// log section for the measured trade-off). Unitless.
    pub zstd_level: i32,
}

/// Compression of a log file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Compression {
    /// Plain text, `.csv`.
    None,
    /// A zstd stream, `.csv.zst`.
    Zstd,
    /// zstd where the writer has time to spare: a paced run (real time, a finite `--speed`, a
    /// serial plant) and `compare`'s logs; plain text at `--speed max` (`--batch`, sweeps),
    /// where compressing would be most of the run's CPU. A 1-h batch-one log: 344 MB plain,
    /// 84 MB compressed, for ≈ 2 s more CPU on the writer's thread (1.3 s → 3.3 s user, the
    /// loop's thread unchanged): 0.06 % of a core over a real-time hour.
    Auto,
}

/// Default of `logging.zstd_level`: the fastest level whose file is at most a quarter of the
/// text (a 4-h batch-one log: 23.7 % at level 1, 24.8 % at 3, at more CPU time; the README's
/// log section has the figures).
pub const DEFAULT_ZSTD_LEVEL: i32 = 1;

/// The levels `logging.zstd_level` accepts: zstd's own range without its "ultra" levels
/// (20–22, which need windows of up to 128 MiB to decode; the reader allows 8 MiB).
pub const ZSTD_LEVELS: (i32, i32) = (1, 19);

impl Default for LoggingConfig {
    fn default() -> Self {
        LoggingConfig {
            enabled: true,
            dir: "logs".into(),
            compression: Compression::Auto,
            zstd_level: DEFAULT_ZSTD_LEVEL,
        }
    }
}

impl LoggingConfig {
    /// `zstd_level` within [`ZSTD_LEVELS`].
    pub fn validate(&self) -> Result<(), Invalid> {
        let (lo, hi) = ZSTD_LEVELS;
        in_range(
            "zstd_level",
            f64::from(self.zstd_level),
            f64::from(lo),
            f64::from(hi),
            "",
        )
    }

    /// Whether default logs are compressed, where `"auto"` compresses when `auto_compresses`
    /// (the run is paced, or the command compresses its logs, as `compare` does).
    pub fn compresses(&self, auto_compresses: bool) -> bool {
        match self.compression {
            Compression::None => false,
            Compression::Zstd => true,
            Compression::Auto => auto_compresses,
        }
    }

    /// The file name extension of default logs: `csv` or `csv.zst` (see [`Self::compresses`]).
    pub fn extension(&self, auto_compresses: bool) -> &'static str {
        if self.compresses(auto_compresses) {
            "csv.zst"
        } else {
            "csv"
        }
    }
}
