//! The simulated trilayer's profile section (`[sim]` and its subsections): which effects
//! the plant models and how strongly, each with its unit and its check.

use serde::{Deserialize, Serialize};

use crate::config::{check, non_negative, positive, Invalid};

/// The simulated trilayer's effects; each can be switched off.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// The plant's own input range: it clamps any command to ±this, V.
    pub input_limit_v: f64,
    /// Simulated seconds between re-discretisations of the drifting network.
    pub rediscretise_every_s: f64,
    /// Allowed deviation of the network from eq. (16), 1 mHz–100 Hz (relative).
    pub network_tolerance: f64,
    pub drying: DryingConfig,
    pub sensor: SensorConfig,
    pub hysteresis: HysteresisConfig,
    pub damage: DamageConfig,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            input_limit_v: 2.0,
            rediscretise_every_s: 5.0,
            network_tolerance: 0.004,
            drying: DryingConfig::default(),
            sensor: SensorConfig::default(),
            hysteresis: HysteresisConfig::default(),
            damage: DamageConfig::default(),
        }
    }
}

impl SimConfig {
    /// Every effect's settings in physical range; fields named within `sim`.
    pub fn validate(&self) -> Result<(), Invalid> {
        positive("input_limit_v", self.input_limit_v)?;
        positive("rediscretise_every_s", self.rediscretise_every_s)?;
        positive("network_tolerance", self.network_tolerance)?;
        check(
            self.network_tolerance < 0.5,
            "network_tolerance",
            "must be < 0.5",
        )?;
        let d = &self.drying;
        positive("drying.d_ratio", d.d_ratio)?;
        positive("drying.r_ratio", d.r_ratio)?;
        positive("drying.cm_ratio", d.cm_ratio)?;
        positive("drying.over_s", d.over_s)?;
        non_negative("sensor.resolution_mm", self.sensor.resolution_mm)?;
        non_negative("sensor.noise_sd_mm", self.sensor.noise_sd_mm)?;
        let hy = &self.hysteresis;
        check(
            (0.0..=1.0).contains(&hy.weight),
            "hysteresis.weight",
            format!("must be within 0…1 (got {})", hy.weight),
        )?;
        non_negative("hysteresis.play_mm", hy.play_mm)?;
        let dm = &self.damage;
        positive("damage.threshold_v", dm.threshold_v)?;
        non_negative("damage.grace_s", dm.grace_s)?;
        positive("damage.time_constant_s", dm.time_constant_s)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DryingLaw {
    /// No drift.
    None,
    /// x(t) = x0 · ratio^(t / over_s).
    Exponential,
    /// x(t) = x0 · (1 − (1 − ratio)·t/over_s), held at x0·ratio after over_s.
    Linear,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DryingConfig {
    pub law: DryingLaw,
    /// D(over_s) / D(0).
    pub d_ratio: f64,
    /// R(over_s) / R(0) (1 = no drift).
    pub r_ratio: f64,
    /// C_m(over_s) / C_m(0) (1 = no drift).
    pub cm_ratio: f64,
    /// The time over which the ratios are reached, s.
    pub over_s: f64,
}

impl Default for DryingConfig {
    fn default() -> Self {
        DryingConfig {
            law: DryingLaw::Exponential,
            d_ratio: 0.2,
            r_ratio: 1.0,
            cm_ratio: 1.0,
            over_s: 4.0 * 3600.0,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorConfig {
    /// Quantisation step of the displacement reading, mm (0 = off).
    pub resolution_mm: f64,
    /// Standard deviation of Gaussian measurement noise, mm (0 = off).
    pub noise_sd_mm: f64,
}

impl Default for SensorConfig {
    fn default() -> Self {
        SensorConfig {
            resolution_mm: 0.005,
            noise_sd_mm: 0.002,
        }
    }
}

/// Charge-to-bending hysteresis: y = (1 − weight)·y_lin + weight·play(y_lin, width).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HysteresisConfig {
    pub enabled: bool,
    /// Share of the output that passes through the play operator (0…1).
    pub weight: f64,
    /// Half-width of the play operator, mm of linear displacement.
    pub play_mm: f64,
}

impl Default for HysteresisConfig {
    fn default() -> Self {
        HysteresisConfig {
            enabled: true,
            weight: 0.1,
            play_mm: 0.01,
        }
    }
}

/// Damage from sustained high voltage: above `threshold_v` for longer than `grace_s`, the
/// output gain decays with time constant `time_constant_s` (it never recovers).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DamageConfig {
    pub enabled: bool,
    pub threshold_v: f64,
    pub grace_s: f64,
    pub time_constant_s: f64,
}

impl Default for DamageConfig {
    fn default() -> Self {
        DamageConfig {
            enabled: true,
            threshold_v: 1.5,
            grace_s: 1.0,
            time_constant_s: 600.0,
        }
    }
}
