//! Model reduction (Section III): the third-order model (18) and the second-order model (24).

use std::f64::consts::PI;

use nalgebra::{Complex, Matrix3};
use serde::{Deserialize, Serialize};

use super::Actuator;

type C64 = Complex<f64>;

/// y/V = (b1' s² + b2' s + b3') / (s³ + a1' s² + a2' s + a3'), SI units (m/V).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThirdOrder {
    pub a1: f64,
    pub a2: f64,
    pub a3: f64,
    pub b1: f64,
    pub b2: f64,
    pub b3: f64,
}

impl ThirdOrder {
    /// The coefficient formulas under eq. (18): the series (17) kept for n = 0, 1.
    pub fn from_actuator(p: &Actuator) -> Self {
        let (d, h, r, delta, c, cm) = (p.d, p.h, p.r, p.delta, p.c, p.cm);
        let pi2 = PI * PI;
        let pi4 = pi2 * pi2;
        let rc = r * c;
        let h2 = h * h;
        let k1 = 4.0 * d / (h * delta) + 5.0 * pi2 * d / (2.0 * h2);
        let k2 = 5.0 * pi2 * d * d / (h2 * h * delta) + 9.0 * pi4 * d * d / (16.0 * h2 * h2);
        let k3 = 9.0 * pi4 * d * d / (16.0 * h2 * h2);
        ThirdOrder {
            a1: k1 + 1.0 / rc,
            a2: k2 + 5.0 * pi2 * d / (2.0 * h2 * rc),
            a3: k3 / rc,
            b1: cm / r,
            b2: cm * k1 / r,
            b3: cm * k2 / r,
        }
    }

    /// Poles by the trigonometric formulas (19)–(21), in the paper's order p1, p2, p3.
    /// Exact for three real roots; loses digits on the small poles when D is tiny (use
    /// [`ThirdOrder::poles_numeric`] there).
    pub fn poles_closed_form(&self) -> [f64; 3] {
        let a1 = self.a1;
        let q = (3.0 * self.a2 - a1 * a1) / 9.0;
        let p = (9.0 * a1 * self.a2 - 27.0 * self.a3 - 2.0 * a1 * a1 * a1) / 54.0;
        let theta = (p / (-q * q * q).sqrt()).clamp(-1.0, 1.0).acos();
        let r = 2.0 * (-q).sqrt();
        [0.0, 2.0, 4.0].map(|k| r * ((theta + k * PI) / 3.0).cos() - a1 / 3.0)
    }

    /// Poles as the eigenvalues of the companion matrix, polished by Newton's method on the
    /// polynomial (the small poles then keep full relative precision), in the order of (19)–(21).
    pub fn poles_numeric(&self) -> [C64; 3] {
        let companion = Matrix3::new(
            -self.a1, -self.a2, -self.a3, //
            1.0, 0.0, 0.0, //
            0.0, 1.0, 0.0,
        );
        let eig = companion.complex_eigenvalues();
        let mut roots = [eig[0], eig[1], eig[2]].map(|z| self.polish(z));
        // The paper's order: p1 the slow diffusion pole, p2 the far pole, p3 between.
        roots.sort_by(|x, y| y.re.total_cmp(&x.re));
        [roots[0], roots[2], roots[1]]
    }

    fn polish(&self, mut z: C64) -> C64 {
        for _ in 0..8 {
            let f = ((z + self.a1) * z + self.a2) * z + self.a3;
            let df = (z * 3.0 + 2.0 * self.a1) * z + self.a2;
            if df.norm() == 0.0 {
                break;
            }
            let step = f / df;
            z -= step;
            if step.norm() <= 1e-15 * z.norm() {
                break;
            }
        }
        z
    }

    /// Zeros (22) and (23): z1 the far one, z2 the near one. z2 is computed as
    /// 2b3'/(−b2' − √Δ), algebraically equal to (23) but free of its cancellation.
    pub fn zeros(&self) -> [f64; 2] {
        let disc = (self.b2 * self.b2 - 4.0 * self.b1 * self.b3)
            .max(0.0)
            .sqrt();
        let z1 = (-self.b2 - disc) / (2.0 * self.b1);
        let z2 = 2.0 * self.b3 / (-self.b2 - disc);
        [z1, z2]
    }

    /// Static gain b3'/a3', m/V.
    pub fn static_gain(&self) -> f64 {
        self.b3 / self.a3
    }

    /// Frequency response at complex s, m/V.
    pub fn tf(&self, s: C64) -> C64 {
        let num = (s * self.b1 + self.b2) * s + self.b3;
        let den = ((s + self.a1) * s + self.a2) * s + self.a3;
        num / den
    }

    /// The second-order model (24): drop the far pole p2 and the far zero z1, keep b3'/a3'.
    pub fn reduce(&self) -> SecondOrder {
        let p = self.poles_numeric();
        let (p1, p3) = (p[0].re, p[2].re);
        let z2 = self.zeros()[1];
        let a2 = p1 * p3;
        let b2 = self.static_gain() * a2;
        SecondOrder {
            a1: -(p1 + p3),
            a2,
            b1: b2 / -z2,
            b2,
        }
    }
}

/// The physical range of each component of θ = (a1, a2, b1, b2) of model (24), y in mm: name,
/// lowest, highest, unit. Model (24) of every actuator within the profile's ranges
/// ([`crate::model::ActuatorConfig`]) lies inside, with a margin of at least ten on each side
/// (over 20 000 actuators drawn from the ranges: a1 1.2e-7 … 2.5e5, a2 1.3e-16 … 5.5e9, b1
/// 4e-15 … 1e5, b2 4.9e-22 … 1.2e10; `tests/integration/properties.rs` draws them and checks it); a θ
/// outside belongs to no actuator a profile can describe. θ files and identifications are
/// checked against it.
pub const THETA_RANGES: [(&str, f64, f64, &str); 4] = [
    ("a1", 1e-8, 1e7, "1/s"),
    ("a2", 1e-17, 1e11, "1/s²"),
    ("b1", 1e-16, 1e7, "mm/(V s)"),
    ("b2", 1e-23, 1e12, "mm/(V s²)"),
];

/// The first component of θ outside [`THETA_RANGES`]: its index and why.
pub fn theta_out_of_range(theta: [f64; 4]) -> Option<(usize, String)> {
    THETA_RANGES
        .iter()
        .zip(theta)
        .enumerate()
        .find(|(_, ((_, lo, hi, _), v))| !(v >= lo && v <= hi))
        .map(|(i, ((name, lo, hi, unit), v))| {
            (
                i,
                format!(
                    "{name} must be within {} (got {})",
                    crate::config::range_text(*lo, *hi, unit),
                    crate::config::short(v)
                ),
            )
        })
}

/// y/V = (b1 s + b2)/(s² + a1 s + a2): eq. (24), the model the controller is built on.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SecondOrder {
    pub a1: f64,
    pub a2: f64,
    pub b1: f64,
    pub b2: f64,
}

impl SecondOrder {
    pub fn from_theta(theta: [f64; 4]) -> Self {
        SecondOrder {
            a1: theta[0],
            a2: theta[1],
            b1: theta[2],
            b2: theta[3],
        }
    }

    pub fn theta(&self) -> [f64; 4] {
        [self.a1, self.a2, self.b1, self.b2]
    }

    /// The same model with its output in other units (e.g. 1000 for m → mm).
    pub fn scaled(&self, k: f64) -> Self {
        SecondOrder {
            b1: self.b1 * k,
            b2: self.b2 * k,
            ..*self
        }
    }

    /// The two poles (roots of s² + a1 s + a2); complex when a1² < 4a2.
    pub fn poles(&self) -> [C64; 2] {
        let disc = self.a1 * self.a1 - 4.0 * self.a2;
        if disc >= 0.0 {
            let root = disc.sqrt();
            // Stable quadratic formula: the larger root first, the smaller from the product.
            let big = -(self.a1 + root.copysign(self.a1)) / 2.0;
            let small = if big != 0.0 { self.a2 / big } else { 0.0 };
            let (near, far) = if small.abs() <= big.abs() {
                (small, big)
            } else {
                (big, small)
            };
            [C64::new(near, 0.0), C64::new(far, 0.0)]
        } else {
            let im = (-disc).sqrt() / 2.0;
            [C64::new(-self.a1 / 2.0, im), C64::new(-self.a1 / 2.0, -im)]
        }
    }

    /// The zero −b2/b1.
    pub fn zero(&self) -> f64 {
        -self.b2 / self.b1
    }

    /// Static gain b2/a2.
    pub fn static_gain(&self) -> f64 {
        self.b2 / self.a2
    }

    pub fn tf(&self, s: C64) -> C64 {
        (s * self.b1 + self.b2) / ((s + self.a1) * s + self.a2)
    }
}

/// The ratio plotted in the paper's Fig. 5: min(|p2|, |z1|) / max(|p1|, |p3|, |z2|).
pub fn separation_ratio(p: &Actuator) -> f64 {
    let third = ThirdOrder::from_actuator(p);
    let poles = third.poles_numeric();
    let zeros = third.zeros();
    let far = poles[1].norm().min(zeros[0].abs());
    let near = poles[0].norm().max(poles[2].norm()).max(zeros[1].abs());
    far / near
}
