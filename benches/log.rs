//! Log throughput: a 4-hour run's 14.4 M rows written to /dev/null and to a file, then read
//! back (and through the metrics, as a replay's `--batch` recompute does).
//!
//! `cargo bench --bench log` (release); `cargo bench --bench log -- ROWS REPEATS` for another
//! count, and the best and median of several runs (the machine may be shared).
//! Peak memory: run the built binary under `/usr/bin/time -v`.

use std::path::Path;
use std::time::Instant;

use chrono::Utc;
use ppybench::experiment::log::{Backpressure, LogFooter, LogHeader, LogReader, LogWriter, Record};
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
            flags: (self.k % 1000 == 0) as u32 * 8,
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

    let mut runs = Vec::new();
    for _ in 0..repeats {
        runs.push(write(Path::new("/dev/null"), rows)?.1);
    }
    report("write to /dev/null:", runs, "");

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
        Ok(())
    })();
    let _ = std::fs::remove_dir_all(&dir);
    result
}
