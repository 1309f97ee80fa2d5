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
/// Built straight from the triangles, without a [`Topology`]: the 6 directed
/// sides of every face are bucketed by column (a counting sort), each
/// column's entries sorted by `(row, side)` so that equal rows are adjacent
/// and in face order, and every stored entry is the sum of its sides'
/// half-cotangents in face order. The half-cotangents and the columns (in
/// fixed blocks of 1024) are computed in parallel (rayon); the result does
/// not depend on the thread count. The matrix (pattern and every bit of every
/// value) is the same as [`cotangent_laplacian_with`] on `Topology::new(mesh)`.
pub fn cotangent_laplacian(mesh: &TriMesh) -> SparseMatrix {
    let n = mesh.vertex_count();
    let triangles = mesh.triangles();
    let positions = mesh.positions();
    // ½ cot of each corner, i.e. of the side opposite it; 0 when degenerate.
    let half_cot: Vec<[f64; 3]> = triangles
        .par_iter()
        .with_min_len(2048)
        .map(|t| half_cotangents(t.map(|i| positions[i as usize])).unwrap_or([0.0; 3]))
        .collect();
    // Side s = 3f + i joins corners i+1 and i+2 of face f; it is stored at
    // (row a, column b) and (row b, column a). Key: row << 32 | s.
    let side = |t: &[u32; 3], i: usize| (t[(i + 1) % 3], t[(i + 2) % 3]);
    let mut start = vec![0usize; n + 1];
    for t in triangles {
        for i in 0..3 {
            let (a, b) = side(t, i);
            if a != b {
                start[a as usize + 1] += 1;
                start[b as usize + 1] += 1;
            }
        }
    }
    for v in 0..n {
        start[v + 1] += start[v];
    }
    let mut keys = vec![0u64; start[n]];
    let mut fill = start.clone();
    for (f, t) in triangles.iter().enumerate() {
        for i in 0..3 {
            let (a, b) = side(t, i);
            if a != b {
                let s = (3 * f + i) as u64;
                keys[fill[b as usize]] = (a as u64) << 32 | s;
                fill[b as usize] += 1;
                keys[fill[a as usize]] = (b as u64) << 32 | s;
                fill[a as usize] += 1;
            }
        }
    }
    drop(fill);
    // Columns in fixed blocks (independent of the thread count), each block
    // sorted and summed in parallel into its own buffers, then concatenated.
    const BLOCK: usize = 1024;
    let mut blocks: Vec<(usize, &mut [u64])> = Vec::with_capacity(n / BLOCK + 1);
    let mut rest: &mut [u64] = &mut keys;
    for j0 in (0..n).step_by(BLOCK) {
        let j1 = (j0 + BLOCK).min(n);
        let (head, tail) = rest.split_at_mut(start[j1] - start[j0]);
        blocks.push((j0, head));
        rest = tail;
    }
    let built: Vec<(Vec<usize>, Vec<usize>, Vec<f64>)> = blocks
        .into_par_iter()
        .map(|(j0, block_keys)| {
            let j1 = (j0 + BLOCK).min(n);
            let base = start[j0];
            let mut counts = Vec::with_capacity(j1 - j0);
            let mut rows = Vec::with_capacity(block_keys.len() / 2 + (j1 - j0));
            let mut values = Vec::with_capacity(block_keys.len() / 2 + (j1 - j0));
            for j in j0..j1 {
                let column = &mut block_keys[start[j] - base..start[j + 1] - base];
                column.sort_unstable();
                let first = rows.len();
                let mut diag_slot = None;
                let mut sum = 0.0;
                let mut k = 0;
                while k < column.len() {
                    let row = (column[k] >> 32) as usize;
                    if diag_slot.is_none() && row > j {
                        diag_slot = Some(values.len());
                        rows.push(j);
                        values.push(0.0);
                    }
                    let mut v = 0.0;
                    while k < column.len() && (column[k] >> 32) as usize == row {
                        let s = (column[k] & 0xffff_ffff) as usize;
                        v += half_cot[s / 3][s % 3];
                        k += 1;
                    }
                    sum += v;
                    rows.push(row);
                    values.push(v);
                }
                let slot = match diag_slot {
                    Some(s) => s,
                    None => {
                        rows.push(j);
                        values.push(0.0);
                        values.len() - 1
                    }
                };
                values[slot] = -sum;
                counts.push(rows.len() - first);
            }
            (counts, rows, values)
        })
        .collect();
    let nnz: usize = built.iter().map(|b| b.1.len()).sum();
    let mut col_ptr = Vec::with_capacity(n + 1);
    let mut row_idx = Vec::with_capacity(nnz);
    let mut values = Vec::with_capacity(nnz);
    col_ptr.push(0usize);
    for (counts, rows, vals) in built {
        for c in counts {
            col_ptr.push(col_ptr.last().unwrap() + c);
        }
        row_idx.extend_from_slice(&rows);
        values.extend_from_slice(&vals);
    }
    let symbolic = SymbolicSparseColMat::new_checked(n, n, col_ptr, None, row_idx);
    SparseColMat::new(symbolic, values)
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
