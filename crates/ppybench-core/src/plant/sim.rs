//! The built-in simulated trilayer: the full model (16) in the time domain, drying out over hours.
//!
//! - **Physics**: eq. (17) as an RC network (`model::network`), with as many diffusion branches as
//!   keep its response within `sim.network_tolerance` of eq. (16) from 1 mHz to 100 Hz and the
//!   tail lumped into the double layer (exact static gain). Stepped exactly for the voltage held
//!   over each sample period, one multiply-add per mode ([`modal`]).
//! - **Drying** (`sim.drying`): D, R and C_m drift by a law; every `sim.rediscretise_every_s` of
//!   plant time the network is rebuilt for the present parameters and the *physical* state (the
//!   capacitor voltages, hence the total charge) is carried across. When the branch count changes,
//!   branches move between the lumped tail and the explicit ones conserving the total charge
//!   ([`modal::regroup`]), so y = C_m·Q does not jump.
//! - **Hysteresis** (`sim.hysteresis`): y = (1 − w)·y_lin + w·play(y_lin), a play (backlash)
//!   operator of half-width `play_mm` on the linear displacement: a rate-independent loop of
//!   width 2·w·play_mm whose output lags each reversal.
//! - **Damage** (`sim.damage`): while |V| has stayed above `threshold_v` for longer than `grace_s`
//!   without a break, the output gain decays as e^{−t/time_constant_s}; it never recovers.
//! - **Sensor** (`sim.sensor`): Gaussian noise (seeded) is added to the displacement and the sum
//!   is quantised to the sensor resolution, as a real laser sensor digitises its analogue signal.
//! - **Clamp**: the plant limits any command to ±`sim.input_limit_v`.
//!
//! The plant is counter-ticked: `next_sample` never sleeps (a runner paces it). The same profile
//! and seed give bit-identical samples. What does not depend on the voltage — the networks of
//! the drying actuator and the sensor noise — is worked out ahead on two helper threads
//! ([`ahead`]), so the sampling core only does the loop's own work.

pub mod ahead;
pub mod arrowhead;
pub mod config;
pub mod modal;

pub use config::{
    DamageConfig, DryingConfig, DryingLaw, HysteresisConfig, PlantModel, SecondOrderConfig,
    SensorConfig, SimConfig,
};

use anyhow::{anyhow, Result};
use rand::rngs::StdRng;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

use self::ahead::{Ahead, Blocks, Produce, WorkAhead};
use self::modal::Discretised;
use super::{flags, Plant, PlantError, Sample};
use crate::config::{positive, Invalid};
use crate::model::network::{choose_branches, max_relative_error, Network};
use crate::model::Actuator;
use crate::model::ActuatorConfig;
use crate::numeric::round_even;
use crate::units::{format_duration, DurationStyle};

/// The band over which the network must match eq. (16), Hz.
pub const BAND_HZ: (f64, f64) = (1e-3, 100.0);

/// The most diffusion branches the plant will use (reached near D = 5e-12 m²/s with Table I);
/// below that D the network falls short of the tolerance toward 100 Hz, the low band unharmed.
pub const MAX_BRANCHES: usize = 256;

/// While drifting, N is re-chosen only when D or R has moved this much (relative) since the last
/// choice, and chosen against a tolerance tightened by [`DRIFT_MARGIN`] so that it still holds
/// until the next choice (the error grows about 2 % per 1 % fall of D; tested over 4 h).
const RECHOOSE_MOVE: f64 = 0.02;
const DRIFT_MARGIN: f64 = 1.05;

/// Parameter drift of a drying actuator.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Drift {
    law: DryingLaw,
    d_ratio: f64,
    r_ratio: f64,
    cm_ratio: f64,
    over_s: f64,
}

impl Drift {
    fn from_config(c: &DryingConfig) -> Option<Drift> {
        let still = c.d_ratio == 1.0 && c.r_ratio == 1.0 && c.cm_ratio == 1.0;
        (c.law != DryingLaw::None && !still).then_some(Drift {
            law: c.law,
            d_ratio: c.d_ratio,
            r_ratio: c.r_ratio,
            cm_ratio: c.cm_ratio,
            over_s: c.over_s,
        })
    }

    fn factor(&self, ratio: f64, t: f64) -> f64 {
        match self.law {
            DryingLaw::None => 1.0,
            DryingLaw::Exponential => ratio.powf(t / self.over_s),
            DryingLaw::Linear => 1.0 - (1.0 - ratio) * (t / self.over_s).min(1.0),
        }
    }

    fn at(&self, base: &Actuator, t: f64) -> Actuator {
        Actuator {
            d: base.d * self.factor(self.d_ratio, t),
            r: base.r * self.factor(self.r_ratio, t),
            cm: base.cm * self.factor(self.cm_ratio, t),
            ..*base
        }
    }
}

/// The simulated trilayer of a profile.
pub struct SimPlant {
    fs: f64,
    /// Parameters at t = 0 and now.
    base: Actuator,
    now: Actuator,
    /// The networks to come while the actuator dries (None: it does not).
    drying: Option<Ahead<Schedule>>,
    period_k: u64,
    next_rediscretise_k: u64,
    rediscretisations: u64,
    limit_v: f64,
    resolution_mm: f64,
    /// 1/resolution (a multiply per sample instead of a divide).
    per_step: f64,
    noise: Option<Blocks<f64, NoiseGen>>,
    /// (weight, half-width mm) of the play operator, and its state.
    hysteresis: Option<(f64, f64)>,
    play_mm: f64,
    /// (threshold V, grace samples, per-sample decay factor).
    damage_cfg: Option<(f64, u64, f64)>,
    above_k: u64,
    damage: f64,
    disc: Discretised,
    /// Padded modal state, scaled so that y_lin = Σ m.
    m: Vec<f64>,
    /// Linear displacement C_m·Q at the present sample, mm.
    y_lin: f64,
    /// What y_lin will be after the next step if 0 V is held over it ([`modal::step`]).
    free: f64,
    k: u64,
    delivered: bool,
    held_v: f64,
    held_clamped: bool,
    description: String,
}

/// Fewest branches that fit `tol`, searching from `start` (the branch count moves by a few at a
/// time while drying), falling back to bisection for a big move.
fn fewest_branches(p: &Actuator, tol: f64, start: usize) -> usize {
    let fits = |n: usize| max_relative_error(p, &Network::new(p, n), BAND_HZ.0, BAND_HZ.1) <= tol;
    let mut n = start.clamp(1, MAX_BRANCHES);
    if fits(n) {
        for _ in 0..16 {
            if n == 1 || !fits(n - 1) {
                return n;
            }
            n -= 1;
        }
    } else {
        for _ in 0..16 {
            if n == MAX_BRANCHES {
                return n;
            }
            n += 1;
            if fits(n) {
                return n;
            }
        }
    }
    choose_branches(p, BAND_HZ.0, BAND_HZ.1, tol, MAX_BRANCHES)
}

/// The networks a drying actuator moves through, one per re-discretisation: a pure function
/// of time (and of the choices before it), so it can be worked out ahead of the plant.
#[derive(Clone)]
struct Schedule {
    base: Actuator,
    drift: Drift,
    tolerance: f64,
    /// D and R when N was last chosen.
    chosen_at: (f64, f64),
    /// The parameters, branch count and eigenvalues of the last network.
    last: Actuator,
    branches: usize,
    lambda: Vec<f64>,
    h: f64,
    fs: f64,
    period_k: u64,
    /// Which re-discretisation comes next (the i-th is at sample i·period_k).
    next: u64,
    /// A network failed: the sequence has ended.
    failed: bool,
}

/// One re-discretisation: the new parameters and network, or None if nothing moved.
type Step = Result<Option<(Actuator, Discretised)>>;

impl Schedule {
    fn step(&mut self) -> Step {
        let t = (self.next * self.period_k) as f64 / self.fs;
        self.next += 1;
        let p = self.drift.at(&self.base, t);
        if p == self.last {
            return Ok(None);
        }
        let moved = |now: f64, then: f64| (now / then - 1.0).abs() > RECHOOSE_MOVE;
        let mut n = self.branches;
        if moved(p.d, self.chosen_at.0) || moved(p.r, self.chosen_at.1) {
            n = fewest_branches(&p, self.tolerance, n);
            self.chosen_at = (p.d, p.r);
        }
        let guess = (n == self.branches).then_some(self.lambda.as_slice());
        let disc = Discretised::new(Network::new(&p, n), self.h, 1e3 * p.cm, guess)
            .map_err(|e| anyhow::anyhow!("sim plant at t = {t:.1} s (D = {:e}): {e}", p.d))?;
        self.last = p;
        self.branches = n;
        self.lambda.clone_from(&disc.lambda);
        Ok(Some((p, disc)))
    }
}

/// Re-discretisations the worker may have ready before the plant asks for them.
const NETWORKS_AHEAD: usize = 2;

impl Produce for Schedule {
    type Item = Step;
    /// Ends after the first network that fails (the plant stops on its error).
    fn produce(&mut self) -> Option<Step> {
        if self.failed {
            return None;
        }
        let step = self.step();
        self.failed = step.is_err();
        Some(step)
    }
}

/// Sensor noise, drawn in blocks (ahead, on a helper thread).
#[derive(Clone)]
struct NoiseGen {
    normal: Normal<f64>,
    rng: StdRng,
}

/// Noise samples per block, and blocks the worker may have ready.
const NOISE_BLOCK: usize = 4096;
const NOISE_BLOCKS_AHEAD: usize = 4;

impl Produce for NoiseGen {
    type Item = Vec<f64>;
    fn produce(&mut self) -> Option<Vec<f64>> {
        Some(
            (0..NOISE_BLOCK)
                .map(|_| self.normal.sample(&mut self.rng))
                .collect(),
        )
    }
}

impl SimPlant {
    /// The simulated trilayer `name` (for its description and errors): `actuator` at t = 0,
    /// the effects of `sim`, sampled at `sample_rate_hz`. `ideal` switches off drying, noise,
    /// quantisation, hysteresis and damage. Deterministic for a given seed, wherever `work`
    /// puts the drying networks and the noise. (Half of it is the plant's literal, a field a
    /// line.)
    pub fn new(
        name: &str,
        actuator: &ActuatorConfig,
        sim: &SimConfig,
        sample_rate_hz: f64,
        seed: u64,
        ideal: bool,
        work: WorkAhead,
    ) -> Result<SimPlant> {
        // Settings built in code are checked here too, so that nothing below (a clamp to a
        // negative range, a zero time constant) can panic or divide by zero.
        let refused = |e: Invalid| anyhow::anyhow!("profile '{name}': {e}");
        actuator
            .validate()
            .map_err(|e| refused(e.within("actuator")))?;
        sim.validate().map_err(|e| refused(e.within("sim")))?;
        positive("plant.sample_rate_hz", sample_rate_hz).map_err(refused)?;
        let s = sim;
        let fs = sample_rate_hz;
        let h = 1.0 / fs;
        let base = actuator.to_actuator();
        let effects = Effects::of(s, fs, ideal)?;
        let tolerance = s.network_tolerance
            / if effects.drift.is_some() {
                DRIFT_MARGIN
            } else {
                1.0
            };
        let n = choose_branches(&base, BAND_HZ.0, BAND_HZ.1, tolerance, MAX_BRANCHES);
        let disc = Discretised::new(Network::new(&base, n), h, 1e3 * base.cm, None)
            .map_err(|e| anyhow::anyhow!("sim plant of profile '{name}': {e}"))?;
        let period_k = ((s.rediscretise_every_s * fs).round() as u64).max(1);

        let description = describe(&Described {
            name,
            sim: s,
            actuator: &base,
            branches: n,
            fs,
            effects: &effects,
            seed,
        });
        let Effects {
            drift,
            noise,
            resolution_mm,
            hysteresis,
            damage_cfg,
            ..
        } = effects;
        let m = vec![0.0; disc.decay.len()];
        // The drying network rebuilt ahead of the plant (see `ahead`), from the network at
        // t = 0 (`n` branches chosen to `tolerance`, eigenvalues `lambda`).
        let drying = drift.map(|drift| {
            let schedule = Schedule {
                base,
                drift,
                tolerance,
                chosen_at: (base.d, base.r),
                last: base,
                branches: n,
                lambda: disc.lambda.clone(),
                h,
                fs,
                period_k,
                next: 1,
                failed: false,
            };
            Ahead::start("sim-drying", NETWORKS_AHEAD, schedule, work)
        });
        Ok(SimPlant {
            fs,
            base,
            now: base,
            drying,
            period_k,
            next_rediscretise_k: period_k,
            rediscretisations: 0,
            limit_v: s.input_limit_v,
            resolution_mm,
            per_step: if resolution_mm > 0.0 {
                1.0 / resolution_mm
            } else {
                0.0
            },
            noise: noise.map(|normal| start_noise(normal, seed, work)),
            hysteresis,
            play_mm: 0.0,
            damage_cfg,
            above_k: 0,
            damage: 1.0,
            disc,
            m,
            y_lin: 0.0,
            free: 0.0,
            k: 0,
            delivered: false,
            held_v: 0.0,
            held_clamped: false,
            description,
        })
    }

    /// Present physical parameters (after drying) for display/tests.
    pub fn actuator_now(&self) -> Actuator {
        self.now
    }

    /// The parameters at t = 0.
    pub fn actuator_start(&self) -> Actuator {
        self.base
    }

    /// Branches in use now.
    pub fn branches(&self) -> usize {
        self.disc.net.branches()
    }

    /// Output gain factor in (0, 1], 1 = undamaged.
    pub fn damage(&self) -> f64 {
        self.damage
    }

    /// The network in use now (element values, for display/tests).
    pub fn network(&self) -> &Network {
        &self.disc.net
    }

    /// Total charge Q in the network at the present sample, C (y_lin = C_m·Q).
    pub fn charge_c(&self) -> f64 {
        self.disc.total_charge(&self.m)
    }

    /// The capacitor voltages (u, w_0 … w_{N−1}) at the present sample, V.
    pub fn capacitor_voltages(&self) -> Vec<f64> {
        self.disc.to_physical(&self.m)
    }

    /// How many times the network has been rebuilt for drifted parameters.
    pub fn rediscretisations(&self) -> u64 {
        self.rediscretisations
    }

    /// Plant time of the present sample, s.
    pub fn time_s(&self) -> f64 {
        self.k as f64 / self.fs
    }

    /// Move onto the network for the parameters at the present time, carrying the physical
    /// state (the capacitor voltages) across.
    #[cold]
    fn rediscretise(&mut self) -> Result<()> {
        let Some(drying) = &mut self.drying else {
            return Ok(());
        };
        let step = drying
            .next()
            .ok_or_else(|| anyhow::anyhow!("sim plant: the drying worker stopped"))??;
        let Some((p, disc)) = step? else {
            return Ok(()); // a linear law after over_s: nothing moves any more
        };
        let x = self.disc.to_physical(&self.m);
        let x = modal::regroup(&self.disc.net, &x, &disc.net);
        self.m = disc.to_modal(&x);
        self.free = modal::free_response(&disc.decay, &self.m);
        self.disc = disc;
        self.now = p;
        self.rediscretisations += 1;
        Ok(())
    }

    /// One sample period with the held voltage: the hot path (no allocation), inlined into
    /// the loop (as a call it cost ~17 instructions a sample of entry and exit).
    #[inline(always)]
    fn advance(&mut self) -> Result<()> {
        if self.drying.is_some() && self.k >= self.next_rediscretise_k {
            self.rediscretise()?;
            self.next_rediscretise_k += self.period_k;
        }
        let v = self.held_v;
        let d = &self.disc;
        self.y_lin = self.free + d.gain * v;
        self.free = modal::step(&mut self.m, &d.decay, &d.drive, v);
        self.k += 1;
        if let Some((threshold, grace_k, decay)) = self.damage_cfg {
            if v.abs() > threshold {
                self.above_k += 1;
                if self.above_k > grace_k {
                    self.damage *= decay;
                }
            } else {
                self.above_k = 0;
            }
        }
        Ok(())
    }
}

/// The helper thread that draws the sensor's noise ahead of the plant, from `seed`.
fn start_noise(normal: Normal<f64>, seed: u64, work: WorkAhead) -> Blocks<f64, NoiseGen> {
    Blocks::start(
        "sim-noise",
        NOISE_BLOCKS_AHEAD,
        NoiseGen {
            normal,
            rng: StdRng::seed_from_u64(seed),
        },
        work,
    )
}

/// What of the sim section a plant applies, resolved from it: none of it when `ideal`.
struct Effects {
    ideal: bool,
    drift: Option<Drift>,
    noise: Option<Normal<f64>>,
    /// The sensor's step, mm (0: none).
    resolution_mm: f64,
    /// (weight, play), mm.
    hysteresis: Option<(f64, f64)>,
    /// (threshold V, grace in samples, decay per sample).
    damage_cfg: Option<(f64, u64, f64)>,
}

impl Effects {
    fn of(s: &SimConfig, fs: f64, ideal: bool) -> Result<Effects> {
        let h = 1.0 / fs;
        let drift = if ideal {
            None
        } else {
            Drift::from_config(&s.drying)
        };
        let noise = (!ideal && s.sensor.noise_sd_mm > 0.0)
            .then(|| Normal::new(0.0, s.sensor.noise_sd_mm))
            .transpose()
            .map_err(|e| anyhow::anyhow!("sim.sensor.noise_sd_mm: {e}"))?;
        let resolution_mm = if ideal { 0.0 } else { s.sensor.resolution_mm };
        let hy = &s.hysteresis;
        let hysteresis = (!ideal && hy.enabled && hy.weight > 0.0 && hy.play_mm > 0.0)
            .then_some((hy.weight, hy.play_mm));
        let dm = &s.damage;
        let damage_cfg = (!ideal && dm.enabled).then(|| {
            (
                dm.threshold_v,
                (dm.grace_s * fs).round() as u64,
                (-h / dm.time_constant_s).exp(),
            )
        });
        Ok(Effects {
            ideal,
            drift,
            noise,
            resolution_mm,
            hysteresis,
            damage_cfg,
        })
    }
}

/// What a simulated plant's description says of it.
struct Described<'a> {
    name: &'a str,
    sim: &'a SimConfig,
    actuator: &'a Actuator,
    branches: usize,
    fs: f64,
    effects: &'a Effects,
    seed: u64,
}

fn describe(d: &Described) -> String {
    let &Described {
        name,
        sim: s,
        actuator: a,
        branches: n,
        fs,
        effects,
        seed,
    } = d;
    let &Effects {
        ideal,
        drift,
        resolution_mm,
        noise,
        hysteresis,
        ..
    } = effects;
    let mut out = format!(
        "sim trilayer '{}': D = {:.3e} m^2/s, R = {} ohm, C = {:.3e} F, delta = {:.3e} m, h = {:.3e} m, \
         C_m = {:.4e} m/C; {n} branches (eq. 16 within {} % over 1 mHz-100 Hz); {fs} Hz; clamp +-{} V",
        name,
        a.d,
        a.r,
        a.c,
        a.delta,
        a.h,
        a.cm,
        s.network_tolerance * 100.0,
        s.input_limit_v
    );
    if ideal {
        out += "; ideal (no drying, noise, quantisation, hysteresis or damage)";
        return out;
    }
    match drift {
        Some(d) => {
            out += &format!(
                "; drying {} D x{} R x{} C_m x{} over {} (rebuilt every {} s)",
                match d.law {
                    DryingLaw::Exponential => "exponential",
                    DryingLaw::Linear => "linear",
                    DryingLaw::None => "none",
                },
                d.d_ratio,
                d.r_ratio,
                d.cm_ratio,
                format_duration(d.over_s, DurationStyle::Typed),
                s.rediscretise_every_s
            )
        }
        None => out += "; no drying",
    }
    out += &format!(
        "; sensor {} mm, noise sd {} mm (seed {seed})",
        resolution_mm,
        noise.map_or(0.0, |n| n.std_dev())
    );
    match hysteresis {
        Some((w, r)) => out += &format!("; hysteresis play {r} mm weight {w}"),
        None => out += "; no hysteresis",
    }
    if s.damage.enabled {
        out += &format!(
            "; damage above {} V for > {} s (tau {} s)",
            s.damage.threshold_v, s.damage.grace_s, s.damage.time_constant_s
        );
    } else {
        out += "; no damage";
    }
    out
}

impl Plant for SimPlant {
    fn sample_rate_hz(&self) -> f64 {
        self.fs
    }

    fn actuator_charge_c(&self) -> Option<f64> {
        Some(self.charge_c())
    }

    fn describe(&self) -> String {
        self.description.clone()
    }

    #[inline(always)]
    fn next_sample(&mut self) -> Result<Sample, PlantError> {
        if self.delivered {
            self.advance()?;
        }
        self.delivered = true;
        let mut y = self.y_lin;
        if let Some((w, r)) = self.hysteresis {
            self.play_mm = self.play_mm.max(y - r).min(y + r);
            y = (1.0 - w) * y + w * self.play_mm;
        }
        y *= self.damage;
        if let Some(noise) = &mut self.noise {
            y += noise.next_value()?;
        }
        if self.resolution_mm > 0.0 {
            y = round_even(y * self.per_step) * self.resolution_mm;
        }
        let mut f = 0;
        if self.held_clamped && self.k > 0 {
            f |= flags::INPUT_CLAMPED;
        }
        if self.damage < 1.0 {
            f |= flags::DAMAGED;
        }
        Ok(Sample {
            t_s: self.time_s(),
            y_mm: y,
            flags: f,
        })
    }

    /// D of the network in use and C_m times the damage factor: the gain the actuator has.
    #[inline(always)]
    fn truth(&self) -> [f64; 2] {
        [self.now.d, self.now.cm * self.damage]
    }

    #[inline(always)]
    fn apply(&mut self, volts: f64) -> Result<f64, PlantError> {
        if !volts.is_finite() {
            return Err(anyhow!("sim plant: commanded voltage is not finite ({volts})").into());
        }
        let v = volts.clamp(-self.limit_v, self.limit_v);
        self.held_v = v;
        self.held_clamped = v != volts;
        Ok(v)
    }

    fn shutdown(&mut self) -> Result<(), PlantError> {
        self.held_v = 0.0;
        self.held_clamped = false;
        Ok(())
    }
}
