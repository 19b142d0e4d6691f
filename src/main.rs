//! The `ppybench` command line: parse, pick the front end. Nothing else.
//! Each subcommand's arguments and work live in `ppybench::commands::<name>`.

use std::process::ExitCode;

use anyhow::Result;
use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};

use ppybench::commands;

#[derive(Parser)]
#[command(
    name = "ppybench",
    version,
    about = "Lab bench for robust adaptive control of conjugated-polymer (PPy trilayer) actuators",
    long_about = "Lab bench for the robust adaptive control of polypyrrole trilayer actuators \
(Fang, Tan, Alici, Robust Adaptive Control of Conjugated Polymer Actuators).\n\n\
Without a subcommand, runs an experiment: in the terminal UI on a terminal, headless with \
--batch or when stdout is not a terminal. With no arguments at all it runs batch one of the \
paper on the built-in simulated trilayer in real time.\n\n\
Built-in profiles: typical, batch-one, batch-two, non-pe (or give a path to a .toml file).",
    args_conflicts_with_subcommands = true
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    run: commands::run::RunArgs,
}

#[derive(Subcommand)]
enum Command {
    /// Print a resolved profile (every key: unit, default, range), or check one without running.
    Profile(commands::profile::ProfileArgs),
    /// The paper's reduced models (eq. 18, 24) from a profile's physical parameters.
    Model(commands::model::ModelArgs),
    /// Drive the simulated trilayer open loop with a voltage signal; optionally log every sample.
    Openloop(commands::openloop::OpenloopArgs),
    /// Identify θ of model (24) from an open-loop excitation; write a θ file for fixed-mf.
    Identify(commands::identify::IdentifyArgs),
    /// Play a logged run back (TUI), or recompute its e_a / e_m table (--batch).
    Replay(commands::replay::ReplayArgs),
    /// Run a logged simulated run again from its header alone: the same rows, bit for bit.
    Rerun(commands::rerun::RerunArgs),
    /// The paper's Section V: adaptive, PID and fixed model-following side by side.
    Compare(commands::compare::CompareArgs),
    /// Robustness over seeds, controllers and profile keys: a grid of headless runs, the spread.
    #[command(long_about = commands::sweep::LONG_ABOUT)]
    Sweep(commands::sweep::SweepArgs),
    /// Publication-style SVG and PNG figures from logs, or the spread of a sweep.json.
    Report(commands::report::ReportArgs),
    /// A log as CSV (column row on line 1) or Parquet for other tools; thinned, cut to a range.
    Export(commands::export::ExportArgs),
    /// A protocol-v1 serial DAQ on a pseudo-terminal, the actuator behind it (until Ctrl-C).
    Emulate(commands::emulate::EmulateArgs),
    /// List the serial ports (to pick the DAQ's --port).
    Ports(commands::ports::PortsArgs),
    /// Check a serial DAQ against protocol v1.1 (docs/protocol.md §12): pass/fail per check.
    Conform(commands::conform::ConformArgs),
    /// Calibrate a serial DAQ with the extension CAL (docs/calibration.md): sensor zero and
    /// scale, DAC zero and span with the output's readback, the record written to the device.
    Calibrate(commands::calibrate::CalibrateArgs),
    /// This user's running experiments: id, name, profile, controller, plant, elapsed / total,
    /// started, from (terminal), log, pid.
    Ls(commands::ls::LsArgs),
    /// Open the TUI on a running experiment from any terminal (q detaches, x then y stops it).
    Attach(commands::attach::AttachArgs),
    /// Stop a running experiment safely (0 V, log footer "stopped by request"), and wait for it;
    /// on a terminal it shows the run and asks first (--yes: without asking).
    Stop(commands::stop::StopArgs),
}

fn run(cli: Cli) -> Result<ExitCode> {
    let ok = |()| ExitCode::SUCCESS;
    match cli.command {
        Some(Command::Profile(args)) => commands::profile::run(args),
        Some(Command::Model(args)) => commands::model::run(args).map(ok),
        Some(Command::Openloop(args)) => commands::openloop::run(args),
        Some(Command::Identify(args)) => commands::identify::run(args),
        Some(Command::Replay(args)) => commands::replay::run(args),
        Some(Command::Rerun(args)) => commands::rerun::run(args),
        Some(Command::Compare(args)) => commands::compare::run(args),
        Some(Command::Sweep(args)) => commands::sweep::run(args),
        Some(Command::Report(args)) => commands::report::run(args).map(ok),
        Some(Command::Export(args)) => commands::export::run(args),
        Some(Command::Emulate(args)) => commands::emulate::run(args),
        Some(Command::Ports(args)) => commands::ports::run(args).map(ok),
        Some(Command::Conform(args)) => commands::conform::run(args),
        Some(Command::Calibrate(args)) => commands::calibrate::run(args),
        Some(Command::Ls(args)) => commands::ls::run(args).map(ok),
        Some(Command::Attach(args)) => commands::attach::run(args),
        Some(Command::Stop(args)) => commands::stop::run(args),
        None => commands::run::run(cli.run),
    }
}

/// What `--help` shows under the options: the exit codes (from the one table,
/// `outcome::exit`), then examples.
fn after_help() -> String {
    ppybench::outcome::exit::help_text()
        + "\n\nExamples:\n  ppybench                                   # TUI, batch one, adaptive, real time\n  \
ppybench --batch --duration 10m --fail-if 'e_a>0.05'\n  \
ppybench --controller pid --speed 20       # TUI, PID, 20x faster\n  \
ppybench replay logs/<file>.csv            # play a log back\n  \
ppybench profile show batch-one            # every key: value, unit, default, range\n  \
ppybench ls; ppybench attach 1; ppybench stop 1   # runs of this user, from any terminal (stop asks y/N)\n  \
ppybench --batch --name nightly; ppybench stop --yes nightly   # by name, without asking (scripts)\n  \
ppybench sweep --seeds 1..16 --controllers adaptive,pid   # the spread over 32 runs"
}

fn main() -> ExitCode {
    // clap's own errors (and --help, --version) end here, before any signal rule: exit 2 (0).
    let matches = Cli::command()
        .after_help(after_help())
        .mut_subcommands(|sub| match sub.get_after_help() {
            // A subcommand with a text of its own (sweep's codes, export's examples) keeps it.
            Some(_) => sub,
            None => sub.after_help(ppybench::outcome::exit::help_text()),
        })
        .get_matches_from(commands::join_duration_units(std::env::args_os()));
    let cli = match Cli::from_arg_matches(&matches) {
        Ok(cli) => cli,
        Err(e) => e.exit(),
    };
    if let Err(e) = ppybench::outcome::install_process_rules() {
        return ppybench::outcome::finish(Err(e));
    }
    ppybench::outcome::finish(run(cli))
}
