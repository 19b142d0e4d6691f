//! Issue 25: every file ppybench writes goes through one output layer (`ppybench::output`).
//! Only regular files are written or replaced (a directory, FIFO, socket, device or symbolic
//! link at a target is refused, exit 2, naming it, and never blocks); an existing file is
//! replaced only with `--force` (a summary over a summary, a figure over a figure); whole-file
//! outputs appear complete or not at all, whatever stops the writer (a signal, a full disk, a
//! kill), and every error names the file.

use crate::common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use common::{assert_has, ppybench, run_ok, stderr, Scratch};

/// Run `cmd` to its end, or kill it (a child of this test) after `secs`: None then. A command
/// that blocked in `open` on a FIFO fails its test here instead of hanging the suite.
fn run_within(cmd: &mut Command, secs: u64) -> Option<Output> {
    use std::process::Stdio;
    let child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let pid = child.id();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || tx.send(child.wait_with_output()));
    match rx.recv_timeout(Duration::from_secs(secs)) {
        Ok(out) => Some(out.unwrap()),
        Err(_) => {
            let _ = Command::new("kill").args(["-9", &pid.to_string()]).status();
            None
        }
    }
}

fn mkfifo(path: &Path) {
    let made = Command::new("mkfifo").arg(path).status().unwrap();
    assert!(made.success(), "mkfifo {}", path.display());
}

/// The names in `dir`, sorted.
fn listing(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

/// The temporaries (`.NAME.partial-PID`) left in `dir`.
fn partials(dir: &Path) -> Vec<String> {
    listing(dir)
        .into_iter()
        .filter(|n| n.contains(".partial-"))
        .collect()
}

/// What a refusal must look like: exit 2 at once, naming the path. The output, for more.
fn refused(out: Option<Output>, path: &Path, what: &str) -> Result<Output, String> {
    let Some(out) = out else {
        return Err(format!(
            "{what}: still running after the timeout (blocked?)"
        ));
    };
    let err = stderr(&out);
    if out.status.code() != Some(2) {
        return Err(format!("{what}: exit {:?}, not 2: {err}", out.status));
    }
    if !err.contains(&path.display().to_string()) {
        return Err(format!(
            "{what}: the error does not name {}: {err}",
            path.display()
        ));
    }
    Ok(out)
}

/// Issue 25, finding 2: `--log FIFO --force` blocked in open() for ever (only SIGKILL ended
/// it). Refused at once, exit 2, naming the FIFO.
#[test]
fn a_fifo_as_the_log_is_refused_at_once() {
    let dir = Scratch::new("out-fifo-log");
    let fifo = dir.path("f.csv");
    mkfifo(&fifo);
    let out = run_within(
        ppybench()
            .args(["--batch", "--duration", "1s", "--force", "--log"])
            .arg(&fifo),
        20,
    );
    refused(out, &fifo, "--log FIFO --force").unwrap();
    assert!(is_fifo(&fifo));
}

/// Finding 2, `identify --log FIFO --force`.
#[test]
fn identify_refuses_a_fifo_as_its_log_at_once() {
    let dir = Scratch::new("out-fifo-identify");
    let fifo = dir.path("id.csv");
    mkfifo(&fifo);
    let out = run_within(
        ppybench()
            .args(["identify", "--duration", "10s", "--force", "--out"])
            .arg(dir.path("theta.toml"))
            .arg("--log")
            .arg(&fifo),
        20,
    );
    refused(out, &fifo, "identify --log FIFO --force").unwrap();
    assert!(!dir.path("theta.toml").exists());
}

/// Finding 2, `openloop --csv FIFO --force`.
#[test]
fn openloop_refuses_a_fifo_as_its_csv_at_once() {
    let dir = Scratch::new("out-fifo-openloop");
    let fifo = dir.path("o.csv");
    mkfifo(&fifo);
    let out = run_within(
        ppybench()
            .args([
                "openloop",
                "--input",
                "step:0.1",
                "--duration",
                "1s",
                "--force",
            ])
            .arg("--csv")
            .arg(&fifo),
        20,
    );
    refused(out, &fifo, "openloop --csv FIFO --force").unwrap();
}

/// Finding 2, `model --bode FIFO` (and `--ratio`).
#[test]
fn model_refuses_a_fifo_as_its_csv_at_once() {
    let dir = Scratch::new("out-fifo-model");
    let fifo = dir.path("b.csv");
    mkfifo(&fifo);
    for option in ["--bode", "--ratio"] {
        let out = run_within(ppybench().args(["model", option]).arg(&fifo), 20);
        refused(out, &fifo, &format!("model {option} FIFO")).unwrap();
    }
}

fn is_fifo(path: &Path) -> bool {
    use std::os::unix::fs::FileTypeExt;
    std::fs::symlink_metadata(path).is_ok_and(|m| m.file_type().is_fifo())
}

fn is_symlink(path: &Path) -> bool {
    std::fs::symlink_metadata(path).is_ok_and(|m| m.file_type().is_symlink())
}

/// A short log to export.
fn small_log(dir: &Scratch) -> PathBuf {
    common::record_log(dir, "run.csv", "2s")
}

/// Issue 25, finding 3: `export --force` replaced whatever was at `--out` (a FIFO, a symbolic
/// link; run as root, /dev/null itself). Only a regular file is replaced; anything else is
/// refused before anything is opened or renamed, exit 2, and left as it was.
#[test]
fn export_force_replaces_only_a_regular_file() {
    let dir = Scratch::new("out-export-force");
    let log = small_log(&dir);
    let precious = dir.path("precious.csv");
    std::fs::write(&precious, "mine\n").unwrap();
    let export = |to: &str, out: &Path| {
        run_within(
            ppybench()
                .arg("export")
                .arg(&log)
                .args(["--to", to, "--force", "--out"])
                .arg(out),
            30,
        )
    };
    let mut failures = Vec::new();
    for to in ["csv", "parquet"] {
        let fifo = dir.path(&format!("fifo.{to}"));
        mkfifo(&fifo);
        let link = dir.path(&format!("link.{to}"));
        std::os::unix::fs::symlink(&precious, &link).unwrap();
        let sub = dir.path(&format!("dir.{to}"));
        std::fs::create_dir(&sub).unwrap();
        for (what, target) in [
            ("FIFO", &fifo),
            ("symbolic link", &link),
            ("directory", &sub),
        ] {
            if let Err(e) = refused(export(to, target), target, &format!("--to {to} {what}")) {
                failures.push(e);
            }
        }
        if !is_fifo(&fifo) {
            failures.push(format!("--to {to}: the FIFO was replaced"));
        }
        if !is_symlink(&link) {
            failures.push(format!("--to {to}: the symbolic link was replaced"));
        }
        if !sub.is_dir() {
            failures.push(format!("--to {to}: the directory was replaced"));
        }
    }
    assert_eq!(std::fs::read_to_string(&precious).unwrap(), "mine\n");
    assert!(failures.is_empty(), "{failures:#?}");
    // A scratch device where this user may make one (root): refused like /dev/null would be.
    let null = dir.path("null.csv");
    let made = Command::new("mknod")
        .arg(&null)
        .args(["c", "1", "3"])
        .status();
    if made.is_ok_and(|s| s.success()) {
        refused(export("csv", &null), &null, "a device").unwrap();
        use std::os::unix::fs::FileTypeExt;
        assert!(std::fs::symlink_metadata(&null)
            .unwrap()
            .file_type()
            .is_char_device());
    }
    // /dev/null itself only now that a device has been refused: the check comes before any
    // open or rename, so this cannot touch it.
    for to in ["csv", "parquet"] {
        refused(
            export(to, Path::new("/dev/null")),
            Path::new("/dev/null"),
            "/dev/null",
        )
        .unwrap();
    }
    assert!(partials(&dir.0).is_empty(), "{:?}", listing(&dir.0));
}

/// Finding 3, the other half: the main command's `--log SYMLINK --force` wrote through the
/// link. The same rule as everywhere: a symbolic link is refused, and what it points to is
/// left alone.
#[test]
fn a_symlink_as_the_log_is_refused_like_everywhere() {
    let dir = Scratch::new("out-symlink-log");
    let precious = dir.path("precious.csv");
    std::fs::write(&precious, "mine\n").unwrap();
    let link = dir.path("link.csv");
    std::os::unix::fs::symlink(&precious, &link).unwrap();
    let out = run_within(
        ppybench()
            .args(["--batch", "--duration", "0.5s", "--force", "--log"])
            .arg(&link),
        30,
    );
    let out = refused(out, &link, "--log SYMLINK --force").unwrap();
    assert_has(&stderr(&out), "symbolic link");
    assert_eq!(std::fs::read_to_string(&precious).unwrap(), "mine\n");
    assert!(is_symlink(&link));
}

/// Must-hold 1: every output option, with a FIFO, a symbolic link and a directory at its
/// target: refused at once with exit 2 naming the target, which is left as it was.
#[test]
fn every_output_refuses_what_is_not_a_regular_file() {
    let dir = Scratch::new("out-every");
    let log = small_log(&dir);
    // (what, the command writing a target path, or writing the directory the target is in)
    type Build = Box<dyn Fn(&Path) -> Command>;
    let cmd = |args: &'static [&'static str], option: &'static str| -> Build {
        Box::new(move |target: &Path| {
            let mut c = ppybench();
            c.args(args).arg(option).arg(target);
            c
        })
    };
    let log_for = log.clone();
    let mut cases: Vec<(&str, Build)> = vec![
        (
            "--log",
            cmd(&["--batch", "--duration", "0.2s", "--force"], "--log"),
        ),
        (
            "--summary",
            cmd(&["--batch", "--duration", "0.2s", "--no-log"], "--summary"),
        ),
        (
            "identify --out",
            cmd(&["identify", "--duration", "10s", "--force"], "--out"),
        ),
        (
            "openloop --csv",
            cmd(
                &[
                    "openloop",
                    "--input",
                    "step:0.1",
                    "--duration",
                    "0.2s",
                    "--force",
                ],
                "--csv",
            ),
        ),
        ("model --bode", cmd(&["model"], "--bode")),
        ("model --ratio", cmd(&["model"], "--ratio")),
        (
            "replay --summary",
            Box::new(move |t: &Path| {
                let mut c = ppybench();
                c.args(["replay", "--batch"])
                    .arg(&log_for)
                    .arg("--summary")
                    .arg(t);
                c
            }),
        ),
    ];
    // Outputs inside a directory: the target is DIR/NAME.
    let in_dir = |args: &'static [&'static str], option: &'static str| -> Build {
        Box::new(move |target: &Path| {
            let mut c = ppybench();
            c.args(args).arg(option).arg(target.parent().unwrap());
            c
        })
    };
    cases.push((
        "model --plot DIR (fig5_separation_ratio.svg)",
        in_dir(&["model"], "--plot"),
    ));
    let log_for = log.clone();
    cases.push((
        "report --out DIR (errors.png)",
        Box::new(move |t: &Path| {
            let mut c = ppybench();
            c.arg("report")
                .arg(&log_for)
                .arg("--out")
                .arg(t.parent().unwrap());
            c
        }),
    ));
    cases.push((
        "compare --out DIR (compare.json)",
        in_dir(
            &[
                "compare",
                "--duration",
                "1s",
                "--set",
                "controller.identify.duration_s=10",
            ],
            "--out",
        ),
    ));
    let mut failures = Vec::new();
    for (i, (what, build)) in cases.iter().enumerate() {
        let case = dir.path(&format!("case{i}"));
        std::fs::create_dir(&case).unwrap();
        let name = match *what {
            w if w.contains("fig5") => "fig5_separation_ratio.svg",
            w if w.contains("errors.png") => "errors.png",
            w if w.contains("compare.json") => "compare.json",
            _ => "target.out",
        };
        // Looks like a summary: only the symbolic link can be the reason to refuse it.
        let precious = case.join("precious.txt");
        std::fs::write(&precious, "{\"mine\": 1}\n").unwrap();
        for kind in ["FIFO", "symbolic link", "directory"] {
            let sub = case.join(kind.replace(' ', "-"));
            std::fs::create_dir(&sub).unwrap();
            let target = sub.join(name);
            match kind {
                "FIFO" => mkfifo(&target),
                "symbolic link" => std::os::unix::fs::symlink(&precious, &target).unwrap(),
                _ => std::fs::create_dir(&target).unwrap(),
            }
            let out = run_within(&mut build(&target), 30);
            if let Err(e) = refused(out, &target, &format!("{what} at a {kind}")) {
                failures.push(e);
            }
            let kept = match kind {
                "FIFO" => is_fifo(&target),
                "symbolic link" => is_symlink(&target),
                _ => target.is_dir(),
            };
            if !kept {
                failures.push(format!("{what}: the {kind} was replaced"));
            }
        }
        if std::fs::read(&precious).unwrap() != b"{\"mine\": 1}\n" {
            failures.push(format!(
                "{what}: the file behind a symbolic link was written"
            ));
        }
    }
    assert!(
        failures.is_empty(),
        "{} failures: {failures:#?}",
        failures.len()
    );
}

/// A log long enough for an export to be caught in the middle (a 30-min batch-one run, ~40 MB
/// compressed, 1.8 M rows: its export takes seconds), made once for the signal tests.
fn long_log() -> PathBuf {
    static LOG: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    LOG.get_or_init(|| {
        let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("outputs-long-log");
        std::fs::create_dir_all(&dir).unwrap();
        let log = dir.join("long.csv.zst");
        if !log.exists() {
            // Under a name of its own until complete: a test run cut short leaves no half log.
            let part = dir.join(format!("long-{}.csv.zst", std::process::id()));
            run_ok(
                ppybench()
                    .args(["--batch", "--duration", "30m", "--speed", "max", "--log"])
                    .arg(&part),
            );
            std::fs::rename(&part, &log).unwrap();
        }
        log
    })
    .clone()
}

/// Start an export of the long log into `dir/NAME` (over an older file there), send `signal`
/// once its temporary exists, and return how it ended.
fn signal_export(dir: &Scratch, to: &str, signal: &str) -> (Option<Output>, PathBuf) {
    let log = long_log();
    let out = dir.path(&format!("out.{to}"));
    std::fs::write(&out, "old\n").unwrap();
    let child = ppybench()
        .arg("export")
        .arg(&log)
        .args(["--to", to, "--force", "--out"])
        .arg(&out)
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let pid = child.id().to_string();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || tx.send(child.wait_with_output()));
    let start = Instant::now();
    // Once the temporary holds data: the export is under way.
    while !std::fs::read_dir(&dir.0).unwrap().any(|e| {
        let e = e.unwrap();
        e.file_name().to_string_lossy().contains(".partial-")
            && e.metadata().is_ok_and(|m| m.len() > 0)
    }) {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "no temporary appeared"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    let sent = Command::new("kill")
        .args([&format!("-{signal}"), &pid])
        .status()
        .unwrap();
    assert!(sent.success());
    match rx.recv_timeout(Duration::from_secs(60)) {
        Ok(o) => (Some(o.unwrap()), out),
        Err(_) => {
            let _ = Command::new("kill").args(["-9", &pid]).status();
            (None, out)
        }
    }
}

/// Issue 25, finding 4: SIGINT, SIGTERM and SIGQUIT during an export left `.NAME.partial-PID`
/// files of tens of MB. The export stops at the next chunk with the signal's exit code; the
/// temporary is removed and the older file is as it was.
#[test]
fn an_interrupted_export_leaves_the_old_file_and_no_temporary() {
    let mut failures = Vec::new();
    for (signal, code, to) in [
        ("INT", 130, "csv"),
        ("TERM", 143, "parquet"),
        ("QUIT", 131, "csv"),
    ] {
        let dir = Scratch::new(&format!("out-export-{signal}"));
        let (out, target) = signal_export(&dir, to, signal);
        let Some(out) = out else {
            failures.push(format!("SIG{signal}: still running a minute later"));
            continue;
        };
        if out.status.code() != Some(code) {
            failures.push(format!(
                "SIG{signal}: exit {:?}, not {code}: {}",
                out.status,
                stderr(&out)
            ));
        }
        if std::fs::read_to_string(&target).ok().as_deref() != Some("old\n") {
            failures.push(format!("SIG{signal}: the older file was not kept"));
        }
        let left = partials(&dir.0);
        if !left.is_empty() {
            failures.push(format!("SIG{signal}: temporaries left: {left:?}"));
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

/// Finding 4: SIGHUP (a dropped SSH session) does not stop an export: it goes on to its end.
#[test]
fn a_hangup_does_not_stop_an_export() {
    let dir = Scratch::new("out-export-hup");
    let (out, target) = signal_export(&dir, "parquet", "HUP");
    let out = out.expect("still running a minute later");
    assert_eq!(
        out.status.code(),
        Some(0),
        "{:?} {}",
        out.status,
        stderr(&out)
    );
    assert_has(&common::stdout(&out), "1800000 of 1800000 rows");
    assert!(std::fs::metadata(&target).unwrap().len() > 1_000_000);
    assert!(partials(&dir.0).is_empty(), "{:?}", listing(&dir.0));
}

/// Finding 4: SIGKILL, which no handler sees, leaves its temporary; the next export of that
/// target clears it (its process is gone).
#[test]
fn a_killed_exports_temporary_is_cleared_by_the_next_export() {
    let dir = Scratch::new("out-export-kill");
    let (out, target) = signal_export(&dir, "csv", "KILL");
    assert!(out.is_some_and(|o| o.status.code().is_none()));
    assert_eq!(partials(&dir.0).len(), 1, "{:?}", listing(&dir.0));
    assert_eq!(std::fs::read_to_string(&target).unwrap(), "old\n");
    let log = small_log(&dir);
    run_ok(
        ppybench()
            .arg("export")
            .arg(&log)
            .args(["--to", "csv", "--force", "--out"])
            .arg(&target),
    );
    assert!(partials(&dir.0).is_empty(), "{:?}", listing(&dir.0));
}

/// `cmd` with the file size limit (`ulimit -f`, which any user may set) at `limit` bytes: a
/// write past it fails with EFBIG, as a full disk fails with ENOSPC.
#[allow(unsafe_code)] // setrlimit in the child between fork and exec
fn with_file_size_limit(cmd: &mut Command, limit: u64) -> &mut Command {
    use std::os::unix::process::CommandExt;
    // SAFETY: between fork and exec only setrlimit, which is async-signal-safe, on a struct of
    // the closure's own.
    unsafe {
        cmd.pre_exec(move || {
            let lim = libc::rlimit {
                rlim_cur: limit,
                rlim_max: limit,
            };
            if libc::setrlimit(libc::RLIMIT_FSIZE, &lim) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    cmd
}

/// Finding 4: an export that cannot be written whole (the file size limit here) fails with
/// an error naming the file, and leaves no partial or empty file.
#[test]
fn an_export_that_cannot_be_written_names_the_file_and_leaves_nothing() {
    let dir = Scratch::new("out-export-full");
    let log = common::record_log(&dir, "run.csv", "60s");
    let mut failures = Vec::new();
    for to in ["csv", "parquet"] {
        let sub = dir.path(to);
        std::fs::create_dir(&sub).unwrap();
        let target = sub.join(format!("x.{to}"));
        let mut cmd = ppybench();
        cmd.arg("export")
            .arg(&log)
            .args(["--to", to, "--out"])
            .arg(&target);
        let out = run_within(with_file_size_limit(&mut cmd, 200_000), 60);
        let Some(out) = out else {
            failures.push(format!("{to}: still running"));
            continue;
        };
        let err = stderr(&out);
        // Named once, in our words: parquet's "External: E: E" is E (an audit).
        if out.status.code() != Some(1)
            || err.matches(&target.display().to_string()).count() != 1
            || err.contains("External")
        {
            failures.push(format!("{to}: exit {:?}, error {err:?}", out.status));
        }
        let left = listing(&sub);
        if !left.is_empty() {
            failures.push(format!("{to}: left {left:?}"));
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

/// Issue 25, finding 7: `model --bode FILE` and `--ratio FILE` wrote over an existing FILE
/// (there was no `--force`). Refused without `--force`, naming the file; replaced with it.
#[test]
fn model_csv_files_are_replaced_only_with_force() {
    let dir = Scratch::new("out-model-force");
    for option in ["--bode", "--ratio"] {
        let file = dir.path(&format!("{}.csv", &option[2..]));
        std::fs::write(&file, "mine\n").unwrap();
        let out = ppybench()
            .args(["model", option])
            .arg(&file)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{option}: {}", stderr(&out));
        assert_has(&stderr(&out), &file.display().to_string());
        assert_has(&stderr(&out), "--force");
        assert_eq!(std::fs::read_to_string(&file).unwrap(), "mine\n");
        run_ok(ppybench().args(["model", "--force", option]).arg(&file));
        assert!(std::fs::read_to_string(&file).unwrap().contains(','));
    }
    assert!(partials(&dir.0).is_empty());
}

/// Finding 7: `compare --out DIR` run twice wrote over its three logs (and θ file and
/// compare.json). The second run is refused without `--force`, before it runs anything.
#[test]
fn compare_into_the_same_directory_twice_needs_force() {
    let dir = Scratch::new("out-compare-twice");
    let compare = |force: bool| {
        let mut c = ppybench();
        c.args(["compare", "--duration", "2s"])
            .args(["--set", "controller.identify.duration_s=10"])
            .arg("--out")
            .arg(&dir.0);
        if force {
            c.arg("--force");
        }
        c.output().unwrap()
    };
    let first = compare(false);
    assert_eq!(first.status.code(), Some(0), "{}", stderr(&first));
    let before: Vec<(String, Vec<u8>)> = listing(&dir.0)
        .into_iter()
        .map(|n| {
            let bytes = std::fs::read(dir.path(&n)).unwrap();
            (n, bytes)
        })
        .collect();
    assert_eq!(before.len(), 5, "{:?}", listing(&dir.0));
    let again = compare(false);
    assert_eq!(again.status.code(), Some(2), "{}", stderr(&again));
    assert_has(&stderr(&again), "--force");
    assert_has(&stderr(&again), &dir.0.display().to_string());
    for (name, bytes) in &before {
        assert_eq!(
            &std::fs::read(dir.path(name)).unwrap(),
            bytes,
            "{name} changed"
        );
    }
    let forced = compare(true);
    assert_eq!(forced.status.code(), Some(0), "{}", stderr(&forced));
    assert_eq!(listing(&dir.0).len(), 5, "{:?}", listing(&dir.0));
}

/// Finding 7: `identify --out th.toml` replaced an existing θ file without being asked. Like a
/// log, it is replaced only with `--force` (a θ file is the record of an identification that
/// fixed-mf runs and their logs name; losing one to a repeated command is losing data).
#[test]
fn identify_replaces_a_theta_file_only_with_force() {
    let dir = Scratch::new("out-identify-force");
    let theta = dir.path("th.toml");
    let identify = |extra: &[&str]| {
        ppybench()
            .args(["identify", "--duration", "10s", "--out"])
            .arg(&theta)
            .args(extra)
            .output()
            .unwrap()
    };
    let first = identify(&["--seed", "1"]);
    assert_eq!(first.status.code(), Some(0), "{}", stderr(&first));
    let text = std::fs::read_to_string(&theta).unwrap();
    let again = identify(&["--seed", "2"]);
    assert_eq!(again.status.code(), Some(2), "{}", stderr(&again));
    assert_has(&stderr(&again), &theta.display().to_string());
    assert_has(&stderr(&again), "--force");
    assert_eq!(std::fs::read_to_string(&theta).unwrap(), text);
    let forced = identify(&["--seed", "2", "--force"]);
    assert_eq!(forced.status.code(), Some(0), "{}", stderr(&forced));
    assert_ne!(std::fs::read_to_string(&theta).unwrap(), text);
    assert!(partials(&dir.0).is_empty());
}

/// Issue 25, finding 8: a summary that failed to be written (a full disk) left a 0-byte file.
/// Written to a temporary and renamed, it leaves nothing, or the older summary.
#[test]
fn a_summary_that_cannot_be_written_leaves_no_empty_file() {
    let dir = Scratch::new("out-summary-full");
    let fresh = dir.path("s2.json");
    let mut cmd = ppybench();
    cmd.args(["--batch", "--no-log", "--duration", "1s", "--summary"])
        .arg(&fresh);
    let out = run_within(with_file_size_limit(&mut cmd, 1000), 60).expect("finished");
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert_has(&stderr(&out), &fresh.display().to_string());
    assert_eq!(listing(&dir.0), Vec::<String>::new());
    // Over an older summary: the older one stays.
    let old = "{\"old\": true}\n";
    std::fs::write(&fresh, old).unwrap();
    let mut cmd = ppybench();
    cmd.args(["--batch", "--no-log", "--duration", "1s", "--summary"])
        .arg(&fresh);
    let out = run_within(with_file_size_limit(&mut cmd, 1000), 60).expect("finished");
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert_eq!(std::fs::read_to_string(&fresh).unwrap(), old);
    assert_eq!(listing(&dir.0), vec!["s2.json".to_string()]);
}

/// Finding 8 as the audit found it: `--summary` on a full 3 MB tmpfs (mounted in a mount
/// namespace of the test's own, so nothing is left behind; skipped where that is not allowed).
#[test]
fn a_summary_on_a_full_disk_leaves_nothing() {
    let dir = Scratch::new("out-summary-tmpfs");
    let full = dir.path("full");
    std::fs::create_dir_all(&full).unwrap();
    let Some(mount) = common::tmpfs_mount(&full, "3m", "outputs full disk") else {
        return;
    };
    // Fill the tmpfs, run, then list what is there but the filler.
    let script = format!(
        "{mount} || exit 99; dd if=/dev/zero of=\"$0/fill\" bs=4k 2>/dev/null; \
         \"$@\"; rc=$?; echo \"left:$(ls -A \"$0\" | grep -v '^fill$' | tr '\\n' ' ')\"; exit $rc"
    );
    let sum = full.join("s2.json");
    let mut cmd = Command::new("unshare");
    cmd.env("NO_COLOR", "1")
        .env("XDG_RUNTIME_DIR", common::runtime_dir())
        .args(["-rm", "sh", "-c", &script])
        .arg(&full)
        .arg(crate::common::binary())
        .args(["--batch", "--no-log", "--duration", "1s", "--summary"])
        .arg(&sum);
    let out = run_within(&mut cmd, 60).expect("finished");
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert_has(&stderr(&out), &sum.display().to_string());
    assert_has(&common::stdout(&out), "left:\n");
}

/// Must-hold 1: `--force` says the same in every command that has one: a regular file only,
/// never through a symbolic link.
#[test]
fn force_is_documented_the_same_everywhere() {
    let mut failures = Vec::new();
    for cmd in [
        &[][..],
        &["export"][..],
        &["openloop"][..],
        &["identify"][..],
        &["model"][..],
        &["compare"][..],
    ] {
        let out = ppybench().args(cmd).arg("--help").output().unwrap();
        let help = common::stdout(&out);
        // The option's line (its description may start on it), then the lines up to the next
        // option.
        let mut lines = help
            .lines()
            .skip_while(|l| !l.trim_start().starts_with("--force"));
        let Some(first) = lines.next() else {
            failures.push(format!("{cmd:?}: no --force"));
            continue;
        };
        let text = std::iter::once(first.trim_start().trim_start_matches("--force"))
            .chain(lines.take_while(|l| !l.trim_start().starts_with('-')))
            .flat_map(str::split_whitespace)
            .collect::<Vec<_>>()
            .join(" ");
        if !(text.contains("regular file") && text.contains("symbolic link")) {
            failures.push(format!("{cmd:?}: --force says {text:?}"));
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

/// Whole-file outputs leave no temporaries behind when they succeed, and replace an older file
/// (with `--force`) by renaming, so a reader holding the old one keeps reading the old one.
#[test]
fn whole_files_are_renamed_into_place() {
    let dir = Scratch::new("out-whole");
    let bode = dir.path("bode.csv");
    run_ok(ppybench().args(["model", "--bode"]).arg(&bode));
    let held = std::fs::File::open(&bode).unwrap();
    let old_len = held.metadata().unwrap().len();
    run_ok(ppybench().args(["model", "--force", "--bode"]).arg(&bode));
    // The old file is a different inode, unchanged; the new one took its name.
    use std::os::unix::fs::MetadataExt;
    assert_ne!(
        held.metadata().unwrap().ino(),
        std::fs::metadata(&bode).unwrap().ino()
    );
    assert_eq!(held.metadata().unwrap().len(), old_len);
    assert_eq!(listing(&dir.0), vec!["bode.csv".to_string()]);
}

/// An output in a directory where this user may not make files (no write permission) is
/// refused before the work, exit 2, naming the option and the directory: a summary, a θ file
/// and Bode data failed after the run, the identification or the report (a 5-s run, or a
/// 4-h one, then lost its summary), and a sweep's --log-dir left every point "did not
/// complete" with exit 0 (an audit). Root may write anywhere, so as root the binary runs as
/// `nobody` (setpriv).
#[test]
fn an_output_where_no_file_may_be_made_is_refused_before_the_work() {
    use std::os::unix::fs::PermissionsExt;
    let dir = Scratch::new("unwritable");
    let rt = dir.path("rt");
    std::fs::create_dir_all(&rt).unwrap();
    let ro = dir.path("ro");
    std::fs::create_dir_all(&ro).unwrap();
    std::fs::set_permissions(&dir.0, std::fs::Permissions::from_mode(0o777)).unwrap();
    std::fs::set_permissions(&rt, std::fs::Permissions::from_mode(0o777)).unwrap();
    std::fs::set_permissions(&ro, std::fs::Permissions::from_mode(0o555)).unwrap();
    let root = Command::new("id")
        .arg("-u")
        .output()
        .is_ok_and(|o| String::from_utf8_lossy(&o.stdout).trim() == "0");
    let as_user = |args: &[&str]| {
        let mut cmd = if root {
            let mut c = Command::new("setpriv");
            c.args(["--reuid=65534", "--regid=65534", "--clear-groups"])
                .arg(common::binary());
            c
        } else {
            Command::new(common::binary())
        };
        cmd.current_dir(&dir.0)
            .env("XDG_RUNTIME_DIR", &rt)
            .env("NO_COLOR", "1")
            .args(args)
            .output()
            .unwrap()
    };
    let cases: [(&[&str], &str); 4] = [
        (
            &[
                "--batch",
                "--no-log",
                "--duration",
                "5s",
                "--summary",
                "ro/s.json",
            ],
            "--summary ro/s.json: cannot create files in ro",
        ),
        (
            &["model", "--bode", "ro/sub/b.csv"],
            "--bode ro/sub/b.csv: cannot create files in ro",
        ),
        (
            &["--batch", "--duration", "1s", "--log", "ro/run.csv"],
            "--log ro/run.csv: cannot create files in ro",
        ),
        (
            &[
                "sweep",
                "--duration",
                "1s",
                "--out",
                "sw",
                "--log-dir",
                "ro/logs",
            ],
            "--log-dir ro/logs: cannot create files in ro",
        ),
    ];
    for (args, says) in cases {
        let t0 = Instant::now();
        let out = as_user(args);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {}", stderr(&out));
        assert_has(&stderr(&out), says);
        assert!(t0.elapsed() < Duration::from_secs(4), "{args:?} ran first");
    }
    // Where it may: as ever.
    let out = as_user(&[
        "--batch",
        "--no-log",
        "--duration",
        "1s",
        "--summary",
        "s.json",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
}

/// A sweep whose points cannot write their logs or their summaries ends with exit 1 (the table
/// of exit codes: a log that could not be written), not 0 with `"complete": true`; a point
/// whose log failed has no summary, so `--resume` runs it again; a summary not written is said
/// with its point, not only at the end (an audit).
#[test]
fn a_sweep_whose_points_cannot_be_written_fails_and_resumes() {
    let dir = Scratch::new("sweep-full");
    let out = dir.path("sw");
    let sweep = |limit: Option<u64>, resume: bool| {
        let mut cmd = ppybench();
        if resume {
            cmd.args(["sweep", "--resume"]).arg(&out);
        } else {
            cmd.args(["sweep", "--seeds", "1..2", "--duration", "2m", "--out"])
                .arg(&out)
                .arg("--log-dir")
                .arg(out.join("logs"));
        }
        if let Some(limit) = limit {
            with_file_size_limit(&mut cmd, limit);
        }
        cmd.output().unwrap()
    };
    let o = sweep(Some(100_000), false);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert_has(
        &stderr(&o),
        "2 of 2 points failed (the first, point-0001: log write failed",
    );
    assert!(!out.join("point-0001.json").exists());
    let o = sweep(None, true);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_has(&stderr(&o), "running the other 2");
    assert!(out.join("point-0002.json").exists());

    // Logs written, summaries not: each said as its point ends.
    let out2 = dir.path("sw2");
    let mut cmd = ppybench();
    cmd.args(["sweep", "--seeds", "1..2", "--duration", "10s", "--out"])
        .arg(&out2);
    let o = with_file_size_limit(&mut cmd, 2_000).output().unwrap();
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert_has(
        &stderr(&o),
        "point-0001 done, but its summary was not written: --out: cannot write",
    );
}
