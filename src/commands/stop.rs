//! `ppybench stop RUN`: stop one of this user's running experiments safely, as `q` would in
//! its own terminal — 0 V, the log's footer (reason `stopped by request`), the summary — and
//! wait for it to end. On a terminal it first shows which run that is (name, profile, log,
//! elapsed, pid, when and from where it started) and asks; `--yes` is for scripts, and without
//! a terminal to ask on it is required.

use std::io::{BufRead, IsTerminal, Read};
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Result;
use clap::Args;

use super::ls::format_start;
use crate::errln;
use crate::outcome::{bad_input, exit};
use crate::session::client;
use crate::session::wire::RunStatus;
use crate::tui::panes::info::plant_name;
use crate::units::{format_duration, DurationStyle};

#[derive(Args, Debug)]
pub struct StopArgs {
    /// The run: its id or name from `ppybench ls`, or the path of its socket.
    pub run: String,
    /// Stop it without asking (for scripts; needed when stdin is not a terminal).
    #[arg(long, short)]
    pub yes: bool,
    /// How long to wait for the run to confirm it has ended, s (0.001 to 86400).
    #[arg(long, default_value_t = 30.0, value_name = "S", value_parser = wait_s, allow_hyphen_values = true)]
    pub wait: f64,
}

/// `--wait`: checked before the run is asked to stop, so that a bad value never stops it
/// and then fails.
fn wait_s(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(s) if (1e-3..=86_400.0).contains(&s) => Ok(s),
        _ => Err(format!(
            "'{text}': seconds from 0.001 to 86400 (a day), e.g. --wait 60"
        )),
    }
}

/// The run `st` as the question shows it.
fn describe(st: &RunStatus) -> String {
    let name = st
        .name
        .as_ref()
        .map(|n| format!(" {n:?}"))
        .unwrap_or_default();
    format!(
        "run {id}{name} (pid {pid})\n  profile {profile}, controller {controller}, plant {plant}\n  \
         log {log}\n  elapsed {elapsed} / {total}\n  started {started} from {from}",
        id = st.id,
        pid = st.pid,
        profile = st.profile,
        controller = st.controller,
        plant = plant_name(&st.plant),
        log = crate::output::printable(st.log.as_deref().unwrap_or("none")),
        elapsed = format_duration(st.elapsed_s, DurationStyle::Clock),
        total = format_duration(st.total_s, DurationStyle::Clock),
        started = format_start(st.started_unix_s),
        from = st.tty.as_deref().unwrap_or("-"),
    )
}

/// Ask on the terminal whether to stop `st`: only `y` (or `yes`) is a yes.
fn confirmed(st: &RunStatus) -> Result<bool> {
    errln!("{}", describe(st));
    crate::outcome::write_err(format_args!(
        "stop it (0 V, log footer 'stopped by request')? [y/N] "
    ));
    let mut answer = String::new();
    // One short line at most: the answer is a word.
    std::io::stdin().lock().take(256).read_line(&mut answer)?;
    Ok(matches!(
        answer.trim().to_ascii_lowercase().as_str(),
        "y" | "yes"
    ))
}

pub fn run(args: StopArgs) -> Result<ExitCode> {
    let found = client::find(Some(&args.run))?;
    let id = found.status.id.clone();
    if !args.yes {
        if !std::io::stdin().is_terminal() {
            return Err(bad_input(format!(
                "stdin is not a terminal, so `ppybench stop` cannot ask which run to stop: pass \
                 --yes to stop run {id} ({}, pid {}) without asking",
                found.status.profile, found.status.pid
            )));
        }
        if !confirmed(&found.status)? {
            crate::outln!("not stopped: run {id} goes on")?;
            return Ok(ExitCode::SUCCESS);
        }
    }
    let wait = Duration::from_secs_f64(args.wait);
    match client::stop(&found.entry.path, wait)? {
        Some(reason) => {
            crate::outln!("run {id} ended: {reason}")?;
            Ok(ExitCode::SUCCESS)
        }
        None => {
            errln!(
                "ppybench: run {id} was asked to stop but did not confirm its end within {} s",
                args.wait
            );
            Ok(ExitCode::from(exit::FAULT))
        }
    }
}
