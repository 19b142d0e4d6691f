//! `ppybench sweep`: robustness over seeds, controllers and profile keys. Every point of the
//! grid is a headless `--batch`-style run on the simulated trilayer through the same code path
//! (`setup::resolve_profile`, `setup::prepare`, `setup::run` as fast as it goes); the points'
//! summaries are aggregated by `experiment::sweep` into a table, `sweep.json` and `sweep.csv`.
//! `--list` prints one self-contained `ppybench --batch` command per point instead (for GNU
//! parallel or a Slurm job array), and `--merge DIR` aggregates their summary files.
//!
//! # Nothing finished is lost
//!
//! A sweep records its grid in `DIR/points.json` before any point runs (the file `--list`
//! writes), and each point's summary in `DIR/point-NNNN.json` as soon as the point ends (the
//! file a `--list` line writes), each by temporary and rename: at any moment the directory
//! holds every finished point whole. SIGHUP does not stop a sweep (the process rules
//! of `outcome` detach it from the terminal); SIGINT, SIGTERM and SIGQUIT stop the running points at
//! their next sample (their logs get their footers), and the points done are written as an
//! incomplete `sweep.json` and `sweep.csv`. A point stopped by the signal is not a result: it
//! gets no summary file, and `--resume DIR` runs it, with every other point that has none,
//! then merges them all. `--merge` and `--resume` take a point file only if it is the
//! summary of its point (`PointsFile::check_summary`: the seed, the controller, the
//! fingerprint of the resolved profile).
//!
//! # Running points in parallel
//!
//! `std::thread::scope` with `--jobs` workers and an atomic next-point index: each worker takes
//! the next point when it is free, so long and short points balance themselves, and nothing
//! beyond std is needed (rayon would bring a global pool for a loop of a few dozen coarse
//! tasks, each seconds long, where work stealing buys nothing). A point's plant, controller
//! and log live only while it runs, so memory grows with `--jobs`, not with the grid.
//!
//! # The plant's helper threads
//!
//! A simulated trilayer computes its drying networks and its sensor noise ahead on two helper
//! threads (`plant::sim::ahead`), so one point alone on the 2-core machine uses a little more
//! than one core, and with 2 points on 2 cores the helpers take their CPU from the other
//! point's loop. Measured (release, batch-one, 4 h, adaptive, no logs; four interleaved runs
//! each while other processes used < 0.5 CPU-s): one point 1.33–1.42 s wall at ~1.57 s of
//! CPU; 32 points with `--jobs 2` 23.4–23.9 s wall at 45.3–45.6 s user + 1.0–1.4 s sys, i.e.
//! ~1.46 CPU-s per point. So a sweep takes 1.03–1.12 × (32 × one point's time ÷ 2), the excess
//! being the helpers' share. When the workers fill the cores (`--jobs` ≥ the cores), the
//! points work their helpers' values out on their own threads instead
//! (`WorkAhead::OnTheSamplingThread`): the helpers' work is the same, but their hand-off and
//! their waking on a full machine are gone. Three interleaved rounds, 32 4-h points, 2 workers
//! on the 2 cores: 31.3–32.9 s and 62.0–63.9 CPU-s inline against 33.2–36.8 s and 63.2–69.6
//! CPU-s with helpers (one point alone 1.70–2.31 s in the same rounds); the same summaries.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, OnceLock};
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context, Result};

use crate::commands::ProfileArgs;
use crate::config;
use crate::experiment::log::Backpressure;
use crate::experiment::runner::{NoObserver, StopFlag};
use crate::experiment::setup::shell_quote;
use crate::experiment::setup::{self, LogChoice, Overrides};
use crate::experiment::stop::{StopReason, StopRequest};
use crate::experiment::summary::Summary;
use crate::experiment::sweep::{
    parse_controllers, parse_seeds, Grid, PointEntry, PointResult, PointsFile, SweepDoc,
    SweepFailIf, Vary,
};
use crate::experiment::Profile;
use crate::outcome::{bad_input, exit, exit_code, write_err};
use crate::output::{check_dir, check_target, write_whole};
use crate::plant::sim::ahead::WorkAhead;
use crate::plant::PlantKind;
use crate::units::{format_duration, parse_duration, DurationStyle};
use crate::{errln, outln};

/// The long help of `ppybench sweep` (set on the subcommand in main.rs, where a doc comment
/// would otherwise take its place).
pub const LONG_ABOUT: &str =
    "Robustness over seeds, controllers and profile keys: run every point of a grid \
headless as fast as it goes (a --batch run each, in parallel on all cores), then print per \
controller the median, p90 and worst e_a, e_m and max |V| over the points at every checkpoint, \
the points that saturated or did not complete and the worst point; write sweep.json and \
sweep.csv into --out.\n\n\
The grid is the product of --seeds, --controllers and every --vary. Points are numbered from 1 \
(point-0001, ...): controller outermost, then the --vary keys in the order given, seed innermost. \
Every point's profile is checked before any runs.\n\n\
Nothing finished is lost: the grid goes into --out/points.json before any point runs, and each \
point's summary into --out/point-NNNN.json as soon as it ends. A hang-up (SIGHUP: a dropped SSH \
session) does not stop the sweep. Stopped by a signal, it writes sweep.json (\"complete\": false) \
and sweep.csv of the points done; --resume DIR runs the points that have no summary and writes \
the whole sweep.\n\n\
Past one machine: --list prints one self-contained ppybench command per point (line N is point \
N) and writes DIR/points.json; run the lines anywhere (GNU parallel, a Slurm array), then \
--merge DIR builds the same table, sweep.json and sweep.csv from DIR/point-NNNN.json.";

#[derive(Debug, Clone, clap::Args)]
#[command(
    after_help = "Exit codes: 0 done (points that stopped early or failed to run are results, \
listed in the table: use --fail-if 'any(stopped)' to fail on them); 1 the sweep itself failed \
(e.g. a file could not be written); 2 bad arguments or inputs (a profile, --set or --vary value, \
an --out or --log-dir file that exists without --force, a points.json or point summary that is \
missing or does not agree with its grid at --merge or --resume); 3 a --fail-if held; \
130 / 143 / 131 stopped by SIGINT / SIGTERM / SIGQUIT (every running point stops cleanly; \
sweep.json and sweep.csv hold the points done, marked incomplete; --resume finishes the sweep). \
SIGHUP does not stop a sweep.\n\n\
Examples:\n  \
ppybench sweep --seeds 1..16 --duration 30m\n  \
ppybench sweep --seeds 1..8 --controllers adaptive,pid,fixed-mf --out out/three\n  \
ppybench sweep --seeds 1,2,5 --vary controller.estimator.beta=0.05,0.1,0.2\n  \
ppybench sweep --seeds 1..4 --vary actuator.r_ohm=10..20:5 --fail-if 'p90(e_a)>5%'\n  \
ppybench sweep --resume out/three   # after Ctrl-C: run the points not done\n  \
ppybench sweep --seeds 1..64 --list --out out/cluster > points.txt   # then run each line\n  \
ppybench sweep --merge out/cluster --fail-if 'max(e_m)>0.1' --fail-if 'any(stopped)'\n  \
ppybench report out/sweep/sweep.json --out out/sweep/figures"
)]
#[command(mut_arg("profile", |a| a.help("Built-in profile (batch-one, batch-two, non-pe, typical) or a path to a TOML file: the base of every point")))]
#[command(mut_arg("sets", |a| a.help("Override a profile key for every point, e.g. --set sim.sensor.noise_sd_mm=0.002 (repeatable; --vary values are applied after these)")))]
pub struct SweepArgs {
    #[command(flatten)]
    pub profile: ProfileArgs,
    /// Run length of every point: 100s, 30m, 4h, or plain seconds (default: the profile's).
    #[arg(long, short, value_name = "DUR", value_parser = parse_duration, allow_hyphen_values = true)]
    pub duration: Option<f64>,
    /// Seeds of the simulated plant (its noise): an inclusive range 1..16 (16 seeds), a list
    /// 1,2,5, or one seed 3 (default: the profile's seed).
    #[arg(long, value_name = "LO..HI|LIST", value_parser = parse_seeds_arg)]
    pub seeds: Option<Seeds>,
    /// Vary a profile key over values: KEY=V1,V2,... (each as --set would take it) or
    /// KEY=LO..HI:N (N numbers evenly spaced from LO to HI, both included), e.g.
    /// controller.estimator.beta=0.05,0.1 or actuator.r_ohm=10..20:5. Repeatable: the grid is
    /// the product of all.
    #[arg(long, value_name = "KEY=VALUES")]
    pub vary: Vec<Vary>,
    /// Controllers, comma-separated: adaptive, pid, fixed-mf (fixed-mf identifies the plant
    /// first at every point, as the main command does without --theta).
    #[arg(long, value_name = "LIST", default_value = "adaptive", value_parser = parse_controllers_arg)]
    pub controllers: Controllers,
    /// Points run at once, 1 to 1024 (default: the number of cores; a point runs as fast as
    /// it can, so more than the cores gain nothing, and each is a thread).
    #[arg(long, short, value_name = "N", value_parser = clap::value_parser!(u32).range(1..=MAX_JOBS as i64))]
    pub jobs: Option<u32>,
    /// Log every sample of every point into DIR/point-NNNN.csv (default: no logs).
    #[arg(long, value_name = "DIR")]
    pub log_dir: Option<PathBuf>,
    /// Do not log (the default; says so explicitly).
    #[arg(long, conflicts_with = "log_dir")]
    pub no_log: bool,
    /// Directory for points.json, the points' summaries point-NNNN.json, sweep.json and
    /// sweep.csv. Default: out/sweep; with --merge, the merged directory.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Start over: replace the sweep in --out (points.json, the points' summaries, sweep.json,
    /// sweep.csv) and the point logs, if they exist.
    #[arg(long)]
    pub force: bool,
    /// Exit with code 3 when this holds (repeatable): AGG(QUANTITY) OP NUMBER with AGG median,
    /// max, min or pNN (a percentile, e.g. p90), QUANTITY e_a, e_m (fractions), v_max or v_rms (V), over the
    /// points of a controller at each checkpoint — it holds if it holds at any checkpoint of
    /// any controller; NUMBER a fraction or, for e_a and e_m, a percentage: 'p90(e_a)>0.05'
    /// is 'p90(e_a)>5%'. Or any(saturated) (a point had saturated samples), any(stopped)
    /// (a point did not complete).
    #[arg(long = "fail-if", value_name = "EXPR")]
    pub fail_if: Vec<SweepFailIf>,
    /// Do not run: print one self-contained `ppybench --batch` command per point (line N is
    /// point N; its summary goes to --out/point-NNNN.json) and write --out/points.json.
    #[arg(long, conflicts_with_all = ["merge", "fail_if", "jobs"])]
    pub list: bool,
    /// Do not run: aggregate DIR/point-NNNN.json (written by the --list commands, or by a
    /// sweep) as DIR/points.json describes them. A missing point file is an error naming it,
    /// unless --allow-missing; a point file that is not its point's summary is an error.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["seeds", "vary", "controllers", "sets", "duration", "log_dir", "jobs"])]
    pub merge: Option<PathBuf>,
    /// With --merge: aggregate the points that have a summary; the others are listed as
    /// missing (in the table, sweep.json and sweep.csv) and count for any(stopped).
    #[arg(long, requires = "merge")]
    pub allow_missing: bool,
    /// Finish the sweep in DIR (one that was stopped, or a --list of which some lines ran):
    /// run the points of DIR/points.json that have no summary, as it records them (the grid
    /// and log directory come from there), then write DIR/sweep.json and sweep.csv of all.
    #[arg(long, value_name = "DIR", conflicts_with_all = [
        "merge", "list", "seeds", "vary", "controllers", "sets", "duration", "profile",
        "log_dir", "no_log", "out", "force", "allow_missing",
    ])]
    pub resume: Option<PathBuf>,
}

/// `--seeds`, parsed.
#[derive(Debug, Clone)]
pub struct Seeds(pub Vec<u64>);

/// `--controllers`, parsed.
#[derive(Debug, Clone)]
pub struct Controllers(pub Vec<crate::control::ControllerKind>);

fn parse_seeds_arg(s: &str) -> Result<Seeds, String> {
    parse_seeds(s).map(Seeds).map_err(|e| format!("{e:#}"))
}

fn parse_controllers_arg(s: &str) -> Result<Controllers, String> {
    parse_controllers(s)
        .map(Controllers)
        .map_err(|e| format!("{e:#}"))
}

/// Largest points.json read (a grid of `MAX_POINTS` points takes about 30 MB).
const POINTS_FILE_MAX: u64 = 64 << 20;
/// Largest point summary read (a million checkpoints take about 150 MB).
const SUMMARY_MAX: u64 = 256 << 20;

pub fn run(args: SweepArgs) -> Result<ExitCode> {
    // Directories first: a file where one should be is named at once, in those words.
    if let Some(dir) = &args.merge {
        check_dir("--merge", dir)?;
        check_dir("--out", args.out.as_deref().unwrap_or(dir))?;
        return merge(&args, dir);
    }
    if !args.list {
        // From here on the sweep runs: before its grid is resolved (minutes for a large one),
        // so that neither a signal nor a hang-up meanwhile ends it without its outputs.
        install_handlers();
    }
    if let Some(dir) = &args.resume {
        check_dir("--resume", dir)?;
        return resume(&args, dir);
    }
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("out/sweep"));
    check_dir("--out", &out)?;
    if let Some(d) = &args.log_dir {
        check_dir("--log-dir", d)?;
    }
    let (grid, base) = grid_of_args(&args)?;
    let points = resolve_points(&grid)?;
    if let Some(code) = stopped_before_running() {
        return Ok(code);
    }
    let log_dir = match &args.log_dir {
        Some(d) => Some(
            PointsFile::kept_log_dir(d, &out)
                .with_context(|| format!("--log-dir {}", d.display()))?,
        ),
        None => None,
    };
    let file = PointsFile {
        version: env!("CARGO_PKG_VERSION").to_string(),
        profile: base.name.clone(),
        grid,
        log_dir,
        points: points.iter().map(|(e, _)| e.clone()).collect(),
    };
    if args.list {
        return list(&args, &out, &file, &points);
    }
    start(&args, &out, &file, &points)
}

/// The grid the arguments give, and the base profile; a bad-input error about the argument
/// that is wrong. The grid's size is checked before any value, so that a grid far over the
/// limit is refused at once, not after checking each of its values.
fn grid_of_args(args: &SweepArgs) -> Result<(Grid, Profile)> {
    // Keys a sweep sets at every point itself (as `--vary` refuses them): a --set of one was
    // applied over them, so every point ran the one controller or seed points.json did not say.
    for set in &args.profile.sets {
        let key = crate::experiment::profile::set_key(set);
        if let Some(instead) = crate::experiment::sweep::set_by_the_sweep(key) {
            return Err(bad_input(format!(
                "--set '{}': {key} is set by the sweep: use {instead}",
                config::printable(set)
            )));
        }
    }
    let base = setup::resolve_profile(
        &args.profile.profile,
        &overrides(args.duration, None, None, &args.profile.sets),
    )
    .map_err(|e| {
        bad_input(format!(
            "bad --profile '{}' or --set: {e:#}",
            args.profile.profile
        ))
    })?;
    let mut keys = Vec::new();
    for v in &args.vary {
        if keys.contains(&&v.key) {
            return Err(bad_input(format!(
                "--vary {}: the key is varied twice",
                v.key
            )));
        }
        keys.push(&v.key);
    }
    let grid = Grid {
        profile: args.profile.profile.clone(),
        duration_s: args.duration,
        sets: args.profile.sets.clone(),
        seeds: args
            .seeds
            .clone()
            .map_or_else(|| vec![base.experiment.seed], |s| s.0),
        controllers: args.controllers.0.clone(),
        vary: args.vary.clone(),
    };
    grid.size().map_err(|e| bad_input(format!("{e:#}")))?;
    for v in &args.vary {
        // Each value alone first, so that an error names the --vary it comes from.
        for value in &v.values {
            let mut sets = args.profile.sets.clone();
            sets.push(format!("{}={value}", v.key));
            setup::resolve_profile(
                &args.profile.profile,
                &overrides(args.duration, None, None, &sets),
            )
            .map_err(|e| {
                bad_input(format!(
                    "bad --vary '{}={}': the value '{value}': {e:#}",
                    v.key,
                    v.values.join(",")
                ))
            })?;
        }
    }
    Ok((grid, base))
}

/// A sweep point's overrides: as fast as it goes, on top of the profile.
fn overrides(
    duration_s: Option<f64>,
    seed: Option<u64>,
    controller: Option<crate::control::ControllerKind>,
    sets: &[String],
) -> Overrides {
    Overrides {
        seed,
        controller,
        duration_s,
        speed: Some("max".into()),
        sets: sets.to_vec(),
        ..Overrides::default()
    }
}

/// Every point of `grid` with its resolved profile and what points.json records of it; a
/// bad-input error naming the first point that is not a valid profile. Cut short when the
/// sweep is told to stop (see [`stopped_before_running`]).
fn resolve_points(grid: &Grid) -> Result<Vec<(PointEntry, Profile)>> {
    let mut points: Vec<(PointEntry, Profile)> = Vec::new();
    // Each point's settings differ from every other's (`--merge` and `--resume` hold a grid to
    // that): a value given twice in two spellings (10 and 10.0, 1e1) is refused here.
    let mut by_hash = std::collections::HashMap::new();
    for p in grid.points() {
        if stop_requested().is_some() {
            break;
        }
        let o = overrides(
            grid.duration_s,
            Some(p.seed),
            Some(p.controller),
            &grid.sets_of(&p),
        );
        let profile = setup::resolve_profile(&grid.profile, &o).map_err(|e| {
            bad_input(format!(
                "{} ({}) is not a valid profile: {e:#}",
                p.name,
                grid.describe(&p)
            ))
        })?;
        if profile.plant.kind != PlantKind::Sim {
            return Err(bad_input(format!(
                "{}: a sweep runs the simulated trilayer only (plant.kind = \"sim\"), not a serial DAQ",
                p.name
            )));
        }
        let entry = PointEntry {
            duration_s: profile.experiment.duration_s,
            profile_hash: setup::profile_hash(&profile),
            point: p,
        };
        if let Some(&i) = by_hash.get(&entry.profile_hash) {
            let (twin, _): &(PointEntry, Profile) = &points[i];
            return Err(bad_input(format!(
                "{} ({}) and {} ({}) are the same settings: a --vary value given twice in two \
                 spellings? Give each value once",
                twin.point.name,
                grid.describe(&twin.point),
                entry.point.name,
                grid.describe(&entry.point)
            )));
        }
        by_hash.insert(entry.profile_hash.clone(), points.len());
        points.push((entry, profile));
    }
    Ok(points)
}

/// The exit code of a sweep stopped by a signal while it resolved its grid (which takes
/// minutes for a large one), before any point ran or any file was written; None if it goes on.
fn stopped_before_running() -> Option<ExitCode> {
    let why = stop_requested()?;
    errln!(
        "ppybench: sweep stopped ({}) before any point ran; nothing was written",
        why.reason()
    );
    Some(ExitCode::from(exit_code(Some(why), true, false)))
}

/// `point-0001.csv`, or `.csv.zst` when the point's profile compresses its logs.
fn log_name(name: &str, profile: &Profile) -> String {
    // Sweeps run at max speed: "auto" leaves them plain.
    format!("{name}.{}", profile.logging.extension(false))
}

fn summary_path(dir: &Path, name: &str) -> PathBuf {
    dir.join(format!("{name}.json"))
}

/// The `point-NNNN.json` files in `out` (regular files only): an earlier sweep's summaries.
fn old_point_summaries(out: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(out) else {
        return Vec::new();
    };
    entries
        .filter_map(|e| e.ok())
        .filter(|e| e.file_type().is_ok_and(|t| t.is_file()))
        .map(|e| e.path())
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .and_then(|n| n.strip_prefix("point-")?.strip_suffix(".json"))
                .is_some_and(|digits| {
                    !digits.is_empty() && digits.bytes().all(|b| b.is_ascii_digit())
                })
        })
        .collect()
}

/// A new sweep into `out`: check that it replaces nothing of the user's (unless --force,
/// which clears the old sweep's results first), record the grid, run every point.
fn start(
    args: &SweepArgs,
    out: &Path,
    file: &PointsFile,
    points: &[(PointEntry, Profile)],
) -> Result<ExitCode> {
    let index = out.join("points.json");
    if !args.force && index.exists() {
        return Err(bad_input(format!(
            "--out {} holds a sweep ({} exists): `ppybench sweep --resume {}` finishes it, \
             --force starts it over, or give another --out",
            out.display(),
            index.display(),
            shell_quote(&out.display().to_string())
        )));
    }
    let mut ours: Vec<PathBuf> = ["sweep.json", "sweep.csv"]
        .iter()
        .map(|n| out.join(n))
        .collect();
    ours.extend(points.iter().map(|(e, _)| summary_path(out, &e.point.name)));
    for path in std::iter::once(&index).chain(&ours) {
        check_target("--out", path, args.force)?;
    }
    if args.force {
        // The old sweep's point summaries past this grid's go too (a 4-point sweep restarted
        // with 2 left point-0003.json and point-0004.json to pass for results of this one).
        ours.extend(old_point_summaries(out));
    }
    if let Some(dir) = &file.log_dir_of(out) {
        for (e, profile) in points {
            check_target(
                "--log-dir",
                &dir.join(log_name(&e.point.name, profile)),
                args.force,
            )?;
        }
    }
    // Starting over: no result of the old sweep may pass for one of this sweep.
    for path in &ours {
        if path.is_file() {
            std::fs::remove_file(path)
                .with_context(|| format!("--force: cannot remove {}", path.display()))?;
        }
    }
    let text = serde_json::to_string_pretty(file)? + "\n";
    write_whole("--out", &index, args.force, text.as_bytes())?;
    let todo: Vec<usize> = (0..points.len()).collect();
    execute(
        args,
        out,
        file,
        points,
        vec![None; points.len()],
        &todo,
        true,
    )
}

/// `--resume DIR`: the points of DIR/points.json without a summary file, then the whole sweep.
fn resume(args: &SweepArgs, dir: &Path) -> Result<ExitCode> {
    let (index, file) = read_points_file(dir)?;
    // The grid resolved again must run what it ran when the sweep started.
    let points = resolve_points(&file.grid)
        .map_err(|e| e.context(format!("{}: its grid no longer resolves", index.display())))?;
    if let Some(code) = stopped_before_running() {
        return Ok(code);
    }
    for ((now, _), then) in points.iter().zip(&file.points) {
        if now.profile_hash != then.profile_hash {
            return Err(bad_input(format!(
                "{}: {} ({}) resolves to other settings now (profile_hash {}) than its points \
                 were listed with ({}): the grid, its profile file or ppybench's defaults \
                 changed since. Start a new sweep (another --out, or --force)",
                index.display(),
                then.point.name,
                file.grid.describe(&then.point),
                now.profile_hash,
                then.profile_hash
            )));
        }
    }
    let mut results = Vec::with_capacity(points.len());
    let mut todo = Vec::new();
    for (i, (entry, _)) in points.iter().enumerate() {
        let path = summary_path(dir, &entry.point.name);
        match read_point(&path)? {
            Some(summary) => {
                check_point(&file, entry, &summary, &path, &index)?;
                results.push(Some(PointResult::ran(entry.point.clone(), summary)));
            }
            None => {
                results.push(None);
                todo.push(i);
            }
        }
    }
    for name in ["sweep.json", "sweep.csv"] {
        // The sweep's own (incomplete) results: replaced.
        check_target("--resume", &dir.join(name), true)?;
    }
    if let Some(log_dir) = &file.log_dir_of(dir) {
        check_dir(&format!("{}: log_dir", index.display()), log_dir)?;
        for &i in &todo {
            let (e, profile) = &points[i];
            // A log of a point without a summary is of a run that did not finish: replaced,
            // but only a ppybench log (a file of the user's under that name is not one).
            let log = log_dir.join(log_name(&e.point.name, profile));
            check_target("--resume", &log, true)?;
            if log.is_file() {
                if let Err(why) = crate::experiment::log::LogReader::open(&log, true) {
                    return Err(bad_input(format!(
                        "--resume: {} has the name of {}'s log but is not a ppybench log \
                         ({why:#}): --resume replaces only the logs of points that did not \
                         finish; move that file away, then resume",
                        log.display(),
                        e.point.name
                    )));
                }
            }
        }
    }
    // Where the logs go is said: it comes from points.json, a file that may have been edited.
    let logs = file
        .log_dir_of(dir)
        .map(|d| format!(", their logs into {}", d.display()))
        .unwrap_or_default();
    errln!(
        "ppybench: resuming {}: {} of {} points have a summary; running the other {}{logs}",
        dir.display(),
        points.len() - todo.len(),
        points.len(),
        todo.len()
    );
    execute(args, dir, &file, &points, results, &todo, false)
}

/// Run the points `todo` of `points` (the others' results are in `results` already), each
/// summary into `out` as its point ends; then write sweep.json and sweep.csv of all, and turn
/// the outcome into the exit code. `fresh`: a new sweep (its wall time goes into sweep.json,
/// and its outputs replace files only with --force); otherwise a resumed one (its own
/// outputs are replaced).
fn execute(
    args: &SweepArgs,
    out: &Path,
    file: &PointsFile,
    points: &[(PointEntry, Profile)],
    mut results: Vec<Option<PointResult>>,
    todo: &[usize],
    fresh: bool,
) -> Result<ExitCode> {
    let cores = std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get);
    let jobs = args.jobs.map_or(cores, |j| j as usize);
    let wall = Instant::now();
    let ran = run_points(
        points,
        todo,
        jobs,
        cores,
        out,
        file.log_dir_of(out).as_deref(),
    );
    let wall_s = wall.elapsed().as_secs_f64();
    for (&i, r) in todo.iter().zip(ran.results) {
        results[i] = Some(r);
    }
    let stopped = stop_requested();
    let results: Vec<PointResult> = results
        .into_iter()
        .zip(points)
        .map(|(r, (e, _))| {
            r.unwrap_or_else(|| {
                let why = stopped.map_or("interrupted", |w| w.reason());
                PointResult::not_run(
                    e.point.clone(),
                    format!("not run: the sweep was stopped first ({why})"),
                )
            })
        })
        .collect();
    let doc = SweepDoc::new(
        file.profile.clone(),
        file.grid.clone(),
        results,
        fresh.then_some(wall_s),
    );
    crate::out!("{}", crate::config::printable_lines(&doc.table()))?;
    for e in &ran.write_errors {
        errln!("ppybench: error: {e:#}");
    }
    write_outputs(out, &doc, args.force || !fresh)?;
    if let Some(why) = stopped {
        errln!(
            "ppybench: sweep stopped ({}): {} of {} points done, {} not run; {} and sweep.csv \
             hold the points done (\"complete\": false). To finish it: ppybench sweep --resume {}",
            why.reason(),
            doc.points_done,
            doc.points.len(),
            doc.points_not_run,
            out.join("sweep.json").display(),
            shell_quote(&out.display().to_string())
        );
        return Ok(ExitCode::from(exit_code(Some(why), true, false)));
    }
    if let Some(e) = ran.write_errors.into_iter().next() {
        return Err(e.context(
            "a point's summary could not be written (its point runs again with --resume)",
        ));
    }
    let failed: Vec<&PointResult> = doc
        .points
        .iter()
        .filter(|r| r.summary.is_none() && !r.not_run)
        .collect();
    if let Some(first) = failed.first() {
        return Err(anyhow!(
            "{} of {} points failed (the first, {}: {}); they have no summary, and `ppybench \
             sweep --resume {}` runs them again",
            failed.len(),
            doc.points.len(),
            first.point.name,
            first.error.as_deref().unwrap_or("no summary"),
            shell_quote(&out.display().to_string())
        ));
    }
    Ok(fail_ifs(args, &doc))
}

/// What [`run_points`] did: a result per point it was given, and the summary files it could
/// not write.
struct Ran {
    results: Vec<PointResult>,
    write_errors: Vec<anyhow::Error>,
}

/// The most points a sweep runs at once (`--jobs`).
const MAX_JOBS: u32 = 1024;

/// Run the points `todo` on `jobs` threads, each taking the next point when it is free, and
/// write each result's summary into `out` as its point ends. A point stopped by the stop flag
/// (a signal), or not started when it was raised, is not run: it gets no summary file.
/// `cores`: the machine's; points whose workers leave none spare run without helper threads.
fn run_points(
    points: &[(PointEntry, Profile)],
    todo: &[usize],
    jobs: usize,
    cores: usize,
    out: &Path,
    log_dir: Option<&Path>,
) -> Ran {
    let next = AtomicUsize::new(0);
    let slots: Vec<Mutex<Option<PointResult>>> = todo.iter().map(|_| Mutex::new(None)).collect();
    let write_errors = Mutex::new(Vec::new());
    let progress = Mutex::new(Progress::new(todo.len()));
    let finished = AtomicUsize::new(0);
    let jobs = jobs.clamp(1, todo.len().max(1));
    let work = if jobs < cores {
        WorkAhead::OnHelperThreads
    } else {
        WorkAhead::OnTheSamplingThread
    };
    let worker = || loop {
        if stop_requested().is_some() {
            return;
        }
        let slot = next.fetch_add(1, Ordering::SeqCst);
        let Some(&i) = todo.get(slot) else {
            return;
        };
        let (entry, profile) = &points[i];
        let (result, write_error) = run_one(entry, profile, work, out, log_dir);
        let mut line = progress_line(&result);
        if let Some(e) = write_error {
            // Said with the point, not only at the sweep's end (where sweep.json may fail too).
            line.push_str(&format!(", but its summary was not written: {e:#}"));
            write_errors
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .push(e);
        }
        *slots[slot].lock().unwrap_or_else(|e| e.into_inner()) = Some(result);
        finished.fetch_add(1, Ordering::SeqCst);
        progress
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .point_done(&line);
    };
    std::thread::scope(|scope| {
        // A thread the system will not give (a ulimit) leaves its points to the others, and
        // with none given they run on this one: never a panic.
        let started = (0..jobs)
            .take_while(|_| {
                std::thread::Builder::new()
                    .name("sweep-point".into())
                    .spawn_scoped(scope, worker)
                    .is_ok()
            })
            .count();
        if started < jobs {
            errln!("ppybench: warning: {started} of {jobs} sweep workers could be started");
        }
        // On a terminal, keep the elapsed time moving between points.
        let tty = progress.lock().map(|p| p.tty).unwrap_or(false);
        if tty {
            // Without it (no thread to be had) the clock moves at each point's end only.
            let _ = std::thread::Builder::new().spawn_scoped(scope, || {
                while finished.load(Ordering::SeqCst) < todo.len() && stop_requested().is_none() {
                    std::thread::sleep(Duration::from_millis(250));
                    if let Ok(mut p) = progress.lock() {
                        p.redraw();
                    }
                }
            });
        }
        if started == 0 {
            worker();
        }
    });
    progress.lock().unwrap_or_else(|e| e.into_inner()).finish();
    let why = stop_requested().map_or("interrupted", |w| w.reason());
    let results = todo
        .iter()
        .zip(slots)
        .map(|(&i, slot)| {
            slot.into_inner()
                .unwrap_or_else(|e| e.into_inner())
                .unwrap_or_else(|| {
                    PointResult::not_run(
                        points[i].0.point.clone(),
                        format!("not run: the sweep was stopped first ({why})"),
                    )
                })
        })
        .collect();
    Ran {
        results,
        write_errors: write_errors.into_inner().unwrap_or_else(|e| e.into_inner()),
    }
}

/// One point of the sweep run, and its summary written into `out` as it ends: its result, and
/// the error of writing the summary if that failed. A point stopped by the stop flag is not
/// run (its result says so, and it gets no summary file).
fn run_one(
    entry: &PointEntry,
    profile: &Profile,
    work: WorkAhead,
    out: &Path,
    log_dir: Option<&Path>,
) -> (PointResult, Option<anyhow::Error>) {
    let point = &entry.point;
    let log = match log_dir {
        Some(dir) => LogChoice::File(dir.join(log_name(&point.name, profile))),
        None => LogChoice::Off,
    };
    // A point's own panic is its error, not the sweep's end.
    let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        run_point(profile, &log, work)
    }))
    .unwrap_or_else(|_| Err(anyhow!("the run panicked")));
    let result = match outcome {
        Ok(s) if matches!(s.stop_reason, StopReason::Requested(_)) => PointResult::not_run(
            point.clone(),
            format!(
                "not run to its end: {} at {} of {}",
                s.stop_reason,
                format_duration(s.duration_s, DurationStyle::Clock),
                format_duration(entry.duration_s, DurationStyle::Clock)
            ),
        ),
        // The tool's own fault (its log could not be written, an error), not the experiment's
        // outcome: no summary, so that `--resume` runs it again, and the sweep exits 1.
        Ok(s)
            if matches!(
                s.stop_reason,
                StopReason::LogFailed(_) | StopReason::Error(_)
            ) =>
        {
            PointResult::failed(point.clone(), s.stop_reason.to_string())
        }
        // A run that failed while the sweep was being stopped failed of the stop.
        Err(e) if stop_requested().is_some() => PointResult::not_run(
            point.clone(),
            format!("not run: stopped before it ran ({e:#})"),
        ),
        Ok(summary) => PointResult::ran(point.clone(), summary),
        Err(e) => PointResult::failed(point.clone(), format!("error: {e:#}")),
    };
    let write_error = result
        .summary
        .as_ref()
        .and_then(|summary| write_point(out, &point.name, summary).err());
    (result, write_error)
}

/// A point's line of the progress: `point-0003 done`, or what became of it.
fn progress_line(result: &PointResult) -> String {
    format!(
        "{} {}",
        result.point.name,
        if result.completed() {
            "done".to_string()
        } else if result.not_run {
            result.stop_reason()
        } else {
            format!("did not complete: {}", result.stop_reason())
        }
    )
}

/// One point: the `--batch` code path without its front end.
fn run_point(profile: &Profile, log: &LogChoice, work: WorkAhead) -> Result<Summary> {
    let runner = setup::prepare_working(profile, log, Backpressure::Block, stop_flag(), work)?;
    setup::run(profile, runner, stop_flag(), &mut NoObserver)
}

/// The process's stop flag (SIGINT, SIGTERM and SIGQUIT raise it; see `outcome`), which every
/// point's run polls at each sample.
fn stop_flag() -> &'static StopFlag {
    static FLAG: OnceLock<StopFlag> = OnceLock::new();
    FLAG.get_or_init(crate::outcome::stop_flag)
}

/// Say that the sweep polls the stop flag, before the grid is resolved: from then on a signal
/// ends it through its own path (the points done written, exit 128 + n). A hang-up is not a
/// reason to stop (the process rules): the sweep goes on, its terminal streams go quiet.
fn install_handlers() {
    let _ = stop_flag();
}

/// Whether, and why, the sweep was told to stop: what every check of the sweep reads.
fn stop_requested() -> Option<StopRequest> {
    stop_flag().requested()
}

/// A point's summary as `--batch --summary` writes it, into `out/NAME.json`, whole or not at
/// all. Never over another file: the sweep checked at its start that none was there.
fn write_point(out: &Path, name: &str, summary: &Summary) -> Result<()> {
    let text = serde_json::to_string_pretty(summary)? + "\n";
    write_whole("--out", &summary_path(out, name), false, text.as_bytes())
}

/// Points done / total, elapsed and ETA on stderr: redrawn in place on a terminal, a plain
/// line per point otherwise. Its writes never fail the sweep (a terminal that went away
/// takes them, or after SIGHUP /dev/null).
struct Progress {
    tty: bool,
    total: usize,
    done: usize,
    start: Instant,
}

impl Progress {
    fn new(total: usize) -> Progress {
        Progress {
            tty: std::io::stderr().is_terminal(),
            total,
            done: 0,
            start: Instant::now(),
        }
    }

    fn status(&self) -> String {
        let elapsed = self.start.elapsed().as_secs_f64();
        let eta = if self.done == 0 {
            "?".to_string()
        } else {
            format_duration(
                elapsed / self.done as f64 * (self.total - self.done) as f64,
                DurationStyle::Clock,
            )
        };
        format!(
            "sweep: {} / {} points  elapsed {}  ETA {eta}",
            self.done,
            self.total,
            format_duration(elapsed, DurationStyle::Clock)
        )
    }

    fn point_done(&mut self, line: &str) {
        self.done += 1;
        if self.tty {
            if !line.ends_with(" done") {
                errln!("\r\x1b[K{line}");
            }
            self.redraw();
        } else {
            errln!("{}  ({line})", self.status());
        }
    }

    fn redraw(&mut self) {
        if self.tty {
            write_err(format_args!("\r{}\x1b[K", self.status()));
        }
    }

    fn finish(&mut self) {
        if self.tty {
            errln!("");
        }
    }
}

/// Write sweep.json and sweep.csv, each whole or not at all; `replace`: over files of those
/// names.
fn write_outputs(out: &Path, doc: &SweepDoc, replace: bool) -> Result<()> {
    let json = serde_json::to_string_pretty(doc)? + "\n";
    for (name, text) in [("sweep.json", json), ("sweep.csv", doc.csv())] {
        write_whole("--out", &out.join(name), replace, text.as_bytes())?;
    }
    outln!(
        "wrote {} and {}",
        out.join("sweep.json").display(),
        out.join("sweep.csv").display()
    )?;
    Ok(())
}

fn fail_ifs(args: &SweepArgs, doc: &SweepDoc) -> ExitCode {
    let mut held = false;
    for f in &args.fail_if {
        for msg in f.check(&doc.grid, &doc.points) {
            errln!("ppybench: {msg}");
            held = true;
        }
    }
    // Points that stopped early are judged by `--fail-if any-stopped`, not by the exit code.
    ExitCode::from(exit_code(None, true, held))
}

/// `--list`: points.json into `out`, one command per point on stdout.
fn list(
    args: &SweepArgs,
    out: &Path,
    file: &PointsFile,
    points: &[(PointEntry, Profile)],
) -> Result<ExitCode> {
    let index = out.join("points.json");
    check_target("--out", &index, args.force)?;
    let out_abs = std::path::absolute(out).with_context(|| format!("{}", out.display()))?;
    // A profile file by its absolute path, so that the lines run from any directory.
    let profile_arg = if Path::new(&args.profile.profile).exists() {
        std::path::absolute(&args.profile.profile)
            .with_context(|| args.profile.profile.clone())?
            .display()
            .to_string()
    } else {
        args.profile.profile.clone()
    };
    let exe = std::env::current_exe()
        .map(|p| p.display().to_string())
        .unwrap_or_else(|_| "ppybench".into());
    let text = serde_json::to_string_pretty(file)? + "\n";
    write_whole("--out", &index, args.force, text.as_bytes())?;
    let grid = &file.grid;
    let mut lines = String::new();
    for (e, profile) in points {
        let p = &e.point;
        let mut words: Vec<String> = vec![exe.clone(), "--batch".into()];
        match &file.log_dir_of(out) {
            Some(d) => words.extend([
                "--log".into(),
                d.join(log_name(&p.name, profile)).display().to_string(),
            ]),
            None => words.push("--no-log".into()),
        }
        words.extend([
            "--profile".into(),
            profile_arg.clone(),
            "--seed".into(),
            p.seed.to_string(),
            "--controller".into(),
            p.controller.as_str().into(),
        ]);
        if let Some(d) = grid.duration_s {
            words.extend(["--duration".into(), format!("{d:?}")]);
        }
        for set in grid.sets_of(p) {
            words.extend(["--set".into(), set]);
        }
        words.extend([
            "--summary".into(),
            summary_path(&out_abs, &p.name).display().to_string(),
        ]);
        let line: Vec<String> = words.iter().map(|w| shell_quote(w)).collect();
        lines.push_str(&line.join(" "));
        lines.push('\n');
    }
    crate::out!("{lines}")?;
    errln!(
        "ppybench: {} commands; wrote {}; after they ran: ppybench sweep --merge {}",
        points.len(),
        index.display(),
        shell_quote(&out.display().to_string())
    );
    Ok(ExitCode::from(exit::OK))
}

/// Read a file of ppybench's own for `option`: a regular file (a FIFO is refused, not waited
/// on) of at most `limit` bytes. None if there is no such file.
fn read_own_file(option: &str, path: &Path, limit: u64) -> Result<Option<String>> {
    use std::io::Read;
    use std::os::unix::fs::OpenOptionsExt;
    let file = match std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NONBLOCK)
        .open(path)
    {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => {
            return Err(bad_input(format!(
                "{option}: cannot open {}: {e}",
                path.display()
            )))
        }
    };
    let meta = file
        .metadata()
        .with_context(|| format!("{option}: cannot look at {}", path.display()))?;
    if !meta.is_file() {
        return Err(bad_input(format!(
            "{option}: {} is not a regular file",
            path.display()
        )));
    }
    if meta.len() > limit {
        return Err(bad_input(format!(
            "{option}: {} is {} bytes, more than any file ppybench writes there ({limit})",
            path.display(),
            meta.len()
        )));
    }
    let mut bytes = Vec::new();
    file.take(limit)
        .read_to_end(&mut bytes)
        .map_err(|e| bad_input(format!("{option}: cannot read {}: {e}", path.display())))?;
    let text = ppybench_core::config::utf8_text(bytes)
        .map_err(|e| bad_input(format!("{option}: cannot read {}: {e}", path.display())))?;
    Ok(Some(text))
}

/// DIR/points.json, read and checked against its own grid (`PointsFile::check`).
fn read_points_file(dir: &Path) -> Result<(PathBuf, PointsFile)> {
    let index = dir.join("points.json");
    let option = "points.json";
    let text = read_own_file(option, &index, POINTS_FILE_MAX)?.ok_or_else(|| {
        bad_input(format!(
            "{} does not exist: DIR must be the --out of a sweep or of `ppybench sweep --list`",
            index.display()
        ))
    })?;
    let file: PointsFile = crate::json::from_str(&text).map_err(|e| {
        bad_input(format!(
            "{}: not a points file of this ppybench: {e}",
            index.display()
        ))
    })?;
    if let Err(e) = file.check() {
        let mut msg = format!("{}: {e:#}", index.display());
        if file.points.is_empty() {
            let point_files = std::fs::read_dir(dir)
                .map(|d| {
                    d.flatten()
                        .filter(|f| {
                            let n = f.file_name();
                            let n = n.to_string_lossy();
                            n.starts_with("point-") && n.ends_with(".json")
                        })
                        .count()
                })
                .unwrap_or(0);
            if point_files > 0 {
                msg.push_str(&format!(" (and {point_files} point files are beside it)"));
            }
        }
        return Err(bad_input(msg));
    }
    // Entries in grid order (the file may list them in any): each is then the grid's point
    // at its position, as a sweep's points are.
    let mut file = file;
    file.points.sort_by_key(|e| e.point.index);
    Ok((index, file))
}

/// A point's summary file: None if it does not exist; a bad-input error if it is not a
/// summary.
fn read_point(path: &Path) -> Result<Option<Summary>> {
    let Some(text) = read_own_file("point summary", path, SUMMARY_MAX)? else {
        return Ok(None);
    };
    crate::json::from_str(&text).map(Some).map_err(|e| {
        bad_input(format!(
            "{}: not a run's summary: {e} (remove it and run its point again: \
                 `ppybench sweep --resume DIR`, or its line of `--list`)",
            path.display()
        ))
    })
}

/// `summary` (read from `path`) must be the summary of `entry` of `file` (read from `index`).
fn check_point(
    file: &PointsFile,
    entry: &PointEntry,
    summary: &Summary,
    path: &Path,
    index: &Path,
) -> Result<()> {
    file.check_summary(entry, summary).map_err(|e| {
        bad_input(format!(
            "{} is not the summary {} lists for {}: {e:#}",
            path.display(),
            index.display(),
            entry.point.name
        ))
    })
}

/// `--merge DIR`: the points of DIR/points.json with their summaries DIR/point-NNNN.json.
fn merge(args: &SweepArgs, dir: &Path) -> Result<ExitCode> {
    let (index, file) = read_points_file(dir)?;
    let out = args.out.clone().unwrap_or_else(|| dir.to_path_buf());
    // Named by the option that put the files there (without --out, the merge's own DIR).
    let option = if args.out.is_some() {
        "--out"
    } else {
        "--merge"
    };
    for name in ["sweep.json", "sweep.csv"] {
        check_target(option, &out.join(name), args.force)?;
    }
    let mut results = Vec::new();
    let mut missing = Vec::new();
    for entry in &file.points {
        let p = &entry.point;
        let path = summary_path(dir, &p.name);
        let summary = match read_point(&path) {
            Ok(Some(s)) => s,
            Ok(None) => {
                missing.push(path.display().to_string());
                results.push(PointResult::not_run(
                    p.clone(),
                    format!("not run: missing (no {}.json)", p.name),
                ));
                continue;
            }
            // A file cut short (a task killed while writing) is as good as missing.
            Err(e) if args.allow_missing => {
                missing.push(path.display().to_string());
                results.push(PointResult::not_run(
                    p.clone(),
                    format!("not run: unreadable ({e:#})"),
                ));
                continue;
            }
            Err(e) => return Err(e),
        };
        check_point(&file, entry, &summary, &path, &index)?;
        results.push(PointResult::ran(p.clone(), summary));
    }
    if !missing.is_empty() {
        for m in &missing {
            errln!("ppybench: missing point summary: {m}");
        }
        if !args.allow_missing {
            return Err(bad_input(format!(
                "{} of {} point summaries are missing (listed above): run their lines of the \
                 list again (or `ppybench sweep --resume {}`), or merge the rest with \
                 --allow-missing",
                missing.len(),
                file.points.len(),
                shell_quote(&dir.display().to_string())
            )));
        }
    }
    let doc = SweepDoc::new(file.profile, file.grid, results, None);
    crate::out!("{}", crate::config::printable_lines(&doc.table()))?;
    write_outputs(&out, &doc, args.force)?;
    Ok(fail_ifs(args, &doc))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shell_quote_keeps_plain_words_and_quotes_the_rest() {
        assert_eq!(shell_quote("--set"), "--set");
        assert_eq!(
            shell_quote("controller.estimator.beta=0.1"),
            "controller.estimator.beta=0.1"
        );
        assert_eq!(shell_quote("a b"), "'a b'");
        assert_eq!(shell_quote("it's"), "'it'\\''s'");
        assert_eq!(shell_quote("x=\"s\""), "'x=\"s\"'");
        assert_eq!(shell_quote(""), "''");
        assert_eq!(shell_quote("$HOME"), "'$HOME'");
    }
}
