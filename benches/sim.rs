//! The simulated trilayer's speed: 4 h at 1 kHz (14.4 million samples) on the default profile,
//! as `ppybench openloop --input sine:0.5@0.5 --duration 4h` runs it (no CSV). Budget: 1.5 s.
//!
//! `cargo bench --bench sim`
#![allow(clippy::disallowed_macros)] // a test or bench prints to its own terminal

use std::collections::BTreeMap;
use std::hint::black_box;
use std::time::Instant;

use ppybench::experiment::setup::sim_plant;
use ppybench::experiment::Profile;
use ppybench::plant::sim::SimPlant;
use ppybench::plant::Plant;
use ppybench::signal::Signal;
use ppybench::signal::SignalGen;

/// Run `samples` ticks; returns (wall s, samples spent at each branch count).
fn drive(plant: &mut SimPlant, signal: &Signal, samples: u64) -> (f64, BTreeMap<usize, u64>) {
    let mut input = SignalGen::new(signal, 1.0 / plant.sample_rate_hz());
    let mut branches = BTreeMap::new();
    let (mut n, mut since) = (plant.branches(), 0u64);
    let start = Instant::now();
    for k in 0..samples {
        let s = plant.next_sample().unwrap();
        black_box(s.y_mm);
        plant.apply(input.next_value()).unwrap();
        if plant.branches() != n {
            *branches.entry(n).or_insert(0) += k - since;
            (n, since) = (plant.branches(), k);
        }
    }
    let wall = start.elapsed().as_secs_f64();
    *branches.entry(n).or_insert(0) += samples - since;
    (wall, branches)
}

fn main() {
    let profile = Profile::load("typical").unwrap();
    let signal: Signal = "sine:0.5@0.5".parse().unwrap();
    let samples = 14_400_000u64;

    let built = Instant::now();
    let mut plant = sim_plant(&profile, 1, false).unwrap();
    let build_s = built.elapsed().as_secs_f64();
    let (wall, branches) = drive(&mut plant, &signal, samples);
    let mean_n = branches
        .iter()
        .map(|(n, k)| *n as f64 * *k as f64)
        .sum::<f64>()
        / samples as f64;
    println!("sim plant, default profile, 4 h at 1 kHz, input {signal} V");
    println!(
        "  {samples} samples in {wall:.3} s = {:.2} M samples/s ({:.1} ns/sample); budget 1.5 s",
        samples as f64 / wall / 1e6,
        wall / samples as f64 * 1e9
    );
    println!(
        "  branches {} -> {} (mean {mean_n:.1}, {} distinct counts), {} re-discretisations, D {:.3e} -> {:.3e}",
        branches.keys().next().unwrap(),
        plant.branches(),
        branches.len(),
        plant.rediscretisations(),
        plant.actuator_start().d,
        plant.actuator_now().d
    );
    println!("  plant built in {:.2} ms", build_s * 1e3);

    // The parts: the per-sample cost at fixed N (ideal, no drying) and the re-discretisations
    // (rebuilt every 5 s): 4 h at the lowest rate a profile accepts, 10 Hz, where the samples
    // are a small part of the time and are taken out at the ideal cost just measured.
    let mut ideal_ns = 0.0;
    for d in [2e-10, 4e-11] {
        let p = profile
            .with_overrides(&[format!("actuator.d_m2_per_s={d:e}")])
            .unwrap();
        let mut plant = sim_plant(&p, 1, true).unwrap();
        let n = 2_000_000;
        let (wall, _) = drive(&mut plant, &signal, n);
        ideal_ns = f64::max(ideal_ns, wall / n as f64 * 1e9);
        println!(
            "  ideal, D = {d:.0e}: {} branches, {:.1} ns/sample",
            plant.branches(),
            wall / n as f64 * 1e9
        );
    }
    let p = profile
        .with_overrides(&[
            "plant.sample_rate_hz=10".into(),
            "experiment.output_filter_hz=1".into(),
        ])
        .unwrap();
    let mut plant = sim_plant(&p, 1, false).unwrap();
    let n = 4 * 3600 * 10;
    let (wall, _) = drive(&mut plant, &signal, n);
    let rebuilds = wall - n as f64 * ideal_ns * 1e-9;
    println!(
        "  the {} re-discretisations of 4 h (at 10 Hz, {n} samples taken out at {ideal_ns:.1} ns): \
         {rebuilds:.3} s ({:.1} us each)",
        plant.rediscretisations(),
        rebuilds / plant.rediscretisations().max(1) as f64 * 1e6
    );
}
