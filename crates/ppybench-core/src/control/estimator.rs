//! Least squares with forgetting and projection, eq. (25)–(28) and (31), with a bound on P
//! that holds on references that are not persistently exciting.
//!
//! Continuous-time: R = P⁻¹ obeys dR/dt = −βR + φφᵀ. For a regressor held over one step this
//! is linear and integrates exactly to R ← λR + c·φφᵀ with λ = e^{−βh}, c = (1 − λ)/β, which
//! Sherman–Morrison turns into a discrete RLS on P with no matrix inverse per sample. The
//! minimiser of the exponentially weighted squared error is then updated exactly, too.
//!
//! # The bound on P
//!
//! With forgetting and a reference that excites only some directions of θ (the paper's
//! 2 sin(πt) excites two of four), R decays like e^{−βt} in the others and P grows without
//! bound there; noise and unmodelled dynamics then push θ̂ along those directions with a
//! large gain until the loop bursts. Two bounds, chosen by `controller.estimator.bound`:
//!
//! - **`stabilized`** (the default): *stabilized* forgetting, after Kulhavý and Zarrop's
//!   forgetting towards a prior (Int. J. Control, 1993) and Gunnarsson's regularised RLS
//!   (CDC 1996). The information forgets towards the prior's R₀ = I/p_max instead of
//!   towards zero, and θ̂ minimises the forgetting cost plus a prior term (θ − θ0)ᵀR₀(θ − θ0)
//!   that is never forgotten:
//!
//!   ```text
//!   dR/dt = −β(R − R₀) + φφᵀ          dθ̂/dt = Pφe + βP·R₀(θ0 − θ̂)
//!   ```
//!
//!   The price of a prior that holds: where the data are weak but present, θ̂ is the
//!   information-weighted blend of the data's value and θ0, a share p/p_max of the way to
//!   θ0 (batch one's slowest direction settles near p = 5e4: a tenth, 2.8 % on θ̂ of a
//!   noise-free plant (24), while the response at the reference's frequencies, which is what
//!   the data determine, is the plant's). A prior whose mean follows θ̂ where the data are
//!   strong removes that bias but also, over hours, the restoring force: measured, it
//!   saturates on a non-exciting reference whose plant dries eight times faster, where this
//!   one does not (`docs/robustness.md`).
//!
//!   Over N = [`PRIOR_EVERY`] samples the forgetting is that of plain RLS (the rank-one step
//!   above, exact for a held regressor) and the prior adds R₀(1 − λᴺ) = δI: it is added
//!   once every N samples, P ← (P⁻¹ + δI)⁻¹ taken to first order as P − δP² (eigenvalue
//!   p → p(1 − δp), never above the exact p/(1 + δp); relative error (δp)² ≤ (1 − λᴺ)²,
//!   6.4e-7 at the defaults), with θ̂ ← Π[θ̂ + δ·P(θ0 − θ̂)]. *What it bounds*: every
//!   eigenvalue of P is ≤ p_max after each prior step (R ≥ R₀ at the start, since
//!   p0 ≤ p_max, and each block of N samples keeps it so) and ≤ p_max/λᴺ (0.08 % more)
//!   between. *Why this and not a trace cap*: it acts only where the data carry less
//!   information than the prior (there P·R₀ is near I and θ̂ returns to θ0 with time
//!   constant 1/β), while in the excited directions P·R₀ ≈ p/p_max is tiny and P and θ̂
//!   are those of plain forgetting. *Cost*: one symmetric P² and one P·(θ0 − θ̂) every N
//!   samples. Added every sample they took the update from 37 to 65 ns; every 16th, the
//!   4-h batch run grows by 4–5 % (`cargo bench --bench controller`; docs/performance.md).
//! - **`trace`**: plain exponential forgetting, with P scaled down whole whenever trace(P)
//!   exceeds trace_max. It bounds P but shrinks the well-excited directions with the
//!   unexcited ones, again and again on a non-exciting reference.
//!
//! Measured over seeds and actuators (`docs/robustness.md`): on the non-exciting reference for
//! 4 h, `trace` bursts on all 44 points of the test set (e_a up to 58 %, the voltage at its
//! limit), `stabilized` on none (worst e_a 2.14 %, max |V| 1.41 V), while batch one and two
//! move by at most 0.10 points of e_a.
//!
//! The bound *acts* (flag [`crate::plant::flags::P_BOUND`], counted in the summary) when, in
//! some direction, the data carry less information than the prior: λ_max(P) > p_max/2,
//! tracked by one power-iteration step every [`BOUND_CHECK_EVERY`] samples; with `trace`,
//! on each sample the cap scales P.
//!
//! P is updated in a symmetric form and kept positive definite (a non-finite or
//! non-positive diagonal resets it to p0·I and is counted). Each θ̂_i is then projected into
//! [m, M] (31).

use serde::{Deserialize, Serialize};

use super::filters::{LowPass1, Lti2, Lti2Pair};
use super::Estimate;
use crate::config::{check, in_range, Invalid};

/// Exactly four numbers: serde's fixed-size arrays drop a fifth without a word.
fn four_numbers<'de, D: serde::Deserializer<'de>>(d: D) -> Result<[f64; 4], D::Error> {
    let v = Vec::<f64>::deserialize(d)?;
    v.try_into().map_err(|v: Vec<f64>| {
        serde::de::Error::invalid_length(v.len(), &"4 numbers (a1, a2, b1, b2)")
    })
}

/// Least squares with forgetting and projection, eq. (25)–(28), (31). θ in mm-based units.
/// A profile's `[controller.estimator]` section (assembled by `experiment::profile`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EstimatorConfig {
    /// Forgetting rate β, 1/s, 1e-6 … 10.
    pub beta: f64,
    /// H_f(s) = 1/(s² + λ1 s + λ2): λ1 in 1/s, 0.01 … 1000.
    pub lambda1: f64,
    /// λ2 of H_f, 1/s², 1e-4 … 1e6.
    pub lambda2: f64,
    /// Projection bound m of (31), 1e-12 … 100 (below theta_max).
    pub theta_min: f64,
    /// Projection bound M of (31), 1 … 1e12.
    pub theta_max: f64,
    /// Initial θ̂ = (â1, â2, b̂1, b̂2), each within theta_min … theta_max.
    #[serde(deserialize_with = "four_numbers")]
    pub theta0: [f64; 4],
    /// Initial P = p0·I, 1e-6 … 1e9 (at most p_max, or trace_max/4 with `bound = "trace"`).
    pub p0: f64,
    /// How P is kept bounded when the reference does not excite every direction.
    pub bound: PBound,
    /// `bound = "stabilized"`: the largest eigenvalue P may reach (the prior's information is
    /// I/p_max), in the units of P, 1e-6 … 1e10.
    pub p_max: f64,
    /// `bound = "trace"`: cap on trace(P); P is scaled down whole when it exceeds this,
    /// 1e-6 … 1e11.
    pub trace_max: f64,
}

/// The estimator's bound on P (see `control::estimator`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PBound {
    /// Stabilized forgetting: the information forgets towards the prior (θ0, I/p_max)
    /// instead of towards nothing, so every eigenvalue of P stays ≤ p_max and an unexcited
    /// direction of θ̂ returns to θ0 instead of drifting. The default.
    Stabilized,
    /// Exponential forgetting with P scaled down whole when trace(P) > trace_max (the first
    /// version's bound: it shrinks the excited directions with the unexcited ones).
    Trace,
}

impl PBound {
    pub fn as_str(self) -> &'static str {
        match self {
            PBound::Stabilized => "stabilized",
            PBound::Trace => "trace",
        }
    }
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        EstimatorConfig {
            beta: 0.05,
            lambda1: 4.0,
            lambda2: 4.0,
            theta_min: 0.001,
            theta_max: 1.0e4,
            theta0: [4.0, 2.0, 1.0, 3.0],
            // With 0.5 mm references the weakly excited direction of P settles near 6e4 under
            // persistent excitation: p0 = 1e4 lets the data overtake the prior within ~30 s,
            // and the cap sits well above the excited level but bounds non-PE wind-up.
            p0: 1.0e4,
            bound: PBound::Stabilized,
            // Measured over seeds and actuators (docs/robustness.md): on the non-exciting
            // reference 1e4…1e6 hold all 44 points, and 3e5…5e5 also when the plant dries
            // eight times faster (1e6 saturates there); below 3e5 the prior holds batch one's
            // weakly excited direction enough to move its e_a by more than 0.2 points.
            p_max: 5.0e5,
            trace_max: 1.0e6,
        }
    }
}

impl EstimatorConfig {
    /// Check every value; a refused one names its key within the section (`beta`).
    pub fn validate(&self) -> Result<(), Invalid> {
        let e = self;
        in_range("beta", e.beta, 1e-6, 10.0, "1/s")?;
        in_range("lambda1", e.lambda1, 0.01, 1000.0, "1/s")?;
        in_range("lambda2", e.lambda2, 1e-4, 1e6, "1/s²")?;
        in_range("theta_min", e.theta_min, 1e-12, 100.0, "")?;
        in_range("theta_max", e.theta_max, 1.0, 1e12, "")?;
        check(
            e.theta_min < e.theta_max,
            "theta_min",
            format!(
                "must be < theta_max (m = {} >= M = {})",
                e.theta_min, e.theta_max
            ),
        )?;
        for (i, th) in e.theta0.iter().enumerate() {
            check(
                th.is_finite() && (e.theta_min..=e.theta_max).contains(th),
                &format!("theta0[{i}]"),
                format!(
                    "must lie in [theta_min, theta_max] = [{}, {}] (got {})",
                    e.theta_min,
                    e.theta_max,
                    crate::config::short(*th)
                ),
            )?;
        }
        in_range("p0", e.p0, 1e-6, 1e9, "")?;
        in_range("p_max", e.p_max, 1e-6, 1e10, "")?;
        in_range("trace_max", e.trace_max, 1e-6, 1e11, "")?;
        match e.bound {
            // P starts inside its bound, so the bound holds from the first sample on.
            PBound::Stabilized => check(
                e.p0 <= e.p_max,
                "p0",
                format!("p0 = {} exceeds p_max = {}", e.p0, e.p_max),
            )?,
            PBound::Trace => check(
                4.0 * e.p0 <= e.trace_max,
                "p0",
                format!("4·p0 = {} exceeds trace_max = {}", 4.0 * e.p0, e.trace_max),
            )?,
        }

        Ok(())
    }
}

/// The filtered regressor of (25)–(28): `φ = [−sH_f[y], −H_f[y], sH_f[V], H_f[V]]` and
/// `z = s²H_f[y] = y − λ1·sH_f[y] − λ2·H_f[y]` (computed algebraically, never by
/// differentiating y), so that z = φᵀθ holds for the plant (24).
#[derive(Debug, Clone, PartialEq)]
pub struct Regressor {
    lambda1: f64,
    lambda2: f64,
    filters: Hf,
    y_last: f64,
    v_last: f64,
}

/// The regressor's two H_f filters, on y and on V.
#[derive(Debug, Clone, PartialEq)]
enum Hf {
    /// V goes through the runner's low-pass on y (see [`Regressor::new`]) and then ramps
    /// between samples like y: the two filters step together.
    LowPassed { both: Lti2Pair, v_filter: LowPass1 },
    /// No low-pass: y ramps between samples (a sampled continuous signal), V is held by the
    /// DAC, so the zero-order hold is exact for it.
    Held { hy: Lti2, hv: Lti2 },
}

impl Regressor {
    /// H_f = 1/(s² + λ1 s + λ2), step h. `output_filter_hz`: the corner of the low-pass the
    /// runner puts on y before the controller sees it, if any. V then goes through the same
    /// filter, so that z = φᵀθ still holds for the plant (24) itself; otherwise θ̂ fits
    /// plant × filter, whose lag (5 ms at 30 Hz) biases θ̂ by about 10 %.
    pub fn new(lambda1: f64, lambda2: f64, h: f64, output_filter_hz: Option<f64>) -> Regressor {
        let hf = Lti2::hf(lambda1, lambda2, h);
        let filters = match output_filter_hz {
            Some(hz) => Hf::LowPassed {
                both: Lti2Pair::new(&hf),
                v_filter: LowPass1::new(hz, h),
            },
            None => Hf::Held {
                hy: hf.clone(),
                hv: hf,
            },
        };
        Regressor {
            lambda1,
            lambda2,
            filters,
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
        let ([hy, shy], [hv, shv]) = match &mut self.filters {
            Hf::LowPassed { both, v_filter } => {
                both.step_ramp(y, v_filter.step(v));
                both.states()
            }
            Hf::Held { hy, hv } => {
                hy.step_ramp(y);
                hv.step(v);
                (hy.state(), hv.state())
            }
        };
        let z = y - self.lambda1 * shy - self.lambda2 * hy;
        ([-shy, -hy, shv, hv], z)
    }

    pub fn reset(&mut self) {
        match &mut self.filters {
            Hf::LowPassed { both, v_filter } => {
                both.reset();
                v_filter.reset();
            }
            Hf::Held { hy, hv } => {
                hy.reset();
                hv.reset();
            }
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
    /// Stabilized forgetting: δ = (1 − λᴺ)/p_max, the prior's information added every
    /// N = [`PRIOR_EVERY`] steps (0 with the trace cap).
    delta: f64,
    /// With stabilized forgetting, the level λ_max(P) above which the bound acts (p_max/2).
    held_above: f64,
    /// The trace cap (∞ with stabilized forgetting).
    trace_max: f64,
    p0: f64,
    theta0: [f64; 4],
    /// Times P lost positive definiteness (from round-off or non-finite input) and was reset.
    p_resets: u64,
    /// Times the trace cap scaled P down.
    trace_caps: u64,
    /// Power iteration on P: the present direction (unit length) and λ_max estimate.
    u: [f64; 4],
    lambda_max: f64,
    /// Samples until the prior's next step, and prior steps until the next power-iteration
    /// step (0: due, at the sample when `prior_in` is [`CHECK_AT`]).
    prior_in: u32,
    check_in: u32,
    /// Whether the bound acts at this sample (see the module doc).
    bound_active: bool,
}

/// Samples between two steps of the prior (stabilized forgetting): its information, δI per
/// sample, is added N at a time (see the module doc).
pub const PRIOR_EVERY: u32 = 16;

/// Samples between two power-iteration steps of the bound indicator (0.128 s at 1 kHz): P
/// moves with time constant 1/β = 20 s, so the estimate follows it closely at no cost.
pub const BOUND_CHECK_EVERY: u32 = 128;

/// The bound check runs half-way between two prior steps (when `PRIOR_EVERY / 2` samples are
/// left to the next), never on the sample of a prior step: on a Cortex-M4F the two together
/// made the loop's longest step (docs/firmware.md, "Precision").
pub const CHECK_AT: u32 = PRIOR_EVERY / 2;

impl Estimator {
    /// From a validated profile section; h > 0 s. θ0 is projected into [m, M].
    pub fn new(cfg: &EstimatorConfig, h: f64) -> Estimator {
        let lambda = (-cfg.beta * h).exp();
        let theta0 = cfg.theta0.map(|t| t.clamp(cfg.theta_min, cfg.theta_max));
        // (1 − e^{−βh})/β = h·φ₁(βh), exact as β → 0.
        let c = h * super::filters::phi1(cfg.beta * h);
        let (delta, trace_max) = match cfg.bound {
            // 1 − λᴺ = βNh·φ₁(βNh), without the cancellation of 1 − e^{−βNh}.
            PBound::Stabilized => {
                let nh = f64::from(PRIOR_EVERY) * h;
                let one_minus = cfg.beta * nh * super::filters::phi1(cfg.beta * nh);
                (one_minus / cfg.p_max, f64::INFINITY)
            }
            PBound::Trace => (0.0, cfg.trace_max),
        };
        let mut e = Estimator {
            theta: theta0,
            p: [[0.0; 4]; 4],
            lambda,
            c,
            inv_lambda: 1.0 / lambda,
            theta_min: cfg.theta_min,
            theta_max: cfg.theta_max,
            delta,
            held_above: 0.5 * cfg.p_max,
            trace_max,
            p0: cfg.p0,
            theta0,
            p_resets: 0,
            trace_caps: 0,
            u: [0.5; 4],
            lambda_max: cfg.p0,
            prior_in: PRIOR_EVERY,
            check_in: BOUND_CHECK_EVERY / PRIOR_EVERY,
            bound_active: false,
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
        let g = mat_vec(p, &phi);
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
        if self.delta == 0.0 {
            // With the trace cap, the bound acts on the samples it scales P.
            self.bound_active = false;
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
        // θ̂ ← Π[θ̂ + K e], component-wise projection (31): a component at a bound whose
        // step points outwards stays at the bound.
        let ke = k * e;
        for (th, gi) in self.theta.iter_mut().zip(&g) {
            *th = (*th + gi * ke).clamp(self.theta_min, self.theta_max);
        }
        self.prior_in -= 1;
        if self.prior_in == 0 {
            self.prior_step();
        } else if self.check_in == 0 && self.prior_in == CHECK_AT {
            self.check_in = BOUND_CHECK_EVERY / PRIOR_EVERY;
            self.check_bound();
        }
        e
    }

    /// Every [`PRIOR_EVERY`] samples: the prior's information of those samples (stabilized
    /// forgetting); every 8th makes the bound check due.
    #[inline(never)]
    fn prior_step(&mut self) {
        self.prior_in = PRIOR_EVERY;
        if self.delta > 0.0 {
            // P ← P − δP², first order of (P⁻¹ + δI)⁻¹ (module doc). Row i of P² is
            // Σ_k P_ik·(row k), and P_ik·P_kj is the same number as P_jk·P_ki, so P stays
            // exactly symmetric.
            let q = self.p;
            for (out, qi) in self.p.iter_mut().zip(&q) {
                let sq = mat_vec(&q, qi);
                for (o, s) in out.iter_mut().zip(sq) {
                    *o -= self.delta * s;
                }
            }
            // θ̂ ← Π[θ̂ + δ·P(θ0 − θ̂)]: the pull of the prior, weak where the data are strong.
            let to_prior = std::array::from_fn(|i| self.theta0[i] - self.theta[i]);
            let pull = mat_vec(&self.p, &to_prior);
            for (th, pi) in self.theta.iter_mut().zip(pull) {
                *th = (*th + self.delta * pi).clamp(self.theta_min, self.theta_max);
            }
        }
        // The bound check falls due here but runs CHECK_AT samples before the next prior
        // step, on a sample of its own: the two together were a board's longest step.
        self.check_in -= 1;
    }

    /// One power-iteration step towards P's largest eigenvalue, and whether the stabilized
    /// bound acts (λ_max(P) > p_max/2: in that direction the prior outweighs the data).
    fn check_bound(&mut self) {
        let w = mat_vec(&self.p, &self.u);
        let norm = dot(&w, &w).sqrt();
        if norm > 0.0 && norm.is_finite() {
            // |Pu| with |u| = 1 approaches λ_max from below.
            self.lambda_max = norm;
            self.u = w.map(|x| x / norm);
        }
        if self.delta > 0.0 {
            self.bound_active = self.lambda_max > self.held_above;
        }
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
            self.bound_active = true;
        }
    }

    pub fn theta(&self) -> [f64; 4] {
        self.theta
    }

    /// What the loop, the log and the TUI show of the estimator at this sample.
    pub fn estimate(&self) -> Estimate {
        Estimate {
            theta: self.theta,
            trace_p: self.trace_p(),
            p_bound: self.bound_active,
        }
    }

    /// Whether the bound on P acts at this sample (see the module doc).
    pub fn bound_active(&self) -> bool {
        self.bound_active
    }

    /// The power iteration's estimate of P's largest eigenvalue (refreshed every
    /// [`BOUND_CHECK_EVERY`] samples).
    pub fn lambda_max(&self) -> f64 {
        self.lambda_max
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

/// P·x for a symmetric P, as the sum of P's rows weighted by x (two lanes at a time).
#[inline(always)]
fn mat_vec(p: &[[f64; 4]; 4], x: &[f64; 4]) -> [f64; 4] {
    let mut out = [0.0; 4];
    for (row, &xk) in p.iter().zip(x) {
        for (o, pkj) in out.iter_mut().zip(row) {
            *o += pkj * xk;
        }
    }
    out
}

#[inline]
fn dot(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_section_checks_its_own_keys() {
        assert_eq!(EstimatorConfig::default().validate(), Ok(()));
        let beta = EstimatorConfig {
            beta: -1.0,
            ..EstimatorConfig::default()
        };
        let err = beta.validate().unwrap_err();
        assert_eq!(err.field, "beta");
        assert!(err.msg.starts_with("must be within 1e-6 … 10 1/s"), "{err}");
        let theta0 = EstimatorConfig {
            theta0: [4.0, 2.0, 1e6, 3.0],
            ..EstimatorConfig::default()
        };
        assert_eq!(theta0.validate().unwrap_err().field, "theta0[2]");
        let p0 = EstimatorConfig {
            p0: 1e6,
            ..EstimatorConfig::default()
        };
        assert_eq!(p0.validate().unwrap_err().field, "p0");
    }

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

    fn largest_eigenvalue(p: [[f64; 4]; 4]) -> f64 {
        nalgebra::Matrix4::from_fn(|i, j| p[i][j])
            .symmetric_eigenvalues()
            .max()
    }

    fn assert_symmetric_positive(p: [[f64; 4]; 4]) {
        for (i, row) in p.iter().enumerate() {
            for (j, v) in row.iter().enumerate() {
                assert_eq!(*v, p[j][i]);
            }
        }
        let m = nalgebra::Matrix4::from_fn(|i, j| p[i][j]);
        assert!(m.symmetric_eigenvalues().min() > 0.0, "{p:?}");
    }

    #[test]
    fn stabilized_forgetting_bounds_p_and_returns_unexcited_directions_to_the_prior() {
        let c = cfg();
        let h = 1e-3;
        let mut est = Estimator::new(&c, h);
        // Only φ1 is excited, by a signal of mean square 0.5: a plain forgetting RLS would let
        // P grow like e^{βt} in the other three directions.
        let mut max_eig: f64 = 0.0;
        for k in 0..2_000_000 {
            let t = k as f64 * h;
            let phi = [(3.0 * t).sin(), 0.0, 0.0, 0.0];
            est.update(phi, 4.0 * phi[0]);
            if k % 10_000 == 0 {
                max_eig = max_eig.max(largest_eigenvalue(est.p()));
            }
        }
        let p = est.p();
        assert_symmetric_positive(p);
        // ≤ p_max after each prior step, ≤ p_max/λᴺ between (module doc).
        let between = (c.beta * f64::from(PRIOR_EVERY) * h).exp();
        assert!(max_eig <= c.p_max * between * (1.0 + 1e-12), "{max_eig:e}");
        // The unexcited directions sit at the bound, the excited one far below it: the
        // bound did not shrink it (plain forgetting gives 1/(0.5/β) = 0.1 there).
        for (i, row) in p.iter().enumerate().skip(1) {
            assert!(
                (row[i] / c.p_max - 1.0).abs() < 1e-3,
                "P[{i}][{i}] = {}",
                row[i]
            );
        }
        assert!(
            (p[0][0] - 2.0 * c.beta).abs() < 0.01 * 2.0 * c.beta,
            "{}",
            p[0][0]
        );
        // θ̂1 learnt, θ̂2..4 back at θ0 (the prior), and the bound reported as acting.
        let th = est.theta();
        assert!((th[0] - 4.0).abs() < 1e-6, "{th:?}");
        for i in 1..4 {
            assert!((th[i] - c.theta0[i]).abs() < 1e-9, "{th:?}");
        }
        assert!(est.bound_active());
        assert!((est.lambda_max() / c.p_max - 1.0).abs() < 1e-3);
        assert_eq!(est.p_resets(), 0);
        assert_eq!(est.trace_caps(), 0);
    }

    #[test]
    fn stabilized_forgetting_leaves_an_exciting_fit_alone() {
        // Persistent excitation: the data outweigh the prior in every direction, so θ̂ and P
        // are those of plain forgetting to within the prior's weight (p / p_max).
        let truth = [4.2, 1.5, 1.8, 5.0];
        let mut plain = cfg();
        plain.bound = PBound::Trace;
        plain.trace_max = f64::MAX;
        let (mut a, mut b) = (Estimator::new(&cfg(), 1e-3), Estimator::new(&plain, 1e-3));
        for k in 0..200_000 {
            let t = k as f64 * 1e-3;
            let phi = [
                (1.3 * t).sin(),
                (2.9 * t).cos(),
                (0.7 * t).sin(),
                (5.1 * t).cos(),
            ];
            let z = dot(&phi, &truth) + 1e-3 * (37.0 * t).sin();
            a.update(phi, z);
            b.update(phi, z);
        }
        let (pa, pb) = (a.p(), b.p());
        for (i, want) in truth.iter().enumerate() {
            assert!((a.theta()[i] - b.theta()[i]).abs() < 1e-6 * want);
            assert!((pa[i][i] / pb[i][i] - 1.0).abs() < 1e-4);
        }
        assert!(!a.bound_active());
    }

    #[test]
    fn a_weakly_excited_direction_is_the_information_weighted_blend_of_data_and_prior() {
        // φ2 so weak that the data carry ten times the prior's information there (P22 ≈
        // p_max/11): θ̂2 settles a share P22/p_max ≈ 1/11 of the way from the truth to θ0 —
        // the minimiser of the forgetting cost plus the prior's term, not a drift.
        let truth = [4.2, 1.5, 1.8, 5.0];
        let c = cfg();
        let weak = (11.0 * c.beta / c.p_max * 2.0).sqrt();
        let mut est = Estimator::new(&c, 1e-3);
        for k in 0..3_000_000 {
            let t = k as f64 * 1e-3;
            let phi = [
                (3.0 * t).sin(),
                weak * (1.1 * t).sin(),
                (2.3 * t).cos(),
                (0.7 * t).sin() + 0.3,
            ];
            est.update(phi, dot(&phi, &truth));
        }
        let share = est.p()[1][1] / c.p_max;
        assert!((share * 11.0 - 1.0).abs() < 0.2, "prior's share {share}");
        let th = est.theta();
        let blend = truth[1] + share * (c.theta0[1] - truth[1]);
        assert!(
            (th[1] - blend).abs() < 0.1 * share * (c.theta0[1] - truth[1]).abs(),
            "{th:?} vs {blend}"
        );
        // The well-excited directions are the data's.
        for i in [0, 2, 3] {
            assert!((th[i] - truth[i]).abs() < 1e-3 * truth[i], "{th:?}");
        }
        assert!(!est.bound_active());
    }

    #[test]
    fn trace_cap_and_symmetry_hold_without_excitation() {
        let mut c = cfg();
        c.bound = PBound::Trace;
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
        assert!(est.bound_active(), "the cap acts on every sample here");
        assert_eq!(est.p_resets(), 0);
        assert!((est.theta()[0] - 4.0).abs() < 1e-9);
    }

    #[test]
    fn projection_pins_at_the_bounds_and_ignores_nan() {
        // One direction excited, towards θ < m: with plain forgetting every component pins at
        // m; stabilized forgetting pulls the three unexcited directions back towards θ0.
        let mut plain = cfg();
        plain.bound = PBound::Trace;
        for (c, all_pinned) in [(plain, true), (cfg(), false)] {
            let mut est = Estimator::new(&c, 1e-3);
            for _ in 0..10_000 {
                est.update([1.0, 1.0, 1.0, 1.0], -1e9);
            }
            let th = est.theta();
            assert!(
                th.iter().all(|t| (c.theta_min..=c.theta_max).contains(t)),
                "{th:?}"
            );
            assert_eq!(est.pinned() == [true; 4], all_pinned, "{th:?}");
            assert!(est.pinned().iter().any(|&p| p), "{th:?}");
            let before = est.clone();
            assert!(est.update([f64::NAN, 0.0, 0.0, 0.0], 1.0).is_nan());
            assert_eq!(est, before);
        }
    }
}
