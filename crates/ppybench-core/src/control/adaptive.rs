//! The robust self-tuning regulator of Section IV: the estimator (25)–(28) with projection
//! (31), and the model-following law (30) built on its θ̂ every sample (certainty equivalence).

use crate::control::ControllerConfig;

use super::estimator::{Estimator, PBound, Regressor};
use super::fixed_mf::ModelFollowingLaw;
use super::{ControlInput, Controller, Estimate};

#[derive(Debug, Clone, PartialEq)]
pub struct Adaptive {
    regressor: Regressor,
    estimator: Estimator,
    law: ModelFollowingLaw,
    /// One line of settings for log headers.
    settings: String,
}

impl Adaptive {
    /// From a validated profile section; h > 0 s. For a y that reaches the controller
    /// unfiltered; see [`Adaptive::with_output_filter`].
    pub fn new(cfg: &ControllerConfig, h: f64) -> Adaptive {
        Adaptive::with_output_filter(cfg, h, None)
    }

    /// As [`Adaptive::new`], for a y that has been through a first-order low-pass at
    /// `output_filter_hz` (the runner's 30 Hz filter): the regressor filters V the same way,
    /// so θ̂ is the plant's and not plant × filter.
    pub fn with_output_filter(
        cfg: &ControllerConfig,
        h: f64,
        output_filter_hz: Option<f64>,
    ) -> Adaptive {
        let e = &cfg.estimator;
        let rm = &cfg.reference_model;
        let settings = format!(
            "robust self-tuning regulator (25)-(31): beta={} 1/s, H_f=1/(s^2 + {} s + {}), \
             theta in [{}, {}], theta0={:?}, P0={}*I, {}; G_m=({} s + {})/(s^2 + {} s + {}); \
             regressor V filtered like y: {}",
            e.beta,
            e.lambda1,
            e.lambda2,
            e.theta_min,
            e.theta_max,
            e.theta0,
            e.p0,
            match e.bound {
                PBound::Stabilized => format!("stabilized forgetting, P<={}*I", e.p_max),
                PBound::Trace => format!("trace(P)<={}", e.trace_max),
            },
            rm.b1m,
            rm.b2m,
            rm.a1m,
            rm.a2m,
            match output_filter_hz {
                Some(hz) => format!("{hz} Hz"),
                None => "no".to_string(),
            }
        );
        Adaptive {
            regressor: Regressor::new(e.lambda1, e.lambda2, h, output_filter_hz),
            estimator: Estimator::new(e, h),
            law: ModelFollowingLaw::new(rm),
            settings,
        }
    }

    pub fn estimator(&self) -> &Estimator {
        &self.estimator
    }

    /// The law's first-order state x, V.
    pub fn law_state(&self) -> f64 {
        self.law.state()
    }
}

impl Controller for Adaptive {
    fn name(&self) -> &'static str {
        "adaptive"
    }

    fn describe(&self) -> String {
        self.settings.clone()
    }

    #[inline(always)]
    fn update(&mut self, input: &ControlInput) -> f64 {
        // The regressor sees the voltage the plant really got, not what the law asked for.
        let (phi, z) = self.regressor.push(input.v_applied, input.y);
        self.estimator.update(phi, z);
        self.law.update(
            self.estimator.theta(),
            input.r,
            input.y,
            input.v_applied,
            input.h,
        )
    }

    fn estimate(&self) -> Option<Estimate> {
        Some(self.estimator.estimate())
    }
}
