//! `ppybench rerun LOG.csv`: run a logged simulated run again from its header alone — the
//! resolved profile (seed included) and, for fixed model-following, the θ file's text — as
//! `ppybench --batch --profile LOG.csv`. The simulated trilayer owns its clock and its noise
//! is seeded, so the new log's rows are the old one's, bit for bit.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::Parser;

use super::run::RunArgs;
use crate::outcome::{as_bad_input, bad_input, exit};
use crate::plant::PlantKind;

/// `ppybench rerun LOG.csv [RUN OPTIONS]`.
#[derive(Debug, clap::Args)]
pub struct RerunArgs {
    /// The log of the run to repeat.
    #[arg(value_name = "LOG.csv")]
    pub log: PathBuf,
    /// Options of the main command, as after `ppybench --batch --profile LOG.csv`: `--log
    /// FILE`, `--no-log`, `--summary FILE`, `--force`, `--duration`, `--set …`.
    #[arg(
        trailing_var_arg = true,
        allow_hyphen_values = true,
        value_name = "RUN OPTIONS"
    )]
    pub options: Vec<String>,
}

/// The main command's arguments, parsed from words.
#[derive(Parser)]
#[command(
    name = "ppybench rerun LOG.csv",
    bin_name = "ppybench rerun LOG.csv",
    override_usage = "ppybench rerun LOG.csv [RUN OPTIONS]"
)]
struct Words {
    #[command(flatten)]
    run: RunArgs,
}

pub fn run(args: RerunArgs) -> Result<ExitCode> {
    let log = args.log.display().to_string();
    // The header's profile for the checks below; the run loads it again from the log (with
    // the θ file's copy, written once, there).
    let reader = crate::experiment::log::LogReader::open(&args.log, false).map_err(as_bad_input)?;
    // What its header made the reader say (a log of a newer ppybench, whose rows this one may
    // not repeat to the bit; lines it ignored), as replay says it.
    for w in reader.warnings() {
        crate::errln!("ppybench: warning: {}", crate::config::printable(w));
    }
    let profile = crate::experiment::replay::log_profile(reader.header())
        .map_err(|e| bad_input(format!("{log}: the profile in its header: {e:#}")))?;
    // Its rows come from the profile's seed: a `# seed:` line that says another was edited,
    // and the run it names is not the one repeated (an audit).
    let said = reader.header().seed;
    if said != profile.experiment.seed {
        return Err(bad_input(format!(
            "{log}: its header says seed: {said} but its profile ran with experiment.seed = {}: \
             an edited or damaged header (to run another seed: `ppybench --profile {log} --seed \
             {said}`)",
            profile.experiment.seed
        )));
    }
    if profile.plant.kind != PlantKind::Sim {
        return Err(bad_input(format!(
            "{log}: a run on a serial DAQ cannot be repeated sample for sample; run its \
             settings again with `ppybench --profile {log} …`"
        )));
    }
    // An open-loop or identification log ran an excitation, which its profile does not name.
    let ran = crate::experiment::replay::log_controller(reader.header());
    if ran != profile.controller.kind.as_str() {
        return Err(bad_input(format!(
            "{log}: its controller was '{ran}', not the profile's '{}' (an open-loop or \
             identification log): repeat it with the command line in its header \
             (`# command_line:`)",
            profile.controller.kind.as_str()
        )));
    }
    // The words rerun puts before the user's: clap's "cannot be used multiple times" named
    // options the user never typed twice.
    if let Some(word) = args
        .options
        .iter()
        .find(|w| *w == "--profile" || *w == "-p" || w.starts_with("--profile="))
    {
        return Err(bad_input(format!(
            "{word}: rerun runs the log's own profile; to run another with the log's settings \
             as a start, use `ppybench --profile {log} --set …`"
        )));
    }
    // Already headless: a --batch given too changes nothing.
    let options = args.options.into_iter().filter(|w| w != "--batch");
    let words = ["ppybench", "--batch", "--profile", log.as_str()]
        .into_iter()
        .map(String::from)
        .chain(options);
    match Words::try_parse_from(super::join_duration_units(words)) {
        Ok(w) => super::run::run(w.run),
        // clap's own message (usage, the option at fault) and its code, 2.
        Err(e) => {
            let _ = e.print();
            Ok(ExitCode::from(exit::BAD_ARGS))
        }
    }
}
