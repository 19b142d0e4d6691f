//! `ppybench identify`: excite the plant open loop, fit θ of model (24), write a θ file for
//! the fixed model-following controller.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Result;

use crate::commands::ProfileArgs;
use crate::control::identify::theta_file_text;
use crate::experiment::profile::Override;
use crate::experiment::setup::{self, Overrides};
use crate::model::SecondOrder;
use crate::units::parse_duration;

/// `ppybench identify`: fit θ = (a1, a2, b1, b2) of model (24) to the plant.
///
/// The plant is driven open loop, through the voltage guard, with `controller.identify.input`
/// (default four sines from 0.05 to 2 Hz, within ±0.7 V: it excites both poles and the zero of
/// (24) without approaching the warning level), and θ is fitted by least squares on the same
/// filtered regressors the adaptive controller uses.
#[derive(Debug, clap::Args)]
#[command(mut_arg("profile", |a| a.help("Built-in profile name or path to a TOML file; typical is Table I's trilayer, the settings of the runs' default batch-one but for its name").default_value("typical")))]
#[command(mut_arg("sets", |a| a.help("Override any profile key, e.g. --set actuator.d_m2_per_s=1e-10 (repeatable)")))]
pub struct IdentifyArgs {
    #[command(flatten)]
    pub profile: ProfileArgs,
    /// Length of the excitation (default: the profile's controller.identify.duration_s).
    #[arg(long, short, value_name = "DUR", value_parser = parse_duration)]
    pub duration: Option<f64>,
    /// Exciting voltage, a signal SPEC in V (default: the profile's controller.identify.input).
    #[arg(long, value_name = "SPEC")]
    pub input: Option<String>,
    /// Seed of the simulated plant's noise.
    #[arg(long, value_name = "N")]
    pub seed: Option<u64>,
    /// Where to write the θ file (written whole: under a temporary name, renamed when
    /// complete).
    #[arg(long, value_name = "FILE.toml")]
    pub out: PathBuf,
    /// Also log the excitation run to this CSV file.
    #[arg(long, value_name = "FILE.csv")]
    pub log: Option<PathBuf>,
    /// Replace an existing --log file and an existing θ file at --out: a regular file only
    /// (never a directory, FIFO, device or symbolic link, which are refused), never the
    /// profile, and never a file other than a θ file as --out.
    #[arg(long)]
    pub force: bool,
    /// Serial DAQ port instead of the simulated trilayer.
    #[arg(long, value_name = "PATH")]
    pub port: Option<String>,
}

/// Two poles as numbers: `-0.3812, -4.6663` when real, `-0.5000 ± 1.2000j` when a complex
/// pair (the unit follows).
fn poles_text(poles: &[nalgebra::Complex<f64>; 2]) -> String {
    let [p, q] = poles;
    if p.im.abs() <= 1e-12 * p.re.abs().max(1e-300) && q.im.abs() <= 1e-12 * q.re.abs().max(1e-300)
    {
        format!("{:.4}, {:.4}", p.re, q.re)
    } else {
        format!("{:.4} ± {:.4}j", p.re, p.im.abs())
    }
}

/// The files `identify` writes, against the profile it reads: an existing log, and an existing
/// `--out` that is a θ file, only with `--force` (like a log, a θ file is a record: fixed-mf
/// runs and their logs name it); any other file as `--out` never.
fn check_outputs(args: &IdentifyArgs) -> std::result::Result<(), String> {
    use super::outputs::{check, Kind, Output};
    let profile = Path::new(&args.profile.profile);
    let inputs: Vec<(&str, &Path)> = if profile.is_file() {
        vec![("profile", profile)]
    } else {
        vec![]
    };
    let mut outputs = vec![Output {
        option: "--out",
        path: &args.out,
        kind: Kind::Theta,
    }];
    if let Some(log) = &args.log {
        outputs.push(Output {
            option: "--log",
            path: log,
            kind: Kind::Log,
        });
    }
    check(&inputs, &outputs, args.force)
}

pub fn run(args: IdentifyArgs) -> Result<ExitCode> {
    check_outputs(&args).map_err(crate::outcome::bad_input)?;
    // The options before the --sets, so that a --set of the same key has the last word (as
    // in a run); errors name them as typed.
    let mut options = Vec::new();
    if let Some(d) = args.duration {
        options.push(Override::option(
            format!("controller.identify.duration_s={d:?}"),
            format!(
                "--duration {}",
                crate::units::format_duration(d, crate::units::DurationStyle::Typed)
            ),
        ));
    }
    if let Some(i) = &args.input {
        options.push(Override::option(
            format!("controller.identify.input={i:?}"),
            format!("--input {i}"),
        ));
    }
    let overrides = Overrides {
        seed: args.seed,
        plant: args.port.as_ref().map(|_| crate::plant::PlantKind::Serial),
        port: args.port.clone(),
        options,
        sets: args.profile.sets.clone(),
        ..Overrides::default()
    };
    let profile = setup::resolve_profile(&args.profile.profile, &overrides)?;
    let stop = crate::outcome::stop_flag();
    let id = setup::identify(&profile, &stop, args.log.as_deref())?;
    let model = SecondOrder::from_theta(id.theta);
    let [a1, a2, b1, b2] = id.theta;
    crate::outln!(
        "identified on {} ({} samples, input {} V):",
        profile.name,
        id.samples,
        profile.controller.identify.input
    )?;
    crate::outln!(
        "  a1 = {a1:.6} 1/s   a2 = {a2:.6} 1/s^2   b1 = {b1:.6} mm/(V s)   b2 = {b2:.6} mm/(V s^2)"
    )?;
    crate::outln!(
        "  fit = {:.2} %   static gain = {:.4} mm/V   poles = {} rad/s   zero = {:.4} rad/s",
        id.fit_percent,
        id.static_gain_mm_per_v,
        poles_text(&model.poles()),
        model.zero()
    )?;
    let header = format!(
        "theta of model (24) identified by ppybench {} on {} UTC\nprofile {}, plant {}, seed {}\n\
         input {} V for {} s; fit {:.2} %, static gain {:.4} mm/V",
        env!("CARGO_PKG_VERSION"),
        chrono::Utc::now().format("%Y-%m-%dT%H:%M:%SZ"),
        profile.name,
        match profile.plant.kind {
            crate::plant::PlantKind::Sim => "simulated trilayer".to_string(),
            crate::plant::PlantKind::Serial => format!("serial {}", profile.plant.port),
        },
        profile.experiment.seed,
        profile.controller.identify.input,
        profile.controller.identify.duration_s,
        id.fit_percent,
        id.static_gain_mm_per_v
    );
    let text = theta_file_text(&id, &header);
    crate::output::write_whole("--out", &args.out, true, text.as_bytes())?;
    crate::outln!("wrote {}", args.out.display())?;
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::poles_text;
    use nalgebra::Complex;

    #[test]
    fn poles_are_numbers() {
        let real = [Complex::new(-0.38123, 0.0), Complex::new(-4.6663, 0.0)];
        assert_eq!(poles_text(&real), "-0.3812, -4.6663");
        let pair = [Complex::new(-0.5, 1.2), Complex::new(-0.5, -1.2)];
        assert_eq!(poles_text(&pair), "-0.5000 ± 1.2000j");
    }
}
