//! The terminal UI: the control loop (or replay's player) runs in its own thread at its own
//! pace and publishes into a [`feed::Feed`]; this thread draws snapshots of it at ≤ `--fps`,
//! each frame one synchronized terminal update, and never makes the loop wait. State and keys
//! are in [`app`] and [`mode`], drawing in [`layout`], [`panes`] and [`theme`].

pub mod app;
pub mod feed;
pub mod layout;
pub mod mode;
pub mod panes;
pub mod replay;
pub mod theme;

use std::io::Write;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context, Result};
use crossterm::event::{self, Event, KeyEventKind};
use crossterm::terminal::{BeginSynchronizedUpdate, EndSynchronizedUpdate};

use crate::experiment::log::Backpressure;
use crate::experiment::runner::{StopFlag, StopRequest};
use crate::experiment::setup::{self, LogChoice};
use crate::experiment::summary::Summary;
use crate::experiment::Profile;
use app::{Action, App, Snapshot};
use feed::{lock, new_feed, Feed, FeedObserver};

/// Run an experiment with the TUI (Braille plots unless `braille` is false, at most `fps`
/// frames a second). Returns the run's summary once the user quits or the run ends, with the
/// terminal restored; the caller prints it and turns it and `stop` into the exit code.
/// Signals reach the run through `stop` (the caller installs the handlers).
pub fn run(
    profile: &Profile,
    log: &LogChoice,
    braille: bool,
    fps: f64,
    stop: &StopFlag,
) -> Result<Summary> {
    let runner = setup::prepare(profile, log, Backpressure::Count, stop)?;
    let feed = new_feed(runner.info().clone());
    let (loop_feed, loop_stop, loop_profile) = (feed.clone(), stop.clone(), profile.clone());
    let handle = std::thread::Builder::new()
        .name("control-loop".into())
        .spawn(move || {
            let mut observer = FeedObserver::new(loop_feed.clone());
            let result = setup::run(&loop_profile, runner, &loop_stop, &mut observer);
            if let Ok(summary) = &result {
                lock(&loop_feed).summary = Some(summary.clone());
            }
            result
        })
        .context("starting the control loop thread")?;

    let mut app = App::new(braille);
    let ui = ui_loop(&feed, &mut app, fps, stop);
    // Whatever ended the UI (quit, error), the loop stops: 0 V, footer. A run that had already
    // ended keeps its own outcome (completed, fault, --fail-if) for the exit code.
    if !handle.is_finished() {
        stop.request(StopRequest::User);
    }
    let summary = handle
        .join()
        .map_err(|_| anyhow!("the control loop panicked (0 V was commanded on unwind)"))??;
    ui?;
    Ok(summary)
}

/// Draw from `feed` until `q`/Esc (or a stop request from a signal); keys go to `app` and,
/// through it, to its mode.
fn ui_loop(feed: &Feed, app: &mut App, fps: f64, stop: &StopFlag) -> Result<()> {
    let mut terminal = ratatui::try_init().context("opening the terminal")?;
    let result = draw_loop(&mut terminal, feed, app, fps, stop);
    ratatui::restore();
    result
}

fn draw_loop(
    terminal: &mut ratatui::DefaultTerminal,
    feed: &Feed,
    app: &mut App,
    fps: f64,
    stop: &StopFlag,
) -> Result<()> {
    let frame_time = Duration::from_secs_f64(1.0 / fps.clamp(0.5, 120.0));
    let mut out = std::io::stdout();
    loop {
        let next_frame = Instant::now() + frame_time;
        // Two Braille dots per column: decimate to twice the width.
        let columns = 2 * terminal.size()?.width as usize;
        // The mode line first: the feed's lock is not held while the mode takes its own.
        let mode_line = app.mode.line();
        let snap = Snapshot::take(&lock(feed), app.window_s(), columns).with_mode_line(mode_line);
        crossterm::queue!(out, BeginSynchronizedUpdate)?;
        terminal.draw(|f| app.render(f, &snap))?;
        crossterm::queue!(out, EndSynchronizedUpdate)?;
        out.flush()?;
        loop {
            if matches!(
                stop.requested(),
                Some(StopRequest::Interrupt | StopRequest::Terminate | StopRequest::Quit)
            ) {
                return Ok(());
            }
            let now = Instant::now();
            if now >= next_frame {
                break;
            }
            if !event::poll(next_frame - now)? {
                break;
            }
            match event::read()? {
                Event::Key(key) if key.kind != KeyEventKind::Release => {
                    match app.on_key(key, &snap) {
                        Action::Quit => return Ok(()),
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
