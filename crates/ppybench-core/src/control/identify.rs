//! Identification of θ = (a1, a2, b1, b2) of (24) from a recorded open-loop excitation, and the
//! theta file the fixed model-following controller reads.
//!
//! Two stages, both on the same data:
//! 1. Least squares on the filtered regressors of the adaptive loop (z = φᵀθ, eq. 28), over
//!    all samples after the filters' start-up — linear, no initial guess needed.
//! 2. Output-error refinement (Levenberg–Marquardt on the simulated output of (24) driven by the
//!    recorded voltage). Stage 1 is biased by measurement noise and weights the data through
//!    H_f; stage 2 minimises what the fit reports — the simulation error — and is unbiased
//!    for white sensor noise. It is kept only when it lowers that error.
//!
//! The first sample is taken as the rest position: y is identified relative to it.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{bail, Context, Result};
use nalgebra::{Matrix4, Vector4};

use serde::{Deserialize, Serialize};

use super::estimator::{EstimatorConfig, Regressor};
use super::filters::{LowPass1, Lti2};
use crate::config::{in_range, invalid, Invalid};
use crate::model::{theta_out_of_range, SecondOrder};
use crate::signal::Signal;

/// The result of an identification.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Identified {
    /// (a1, a2, b1, b2) of (24): 1/s, 1/s², mm/(V·s), mm/(V·s²).
    pub theta: [f64; 4],
    /// 100·(1 − ‖y − ŷ‖/‖y − ȳ‖) with ŷ the simulated output of the model, %.
    pub fit_percent: f64,
    /// b2/a2, mm/V.
    pub static_gain_mm_per_v: f64,
    /// Samples recorded.
    pub samples: u64,
}

/// Collects (voltage applied, output) pairs; [`Identifier::finish`] estimates θ.
#[derive(Debug, Clone)]
pub struct Identifier {
    h: f64,
    output_filter_hz: Option<f64>,
    regressor: Regressor,
    /// Normal equations Σφφᵀ, Σφz of stage 1.
    rr: Matrix4<f64>,
    rz: Vector4<f64>,
    /// Samples before this index are the filters' start-up (excluded from both costs).
    settle: usize,
    theta_min: f64,
    theta_max: f64,
    y0: Option<f64>,
    v: Vec<f64>,
    y: Vec<f64>,
}

impl Identifier {
    /// λ1, λ2 (H_f) and the bounds [m, M] come from the estimator settings; h > 0 s.
    /// For a raw (unfiltered) y; see [`Identifier::with_output_filter`].
    pub fn new(cfg: &EstimatorConfig, h: f64) -> Identifier {
        Identifier::with_output_filter(cfg, h, None)
    }

    /// As [`Identifier::new`], for a y that went through a first-order low-pass at
    /// `output_filter_hz` (as [`LowPass1::step_ramp`] does it: exact for a sampled continuous
    /// y): V is filtered the same way, so θ is the plant's. The output-error stage compares y
    /// with the model's output through that filter too.
    pub fn with_output_filter(
        cfg: &EstimatorConfig,
        h: f64,
        output_filter_hz: Option<f64>,
    ) -> Identifier {
        // The slowest pole of H_f sets how long its zero initial state is felt: e^{−10}.
        let (l1, l2) = (cfg.lambda1, cfg.lambda2);
        let disc = l1 * l1 - 4.0 * l2;
        let slowest = if disc > 0.0 {
            // Smaller root magnitude, computed without cancellation.
            2.0 * l2 / (l1 + disc.sqrt())
        } else {
            l1 / 2.0
        };
        let settle_s = 10.0 / slowest;
        Identifier {
            h,
            regressor: Regressor::new(l1, l2, h, output_filter_hz),
            output_filter_hz,
            rr: Matrix4::zeros(),
            rz: Vector4::zeros(),
            settle: (settle_s / h).ceil() as usize,
            theta_min: cfg.theta_min,
            theta_max: cfg.theta_max,
            y0: None,
            v: Vec::new(),
            y: Vec::new(),
        }
    }

    /// One sample: `y` (mm) measured at the end of a step over which `v_applied` (V) was held
    /// (the convention of `ControlInput`). Non-finite samples are refused.
    pub fn push(&mut self, v_applied: f64, y: f64) -> Result<()> {
        if !(v_applied.is_finite() && y.is_finite()) {
            bail!(
                "identification sample {} is not finite (V = {v_applied}, y = {y})",
                self.v.len()
            );
        }
        let y0 = *self.y0.get_or_insert(y);
        let y = y - y0;
        let (phi, z) = self.regressor.push(v_applied, y);
        if self.v.len() >= self.settle {
            let phi = Vector4::from(phi);
            self.rr += phi * phi.transpose();
            self.rz += phi * z;
        }
        self.v.push(v_applied);
        self.y.push(y);
        Ok(())
    }

    pub fn samples(&self) -> u64 {
        self.v.len() as u64
    }

    /// The shortest excitation [`Identifier::finish`] can fit, s: the filters' settling
    /// (their zero initial state felt for 10 time constants of the slowest pole) and 1000
    /// samples after it.
    pub fn min_duration_s(&self) -> f64 {
        (self.settle + 1000) as f64 * self.h
    }

    /// The least-squares then output-error estimate.
    pub fn finish(&self) -> Result<Identified> {
        let n = self.v.len();
        let settle_s = self.settle as f64 * self.h;
        if n < self.settle + 1000 {
            bail!(
                "identification needs at least {:.1} s of data ({} samples at h = {} s): got {n} samples",
                settle_s + 1000.0 * self.h,
                self.settle + 1000,
                self.h
            );
        }
        let ls = self.least_squares()?;
        let clamp = |t: [f64; 4]| t.map(|x| x.clamp(self.theta_min, self.theta_max));
        let mut best = clamp(ls);
        let mut best_cost = self.sim_cost(best);
        let refined = self.output_error(best, best_cost);
        if refined.1 < best_cost {
            (best, best_cost) = refined;
        }
        if !best_cost.is_finite() {
            bail!("identification failed: the identified model's output is not finite");
        }
        let ybar = self.y[self.settle..].iter().sum::<f64>() / (n - self.settle) as f64;
        let spread: f64 = self.y[self.settle..]
            .iter()
            .map(|y| (y - ybar).powi(2))
            .sum();
        if spread <= 0.0 {
            bail!("identification failed: the output did not move (was the plant excited?)");
        }
        // The projection bounds may be wider than any actuator: a θ no θ file would take back.
        if let Some((_, msg)) = theta_out_of_range(best) {
            bail!(
                "identification failed: the fitted {msg}; no actuator within the profile ranges \
                 has this θ (was the plant excited, is controller.estimator.theta_min/theta_max \
                 too wide?)"
            );
        }
        let model = SecondOrder::from_theta(best);
        Ok(Identified {
            theta: best,
            fit_percent: 100.0 * (1.0 - (best_cost / spread).sqrt()),
            static_gain_mm_per_v: model.static_gain(),
            samples: n as u64,
        })
    }

    fn least_squares(&self) -> Result<[f64; 4]> {
        // Scale to unit diagonal so the conditioning test reads the data, not the units.
        let d: Vector4<f64> = self.rr.diagonal().map(|x| x.sqrt());
        if d.iter().any(|x| !(x.is_finite() && *x > 0.0)) {
            bail!("identification failed: the input did not excite the plant (a regressor stayed zero)");
        }
        let scaled = Matrix4::from_fn(|i, j| self.rr[(i, j)] / (d[i] * d[j]));
        let eig = scaled.symmetric_eigenvalues();
        let (lo, hi) = (eig.min(), eig.max());
        // (NaN fails this too.)
        if lo.is_nan() || lo <= 1e-10 * hi {
            bail!(
                "identification failed: the input is not rich enough to identify 4 parameters \
                 (normal matrix conditioned {:.1e}); use at least two sine frequencies",
                hi / lo.max(f64::MIN_POSITIVE)
            );
        }
        let chol = scaled
            .cholesky()
            .context("identification failed: the normal equations are not positive definite")?;
        let sol = chol.solve(&self.rz.component_div(&d)).component_div(&d);
        Ok([sol[0], sol[1], sol[2], sol[3]])
    }

    /// Σ(y − ŷ)² after the start-up, ŷ the exact-ZOH output of (24) from rest.
    fn sim_cost(&self, theta: [f64; 4]) -> f64 {
        let [a1, a2, b1, b2] = theta;
        let mut g = Lti2::new([b1, b2], [a1, a2], self.h);
        let mut lp = self.output_filter();
        let mut cost = 0.0;
        for (k, (&v, &y)) in self.v.iter().zip(&self.y).enumerate() {
            let yhat = g.step(v);
            let yhat = lp.as_mut().map_or(yhat, |f| f.step_ramp(yhat));
            if k >= self.settle {
                cost += (y - yhat).powi(2);
            }
        }
        cost
    }

    fn output_filter(&self) -> Option<LowPass1> {
        self.output_filter_hz.map(|hz| LowPass1::new(hz, self.h))
    }

    /// Levenberg–Marquardt on the simulation error, from `theta` with cost `cost`.
    fn output_error(&self, mut theta: [f64; 4], mut cost: f64) -> ([f64; 4], f64) {
        let mut mu = 1e-3;
        for _ in 0..50 {
            let (jtj, jtr) = self.jacobian(theta);
            let mut improved = false;
            for _ in 0..12 {
                let mut a = jtj;
                for i in 0..4 {
                    a[(i, i)] += mu * jtj[(i, i)].max(f64::MIN_POSITIVE);
                }
                let Some(chol) = a.cholesky() else {
                    mu *= 10.0;
                    continue;
                };
                let step = chol.solve(&jtr);
                let trial: [f64; 4] = std::array::from_fn(|i| {
                    (theta[i] + step[i]).clamp(self.theta_min, self.theta_max)
                });
                let c = self.sim_cost(trial);
                if c < cost {
                    let rel = (cost - c) / cost;
                    theta = trial;
                    cost = c;
                    mu = (mu * 0.3).max(1e-12);
                    improved = rel > 1e-12;
                    break;
                }
                mu *= 10.0;
            }
            if !improved {
                break;
            }
        }
        (theta, cost)
    }

    /// JᵀJ and Jᵀr of the simulation residual r = y − ŷ with respect to θ:
    /// ∂ŷ/∂b1 = (s/A)[V], ∂ŷ/∂b2 = (1/A)[V], ∂ŷ/∂a1 = −(s/A)[ŷ], ∂ŷ/∂a2 = −(1/A)[ŷ].
    fn jacobian(&self, theta: [f64; 4]) -> (Matrix4<f64>, Vector4<f64>) {
        let [a1, a2, b1, b2] = theta;
        let mut gv = Lti2::new([b1, b2], [a1, a2], self.h);
        let mut gy = Lti2::new([0.0, 1.0], [a1, a2], self.h);
        // With an output filter L the residual is y − L[ŷ] and each sensitivity goes through L.
        let mut lps: Option<[LowPass1; 5]> = self
            .output_filter()
            .map(|f| std::array::from_fn(|_| f.clone()));
        let mut jtj = Matrix4::zeros();
        let mut jtr = Vector4::zeros();
        for (k, (&v, &y)) in self.v.iter().zip(&self.y).enumerate() {
            let yhat = gv.step(v);
            gy.step_ramp(yhat);
            let [xv1, xv2] = gv.state();
            let [xy1, xy2] = gy.state();
            let mut j = [-xy2, -xy1, xv2, xv1];
            let mut out = yhat;
            if let Some(f) = &mut lps {
                for (ji, fi) in j.iter_mut().zip(f.iter_mut()) {
                    *ji = fi.step_ramp(*ji);
                }
                out = f[4].step_ramp(yhat);
            }
            if k >= self.settle {
                let j = Vector4::from(j);
                jtj += j * j.transpose();
                jtr += j * (y - out);
            }
        }
        (jtj, jtr)
    }
}

/// How every θ file [`theta_file_text`] makes begins: what tells one from other TOML files
/// (an existing θ file may be replaced by a new one, other files never).
pub const THETA_FILE_MARK: &str = "# ppybench identified model (24)";

/// The text of a θ file: `a1 = …` … `b2 = …` (TOML) after a `#` comment header,
/// `header_comment` (one or more lines, e.g. how and when it was obtained) and the fit. The
/// edge writes it (through its output layer); [`read_theta_file`] reads it back exactly.
pub fn theta_file_text(id: &Identified, header_comment: &str) -> String {
    let mut text = String::from(THETA_FILE_MARK);
    text.push_str(": y/V = (b1 s + b2)/(s^2 + a1 s + a2), y in mm, V in volts\n");
    for line in header_comment.lines() {
        let _ = writeln!(text, "# {line}");
    }
    let _ = writeln!(
        text,
        "# fit {:.2} % (simulated output), static gain b2/a2 = {:.6} mm/V, {} samples",
        id.fit_percent, id.static_gain_mm_per_v, id.samples
    );
    // `{:?}` is the shortest text that reads back to the same f64: the round trip is exact.
    let [a1, a2, b1, b2] = id.theta;
    let _ = writeln!(text, "a1 = {a1:?}   # 1/s");
    let _ = writeln!(text, "a2 = {a2:?}   # 1/s^2");
    let _ = writeln!(text, "b1 = {b1:?}   # mm/(V s)");
    let _ = writeln!(text, "b2 = {b2:?}   # mm/(V s^2)");
    text
}

/// Read θ = (a1, a2, b1, b2) from a theta file. Errors name the file, the line and the field;
/// every component must lie within its physical range ([`crate::model::THETA_RANGES`]).
pub fn read_theta_file(path: &Path) -> Result<[f64; 4]> {
    let name = path.display();
    let text =
        crate::config::read_text(path).with_context(|| format!("cannot read theta file {name}"))?;
    let model: SecondOrder = toml::from_str(&text).map_err(|e| match e.span() {
        Some(span) => {
            let line = text[..span.start.min(text.len())].matches('\n').count() + 1;
            anyhow::anyhow!("{name}:{line}: {}", e.message().trim())
        }
        None => anyhow::anyhow!("{name}: {}", e.message().trim()),
    })?;
    let theta = model.theta();
    if let Some((i, msg)) = theta_out_of_range(theta) {
        let field = ["a1", "a2", "b1", "b2"][i];
        let line = text
            .lines()
            .position(|l| l.split_once('=').is_some_and(|(k, _)| k.trim() == field))
            .map(|i| i + 1)
            .unwrap_or(1);
        bail!("{name}:{line}: {msg} (no actuator within the profile ranges has this θ)");
    }
    Ok(theta)
}

/// The identification run made before a fixed-model-following run (and by `identify`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IdentifyConfig {
    /// Length of the excitation, s, 1 … 86400.
    pub duration_s: f64,
    /// Exciting input, a signal SPEC in volts: peak (sum of amplitudes) at most 10 V,
    /// frequencies at most 1000 Hz.
    pub input: String,
}

impl Default for IdentifyConfig {
    fn default() -> Self {
        IdentifyConfig {
            duration_s: 120.0,
            // Four sines across the band the references use (0.05–0.5 Hz), 0.8 V peak: six
            // common periods of 20 s in 120 s. On the full model (16) this gives the static gain
            // within 0.2 % and a fixed model-following e_a about half that of an input with
            // 0.7 and 2 Hz terms on batch two, as good on batch one.
            input: "sine:0.2@0.05+sine:0.2@0.1+sine:0.2@0.25+sine:0.2@0.5".into(),
        }
    }
}

impl IdentifyConfig {
    /// A duration within 1 s … 24 h and an input SPEC that parses, within 10 V and 1 kHz.
    pub fn validate(&self) -> Result<(), Invalid> {
        in_range("duration_s", self.duration_s, 1.0, 86_400.0, "s")?;
        self.input
            .parse::<Signal>()
            .map_err(|err| invalid("input", err))?
            .check_range(10.0, "V", 1000.0)
            .map_err(|err| invalid("input", err))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TRUTH: [f64; 4] = [4.21948, 1.45959, 1.83349, 5.01834];

    fn recorded() -> Identifier {
        let h = 1e-3;
        let [a1, a2, b1, b2] = TRUTH;
        let mut plant = Lti2::new([b1, b2], [a1, a2], h);
        let mut id = Identifier::new(&EstimatorConfig::default(), h);
        let mut v = 0.0;
        for k in 0..60_000 {
            let t = k as f64 * h;
            id.push(v, plant.output() + 0.7).unwrap();
            v = 0.3 * (0.3 * t).sin() + 0.3 * (2.0 * t).sin() + 0.1 * (9.0 * t).sin();
            plant.step(v);
        }
        id
    }

    #[test]
    fn output_error_stage_converges_from_a_poor_start() {
        let id = recorded();
        let start = [2.0, 3.0, 1.0, 9.0];
        let (theta, cost) = id.output_error(start, id.sim_cost(start));
        for (got, want) in theta.iter().zip(TRUTH) {
            assert!((got / want - 1.0).abs() < 1e-6, "{theta:?}");
        }
        assert!(cost < 1e-12 * id.sim_cost(start));
    }

    #[test]
    fn the_first_sample_is_the_rest_position() {
        // The recording above sits on a 0.7 mm offset; the identification must not see it.
        let got = recorded().finish().unwrap();
        for (g, w) in got.theta.iter().zip(TRUTH) {
            assert!((g / w - 1.0).abs() < 1e-6, "{got:?}");
        }
        assert!(got.fit_percent > 99.9);
    }
}
