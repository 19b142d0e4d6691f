//! The paper's tracking-error metrics (eq. 34, 35) at checkpoints, and a rolling version for
//! live display. Pure: samples in, numbers out, no clock.
//!
//! ```text
//! e_a = ∫ |y − y_m| dt / ∫ |y_m| dt        e_m = max |y − y_m| / max |y_m|     over [t0, t0 + T)
//! ```
//!
//! **Samples and windows.** Sample times are placed on the grid of the sample period h
//! (k = round(t / h)), so window membership never depends on the last bits of t: a window
//! [t0, t0 + T) holds the samples k with round(t0/h) <= k < round(t0/h) + round(T/h). The
//! integrals use the rectangle rule over those samples (each sample stands for [t, t + h)), so
//! h cancels from e_a: e_a = Σ|y − y_m| / Σ|y_m|.
//!
//! **Checkpoints** start at t0 = 0, E, 2E, … (E = `checkpoint_every_s`) while the window fits
//! in the run's duration D; the last one is the window that ends with the run, t0 = D − T
//! (a 4-h run with T = 100 s and E = 30 min has 9: 0, 0.5 h, …, 3.5 h, 4 h − 100 s). It is not
//! repeated when it coincides with the last regular one. A run shorter than T has a single,
//! shorter window [0, D). A window is complete (and appears in [`Metrics::checkpoints`]) as soon
//! as its last sample is pushed, or when a later sample shows that it has passed.
//!
//! **Missing samples** (y or y_m not finite: pass NaN for a flagged sample) are left out of
//! the integrals and maxima; their voltage still counts for v_max and v_rms (it was applied).
//! A window without one valid sample has NaN metrics; a window where y_m is 0 throughout has
//! e_a, e_m = inf (or NaN when y = y_m too), as IEEE division gives.
//!
//! **Rolling figures** (live display only) are kept per bucket of 100 ms (at least one sample):
//! sums and maxima per bucket, so a sample costs O(1) and nothing per sample is searched. The
//! rolling window is the bucket of the newest sample and the floor(T / bucket) − 1 buckets
//! before it, so its older edge moves a bucket at a time: it spans the last T less at most one
//! bucket (two when the bucket does not divide T), or the whole run while that is shorter.
//! Checkpoints are exact, sample by sample.
//!
//! Feeding the same numbers in the same order gives bit-identical results, so a replay of a
//! log reproduces the live run when the run feeds the values as logged
//! ([`crate::experiment::record::Record::rounded`]).

use std::collections::VecDeque;

use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};

/// The metrics over one window.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Checkpoint {
    /// Start of the window, s.
    pub t0_s: f64,
    /// Start of the window, h.
    pub t_h: f64,
    /// End of the window, s (t0 + T, or the end of a run shorter than T).
    pub t_end_s: f64,
    /// Normalised average error (34).
    pub e_a: f64,
    /// Normalised maximum error (35).
    pub e_m: f64,
    /// max |V| over the window, V.
    pub v_max: f64,
    /// RMS of V over the window, V.
    pub v_rms: f64,
    /// Samples that entered e_a and e_m.
    pub samples: u64,
    /// Samples of the window left out as missing.
    pub missing: u64,
    /// The final window, the last T before the end (not on the checkpoint spacing): tables
    /// label it "final T".
    #[serde(default)]
    pub final_window: bool,
}

/// Sums and maxima of one window, added to sample by sample.
#[derive(Debug, Clone, Copy)]
struct Acc {
    t0_s: f64,
    t_end_s: f64,
    start_k: i64,
    end_k: i64,
    sum_e: f64,
    sum_ym: f64,
    max_e: f64,
    max_ym: f64,
    sum_v2: f64,
    max_v: f64,
    n_v: u64,
    samples: u64,
    missing: u64,
    final_window: bool,
}

impl Acc {
    fn new(t0_s: f64, t_end_s: f64, start_k: i64, end_k: i64) -> Acc {
        Acc {
            t0_s,
            t_end_s,
            start_k,
            end_k,
            sum_e: 0.0,
            sum_ym: 0.0,
            max_e: 0.0,
            max_ym: 0.0,
            sum_v2: 0.0,
            max_v: 0.0,
            n_v: 0,
            samples: 0,
            missing: 0,
            final_window: false,
        }
    }

    #[inline]
    fn add(&mut self, s: &Entry) {
        if s.valid {
            self.sum_e += s.ae;
            self.sum_ym += s.aym;
            self.max_e = self.max_e.max(s.ae);
            self.max_ym = self.max_ym.max(s.aym);
            self.samples += 1;
        } else {
            self.missing += 1;
        }
        if s.v.is_finite() {
            self.sum_v2 += s.v * s.v;
            self.max_v = self.max_v.max(s.v.abs());
            self.n_v += 1;
        }
    }

    fn checkpoint(&self) -> Checkpoint {
        let (e_a, e_m) = if self.samples == 0 {
            (f64::NAN, f64::NAN)
        } else {
            (self.sum_e / self.sum_ym, self.max_e / self.max_ym)
        };
        let (v_max, v_rms) = if self.n_v == 0 {
            (f64::NAN, f64::NAN)
        } else {
            (self.max_v, (self.sum_v2 / self.n_v as f64).sqrt())
        };
        Checkpoint {
            t0_s: self.t0_s,
            t_h: self.t0_s / 3600.0,
            t_end_s: self.t_end_s,
            e_a,
            e_m,
            v_max,
            v_rms,
            samples: self.samples,
            missing: self.missing,
            final_window: self.final_window,
        }
    }
}

/// One pushed sample as the windows see it.
#[derive(Debug, Clone, Copy)]
struct Entry {
    k: i64,
    ae: f64,
    aym: f64,
    v: f64,
    valid: bool,
}

/// A sample as the tail keeps it (for the window of an early stop): 32 bytes, a missing one
/// marked by `ae` = NaN (|y − y_m| of finite values never is).
#[derive(Debug, Clone, Copy)]
struct TailEntry {
    k: i64,
    ae: f64,
    aym: f64,
    v: f64,
}

impl TailEntry {
    fn entry(&self) -> Entry {
        let valid = !self.ae.is_nan();
        Entry {
            k: self.k,
            ae: if valid { self.ae } else { 0.0 },
            aym: self.aym,
            v: self.v,
            valid,
        }
    }
}

/// Sums and maxima of the valid samples of one rolling bucket.
#[derive(Debug, Clone, Copy)]
struct Bucket {
    /// Bucket number, floor(k / bucket size).
    b: i64,
    sum_e: f64,
    sum_ym: f64,
    max_e: f64,
    max_ym: f64,
    valid: u64,
}

impl Bucket {
    fn empty(b: i64) -> Bucket {
        Bucket {
            b,
            sum_e: 0.0,
            sum_ym: 0.0,
            max_e: 0.0,
            max_ym: 0.0,
            valid: 0,
        }
    }
}

/// Seconds per rolling bucket: the window's older edge moves 0.1 % of a 100-s T at a time,
/// and closing a bucket costs the loop next to nothing.
const BUCKET_S: f64 = 0.1;

/// Where the checkpoint schedule stands.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Next {
    /// Regular checkpoint number j (t0 = j·E), if it fits; else the final one.
    Regular(u64),
    Done,
}

/// e_a, e_m at checkpoints and over the last T, fed one sample at a time.
#[derive(Debug, Clone)]
pub struct Metrics {
    h: f64,
    /// 1 / h.
    rate: f64,
    window_s: f64,
    every_s: f64,
    duration_s: f64,
    /// Samples per window.
    n: i64,
    /// The run's length in samples.
    duration_k: i64,
    next: Next,
    /// Start of the last regular window scheduled (the final one is not repeated there).
    last_regular_start: Option<i64>,
    pending: Option<Acc>,
    active: Vec<Acc>,
    done: Vec<Checkpoint>,
    last_done_start: Option<i64>,
    /// Start of the pending window, or i64::MAX: the cheap test for "nothing to schedule".
    pending_start: i64,
    /// End of the first active window, or i64::MAX.
    first_end: i64,
    /// The last n samples pushed, oldest at `tail_pos` once full: only an early stop's
    /// final window reads them.
    tail: Vec<TailEntry>,
    tail_pos: usize,
    // Rolling window over buckets: the bucket being filled, the completed ones still in
    // reach (non-empty only), their running sums and monotonic max deques.
    bucket_len: i64,
    /// Buckets in a rolling window, floor(n / bucket_len) >= 1.
    buckets: i64,
    cur: Bucket,
    /// First index past the bucket being filled (i64::MIN before the first sample).
    cur_end_k: i64,
    closed: VecDeque<Bucket>,
    roll_sum_e: f64,
    roll_sum_ym: f64,
    roll_valid: u64,
    roll_max_e: VecDeque<(i64, f64)>,
    roll_max_ym: VecDeque<(i64, f64)>,
    evicted_since_resum: i64,
    last_k: Option<i64>,
    pushed: u64,
    ignored: u64,
    finished: bool,
}

/// Most windows open at once (T / E); the paper's settings have 1.
const MAX_OVERLAP: f64 = 1000.0;

/// Checkpoints a run may have (each keeps a table row): one a second for eleven days.
const MAX_CHECKPOINTS: f64 = 1e6;

/// Samples one window may hold: an early stop's last window is summed from its samples, kept
/// in the tail (32 bytes each), so this bounds the run's memory — 2²⁴ samples, 537 MB, a
/// 4.66-h window at 1 kHz (a window over the whole of the default 4-h run fits). A 10⁶-s window at 1 kHz once grew the tail by 110 MB/s until the
/// allocator aborted the run, its log without a footer (an audit).
const MAX_WINDOW_SAMPLES: f64 = 16_777_216.0;

fn positive(name: &str, x: f64) -> Result<()> {
    if !(x.is_finite() && x > 0.0) {
        bail!(
            "metrics: {name} must be a finite number > 0 (got {})",
            crate::config::short(x)
        );
    }
    Ok(())
}

impl Metrics {
    /// Metrics with window T = `window_s`, checkpoints every `checkpoint_every_s`, for a run
    /// of `duration_s` sampled every `h` s. Panics unless all four are finite and > 0 (a
    /// validated [`crate::experiment::Profile`] guarantees it); see [`Metrics::try_new`].
    pub fn new(window_s: f64, checkpoint_every_s: f64, duration_s: f64, h: f64) -> Metrics {
        match Metrics::try_new(window_s, checkpoint_every_s, duration_s, h) {
            Ok(m) => m,
            Err(e) => panic!("{e}"),
        }
    }

    /// As [`Metrics::new`], with an error for parameters that are not finite and > 0.
    pub fn try_new(
        window_s: f64,
        checkpoint_every_s: f64,
        duration_s: f64,
        h: f64,
    ) -> Result<Metrics> {
        positive("window T", window_s)?;
        positive("checkpoint spacing", checkpoint_every_s)?;
        positive("duration", duration_s)?;
        positive("sample period h", h)?;
        // Sample indices stay far from i64 overflow (and exact in f64).
        if duration_s / h > 1e15 || window_s / h > 1e15 {
            bail!("metrics: a run of {duration_s} s (window {window_s} s) at {h} s per sample has too many samples");
        }
        // In samples, not seconds: a spacing or window under one sample rounds to none, and
        // checkpoints every 1e-10 s once spun for ever at one sample, deaf to Ctrl-C.
        if checkpoint_every_s < h || window_s < h {
            bail!(
                "metrics: checkpoints every {checkpoint_every_s:?} s over a {window_s:?} s window: \
                 both must be at least one sample ({h:?} s)"
            );
        }
        // Windows in flight at once: each sample is added to every one of them.
        if window_s / checkpoint_every_s > MAX_OVERLAP {
            bail!(
                "metrics: checkpoints every {checkpoint_every_s} s with a {window_s} s window \
                 would overlap more than {MAX_OVERLAP} times"
            );
        }
        // A window longer than the run holds only the run's samples.
        let window_samples = (window_s.min(duration_s) / h).round();
        if window_samples > MAX_WINDOW_SAMPLES {
            bail!(
                "metrics: a {} s window at {} samples/s holds {} samples, more than the \
                 {MAX_WINDOW_SAMPLES} a window may keep in memory (32 bytes each, for the last \
                 window of a run stopped early): make it at most {} s",
                crate::config::short(window_s.min(duration_s)),
                crate::config::short(1.0 / h),
                crate::config::short(window_samples),
                crate::config::short(MAX_WINDOW_SAMPLES * h)
            );
        }
        if duration_s / checkpoint_every_s > MAX_CHECKPOINTS {
            bail!(
                "metrics: checkpoints every {checkpoint_every_s:?} s over {duration_s:?} s would be \
                 more than {MAX_CHECKPOINTS} checkpoints"
            );
        }
        let n = ((window_s / h).round() as i64).max(1);
        let duration_k = ((duration_s / h).round() as i64).max(1);
        let bucket_len = ((BUCKET_S / h).round() as i64).clamp(1, n);
        let mut m = Metrics {
            h,
            rate: 1.0 / h,
            window_s,
            every_s: checkpoint_every_s,
            duration_s,
            n,
            duration_k,
            next: Next::Regular(0),
            last_regular_start: None,
            pending: None,
            active: Vec::new(),
            done: Vec::new(),
            last_done_start: None,
            pending_start: i64::MAX,
            first_end: i64::MAX,
            tail: Vec::with_capacity(n.min(1 << 22) as usize),
            tail_pos: 0,
            bucket_len,
            buckets: n / bucket_len,
            cur: Bucket::empty(i64::MIN),
            cur_end_k: i64::MIN,
            closed: VecDeque::new(),
            roll_sum_e: 0.0,
            roll_sum_ym: 0.0,
            roll_valid: 0,
            roll_max_e: VecDeque::new(),
            roll_max_ym: VecDeque::new(),
            evicted_since_resum: 0,
            last_k: None,
            pushed: 0,
            ignored: 0,
            finished: false,
        };
        m.pending = m.schedule_next();
        m.refresh_marks();
        Ok(m)
    }

    /// The next window of the schedule, advancing it.
    fn schedule_next(&mut self) -> Option<Acc> {
        let Next::Regular(j) = self.next else {
            return None;
        };
        let t0 = j as f64 * self.every_s;
        let start = (t0 / self.h).round() as i64;
        if start + self.n <= self.duration_k {
            self.next = Next::Regular(j + 1);
            self.last_regular_start = Some(start);
            return Some(Acc::new(t0, t0 + self.window_s, start, start + self.n));
        }
        self.next = Next::Done;
        let start = (self.duration_k - self.n).max(0);
        if Some(start) == self.last_regular_start {
            return None;
        }
        let t0 = (self.duration_s - self.window_s).max(0.0);
        let mut acc = Acc::new(t0, self.duration_s, start, self.duration_k);
        acc.final_window = true;
        Some(acc)
    }

    /// Start times (s) of every checkpoint a full run will have, in order.
    pub fn planned_checkpoints(&self) -> Vec<f64> {
        let mut plan = Metrics {
            next: Next::Regular(0),
            last_regular_start: None,
            pending: None,
            active: Vec::new(),
            done: Vec::new(),
            tail: Vec::new(),
            closed: VecDeque::new(),
            roll_max_e: VecDeque::new(),
            roll_max_ym: VecDeque::new(),
            ..*self
        };
        std::iter::from_fn(|| plan.schedule_next().map(|a| a.t0_s)).collect()
    }

    fn close_active_before(&mut self, k: i64) {
        while let Some(first) = self.active.first() {
            if first.end_k > k {
                break;
            }
            let acc = self.active.remove(0);
            self.last_done_start = Some(acc.start_k);
            self.done.push(acc.checkpoint());
        }
    }

    /// One sample: time t (s), desired output y_m, output y (mm), applied voltage V.
    /// A sample whose time is not finite or not after the previous one is ignored (counted
    /// in [`Metrics::ignored`]); so is anything after [`Metrics::finish`].
    #[inline(always)]
    pub fn push(&mut self, t_s: f64, ym: f64, y: f64, v: f64) {
        let Some(k) = self.index(t_s) else {
            self.ignored += 1;
            return;
        };
        if self.finished {
            self.ignored += 1;
            return;
        }
        if self.last_k.is_some_and(|last| k <= last) {
            self.ignored += 1;
            return;
        }
        self.last_k = Some(k);
        self.pushed += 1;
        let valid = y.is_finite() && ym.is_finite();
        let entry = Entry {
            k,
            ae: if valid { (y - ym).abs() } else { 0.0 },
            aym: if valid { ym.abs() } else { 0.0 },
            v,
            valid,
        };

        // Windows that this sample shows to be over (gaps), then windows that start by now.
        if k >= self.first_end || k >= self.pending_start {
            self.open_and_close(k);
        }
        for acc in &mut self.active {
            acc.add(&entry);
        }
        if k + 1 >= self.first_end {
            self.close_active_before(k + 1);
            self.refresh_marks();
        }

        self.tail_push(TailEntry {
            k,
            ae: if valid { entry.ae } else { f64::NAN },
            aym: entry.aym,
            v,
        });
        self.roll_push(&entry);
    }

    #[cold]
    fn open_and_close(&mut self, k: i64) {
        self.close_active_before(k);
        while self.pending.as_ref().is_some_and(|p| p.start_k <= k) {
            if let Some(p) = self.pending.take() {
                self.active.push(p);
            }
            self.pending = self.schedule_next();
            self.close_active_before(k);
        }
        self.refresh_marks();
    }

    fn refresh_marks(&mut self) {
        self.pending_start = self.pending.as_ref().map_or(i64::MAX, |p| p.start_k);
        self.first_end = self.active.first().map_or(i64::MAX, |a| a.end_k);
    }

    #[inline]
    fn tail_push(&mut self, e: TailEntry) {
        if self.tail.len() < self.n as usize {
            self.tail.push(e);
        } else {
            self.tail[self.tail_pos] = e;
            self.tail_pos += 1;
            if self.tail_pos == self.tail.len() {
                self.tail_pos = 0;
            }
        }
    }

    /// The grid index round(t / h), or None for a time that is not finite or beyond ±4·10^15
    /// samples. Rounds half away from zero without a libm call.
    #[inline]
    fn index(&self, t_s: f64) -> Option<i64> {
        // A multiplication: a division here would sit on every sample's critical path.
        let x = t_s * self.rate;
        if x.is_nan() || x.abs() >= 4.0e15 {
            return None;
        }
        let t = x as i64;
        let f = x - t as f64;
        Some(t + (f >= 0.5) as i64 - (f <= -0.5) as i64)
    }

    #[inline]
    fn roll_push(&mut self, e: &Entry) {
        if e.k >= self.cur_end_k {
            self.next_bucket(e.k);
        }
        if e.valid {
            let c = &mut self.cur;
            c.sum_e += e.ae;
            c.sum_ym += e.aym;
            c.max_e = c.max_e.max(e.ae);
            c.max_ym = c.max_ym.max(e.aym);
            c.valid += 1;
        }
    }

    /// Close the bucket being filled and start the one of sample k; buckets that fell out of
    /// reach leave the running sums and maxima.
    #[cold]
    fn next_bucket(&mut self, k: i64) {
        let done = self.cur;
        if done.valid > 0 {
            self.roll_sum_e += done.sum_e;
            self.roll_sum_ym += done.sum_ym;
            self.roll_valid += done.valid;
            push_max(&mut self.roll_max_e, done.b, done.max_e);
            push_max(&mut self.roll_max_ym, done.b, done.max_ym);
            self.closed.push_back(done);
        }
        let b = k.div_euclid(self.bucket_len);
        self.cur = Bucket::empty(b);
        self.cur_end_k = (b + 1) * self.bucket_len;
        let oldest_kept = b - self.buckets + 1;
        while self.closed.front().is_some_and(|f| f.b < oldest_kept) {
            if let Some(old) = self.closed.pop_front() {
                self.roll_sum_e -= old.sum_e;
                self.roll_sum_ym -= old.sum_ym;
                self.roll_valid -= old.valid;
                self.evicted_since_resum += 1;
            }
        }
        evict_max(&mut self.roll_max_e, oldest_kept);
        evict_max(&mut self.roll_max_ym, oldest_kept);
        // Running sums drift by rounding; re-add from scratch once per window turnover
        // (O(1) amortised).
        if self.evicted_since_resum >= self.buckets {
            self.evicted_since_resum = 0;
            let (mut se, mut sy) = (0.0, 0.0);
            for x in &self.closed {
                se += x.sum_e;
                sy += x.sum_ym;
            }
            self.roll_sum_e = se;
            self.roll_sum_ym = sy;
        }
    }

    /// Checkpoints completed so far, in order of t0.
    pub fn checkpoints(&self) -> &[Checkpoint] {
        &self.done
    }

    /// (e_a, e_m) over the last T of samples (less at the start of a run); None while no
    /// valid sample is in reach or y_m has been 0 throughout.
    pub fn rolling(&self) -> Option<(f64, f64)> {
        let c = &self.cur;
        let max_ym = self.roll_max_ym.front().map_or(0.0, |x| x.1).max(c.max_ym);
        let max_e = self.roll_max_e.front().map_or(0.0, |x| x.1).max(c.max_e);
        let sum_e = self.roll_sum_e + c.sum_e;
        let sum_ym = self.roll_sum_ym + c.sum_ym;
        if self.roll_valid + c.valid == 0 || sum_ym <= 0.0 || max_ym <= 0.0 {
            return None;
        }
        Some((sum_e.max(0.0) / sum_ym, max_e / max_ym))
    }

    /// The run ended at `end_t_s`, the end of its last sample period (the last sample's time
    /// plus h; an earlier value is taken as that). Windows still open are dropped as incomplete;
    /// instead, if the run stopped before its planned end, the window of the last T before
    /// the stop, [end − T, end) (or [0, end) when the run was shorter than T), becomes the
    /// last checkpoint, as the scheduled final window would have been — unless it coincides
    /// with the last checkpoint already completed, or holds no sample. A run that reached its
    /// planned end has nothing left to close. Calling it again does nothing.
    pub fn finish(&mut self, end_t_s: f64) {
        if self.finished {
            return;
        }
        self.finished = true;
        if self.pending.is_none() && self.next == Next::Done && self.active.is_empty() {
            // Every scheduled window has been completed already.
            return;
        }
        self.active.clear();
        self.pending = None;
        self.next = Next::Done;
        self.refresh_marks();
        let Some(last_k) = self.last_k else { return };
        let (end_k, end_s) = match self.index(end_t_s) {
            Some(asked) if asked > last_k => (asked, end_t_s),
            _ => (last_k + 1, (last_k + 1) as f64 * self.h),
        };
        let start_k = (end_k - self.n).max(0);
        if self.last_done_start == Some(start_k) {
            return;
        }
        let mut acc = Acc::new((end_s - self.window_s).max(0.0), end_s, start_k, end_k);
        acc.final_window = true;
        // Oldest first, as pushed.
        let (newer, older) = self.tail.split_at(self.tail_pos);
        for e in older
            .iter()
            .chain(newer)
            .filter(|e| e.k >= start_k && e.k < end_k)
        {
            acc.add(&e.entry());
        }
        if acc.samples + acc.missing > 0 {
            self.done.push(acc.checkpoint());
        }
    }

    /// Samples accepted so far.
    pub fn samples(&self) -> u64 {
        self.pushed
    }

    /// Samples ignored (time not finite or not increasing, or after `finish`).
    pub fn ignored(&self) -> u64 {
        self.ignored
    }

    /// Samples in one window, round(T / h).
    pub fn window_samples(&self) -> u64 {
        self.n as u64
    }
}

fn push_max(q: &mut VecDeque<(i64, f64)>, k: i64, x: f64) {
    while q.back().is_some_and(|b| b.1 <= x) {
        q.pop_back();
    }
    q.push_back((k, x));
}

fn evict_max(q: &mut VecDeque<(i64, f64)>, oldest_kept: i64) {
    while q.front().is_some_and(|f| f.0 < oldest_kept) {
        q.pop_front();
    }
}
