//! Replay's player, the TUI's second mode: a thread reads the log, recomputes the figures with
//! the same code as a live run and feeds the panes at the chosen speed, while the keys
//! (pause, speed, seeks) reach it through a shared `Control`. The mode line says where the
//! player is; `commands::replay` only checks the arguments and calls [`super::play`].

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use anyhow::Result;
use chrono::{DateTime, Utc};
use crossterm::event::KeyCode;

use super::action::{Action, ModeText};
use crate::experiment::log::LogHeader;
use crate::experiment::pacer::Speed;
use crate::experiment::replay::{log_info, open_log, with_sets, Recompute, Reestimator};
use crate::experiment::runner::Observer;
use crate::experiment::summary::Summary;
use crate::experiment::Profile;
use crate::session::feed::{lock, new_feed, Feed, FeedObserver};
use crate::units::{format_duration, DurationStyle};

/// The player's keys (the `?` help lists them before the common ones).
pub const REPLAY_KEYS: &[(&str, &str)] = &[
    ("q, Esc, Ctrl-C", "quit the player"),
    ("p", "play / pause"),
    ("s / S", "next / previous speed (1×, 10×, 100×, 1000×, max)"),
    ("← / →", "back / forward one minute"),
    ("PgUp / PgDn", "back / forward ten minutes"),
    ("Home / End", "start / end of the log"),
    ("0 … 9", "jump to checkpoint n (t = n × checkpoint spacing)"),
];

const SPEEDS: &[Speed] = &[
    Speed::Factor(1.0),
    Speed::Factor(10.0),
    Speed::Factor(100.0),
    Speed::Factor(1000.0),
    Speed::Max,
];

/// A log to play back, and how (what `ppybench replay` was given).
pub struct Replay {
    pub path: PathBuf,
    pub lenient: bool,
    /// The log's header and the profile it records, as the command opened them.
    pub header: LogHeader,
    pub profile: Profile,
    pub speed: Speed,
    /// With `--reestimate`: the second estimate's label (None: no second estimate).
    pub reestimate: Option<String>,
    /// Estimator settings for the second estimate (`--set estimator.KEY=VALUE`).
    pub sets: Vec<String>,
}

/// Playback settings shared between the keys (UI thread) and the player thread.
#[derive(Debug, Clone)]
struct Control {
    paused: bool,
    speed: Speed,
    /// Seek request: a plant time to go to, s.
    seek: Option<f64>,
    /// A seek under way: from and to, s of plant time (to: infinite for the end).
    seeking: Option<(f64, f64)>,
    /// The planned length of the logged run, s (how far the end is before it is reached).
    planned_s: Option<f64>,
    quit: bool,
    /// When the log was recorded (its header's UTC start; the status line has the rest).
    recorded: String,
    /// Where the player is, s of plant time, and the end of the log if known.
    at_s: f64,
    end_s: Option<f64>,
    /// Why the logged run ended, once the player is at the end.
    at_end: Option<String>,
}

type Handle = Arc<Mutex<Control>>;

fn control(c: &Handle) -> MutexGuard<'_, Control> {
    c.lock().unwrap_or_else(|p| p.into_inner())
}

/// The replay mode's side of the screen: its keys act on the player, its line shows it.
pub struct Player {
    control: Handle,
    /// Checkpoint spacing, s (the digit keys jump to checkpoints).
    every_s: f64,
    reestimate: Option<String>,
}

impl Player {
    /// A player at the start of a log recorded at `started_utc`, playing at `speed`;
    /// checkpoints every `every_s`; `reestimate` labels a second estimate. [`start`] starts the
    /// thread that plays it.
    pub fn new(
        started_utc: DateTime<Utc>,
        speed: Speed,
        every_s: f64,
        reestimate: Option<String>,
    ) -> Player {
        let control = Control {
            paused: false,
            speed,
            seek: None,
            seeking: None,
            planned_s: None,
            quit: false,
            recorded: started_utc
                .format("recorded %Y-%m-%d %H:%M:%S UTC")
                .to_string(),
            at_s: 0.0,
            end_s: None,
            at_end: None,
        };
        Player {
            control: Arc::new(Mutex::new(control)),
            every_s,
            reestimate,
        }
    }

    /// A key for the player: `Some` if it is one of [`REPLAY_KEYS`].
    pub fn on_key(&mut self, key: KeyCode) -> Option<Action> {
        let mut c = control(&self.control);
        let step = |c: &mut Control, by: f64| c.seek = Some((c.at_s + by).max(0.0));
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
                c.seek = Some(f64::from(d as u8 - b'0') * self.every_s);
            }
            _ => return None,
        }
        Some(Action::None)
    }

    /// ` REPLAY playing  recorded …  speed 10×  at 1:00.0 / 4:00.0   (? for keys)`; while a
    /// seek is under way, `seeking → 2:00:00.0 (35 %)` instead of playing or paused. A narrow
    /// screen leaves out the recording time first, then the second estimate's label.
    pub fn line(&self) -> ModeText {
        let c = control(&self.control);
        let state = match c.seeking {
            Some((from, to)) => {
                let to_s = if to.is_finite() {
                    Some(to)
                } else {
                    c.end_s.or(c.planned_s)
                };
                let target = if to.is_finite() {
                    format_duration(to, DurationStyle::Clock)
                } else {
                    "the end".into()
                };
                let pct = to_s
                    .filter(|&t| t > from)
                    .map(|t| {
                        format!(
                            " ({:.0} %)",
                            (100.0 * (c.at_s - from) / (t - from)).clamp(0.0, 99.0)
                        )
                    })
                    .unwrap_or_default();
                format!("seeking → {target}{pct}")
            }
            None if c.paused => "paused".into(),
            None => "playing".into(),
        };
        let mut pieces = vec![
            (0, format!(" REPLAY {state}")),
            (5, format!("  {}", c.recorded)),
            (2, format!("  speed {}", speed_name(c.speed))),
            (
                1,
                format!(
                    "  at {}{}",
                    format_duration(c.at_s, DurationStyle::Clock),
                    c.end_s
                        .map(|e| format!(" / {}", format_duration(e, DurationStyle::Clock)))
                        .unwrap_or_default()
                ),
            ),
        ];
        if let Some(why) = &c.at_end {
            pieces.push((1, format!("  log ended: {why}")));
        }
        if let Some(l) = self.reestimate.as_deref() {
            pieces.push((4, format!("   {l}")));
        }
        pieces.push((3, "   (? for keys)".into()));
        ModeText(pieces)
    }
}

fn speed_name(s: Speed) -> String {
    match s {
        Speed::Factor(f) => format!("{f}×"),
        Speed::Max => "max".into(),
    }
}

/// A log being played: the thread that reads it and feeds the screen, until [`Playing::finish`].
pub struct Playing {
    ctl: Handle,
    thread: std::thread::JoinHandle<Result<Option<Summary>>>,
}

/// Start playing `replay`: the feed the screen draws, the [`Player`] its replay mode steers
/// with keys, and the playing thread.
pub fn start(replay: Replay) -> Result<(Feed, Player, Playing)> {
    let info = log_info(&replay.header, &replay.profile, &replay.path);
    let feed = new_feed(info);
    let player = Player::new(
        replay.header.started_utc,
        replay.speed,
        replay.profile.experiment.checkpoint_every_s,
        replay.reestimate.clone(),
    );
    let ctl = player.control.clone();
    control(&ctl).planned_s = Some(replay.profile.experiment.duration_s);
    let thread = {
        let (feed, ctl) = (feed.clone(), ctl.clone());
        let (path, lenient, sets) = (replay.path.clone(), replay.lenient, replay.sets.clone());
        let label = replay.reestimate;
        std::thread::Builder::new()
            .name("replay".into())
            .spawn(move || play(&path, lenient, label, &sets, &feed, &ctl))?
    };
    Ok((feed, player, Playing { ctl, thread }))
}

impl Playing {
    /// Stop playing and wait for the thread: the recomputed summary if it got to the end of
    /// the log.
    pub fn finish(self) -> Result<Option<Summary>> {
        control(&self.ctl).quit = true;
        self.thread
            .join()
            .map_err(|_| anyhow::anyhow!("the replay thread panicked"))?
    }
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
    ctl: &Handle,
) -> Result<Option<Summary>> {
    let get = || control(ctl).clone();
    'reopen: loop {
        let (mut reader, profile) = open_log(path, lenient)?;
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
        {
            let mut c = control(ctl);
            c.seek = None;
            c.seeking = target.map(|to| (0.0, to));
            c.at_end = None;
        }
        let mut anchor: Option<(Instant, f64, Speed)> = None;
        // The pace achieved since the last change of speed, seek or pause: (wall, samples).
        let mut pace: Option<(Instant, u64)> = None;
        let mut achieved_hz = 0.0;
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
                    control(ctl).seek = None;
                    if to < t_now {
                        control(ctl).seek = Some(to);
                        continue 'reopen;
                    }
                    target = Some(to);
                    control(ctl).seeking = Some((t_now, to));
                    anchor = None;
                }
                if c.paused && target.is_none() {
                    std::thread::sleep(Duration::from_millis(20));
                    anchor = None;
                    pace = None;
                    achieved_hz = 0.0;
                    continue;
                }
                let fast_forward = target.is_some_and(|to| t_now < to);
                if !fast_forward {
                    if target.take().is_some() {
                        control(ctl).seeking = None;
                    }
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
                            _ => {
                                anchor = Some((Instant::now(), t_now, c.speed));
                                pace = None;
                            }
                        }
                    }
                    match pace {
                        Some((wall, k0)) => {
                            let dt = wall.elapsed().as_secs_f64();
                            if dt >= 0.25 {
                                achieved_hz = (k - k0) as f64 / dt;
                            }
                            if dt >= 2.0 {
                                pace = Some((Instant::now(), k));
                            }
                        }
                        None => pace = Some((Instant::now(), k)),
                    }
                } else {
                    pace = None;
                    achieved_hz = 0.0;
                }
                control(ctl).at_s = t_now;
            }
            let Some(rec) = reader.next_record()? else {
                break;
            };
            k += 1;
            t_now = rec.t_s;
            let mut live = re.push(&rec);
            live.timing.achieved_hz = achieved_hz;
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
        let summary = re.finish(&reader, 0.0);
        for cp in &re.metrics().checkpoints()[reported..] {
            observer.checkpoint(cp);
        }
        {
            let mut c = control(ctl);
            c.end_s = Some(t_now);
            c.at_s = t_now;
            c.seeking = None;
            c.at_end = Some(summary.stop_reason.to_string());
        }
        lock(feed).ended = Some(summary.stop_reason.clone());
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_seek_under_way_shows_its_progress() {
        let p = Player::new(
            DateTime::from_timestamp(0, 0).unwrap(),
            Speed::Max,
            1800.0,
            None,
        );
        {
            let mut c = control(&p.control);
            c.seeking = Some((0.0, 600.0));
            c.at_s = 150.0;
        }
        assert!(p
            .line()
            .to_string()
            .starts_with(" REPLAY seeking → 10:00.0 (25 %)"));
        {
            let mut c = control(&p.control);
            c.seeking = Some((60.0, f64::INFINITY));
            c.planned_s = Some(660.0);
            c.at_s = 360.0;
        }
        let line = p.line().to_string();
        assert!(
            line.starts_with(" REPLAY seeking → the end (50 %)"),
            "{line}"
        );
        control(&p.control).seeking = None;
        assert!(p.line().to_string().starts_with(" REPLAY playing "));
    }
}
