//! The infinite-dimensional model, eq. (16), evaluated at complex s.

use nalgebra::Complex;

use super::Actuator;

type C64 = Complex<f64>;

/// e^z − 1 without cancellation for small |z|.
fn expm1(z: C64) -> C64 {
    let (x, y) = (z.re, z.im);
    let s = (0.5 * y).sin();
    C64::new(x.exp_m1() * y.cos() - 2.0 * s * s, x.exp() * y.sin())
}

/// tanh(q)/q, accurate from q = 0 to |q| → ∞ for Re q ≥ 0.
fn tanhc(q: C64) -> C64 {
    if q.norm() < 1e-4 {
        let q2 = q * q;
        return C64::new(1.0, 0.0) - q2 / 3.0 + q2 * q2 * (2.0 / 15.0);
    }
    // tanh q = −expm1(−2q)/(1 + e^{−2q}); e^{−2q} never overflows for Re q ≥ 0.
    let e = expm1(-2.0 * q);
    -e / (e + 2.0) / q
}

/// y(s)/V(s) of eq. (16) in m/V.
///
/// Written as C_m / (sR + 1/(C(1 + (h/δ)·tanhc(h√(s/D))))) so that neither s → 0 nor D → 0
/// divides small by small: √D/(δ√s)·tanh(h√(s/D)) = (h/δ)·tanh(q)/q with q = h√(s/D).
pub fn full_tf(p: &Actuator, s: C64) -> C64 {
    let q = (s / p.d).sqrt() * p.h;
    let x = tanhc(q) * (p.h / p.delta);
    let bulk = (x + 1.0) * p.c;
    C64::new(p.cm, 0.0) / (s * p.r + bulk.inv())
}

/// The series (17) truncated after `terms` branches, in m/V (for checking (16) against (17)).
pub fn series_tf(p: &Actuator, s: C64, terms: usize) -> C64 {
    let pole = p.diffusion_rate();
    let sum: C64 = (0..terms)
        .map(|n| {
            let k = (2 * n + 1) as f64;
            (s + pole * k * k).inv()
        })
        .sum();
    let bulk = (sum * (2.0 * p.d / (p.h * p.delta)) + 1.0) * p.c;
    C64::new(p.cm, 0.0) / (s * p.r + bulk.inv())
}

/// Gain (dB) and phase (degrees) of a frequency response value.
pub fn bode_point(g: C64) -> (f64, f64) {
    (20.0 * g.norm().log10(), g.arg().to_degrees())
}

/// Unwrap a phase sequence in degrees in place (no jump over 180° between neighbours).
pub fn unwrap_degrees(phases: &mut [f64]) {
    let mut offset = 0.0;
    for i in 1..phases.len() {
        let raw = phases[i] + offset;
        let step = raw - phases[i - 1];
        let turns = (step / 360.0).round();
        offset -= turns * 360.0;
        phases[i] = raw - turns * 360.0;
    }
}
