//! `ppybench compare`: the paper's Section V on the simulated trilayer — identify the plant,
//! then run the adaptive, PID and fixed model-following controllers on identical actuators
//! (same profile, seed and drying) in parallel, and print the paper-style table.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{anyhow, Context, Result};
use serde_json::json;

use crate::commands::ProfileArgs;
use crate::control::identify::{theta_file_text, Identified};
use crate::control::ControllerKind;
use crate::experiment::log::Backpressure;
use crate::experiment::profile::Override;
use crate::experiment::runner::{NoObserver, StopFlag};
use crate::experiment::setup::{self, LogChoice, Overrides};
use crate::experiment::summary::Summary;
use crate::experiment::Profile;
use crate::outcome::bad_input;
use crate::units::parse_duration;

#[derive(Debug, clap::Args)]
#[command(mut_arg("profile", |a| a.help("Built-in profile (batch-one, batch-two, non-pe, typical) or a path to a TOML file")))]
#[command(mut_arg("sets", |a| a.help("Override any profile key for all three runs (repeatable). Not controller.fixed_mf.theta_file: compare identifies θ itself (an error, exit 2)")))]
pub struct CompareArgs {
    #[command(flatten)]
    pub profile: ProfileArgs,
    /// Run length: 100s, 30m, 4h (default: the profile's).
    #[arg(long, short, value_name = "DUR", value_parser = parse_duration, allow_hyphen_values = true)]
    pub duration: Option<f64>,
    /// Seed of the simulated plant (the same for all three runs).
    #[arg(long, value_name = "N")]
    pub seed: Option<u64>,
    /// Directory for the logs, the θ file and compare.json.
    #[arg(long, value_name = "DIR", default_value = "out/compare")]
    pub out: PathBuf,
    /// Replace the files of an earlier compare in --out (its three logs, theta.toml,
    /// compare.json): regular files only (never a directory, FIFO, device or symbolic link,
    /// which are refused).
    #[arg(long)]
    pub force: bool,
}

/// The controllers compared: every one the core knows.
pub const CONTROLLERS: [ControllerKind; ControllerKind::ALL.len()] = ControllerKind::ALL;

/// The key of a θ file, which compare sets itself (to the θ it identifies).
const THETA_FILE_KEY: &str = "controller.fixed_mf.theta_file";

pub fn run(args: CompareArgs) -> Result<ExitCode> {
    let base = base_profile(&args)?;
    // Every file it will write, checked before the identification and the runs.
    crate::output::check_dir("--out", &args.out)?;
    let logs = log_paths(&args.out, &base);
    let theta_path = args.out.join("theta.toml");
    let json_path = args.out.join("compare.json");
    check_outputs(&args, &logs, &theta_path, &json_path).map_err(bad_input)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    // Identification and the three runs poll it: a signal stops them all (0 V, footers).
    let stop = crate::outcome::stop_flag();
    let id = identify_theta(&base, &stop, &theta_path)?;
    let summaries = run_all(&base, &theta_path, &logs, &stop)?;
    crate::out!("{}", table(&base.name, &summaries))?;
    write_json(&base.name, &id, &theta_path, &summaries, &json_path)?;
    crate::outln!("wrote {} and the three logs", json_path.display())?;
    // A run stopped early (e.g. a voltage budget) fails the comparison; the table and JSON
    // say which.
    let all_done = summaries.iter().all(|s| s.completed());
    Ok(ExitCode::from(crate::outcome::exit_code(
        stop.requested(),
        all_done,
        false,
    )))
}

/// The profile all three runs share: `--profile` with `--set`, `--duration` and `--seed`, as
/// fast as it goes. A θ file set by `--set` is refused, one set by the profile ignored (said).
fn base_profile(args: &CompareArgs) -> Result<Profile> {
    let theta_set = args
        .profile
        .sets
        .iter()
        .find(|s| crate::experiment::profile::set_key(s) == THETA_FILE_KEY);
    if let Some(set) = theta_set {
        return Err(bad_input(format!(
            "--set '{set}': compare identifies θ itself before its runs and would ignore \
             {THETA_FILE_KEY}; for a run with a θ file use \
             `ppybench --controller fixed-mf --theta FILE`"
        )));
    }
    let base = setup::resolve_profile(
        &args.profile.profile,
        &Overrides {
            duration_s: args.duration,
            seed: args.seed,
            // compare's own pace, not typed: a --set experiment.speed is taken over it.
            options: vec![Override::implied(r#"experiment.speed="max""#.into())],
            sets: args.profile.sets.clone(),
            ..Overrides::default()
        },
    )?;
    if !base.controller.fixed_mf.theta_file.is_empty() {
        crate::errln!(
            "ppybench: warning: profile {} sets {THETA_FILE_KEY} = {:?}; compare identifies θ \
             itself and does not read it",
            args.profile.profile,
            base.controller.fixed_mf.theta_file
        );
    }
    Ok(base)
}

/// The log of each controller in `out`: `PROFILE_CONTROLLER.csv.zst` (or `.csv`).
fn log_paths(out: &Path, base: &Profile) -> Vec<PathBuf> {
    CONTROLLERS
        .iter()
        .map(|kind| {
            out.join(format!(
                "{}_{}.{}",
                base.name,
                kind.as_str(),
                // Its 4-h logs: compressed unless the profile says "none" (3.8 GB plain, a quarter of it).
                base.logging.extension(true)
            ))
        })
        .collect()
}

/// Identify the plant once, shortly before the runs, as the paper did for its fixed
/// controller, and write θ to `theta_path` for the fixed-mf run.
fn identify_theta(base: &Profile, stop: &StopFlag, theta_path: &Path) -> Result<Identified> {
    crate::errln!(
        "identifying the plant ({} s of {} V)…",
        base.controller.identify.duration_s,
        base.controller.identify.input
    );
    let id = setup::identify(base, stop, None)?;
    let theta = theta_file_text(
        &id,
        &format!(
            "identified by `ppybench compare` on {} UTC before the runs; profile {}, seed {}",
            chrono::Utc::now().format("%Y-%m-%dT%H:%M:%SZ"),
            base.name,
            base.experiment.seed
        ),
    );
    crate::output::write_whole("--out", theta_path, true, theta.as_bytes())?;
    crate::errln!(
        "identified θ = {:?} (fit {:.2} %, static gain {:.4} mm/V)",
        id.theta,
        id.fit_percent,
        id.static_gain_mm_per_v
    );
    Ok(id)
}

/// Every controller on `base` at once, each on a thread of its own and into its log.
fn run_all(
    base: &Profile,
    theta_path: &Path,
    logs: &[PathBuf],
    stop: &StopFlag,
) -> Result<Vec<Summary>> {
    let mut profiles = Vec::new();
    for kind in CONTROLLERS {
        let mut p = base.clone();
        p.controller.kind = kind;
        p.controller.fixed_mf.theta_file = theta_path.display().to_string();
        profiles.push(p);
    }
    std::thread::scope(|scope| {
        let handles: Vec<_> = profiles
            .iter()
            .zip(logs)
            .map(|(p, log)| {
                let log = log.clone();
                let stop = stop.clone();
                scope.spawn(move || -> Result<Summary> {
                    let runner =
                        setup::prepare(p, &LogChoice::File(log), Backpressure::Block, &stop)?;
                    setup::run(p, runner, &stop, &mut NoObserver)
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().map_err(|_| anyhow!("a run panicked"))?)
            .collect::<Result<Vec<_>>>()
    })
}

/// `compare.json`: the profile, the identified θ and each controller's summary.
fn write_json(
    profile: &str,
    id: &Identified,
    theta_path: &Path,
    summaries: &[Summary],
    json_path: &Path,
) -> Result<()> {
    let mut controllers = serde_json::Map::new();
    for s in summaries {
        controllers.insert(s.controller.clone(), serde_json::to_value(s)?);
    }
    let doc = json!({
        "profile": profile,
        "identified": {
            "theta": id.theta,
            "fit_percent": id.fit_percent,
            "static_gain_mm_per_v": id.static_gain_mm_per_v,
            "file": theta_path.display().to_string(),
        },
        "controllers": controllers,
    });
    let text = serde_json::to_string_pretty(&doc)? + "\n";
    crate::output::write_whole("--out", json_path, true, text.as_bytes())
}

/// The files of a comparison in `--out`, against the profile it reads: the logs and the θ file
/// replaced only with `--force`, compare.json only over a JSON file.
fn check_outputs(
    args: &CompareArgs,
    logs: &[PathBuf],
    theta: &std::path::Path,
    json: &std::path::Path,
) -> std::result::Result<(), String> {
    use super::outputs::{check, Kind, Output};
    let profile = std::path::Path::new(&args.profile.profile);
    let inputs: Vec<(&str, &std::path::Path)> = if profile.is_file() {
        vec![("profile", profile)]
    } else {
        vec![]
    };
    let mut outputs: Vec<Output> = logs
        .iter()
        .map(|log| Output {
            option: "--out",
            path: log,
            kind: Kind::Log,
        })
        .collect();
    outputs.push(Output {
        option: "--out",
        path: theta,
        kind: Kind::Theta,
    });
    outputs.push(Output {
        option: "--out",
        path: json,
        kind: Kind::Json,
    });
    check(&inputs, &outputs, args.force)
}

/// The paper-style side-by-side table: e_a and e_m per checkpoint for each controller,
/// max |V| per checkpoint, time saturated.
pub fn table(profile: &str, runs: &[Summary]) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "\n{profile}: e_a / e_m [%] and max |V| [V] per checkpoint"
    );
    let _ = write!(out, "{:>13}", "t0 [h]");
    for s in runs {
        let _ = write!(out, " | {:^26}", s.controller);
    }
    let _ = writeln!(out);
    let _ = write!(out, "{:>13}", "");
    for _ in runs {
        let _ = write!(out, " | {:>8} {:>8} {:>8}", "e_a", "e_m", "max|V|");
    }
    let _ = writeln!(out);
    let rows = runs.iter().map(|s| s.checkpoints.len()).max().unwrap_or(0);
    for i in 0..rows {
        let t = runs
            .iter()
            .find_map(|s| s.checkpoints.get(i).map(|c| c.t0_label()))
            .unwrap_or_default();
        let _ = write!(out, "{t:>13}");
        for s in runs {
            match s.checkpoints.get(i) {
                Some(c) => {
                    let _ = write!(
                        out,
                        " | {:>8.2} {:>8.2} {:>8.3}",
                        100.0 * c.e_a,
                        100.0 * c.e_m,
                        c.v_max
                    );
                }
                None => {
                    let _ = write!(out, " | {:>26}", "(stopped)");
                }
            }
        }
        let _ = writeln!(out);
    }
    for s in runs {
        let _ = writeln!(
            out,
            "{:>9}: saturated {} samples ({:.2} s), above warning {:.2} s (longest {:.2} s), max |V| {:.3} V, stop: {}",
            s.controller,
            s.saturated_samples,
            s.saturated_samples as f64 * s.duration_s / s.samples.max(1) as f64,
            s.above_warn_s,
            s.longest_above_warn_s,
            s.v_max,
            s.stop_reason
        );
    }
    out
}
