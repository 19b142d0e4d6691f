//! The headless front end (`--batch`): progress on stderr, the e_a / e_m table on stdout,
//! an optional summary JSON, `--fail-if` for CI. Ctrl-C and SIGTERM stop cleanly.

use std::io::IsTerminal;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};

use super::run::RunArgs;
use crate::experiment::log::{Backpressure, Record};
use crate::experiment::metrics::Checkpoint;
use crate::experiment::runner::{Live, Observer, StopFlag};
use crate::experiment::setup;
use crate::experiment::summary::Summary;
use crate::experiment::Profile;
use crate::outcome::{exit_code, install_signal_handlers};
use crate::units::format_clock;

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
            format_clock(rec.t_s),
            format_clock(live.total as f64 * live.h),
            rec.v_V,
            live.guard.saturated_samples,
            rolling
        );
        if self.tty {
            if self.last_draw.elapsed() >= Duration::from_millis(200) {
                self.last_draw = Instant::now();
                let filled = (done * 30.0) as usize;
                eprint!(
                    "\r[{}{}] {:5.1} %  {line}\x1b[K",
                    "#".repeat(filled),
                    " ".repeat(30 - filled.min(30)),
                    100.0 * done
                );
            }
        } else if done * 10.0 >= self.next_tenth as f64 {
            self.next_tenth += 1;
            eprintln!("progress {:5.1} %  {line}", 100.0 * done);
        }
    }

    fn checkpoint(&mut self, cp: &Checkpoint) {
        if self.tty {
            eprint!("\r\x1b[K");
        }
        eprintln!(
            "checkpoint t0 = {:.3} h: e_a = {:.2} %, e_m = {:.2} %, max|V| = {:.3} V",
            cp.t_h,
            100.0 * cp.e_a,
            100.0 * cp.e_m,
            cp.v_max
        );
    }
}

pub fn run(args: &RunArgs, profile: &Profile) -> Result<ExitCode> {
    let stop = StopFlag::default();
    install_signal_handlers(&stop)?;
    let runner = setup::prepare(profile, &args.log_choice(), Backpressure::Block, &stop)?;
    let mut progress = Progress::new();
    let summary = setup::run(profile, runner, &stop, &mut progress)?;
    if progress.tty {
        eprint!("\r\x1b[K");
    }
    finish(args, &summary, &stop)
}

/// Write the summary JSON, print the table, and turn the outcome into an exit code (the
/// headless run's and the TUI's). The file first: a failing stdout must not cost it.
pub fn finish(args: &RunArgs, summary: &Summary, stop: &StopFlag) -> Result<ExitCode> {
    if let Some(path) = &args.summary {
        write_summary(path, summary)?;
    }
    crate::out!("{}", summary.table())?;
    let why = stop.requested();
    let completed = summary.completed();
    // --fail-if judges a run that went to its end; a stopped one says why instead.
    let mut held = false;
    if why.is_none() && !completed {
        eprintln!("ppybench: run stopped early: {}", summary.stop_reason);
    } else if why.is_none() {
        for msg in args.fail_if.iter().filter_map(|f| f.check(summary)) {
            eprintln!("ppybench: {msg}");
            held = true;
        }
    }
    Ok(ExitCode::from(exit_code(why, completed, held)))
}

pub fn write_summary(path: &std::path::Path, summary: &Summary) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let text = serde_json::to_string_pretty(summary)?;
    std::fs::write(path, text + "\n").with_context(|| format!("writing {}", path.display()))
}
