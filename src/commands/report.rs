//! `ppybench report`: publication-style figures from experiment logs.

use std::path::PathBuf;

use anyhow::{Context, Result};

use crate::outcome::{as_bad_input, bad_input};

/// `ppybench report FILE.csv… --out DIR`: SVG and PNG figures of the paper from logs.
///
/// Per log: tracking and error over the first and the last 20 s (Fig. 9, 10, 12) and, for the
/// adaptive controller, the estimate's poles and zero over time (Fig. 15). Across logs: e_a and
/// e_m at every checkpoint (Fig. 11, 13) and the voltage magnitude over time (Fig. 14).
///
/// Given a sweep.json (from `ppybench sweep`), the spread over its points instead: e_a and e_m
/// (`sweep_errors`) and max |V| (`sweep_voltage`) at every checkpoint, the median line with a
/// p10–p90 band per controller.
#[derive(Debug, clap::Args)]
pub struct ReportArgs {
    /// Logs written by ppybench (any plant and controller), or sweep.json files of
    /// `ppybench sweep` (files ending in .json; not mixed with logs).
    #[arg(required = true, value_name = "FILE.csv|sweep.json")]
    pub logs: Vec<PathBuf>,
    /// Directory for the figures (created if needed).
    #[arg(long, value_name = "DIR", default_value = "out/report")]
    pub out: PathBuf,
}

pub fn run(args: ReportArgs) -> Result<()> {
    let is_json = |p: &PathBuf| {
        p.extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("json"))
    };
    // The inputs first, so that a file that is no log or sweep.json is a bad input (exit 2)
    // and not a failure halfway through the figures; and --out, a directory.
    crate::output::check_dir("--out", &args.out)?;
    for path in &args.logs {
        if is_json(path) {
            check_sweep_json(path).map_err(as_bad_input)?;
        } else {
            crate::experiment::replay::open_log(path, false).map_err(as_bad_input)?;
        }
    }
    // Each input's figures are named by its file's stem: two of one stem would draw over each
    // other, and the list would name the second's files twice.
    for (i, a) in args.logs.iter().enumerate() {
        if let Some(b) = args.logs[..i]
            .iter()
            .find(|b| crate::report::stem(b) == crate::report::stem(a))
        {
            return Err(bad_input(format!(
                "{} and {} would both draw {}_*.svg in --out {}: give them in two runs with \
                 their own --out, or rename one",
                b.display(),
                a.display(),
                crate::report::stem(a),
                args.out.display()
            )));
        }
    }
    let files = match args.logs.iter().filter(|p| is_json(p)).count() {
        0 => crate::report::report(&args.logs, &args.out)?,
        n if n == args.logs.len() => {
            let mut files = Vec::new();
            for path in &args.logs {
                files.extend(crate::report::sweep_report(path, &args.out)?);
            }
            files
        }
        _ => {
            return Err(bad_input(
                "report takes either logs (.csv) or sweep.json files, not both at once",
            ))
        }
    };
    for f in &files {
        crate::outln!("{}", f.display())?;
    }
    Ok(())
}

/// A sweep.json that reads and is JSON with the sweep's `aggregates` (what the figures use).
fn check_sweep_json(path: &std::path::Path) -> Result<()> {
    let text = ppybench_core::config::read_text(path)
        .with_context(|| format!("reading {}", path.display()))?;
    let doc: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{} is not JSON", path.display()))?;
    if doc.get("aggregates").is_none() {
        anyhow::bail!(
            "{} is not a sweep.json (written by `ppybench sweep`): it has no \"aggregates\"",
            path.display()
        );
    }
    Ok(())
}
