//! `ppybench profile show|check`: the resolved profile with every key's unit, default and
//! range, and a profile checked without running it.

use std::path::Path;
use std::process::ExitCode;

use anyhow::Result;

use crate::control::identify::read_theta_file;
use crate::experiment::Profile;
use crate::outcome::as_bad_input;

/// `ppybench profile`: print a resolved profile, or check one.
#[derive(Debug, clap::Args)]
pub struct ProfileArgs {
    #[command(subcommand)]
    pub action: ProfileAction,
}

#[derive(Debug, clap::Subcommand)]
pub enum ProfileAction {
    /// Print the resolved profile as TOML: every key, with what it is, its unit, default and
    /// allowed range as comments. The output is a valid profile (`--profile FILE` reads it).
    Show {
        /// Built-in profile name or path to a TOML file.
        #[arg(default_value = "batch-one")]
        profile: String,
        /// Override any profile key, e.g. --set controller.estimator.beta=0.1 (repeatable).
        #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
        sets: Vec<String>,
    },
    /// Check a profile without running it: every key known, every value in its range, the θ
    /// file (if it names one) readable and in range. Exit 0 if good, 2 with the file, line and
    /// field if not.
    Check {
        /// Built-in profile name or path to a TOML file.
        profile: String,
        /// Check it with these overrides, as a run would apply them (repeatable).
        #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
        sets: Vec<String>,
    },
}

/// The profile with its `--set`s; a refusal is a bad input (exit 2) naming the file, line and
/// field or the `--set`.
fn resolve(profile: &str, sets: &[String]) -> Result<Profile> {
    let overrides = crate::experiment::setup::Overrides {
        sets: sets.to_vec(),
        ..Default::default()
    };
    crate::experiment::setup::resolve_profile(profile, &overrides).map_err(as_bad_input)
}

pub fn run(args: ProfileArgs) -> Result<ExitCode> {
    match args.action {
        ProfileAction::Show { profile, sets } => {
            let resolved = resolve(&profile, &sets)?;
            let with = if sets.is_empty() {
                String::new()
            } else {
                format!(" with --set {}", sets.join(" --set "))
            };
            crate::outln!(
                "# The profile '{profile}'{with}, resolved: every key, each with what it is, its unit,\n\
                 # default (what a file that leaves the key out gets) and allowed range. This text is a\n\
                 # valid profile: save it and run it with --profile FILE. Keys: docs/profiles.md.\n"
            )?;
            crate::out!("{}", resolved.annotated_toml())?;
            Ok(ExitCode::SUCCESS)
        }
        ProfileAction::Check { profile, sets } => {
            let resolved = resolve(&profile, &sets)?;
            let theta = &resolved.controller.fixed_mf.theta_file;
            if !theta.is_empty() {
                read_theta_file(Path::new(theta)).map_err(|e| {
                    as_bad_input(e.context(format!("{profile}: controller.fixed_mf.theta_file")))
                })?;
            }
            crate::outln!(
                "{profile}: ok (profile '{}', controller {}, plant {}, {} s)",
                resolved.name,
                resolved.controller.kind.as_str(),
                match resolved.plant.kind {
                    crate::plant::PlantKind::Sim => "sim",
                    crate::plant::PlantKind::Serial => "serial",
                },
                crate::config::short(resolved.experiment.duration_s)
            )?;
            Ok(ExitCode::SUCCESS)
        }
    }
}
