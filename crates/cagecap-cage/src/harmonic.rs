//! Harmonic and biharmonic coordinates on a regular grid, for all cage
//! vertices at once.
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
//! Minimize `Σ_R (L u)_R²` over the rows `R` = inside nodes and the outside
//! nodes next to them (7-point `L`), with Dirichlet values on two layers of
//! outside nodes from mean value coordinates (on the cage surface MVC equal
//! the hat functions' interpolation; they extend them smoothly and
//! linearly exactly): the normal equations `Lᵀ L u = −Lᵀ L g`, solved by CG
//! preconditioned with two V-cycles of a Jacobi-smoothed multigrid on the
//! 7-point operator (`Lᵀ L ≈ L²`). They sum to one and reproduce linear
//! functions up to the solver tolerance but, unlike harmonic ones, may be
//! slightly negative. This path has not been moved to the embedded-boundary
//! operator and the single-precision multigrid yet; it is the slower one.

use crate::cage::{Cage, v3};
use crate::weights::DenseWeights;
use crate::{Error, Result};
use cagecap_solve::multigrid::{Block, GridOperator, LANES, MIN_CUT, Multigrid};
use glam::DVec3;

const ZERO: Block = [0.0; LANES];
use rayon::prelude::*;

/// Parameters of [`harmonic_coordinates`] and [`biharmonic_coordinates`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridOptions {
    /// Grid nodes along the cage's longest axis (cubic cells), 16 to 512.
    pub resolution: usize,
    /// When the solve stops. Harmonic: the V-cycles stop once, at every
    /// grid node, the partition of unity `|Σ_j w_j − 1|` and the linear
    /// precision `‖Σ_j w_j c_j − x‖ / diag` (cage bounding-box diagonal) are
    /// both within it (the cycles are the same linear map for every cage
    /// vertex, so these sums are exactly the solves of the constant and the
    /// coordinates; see the module docs). Biharmonic: relative residual of
    /// CG, per cage vertex.
    pub tolerance: f64,
    /// Limit on V-cycles (harmonic) or CG iterations (biharmonic).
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
    /// CG iterations taken.
    pub iterations: usize,
    /// Largest relative residual `‖b − A w_j‖ / ‖b‖` over the cage vertices
    /// at the end.
    pub residual: f64,
    /// Harmonic: largest `|Σ_j w_j − 1|` over the grid nodes when the cycles
    /// stopped (before the final clamp and renormalization); biharmonic: 0
    /// (not measured).
    pub partition_error: f64,
    /// Harmonic: largest `‖Σ_j w_j c_j − x‖` over the grid nodes when the
    /// cycles stopped, relative to the cage's bounding-box diagonal;
    /// biharmonic: 0 (not measured).
    pub linear_error: f64,
}

/// Border nodes around the cage's bounding box.
const PAD: usize = 3;

struct Grid {
    origin: DVec3,
    h: f64,
    dims: [usize; 3],
    inside: Vec<bool>,
    /// Per axis `a`, the cage's crossings of every grid line along `a`,
    /// sorted by the coordinate along `a`; line `(ib, ic)` over the other two
    /// axes `b = a+1`, `c = a+2` (mod 3) is entry `ib + dims[b]·ic`.
    lines: [Vec<Vec<Crossing>>; 3],
}

/// Where a grid line crosses the cage.
#[derive(Debug, Clone, Copy)]
struct Crossing {
    /// Coordinate along the line's axis.
    t: f64,
    /// +1 entering the cage (going up the axis), −1 leaving it.
    sign: i32,
    /// The face's corners and the crossing's barycentric coordinates in them.
    verts: [u32; 3],
    bary: [f64; 3],
}

impl Grid {
    fn idx(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.dims[0] * (j + self.dims[1] * k)
    }
    fn node(&self, id: usize) -> DVec3 {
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

fn build_grid(cage: &Cage, resolution: usize) -> Result<Grid> {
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

/// Dirichlet data: mean value coordinates of the outside nodes next to the
/// inside ones, `layers` rings deep (26-neighbourhood). On the cage surface
/// MVC equal the hat functions' piecewise-linear interpolation, so these are
/// a smooth extension of the boundary data that, unlike closest-point
/// values, reproduces linear functions exactly.
struct Band {
    row: std::collections::HashMap<usize, usize>,
    values: Vec<f64>,
}

fn build_band(grid: &Grid, cage: &Cage, layers: usize) -> Band {
    let [nx, ny, nz] = grid.dims;
    let mut mark = vec![0u8; grid.inside.len()];
    let mut frontier: Vec<usize> = (0..grid.inside.len()).filter(|&i| grid.inside[i]).collect();
    for layer in 1..=layers {
        let mut next = Vec::new();
        for &id in &frontier {
            let i = id % nx;
            let j = (id / nx) % ny;
            let k = id / (nx * ny);
            for dk in -1i64..=1 {
                for dj in -1i64..=1 {
                    for di in -1i64..=1 {
                        let (a, b, c) = (i as i64 + di, j as i64 + dj, k as i64 + dk);
                        if a < 0
                            || b < 0
                            || c < 0
                            || a >= nx as i64
                            || b >= ny as i64
                            || c >= nz as i64
                        {
                            continue;
                        }
                        let n = grid.idx(a as usize, b as usize, c as usize);
                        if !grid.inside[n] && mark[n] == 0 {
                            mark[n] = layer as u8;
                            next.push(n);
                        }
                    }
                }
            }
        }
        frontier = next;
    }
    let ids: Vec<usize> = (0..mark.len()).filter(|&i| mark[i] != 0).collect();
    let pts: Vec<[f64; 3]> = ids.iter().map(|&id| grid.node(id).to_array()).collect();
    let w = crate::mvc::mean_value_coordinates(cage, &pts);
    Band {
        row: ids.iter().enumerate().map(|(r, &id)| (id, r)).collect(),
        values: w.values,
    }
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

/// One level of the multigrid hierarchy: its unknown nodes and their
/// 6-neighbours (`u32::MAX` when the neighbour is not an unknown).
struct Level {
    dims: [usize; 3],
    /// node id → unknown index.
    index: Vec<u32>,
    /// unknown → grid coordinates.
    coords: Vec<[u32; 3]>,
    nbr: Vec<[u32; 6]>,
    /// To the next coarser level: per fine unknown, (coarse unknown, weight).
    prolong: Vec<Vec<(u32, f64)>>,
    /// Transpose of `prolong`: per coarse unknown, (fine unknown, weight).
    restrict: Vec<Vec<(u32, f64)>>,
}

fn make_level(dims: [usize; 3], unknown: &dyn Fn(usize, usize, usize) -> bool) -> Level {
    let [nx, ny, nz] = dims;
    let mut index = vec![u32::MAX; nx * ny * nz];
    let mut coords = Vec::new();
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                if unknown(i, j, k) {
                    index[i + nx * (j + ny * k)] = coords.len() as u32;
                    coords.push([i as u32, j as u32, k as u32]);
                }
            }
        }
    }
    let nbr = coords
        .iter()
        .map(|&[i, j, k]| {
            let (i, j, k) = (i as i64, j as i64, k as i64);
            let g = |a: i64, b: i64, c: i64| -> u32 {
                if a < 0 || b < 0 || c < 0 || a >= nx as i64 || b >= ny as i64 || c >= nz as i64 {
                    u32::MAX
                } else {
                    index[a as usize + nx * (b as usize + ny * c as usize)]
                }
            };
            [
                g(i - 1, j, k),
                g(i + 1, j, k),
                g(i, j - 1, k),
                g(i, j + 1, k),
                g(i, j, k - 1),
                g(i, j, k + 1),
            ]
        })
        .collect();
    Level {
        dims,
        index,
        coords,
        nbr,
        prolong: Vec::new(),
        restrict: Vec::new(),
    }
}

fn hierarchy(grid: &Grid, fine_index: &dyn Fn(usize) -> bool) -> Vec<Level> {
    let d = grid.dims;
    let mut levels = vec![make_level(d, &|i, j, k| {
        fine_index(i + d[0] * (j + d[1] * k))
    })];
    loop {
        let f = levels.last().unwrap();
        if f.coords.len() <= 512 || f.dims.iter().any(|&n| n < 8) {
            break;
        }
        let cd = f.dims.map(|n| n.div_ceil(2));
        let fd = f.dims;
        let findex = &f.index;
        let c = make_level(cd, &|i, j, k| {
            let (a, b, cc) = (2 * i, 2 * j, 2 * k);
            a < fd[0] && b < fd[1] && cc < fd[2] && findex[a + fd[0] * (b + fd[1] * cc)] != u32::MAX
        });
        let mut prolong = Vec::with_capacity(f.coords.len());
        for &[i, j, k] in &f.coords {
            let mut list = Vec::with_capacity(8);
            let axis = |x: u32| -> Vec<(usize, f64)> {
                if x % 2 == 0 {
                    vec![(x as usize / 2, 1.0)]
                } else {
                    vec![((x as usize - 1) / 2, 0.5), ((x as usize + 1) / 2, 0.5)]
                }
            };
            for &(ci, wi) in &axis(i) {
                for &(cj, wj) in &axis(j) {
                    for &(ck, wk) in &axis(k) {
                        if ci < cd[0] && cj < cd[1] && ck < cd[2] {
                            let u = c.index[ci + cd[0] * (cj + cd[1] * ck)];
                            if u != u32::MAX {
                                list.push((u, wi * wj * wk));
                            }
                        }
                    }
                }
            }
            prolong.push(list);
        }
        let mut restrict = vec![Vec::new(); c.coords.len()];
        for (fu, list) in prolong.iter().enumerate() {
            for &(cu, w) in list {
                restrict[cu as usize].push((fu as u32, w));
            }
        }
        let last = levels.len() - 1;
        levels[last].prolong = prolong;
        levels[last].restrict = restrict;
        levels.push(c);
    }
    levels
}

/// Chunk of unknowns per rayon task; fixed so reductions are deterministic.
const CHUNK: usize = 256;
const OMEGA: f64 = 0.8;
const SWEEPS: usize = 2;

/// `y = A x` with `A = 6I − adjacency` on the level's unknowns.
fn apply_laplacian(l: &Level, m: usize, x: &[f64], y: &mut [f64]) {
    y.par_chunks_mut(CHUNK * m).enumerate().for_each(|(c, yc)| {
        for (r, yr) in yc.chunks_mut(m).enumerate() {
            let u = c * CHUNK + r;
            let xu = &x[u * m..(u + 1) * m];
            for (o, &v) in yr.iter_mut().zip(xu) {
                *o = 6.0 * v;
            }
            for &n in &l.nbr[u] {
                if n != u32::MAX {
                    let xn = &x[n as usize * m..(n as usize + 1) * m];
                    for (o, &v) in yr.iter_mut().zip(xn) {
                        *o -= v;
                    }
                }
            }
        }
    });
}

/// One weighted-Jacobi sweep `x += ω/6 (b − A x)`.
fn jacobi(l: &Level, m: usize, b: &[f64], x: &mut [f64], tmp: &mut [f64]) {
    apply_laplacian(l, m, x, tmp);
    x.par_iter_mut()
        .zip(b.par_iter())
        .zip(tmp.par_iter())
        .for_each(|((xi, &bi), &ai)| *xi += OMEGA / 6.0 * (bi - ai));
}

/// Symmetric V-cycle approximating `A⁻¹ b` on level `lv`.
fn v_cycle(levels: &[Level], lv: usize, m: usize, b: &[f64], x: &mut [f64]) {
    let l = &levels[lv];
    let n = l.coords.len() * m;
    let mut tmp = vec![0.0; n];
    x.par_iter_mut()
        .zip(b.par_iter())
        .for_each(|(xi, &bi)| *xi = OMEGA / 6.0 * bi);
    let sweeps = if lv + 1 == levels.len() { 30 } else { SWEEPS };
    for _ in 1..sweeps {
        jacobi(l, m, b, x, &mut tmp);
    }
    if lv + 1 < levels.len() {
        // Residual, restricted with Pᵀ / 2 (Galerkin scaling of the
        // re-discretized 7-point stencil at twice the spacing).
        apply_laplacian(l, m, x, &mut tmp);
        tmp.par_iter_mut()
            .zip(b.par_iter())
            .for_each(|(t, &bi)| *t = bi - *t);
        let c = &levels[lv + 1];
        let mut bc = vec![0.0; c.coords.len() * m];
        bc.par_chunks_mut(m).enumerate().for_each(|(cu, out)| {
            for &(fu, w) in &l.restrict[cu] {
                let r = &tmp[fu as usize * m..(fu as usize + 1) * m];
                for (o, &v) in out.iter_mut().zip(r) {
                    *o += 0.5 * w * v;
                }
            }
        });
        let mut xc = vec![0.0; bc.len()];
        v_cycle(levels, lv + 1, m, &bc, &mut xc);
        x.par_chunks_mut(m).enumerate().for_each(|(fu, out)| {
            for &(cu, w) in &l.prolong[fu] {
                let e = &xc[cu as usize * m..(cu as usize + 1) * m];
                for (o, &v) in out.iter_mut().zip(e) {
                    *o += w * v;
                }
            }
        });
        for _ in 0..SWEEPS {
            jacobi(l, m, b, x, &mut tmp);
        }
    }
}

/// Per-right-hand-side dot products `Σ_u a[u·m+j] b[u·m+j]`, deterministic.
fn dots(m: usize, a: &[f64], b: &[f64]) -> Vec<f64> {
    let partial: Vec<Vec<f64>> = a
        .par_chunks(CHUNK * m)
        .zip(b.par_chunks(CHUNK * m))
        .map(|(ac, bc)| {
            let mut s = vec![0.0; m];
            for (ar, br) in ac.chunks(m).zip(bc.chunks(m)) {
                for j in 0..m {
                    s[j] += ar[j] * br[j];
                }
            }
            s
        })
        .collect();
    let mut s = vec![0.0; m];
    for p in partial {
        for j in 0..m {
            s[j] += p[j];
        }
    }
    s
}

/// Preconditioned CG for `m` right-hand sides sharing the SPD operator `op`
/// with preconditioner `pre`. Returns (iterations, worst relative residual).
fn pcg(
    m: usize,
    b: &[f64],
    x: &mut [f64],
    op: &dyn Fn(&[f64], &mut [f64]),
    pre: &dyn Fn(&[f64], &mut [f64]),
    tol: f64,
    max_it: usize,
) -> (usize, f64) {
    let n = b.len();
    let bnorm: Vec<f64> = dots(m, b, b).iter().map(|v| v.sqrt()).collect();
    let mut r = b.to_vec();
    let mut q = vec![0.0; n];
    op(x, &mut q);
    r.par_iter_mut()
        .zip(q.par_iter())
        .for_each(|(ri, &qi)| *ri -= qi);
    let mut z = vec![0.0; n];
    pre(&r, &mut z);
    let mut p = z.clone();
    let mut rz = dots(m, &r, &z);
    let mut worst = 0.0;
    for it in 0..max_it {
        let rr = dots(m, &r, &r);
        let rel: Vec<f64> = rr
            .iter()
            .zip(&bnorm)
            .map(|(&v, &bn)| if bn > 0.0 { v.sqrt() / bn } else { 0.0 })
            .collect();
        worst = rel.iter().copied().fold(0.0, f64::max);
        if worst <= tol {
            return (it, worst);
        }
        let active: Vec<bool> = rel.iter().map(|&v| v > tol).collect();
        op(&p, &mut q);
        let pq = dots(m, &p, &q);
        let alpha: Vec<f64> = (0..m)
            .map(|j| {
                if active[j] && pq[j] > 0.0 {
                    rz[j] / pq[j]
                } else {
                    0.0
                }
            })
            .collect();
        x.par_chunks_mut(m)
            .zip(r.par_chunks_mut(m))
            .zip(p.par_chunks(m).zip(q.par_chunks(m)))
            .for_each(|((xr, rr), (pr, qr))| {
                for j in 0..m {
                    xr[j] += alpha[j] * pr[j];
                    rr[j] -= alpha[j] * qr[j];
                }
            });
        pre(&r, &mut z);
        let rz_new = dots(m, &r, &z);
        let beta: Vec<f64> = (0..m)
            .map(|j| {
                if active[j] && rz[j] != 0.0 {
                    rz_new[j] / rz[j]
                } else {
                    0.0
                }
            })
            .collect();
        p.par_chunks_mut(m)
            .zip(z.par_chunks(m))
            .for_each(|(pr, zr)| {
                for j in 0..m {
                    pr[j] = zr[j] + beta[j] * pr[j];
                }
            });
        rz = rz_new;
    }
    (max_it, worst)
}

/// A cut side of an unknown node: the boundary at `theta` of a cell, on
/// the cage face `verts` with barycentric coordinates `bary` (where the hat
/// functions are `φ_verts[i] = bary[i]`).
#[derive(Debug, Clone, Copy)]
struct Cut {
    unknown: u32,
    theta: f32,
    verts: [u32; 3],
    bary: [f64; 3],
}

/// One term of a point's interpolation: a grid unknown's value, or the hat
/// functions at a point of the cage.
#[derive(Debug, Clone, Copy)]
enum Term {
    Node(u32),
    Surface([u32; 3], [f64; 3]),
}

/// The embedded-boundary Laplacian of the cage's interior nodes (see the
/// module docs and `cagecap_solve::multigrid`), its cuts, and how many sides
/// needed the closest-point fallback.
fn harmonic_operator(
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
                let s = grid.origin[a] + c[a] as f64 * h;
                // Crossings in [s, s + h) going up, [s − h, s) going down:
                // exactly those that change the winding number between the
                // node and its neighbour.
                let hit = if up {
                    let k = line.partition_point(|x| x.t < s);
                    line.get(k).filter(|x| x.t < s + h).map(|x| (x, x.t - s))
                } else {
                    let k = line.partition_point(|x| x.t < s);
                    k.checked_sub(1)
                        .map(|k| &line[k])
                        .filter(|x| x.t >= s - h)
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
fn cells_near_cage(grid: &Grid, cage: &Cage) -> Vec<(u32, u32)> {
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
fn interpolation_plan(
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
            let vals = plan
                .iter()
                .map(|terms| {
                    let mut out = [0f64; LANES];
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
                .collect();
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

/// Biharmonic coordinates as used for registration (Savoye 2014 §4.3.4,
/// after Jacobson et al. 2011 without the bound constraints):
/// `w_j = argmin ∫ (Δ w)²` with `w_j = φ_j` on the cage, discretized on the
/// same grid as [`harmonic_coordinates`] (see the module docs). They sum to
/// one and reproduce linear functions up to the discretization error but,
/// unlike harmonic ones, may be slightly negative. Every point must be
/// inside the cage.
pub fn biharmonic_coordinates(
    cage: &Cage,
    points: &[[f64; 3]],
    options: &GridOptions,
) -> Result<(DenseWeights, GridReport)> {
    check_options(options)?;
    crate::cage::require_enclosure(cage, points)?;
    biharmonic_grid(cage, points, options)
}

fn check_options(options: &GridOptions) -> Result<()> {
    if !(options.tolerance > 0.0) || options.max_iterations == 0 {
        return Err(Error::Invalid(
            "grid solve: tolerance and iteration limit must be positive".into(),
        ));
    }
    Ok(())
}

/// Biharmonic coordinates by multigrid-preconditioned CG on the normal
/// equations of the bi-Laplacian rows (see the module docs).
fn biharmonic_grid(
    cage: &Cage,
    points: &[[f64; 3]],
    options: &GridOptions,
) -> Result<(DenseWeights, GridReport)> {
    let grid = build_grid(cage, options.resolution)?;
    let h = grid.h;
    let m = cage.vertex_count();
    let band = build_band(&grid, cage, 2);
    let levels = hierarchy(&grid, &|id| grid.inside[id]);
    let fine = &levels[0];
    let nu = fine.coords.len();
    let [nx, ny, nz] = grid.dims;
    // Known values of node `id` for all cage vertices.
    let known = |id: usize| -> std::borrow::Cow<'_, [f64]> {
        match band.row.get(&id) {
            Some(&r) => std::borrow::Cow::Borrowed(&band.values[r * m..(r + 1) * m]),
            None => {
                let w =
                    crate::mvc::mean_value_coordinates(cage, &[grid.node(id).to_array()]).values;
                std::borrow::Cow::Owned(w)
            }
        }
    };
    let neighbors = |id: usize| -> [Option<usize>; 6] {
        let i = id % nx;
        let j = (id / nx) % ny;
        let k = id / (nx * ny);
        [
            (i > 0).then(|| id - 1),
            (i + 1 < nx).then(|| id + 1),
            (j > 0).then(|| id - nx),
            (j + 1 < ny).then(|| id + nx),
            (k > 0).then(|| id - nx * ny),
            (k + 1 < nz).then(|| id + nx * ny),
        ]
    };
    let node_id = |c: [u32; 3]| grid.idx(c[0] as usize, c[1] as usize, c[2] as usize);
    // Right-hand sides.
    let mut b = vec![0.0; nu * m];
    {
        // c = L_B g on the rows (inside nodes and outside nodes next to
        // them); b = −A^T c, where A^T y at unknown U is
        // 6 y_U − Σ_{6 neighbours} y_N (all neighbours of an inside node
        // are rows).
        let mut row_ids: Vec<usize> = Vec::new();
        let mut row_of = std::collections::HashMap::new();
        for &c in &fine.coords {
            let id = node_id(c);
            row_of.insert(id, row_ids.len());
            row_ids.push(id);
        }
        for &c in &fine.coords {
            for n in neighbors(node_id(c)).into_iter().flatten() {
                if !grid.inside[n] && !row_of.contains_key(&n) {
                    row_of.insert(n, row_ids.len());
                    row_ids.push(n);
                }
            }
        }
        let cvals: Vec<Vec<f64>> = row_ids
            .par_iter()
            .map(|&id| {
                let mut acc = vec![0.0; m];
                if !grid.inside[id] {
                    for (o, &w) in acc.iter_mut().zip(known(id).iter()) {
                        *o += 6.0 * w;
                    }
                }
                for n in neighbors(id).into_iter().flatten() {
                    if !grid.inside[n] {
                        for (o, &w) in acc.iter_mut().zip(known(n).iter()) {
                            *o -= w;
                        }
                    }
                }
                acc
            })
            .collect();
        b.par_chunks_mut(m).enumerate().for_each(|(u, row)| {
            let id = node_id(fine.coords[u]);
            for (o, &w) in row.iter_mut().zip(&cvals[row_of[&id]]) {
                *o -= 6.0 * w;
            }
            for n in neighbors(id).into_iter().flatten() {
                if let Some(&r) = row_of.get(&n) {
                    for (o, &w) in row.iter_mut().zip(&cvals[r]) {
                        *o += w;
                    }
                }
            }
        });
    }
    let mut x = vec![0.0; nu * m];
    let (iterations, residual) = {
        // A^T A v: the Laplacian on the unknowns (zero elsewhere) gives
        // A v on inside rows; outside rows get −Σ unknown neighbours.
        let op = |v: &[f64], out: &mut [f64]| {
            let mut inner = vec![0.0; v.len()];
            apply_laplacian(fine, m, v, &mut inner);
            // Outside rows contribute to (A^T y)_U through −y_R for each
            // outside neighbour R of U, with y_R = −Σ_{unknown nbrs of R} v.
            out.par_chunks_mut(CHUNK * m)
                .enumerate()
                .for_each(|(c, oc)| {
                    for (r, orow) in oc.chunks_mut(m).enumerate() {
                        let u = c * CHUNK + r;
                        let iu = &inner[u * m..(u + 1) * m];
                        for (o, &val) in orow.iter_mut().zip(iu) {
                            *o = 6.0 * val;
                        }
                        for &nb in &fine.nbr[u] {
                            if nb != u32::MAX {
                                let inb = &inner[nb as usize * m..(nb as usize + 1) * m];
                                for (o, &val) in orow.iter_mut().zip(inb) {
                                    *o -= val;
                                }
                            }
                        }
                        let id = node_id(fine.coords[u]);
                        for rn in neighbors(id).into_iter().flatten() {
                            if grid.inside[rn] {
                                continue;
                            }
                            // y_R = −Σ_{unknown neighbours N of R} v_N; A^T
                            // adds −y_R.
                            for nn in neighbors(rn).into_iter().flatten() {
                                let ui = fine.index[nn];
                                if ui != u32::MAX {
                                    let vn = &v[ui as usize * m..(ui as usize + 1) * m];
                                    for (o, &val) in orow.iter_mut().zip(vn) {
                                        *o += val;
                                    }
                                }
                            }
                        }
                    }
                });
        };
        let pre = |r: &[f64], z: &mut [f64]| {
            let mut t = vec![0.0; r.len()];
            v_cycle(&levels, 0, m, r, &mut t);
            v_cycle(&levels, 0, m, &t, z);
        };
        pcg(
            m,
            &b,
            &mut x,
            &op,
            &pre,
            options.tolerance,
            options.max_iterations,
        )
    };
    // Trilinear interpolation at the points.
    let mut out = DenseWeights::zeros(points.len(), m);
    out.values
        .par_chunks_mut(m)
        .zip(points.par_iter())
        .for_each(|(row, &p)| {
            let q = (v3(p) - grid.origin) / h;
            let base = q.floor();
            let f = q - base;
            let (bi, bj, bk) = (base.x as usize, base.y as usize, base.z as usize);
            for c in 0..8 {
                let (di, dj, dk) = (c & 1, (c >> 1) & 1, (c >> 2) & 1);
                let w = (if di == 1 { f.x } else { 1.0 - f.x })
                    * (if dj == 1 { f.y } else { 1.0 - f.y })
                    * (if dk == 1 { f.z } else { 1.0 - f.z });
                if w == 0.0 {
                    continue;
                }
                let id = grid.idx(
                    (bi + di).min(nx - 1),
                    (bj + dj).min(ny - 1),
                    (bk + dk).min(nz - 1),
                );
                let u = fine.index[id];
                if u != u32::MAX {
                    for (o, &v) in row.iter_mut().zip(&x[u as usize * m..(u as usize + 1) * m]) {
                        *o += w * v;
                    }
                } else {
                    for (o, &v) in row.iter_mut().zip(known(id).iter()) {
                        *o += w * v;
                    }
                }
            }
            // The solver leaves the row sums within its tolerance of 1.
            let s: f64 = row.iter().sum();
            if s != 0.0 {
                for v in row.iter_mut() {
                    *v /= s;
                }
            }
        });
    let report = GridReport {
        dims: grid.dims,
        spacing: h,
        unknowns: nu,
        iterations,
        residual,
        partition_error: 0.0,
        linear_error: 0.0,
    };
    Ok((out, report))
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
