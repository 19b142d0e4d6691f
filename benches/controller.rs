//! ns per `Controller::update` at 1 kHz, measured on inputs recorded from each controller's own
//! closed loop with the typical plant (24), replayed so that only the controller is timed.
//! Run: `cargo bench --bench controller`.
#![allow(clippy::disallowed_macros)] // a test or bench prints to its own terminal

use std::hint::black_box;
use std::time::Instant;

use ppybench::control::filters::Lti2;
use ppybench::control::{build, ControlInput, Controller};
use ppybench::control::{ControllerConfig, ControllerKind};

const H: f64 = 1e-3;
const STEPS: usize = 2_000_000;
const TYPICAL: [f64; 4] = [4.21948, 1.45959, 1.83349, 5.01834];

fn controller(kind: ControllerKind) -> Box<dyn Controller> {
    let cfg = ControllerConfig {
        kind,
        ..ControllerConfig::default()
    };
    build(&cfg, 1.6, H, Some(TYPICAL))
        .expect("default controller")
        .into_dyn()
}

/// The inputs a controller sees in closed loop on batch one's reference.
fn record(kind: ControllerKind) -> Vec<ControlInput> {
    let cfg = ControllerConfig::default();
    let rm = &cfg.reference_model;
    let mut gm = Lti2::new([rm.b1m, rm.b2m], [rm.a1m, rm.a2m], H);
    let [a1, a2, b1, b2] = TYPICAL;
    let mut plant = Lti2::new([b1, b2], [a1, a2], H);
    let mut ctrl = controller(kind);
    let mut v_applied = 0.0;
    let mut inputs = Vec::with_capacity(STEPS);
    for k in 0..STEPS {
        let t = k as f64 * H;
        let r =
            0.5 * (std::f64::consts::PI * t).sin() + 0.5 * (0.2 * std::f64::consts::PI * t).sin();
        let input = ControlInput {
            r,
            ym: gm.step(r),
            y: plant.output(),
            h: H,
            v_applied,
        };
        inputs.push(input);
        v_applied = ctrl.update(&input).clamp(-1.6, 1.6);
        plant.step(v_applied);
    }
    inputs
}

fn time_updates(kind: ControllerKind, inputs: &[ControlInput]) -> f64 {
    let mut best = f64::INFINITY;
    for _ in 0..3 {
        let mut ctrl = controller(kind);
        let start = Instant::now();
        let mut acc = 0.0;
        for input in inputs {
            acc += ctrl.update(black_box(input));
        }
        black_box(acc);
        black_box(ctrl.estimate());
        best = best.min(start.elapsed().as_secs_f64() * 1e9 / inputs.len() as f64);
    }
    best
}

fn main() {
    println!("controller update, best of 3 over {STEPS} samples (h = 1 ms):");
    for kind in [
        ControllerKind::Adaptive,
        ControllerKind::Pid,
        ControllerKind::FixedMf,
    ] {
        let inputs = record(kind);
        let ns = time_updates(kind, &inputs);
        println!(
            "  {:<9} {ns:7.1} ns/update   ({:.2} s of CPU for a 4 h run)",
            kind.as_str(),
            ns * 14.4e6 * 1e-9
        );
    }
    let mut f = Lti2::hf(4.0, 4.0, H);
    let start = Instant::now();
    let mut acc = 0.0;
    for k in 0..STEPS {
        acc += f.step_ramp(black_box(k as f64 * 1e-6));
    }
    black_box(acc);
    let ns = start.elapsed().as_secs_f64() * 1e9 / STEPS as f64;
    println!("  Lti2::step_ramp {ns:5.1} ns/step");
}
