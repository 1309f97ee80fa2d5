//! Harmonic and biharmonic coordinates on a regular grid, solved for all
//! cage vertices at once by multigrid-preconditioned conjugate gradients.
//!
//! ## Discretization
//! The grid has cubic cells, `resolution` nodes along the cage's longest
//! axis plus a border. Nodes are classified inside/outside by exact
//! scanline crossing counts along x (a watertight edge-function rule decides
//! rays through edges and vertices), so classification is as fast as one
//! row of triangle tests per grid row. Inside nodes are the unknowns; every
//! outside node within `√3·h` of the cage (`2√3·h` for biharmonic) is a
//! Dirichlet node whose value for cage vertex `j` is the piecewise-linear
//! hat function `φ_j` at its closest point on the cage surface (Joshi et al.
//! 2007). Harmonic: the 7-point Laplacian `6u_P − Σ u_N = 0` at inside nodes.
//! Biharmonic (Savoye 2014 §4.3.4): minimize `Σ_R (L u)_R²` over the rows
//! `R` = inside nodes and the outside nodes next to them, i.e. the normal
//! equations `Lᵀ L u = −Lᵀ L g`.
//!
//! Template points are trilinearly interpolated from their cell's corners.
//! Both coordinate kinds sum to one (constants solve both systems exactly);
//! harmonic ones are non-negative (discrete maximum principle; the solver's
//! last residual is clamped away and rows renormalized). Linear precision
//! holds up to the discretization error, `O(h)` near the cage where the
//! closest-point boundary values differ from the node positions (measured in
//! the tests).
//!
//! ## Solver
//! Why multigrid-preconditioned CG inside this crate rather than a sparse
//! Cholesky of cagecap-solve: a factorization of the 3-D grid Laplacian
//! fills in like `n^{4/3}` and costs `O(n²)`, which at 128³ and 256³ is
//! minutes and gigabytes (SciPy's `splu` needs 22.5 s at 128 and 12 GB at
//! 192), while one V-cycle costs `O(n)` per right-hand side and CG with it
//! converges in a few tens of iterations independently of the resolution.
//! All right-hand sides share the operator, so vectors are stored node-major
//! with the cage vertices contiguous (`u[node·m + j]`) and every stencil
//! operation is a streaming loop over `m` values; CG keeps separate scalars
//! per right-hand side. The V-cycle re-discretizes the 7-point operator on
//! coarser grids (a coarse node is unknown when the coincident fine node
//! is), uses two weighted-Jacobi sweeps before and after the coarse
//! correction (symmetric, so a valid CG preconditioner), trilinear
//! prolongation and its transpose for restriction. The biharmonic system is
//! preconditioned by two V-cycles (`Lᵀ L ≈ L²`).

use crate::cage::{Cage, v3};
use crate::weights::DenseWeights;
use crate::{Error, Result};
use glam::DVec3;
use rayon::prelude::*;

/// Parameters of [`harmonic_coordinates`] and [`biharmonic_coordinates`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridOptions {
    /// Grid nodes along the cage's longest axis (cubic cells), 16 to 512.
    pub resolution: usize,
    /// Relative residual at which CG stops, per cage vertex.
    pub tolerance: f64,
    /// CG iteration limit.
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
    /// Largest relative residual over the cage vertices at the end.
    pub residual: f64,
}

/// Border nodes around the cage's bounding box.
const PAD: usize = 3;

struct Grid {
    origin: DVec3,
    h: f64,
    dims: [usize; 3],
    inside: Vec<bool>,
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
    // Scanline crossings along x for every (j, k) row.
    let (nx, ny, nz) = (dims[0], dims[1], dims[2]);
    let pos = cage.positions();
    let mut rows: Vec<Vec<(f64, i32)>> = vec![Vec::new(); ny * nz];
    for t in cage.triangles() {
        let [a, b, c] = t.map(|i| v3(pos[i as usize]));
        let area = (b.y - a.y) * (c.z - a.z) - (b.z - a.z) * (c.y - a.y);
        if area == 0.0 {
            continue;
        }
        // Outward normal's x component is the (y, z) area: > 0 exits.
        let s = if area > 0.0 { -1 } else { 1 };
        let (p0, p1, p2) = if area > 0.0 { (a, b, c) } else { (a, c, b) };
        let jlo = (((p0.y.min(p1.y).min(p2.y) - origin.y) / h).ceil().max(0.0)) as usize;
        let jhi = ((((p0.y.max(p1.y).max(p2.y) - origin.y) / h).floor()) as usize).min(ny - 1);
        let klo = (((p0.z.min(p1.z).min(p2.z) - origin.z) / h).ceil().max(0.0)) as usize;
        let khi = ((((p0.z.max(p1.z).max(p2.z) - origin.z) / h).floor()) as usize).min(nz - 1);
        let area = area.abs();
        for k in klo..=khi {
            for j in jlo..=jhi {
                let y = origin.y + j as f64 * h;
                let z = origin.z + k as f64 * h;
                let e = |p: DVec3, q: DVec3| -> Option<f64> {
                    let v = (q.y - p.y) * (z - p.z) - (q.z - p.z) * (y - p.y);
                    let (dy, dz) = (q.y - p.y, q.z - p.z);
                    let top_left = dy < 0.0 || (dy == 0.0 && dz > 0.0);
                    (v > 0.0 || (v == 0.0 && top_left)).then_some(v)
                };
                let (Some(w0), Some(w1), Some(w2)) = (e(p1, p2), e(p2, p0), e(p0, p1)) else {
                    continue;
                };
                let x = (w0 * p0.x + w1 * p1.x + w2 * p2.x) / area;
                rows[j + ny * k].push((x, s));
            }
        }
    }
    let mut inside = vec![false; total];
    inside
        .par_chunks_mut(nx)
        .zip(rows.par_iter_mut())
        .for_each(|(line, cr)| {
            cr.sort_by(|a, b| a.0.total_cmp(&b.0));
            let mut w = 0;
            let mut c = 0;
            for (i, cell) in line.iter_mut().enumerate() {
                let x = origin.x + i as f64 * h;
                while c < cr.len() && cr[c].0 < x {
                    w += cr[c].1;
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

/// Which coordinates to solve for.
#[derive(Clone, Copy, PartialEq)]
enum Order {
    Harmonic,
    Biharmonic,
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
    grid_coordinates(cage, points, options, Order::Harmonic)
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
    grid_coordinates(cage, points, options, Order::Biharmonic)
}

fn grid_coordinates(
    cage: &Cage,
    points: &[[f64; 3]],
    options: &GridOptions,
    order: Order,
) -> Result<(DenseWeights, GridReport)> {
    if !(options.tolerance > 0.0) || options.max_iterations == 0 {
        return Err(Error::Invalid(
            "grid solve: tolerance and iteration limit must be positive".into(),
        ));
    }
    crate::cage::require_enclosure(cage, points)?;
    let grid = build_grid(cage, options.resolution)?;
    let h = grid.h;
    let m = cage.vertex_count();
    let band = build_band(&grid, cage, if order == Order::Harmonic { 1 } else { 2 });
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
    match order {
        Order::Harmonic => {
            b.par_chunks_mut(m).enumerate().for_each(|(u, row)| {
                for n in neighbors(node_id(fine.coords[u])).into_iter().flatten() {
                    if !grid.inside[n] {
                        for (o, &w) in row.iter_mut().zip(known(n).iter()) {
                            *o += w;
                        }
                    }
                }
            });
        }
        Order::Biharmonic => {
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
    }
    let mut x = vec![0.0; nu * m];
    let (iterations, residual) = match order {
        Order::Harmonic => pcg(
            m,
            &b,
            &mut x,
            &|v, out| apply_laplacian(fine, m, v, out),
            &|r, z| v_cycle(&levels, 0, m, r, z),
            options.tolerance,
            options.max_iterations,
        ),
        Order::Biharmonic => {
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
        }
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
            if order == Order::Harmonic {
                // Harmonic coordinates are non-negative: clamp what the
                // extension of the boundary data and the solver leave below 0.
                clamp_row(row);
            }
        });
    let report = GridReport {
        dims: grid.dims,
        spacing: h,
        unknowns: nu,
        iterations,
        residual,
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
        let lp = check(&cage, &w, &pts, 0.05, true);
        eprintln!("harmonic {rep:?} {lp}");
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
}
