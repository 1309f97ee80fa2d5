//! Weight matrices `W` (one row per template vertex, one column per cage
//! vertex) dense or sparse, and their sparsification.

use crate::{Error, Result};
use glam::DVec3;
use rayon::prelude::*;

/// A dense row-major weight matrix: `values[i * cols + j]` is the weight of
/// cage vertex `j` for point `i`.
#[derive(Debug, Clone, PartialEq)]
pub struct DenseWeights {
    /// Number of points (rows).
    pub rows: usize,
    /// Number of cage vertices (columns).
    pub cols: usize,
    /// `rows × cols` values, row-major.
    pub values: Vec<f64>,
}

impl DenseWeights {
    /// A zero matrix.
    pub fn zeros(rows: usize, cols: usize) -> Self {
        DenseWeights {
            rows,
            cols,
            values: vec![0.0; rows * cols],
        }
    }
    /// Row `i`.
    pub fn row(&self, i: usize) -> &[f64] {
        &self.values[i * self.cols..(i + 1) * self.cols]
    }
}

/// A sparse weight matrix in compressed sparse rows: row `i` holds
/// `col_index[row_start[i]..row_start[i+1]]` with the matching `values`.
#[derive(Debug, Clone, PartialEq)]
pub struct SparseWeights {
    /// Number of points (rows).
    pub rows: usize,
    /// Number of cage vertices (columns).
    pub cols: usize,
    /// `rows + 1` offsets into `col_index` / `values`.
    pub row_start: Vec<usize>,
    /// Column of each stored weight.
    pub col_index: Vec<u32>,
    /// The stored weights.
    pub values: Vec<f64>,
}

impl SparseWeights {
    /// Checks the CSR invariants (monotone offsets, columns in range).
    pub fn check(&self) -> Result<()> {
        if self.row_start.len() != self.rows + 1
            || self.row_start[0] != 0
            || *self.row_start.last().unwrap() != self.values.len()
            || self.col_index.len() != self.values.len()
        {
            return Err(Error::Invalid(
                "sparse weights: inconsistent CSR arrays".into(),
            ));
        }
        if self.row_start.windows(2).any(|w| w[0] > w[1]) {
            return Err(Error::Invalid(
                "sparse weights: row offsets decrease".into(),
            ));
        }
        if let Some(c) = self.col_index.iter().find(|&&c| c as usize >= self.cols) {
            return Err(Error::Invalid(format!(
                "sparse weights: column {c} out of range (cage has {} vertices)",
                self.cols
            )));
        }
        Ok(())
    }

    /// Row `i` as `(columns, values)`.
    pub fn row(&self, i: usize) -> (&[u32], &[f64]) {
        let r = self.row_start[i]..self.row_start[i + 1];
        (&self.col_index[r.clone()], &self.values[r])
    }

    /// The same matrix stored densely.
    pub fn to_dense(&self) -> DenseWeights {
        let mut d = DenseWeights::zeros(self.rows, self.cols);
        for i in 0..self.rows {
            let (c, v) = self.row(i);
            for (&c, &v) in c.iter().zip(v) {
                d.values[i * self.cols + c as usize] += v;
            }
        }
        d
    }
}

/// Weights of a binding, dense or sparse.
#[derive(Debug, Clone, PartialEq)]
pub enum Weights {
    /// Every cage vertex weighs on every point.
    Dense(DenseWeights),
    /// Only a few cage vertices per point (after [`sparsify`]).
    Sparse(SparseWeights),
}

impl Weights {
    /// Number of points (rows).
    pub fn rows(&self) -> usize {
        match self {
            Weights::Dense(d) => d.rows,
            Weights::Sparse(s) => s.rows,
        }
    }
    /// Number of cage vertices (columns).
    pub fn cols(&self) -> usize {
        match self {
            Weights::Dense(d) => d.cols,
            Weights::Sparse(s) => s.cols,
        }
    }
    /// The matrix stored densely (a copy).
    pub fn to_dense(&self) -> DenseWeights {
        match self {
            Weights::Dense(d) => d.clone(),
            Weights::Sparse(s) => s.to_dense(),
        }
    }
}

/// What [`sparsify`] lost.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SparsifyReport {
    /// Weights kept per point.
    pub k: usize,
    /// Largest linear-precision error after the re-fit,
    /// `max_i ‖Σ_j w'_ij c_j − Σ_j w_ij c_j‖ / diag(cage)`.
    pub max_precision_loss: f64,
    /// Root mean square of the same error.
    pub rms_precision_loss: f64,
    /// Largest `‖w'_i − w_i‖₁` over points: how far the weights moved.
    pub max_weight_change: f64,
    /// Mean absolute weight mass dropped per point before the re-fit.
    pub mean_dropped_mass: f64,
}

/// Keeps the `k` largest-magnitude weights per point and re-fits them so the
/// row still sums to one and still reproduces the point the dense row
/// reproduced (linear precision, Savoye 2014 §3.3.2 uses such truncated
/// weights for speed):
///
/// `w' = argmin ‖w' − w_K‖²  s.t.  Σ_{j∈K} w'_j = Σ_j w_j,  Σ_{j∈K} w'_j c_j = Σ_j w_j c_j`
///
/// over the kept set `K`, solved in closed form
/// `w' = w_K + Aᵀ (A Aᵀ)⁻¹ (b − A w_K)` with `A = [1; c_jᵀ]` (4 × k). When the
/// kept vertices do not span 3-D (k < 4 or coplanar), a ridge-regularized
/// solve keeps the correction bounded and the remaining precision loss is
/// what the report says. Deterministic (ties broken by column).
pub fn sparsify(
    weights: &DenseWeights,
    cage_positions: &[[f64; 3]],
    k: usize,
) -> Result<(SparseWeights, SparsifyReport)> {
    if k == 0 {
        return Err(Error::Invalid("sparsify: k must be at least 1".into()));
    }
    if cage_positions.len() != weights.cols {
        return Err(Error::Invalid(format!(
            "sparsify: {} cage positions for weights with {} columns",
            cage_positions.len(),
            weights.cols
        )));
    }
    let k = k.min(weights.cols);
    let diag = cagecap_geom::geometry::bounding_box_diagonal(cage_positions).max(f64::MIN_POSITIVE);
    let c: Vec<DVec3> = cage_positions
        .iter()
        .map(|&p| DVec3::from_array(p))
        .collect();
    let rows: Vec<(Vec<u32>, Vec<f64>, f64, f64, f64)> = (0..weights.rows)
        .into_par_iter()
        .map(|i| {
            let w = weights.row(i);
            let mut idx: Vec<u32> = (0..w.len() as u32).collect();
            idx.sort_by(|&a, &b| {
                w[b as usize]
                    .abs()
                    .total_cmp(&w[a as usize].abs())
                    .then(a.cmp(&b))
            });
            idx.truncate(k);
            idx.sort_unstable();
            let target_sum: f64 = w.iter().sum();
            let target: DVec3 = w.iter().zip(&c).map(|(&wj, &cj)| cj * wj).sum();
            let kept: f64 = idx.iter().map(|&j| w[j as usize].abs()).sum();
            let dropped = w.iter().map(|x| x.abs()).sum::<f64>() - kept;
            let mut v: Vec<f64> = idx.iter().map(|&j| w[j as usize]).collect();
            // Residual b − A w_K.
            let cs: Vec<DVec3> = idx.iter().map(|&j| c[j as usize]).collect();
            let fit = |v: &[f64]| -> [f64; 4] {
                let s: f64 = v.iter().sum();
                let p: DVec3 = v.iter().zip(&cs).map(|(&a, &b)| b * a).sum();
                [
                    target_sum - s,
                    target.x - p.x,
                    target.y - p.y,
                    target.z - p.z,
                ]
            };
            // A Aᵀ (4×4), rows of A: 1, x, y, z (centred for conditioning).
            let centre: DVec3 = cs.iter().copied().sum::<DVec3>() / cs.len() as f64;
            let rows_a = |j: usize| -> [f64; 4] {
                let d = (cs[j] - centre) / diag;
                [1.0, d.x, d.y, d.z]
            };
            let mut m = [[0.0; 4]; 4];
            for j in 0..cs.len() {
                let a = rows_a(j);
                for p in 0..4 {
                    for q in 0..4 {
                        m[p][q] += a[p] * a[q];
                    }
                }
            }
            // Ridge relative to the trace, smallest first: 1e-10 gives exact
            // linear precision when the kept vertices span 3-D; when they
            // are nearly coplanar (k = 4 around a face) that exact fix needs
            // weights in the thousands (|Δw|₁ up to 2 228 on horse-gallop
            // at k = 4, E_RMS 165 at 5% constraints), so a larger ridge
            // (1e-4, then 1e-2) is taken when the correction would move the
            // weights by more than 8 times their whole mass; the precision
            // then lost is in the report.
            let w_kept = v.clone();
            for (attempt, rel) in [1e-10, 1e-4, 1e-2].into_iter().enumerate() {
                let mut mr = m;
                let ridge = rel * (m[0][0] + m[1][1] + m[2][2] + m[3][3]);
                for (p, row) in mr.iter_mut().enumerate() {
                    row[p] += ridge;
                }
                v.clone_from(&w_kept);
                // A few refinement steps remove the ridge's bias along the
                // directions the kept vertices span.
                for _ in 0..8 {
                    let r = fit(&v);
                    // Residual in the centred, scaled basis.
                    let rc = [
                        r[0],
                        (r[1] - centre.x * r[0]) / diag,
                        (r[2] - centre.y * r[0]) / diag,
                        (r[3] - centre.z * r[0]) / diag,
                    ];
                    if let Some(y) = solve4(mr, rc) {
                        for (j, vj) in v.iter_mut().enumerate() {
                            let a = rows_a(j);
                            *vj += a[0] * y[0] + a[1] * y[1] + a[2] * y[2] + a[3] * y[3];
                        }
                    }
                }
                let moved: f64 = v.iter().zip(&w_kept).map(|(x, y)| (x - y).abs()).sum();
                let mass: f64 = w_kept.iter().map(|x| x.abs()).sum::<f64>() + dropped;
                if moved <= 8.0 * mass || attempt == 2 {
                    break;
                }
            }
            let r1 = fit(&v);
            let loss = DVec3::new(r1[1], r1[2], r1[3]).length() / diag;
            let change: f64 = idx
                .iter()
                .zip(&v)
                .map(|(&j, &x)| (x - w[j as usize]).abs())
                .sum::<f64>()
                + dropped;
            (idx, v, loss, change, dropped)
        })
        .collect();
    let mut row_start = Vec::with_capacity(weights.rows + 1);
    row_start.push(0);
    let mut col_index = Vec::with_capacity(weights.rows * k);
    let mut values = Vec::with_capacity(weights.rows * k);
    let (mut maxl, mut sq, mut maxc, mut drop) = (0.0f64, 0.0, 0.0f64, 0.0);
    for (idx, v, loss, change, dropped) in rows {
        col_index.extend_from_slice(&idx);
        values.extend_from_slice(&v);
        row_start.push(col_index.len());
        maxl = maxl.max(loss);
        sq += loss * loss;
        maxc = maxc.max(change);
        drop += dropped;
    }
    let n = weights.rows.max(1) as f64;
    let sparse = SparseWeights {
        rows: weights.rows,
        cols: weights.cols,
        row_start,
        col_index,
        values,
    };
    Ok((
        sparse,
        SparsifyReport {
            k,
            max_precision_loss: maxl,
            rms_precision_loss: (sq / n).sqrt(),
            max_weight_change: maxc,
            mean_dropped_mass: drop / n,
        },
    ))
}

/// Solves a 4×4 system by Gaussian elimination with partial pivoting.
fn solve4(mut m: [[f64; 4]; 4], mut b: [f64; 4]) -> Option<[f64; 4]> {
    for col in 0..4 {
        let piv = (col..4).max_by(|&a, &b| m[a][col].abs().total_cmp(&m[b][col].abs()))?;
        if m[piv][col].abs() < 1e-300 {
            return None;
        }
        m.swap(col, piv);
        b.swap(col, piv);
        for r in col + 1..4 {
            let f = m[r][col] / m[col][col];
            for c in col..4 {
                m[r][c] -= f * m[col][c];
            }
            b[r] -= f * b[col];
        }
    }
    let mut x = [0.0; 4];
    for r in (0..4).rev() {
        let mut s = b[r];
        for c in r + 1..4 {
            s -= m[r][c] * x[c];
        }
        x[r] = s / m[r][r];
    }
    Some(x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cage::{Cage, tests::box_cage};
    use crate::mvc::mean_value_coordinates;

    /// Points just inside a box's faces keep the face's four (coplanar)
    /// corners at k = 4: linear precision along the normal cannot be kept
    /// exactly, and the exact re-fit used to return weights in the
    /// thousands. The correction must stay bounded; at k = 6 the kept
    /// vertices span 3-D and precision stays exact.
    #[test]
    fn coplanar_kept_vertices_give_bounded_weights() {
        // The top face's corners lifted unevenly: nearly, not exactly,
        // coplanar (exactly coplanar ones are caught as singular).
        let b = box_cage([-1.0; 3], [1.0; 3]);
        let pos: Vec<[f64; 3]> = b
            .positions()
            .iter()
            .map(|p| {
                let lift = if p[2] > 0.0 { 2e-4 * p[0] * p[1] } else { 0.0 };
                [p[0], p[1], p[2] + lift]
            })
            .collect();
        let (cage, _) =
            Cage::new(cagecap_geom::TriMesh::new(pos, b.triangles().to_vec()).unwrap()).unwrap();
        let pts: Vec<[f64; 3]> = (0..50)
            .map(|i| {
                let t = i as f64 / 50.0;
                [0.9 * (2.0 * t - 1.0), 0.5 * (7.0 * t).sin(), 0.97]
            })
            .collect();
        let w = mean_value_coordinates(&cage, &pts);
        let (s, rep) = sparsify(&w, cage.positions(), 4).unwrap();
        assert!(rep.max_weight_change < 10.0, "{rep:?}");
        assert!(s.values.iter().all(|v| v.abs() < 10.0), "{rep:?}");
        let (_, rep6) = sparsify(&w, cage.positions(), 6).unwrap();
        assert!(rep6.max_precision_loss < 1e-9, "{rep6:?}");
    }
}
