//! The model-following law (30) and the fixed model-following controller built on it.
//!
//! (30): V = [(b1m s + b2m) r − ((a1m − â1)s + (a2m − â2)) y] / (b̂1 s + b̂2).
//! Split off the biproper part:
//!   V = (b1m r − (a1m − â1) y)/b̂1 + x,
//!   (b̂1 s + b̂2) x = c_r r − c_y y,  c_r = b2m − b1m·p,  c_y = (a2m − â2) − (a1m − â1)·p,
//! with p = b̂2/b̂1 the controller pole. With θ̂ in [m, M], p spans 1e-7…1e7 rad/s, so x is
//! discretised exactly every sample, a = e^{−p h}, for u = c_r r − c_y y ramping between its
//! last two samples (r and y are sampled continuous signals):
//!   x_k = a·x_{k−1} + (h/b̂1)·[φ₂(ph)·u_{k−1} + (φ₁(ph) − φ₂(ph))·u_k].
//! As p → 0 this is the trapezoidal integral; as p → ∞ the weight of u_{k−1} vanishes and V
//! collapses exactly to the static law (b2m r − (a2m − â2) y)/b̂2. (A zero-order hold on
//! u_{k−1} would instead leave (b1m/b̂1)(r_k − r_{k−1}) there, a difference with a gain of up to
//! 1/m = 1000 that turns sensor quantisation into volts; forward Euler diverges past
//! p = 2/h = 2000 rad/s.)
//!
//! Anti-windup: when the runner's guard clipped the last command, the state is moved so that
//! the last output equals what was applied (an integrator-like slow pole cannot wind up).

use anyhow::{bail, Result};

use serde::{Deserialize, Serialize};

use super::{ControlInput, Controller, Estimate, ReferenceModelConfig};

/// Law (30) with a state; θ̂ may change every sample.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelFollowingLaw {
    b1m: f64,
    b2m: f64,
    a1m: f64,
    a2m: f64,
    x: f64,
    /// r and y of the previous sample (the older end of the ramp).
    r_last: f64,
    y_last: f64,
    /// The last command returned, V (to see what the guard did to it).
    last_command: Option<f64>,
}

impl ModelFollowingLaw {
    pub fn new(rm: &ReferenceModelConfig) -> ModelFollowingLaw {
        ModelFollowingLaw {
            b1m: rm.b1m,
            b2m: rm.b2m,
            a1m: rm.a1m,
            a2m: rm.a2m,
            x: 0.0,
            r_last: 0.0,
            y_last: 0.0,
            last_command: None,
        }
    }

    /// The command for reference r and output y with θ̂ = `theta` (each component > 0),
    /// `v_applied` the voltage actually held over the step just ended, step h.
    #[inline(always)]
    pub fn update(&mut self, theta: [f64; 4], r: f64, y: f64, v_applied: f64, h: f64) -> f64 {
        let [a1, a2, b1, b2] = theta;
        if let Some(last) = self.last_command {
            let excess = last - v_applied;
            if excess.is_finite() {
                self.x -= excess;
            }
        }
        let p = b2 / b1;
        // Divisions by b̂1 become products with one reciprocal, formed while p is (the
        // law sits on the loop's critical path every sample).
        let inv_b1 = 1.0 / b1;
        let hb = h * inv_b1;
        // a = e^{−ph}, φ₁ and φ₂ together; accurate for tiny ph and finite for huge ph.
        let (a, phi1, phi2) = super::filters::lag_weights(p * h);
        let w_old = phi2 * hb;
        let w_new = phi1 * hb - w_old;
        let c_r = self.b2m - self.b1m * p;
        let c_y = (self.a2m - a2) - (self.a1m - a1) * p;
        let u_old = c_r * self.r_last - c_y * self.y_last;
        let u_new = c_r * r - c_y * y;
        let x = a * self.x + w_old * u_old + w_new * u_new;
        let v = (self.b1m * r - (self.a1m - a1) * y) * inv_b1 + x;
        if v.is_finite() {
            self.x = x;
            self.r_last = r;
            self.y_last = y;
            self.last_command = Some(v);
            v
        } else {
            // Non-finite input (a lost sample that was not held): keep the state, ask for 0 V.
            self.last_command = Some(0.0);
            0.0
        }
    }

    /// The first-order state x (V).
    pub fn state(&self) -> f64 {
        self.x
    }

    pub fn reset(&mut self) {
        self.x = 0.0;
        self.r_last = 0.0;
        self.y_last = 0.0;
        self.last_command = None;
    }
}

/// Check a θ for use in (30): finite and > 0 (its poles and zero in the left half plane).
pub fn check_theta(theta: [f64; 4]) -> Result<()> {
    for (name, v) in ["a1", "a2", "b1", "b2"].iter().zip(theta) {
        if !(v.is_finite() && v > 0.0) {
            bail!(
                "θ component {name} must be a finite number > 0 (got {})",
                crate::config::short(v)
            );
        }
    }
    Ok(())
}

/// Law (30) with θ fixed (identified shortly before the run, as in the paper).
#[derive(Debug, Clone, PartialEq)]
pub struct FixedMf {
    theta: [f64; 4],
    law: ModelFollowingLaw,
}

impl FixedMf {
    pub fn new(rm: &ReferenceModelConfig, theta: [f64; 4]) -> Result<FixedMf> {
        check_theta(theta)?;
        Ok(FixedMf {
            theta,
            law: ModelFollowingLaw::new(rm),
        })
    }

    pub fn theta(&self) -> [f64; 4] {
        self.theta
    }
}

impl Controller for FixedMf {
    fn name(&self) -> &'static str {
        "fixed-mf"
    }

    fn describe(&self) -> String {
        let [a1, a2, b1, b2] = self.theta;
        format!(
            "fixed model-following (30): theta a1={a1:.6} a2={a2:.6} b1={b1:.6} b2={b2:.6}; \
             G_m=({} s + {})/(s^2 + {} s + {})",
            self.law.b1m, self.law.b2m, self.law.a1m, self.law.a2m
        )
    }

    fn update(&mut self, input: &ControlInput) -> f64 {
        self.law
            .update(self.theta, input.r, input.y, input.v_applied, input.h)
    }

    fn estimate(&self) -> Option<Estimate> {
        Some(Estimate {
            theta: self.theta,
            trace_p: 0.0,
            p_bound: false,
        })
    }
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FixedMfConfig {
    /// File with a1, a2, b1, b2 written by `ppybench identify`; empty: identify first.
    pub theta_file: String,
}
