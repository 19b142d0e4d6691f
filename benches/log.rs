//! Log throughput: a 4-hour run's 14.4 M rows written to a file, then read back (and through
//! the metrics, as a replay's `--batch` recompute does). (Not to /dev/null: the log writer
//! writes regular files only, and the in-memory formatting below is the same rows without I/O.)
//!
//! Then the alternatives to the hand-written number writer and reader, on the same rows:
//! - formatting the rows in memory (no I/O) with the log's writer, with `itoa` + `ryu` (the
//!   fixed-point columns as itoa's integer and fraction digits, the log's own text; θ̂ and
//!   trace(P) rounded to 6 digits, then ryu's shortest form), and with `ryu` alone (every
//!   value rounded to its column's precision, then the shortest form): all three read back
//!   as the same `f64`s, which the bench checks first;
//! - reading the file with [`LogReader`], and with the `csv` crate (its `comment(b'#')`
//!   option, which also drops the footer a replay needs), its cells parsed by `str::parse`
//!   or by the log's own number parser.
//!
//! `cargo bench --bench log` (release); `cargo bench --bench log -- ROWS REPEATS` for another
//! count, and the best and median of several runs (the machine may be shared).
//! Peak memory: run the built binary under `/usr/bin/time -v`.
#![allow(clippy::disallowed_macros)] // a test or bench prints to its own terminal

use std::hint::black_box;
use std::path::Path;
use std::time::Instant;

use chrono::Utc;
use ppybench::experiment::log::{
    parse_f64, parse_u32, put_row, round_like_log, round_sig_like_log, Backpressure, LogFooter,
    LogHeader, LogReader, LogWriter, Record, EST_SIG_DIGITS, FLAGS_COLUMN, MM_DECIMALS, N_COLUMNS,
    ROW_MAX, T_DECIMALS, V_DECIMALS,
};
use ppybench::experiment::metrics::Metrics;
use ppybench::experiment::Profile;

/// Records like a run's, cheap to make (a rotating phasor instead of sin per sample), so the
/// figures are the logger's.
struct Source {
    k: u64,
    c: f64,
    s: f64,
    noise: u64,
}

impl Source {
    fn new() -> Source {
        Source {
            k: 0,
            c: 1.0,
            s: 0.0,
            noise: 0x9e37_79b9_7f4a_7c15,
        }
    }

    #[inline]
    // Every field given: the default only fills a column added later.
    #[allow(clippy::needless_update)]
    fn next(&mut self) -> Record {
        // Rotate by π·h (0.5 Hz at 1 kHz).
        const COS: f64 = 0.999_995_065_201_567_2;
        const SIN: f64 = 0.003_141_587_485_879_563;
        let (c, s) = (self.c * COS - self.s * SIN, self.s * COS + self.c * SIN);
        (self.c, self.s) = (c, s);
        self.noise ^= self.noise << 13;
        self.noise ^= self.noise >> 7;
        self.noise ^= self.noise << 17;
        let u = (self.noise >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
        let t = self.k as f64 * 1e-3;
        self.k += 1;
        let ym = 0.5 * s + 0.1 * c;
        Record {
            t_s: t,
            r_mm: 0.55 * s,
            ym_mm: ym,
            y_mm: ym * 1.05 + 0.002 * u,
            yraw_mm: ym * 1.05 + 0.004 * u,
            v_V: 1.2 * c + 0.01 * u,
            theta: [4.0 + 0.3 * s, 2.0 + 0.01 * u, 1.0 + 1e-3 * c, 3.0 + 0.2 * u],
            trace_p: 400.0 + 100.0 * s,
            flags: self.k.is_multiple_of(1000) as u32 * 8,
            ..Record::default()
        }
    }
}

fn header() -> LogHeader {
    let p = Profile::load("batch-one").expect("built-in profile");
    LogHeader {
        version: env!("CARGO_PKG_VERSION").into(),
        profile_name: p.name.clone(),
        profile_toml: p.resolved_toml(),
        plant: "bench".into(),
        controller: "bench".into(),
        seed: 1,
        sample_rate_hz: 1000.0,
        started_utc: Utc::now(),
        extra: Vec::new(),
    }
}

fn footer(rows: u64) -> LogFooter {
    LogFooter {
        ended_utc: Utc::now(),
        samples: rows,
        saturated_samples: 0,
        dropped_samples: 0,
        stop_reason: "done".into(),
        extra: Vec::new(),
    }
}

/// Write `rows` records; (s until the producer was done, s until the file was closed).
fn write(path: &Path, rows: u64) -> anyhow::Result<(f64, f64)> {
    let start = Instant::now();
    let mut w = LogWriter::create(path, &header(), Backpressure::Block)?;
    let mut src = Source::new();
    for _ in 0..rows {
        w.push(&src.next());
    }
    let pushed = start.elapsed().as_secs_f64();
    w.finish(&footer(rows))?;
    Ok((pushed, start.elapsed().as_secs_f64()))
}

/// Text is handed on in chunks of this size, as the writer thread does.
const CHUNK: usize = 256 * 1024;

/// Format `rows` records in memory with the log's writer, as its thread does (straight into
/// a chunk buffer); (s, bytes).
fn format_log(rows: u64) -> (f64, u64) {
    let mut buf = vec![0u8; CHUNK + ROW_MAX];
    let (mut pos, mut total) = (0, 0u64);
    let mut src = Source::new();
    let start = Instant::now();
    for _ in 0..rows {
        let r = src.next();
        pos = match put_row(&mut buf, pos, &r) {
            Some(end) => end,
            None => {
                let mut text = Vec::new();
                r.write_row(&mut text);
                buf[pos..pos + text.len()].copy_from_slice(&text);
                pos + text.len()
            }
        };
        if pos >= CHUNK {
            black_box(&buf[..pos]);
            total += pos as u64;
            pos = 0;
        }
    }
    black_box(&buf[..pos]);
    (start.elapsed().as_secs_f64(), total + pos as u64)
}

/// The alternatives to the log's number writer, straight-line like its row writer, each
/// value rounded as the log rounds it (so the text reads back as the same numbers).
#[derive(Clone, Copy)]
enum Alt {
    /// The fixed-point columns as integer and fraction digits by `itoa` (the log's text),
    /// θ̂ and trace(P) in `ryu`'s shortest form, the flags by `itoa`.
    ItoaRyu,
    /// Every number in `ryu`'s shortest form (`1.2` for the log's `1.20000`).
    Ryu,
}

/// `x` with `d` decimals (rounded half to even, as the log does) by `itoa`.
#[inline]
fn itoa_fixed(out: &mut Vec<u8>, i: &mut itoa::Buffer, x: f64, d: u32) {
    let scaled = (x * 10f64.powi(d as i32)).round_ties_even();
    if scaled.is_nan() || scaled.abs() >= 2_251_799_813_685_248.0 {
        // NaN, infinities and the (here absent) huge values.
        let _ = std::io::Write::write_fmt(out, format_args!("{x}"));
        return;
    }
    let m = scaled.abs() as u64;
    if scaled < 0.0 && m != 0 {
        out.push(b'-');
    }
    let p = 10u64.pow(d);
    out.extend_from_slice(i.format(m / p).as_bytes());
    out.push(b'.');
    let frac = i.format(m % p);
    out.extend(std::iter::repeat_n(b'0', d as usize - frac.len()));
    out.extend_from_slice(frac.as_bytes());
}

#[inline]
fn alt_row(alt: Alt, out: &mut Vec<u8>, f: &mut ryu::Buffer, i: &mut itoa::Buffer, r: &Record) {
    let mut fixed = |out: &mut Vec<u8>, x: f64, d: u32| {
        match alt {
            Alt::ItoaRyu => itoa_fixed(out, i, x, d),
            Alt::Ryu => out.extend_from_slice(f.format(round_like_log(x, d)).as_bytes()),
        }
        out.push(b',');
    };
    fixed(out, r.t_s, T_DECIMALS);
    for x in [r.r_mm, r.ym_mm, r.y_mm, r.yraw_mm] {
        fixed(out, x, MM_DECIMALS);
    }
    fixed(out, r.v_V, V_DECIMALS);
    for x in r.theta.into_iter().chain([r.trace_p]) {
        out.extend_from_slice(f.format(round_sig_like_log(x, EST_SIG_DIGITS)).as_bytes());
        out.push(b',');
    }
    out.extend_from_slice(i.format(r.flags).as_bytes());
    out.push(b'\n');
}

/// [`format_log`] with an alternative; (s, bytes).
fn format_alt(alt: Alt, rows: u64) -> (f64, u64) {
    let mut out = Vec::with_capacity(CHUNK + ROW_MAX);
    let (mut f, mut i) = (ryu::Buffer::new(), itoa::Buffer::new());
    let mut total = 0u64;
    let mut src = Source::new();
    let start = Instant::now();
    for _ in 0..rows {
        alt_row(alt, &mut out, &mut f, &mut i, &src.next());
        if out.len() >= CHUNK {
            black_box(&out);
            total += out.len() as u64;
            out.clear();
        }
    }
    black_box(&out);
    (start.elapsed().as_secs_f64(), total + out.len() as u64)
}

/// The alternatives' rows hold the same numbers as the log's (a fair comparison).
fn check_alt_rows(alt: Alt) -> anyhow::Result<()> {
    let (mut f, mut i) = (ryu::Buffer::new(), itoa::Buffer::new());
    let mut src = Source::new();
    for _ in 0..10_000 {
        let r = src.next();
        let (mut ours, mut theirs) = (Vec::new(), Vec::new());
        r.write_row(&mut ours);
        alt_row(alt, &mut theirs, &mut f, &mut i, &r);
        let cells = |row: &[u8]| -> Vec<u64> {
            let text = std::str::from_utf8(row).unwrap().trim_end();
            text.split(',')
                .map(|c| c.parse::<f64>().unwrap().to_bits())
                .collect()
        };
        anyhow::ensure!(
            cells(&ours) == cells(&theirs),
            "row differs: {r:?}\n{}\n{}",
            String::from_utf8_lossy(&ours),
            String::from_utf8_lossy(&theirs)
        );
    }
    Ok(())
}

/// Read the log with the `csv` crate, its cells parsed by `str::parse` (`std`) or by the
/// log's own number parser; s.
fn read_csv_crate(path: &Path, rows: u64, std_parse: bool) -> anyhow::Result<f64> {
    let start = Instant::now();
    let mut reader = csv::ReaderBuilder::new()
        .comment(Some(b'#'))
        .from_path(path)?;
    let mut row = csv::ByteRecord::new();
    let (mut n, mut sum) = (0u64, 0.0);
    while reader.read_byte_record(&mut row)? {
        let bad = || anyhow::anyhow!("row {}: not a number", n + 1);
        anyhow::ensure!(
            row.len() == N_COLUMNS,
            "row {}: {} fields",
            n + 1,
            row.len()
        );
        let mut v = [0.0; N_COLUMNS];
        for (k, x) in v[..FLAGS_COLUMN].iter_mut().enumerate() {
            let cell = &row[k];
            *x = if std_parse {
                std::str::from_utf8(cell).ok().and_then(|s| s.parse().ok())
            } else {
                parse_f64(cell)
            }
            .ok_or_else(bad)?;
        }
        let flags = if std_parse {
            std::str::from_utf8(&row[FLAGS_COLUMN])
                .ok()
                .and_then(|s| s.parse().ok())
        } else {
            parse_u32(&row[FLAGS_COLUMN])
        }
        .ok_or_else(bad)?;
        v[FLAGS_COLUMN] = f64::from(flags);
        let r = Record::from_cells(&v);
        n += 1;
        sum += r.y_mm + r.theta[0];
    }
    black_box(sum);
    anyhow::ensure!(n == rows, "csv read {n} rows");
    Ok(start.elapsed().as_secs_f64())
}

/// Best (least disturbed) and median of the runs, s.
fn best_median(mut xs: Vec<f64>) -> (f64, f64) {
    xs.sort_by(f64::total_cmp);
    (xs[0], xs[xs.len() / 2])
}

fn report(what: &str, runs: Vec<f64>, extra: &str) {
    let n = runs.len();
    let (best, median) = best_median(runs);
    if n == 1 {
        println!("  {what:<24} {best:6.2} s{extra}");
    } else {
        println!("  {what:<24} {best:6.2} s best, {median:6.2} s median of {n}{extra}");
    }
}

/// The benchmark's script: each measured case in the order the report prints it.
fn main() -> anyhow::Result<()> {
    // `-- ROWS [REPEATS]` (cargo bench adds `--bench`, which is not a number).
    let nums: Vec<u64> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let rows = nums.first().copied().unwrap_or(14_400_000);
    let repeats = nums.get(1).copied().unwrap_or(1).max(1) as usize;
    println!("log bench: {rows} rows, {repeats} run(s) each");

    let mut runs = Vec::new();
    for _ in 0..repeats {
        let start = Instant::now();
        let mut src = Source::new();
        let mut sink = 0.0;
        for _ in 0..rows {
            sink += std::hint::black_box(src.next()).y_mm;
        }
        std::hint::black_box(sink);
        runs.push(start.elapsed().as_secs_f64());
    }
    report("making the records:", runs, "");

    let dir = std::env::temp_dir().join(format!("ppybench-bench-log-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let path = dir.join("bench.csv");
    let result = (|| -> anyhow::Result<()> {
        let mut runs = Vec::new();
        for _ in 0..repeats {
            runs.push(write(&path, rows)?.1);
        }
        let size = std::fs::metadata(&path)?.len();
        report(
            "write to a file:",
            runs,
            &format!(
                " (incl. fsync), {:.1} MB, {:.1} bytes/row",
                size as f64 / 1e6,
                size as f64 / rows as f64
            ),
        );

        let mut runs = Vec::new();
        for _ in 0..repeats {
            let start = Instant::now();
            let mut reader = LogReader::open(&path, false)?;
            let (mut n, mut sum) = (0u64, 0.0);
            while let Some(r) = reader.next_record()? {
                n += 1;
                sum += r.y_mm + r.theta[0];
            }
            std::hint::black_box(sum);
            anyhow::ensure!(n == rows && reader.footer().is_some(), "read {n} rows");
            runs.push(start.elapsed().as_secs_f64());
        }
        report("read back:", runs, "");

        let mut runs = Vec::new();
        let mut checkpoints = 0;
        for _ in 0..repeats {
            let start = Instant::now();
            let mut reader = LogReader::open(&path, false)?;
            let mut m = Metrics::new(100.0, 1800.0, rows as f64 * 1e-3, 1e-3);
            while let Some(r) = reader.next_record()? {
                m.push(r.t_s, r.ym_mm, r.y_mm, r.v_V);
            }
            m.finish(rows as f64 * 1e-3);
            checkpoints = m.checkpoints().len();
            runs.push(start.elapsed().as_secs_f64());
        }
        report(
            "read back + metrics:",
            runs,
            &format!(" ({checkpoints} checkpoints)"),
        );

        println!("the alternatives (same rows; ratio: their time / ours, of the medians):");
        check_alt_rows(Alt::ItoaRyu)?;
        check_alt_rows(Alt::Ryu)?;
        let (mut ours, mut itoa_ryu, mut ryu_only) = (Vec::new(), Vec::new(), Vec::new());
        let mut bytes = [0; 3];
        for _ in 0..repeats {
            let (t, b) = format_log(rows);
            ours.push(t);
            bytes[0] = b;
            let (t, b) = format_alt(Alt::ItoaRyu, rows);
            itoa_ryu.push(t);
            bytes[1] = b;
            let (t, b) = format_alt(Alt::Ryu, rows);
            ryu_only.push(t);
            bytes[2] = b;
        }
        let per_row = |b: u64| b as f64 / rows as f64;
        let ours_median = best_median(ours.clone()).1;
        let ratio = |runs: &[f64]| best_median(runs.to_vec()).1 / ours_median;
        let (r_itoa_ryu, r_ryu) = (ratio(&itoa_ryu), ratio(&ryu_only));
        report(
            "format, log writer:",
            ours,
            &format!(" ({:.1} bytes/row)", per_row(bytes[0])),
        );
        report(
            "format, itoa + ryu:",
            itoa_ryu,
            &format!(
                " ({:.1} bytes/row): {r_itoa_ryu:.2}x the log writer's",
                per_row(bytes[1])
            ),
        );
        report(
            "format, ryu only:",
            ryu_only,
            &format!(
                " ({:.1} bytes/row): {r_ryu:.2}x the log writer's",
                per_row(bytes[2])
            ),
        );

        let (mut ours, mut csv_std, mut csv_own) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..repeats {
            let start = Instant::now();
            let mut reader = LogReader::open(&path, false)?;
            let (mut n, mut sum) = (0u64, 0.0);
            while let Some(r) = reader.next_record()? {
                n += 1;
                sum += r.y_mm + r.theta[0];
            }
            black_box(sum);
            anyhow::ensure!(n == rows, "read {n} rows");
            ours.push(start.elapsed().as_secs_f64());
            csv_std.push(read_csv_crate(&path, rows, true)?);
            csv_own.push(read_csv_crate(&path, rows, false)?);
        }
        let ours_median = best_median(ours.clone()).1;
        let ratio = |runs: &[f64]| best_median(runs.to_vec()).1 / ours_median;
        let (r_std, r_own) = (ratio(&csv_std), ratio(&csv_own));
        report("read, LogReader:", ours, "");
        report(
            "read, csv + str::parse:",
            csv_std,
            &format!(": {r_std:.2}x LogReader's"),
        );
        report(
            "read, csv + log parser:",
            csv_own,
            &format!(": {r_own:.2}x LogReader's"),
        );
        Ok(())
    })();
    let _ = std::fs::remove_dir_all(&dir);
    result
}
