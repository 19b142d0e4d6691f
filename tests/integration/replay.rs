//! `ppybench replay`: recomputation equals the run's own summary; re-estimation with the log's
//! settings reproduces the logged estimates; every bad file gives one clear error.

use crate::common;

use common::{assert_has, ppybench, run_ok, stderr, stdout, Scratch};

fn record_run(
    dir: &Scratch,
    controller: &str,
    duration: &str,
) -> (std::path::PathBuf, serde_json::Value) {
    let log = dir.path(&format!("{controller}.csv"));
    let sum = dir.path(&format!("{controller}.json"));
    run_ok(
        ppybench()
            .args([
                "--batch",
                "--profile",
                "batch-one",
                "--duration",
                duration,
                "--controller",
                controller,
            ])
            .arg("--log")
            .arg(&log)
            .arg("--summary")
            .arg(&sum),
    );
    let s = common::json(&sum);
    (log, s)
}

#[test]
fn replay_batch_equals_the_runs_summary() {
    let dir = Scratch::new("replay-eq");
    // Short checkpoints so the run has several.
    let log = dir.path("run.csv");
    let sum = dir.path("run.json");
    run_ok(
        ppybench()
            .args([
                "--batch",
                "--duration",
                "250s",
                "--set",
                "experiment.checkpoint_every_s=60",
            ])
            .args(["--set", "experiment.metric_window_s=30", "--log"])
            .arg(&log)
            .arg("--summary")
            .arg(&sum),
    );
    let run: serde_json::Value = common::json(&sum);
    let re_sum = dir.path("replay.json");
    let out = run_ok(
        ppybench()
            .args(["replay", "--batch"])
            .arg(&log)
            .arg("--summary")
            .arg(&re_sum),
    );
    assert_has(&stdout(&out), "equal the run's own summary");
    let re: serde_json::Value = common::json(&re_sum);
    assert_eq!(run["checkpoints"], re["checkpoints"]);
    assert!(run["checkpoints"].as_array().unwrap().len() >= 5);
    for key in [
        "samples",
        "saturated_samples",
        "dropped_samples",
        "above_warn_s",
        "v_max",
    ] {
        assert_eq!(run[key], re[key], "{key}");
    }
    assert_eq!(re["matches_run_summary"], true);
}

#[test]
fn reestimation_with_the_logs_settings_reproduces_the_logged_estimates() {
    let dir = Scratch::new("replay-reest");
    let (log, _) = record_run(&dir, "adaptive", "120s");
    let sum = dir.path("re.json");
    run_ok(
        ppybench()
            .args(["replay", "--batch", "--reestimate"])
            .arg(&log)
            .arg("--summary")
            .arg(&sum),
    );
    let re: serde_json::Value = common::json(&sum);
    let pairs = re["reestimate"].as_array().unwrap();
    let last = pairs.last().unwrap();
    for i in 0..4 {
        let a = last["logged"][i].as_f64().unwrap();
        let b = last["reestimated"][i].as_f64().unwrap();
        assert!(
            (a - b).abs() <= 2e-3 * a.abs().max(1e-3),
            "θ{i}: logged {a}, re-estimated {b}"
        );
    }
    // Other settings give other estimates, side by side.
    let out = run_ok(
        ppybench()
            .args([
                "replay",
                "--batch",
                "--reestimate",
                "--set",
                "estimator.beta=2.0",
            ])
            .arg(&log),
    );
    assert_has(&stdout(&out), "re-estimated a1 a2 b1 b2");
    // Issue 27: the short form still works, with a one-line note pointing to the key every
    // command takes; the full form is the one without a note.
    let note = stderr(&out);
    assert_has(
        &note,
        "--set 'estimator.beta=2.0': the short form is deprecated; write --set \
         'controller.estimator.beta=2.0'",
    );
    assert_eq!(note.matches("deprecated").count(), 1, "{note}");
    let full = run_ok(
        ppybench()
            .args(["replay", "--batch", "--reestimate", "--set"])
            .arg("controller.estimator.beta=2.0")
            .arg(&log),
    );
    assert!(!stderr(&full).contains("deprecated"), "{}", stderr(&full));
    // Both forms are the same setting: the same re-estimated θ (the label names the --set as
    // typed, so only the numbers are compared).
    let numbers = |text: &str| -> Vec<String> {
        text.lines()
            .filter(|l| l.contains("re-estimated"))
            .flat_map(|l| l.split_whitespace().map(String::from).collect::<Vec<_>>())
            .filter(|w| w.parse::<f64>().is_ok())
            .collect()
    };
    assert_eq!(numbers(&stdout(&full)), numbers(&stdout(&out)));
    // Issue 20, U12: another section's key was taken (the help says estimator.KEY only): a
    // bad argument naming the key, before the log is read.
    for set in ["plant.sample_rate_hz=10", "controller.kind=pid"] {
        let out = ppybench()
            .args(["replay", "--batch", "--reestimate", "--set", set])
            .arg(&log)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{set}: {}", stderr(&out));
        let key = set.split('=').next().unwrap();
        assert_has(
            &stderr(&out),
            &format!("--set '{set}': {key}: --reestimate takes estimator keys only"),
        );
    }
}

#[test]
fn replay_works_for_pid_logs() {
    let dir = Scratch::new("replay-pid");
    let (log, run) = record_run(&dir, "pid", "20s");
    let out = run_ok(ppybench().args(["replay", "--batch"]).arg(&log));
    assert_eq!(run["controller"], "pid");
    assert_has(&stdout(&out), "pid");
}

#[test]
fn bad_files_give_clear_errors_and_lenient_skips() {
    let dir = Scratch::new("replay-bad");
    let (log, _) = record_run(&dir, "adaptive", "5s");
    let text = std::fs::read_to_string(&log).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let first_row = lines
        .iter()
        .position(|l| l.starts_with("0.000"))
        .expect("first data row");

    // A crash cut the file mid-line: replays with a warning.
    let cut = dir.path("cut.csv");
    let body: String = lines[..first_row + 100].join("\n") + "\n" + &lines[first_row + 100][..7];
    std::fs::write(&cut, body).unwrap();
    let out = run_ok(ppybench().args(["replay", "--batch"]).arg(&cut));
    assert_has(&stderr(&out), "warning");

    // A non-numeric cell: error naming line and column; --lenient skips and counts it.
    let mut bad: Vec<String> = lines.iter().map(|s| s.to_string()).collect();
    bad[first_row + 10] = bad[first_row + 10]
        .replacen(',', ",abc,", 1)
        .replacen(",,", ",", 1);
    let cell = dir.path("cell.csv");
    std::fs::write(&cell, bad.join("\n") + "\n").unwrap();
    let out = ppybench()
        .args(["replay", "--batch"])
        .arg(&cell)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = stderr(&out);
    assert!(
        err.contains(&format!("cell.csv:{}:", first_row + 11)),
        "{err}"
    );
    assert!(err.contains("r_mm"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    let out = run_ok(
        ppybench()
            .args(["replay", "--batch", "--lenient"])
            .arg(&cell),
    );
    assert_has(&stderr(&out), "skipped 1");

    // A missing column, an empty file, a file that is not a ppybench log.
    let nocol = dir.path("nocol.csv");
    let header_row = lines.iter().position(|l| l.starts_with("t_s,")).unwrap();
    let mut m: Vec<String> = lines.iter().map(|s| s.to_string()).collect();
    m[header_row] = m[header_row].replace("v_V", "volts");
    std::fs::write(&nocol, m.join("\n") + "\n").unwrap();
    let empty = dir.path("empty.csv");
    std::fs::write(&empty, "").unwrap();
    let other = dir.path("other.csv");
    std::fs::write(&other, "a,b\n1,2\n").unwrap();
    // One edited header line: replay asked for 7 GB before it said anything.
    let rate = dir.path("rate.csv");
    let r: Vec<String> = lines
        .iter()
        .map(|l| match l.starts_with("# sample_rate_hz:") {
            true => "# sample_rate_hz: 1e-300".to_string(),
            false => l.to_string(),
        })
        .collect();
    std::fs::write(&rate, r.join("\n") + "\n").unwrap();
    // A FIFO nobody writes to: open() would block for ever.
    let fifo = dir.path("fifo.csv");
    let made = std::process::Command::new("mkfifo").arg(&fifo).status();
    assert!(made.is_ok_and(|s| s.success()), "mkfifo");
    for (file, what) in [
        (&nocol, "v_V"),
        (&empty, "empty"),
        (&other, "ppybench"),
        (&rate, "sample_rate_hz: 1e-300"),
        (&fifo, "not a regular file (a FIFO)"),
    ] {
        let out = common::output_within(ppybench().args(["replay", "--batch"]).arg(file), 60);
        assert_eq!(out.status.code(), Some(2), "{}", file.display());
        let err = stderr(&out);
        assert!(
            err.to_lowercase().contains(&what.to_lowercase()),
            "{}: {err}",
            file.display()
        );
        assert!(!err.contains("panicked"), "{err}");
    }
}

/// Issue 20, D4: a valid run with many checkpoints (here 20 000) once wrote its summary as
/// one footer line of over 1 MiB, and replay and report then refused the whole log, with
/// `--lenient` too. Now the checkpoints go over several footer lines, each well under 1 MiB,
/// and a log written the old way (one long line) still reads, up to a bound the reader
/// derives from the rows and the file's size. The early checkpoints' e_a is infinite (r = 0
/// at t = 0), which JSON holds as `null` (U9: that summary once read as no summary at all).
#[test]
fn a_run_with_many_checkpoints_replays_and_its_summary_is_its_own() {
    let dir = Scratch::new("replay-many-cp");
    let log = dir.path("many.csv");
    run_ok(
        ppybench()
            .args(["--batch", "--speed", "max", "--duration", "20s"])
            .args(["--set", "experiment.checkpoint_every_s=0.001"])
            .args(["--set", "experiment.metric_window_s=0.001", "--log"])
            .arg(&log),
    );
    let text = std::fs::read_to_string(&log).unwrap();
    let longest = text.lines().map(str::len).max().unwrap();
    assert!(longest < 300 * 1024, "a footer line of {longest} bytes");
    assert!(text.contains("# summary_checkpoints: [{"));
    assert!(
        text.contains(r#""e_a":null"#),
        "no NaN/inf checkpoint to test with"
    );
    let check = |file: &std::path::Path| {
        for extra in [&[][..], &["--lenient"][..]] {
            let out = run_ok(ppybench().args(["replay", "--batch"]).args(extra).arg(file));
            assert_has(
                &stdout(&out),
                "recomputed checkpoints equal the run's own summary (20000 checkpoints)",
            );
        }
    };
    check(&log);
    // The observer's rows read back from their own lines.
    let (footer, _) = common::read_log(&log);
    let back = ppybench::experiment::log::footer_summary(&footer.unwrap()).unwrap();
    assert_eq!(back.checkpoints.len(), 20_000);
    assert_eq!(back.observer.unwrap().checkpoints.len(), 20_000);

    // The same log as the version before wrote it: the whole summary on one line.
    let mut summary: serde_json::Value = serde_json::Value::Null;
    let mut rows = Vec::new();
    let mut observer_rows = Vec::new();
    let mut old = String::new();
    for line in text.lines() {
        if let Some(json) = line.strip_prefix("# summary_json: ") {
            summary = serde_json::from_str(json).unwrap();
        } else if let Some(json) = line.strip_prefix("# summary_checkpoints: ") {
            let part: Vec<serde_json::Value> = serde_json::from_str(json).unwrap();
            rows.extend(part);
        } else if let Some(json) = line.strip_prefix("# summary_observer_checkpoints: ") {
            let part: Vec<serde_json::Value> = serde_json::from_str(json).unwrap();
            observer_rows.extend(part);
        } else {
            old.push_str(line);
            old.push('\n');
        }
    }
    summary["checkpoints"] = serde_json::Value::Array(rows);
    // The version before had no drying observer (whose rows, one per checkpoint, have lines
    // of their own now).
    assert_eq!(observer_rows.len(), 20_000);
    summary.as_object_mut().unwrap().remove("observer");
    let one_line = serde_json::to_string(&summary).unwrap();
    assert!(one_line.len() > 1 << 20, "{} bytes", one_line.len());
    old.push_str(&format!("# summary_json: {one_line}\n"));
    let old_log = dir.path("old.csv");
    std::fs::write(&old_log, old).unwrap();
    check(&old_log);
    let out = run_ok(
        ppybench()
            .args(["report", "--out"])
            .arg(dir.path("figures"))
            .arg(&old_log),
    );
    assert!(!stderr(&out).contains("longer than"), "{}", stderr(&out));
}

/// Issue 20, U8 and U9: the audit's log inputs (`tests/corpus/logs/`) are replayed with the
/// exit code and the message their entry in `expect.toml` gives, strict and `--lenient`.
#[test]
fn the_audit_log_corpus_replays_as_expected() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/corpus/logs");
    let expect: toml::Table =
        toml::from_str(&std::fs::read_to_string(dir.join("expect.toml")).unwrap()).unwrap();
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "csv"))
        .collect();
    files.sort();
    assert_eq!(
        files.len(),
        expect.len(),
        "a file without an entry, or an entry without a file"
    );
    for file in files {
        let name = file.file_stem().unwrap().to_str().unwrap();
        let e = expect[name]
            .as_table()
            .unwrap_or_else(|| panic!("no entry for {name}"));
        for (extra, prefix) in [(&[][..], ""), (&["--lenient"][..], "lenient_")] {
            let out = common::output_within(
                ppybench()
                    .args(["replay", "--batch"])
                    .args(extra)
                    .arg(&file),
                60,
            );
            let text = format!("{}{}", stdout(&out), stderr(&out));
            let code = e[&format!("{prefix}exit")].as_integer().unwrap() as i32;
            assert_eq!(out.status.code(), Some(code), "{name} {extra:?}: {text}");
            let says = e[&format!("{prefix}says")].as_str().unwrap();
            assert!(
                text.contains(says),
                "{name} {extra:?}: no {says:?} in\n{text}"
            );
            assert!(!text.contains("panicked"), "{name}: {text}");
        }
    }
}
