//! A protocol-v1 device on a pseudo-terminal, with a `Plant` behind it.
//!
//! The device core is [`Device`] (the twin of the C firmware); this module adds what a board
//! adds: a sample clock, a DAC and ADC (the plant), and a serial line (the master side of a
//! pty; hosts open the slave side). It paces on deadlines (`start + n·period`), never on
//! accumulated sleeps, and can inject the faults a real link has.
//!
//! With [`EmulatorConfig::loop_ring`] it has the extension LOOP (docs/protocol.md §14): the
//! core's loop (`experiment::onboard::CoreProgram`) runs at each tick, and every frame goes
//! through a bounded transmit buffer, as on a board: when the host stops reading (the pty's
//! buffer full) the buffer fills, the ring's cursor waits and the loop ticks on; a host that
//! closes the terminal and opens it again finds the loop still running.
//!
//! With [`EmulatorConfig::cal`] it has the extension CAL (§15): a calibration record kept in a
//! file (its "flash"), TEST_HOLD, and an output-sense channel reading the voltage its true DAC
//! drives and the simulated actuator's current, with a little noise. Its true values
//! ([`CalConfig::truth`]) may differ from the build's, so that a calibration has something to
//! find.

use std::io::{ErrorKind, Read, Write};
use std::sync::atomic::{AtomicBool, AtomicI32, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serialport::{SerialPort, TTYPort};

use super::calibration::{boot_info, build_record, Analog, FileStore};
use super::device::{Device, OutputReading};
use super::protocol::{error_code, kind, status, CalRecord, Decoder, Frame, FrameError, Identity};
use super::{LatencyHistogram, LatencyStats};
use crate::experiment::onboard::CoreProgram;
use crate::plant::Plant;

/// Builds the plant behind the device for a sample rate (Hz); called on every CONFIGURE,
/// so each host session gets a fresh actuator.
pub type PlantFactory = Box<dyn FnMut(f64) -> Result<Box<dyn Plant>> + Send>;

/// Told the path of the terminal a hang-up that keeps the device's state plugs back in.
pub type ReplugHook = Box<dyn FnMut(&str) -> Result<()> + Send>;

/// Faults to inject. Rates are probabilities per sample frame; durations count from each START.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Faults {
    /// Flip one random bit of this share of the sample frames.
    pub corrupt: f64,
    /// Leave out this share of the sample frames (the sequence number still advances).
    pub drop: f64,
    /// Go silent this long after START: no samples, no answers (the watchdog still runs).
    /// A HELLO resets the device.
    pub stall_after: Option<Duration>,
    /// Close the terminal this long after START, as if unplugged.
    pub hangup_after: Option<Duration>,
    /// With `hangup_after`: only the link goes (a board powered on its own whose USB cable
    /// was pulled, or the host's port closed): the device runs on, its loop and ring intact,
    /// and a new terminal is plugged in [`REPLUG_AFTER`] later within the same `run`
    /// (announced through [`Emulator::on_replug`]). Without it the device is rebooted.
    pub hangup_keeps_state: bool,
    /// After this many samples of each session, the device's sequence counter jumps ahead
    /// by the second number: CRC-valid samples far ahead of the last (a device that lost
    /// count); its clock runs on as before.
    pub seq_jump: Option<(u64, u32)>,
    /// After this many samples of each session, every `t_us` sent is off by the second
    /// number, µs: a device clock that disagrees with its sequence numbers (negative: back).
    pub time_jump: Option<(u64, i64)>,
    /// Corrupt one bit of the first ACK of each of these frame types in every session
    /// (after each HELLO): a lost ACK.
    pub lose_first_ack: Vec<u8>,
    /// The sensor's range, mm: readings beyond ±this go out clipped to it, flagged OVERRANGE.
    pub sensor_range_mm: Option<f64>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct EmulatorConfig {
    pub identity: Identity,
    pub faults: Faults,
    /// Seed of the fault injection.
    pub seed: u64,
    /// Print connection events to stderr.
    pub verbose: bool,
    /// The extension LOOP with a ring of this many samples (`None`: a v1.1 device, which
    /// answers the frames of §14 with BAD_FRAME).
    pub loop_ring: Option<u32>,
    /// The extension CAL (`None`: a device without it answers §15's frames with BAD_FRAME).
    pub cal: Option<CalConfig>,
}

/// The extension CAL of an emulated device.
#[derive(Debug, Clone, PartialEq)]
pub struct CalConfig {
    /// The file the record is kept in, read at every boot (`None`: in memory only).
    pub file: Option<std::path::PathBuf>,
    /// The board's true values, which a calibration has to find (default: the build's).
    pub truth: CalRecord,
    /// A file holding the target's displacement, mm (a gauge block under the sensor), read at
    /// every START: how a test moves the target between a calibration's two positions.
    pub target_file: Option<std::path::PathBuf>,
}

/// Seconds of samples the ring of an emulated LOOP device holds at its fastest rate (§14.4
/// asks for at least 5).
pub const LOOP_RING_SECONDS: u32 = 6;
/// The transmit buffer of a LOOP device, bytes: what a board's UART or USB endpoint queues
/// (about 140 loop samples).
const TX_CAPACITY: usize = 4096;
/// Of it, what the ring's samples leave free for answers: a host that comes back after the
/// buffer filled gets its LOOP_STATUS at once, not behind a dropped answer.
const TX_ANSWER_ROOM: usize = 256;

/// How long a hang-up that keeps the device's state leaves it without a terminal.
pub const REPLUG_AFTER: Duration = Duration::from_secs(1);
/// Ticks more than this late are simulated but not sent (the device missed its deadline).
const MISSED_TICK: Duration = Duration::from_millis(100);
/// Longest a write to the host may block before the frame is dropped.
const WRITE_TIMEOUT: Duration = Duration::from_millis(5);
/// Longest the loop sleeps, so that stop requests and fault clocks are seen promptly.
const MAX_WAIT: Duration = Duration::from_millis(10);
const RTT_SLOTS: usize = 4096;

impl EmulatorConfig {
    /// An emulated DAQ with an output range of ±`input_limit_v`, 10 nm per count, up to
    /// 1 kHz; `seed` seeds its fault injection.
    pub fn new(input_limit_v: f64, seed: u64) -> EmulatorConfig {
        let limit_uv = (input_limit_v * 1e6).round().min(i32::MAX as f64) as i32;
        EmulatorConfig {
            identity: Identity {
                version: super::protocol::PROTOCOL_VERSION,
                firmware: [
                    env!("CARGO_PKG_VERSION_MAJOR").parse().unwrap_or(0),
                    env!("CARGO_PKG_VERSION_MINOR").parse().unwrap_or(0),
                    env!("CARGO_PKG_VERSION_PATCH").parse().unwrap_or(0),
                ],
                serial: Identity::serial_field("PPYBENCH-EMU"),
                max_rate_hz: super::protocol::MAX_RATE_HZ,
                v_min_uv: -limit_uv,
                v_max_uv: limit_uv,
                y_pm_per_count: 10_000,
            },
            faults: Faults::default(),
            seed,
            verbose: false,
            loop_ring: None,
            cal: None,
        }
    }

    /// The same device with the extension CAL, its record kept in `file`, its true values
    /// the build's (change [`CalConfig::truth`] for a board that needs calibrating).
    pub fn with_cal(mut self, file: Option<std::path::PathBuf>) -> EmulatorConfig {
        self.cal = Some(CalConfig {
            file,
            truth: build_record(self.identity.y_pm_per_count),
            target_file: None,
        });
        self
    }

    /// The same device with the extension LOOP, its ring [`LOOP_RING_SECONDS`] long.
    pub fn with_loop(mut self) -> EmulatorConfig {
        self.loop_ring = Some(LOOP_RING_SECONDS * self.identity.max_rate_hz);
        self
    }

    /// A freshly booted device of this configuration (a CAL device reads its store; one that
    /// became unreadable since the start boots with the build's values).
    fn device(&self) -> Device {
        let d = match self.loop_ring {
            Some(ring) => Device::with_loop(self.identity, Box::new(CoreProgram::new()), ring),
            None => Device::new(self.identity),
        };
        match &self.cal {
            Some(c) => {
                let build = build_record(self.identity.y_pm_per_count);
                let info = boot_info(c.file.as_deref(), build).map_or_else(
                    |_| boot_info(None, build).expect("no file to read").0,
                    |(info, _)| info,
                );
                d.with_cal(
                    info,
                    Box::new(FileStore {
                        path: c.file.clone(),
                    }),
                )
            }
            None => d,
        }
    }
}

/// Live counters of a running emulator (readable from other threads). The device's state
/// (streaming, looping, the output) is published before each frame it sends, so a host that
/// has read an answer (STOP's ACK) finds the state that answer reports, never an older one.
#[derive(Debug, Default)]
pub struct Monitor {
    pub streaming: AtomicBool,
    pub looping: AtomicBool,
    pub dac_uv: AtomicI32,
    pub sessions: AtomicU64,
    pub samples_sent: AtomicU64,
    pub samples_dropped: AtomicU64,
    pub samples_corrupted: AtomicU64,
    pub ticks_missed: AtomicU64,
    pub stale_samples: AtomicU64,
    pub commands: AtomicU64,
    pub watchdog_trips: AtomicU64,
    pub bad_frames_received: AtomicU64,
    pub writes_dropped: AtomicU64,
}

/// A copy of the [`Monitor`] at one moment.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MonitorSnapshot {
    pub streaming: bool,
    pub looping: bool,
    pub dac_uv: i32,
    pub sessions: u64,
    pub samples_sent: u64,
    pub samples_dropped: u64,
    pub samples_corrupted: u64,
    pub ticks_missed: u64,
    pub stale_samples: u64,
    pub commands: u64,
    pub watchdog_trips: u64,
    pub bad_frames_received: u64,
    pub writes_dropped: u64,
}

impl Monitor {
    pub fn snapshot(&self) -> MonitorSnapshot {
        let g = |a: &AtomicU64| a.load(Ordering::Relaxed);
        MonitorSnapshot {
            streaming: self.streaming.load(Ordering::Relaxed),
            looping: self.looping.load(Ordering::Relaxed),
            dac_uv: self.dac_uv.load(Ordering::Relaxed),
            sessions: g(&self.sessions),
            samples_sent: g(&self.samples_sent),
            samples_dropped: g(&self.samples_dropped),
            samples_corrupted: g(&self.samples_corrupted),
            ticks_missed: g(&self.ticks_missed),
            stale_samples: g(&self.stale_samples),
            commands: g(&self.commands),
            watchdog_trips: g(&self.watchdog_trips),
            bad_frames_received: g(&self.bad_frames_received),
            writes_dropped: g(&self.writes_dropped),
        }
    }

    fn add(a: &AtomicU64) {
        a.fetch_add(1, Ordering::Relaxed);
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Exit {
    /// The stop flag was raised.
    Stopped,
    /// The hang-up fault closed the terminal; `replug` opens a new one.
    HungUp,
}

#[derive(Debug, Clone)]
pub struct RunReport {
    pub exit: Exit,
    pub counters: MonitorSnapshot,
    /// From writing a sample to reading the host's SET_VOLTAGE for it.
    pub answer_rtt: LatencyStats,
    /// How late the loop woke for each tick.
    pub tick_lateness: LatencyStats,
}

pub struct Emulator {
    cfg: EmulatorConfig,
    factory: PlantFactory,
    master: Option<TTYPort>,
    // Held open so that the master never reads EOF while no host is connected.
    slave: Option<TTYPort>,
    slave_path: String,
    device: Device,
    monitor: Arc<Monitor>,
    rng: StdRng,
    /// Told the new terminal's path when a hang-up that keeps the state plugs one back in.
    on_replug: Option<ReplugHook>,
    /// A CAL device's analog side: its true DAC, sensor and sense channel.
    analog: Option<Analog>,
}

fn open_pty() -> Result<(TTYPort, TTYPort, String)> {
    let (master, slave) =
        TTYPort::pair().map_err(|e| anyhow!("cannot open a pseudo-terminal: {e}"))?;
    close_on_exec(&master)?;
    close_on_exec(&slave)?;
    let path = slave
        .name()
        .ok_or_else(|| anyhow!("the pseudo-terminal has no name"))?;
    Ok((master, slave, path))
}

/// The terminal's ends are not handed to programs started later by this process:
/// `TTYPort::pair` opens both without `O_CLOEXEC`, so a child started while the emulator ran
/// (in the tests, another test's `ppybench`) held the master open for as long as it lived,
/// and closing it — the hang-up fault — reached the host only when that child ended (216
/// and 430 ms late in two test runs, against ~1 ms). What is left is a child started in the
/// microseconds between the pair's open and this.
#[allow(unsafe_code)] // libc's fcntl
fn close_on_exec(port: &TTYPort) -> Result<()> {
    use std::os::unix::io::AsRawFd;
    let fd = port.as_raw_fd();
    // SAFETY: fcntl on a descriptor `port` owns and keeps open; F_GETFD/F_SETFD touch only
    // its descriptor flags.
    let set = unsafe {
        let flags = libc::fcntl(fd, libc::F_GETFD);
        flags >= 0 && libc::fcntl(fd, libc::F_SETFD, flags | libc::FD_CLOEXEC) == 0
    };
    if !set {
        bail!(
            "cannot set up the pseudo-terminal: {}",
            std::io::Error::last_os_error()
        );
    }
    Ok(())
}

/// Everything one `run` keeps between loop turns.
struct Session {
    epoch: Instant,
    decoder: Decoder,
    rx: Vec<Result<Frame, FrameError>>,
    plant: Option<Box<dyn Plant>>,
    start_at: Option<Instant>,
    next_tick: Instant,
    tick_n: u64,
    stalled: bool,
    /// Unplugged by a hang-up that keeps the state: when the new terminal comes.
    unplugged_until: Option<Instant>,
    /// Such a hang-up came since the last START (it comes once per START).
    hung_up: bool,
    resync: bool,
    wire: Vec<u8>,
    /// A LOOP device's transmit buffer: whole frames queued, written as the pty takes them.
    tx: Vec<u8>,
    sent_at: Vec<(u32, Option<Instant>)>,
    /// ACK types already corrupted this session (`Faults::lose_first_ack`).
    acks_lost: Vec<u8>,
    rtt: LatencyHistogram,
    lateness: LatencyHistogram,
    /// A CAL device: the actuator behind a hold (1 kHz), when its next step is due, its
    /// charge at the last step and the current it drew, A; the stream's current likewise.
    hold_plant: Option<Box<dyn Plant>>,
    hold_next: Instant,
    charge: Option<f64>,
    current_a: Option<f64>,
    /// The target's displacement (a gauge block), mm, read at START.
    target_mm: f64,
    before: Vec<Frame>,
}

impl Session {
    /// The device's µs clock: wraps like a 32-bit timer.
    fn us(&self, t: Instant) -> u32 {
        t.saturating_duration_since(self.epoch).as_micros() as u64 as u32
    }
}

impl Emulator {
    pub fn new(cfg: EmulatorConfig, factory: PlantFactory) -> Result<Emulator> {
        for (name, rate) in [("corrupt", cfg.faults.corrupt), ("drop", cfg.faults.drop)] {
            if !(0.0..=1.0).contains(&rate) {
                bail!("--{name} {rate}: a rate must lie within 0…1");
            }
        }
        if let Some(r) = cfg.faults.sensor_range_mm {
            if !(r.is_finite() && r > 0.0) {
                bail!("--sensor-range {r}: must be a positive number of mm");
            }
        }
        let analog = match &cfg.cal {
            Some(c) => {
                let build = build_record(cfg.identity.y_pm_per_count);
                // A --cal-file that is no store is the user's input to fix: exit 2.
                let (_, note) =
                    boot_info(c.file.as_deref(), build).map_err(crate::outcome::as_bad_input)?;
                if let Some(note) = note {
                    crate::errln!("ppybench emulate: {note}");
                }
                Some(Analog::new(c.truth, cfg.seed))
            }
            None => None,
        };
        let (master, slave, slave_path) = open_pty()?;
        Ok(Emulator {
            analog,
            rng: StdRng::seed_from_u64(cfg.seed),
            device: cfg.device(),
            cfg,
            factory,
            master: Some(master),
            slave: Some(slave),
            slave_path,
            monitor: Arc::new(Monitor::default()),
            on_replug: None,
        })
    }

    /// Call `f` with the new terminal's path each time a hang-up that keeps the device's
    /// state plugs one back in (`ppybench emulate` points its link there).
    pub fn on_replug(&mut self, f: ReplugHook) {
        self.on_replug = Some(f);
    }

    /// The terminal hosts open (e.g. `/dev/pts/N`).
    pub fn slave_path(&self) -> &str {
        &self.slave_path
    }

    pub fn monitor(&self) -> Arc<Monitor> {
        self.monitor.clone()
    }

    /// After a hang-up: a new terminal (a new path) and a freshly booted device.
    pub fn replug(&mut self) -> Result<()> {
        let (master, slave, path) = open_pty()?;
        self.master = Some(master);
        self.slave = Some(slave);
        self.slave_path = path;
        self.device = self.cfg.device();
        self.publish();
        Ok(())
    }

    fn log(&self, msg: impl AsRef<str>) {
        if self.cfg.verbose {
            crate::errln!("ppybench emulate: {}", msg.as_ref());
        }
    }

    fn publish(&self) {
        self.monitor
            .streaming
            .store(self.device.streaming(), Ordering::Relaxed);
        self.monitor
            .looping
            .store(self.device.looping(), Ordering::Relaxed);
        self.monitor
            .dac_uv
            .store(self.device.dac_uv(), Ordering::Relaxed);
    }

    fn write(&mut self, s: &mut Session, frame: &Frame, corrupt: bool) -> Result<bool> {
        // Published only at the end of a turn, the state lagged the ACK: a host could read
        // STOP's ACK and find the device still streaming at its last command (a loaded
        // machine's suite failed on it).
        self.publish();
        if self.cfg.loop_ring.is_some() {
            return Ok(self.queue(s, frame, corrupt));
        }
        let Some(master) = self.master.as_mut() else {
            return Ok(false);
        };
        s.wire.clear();
        if s.resync {
            s.wire.push(0);
        }
        frame.encode(&mut s.wire);
        if corrupt {
            let start = usize::from(s.resync);
            let at = self.rng.random_range(start..s.wire.len() - 1);
            s.wire[at] ^= 1 << self.rng.random_range(0..8);
        }
        master
            .set_timeout(WRITE_TIMEOUT)
            .map_err(|e| anyhow!("pty: {e}"))?;
        match master.write_all(&s.wire) {
            Ok(()) => {
                s.resync = false;
                Ok(true)
            }
            Err(e) if e.kind() == ErrorKind::TimedOut => {
                // Nobody is reading: drop it, and end the torn frame before the next one.
                s.resync = true;
                Monitor::add(&self.monitor.writes_dropped);
                Ok(false)
            }
            Err(e) => Err(anyhow!("writing to the pseudo-terminal: {e}")),
        }
    }

    /// A LOOP device: the frame into the transmit buffer if it fits whole (else dropped, as
    /// §6 drops a frame that does not fit; the ring's samples are only taken as room allows).
    fn queue(&mut self, s: &mut Session, frame: &Frame, corrupt: bool) -> bool {
        if frame.wire_len() > TX_CAPACITY - s.tx.len() {
            Monitor::add(&self.monitor.writes_dropped);
            return false;
        }
        let at = s.tx.len();
        frame.encode(&mut s.tx);
        if corrupt {
            let i = self.rng.random_range(at..s.tx.len() - 1);
            s.tx[i] ^= 1 << self.rng.random_range(0..8);
        }
        true
    }

    /// Write what the pty takes of the transmit buffer now (never waiting for a host that
    /// does not read: the rest stays queued).
    fn flush(&mut self, s: &mut Session) -> Result<()> {
        let Some(master) = self.master.as_mut() else {
            return Ok(());
        };
        while !s.tx.is_empty() {
            master
                .set_timeout(Duration::from_micros(200))
                .map_err(|e| anyhow!("pty: {e}"))?;
            match master.write(&s.tx) {
                Ok(0) => break,
                Ok(n) => drop(s.tx.drain(..n)),
                Err(e)
                    if matches!(
                        e.kind(),
                        ErrorKind::TimedOut | ErrorKind::WouldBlock | ErrorKind::Interrupted
                    ) =>
                {
                    break
                }
                Err(e) => return Err(anyhow!("writing to the pseudo-terminal: {e}")),
            }
        }
        Ok(())
    }

    /// The ring's samples that fit the transmit buffer, through the drop and corrupt faults
    /// (a dropped one is a gap the host asks to have sent again).
    fn send_loop(&mut self, s: &mut Session) {
        if s.stalled {
            return;
        }
        let mut frames = Vec::new();
        let room = (TX_CAPACITY - TX_ANSWER_ROOM).saturating_sub(s.tx.len());
        self.device.transmit(room, &mut frames);
        let f = self.cfg.faults.clone();
        for frame in frames {
            if f.drop > 0.0 && self.rng.random::<f64>() < f.drop {
                Monitor::add(&self.monitor.samples_dropped);
                continue;
            }
            let corrupt = f.corrupt > 0.0 && self.rng.random::<f64>() < f.corrupt;
            if self.queue(s, &frame, corrupt) {
                Monitor::add(&self.monitor.samples_sent);
                if corrupt {
                    Monitor::add(&self.monitor.samples_corrupted);
                }
            }
        }
    }

    fn answer(&mut self, s: &mut Session, answer: Option<Frame>) -> Result<()> {
        if let Some(f) = answer {
            if let Frame::Error { code, detail, .. } = f {
                self.log(format!(
                    "sent ERROR {code:#04x} ({}), detail {detail}",
                    error_code::describe(code)
                ));
            }
            let lose = match f {
                Frame::Ack { of } => {
                    self.cfg.faults.lose_first_ack.contains(&of) && !s.acks_lost.contains(&of)
                }
                _ => false,
            };
            if let (true, Frame::Ack { of }) = (lose, f) {
                s.acks_lost.push(of);
                self.log(format!(
                    "lost-ACK fault: the ACK of {of:#04x} goes out corrupted"
                ));
            }
            self.write(s, &f, lose)?;
        }
        Ok(())
    }

    fn on_frame(&mut self, s: &mut Session, now: Instant, frame: Frame) -> Result<()> {
        if s.stalled {
            if !matches!(frame, Frame::Hello { .. }) {
                return Ok(());
            }
            s.stalled = false;
            self.log("HELLO while stalled: the device resets");
        }
        let now_us = s.us(now);
        if let Frame::SetVoltage { seq, .. } = frame {
            Monitor::add(&self.monitor.commands);
            let slot = &mut s.sent_at[seq as usize % RTT_SLOTS];
            if let (tag, Some(at)) = *slot {
                if tag == seq {
                    s.rtt.record(now.saturating_duration_since(at));
                    slot.1 = None;
                }
            }
        }
        let answer = self.device.on_frame(now_us, &frame);
        self.send_before(s)?;
        match (frame, answer) {
            (Frame::TestHold { v_uv, ms }, Some(Frame::Ack { .. })) => {
                // The ACK and the first report first: the hold's time counts from the frame,
                // not from the plant's build (the actuator at rest draws no current yet).
                self.answer(s, answer)?;
                s.hold_plant = None;
                s.charge = None;
                s.current_a = Some(0.0);
                self.serve_hold(s, now)?;
                s.hold_plant = (self.factory)(1000.0).ok();
                s.hold_next = now;
                self.log(format!("TEST_HOLD {v_uv} µV for {ms} ms"));
                return Ok(());
            }
            (Frame::CalSet(_), Some(Frame::Ack { .. })) => {
                s.plant = None;
                self.log("CAL_SET: a new calibration record stored; the session ends");
            }
            (Frame::Hello { version }, _) => {
                Monitor::add(&self.monitor.sessions);
                s.start_at = None;
                s.acks_lost.clear();
                self.log(format!("host connected (HELLO, protocol v{version})"));
            }
            (Frame::Configure { period_us }, Some(Frame::Ack { .. })) => {
                let rate = 1e6 / period_us as f64;
                let plant = (self.factory)(rate).context("building the emulated plant")?;
                if (plant.sample_rate_hz() - rate).abs() > 1e-9 * rate {
                    bail!(
                        "the plant factory built a plant at {} Hz for {rate} Hz",
                        plant.sample_rate_hz()
                    );
                }
                self.log(format!(
                    "configured: {rate} Hz; plant: {}",
                    plant.describe()
                ));
                s.plant = Some(plant);
            }
            (Frame::Start | Frame::LoopStart, Some(Frame::Ack { of })) => {
                s.target_mm = self.target_mm();
                s.charge = None;
                s.current_a = None;
                s.start_at = Some(now);
                s.hung_up = false;
                s.next_tick = now;
                s.tick_n = 0;
                s.sent_at.iter_mut().for_each(|slot| slot.1 = None);
                self.log(if of == kind::LOOP_START {
                    "looping: the controller runs on the device"
                } else {
                    "streaming"
                });
            }
            (Frame::Stop, _) => {
                s.start_at = None;
                self.log("stopped by the host (0 V)");
            }
            _ => {}
        }
        self.answer(s, answer)
    }

    fn tick(&mut self, s: &mut Session, now: Instant) -> Result<()> {
        let deadline = s.next_tick;
        s.tick_n += 1;
        let period = Duration::from_micros(self.device.period_us() as u64);
        let start = s.start_at.unwrap_or(deadline);
        s.next_tick = start + period * s.tick_n.min(u32::MAX as u64) as u32;
        let late = now.saturating_duration_since(deadline);
        s.lateness.record(late);
        let t_us = s.us(deadline);
        if let Some(stop) = self.device.service(t_us) {
            return self.answer(s, Some(stop));
        }
        let Some(plant) = s.plant.as_mut() else {
            bail!("streaming without a plant");
        };
        if self.device.next_seq() > 0 {
            plant.apply(self.output_v(self.device.dac_uv()))?;
        }
        let (y, overrange) = match plant.next_sample() {
            Ok(sample) => {
                let (q, dt) = (plant.actuator_charge_c(), 1.0 / plant.sample_rate_hz());
                s.current_a = match (s.charge, q) {
                    (Some(q0), Some(q1)) => Some((q1 - q0) / dt),
                    _ => None,
                };
                s.charge = q;
                self.counts(sample.y_mm + s.target_mm)
            }
            Err(e) => {
                self.log(format!("the plant failed: {e:#}"));
                let fault = self.device.fault(error_code::SENSOR_FAULT, 0);
                return self.answer(s, Some(fault));
            }
        };
        if let Some((after, by)) = self.cfg.faults.seq_jump.filter(|_| !self.device.looping()) {
            if s.tick_n == after + 1 {
                self.log(format!("sequence-jump fault: the counter jumps by {by}"));
                self.device
                    .seek_seq(self.device.next_seq().wrapping_add(by));
            }
        }
        if self.device.looping() {
            // The loop's sample goes into the ring; the ring's cursor sends it; a loop that
            // ends here says why after its last samples.
            let seq = self.device.next_seq();
            let end = self.device.tick(t_us, y, overrange);
            self.send_loop(s);
            self.send_stream_sense(s, seq)?;
            return self.answer(s, end);
        }
        let Some(frame) = self.device.tick(t_us, y, overrange) else {
            return Ok(());
        };
        let Frame::Sample(mut sf) = frame else {
            return self.answer(s, Some(frame));
        };
        let frame = match self.cfg.faults.time_jump {
            Some((after, by)) if s.tick_n > after => {
                sf.t_us = (sf.t_us as i64).saturating_add(by).max(0) as u64;
                Frame::Sample(sf)
            }
            _ => frame,
        };
        if sf.status & status::STALE != 0 {
            Monitor::add(&self.monitor.stale_samples);
        }
        if late > MISSED_TICK {
            Monitor::add(&self.monitor.ticks_missed);
            return Ok(());
        }
        let f = self.cfg.faults.clone();
        if f.drop > 0.0 && self.rng.random::<f64>() < f.drop {
            Monitor::add(&self.monitor.samples_dropped);
            return Ok(());
        }
        let corrupt = f.corrupt > 0.0 && self.rng.random::<f64>() < f.corrupt;
        if self.write(s, &frame, corrupt)? {
            Monitor::add(&self.monitor.samples_sent);
            if corrupt {
                Monitor::add(&self.monitor.samples_corrupted);
            }
            s.sent_at[sf.seq as usize % RTT_SLOTS] = (sf.seq, Some(Instant::now()));
        }
        self.send_stream_sense(s, sf.seq)
    }

    /// The voltage the stage really drives for the command `v_uv`, V: on a CAL device through
    /// its true DAC under the record in effect.
    fn output_v(&self, v_uv: i32) -> f64 {
        match (&self.analog, self.device.cal_info()) {
            (Some(a), Some(info)) => a.output_v(&info.record, v_uv),
            _ => f64::from(v_uv) * 1e-6,
        }
    }

    /// What the output-sense channel reads now, at the command `v_uv`.
    fn read_output(&mut self, v_uv: i32, current_a: Option<f64>) -> OutputReading {
        let volts = self.output_v(v_uv);
        let info = self.device.cal_info();
        match (&mut self.analog, info) {
            (Some(a), Some(info)) => a.read(&info.record, volts, current_a),
            _ => OutputReading {
                v_sense_uv: super::protocol::cal::NOT_MEASURED,
                i_sense_ua: super::protocol::cal::NOT_MEASURED,
                flags: 0,
            },
        }
    }

    /// The SENSE that SENSE_EVERY asks for after sample `seq`, if due.
    fn send_stream_sense(&mut self, s: &mut Session, seq: u32) -> Result<()> {
        if !self.device.sense_due(seq) || s.stalled {
            return Ok(());
        }
        let r = self.read_output(self.device.dac_uv(), s.current_a);
        if let Some(f) = self.device.stream_sense(seq, r) {
            self.write(s, &f, false)?;
        }
        Ok(())
    }

    /// Frames the device queued before its answer (a hold's HOLD_END).
    fn send_before(&mut self, s: &mut Session) -> Result<()> {
        let mut before = std::mem::take(&mut s.before);
        self.device.take_before(&mut before);
        for f in before.drain(..) {
            if let Frame::HoldEnd(h) = f {
                self.log(format!(
                    "hold ended ({}) after {} µs: 0 V",
                    super::protocol::cal::hold_end::name(h.reason),
                    h.elapsed_us
                ));
            }
            self.write(s, &f, false)?;
        }
        s.before = before;
        Ok(())
    }

    /// A hold: the device's hold clock (its reports, its time limit, its silence timer), then
    /// the actuator behind it stepped at 1 kHz at the voltage driven.
    fn serve_hold(&mut self, s: &mut Session, now: Instant) -> Result<()> {
        if !self.device.holding() {
            s.hold_plant = None;
            return Ok(());
        }
        let mut out = Vec::new();
        let now_us = s.us(now);
        let current = s.current_a;
        // The reading is taken inside the device's call, at the voltage it drives then.
        {
            let analog = self.analog.as_mut();
            let info = self.device.cal_info();
            let (analog, info) = match (analog, info) {
                (Some(a), Some(i)) => (a, i),
                _ => return Ok(()),
            };
            let truth = analog.truth;
            self.device.service_hold(
                now_us,
                |v_uv| {
                    let code = info.record.code(v_uv).clamp(0, 4095) as f64;
                    let volts = (code - f64::from(truth.dac_zero_code))
                        * f64::from(truth.dac_span_uv)
                        / 4096.0
                        * 1e-6;
                    analog.read(&info.record, volts, current)
                },
                &mut out,
            );
        }
        for f in out {
            if let Frame::HoldEnd(h) = f {
                self.log(format!(
                    "hold ended ({}) after {} µs: 0 V",
                    super::protocol::cal::hold_end::name(h.reason),
                    h.elapsed_us
                ));
            }
            self.write(s, &f, false)?;
        }
        // The actuator behind the hold, after the device's clock (its reports on time).
        let volts = self.output_v(self.device.dac_uv());
        if let Some(p) = s.hold_plant.as_mut() {
            while s.hold_next <= now {
                s.hold_next += Duration::from_millis(1);
                if p.apply(volts).is_err() || p.next_sample().is_err() {
                    s.hold_plant = None;
                    s.current_a = None;
                    break;
                }
                let q = p.actuator_charge_c();
                // The first step has no charge before it: the current so far stands.
                s.current_a = match (s.charge, q) {
                    (Some(q0), Some(q1)) => Some((q1 - q0) * 1000.0),
                    _ => s.current_a,
                };
                s.charge = q;
            }
        }
        Ok(())
    }

    /// The target's displacement from `CalConfig::target_file`, mm (0 without one, or when it
    /// does not hold a number).
    fn target_mm(&self) -> f64 {
        let Some(path) = self.cfg.cal.as_ref().and_then(|c| c.target_file.as_ref()) else {
            return 0.0;
        };
        ppybench_core::config::read_text(path)
            .ok()
            .and_then(|t| t.trim().parse::<f64>().ok())
            .filter(|x| x.is_finite())
            .unwrap_or(0.0)
    }

    /// The ADC: a displacement in counts, clipped at the sensor's range (OVERRANGE).
    fn counts(&self, y_mm: f64) -> (i32, bool) {
        let (y_mm, clipped) = match self.cfg.faults.sensor_range_mm {
            Some(r) if y_mm.abs() > r => (r.copysign(y_mm), true),
            _ => (y_mm, false),
        };
        let counts = match (&self.analog, self.device.cal_info()) {
            // The raw reading less the record's zero: a wrong zero or scale shows.
            (Some(a), Some(info)) => a.sensor_raw(y_mm) - f64::from(info.record.y_zero),
            _ => y_mm * 1e9 / self.cfg.identity.y_pm_per_count as f64,
        };
        if counts.is_finite() && counts.abs() < i32::MAX as f64 {
            (counts.round() as i32, clipped)
        } else if counts.is_nan() {
            (0, true)
        } else {
            (if counts > 0.0 { i32::MAX } else { i32::MIN }, true)
        }
    }

    /// Speak protocol v1 (and LOOP, when configured) until `stop` is raised or the hang-up
    /// fault fires.
    pub fn run(&mut self, stop: &AtomicBool) -> Result<RunReport> {
        if self.master.is_none() {
            bail!("the emulator is unplugged: replug() first");
        }
        let now = Instant::now();
        let mut s = Session {
            epoch: now,
            decoder: Decoder::new(),
            rx: Vec::with_capacity(16),
            plant: None,
            start_at: None,
            next_tick: now,
            tick_n: 0,
            stalled: false,
            unplugged_until: None,
            hung_up: false,
            resync: true,
            wire: Vec::with_capacity(64),
            tx: Vec::with_capacity(TX_CAPACITY),
            sent_at: vec![(0, None); RTT_SLOTS],
            acks_lost: Vec::new(),
            rtt: LatencyHistogram::new(),
            lateness: LatencyHistogram::new(),
            hold_plant: None,
            hold_next: now,
            charge: None,
            current_a: None,
            target_mm: 0.0,
            before: Vec::new(),
        };
        let mut buf = [0u8; 1024];
        let exit = loop {
            if stop.load(Ordering::Relaxed) {
                break Exit::Stopped;
            }
            self.plug_back(&mut s)?;
            if let Some(exit) = self.timed_faults(&mut s) {
                break exit;
            }
            self.turn(&mut s)?;
            self.read_host(&mut s, &mut buf)?;
        };
        if exit == Exit::Stopped && (self.device.streaming() || self.device.looping()) {
            self.device.on_frame(0, &Frame::Stop);
        }
        self.publish();
        Ok(RunReport {
            exit,
            counters: self.monitor.snapshot(),
            answer_rtt: s.rtt.stats(),
            tick_lateness: s.lateness.stats(),
        })
    }

    /// The hang-up and stall faults, counted from START (or LOOP_START).
    fn timed_faults(&mut self, s: &mut Session) -> Option<Exit> {
        let start = s.start_at?;
        let running = Instant::now().saturating_duration_since(start);
        if !s.hung_up && self.cfg.faults.hangup_after.is_some_and(|d| running >= d) {
            if self.cfg.faults.hangup_keeps_state {
                self.log("hang-up fault: closing the terminal; the device runs on");
                self.master = None;
                self.slave = None;
                // What the endpoint held goes with the cable; the host asks for the samples
                // again from what it has (LOOP_ACK with resend).
                s.tx.clear();
                s.unplugged_until = Some(Instant::now() + REPLUG_AFTER);
                s.hung_up = true;
                return None;
            }
            self.log("hang-up fault: closing the terminal");
            self.master = None;
            self.slave = None;
            self.device = self.cfg.device();
            return Some(Exit::HungUp);
        }
        if !s.stalled && self.cfg.faults.stall_after.is_some_and(|d| running >= d) {
            self.log("stall fault: the device goes silent");
            s.stalled = true;
        }
        None
    }

    /// After a hang-up that keeps the state: a new terminal once its time has come, the device
    /// and the session as they are.
    fn plug_back(&mut self, s: &mut Session) -> Result<()> {
        if s.unplugged_until.is_none_or(|at| Instant::now() < at) {
            return Ok(());
        }
        s.unplugged_until = None;
        let (master, slave, path) = open_pty()?;
        self.master = Some(master);
        self.slave = Some(slave);
        self.slave_path = path;
        s.resync = true;
        s.decoder = Decoder::new();
        self.log(format!("plugged back in at {}", self.slave_path));
        match self.on_replug.as_mut() {
            Some(f) => f(&self.slave_path),
            None => Ok(()),
        }
    }

    /// The ticks due, the watchdog (or link loss), the ring's cursor and the transmit buffer.
    fn turn(&mut self, s: &mut Session) -> Result<()> {
        let now = Instant::now();
        let running = |d: &Device| d.streaming() || d.looping();
        // A loop runs on through a stall (the device only goes silent); a stream does not.
        let due = |d: &Device, stalled: bool| (running(d) && !stalled) || d.looping();
        while due(&self.device, s.stalled) && now >= s.next_tick {
            self.tick(s, now)?;
        }
        let tripped = self.device.watchdog_tripped();
        let stop_frame = self.device.service(s.us(now));
        if !tripped && self.device.watchdog_tripped() {
            Monitor::add(&self.monitor.watchdog_trips);
            self.log("watchdog: no command for 100 ms, output at 0 V");
        }
        if self.cfg.loop_ring.is_some() {
            // Samples waiting for room (a host that did not read, a resend asked for).
            self.send_loop(s);
        }
        if !s.stalled {
            self.serve_hold(s, now)?;
        }
        if !s.stalled {
            self.answer(s, stop_frame)?;
        }
        self.flush(s)?;
        self.publish();
        Ok(())
    }

    /// Wait for the host's bytes until the next tick (at most [`MAX_WAIT`]; 1 ms while bytes
    /// wait to be written) and act on every frame they complete.
    fn read_host(&mut self, s: &mut Session, buf: &mut [u8]) -> Result<()> {
        let running = self.device.streaming() || self.device.looping();
        let mut wait = if running && !s.stalled {
            s.next_tick.saturating_duration_since(Instant::now())
        } else {
            MAX_WAIT
        };
        if !s.tx.is_empty() || self.device.holding() {
            // A hold's clock runs at 1 ms (§15.6: its reports at most 1 ms late).
            wait = wait.min(Duration::from_millis(1));
        }
        let Some(master) = self.master.as_mut() else {
            // Unplugged (a hang-up that keeps the state): the device ticks on meanwhile.
            std::thread::sleep(wait.min(MAX_WAIT));
            return Ok(());
        };
        master
            .set_timeout(wait.min(MAX_WAIT))
            .map_err(|e| anyhow!("pty: {e}"))?;
        match master.read(buf) {
            Ok(n) if n > 0 => {
                let at = Instant::now();
                let mut rx = std::mem::take(&mut s.rx);
                s.decoder.push(&buf[..n], |r| rx.push(r));
                for r in rx.drain(..) {
                    match r {
                        Ok(frame) => self.on_frame(s, at, frame)?,
                        Err(FrameError::UnknownType { kind, len })
                        | Err(FrameError::BadLength { kind, len }) => {
                            if !s.stalled {
                                let answer = self.device.on_malformed(kind, len);
                                self.send_before(s)?;
                                self.answer(s, answer)?;
                            }
                        }
                        Err(_) => {
                            Monitor::add(&self.monitor.bad_frames_received);
                            self.device.on_bad_frame();
                        }
                    }
                }
                s.rx = rx;
                Ok(())
            }
            Ok(_) => Ok(()),
            Err(e)
                if matches!(
                    e.kind(),
                    ErrorKind::TimedOut | ErrorKind::Interrupted | ErrorKind::WouldBlock
                ) =>
            {
                Ok(())
            }
            Err(e) => Err(anyhow!("reading the pseudo-terminal: {e}")),
        }
    }
}
