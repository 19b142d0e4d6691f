//! The terminal UI: the control loop (or replay's player, or the link to a run in another
//! process) runs in its own thread at its own pace and publishes into a
//! [`Feed`]; this thread draws snapshots of it at ≤ `--fps`, each
//! frame one synchronized terminal update, and never makes the loop wait. State and keys are
//! in [`app`] and [`mode`], drawing in [`layout`], [`panes`] and [`theme`].
//!
//! The screen only shows a run: starting, stopping and detaching it is the caller's, from the
//! [`Ending`] [`show`] returns. A terminal that goes away (SIGHUP, or its reads and writes
//! failing) ends the screen as [`Ending::Detached`], with the standard streams then pointed at
//! `/dev/null`, and nothing is written to it after that.

pub mod action;
pub mod app;
pub mod attached;
pub mod layout;
pub mod live;
pub mod mode;
pub mod panes;
pub mod replay;
pub mod theme;

use std::io::Write;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use crossterm::event::{self, Event, KeyEventKind};
use crossterm::terminal::{BeginSynchronizedUpdate, EndSynchronizedUpdate};

use crate::experiment::runner::{StopFlag, StopRequest};
use crate::outcome::{detach_std_ttys, Hangup};
use crate::session::feed::{lock, Feed};
use app::{Action, App, Snapshot};

/// Why the screen closed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ending {
    /// `q` or Esc.
    Quit,
    /// Ctrl-C.
    Interrupt,
    /// A signal raised the stop flag (SIGINT, SIGTERM, SIGQUIT).
    Signal,
    /// The terminal went away or the process got SIGHUP: the screen let go of it.
    Detached,
    /// `d`: the user closed the screen on a running experiment; the terminal is restored and
    /// still there.
    Released,
    /// The run ended and the screen was to close by itself (`--exit-when-done`).
    Done,
}

/// Draw `feed` until a key, a signal, a hang-up or (with `exit_when_done`) the run's end
/// closes the screen, at most `fps` frames a second; keys go to `app` and, through it, to its
/// mode. The terminal is restored in every case; an error opening it is an error, a failure
/// while drawing is the terminal going away ([`Ending::Detached`]).
pub fn show(
    feed: &Feed,
    app: &mut App,
    fps: f64,
    exit_when_done: bool,
    stop: &StopFlag,
    hangup: Option<&Hangup>,
) -> Result<Ending> {
    let mut terminal = ratatui::try_init().context("opening the terminal")?;
    let ending = draw_loop(&mut terminal, feed, app, fps, exit_when_done, stop, hangup)
        .unwrap_or(Ending::Detached);
    let_go(terminal, ending == Ending::Detached);
    Ok(ending)
}

/// Play `replay` in the TUI (Braille plots unless `braille` is false, at most `fps` frames a
/// second) until the user quits or `stop` is raised. Returns the recomputed summary if the
/// player got to the end of the log, with the terminal restored.
pub fn play(
    replay: replay::Replay,
    braille: bool,
    fps: f64,
    stop: &StopFlag,
) -> Result<Option<crate::experiment::summary::Summary>> {
    let (feed, keys, playing) = replay::start(replay)?;
    let mut app = App::with_mode(braille, mode::Mode::Replay(keys));
    let ui = show(&feed, &mut app, fps, false, stop, None);
    // Ctrl-C is SIGINT's key, here as in a live run: the caller's exit code is 130.
    if matches!(ui, Ok(Ending::Interrupt)) {
        stop.request(crate::experiment::runner::StopRequest::Interrupt);
    }
    let played = playing.finish();
    ui?;
    played
}

/// Restore the terminal, ignoring what fails (it may be gone); with `detach`, or if it turns
/// out to be gone, point the standard streams at `/dev/null` before the terminal is dropped
/// (its drop writes to it, and prints to stderr, which would panic, when that fails).
fn let_go(mut terminal: ratatui::DefaultTerminal, detach: bool) {
    let shown = terminal.show_cursor().is_ok();
    let _ = crossterm::terminal::disable_raw_mode();
    let left =
        crossterm::execute!(std::io::stdout(), crossterm::terminal::LeaveAlternateScreen).is_ok();
    if detach || !shown || !left {
        detach_std_ttys();
    }
    drop(terminal);
}

/// The terminal the keys come from, watched for input and for going away. Crossterm reads it
/// in a loop that never ends once it has hung up (each read returns 0 bytes or EIO, neither of
/// which it stops on), so the screen asks here first and calls crossterm only with input
/// waiting.
struct Tty {
    fd: std::os::unix::io::RawFd,
    /// `/dev/tty` when stdin is not the terminal (what crossterm reads then).
    _own: Option<std::fs::File>,
}

/// What [`Tty::wait`] saw.
enum Ready {
    Input,
    Gone,
    Timeout,
}

impl Tty {
    fn open() -> Tty {
        use std::io::IsTerminal;
        use std::os::unix::io::AsRawFd;
        if std::io::stdin().is_terminal() {
            return Tty {
                fd: libc::STDIN_FILENO,
                _own: None,
            };
        }
        match std::fs::File::open("/dev/tty") {
            Ok(f) => Tty {
                fd: f.as_raw_fd(),
                _own: Some(f),
            },
            Err(_) => Tty {
                fd: libc::STDIN_FILENO,
                _own: None,
            },
        }
    }

    /// Wait up to `timeout` for a key, or for the terminal to hang up.
    #[allow(unsafe_code)] // libc's poll
    fn wait(&self, timeout: Duration) -> Ready {
        let mut p = libc::pollfd {
            fd: self.fd,
            events: libc::POLLIN,
            revents: 0,
        };
        // Rounded up: a wait of less than a millisecond is not a busy loop of zero waits.
        let ms = timeout.as_micros().div_ceil(1000).min(i32::MAX as u128) as libc::c_int;
        // SAFETY: poll on one pollfd that lives for the call.
        let rc = unsafe { libc::poll(&mut p, 1, ms) };
        if rc < 0 {
            return match std::io::Error::last_os_error().kind() {
                std::io::ErrorKind::Interrupted => Ready::Timeout,
                _ => Ready::Gone,
            };
        }
        if rc == 0 {
            Ready::Timeout
        } else if p.revents & (libc::POLLHUP | libc::POLLERR | libc::POLLNVAL) != 0 {
            Ready::Gone
        } else {
            Ready::Input
        }
    }
}

fn draw_loop(
    terminal: &mut ratatui::DefaultTerminal,
    feed: &Feed,
    app: &mut App,
    fps: f64,
    exit_when_done: bool,
    stop: &StopFlag,
    hangup: Option<&Hangup>,
) -> Result<Ending> {
    let frame_time = Duration::from_secs_f64(1.0 / fps.clamp(0.5, 120.0));
    let mut out = std::io::stdout();
    let tty = Tty::open();
    loop {
        let next_frame = Instant::now() + frame_time;
        // Two Braille dots per column: decimate to twice the width.
        let columns = 2 * terminal.size()?.width as usize;
        // The mode line first: the feed's lock is not held while the mode takes its own.
        let mode_line = app.mode.line();
        let snap = Snapshot::take(&lock(feed), app.window_s(), columns).with_mode_line(mode_line);
        crossterm::queue!(out, BeginSynchronizedUpdate)?;
        terminal.draw(|f| f.render_widget(layout::Screen::new(app, &snap), f.area()))?;
        crossterm::queue!(out, EndSynchronizedUpdate)?;
        out.flush()?;
        if exit_when_done && snap.shared.ended.is_some() {
            return Ok(Ending::Done);
        }
        loop {
            if hangup.is_some_and(Hangup::happened) {
                return Ok(Ending::Detached);
            }
            if matches!(
                stop.requested(),
                Some(StopRequest::Interrupt | StopRequest::Terminate | StopRequest::Quit)
            ) {
                return Ok(Ending::Signal);
            }
            let now = Instant::now();
            if now >= next_frame {
                break;
            }
            // Crossterm may hold keys it has read already: those first, once the terminal is
            // known to be still there.
            if matches!(tty.wait(Duration::ZERO), Ready::Gone) {
                return Ok(Ending::Detached);
            }
            if !event::poll(Duration::ZERO)? {
                // Short waits: a hang-up or a signal is seen within 50 ms at any frame rate.
                match tty.wait((next_frame - now).min(Duration::from_millis(50))) {
                    Ready::Gone => return Ok(Ending::Detached),
                    Ready::Timeout | Ready::Input => continue,
                }
            }
            match event::read()? {
                Event::Key(key) if key.kind != KeyEventKind::Release => {
                    match app.on_key(key, &snap) {
                        Action::Quit => return Ok(Ending::Quit),
                        Action::Interrupt => return Ok(Ending::Interrupt),
                        Action::Detach => return Ok(Ending::Released),
                        Action::None => {}
                    }
                    break;
                }
                Event::Resize(..) => break,
                _ => {}
            }
        }
    }
}
