//! `SerialPlant`: the host side of protocol v1 over a serial port, behind the `Plant` trait.
//!
//! A reader thread decodes frames and hands them over a channel; the runner's thread answers
//! each sample with a SET_VOLTAGE. Lost samples come out as `flags::MISSING` samples, in
//! order, never interpolated, and never more in a row than `plant.max_missing_run`. No
//! sample for `stall_timeout` (once every byte the OS holds has been read), a hang-up, a
//! fatal device error, or a sequence number or device time that jumps is a `PlantStop`.
//! docs/protocol.md §7 and §8 say what the host does and when; this follows them.
//!
//! With a [`LoopSetup`] (`controller.location = "device"`) the device runs the loop itself
//! (§14): the handshake adds CAPS (a device without LOOP is refused) and the parameters,
//! the first `next_sample` sends LOOP_START, and samples come from the loop's telemetry
//! through `sequence::LoopSequencer` — gaps asked for again, never interpolated, MISSING only
//! where the device's ring lost them. `apply` sends nothing (the device has applied its own
//! command, which `device_step` hands to the runner); LOOP_ACK goes out every 25 ms. The
//! 100-ms stall rule gives way to [`LOOP_PATIENCE`] (5 s without a byte, or a port that hung
//! up and did not come back in that time: it is opened again by its name and the host reads
//! on from where it was); STOP ends the loop on every way out.

use std::io::ErrorKind;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Result};
use serialport::{ClearBuffer, SerialPort};

use super::link::{Event, Link, LinkError};
use super::protocol::{
    self, error_code, kind, loop_param, loop_reason, loop_state, Capabilities, Frame, FrameError,
    Identity, LoopStatus, SampleFrame, MAX_PERIOD_US, MAX_RATE_HZ, PROTOCOL_VERSION, WATCHDOG_US,
};
use super::sequence::{LoopSequencer, Lost, Sequencer};
use super::{LatencyHistogram, LatencyStats};
use crate::plant::{realtime, DeviceStep, LinkCounters, Plant, PlantError, PlantStop, Sample};
use crate::plant::{PlantConfig, DEFAULT_MAX_MISSING_RUN};

/// How the host talks to the DAQ.
#[derive(Debug, Clone, PartialEq)]
pub struct SerialConfig {
    /// Samples per second; 1e6 / rate must be a whole number of µs, the period at most 50 ms.
    pub sample_rate_hz: f64,
    /// How long to wait for the device to answer HELLO, CONFIGURE, HEARTBEAT, START.
    pub handshake_timeout: Duration,
    /// Resend HELLO, CONFIGURE, HEARTBEAT and START this often until answered.
    pub retry_interval: Duration,
    /// No sample for this long is a stall; a sequence gap longer than this (in samples)
    /// stops the run too.
    pub stall_timeout: Duration,
    /// The most missing (or overrange) samples in a row delivered to the runner.
    pub max_missing_run: u64,
    /// Wait this long for the ACK of STOP at shutdown (STOP is sent twice at most).
    pub stop_ack_timeout: Duration,
    /// SCHED_FIFO for the reader and sampling threads, memory locked.
    pub realtime: bool,
}

/// Longest the host waits, past the stall deadline, for the reader to report the line quiet.
const DRAIN_WAIT: Duration = Duration::from_secs(1);
/// The reader's read timeout: how soon it notices a stop request or a quiet line.
const READ_TIMEOUT: Duration = Duration::from_millis(20);

impl SerialConfig {
    pub fn new(sample_rate_hz: f64) -> SerialConfig {
        SerialConfig {
            sample_rate_hz,
            // Boards that reset when the port opens (DTR) need about 1.6 s to boot.
            handshake_timeout: Duration::from_secs(2),
            retry_interval: Duration::from_millis(200),
            stall_timeout: Duration::from_millis(100),
            max_missing_run: DEFAULT_MAX_MISSING_RUN,
            stop_ack_timeout: Duration::from_millis(200),
            realtime: false,
        }
    }

    pub fn from_plant_config(plant: &PlantConfig) -> SerialConfig {
        SerialConfig {
            stall_timeout: Duration::from_secs_f64(plant.stall_timeout_s),
            max_missing_run: plant.max_missing_run,
            realtime: plant.realtime,
            ..SerialConfig::new(plant.sample_rate_hz)
        }
    }

    /// The sample period in whole µs, or why the rate cannot be asked of a v1 device: above
    /// 1 kHz, not a whole number of µs, or a period the device's watchdog (100 ms without an
    /// answer: 0 V) and the stall timeout (two periods at least) cannot cover.
    pub fn period_us(&self) -> Result<u32> {
        let rate = self.sample_rate_hz;
        if !(rate.is_finite() && rate > 0.0 && rate <= MAX_RATE_HZ as f64) {
            bail!("plant.sample_rate_hz = {rate}: protocol v1 streams at up to {MAX_RATE_HZ} Hz");
        }
        let period = 1e6 / rate;
        if period > MAX_PERIOD_US as f64 {
            bail!(
                "plant.sample_rate_hz = {rate}: a period of {:.0} ms is longer than protocol v1.1 \
                 allows ({} ms, i.e. {} Hz and faster): the device's watchdog drives 0 V after \
                 {} ms without an answer",
                period / 1e3,
                MAX_PERIOD_US / 1000,
                1_000_000 / MAX_PERIOD_US,
                WATCHDOG_US / 1000
            );
        }
        let whole = period.round();
        // Whole within the rounding of the rate as typed (1e6 / 3003 = 333.000333…): 333 Hz
        // itself, 3003.003 µs, once ran at 333.000333 Hz, contrary to what this says.
        if (period - whole).abs() > 1e-9 * period || whole < 1.0 || whole > u32::MAX as f64 {
            let (below, above) = (period.floor(), period.ceil());
            bail!(
                "plant.sample_rate_hz = {rate}: the period {period:.3} µs is not a whole number \
                 of µs, which protocol v1 needs; the nearest rates are {:.6} Hz ({below} µs) and \
                 {:.6} Hz ({above} µs), or take one of 1000, 500, 250, 200, 100 Hz",
                1e6 / below,
                1e6 / above
            );
        }
        let stall = self.stall_timeout.as_secs_f64();
        if stall < 2.0 * whole * 1e-6 {
            bail!(
                "plant.stall_timeout_s = {stall} s is shorter than two sample periods ({:.1} ms \
                 at {rate} Hz): one late sample would stop the run as a stall; raise it or the rate",
                2.0 * whole * 1e-3
            );
        }
        Ok(whole as u32)
    }
}

/// What a serial plant needs to run the loop on the device (`controller.location =
/// "device"`, docs/protocol.md §14).
#[derive(Debug, Clone, PartialEq)]
pub struct LoopSetup {
    /// Every parameter of §14.2 by index, in the profile's units (`setup::loop_params`).
    pub params: Vec<(u16, f64)>,
    /// θ̂ and trace(P) shown before the device's first report.
    pub theta0: [f64; 4],
    pub trace0: f64,
    /// `controller.link_loss_s`, for the messages of a host that gives up.
    pub link_loss_s: f64,
}

/// LOOP_ACK this often while the loop runs: the spec asks for every 50 ms at least, half of it
/// leaves room for a busy host.
const LOOP_ACK_EVERY: Duration = Duration::from_millis(25);
/// A gap is asked for again (LOOP_ACK with resend) at most this often (§14.4).
const RESEND_EVERY: Duration = Duration::from_millis(50);
/// The host's patience with a device loop: no byte for this long on an open port, or a port
/// that hung up and did not come back within it, ends the run. The device is safe on its own
/// meanwhile (its guard, its link-loss timer), so the 100-ms stall rule of a v1 stream does
/// not apply; the ring holds at least 5 s, so a host that waited longer could only record the
/// samples beyond it as MISSING.
pub const LOOP_PATIENCE: Duration = Duration::from_secs(5);
/// A port that hung up is tried again this often, up to `LOOP_PATIENCE`.
const REATTACH_EVERY: Duration = Duration::from_millis(100);
/// After a fatal error of the device's loop, how long the host reads the ring's tail (the
/// samples before the end) before it reports the stop.
const TAIL_WAIT: Duration = Duration::from_secs(1);

/// The description of a plant whose loop runs on the device contains this (the TUI's title).
pub const LOOP_ON_DEVICE: &str = "loop on the device";

/// A loop that ended on the device: why, and where its ring ends.
struct Ending {
    why: PlantStop,
    /// LOOP_STATUS's `next`: the ring's end (None until the status comes).
    tail_end: Option<u32>,
    give_up: Instant,
}

/// The driver's state of a loop on the device.
struct LoopSide {
    setup: LoopSetup,
    caps: Capabilities,
    seq: LoopSequencer<Instant>,
    last_ack: Instant,
    last_resend: Option<Instant>,
    /// When the line last brought anything (a frame or noise).
    last_heard: Instant,
    /// Past the patience: the reader's idle count then (it must find the line quiet once
    /// more before the host gives up, so a host that was paused reads what is buffered).
    quiet_idle: Option<u64>,
    ending: Option<Ending>,
    /// Times the port hung up and came back.
    reattached: u64,
    /// Since when the line has been failing without a sample delivered (reattaching).
    down_since: Option<Instant>,
}

pub use super::sequence::DeviceReport;

/// Where the session is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    /// Configured, START not sent yet (at the first `next_sample`).
    Ready,
    Streaming,
    /// `shutdown` ran (or the handshake failed): nothing more is sent.
    Shut,
}

/// When the last sample came and what the line brought since: the stall rules' state.
#[derive(Debug, Clone, Copy)]
struct Watch {
    last_arrival: Instant,
    /// The CRC and protocol error counts when the last sample arrived (or streaming began).
    errors_at_sample: (u64, u64),
    /// Once past the stall deadline: the reader's idle count then, and when to give up
    /// waiting for it to find the line quiet (cleared by the next sample).
    drain: Option<(u64, Instant)>,
}

/// How START was confirmed.
enum Started {
    Ack,
    /// The ACK was lost, but the device streams: its first sample is the confirmation.
    Sample(SampleFrame, Instant),
    /// A resent START found the device streaming: the first one got through.
    Busy,
}

/// The link (port, reader thread, frames) and the sequence rules (`sequence::Sequencer`,
/// pure), with what is the driver's own: the handshake, the stall rules, the answers.
pub struct SerialPlant {
    port_name: String,
    /// For opening the port again after a hang-up (a loop on the device).
    baud: u32,
    link: Link,
    seq: Sequencer<Instant>,
    id: Identity,
    cfg: SerialConfig,
    period_us: u32,
    rtt: Duration,
    phase: Phase,
    stopped: Option<PlantStop>,
    watch: Watch,
    /// The link's counts but the sequence rules' (those are `seq`'s).
    counters: LinkCounters,
    latency: LatencyHistogram,
    /// The loop on the device, when it runs there (None: protocol v1, the host's loop).
    loop_side: Option<Box<LoopSide>>,
    /// The calibration record of a device with the extension CAL (§15), for the log header.
    cal: Option<crate::plant::serial::protocol::CalInfo>,
}

fn open_error(port: &str, e: serialport::Error) -> anyhow::Error {
    match e.kind() {
        serialport::ErrorKind::NoDevice => anyhow!(
            "serial port {port} is busy or gone ({}); is another program using it?",
            e.description
        ),
        serialport::ErrorKind::Io(std::io::ErrorKind::NotFound) => {
            anyhow!("no serial port {port} (not found; `ppybench ports` lists the ports)")
        }
        serialport::ErrorKind::Io(std::io::ErrorKind::PermissionDenied) => anyhow!(
            "cannot open serial port {port}: permission denied (on Linux, join the dialout group)"
        ),
        _ => anyhow!("cannot open serial port {port}: {}", e.description),
    }
}

impl SerialPlant {
    /// The port, baud rate and sample rate of the `[plant]` section (`port`, `baud`,
    /// `sample_rate_hz`, `stall_timeout_s`, `max_missing_run`, `realtime`).
    pub fn from_config(p: &PlantConfig) -> Result<SerialPlant> {
        if p.port.trim().is_empty() {
            bail!("plant.port is empty: give the DAQ's port (--port PATH; `ppybench ports` lists them)");
        }
        SerialPlant::open(&p.port, p.baud, &SerialConfig::from_plant_config(p))
    }

    /// [`SerialPlant::from_config`] for a loop that runs on the device, as `setup` configures
    /// it; the device must have the capability LOOP.
    pub fn from_config_loop(p: &PlantConfig, setup: LoopSetup) -> Result<SerialPlant> {
        if p.port.trim().is_empty() {
            bail!("plant.port is empty: give the DAQ's port (--port PATH; `ppybench ports` lists them)");
        }
        let cfg = SerialConfig::from_plant_config(p);
        cfg.period_us()?;
        let handle = serialport::new(&p.port, p.baud)
            .timeout(Duration::from_millis(50))
            .open()
            .map_err(|e| open_error(&p.port, e))?;
        SerialPlant::on_port_with(handle, &p.port, p.baud, &cfg, Some(setup))
    }

    /// Open `port` exclusively, clear its buffers, shake hands and configure the device.
    /// Streaming starts at the first `next_sample`.
    pub fn open(port: &str, baud: u32, cfg: &SerialConfig) -> Result<SerialPlant> {
        cfg.period_us()?;
        let handle = serialport::new(port, baud)
            .timeout(Duration::from_millis(50))
            .open()
            .map_err(|e| open_error(port, e))?;
        SerialPlant::on_port_with(handle, port, baud, cfg, None)
    }

    /// [`SerialPlant::open`] on a port opened elsewhere (a test's in-memory link); `port` is
    /// its name in messages.
    pub fn on_port(
        handle: Box<dyn SerialPort>,
        port: &str,
        cfg: &SerialConfig,
    ) -> Result<SerialPlant> {
        let baud = handle.baud_rate().unwrap_or(115_200);
        SerialPlant::on_port_with(handle, port, baud, cfg, None)
    }

    /// [`SerialPlant::from_config_loop`] on a port opened elsewhere (a test's in-memory
    /// link; a hang-up is not reattached, the port has no name to open again).
    pub fn on_port_loop(
        handle: Box<dyn SerialPort>,
        port: &str,
        cfg: &SerialConfig,
        setup: LoopSetup,
    ) -> Result<SerialPlant> {
        let baud = handle.baud_rate().unwrap_or(115_200);
        SerialPlant::on_port_with(handle, port, baud, cfg, Some(setup))
    }

    fn on_port_with(
        handle: Box<dyn SerialPort>,
        port: &str,
        baud: u32,
        cfg: &SerialConfig,
        loop_setup: Option<LoopSetup>,
    ) -> Result<SerialPlant> {
        let period_us = cfg.period_us()?;
        handle
            .clear(ClearBuffer::All)
            .map_err(|e| anyhow!("serial port {port}: cannot clear buffers: {e}"))?;
        if cfg.realtime {
            match realtime::lock_memory() {
                Ok(()) => crate::errln!("ppybench: --realtime: memory locked"),
                Err(why) => crate::errln!("ppybench: --realtime: {why}"),
            }
        }
        let (rt_tx, rt_rx) = mpsc::channel();
        let rt = cfg.realtime;
        // Short read timeouts keep the reader responsive to shutdown.
        let link = Link::threaded(handle, port, READ_TIMEOUT, reader_start(rt, Some(rt_tx)))
            .map_err(|why| anyhow!(why))?;
        // Reported here, before any front end takes the terminal. The sampling thread asks at
        // START, only if the reader got it (the same refusal is not worth a second line).
        let mut cfg = cfg.clone();
        if rt {
            match rt_rx.recv() {
                Ok(Ok(())) => crate::errln!(
                    "ppybench: --realtime: serial reader at SCHED_FIFO {}, sampling thread at {}",
                    realtime::READER_PRIORITY,
                    realtime::SAMPLER_PRIORITY
                ),
                Ok(Err(why)) => {
                    crate::errln!("ppybench: --realtime: {why}; running at normal priority");
                    cfg.realtime = false;
                }
                Err(_) => {}
            }
        }
        let mut plant = SerialPlant {
            port_name: port.to_string(),
            baud,
            link,
            id: Identity::default(),
            // Built again for the device's scale once its ID is in (`handshake`).
            seq: Sequencer::new(period_us, 0, 0, 0),
            cfg,
            period_us,
            rtt: Duration::ZERO,
            phase: Phase::Ready,
            stopped: None,
            watch: Watch {
                last_arrival: Instant::now(),
                errors_at_sample: (0, 0),
                drain: None,
            },
            counters: LinkCounters::default(),
            latency: LatencyHistogram::new(),
            loop_side: None,
            cal: None,
        };
        let shaken = plant.handshake().and_then(|()| {
            plant.cal_query()?;
            Ok(())
        });
        let shaken = shaken.and_then(|()| match loop_setup {
            Some(setup) => plant.loop_handshake(setup),
            None => Ok(()),
        });
        if let Err(e) = shaken {
            plant.close_reader();
            plant.phase = Phase::Shut;
            return Err(e);
        }
        Ok(plant)
    }

    fn handshake(&mut self) -> Result<()> {
        let port = self.port_name.clone();
        let timeout = self.cfg.handshake_timeout;
        let mut bad = Vec::new();
        let hello = self.link.hello(timeout, self.cfg.retry_interval, |ev| {
            if let Event::Bad(e) = ev {
                bad.push(e);
            }
        });
        for e in &bad {
            self.count_bad(e);
        }
        let Some(id) = hello.map_err(|e| self.link_lost(e))? else {
            bail!(
                "no answer from a ppybench DAQ on {port} within {} ms: is the device \
                 connected, powered and running protocol-v1 firmware?",
                timeout.as_millis()
            );
        };
        if id.version != PROTOCOL_VERSION {
            bail!(
                "the device on {port} speaks protocol v{}; this ppybench speaks v{PROTOCOL_VERSION}",
                id.version
            );
        }
        if id.v_min_uv >= id.v_max_uv || id.y_pm_per_count == 0 {
            bail!(
                "the device on {port} reports a nonsensical range (V {}…{} µV, {} pm/count)",
                id.v_min_uv,
                id.v_max_uv,
                id.y_pm_per_count
            );
        }
        if id.v_min_uv > 0 || id.v_max_uv < 0 {
            bail!(
                "the device on {port} reports an output range of {:.3}…{:.3} V, which does not \
                 contain 0 V: its idle output, the watchdog's and the host's exit 0 V would be \
                 clamped to {:.3} V. A v1 device must have v_min_uv <= 0 <= v_max_uv",
                id.v_min_uv as f64 * 1e-6,
                id.v_max_uv as f64 * 1e-6,
                if id.v_min_uv > 0 {
                    id.v_min_uv
                } else {
                    id.v_max_uv
                } as f64
                    * 1e-6
            );
        }
        if self.period_us < id.min_period_us() {
            bail!(
                "plant.sample_rate_hz = {} exceeds what the device on {port} can stream ({} Hz)",
                self.cfg.sample_rate_hz,
                id.max_rate_hz
            );
        }
        self.id = id;
        let period_us = self.period_us;
        // Frames rejected as noise so far all came before the first sample.
        let stall_samples = (self.cfg.stall_timeout.as_micros() / period_us as u128) as u64;
        self.seq = Sequencer::new(
            period_us,
            stall_samples,
            self.cfg.max_missing_run,
            id.y_pm_per_count,
        );
        self.seq.corrupt_frames(self.counters.crc_errors);
        // CONFIGURE is idempotent before START: resent until acknowledged.
        self.request(
            Frame::Configure { period_us },
            "CONFIGURE",
            |f, _| match *f {
                Frame::Ack { of } if of == kind::CONFIGURE => Some(Ok(())),
                Frame::Error {
                    code,
                    about,
                    detail,
                } if about == kind::CONFIGURE || error_code::is_fatal(code) => {
                    Some(Err((code, detail)))
                }
                _ => None,
            },
        )?;
        // One round trip for the log header; a lost echo is retried with a new nonce.
        let mut nonce = 0x5050_0000u32;
        let first = nonce.wrapping_add(1);
        let deadline = Instant::now() + timeout;
        let mut sent_at = Vec::new();
        loop {
            nonce = nonce.wrapping_add(1);
            sent_at.push(Instant::now());
            self.send(Frame::Heartbeat { nonce })?;
            let retry = (Instant::now() + self.cfg.retry_interval).min(deadline);
            let last = nonce;
            if let Some((n, at)) = self.wait_for(retry, |f, at| match *f {
                Frame::HeartbeatEcho { nonce: n }
                    if n.wrapping_sub(first) <= last.wrapping_sub(first) =>
                {
                    Some((n, at))
                }
                _ => None,
            })? {
                let sent = sent_at[n.wrapping_sub(first) as usize];
                self.rtt = at.saturating_duration_since(sent);
                return Ok(());
            }
            if Instant::now() >= deadline {
                bail!(
                    "the device on {port} did not echo HEARTBEAT within {} ms",
                    timeout.as_millis()
                );
            }
        }
    }

    /// CAPS and, on a CAL device (§15), CAL_GET: the record for the log header. A device
    /// without CAPS answers BAD_FRAME (or, not quite to the letter, nothing: 300 ms); either is
    /// a device without CAL, and the run goes on. Neither answer counts as a device error.
    fn cal_query(&mut self) -> Result<(), PlantError> {
        let wait = Duration::from_millis(300);
        self.send(Frame::Caps)?;
        let caps = self.wait_for(Instant::now() + wait, |f, _| match *f {
            Frame::CapsInfo(c) => Some(Some(c)),
            Frame::Error { about, .. } if about == kind::CAPS => Some(None),
            _ => None,
        })?;
        if !caps.flatten().is_some_and(|c| c.has_cal()) {
            return Ok(());
        }
        for _ in 0..2 {
            self.send(Frame::CalGet)?;
            let info = self.wait_for(Instant::now() + wait, |f, _| match *f {
                Frame::CalInfo(i) => Some(i),
                _ => None,
            })?;
            if info.is_some() {
                self.cal = info;
                return Ok(());
            }
        }
        Ok(())
    }

    /// The device's calibration record (CAL_INFO), on a device with the extension CAL.
    pub fn calibration(&self) -> Option<crate::plant::serial::protocol::CalInfo> {
        self.cal
    }

    /// Send `frame` and wait for `answer` to accept a reply, resending it every retry
    /// interval until the handshake timeout; `Err((code, detail))` from `answer` is the
    /// device's refusal, turned into a clear message.
    fn request<T>(
        &mut self,
        frame: Frame,
        what: &str,
        mut answer: impl FnMut(&Frame, Instant) -> Option<std::result::Result<T, (u8, u32)>>,
    ) -> Result<T, PlantError> {
        let deadline = Instant::now() + self.cfg.handshake_timeout;
        loop {
            self.send(frame)?;
            let retry = (Instant::now() + self.cfg.retry_interval).min(deadline);
            match self.wait_for(retry, &mut answer)? {
                Some(Ok(t)) => return Ok(t),
                Some(Err((code, detail))) => {
                    return Err(anyhow!(
                        "the device on {} refused {what}: {} (code {code:#04x}, detail {detail})",
                        self.port_name,
                        error_code::describe(code)
                    )
                    .into())
                }
                None if Instant::now() >= deadline => {
                    return Err(anyhow!(
                        "the device on {} did not acknowledge {what} within {} ms",
                        self.port_name,
                        self.cfg.handshake_timeout.as_millis()
                    )
                    .into())
                }
                None => {}
            }
        }
    }

    /// Take events until `want` accepts a frame (with its arrival time) or `until` passes;
    /// other frames are dropped (samples of an old session, stray answers).
    fn wait_for<T>(
        &mut self,
        until: Instant,
        mut want: impl FnMut(&Frame, Instant) -> Option<T>,
    ) -> Result<Option<T>, PlantError> {
        loop {
            match self.link.recv(until) {
                Ok(Some(Event::Frame(f, at))) => {
                    if let Some(t) = want(&f, at) {
                        return Ok(Some(t));
                    }
                }
                Ok(Some(Event::Bad(e))) => self.count_bad(&e),
                Ok(None) => return Ok(None),
                Err(e) => return Err(self.link_lost(e)),
            }
        }
    }

    /// A non-fatal ERROR from the device, counted by its code (codes 1–7; 0 for any other).
    fn count_device_error(&mut self, code: u8) {
        let slot = if (1..8).contains(&code) {
            code as usize
        } else {
            0
        };
        self.counters.device_errors[slot] += 1;
    }

    fn count_bad(&mut self, e: &FrameError) {
        if e.crc_was_good() {
            self.counters.protocol_errors += 1;
        } else {
            self.counters.crc_errors += 1;
            self.seq.corrupt_frames(1);
        }
    }

    fn stop(&mut self, why: PlantStop) -> PlantError {
        self.stopped = Some(why.clone());
        PlantError::Stop(why)
    }

    /// The stop for a line that can no longer be used.
    fn link_lost(&mut self, e: LinkError) -> PlantError {
        let port = &self.port_name;
        let why = match e {
            LinkError::Write(e) if e.kind() == ErrorKind::TimedOut => PlantStop::Stall(format!(
                "{port}: the device is not reading (write timed out)"
            )),
            LinkError::Write(e) => PlantStop::HangUp(format!("{port}: write failed: {e}")),
            LinkError::EndOfFile => PlantStop::HangUp(format!("{port}: end of file")),
            LinkError::Read(e) => PlantStop::HangUp(format!("{port}: {e}")),
            LinkError::ReaderStopped => PlantStop::HangUp(format!("{port}: reader stopped")),
            LinkError::Port(e) => PlantStop::HangUp(format!("{port}: {e}")),
            LinkError::Interrupted => PlantStop::HangUp(format!("{port}: interrupted")),
        };
        self.stop(why)
    }

    fn send(&mut self, frame: Frame) -> Result<(), PlantError> {
        self.link.send(&frame).map_err(|e| self.link_lost(e))
    }

    /// START, resent until confirmed: by its ACK, by a sample (the ACK was lost), or by BUSY
    /// (an earlier START got through). Idempotent: a streaming device never restarts on it.
    /// The sample that confirmed START in place of its lost ACK, if one did: delivered first.
    fn start(&mut self) -> Result<Option<(SampleFrame, Instant)>, PlantError> {
        if self.cfg.realtime {
            if let Err(why) = realtime::fifo(realtime::SAMPLER_PRIORITY) {
                crate::errln!("ppybench: --realtime: sampling thread: {why}");
            }
        }
        let started = self.request(Frame::Start, "START", |f, at| match *f {
            Frame::Ack { of } if of == kind::START => Some(Ok(Started::Ack)),
            Frame::Sample(s) => Some(Ok(Started::Sample(s, at))),
            Frame::Error {
                code: error_code::BUSY,
                about: kind::START,
                ..
            } => Some(Ok(Started::Busy)),
            Frame::Error {
                code,
                about,
                detail,
            } if about == kind::START || error_code::is_fatal(code) => Some(Err((code, detail))),
            _ => None,
        })?;
        self.phase = Phase::Streaming;
        self.watch.last_arrival = Instant::now();
        self.watch.errors_at_sample = (self.counters.crc_errors, self.counters.protocol_errors);
        if let Started::Sample(s, at) = started {
            self.watch.last_arrival = at;
            return Ok(Some((s, at)));
        }
        Ok(None)
    }

    /// The device's ID frame.
    pub fn identity(&self) -> &Identity {
        &self.id
    }

    /// The port as given to `open`.
    pub fn port_name(&self) -> &str {
        &self.port_name
    }

    /// HEARTBEAT round trip measured during the handshake.
    pub fn handshake_rtt(&self) -> Duration {
        self.rtt
    }

    /// What the device reported with the last sample that arrived.
    pub fn last_report(&self) -> Option<DeviceReport> {
        self.seq.report()
    }

    /// Host processing per sample: from the reader decoding a sample to its answer written.
    pub fn answer_latency(&self) -> LatencyStats {
        self.latency.stats()
    }

    /// A sample frame off the wire through the sequence rules (a blind stop when they have
    /// lost track).
    fn arrive(&mut self, s: SampleFrame, arrived: Instant) -> Result<Option<Sample>, PlantError> {
        self.seq.arrive(s, arrived).map_err(|lost| self.blind(lost))
    }

    fn blind(&mut self, lost: Lost) -> PlantError {
        let why = PlantStop::Blind(format!("{}: {}", self.port_name, lost.0));
        self.stop(why)
    }

    /// Past the stall deadline: before calling it a stall, wait until the reader has come
    /// back from a read that found nothing (so every byte the OS held has been decoded and
    /// sent here), then look once more. A host that was paused (SIGSTOP, a scheduling gap)
    /// finds its buffered samples this way instead of reporting the device stalled. Returns
    /// the next event, or None for a stall. Frames other than samples do not put the stall
    /// off: a line that never goes quiet (garbage, errors) is a stall `DRAIN_WAIT` later.
    fn past_deadline(&mut self) -> Result<Option<Event>, LinkError> {
        let link = &self.link;
        let (idle, give_up) = *self
            .watch
            .drain
            .get_or_insert_with(|| (link.idle_reads(), Instant::now() + DRAIN_WAIT));
        loop {
            // Checked before each event too: frames that keep coming (noise, errors) must not
            // put the stall off for ever.
            if Instant::now() >= give_up {
                return Ok(None);
            }
            if let Some(ev) = self.link.recv(Instant::now() + Duration::from_millis(5))? {
                return Ok(Some(ev));
            }
            if self.link.idle_reads() > idle {
                return self.link.try_recv();
            }
            if Instant::now() >= give_up {
                return Ok(None);
            }
        }
    }

    /// The stop when no sample came for the stall timeout: a stall, or, when frames kept
    /// arriving but none was a valid sample (at least half the samples due came corrupt or
    /// malformed), a corrupt link, with the counts.
    fn no_sample(&mut self) -> PlantError {
        let waited = self.watch.last_arrival.elapsed();
        let ms = waited.as_millis();
        let last = match self.seq.current() {
            Some(c) => format!("after sample {}", c.seq),
            None => "before the first sample".into(),
        };
        let (crc, protocol, due) = self.bad_since_sample();
        let port = &self.port_name;
        let why = if self.mostly_bad() {
            PlantStop::Corrupt(format!(
                "{port}: no valid sample for {ms} ms ({last}): {crc} CRC errors and {protocol} \
                 malformed frames in that time, where {due} samples were due: line noise, a \
                 wrong baud rate or a bad cable, not a stalled device"
            ))
        } else if crc + protocol > 0 {
            PlantStop::Stall(format!(
                "{port}: no sample for {ms} ms ({last}; nothing left unread; {crc} CRC errors \
                 and {protocol} malformed frames meanwhile)"
            ))
        } else {
            PlantStop::Stall(format!(
                "{port}: no sample for {ms} ms ({last}; nothing left unread)"
            ))
        };
        self.stop(why)
    }

    /// CRC errors and malformed frames since the last sample, and the samples due since.
    fn bad_since_sample(&self) -> (u64, u64, u64) {
        let crc = self.counters.crc_errors - self.watch.errors_at_sample.0;
        let protocol = self.counters.protocol_errors - self.watch.errors_at_sample.1;
        let due = self.watch.last_arrival.elapsed().as_micros() as u64 / u64::from(self.period_us);
        (crc, protocol, due)
    }

    /// At least half the samples due since the last one came as bad frames: the line is
    /// alive but yields nothing valid (no buffered sample waits behind such noise).
    fn mostly_bad(&self) -> bool {
        let (crc, protocol, due) = self.bad_since_sample();
        (crc + protocol) * 2 >= due.max(1)
    }

    /// The sample after `self.current`, from the events (the stall, error and hang-up rules).
    fn next_from_events(&mut self) -> Result<Sample, PlantError> {
        loop {
            let deadline = self.watch.last_arrival + self.cfg.stall_timeout;
            let left = deadline.saturating_duration_since(Instant::now());
            // Past the deadline on a line full of noise: no need to wait for it to go quiet.
            if left.is_zero() && self.mostly_bad() {
                return Err(self.no_sample());
            }
            // Past the deadline every event goes through `past_deadline`, which keeps the
            // drain's own time limit.
            let received = if left.is_zero() {
                Ok(None)
            } else {
                self.link.recv(deadline)
            };
            let received = match received {
                Ok(None) => self.past_deadline(),
                other => other,
            };
            let ev = match received {
                Ok(Some(ev)) => ev,
                Ok(None) => return Err(self.no_sample()),
                Err(e) => return Err(self.link_lost(e)),
            };
            match ev {
                Event::Frame(Frame::Sample(s), arrived) => {
                    self.watch = Watch {
                        last_arrival: arrived,
                        errors_at_sample: (self.counters.crc_errors, self.counters.protocol_errors),
                        drain: None,
                    };
                    if let Some(sample) = self.arrive(s, arrived)? {
                        return Ok(sample);
                    }
                }
                Event::Frame(
                    Frame::Error {
                        code,
                        about,
                        detail,
                    },
                    _,
                ) => {
                    if error_code::is_fatal(code) {
                        return Err(self.stop(PlantStop::DeviceError(format!(
                            "{}: {} (code {code:#04x}, detail {detail})",
                            self.port_name,
                            error_code::describe(code)
                        ))));
                    }
                    // Non-fatal: the device refused one frame and nothing changed; counted.
                    let _ = about;
                    self.count_device_error(code);
                }
                // Late answers of the handshake (a retried CONFIGURE or START), stray IDs.
                Event::Frame(_, _) => {}
                Event::Bad(e) => self.count_bad(&e),
            }
        }
    }
}

impl Plant for SerialPlant {
    fn sample_rate_hz(&self) -> f64 {
        1e6 / self.period_us as f64
    }

    fn describe(&self) -> String {
        let id = &self.id;
        format!(
            "serial DAQ on {} (SN {}, firmware {}.{}.{}, protocol v{}) at {} Hz, {:.3}…{:.3} V, \
             {} nm/count, handshake round trip {} µs",
            self.port_name,
            id.serial_str(),
            id.firmware[0],
            id.firmware[1],
            id.firmware[2],
            id.version,
            self.sample_rate_hz(),
            id.v_min_uv as f64 * 1e-6,
            id.v_max_uv as f64 * 1e-6,
            id.y_pm_per_count as f64 * 1e-3,
            self.rtt.as_micros()
        ) + &match &self.loop_side {
            Some(lp) => format!(
                ", {LOOP_ON_DEVICE} (capabilities {:#x}: ring {} samples, loop up to {} Hz, \
                 {} parameters)",
                lp.caps.caps, lp.caps.ring_samples, lp.caps.max_loop_rate_hz, lp.caps.n_params
            ),
            None => String::new(),
        }
    }

    fn header_lines(&self) -> Vec<(String, String)> {
        self.cal
            .map(|info| {
                let json = crate::plant::serial::calibration::info_json(&info).to_string();
                (
                    crate::plant::serial::calibration::HEADER_KEY.to_string(),
                    json,
                )
            })
            .into_iter()
            .collect()
    }

    fn next_sample(&mut self) -> Result<Sample, PlantError> {
        if let Some(why) = &self.stopped {
            return Err(PlantError::Stop(why.clone()));
        }
        match self.phase {
            Phase::Shut => {
                return Err(anyhow!("{}: the plant has been shut down", self.port_name).into())
            }
            Phase::Ready | Phase::Streaming if self.loop_side.is_some() => {
                return self.next_loop_sample()
            }
            Phase::Ready => {
                if let Some((s, arrived)) = self.start()? {
                    if let Some(sample) = self.arrive(s, arrived)? {
                        return Ok(sample);
                    }
                    return self.next_from_events();
                }
            }
            Phase::Streaming => {}
        }
        if let Some(owed) = self.seq.next_owed() {
            return owed.map_err(|lost| self.blind(lost));
        }
        self.next_from_events()
    }

    fn apply(&mut self, volts: f64) -> Result<f64, PlantError> {
        if let Some(why) = &self.stopped {
            return Err(PlantError::Stop(why.clone()));
        }
        if !volts.is_finite() {
            return Err(anyhow!(
                "{}: refusing to command a non-finite voltage ({volts})",
                self.port_name
            )
            .into());
        }
        // The device applied its own command (the runner's controller returned it).
        if let Some(lp) = &self.loop_side {
            return match lp.seq.current() {
                Some(_) => Ok(lp.seq.step().v),
                None => Err(
                    anyhow!("{}: apply() before the first next_sample()", self.port_name).into(),
                ),
            };
        }
        let Some(cur) = self.seq.current() else {
            return Err(
                anyhow!("{}: apply() before the first next_sample()", self.port_name).into(),
            );
        };
        let want = (volts * 1e6).round();
        let held = want.clamp(self.id.v_min_uv as f64, self.id.v_max_uv as f64);
        if held != want {
            self.counters.clamped_commands += 1;
        }
        let uv = held as i32;
        self.send(Frame::SetVoltage {
            seq: cur.seq,
            v_uv: uv,
        })?;
        if let Some(arrived) = cur.arrived {
            self.latency.record(arrived.elapsed());
        }
        Ok(uv as f64 * 1e-6)
    }

    fn shutdown(&mut self) -> Result<(), PlantError> {
        if self.phase == Phase::Shut {
            return Ok(());
        }
        let started = self.phase == Phase::Streaming;
        self.phase = Phase::Shut;
        let hung_up = matches!(self.stopped, Some(PlantStop::HangUp(_)));
        let mut result = Ok(());
        if !hung_up {
            // 0 V as an answer with the sequence number of the last answer: it replaces the
            // held command (v1.1: the same sequence number counts). A looping device refuses
            // SET_VOLTAGE: STOP alone drives its 0 V.
            let stream = self.loop_side.is_none();
            if let (true, true, Some(cur)) = (stream, started, self.seq.current()) {
                result = self.send(Frame::SetVoltage {
                    seq: cur.seq,
                    v_uv: 0,
                });
            }
            // STOP, once more if its ACK does not come (a lost ACK, a corrupted STOP).
            let mut acked = false;
            for _ in 0..2 {
                if result.is_err() || acked {
                    break;
                }
                result = self.send(Frame::Stop);
                if result.is_ok() {
                    // A stalled device will not answer; its watchdog drives 0 V.
                    let until = Instant::now() + self.cfg.stop_ack_timeout;
                    acked = matches!(
                        self.wait_for(until, |f, _| {
                            matches!(f, Frame::Ack { of } if *of == kind::STOP).then_some(())
                        }),
                        Ok(Some(()))
                    );
                }
            }
            self.counters.stop_ack_missing = !acked;
        }
        self.close_reader();
        match result {
            // The link is gone: nothing more can be commanded, and the watchdog has it.
            Err(PlantError::Stop(PlantStop::HangUp(_))) => Ok(()),
            Err(e) => Err(anyhow::Error::from(e)
                .context(format!("{}: could not command 0 V", self.port_name))
                .into()),
            Ok(()) => Ok(()),
        }
    }

    fn counters(&self) -> LinkCounters {
        if let Some(lp) = &self.loop_side {
            let c = lp.seq.counts();
            return LinkCounters {
                sequence_gaps: c.sequence_gaps,
                missing_samples: c.missing_samples,
                ..self.counters
            };
        }
        let seq = self.seq.counts();
        LinkCounters {
            sequence_gaps: seq.sequence_gaps,
            late_answers: seq.late_answers,
            missing_samples: seq.missing_samples,
            answer_p99_us: self.latency.quantile_us(0.99),
            answer_max_us: self.latency.stats().max_us,
            ..self.counters
        }
    }

    fn device_step(&self) -> Option<DeviceStep> {
        self.loop_side.as_ref().map(|lp| lp.seq.step())
    }
}

impl SerialPlant {
    /// Times a loop's port hung up and was opened again (0 for a stream).
    pub fn reattached(&self) -> u64 {
        self.loop_side.as_ref().map_or(0, |lp| lp.reattached)
    }

    fn close_reader(&mut self) {
        self.link.close();
    }
}

/// The loop on the device (docs/protocol.md §14): its handshake, its telemetry, its patience.
impl SerialPlant {
    fn lp(&mut self) -> &mut LoopSide {
        self.loop_side
            .as_mut()
            .expect("called for a loop on the device only")
    }

    /// After the v1 handshake: CAPS (a device without LOOP is refused, naming the port and
    /// its firmware), then every parameter, each acknowledged.
    fn loop_handshake(&mut self, setup: LoopSetup) -> Result<()> {
        let port = self.port_name.clone();
        let id = self.id;
        let device = format!(
            "the device on {port} (SN {}, firmware {}.{}.{})",
            id.serial_str(),
            id.firmware[0],
            id.firmware[1],
            id.firmware[2]
        );
        let refused = |why: &str| {
            anyhow!(
                "controller.location = device: {device} cannot run the loop: {why}; it needs a \
                 firmware with protocol extension LOOP (docs/protocol.md §14), or run the loop \
                 on the host (controller.location = host)"
            )
        };
        let caps = self.request(Frame::Caps, "CAPS", |f, _| match *f {
            Frame::CapsInfo(c) => Some(Ok(Some(c))),
            // A v1 device: a frame of a type it does not know.
            Frame::Error { about, .. } if about == kind::CAPS => Some(Ok(None)),
            Frame::Error { code, detail, .. } if error_code::is_fatal(code) => {
                Some(Err((code, detail)))
            }
            _ => None,
        });
        let caps = match caps {
            Ok(Some(c)) if c.has_loop() => c,
            Ok(Some(c)) => {
                return Err(refused(&format!(
                    "its capabilities ({:#x}) do not include LOOP",
                    c.caps
                )))
            }
            Ok(None) => return Err(refused("it does not know CAPS (a protocol-v1 device)")),
            Err(PlantError::Stop(s)) => return Err(s.into()),
            Err(_) => return Err(refused("it did not answer CAPS")),
        };
        let rate = self.cfg.sample_rate_hz;
        if rate > caps.max_loop_rate_hz as f64 {
            bail!(
                "plant.sample_rate_hz = {rate} exceeds what {device} runs its loop at ({} Hz)",
                caps.max_loop_rate_hz
            );
        }
        for (index, value) in within_range(&setup.params, &id) {
            let what = format!(
                "LOOP_PARAM {index} ({} = {value})",
                loop_param::describe(index)
            );
            self.request(Frame::LoopParam { index, value }, &what, |f, _| match *f {
                Frame::Ack { of } if of == kind::LOOP_PARAM => Some(Ok(())),
                Frame::Error {
                    code,
                    about,
                    detail,
                } if about == kind::LOOP_PARAM || error_code::is_fatal(code) => {
                    Some(Err((code, detail)))
                }
                _ => None,
            })?;
        }
        let now = Instant::now();
        self.loop_side = Some(Box::new(LoopSide {
            seq: LoopSequencer::new(
                self.period_us,
                self.cfg.max_missing_run,
                id.y_pm_per_count,
                setup.theta0,
                setup.trace0,
            ),
            setup,
            caps,
            last_ack: now,
            last_resend: None,
            last_heard: now,
            quiet_idle: None,
            ending: None,
            reattached: 0,
            down_since: None,
        }));
        Ok(())
    }

    /// LOOP_START, resent until confirmed: by its ACK, by a loop sample (the ACK was lost), or
    /// by BUSY (an earlier one got through). The sample that confirmed it, if one did.
    fn loop_start(&mut self) -> Result<Option<LoopFrame>, PlantError> {
        if self.cfg.realtime {
            if let Err(why) = realtime::fifo(realtime::SAMPLER_PRIORITY) {
                crate::errln!("ppybench: --realtime: sampling thread: {why}");
            }
        }
        let first = self.request(Frame::LoopStart, "LOOP_START", |f, at| match *f {
            Frame::Ack { of } if of == kind::LOOP_START => Some(Ok(None)),
            Frame::LoopSample(s) => Some(Ok(Some((s, None, at)))),
            Frame::LoopSampleEst(s, e) => Some(Ok(Some((s, Some(e), at)))),
            Frame::Error {
                code: error_code::BUSY,
                about: kind::LOOP_START,
                ..
            } => Some(Ok(None)),
            Frame::Error {
                code,
                about,
                detail,
            } if about == kind::LOOP_START || error_code::is_fatal(code) => {
                Some(Err((code, detail)))
            }
            _ => None,
        });
        let first = match first {
            Err(PlantError::Other(e)) => {
                let params = "every parameter is checked at LOOP_START; a refusal's detail is \
                              its index in docs/protocol.md §14.2";
                return Err(e.context(params).into());
            }
            other => other?,
        };
        self.phase = Phase::Streaming;
        let now = Instant::now();
        let lp = self.lp();
        lp.last_ack = now;
        lp.last_heard = now;
        Ok(first)
    }

    /// The next sample of the loop's telemetry, in order and complete: gaps asked for again,
    /// MISSING only where the device's ring lost them, the device's end reported after the
    /// samples before it.
    fn next_loop_sample(&mut self) -> Result<Sample, PlantError> {
        if self.phase == Phase::Ready {
            if let Some((s, e, at)) = self.loop_start()? {
                self.lp().last_heard = at;
                if let Some(sample) = self.loop_arrive(s, e, at)? {
                    return Ok(sample);
                }
            }
        }
        loop {
            let lp = self.lp();
            if let Some(missing) = lp.seq.next_owed() {
                return Ok(missing);
            }
            if let Some(end) = &lp.ending {
                let all = end.tail_end.is_some_and(|n| lp.seq.next() == n);
                if all || Instant::now() >= end.give_up {
                    let why = end.why.clone();
                    return Err(self.stop(why));
                }
            }
            self.loop_keepalive()?;
            let received = self.link.recv(Instant::now() + Duration::from_millis(10));
            let ev = match received {
                Ok(Some(ev)) => ev,
                Ok(None) => {
                    self.loop_quiet()?;
                    continue;
                }
                Err(e) => {
                    self.reattach(e)?;
                    continue;
                }
            };
            let lp = self.lp();
            lp.last_heard = Instant::now();
            lp.quiet_idle = None;
            match ev {
                Event::Frame(Frame::LoopSample(s), at) => {
                    if let Some(sample) = self.loop_arrive(s, None, at)? {
                        return Ok(sample);
                    }
                }
                Event::Frame(Frame::LoopSampleEst(s, e), at) => {
                    if let Some(sample) = self.loop_arrive(s, Some(e), at)? {
                        return Ok(sample);
                    }
                }
                Event::Frame(Frame::LoopStatus(st), _) => self.on_loop_status(&st)?,
                Event::Frame(
                    Frame::Error {
                        code: error_code::LOST,
                        detail,
                        ..
                    },
                    _,
                ) => {
                    let r = self.lp().seq.lost(detail);
                    r.map_err(|lost| self.blind(lost))?;
                }
                Event::Frame(
                    Frame::Error {
                        code,
                        about,
                        detail,
                    },
                    _,
                ) if error_code::is_fatal(code) => {
                    let why = PlantStop::DeviceError(format!(
                        "{}: the device's loop ended: {} (code {code:#04x}, about {about:#04x}, \
                         detail {detail})",
                        self.port_name,
                        error_code::describe(code)
                    ));
                    self.loop_ending(why)?;
                }
                Event::Frame(Frame::Error { code, .. }, _) => self.count_device_error(code),
                // Late answers of the handshake, CAPS_INFO after a reattach, stray frames.
                Event::Frame(_, _) => {}
                Event::Bad(e) => self.count_bad(&e),
            }
        }
    }

    fn loop_arrive(
        &mut self,
        s: SampleFrame,
        est: Option<protocol::LoopEstimate>,
        arrived: Instant,
    ) -> Result<Option<Sample>, PlantError> {
        let r = self.lp().seq.arrive(s, est, arrived);
        if let Ok(Some(_)) = r {
            self.lp().down_since = None;
        }
        r.map_err(|lost| self.blind(lost))
    }

    /// The device's loop ended (a fatal error, or a status that says so): ask where its ring
    /// ends, read the samples up to there (at most `TAIL_WAIT`), then stop with `why`.
    fn loop_ending(&mut self, why: PlantStop) -> Result<(), PlantError> {
        if self.lp().ending.is_none() {
            self.lp().ending = Some(Ending {
                why,
                tail_end: None,
                give_up: Instant::now() + TAIL_WAIT,
            });
            self.send(Frame::LoopStatusQuery)?;
        }
        Ok(())
    }

    fn on_loop_status(&mut self, st: &LoopStatus) -> Result<(), PlantError> {
        match st.state {
            loop_state::LOOPING => Ok(()),
            loop_state::ENDED => {
                let why = PlantStop::DeviceError(format!(
                    "{}: the device's loop ended ({}) at sample {}",
                    self.port_name,
                    loop_reason::name(st.reason),
                    st.next
                ));
                self.loop_ending(why)?;
                if let Some(end) = &mut self.lp().ending {
                    end.tail_end = Some(st.next);
                }
                Ok(())
            }
            _ => Err(self.stop(PlantStop::DeviceError(format!(
                "{}: the device is not looping and holds no loop (it restarted, or another \
                 host said HELLO): the run cannot go on",
                self.port_name
            )))),
        }
    }

    /// LOOP_ACK (next, 0) every `LOOP_ACK_EVERY`; LOOP_ACK (next, 1) while a gap is open, at
    /// most every `RESEND_EVERY`.
    fn loop_keepalive(&mut self) -> Result<(), PlantError> {
        let now = Instant::now();
        let lp = self.lp();
        let next = lp.seq.next();
        let frame = match lp.seq.resend_from() {
            Some(from)
                if lp
                    .last_resend
                    .is_none_or(|t| now.duration_since(t) >= RESEND_EVERY) =>
            {
                lp.last_resend = Some(now);
                Frame::LoopAck {
                    next: from,
                    resend: 1,
                }
            }
            _ if now.duration_since(lp.last_ack) >= LOOP_ACK_EVERY => {
                Frame::LoopAck { next, resend: 0 }
            }
            _ => return Ok(()),
        };
        self.lp().last_ack = now;
        match self.link.send(&frame) {
            Ok(()) => Ok(()),
            Err(e) => self.reattach(e),
        }
    }

    /// Nothing came for a while: past `LOOP_PATIENCE` without a byte (and with the reader
    /// once more finding nothing to read), the run ends.
    fn loop_quiet(&mut self) -> Result<(), PlantError> {
        let idle = self.link.idle_reads();
        let lp = self.lp();
        if lp.last_heard.elapsed() < LOOP_PATIENCE {
            return Ok(());
        }
        match lp.quiet_idle {
            None => {
                lp.quiet_idle = Some(idle);
                Ok(())
            }
            Some(then) if idle > then => {
                let after = match lp.seq.current() {
                    Some(c) => format!("after sample {}", c.seq),
                    None => "before the first sample".into(),
                };
                let link_loss = lp.setup.link_loss_s;
                Err(self.stop(PlantStop::Stall(format!(
                    "{}: nothing from the device's loop for {} s ({after}, nothing left \
                     unread); the device ends its loop at 0 V after controller.link_loss_s = \
                     {link_loss} s without the host",
                    self.port_name,
                    LOOP_PATIENCE.as_secs()
                ))))
            }
            Some(_) => Ok(()),
        }
    }

    /// The line failed (a hang-up: the cable pulled, the board reset its USB, the pty
    /// closed): open the port again by its name every `REATTACH_EVERY`, up to
    /// `LOOP_PATIENCE`, and go on from what the host has — CAPS, LOOP_STATUS?, LOOP_ACK with
    /// resend; never HELLO, which would end the device's loop.
    fn reattach(&mut self, e: LinkError) -> Result<(), PlantError> {
        let port = self.port_name.clone();
        let first = format!("{e:?}");
        self.link.close();
        // Counted from the first failure: a port that opens and fails again at once does
        // not put the end off.
        let since = *self.lp().down_since.get_or_insert_with(Instant::now);
        let give_up = since + LOOP_PATIENCE;
        loop {
            if Instant::now() >= give_up {
                let link_loss = self.lp().setup.link_loss_s;
                return Err(self.stop(PlantStop::HangUp(format!(
                    "{port}: the line failed ({first}) and the port did not come back within \
                     {} s; the device ends its loop at 0 V after controller.link_loss_s = \
                     {link_loss} s without the host",
                    LOOP_PATIENCE.as_secs()
                ))));
            }
            std::thread::sleep(REATTACH_EVERY);
            let Ok(handle) = serialport::new(&port, self.baud)
                .timeout(Duration::from_millis(50))
                .open()
            else {
                continue;
            };
            // --realtime for the new reader too: the first one got it (cfg.realtime holds
            // only then), and without asking, this one would inherit the sampling thread's
            // lower priority.
            let start = reader_start(self.cfg.realtime, None);
            let Ok(link) = Link::threaded(handle, &port, READ_TIMEOUT, start) else {
                continue;
            };
            self.link = link;
            let now = Instant::now();
            let next = {
                let lp = self.lp();
                lp.reattached += 1;
                lp.last_heard = now;
                lp.quiet_idle = None;
                lp.last_ack = now;
                lp.last_resend = Some(now);
                lp.seq.next()
            };
            for frame in [
                Frame::Caps,
                Frame::LoopStatusQuery,
                Frame::LoopAck { next, resend: 1 },
            ] {
                if self.link.send(&frame).is_err() {
                    break;
                }
            }
            return Ok(());
        }
    }
}

/// What a reader thread runs first: with `rt` (--realtime), SCHED_FIFO at READER_PRIORITY,
/// asked for by the thread itself (a thread inherits its creator's policy, and a reattach
/// starts its reader from the sampling thread, one priority below); the answer goes to
/// `report`, if given.
fn reader_start(
    rt: bool,
    report: Option<mpsc::Sender<Result<(), String>>>,
) -> impl FnOnce() + Send + 'static {
    move || {
        if rt {
            let got = realtime::fifo(realtime::READER_PRIORITY);
            if let Some(tx) = report {
                let _ = tx.send(got);
            }
        }
    }
}

/// A loop sample as it came: the frame, θ̂ if it carried it, when it arrived.
type LoopFrame = (SampleFrame, Option<protocol::LoopEstimate>, Instant);

impl Drop for SerialPlant {
    fn drop(&mut self) {
        let _ = self.shutdown();
    }
}

/// The loop's parameters with the guard's clip within the output range the device's ID
/// states (and `v_warn` no higher than the clip): the device refuses a wider clip, which it
/// could not drive, and a host-loop run clamps its commands to the same range (§8, §14.6).
fn within_range(params: &[(u16, f64)], id: &Identity) -> Vec<(u16, f64)> {
    let range = f64::from(id.v_max_uv.min(id.v_min_uv.saturating_neg())) * 1e-6;
    let limit = params
        .iter()
        .find(|&&(i, _)| i == loop_param::V_LIMIT)
        .map_or(range, |&(_, v)| v.min(range));
    params
        .iter()
        .map(|&(i, v)| match i {
            loop_param::V_LIMIT => (i, limit),
            loop_param::V_WARN => (i, v.min(limit)),
            _ => (i, v),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_loops_clip_is_sent_within_the_devices_range() {
        let id = |lo: i32, hi: i32| Identity {
            version: 1,
            firmware: [1, 0, 0],
            serial: Identity::serial_field("T"),
            max_rate_hz: 1000,
            v_min_uv: lo,
            v_max_uv: hi,
            y_pm_per_count: 1000,
        };
        let params = [
            (0, 0.0),
            (loop_param::V_LIMIT, 1.6),
            (loop_param::V_WARN, 1.5),
        ];
        // The rig's stage (±1.317 626 V): the clip and the warning level come down to it.
        assert_eq!(
            within_range(&params, &id(-1_317_626, 1_317_626)),
            [(0, 0.0), (2, 1.317626), (3, 1.317626)]
        );
        // An asymmetric range: its narrower side.
        assert_eq!(
            within_range(&params, &id(-1_200_000, 2_000_000)),
            [(0, 0.0), (2, 1.2), (3, 1.2)]
        );
        // A wide one changes nothing.
        assert_eq!(within_range(&params, &id(-2_000_000, 2_000_000)), params);
    }

    /// The scheduling policy and real-time priority of the calling thread (proc(5): fields
    /// 41 and 40 of /proc/thread-self/stat, counted after the command name's parenthesis).
    fn own_scheduling() -> (u32, u32) {
        let stat = std::fs::read_to_string("/proc/thread-self/stat").unwrap();
        let rest = &stat[stat.rfind(')').unwrap() + 2..];
        let f: Vec<&str> = rest.split_whitespace().collect();
        // rest starts at field 3.
        (f[41 - 3].parse().unwrap(), f[40 - 3].parse().unwrap())
    }

    /// Issue 29: a reader started by a reattach asks for --realtime's priority itself, from a
    /// thread at the sampling thread's priority as from one at normal priority; without
    /// --realtime it keeps what it inherits.
    #[test]
    fn a_reader_started_again_runs_at_the_readers_priority() {
        const SCHED_FIFO: u32 = 1;
        let probe = |creator: Option<i32>, rt: bool| {
            std::thread::spawn(move || {
                if let Some(p) = creator {
                    realtime::fifo(p)?;
                }
                std::thread::spawn(move || {
                    reader_start(rt, None)();
                    own_scheduling()
                })
                .join()
                .map_err(|_| "the reader panicked".to_string())
            })
            .join()
            .unwrap()
        };
        match probe(Some(realtime::SAMPLER_PRIORITY), true) {
            Ok(got) => assert_eq!(got, (SCHED_FIFO, realtime::READER_PRIORITY as u32)),
            Err(why) => {
                // Straight to stderr, as the integration tests' skips (.ci/run counts them).
                use std::io::Write;
                let _ = writeln!(
                    std::io::stderr().lock(),
                    "SKIPPED: a_reader_started_again_runs_at_the_readers_priority: {why}"
                );
                return;
            }
        }
        assert_eq!(
            probe(None, true).unwrap(),
            (SCHED_FIFO, realtime::READER_PRIORITY as u32)
        );
        assert_eq!(
            probe(Some(realtime::SAMPLER_PRIORITY), false).unwrap(),
            (SCHED_FIFO, realtime::SAMPLER_PRIORITY as u32)
        );
        assert_eq!(probe(None, false).unwrap().0, 0, "normal (SCHED_OTHER)");
    }

    #[test]
    fn period_must_be_whole_microseconds() {
        assert_eq!(SerialConfig::new(1000.0).period_us().unwrap(), 1000);
        assert_eq!(SerialConfig::new(250.0).period_us().unwrap(), 4000);
        let err = SerialConfig::new(300.0).period_us().unwrap_err();
        assert!(err.to_string().contains("whole number"), "{err}");
        let err = SerialConfig::new(2000.0).period_us().unwrap_err();
        assert!(err.to_string().contains("1000 Hz"), "{err}");
    }

    #[test]
    fn periods_the_watchdog_and_stall_timeout_cannot_cover_are_refused() {
        assert_eq!(SerialConfig::new(20.0).period_us().unwrap(), 50_000);
        for rate in [10.0, 5.0, 1.0] {
            let err = SerialConfig::new(rate).period_us().unwrap_err().to_string();
            assert!(err.contains("watchdog") && err.contains("20 Hz"), "{err}");
        }
        let cfg = SerialConfig {
            stall_timeout: Duration::from_millis(30),
            ..SerialConfig::new(50.0)
        };
        let err = cfg.period_us().unwrap_err().to_string();
        assert!(
            err.contains("stall_timeout_s") && err.contains("two sample periods"),
            "{err}"
        );
    }
}
