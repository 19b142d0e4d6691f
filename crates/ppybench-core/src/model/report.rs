//! What `ppybench model` reports, as data: the reductions (18) and (24) of an actuator, their
//! poles and zeros, the Bode rows of Fig. 6 and the separation ratio of Fig. 5. Front ends
//! print it (`commands::model`) or draw it (`report`); neither owns it.

use std::f64::consts::PI;

use nalgebra::Complex;
use serde_json::json;

use super::full::{bode_point, unwrap_degrees};
use super::reduced::separation_ratio;
use super::{full_tf, Actuator, SecondOrder, ThirdOrder};

/// Everything `ppybench model` reports, computed once.
pub struct ModelReport {
    pub actuator: Actuator,
    pub third: ThirdOrder,
    pub poles: [f64; 3],
    pub poles_numeric: [f64; 3],
    pub zeros: [f64; 2],
    /// Model (24) with displacement in mm.
    pub reduced_mm: SecondOrder,
}

impl ModelReport {
    pub fn new(actuator: Actuator) -> Self {
        let third = ThirdOrder::from_actuator(&actuator);
        ModelReport {
            actuator,
            third,
            poles: third.poles_closed_form(),
            poles_numeric: third.poles_numeric().map(|p| p.re),
            zeros: third.zeros(),
            reduced_mm: third.reduce().scaled(1e3),
        }
    }

    pub fn json(&self) -> serde_json::Value {
        let t = &self.third;
        let cm = self.actuator.cm;
        let r = &self.reduced_mm;
        json!({
            "a_prime": [t.a1, t.a2, t.a3],
            "b_prime_over_cm": [t.b1 / cm, t.b2 / cm, t.b3 / cm],
            "b_prime": [t.b1, t.b2, t.b3],
            "poles": self.poles,
            "zeros": self.zeros,
            "reduced": {"a1": r.a1, "a2": r.a2, "b1": r.b1, "b2": r.b2},
            "static_gain_mm_per_v": r.static_gain(),
            "static_gain_full_mm_per_v": self.actuator.static_gain_m_per_v() * 1e3,
            "cm": cm,
            "ratio_fig5": separation_ratio(&self.actuator),
        })
    }

    pub fn text(&self) -> String {
        let a = &self.actuator;
        let t = &self.third;
        let r = &self.reduced_mm;
        let mut s = String::new();
        s += &format!(
            "Actuator: D = {:.3e} m^2/s, h = {:.3e} m, R = {} ohm, delta = {:.3e} m, C = {:.3e} F\n",
            a.d, a.h, a.r, a.delta, a.c
        );
        s += &format!(
            "          C_m = {:.4e} m/C (displacement per transferred charge, eq. 15)\n\n",
            a.cm
        );
        s += "Third-order model (18): y/V = (b1' s^2 + b2' s + b3') / (s^3 + a1' s^2 + a2' s + a3')\n";
        s += &format!(
            "  a1' = {:.4e} 1/s      a2' = {:.4e} 1/s^2    a3' = {:.4e} 1/s^3\n",
            t.a1, t.a2, t.a3
        );
        s += &format!(
            "  b1' = {:.4} C_m      b2' = {:.4} C_m        b3' = {:.4} C_m\n",
            t.b1 / a.cm,
            t.b2 / a.cm,
            t.b3 / a.cm
        );
        s += &format!(
            "      = {:.4e} m/(V s)  = {:.4e} m/(V s^2)  = {:.4e} m/(V s^3)\n",
            t.b1, t.b2, t.b3
        );
        s += &format!(
            "  poles (19)-(21): p1 = {:.4}, p2 = {:.2}, p3 = {:.4} rad/s   (companion matrix: {:.4}, {:.2}, {:.4})\n",
            self.poles[0], self.poles[1], self.poles[2],
            self.poles_numeric[0], self.poles_numeric[1], self.poles_numeric[2]
        );
        s += &format!(
            "  zeros (22)-(23): z1 = {:.2}, z2 = {:.4} rad/s\n",
            self.zeros[0], self.zeros[1]
        );
        s += &format!(
            "  separation ratio min(|p2|,|z1|)/max(|p1|,|p3|,|z2|) (Fig. 5) = {:.1}\n\n",
            separation_ratio(a)
        );
        s += "Second-order model (24): y/V = (b1 s + b2) / (s^2 + a1 s + a2), y in mm\n";
        s += &format!(
            "  a1 = {:.5} 1/s   a2 = {:.5} 1/s^2   b1 = {:.5} mm/(V s)   b2 = {:.5} mm/(V s^2)\n",
            r.a1, r.a2, r.b1, r.b2
        );
        s += &format!(
            "  static gain = {:.4} mm/V (full model (16): {:.4} mm/V)\n",
            r.static_gain(),
            a.static_gain_m_per_v() * 1e3
        );
        s
    }
}

/// Log-spaced points from `lo` to `hi` inclusive.
pub fn log_space(lo: f64, hi: f64, n: usize) -> impl Iterator<Item = f64> {
    (0..n).map(move |i| lo * (hi / lo).powf(i as f64 / (n - 1) as f64))
}

/// Fig. 6 data: the Bode plots of (16), (18) and (24), phases unwrapped, magnitudes in dB re 1 mm/V.
pub fn bode_rows(report: &ModelReport, points: usize) -> Vec<[f64; 7]> {
    let freqs: Vec<f64> = log_space(1e-3, 1e3, points).collect();
    let reduced_m = report.reduced_mm.scaled(1e-3);
    let mut cols: [Vec<f64>; 6] = Default::default();
    for &f in &freqs {
        let s = Complex::new(0.0, 2.0 * PI * f);
        let responses = [
            full_tf(&report.actuator, s),
            report.third.tf(s),
            reduced_m.tf(s),
        ];
        for (k, g) in responses.iter().enumerate() {
            let (mag, phase) = bode_point(g * 1e3);
            cols[2 * k].push(mag);
            cols[2 * k + 1].push(phase);
        }
    }
    for k in 0..3 {
        unwrap_degrees(&mut cols[2 * k + 1]);
    }
    freqs
        .iter()
        .enumerate()
        .map(|(i, &f)| {
            [
                f, cols[0][i], cols[1][i], cols[2][i], cols[3][i], cols[4][i], cols[5][i],
            ]
        })
        .collect()
}

/// Fig. 5 data: the separation ratio for D from 1e-14 to 1e-9 m²/s.
pub fn ratio_rows(actuator: &Actuator, points: usize) -> Vec<[f64; 2]> {
    log_space(1e-14, 1e-9, points)
        .map(|d| [d, separation_ratio(&actuator.with_d(d))])
        .collect()
}
