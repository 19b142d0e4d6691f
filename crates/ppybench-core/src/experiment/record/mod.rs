//! One logged sample, [`Record`], and its text form: the columns ([`columns::LOG_COLUMNS`]),
//! their precision and the number writer and reader ([`format`](mod@format)). Pure: the runner rounds each
//! record as the log will hold it, so its figures are exactly what a replay reads back; the
//! log's files, threads and header/footer are at the edge (`ppybench::experiment::log`).

pub mod columns;
pub mod format;
#[cfg(target_arch = "x86_64")]
pub mod lanes;

use serde::{Deserialize, Serialize};

use crate::config::{in_range, Invalid};

use columns::{
    write_row_exact, CellValue, Width, FIXED_MM, FIXED_T, FIXED_V, INTEGER, N_COLUMNS, ROW_MAX,
    SIG_EST,
};
use format::Cursor;

/// Decimals of `t_s`.
pub const T_DECIMALS: u32 = 6;
/// Decimals of the displacement columns (`r_mm`, `ym_mm`, `y_mm`, `yraw_mm`).
pub const MM_DECIMALS: u32 = 5;
/// Decimals of `v_V`.
pub const V_DECIMALS: u32 = 5;
/// Significant digits of θ̂ (`a1`, `a2`, `b1`, `b2`) and `trace_p`.
pub const EST_SIG_DIGITS: u32 = 6;

/// The log's columns, declared once: each field of [`Record`] with the column or columns that
/// hold it — name, unit, number format, `required` or `optional` (a log without an optional
/// column reads it as NaN), what it holds. The macro hands the list to the macro named by its
/// argument, which makes something of it: here [`Record`], `from_cells` / `to_cells` and the
/// row writer [`put_row`]; in [`columns`] the table [`LOG_COLUMNS`](columns::LOG_COLUMNS) and
/// [`N_COLUMNS`](columns::N_COLUMNS); at the edge the session's wire record. A field holding
/// several numbers (an array) gives each column its index; `as "key"` is a field's key on the
/// wire where it differs from its name (kept, so screens of other versions still read it).
///
/// A new column is an entry here, the value the runner puts in it, and the docs that list the
/// columns. The fast paths need the one integer column (the flags) to stay last.
#[macro_export]
macro_rules! log_record_fields {
    ($then:ident) => {
        $then! {
            /// Plant time, s.
            t_s: f64 {
                t_s ("s", FIXED_T, required) "plant time (1 µs resolution)";
            }
            /// Reference r(t), mm.
            r_mm: f64 {
                r_mm ("mm", FIXED_MM, required) "reference r(t)";
            }
            /// Desired output y_m = G_m r, mm.
            ym_mm: f64 {
                ym_mm ("mm", FIXED_MM, required) "desired output y_m = G_m r";
            }
            /// Filtered output the controller saw, mm (NaN for a missing sample).
            y_mm: f64 {
                y_mm ("mm", FIXED_MM, required)
                    "filtered output the controller saw (NaN for a missing sample)";
            }
            /// Sensor reading before the output filter, mm.
            yraw_mm: f64 {
                yraw_mm ("mm", FIXED_MM, optional) "sensor reading before the output filter";
            }
            /// Voltage applied over the next step (after every limit), V.
            v_V as "v_v": f64 {
                v_V ("V", FIXED_V, required)
                    "voltage applied over the next step, after every limit";
            }
            /// θ̂ = (â1, â2, b̂1, b̂2); NaN for controllers without an estimate.
            theta: [f64; 4] {
                a1[0] ("1/s", SIG_EST, required)
                    "estimate â1 of model (24) (NaN without an estimator)";
                a2[1] ("1/s^2", SIG_EST, required)
                    "estimate â2 of model (24) (NaN without an estimator)";
                b1[2] ("mm/(V s)", SIG_EST, required)
                    "estimate b̂1 of model (24) (NaN without an estimator)";
                b2[3] ("mm/(V s^2)", SIG_EST, required)
                    "estimate b̂2 of model (24) (NaN without an estimator)";
            }
            /// trace(P) of the estimator.
            trace_p: f64 {
                trace_p ("", SIG_EST, optional) "trace(P) of the estimator (NaN without one)";
            }
            /// Bits of [`crate::plant::flags`].
            flags: u32 {
                flags ("", INTEGER, required) "bits of crate::plant::flags";
            }
        }
    };
}

/// [`Record`], its cells and its row writer from [`log_record_fields`].
macro_rules! define_record {
    ($(
        $(#[$doc:meta])*
        $field:ident $(as $wire:literal)?: $ty:ty {
            $( $col:ident $([$i:literal])? ($unit:literal, $format:expr, $req:ident) $desc:literal; )+
        }
    )+) => {
        /// One logged sample: a row of the log (its columns:
        /// [`LOG_COLUMNS`](columns::LOG_COLUMNS)).
        #[allow(non_snake_case)]
        #[derive(Debug, Clone, Copy, PartialEq, Default)]
        pub struct Record {
            $( $(#[$doc])* pub $field: $ty, )+
        }

        // Each field has a column per number it holds.
        $(
            const _: () = assert!(
                <$ty as Width>::WIDTH == [$(stringify!($col)),+].len(),
                concat!("field ", stringify!($field), ": one column per number it holds")
            );
        )+

        impl Record {
            /// A record from one value per column, in [`COLUMNS`](columns::COLUMNS) order (the
            /// flags as an exact `f64`): straight-line, no dispatch per cell (the reader's hot
            /// path builds rows with it).
            #[allow(non_snake_case)]
            #[inline(always)]
            pub fn from_cells(cells: &[f64; N_COLUMNS]) -> Record {
                let [$($($col),+),+] = *cells;
                let mut rec = Record::default();
                $($( CellValue::set(&mut rec.$field $([$i])?, $col); )+)+
                rec
            }

            /// One value per column, in [`COLUMNS`](columns::COLUMNS) order (the flags as an
            /// exact `f64`).
            #[inline]
            pub fn to_cells(&self) -> [f64; N_COLUMNS] {
                [$($( CellValue::get(self.$field $([$i])?) ),+),+]
            }
        }

        /// [`put_row`] on every CPU: the columns straight-line, each with its format as a
        /// constant, no dispatch per cell. A test checks it against the table's writer byte for
        /// byte.
        #[inline]
        pub fn put_row_scalar(buf: &mut [u8], pos: usize, rec: &Record) -> Option<usize> {
            let mut c = Cursor { buf, pos, ok: true };
            $($(
                CellValue::put(rec.$field $([$i])?, &mut c, $format);
                c.byte(b',');
            )+)+
            // The last separator is the line's end.
            c.pos -= 1;
            c.byte(b'\n');
            c.ok.then_some(c.pos)
        }
    };
}

log_record_fields!(define_record);

/// Format `rec` as one CSV row (with its newline) at `buf[pos..]`, which must have
/// [`ROW_MAX`] bytes of room (bytes past the row may be overwritten). Returns the end of the
/// row, or None when a value needs the exact form ([`Record::write_row`] handles that).
///
/// The writer's hot path: [`put_row_scalar`]'s text, with the numbers in AVX2 lanes where the
/// CPU has them ([`lanes`]; the same bytes, a test checks).
#[inline]
pub fn put_row(buf: &mut [u8], pos: usize, rec: &Record) -> Option<usize> {
    #[cfg(target_arch = "x86_64")]
    if let Some(end) = lanes::put_row(buf, pos, rec) {
        return Some(end);
    }
    put_row_scalar(buf, pos, rec)
}

impl Record {
    /// Append this record as one CSV row (with its newline) to `out`.
    pub fn write_row(&self, out: &mut Vec<u8>) {
        let mut buf = [0u8; ROW_MAX];
        match put_row(&mut buf, 0, self) {
            Some(n) => out.extend_from_slice(&buf[..n]),
            None => write_row_exact(self, out),
        }
    }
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
    /// zstd level of `.csv.zst` logs, `1 … 19` (higher: smaller and slower; see
    /// docs/logs.md for the measured trade-off). Unitless.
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
/// text (a 4-h batch-one log: 23.7 % at level 1, 24.8 % at 3, at more CPU time; docs/logs.md
/// has the figures).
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
