//! Helpers shared by the end-to-end tests: the binary, scratch directories.
#![allow(dead_code)]

pub mod mem_port;
pub mod pty;
pub mod skip;

use std::path::PathBuf;
use std::process::Command;

/// The binary under test: this build's, or the one `PPYBENCH_TEST_BIN` names — how a new test
/// is shown to fail on an older binary (`PPYBENCH_TEST_BIN=old/ppybench cargo test …`).
pub fn binary() -> PathBuf {
    std::env::var_os("PPYBENCH_TEST_BIN")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_BIN_EXE_ppybench")))
}

pub fn ppybench() -> Command {
    let mut c = Command::new(binary());
    c.env("NO_COLOR", "1").env("XDG_RUNTIME_DIR", runtime_dir());
    c
}

/// The runtime directory the tests' runs put their sockets in (not the user's own); a test of
/// the sockets uses a scratch one of its own.
pub fn runtime_dir() -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("runtime");
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A fresh scratch directory for one test (removed on drop).
pub struct Scratch(pub PathBuf);

impl Scratch {
    pub fn new(name: &str) -> Scratch {
        let dir = std::env::temp_dir().join(format!("ppybench-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Scratch(dir)
    }

    pub fn path(&self, file: &str) -> PathBuf {
        self.0.join(file)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Run a command of the binary; it must succeed (its stderr is shown if not).
pub fn run_ok(cmd: &mut Command) -> std::process::Output {
    let out = cmd.output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    out
}

/// `text` must contain `want` (the whole text is shown if not).
pub fn assert_has(text: &str, want: &str) {
    assert!(text.contains(want), "no {want:?} in:\n{text}");
}

pub fn stderr(out: &std::process::Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

pub fn stdout(out: &std::process::Output) -> String {
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// A JSON file written by the binary (a summary, compare.json).
pub fn json(path: &std::path::Path) -> serde_json::Value {
    let text =
        std::fs::read_to_string(path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Every row of a log, in order.
pub fn records(path: &std::path::Path) -> Vec<ppybench::experiment::log::Record> {
    let mut r = ppybench::experiment::log::LogReader::open(path, false).unwrap();
    let mut rows = Vec::new();
    while let Some(rec) = r.next_record().unwrap() {
        rows.push(rec);
    }
    rows
}

/// Read a log to its end; its footer (None for a log cut off by a crash) and row count.
pub fn read_log(path: &std::path::Path) -> (Option<ppybench::experiment::log::LogFooter>, u64) {
    let mut r = ppybench::experiment::log::LogReader::open(path, false).unwrap();
    let mut rows = 0;
    while r.next_record().unwrap().is_some() {
        rows += 1;
    }
    (r.footer().cloned(), rows)
}

/// Run a command of the binary to its end, or fail the test after `secs` seconds (for inputs
/// that once made it hang: a hang fails here instead of stalling the whole suite).
pub fn output_within(cmd: &mut Command, secs: u64) -> std::process::Output {
    use std::process::Stdio;
    let child = cmd
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let pid = child.id();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || tx.send(child.wait_with_output()));
    match rx.recv_timeout(std::time::Duration::from_secs(secs)) {
        Ok(out) => out.unwrap(),
        Err(_) => {
            let _ = Command::new("kill").args(["-9", &pid.to_string()]).status();
            panic!("still running after {secs} s");
        }
    }
}

/// A short `--batch` run of the default profile logged to `dir/name`; the log's path.
pub fn record_log(dir: &Scratch, name: &str, duration: &str) -> PathBuf {
    let log = dir.path(name);
    run_ok(
        ppybench()
            .args(["--batch", "--duration", duration, "--log"])
            .arg(&log),
    );
    log
}

/// Every key of a profile, dotted (`sim.drying.d_ratio`), with its default value: the optional
/// `actuator.cm_m_per_c` and the keys a resolved profile leaves out at their defaults too.
pub fn every_key() -> Vec<(String, toml::Value)> {
    fn walk(prefix: &str, t: &toml::Table, out: &mut Vec<(String, toml::Value)>) {
        for (k, v) in t {
            let path = if prefix.is_empty() {
                k.clone()
            } else {
                format!("{prefix}.{k}")
            };
            match v {
                toml::Value::Table(t) => walk(&path, t, out),
                v => out.push((path, v.clone())),
            }
        }
    }
    let mut out = Vec::new();
    walk("", &ppybench::experiment::keys::key_defaults(), &mut out);
    out
}

/// A row of the table of profile keys (`ppybench::experiment::keys::PROFILE_KEYS`, which
/// `docs/profiles.md` shows): key, unit, default, range.
pub struct Row {
    pub key: String,
    pub unit: String,
    pub default: String,
    pub range: String,
}

pub fn ranges_table() -> Vec<Row> {
    use ppybench::experiment::keys::{default_text, key_defaults, PROFILE_KEYS};
    let defaults = key_defaults();
    PROFILE_KEYS
        .iter()
        .map(|k| {
            let default = default_text(k, &defaults);
            Row {
                key: k.key.to_string(),
                unit: k.unit.to_string(),
                default: if k.unset.is_empty() {
                    format!("`{default}`")
                } else {
                    default
                },
                range: k.range.to_string(),
            }
        })
        .collect()
}

/// `lo … hi` at the start of a range cell (numeric rows).
pub fn bounds(range: &str) -> Option<(f64, f64, &str)> {
    let inner = range.strip_prefix('`')?;
    let (span, _) = inner.split_once('`')?;
    let (lo, hi) = span.split_once(" … ")?;
    Some((lo.parse().ok()?, hi.parse().ok()?, span))
}

/// What a writer child had done when [`kill_writer_child`] killed it.
pub struct Killed {
    /// Rows the child had pushed at its last report.
    pub last_pushed: u64,
    /// Rows it had pushed at least 0.5 s before the kill: the writer hands over every 50 ms
    /// and writes every 100 ms, so these must be in the file.
    pub surely_written: u64,
}

/// Run this test binary's `role` test as a child writing to `path` (given in `env`), which
/// prints `pushed N` as it goes; SIGKILL it `run_for` after its first report.
pub fn kill_writer_child(
    role: &str,
    env: &str,
    path: &std::path::Path,
    run_for: std::time::Duration,
) -> Killed {
    use std::io::{BufRead, BufReader};
    use std::process::Stdio;
    use std::time::{Duration, Instant};
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args(["--exact", role, "--nocapture", "--test-threads=1"])
        .env(env, path)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    let lines = std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if let Some(n) = line.strip_prefix("pushed ") {
                let _ = tx.send((Instant::now(), n.trim().parse::<u64>().unwrap()));
            }
        }
    });
    let first = rx
        .recv_timeout(Duration::from_secs(30))
        .expect("child started");
    std::thread::sleep(run_for);
    let killed_at = Instant::now();
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    lines.join().unwrap();
    let reports: Vec<(Instant, u64)> = std::iter::once(first).chain(rx.try_iter()).collect();
    Killed {
        last_pushed: reports.last().unwrap().1,
        surely_written: reports
            .iter()
            .filter(|(t, _)| killed_at.duration_since(*t) >= Duration::from_millis(500))
            .map(|r| r.1)
            .max()
            .unwrap_or(0),
    }
}

/// Wait (up to 20 s) until the log at `path` holds more than `rows` data rows.
pub fn wait_for_rows(path: &std::path::Path, rows: usize) {
    let t0 = std::time::Instant::now();
    while t0.elapsed().as_secs() < 20 {
        if let Ok(text) = std::fs::read_to_string(path) {
            if text.lines().filter(|l| !l.starts_with('#')).count() > rows {
                return;
            }
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    panic!("no rows appeared in {}", path.display());
}

/// The shell command that mounts a `size` tmpfs on `$0` inside `unshare -rm` (a full disk a
/// test can make without root), once it is known to work here for `dir`; None, with the skip
/// said for `test`, where this host has no user mount namespace.
pub fn tmpfs_mount(dir: &std::path::Path, size: &str, test: &str) -> Option<String> {
    let mount = format!("mount -t tmpfs -o size={size} tmpfs \"$0\"");
    let probe = Command::new("unshare")
        .args(["-rm", "sh", "-c", &mount])
        .arg(dir)
        .output();
    if probe.is_ok_and(|o| o.status.success()) {
        return Some(mount);
    }
    skip::skip(
        test,
        "no mount namespace for a tmpfs here (unshare -rm)",
        skip::Need::Host,
    );
    None
}
