//! The headless front end (`--batch`): progress on stderr, the e_a / e_m table on stdout,
//! an optional summary JSON, `--fail-if` for CI. Ctrl-C and SIGTERM stop cleanly; SIGHUP (a
//! dropped SSH session) does not stop the run, which goes on to its end without the terminal.

use std::io::IsTerminal;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::Result;

use super::RunArgs;
use crate::errln;
use crate::experiment::drying::ObserverRow;
use crate::experiment::log::{Backpressure, Record};
use crate::experiment::metrics::Checkpoint;
use crate::experiment::pacer::Speed;
use crate::experiment::runner::{Live, Observer};
use crate::experiment::setup;
use crate::experiment::stop::StopReason;
use crate::experiment::summary::Summary;
use crate::experiment::Profile;
use crate::outcome::{exit_code_of, write_err};
use crate::session::feed::{lock, new_feed, FeedObserver};
use crate::units::{format_duration, DurationStyle};

/// Progress on stderr: a bar redrawn in place on a terminal, a plain line every 10 % otherwise.
struct Progress {
    tty: bool,
    every: u64,
    last_draw: Instant,
    next_tenth: u64,
}

impl Progress {
    fn new() -> Progress {
        Progress {
            tty: std::io::stderr().is_terminal(),
            every: 1024,
            last_draw: Instant::now(),
            next_tenth: 1,
        }
    }
}

impl Observer for Progress {
    fn every(&self) -> u64 {
        self.every
    }

    fn sample(&mut self, rec: &Record, live: &dyn Fn() -> Live) {
        let live = live();
        if live.total == 0 {
            return;
        }
        let done = live.k as f64 / live.total as f64;
        let rolling = live
            .rolling
            .map(|(a, m)| format!("e_a {:.2} %  e_m {:.2} %", 100.0 * a, 100.0 * m))
            .unwrap_or_default();
        let line = format!(
            "{} / {}  V {:+.3}  saturated {}  {}",
            format_duration(rec.t_s, DurationStyle::Clock),
            format_duration(live.total as f64 * live.h, DurationStyle::Clock),
            rec.v_V,
            live.guard.saturated_samples,
            rolling
        );
        if self.tty {
            if self.last_draw.elapsed() >= Duration::from_millis(200) {
                self.last_draw = Instant::now();
                let filled = (done * 30.0) as usize;
                write_err(format_args!(
                    "\r[{}{}] {:5.1} %  {line}\x1b[K",
                    "#".repeat(filled),
                    " ".repeat(30 - filled.min(30)),
                    100.0 * done
                ));
            }
        } else if done * 10.0 >= self.next_tenth as f64 {
            self.next_tenth += 1;
            errln!("progress {:5.1} %  {line}", 100.0 * done);
        }
    }

    fn checkpoint(&mut self, cp: &Checkpoint) {
        if self.tty {
            write_err(format_args!("\r\x1b[K"));
        }
        let which = if cp.final_window {
            "final T from"
        } else {
            "checkpoint"
        };
        errln!(
            "{which} t0 = {:.3} h: e_a = {:.2} %, e_m = {:.2} %, max|V| = {:.3} V",
            cp.t_h,
            100.0 * cp.e_a,
            100.0 * cp.e_m,
            cp.v_max
        );
    }
}

/// The batch run's observers: the feed its socket serves, and every 1024th sample the
/// progress line. A paced run feeds every sample; an unpaced one (`--speed max`, over in
/// seconds) every [`UNPACED_FEED_EVERY`]th, so that serving screens costs it nothing
/// measurable.
struct Both<'a> {
    progress: &'a mut Progress,
    feed: FeedObserver,
    /// Samples between calls, and calls between progress lines.
    every: u64,
    per_progress: u64,
    countdown: u64,
}

/// Samples between two fed to the screens of an unpaced batch run.
const UNPACED_FEED_EVERY: u64 = 256;

impl Observer for Both<'_> {
    fn every(&self) -> u64 {
        self.every
    }

    fn sample(&mut self, rec: &Record, live: &dyn Fn() -> Live) {
        self.feed.sample(rec, live);
        if self.countdown == 0 {
            self.countdown = self.per_progress;
        }
        self.countdown -= 1;
        if self.countdown == 0 {
            self.progress.sample(rec, live);
        }
    }

    fn checkpoint(&mut self, cp: &Checkpoint) {
        self.feed.checkpoint(cp);
        self.progress.checkpoint(cp);
    }

    fn drying_checkpoint(&mut self, row: &ObserverRow) {
        errln!("{}", row.line());
    }
}

pub fn run(args: &RunArgs, profile: &Profile) -> Result<ExitCode> {
    // A hang-up is not a reason to stop: the run completes, its terminal streams go quiet
    // (the process rules point them at /dev/null).
    let stop = crate::outcome::stop_flag();
    let runner = setup::prepare(profile, &args.log_choice(), Backpressure::Block, &stop)?;
    let feed = new_feed(runner.info().clone());
    let server = super::serve(&feed, &stop, args.name.as_deref());
    let mut progress = Progress::new();
    if let (Some(s), true) = (&server, progress.tty) {
        errln!(
            "ppybench: run {id}: `ppybench attach {id}` to watch it, `ppybench stop {id}` to stop it",
            id = s.id()
        );
    }
    let every = match profile.speed()? {
        Speed::Max => UNPACED_FEED_EVERY,
        Speed::Factor(_) => 1,
    };
    let per_progress = (progress.every / every).max(1);
    let mut observer = Both {
        progress: &mut progress,
        feed: FeedObserver::new(feed.clone()),
        every,
        per_progress,
        countdown: 0,
    };
    let summary = setup::run(profile, runner, &stop, &mut observer);
    lock(&feed).ended = Some(match &summary {
        Ok(s) => s.stop_reason.clone(),
        Err(e) => StopReason::Error(format!("{e:#}")),
    });
    let summary = summary?;
    if progress.tty {
        write_err(format_args!("\r\x1b[K"));
    }
    // The file first: a failing stdout must not cost it.
    if let Some(path) = &args.summary {
        write_summary(path, &summary)?;
    }
    report(args, &summary)
}

/// Print the table and turn the run's outcome into an exit code (the headless run's and the
/// TUI's, once the summary file is written): the reason the run ended decides, so a signal or
/// a key after the end does not change it.
pub fn report(args: &RunArgs, summary: &Summary) -> Result<ExitCode> {
    crate::out!("{}", summary.table())?;
    let reason = &summary.stop_reason;
    // --fail-if judges a run that went to its end; a stopped one says why instead.
    let mut held = false;
    match reason {
        StopReason::Completed => {
            for msg in args.fail_if.iter().filter_map(|f| f.check(summary)) {
                errln!("ppybench: {msg}");
                held = true;
            }
        }
        StopReason::Requested(_) => {}
        _ => errln!("ppybench: run stopped early: {reason}"),
    }
    Ok(ExitCode::from(exit_code_of(reason, held)))
}

/// The summary JSON, written whole: a full disk or a signal leaves the older summary or none,
/// never an empty or partial one. (`--summary` was checked before the run: a summary over a
/// summary only.)
pub fn write_summary(path: &std::path::Path, summary: &Summary) -> Result<()> {
    let text = serde_json::to_string_pretty(summary)? + "\n";
    crate::output::write_whole("--summary", path, true, text.as_bytes())
}
