//! The CSV log: round trip, header and footer, the pandas-readable shape, crashes (SIGKILL,
//! a cut-off last line), bad files, and metrics that replay bit for bit.

use crate::common;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use chrono::{DateTime, TimeZone, Utc};
use ppybench::experiment::log::{
    default_log_path, Backpressure, LogFooter, LogHeader, LogReader, LogWriter, NumWriter, Record,
    COLUMNS, LOG_COLUMNS,
};
use ppybench::experiment::metrics::Metrics;
use ppybench::experiment::stop::StopReason;
use ppybench::experiment::Profile;
use ppybench::plant::flags;

/// A fresh directory for one test, removed when dropped.
struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> TempDir {
        let dir = std::env::temp_dir().join(format!(
            "ppybench-test-{}-{name}-{}",
            std::process::id(),
            Utc::now().timestamp_nanos_opt().unwrap_or(0)
        ));
        std::fs::create_dir_all(&dir).unwrap();
        TempDir(dir)
    }
    fn path(&self, file: &str) -> PathBuf {
        self.0.join(file)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn micros(t: i64) -> DateTime<Utc> {
    Utc.timestamp_micros(t).unwrap()
}

fn header() -> LogHeader {
    let profile = Profile::load("batch-one").unwrap();
    LogHeader {
        version: env!("CARGO_PKG_VERSION").into(),
        profile_name: profile.name.clone(),
        profile_toml: profile.resolved_toml(),
        plant: "sim: full model, 17 branches, drying exponential".into(),
        controller: "adaptive: beta=0.05, lambda=(4, 4)".into(),
        seed: 42,
        sample_rate_hz: 1000.0,
        started_utc: micros(1_736_000_000_123_456),
        extra: vec![
            ("git".into(), "abc123".into()),
            ("note".into(), "a: value with a colon".into()),
        ],
    }
}

fn footer(samples: u64) -> LogFooter {
    LogFooter {
        ended_utc: micros(1_736_014_400_654_321),
        samples,
        saturated_samples: 3,
        dropped_samples: 1,
        stop_reason: "done".into(),
        extra: vec![("summary_json".into(), real_summary_json().into())],
    }
}

/// The summary of a real short run, as its footer holds it: the reader checks that a footer's
/// summary reads (and warns of one that does not).
fn real_summary_json() -> &'static str {
    include_str!("../corpus/logs/u9-nan-summary.csv")
        .lines()
        .find_map(|l| l.strip_prefix("# summary_json: "))
        .expect("the corpus log has a summary")
}

/// A sample of the kind a run produces at step k.
// Every field given: the default only fills a column added later.
#[allow(clippy::needless_update)]
fn record(k: u64) -> Record {
    let t = k as f64 * 1e-3;
    let ym = 0.5 * (std::f64::consts::PI * t).sin() + 0.5 * (0.2 * std::f64::consts::PI * t).sin();
    let missing = k % 1000 == 999;
    Record {
        t_s: t,
        r_mm: ym * 1.01,
        ym_mm: ym,
        y_mm: if missing { f64::NAN } else { ym * 1.07 + 1e-4 },
        yraw_mm: ym * 1.07,
        v_V: (t * 0.7).sin() * 1.55,
        theta: [4.0 + t * 1e-3, 2.123456789, 0.001 + t * 1e-9, 9876.54321],
        trace_p: 1e4 / (1.0 + t),
        flags: if missing { flags::MISSING } else { 0 }
            | if k.is_multiple_of(500) {
                flags::SATURATED
            } else {
                0
            },
        ..Record::default()
    }
}

fn same(a: &Record, b: &Record) -> bool {
    let eq = |x: f64, y: f64| x.to_bits() == y.to_bits() || (x.is_nan() && y.is_nan());
    a.to_cells()
        .into_iter()
        .zip(b.to_cells())
        .all(|(x, y)| eq(x, y))
}

fn write_log(path: &Path, records: &[Record], mode: Backpressure) -> PathBuf {
    let mut w = LogWriter::create(path, &header(), mode).unwrap();
    for r in records {
        w.push(r);
    }
    w.finish(&footer(records.len() as u64)).unwrap()
}

fn read_all(path: &Path, lenient: bool) -> anyhow::Result<(LogReader, Vec<Record>)> {
    let mut r = LogReader::open(path, lenient)?;
    let mut out = Vec::new();
    while let Some(rec) = r.next_record()? {
        out.push(rec);
    }
    Ok((r, out))
}

fn err_text(r: anyhow::Result<impl Sized>) -> String {
    match r {
        Ok(_) => panic!("expected an error"),
        Err(e) => format!("{e:#}"),
    }
}

#[test]
// Every field given: the default only fills a column added later.
#[allow(clippy::needless_update)]
fn records_header_and_footer_round_trip() {
    let dir = TempDir::new("round-trip");
    let mut records: Vec<Record> = (0..20_000).map(record).collect();
    // Awkward values: negative zero, rounding carries, huge, tiny, infinities.
    records.push(Record {
        t_s: 20.0,
        r_mm: -0.0,
        ym_mm: -0.000004,
        y_mm: 0.999999999,
        yraw_mm: -9.999996,
        v_V: 1e300,
        theta: [f64::INFINITY, -3.5e-9, 999999.7, 0.0],
        trace_p: f64::NAN,
        flags: u32::MAX,
        ..Record::default()
    });
    let path = write_log(&dir.path("log.csv"), &records, Backpressure::Block);
    let (reader, back) = read_all(&path, false).unwrap();

    assert_eq!(reader.header(), &header());
    let profile = Profile::from_toml(&reader.header().profile_toml, "log").unwrap();
    assert_eq!(profile, Profile::load("batch-one").unwrap());
    assert_eq!(reader.columns().join(","), COLUMNS);
    assert_eq!(back.len(), records.len());
    for (i, (a, b)) in records.iter().zip(&back).enumerate() {
        assert!(same(&a.rounded(), b), "row {i}: wrote {a:?}, read {b:?}");
    }
    // The documented precision.
    let r = &back[1234];
    let w = &records[1234];
    assert!((r.ym_mm - w.ym_mm).abs() <= 5e-6 && (r.v_V - w.v_V).abs() <= 5e-6);
    assert!(((r.theta[1] - w.theta[1]) / w.theta[1]).abs() <= 5e-6);
    assert_eq!(reader.footer(), Some(&footer(records.len() as u64)));
    assert!(reader.warnings().is_empty(), "{:?}", reader.warnings());
    assert_eq!(reader.skipped_rows(), 0);
}

/// The writer thread's rows (the straight-line fast path, and the exact forms for values
/// too large for it) are each column of the table in its format, byte for byte, under the
/// column row the table names.
#[test]
fn the_writer_writes_every_column_as_the_table_says() {
    let dir = TempDir::new("table");
    let mut records: Vec<Record> = (0..20_000).map(record).collect();
    for (k, x) in [
        1e300,
        -2.5e12,
        1e-300,
        f64::NAN,
        f64::NEG_INFINITY,
        -0.0,
        5e-6,
    ]
    .into_iter()
    .enumerate()
    {
        for col in &LOG_COLUMNS[..LOG_COLUMNS.len() - 1] {
            let mut r = record(k as u64 * 7);
            (col.set)(&mut r, x);
            records.push(r);
        }
    }
    let path = write_log(&dir.path("log.csv"), &records, Backpressure::Block);
    let text = std::fs::read_to_string(&path).unwrap();
    let names: Vec<&str> = LOG_COLUMNS.iter().map(|c| c.name).collect();
    assert_eq!(COLUMNS, names.join(","));
    let rows: Vec<&str> = text
        .lines()
        .skip_while(|l| *l != COLUMNS)
        .skip(1)
        .take_while(|l| !l.starts_with('#'))
        .collect();
    assert_eq!(rows.len(), records.len());
    let mut nw = NumWriter::new();
    for (r, row) in records.iter().zip(rows) {
        let mut want = Vec::new();
        for (i, col) in LOG_COLUMNS.iter().enumerate() {
            if i > 0 {
                want.push(b',');
            }
            col.format.write(&mut nw, &mut want, (col.get)(r));
        }
        assert_eq!(row, String::from_utf8(want).unwrap(), "{r:?}");
    }
}

/// What `pandas.read_csv(f, comment='#')` needs: every `#` line is metadata (and no `#` elsewhere,
/// since pandas cuts a line at `#`), no blank lines, one column row, then rows with as many
/// fields, each cell a number pandas parses (`NaN`, `inf`, plain or exponent decimals).
#[test]
fn the_format_is_what_pandas_reads_with_comment_hash() {
    let dir = TempDir::new("pandas");
    let mut records: Vec<Record> = (0..3000).map(record).collect();
    records[10].v_V = f64::NEG_INFINITY;
    records[11].theta[0] = 3.2e-7;
    let path = write_log(&dir.path("log.csv"), &records, Backpressure::Block);
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.ends_with('\n'));
    let is_number = |c: &str| {
        if matches!(c, "NaN" | "inf" | "-inf") {
            return true;
        }
        let body = c.strip_prefix('-').unwrap_or(c);
        let (mant, exp) = body.split_once('e').unwrap_or((body, "0"));
        let (int, frac) = mant.split_once('.').unwrap_or((mant, "0"));
        let exp = exp.strip_prefix('-').unwrap_or(exp);
        [int, frac, exp]
            .iter()
            .all(|p| !p.is_empty() && p.bytes().all(|b| b.is_ascii_digit()))
    };
    let mut column_row = None;
    let mut rows = 0;
    for (i, line) in text.lines().enumerate() {
        assert!(!line.trim().is_empty(), "blank line {}", i + 1);
        if line.starts_with('#') {
            continue;
        }
        assert!(
            !line.contains('#'),
            "line {}: '#' inside data: {line}",
            i + 1
        );
        assert!(
            !line.contains('"') && !line.contains(' '),
            "line {}: {line}",
            i + 1
        );
        match column_row {
            None => column_row = Some(line.to_string()),
            Some(_) => {
                let cells: Vec<&str> = line.split(',').collect();
                assert_eq!(cells.len(), LOG_COLUMNS.len(), "line {}: {line}", i + 1);
                for c in cells {
                    assert!(is_number(c), "line {}: cell '{c}'", i + 1);
                }
                rows += 1;
            }
        }
    }
    assert_eq!(column_row.as_deref(), Some(COLUMNS));
    assert_eq!(rows, records.len());
    // Metadata sits only above the column row and below the last row.
    let first_row = text.find(COLUMNS).unwrap();
    assert!(text[..first_row].lines().all(|l| l.starts_with('#')));
    assert!(text.starts_with(&format!("# ppybench {}\n", env!("CARGO_PKG_VERSION"))));
    assert!(text.contains("\n# started_utc: 2025-01-04T14:13:20.123456Z\n"));
    assert!(text.contains("\n# profile.toml | name = \"batch-one\"\n"));
    assert!(text.contains("\n# stop_reason: done\n# summary_json: {\"profile\""));
}

#[test]
fn a_log_saved_with_crlf_line_ends_reads_the_same() {
    let dir = TempDir::new("crlf");
    let records: Vec<Record> = (0..5000).map(record).collect();
    let path = write_log(&dir.path("log.csv"), &records, Backpressure::Block);
    let crlf = std::fs::read_to_string(&path)
        .unwrap()
        .replace('\n', "\r\n");
    let path = dir.path("crlf.csv");
    std::fs::write(&path, crlf).unwrap();
    let (reader, back) = read_all(&path, false).unwrap();
    assert_eq!(reader.header(), &header());
    assert_eq!(back.len(), records.len());
    assert!(records
        .iter()
        .zip(&back)
        .all(|(a, b)| same(&a.rounded(), b)));
    assert_eq!(reader.footer(), Some(&footer(5000)));
}

#[test]
fn count_mode_keeps_every_row() {
    let dir = TempDir::new("count");
    let records: Vec<Record> = (0..50_000).map(record).collect();
    let mut w = LogWriter::create(&dir.path("log.csv"), &header(), Backpressure::Count).unwrap();
    for r in &records {
        w.push(r);
    }
    assert_eq!(w.rows(), 50_000);
    let path = w.finish(&footer(50_000)).unwrap();
    let (reader, back) = read_all(&path, false).unwrap();
    assert_eq!(back.len(), records.len());
    assert!(records
        .iter()
        .zip(&back)
        .all(|(a, b)| same(&a.rounded(), b)));
    assert!(reader.warnings().is_empty(), "{:?}", reader.warnings());
}

#[test]
fn a_writer_dropped_without_finish_writes_an_aborted_footer() {
    let dir = TempDir::new("aborted");
    let path = dir.path("sub/dir/log.csv");
    let result = std::panic::catch_unwind(|| {
        let mut w = LogWriter::create(&path, &header(), Backpressure::Block).unwrap();
        for k in 0..5000 {
            w.push(&record(k));
        }
        panic!("controller blew up");
    });
    assert!(result.is_err());
    let (reader, back) = read_all(&path, false).unwrap();
    assert_eq!(back.len(), 5000);
    let f = reader.footer().expect("footer");
    assert_eq!(f.stop_reason, StopReason::Aborted);
    assert_eq!(f.samples, 5000);
    assert_eq!(f.saturated_samples, 10);
    assert_eq!(f.dropped_samples, 5);
    assert!(reader.warnings().is_empty(), "{:?}", reader.warnings());
}

#[test]
fn create_errors_name_the_path() {
    let dir = TempDir::new("create");
    std::fs::write(dir.path("a-file"), "x").unwrap();
    let bad = dir.path("a-file").join("log.csv");
    let msg = err_text(LogWriter::create(&bad, &header(), Backpressure::Block));
    assert!(msg.contains("a-file"), "{msg}");
    let mut h = header();
    h.extra.push(("seed".into(), "1".into()));
    let msg = err_text(LogWriter::create(
        &dir.path("x.csv"),
        &h,
        Backpressure::Block,
    ));
    assert!(msg.contains("x.csv") && msg.contains("'seed'"), "{msg}");
}

#[test]
fn default_path_goes_under_the_directory() {
    let dir = TempDir::new("default-path");
    let start = micros(1_736_000_000_123_456);
    let path = default_log_path(&dir.path("logs"), "batch-one", "adaptive", start);
    assert_eq!(
        path,
        dir.path("logs")
            .join("20250104T141320.123Z_batch-one_adaptive.csv")
    );
    let written = write_log(&path, &[record(0)], Backpressure::Block);
    assert_eq!(written, path);
    assert!(path.is_file());
}

// A child process writes a log in real time; the parent SIGKILLs it after ~1.5 s. Every
// complete row must parse, and rows pushed more than a flush period or two before the kill
// must be on disk.

const CHILD_ENV: &str = "PPYBENCH_TEST_LOG_CHILD";

/// Writes rows at ~20 kHz (paced on sleeps), reporting its count on stdout. As the child
/// (CHILD_ENV set) it runs until killed; as a plain test it writes a short log and checks it.
#[test]
fn child_writer_role() {
    let (path, limit, _dir) = match std::env::var_os(CHILD_ENV) {
        Some(p) => (PathBuf::from(p), 60 * 20_000, None),
        None => {
            let dir = TempDir::new("child-role");
            (dir.path("log.csv"), 4_000, Some(dir))
        }
    };
    let mut w = LogWriter::create(&path, &header(), Backpressure::Count).unwrap();
    let start = Instant::now();
    let mut out = std::io::stdout();
    for k in 0..limit {
        w.push(&record(k));
        if k % 20 == 19 {
            // Pace: 20 rows per ms of wall time.
            let due = Duration::from_micros((k + 1) / 20 * 1000);
            if let Some(wait) = due.checked_sub(start.elapsed()) {
                std::thread::sleep(wait);
            }
        }
        if k % 500 == 499 {
            let _ = writeln!(out, "pushed {}", k + 1);
            let _ = out.flush();
        }
    }
    let path = w.finish(&footer(limit)).unwrap();
    let (reader, back) = read_all(&path, false).unwrap();
    assert_eq!(back.len() as u64, limit);
    assert_eq!(reader.footer().map(|f| f.samples), Some(limit));
}

#[test]
fn a_sigkilled_writer_leaves_complete_rows_that_all_parse() {
    let dir = TempDir::new("sigkill");
    let path = dir.path("killed.csv");
    // Let it run ~1.5 s after its first rows.
    let common::Killed {
        last_pushed,
        surely_written,
    } = common::kill_writer_child(
        "log_csv::child_writer_role",
        CHILD_ENV,
        &path,
        Duration::from_millis(1500),
    );

    let (reader, back) = read_all(&path, false).expect("every complete row parses");
    assert!(reader.footer().is_none());
    assert!(
        reader.warnings().iter().any(|w| w.contains("no footer")),
        "{:?}",
        reader.warnings()
    );
    let n = back.len() as u64;
    println!(
        "{n} rows on disk; pushed {surely_written} by 0.5 s before the kill, {last_pushed} in all"
    );
    assert!(
        n >= surely_written && n <= last_pushed + 500,
        "{n} rows on disk; pushed {surely_written} by 0.5 s before the kill, {last_pushed} at the end"
    );
    assert!(n > 1000, "only {n} rows");
    for (k, r) in back.iter().enumerate() {
        assert!(same(&record(k as u64).rounded(), r), "row {k}: {r:?}");
    }
}

/// Header + column row as the writer makes them, then `body`.
fn hand_made(dir: &TempDir, name: &str, body: &str) -> PathBuf {
    let path = dir.path(name);
    let mut text = header().to_text().unwrap();
    text.push_str(body);
    std::fs::write(&path, text).unwrap();
    path
}

fn row(k: u64) -> String {
    let mut out = Vec::new();
    record(k).write_row(&mut out);
    String::from_utf8(out).unwrap()
}

#[test]
fn a_last_line_cut_off_mid_row_ends_with_a_warning() {
    let dir = TempDir::new("truncated");
    let full = write_log(
        &dir.path("full.csv"),
        &(0..100).map(record).collect::<Vec<_>>(),
        Backpressure::Block,
    );
    let text = std::fs::read_to_string(full).unwrap();
    let last_row_start = text.find(&row(99)).unwrap();
    for cut in [5, row(99).len() - 1] {
        // Cut inside row 99 (even right before its newline: its last cell may be short).
        let path = dir.path("cut.csv");
        std::fs::write(&path, &text[..last_row_start + cut]).unwrap();
        let (reader, back) = read_all(&path, false).expect("not an error");
        assert_eq!(back.len(), 99);
        assert!(reader.footer().is_none());
        let header_lines = header().to_text().unwrap().lines().count();
        let line = header_lines + 100;
        assert!(
            reader
                .warnings()
                .iter()
                .any(|w| w.contains(&format!("cut.csv:{line}:")) && w.contains("cut off")),
            "{:?}",
            reader.warnings()
        );
    }
    // Cut inside the footer: rows all there, no footer, a warning.
    let path = dir.path("cut-footer.csv");
    let footer_at = text.find("# saturated_samples").unwrap();
    std::fs::write(&path, &text[..footer_at + 5]).unwrap();
    let (reader, back) = read_all(&path, false).unwrap();
    assert_eq!(back.len(), 100);
    assert!(reader.footer().is_none());
    assert!(reader
        .warnings()
        .iter()
        .any(|w| w.contains("footer line cut off")));
    assert!(reader
        .warnings()
        .iter()
        .any(|w| w.contains("incomplete footer")));
}

#[test]
fn a_bad_cell_is_an_error_naming_line_and_column() {
    let dir = TempDir::new("bad-cell");
    let good = row(1);
    let mut cells: Vec<&str> = good.trim_end().split(',').collect();
    cells[3] = "0.1x3";
    let bad = format!("{}\n", cells.join(","));
    let path = hand_made(&dir, "bad.csv", &format!("{}{bad}{}", row(0), row(2)));
    let line = header().to_text().unwrap().lines().count() + 2;
    let mut reader = LogReader::open(&path, false).unwrap();
    assert!(reader.next_record().unwrap().is_some());
    let msg = err_text(reader.next_record());
    assert!(msg.contains(&format!("bad.csv:{line}:")), "{msg}");
    assert!(
        msg.contains("column 'y_mm' (field 4)") && msg.contains("'0.1x3'"),
        "{msg}"
    );
    // The stream is over after an error.
    assert!(reader.next_record().unwrap().is_none());

    // A bad flags cell, and a row with too few fields.
    let mut cells: Vec<String> = row(1).trim_end().split(',').map(String::from).collect();
    cells[11] = "-1".into();
    let path = hand_made(&dir, "flags.csv", &format!("{}\n", cells.join(",")));
    let msg = err_text(read_all(&path, false));
    assert!(msg.contains("column 'flags' (field 12)"), "{msg}");
    let path = hand_made(&dir, "short.csv", "1.0,2.0,3.0\n");
    let msg = err_text(read_all(&path, false));
    assert!(msg.contains("3 fields, the column row has 12"), "{msg}");
    let path = hand_made(&dir, "long.csv", &format!("{},9\n", row(0).trim_end()));
    let msg = err_text(read_all(&path, false));
    assert!(msg.contains("13 fields, the column row has 12"), "{msg}");
}

#[test]
fn lenient_skips_and_counts_bad_rows() {
    let dir = TempDir::new("lenient");
    let mut body = String::new();
    for k in 0..10 {
        match k {
            2 => body.push_str("garbage\n"),
            5 => body.push_str(&row(k).replace("0.00", "O.00")),
            7 => body.push_str(&row(k).replacen(',', ",,", 1)),
            _ => body.push_str(&row(k)),
        }
    }
    body.push_str(&footer(10).to_text().unwrap());
    let path = hand_made(&dir, "lenient.csv", &body);
    let msg = err_text(read_all(&path, false));
    assert!(msg.contains("lenient.csv:"), "{msg}");
    let (reader, back) = read_all(&path, true).unwrap();
    assert_eq!(back.len(), 7);
    assert_eq!(reader.skipped_rows(), 3);
    assert_eq!(reader.rows_read(), 7);
    let skipped: Vec<&String> = reader
        .warnings()
        .iter()
        .filter(|w| w.contains("row skipped"))
        .collect();
    assert_eq!(skipped.len(), 3, "{:?}", reader.warnings());
    assert!(reader.footer().is_some());
}

#[test]
fn missing_column_empty_file_and_foreign_files_are_clear_errors() {
    let dir = TempDir::new("bad-files");
    // A column row without v_V.
    let text = header().to_text().unwrap().replace(",v_V,", ",");
    let path = dir.path("no-v.csv");
    std::fs::write(&path, text).unwrap();
    let msg = err_text(LogReader::open(&path, true));
    assert!(
        msg.contains("missing column 'v_V'") && msg.contains("no-v.csv:"),
        "{msg}"
    );

    let path = dir.path("empty.csv");
    std::fs::write(&path, "").unwrap();
    let msg = err_text(LogReader::open(&path, true));
    assert!(
        msg.contains("empty.csv") && msg.contains("empty file"),
        "{msg}"
    );

    let path = dir.path("other.csv");
    std::fs::write(&path, "time,value\n0,1\n").unwrap();
    let msg = err_text(LogReader::open(&path, true));
    assert!(
        msg.contains("other.csv") && msg.contains("not a ppybench log"),
        "{msg}"
    );

    let path = dir.path("header-only.csv");
    std::fs::write(&path, "# ppybench 0.1.0\n# profile: x\n").unwrap();
    let msg = err_text(LogReader::open(&path, true));
    assert!(msg.contains("without the column row"), "{msg}");

    let text = header().to_text().unwrap().replace("# seed: 42\n", "");
    let path = dir.path("no-seed.csv");
    std::fs::write(&path, text).unwrap();
    let msg = err_text(LogReader::open(&path, true));
    assert!(msg.contains("'# seed:'"), "{msg}");

    let text = header()
        .to_text()
        .unwrap()
        .replace("# seed: 42\n", "# seed: forty-two\n");
    let path = dir.path("bad-seed.csv");
    std::fs::write(&path, text).unwrap();
    let msg = err_text(LogReader::open(&path, true));
    assert!(
        msg.contains("bad-seed.csv:6:") && msg.contains("'seed'"),
        "{msg}"
    );

    let msg = err_text(LogReader::open(&dir.path("absent.csv"), false));
    assert!(msg.contains("absent.csv"), "{msg}");
}

#[test]
fn older_logs_without_optional_columns_and_with_extra_ones_read() {
    let dir = TempDir::new("columns");
    let text = header()
        .to_text()
        .unwrap()
        .replace(COLUMNS, "flags,t_s,r_mm,ym_mm,y_mm,v_V,a1,a2,b1,b2,comment");
    let path = dir.path("old.csv");
    std::fs::write(&path, format!("{text}8,0.5,1,2,3,0.25,4,2,1,3,x\n")).unwrap();
    let (_, back) = read_all(&path, false).unwrap();
    assert_eq!(back.len(), 1);
    let r = back[0];
    assert_eq!((r.flags, r.t_s, r.y_mm, r.v_V), (8, 0.5, 3.0, 0.25));
    assert!(r.yraw_mm.is_nan() && r.trace_p.is_nan());
}

#[test]
fn seeking_to_a_resume_point_reads_the_same_rows_again() {
    let dir = TempDir::new("seek");
    let records: Vec<Record> = (0..10_000).map(record).collect();
    let path = write_log(&dir.path("log.csv"), &records, Backpressure::Block);
    let mut r = LogReader::open(&path, false).unwrap();
    let start = r.resume_point();
    let mut middle = None;
    let mut n = 0;
    while let Some(rec) = r.next_record().unwrap() {
        assert!(same(&records[n].rounded(), &rec));
        n += 1;
        if n == 6000 {
            middle = Some(r.resume_point());
        }
    }
    let end = r.resume_point();
    let warnings = r.warnings().to_vec();
    assert!(r.footer().is_some());

    r.seek(middle.unwrap()).unwrap();
    assert!(r.footer().is_none());
    assert_eq!(r.rows_read(), 6000);
    let rec = r.next_record().unwrap().unwrap();
    assert!(same(&records[6000].rounded(), &rec));
    let rest = std::iter::from_fn(|| r.next_record().unwrap()).count();
    assert_eq!(rest, 3999);
    assert_eq!(r.footer(), Some(&footer(10_000)));
    assert_eq!(r.warnings(), &warnings[..]);

    r.seek(start).unwrap();
    assert_eq!(r.by_ref().count(), 10_000);
    r.seek(end).unwrap();
    assert!(r.next_record().unwrap().is_none());
    assert_eq!(r.warnings(), &warnings[..]);
}

#[test]
fn a_file_without_line_ends_is_refused_without_reading_it_whole() {
    let dir = TempDir::new("no-newlines");
    let path = dir.path("blob.csv");
    let mut blob = b"# ppybench 0.1.0\n# ".to_vec();
    blob.resize(3 << 20, b'x');
    std::fs::write(&path, blob).unwrap();
    let msg = err_text(LogReader::open(&path, false));
    assert!(
        msg.contains("blob.csv") && msg.contains("line 2 is longer than"),
        "{msg}"
    );
}

#[test]
fn a_row_past_the_bound_is_damage_in_a_log_not_another_file() {
    let dir = TempDir::new("long-row");
    let path = write_log(
        &dir.path("run.csv"),
        &(0..100).map(record).collect::<Vec<_>>(),
        Backpressure::Block,
    );
    let text = std::fs::read_to_string(&path).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let row = lines.iter().position(|l| !l.starts_with('#')).unwrap() + 50;
    lines[row].push_str(&"1".repeat(2 << 20));
    std::fs::write(&path, lines.join("\n")).unwrap();
    let msg = err_text(read_all(&path, false));
    assert!(
        msg.contains(&format!("run.csv: line {} is longer than", row + 1))
            && msg.contains("the file is damaged there")
            && !msg.contains("not a ppybench log"),
        "{msg}"
    );
}

#[test]
fn metrics_of_a_replay_equal_the_live_run_bit_for_bit() {
    let dir = TempDir::new("replay");
    let path = dir.path("run.csv");
    let (dur, h) = (300.0, 1e-3);
    let mut live = Metrics::new(100.0, 120.0, dur, h);
    let mut w = LogWriter::create(&path, &header(), Backpressure::Block).unwrap();
    for k in 0..300_000 {
        // What the runner does: round as the log will, feed metrics, log.
        let rec = record(k).rounded();
        live.push(rec.t_s, rec.ym_mm, rec.y_mm, rec.v_V);
        w.push(&rec);
    }
    live.finish(dur);
    w.finish(&footer(300_000)).unwrap();

    let mut replay = Metrics::new(100.0, 120.0, dur, h);
    let mut reader = LogReader::open(&path, false).unwrap();
    while let Some(rec) = reader.next_record().unwrap() {
        replay.push(rec.t_s, rec.ym_mm, rec.y_mm, rec.v_V);
    }
    replay.finish(dur);
    assert_eq!(live.checkpoints().len(), 3);
    let bits = |m: &Metrics| -> Vec<[u64; 6]> {
        m.checkpoints()
            .iter()
            .map(|c| [c.t0_s, c.e_a, c.e_m, c.v_max, c.v_rms, c.samples as f64].map(f64::to_bits))
            .collect()
    };
    assert_eq!(bits(&live), bits(&replay));
    assert_eq!(live.rolling(), replay.rolling());
}

/// Rows 0..n with row `k` given the time `t(k)` (None: as written).
fn rows_with_times(n: u64, t: impl Fn(u64) -> Option<&'static str>) -> String {
    let mut body = String::new();
    for k in 0..n {
        let r = row(k);
        match t(k) {
            Some(time) => {
                let rest = r.split_once(',').unwrap().1;
                body.push_str(&format!("{time},{rest}"));
            }
            None => body.push_str(&r),
        }
    }
    body
}

/// Issue 20, U8: a time that is NaN, infinite, repeated or going back was taken silently
/// (its rows fell out of the metrics). It is a bad row: an error naming the line and the
/// column, or with `lenient` a row skipped with a warning naming it.
#[test]
fn a_time_that_is_not_finite_or_does_not_go_on_is_a_bad_row_naming_its_line() {
    let dir = TempDir::new("bad-time");
    let first = header().to_text().unwrap().lines().count() as u64 + 1;
    for (name, k, time, want) in [
        ("nan", 3, "NaN", "time NaN is not a finite number"),
        ("inf", 4, "inf", "time inf is not a finite number"),
        (
            "back",
            5,
            "0.001000",
            "time 0.001 s does not come after 0.004 s (line",
        ),
        (
            "repeat",
            6,
            "0.005000",
            "time 0.005 s does not come after 0.005 s",
        ),
    ] {
        let body =
            rows_with_times(10, |i| (i == k).then_some(time)) + &footer(10).to_text().unwrap();
        let path = hand_made(&dir, &format!("{name}.csv"), &body);
        let msg = err_text(read_all(&path, false));
        let line = first + k;
        assert!(
            msg.contains(&format!("{name}.csv:{line}: column 't_s'")),
            "{msg}"
        );
        assert!(msg.contains(want), "{msg}");
        let (reader, back) = read_all(&path, true).unwrap();
        assert_eq!((back.len(), reader.skipped_rows()), (9, 1), "{name}");
        assert!(
            reader
                .warnings()
                .iter()
                .any(|w| w.contains(&format!("{name}.csv:{line}:")) && w.contains(want)),
            "{:?}",
            reader.warnings()
        );
    }
}

/// Issue 20, U8: rows spaced otherwise than the header's sample rate says (a header from
/// another run, an edited one) were replayed with the wrong time base, silently.
#[test]
fn rows_that_disagree_with_the_headers_sample_rate_are_refused_naming_the_lines() {
    let dir = TempDir::new("bad-rate");
    let first = header().to_text().unwrap().lines().count() + 1;
    // The rows at 2 ms, the header says 1000 Hz.
    let body: String = (0..50)
        .map(|k| {
            let r = row(k);
            format!("{:.6},{}", k as f64 * 2e-3, r.split_once(',').unwrap().1)
        })
        .collect();
    let path = hand_made(&dir, "rate.csv", &body);
    let msg = err_text(read_all(&path, false));
    let want = format!(
        "rate.csv: lines {first}–{}: the rows are 2.000000 ms apart",
        first + 49
    );
    assert!(msg.contains(&want), "{msg}");
    assert!(msg.contains("sample_rate_hz: 1000 (1.000000 ms)"), "{msg}");
    let (reader, back) = read_all(&path, true).unwrap();
    assert_eq!(back.len(), 50);
    assert!(
        reader.warnings().iter().any(|w| w.contains(&want)),
        "{:?}",
        reader.warnings()
    );
    // At the rate the header says, within the rounding of t to 1 µs: no word.
    let path = hand_made(&dir, "good.csv", &rows_with_times(50, |_| None));
    let (reader, _) = read_all(&path, false).unwrap();
    assert!(
        !reader.warnings().iter().any(|w| w.contains("apart")),
        "{:?}",
        reader.warnings()
    );
}

/// Issue 20, U9: a log with CR-only line ends was "not a ppybench log"; a newer version's log
/// read without a word.
#[test]
fn cr_only_line_ends_and_a_newer_version_are_named() {
    let dir = TempDir::new("cr-version");
    let path = write_log(
        &dir.path("log.csv"),
        &(0..20).map(record).collect::<Vec<_>>(),
        Backpressure::Block,
    );
    let text = std::fs::read_to_string(&path).unwrap();
    let cr = dir.path("cr.csv");
    std::fs::write(&cr, text.replace('\n', "\r")).unwrap();
    let msg = err_text(LogReader::open(&cr, true));
    assert!(msg.contains("cr.csv") && msg.contains("CR only"), "{msg}");
    assert!(!msg.contains("not a ppybench log"), "{msg}");

    let newer = dir.path("newer.csv");
    let ours = env!("CARGO_PKG_VERSION");
    std::fs::write(
        &newer,
        text.replacen(&format!("# ppybench {ours}"), "# ppybench 99.1.0", 1),
    )
    .unwrap();
    let (reader, back) = read_all(&newer, false).unwrap();
    assert_eq!(back.len(), 20);
    let want = format!("newer.csv:1: written by ppybench 99.1.0, newer than this ppybench {ours}");
    assert!(
        reader.warnings().iter().any(|w| w.contains(&want)),
        "{:?}",
        reader.warnings()
    );
    // The same version, an older one: nothing to say.
    let (reader, _) = read_all(&path, false).unwrap();
    assert!(reader.warnings().is_empty(), "{:?}", reader.warnings());
}

/// Issue 20, D4: a footer line may be longer than 1 MiB (an old log's summary of thousands of
/// checkpoints), but no longer than what the rows read can need: the memory stays bounded.
#[test]
fn a_footer_line_longer_than_its_rows_can_need_is_refused() {
    let dir = TempDir::new("long-footer");
    let mut body = rows_with_times(10, |_| None);
    body.push_str(&footer(10).to_text().unwrap());
    body.push_str(&format!(
        "# summary_checkpoints: [{}]\n",
        "0,".repeat(1 << 20)
    ));
    let path = hand_made(&dir, "long.csv", &body);
    for lenient in [false, true] {
        let msg = err_text(read_all(&path, lenient));
        assert!(
            msg.contains("long.csv: footer line") && msg.contains("more than a summary of 10 rows"),
            "{msg}"
        );
    }
}
