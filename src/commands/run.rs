//! `ppybench [OPTIONS]`: run an experiment — in the TUI on a terminal, headless with `--batch`
//! (or when stdout is not a terminal).

use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;

use crate::control::ControllerKind;
use crate::experiment::runner::StopFlag;
use crate::experiment::setup::{resolve_profile, LogChoice, Overrides};
use crate::experiment::summary::FailIf;
use crate::outcome::install_signal_handlers;
use crate::plant::PlantKind;
use crate::units::parse_duration;

#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    /// Built-in profile (batch-one, batch-two, non-pe, typical) or a path to a TOML file.
    #[arg(long, short, default_value = "batch-one")]
    pub profile: String,
    /// Controller: adaptive (the robust self-tuning regulator), pid, or fixed-mf.
    #[arg(long, short, value_enum)]
    pub controller: Option<ControllerArg>,
    /// Plant: the built-in simulated trilayer, or a serial DAQ (needs --port).
    #[arg(long, value_enum)]
    pub plant: Option<PlantArg>,
    /// Serial port of the DAQ (e.g. /dev/ttyACM0; `ppybench ports` lists them).
    #[arg(long, value_name = "PATH")]
    pub port: Option<String>,
    /// Serial baud rate.
    #[arg(long, value_name = "B")]
    pub baud: Option<u32>,
    /// Run length: 100s, 30m, 4h, or plain seconds.
    #[arg(long, short, value_name = "DUR", value_parser = parse_duration, allow_hyphen_values = true)]
    pub duration: Option<f64>,
    /// Seed of the simulated plant's noise.
    #[arg(long, value_name = "N")]
    pub seed: Option<u64>,
    /// Pacing of the simulated plant: 1 = real time, N = N times faster, max = as fast as it can.
    /// Default: the profile's (real time) in the TUI, max with --batch.
    #[arg(long, value_name = "N|max", value_parser = parse_speed, allow_hyphen_values = true)]
    pub speed: Option<String>,
    /// Log every sample to this CSV file (default: `logs/<UTC time>_<profile>_<controller>.csv`).
    // The help text without the backticks rustdoc needs for the angle brackets.
    #[arg(
        long,
        value_name = "FILE",
        conflicts_with = "no_log",
        help = "Log every sample to this CSV file (default: logs/<UTC time>_<profile>_<controller>.csv)"
    )]
    pub log: Option<PathBuf>,
    /// Do not write a log.
    #[arg(long)]
    pub no_log: bool,
    /// Overwrite an existing --log file (never the profile or θ file, and never a file other
    /// than a summary JSON as --summary).
    #[arg(long)]
    pub force: bool,
    /// θ file (from `ppybench identify`) for the fixed model-following controller: with
    /// --controller fixed-mf (or a profile whose controller is fixed-mf) only; with any other
    /// controller it is an error (exit 2), not silently ignored.
    #[arg(long, value_name = "FILE.toml")]
    pub theta: Option<PathBuf>,
    /// Override any profile key, e.g. --set controller.estimator.beta=0.1 (repeatable).
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    pub sets: Vec<String>,
    /// Headless: no terminal UI, progress on stderr, the e_a / e_m table at the end.
    #[arg(long)]
    pub batch: bool,
    /// Write the run's summary as JSON to this file.
    #[arg(long, value_name = "FILE.json")]
    pub summary: Option<PathBuf>,
    /// Exit with code 3 when this holds at the end, e.g. 'e_a>0.05' or 'max(e_m)>0.1'
    /// (repeatable); e_a and e_m thresholds are fractions or percentages ('e_a>5%' is 'e_a>0.05').
    #[arg(long = "fail-if", value_name = "EXPR")]
    pub fail_if: Vec<FailIf>,
    /// TUI frame rate limit, frames per second (0.1 to 240).
    #[arg(long, default_value_t = 30.0, value_name = "FPS", value_parser = parse_fps, allow_hyphen_values = true)]
    pub fps: f64,
    /// TUI: draw charts with dots instead of Braille (for fonts without Braille).
    #[arg(long)]
    pub no_braille: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ControllerArg {
    Adaptive,
    Pid,
    FixedMf,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PlantArg {
    Sim,
    Serial,
}

impl RunArgs {
    pub fn overrides(&self, batch: bool) -> Overrides {
        Overrides {
            controller: self.controller.map(|c| match c {
                ControllerArg::Adaptive => ControllerKind::Adaptive,
                ControllerArg::Pid => ControllerKind::Pid,
                ControllerArg::FixedMf => ControllerKind::FixedMf,
            }),
            duration_s: self.duration,
            seed: self.seed,
            speed: self
                .speed
                .clone()
                .or_else(|| batch.then(|| "max".to_string())),
            plant: self.plant.map(|p| match p {
                PlantArg::Sim => PlantKind::Sim,
                PlantArg::Serial => PlantKind::Serial,
            }),
            port: self.port.clone(),
            baud: self.baud,
            theta_file: self.theta.clone(),
            sets: self.sets.clone(),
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
    if let Err(msg) = check_outputs(&args) {
        eprintln!("ppybench: error: {msg}");
        return Ok(ExitCode::from(crate::outcome::exit::BAD_ARGS));
    }
    let batch = args.batch || !std::io::stdout().is_terminal();
    let profile = resolve_profile(&args.profile, &args.overrides(batch))?;
    if args.theta.is_some() && profile.controller.kind != ControllerKind::FixedMf {
        eprintln!(
            "ppybench: error: --theta applies to --controller fixed-mf only (this run's controller \
             is {}): drop --theta, or add --controller fixed-mf",
            profile.controller.kind.as_str()
        );
        return Ok(ExitCode::from(crate::outcome::exit::BAD_ARGS));
    }
    if batch {
        super::batch::run(&args, &profile)
    } else {
        let stop = StopFlag::default();
        install_signal_handlers(&stop)?;
        let summary = crate::tui::run(
            &profile,
            &args.log_choice(),
            !args.no_braille,
            args.fps,
            &stop,
        )?;
        super::batch::finish(&args, &summary, &stop)
    }
}

/// The files this run would write, against the files it reads (see [`super::outputs`]).
fn check_outputs(args: &RunArgs) -> std::result::Result<(), String> {
    use super::outputs::{check, Kind, Output};
    let profile = std::path::Path::new(&args.profile);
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
fn parse_speed(text: &str) -> std::result::Result<String, String> {
    text.parse::<crate::experiment::pacer::Speed>()
        .map(|_| text.to_string())
        .map_err(|e| format!("{e:#}"))
}
