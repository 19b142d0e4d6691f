//! Controllers and identification on plants simulated here, independently of the crate's
//! filters: the model (24) in modal form, discretised exactly for a held voltage at h = 1 ms.

use std::f64::consts::PI;

use nalgebra::{DMatrix, DVector};
use ppybench_core::control::adaptive::Adaptive;
use ppybench_core::control::estimator::PBound;
use ppybench_core::control::filters::{LowPass1, Lti2};
use ppybench_core::control::fixed_mf::{FixedMf, ModelFollowingLaw};
use ppybench_core::control::identify::{read_theta_file, theta_file_text, Identified, Identifier};
use ppybench_core::control::pid::Pid;
use ppybench_core::control::{build, BuiltController, ControlInput, Controller};
use ppybench_core::control::{ControllerConfig, ControllerKind};
use ppybench_core::experiment::profile::Profile;
use ppybench_core::model::network::{choose_branches, Network};
use ppybench_core::model::Actuator;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};

const H: f64 = 1e-3;
const V_LIMIT: f64 = 1.6;
/// θ of the typical actuator (`ppybench model`).
const TYPICAL: [f64; 4] = [4.21948, 1.45959, 1.83349, 5.01834];

/// y/V = (b1 s + b2)/(s² + a1 s + a2) with distinct real poles, as two modes, each exact for a
/// voltage held over the step.
struct Plant24 {
    decay: [f64; 2],
    gain: [f64; 2],
    modes: [f64; 2],
}

impl Plant24 {
    fn new(theta: [f64; 4], h: f64) -> Plant24 {
        let [a1, a2, b1, b2] = theta;
        let disc = (a1 * a1 - 4.0 * a2).sqrt();
        assert!(disc > 0.0, "this plant needs distinct real poles");
        let p = [(-a1 + disc) / 2.0, (-a1 - disc) / 2.0];
        let residue = [
            (b1 * p[0] + b2) / (p[0] - p[1]),
            (b1 * p[1] + b2) / (p[1] - p[0]),
        ];
        Plant24 {
            decay: p.map(|pi| (pi * h).exp()),
            gain: [0, 1].map(|i| residue[i] * (p[i] * h).exp_m1() / p[i]),
            modes: [0.0; 2],
        }
    }
}

trait SimPlant {
    /// Output now, mm.
    fn y(&self) -> f64;
    /// Hold `v` volts over one step.
    fn hold(&mut self, v: f64);
    /// The actuator's own output, mm (what the metrics judge).
    fn y_true(&self) -> f64 {
        self.y()
    }
}

impl SimPlant for Plant24 {
    fn y(&self) -> f64 {
        self.modes[0] + self.modes[1]
    }

    fn hold(&mut self, v: f64) {
        for i in 0..2 {
            self.modes[i] = self.decay[i] * self.modes[i] + self.gain[i] * v;
        }
    }
}

/// A plant seen through the runner's output low-pass, as the controller sees it (the metrics
/// here judge the actuator's own output). The low-pass ramps between samples: exact for a
/// sampled continuous y, which is what the matched estimator assumes.
struct Filtered<P> {
    inner: P,
    lp: LowPass1,
}

impl<P: SimPlant> Filtered<P> {
    fn new(inner: P, corner_hz: f64) -> Self {
        Filtered {
            inner,
            lp: LowPass1::new(corner_hz, H),
        }
    }
}

impl<P: SimPlant> SimPlant for Filtered<P> {
    fn y(&self) -> f64 {
        self.lp.output()
    }

    fn y_true(&self) -> f64 {
        self.inner.y_true()
    }

    fn hold(&mut self, v: f64) {
        self.inner.hold(v);
        self.lp.step_ramp(self.inner.y());
    }
}

/// The ideal trilayer: eq. (17) as its RC network (series R, double layer, diffusion branches
/// chosen within 0.5 % of eq. (16) up to 100 Hz), states the capacitor charges, y = C_m·Q.
struct FullModel {
    phi: DMatrix<f64>,
    gamma: DVector<f64>,
    q: DVector<f64>,
    cm_mm: f64,
    static_gain_mm_per_v: f64,
}

impl FullModel {
    fn new(p: &Actuator, h: f64) -> FullModel {
        let net = Network::new(p, choose_branches(p, 1e-3, 100.0, 0.005, 400));
        let n = net.branches() + 1;
        // dq_dl/dt = (V − u)/R − Σ i_k, dq_k/dt = i_k, u = q_dl/C_dl, i_k = (u − q_k/C_k)/R_b;
        // exponential of [[A, B], [0, 0]]·h for the held voltage.
        let mut m = DMatrix::zeros(n + 1, n + 1);
        m[(0, 0)] = -1.0 / (net.r * net.c_dl);
        m[(0, n)] = 1.0 / net.r;
        for (k, &ck) in net.c_n.iter().enumerate() {
            m[(0, 0)] -= 1.0 / (net.r_b * net.c_dl);
            m[(0, k + 1)] += 1.0 / (net.r_b * ck);
            m[(k + 1, 0)] += 1.0 / (net.r_b * net.c_dl);
            m[(k + 1, k + 1)] -= 1.0 / (net.r_b * ck);
        }
        let e = (m * h).exp();
        FullModel {
            phi: e.view((0, 0), (n, n)).into_owned(),
            gamma: e.view((0, n), (n, 1)).column(0).into_owned(),
            q: DVector::zeros(n),
            cm_mm: net.cm * 1e3,
            static_gain_mm_per_v: net.static_gain() * 1e3,
        }
    }
}

impl SimPlant for FullModel {
    fn y(&self) -> f64 {
        self.cm_mm * self.q.sum()
    }

    fn hold(&mut self, v: f64) {
        self.q = &self.phi * &self.q + &self.gamma * v;
    }
}

fn sines(terms: &[(f64, f64)], t: f64) -> f64 {
    terms
        .iter()
        .map(|&(amp, hz)| amp * (2.0 * PI * hz * t).sin())
        .sum()
}

/// The paper's batch one: 0.5 sin(πt) + 0.5 sin(0.2πt) mm.
const BATCH_ONE: &[(f64, f64)] = &[(0.5, 0.5), (0.5, 0.1)];

#[derive(Default)]
struct Run {
    /// ∫|y − y_m| and ∫|y_m| over the last `window` seconds.
    err: f64,
    ym: f64,
    max_abs_v: f64,
    max_abs_y: f64,
    max_trace: f64,
    saturated: u64,
    theta_lo: f64,
    theta_hi: f64,
    /// Samples on which some θ̂_i sat at a projection bound.
    pinned: u64,
}

impl Run {
    fn ea(&self) -> f64 {
        self.err / self.ym
    }
}

/// Close the loop as the runner does: sample → y_m = G_m r → controller → guard → plant.
/// `noise(t)` is added to the measured output.
fn closed_loop(
    ctrl: &mut dyn Controller,
    plant: &mut dyn SimPlant,
    reference: &dyn Fn(f64) -> f64,
    seconds: f64,
    window: f64,
    noise: &mut dyn FnMut(f64) -> f64,
) -> Run {
    let cfg = ControllerConfig::default();
    let rm = &cfg.reference_model;
    let mut gm = Lti2::new([rm.b1m, rm.b2m], [rm.a1m, rm.a2m], H);
    let steps = (seconds / H).round() as u64;
    let from = steps - (window / H).round() as u64;
    let mut run = Run {
        theta_lo: f64::INFINITY,
        theta_hi: f64::NEG_INFINITY,
        ..Run::default()
    };
    let mut v_applied = 0.0;
    for k in 0..steps {
        let t = k as f64 * H;
        let y_true = plant.y_true();
        let y = plant.y() + noise(t);
        let r = reference(t);
        let ym = gm.step(r);
        let v = ctrl.update(&ControlInput {
            r,
            ym,
            y,
            h: H,
            v_applied,
        });
        assert!(v.is_finite(), "non-finite command at t = {t}");
        v_applied = v.clamp(-V_LIMIT, V_LIMIT);
        if v_applied != v {
            run.saturated += 1;
        }
        plant.hold(v_applied);
        run.max_abs_v = run.max_abs_v.max(v.abs());
        run.max_abs_y = run.max_abs_y.max(y_true.abs());
        if let Some(est) = ctrl.estimate() {
            run.max_trace = run.max_trace.max(est.trace_p);
            for th in est.theta {
                assert!(th.is_finite(), "non-finite θ̂ at t = {t}");
                run.theta_lo = run.theta_lo.min(th);
                run.theta_hi = run.theta_hi.max(th);
            }
            let (m, big_m) = (cfg.estimator.theta_min, cfg.estimator.theta_max);
            if est.theta.iter().any(|&th| th <= m || th >= big_m) {
                run.pinned += 1;
            }
        }
        if k >= from {
            run.err += (y_true - ym).abs();
            run.ym += ym.abs();
        }
    }
    run
}

/// [`closed_loop`] on the paper's batch-one reference, without sensor noise.
fn batch_one(
    ctrl: &mut dyn Controller,
    plant: &mut dyn SimPlant,
    seconds: f64,
    window: f64,
) -> Run {
    closed_loop(
        ctrl,
        plant,
        &|t| sines(BATCH_ONE, t),
        seconds,
        window,
        &mut no_noise,
    )
}

fn no_noise(_: f64) -> f64 {
    0.0
}

fn rel_err(got: [f64; 4], want: [f64; 4]) -> f64 {
    got.iter()
        .zip(want)
        .map(|(g, w)| ((g - w) / w).abs())
        .fold(0.0, f64::max)
}

fn pe_run(cfg: &ControllerConfig, seconds: f64) -> (Adaptive, Run) {
    let mut ctrl = Adaptive::new(cfg, H);
    let mut plant = Plant24::new(TYPICAL, H);
    let run = batch_one(&mut ctrl, &mut plant, seconds, 100.0);
    (ctrl, run)
}

/// The estimator without a prior (plain forgetting: on batch one the trace cap never acts),
/// whose θ̂ is the data's alone.
fn plain_forgetting() -> ControllerConfig {
    let mut cfg = ControllerConfig::default();
    cfg.estimator.bound = PBound::Trace;
    cfg
}

/// The frequency response of model (24) with θ at ω rad/s.
fn response(theta: [f64; 4], w: f64) -> nalgebra::Complex<f64> {
    let s = nalgebra::Complex::new(0.0, w);
    (theta[2] * s + theta[3]) / (s * s + theta[0] * s + theta[1])
}

#[test]
fn adaptive_converges_to_the_true_theta_and_follows_the_model() {
    let (ctrl, run) = pe_run(&plain_forgetting(), 300.0);
    let theta = ctrl.estimator().theta();
    eprintln!(
        "θ̂ {theta:?}: max rel err {:.2e}; e_a {:.3e}; max |V| {:.3} V; max trace(P) {:.3e}",
        rel_err(theta, TYPICAL),
        run.ea(),
        run.max_abs_v,
        run.max_trace
    );
    assert!(rel_err(theta, TYPICAL) < 0.01, "θ̂ {theta:?}");
    assert!(run.ea() < 0.005, "e_a {}", run.ea());
    assert_eq!(run.saturated, 0);
    assert_eq!(ctrl.estimator().trace_caps(), 0);
    // What the TUI shows: the estimated poles and zero are the plant's.
    let est = ctrl.estimate().unwrap();
    let truth = ppybench_core::model::SecondOrder::from_theta(TYPICAL);
    for (got, want) in est.poles().iter().zip(truth.poles()) {
        assert!((got - want).norm() < 0.01 * want.norm(), "{got} vs {want}");
    }
    assert!((est.zero() - truth.zero()).abs() < 0.01 * truth.zero().abs());
    let bounds = ControllerConfig::default().estimator;
    assert!(est
        .theta
        .iter()
        .all(|&th| th > bounds.theta_min && th < bounds.theta_max));
}

#[test]
fn with_stabilized_forgetting_the_estimate_has_the_plants_response_where_the_data_are() {
    // The default estimator's prior holds the weakly excited direction part of the way to θ0
    // (its share P/p_max there is about a tenth): θ̂ differs from θ by a few per cent, but its
    // response at the reference's frequencies, which is what the data determine, is the
    // plant's, and the loop tracks as well.
    let (ctrl, run) = pe_run(&ControllerConfig::default(), 300.0);
    let theta = ctrl.estimator().theta();
    eprintln!(
        "stabilized: θ̂ {theta:?}: max rel err {:.2e}; e_a {:.3e}",
        rel_err(theta, TYPICAL),
        run.ea()
    );
    assert!(rel_err(theta, TYPICAL) < 0.05, "θ̂ {theta:?}");
    for w in [PI, 0.2 * PI] {
        let (got, want) = (response(theta, w), response(TYPICAL, w));
        assert!(
            (got / want - 1.0).norm() < 0.005,
            "at {w} rad/s: {got} vs {want}"
        );
    }
    assert!(run.ea() < 0.005, "e_a {}", run.ea());
    assert_eq!(run.saturated, 0);
}

/// Four hours on the paper's non-exciting reference 2 sin(πt) (Fig. 16), the plant (24)
/// without noise: P stays bounded by the estimator's bound, and so do θ̂, V and y.
fn non_pe_four_hours(bound: PBound) -> (Adaptive, Run) {
    let mut cfg = ControllerConfig::default();
    cfg.estimator.bound = bound;
    let mut ctrl = Adaptive::new(&cfg, H);
    let mut plant = Plant24::new(TYPICAL, H);
    let run = closed_loop(
        &mut ctrl,
        &mut plant,
        &|t| 2.0 * (PI * t).sin(),
        4.0 * 3600.0,
        100.0,
        &mut no_noise,
    );
    let est = ctrl.estimator();
    let e = &cfg.estimator;
    eprintln!(
        "non-PE 4 h, {bound:?}: e_a {:.3e}, max |V| {:.3}, max |y| {:.3}, max trace {:.3e}, final trace {:.3e}, λ_max {:.3e}, caps {}, θ̂ {:?} in [{:.3e}, {:.3e}]",
        run.ea(),
        run.max_abs_v,
        run.max_abs_y,
        run.max_trace,
        est.trace_p(),
        est.lambda_max(),
        est.trace_caps(),
        est.theta(),
        run.theta_lo,
        run.theta_hi
    );
    assert_eq!(est.p_resets(), 0);
    let p = est.p();
    let m = nalgebra::Matrix4::from_fn(|i, j| p[i][j]);
    assert!(m.symmetric_eigenvalues().min() > 0.0, "P lost definiteness");
    assert!(run.theta_lo >= e.theta_min && run.theta_hi <= e.theta_max);
    // Bounded, and still tracking: 2 mm of reference needs well under the 1.6 V limit.
    assert!(run.max_abs_v < V_LIMIT, "max |V| {}", run.max_abs_v);
    assert!(run.max_abs_y < 3.0, "max |y| {}", run.max_abs_y);
    assert!(run.ea() < 0.01, "e_a {}", run.ea());
    (ctrl, run)
}

#[test]
fn non_pe_reference_keeps_p_below_p_max_for_four_hours() {
    let (ctrl, run) = non_pe_four_hours(PBound::Stabilized);
    let e = ControllerConfig::default().estimator;
    let est = ctrl.estimator();
    let p = est.p();
    let eig = nalgebra::Matrix4::from_fn(|i, j| p[i][j]).symmetric_eigenvalues();
    // Every eigenvalue within the bound (trace ≤ 4·p_max all the way), the unexcited ones
    // near it, and the bound reported as acting; the trace cap never used.
    assert!(eig.max() <= e.p_max * (1.0 + 1e-12), "{eig:?}");
    assert!(run.max_trace <= 4.0 * e.p_max, "{}", run.max_trace);
    assert!(eig.max() > 0.5 * e.p_max, "{eig:?}");
    assert!(est.bound_active());
    assert!((est.lambda_max() / eig.max() - 1.0).abs() < 1e-3);
    assert_eq!(est.trace_caps(), 0);
}

#[test]
fn non_pe_reference_with_the_trace_cap_keeps_the_trace_bounded() {
    let (ctrl, run) = non_pe_four_hours(PBound::Trace);
    let e = ControllerConfig::default().estimator;
    assert!(run.max_trace <= e.trace_max * (1.0 + 1e-9));
    assert!(
        ctrl.estimator().trace_caps() > 0,
        "the unexcited directions should reach the cap"
    );
}

#[test]
fn projection_holds_theta_in_bounds_through_noise_bursts() {
    let cfg = ControllerConfig::default();
    let e = &cfg.estimator;
    let mut ctrl = Adaptive::new(&cfg, H);
    let mut plant = Plant24::new(TYPICAL, H);
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    let big = Normal::new(0.0, 2.0).unwrap();
    // 2 mm of white noise (four times the reference) for 5 s in every 30 s, from t = 60 s.
    let mut noise = |t: f64| {
        if t > 60.0 && t < 240.0 && t % 30.0 < 5.0 {
            big.sample(&mut rng)
        } else {
            0.0
        }
    };
    let run = closed_loop(
        &mut ctrl,
        &mut plant,
        &|t| sines(BATCH_ONE, t),
        540.0,
        100.0,
        &mut noise,
    );
    eprintln!(
        "bursts: θ̂ in [{:.3e}, {:.3e}], pinned samples {}, saturated {}, max |y| {:.3}, final θ̂ {:?}, e_a {:.3e}",
        run.theta_lo,
        run.theta_hi,
        run.pinned,
        run.saturated,
        run.max_abs_y,
        ctrl.estimator().theta(),
        run.ea()
    );
    assert!(run.theta_lo >= e.theta_min && run.theta_hi <= e.theta_max);
    assert!(
        run.pinned > 0,
        "the bursts should drive some θ̂_i to a bound"
    );
    assert!(run.max_abs_y < 10.0);
    // Once the noise stops, the loop re-learns the plant and follows G_m again.
    assert!(rel_err(ctrl.estimator().theta(), TYPICAL) < 0.05);
    assert!(run.ea() < 0.02, "e_a {}", run.ea());
}

/// The continuous law (30) from rest, for r = sin(ω_r t) and y = y_amp·sin(ω_y t): the direct
/// part plus x = (c/b̂1)/(s + p) of each sine, in closed form (finite for any p ≥ 0).
fn law30_exact(theta: [f64; 4], t: f64, w_r: f64, y_amp: f64, w_y: f64) -> f64 {
    let rm = ControllerConfig::default().reference_model;
    let [a1, a2, b1, b2] = theta;
    let p = b2 / b1;
    let c_r = rm.b2m - rm.b1m * p;
    let c_y = (rm.a2m - a2) - (rm.a1m - a1) * p;
    // (1/(s + p))[sin ωt] from rest.
    let lag =
        |w: f64| ((p * (w * t).sin() - w * (w * t).cos()) + w * (-p * t).exp()) / (p * p + w * w);
    let r = (w_r * t).sin();
    let y = y_amp * (w_y * t).sin();
    (rm.b1m * r - (rm.a1m - a1) * y) / b1 + (c_r * lag(w_r) - c_y * y_amp * lag(w_y)) / b1
}

#[test]
fn law_discretisation_is_stable_and_accurate_for_poles_from_1e_minus7_to_1e7() {
    let rm = ControllerConfig::default().reference_model;
    let (w_r, y_amp, w_y) = (PI, 0.3, 1.3);
    for k in -7..=7 {
        // b̂1, b̂2 inside [1e-3, 1e4] with b̂2/b̂1 = 10^k; the extremes sit on the bounds.
        let b1 = 10f64.powf(-3.0 + (7 - k) as f64 / 2.0);
        let b2 = b1 * 10f64.powi(k);
        let theta = [TYPICAL[0], TYPICAL[1], b1, b2];
        let mut law = ModelFollowingLaw::new(&rm);
        let mut v_last = 0.0;
        let mut worst: f64 = 0.0;
        let mut peak: f64 = 0.0;
        for n in 0..20_000 {
            let t = n as f64 * H;
            let r = (w_r * t).sin();
            let y = y_amp * (w_y * t).sin();
            let v = law.update(theta, r, y, v_last, H);
            v_last = v;
            let want = law30_exact(theta, t, w_r, y_amp, w_y);
            assert!(v.is_finite(), "pole 1e{k}: non-finite output at t = {t}");
            worst = worst.max((v - want).abs());
            peak = peak.max(want.abs());
        }
        // Exact for inputs ramping between samples; what is left is the sines' curvature over
        // one step (at most ~1e-3 of the output, where a fast pole makes (30) nearly static).
        // Forward Euler on the same law diverges from p = 2/h = 2000 rad/s on.
        eprintln!("pole 1e{k} rad/s: worst error {worst:.2e} of peak {peak:.2e}");
        assert!(
            worst <= 3e-3 * peak,
            "pole 1e{k} rad/s: error {worst:.3e} of {peak:.3e}"
        );
    }
}

#[test]
fn adaptive_stays_bounded_from_extreme_initial_estimates_and_learns_from_poor_ones() {
    let run_from = |theta0: [f64; 4]| {
        let mut cfg = ControllerConfig::default();
        cfg.estimator.theta0 = theta0;
        let mut ctrl = Adaptive::new(&cfg, H);
        let mut plant = Plant24::new(TYPICAL, H);
        let run = batch_one(&mut ctrl, &mut plant, 300.0, 100.0);
        eprintln!(
            "θ0 {theta0:?}: e_a {:.3e}, saturated {}, θ̂ {:?}",
            run.ea(),
            run.saturated,
            ctrl.estimator().theta()
        );
        assert!(run.theta_lo >= 1e-3 && run.theta_hi <= 1e4);
        // The guard bounds V, the plant is stable: y stays within 1.6 V × 3.44 mm/V.
        assert!(
            run.max_abs_y <= 5.6,
            "θ0 {theta0:?}: max |y| {}",
            run.max_abs_y
        );
        run
    };
    // On the bounds: finite and bounded (some of these barely excite the plant, so certainty
    // equivalence can sit near them for a long time — the loop must not blow up meanwhile).
    for theta0 in [
        [1e-3, 1e-3, 1e-3, 1e4],
        [1e4, 1e4, 1e4, 1e-3],
        [1e-3, 1e4, 1e-3, 1e-3],
        [1e4, 1e-3, 1e4, 1e4],
    ] {
        run_from(theta0);
    }
    // A factor of three off, either way: it learns the plant and follows G_m.
    for k in [
        [1.0 / 3.0, 3.0, 1.0 / 3.0, 3.0],
        [3.0, 1.0 / 3.0, 3.0, 1.0 / 3.0],
        [3.0; 4],
        [1.0 / 3.0; 4],
    ] {
        let theta0: [f64; 4] = std::array::from_fn(|i| TYPICAL[i] * k[i]);
        let run = run_from(theta0);
        assert!(run.ea() < 0.01, "θ0 {theta0:?}: e_a {}", run.ea());
    }
}

#[test]
fn pid_with_the_paper_gains_is_stable_and_tracks() {
    let cfg = ControllerConfig::default();
    let mut pid = Pid::new(&cfg.pid, V_LIMIT, H);
    let mut plant = Plant24::new(TYPICAL, H);
    let run = batch_one(&mut pid, &mut plant, 200.0, 100.0);
    eprintln!("PID: e_a {:.3e}, max |V| {:.3}", run.ea(), run.max_abs_v);
    assert_eq!(run.saturated, 0);
    assert!(run.max_abs_y < 1.0);
    // Gains tuned for the real actuator; on (24) they leave about 19 % (the paper: 7 % at t = 0).
    assert!(run.ea() < 0.25, "e_a {}", run.ea());
    assert!(pid.estimate().is_none());
}

#[test]
fn fixed_model_following_with_the_true_theta_follows_g_m() {
    let cfg = ControllerConfig::default();
    let mut ctrl = FixedMf::new(&cfg.reference_model, TYPICAL).unwrap();
    let mut plant = Plant24::new(TYPICAL, H);
    let run = batch_one(&mut ctrl, &mut plant, 200.0, 100.0);
    eprintln!(
        "fixed-mf: e_a {:.3e}, max |V| {:.3}",
        run.ea(),
        run.max_abs_v
    );
    assert!(run.ea() < 0.005, "e_a {}", run.ea());
    // With a 30 % error in every parameter it is still stable, just less accurate.
    let off = [0.7, 1.3, 0.7, 1.3];
    let theta: [f64; 4] = std::array::from_fn(|i| TYPICAL[i] * off[i]);
    let mut ctrl = FixedMf::new(&cfg.reference_model, theta).unwrap();
    let mut plant = Plant24::new(TYPICAL, H);
    let run = batch_one(&mut ctrl, &mut plant, 200.0, 100.0);
    eprintln!("fixed-mf, θ off by 30 %: e_a {:.3e}", run.ea());
    assert!(run.max_abs_y < 1.0 && run.ea() < 0.5, "e_a {}", run.ea());
    assert!(FixedMf::new(&cfg.reference_model, [1.0, 0.0, 1.0, 1.0]).is_err());
}

#[test]
fn pid_anti_windup_bounds_the_integrator_while_saturated() {
    let cfg = ControllerConfig::default();
    let mut pid = Pid::new(&cfg.pid, V_LIMIT, H);
    let mut plant = Plant24::new(TYPICAL, H);
    let mut v_applied = 0.0;
    let mut max_integral: f64 = 0.0;
    let mut left_limit_at = None;
    // y_m = 20 mm for 60 s (1.6 V gives 5.5 mm at most), then 0.
    for k in 0..90_000 {
        let t = k as f64 * H;
        let ym = if t < 60.0 { 20.0 } else { 0.0 };
        let v = pid.update(&ControlInput {
            r: ym,
            ym,
            y: plant.y(),
            h: H,
            v_applied,
        });
        v_applied = v.clamp(-V_LIMIT, V_LIMIT);
        plant.hold(v_applied);
        max_integral = max_integral.max(pid.integrator().abs());
        if t >= 60.0 && left_limit_at.is_none() && v < V_LIMIT {
            left_limit_at = Some(t - 60.0);
        }
    }
    assert!(max_integral <= V_LIMIT, "integrator reached {max_integral}");
    assert!(pid.frozen_steps() > 50_000);
    // Without anti-windup the integrator would hold about 6·15·60 = 5400 V·… and take minutes.
    let delay = left_limit_at.expect("the output never left the limit");
    assert!(
        delay < 0.01,
        "left the limit {delay} s after the reference dropped"
    );
    assert!(
        plant.y().abs() < 0.05,
        "did not settle back: y = {}",
        plant.y()
    );
}

/// An open-loop identification run on `plant` with the profile's default input.
fn identify_on(
    plant: &mut dyn SimPlant,
    seconds: f64,
    noise: &mut dyn FnMut() -> f64,
) -> Identified {
    let profile = Profile::default();
    let input: ppybench_core::signal::Signal = profile.controller.identify.input.parse().unwrap();
    let mut id = Identifier::new(&profile.controller.estimator, H);
    let mut v_applied = 0.0;
    for k in 0..(seconds / H).round() as u64 {
        let y = plant.y() + noise();
        id.push(v_applied, y).unwrap();
        v_applied = input.at(k as f64 * H).clamp(-V_LIMIT, V_LIMIT);
        plant.hold(v_applied);
    }
    id.finish().unwrap()
}

#[test]
fn identification_recovers_theta_and_static_gain() {
    let mut plant = Plant24::new(TYPICAL, H);
    let got = identify_on(&mut plant, 120.0, &mut || 0.0);
    let truth = ppybench_core::model::SecondOrder::from_theta(TYPICAL);
    eprintln!(
        "identified (noise-free) {got:?}: max rel err {:.2e}",
        rel_err(got.theta, TYPICAL)
    );
    assert!(rel_err(got.theta, TYPICAL) < 0.02, "{got:?}");
    assert!((got.static_gain_mm_per_v / truth.static_gain() - 1.0).abs() < 0.1);
    assert!(got.fit_percent > 99.0, "fit {}", got.fit_percent);
    assert_eq!(got.samples, 120_000);

    // The sensor of the paper: 5 µm resolution, here with 2 µm of noise on top.
    let mut rng = rand::rngs::StdRng::seed_from_u64(3);
    let nd = Normal::new(0.0, 0.002).unwrap();
    let mut plant = Plant24::new(TYPICAL, H);
    let mut noisy = || nd.sample(&mut rng) + (rng.random::<f64>() - 0.5) * 0.005;
    let got = identify_on(&mut plant, 120.0, &mut noisy);
    eprintln!(
        "identified (noisy) {got:?}: max rel err {:.2e}",
        rel_err(got.theta, TYPICAL)
    );
    assert!(rel_err(got.theta, TYPICAL) < 0.05, "{got:?}");
    assert!((got.static_gain_mm_per_v / truth.static_gain() - 1.0).abs() < 0.1);
}

#[test]
fn identification_refuses_poor_data() {
    let cfg = Profile::default().controller.estimator;
    let mut id = Identifier::new(&cfg, H);
    for _ in 0..100 {
        id.push(0.1, 0.0).unwrap();
    }
    let err = id.finish().unwrap_err().to_string();
    assert!(err.contains("at least"), "{err}");
    assert!(id.push(f64::NAN, 0.0).is_err());

    // One sine excites two parameters' worth: not enough for four.
    let mut id = Identifier::new(&cfg, H);
    let mut plant = Plant24::new(TYPICAL, H);
    let mut v = 0.0;
    for k in 0..60_000 {
        id.push(v, plant.y()).unwrap();
        v = 0.5 * (PI * k as f64 * H).sin();
        plant.hold(v);
    }
    let err = id.finish().unwrap_err().to_string();
    assert!(err.contains("not rich enough"), "{err}");
}

/// A directory of the test's own in the temporary one, removed when dropped (also when the test
/// fails).
struct TempDir(std::path::PathBuf);

impl TempDir {
    fn new() -> TempDir {
        let dir = std::env::temp_dir().join(format!("ppybench-controllers-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        TempDir(dir)
    }

    fn path(&self, name: &str) -> std::path::PathBuf {
        self.0.join(name)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

#[test]
fn theta_file_round_trips_and_bad_files_name_line_and_field() {
    let id = Identified {
        theta: [4.219_481_234_567_89, 1.459_59, 1.833_49, 5.018_34],
        fit_percent: 98.7,
        static_gain_mm_per_v: 5.018_34 / 1.459_59,
        samples: 120_000,
    };
    let dir = TempDir::new();
    let path = dir.path("theta.toml");
    let text = theta_file_text(&id, "identified on sim, 120 s\nprofile typical");
    std::fs::write(&path, &text).unwrap();
    assert!(text.lines().take(4).all(|l| l.starts_with('#')), "{text}");
    assert!(text.contains("# profile typical"));
    assert!(text.contains("\na1 = "));
    assert_eq!(read_theta_file(&path).unwrap(), id.theta);

    let cases: &[(&str, &str)] = &[
        (
            "# c\na1 = 4.2\na2 = 1.4\nb1 = -1.8\nb2 = 5.0\n",
            "4: b1 must be",
        ),
        ("a1 = 4.2\na2 = 0\nb1 = 1.8\nb2 = 5.0\n", "2: a2 must be"),
        ("a1 = 4.2\na2 = 1.4\nb1 = 1.8\nb2 = nan\n", "4: b2 must be"),
        ("a1 = 4.2\na2 = 1.4\nb1 = 1.8\nb2 = \"five\"\n", ":4:"),
        ("a1 = 4.2\na2 = 1.4\nb1 = 1.8\nb3 = 5.0\n", ":4:"),
        ("a1 = 4.2\na2 = 1.4\nb1 = 1.8\n", "b2"),
    ];
    for (i, (body, want)) in cases.iter().enumerate() {
        let bad = dir.path(&format!("bad{i}.toml"));
        std::fs::write(&bad, body).unwrap();
        let err = read_theta_file(&bad).unwrap_err().to_string();
        assert!(err.contains(&bad.display().to_string()), "{err}");
        assert!(err.contains(want), "case {i}: '{err}' lacks '{want}'");
    }
    // Issue 20, U6: finite and > 0 but no actuator's (a1 = 1e300, b2 = 1e-300 were accepted).
    let cases: &[(&str, &str)] = &[
        (
            "a1 = 1e300\na2 = 1e9\nb1 = 1.8\nb2 = 1e-300\n",
            ":1: a1 must be within 1e-8 … 1e7 1/s (got 1e300)",
        ),
        (
            "a1 = 4.2\na2 = 1.4\nb1 = 1.8\nb2 = 1e-300\n",
            ":4: b2 must be within 1e-23 … 1e12 mm/(V s²) (got 1e-300)",
        ),
        (
            "a1 = 4.2\na2 = 1e12\nb1 = 1.8\nb2 = 5.0\n",
            ":2: a2 must be within 1e-17 … 1e11 1/s²",
        ),
    ];
    for (i, (body, want)) in cases.iter().enumerate() {
        let bad = dir.path(&format!("range{i}.toml"));
        std::fs::write(&bad, body).unwrap();
        let err = read_theta_file(&bad).unwrap_err().to_string();
        assert!(
            err.contains(&format!("{}{want}", bad.display())),
            "case {i}: {err}"
        );
    }
    let missing = read_theta_file(&dir.path("missing.toml")).unwrap_err();
    assert!(missing.to_string().contains("missing.toml"));
}

#[test]
fn build_picks_the_kind_and_fixed_mf_needs_theta() {
    let mut cfg = ControllerConfig::default();
    for (kind, name) in [
        (ControllerKind::Adaptive, "adaptive"),
        (ControllerKind::Pid, "pid"),
        (ControllerKind::FixedMf, "fixed-mf"),
    ] {
        cfg.kind = kind;
        let built = build(&cfg, V_LIMIT, H, Some(TYPICAL)).unwrap();
        let matches_kind = matches!(
            (&built, kind),
            (BuiltController::Adaptive(_), ControllerKind::Adaptive)
                | (BuiltController::Pid(_), ControllerKind::Pid)
                | (BuiltController::FixedMf(_), ControllerKind::FixedMf)
        );
        assert!(matches_kind, "{name}");
        let c = built.as_dyn();
        assert_eq!(c.name(), name);
        assert!(!c.describe().is_empty());
    }
    cfg.kind = ControllerKind::FixedMf;
    let err = build(&cfg, V_LIMIT, H, None).err().unwrap().to_string();
    assert!(err.contains("fixed-mf"), "{err}");
    assert!(build(&cfg, V_LIMIT, H, Some([1.0, -1.0, 1.0, 1.0])).is_err());
    assert!(build(&cfg, V_LIMIT, 0.0, Some(TYPICAL)).is_err());
}

/// One list of controllers: each name parses back to its kind, is the profile's (serde) name
/// and the built controller's, and an unknown name is refused with the list.
#[test]
fn the_controller_names_are_one_list() {
    let mut cfg = ControllerConfig::default();
    for kind in ControllerKind::ALL {
        let name = kind.as_str();
        assert_eq!(name.parse::<ControllerKind>(), Ok(kind));
        assert_eq!(kind.to_string(), name);
        assert_eq!(serde_json::to_string(&kind).unwrap(), format!("\"{name}\""));
        cfg.kind = kind;
        let built = build(&cfg, V_LIMIT, H, Some(TYPICAL)).unwrap();
        assert_eq!(built.as_dyn().name(), name);
    }
    let names: Vec<&str> = ControllerKind::ALL.iter().map(|k| k.as_str()).collect();
    assert_eq!(ControllerKind::names(), names.join(", "));
    assert!(ControllerKind::names().starts_with("adaptive, pid, fixed-mf"));
    // The key table's range, built at compile time: `"a"`, `"b"` or `"c"`.
    let quoted: Vec<String> = names.iter().map(|n| format!("`\"{n}\"`")).collect();
    let (last, rest) = quoted.split_last().unwrap();
    assert_eq!(
        ppybench_core::control::KIND_RANGE,
        format!("{} or {last}", rest.join(", "))
    );
    let err = "lqr".parse::<ControllerKind>().unwrap_err().to_string();
    assert_eq!(
        err,
        format!(
            "unknown controller 'lqr'; expected one of {}",
            names.join(", ")
        )
    );
    assert!("Adaptive".parse::<ControllerKind>().is_err());
}

#[test]
fn on_the_full_model_identification_finds_its_static_gain_and_the_controllers_track() {
    let p = Actuator::table_one();
    let mut plant = FullModel::new(&p, H);
    let sg = plant.static_gain_mm_per_v;
    let got = identify_on(&mut plant, 120.0, &mut || 0.0);
    eprintln!("full model: identified {got:?}, true static gain {sg:.4} mm/V");
    // Eq. (16) is not (24): its static gain (3.82 mm/V) is not the reduced model's (3.44).
    assert!((got.static_gain_mm_per_v / sg - 1.0).abs() < 0.05);
    assert!(got.fit_percent > 95.0, "fit {}", got.fit_percent);

    let cfg = ControllerConfig::default();
    let mut fixed = FixedMf::new(&cfg.reference_model, got.theta).unwrap();
    let mut adaptive = Adaptive::new(&cfg, H);
    let mut pid = Pid::new(&cfg.pid, V_LIMIT, H);
    let controllers: [(&str, &mut dyn Controller, f64); 3] = [
        ("fixed-mf", &mut fixed, 0.02),
        ("adaptive", &mut adaptive, 0.02),
        ("pid", &mut pid, 0.25),
    ];
    for (name, ctrl, limit) in controllers {
        let mut plant = FullModel::new(&p, H);
        let run = batch_one(ctrl, &mut plant, 300.0, 100.0);
        eprintln!(
            "full model, {name}: e_a {:.3e}, max |V| {:.3}",
            run.ea(),
            run.max_abs_v
        );
        assert!(run.ea() < limit, "{name}: e_a {}", run.ea());
    }
}

#[test]
fn behind_the_runners_30_hz_output_filter_the_matched_estimator_still_finds_the_plant() {
    // Plain forgetting, so that θ̂ is the data's alone and any bias is the filter's.
    let cfg = plain_forgetting();
    let run_with = |ctrl: &mut dyn Controller| {
        let mut plant = Filtered::new(Plant24::new(TYPICAL, H), 30.0);
        batch_one(ctrl, &mut plant, 300.0, 100.0)
    };
    let mut matched = Adaptive::with_output_filter(&cfg, H, Some(30.0));
    let run = run_with(&mut matched);
    let theta = matched.estimator().theta();
    eprintln!("30 Hz filter, matched: θ̂ {theta:?}, e_a {:.3e}", run.ea());
    assert!(rel_err(theta, TYPICAL) < 0.01, "θ̂ {theta:?}");
    assert!(run.ea() < 0.005, "e_a {}", run.ea());
    // Unmatched, θ̂ fits plant × filter: biased by far more than 1 %.
    let mut unmatched = Adaptive::new(&cfg, H);
    let run = run_with(&mut unmatched);
    let theta = unmatched.estimator().theta();
    eprintln!("30 Hz filter, unmatched: θ̂ {theta:?}, e_a {:.3e}", run.ea());
    assert!(rel_err(theta, TYPICAL) > 0.05);

    // Identification from the filtered output, told about the filter.
    let profile = Profile::default();
    let input: ppybench_core::signal::Signal = profile.controller.identify.input.parse().unwrap();
    let mut id = Identifier::with_output_filter(&profile.controller.estimator, H, Some(30.0));
    let mut plant = Filtered::new(Plant24::new(TYPICAL, H), 30.0);
    let mut v = 0.0;
    for k in 0..120_000 {
        id.push(v, plant.y()).unwrap();
        v = input.at(k as f64 * H);
        plant.hold(v);
    }
    let got = id.finish().unwrap();
    eprintln!("30 Hz filter, identified {got:?}");
    assert!(rel_err(got.theta, TYPICAL) < 0.01, "{got:?}");
    assert!(got.fit_percent > 99.0);
}
