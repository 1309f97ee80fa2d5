//! The rows of an energy's matrix `A_e`: sparse (CSR, [`SparseRows`]) or
//! dense ([`DenseRows`], cage weights of every constrained point), both
//! behind [`Rows`].

use crate::{Error, Result};
use std::sync::Arc;

/// A sparse matrix stored by rows (CSR): row `i` holds the entries
/// `cols[offsets[i]..offsets[i+1]]` with values `vals[...]`.
///
/// The rows of an energy: one row of cage weights per constrained point,
/// one Laplacian row per cage vertex, … Duplicate column indices within a
/// row are allowed and add up.
#[derive(Debug, Clone, PartialEq)]
pub struct SparseRows {
    /// Number of columns (unknowns).
    pub ncols: usize,
    /// Row starts, `nrows + 1` entries, non-decreasing, starting at 0.
    pub offsets: Vec<usize>,
    /// Column of each entry.
    pub cols: Vec<u32>,
    /// Value of each entry.
    pub vals: Vec<f64>,
}

impl SparseRows {
    /// Checked constructor: offsets monotone and consistent, columns in
    /// range, values finite.
    pub fn new(ncols: usize, offsets: Vec<usize>, cols: Vec<u32>, vals: Vec<f64>) -> Result<Self> {
        let rows = SparseRows {
            ncols,
            offsets,
            cols,
            vals,
        };
        rows.validate()?;
        Ok(rows)
    }

    /// Rows from a dense row-major `nrows × ncols` matrix; exact zeros are
    /// dropped.
    pub fn from_dense(nrows: usize, ncols: usize, dense: &[f64]) -> Result<Self> {
        if dense.len() != nrows * ncols {
            return Err(Error::Invalid(format!(
                "dense matrix has {} values, expected {nrows} × {ncols}",
                dense.len()
            )));
        }
        let mut offsets = Vec::with_capacity(nrows + 1);
        offsets.push(0);
        let mut cols = Vec::new();
        let mut vals = Vec::new();
        for r in 0..nrows {
            for (c, &v) in dense[r * ncols..(r + 1) * ncols].iter().enumerate() {
                if v != 0.0 {
                    cols.push(c as u32);
                    vals.push(v);
                }
            }
            offsets.push(cols.len());
        }
        Self::new(ncols, offsets, cols, vals)
    }

    /// Rows given as lists of `(column, value)`.
    pub fn from_rows<R: AsRef<[(usize, f64)]>>(ncols: usize, rows: &[R]) -> Result<Self> {
        let mut offsets = Vec::with_capacity(rows.len() + 1);
        offsets.push(0);
        let mut cols = Vec::new();
        let mut vals = Vec::new();
        for row in rows {
            for &(c, v) in row.as_ref() {
                if c >= ncols || c > u32::MAX as usize {
                    return Err(Error::Invalid(format!(
                        "column {c} out of range (ncols {ncols})"
                    )));
                }
                cols.push(c as u32);
                vals.push(v);
            }
            offsets.push(cols.len());
        }
        Self::new(ncols, offsets, cols, vals)
    }

    /// The identity rows `I_n` (e.g. a Tikhonov regularization energy).
    pub fn identity(n: usize) -> Self {
        SparseRows {
            ncols: n,
            offsets: (0..=n).collect(),
            cols: (0..n as u32).collect(),
            vals: vec![1.0; n],
        }
    }

    /// Number of rows.
    pub fn nrows(&self) -> usize {
        self.offsets.len().saturating_sub(1)
    }

    /// Number of stored entries.
    pub fn nnz(&self) -> usize {
        self.cols.len()
    }

    /// Columns and values of row `i`.
    pub fn row(&self, i: usize) -> (&[u32], &[f64]) {
        let (a, b) = (self.offsets[i], self.offsets[i + 1]);
        (&self.cols[a..b], &self.vals[a..b])
    }

    /// `out = A x` for `x` of `ncols × r` and `out` of `nrows × r`, both
    /// row-major.
    pub fn mul(&self, x: &[f64], r: usize, out: &mut [f64]) {
        assert_eq!(x.len(), self.ncols * r, "x has the wrong size");
        assert_eq!(out.len(), self.nrows() * r, "out has the wrong size");
        for i in 0..self.nrows() {
            let o = &mut out[i * r..(i + 1) * r];
            o.fill(0.0);
            let (cs, vs) = self.row(i);
            for (&c, &v) in cs.iter().zip(vs) {
                let xc = &x[c as usize * r..(c as usize + 1) * r];
                for k in 0..r {
                    o[k] += v * xc[k];
                }
            }
        }
    }

    /// Checks the invariants listed on [`SparseRows::new`].
    pub fn validate(&self) -> Result<()> {
        self.validate_structure()?;
        self.validate_content()
    }

    /// The offsets' part of [`SparseRows::validate`]: starting at 0,
    /// non-decreasing, ending at the number of columns and values (what
    /// reading row by row needs).
    pub(crate) fn validate_structure(&self) -> Result<()> {
        if self.offsets.first() != Some(&0) {
            return Err(Error::Invalid("row offsets must start at 0".into()));
        }
        // (Branch-free over all offsets: it vectorizes.)
        if self
            .offsets
            .windows(2)
            .fold(false, |a, w| a | (w[0] > w[1]))
        {
            return Err(Error::Invalid("row offsets must be non-decreasing".into()));
        }
        let nnz = *self.offsets.last().unwrap();
        if nnz != self.cols.len() || nnz != self.vals.len() {
            return Err(Error::Invalid(format!(
                "row offsets end at {nnz} but there are {} columns and {} values",
                self.cols.len(),
                self.vals.len()
            )));
        }
        Ok(())
    }

    /// The entries' part of [`SparseRows::validate`]: columns in range,
    /// values finite.
    pub(crate) fn validate_content(&self) -> Result<()> {
        // Branch-free reductions first (they vectorize); the offending entry
        // is searched only when there is one.
        let max_col = max_u32(&self.cols);
        if !self.cols.is_empty() && max_col as usize >= self.ncols {
            let p = self
                .cols
                .iter()
                .position(|&c| c as usize >= self.ncols)
                .unwrap_or(0);
            return Err(Error::Invalid(format!(
                "entry {p} has column {} but there are {} columns",
                self.cols[p], self.ncols
            )));
        }
        if !all_finite(&self.vals) {
            let p = self.vals.iter().position(|v| !v.is_finite()).unwrap_or(0);
            return Err(Error::NonFinite(format!(
                "matrix entry {p} is {}",
                self.vals[p]
            )));
        }
        Ok(())
    }
}

/// Runs `$body` compiled for AVX2 when the CPU has it, else for the
/// baseline (branch-free reductions over long arrays).
macro_rules! with_avx2 {
    ($name:ident($($arg:ident: $ty:ty),*) -> $ret:ty $body:block) => {{
        #[inline(always)]
        fn $name($($arg: $ty),*) -> $ret $body
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2") {
                #[target_feature(enable = "avx2")]
                fn wide($($arg: $ty),*) -> $ret {
                    $name($($arg),*)
                }
                // SAFETY: the CPU supports AVX2 (checked above).
                return unsafe { wide($($arg),*) };
            }
        }
        $name($($arg),*)
    }};
}

/// Whether every value is finite: the exponent bits of each value are
/// all ones exactly for infinities and NaNs, OR-ed together without a
/// branch.
pub(crate) fn all_finite(values: &[f64]) -> bool {
    with_avx2!(kernel(values: &[f64]) -> bool {
        const EXP: u64 = 0x7ff0_0000_0000_0000;
        let any = values
            .iter()
            .fold(0u64, |a, v| a | u64::from(v.to_bits() & EXP == EXP));
        any == 0
    })
}

/// The largest value (0 for none).
pub(crate) fn max_u32(values: &[u32]) -> u32 {
    with_avx2!(kernel(values: &[u32]) -> u32 {
        values.iter().fold(0u32, |a, &c| a.max(c))
    })
}

/// Rows stored densely: a row-major `nrows × ncols` matrix (row `k` is
/// `values[k·ncols..(k+1)·ncols]`), e.g. the dense generalized barycentric
/// weights of every constrained template vertex (§3.3.3).
///
/// The values are shared: cloning is cheap, and a [`crate::Factorization`]
/// keeps a clone to form `AᵀΓB` for new targets without copying `A`. The
/// row-major storage is the column-major `Aᵀ`, so the normal matrix is one
/// symmetric rank-k update `AᵀΓA` straight from it.
#[derive(Debug, Clone, PartialEq)]
pub struct DenseRows {
    nrows: usize,
    ncols: usize,
    values: Arc<Vec<f64>>,
    /// `0..ncols`, the column list of every row (see [`DenseRows::row`]).
    iota: Arc<Vec<u32>>,
}

impl DenseRows {
    /// Checked constructor: `values.len() == nrows · ncols`, all finite,
    /// `ncols` fits a `u32` column index.
    pub fn new(nrows: usize, ncols: usize, values: Vec<f64>) -> Result<Self> {
        if Some(values.len()) != nrows.checked_mul(ncols) {
            return Err(Error::Invalid(format!(
                "dense rows have {} values, expected {nrows} × {ncols}",
                values.len()
            )));
        }
        if ncols > u32::MAX as usize {
            return Err(Error::Invalid(format!("{ncols} columns are too many")));
        }
        if let Some(p) = (!all_finite(&values))
            .then(|| values.iter().position(|v| !v.is_finite()))
            .flatten()
        {
            return Err(Error::NonFinite(format!(
                "row {} column {} is {}",
                p / ncols.max(1),
                p % ncols.max(1),
                values[p]
            )));
        }
        Ok(DenseRows {
            nrows,
            ncols,
            values: Arc::new(values),
            iota: Arc::new((0..ncols as u32).collect()),
        })
    }

    /// The dense form of sparse rows (duplicates added up).
    pub fn from_sparse(rows: &SparseRows) -> Self {
        let (m, n) = (rows.nrows(), rows.ncols);
        let mut values = vec![0.0; m * n];
        for (k, dst) in values.chunks_exact_mut(n.max(1)).enumerate().take(m) {
            let (cs, vs) = rows.row(k);
            for (&c, &v) in cs.iter().zip(vs) {
                dst[c as usize] += v;
            }
        }
        DenseRows {
            nrows: m,
            ncols: n,
            values: Arc::new(values),
            iota: Arc::new((0..n as u32).collect()),
        }
    }

    /// Number of rows.
    pub fn nrows(&self) -> usize {
        self.nrows
    }

    /// Number of columns (unknowns).
    pub fn ncols(&self) -> usize {
        self.ncols
    }

    /// The row-major values.
    pub fn values(&self) -> &[f64] {
        &self.values
    }

    /// Row `i` in the sparse form: columns `0..ncols` and its values.
    pub fn row(&self, i: usize) -> (&[u32], &[f64]) {
        let n = self.ncols;
        (&self.iota, &self.values[i * n..(i + 1) * n])
    }
}

/// The rows `A_e` of an energy, sparse or dense.
#[derive(Debug, Clone, PartialEq)]
pub enum Rows {
    /// Sparse rows (CSR).
    Sparse(SparseRows),
    /// Dense rows (row-major).
    Dense(DenseRows),
}

impl From<SparseRows> for Rows {
    fn from(r: SparseRows) -> Self {
        Rows::Sparse(r)
    }
}

impl From<DenseRows> for Rows {
    fn from(r: DenseRows) -> Self {
        Rows::Dense(r)
    }
}

impl Rows {
    /// Number of columns (unknowns).
    pub fn ncols(&self) -> usize {
        match self {
            Rows::Sparse(s) => s.ncols,
            Rows::Dense(d) => d.ncols,
        }
    }

    /// Number of rows.
    pub fn nrows(&self) -> usize {
        match self {
            Rows::Sparse(s) => s.nrows(),
            Rows::Dense(d) => d.nrows,
        }
    }

    /// Number of stored entries (`nrows · ncols` when dense).
    pub fn nnz(&self) -> usize {
        match self {
            Rows::Sparse(s) => s.nnz(),
            Rows::Dense(d) => d.values.len(),
        }
    }

    /// Columns and values of row `i`.
    pub fn row(&self, i: usize) -> (&[u32], &[f64]) {
        match self {
            Rows::Sparse(s) => s.row(i),
            Rows::Dense(d) => d.row(i),
        }
    }

    /// `out = A x` for `x` of `ncols × r` and `out` of `nrows × r`, both
    /// row-major.
    pub fn mul(&self, x: &[f64], r: usize, out: &mut [f64]) {
        match self {
            Rows::Sparse(s) => s.mul(x, r, out),
            Rows::Dense(d) => {
                assert_eq!(x.len(), d.ncols * r, "x has the wrong size");
                assert_eq!(out.len(), d.nrows * r, "out has the wrong size");
                faer::linalg::matmul::matmul(
                    faer::MatMut::from_row_major_slice_mut(out, d.nrows, r),
                    faer::Accum::Replace,
                    faer::MatRef::from_row_major_slice(&d.values, d.nrows, d.ncols),
                    faer::MatRef::from_row_major_slice(x, d.ncols, r),
                    1.0,
                    faer::Par::Seq,
                );
            }
        }
    }

    /// Checks the invariants ([`SparseRows::validate`]; dense rows are
    /// checked at construction and immutable).
    pub fn validate(&self) -> Result<()> {
        match self {
            Rows::Sparse(s) => s.validate(),
            Rows::Dense(_) => Ok(()),
        }
    }
}
