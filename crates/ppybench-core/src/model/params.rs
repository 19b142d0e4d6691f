//! Physical parameters: Table I of the paper and the geometry behind C_m of eq. (15).

use serde::{Deserialize, Serialize};

use crate::config::{in_range, invalid, range_text, Invalid};

/// What C_m (eq. 15) is made of: electromechanical coupling and beam geometry. Each key's
/// range is in its comment (and `docs/profiles.md`); the C_m they give must lie in the
/// range of `actuator.cm_m_per_c`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Geometry {
    /// Strain-to-charge ratio α, m³/C, 1e-12 … 1e-8 (Madden: 1e-10 … 5e-10 for PF6-doped PPy).
    pub alpha_m3_per_c: f64,
    /// Young's modulus of PPy, Pa, 1e7 … 1e11.
    pub e_ppy_pa: f64,
    /// Young's modulus of the PVDF layer, Pa, 1e7 … 1e11.
    pub e_pvdf_pa: f64,
    /// Half the PVDF thickness, m, 1e-6 … 1e-3.
    pub h_pvdf_m: f64,
    /// Width W of the PPy layer, m, 1e-4 … 0.05.
    pub width_m: f64,
    /// Length L of the PPy layer, m, 1e-3 … 0.2.
    pub length_m: f64,
    /// Distance l from the clamp to the laser spot, m, 1e-3 … 0.1.
    pub laser_distance_m: f64,
}

impl Geometry {
    /// C_m of eq. (15) in m/C, for PPy thickness `h_m`.
    pub fn cm(&self, h_m: f64) -> f64 {
        let k = 1.0 + h_m / self.h_pvdf_m;
        let l = self.laser_distance_m;
        3.0 * self.alpha_m3_per_c * l * l * (k * k - 1.0)
            / (8.0
                * self.h_pvdf_m
                * h_m
                * self.width_m
                * self.length_m
                * (k * k * k + self.e_pvdf_pa / self.e_ppy_pa - 1.0))
    }
}

impl Default for Geometry {
    /// The 20 × 5 × 0.17 mm³ sample of the paper (Sec. V): PPy 30 µm a side on 110 µm PVDF.
    /// α = 2.5e-10 m³/C and E_ppy = 0.8 GPa are in the range Madden reports for PF6-doped
    /// PPy (1e-10…5e-10 m³/C), E_pvdf = 0.44 GPa for the porous PVDF (Alici et al.); the laser
    /// spot sits 17.5 mm from the clamp, near the free tip. The result, about 4.3 mm/V static,
    /// puts the paper's batch-two reference near 0.7 V at the start of a run and keeps it under
    /// the 1.5 V warning level through 4 h of the default drying (docs/reproduction.md).
    fn default() -> Self {
        Geometry {
            alpha_m3_per_c: 2.5e-10,
            e_ppy_pa: 0.8e9,
            e_pvdf_pa: 440.0e6,
            h_pvdf_m: 55.0e-6,
            width_m: 5.0e-3,
            length_m: 20.0e-3,
            laser_distance_m: 17.5e-3,
        }
    }
}

/// The diffusive–elastic–metal model's parameters, SI units throughout.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Actuator {
    /// Diffusion coefficient D, m²/s.
    pub d: f64,
    /// PPy layer thickness h, m.
    pub h: f64,
    /// Electrolyte and contact resistance R, Ω.
    pub r: f64,
    /// Double-layer thickness δ, m.
    pub delta: f64,
    /// Double-layer capacitance C, F.
    pub c: f64,
    /// Displacement per transferred charge C_m of eq. (15), m/C.
    pub cm: f64,
}

impl Actuator {
    /// Table I with C_m from the default geometry.
    pub fn table_one() -> Self {
        Actuator {
            d: 2.0e-10,
            h: 30.0e-6,
            r: 15.0,
            delta: 25.0e-9,
            c: 5.33e-5,
            cm: Geometry::default().cm(30.0e-6),
        }
    }

    /// The same actuator with another diffusion coefficient.
    pub fn with_d(self, d: f64) -> Self {
        Actuator { d, ..self }
    }

    /// Static gain of the full model (16), m/V: C_m·C·(1 + h/δ).
    pub fn static_gain_m_per_v(&self) -> f64 {
        self.cm * self.c * (1.0 + self.h / self.delta)
    }

    /// π²D/(2h)²: the slowest diffusion pole of the series (17), rad/s.
    pub fn diffusion_rate(&self) -> f64 {
        std::f64::consts::PI.powi(2) * self.d / (4.0 * self.h * self.h)
    }
}

/// Table I and the beam geometry. C_m comes from `geometry` unless `cm_m_per_c` is given.
///
/// Each key's range (in its comment and `docs/profiles.md`) spans orders of magnitude
/// around Table I: within them `ppybench model` and the simulated trilayer stay finite
/// (`tests/integration/properties.rs` draws actuators from the ranges), and model (24) of every such
/// actuator lies within [`crate::model::THETA_RANGES`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActuatorConfig {
    /// Diffusion coefficient D, m²/s, 1e-14 … 1e-8 (Table I: 2e-10; Fig. 5 spans 1e-14 … 1e-9).
    pub d_m2_per_s: f64,
    /// PPy layer thickness h, m, 1e-6 … 1e-3 (Table I: 3e-5).
    pub h_m: f64,
    /// Electrolyte and contact resistance R, Ω, 0.1 … 1e4 (Table I: 15).
    pub r_ohm: f64,
    /// Double-layer thickness δ, m, 1e-9 … 1e-6 (Table I: 2.5e-8).
    pub delta_m: f64,
    /// Double-layer capacitance C, F, 1e-8 … 0.1 (Table I: 5.33e-5).
    pub c_f: f64,
    /// Displacement per transferred charge C_m of eq. (15), m/C, 1e-5 … 10; unset: from
    /// `geometry` (whose C_m must then lie in the same range).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cm_m_per_c: Option<f64>,
    pub geometry: Geometry,
}

/// The range of C_m, m/C, given (`actuator.cm_m_per_c`) or from the geometry.
pub const CM_RANGE: (f64, f64) = (1e-5, 10.0);

impl Default for ActuatorConfig {
    fn default() -> Self {
        let a = Actuator::table_one();
        ActuatorConfig {
            d_m2_per_s: a.d,
            h_m: a.h,
            r_ohm: a.r,
            delta_m: a.delta,
            c_f: a.c,
            cm_m_per_c: None,
            geometry: Geometry::default(),
        }
    }
}

impl ActuatorConfig {
    /// The physical actuator these settings describe (C_m from the geometry unless given).
    pub fn to_actuator(&self) -> Actuator {
        Actuator {
            d: self.d_m2_per_s,
            h: self.h_m,
            r: self.r_ohm,
            delta: self.delta_m,
            c: self.c_f,
            cm: self
                .cm_m_per_c
                .unwrap_or_else(|| self.geometry.cm(self.h_m)),
        }
    }

    /// Every parameter within its physical range (see the fields), and C_m too when it comes
    /// from the geometry.
    pub fn validate(&self) -> Result<(), Invalid> {
        in_range("d_m2_per_s", self.d_m2_per_s, 1e-14, 1e-8, "m²/s")?;
        in_range("h_m", self.h_m, 1e-6, 1e-3, "m")?;
        in_range("r_ohm", self.r_ohm, 0.1, 1e4, "Ω")?;
        in_range("delta_m", self.delta_m, 1e-9, 1e-6, "m")?;
        in_range("c_f", self.c_f, 1e-8, 0.1, "F")?;
        let (cm_lo, cm_hi) = CM_RANGE;
        if let Some(cm) = self.cm_m_per_c {
            in_range("cm_m_per_c", cm, cm_lo, cm_hi, "m/C")?;
        }
        let g = &self.geometry;
        in_range(
            "geometry.alpha_m3_per_c",
            g.alpha_m3_per_c,
            1e-12,
            1e-8,
            "m³/C",
        )?;
        in_range("geometry.e_ppy_pa", g.e_ppy_pa, 1e7, 1e11, "Pa")?;
        in_range("geometry.e_pvdf_pa", g.e_pvdf_pa, 1e7, 1e11, "Pa")?;
        in_range("geometry.h_pvdf_m", g.h_pvdf_m, 1e-6, 1e-3, "m")?;
        in_range("geometry.width_m", g.width_m, 1e-4, 0.05, "m")?;
        in_range("geometry.length_m", g.length_m, 1e-3, 0.2, "m")?;
        in_range(
            "geometry.laser_distance_m",
            g.laser_distance_m,
            1e-3,
            0.1,
            "m",
        )?;
        if self.cm_m_per_c.is_none() {
            let cm = g.cm(self.h_m);
            if !(cm >= cm_lo && cm <= cm_hi) {
                return Err(invalid(
                    "geometry",
                    format!(
                        "gives C_m = {cm:e} m/C (eq. 15 with h_m = {}), outside {}: \
                         change the geometry or give actuator.cm_m_per_c",
                        self.h_m,
                        range_text(cm_lo, cm_hi, "m/C")
                    ),
                ));
            }
        }
        Ok(())
    }
}
