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
        "PROFILE",
        "CONTROLLER",
        "PLANT",
        "ELAPSED / TOTAL",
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
    let out = rt.run(&["stop", "1"]);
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
    let out = rt.run(&["stop", "1"]);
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
    // One made by hand, too; a new run takes id 1 again, not 2.
    drop(std::os::unix::net::UnixListener::bind(&sock).unwrap());
    assert!(sock.exists());
    let mut run = rt.batch(&["--speed", "5", "--duration", "10m", "--no-log"]);
    let listed = rt.wait_listed(1);
    assert!(
        listed.lines().nth(1).unwrap().starts_with("1  "),
        "{listed}"
    );
    let out = rt.run(&["stop", "1"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(run.wait().unwrap().success());
    // A path works as the run too, and a stale one is named as such.
    drop(std::os::unix::net::UnixListener::bind(&sock).unwrap());
    let out = rt.run(&["stop", &sock.display().to_string()]);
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
    // The checkpoints from before it attached, and the history back to the start.
    let screen = expect(&tui, "0:00:10  ");
    assert!(screen.contains("0:00:00  "), "{screen}");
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
    let out = rt.run(&["stop", "1"]);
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
    let out = rt.run(&["stop", "1"]);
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
        println!("skipped: needs root and useradd to make a second user");
        return;
    };
    let rt = Runtime::new("session-uid");
    // The binary where the other user can run it.
    let bin = rt.scratch.path("ppybench-bin");
    std::fs::copy(env!("CARGO_BIN_EXE_ppybench"), &bin).unwrap();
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
    for args in [["stop", sock_arg.as_str()], ["attach", sock_arg.as_str()]] {
        let out = as_other(&args);
        assert!(!out.status.success(), "{args:?}: {}", stdout(&out));
        assert_has(&stderr(&out), "ermission denied");
    }
    // Even with the directory and the socket opened up, the run answers its owner only.
    std::fs::set_permissions(rt.sockets(), std::fs::Permissions::from_mode(0o755)).unwrap();
    std::fs::set_permissions(&sock, std::fs::Permissions::from_mode(0o666)).unwrap();
    let out = as_other(&["stop", &sock_arg]);
    assert!(!out.status.success(), "{}", stdout(&out));
    assert_has(&stderr(&out), "closed the connection unanswered");
    assert!(
        run.try_wait().unwrap().is_none(),
        "the other user stopped the run"
    );
    // The owner still can (and the directory is private again).
    let out = rt.run(&["stop", "1"]);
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
    assert!(rt.run(&["stop", "1"]).status.success());
    assert!(run.wait().unwrap().success());
}

#[test]
fn a_stuck_screen_does_not_slow_the_run() {
    use ppybench::session::wire::{send, Request};
    let rt = Runtime::new("session-stuck");
    let sum = rt.scratch.path("run.json");
    let sum_arg = sum.display().to_string();
    // 40 s of plant time at 20×: 2 s, paced to the millisecond.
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
    assert!(hz > 0.95 * 20_000.0, "{hz} samples/s with stuck screens");
    // The run waits at most a second for screens that never take its last frame.
    assert!(wall < 2.0 + 1.0 + 3.0, "{wall} s");
    drop(stuck);
}
