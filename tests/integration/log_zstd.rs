//! Compressed logs (`.csv.zst`): the same text as a plain log, read by its magic bytes, cut
//! off or corrupt files, bounded memory on hostile input, seeking, a SIGKILLed writer, and
//! the external readers (pandas, or the zstd tool when pandas is not installed).

use crate::common;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use chrono::{TimeZone, Utc};
use common::{assert_has, ppybench, run_ok, stderr, Scratch};
use ppybench::experiment::log::{
    Backpressure, LogFooter, LogHeader, LogReader, LogWriter, Record, WINDOW_LOG_MAX,
};
use ppybench::experiment::Profile;

fn header() -> LogHeader {
    let profile = Profile::load("batch-one").unwrap();
    LogHeader {
        version: env!("CARGO_PKG_VERSION").into(),
        profile_name: profile.name.clone(),
        profile_toml: profile.resolved_toml(),
        plant: "sim".into(),
        controller: "adaptive".into(),
        seed: 7,
        sample_rate_hz: 1000.0,
        started_utc: Utc.timestamp_micros(1_736_000_000_123_456).unwrap(),
        extra: Vec::new(),
    }
}

fn footer(samples: u64) -> LogFooter {
    LogFooter {
        ended_utc: Utc.timestamp_micros(1_736_014_400_654_321).unwrap(),
        samples,
        saturated_samples: 0,
        dropped_samples: 0,
        stop_reason: "completed".into(),
        extra: Vec::new(),
    }
}

/// A run-like sample at step k (noise-like digits, so the text does not compress to nothing).
// Every field given: the default only fills a column added later.
#[allow(clippy::needless_update)]
fn record(k: u64) -> Record {
    let t = k as f64 * 1e-3;
    let noise = ((k.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 40) as f64) * 1e-9;
    let ym = 0.5 * (std::f64::consts::PI * t).sin();
    Record {
        t_s: t,
        r_mm: ym,
        ym_mm: ym * 0.99,
        y_mm: ym + noise,
        yraw_mm: ym + 2.0 * noise,
        v_V: (0.7 * t).sin() * 0.3,
        theta: [4.0 + noise, 2.0 - noise, 1.0, 3.0],
        trace_p: 1e4 / (1.0 + t),
        flags: 0,
        ..Record::default()
    }
}

fn write_log(path: &Path, n: u64) -> PathBuf {
    let mut w = LogWriter::create(path, &header(), Backpressure::Block).unwrap();
    for k in 0..n {
        w.push(&record(k));
    }
    w.finish(&footer(n)).unwrap()
}

fn read_all(path: &Path) -> anyhow::Result<(LogReader, Vec<Record>)> {
    let mut r = LogReader::open(path, false)?;
    let mut out = Vec::new();
    while let Some(rec) = r.next_record()? {
        out.push(rec);
    }
    Ok((r, out))
}

fn err_text<T>(r: anyhow::Result<T>) -> String {
    match r {
        Ok(_) => panic!("expected an error"),
        Err(e) => format!("{e:#}"),
    }
}

/// The zstd frames of a file: (offset, length), by walking their headers and blocks.
fn frames(bytes: &[u8]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut at = 0;
    while at < bytes.len() {
        let size = zstd::zstd_safe::find_frame_compressed_size(&bytes[at..]).unwrap();
        out.push((at, size));
        at += size;
    }
    out
}

#[test]
fn a_zst_log_is_the_plain_log_compressed_and_reads_the_same() {
    let dir = Scratch::new("zst-same");
    let n = 30_000;
    let plain = write_log(&dir.path("a.csv"), n);
    let packed = write_log(&dir.path("a.csv.zst"), n);
    let text = std::fs::read(&plain).unwrap();
    let bytes = std::fs::read(&packed).unwrap();
    assert!(
        bytes.len() * 3 < text.len(),
        "{} of {}",
        bytes.len(),
        text.len()
    );
    assert_eq!(zstd::decode_all(&bytes[..]).unwrap(), text);
    // The header is a frame of its own; every frame is complete.
    let fr = frames(&bytes);
    assert!(fr.len() >= 2, "{fr:?}");
    let first = zstd::decode_all(&bytes[..fr[0].1]).unwrap();
    assert!(String::from_utf8(first).unwrap().ends_with("flags\n"));

    let (r_plain, rows_plain) = read_all(&plain).unwrap();
    let (r_packed, rows_packed) = read_all(&packed).unwrap();
    assert_eq!(rows_plain, rows_packed);
    assert_eq!(rows_packed.len() as u64, n);
    assert_eq!(r_plain.header(), r_packed.header());
    assert_eq!(r_plain.footer(), r_packed.footer());
    assert!(r_packed.warnings().is_empty(), "{:?}", r_packed.warnings());

    // The first bytes decide, not the name.
    let renamed = dir.path("compressed-but-named.csv");
    std::fs::copy(&packed, &renamed).unwrap();
    let plain_named_zst = dir.path("plain-but-named.csv.zst");
    std::fs::copy(&plain, &plain_named_zst).unwrap();
    assert_eq!(read_all(&renamed).unwrap().1, rows_plain);
    assert_eq!(read_all(&plain_named_zst).unwrap().1, rows_plain);
}

#[test]
fn a_cut_off_zst_log_reads_to_its_last_complete_block_with_warnings() {
    let dir = Scratch::new("zst-cut");
    let n = 20_000;
    let full = write_log(&dir.path("full.csv.zst"), n);
    let bytes = std::fs::read(&full).unwrap();
    let (_, all) = read_all(&full).unwrap();
    let mut read_before = 0;
    for cut in [bytes.len() / 3, bytes.len() / 2, bytes.len() - 5] {
        let path = dir.path(&format!("cut-{cut}.csv.zst"));
        std::fs::write(&path, &bytes[..cut]).unwrap();
        let (r, rows) = read_all(&path).expect("a cut-off stream is not an error");
        assert_eq!(rows[..], all[..rows.len()], "a prefix of the rows");
        assert!(rows.len() >= read_before);
        read_before = rows.len();
        let w = r.warnings().join("\n");
        assert_has(&w, "zstd stream is cut off");
        assert_has(&w, path.to_str().unwrap());
        assert!(r.footer().is_none() || cut == bytes.len() - 5);
    }
    assert!(read_before > 0);
    // Cut inside the first block: bytes, but no text yet. It was called an empty file.
    let path = dir.path("cut-30.csv.zst");
    std::fs::write(&path, &bytes[..30]).unwrap();
    let msg = err_text(read_all(&path));
    assert_has(
        &msg,
        "a compressed log cut off before its first block ended (30 bytes",
    );
}

#[test]
fn corrupt_or_hostile_zst_input_is_an_error_naming_the_file() {
    let dir = Scratch::new("zst-bad");
    let good = write_log(&dir.path("good.csv.zst"), 20_000);
    let bytes = std::fs::read(&good).unwrap();

    // Bytes flipped inside the data frame: the decoder (or its checksum) refuses.
    let fr = frames(&bytes);
    let (at, len) = fr[1];
    let mut bad = bytes.clone();
    for b in &mut bad[at + len / 2..at + len / 2 + 64] {
        *b ^= 0x5A;
    }
    let path = dir.path("flipped.csv.zst");
    std::fs::write(&path, &bad).unwrap();
    let msg = err_text(read_all(&path));
    assert_has(&msg, path.to_str().unwrap());

    // Garbage after the last frame.
    let mut tail = bytes.clone();
    tail.extend_from_slice(b"not zstd at all");
    let path = dir.path("tail.csv.zst");
    std::fs::write(&path, &tail).unwrap();
    let msg = err_text(read_all(&path));
    assert_has(&msg, path.to_str().unwrap());
    assert_has(&msg, "corrupt zstd data at compressed byte");

    // A frame that asks for a 128 MiB window: refused before anything is allocated for it.
    let mut enc = zstd::stream::write::Encoder::new(Vec::new(), 3).unwrap();
    enc.set_parameter(zstd::stream::raw::CParameter::WindowLog(27))
        .unwrap();
    enc.write_all(header().to_text().unwrap().as_bytes())
        .unwrap();
    let wide = enc.finish().unwrap();
    let path = dir.path("wide.csv.zst");
    std::fs::write(&path, &wide).unwrap();
    let msg = err_text(LogReader::open(&path, false));
    assert_has(&msg, path.to_str().unwrap());
    const { assert!(WINDOW_LOG_MAX < 27) };

    // A zip bomb: a few KB that decode to 64 MiB without a line end. The reader's line cap
    // stops it at 1 MiB.
    let mut enc = zstd::stream::write::Encoder::new(Vec::new(), 1).unwrap();
    enc.write_all(header().to_text().unwrap().as_bytes())
        .unwrap();
    let chunk = vec![b'7'; 1 << 20];
    for _ in 0..64 {
        enc.write_all(&chunk).unwrap();
    }
    let bomb = enc.finish().unwrap();
    assert!(bomb.len() < 64 << 10, "{}", bomb.len());
    let path = dir.path("bomb.csv.zst");
    std::fs::write(&path, &bomb).unwrap();
    let mut r = LogReader::open(&path, false).unwrap();
    let msg = err_text(r.next_record());
    assert_has(&msg, path.to_str().unwrap());
    assert_has(&msg, "longer than");

    // Another compressor's file says so.
    let path = dir.path("log.csv.gz");
    std::fs::write(&path, [0x1F, 0x8B, 8, 0, 0, 0, 0, 0]).unwrap();
    let msg = err_text(LogReader::open(&path, false));
    assert_has(&msg, "compressed with gzip");
}

#[test]
fn seeking_in_a_zst_log_reads_the_same_rows_again() {
    let dir = Scratch::new("zst-seek");
    let path = write_log(&dir.path("s.csv.zst"), 50_000);
    let mut r = LogReader::open(&path, false).unwrap();
    let start = r.resume_point();
    let mut middle = None;
    let mut all = Vec::new();
    while let Some(rec) = r.next_record().unwrap() {
        all.push(rec);
        if all.len() == 31_000 {
            middle = Some(r.resume_point());
        }
    }
    let end = r.resume_point();
    // Back to the middle (decoded again from the start), forward to the end, back to the start.
    r.seek(middle.unwrap()).unwrap();
    let mut again = Vec::new();
    while let Some(rec) = r.next_record().unwrap() {
        again.push(rec);
    }
    assert_eq!(again[..], all[31_000..]);
    assert!(r.footer().is_some());
    r.seek(end).unwrap();
    assert!(r.next_record().unwrap().is_none());
    r.seek(start).unwrap();
    assert_eq!(r.next_record().unwrap(), Some(all[0]));
}

const CHILD_ENV: &str = "PPYBENCH_TEST_ZSTD_CHILD";

/// As the child (CHILD_ENV set): writes a `.csv.zst` at ~20 kHz until killed, reporting its
/// count on stdout. As a plain test: a short run, read back whole.
#[test]
fn child_zstd_writer_role() {
    let (path, limit, _dir) = match std::env::var_os(CHILD_ENV) {
        Some(p) => (PathBuf::from(p), 60 * 20_000, None),
        None => {
            let dir = Scratch::new("zst-child-role");
            (dir.path("log.csv.zst"), 4_000, Some(dir))
        }
    };
    let mut w = LogWriter::create(&path, &header(), Backpressure::Count).unwrap();
    let start = Instant::now();
    let mut out = std::io::stdout();
    for k in 0..limit {
        w.push(&record(k));
        if k % 20 == 19 {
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
    let (r, back) = read_all(&path).unwrap();
    assert_eq!(back.len() as u64, limit);
    assert!(r.footer().is_some());
}

/// SIGKILL mid-run: the complete frames written so far decode with any zstd decoder, the
/// flushed tail with a streaming one, and the reader gets every row written 0.5 s before.
#[test]
fn a_sigkilled_zstd_writer_leaves_frames_that_decode() {
    let dir = Scratch::new("zst-sigkill");
    let path = dir.path("killed.csv.zst");
    // Past two frame ends (one a second).
    let common::Killed { surely_written, .. } = common::kill_writer_child(
        "log_zstd::child_zstd_writer_role",
        CHILD_ENV,
        &path,
        Duration::from_millis(2500),
    );
    assert!(surely_written >= 20_000, "{surely_written}");

    let (r, rows) = read_all(&path).expect("every complete row parses");
    assert!(r.footer().is_none());
    assert_has(&r.warnings().join("\n"), "no footer");
    assert!(
        rows.len() as u64 >= surely_written,
        "{} rows read, {surely_written} pushed 0.5 s before the kill",
        rows.len()
    );
    for (k, rec) in rows.iter().enumerate() {
        assert_eq!(rec.t_s, record(k as u64).rounded().t_s);
    }

    // The complete frames alone: the header's, then at least one a second.
    let bytes = std::fs::read(&path).unwrap();
    let mut complete = Vec::new();
    let mut at = 0;
    while let Ok(size) = zstd::zstd_safe::find_frame_compressed_size(&bytes[at..]) {
        if size == 0 || at + size > bytes.len() {
            break;
        }
        complete.push(size);
        at += size;
    }
    assert!(complete.len() >= 3, "{complete:?}");
    let text = zstd::decode_all(&bytes[..at]).expect("the complete frames decode");
    let text = String::from_utf8(text).unwrap();
    let decoded_rows = text.lines().filter(|l| !l.starts_with('#')).count() - 1;
    assert!(
        decoded_rows >= 2000 && decoded_rows <= rows.len(),
        "{decoded_rows}"
    );
    // The zstd tool, where installed, decodes them as well.
    if let Ok(out) = Command::new("zstd")
        .args(["-dc"])
        .stdin(std::fs::File::open(&path).unwrap())
        .output()
    {
        let n = String::from_utf8_lossy(&out.stdout)
            .lines()
            .filter(|l| !l.starts_with('#'))
            .count();
        assert!(n > decoded_rows, "zstd -dc: {n} lines");
    }
}

/// pandas reads a `.csv.zst` log as it is (`pd.read_csv(path, comment='#')`, zstd inferred
/// from the name), and the same frame as from the plain log; without pandas, the zstd tool
/// must give back the plain log's text (`common::skip` says which was missing).
#[test]
fn pandas_or_the_zstd_tool_read_a_compressed_log() {
    let dir = Scratch::new("zst-pandas");
    let plain = dir.path("run.csv");
    let packed = dir.path("run.csv.zst");
    for log in [&plain, &packed] {
        run_ok(
            ppybench()
                .args(["--batch", "--duration", "20s", "--seed", "3", "--log"])
                .arg(log),
        );
    }
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/read_exports.py");
    // pandas reads .zst through the zstandard module: without it, the zstd tool checks instead.
    let pandas = Command::new("python3")
        .args(["-c", "import pandas, zstandard"])
        .output()
        .is_ok_and(|o| o.status.success());
    if pandas {
        let out = Command::new("python3")
            .arg(&script)
            .arg("log")
            .arg(&packed)
            .arg(&plain)
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", stderr(&out));
        assert_has(&String::from_utf8_lossy(&out.stdout), "20000 rows");
        return;
    }
    common::skip::skip(
        "pandas reads a .csv.zst log",
        "pandas or zstandard is not installed for python3 (the zstd tool checks the text instead)",
        common::skip::Need::Provided,
    );
    match Command::new("zstd").arg("-dc").arg(&packed).output() {
        Ok(out) if out.status.success() => {
            // The header's start time and the footer differ between the two runs.
            let keep = |t: &str| {
                t.lines()
                    .filter(|l| !l.starts_with('#'))
                    .map(str::to_string)
                    .collect::<Vec<_>>()
            };
            let plain_text = std::fs::read_to_string(&plain).unwrap();
            assert_eq!(
                keep(&String::from_utf8_lossy(&out.stdout)),
                keep(&plain_text)
            );
        }
        _ => common::skip::skip(
            "the zstd tool reads a .csv.zst log",
            "the zstd tool is not installed either",
            common::skip::Need::Host,
        ),
    }
}

/// The front ends take compressed logs as they take plain ones: a sweep with
/// `logging.compression = "zstd"` writes its points' logs as `.csv.zst`, `replay --batch`
/// recomputes a point's summary from one, and `report` draws it under the log's own stem
/// (`point-0001_…`, not `point-0001.csv_…`).
#[test]
fn sweep_replay_and_report_take_compressed_logs() {
    let dir = Scratch::new("zst-front-ends");
    let (logs, out, figs) = (dir.path("logs"), dir.path("sweep"), dir.path("figs"));
    run_ok(
        ppybench()
            .args(["sweep", "--seeds", "1..2", "--controllers", "adaptive"])
            .args(["--set", "experiment.duration_s=3", "--set"])
            .arg("logging.compression=\"zstd\"")
            .arg("--log-dir")
            .arg(&logs)
            .arg("--out")
            .arg(&out),
    );
    let mut names: Vec<String> = std::fs::read_dir(&logs)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, ["point-0001.csv.zst", "point-0002.csv.zst"]);
    let log = logs.join("point-0001.csv.zst");
    let magic = std::fs::read(&log).unwrap();
    assert_eq!(magic[..4], [0x28, 0xb5, 0x2f, 0xfd], "not a zstd stream");
    let replayed = run_ok(ppybench().args(["replay", "--batch"]).arg(&log));
    assert!(
        common::stdout(&replayed).contains("final T"),
        "{}",
        common::stdout(&replayed)
    );
    run_ok(ppybench().arg("report").arg(&log).arg("--out").arg(&figs));
    for fig in [
        "point-0001_tracking_end.svg",
        "point-0001_tracking_start.png",
    ] {
        assert!(figs.join(fig).exists(), "no {fig}");
    }
}
