//! The RC network of eq. (17), discretised exactly for a voltage held over each step.
//!
//! State: the capacitor voltages x = (u, w_0 … w_{N−1}): u across the double layer (with the
//! lumped tail), w_n across branch capacitor C_n. With C = diag(C_dl, C_n) and G the conductance
//! matrix of the star (1/R from the source into node u, 1/R_b from u into each branch),
//!
//! ```text
//!     C ẋ = −G x + e₀ V/R,        Q = Σ C_i x_i  (total charge),   y = C_m·Q.
//! ```
//!
//! z = C^{1/2} x gives ż = −A z + e₀ V/(R√C_dl) with A = C^{-1/2} G C^{-1/2} symmetric (an
//! arrowhead), A = U Λ Uᵀ. In modal coordinates m = Uᵀ z each mode is a first-order lag, so one
//! step with V held is m_j ← e^{−λ_j h} m_j + (1 − e^{−λ_j h})/λ_j · b_j V, exactly.
//!
//! The plant carries each mode scaled by its output weight, s_j = κ_j m_j with κ_j = out_scale·q_j
//! (q_j the mode's share of the charge), so that a sample costs one multiply-add per mode and the
//! output is the plain sum y = Σ s_j. The weights of the RC network are at least 1e-5 of the
//! largest; a weight below 1e-14 of the largest is floored there (an output error below 1e-14).

use anyhow::{bail, Result};
use nalgebra::{DMatrix, DVector};

use super::arrowhead::arrowhead_eigen;
use crate::model::network::Network;

/// Mode arrays are padded to a multiple of this so the per-sample loop has no remainder.
pub const LANES: usize = 4;

/// One step of the padded, scaled modal state `s` with `v` held: s_j ← e_j·s_j + g_j·v for
/// `decay` e and `drive` g. The hot path of the simulated trilayer.
///
/// Returns Σ e_j·s_j of the new state: the *free* part of the next output. The output after
/// a step is Σ s_j = Σ e_j·s_j(before) + (Σ g_j)·v, so with the free part worked out a step
/// ahead, the voltage reaches the output through one multiply-add (the plant and the
/// controller form one loop, and this keeps the sum over the modes off its critical path).
///
/// Four lanes summed separately and then as (0 + 2) + (1 + 3): the same operations, in the
/// same order, whether the CPU does them two lanes at a time (SSE2, every x86-64) or four
/// (AVX), so the result is bit for bit the same on every machine.
#[inline]
#[allow(unsafe_code)] // the AVX dispatch below
pub fn step(s: &mut [f64], decay: &[f64], drive: &[f64], v: f64) -> f64 {
    #[cfg(target_arch = "x86_64")]
    if crate::numeric::use_avx() {
        // SAFETY: `use_avx` is true only on a CPU with AVX, the only requirement of `step_avx`.
        return unsafe { step_avx(s, decay, drive, v) };
    }
    step_pairs(s, decay, drive, v)
}

/// Σ e_j·s_j for a state that did not come out of [`step`] (a fresh or re-expressed one).
pub fn free_response(decay: &[f64], s: &[f64]) -> f64 {
    decay.iter().zip(s).map(|(e, x)| e * x).sum()
}

/// [`step`] as LLVM compiles it best for two-lane registers: four modes at a time in two
/// pairs of lanes (other shapes shuffle lanes or stall on store-to-load forwarding).
#[inline(always)]
fn step_pairs(s: &mut [f64], decay: &[f64], drive: &[f64], v: f64) -> f64 {
    let (mut lo, mut hi) = ([0.0f64; 2], [0.0f64; 2]);
    for ((s, e), g) in s
        .chunks_exact_mut(LANES)
        .zip(decay.chunks_exact(LANES))
        .zip(drive.chunks_exact(LANES))
    {
        let x0 = e[0] * s[0] + g[0] * v;
        let x1 = e[1] * s[1] + g[1] * v;
        let x2 = e[2] * s[2] + g[2] * v;
        let x3 = e[3] * s[3] + g[3] * v;
        (s[0], s[1], s[2], s[3]) = (x0, x1, x2, x3);
        lo[0] += e[0] * x0;
        lo[1] += e[1] * x1;
        hi[0] += e[2] * x2;
        hi[1] += e[3] * x3;
    }
    (lo[0] + hi[0]) + (lo[1] + hi[1])
}

/// [`step`] four lanes at a time (LLVM will not widen [`step_pairs`] to 256 bits by itself).
/// AVX has no fused multiply-add (that is FMA, not enabled here), so every lane rounds exactly
/// as in [`step_pairs`]; the lanes are then summed as (0 + 2) + (1 + 3), as there.
///
/// # Safety
/// The CPU must support AVX.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
#[allow(unsafe_code)] // unaligned SIMD loads and stores within the slices' bounds
unsafe fn step_avx(s: &mut [f64], decay: &[f64], drive: &[f64], v: f64) -> f64 {
    use std::arch::x86_64::*;
    let n = s.len().min(decay.len()).min(drive.len()) / LANES * LANES;
    let vv = _mm256_set1_pd(v);
    let mut acc = _mm256_setzero_pd();
    let mut i = 0;
    while i < n {
        // SAFETY: i + 4 <= n, and n is at most the length of each slice (unaligned loads and
        // stores need nothing else).
        unsafe {
            let e = _mm256_loadu_pd(decay.as_ptr().add(i));
            let x = _mm256_add_pd(
                _mm256_mul_pd(e, _mm256_loadu_pd(s.as_ptr().add(i))),
                _mm256_mul_pd(_mm256_loadu_pd(drive.as_ptr().add(i)), vv),
            );
            _mm256_storeu_pd(s.as_mut_ptr().add(i), x);
            acc = _mm256_add_pd(acc, _mm256_mul_pd(e, x));
        }
        i += LANES;
    }
    let pairs = _mm_add_pd(_mm256_castpd256_pd128(acc), _mm256_extractf128_pd(acc, 1));
    _mm_cvtsd_f64(_mm_add_sd(pairs, _mm_unpackhi_pd(pairs, pairs)))
}

#[cfg(test)]
mod step_tests {
    use super::*;

    /// Both code paths give the same bits (the AVX one only where the CPU has it).
    #[test]
    fn wide_and_pairs_agree_bit_for_bit() {
        let n = 4 * 21;
        let mut x = 0.123_456_789f64;
        let mut next = || {
            x = (x * 3.987_654_321 + 0.1).fract();
            x - 0.3
        };
        let decay: Vec<f64> = (0..n).map(|_| 0.5 + next()).collect();
        let drive: Vec<f64> = (0..n).map(|_| 1e-3 * next()).collect();
        let start: Vec<f64> = (0..n).map(|_| 10.0 * next()).collect();
        let (mut a, mut b) = (start.clone(), start);
        for k in 0..1000 {
            let v = (k as f64 * 0.01).sin();
            let ya = step_pairs(&mut a, &decay, &drive, v);
            let yb = step(&mut b, &decay, &drive, v);
            assert_eq!(ya.to_bits(), yb.to_bits(), "sample {k}");
        }
        assert!(a.iter().zip(&b).all(|(p, q)| p.to_bits() == q.to_bits()));
    }
}

/// One discretisation of one network: what a sample costs is `decay`, `gain`, `out`.
#[derive(Debug, Clone)]
pub struct Discretised {
    pub net: Network,
    /// C_dl, C_0 … C_{N−1}, F.
    caps: Vec<f64>,
    sqrt_caps: Vec<f64>,
    /// Eigenvalues of A, ascending, 1/s.
    pub lambda: Vec<f64>,
    /// Orthonormal eigenvectors of A (columns).
    u: DMatrix<f64>,
    /// e^{−λ_j h} (padded with 0).
    pub decay: Vec<f64>,
    /// κ_j (1 − e^{−λ_j h})/λ_j · b_j: scaled modal state per volt held one step (padded with 0).
    pub drive: Vec<f64>,
    /// Σ_j drive_j: output per volt held over one step from rest.
    pub gain: f64,
    /// κ_j: output (`out_scale`·Q) per unit of modal state m_j.
    scale: Vec<f64>,
    /// q_j: charge per unit of modal state m_j, C.
    charge: Vec<f64>,
    out_scale: f64,
}

/// Number of padded mode slots for `modes` modes.
pub fn padded(modes: usize) -> usize {
    modes.div_ceil(LANES) * LANES
}

impl Discretised {
    /// Discretise `net` for step `h` s; the output is `out_scale`·Q (e.g. 1000·C_m for mm).
    /// `guess`: the eigenvalues of the previous discretisation, to start the solver near. A
    /// guess can shift a root to the other pole of its gap, which costs its eigenvector digits
    /// where the branches crowd far below the double layer (δ ≈ h, D tiny: the static gain off
    /// by 1e-10 where it is exact to 3e-15 without the guess); when the self-check refuses the
    /// guessed decomposition it is made again without the guess.
    pub fn new(net: Network, h: f64, out_scale: f64, guess: Option<&[f64]>) -> Result<Self> {
        match Discretised::build(net.clone(), h, out_scale, guess) {
            Err(_) if guess.is_some() => Discretised::build(net, h, out_scale, None),
            done => done,
        }
    }

    /// One derivation, kept in one piece: the network's symmetric arrowhead form, its
    /// eigen-decomposition, the exact zero-order-hold discretisation of each mode and the
    /// self-check of the static gain all read the same scaled capacitances and vectors, whose
    /// accuracy the check's tolerance is argued from.
    fn build(net: Network, h: f64, out_scale: f64, guess: Option<&[f64]>) -> Result<Self> {
        let n = net.branches();
        let modes = n + 1;
        let gb = 1.0 / net.r_b;
        let net_r_over_rb = net.r * gb;
        let mut caps = Vec::with_capacity(modes);
        caps.push(net.c_dl);
        caps.extend_from_slice(&net.c_n);
        if caps.iter().any(|c| !(c.is_finite() && *c > 0.0))
            || !(net.r.is_finite() && net.r > 0.0)
            || !(gb.is_finite() && gb > 0.0)
        {
            bail!(
                "network elements out of range (R = {} ohm, R_b = {} ohm, C_dl = {} F)",
                net.r,
                net.r_b,
                net.c_dl
            );
        }
        let sqrt_caps: Vec<f64> = caps.iter().map(|c| c.sqrt()).collect();
        let a = (1.0 / net.r + n as f64 * gb) / net.c_dl;
        let d: Vec<f64> = net.c_n.iter().map(|c| gb / c).collect();
        let z: Vec<f64> = sqrt_caps[1..]
            .iter()
            .map(|s| -gb / (sqrt_caps[0] * s))
            .collect();
        let eig = arrowhead_eigen(a, &z, &d, guess)?;
        if eig.values.iter().any(|&l| l.is_nan() || l <= 0.0) {
            bail!(
                "network matrix is not positive definite (eigenvalues {:?})",
                eig.values
            );
        }
        let u = eig.vectors;
        let b0 = 1.0 / (net.r * sqrt_caps[0]);
        let slots = padded(modes);
        let mut decay = vec![0.0; slots];
        let mut drive = vec![0.0; slots];
        let sqrt_caps_v = DVector::from_column_slice(&sqrt_caps);
        let charge: Vec<f64> = u.column_iter().map(|col| col.dot(&sqrt_caps_v)).collect();
        let floor = 1e-14 * charge.iter().fold(0.0f64, |m, q| m.max(q.abs()));
        let scale: Vec<f64> = charge
            .iter()
            .map(|&q| {
                out_scale
                    * if q.abs() >= floor {
                        q
                    } else {
                        floor.copysign(q)
                    }
            })
            .collect();
        if scale.iter().any(|k| !(k.is_finite() && *k != 0.0)) {
            bail!("network output weights out of range (out_scale = {out_scale})");
        }
        for (j, &l) in eig.values.iter().enumerate() {
            let x = -l * h;
            decay[j] = x.exp();
            drive[j] = scale[j] * (-x.exp_m1() / l) * u[(0, j)] * b0;
        }
        let disc = Discretised {
            net,
            caps,
            sqrt_caps,
            lambda: eig.values,
            u,
            gain: drive.iter().sum(),
            decay,
            drive,
            scale,
            charge,
            out_scale,
        };
        // Self-check: the discretised network keeps the static gain of eq. (16), C·(1 + h/δ)
        // coulombs per volt (the lumped tail is there for exactly this).
        let want = disc.caps.iter().sum::<f64>();
        let got = disc.static_charge_per_volt();
        // A sum over the modes of terms exact to a few ulps of the matrix's conditioning (the
        // arrowhead solver's vectors are accurate componentwise). The slowest eigenvalue is the
        // determinant over the others, which cancels by κ = 1 + N·R/R_b: its relative error is
        // up to κ ulps (measured ≤ 1.7·modes·κ ulps over the profile's ranges, κ up to 1e8).
        // 16·modes·κ ulps is far above the arithmetic (≤ 6.5e-15 relative over a 24-h drying
        // run at Table I, 60 modes) and far below a real fault (a lost mode is percent-level).
        let kappa = 1.0 + n as f64 * net_r_over_rb;
        let tolerance = 16.0 * disc.modes() as f64 * f64::EPSILON * kappa;
        if (got - want).abs().is_nan() || (got - want).abs() > tolerance * want {
            bail!("discretised network lost its static gain: {got:e} C/V instead of {want:e} C/V");
        }
        Ok(disc)
    }

    pub fn modes(&self) -> usize {
        self.lambda.len()
    }

    /// Q/V at DC from the modal form: Σ q_j b_j/λ_j, C/V. From λ_j itself, not from the
    /// discrete step's 1 − e^{−λ_j h}: as the actuator dries, λ_j h of the slowest mode falls
    /// to 1e-7 and 1 − decay would lose half the digits (a 24-h run stopped on that at 1e-9).
    pub fn static_charge_per_volt(&self) -> f64 {
        let b0 = 1.0 / (self.net.r * self.sqrt_caps[0]);
        (0..self.modes())
            .map(|j| self.charge[j] * self.u[(0, j)] * b0 / self.lambda[j])
            .sum()
    }

    /// The output `out_scale`·Q of (padded, scaled) modal state `s`: Σ s_j.
    pub fn output(&self, s: &[f64]) -> f64 {
        s[..self.modes()].iter().sum()
    }

    /// The total charge Q of (padded, scaled) modal state `s`, C.
    pub fn total_charge(&self, s: &[f64]) -> f64 {
        (0..self.modes())
            .map(|j| self.charge[j] * (s[j] / self.scale[j]))
            .sum()
    }

    /// `out_scale` given at construction (output units per coulomb).
    pub fn out_scale(&self) -> f64 {
        self.out_scale
    }

    /// Capacitances C_dl, C_0 … C_{N−1}, F.
    pub fn caps(&self) -> &[f64] {
        &self.caps
    }

    /// Physical voltages x from (padded, scaled) modal state: x = C^{-1/2} U m, m_j = s_j/κ_j.
    pub fn to_physical(&self, s: &[f64]) -> Vec<f64> {
        let modes = self.modes();
        let m = DVector::from_iterator(modes, (0..modes).map(|j| s[j] / self.scale[j]));
        let z = &self.u * m;
        z.iter().zip(&self.sqrt_caps).map(|(z, c)| z / c).collect()
    }

    /// Padded, scaled modal state from physical voltages: s_j = κ_j (Uᵀ C^{1/2} x)_j.
    pub fn to_modal(&self, x: &[f64]) -> Vec<f64> {
        let modes = self.modes();
        let z = DVector::from_iterator(modes, x.iter().zip(&self.sqrt_caps).map(|(x, c)| x * c));
        let mut s = vec![0.0; padded(modes)];
        for ((sj, col), k) in s.iter_mut().zip(self.u.column_iter()).zip(&self.scale) {
            *sj = k * col.dot(&z);
        }
        s
    }
}

/// Move the physical state of network `from` (voltages `x`) onto network `to`, which may have
/// a different number of branches, conserving the total charge Q exactly (up to rounding).
///
/// Branches present in both keep their voltages. A branch that `to` adds was part of the lumped
/// tail, which sits at the double-layer voltage u, so it starts at u. A branch that `to` drops
/// joins the tail: its charge goes to the double-layer node. The double-layer voltage then takes
/// whatever charge is left: u' = (Q − Σ C_n w_n)/C_dl'. Growing N therefore changes no voltage
/// (u' = u) and shrinking N only equalises the dropped branches with the node.
pub fn regroup(from: &Network, x: &[f64], to: &Network) -> Vec<f64> {
    let u = x[0];
    let q: f64 = from.c_dl * u
        + from
            .c_n
            .iter()
            .zip(&x[1..])
            .map(|(c, w)| c * w)
            .sum::<f64>();
    let mut out = Vec::with_capacity(to.branches() + 1);
    out.push(0.0);
    for n in 0..to.branches() {
        out.push(if n < from.branches() { x[n + 1] } else { u });
    }
    let in_branches: f64 = to.c_n.iter().zip(&out[1..]).map(|(c, w)| c * w).sum();
    out[0] = (q - in_branches) / to.c_dl;
    out
}

/// Total charge Σ C_i x_i of a network in state `x`, C.
pub fn total_charge(net: &Network, x: &[f64]) -> f64 {
    net.c_dl * x[0] + net.c_n.iter().zip(&x[1..]).map(|(c, w)| c * w).sum::<f64>()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Actuator;

    /// Dense reference: one ZOH step of C ẋ = −G x + e₀ V/R by the matrix exponential of the
    /// augmented system [[−C⁻¹G, C⁻¹e₀/R], [0, 0]]·h.
    fn dense_step(net: &Network, x: &[f64], v: f64, h: f64) -> Vec<f64> {
        let n = net.branches();
        let modes = n + 1;
        let gb = 1.0 / net.r_b;
        let mut caps = vec![net.c_dl];
        caps.extend_from_slice(&net.c_n);
        let mut m = DMatrix::<f64>::zeros(modes + 1, modes + 1);
        m[(0, 0)] = -(1.0 / net.r + n as f64 * gb) / caps[0];
        for i in 1..modes {
            m[(0, i)] = gb / caps[0];
            m[(i, 0)] = gb / caps[i];
            m[(i, i)] = -gb / caps[i];
        }
        m[(0, modes)] = 1.0 / (net.r * caps[0]);
        let phi = (m * h).exp();
        let mut s = nalgebra::DVector::from_column_slice(x).push(v);
        s = phi * s;
        s.as_slice()[..modes].to_vec()
    }

    #[test]
    fn modal_step_is_the_exact_zoh_step() {
        let p = Actuator::table_one();
        let net = Network::new(&p, 4);
        let h = 1e-3;
        let disc = Discretised::new(net.clone(), h, 1.0, None).unwrap();
        let x0 = vec![0.3, -0.1, 0.2, 0.05, 0.0];
        let mut m = disc.to_modal(&x0);
        for ((m, e), g) in m.iter_mut().zip(&disc.decay).zip(&disc.drive) {
            *m = e * *m + g * 0.7;
        }
        assert!((disc.output(&m) - disc.total_charge(&m)).abs() < 1e-15);
        let ours = disc.to_physical(&m);
        let want = dense_step(&net, &x0, 0.7, h);
        for (a, b) in ours.iter().zip(&want) {
            assert!((a - b).abs() < 1e-12, "{ours:?} vs {want:?}");
        }
    }

    #[test]
    fn physical_and_modal_round_trip() {
        let p = Actuator::table_one().with_d(4e-11);
        let net = Network::new(&p, 76);
        let disc = Discretised::new(net, 1e-3, 1.0, None).unwrap();
        let x: Vec<f64> = (0..77)
            .map(|i| ((i * 7919) % 13) as f64 * 0.1 - 0.6)
            .collect();
        let back = disc.to_physical(&disc.to_modal(&x));
        for (a, b) in x.iter().zip(&back) {
            assert!((a - b).abs() < 1e-12, "{a} vs {b}");
        }
    }

    #[test]
    fn static_gain_is_eq16() {
        for (d, n) in [(2e-10, 28), (4e-11, 76), (4e-11, 3)] {
            let p = Actuator::table_one().with_d(d);
            let disc = Discretised::new(Network::new(&p, n), 1e-3, 1.0, None).unwrap();
            let want = p.c * (1.0 + p.h / p.delta);
            assert!((disc.static_charge_per_volt() / want - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn static_gain_holds_through_three_days_of_drying() {
        // The default drying (D to a fifth every 4 h) carried on for 72 h: D falls by 1e-12
        // and the slowest mode's λh to far below 1e-7. Every network passes the self-check.
        use crate::model::network::choose_branches;
        use crate::plant::sim::{BAND_HZ, MAX_BRANCHES};
        for hours in (0..=72).step_by(4) {
            let d = 2e-10 * 0.2f64.powf(hours as f64 / 4.0);
            let p = Actuator::table_one().with_d(d);
            let n = choose_branches(&p, BAND_HZ.0, BAND_HZ.1, 0.004, MAX_BRANCHES);
            let disc = Discretised::new(Network::new(&p, n), 1e-3, 1.0, None)
                .unwrap_or_else(|e| panic!("{hours} h, D = {d:e}, {n} branches: {e}"));
            let want = p.c * (1.0 + p.h / p.delta);
            let err = (disc.static_charge_per_volt() / want - 1.0).abs();
            assert!(err < 1e-13, "{hours} h: {err:e}");
        }
    }

    #[test]
    fn regroup_conserves_charge_both_ways() {
        let p = Actuator::table_one();
        let small = Network::new(&p, 5);
        let big = Network::new(&p, 9);
        let x: Vec<f64> = vec![0.4, 0.1, -0.2, 0.3, 0.25, 0.05];
        let grown = regroup(&small, &x, &big);
        let q = total_charge(&small, &x);
        assert!((total_charge(&big, &grown) / q - 1.0).abs() < 1e-14);
        assert!((grown[0] - x[0]).abs() < 1e-14, "growing keeps u");
        assert_eq!(&grown[1..6], &x[1..6]);
        assert!(grown[6..].iter().all(|w| (w - x[0]).abs() < 1e-15));
        let y: Vec<f64> = (0..10).map(|i| 0.1 * i as f64 - 0.3).collect();
        let shrunk = regroup(&big, &y, &small);
        assert!((total_charge(&small, &shrunk) / total_charge(&big, &y) - 1.0).abs() < 1e-14);
        assert_eq!(&shrunk[1..], &y[1..6]);
    }
}
