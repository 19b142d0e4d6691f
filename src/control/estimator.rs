//! Least squares with forgetting and projection, eq. (25)–(28) and (31).
//!
//! Continuous-time: R = P⁻¹ obeys dR/dt = −βR + φφᵀ. For a regressor held over one step this
//! is linear and integrates exactly to R ← λR + c·φφᵀ with λ = e^{−βh}, c = (1 − λ)/β, which
//! Sherman–Morrison turns into a discrete RLS on P with no matrix inverse per sample. The
//! minimiser of the exponentially weighted squared error is then updated exactly, too.
//!
//! Robustness: P is updated in a symmetric form, kept positive definite (a non-finite or
//! non-positive diagonal resets it to p0·I and is counted), and scaled down whenever
//! trace(P) exceeds trace_max — with forgetting and a reference that is not persistently
//! exciting, P would otherwise grow like e^{βt} in the unexcited directions. Each θ̂_i is then
//! projected into [m, M] (31).

use crate::experiment::profile::EstimatorConfig;

use super::filters::{LowPass1, Lti2};

/// The filtered regressor of (25)–(28): φ = [−sH_f[y], −H_f[y], sH_f[V], H_f[V]] and
/// z = s²H_f[y] = y − λ1·sH_f[y] − λ2·H_f[y] (computed algebraically, never by
/// differentiating y), so that z = φᵀθ holds for the plant (24).
#[derive(Debug, Clone, PartialEq)]
pub struct Regressor {
    lambda1: f64,
    lambda2: f64,
    /// H_f on y: y is a sampled continuous signal, so it ramps between samples.
    hy: Lti2,
    /// H_f on V: the voltage is held by the DAC, so the zero-order hold is exact.
    hv: Lti2,
    /// The runner's low-pass on y, repeated on V (see [`Regressor::new`]).
    v_filter: Option<LowPass1>,
    y_last: f64,
    v_last: f64,
}

impl Regressor {
    /// H_f = 1/(s² + λ1 s + λ2), step h. `output_filter_hz`: the corner of the low-pass the
    /// runner puts on y before the controller sees it, if any. V then goes through the same
    /// filter, so that z = φᵀθ still holds for the plant (24) itself; otherwise θ̂ fits
    /// plant × filter, whose lag (5 ms at 30 Hz) biases θ̂ by about 10 %.
    pub fn new(lambda1: f64, lambda2: f64, h: f64, output_filter_hz: Option<f64>) -> Regressor {
        Regressor {
            lambda1,
            lambda2,
            hy: Lti2::hf(lambda1, lambda2, h),
            hv: Lti2::hf(lambda1, lambda2, h),
            v_filter: output_filter_hz.map(|hz| LowPass1::new(hz, h)),
            y_last: 0.0,
            v_last: 0.0,
        }
    }

    /// Advance over the step that ended with the sample `y` (mm), during which `v_applied`
    /// (V) was held. Returns (φ, z) at that sample. A non-finite input is replaced by the last
    /// finite one, so one bad value cannot poison the filters for the rest of a run.
    #[inline(always)]
    pub fn push(&mut self, v_applied: f64, y: f64) -> ([f64; 4], f64) {
        let y = if y.is_finite() { y } else { self.y_last };
        let v = if v_applied.is_finite() {
            v_applied
        } else {
            self.v_last
        };
        self.y_last = y;
        self.v_last = v;
        self.hy.step_ramp(y);
        match &mut self.v_filter {
            // The filtered voltage is continuous: it ramps between samples like y.
            Some(lp) => self.hv.step_ramp(lp.step(v)),
            None => self.hv.step(v),
        };
        let [hy, shy] = self.hy.state();
        let [hv, shv] = self.hv.state();
        let z = y - self.lambda1 * shy - self.lambda2 * hy;
        ([-shy, -hy, shv, hv], z)
    }

    pub fn reset(&mut self) {
        self.hy.reset();
        self.hv.reset();
        if let Some(lp) = &mut self.v_filter {
            lp.reset();
        }
        self.y_last = 0.0;
        self.v_last = 0.0;
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Estimator {
    theta: [f64; 4],
    /// Symmetric positive definite covariance P (full storage, kept exactly symmetric).
    p: [[f64; 4]; 4],
    /// λ = e^{−βh}.
    lambda: f64,
    /// c = (1 − λ)/β: the weight of the newest sample.
    c: f64,
    /// 1/λ.
    inv_lambda: f64,
    theta_min: f64,
    theta_max: f64,
    trace_max: f64,
    p0: f64,
    theta0: [f64; 4],
    /// Times P lost positive definiteness (from round-off or non-finite input) and was reset.
    p_resets: u64,
    /// Times the trace cap scaled P down.
    trace_caps: u64,
}

impl Estimator {
    /// From a validated profile section; h > 0 s. θ0 is projected into [m, M].
    pub fn new(cfg: &EstimatorConfig, h: f64) -> Estimator {
        let lambda = (-cfg.beta * h).exp();
        let theta0 = cfg.theta0.map(|t| t.clamp(cfg.theta_min, cfg.theta_max));
        let mut e = Estimator {
            theta: theta0,
            p: [[0.0; 4]; 4],
            lambda,
            // (1 − e^{−βh})/β = h·φ₁(βh), exact as β → 0.
            c: h * super::filters::phi1(cfg.beta * h),
            inv_lambda: 1.0 / lambda,
            theta_min: cfg.theta_min,
            theta_max: cfg.theta_max,
            trace_max: cfg.trace_max,
            p0: cfg.p0,
            theta0,
            p_resets: 0,
            trace_caps: 0,
        };
        e.reset();
        e
    }

    /// θ̂ back to θ0 and P to p0·I.
    pub fn reset(&mut self) {
        self.theta = self.theta0;
        self.reset_p();
    }

    fn reset_p(&mut self) {
        self.p = [[0.0; 4]; 4];
        for i in 0..4 {
            self.p[i][i] = self.p0;
        }
        self.cap_trace();
    }

    /// One step with regressor φ and measurement z (z = φᵀθ for the true θ).
    /// Returns the a-priori prediction error z − φᵀθ̂. Non-finite data are ignored.
    #[inline(always)]
    pub fn update(&mut self, phi: [f64; 4], z: f64) -> f64 {
        let e = z - dot(&phi, &self.theta);
        // θ̂ is finite and > 0, so a non-finite z or φ_i always makes e non-finite: this one
        // test skips every bad sample (and one whose finite terms overflow).
        if !e.is_finite() {
            return f64::NAN;
        }
        // g = Pφ; K = c·g/(λ + c·φᵀg); P ← (P − c·g gᵀ/(λ + c·φᵀg))/λ.
        // Written as whole rows so that they go two lanes at a time. P is symmetric, so the
        // sum of its rows weighted by φ is Pφ (bit for bit the row-by-φ dot products).
        let p = &self.p;
        let mut g = [0.0; 4];
        for (row, &f) in p.iter().zip(&phi) {
            for (gi, pij) in g.iter_mut().zip(row) {
                *gi += pij * f;
            }
        }
        let den = self.lambda + self.c * dot(&phi, &g);
        let k = self.c / den;
        let inv_l = self.inv_lambda;
        // k·(g_i·g_j) is the same number as k·(g_j·g_i): P stays exactly symmetric. Built in
        // a local and stored whole, so no later load straddles two stores.
        let mut np = [[0.0; 4]; 4];
        for ((out, row), &gi) in np.iter_mut().zip(p).zip(&g) {
            for ((o, pij), gj) in out.iter_mut().zip(row).zip(&g) {
                *o = (pij - k * (gi * gj)) * inv_l;
            }
        }
        let d = [np[0][0], np[1][1], np[2][2], np[3][3]];
        // The diagonal is positive (NaN fails `>`) and finite: positive numbers with a finite
        // sum are all finite, and the sum is the trace the cap needs anyway. (A sum that
        // overflows with finite terms counts as lost too: scaling by trace_max/∞ would zero P.)
        let tr = d[0] + d[1] + d[2] + d[3];
        let ok = (d[0] > 0.0) & (d[1] > 0.0) & (d[2] > 0.0) & (d[3] > 0.0) & (tr < f64::INFINITY);
        self.p = np;
        if !ok {
            self.p_resets += 1;
            self.reset_p();
        } else if tr > self.trace_max {
            self.cap_trace();
        }
        // θ̂ ← Π[θ̂ + K e], component-wise projection (31): a component at a bound whose step
        // points outwards stays at the bound.
        let ke = k * e;
        for (i, gi) in g.iter().enumerate() {
            self.theta[i] = (self.theta[i] + gi * ke).clamp(self.theta_min, self.theta_max);
        }
        e
    }

    #[cold]
    fn cap_trace(&mut self) {
        let tr = self.trace_p();
        if tr > self.trace_max {
            // Scaling keeps P symmetric positive definite and its directions unchanged.
            let s = self.trace_max / tr;
            for row in self.p.iter_mut() {
                for v in row.iter_mut() {
                    *v *= s;
                }
            }
            self.trace_caps += 1;
        }
    }

    pub fn theta(&self) -> [f64; 4] {
        self.theta
    }

    pub fn p(&self) -> [[f64; 4]; 4] {
        self.p
    }

    pub fn trace_p(&self) -> f64 {
        self.p[0][0] + self.p[1][1] + self.p[2][2] + self.p[3][3]
    }

    /// Which θ̂_i sit at a projection bound m or M (θ̂ is always projected, so a component at a
    /// bound is one the projection holds there).
    pub fn pinned(&self) -> [bool; 4] {
        self.theta
            .map(|t| t <= self.theta_min || t >= self.theta_max)
    }

    pub fn bounds(&self) -> (f64, f64) {
        (self.theta_min, self.theta_max)
    }

    /// Times P was reset after losing positive definiteness.
    pub fn p_resets(&self) -> u64 {
        self.p_resets
    }

    /// Samples on which the trace cap was active.
    pub fn trace_caps(&self) -> u64 {
        self.trace_caps
    }
}

#[inline]
fn dot(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> EstimatorConfig {
        EstimatorConfig::default()
    }

    #[test]
    fn recovers_a_linear_model_from_exciting_data() {
        let truth = [4.2, 1.5, 1.8, 5.0];
        let mut est = Estimator::new(&cfg(), 1e-3);
        for k in 0..100_000 {
            let t = k as f64 * 1e-3;
            let phi = [
                (1.3 * t).sin(),
                (2.9 * t).cos(),
                (0.7 * t).sin() + 0.2,
                (5.1 * t).cos(),
            ];
            est.update(phi, dot(&phi, &truth));
        }
        for (got, want) in est.theta().iter().zip(truth) {
            assert!((got - want).abs() < 1e-5 * want, "{got} vs {want}");
        }
        assert!(est.trace_p() < 1.0);
    }

    #[test]
    fn trace_cap_and_symmetry_hold_without_excitation() {
        let mut c = cfg();
        c.trace_max = 1000.0;
        let mut est = Estimator::new(&c, 1e-3);
        // Only the first direction is excited: P grows in the other three until capped.
        for _ in 0..2_000_000 {
            est.update([1.0, 0.0, 0.0, 0.0], 4.0);
        }
        let p = est.p();
        assert!(est.trace_p() <= 1000.0 * (1.0 + 1e-12));
        for (i, row) in p.iter().enumerate() {
            assert!(row[i] > 0.0);
            for (j, v) in row.iter().enumerate() {
                assert_eq!(*v, p[j][i]);
            }
        }
        assert!(est.trace_caps() > 0);
        assert_eq!(est.p_resets(), 0);
        assert!((est.theta()[0] - 4.0).abs() < 1e-9);
    }

    #[test]
    fn projection_pins_at_the_bounds_and_ignores_nan() {
        let mut est = Estimator::new(&cfg(), 1e-3);
        for _ in 0..10_000 {
            est.update([1.0, 1.0, 1.0, 1.0], -1e9);
        }
        assert_eq!(est.theta(), [0.001; 4]);
        assert_eq!(est.pinned(), [true; 4]);
        let before = est.clone();
        assert!(est.update([f64::NAN, 0.0, 0.0, 0.0], 1.0).is_nan());
        assert_eq!(est, before);
    }
}
