//! The simulated trilayer's profile section (`[sim]` and its subsections): which effects
//! the plant models and how strongly, each with its unit and its check.

use serde::{Deserialize, Serialize};

use crate::config::{in_range, Invalid};

/// The simulated trilayer's effects; each can be switched off.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// Which plant: the trilayer of eqs. (15)–(18) with the effects below, or the paper's
    /// linear model (24) alone (`second_order`; none of the effects). Left out of a
    /// resolved profile at its default, so existing profiles and their hashes do not change.
    #[serde(skip_serializing_if = "PlantModel::is_trilayer")]
    pub model: PlantModel,
    /// The coefficients of model (24) for `model = "second-order"`; each one left unset is
    /// that of the actuator's own model (24).
    #[serde(skip_serializing_if = "SecondOrderConfig::is_unset")]
    pub second_order: SecondOrderConfig,
    /// The plant's own input range: it clamps any command to ±this, V, 0.01 … 10.
    pub input_limit_v: f64,
    /// Simulated seconds between re-discretisations of the drifting network, s, 0.01 … 3600.
    pub rediscretise_every_s: f64,
    /// Allowed deviation of the network from eq. (16), 1 mHz–100 Hz (relative), 1e-5 … 0.4.
    pub network_tolerance: f64,
    pub drying: DryingConfig,
    pub sensor: SensorConfig,
    pub hysteresis: HysteresisConfig,
    pub damage: DamageConfig,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            model: PlantModel::Trilayer,
            second_order: SecondOrderConfig::default(),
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
    /// Every effect's settings in physical range (see the fields); fields named within `sim`.
    pub fn validate(&self) -> Result<(), Invalid> {
        in_range("input_limit_v", self.input_limit_v, 0.01, 10.0, "V")?;
        in_range(
            "rediscretise_every_s",
            self.rediscretise_every_s,
            0.01,
            3600.0,
            "s",
        )?;
        in_range("network_tolerance", self.network_tolerance, 1e-5, 0.4, "")?;
        let so = &self.second_order;
        for (name, x, lo, hi, unit) in [
            ("second_order.a1", so.a1, 1e-6, 1e4, "1/s"),
            ("second_order.a2", so.a2, 1e-9, 1e6, "1/s²"),
            ("second_order.b1", so.b1, 0.0, 1e4, "mm/(V s)"),
            ("second_order.b2", so.b2, 1e-9, 1e6, "mm/(V s²)"),
        ] {
            if let Some(x) = x {
                in_range(name, x, lo, hi, unit)?;
            }
        }
        let d = &self.drying;
        in_range("drying.d_ratio", d.d_ratio, 0.01, 100.0, "")?;
        in_range("drying.r_ratio", d.r_ratio, 0.01, 100.0, "")?;
        in_range("drying.cm_ratio", d.cm_ratio, 0.01, 100.0, "")?;
        in_range("drying.over_s", d.over_s, 1.0, 1e7, "s")?;
        let se = &self.sensor;
        in_range("sensor.resolution_mm", se.resolution_mm, 0.0, 1.0, "mm")?;
        in_range("sensor.noise_sd_mm", se.noise_sd_mm, 0.0, 1.0, "mm")?;
        let hy = &self.hysteresis;
        in_range("hysteresis.weight", hy.weight, 0.0, 1.0, "")?;
        in_range("hysteresis.play_mm", hy.play_mm, 0.0, 10.0, "mm")?;
        let dm = &self.damage;
        in_range("damage.threshold_v", dm.threshold_v, 0.01, 10.0, "V")?;
        in_range("damage.grace_s", dm.grace_s, 0.0, 1e6, "s")?;
        in_range("damage.time_constant_s", dm.time_constant_s, 0.1, 1e8, "s")
    }
}

/// The simulated plant's model (`sim.model`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PlantModel {
    /// The trilayer of eqs. (15)–(18): the RC network, drying, noise, hysteresis, damage.
    #[default]
    Trilayer,
    /// The linear model (24), y/V = (b1 s + b2)/(s² + a1 s + a2) in mm/V, exactly
    /// discretised, clamped at `input_limit_v`: what a board's loop-back plant runs
    /// (firmware/boards/stm32f4/fxplant.c), for comparing a loop on the same model.
    SecondOrder,
}

impl PlantModel {
    pub fn is_trilayer(&self) -> bool {
        *self == PlantModel::Trilayer
    }

    pub fn as_str(&self) -> &'static str {
        match self {
            PlantModel::Trilayer => "trilayer",
            PlantModel::SecondOrder => "second-order",
        }
    }
}

/// Model (24)'s coefficients as given; None: the actuator's own. a1, a2 > 0: a stable model;
/// b1 ≥ 0, b2 > 0: a trilayer's, which bends the way it is driven (a positive DC gain).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SecondOrderConfig {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub a1: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub a2: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub b1: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub b2: Option<f64>,
}

impl SecondOrderConfig {
    pub fn is_unset(&self) -> bool {
        *self == SecondOrderConfig::default()
    }

    /// Model (24) in mm/V: the coefficients given, the actuator's own for the rest.
    pub fn resolve(&self, actuator: &crate::model::Actuator) -> crate::model::SecondOrder {
        let own = crate::model::ThirdOrder::from_actuator(actuator)
            .reduce()
            .scaled(1e3);
        crate::model::SecondOrder {
            a1: self.a1.unwrap_or(own.a1),
            a2: self.a2.unwrap_or(own.a2),
            b1: self.b1.unwrap_or(own.b1),
            b2: self.b2.unwrap_or(own.b2),
        }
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
    /// `none`, `exponential` or `linear`.
    pub law: DryingLaw,
    /// D(over_s) / D(0), 0.01 … 100.
    pub d_ratio: f64,
    /// R(over_s) / R(0) (1 = no drift), 0.01 … 100.
    pub r_ratio: f64,
    /// C_m(over_s) / C_m(0) (1 = no drift), 0.01 … 100.
    pub cm_ratio: f64,
    /// The time over which the ratios are reached, s, 1 … 1e7.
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
    /// Quantisation step of the displacement reading, mm (0 = off), 0 … 1.
    pub resolution_mm: f64,
    /// Standard deviation of Gaussian measurement noise, mm (0 = off), 0 … 1.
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
    /// Share of the output that passes through the play operator, 0 … 1.
    pub weight: f64,
    /// Half-width of the play operator, mm of linear displacement, 0 … 10.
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
    /// V, 0.01 … 10.
    pub threshold_v: f64,
    /// s, 0 … 1e6.
    pub grace_s: f64,
    /// s, 0.1 … 1e8.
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
