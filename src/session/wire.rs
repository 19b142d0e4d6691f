//! The messages between a run and its screens, and how they travel: each message is a 4-byte
//! big-endian length, then that many bytes of JSON (serde_json, externally tagged enums). A run
//! reads requests of at most [`MAX_REQUEST`] bytes — a longer length is refused from its prefix,
//! before anything is allocated for it — and a screen reads replies of at most [`MAX_MESSAGE`],
//! its buffer growing with the bytes that actually arrive. JSON writes a NaN (a missing sample's
//! y, the θ of a controller without estimator) as `null`; the readers here take `null` back as
//! NaN.
//!
//! A screen sends one [`Request`]:
//! - `"Status"`: the run answers `{"Status": RunStatus}` and closes (what `ppybench ls` shows);
//! - `"Stop"`: the run answers `"Stopping"`, stops safely (0 V, the log's footer, reason
//!   `stopped by request`), then answers `{"Stopped": "<reason>"}` once it has ended;
//! - `{"Watch": {"fps": F}}`: the run answers with [`Frame`]s, at most F a second, for as long
//!   as the screen reads them. The first has `reset` and `info` set and holds every checkpoint
//!   so far and the start of the run's history (up to the feed's ten minutes of 10 ms buckets,
//!   at most [`FRAME_BUCKETS`] a frame: the frames right after it bring the rest); each next
//!   one the buckets and checkpoints published since, and the latest figures. A screen that
//!   reads slowly gets fewer frames, never older ones, and never holds the run up: a frame is
//!   built only when the last one has gone out. While watching, the screen may send `"Stop"`
//!   on the same connection (its confirmed stop key).
//!
//! A run serves a few screens at once (see `session::server` for the numbers); one it has no
//! room for is answered `{"Busy": "<why>"}` and closed.
//!
//! Compatibility: fields are only ever added, and added as optional (`#[serde(default)]`), so a
//! screen reads a run older than itself; an older screen ignores the fields it does not know
//! (serde's default). [`RunStatus::name`] and [`RunStatus::tty`] came after protocol 1 began.

use std::io::{Read, Write};

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Deserializer, Serialize};

use crate::control::Estimate;
use crate::experiment::drying::{DryingGlance, DryingState, DryingStatus, Forecast};
use crate::experiment::guard::GuardStats;
use crate::experiment::log::Record;
use crate::experiment::metrics::Checkpoint;
use crate::experiment::pacer::TimingStats;
use crate::experiment::runner::{Live, RunInfo};
use crate::plant::LinkCounters;
use crate::session::feed::{Bucket, Span};

/// The wire format's version, in every [`RunStatus`].
pub const PROTOCOL: u32 = 1;

/// The largest message a screen accepts (a frame), bytes.
pub const MAX_MESSAGE: usize = 64 << 20;

/// The largest request a run accepts, bytes (its requests are a few dozen).
pub const MAX_REQUEST: usize = 4096;

/// The most buckets one frame carries: a screen's first frames bring a long history in
/// pieces, so no frame costs either side more than about half a megabyte.
pub const FRAME_BUCKETS: usize = 2048;

/// What a message that is not one of ours was: another program's socket, not a run.
#[derive(Debug)]
pub struct NotOurs(pub String);

impl std::fmt::Display for NotOurs {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for NotOurs {}

/// A message as it goes on the wire: the length, then the JSON.
pub fn encode<T: Serialize>(msg: &T) -> std::io::Result<Vec<u8>> {
    let mut out = vec![0u8; 4];
    serde_json::to_writer(&mut out, msg).map_err(std::io::Error::other)?;
    let len = (out.len() - 4) as u32;
    out[..4].copy_from_slice(&len.to_be_bytes());
    Ok(out)
}

/// Write `msg` as one length-prefixed message.
pub fn send<T: Serialize>(out: &mut impl Write, msg: &T) -> std::io::Result<()> {
    out.write_all(&encode(msg)?)?;
    out.flush()
}

/// The body length a 4-byte prefix announces, if it is at most `max`.
pub fn body_len(prefix: [u8; 4], max: usize) -> Result<usize, NotOurs> {
    let len = u32::from_be_bytes(prefix) as usize;
    if len > max {
        return Err(NotOurs(format!(
            "a message of {len} bytes, more than the {max} allowed"
        )));
    }
    Ok(len)
}

/// A message's body as one of ours.
pub fn decode<T: for<'de> Deserialize<'de>>(body: &[u8]) -> Result<T, NotOurs> {
    serde_json::from_slice(body)
        .map_err(|e| NotOurs(format!("not a message of ours ({})", cut(&e.to_string()))))
}

/// The most characters of a peer's words an error quotes (serde quotes what it did not
/// expect, and a peer's 60-MB string became a 60-MB error).
const MAX_QUOTED: usize = 200;

/// `text` to at most [`MAX_QUOTED`] characters, saying how much more there was.
fn cut(text: &str) -> String {
    match text.char_indices().nth(MAX_QUOTED) {
        Some((at, _)) => format!("{}… ({} more bytes)", &text[..at], text.len() - at),
        None => text.to_string(),
    }
}

/// Read one message of at most [`MAX_MESSAGE`] bytes; `Ok(None)` at a clean end of the stream.
pub fn recv<T: for<'de> Deserialize<'de>>(input: &mut impl Read) -> Result<Option<T>> {
    recv_at_most(input, MAX_MESSAGE)
}

/// Read one message of at most `max` bytes; `Ok(None)` at a clean end of the stream. The
/// body's buffer grows with what arrives, not with what the prefix promises; a message too long
/// or not ours is a [`NotOurs`] error.
pub fn recv_at_most<T: for<'de> Deserialize<'de>>(
    input: &mut impl Read,
    max: usize,
) -> Result<Option<T>> {
    let mut prefix = [0u8; 4];
    match input.read_exact(&mut prefix) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Ok(None),
        Err(e) => return Err(e.into()),
    }
    let len = body_len(prefix, max)?;
    let mut body = Vec::with_capacity(len.min(64 << 10));
    input
        .take(len as u64)
        .read_to_end(&mut body)
        .context("reading a message")?;
    if body.len() < len {
        bail!(
            "reading a message: the stream ended after {} of its {len} bytes",
            body.len()
        );
    }
    Ok(Some(decode(&body)?))
}

/// What a screen asks of a run.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub enum Request {
    Status,
    Watch { fps: f64 },
    Stop,
}

/// What a run answers.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub enum Reply {
    Status(RunStatus),
    Frame(Box<Frame>),
    Stopping,
    /// The run has ended, for this reason.
    Stopped(String),
    /// The run serves as many screens as it can already: this one is refused, and why.
    Busy(String),
}

/// A run as `ppybench ls` lists it.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct RunStatus {
    pub protocol: u32,
    pub id: String,
    pub pid: u32,
    pub profile: String,
    pub controller: String,
    pub plant: String,
    /// Plant time done and planned, s.
    pub elapsed_s: f64,
    pub total_s: f64,
    pub log: Option<String>,
    /// When the run started, s since the Unix epoch.
    pub started_unix_s: f64,
    /// Why it ended, once it has.
    pub ended: Option<String>,
    /// The name it was given (`--name`), if any.
    #[serde(default)]
    pub name: Option<String>,
    /// The terminal it was started from (its standard input's or output's), if any.
    #[serde(default)]
    pub tty: Option<String>,
}

/// NaN for `null`.
fn nan_if_null<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// A number that may be NaN (`null` on the wire).
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
#[serde(transparent)]
pub struct F(#[serde(deserialize_with = "nan_if_null")] pub f64);

fn f4(a: [f64; 4]) -> [F; 4] {
    a.map(F)
}

fn u4(a: [F; 4]) -> [f64; 4] {
    a.map(|x| x.0)
}

/// One update of a watching screen (see the module's doc).
#[derive(Debug, Clone, Serialize, Deserialize, Default)]
pub struct Frame {
    /// Drop what was shown before: this frame holds the whole history.
    pub reset: bool,
    pub info: Option<WireInfo>,
    /// Buckets as `[t, y lo, y hi, y_m lo, y_m hi, r lo, r hi, V lo, V hi, |e|, |V|, ΣV², n]`.
    pub buckets: Vec<[F; 13]>,
    /// The run's count of buckets published after these.
    pub published: u64,
    /// Checkpoints after the first `checkpoints_before`.
    pub checkpoints_before: usize,
    pub checkpoints: Vec<WireCheckpoint>,
    pub live: Option<WireLive>,
    pub last: Option<WireRecord>,
    pub ended: Option<String>,
}

impl From<&Bucket> for [F; 13] {
    fn from(b: &Bucket) -> [F; 13] {
        [
            b.t, b.y.lo, b.y.hi, b.ym.lo, b.ym.hi, b.r.lo, b.r.hi, b.v.lo, b.v.hi, b.e_abs,
            b.v_abs, b.v_sq, b.n,
        ]
        .map(F)
    }
}

/// A bucket back from the wire (an empty span, ±∞ in the feed, travels as `null`s).
pub fn bucket(a: &[F; 13]) -> Bucket {
    let span = |lo: F, hi: F| {
        if lo.0.is_nan() || hi.0.is_nan() {
            Span::default()
        } else {
            Span { lo: lo.0, hi: hi.0 }
        }
    };
    Bucket {
        t: a[0].0,
        y: span(a[1], a[2]),
        ym: span(a[3], a[4]),
        r: span(a[5], a[6]),
        v: span(a[7], a[8]),
        e_abs: a[9].0,
        v_abs: a[10].0,
        v_sq: a[11].0,
        n: a[12].0,
    }
}

/// [`RunInfo`] on the wire.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct WireInfo {
    pub profile: String,
    pub controller: String,
    pub plant: String,
    pub seed: u64,
    pub h: f64,
    pub duration_s: f64,
    pub v_limit: f64,
    pub v_warn: f64,
    pub theta_bounds: (f64, f64),
    pub log_path: Option<String>,
    pub metric_window_s: f64,
    pub checkpoint_every_s: f64,
}

impl From<&RunInfo> for WireInfo {
    fn from(i: &RunInfo) -> WireInfo {
        WireInfo {
            profile: i.profile.clone(),
            controller: i.controller.clone(),
            plant: i.plant.clone(),
            seed: i.seed,
            h: i.h,
            duration_s: i.duration_s,
            v_limit: i.v_limit,
            v_warn: i.v_warn,
            theta_bounds: i.theta_bounds,
            log_path: i.log_path.as_ref().map(|p| p.display().to_string()),
            metric_window_s: i.metric_window_s,
            checkpoint_every_s: i.checkpoint_every_s,
        }
    }
}

impl From<WireInfo> for RunInfo {
    fn from(i: WireInfo) -> RunInfo {
        RunInfo {
            profile: i.profile,
            controller: i.controller,
            plant: i.plant,
            seed: i.seed,
            h: i.h,
            duration_s: i.duration_s,
            v_limit: i.v_limit,
            v_warn: i.v_warn,
            theta_bounds: i.theta_bounds,
            log_path: i.log_path.map(Into::into),
            metric_window_s: i.metric_window_s,
            checkpoint_every_s: i.checkpoint_every_s,
        }
    }
}

/// [`Live`] on the wire.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct WireLive {
    pub k: u64,
    pub total: u64,
    pub h: f64,
    pub saturated_samples: u64,
    pub above_warn_s: F,
    pub longest_above_warn_s: F,
    pub current_above_warn_s: F,
    pub v_max_abs: F,
    pub p_bound_samples: u64,
    pub v_requested: F,
    pub rolling: Option<(F, F)>,
    pub estimate: Option<([F; 4], F, bool)>,
    /// The plant's link counters, every one (zero for the simulated plant).
    pub counters: LinkCounters,
    pub dropped: u64,
    pub achieved_hz: F,
    pub jitter_p99_s: F,
    /// The drying observer's figures the screen shows (absent from a run before it).
    #[serde(default)]
    pub drying: Option<WireDrying>,
}

/// What a screen shows of the drying observer, on the wire.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct WireDrying {
    /// [`DryingStatus::code`].
    pub status: u8,
    pub d_ratio: F,
    pub cm_ratio: F,
    pub d_rate_per_h: F,
    pub cm_rate_per_h: F,
    pub v_needed: F,
    /// (in, early, late) s when a crossing is forecast; `beyond_s` when none is within it.
    pub forecast: Option<[F; 3]>,
    pub beyond_s: Option<F>,
    pub true_d_ratio: F,
    pub true_cm_ratio: F,
    pub warn_horizon_s: F,
}

impl From<&DryingGlance> for WireDrying {
    fn from(g: &DryingGlance) -> WireDrying {
        let s = &g.state;
        WireDrying {
            status: s.status.code(),
            d_ratio: F(s.d_ratio),
            cm_ratio: F(s.cm_ratio),
            d_rate_per_h: F(s.d_rate_per_h),
            cm_rate_per_h: F(s.cm_rate_per_h),
            v_needed: F(s.v_needed),
            forecast: match s.forecast {
                Forecast::In {
                    in_s,
                    early_s,
                    late_s,
                } => Some([F(in_s), F(early_s), F(late_s)]),
                _ => None,
            },
            beyond_s: match s.forecast {
                Forecast::Beyond(h) => Some(F(h)),
                _ => None,
            },
            true_d_ratio: F(s.true_d_ratio),
            true_cm_ratio: F(s.true_cm_ratio),
            warn_horizon_s: F(g.warn_horizon_s),
        }
    }
}

impl From<WireDrying> for DryingGlance {
    fn from(w: WireDrying) -> DryingGlance {
        let mut state = DryingState::new(DryingStatus::from_code(w.status));
        state.d_ratio = w.d_ratio.0;
        state.cm_ratio = w.cm_ratio.0;
        state.d_rate_per_h = w.d_rate_per_h.0;
        state.cm_rate_per_h = w.cm_rate_per_h.0;
        state.v_needed = w.v_needed.0;
        state.forecast = match (w.forecast, w.beyond_s) {
            // An infinite late edge goes as null, back as NaN: infinite again.
            (Some([i, e, l]), _) => Forecast::In {
                in_s: i.0,
                early_s: e.0,
                late_s: if l.0.is_nan() { f64::INFINITY } else { l.0 },
            },
            (None, Some(h)) => Forecast::Beyond(h.0),
            (None, None) => Forecast::Unknown,
        };
        state.true_d_ratio = w.true_d_ratio.0;
        state.true_cm_ratio = w.true_cm_ratio.0;
        DryingGlance {
            state,
            warn_horizon_s: w.warn_horizon_s.0,
        }
    }
}

impl From<&Live> for WireLive {
    fn from(l: &Live) -> WireLive {
        let g = &l.guard;
        WireLive {
            k: l.k,
            total: l.total,
            h: l.h,
            saturated_samples: g.saturated_samples,
            above_warn_s: F(g.above_warn_s),
            longest_above_warn_s: F(g.longest_above_warn_s),
            current_above_warn_s: F(g.current_above_warn_s),
            v_max_abs: F(g.v_max_abs),
            p_bound_samples: g.p_bound_samples,
            v_requested: F(l.v_requested),
            rolling: l.rolling.map(|(a, m)| (F(a), F(m))),
            estimate: l.estimate.map(|e| (f4(e.theta), F(e.trace_p), e.p_bound)),
            counters: l.counters,
            dropped: l.dropped,
            achieved_hz: F(l.timing.achieved_hz),
            jitter_p99_s: F(l.timing.jitter_p99_s),
            drying: l.drying.as_ref().map(WireDrying::from),
        }
    }
}

impl From<WireLive> for Live {
    fn from(l: WireLive) -> Live {
        Live {
            k: l.k,
            total: l.total,
            h: l.h,
            guard: GuardStats {
                saturated_samples: l.saturated_samples,
                above_warn_s: l.above_warn_s.0,
                longest_above_warn_s: l.longest_above_warn_s.0,
                current_above_warn_s: l.current_above_warn_s.0,
                v_max_abs: l.v_max_abs.0,
                p_bound_samples: l.p_bound_samples,
            },
            v_requested: l.v_requested.0,
            rolling: l.rolling.map(|(a, m)| (a.0, m.0)),
            estimate: l.estimate.map(|(theta, trace_p, p_bound)| Estimate {
                theta: u4(theta),
                trace_p: trace_p.0,
                p_bound,
            }),
            counters: l.counters,
            dropped: l.dropped,
            timing: TimingStats {
                achieved_hz: l.achieved_hz.0,
                jitter_p99_s: l.jitter_p99_s.0,
            },
            drying: l.drying.map(DryingGlance::from),
        }
    }
}

/// A [`Record`] field's type on the wire: a number as an [`F`] (NaN as `null`), the flags as
/// they are.
pub trait OnWire: Copy {
    type Wire;
    fn to_wire(self) -> Self::Wire;
    fn from_wire(w: Self::Wire) -> Self;
}

impl OnWire for f64 {
    type Wire = F;
    fn to_wire(self) -> F {
        F(self)
    }
    fn from_wire(w: F) -> f64 {
        w.0
    }
}

impl OnWire for u32 {
    type Wire = u32;
    fn to_wire(self) -> u32 {
        self
    }
    fn from_wire(w: u32) -> u32 {
        w
    }
}

impl<const N: usize> OnWire for [f64; N] {
    type Wire = [F; N];
    fn to_wire(self) -> [F; N] {
        self.map(F)
    }
    fn from_wire(w: [F; N]) -> [f64; N] {
        w.map(|x| x.0)
    }
}

/// [`WireRecord`] from the core's declaration of the log's fields
/// (`ppybench_core::log_record_fields`): a field each, under its wire key.
macro_rules! wire_record {
    ($(
        $(#[$doc:meta])*
        $field:ident $(as $wire:literal)?: $ty:ty { $($columns:tt)+ }
    )+) => {
        /// [`Record`] on the wire: its fields, under their names (or the key the declaration
        /// gives), numbers as [`F`].
        #[allow(non_snake_case)]
        #[derive(Debug, Clone, Copy, Serialize, Deserialize)]
        pub struct WireRecord {
            $( $(#[serde(rename = $wire)])? pub $field: <$ty as OnWire>::Wire, )+
        }

        impl From<&Record> for WireRecord {
            fn from(r: &Record) -> WireRecord {
                WireRecord {
                    $( $field: OnWire::to_wire(r.$field), )+
                }
            }
        }

        impl From<WireRecord> for Record {
            fn from(r: WireRecord) -> Record {
                Record {
                    $( $field: OnWire::from_wire(r.$field), )+
                }
            }
        }
    };
}

ppybench_core::log_record_fields!(wire_record);

/// [`Checkpoint`] on the wire.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct WireCheckpoint {
    pub t0_s: F,
    pub t_h: F,
    pub t_end_s: F,
    pub e_a: F,
    pub e_m: F,
    pub v_max: F,
    pub v_rms: F,
    pub samples: u64,
    pub missing: u64,
    #[serde(default)]
    pub final_window: bool,
}

impl From<&Checkpoint> for WireCheckpoint {
    fn from(c: &Checkpoint) -> WireCheckpoint {
        WireCheckpoint {
            t0_s: F(c.t0_s),
            t_h: F(c.t_h),
            t_end_s: F(c.t_end_s),
            e_a: F(c.e_a),
            e_m: F(c.e_m),
            v_max: F(c.v_max),
            v_rms: F(c.v_rms),
            samples: c.samples,
            missing: c.missing,
            final_window: c.final_window,
        }
    }
}

impl From<WireCheckpoint> for Checkpoint {
    fn from(c: WireCheckpoint) -> Checkpoint {
        Checkpoint {
            t0_s: c.t0_s.0,
            t_h: c.t_h.0,
            t_end_s: c.t_end_s.0,
            e_a: c.e_a.0,
            e_m: c.e_m.0,
            v_max: c.v_max.0,
            v_rms: c.v_rms.0,
            samples: c.samples,
            missing: c.missing,
            final_window: c.final_window,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::log::N_COLUMNS;

    /// A peer's long string is quoted in part, so an error stays a line.
    #[test]
    fn an_error_quotes_a_peer_in_part() {
        let body = format!("{{\"{}\": 1}}", "a".repeat(1_000_000));
        let NotOurs(why) = decode::<Request>(body.as_bytes()).unwrap_err();
        assert!(why.len() < 400, "{} bytes", why.len());
        assert!(why.contains("more bytes)"), "{why}");
    }

    /// A reader of `bytes` that counts what is read from it.
    struct Counted<'a> {
        bytes: &'a [u8],
        read: usize,
    }

    impl Read for Counted<'_> {
        fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
            let n = buf.len().min(self.bytes.len() - self.read);
            buf[..n].copy_from_slice(&self.bytes[self.read..self.read + n]);
            self.read += n;
            Ok(n)
        }
    }

    #[test]
    fn a_long_message_is_refused_from_its_prefix_and_a_promise_allocates_nothing() {
        // A request longer than a run takes: refused after the prefix, nothing else read.
        let mut long = vec![0, 0, 0x10, 1];
        long.extend(std::iter::repeat_n(b' ', 4097));
        let mut input = Counted {
            bytes: &long,
            read: 0,
        };
        let err = recv_at_most::<Request>(&mut input, MAX_REQUEST).unwrap_err();
        assert!(err.chain().any(|c| c.is::<NotOurs>()), "{err:#}");
        assert_eq!(input.read, 4);
        // 64 MiB promised, 10 bytes sent: an error at the end of those, not 64 MiB taken.
        let mut promise = vec![0x04, 0, 0, 0];
        promise.extend_from_slice(b"0123456789");
        let err = recv::<Reply>(&mut promise.as_slice()).unwrap_err();
        assert!(
            format!("{err:#}").contains("after 10 of its 67108864 bytes"),
            "{err:#}"
        );
        // More than a screen takes.
        let err = recv::<Reply>(&mut [0x7f, 0, 0, 0].as_slice()).unwrap_err();
        assert!(err.chain().any(|c| c.is::<NotOurs>()), "{err:#}");
        // What another program says is not ours.
        let err = recv::<Reply>(&mut b"\0\0\0\x05hello".as_slice()).unwrap_err();
        assert!(err.chain().any(|c| c.is::<NotOurs>()), "{err:#}");
        // Every request fits the limit by far.
        for req in [
            Request::Status,
            Request::Stop,
            Request::Watch { fps: 1e300 },
        ] {
            assert!(encode(&req).unwrap().len() < MAX_REQUEST / 16);
        }
    }

    #[test]
    fn a_status_without_the_newer_fields_reads_and_an_old_screen_ignores_them() {
        let old = r#"{"protocol":1,"id":"3","pid":77,"profile":"batch-one","controller":"adaptive",
            "plant":"sim","elapsed_s":1.5,"total_s":600.0,"log":null,"started_unix_s":1.0,
            "ended":null}"#;
        let st: RunStatus = serde_json::from_str(old).unwrap();
        assert_eq!((st.name, st.tty), (None, None));
        /// What a screen of the first protocol-1 version read.
        #[derive(Deserialize)]
        #[allow(dead_code)]
        struct FirstStatus {
            protocol: u32,
            id: String,
            pid: u32,
            elapsed_s: f64,
        }
        let new = RunStatus {
            name: Some("anna".into()),
            tty: Some("/dev/pts/3".into()),
            ..serde_json::from_str(old).unwrap()
        };
        let text = serde_json::to_string(&new).unwrap();
        let seen: FirstStatus = serde_json::from_str(&text).unwrap();
        assert_eq!((seen.id.as_str(), seen.pid), ("3", 77));
        let back: RunStatus = serde_json::from_str(&text).unwrap();
        assert_eq!(back, new);
    }

    #[test]
    fn nan_and_empty_spans_survive_the_trip() {
        let mut b = Bucket {
            t: 1.5,
            y: Span::default(),
            ym: Span { lo: -0.5, hi: 0.25 },
            r: Span::default(),
            v: Span { lo: 0.1, hi: 0.2 },
            e_abs: 0.01,
            v_abs: 0.2,
            v_sq: 0.4,
            n: 10.0,
        };
        let mut buf = Vec::new();
        let frame = Frame {
            buckets: vec![(&b).into()],
            ..Frame::default()
        };
        send(&mut buf, &Reply::Frame(Box::new(frame))).unwrap();
        let Some(Reply::Frame(back)) = recv::<Reply>(&mut buf.as_slice()).unwrap() else {
            panic!("not a frame");
        };
        let got = bucket(&back.buckets[0]);
        assert!(got.y.is_empty() && got.r.is_empty());
        b.y = Span::default();
        assert_eq!(got, b);
        // y, y_raw, θ̂ and trace(P) missing, as NaN.
        let rec = Record {
            t_s: 0.001,
            r_mm: 0.1,
            ym_mm: 0.1,
            v_V: 0.2,
            flags: 1,
            ..Record::from_cells(&[f64::NAN; N_COLUMNS])
        };
        let text = serde_json::to_string(&WireRecord::from(&rec)).unwrap();
        // The keys screens of other versions read.
        for key in [
            r#""t_s":0.001,"r_mm":0.1,"ym_mm":0.1,"y_mm":null,"yraw_mm":null,"v_v":0.2,"#,
            r#""theta":[null,null,null,null],"trace_p":null,"flags":1"#,
        ] {
            assert!(text.contains(key), "{text}");
        }
        let back: Record = serde_json::from_str::<WireRecord>(&text).unwrap().into();
        assert!(back.y_mm.is_nan() && back.theta[3].is_nan());
        assert_eq!(back.v_V, 0.2);
        // Every link counter reaches an attached screen.
        let mut counters = LinkCounters {
            crc_errors: 1,
            protocol_errors: 2,
            sequence_gaps: 3,
            late_answers: 4,
            missing_samples: 5,
            clamped_commands: 6,
            stop_ack_missing: true,
            answer_p99_us: 7,
            answer_max_us: 8,
            ..LinkCounters::default()
        };
        counters.device_errors[3] = 9;
        let live = Live {
            k: 1,
            total: 2,
            h: 1e-3,
            guard: Default::default(),
            v_requested: 0.1,
            rolling: None,
            estimate: None,
            counters,
            dropped: 0,
            timing: Default::default(),
            drying: None,
        };
        let text = serde_json::to_string(&WireLive::from(&live)).unwrap();
        let back: Live = serde_json::from_str::<WireLive>(&text).unwrap().into();
        assert_eq!(back.counters, counters);
        // A clean end of the stream is no message.
        assert!(recv::<Reply>(&mut [].as_slice()).unwrap().is_none());
    }
}
