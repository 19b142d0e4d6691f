//! A linear plant for the emulator and the tests: a second-order transfer function
//! y/V = (b1 s + b2)/(s² + a1 s + a2), discretised exactly for a voltage held over each step
//! (zero-order hold). By default the paper's model (24) of a profile's actuator.

use anyhow::{anyhow, bail, Result};
use nalgebra::{Matrix2, Matrix3, RowVector2, Vector2};

use crate::model::{Actuator, SecondOrder, ThirdOrder};
use crate::plant::{flags, Plant, PlantError, Sample};

#[derive(Debug, Clone)]
pub struct ModelPlant {
    model: SecondOrder,
    phi: Matrix2<f64>,
    gamma: Vector2<f64>,
    c: RowVector2<f64>,
    x: Vector2<f64>,
    h: f64,
    k: u64,
    v: f64,
    limit_v: f64,
    clamped: bool,
    awaiting_apply: bool,
}

impl ModelPlant {
    /// `model` in mm/V; commands are clamped to ±`limit_v`.
    pub fn new(model: SecondOrder, sample_rate_hz: f64, limit_v: f64) -> Result<ModelPlant> {
        let m = model;
        if ![m.a1, m.a2, m.b1, m.b2, sample_rate_hz, limit_v]
            .iter()
            .all(|x| x.is_finite())
            || sample_rate_hz <= 0.0
            || limit_v <= 0.0
        {
            bail!("model plant: bad model {m:?}, rate {sample_rate_hz} Hz or limit {limit_v} V");
        }
        let h = 1.0 / sample_rate_hz;
        // Controllable canonical form; exp([[A, B], [0, 0]] h) gives Φ and Γ at once.
        let aug = Matrix3::new(
            0.0, 1.0, 0.0, //
            -m.a2, -m.a1, 1.0, //
            0.0, 0.0, 0.0,
        ) * h;
        let e = aug.exp();
        let phi = Matrix2::new(e[(0, 0)], e[(0, 1)], e[(1, 0)], e[(1, 1)]);
        let gamma = Vector2::new(e[(0, 2)], e[(1, 2)]);
        if !phi.iter().chain(gamma.iter()).all(|x| x.is_finite()) {
            bail!("model plant: the discretisation of {m:?} at {sample_rate_hz} Hz overflowed");
        }
        Ok(ModelPlant {
            model,
            phi,
            gamma,
            c: RowVector2::new(m.b2, m.b1),
            x: Vector2::zeros(),
            h,
            k: 0,
            v: 0.0,
            limit_v,
            clamped: false,
            awaiting_apply: false,
        })
    }

    /// Model (24) of `actuator` in mm/V, clamped at ±`input_limit_v`.
    pub fn of_actuator(
        actuator: &Actuator,
        sample_rate_hz: f64,
        input_limit_v: f64,
    ) -> Result<ModelPlant> {
        let model = ThirdOrder::from_actuator(actuator).reduce().scaled(1e3);
        ModelPlant::new(model, sample_rate_hz, input_limit_v)
    }

    fn step(&mut self, v: f64) {
        self.x = self.phi * self.x + self.gamma * v;
        self.k += 1;
    }
}

impl Plant for ModelPlant {
    fn sample_rate_hz(&self) -> f64 {
        1.0 / self.h
    }

    fn describe(&self) -> String {
        let m = &self.model;
        format!(
            "linear model y/V = ({:.5} s + {:.5})/(s^2 + {:.5} s + {:.5}) mm/V, exact ZOH at {} Hz, \
             input clamped at ±{} V",
            m.b1,
            m.b2,
            m.a1,
            m.a2,
            self.sample_rate_hz(),
            self.limit_v
        )
    }

    fn next_sample(&mut self) -> Result<Sample, PlantError> {
        // A sample taken without an answer to the last one: the voltage simply holds.
        if self.awaiting_apply {
            self.step(self.v);
        }
        self.awaiting_apply = true;
        Ok(Sample {
            t_s: self.k as f64 * self.h,
            y_mm: (self.c * self.x)[0],
            flags: if self.clamped {
                flags::INPUT_CLAMPED
            } else {
                0
            },
        })
    }

    fn apply(&mut self, volts: f64) -> Result<f64, PlantError> {
        if !volts.is_finite() {
            return Err(anyhow!("model plant: non-finite voltage {volts}").into());
        }
        let v = volts.clamp(-self.limit_v, self.limit_v);
        self.clamped = v != volts;
        self.v = v;
        self.step(v);
        self.awaiting_apply = false;
        Ok(v)
    }

    fn shutdown(&mut self) -> Result<(), PlantError> {
        self.v = 0.0;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_response_matches_the_closed_form() {
        // 2/((s+1)(s+3)): y(t) = (2/3)(1 − (3e^{−t} − e^{−3t})/2) for a unit step.
        let m = SecondOrder {
            a1: 4.0,
            a2: 3.0,
            b1: 0.0,
            b2: 2.0,
        };
        let mut p = ModelPlant::new(m, 100.0, 10.0).unwrap();
        for k in 0..500 {
            let s = p.next_sample().unwrap();
            let t = k as f64 / 100.0;
            let want = 2.0 / 3.0 * (1.0 - (3.0 * (-t).exp() - (-3.0 * t).exp()) / 2.0);
            assert!((s.t_s - t).abs() < 1e-12);
            assert!(
                (s.y_mm - want).abs() < 1e-12,
                "t = {t}: {} vs {want}",
                s.y_mm
            );
            p.apply(1.0).unwrap();
        }
    }

    #[test]
    fn clamps_and_holds() {
        let mut p = ModelPlant::of_actuator(&Actuator::table_one(), 1000.0, 2.0).unwrap();
        p.next_sample().unwrap();
        assert_eq!(p.apply(5.0).unwrap(), 2.0);
        let a = p.next_sample().unwrap();
        assert_ne!(a.flags & flags::INPUT_CLAMPED, 0);
        // Two samples without an answer: the second one still moves (the voltage holds).
        let b = p.next_sample().unwrap();
        assert!(b.y_mm > a.y_mm && (b.t_s - 0.002).abs() < 1e-12);
    }
}
