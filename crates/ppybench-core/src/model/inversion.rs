//! From θ = (a1, a2, b1, b2) of model (24) back to the physics: the diffusion coefficient D
//! and the electromechanical gain C_m (and, optionally, the resistance R) of eq. (16), the
//! other parameters as the profile's actuator has them, with a residual that says how well
//! those parameters explain θ. Derivation, assumptions and measurements: `docs/observer.md`.
//!
//! Two ways (the first with a variant), measured against each other there:
//!
//! - [`Method::Band`] (the default): fit eq. (16)'s frequency response to θ's at the
//!   reference's frequencies ω_k, minimising Σ_k |G16(jω_k)/G24(jω_k; θ) − 1|². This compares
//!   like with like: an estimator identifies the actuator on the band its reference excites,
//!   not the (24) reduction of eq. (16) (whose static gain, 4.30 mm/V with Table I, is below
//!   eq. (16)'s 4.77; the estimator reads 4.7–4.9).
//! - [`Method::BandScaled`]: the same with eq. (16)'s response times a known factor per
//!   frequency, the describing function of the actuator's hysteresis ([`play_factors`]).
//! - [`Method::Coefficients`]: match θ coefficient by coefficient to the reduction
//!   (18) → (24) of the actuator, minimising Σ_i (θ_i(D, C_m)/θ̂_i − 1)².
//!
//! All are linear in C_m (every response and both numerator coefficients scale with it), so
//! C_m is solved in closed form for each trial (D, R): a one-dimensional search over log D (two
//! nested ones with R). The residual is the root-mean-square relative misfit at the optimum.

use std::f64::consts::PI;

use nalgebra::Complex;

use super::{full_tf, Actuator, SecondOrder, ThirdOrder};

type C64 = Complex<f64>;

/// The range searched for D, m²/s: the profile's range (`actuator.d_m2_per_s`).
pub const D_SEARCH: (f64, f64) = (1e-14, 1e-8);
/// The range searched for R, Ω: the profile's range (`actuator.r_ohm`).
pub const R_SEARCH: (f64, f64) = (0.1, 1e4);

/// How θ is compared with the physics.
#[derive(Debug, Clone, PartialEq)]
pub enum Method {
    /// Eq. (16)'s response against θ's at these angular frequencies, rad/s (0 for a step).
    Band(Vec<f64>),
    /// The same with eq. (16)'s response multiplied at each frequency by a known factor: the
    /// describing function of the actuator's hysteresis on the run's signal
    /// ([`play_factors`]).
    BandScaled(Vec<f64>, Vec<C64>),
    /// θ against the (18) → (24) reduction of the actuator, coefficient by coefficient.
    Coefficients,
}

/// What the inversion found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Inverted {
    /// D̂, m²/s.
    pub d: f64,
    /// Ĉ_m, m/C.
    pub cm: f64,
    /// R̂, Ω (the actuator's own R unless R is fitted).
    pub r: f64,
    /// Root-mean-square relative misfit at the optimum (0.01 = 1 %).
    pub residual: f64,
}

impl Inverted {
    /// The actuator `base` with the inverted parameters.
    pub fn actuator(&self, base: &Actuator) -> Actuator {
        Actuator {
            d: self.d,
            cm: self.cm,
            r: self.r,
            ..*base
        }
    }
}

/// The objective at one trial (D, R): the C_m that minimises the misfit, and the mean squared
/// relative misfit there. Both methods reduce to sums over terms u_i = model_i(C_m = 1)/θ̂_i
/// with misfit Σ w_i |C_m·u_i − 1|² (terms that do not scale with C_m enter as constants).
fn trial(
    method: &Method,
    g24: &[C64],
    theta: &[f64; 4],
    base: &Actuator,
    d: f64,
    r: f64,
) -> (f64, f64) {
    let unit = Actuator {
        d,
        r,
        cm: 1.0,
        ..*base
    };
    match method {
        Method::Band(omegas) | Method::BandScaled(omegas, _) => {
            let factor = |k: usize| match method {
                Method::BandScaled(_, f) => f.get(k).copied().unwrap_or(C64::new(1.0, 0.0)),
                _ => C64::new(1.0, 0.0),
            };
            // Σ|C u − 1|² = C²Σ|u|² − 2CΣRe u + n, minimised at C = ΣRe u / Σ|u|².
            let (mut su2, mut sre) = (0.0, 0.0);
            for (k, (&w, &g)) in omegas.iter().zip(g24).enumerate() {
                let u = full_tf(&unit, C64::new(0.0, w)) * factor(k) * 1e3 / g;
                su2 += u.norm_sqr();
                sre += u.re;
            }
            let n = omegas.len() as f64;
            if !(su2 > 0.0 && su2.is_finite()) {
                return (f64::NAN, f64::INFINITY);
            }
            let cm = sre / su2;
            let misfit = (cm * cm * su2 - 2.0 * cm * sre + n).max(0.0) / n;
            (cm, misfit)
        }
        Method::Coefficients => {
            let m = ThirdOrder::from_actuator(&unit).reduce().scaled(1e3);
            let fixed = (m.a1 / theta[0] - 1.0).powi(2) + (m.a2 / theta[1] - 1.0).powi(2);
            let (u1, u2) = (m.b1 / theta[2], m.b2 / theta[3]);
            let (su2, sre) = (u1 * u1 + u2 * u2, u1 + u2);
            if !(su2 > 0.0 && su2.is_finite() && fixed.is_finite()) {
                return (f64::NAN, f64::INFINITY);
            }
            let cm = sre / su2;
            let misfit = (fixed + (cm * cm * su2 - 2.0 * cm * sre + 2.0).max(0.0)) / 4.0;
            (cm, misfit)
        }
    }
}

/// Golden-section search for the minimum of `f` over [lo, hi] (a unimodal bracket), to a
/// width of `tol`. Returns (x, f(x)).
fn golden(mut lo: f64, mut hi: f64, tol: f64, f: &mut dyn FnMut(f64) -> f64) -> (f64, f64) {
    const INV_PHI: f64 = 0.618_033_988_749_894_8;
    let mut x1 = hi - INV_PHI * (hi - lo);
    let mut x2 = lo + INV_PHI * (hi - lo);
    let (mut f1, mut f2) = (f(x1), f(x2));
    while hi - lo > tol {
        if f1 <= f2 {
            hi = x2;
            x2 = x1;
            f2 = f1;
            x1 = hi - INV_PHI * (hi - lo);
            f1 = f(x1);
        } else {
            lo = x1;
            x1 = x2;
            f1 = f2;
            x2 = lo + INV_PHI * (hi - lo);
            f2 = f(x2);
        }
    }
    if f1 <= f2 {
        (x1, f1)
    } else {
        (x2, f2)
    }
}

/// The minimum of `f` over ln x in [ln lo, ln hi]: a scan of `points` then golden section on
/// the best point's neighbours, to `tol` in ln x. With `near`, first Newton's method from
/// there ([`newton_near`], the online observer's warm start).
fn search_log(
    lo: f64,
    hi: f64,
    near: Option<f64>,
    tol: f64,
    f: &mut dyn FnMut(f64) -> f64,
) -> (f64, f64) {
    let (llo, lhi) = (lo.ln(), hi.ln());
    let mut g = |l: f64| f(l.exp());
    if let Some(x) = near.filter(|x| x.is_finite() && *x > lo && *x < hi) {
        if let Some((l, v)) = newton_near(x.ln(), llo, lhi, tol, &mut g) {
            return (l.exp(), v);
        }
    }
    let points = 61;
    let step = (lhi - llo) / (points - 1) as f64;
    let (mut best, mut best_v) = (0usize, f64::INFINITY);
    for i in 0..points {
        let v = g(llo + step * i as f64);
        if v < best_v {
            (best, best_v) = (i, v);
        }
    }
    let a = llo + step * best.saturating_sub(1) as f64;
    let b = (llo + step * (best + 1) as f64).min(lhi);
    let (l, v) = golden(a, b, tol, &mut g);
    (l.exp(), v)
}

/// A Newton step under this (in ln x) ends the search (see [`newton_near`]).
const NEWTON_DONE: f64 = 1e-4;

/// Newton's method on ln x from `start` with derivatives by central differences: near the
/// last answer (the online observer's case) it converges in one or two steps of three
/// evaluations, where a golden-section search takes forty. None when it does not converge
/// within a few steps or leaves [lo, hi] or a neighbourhood of `start`: the caller then
/// searches the whole range.
fn newton_near(
    start: f64,
    lo: f64,
    hi: f64,
    tol: f64,
    g: &mut dyn FnMut(f64) -> f64,
) -> Option<(f64, f64)> {
    let h = 1e-4;
    let mut x = start;
    for _ in 0..8 {
        let (fm, f0, fp) = (g(x - h), g(x), g(x + h));
        let curvature = fp - 2.0 * f0 + fm;
        if !(curvature > 0.0 && curvature.is_finite()) {
            return None;
        }
        let raw = -0.5 * h * (fp - fm) / curvature;
        let step = raw.clamp(-0.1, 0.1);
        x += step;
        if !(x > lo && x < hi && (x - start).abs() < 0.5) {
            return None;
        }
        // Newton's error after an unclamped step is of the order of the step squared: a step
        // under NEWTON_DONE leaves less than ~1e-8 in ln x, and saves the step that would
        // only confirm it (the online observer's usual case: one step from the last answer).
        if step.abs() < tol.max(1e-7) || (step == raw && step.abs() < NEWTON_DONE) {
            return Some((x, g(x)));
        }
    }
    None
}

/// Newton's method on (ln D, ln R) together from the last answer `start`, with the gradient
/// and Hessian by differences (six evaluations a step): the online observer's case with
/// `fit_r`, where the nested search (a search in D for each trial R) takes 25–40 evaluations
/// for the one or two steps this takes. None when it does not converge within a few steps,
/// meets a Hessian that is not positive definite or leaves the box `lo`…`hi` or a
/// neighbourhood of `start`: the caller then does the nested search.
fn newton_near_2d(
    start: (f64, f64),
    lo: (f64, f64),
    hi: (f64, f64),
    g: &mut dyn FnMut(f64, f64) -> f64,
) -> Option<(f64, f64, f64)> {
    let h = 1e-4;
    let (mut x, mut y) = start;
    for _ in 0..8 {
        let f0 = g(x, y);
        let (fxp, fxm) = (g(x + h, y), g(x - h, y));
        let (fyp, fym) = (g(x, y + h), g(x, y - h));
        let fxy = g(x + h, y + h);
        let (gx, gy) = ((fxp - fxm) / (2.0 * h), (fyp - fym) / (2.0 * h));
        let hxx = (fxp - 2.0 * f0 + fxm) / (h * h);
        let hyy = (fyp - 2.0 * f0 + fym) / (h * h);
        let hxy = (fxy - fxp - fyp + f0) / (h * h);
        let det = hxx * hyy - hxy * hxy;
        if !(hxx > 0.0 && det > 0.0 && det.is_finite()) {
            return None;
        }
        let raw = (-(hyy * gx - hxy * gy) / det, -(hxx * gy - hxy * gx) / det);
        // At most 0.1 in ln x along the step's larger coordinate, as in one dimension.
        let scale = (0.1 / raw.0.abs().max(raw.1.abs())).min(1.0);
        let step = (raw.0 * scale, raw.1 * scale);
        (x, y) = (x + step.0, y + step.1);
        let inside = x > lo.0 && x < hi.0 && y > lo.1 && y < hi.1;
        if !(inside && (x - start.0).abs() < 0.5 && (y - start.1).abs() < 0.5) {
            return None;
        }
        if scale == 1.0 && step.0.abs().max(step.1.abs()) < NEWTON_DONE {
            return Some((x, y, g(x, y)));
        }
    }
    None
}

/// θ's response at `omegas`, mm/V (None when θ is not finite or its response vanishes).
fn reduced_response(theta: &[f64; 4], omegas: &[f64]) -> Option<Vec<C64>> {
    let m = SecondOrder::from_theta(*theta);
    let g: Vec<C64> = omegas.iter().map(|&w| m.tf(C64::new(0.0, w))).collect();
    g.iter()
        .all(|z| z.re.is_finite() && z.im.is_finite() && z.norm() > 0.0)
        .then_some(g)
}

/// D̂ and Ĉ_m (and R̂ with `fit_r`) of the actuator `base` whose model (24), in mm, is
/// `theta`; the other parameters as `base` has them. `start`: the last (D̂, R̂) found, for a
/// quicker search near it (the result is the same). None for a θ no physics can stand for
/// (non-finite, a vanishing response, a band without frequencies).
pub fn invert(
    theta: [f64; 4],
    base: &Actuator,
    method: &Method,
    fit_r: bool,
    start: Option<(f64, f64)>,
) -> Option<Inverted> {
    if !theta.iter().all(|x| x.is_finite() && *x != 0.0) {
        return None;
    }
    let g24 = match method {
        Method::Band(omegas) | Method::BandScaled(omegas, _) if omegas.is_empty() => return None,
        Method::Band(omegas) | Method::BandScaled(omegas, _) => reduced_response(&theta, omegas)?,
        Method::Coefficients => Vec::new(),
    };
    let tol = 1e-9;
    let near_d = start.map(|s| s.0);
    let joint = || {
        let (d, r) = start.filter(|&(d, r)| d > 0.0 && r > 0.0)?;
        let (lo, hi) = (
            (D_SEARCH.0.ln(), R_SEARCH.0.ln()),
            (D_SEARCH.1.ln(), R_SEARCH.1.ln()),
        );
        let (ld, lr, v) = newton_near_2d((d.ln(), r.ln()), lo, hi, &mut |ld, lr| {
            trial(method, &g24, &theta, base, ld.exp(), lr.exp()).1
        })?;
        Some((ld.exp(), lr.exp(), v))
    };
    let (d, r, misfit) = if let Some(found) = if fit_r { joint() } else { None } {
        found
    } else if fit_r {
        let mut best_d = near_d;
        let (r, _) = search_log(R_SEARCH.0, R_SEARCH.1, start.map(|s| s.1), tol, &mut |r| {
            let (d, v) = search_log(D_SEARCH.0, D_SEARCH.1, best_d, tol, &mut |d| {
                trial(method, &g24, &theta, base, d, r).1
            });
            best_d = Some(d);
            v
        });
        let (d, v) = search_log(D_SEARCH.0, D_SEARCH.1, best_d, tol, &mut |d| {
            trial(method, &g24, &theta, base, d, r).1
        });
        (d, r, v)
    } else {
        let (d, v) = search_log(D_SEARCH.0, D_SEARCH.1, near_d, tol, &mut |d| {
            trial(method, &g24, &theta, base, d, base.r).1
        });
        (d, base.r, v)
    };
    let (cm, _) = trial(method, &g24, &theta, base, d, r);
    (cm.is_finite() && cm > 0.0 && misfit.is_finite()).then_some(Inverted {
        d,
        cm,
        r,
        residual: misfit.sqrt(),
    })
}

/// The model (24), in mm, that matches eq. (16) of `p` exactly at `omegas` (rad/s, at least
/// two distinct ones; least squares with more): what an estimator converges to when its
/// reference excites those frequencies and the plant is eq. (16). From G·A = B at each ω:
/// −G·jω·a1 − G·a2 + jω·b1 + b2 = G·(jω)², linear in θ. None when the equations are singular.
pub fn band_theta(p: &Actuator, omegas: &[f64]) -> Option<[f64; 4]> {
    let rows = 2 * omegas.len();
    let mut a = nalgebra::DMatrix::<f64>::zeros(rows, 4);
    let mut rhs = nalgebra::DVector::<f64>::zeros(rows);
    for (k, &w) in omegas.iter().enumerate() {
        let s = C64::new(0.0, w);
        let g = full_tf(p, s) * 1e3;
        let cols = [-g * s, -g, s, C64::new(1.0, 0.0)];
        let b = g * s * s;
        for (j, c) in cols.iter().enumerate() {
            a[(2 * k, j)] = c.re;
            a[(2 * k + 1, j)] = c.im;
        }
        rhs[2 * k] = b.re;
        rhs[2 * k + 1] = b.im;
    }
    let theta = a.svd(true, true).solve(&rhs, 1e-14).ok()?;
    let theta = [theta[0], theta[1], theta[2], theta[3]];
    theta.iter().all(|x| x.is_finite()).then_some(theta)
}

/// The describing function, at each of `components`' angular frequencies, of the hysteresis
/// y = (1 − w)·x + w·play(x) (a play of half-width `play_mm`, as the simulated trilayer has it)
/// on the signal x(t) = Σ_k a_k·sin(ω_k t + φ_k), `components` = (ω_k, a_k mm, φ_k): the
/// output's Fourier coefficient at ω_k over the input's, over `periods` periods of the slowest
/// component after one to settle the play, at `step_s`. One play on the sum: its reversals
/// follow the fastest component, so the slow one is hardly delayed (a describing function per
/// component alone would overstate its lag). 1 where a component has no amplitude.
pub fn play_factors(
    components: &[(f64, f64, f64)],
    weight: f64,
    play_mm: f64,
    periods: f64,
    step_s: f64,
) -> Vec<C64> {
    let slowest = components
        .iter()
        .map(|c| c.0)
        .filter(|w| *w > 0.0)
        .fold(f64::INFINITY, f64::min);
    if !slowest.is_finite() || step_s.is_nan() || step_s <= 0.0 {
        return vec![C64::new(1.0, 0.0); components.len()];
    }
    let period = 2.0 * PI / slowest;
    // At most a few million steps however the arguments come.
    let steps = (((1.0 + periods) * period / step_s).ceil() as usize).min(4_000_000);
    let settle = (period / step_s).ceil() as usize;
    // e^{jω_k t}, turned on by a step's rotation (no sin or exp per step; the rounding it
    // gathers over a few million steps stays near 1e-10).
    let turn: Vec<C64> = components
        .iter()
        .map(|&(w, _, _)| C64::new(0.0, w * step_s).exp())
        .collect();
    let start: Vec<C64> = components
        .iter()
        .map(|&(_, a, phi)| C64::new(0.0, phi).exp() * a)
        .collect();
    let mut z = vec![C64::new(1.0, 0.0); components.len()];
    let x_now = |z: &[C64]| -> f64 { z.iter().zip(&start).map(|(z, s)| (z * s).im).sum() };
    let mut play = x_now(&z);
    let mut sums = vec![(C64::new(0.0, 0.0), C64::new(0.0, 0.0)); components.len()];
    for i in 0..steps {
        let x = x_now(&z);
        play = play.max(x - play_mm).min(x + play_mm);
        if i >= settle {
            let y = (1.0 - weight) * x + weight * play;
            for (sum, z) in sums.iter_mut().zip(&z) {
                let e = z.conj();
                sum.0 += e * y;
                sum.1 += e * x;
            }
        }
        for (z, t) in z.iter_mut().zip(&turn) {
            *z *= t;
        }
    }
    sums.iter()
        .map(|(out, inp)| {
            if inp.norm() > 0.0 {
                out / inp
            } else {
                C64::new(1.0, 0.0)
            }
        })
        .collect()
}

/// The angular frequencies of a sum of sines (and steps: ω = 0) with their amplitudes, the
/// same frequency once (amplitudes added).
pub fn spectrum(signal: &crate::signal::Signal) -> Vec<(f64, f64)> {
    let mut out: Vec<(f64, f64)> = Vec::new();
    for term in &signal.terms {
        let (w, amp) = match *term {
            crate::signal::Term::Step { amp } => (0.0, amp.abs()),
            crate::signal::Term::Sine { amp, freq_hz } => (2.0 * PI * freq_hz, amp.abs()),
        };
        match out.iter_mut().find(|(v, _)| *v == w) {
            Some(entry) => entry.1 += amp,
            None => out.push((w, amp)),
        }
    }
    out.retain(|&(_, a)| a > 0.0);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bands() -> [Vec<f64>; 2] {
        // Batch one's and batch two's frequencies, rad/s.
        [vec![PI, 0.2 * PI], vec![0.4 * PI, 0.1 * PI]]
    }

    fn grid() -> Vec<(f64, f64)> {
        let d0 = Actuator::table_one().d;
        let mut out = Vec::new();
        for d in [d0 / 10.0, d0 / 4.0, d0 / 2.0, d0, 1.5 * d0, 2.0 * d0] {
            for cm in [0.5, 0.8, 1.0, 1.2, 1.5] {
                out.push((d, cm));
            }
        }
        out
    }

    #[test]
    fn the_band_fit_recovers_d_and_cm_from_the_band_model() {
        let base = Actuator::table_one();
        for band in bands() {
            for (d, k) in grid() {
                let truth = Actuator {
                    d,
                    cm: base.cm * k,
                    ..base
                };
                let theta = band_theta(&truth, &band).unwrap();
                let method = Method::Band(band.clone());
                let got = invert(theta, &base, &method, false, None).unwrap();
                assert!((got.d / d - 1.0).abs() < 1e-3, "D {d:e} x{k}: {got:?}");
                assert!(
                    (got.cm / truth.cm - 1.0).abs() < 1e-3,
                    "C_m {d:e} x{k}: {got:?}"
                );
                assert!(got.residual < 1e-6, "{got:?}");
                // A warm start near the answer gives the same answer.
                let warm = invert(theta, &base, &method, false, Some((d * 1.1, base.r))).unwrap();
                assert!((warm.d / got.d - 1.0).abs() < 1e-6, "{warm:?} {got:?}");
            }
        }
    }

    #[test]
    fn coefficient_matching_recovers_d_and_cm_from_the_reduction() {
        let base = Actuator::table_one();
        for (d, k) in grid() {
            let truth = Actuator {
                d,
                cm: base.cm * k,
                ..base
            };
            let theta = ThirdOrder::from_actuator(&truth)
                .reduce()
                .scaled(1e3)
                .theta();
            let got = invert(theta, &base, &Method::Coefficients, false, None).unwrap();
            assert!((got.d / d - 1.0).abs() < 1e-3, "D {d:e} x{k}: {got:?}");
            assert!(
                (got.cm / truth.cm - 1.0).abs() < 1e-3,
                "C_m {d:e} x{k}: {got:?}"
            );
            assert!(got.residual < 1e-6, "{got:?}");
        }
    }

    #[test]
    fn r_is_recovered_too_when_asked() {
        let base = Actuator::table_one();
        let band = vec![PI, 0.2 * PI];
        let truth = Actuator {
            d: base.d / 3.0,
            cm: base.cm * 0.7,
            r: base.r * 1.6,
            ..base
        };
        let theta = band_theta(&truth, &band).unwrap();
        let method = Method::Band(band);
        let got = invert(theta, &base, &method, true, None).unwrap();
        assert!((got.d / truth.d - 1.0).abs() < 1e-3, "{got:?}");
        assert!((got.cm / truth.cm - 1.0).abs() < 1e-3, "{got:?}");
        assert!((got.r / truth.r - 1.0).abs() < 1e-3, "{got:?}");
        // From near the last answer (the online case: Newton in D and R together), the same.
        let start = Some((truth.d * 1.05, truth.r * 0.97));
        let warm = invert(theta, &base, &method, true, start).unwrap();
        for (a, b) in [(warm.d, got.d), (warm.cm, got.cm), (warm.r, got.r)] {
            assert!((a / b - 1.0).abs() < 1e-5, "{warm:?} against {got:?}");
        }
    }

    #[test]
    fn the_residual_flags_a_theta_the_physics_cannot_explain() {
        let base = Actuator::table_one();
        let band = vec![PI, 0.2 * PI];
        let mut theta = band_theta(&base, &band).unwrap();
        let method = Method::Band(band);
        let good = invert(theta, &base, &method, false, None).unwrap();
        // A pole of θ moved by half: no D and C_m give that response.
        theta[1] *= 1.5;
        let bad = invert(theta, &base, &method, false, None).unwrap();
        assert!(
            good.residual < 1e-6 && bad.residual > 0.05,
            "{good:?} {bad:?}"
        );
        assert!(invert([f64::NAN, 1.0, 1.0, 1.0], &base, &method, false, None).is_none());
        assert!(invert(theta, &base, &Method::Band(vec![]), false, None).is_none());
    }

    #[test]
    fn the_play_lags_a_lone_sine_as_its_describing_function_says() {
        // Backlash of half-width p on a sine of amplitude A: Im N = −(4p/πA)(1 − p/A).
        let (a, p, w) = (0.5, 0.01, 0.1);
        let n = play_factors(&[(PI, a, 0.0)], w, p, 20.0, 1e-4)[0];
        let im = -w * 4.0 * p / (PI * a) * (1.0 - p / a);
        assert!((n.im / im - 1.0).abs() < 0.01, "{n} against {im}");
        assert!(n.re < 1.0 && n.re > 1.0 - 0.01 * w, "{n}");
        // No play, no change.
        let one = play_factors(&[(PI, a, 0.0), (0.2 * PI, a, 0.3)], w, 0.0, 5.0, 1e-3);
        assert!(
            one.iter().all(|f| (f - C64::new(1.0, 0.0)).norm() < 1e-9),
            "{one:?}"
        );
    }

    #[test]
    fn the_spectrum_merges_equal_frequencies() {
        let s: crate::signal::Signal = "sine:0.5@0.5+sine:-0.2@0.5+step:0.1".parse().unwrap();
        assert_eq!(spectrum(&s), vec![(PI, 0.7), (0.0, 0.1)]);
    }
}
