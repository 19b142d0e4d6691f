//! Issue 17, item 2: a log holds what it takes to repeat its run — the command line, the
//! build's commit, host, OS, the resolved profile in plain numbers and the θ file's text — and
//! `ppybench rerun LOG.csv` repeats a simulated run from the header alone, row for row.

use crate::common;

use common::{ppybench, run_ok, stderr, Scratch};

fn rows(path: &std::path::Path) -> Vec<String> {
    let text = std::fs::read_to_string(path).unwrap();
    let rows: Vec<String> = text
        .lines()
        .filter(|l| !l.starts_with('#'))
        .map(String::from)
        .collect();
    assert!(rows.len() > 1000, "{}: {} rows", path.display(), rows.len());
    rows
}

fn header(path: &std::path::Path) -> String {
    let text = std::fs::read_to_string(path).unwrap();
    let end = text.find("\nt_s,").unwrap();
    text[..end].to_string()
}

#[test]
fn a_rerun_gives_the_same_rows_from_the_header_alone() {
    let dir = Scratch::new("rerun");
    let first = dir.path("first.csv");
    run_ok(
        ppybench()
            .args([
                "--batch",
                "--profile",
                "batch-two",
                "--duration",
                "3s",
                "--seed",
                "5",
            ])
            .args(["--set", "controller.estimator.beta=0.07", "--log"])
            .arg(&first),
    );
    let h = header(&first);
    for want in [
        "\n# command_line: ",
        " --set controller.estimator.beta=0.07 --log ",
        "\n# git_commit: ",
        "\n# host: ",
        "\n# os: ",
        "\n# profile.toml | d_m2_per_s = 2e-10\n",
    ] {
        assert!(h.contains(want), "{want:?} missing from\n{h}");
    }
    let commit = h
        .split("\n# git_commit: ")
        .nth(1)
        .unwrap()
        .lines()
        .next()
        .unwrap();
    assert!(
        commit == "unknown"
            || (commit.len() == 40 && commit.chars().all(|c| c.is_ascii_hexdigit())),
        "{commit}"
    );
    assert!(!h.contains("0.0000"), "a float in long form:\n{h}");
    let again = dir.path("again.csv");
    run_ok(ppybench().arg("rerun").arg(&first).arg("--log").arg(&again));
    assert_eq!(rows(&first), rows(&again));
    // The same through --profile LOG.csv; and never over the log it reads.
    let third = dir.path("third.csv");
    run_ok(
        ppybench()
            .args(["--batch", "--profile"])
            .arg(&first)
            .arg("--log")
            .arg(&third),
    );
    assert_eq!(rows(&first), rows(&third));
    let out = ppybench()
        .arg("rerun")
        .arg(&first)
        .args(["--force", "--log"])
        .arg(&first)
        .output()
        .unwrap();
    assert!(!out.status.success(), "wrote over the log it reran");
    assert_eq!(rows(&first), rows(&again));
}

/// A compressed log is a log: `rerun LOG.csv.zst`, `--profile LOG.csv.zst` and `profile show`
/// read its header (they refused it as a TOML file that is not UTF-8 once).
#[test]
fn a_compressed_log_reruns_to_the_same_rows() {
    let dir = Scratch::new("rerun-zst");
    let (first, again) = (dir.path("first.csv.zst"), dir.path("again.csv"));
    let (plain, third) = (dir.path("first.csv"), dir.path("third.csv"));
    run_ok(
        ppybench()
            .args(["--batch", "--duration", "3s", "--seed", "3", "--log"])
            .arg(&first),
    );
    run_ok(ppybench().arg("rerun").arg(&first).arg("--log").arg(&again));
    run_ok(
        ppybench()
            .args(["--batch", "--profile"])
            .arg(&first)
            .arg("--log")
            .arg(&third),
    );
    run_ok(
        ppybench()
            .args(["export", "--to", "csv", "--out"])
            .arg(&plain)
            .arg(&first),
    );
    let exported: Vec<String> = std::fs::read_to_string(&plain)
        .unwrap()
        .lines()
        .skip(1)
        .map(String::from)
        .collect();
    assert_eq!(rows(&again)[1..], exported[..]);
    assert_eq!(rows(&again), rows(&third));
    let shown = common::stdout(&run_ok(ppybench().args(["profile", "show"]).arg(&first)));
    assert!(shown.contains("[controller.estimator]"), "{shown}");
}

#[test]
fn a_fixed_mf_rerun_takes_the_theta_file_from_the_header() {
    let dir = Scratch::new("rerun-theta");
    let theta = dir.path("theta.toml");
    run_ok(
        ppybench()
            .args(["identify", "--duration", "10s", "--out"])
            .arg(&theta),
    );
    let text = std::fs::read_to_string(&theta).unwrap();
    let first = dir.path("first.csv");
    run_ok(
        ppybench()
            .args([
                "--batch",
                "--controller",
                "fixed-mf",
                "--duration",
                "2s",
                "--theta",
            ])
            .arg(&theta)
            .arg("--log")
            .arg(&first),
    );
    let h = header(&first);
    let json = serde_json::to_string(&text).unwrap();
    assert!(
        h.contains(&format!("\n# theta_file_contents: {json}\n")),
        "{h}"
    );
    // The θ file gone: the header's copy is used, written to the temporary directory (the
    // scratch one here, so that no run of the suite leaves it behind).
    std::fs::remove_file(&theta).unwrap();
    let again = dir.path("again.csv");
    let out = run_ok(
        ppybench()
            .env("TMPDIR", &dir.0)
            .arg("rerun")
            .arg(&first)
            .arg("--log")
            .arg(&again),
    );
    let said = stderr(&out);
    let copy = said
        .split("the header's copy is in ")
        .nth(1)
        .and_then(|rest| rest.lines().next())
        .unwrap_or_else(|| panic!("no copy named in:\n{said}"));
    let copy = std::path::Path::new(copy);
    assert!(copy.starts_with(&dir.0), "{}", copy.display());
    assert_eq!(std::fs::read_to_string(copy).unwrap(), text);
    assert_eq!(rows(&first), rows(&again));
}

#[test]
fn an_open_loop_log_is_not_rerun_as_a_closed_loop() {
    let dir = Scratch::new("rerun-open");
    let csv = dir.path("open.csv");
    run_ok(
        ppybench()
            .args([
                "openloop",
                "--input",
                "step:0.1",
                "--duration",
                "2s",
                "--csv",
            ])
            .arg(&csv),
    );
    let out = ppybench().arg("rerun").arg(&csv).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("# command_line:"), "{}", stderr(&out));
}

/// The words rerun puts before the user's are not the user's to repeat: `--profile` is refused
/// naming what to do instead, `--batch` changes nothing (clap said "'--batch' cannot be used
/// multiple times" of a --batch typed once), and clap's usage line is rerun's.
#[test]
fn rerun_options_are_judged_as_typed() {
    let dir = Scratch::new("rerun-words");
    let log = common::record_log(&dir, "run.csv", "1s");
    let out = ppybench()
        .arg("rerun")
        .arg(&log)
        .args(["--batch", "--no-log"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let out = ppybench()
        .arg("rerun")
        .arg(&log)
        .args(["--profile", "typical", "--no-log"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    common::assert_has(&stderr(&out), "--profile: rerun runs the log's own profile");
    let out = ppybench()
        .arg("rerun")
        .arg(&log)
        .arg("--bogus")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    common::assert_has(&stderr(&out), "Usage: ppybench rerun LOG.csv [RUN OPTIONS]");
    // A log of a newer ppybench is repeated, and said to be one (as replay says it).
    let text = std::fs::read_to_string(&log).unwrap();
    let newer = dir.path("newer.csv");
    std::fs::write(
        &newer,
        text.replacen(
            &format!("# ppybench {}", env!("CARGO_PKG_VERSION")),
            "# ppybench 9.9.9",
            1,
        ),
    )
    .unwrap();
    let out = ppybench()
        .arg("rerun")
        .arg(&newer)
        .arg("--no-log")
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    common::assert_has(
        &stderr(&out),
        "written by ppybench 9.9.9, newer than this ppybench",
    );
    // A seed line edited: refused, as an edited sample rate is (it reran seed 1 as if 7).
    let edited = dir.path("edited.csv");
    std::fs::write(&edited, text.replacen("# seed: 1\n", "# seed: 7\n", 1)).unwrap();
    let out = ppybench()
        .arg("rerun")
        .arg(&edited)
        .arg("--no-log")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    common::assert_has(
        &stderr(&out),
        "its header says seed: 7 but its profile ran with experiment.seed = 1",
    );
}
