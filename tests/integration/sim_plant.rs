//! The simulated trilayer against the physics: eq. (16) in frequency and at DC, the paper's
//! Fig. 15 trend as it dries, the state carried across re-discretisations, and every effect.

use std::f64::consts::PI;

use nalgebra::{Complex, DMatrix, DVector};
use ppybench::experiment::setup::{sim_plant, simulated_plant};
use ppybench::experiment::Profile;
use ppybench::model::network::{max_relative_error, Network};
use ppybench::model::{full_tf, Actuator, SecondOrder, ThirdOrder};
use ppybench::plant::sim::ahead::WorkAhead;
use ppybench::plant::sim::modal::{regroup, total_charge};
use ppybench::plant::sim::{SimPlant, BAND_HZ};
use ppybench::plant::{flags, BuiltPlant, Plant};

type C64 = Complex<f64>;

/// The default profile with `section.key=value` overrides.
fn with(sets: &[&str]) -> Profile {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    Profile::default().with_overrides(&sets).unwrap()
}

/// Only the effects `sets` switch on: no drying, noise, quantisation, hysteresis or damage.
fn quiet(sets: &[&str]) -> Profile {
    let mut all = vec![
        "sim.drying.law=none",
        "sim.sensor.resolution_mm=0.0",
        "sim.sensor.noise_sd_mm=0.0",
        "sim.hysteresis.enabled=false",
        "sim.damage.enabled=false",
    ];
    all.extend_from_slice(sets);
    with(&all)
}

/// Run `samples` ticks with input v(t); returns (t, v held, y) of each.
fn run(plant: &mut SimPlant, samples: usize, v: impl Fn(f64) -> f64) -> Vec<(f64, f64, f64)> {
    (0..samples)
        .map(|_| {
            let s = plant.next_sample().unwrap();
            let held = plant.apply(v(s.t_s)).unwrap();
            (s.t_s, held, s.y_mm)
        })
        .collect()
}

/// Least-squares amplitude and phase of `rows` at `freq` Hz: y ≈ a sin ωt + b cos ωt + c.
fn sine_fit(rows: &[(f64, f64, f64)], freq: f64) -> C64 {
    let w = 2.0 * PI * freq;
    let mut a = DMatrix::<f64>::zeros(rows.len(), 3);
    let mut y = DVector::<f64>::zeros(rows.len());
    for (i, &(t, _, yi)) in rows.iter().enumerate() {
        a[(i, 0)] = (w * t).sin();
        a[(i, 1)] = (w * t).cos();
        a[(i, 2)] = 1.0;
        y[i] = yi;
    }
    let x = a.svd(true, true).solve(&y, 1e-14).unwrap();
    // a sin + b cos = |G|A sin(ωt + φ): G = (a + jb)/A.
    C64::new(x[0], x[1])
}

#[test]
fn ideal_sine_response_matches_eq16() {
    let p = Profile::default();
    let act = p.actuator();
    let h = 1.0 / p.plant.sample_rate_hz;
    for (freq, measure_s) in [(0.05, 40.0), (0.5, 10.0), (5.0, 2.0)] {
        let mut plant = sim_plant(&p, 1, true).unwrap();
        let amp = 0.4;
        let settle = (60.0 / h) as usize;
        let input = |t: f64| amp * (2.0 * PI * freq * t).sin();
        run(&mut plant, settle, input);
        let rows = run(&mut plant, (measure_s / h) as usize, input);
        let got = sine_fit(&rows, freq) / amp;
        let w = 2.0 * PI * freq;
        // A voltage held over each step is, at the fundamental, the sine delayed by h/2.
        let want = full_tf(&act, C64::new(0.0, w)) * 1e3 * C64::from_polar(1.0, -w * h / 2.0);
        let gain_err = got.norm() / want.norm() - 1.0;
        let phase_err = (got / want).arg().to_degrees();
        assert!(
            gain_err.abs() < 0.01 && phase_err.abs() < 1.0,
            "{freq} Hz: gain {:.5} vs {:.5} mm/V ({:+.3} %), phase {:+.3} deg off",
            got.norm(),
            want.norm(),
            gain_err * 100.0,
            phase_err
        );
        // And closer than the bounds: the network is within 0.4 % of (16) by construction.
        assert!(gain_err.abs() < 0.005, "{freq} Hz: {gain_err}");
    }
}

#[test]
fn ideal_step_settles_monotonically_to_the_static_gain() {
    let p = Profile::default();
    let act = p.actuator();
    let static_mm_per_v = act.cm * act.c * (1.0 + act.h / act.delta) * 1e3;
    assert!((static_mm_per_v / (act.static_gain_m_per_v() * 1e3) - 1.0).abs() < 1e-12);
    let mut plant = sim_plant(&p, 1, true).unwrap();
    let rows = run(&mut plant, 120_000, |_| 0.5);
    // A passive RC network charged from rest by a positive step: the charge only grows.
    assert!(rows.windows(2).all(|w| w[1].2 >= w[0].2 - 1e-12));
    let last = rows.last().unwrap().2;
    assert!(
        (last / (0.5 * static_mm_per_v) - 1.0).abs() < 1e-6,
        "settled at {last} mm, static gain says {}",
        0.5 * static_mm_per_v
    );
    // Half way there within a few seconds (the slow pole p1 ≈ −0.38 rad/s dominates the tail).
    let at_5s = rows[5000].2 / (0.5 * static_mm_per_v);
    assert!(at_5s > 0.5 && at_5s < 0.95, "{at_5s}");
}

/// Frequency response of `plant` at `freqs` (multiples of 0.01 Hz) from one multisine run.
fn measured_response(plant: &mut SimPlant, freqs: &[f64], settle_s: f64) -> Vec<C64> {
    let h = 1.0 / plant.sample_rate_hz();
    let amp = 0.05;
    let input = |t: f64| {
        freqs
            .iter()
            .map(|f| amp * (2.0 * PI * f * t).sin())
            .sum::<f64>()
    };
    run(plant, (settle_s / h) as usize, input);
    let rows = run(plant, (100.0 / h) as usize, input);
    freqs
        .iter()
        .map(|&f| {
            let w = 2.0 * PI * f;
            let (mut y, mut v) = (C64::new(0.0, 0.0), C64::new(0.0, 0.0));
            for &(t, vi, yi) in &rows {
                let e = C64::from_polar(1.0, -w * t);
                y += e * yi;
                v += e * vi;
            }
            y / v
        })
        .collect()
}

/// Fit (b1 s + b2)/(s² + a1 s + a2) to frequency response points (Sanathanan–Koerner:
/// Levy's linearised least squares, re-weighted by the previous denominator).
fn fit_second_order(freqs: &[f64], g: &[C64]) -> SecondOrder {
    let mut den = vec![1.0; freqs.len()];
    let mut theta = [0.0; 4];
    for _ in 0..20 {
        let mut a = DMatrix::<f64>::zeros(2 * freqs.len(), 4);
        let mut b = DVector::<f64>::zeros(2 * freqs.len());
        for (i, (&f, &gi)) in freqs.iter().zip(g).enumerate() {
            let w = 2.0 * PI * f;
            let jw = C64::new(0.0, w);
            // jω b1 + b2 − jω G a1 − G a2 = −ω² G
            let cols = [-jw * gi, -gi, jw, C64::new(1.0, 0.0)];
            let rhs = -gi * w * w;
            for (k, c) in cols.iter().enumerate() {
                a[(2 * i, k)] = c.re / den[i];
                a[(2 * i + 1, k)] = c.im / den[i];
            }
            b[2 * i] = rhs.re / den[i];
            b[2 * i + 1] = rhs.im / den[i];
        }
        let x = a.svd(true, true).solve(&b, 1e-14).unwrap();
        theta = [x[0], x[1], x[2], x[3]];
        for (i, &f) in freqs.iter().enumerate() {
            let s = C64::new(0.0, 2.0 * PI * f);
            den[i] = ((s + theta[0]) * s + theta[1]).norm();
        }
    }
    SecondOrder::from_theta(theta)
}

#[test]
fn fitted_second_order_poles_and_zero_move_toward_zero_as_d_falls() {
    // The paper's Fig. 15: D → 0 drives p1, p3 and z2 of (24) toward 0.
    let freqs = [0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0];
    let mut last: Option<(f64, f64, f64)> = None;
    for d in [2e-10, 1e-10, 4e-11] {
        let d_set = format!("actuator.d_m2_per_s={d:e}");
        let p = quiet(&[&d_set]);
        let mut plant = sim_plant(&p, 1, true).unwrap();
        let g = measured_response(&mut plant, &freqs, 150.0);
        let fit = fit_second_order(&freqs, &g);
        let poles = fit.poles();
        assert!(poles.iter().all(|p| p.im == 0.0 && p.re < 0.0), "{poles:?}");
        let (p1, p3, z2) = (poles[0].re.abs(), poles[1].re.abs(), fit.zero().abs());
        // The fit sees the whole of (16) over 0.01–2 Hz, not the truncated series behind (24), so
        // only the slow pole and the DC gain are pinned to the paper's reduction of the same
        // actuator; the trend of all three is the claim of Fig. 15.
        let model = ThirdOrder::from_actuator(&p.actuator())
            .reduce()
            .scaled(1e3);
        let mp1 = model.poles()[0].re.abs();
        eprintln!(
            "D = {d:e}: fitted p1 {p1:.4} p3 {p3:.4} z2 {z2:.4} K {:.4} mm/V; (24): p1 {mp1:.4} p3 {:.4} z2 {:.4} K {:.4}",
            fit.static_gain(),
            model.poles()[1].re.abs(),
            model.zero().abs(),
            model.static_gain()
        );
        assert!(
            (p1 / mp1 - 1.0).abs() < 0.1,
            "D = {d:e}: p1 {p1} vs (24) {mp1}"
        );
        assert!((fit.static_gain() / model.static_gain() - 1.0).abs() < 0.15);
        if let Some((q1, q3, y2)) = last {
            assert!(
                p1 < q1 && p3 < q3 && z2 < y2,
                "D = {d:e}: p1 {p1} (was {q1}), p3 {p3} (was {q3}), z2 {z2} (was {y2})"
            );
        }
        last = Some((p1, p3, z2));
    }
}

#[test]
fn same_seed_is_bit_identical_and_another_seed_is_not() {
    // Every effect on, with fast drying so that re-discretisations and branch changes happen.
    let p = with(&[
        "sim.rediscretise_every_s=0.5",
        "sim.drying.d_ratio=0.2",
        "sim.drying.r_ratio=1.3",
        "sim.drying.cm_ratio=0.8",
        "sim.drying.over_s=30.0",
        "sim.damage.grace_s=0.5",
        "sim.damage.time_constant_s=20.0",
    ]);
    let input = |t: f64| 1.6 * (2.0 * PI * 0.3 * t).sin() + 0.2;
    let trace_working = |seed: u64, work: WorkAhead| -> Vec<(u64, u32)> {
        let BuiltPlant::Sim(mut plant) = simulated_plant(&p, seed, work).unwrap() else {
            panic!("not the trilayer");
        };
        let out: Vec<(u64, u32)> = (0..30_000)
            .map(|_| {
                let s = plant.next_sample().unwrap();
                plant.apply(input(s.t_s)).unwrap();
                (s.y_mm.to_bits(), s.flags)
            })
            .collect();
        assert!(plant.rediscretisations() > 50);
        assert!(plant.branches() > 28, "{}", plant.branches());
        assert!(plant.damage() < 1.0);
        out
    };
    let trace = |seed: u64| trace_working(seed, WorkAhead::OnHelperThreads);
    let a = trace(7);
    assert_eq!(a, trace(7));
    // The drying networks and the noise worked out on the sampling thread (a sweep's points
    // on every core) are the helpers' to the bit.
    assert_eq!(a, trace_working(7, WorkAhead::OnTheSamplingThread));
    let b = trace(8);
    assert_ne!(a, b);
    assert!(a.iter().zip(&b).filter(|(x, y)| x != y).count() > 10_000);
}

/// Fast drying (D to a fifth in 100 s, rebuilt every 0.5 s), every other effect off.
fn drying() -> Profile {
    quiet(&[
        "sim.rediscretise_every_s=0.5",
        "sim.drying.law=exponential",
        "sim.drying.d_ratio=0.2",
        "sim.drying.over_s=100.0",
    ])
}

#[test]
fn state_carries_across_rediscretisation_without_a_jump() {
    let p = drying();
    let mut plant = sim_plant(&p, 1, false).unwrap();
    let start_branches = plant.branches();
    let mut ys = Vec::new();
    let mut rebuilt_before = Vec::new(); // sample index k: rebuilt between k−1 and k
    let mut branch_changes = 0;
    for k in 0..100_000 {
        let (count, n) = (plant.rediscretisations(), plant.branches());
        let s = plant.next_sample().unwrap();
        if plant.rediscretisations() != count {
            rebuilt_before.push(k);
            if plant.branches() != n {
                branch_changes += 1;
            }
        }
        ys.push(s.y_mm);
        plant
            .apply(0.5 * (2.0 * PI * 0.2 * s.t_s).sin() + 0.3)
            .unwrap();
    }
    assert!(rebuilt_before.len() > 150, "{}", rebuilt_before.len());
    assert!(
        branch_changes > 10,
        "branch count changed {branch_changes} times"
    );
    assert!(plant.branches() > start_branches + 20);
    // The step of y across each rebuild is no bigger than the steps around it.
    for &k in &rebuilt_before {
        let across = (ys[k] - ys[k - 1]).abs();
        let around = (ys[k - 1] - ys[k - 2]).abs().max((ys[k + 1] - ys[k]).abs());
        assert!(
            across <= 1.01 * around + 1e-12,
            "jump at sample {k}: {across:e} mm against {around:e} mm around it"
        );
    }
}

#[test]
fn charge_is_conserved_when_branches_change() {
    // At equilibrium no current flows: regrouping the branches must not create or lose charge.
    let p = drying();
    let mut plant = sim_plant(&p, 1, false).unwrap();
    let a = p.actuator();
    let q_eq = 0.5 * a.c * (1.0 + a.h / a.delta);
    // Held at 0.5 V while D falls and N grows from 28 past 70: the charge approaches its
    // equilibrium; a branch entering at the wrong voltage would leave it off by ~1e-4.
    let mut n0 = plant.branches();
    let mut changes = 0;
    for _ in 0..100_000 {
        plant.next_sample().unwrap();
        plant.apply(0.5).unwrap();
        if plant.branches() != n0 {
            changes += 1;
            n0 = plant.branches();
        }
    }
    assert!(changes > 10);
    assert!(
        (plant.charge_c() / q_eq - 1.0).abs() < 1e-6,
        "{} C vs {q_eq} C",
        plant.charge_c()
    );
    let x = plant.capacitor_voltages();
    assert!(x.iter().all(|v| (v - 0.5).abs() < 1e-4), "{x:?}");

    // And the regrouping itself, away from equilibrium, both ways.
    let act = Actuator::table_one();
    let (small, big) = (Network::new(&act, 20), Network::new(&act, 27));
    let x: Vec<f64> = (0..21)
        .map(|i| ((i * 37) % 11) as f64 * 0.07 - 0.3)
        .collect();
    let grown = regroup(&small, &x, &big);
    assert!((total_charge(&big, &grown) / total_charge(&small, &x) - 1.0).abs() < 1e-14);
    let back = regroup(&big, &grown, &small);
    assert!((total_charge(&small, &back) / total_charge(&small, &x) - 1.0).abs() < 1e-14);
    for (u, v) in back.iter().zip(&x) {
        assert!((u - v).abs() < 1e-12, "grow then shrink restores the state");
    }
}

#[test]
fn drying_follows_its_law_and_the_network_stays_within_tolerance() {
    // The default drying (D to a fifth in 4 h) at 10 Hz so that 4 h is quick to simulate.
    let p = with(&[
        "plant.sample_rate_hz=10.0",
        "experiment.output_filter_hz=1.0",
    ]);
    let d0 = p.actuator().d;
    let tol = p.sim.network_tolerance;
    let mut plant = sim_plant(&p, 1, false).unwrap();
    assert_eq!(plant.actuator_now(), p.actuator());
    let mut checked = 0;
    let mut worst: f64 = 0.0;
    let mut count = 0;
    for _ in 0..144_000 {
        plant.next_sample().unwrap();
        plant.apply(0.3).unwrap();
        if plant.rediscretisations() != count {
            count = plant.rediscretisations();
            let e =
                max_relative_error(&plant.actuator_now(), plant.network(), BAND_HZ.0, BAND_HZ.1);
            worst = worst.max(e);
            checked += 1;
        }
    }
    assert!(checked > 2800, "{checked}");
    assert!(worst <= tol, "network error reached {worst} > {tol}");
    let t_last = 14_395.0; // last rebuild at a multiple of 5 s
    let want = d0 * 0.2f64.powf(t_last / 14_400.0);
    assert!((plant.actuator_now().d / want - 1.0).abs() < 1e-12);
    assert!(plant.branches() >= 70, "{}", plant.branches());

    // Linear drift of R and C_m, held after over_s.
    let p = quiet(&[
        "sim.rediscretise_every_s=1.0",
        "sim.drying.law=linear",
        "sim.drying.d_ratio=0.5",
        "sim.drying.r_ratio=2.0",
        "sim.drying.cm_ratio=0.5",
        "sim.drying.over_s=20.0",
        "plant.sample_rate_hz=100.0",
    ]);
    let a0 = p.actuator();
    let mut plant = sim_plant(&p, 1, false).unwrap();
    run(&mut plant, 1_002, |_| 0.2);
    let a = plant.actuator_now(); // rebuilt at t = 10 s, before the step to sample 1001
    assert!((a.d / a0.d - 0.75).abs() < 1e-12 && (a.r / a0.r - 1.5).abs() < 1e-12);
    assert!((a.cm / a0.cm - 0.75).abs() < 1e-12);
    run(&mut plant, 3_000, |_| 0.2);
    let a = plant.actuator_now();
    assert!((a.d / a0.d - 0.5).abs() < 1e-12 && (a.r / a0.r - 2.0).abs() < 1e-12);
    let rebuilt = plant.rediscretisations();
    run(&mut plant, 1_000, |_| 0.2);
    assert_eq!(plant.rediscretisations(), rebuilt, "nothing left to drift");
}

#[test]
fn ideal_switches_every_effect_off() {
    let p = Profile::default();
    let mut plant = sim_plant(&p, 3, true).unwrap();
    let rows = run(&mut plant, 20_000, |_| 1.9);
    assert_eq!(plant.rediscretisations(), 0);
    assert_eq!(plant.damage(), 1.0);
    assert_eq!(plant.actuator_now(), p.actuator());
    // Not quantised, and smooth (no noise): the output rises monotonically.
    assert!(rows.windows(2).all(|w| w[1].2 >= w[0].2 - 1e-12));
    assert!(rows
        .iter()
        .any(|r| (r.2 / 0.005 - (r.2 / 0.005).round()).abs() > 0.01));
    assert!(plant.describe().contains("ideal"));
}

#[test]
fn the_plant_clamps_its_input_and_flags_the_next_sample() {
    let p = quiet(&["sim.input_limit_v=1.0"]);
    let mut plant = sim_plant(&p, 1, false).unwrap();
    let s0 = plant.next_sample().unwrap();
    assert_eq!(s0.flags, 0);
    assert_eq!(plant.apply(3.0).unwrap(), 1.0);
    assert!(plant.next_sample().unwrap().flags & flags::INPUT_CLAMPED != 0);
    assert_eq!(plant.apply(-5.0).unwrap(), -1.0);
    assert!(plant.next_sample().unwrap().flags & flags::INPUT_CLAMPED != 0);
    assert_eq!(plant.apply(0.7).unwrap(), 0.7);
    assert_eq!(plant.next_sample().unwrap().flags & flags::INPUT_CLAMPED, 0);
    assert!(plant.apply(f64::NAN).is_err());
    assert!(plant.apply(f64::INFINITY).is_err());
    // Shutdown holds 0 V, twice is fine, and the plant then relaxes toward 0.
    plant.apply(1.0).unwrap();
    run(&mut plant, 5_000, |_| 1.0);
    plant.shutdown().unwrap();
    plant.shutdown().unwrap();
    let before = plant.next_sample().unwrap().y_mm;
    for _ in 0..5_000 {
        plant.next_sample().unwrap();
    }
    let after = plant.next_sample().unwrap().y_mm;
    assert!(after < before && after > 0.0, "{before} -> {after}");
}

#[test]
fn sustained_high_voltage_damages_for_good() {
    let p = quiet(&[
        "sim.damage.enabled=true",
        "sim.damage.threshold_v=1.5",
        "sim.damage.grace_s=1.0",
        "sim.damage.time_constant_s=10.0",
    ]);
    let mut healthy_p = p.clone();
    healthy_p.sim.damage.enabled = false;

    // Bursts shorter than the grace do nothing.
    let mut plant = sim_plant(&p, 1, false).unwrap();
    run(
        &mut plant,
        10_000,
        |t| if t % 1.0 < 0.9 { 1.8 } else { 0.0 },
    );
    assert_eq!(plant.damage(), 1.0);
    // Just below the threshold does nothing.
    run(&mut plant, 5_000, |_| 1.49);
    assert_eq!(plant.damage(), 1.0);

    // 5 s above: 4 s past the grace, gain e^{−4/10}.
    let mut plant = sim_plant(&p, 1, false).unwrap();
    let mut healthy = sim_plant(&healthy_p, 1, false).unwrap();
    let hot = |t: f64| if t < 5.0 { 1.8 } else { 0.0 };
    let rows = run(&mut plant, 5_001, hot);
    let good = run(&mut healthy, 5_001, hot);
    let want = (-4.0f64 / 10.0).exp();
    assert!(
        (plant.damage() / want - 1.0).abs() < 1e-3,
        "{}",
        plant.damage()
    );
    let (y, y0) = (rows.last().unwrap().2, good.last().unwrap().2);
    assert!(
        (y / y0 - plant.damage()).abs() < 1e-9,
        "output falls by the damage"
    );
    // It never recovers, and every sample says so.
    let d = plant.damage();
    for _ in 0..5_000 {
        let s = plant.next_sample().unwrap();
        assert!(s.flags & flags::DAMAGED != 0);
        plant.apply(0.0).unwrap();
    }
    assert_eq!(plant.damage(), d);
    // Negative voltages count too.
    let mut plant = sim_plant(&p, 1, false).unwrap();
    run(&mut plant, 3_000, |_| -1.8);
    assert!(plant.damage() < 1.0);
}

#[test]
fn the_sensor_quantises_and_adds_seeded_noise() {
    let p = quiet(&[
        "sim.sensor.resolution_mm=0.005",
        "sim.sensor.noise_sd_mm=0.002",
    ]);
    let mut plant = sim_plant(&p, 11, false).unwrap();
    let rows = run(&mut plant, 20_000, |_| 0.2);
    for r in &rows {
        let q = r.2 / 0.005;
        assert!(
            (q - q.round()).abs() < 1e-9,
            "{} is not a multiple of 5 um",
            r.2
        );
    }
    // Noise alone, at rest: σ as set.
    let p = quiet(&["sim.sensor.noise_sd_mm=0.002"]);
    let mut plant = sim_plant(&p, 11, false).unwrap();
    let ys: Vec<f64> = run(&mut plant, 40_000, |_| 0.0)
        .iter()
        .map(|r| r.2)
        .collect();
    let mean = ys.iter().sum::<f64>() / ys.len() as f64;
    let sd = (ys.iter().map(|y| (y - mean).powi(2)).sum::<f64>() / ys.len() as f64).sqrt();
    assert!(mean.abs() < 1e-4, "{mean}");
    assert!((sd / 0.002 - 1.0).abs() < 0.03, "{sd}");
}

#[test]
fn hysteresis_is_a_play_operator_on_the_displacement() {
    let (w, r) = (0.5, 0.05);
    let p = quiet(&[
        "sim.hysteresis.enabled=true",
        "sim.hysteresis.weight=0.5",
        "sim.hysteresis.play_mm=0.05",
    ]);
    let input = |t: f64| 0.5 * (2.0 * PI * 0.05 * t).sin();
    let mut plant = sim_plant(&p, 1, false).unwrap();
    let mut linear = sim_plant(&quiet(&[]), 1, false).unwrap();
    let with = run(&mut plant, 60_000, input);
    let without = run(&mut linear, 60_000, input);
    let mut widest: f64 = 0.0;
    let mut lagging = 0;
    for i in 1..with.len() {
        let (y, yl) = (with[i].2, without[i].2);
        let gap = y - yl;
        assert!(gap.abs() <= w * r + 1e-12);
        widest = widest.max(gap.abs());
        // The play output trails the linear one: below it while rising, above while falling.
        let rising = yl - without[i - 1].2;
        if gap * rising <= 0.0 {
            lagging += 1;
        }
    }
    assert!(widest > 0.99 * w * r, "{widest}");
    // (Except just after each reversal, while the play takes up its slack.)
    assert!(lagging as f64 > 0.9 * with.len() as f64, "{lagging}");
    // A loop: at the same linear displacement on the way up and down, the outputs differ.
    let mid = |rows: &[(f64, f64, f64)], from: usize| {
        (from..from + 20_000)
            .find(|&i| {
                rows[i - 1].2 < 0.0 && rows[i].2 >= 0.0 || rows[i - 1].2 > 0.0 && rows[i].2 <= 0.0
            })
            .unwrap()
    };
    let k = mid(&without, 25_000);
    assert!((with[k].2 - without[k].2).abs() > 0.9 * w * r);
}

#[test]
fn a_profile_built_in_code_is_checked_not_trusted() {
    let mut p = Profile::default();
    p.sim.input_limit_v = -1.0;
    let err = sim_plant(&p, 1, false).err().unwrap().to_string();
    assert!(err.contains("sim.input_limit_v"), "{err}");
    let mut p = Profile::default();
    p.actuator.d_m2_per_s = f64::NAN;
    assert!(sim_plant(&p, 1, true).is_err());
}

#[test]
fn describe_names_the_plant_and_its_effects() {
    let plant = sim_plant(&Profile::default(), 5, false).unwrap();
    let d = plant.describe();
    for part in [
        "sim trilayer",
        "typical",
        "branches",
        "drying exponential",
        "noise",
        "hysteresis",
        "damage",
        "seed 5",
    ] {
        assert!(d.contains(part), "{part}: {d}");
    }
    assert_eq!(plant.sample_rate_hz(), 1000.0);
    assert!(!d.contains('\n'));
}

#[test]
fn the_static_gain_is_checked_for_every_actuator() {
    // A stiff actuator with a long tail (D tiny): the network still keeps the static gain and
    // reaches it.
    let p = quiet(&["actuator.d_m2_per_s=1e-11"]);
    let mut plant = sim_plant(&p, 1, true).unwrap();
    assert!(plant.branches() > 100);
    let rows = run(&mut plant, 2, |_| 1.0);
    assert!(rows[1].2 > 0.0);
    let a = p.actuator();
    let n = plant.network();
    let c_total = n.c_dl + n.c_n.iter().sum::<f64>();
    assert!((c_total / (a.c * (1.0 + a.h / a.delta)) - 1.0).abs() < 1e-12);
}

/// `sim.model = "second-order"`: model (24) alone, with the coefficients given and the
/// actuator's own for the rest; a run names it, and its step response settles at b2/a2 mm/V.
#[test]
fn the_second_order_model_is_the_plant_a_profile_names() {
    let board = [
        "sim.model=second-order",
        "sim.second_order.a1=22.058",
        "sim.second_order.a2=11.997",
        "sim.second_order.b1=4.428",
        "sim.second_order.b2=14.15646",
    ];
    let p = with(&board);
    let BuiltPlant::Other(mut plant) = simulated_plant(&p, 1, WorkAhead::default()).unwrap() else {
        panic!("model (24) is not the trilayer");
    };
    assert!(
        plant
            .describe()
            .contains("(4.42800 s + 14.15646)/(s^2 + 22.05800 s + 11.99700)"),
        "{}",
        plant.describe()
    );
    // 20 s at 0.5 V: the slow pole (0.558/s) has settled to 1e-5 of the way.
    let mut y = 0.0;
    for _ in 0..20_000 {
        y = plant.next_sample().unwrap().y_mm;
        plant.apply(0.5).unwrap();
    }
    let dc = 14.15646 / 11.997;
    assert!(
        (y - 0.5 * dc).abs() < 1e-4 * dc,
        "y = {y} mm, want {}",
        0.5 * dc
    );
    // Unset coefficients are the actuator's own model (24).
    let own = ThirdOrder::from_actuator(&p.actuator())
        .reduce()
        .scaled(1e3);
    let partial = with(&["sim.model=second-order", "sim.second_order.a1=22.058"]);
    let m = partial.sim.second_order.resolve(&partial.actuator());
    assert_eq!((m.a1, m.a2, m.b1, m.b2), (22.058, own.a2, own.b1, own.b2));
    // The default is the trilayer.
    assert!(matches!(
        simulated_plant(&Profile::default(), 1, WorkAhead::default()).unwrap(),
        BuiltPlant::Sim(_)
    ));
}

/// A `--batch` run and the emulator take the key; openloop, whose report is the trilayer's,
/// refuses it naming the key.
#[test]
fn runs_take_the_second_order_model_and_openloop_refuses_it() {
    let dir = crate::common::Scratch::new("second-order");
    let sum = dir.path("run.json");
    crate::common::run_ok(
        crate::common::ppybench()
            .args(["--batch", "--no-log", "--duration", "2s", "--speed", "max"])
            .args(["--set", "sim.model=second-order"])
            .arg("--summary")
            .arg(&sum),
    );
    let s = crate::common::json(&sum);
    assert!(
        s["plant"].as_str().unwrap().starts_with("linear model y/V"),
        "{s}"
    );
    let out = crate::common::ppybench()
        .args(["openloop", "--input", "sine:0.3@0.5", "--duration", "1s"])
        .args(["--set", "sim.model=second-order"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    crate::common::assert_has(
        &crate::common::stderr(&out),
        "sim.model = \"second-order\" has none of them",
    );
}
