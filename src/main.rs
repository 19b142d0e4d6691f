//! The `ppybench` command line: parse, load the profile, pick the front end. Nothing else.
//! Each subcommand's arguments and work live in `ppybench::commands::<name>`.

use std::process::ExitCode;

use anyhow::Result;
use clap::{Parser, Subcommand};

use ppybench::commands;

#[derive(Parser)]
#[command(
    name = "ppybench",
    version,
    about = "Lab bench for robust adaptive control of conjugated-polymer (PPy trilayer) actuators",
    long_about = "Lab bench for the robust adaptive control of polypyrrole trilayer actuators \
(Fang, Tan, Alici, Robust Adaptive Control of Conjugated Polymer Actuators).\n\n\
Built-in profiles: typical, batch-one, batch-two, non-pe (or give a path to a .toml file)."
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// The paper's reduced models (eq. 18, 24) from a profile's physical parameters.
    Model(commands::model::ModelArgs),
    /// A protocol-v1 serial DAQ on a pseudo-terminal, the actuator behind it (until Ctrl-C).
    Emulate(commands::emulate::EmulateArgs),
    /// List the serial ports (to pick the DAQ's --port).
    Ports(commands::ports::PortsArgs),
}

fn run(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Some(Command::Model(args)) => commands::model::run(args).map(|()| ExitCode::SUCCESS),
        Some(Command::Emulate(args)) => commands::emulate::run(args).map(|()| ExitCode::SUCCESS),
        Some(Command::Ports(args)) => commands::ports::run(args).map(|()| ExitCode::SUCCESS),
        None => {
            eprintln!(
                "ppybench: the experiment front ends are not built yet; try `ppybench model`"
            );
            Ok(ExitCode::from(2))
        }
    }
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(code) => code,
        Err(err) => {
            eprintln!("ppybench: error: {err:#}");
            ExitCode::from(1)
        }
    }
}
