//! The controller of a loop that runs on the device (`controller.location = "device"`,
//! docs/protocol.md §14): it computes nothing. The runner hands it what the device did at each
//! sample (`plant::DeviceStep`, from the serial plant's telemetry) and it returns that, so the
//! one loop of the runner — guard, record, metrics, checkpoints, drying observer, screens —
//! runs unchanged on the device's steps. r, y_m and the filtered y stay the runner's own: the
//! same functions the device runs.

use super::{ControlInput, Controller, ControllerKind, Estimate};
use crate::plant::DeviceStep;

pub struct OnDevice {
    kind: ControllerKind,
    settings: String,
    /// What a host controller of this kind reports as its estimate and does not change (a
    /// fixed θ, or none for PID): logged as a host run logs it.
    fixed: Option<Estimate>,
    step: DeviceStep,
}

impl OnDevice {
    /// The device's loop of `host`'s kind and settings (the controller the host would run,
    /// built from the same profile: its name, its description and its fixed estimate).
    pub fn new(kind: ControllerKind, host: &dyn Controller) -> OnDevice {
        let initial = host.estimate();
        OnDevice {
            kind,
            settings: format!("{}; the loop runs on the device", host.describe()),
            fixed: initial,
            step: DeviceStep {
                v: 0.0,
                theta: initial.map_or([f64::NAN; 4], |e| e.theta),
                trace_p: initial.map_or(f64::NAN, |e| e.trace_p),
                p_bound: false,
            },
        }
    }

    pub fn kind(&self) -> ControllerKind {
        self.kind
    }
}

impl Controller for OnDevice {
    fn name(&self) -> &'static str {
        self.kind.as_str()
    }

    fn describe(&self) -> String {
        self.settings.clone()
    }

    /// The device's command, after its guard (the runner's guard passes it as it is: the
    /// device clips to the same ±v_limit).
    fn update(&mut self, _input: &ControlInput) -> f64 {
        self.step.v
    }

    fn estimate(&self) -> Option<Estimate> {
        match self.kind {
            ControllerKind::Adaptive => Some(Estimate {
                theta: self.step.theta,
                trace_p: self.step.trace_p,
                p_bound: self.step.p_bound,
            }),
            ControllerKind::Pid | ControllerKind::FixedMf => self.fixed,
        }
    }

    fn device_step(&mut self, step: &DeviceStep) {
        self.step = *step;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::{build, ControllerConfig};

    fn step(v: f64) -> DeviceStep {
        DeviceStep {
            v,
            theta: [1.5, 2.5, 0.5, 3.5],
            trace_p: 7.0,
            p_bound: true,
        }
    }

    #[test]
    fn it_returns_the_devices_step_and_its_estimate() {
        let cfg = ControllerConfig::default();
        let host = build(&cfg, 1.0, 1e-3, None).unwrap();
        let mut c = OnDevice::new(ControllerKind::Adaptive, host.as_dyn());
        assert_eq!(c.name(), "adaptive");
        assert!(c.describe().ends_with("the loop runs on the device"));
        // Before the device's first step: the host's initial estimate (θ0).
        assert_eq!(c.estimate().unwrap().theta, cfg.estimator.theta0);
        c.device_step(&step(-0.75));
        let input = ControlInput {
            r: 1.0,
            ym: 1.0,
            y: 0.0,
            h: 1e-3,
            v_applied: 0.0,
        };
        assert_eq!(c.update(&input), -0.75);
        let e = c.estimate().unwrap();
        assert_eq!(
            (e.theta, e.trace_p, e.p_bound),
            (step(0.0).theta, 7.0, true)
        );
    }

    #[test]
    fn pid_and_fixed_mf_report_what_a_host_run_logs() {
        let cfg = ControllerConfig {
            kind: ControllerKind::Pid,
            ..ControllerConfig::default()
        };
        let host = build(&cfg, 1.0, 1e-3, None).unwrap();
        let mut c = OnDevice::new(ControllerKind::Pid, host.as_dyn());
        c.device_step(&step(0.5));
        assert_eq!(c.estimate(), None);
        let cfg = ControllerConfig {
            kind: ControllerKind::FixedMf,
            ..ControllerConfig::default()
        };
        let theta = [4.0, 2.0, 1.0, 3.0];
        let host = build(&cfg, 1.0, 1e-3, Some(theta)).unwrap();
        let mut c = OnDevice::new(ControllerKind::FixedMf, host.as_dyn());
        c.device_step(&step(0.5));
        assert_eq!(c.name(), "fixed-mf");
        let e = c.estimate().unwrap();
        assert_eq!((e.theta, e.p_bound), (theta, false));
    }
}
