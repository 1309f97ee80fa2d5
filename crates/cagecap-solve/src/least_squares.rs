//! Stacked weighted linear least squares, `min Σ_e w_e Σ_k γ_{e,k} ‖A_{e,k} X − B_{e,k}‖²`
//! (Savoye 2014, §2.3.4 eq. 2.6 for CageIK, §3.3.3 for animation conversion,
//! §4.3.4 for ICP-like registration), solved through the normal equations
//! `(Σ_e w_e A_eᵀ Γ_e A_e) X = Σ_e w_e A_eᵀ Γ_e B_e` by Cholesky.

use crate::rows::SparseRows;
use crate::symmetric::{SparseCholesky, SymmetricMatrix, check_finite};
use crate::{Error, Result};
use faer::linalg::matmul::triangular::{BlockStructure, matmul};
use faer::{Accum, Mat, Par};
use rayon::prelude::*;

/// One weighted linear energy `w Σ_k γ_k ‖a_k · X − b_k‖²`: sparse rows
/// `a_k` over the unknowns, their targets `b_k` (one per right-hand side),
/// per-row weights `γ_k` and one energy weight `w` (the book's α, β).
#[derive(Debug, Clone, PartialEq)]
pub struct Energy {
    /// The rows `A_e`.
    pub rows: SparseRows,
    /// Targets `B_e`, `nrows × r` row-major.
    pub rhs: Vec<f64>,
    /// Per-row weights `γ_k ≥ 0`; empty means all ones.
    pub row_weights: Vec<f64>,
    /// Energy weight `w ≥ 0`.
    pub weight: f64,
}

impl Energy {
    /// An energy of weight 1 with unit row weights.
    pub fn new(rows: SparseRows, rhs: Vec<f64>) -> Self {
        Energy {
            rows,
            rhs,
            row_weights: Vec::new(),
            weight: 1.0,
        }
    }

    /// Sets the energy weight.
    pub fn with_weight(mut self, weight: f64) -> Self {
        self.weight = weight;
        self
    }

    /// Sets the per-row weights.
    pub fn with_row_weights(mut self, row_weights: Vec<f64>) -> Self {
        self.row_weights = row_weights;
        self
    }

    /// Effective weight `w γ_k` of row `k`.
    pub fn row_weight(&self, k: usize) -> f64 {
        if self.row_weights.is_empty() {
            self.weight
        } else {
            self.weight * self.row_weights[k]
        }
    }
}

/// A least-squares problem: `n_unknowns` points with `n_rhs` coordinates each
/// (3 for positions, more for many right-hand sides), a stack of energies,
/// and unknowns fixed to given values (hard constraints, eliminated exactly:
/// their columns leave the system and their contribution moves to the
/// right-hand side; §2.4.2 pins the skeleton root this way).
#[derive(Debug, Clone, PartialEq)]
pub struct Problem {
    /// Number of unknown points `n`.
    pub n_unknowns: usize,
    /// Coordinates per point `r` (columns of `X`).
    pub n_rhs: usize,
    /// The energies.
    pub energies: Vec<Energy>,
    /// Fixed unknowns and their values (`r` each), sorted or not, unique.
    pub fixed: Vec<(usize, Vec<f64>)>,
}

impl Problem {
    /// An empty problem over `n_unknowns` points with `n_rhs` coordinates.
    pub fn new(n_unknowns: usize, n_rhs: usize) -> Self {
        Problem {
            n_unknowns,
            n_rhs,
            energies: Vec::new(),
            fixed: Vec::new(),
        }
    }

    /// Adds an energy.
    pub fn with_energy(mut self, e: Energy) -> Self {
        self.energies.push(e);
        self
    }

    /// Fixes unknown `u` to `value`.
    pub fn with_fixed(mut self, u: usize, value: Vec<f64>) -> Self {
        self.fixed.push((u, value));
        self
    }

    /// Checks sizes, indices, finiteness and signs of everything.
    pub fn validate(&self) -> Result<()> {
        let r = self.n_rhs;
        if r == 0 {
            return Err(Error::Invalid(
                "a problem needs at least one right-hand side".into(),
            ));
        }
        for (i, e) in self.energies.iter().enumerate() {
            e.rows
                .validate()
                .map_err(|err| Error::Invalid(format!("energy {i}: {err}")))?;
            let m = e.rows.nrows();
            if e.rows.ncols != self.n_unknowns {
                return Err(Error::Invalid(format!(
                    "energy {i} has {} columns but the problem has {} unknowns",
                    e.rows.ncols, self.n_unknowns
                )));
            }
            if e.rhs.len() != m * r {
                return Err(Error::Invalid(format!(
                    "energy {i} has {} target values, expected {m} rows × {r}",
                    e.rhs.len()
                )));
            }
            if !e.row_weights.is_empty() && e.row_weights.len() != m {
                return Err(Error::Invalid(format!(
                    "energy {i} has {} row weights for {m} rows",
                    e.row_weights.len()
                )));
            }
            if !(e.weight.is_finite() && e.weight >= 0.0) {
                return Err(Error::Invalid(format!(
                    "energy {i} has weight {}; weights must be finite and ≥ 0",
                    e.weight
                )));
            }
            if let Some(k) = e
                .row_weights
                .iter()
                .position(|w| !(w.is_finite() && *w >= 0.0))
            {
                return Err(Error::Invalid(format!(
                    "energy {i} row {k} has weight {}; weights must be finite and ≥ 0",
                    e.row_weights[k]
                )));
            }
            if let Some(p) = e.rhs.iter().position(|v| !v.is_finite()) {
                return Err(Error::NonFinite(format!(
                    "energy {i} target {} is {}",
                    p / r,
                    e.rhs[p]
                )));
            }
        }
        let mut seen = vec![false; self.n_unknowns];
        for (u, v) in &self.fixed {
            if *u >= self.n_unknowns {
                return Err(Error::Invalid(format!(
                    "fixed unknown {u} out of range ({} unknowns)",
                    self.n_unknowns
                )));
            }
            if std::mem::replace(&mut seen[*u], true) {
                return Err(Error::Invalid(format!("unknown {u} is fixed twice")));
            }
            if v.len() != r || v.iter().any(|x| !x.is_finite()) {
                return Err(Error::Invalid(format!(
                    "fixed unknown {u} needs {r} finite values"
                )));
            }
        }
        Ok(())
    }
}

/// The energy of each term at `x` (`n_unknowns × r` row-major):
/// `w_e Σ_k γ_k ‖a_k x − b_k‖²`, the per-energy residual diagnostics.
pub fn energy_residuals(problem: &Problem, x: &[f64]) -> Vec<f64> {
    let r = problem.n_rhs;
    problem
        .energies
        .iter()
        .map(|e| {
            let mut ax = vec![0.0; e.rows.nrows() * r];
            e.rows.mul(x, r, &mut ax);
            (0..e.rows.nrows())
                .map(|k| {
                    let d: f64 = (0..r)
                        .map(|c| (ax[k * r + c] - e.rhs[k * r + c]).powi(2))
                        .sum();
                    e.row_weight(k) * d
                })
                .sum()
        })
        .collect()
}

/// How to factorize the normal equations.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    /// Dense Cholesky for up to [`DENSE_LIMIT`] free unknowns, sparse above.
    Auto,
    /// Dense Cholesky (faer `cholesky_in_place`), normal matrix assembled by a
    /// blocked symmetric rank-k update for dense rows.
    Dense,
    /// Sparse supernodal Cholesky with AMD ordering (faer), symbolic analysis
    /// kept for refactorization.
    Sparse,
}

/// Free unknowns up to which [`Method::Auto`] picks the dense path.
///
/// Measured (CPU time, one thread) on cage-like stacks, 4n data rows of k
/// weights plus a ring Laplacian: the dense factorization is faster up to
/// n ≈ 1 000 (k = 8: 8.3 vs 13.8 ms at 800, 73 vs 36 ms at 1 600; k = 16:
/// faster still at 1 600) and a dense solve up to n ≈ 600 (k = 8) to
/// 1 100 (k = 16); 800 sits between the two crossovers.
pub const DENSE_LIMIT: usize = 800;

/// An energy's rows restricted to the free unknowns, by column (CSC), plus
/// the entries on fixed unknowns (moved to the right-hand side).
#[derive(Debug, Clone)]
struct Columns {
    /// Column starts over free unknowns.
    ptr: Vec<usize>,
    /// Row of each entry.
    row: Vec<u32>,
    /// `value` of each entry.
    val: Vec<f64>,
    /// `(row, unknown, value)` of entries on fixed unknowns.
    fixed: Vec<(u32, u32, f64)>,
}

enum Factor {
    /// Cholesky factor `L`, row-major `n × n` (lower triangle used).
    Dense(Vec<f64>),
    Sparse {
        chol: SparseCholesky,
        normal: SymmetricMatrix,
    },
}

/// The Cholesky factorization of a problem's normal equations, kept to
/// solve for new targets and new fixed values, and refactorized cheaply when
/// only the weights change (the sparse path keeps its symbolic analysis).
pub struct Factorization {
    n_unknowns: usize,
    n_rhs: usize,
    /// free index → unknown.
    free: Vec<usize>,
    /// unknown → free index, or `u32::MAX` when fixed.
    slot: Vec<u32>,
    columns: Vec<Columns>,
    /// Effective row weights `w γ_k` per energy.
    weights: Vec<Vec<f64>>,
    /// Per energy: (nrows, nnz) of its rows at factorization.
    shape: Vec<(usize, usize)>,
    factor: Factor,
    /// Dense path: per energy assembled densely, its scaled transpose, so a
    /// new right-hand side is one matrix product.
    dense_at: Vec<Option<DenseRows>>,
}

/// `S = A_eᵀ Γ_e^½` over the free unknowns (`n_free × nrows_e`,
/// column-major) and `Γ_e^½`: `A_eᵀ Γ_e B = S (Γ_e^½ B)`.
struct DenseRows {
    st: Mat<f64>,
    sw: Vec<f64>,
}

impl std::fmt::Debug for Factorization {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Factorization")
            .field("n_unknowns", &self.n_unknowns)
            .field("n_free", &self.free.len())
            .field("dense", &self.is_dense())
            .finish()
    }
}

/// Factorizes the normal equations of `problem` with [`Method::Auto`].
pub fn factorize(problem: &Problem) -> Result<Factorization> {
    Factorization::new(problem, Method::Auto)
}

impl Factorization {
    /// Validates `problem`, eliminates its fixed unknowns, assembles
    /// `N = Σ_e w_e A_eᵀ Γ_e A_e` over the free unknowns and factorizes it.
    ///
    /// Errors: [`Error::Unconstrained`] naming the unknowns no weighted row
    /// touches, [`Error::Singular`] when the energies touch every unknown but
    /// leave the system rank deficient, [`Error::NotPositiveDefinite`].
    pub fn new(problem: &Problem, method: Method) -> Result<Self> {
        problem.validate()?;
        let n = problem.n_unknowns;
        let mut slot = vec![0u32; n];
        for (u, _) in &problem.fixed {
            slot[*u] = u32::MAX;
        }
        let mut free = Vec::with_capacity(n);
        for u in 0..n {
            if slot[u] != u32::MAX {
                slot[u] = free.len() as u32;
                free.push(u);
            }
        }
        let dense = match method {
            Method::Auto => free.len() <= DENSE_LIMIT,
            Method::Dense => true,
            Method::Sparse => false,
        };
        let mut this = Factorization {
            n_unknowns: n,
            n_rhs: problem.n_rhs,
            free,
            slot,
            columns: Vec::new(),
            weights: Vec::new(),
            shape: Vec::new(),
            factor: Factor::Dense(Vec::new()),
            dense_at: Vec::new(),
        };
        this.build(problem, dense, true)?;
        Ok(this)
    }

    /// Refactorizes after the weights (energy or per-row) or the matrix
    /// values changed; the rows' sparsity pattern and the fixed set must be
    /// the same as at [`Factorization::new`] (else [`Error::PatternChanged`]).
    /// The sparse path reuses its symbolic analysis.
    pub fn refactorize(&mut self, problem: &Problem) -> Result<()> {
        problem.validate()?;
        let same = problem.n_unknowns == self.n_unknowns
            && problem.n_rhs == self.n_rhs
            && problem.energies.len() == self.shape.len()
            && problem
                .energies
                .iter()
                .zip(&self.shape)
                .all(|(e, s)| (e.rows.nrows(), e.rows.nnz()) == *s)
            && problem.fixed.len() == self.n_unknowns - self.free.len()
            && problem.fixed.iter().all(|(u, _)| self.slot[*u] == u32::MAX);
        if !same {
            return Err(Error::PatternChanged);
        }
        let dense = self.is_dense();
        self.build(problem, dense, false)
    }

    /// Whether the dense path was chosen.
    pub fn is_dense(&self) -> bool {
        matches!(self.factor, Factor::Dense(_))
    }

    /// Number of free (not fixed) unknowns.
    pub fn n_free(&self) -> usize {
        self.free.len()
    }

    fn build(&mut self, problem: &Problem, dense: bool, fresh: bool) -> Result<()> {
        let nf = self.free.len();
        self.columns = problem
            .energies
            .iter()
            .map(|e| self.columns_of(&e.rows, !(dense && dense_rows(e, nf))))
            .collect();
        self.weights = problem
            .energies
            .iter()
            .map(|e| (0..e.rows.nrows()).map(|k| e.row_weight(k)).collect())
            .collect();
        self.shape = problem
            .energies
            .iter()
            .map(|e| (e.rows.nrows(), e.rows.nnz()))
            .collect();
        // Unknowns no weighted nonzero touches.
        let mut touched = vec![false; nf];
        for (e, w) in problem.energies.iter().zip(&self.weights) {
            for k in 0..e.rows.nrows() {
                if w[k] > 0.0 {
                    let (cs, vs) = e.rows.row(k);
                    for (&c, &v) in cs.iter().zip(vs) {
                        let s = self.slot[c as usize];
                        if s != u32::MAX && v != 0.0 {
                            touched[s as usize] = true;
                        }
                    }
                }
            }
        }
        let untouched: Vec<usize> = (0..nf)
            .filter(|&i| !touched[i])
            .map(|i| self.free[i])
            .collect();
        if !untouched.is_empty() {
            return Err(Error::Unconstrained {
                unknowns: untouched,
            });
        }
        if nf == 0 {
            self.factor = Factor::Dense(Vec::new());
            return Ok(());
        }
        if dense {
            let (mut a, dense_at) = self.dense_normal(problem);
            self.dense_at = dense_at;
            let diag: Vec<f64> = (0..nf).map(|i| a[(i, i)]).collect();
            dense_cholesky(&mut a, &diag).map_err(|e| self.name_pivot(e))?;
            let mut l = vec![0.0; nf * nf];
            for j in 0..nf {
                for (i, &v) in a.col_as_slice(j).iter().enumerate().skip(j) {
                    l[i * nf + j] = v;
                }
            }
            self.factor = Factor::Dense(l);
        } else {
            self.dense_at.clear();
            let normal = self.sparse_normal(problem);
            let result = match &mut self.factor {
                Factor::Sparse { chol, normal: old }
                    if !fresh && old.cols == normal.cols && old.offsets == normal.offsets =>
                {
                    let r = chol.refactorize(&normal);
                    *old = normal;
                    r
                }
                _ => SparseCholesky::factorize(&normal).map(|chol| {
                    self.factor = Factor::Sparse { chol, normal };
                }),
            };
            result.map_err(|e| self.name_pivot(e))?;
        }
        Ok(())
    }

    fn name_pivot(&self, e: Error) -> Error {
        match e {
            // The normal matrix of non-negative weights is positive
            // semi-definite, so a failed pivot means rank deficiency.
            Error::NotPositiveDefinite { unknown } => Error::Singular {
                unknown: Some(self.free[unknown]),
            },
            Error::Singular { unknown: Some(u) } => Error::Singular {
                unknown: Some(self.free[u]),
            },
            e => e,
        }
    }

    /// The rows' CSC over the free unknowns and their entries on fixed
    /// ones; with `transpose` false only the latter (the energy is assembled
    /// densely and never read by column).
    fn columns_of(&self, rows: &SparseRows, transpose: bool) -> Columns {
        let nf = self.free.len();
        let mut count = vec![0usize; nf + 1];
        let mut fixed = Vec::new();
        for k in 0..rows.nrows() {
            let (cs, vs) = rows.row(k);
            for (&c, &v) in cs.iter().zip(vs) {
                let s = self.slot[c as usize];
                if s == u32::MAX {
                    fixed.push((k as u32, c, v));
                } else {
                    count[s as usize + 1] += 1;
                }
            }
        }
        if !transpose {
            return Columns {
                ptr: vec![0; nf + 1],
                row: Vec::new(),
                val: Vec::new(),
                fixed,
            };
        }
        for i in 0..nf {
            count[i + 1] += count[i];
        }
        let ptr = count.clone();
        let mut next = count;
        let total = ptr[nf];
        let mut row = vec![0u32; total];
        let mut val = vec![0.0; total];
        for k in 0..rows.nrows() {
            let (cs, vs) = rows.row(k);
            for (&c, &v) in cs.iter().zip(vs) {
                let s = self.slot[c as usize];
                if s != u32::MAX {
                    let p = next[s as usize];
                    row[p] = k as u32;
                    val[p] = v;
                    next[s as usize] += 1;
                }
            }
        }
        Columns {
            ptr,
            row,
            val,
            fixed,
        }
    }

    /// Dense `N` (lower triangle filled) and, per energy assembled densely,
    /// `S_e = A_eᵀ Γ_e^½` with `Γ_e^½`. Dense-ish energies ([`dense_rows`]):
    /// `S` as an `n_free × m` column-major block (one contiguous column per
    /// row of `A_e`), then the symmetric rank-k update `N += S Sᵀ`, lower
    /// triangle only (faer matmul, the ~`m n²` flops at BLAS-3 speed).
    /// Sparse ones: each row's weighted outer product scattered into the
    /// lower triangle.
    fn dense_normal(&self, problem: &Problem) -> (Mat<f64>, Vec<Option<DenseRows>>) {
        let nf = self.free.len();
        let mut a = Mat::<f64>::zeros(nf, nf);
        let par = if nf >= 512 { Par::rayon(0) } else { Par::Seq };
        let mut dense_at = Vec::with_capacity(problem.energies.len());
        for (e, w) in problem.energies.iter().zip(&self.weights) {
            let m = e.rows.nrows();
            if dense_rows(e, nf) {
                let sw: Vec<f64> = w.iter().map(|v| v.sqrt()).collect();
                let mut st = Mat::<f64>::zeros(nf, m);
                for k in 0..m {
                    let (cs, vs) = e.rows.row(k);
                    let sk = st.col_as_slice_mut(k);
                    for (&c, &v) in cs.iter().zip(vs) {
                        let f = self.slot[c as usize];
                        if f != u32::MAX {
                            sk[f as usize] += sw[k] * v;
                        }
                    }
                }
                matmul(
                    a.as_mut(),
                    BlockStructure::TriangularLower,
                    Accum::Add,
                    st.as_ref(),
                    BlockStructure::Rectangular,
                    st.transpose(),
                    BlockStructure::Rectangular,
                    1.0,
                    par,
                );
                dense_at.push(Some(DenseRows { st, sw }));
            } else {
                let mut idx: Vec<(usize, f64)> = Vec::new();
                for k in 0..m {
                    if w[k] == 0.0 {
                        continue;
                    }
                    let (cs, vs) = e.rows.row(k);
                    idx.clear();
                    idx.extend(cs.iter().zip(vs).filter_map(|(&c, &v)| {
                        let f = self.slot[c as usize];
                        (f != u32::MAX).then_some((f as usize, v))
                    }));
                    for &(j, vj) in &idx {
                        let wv = w[k] * vj;
                        let col = a.col_as_slice_mut(j);
                        for &(i, vi) in &idx {
                            if i >= j {
                                col[i] += wv * vi;
                            }
                        }
                    }
                }
                dense_at.push(None);
            }
        }
        (a, dense_at)
    }

    /// Sparse `N` with both triangles, column by column in parallel; each
    /// column is one serial sum in a fixed order, so the result does not
    /// depend on the thread count.
    fn sparse_normal(&self, problem: &Problem) -> SymmetricMatrix {
        let nf = self.free.len();
        let chunk = 256;
        let parts: Vec<(Vec<usize>, Vec<usize>, Vec<f64>)> = (0..nf.div_ceil(chunk))
            .into_par_iter()
            .map(|b| {
                let mut work = vec![0.0; nf];
                let mut mark = vec![false; nf];
                let mut list: Vec<usize> = Vec::new();
                let mut lens = Vec::new();
                let mut cols = Vec::new();
                let mut vals = Vec::new();
                for j in b * chunk..((b + 1) * chunk).min(nf) {
                    for ((e, cs), w) in problem
                        .energies
                        .iter()
                        .zip(&self.columns)
                        .zip(&self.weights)
                    {
                        for p in cs.ptr[j]..cs.ptr[j + 1] {
                            let k = cs.row[p] as usize;
                            let wv = w[k] * cs.val[p];
                            if wv == 0.0 {
                                continue;
                            }
                            let (rc, rv) = e.rows.row(k);
                            for (&c, &v) in rc.iter().zip(rv) {
                                let f = self.slot[c as usize];
                                if f != u32::MAX {
                                    let f = f as usize;
                                    if !mark[f] {
                                        mark[f] = true;
                                        list.push(f);
                                    }
                                    work[f] += wv * v;
                                }
                            }
                        }
                    }
                    // Keep the diagonal even if it summed to zero (pattern stability).
                    if !mark[j] {
                        mark[j] = true;
                        list.push(j);
                    }
                    list.sort_unstable();
                    lens.push(list.len());
                    for &f in &list {
                        cols.push(f);
                        vals.push(work[f]);
                        work[f] = 0.0;
                        mark[f] = false;
                    }
                    list.clear();
                }
                (lens, cols, vals)
            })
            .collect();
        let mut offsets = Vec::with_capacity(nf + 1);
        offsets.push(0);
        let mut cols = Vec::new();
        let mut vals = Vec::new();
        for (lens, c, v) in parts {
            for l in lens {
                offsets.push(offsets.last().unwrap() + l);
            }
            cols.extend(c);
            vals.extend(v);
        }
        SymmetricMatrix {
            n: nf,
            offsets,
            cols,
            vals,
        }
    }

    /// The normal right-hand side `Σ_e A_eᵀ Γ_e (B_e − A_{e,F} X_F)` over the
    /// free unknowns (`n_free × r` row-major), from `problem`'s current
    /// targets and fixed values.
    pub fn normal_rhs(&self, problem: &Problem) -> Result<Vec<f64>> {
        if problem.energies.len() != self.columns.len() || problem.n_rhs != self.n_rhs {
            return Err(Error::PatternChanged);
        }
        let targets: Vec<&[f64]> = problem.energies.iter().map(|e| &e.rhs[..]).collect();
        self.normal_rhs_with(&targets, &problem.fixed)
    }

    /// [`Factorization::normal_rhs`] from targets given per energy
    /// (`nrows_e × r` row-major each) and fixed values, without a
    /// [`Problem`]: what per-frame solves in parallel call.
    pub fn normal_rhs_with(
        &self,
        targets: &[&[f64]],
        fixed: &[(usize, Vec<f64>)],
    ) -> Result<Vec<f64>> {
        let r = self.n_rhs;
        if targets.len() != self.columns.len() {
            return Err(Error::Invalid(format!(
                "{} target arrays for {} energies",
                targets.len(),
                self.columns.len()
            )));
        }
        for (i, (t, s)) in targets.iter().zip(&self.shape).enumerate() {
            if t.len() != s.0 * r {
                return Err(Error::Invalid(format!(
                    "energy {i} has {} target values, expected {} rows × {r}",
                    t.len(),
                    s.0
                )));
            }
            if let Some(p) = t.iter().position(|v| !v.is_finite()) {
                return Err(Error::NonFinite(format!(
                    "energy {i} target {} is {}",
                    p / r,
                    t[p]
                )));
            }
        }
        if fixed.len() != self.n_unknowns - self.free.len() {
            return Err(Error::PatternChanged);
        }
        let mut fixed_value = vec![
            0.0;
            if self.columns.iter().any(|c| !c.fixed.is_empty()) {
                self.n_unknowns * r
            } else {
                0
            }
        ];
        for (u, v) in fixed {
            if self.slot.get(*u) != Some(&u32::MAX)
                || v.len() != r
                || v.iter().any(|x| !x.is_finite())
            {
                return Err(Error::PatternChanged);
            }
            if !fixed_value.is_empty() {
                fixed_value[u * r..(u + 1) * r].copy_from_slice(v);
            }
        }
        // Targets corrected for fixed unknowns, only where there are any.
        let corrected: Vec<Option<Vec<f64>>> = targets
            .iter()
            .zip(&self.columns)
            .map(|(t, cs)| {
                if cs.fixed.is_empty() {
                    return None;
                }
                let mut b = t.to_vec();
                for &(k, u, v) in &cs.fixed {
                    for c in 0..r {
                        b[k as usize * r + c] -= v * fixed_value[u as usize * r + c];
                    }
                }
                Some(b)
            })
            .collect();
        let nf = self.free.len();
        let mut out = vec![0.0; nf * r];
        let dense_at = |e: usize| self.dense_at.get(e).and_then(|d| d.as_ref());
        let fill = |j: usize, o: &mut [f64]| {
            for (e, ((t, cs), (w, cb))) in targets
                .iter()
                .zip(&self.columns)
                .zip(self.weights.iter().zip(&corrected))
                .enumerate()
            {
                if dense_at(e).is_some() {
                    continue;
                }
                let b = cb.as_deref().unwrap_or(t);
                for p in cs.ptr[j]..cs.ptr[j + 1] {
                    let k = cs.row[p] as usize;
                    let wv = w[k] * cs.val[p];
                    let bk = &b[k * r..(k + 1) * r];
                    for c in 0..r {
                        o[c] += wv * bk[c];
                    }
                }
            }
        };
        let work: usize = self
            .columns
            .iter()
            .enumerate()
            .filter(|(e, _)| dense_at(*e).is_none())
            .map(|(_, c)| c.row.len())
            .sum::<usize>()
            * r;
        if work > 200_000 {
            out.par_chunks_mut(r)
                .enumerate()
                .with_min_len(16)
                .for_each(|(j, o)| fill(j, o));
        } else {
            for (j, o) in out.chunks_mut(r).enumerate() {
                fill(j, o);
            }
        }
        // Densely assembled energies: out += (A_eᵀ Γ_e) B_e, one product.
        for (e, (t, cb)) in targets.iter().zip(&corrected).enumerate() {
            if let Some(d) = dense_at(e) {
                let b = cb.as_deref().unwrap_or(t);
                let m = d.st.ncols();
                let scaled: Vec<f64> = b
                    .chunks_exact(r)
                    .zip(&d.sw)
                    .flat_map(|(bk, &s)| bk.iter().map(move |v| s * v))
                    .collect();
                faer::linalg::matmul::matmul(
                    faer::MatMut::from_row_major_slice_mut(&mut out, nf, r),
                    Accum::Add,
                    d.st.as_ref(),
                    faer::MatRef::from_row_major_slice(&scaled, m, r),
                    1.0,
                    Par::Seq,
                );
            }
        }
        Ok(out)
    }

    /// Solves the normal equations in place for a right-hand side over the
    /// free unknowns (`n_free × r` row-major): the two triangular solves.
    pub fn solve_normal_in_place(&self, rhs: &mut [f64]) -> Result<()> {
        let nf = self.free.len();
        let r = rhs.len() / nf.max(1);
        if rhs.len() != nf * r {
            return Err(Error::Invalid(format!(
                "right-hand side has {} values, not a multiple of {nf}",
                rhs.len()
            )));
        }
        if nf == 0 {
            return Ok(());
        }
        match &self.factor {
            Factor::Dense(l) => {
                dense_solve_in_place(l, nf, r, rhs);
                check_finite(rhs)
            }
            Factor::Sparse { chol, normal } => {
                let b0 = rhs.to_vec();
                chol.solve_in_place(rhs, r)?;
                // A tiny positive pivot of a rank-deficient system survives
                // factorization; it shows as a solution that does not solve.
                let mut col = vec![0.0; nf];
                let mut ncol = vec![0.0; nf];
                for c in 0..r {
                    for i in 0..nf {
                        col[i] = rhs[i * r + c];
                    }
                    normal.mul(&col, &mut ncol);
                    let (mut num, mut den) = (0.0f64, 0.0f64);
                    for i in 0..nf {
                        num += (ncol[i] - b0[i * r + c]).powi(2);
                        den += b0[i * r + c].powi(2);
                    }
                    if num > 1e-12 * den.max(f64::MIN_POSITIVE) && num.sqrt() > 1e-10 {
                        return Err(Error::Singular { unknown: None });
                    }
                }
                Ok(())
            }
        }
    }

    /// Solves for `X` (`n_unknowns × r` row-major, fixed unknowns set to
    /// their values) with `problem`'s current targets and fixed values and
    /// the weights of the last (re)factorization.
    pub fn solve(&self, problem: &Problem) -> Result<Vec<f64>> {
        let y = self.normal_rhs(problem)?;
        self.finish_solve(y, &problem.fixed)
    }

    /// [`Factorization::solve`] from targets per energy and fixed values,
    /// without a [`Problem`] (see [`Factorization::normal_rhs_with`]).
    pub fn solve_with(&self, targets: &[&[f64]], fixed: &[(usize, Vec<f64>)]) -> Result<Vec<f64>> {
        let y = self.normal_rhs_with(targets, fixed)?;
        self.finish_solve(y, fixed)
    }

    fn finish_solve(&self, mut y: Vec<f64>, fixed: &[(usize, Vec<f64>)]) -> Result<Vec<f64>> {
        let r = self.n_rhs;
        self.solve_normal_in_place(&mut y)?;
        let mut x = vec![0.0; self.n_unknowns * r];
        for (i, &u) in self.free.iter().enumerate() {
            x[u * r..(u + 1) * r].copy_from_slice(&y[i * r..(i + 1) * r]);
        }
        for (u, v) in fixed {
            x[u * r..(u + 1) * r].copy_from_slice(v);
        }
        Ok(x)
    }
}

/// Whether the dense path assembles energy `e` by a rank-k update (at
/// least 64 rows, a quarter of the entries over `nf` unknowns filled).
fn dense_rows(e: &Energy, nf: usize) -> bool {
    e.rows.nrows() >= 64 && e.rows.nnz() * 4 >= e.rows.nrows() * nf
}

/// `x = (L Lᵀ)⁻¹ b` for `L` row-major `n × n` lower triangular and `b`
/// (`n × r` row-major, overwritten): forward substitution by rows (dot
/// products along a row of `L`), back substitution by columns of `Lᵀ`
/// (axpys along the same rows), each right-hand side contiguous.
fn dense_solve_in_place(l: &[f64], n: usize, r: usize, b: &mut [f64]) {
    // Right-hand sides as contiguous columns; each row of L is read once per
    // substitution for all of them (it stays in L1 while they use it).
    let mut y = vec![0.0; n * r];
    for i in 0..n {
        for c in 0..r {
            y[c * n + i] = b[i * r + c];
        }
    }
    for i in 0..n {
        let row = &l[i * n..i * n + i];
        let d = l[i * n + i];
        for c in 0..r {
            let yc = &mut y[c * n..(c + 1) * n];
            let s = dot(row, &yc[..i]);
            yc[i] = (yc[i] - s) / d;
        }
    }
    for i in (0..n).rev() {
        let row = &l[i * n..i * n + i];
        let d = l[i * n + i];
        for c in 0..r {
            let yc = &mut y[c * n..(c + 1) * n];
            let xi = yc[i] / d;
            yc[i] = xi;
            for (v, &lik) in yc[..i].iter_mut().zip(row) {
                *v -= lik * xi;
            }
        }
    }
    for i in 0..n {
        for c in 0..r {
            b[i * r + c] = y[c * n + i];
        }
    }
}

/// `Σ a_i b_i` with eight independent partial sums (vectorizes).
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    let mut s = acc.iter().sum::<f64>();
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
}

/// In-place dense Cholesky of the lower triangle of `a`; a pivot that is
/// non-positive is [`Error::NotPositiveDefinite`], one that is positive but
/// negligible against its diagonal (rank deficiency hidden by rounding) is
/// [`Error::Singular`]. Indices are positions in `a`.
fn dense_cholesky(a: &mut Mat<f64>, diag: &[f64]) -> Result<()> {
    use faer::dyn_stack::{MemBuffer, MemStack};
    use faer::linalg::cholesky::llt::factor::{
        LltError, cholesky_in_place, cholesky_in_place_scratch,
    };
    let n = a.nrows();
    let par = if n >= 512 { Par::rayon(0) } else { Par::Seq };
    let mut mem = MemBuffer::try_new(cholesky_in_place_scratch::<f64>(n, par, Default::default()))
        .map_err(|_| Error::OutOfMemory)?;
    cholesky_in_place(
        a.as_mut(),
        Default::default(),
        par,
        MemStack::new(&mut mem),
        Default::default(),
    )
    .map_err(|e| match e {
        LltError::NonPositivePivot { index } => {
            if diag[index] > 0.0 {
                Error::Singular {
                    unknown: Some(index),
                }
            } else {
                Error::NotPositiveDefinite { unknown: index }
            }
        }
    })?;
    let tol = 64.0 * n as f64 * f64::EPSILON;
    for i in 0..n {
        let p = a[(i, i)];
        if p * p <= tol * diag[i] {
            return Err(Error::Singular { unknown: Some(i) });
        }
    }
    Ok(())
}
