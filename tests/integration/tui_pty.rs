//! The TUI in a pseudo-terminal: it draws its panes in synchronized frames, shows the help,
//! stops on `q` then `y` with 0 V and prints the summary after restoring the terminal, detaches
//! on `d`; replay's player answers its keys on its mode line.

use crate::common;

use std::time::{Duration, Instant};

use common::pty::{start, Tui};
use ppybench::experiment::stop::{StopReason, StopRequest};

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
fn q_asks_before_stopping_a_run_and_d_leaves_it_running() {
    let mut tui = start(80, 24, &["--speed", "5", "--duration", "10m", "--no-log"]);
    // The way out is on the smallest screen.
    let (found, shown) = tui.wait_screen("q stop · d detach · ? keys", 20);
    assert!(found, "no key hint at 80x24:\n{shown}");
    tui.key(b"q");
    let (found, shown) = tui.wait_screen("STOP the run?", 5);
    assert!(found, "q did not ask:\n{shown}");
    assert!(
        shown.contains(" left"),
        "the question says what is left:\n{shown}"
    );
    // Any key but y keeps the experiment going.
    tui.key(b"n");
    std::thread::sleep(Duration::from_millis(500));
    let (asking, shown) = tui.wait_screen("STOP the run?", 0);
    assert!(!asking, "the question stayed:\n{shown}");
    assert!(shown.contains("RUNNING"), "{shown}");
    // d closes the screen; the run goes on in the process and says how to reach it.
    tui.key(b"d");
    assert!(
        tui.wait_for("the run goes on in this process", 5),
        "d did not detach"
    );
    std::thread::sleep(Duration::from_millis(300));
    assert!(tui.wait_for("ppybench attach", 1));
    // Still running: SIGINT now stops it as it would any run, 0 V and exit 130.
    tui.signal("-INT");
    let (status, text) = tui.wait_exit(15);
    assert_eq!(status.code(), Some(130), "{text}");
    assert!(text.contains("interrupted (SIGINT)"), "{text}");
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
fn a_terminal_that_goes_away_detaches_and_the_run_completes() {
    // The terminal closed under the run, with no signal (a killed tmux server, an SSH
    // connection gone): its reads and writes fail, and the run goes on without it.
    let dir = common::Scratch::new("tui-pty-gone");
    let log = dir.path("run.csv");
    let summary = dir.path("run.json");
    let (log_arg, sum_arg) = (log.display().to_string(), summary.display().to_string());
    let mut tui = start(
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
    let pid = tui.pid();
    tui.hang_up();
    let t0 = Instant::now();
    // The shell around it may die with the terminal; ppybench itself must finish its run.
    while std::path::Path::new(&format!("/proc/{pid}/exe")).exists() {
        assert!(t0.elapsed() < Duration::from_secs(30), "still running");
        std::thread::sleep(Duration::from_millis(50));
        let _ = tui.child.try_wait();
    }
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
    // Ended: q quits at once, no question.
    let (ended, shown) = tui.wait_screen("ENDED", 10);
    assert!(ended, "{shown}");
    let (status, text) = tui.quit();
    assert!(status.success(), "{text}");
    assert!(!text.contains("STOP the run?"), "an ended run asked");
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
