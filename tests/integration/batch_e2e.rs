//! `ppybench --batch` end to end: every controller, the log, the summary, --fail-if, signals.

use crate::common;

use common::{assert_has, ppybench, run_ok, stderr, stdout, Scratch};
use ppybench::experiment::log::LogReader;
use ppybench::experiment::stop::StopReason;

#[test]
fn short_batch_run_per_controller_logs_every_sample() {
    let dir = Scratch::new("batch-ctl");
    for controller in ["adaptive", "pid", "fixed-mf"] {
        let log = dir.path(&format!("{controller}.csv"));
        let sum = dir.path(&format!("{controller}.json"));
        let out = ppybench()
            .args(["--batch", "--profile", "batch-one", "--duration", "30s"])
            .args(["--controller", controller, "--log"])
            .arg(&log)
            .arg("--summary")
            .arg(&sum)
            .output()
            .unwrap();
        assert!(out.status.success(), "{controller}: {}", stderr(&out));
        assert_has(&stdout(&out), "e_a [%]");
        let s = common::json(&sum);
        for key in [
            "profile",
            "controller",
            "samples",
            "wall_s",
            "checkpoints",
            "saturated_samples",
            "dropped_samples",
            "above_warn_s",
            "stop_reason",
        ] {
            assert!(
                s.get(key).is_some(),
                "{controller}: summary lacks {key}: {s}"
            );
        }
        assert_eq!(s["controller"], controller);
        assert_eq!(s["samples"], 30_000);
        assert_eq!(s["stop_reason"], "completed");
        let cps = s["checkpoints"].as_array().unwrap();
        assert!(!cps.is_empty());
        for key in ["t_h", "e_a", "e_m", "v_max", "v_rms"] {
            assert!(cps[0].get(key).is_some(), "{key}");
        }

        let mut r = LogReader::open(&log, false).unwrap();
        let mut rows = 0u64;
        let mut last_t = -1.0;
        while let Some(rec) = r.next_record().unwrap() {
            assert!(rec.t_s > last_t);
            last_t = rec.t_s;
            rows += 1;
        }
        assert_eq!(rows, 30_000);
        let footer = r.footer().expect("footer");
        assert_eq!(footer.samples, 30_000);
        assert_eq!(footer.stop_reason, StopReason::Completed);
        let cols = r.columns().join(",");
        assert!(
            cols.starts_with("t_s,r_mm,ym_mm,y_mm")
                && cols.contains("v_V,a1,a2,b1,b2")
                && cols.ends_with("flags"),
            "{cols}"
        );
        assert!(r.header().profile_toml.contains("[controller]"));
        if controller == "fixed-mf" {
            // Without a θ file it identified the plant first, and says so in the header.
            let source = r.header().extra.iter().find(|(k, _)| k == "theta_source");
            assert!(
                source.is_some_and(|(_, v)| v.starts_with("identified before the run")),
                "{:?}",
                r.header().extra
            );
        }

        // A generic CSV reader that skips `#` lines (pandas' comment='#') reads it as is.
        let mut generic = csv::ReaderBuilder::new()
            .comment(Some(b'#'))
            .from_path(&log)
            .unwrap();
        let names = generic.headers().unwrap().clone();
        assert_eq!(names.len(), 12, "{names:?}");
        let mut n = 0;
        for row in generic.records() {
            let row = row.unwrap();
            assert_eq!(row.len(), names.len());
            for cell in row.iter() {
                assert!(cell.parse::<f64>().is_ok(), "cell '{cell}' is not a number");
            }
            n += 1;
        }
        assert_eq!(n, 30_000);
    }
}

#[test]
fn adaptive_tracks_in_a_short_run() {
    let dir = Scratch::new("batch-track");
    let sum = dir.path("s.json");
    run_ok(
        ppybench()
            .args([
                "--batch",
                "--profile",
                "batch-one",
                "--duration",
                "300s",
                "--no-log",
                "--summary",
            ])
            .arg(&sum),
    );
    let s = common::json(&sum);
    let last = s["checkpoints"].as_array().unwrap().last().unwrap().clone();
    // The window that ends the 5-minute run: the regulator has converged.
    assert!(last["e_a"].as_f64().unwrap() < 0.10, "{s}");
}

#[test]
fn fail_if_sets_the_exit_code() {
    let fail_if = |expr: &str| {
        ppybench()
            .args([
                "--batch",
                "--duration",
                "20s",
                "--no-log",
                "--fail-if",
                expr,
            ])
            .output()
            .unwrap()
    };
    let out = fail_if("e_a>0");
    assert_eq!(out.status.code(), Some(3), "{}", stderr(&out));
    assert_has(&stderr(&out), "--fail-if 'e_a>0' holds");
    let out = fail_if("e_a>100");
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let out = fail_if("e_q>1");
    assert_eq!(out.status.code(), Some(2));
    assert_has(&stderr(&out), "QUANTITY OP NUMBER");
}

#[test]
fn bad_arguments_give_one_clear_line() {
    let out = ppybench()
        .args(["--batch", "--duration", "4 parsecs"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert_has(&stderr(&out), "100s");
    let out = ppybench()
        .args(["--batch", "--profile", "nope", "--no-log"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert_has(&stderr(&out), "nope");
    assert!(!stderr(&out).contains("panicked"));
}

/// Issue 27: a duration's unit as a word, typed as one argument or two (`--duration 2 sec`),
/// is the duration; a unit it does not know is refused with the forms it takes.
#[test]
fn a_duration_takes_its_unit_as_a_word_too() {
    let dir = Scratch::new("batch-duration-words");
    for (i, words) in [&["2", "sec"][..], &["2 sec"], &["2seconds"]]
        .iter()
        .enumerate()
    {
        let sum = dir.path(&format!("{i}.json"));
        let out = ppybench()
            .args(["--batch", "--no-log", "--duration"])
            .args(*words)
            .arg("--summary")
            .arg(&sum)
            .output()
            .unwrap();
        assert!(out.status.success(), "{words:?}: {}", stderr(&out));
        assert_eq!(common::json(&sum)["samples"], 2000, "{words:?}");
    }
    let out = ppybench()
        .args(["--batch", "--no-log", "--duration", "4", "fortnights"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let out = ppybench()
        .args(["--batch", "--no-log", "--duration", "4 fortnights"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    for form in ["unknown unit 'fortnights'", "4 hours", "90 min", "4hr"] {
        assert_has(&stderr(&out), form);
    }
}

#[test]
fn sigterm_and_sigquit_stop_cleanly_with_the_footer() {
    // SIGQUIT killed at once by default: no 0 V, no footer.
    for (signal, code, name) in [("-TERM", 143, "SIGTERM"), ("-QUIT", 131, "SIGQUIT")] {
        let dir = Scratch::new(&format!("batch-{name}"));
        let log = dir.path("run.csv");
        let child = ppybench()
            .args(["--batch", "--speed", "1", "--duration", "10m", "--log"])
            .arg(&log)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        common::wait_for_rows(&log, 200);
        let pid = child.id().to_string();
        std::process::Command::new("kill")
            .args([signal, &pid])
            .status()
            .unwrap();
        let out = child.wait_with_output().unwrap();
        assert_eq!(out.status.code(), Some(code), "{name}: {}", stderr(&out));
        let f = common::read_log(&log).0.expect("footer after the signal");
        assert!(
            f.stop_reason.to_string().contains(name),
            "{}",
            f.stop_reason
        );
    }
}

#[test]
fn sighup_does_not_stop_a_batch_run() {
    // What a dropped SSH session sends: the run completes, with its footer and summary.
    let dir = Scratch::new("batch-hup");
    let (log, sum) = (dir.path("run.csv"), dir.path("run.json"));
    let child = ppybench()
        .args(["--batch", "--speed", "10", "--duration", "4s", "--log"])
        .arg(&log)
        .arg("--summary")
        .arg(&sum)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    common::wait_for_rows(&log, 200);
    std::process::Command::new("kill")
        .args(["-HUP", &child.id().to_string()])
        .status()
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "{:?}: {}", out.status, stderr(&out));
    assert_has(&stdout(&out), "stop: completed");
    let (footer, rows) = common::read_log(&log);
    assert_eq!(footer.expect("footer").stop_reason, StopReason::Completed);
    assert_eq!(rows, 4000);
    assert_eq!(common::json(&sum)["stop_reason"], "completed");
}

#[test]
fn sigkill_leaves_a_log_whose_complete_rows_parse() {
    let dir = Scratch::new("batch-kill");
    let log = dir.path("run.csv");
    let mut child = ppybench()
        .args(["--batch", "--speed", "1", "--duration", "10m", "--log"])
        .arg(&log)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    common::wait_for_rows(&log, 500);
    std::thread::sleep(std::time::Duration::from_millis(1200));
    child.kill().unwrap();
    child.wait().unwrap();
    let (footer, rows) = common::read_log(&log);
    assert!(rows >= 500, "{rows}");
    assert!(footer.is_none());
}

/// The AVX paths (the plant's mode loop, the loop compiled for AVX) give the same log, row for
/// row and bit for bit, as the baseline paths (forced with PPYBENCH_NO_AVX). On a CPU without
/// AVX both runs take the baseline and the test only checks determinism.
#[test]
fn avx_and_baseline_paths_log_the_same_rows() {
    let dir = Scratch::new("avx-rows");
    let rows = |path: &std::path::Path| -> Vec<String> {
        std::fs::read_to_string(path)
            .unwrap()
            .lines()
            .filter(|l| !l.starts_with('#'))
            .map(str::to_string)
            .collect()
    };
    for controller in ["adaptive", "pid"] {
        let mut logs = Vec::new();
        for no_avx in [false, true] {
            let log = dir.path(&format!("{controller}-{no_avx}.csv"));
            let mut cmd = ppybench();
            cmd.args([
                "--batch",
                "--profile",
                "batch-one",
                "--controller",
                controller,
            ])
            .args(["--duration", "90s", "--log"])
            .arg(&log);
            if no_avx {
                cmd.env("PPYBENCH_NO_AVX", "1");
            }
            let out = cmd.output().unwrap();
            assert!(out.status.success(), "{}", stderr(&out));
            logs.push(rows(&log));
        }
        assert_eq!(
            logs[0].len(),
            90_001,
            "{controller}: header row and 90 000 samples"
        );
        if let Some(i) = (0..logs[0].len()).find(|&i| logs[0][i] != logs[1][i]) {
            panic!(
                "{controller}: row {i} differs:\n  {}\n  {}",
                logs[0][i], logs[1][i]
            );
        }
    }
}

#[test]
fn no_run_writes_over_a_file_it_reads_or_an_existing_log() {
    let dir = Scratch::new("batch-clobber");
    let log = common::record_log(&dir, "run.csv", "2s");
    let before = std::fs::read(&log).unwrap();
    let profile = dir.path("p.toml");
    std::fs::write(&profile, "name = \"p\"\n").unwrap();
    let fresh = dir.path("new.csv");
    let cases: Vec<(Vec<std::ffi::OsString>, &str)> = vec![
        (
            vec!["--batch".into(), "--log".into(), log.clone().into()],
            "pass --force",
        ),
        (
            vec![
                "--batch".into(),
                "--log".into(),
                fresh.clone().into(),
                "--summary".into(),
                fresh.clone().into(),
            ],
            "same file",
        ),
        (
            vec![
                "--batch".into(),
                "--profile".into(),
                profile.clone().into(),
                "--log".into(),
                profile.clone().into(),
            ],
            "the profile this command reads",
        ),
        (
            vec![
                "replay".into(),
                "--batch".into(),
                log.clone().into(),
                "--summary".into(),
                log.clone().into(),
            ],
            "the log this command reads",
        ),
    ];
    for (args, want) in cases {
        let out = ppybench().args(&args).output().unwrap();
        assert_eq!(out.status.code(), Some(2), "{args:?}: {}", stderr(&out));
        assert_has(&stderr(&out), want);
    }
    assert_eq!(std::fs::read(&log).unwrap(), before, "the log was touched");
    assert_eq!(std::fs::read_to_string(&profile).unwrap(), "name = \"p\"\n");
    assert!(!fresh.exists());
    // --force replaces a log on purpose.
    run_ok(
        ppybench()
            .args(["--batch", "--duration", "1s", "--force", "--log"])
            .arg(&log),
    );
    assert_ne!(std::fs::read(&log).unwrap(), before);
}

#[test]
fn a_frame_rate_the_tui_cannot_keep_is_refused_naming_fps() {
    // `--fps nan` panicked in the frame timer, with the control thread and its 0 V with it.
    for bad in ["nan", "0", "-1", "inf", "1e9", "abc"] {
        for cmd in [
            vec!["--fps", bad, "--no-log"],
            vec!["replay", "x.csv", "--fps", bad],
        ] {
            let out = ppybench().args(&cmd).output().unwrap();
            assert_eq!(out.status.code(), Some(2), "{cmd:?}");
            assert_has(&stderr(&out), "--fps");
        }
    }
}

#[test]
fn checkpoints_closer_than_a_sample_are_refused_not_spun_on() {
    // Validated in seconds, these once spun at 100 % CPU with growing memory, deaf to Ctrl-C.
    let out = common::output_within(
        ppybench().args([
            "--batch",
            "--no-log",
            "--duration",
            "10s",
            "--set",
            "experiment.checkpoint_every_s=1e-10",
            "--set",
            "experiment.metric_window_s=1e-7",
        ]),
        30,
    );
    assert!(!out.status.success());
    // Now below its range (issue 20, U4); a spacing within the range but under one sample of
    // a slow plant is still refused by the metrics' own check.
    assert_has(
        &stderr(&out),
        "experiment.metric_window_s: must be within 0.001 … 1e6 s",
    );
    let out = common::output_within(
        ppybench().args([
            "--batch",
            "--no-log",
            "--duration",
            "10s",
            "--set",
            "plant.sample_rate_hz=10",
            "--set",
            "experiment.output_filter_hz=1",
            "--set",
            "experiment.checkpoint_every_s=0.01",
            "--set",
            "experiment.metric_window_s=0.01",
        ]),
        30,
    );
    assert!(!out.status.success());
    assert_has(&stderr(&out), "at least one sample");
}

/// A window of 10⁶ s at 1 kHz (within the key's range) grew the run's memory by 110 MB/s until
/// the allocator aborted it, its log without a footer (an audit): a window holds at most 2²⁴
/// samples, refused before anything runs, and one longer than the run is held to the run.
#[test]
fn a_window_of_more_samples_than_memory_keeps_is_refused_before_the_run() {
    let dir = Scratch::new("window-memory");
    let log = dir.path("run.csv");
    let out = common::output_within(
        ppybench()
            .args(["--batch", "--duration", "1e6s", "--log"])
            .arg(&log)
            .args(["--set", "experiment.metric_window_s=1e6"]),
        30,
    );
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert_has(&stderr(&out), "holds 1e9 samples, more than the 16777216");
    assert_has(&stderr(&out), "make it at most 16777.216 s");
    assert!(!log.exists());
    let out = common::output_within(
        ppybench().args([
            "--batch",
            "--no-log",
            "--duration",
            "2s",
            "--set",
            "experiment.metric_window_s=1e6",
        ]),
        30,
    );
    assert!(out.status.success(), "{}", stderr(&out));
}

/// Issue 20, U6: `--theta` was silently ignored by the adaptive and PID controllers; it is a
/// bad argument naming `--theta` and fixed-mf (before the θ file is read or anything runs).
/// A θ file is opened by the name given, whatever it holds: the name went into the profile as
/// Rust's `{:?}` writes it, so an ESC in it became the six characters `\u{1b}` and the file
/// was not found (an audit).
#[test]
fn a_theta_file_is_found_by_any_name() {
    let dir = Scratch::new("theta-names");
    for name in ["t\u{1b}[31m.toml", "q\"u\\ote.toml", "tab\there é.toml"] {
        let theta = dir.path(name);
        std::fs::write(&theta, "a1 = 4.2\na2 = 1.46\nb1 = 2.29\nb2 = 6.27\n").unwrap();
        let out = ppybench()
            .args([
                "--batch",
                "--no-log",
                "--duration",
                "1s",
                "-c",
                "fixed-mf",
                "--theta",
            ])
            .arg(&theta)
            .output()
            .unwrap();
        assert!(out.status.success(), "{name:?}: {}", stderr(&out));
    }
}

#[test]
fn theta_with_another_controller_is_a_bad_argument() {
    let dir = Scratch::new("theta-arg");
    let theta = dir.path("theta.toml");
    std::fs::write(&theta, "a1 = 4.2\na2 = 1.46\nb1 = 2.29\nb2 = 6.27\n").unwrap();
    for controller in [None, Some("adaptive"), Some("pid")] {
        let mut cmd = ppybench();
        cmd.args(["--batch", "--no-log", "--duration", "1s", "--theta"])
            .arg(&theta);
        if let Some(c) = controller {
            cmd.args(["--controller", c]);
        }
        let out = cmd.output().unwrap();
        assert_eq!(
            out.status.code(),
            Some(2),
            "{controller:?}: {}",
            stderr(&out)
        );
        assert_has(
            &stderr(&out),
            "--theta applies to --controller fixed-mf only",
        );
    }
    // With fixed-mf it is read, and its range checked (a1 = 1e300 was accepted).
    std::fs::write(&theta, "a1 = 1e300\na2 = 1e9\nb1 = 2.29\nb2 = 1e-300\n").unwrap();
    let out = ppybench()
        .args([
            "--batch",
            "--no-log",
            "--duration",
            "1s",
            "--controller",
            "fixed-mf",
            "--theta",
        ])
        .arg(&theta)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert_has(
        &stderr(&out),
        "theta.toml:1: a1 must be within 1e-8 … 1e7 1/s (got 1e300)",
    );
}

#[test]
fn bad_speeds_and_durations_are_bad_arguments_naming_the_option() {
    // They exited 1 as "--set: experiment.speed", or as clap's "unexpected argument '-1'".
    for (option, value) in [
        ("--speed", "-1"),
        ("--speed", "0"),
        ("--speed", "abc"),
        ("--speed", "nan"),
        ("--speed", "1e7"),
        ("--duration", "-1s"),
        ("--duration", "1e308h"),
        ("--duration", "1e-322ms"),
    ] {
        let out = ppybench()
            .args(["--batch", "--no-log", option, value])
            .output()
            .unwrap();
        assert_eq!(
            out.status.code(),
            Some(2),
            "{option} {value}: {}",
            stderr(&out)
        );
        assert_has(&stderr(&out), &format!("for '{option} "));
    }
}

/// What a run that lost its log `log` must show: stopped early (exit 1) on `log write failed`,
/// the file and the error named in the table, on stderr and in the summary (on another disk),
/// and a log (read from `copy`) whose rows all read, with its footer in the room the cut rows
/// left.
fn check_stopped_on_the_log(
    out: &std::process::Output,
    log: &std::path::Path,
    copy: &std::path::Path,
    sum: &std::path::Path,
    error: &str,
) {
    let planned = 600_000;
    assert_eq!(out.status.code(), Some(1), "{}", stderr(out));
    let want = format!("log write failed: {}: {error}", log.display());
    assert_has(&stdout(out), &format!("stop: {want}"));
    assert_has(&stderr(out), &format!("run stopped early: {want}"));
    let s = common::json(sum);
    let reason = s["stop_reason"].as_str().unwrap();
    assert!(reason.starts_with(&want), "{reason}");
    // Stopped within a few writer queues of the failure, not at the end of the 10 minutes.
    let samples = s["samples"].as_u64().unwrap();
    assert!(samples < planned / 3, "{samples} of {planned} samples run");
    assert_eq!(s["log"].as_str(), Some(log.to_str().unwrap()));
    let (footer, rows) = common::read_log(copy);
    assert!(
        rows > 1000 && rows <= samples,
        "{rows} rows of {samples} samples"
    );
    let footer = footer.expect("the footer");
    assert_eq!(footer.stop_reason, StopReason::parse(reason));
    assert_eq!(footer.samples, samples);
}

/// Issue 20, D1: a log that cannot grow (here the file size limit, `ulimit -f`: EFBIG, which
/// any user can set) stops the run at once, safely, with the reason everywhere. The run went
/// on to its end unrecorded (or the process died of SIGXFSZ) before.
#[test]
fn a_log_that_reaches_the_file_size_limit_stops_the_run_safely() {
    reaches_the_file_size_limit("rt.csv");
}

/// D1 for a compressed log: its footer follows the last whole zstd frame (the stream still
/// decodes, its checksums hold), cut back on EFBIG like a plain log's rows.
#[test]
fn a_compressed_log_that_reaches_the_file_size_limit_stops_the_run_safely() {
    reaches_the_file_size_limit("rt.csv.zst");
}

#[allow(unsafe_code)] // setrlimit in the child between fork and exec
fn reaches_the_file_size_limit(name: &str) {
    use std::os::unix::process::CommandExt;
    const LIMIT: u64 = 2_000_000;
    let dir = Scratch::new(&format!("d1-fsize-{name}"));
    let (log, sum) = (dir.path(name), dir.path("s.json"));
    let mut cmd = ppybench();
    cmd.args(["--batch", "--duration", "10m", "--log"])
        .arg(&log)
        .arg("--summary")
        .arg(&sum);
    // SAFETY: between fork and exec only setrlimit, which is async-signal-safe, on a struct
    // of the closure's own.
    unsafe {
        cmd.pre_exec(|| {
            let lim = libc::rlimit {
                rlim_cur: LIMIT,
                rlim_max: LIMIT,
            };
            if libc::setrlimit(libc::RLIMIT_FSIZE, &lim) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let out = common::output_within(&mut cmd, 120);
    assert!(std::fs::metadata(&log).unwrap().len() <= LIMIT);
    check_stopped_on_the_log(&out, &log, &log, &sum, "File too large");
    if name.ends_with(".zst") {
        // Whole frames only: the zstd tool decodes it to the end, checksums and all.
        if let Ok(z) = std::process::Command::new("zstd")
            .args(["-t", "-q"])
            .arg(&log)
            .output()
        {
            assert!(z.status.success(), "{}", String::from_utf8_lossy(&z.stderr));
        }
    }
}

/// Issue 20, D1 as the audit found it: a full file system, a 2 MB tmpfs mounted in a mount
/// namespace of the run's own (no root needed, nothing left behind; the log is copied out
/// before the namespace goes). Skipped where user namespaces are not allowed.
#[test]
fn a_full_disk_stops_the_run_safely_and_the_summary_elsewhere_survives() {
    let dir = Scratch::new("d1-tmpfs");
    let full = dir.path("full");
    std::fs::create_dir_all(&full).unwrap();
    let (log, copy, sum) = (
        full.join("rt.csv"),
        dir.path("copy.csv"),
        dir.path("s.json"),
    );
    // Room for the run's 57 MB when it starts (a warning: more than half); then another
    // process fills the disk under it.
    let Some(mount) = common::tmpfs_mount(&full, "64m", "batch_e2e full disk") else {
        return;
    };
    // $0 the mount point, $1 the log, $2 its copy, then the command.
    let script = format!(
        "{mount} || exit 99; log=$1 copy=$2; shift 2; \"$@\" & pid=$!; sleep 1; \
         dd if=/dev/zero of=\"$0/filler\" bs=1M 2>/dev/null; wait $pid; rc=$?; \
         rm -f \"$0/filler\"; cp \"$log\" \"$copy\"; exit $rc"
    );
    let mut cmd = std::process::Command::new("unshare");
    cmd.env("NO_COLOR", "1")
        .env("XDG_RUNTIME_DIR", common::runtime_dir())
        .args(["-rm", "sh", "-c", &script])
        .arg(&full)
        .arg(&log)
        .arg(&copy)
        .arg(crate::common::binary())
        .args(["--batch", "--speed", "20", "--duration", "10m", "--log"])
        .arg(&log)
        .arg("--summary")
        .arg(&sum);
    let out = common::output_within(&mut cmd, 120);
    assert_has(&stderr(&out), "more than half of it");
    check_stopped_on_the_log(&out, &log, &copy, &sum, "No space left on device");
}

/// A log that cannot fit on its filesystem is refused before anything is written, with the
/// figures and the options that fit.
#[test]
fn a_log_that_cannot_fit_is_refused_before_the_run() {
    let dir = Scratch::new("room-tmpfs");
    let full = dir.path("full");
    std::fs::create_dir_all(&full).unwrap();
    let log = full.join("run.csv");
    let Some(mount) = common::tmpfs_mount(&full, "2m", "a log that cannot fit") else {
        return;
    };
    // $0 the mount point, then the command; what is on the tmpfs afterwards is printed.
    let script = format!("{mount} || exit 99; \"$@\"; rc=$?; ls -A \"$0\"; exit $rc");
    let mut cmd = std::process::Command::new("unshare");
    cmd.env("NO_COLOR", "1")
        .env("XDG_RUNTIME_DIR", common::runtime_dir())
        .args(["-rm", "sh", "-c", &script])
        .arg(&full)
        .arg(crate::common::binary())
        .args(["--batch", "--duration", "4h", "--log"])
        .arg(&log);
    let out = common::output_within(&mut cmd, 60);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    let err = stderr(&out);
    for want in ["takes about 1.38 GB", "cannot fit", ".csv.zst", "--no-log"] {
        assert_has(&err, want);
    }
    assert_eq!(stdout(&out).trim(), "", "something was written");
}

/// The plant keys left out of a resolved profile at their defaults are keys for `--set` too:
/// `--realtime` (which is `--set plant.realtime=true`) and `--set plant.max_missing_run=…`
/// were refused as unknown keys once `--set` checked keys; `plant.max_missing_fraction` has
/// its range.
#[test]
fn the_plant_keys_a_resolved_profile_leaves_out_can_be_set() {
    for args in [
        &["--realtime"][..],
        &["--set", "plant.max_missing_run=3"][..],
        &["--set", "plant.max_missing_fraction=0.2"][..],
    ] {
        let out = ppybench()
            .args(["--batch", "--no-log", "--duration", "0.1s"])
            .args(args)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(0), "{args:?}: {}", stderr(&out));
    }
    let out = ppybench()
        .args(["--batch", "--no-log", "--duration", "0.1s"])
        .args(["--set", "plant.max_missing_fraction=2"])
        .output()
        .unwrap();
    // Refused as any --set out of range is (exit 2, naming the argument and the key).
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert_has(
        &stderr(&out),
        "--set 'plant.max_missing_fraction=2': plant.max_missing_fraction: must be within 0 … 1 (got 2)",
    );
}

/// Issue 20: `identify --log F` truncated an existing F. Like every other command it refuses
/// an existing log without `--force`, never writes over the profile it reads, and replaces
/// `--out` only if it is a θ file (it rewrites its own).
#[test]
fn identify_writes_over_no_log_without_force_and_no_file_but_a_theta_file() {
    let dir = Scratch::new("identify-force");
    let (theta, log) = (dir.path("theta.toml"), dir.path("id.csv"));
    let precious = "t_s,precious\n1,2\n";
    std::fs::write(&log, precious).unwrap();
    let identify = |extra: &[&str], out: &std::path::Path| {
        ppybench()
            .args([
                "identify",
                "--profile",
                "batch-one",
                "--duration",
                "20s",
                "--out",
            ])
            .arg(out)
            .arg("--log")
            .arg(&log)
            .args(extra)
            .output()
            .unwrap()
    };
    let out = identify(&[], &theta);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert_has(
        &stderr(&out),
        &format!("--log {} exists: pass --force", log.display()),
    );
    assert_eq!(std::fs::read_to_string(&log).unwrap(), precious);
    assert!(!theta.exists());
    // With --force: the log is replaced, the θ file written; again, the θ file is rewritten.
    for _ in 0..2 {
        let out = identify(&["--force"], &theta);
        assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    }
    assert!(std::fs::read_to_string(&log)
        .unwrap()
        .starts_with("# ppybench"));
    assert!(ppybench::control::identify::read_theta_file(&theta).is_ok());
    // Anything else as --out, and the profile it reads as --log: refused, even with --force.
    let other = dir.path("notes.toml");
    std::fs::write(&other, "my = 'notes'\n").unwrap();
    let out = identify(&["--force"], &other);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert_has(&stderr(&out), "is not a θ file");
    assert_eq!(std::fs::read_to_string(&other).unwrap(), "my = 'notes'\n");
    let profile = dir.path("p.toml");
    std::fs::write(&profile, "name = \"mine\"\n").unwrap();
    let out = ppybench()
        .args(["identify", "--force", "--profile"])
        .arg(&profile)
        .arg("--out")
        .arg(&theta)
        .arg("--log")
        .arg(&profile)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert_has(&stderr(&out), "is the profile this command reads");
    assert_eq!(
        std::fs::read_to_string(&profile).unwrap(),
        "name = \"mine\"\n"
    );
}
