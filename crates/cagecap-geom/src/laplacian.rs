//! Discrete Laplacians as faer sparse matrices (CSC, `usize` indices):
//! the uniform graph Laplacian, its row-normalized form used for cages
//! (book §2.3.1), the cotangent Laplacian and the mixed-Voronoi mass matrix
//! (Meyer et al. 2003).
//!
//! Every matrix is assembled directly in compressed-column form: column `j`
//! holds the rows of `j`'s neighbours and `j` itself, ascending, and the
//! diagonal is always stored (even when it is zero). The `Topology`-based
//! ones read that pattern off the sorted one-rings of a [`Topology`];
//! [`cotangent_laplacian`] builds it straight from the triangles.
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
use std::mem::MaybeUninit;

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
/// Built straight from the triangles, without a [`Topology`] or a hash
/// map. The columns are cut into contiguous ranges, one per rayon thread,
/// and each task works alone on its range: it counts the face corners in
/// its columns (each corner brings two sides), puts a diagonal slot at the
/// head of each column, then walks the faces in order and, for every face
/// with a corner in the range, computes the face's half-cotangents and
/// scatters the two sides `{i, j}` of each such corner `j` into column
/// `j` (counting sort, face order kept). Then, column by column, repeated
/// rows are merged (a per-vertex array remembers where each row's entry of
/// the current column is; its value is the sum of its sides in face
/// order), the few distinct rows are insertion-sorted, the diagonal is set
/// to the negated sum of the others in row order, and the column is moved
/// left to follow the previous one, so that the range ends up in final
/// compressed-column order; a last parallel pass copies each range to its
/// place in the output. Every off-diagonal value is the sum of its sides'
/// half-cotangents in face order (the same in column `i` and column `j`)
/// and every diagonal the negated sum of its column in row order, whatever
/// the ranges, so the matrix (pattern and every bit of every value) does
/// not depend on the thread count and is the same as
/// [`cotangent_laplacian_with`] on `Topology::new(mesh)`.
pub fn cotangent_laplacian(mesh: &TriMesh) -> SparseMatrix {
    let n = mesh.vertex_count();
    let triangles = mesh.triangles();
    let positions = mesh.positions();
    let parts = rayon::current_num_threads().clamp(1, n / 1024 + 1);
    let bounds: Vec<usize> = (0..=parts).map(|p| p * n / parts).collect();
    let ranges: Vec<ColumnRows> = (0..parts)
        .into_par_iter()
        .map(|p| ColumnRows::new(triangles, positions, bounds[p], bounds[p + 1]))
        .collect();
    let nnz: usize = ranges.iter().map(|r| r.nnz).sum();
    let mut col_ptr = vec![0usize; n + 1];
    let mut row_idx: Vec<usize> = Vec::with_capacity(nnz);
    let mut values: Vec<f64> = Vec::with_capacity(nnz);
    {
        // Each range's slice of the output.
        let mut pieces = Vec::with_capacity(parts);
        let mut ptr_rest = &mut col_ptr[1..];
        let mut rows_rest = &mut row_idx.spare_capacity_mut()[..nnz];
        let mut vals_rest = &mut values.spare_capacity_mut()[..nnz];
        let mut base = 0;
        for range in &ranges {
            let (ptr, pr) = ptr_rest.split_at_mut(range.ends.len());
            let (rows, rr) = rows_rest.split_at_mut(range.nnz);
            let (vals, vr) = vals_rest.split_at_mut(range.nnz);
            pieces.push((range, base, ptr, rows, vals));
            (ptr_rest, rows_rest, vals_rest) = (pr, rr, vr);
            base += range.nnz;
        }
        pieces
            .into_par_iter()
            .for_each(|(range, base, ptr, rows, vals)| range.write(base, ptr, rows, vals));
    }
    // SAFETY: `ColumnRows::write` wrote every slot of its slice (it asserts
    // that the slice has its range's length and fills it), and the slices
    // of the ranges tile `0..nnz`.
    unsafe {
        row_idx.set_len(nnz);
        values.set_len(nnz);
    }
    // The pattern is valid by construction (column ends ascending, rows of
    // each column strictly ascending and below n); debug builds check it.
    let symbolic = if cfg!(debug_assertions) {
        SymbolicSparseColMat::new_checked(n, n, col_ptr, None, row_idx)
    } else {
        // SAFETY: see above; `row_idx` holds `col_ptr[n]` entries.
        unsafe { SymbolicSparseColMat::new_unchecked(n, n, col_ptr, None, row_idx) }
    };
    SparseColMat::new(symbolic, values)
}

/// The columns `c0..c1` of a mesh's cotangent Laplacian, one after the
/// other (see [`cotangent_laplacian`]), with `u32` rows.
struct ColumnRows {
    /// Each column's end in `rows` / `vals`.
    ends: Vec<usize>,
    /// The columns' rows, ascending in each column, then scratch.
    rows: Vec<u32>,
    /// The columns' values, then scratch.
    vals: Vec<f64>,
    /// Stored entries of the range's columns, diagonals included: the
    /// first `nnz` of `rows` and `vals`.
    nnz: usize,
}

impl ColumnRows {
    fn new(triangles: &[[u32; 3]], positions: &[[f64; 3]], c0: usize, c1: usize) -> ColumnRows {
        let n = positions.len();
        let width = c1 - c0;
        // Column of the range of vertex v, or ≥ width when v is outside it.
        let local = |v: u32| (v as usize).wrapping_sub(c0);
        // Room for the diagonal and two sides per face corner: an upper
        // bound on each column's entries.
        let mut start = vec![0usize; width + 1];
        for t in triangles {
            for &v in t {
                if let Some(s) = start.get_mut(local(v).wrapping_add(1)) {
                    *s += 2;
                }
            }
        }
        for c in 0..width {
            start[c + 1] += start[c] + 1;
        }
        // Each column: its diagonal (value set last), then its sides in face
        // order, as row and half-cotangent.
        let total = start[width];
        let mut rows: Vec<u32> = Vec::with_capacity(total);
        let mut vals: Vec<f64> = Vec::with_capacity(total);
        let mut fill: Vec<usize> = start[..width].iter().map(|&s| s + 1).collect();
        {
            let (rows, vals) = (
                &mut rows.spare_capacity_mut()[..total],
                &mut vals.spare_capacity_mut()[..total],
            );
            for (c, &s) in start[..width].iter().enumerate() {
                rows[s].write((c0 + c) as u32);
                vals[s].write(0.0);
            }
            for t in triangles {
                let c = t.map(local);
                let inside = c.map(|c| c < width);
                if !(inside[0] | inside[1] | inside[2]) {
                    continue;
                }
                // ½ cot of each corner, i.e. of the side opposite it.
                let w = half_cotangents(t.map(|i| positions[i as usize])).unwrap_or([0.0; 3]);
                // Corner i's sides: the one opposite corner k joins i and j,
                // the one opposite j joins k and i.
                for (i, j, k) in [(0, 1, 2), (1, 2, 0), (2, 0, 1)] {
                    if inside[i] {
                        let f = &mut fill[c[i]];
                        let (r, v) = (&mut rows[*f..*f + 2], &mut vals[*f..*f + 2]);
                        r[0].write(t[j]);
                        v[0].write(w[k]);
                        r[1].write(t[k]);
                        v[1].write(w[j]);
                        *f += 2;
                    }
                }
            }
        }
        // Every column got its diagonal and the two sides of each of its
        // corners counted above, so every slot of 0..total was written.
        assert!(fill.iter().zip(&start[1..]).all(|(f, e)| f == e));
        // SAFETY: all `total` slots are initialized (just asserted).
        unsafe {
            rows.set_len(total);
            vals.set_len(total);
        }
        // Each column's distinct rows (the diagonal first, so that sides
        // with equal ends, all of degenerate faces, fold into it), their
        // values summed in face order, moved left to follow the previous
        // column (never past a slot still to be read) and sorted.
        let mut ends = Vec::with_capacity(width);
        // One past the slot of each row's entry, the last time it was seen:
        // in the current column when above `out` (earlier columns end at or
        // below it).
        let mut seen = vec![0usize; n];
        let mut out = 0;
        for c in 0..width {
            let mut m = 0;
            let end = start[c + 1];
            let (rows, vals) = (&mut rows[..end], &mut vals[..end]);
            for k in start[c]..end {
                let (row, x) = (rows[k], vals[k]);
                let q = row as usize;
                if seen[q] > out {
                    vals[seen[q] - 1] += x;
                } else {
                    seen[q] = out + m + 1;
                    rows[out + m] = row;
                    // From 0.0, as the topology path's sums.
                    vals[out + m] = 0.0 + x;
                    m += 1;
                }
            }
            let (r, v) = (&mut rows[out..out + m], &mut vals[out..out + m]);
            // Insertion sort of the (few) distinct rows.
            for k in 1..m {
                let (row, x) = (r[k], v[k]);
                let mut p = k;
                while p > 0 && r[p - 1] > row {
                    r[p] = r[p - 1];
                    v[p] = v[p - 1];
                    p -= 1;
                }
                r[p] = row;
                v[p] = x;
            }
            // The diagonal: the negated sum of the others in row order.
            let d = r.partition_point(|&i| i < (c0 + c) as u32);
            let sum = v[d + 1..]
                .iter()
                .fold(v[..d].iter().fold(0.0, |a, &b| a + b), |a, &b| a + b);
            v[d] = -sum;
            out += m;
            ends.push(out);
        }
        ColumnRows {
            ends,
            rows,
            vals,
            nnz: out,
        }
    }

    /// Writes the range's columns to `rows` and `vals` (exactly `self.nnz`
    /// slots) and their ends, offset by `base`, to `ptr`.
    fn write(
        &self,
        base: usize,
        ptr: &mut [usize],
        rows: &mut [MaybeUninit<usize>],
        vals: &mut [MaybeUninit<f64>],
    ) {
        assert!(rows.len() == self.nnz && vals.len() == self.nnz);
        for (o, &i) in rows.iter_mut().zip(&self.rows[..self.nnz]) {
            o.write(i as usize);
        }
        for (o, &x) in vals.iter_mut().zip(&self.vals[..self.nnz]) {
            o.write(x);
        }
        for (p, &e) in ptr.iter_mut().zip(&self.ends) {
            *p = base + e;
        }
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
