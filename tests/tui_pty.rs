//! The TUI in a pseudo-terminal: it draws its panes in synchronized frames, shows the help,
//! quits on `q` with 0 V and prints the summary after restoring the terminal; replay's player
//! answers its keys on its mode line.

mod common;

use std::io::{Read, Write};
use std::process::{Child, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use ppybench::experiment::stop::{StopReason, StopRequest};
use serialport::{SerialPort, TTYPort};

struct Tui {
    child: Child,
    master: TTYPort,
    screen: Arc<Mutex<Vec<u8>>>,
    size: (usize, usize),
}

/// The text a terminal of `cols` × `rows` shows after `bytes`: just enough of a VT100 for what
/// the TUI writes (cursor moves and clears; colours and modes ignored). The byte stream alone
/// skips unchanged cells, so a changed word on the mode line is seldom written out whole.
fn screen_text(bytes: &[u8], cols: usize, rows: usize) -> String {
    let text = String::from_utf8_lossy(bytes);
    let mut grid = vec![vec![String::from(" "); cols]; rows];
    let (mut row, mut col) = (0usize, 0usize);
    let mut chars = text.chars().peekable();
    while let Some(c) = chars.next() {
        match c {
            '\x1b' => match chars.next() {
                Some('[') => {
                    let mut params = String::new();
                    let mut end = None;
                    for p in chars.by_ref() {
                        if ('\x40'..='\x7e').contains(&p) {
                            end = Some(p);
                            break;
                        }
                        params.push(p);
                    }
                    let n: Vec<usize> = params
                        .trim_start_matches('?')
                        .split(';')
                        .map(|x| x.parse().unwrap_or(0))
                        .collect();
                    let arg = |i: usize| n.get(i).copied().unwrap_or(0);
                    match end {
                        Some('H') => {
                            row = arg(0).max(1) - 1;
                            col = arg(1).max(1) - 1;
                        }
                        Some('J') if arg(0) == 2 => {
                            grid.iter_mut().flatten().for_each(|c| *c = " ".into())
                        }
                        Some('K') if row < rows => {
                            grid[row].iter_mut().skip(col).for_each(|c| *c = " ".into())
                        }
                        Some('C') => col += arg(0).max(1),
                        Some('G') => col = arg(0).max(1) - 1,
                        _ => {}
                    }
                }
                // An operating system command: up to BEL or ST.
                Some(']') => {
                    while let Some(p) = chars.next() {
                        if p == '\x07' || (p == '\x1b' && chars.next_if_eq(&'\\').is_some()) {
                            break;
                        }
                    }
                }
                _ => {}
            },
            '\r' => col = 0,
            '\n' => row = (row + 1).min(rows - 1),
            // A combining mark (θ̂) belongs to the cell before it.
            '\u{300}'..='\u{36f}' if col > 0 && row < rows && col <= cols => {
                grid[row][col - 1].push(c)
            }
            c if c < ' ' => {}
            c => {
                if row < rows && col < cols {
                    grid[row][col] = c.to_string();
                }
                col += 1;
            }
        }
    }
    grid.iter()
        .map(|r| r.concat())
        .collect::<Vec<_>>()
        .join("\n")
}

fn start(cols: u16, rows: u16, args: &[&str]) -> Tui {
    let (master, slave) = TTYPort::pair().expect("pseudo-terminal pair");
    let slave_path = slave.name().expect("slave name");
    let open = || {
        std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(&slave_path)
            .unwrap()
    };
    let child = std::process::Command::new("sh")
        .arg("-c")
        // The shell holds the terminal open a moment after ppybench exits, so what it prints
        // after restoring the terminal is read before the pseudo-terminal hangs up.
        .arg(format!(
            "stty cols {cols} rows {rows} && \"$0\" \"$@\"; rc=$?; sleep 0.5; exit $rc"
        ))
        .arg(env!("CARGO_BIN_EXE_ppybench"))
        .args(args)
        .env("TERM", "xterm-256color")
        .stdin(Stdio::from(open()))
        .stdout(Stdio::from(open()))
        .stderr(Stdio::from(open()))
        .spawn()
        .unwrap();
    drop(slave);
    let screen = Arc::new(Mutex::new(Vec::new()));
    let mut reader = master.try_clone_native().unwrap();
    reader.set_timeout(Duration::from_millis(50)).unwrap();
    let sink = screen.clone();
    std::thread::spawn(move || {
        let mut buf = [0u8; 8192];
        loop {
            match reader.read(&mut buf) {
                Ok(0) => break,
                Ok(n) => sink.lock().unwrap().extend_from_slice(&buf[..n]),
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => continue,
                Err(_) => break,
            }
        }
    });
    Tui {
        child,
        master,
        screen,
        size: (cols as usize, rows as usize),
    }
}

impl Tui {
    fn wait_for(&self, text: &str, secs: u64) -> bool {
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(secs) {
            if String::from_utf8_lossy(&self.screen.lock().unwrap()).contains(text) {
                return true;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        false
    }

    /// Wait until the screen, as a terminal would show it, holds `text`; the screen either way.
    fn wait_screen(&self, text: &str, secs: u64) -> (bool, String) {
        let t0 = Instant::now();
        loop {
            let shown = screen_text(&self.screen.lock().unwrap(), self.size.0, self.size.1);
            if shown.contains(text) {
                return (true, shown);
            }
            if t0.elapsed() > Duration::from_secs(secs) {
                return (false, shown);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// The ppybench process under the shell that starts it.
    fn pid(&self) -> u32 {
        let sh = self.child.id();
        let t0 = Instant::now();
        loop {
            let children = std::fs::read_to_string(format!("/proc/{sh}/task/{sh}/children"))
                .unwrap_or_default();
            if let Some(pid) = children.split_whitespace().next() {
                return pid.parse().unwrap();
            }
            assert!(
                t0.elapsed() < Duration::from_secs(10),
                "ppybench did not start"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn signal(&self, sig: &str) {
        let ok = std::process::Command::new("kill")
            .args([sig, &self.pid().to_string()])
            .status()
            .unwrap()
            .success();
        assert!(ok, "kill {sig}");
    }

    /// Wait for the process to end by itself; its status and everything it wrote.
    fn wait_exit(mut self, secs: u64) -> (std::process::ExitStatus, String) {
        let t0 = Instant::now();
        let status = loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                break s;
            }
            if t0.elapsed() > Duration::from_secs(secs) {
                let _ = self.child.kill();
                panic!("still running after {secs} s");
            }
            std::thread::sleep(Duration::from_millis(50));
        };
        std::thread::sleep(Duration::from_millis(200));
        let text = String::from_utf8_lossy(&self.screen.lock().unwrap()).into_owned();
        (status, text)
    }

    fn key(&mut self, k: &[u8]) {
        self.master.write_all(k).unwrap();
        self.master.flush().unwrap();
    }

    fn quit(mut self) -> (std::process::ExitStatus, String) {
        self.key(b"q");
        let t0 = Instant::now();
        let status = loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                break s;
            }
            if t0.elapsed() > Duration::from_secs(15) {
                let _ = self.child.kill();
                panic!("the TUI did not quit on q");
            }
            std::thread::sleep(Duration::from_millis(50));
        };
        std::thread::sleep(Duration::from_millis(200));
        let text = String::from_utf8_lossy(&self.screen.lock().unwrap()).into_owned();
        (status, text)
    }
}

#[test]
fn tui_draws_panes_help_and_quits_safely() {
    let dir = common::Scratch::new("tui-pty");
    let log = dir.path("run.csv");
    let log_arg = log.display().to_string();
    let mut tui = start(
        120,
        36,
        &[
            "--profile",
            "batch-one",
            "--speed",
            "5",
            "--duration",
            "10m",
            "--log",
            &log_arg,
        ],
    );
    assert!(tui.wait_for("displacement", 20), "no traces pane drawn");
    // Only single words: the terminal diff skips blank cells with cursor moves.
    for pane in [
        "voltage",
        "estimates",
        "e_a,",
        "safety",
        "adaptive",
        "batch-one",
        "jitter",
    ] {
        assert!(tui.wait_for(pane, 5), "pane {pane} missing");
    }
    let raw = String::from_utf8_lossy(&tui.screen.lock().unwrap()).into_owned();
    assert!(
        raw.contains("\x1b[?2026h") && raw.contains("\x1b[?2026l"),
        "frames are not synchronized updates"
    );
    tui.key(b"?");
    assert!(tui.wait_for("freeze", 5), "help does not list the keys");
    tui.key(b"?");
    tui.key(b" ");
    assert!(tui.wait_for("FROZEN", 5));
    let (status, text) = tui.quit();
    assert!(status.success(), "exit {status:?}\n{text}");
    assert!(
        text.contains("stopped by user"),
        "no summary after quit:\n{text}"
    );
    assert!(text.contains("e_a [%]"), "{text}");
    // The log is closed with a footer naming why the run ended.
    let footer = common::read_log(&log).0.expect("footer after q");
    assert_eq!(footer.stop_reason, StopReason::Requested(StopRequest::User));
    assert_eq!(footer.stop_reason.to_string(), "stopped by user");
}

#[test]
fn tui_degrades_at_80_by_24() {
    let tui = start(
        80,
        24,
        &[
            "--speed",
            "5",
            "--duration",
            "5m",
            "--no-log",
            "--no-braille",
        ],
    );
    assert!(tui.wait_for("displacement", 20), "no traces pane at 80x24");
    // The status line keeps its figures at 80 columns; the legend is there.
    let (found, shown) = tui.wait_screen(" left  ", 10);
    assert!(found, "{shown}");
    for want in [
        "RUNNING",
        "dropped 0",
        "no log",
        "estimates",
        "━y",
        "voltage safety",
    ] {
        let (found, shown) = tui.wait_screen(want, 5);
        assert!(found, "'{want}' missing:\n{shown}");
    }
    let (status, text) = tui.quit();
    assert!(status.success(), "{text}");
}

#[test]
fn a_finished_tui_run_keeps_its_exit_code() {
    // The run ends on its own (2 s at 10×); `q` afterwards must not turn a held --fail-if into 0.
    let tui = start(
        100,
        30,
        &[
            "--speed",
            "10",
            "--duration",
            "2s",
            "--no-log",
            "--fail-if",
            "e_a>0",
        ],
    );
    assert!(tui.wait_for("ENDED", 20), "the run did not end");
    let (status, text) = tui.quit();
    assert_eq!(status.code(), Some(3), "{text}");
    assert!(text.contains("--fail-if 'e_a>0' holds"), "{text}");
}

#[test]
fn replay_player_answers_its_keys_on_the_mode_line() {
    let dir = common::Scratch::new("tui-pty-replay");
    let log = common::record_log(&dir, "run.csv", "300s");
    let log_arg = log.display().to_string();
    let mut tui = start(120, 36, &["replay", &log_arg, "--speed", "1"]);
    let expect = |tui: &Tui, text: &str| {
        let (found, screen) = tui.wait_screen(text, 20);
        assert!(found, "'{text}' not on screen:\n{screen}");
    };
    expect(&tui, " REPLAY playing  recorded 20");
    expect(&tui, "speed 1×  at 0:0");
    expect(&tui, "(? for keys)");
    expect(&tui, "displacement [mm]");
    // The help lists the common keys and the player's.
    tui.key(b"?");
    for keys in [
        "space",
        "+ / -",
        "p ",
        "s / S",
        "← / →",
        "PgUp / PgDn",
        "Home / End",
    ] {
        expect(&tui, keys);
    }
    expect(&tui, "jump to checkpoint n (t = n × checkpoint spacing)");
    tui.key(b"?");
    tui.key(b"p");
    expect(&tui, " REPLAY paused ");
    tui.key(b"s");
    expect(&tui, "speed 10×");
    tui.key(b"S");
    tui.key(b"S");
    expect(&tui, "speed max");
    tui.key(b"s");
    expect(&tui, "speed 1×");
    // Paused, a seek still goes there; past the end is the end.
    tui.key(b"\x1b[C");
    expect(&tui, "at 1:00.");
    tui.key(b"\x1b[6~");
    expect(&tui, "log ended: completed");
    expect(&tui, " REPLAY END ");
    // The mode line shows the end as soon as the player gets there.
    expect(&tui, "at 5:00.0 / 5:00.0");
    tui.key(b"p");
    expect(&tui, " REPLAY playing ");
    expect(&tui, "at 5:00.0 / 5:00.0");
    tui.key(b"\x1b[D");
    expect(&tui, "at 4:0");
    tui.key(b"\x1b[5~");
    expect(&tui, "at 0:0");
    tui.key(b"\x1b[F");
    tui.key(b"p");
    expect(&tui, " REPLAY paused ");
    expect(&tui, "at 5:00.0 / 5:00.0");
    tui.key(b"\x1b[H");
    expect(&tui, "at 0:00.0 / 5:00.0");
    // The status line follows the seek back: no longer at the end.
    let (_, shown) = tui.wait_screen(" REPLAY  0:0", 20);
    assert!(!shown.lines().next().unwrap().contains("END"), "{shown}");
    tui.key(b"1");
    tui.key(b"p");
    expect(&tui, " REPLAY playing ");
    expect(&tui, "at 5:00.0 / 5:00.0");
    tui.key(b"0");
    expect(&tui, "at 0:0");
    let (status, text) = tui.quit();
    assert!(status.success(), "exit {status:?}\n{text}");
    // Played to the end once: the recomputed summary after the terminal is restored.
    assert!(text.contains("e_a [%]"), "{text}");
}

#[test]
fn exit_codes_of_ctrl_c_and_sigterm() {
    // q is 0 (tui_draws_panes_help_and_quits_safely); Ctrl-C is SIGINT's 130, SIGTERM 143,
    // each with the log's footer naming it.
    let dir = common::Scratch::new("tui-pty-exit");
    for (how, code, reason) in [
        ("ctrl-c", 130, StopRequest::Interrupt),
        ("-TERM", 143, StopRequest::Terminate),
    ] {
        let log = dir.path(&format!("{how}.csv"));
        let log_arg = log.display().to_string();
        let mut tui = start(
            80,
            24,
            &["--speed", "5", "--duration", "10m", "--log", &log_arg],
        );
        assert!(tui.wait_for("displacement", 20), "no screen");
        if how == "ctrl-c" {
            tui.key(b"\x03");
        } else {
            tui.signal(how);
        }
        let (status, text) = tui.wait_exit(15);
        assert_eq!(status.code(), Some(code), "{how}:\n{text}");
        let footer = common::read_log(&log).0.expect("footer");
        assert_eq!(footer.stop_reason, StopReason::Requested(reason), "{how}");
    }
}

#[test]
fn sighup_detaches_and_the_run_completes() {
    // What a dropped SSH session sends: the screen lets go, the run goes on to its end and
    // writes its footer and summary as usual, and the process exits with the run's outcome.
    let dir = common::Scratch::new("tui-pty-hup");
    let log = dir.path("run.csv");
    let summary = dir.path("run.json");
    let (log_arg, sum_arg) = (log.display().to_string(), summary.display().to_string());
    let tui = start(
        80,
        24,
        &[
            "--speed",
            "10",
            "--duration",
            "6s",
            "--log",
            &log_arg,
            "--summary",
            &sum_arg,
        ],
    );
    assert!(tui.wait_for("displacement", 20), "no screen");
    tui.signal("-HUP");
    let t0 = Instant::now();
    let (status, _) = tui.wait_exit(30);
    assert!(status.success(), "{status:?}");
    assert!(
        t0.elapsed() > Duration::from_millis(200),
        "it stopped at once"
    );
    let (footer, rows) = common::read_log(&log);
    assert_eq!(footer.expect("footer").stop_reason, StopReason::Completed);
    assert_eq!(rows, 6000);
    assert_eq!(common::json(&summary)["stop_reason"], "completed");
}

#[test]
fn a_tui_run_writes_its_summary_when_it_ends_and_exit_when_done_quits() {
    let dir = common::Scratch::new("tui-pty-end");
    let summary = dir.path("run.json");
    let sum_arg = summary.display().to_string();
    let tui = start(
        80,
        24,
        &[
            "--speed",
            "10",
            "--duration",
            "2s",
            "--no-log",
            "--summary",
            &sum_arg,
        ],
    );
    let t0 = Instant::now();
    while !summary.exists() {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "no summary before q"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let (status, text) = tui.quit();
    assert!(status.success(), "{text}");
    assert_eq!(common::json(&summary)["stop_reason"], "completed");
    // Scripted: the screen closes by itself at the end, the table follows.
    let tui = start(
        80,
        24,
        &[
            "--speed",
            "10",
            "--duration",
            "2s",
            "--no-log",
            "--exit-when-done",
        ],
    );
    let (status, text) = tui.wait_exit(30);
    assert!(status.success(), "{text}");
    assert!(text.contains("stop: completed"), "{text}");
}
