//! `ppybench model`: the paper's reduced models from a profile's physical parameters.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Result;

use crate::commands::ProfileArgs;
use crate::experiment::setup::{resolve_profile, Overrides};
use crate::model::report::{bode_rows, ratio_rows, ModelReport};
use crate::outcome::as_bad_input;

/// A CSV of `rows` under `header`, written whole (see [`crate::output::WholeFile`]): the older
/// file or the new one, never half of one.
fn write_csv<const N: usize>(
    option: &str,
    path: &Path,
    header: &str,
    rows: &[[f64; N]],
) -> Result<()> {
    let mut text = format!("{header}\n");
    for row in rows {
        let line: Vec<String> = row.iter().map(|x| format!("{x:.9e}")).collect();
        let _ = writeln!(text, "{}", line.join(","));
    }
    crate::output::write_whole(option, path, true, text.as_bytes())
}

/// `ppybench model`: the paper's reduced models (eq. 18, 24) from a profile's physical parameters.
#[derive(Debug, clap::Args)]
#[command(mut_arg("profile", |a| a.help("Built-in profile name or path to a TOML file; typical is Table I's trilayer, the settings of the runs' default batch-one but for its name").default_value("typical").short(None)))]
#[command(mut_arg("sets", |a| a.help("Override any profile key, e.g. --set actuator.d_m2_per_s=1e-10 (repeatable)")))]
pub struct ModelArgs {
    #[command(flatten)]
    pub profile: ProfileArgs,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
    /// Write Bode data of (16), (18), (24) from 1 mHz to 1 kHz (Fig. 6) to this CSV.
    #[arg(long, value_name = "FILE.csv")]
    pub bode: Option<PathBuf>,
    /// Write the Fig. 5 separation ratio for D from 1e-14 to 1e-9 m^2/s to this CSV.
    #[arg(long, value_name = "FILE.csv")]
    pub ratio: Option<PathBuf>,
    /// Draw Fig. 5 (separation ratio) and Fig. 6 (Bode plots) as SVG and PNG into this directory
    /// (figures drawn earlier are replaced, other files never).
    #[arg(long, value_name = "DIR")]
    pub plot: Option<PathBuf>,
    /// Replace an existing --bode or --ratio file: a regular file only (never a directory,
    /// FIFO, device or symbolic link, which are refused).
    #[arg(long)]
    pub force: bool,
}

/// The CSV files `model` writes, against the profile it reads.
fn check_outputs(args: &ModelArgs) -> std::result::Result<(), String> {
    use super::outputs::{check, Kind, Output};
    let profile = Path::new(&args.profile.profile);
    let inputs: Vec<(&str, &Path)> = if profile.is_file() {
        vec![("profile", profile)]
    } else {
        vec![]
    };
    for (option, path) in [("--bode", &args.bode), ("--ratio", &args.ratio)] {
        // Not a file named '-' (as openloop's --csv - is standard output, which model's
        // report has).
        if path.as_deref().is_some_and(|p| p.as_os_str() == "-") {
            return Err(format!(
                "{option} -: model writes its report to standard output; give the data a file \
                 name (./- for a file named '-')"
            ));
        }
    }
    let outputs: Vec<Output> = [("--bode", &args.bode), ("--ratio", &args.ratio)]
        .into_iter()
        .filter_map(|(option, path)| {
            path.as_deref().map(|path| Output {
                option,
                path,
                kind: Kind::Data,
            })
        })
        .collect();
    check(&inputs, &outputs, args.force)
}

pub fn run(args: ModelArgs) -> Result<()> {
    // Refused before anything is computed or drawn (exit 2, see `main`).
    check_outputs(&args).map_err(crate::outcome::bad_input)?;
    let overrides = Overrides {
        sets: args.profile.sets.clone(),
        ..Overrides::default()
    };
    let profile = resolve_profile(&args.profile.profile, &overrides).map_err(as_bad_input)?;
    let report = ModelReport::new(profile.actuator());
    if let Some(dir) = args.plot.as_deref() {
        for f in crate::report::model_figures(&profile.actuator(), dir)? {
            crate::errln!("wrote {}", f.display());
        }
    }
    if args.json {
        crate::outln!("{}", serde_json::to_string_pretty(&report.json())?)?;
    } else {
        crate::out!("{}", report.text())?;
    }
    if let Some(path) = args.bode.as_deref() {
        write_csv(
            "--bode",
            path,
            "freq_hz,mag_full_db,phase_full_deg,mag_third_db,phase_third_deg,mag_reduced_db,phase_reduced_deg",
            &bode_rows(&report, 601),
        )?;
        if !args.json {
            crate::outln!("Bode data (Fig. 6) written to {}", path.display())?;
        }
    }
    if let Some(path) = args.ratio.as_deref() {
        write_csv(
            "--ratio",
            path,
            "d_m2_per_s,ratio",
            &ratio_rows(&report.actuator, 201),
        )?;
        if !args.json {
            crate::outln!("Fig. 5 ratio data written to {}", path.display())?;
        }
    }
    Ok(())
}
