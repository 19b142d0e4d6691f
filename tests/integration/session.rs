//! A run and its screens across terminals: every run serves a socket in the user's runtime
//! directory; `ppybench ls` lists it, `attach` opens the full TUI on it (in a pseudo-terminal
//! here) and detaches with `q`, `stop` ends it safely with the footer's reason; a TUI run that
//! lost its terminal to SIGHUP goes on and can be attached; another user can neither watch nor
//! stop a run; the socket of a run that died is cleared, not taken for a live one.

use crate::common;

use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::pty::start_with;
use common::{assert_has, ppybench, stderr, stdout, Scratch};
use ppybench::experiment::stop::{StopReason, StopRequest};

/// A scratch runtime directory for one test: its runs and screens see only each other.
struct Runtime {
    scratch: Scratch,
    /// What it started, killed if a failing test leaves it running.
    started: std::cell::RefCell<Vec<u32>>,
}

impl Drop for Runtime {
    fn drop(&mut self) {
        for pid in self.started.borrow().iter() {
            if Path::new(&format!("/proc/{pid}/exe")).exists() {
                let _ = Command::new("kill").args(["-9", &pid.to_string()]).status();
            }
        }
    }
}

impl Runtime {
    fn new(name: &str) -> Runtime {
        Runtime {
            scratch: Scratch::new(name),
            started: Default::default(),
        }
    }

    fn xdg(&self) -> String {
        self.scratch.0.display().to_string()
    }

    fn sockets(&self) -> PathBuf {
        self.scratch.path("ppybench")
    }

    fn cmd(&self) -> Command {
        let mut c = ppybench();
        c.env("XDG_RUNTIME_DIR", self.xdg());
        c
    }

    /// `ppybench --batch ARGS` in the background.
    fn batch(&self, args: &[&str]) -> Child {
        let child = self
            .cmd()
            .arg("--batch")
            .args(args)
            // Not this test's terminal, if it has one: the run's FROM is then `-`.
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        self.started.borrow_mut().push(child.id());
        child
    }

    fn run(&self, args: &[&str]) -> std::process::Output {
        self.cmd().args(args).output().unwrap()
    }

    /// Wait until `ppybench ls` lists `n` runs; its output.
    fn wait_listed(&self, n: usize) -> String {
        let t0 = Instant::now();
        loop {
            let out = self.run(&["ls"]);
            assert!(out.status.success(), "{}", stderr(&out));
            let text = stdout(&out);
            if text.lines().skip(1).count() == n && text.starts_with("ID") {
                return text;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(20),
                "not {n} runs:\n{text}"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

fn wait_rows(log: &Path, rows: usize) {
    let t0 = Instant::now();
    while std::fs::read_to_string(log)
        .map_or(0, |t| t.lines().filter(|l| !l.starts_with('#')).count())
        < rows
    {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "no rows in {}",
            log.display()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn ls_lists_a_run_and_stop_ends_it_safely_with_the_reason() {
    let rt = Runtime::new("session-stop");
    let log = rt.scratch.path("run.csv");
    let sum = rt.scratch.path("run.json");
    let (log_arg, sum_arg) = (log.display().to_string(), sum.display().to_string());
    let run = rt.batch(&[
        "--speed",
        "5",
        "--duration",
        "10m",
        "--log",
        &log_arg,
        "--summary",
        &sum_arg,
    ]);
    let listed = rt.wait_listed(1);
    let header = listed.lines().next().unwrap();
    for col in [
        "ID",
        "NAME",
        "PROFILE",
        "CONTROLLER",
        "PLANT",
        "ELAPSED / TOTAL",
        "STARTED",
        "FROM",
        "LOG",
        "PID",
    ] {
        assert!(header.contains(col), "{listed}");
    }
    let line = listed.lines().nth(1).unwrap();
    for want in [
        "1  ",
        "batch-one",
        "adaptive",
        "sim trilayer 'batch-one'",
        " / 10:00.0",
        log_arg.as_str(),
    ] {
        assert!(line.contains(want), "no {want:?} in:\n{listed}");
    }
    assert!(line.ends_with(&run.id().to_string()), "{listed}");
    // The socket is its owner's alone.
    let sock = rt.sockets().join("1.sock");
    let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode(&sock), 0o600);
    assert_eq!(mode(&rt.sockets()), 0o700);
    let out = rt.run(&["stop", "--yes", "1"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_has(&stdout(&out), "run 1 ended: stopped by request");
    let out = run.wait_with_output().unwrap();
    // A stop asked for is the user's, like q: exit 0, the table, the footer, the summary.
    assert!(out.status.success(), "{:?}: {}", out.status, stderr(&out));
    assert_has(&stdout(&out), "stop: stopped by request");
    let footer = common::read_log(&log).0.expect("footer");
    assert_eq!(
        footer.stop_reason,
        StopReason::Requested(StopRequest::Request)
    );
    assert_eq!(common::json(&sum)["stop_reason"], "stopped by request");
    assert!(!sock.exists(), "the socket outlived its run");
    assert_has(&stdout(&rt.run(&["ls"])), "no experiment is running");
    // Nothing to stop: a clear error.
    let out = rt.run(&["stop", "--yes", "1"]);
    assert_eq!(out.status.code(), Some(1));
    assert_has(&stderr(&out), "no running experiment has id 1");
}

#[test]
fn a_stale_socket_is_cleared_and_its_id_taken_again() {
    let rt = Runtime::new("session-stale");
    // What a run killed with SIGKILL leaves: a socket nobody listens on.
    let run = rt.batch(&["--speed", "5", "--duration", "10m", "--no-log"]);
    rt.wait_listed(1);
    let mut run = run;
    run.kill().unwrap();
    run.wait().unwrap();
    let sock = rt.sockets().join("1.sock");
    assert!(sock.exists());
    let out = rt.run(&["attach", "1"]);
    assert!(!out.status.success());
    assert_has(&stderr(&out), "no running experiment has id 1");
    assert_has(&stdout(&rt.run(&["ls"])), "no experiment is running");
    assert!(!sock.exists(), "the stale socket is still there");
    // One made by hand, too; it is cleared, and a new run takes a new id (2: ids are never
    // taken again, so a stale `stop 1` cannot reach it).
    drop(std::os::unix::net::UnixListener::bind(&sock).unwrap());
    assert!(sock.exists());
    let mut run = rt.batch(&["--speed", "5", "--duration", "10m", "--no-log"]);
    let listed = rt.wait_listed(1);
    assert!(!sock.exists(), "the stale socket is still there");
    assert!(
        listed.lines().nth(1).unwrap().starts_with("2  "),
        "{listed}"
    );
    let out = rt.run(&["stop", "--yes", "2"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(run.wait().unwrap().success());
    // A path works as the run too, and a stale one is named as such.
    drop(std::os::unix::net::UnixListener::bind(&sock).unwrap());
    let out = rt.run(&["stop", "--yes", &sock.display().to_string()]);
    assert_eq!(out.status.code(), Some(1));
    assert_has(&stderr(&out), "stale socket");
}

#[test]
fn attach_shows_the_run_q_detaches_and_a_second_attach_stops_it() {
    let rt = Runtime::new("session-attach");
    let log = rt.scratch.path("run.csv");
    let log_arg = log.display().to_string();
    // Checkpoints every 10 s over 5-s windows: several before the screen attaches.
    let run = rt.batch(&[
        "--speed",
        "5",
        "--duration",
        "10m",
        "--log",
        &log_arg,
        "--set",
        "experiment.checkpoint_every_s=10",
        "--set",
        "experiment.metric_window_s=5",
    ]);
    rt.wait_listed(1);
    wait_rows(&log, 25_000);
    let xdg = rt.xdg();
    let env = [("XDG_RUNTIME_DIR", xdg.as_str())];
    let tui = start_with(80, 24, &["attach"], &env);
    let expect = |tui: &common::pty::Tui, text: &str| {
        let (found, screen) = tui.wait_screen(text, 20);
        assert!(found, "'{text}' not on screen:\n{screen}");
        screen
    };
    expect(&tui, " ATTACHED  ");
    expect(&tui, "ATTACHED to run 1 (pid ");
    expect(&tui, "displacement [mm]");
    expect(&tui, "every 10s");
    // A checkpoint from before it attached (25 s in: 0:00:10's window had closed), and the
    // history back to the start. At 80×24 the table shows the latest two checkpoints (the
    // observer's two rows above it: C_m/C0 and the forecast's band, issue 27).
    let screen = expect(&tui, "0:00:10  ");
    assert!(screen.contains("└ 0:0"), "{screen}");
    let (status, text) = tui.quit();
    assert!(status.success(), "{status:?}\n{text}");
    assert!(text.contains("detached from run 1; it goes on"), "{text}");
    // The run went on; a second screen attaches by id and stops it (x, then y).
    rt.wait_listed(1);
    let mut tui = start_with(80, 24, &["attach", "1"], &env);
    expect(&tui, "ATTACHED to run 1");
    tui.key(b"x");
    expect(&tui, "STOP run 1? 0 V, log footer");
    tui.key(b"n");
    expect(&tui, "q detach · x stop the run");
    tui.key(b"x");
    tui.key(b"y");
    expect(&tui, "ENDED: stopped by request — q to close this screen");
    let out = run.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let (status, text) = tui.quit();
    assert!(status.success(), "{text}");
    assert!(text.contains("run 1 ended: stopped by request"), "{text}");
    let footer = common::read_log(&log).0.expect("footer");
    assert_eq!(
        footer.stop_reason,
        StopReason::Requested(StopRequest::Request)
    );
}

#[test]
fn a_tui_run_that_lost_its_terminal_goes_on_and_can_be_attached_and_stopped() {
    let rt = Runtime::new("session-hup");
    let log = rt.scratch.path("run.csv");
    let log_arg = log.display().to_string();
    let xdg = rt.xdg();
    let env = [("XDG_RUNTIME_DIR", xdg.as_str())];
    let run = start_with(
        80,
        24,
        &["--speed", "5", "--duration", "10m", "--log", &log_arg],
        &env,
    );
    assert!(run.wait_for("displacement", 20), "no screen");
    run.signal("-HUP");
    rt.wait_listed(1);
    let before = common::read_log(&log).1;
    let tui = start_with(100, 30, &["attach"], &env);
    let (found, screen) = tui.wait_screen("ATTACHED to run 1", 20);
    assert!(found, "{screen}");
    let (found, screen) = tui.wait_screen(" ATTACHED  ", 20);
    assert!(found, "{screen}");
    let (status, _) = tui.quit();
    assert!(status.success());
    // Detached, it still runs.
    wait_rows(&log, before as usize + 2000);
    let out = rt.run(&["stop", "--yes", "1"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_has(&stdout(&out), "run 1 ended: stopped by request");
    let (status, _) = run.wait_exit(20);
    assert!(status.success(), "{status:?}");
    let footer = common::read_log(&log).0.expect("footer");
    assert_eq!(
        footer.stop_reason,
        StopReason::Requested(StopRequest::Request)
    );
}

#[test]
fn stop_on_the_emulated_serial_plant_commands_0_v() {
    let rt = Runtime::new("session-serial");
    let link = rt.scratch.path("daq");
    let emu = ppybench()
        .args(["emulate", "--link"])
        .arg(&link)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while !link.exists() {
        assert!(t0.elapsed() < Duration::from_secs(10), "no emulator link");
        std::thread::sleep(Duration::from_millis(20));
    }
    let log = rt.scratch.path("run.csv");
    let (link_arg, log_arg) = (link.display().to_string(), log.display().to_string());
    let run = rt.batch(&[
        "--plant",
        "serial",
        "--port",
        &link_arg,
        "--set",
        "plant.stall_timeout_s=2",
        "--duration",
        "10m",
        "--log",
        &log_arg,
    ]);
    rt.wait_listed(1);
    wait_rows(&log, 500);
    let out = rt.run(&["stop", "--yes", "1"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let out = run.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let footer = common::read_log(&log).0.expect("footer");
    assert_eq!(
        footer.stop_reason,
        StopReason::Requested(StopRequest::Request)
    );
    // The device heard 0 V and STOP before its watchdog would have driven 0 V itself.
    Command::new("kill")
        .args(["-INT", &emu.id().to_string()])
        .status()
        .unwrap();
    let emu = emu.wait_with_output().unwrap();
    let report = stderr(&emu);
    assert_has(&report, " 0 watchdog trips");
}

/// The uid and gid of a throwaway user, created for this test (root only).
#[allow(unsafe_code)] // libc's getuid
fn other_user() -> Option<(u32, u32)> {
    // SAFETY: getuid has no preconditions.
    if unsafe { libc::getuid() } != 0 || Command::new("useradd").arg("--help").output().is_err() {
        return None;
    }
    let name = "ppybench-test";
    let _ = Command::new("useradd")
        .args([
            "--system",
            "--no-create-home",
            "--shell",
            "/usr/sbin/nologin",
            name,
        ])
        .output();
    let id = |flag: &str| -> Option<u32> {
        let out = Command::new("id").args([flag, name]).output().ok()?;
        String::from_utf8_lossy(&out.stdout).trim().parse().ok()
    };
    Some((id("-u")?, id("-g")?))
}

#[test]
fn another_user_can_neither_watch_nor_stop_a_run() {
    use std::os::unix::process::CommandExt;
    let Some((uid, gid)) = other_user() else {
        common::skip::skip(
            "another_user_can_neither_watch_nor_stop_a_run",
            "needs root and useradd to make a second user",
            common::skip::Need::Host,
        );
        return;
    };
    let rt = Runtime::new("session-uid");
    // The binary where the other user can run it.
    let bin = rt.scratch.path("ppybench-bin");
    std::fs::copy(crate::common::binary(), &bin).unwrap();
    std::fs::set_permissions(&rt.scratch.0, std::fs::Permissions::from_mode(0o755)).unwrap();
    let mut run = rt.batch(&["--speed", "5", "--duration", "10m", "--no-log"]);
    rt.wait_listed(1);
    let sock = rt.sockets().join("1.sock");
    let as_other = |args: &[&str]| {
        Command::new(&bin)
            .args(args)
            .env("XDG_RUNTIME_DIR", rt.xdg())
            .uid(uid)
            .gid(gid)
            .output()
            .unwrap()
    };
    let sock_arg = sock.display().to_string();
    // The directory is not theirs: they may not use it, nor reach the socket in it.
    let out = as_other(&["ls"]);
    assert!(!out.status.success(), "{}", stdout(&out));
    assert_has(&stderr(&out), "belongs to another user");
    for args in [
        vec!["stop", "--yes", sock_arg.as_str()],
        vec!["attach", sock_arg.as_str()],
    ] {
        let out = as_other(&args);
        assert!(!out.status.success(), "{args:?}: {}", stdout(&out));
        assert_has(&stderr(&out), "ermission denied");
    }
    // Even with the directory and the socket opened up, the run answers its owner only.
    std::fs::set_permissions(rt.sockets(), std::fs::Permissions::from_mode(0o755)).unwrap();
    std::fs::set_permissions(&sock, std::fs::Permissions::from_mode(0o666)).unwrap();
    let out = as_other(&["stop", "--yes", &sock_arg]);
    assert!(!out.status.success(), "{}", stdout(&out));
    assert_has(&stderr(&out), "closed the connection unanswered");
    assert!(
        run.try_wait().unwrap().is_none(),
        "the other user stopped the run"
    );
    // The owner still can (and the directory is private again).
    let out = rt.run(&["stop", "--yes", "1"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(run.wait().unwrap().success());
    let mode = std::fs::metadata(rt.sockets())
        .unwrap()
        .permissions()
        .mode()
        & 0o777;
    assert_eq!(mode, 0o700);
    let _ = Command::new("userdel").arg("ppybench-test").output();
}

#[test]
fn sighup_leaves_a_batch_runs_socket_up() {
    let rt = Runtime::new("session-batch-hup");
    let mut run = rt.batch(&["--speed", "5", "--duration", "10m", "--no-log"]);
    rt.wait_listed(1);
    Command::new("kill")
        .args(["-HUP", &run.id().to_string()])
        .status()
        .unwrap();
    std::thread::sleep(Duration::from_millis(300));
    assert!(run.try_wait().unwrap().is_none(), "SIGHUP ended the run");
    rt.wait_listed(1);
    assert!(rt.run(&["stop", "--yes", "1"]).status.success());
    assert!(run.wait().unwrap().success());
}

#[test]
fn a_stuck_screen_does_not_slow_the_run() {
    use ppybench::session::wire::{send, Request};
    let rt = Runtime::new("session-stuck");
    let sum = rt.scratch.path("run.json");
    let sum_arg = sum.display().to_string();
    // 40 s of plant time at 20×: 2 s, paced to the millisecond.
    let clock = common::skip::Clock::watch();
    let t0 = Instant::now();
    let run = rt.batch(&[
        "--speed",
        "20",
        "--duration",
        "40s",
        "--no-log",
        "--summary",
        &sum_arg,
    ]);
    rt.wait_listed(1);
    // Screens that ask for frames and never read one: their history alone fills the socket.
    let stuck: Vec<_> = (0..3)
        .map(|_| {
            let mut s =
                std::os::unix::net::UnixStream::connect(rt.sockets().join("1.sock")).unwrap();
            send(&mut s, &Request::Watch { fps: 60.0 }).unwrap();
            s
        })
        .collect();
    let out = run.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let wall = t0.elapsed().as_secs_f64();
    let s = common::json(&sum);
    assert_eq!(s["stop_reason"], "completed");
    assert_eq!(s["samples"], 40_000);
    // Frames dropped for those screens, not samples: the loop kept its rate.
    let hz = s["achieved_hz"].as_f64().unwrap();
    if clock.kept_time(
        "a_stuck_screen_does_not_slow_the_run",
        "the sample rate and the wall time",
        Duration::from_millis(100),
    ) {
        assert!(hz > 0.95 * 20_000.0, "{hz} samples/s with stuck screens");
        // The run waits at most a second for screens that never take its last frame.
        assert!(wall < 2.0 + 1.0 + 3.0, "{wall} s");
    }
    drop(stuck);
}

/// The id `ppybench ls` shows for the run of process `pid`.
fn listed_id(listed: &str, pid: u32) -> String {
    let pid = pid.to_string();
    let line = listed
        .lines()
        .find(|l| l.split_whitespace().last() == Some(pid.as_str()))
        .unwrap_or_else(|| panic!("no run of pid {pid} in:\n{listed}"));
    line.split_whitespace().next().unwrap().to_string()
}

#[test]
fn ids_are_never_taken_again_while_the_runtime_directory_exists() {
    let rt = Runtime::new("session-ids");
    let mut seen = Vec::new();
    for _ in 0..3 {
        let mut run = rt.batch(&["--speed", "5", "--duration", "10m", "--no-log"]);
        let id = listed_id(&rt.wait_listed(1), run.id());
        assert!(!seen.contains(&id), "id {id} again after {seen:?}");
        seen.push(id);
        // Ended by a signal, not `stop`: the id is free again for a run that reuses ids.
        Command::new("kill")
            .args(["-TERM", &run.id().to_string()])
            .status()
            .unwrap();
        assert_eq!(run.wait().unwrap().code(), Some(143));
    }
    // Two at once, too.
    let (a, b) = (
        rt.batch(&["--speed", "5", "--duration", "10m", "--no-log"]),
        rt.batch(&["--speed", "5", "--duration", "10m", "--no-log"]),
    );
    let listed = rt.wait_listed(2);
    for run in [&a, &b] {
        let id = listed_id(&listed, run.id());
        assert!(!seen.contains(&id), "id {id} again after {seen:?}");
        seen.push(id);
    }
    for mut run in [a, b] {
        let _ = run.kill();
        let _ = run.wait();
    }
}

#[test]
fn a_named_run_is_listed_and_found_by_its_name() {
    let rt = Runtime::new("session-name");
    let log = rt.scratch.path("run.csv");
    let log_arg = log.display().to_string();
    let run = rt.batch(&[
        "--speed",
        "5",
        "--duration",
        "10m",
        "--log",
        &log_arg,
        "--name",
        "anna-bench-2",
    ]);
    let listed = rt.wait_listed(1);
    let line = listed.lines().nth(1).unwrap();
    assert!(line.contains("  anna-bench-2  "), "{listed}");
    // attach takes the name.
    let xdg = rt.xdg();
    let env = [("XDG_RUNTIME_DIR", xdg.as_str())];
    let tui = start_with(80, 24, &["attach", "anna-bench-2"], &env);
    let (found, screen) = tui.wait_screen("ATTACHED to run 1", 20);
    assert!(found, "{screen}");
    let (status, _) = tui.quit();
    assert!(status.success());
    // A second run may not take a name a running one has: refused before it writes anything.
    let other_log = rt.scratch.path("other.csv");
    let refused = |name: &str| {
        let log = other_log.display().to_string();
        let out = rt.run(&["--batch", "--duration", "1s", "--log", &log, "--name", name]);
        assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
        assert!(!other_log.exists(), "the refused run wrote its log");
        stderr(&out)
    };
    let err = refused("anna-bench-2");
    assert_has(&err, "--name");
    assert_has(&err, "anna-bench-2");
    // Nor a name that a run starting at this moment holds, before it has a card: here the
    // test holds the claim that run would, so two runs started together cannot both get it.
    let claim = hold_flock(&rt.sockets().join("bert.name"));
    assert_has(&refused("bert"), "starting at this moment");
    drop(claim);
    // stop takes it too.
    let out = rt.run(&["stop", "--yes", "anna-bench-2"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_has(&stdout(&out), "ended: stopped by request");
    assert!(run.wait_with_output().unwrap().status.success());
    let out = rt.run(&["stop", "--yes", "anna-bench-2"]);
    assert_eq!(out.status.code(), Some(1));
    assert_has(&stderr(&out), "anna-bench-2");
}

/// `path` created and flocked as a run's name claim is, held until the file is dropped.
#[allow(unsafe_code)] // libc's flock
fn hold_flock(path: &Path) -> std::fs::File {
    use std::os::unix::io::AsRawFd;
    let file = std::fs::File::create(path).unwrap();
    // SAFETY: flock on a descriptor this function owns.
    assert_eq!(
        unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) },
        0
    );
    file
}

#[test]
fn a_bad_name_is_refused_before_the_run() {
    let rt = Runtime::new("session-bad-name");
    let long = "n".repeat(33);
    for (name, why) in [
        ("a/b", "/"),
        ("", "empty"),
        (long.as_str(), "32"),
        ("tab\there", "printable"),
        ("42", "digits"),
        (" lead", "space"),
    ] {
        let log = rt.scratch.path("run.csv");
        let out = rt.run(&[
            "--batch",
            "--duration",
            "1s",
            "--log",
            &log.display().to_string(),
            "--name",
            name,
        ]);
        assert_eq!(out.status.code(), Some(2), "{name:?}: {}", stderr(&out));
        let err = stderr(&out);
        assert_has(&err, "--name");
        assert_has(&err, why);
        assert!(!log.exists(), "{name:?}: the refused run wrote its log");
    }
}

#[test]
fn ls_shows_when_and_from_which_terminal_each_run_started() {
    let rt = Runtime::new("session-from");
    let batch = rt.batch(&["--speed", "5", "--duration", "10m", "--no-log"]);
    let xdg = rt.xdg();
    let env = [("XDG_RUNTIME_DIR", xdg.as_str())];
    let tui = start_with(
        80,
        24,
        &["--speed", "5", "--duration", "10m", "--no-log"],
        &env,
    );
    let listed = rt.wait_listed(2);
    let header = listed.lines().next().unwrap();
    let (started, from) = (
        header.find("STARTED").unwrap(),
        header.find("FROM").unwrap(),
    );
    let row = |pid: u32| {
        let pid = pid.to_string();
        listed
            .lines()
            .find(|l| l.split_whitespace().last() == Some(pid.as_str()))
            .unwrap_or_else(|| panic!("no pid {pid} in:\n{listed}"))
            .to_string()
    };
    let today = chrono::Local::now().format("%Y-%m-%d").to_string();
    let yesterday = (chrono::Local::now() - chrono::Duration::hours(1))
        .format("%Y-%m-%d")
        .to_string();
    let (batch_row, tui_row) = (row(batch.id()), row(tui.pid()));
    for r in [&batch_row, &tui_row] {
        let when = &r[started..];
        assert!(
            when.starts_with(&today) || when.starts_with(&yesterday),
            "no start date under STARTED:\n{listed}"
        );
    }
    // The batch run's streams are pipes: no terminal. The TUI's is the pseudo-terminal.
    assert!(batch_row[from..].starts_with("-  "), "{listed}");
    let tty = std::fs::read_link(format!("/proc/{}/fd/0", tui.pid())).unwrap();
    assert!(
        tui_row[from..].starts_with(&format!("{}  ", tty.display())),
        "not from {}:\n{listed}",
        tty.display()
    );
    drop(tui);
    let mut batch = batch;
    let _ = batch.kill();
    let _ = batch.wait();
}

#[test]
fn stop_on_a_terminal_shows_the_run_and_asks_first() {
    let rt = Runtime::new("session-ask");
    let log = rt.scratch.path("run.csv");
    let log_arg = log.display().to_string();
    let mut run = rt.batch(&["--speed", "5", "--duration", "10m", "--log", &log_arg]);
    rt.wait_listed(1);
    let xdg = rt.xdg();
    let env = [("XDG_RUNTIME_DIR", xdg.as_str())];
    let pid = run.id().to_string();
    // What the terminal got (the test's terminal is raw: no carriage return is added to a line
    // feed, so the text is read as written, not as a screen).
    let written =
        |ask: &common::pty::Tui| String::from_utf8_lossy(&ask.screen.lock().unwrap()).into_owned();
    // Anything but y: nothing is stopped.
    let mut ask = start_with(120, 30, &["stop", "1"], &env);
    assert!(ask.wait_for("[y/N]", 20), "{}", written(&ask));
    let screen = written(&ask);
    for want in [
        "batch-one",
        log_arg.as_str(),
        &format!("pid {pid}"),
        "elapsed",
        "started",
        "from -",
    ] {
        assert!(screen.contains(want), "no {want:?} in:\n{screen}");
    }
    ask.key(b"n\n");
    let (status, text) = ask.wait_exit(20);
    assert!(status.success(), "{status:?}: {text}");
    assert!(text.contains("not stopped"), "{text}");
    std::thread::sleep(Duration::from_millis(300));
    assert!(run.try_wait().unwrap().is_none(), "the run was stopped");
    // y stops it.
    let mut ask = start_with(120, 30, &["stop", "1"], &env);
    assert!(ask.wait_for("[y/N]", 20), "{}", written(&ask));
    ask.key(b"y\n");
    let (status, text) = ask.wait_exit(30);
    assert!(status.success(), "{status:?}: {text}");
    assert!(text.contains("ended: stopped by request"), "{text}");
    assert!(run.wait().unwrap().success());
}

#[test]
fn stop_without_a_terminal_wants_yes() {
    let rt = Runtime::new("session-yes");
    let mut run = rt.batch(&["--speed", "5", "--duration", "10m", "--no-log"]);
    rt.wait_listed(1);
    let out = rt.run(&["stop", "1"]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert_has(&stderr(&out), "--yes");
    std::thread::sleep(Duration::from_millis(300));
    assert!(run.try_wait().unwrap().is_none(), "the run was stopped");
    let out = rt.run(&["stop", "--yes", "1"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(run.wait().unwrap().success());
}

#[test]
fn a_stopped_run_is_listed_as_not_answering() {
    let rt = Runtime::new("session-sigstop");
    let mut run = rt.batch(&["--speed", "5", "--duration", "10m", "--no-log"]);
    rt.wait_listed(1);
    let pid = run.id().to_string();
    let kill = |sig: &str| {
        assert!(Command::new("kill")
            .args([sig, &pid])
            .status()
            .unwrap()
            .success())
    };
    kill("-STOP");
    let clock = common::skip::Clock::watch();
    let t0 = Instant::now();
    let out = rt.run(&["ls"]);
    let took = t0.elapsed();
    assert!(out.status.success(), "{}", stderr(&out));
    let listed = stdout(&out);
    if clock.kept_time(
        "a_stopped_run_is_listed_as_not_answering",
        "ls within 1.5 s",
        Duration::from_millis(1400),
    ) {
        assert!(took < Duration::from_millis(1500), "ls took {took:?}");
    }
    let line = listed
        .lines()
        .find(|l| l.split_whitespace().last() == Some(pid.as_str()))
        .unwrap_or_else(|| panic!("the stopped run is not listed:\n{listed}"));
    assert!(line.starts_with("1  "), "{listed}");
    assert!(line.contains("not answering"), "{listed}");
    // stop says so, and how to go on.
    let out = rt.run(&["stop", "--yes", "1"]);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    let err = stderr(&out);
    assert_has(&err, "not answering");
    assert_has(&err, &format!("kill -CONT {pid}"));
    // By its socket's path: the path is named once, as the run.
    let sock = rt.sockets().join("1.sock").display().to_string();
    let out = rt.run(&["stop", "--yes", &sock]);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    let err = stderr(&out);
    assert_has(&err, &format!("run {sock} (pid {pid}) is not answering"));
    assert_eq!(
        err.matches(&sock).count(),
        2,
        "the run and `ppybench stop PATH`: {err}"
    );
    // Continued, it answers and stops as ever.
    kill("-CONT");
    let out = rt.run(&["stop", "--yes", "1"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(run.wait().unwrap().success());
}

#[test]
fn stop_on_a_path_that_is_not_a_run_says_so() {
    let rt = Runtime::new("session-not-a-run");
    let file = rt.scratch.path("passwd");
    std::fs::write(&file, "root:x:0:0:root:/root:/bin/sh\n").unwrap();
    // A socket of something else, which answers with text.
    let other = rt.scratch.path("other.sock");
    let listener = std::os::unix::net::UnixListener::bind(&other).unwrap();
    std::thread::spawn(move || {
        for s in listener.incoming().flatten() {
            let mut s = s;
            let _ = std::io::Write::write_all(&mut s, b"HTTP/1.1 400 Bad Request\r\n\r\n");
        }
    });
    for path in [&file, &rt.scratch.0, &other] {
        let arg = path.display().to_string();
        let out = rt.run(&["stop", "--yes", &arg]);
        assert_eq!(out.status.code(), Some(2), "{arg}: {}", stderr(&out));
        let err = stderr(&out);
        assert_has(&err, &arg);
        assert_has(&err, "not a ppybench run");
        let out = rt.run(&["attach", &arg]);
        assert_eq!(out.status.code(), Some(2), "{arg}: {}", stderr(&out));
        assert_has(&stderr(&out), "not a ppybench run");
    }
    // Such a socket among the runs' is not hidden by ls: it is warned of (a ppybench of
    // another protocol would otherwise vanish from the list).
    let _ = rt.run(&["ls"]);
    std::os::unix::fs::symlink(&other, rt.sockets().join("7.sock")).unwrap();
    let out = rt.run(&["ls"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_has(&stdout(&out), "no experiment is running");
    assert_has(&stderr(&out), "warning: ");
    assert_has(&stderr(&out), "7.sock is not a ppybench run");
}

#[test]
fn a_run_whose_socket_was_removed_still_ends() {
    let rt = Runtime::new("session-unlinked");
    let sum = rt.scratch.path("run.json");
    // 10 s of plant time at 5×: 2 s.
    let run = rt.batch(&[
        "--speed",
        "5",
        "--duration",
        "10s",
        "--no-log",
        "--summary",
        &sum.display().to_string(),
    ]);
    let id = listed_id(&rt.wait_listed(1), run.id());
    // Removed under it (a cleaner of the runtime directory, a user's rm).
    std::fs::remove_file(rt.sockets().join(format!("{id}.sock"))).unwrap();
    let pid = run.id();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || tx.send(run.wait_with_output()));
    let out = match rx.recv_timeout(Duration::from_secs(20)) {
        Ok(out) => out.unwrap(),
        Err(_) => {
            let _ = Command::new("kill").args(["-9", &pid.to_string()]).status();
            panic!("the run did not end after its socket was removed");
        }
    };
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(common::json(&sum)["stop_reason"], "completed");
}

/// `attach` where standard output is no terminal is refused as how it was started (exit 2), not
/// as the run's failure (1, which says the run is not running; an audit).
#[test]
fn attach_without_a_terminal_is_a_bad_argument() {
    let rt = Runtime::new("session-attach-no-tty");
    let mut run = rt.batch(&["--speed", "5", "--duration", "10m", "--no-log"]);
    let id = listed_id(&rt.wait_listed(1), run.id());
    let out = rt.run(&["attach", &id]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert_has(&stderr(&out), "it needs a terminal on standard output");
    let out = rt.run(&["stop", "--yes", &id]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(run.wait().unwrap().success());
}
