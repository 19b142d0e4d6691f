//! The `ppybench` command line: parse, load the profile, pick the front end. Nothing else.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::{Parser, Subcommand};

use ppybench::commands;
use ppybench::experiment::Profile;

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
    Model {
        /// Built-in profile name or path to a TOML file.
        #[arg(long, default_value = "typical")]
        profile: String,
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
        /// Write Bode data of (16), (18), (24) from 1 mHz to 1 kHz (Fig. 6) to this CSV.
        #[arg(long, value_name = "FILE.csv")]
        bode: Option<PathBuf>,
        /// Write the Fig. 5 separation ratio for D from 1e-14 to 1e-9 m^2/s to this CSV.
        #[arg(long, value_name = "FILE.csv")]
        ratio: Option<PathBuf>,
    },
}

fn run(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Some(Command::Model {
            profile,
            json,
            bode,
            ratio,
        }) => {
            let profile = Profile::load(&profile)?;
            commands::model::run(commands::model::ModelArgs {
                profile: &profile,
                json,
                bode: bode.as_deref(),
                ratio: ratio.as_deref(),
            })?;
            Ok(ExitCode::SUCCESS)
        }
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
