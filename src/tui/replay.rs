//! Replay's player, the TUI's second mode: a thread drives the playback engine
//! ([`crate::experiment::replay::Player`]) into the feed the panes draw, while the keys
//! (pause, speed, seeks) reach it through a shared `Control` as the engine's commands and
//! its status comes back the same way for the mode line. Here are only the keys, the line and
//! that thread; `commands::replay` checks the arguments, opens the log and calls
//! [`super::play`].

use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use anyhow::Result;
use chrono::{DateTime, Utc};
use crossterm::event::KeyCode;

use super::action::{Action, ModeText};
use crate::control::Estimate;
use crate::experiment::log::{LogReader, Record};
use crate::experiment::metrics::Checkpoint;
use crate::experiment::pacer::{Speed, WallClock};
use crate::experiment::replay::{
    log_info, Command, PlaySink, Player, Source, Status, Step, CHECK_EVERY,
};
use crate::experiment::runner::{Live, Observer};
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
    pub source: Source,
    /// The log and the profile it records, as the command opened them.
    pub log: (LogReader, Profile),
    pub speed: Speed,
    /// With `--reestimate`: the second estimate's label (None: no second estimate).
    pub label: Option<String>,
}

/// What the keys ask of the player thread, and what it last said back.
#[derive(Debug, Clone)]
struct Control {
    paused: bool,
    speed: Speed,
    /// A seek to hand to the player: a plant time to go to, s.
    seek: Option<f64>,
    quit: bool,
    /// The player's status after its last step.
    status: Status,
    /// The planned length of the logged run, s (how far a seek to the end has got while the
    /// log's own length is not yet known).
    planned_s: Option<f64>,
    /// The log's length, s (its last row's time): found by a scan of the log beside the
    /// player, or by the player reaching the end, whichever comes first.
    log_end_s: Option<f64>,
    /// When the log was recorded (its header's UTC start; the status line has the rest).
    recorded: String,
}

type Handle = Arc<Mutex<Control>>;

fn control(c: &Handle) -> MutexGuard<'_, Control> {
    c.lock().unwrap_or_else(|p| p.into_inner())
}

/// The replay mode's side of the screen: its keys become the player's commands, its line
/// shows where the player is.
pub struct PlayerKeys {
    control: Handle,
    /// Checkpoint spacing, s (the digit keys jump to checkpoints).
    every_s: f64,
    reestimate: Option<String>,
}

impl PlayerKeys {
    /// The keys of a player at the start of a log recorded at `started_utc`, playing at
    /// `speed`; checkpoints every `every_s`; `reestimate` labels a second estimate. [`start`]
    /// starts the thread that plays it.
    pub fn new(
        started_utc: DateTime<Utc>,
        speed: Speed,
        every_s: f64,
        reestimate: Option<String>,
    ) -> PlayerKeys {
        let control = Control {
            paused: false,
            speed,
            seek: None,
            quit: false,
            status: Status::default(),
            planned_s: None,
            log_end_s: None,
            recorded: started_utc
                .format("recorded %Y-%m-%d %H:%M:%S UTC")
                .to_string(),
        };
        PlayerKeys {
            control: Arc::new(Mutex::new(control)),
            every_s,
            reestimate,
        }
    }

    /// A key for the player: `Some` if it is one of [`REPLAY_KEYS`].
    pub fn on_key(&mut self, key: KeyCode) -> Option<Action> {
        let mut c = control(&self.control);
        let step = |c: &mut Control, by: f64| c.seek = Some((c.status.at_s + by).max(0.0));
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
        let st = &c.status;
        let state = match st.seeking {
            Some((from, to)) => {
                let to_s = if to.is_finite() {
                    Some(to)
                } else {
                    st.end_s.or(c.log_end_s).or(c.planned_s)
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
                            (100.0 * (st.at_s - from) / (t - from)).clamp(0.0, 99.0)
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
                    format_duration(st.at_s, DurationStyle::Clock),
                    st.end_s
                        .or(c.log_end_s)
                        .map(|e| format!(" / {}", format_duration(e, DurationStyle::Clock)))
                        .unwrap_or_default()
                ),
            ),
        ];
        if let Some(why) = &st.at_end {
            pieces.push((1, format!("  log ended: {why}")));
        }
        if let Some(l) = self.reestimate.as_deref() {
            pieces.push((4, format!("   {l}")));
        }
        pieces.push((3, "   (? for keys)".into()));
        ModeText(pieces)
    }
}

impl PlayerKeys {
    /// The log's length, s, once known (the status line's total): never the profile's planned
    /// length, which a log stopped early or run longer does not have.
    pub fn log_length_s(&self) -> Option<f64> {
        let c = control(&self.control);
        c.status.end_s.or(c.log_end_s)
    }

    /// Set the log's length as a scan found it (the player's own end, once reached, wins).
    pub fn set_log_length_s(&self, end_s: f64) {
        control(&self.control).log_end_s = Some(end_s);
    }
}

/// How many rows the length scan reads between looks at whether the player has quit.
const SCAN_CHECK_EVERY: u64 = 1 << 16;

/// Read the log at `path` to its last row, beside the player, and hand its time to `keys`'
/// status line; ends early when the player quits. A log that does not read to its end (a
/// bad row) leaves the length unknown: the player reports the row itself.
fn scan_length(path: &std::path::Path, ctl: &Handle) {
    let Ok(mut reader) = crate::experiment::log::LogReader::open(path, true) else {
        return;
    };
    let mut last = None;
    let mut n = 0u64;
    loop {
        match reader.next_record() {
            Ok(Some(rec)) => last = Some(rec.t_s),
            Ok(None) => break,
            Err(_) => return,
        }
        n += 1;
        if n.is_multiple_of(SCAN_CHECK_EVERY) {
            let c = control(ctl);
            if c.quit || c.status.end_s.is_some() {
                return;
            }
        }
    }
    if let Some(t) = last {
        control(ctl).log_end_s = Some(t);
    }
}

fn speed_name(s: Speed) -> String {
    match s {
        Speed::Factor(f) => format!("{f}×"),
        Speed::Max => "max".into(),
    }
}

/// A log being played: the thread that drives the player, until [`Playing::finish`].
pub struct Playing {
    ctl: Handle,
    thread: std::thread::JoinHandle<Result<Option<Summary>>>,
}

/// Start playing `replay`: the feed the screen draws, the [`PlayerKeys`] its replay mode
/// steers with, and the playing thread.
pub fn start(replay: Replay) -> Result<(Feed, PlayerKeys, Playing)> {
    let (header, profile) = (replay.log.0.header().clone(), &replay.log.1);
    let feed = new_feed(log_info(&header, profile, &replay.source.path));
    let keys = PlayerKeys::new(
        header.started_utc,
        replay.speed,
        profile.experiment.checkpoint_every_s,
        replay.label.clone(),
    );
    let ctl = keys.control.clone();
    control(&ctl).planned_s = Some(profile.experiment.duration_s);
    {
        let (ctl, path) = (ctl.clone(), replay.source.path.clone());
        std::thread::Builder::new()
            .name("replay-length".into())
            .spawn(move || scan_length(&path, &ctl))?;
    }
    let player = Player::new(replay.source, replay.log, replay.speed, WallClock)?;
    let thread = {
        let mut sink = FeedSink {
            observer: FeedObserver::new(feed.clone()),
            feed: feed.clone(),
            label: replay.label.unwrap_or_default(),
        };
        let ctl = ctl.clone();
        std::thread::Builder::new()
            .name("replay".into())
            .spawn(move || drive(player, &mut sink, &ctl))?
    };
    Ok((feed, keys, Playing { ctl, thread }))
}

impl Playing {
    /// Stop playing and wait for the thread: the recomputed summary if the player is at the
    /// end of the log.
    pub fn finish(self) -> Result<Option<Summary>> {
        control(&self.ctl).quit = true;
        self.thread
            .join()
            .map_err(|_| anyhow::anyhow!("the replay thread panicked"))?
    }
}

/// How often the thread looks at the keys while the player waits at the end of the log.
const AT_END_NAP: Duration = Duration::from_millis(30);

/// The player thread: the keys' wishes to the player before each step, its status back after.
fn drive(mut player: Player, sink: &mut FeedSink, ctl: &Handle) -> Result<Option<Summary>> {
    loop {
        {
            let mut c = control(ctl);
            if c.quit {
                return Ok(player.into_summary());
            }
            player.command(Command::Pause(c.paused));
            player.command(Command::Speed(c.speed));
            if let Some(to) = c.seek.take() {
                player.command(Command::Seek(to));
            }
        }
        let step = player.step(sink)?;
        control(ctl).status = player.status().clone();
        if step == Step::End {
            std::thread::sleep(AT_END_NAP);
        }
    }
}

/// The played samples into the feed the panes draw.
struct FeedSink {
    observer: FeedObserver,
    feed: Feed,
    /// The second estimate's label.
    label: String,
}

impl PlaySink for FeedSink {
    fn restart(&mut self) {
        self.observer.clear();
    }

    fn sample(&mut self, k: u64, rec: &Record, live: &dyn Fn() -> Live, second: Option<Estimate>) {
        // Fed while seeking too (cheap: one lock per 10 ms bucket), so the panes show the
        // window that leads up to wherever the seek ends, including the end of the log.
        self.observer.sample(rec, live);
        if let Some(e) = second {
            if k.is_multiple_of(CHECK_EVERY) {
                lock(&self.feed).reestimate = Some((self.label.clone(), e));
            }
        }
    }

    fn checkpoint(&mut self, cp: &Checkpoint) {
        self.observer.checkpoint(cp);
    }

    fn end(&mut self, summary: &Summary) {
        lock(&self.feed).ended = Some(summary.stop_reason.clone());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_seek_under_way_shows_its_progress() {
        let p = PlayerKeys::new(
            DateTime::from_timestamp(0, 0).unwrap(),
            Speed::Max,
            1800.0,
            None,
        );
        {
            let mut c = control(&p.control);
            c.status.seeking = Some((0.0, 600.0));
            c.status.at_s = 150.0;
        }
        assert!(p
            .line()
            .to_string()
            .starts_with(" REPLAY seeking → 10:00.0 (25 %)"));
        {
            let mut c = control(&p.control);
            c.status.seeking = Some((60.0, f64::INFINITY));
            c.planned_s = Some(660.0);
            c.status.at_s = 360.0;
        }
        let line = p.line().to_string();
        assert!(
            line.starts_with(" REPLAY seeking → the end (50 %)"),
            "{line}"
        );
        control(&p.control).status.seeking = None;
        assert!(p.line().to_string().starts_with(" REPLAY playing "));
    }
}
