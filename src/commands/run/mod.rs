//! `ppybench [OPTIONS]`: run an experiment — in the TUI on a terminal, headless with `--batch`
//! (or when stdout is not a terminal).
//!
//! In the TUI the control loop runs on a thread of its own and the screen reads its feed; when
//! the run ends the loop thread writes the summary file at once (the log's footer is already
//! written), and the screen says so until `q` (or closes by itself with `--exit-when-done`).
//! A hang-up detaches the screen: the run goes on to its end without it.

pub mod batch;

use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;
use std::thread::JoinHandle;

use anyhow::{anyhow, Context, Result};

use crate::commands::ProfileArgs;
use crate::control::ControllerKind;
use crate::experiment::log::Backpressure;
use crate::experiment::profile::Override;
use crate::experiment::runner::{Runner, StopFlag, StopRequest};
use crate::experiment::setup::{self, resolve_profile, LogChoice, Overrides};
use crate::experiment::stop::StopReason;
use crate::experiment::summary::{FailIf, Summary};
use crate::experiment::Profile;
use crate::outcome::{self, bad_input};
use crate::plant::PlantKind;
use crate::session::client::NameTaken;
use crate::session::dir::NameClaim;
use crate::session::feed::{lock, new_feed, Feed, FeedObserver};
use crate::session::server::Server;
use crate::tui::{self, app::App, Ending};
use crate::units::parse_duration;

#[derive(Debug, Clone, clap::Args)]
#[command(mut_arg("profile", |a| a.help("Built-in profile (batch-one, batch-two, non-pe, typical), a path to a TOML file, or a log (FILE.csv): the profile its header records")))]
#[command(mut_arg("sets", |a| a.help("Override any profile key, e.g. --set controller.estimator.beta=0.1 (repeatable)")))]
pub struct RunArgs {
    #[command(flatten)]
    pub profile: ProfileArgs,
    /// Controller: adaptive (the robust self-tuning regulator), pid, or fixed-mf (default: the
    /// profile's controller.kind, adaptive in the built-in profiles).
    #[arg(long, short, value_parser = controller_parser())]
    pub controller: Option<ControllerKind>,
    /// Plant: the built-in simulated trilayer, or a serial DAQ (needs --port) (default: the
    /// profile's plant.kind, sim in the built-in profiles).
    #[arg(long, value_enum)]
    pub plant: Option<PlantArg>,
    /// Serial port of the DAQ (e.g. /dev/ttyACM0; `ppybench ports` lists them).
    #[arg(long, value_name = "PATH")]
    pub port: Option<String>,
    /// Serial baud rate, bits/s (default: the profile's plant.baud, 115200).
    #[arg(long, value_name = "B")]
    pub baud: Option<u32>,
    /// Serial DAQ on a loaded host: real-time scheduling (SCHED_FIFO) for the sampling and
    /// serial reader threads and locked memory (plant.realtime = true); a refusal is reported
    /// on stderr and the run goes on at normal priority.
    #[arg(long)]
    pub realtime: bool,
    /// Run length in plant time: 100s, 30m, 4h, '90 min', or plain seconds (default: the
    /// profile's experiment.duration_s, 4 h in the built-in profiles).
    #[arg(long, short, value_name = "DUR", value_parser = parse_duration, allow_hyphen_values = true)]
    pub duration: Option<f64>,
    /// Seed of the simulated plant's noise (default: the profile's experiment.seed, 1).
    #[arg(long, value_name = "N")]
    pub seed: Option<u64>,
    /// Pacing of the simulated plant: 1 = real time, N = N times faster, max = as fast as it can.
    /// Default: the profile's (real time) in the TUI, max with --batch.
    #[arg(long, value_name = "N|max", value_parser = parse_speed, allow_hyphen_values = true)]
    pub speed: Option<String>,
    /// Log every sample to this CSV file (default: `logs/<UTC time>_<profile>_<controller>.csv.zst`,
    /// `.csv` at `--speed max`).
    // The help text without the backticks rustdoc needs for the angle brackets.
    #[arg(
        long,
        value_name = "FILE",
        conflicts_with = "no_log",
        help = "Log every sample to this CSV file, or .csv.zst for a compressed one (default: logs/<UTC time>_<profile>_<controller>.csv.zst; .csv at --speed max, as with --batch)"
    )]
    pub log: Option<PathBuf>,
    /// Do not write a log.
    #[arg(long)]
    pub no_log: bool,
    /// Replace an existing --log file: a regular file only (never a directory, FIFO, device or
    /// symbolic link, which are refused), never the profile or θ file, and never a file other
    /// than a summary JSON as --summary.
    #[arg(long)]
    pub force: bool,
    /// θ file (from `ppybench identify`) for the fixed model-following controller: with
    /// --controller fixed-mf (or a profile whose controller is fixed-mf) only; with any other
    /// controller it is an error (exit 2), not silently ignored.
    #[arg(long, value_name = "FILE.toml")]
    pub theta: Option<PathBuf>,
    /// Headless: no terminal UI, progress on stderr, the e_a / e_m table at the end.
    #[arg(long)]
    pub batch: bool,
    /// Write the run's summary as JSON to this file.
    #[arg(long, value_name = "FILE.json")]
    pub summary: Option<PathBuf>,
    /// Exit with code 3 when this holds at the end, e.g. 'max(e_a)>0.05' (at any checkpoint)
    /// or 'e_m>0.1' (at the last one); repeatable. e_a and e_m thresholds are fractions or
    /// percentages ('e_a>5%' is 'e_a>0.05').
    #[arg(long = "fail-if", value_name = "EXPR")]
    pub fail_if: Vec<FailIf>,
    /// TUI frame rate limit, frames per second (0.1 to 240).
    #[arg(long, default_value_t = 30.0, value_name = "FPS", value_parser = parse_fps, allow_hyphen_values = true)]
    pub fps: f64,
    /// TUI: draw charts with block characters instead of Braille (for fonts without Braille).
    #[arg(long)]
    pub no_braille: bool,
    /// TUI: close the screen by itself when the run ends (for scripted runs), instead of
    /// showing the end until `q`.
    #[arg(long)]
    pub exit_when_done: bool,
    /// A name for the run, which `ppybench ls` shows and `attach` and `stop` take in place of
    /// its id: 1 to 32 printable characters, no spaces, no '/', not only digits; no other
    /// running experiment of this user may have it.
    #[arg(long, value_name = "NAME", value_parser = crate::session::dir::check_name)]
    pub name: Option<String>,
}

/// `--controller`: one of the core's [`ControllerKind::ALL`], listed as clap's possible values.
pub fn controller_parser() -> impl clap::builder::TypedValueParser<Value = ControllerKind> {
    use clap::builder::TypedValueParser;
    clap::builder::PossibleValuesParser::new(ControllerKind::ALL.map(|k| k.as_str()))
        .try_map(|s| s.parse::<ControllerKind>())
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PlantArg {
    Sim,
    Serial,
}

impl RunArgs {
    pub fn overrides(&self, batch: bool) -> Overrides {
        let mut options = Vec::new();
        if self.speed.is_none() && batch {
            // --batch's own pace, which no error should name: the user did not type it.
            options.push(Override::implied(r#"experiment.speed="max""#.into()));
        }
        if self.realtime {
            // A --set plant.realtime=… beside it is refused, as for every typed option.
            options.push(Override::option(
                "plant.realtime=true".into(),
                "--realtime".into(),
            ));
        }
        Overrides {
            controller: self.controller,
            duration_s: self.duration,
            seed: self.seed,
            speed: self.speed.clone(),
            plant: self.plant.map(|p| match p {
                PlantArg::Sim => PlantKind::Sim,
                PlantArg::Serial => PlantKind::Serial,
            }),
            port: self.port.clone(),
            baud: self.baud,
            theta_file: self.theta.clone(),
            options,
            sets: self.profile.sets.clone(),
        }
    }

    pub fn log_choice(&self) -> LogChoice {
        match (&self.log, self.no_log) {
            (_, true) => LogChoice::Off,
            (Some(p), false) => LogChoice::File(p.clone()),
            (None, false) => LogChoice::Default,
        }
    }
}

pub fn run(args: RunArgs) -> Result<ExitCode> {
    check_outputs(&args).map_err(bad_input)?;
    // Before anything is opened, and held until the run has ended: a refused run leaves no log
    // behind, and two runs started together cannot both get one name.
    let _name = match &args.name {
        Some(name) => claim_name(name)?,
        None => None,
    };
    let batch = args.batch || !std::io::stdout().is_terminal();
    let profile = resolve_profile(&args.profile.profile, &args.overrides(batch))?;
    if args.theta.is_some() && profile.controller.kind != ControllerKind::FixedMf {
        return Err(bad_input(format!(
            "--theta applies to --controller fixed-mf only (this run's controller is {}): drop \
             --theta, or add --controller fixed-mf",
            profile.controller.kind.as_str()
        )));
    }
    if batch {
        batch::run(&args, &profile)
    } else {
        run_tui(&args, &profile)
    }
}

/// `--name`'s claim. A runtime directory that cannot be used is not a reason to refuse the
/// run: the socket's warning says it (and no other run can see this one's name either).
fn claim_name(name: &str) -> Result<Option<NameClaim>> {
    let taken = match crate::session::client::claim_name(name) {
        Ok(Ok(claim)) => return Ok(Some(claim)),
        Ok(Err(taken)) => taken,
        Err(_) => return Ok(None),
    };
    let by = match taken {
        NameTaken::By { id, pid } => {
            let pid = pid.map(|p| format!(", pid {p}")).unwrap_or_default();
            format!("run {id}{pid} already has that name")
        }
        NameTaken::Starting => "a run starting at this moment has that name".to_string(),
    };
    Err(bad_input(format!(
        "--name {name:?}: {by}: pick another, or stop that run first (`ppybench ls` lists them)"
    )))
}

/// The run in the TUI: the loop on its thread, the screen on this one, then the table and the
/// exit code of the run's own outcome.
fn run_tui(args: &RunArgs, profile: &Profile) -> Result<ExitCode> {
    // The screen owns the terminal: on SIGHUP it lets go by itself and the run goes on.
    outcome::tui_owns_terminal();
    let (stop, hangup) = (outcome::stop_flag(), outcome::hangup());
    let runner = setup::prepare(profile, &args.log_choice(), Backpressure::Count, &stop)?;
    let feed = new_feed(runner.info().clone());
    let server = serve(&feed, &stop, args.name.as_deref());
    let handle = spawn_loop(profile, runner, &feed, &stop, args.summary.clone())?;
    let mut app = App::new(!args.no_braille);
    // A screen that panics (a bug) must not take the loop with it: unwinding out of here
    // would end the process with the loop's thread cut off, no 0 V commanded by the host and
    // the log without its last rows and footer. It is an error like any failure of the
    // screen: the loop is stopped and joined below. (ratatui's panic hook has restored the
    // terminal and printed the panic by then.)
    let shown = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        tui::show(
            &feed,
            &mut app,
            args.fps,
            args.exit_when_done,
            &stop,
            Some(&hangup),
        )
    }))
    .unwrap_or_else(|panic| {
        Err(anyhow!(
            "the screen failed ({}): the run was stopped as on q (0 V, the log's footer written)",
            panic_text(panic.as_ref())
        ))
    });
    // Whatever closed the screen but a hang-up, the loop stops: 0 V, footer. A run that had
    // already ended keeps its own outcome (completed, fault, --fail-if) for the exit code.
    let running = !handle.is_finished();
    match shown {
        Ok(Ending::Interrupt) if running => stop.request(StopRequest::Interrupt),
        Ok(Ending::Quit) | Err(_) if running => stop.request(StopRequest::User),
        Ok(Ending::Released) if running => say_released(server.as_ref()),
        _ => {}
    }
    let ended = handle
        .join()
        .map_err(|_| anyhow!("the control loop panicked (0 V was commanded on unwind)"))?;
    shown?;
    let summary = ended.summary?;
    ended.written?;
    batch::report(args, &summary)
}

/// A panic's message, as far as it has one.
fn panic_text(panic: &(dyn std::any::Any + Send)) -> &str {
    panic
        .downcast_ref::<&str>()
        .copied()
        .or_else(|| panic.downcast_ref::<String>().map(String::as_str))
        .unwrap_or("a panic without a message")
}

/// What `d` left: the run going on in this process, and how to reach it.
fn say_released(server: Option<&Server>) {
    let pid = std::process::id();
    let how = match server {
        Some(s) => format!(
            "`ppybench attach {id}` shows it again, `ppybench stop {id}` stops it",
            id = s.id()
        ),
        None => "it has no socket, so only Ctrl-C here or a signal stops it".into(),
    };
    // The screen is gone; a closed terminal here is no reason to stop the run.
    let _ = crate::outln!(
        "detached: the run goes on in this process (pid {pid}) to its end; {how}. This \
         terminal may be closed: the run survives the hang-up (Ctrl-C here stops it safely)."
    );
}

/// Serve `feed` on the run's socket, for `ppybench ls`, `attach` and `stop`, as the run
/// `name` (`--name`) if it has one; a run that cannot have one (no private directory for it)
/// runs without, and says so.
pub fn serve(feed: &Feed, stop: &StopFlag, name: Option<&str>) -> Option<Server> {
    match Server::start(feed, stop, name) {
        Ok(server) => Some(server),
        Err(e) => {
            crate::errln!(
                "ppybench: warning: this run has no socket ({e:#}): `ppybench ls`, `attach` and \
                 `stop` will not see it"
            );
            None
        }
    }
}

/// What the loop thread hands back: the summary, and whether its file was written.
struct Ended {
    summary: Result<Summary>,
    written: Result<()>,
}

/// Run `runner` on a thread of its own, publishing into `feed`; at the end, write the summary
/// to `summary_path` and mark the feed ended, both at once.
fn spawn_loop(
    profile: &Profile,
    runner: Runner,
    feed: &Feed,
    stop: &StopFlag,
    summary_path: Option<PathBuf>,
) -> Result<JoinHandle<Ended>> {
    let (feed, stop, profile) = (feed.clone(), stop.clone(), profile.clone());
    std::thread::Builder::new()
        .name("control-loop".into())
        .spawn(move || {
            let mut observer = FeedObserver::new(feed.clone());
            let summary = setup::run(&profile, runner, &stop, &mut observer);
            let written = match (&summary, &summary_path) {
                (Ok(s), Some(path)) => batch::write_summary(path, s),
                _ => Ok(()),
            };
            lock(&feed).ended = Some(match &summary {
                Ok(s) => s.stop_reason.clone(),
                Err(e) => StopReason::Error(format!("{e:#}")),
            });
            Ended { summary, written }
        })
        .context("starting the control loop thread")
}

/// The files this run would write, against the files it reads (see [`super::outputs`]).
fn check_outputs(args: &RunArgs) -> std::result::Result<(), String> {
    use super::outputs::{check, Kind, Output};
    let profile = std::path::Path::new(&args.profile.profile);
    let mut inputs = Vec::new();
    if profile.is_file() {
        inputs.push(("profile", profile));
    }
    if let Some(theta) = &args.theta {
        inputs.push(("θ file", theta.as_path()));
    }
    let mut outputs = Vec::new();
    if let (Some(log), false) = (&args.log, args.no_log) {
        outputs.push(Output {
            option: "--log",
            path: log,
            kind: Kind::Log,
        });
    }
    if let Some(summary) = &args.summary {
        outputs.push(Output {
            option: "--summary",
            path: summary,
            kind: Kind::Json,
        });
    }
    check(&inputs, &outputs, args.force)
}

/// `--fps`: a frame rate the TUI can keep (`nan` once panicked in the frame timer).
pub fn parse_fps(text: &str) -> std::result::Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(fps) if (0.1..=240.0).contains(&fps) => Ok(fps),
        _ => Err(format!(
            "'{text}' is not a frame rate from 0.1 to 240 frames per second"
        )),
    }
}

/// `--speed`: checked here, so a bad factor is a bad argument (exit 2) named as `--speed`.
pub(crate) fn parse_speed(text: &str) -> std::result::Result<String, String> {
    text.parse::<crate::experiment::pacer::Speed>()
        .map(|_| text.to_string())
        .map_err(|e| format!("{e:#}"))
}
