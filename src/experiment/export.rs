//! A log as a file other tools open directly: CSV with the column row on line 1 (metadata in
//! a sidecar JSON) for spreadsheets and PlotJuggler, or Parquet with typed columns (metadata
//! in the file's key-value metadata) for pandas, polars and DuckDB; thinned and cut to a time
//! range on the way.
//!
//! The rows are the log's, as the reader reads them (the same values, bit for bit); a thinned
//! export picks rows, it does not average them (a flag set on a row left out is not carried).
//! The log is read to its end even when the range ends earlier: the metadata carries the
//! footer (stop reason, summary). Output goes through the output layer ([`crate::output`]): to
//! a temporary file beside the target, renamed into place when complete, so a failed or
//! interrupted export leaves the older file (or none) and no partial one; every write error
//! names the file. A stop request (a signal) is looked at every [`POLL_ROWS`] rows read: the
//! export then ends with [`Interrupted`].

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{bail, Result};
use parquet::basic::{Compression as PqCompression, Encoding, ZstdLevel};
use parquet::data_type::{DoubleType, Int32Type};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::{WriterProperties, WriterVersion};
use parquet::file::writer::SerializedFileWriter;
use parquet::schema::types::{ColumnPath, Type};
use serde_json::{json, Value};

use crate::experiment::log::{
    is_zstd_name, log_stem, LogReader, Record, COLUMNS, DEFAULT_ZSTD_LEVEL, LOG_COLUMNS, T_DECIMALS,
};
use crate::experiment::stop::{StopFlag, StopRequest};
use crate::output::{Contents, WholeFile};

/// Key of the Parquet key-value entry that holds the metadata document.
pub const PARQUET_META_KEY: &str = "ppybench";

/// zstd level of the Parquet pages: on a 10-min batch-one log, 1 / 3 / 9 gave 26 / 23 / 21 %
/// of the CSV's size, 3 at the CPU time of 1.
const PARQUET_ZSTD_LEVEL: i32 = 3;

/// Rows per Parquet row group: 256 Ki rows, ~25 MB of columns held while a group is built.
const ROW_GROUP: usize = 1 << 18;

/// Rows read between two looks at the stop flag: ~10 ms of an export (1.5 M rows/s read from a
/// compressed log), so a signal ends it at once; the look is one atomic load.
pub const POLL_ROWS: u64 = 1 << 14;

/// An export stopped by a request (SIGINT, SIGTERM, SIGQUIT) before it was complete: its
/// temporary is gone and the target is as it was.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Interrupted(pub StopRequest);

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "export {} before its end", self.0.reason())
    }
}

impl std::error::Error for Interrupted {}

/// Counts rows read and says when a stop was requested (every [`POLL_ROWS`] rows).
struct Poll<'a> {
    stop: &'a StopFlag,
    countdown: u64,
}

impl Poll<'_> {
    fn new(stop: &StopFlag) -> Poll<'_> {
        Poll {
            stop,
            countdown: POLL_ROWS,
        }
    }

    #[inline]
    fn row(&mut self) -> Result<()> {
        self.countdown -= 1;
        if self.countdown == 0 {
            self.countdown = POLL_ROWS;
            if let Some(why) = self.stop.requested() {
                return Err(Interrupted(why).into());
            }
        }
        Ok(())
    }
}

/// Output format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Target {
    /// CSV: the column row on line 1, the rows as in the log, metadata in NAME.meta.json.
    Csv,
    /// Parquet: typed columns (f64, flags u32), zstd pages, metadata under key "ppybench".
    Parquet,
}

/// Which rows of the log are kept, in order: those in `[start_s, end_s)` of plant time, then
/// thinned.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Selection {
    pub start_s: Option<f64>,
    pub end_s: Option<f64>,
    pub thin: Thin,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Thin {
    /// Every row in the range.
    All,
    /// Every N-th row of the range, its first row first.
    Decimate(u64),
    /// The first row at or after each multiple of this many seconds from the range's start
    /// (its first row when no start is given): an even spacing in time, whatever the rows
    /// missing or dropped.
    Every(f64),
}

/// The state of a pass over the rows.
struct Picker {
    sel: Selection,
    in_range: u64,
    /// `Every`: the origin of the time grid and the next time to keep a row at.
    origin: Option<f64>,
    next_t: f64,
    /// The first and last time read (for a range that holds no row: what the log holds).
    first_t: Option<f64>,
    last_t: f64,
}

impl Picker {
    fn new(sel: Selection) -> Picker {
        Picker {
            sel,
            in_range: 0,
            origin: sel.start_s,
            next_t: f64::NEG_INFINITY,
            first_t: None,
            last_t: f64::NAN,
        }
    }

    /// A warning when `--start` / `--end` held none of the log's rows (the files then hold
    /// the columns only, which is easy to take for a failed export).
    fn empty_range(&self) -> Option<String> {
        let first = self.first_t?;
        if self.in_range > 0 || (self.sel.start_s.is_none() && self.sel.end_s.is_none()) {
            return None;
        }
        let bound = |name: &str, t: Option<f64>| {
            t.map(|t| format!(" {name} {} s", crate::config::short(t)))
                .unwrap_or_default()
        };
        Some(format!(
            "no row is in the range{}{}: the log's rows are from {first} s to {} s; the export \
             holds the columns only",
            bound("--start", self.sel.start_s),
            bound("--end", self.sel.end_s),
            self.last_t
        ))
    }

    fn keep(&mut self, r: &Record) -> bool {
        let t = r.t_s;
        self.first_t.get_or_insert(t);
        self.last_t = t;
        // A NaN time is in no range.
        let before = self.sel.start_s.is_some_and(|s| t < s || t.is_nan());
        let after = self.sel.end_s.is_some_and(|e| t >= e || t.is_nan());
        if before || after {
            return false;
        }
        let i = self.in_range;
        self.in_range += 1;
        match self.sel.thin {
            Thin::All => true,
            Thin::Decimate(n) => i.is_multiple_of(n),
            Thin::Every(dt) => {
                // Times are decimals to 1 µs: a row within half of that of a grid point is
                // on it (5.01 read from the log is not quite 5.0 + 0.01).
                let eps = 0.5 * 10f64.powi(-(T_DECIMALS as i32));
                if !t.is_finite() || t + eps < self.next_t {
                    return false;
                }
                let origin = *self.origin.get_or_insert(t);
                // The grid point after t, from the origin (no drift over millions of steps).
                self.next_t = origin + dt * (((t - origin + eps) / dt).floor() + 1.0);
                true
            }
        }
    }
}

/// What an export wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct Exported {
    /// The data file, and the sidecar JSON (CSV only).
    pub files: Vec<PathBuf>,
    pub rows_written: u64,
    pub rows_read: u64,
    pub warnings: Vec<String>,
}

/// The sidecar JSON of a CSV export: `run.csv` (or `run.csv.zst`) → `run.meta.json`.
pub fn sidecar_path(out: &Path) -> PathBuf {
    out.with_file_name(format!("{}.meta.json", log_stem(out)))
}

/// The default output beside the log: `logs/x.csv.zst` → `logs/x.parquet` or `logs/x.export.csv`.
pub fn default_out(log: &Path, to: Target) -> PathBuf {
    let name = log_stem(log);
    log.with_file_name(match to {
        Target::Csv => format!("{name}.export.csv"),
        Target::Parquet => format!("{name}.parquet"),
    })
}

/// Export `log` to `out` (and its sidecar), replacing older files only with `replace` (the
/// caller has checked the targets against the rules of `--force`); stops with [`Interrupted`]
/// once `stop` is raised.
pub fn export(
    log: &Path,
    out: &Path,
    to: Target,
    sel: Selection,
    lenient: bool,
    replace: bool,
    stop: &StopFlag,
) -> Result<Exported> {
    // A file that is not a log (or not a file) is bad input (exit 2), as for replay.
    let mut reader = LogReader::open(log, lenient).map_err(crate::outcome::as_bad_input)?;
    let mut picker = Picker::new(sel);
    let mut poll = Poll::new(stop);
    let mut data = WholeFile::create("--out", out, replace)?;
    let rows_written = match to {
        Target::Csv => write_csv(&mut reader, &mut picker, &mut poll, &mut data)?,
        Target::Parquet => write_parquet(&mut reader, &mut picker, &mut poll, &mut data, log, sel)
            .map_err(unwrap_external)?,
    };
    let mut files = vec![out.to_path_buf()];
    // The sidecar is written whole before either file is moved into place.
    let sidecar = match to {
        Target::Csv => {
            let side = sidecar_path(out);
            let meta = metadata(&reader, log, sel, rows_written);
            let mut f = WholeFile::create("the metadata sidecar", &side, replace)?;
            f.writer()
                .write_all((serde_json::to_string_pretty(&meta)? + "\n").as_bytes())?;
            files.push(side);
            Some(f)
        }
        Target::Parquet => None,
    };
    data.commit()?;
    if let Some(f) = sidecar {
        f.commit()?;
    }
    let mut warnings = reader.warnings().to_vec();
    warnings.extend(picker.empty_range());
    Ok(Exported {
        files,
        rows_written,
        rows_read: reader.rows_read(),
        warnings,
    })
}

/// The CSV: the column row, then the kept rows exactly as a log writes them; a `.zst` name
/// gets a zstd stream.
fn write_csv(
    reader: &mut LogReader,
    picker: &mut Picker,
    poll: &mut Poll,
    file: &mut WholeFile,
) -> Result<u64> {
    let zstd = is_zstd_name(file.dest());
    let w = file.writer();
    let mut out = if zstd {
        CsvOut::Zstd(zstd::stream::write::Encoder::new(w, DEFAULT_ZSTD_LEVEL)?)
    } else {
        CsvOut::Plain(w)
    };
    let mut buf = Vec::with_capacity(1 << 20);
    buf.extend_from_slice(COLUMNS.as_bytes());
    buf.push(b'\n');
    let mut n = 0u64;
    while let Some(rec) = reader.next_record()? {
        poll.row()?;
        if picker.keep(&rec) {
            rec.write_row(&mut buf);
            n += 1;
            if buf.len() >= 1 << 20 {
                out.write_all(&buf)?;
                buf.clear();
            }
        }
    }
    out.write_all(&buf)?;
    out.finish()?;
    Ok(n)
}

/// Where the CSV goes: straight into the whole file (its writer buffers), or through zstd.
enum CsvOut<'a> {
    Plain(&'a mut Contents),
    Zstd(zstd::stream::write::Encoder<'static, &'a mut Contents>),
}

impl CsvOut<'_> {
    fn write_all(&mut self, data: &[u8]) -> std::io::Result<()> {
        match self {
            CsvOut::Plain(w) => w.write_all(data),
            CsvOut::Zstd(w) => w.write_all(data),
        }
    }

    /// Everything handed on (the zstd frame ended); the whole file flushes it at its commit.
    fn finish(self) -> std::io::Result<()> {
        match self {
            CsvOut::Plain(_) => Ok(()),
            CsvOut::Zstd(w) => w.finish().map(|_| ()),
        }
    }
}

/// The Parquet schema: one required column per log column, f64 but the flags (u32).
fn schema() -> Result<Type> {
    let mut fields = Vec::new();
    for col in LOG_COLUMNS.iter() {
        let t = if col.name == "flags" {
            Type::primitive_type_builder(col.name, parquet::basic::Type::INT32).with_logical_type(
                Some(parquet::basic::LogicalType::Integer(
                    parquet::basic::IntType {
                        bit_width: 32,
                        is_signed: false,
                    },
                )),
            )
        } else {
            Type::primitive_type_builder(col.name, parquet::basic::Type::DOUBLE)
        };
        let t = t
            .with_repetition(parquet::basic::Repetition::REQUIRED)
            .build()?;
        fields.push(Arc::new(t));
    }
    Ok(Type::group_type_builder("ppybench_log")
        .with_fields(fields)
        .build()?)
}

/// Our own write error as parquet hands it back, `External: E` with E again as its source
/// ("External: --out: cannot write x.parquet: File too large: --out: cannot write …"): E alone.
fn unwrap_external(e: anyhow::Error) -> anyhow::Error {
    match e.downcast::<parquet::errors::ParquetError>() {
        Ok(parquet::errors::ParquetError::External(inner)) => anyhow::anyhow!("{inner}"),
        Ok(other) => other.into(),
        Err(e) => e,
    }
}

fn write_parquet(
    reader: &mut LogReader,
    picker: &mut Picker,
    poll: &mut Poll,
    file: &mut WholeFile,
    log: &Path,
    sel: Selection,
) -> Result<u64> {
    let mut props = WriterProperties::builder()
        .set_writer_version(WriterVersion::PARQUET_2_0)
        .set_created_by(format!("ppybench {}", env!("CARGO_PKG_VERSION")))
        .set_compression(PqCompression::ZSTD(ZstdLevel::try_new(PARQUET_ZSTD_LEVEL)?))
        // Plain doubles: on a batch-one log they compress to 0.65-0.7 of byte-stream-split
        // ones (the values are decimals, whose low bytes repeat within a value, not across
        // values); dictionaries of millions of distinct values only cost time.
        .set_dictionary_enabled(false)
        .set_encoding(Encoding::PLAIN)
        .set_max_row_group_row_count(Some(ROW_GROUP));
    // The flags are nearly always 0: a dictionary (RLE) column.
    props = props
        .set_column_dictionary_enabled(ColumnPath::from("flags"), true)
        .set_column_encoding(ColumnPath::from("flags"), Encoding::PLAIN);
    // The writer buffers (its TrackedWrite is a BufWriter).
    let mut writer =
        SerializedFileWriter::new(file.writer(), Arc::new(schema()?), Arc::new(props.build()))?;
    let mut cols: Vec<Vec<f64>> = vec![Vec::with_capacity(ROW_GROUP); LOG_COLUMNS.len() - 1];
    let mut flags: Vec<i32> = Vec::with_capacity(ROW_GROUP);
    let flags_at = flags_column();
    let mut n = 0u64;
    while let Some(rec) = reader.next_record()? {
        poll.row()?;
        if !picker.keep(&rec) {
            continue;
        }
        let mut j = 0;
        for (k, c) in LOG_COLUMNS.iter().enumerate() {
            if k == flags_at {
                // The bits as a u32 in an INT32 column (the logical type says unsigned).
                flags.push(rec.flags as i32);
            } else {
                cols[j].push((c.get)(&rec));
                j += 1;
            }
        }
        n += 1;
        if flags.len() == ROW_GROUP {
            write_group(&mut writer, &mut cols, &mut flags)?;
        }
    }
    write_group(&mut writer, &mut cols, &mut flags)?;
    let meta = metadata(reader, log, sel, n);
    writer.append_key_value_metadata(KeyValue::new(
        PARQUET_META_KEY.to_string(),
        serde_json::to_string(&meta)?,
    ));
    // Everything handed to the whole file, which syncs it at its commit.
    writer.into_inner()?;
    Ok(n)
}

/// Where the flags are in [`LOG_COLUMNS`] (the one integer column).
fn flags_column() -> usize {
    LOG_COLUMNS
        .iter()
        .position(|c| c.name == "flags")
        .unwrap_or(LOG_COLUMNS.len() - 1)
}

/// One row group from the buffered columns (nothing when they are empty), then clear them.
fn write_group<W: Write + Send>(
    writer: &mut SerializedFileWriter<W>,
    cols: &mut [Vec<f64>],
    flags: &mut Vec<i32>,
) -> Result<()> {
    if flags.is_empty() {
        return Ok(());
    }
    let flags_at = flags_column();
    let mut group = writer.next_row_group()?;
    let mut k = 0;
    while let Some(mut col) = group.next_column()? {
        if k == flags_at {
            col.typed::<Int32Type>().write_batch(flags, None, None)?;
        } else {
            let data = &cols[if k < flags_at { k } else { k - 1 }];
            col.typed::<DoubleType>().write_batch(data, None, None)?;
        }
        col.close()?;
        k += 1;
    }
    group.close()?;
    cols.iter_mut().for_each(Vec::clear);
    flags.clear();
    Ok(())
}

/// The metadata document: the log's header and footer (the summary as JSON), the columns
/// with their units, and what was exported.
fn metadata(reader: &LogReader, log: &Path, sel: Selection, rows: u64) -> Value {
    let h = reader.header();
    let extra: serde_json::Map<String, Value> = h
        .extra
        .iter()
        .map(|(k, v)| (k.clone(), Value::String(v.clone())))
        .collect();
    let footer = reader.footer().map(|f| {
        let mut extra = serde_json::Map::new();
        let mut summary = Value::Null;
        for (k, v) in &f.extra {
            if k == "summary_json" {
                summary = serde_json::from_str(v).unwrap_or_else(|_| Value::String(v.clone()));
            } else {
                extra.insert(k.clone(), Value::String(v.clone()));
            }
        }
        json!({
            "ended_utc": f.ended_utc.to_rfc3339_opts(chrono::SecondsFormat::Micros, true),
            "samples": f.samples,
            "saturated_samples": f.saturated_samples,
            "dropped_samples": f.dropped_samples,
            "stop_reason": f.stop_reason.to_string(),
            "summary": summary,
            "extra": extra,
        })
    });
    let columns: Vec<Value> = LOG_COLUMNS
        .iter()
        .map(|c| {
            json!({
                "name": c.name,
                "unit": c.unit,
                "description": c.description,
                "type": if c.name == "flags" { "uint32" } else { "float64" },
            })
        })
        .collect();
    let (thin, n, every) = match sel.thin {
        Thin::All => ("all", None, None),
        Thin::Decimate(n) => ("decimate", Some(n), None),
        Thin::Every(s) => ("every", None, Some(s)),
    };
    json!({
        "format": "ppybench log export 1",
        "source": log.display().to_string(),
        "header": {
            "version": h.version,
            "started_utc": h.started_utc.to_rfc3339_opts(chrono::SecondsFormat::Micros, true),
            "profile": h.profile_name,
            "plant": h.plant,
            "controller": h.controller,
            "seed": h.seed,
            "sample_rate_hz": h.sample_rate_hz,
            "extra": extra,
            "profile_toml": h.profile_toml,
        },
        "footer": footer,
        "columns": columns,
        "export": {
            "start_s": sel.start_s,
            "end_s": sel.end_s,
            "thin": thin,
            "decimate": n,
            "every_s": every,
            "rows": rows,
            "rows_in_log": reader.rows_read(),
        },
        "warnings": reader.warnings(),
    })
}

/// A start or end time: `0`, or a duration (`90s`, `1.5h`).
pub fn parse_time(text: &str) -> Result<f64> {
    if text.trim().parse::<f64>() == Ok(0.0) {
        return Ok(0.0);
    }
    crate::units::parse_duration(text)
}

/// Refuse a selection that keeps nothing by construction.
pub fn check_selection(sel: &Selection) -> Result<()> {
    if let (Some(s), Some(e)) = (sel.start_s, sel.end_s) {
        if s >= e {
            bail!("--start {s} s is not before --end {e} s: the range is empty");
        }
    }
    match sel.thin {
        Thin::Decimate(0) => bail!("--decimate 0: give N >= 1 (1 keeps every row)"),
        Thin::Every(s) if !(s.is_finite() && s > 0.0) => {
            bail!("--every must be > 0 (got {})", crate::config::short(s))
        }
        // Below the times' own resolution the grid's arithmetic runs out of digits: 1e-310 s
        // kept 19 rows of 60,000 (an audit).
        Thin::Every(s) if s < 10f64.powi(-(T_DECIMALS as i32)) => bail!(
            "--every {} s is finer than the 1 µs a log's times are written to: give at least \
             0.001ms (a spacing under the log's sample period keeps every row)",
            crate::config::short(s)
        ),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(t: f64) -> Record {
        Record {
            t_s: t,
            ..Record::default()
        }
    }

    fn kept(sel: Selection, times: &[f64]) -> Vec<f64> {
        let mut p = Picker::new(sel);
        times.iter().copied().filter(|&t| p.keep(&rec(t))).collect()
    }

    #[test]
    fn selection_cuts_and_thins() {
        let times: Vec<f64> = (0..100).map(|i| i as f64 * 0.1).collect();
        let all = Selection {
            start_s: None,
            end_s: None,
            thin: Thin::All,
        };
        assert_eq!(kept(all, &times).len(), 100);
        let range = Selection {
            start_s: Some(1.0),
            end_s: Some(2.0),
            ..all
        };
        let k = kept(range, &times);
        assert_eq!(k.first().copied(), Some(1.0));
        assert_eq!(k.len(), 10, "{k:?}");
        let dec = Selection {
            thin: Thin::Decimate(3),
            ..range
        };
        assert_eq!(kept(dec, &times), vec![1.0, 1.3, 1.6, 1.9000000000000001]);
        // Every 0.25 s from t = 0, with rows 0.3..0.5 missing: 0, 0.6 (first at or after
        // 0.5), then 0.75 → 0.8, 1.0.
        let gappy = [0.0, 0.1, 0.2, 0.6, 0.7, 0.8, 0.9, 1.0];
        let every = Selection {
            thin: Thin::Every(0.25),
            ..all
        };
        assert_eq!(kept(every, &gappy), vec![0.0, 0.6, 0.8, 1.0]);
    }

    #[test]
    fn names_beside_the_log() {
        let log = Path::new("logs/run.csv.zst");
        assert_eq!(
            default_out(log, Target::Parquet),
            Path::new("logs/run.parquet")
        );
        assert_eq!(
            default_out(log, Target::Csv),
            Path::new("logs/run.export.csv")
        );
        assert_eq!(
            sidecar_path(Path::new("o/x.csv")),
            Path::new("o/x.meta.json")
        );
        assert_eq!(
            sidecar_path(Path::new("o/x.CSV.zst")),
            Path::new("o/x.meta.json")
        );
        assert_eq!(
            sidecar_path(Path::new("o/data")),
            Path::new("o/data.meta.json")
        );
    }

    #[test]
    fn empty_selections_are_refused() {
        let bad = [
            Selection {
                start_s: Some(2.0),
                end_s: Some(1.0),
                thin: Thin::All,
            },
            Selection {
                start_s: None,
                end_s: None,
                thin: Thin::Decimate(0),
            },
            Selection {
                start_s: None,
                end_s: None,
                thin: Thin::Every(0.0),
            },
            Selection {
                start_s: None,
                end_s: None,
                thin: Thin::Every(1e-310),
            },
            Selection {
                start_s: None,
                end_s: None,
                thin: Thin::Every(0.9e-6),
            },
        ];
        for s in bad {
            assert!(check_selection(&s).is_err(), "{s:?}");
        }
        let micro = Selection {
            start_s: None,
            end_s: None,
            thin: Thin::Every(1e-6),
        };
        assert!(check_selection(&micro).is_ok());
        assert_eq!(parse_time("0").unwrap(), 0.0);
        assert_eq!(parse_time("1.5h").unwrap(), 5400.0);
        assert!(parse_time("-1s").is_err());
    }
}
