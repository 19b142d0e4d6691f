//! `ppybench conform --port P`: the conformance checks of docs/protocol.md §12 against any
//! device (a board, `ppybench emulate`), one line per check; exit 0 when no check that ran
//! failed (a WARN — a revision-1.0 device — is not a failure), 1 otherwise, 2 for a bad
//! argument (a path that is not a serial port, a `--sign` voltage out of bounds), 128 + n on a
//! signal, after leaving the device idle. Each check opens its own session with HELLO, so one
//! failure does not hide the others, and the device is left idle at 0 V.
//!
//! Timing is judged on the device's own clock (`t_us`) wherever it can be, so that a loaded
//! host does not fail a correct device.

use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Result};
use clap::Args;
use serialport::ClearBuffer;

use crate::plant::serial::link::{Event, Link, LinkError, HELLO_RETRY};
use crate::plant::serial::protocol::{
    cobs_encode, crc32c, error_code, kind, status, Frame, Identity, SampleFrame, MAX_PERIOD_US,
    PROTOCOL_VERSION, SILENCE_STOP_US, WATCHDOG_US,
};
use crate::plant::serial::sequence;

mod cal_checks;
mod loop_checks;
use cal_checks::{
    check_cal_info, check_cal_refusals, check_cal_set, check_hold_frame, check_hold_refusals,
    check_hold_silence, check_hold_time, check_sense_stream,
};
use loop_checks::{
    check_caps_info, check_loop_param, check_loop_resend, check_loop_run, check_loop_start_refused,
    check_loop_status, check_loop_stop,
};

#[derive(Args, Debug)]
pub struct ConformArgs {
    /// The device's serial port (a board's, or the link of `ppybench emulate --link PATH`).
    #[arg(long, value_name = "PATH")]
    pub port: String,
    /// Baud rate (a UART's; USB CDC ignores it).
    #[arg(long, value_name = "B", default_value_t = 115_200, value_parser = clap::value_parser!(u32).range(1..))]
    pub baud: u32,
    /// Sample period of the streaming checks, µs: from the shortest the device takes (its ID's
    /// rate) to the protocol's 50 000 (default: the shortest).
    #[arg(long, value_name = "US", value_parser = clap::value_parser!(u32).range(1..))]
    pub period_us: Option<u32>,
    /// Also check clamping at the ends of the output range: drives v_max, then v_min, for
    /// one sample period each (no actuator attached, or one that takes them).
    #[arg(long)]
    pub drive: bool,
    /// Also check the sign convention: hold VOLTS for 0.5 s and expect y to rise (actuator
    /// and sensor mounted; keep it small, e.g. 0.2). 0.05 to 1.5 V in magnitude, and within
    /// the device's output range.
    #[arg(long, value_name = "VOLTS", allow_hyphen_values = true, value_parser = sign_volts)]
    pub sign: Option<f64>,
}

/// The bounds of `--sign`, V in magnitude: enough to move a trilayer visibly, at most the
/// warning level of the guard (1.5 V, where PPy starts to degrade).
pub const SIGN_VOLTS: (f64, f64) = (0.05, 1.5);

/// `--sign VOLTS`: finite, nonzero, within [`SIGN_VOLTS`] in magnitude, checked before the
/// device is opened (`1e308` drove the device at its full range and passed; `nan` sent 0 V).
fn sign_volts(text: &str) -> Result<f64, String> {
    let (lo, hi) = SIGN_VOLTS;
    match text.trim().parse::<f64>() {
        Ok(v) if (lo..=hi).contains(&v.abs()) => Ok(v),
        _ => Err(format!(
            "'{text}' is not a voltage to hold for the sign check: give {lo} to {hi} V in \
             magnitude, positive or negative (e.g. 0.2)"
        )),
    }
}

/// The outcome of one check.
#[derive(Debug, PartialEq)]
enum Verdict {
    Pass(String),
    /// Allowed by the protocol's version but not by this document revision (a revision-1.0
    /// device): printed and counted, not a failure.
    Warn(String),
    Fail(String),
    Skip(String),
}

use Verdict::{Fail, Pass, Skip, Warn};

/// How often a check that needs an answer taken in time (a sample not STALE) tries for one;
/// on a loaded host most answers can be late.
const TRIES: usize = 200;

/// Margin on when the watchdog must have tripped, µs.
const WATCHDOG_SLACK_US: u64 = 25_000;

/// The checks in the order they run: name, what docs/protocol.md §12 calls it, the check.
type Check = fn(&mut Cx) -> Result<Verdict>;
const CHECKS: &[(&str, Check)] = &[
    ("hello", check_hello),
    ("id-fields", check_id),
    ("hello-version", check_hello_version),
    ("idle-refusals", check_idle),
    ("configure", check_configure),
    ("heartbeat", check_heartbeat),
    ("bad-frames", check_bad_frames),
    ("start", check_start),
    ("start-busy", check_busy),
    ("stream", check_stream),
    ("same-seq", check_same_seq),
    ("older-ignored", check_older),
    ("bad-sequence", check_bad_sequence),
    ("stale", check_stale),
    ("rx-error", check_rx_error),
    ("clamp", check_clamp),
    ("watchdog", check_watchdog),
    ("watchdog-stop", check_watchdog_stop),
    ("stop", check_stop),
    ("hello-resets", check_hello_resets),
    ("sign", check_sign),
    // Extension LOOP (§14): SKIP on a device whose CAPS_INFO does not announce it.
    ("caps-info", check_caps_info),
    ("loop-param", check_loop_param),
    ("loop-start-refused", check_loop_start_refused),
    ("loop-run", check_loop_run),
    ("loop-stop", check_loop_stop),
    ("loop-resend", check_loop_resend),
    ("loop-status", check_loop_status),
    // Extension CAL (§15): SKIP on a device whose CAPS_INFO does not announce it.
    ("cal-info", check_cal_info),
    ("cal-set", check_cal_set),
    ("cal-refusals", check_cal_refusals),
    ("hold-refusals", check_hold_refusals),
    ("hold-time", check_hold_time),
    ("hold-frame", check_hold_frame),
    ("hold-silence", check_hold_silence),
    ("sense-stream", check_sense_stream),
];

/// The names of the checks, in order (for the tests and the document).
pub fn check_names() -> Vec<&'static str> {
    CHECKS.iter().map(|(n, _)| *n).collect()
}

/// The names of the checks of the extension LOOP (from `caps-info` to `loop-status`).
pub fn loop_check_names() -> Vec<&'static str> {
    CHECKS
        .iter()
        .map(|(n, _)| *n)
        .skip_while(|n| *n != "caps-info")
        .take_while(|n| *n != "cal-info")
        .collect()
}

/// The names of the checks of the extension CAL (the last ones, from `cal-info` on).
pub fn cal_check_names() -> Vec<&'static str> {
    CHECKS
        .iter()
        .map(|(n, _)| *n)
        .skip_while(|n| *n != "cal-info")
        .collect()
}

pub fn run(args: ConformArgs) -> Result<ExitCode> {
    let mut cx = Cx::open(&args)?;
    // The checks poll the stop flag between frames: a signal ends them with the device left
    // idle at 0 V, and the signal's exit code.
    let stop = crate::outcome::stop_flag();
    cx.link.stop_on(Some(stop.clone()));
    crate::outln!(
        "ppybench conform: protocol v1 (document revision 1.3) checks of the device on {}",
        args.port
    )?;
    let mut tally = Tally::default();
    let mut refused = None;
    for (name, check) in CHECKS {
        if stop.requested().is_some() {
            break;
        }
        let verdict = if cx.id.is_none() && *name != "hello" {
            Skip("no ID frame: the device did not answer HELLO".into())
        } else {
            check(&mut cx).unwrap_or_else(|e| Fail(format!("{e:#}")))
        };
        if stop.requested().is_some() {
            break;
        }
        let (tag, text) = tally.count(verdict);
        crate::outln!("{tag}  {name:<18} {text}")?;
        // --sign against the range the device states, before any check drives it.
        if let (true, Some(id)) = (*name == "hello", cx.id) {
            let outside = args
                .sign
                .and_then(|v| sign_outside(v, &id))
                .or_else(|| args.period_us.and_then(|p| period_outside(p, &id)));
            if let Some(msg) = outside {
                refused = Some(msg);
                break;
            }
        }
    }
    // Leave the device idle at 0 V (also after a signal: the flag no longer stops the link).
    cx.link.stop_on(None);
    let _ = cx.link.hello(Duration::from_millis(500));
    if let Some(msg) = refused {
        return Err(crate::outcome::bad_input(msg));
    }
    if let Some(why) = stop.requested() {
        crate::errln!(
            "ppybench conform: {}: checks stopped, device left idle",
            why.reason()
        );
        return Ok(ExitCode::from(crate::outcome::exit_code(
            Some(why),
            false,
            false,
        )));
    }
    crate::outln!("{}", tally.line())?;
    Ok(ExitCode::from(tally.exit_code()))
}

/// `--period-us US` outside the periods the device takes (its ID's rate) and the protocol
/// allows: the message, if so (every streaming check would fail on it, for the argument's
/// fault, not the device's).
fn period_outside(period_us: u32, id: &Identity) -> Option<String> {
    let (lo, hi) = (id.min_period_us(), MAX_PERIOD_US);
    // An ID with no period in range (a rate of 0) is the device's fault: check_id says so.
    (lo <= hi && (period_us < lo || period_us > hi)).then(|| {
        format!(
            "--period-us {period_us}: outside the periods this device takes, {lo}…{hi} µs (its \
             ID's {} Hz to the protocol's 50 ms): give one within, or leave it out for the \
             shortest",
            id.max_rate_hz
        )
    })
}

/// `--sign VOLTS` outside the output range the device's ID states: the message, if so.
fn sign_outside(volts: f64, id: &Identity) -> Option<String> {
    let (lo, hi) = (id.v_min_uv as f64 * 1e-6, id.v_max_uv as f64 * 1e-6);
    (volts < lo || volts > hi).then(|| {
        format!(
            "--sign {volts}: outside the device's output range {lo:.3}…{hi:.3} V (its ID): give a \
             voltage within it; no check drove the device"
        )
    })
}

/// The verdicts counted.
#[derive(Debug, Default)]
struct Tally {
    passed: u32,
    warned: u32,
    failed: u32,
    skipped: u32,
}

impl Tally {
    /// Count `verdict`; its tag and text, to print.
    fn count(&mut self, verdict: Verdict) -> (&'static str, String) {
        match verdict {
            Pass(t) => {
                self.passed += 1;
                ("PASS", t)
            }
            Warn(t) => {
                self.warned += 1;
                ("WARN", t)
            }
            Fail(t) => {
                self.failed += 1;
                ("FAIL", t)
            }
            Skip(t) => {
                self.skipped += 1;
                ("SKIP", t)
            }
        }
    }

    fn line(&self) -> String {
        format!(
            "{} passed, {} warned, {} failed, {} skipped",
            self.passed, self.warned, self.failed, self.skipped
        )
    }

    /// 0 when nothing failed (warnings included), else 1.
    fn exit_code(&self) -> u8 {
        if self.failed == 0 {
            crate::outcome::exit::OK
        } else {
            crate::outcome::exit::FAULT
        }
    }
}

/// The line to the device (the driver's [`Link`], read on this thread): frames in, in order,
/// with their arrival time.
struct Line {
    link: Link,
    /// Frames the decoder rejected (the device should never send one).
    rejects: u64,
}

impl Line {
    fn send(&mut self, f: &Frame) -> Result<()> {
        self.link.send(f).map_err(|e| self.lost(e))
    }

    fn send_raw(&mut self, bytes: &[u8]) -> Result<()> {
        self.link.send_raw(bytes).map_err(|e| self.lost(e))
    }

    /// While `stop` is set, a raised flag ends every wait for a frame with an error (the
    /// checks stop).
    fn stop_on(&mut self, stop: Option<crate::experiment::stop::StopFlag>) {
        self.link.set_interrupt(
            stop.map(|s| Box::new(move || s.requested().is_some()) as Box<dyn Fn() -> bool + Send>),
        );
    }

    fn lost(&self, e: LinkError) -> anyhow::Error {
        let name = self.link.name();
        match e {
            LinkError::EndOfFile | LinkError::ReaderStopped => anyhow!("{name} hung up"),
            LinkError::Read(e) => anyhow!("reading {name}: {e}"),
            LinkError::Write(e) => anyhow!("writing to {name}: {e}"),
            LinkError::Port(e) => anyhow!("{name}: {e}"),
            LinkError::Interrupted => anyhow!("stopped by a signal"),
        }
    }

    /// The next frame, or None when `until` passes first.
    fn recv(&mut self, until: Instant) -> Result<Option<(Frame, Instant)>> {
        loop {
            match self.link.recv(until).map_err(|e| self.lost(e))? {
                Some(Event::Frame(f, at)) => return Ok(Some((f, at))),
                Some(Event::Bad(_)) => self.rejects += 1,
                None => return Ok(None),
            }
        }
    }

    /// The first frame that is not a SAMPLE within `d` (samples are dropped).
    fn answer(&mut self, d: Duration) -> Result<Option<Frame>> {
        let until = Instant::now() + d;
        while let Some((f, _)) = self.recv(until)? {
            if !matches!(f, Frame::Sample(_)) {
                return Ok(Some(f));
            }
        }
        Ok(None)
    }

    /// Every frame within `d`.
    fn collect(&mut self, d: Duration) -> Result<Vec<Frame>> {
        let until = Instant::now() + d;
        let mut all = Vec::new();
        while let Some((f, _)) = self.recv(until)? {
            all.push(f);
        }
        Ok(all)
    }

    /// A new session: a delimiter and HELLO, resent every 200 ms, until the ID comes.
    fn hello(&mut self, within: Duration) -> Result<Identity> {
        let rejects = &mut self.rejects;
        let id = self
            .link
            .hello(within, HELLO_RETRY, |ev| {
                if let Event::Bad(_) = ev {
                    *rejects += 1;
                }
            })
            .map_err(|e| self.lost(e))?;
        let Some(id) = id else {
            bail!("no ID frame within {} ms of HELLO", within.as_millis());
        };
        // Let samples of an old session that were already on the way arrive.
        self.collect(Duration::from_millis(20))?;
        Ok(id)
    }
}

/// A frame as it goes on the wire from a raw payload (the CRC computed over it).
fn raw_frame(payload: &[u8]) -> Vec<u8> {
    let mut raw = payload.to_vec();
    raw.extend(crc32c(payload).to_le_bytes());
    let mut w = Vec::new();
    cobs_encode(&raw, &mut w);
    w.push(0);
    w
}

/// A frame with one bit of its CRC flipped: line noise.
fn corrupted(f: &Frame) -> Vec<u8> {
    let p = f.payload();
    let mut raw = p.clone();
    raw.extend((crc32c(&p) ^ 0x0100).to_le_bytes());
    let mut w = Vec::new();
    cobs_encode(&raw, &mut w);
    w.push(0);
    w
}

struct Cx {
    link: Line,
    id: Option<Identity>,
    period_us: u32,
    drive: bool,
    sign: Option<f64>,
}

impl Cx {
    fn open(args: &ConformArgs) -> Result<Cx> {
        use crate::experiment::setup::not_a_serial_port;
        if let Some(msg) = not_a_serial_port(&args.port, false) {
            return Err(crate::outcome::bad_input(msg));
        }
        let port = serialport::new(&args.port, args.baud)
            .timeout(Duration::from_millis(10))
            .open()
            .map_err(|e| match not_a_serial_port(&args.port, true) {
                Some(msg) => crate::outcome::bad_input(msg),
                None => anyhow!("cannot open serial port {}: {}", args.port, e.description),
            })?;
        port.clear(ClearBuffer::All)
            .map_err(|e| anyhow!("serial port {}: cannot clear buffers: {e}", args.port))?;
        Ok(Cx {
            link: Line {
                link: Link::here(port, &args.port),
                rejects: 0,
            },
            id: None,
            period_us: args.period_us.unwrap_or(0),
            drive: args.drive,
            sign: args.sign,
        })
    }

    fn id(&self) -> Identity {
        self.id.expect("checked after hello")
    }

    /// A small voltage within the range for answers that must differ from 0 V, µV.
    fn small_uv(&self, times: i32) -> i32 {
        (1000 * times).clamp(self.id().v_min_uv, self.id().v_max_uv.max(1))
    }

    fn period(&self) -> Duration {
        Duration::from_micros(self.period_us as u64)
    }

    /// How long to wait for the next sample.
    fn sample_wait(&self) -> Duration {
        2 * self.period() + Duration::from_millis(200)
    }

    /// Time for frames already on the way to arrive (a few periods and USB's batching).
    fn grace(&self) -> Duration {
        3 * self.period() + Duration::from_millis(50)
    }

    /// HELLO, CONFIGURE, START: the ACK, then sample 0.
    fn session(&mut self) -> Result<SampleFrame> {
        self.link.hello(Duration::from_secs(2))?;
        let period_us = self.period_us;
        self.link.send(&Frame::Configure { period_us })?;
        match self.link.answer(Duration::from_millis(500))? {
            Some(Frame::Ack { of }) if of == kind::CONFIGURE => {}
            other => bail!("CONFIGURE {period_us} answered with {other:?}"),
        }
        self.link.send(&Frame::Start)?;
        let until = Instant::now() + Duration::from_millis(500);
        match self.link.recv(until)? {
            Some((Frame::Ack { of }, _)) if of == kind::START => {}
            other => bail!("START answered with {:?}", other.map(|o| o.0)),
        }
        match self.sample()? {
            Some(s) => Ok(s),
            None => bail!("no sample 0 after START's ACK"),
        }
    }

    /// The next SAMPLE (other frames are kept in `others`), None when none comes in time.
    fn sample_or_other(&mut self, others: &mut Vec<Frame>) -> Result<Option<SampleFrame>> {
        let until = Instant::now() + self.sample_wait();
        while let Some((f, _)) = self.link.recv(until)? {
            match f {
                Frame::Sample(s) => return Ok(Some(s)),
                other => others.push(other),
            }
        }
        Ok(None)
    }

    fn sample(&mut self) -> Result<Option<SampleFrame>> {
        let mut others = Vec::new();
        let s = self.sample_or_other(&mut others)?;
        if let Some(f) = others
            .iter()
            .find(|f| matches!(f, Frame::Error { code, .. } if error_code::is_fatal(*code)))
        {
            bail!("the device stopped: {f:?}");
        }
        Ok(s)
    }

    fn must_sample(&mut self) -> Result<SampleFrame> {
        self.sample()?.ok_or_else(|| anyhow!("the samples stopped"))
    }

    fn set(&mut self, seq: u32, v_uv: i32) -> Result<()> {
        self.link.send(&Frame::SetVoltage { seq, v_uv })
    }

    /// Stream, answering each sample with `answer(sample)` (None: no answer), until `stop`
    /// says so or `limit` samples; returns the samples.
    fn stream_until(
        &mut self,
        limit: usize,
        mut answer: impl FnMut(&SampleFrame) -> Option<i32>,
        mut stop: impl FnMut(&[SampleFrame]) -> bool,
    ) -> Result<Vec<SampleFrame>> {
        let mut got = Vec::new();
        while got.len() < limit {
            let s = self.must_sample()?;
            if let Some(v) = answer(&s) {
                self.set(s.seq, v)?;
            }
            got.push(s);
            if stop(&got) {
                break;
            }
        }
        Ok(got)
    }

    /// Answer samples with `v` until one arrives that is not STALE and at least `skip` have
    /// passed; returns it (already answered with `v`), for checks that need the device to
    /// have taken the previous answer in time.
    fn fresh_sample(&mut self, v: i32, skip: usize) -> Result<SampleFrame> {
        for k in 0..200 {
            let s = self.must_sample()?;
            self.set(s.seq, v)?;
            if k >= skip && s.status & status::STALE == 0 {
                return Ok(s);
            }
        }
        bail!("200 samples in a row STALE: the device takes no answer in time")
    }
}

fn check_hello(cx: &mut Cx) -> Result<Verdict> {
    let t0 = Instant::now();
    let id = match cx.link.hello(Duration::from_secs(2)) {
        Ok(id) => id,
        Err(e) => return Ok(Fail(format!("{e:#}"))),
    };
    let ms = t0.elapsed().as_millis();
    cx.id = Some(id);
    if cx.period_us == 0 {
        cx.period_us = id.min_period_us().min(MAX_PERIOD_US);
    }
    if id.version != PROTOCOL_VERSION {
        return Ok(Fail(format!(
            "the ID says protocol v{}, not v{PROTOCOL_VERSION}",
            id.version
        )));
    }
    Ok(Pass(format!(
        "ID in {ms} ms: protocol v{}, SN {}, firmware {}.{}.{}, up to {} Hz; checks at {} µs",
        id.version,
        id.serial_str(),
        id.firmware[0],
        id.firmware[1],
        id.firmware[2],
        id.max_rate_hz,
        cx.period_us
    )))
}

fn check_id(cx: &mut Cx) -> Result<Verdict> {
    let id = cx.id();
    let mut bad = Vec::new();
    if id.v_min_uv >= id.v_max_uv {
        bad.push(format!(
            "v_min_uv {} is not below v_max_uv {}",
            id.v_min_uv, id.v_max_uv
        ));
    }
    if id.v_min_uv > 0 || id.v_max_uv < 0 {
        bad.push(format!(
            "the output range {:.3}…{:.3} V does not contain 0 V",
            id.v_min_uv as f64 * 1e-6,
            id.v_max_uv as f64 * 1e-6
        ));
    }
    if id.y_pm_per_count == 0 {
        bad.push("y_pm_per_count is 0".into());
    }
    if id.min_period_us() > MAX_PERIOD_US {
        bad.push(format!(
            "max_rate_hz {} is below {} Hz, the slowest rate v1.1 allows",
            id.max_rate_hz,
            1_000_000 / MAX_PERIOD_US
        ));
    }
    let text_end = id.serial.iter().position(|&b| b == 0).unwrap_or(16);
    if !id.serial[..text_end]
        .iter()
        .all(|b| b.is_ascii_graphic() || *b == b' ')
        || id.serial[text_end..].iter().any(|&b| b != 0)
    {
        bad.push(format!(
            "the serial {:02x?} is not printable ASCII padded with NULs",
            id.serial
        ));
    }
    if cx.period_us < id.min_period_us() || cx.period_us > MAX_PERIOD_US {
        bad.push(format!(
            "--period-us {} is outside what the device takes",
            cx.period_us
        ));
    }
    Ok(if bad.is_empty() {
        Pass(format!(
            "range {:.3}…{:.3} V contains 0 V, {} pm/count, serial '{}'",
            id.v_min_uv as f64 * 1e-6,
            id.v_max_uv as f64 * 1e-6,
            id.y_pm_per_count,
            id.serial_str()
        ))
    } else {
        Fail(bad.join("; "))
    })
}

fn check_hello_version(cx: &mut Cx) -> Result<Verdict> {
    cx.link.send(&Frame::Hello { version: 2 })?;
    Ok(match cx.link.answer(Duration::from_millis(500))? {
        Some(Frame::Id(id)) if id.version == PROTOCOL_VERSION => {
            Pass("HELLO version 2 answered with the device's own ID (v1)".into())
        }
        other => Fail(format!("HELLO version 2 answered with {other:?}")),
    })
}

fn expect_error(got: Option<Frame>, code: u8, about: u8, detail: Option<u32>) -> Option<String> {
    match got {
        Some(Frame::Error {
            code: c,
            about: a,
            detail: d,
        }) if c == code && a == about && detail.is_none_or(|want| want == d) => None,
        other => Some(format!(
            "wanted ERROR {} about {about:#04x}{}, got {other:?}",
            error_code::name(code),
            detail.map_or(String::new(), |d| format!(" detail {d}"))
        )),
    }
}

fn check_idle(cx: &mut Cx) -> Result<Verdict> {
    cx.link.hello(Duration::from_secs(2))?;
    let mut bad = Vec::new();
    cx.link.send(&Frame::Start)?;
    let a = cx.link.answer(Duration::from_millis(500))?;
    bad.extend(expect_error(
        a,
        error_code::NOT_CONFIGURED,
        kind::START,
        Some(0),
    ));
    cx.set(7, 0)?;
    let a = cx.link.answer(Duration::from_millis(500))?;
    bad.extend(expect_error(
        a,
        error_code::NOT_STREAMING,
        kind::SET_VOLTAGE,
        Some(7),
    ));
    let late = cx.link.collect(Duration::from_millis(100))?;
    if !late.is_empty() {
        bad.push(format!("frames while idle: {late:?}"));
    }
    Ok(if bad.is_empty() {
        Pass("START before CONFIGURE: NOT_CONFIGURED; SET while idle: NOT_STREAMING".into())
    } else {
        Fail(bad.join("; "))
    })
}

fn check_configure(cx: &mut Cx) -> Result<Verdict> {
    cx.link.hello(Duration::from_secs(2))?;
    let short = cx.id().min_period_us() - 1;
    cx.link.send(&Frame::Configure { period_us: short })?;
    let short_answer = cx.link.answer(Duration::from_millis(500))?;
    let long = MAX_PERIOD_US + 1;
    cx.link.send(&Frame::Configure { period_us: long })?;
    let long_answer = cx.link.answer(Duration::from_millis(500))?;
    let mut acks = Vec::new();
    for _ in 0..2 {
        let p = cx.period_us;
        cx.link.send(&Frame::Configure { period_us: p })?;
        acks.push(cx.link.answer(Duration::from_millis(500))?);
    }
    Ok(configure_verdict(
        short,
        short_answer,
        long_answer,
        cx.period_us,
        acks,
    ))
}

/// The `configure` check from the answers: to one period below the shortest (`short`), to
/// 50 001 µs, and to the period of the checks twice. A device that acknowledges 50 001 µs but
/// answers everything else right is a revision-1.0 device (which allowed periods up to 1 s):
/// the protocol's version is the same, so it is a WARN naming revision 1.1's bound, not a FAIL.
fn configure_verdict(
    short: u32,
    short_answer: Option<Frame>,
    long_answer: Option<Frame>,
    period_us: u32,
    acks: Vec<Option<Frame>>,
) -> Verdict {
    let long = MAX_PERIOD_US + 1;
    let mut bad = Vec::new();
    if let Some(why) = expect_error(
        short_answer,
        error_code::BAD_RATE,
        kind::CONFIGURE,
        Some(short),
    ) {
        bad.push(format!("period {short} µs: {why}"));
    }
    let long_acked = matches!(long_answer, Some(Frame::Ack { of }) if of == kind::CONFIGURE);
    if !long_acked {
        if let Some(why) = expect_error(
            long_answer,
            error_code::BAD_RATE,
            kind::CONFIGURE,
            Some(long),
        ) {
            bad.push(format!("period {long} µs: {why}"));
        }
    }
    for answer in acks {
        match answer {
            Some(Frame::Ack { of }) if of == kind::CONFIGURE => {}
            other => bad.push(format!("CONFIGURE {period_us} answered with {other:?}")),
        }
    }
    if !bad.is_empty() {
        if long_acked {
            bad.push(format!(
                "period {long} µs acknowledged (revision 1.1 refuses it)"
            ));
        }
        return Fail(bad.join("; "));
    }
    if long_acked {
        return Warn(format!(
            "{long} µs acknowledged: a revision-1.0 device; revision 1.1 requires BAD_RATE for \
             periods above {MAX_PERIOD_US} µs (half the 100 ms watchdog, docs/protocol.md §6); \
             {short} µs refused, {period_us} µs acknowledged twice"
        ));
    }
    Pass(format!(
        "{short} and {long} µs refused (BAD_RATE), {period_us} µs acknowledged twice"
    ))
}

fn check_heartbeat(cx: &mut Cx) -> Result<Verdict> {
    let nonce = 0xC0DE_0001;
    let t0 = Instant::now();
    cx.link.send(&Frame::Heartbeat { nonce })?;
    Ok(match cx.link.answer(Duration::from_millis(500))? {
        Some(Frame::HeartbeatEcho { nonce: n }) if n == nonce => {
            Pass(format!("echoed in {} µs", t0.elapsed().as_micros()))
        }
        other => Fail(format!("HEARTBEAT answered with {other:?}")),
    })
}

fn check_bad_frames(cx: &mut Cx) -> Result<Verdict> {
    cx.link.hello(Duration::from_secs(2))?;
    let mut bad = Vec::new();
    // Line noise: no answer at all.
    cx.link
        .send_raw(&corrupted(&Frame::Heartbeat { nonce: 1 }))?;
    let got = cx.link.collect(Duration::from_millis(100))?;
    if !got.is_empty() {
        bad.push(format!("a frame with a bad CRC was answered: {got:?}"));
    }
    // Good CRC, wrong shape: BAD_FRAME naming the type and the length.
    for (payload, about, what) in [
        (vec![0x7Fu8, 1, 2], 0x7F, "an unknown type"),
        (
            vec![kind::HELLO, 1, 0],
            kind::HELLO,
            "HELLO of the wrong length",
        ),
        (
            vec![kind::ACK, kind::START],
            kind::ACK,
            "a device frame (ACK)",
        ),
    ] {
        cx.link.send_raw(&raw_frame(&payload))?;
        let a = cx.link.answer(Duration::from_millis(500))?;
        let len = payload.len() as u32;
        if let Some(why) = expect_error(a, error_code::BAD_FRAME, about, Some(len)) {
            bad.push(format!("{what}: {why}"));
        }
    }
    // An overlong run is discarded; the next frame after the delimiter is taken.
    let mut junk = vec![0x41u8; 70];
    junk.push(0);
    cx.link.send_raw(&junk)?;
    cx.link.send(&Frame::Heartbeat { nonce: 2 })?;
    let got = cx.link.collect(Duration::from_millis(150))?;
    if got != [Frame::HeartbeatEcho { nonce: 2 }] {
        bad.push(format!(
            "70 bytes without a delimiter, then HEARTBEAT: got {got:?}"
        ));
    }
    Ok(if bad.is_empty() {
        Pass("bad CRC ignored; unknown type, wrong length, device frame: BAD_FRAME; resync after 70 bytes".into())
    } else {
        Fail(bad.join("; "))
    })
}

fn check_start(cx: &mut Cx) -> Result<Verdict> {
    let s0 = cx.session()?;
    let mut bad = Vec::new();
    if s0.seq != 0 || s0.t_us != 0 {
        bad.push(format!("sample 0 is seq {} at t_us {}", s0.seq, s0.t_us));
    }
    if s0.status & status::STALE != 0 {
        bad.push("sample 0 is STALE".into());
    }
    if s0.v_uv != 0 {
        bad.push(format!("sample 0 holds {} µV, not 0", s0.v_uv));
    }
    let s1 = cx.must_sample()?;
    if s1.seq != 1 {
        bad.push(format!("the sample after 0 is {}", s1.seq));
    }
    Ok(if bad.is_empty() {
        Pass("ACK, then sample 0 at t_us 0, 0 V, not STALE".into())
    } else {
        Fail(bad.join("; "))
    })
}

fn check_busy(cx: &mut Cx) -> Result<Verdict> {
    let s0 = cx.session()?;
    cx.set(s0.seq, 0)?;
    let mut bad = Vec::new();
    cx.link.send(&Frame::Start)?;
    let a = cx.link.answer(Duration::from_millis(500))?;
    bad.extend(expect_error(a, error_code::BUSY, kind::START, None).map(|w| format!("START: {w}")));
    let p = cx.period_us;
    cx.link.send(&Frame::Configure { period_us: p })?;
    let a = cx.link.answer(Duration::from_millis(500))?;
    bad.extend(
        expect_error(a, error_code::BUSY, kind::CONFIGURE, None).map(|w| format!("CONFIGURE: {w}")),
    );
    let s = cx.must_sample()?;
    if s.seq == 0 || s.t_us == 0 {
        bad.push(format!(
            "streaming restarted: sample {} at t_us {}",
            s.seq, s.t_us
        ));
    }
    Ok(if bad.is_empty() {
        Pass("START and CONFIGURE while streaming: BUSY, streaming goes on".into())
    } else {
        Fail(bad.join("; "))
    })
}

/// The device-time rule of §5.3 between two received samples (the driver's, from
/// `sequence::time_rule`); the error says how it fails.
fn time_rule(a: &SampleFrame, b: &SampleFrame, period_us: u32) -> Option<String> {
    let off = sequence::time_rule(a.seq, a.t_us, b, period_us, false).err()?;
    Some(format!(
        "sample {} at {} µs, {} after sample {} at {} µs (want {} ± {})",
        b.seq, b.t_us, off.got_us, a.seq, a.t_us, off.want_us, off.tol_us
    ))
}

fn check_stream(cx: &mut Cx) -> Result<Verdict> {
    cx.session()?;
    let n = (1_000_000 / cx.period_us as usize).clamp(20, 1000);
    let (lo, hi) = (0, cx.small_uv(1));
    let t0 = Instant::now();
    let samples = cx.stream_until(n, |s| Some(if s.seq % 2 == 0 { lo } else { hi }), |_| false)?;
    let wall = t0.elapsed().as_secs_f64();
    let mut bad = Vec::new();
    let (mut gaps, mut stale) = (0u64, 0u64);
    for w in samples.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        let d = b.seq.wrapping_sub(a.seq);
        if d != 1 {
            gaps += d.wrapping_sub(1) as u64;
        }
        if let Some(why) = time_rule(a, b, cx.period_us) {
            bad.push(format!("device time: {why}"));
            break;
        }
        if b.status & status::STALE != 0 {
            stale += 1;
        } else if d == 1 {
            let want = if a.seq % 2 == 0 { lo } else { hi };
            if b.v_uv != want {
                bad.push(format!(
                    "sample {} (not STALE) holds {} µV, but sample {} was answered with {want}",
                    b.seq, b.v_uv, a.seq
                ));
                break;
            }
        }
        if b.status & (status::WATCHDOG | status::RX_ERROR | status::CLAMPED) != 0 {
            bad.push(format!("sample {} has status {:#06x}", b.seq, b.status));
            break;
        }
    }
    if gaps * 100 > samples.len() as u64 {
        bad.push(format!("{gaps} of {} samples lost", samples.len()));
    }
    let first = &samples[0];
    let last = &samples[samples.len() - 1];
    let device_s = (last.t_us - first.t_us) as f64 * 1e-6;
    if (device_s - wall).abs() > 0.1 * wall + 0.05 {
        bad.push(format!(
            "{device_s:.3} s of device time arrived in {wall:.3} s"
        ));
    }
    if cx.link.rejects > 0 {
        bad.push(format!(
            "{} frames from the device failed to decode",
            cx.link.rejects
        ));
    }
    Ok(if bad.is_empty() {
        Pass(format!(
            "{} samples, {gaps} lost, device time within the rule, each answer held by the next \
             sample ({stale} STALE: answers this host sent late)",
            samples.len()
        ))
    } else {
        Fail(bad.join("; "))
    })
}

fn check_same_seq(cx: &mut Cx) -> Result<Verdict> {
    cx.session()?;
    let (v1, v2) = (cx.small_uv(1), cx.small_uv(2));
    for _ in 0..TRIES {
        let s = cx.fresh_sample(v1, 3)?;
        cx.set(s.seq, v2)?;
        cx.set(s.seq, 0)?;
        let next = cx.must_sample()?;
        cx.set(next.seq, v1)?;
        if next.status & status::STALE != 0 {
            continue;
        }
        return Ok(if next.v_uv == 0 {
            Pass("a second SET with the held sequence number replaces the first".into())
        } else {
            Fail(format!(
                "SET(seq {0}, {v2} µV) then SET(seq {0}, 0): sample {1} holds {2} µV",
                s.seq, next.seq, next.v_uv
            ))
        });
    }
    Ok(Fail("no sample came without STALE to judge by".into()))
}

fn check_older(cx: &mut Cx) -> Result<Verdict> {
    cx.session()?;
    let (v1, v2) = (cx.small_uv(1), cx.small_uv(2));
    for _ in 0..TRIES {
        let s = cx.fresh_sample(v1, 3)?;
        cx.set(s.seq, v2)?;
        cx.set(s.seq.wrapping_sub(1), 0)?;
        let mut others = Vec::new();
        let next = cx
            .sample_or_other(&mut others)?
            .ok_or_else(|| anyhow!("the samples stopped"))?;
        cx.set(next.seq, v1)?;
        // An ERROR may come after the sample; look a little longer (less than the watchdog).
        others.extend(cx.link.collect(cx.grace())?);
        if let Some(e) = others.iter().find(|f| matches!(f, Frame::Error { .. })) {
            return Ok(Fail(format!("an older SET was answered with {e:?}")));
        }
        if next.status & status::STALE != 0 {
            continue;
        }
        return Ok(if next.v_uv == v2 {
            Pass("an answer older than the one held is ignored, silently".into())
        } else {
            Fail(format!(
                "SET(seq {}, {v2} µV) then SET(seq {}, 0): sample {} holds {} µV",
                s.seq,
                s.seq.wrapping_sub(1),
                next.seq,
                next.v_uv
            ))
        });
    }
    Ok(Fail("no sample came without STALE to judge by".into()))
}

fn check_bad_sequence(cx: &mut Cx) -> Result<Verdict> {
    cx.session()?;
    let v1 = cx.small_uv(1);
    for _ in 0..TRIES {
        let s = cx.fresh_sample(v1, 3)?;
        let ahead = s.seq.wrapping_add(10);
        cx.set(ahead, 0)?;
        let mut others = Vec::new();
        let next = cx
            .sample_or_other(&mut others)?
            .ok_or_else(|| anyhow!("the samples stopped"))?;
        cx.set(next.seq, v1)?;
        let err = others
            .into_iter()
            .find(|f| matches!(f, Frame::Error { .. }))
            .or(cx.link.answer(cx.grace())?);
        if let Some(why) = expect_error(
            err,
            error_code::BAD_SEQUENCE,
            kind::SET_VOLTAGE,
            Some(ahead),
        ) {
            return Ok(Fail(format!("SET for sample {ahead}, not yet sent: {why}")));
        }
        if next.status & status::STALE != 0 {
            continue;
        }
        return Ok(if next.v_uv == v1 {
            Pass("a SET for a sample not yet sent: BAD_SEQUENCE, the voltage unchanged".into())
        } else {
            Fail(format!(
                "after the refused SET, sample {} holds {} µV instead of {v1}",
                next.seq, next.v_uv
            ))
        });
    }
    Ok(Fail("no sample came without STALE to judge by".into()))
}

fn check_stale(cx: &mut Cx) -> Result<Verdict> {
    cx.session()?;
    let v1 = cx.small_uv(1);
    for _ in 0..TRIES {
        cx.fresh_sample(v1, 3)?;
        // Sample `a` is left unanswered: the one after it must be STALE, whatever the timing.
        let a = cx.must_sample()?;
        let b = cx.must_sample()?;
        if b.seq != a.seq.wrapping_add(1) {
            continue;
        }
        if b.status & status::STALE == 0 {
            return Ok(Fail(format!(
                "sample {} is not STALE, though sample {} was never answered",
                b.seq, a.seq
            )));
        }
        cx.set(b.seq, v1)?;
        let c = cx.must_sample()?;
        cx.set(c.seq, v1)?;
        if c.status & status::STALE == 0 {
            return Ok(Pass(
                "STALE after an unanswered sample, clear again after an answer in time".into(),
            ));
        }
    }
    Ok(Fail("STALE never cleared after answers".into()))
}

fn check_rx_error(cx: &mut Cx) -> Result<Verdict> {
    cx.session()?;
    let v1 = cx.small_uv(1);
    let s = cx.fresh_sample(v1, 3)?;
    cx.link.send_raw(&corrupted(&Frame::SetVoltage {
        seq: s.seq,
        v_uv: 0,
    }))?;
    let got = cx.stream_until(
        500,
        |_| Some(v1),
        |g| g.last().is_some_and(|x| x.status & status::RX_ERROR != 0),
    )?;
    if got.last().is_none_or(|x| x.status & status::RX_ERROR == 0) {
        return Ok(Fail(
            "a frame with a bad CRC sent while streaming: no RX_ERROR in the next 500 samples"
                .into(),
        ));
    }
    // Cleared in the sample after, and a good-CRC frame of the wrong shape is no RX_ERROR.
    let next = cx.must_sample()?;
    cx.set(next.seq, v1)?;
    if next.status & status::RX_ERROR != 0 {
        return Ok(Fail(format!("RX_ERROR still set in sample {}", next.seq)));
    }
    cx.link.send_raw(&raw_frame(&[0x7F, 0, 0]))?;
    // Samples already on the way when the frame arrived come first: answer on until the
    // BAD_FRAME is in and three samples taken after it, none of them RX_ERROR.
    let mut others = Vec::new();
    let mut after = None;
    for _ in 0..500 {
        let Some(x) = cx.sample_or_other(&mut others)? else {
            break;
        };
        cx.set(x.seq, v1)?;
        if x.status & status::RX_ERROR != 0 {
            return Ok(Fail(format!(
                "a good-CRC frame of unknown type was flagged RX_ERROR in sample {} (it is a \
                 BAD_FRAME)",
                x.seq
            )));
        }
        let answered = others.iter().any(|f| {
            matches!(f, Frame::Error { code, about: 0x7F, .. } if *code == error_code::BAD_FRAME)
        });
        if answered {
            let n = after.get_or_insert(0);
            *n += 1;
            if *n >= 3 {
                break;
            }
        }
    }
    if after.is_none() {
        return Ok(Fail(format!(
            "a good-CRC frame of unknown type while streaming: no BAD_FRAME ({others:?})"
        )));
    }
    Ok(Pass(
        "RX_ERROR after a bad CRC, once; a good-CRC unknown frame is BAD_FRAME, not RX_ERROR"
            .into(),
    ))
}

fn check_clamp(cx: &mut Cx) -> Result<Verdict> {
    if !cx.drive {
        return Ok(Skip(
            "drives the output to v_max and v_min for a period each: give --drive".into(),
        ));
    }
    cx.session()?;
    let id = cx.id();
    for (want, over) in [
        (id.v_max_uv, id.v_max_uv.saturating_add(1000)),
        (id.v_min_uv, id.v_min_uv.saturating_sub(1000)),
    ] {
        let mut ok = false;
        for _ in 0..TRIES {
            let s = cx.fresh_sample(0, 3)?;
            cx.set(s.seq, over)?;
            let n = cx.must_sample()?;
            cx.set(n.seq, 0)?;
            let after = cx.must_sample()?;
            cx.set(after.seq, 0)?;
            if n.status & status::STALE != 0 || after.status & status::STALE != 0 {
                continue;
            }
            if n.v_uv != want || n.status & status::CLAMPED == 0 {
                return Ok(Fail(format!(
                    "SET {over} µV: sample {} holds {} µV with status {:#06x} (want {want}, CLAMPED)",
                    n.seq, n.v_uv, n.status
                )));
            }
            if after.status & status::CLAMPED != 0 {
                return Ok(Fail(format!(
                    "CLAMPED still set with 0 V held (sample {})",
                    after.seq
                )));
            }
            ok = true;
            break;
        }
        if !ok {
            return Ok(Fail("no sample came without STALE to judge by".into()));
        }
    }
    Ok(Pass(
        "commands beyond the range held at v_max / v_min with CLAMPED, cleared at 0 V".into(),
    ))
}

fn check_watchdog(cx: &mut Cx) -> Result<Verdict> {
    cx.session()?;
    let v1 = cx.small_uv(1);
    let p = cx.period_us as u64;
    for _ in 0..TRIES {
        // The last answer: to sample `last`, taken in time if the next one is not STALE.
        let last = cx.fresh_sample(v1, 3)?;
        let next = cx.must_sample()?;
        if next.status & status::STALE != 0 {
            cx.set(next.seq, v1)?;
            continue;
        }
        // The SET reached the device between t_last and t_next: no WATCHDOG before
        // t_last + 100 ms, WATCHDOG and 0 V from t_next + 100 ms + a period on (and a margin
        // for a device that stamps a late tick with its deadline, as the emulator does).
        let quiet_from = last.t_us + WATCHDOG_US as u64;
        let zero_by = next.t_us + WATCHDOG_US as u64 + p + WATCHDOG_SLACK_US;
        let tripped = loop {
            let s = cx.must_sample()?;
            let wd = s.status & status::WATCHDOG != 0;
            if wd && s.t_us < quiet_from {
                return Ok(Fail(format!(
                    "WATCHDOG at t_us {}, {} µs after the last answer's sample (< 100 ms)",
                    s.t_us,
                    s.t_us - last.t_us
                )));
            }
            if s.t_us >= zero_by {
                if !wd || s.v_uv != 0 {
                    return Ok(Fail(format!(
                        "sample {} at {} µs after the last answer: {} µV, status {:#06x} \
                         (want 0 V and WATCHDOG)",
                        s.seq,
                        s.t_us - last.t_us,
                        s.v_uv,
                        s.status
                    )));
                }
                if s.status & status::STALE == 0 {
                    return Ok(Fail(format!("WATCHDOG sample {} is not STALE", s.seq)));
                }
                break s;
            }
            if !wd && s.v_uv != v1 {
                return Ok(Fail(format!(
                    "sample {} dropped the held {v1} µV to {} before the watchdog",
                    s.seq, s.v_uv
                )));
            }
        };
        // An answer re-arms it.
        let got = cx.stream_until(
            TRIES,
            |_| Some(v1),
            |g| g.len() >= 2 && g.last().is_some_and(|x| x.status & status::WATCHDOG == 0),
        )?;
        let rearmed = got.last().is_some_and(|x| {
            x.status & status::WATCHDOG == 0 && (x.v_uv == v1 || x.status & status::STALE != 0)
        });
        return Ok(if rearmed {
            Pass(format!(
                "0 V and WATCHDOG by {} µs after the last answer's sample, re-armed by answers",
                tripped.t_us - last.t_us
            ))
        } else {
            Fail("answers did not re-arm the watchdog within 200 samples".into())
        });
    }
    Ok(Fail(
        "no answer was taken in time to time the watchdog by".into(),
    ))
}

fn check_watchdog_stop(cx: &mut Cx) -> Result<Verdict> {
    cx.session()?;
    let v1 = cx.small_uv(1);
    let last = cx.fresh_sample(v1, 3)?;
    let sent = Instant::now();
    let until = sent + Duration::from_micros(SILENCE_STOP_US as u64) + Duration::from_secs(1);
    let mut last_sample = last;
    let stop = loop {
        match cx.link.recv(until)? {
            Some((Frame::Sample(s), _)) => last_sample = s,
            Some((f @ Frame::Error { .. }, at)) => break Some((f, at)),
            Some(_) => {}
            None => break None,
        }
    };
    let Some((Frame::Error { code, detail, .. }, at)) = stop else {
        return Ok(Fail(
            "no ERROR within 2 s of the last answer (want WATCHDOG_STOP after 1 s)".into(),
        ));
    };
    let mut bad = Vec::new();
    if code != error_code::WATCHDOG_STOP {
        bad.push(format!(
            "got ERROR {}, not WATCHDOG_STOP",
            error_code::name(code)
        ));
    }
    if !(1000..=1100).contains(&detail) {
        bad.push(format!("detail {detail} ms (want 1000…1100)"));
    }
    let waited = at.saturating_duration_since(sent);
    if waited < Duration::from_millis(900) {
        bad.push(format!(
            "sent {} ms after the last answer",
            waited.as_millis()
        ));
    }
    let span = last_sample.t_us - last.t_us;
    if span > SILENCE_STOP_US as u64 + 2 * cx.period_us as u64 + WATCHDOG_US as u64 {
        bad.push(format!("samples went on for {span} µs of device time"));
    }
    let after = cx.link.collect(cx.grace())?;
    if after.iter().any(|f| matches!(f, Frame::Sample(_))) {
        bad.push("samples after WATCHDOG_STOP".into());
    }
    Ok(if bad.is_empty() {
        Pass(format!(
            "WATCHDOG_STOP after {} ms of silence (detail {detail}), streaming stopped",
            waited.as_millis()
        ))
    } else {
        Fail(bad.join("; "))
    })
}

fn check_stop(cx: &mut Cx) -> Result<Verdict> {
    let s0 = cx.session()?;
    cx.set(s0.seq, cx.small_uv(1))?;
    let mut bad = Vec::new();
    cx.link.send(&Frame::Stop)?;
    match cx.link.answer(Duration::from_millis(500))? {
        Some(Frame::Ack { of }) if of == kind::STOP => {}
        other => bad.push(format!("STOP while streaming answered with {other:?}")),
    }
    let after = cx.link.collect(cx.grace())?;
    let late = after
        .iter()
        .filter(|f| matches!(f, Frame::Sample(_)))
        .count();
    let after = cx.link.collect(cx.grace())?;
    if after.iter().any(|f| matches!(f, Frame::Sample(_))) {
        bad.push(format!(
            "samples still coming after STOP ({late} in the first {:?})",
            cx.grace()
        ));
    }
    cx.link.send(&Frame::Stop)?;
    match cx.link.answer(Duration::from_millis(500))? {
        Some(Frame::Ack { of }) if of == kind::STOP => {}
        other => bad.push(format!("STOP while stopped answered with {other:?}")),
    }
    // The configuration survives STOP: START again without CONFIGURE.
    cx.link.send(&Frame::Start)?;
    match cx.link.answer(Duration::from_millis(500))? {
        Some(Frame::Ack { of }) if of == kind::START => match cx.sample()? {
            Some(s) if s.seq == 0 && s.t_us == 0 && s.v_uv == 0 => {}
            other => bad.push(format!(
                "after STOP and START, the first sample is {other:?}"
            )),
        },
        other => bad.push(format!(
            "START after STOP (no CONFIGURE) answered with {other:?}"
        )),
    }
    cx.link.send(&Frame::Stop)?;
    let _ = cx.link.answer(Duration::from_millis(500))?;
    Ok(if bad.is_empty() {
        Pass("STOP acknowledged streaming and idle, samples stop, START again restarts at seq 0, t 0, 0 V".into())
    } else {
        Fail(bad.join("; "))
    })
}

fn check_hello_resets(cx: &mut Cx) -> Result<Verdict> {
    let s0 = cx.session()?;
    cx.set(s0.seq, cx.small_uv(1))?;
    let mut bad = Vec::new();
    cx.link.send(&Frame::Hello {
        version: PROTOCOL_VERSION,
    })?;
    match cx.link.answer(Duration::from_millis(500))? {
        Some(Frame::Id(_)) => {}
        other => bad.push(format!("HELLO while streaming answered with {other:?}")),
    }
    cx.link.collect(cx.grace())?;
    if cx
        .link
        .collect(cx.grace())?
        .iter()
        .any(|f| matches!(f, Frame::Sample(_)))
    {
        bad.push("samples after HELLO".into());
    }
    cx.link.send(&Frame::Start)?;
    let a = cx.link.answer(Duration::from_millis(500))?;
    if let Some(why) = expect_error(a, error_code::NOT_CONFIGURED, kind::START, None) {
        bad.push(format!(
            "START after HELLO (the configuration forgotten): {why}"
        ));
    }
    Ok(if bad.is_empty() {
        Pass("HELLO while streaming: ID, streaming stops, the configuration is forgotten".into())
    } else {
        Fail(bad.join("; "))
    })
}

fn check_sign(cx: &mut Cx) -> Result<Verdict> {
    let Some(volts) = cx.sign else {
        return Ok(Skip(
            "needs the actuator and sensor: give --sign VOLTS (small, e.g. 0.2)".into(),
        ));
    };
    // Within ±1.5 V (the parser) and the device's range (`run`, after `hello`): no clamp.
    if let Some(msg) = sign_outside(volts, &cx.id()) {
        return Ok(Skip(msg));
    }
    cx.session()?;
    let uv = (volts * 1e6).round() as i32;
    let n = (500_000 / cx.period_us as usize).max(10);
    let got = cx.stream_until(n, |_| Some(uv), |_| false)?;
    let last = got.last().expect("samples");
    cx.set(last.seq, 0)?;
    cx.link.send(&Frame::Stop)?;
    let k = (got.len() / 10).max(1);
    let mean = |s: &[SampleFrame]| s.iter().map(|x| x.y as f64).sum::<f64>() / s.len() as f64;
    let (before, after) = (mean(&got[..k]), mean(&got[got.len() - k..]));
    let rise = (after - before) * uv.signum() as f64;
    Ok(if rise > 0.0 {
        Pass(format!(
            "{uv} µV moved y by {:+.0} counts: positive V gives positive y",
            after - before
        ))
    } else {
        Fail(format!(
            "{uv} µV moved y by {:+.0} counts: the sign convention wants y to follow V",
            after - before
        ))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_checks_have_distinct_names() {
        let names = check_names();
        let mut sorted = names.clone();
        sorted.sort();
        sorted.dedup();
        assert_eq!(sorted.len(), names.len());
    }

    #[test]
    fn the_time_rule_takes_jitter_and_refuses_jumps() {
        let s = |seq, t_us| SampleFrame {
            seq,
            t_us,
            y: 0,
            v_uv: 0,
            status: 0,
        };
        assert!(time_rule(&s(0, 0), &s(1, 1000), 1000).is_none());
        assert!(time_rule(&s(0, 0), &s(1, 1400), 1000).is_none());
        assert!(time_rule(&s(0, 0), &s(1, 1600), 1000).is_some());
        assert!(time_rule(&s(10, 10_000), &s(11, 9_000), 1000).is_some());
        assert!(time_rule(&s(u32::MAX, 5_000_000), &s(0, 5_001_000), 1000).is_none());
    }
}
