//! `ppybench openloop` end to end: the CSV it writes, its summary, and its errors.

use std::f64::consts::PI;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn ppybench(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ppybench"))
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

/// (header lines, column row, data rows, footer lines) of a CSV log.
fn split(text: &str) -> (Vec<&str>, &str, Vec<[f64; 3]>, Vec<&str>) {
    let mut lines = text.lines();
    let header: Vec<&str> = lines.by_ref().take_while(|l| l.starts_with('#')).collect();
    let columns = text.lines().nth(header.len()).unwrap();
    let mut rows = Vec::new();
    let mut footer = Vec::new();
    for line in text.lines().skip(header.len() + 1) {
        if line.starts_with('#') {
            footer.push(line);
            continue;
        }
        let f: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
        assert_eq!(f.len(), 3, "{line}");
        rows.push([f[0], f[1], f[2]]);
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
        "# profile: typical",
        "# plant: sim trilayer",
        "# input: sine:0.3@0.5+step:0.1",
        "# seed: 7",
        "# start_utc: 20",
        "sample_rate_hz = 1000.0",
    ] {
        assert!(joined.contains(want), "{want} missing from\n{joined}");
    }
    assert_eq!(columns, "t_s,v_V,y_mm");
    assert_eq!(rows.len(), 2000);
    assert!(
        footer.iter().any(|l| l.contains("samples: 2000")),
        "{footer:?}"
    );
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
    assert!(header.contains(&"# ideal: true"));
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
    for want in ["1500 samples", "branches", "wall", "clamped", "D = "] {
        assert!(out.contains(want), "{want} missing from\n{out}");
    }
    // 2.5 V is past the plant's own ±2 V range: every sample after the first says so.
    assert!(out.contains("1499 samples clamped"), "{out}");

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
    assert_eq!(columns, "t_s,v_V,y_mm");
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
    let missing = temp_dir("missing").join("no-such-dir").join("x.csv");
    let out = ppybench(&[
        "openloop",
        "--input",
        "step:0.1",
        "--duration",
        "1s",
        "--csv",
        missing.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("cannot create"));
}
