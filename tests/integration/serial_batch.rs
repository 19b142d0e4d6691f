//! The serial path end to end through the binary: `ppybench emulate` on a pseudo-terminal and
//! `ppybench --batch --plant serial` against it — dropped samples flagged and counted, a stall
//! stopping the run safely with the reason in the log's footer and a non-zero exit.

use crate::common;

use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

use common::{assert_has, ppybench, run_ok, stderr, Scratch};
use ppybench::experiment::log::LogReader;
use ppybench::experiment::stop::StopReason;
use ppybench::plant::flags;

pub(crate) struct Emulator(Child);

impl Drop for Emulator {
    fn drop(&mut self) {
        let _ = std::process::Command::new("kill")
            .args(["-INT", &self.0.id().to_string()])
            .status();
        let _ = self.0.wait();
    }
}

pub(crate) fn emulate(link: &std::path::Path, extra: &[&str]) -> Emulator {
    let child = ppybench()
        .arg("emulate")
        .arg("--link")
        .arg(link)
        .args(extra)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while !link.exists() {
        assert!(t0.elapsed() < Duration::from_secs(10), "no emulator link");
        std::thread::sleep(Duration::from_millis(20));
    }
    Emulator(child)
}

#[test]
fn dropped_samples_are_flagged_and_counted() {
    let dir = Scratch::new("serial-drop");
    let link = dir.path("daq");
    let _emu = emulate(&link, &["--drop", "0.02"]);
    let log = dir.path("run.csv");
    let sum = dir.path("run.json");
    // Not a test of stalls: a starved machine's scheduling gap is not taken for one.
    run_ok(
        ppybench()
            .args(["--batch", "--plant", "serial", "--port"])
            .arg(&link)
            .args(["--set", "plant.stall_timeout_s=2"])
            .args(["--duration", "3s", "--log"])
            .arg(&log)
            .arg("--summary")
            .arg(&sum),
    );
    let s: serde_json::Value = common::json(&sum);
    let dropped = s["dropped_samples"].as_u64().unwrap();
    assert!(dropped > 10, "{s}");
    let mut r = LogReader::open(&log, false).unwrap();
    let mut missing = 0;
    while let Some(rec) = r.next_record().unwrap() {
        if rec.flags & flags::MISSING != 0 {
            assert!(rec.yraw_mm.is_nan(), "a missing sample was filled in");
            missing += 1;
        }
    }
    assert_eq!(missing, dropped);
    assert_eq!(r.footer().unwrap().dropped_samples, dropped);
}

#[test]
fn a_stall_stops_the_run_safely() {
    let dir = Scratch::new("serial-stall");
    let link = dir.path("daq");
    let _emu = emulate(&link, &["--stall-after", "1s"]);
    let log = dir.path("run.csv");
    let out = ppybench()
        .args(["--batch", "--plant", "serial", "--port"])
        .arg(&link)
        .args(["--duration", "30s", "--log"])
        .arg(&log)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert_has(&stderr(&out), "stall");
    let f = common::read_log(&log).0.expect("footer after a stall");
    assert!(
        matches!(f.stop_reason, StopReason::PlantStopped(_)),
        "{}",
        f.stop_reason
    );
    assert!(
        f.stop_reason.to_string().contains("stall"),
        "{}",
        f.stop_reason
    );
}

#[test]
fn nothing_answering_is_a_clear_error() {
    let dir = Scratch::new("serial-none");
    let out = ppybench()
        .args(["--batch", "--plant", "serial", "--no-log", "--port"])
        .arg(dir.path("no-such-port"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert_has(&stderr(&out), "no-such-port");
    assert!(!stderr(&out).contains("panicked"));
}

/// Issue 18, host bug 2: the host process paused (SIGSTOP) for 300 ms while the device kept
/// streaming. The samples wait in the OS buffer; a stall is declared only once every byte
/// already there has been read, so the run goes on (those samples answered late).
#[test]
fn a_host_pause_with_samples_waiting_is_not_a_stall() {
    let dir = Scratch::new("serial-pause");
    let link = dir.path("daq");
    let _emu = emulate(&link, &[]);
    let sum = dir.path("run.json");
    let log = dir.path("run.csv");
    let host = ppybench()
        .args(["--batch", "--plant", "serial", "--port"])
        .arg(&link)
        .args(["--duration", "3s", "--log"])
        .arg(&log)
        .arg("--summary")
        .arg(&sum)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Paused once it streams, not at a fixed time a slow start could miss.
    common::wait_for_rows(&log, 300);
    let clock = common::skip::Clock::watch();
    let pid = host.id().to_string();
    let kill = |sig: &str| {
        assert!(std::process::Command::new("kill")
            .args([sig, &pid])
            .status()
            .unwrap()
            .success())
    };
    kill("-STOP");
    std::thread::sleep(Duration::from_millis(300));
    kill("-CONT");
    let out = host.wait_with_output().unwrap();
    // A machine that withholds more than the stall timeout from the device side makes a real
    // stall, which the rule under test must report: then the run is not judged.
    if !clock.kept_time(
        "a_host_pause_with_samples_waiting_is_not_a_stall",
        "the run",
        Duration::from_millis(100),
    ) {
        return;
    }
    assert!(out.status.success(), "{}", stderr(&out));
    let s = common::json(&sum);
    assert_eq!(s["stop_reason"], "completed", "{s}");
    assert_eq!(s["dropped_samples"], 0, "{s}");
    // The samples that waited were answered late.
    assert!(s["late_answers"].as_u64().unwrap() >= 200, "{s}");
}

/// Issue 18, host bug 1, end to end: a sequence number 100 000 ahead stops the run at once,
/// blind, with the reason in the footer; no invented sample reaches the log.
#[test]
fn a_sequence_jump_stops_the_run_with_the_reason_in_the_footer() {
    let dir = Scratch::new("serial-jump");
    let link = dir.path("daq");
    let _emu = emulate(&link, &["--seq-jump", "1000:100000"]);
    let log = dir.path("run.csv");
    let t0 = Instant::now();
    let out = ppybench()
        .args(["--batch", "--plant", "serial", "--port"])
        .arg(&link)
        .args([
            "--set",
            "plant.stall_timeout_s=2",
            "--duration",
            "10s",
            "--log",
        ])
        .arg(&log)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert!(t0.elapsed() < Duration::from_secs(5), "{:?}", t0.elapsed());
    assert_has(&stderr(&out), "blind");
    let (footer, rows) = common::read_log(&log);
    let f = footer.expect("footer after a blind stop");
    let why = f.stop_reason.to_string();
    assert!(
        why.starts_with("plant stopped: blind: ") && why.contains("sequence number jumped"),
        "{why}"
    );
    assert_eq!(rows, 1000);
    assert_eq!(f.dropped_samples, 0);
}

/// Issue 18, host bug 4: the link's counters reach the summary JSON, the footer's
/// summary_json, the --batch table, and --fail-if.
#[test]
fn link_counters_reach_the_summary_the_footer_the_table_and_fail_if() {
    let dir = Scratch::new("serial-counters");
    let link = dir.path("daq");
    let _emu = emulate(&link, &["--corrupt", "0.02", "--drop", "0.01"]);
    let log = dir.path("run.csv");
    let sum = dir.path("run.json");
    let out = ppybench()
        .args(["--batch", "--plant", "serial", "--port"])
        .arg(&link)
        .args(["--set", "plant.stall_timeout_s=2", "--duration", "3s"])
        .args(["--fail-if", "crc_errors>0", "--log"])
        .arg(&log)
        .arg("--summary")
        .arg(&sum)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(3), "{}", stderr(&out));
    assert_has(&stderr(&out), "crc_errors>0");
    let s = common::json(&sum);
    assert!(s["crc_errors"].as_u64().unwrap() > 0, "{s}");
    assert!(s["sequence_gaps"].as_u64().unwrap() > 0, "{s}");
    assert!(s["late_answers"].as_u64().unwrap() > 0, "{s}");
    assert!(s["device_errors"].is_object(), "{s}");
    assert_eq!(s["stop_ack_missing"], false, "{s}");
    assert_eq!(s["clamped_commands"], 0, "{s}");
    assert!(s["answer_p99_us"].as_u64().unwrap() > 0, "{s}");
    let mut r = LogReader::open(&log, false).unwrap();
    while r.next_record().unwrap().is_some() {}
    let footer = r.footer().unwrap();
    let (_, json) = footer
        .extra
        .iter()
        .find(|(k, _)| k == "summary_json")
        .unwrap();
    let own: serde_json::Value = serde_json::from_str(json).unwrap();
    assert_eq!(own["crc_errors"], s["crc_errors"]);
    assert_eq!(own["late_answers"], s["late_answers"]);
    assert_has(&common::stdout(&out), "link: crc errors");
    // Replay cannot recount what happened between samples: it carries the run's own counters.
    let replayed = dir.path("replayed.json");
    let out = ppybench()
        .arg("replay")
        .arg(&log)
        .args(["--batch", "--summary"])
        .arg(&replayed)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    assert_has(&common::stdout(&out), "link: crc errors");
    let r = common::json(&replayed);
    for key in [
        "crc_errors",
        "sequence_gaps",
        "late_answers",
        "answer_p99_us",
    ] {
        assert_eq!(r[key], s[key], "{key}");
    }
}

/// Issue 18, host bug 6, end to end: an output range that excludes 0 V is refused.
#[test]
fn a_device_range_without_0v_is_refused() {
    let dir = Scratch::new("serial-range");
    let link = dir.path("daq");
    let _emu = emulate(&link, &["--v-min", "0.5"]);
    let out = ppybench()
        .args(["--batch", "--plant", "serial", "--no-log", "--port"])
        .arg(&link)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert_has(&stderr(&out), "does not contain 0 V");
}

/// Issue 20, U12: a run that lost half its samples once "completed" with exit 0. More than
/// `plant.max_missing_fraction` (5 %) of the run's samples missing stops it safely (exit 1,
/// the reason with the count); a profile may allow more, up to all.
#[test]
fn a_run_that_loses_too_many_samples_stops_and_says_so() {
    let dir = Scratch::new("serial-lossy");
    let link = dir.path("daq");
    let _emu = emulate(&link, &["--drop", "0.5"]);
    let sum = dir.path("run.json");
    let run = |extra: &[&str]| {
        ppybench()
            .args(["--batch", "--plant", "serial", "--port"])
            .arg(&link)
            .args(["--set", "plant.stall_timeout_s=2"])
            .args(extra)
            .args(["--duration", "4s", "--no-log", "--summary"])
            .arg(&sum)
            .output()
            .unwrap()
    };
    let out = run(&[]);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    let s = common::json(&sum);
    let reason = s["stop_reason"].as_str().unwrap();
    assert!(
        reason.starts_with("plant stopped: too many samples lost: ")
            && reason
                .contains("more than plant.max_missing_fraction = 5 % of the run's 4000 samples"),
        "{reason}"
    );
    // Stopped once the budget (200 samples) was spent, long before the end.
    let dropped = s["dropped_samples"].as_u64().unwrap();
    assert_eq!(dropped, 201, "{s}");
    assert!(s["samples"].as_u64().unwrap() < 1000, "{s}");
    assert_has(
        &stderr(&out),
        "run stopped early: plant stopped: too many samples lost",
    );

    let out = run(&["--set", "plant.max_missing_fraction=1"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let s = common::json(&sum);
    assert_eq!(s["stop_reason"], "completed");
    assert!(s["dropped_samples"].as_u64().unwrap() > 1000, "{s}");
}

/// Issue 14 on a serial DAQ: the drying observer runs on the device's θ̂ as on the simulated
/// trilayer's, without a truth to show (the rows' `true_*` are null, not a number), and replay
/// of the log gives the live run's rows exactly.
#[test]
fn the_drying_observer_runs_on_a_serial_daq_without_a_truth_and_replays_the_same() {
    let dir = Scratch::new("serial-observer");
    let link = dir.path("daq");
    let _emu = emulate(&link, &[]);
    let (log, sum, again) = (
        dir.path("run.csv"),
        dir.path("run.json"),
        dir.path("again.json"),
    );
    run_ok(
        ppybench()
            .args(["--batch", "--plant", "serial", "--port"])
            .arg(&link)
            .args(["--set", "plant.stall_timeout_s=2", "--duration", "4s"])
            .args(["--set", "experiment.checkpoint_every_s=0.5"])
            .args(["--set", "experiment.metric_window_s=0.5"])
            .args([
                "--set",
                "observer.settle_s=1",
                "--set",
                "observer.update_every_s=0.1",
            ])
            .arg("--log")
            .arg(&log)
            .arg("--summary")
            .arg(&sum),
    );
    run_ok(
        ppybench()
            .args(["replay", "--batch", "--summary"])
            .arg(&again)
            .arg(&log),
    );
    let (live, replayed) = (common::json(&sum), common::json(&again));
    let rows = live["observer"]["checkpoints"].as_array().unwrap();
    assert!(rows.len() >= 6, "{rows:?}");
    assert!(
        rows.iter().any(|r| r["d_ratio"].as_f64().is_some()),
        "the observer never read D: {rows:?}"
    );
    for r in rows {
        assert!(
            r["true_d_ratio"].is_null() && r["true_cm_ratio"].is_null(),
            "{r}"
        );
    }
    assert_eq!(live["observer"], replayed["observer"]);
}
