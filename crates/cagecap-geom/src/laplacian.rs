//! Discrete Laplacians as faer sparse matrices (CSC, `usize` indices):
//! the uniform graph Laplacian, its row-normalized form used for cages
//! (book §2.3.1), the cotangent Laplacian and the mixed-Voronoi mass matrix
//! (Meyer et al. 2003).
//!
//! Every matrix is assembled directly in compressed-column form from the
//! sorted one-rings of a [`Topology`]: column `j` holds the rows of `j`'s
//! neighbours and `j` itself, ascending, so no triplet sorting is needed and
//! the diagonal is always stored (even when it is zero).
//!
//! **Degenerate triangles.** A triangle whose doubled area `‖(b−a)×(c−a)‖`
//! is at most `ε·(ℓ₀² + ℓ₁² + ℓ₂²)` (ε the f64 machine epsilon, ℓ its side
//! lengths) has an area below the rounding error of computing it; its
//! cotangents are meaningless, and it contributes nothing to the cotangent
//! Laplacian or the mass matrix. libigl divides by that area and returns
//! inf/NaN there; on every other triangle, obtuse and thin slivers included,
//! the results are the same as libigl's. No entry is ever inf or NaN.

use crate::geometry::v3;
use crate::topology::Topology;
use crate::{Error, Result, TriMesh};
use faer::sparse::{SparseColMat, SymbolicSparseColMat};
use rayon::prelude::*;

/// Sparse matrix type returned by this module.
pub type SparseMatrix = SparseColMat<usize, f64>;

/// Builds the CSC pattern "one-ring plus diagonal" of `topology` and fills it:
/// `off(i, j, e)` gives the entry at row `i`, column `j` (joined by edge `e`),
/// `diag(j, off_column_sum)` the diagonal of column `j`.
fn assemble(
    topology: &Topology,
    mut off: impl FnMut(usize, usize, usize) -> f64,
    mut diag: impl FnMut(usize, f64) -> f64,
) -> SparseMatrix {
    let n = topology.vertex_count();
    let (offsets, _) = topology.neighbor_csr();
    let nnz = offsets[n] as usize + n;
    let mut col_ptr = Vec::with_capacity(n + 1);
    let mut row_idx = Vec::with_capacity(nnz);
    let mut values = Vec::with_capacity(nnz);
    col_ptr.push(0usize);
    for j in 0..n {
        let rows = topology.vertex_neighbors(j);
        let edges = topology.vertex_neighbor_edges(j);
        let split = rows.partition_point(|&r| (r as usize) < j);
        let mut sum = 0.0;
        let mut diag_slot = 0;
        for (k, (&r, &e)) in rows.iter().zip(edges).enumerate() {
            if k == split {
                diag_slot = values.len();
                row_idx.push(j);
                values.push(0.0);
            }
            let v = off(r as usize, j, e as usize);
            sum += v;
            row_idx.push(r as usize);
            values.push(v);
        }
        if split == rows.len() {
            diag_slot = values.len();
            row_idx.push(j);
            values.push(0.0);
        }
        values[diag_slot] = diag(j, sum);
        col_ptr.push(row_idx.len());
    }
    let symbolic = SymbolicSparseColMat::new_checked(n, n, col_ptr, None, row_idx);
    SparseColMat::new(symbolic, values)
}

/// Uniform (graph) Laplacian `L = D − A`: `L_ii = deg(i)`, `L_ij = −1` for
/// every edge `ij`. Symmetric positive semi-definite, rows sum to zero
/// (Taubin 1995, "A signal processing approach to fair surface design").
pub fn uniform_laplacian(topology: &Topology) -> SparseMatrix {
    assemble(topology, |_, _, _| -1.0, |_, s| -s)
}

/// Row-normalized uniform Laplacian `I − D⁻¹A`: `L_ii = 1`,
/// `L_ij = −1/deg(i)` for every edge `ij`, so `(L x)_i = x_i − mean of x over
/// the one-ring of i` (the umbrella operator). The book's cage Laplacian
/// (§2.3.1, after Sorkine et al. 2004, "Laplacian surface editing"). Not
/// symmetric. Rows sum to zero; an isolated vertex gets an all-zero row.
pub fn normalized_uniform_laplacian(topology: &Topology) -> SparseMatrix {
    assemble(
        topology,
        |i, _, _| -1.0 / topology.degree(i) as f64,
        |j, _| if topology.degree(j) > 0 { 1.0 } else { 0.0 },
    )
}

/// Half the cotangents of a triangle's corners, `½ cot θ_i` for i = 0, 1, 2,
/// or `None` when it is numerically degenerate (see the module docs).
#[inline]
fn half_cotangents(p: [[f64; 3]; 3]) -> Option<[f64; 3]> {
    let [a, b, c] = p.map(v3);
    // Squared side lengths, numbered as the opposite corner.
    let l2 = [
        (c - b).length_squared(),
        (a - c).length_squared(),
        (b - a).length_squared(),
    ];
    let dbl_area = (b - a).cross(c - a).length();
    if !(dbl_area > f64::EPSILON * (l2[0] + l2[1] + l2[2])) {
        return None;
    }
    // cot θ_0 = (ℓ₁² + ℓ₂² − ℓ₀²) / (4A) = (ℓ₁² + ℓ₂² − ℓ₀²) / (2·dblA).
    let s = 0.25 / dbl_area;
    Some([
        (l2[1] + l2[2] - l2[0]) * s,
        (l2[2] + l2[0] - l2[1]) * s,
        (l2[0] + l2[1] - l2[2]) * s,
    ])
}

/// Cotangent Laplacian (stiffness matrix) of `mesh`.
///
/// `L_ij = ½ (cot α_ij + cot β_ij)` for every edge `ij`, α and β the angles
/// opposite the edge in its one or two faces, and `L_ii = −Σ_{j≠i} L_ij`:
/// libigl's `cotmatrix` sign convention, symmetric and **negative**
/// semi-definite, rows summing to zero; `−xᵀLx` is the Dirichlet energy of
/// a piecewise-linear `x`. Pinkall & Polthier 1993, "Computing discrete
/// minimal surfaces and their conjugates"; Meyer et al. 2003, "Discrete
/// differential-geometry operators for triangulated 2-manifolds"; book §2.3.1.
/// Obtuse triangles give negative weights (as they should); degenerate ones
/// nothing (module docs).
///
/// Built straight from the triangles, without a [`Topology`], a hash map or
/// a sort. The columns are cut into contiguous ranges, one per rayon thread;
/// for its range, each task buckets the sides `{lo, hi}` (`lo < hi`) by
/// column `hi`, rows `lo` kept ascending by insertion (a column holds a
/// handful), repeats of a side adjacent and in face order. The
/// half-cotangents of the faces are computed meanwhile. Then each task
/// writes its columns: the entries above the diagonal from its own buckets,
/// those below it by symmetry from the buckets of the columns to its right
/// (visited in order, so rows come out ascending), and the diagonal. Every
/// value is the sum of its sides' half-cotangents in face order and every
/// diagonal the negated sum of its column in row order, whatever the ranges,
/// so the matrix (pattern and every bit of every value) does not depend on
/// the thread count and is the same as [`cotangent_laplacian_with`] on
/// `Topology::new(mesh)`.
pub fn cotangent_laplacian(mesh: &TriMesh) -> SparseMatrix {
    let n = mesh.vertex_count();
    let triangles = mesh.triangles();
    let positions = mesh.positions();
    if triangles.len() > (u32::MAX / 3) as usize {
        // Side numbers would not fit the buckets' 32 bits.
        return cotangent_from_parts(&Topology::new(mesh), positions);
    }
    let parts = rayon::current_num_threads().clamp(1, n / 1024 + 1);
    let bounds: Vec<usize> = (0..=parts).map(|p| p * n / parts).collect();
    // ½ cot of each corner, i.e. of the side opposite it; 0 when degenerate.
    let (half_cot, buckets) = rayon::join(
        || {
            triangles
                .par_iter()
                .with_min_len(2048)
                .map(|t| half_cotangents(t.map(|i| positions[i as usize])).unwrap_or([0.0; 3]))
                .collect::<Vec<[f64; 3]>>()
        },
        || {
            (0..parts)
                .into_par_iter()
                .map(|p| ColumnSides::new(n, triangles, bounds[p], bounds[p + 1]))
                .collect::<Vec<_>>()
        },
    );
    let half_cot = half_cot.as_flattened();
    // Distinct rows below the diagonal of each column, over all ranges.
    let mut below = vec![0u32; n];
    for b in &buckets {
        for (c, &k) in below.iter_mut().zip(&b.below) {
            *c += k;
        }
    }
    let mut col_ptr = Vec::with_capacity(n + 1);
    col_ptr.push(0usize);
    for (b, part) in buckets.iter().enumerate() {
        for (c, &above) in part.above.iter().enumerate() {
            let j = bounds[b] + c;
            col_ptr.push(col_ptr[j] + (above + 1 + below[j]) as usize);
        }
    }
    let nnz = col_ptr[n];
    let mut row_idx = vec![0usize; nnz];
    let mut values = vec![0.0f64; nnz];
    // Each range's slice of the output.
    let mut pieces = Vec::with_capacity(parts);
    let (mut rows_rest, mut vals_rest) = (&mut row_idx[..], &mut values[..]);
    for p in 0..parts {
        let len = col_ptr[bounds[p + 1]] - col_ptr[bounds[p]];
        let (r, rr) = rows_rest.split_at_mut(len);
        let (v, vr) = vals_rest.split_at_mut(len);
        pieces.push((p, r, v));
        rows_rest = rr;
        vals_rest = vr;
    }
    pieces.into_par_iter().for_each(|(p, rows, vals)| {
        let (c0, c1) = (bounds[p], bounds[p + 1]);
        let base = col_ptr[c0];
        // Next free slot below the diagonal of each column of the range.
        let mut below_fill = vec![0usize; c1 - c0];
        // Own columns: entries above the diagonal, the diagonal's slot, and
        // the entries below the diagonals of own columns to their left.
        for (c, column) in buckets[p].columns().enumerate() {
            let j = c0 + c;
            let mut out = col_ptr[j] - base;
            for_each_row(column, half_cot, |lo, v| {
                rows[out] = lo;
                vals[out] = v;
                out += 1;
                if let Some(u) = below_fill.get_mut(lo.wrapping_sub(c0)) {
                    rows[*u] = j;
                    vals[*u] = v;
                    *u += 1;
                }
            });
            rows[out] = j;
            below_fill[c] = out + 1;
        }
        // Entries below the diagonals of own columns from the columns to the
        // right of the range: their rows lo in c0..c1, ascending, come first.
        for (q, part) in buckets.iter().enumerate().skip(p + 1) {
            for (c, column) in part.columns().enumerate() {
                let j = bounds[q] + c;
                let end = column.partition_point(|&e| ((e >> 32) as usize) < c1);
                let begin = column[..end].partition_point(|&e| ((e >> 32) as usize) < c0);
                for_each_row(&column[begin..end], half_cot, |lo, v| {
                    let u = &mut below_fill[lo - c0];
                    rows[*u] = j;
                    vals[*u] = v;
                    *u += 1;
                });
            }
        }
        // Diagonals: the negated sum of each column in row order.
        for (c, j) in (c0..c1).enumerate() {
            let (lo, hi) = (col_ptr[j] - base, col_ptr[j + 1] - base);
            let diag = lo + buckets[p].above[c] as usize;
            let sum = vals[lo..diag]
                .iter()
                .chain(&vals[diag + 1..hi])
                .fold(0.0, |s, &v| s + v);
            vals[diag] = -sum;
        }
    });
    let symbolic = SymbolicSparseColMat::new_checked(n, n, col_ptr, None, row_idx);
    SparseColMat::new(symbolic, values)
}

/// Calls `f(lo, value)` for the distinct rows of a bucketed column (see
/// [`ColumnSides`]) in ascending order, `value` the sum of the rows' sides'
/// half-cotangents in face order.
#[inline]
fn for_each_row(column: &[u64], half_cot: &[f64], mut f: impl FnMut(usize, f64)) {
    let mut k = 0;
    while k < column.len() {
        let lo = column[k] >> 32;
        let mut v = 0.0;
        while k < column.len() && column[k] >> 32 == lo {
            v += half_cot[(column[k] & 0xffff_ffff) as usize];
            k += 1;
        }
        f(lo as usize, v);
    }
}

/// The sides of a mesh above the diagonal of the columns `c0..c1` of its
/// cotangent Laplacian.
struct ColumnSides {
    /// Column `c0 + c`'s sides are `sides[start[c]..start[c + 1]]`.
    start: Vec<u32>,
    /// `lo << 32 | s` for side `s = 3f + i` (joining corners i+1 and i+2 of
    /// face f) with corner indices `lo < hi`: ascending, i.e. by `lo` and
    /// equal `lo` in face order.
    sides: Vec<u64>,
    /// Distinct rows `lo < hi` in each column `hi` of the range.
    above: Vec<u32>,
    /// For every vertex `lo` of the mesh, the distinct rows `hi > lo` of
    /// column `lo` with `hi` in the range.
    below: Vec<u32>,
}

impl ColumnSides {
    /// Buckets the sides `{lo, hi}` of `triangles` with `c0 ≤ hi < c1`
    /// (sides with equal ends skipped): a count, then an insertion into each
    /// column's sorted list (keys grow with the face, so equal `lo` stay in
    /// face order). Needs `3 · triangles.len() ≤ u32::MAX`.
    fn new(n: usize, triangles: &[[u32; 3]], c0: usize, c1: usize) -> ColumnSides {
        let width = c1 - c0;
        // Column of the range (hi − c0) and lo of side i of t, when it
        // belongs to the range.
        let side = |t: &[u32; 3], i: usize| {
            let (a, b) = (t[(i + 1) % 3], t[(i + 2) % 3]);
            let (lo, hi) = (a.min(b), a.max(b) as usize);
            let c = hi.wrapping_sub(c0);
            (lo != hi as u32 && c < width).then_some((c, lo))
        };
        let mut start = vec![0u32; width + 1];
        for t in triangles {
            for i in 0..3 {
                if let Some((c, _)) = side(t, i) {
                    start[c + 1] += 1;
                }
            }
        }
        for c in 0..width {
            start[c + 1] += start[c];
        }
        let mut sides = vec![0u64; start[width] as usize];
        let mut len = vec![0u32; width];
        let mut above = vec![0u32; width];
        let mut below = vec![0u32; n];
        for (f, t) in triangles.iter().enumerate() {
            for i in 0..3 {
                let Some((c, lo)) = side(t, i) else {
                    continue;
                };
                let key = (lo as u64) << 32 | (3 * f + i) as u64;
                let first = start[c] as usize;
                let column = &mut sides[first..first + len[c] as usize + 1];
                let mut p = column.len() - 1;
                while p > 0 && column[p - 1] > key {
                    column[p] = column[p - 1];
                    p -= 1;
                }
                column[p] = key;
                let new_row = p == 0 || column[p - 1] >> 32 != lo as u64;
                len[c] += 1;
                above[c] += new_row as u32;
                below[lo as usize] += new_row as u32;
            }
        }
        ColumnSides {
            start,
            sides,
            above,
            below,
        }
    }

    /// The bucketed sides of each column of the range, in order.
    fn columns(&self) -> impl Iterator<Item = &[u64]> {
        self.start
            .windows(2)
            .map(|w| &self.sides[w[0] as usize..w[1] as usize])
    }
}

/// [`cotangent_laplacian`] for another frame of an animation: the
/// connectivity of `topology` with `positions` (one per vertex), without
/// rebuilding the topology.
pub fn cotangent_laplacian_with(
    topology: &Topology,
    positions: &[[f64; 3]],
) -> Result<SparseMatrix> {
    if positions.len() != topology.vertex_count() {
        return Err(Error::Invalid(format!(
            "cotangent Laplacian: {} positions for a topology of {} vertices",
            positions.len(),
            topology.vertex_count()
        )));
    }
    Ok(cotangent_from_parts(topology, positions))
}

fn cotangent_from_parts(topology: &Topology, positions: &[[f64; 3]]) -> SparseMatrix {
    let mut weight = vec![0.0f64; topology.edge_count()];
    for (f, t) in topology.triangles().iter().enumerate() {
        let corners = t.map(|i| positions[i as usize]);
        if let Some(c) = half_cotangents(corners) {
            let fe = topology.face_edges(f);
            for i in 0..3 {
                weight[fe[i] as usize] += c[i];
            }
        }
    }
    assemble(topology, |_, _, e| weight[e], |_, s| -s)
}

/// Mixed-Voronoi lumped mass matrix, as its diagonal: the area `A_i` of the
/// region of the surface closer to vertex i (Meyer et al. 2003, §3.3;
/// libigl `massmatrix(…, MASSMATRIX_TYPE_VORONOI)`). In a non-obtuse
/// triangle, corner i gets its Voronoi area `⅛ (ℓ_ij² cot θ_k + ℓ_ik² cot θ_j)`;
/// in an obtuse one, the obtuse corner gets half the triangle's area and the
/// other two a quarter each. `Σ_i A_i` is the surface area. Degenerate
/// triangles add nothing (module docs).
pub fn mass_matrix(mesh: &TriMesh) -> Vec<f64> {
    let p = mesh.positions();
    let mut mass = vec![0.0f64; mesh.vertex_count()];
    for t in mesh.triangles() {
        let corners = t.map(|i| p[i as usize]);
        let Some(c) = half_cotangents(corners) else {
            continue;
        };
        let [a, b, cc] = corners.map(v3);
        let l2 = [
            (cc - b).length_squared(),
            (a - cc).length_squared(),
            (b - a).length_squared(),
        ];
        let area = 0.5 * (b - a).cross(cc - a).length();
        // cot θ_i < 0 ⇔ θ_i obtuse.
        let obtuse = (0..3).find(|&i| c[i] < 0.0);
        let share = match obtuse {
            Some(o) => {
                let mut s = [0.25 * area; 3];
                s[o] = 0.5 * area;
                s
            }
            None => {
                // ⅛ (ℓ_ij² cot θ_k + ℓ_ik² cot θ_j) = ¼ (ℓ_ij² ·½cot θ_k + ℓ_ik² ·½cot θ_j);
                // the side opposite corner k is ℓ_ij.
                let mut s = [0.0; 3];
                for i in 0..3 {
                    let (j, k) = ((i + 1) % 3, (i + 2) % 3);
                    s[i] = 0.25 * (l2[k] * c[k] + l2[j] * c[j]);
                }
                s
            }
        };
        for i in 0..3 {
            mass[t[i] as usize] += share[i];
        }
    }
    mass
}

/// The `n × n` sparse diagonal matrix with diagonal `d` (e.g. a
/// [`mass_matrix`]).
pub fn diagonal_matrix(d: &[f64]) -> SparseMatrix {
    let n = d.len();
    let symbolic =
        SymbolicSparseColMat::new_checked(n, n, (0..=n).collect(), None, (0..n).collect());
    SparseColMat::new(symbolic, d.to_vec())
}
