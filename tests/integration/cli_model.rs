//! `ppybench model` end to end: the binary prints the paper's numbers and writes Fig. 5/6 data.

use crate::common;

use std::process::Command;

fn ppybench() -> Command {
    Command::new(crate::common::binary())
}

#[test]
fn model_json_has_the_paper_numbers() {
    let out = ppybench().args(["model", "--json"]).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let a = v["a_prime"].as_array().unwrap();
    let close = |x: &serde_json::Value, want: f64| (x.as_f64().unwrap() / want - 1.0).abs() < 0.01;
    assert!(
        close(&a[0], 2.32e3) && close(&a[1], 9.79e3) && close(&a[2], 3.38e3),
        "{v}"
    );
    let p = v["poles"].as_array().unwrap();
    assert!(
        close(&p[0], -0.38) && close(&p[1], -2319.0) && close(&p[2], -3.84),
        "{v}"
    );
}

#[test]
fn model_writes_bode_and_ratio_csv() {
    let dir = std::env::temp_dir().join(format!("ppybench-model-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bode = dir.join("bode.csv");
    let ratio = dir.join("ratio.csv");
    let out = ppybench()
        .args(["model", "--bode"])
        .arg(&bode)
        .arg("--ratio")
        .arg(&ratio)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&bode).unwrap();
    let rows: Vec<&str> = text.lines().filter(|l| !l.starts_with('#')).collect();
    assert!(rows[0].starts_with("freq_hz,"), "{}", rows[0]);
    assert_eq!(rows.len(), 602);
    let text = std::fs::read_to_string(&ratio).unwrap();
    assert!(text.lines().filter(|l| !l.starts_with('#')).count() > 100);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn model_bad_profile_fails_with_a_clear_error() {
    let dir = std::env::temp_dir().join(format!("ppybench-badp-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("bad.toml");
    std::fs::write(&file, "[actuator]\nd_m2_per_s = -2e-10\n").unwrap();
    let out = ppybench()
        .args(["model", "--profile"])
        .arg(&file)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("bad.toml") && err.contains("actuator.d_m2_per_s"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_closed_stdout_pipe_is_no_panic_and_loses_no_file() {
    // `ppybench model | true`: Rust's print! panicked on the broken pipe; a batch run lost its
    // --summary that way. The reader here is gone before ppybench has started.
    let dir = common::Scratch::new("broken-pipe");
    let summary = dir.path("s.json");
    let bin = common::binary();
    for args in [
        "model".to_string(),
        format!(
            "--batch --no-log --duration 10s --summary {}",
            summary.display()
        ),
    ] {
        let out = std::process::Command::new("bash")
            .arg("-c")
            .arg(format!(
                "\"$0\" {args} | bash -c 'exec 0<&-'; echo \"rc=${{PIPESTATUS[0]}}\" >&2"
            ))
            .arg(&bin)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!err.contains("panicked"), "{args}: {err}");
        assert!(err.contains("rc=0"), "{args}: {err}");
    }
    assert!(summary.exists());
    // Any other failure to write is an error that says where.
    let out = common::ppybench()
        .arg("model")
        .stdout(std::fs::File::create("/dev/full").unwrap())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    common::assert_has(&common::stderr(&out), "writing to standard output");
    // --help and --version too (clap's own print took a full disk as done, exit 0).
    for flag in ["--help", "--version"] {
        let out = common::ppybench()
            .arg(flag)
            .stdout(std::fs::File::create("/dev/full").unwrap())
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(1), "{flag}");
        common::assert_has(&common::stderr(&out), "writing to standard output");
    }
}

/// Issue 20, U10: a CSV that cannot be written names the file (it said only "No space left on
/// device"), and (issue 25) leaves no partial file. A device such as /dev/full is refused
/// before it is opened (exit 2): only regular files are written.
#[test]
#[allow(unsafe_code)] // setrlimit in the child between fork and exec
fn model_csv_write_errors_name_the_file() {
    use std::os::unix::process::CommandExt;
    if std::path::Path::new("/dev/full").exists() {
        for option in ["--bode", "--ratio"] {
            let out = ppybench()
                .args(["model", "--force", option, "/dev/full"])
                .output()
                .unwrap();
            assert_eq!(out.status.code(), Some(2), "{option}");
            let err = String::from_utf8_lossy(&out.stderr);
            assert!(
                err.contains("/dev/full exists and is a device"),
                "{option}: {err}"
            );
        }
    }
    // A write that fails (the file size limit, as a full disk): the error names the file.
    let dir = common::Scratch::new("model-efbig");
    for option in ["--bode", "--ratio"] {
        let file = dir.path(&format!("{}.csv", &option[2..]));
        let mut cmd = ppybench();
        cmd.args(["model", option]).arg(&file);
        // SAFETY: between fork and exec only signal and setrlimit, async-signal-safe, on a
        // local struct. SIGXFSZ ignored, so that the write fails (EFBIG) as on a full disk
        // instead of the signal ending the process (`model` installs no handler for it).
        unsafe {
            cmd.pre_exec(|| {
                libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
                let lim = libc::rlimit {
                    rlim_cur: 4096,
                    rlim_max: 4096,
                };
                if libc::setrlimit(libc::RLIMIT_FSIZE, &lim) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
        let out = cmd.output().unwrap();
        assert_eq!(out.status.code(), Some(1), "{option}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains(&format!("{option}: cannot write {}", file.display())),
            "{option}: {err}"
        );
        assert_eq!(std::fs::read_dir(&dir.0).unwrap().count(), 0, "{option}");
    }
}

/// Computed data never replaces a ppybench log, even with --force (`model --bode run.csv.zst
/// --force` left an experiment's log a Bode table, and export did the same; an audit), and a
/// figure refused is refused before any is drawn (`model --plot` wrote Fig. 5, then exit 2).
#[test]
fn data_never_replaces_a_log_and_figures_are_checked_before_any_is_drawn() {
    let dir = common::Scratch::new("model-over-a-log");
    for name in ["run.csv", "run.csv.zst"] {
        let log = common::record_log(&dir, name, "1s");
        let before = std::fs::read(&log).unwrap();
        let out = ppybench()
            .args(["model", "--force", "--bode"])
            .arg(&log)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{name}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains("is a ppybench log, which only a run may replace"),
            "{err}"
        );
        let out = ppybench()
            .args(["export", "--to", "csv", "--force", "--out"])
            .arg(&log)
            .arg(common::record_log(&dir, "other.csv", "1s"))
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{name}");
        assert!(String::from_utf8_lossy(&out.stderr).contains("is a ppybench log"));
        assert_eq!(std::fs::read(&log).unwrap(), before, "{name} was changed");
        std::fs::remove_file(dir.path("other.csv")).unwrap();
    }
    let figures = dir.path("figures");
    std::fs::create_dir_all(&figures).unwrap();
    std::os::unix::fs::symlink("/etc/hostname", figures.join("fig6_bode.svg")).unwrap();
    let out = ppybench()
        .args(["model", "--plot"])
        .arg(&figures)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("fig6_bode.svg"));
    let written: Vec<_> = std::fs::read_dir(&figures)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(written, ["fig6_bode.svg"], "drawn before the refusal");
}
