//! Watertight isosurfaces of scalar fields sampled on a regular grid.
//!
//! [`extract_isosurface`] is marching tetrahedra (Doi & Koide 1991) over the
//! Freudenthal (Kuhn) triangulation of the cubic lattice: each cell is split
//! into six tetrahedra around its main diagonal, which tile space without
//! cracks, and the surface is the zero set of the piecewise-linear
//! interpolant of `value − iso` over that triangulation. Samples equal to
//! `iso` count as outside, so no surface vertex sits on a sample and every
//! crossing lies strictly inside a lattice edge.
//!
//! Guarantee: when every sample on the grid's border is outside (`≥ iso`),
//! the result is a closed, 2-manifold, consistently outward-oriented
//! triangle mesh (normals point towards larger values). This is what the
//! visual hull, the automatic cage and the synthetic performer build on.
//! Marching cubes' ambiguous cases, which can tear or pinch a surface, do
//! not arise: a PL level set of a triangulation is always a manifold.

use crate::{Error, Result, TriMesh};
use rayon::prelude::*;
use std::collections::HashMap;

/// Samples of a scalar field at the nodes of a regular grid with cubic cells.
///
/// Node `(i, j, k)` sits at `origin + spacing·(i, j, k)` and its value is
/// `values[i + dims[0]·(j + dims[1]·k)]` (x fastest).
#[derive(Debug, Clone, PartialEq)]
pub struct ScalarGrid {
    pub origin: [f64; 3],
    pub spacing: f64,
    pub dims: [usize; 3],
    pub values: Vec<f64>,
}

impl ScalarGrid {
    /// Samples `f` at every node, in parallel (deterministic: each value
    /// depends only on its node).
    pub fn from_fn(
        origin: [f64; 3],
        spacing: f64,
        dims: [usize; 3],
        f: impl Fn([f64; 3]) -> f64 + Sync,
    ) -> Self {
        let [nx, ny, nz] = dims;
        let mut values = vec![0.0; nx * ny * nz];
        values
            .par_chunks_mut((nx * ny).max(1))
            .enumerate()
            .for_each(|(k, slab)| {
                for j in 0..ny {
                    for i in 0..nx {
                        slab[i + nx * j] = f([
                            origin[0] + spacing * i as f64,
                            origin[1] + spacing * j as f64,
                            origin[2] + spacing * k as f64,
                        ]);
                    }
                }
            });
        ScalarGrid {
            origin,
            spacing,
            dims,
            values,
        }
    }

    /// Linear index of node `(i, j, k)`.
    #[inline]
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.dims[0] * (j + self.dims[1] * k)
    }

    /// Position of node `(i, j, k)`.
    #[inline]
    pub fn node(&self, i: usize, j: usize, k: usize) -> [f64; 3] {
        [
            self.origin[0] + self.spacing * i as f64,
            self.origin[1] + self.spacing * j as f64,
            self.origin[2] + self.spacing * k as f64,
        ]
    }

    fn check(&self) -> Result<()> {
        let [nx, ny, nz] = self.dims;
        if nx < 2 || ny < 2 || nz < 2 {
            return Err(Error::Invalid(format!(
                "isosurface grid {nx}×{ny}×{nz} needs at least 2 nodes along each axis"
            )));
        }
        let n = nx.checked_mul(ny).and_then(|v| v.checked_mul(nz));
        if n != Some(self.values.len()) {
            return Err(Error::Invalid(format!(
                "isosurface grid {nx}×{ny}×{nz} has {} values",
                self.values.len()
            )));
        }
        if n.unwrap() > u32::MAX as usize {
            return Err(Error::Invalid(
                "isosurface grid has more than 2³² nodes".into(),
            ));
        }
        if !(self.spacing.is_finite() && self.spacing > 0.0)
            || !self.origin.iter().all(|c| c.is_finite())
        {
            return Err(Error::Invalid(
                "isosurface grid needs a finite origin and a positive spacing".into(),
            ));
        }
        if let Some(i) = self.values.iter().position(|v| v.is_nan()) {
            return Err(Error::Invalid(format!("isosurface grid value {i} is NaN")));
        }
        Ok(())
    }
}

/// The six Freudenthal tetrahedra of a cell, as corner codes (bit 0 = +x,
/// bit 1 = +y, bit 2 = +z), all sharing the diagonal from corner 0 to 7.
const TETS: [[u8; 4]; 6] = [
    [0, 1, 3, 7],
    [0, 1, 5, 7],
    [0, 2, 3, 7],
    [0, 2, 6, 7],
    [0, 4, 5, 7],
    [0, 4, 6, 7],
];

/// Extracts the surface `value = iso` of `grid` (`value < iso` is inside).
///
/// Returns a closed, 2-manifold, outward-oriented mesh whenever the border
/// samples are all `≥ iso` (see the module docs); an empty mesh when nothing
/// is inside. Deterministic regardless of the thread count.
pub fn extract_isosurface(grid: &ScalarGrid, iso: f64) -> Result<TriMesh> {
    grid.check()?;
    if !iso.is_finite() {
        return Err(Error::Invalid(format!(
            "isosurface level {iso} is not finite"
        )));
    }
    let [nx, ny, nz] = grid.dims;
    let v = &grid.values;
    let inside = |idx: usize| v[idx] < iso;
    // Per z-slab of cells, triangles as triples of lattice-edge keys
    // (lo node << 32 | hi node), in a fixed order.
    let slabs: Vec<Vec<[u64; 3]>> = (0..nz - 1)
        .into_par_iter()
        .map(|k| {
            let mut tris = Vec::new();
            let mut corner = [0usize; 8];
            for j in 0..ny - 1 {
                for i in 0..nx - 1 {
                    let mut n_in = 0;
                    for (c, slot) in corner.iter_mut().enumerate() {
                        *slot = grid.index(i + (c & 1), j + ((c >> 1) & 1), k + ((c >> 2) & 1));
                        n_in += inside(*slot) as usize;
                    }
                    if n_in == 0 || n_in == 8 {
                        continue;
                    }
                    for tet in &TETS {
                        polygonize_tet(tet.map(|c| corner[c as usize]), &inside, grid, &mut tris);
                    }
                }
            }
            tris
        })
        .collect();

    // Weld: number the crossing edges in order of first use.
    let total: usize = slabs.iter().map(Vec::len).sum();
    let mut ids: HashMap<u64, u32> = HashMap::with_capacity(total);
    let mut positions: Vec<[f64; 3]> = Vec::with_capacity(total / 2 + 16);
    let mut triangles: Vec<[u32; 3]> = Vec::with_capacity(total);
    for tri in slabs.iter().flatten() {
        let t = tri.map(|key| {
            *ids.entry(key).or_insert_with(|| {
                positions.push(crossing(grid, iso, key));
                (positions.len() - 1) as u32
            })
        });
        triangles.push(t);
    }
    TriMesh::new(positions, triangles)
}

#[inline]
fn edge_key(a: usize, b: usize) -> u64 {
    let (lo, hi) = if a < b { (a, b) } else { (b, a) };
    ((lo as u64) << 32) | hi as u64
}

fn node_of(grid: &ScalarGrid, idx: usize) -> [f64; 3] {
    let [nx, ny, _] = grid.dims;
    grid.node(idx % nx, (idx / nx) % ny, idx / (nx * ny))
}

/// The point where the linear interpolant crosses `iso` on the edge `key`.
fn crossing(grid: &ScalarGrid, iso: f64, key: u64) -> [f64; 3] {
    let (a, b) = ((key >> 32) as usize, (key & 0xffff_ffff) as usize);
    let (va, vb) = (grid.values[a], grid.values[b]);
    // One end is < iso and the other ≥ iso, so va ≠ vb and t ∈ (0, 1].
    let t = ((iso - va) / (vb - va)).clamp(1e-9, 1.0 - 1e-9);
    let (pa, pb) = (node_of(grid, a), node_of(grid, b));
    std::array::from_fn(|c| pa[c] + t * (pb[c] - pa[c]))
}

fn polygonize_tet(
    t: [usize; 4],
    inside: &impl Fn(usize) -> bool,
    grid: &ScalarGrid,
    out: &mut Vec<[u64; 3]>,
) {
    let (mut ins, mut outs) = ([0usize; 4], [0usize; 4]);
    let (mut ni, mut no) = (0, 0);
    for &n in &t {
        if inside(n) {
            ins[ni] = n;
            ni += 1;
        } else {
            outs[no] = n;
            no += 1;
        }
    }
    let p = |n: usize| node_of(grid, n);
    match ni {
        1 | 3 => {
            // One vertex apart from the others: a triangle around it.
            let (apex, others, apex_inside) = if ni == 1 {
                (ins[0], [outs[0], outs[1], outs[2]], true)
            } else {
                (outs[0], [ins[0], ins[1], ins[2]], false)
            };
            let mut tri = others.map(|o| edge_key(apex, o));
            // Outward = away from the inside vertex (towards larger values).
            let q = others.map(&p);
            let n = normal(q);
            let c = centroid(&q);
            let a = p(apex);
            let towards_apex = dot(n, sub(a, c)) > 0.0;
            if towards_apex == apex_inside {
                tri.swap(1, 2);
            }
            out.push(tri);
        }
        2 => {
            let [i0, i1] = [ins[0], ins[1]];
            let [o0, o1] = [outs[0], outs[1]];
            // The quad i0o0 – i0o1 – i1o1 – i1o0 is a cycle around the tet.
            let quad = [
                edge_key(i0, o0),
                edge_key(i0, o1),
                edge_key(i1, o1),
                edge_key(i1, o0),
            ];
            let mid = |a: usize, b: usize| {
                let (pa, pb) = (p(a), p(b));
                std::array::from_fn(|c| 0.5 * (pa[c] + pb[c]))
            };
            let q = [mid(i0, o0), mid(i0, o1), mid(i1, o1), mid(i1, o0)];
            let n = add(normal([q[0], q[1], q[2]]), normal([q[0], q[2], q[3]]));
            let dir = sub(mid(o0, o1), mid(i0, i1));
            let (a, b, c, d) = if dot(n, dir) > 0.0 {
                (quad[0], quad[1], quad[2], quad[3])
            } else {
                (quad[0], quad[3], quad[2], quad[1])
            };
            out.push([a, b, c]);
            out.push([a, c, d]);
        }
        _ => {}
    }
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn normal(q: [[f64; 3]; 3]) -> [f64; 3] {
    let (u, v) = (sub(q[1], q[0]), sub(q[2], q[0]));
    [
        u[1] * v[2] - u[2] * v[1],
        u[2] * v[0] - u[0] * v[2],
        u[0] * v[1] - u[1] * v[0],
    ]
}
fn centroid(q: &[[f64; 3]; 3]) -> [f64; 3] {
    std::array::from_fn(|c| (q[0][c] + q[1][c] + q[2][c]) / 3.0)
}
