//! `ppybench report`: publication-style figures from experiment logs.

use std::path::PathBuf;

use anyhow::Result;

/// `ppybench report FILE.csv… --out DIR`: SVG and PNG figures of the paper from logs.
///
/// Per log: tracking and error over the first and the last 20 s (Fig. 9, 10, 12) and, for the
/// adaptive controller, the estimate's poles and zero over time (Fig. 15). Across logs: e_a and
/// e_m at every checkpoint (Fig. 11, 13) and the voltage magnitude over time (Fig. 14).
#[derive(Debug, clap::Args)]
pub struct ReportArgs {
    /// Logs written by ppybench (any plant and controller).
    #[arg(required = true, value_name = "FILE.csv")]
    pub logs: Vec<PathBuf>,
    /// Directory for the figures (created if needed).
    #[arg(long, value_name = "DIR", default_value = "out/report")]
    pub out: PathBuf,
}

pub fn run(args: ReportArgs) -> Result<()> {
    let files = crate::report::report(&args.logs, &args.out)?;
    for f in &files {
        println!("{}", f.display());
    }
    Ok(())
}
