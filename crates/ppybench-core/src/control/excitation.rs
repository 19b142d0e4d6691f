//! An open-loop "controller" that plays a voltage signal: the exciting input of identification.

use crate::control::{ControlInput, Controller, Estimate};
use crate::signal::{Signal, SignalGen};

pub struct Excitation {
    spec: String,
    signal: SignalGen,
}

impl Excitation {
    /// `signal` in volts, sampled every `h` seconds from t = 0.
    pub fn new(signal: &Signal, h: f64) -> Excitation {
        Excitation {
            spec: signal.to_string(),
            signal: SignalGen::new(signal, h),
        }
    }
}

impl Controller for Excitation {
    fn name(&self) -> &'static str {
        "excitation"
    }

    fn describe(&self) -> String {
        format!("open-loop excitation V(t) = {} V", self.spec)
    }

    fn update(&mut self, _input: &ControlInput) -> f64 {
        self.signal.next_value()
    }

    fn estimate(&self) -> Option<Estimate> {
        None
    }
}
