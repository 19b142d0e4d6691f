//! A sweep loses no finished point (issue 25): SIGHUP and a terminal that goes away do not stop
//! it; SIGINT, SIGTERM and SIGQUIT stop its running points cleanly and leave every finished
//! point's summary and an incomplete `sweep.json`; `sweep --resume DIR` runs only the points
//! without a summary and ends with the direct sweep's `sweep.json`.

use crate::common;

use std::collections::BTreeSet;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

use common::{assert_has, json, ppybench, stderr, Scratch};
use ppybench::experiment::stop::StopReason;
use serde_json::Value;

/// The sweep's progress on stderr names each point as it ends: `… (point-0003 done)`.
fn points_done(text: &str) -> BTreeSet<String> {
    text.lines()
        .filter_map(|l| l.split_once("(point-"))
        .filter_map(|(_, rest)| rest.strip_suffix(" done)"))
        .map(|n| format!("point-{n}"))
        .collect()
}

/// A sweep running in the background, its stderr read line by line as it comes.
struct Running {
    child: Child,
    lines: Receiver<String>,
    seen: String,
}

impl Running {
    fn start(args: &[&str], out: &Path) -> Running {
        let mut child = ppybench()
            .arg("sweep")
            .args(args)
            .arg("--out")
            .arg(out)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let (tx, lines) = std::sync::mpsc::channel();
        let err = child.stderr.take().unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(err).lines() {
                let Ok(line) = line else { return };
                if tx.send(line).is_err() {
                    return;
                }
            }
        });
        Running {
            child,
            lines,
            seen: String::new(),
        }
    }

    /// Wait until a line of stderr holds `text`.
    fn wait_for(&mut self, text: &str, secs: u64) {
        let t0 = Instant::now();
        while !self.seen.contains(text) {
            let left = Duration::from_secs(secs).saturating_sub(t0.elapsed());
            match self.lines.recv_timeout(left) {
                Ok(line) => {
                    self.seen.push_str(&line);
                    self.seen.push('\n');
                }
                Err(RecvTimeoutError::Timeout) => panic!("no {text:?} in:\n{}", self.seen),
                Err(RecvTimeoutError::Disconnected) => {
                    panic!("the sweep ended without {text:?}:\n{}", self.seen)
                }
            }
        }
    }

    fn signal(&self, sig: &str) {
        let ok = std::process::Command::new("kill")
            .args([sig, &self.child.id().to_string()])
            .status()
            .unwrap()
            .success();
        assert!(ok, "kill {sig}");
    }

    /// Wait for the end; the status and all of stderr.
    fn finish(mut self, secs: u64) -> (ExitStatus, String) {
        let t0 = Instant::now();
        let status = loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                break s;
            }
            if t0.elapsed() > Duration::from_secs(secs) {
                let _ = self.child.kill();
                panic!("still running after {secs} s:\n{}", self.seen);
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        while let Ok(line) = self.lines.recv_timeout(Duration::from_secs(5)) {
            self.seen.push_str(&line);
            self.seen.push('\n');
        }
        (status, self.seen)
    }
}

/// Points of about half a second each on the simulated trilayer, one at a time, so that a
/// signal sent when the first has finished finds the sweep in its middle.
const SLOW: [&str; 8] = [
    "--profile",
    "non-pe",
    "--duration",
    "30m",
    "--seeds",
    "1..4",
    "--jobs",
    "1",
];

#[test]
fn a_signal_while_the_grid_resolves_stops_at_once_writing_nothing() {
    // 2 000 points take about 10 s to resolve (each profile built and checked) before any
    // runs: Ctrl-C then ends the sweep there, not after it.
    let dir = Scratch::new("sweep-int-resolve");
    let out = dir.path("out");
    let run = Running::start(&["--seeds", "1..2000", "--duration", "1s"], &out);
    std::thread::sleep(Duration::from_millis(500));
    let t0 = Instant::now();
    run.signal("-INT");
    let (status, err) = run.finish(30);
    assert_eq!(status.code(), Some(130), "{err}");
    assert!(t0.elapsed() < Duration::from_secs(3), "{:?}", t0.elapsed());
    assert_has(&err, "before any point ran; nothing was written");
    assert!(!out.exists(), "{} was written", out.display());
}

#[test]
fn sighup_does_not_stop_a_sweep() {
    // What a dropped SSH session sends: the sweep goes on to its end and writes its results.
    let dir = Scratch::new("sweep-hup");
    let out = dir.path("out");
    let mut run = Running::start(&SLOW, &out);
    run.wait_for("sweep: 1 / 4 points", 60);
    run.signal("-HUP");
    let (status, err) = run.finish(120);
    assert_eq!(status.code(), Some(0), "{status:?}: {err}");
    let doc = json(&out.join("sweep.json"));
    assert_eq!(doc["complete"], true, "{doc}");
    assert_eq!(points_done(&err).len(), 4, "{err}");
    for p in doc["points"].as_array().unwrap() {
        assert_eq!(p["summary"]["stop_reason"], "completed", "{p}");
    }
}

#[test]
fn a_terminal_that_goes_away_does_not_stop_a_sweep() {
    // The sweep's progress redrawn on a terminal that closes, then SIGHUP: its writes must
    // not fail the sweep, which completes with its results.
    let dir = Scratch::new("sweep-pty-hup");
    let out = dir.path("out");
    let out_arg = out.display().to_string();
    let args: Vec<&str> = std::iter::once("sweep")
        .chain(SLOW)
        .chain(["--out", &out_arg])
        .collect();
    let mut tty = common::pty::start(100, 24, &args);
    assert!(tty.wait_for("sweep: 1 / 4 points", 60), "no progress");
    tty.hang_up();
    tty.signal("-HUP");
    let (status, _) = tty.wait_exit(120);
    assert!(status.success(), "{status:?}");
    let doc = json(&out.join("sweep.json"));
    assert_eq!(doc["complete"], true, "{doc}");
    assert_eq!(doc["aggregates"][0]["with_summary"], 4);
}

/// Check an interrupted sweep's `out`: every point with a summary in sweep.json has its file
/// `point-NNNN.json` holding that summary, the others have none and say they were not run;
/// sweep.json says it is incomplete with the counts; sweep.csv has its usual header and a row
/// for every point. Returns the names of the points done.
fn check_incomplete(out: &Path, points: usize) -> BTreeSet<String> {
    let doc = json(&out.join("sweep.json"));
    assert_eq!(doc["complete"], false, "{doc}");
    let listed = doc["points"].as_array().unwrap();
    assert_eq!(listed.len(), points);
    let mut done = BTreeSet::new();
    for p in listed {
        let name = p["name"].as_str().unwrap();
        let file = out.join(format!("{name}.json"));
        if p["summary"].is_null() {
            assert!(
                !file.exists(),
                "{name} was not run but has {}",
                file.display()
            );
            assert_has(p["error"].as_str().unwrap(), "not run");
        } else {
            assert_eq!(json(&file), p["summary"], "{name}");
            assert_eq!(p["summary"]["stop_reason"], "completed", "{p}");
            done.insert(name.to_string());
        }
    }
    assert!(!done.is_empty(), "no point finished before the signal");
    assert!(
        done.len() < points,
        "every point finished before the signal"
    );
    assert_eq!(doc["points_done"], done.len());
    assert_eq!(doc["points_not_run"], points - done.len());
    let varied: String = doc["grid"]["vary"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| format!(",{}", v["key"].as_str().unwrap()))
        .collect();
    let mut r = csv::Reader::from_path(out.join("sweep.csv")).unwrap();
    assert_eq!(
        r.headers().unwrap().iter().collect::<Vec<_>>().join(","),
        format!(
            "point,controller,seed{varied},t_h,e_a,e_m,v_max,v_rms,saturated_samples,stop_reason"
        )
    );
    let mut named = BTreeSet::new();
    for row in r.records() {
        let row = row.unwrap();
        named.insert(row[0].to_string());
        if !done.contains(&row[0]) {
            assert!(row[row.len() - 1].starts_with("not run"), "{row:?}");
        }
    }
    assert_eq!(named.len(), points);
    done
}

#[test]
fn sigint_keeps_the_finished_points_and_marks_the_sweep_incomplete() {
    let dir = Scratch::new("sweep-int");
    let (out, logs) = (dir.path("out"), dir.path("logs"));
    let logs_arg = logs.display().to_string();
    let mut run = Running::start(
        &[
            "--profile",
            "non-pe",
            "--duration",
            "5m",
            "--seeds",
            "1..6",
            "--jobs",
            "1",
            "--log-dir",
            &logs_arg,
        ],
        &out,
    );
    run.wait_for("sweep: 1 / 6 points", 60);
    run.signal("-INT");
    let (status, err) = run.finish(60);
    assert_eq!(status.code(), Some(130), "{err}");
    assert_has(&err, "ppybench sweep --resume");
    assert_has(&err, &out.display().to_string());
    assert!(out.join("points.json").exists());
    let done = check_incomplete(&out, 6);
    // Every log has its footer: completed for the points done, the signal for the one that
    // was running; no point started after the signal.
    let mut stopped = 0;
    for entry in std::fs::read_dir(&logs).unwrap() {
        let log = entry.unwrap().path();
        let name = log.file_stem().unwrap().to_string_lossy().into_owned();
        let footer = common::read_log(&log)
            .0
            .unwrap_or_else(|| panic!("{} has no footer", log.display()));
        if done.contains(&name) {
            assert_eq!(footer.stop_reason, StopReason::Completed, "{name}");
        } else {
            assert_has(&footer.stop_reason.to_string(), "SIGINT");
            stopped += 1;
        }
    }
    assert!(stopped <= 1, "{stopped} points were running with --jobs 1");
}

#[test]
fn sigterm_and_sigquit_keep_the_finished_points_too() {
    for (sig, code) in [("-TERM", 143), ("-QUIT", 131)] {
        let dir = Scratch::new(&format!("sweep{sig}"));
        let out = dir.path("out");
        let mut run = Running::start(
            &[
                "--profile",
                "non-pe",
                "--duration",
                "10m",
                "--seeds",
                "1..6",
                "--jobs",
                "1",
            ],
            &out,
        );
        run.wait_for("sweep: 1 / 6 points", 60);
        run.signal(sig);
        let (status, err) = run.finish(60);
        assert_eq!(status.code(), Some(code), "{sig}: {err}");
        assert_has(&err, "--resume");
        check_incomplete(&out, 6);
    }
}

/// `value` without the wall-clock fields (`wall_s` anywhere), which differ between runs.
fn without_wall_clock(mut value: Value) -> Value {
    fn strip(v: &mut Value) {
        match v {
            Value::Object(map) => {
                map.remove("wall_s");
                map.values_mut().for_each(strip);
            }
            Value::Array(items) => items.iter_mut().for_each(strip),
            _ => {}
        }
    }
    strip(&mut value);
    value
}

fn mtimes(out: &Path, names: &BTreeSet<String>) -> Vec<std::time::SystemTime> {
    names
        .iter()
        .map(|n| {
            std::fs::metadata(out.join(format!("{n}.json")))
                .unwrap()
                .modified()
                .unwrap()
        })
        .collect()
}

#[test]
fn resume_runs_only_the_missing_points_and_gives_the_direct_sweep() {
    let dir = Scratch::new("sweep-resume");
    let grid = [
        "--profile",
        "non-pe",
        "--duration",
        "10m",
        "--seeds",
        "1..3",
        "--vary",
        "actuator.r_ohm=10,20",
    ];
    let direct = dir.path("direct");
    let o = ppybench()
        .arg("sweep")
        .args(grid)
        .arg("--out")
        .arg(&direct)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));

    let resumed = dir.path("resumed");
    let mut run = Running::start(&[&grid[..], &["--jobs", "1"]].concat(), &resumed);
    run.wait_for("sweep: 1 / 6 points", 60);
    run.signal("-INT");
    let (status, err) = run.finish(60);
    assert_eq!(status.code(), Some(130), "{err}");
    let done = check_incomplete(&resumed, 6);
    let before = mtimes(&resumed, &done);

    // Arguments that define the grid come from DIR, not the command line.
    let o = ppybench()
        .args(["sweep", "--seeds", "1..2", "--resume"])
        .arg(&resumed)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));

    let o = ppybench()
        .args(["sweep", "--resume"])
        .arg(&resumed)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let ran = points_done(&stderr(&o));
    let all: BTreeSet<String> = (1..=6).map(|i| format!("point-{i:04}")).collect();
    let missing: BTreeSet<String> = all.difference(&done).cloned().collect();
    assert_eq!(ran, missing, "{}", stderr(&o));
    assert_eq!(
        mtimes(&resumed, &done),
        before,
        "a point done was run again"
    );

    let a = without_wall_clock(json(&direct.join("sweep.json")));
    let b = without_wall_clock(json(&resumed.join("sweep.json")));
    assert_eq!(b["complete"], true);
    assert_eq!(a, b);
    assert_eq!(
        std::fs::read_to_string(direct.join("sweep.csv")).unwrap(),
        std::fs::read_to_string(resumed.join("sweep.csv")).unwrap()
    );

    // A finished sweep resumes to itself, running nothing.
    let o = ppybench()
        .args(["sweep", "--resume"])
        .arg(&resumed)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(points_done(&stderr(&o)).is_empty(), "{}", stderr(&o));
    assert_eq!(a, without_wall_clock(json(&resumed.join("sweep.json"))));

    // A grid that is no longer the one its points were run on is refused, naming the file.
    let index = resumed.join("points.json");
    let mut file = json(&index);
    file["grid"]["sets"] = serde_json::json!(["sim.sensor.noise_sd_mm=0.003"]);
    std::fs::write(&index, serde_json::to_string_pretty(&file).unwrap()).unwrap();
    std::fs::remove_file(resumed.join("point-0006.json")).unwrap();
    let o = ppybench()
        .args(["sweep", "--resume"])
        .arg(&resumed)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert_has(&stderr(&o), "points.json");
    assert!(!resumed.join("point-0006.json").exists(), "it ran");
}

/// `--resume` replaces the log of a point without a summary (a run that did not finish), but
/// never a file of the user's that has that name: it refuses, naming the file, and leaves it
/// as it was.
#[test]
fn resume_never_replaces_a_file_that_is_not_a_log() {
    let dir = Scratch::new("sweep-resume-not-a-log");
    let (out, logs) = (dir.path("out"), dir.path("logs"));
    let listed = common::output_within(
        ppybench()
            .args(["sweep", "--seeds", "1..2", "--duration", "2s", "--list"])
            .arg("--log-dir")
            .arg(&logs)
            .arg("--out")
            .arg(&out),
        60,
    );
    assert!(listed.status.success(), "{}", stderr(&listed));
    std::fs::create_dir_all(&logs).unwrap();
    let notes = logs.join("point-0001.csv");
    std::fs::write(&notes, "my notes\n").unwrap();
    let resumed = common::output_within(ppybench().args(["sweep", "--resume"]).arg(&out), 60);
    assert_eq!(resumed.status.code(), Some(2), "{}", stderr(&resumed));
    assert_has(
        &stderr(&resumed),
        "point-0001.csv has the name of point-0001's log but is not a ppybench log",
    );
    assert_eq!(std::fs::read_to_string(&notes).unwrap(), "my notes\n");
}

/// A sweep whose logs are inside its directory keeps `log_dir` relative to it, so a copy of
/// the directory resumes into its own logs, never into the original's (a fault audit: the
/// absolute path sent the copy's logs back into the sweep it was copied from).
#[test]
fn a_copied_sweep_resumes_into_its_own_logs() {
    let dir = Scratch::new("sweep-resume-copied");
    let (out, copy) = (dir.path("out"), dir.path("copy"));
    let ran = common::output_within(
        ppybench()
            .args(["sweep", "--seeds", "1..2", "--duration", "2s", "--out"])
            .arg(&out)
            .arg("--log-dir")
            .arg(out.join("logs")),
        60,
    );
    assert!(ran.status.success(), "{}", stderr(&ran));
    let points: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("points.json")).unwrap()).unwrap();
    assert_eq!(points["log_dir"], "logs", "{points:#}");
    let copied = Command::new("cp").arg("-a").arg(&out).arg(&copy).status();
    assert!(copied.unwrap().success());
    let original = std::fs::read(out.join("logs/point-0002.csv")).unwrap();
    std::fs::remove_file(copy.join("point-0002.json")).unwrap();
    std::fs::remove_file(copy.join("logs/point-0002.csv")).unwrap();
    let resumed = common::output_within(ppybench().args(["sweep", "--resume"]).arg(&copy), 60);
    assert!(resumed.status.success(), "{}", stderr(&resumed));
    assert_has(&stderr(&resumed), "running the other 1, their logs into");
    assert!(copy.join("logs/point-0002.csv").is_file());
    assert!(copy.join("point-0002.json").is_file());
    assert_eq!(
        std::fs::read(out.join("logs/point-0002.csv")).unwrap(),
        original
    );
}
