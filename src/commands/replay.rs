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
use crate::experiment::log::Record;
use crate::experiment::pacer::Speed;
use crate::experiment::replay::{
    estimator_set, footer_summary, log_info, open_log, same_checkpoints, with_sets, Recompute,
    Reestimator,
};
use crate::experiment::runner::StopFlag;
use crate::experiment::summary::Summary;
use crate::experiment::Profile;

use super::run::parse_fps;

#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// A log written by ppybench (any plant, any controller).
    #[arg(value_name = "FILE.csv")]
    pub file: PathBuf,
    /// Playback speed: 1, 10, 100, 1000 (times real time) or max.
    #[arg(long, default_value = "10", value_name = "N|max")]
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
    /// Estimator settings for --reestimate, e.g. --set estimator.beta=0.1 (repeatable; any
    /// other key is refused).
    #[arg(
        long = "set",
        value_name = "estimator.KEY=VALUE",
        requires = "reestimate"
    )]
    pub sets: Vec<String>,
    /// Skip and count bad rows instead of stopping at the first one.
    #[arg(long)]
    pub lenient: bool,
    /// TUI frame rate limit, frames per second (0.1 to 240).
    #[arg(long, default_value_t = 30.0, value_name = "FPS", value_parser = parse_fps, allow_hyphen_values = true)]
    pub fps: f64,
    /// TUI: dots instead of Braille.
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
        crate::errln!("ppybench: error: {msg}");
        return Ok(ExitCode::from(crate::outcome::exit::BAD_ARGS));
    }
    if let Some(summary) = &args.summary {
        use super::outputs::{check, Kind, Output};
        let output = Output {
            option: "--summary",
            path: summary,
            kind: Kind::Json,
        };
        if let Err(msg) = check(&[("log", &args.file)], &[output], false) {
            crate::errln!("ppybench: error: {msg}");
            return Ok(ExitCode::from(crate::outcome::exit::BAD_ARGS));
        }
    }
    if args.batch || !std::io::stdout().is_terminal() {
        batch(&args)
    } else {
        interactive(&args)
    }
}

fn reestimator(
    args: &ReplayArgs,
    profile: &Profile,
    h: f64,
) -> Result<Option<(Reestimator, String)>> {
    if !args.reestimate {
        return Ok(None);
    }
    let p = with_sets(profile, &args.sets)?;
    let label = if args.sets.is_empty() {
        "re-estimated (log's settings)".to_string()
    } else {
        format!("re-estimated ({})", args.sets.join(", "))
    };
    Ok(Some((
        Reestimator::new(&p.controller.estimator, h, p.experiment.output_filter_hz),
        label,
    )))
}

fn batch(args: &ReplayArgs) -> Result<ExitCode> {
    let wall = Instant::now();
    let (mut reader, profile) = open_log(&args.file, args.lenient)?;
    let info = log_info(reader.header(), &profile, &args.file);
    let h = info.h;
    let mut re = Recompute::new(info, &profile)?;
    let mut reest = reestimator(args, &profile, h)?;
    let mut pairs = Vec::new();
    let every = profile.experiment.checkpoint_every_s;
    let mut next_pair_t = 0.0;
    let mut last: Option<(Record, Estimate)> = None;
    while let Some(rec) = reader.next_record()? {
        re.push(&rec);
        if let Some((r, _)) = &mut reest {
            let e = r.push(&rec);
            if rec.t_s + 0.5 * h >= next_pair_t {
                pairs.push(EstimatePair {
                    t_h: rec.t_s / 3600.0,
                    logged: rec.theta,
                    reestimated: e.theta,
                });
                next_pair_t += every;
            }
            last = Some((rec, e));
        }
    }
    if let Some((rec, e)) = last {
        if pairs.last().is_none_or(|p| p.t_h < rec.t_s / 3600.0) {
            pairs.push(EstimatePair {
                t_h: rec.t_s / 3600.0,
                logged: rec.theta,
                reestimated: e.theta,
            });
        }
    }
    for w in reader.warnings() {
        crate::errln!("ppybench: warning: {w}");
    }
    if reader.skipped_rows() > 0 {
        crate::errln!(
            "ppybench: skipped {} bad rows (--lenient)",
            reader.skipped_rows()
        );
    }
    let summary = re.finish(&reader, wall.elapsed().as_secs_f64());
    crate::out!("{}", summary.table())?;
    let matches =
        footer_summary(&reader).map(|own| same_checkpoints(&own.checkpoints, &summary.checkpoints));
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
    let (reader, profile) = open_log(&args.file, args.lenient)?;
    let header = reader.header().clone();
    let info = log_info(&header, &profile, &args.file);
    let speed: Speed = args.speed.parse()?;
    let reestimate = reestimator(args, &profile, info.h)?.map(|(_, label)| label);
    let stop = StopFlag::default();
    crate::outcome::install_signal_handlers(&stop)?;
    let replay = crate::tui::replay::Replay {
        path: args.file.clone(),
        lenient: args.lenient,
        header,
        profile,
        speed,
        reestimate,
        sets: args.sets.clone(),
    };
    let summary = crate::tui::play(replay, !args.no_braille, args.fps, &stop)?;
    if let Some(s) = summary {
        crate::out!("{}", s.table())?;
    }
    Ok(ExitCode::SUCCESS)
}
