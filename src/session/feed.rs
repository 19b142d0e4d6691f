//! What the loop thread hands the screen: 10 ms min/max buckets of every trace for the last
//! ten minutes, the latest [`Live`] figures and the checkpoints. The loop locks once per bucket
//! (100 times a second at any sample rate); the UI decimates a window into one min/max pair
//! per screen column, so drawing cost does not grow with the sample rate.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex};

use crate::experiment::log::Record;
use crate::experiment::metrics::Checkpoint;
use crate::experiment::runner::{Live, Observer, RunInfo};
use crate::experiment::stop::StopReason;

/// Plant time per bucket, s.
pub const BUCKET_S: f64 = 0.01;
/// The longest window kept, s.
pub const MAX_WINDOW_S: f64 = 600.0;

/// Smallest and largest finite value seen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Span {
    pub lo: f64,
    pub hi: f64,
}

impl Default for Span {
    fn default() -> Self {
        Span {
            lo: f64::INFINITY,
            hi: f64::NEG_INFINITY,
        }
    }
}

impl Span {
    pub fn add(&mut self, x: f64) {
        if x.is_finite() {
            self.lo = self.lo.min(x);
            self.hi = self.hi.max(x);
        }
    }

    pub fn merge(&mut self, o: &Span) {
        self.lo = self.lo.min(o.lo);
        self.hi = self.hi.max(o.hi);
    }

    pub fn is_empty(&self) -> bool {
        self.lo > self.hi
    }
}

/// The traces over one bucket of plant time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bucket {
    /// Start of the bucket, s.
    pub t: f64,
    pub y: Span,
    pub ym: Span,
    pub r: Span,
    pub v: Span,
    /// Largest |y − y_m| and |V|.
    pub e_abs: f64,
    pub v_abs: f64,
    /// Sum of V² and the samples it is over (the RMS of the last T, merged exactly).
    pub v_sq: f64,
    pub n: f64,
}

impl Bucket {
    fn new(t: f64) -> Bucket {
        Bucket {
            t,
            y: Span::default(),
            ym: Span::default(),
            r: Span::default(),
            v: Span::default(),
            e_abs: 0.0,
            v_abs: 0.0,
            v_sq: 0.0,
            n: 0.0,
        }
    }

    fn add(&mut self, rec: &Record) {
        self.y.add(rec.y_mm);
        self.ym.add(rec.ym_mm);
        self.r.add(rec.r_mm);
        self.v.add(rec.v_V);
        let e = (rec.y_mm - rec.ym_mm).abs();
        if e.is_finite() {
            self.e_abs = self.e_abs.max(e);
        }
        self.v_abs = self.v_abs.max(rec.v_V.abs());
        if rec.v_V.is_finite() {
            self.v_sq += rec.v_V * rec.v_V;
            self.n += 1.0;
        }
    }

    fn merge(&mut self, o: &Bucket) {
        self.y.merge(&o.y);
        self.ym.merge(&o.ym);
        self.r.merge(&o.r);
        self.v.merge(&o.v);
        self.e_abs = self.e_abs.max(o.e_abs);
        self.v_abs = self.v_abs.max(o.v_abs);
        self.v_sq += o.v_sq;
        self.n += o.n;
    }
}

/// State shared between the loop (writer) and the screen (reader).
#[derive(Debug, Clone)]
pub struct Shared {
    pub info: RunInfo,
    pub buckets: VecDeque<Bucket>,
    pub live: Option<Live>,
    pub last: Option<Record>,
    pub checkpoints: Vec<Checkpoint>,
    /// Why the run ended, once it has.
    pub ended: Option<StopReason>,
    /// Buckets published since the start: `buckets` holds the last of them (a screen fed
    /// over a socket asks for the ones after the count it has).
    pub published: u64,
    /// A second estimate shown beside the controller's (replay --reestimate), and its label.
    pub reestimate: Option<(String, crate::control::Estimate)>,
}

pub type Feed = Arc<Mutex<Shared>>;

pub fn new_feed(info: RunInfo) -> Feed {
    Arc::new(Mutex::new(Shared {
        info,
        // Grown as needed: a feed of every 256th sample (an unpaced batch run) needs a few
        // thousand buckets for its ten minutes, a paced one 60 000.
        buckets: VecDeque::with_capacity(1024),
        live: None,
        last: None,
        checkpoints: Vec::new(),
        ended: None,
        published: 0,
        reestimate: None,
    }))
}

/// Lock the feed even if a panicking writer poisoned it (the data is still good to show).
pub fn lock(feed: &Feed) -> std::sync::MutexGuard<'_, Shared> {
    feed.lock().unwrap_or_else(|p| p.into_inner())
}

/// The loop's side: accumulates a bucket, publishes it when complete.
pub struct FeedObserver {
    feed: Feed,
    current: Option<Bucket>,
}

impl FeedObserver {
    pub fn new(feed: Feed) -> FeedObserver {
        FeedObserver {
            feed,
            current: None,
        }
    }

    fn publish(&mut self, rec: &Record, live: Live) {
        let mut s = lock(&self.feed);
        if let Some(b) = self.current.take() {
            s.push_bucket(b);
            s.published += 1;
        }
        s.live = Some(live);
        s.last = Some(*rec);
    }

    /// Drop everything shown (replay seeks), the end of the run too.
    pub fn clear(&mut self) {
        self.current = None;
        let mut s = lock(&self.feed);
        s.buckets.clear();
        s.checkpoints.clear();
        s.live = None;
        s.last = None;
        s.ended = None;
    }
}

impl Observer for FeedObserver {
    fn sample(&mut self, rec: &Record, live: &dyn Fn() -> Live) {
        let start = (rec.t_s / BUCKET_S).floor() * BUCKET_S;
        match &mut self.current {
            Some(b) if (rec.t_s - b.t) < BUCKET_S - 1e-9 => b.add(rec),
            _ => {
                if self.current.is_some() {
                    self.publish(rec, live());
                }
                let mut b = Bucket::new(start);
                b.add(rec);
                self.current = Some(b);
            }
        }
    }

    fn checkpoint(&mut self, cp: &Checkpoint) {
        let mut s = lock(&self.feed);
        if !s.checkpoints.iter().any(|c| c.t0_s == cp.t0_s) {
            s.checkpoints.push(*cp);
        }
    }
}

/// One screen's worth of the traces: a window decimated to one bucket per column.
#[derive(Debug, Clone, Default)]
pub struct View {
    /// [t_start, t_end] of the window, s.
    pub window: [f64; 2],
    pub columns: Vec<Bucket>,
}

impl Shared {
    /// Add `b` at the end, dropping what is then more than [`MAX_WINDOW_S`] older than it.
    pub fn push_bucket(&mut self, b: Bucket) {
        let keep = (MAX_WINDOW_S / BUCKET_S) as usize;
        while self
            .buckets
            .front()
            .is_some_and(|f| b.t - f.t >= MAX_WINDOW_S - 1e-9 || self.buckets.len() >= keep)
        {
            self.buckets.pop_front();
        }
        self.buckets.push_back(b);
    }

    /// Everything but the bucket history (what a frame copies out under the lock).
    pub fn clone_without_buckets(&self) -> Shared {
        Shared {
            info: self.info.clone(),
            buckets: Default::default(),
            live: self.live,
            last: self.last,
            checkpoints: self.checkpoints.clone(),
            ended: self.ended.clone(),
            published: self.published,
            reestimate: self.reestimate.clone(),
        }
    }

    /// The largest |V| over the last `window_s` of plant time the feed holds (None: no data).
    pub fn v_max_over(&self, window_s: f64) -> Option<f64> {
        let end = self.buckets.back()?.t + BUCKET_S;
        let first = self
            .buckets
            .partition_point(|b| b.t < end - window_s - 1e-9);
        self.buckets
            .range(first..)
            .map(|b| b.v_abs)
            .reduce(f64::max)
    }

    /// The RMS of V over the last `window_s` of plant time, as far as the feed holds it (None
    /// before a sample).
    pub fn v_rms_over(&self, window_s: f64) -> Option<f64> {
        let end = self.buckets.back()?.t + BUCKET_S;
        let first = self
            .buckets
            .partition_point(|b| b.t < end - window_s - 1e-9);
        let (sq, n) = self
            .buckets
            .range(first..)
            .fold((0.0, 0.0), |(s, n), b| (s + b.v_sq, n + b.n));
        (n > 0.0).then(|| (sq / n).sqrt())
    }

    /// The last `window_s` of plant time as at most `columns` buckets.
    pub fn view(&self, window_s: f64, columns: usize) -> View {
        let columns = columns.max(1);
        let end = self
            .buckets
            .back()
            .map(|b| b.t + BUCKET_S)
            .unwrap_or(window_s)
            .max(window_s);
        let start = end - window_s;
        let width = window_s / columns as f64;
        let mut out: Vec<Bucket> = Vec::with_capacity(columns);
        let first = self.buckets.partition_point(|b| b.t < start);
        for b in self.buckets.range(first..) {
            let col = ((b.t - start) / width) as usize;
            let col_t = start + col as f64 * width;
            match out.last_mut() {
                Some(last) if (last.t - col_t).abs() < 1e-9 => last.merge(b),
                _ => {
                    let mut c = *b;
                    c.t = col_t;
                    out.push(c);
                }
            }
        }
        View {
            window: [start, end],
            columns: out,
        }
    }
}
