//! `ppybench replay FILE.csv`: a logged run back through the TUI's panes (the player is the
//! TUI's replay mode, [`crate::tui::replay`]), or headless (`--batch`) with its e_a / e_m
//! table recomputed by the same code as a live run; with `--reestimate`, the estimator run
//! again over the logged data with other settings.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Result;
use serde::Serialize;

use crate::control::Estimate;
use crate::experiment::log::{LogReader, Record};
use crate::experiment::pacer::{Speed, WallClock};
use crate::experiment::replay::{
    estimator_set, footer_summary, open_log, same_checkpoints, short_estimator_note, with_sets,
    PlaySink, Player, Source,
};
use crate::experiment::runner::Live;
use crate::experiment::summary::Summary;
use crate::experiment::Profile;
use crate::outcome::{self, as_bad_input, bad_input};

use super::run::parse_fps;

#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// A log written by ppybench (any plant, any controller).
    #[arg(value_name = "FILE.csv")]
    pub file: PathBuf,
    /// Playback speed: N times real time, 0.001 to 1e6 (1, 10, 100, 1000 are the TUI's
    /// steps), or max (the TUI; --batch reads as fast as it can).
    #[arg(long, default_value = "10", value_name = "N|max", value_parser = super::run::parse_speed, allow_hyphen_values = true)]
    pub speed: String,
    /// Headless: recompute the e_a / e_m table and print it (no terminal needed).
    #[arg(long)]
    pub batch: bool,
    /// With --batch: write the recomputed summary as JSON to this file.
    #[arg(long, value_name = "FILE.json")]
    pub summary: Option<PathBuf>,
    /// Run the estimator again over the logged voltage and output and show both estimates.
    #[arg(long)]
    pub reestimate: bool,
    /// Estimator settings for --reestimate, e.g. --set controller.estimator.beta=0.1
    /// (repeatable; any other key is refused).
    #[arg(
        long = "set",
        value_name = "controller.estimator.KEY=VALUE",
        requires = "reestimate"
    )]
    pub sets: Vec<String>,
    /// Skip and count bad rows instead of stopping at the first one.
    #[arg(long)]
    pub lenient: bool,
    /// TUI frame rate limit, frames per second (0.1 to 240).
    #[arg(long, default_value_t = 30.0, value_name = "FPS", value_parser = parse_fps, allow_hyphen_values = true)]
    pub fps: f64,
    /// TUI: draw charts with block characters instead of Braille (for fonts without Braille).
    #[arg(long)]
    pub no_braille: bool,
}

/// Logged and re-estimated θ at one time of the log.
#[derive(Debug, Clone, Serialize)]
pub struct EstimatePair {
    pub t_h: f64,
    pub logged: [f64; 4],
    pub reestimated: [f64; 4],
}

#[derive(Debug, Serialize)]
struct BatchOutput<'a> {
    #[serde(flatten)]
    summary: &'a Summary,
    /// Whether every checkpoint equals the one the run wrote into its own footer.
    matches_run_summary: Option<bool>,
    skipped_rows: u64,
    warnings: &'a [String],
    #[serde(skip_serializing_if = "Vec::is_empty")]
    reestimate: Vec<EstimatePair>,
}

pub fn run(args: ReplayArgs) -> Result<ExitCode> {
    if let Some(Err(msg)) = args
        .sets
        .iter()
        .map(|s| estimator_set(s))
        .find(Result::is_err)
    {
        return Err(bad_input(msg));
    }
    for note in args.sets.iter().filter_map(|s| short_estimator_note(s)) {
        crate::errln!("{note}");
    }
    if let Some(summary) = &args.summary {
        use super::outputs::{check, Kind, Output};
        let output = Output {
            option: "--summary",
            path: summary,
            kind: Kind::Json,
        };
        check(&[("log", &args.file)], &[output], false).map_err(bad_input)?;
    }
    if args.batch || !std::io::stdout().is_terminal() {
        batch(&args)
    } else {
        interactive(&args)
    }
}

/// With `--reestimate`: its estimator `--set`s, checked against the log's profile, and the
/// second estimate's label.
fn reestimate(args: &ReplayArgs, profile: &Profile) -> Result<Option<(Vec<String>, String)>> {
    if !args.reestimate {
        return Ok(None);
    }
    with_sets(profile, &args.sets).map_err(as_bad_input)?;
    let label = if args.sets.is_empty() {
        "re-estimated (log's settings)".to_string()
    } else {
        format!("re-estimated ({})", args.sets.join(", "))
    };
    Ok(Some((args.sets.clone(), label)))
}

/// The log opened for the player (its errors are bad input: exit 2).
fn open(args: &ReplayArgs) -> Result<(LogReader, Profile)> {
    open_log(&args.file, args.lenient).map_err(as_bad_input)
}

/// The player's source, and the second estimate's label.
fn source(args: &ReplayArgs, profile: &Profile) -> Result<(Source, Option<String>)> {
    let (sets, label) = reestimate(args, profile)?.unzip();
    let source = Source {
        path: args.file.clone(),
        lenient: args.lenient,
        reestimate: sets,
    };
    Ok((source, label))
}

/// The logged and re-estimated θ once per checkpoint spacing, and at the last sample.
struct Pairs {
    h: f64,
    every: f64,
    next_t: f64,
    pairs: Vec<EstimatePair>,
    last: Option<(Record, Estimate)>,
}

impl PlaySink for Pairs {
    fn sample(&mut self, _k: u64, rec: &Record, _: &dyn Fn() -> Live, second: Option<Estimate>) {
        let Some(e) = second else {
            return;
        };
        if rec.t_s + 0.5 * self.h >= self.next_t {
            self.pairs.push(EstimatePair {
                t_h: rec.t_s / 3600.0,
                logged: rec.theta,
                reestimated: e.theta,
            });
            self.next_t += self.every;
        }
        self.last = Some((*rec, e));
    }
}

impl Pairs {
    fn finish(mut self) -> Vec<EstimatePair> {
        if let Some((rec, e)) = self.last {
            if self.pairs.last().is_none_or(|p| p.t_h < rec.t_s / 3600.0) {
                self.pairs.push(EstimatePair {
                    t_h: rec.t_s / 3600.0,
                    logged: rec.theta,
                    reestimated: e.theta,
                });
            }
        }
        self.pairs
    }
}

/// `replay --batch`: it does not poll the stop flag (it reads and counts, nothing is powered),
/// so a signal ends it through the process rules' watcher, with the signal's code.
fn batch(args: &ReplayArgs) -> Result<ExitCode> {
    let wall = Instant::now();
    let mut log = open(args)?;
    // Headless, the log is read straight through: its rows parse on every core.
    log.0.read_in_parallel()?;
    let (source, _) = source(args, &log.1)?;
    let mut pairs = Pairs {
        h: 1.0 / log.0.header().sample_rate_hz,
        every: log.1.experiment.checkpoint_every_s,
        next_t: 0.0,
        pairs: Vec::new(),
        last: None,
    };
    let mut player = Player::new(source, log, Speed::Max, WallClock)?;
    // A bad row found while replaying is 1, as the run it describes would be (docs/usage.md, Exit codes).
    let mut summary = player.play_to_end(&mut pairs)?;
    summary.wall_s = wall.elapsed().as_secs_f64();
    let pairs = pairs.finish();
    let reader = player.reader();
    for w in reader.warnings() {
        crate::errln!("ppybench: warning: {w}");
    }
    if reader.skipped_rows() > 0 {
        crate::errln!(
            "ppybench: skipped {} bad rows (--lenient)",
            reader.skipped_rows()
        );
    }
    // Its names come from the log's header, which may hold anything.
    crate::out!("{}", crate::config::printable_lines(&summary.table()))?;
    let matches =
        footer_summary(reader).map(|own| same_checkpoints(&own.checkpoints, &summary.checkpoints));
    match matches {
        Some(true) => crate::outln!(
            "recomputed checkpoints equal the run's own summary ({} checkpoints)",
            summary.checkpoints.len()
        )?,
        Some(false) => {
            crate::outln!("WARNING: recomputed checkpoints differ from the run's own summary")?
        }
        None => crate::outln!("(the log holds no summary of its own to compare with)")?,
    }
    if !pairs.is_empty() {
        crate::outln!(
            "{:>7}  {:>40}  {:>40}",
            "t [h]",
            "logged a1 a2 b1 b2",
            "re-estimated a1 a2 b1 b2"
        )?;
        for p in &pairs {
            let f = |t: &[f64; 4]| {
                t.iter()
                    .map(|x| format!("{x:>9.4}"))
                    .collect::<Vec<_>>()
                    .join(" ")
            };
            crate::outln!("{:>7.3}  {}  {}", p.t_h, f(&p.logged), f(&p.reestimated))?;
        }
    }
    if let Some(path) = &args.summary {
        let out = BatchOutput {
            summary: &summary,
            matches_run_summary: matches,
            skipped_rows: reader.skipped_rows(),
            warnings: reader.warnings(),
            reestimate: pairs,
        };
        let text = serde_json::to_string_pretty(&out)? + "\n";
        crate::output::write_whole("--summary", path, true, text.as_bytes())?;
    }
    Ok(ExitCode::SUCCESS)
}

fn interactive(args: &ReplayArgs) -> Result<ExitCode> {
    let log = open(args)?;
    let speed: Speed = args
        .speed
        .parse()
        .map_err(|e| bad_input(format!("--speed {}: {e:#}", args.speed)))?;
    let (source, label) = source(args, &log.1)?;
    // The player owns the terminal (a hang-up ends it when the terminal goes), and polls the
    // stop flag: a signal closes it with the signal's code, as a live run's screen.
    outcome::tui_owns_terminal();
    let stop = outcome::stop_flag();
    let replay = crate::tui::replay::Replay {
        source,
        log,
        speed,
        label,
    };
    let summary = crate::tui::play(replay, !args.no_braille, args.fps, &stop)?;
    if let Some(s) = summary {
        crate::out!("{}", crate::config::printable_lines(&s.table()))?;
    }
    Ok(ExitCode::from(outcome::exit_code(
        stop.requested(),
        true,
        false,
    )))
}
