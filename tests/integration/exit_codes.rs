//! Issue 25: one set of process rules and one table of exit codes for every command — 0 done,
//! 1 the run or the device failed, 2 bad arguments or inputs, 3 a `--fail-if` held, 128 + n
//! for a signal — and messages in the user's terms. Table-driven: for every subcommand a bad
//! argument and (where it takes one) a bad input; for each long-running one SIGINT, SIGTERM
//! and SIGQUIT (128 + n) and SIGHUP (it goes on to its end); for a short command that never
//! polls, a signal ending it with 128 + n.
//!
//! Each child gets a private runtime directory, and only the child a test started (its pid)
//! is ever signalled.

use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use ppybench::experiment::stop::{StopReason, StopRequest};

use crate::common::{self, ppybench, Scratch};

// ------------------------------------------------------------------------- helpers

/// The three signals that stop work, with the code each must end a process with.
const STOP_SIGNALS: [(&str, i32, StopRequest); 3] = [
    ("-INT", 130, StopRequest::Interrupt),
    ("-TERM", 143, StopRequest::Terminate),
    ("-QUIT", 131, StopRequest::Quit),
];

/// A child of this test, its output in files (a pipe nobody reads could block it); killed
/// (SIGKILL, by its pid) if the test ends while it still runs.
struct Child {
    child: std::process::Child,
    out: PathBuf,
    err: PathBuf,
}

impl Child {
    fn spawn(cmd: &mut Command, dir: &Scratch, name: &str) -> Child {
        let (out, err) = (
            dir.path(&format!("{name}.out")),
            dir.path(&format!("{name}.err")),
        );
        let child = cmd
            .env("XDG_RUNTIME_DIR", private_runtime(dir))
            .stdin(Stdio::null())
            .stdout(std::fs::File::create(&out).unwrap())
            .stderr(std::fs::File::create(&err).unwrap())
            .spawn()
            .unwrap();
        Child { child, out, err }
    }

    fn pid(&self) -> u32 {
        self.child.id()
    }

    fn running(&mut self) -> bool {
        self.child.try_wait().unwrap().is_none()
    }

    /// Send `sig` (`-INT`, …) to this child only; it must still be running.
    fn signal(&mut self, sig: &str) {
        assert!(self.running(), "finished before {sig}: {}", self.text());
        let ok = Command::new("kill")
            .args([sig, &self.pid().to_string()])
            .status()
            .unwrap()
            .success();
        assert!(ok, "kill {sig} {}", self.pid());
    }

    /// Wait for the end (at most `secs`): the status.
    fn wait(&mut self, secs: u64) -> ExitStatus {
        let t0 = Instant::now();
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                return status;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(secs),
                "still running after {secs} s: {}",
                self.text()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// What it printed, stdout then stderr.
    fn text(&self) -> String {
        let read = |p: &Path| std::fs::read_to_string(p).unwrap_or_default();
        read(&self.out) + &read(&self.err)
    }

    fn stdout(&self) -> String {
        std::fs::read_to_string(&self.out).unwrap_or_default()
    }
}

impl Drop for Child {
    fn drop(&mut self) {
        if self.running() {
            let _ = self.child.kill();
        }
        let _ = self.child.wait();
    }
}

/// A 0700 runtime directory of the test's own, for the runs' sockets.
fn private_runtime(dir: &Scratch) -> PathBuf {
    use std::os::unix::fs::PermissionsExt;
    let rt = dir.path("runtime");
    std::fs::create_dir_all(&rt).unwrap();
    std::fs::set_permissions(&rt, std::fs::Permissions::from_mode(0o700)).unwrap();
    rt
}

/// Wait until `ready` holds (at most `secs`, then fail naming `what`).
fn wait_until(secs: u64, what: &str, child: &mut Child, mut ready: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !ready() {
        assert!(child.running(), "ended before {what}: {}", child.text());
        assert!(
            t0.elapsed() < Duration::from_secs(secs),
            "no {what} in {secs} s: {}",
            child.text()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Whether the process has its signal watcher (the thread named `signals`): the process rules
/// are in place.
fn watcher_up(pid: u32) -> bool {
    let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) else {
        return false;
    };
    tasks.flatten().any(|t| {
        std::fs::read_to_string(t.path().join("comm")).is_ok_and(|c| c.trim() == "signals")
    })
}

/// Wait for the process rules (at most 3 s: a build without them has no watcher, and the test
/// then goes on to show what the signal does to it).
fn wait_for_rules(child: &mut Child) {
    let t0 = Instant::now();
    while !watcher_up(child.pid()) && t0.elapsed() < Duration::from_secs(3) && child.running() {
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Whether a plain-text log at `path` has a data row yet (the loop is running and polling).
/// Whether the log at `path` (plain, or a `.zst` still being written: what its blocks so far
/// decode to) holds a data row.
fn has_rows(path: &Path) -> bool {
    let Ok(mut bytes) = std::fs::read(path) else {
        return false;
    };
    if path.extension().is_some_and(|e| e == "zst") {
        let mut text = Vec::new();
        if let Ok(mut d) = zstd::stream::read::Decoder::new(&bytes[..]) {
            // A stream cut off mid-block ends in an error after what it could decode.
            let _ = std::io::Read::read_to_end(&mut d, &mut text);
        }
        bytes = text;
    }
    bytes
        .split(|&b| b == b'\n')
        .any(|line| line.first().is_some_and(u8::is_ascii_digit))
}

fn footer_reason(log: &Path) -> StopReason {
    common::read_log(log).0.expect("a footer").stop_reason
}

/// A short batch-one log to repeat or replay (`rerun`).
fn short_log(dir: &Scratch) -> PathBuf {
    common::record_log(dir, "source.csv", "2s")
}

/// A 10-minute `.csv.zst` log, made once for the whole test binary: long enough to replay and
/// draw (1–3 s) for a signal to come in the middle.
fn long_log() -> PathBuf {
    static MADE: Mutex<Option<PathBuf>> = Mutex::new(None);
    let mut made = MADE.lock().unwrap_or_else(|p| p.into_inner());
    if let Some(p) = made.as_ref() {
        return p.clone();
    }
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("exit-codes");
    std::fs::create_dir_all(&dir).unwrap();
    let log = dir.join(format!("long-{}.csv.zst", std::process::id()));
    common::run_ok(
        ppybench()
            .args(["--batch", "--duration", "10m", "--force", "--log"])
            .arg(&log),
    );
    *made = Some(log.clone());
    log
}

fn code_of(cmd: &mut Command) -> (Option<i32>, String) {
    let out = common::output_within(cmd, 120);
    let text = common::stdout(&out) + &common::stderr(&out);
    (out.status.code(), text)
}

// ------------------------------------------------------------------ bad arguments: 2

#[test]
fn every_subcommand_takes_a_bad_argument_as_2() {
    for sub in [
        &[][..],
        &["profile", "show"],
        &["profile", "check", "typical"],
        &["model"],
        &["openloop"],
        &["identify"],
        &["replay"],
        &["rerun"],
        &["compare"],
        &["sweep"],
        &["report"],
        &["export"],
        &["emulate"],
        &["ports"],
        &["conform"],
        &["ls"],
        &["attach"],
        &["stop"],
    ] {
        let (code, text) = code_of(ppybench().args(sub).arg("--no-such-option"));
        assert_eq!(code, Some(2), "{sub:?}: {text}");
        assert!(text.contains("--no-such-option"), "{sub:?}: {text}");
    }
}

#[test]
fn out_of_range_values_of_emulate_and_conform_are_bad_arguments() {
    // emulate --corrupt 2, nan and --drop inf gave 1 while --drop abc gave 2; conform --sign
    // took 1e308 and -5 (±2 V for 0.5 s, PASS) and nan (0 µV, FAIL). All are refused as
    // arguments now, before any device is opened (the port named does not exist).
    for args in [
        &["emulate", "--link", "unused", "--corrupt", "2"][..],
        &["emulate", "--link", "unused", "--corrupt", "nan"],
        &["emulate", "--link", "unused", "--drop", "inf"],
        &["emulate", "--link", "unused", "--drop", "abc"],
        &["emulate", "--link", "unused", "--drop", "-0.5"],
        &["emulate", "--link", "unused", "--v-max", "nan"],
        &["emulate", "--link", "unused", "--sensor-range", "0"],
        // A duration past what Duration holds panicked in the parser.
        &["emulate", "--link", "unused", "--stall-after", "1e300h"],
        &["emulate", "--link", "unused", "--hangup-after", "1e20s"],
        // A calibration store that is a file of the user's: it gave 1.
        &[
            "emulate",
            "--link",
            "unused",
            "--cal",
            "--cal-file",
            concat!(env!("CARGO_MANIFEST_DIR"), "/Cargo.toml"),
        ],
        // stop asked the run to stop, then failed on a 0-s wait; -1 and nan became 30 s.
        &["stop", "--yes", "none-such", "--wait", "0"],
        &["stop", "--yes", "none-such", "--wait", "-1"],
        &["stop", "--yes", "none-such", "--wait", "nan"],
        &["conform", "--port", "/nonexistent/daq", "--sign", "1e308"],
        &["conform", "--port", "/nonexistent/daq", "--sign", "-5"],
        &["conform", "--port", "/nonexistent/daq", "--sign", "nan"],
        &["conform", "--port", "/nonexistent/daq", "--sign", "0"],
        &["conform", "--port", "/nonexistent/daq", "--sign", "1.6"],
    ] {
        let (code, text) = code_of(ppybench().args(args));
        assert_eq!(code, Some(2), "{args:?}: {text}");
        let option = args[args.len() - 2];
        assert!(text.contains(option), "{args:?}: {text}");
        assert!(!text.contains("panicked"), "{args:?}: {text}");
    }
    // No run can have these names: a mistyped argument, not a run that ended (exit 1).
    for run in ["", "two words", "tab\there"] {
        let (code, text) = code_of(ppybench().args(["stop", "--yes", run]));
        assert_eq!(code, Some(2), "{run:?}: {text}");
        assert!(text.contains("is not a run's name"), "{run:?}: {text}");
    }
    // The bounds are said, so the user knows what to give.
    let (_, text) = code_of(ppybench().args(["conform", "--port", "x", "--sign", "-5"]));
    assert!(text.contains("0.05 to 1.5 V"), "{text}");
    let (code, text) = code_of(ppybench().args([
        "emulate", "--link", "unused", "--v-min", "1", "--v-max", "0.5",
    ]));
    assert_eq!(code, Some(2), "{text}");
    assert!(
        text.contains("--v-min 1 is not below --v-max 0.5"),
        "{text}"
    );
}

/// `--set KEY VALUE` (a space for the `=`) is named as such, with the word to type, where
/// clap alone said "the subcommand 'VALUE' cannot be used" (or, in sweep, named no fix).
#[test]
fn a_set_split_at_the_equals_sign_says_how_to_write_it() {
    for args in [
        &["--batch", "--set", "controller.estimator.beta", "0.1"][..],
        &[
            "sweep",
            "--seeds",
            "1..2",
            "--set",
            "controller.estimator.beta",
            "0.1",
        ],
    ] {
        let (code, text) = code_of(ppybench().args(args));
        assert_eq!(code, Some(2), "{args:?}: {text}");
        assert!(
            text.contains("--set controller.estimator.beta=0.1"),
            "{args:?}: {text}"
        );
    }
}

// --------------------------------------------------------------------- bad inputs: 2

#[test]
fn every_bad_input_is_2_and_names_the_input() {
    let dir = Scratch::new("exit-bad-input");
    let not_a_log = dir.path("not-a-log.csv");
    std::fs::write(&not_a_log, "a,b\n1,2\n").unwrap();
    let bad_theta = dir.path("theta.toml");
    std::fs::write(&bad_theta, "a1 = 1.0\na2 = 1.0\nb1 = 1.0\nb2 = -1e9\n").unwrap();
    let with_theta = dir.path("with-theta.toml");
    std::fs::write(
        &with_theta,
        format!(
            "[controller]\nkind = \"fixed-mf\"\n[controller.fixed_mf]\ntheta_file = {:?}\n",
            bad_theta.display().to_string()
        ),
    )
    .unwrap();
    let run_log = common::record_log(&dir, "run.csv", "1s");
    let regular = dir.path("regular.csv");
    std::fs::write(&regular, "1,2\n").unwrap();
    let s = |p: &Path| p.display().to_string();
    let (nl, bt, wt, rg) = (s(&not_a_log), s(&bad_theta), s(&with_theta), s(&regular));
    let rl = s(&run_log);
    let out = s(&dir.path("out"));
    let theta_out = s(&dir.path("identified.toml"));
    let range = "actuator.r_ohm=-1";
    let under_file = format!("{nl}/x.csv");
    // A FIFO given as a text input: opening it would wait for a writer for ever.
    let fifo = dir.path("fifo.toml");
    assert!(Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap()
        .success());
    let ff = s(&fifo);
    let cases: Vec<(Vec<&str>, &str)> =
        vec![
        // An option and a --set of its key: the --set won, and a 5-s run ran 100 s (an audit).
        (
            vec![
                "--batch",
                "--no-log",
                "--duration",
                "5s",
                "--set",
                "experiment.duration_s=100",
            ],
            "--duration 5s and --set 'experiment.duration_s=100' both set experiment.duration_s",
        ),
        (
            vec!["--batch", "--no-log", "--seed", "3", "--set", "experiment.seed=4"],
            "--seed 3 and --set 'experiment.seed=4' both set experiment.seed",
        ),
        // In a sweep, the keys it sets at every point (points.json named the other controller).
        (
            vec!["sweep", "--set", "controller.kind=pid", "--out", &out],
            "--set 'controller.kind=pid': controller.kind is set by the sweep: use --controllers",
        ),
        (
            vec!["sweep", "--seeds", "1..3", "--set", "experiment.seed=2", "--out", &out],
            "experiment.seed is set by the sweep: use --seeds",
        ),
        // '-' is no file name for model's data (it wrote a file named '-').
        (
            vec!["model", "--bode", "-"],
            "--bode -: model writes its report to standard output",
        ),
        // A profile that does not exist (1 in the main command and model before).
        (
            vec!["--batch", "--no-log", "--profile", "nope"],
            "no profile 'nope'",
        ),
        (vec!["model", "--profile", "nope"], "no profile 'nope'"),
        (vec!["profile", "show", "nope"], "no profile 'nope'"),
        (vec!["profile", "check", "nope"], "no profile 'nope'"),
        (
            vec![
                "openloop",
                "--profile",
                "nope",
                "--input",
                "step:0.1",
                "--duration",
                "1s",
            ],
            "no profile 'nope'",
        ),
        (
            vec!["identify", "--profile", "nope", "--out", &theta_out],
            "no profile 'nope'",
        ),
        (
            vec!["compare", "--profile", "nope", "--out", &out],
            "no profile 'nope'",
        ),
        (
            vec!["emulate", "--profile", "nope", "--link", "unused"],
            "no profile 'nope'",
        ),
        // A --set out of range.
        (vec!["--batch", "--no-log", "--set", range], range),
        (vec!["model", "--set", range], range),
        (vec!["profile", "check", "typical", "--set", range], range),
        (
            vec![
                "openloop",
                "--input",
                "step:0.1",
                "--duration",
                "1s",
                "--set",
                range,
            ],
            range,
        ),
        (vec!["identify", "--out", &theta_out, "--set", range], range),
        (vec!["compare", "--out", &out, "--set", range], range),
        (
            vec![
                "replay",
                "--batch",
                &rl,
                "--reestimate",
                "--set",
                "estimator.beta=-1",
            ],
            "--set 'estimator.beta=-1': controller.estimator.beta",
        ),
        // A θ file out of range, given or named by the profile.
        (
            vec![
                "--batch",
                "--no-log",
                "--controller",
                "fixed-mf",
                "--theta",
                &bt,
            ],
            "theta.toml:4",
        ),
        (vec!["profile", "check", &wt], "theta.toml:4"),
        // A file that is not a log.
        (vec!["replay", "--batch", &nl], "not a ppybench log"),
        (vec!["report", &nl, "--out", &out], "not a ppybench log"),
        (vec!["rerun", &nl], "not a ppybench log"),
        (
            vec!["export", &nl, "--to", "csv", "--out", &out],
            "not a ppybench log",
        ),
        (
            vec!["export", "/dev/null", "--to", "parquet", "--out", &out],
            "not a regular file",
        ),
        (
            vec!["--batch", "--no-log", "--profile", &nl],
            "not a ppybench log",
        ),
        // An excitation too short to identify from: refused before the plant is driven.
        (
            vec!["identify", "--out", &theta_out, "--duration", "2s"],
            "identification needs at least",
        ),
        // Text inputs that are not regular files: read until memory ran out, or blocked.
        (
            vec!["--batch", "--no-log", "--profile", "/dev/zero"],
            "cannot read profile /dev/zero: not a regular file",
        ),
        (
            vec![
                "--batch",
                "--no-log",
                "--controller",
                "fixed-mf",
                "--theta",
                "/dev/zero",
            ],
            "cannot read theta file /dev/zero: not a regular file",
        ),
        (vec!["profile", "check", &ff], "not a regular file"),
        // A replay's --speed is checked whether or not there is a screen to play at it.
        (
            vec!["replay", "--batch", &rl, "--speed", "nan"],
            "bad speed 'nan'",
        ),
        (vec!["replay", &rl, "--speed", "-1"], "bad speed '-1'"),
        // A negative time reaches its check (it was "unexpected argument '-5' found").
        (
            vec![
                "export", &rl, "--to", "csv", "--out", &out, "--start", "-5s",
            ],
            "invalid value '-5s' for '--start <TIME>'",
        ),
        (
            vec![
                "export", &rl, "--to", "csv", "--out", &out, "--every", "-1ms",
            ],
            "invalid value '-1ms' for '--every <DUR>'",
        ),
        // An output directory that is a file, and a file under a file.
        (
            vec!["compare", "--out", &nl, "--duration", "1s"],
            "exists and is a file, not a directory",
        ),
        (
            vec!["report", &rl, "--out", &nl],
            "exists and is a file, not a directory",
        ),
        (
            vec!["--batch", "--log", &under_file, "--duration", "1s"],
            "is a file, not a directory",
        ),
        // An emulator's link where none can be made: checked before the device starts.
        (
            vec!["emulate", "--link", &nl],
            "exists and is not a symbolic link",
        ),
        (
            vec!["emulate", "--link", "no-such-dir/daq"],
            "no-such-dir does not exist",
        ),
        // A path that is not a serial port ("Not a typewriter" before).
        (
            vec!["conform", "--port", &rg],
            "regular.csv is not a serial port (a regular file); see `ppybench ports`",
        ),
        (
            vec!["conform", "--port", "/dev/null"],
            "/dev/null is not a serial port (a character device that is not a terminal)",
        ),
        (
            vec!["--batch", "--no-log", "--plant", "serial", "--port", &rg],
            "regular.csv is not a serial port (a regular file)",
        ),
    ];
    let mut wrong = Vec::new();
    for (args, says) in &cases {
        let (code, text) = code_of(ppybench().current_dir(&dir.0).args(args));
        if code != Some(2) || !text.contains(says) || text.contains("panicked") {
            wrong.push(format!(
                "{args:?}: exit {code:?}, want 2 and {says:?}:\n{text}"
            ));
        }
    }
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
    // Nothing was written for any of them.
    assert!(!dir.path("out").exists() && !dir.path("identified.toml").exists());
}

#[test]
fn a_refused_value_names_only_what_the_user_typed_and_what_to_change() {
    // It quoted `--set 'experiment.duration_s=10.0' --set 'experiment.speed="max"'`, which
    // the user never typed (--duration 10s and --batch's own speed).
    let (code, text) = code_of(ppybench().args([
        "--batch",
        "--no-log",
        "--duration",
        "10s",
        "--set",
        "plant.sample_rate_hz=10",
    ]));
    assert_eq!(code, Some(2), "{text}");
    let line = text
        .lines()
        .find(|l| l.contains("error"))
        .unwrap_or_default();
    assert!(line.contains("--set 'plant.sample_rate_hz=10'"), "{line}");
    assert!(line.contains("experiment.output_filter_hz"), "{line}");
    for never_typed in ["experiment.duration_s=", "experiment.speed", "\"max\""] {
        assert!(!line.contains(never_typed), "{never_typed}: {line}");
    }
    // What to change: the key at fault, with the --set that would do it.
    assert!(
        line.contains("--set experiment.output_filter_hz="),
        "{line}"
    );
    // An option is named as an option.
    let (code, text) = code_of(ppybench().args([
        "--batch",
        "--no-log",
        "--duration",
        "1ms",
        "--set",
        "plant.sample_rate_hz=100",
        "--set",
        "experiment.output_filter_hz=10",
    ]));
    assert_eq!(code, Some(2), "{text}");
    assert!(text.contains("--duration "), "{text}");
    assert!(!text.contains("experiment.duration_s="), "{text}");
    // identify's --duration is named as typed too.
    let (code, text) =
        code_of(ppybench().args(["identify", "--duration", "2ms", "--out", "unused.toml"]));
    assert_eq!(code, Some(2), "{text}");
    assert!(text.contains("--duration "), "{text}");
    assert!(!text.contains("--set"), "{text}");
}

#[test]
fn a_date_time_for_a_number_is_named_by_key_and_line() {
    // `invalid type: map, expected f64` said neither the key nor what a date-time is.
    let dir = Scratch::new("exit-date-time");
    let file = dir.path("p.toml");
    std::fs::write(
        &file,
        "name = \"x\"\n\n[actuator]\nr_ohm = 1979-05-27T07:32:00Z\n",
    )
    .unwrap();
    let (code, text) = code_of(ppybench().args(["profile", "check"]).arg(&file));
    assert_eq!(code, Some(2), "{text}");
    assert!(
        text.contains(
            "p.toml:4:9: actuator.r_ohm: expected a number, found a date-time (1979-05-27T07:32:00Z)"
        ),
        "{text}"
    );
    assert!(!text.contains("invalid type: map"), "{text}");
    // A whole number past 64 bits: said so, without serde's "` as i128".
    let big = dir.path("big.toml");
    std::fs::write(
        &big,
        "name = \"x\"\n[experiment]\nseed = 99999999999999999999\n",
    )
    .unwrap();
    let (code, text) = code_of(ppybench().args(["profile", "check"]).arg(&big));
    assert_eq!(code, Some(2), "{text}");
    assert!(
        text.contains("experiment.seed: expected a whole number, found the whole number 99999999999999999999, past 64 bits"),
        "{text}"
    );
    // The main command refuses the same file with the same words, and exit 2.
    let (code, text) = code_of(
        ppybench()
            .args(["--batch", "--no-log", "--profile"])
            .arg(&file),
    );
    assert_eq!(code, Some(2), "{text}");
    assert!(
        text.contains("actuator.r_ohm: expected a number, found a date-time"),
        "{text}"
    );
}

// ------------------------------------------------------------------------- conform

/// `ppybench emulate` on a link in `dir`, with `extra`; the link once it is there.
fn emulator(dir: &Scratch, name: &str, extra: &[&str]) -> (Child, PathBuf) {
    let link = dir.path(&format!("{name}.daq"));
    let mut child = Child::spawn(
        ppybench()
            .args(["emulate", "--link"])
            .arg(&link)
            .args(extra),
        dir,
        name,
    );
    let l = link.clone();
    wait_until(20, "link", &mut child, || {
        std::fs::symlink_metadata(&l).is_ok()
    });
    (child, link)
}

#[test]
fn conform_refuses_a_sign_outside_the_devices_range_before_driving_it() {
    // --sign within 0.05–1.5 V but beyond the ±1 V the device's ID states: exit 2 after HELLO,
    // before any check drives the output (it was clamped to the range and driven).
    let dir = Scratch::new("exit-conform-sign");
    let (_emu, link) = emulator(&dir, "emu", &["--v-min", "-1", "--v-max", "1"]);
    let (code, text) = code_of(
        ppybench()
            .args(["conform", "--sign", "1.2", "--port"])
            .arg(&link),
    );
    assert_eq!(code, Some(2), "{text}");
    assert!(
        text.contains("--sign 1.2: outside the device's output range -1.000…1.000 V"),
        "{text}"
    );
    let checks: Vec<&str> = text
        .lines()
        .filter(|l| {
            ["PASS", "FAIL", "WARN", "SKIP"]
                .iter()
                .any(|t| l.starts_with(t))
        })
        .collect();
    assert_eq!(checks.len(), 1, "only hello ran: {text}");
    assert!(checks[0].starts_with("PASS  hello"), "{text}");
    // So is a --period-us the device does not take: every streaming check FAILed on it, as if
    // the device were at fault (exit 1).
    for period in ["1", "4294967295"] {
        let (code, text) = code_of(
            ppybench()
                .args(["conform", "--period-us", period, "--port"])
                .arg(&link),
        );
        assert_eq!(code, Some(2), "{text}");
        assert!(
            text.contains(&format!(
                "--period-us {period}: outside the periods this device takes"
            )),
            "{text}"
        );
        assert!(!text.contains("FAIL"), "{text}");
    }
}

/// Forward bytes between `host` (the terminal conform opens) and the emulator at `device`,
/// answering CONFIGURE of 50 001 µs with an ACK where the emulator refuses it: a device of
/// document revision 1.0, which allowed periods up to 1 s.
fn revision_1_0_proxy(
    mut host: serialport::TTYPort,
    device: &Path,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> std::thread::JoinHandle<()> {
    use ppybench::plant::serial::protocol::{error_code, kind, Decoder, Frame, MAX_PERIOD_US};
    use serialport::SerialPort;
    use std::io::{Read, Write};
    use std::sync::atomic::Ordering;
    let mut dev = serialport::new(device.to_str().unwrap(), 115_200)
        .timeout(Duration::from_millis(1))
        .open_native()
        .unwrap_or_else(|e| panic!("the emulator at {}: {e}", device.display()));
    host.set_timeout(Duration::from_millis(1)).unwrap();
    // One thread a direction: a single thread polling both sides in turn held each byte up to
    // a poll of the other side, and the same-seq check (two SETs within a sample) then failed
    // on a loaded machine.
    let (mut host_in, mut dev_out) = (
        host.try_clone_native().unwrap(),
        dev.try_clone_native().unwrap(),
    );
    let upstream = stop.clone();
    let up = std::thread::spawn(move || {
        let mut buf = [0u8; 4096];
        while !upstream.load(Ordering::Relaxed) {
            if let Ok(n) = host_in.read(&mut buf) {
                if n > 0 && dev_out.write_all(&buf[..n]).is_err() {
                    return;
                }
            }
        }
    });
    std::thread::spawn(move || {
        let mut decoder = Decoder::new();
        let mut buf = [0u8; 4096];
        while !stop.load(Ordering::Relaxed) {
            if let Ok(n) = dev.read(&mut buf) {
                let mut frames = Vec::new();
                decoder.push(&buf[..n], |f| frames.extend(f.ok()));
                for f in frames {
                    let f = match f {
                        Frame::Error {
                            code,
                            about,
                            detail,
                        } if code == error_code::BAD_RATE
                            && about == kind::CONFIGURE
                            && detail == MAX_PERIOD_US + 1 =>
                        {
                            Frame::Ack {
                                of: kind::CONFIGURE,
                            }
                        }
                        f => f,
                    };
                    if host.write_all(&f.to_wire()).is_err() {
                        let _ = up.join();
                        return;
                    }
                }
            }
        }
        // Joined with its other half, so that no thread of this attempt outlives it.
        let _ = up.join();
    })
}

#[test]
fn conform_warns_a_revision_1_0_device_and_passes_it() {
    // Must-hold 7: a device that acknowledges a period above 50 ms speaks the same protocol
    // version; it gets a WARN naming revision 1.1's rule, counted, and exit 0 — not a FAIL.
    use serialport::SerialPort;
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;
    // A conformance run times its checks to the millisecond: it waits its turn with the
    // real-time tests (beside the suite, `older-ignored` failed in CI with 286 answers late).
    let _rt = crate::serial::realtime();
    let dir = Scratch::new("exit-conform-warn");
    let (_emu, link) = emulator(&dir, "emu", &[]);
    let judged = crate::serial::conform_judged("a revision-1.0 device's conformance", || {
        let (master, slave) = serialport::TTYPort::pair().unwrap();
        let host_path = slave.name().unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let proxy = revision_1_0_proxy(master, &link, stop.clone());
        let (code, text) = code_of(ppybench().args(["conform", "--port", &host_path]));
        stop.store(true, Ordering::Relaxed);
        proxy.join().unwrap();
        drop(slave);
        // The WARN answers CONFIGURE, which no timing decides: judged whatever the machine did.
        let configure = text
            .lines()
            .find(|l| l.contains(" configure "))
            .unwrap_or_default();
        assert!(configure.starts_with("WARN  configure"), "{text}");
        assert!(configure.contains("revision-1.0"), "{configure}");
        assert!(
            configure.contains("revision 1.1 requires BAD_RATE"),
            "{configure}"
        );
        (code, text)
    });
    let Some((code, text)) = judged else {
        return;
    };
    assert_eq!(code, Some(0), "{text}");
    assert!(
        text.contains("18 passed, 1 warned, 0 failed, 17 skipped"),
        "{text}"
    );
}

// ------------------------------------------- long-running commands and stop signals

/// Start `args` (in `dir`), wait until `ready`, send each stop signal in turn to a fresh
/// child, and check its exit code and, through `after`, what it left.
fn each_stop_signal(
    dir: &Scratch,
    name: &str,
    args: impl Fn(&str) -> Vec<String>,
    ready: impl Fn(&str, &mut Child),
    after: impl Fn(&str, StopRequest, &Child),
) {
    for (sig, code, why) in STOP_SIGNALS {
        let tag = format!("{name}{sig}");
        let mut child = Child::spawn(ppybench().current_dir(&dir.0).args(args(&tag)), dir, &tag);
        ready(&tag, &mut child);
        child.signal(sig);
        let status = child.wait(60);
        assert_eq!(
            status.code(),
            Some(code),
            "{tag}: {status:?}\n{}",
            child.text()
        );
        after(&tag, why, &child);
    }
}

fn strings(words: &[&str]) -> Vec<String> {
    words.iter().map(|w| w.to_string()).collect()
}

#[test]
fn batch_ends_on_each_stop_signal_with_its_code_and_footer() {
    let dir = Scratch::new("exit-sig-batch");
    each_stop_signal(
        &dir,
        "batch",
        |tag| {
            strings(&[
                "--batch",
                "--duration",
                "10m",
                "--speed",
                "2",
                "--log",
                &format!("{tag}.csv"),
            ])
        },
        |tag, child| {
            wait_until(30, "rows", child, || {
                has_rows(&dir.path(&format!("{tag}.csv")))
            })
        },
        |tag, why, _| {
            assert_eq!(
                footer_reason(&dir.path(&format!("{tag}.csv"))),
                StopReason::Requested(why)
            )
        },
    );
}

#[test]
fn compare_ends_on_each_stop_signal_with_its_code_and_footers() {
    let dir = Scratch::new("exit-sig-compare");
    each_stop_signal(
        &dir,
        "compare",
        |tag| {
            strings(&[
                "compare",
                "--duration",
                "10m",
                "--set",
                "experiment.speed=2",
                "--out",
                tag,
            ])
        },
        |tag, child| {
            let log = dir.path(tag).join("batch-one_adaptive.csv.zst");
            wait_until(60, "rows", child, || has_rows(&log))
        },
        |tag, why, _| {
            for c in ["adaptive", "pid", "fixed-mf"] {
                let log = dir.path(tag).join(format!("batch-one_{c}.csv.zst"));
                assert_eq!(footer_reason(&log), StopReason::Requested(why), "{c}");
            }
        },
    );
}

#[test]
fn identify_ends_on_each_stop_signal_with_its_code() {
    // It ended with 1 ("identification did not complete: interrupted (SIGINT)").
    let dir = Scratch::new("exit-sig-identify");
    each_stop_signal(
        &dir,
        "identify",
        |tag| {
            strings(&[
                "identify",
                "--duration",
                "30m",
                "--log",
                &format!("{tag}.csv"),
                "--out",
                &format!("{tag}.toml"),
            ])
        },
        |tag, child| {
            wait_until(30, "rows", child, || {
                has_rows(&dir.path(&format!("{tag}.csv")))
            })
        },
        |tag, why, _| {
            assert_eq!(
                footer_reason(&dir.path(&format!("{tag}.csv"))),
                StopReason::Requested(why)
            );
            assert!(
                !dir.path(&format!("{tag}.toml")).exists(),
                "a θ file from a cut excitation"
            );
        },
    );
}

#[test]
fn openloop_ends_on_each_stop_signal_with_its_code_and_footer() {
    let dir = Scratch::new("exit-sig-openloop");
    each_stop_signal(
        &dir,
        "openloop",
        |tag| {
            strings(&[
                "openloop",
                "--input",
                "sine:0.5@0.5",
                "--duration",
                "30m",
                "--csv",
                &format!("{tag}.csv"),
            ])
        },
        |tag, child| {
            wait_until(30, "rows", child, || {
                has_rows(&dir.path(&format!("{tag}.csv")))
            })
        },
        |tag, why, _| {
            assert_eq!(
                footer_reason(&dir.path(&format!("{tag}.csv"))),
                StopReason::Requested(why)
            )
        },
    );
}

#[test]
fn rerun_ends_on_each_stop_signal_with_its_code_and_footer() {
    let dir = Scratch::new("exit-sig-rerun");
    let source = short_log(&dir).display().to_string();
    each_stop_signal(
        &dir,
        "rerun",
        |tag| {
            strings(&[
                "rerun",
                &source,
                "--duration",
                "10m",
                "--speed",
                "2",
                "--log",
                &format!("{tag}.csv"),
            ])
        },
        |tag, child| {
            wait_until(30, "rows", child, || {
                has_rows(&dir.path(&format!("{tag}.csv")))
            })
        },
        |tag, why, _| {
            assert_eq!(
                footer_reason(&dir.path(&format!("{tag}.csv"))),
                StopReason::Requested(why)
            )
        },
    );
}

#[test]
fn replay_batch_ends_on_each_stop_signal_with_its_code() {
    // It died by the signal (no exit code at all).
    let dir = Scratch::new("exit-sig-replay");
    let log = long_log().display().to_string();
    each_stop_signal(
        &dir,
        "replay",
        |tag| {
            strings(&[
                "replay",
                "--batch",
                &log,
                "--summary",
                &format!("{tag}.json"),
            ])
        },
        |_, child| wait_for_rules(child),
        |tag, _, _| {
            assert!(
                !dir.path(&format!("{tag}.json")).exists(),
                "{tag}: a summary"
            )
        },
    );
}

#[test]
fn emulate_ends_on_each_stop_signal_with_its_code_and_removes_its_link() {
    // It exited 0 on SIGINT.
    let dir = Scratch::new("exit-sig-emulate");
    each_stop_signal(
        &dir,
        "emulate",
        |tag| strings(&["emulate", "--link", &format!("{tag}.daq")]),
        |tag, child| {
            let link = dir.path(&format!("{tag}.daq"));
            wait_until(20, "link", child, || {
                std::fs::symlink_metadata(&link).is_ok()
            })
        },
        |tag, _, _| {
            assert!(
                std::fs::symlink_metadata(dir.path(&format!("{tag}.daq"))).is_err(),
                "{tag}"
            )
        },
    );
}

#[test]
fn a_short_command_that_does_not_poll_ends_on_a_signal_with_its_code() {
    // `report` draws (1–3 s here) and never polls a stop flag: it is ended with 128 + n, and
    // leaves no figure half-written. It died by the signal.
    let dir = Scratch::new("exit-sig-report");
    let log = long_log().display().to_string();
    each_stop_signal(
        &dir,
        "report",
        |tag| strings(&["report", &log, "--out", tag]),
        |_, child| wait_for_rules(child),
        |tag, _, _| {
            let partial = std::fs::read_dir(dir.path(tag))
                .into_iter()
                .flatten()
                .flatten()
                .filter(|e| e.file_name().to_string_lossy().contains(".partial-"))
                .count();
            assert_eq!(partial, 0, "{tag}: temporaries left");
        },
    );
}

// ---------------------------------------------------------------- SIGHUP: goes on

/// Start `args` (in `dir`), wait until `ready`, send SIGHUP, and expect it to go on to its
/// end: exit 0; the caller checks the outputs.
fn through_sighup(dir: &Scratch, name: &str, args: &[&str], ready: impl Fn(&mut Child)) -> Child {
    let mut child = Child::spawn(ppybench().current_dir(&dir.0).args(args), dir, name);
    ready(&mut child);
    child.signal("-HUP");
    let status = child.wait(120);
    assert_eq!(
        status.code(),
        Some(0),
        "{name}: {status:?}\n{}",
        child.text()
    );
    child
}

#[test]
fn batch_goes_on_through_sighup() {
    let dir = Scratch::new("exit-hup-batch");
    let log = dir.path("run.csv");
    through_sighup(
        &dir,
        "batch",
        &[
            "--batch",
            "--duration",
            "20s",
            "--speed",
            "10",
            "--log",
            "run.csv",
            "--summary",
            "run.json",
        ],
        |child| wait_until(30, "rows", child, || has_rows(&log)),
    );
    let (footer, rows) = common::read_log(&log);
    assert_eq!(footer.expect("footer").stop_reason, StopReason::Completed);
    assert_eq!(rows, 20_000);
    assert_eq!(
        common::json(&dir.path("run.json"))["stop_reason"],
        "completed"
    );
}

#[test]
fn compare_goes_on_through_sighup() {
    // SIGHUP killed it, mid-run (finding 5).
    let dir = Scratch::new("exit-hup-compare");
    let log = dir.path("out").join("batch-one_adaptive.csv.zst");
    through_sighup(
        &dir,
        "compare",
        &[
            "compare",
            "--duration",
            "4s",
            "--set",
            "experiment.speed=2",
            "--out",
            "out",
        ],
        |child| wait_until(60, "rows", child, || has_rows(&log)),
    );
    assert!(dir.path("out").join("compare.json").exists());
    for c in ["adaptive", "pid", "fixed-mf"] {
        let log = dir.path("out").join(format!("batch-one_{c}.csv.zst"));
        assert_eq!(footer_reason(&log), StopReason::Completed, "{c}");
    }
}

#[test]
fn identify_goes_on_through_sighup() {
    // SIGHUP killed it (finding 5).
    let dir = Scratch::new("exit-hup-identify");
    let child = through_sighup(
        &dir,
        "identify",
        &["identify", "--duration", "1h", "--out", "theta.toml"],
        wait_for_rules,
    );
    assert!(dir.path("theta.toml").exists(), "{}", child.text());
    assert!(child.stdout().contains("identified on"), "{}", child.text());
}

#[test]
fn openloop_goes_on_through_sighup() {
    // SIGHUP killed it (finding 5).
    let dir = Scratch::new("exit-hup-openloop");
    let child = through_sighup(
        &dir,
        "openloop",
        &["openloop", "--input", "sine:0.5@0.5", "--duration", "1h"],
        wait_for_rules,
    );
    assert!(
        child.stdout().contains("openloop: 3600000 samples"),
        "{}",
        child.text()
    );
}

#[test]
fn rerun_goes_on_through_sighup() {
    let dir = Scratch::new("exit-hup-rerun");
    let source = short_log(&dir).display().to_string();
    let log = dir.path("again.csv");
    through_sighup(
        &dir,
        "rerun",
        &[
            "rerun",
            &source,
            "--duration",
            "20s",
            "--speed",
            "10",
            "--log",
            "again.csv",
        ],
        |child| wait_until(30, "rows", child, || has_rows(&log)),
    );
    let (footer, rows) = common::read_log(&log);
    assert_eq!(footer.expect("footer").stop_reason, StopReason::Completed);
    assert_eq!(rows, 20_000);
}

#[test]
fn replay_batch_goes_on_through_sighup() {
    // SIGHUP killed it (finding 5).
    let dir = Scratch::new("exit-hup-replay");
    let log = long_log().display().to_string();
    let child = through_sighup(
        &dir,
        "replay",
        &["replay", "--batch", &log, "--summary", "replayed.json"],
        wait_for_rules,
    );
    assert!(
        child
            .stdout()
            .contains("recomputed checkpoints equal the run's own summary"),
        "{}",
        child.text()
    );
    assert!(dir.path("replayed.json").exists());
}

#[test]
fn emulate_goes_on_through_sighup() {
    // A device others may be running on does not go away with the terminal it started in (it
    // quit on SIGHUP); a stop signal still ends it, with its code.
    let dir = Scratch::new("exit-hup-emulate");
    let (mut emu, link) = emulator(&dir, "emu", &[]);
    emu.signal("-HUP");
    std::thread::sleep(Duration::from_millis(700));
    assert!(emu.running(), "ended on SIGHUP: {}", emu.text());
    assert!(std::fs::symlink_metadata(&link).is_ok(), "the link went");
    emu.signal("-INT");
    assert_eq!(emu.wait(30).code(), Some(130), "{}", emu.text());
}

// --------------------------------------------------------------------- the screens

#[test]
fn the_replay_player_ends_on_each_stop_signal_and_ctrl_c_with_their_codes() {
    // It exited 0 on SIGINT, SIGTERM and SIGQUIT, and on Ctrl-C; a live run gives 130/143/131.
    let dir = Scratch::new("exit-tui-replay");
    let log = short_log(&dir).display().to_string();
    for (how, code) in [
        ("-INT", 130),
        ("-TERM", 143),
        ("-QUIT", 131),
        ("ctrl-c", 130),
    ] {
        let mut tui = common::pty::start(80, 24, &["replay", &log, "--speed", "1"]);
        assert!(tui.wait_for("REPLAY", 20), "{how}: no player");
        if how == "ctrl-c" {
            tui.key(b"\x03");
        } else {
            tui.signal(how);
        }
        let (status, text) = tui.wait_exit(20);
        assert_eq!(status.code(), Some(code), "{how}: {text}");
    }
}

#[test]
fn the_tui_ends_on_sigquit_with_131_and_its_footer() {
    let dir = Scratch::new("exit-tui-quit");
    let log = dir.path("run.csv");
    let log_arg = log.display().to_string();
    let tui = common::pty::start(
        80,
        24,
        &["--speed", "5", "--duration", "10m", "--log", &log_arg],
    );
    assert!(tui.wait_for("displacement", 20), "no screen");
    tui.signal("-QUIT");
    let (status, text) = tui.wait_exit(20);
    assert_eq!(status.code(), Some(131), "{text}");
    assert_eq!(
        footer_reason(&log),
        StopReason::Requested(StopRequest::Quit)
    );
}

// ---------------------------------------------------------------------- the table

#[test]
fn the_exit_code_table_is_the_same_in_help_and_the_usage_doc() {
    // One table: --help's rows (code, meaning), each a row of docs/usage.md's table (moved
    // there from the README, issue 27), and every
    // subcommand's --help shows it too.
    let out = common::run_ok(ppybench().arg("--help"));
    let help = common::stdout(&out);
    let rows: Vec<(String, String)> = help
        .lines()
        .skip_while(|l| !l.starts_with("Exit codes"))
        .skip(1)
        .map_while(|l| {
            let t = l.trim_start();
            let (code, what) = t.split_once("  ")?;
            code.parse::<u8>().ok()?;
            Some((code.to_string(), what.trim().to_string()))
        })
        .collect();
    let codes: Vec<&str> = rows.iter().map(|(c, _)| c.as_str()).collect();
    assert_eq!(codes, ["0", "1", "2", "3", "130", "131", "143"], "{help}");
    let doc = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/usage.md"))
        .unwrap();
    for (code, what) in &rows {
        let row = format!("| {code} | {} |", what.replace('|', "\\|"));
        assert!(doc.contains(&row), "docs/usage.md lacks {row}");
    }
    for sub in ["model", "replay", "conform", "emulate", "ls"] {
        let out = common::run_ok(ppybench().args([sub, "--help"]));
        let text = common::stdout(&out);
        for (code, what) in &rows {
            assert!(
                text.contains(&format!("{code}  {what}")),
                "{sub} --help: {text}"
            );
        }
    }
}

/// `emulate --link` replaces only a link an emulator left to a terminal that is gone: a second
/// emulator took over a live one's link (and removed it as it ended, leaving the first without
/// one), and a link of the user's to a file was deleted (an audit).
#[test]
fn emulate_replaces_only_a_stale_link_of_its_own_kind() {
    let dir = Scratch::new("emulate-links");
    let link = dir.path("daq");
    let mut first = ppybench()
        .args(["emulate", "--link"])
        .arg(&link)
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let t0 = std::time::Instant::now();
    while std::fs::read_link(&link).is_err() {
        assert!(t0.elapsed() < std::time::Duration::from_secs(20), "no link");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let live = std::fs::read_link(&link).unwrap();
    let (code, text) = code_of(ppybench().args(["emulate", "--link"]).arg(&link));
    assert_eq!(code, Some(2), "{text}");
    assert!(text.contains("a terminal that is open"), "{text}");
    assert_eq!(std::fs::read_link(&link).unwrap(), live);
    let _ = Command::new("kill")
        .args(["-INT", &first.id().to_string()])
        .status();
    first.wait().unwrap();

    std::fs::write(dir.path("mine"), "precious").unwrap();
    let mine = dir.path("mine.link");
    std::os::unix::fs::symlink("mine", &mine).unwrap();
    let (code, text) = code_of(ppybench().args(["emulate", "--link"]).arg(&mine));
    assert_eq!(code, Some(2), "{text}");
    assert!(text.contains("not one an emulator left"), "{text}");
    assert_eq!(std::fs::read_link(&mine).unwrap(), Path::new("mine"));
}
