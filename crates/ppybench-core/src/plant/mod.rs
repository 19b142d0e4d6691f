//! Plants: the built-in simulated trilayer and the serial DAQ, behind one trait.
//!
//! Device-timed: the plant owns the clock. Each tick it delivers a [`Sample`] and then takes
//! the voltage to hold until the next tick. Nothing closes the loop on host sleeps.

pub mod sim;

use serde::{Deserialize, Serialize};

use crate::config::{in_range, Invalid};

/// A built plant by its kind. The runner matches on it to inline the simulated trilayer into
/// its loop; any other plant (serial, a test's) runs through the same loop by dynamic dispatch.
pub enum BuiltPlant {
    Sim(Box<sim::SimPlant>),
    Other(Box<dyn Plant>),
}

impl BuiltPlant {
    pub fn as_dyn(&self) -> &dyn Plant {
        match self {
            BuiltPlant::Sim(p) => &**p,
            BuiltPlant::Other(p) => &**p,
        }
    }

    pub fn as_dyn_mut(&mut self) -> &mut dyn Plant {
        match self {
            BuiltPlant::Sim(p) => &mut **p,
            BuiltPlant::Other(p) => &mut **p,
        }
    }
}

/// Flags carried by every sample (bit set), logged in the CSV `flags` column.
pub mod flags {
    /// The sample is missing (lost on the link); `y_mm` is NaN and must not be used.
    pub const MISSING: u32 = 1 << 0;
    /// The sample arrived corrupted and was discarded.
    pub const CORRUPT: u32 = 1 << 1;
    /// The plant clamped the commanded voltage to its own input range.
    pub const INPUT_CLAMPED: u32 = 1 << 2;
    /// The runner's guard clipped the controller's command to ±v_limit.
    pub const SATURATED: u32 = 1 << 3;
    /// |V| above the warning level.
    pub const ABOVE_WARN: u32 = 1 << 4;
    /// The host answered this sample late (serial plants).
    pub const LATE: u32 = 1 << 5;
    /// The actuator has accumulated damage (simulated plant).
    pub const DAMAGED: u32 = 1 << 6;
    /// The estimator's bound on P acts: a direction of θ̂ is held by the prior (stabilized
    /// forgetting), or the trace cap scaled P (see `control::estimator`).
    pub const P_BOUND: u32 = 1 << 7;
    /// The sensor reading is at the end of its range (serial DAQ status OVERRANGE): `y_mm` is
    /// the clipped reading, logged as such in `yraw_mm`; the runner treats the sample as
    /// missing for control and estimation (it holds the last filtered output).
    pub const OVERRANGE: u32 = 1 << 8;
}

/// One measurement from the plant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Plant time of the measurement, s from the start of the run.
    pub t_s: f64,
    /// Measured tip displacement, mm (NaN when `flags & MISSING`).
    pub y_mm: f64,
    /// Bits from [`flags`].
    pub flags: u32,
}

impl Sample {
    pub fn is_missing(&self) -> bool {
        self.flags & (flags::MISSING | flags::CORRUPT) != 0
    }

    /// No reading the controller may use: missing, corrupt, or at the end of the sensor's
    /// range.
    pub fn is_unusable(&self) -> bool {
        self.flags & (flags::MISSING | flags::CORRUPT | flags::OVERRANGE) != 0
    }
}

/// What a device that runs the loop itself (docs/protocol.md §14) did at a sample: the runner
/// hands it to its controller (`control::OnDevice`), which returns it in place of computing a
/// command, so the guard's figures, the log row, the metrics and the screens are the device's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeviceStep {
    /// The voltage the device applies from this sample on, after its guard, V (over a MISSING
    /// sample: the last one reported, the host knows no other).
    pub v: f64,
    /// θ̂ = (â1, â2, b̂1, b̂2) and trace(P) as the device last reported them (every tenth
    /// sample; before the first report NaN).
    pub theta: [f64; 4],
    pub trace_p: f64,
    /// The device's estimator bound acts at this sample (status P_BOUND).
    pub p_bound: bool,
}

/// Counters a plant keeps about its link (zero for the simulated plant).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct LinkCounters {
    /// Frames discarded as line noise: CRC mismatch, invalid COBS, too short or too long.
    pub crc_errors: u64,
    /// Frames whose CRC held but whose type or length was wrong (a protocol mismatch).
    pub protocol_errors: u64,
    /// Breaks in the sequence numbers: gaps (lost samples) and stale duplicates.
    pub sequence_gaps: u64,
    /// Samples the device flagged STALE or WATCHDOG: the host's answer came too late.
    pub late_answers: u64,
    pub missing_samples: u64,
    /// Commands the host clamped to the device's range before sending them.
    pub clamped_commands: u64,
    /// Non-fatal ERROR frames from the device by code: index = the code (1…6, see
    /// docs/protocol.md §5), index 0 = any other code. Fatal ones stop the run instead.
    pub device_errors: [u64; 8],
    /// The device did not acknowledge STOP at shutdown (the output is then at 0 V only by
    /// the exit SET_VOLTAGE and the device's watchdog).
    pub stop_ack_missing: bool,
    /// 99th percentile and largest host answer latency (sample decoded → answer written), µs.
    pub answer_p99_us: u64,
    pub answer_max_us: u64,
}

/// Why a plant could not deliver a sample (the run stops safely on any of these).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PlantStop {
    /// No sample for too long.
    Stall(String),
    /// No valid sample for too long, but frames kept coming, corrupt (CRC) or malformed: line
    /// noise, a wrong baud rate, a bad cable — not a device that stopped.
    Corrupt(String),
    /// The link hung up (unplugged, port closed).
    HangUp(String),
    /// The device reported an error.
    DeviceError(String),
    /// The plant can no longer say what the actuator does: a sequence number or device time
    /// that jumped, or more missing (or overrange) samples in a row than `plant.max_missing_run`.
    /// The run stops before the controller sees an invented sample beyond that bound.
    Blind(String),
}

impl std::fmt::Display for PlantStop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PlantStop::Stall(s) => write!(f, "stall: {s}"),
            PlantStop::Corrupt(s) => write!(f, "corrupt link: {s}"),
            PlantStop::HangUp(s) => write!(f, "hang-up: {s}"),
            PlantStop::DeviceError(s) => write!(f, "device error: {s}"),
            PlantStop::Blind(s) => write!(f, "blind: {s}"),
        }
    }
}

impl std::error::Error for PlantStop {}

/// What a [`Plant`]'s methods return on failure: a safe stop with its reason, or a fault.
/// `?` makes one of either (`From<PlantStop>`, `From<anyhow::Error>`), and turns one back into
/// an `anyhow::Error` where a caller wants that (the stop as the error itself, a fault with
/// its context chain as it was).
#[derive(Debug)]
pub enum PlantError {
    /// The run stops safely, at 0 V, with this reason in the log's footer.
    Stop(PlantStop),
    /// Anything else: a fault.
    Other(anyhow::Error),
}

impl PlantError {
    /// The stop, if this is one.
    pub fn stop(&self) -> Option<&PlantStop> {
        match self {
            PlantError::Stop(s) => Some(s),
            PlantError::Other(_) => None,
        }
    }
}

impl From<PlantStop> for PlantError {
    fn from(s: PlantStop) -> PlantError {
        PlantError::Stop(s)
    }
}

impl From<anyhow::Error> for PlantError {
    fn from(e: anyhow::Error) -> PlantError {
        PlantError::Other(e)
    }
}

impl From<PlantError> for anyhow::Error {
    fn from(e: PlantError) -> anyhow::Error {
        match e {
            PlantError::Stop(s) => anyhow::Error::new(s),
            PlantError::Other(e) => e,
        }
    }
}

/// As the `anyhow::Error` it converts to shows (`{:#}`: with the causes).
impl std::fmt::Display for PlantError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PlantError::Stop(s) => write!(f, "{s}"),
            PlantError::Other(e) if f.alternate() => write!(f, "{e:#}"),
            PlantError::Other(e) => write!(f, "{e}"),
        }
    }
}

pub trait Plant: std::any::Any + Send {
    /// Samples per second of plant time.
    fn sample_rate_hz(&self) -> f64;

    /// One line describing the plant, for log headers and the status line.
    fn describe(&self) -> String;

    /// Wait for (or produce) the next sample. [`PlantError::Stop`] is a safe stop with that
    /// reason; [`PlantError::Other`] a fault.
    fn next_sample(&mut self) -> Result<Sample, PlantError>;

    /// The voltage to hold until the next tick, V. Returns the voltage actually applied
    /// (after the plant's own clamp).
    fn apply(&mut self, volts: f64) -> Result<f64, PlantError>;

    /// Command 0 V and release the hardware. Called on every exit path; must be idempotent.
    fn shutdown(&mut self) -> Result<(), PlantError>;

    /// Link counters (serial plants).
    fn counters(&self) -> LinkCounters {
        LinkCounters::default()
    }

    /// The actuator's true D (m²/s) and effective C_m (m/C) now, where the plant knows them
    /// (the simulated trilayer; NaN otherwise): what the drying observer is checked against.
    #[inline(always)]
    fn truth(&self) -> [f64; 2] {
        [f64::NAN; 2]
    }

    /// The charge the actuator holds now, C, where the plant models it (the simulated
    /// trilayer): an emulated DAQ's current sense differentiates it.
    fn actuator_charge_c(&self) -> Option<f64> {
        None
    }

    /// Further `# key: value` lines for the log header (a serial DAQ's calibration record).
    fn header_lines(&self) -> Vec<(String, String)> {
        Vec::new()
    }

    /// The step the device took at the sample last delivered, for a plant whose device runs
    /// the loop (None: the host computes the command, every plant but a serial DAQ with
    /// `controller.location = "device"`).
    #[inline(always)]
    fn device_step(&self) -> Option<DeviceStep> {
        None
    }
}

pub mod serial;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PlantKind {
    Sim,
    Serial,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlantConfig {
    /// `sim` (the built-in simulated trilayer) or `serial` (a DAQ on `port`).
    pub kind: PlantKind,
    /// Samples per second, Hz, 10 … 10000.
    pub sample_rate_hz: f64,
    /// Serial DAQ port (only for kind = "serial").
    pub port: String,
    /// Serial DAQ baud rate, 300 … 4000000.
    pub baud: u32,
    /// Serial DAQ: no sample for this long stops the run as a stall, s. The device's own
    /// watchdog has already dropped it to 0 V after 100 ms without an answer, so a longer
    /// wait (for a heavily loaded host) costs no safety. At least two sample periods; a
    /// sequence gap longer than this (in samples) also stops the run.
    pub stall_timeout_s: f64,
    /// Serial DAQ: the most samples in a row the controller may run on without a reading
    /// (missing, corrupt or overrange; it holds the last filtered output over them), samples.
    /// One more stops the run ("blind"); 0 stops it at the first missing sample.
    #[serde(skip_serializing_if = "is_default_missing_run")]
    pub max_missing_run: u64,
    /// The most samples of a run, as a fraction of its planned samples, that may be missing
    /// or corrupt (log flags 1, 2), 0 … 1: one more stops the run ("too many samples lost"),
    /// since its figures would no longer describe the actuator. 1 never stops.
    #[serde(skip_serializing_if = "is_default_missing_fraction")]
    pub max_missing_fraction: f64,
    /// Serial DAQ: ask for real-time scheduling (SCHED_FIFO) of the sampling and serial
    /// reader threads and lock the process's memory (`--realtime`); refusals are reported on
    /// stderr and the run goes on at normal priority.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub realtime: bool,
}

/// Default of `plant.max_missing_run`, samples (50 ms at 1 kHz).
pub const DEFAULT_MAX_MISSING_RUN: u64 = 50;

/// Default of `plant.max_missing_fraction`: one sample in twenty. A sound link loses none
/// (0 in 600 000 at 1 kHz on this project's bench); a run that loses more is not a
/// measurement.
pub const DEFAULT_MAX_MISSING_FRACTION: f64 = 0.05;

// Left out of the resolved profile at their defaults, so that logs of runs that do not set
// them read as before.
fn is_default_missing_run(n: &u64) -> bool {
    *n == DEFAULT_MAX_MISSING_RUN
}

fn is_default_missing_fraction(x: &f64) -> bool {
    *x == DEFAULT_MAX_MISSING_FRACTION
}

impl Default for PlantConfig {
    fn default() -> Self {
        PlantConfig {
            kind: PlantKind::Sim,
            sample_rate_hz: 1000.0,
            port: String::new(),
            baud: 115_200,
            stall_timeout_s: 0.1,
            max_missing_run: DEFAULT_MAX_MISSING_RUN,
            max_missing_fraction: DEFAULT_MAX_MISSING_FRACTION,
            realtime: false,
        }
    }
}

impl PlantConfig {
    /// A sample rate within 10 Hz … 10 kHz, a baud rate, a stall timeout within 1 ms … 60 s, a
    /// missing-sample bound of at most a million samples, a missing fraction within 0 … 1.
    pub fn validate(&self) -> Result<(), Invalid> {
        in_range(
            "max_missing_run",
            self.max_missing_run as f64,
            0.0,
            1e6,
            "samples",
        )?;
        in_range("sample_rate_hz", self.sample_rate_hz, 10.0, 10_000.0, "Hz")?;
        in_range(
            "max_missing_fraction",
            self.max_missing_fraction,
            0.0,
            1.0,
            "",
        )?;
        in_range("baud", f64::from(self.baud), 300.0, 4_000_000.0, "")?;
        in_range("stall_timeout_s", self.stall_timeout_s, 1e-3, 60.0, "s")
    }
}
