//! Replay's playback engine: a log played at a speed, paused, sought forward (by reading on) or
//! back (by reading the file again from its start, so the metrics and checkpoints stay those
//! of the whole run), each sample recounted by [`Recompute`] and handed to a [`PlaySink`]. The
//! pacing is the core's [`Pacer`] on a [`Clock`]: the wall clock in use, a manual one in tests.
//!
//! Both front ends drive it the same way, one [`Player::step`] at a time: `replay --batch` at
//! `Speed::Max` to the end ([`Player::play_to_end`]); the TUI's player thread between steps hands it the keys'
//! [`Command`]s and publishes its [`Status`]. A step plays at most [`CHECK_EVERY`] samples or
//! naps at most [`NAP`], so commands are seen within that.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Result;

use super::{log_info, open_log, with_sets, Recompute, Reestimator};
use crate::control::Estimate;
use crate::experiment::log::{LogReader, Record};
use crate::experiment::metrics::Checkpoint;
use crate::experiment::pacer::{Clock, Pacer, Speed, WallClock};
use crate::experiment::runner::Live;
use crate::experiment::stop::StopReason;
use crate::experiment::summary::Summary;
use crate::experiment::Profile;

/// Samples played between two looks at the commands and the pace.
pub const CHECK_EVERY: u64 = 64;
/// The longest a step sleeps (paused, or ahead of the pace): the keys' response time.
pub const NAP: Duration = Duration::from_millis(20);

/// A log to play and how to read it.
#[derive(Debug, Clone)]
pub struct Source {
    pub path: PathBuf,
    /// Skip and count bad rows instead of stopping at the first one.
    pub lenient: bool,
    /// A second estimate over the log with these estimator `--set`s (`estimator.KEY=VALUE`;
    /// empty: the log's own settings); None: no second estimate.
    pub reestimate: Option<Vec<String>>,
}

/// What a front end asks of the player; it acts on it at its next [`Player::step`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Command {
    Pause(bool),
    Speed(Speed),
    /// Go to this plant time, s (past the end, or infinite: the end). Paused, a seek still
    /// goes there and pauses again.
    Seek(f64),
}

/// Where the player is, for a front end to show.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Status {
    /// The plant time played to, s (as of the last look at the commands).
    pub at_s: f64,
    /// The last sample's time, once the end has been reached (kept when seeking back).
    pub end_s: Option<f64>,
    /// A seek under way: from and to, s (to: infinite for the end).
    pub seeking: Option<(f64, f64)>,
    /// Why the logged run ended, while the player is at the end.
    pub at_end: Option<StopReason>,
}

/// What a step did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Step {
    /// Played samples (up to [`CHECK_EVERY`]).
    Played,
    /// Slept (at most [`NAP`]): paused, or ahead of the pace.
    Waited,
    /// At the end of the log: nothing to play until a seek back.
    End,
}

/// Where the played samples go: the TUI's feed, batch's tables.
pub trait PlaySink {
    /// The log is played again from its first row (a seek back): what was shown is gone.
    fn restart(&mut self) {}
    /// Sample `k` (1-based since the log's start), the figures a live run showed at it (made
    /// only if asked for: a screen wants them once per bucket, batch never) and, with a second
    /// estimate, that estimate.
    fn sample(&mut self, k: u64, rec: &Record, live: &dyn Fn() -> Live, second: Option<Estimate>);
    /// A checkpoint closed (each once per pass over the log).
    fn checkpoint(&mut self, _cp: &Checkpoint) {}
    /// The end of the log, with the recomputed summary.
    fn end(&mut self, _summary: &Summary) {}
}

/// One pass over the log: its reader and what is recounted from it.
struct Pass {
    reader: LogReader,
    recompute: Recompute,
    second: Option<Reestimator>,
    /// The second estimates of the rows being played.
    seconds: Vec<Estimate>,
    h: f64,
    /// Samples played, and the last one's time.
    k: u64,
    t_s: f64,
    /// Checkpoints handed to the sink.
    reported: usize,
}

impl Pass {
    fn new(source: &Source, reader: LogReader, profile: &Profile) -> Result<Pass> {
        let info = log_info(reader.header(), profile, &source.path);
        let h = info.h;
        let recompute = Recompute::new(info, profile)?;
        let second = match &source.reestimate {
            Some(sets) => {
                let p = with_sets(profile, sets)?;
                let cfg = &p.controller.estimator;
                Some(Reestimator::new(cfg, h, p.experiment.output_filter_hz))
            }
            None => None,
        };
        Ok(Pass {
            reader,
            recompute,
            second,
            seconds: Vec::new(),
            h,
            k: 0,
            t_s: 0.0,
            reported: 0,
        })
    }

    fn report(&mut self, sink: &mut impl PlaySink) {
        let all = self.recompute.metrics().checkpoints();
        for cp in &all[self.reported..] {
            sink.checkpoint(cp);
        }
        self.reported = all.len();
    }
}

/// The pace achieved since the last change of speed, seek or pause, over windows of ≤ 2 s.
#[derive(Debug, Default)]
struct Rate {
    since: Option<(Instant, u64)>,
    hz: f64,
}

impl Rate {
    fn measure(&mut self, now: Instant, k: u64) {
        match self.since {
            Some((wall, k0)) => {
                let dt = now.saturating_duration_since(wall).as_secs_f64();
                if dt >= 0.25 {
                    self.hz = (k - k0) as f64 / dt;
                }
                if dt >= 2.0 {
                    self.since = Some((now, k));
                }
            }
            None => self.since = Some((now, k)),
        }
    }

    /// Not playing at a pace (paused, seeking): none shown.
    fn stop(&mut self) {
        *self = Rate::default();
    }
}

/// A log being played (see the module doc).
pub struct Player<C: Clock + Clone = WallClock> {
    source: Source,
    clock: C,
    pass: Pass,
    speed: Speed,
    paused: bool,
    /// A seek asked for and not yet acted on.
    seek: Option<f64>,
    /// The time a seek goes to, while reading on towards it.
    target: Option<f64>,
    /// The pace: a pacer started at plant time `.1`; None until the next paced step.
    pacer: Option<(Pacer<C>, f64)>,
    rate: Rate,
    status: Status,
    /// The recomputed summary, while at the end.
    summary: Option<Summary>,
}

impl<C: Clock + Clone> Player<C> {
    /// A player at the start of `source`'s log, which the caller has opened with
    /// [`open_log`] (`reader`, `profile`: so that it says how its errors end the program).
    /// Errors: the log's settings cannot be recounted, or `source.reestimate`'s `--set`s are
    /// refused.
    pub fn new(
        source: Source,
        (reader, profile): (LogReader, Profile),
        speed: Speed,
        clock: C,
    ) -> Result<Player<C>> {
        let pass = Pass::new(&source, reader, &profile)?;
        Ok(Player {
            source,
            clock,
            pass,
            speed,
            paused: false,
            seek: None,
            target: None,
            pacer: None,
            rate: Rate::default(),
            status: Status::default(),
            summary: None,
        })
    }

    pub fn command(&mut self, command: Command) {
        match command {
            Command::Pause(p) => self.paused = p,
            Command::Speed(s) => self.speed = s,
            Command::Seek(to) => self.seek = Some(to),
        }
    }

    pub fn status(&self) -> &Status {
        &self.status
    }

    pub fn speed(&self) -> Speed {
        self.speed
    }

    pub fn paused(&self) -> bool {
        self.paused
    }

    /// The log's reader as of the current pass (its warnings, skipped rows and footer).
    pub fn reader(&self) -> &LogReader {
        &self.pass.reader
    }

    /// The recomputed summary, if the player is at the end of the log.
    pub fn summary(&self) -> Option<&Summary> {
        self.summary.as_ref()
    }

    pub fn into_summary(self) -> Option<Summary> {
        self.summary
    }

    /// One step: act on the commands, then play up to [`CHECK_EVERY`] samples into `sink`,
    /// or sleep up to [`NAP`] on the clock (paused, or ahead of the pace). Errors: the log
    /// cannot be read (a bad row without `lenient`), or read again for a seek back.
    pub fn step(&mut self, sink: &mut impl PlaySink) -> Result<Step> {
        if let Some(to) = self.seek.take() {
            self.go_to(to, sink)?;
        }
        if self.summary.is_some() {
            return Ok(Step::End);
        }
        if self.paused && self.target.is_none() {
            self.pacer = None;
            self.rate.stop();
            self.clock.sleep(NAP);
            return Ok(Step::Waited);
        }
        if self.target.is_some_and(|to| self.pass.t_s < to) {
            // Reading on to a seek's target: as fast as the log reads.
            self.rate.stop();
        } else {
            if self.target.take().is_some() {
                self.status.seeking = None;
            }
            if let Some(wait) = self.ahead_of_pace() {
                // Short naps: the commands are looked at again before the next sample.
                self.clock.sleep(wait.min(NAP));
                return Ok(Step::Waited);
            }
            self.rate.measure(self.clock.now(), self.pass.k);
        }
        self.status.at_s = self.pass.t_s;
        self.play(sink)
    }

    /// Step to the end of the log (no commands come between: `replay --batch`); the summary.
    pub fn play_to_end(&mut self, sink: &mut impl PlaySink) -> Result<Summary> {
        loop {
            self.step(sink)?;
            if let Some(summary) = &self.summary {
                return Ok(summary.clone());
            }
        }
    }

    /// Act on a seek: a time before the last sample's reads the log again from its start; a
    /// later one reads on to it. At the end, only a seek back does anything.
    fn go_to(&mut self, to: f64, sink: &mut impl PlaySink) -> Result<()> {
        if to < self.pass.t_s {
            let opened = open_log(&self.source.path, self.source.lenient)?;
            let (reader, profile) = opened;
            self.pass = Pass::new(&self.source, reader, &profile)?;
            sink.restart();
            self.summary = None;
            self.status.at_end = None;
            self.status.seeking = Some((0.0, to));
            self.target = Some(to);
            self.pacer = None;
            self.rate.stop();
        } else if self.summary.is_none() {
            self.status.seeking = Some((self.pass.t_s, to));
            self.target = Some(to);
            self.pacer = None;
        }
        Ok(())
    }

    /// How long until the next sample is due at a factor speed (None: due now, or `max`). The
    /// pacer starts again at the sample played last when the speed has changed (or after a
    /// pause or a seek), so its deadlines are counted in plant time from there.
    fn ahead_of_pace(&mut self) -> Option<Duration> {
        let Speed::Factor(_) = self.speed else {
            return None;
        };
        let t = self.pass.t_s;
        match &mut self.pacer {
            Some((pacer, t0)) if pacer.speed() == self.speed => {
                let k = ((t - *t0) / self.pass.h).round().max(0.0) as u64;
                Some(pacer.due_in(k)).filter(|d| !d.is_zero())
            }
            _ => {
                let mut pacer = Pacer::with_clock(self.speed, self.pass.h, self.clock.clone());
                pacer.due_in(0);
                self.pacer = Some((pacer, t));
                self.rate.since = None;
                None
            }
        }
    }

    /// Play samples until the next look at the commands, or to the end of the log.
    fn play(&mut self, sink: &mut impl PlaySink) -> Result<Step> {
        let pass = &mut self.pass;
        loop {
            // The rows up to the next look at the commands, as many as come at once.
            let want = CHECK_EVERY - pass.k % CHECK_EVERY;
            let rows = pass.reader.next_records(want as usize)?;
            if rows.is_empty() {
                return Ok(self.end(sink));
            }
            if let Some(r) = &mut pass.second {
                r.push_all(rows, &mut pass.seconds);
            }
            for (i, rec) in rows.iter().enumerate() {
                pass.k += 1;
                pass.t_s = rec.t_s;
                pass.recompute.record(rec);
                let second = pass.second.as_ref().map(|_| pass.seconds[i]);
                let (recompute, hz) = (&pass.recompute, self.rate.hz);
                let live = || {
                    let mut live = recompute.live(rec);
                    live.timing.achieved_hz = hz;
                    live
                };
                sink.sample(pass.k, rec, &live, second);
                if pass.reported < pass.recompute.metrics().checkpoints().len() {
                    let all = pass.recompute.metrics().checkpoints();
                    for cp in &all[pass.reported..] {
                        sink.checkpoint(cp);
                    }
                    pass.reported = all.len();
                }
            }
            if pass.k.is_multiple_of(CHECK_EVERY) {
                return Ok(Step::Played);
            }
        }
    }

    /// The end of the log: the run closed as the live runner closed it, its summary.
    fn end(&mut self, sink: &mut impl PlaySink) -> Step {
        let pass = &mut self.pass;
        let summary = pass.recompute.finish(&pass.reader, 0.0);
        pass.report(sink);
        self.status = Status {
            at_s: pass.t_s,
            end_s: Some(pass.t_s),
            seeking: None,
            at_end: Some(summary.stop_reason.clone()),
        };
        self.target = None;
        sink.end(&summary);
        self.summary = Some(summary);
        Step::End
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::log::Backpressure;
    use crate::experiment::pacer::ManualClock;
    use crate::experiment::runner::{NoObserver, StopFlag};
    use crate::experiment::setup::{self, LogChoice};
    use crate::scratch::Scratch;
    use std::path::Path;

    /// What reached the sink.
    #[derive(Default)]
    struct Seen {
        samples: u64,
        last_k: u64,
        last_t: f64,
        restarts: u32,
        checkpoints: Vec<f64>,
        ends: u32,
        achieved_hz: f64,
    }

    impl PlaySink for Seen {
        fn restart(&mut self) {
            self.restarts += 1;
            self.checkpoints.clear();
        }
        fn sample(
            &mut self,
            k: u64,
            rec: &Record,
            live: &dyn Fn() -> Live,
            _second: Option<Estimate>,
        ) {
            assert_eq!(
                k,
                self.last_k + 1,
                "samples in order, counted from the log's start"
            );
            self.samples += 1;
            self.last_k = k;
            self.last_t = rec.t_s;
            self.achieved_hz = live().timing.achieved_hz;
        }
        fn checkpoint(&mut self, cp: &Checkpoint) {
            self.checkpoints.push(cp.t0_s);
        }
        fn end(&mut self, _summary: &Summary) {
            self.ends += 1;
        }
    }

    impl Seen {
        /// Counting from the log's start again (as the sink is told by `restart`).
        fn count_from_start(&mut self) {
            self.last_k = 0;
        }
    }

    /// A scratch directory of the test's own, removed when it ends.
    fn scratch(name: &str) -> Scratch {
        Scratch::new(&format!("player-{name}"))
    }

    /// A 100 Hz simulated run of 120 s with checkpoints every 30 s, logged to `path`.
    fn record(path: &Path) {
        let sets: Vec<String> = [
            "plant.sample_rate_hz=100",
            "experiment.duration_s=120",
            "experiment.metric_window_s=30",
            "experiment.checkpoint_every_s=30",
            "experiment.output_filter_hz=10",
            "experiment.speed=\"max\"",
        ]
        .map(String::from)
        .to_vec();
        let profile = Profile::default().with_overrides(&sets).unwrap();
        let stop = StopFlag::default();
        let log = LogChoice::File(path.to_path_buf());
        let runner = setup::prepare(&profile, &log, Backpressure::Block, &stop).unwrap();
        let summary = setup::run(&profile, runner, &stop, &mut NoObserver).unwrap();
        assert!(summary.completed(), "{}", summary.stop_reason);
    }

    fn player(path: &Path, speed: Speed, clock: &ManualClock) -> Player<ManualClock> {
        let source = Source {
            path: path.to_path_buf(),
            lenient: false,
            reestimate: None,
        };
        let log = open_log(path, false).unwrap();
        Player::new(source, log, speed, clock.clone()).unwrap()
    }

    /// Step until the last sample played is at `t_s` or later (or the end).
    fn play_to(p: &mut Player<ManualClock>, seen: &mut Seen, t_s: f64) -> Step {
        loop {
            let step = p.step(seen).unwrap();
            if step == Step::End || (step == Step::Played && seen.last_t >= t_s) {
                return step;
            }
        }
    }

    /// At 10× a 100 Hz log plays 1000 samples a wall second, on the clock the player sleeps
    /// on: t of plant time is t / 10 of the clock's, within one step's worth of samples.
    #[test]
    fn a_log_plays_at_the_chosen_speed_and_a_new_speed_paces_from_where_it_is() {
        let dir = scratch("pace");
        let log = dir.join("run.csv");
        record(&log);
        let clock = ManualClock::new();
        let mut p = player(&log, Speed::Factor(10.0), &clock);
        let mut seen = Seen::default();
        play_to(&mut p, &mut seen, 30.0);
        // A step's samples go at once, when the first of them is due: the last one played
        // is up to a step's worth early, never late.
        let wall = clock.elapsed().as_secs_f64();
        let step_s = CHECK_EVERY as f64 * 0.01 / 10.0;
        let early = seen.last_t / 10.0 - wall;
        assert!(
            (0.0..=step_s + 1e-9).contains(&early),
            "{wall} s for {} s",
            seen.last_t
        );
        assert!(
            (seen.achieved_hz / 1000.0 - 1.0).abs() < 0.1,
            "{}",
            seen.achieved_hz
        );
        // 100×: the next 30 s of plant time take 0.3 s, counted from the change.
        p.command(Command::Speed(Speed::Factor(100.0)));
        let (t0, w0) = (seen.last_t, clock.elapsed().as_secs_f64());
        play_to(&mut p, &mut seen, t0 + 30.0);
        let wall = clock.elapsed().as_secs_f64() - w0;
        let step_s = CHECK_EVERY as f64 * 0.01 / 100.0;
        let want = (seen.last_t - t0) / 100.0;
        assert!(
            (0.0..=step_s + 1e-9).contains(&(want - wall)),
            "{wall} s for {want} s"
        );
        // max: no wait at all.
        p.command(Command::Speed(Speed::Max));
        let w0 = clock.elapsed();
        assert_eq!(play_to(&mut p, &mut seen, f64::INFINITY), Step::End);
        assert_eq!(clock.elapsed(), w0);
        assert_eq!(seen.samples, 12_000);
    }

    /// Paused, nothing plays and the steps nap; resumed, the pace starts from the paused
    /// sample (no burst to make up for the pause).
    #[test]
    fn a_pause_holds_the_player_and_a_resume_does_not_catch_up() {
        let dir = scratch("pause");
        let log = dir.join("run.csv");
        record(&log);
        let clock = ManualClock::new();
        let mut p = player(&log, Speed::Factor(10.0), &clock);
        let mut seen = Seen::default();
        play_to(&mut p, &mut seen, 10.0);
        p.command(Command::Pause(true));
        let (played, w0) = (seen.samples, clock.elapsed());
        for _ in 0..500 {
            assert_eq!(p.step(&mut seen).unwrap(), Step::Waited);
        }
        assert_eq!(seen.samples, played, "nothing plays while paused");
        assert_eq!(clock.elapsed() - w0, NAP * 500);
        p.command(Command::Pause(false));
        let (t0, w0) = (seen.last_t, clock.elapsed().as_secs_f64());
        assert_eq!(p.step(&mut seen).unwrap(), Step::Played);
        assert_eq!(
            seen.achieved_hz, 0.0,
            "the pace is measured again from the resume"
        );
        play_to(&mut p, &mut seen, t0 + 5.0);
        let wall = clock.elapsed().as_secs_f64() - w0;
        let want = (seen.last_t - t0) / 10.0;
        let step_s = CHECK_EVERY as f64 * 0.01 / 10.0;
        assert!(
            (0.0..=step_s + 1e-9).contains(&(want - wall)),
            "{wall} s for {want} s"
        );
    }

    /// A seek forward reads on at full speed and says so; one back reads the log again from
    /// its start, so the checkpoints are those of the whole run, each once per pass.
    #[test]
    fn seeks_read_on_or_start_again_and_the_checkpoints_stay_exact() {
        let dir = scratch("seek");
        let log = dir.join("run.csv");
        record(&log);
        let clock = ManualClock::new();
        let mut p = player(&log, Speed::Factor(1.0), &clock);
        let mut seen = Seen::default();
        p.command(Command::Seek(70.0));
        assert_eq!(p.step(&mut seen).unwrap(), Step::Played);
        assert_eq!(p.status().seeking, Some((0.0, 70.0)));
        play_to(&mut p, &mut seen, 70.0);
        assert_eq!(
            clock.elapsed(),
            Duration::ZERO,
            "a seek does not wait for the pace"
        );
        assert_eq!(seen.checkpoints, [0.0, 30.0]);
        p.step(&mut seen).unwrap();
        assert_eq!(p.status().seeking, None, "there: the seek is over");
        assert!(p.status().at_s >= 70.0, "{:?}", p.status());
        // Back to 40 s: the log again from its first row, to 40 s.
        p.command(Command::Seek(40.0));
        seen.count_from_start();
        p.step(&mut seen).unwrap();
        assert_eq!(seen.restarts, 1);
        assert_eq!(p.status().seeking, Some((0.0, 40.0)));
        play_to(&mut p, &mut seen, 40.0);
        assert!(seen.last_t < 41.0, "{}", seen.last_t);
        // Paused, a seek still goes there.
        p.command(Command::Pause(true));
        p.command(Command::Seek(f64::INFINITY));
        assert_eq!(play_to(&mut p, &mut seen, f64::INFINITY), Step::End);
        assert_eq!(seen.checkpoints, [0.0, 30.0, 60.0, 90.0]);
        let replayed = p.summary().unwrap().checkpoints.clone();
        // The same as one pass from the start to the end.
        let mut once = player(&log, Speed::Max, &clock);
        let straight = once.play_to_end(&mut Seen::default()).unwrap();
        assert_eq!(replayed.len(), straight.checkpoints.len());
        for (a, b) in replayed.iter().zip(&straight.checkpoints) {
            assert_eq!((a.e_a, a.e_m, a.v_max), (b.e_a, b.e_m, b.v_max));
        }
    }

    /// At the end the player holds: its status says where the log ended and why; a seek
    /// forward does nothing, one back plays again (the end stays known).
    #[test]
    fn the_end_of_the_log_holds_until_a_seek_back() {
        let dir = scratch("end");
        let log = dir.join("run.csv");
        record(&log);
        let clock = ManualClock::new();
        let mut p = player(&log, Speed::Max, &clock);
        let mut seen = Seen::default();
        assert_eq!(play_to(&mut p, &mut seen, f64::INFINITY), Step::End);
        let end = Status {
            at_s: seen.last_t,
            end_s: Some(seen.last_t),
            seeking: None,
            at_end: Some(StopReason::Completed),
        };
        assert_eq!(p.status(), &end);
        assert!((seen.last_t - 119.99).abs() < 1e-9, "{}", seen.last_t);
        assert!(p.summary().is_some());
        p.command(Command::Seek(f64::INFINITY));
        for _ in 0..3 {
            assert_eq!(p.step(&mut seen).unwrap(), Step::End);
        }
        assert_eq!(
            (seen.ends, seen.samples),
            (1, 12_000),
            "the end is played once"
        );
        p.command(Command::Seek(0.0));
        seen.count_from_start();
        assert_eq!(p.step(&mut seen).unwrap(), Step::Played);
        assert!(p.summary().is_none());
        assert_eq!(p.status().at_end, None);
        assert_eq!(p.status().end_s, end.end_s, "the end stays known");
        assert_eq!(p.status().at_s, 0.0);
    }

    /// A log still being written (no footer yet) plays to its last whole row and says so;
    /// rows written after that are played once the player reads the file again (a seek back).
    #[test]
    fn a_log_that_grows_is_read_to_its_new_end_after_a_seek_back() {
        let dir = scratch("grow");
        let whole = dir.join("whole.csv");
        record(&whole);
        let text = std::fs::read_to_string(&whole).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        let first_row = lines
            .iter()
            .position(|l| l.starts_with(|c: char| c.is_ascii_digit()))
            .unwrap();
        let upto = |n: usize| lines[..first_row + n].join("\n") + "\n";
        let log = dir.join("growing.csv");
        std::fs::write(&log, upto(3000)).unwrap();
        let clock = ManualClock::new();
        let mut p = player(&log, Speed::Max, &clock);
        let mut seen = Seen::default();
        assert_eq!(play_to(&mut p, &mut seen, f64::INFINITY), Step::End);
        assert_eq!(seen.samples, 3000);
        let why = p.status().at_end.as_ref().unwrap().to_string();
        assert!(why.contains("without a footer"), "{why}");
        std::fs::write(&log, upto(6000)).unwrap();
        assert_eq!(
            p.step(&mut seen).unwrap(),
            Step::End,
            "at the end until a seek back"
        );
        p.command(Command::Seek(0.0));
        seen.count_from_start();
        p.step(&mut seen).unwrap();
        p.command(Command::Seek(f64::INFINITY));
        assert_eq!(play_to(&mut p, &mut seen, f64::INFINITY), Step::End);
        assert_eq!(seen.last_k, 6000);
        assert_eq!(p.status().end_s, Some(seen.last_t));
        assert!((seen.last_t - 59.99).abs() < 1e-9, "{}", seen.last_t);
    }
}
