//! Pacing of a counter-ticked plant against the wall clock, and loop timing statistics.
//!
//! The simulated trilayer produces samples as fast as asked; the pacer holds sample k back
//! until `start + k·h/speed` so a run is real time (or N times faster). Deadlines are absolute,
//! so sleep overshoot never accumulates. A device-timed plant (the serial DAQ) is not paced.
//! Replay's player paces its log with the same deadlines ([`Pacer::due_in`]), waking in short
//! naps so its keys stay answered; its tests run on a [`Clock`] of their own.

use std::time::{Duration, Instant};

use anyhow::{bail, Result};

/// The clock a pacer reads and sleeps on: the wall clock, or a test's own.
pub trait Clock {
    fn now(&self) -> Instant;
    fn sleep(&self, d: Duration);
}

/// The wall clock (the monotonic one) and the thread's sleep.
#[derive(Debug, Clone, Copy, Default)]
pub struct WallClock;

impl Clock for WallClock {
    #[inline]
    fn now(&self) -> Instant {
        Instant::now()
    }

    fn sleep(&self, d: Duration) {
        std::thread::sleep(d)
    }
}

/// A clock that moves only when slept on or [`ManualClock::advance`]d: pacing checked to the
/// nanosecond without waiting (tests of the pacer and of replay's player). Clones share it.
#[derive(Debug, Clone)]
pub struct ManualClock {
    origin: Instant,
    elapsed: std::rc::Rc<std::cell::Cell<Duration>>,
}

impl ManualClock {
    pub fn new() -> ManualClock {
        ManualClock {
            origin: Instant::now(),
            elapsed: Default::default(),
        }
    }

    /// Move the clock on by `d` (what happens elsewhere while the paced code runs).
    pub fn advance(&self, d: Duration) {
        self.elapsed.set(self.elapsed.get() + d);
    }

    /// The time since the clock was made.
    pub fn elapsed(&self) -> Duration {
        self.elapsed.get()
    }
}

impl Default for ManualClock {
    fn default() -> ManualClock {
        ManualClock::new()
    }
}

impl Clock for ManualClock {
    fn now(&self) -> Instant {
        self.origin + self.elapsed.get()
    }

    fn sleep(&self, d: Duration) {
        self.advance(d);
    }
}

pub struct Pacer<C: Clock = WallClock> {
    speed: Speed,
    start: Option<Instant>,
    period: Duration,
    timing: Timing,
    clock: C,
}

impl Pacer {
    /// `h` is the plant's sample period in s of plant time.
    pub fn new(speed: Speed, h: f64) -> Pacer {
        Pacer::with_clock(speed, h, WallClock)
    }
}

impl<C: Clock> Pacer<C> {
    /// A pacer on `clock` (`h` as for [`Pacer::new`]).
    pub fn with_clock(speed: Speed, h: f64, clock: C) -> Pacer<C> {
        let period = match speed {
            Speed::Factor(f) => Duration::from_secs_f64(h / f),
            Speed::Max => Duration::ZERO,
        };
        Pacer {
            speed,
            start: None,
            period,
            timing: Timing::new(period),
            clock,
        }
    }

    pub fn speed(&self) -> Speed {
        self.speed
    }

    /// How long until sample `k` is due (zero when it is, and always at `Speed::Max`),
    /// without waiting: for a caller that waits in steps of its own. The first call, or
    /// [`Pacer::wait`], starts the clock: sample 0 is due then.
    pub fn due_in(&mut self, k: u64) -> Duration {
        let start = *self.start.get_or_insert_with(|| self.clock.now());
        let deadline = start + self.period.mul_f64(k as f64);
        deadline.saturating_duration_since(self.clock.now())
    }

    /// Wait for the deadline of sample `k` (no wait at `Speed::Max`), then note when it came.
    /// Always inlined: as a call, the unpaced loop paid ~20 instructions a sample for a test.
    #[inline(always)]
    pub fn wait(&mut self, k: u64) {
        // Unpaced: reading the clock every sample would cost more than the physics.
        if self.speed == Speed::Max && !k.is_multiple_of(UNPACED_CLOCK_EVERY) {
            return;
        }
        self.wait_slow(k);
    }

    #[inline(never)]
    fn wait_slow(&mut self, k: u64) {
        let start = *self.start.get_or_insert_with(|| self.clock.now());
        match self.speed {
            Speed::Factor(_) => {
                let deadline = start + self.period.mul_f64(k as f64);
                let now = self.clock.now();
                if deadline > now {
                    self.clock.sleep(deadline - now);
                }
                self.timing.tick(self.clock.now(), 1);
            }
            Speed::Max => {
                self.timing.tick(
                    self.clock.now(),
                    if k == 0 { 1 } else { UNPACED_CLOCK_EVERY },
                );
            }
        }
    }

    pub fn timing(&self) -> &Timing {
        &self.timing
    }
}

/// Achieved sample rate and sample-period jitter, measured on the wall clock.
#[derive(Debug, Clone)]
pub struct Timing {
    nominal: Duration,
    first: Option<Instant>,
    last: Option<Instant>,
    ticks: u64,
    /// Histogram of |period − nominal| in 10 µs bins (the last bin collects ≥ 10 ms).
    jitter_bins: Vec<u64>,
    /// `stats()` refreshed every [`STATS_EVERY`] ticks, cheap to read each sample.
    cached: TimingStats,
}

const STATS_EVERY: u64 = 512;
/// Samples between clock readings when unpaced.
const UNPACED_CLOCK_EVERY: u64 = 1024;

const JITTER_BIN_S: f64 = 10e-6;
const JITTER_BINS: usize = 1000;

/// A copy of the timing figures for display and the summary.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct TimingStats {
    /// Samples per wall second since the start.
    pub achieved_hz: f64,
    /// 99th percentile of |sample period − nominal|, s (0 when unpaced).
    pub jitter_p99_s: f64,
}

impl Timing {
    fn new(nominal: Duration) -> Timing {
        Timing {
            nominal,
            first: None,
            last: None,
            ticks: 0,
            jitter_bins: vec![0; JITTER_BINS],
            cached: TimingStats::default(),
        }
    }

    /// `n` samples have passed since the last tick (1 when paced).
    fn tick(&mut self, now: Instant, n: u64) {
        if let (Some(last), 1) = (self.last, n) {
            let period = now.duration_since(last).as_secs_f64();
            let dev = (period - self.nominal.as_secs_f64()).abs();
            let bin = ((dev / JITTER_BIN_S) as usize).min(JITTER_BINS - 1);
            self.jitter_bins[bin] += 1;
        } else if self.first.is_none() {
            self.first = Some(now);
        }
        self.last = Some(now);
        let before = self.ticks;
        self.ticks += n;
        if self.ticks / STATS_EVERY != before / STATS_EVERY {
            self.cached = self.stats();
        }
    }

    /// The figures as of the last refresh (at most `STATS_EVERY` samples old).
    pub fn stats_cached(&self) -> TimingStats {
        self.cached
    }

    pub fn stats(&self) -> TimingStats {
        let achieved_hz = match (self.first, self.last) {
            (Some(a), Some(b)) if self.ticks > 1 && b > a => {
                (self.ticks - 1) as f64 / b.duration_since(a).as_secs_f64()
            }
            _ => 0.0,
        };
        let total: u64 = self.jitter_bins.iter().sum();
        let mut jitter_p99_s = 0.0;
        if total > 0 && !self.nominal.is_zero() {
            let want = (total as f64 * 0.99).ceil() as u64;
            let mut seen = 0;
            for (i, n) in self.jitter_bins.iter().enumerate() {
                seen += n;
                if seen >= want {
                    jitter_p99_s = (i + 1) as f64 * JITTER_BIN_S;
                    break;
                }
            }
        }
        TimingStats {
            achieved_hz,
            jitter_p99_s,
        }
    }
}

/// How fast a run goes relative to the plant's clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Speed {
    /// N simulated seconds per wall second (1 = real time).
    Factor(f64),
    /// As fast as the machine can.
    Max,
}

impl std::str::FromStr for Speed {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Self> {
        if s.trim().eq_ignore_ascii_case("max") {
            return Ok(Speed::Max);
        }
        // "10x" and "10×" are 10 too.
        let t = s.trim().trim_end_matches(['x', '×']);
        match t.parse::<f64>() {
            Ok(x) if (1e-3..=1e6).contains(&x) => Ok(Speed::Factor(x)),
            _ => bail!(
                "bad speed '{s}': expected a factor from 0.001 to 1e6 (1 = real time, 10, 100) or 'max'"
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paced_run_keeps_the_rate() {
        // 200 samples at 1 kHz plant time, 10× faster: 20 ms of wall time.
        let mut p = Pacer::new(Speed::Factor(10.0), 1e-3);
        let t0 = Instant::now();
        for k in 0..200 {
            p.wait(k);
        }
        let wall = t0.elapsed().as_secs_f64();
        assert!((0.0199..0.2).contains(&wall), "{wall}");
        let s = p.timing().stats();
        assert!(s.achieved_hz > 1_000.0 && s.achieved_hz < 10_100.0, "{s:?}");
    }

    /// The deadlines themselves, on a clock that moves only when told: sample k of a 1 kHz
    /// plant at 10× is due k × 100 µs after the first call, whatever the caller did between.
    #[test]
    fn deadlines_are_absolute_at_the_chosen_speed() {
        let clock = ManualClock::new();
        let mut p = Pacer::with_clock(Speed::Factor(10.0), 1e-3, clock.clone());
        assert_eq!(p.due_in(0), Duration::ZERO, "sample 0 is due at the start");
        assert_eq!(p.due_in(100), Duration::from_millis(10));
        clock.advance(Duration::from_millis(4));
        assert_eq!(p.due_in(100), Duration::from_millis(6));
        clock.advance(Duration::from_millis(7));
        assert_eq!(
            p.due_in(100),
            Duration::ZERO,
            "late is due now, not negative"
        );
        assert_eq!(
            p.due_in(200),
            Duration::from_millis(9),
            "lateness is not carried"
        );
        // `wait` sleeps on the same clock to the same deadlines.
        p.wait(300);
        assert_eq!(clock.elapsed(), Duration::from_millis(30));
        let mut max = Pacer::with_clock(Speed::Max, 1e-3, clock.clone());
        assert_eq!(max.due_in(1_000_000), Duration::ZERO);
    }

    #[test]
    fn a_paced_run_on_a_manual_clock_takes_exactly_its_time() {
        let clock = ManualClock::new();
        let mut p = Pacer::with_clock(Speed::Factor(10.0), 1e-3, clock.clone());
        for k in 0..200 {
            p.wait(k);
        }
        assert_eq!(clock.elapsed(), Duration::from_micros(19_900));
        let s = p.timing().stats();
        assert!((s.achieved_hz - 10_000.0).abs() < 1e-6, "{s:?}");
        assert_eq!(s.jitter_p99_s, 1e-5, "every period on time: the first bin");
    }

    #[test]
    fn max_speed_never_sleeps() {
        let mut p = Pacer::new(Speed::Max, 1.0);
        let t0 = Instant::now();
        for k in 0..1000 {
            p.wait(k);
        }
        assert!(t0.elapsed().as_secs_f64() < 0.5);
        assert_eq!(p.timing().stats().jitter_p99_s, 0.0);
    }
}
