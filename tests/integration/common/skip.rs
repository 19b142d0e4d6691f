//! Tests that cannot judge something here say so, where it is always seen.
//!
//! A skipped check prints `SKIPPED: <test>: <why>` straight to the process's stderr (libtest
//! captures only the print macros, so the line shows in every test run, passing or not) and
//! `.ci/run` counts those lines. Under `CI=true` a check whose environment CI's own scripts
//! install (`Need::Provided`: pandas from `.ci/python`, a C compiler) fails instead of
//! skipping; one that depends on the host (`Need::Host`: root, user namespaces) still skips.
//!
//! A wall-clock bound is judged only when the machine kept time while the test ran: a
//! [`Clock`] watches 1-ms sleeps on a thread of its own, and a bound whose slack the machine
//! withheld is reported as `NOT JUDGED` the same way, the test's other checks still made.

use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// What a skipped check needed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Need {
    /// Installed by the project's CI scripts: a skip under `CI=true` is a failure.
    Provided,
    /// A property of the host (root, a mount namespace): skipped wherever it is missing.
    Host,
}

/// Say that `test` did not make a check, and why; panics instead under `CI=true` when CI
/// provides what was missing.
pub fn skip(test: &str, why: &str, need: Need) {
    if need == Need::Provided && std::env::var("CI").is_ok_and(|v| v == "true") {
        panic!("{test}: {why} (CI=true: CI's scripts install this, so the check must run)");
    }
    say(&format!("SKIPPED: {test}: {why}"));
}

/// Say that `test` did not judge `what` on this machine (its other checks still made), where
/// `.ci/run` counts it: straight to stderr, past libtest's capture of `eprintln!`.
pub fn not_judged(test: &str, what: &str) {
    say(&format!("NOT JUDGED: {test}: {what}"));
}

fn say(line: &str) {
    let _ = writeln!(std::io::stderr().lock(), "{line}");
}

/// The machine's timekeeping while a test ran.
pub struct Clock {
    stop: Arc<AtomicBool>,
    watcher: Option<JoinHandle<Lateness>>,
}

/// How late 1-ms sleeps woke up.
#[derive(Clone, Copy, Debug, Default)]
pub struct Lateness {
    /// Wall time watched.
    pub watched: Duration,
    /// Time lost beyond 0.5 ms per wake-up, summed: what the machine withheld.
    pub lost: Duration,
    /// The longest single wake-up delay.
    pub worst: Duration,
}

impl Lateness {
    /// Whether a bound with `slack` between what the code needs and what the test allows says
    /// more about the machine than about the code: one gap of half the slack, or as much time
    /// withheld in all as the slack itself.
    pub fn starved(&self, slack: Duration) -> bool {
        self.worst > slack / 2 || self.lost > slack
    }

    /// Whether a wall-clock `bound` of `test`, which leaves `slack` over what the code needs,
    /// can be judged. When it cannot, says so (with the figures) and returns false.
    pub fn judged(&self, test: &str, bound: &str, slack: Duration) -> bool {
        if self.starved(slack) {
            not_judged(
                test,
                &format!(
                    "{bound} (machine starved: {:.0} ms of {:.1} s withheld, worst gap {:.0} ms)",
                    self.lost.as_secs_f64() * 1e3,
                    self.watched.as_secs_f64(),
                    self.worst.as_secs_f64() * 1e3
                ),
            );
            return false;
        }
        true
    }
}

impl Clock {
    pub fn watch() -> Clock {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let watcher = std::thread::spawn(move || {
            let t0 = Instant::now();
            let mut late = Lateness::default();
            while !flag.load(Ordering::Relaxed) {
                let asked = Instant::now();
                std::thread::sleep(Duration::from_millis(1));
                let over = asked.elapsed().saturating_sub(Duration::from_millis(1));
                late.lost += over.saturating_sub(Duration::from_micros(500));
                late.worst = late.worst.max(over);
            }
            late.watched = t0.elapsed();
            late
        });
        Clock {
            stop,
            watcher: Some(watcher),
        }
    }

    /// Stop watching; whether a wall-clock `bound` of `test`, which leaves `slack` over what the
    /// code needs, can be judged ([`Lateness::judged`]).
    pub fn kept_time(self, test: &str, bound: &str, slack: Duration) -> bool {
        self.lateness().judged(test, bound, slack)
    }

    /// Stop watching: how the machine kept time.
    pub fn lateness(mut self) -> Lateness {
        self.finish()
    }

    fn finish(&mut self) -> Lateness {
        self.stop.store(true, Ordering::Relaxed);
        self.watcher
            .take()
            .and_then(|h| h.join().ok())
            .unwrap_or_default()
    }
}

impl Drop for Clock {
    fn drop(&mut self) {
        self.finish();
    }
}
