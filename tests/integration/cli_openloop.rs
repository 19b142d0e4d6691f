//! `ppybench openloop` end to end: the log it writes (the experiment log's format), its
//! summary, and its errors.

use std::f64::consts::PI;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn ppybench(args: &[&str]) -> Output {
    Command::new(crate::common::binary())
        .args(args)
        .output()
        .unwrap()
}

fn ok(out: &Output) -> String {
    assert!(
        out.status.success(),
        "status {:?}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout.clone()).unwrap()
}

fn temp_dir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("ppybench-openloop-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The experiment log's column row.
const LOG_COLUMNS: &str = ppybench::experiment::log::COLUMNS;

/// (header lines, column row, data rows as [t_s, v_V, yraw_mm], footer lines) of a log.
fn split(text: &str) -> (Vec<&str>, &str, Vec<[f64; 3]>, Vec<&str>) {
    let mut lines = text.lines();
    let header: Vec<&str> = lines.by_ref().take_while(|l| l.starts_with('#')).collect();
    let columns = text.lines().nth(header.len()).unwrap();
    let names: Vec<&str> = columns.split(',').collect();
    let at = |name: &str| names.iter().position(|n| *n == name).unwrap();
    let (t, v, y) = (at("t_s"), at("v_V"), at("yraw_mm"));
    let mut rows = Vec::new();
    let mut footer = Vec::new();
    for line in text.lines().skip(header.len() + 1) {
        if line.starts_with('#') {
            footer.push(line);
            continue;
        }
        let f: Vec<&str> = line.split(',').collect();
        assert_eq!(f.len(), names.len(), "{line}");
        let num = |i: usize| f[i].parse::<f64>().unwrap();
        rows.push([num(t), num(v), num(y)]);
    }
    (header, columns, rows, footer)
}

fn csv_run(path: &Path, extra: &[&str]) -> String {
    let mut args = vec![
        "openloop",
        "--input",
        "sine:0.3@0.5+step:0.1",
        "--duration",
        "2s",
        "--csv",
        path.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    ok(&ppybench(&args));
    std::fs::read_to_string(path).unwrap()
}

#[test]
fn openloop_writes_a_csv_with_header_rows_and_footer() {
    let dir = temp_dir("csv");
    let path = dir.join("run.csv");
    let text = csv_run(&path, &["--seed", "7"]);
    let (header, columns, rows, footer) = split(&text);
    let joined = header.join("\n");
    for want in [
        "# ppybench ",
        "# profile: batch-one",
        "# plant: sim trilayer",
        "# controller: open-loop excitation V(t) = sine:0.3@0.5+step:0.1 V",
        "# seed: 7",
        "# started_utc: 20",
        "sample_rate_hz = 1000.0",
    ] {
        assert!(joined.contains(want), "{want} missing from\n{joined}");
    }
    assert_eq!(columns, LOG_COLUMNS);
    assert_eq!(rows.len(), 2000);
    for want in ["# samples: 2000", "# stop_reason: completed"] {
        assert!(footer.contains(&want), "{want} missing from {footer:?}");
    }
    for (k, r) in rows.iter().enumerate() {
        let t = k as f64 / 1000.0;
        assert!((r[0] - t).abs() < 1e-9, "row {k}: t = {}", r[0]);
        let v = 0.3 * (2.0 * PI * 0.5 * t).sin() + 0.1;
        assert!(
            (r[1] - v).abs() <= 0.5e-4 + 1e-12,
            "row {k}: v = {} not {v}",
            r[1]
        );
        let q = r[2] / 0.005;
        assert!(
            (q - q.round()).abs() < 1e-6,
            "row {k}: y = {} is not quantised",
            r[2]
        );
    }
    assert!(
        rows[0][2].abs() <= 0.01,
        "the actuator starts at rest (but for noise)"
    );
    assert!(rows.last().unwrap()[2] > 0.1, "it bends");

    // The same seed gives the same samples; another seed other noise.
    let again = csv_run(&dir.join("again.csv"), &["--seed", "7"]);
    assert_eq!(split(&again).2, rows);
    let other = csv_run(&dir.join("other.csv"), &["--seed", "8"]);
    assert_ne!(split(&other).2, rows);
    // Ideal: no quantisation.
    let ideal = csv_run(&dir.join("ideal.csv"), &["--ideal"]);
    let (header, _, rows, _) = split(&ideal);
    assert!(
        header.iter().any(|l| l.contains("ideal (no drying")),
        "{header:?}"
    );
    assert!(rows
        .iter()
        .any(|r| ((r[2] / 0.005) - (r[2] / 0.005).round()).abs() > 0.05));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn openloop_summary_without_csv_and_csv_to_stdout() {
    let out = ok(&ppybench(&[
        "openloop",
        "--profile",
        "batch-one",
        "--input",
        "step:2.5",
        "--duration",
        "1.5s",
    ]));
    for want in ["1500 samples", "branches", "wall", "held at", "D = "] {
        assert!(out.contains(want), "{want} missing from\n{out}");
    }
    // 2.5 V is past the plant's own ±2 V range: every sample is held at it.
    assert!(
        out.contains("1500 samples held at the plant's range (±2 V)"),
        "{out}"
    );

    let out = ppybench(&[
        "openloop",
        "--input",
        "step:0.5",
        "--duration",
        "100ms",
        "--csv",
        "-",
    ]);
    let csv = ok(&out);
    let (_, columns, rows, _) = split(&csv);
    assert_eq!(columns, LOG_COLUMNS);
    assert_eq!(rows.len(), 100);
    assert!(String::from_utf8_lossy(&out.stderr).contains("100 samples"));
}

#[test]
fn openloop_bad_spec_or_duration_shows_the_accepted_forms() {
    for spec in ["ramp:1", "sine:1", "sine:0.5@x", ""] {
        let out = ppybench(&["openloop", "--input", spec, "--duration", "1s"]);
        assert!(!out.status.success(), "{spec} accepted");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains("accepted forms") && err.contains("sine:AMP@FREQ_HZ"),
            "{spec}: {err}"
        );
    }
    // Out of range, as identify's input: 1e308 Hz ran as NaN held at 0 V (an audit).
    for (spec, says) in [
        ("sine:1@1e308", "--input"),
        ("sine:1@1e308", "a frequency of 1e308 Hz exceeds 1000 Hz"),
        ("step:1e308+step:1e308", "exceeds 10 V"),
        (
            "sine:0.1@600",
            "a frequency of 600 Hz is not below half the sample rate (500 Hz",
        ),
    ] {
        let out = ppybench(&["openloop", "--input", spec, "--duration", "1s"]);
        assert_eq!(out.status.code(), Some(2), "{spec} accepted");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(says), "{spec}: {err}");
    }
    for dur in ["4d", "-1s", "soon"] {
        let out = ppybench(&["openloop", "--input", "step:0.1", "--duration", dur]);
        assert!(!out.status.success(), "{dur} accepted");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("500ms") && err.contains("4h"), "{dur}: {err}");
    }
    let out = ppybench(&[
        "openloop",
        "--profile",
        "nope",
        "--input",
        "step:0.1",
        "--duration",
        "1s",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("built-in profiles are"));
    // Like every log: an existing file is kept unless --force.
    let dir = temp_dir("existing");
    let kept = dir.join("kept.csv");
    std::fs::write(&kept, "precious\n").unwrap();
    let args = |force: bool| {
        let mut a = vec!["openloop", "--input", "step:0.1", "--duration", "10ms"];
        a.extend(["--csv", kept.to_str().unwrap()]);
        if force {
            a.push("--force");
        }
        ppybench(&a)
    };
    let out = args(false);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--force"));
    assert_eq!(std::fs::read_to_string(&kept).unwrap(), "precious\n");
    ok(&args(true));
    assert!(std::fs::read_to_string(&kept)
        .unwrap()
        .contains(LOG_COLUMNS));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn an_openloop_log_replays() {
    let dir = temp_dir("replay");
    let path = dir.join("run.csv");
    csv_run(&path, &[]);
    let out = ok(&ppybench(&["replay", "--batch", path.to_str().unwrap()]));
    assert!(out.contains("2000"), "{out}");
    std::fs::remove_dir_all(&dir).ok();
}
