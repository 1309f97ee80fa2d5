//! Iterative solvers: preconditioned conjugate gradients (Hestenes & Stiefel
//! 1952) on symmetric positive definite operators, matrix-free or not, and
//! CGLS (CG on the normal equations without forming `AᵀA`; Björck, *Numerical
//! Methods for Least Squares Problems*, 1996, §7.4) for ill-conditioned
//! stacks of energies.

use crate::least_squares::Problem;
use crate::symmetric::SymmetricMatrix;
use crate::{Error, Result};
use rayon::prelude::*;

/// A symmetric positive definite linear operator `y = A x`.
pub trait LinearOperator: Sync {
    /// Dimension `n`.
    fn dim(&self) -> usize;
    /// Writes `A x` into `y` (both of length `n`).
    fn apply(&self, x: &[f64], y: &mut [f64]);
}

impl LinearOperator for SymmetricMatrix {
    fn dim(&self) -> usize {
        self.n
    }
    fn apply(&self, x: &[f64], y: &mut [f64]) {
        self.mul(x, y)
    }
}

/// A matrix-free operator from a closure `f(x, y)` writing `A x` into `y`.
pub struct FnOperator<F> {
    /// Dimension.
    pub n: usize,
    /// The product.
    pub f: F,
}

impl<F: Fn(&[f64], &mut [f64]) + Sync> LinearOperator for FnOperator<F> {
    fn dim(&self) -> usize {
        self.n
    }
    fn apply(&self, x: &[f64], y: &mut [f64]) {
        (self.f)(x, y)
    }
}

/// A preconditioner `z = M⁻¹ r` with `M ≈ A` symmetric positive definite.
pub trait Preconditioner: Sync {
    /// Writes `M⁻¹ r` into `z`.
    fn apply(&self, r: &[f64], z: &mut [f64]);
}

/// No preconditioning (`M = I`).
#[derive(Debug, Clone, Copy, Default)]
pub struct Identity;

impl Preconditioner for Identity {
    fn apply(&self, r: &[f64], z: &mut [f64]) {
        z.copy_from_slice(r);
    }
}

/// Jacobi preconditioner `M = diag(A)`.
#[derive(Debug, Clone)]
pub struct Jacobi {
    inv_diag: Vec<f64>,
}

impl Jacobi {
    /// From the diagonal of `a`; a non-positive diagonal entry is
    /// [`Error::NotPositiveDefinite`].
    pub fn new(a: &SymmetricMatrix) -> Result<Self> {
        Self::from_diagonal(&a.diagonal())
    }

    /// From a given diagonal (for matrix-free operators).
    pub fn from_diagonal(d: &[f64]) -> Result<Self> {
        if let Some(i) = d.iter().position(|&x| !(x > 0.0 && x.is_finite())) {
            return Err(Error::NotPositiveDefinite { unknown: i });
        }
        Ok(Jacobi {
            inv_diag: d.iter().map(|x| 1.0 / x).collect(),
        })
    }
}

impl Preconditioner for Jacobi {
    fn apply(&self, r: &[f64], z: &mut [f64]) {
        for ((z, r), d) in z.iter_mut().zip(r).zip(&self.inv_diag) {
            *z = r * d;
        }
    }
}

/// Incomplete Cholesky IC(0), `M = L̃ L̃ᵀ` with `L̃` restricted to the
/// pattern of the lower triangle of `A` (Meijerink & van der Vorst 1977).
#[derive(Debug, Clone)]
pub struct IncompleteCholesky {
    /// Rows of `L̃` (CSR, sorted, diagonal last in each row).
    offsets: Vec<usize>,
    cols: Vec<usize>,
    vals: Vec<f64>,
}

impl IncompleteCholesky {
    /// Factorizes `a`; a pivot that breaks down (non-positive) is
    /// [`Error::NotPositiveDefinite`] naming the row.
    pub fn new(a: &SymmetricMatrix) -> Result<Self> {
        let n = a.n;
        let mut offsets = Vec::with_capacity(n + 1);
        offsets.push(0);
        let mut cols = Vec::new();
        let mut vals = Vec::new();
        for i in 0..n {
            let (s, e) = (a.offsets[i], a.offsets[i + 1]);
            let mut has_diag = false;
            for p in s..e {
                let j = a.cols[p];
                if j < i {
                    cols.push(j);
                    vals.push(a.vals[p]);
                } else if j == i {
                    has_diag = true;
                    cols.push(i);
                    vals.push(a.vals[p]);
                }
            }
            if !has_diag {
                return Err(Error::NotPositiveDefinite { unknown: i });
            }
            offsets.push(cols.len());
        }
        // Row-oriented IC(0): L_ik = (a_ik − Σ_{j<k} L_ij L_kj) / L_kk,
        // L_ii = sqrt(a_ii − Σ_{j<i} L_ij²), all restricted to the pattern.
        for i in 0..n {
            let (s, e) = (offsets[i], offsets[i + 1]);
            for p in s..e - 1 {
                let k = cols[p];
                let (ks, ke) = (offsets[k], offsets[k + 1]);
                // sparse dot of row i (before p) and row k (before its diagonal)
                let (mut a_, mut b_) = (s, ks);
                let mut dot = 0.0;
                while a_ < p && b_ < ke - 1 {
                    match cols[a_].cmp(&cols[b_]) {
                        std::cmp::Ordering::Less => a_ += 1,
                        std::cmp::Ordering::Greater => b_ += 1,
                        std::cmp::Ordering::Equal => {
                            dot += vals[a_] * vals[b_];
                            a_ += 1;
                            b_ += 1;
                        }
                    }
                }
                vals[p] = (vals[p] - dot) / vals[ke - 1];
            }
            let sq: f64 = vals[s..e - 1].iter().map(|v| v * v).sum();
            let d = vals[e - 1] - sq;
            if !(d > 0.0) {
                return Err(Error::NotPositiveDefinite { unknown: i });
            }
            vals[e - 1] = d.sqrt();
        }
        Ok(IncompleteCholesky {
            offsets,
            cols,
            vals,
        })
    }
}

impl Preconditioner for IncompleteCholesky {
    fn apply(&self, r: &[f64], z: &mut [f64]) {
        let n = self.offsets.len() - 1;
        // L y = r
        for i in 0..n {
            let (s, e) = (self.offsets[i], self.offsets[i + 1]);
            let mut acc = r[i];
            for p in s..e - 1 {
                acc -= self.vals[p] * z[self.cols[p]];
            }
            z[i] = acc / self.vals[e - 1];
        }
        // Lᵀ z = y, by columns of Lᵀ (rows of L) from the last.
        for i in (0..n).rev() {
            let (s, e) = (self.offsets[i], self.offsets[i + 1]);
            z[i] /= self.vals[e - 1];
            let zi = z[i];
            for p in s..e - 1 {
                z[self.cols[p]] -= self.vals[p] * zi;
            }
        }
    }
}

/// Stopping rule of an iterative solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IterativeParams {
    /// Stop when the residual norm falls below `tolerance × ‖b‖` (for CGLS,
    /// the normal-equation residual `‖Aᵀ(b − Ax)‖` relative to `‖Aᵀb‖`).
    pub tolerance: f64,
    /// Stop after this many iterations.
    pub max_iterations: usize,
}

impl Default for IterativeParams {
    fn default() -> Self {
        IterativeParams {
            tolerance: 1e-10,
            max_iterations: 10_000,
        }
    }
}

/// What an iterative solve did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IterativeReport {
    /// Iterations performed.
    pub iterations: usize,
    /// Final relative residual.
    pub relative_residual: f64,
    /// Whether the tolerance was met.
    pub converged: bool,
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Preconditioned conjugate gradients for `A x = b` (Hestenes & Stiefel
/// 1952; Saad, *Iterative Methods for Sparse Linear Systems*, Alg. 9.1),
/// starting from the given `x` (warm start: pass the previous solution).
///
/// Returns the report; [`Error::NonFinite`] if the iteration produced NaN
/// (an operator that is not positive definite).
pub fn conjugate_gradient(
    a: &dyn LinearOperator,
    m: &dyn Preconditioner,
    b: &[f64],
    x: &mut [f64],
    params: IterativeParams,
) -> Result<IterativeReport> {
    let n = a.dim();
    if b.len() != n || x.len() != n {
        return Err(Error::Invalid(format!("b and x must have {n} entries")));
    }
    let bn = dot(b, b).sqrt();
    if bn == 0.0 {
        x.fill(0.0);
        return Ok(IterativeReport {
            iterations: 0,
            relative_residual: 0.0,
            converged: true,
        });
    }
    let mut r = vec![0.0; n];
    a.apply(x, &mut r);
    for (ri, bi) in r.iter_mut().zip(b) {
        *ri = bi - *ri;
    }
    let mut z = vec![0.0; n];
    m.apply(&r, &mut z);
    let mut p = z.clone();
    let mut q = vec![0.0; n];
    let mut rz = dot(&r, &z);
    let mut res = dot(&r, &r).sqrt() / bn;
    let mut it = 0;
    while res > params.tolerance && it < params.max_iterations {
        a.apply(&p, &mut q);
        let pq = dot(&p, &q);
        if !(pq > 0.0) {
            if pq.is_nan() {
                return Err(Error::NonFinite("conjugate gradient produced NaN".into()));
            }
            return Err(Error::NotPositiveDefinite { unknown: 0 });
        }
        let alpha = rz / pq;
        for i in 0..n {
            x[i] += alpha * p[i];
            r[i] -= alpha * q[i];
        }
        m.apply(&r, &mut z);
        let rz_new = dot(&r, &z);
        let beta = rz_new / rz;
        rz = rz_new;
        for i in 0..n {
            p[i] = z[i] + beta * p[i];
        }
        res = dot(&r, &r).sqrt() / bn;
        it += 1;
    }
    if !res.is_finite() {
        return Err(Error::NonFinite("conjugate gradient diverged".into()));
    }
    Ok(IterativeReport {
        iterations: it,
        relative_residual: res,
        converged: res <= params.tolerance,
    })
}

/// [`conjugate_gradient`] for `r` right-hand sides at once (`b`, `x` of
/// `n × r`, column-major: one right-hand side per contiguous column),
/// columns solved in parallel; each column's arithmetic is independent of
/// the thread count.
pub fn conjugate_gradient_columns(
    a: &dyn LinearOperator,
    m: &dyn Preconditioner,
    b: &[f64],
    x: &mut [f64],
    r: usize,
    params: IterativeParams,
) -> Result<Vec<IterativeReport>> {
    let n = a.dim();
    if b.len() != n * r || x.len() != n * r {
        return Err(Error::Invalid(format!(
            "b and x must have {n} × {r} entries"
        )));
    }
    b.par_chunks(n.max(1))
        .zip(x.par_chunks_mut(n.max(1)))
        .map(|(bc, xc)| conjugate_gradient(a, m, bc, xc, params))
        .collect()
}

/// CGLS for the stacked weighted least-squares [`Problem`] (fixed unknowns
/// honoured exactly): CG on `AᵀWA x = AᵀWb` applied as `Aᵀ(W(A p))`, never
/// forming the normal matrix (Björck 1996, §7.4.1). `x` (`n_unknowns × r`
/// row-major) is the warm start and receives the solution; one report per
/// right-hand side column.
pub fn cgls(
    problem: &Problem,
    x: &mut [f64],
    params: IterativeParams,
) -> Result<Vec<IterativeReport>> {
    problem.validate()?;
    let n = problem.n_unknowns;
    let rr = problem.n_rhs;
    if x.len() != n * rr {
        return Err(Error::Invalid(format!("x must have {n} × {rr} entries")));
    }
    let mut free = vec![true; n];
    for (u, v) in &problem.fixed {
        free[*u] = false;
        x[u * rr..(u + 1) * rr].copy_from_slice(v);
    }
    let mut reports = Vec::with_capacity(rr);
    for c in 0..rr {
        // Column c: x_c over all unknowns (fixed entries held).
        let mut xc: Vec<f64> = (0..n).map(|i| x[i * rr + c]).collect();
        let apply = |v: &[f64], out: &mut Vec<Vec<f64>>| {
            for (e, o) in problem.energies.iter().zip(out.iter_mut()) {
                for k in 0..e.rows.nrows() {
                    let (cs, vs) = e.rows.row(k);
                    o[k] = cs.iter().zip(vs).map(|(&j, &a)| a * v[j as usize]).sum();
                }
            }
        };
        let apply_t = |s: &[Vec<f64>], out: &mut [f64]| {
            out.fill(0.0);
            for (e, sk) in problem.energies.iter().zip(s) {
                for k in 0..e.rows.nrows() {
                    let wk = e.row_weight(k) * sk[k];
                    let (cs, vs) = e.rows.row(k);
                    for (&j, &a) in cs.iter().zip(vs) {
                        out[j as usize] += a * wk;
                    }
                }
            }
            for (o, f) in out.iter_mut().zip(&free) {
                if !f {
                    *o = 0.0;
                }
            }
        };
        let mut resid: Vec<Vec<f64>> = problem
            .energies
            .iter()
            .map(|e| vec![0.0; e.rows.nrows()])
            .collect();
        apply(&xc, &mut resid);
        for (e, s) in problem.energies.iter().zip(resid.iter_mut()) {
            for k in 0..s.len() {
                s[k] = e.rhs[k * rr + c] - s[k];
            }
        }
        // Reference norm ‖Aᵀ W b‖ (with fixed values moved to b).
        let mut bref: Vec<Vec<f64>> = resid.clone();
        {
            let mut ax = bref.clone();
            let xf: Vec<f64> = (0..n).map(|i| if free[i] { 0.0 } else { xc[i] }).collect();
            apply(&xf, &mut ax);
            for ((e, b), a) in problem.energies.iter().zip(bref.iter_mut()).zip(&ax) {
                for k in 0..b.len() {
                    b[k] = e.rhs[k * rr + c] - a[k];
                }
            }
        }
        let mut g = vec![0.0; n];
        apply_t(&bref, &mut g);
        let gref = dot(&g, &g).sqrt();
        let mut s = vec![0.0; n];
        apply_t(&resid, &mut s);
        let mut p = s.clone();
        let mut gamma = dot(&s, &s);
        let mut q: Vec<Vec<f64>> = resid.iter().map(|v| vec![0.0; v.len()]).collect();
        let scale = if gref > 0.0 { gref } else { 1.0 };
        let mut res = gamma.sqrt() / scale;
        let mut it = 0;
        while res > params.tolerance && it < params.max_iterations {
            apply(&p, &mut q);
            let mut qq = 0.0;
            for (e, qe) in problem.energies.iter().zip(&q) {
                for k in 0..qe.len() {
                    qq += e.row_weight(k) * qe[k] * qe[k];
                }
            }
            if !(qq > 0.0) {
                return Err(Error::Singular { unknown: None });
            }
            let alpha = gamma / qq;
            for i in 0..n {
                xc[i] += alpha * p[i];
            }
            for (re, qe) in resid.iter_mut().zip(&q) {
                for k in 0..re.len() {
                    re[k] -= alpha * qe[k];
                }
            }
            apply_t(&resid, &mut s);
            let gamma_new = dot(&s, &s);
            let beta = gamma_new / gamma;
            gamma = gamma_new;
            for i in 0..n {
                p[i] = s[i] + beta * p[i];
            }
            res = gamma.sqrt() / scale;
            it += 1;
        }
        if !res.is_finite() || xc.iter().any(|v| !v.is_finite()) {
            return Err(Error::NonFinite("CGLS diverged".into()));
        }
        for i in 0..n {
            x[i * rr + c] = xc[i];
        }
        reports.push(IterativeReport {
            iterations: it,
            relative_residual: res,
            converged: res <= params.tolerance,
        });
    }
    Ok(reports)
}
