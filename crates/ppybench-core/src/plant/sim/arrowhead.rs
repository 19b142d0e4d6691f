//! Eigen-decomposition of a symmetric arrowhead matrix `[[a, zᵀ], [z, diag(d)]]` in O(n²).
//!
//! The RC network of eq. (17) is a star (every branch hangs off the double-layer node), so its
//! symmetrised matrix C^{-1/2} G C^{-1/2} is an arrowhead. A dense symmetric QR
//! (nalgebra `SymmetricEigen`) costs O(n³): about 1 ms at n = 77, and a 4 h run with drying
//! re-diagonalises 2880 times. Here each eigenvalue is the root of the secular equation
//!
//! ```text
//!     f(λ) = a − λ − Σ z_i² / (d_i − λ) = 0,
//! ```
//!
//! one in each gap of the sorted poles d_i (and one below and above them), found by a
//! safeguarded Newton iteration in coordinates shifted to the nearer pole so that d_i − λ keeps
//! its relative precision; the eigenvector is then (1, z_i/(λ − d_i)) normalised. The tests
//! compare against `SymmetricEigen`.

use anyhow::{bail, Result};
use nalgebra::DMatrix;

/// Eigenvalues (ascending) and orthonormal eigenvectors (columns) of an arrowhead matrix.
#[derive(Debug, Clone)]
pub struct ArrowheadEigen {
    pub values: Vec<f64>,
    pub vectors: DMatrix<f64>,
}

/// Decompose `[[a, zᵀ], [z, diag(d)]]`. `d` must be strictly increasing and no `z_i` zero (the
/// network guarantees both: distinct branch poles, every branch coupled). `guess`, when it has
/// the right length, gives starting points (the previous decomposition of a slowly drifting
/// network) and saves most iterations.
pub fn arrowhead_eigen(
    a: f64,
    z: &[f64],
    d: &[f64],
    guess: Option<&[f64]>,
) -> Result<ArrowheadEigen> {
    let n = d.len();
    if z.len() != n {
        bail!("arrowhead: {} couplings for {} poles", z.len(), n);
    }
    if !a.is_finite() || d.iter().chain(z).any(|x| !x.is_finite()) {
        bail!("arrowhead: non-finite entry");
    }
    if d.windows(2).any(|w| w[0] >= w[1]) {
        bail!("arrowhead: poles not strictly increasing");
    }
    if z.contains(&0.0) {
        bail!("arrowhead: a zero coupling (decoupled branch)");
    }
    let guess = guess.filter(|g| g.len() == n + 1);
    let z2: Vec<f64> = z.iter().map(|x| x * x).collect();
    let znorm = z2.iter().sum::<f64>().sqrt();

    let mut values = Vec::with_capacity(n + 1);
    let mut vectors = DMatrix::<f64>::zeros(n + 1, n + 1);
    if n == 0 {
        values.push(a);
        vectors[(0, 0)] = 1.0;
        return Ok(ArrowheadEigen { values, vectors });
    }
    let mut column = vec![0.0; n + 1];
    for j in 0..=n {
        let (sigma_idx, tau) = secular_root(a, &z2, d, znorm, j, guess.map(|g| g[j]))?;
        let sigma = d[sigma_idx];
        values.push(sigma + tau);
        // v = (1, z_i/(λ − d_i)) with λ − d_i = τ − (d_i − σ): no cancellation at the near pole.
        column[0] = 1.0;
        for ((c, z), d) in column[1..].iter_mut().zip(z).zip(d) {
            *c = z / (tau - (d - sigma));
        }
        let inv = 1.0 / column.iter().map(|v| v * v).sum::<f64>().sqrt();
        if !inv.is_finite() || inv == 0.0 {
            bail!("arrowhead: eigenvector {j} is not finite");
        }
        for (out, v) in vectors.column_mut(j).iter_mut().zip(&column) {
            *out = v * inv;
        }
    }
    Ok(ArrowheadEigen { values, vectors })
}

/// f(λ) in unshifted coordinates (only used away from the poles).
fn secular(a: f64, z2: &[f64], d: &[f64], lambda: f64) -> f64 {
    a - lambda
        - z2.iter()
            .zip(d)
            .map(|(z2, d)| z2 / (d - lambda))
            .sum::<f64>()
}

/// Σ z_k²/(δ_k − τ) and Σ z_k²/(δ_k − τ)², δ_k = d_k − σ. Two interleaved sums per quantity so
/// the loop runs two lanes wide (the order is fixed, so results stay reproducible).
fn partial_sums(z2: &[f64], d: &[f64], sigma: f64, tau: f64) -> (f64, f64) {
    let (mut s, mut ds) = ([0.0f64; 2], [0.0f64; 2]);
    let (zc, dc) = (z2.chunks_exact(2), d.chunks_exact(2));
    let (zr, dr) = (zc.remainder(), dc.remainder());
    for (z2, d) in zc.zip(dc) {
        for i in 0..2 {
            let inv = 1.0 / ((d[i] - sigma) - tau);
            let t = z2[i] * inv;
            s[i] += t;
            ds[i] += t * inv;
        }
    }
    for (z2, d) in zr.iter().zip(dr) {
        let inv = 1.0 / ((d - sigma) - tau);
        let t = z2 * inv;
        s[0] += t;
        ds[0] += t * inv;
    }
    (s[0] + s[1], ds[0] + ds[1])
}

/// The j-th root (ascending) as (index of the shift pole σ, offset τ = λ − σ).
///
/// Newton runs on φ(τ) = f(τ)·Π_p (δ_p − τ) over the bracketing poles p, which is smooth on the
/// closed bracket (the two nearest poles are multiplied out analytically) and changes sign
/// exactly once inside it.
///
/// One piece on purpose: the pole chosen as the shift, the bracket and the safeguarded Newton
/// iteration share σ, the bracket's known signs and the partial sums, and the comments derive
/// each from the one before; apart, every step would restate the others' invariants.
fn secular_root(
    a: f64,
    z2: &[f64],
    d: &[f64],
    znorm: f64,
    j: usize,
    guess: Option<f64>,
) -> Result<(usize, f64)> {
    let n = d.len();
    let left = j.checked_sub(1);
    let right = (j < n).then_some(j);
    let near_guess = |l: usize, r: usize| {
        guess
            .filter(|g| *g > d[l] && *g < d[r])
            .map(|g| if g - d[l] < d[r] - g { l } else { r })
    };
    let sigma_idx = match (left, right) {
        (None, Some(r)) => r,
        (Some(l), None) => l,
        (Some(l), Some(r)) => {
            if let Some(p) = near_guess(l, r) {
                p // the root has barely moved since the guess: shift to the pole it was near
            } else if secular(a, z2, d, 0.5 * (d[l] + d[r])) > 0.0 {
                r // f falls through the gap: positive at the middle means the root is right of it
            } else {
                l
            }
        }
        (None, None) => bail!("arrowhead: no poles"),
    };
    let sigma = d[sigma_idx];
    // Weyl: every eigenvalue lies within ‖z‖ of diag(a, d); widen a hair for rounding.
    let slack = znorm * (1.0 + 1e-12) + 1e-300;
    let (lo, hi) = match (left, right) {
        (None, Some(_)) => (a.min(d[0]) - slack - sigma, 0.0),
        (Some(_), None) => (0.0, a.max(d[n - 1]) + slack - sigma),
        // With a guess the side was not tested: bracket the whole gap (φ is finite at both poles).
        (Some(l), Some(r)) if near_guess(l, r).is_some() => (d[l] - sigma, d[r] - sigma),
        (Some(l), Some(r)) if sigma_idx == r => (0.5 * (d[l] - d[r]), 0.0),
        (Some(l), Some(r)) => (0.0, 0.5 * (d[r] - d[l])),
        (None, None) => unreachable!("handled above"),
    };
    let dl = left.map(|l| d[l] - sigma);
    let dr = right.map(|r| d[r] - sigma);
    // The poles other than the bracketing ones: indices [0, left) and (right, n).
    let lo_end = left.unwrap_or(0);
    let hi_start = right.map_or(n, |r| r + 1);
    let a_shift = a - sigma;
    let phi = |tau: f64| -> (f64, f64) {
        let (s1, ds1) = partial_sums(&z2[..lo_end], &d[..lo_end], sigma, tau);
        let (s2, ds2) = partial_sums(&z2[hi_start..], &d[hi_start..], sigma, tau);
        let g = a_shift - tau - (s1 + s2);
        let dg = -1.0 - (ds1 + ds2);
        match (dl, dr) {
            (Some(dl), Some(dr)) => {
                let (zl, zr) = (z2[lo_end], z2[hi_start - 1]);
                let (pl, pr) = (dl - tau, dr - tau);
                let p = pl * pr;
                let dp = -(pl + pr);
                (p * g - zl * pr - zr * pl, dp * g + p * dg + zl + zr)
            }
            (None, Some(dr)) => {
                let pr = dr - tau;
                (pr * g - z2[hi_start - 1], -g + pr * dg)
            }
            (Some(dl), None) => {
                let pl = dl - tau;
                (pl * g - z2[lo_end], -g + pl * dg)
            }
            (None, None) => unreachable!("handled above"),
        }
    };

    // The signs at the bracket ends are known, so they are not evaluated: at a bracketing pole p,
    // φ = −z_p²·|δ_q − δ_p| (or −z_p² with one pole) < 0; at the middle of a gap φ has the sign
    // opposite to f there (P < 0), which chose the half; at a Weyl bound φ has the sign of P.
    // So φ(lo) < 0 < φ(hi) except for the lowest root, where φ(lo) > 0 > φ(hi = pole).
    let (mut xl, mut xh) = if left.is_none() { (hi, lo) } else { (lo, hi) };
    let (bl, bh) = (lo.min(hi), lo.max(hi));
    let mut x = match guess.map(|g| g - sigma) {
        Some(t) if t > bl && t < bh => t,
        _ => 0.5 * (lo + hi),
    };
    let mut dx_old = (hi - lo).abs();
    let mut dx = dx_old;
    let (mut f, mut df) = phi(x);
    for _ in 0..200 {
        if f == 0.0 {
            break;
        }
        let newton_leaves = ((x - xh) * df - f) * ((x - xl) * df - f) > 0.0;
        if newton_leaves || (2.0 * f).abs() > (dx_old * df).abs() {
            dx_old = dx;
            dx = 0.5 * (xh - xl);
            x = xl + dx;
        } else {
            dx_old = dx;
            dx = f / df;
            x -= dx;
            // Newton converges quadratically here: after a step of 1e-9 relative the error left
            // is below rounding, and one more evaluation would only confirm it.
            if dx.abs() <= 1e-9 * x.abs() {
                break;
            }
        }
        if dx.abs() <= 2.0 * f64::EPSILON * x.abs()
            || (xh - xl).abs() <= 2.0 * f64::EPSILON * x.abs()
        {
            break;
        }
        (f, df) = phi(x);
        if f < 0.0 {
            xl = x;
        } else {
            xh = x;
        }
    }
    if !x.is_finite() {
        bail!("arrowhead: eigenvalue {j} did not converge");
    }
    Ok((sigma_idx, x))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dense(a: f64, z: &[f64], d: &[f64]) -> DMatrix<f64> {
        let n = d.len();
        let mut m = DMatrix::zeros(n + 1, n + 1);
        m[(0, 0)] = a;
        for i in 0..n {
            m[(0, i + 1)] = z[i];
            m[(i + 1, 0)] = z[i];
            m[(i + 1, i + 1)] = d[i];
        }
        m
    }

    fn check(a: f64, z: &[f64], d: &[f64]) {
        let m = dense(a, z, d);
        let ours = arrowhead_eigen(a, z, d, None).unwrap();
        let mut reference: Vec<f64> = m
            .clone()
            .symmetric_eigen()
            .eigenvalues
            .iter()
            .copied()
            .collect();
        reference.sort_by(f64::total_cmp);
        let scale = reference.iter().fold(0.0f64, |s, x| s.max(x.abs()));
        for (x, y) in ours.values.iter().zip(&reference) {
            assert!((x - y).abs() <= 1e-12 * scale, "eigenvalue {x} vs {y}");
        }
        let v = &ours.vectors;
        let n = d.len() + 1;
        let ortho = (v.transpose() * v - DMatrix::<f64>::identity(n, n))
            .abs()
            .max();
        assert!(ortho < 1e-12, "orthogonality {ortho:e} at n = {n}");
        let recon = v
            * DMatrix::from_diagonal(&nalgebra::DVector::from_vec(ours.values.clone()))
            * v.transpose();
        let err = (recon - &m).abs().max();
        assert!(err < 1e-12 * scale, "reconstruction {err:e}");
        // With the solution as a guess, the same answer comes back.
        let again = arrowhead_eigen(a, z, d, Some(&ours.values)).unwrap();
        for (x, y) in again.values.iter().zip(&ours.values) {
            assert!((x - y).abs() <= 1e-13 * scale);
        }
    }

    #[test]
    fn matches_dense_symmetric_eigen_on_rc_networks() {
        // The shape of eq. (17): poles (2n+1)², couplings falling like 1/(2n+1).
        for n in [1usize, 2, 5, 28, 76, 177] {
            let d: Vec<f64> = (0..n)
                .map(|i| 0.55 * ((2 * i + 1) as f64).powi(2))
                .collect();
            let z: Vec<f64> = (0..n).map(|i| -60.0 * ((2 * i + 1) as f64)).collect();
            let a = 1250.0 + 60.0 * n as f64;
            check(a, &z, &d);
        }
    }

    #[test]
    fn matches_dense_symmetric_eigen_on_awkward_matrices() {
        // Weak couplings (eigenvalues hugging the poles), strong couplings, a below the poles.
        check(3.0, &[1e-6, -2e-6, 3e-6], &[1.0, 2.0, 4.0]);
        check(-5.0, &[10.0, 20.0, -30.0, 5.0], &[-1.0, 0.5, 0.6, 100.0]);
        check(1e4, &[1e3; 6], &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
    }

    #[test]
    fn rejects_bad_input_instead_of_panicking() {
        assert!(arrowhead_eigen(1.0, &[1.0], &[1.0, 2.0], None).is_err());
        assert!(arrowhead_eigen(1.0, &[1.0, 1.0], &[2.0, 1.0], None).is_err());
        assert!(arrowhead_eigen(1.0, &[0.0, 1.0], &[1.0, 2.0], None).is_err());
        assert!(arrowhead_eigen(f64::NAN, &[1.0], &[1.0], None).is_err());
        let one = arrowhead_eigen(2.5, &[], &[], None).unwrap();
        assert_eq!(one.values, vec![2.5]);
    }
}
