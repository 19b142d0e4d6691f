//! Eq. (17) as an RC network: series R, double-layer capacitor, and diffusion branches
//! n = 0…N−1, each R_b in series with C_n. The tail n ≥ N is lumped into the double-layer
//! capacitor so that the static gain stays exactly C_m·C·(1 + h/δ).

use std::f64::consts::PI;

use nalgebra::Complex;

use super::{full_tf, Actuator};

type C64 = Complex<f64>;

/// The network's element values for one diffusion coefficient.
#[derive(Debug, Clone, PartialEq)]
pub struct Network {
    /// Series resistance R, Ω.
    pub r: f64,
    /// Double-layer capacitance with the lumped tail, F.
    pub c_dl: f64,
    /// Branch resistance R_b = hδ/(2DC), Ω (the same for every branch).
    pub r_b: f64,
    /// Branch capacitances C_n = 8hC/(π²(2n+1)²δ), F.
    pub c_n: Vec<f64>,
    /// Displacement per charge, m/C.
    pub cm: f64,
}

impl Network {
    /// The network with `branches` explicit diffusion branches.
    pub fn new(p: &Actuator, branches: usize) -> Self {
        let bulk = p.h * p.c / p.delta;
        let c_n: Vec<f64> = (0..branches)
            .map(|n| {
                let k = (2 * n + 1) as f64;
                8.0 * bulk / (PI * PI * k * k)
            })
            .collect();
        let tail = (bulk - c_n.iter().sum::<f64>()).max(0.0);
        Network {
            r: p.r,
            c_dl: p.c + tail,
            r_b: p.h * p.delta / (2.0 * p.d * p.c),
            c_n,
            cm: p.cm,
        }
    }

    pub fn branches(&self) -> usize {
        self.c_n.len()
    }

    /// y/V of the network at complex s, m/V.
    pub fn tf(&self, s: C64) -> C64 {
        let parallel: C64 = self
            .c_n
            .iter()
            .map(|&c| s * c / (s * (self.r_b * c) + 1.0))
            .sum::<C64>()
            + s * self.c_dl;
        // Q/V = Y/s with Y = 1/(R + 1/Y_p); written to stay finite at s = 0.
        let q_over_v = C64::new(1.0, 0.0) / (s * self.r + s / parallel);
        let q_over_v = if s.norm() == 0.0 {
            C64::new(self.c_dl + self.c_n.iter().sum::<f64>(), 0.0)
        } else {
            q_over_v
        };
        q_over_v * self.cm
    }

    /// Static gain, m/V.
    pub fn static_gain(&self) -> f64 {
        self.cm * (self.c_dl + self.c_n.iter().sum::<f64>())
    }
}

/// Worst relative deviation |G_net − G_16| / |G_16| on a log grid from `f_lo` to `f_hi` Hz.
pub fn max_relative_error(p: &Actuator, net: &Network, f_lo: f64, f_hi: f64) -> f64 {
    let points = 120;
    (0..=points)
        .map(|i| {
            let f = f_lo * (f_hi / f_lo).powf(i as f64 / points as f64);
            let s = C64::new(0.0, 2.0 * PI * f);
            let exact = full_tf(p, s);
            (net.tf(s) - exact).norm() / exact.norm()
        })
        .fold(0.0, f64::max)
}

/// The fewest branches (at most `max_branches`) whose response stays within `tolerance`
/// (relative) of eq. (16) from `f_lo` to `f_hi` Hz. Bisection: the error falls with N.
pub fn choose_branches(
    p: &Actuator,
    f_lo: f64,
    f_hi: f64,
    tolerance: f64,
    max_branches: usize,
) -> usize {
    let fits = |n: usize| max_relative_error(p, &Network::new(p, n), f_lo, f_hi) <= tolerance;
    if fits(1) {
        return 1;
    }
    let (mut lo, mut hi) = (1, max_branches.max(2));
    if !fits(hi) {
        return hi;
    }
    while hi - lo > 1 {
        let mid = (lo + hi) / 2;
        if fits(mid) {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    hi
}
