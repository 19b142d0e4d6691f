//! The subcommands' edges: each turns parsed arguments into calls on the pure core and
//! prints or writes the result.

pub mod attach;
pub mod compare;
pub mod conform;
pub mod emulate;
pub mod export;
pub mod identify;
pub mod ls;
pub mod model;
pub mod openloop;
pub mod outputs;
pub mod ports;
pub mod profile;
pub mod replay;
pub mod report;
pub mod rerun;
pub mod run;
pub mod stop;
pub mod sweep;

/// The profile a subcommand works on and the keys it overrides: `--profile` and `--set`,
/// declared once and flattened into each subcommand that takes a profile; a subcommand sets
/// its own default, short flag and help text with `mut_arg` (`profile`, `sets`).
#[derive(Debug, Clone, clap::Args)]
pub struct ProfileArgs {
    /// Built-in profile (batch-one, batch-two, non-pe, typical) or a path to a TOML file.
    #[arg(long, short, default_value = "batch-one")]
    pub profile: String,
    /// Override any profile key, e.g. --set controller.estimator.beta=0.1 (repeatable).
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    pub sets: Vec<String>,
}
