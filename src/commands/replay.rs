//! `ppybench replay FILE.csv`: a logged run back through the TUI's panes, or headless
//! (`--batch`) with its e_a / e_m table recomputed by the same code as a live run; with
//! `--reestimate`, the estimator run again over the logged data with other settings.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use crossterm::event::KeyCode;
use serde::Serialize;

use crate::control::Estimate;
use crate::experiment::log::{LogReader, Record};
use crate::experiment::pacer::Speed;
use crate::experiment::replay::{
    estimator_set, footer_summary, log_info, log_profile, stop_reason, with_sets, Recompute,
    Reestimator,
};
use crate::experiment::runner::{Observer, StopFlag};
use crate::experiment::summary::Summary;
use crate::experiment::Profile;
use crate::tui::app::App;
use crate::tui::feed::{lock, new_feed, Feed, FeedObserver};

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
        eprintln!("ppybench: error: {msg}");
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
            eprintln!("ppybench: error: {msg}");
            return Ok(ExitCode::from(crate::outcome::exit::BAD_ARGS));
        }
    }
    if args.batch || !std::io::stdout().is_terminal() {
        batch(&args)
    } else {
        interactive(&args)
    }
}

fn open(path: &Path, lenient: bool) -> Result<(LogReader, Profile)> {
    let reader = LogReader::open(path, lenient)?;
    let profile = log_profile(reader.header()).with_context(|| path.display().to_string())?;
    Ok((reader, profile))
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
    let (mut reader, profile) = open(&args.file, args.lenient)?;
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
        eprintln!("ppybench: warning: {w}");
    }
    if reader.skipped_rows() > 0 {
        eprintln!(
            "ppybench: skipped {} bad rows (--lenient)",
            reader.skipped_rows()
        );
    }
    let summary = re.finish(stop_reason(&reader), wall.elapsed().as_secs_f64());
    crate::out!("{}", summary.table())?;
    let matches = footer_summary(&reader).map(|own| own.checkpoints == summary.checkpoints);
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
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)?;
        }
        std::fs::write(path, serde_json::to_string_pretty(&out)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(ExitCode::SUCCESS)
}

/// Playback settings shared between the keys (UI thread) and the player thread.
#[derive(Debug, Clone)]
struct Control {
    paused: bool,
    speed: Speed,
    /// Seek request: a plant time to go to, s.
    seek: Option<f64>,
    quit: bool,
    /// When the log was recorded (its header's UTC start; the status line has the rest).
    recorded: String,
    /// Where the player is, s of plant time, and the end of the log if known.
    at_s: f64,
    end_s: Option<f64>,
}

const SPEEDS: &[Speed] = &[
    Speed::Factor(1.0),
    Speed::Factor(10.0),
    Speed::Factor(100.0),
    Speed::Factor(1000.0),
    Speed::Max,
];

fn speed_name(s: Speed) -> String {
    match s {
        Speed::Factor(f) => format!("{f}×"),
        Speed::Max => "max".into(),
    }
}

pub const REPLAY_KEYS: &[(&str, &str)] = &[
    ("p", "play / pause"),
    ("s / S", "next / previous speed (1×, 10×, 100×, 1000×, max)"),
    ("← / →", "back / forward one minute"),
    ("PgUp / PgDn", "back / forward ten minutes"),
    ("Home / End", "start / end of the log"),
    ("0 … 9", "jump to checkpoint n (t = n × 30 min)"),
];

fn interactive(args: &ReplayArgs) -> Result<ExitCode> {
    let (reader, profile) = open(&args.file, args.lenient)?;
    let header = reader.header().clone();
    let info = log_info(&header, &profile, &args.file);
    let feed = new_feed(info.clone());
    let speed: Speed = args.speed.parse()?;
    let control = Arc::new(Mutex::new(Control {
        paused: false,
        speed,
        seek: None,
        quit: false,
        recorded: header
            .started_utc
            .format("recorded %Y-%m-%d %H:%M:%S UTC")
            .to_string(),
        at_s: 0.0,
        end_s: None,
    }));
    let every = profile.experiment.checkpoint_every_s;
    let reest_label = reestimator(args, &profile, info.h)?.map(|(_, l)| l);
    let player = {
        let (feed, control) = (feed.clone(), control.clone());
        let path = args.file.clone();
        let (lenient, sets) = (args.lenient, args.sets.clone());
        let reest_label = reest_label.clone();
        std::thread::Builder::new()
            .name("replay".into())
            .spawn(move || play(&path, lenient, reest_label, &sets, &feed, &control))?
    };
    let mut app = App::new(!args.no_braille);
    let stop = StopFlag::default();
    crate::outcome::install_signal_handlers(&stop)?;
    let ui_control = control.clone();
    let ui_feed = feed.clone();
    let step = |c: &mut Control, by: f64| c.seek = Some((c.at_s + by).max(0.0));
    let ui = crate::tui::ui_loop(
        &feed,
        &mut app,
        args.fps,
        REPLAY_KEYS,
        |key, _app| {
            let mut c = ui_control.lock().unwrap_or_else(|p| p.into_inner());
            match key {
                KeyCode::Char('p') => c.paused = !c.paused,
                KeyCode::Char('s') | KeyCode::Char('S') => {
                    let i = SPEEDS.iter().position(|s| *s == c.speed).unwrap_or(1);
                    let n = SPEEDS.len();
                    let j = if key == KeyCode::Char('s') {
                        (i + 1) % n
                    } else {
                        (i + n - 1) % n
                    };
                    c.speed = SPEEDS[j];
                }
                KeyCode::Left => step(&mut c, -60.0),
                KeyCode::Right => step(&mut c, 60.0),
                KeyCode::PageUp => step(&mut c, -600.0),
                KeyCode::PageDown => step(&mut c, 600.0),
                KeyCode::Home => c.seek = Some(0.0),
                KeyCode::End => c.seek = Some(f64::INFINITY),
                KeyCode::Char(d @ '0'..='9') => {
                    c.seek = Some(f64::from(d as u8 - b'0') * every);
                }
                _ => {}
            }
            lock(&ui_feed).mode_line = mode_line(&c, reest_label.as_deref());
            false
        },
        &stop,
    );
    control.lock().unwrap_or_else(|p| p.into_inner()).quit = true;
    let played = player
        .join()
        .map_err(|_| anyhow::anyhow!("the replay thread panicked"))?;
    ui?;
    let summary = played?;
    if let Some(s) = summary {
        crate::out!("{}", s.table())?;
    }
    Ok(ExitCode::SUCCESS)
}

fn mode_line(c: &Control, reest: Option<&str>) -> String {
    format!(
        " REPLAY {}  {}  speed {}  at {}{}{}   (? for keys)",
        if c.paused { "paused" } else { "playing" },
        c.recorded,
        speed_name(c.speed),
        crate::units::format_clock(c.at_s),
        c.end_s
            .map(|e| format!(" / {}", crate::units::format_clock(e)))
            .unwrap_or_default(),
        reest.map(|l| format!("   {l}")).unwrap_or_default()
    )
}

/// The player thread: reads the log, recomputes the figures and feeds the panes at the
/// chosen speed; seeks by reading (forward) or reopening (backward) the file, with the
/// metrics recomputed from the start so checkpoints stay exact.
fn play(
    path: &Path,
    lenient: bool,
    reestimate: Option<String>,
    sets: &[String],
    feed: &Feed,
    control: &Arc<Mutex<Control>>,
) -> Result<Option<Summary>> {
    let get = || control.lock().unwrap_or_else(|p| p.into_inner()).clone();
    'reopen: loop {
        let (mut reader, profile) = open(path, lenient)?;
        let info = log_info(reader.header(), &profile, path);
        let h = info.h;
        let mut re = Recompute::new(info, &profile)?;
        let mut reest = if reestimate.is_some() {
            let p = with_sets(&profile, sets)?;
            Some(Reestimator::new(
                &p.controller.estimator,
                h,
                p.experiment.output_filter_hz,
            ))
        } else {
            None
        };
        let mut observer = FeedObserver::new(feed.clone());
        observer.clear();
        let mut target: Option<f64> = get().seek.take();
        control.lock().unwrap_or_else(|p| p.into_inner()).seek = None;
        let mut anchor: Option<(Instant, f64, Speed)> = None;
        let mut k = 0u64;
        let mut t_now = 0.0;
        let mut reported = 0;
        loop {
            // Check the controls every 64 samples (and always while paused).
            if k % 64 == 0 {
                let c = get();
                if c.quit {
                    return Ok(None);
                }
                if let Some(to) = c.seek {
                    control.lock().unwrap_or_else(|p| p.into_inner()).seek = None;
                    if to < t_now {
                        let mut cc = control.lock().unwrap_or_else(|p| p.into_inner());
                        cc.seek = Some(to);
                        continue 'reopen;
                    }
                    target = Some(to);
                    anchor = None;
                }
                if c.paused && target.is_none() {
                    std::thread::sleep(Duration::from_millis(20));
                    anchor = None;
                    continue;
                }
                let fast_forward = target.is_some_and(|to| t_now < to);
                if !fast_forward {
                    target = None;
                    if let Speed::Factor(f) = c.speed {
                        match anchor {
                            Some((wall, plant, s)) if s == c.speed => {
                                let ahead = Duration::try_from_secs_f64((t_now - plant) / f)
                                    .unwrap_or(Duration::ZERO);
                                let now = Instant::now();
                                let nap_max = Duration::from_millis(20);
                                let due = wall.checked_add(ahead).unwrap_or(now + nap_max);
                                if due > now {
                                    // Short naps: quit, pause and speed keys stay responsive.
                                    let nap = (due - now).min(nap_max);
                                    std::thread::sleep(nap);
                                    continue;
                                }
                            }
                            _ => anchor = Some((Instant::now(), t_now, c.speed)),
                        }
                    }
                }
                let line = {
                    let mut cc = control.lock().unwrap_or_else(|p| p.into_inner());
                    cc.at_s = t_now;
                    mode_line(&cc, reestimate.as_deref())
                };
                lock(feed).mode_line = line;
            }
            let Some(rec) = reader.next_record()? else {
                break;
            };
            k += 1;
            t_now = rec.t_s;
            let live = re.push(&rec);
            let second = reest.as_mut().map(|r| r.push(&rec));
            // Fed while seeking too (cheap: one lock per 10 ms bucket), so the panes show the
            // window that leads up to wherever the seek ends, including the end of the log.
            observer.sample(&rec, &|| live);
            if let Some(e) = second {
                if k % 64 == 0 {
                    let label = reestimate.clone().unwrap_or_default();
                    lock(feed).reestimate = Some((label, e));
                }
            }
            while reported < re.metrics().checkpoints().len() {
                observer.checkpoint(&re.metrics().checkpoints()[reported]);
                reported += 1;
            }
        }
        let summary = re.finish(stop_reason(&reader), 0.0);
        for cp in &re.metrics().checkpoints()[reported..] {
            observer.checkpoint(cp);
        }
        {
            let mut c = control.lock().unwrap_or_else(|p| p.into_inner());
            c.end_s = Some(t_now);
            c.at_s = t_now;
        }
        lock(feed).summary = Some(summary.clone());
        // Stay at the end until the user quits or seeks back.
        loop {
            let c = get();
            if c.quit {
                return Ok(Some(summary));
            }
            if c.seek.is_some_and(|to| to < t_now) {
                continue 'reopen;
            }
            std::thread::sleep(Duration::from_millis(30));
        }
    }
}
