//! Exact discretisations of the small LTI filters the loop needs: H_f of (28), G_m of (29) and
//! the first-order output low-pass.
//!
//! Every filter offers two holds, both exact for the input they assume over one step h:
//! - [`Lti2::step`]: the input held constant over the step (ZOH). Right for the plant voltage,
//!   which *is* held by the DAC.
//! - [`Lti2::step_ramp`]: the input ramping linearly from the last value given to the new one
//!   (first-order hold). Right for a sampled continuous signal such as y: its error is O(h²)
//!   where a zero-order hold of a sampled signal is off by half a sample (O(h)).

use nalgebra::Matrix4;

/// φ₁(x) = (1 − e^{−x})/x, accurate for tiny x and finite for huge x (x ≥ 0).
pub(crate) fn phi1(x: f64) -> f64 {
    if x < 1e-300 {
        1.0
    } else {
        -(-x).exp_m1() / x
    }
}

/// Below this x, [`lag_weights`] uses two polynomials instead of expm1.
const LAG_SERIES_MAX: f64 = 0.0625;
/// Below this x (where the law's pole usually puts it), seven terms of each are enough.
const LAG_SHORT_MAX: f64 = 1.0 / 128.0;

/// ψ(x) = (e^{−x} − 1 + x)/x² = Σ_j (−x)^j/(j+2)!, j = 0 … 10.
const PSI: [f64; 11] = [
    1.0 / 2.0,
    1.0 / 6.0,
    1.0 / 24.0,
    1.0 / 120.0,
    1.0 / 720.0,
    1.0 / 5040.0,
    1.0 / 40320.0,
    1.0 / 362880.0,
    1.0 / 3628800.0,
    1.0 / 39916800.0,
    1.0 / 479001600.0,
];

/// φ₂(x) = Σ_j (j+1)·(−x)^j/(j+2)!, j = 0 … 10.
const PHI2: [f64; 11] = [
    1.0 / 2.0,
    2.0 / 6.0,
    3.0 / 24.0,
    4.0 / 120.0,
    5.0 / 720.0,
    6.0 / 5040.0,
    7.0 / 40320.0,
    8.0 / 362880.0,
    9.0 / 3628800.0,
    10.0 / 39916800.0,
    11.0 / 479001600.0,
];

/// Σ c_j y^j by Estrin's scheme: a dependency chain of about 7 operations instead of 20.
#[inline(always)]
fn estrin11(y: f64, c: &[f64; 11]) -> f64 {
    let y2 = y * y;
    let y4 = y2 * y2;
    let y8 = y4 * y4;
    let r0 = (c[0] + c[1] * y) + (c[2] + c[3] * y) * y2;
    let r1 = (c[4] + c[5] * y) + (c[6] + c[7] * y) * y2;
    let r2 = (c[8] + c[9] * y) + c[10] * y2;
    (r0 + r1 * y4) + r2 * y8
}

/// The first seven terms of [`estrin11`]: for |y| < 1/128 the rest is below 1e-19 relative.
#[inline(always)]
fn estrin7(y: f64, c: &[f64; 11]) -> f64 {
    let y2 = y * y;
    let y4 = y2 * y2;
    let r0 = (c[0] + c[1] * y) + (c[2] + c[3] * y) * y2;
    let r1 = (c[4] + c[5] * y) + c[6] * y2;
    r0 + r1 * y4
}

/// (e^{−x}, φ₁(x), φ₂(x)), x ≥ 0: the exact one-step weights of a first-order lag e^{−x}, and
/// of the two ends of a ramping input, with φ₂(x) = (1 − e^{−x} − x·e^{−x})/x² (→ 1/x² for
/// huge x). The law (30) needs them every sample on its critical path, and its pole usually
/// gives small x: below 1/16 two polynomials (truncated below 1e-18 relative; seven terms
/// below 1/128) give φ₂ and ψ = (e^{−x} − 1 + x)/x², then φ₁ = 1 − x·ψ and e^{−x} = 1 − x·φ₁,
/// with no libm call and no division; above, a single expm1.
#[inline(always)]
pub(crate) fn lag_weights(x: f64) -> (f64, f64, f64) {
    if x < LAG_SERIES_MAX {
        let y = -x;
        let (psi, p2) = if x < LAG_SHORT_MAX {
            (estrin7(y, &PSI), estrin7(y, &PHI2))
        } else {
            (estrin11(y, &PSI), estrin11(y, &PHI2))
        };
        let p1 = 1.0 - x * psi;
        (1.0 - x * p1, p1, p2)
    } else {
        let em1 = (-x).exp_m1();
        let a = 1.0 + em1;
        (a, -em1 / x, (-em1 - x * a) / (x * x))
    }
}

/// G(s) = (n1 s + n2)/(s² + d1 s + d2) in controllable canonical form
/// x1 = u/(s² + d1 s + d2), x2 = s·x1, output n2·x1 + n1·x2.
///
/// The state is itself useful: for `H_f = 1/(s² + λ1 s + λ2)` it holds `H_f[u]` and `sH_f[u]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Lti2 {
    num: [f64; 2],
    den: [f64; 2],
    h: f64,
    /// e^{Ah}.
    phi: [[f64; 2]; 2],
    /// ∫₀ʰ e^{Aσ} dσ · B: response to a unit input held over the step.
    gamma: [f64; 2],
    /// ∫₀ʰ e^{Aσ}(h − σ)/h dσ · B: response to a unit ramp 0 → 1 over the step.
    ramp: [f64; 2],
    x: [f64; 2],
    u_last: f64,
}

impl Lti2 {
    /// `num` = [n1, n2], `den` = [d1, d2] of (n1 s + n2)/(s² + d1 s + d2); step h > 0 s.
    /// The coefficients come from a validated profile; non-finite ones give NaN outputs,
    /// never a panic.
    pub fn new(num: [f64; 2], den: [f64; 2], h: f64) -> Lti2 {
        // One exponential of the augmented matrix [[A, B, 0], [0, 0, 1/h], [0, 0, 0]]·h gives
        // Φ, the held-input and the ramp-input responses at once (Van Loan).
        let (d1, d2) = (den[0], den[1]);
        #[rustfmt::skip]
        let m = Matrix4::new(
            0.0,     h,        0.0, 0.0,
            -d2 * h, -d1 * h,  h,   0.0,
            0.0,     0.0,      0.0, 1.0,
            0.0,     0.0,      0.0, 0.0,
        );
        let e = if m.iter().all(|v| v.is_finite()) {
            m.exp()
        } else {
            Matrix4::from_element(f64::NAN)
        };
        Lti2 {
            num,
            den,
            h,
            phi: [[e[(0, 0)], e[(0, 1)]], [e[(1, 0)], e[(1, 1)]]],
            gamma: [e[(0, 2)], e[(1, 2)]],
            ramp: [e[(0, 3)], e[(1, 3)]],
            x: [0.0; 2],
            u_last: 0.0,
        }
    }

    /// H_f(s) = 1/(s² + λ1 s + λ2) of eq. (28).
    pub fn hf(lambda1: f64, lambda2: f64, h: f64) -> Lti2 {
        Lti2::new([0.0, 1.0], [lambda1, lambda2], h)
    }

    /// Advance one step with `u` held over it; returns the output at the end of the step.
    #[inline]
    pub fn step(&mut self, u: f64) -> f64 {
        let [x1, x2] = self.x;
        self.x = [
            self.phi[0][0] * x1 + self.phi[0][1] * x2 + self.gamma[0] * u,
            self.phi[1][0] * x1 + self.phi[1][1] * x2 + self.gamma[1] * u,
        ];
        self.u_last = u;
        self.output()
    }

    /// Advance one step with the input ramping from the last value given to `u`.
    #[inline]
    pub fn step_ramp(&mut self, u: f64) -> f64 {
        let [x1, x2] = self.x;
        let (u0, du) = (self.u_last, u - self.u_last);
        self.x = [
            self.phi[0][0] * x1 + self.phi[0][1] * x2 + self.gamma[0] * u0 + self.ramp[0] * du,
            self.phi[1][0] * x1 + self.phi[1][1] * x2 + self.gamma[1] * u0 + self.ramp[1] * du,
        ];
        self.u_last = u;
        self.output()
    }

    /// The output n2·x1 + n1·x2 now.
    #[inline]
    pub fn output(&self) -> f64 {
        self.num[1] * self.x[0] + self.num[0] * self.x[1]
    }

    /// [u/(s² + d1 s + d2), s·u/(s² + d1 s + d2)] now.
    #[inline]
    pub fn state(&self) -> [f64; 2] {
        self.x
    }

    /// Back to rest (zero state, last input 0).
    pub fn reset(&mut self) {
        self.x = [0.0; 2];
        self.u_last = 0.0;
    }

    /// Rest at a constant input `u` held forever (state at its equilibrium).
    pub fn settle_at(&mut self, u: f64) {
        self.x = [u / self.den[1], 0.0];
        self.u_last = u;
    }

    pub fn h(&self) -> f64 {
        self.h
    }
}

/// Two [`Lti2`] filters of the same G(s), both with ramping inputs, stepped together: the
/// regressor's H_f on y and on the low-passed V. Each lane does what [`Lti2::step_ramp`] does,
/// the same operations in the same order, so the states are the two filters' to the bit; laid
/// out as four lanes (x1, x2 of the first, then of the second) the compiler steps them with
/// packed arithmetic. In the loop's AVX copy that is two 128-bit halves with broadcasts, 27
/// instructions (the 1-h adaptive run −15 a sample, −1.5 %, by the instruction-count gate);
/// without AVX, what the two filters cost (replay's re-estimation: the same count).
#[derive(Debug, Clone, PartialEq)]
pub struct Lti2Pair {
    /// Per lane: the row of Φ, Γ and the ramp response that lane's state takes.
    phi_x1: [f64; 4],
    phi_x2: [f64; 4],
    gamma: [f64; 4],
    ramp: [f64; 4],
    /// [x1, x2] of the first filter, then of the second.
    x: [f64; 4],
    u_last: [f64; 2],
}

impl Lti2Pair {
    /// Both filters `g`, at rest.
    pub fn new(g: &Lti2) -> Lti2Pair {
        let lanes = |a: f64, b: f64| [a, b, a, b];
        Lti2Pair {
            phi_x1: lanes(g.phi[0][0], g.phi[1][0]),
            phi_x2: lanes(g.phi[0][1], g.phi[1][1]),
            gamma: lanes(g.gamma[0], g.gamma[1]),
            ramp: lanes(g.ramp[0], g.ramp[1]),
            x: [0.0; 4],
            u_last: [0.0; 2],
        }
    }

    /// [`Lti2::step_ramp`] of the first filter with `ua` and of the second with `ub`.
    #[inline(always)]
    pub fn step_ramp(&mut self, ua: f64, ub: f64) {
        let [a1, a2, b1, b2] = self.x;
        let [ua0, ub0] = self.u_last;
        let (dua, dub) = (ua - ua0, ub - ub0);
        let x1 = [a1, a1, b1, b1];
        let x2 = [a2, a2, b2, b2];
        let u0 = [ua0, ua0, ub0, ub0];
        let du = [dua, dua, dub, dub];
        for i in 0..4 {
            self.x[i] = self.phi_x1[i] * x1[i]
                + self.phi_x2[i] * x2[i]
                + self.gamma[i] * u0[i]
                + self.ramp[i] * du[i];
        }
        self.u_last = [ua, ub];
    }

    /// The two states, as [`Lti2::state`] gives them.
    #[inline]
    pub fn states(&self) -> ([f64; 2], [f64; 2]) {
        let [a1, a2, b1, b2] = self.x;
        ([a1, a2], [b1, b2])
    }

    /// Both back to rest.
    pub fn reset(&mut self) {
        self.x = [0.0; 4];
        self.u_last = [0.0; 2];
    }
}

/// First-order low-pass 1/(1 + s/ω), ω = 2π·corner_hz, exact for the chosen hold.
#[derive(Debug, Clone, PartialEq)]
pub struct LowPass1 {
    /// e^{−ωh}.
    a: f64,
    /// Ramp response: 1 − (1 − a)/(ωh).
    ramp: f64,
    y: f64,
    u_last: f64,
}

impl LowPass1 {
    /// Corner `corner_hz` > 0, step h > 0 s (validated by the profile).
    pub fn new(corner_hz: f64, h: f64) -> LowPass1 {
        let wh = 2.0 * std::f64::consts::PI * corner_hz * h;
        LowPass1 {
            a: (-wh).exp(),
            ramp: 1.0 - phi1(wh),
            y: 0.0,
            u_last: 0.0,
        }
    }

    /// Advance one step with `u` held over it.
    #[inline]
    pub fn step(&mut self, u: f64) -> f64 {
        self.y = self.a * self.y + (1.0 - self.a) * u;
        self.u_last = u;
        self.y
    }

    /// Advance one step with the input ramping from the last value given to `u`.
    #[inline]
    pub fn step_ramp(&mut self, u: f64) -> f64 {
        let u0 = self.u_last;
        self.y = self.a * self.y + (1.0 - self.a) * u0 + self.ramp * (u - u0);
        self.u_last = u;
        self.y
    }

    #[inline]
    pub fn output(&self) -> f64 {
        self.y
    }

    pub fn reset(&mut self) {
        self.y = 0.0;
        self.u_last = 0.0;
    }

    /// Rest at a constant input `u` (the first sample of a run, to avoid a start-up transient).
    pub fn settle_at(&mut self, u: f64) {
        self.y = u;
        self.u_last = u;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Reference φ₂ computed with separate exp and expm1 calls.
    fn phi2(x: f64) -> f64 {
        if x < 1e-3 {
            0.5 - x / 3.0 + x * x / 8.0 - x * x * x / 30.0
        } else {
            (-(-x).exp_m1() - x * (-x).exp()) / (x * x)
        }
    }

    #[test]
    fn lag_weight_polynomials_match_the_closed_forms_to_rounding() {
        // Where the closed forms lose nothing to cancellation (x near 1/16; φ₂'s loses about
        // 1/x bits), and at the switch the two branches meet.
        for i in 0..=1000 {
            let x = 0.03 + 0.0325 * i as f64 / 1000.0;
            let (a, p1, p2) = lag_weights(x);
            let em1 = (-x).exp_m1();
            assert!((a - (-x).exp()).abs() <= 2.3e-16, "{x}");
            assert!((p1 - (-em1 / x)).abs() <= 4e-16 * p1, "{x}");
            let p2_ref = (-em1 - x * (-x).exp()) / (x * x);
            assert!((p2 - p2_ref).abs() <= 3e-14 * p2, "{x}: {p2} {p2_ref}");
        }
        let below = lag_weights(LAG_SERIES_MAX * (1.0 - f64::EPSILON));
        let above = lag_weights(LAG_SERIES_MAX);
        assert!((below.0 - above.0).abs() < 3e-16);
        assert!((below.1 - above.1).abs() < 3e-16);
        assert!((below.2 - above.2).abs() < 1e-14);
        let below = lag_weights(LAG_SHORT_MAX * (1.0 - f64::EPSILON));
        let above = lag_weights(LAG_SHORT_MAX);
        assert!((below.0 - above.0).abs() <= 2.3e-16);
        assert!((below.1 - above.1).abs() <= 2.3e-16);
        assert!((below.2 - above.2).abs() <= 2.3e-16);
        // Small x: the truncated series agree with many more terms summed smallest first.
        for x in [1e-9f64, 1e-5, 2.7e-3, 0.0078, 0.008, 0.02, 0.06] {
            let (mut psi, mut p2) = (0.0f64, 0.0f64);
            let mut fact = [1.0f64; 30];
            for n in 1..30 {
                fact[n] = fact[n - 1] * n as f64;
            }
            for j in (0..25).rev() {
                let t = (-x).powi(j as i32) / fact[j + 2];
                psi += t;
                p2 += (j + 1) as f64 * t;
            }
            let (a, p1, q2) = lag_weights(x);
            assert!((q2 - p2).abs() <= 2.3e-16 * p2, "{x}");
            assert!((p1 - (1.0 - x * psi)).abs() <= 1.2e-16, "{x}");
            assert!((a - (1.0 - x * (1.0 - x * psi))).abs() <= 1.2e-16, "{x}");
        }
    }

    /// Closed-form step response of 1/((s + p)(s + q)), p ≠ q.
    fn step_distinct(p: f64, q: f64, t: f64) -> f64 {
        1.0 / (p * q) + (-p * t).exp() / (p * (p - q)) + (-q * t).exp() / (q * (q - p))
    }

    #[test]
    fn zoh_step_response_is_exact() {
        let h = 1e-3;
        let mut f = Lti2::new([0.0, 1.0], [5.0, 6.0], h); // (s + 2)(s + 3)
        for k in 1..=3000 {
            let y = f.step(1.0);
            let want = step_distinct(2.0, 3.0, k as f64 * h);
            assert!((y - want).abs() < 1e-13, "k {k}: {y} vs {want}");
        }
        // sH[u] is the derivative of H[u].
        let t: f64 = 3.0;
        let d = (-2.0 * t).exp() - (-3.0 * t).exp();
        assert!((f.state()[1] - d).abs() < 1e-13);
    }

    #[test]
    fn ramp_hold_is_exact_for_a_ramp_and_repeated_poles() {
        // 1/(s + 2)² driven by u = t: y = t/4 − 1/4 + (1/4 + t/4)·e^{−2t}... from rest:
        // Y = 1/(s²(s + 2)²) ⇒ y = t/4 − 1/4 + e^{−2t}(t/4 + 1/4).
        let h = 1e-3;
        let mut f = Lti2::hf(4.0, 4.0, h);
        for k in 1..=5000 {
            let t = k as f64 * h;
            let y = f.step_ramp(t);
            let want = t / 4.0 - 0.25 + (-2.0 * t).exp() * (t / 4.0 + 0.25);
            assert!((y - want).abs() < 1e-13, "k {k}: {y} vs {want}");
        }
    }

    #[test]
    fn numerator_and_static_gain() {
        let mut g = Lti2::new([1.0, 1.5], [4.0, 4.0], 1e-3);
        let mut y = 0.0;
        for _ in 0..20_000 {
            y = g.step(2.0);
        }
        assert!((y - 2.0 * 1.5 / 4.0).abs() < 1e-12);
        g.reset();
        assert_eq!(g.output(), 0.0);
        g.settle_at(1.0);
        assert!((g.step(1.0) - 1.5 / 4.0).abs() < 1e-15);
    }

    #[test]
    fn a_pair_steps_as_two_filters_to_the_bit() {
        let g = Lti2::hf(40.0, 400.0, 1e-3);
        let (mut a, mut b) = (g.clone(), g.clone());
        let mut pair = Lti2Pair::new(&g);
        let mut state = 0x9E37_79B9_7F4A_7C15_u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64 * 4.0 - 2.0
        };
        for k in 0..20_000 {
            let (ua, ub) = (next(), if k % 7 == 0 { 0.0 } else { next() });
            a.step_ramp(ua);
            b.step_ramp(ub);
            pair.step_ramp(ua, ub);
            let (sa, sb) = pair.states();
            assert_eq!(
                sa.map(f64::to_bits),
                a.state().map(f64::to_bits),
                "step {k}"
            );
            assert_eq!(
                sb.map(f64::to_bits),
                b.state().map(f64::to_bits),
                "step {k}"
            );
        }
        pair.reset();
        assert_eq!(pair.states(), ([0.0; 2], [0.0; 2]));
    }

    #[test]
    fn low_pass_is_exact() {
        let h = 1e-3;
        let w = 2.0 * std::f64::consts::PI * 30.0;
        let mut f = LowPass1::new(30.0, h);
        for k in 1..=200 {
            let y = f.step(1.0);
            let want = 1.0 - (-w * k as f64 * h).exp();
            assert!((y - want).abs() < 1e-14);
        }
        let mut f = LowPass1::new(30.0, h);
        for k in 1..=200 {
            let t = k as f64 * h;
            let y = f.step_ramp(t);
            let want = t - (1.0 - (-w * t).exp()) / w;
            assert!((y - want).abs() < 1e-14, "{y} {want}");
        }
    }

    #[test]
    fn phi1_is_accurate_at_both_ends() {
        assert_eq!(phi1(0.0), 1.0);
        assert!((phi1(1e-12) - (1.0 - 0.5e-12)).abs() < 1e-15);
        assert!((phi1(1e4) - 1e-4).abs() < 1e-19);
        assert!(phi1(1e300).is_finite());
        assert_eq!(phi2(0.0), 0.5);
        // Both branches agree where they meet.
        let (lo, hi) = (phi2(0.999_999e-3), phi2(1.000_001e-3));
        assert!((lo - hi).abs() < 1e-9, "{lo} {hi}");
        assert!((phi2(1e4) - 1e-8).abs() < 1e-20);
        assert!(phi2(1e300) >= 0.0 && phi2(1e300).is_finite());
        for x in [
            0.0, 1e-12, 1e-4, 0.999e-3, 1.001e-3, 2.7e-3, 0.01, 0.0624, 0.0626, 0.37, 5.0, 1e4,
            1e300,
        ] {
            let (a, p1, p2) = lag_weights(x);
            assert!((a - (-x).exp()).abs() <= 1e-16, "{x}");
            assert!((p1 - phi1(x)).abs() <= 1e-15 * phi1(x), "{x}");
            assert!(
                (p2 - phi2(x)).abs() <= 1e-12 * phi2(x) + 1e-300,
                "{x}: {p2} {}",
                phi2(x)
            );
        }
    }
}
