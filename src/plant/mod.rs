//! Plants: the built-in simulated trilayer and the serial DAQ, behind one trait.
//!
//! Device-timed: the plant owns the clock. Each tick it delivers a [`Sample`] and then takes
//! the voltage to hold until the next tick. Nothing closes the loop on host sleeps.

pub mod sim;

use anyhow::Result;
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
}

/// Counters a plant keeps about its link (zero for the simulated plant).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkCounters {
    pub crc_errors: u64,
    pub sequence_gaps: u64,
    pub late_answers: u64,
    pub missing_samples: u64,
}

/// Why a plant could not deliver a sample (the run stops safely on any of these).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PlantStop {
    /// No sample for too long.
    Stall(String),
    /// The link hung up (unplugged, port closed).
    HangUp(String),
    /// The device reported an error.
    DeviceError(String),
}

impl std::fmt::Display for PlantStop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PlantStop::Stall(s) => write!(f, "stall: {s}"),
            PlantStop::HangUp(s) => write!(f, "hang-up: {s}"),
            PlantStop::DeviceError(s) => write!(f, "device error: {s}"),
        }
    }
}

impl std::error::Error for PlantStop {}

pub trait Plant: std::any::Any + Send {
    /// Samples per second of plant time.
    fn sample_rate_hz(&self) -> f64;

    /// One line describing the plant, for log headers and the status line.
    fn describe(&self) -> String;

    /// Wait for (or produce) the next sample. An error that downcasts to [`PlantStop`]
    /// is a safe stop with that reason; any other error is a fault.
    fn next_sample(&mut self) -> Result<Sample>;

    /// The voltage to hold until the next tick, V. Returns the voltage actually applied
    /// (after the plant's own clamp).
    fn apply(&mut self, volts: f64) -> Result<f64>;

    /// Command 0 V and release the hardware. Called on every exit path; must be idempotent.
    fn shutdown(&mut self) -> Result<()>;

    /// Link counters (serial plants).
    fn counters(&self) -> LinkCounters {
        LinkCounters::default()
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
    /// Serial DAQ: no sample for this long stops the run as a stall, s, 0.001 … 60. The
    /// device's own watchdog has already dropped it to 0 V after 100 ms without an answer, so a
    /// longer wait (for a heavily loaded host) costs no safety.
    pub stall_timeout_s: f64,
}

impl Default for PlantConfig {
    fn default() -> Self {
        PlantConfig {
            kind: PlantKind::Sim,
            sample_rate_hz: 1000.0,
            port: String::new(),
            baud: 115_200,
            stall_timeout_s: 0.1,
        }
    }
}

impl PlantConfig {
    /// A sample rate within 10 Hz … 10 kHz, a baud rate, a stall timeout within 1 ms … 60 s.
    pub fn validate(&self) -> Result<(), Invalid> {
        in_range("sample_rate_hz", self.sample_rate_hz, 10.0, 10_000.0, "Hz")?;
        in_range("baud", f64::from(self.baud), 300.0, 4_000_000.0, "")?;
        in_range("stall_timeout_s", self.stall_timeout_s, 1e-3, 60.0, "s")
    }
}
