//! PID baseline (33): V = (Kp + Ki/s + Kd·s·ω_d/(s + ω_d)) e, e = y_m − y.
//!
//! - The derivative is filtered (corner ω_d = 2π·derivative_filter_hz) and computed as
//!   `Kd·ω_d·(e − LP[e])` with the low-pass discretised exactly for an error ramping between
//!   samples: no differentiation of a measured signal, no step-size blow-up.
//! - The integral is trapezoidal (exact for a ramping error).
//! - Anti-windup: the integrator does not move further in the direction the output is being
//!   limited (conditional integration), and is itself held within ±v_limit.

use serde::{Deserialize, Serialize};

use super::filters::LowPass1;
use super::{ControlInput, Controller, Estimate};
use crate::config::{in_range, Invalid};

#[derive(Debug, Clone, PartialEq)]
pub struct Pid {
    kp: f64,
    ki: f64,
    kd: f64,
    /// Derivative filter corner, rad/s.
    wd: f64,
    corner_hz: f64,
    v_limit: f64,
    h: f64,
    lp: LowPass1,
    integral: f64,
    e_last: Option<f64>,
    last_command: f64,
    frozen_steps: u64,
}

impl Pid {
    /// From a validated profile section; `v_limit` (V) is the runner's guard, h > 0 s.
    pub fn new(cfg: &PidConfig, v_limit: f64, h: f64) -> Pid {
        Pid {
            kp: cfg.kp,
            ki: cfg.ki,
            kd: cfg.kd,
            wd: 2.0 * std::f64::consts::PI * cfg.derivative_filter_hz,
            corner_hz: cfg.derivative_filter_hz,
            v_limit,
            h,
            lp: LowPass1::new(cfg.derivative_filter_hz, h),
            integral: 0.0,
            e_last: None,
            last_command: 0.0,
            frozen_steps: 0,
        }
    }

    /// The integral term, V.
    pub fn integrator(&self) -> f64 {
        self.integral
    }

    /// Samples on which anti-windup held the integrator.
    pub fn frozen_steps(&self) -> u64 {
        self.frozen_steps
    }

    pub fn reset(&mut self) {
        self.lp.reset();
        self.integral = 0.0;
        self.e_last = None;
        self.last_command = 0.0;
    }
}

impl Controller for Pid {
    fn name(&self) -> &'static str {
        "pid"
    }

    fn describe(&self) -> String {
        format!(
            "PID (33) on e = y_m - y: Kp={} V/mm, Ki={} V/(mm s), Kd={} V s/mm, derivative filter {} Hz, \
             anti-windup at +-{} V",
            self.kp, self.ki, self.kd, self.corner_hz, self.v_limit
        )
    }

    fn update(&mut self, input: &ControlInput) -> f64 {
        let e = input.ym - input.y;
        if !e.is_finite() {
            // Nothing usable this sample: hold the last command, leave the state alone.
            return self.last_command;
        }
        let e_prev = match self.e_last {
            Some(p) => p,
            None => {
                // Start with the filter at rest on the first error: no derivative kick.
                self.lp.settle_at(e);
                e
            }
        };
        let deriv = self.kd * self.wd * (e - self.lp.step_ramp(e));
        let prop = self.kp * e;
        let step = self.ki * self.h * 0.5 * (e + e_prev);
        let candidate = prop + self.integral + step + deriv;
        // The direction in which the output is being cut: by the guard now, or (when the plant
        // clamps tighter than the guard) as seen in what was really applied last step.
        let cut = self.last_command - input.v_applied;
        let limited = if candidate > self.v_limit {
            1.0
        } else if candidate < -self.v_limit {
            -1.0
        } else if cut.abs() > 1e-9 * (1.0 + self.last_command.abs()) {
            cut.signum()
        } else {
            0.0
        };
        if limited * step > 0.0 {
            self.frozen_steps += 1;
        } else {
            self.integral = (self.integral + step).clamp(-self.v_limit, self.v_limit);
        }
        self.e_last = Some(e);
        let v = prop + self.integral + deriv;
        self.last_command = v;
        v
    }

    fn estimate(&self) -> Option<Estimate> {
        None
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PidConfig {
    /// V/mm, 0 … 1000.
    pub kp: f64,
    /// V/(mm·s), 0 … 1e4.
    pub ki: f64,
    /// V·s/mm, 0 … 100.
    pub kd: f64,
    /// Corner of the first-order filter on the derivative, Hz, 0.1 … 1e4.
    pub derivative_filter_hz: f64,
}

impl Default for PidConfig {
    fn default() -> Self {
        PidConfig {
            kp: 6.0,
            ki: 6.0,
            kd: 0.02,
            derivative_filter_hz: 30.0,
        }
    }
}

impl PidConfig {
    /// Gains ≥ 0 (0 switches a term off) and a derivative filter corner within their ranges:
    /// a command of at most about 1e5 V per mm of error, which the guard clips.
    pub fn validate(&self) -> Result<(), Invalid> {
        in_range("kp", self.kp, 0.0, 1000.0, "V/mm")?;
        in_range("ki", self.ki, 0.0, 1e4, "V/(mm s)")?;
        in_range("kd", self.kd, 0.0, 100.0, "V s/mm")?;
        in_range(
            "derivative_filter_hz",
            self.derivative_filter_hz,
            0.1,
            1e4,
            "Hz",
        )
    }
}
