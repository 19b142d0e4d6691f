//! `SerialPlant`: the host side of protocol v1 over a serial port, behind the `Plant` trait.
//!
//! A reader thread decodes frames and hands them over a channel; the runner's thread answers
//! each sample with a SET_VOLTAGE. Lost samples come out as `flags::MISSING` samples, in
//! order, never interpolated. No sample for `stall_timeout`, or a hang-up, is a `PlantStop`.

use std::io::{ErrorKind, Read, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use serialport::{ClearBuffer, SerialPort};

use super::protocol::{
    error_code, kind, status, Decoder, Frame, Identity, SampleFrame, MAX_RATE_HZ, PROTOCOL_VERSION,
};
use super::{LatencyHistogram, LatencyStats};
use crate::plant::PlantConfig;
use crate::plant::{flags, LinkCounters, Plant, PlantStop, Sample};

/// How the host talks to the DAQ.
#[derive(Debug, Clone, PartialEq)]
pub struct SerialConfig {
    /// Samples per second; 1e6 / rate must be a whole number of µs.
    pub sample_rate_hz: f64,
    /// How long to wait for the device to answer HELLO, CONFIGURE, HEARTBEAT, START, STOP.
    pub handshake_timeout: Duration,
    /// No sample for this long is a stall.
    pub stall_timeout: Duration,
}

impl SerialConfig {
    pub fn new(sample_rate_hz: f64) -> SerialConfig {
        SerialConfig {
            sample_rate_hz,
            // Boards that reset when the port opens (DTR) need about 1.6 s to boot.
            handshake_timeout: Duration::from_secs(2),
            stall_timeout: Duration::from_millis(100),
        }
    }

    pub fn from_plant_config(plant: &PlantConfig) -> SerialConfig {
        SerialConfig {
            stall_timeout: Duration::from_secs_f64(plant.stall_timeout_s),
            ..SerialConfig::new(plant.sample_rate_hz)
        }
    }

    /// The sample period in whole µs, or why the rate cannot be asked of a v1 device.
    pub fn period_us(&self) -> Result<u32> {
        let rate = self.sample_rate_hz;
        if !(rate.is_finite() && rate > 0.0 && rate <= MAX_RATE_HZ as f64) {
            bail!("plant.sample_rate_hz = {rate}: protocol v1 streams at up to {MAX_RATE_HZ} Hz");
        }
        let period = 1e6 / rate;
        let whole = period.round();
        if (period - whole).abs() > 1e-6 * period || whole < 1.0 || whole > u32::MAX as f64 {
            bail!(
                "plant.sample_rate_hz = {rate}: the period {period:.3} µs is not a whole number \
                 of µs (try 1000, 500, 250, 200, 100 Hz)"
            );
        }
        Ok(whole as u32)
    }
}

/// What the device last reported with a sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeviceReport {
    pub seq: u32,
    /// Voltage the device held over the interval that ended at this sample, V.
    pub v_applied: f64,
    /// Bits from `protocol::status`.
    pub status: u16,
}

enum Event {
    Frame(Frame, Instant),
    Bad,
    HangUp(String),
}

/// The sample the next `apply` answers.
#[derive(Debug, Clone, Copy)]
struct Current {
    seq: u32,
    arrived: Option<Instant>,
}

pub struct SerialPlant {
    port_name: String,
    port: Box<dyn SerialPort>,
    events: Receiver<Event>,
    reader: Option<JoinHandle<()>>,
    stop_reader: Arc<AtomicBool>,
    id: Identity,
    cfg: SerialConfig,
    period_us: u32,
    rtt: Duration,
    started: bool,
    shut: bool,
    stopped: Option<PlantStop>,
    /// Next sequence number to deliver.
    expected: u32,
    /// A sample that arrived after a gap, delivered once the gap is filled with MISSING ones.
    pending: Option<(SampleFrame, Instant)>,
    /// Of the missing samples still to deliver, how many to flag CORRUPT.
    corrupt_budget: u64,
    /// Frames rejected since the last good sample.
    bad_since_sample: u64,
    /// Sequence and device time of the last delivered sample (times for MISSING ones).
    base: (u32, u64),
    last_arrival: Instant,
    current: Option<Current>,
    counters: LinkCounters,
    report: Option<DeviceReport>,
    latency: LatencyHistogram,
    wire: Vec<u8>,
    nonce: u32,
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

fn read_loop(mut port: Box<dyn SerialPort>, tx: Sender<Event>, stop: Arc<AtomicBool>) {
    let mut buf = [0u8; 1024];
    let mut decoder = Decoder::new();
    let mut eof_reads = 0u32;
    while !stop.load(Ordering::Relaxed) {
        match port.read(&mut buf) {
            // A port that polls readable and reads nothing has hung up.
            Ok(0) => {
                eof_reads += 1;
                if eof_reads >= 3 {
                    let _ = tx.send(Event::HangUp("end of file".into()));
                    return;
                }
            }
            Ok(n) => {
                eof_reads = 0;
                let now = Instant::now();
                let mut gone = false;
                decoder.push(&buf[..n], |r| {
                    let ev = match r {
                        Ok(f) => Event::Frame(f, now),
                        Err(_) => Event::Bad,
                    };
                    gone |= tx.send(ev).is_err();
                });
                if gone {
                    return;
                }
            }
            Err(e) => match e.kind() {
                ErrorKind::TimedOut | ErrorKind::Interrupted | ErrorKind::WouldBlock => {}
                _ => {
                    let _ = tx.send(Event::HangUp(e.to_string()));
                    return;
                }
            },
        }
    }
}

impl SerialPlant {
    /// The port, baud rate and sample rate of the `[plant]` section (`port`, `baud`,
    /// `sample_rate_hz`, `stall_timeout_s`).
    pub fn from_config(p: &PlantConfig) -> Result<SerialPlant> {
        if p.port.trim().is_empty() {
            bail!("plant.port is empty: give the DAQ's port (--port PATH; `ppybench ports` lists them)");
        }
        SerialPlant::open(&p.port, p.baud, &SerialConfig::from_plant_config(p))
    }

    /// Open `port` exclusively, clear its buffers, shake hands and configure the device.
    /// Streaming starts at the first `next_sample`.
    pub fn open(port: &str, baud: u32, cfg: &SerialConfig) -> Result<SerialPlant> {
        let period_us = cfg.period_us()?;
        let handle = serialport::new(port, baud)
            .timeout(Duration::from_millis(50))
            .open()
            .map_err(|e| open_error(port, e))?;
        handle
            .clear(ClearBuffer::All)
            .map_err(|e| anyhow!("serial port {port}: cannot clear buffers: {e}"))?;
        let mut reader_port = handle
            .try_clone()
            .map_err(|e| anyhow!("serial port {port}: cannot clone the handle: {e}"))?;
        // Short read timeouts keep the reader responsive to shutdown.
        reader_port
            .set_timeout(Duration::from_millis(20))
            .map_err(|e| anyhow!("serial port {port}: {e}"))?;
        let (tx, events) = mpsc::channel();
        let stop_reader = Arc::new(AtomicBool::new(false));
        let stop = stop_reader.clone();
        let reader = std::thread::Builder::new()
            .name("serial-reader".into())
            .spawn(move || read_loop(reader_port, tx, stop))
            .context("cannot start the serial reader thread")?;
        let mut plant = SerialPlant {
            port_name: port.to_string(),
            port: handle,
            events,
            reader: Some(reader),
            stop_reader,
            id: Identity {
                version: 0,
                firmware: [0; 3],
                serial: [0; 16],
                max_rate_hz: 0,
                v_min_uv: 0,
                v_max_uv: 0,
                y_pm_per_count: 0,
            },
            cfg: cfg.clone(),
            period_us,
            rtt: Duration::ZERO,
            started: false,
            shut: false,
            stopped: None,
            expected: 0,
            pending: None,
            corrupt_budget: 0,
            bad_since_sample: 0,
            base: (0, 0),
            last_arrival: Instant::now(),
            current: None,
            counters: LinkCounters::default(),
            report: None,
            latency: LatencyHistogram::new(),
            wire: Vec::with_capacity(64),
            nonce: 0x5050_0000,
        };
        if let Err(e) = plant.handshake() {
            plant.close_reader();
            plant.shut = true;
            return Err(e);
        }
        Ok(plant)
    }

    fn handshake(&mut self) -> Result<()> {
        let port = self.port_name.clone();
        let timeout = self.cfg.handshake_timeout;
        let deadline = Instant::now() + timeout;
        let id = loop {
            // A leading delimiter ends whatever partial frame the device may hold.
            self.write_raw(&[0])?;
            self.send(Frame::Hello {
                version: PROTOCOL_VERSION,
            })?;
            let retry = (Instant::now() + Duration::from_millis(200)).min(deadline);
            if let Some(id) = self.wait_for(retry, |f| match f {
                Frame::Id(id) => Some(*id),
                _ => None,
            })? {
                break id;
            }
            if Instant::now() >= deadline {
                bail!(
                    "no answer from a ppybench DAQ on {port} within {} ms: is the device \
                     connected, powered and running protocol-v1 firmware?",
                    timeout.as_millis()
                );
            }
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
        if self.period_us < id.min_period_us() {
            bail!(
                "plant.sample_rate_hz = {} exceeds what the device on {port} can stream ({} Hz)",
                self.cfg.sample_rate_hz,
                id.max_rate_hz
            );
        }
        self.id = id;
        let period_us = self.period_us;
        self.send(Frame::Configure { period_us })?;
        self.expect_ack(kind::CONFIGURE, "CONFIGURE")?;
        self.nonce = self.nonce.wrapping_add(1);
        let nonce = self.nonce;
        let sent = Instant::now();
        self.send(Frame::Heartbeat { nonce })?;
        let until = sent + self.cfg.handshake_timeout;
        if self
            .wait_for(until, |f| {
                matches!(f, Frame::HeartbeatEcho { nonce: n } if *n == nonce).then_some(())
            })?
            .is_none()
        {
            bail!("the device on {port} did not echo HEARTBEAT");
        }
        self.rtt = sent.elapsed();
        Ok(())
    }

    /// Wait for ACK of `what`, or turn the device's ERROR into a clear message.
    fn expect_ack(&mut self, of: u8, what: &str) -> Result<()> {
        let until = Instant::now() + self.cfg.handshake_timeout;
        let answer = self.wait_for(until, |f| match *f {
            Frame::Ack { of: o } if o == of => Some(Ok(())),
            Frame::Error {
                code,
                about,
                detail,
            } if about == of || error_code::is_fatal(code) => Some(Err((code, detail))),
            _ => None,
        })?;
        match answer {
            Some(Ok(())) => Ok(()),
            Some(Err((code, detail))) => bail!(
                "the device on {} refused {what}: {} (code {code:#04x}, detail {detail})",
                self.port_name,
                error_code::describe(code)
            ),
            None => bail!(
                "the device on {} did not acknowledge {what} within {} ms",
                self.port_name,
                self.cfg.handshake_timeout.as_millis()
            ),
        }
    }

    /// Take events until `want` accepts a frame or `until` passes; other frames are dropped
    /// (samples of an old session, stray answers).
    fn wait_for<T>(
        &mut self,
        until: Instant,
        mut want: impl FnMut(&Frame) -> Option<T>,
    ) -> Result<Option<T>> {
        loop {
            let left = until.saturating_duration_since(Instant::now());
            match self.events.recv_timeout(left) {
                Ok(Event::Frame(f, _)) => {
                    if let Some(t) = want(&f) {
                        return Ok(Some(t));
                    }
                }
                Ok(Event::Bad) => self.counters.crc_errors += 1,
                Ok(Event::HangUp(why)) => {
                    return Err(self.stop(PlantStop::HangUp(format!("{}: {why}", self.port_name))))
                }
                Err(RecvTimeoutError::Timeout) => return Ok(None),
                Err(RecvTimeoutError::Disconnected) => {
                    return Err(self.stop(PlantStop::HangUp(format!(
                        "{}: reader stopped",
                        self.port_name
                    ))))
                }
            }
        }
    }

    fn stop(&mut self, why: PlantStop) -> anyhow::Error {
        self.stopped = Some(why.clone());
        anyhow::Error::new(why)
    }

    fn write_raw(&mut self, bytes: &[u8]) -> Result<()> {
        match self.port.write_all(bytes) {
            Ok(()) => Ok(()),
            Err(e) if e.kind() == ErrorKind::TimedOut => Err(self.stop(PlantStop::Stall(format!(
                "{}: the device is not reading (write timed out)",
                self.port_name
            )))),
            Err(e) => Err(self.stop(PlantStop::HangUp(format!(
                "{}: write failed: {e}",
                self.port_name
            )))),
        }
    }

    fn send(&mut self, frame: Frame) -> Result<()> {
        let mut wire = std::mem::take(&mut self.wire);
        wire.clear();
        frame.encode(&mut wire);
        let r = self.write_raw(&wire);
        self.wire = wire;
        r
    }

    fn start(&mut self) -> Result<()> {
        self.send(Frame::Start)?;
        self.expect_ack(kind::START, "START")?;
        self.started = true;
        self.last_arrival = Instant::now();
        Ok(())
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
        self.report
    }

    /// Host processing per sample: from the reader decoding a sample to its answer written.
    pub fn answer_latency(&self) -> LatencyStats {
        self.latency.stats()
    }

    fn missing(&mut self) -> Sample {
        let seq = self.expected;
        self.expected = self.expected.wrapping_add(1);
        self.counters.missing_samples += 1;
        let mut f = flags::MISSING;
        if self.corrupt_budget > 0 {
            self.corrupt_budget -= 1;
            f |= flags::CORRUPT;
        }
        self.current = Some(Current { seq, arrived: None });
        let (base_seq, base_t) = self.base;
        let t_us = base_t + seq.wrapping_sub(base_seq) as u64 * self.period_us as u64;
        Sample {
            t_s: t_us as f64 * 1e-6,
            y_mm: f64::NAN,
            flags: f,
        }
    }

    fn deliver(&mut self, s: SampleFrame, arrived: Instant) -> Sample {
        self.expected = s.seq.wrapping_add(1);
        self.base = (s.seq, s.t_us);
        self.current = Some(Current {
            seq: s.seq,
            arrived: Some(arrived),
        });
        let mut f = 0;
        if s.status & (status::STALE | status::WATCHDOG) != 0 {
            f |= flags::LATE;
            self.counters.late_answers += 1;
        }
        if s.status & status::CLAMPED != 0 {
            f |= flags::INPUT_CLAMPED;
        }
        self.report = Some(DeviceReport {
            seq: s.seq,
            v_applied: s.v_uv as f64 * 1e-6,
            status: s.status,
        });
        Sample {
            t_s: s.t_us as f64 * 1e-6,
            y_mm: s.y as f64 * self.id.y_pm_per_count as f64 * 1e-9,
            flags: f,
        }
    }

    /// A sample frame off the wire: deliver it, or open a gap of MISSING samples before it.
    fn arrive(&mut self, s: SampleFrame, arrived: Instant) -> Option<Sample> {
        let ahead = s.seq.wrapping_sub(self.expected) as i32;
        let bad = std::mem::take(&mut self.bad_since_sample);
        if ahead < 0 {
            // Older than what was delivered: a duplicate; never deliver time backwards.
            self.counters.sequence_gaps += 1;
            return None;
        }
        if ahead == 0 {
            return Some(self.deliver(s, arrived));
        }
        self.counters.sequence_gaps += 1;
        self.corrupt_budget = bad.min(ahead as u64);
        self.pending = Some((s, arrived));
        Some(self.missing())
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
        )
    }

    fn next_sample(&mut self) -> Result<Sample> {
        if let Some(why) = &self.stopped {
            return Err(anyhow::Error::new(why.clone()));
        }
        if self.shut {
            bail!("{}: the plant has been shut down", self.port_name);
        }
        if !self.started {
            self.start()?;
        }
        if let Some((s, arrived)) = self.pending {
            if s.seq == self.expected {
                self.pending = None;
                return Ok(self.deliver(s, arrived));
            }
            return Ok(self.missing());
        }
        loop {
            let deadline = self.last_arrival + self.cfg.stall_timeout;
            let left = deadline.saturating_duration_since(Instant::now());
            match self.events.recv_timeout(left) {
                Ok(Event::Frame(Frame::Sample(s), arrived)) => {
                    self.last_arrival = arrived;
                    if let Some(sample) = self.arrive(s, arrived) {
                        return Ok(sample);
                    }
                }
                Ok(Event::Frame(
                    Frame::Error {
                        code,
                        about,
                        detail,
                    },
                    _,
                )) => {
                    if error_code::is_fatal(code) {
                        return Err(self.stop(PlantStop::DeviceError(format!(
                            "{}: {} (code {code:#04x}, detail {detail})",
                            self.port_name,
                            error_code::describe(code)
                        ))));
                    }
                    // Non-fatal: the device refused one frame (e.g. a SET it could not use).
                    let _ = about;
                }
                Ok(Event::Frame(_, _)) => {}
                Ok(Event::Bad) => {
                    self.counters.crc_errors += 1;
                    self.bad_since_sample += 1;
                }
                Ok(Event::HangUp(why)) => {
                    return Err(self.stop(PlantStop::HangUp(format!("{}: {why}", self.port_name))))
                }
                Err(RecvTimeoutError::Timeout) => {
                    let ms = self.last_arrival.elapsed().as_millis();
                    let last = match self.current {
                        Some(c) => format!("after sample {}", c.seq),
                        None => "before the first sample".into(),
                    };
                    return Err(self.stop(PlantStop::Stall(format!(
                        "{}: no sample for {ms} ms ({last})",
                        self.port_name
                    ))));
                }
                Err(RecvTimeoutError::Disconnected) => {
                    return Err(self.stop(PlantStop::HangUp(format!(
                        "{}: reader stopped",
                        self.port_name
                    ))))
                }
            }
        }
    }

    fn apply(&mut self, volts: f64) -> Result<f64> {
        if let Some(why) = &self.stopped {
            return Err(anyhow::Error::new(why.clone()));
        }
        if !volts.is_finite() {
            bail!(
                "{}: refusing to command a non-finite voltage ({volts})",
                self.port_name
            );
        }
        let Some(cur) = self.current else {
            bail!("{}: apply() before the first next_sample()", self.port_name);
        };
        let uv = (volts * 1e6)
            .round()
            .clamp(self.id.v_min_uv as f64, self.id.v_max_uv as f64) as i32;
        self.send(Frame::SetVoltage {
            seq: cur.seq,
            v_uv: uv,
        })?;
        if let Some(arrived) = cur.arrived {
            self.latency.record(arrived.elapsed());
        }
        Ok(uv as f64 * 1e-6)
    }

    fn shutdown(&mut self) -> Result<()> {
        if self.shut {
            return Ok(());
        }
        self.shut = true;
        let hung_up = matches!(self.stopped, Some(PlantStop::HangUp(_)));
        let mut result = Ok(());
        if !hung_up {
            if let (true, Some(cur)) = (self.started, self.current) {
                result = self.send(Frame::SetVoltage {
                    seq: cur.seq,
                    v_uv: 0,
                });
            }
            if result.is_ok() {
                result = self.send(Frame::Stop);
            }
            if result.is_ok() {
                // Best effort: a stalled device will not answer; its watchdog drives 0 V.
                let until = Instant::now() + Duration::from_millis(200);
                let _ = self.wait_for(until, |f| {
                    matches!(f, Frame::Ack { of } if *of == kind::STOP).then_some(())
                });
            }
        }
        self.close_reader();
        match result {
            // The link is gone: nothing more can be commanded, and the watchdog has it.
            Err(e) if matches!(e.downcast_ref(), Some(PlantStop::HangUp(_))) => Ok(()),
            Err(e) => Err(e.context(format!("{}: could not command 0 V", self.port_name))),
            Ok(()) => Ok(()),
        }
    }

    fn counters(&self) -> LinkCounters {
        self.counters
    }
}

impl SerialPlant {
    fn close_reader(&mut self) {
        self.stop_reader.store(true, Ordering::Relaxed);
        if let Some(h) = self.reader.take() {
            let _ = h.join();
        }
    }
}

impl Drop for SerialPlant {
    fn drop(&mut self) {
        let _ = self.shutdown();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn period_must_be_whole_microseconds() {
        assert_eq!(SerialConfig::new(1000.0).period_us().unwrap(), 1000);
        assert_eq!(SerialConfig::new(250.0).period_us().unwrap(), 4000);
        let err = SerialConfig::new(300.0).period_us().unwrap_err();
        assert!(err.to_string().contains("whole number"), "{err}");
        let err = SerialConfig::new(2000.0).period_us().unwrap_err();
        assert!(err.to_string().contains("1000 Hz"), "{err}");
    }
}
