//! Harmonic, biharmonic and bounded biharmonic coordinates on a regular
//! grid, for all cage vertices at once.
//!
//! ## Grid
//! Cubic cells, `resolution` nodes along the cage's longest axis plus a
//! border. The cage's crossings of every grid line along each axis are
//! computed exactly by scanlines (a watertight edge-function rule decides
//! lines through edges and vertices), with the face and the barycentric
//! coordinates of each crossing; a node is inside when the winding number
//! along its x line is positive.
//!
//! ## Harmonic (Joshi et al. 2007; Savoye 2014 §3.3.2)
//! `Δ w_j = 0` inside, `w_j = φ_j` (the piecewise-linear hat function of
//! cage vertex `j`) on the cage. Inside nodes are the unknowns. Along each
//! axis a node is either connected to its neighbour or, when the cage
//! crosses the edge between them at `θ·h`, takes the boundary value there,
//! `φ_j` at that exact cage point, through the ghost value extrapolated
//! linearly (Gibou et al. 2002): per side `u₀ − u_n` or `(u₀ − φ_j)/θ`. This
//! operator is symmetric, an M-matrix (so `0 ≤ w_j ≤ 1` and `Σ_j w_j = 1`
//! exactly for the exact discrete solution) and exact for linear functions:
//! with `Σ_j φ_j c_j = x` on the cage, `Σ_j w_j c_j = x` at every node. The
//! remaining error is the `O(h²)` distance to the continuous harmonic
//! functions, not linear precision. It is solved by
//! `cagecap_solve::multigrid` (matrix-free V-cycles, 16 cage vertices per
//! block, blocks in parallel). The cycles are one linear map for all
//! right-hand sides, so the count is decided on the combinations whose
//! exact solution is known, the constant (partition of unity) and x, y, z
//! (linear precision): [`GridOptions::tolerance`] bounds both errors at
//! every node, and [`GridReport`] gives the values reached.
//!
//! Points are interpolated trilinearly from their cell's corners, except
//! that a corner across the cage from the point is replaced by the point
//! where the segment to it crosses the cage (value `φ_j` there, weight
//! `λ/t`, renormalized), which keeps the weights non-negative and linear
//! precision exact. The same crossings decide, exactly, that every point is
//! inside the cage.
//!
//! ## Biharmonic (Savoye 2014 §4.3.4)
//! Minimize the bi-Laplacian energy `∫ (Δ w_j)²` with `w_j = φ_j` on the
//! cage. With that Dirichlet condition alone the minimizer is the harmonic
//! function (the energy's natural boundary condition is `Δ w = 0`, so
//! `Δ w` is harmonic and zero on the boundary): discretized with the
//! square embedded-boundary Laplacian `A` above, `‖A w − b‖²` is minimized
//! by `A w = b`, the harmonic coordinates again. Biharmonic coordinates
//! that differ from harmonic ones need a second boundary condition; the
//! one here also keeps linear precision: the normal derivative of the mean
//! value coordinates (which equal `φ_j` on the cage and reproduce linear
//! functions everywhere, outside too). Discretely, the energy
//! `E(w) = ‖K w − d‖²` has one row per inside node, the embedded-boundary
//! Laplacian with the exact crossing values, and one row per outside node
//! next to an inside one, the 7-point Laplacian across the cage of the
//! function that is `w` inside and MVC outside (MVC at the outside node
//! and its outside neighbours: the squared stencil with a second layer of
//! boundary data). Rows weigh one cell each (uniform grid). Every row
//! vanishes on linear functions with linear data, so `Σ_j w_j c_j = x` and
//! `Σ_j w_j = 1` hold at every node up to the solver's tolerance; the
//! rows at outside nodes glue `w` to MVC with a continuous gradient. Only
//! outside rows and the MVC band (two node layers) are added to the
//! harmonic operator: no MVC value is used as a Dirichlet value.
//!
//! The normal equations `KᵀK w = Kᵀ d` are solved matrix-free for
//! [`LANES`] cage vertices at a time (blocks in parallel) by conjugate
//! gradients preconditioned with two V-cycles of the harmonic multigrid
//! (`A⁻² ≈ (KᵀK)⁻¹`), to the relative residual
//! [`GridOptions::tolerance`]. Two facts order them against harmonic
//! coordinates on the same grid: the harmonic ones have the smaller
//! discrete Dirichlet energy, the biharmonic ones the smaller `E`.
//! Interpolation at the points is the harmonic one.
//!
//! ## Bounded biharmonic weights (Jacobson et al. 2011)
//! The same energy per cage vertex with `0 ≤ w_j ≤ 1` at every node, by a
//! primal–dual active-set method (a bound enters the active set when the
//! iterate crosses it and leaves when the energy's gradient points inward;
//! each round an equality-constrained CG solve on the free nodes, at most
//! 12 rounds); partition of unity is not a constraint, the weights are
//! normalized afterwards as in the paper.

use crate::cage::{Cage, v3};
use crate::weights::DenseWeights;
use crate::{Error, Result};
use cagecap_solve::multigrid::{Block, GridOperator, LANES, MIN_CUT, Multigrid};
use glam::DVec3;

const ZERO: Block = [0.0; LANES];
use rayon::prelude::*;

/// Parameters of [`harmonic_coordinates`], [`biharmonic_coordinates`] and
/// [`bounded_biharmonic_weights`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridOptions {
    /// Grid nodes along the cage's longest axis (cubic cells), 16 to 512.
    pub resolution: usize,
    /// When the solve stops. Harmonic: the V-cycles stop once, at every
    /// grid node, the partition of unity `|Σ_j w_j − 1|` and the linear
    /// precision `‖Σ_j w_j c_j − x‖ / diag` (cage bounding-box diagonal) are
    /// both within it (the cycles are the same linear map for every cage
    /// vertex, so these sums are exactly the solves of the constant and the
    /// coordinates; see the module docs). Biharmonic and bounded: relative
    /// residual `‖Kᵀd − KᵀK w‖ / ‖Kᵀd‖` of CG on the normal equations, per
    /// cage vertex (per active-set round when bounded).
    pub tolerance: f64,
    /// Limit on V-cycles (harmonic) or CG iterations per solve (biharmonic,
    /// bounded).
    pub max_iterations: usize,
}

impl Default for GridOptions {
    fn default() -> Self {
        GridOptions {
            resolution: 64,
            tolerance: 1e-6,
            max_iterations: 500,
        }
    }
}

/// How the grid solve went.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridReport {
    /// Grid dimensions (nodes per axis).
    pub dims: [usize; 3],
    /// Grid spacing.
    pub spacing: f64,
    /// Inside (unknown) nodes.
    pub unknowns: usize,
    /// V-cycles (harmonic); CG iterations of the slowest block of 16 cage
    /// vertices (biharmonic), summed over the active-set rounds (bounded).
    pub iterations: usize,
    /// Largest relative residual `‖b − A w_j‖ / ‖b‖` over the cage vertices
    /// at the end (for biharmonic and bounded weights, of the normal
    /// equations `KᵀK w = Kᵀ d`).
    pub residual: f64,
    /// Harmonic: largest `|Σ_j w_j − 1|` over the grid nodes when the cycles
    /// stopped (before the final clamp and renormalization); biharmonic and
    /// bounded: the same over the solved node values (before the rows at
    /// the points are normalized).
    pub partition_error: f64,
    /// Harmonic: largest `‖Σ_j w_j c_j − x‖` over the grid nodes when the
    /// cycles stopped, relative to the cage's bounding-box diagonal;
    /// biharmonic and bounded: the same over the solved node values.
    pub linear_error: f64,
}

/// Border nodes around the cage's bounding box.
const PAD: usize = 3;

pub(crate) struct Grid {
    pub(crate) origin: DVec3,
    pub(crate) h: f64,
    pub(crate) dims: [usize; 3],
    pub(crate) inside: Vec<bool>,
    /// Per axis `a`, the cage's crossings of every grid line along `a`,
    /// sorted by the coordinate along `a`; line `(ib, ic)` over the other two
    /// axes `b = a+1`, `c = a+2` (mod 3) is entry `ib + dims[b]·ic`.
    pub(crate) lines: [Vec<Vec<Crossing>>; 3],
}

/// Where a grid line crosses the cage.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Crossing {
    /// Coordinate along the line's axis.
    t: f64,
    /// +1 entering the cage (going up the axis), −1 leaving it.
    sign: i32,
    /// The face's corners and the crossing's barycentric coordinates in them.
    verts: [u32; 3],
    bary: [f64; 3],
}

impl Grid {
    pub(crate) fn idx(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.dims[0] * (j + self.dims[1] * k)
    }
    pub(crate) fn node(&self, id: usize) -> DVec3 {
        let i = id % self.dims[0];
        let j = (id / self.dims[0]) % self.dims[1];
        let k = id / (self.dims[0] * self.dims[1]);
        self.origin + DVec3::new(i as f64, j as f64, k as f64) * self.h
    }
}

/// The crossings of the cage with every grid line along `axis`: exact
/// scanline intersection with a watertight edge-function rule (an edge
/// shared by two faces belongs to exactly one of them), so each line meets a
/// closed cage an even number of times and the winding number along it is
/// exact.
fn scanlines(
    cage: &Cage,
    origin: DVec3,
    h: f64,
    dims: [usize; 3],
    axis: usize,
) -> Vec<Vec<Crossing>> {
    let (a, b, c) = (axis, (axis + 1) % 3, (axis + 2) % 3);
    let (nb, nc) = (dims[b], dims[c]);
    let pos = cage.positions();
    let mut rows: Vec<Vec<Crossing>> = vec![Vec::new(); nb * nc];
    for t in cage.triangles() {
        let [q0, q1, q2] = t.map(|i| v3(pos[i as usize]));
        let area = (q1[b] - q0[b]) * (q2[c] - q0[c]) - (q1[c] - q0[c]) * (q2[b] - q0[b]);
        if area == 0.0 {
            continue;
        }
        // The outward normal's `a` component is the (b, c) area: > 0 exits.
        let sign = if area > 0.0 { -1 } else { 1 };
        let (p, verts) = if area > 0.0 {
            ([q0, q1, q2], *t)
        } else {
            ([q0, q2, q1], [t[0], t[2], t[1]])
        };
        let lo = |x: usize, o: f64| {
            (((p[0][x].min(p[1][x]).min(p[2][x]) - o) / h)
                .ceil()
                .max(0.0)) as usize
        };
        let hi = |x: usize, o: f64, n: usize| {
            ((((p[0][x].max(p[1][x]).max(p[2][x]) - o) / h).floor()).max(-1.0) as i64)
                .min(n as i64 - 1)
        };
        let (jlo, jhi) = (lo(b, origin[b]), hi(b, origin[b], nb));
        let (klo, khi) = (lo(c, origin[c]), hi(c, origin[c], nc));
        let area = area.abs();
        for k in klo as i64..=khi {
            for j in jlo as i64..=jhi {
                let y = origin[b] + j as f64 * h;
                let z = origin[c] + k as f64 * h;
                let e = |p: DVec3, q: DVec3| -> Option<f64> {
                    let v = (q[b] - p[b]) * (z - p[c]) - (q[c] - p[c]) * (y - p[b]);
                    let (dy, dz) = (q[b] - p[b], q[c] - p[c]);
                    let top_left = dy < 0.0 || (dy == 0.0 && dz > 0.0);
                    (v > 0.0 || (v == 0.0 && top_left)).then_some(v)
                };
                let (Some(w0), Some(w1), Some(w2)) = (e(p[1], p[2]), e(p[2], p[0]), e(p[0], p[1]))
                else {
                    continue;
                };
                let bary = [w0 / area, w1 / area, w2 / area];
                let t = bary[0] * p[0][a] + bary[1] * p[1][a] + bary[2] * p[2][a];
                rows[j as usize + nb * k as usize].push(Crossing {
                    t,
                    sign,
                    verts,
                    bary,
                });
            }
        }
    }
    rows.par_iter_mut()
        .for_each(|r| r.sort_by(|x, y| x.t.total_cmp(&y.t)));
    rows
}

pub(crate) fn build_grid(cage: &Cage, resolution: usize) -> Result<Grid> {
    if !(16..=512).contains(&resolution) {
        return Err(Error::Invalid(format!(
            "grid resolution {resolution} is out of range (16 to 512)"
        )));
    }
    let (lo, hi) = cagecap_geom::geometry::bounding_box(cage.positions());
    let (lo, hi) = (v3(lo), v3(hi));
    let ext = hi - lo;
    let h = ext.max_element() / (resolution - 1) as f64;
    // Half a cell off the bounding box, so no node lies on the cage's
    // extreme faces.
    let origin = lo - DVec3::splat((PAD as f64 - 0.5) * h);
    let dims = [0, 1, 2].map(|a| (ext[a] / h).ceil() as usize + 2 * PAD);
    let total = dims[0] * dims[1] * dims[2];
    let lines = [0, 1, 2].map(|a| scanlines(cage, origin, h, dims, a));
    // Inside: positive winding number along x, counting the crossings
    // strictly before each node.
    let nx = dims[0];
    let mut inside = vec![false; total];
    inside
        .par_chunks_mut(nx)
        .zip(lines[0].par_iter())
        .for_each(|(line, cr)| {
            let mut w = 0;
            let mut c = 0;
            for (i, cell) in line.iter_mut().enumerate() {
                let x = origin.x + i as f64 * h;
                while c < cr.len() && cr[c].t < x {
                    w += cr[c].sign;
                    c += 1;
                }
                *cell = w > 0;
            }
        });
    Ok(Grid {
        origin,
        h,
        dims,
        inside,
        lines,
    })
}

fn clamp_row(row: &mut [f64]) {
    for v in row.iter_mut() {
        *v = v.max(0.0);
    }
    let s: f64 = row.iter().sum();
    if s > 0.0 {
        for v in row.iter_mut() {
            *v /= s;
        }
    }
}

/// A cut side of an unknown node: the boundary at `theta` of a cell, on
/// the cage face `verts` with barycentric coordinates `bary` (where the hat
/// functions are `φ_verts[i] = bary[i]`).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Cut {
    pub(crate) unknown: u32,
    pub(crate) theta: f32,
    pub(crate) verts: [u32; 3],
    pub(crate) bary: [f64; 3],
}

/// One term of a point's interpolation: a grid unknown's value, or the hat
/// functions at a point of the cage.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Term {
    Node(u32),
    Surface([u32; 3], [f64; 3]),
}

/// The embedded-boundary Laplacian of the cage's interior nodes (see the
/// module docs and `cagecap_solve::multigrid`), its cuts, and how many sides
/// needed the closest-point fallback.
pub(crate) fn harmonic_operator(
    grid: &Grid,
    bvh: &cagecap_geom::bvh::TriangleBvh,
    cage: &Cage,
) -> (GridOperator, Vec<Cut>, Vec<u32>) {
    let [nx, ny, _] = grid.dims;
    let h = grid.h;
    let mut index = vec![u32::MAX; grid.inside.len()];
    let mut nodes = Vec::new();
    for (id, &inside) in grid.inside.iter().enumerate() {
        if inside {
            index[id] = nodes.len() as u32;
            nodes.push(id);
        }
    }
    let tris = cage.triangles();
    let per_node: Vec<([f32; 6], Vec<Cut>)> = nodes
        .par_iter()
        .enumerate()
        .map(|(u, &id)| {
            let c = [id % nx, (id / nx) % ny, id / (nx * ny)];
            let mut sides = [0f32; 6];
            let mut cuts = Vec::new();
            for d in 0..6 {
                let (a, up) = (d / 2, d % 2 == 1);
                let (b, cc) = ((a + 1) % 3, (a + 2) % 3);
                let line = &grid.lines[a][c[b] + grid.dims[b] * c[cc]];
                // Node coordinates along the line, computed the same way for
                // a node and its neighbour (and for the classification), so
                // both see the same interval even when a crossing lies
                // exactly on a node.
                let at = |i: f64| grid.origin[a] + i * h;
                let s = at(c[a] as f64);
                // Crossings in [s, s + h) going up, [s − h, s) going down:
                // exactly those that change the winding number between the
                // node and its neighbour.
                let hit = if up {
                    let next = at(c[a] as f64 + 1.0);
                    let k = line.partition_point(|x| x.t < s);
                    line.get(k).filter(|x| x.t < next).map(|x| (x, x.t - s))
                } else {
                    let prev = at(c[a] as f64 - 1.0);
                    let k = line.partition_point(|x| x.t < s);
                    k.checked_sub(1)
                        .map(|k| &line[k])
                        .filter(|x| x.t >= prev)
                        .map(|x| (x, s - x.t))
                };
                let stride = [1, nx, nx * ny][a];
                let nb = if up { id + stride } else { id - stride };
                let theta_of = |dist: f64| ((dist / h) as f32).clamp(MIN_CUT, 1.0);
                match hit {
                    Some((x, dist)) => {
                        let theta = theta_of(dist);
                        sides[d] = theta;
                        cuts.push(Cut {
                            unknown: u as u32,
                            theta,
                            verts: x.verts,
                            bary: x.bary,
                        });
                    }
                    None if index[nb] != u32::MAX => {}
                    None => {
                        // The neighbour is outside but its line reports no
                        // crossing (a node within rounding of the cage):
                        // the hat functions at its closest cage point, at
                        // the neighbour.
                        let q = grid.node(nb).to_array();
                        let cp = bvh.closest_point(q).expect("cage BVH is not empty");
                        sides[d] = 1.0;
                        cuts.push(Cut {
                            unknown: u as u32,
                            theta: 1.0,
                            verts: tris[cp.face as usize],
                            bary: cp.bary,
                        });
                    }
                }
            }
            (sides, cuts)
        })
        .collect();
    let mut sides = Vec::with_capacity(nodes.len());
    let mut cuts = Vec::new();
    for (sd, c) in per_node {
        sides.push(sd);
        cuts.extend(c);
    }
    (
        GridOperator {
            dims: grid.dims,
            nodes,
            cuts: sides,
        },
        cuts,
        index,
    )
}

/// `(cell, face)` pairs, sorted, for every cell (by its lowest corner) that
/// cage face `face` may meet: the face's plane passes within half a cell
/// diagonal of the cell's centre and the cell is inside the face's bounding
/// box. A segment inside a cell can only cross the faces listed for it.
pub(crate) fn cells_near_cage(grid: &Grid, cage: &Cage) -> Vec<(u32, u32)> {
    let [nx, ny, nz] = grid.dims;
    let h = grid.h;
    let pos = cage.positions();
    let reach = 0.5 * 3f64.sqrt() * h * (1.0 + 1e-9) + 1e-12 * h;
    let mut pairs: Vec<(u32, u32)> = cage
        .triangles()
        .par_iter()
        .enumerate()
        .flat_map_iter(|(f, t)| {
            let [a, b, c] = t.map(|i| v3(pos[i as usize]));
            let n = (b - a).cross(c - a).normalize();
            let lo = ((a.min(b).min(c) - grid.origin) / h).floor();
            let hi = ((a.max(b).max(c) - grid.origin) / h).floor();
            let r = |x: f64, n: usize| (x.max(0.0) as usize).min(n - 2);
            let mut out = Vec::new();
            for k in r(lo.z, nz)..=r(hi.z, nz) {
                for j in r(lo.y, ny)..=r(hi.y, ny) {
                    for i in r(lo.x, nx)..=r(hi.x, nx) {
                        let centre = grid.origin
                            + DVec3::new(i as f64 + 0.5, j as f64 + 0.5, k as f64 + 0.5) * h;
                        if n.dot(centre - a).abs() <= reach {
                            out.push(((i + nx * (j + ny * k)) as u32, f as u32));
                        }
                    }
                }
            }
            out
        })
        .collect();
    pairs.par_sort_unstable();
    pairs
}

/// The cell (lowest corner) of point `p` and its trilinear coordinates.
fn cell_of(grid: &Grid, p: [f64; 3]) -> ([usize; 3], DVec3) {
    let [nx, ny, nz] = grid.dims;
    let q = (v3(p) - grid.origin) / grid.h;
    let base = q.floor();
    let c = [
        (base.x.max(0.0) as usize).min(nx - 2),
        (base.y.max(0.0) as usize).min(ny - 2),
        (base.z.max(0.0) as usize).min(nz - 2),
    ];
    (c, q - DVec3::new(c[0] as f64, c[1] as f64, c[2] as f64))
}

/// How each point is interpolated: trilinearly from its cell's corners,
/// except that a corner the segment from the point crosses the cage to
/// reach is replaced by the crossing `Y = p + t (X − p)`, with weight
/// `λ/t` (renormalized). The weights stay non-negative and still reproduce
/// `p` (`Σ μ_k Y_k = p`), so linear precision and positivity carry over
/// from the nodes and the boundary values.
///
/// Also decides exactly whether each point is inside the cage (the
/// [`Error::NotEnclosed`] check): a point is on the side of its first
/// corner (classified exactly by the scanlines) unless the segment to that
/// corner crosses the cage, in which case the first face crossed says
/// (leaving through it means inside); grazing or on-surface cases fall back
/// to the exact winding number.
/// The interpolated weights of the cage vertices `j0 .. j0 + LANES` at
/// every point of `plan` (from [`interpolation_plan`]), given the grid
/// solution `x` for those vertices: node terms read `x`, surface terms the
/// hat functions' barycentric values directly.
pub(crate) fn evaluate_plan(plan: &[Vec<(Term, f64)>], x: &[Block], j0: usize) -> Vec<Block> {
    plan.iter()
        .map(|terms| {
            let mut out = ZERO;
            for &(t, w) in terms {
                match t {
                    Term::Node(u) => {
                        for (o, &v) in out.iter_mut().zip(&x[u as usize]) {
                            *o += w * v;
                        }
                    }
                    Term::Surface(verts, bary) => {
                        for (&v, &b) in verts.iter().zip(&bary) {
                            let lane = (v as usize).wrapping_sub(j0);
                            if lane < LANES {
                                out[lane] += w * b;
                            }
                        }
                    }
                }
            }
            out
        })
        .collect()
}

pub(crate) fn interpolation_plan(
    grid: &Grid,
    bvh: &cagecap_geom::bvh::TriangleBvh,
    cage: &Cage,
    index: &[u32],
    near: &[(u32, u32)],
    points: &[[f64; 3]],
) -> Result<Vec<Vec<(Term, f64)>>> {
    let tris = cage.triangles();
    let pos = cage.positions();
    let exact_inside = |p: [f64; 3]| crate::cage::winding_number(pos, tris, p) > 0.5;
    let plan: Vec<(Vec<(Term, f64)>, bool)> = points
        .par_iter()
        .with_min_len(64)
        .map(|&p| {
            if !p.iter().all(|c| c.is_finite()) {
                return (Vec::new(), false);
            }
            let ([bi, bj, bk], f) = cell_of(grid, p);
            let cell = grid.idx(bi, bj, bk);
            let lo = near.partition_point(|e| (e.0 as usize) < cell);
            let hi = lo + near[lo..].partition_point(|e| e.0 as usize == cell);
            let faces = &near[lo..hi];
            let mut terms = Vec::with_capacity(8);
            let mut total = 0.0;
            let mut inside = None;
            for c in 0..8 {
                let (di, dj, dk) = (c & 1, (c >> 1) & 1, (c >> 2) & 1);
                let lambda = (if di == 1 { f.x } else { 1.0 - f.x })
                    * (if dj == 1 { f.y } else { 1.0 - f.y })
                    * (if dk == 1 { f.z } else { 1.0 - f.z });
                if lambda <= 0.0 {
                    continue;
                }
                let id = grid.idx(bi + di, bj + dj, bk + dk);
                let u = index[id];
                // First crossing of the segment p → corner (ties: lowest face).
                let dir = (grid.node(id) - v3(p)).to_array();
                let mut hit: Option<(f64, u32, [f64; 3])> = None;
                for &(_, face) in faces {
                    let t = tris[face as usize].map(|v| pos[v as usize]);
                    if let Some((t, bary)) = cagecap_geom::bvh::ray_triangle_intersection(p, dir, t)
                        && t <= 1.0
                        && hit.is_none_or(|h| t < h.0)
                    {
                        hit = Some((t, face, bary));
                    }
                }
                if inside.is_none() {
                    inside = Some(match hit {
                        None => u != u32::MAX,
                        Some((t, face, _)) => {
                            let [a, b, c] = tris[face as usize].map(|v| v3(pos[v as usize]));
                            let n = (b - a).cross(c - a);
                            let d = v3(dir);
                            let cos = n.dot(d);
                            if t <= 1e-12 || cos.abs() <= 1e-9 * n.length() * d.length() {
                                exact_inside(p)
                            } else {
                                cos > 0.0
                            }
                        }
                    });
                }
                let (term, w) = match hit {
                    Some((t, face, bary)) if t <= 1e-12 => {
                        // On the cage: the hat functions themselves.
                        terms.clear();
                        terms.push((Term::Surface(tris[face as usize], bary), 1.0));
                        return (terms, exact_inside(p));
                    }
                    Some((t, face, bary)) => (Term::Surface(tris[face as usize], bary), lambda / t),
                    None if u != u32::MAX => (Term::Node(u), lambda),
                    None => {
                        // An outside corner reached without a crossing
                        // (within rounding of the cage): its closest point.
                        let cp = bvh
                            .closest_point(grid.node(id).to_array())
                            .expect("cage BVH is not empty");
                        (Term::Surface(tris[cp.face as usize], cp.bary), lambda)
                    }
                };
                total += w;
                terms.push((term, w));
            }
            for t in &mut terms {
                t.1 /= total;
            }
            (terms, inside.unwrap_or_else(|| exact_inside(p)))
        })
        .collect();
    let outside: Vec<usize> = plan
        .iter()
        .enumerate()
        .filter(|(_, (_, inside))| !inside)
        .map(|(i, _)| i)
        .collect();
    if !outside.is_empty() {
        return Err(Error::NotEnclosed {
            outside,
            total: points.len(),
        });
    }
    Ok(plan.into_iter().map(|(terms, _)| terms).collect())
}

/// Harmonic coordinates on the grid (see the module docs): the operator,
/// the cycle count decided on the partition-of-unity and linear-precision
/// combinations, then every cage vertex, [`LANES`] at a time in parallel.
fn harmonic_grid(
    cage: &Cage,
    points: &[[f64; 3]],
    options: &GridOptions,
) -> Result<(DenseWeights, GridReport)> {
    let grid = build_grid(cage, options.resolution)?;
    let bvh = cagecap_geom::bvh::TriangleBvh::new(cage.mesh())?;
    let m = cage.vertex_count();
    let (op, cuts, index) = harmonic_operator(&grid, &bvh, cage);
    let nu = op.nodes.len();
    let mg = Multigrid::new(&op).map_err(|e| Error::Invalid(format!("harmonic grid: {e}")))?;
    let near = cells_near_cage(&grid, cage);
    let plan = interpolation_plan(&grid, &bvh, cage, &index, &near, points)?;
    // Cage vertices in grid units about the grid's centre (small values keep
    // single precision accurate).
    let centre = DVec3::new(
        grid.dims[0] as f64 - 1.0,
        grid.dims[1] as f64 - 1.0,
        grid.dims[2] as f64 - 1.0,
    ) * 0.5;
    let local: Vec<DVec3> = cage
        .positions()
        .iter()
        .map(|&p| (v3(p) - grid.origin) / grid.h - centre)
        .collect();
    let (lo, hi) = cagecap_geom::geometry::bounding_box(cage.positions());
    let diag = (v3(hi) - v3(lo)).length() / grid.h;
    // Combinations: lane 0 is Σ_j w_j = 1, lanes 1..4 are Σ_j w_j c_j = x.
    let mut rhs = vec![ZERO; nu];
    for cut in &cuts {
        let y = cut
            .verts
            .iter()
            .zip(cut.bary)
            .fold(DVec3::ZERO, |acc, (&v, b)| acc + local[v as usize] * b);
        let r = &mut rhs[cut.unknown as usize];
        r[0] += 1.0 / cut.theta as f64;
        for a in 0..3 {
            r[1 + a] += y[a] / cut.theta as f64;
        }
    }
    let [nx, ny, _] = grid.dims;
    let exact: Vec<[f64; 3]> = op
        .nodes
        .iter()
        .map(|&id| {
            let c = DVec3::new(
                (id % nx) as f64,
                ((id / nx) % ny) as f64,
                (id / (nx * ny)) as f64,
            ) - centre;
            c.to_array()
        })
        .collect();
    let errors = |x: &[Block]| -> (f64, f64) {
        let (mut pu, mut lin) = (0f64, 0f64);
        for (xu, e) in x.iter().zip(&exact) {
            pu = pu.max((xu[0] - 1.0).abs());
            let d = (0..3)
                .map(|a| (xu[1 + a] - e[a]).powi(2))
                .sum::<f64>()
                .sqrt();
            lin = lin.max(d / diag);
        }
        (pu, lin)
    };
    let mut x = vec![ZERO; nu];
    let mut last = (f64::INFINITY, f64::INFINITY);
    let cycles = mg
        .solve(&rhs, &mut x, options.max_iterations, &mut |k, x| {
            let e = errors(x);
            let met = e.0 <= options.tolerance && e.1 <= options.tolerance;
            // Stop at the single-precision floor too: no cycle gains.
            let stalled = k >= 2 && e.0.max(e.1) > 0.7 * last.0.max(last.1);
            last = e;
            met || stalled
        })
        .map_err(|e| Error::Invalid(format!("harmonic grid: {e}")))?;
    let (partition_error, linear_error) = last;
    let blocks = m.div_ceil(LANES);
    let solved: Vec<(Vec<[f64; LANES]>, f64)> = (0..blocks)
        .into_par_iter()
        .map(|blk| {
            let j0 = blk * LANES;
            let mut rhs = vec![ZERO; nu];
            for cut in &cuts {
                for (&v, &b) in cut.verts.iter().zip(&cut.bary) {
                    let lane = (v as usize).wrapping_sub(j0);
                    if lane < LANES {
                        rhs[cut.unknown as usize][lane] += b / cut.theta as f64;
                    }
                }
            }
            let mut x = vec![ZERO; nu];
            mg.solve_cycles(&rhs, &mut x, cycles)?;
            let residual = mg.relative_residual(&rhs, &x);
            let vals = evaluate_plan(&plan, &x, j0);
            Ok((vals, residual))
        })
        .collect::<std::result::Result<_, cagecap_solve::Error>>()
        .map_err(|e| Error::Invalid(format!("harmonic grid: {e}")))?;
    let mut out = DenseWeights::zeros(points.len(), m);
    let mut residual = 0f64;
    for (blk, (vals, res)) in solved.iter().enumerate() {
        residual = residual.max(*res);
        let j0 = blk * LANES;
        let width = LANES.min(m - j0);
        for (row, v) in out.values.chunks_mut(m).zip(vals) {
            row[j0..j0 + width].copy_from_slice(&v[..width]);
        }
    }
    // Harmonic coordinates are non-negative and sum to one; the cycles leave
    // them within the measured errors of that.
    out.values.par_chunks_mut(m).for_each(clamp_row);
    let report = GridReport {
        dims: grid.dims,
        spacing: grid.h,
        unknowns: nu,
        iterations: cycles,
        residual,
        partition_error,
        linear_error,
    };
    Ok((out, report))
}

/// Harmonic coordinates (Joshi, Meyer, DeRose, Green, Sanocki, "Harmonic
/// Coordinates for Character Articulation", SIGGRAPH 2007; Savoye 2014
/// §3.3.2): `Δ w_j = 0` inside the cage, `w_j = φ_j` (the hat function of
/// cage vertex `j`) on it, discretized on a grid and interpolated at the
/// points (see the module docs). Every point must be inside the cage.
pub fn harmonic_coordinates(
    cage: &Cage,
    points: &[[f64; 3]],
    options: &GridOptions,
) -> Result<(DenseWeights, GridReport)> {
    check_options(options)?;
    harmonic_grid(cage, points, options)
}

/// Biharmonic coordinates as used for registration (Savoye 2014 §4.3.4):
/// `w_j = argmin ∫ (Δ w)²` with `w_j = φ_j` on the cage and, as second
/// boundary condition, the normal derivative of the mean value coordinates
/// (Ju et al. 2005), discretized on the same grid as
/// [`harmonic_coordinates`] (see the module docs for the discretization and
/// why a second condition is needed). They sum to one and reproduce linear
/// functions up to the solver's tolerance (the energy vanishes on linear
/// functions) but, unlike harmonic ones, may be slightly negative. Every
/// point must be inside the cage.
///
/// [`GridReport::partition_error`] and [`GridReport::linear_error`] are
/// measured at the grid nodes from the solved values, before the rows are
/// normalized.
pub fn biharmonic_coordinates(
    cage: &Cage,
    points: &[[f64; 3]],
    options: &GridOptions,
) -> Result<(DenseWeights, GridReport)> {
    check_options(options)?;
    crate::bilaplacian::biharmonic_grid(cage, points, options, false)
}

/// Bounded biharmonic weights (Jacobson, Baran, Popović, Sorkine, "Bounded
/// Biharmonic Weights for Real-Time Deformation", SIGGRAPH 2011), with the
/// cage's vertices as handles: per cage vertex
/// `w_j = argmin ½ ‖K w − d_j‖²` (the discrete bi-Laplacian energy of
/// [`biharmonic_coordinates`]) subject to `w_j = φ_j` on the cage and
/// `0 ≤ w_j ≤ 1` at every grid node, solved by a primal–dual active-set
/// method (Hintermüller, Ito, Kunisch 2002, at most 12 rounds) whose
/// equality-constrained steps are the same preconditioned CG, warm-started
/// from the previous round, to a loose 1e-3 while the active set still
/// moves and to [`GridOptions::tolerance`] once it settles and for the last
/// step. As in the paper, partition of
/// unity is left out of the optimization and the weights are normalized
/// afterwards, so they are non-negative, at most 1, sum to one and
/// interpolate the hat functions on the cage, but where a bound is active
/// they no longer reproduce linear functions exactly (the report's
/// `linear_error` says by how much, at the nodes, before normalization;
/// `partition_error` is the row sums' distance to 1 there). `iterations` is
/// the total CG iterations of the largest block over all active-set rounds.
/// Every point must be inside the cage.
pub fn bounded_biharmonic_weights(
    cage: &Cage,
    points: &[[f64; 3]],
    options: &GridOptions,
) -> Result<(DenseWeights, GridReport)> {
    check_options(options)?;
    crate::bilaplacian::biharmonic_grid(cage, points, options, true)
}

pub(crate) fn check_options(options: &GridOptions) -> Result<()> {
    if !(options.tolerance > 0.0) || options.max_iterations == 0 {
        return Err(Error::Invalid(
            "grid solve: tolerance and iteration limit must be positive".into(),
        ));
    }
    Ok(())
}

/// The grid's inside/outside classification, exposed for tests.
#[cfg(test)]
pub(crate) fn inside_count(cage: &Cage, resolution: usize) -> (usize, f64) {
    let g = build_grid(cage, resolution).unwrap();
    (g.inside.iter().filter(|&&b| b).count(), g.h)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cage::tests::box_cage;

    fn check(cage: &Cage, w: &DenseWeights, pts: &[[f64; 3]], lin_tol: f64, nonneg: bool) -> f64 {
        let mut worst: f64 = 0.0;
        for (i, &x) in pts.iter().enumerate() {
            let r = w.row(i);
            let s: f64 = r.iter().sum();
            assert!((s - 1.0).abs() < 1e-9, "sum {s}");
            if nonneg {
                assert!(r.iter().all(|&v| v >= 0.0));
            }
            let mut p = DVec3::ZERO;
            for (j, &v) in r.iter().enumerate() {
                p += v3(cage.positions()[j]) * v;
            }
            worst = worst.max((p - v3(x)).length());
        }
        assert!(worst < lin_tol, "linear precision {worst} > {lin_tol}");
        worst
    }

    #[test]
    fn classification_counts_box_nodes() {
        let (cage, _) = Cage::new(box_cage([0.013; 3], [1.013, 0.5, 0.3])).unwrap();
        let (n, h) = inside_count(&cage, 33);
        // Nodes strictly inside the box: count lattice points.
        let count = |lo: f64, hi: f64| {
            let o = 0.013 - 2.5 * h;
            (0..200)
                .filter(|&i| {
                    let x = o + i as f64 * h;
                    x > lo && x < hi
                })
                .count()
        };
        assert_eq!(
            n,
            count(0.013, 1.013) * count(0.013, 0.5) * count(0.013, 0.3)
        );
    }

    #[test]
    fn harmonic_on_box_is_accurate() {
        let (cage, _) = Cage::new(box_cage([-1.0; 3], [1.0, 0.8, 0.6])).unwrap();
        let pts: Vec<[f64; 3]> = (0..50)
            .map(|i| {
                let t = i as f64 / 50.0;
                [
                    -0.9 + 1.8 * t,
                    -0.9 + 1.6 * (t * 7.0).fract(),
                    -0.9 + 1.4 * (t * 3.0).fract(),
                ]
            })
            .collect();
        let (w, rep) = harmonic_coordinates(
            &cage,
            &pts,
            &GridOptions {
                resolution: 32,
                ..Default::default()
            },
        )
        .unwrap();
        assert!(rep.residual <= 1e-6, "{rep:?}");
        assert!(
            rep.linear_error <= 1e-5 && rep.partition_error <= 1e-5,
            "{rep:?}"
        );
        check(&cage, &w, &pts, 1e-6, true);
        let (w, rep) = biharmonic_coordinates(
            &cage,
            &pts,
            &GridOptions {
                resolution: 32,
                ..Default::default()
            },
        )
        .unwrap();
        assert!(rep.residual <= 1e-6, "{rep:?}");
        check(&cage, &w, &pts, 0.05, false);
    }

    /// An L-shaped prism whose inner walls `x = 1`, `y = 1` and top `z = 1`
    /// pass exactly through grid nodes at 48 nodes: the node and its
    /// neighbour must see the same crossings (was an inconsistent
    /// operator).
    #[test]
    fn cage_faces_through_grid_nodes() {
        let (cage, _) = Cage::new(crate::mvc::tests::l_prism()).unwrap();
        let pts = [[0.5, 0.5, 0.5], [1.5, 0.4, 0.7], [0.3, 1.6, 0.2]];
        let opts = GridOptions {
            resolution: 48,
            ..Default::default()
        };
        let (w, _) = harmonic_coordinates(&cage, &pts, &opts).unwrap();
        check(&cage, &w, &pts, 1e-5, true);
    }

    /// The discretization error falls with resolution: weights at 20 and 40
    /// nodes against 80 nodes, on a box cage with one corner pulled out (so
    /// the coordinates are not trilinear).
    #[test]
    fn harmonic_converges_with_resolution() {
        let mut mesh = box_cage([-1.0; 3], [1.0, 0.8, 0.6]);
        let mut pos = mesh.positions().to_vec();
        let far = (0..pos.len())
            .max_by(|&a, &b| {
                (pos[a][0] + pos[a][1] + pos[a][2]).total_cmp(&(pos[b][0] + pos[b][1] + pos[b][2]))
            })
            .unwrap();
        pos[far] = [1.6, 1.3, 1.1];
        mesh = cagecap_geom::TriMesh::new(pos, mesh.triangles().to_vec()).unwrap();
        let (cage, _) = Cage::new(mesh).unwrap();
        let pts: Vec<[f64; 3]> = (0..40)
            .map(|i| {
                let t = i as f64 / 40.0;
                [
                    -0.8 + 1.6 * t,
                    -0.8 + 1.4 * (t * 7.0).fract(),
                    -0.8 + 1.2 * (t * 3.0).fract(),
                ]
            })
            .collect();
        let at = |resolution| {
            harmonic_coordinates(
                &cage,
                &pts,
                &GridOptions {
                    resolution,
                    ..Default::default()
                },
            )
            .unwrap()
            .0
        };
        let (w20, w40, w80) = (at(20), at(40), at(80));
        let dist = |a: &DenseWeights, b: &DenseWeights| {
            a.values
                .iter()
                .zip(&b.values)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f64::max)
        };
        let (e20, e40) = (dist(&w20, &w80), dist(&w40, &w80));
        assert!(
            e40 < 0.6 * e20,
            "max weight error vs 80 nodes: {e20} at 20, {e40} at 40"
        );
    }
}
