//! Stacked weighted linear least squares, `min Σ_e w_e Σ_k γ_{e,k} ‖A_{e,k} X − B_{e,k}‖²`
//! (Savoye 2014, §2.3.4 eq. 2.6 for CageIK, §3.3.3 for animation conversion,
//! §4.3.4 for ICP-like registration), solved through the normal equations
//! `(Σ_e w_e A_eᵀ Γ_e A_e) X = Σ_e w_e A_eᵀ Γ_e B_e` by Cholesky.

use crate::dense;
use crate::grouped::{GroupedRows, group_rows};
use crate::rows::{DenseRows, Rows, all_finite};
use crate::symmetric::{SparseCholesky, SymmetricMatrix, check_finite};
use crate::{Error, Result};
use faer::linalg::matmul::matmul;
use faer::linalg::triangular_solve::{
    solve_lower_triangular_in_place, solve_upper_triangular_in_place,
};
use faer::reborrow::ReborrowMut;
use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;

/// One weighted linear energy `w Σ_k γ_k ‖a_k · X − b_k‖²`: rows `a_k`
/// over the unknowns (sparse or dense), their targets `b_k` (one per
/// right-hand side), per-row weights `γ_k` and one energy weight `w` (the
/// book's α, β).
#[derive(Debug, Clone, PartialEq)]
pub struct Energy {
    /// The rows `A_e`.
    pub rows: Rows,
    /// Targets `B_e`, `nrows × r` row-major.
    pub rhs: Vec<f64>,
    /// Per-row weights `γ_k ≥ 0`; empty means all ones.
    pub row_weights: Vec<f64>,
    /// Energy weight `w ≥ 0`.
    pub weight: f64,
}

impl Energy {
    /// An energy of weight 1 with unit row weights.
    pub fn new(rows: impl Into<Rows>, rhs: Vec<f64>) -> Self {
        Energy {
            rows: rows.into(),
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
        self.validate_except(&|_| false)
    }

    /// [`Problem::validate`] with the sparse rows of the energies where
    /// `fused` is true checked only for their structure (their columns and
    /// values are checked by the pass that reads them, which on a failure
    /// calls [`Problem::validate`] for the error); an error here is the one
    /// [`Problem::validate`] gives.
    fn validate_except(&self, fused: &dyn Fn(usize) -> bool) -> Result<()> {
        self.check(fused)
            .or_else(|e| self.check(&|_| false).and(Err(e)))
    }

    fn check(&self, fused: &dyn Fn(usize) -> bool) -> Result<()> {
        let r = self.n_rhs;
        if r == 0 {
            return Err(Error::Invalid(
                "a problem needs at least one right-hand side".into(),
            ));
        }
        for (i, e) in self.energies.iter().enumerate() {
            match &e.rows {
                Rows::Sparse(s) if fused(i) => s.validate_structure(),
                rows => rows.validate(),
            }
            .map_err(|err| Error::Invalid(format!("energy {i}: {err}")))?;
            let m = e.rows.nrows();
            if e.rows.ncols() != self.n_unknowns {
                return Err(Error::Invalid(format!(
                    "energy {i} has {} columns but the problem has {} unknowns",
                    e.rows.ncols(),
                    self.n_unknowns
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
            if let Some(p) = (!all_finite(&e.rhs))
                .then(|| e.rhs.iter().position(|v| !v.is_finite()))
                .flatten()
            {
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
    /// Dense Cholesky (faer `cholesky_in_place`); dense rows assembled by a
    /// blocked symmetric rank-k update, sparse rows by scattered outer
    /// products.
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

/// What a factorization keeps of an energy's rows to form its part of a
/// right-hand side, `A_{e,F}ᵀ Γ_e B_e`, and the entries on fixed unknowns
/// (moved to the right-hand side).
///
/// The sparse path reads the rows restricted to the free unknowns by
/// column (CSC: `ptr`, `row`, `val`), which it also assembles the normal
/// matrix from; the dense path keeps sparse rows as given (`rows`, read row
/// by row, no transposition) and dense blocks in their [`Block`].
#[derive(Debug, Clone)]
struct Columns {
    /// Column starts over free unknowns (sparse path; else all 0).
    ptr: Vec<usize>,
    /// Row of each entry.
    row: Vec<u32>,
    /// `value` of each entry.
    val: Vec<f64>,
    /// `(row, unknown, value)` of entries on fixed unknowns.
    fixed: Vec<(u32, u32, f64)>,
    /// Dense path, sparse rows not assembled as a dense block: the rows
    /// grouped by column set, weighted.
    grouped: Option<GroupedRows>,
}

enum Factor {
    /// Cholesky factor `L`, column-major `n_free × n_free`, lower triangle.
    Dense { l: Vec<f64> },
    Sparse {
        chol: SparseCholesky,
        normal: SymmetricMatrix,
    },
}

/// An energy the dense path assembles by a rank-k update from dense rows
/// (given dense, or sparse rows that are mostly filled), kept (shared, not
/// copied) so that its part of a new right-hand side, `A_eᵀ Γ_e B_e`, is one
/// matrix product.
#[derive(Debug, Clone)]
struct Block {
    rows: DenseRows,
    /// The row weight `w γ_k` when it is the same for every row.
    uniform: Option<f64>,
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
    /// Dense path: per energy, its dense rows when assembled by a rank-k
    /// update.
    blocks: Vec<Option<Block>>,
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
        // (With valid fixed unknowns this is the number of free ones; with
        // invalid ones the validation fails whatever it is.)
        let nf = problem.n_unknowns.saturating_sub(problem.fixed.len());
        let dense = match method {
            Method::Auto => nf <= DENSE_LIMIT,
            Method::Dense => true,
            Method::Sparse => false,
        };
        problem.validate_except(&|i| grouped_on_dense_path(problem, i, dense, nf))?;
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
        let mut this = Factorization {
            n_unknowns: n,
            n_rhs: problem.n_rhs,
            free,
            slot,
            columns: Vec::new(),
            weights: Vec::new(),
            shape: Vec::new(),
            factor: Factor::Dense { l: Vec::new() },
            blocks: Vec::new(),
        };
        this.build(problem, dense, true)?;
        Ok(this)
    }

    /// Refactorizes after the weights (energy or per-row) or the matrix
    /// values changed; the rows' sparsity pattern and the fixed set must be
    /// the same as at [`Factorization::new`] (else [`Error::PatternChanged`]).
    /// The sparse path reuses its symbolic analysis.
    pub fn refactorize(&mut self, problem: &Problem) -> Result<()> {
        let (dense, nf) = (self.is_dense(), self.free.len());
        problem.validate_except(&|i| grouped_on_dense_path(problem, i, dense, nf))?;
        let same = problem.n_unknowns == self.n_unknowns
            && problem.n_rhs == self.n_rhs
            && problem.energies.len() == self.shape.len()
            && problem
                .energies
                .iter()
                .zip(&self.shape)
                .all(|(e, s)| (e.rows.nrows(), e.rows.nnz()) == *s)
            && problem.fixed.len() == self.n_unknowns - self.free.len()
            && problem
                .fixed
                .iter()
                .all(|(u, _)| self.slot.get(*u) == Some(&u32::MAX));
        if !same {
            // (The entries the grouping would check come first.)
            return problem.validate().and(Err(Error::PatternChanged));
        }
        self.build(problem, dense, false)
    }

    /// Whether the dense path was chosen.
    pub fn is_dense(&self) -> bool {
        matches!(self.factor, Factor::Dense { .. })
    }

    /// Number of free (not fixed) unknowns.
    pub fn n_free(&self) -> usize {
        self.free.len()
    }

    fn build(&mut self, problem: &Problem, dense: bool, fresh: bool) -> Result<()> {
        let nf = self.free.len();
        // (`Energy::row_weight` of every row, without a branch per row.)
        self.weights = problem
            .energies
            .iter()
            .map(|e| match e.row_weights.is_empty() {
                true => vec![e.weight; e.rows.nrows()],
                false => e.row_weights.iter().map(|&g| e.weight * g).collect(),
            })
            .collect();
        self.shape = problem
            .energies
            .iter()
            .map(|e| (e.rows.nrows(), e.rows.nnz()))
            .collect();
        self.blocks = problem
            .energies
            .iter()
            .zip(&self.weights)
            .map(|(e, w)| if dense { block_of(e, w, nf) } else { None })
            .collect();
        if dense && nf > 0 {
            let Some((g, grouped)) = self.dense_normal(problem) else {
                // A sparse energy's entries failed the fused check.
                return Err(problem.validate().err().unwrap_or_else(|| {
                    Error::NonFinite("a sparse row has a non-finite value".into())
                }));
            };
            self.columns = problem
                .energies
                .iter()
                .zip(grouped)
                .map(|(e, gr)| Columns {
                    grouped: gr,
                    ..self.columns_of(&e.rows, false)
                })
                .collect();
            return self.factor_dense(g);
        }
        let columns = || -> Vec<Columns> {
            problem
                .energies
                .iter()
                .map(|e| self.columns_of(&e.rows, !dense))
                .collect()
        };
        self.columns = columns();
        if nf == 0 {
            self.factor = Factor::Dense { l: Vec::new() };
            return Ok(());
        }
        self.check_touched(problem)?;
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
        result.map_err(|e| self.name_pivot(e))
    }

    /// Checks and factorizes the dense normal matrix `g` (lower triangle).
    fn factor_dense(&mut self, mut g: Vec<f64>) -> Result<()> {
        let nf = self.free.len();
        let diag: Vec<f64> = (0..nf).map(|i| g[i * nf + i]).collect();
        // N_ii = Σ w γ_k a_ki² is zero exactly when no weighted
        // nonzero touches unknown i.
        let untouched: Vec<usize> = (0..nf)
            .filter(|&i| !(diag[i] > 0.0))
            .map(|i| self.free[i])
            .collect();
        if !untouched.is_empty() {
            return Err(Error::Unconstrained {
                unknowns: untouched,
            });
        }
        dense_cholesky(&mut g, nf, &diag).map_err(|e| self.name_pivot(e))?;
        self.factor = Factor::Dense { l: g };
        Ok(())
    }

    /// [`Error::Unconstrained`] naming the free unknowns no weighted
    /// nonzero touches.
    fn check_touched(&self, problem: &Problem) -> Result<()> {
        let nf = self.free.len();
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
        if untouched.is_empty() {
            Ok(())
        } else {
            Err(Error::Unconstrained {
                unknowns: untouched,
            })
        }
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
    /// ones; with `transpose` false only the latter (the dense path never
    /// reads an energy by column).
    fn columns_of(&self, rows: &Rows, transpose: bool) -> Columns {
        let nf = self.free.len();
        if !transpose && nf == self.n_unknowns {
            return Columns {
                ptr: vec![0; nf + 1],
                row: Vec::new(),
                val: Vec::new(),
                fixed: Vec::new(),
                grouped: None,
            };
        }
        let mut count = vec![0usize; nf + 1];
        let mut fixed = Vec::new();
        for k in 0..rows.nrows() {
            let (cs, vs) = rows.row(k);
            for (&c, &v) in cs.iter().zip(vs) {
                let s = self.slot[c as usize];
                if s == u32::MAX {
                    if v != 0.0 {
                        fixed.push((k as u32, c, v));
                    }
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
                grouped: None,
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
            grouped: None,
        }
    }

    /// Dense `N` over the free unknowns, column-major, lower triangle
    /// filled: dense blocks by [`add_gram`] (`N += A_{e,F}ᵀ Γ_e A_{e,F}`, a
    /// symmetric rank-k update), sparse rows by [`group_rows`], which also
    /// returns them grouped for right-hand sides (`None` when their
    /// entries fail its check: see [`grouped_on_dense_path`]).
    fn dense_normal(&self, problem: &Problem) -> Option<(Vec<f64>, Vec<Option<GroupedRows>>)> {
        let nf = self.free.len();
        let mut g = vec![0.0; nf * nf];
        let free = (nf < self.n_unknowns).then_some(&self.free[..]);
        let mut grouped = Vec::with_capacity(problem.energies.len());
        for ((e, w), b) in problem.energies.iter().zip(&self.weights).zip(&self.blocks) {
            grouped.push(None);
            match (b, &e.rows) {
                (Some(b), _) => add_gram(&mut g, nf, &b.rows, w, b.uniform, free),
                (None, Rows::Sparse(rows)) => {
                    *grouped.last_mut().unwrap() =
                        Some(group_rows(&mut g, nf, rows, w, &self.slot)?)
                }
                // (`block_of` makes a block of all dense rows.)
                (None, Rows::Dense(d)) => add_gram(&mut g, nf, d, w, None, free),
            }
        }
        Some((g, grouped))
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
    /// [`Problem`]: what per-frame solves in parallel call. The number of
    /// right-hand sides `r` may differ from the problem's (e.g. `3B` for a
    /// batch of `B` frames); it is read from the targets, and every energy
    /// and fixed value must agree on it.
    pub fn normal_rhs_with(
        &self,
        targets: &[&[f64]],
        fixed: &[(usize, Vec<f64>)],
    ) -> Result<Vec<f64>> {
        let r = self.rhs_width(targets)?;
        let mut out = vec![0.0; self.free.len() * r];
        self.normal_rhs_into(targets, fixed, r, &mut out)?;
        Ok(out)
    }

    /// The number of right-hand sides of `targets`, checked against every
    /// energy's row count, and the targets checked finite.
    fn rhs_width(&self, targets: &[&[f64]]) -> Result<usize> {
        if targets.len() != self.columns.len() {
            return Err(Error::Invalid(format!(
                "{} target arrays for {} energies",
                targets.len(),
                self.columns.len()
            )));
        }
        let r = targets
            .iter()
            .zip(&self.shape)
            .find(|(_, s)| s.0 > 0)
            .map_or(self.n_rhs, |(t, s)| (t.len() / s.0).max(1));
        for (i, (t, s)) in targets.iter().zip(&self.shape).enumerate() {
            if t.len() != s.0 * r {
                return Err(Error::Invalid(format!(
                    "energy {i} has {} target values, expected {} rows × {r}",
                    t.len(),
                    s.0
                )));
            }
            if let Some(p) = (!all_finite(t))
                .then(|| t.iter().position(|v| !v.is_finite()))
                .flatten()
            {
                return Err(Error::NonFinite(format!(
                    "energy {i} target {} is {}",
                    p / r,
                    t[p]
                )));
            }
        }
        Ok(r)
    }

    /// Writes the normal right-hand side for `r` right-hand sides into
    /// `out` (`n_free × r` row-major); targets checked by [`Self::rhs_width`].
    fn normal_rhs_into(
        &self,
        targets: &[&[f64]],
        fixed: &[(usize, Vec<f64>)],
        r: usize,
        out: &mut [f64],
    ) -> Result<()> {
        if fixed.len() != self.n_unknowns - self.free.len() {
            return Err(Error::PatternChanged);
        }
        let any_fixed_entries = self.columns.iter().any(|c| !c.fixed.is_empty());
        let mut fixed_value = vec![
            0.0;
            if any_fixed_entries {
                self.n_unknowns * r
            } else {
                0
            }
        ];
        for (u, v) in fixed {
            if self.slot.get(*u) != Some(&u32::MAX) || v.len() != r {
                return Err(Error::PatternChanged);
            }
            if let Some(p) = v.iter().position(|x| !x.is_finite()) {
                return Err(Error::NonFinite(format!(
                    "fixed unknown {u} value {p} is {}",
                    v[p]
                )));
            }
            if any_fixed_entries {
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
        out.fill(0.0);
        // Sparse energies of the dense path, by groups of rows.
        for ((t, cs), cb) in targets.iter().zip(&self.columns).zip(&corrected) {
            if let Some(gr) = &cs.grouped {
                gr.add_rhs(cb.as_deref().unwrap_or(t), r, out);
            }
        }
        let fill = |j: usize, o: &mut [f64]| {
            for ((t, cs), ((w, cb), blk)) in targets
                .iter()
                .zip(&self.columns)
                .zip(self.weights.iter().zip(&corrected).zip(&self.blocks))
            {
                if blk.is_some() || cs.grouped.is_some() {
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
        let work: usize = self.columns.iter().map(|c| c.row.len()).sum::<usize>() * r;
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
        // Dense blocks: out += A_{e,F}ᵀ (Γ_e B_e), one product each.
        for ((t, cb), (blk, w)) in targets
            .iter()
            .zip(&corrected)
            .zip(self.blocks.iter().zip(&self.weights))
        {
            let Some(blk) = blk else { continue };
            let b = cb.as_deref().unwrap_or(t);
            let (m, n) = (blk.rows.nrows(), blk.rows.ncols());
            let scaled: Vec<f64>;
            let (b, alpha) = match blk.uniform {
                Some(u) => (b, u),
                None => {
                    scaled = b
                        .chunks_exact(r)
                        .zip(w)
                        .flat_map(|(bk, &g)| bk.iter().map(move |v| g * v))
                        .collect();
                    (&scaled[..], 1.0)
                }
            };
            let at = MatRef::from_column_major_slice(blk.rows.values(), n, m);
            let bm = MatRef::from_row_major_slice(b, m, r);
            if nf == n {
                matmul(
                    MatMut::from_row_major_slice_mut(out, nf, r),
                    Accum::Add,
                    at,
                    bm,
                    alpha,
                    Par::Seq,
                );
            } else {
                let mut all = vec![0.0; n * r];
                matmul(
                    MatMut::from_row_major_slice_mut(&mut all, n, r),
                    Accum::Replace,
                    at,
                    bm,
                    alpha,
                    Par::Seq,
                );
                for (o, &u) in out.chunks_exact_mut(r).zip(&self.free) {
                    for (x, y) in o.iter_mut().zip(&all[u * r..(u + 1) * r]) {
                        *x += y;
                    }
                }
            }
        }
        Ok(())
    }

    /// The number of right-hand sides in `len` values over the free
    /// unknowns, or an error when `len` is not a multiple of their count.
    fn rhs_count(&self, len: usize) -> Result<usize> {
        let nf = self.free.len();
        let r = len / nf.max(1);
        if len != nf * r {
            return Err(Error::Invalid(format!(
                "right-hand side has {len} values, not a multiple of {nf}"
            )));
        }
        Ok(r)
    }

    /// Solves the normal equations in place for a right-hand side over the
    /// free unknowns (`n_free × r` row-major, any `r`): the two triangular
    /// solves.
    pub fn solve_normal_in_place(&self, rhs: &mut [f64]) -> Result<()> {
        let nf = self.free.len();
        let r = self.rhs_count(rhs.len())?;
        if nf == 0 {
            return Ok(());
        }
        match &self.factor {
            Factor::Dense { l } => {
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

    /// [`Factorization::solve_normal_in_place`] for right-hand sides given
    /// as contiguous columns (`r` columns of `n_free`, the transpose of
    /// its layout): on the dense path with up to 8 columns the triangular
    /// solves run on them in place, with no transposition or scratch
    /// beyond the reciprocal pivots (the interactive CageIK re-solve,
    /// §2.3.5, forms its right-hand side this way).
    pub fn solve_normal_columns_in_place(&self, columns: &mut [f64]) -> Result<()> {
        let nf = self.free.len();
        let r = self.rhs_count(columns.len())?;
        if nf == 0 {
            return Ok(());
        }
        match &self.factor {
            Factor::Dense { l } if r <= 8 => {
                dense::llt_solve_columns(l, nf, columns);
                check_finite(columns)
            }
            _ => {
                let mut rows = vec![0.0; nf * r];
                crate::symmetric::transpose(columns, r, nf, &mut rows);
                self.solve_normal_in_place(&mut rows)?;
                crate::symmetric::transpose(&rows, nf, r, columns);
                Ok(())
            }
        }
    }

    /// Solves for `X` (`n_unknowns × r` row-major, fixed unknowns set to
    /// their values) with `problem`'s current targets and fixed values and
    /// the weights of the last (re)factorization.
    pub fn solve(&self, problem: &Problem) -> Result<Vec<f64>> {
        if problem.energies.len() != self.columns.len() || problem.n_rhs != self.n_rhs {
            return Err(Error::PatternChanged);
        }
        let targets: Vec<&[f64]> = problem.energies.iter().map(|e| &e.rhs[..]).collect();
        self.solve_with(&targets, &problem.fixed)
    }

    /// [`Factorization::solve`] from targets per energy and fixed values,
    /// without a [`Problem`] (see [`Factorization::normal_rhs_with`] for
    /// the number of right-hand sides).
    pub fn solve_with(&self, targets: &[&[f64]], fixed: &[(usize, Vec<f64>)]) -> Result<Vec<f64>> {
        let r = self.rhs_width(targets)?;
        let mut x = vec![0.0; self.n_unknowns * r];
        self.solve_checked_into(targets, fixed, r, &mut x)?;
        Ok(x)
    }

    /// [`Factorization::solve_with`] into `out` (`n_unknowns × r`
    /// row-major). Without fixed unknowns the right-hand side is formed and
    /// solved in `out` itself: an interactive re-solve (CageIK, §2.3.5)
    /// allocates only the triangular solves' small scratch.
    pub fn solve_into(
        &self,
        targets: &[&[f64]],
        fixed: &[(usize, Vec<f64>)],
        out: &mut [f64],
    ) -> Result<()> {
        let r = self.rhs_width(targets)?;
        if out.len() != self.n_unknowns * r {
            return Err(Error::Invalid(format!(
                "output has {} values, expected {} unknowns × {r}",
                out.len(),
                self.n_unknowns
            )));
        }
        self.solve_checked_into(targets, fixed, r, out)
    }

    fn solve_checked_into(
        &self,
        targets: &[&[f64]],
        fixed: &[(usize, Vec<f64>)],
        r: usize,
        out: &mut [f64],
    ) -> Result<()> {
        let nf = self.free.len();
        if nf == self.n_unknowns {
            self.normal_rhs_into(targets, fixed, r, out)?;
            return self.solve_normal_in_place(out);
        }
        let mut y = vec![0.0; nf * r];
        self.normal_rhs_into(targets, fixed, r, &mut y)?;
        self.solve_normal_in_place(&mut y)?;
        for (i, &u) in self.free.iter().enumerate() {
            out[u * r..(u + 1) * r].copy_from_slice(&y[i * r..(i + 1) * r]);
        }
        for (u, v) in fixed {
            out[u * r..(u + 1) * r].copy_from_slice(v);
        }
        Ok(())
    }
}

/// The dense block of energy `e` on the dense path: dense rows as they are,
/// sparse rows when they have at least 64 rows with a quarter of the
/// entries over `nf` unknowns filled (densified once; below that, scattered
/// outer products cost less than the rank-k update over zeros).
fn block_of(e: &Energy, w: &[f64], nf: usize) -> Option<Block> {
    let rows = match &e.rows {
        Rows::Dense(d) => d.clone(),
        Rows::Sparse(s) if densified(s, nf) => DenseRows::from_sparse(s),
        Rows::Sparse(_) => return None,
    };
    let uniform = match w.first() {
        Some(&w0) if w.iter().all(|&x| x == w0) => Some(w0),
        Some(_) => None,
        None => Some(0.0),
    };
    Some(Block { rows, uniform })
}

/// Whether the dense path over `nf` free unknowns makes a dense block of
/// sparse rows (see [`block_of`]).
fn densified(s: &crate::SparseRows, nf: usize) -> bool {
    s.nrows() >= 64 && s.nnz() * 4 >= s.nrows() * nf
}

/// Whether energy `i` of `problem` is sparse rows that the dense path
/// (`dense`, over `nf > 0` free unknowns) groups by [`group_rows`], which
/// checks their columns and values as it reads them: the validation leaves
/// those two checks to it (one pass over the entries instead of three).
fn grouped_on_dense_path(problem: &Problem, i: usize, dense: bool, nf: usize) -> bool {
    match &problem.energies[i].rows {
        Rows::Sparse(s) => dense && nf > 0 && !densified(s, nf),
        Rows::Dense(_) => false,
    }
}

/// `N += A_Fᵀ Γ A_F` (lower triangle of the column-major `nf × nf` `g`) for
/// dense rows `a` (`m × n`) with row weights `w` (`uniform` when all equal),
/// `free` the kept columns (`None`: all), by [`dense::syrk_lower`]. With
/// every column kept the rows are read where they are stored; with fixed
/// unknowns, from a copy restricted to the free columns.
fn add_gram(
    g: &mut [f64],
    nf: usize,
    a: &DenseRows,
    w: &[f64],
    uniform: Option<f64>,
    free: Option<&[usize]>,
) {
    let (m, n) = (a.nrows(), a.ncols());
    let w = if uniform.is_some() { None } else { Some(w) };
    let u = uniform.unwrap_or(0.0);
    match free {
        None => dense::syrk_lower(
            g,
            nf,
            MatRef::from_column_major_slice(a.values(), n, m),
            w,
            u,
        ),
        Some(free) => {
            let sub: Vec<f64> = (0..m)
                .flat_map(|k| {
                    let r = a.row(k).1;
                    free.iter().map(move |&j| r[j])
                })
                .collect();
            dense::syrk_lower(g, nf, MatRef::from_column_major_slice(&sub, nf, m), w, u);
        }
    }
}

/// `x = (L Lᵀ)⁻¹ b` for the factor `l` (see [`Factor::Dense`])
/// and `b` (`n × r` row-major, overwritten). Few right-hand sides: each as
/// a contiguous column through [`dense::llt_solve_columns`]. Many (a batch
/// of frames): faer's blocked triangular solves.
fn dense_solve_in_place(l: &[f64], n: usize, r: usize, b: &mut [f64]) {
    let mut y = vec![0.0; n * r];
    crate::symmetric::transpose(b, n, r, &mut y);
    if r > 8 {
        let lm = MatRef::from_column_major_slice(l, n, n);
        let mut ym = MatMut::from_column_major_slice_mut(&mut y, n, r);
        solve_lower_triangular_in_place(lm, ym.rb_mut(), Par::Seq);
        solve_upper_triangular_in_place(lm.transpose(), ym, Par::Seq);
    } else {
        dense::llt_solve_columns(l, n, &mut y);
    }
    crate::symmetric::transpose(&y, r, n, b);
}

/// Free unknowns up to which the dense Cholesky is [`dense::cholesky_lower`]
/// (no scratch, register tiles); above, faer's blocked recursion, in
/// parallel from 512.
const SMALL_CHOLESKY: usize = 320;

/// In-place dense Cholesky of the lower triangle of the column-major
/// `n × n` `g`; a pivot that is non-positive is
/// [`Error::NotPositiveDefinite`], one that is positive but negligible
/// against its diagonal (rank deficiency hidden by rounding) is
/// [`Error::Singular`]. Indices are positions in `g`.
fn dense_cholesky(g: &mut [f64], n: usize, diag: &[f64]) -> Result<()> {
    use faer::dyn_stack::{MemBuffer, MemStack};
    use faer::linalg::cholesky::llt::factor::{
        LltError, cholesky_in_place, cholesky_in_place_scratch,
    };
    let failed = |index: usize| {
        if diag[index] > 0.0 {
            Error::Singular {
                unknown: Some(index),
            }
        } else {
            Error::NotPositiveDefinite { unknown: index }
        }
    };
    if n <= SMALL_CHOLESKY {
        dense::cholesky_lower(g, n).map_err(failed)?;
    } else {
        let par = if n >= 512 { Par::rayon(0) } else { Par::Seq };
        let mut mem =
            MemBuffer::try_new(cholesky_in_place_scratch::<f64>(n, par, Default::default()))
                .map_err(|_| Error::OutOfMemory)?;
        cholesky_in_place(
            MatMut::from_column_major_slice_mut(g, n, n),
            Default::default(),
            par,
            MemStack::new(&mut mem),
            Default::default(),
        )
        .map_err(|e| match e {
            LltError::NonPositivePivot { index } => failed(index),
        })?;
    }
    let tol = 64.0 * n as f64 * f64::EPSILON;
    for i in 0..n {
        let p = g[i * n + i];
        if p * p <= tol * diag[i] {
            return Err(Error::Singular { unknown: Some(i) });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::SparseRows;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Rows drawn from a few column sets (so they group), some of 16 or 8
    /// entries (the unrolled kernels), some of other lengths, some unsorted
    /// with duplicates, some of weight 0.
    fn random_rows(rng: &mut ChaCha8Rng, n: usize, m: usize) -> (SparseRows, Vec<f64>) {
        random_rows_with(rng, n, m, true)
    }

    /// [`random_rows`]; without `unsorted`, every row strictly increasing
    /// (the grouping's direct path).
    fn random_rows_with(
        rng: &mut ChaCha8Rng,
        n: usize,
        m: usize,
        unsorted: bool,
    ) -> (SparseRows, Vec<f64>) {
        let sets: Vec<Vec<usize>> = (0..24)
            .map(|s| {
                let len = [16, 8, 5, 16, 1, 12][s % 6];
                let mut cols: Vec<usize> = (0..n).collect();
                for i in 0..len {
                    let j = rng.random_range(i..n);
                    cols.swap(i, j);
                }
                cols.truncate(len);
                if s % 4 != 3 || !unsorted {
                    cols.sort_unstable();
                } else {
                    cols.push(cols[0]);
                }
                cols
            })
            .collect();
        let rows: Vec<Vec<(usize, f64)>> = (0..m)
            .map(|k| {
                let set = if k % 7 == 0 {
                    &sets[rng.random_range(0..sets.len())]
                } else {
                    &sets[(k / 5) % sets.len()]
                };
                set.iter()
                    .map(|&c| (c, rng.random_range(-1.0..1.0)))
                    .collect()
            })
            .collect();
        let w = (0..m)
            .map(|k| {
                if k % 11 == 0 {
                    0.0
                } else {
                    rng.random_range(0.1..2.0)
                }
            })
            .collect();
        (SparseRows::from_rows(n, &rows).unwrap(), w)
    }

    /// The factor and a solve are the same to the bit on one thread and on
    /// three, with and without fixed unknowns (the grouped assembly is
    /// serial; the dense normal-matrix update and the Cholesky must keep
    /// their fixed split when they run in parallel).
    #[test]
    fn grouped_assembly_is_the_same_on_any_thread_count() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for (n, m, fixed) in [(141, 4000, 0), (90, 5000, 7)] {
            let (rows, w) = random_rows(&mut rng, n, m);
            let mut problem = Problem::new(n, 3)
                .with_energy(Energy::new(rows, vec![0.0; m * 3]).with_row_weights(w));
            problem
                .energies
                .push(Energy::new(SparseRows::identity(n), vec![0.0; n * 3]).with_weight(1e-3));
            for u in 0..fixed {
                problem.fixed.push((u * 3 + 1, vec![0.5; 3]));
            }
            for (i, v) in problem.energies[0].rhs.iter_mut().enumerate() {
                *v = (i as f64 * 0.37).sin();
            }
            let run = |threads: usize| {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap();
                pool.install(|| {
                    let f = Factorization::new(&problem, Method::Dense).unwrap();
                    (
                        f.dense_normal(&problem).unwrap().0,
                        f.solve(&problem).unwrap(),
                    )
                })
            };
            let (g1, x1) = run(1);
            let (g3, x3) = run(3);
            let nf = n - fixed;
            for j in 0..nf {
                for i in j..nf {
                    assert_eq!(g1[j * nf + i].to_bits(), g3[j * nf + i].to_bits());
                }
            }
            assert!(x1.iter().zip(&x3).all(|(a, b)| a.to_bits() == b.to_bits()));
        }
    }

    /// The dense path's normal matrix of `problem` equals the sparse path's
    /// entry by entry (to 1e-12 of the largest entry), and both
    /// factorizations solve `targets` (the same rows and weights) alike
    /// (to 1e-8 of the largest unknown).
    fn assert_grouped_matches_sparse(problem: &Problem, targets: &Problem, tag: &str) {
        let dense = Factorization::new(problem, Method::Dense).unwrap();
        let sparse = Factorization::new(problem, Method::Sparse).unwrap();
        let g = dense.dense_normal(problem).unwrap().0;
        let s = sparse.sparse_normal(problem);
        let nf = dense.n_free();
        let scale = g.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        let mut worst = 0.0f64;
        for j in 0..nf {
            for i in j..nf {
                let want = s.get(i, j).unwrap_or(0.0);
                worst = worst.max((g[j * nf + i] - want).abs());
            }
        }
        assert!(worst <= 1e-12 * scale, "{tag}: {worst:e} of {scale:e}");
        let (xd, xs) = (
            dense.solve(targets).unwrap(),
            sparse.solve(targets).unwrap(),
        );
        let norm = xs.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        let diff = xd
            .iter()
            .zip(&xs)
            .fold(0.0f64, |a, (p, q)| a.max((p - q).abs()));
        assert!(diff <= 1e-8 * norm, "{tag}: solutions differ by {diff:e}");
    }

    /// The dense path's grouped assembly of sparse rows equals the sparse
    /// path's column-by-column assembly (entry by entry, to 1e-12 of the
    /// largest entry) for one part and for several parts, with and without
    /// fixed unknowns.
    #[test]
    fn grouped_sparse_gram_matches_the_sparse_assembly() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for (n, m, fixed, unsorted) in [
            (141, 4000, 0, true),
            (141, 4000, 0, false),
            (60, 700, 0, true),
            (60, 700, 0, false),
            (90, 5000, 7, true),
            (90, 5000, 7, false),
            (30, 200, 3, true),
        ] {
            let (rows, w) = random_rows_with(&mut rng, n, m, unsorted);
            let mut problem = Problem::new(n, 3)
                .with_energy(Energy::new(rows, vec![0.0; m * 3]).with_row_weights(w));
            // A regularization so that every unknown is touched.
            problem
                .energies
                .push(Energy::new(SparseRows::identity(n), vec![0.0; n * 3]).with_weight(1e-3));
            for u in 0..fixed {
                problem.fixed.push((u * 3 + 1, vec![0.5; 3]));
            }
            // Both paths solve alike for other targets too.
            let mut moved = problem.clone();
            for (i, v) in moved.energies[0].rhs.iter_mut().enumerate() {
                *v = (i as f64 * 0.37).sin();
            }
            assert_grouped_matches_sparse(&problem, &moved, &format!("n {n} m {m}"));
        }
    }

    /// A top-16 stack like the benchmark's (each row's 16 largest of
    /// `1.5 + sin(0.37 k + 1.13 i)`), every row strictly increasing, plus
    /// a ring Laplacian.
    fn top16_problem(n: usize, m: usize) -> Problem {
        let rows: Vec<Vec<(usize, f64)>> = (0..m)
            .map(|k| {
                let mut w: Vec<(usize, f64)> = (0..n)
                    .map(|i| (i, 1.5 + (0.37 * k as f64 + 1.13 * i as f64).sin()))
                    .collect();
                w.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
                w.truncate(16);
                w.sort_by_key(|e| e.0);
                w
            })
            .collect();
        let lap: Vec<Vec<(usize, f64)>> = (0..n)
            .map(|i| vec![(i, 1.0), ((i + 1) % n, -0.5), ((i + n - 1) % n, -0.5)])
            .collect();
        let t = (0..m * 3).map(|j| (j as f64 * 0.01).cos()).collect();
        Problem::new(n, 3)
            .with_energy(Energy::new(SparseRows::from_rows(n, &rows).unwrap(), t))
            .with_energy(
                Energy::new(SparseRows::from_rows(n, &lap).unwrap(), vec![0.0; n * 3])
                    .with_weight(0.1),
            )
    }

    /// The dense path checks the grouped energies' columns and values in
    /// the grouping pass instead of the validation: every bad entry it can
    /// meet (on a 16-column row, a row of another length, a row without
    /// weight, an unsorted row, with fixed unknowns, through
    /// `refactorize`) still gives exactly the error `Problem::validate`
    /// gives, never a panic or a factorization.
    #[test]
    fn fused_entry_checks_give_the_validation_error() {
        // (141 columns: sparse enough not to be densified, so grouped.)
        let base = top16_problem(141, 300);
        let mut cases: Vec<(&str, Problem)> = Vec::new();
        for (what, value) in [("nan", f64::NAN), ("inf", f64::INFINITY)] {
            for (row, how) in [(17, "weighted"), (200, "weightless"), (299, "last")] {
                let mut p = base.clone();
                let k = row;
                let Rows::Sparse(s) = &mut p.energies[0].rows else {
                    unreachable!()
                };
                let at = s.offsets[k] + 5;
                s.vals[at] = value;
                if how == "weightless" {
                    let mut w = vec![1.0; s.nrows()];
                    w[k] = 0.0;
                    p.energies[0].row_weights = w;
                }
                cases.push((what, p));
            }
        }
        for row in [0, 150, 299] {
            let mut p = base.clone();
            let Rows::Sparse(s) = &mut p.energies[0].rows else {
                unreachable!()
            };
            let at = s.offsets[row + 1] - 1;
            s.cols[at] = 141;
            cases.push(("column 141 of 141", p.clone()));
            // The same row also unsorted.
            let Rows::Sparse(s) = &mut p.energies[0].rows else {
                unreachable!()
            };
            s.cols.swap(at, at - 1);
            cases.push(("unsorted, out of range", p));
        }
        {
            // A row of 3 entries among the 16-column rows, its value NaN.
            let mut p = base.clone();
            let Rows::Sparse(s) = &mut p.energies[0].rows else {
                unreachable!()
            };
            let mut rows: Vec<Vec<(usize, f64)>> = (0..s.nrows())
                .map(|k| {
                    let (c, v) = s.row(k);
                    c.iter()
                        .map(|&c| c as usize)
                        .zip(v.iter().copied())
                        .collect()
                })
                .collect();
            rows[33] = vec![(1, 0.5), (4, f64::NAN), (9, 0.1)];
            let mut fresh = SparseRows {
                ncols: 141,
                offsets: vec![0],
                cols: Vec::new(),
                vals: Vec::new(),
            };
            for r in &rows {
                for &(c, v) in r {
                    fresh.cols.push(c as u32);
                    fresh.vals.push(v);
                }
                fresh.offsets.push(fresh.cols.len());
            }
            *s = fresh;
            cases.push(("short row", p));
        }
        {
            // Unsorted with a NaN; and a NaN with fixed unknowns.
            let mut p = base.clone();
            let Rows::Sparse(s) = &mut p.energies[0].rows else {
                unreachable!()
            };
            s.cols.swap(3, 4);
            s.vals[100] = f64::NAN;
            cases.push(("unsorted nan", p));
            let mut p = base.clone();
            let Rows::Sparse(s) = &mut p.energies[0].rows else {
                unreachable!()
            };
            s.vals[100] = f64::NAN;
            p.fixed.push((3, vec![0.0; 3]));
            cases.push(("fixed nan", p));
        }
        {
            // The bad entry in the second energy, the first energy valid.
            let mut p = base.clone();
            let Rows::Sparse(s) = &mut p.energies[1].rows else {
                unreachable!()
            };
            s.vals[2] = f64::NAN;
            cases.push(("laplacian nan", p));
        }
        let mut kept = Factorization::new(&base, Method::Dense).unwrap();
        for (what, p) in &cases {
            let want = p.validate().expect_err(what).to_string();
            for method in [Method::Dense, Method::Auto, Method::Sparse] {
                let got = Factorization::new(p, method).expect_err(what).to_string();
                assert_eq!(got, want, "{what} ({method:?})");
            }
            if p.fixed.is_empty() {
                let got = kept.refactorize(p).expect_err(what).to_string();
                assert_eq!(got, want, "{what} (refactorize)");
            }
        }
        // The kept factorization is still the valid one.
        kept.refactorize(&base).unwrap();
        let fresh = Factorization::new(&base, Method::Dense).unwrap();
        assert_eq!(kept.solve(&base).unwrap(), fresh.solve(&base).unwrap());
    }

    /// The top-16 benchmark-like stack: the grouped normal matrix equals
    /// the sparse path's to 1e-12 of its largest entry, with and without
    /// fixed unknowns and with zero row weights, and both solve alike.
    #[test]
    fn top16_grouped_gram_matches_the_sparse_assembly() {
        for (fixed, zero) in [(0, false), (0, true), (5, false)] {
            let mut problem = top16_problem(141, 4000);
            if zero {
                problem.energies[0].row_weights = (0..4000)
                    .map(|k| if k % 9 == 0 { 0.0 } else { 1.0 })
                    .collect();
            }
            for u in 0..fixed {
                problem.fixed.push((u * 20 + 3, vec![0.25; 3]));
            }
            assert_grouped_matches_sparse(
                &problem,
                &problem,
                &format!("fixed {fixed} zero {zero}"),
            );
        }
    }
}
