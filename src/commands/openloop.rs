//! `ppybench openloop`: drive the simulated trilayer with a voltage signal, open loop, as fast
//! as it goes.
//!
//! The run is the runner's, like every other: the excitation controller plays the signal
//! through the guard (set to the plant's own input range), and `--csv` is the experiment log
//! (same header, columns and footer, so `replay` and `report` read it too).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, Result};

use super::outputs::{check, Kind, Output};
use crate::commands::ProfileArgs;
use crate::control::excitation::Excitation;
use crate::control::BuiltController;
use crate::experiment::log::Backpressure;
use crate::experiment::pacer::{Pacer, Speed};
use crate::experiment::profile::Profile;
use crate::experiment::runner::{NoObserver, RecordSink, Runner};
use crate::experiment::setup;
use crate::outcome::{self, bad_input, exit_code};
use crate::plant::{BuiltPlant, Plant, PlantKind};
use crate::signal::{Signal, SIGNAL_FORMS};
use crate::units::{format_duration, parse_duration, DurationStyle};

/// `ppybench openloop`: drive the simulated trilayer with a voltage signal (no controller).
#[derive(Debug, clap::Args)]
#[command(mut_arg("profile", |a| a.help("Built-in profile name or path to a TOML file (the actuator, sample rate, plant; the reference, speed and guard are openloop's own)").short(None)))]
#[command(mut_arg("sets", |a| a.help("Override any profile key, e.g. --set actuator.d_m2_per_s=1e-10 (repeatable); applied before openloop sets its duration, seed, zero reference and guard at the plant's range")))]
pub struct OpenloopArgs {
    #[command(flatten)]
    pub profile: ProfileArgs,
    /// The voltage, V: step:AMP, sine:AMP@FREQ_HZ, or a sum joined by '+'
    /// (e.g. sine:0.3@0.5+sine:0.2@0.1).
    #[arg(long, value_name = "SPEC", value_parser = parse_signal)]
    pub input: Signal,
    /// How long to run, in plant time: 500ms, 100s, 30m, 4h.
    #[arg(long, value_name = "DUR", value_parser = parse_duration_arg, allow_hyphen_values = true)]
    pub duration: f64,
    /// Log every sample to this CSV file ('-' for standard output), in the experiment log's
    /// format (`# ` header with the resolved profile, one row per sample, `# ` footer).
    #[arg(long, value_name = "FILE")]
    pub csv: Option<PathBuf>,
    /// Replace an existing --csv file: a regular file only (never a directory, FIFO, device
    /// or symbolic link, which are refused).
    #[arg(long)]
    pub force: bool,
    /// Switch off drying, noise, quantisation, hysteresis and damage.
    #[arg(long)]
    pub ideal: bool,
    /// Seed of the sensor noise (default: the profile's experiment.seed).
    #[arg(long)]
    pub seed: Option<u64>,
}

fn parse_signal(text: &str) -> Result<Signal, String> {
    let signal: Signal = text.parse().map_err(|e: anyhow::Error| e.to_string())?;
    if signal.terms.is_empty() {
        return Err(format!("empty signal; accepted forms: {SIGNAL_FORMS}"));
    }
    // As identify's input: 1e308 Hz once ran as NaN, which the guard held at 0 V while the
    // report counted every sample "held at the plant's range" (an audit).
    signal.check_range(10.0, "V", 1000.0)?;
    Ok(signal)
}

fn parse_duration_arg(text: &str) -> Result<f64, String> {
    parse_duration(text).map_err(|e| e.to_string())
}

/// The profile of an open-loop run: `args`' duration and seed, no reference, and the guard at
/// the plant's own input range (open loop drives the voltages asked for, as far as the plant
/// takes them; the warning level still counts).
fn openloop_profile(args: &OpenloopArgs) -> Result<Profile> {
    let overrides = setup::Overrides {
        sets: args.profile.sets.clone(),
        ..setup::Overrides::default()
    };
    let mut profile = setup::resolve_profile(&args.profile.profile, &overrides)?;
    if profile.plant.kind != PlantKind::Sim {
        return Err(bad_input(format!(
            "profile '{}' has plant.kind = \"serial\": openloop drives the built-in simulated \
             trilayer only (set plant.kind = \"sim\")",
            profile.name
        )));
    }
    let fs = profile.plant.sample_rate_hz;
    if (args.duration * fs).round() < 1.0 {
        return Err(bad_input(format!(
            "--duration {}: shorter than one sample at {fs} Hz",
            format_duration(args.duration, DurationStyle::Typed)
        )));
    }
    if args.input.max_freq_hz() >= fs / 2.0 {
        return Err(bad_input(format!(
            "--input: a frequency of {} Hz is not below half the sample rate ({} Hz at \
             plant.sample_rate_hz = {})",
            crate::config::short(args.input.max_freq_hz()),
            crate::config::short(fs / 2.0),
            crate::config::short(fs)
        )));
    }
    let x = &mut profile.experiment;
    x.duration_s = args.duration;
    x.seed = args.seed.unwrap_or(x.seed);
    x.reference = "step:0".into();
    x.speed = "max".into();
    profile.guard.v_limit = profile.sim.input_limit_v;
    profile.guard.v_warn = profile.guard.v_warn.min(profile.guard.v_limit);
    profile.guard.above_warn_budget_s = 0.0;
    profile
        .validate(&args.profile.profile)
        .map_err(outcome::as_bad_input)?;
    Ok(profile)
}

/// `--csv FILE` checked before anything runs: a log's target, never the profile read.
fn check_csv(args: &OpenloopArgs, csv: &Path) -> Result<()> {
    let profile_file = Path::new(&args.profile.profile);
    let inputs: Vec<(&str, &Path)> = if profile_file.is_file() {
        vec![("profile", profile_file)]
    } else {
        vec![]
    };
    let out = Output {
        option: "--csv",
        path: csv,
        kind: Kind::Log,
    };
    check(&inputs, &[out], args.force).map_err(bad_input)
}

/// The log of `--csv`: none, stdout (`-`) or a file.
fn csv_log(
    csv: Option<&Path>,
    to_stdout: bool,
    profile: &Profile,
    plant: &BuiltPlant,
    controller: &BuiltController,
) -> Result<Option<Box<dyn RecordSink>>> {
    Ok(match csv {
        None => None,
        // The descriptor this process was given, not a path opened again (which would
        // truncate a redirected file, or wait on a FIFO).
        Some(_) if to_stdout => Some(setup::open_log_stdout(
            profile,
            plant.as_dyn(),
            controller.as_dyn(),
            Backpressure::Block,
        )?),
        Some(path) => Some(setup::open_log(
            profile,
            path,
            plant.as_dyn(),
            controller.as_dyn(),
            None,
            Backpressure::Block,
        )?),
    })
}

/// An open-loop run of the simulated trilayer and its report. Half of it is the report's one
/// `format!`, a line a figure, which reads best whole.
pub fn run(args: OpenloopArgs) -> Result<ExitCode> {
    let to_stdout = args.csv.as_deref().is_some_and(|p| p.as_os_str() == "-");
    if let (Some(csv), false) = (&args.csv, to_stdout) {
        check_csv(&args, csv)?;
    }
    let profile = openloop_profile(&args)?;
    // Its report is the trilayer's (D, R, C_m, the network): model (24) has none of them.
    if !profile.sim.model.is_trilayer() {
        return Err(outcome::bad_input(format!(
            "openloop reports the simulated trilayer (D, R, C_m, its network): sim.model = \
             \"{}\" has none of them; that model runs in `ppybench --batch` and `ppybench \
             emulate`",
            profile.sim.model.as_str()
        )));
    }
    let seed = profile.experiment.seed;
    let plant = setup::sim_plant(&profile, seed, args.ideal)?;
    let start_branches = plant.branches();
    let h = 1.0 / plant.sample_rate_hz();
    let plant = BuiltPlant::Sim(Box::new(plant));
    let controller = BuiltController::Excitation(Box::new(Excitation::new(&args.input, h)));
    let log = csv_log(
        args.csv.as_deref(),
        to_stdout,
        &profile,
        &plant,
        &controller,
    )?;
    let reference: Signal = profile.experiment.reference.parse()?;
    // Its report shows no e_a / e_m (against a zero reference): without --csv, none are counted.
    let mut runner = Runner::new(&profile, plant, controller, &reference, log, seed)
        .without_metrics()
        .with_output_range();
    let stop = outcome::stop_flag();
    let summary = runner.run(&mut Pacer::new(Speed::Max, h), &stop, &mut NoObserver)?;
    let Some(seen) = runner.tally().output_range else {
        bail!("openloop's run counted no output range");
    };
    let BuiltPlant::Sim(plant) = runner.plant() else {
        bail!("openloop lost its simulated trilayer");
    };

    let a = plant.actuator_now();
    let start = plant.actuator_start();
    let text = format!(
        "openloop: {} samples ({} at {} Hz), input {} V{}\n\
         \x20 plant   D = {:.3e} m^2/s (start {:.3e}), R = {:.3} ohm, C_m = {:.4e} m/C, damage {:.4}\n\
         \x20 network {} branches (start {}), rebuilt {} times\n\
         \x20 y       {:.4} .. {:.4} mm; {} samples held at the plant's range (±{} V)\n\
         \x20 wall    {:.3} s ({:.2} M samples/s){}{}\n",
        summary.samples,
        format_duration(summary.duration_s, DurationStyle::Typed),
        1.0 / h,
        args.input,
        if args.ideal { ", ideal plant" } else { "" },
        a.d,
        start.d,
        a.r,
        a.cm,
        plant.damage(),
        plant.branches(),
        start_branches,
        plant.rediscretisations(),
        seen.y_min,
        seen.y_max,
        seen.clamped,
        profile.guard.v_limit,
        summary.wall_s,
        summary.samples as f64 / summary.wall_s.max(1e-9) / 1e6,
        match (&summary.log, to_stdout) {
            (Some(p), false) => format!("\n  csv     {p}"),
            _ => String::new(),
        },
        if summary.completed() {
            String::new()
        } else {
            format!("\n  stopped {}", summary.stop_reason)
        }
    );
    if to_stdout {
        crate::outcome::write_err(format_args!("{text}"));
    } else {
        crate::out!("{text}")?;
    }
    let stopped = stop.requested();
    Ok(ExitCode::from(exit_code(
        stopped,
        summary.completed(),
        false,
    )))
}
