//! `ppybench sweep`: robustness over seeds, controllers and profile keys. Every point of the
//! grid is a headless `--batch`-style run on the simulated trilayer through the same code path
//! (`setup::resolve_profile`, `setup::prepare`, `setup::run` as fast as it goes); the points'
//! summaries are aggregated by `experiment::sweep` into a table, `sweep.json` and `sweep.csv`.
//! `--list` prints one self-contained `ppybench --batch` command per point instead (for GNU
//! parallel or a Slurm job array), and `--merge DIR` aggregates their summary files.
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
//! ~1.46 CPU-s per point. So a sweep takes 1.03–1.12 × (32 × one point's time ÷ 2): inside the
//! 1.15 × target, the excess being the helpers' share. Points therefore keep their helpers;
//! running them inline when the sweep fills the cores would need a switch in the plant for a
//! gain of a few per cent at most (the CPU per point would stay about the same: the helpers'
//! work has to be done either way).

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};

use crate::experiment::log::Backpressure;
use crate::experiment::runner::{NoObserver, StopFlag};
use crate::experiment::setup::shell_quote;
use crate::experiment::setup::{self, LogChoice, Overrides};
use crate::experiment::summary::Summary;
use crate::experiment::sweep::{
    parse_controllers, parse_seeds, Grid, Point, PointResult, PointsFile, SweepDoc, SweepFailIf,
    Vary,
};
use crate::experiment::Profile;
use crate::outcome::{exit, exit_code};
use crate::plant::PlantKind;
use crate::units::{format_clock, parse_duration};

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
Past one machine: --list prints one self-contained ppybench command per point (line N is point \
N) and writes DIR/points.json; run the lines anywhere (GNU parallel, a Slurm array), then \
--merge DIR builds the same table, sweep.json and sweep.csv from DIR/point-NNNN.json.";

#[derive(Debug, Clone, clap::Args)]
#[command(
    after_help = "Exit codes: 0 done (points that stopped early are results, listed in the table: \
use --fail-if 'any(stopped)' to fail on them); 1 error (e.g. sweep.json exists without --force, \
a point summary missing at --merge); 2 bad arguments; 3 a --fail-if held; 130 / 143 / 131 \
stopped by SIGINT / SIGTERM / SIGQUIT (every running point stops cleanly; sweep.json and \
sweep.csv are not written).\n\n\
Examples:\n  \
ppybench sweep --seeds 1..16 --duration 30m\n  \
ppybench sweep --seeds 1..8 --controllers adaptive,pid,fixed-mf --out out/three\n  \
ppybench sweep --seeds 1,2,5 --vary controller.estimator.beta=0.05,0.1,0.2\n  \
ppybench sweep --seeds 1..4 --vary actuator.r_ohm=10..20:5 --fail-if 'p90(e_a)>5%'\n  \
ppybench sweep --seeds 1..64 --list --out out/cluster > points.txt   # then run each line\n  \
ppybench sweep --merge out/cluster --fail-if 'max(e_m)>0.1' --fail-if 'any(stopped)'\n  \
ppybench report out/sweep/sweep.json --out out/sweep/figures"
)]
pub struct SweepArgs {
    /// Built-in profile (batch-one, batch-two, non-pe, typical) or a path to a TOML file: the
    /// base of every point.
    #[arg(long, short, default_value = "batch-one")]
    pub profile: String,
    /// Run length of every point: 100s, 30m, 4h, or plain seconds (default: the profile's).
    #[arg(long, short, value_name = "DUR", value_parser = parse_duration, allow_hyphen_values = true)]
    pub duration: Option<f64>,
    /// Override a profile key for every point, e.g. --set sim.sensor.noise_sd_mm=0.002
    /// (repeatable; --vary values are applied after these).
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    pub sets: Vec<String>,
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
    /// Points run at once (default: the number of cores).
    #[arg(long, short, value_name = "N", value_parser = clap::value_parser!(u32).range(1..))]
    pub jobs: Option<u32>,
    /// Log every sample of every point into DIR/point-NNNN.csv (default: no logs).
    #[arg(long, value_name = "DIR")]
    pub log_dir: Option<PathBuf>,
    /// Do not log (the default; says so explicitly).
    #[arg(long, conflicts_with = "log_dir")]
    pub no_log: bool,
    /// Directory for sweep.json and sweep.csv (and for --list, points.json and the points'
    /// summaries). Default: out/sweep; with --merge, the merged directory.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Overwrite sweep.json, sweep.csv (and points.json, point logs) if they exist.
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
    /// Do not run: aggregate DIR/point-NNNN.json (written by the --list commands) as
    /// DIR/points.json describes them. A missing point file is an error naming it, unless
    /// --allow-missing.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["seeds", "vary", "controllers", "sets", "duration", "log_dir", "jobs"])]
    pub merge: Option<PathBuf>,
    /// With --merge: aggregate the points that have a summary; the others are listed as
    /// missing (in the table, sweep.json and sweep.csv) and count for any(stopped).
    #[arg(long, requires = "merge")]
    pub allow_missing: bool,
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

fn bad_args(msg: String) -> ExitCode {
    eprintln!("ppybench: error: {msg}");
    ExitCode::from(exit::BAD_ARGS)
}

pub fn run(args: SweepArgs) -> Result<ExitCode> {
    if let Some(dir) = &args.merge {
        return merge(&args, dir);
    }
    let (grid, base, points) = match resolve(&args) {
        Ok(x) => x,
        Err(msg) => return Ok(bad_args(msg)),
    };
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("out/sweep"));
    if args.list {
        return list(&args, &out, &grid, &base, &points);
    }
    refuse_overwrite(&out, &["sweep.json", "sweep.csv"], args.force)?;
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    if let Some(dir) = &args.log_dir {
        let logs: Vec<String> = points
            .iter()
            .map(|(p, profile)| log_name(p, profile))
            .collect();
        let logs: Vec<&str> = logs.iter().map(String::as_str).collect();
        refuse_overwrite(dir, &logs, args.force)?;
    }

    let stop = StopFlag::default();
    crate::outcome::install_signal_handlers(&stop)?;
    let jobs = args.jobs.map(|j| j as usize).unwrap_or_else(|| {
        std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get)
    });
    let wall = Instant::now();
    let results = run_points(&points, jobs, args.log_dir.as_deref(), &stop);
    let wall_s = wall.elapsed().as_secs_f64();
    let doc = SweepDoc::new(base.name.clone(), grid, results, Some(wall_s));
    crate::out!("{}", doc.table())?;
    std::io::stdout().flush().ok();
    if let Some(why) = stop.requested() {
        let not_run = doc.points.iter().filter(|p| p.summary.is_none()).count();
        eprintln!(
            "ppybench: sweep stopped ({}): {not_run} of {} points not run; {} and {} not written",
            why.reason(),
            doc.points.len(),
            out.join("sweep.json").display(),
            out.join("sweep.csv").display()
        );
        return Ok(ExitCode::from(exit_code(Some(why), true, false)));
    }
    write_outputs(&out, &doc)?;
    Ok(fail_ifs(&args, &doc))
}

/// The grid, the base profile and every point with its resolved profile; or a message about
/// the argument that is wrong.
#[allow(clippy::type_complexity)]
fn resolve(args: &SweepArgs) -> Result<(Grid, Profile, Vec<(Point, Profile)>), String> {
    let overrides = |seed, controller, sets: Vec<String>| Overrides {
        seed,
        controller,
        duration_s: args.duration,
        speed: Some("max".into()),
        sets,
        ..Overrides::default()
    };
    let base = setup::resolve_profile(&args.profile, &overrides(None, None, args.sets.clone()))
        .map_err(|e| format!("bad --profile '{}' or --set: {e:#}", args.profile))?;
    let mut keys = Vec::new();
    for v in &args.vary {
        if keys.contains(&&v.key) {
            return Err(format!("--vary {}: the key is varied twice", v.key));
        }
        keys.push(&v.key);
        // Each value alone first, so that an error names the --vary it comes from.
        for value in &v.values {
            let mut sets = args.sets.clone();
            sets.push(format!("{}={value}", v.key));
            setup::resolve_profile(&args.profile, &overrides(None, None, sets)).map_err(|e| {
                format!(
                    "bad --vary '{}={}': the value '{value}': {e:#}",
                    v.key,
                    v.values.join(",")
                )
            })?;
        }
    }
    let grid = Grid {
        profile: args.profile.clone(),
        duration_s: args.duration,
        sets: args.sets.clone(),
        seeds: args
            .seeds
            .clone()
            .map_or_else(|| vec![base.experiment.seed], |s| s.0),
        controllers: args.controllers.0.clone(),
        vary: args.vary.clone(),
    };
    grid.size().map_err(|e| format!("{e:#}"))?;
    let mut points = Vec::new();
    for p in grid.points() {
        let profile = setup::resolve_profile(
            &args.profile,
            &overrides(Some(p.seed), Some(p.controller), grid.sets_of(&p)),
        )
        .map_err(|e| {
            format!(
                "{} ({}) is not a valid profile: {e:#}",
                p.name,
                grid.describe(&p)
            )
        })?;
        if profile.plant.kind != PlantKind::Sim {
            return Err(format!(
                "{}: a sweep runs the simulated trilayer only (plant.kind = \"sim\"), not a serial DAQ",
                p.name
            ));
        }
        points.push((p, profile));
    }
    Ok((grid, base, points))
}

/// `point-0001.csv`, or `.csv.zst` when the point's profile compresses its logs.
fn log_name(p: &Point, profile: &Profile) -> String {
    format!("{}.{}", p.name, profile.logging.extension())
}

/// Refuse to overwrite a user's files: an error naming the first of `names` in `dir` that
/// exists, unless `force`.
fn refuse_overwrite(dir: &Path, names: &[&str], force: bool) -> Result<()> {
    if force {
        return Ok(());
    }
    if let Some(name) = names.iter().find(|n| dir.join(n).exists()) {
        bail!(
            "{} exists: give another --out (or --log-dir), or --force to overwrite it",
            dir.join(name).display()
        );
    }
    Ok(())
}

/// Run the points on `jobs` threads, each taking the next point when it is free; points not
/// started when a stop is requested have neither summary nor error.
fn run_points(
    points: &[(Point, Profile)],
    jobs: usize,
    log_dir: Option<&Path>,
    stop: &StopFlag,
) -> Vec<PointResult> {
    let next = AtomicUsize::new(0);
    let slots: Vec<Mutex<Option<PointResult>>> = points.iter().map(|_| Mutex::new(None)).collect();
    let progress = Mutex::new(Progress::new(points.len()));
    let finished = AtomicUsize::new(0);
    let jobs = jobs.clamp(1, points.len().max(1));
    std::thread::scope(|scope| {
        for _ in 0..jobs {
            scope.spawn(|| loop {
                if stop.requested().is_some() {
                    return;
                }
                let i = next.fetch_add(1, Ordering::SeqCst);
                let Some((point, profile)) = points.get(i) else {
                    return;
                };
                let log = match log_dir {
                    Some(dir) => LogChoice::File(dir.join(log_name(point, profile))),
                    None => LogChoice::Off,
                };
                // A point's own panic is its error, not the sweep's end.
                let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                    run_point(profile, &log, stop)
                }))
                .unwrap_or_else(|_| Err(anyhow!("the run panicked")));
                let result = match outcome {
                    Ok(summary) => PointResult {
                        point: point.clone(),
                        summary: Some(summary),
                        error: None,
                    },
                    Err(e) => PointResult {
                        point: point.clone(),
                        summary: None,
                        error: Some(format!("error: {e:#}")),
                    },
                };
                let line = format!(
                    "{} {}",
                    point.name,
                    if result.completed() {
                        "done".to_string()
                    } else {
                        format!("did not complete: {}", result.stop_reason())
                    }
                );
                *slots[i].lock().unwrap_or_else(|e| e.into_inner()) = Some(result);
                finished.fetch_add(1, Ordering::SeqCst);
                progress
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .point_done(&line);
            });
        }
        // On a terminal, keep the elapsed time moving between points.
        let tty = progress.lock().map(|p| p.tty).unwrap_or(false);
        if tty {
            scope.spawn(|| {
                while finished.load(Ordering::SeqCst) < points.len() && stop.requested().is_none() {
                    std::thread::sleep(Duration::from_millis(250));
                    if let Ok(mut p) = progress.lock() {
                        p.redraw();
                    }
                }
            });
        }
    });
    progress.lock().unwrap_or_else(|e| e.into_inner()).finish();
    points
        .iter()
        .zip(slots)
        .map(|((point, _), slot)| {
            slot.into_inner()
                .unwrap_or_else(|e| e.into_inner())
                .unwrap_or_else(|| PointResult {
                    point: point.clone(),
                    summary: None,
                    error: Some("not run (the sweep was stopped)".into()),
                })
        })
        .collect()
}

/// One point: the `--batch` code path without its front end.
fn run_point(profile: &Profile, log: &LogChoice, stop: &StopFlag) -> Result<Summary> {
    let runner = setup::prepare(profile, log, Backpressure::Block, stop)?;
    setup::run(profile, runner, stop, &mut NoObserver)
}

/// Points done / total, elapsed and ETA on stderr: redrawn in place on a terminal, a plain
/// line per point otherwise.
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
            format_clock(elapsed / self.done as f64 * (self.total - self.done) as f64)
        };
        format!(
            "sweep: {} / {} points  elapsed {}  ETA {eta}",
            self.done,
            self.total,
            format_clock(elapsed)
        )
    }

    fn point_done(&mut self, line: &str) {
        self.done += 1;
        if self.tty {
            if !line.ends_with(" done") {
                eprintln!("\r\x1b[K{line}");
            }
            self.redraw();
        } else {
            eprintln!("{}  ({line})", self.status());
        }
    }

    fn redraw(&mut self) {
        if self.tty {
            eprint!("\r{}\x1b[K", self.status());
        }
    }

    fn finish(&mut self) {
        if self.tty {
            eprintln!();
        }
    }
}

/// Write sweep.json and sweep.csv (each to a temporary name first, then renamed, so that a
/// reader never sees half a file).
fn write_outputs(out: &Path, doc: &SweepDoc) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let json = serde_json::to_string_pretty(doc)? + "\n";
    for (name, text) in [("sweep.json", json), ("sweep.csv", doc.csv())] {
        write_atomically(&out.join(name), &text)?;
    }
    crate::outln!(
        "wrote {} and {}",
        out.join("sweep.json").display(),
        out.join("sweep.csv").display()
    )?;
    Ok(())
}

fn write_atomically(path: &Path, text: &str) -> Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, text).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("writing {}", path.display()))
}

fn fail_ifs(args: &SweepArgs, doc: &SweepDoc) -> ExitCode {
    let mut held = false;
    for f in &args.fail_if {
        for msg in f.check(&doc.grid, &doc.points) {
            eprintln!("ppybench: {msg}");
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
    grid: &Grid,
    base: &Profile,
    points: &[(Point, Profile)],
) -> Result<ExitCode> {
    refuse_overwrite(out, &["points.json"], args.force)?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let out_abs = std::path::absolute(out).with_context(|| format!("{}", out.display()))?;
    // A profile file by its absolute path, so that the lines run from any directory.
    let profile_arg = if Path::new(&args.profile).exists() {
        std::path::absolute(&args.profile)
            .with_context(|| args.profile.clone())?
            .display()
            .to_string()
    } else {
        args.profile.clone()
    };
    let log_dir = match &args.log_dir {
        Some(d) => Some(std::path::absolute(d).with_context(|| format!("{}", d.display()))?),
        None => None,
    };
    let exe = std::env::current_exe()
        .map(|p| p.display().to_string())
        .unwrap_or_else(|_| "ppybench".into());
    let file = PointsFile {
        version: env!("CARGO_PKG_VERSION").to_string(),
        profile: base.name.clone(),
        grid: grid.clone(),
        points: points.iter().map(|(p, _)| p.clone()).collect(),
    };
    write_atomically(
        &out.join("points.json"),
        &(serde_json::to_string_pretty(&file)? + "\n"),
    )?;
    let mut stdout = std::io::stdout().lock();
    for (p, profile) in points {
        let mut words: Vec<String> = vec![exe.clone(), "--batch".into()];
        match &log_dir {
            Some(d) => words.extend([
                "--log".into(),
                d.join(log_name(p, profile)).display().to_string(),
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
            out_abs
                .join(format!("{}.json", p.name))
                .display()
                .to_string(),
        ]);
        let line: Vec<String> = words.iter().map(|w| shell_quote(w)).collect();
        writeln!(stdout, "{}", line.join(" "))?;
    }
    stdout.flush()?;
    eprintln!(
        "ppybench: {} commands; wrote {}; after they ran: ppybench sweep --merge {}",
        points.len(),
        out.join("points.json").display(),
        shell_quote(&out.display().to_string())
    );
    Ok(ExitCode::from(exit::OK))
}

/// `--merge DIR`: the points of DIR/points.json with their summaries DIR/point-NNNN.json.
fn merge(args: &SweepArgs, dir: &Path) -> Result<ExitCode> {
    let index = dir.join("points.json");
    let text = std::fs::read_to_string(&index).with_context(|| {
        format!(
            "reading {} (written by `ppybench sweep --list --out {}`)",
            index.display(),
            dir.display()
        )
    })?;
    let file: PointsFile =
        serde_json::from_str(&text).with_context(|| format!("reading {}", index.display()))?;
    let out = args.out.clone().unwrap_or_else(|| dir.to_path_buf());
    refuse_overwrite(&out, &["sweep.json", "sweep.csv"], args.force)?;
    let mut results = Vec::new();
    let mut missing = Vec::new();
    for p in &file.points {
        let path = dir.join(format!("{}.json", p.name));
        let summary = match std::fs::read_to_string(&path) {
            Ok(text) => serde_json::from_str::<Summary>(&text)
                .with_context(|| format!("reading {}", path.display())),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                missing.push(path.display().to_string());
                results.push(PointResult {
                    point: p.clone(),
                    summary: None,
                    error: Some(format!("missing: no {}.json", p.name)),
                });
                continue;
            }
            Err(e) => Err(anyhow!(e)).with_context(|| format!("reading {}", path.display())),
        };
        let summary = match summary {
            Ok(s) => s,
            // A file cut short (a task killed while writing) is as good as missing.
            Err(e) if args.allow_missing => {
                missing.push(path.display().to_string());
                results.push(PointResult {
                    point: p.clone(),
                    summary: None,
                    error: Some(format!("unreadable: {e:#}")),
                });
                continue;
            }
            Err(e) => return Err(e),
        };
        if summary.seed != p.seed || summary.controller != p.controller.as_str() {
            bail!(
                "{} is of seed {} and controller {}, but {} says point {} is seed {} and {}: \
                 is it from another sweep?",
                path.display(),
                summary.seed,
                summary.controller,
                index.display(),
                p.name,
                p.seed,
                p.controller.as_str()
            );
        }
        results.push(PointResult {
            point: p.clone(),
            summary: Some(summary),
            error: None,
        });
    }
    if !missing.is_empty() {
        for m in &missing {
            eprintln!("ppybench: missing point summary: {m}");
        }
        if !args.allow_missing {
            bail!(
                "{} of {} point summaries are missing (listed above): run their lines of the \
                 list again, or merge the rest with --allow-missing",
                missing.len(),
                file.points.len()
            );
        }
    }
    let doc = SweepDoc::new(file.profile, file.grid, results, None);
    crate::out!("{}", doc.table())?;
    write_outputs(&out, &doc)?;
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
