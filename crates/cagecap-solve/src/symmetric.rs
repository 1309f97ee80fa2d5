//! Symmetric sparse matrices and their cached sparse Cholesky factorization.

use crate::{Error, Result};
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::factor::{LltError, LltRegularization};
use faer::sparse::linalg::cholesky::{
    LltRef, SymbolicCholesky, SymbolicCholeskyRaw, SymmetricOrdering, factorize_symbolic_cholesky,
};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Conj, MatMut, Side};
use rayon::prelude::*;

/// A symmetric sparse matrix with both triangles stored, row by row (CSR,
/// columns sorted within each row, no duplicates). Because it is symmetric,
/// the same arrays are also its CSC form, which is what faer's Cholesky reads.
#[derive(Debug, Clone, PartialEq)]
pub struct SymmetricMatrix {
    /// Dimension.
    pub n: usize,
    /// Row starts (`n + 1`).
    pub offsets: Vec<usize>,
    /// Sorted column indices of each row.
    pub cols: Vec<usize>,
    /// Values.
    pub vals: Vec<f64>,
}

impl SymmetricMatrix {
    /// Checked constructor: sorted unique columns in range, finite values,
    /// and a symmetric pattern and values.
    pub fn new(n: usize, offsets: Vec<usize>, cols: Vec<usize>, vals: Vec<f64>) -> Result<Self> {
        let m = SymmetricMatrix {
            n,
            offsets,
            cols,
            vals,
        };
        if m.offsets.len() != n + 1
            || m.offsets[0] != 0
            || m.offsets.windows(2).any(|w| w[0] > w[1])
        {
            return Err(Error::Invalid(
                "row offsets must be n + 1 non-decreasing values from 0".into(),
            ));
        }
        if m.offsets[n] != m.cols.len() || m.cols.len() != m.vals.len() {
            return Err(Error::Invalid(
                "offsets, columns and values disagree in length".into(),
            ));
        }
        for i in 0..n {
            let c = &m.cols[m.offsets[i]..m.offsets[i + 1]];
            if c.windows(2).any(|w| w[0] >= w[1]) || c.last().is_some_and(|&l| l >= n) {
                return Err(Error::Invalid(format!(
                    "row {i}: columns must be sorted, unique and < {n}"
                )));
            }
        }
        if let Some(p) = m.vals.iter().position(|v| !v.is_finite()) {
            return Err(Error::NonFinite(format!(
                "matrix entry {p} is {}",
                m.vals[p]
            )));
        }
        for i in 0..n {
            for p in m.offsets[i]..m.offsets[i + 1] {
                let j = m.cols[p];
                if m.get(j, i) != Some(m.vals[p]) {
                    return Err(Error::Invalid(format!(
                        "entry ({i}, {j}) has no equal mirror ({j}, {i})"
                    )));
                }
            }
        }
        Ok(m)
    }

    /// Builds the matrix from triplets `(i, j, v)` of its lower triangle
    /// (`i ≥ j`; entries above the diagonal are rejected); each is mirrored,
    /// duplicates add up.
    pub fn from_lower_triplets(n: usize, triplets: &[(usize, usize, f64)]) -> Result<Self> {
        let mut rows: Vec<Vec<(usize, f64)>> = vec![Vec::new(); n];
        for &(i, j, v) in triplets {
            if i >= n || j > i {
                return Err(Error::Invalid(format!(
                    "triplet ({i}, {j}) is not in the lower triangle of a {n} × {n} matrix"
                )));
            }
            if !v.is_finite() {
                return Err(Error::NonFinite(format!("triplet ({i}, {j}) is {v}")));
            }
            rows[i].push((j, v));
            if i != j {
                rows[j].push((i, v));
            }
        }
        let mut offsets = vec![0];
        let mut cols = Vec::new();
        let mut vals = Vec::new();
        for mut r in rows {
            r.sort_by_key(|e| e.0);
            for (c, v) in r {
                if cols.len() > *offsets.last().unwrap() && *cols.last().unwrap() == c {
                    *vals.last_mut().unwrap() += v;
                } else {
                    cols.push(c);
                    vals.push(v);
                }
            }
            offsets.push(cols.len());
        }
        Ok(SymmetricMatrix {
            n,
            offsets,
            cols,
            vals,
        })
    }

    /// Entry `(i, j)`, or `None` when it is not stored.
    pub fn get(&self, i: usize, j: usize) -> Option<f64> {
        let (a, b) = (self.offsets[i], self.offsets[i + 1]);
        self.cols[a..b]
            .binary_search(&j)
            .ok()
            .map(|p| self.vals[a + p])
    }

    /// Diagonal (0 where not stored).
    pub fn diagonal(&self) -> Vec<f64> {
        (0..self.n).map(|i| self.get(i, i).unwrap_or(0.0)).collect()
    }

    /// Number of stored entries (both triangles).
    pub fn nnz(&self) -> usize {
        self.cols.len()
    }

    /// `y = A x`, rows in parallel (deterministic: each row is one serial sum).
    pub fn mul(&self, x: &[f64], y: &mut [f64]) {
        assert_eq!(x.len(), self.n);
        assert_eq!(y.len(), self.n);
        let row = |i: usize| -> f64 {
            let (a, b) = (self.offsets[i], self.offsets[i + 1]);
            self.cols[a..b]
                .iter()
                .zip(&self.vals[a..b])
                .map(|(&c, &v)| v * x[c])
                .sum()
        };
        if self.nnz() > 50_000 {
            y.par_iter_mut()
                .enumerate()
                .with_min_len(4096)
                .for_each(|(i, yi)| *yi = row(i));
        } else {
            for (i, yi) in y.iter_mut().enumerate() {
                *yi = row(i);
            }
        }
    }

    pub(crate) fn faer_ref(&self) -> SparseColMatRef<'_, usize, f64> {
        // SAFETY-free: checked constructor; the arrays satisfy faer's CSC rules
        // (sorted unique row indices per column) because the matrix is symmetric.
        let symbolic =
            SymbolicSparseColMatRef::new_checked(self.n, self.n, &self.offsets, None, &self.cols);
        SparseColMatRef::new(symbolic, &self.vals)
    }
}

/// Sparse Cholesky `A = L Lᵀ` of a symmetric positive definite matrix
/// (faer's supernodal/simplicial LLᵀ with an AMD fill-reducing ordering).
///
/// The symbolic analysis (ordering, elimination tree, supernodes) is done
/// once per sparsity pattern; [`SparseCholesky::refactorize`] redoes only the
/// numeric part when the values change (new weights), and the solves reuse
/// the factor for any number of right-hand sides.
pub struct SparseCholesky {
    n: usize,
    offsets: Vec<usize>,
    cols: Vec<usize>,
    symbolic: SymbolicCholesky<usize>,
    values: Vec<f64>,
}

impl std::fmt::Debug for SparseCholesky {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SparseCholesky")
            .field("n", &self.n)
            .field("nnz_a", &self.cols.len())
            .field("nnz_l", &self.values.len())
            .finish()
    }
}

impl SparseCholesky {
    /// Symbolic analysis and numeric factorization of `a`.
    pub fn factorize(a: &SymmetricMatrix) -> Result<Self> {
        let symbolic = factorize_symbolic_cholesky(
            a.faer_ref().symbolic(),
            Side::Upper,
            SymmetricOrdering::Amd,
            Default::default(),
        )
        .map_err(|_| Error::OutOfMemory)?;
        let mut this = SparseCholesky {
            n: a.n,
            offsets: a.offsets.clone(),
            cols: a.cols.clone(),
            symbolic,
            values: Vec::new(),
        };
        this.numeric(a)?;
        Ok(this)
    }

    /// Numeric refactorization of a matrix with the same pattern as the one
    /// analysed (e.g. after changing weights).
    pub fn refactorize(&mut self, a: &SymmetricMatrix) -> Result<()> {
        if a.n != self.n || a.offsets != self.offsets || a.cols != self.cols {
            return Err(Error::PatternChanged);
        }
        self.numeric(a)
    }

    /// Number of stored entries of the factor `L` (its fill).
    pub fn factor_nnz(&self) -> usize {
        self.symbolic.len_val()
    }

    /// Dimension.
    pub fn n(&self) -> usize {
        self.n
    }

    fn numeric(&mut self, a: &SymmetricMatrix) -> Result<()> {
        let par = faer::get_global_parallelism();
        let len = self.symbolic.len_val();
        self.values.clear();
        self.values
            .try_reserve_exact(len)
            .map_err(|_| Error::OutOfMemory)?;
        self.values.resize(len, 0.0);
        let req = self
            .symbolic
            .factorize_numeric_llt_scratch::<f64>(par, Default::default());
        let mut mem = MemBuffer::try_new(req).map_err(|_| Error::OutOfMemory)?;
        let result = self.symbolic.factorize_numeric_llt::<f64>(
            &mut self.values,
            a.faer_ref(),
            Side::Upper,
            LltRegularization::default(),
            par,
            MemStack::new(&mut mem),
            Default::default(),
        );
        match result {
            Ok(_) => Ok(()),
            Err(LltError::NonPositivePivot { index }) => {
                // faer pivots in its fill-reducing order (its simplicial path
                // counts from 1); name the original unknown.
                let index = match self.symbolic.raw() {
                    SymbolicCholeskyRaw::Simplicial(_) => index.saturating_sub(1),
                    SymbolicCholeskyRaw::Supernodal(_) => index,
                }
                .min(self.n.saturating_sub(1));
                let unknown = match self.symbolic.perm() {
                    Some(p) => p.arrays().0[index],
                    None => index,
                };
                Err(Error::NotPositiveDefinite { unknown })
            }
        }
    }

    /// Solves `A X = B` in place for `B` of `n × r`, column-major (each
    /// right-hand side contiguous, as for one harmonic coordinate per cage
    /// vertex). Returns [`Error::NonFinite`] if the result is not finite.
    pub fn solve_columns_in_place(&self, b: &mut [f64], r: usize) -> Result<()> {
        if b.len() != self.n * r {
            return Err(Error::Invalid(format!(
                "right-hand side has {} values, expected {} × {r}",
                b.len(),
                self.n
            )));
        }
        let par = faer::get_global_parallelism();
        let req = self.symbolic.solve_in_place_scratch::<f64>(r, par);
        let mut mem = MemBuffer::try_new(req).map_err(|_| Error::OutOfMemory)?;
        let m = MatMut::from_column_major_slice_mut(b, self.n, r);
        LltRef::new(&self.symbolic, &self.values).solve_in_place_with_conj(
            Conj::No,
            m,
            par,
            MemStack::new(&mut mem),
        );
        check_finite(b)
    }

    /// Solves `A X = B` in place for `B` of `n × r`, row-major (`r`
    /// coordinates per unknown, like positions).
    pub fn solve_in_place(&self, b: &mut [f64], r: usize) -> Result<()> {
        if b.len() != self.n * r {
            return Err(Error::Invalid(format!(
                "right-hand side has {} values, expected {} × {r}",
                b.len(),
                self.n
            )));
        }
        let mut cm = vec![0.0; b.len()];
        transpose(b, self.n, r, &mut cm);
        self.solve_columns_in_place(&mut cm, r)?;
        transpose(&cm, r, self.n, b);
        Ok(())
    }
}

/// `dst (cols × rows) = srcᵀ` for `src` row-major `rows × cols`.
pub(crate) fn transpose(src: &[f64], rows: usize, cols: usize, dst: &mut [f64]) {
    for i in 0..rows {
        for j in 0..cols {
            dst[j * rows + i] = src[i * cols + j];
        }
    }
}

pub(crate) fn check_finite(x: &[f64]) -> Result<()> {
    match x.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(p) => Err(Error::NonFinite(format!("solution entry {p} is {}", x[p]))),
    }
}
