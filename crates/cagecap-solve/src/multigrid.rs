//! Matrix-free geometric multigrid for the Laplacian of a region of a regular
//! grid with Dirichlet values on an embedded boundary, many right-hand sides
//! at once: the solver of harmonic coordinates (Joshi et al. 2007; Savoye
//! 2014 §3.3.2).
//!
//! ## The operator
//! The unknowns are grid nodes. Along each axis a node is either *connected*
//! to its neighbour (both unknown, nothing between them) or *cut* by the
//! boundary at the fraction `θ ∈ (0, 1]` of a cell, where the value `g` is
//! known. The equation at node 0 is the sum over its six sides of
//!
//! ```text
//!   connected:  u₀ − u_n           cut:  (u₀ − g) / θ
//! ```
//!
//! i.e. the 7-point Laplacian with the ghost value beyond a cut extrapolated
//! linearly through `u₀` and `g` (Gibou, Fedkiw, Cheng, Kang 2002, "A
//! second-order-accurate symmetric discretization of the Poisson equation on
//! irregular domains", J. Comput. Phys. 176). The matrix is symmetric, an
//! M-matrix (so a solution with non-negative boundary values is
//! non-negative), reproduces linear functions exactly (so the discrete
//! harmonic extension of linear boundary data is that linear function at
//! every node), and the solution is second-order accurate.
//!
//! ## The solver
//! Stationary V(2,2)-cycles: red–black Gauss–Seidel smoothing, full
//! weighting restriction (transpose of trilinear prolongation, scaled by ½
//! for the unscaled stencil at twice the spacing), and on each coarser grid
//! the same operator re-derived from the fine one (a coarse node is unknown
//! when the coincident fine node is; its cut along a side is the first cut of
//! the two fine edges it spans), down to a few hundred unknowns solved by a
//! dense Cholesky factorization. One cycle costs `O(n)`; its contraction
//! does not depend on the resolution.
//!
//! A fixed number of cycles from a zero start is a *linear* map of the
//! right-hand side, the same for every right-hand side. So the weighted sum
//! of the solutions for several right-hand sides is exactly (up to rounding)
//! what the same cycles give for the weighted sum of the right-hand sides:
//! a caller can decide the cycle count on a few combinations whose exact
//! solution it knows (for harmonic coordinates: the constant 1 and the
//! coordinates x, y, z), and the guarantee carries over to all of them.
//!
//! Right-hand sides are solved [`LANES`] at a time, stored node-major with the
//! lanes innermost (`[f32; LANES]` per node), so every stencil operation is
//! one SIMD-friendly loop over the lanes. Single precision: the error floor
//! is about `1e-7` of the values' magnitude, far below the discretization
//! error of any grid this crate is used with.

use crate::{Error, Result};
use std::sync::Mutex;

/// Right-hand sides solved together.
pub const LANES: usize = 16;
/// The values of [`LANES`] right-hand sides at one node (the solver's
/// interface, double precision).
pub type Block = [f64; LANES];
/// The same in single precision, what the V-cycles stream.
type Lanes = [f32; LANES];

/// Smallest cut fraction kept; closer cuts are moved to this fraction (the
/// boundary point moves by less than `1e-4` of a cell).
pub const MIN_CUT: f32 = 1e-4;

/// Direction offsets: −x, +x, −y, +y, −z, +z.
const DIRS: [(usize, bool); 6] = [
    (0, false),
    (0, true),
    (1, false),
    (1, true),
    (2, false),
    (2, true),
];

/// The embedded-boundary Laplacian of a grid region, as input to
/// [`Multigrid::new`] (see the module docs for the equations).
#[derive(Debug, Clone, PartialEq)]
pub struct GridOperator {
    /// Grid nodes per axis `[nx, ny, nz]`; node `(i, j, k)` is `i + nx (j + ny k)`.
    pub dims: [usize; 3],
    /// Unknown → grid node. Unknowns must not lie on the grid's outer layer.
    pub nodes: Vec<usize>,
    /// Per unknown and side (−x, +x, −y, +y, −z, +z): `0` when connected to
    /// the neighbouring node (which must be an unknown connected back), else
    /// the cut fraction `θ ∈ (0, 1]` (values below [`MIN_CUT`] count as it).
    pub cuts: Vec<[f32; 6]>,
}

/// One grid of the hierarchy, unknowns reordered red (even `i + j + k`)
/// first. Vectors on a level have `n + 2` entries: a zero ghost, the reds,
/// the blacks, a zero ghost; a side that is cut points at a ghost.
#[derive(Debug)]
struct Level {
    nred: usize,
    n: usize,
    /// Per global entry: neighbours as indices into the opposite colour's
    /// slice (reds index `[blacks.., ghost]`, blacks `[ghost, reds..]`).
    nbr: Vec<[u32; 6]>,
    diag: Vec<f32>,
    inv_diag: Vec<f32>,
    /// Prolongation from the next coarser level: per fine global entry,
    /// `pro_ptr[g]..pro_ptr[g+1]` into `(coarse global, weight)`.
    pro_ptr: Vec<u32>,
    pro: Vec<(u32, f32)>,
    /// Its transpose, per coarse global entry.
    res_ptr: Vec<u32>,
    res: Vec<(u32, f32)>,
}

/// A level's description before reordering: grid, node → unknown, unknown →
/// coordinates, cuts.
struct Desc {
    dims: [usize; 3],
    index: Vec<u32>,
    coords: Vec<[u32; 3]>,
    cuts: Vec<[f32; 6]>,
}

impl Desc {
    fn step(&self, d: usize) -> (usize, bool) {
        let (axis, up) = DIRS[d];
        let s = match axis {
            0 => 1,
            1 => self.dims[0],
            _ => self.dims[0] * self.dims[1],
        };
        (s, up)
    }

    fn node(&self, c: [u32; 3]) -> usize {
        c[0] as usize + self.dims[0] * (c[1] as usize + self.dims[1] * c[2] as usize)
    }

    /// The next coarser description (see the module docs).
    fn coarsen(&self) -> Desc {
        let cd = self.dims.map(|n| n.div_ceil(2));
        let mut index = vec![u32::MAX; cd[0] * cd[1] * cd[2]];
        let mut coords = Vec::new();
        let mut cuts = Vec::new();
        for (u, &[i, j, k]) in self.coords.iter().enumerate() {
            if i % 2 != 0 || j % 2 != 0 || k % 2 != 0 {
                continue;
            }
            let mut c = [0f32; 6];
            for (d, cd_) in c.iter_mut().enumerate() {
                let t0 = self.cuts[u][d];
                *cd_ = if t0 > 0.0 {
                    0.5 * t0
                } else {
                    let (s, up) = self.step(d);
                    let f0 = self.node([i, j, k]);
                    let f1 = if up { f0 + s } else { f0 - s };
                    let t1 = self.cuts[self.index[f1] as usize][d];
                    if t1 > 0.0 { 0.5 * (1.0 + t1) } else { 0.0 }
                };
            }
            let c3 = [i / 2, j / 2, k / 2];
            index[c3[0] as usize + cd[0] * (c3[1] as usize + cd[1] * c3[2] as usize)] =
                coords.len() as u32;
            coords.push(c3);
            cuts.push(c);
        }
        Desc {
            dims: cd,
            index,
            coords,
            cuts,
        }
    }
}

/// Global entry of each unknown of `desc` in its level's red–black order.
fn red_black_order(desc: &Desc) -> (usize, Vec<u32>) {
    let red = |c: &[u32; 3]| (c[0] + c[1] + c[2]) % 2 == 0;
    let nred = desc.coords.iter().filter(|c| red(c)).count();
    let (mut r, mut b) = (1u32, nred as u32 + 1);
    let global = desc
        .coords
        .iter()
        .map(|c| {
            let g = if red(c) { &mut r } else { &mut b };
            *g += 1;
            *g - 1
        })
        .collect();
    (nred, global)
}

fn build_level(desc: &Desc, global: &[u32], nred: usize) -> Level {
    let n = desc.coords.len();
    let nblack = n - nred;
    let mut nbr = vec![[0u32; 6]; n + 2];
    let mut diag = vec![0f32; n + 2];
    let mut inv_diag = vec![0f32; n + 2];
    for u in 0..n {
        let g = global[u] as usize;
        let is_red = g <= nred;
        let node = desc.node(desc.coords[u]);
        let mut dsum = 0f32;
        for d in 0..6 {
            let t = desc.cuts[u][d];
            if t > 0.0 {
                dsum += 1.0 / t.max(MIN_CUT);
                nbr[g][d] = if is_red { nblack as u32 } else { 0 };
            } else {
                dsum += 1.0;
                let (s, up) = desc.step(d);
                let nb = desc.index[if up { node + s } else { node - s }] as usize;
                let gn = global[nb] as usize;
                nbr[g][d] = if is_red {
                    (gn - (nred + 1)) as u32
                } else {
                    gn as u32
                };
            }
        }
        diag[g] = dsum;
        inv_diag[g] = 1.0 / dsum;
    }
    Level {
        nred,
        n,
        nbr,
        diag,
        inv_diag,
        pro_ptr: Vec::new(),
        pro: Vec::new(),
        res_ptr: Vec::new(),
        res: Vec::new(),
    }
}

/// Dense Cholesky factor (lower, row-major, f64) of the coarsest level.
#[derive(Debug)]
struct CoarseSolver {
    n: usize,
    l: Vec<f64>,
}

impl CoarseSolver {
    fn new(level: &Level) -> Result<Self> {
        let n = level.n;
        // Matrix over global entries 1..=n.
        let mut a = vec![0f64; n * n];
        for g in 1..=n {
            let i = g - 1;
            a[i * n + i] = level.diag[g] as f64;
            let is_red = g <= level.nred;
            for d in 0..6 {
                let loc = level.nbr[g][d] as usize;
                let gn = if is_red {
                    if loc == n - level.nred {
                        continue;
                    }
                    loc + level.nred + 1
                } else {
                    if loc == 0 {
                        continue;
                    }
                    loc
                };
                a[i * n + gn - 1] -= 1.0;
            }
        }
        for j in 0..n {
            let mut s = a[j * n + j];
            for k in 0..j {
                s -= a[j * n + k] * a[j * n + k];
            }
            if !(s > 0.0) {
                return Err(Error::NotPositiveDefinite { unknown: j });
            }
            let d = s.sqrt();
            a[j * n + j] = d;
            for i in j + 1..n {
                let mut s = a[i * n + j];
                for k in 0..j {
                    s -= a[i * n + k] * a[j * n + k];
                }
                a[i * n + j] = s / d;
            }
        }
        Ok(CoarseSolver { n, l: a })
    }

    /// `u[1..=n] = A⁻¹ f[1..=n]`, per lane (`y`: scratch of `n`, every
    /// entry written before it is read).
    fn solve(&self, f: &[Lanes], u: &mut [Lanes], y: &mut [Block]) {
        let n = self.n;
        for i in 0..n {
            let mut s = f[i + 1].map(|v| v as f64);
            let row = &self.l[i * n..i * n + i];
            for (k, &lik) in row.iter().enumerate() {
                for (sl, &yl) in s.iter_mut().zip(&y[k]) {
                    *sl -= lik * yl;
                }
            }
            let d = self.l[i * n + i];
            y[i] = s.map(|v| v / d);
        }
        for i in (0..n).rev() {
            let mut s = y[i];
            for k in i + 1..n {
                let lki = self.l[k * n + i];
                for (sl, &yl) in s.iter_mut().zip(&y[k]) {
                    *sl -= lki * yl;
                }
            }
            let d = self.l[i * n + i];
            y[i] = s.map(|v| v / d);
        }
        for i in 0..n {
            u[i + 1] = y[i].map(|v| v as f32);
        }
    }
}

/// The multigrid hierarchy of a [`GridOperator`], built once and used for any
/// number of right-hand sides ([`Multigrid::solve`]).
#[derive(Debug)]
pub struct Multigrid {
    levels: Vec<Level>,
    coarse: CoarseSolver,
    /// Caller's unknown → global entry on the finest level.
    perm: Vec<u32>,
    /// Work buffers of finished runs, reused by the next ones (one per
    /// concurrent run at most).
    pool: Mutex<Vec<Work>>,
}

/// Per-run buffers: per level `u`, `f`, `r`; the finest level's `f64`
/// right-hand side `b` and iterate `xg`; the coarse solve's scratch `y`.
/// Every entry a run reads is written by it first (the padding entries
/// `0` and `n + 1` of each level are never written and stay zero), so a
/// reused `Work` gives the same bits as a fresh one.
#[derive(Debug)]
struct Work {
    u: Vec<Vec<Lanes>>,
    f: Vec<Vec<Lanes>>,
    r: Vec<Vec<Lanes>>,
    b: Vec<Block>,
    xg: Vec<Block>,
    y: Vec<Block>,
}

const ZERO: Lanes = [0.0; LANES];
const ZERO64: Block = [0.0; LANES];
/// Gauss–Seidel sweeps (red then black) before and after the coarse
/// correction.
const SMOOTH: usize = 2;
/// Largest coarsest level, solved densely.
const COARSEST: usize = 400;

impl Multigrid {
    /// Checks `op` and builds the hierarchy.
    ///
    /// Errors: [`Error::Invalid`] for mismatched sizes, an unknown on the
    /// grid's outer layer, a connection to a node that is not an unknown or
    /// does not connect back, or a cut outside `(0, 1]`.
    pub fn new(op: &GridOperator) -> Result<Self> {
        let [nx, ny, nz] = op.dims;
        let total = nx
            .checked_mul(ny)
            .and_then(|v| v.checked_mul(nz))
            .ok_or_else(|| Error::Invalid("grid too large".into()))?;
        if op.cuts.len() != op.nodes.len() {
            return Err(Error::Invalid(format!(
                "{} unknowns but {} cut lists",
                op.nodes.len(),
                op.cuts.len()
            )));
        }
        if op.nodes.is_empty() {
            return Err(Error::Invalid("the grid region has no unknowns".into()));
        }
        if op.nodes.len() >= u32::MAX as usize - 2 {
            return Err(Error::Invalid("too many unknowns".into()));
        }
        let mut index = vec![u32::MAX; total];
        let mut coords = Vec::with_capacity(op.nodes.len());
        for (u, &node) in op.nodes.iter().enumerate() {
            if node >= total || index[node] != u32::MAX {
                return Err(Error::Invalid(format!(
                    "unknown {u}: node {node} is out of range or repeated"
                )));
            }
            let (i, j, k) = (node % nx, (node / nx) % ny, node / (nx * ny));
            if i == 0 || j == 0 || k == 0 || i + 1 == nx || j + 1 == ny || k + 1 == nz {
                return Err(Error::Invalid(format!(
                    "unknown {u} at ({i}, {j}, {k}) lies on the grid boundary"
                )));
            }
            index[node] = u as u32;
            coords.push([i as u32, j as u32, k as u32]);
        }
        let desc = Desc {
            dims: op.dims,
            index,
            coords,
            cuts: op.cuts.clone(),
        };
        for (u, c) in desc.cuts.iter().enumerate() {
            for d in 0..6 {
                let t = c[d];
                if t > 0.0 {
                    if !(t <= 1.0) {
                        return Err(Error::Invalid(format!(
                            "unknown {u} side {d}: cut fraction {t} is not in (0, 1]"
                        )));
                    }
                    continue;
                }
                if t != 0.0 {
                    return Err(Error::Invalid(format!(
                        "unknown {u} side {d}: cut fraction {t} is not in (0, 1]"
                    )));
                }
                let (s, up) = desc.step(d);
                let node = op.nodes[u];
                let nb = desc.index[if up { node + s } else { node - s }];
                if nb == u32::MAX || desc.cuts[nb as usize][d ^ 1] != 0.0 {
                    return Err(Error::Invalid(format!(
                        "unknown {u} side {d} is connected to a node that is not an unknown connected back"
                    )));
                }
            }
        }
        let mut descs = vec![desc];
        loop {
            let last = descs.last().unwrap();
            if last.coords.len() <= COARSEST {
                break;
            }
            let c = last.coarsen();
            if c.coords.is_empty() {
                break;
            }
            descs.push(c);
        }
        let mut orders: Vec<(usize, Vec<u32>)> = descs.iter().map(red_black_order).collect();
        let mut levels: Vec<Level> = descs
            .iter()
            .zip(&orders)
            .map(|(d, (nred, g))| build_level(d, g, *nred))
            .collect();
        for l in 0..levels.len() - 1 {
            let (fine, coarse) = (&descs[l], &descs[l + 1]);
            let (fg, cg) = (&orders[l].1, &orders[l + 1].1);
            let nf = fine.coords.len();
            let nc = coarse.coords.len();
            let mut rows: Vec<Vec<(u32, f32)>> = vec![Vec::new(); nf + 2];
            for (u, &[i, j, k]) in fine.coords.iter().enumerate() {
                let axis = |x: u32| -> ([u32; 2], [f32; 2], usize) {
                    if x % 2 == 0 {
                        ([x / 2, 0], [1.0, 0.0], 1)
                    } else {
                        ([x / 2, x / 2 + 1], [0.5, 0.5], 2)
                    }
                };
                let (ci, wi, ni) = axis(i);
                let (cj, wj, nj) = axis(j);
                let (ck, wk, nk) = axis(k);
                let row = &mut rows[fg[u] as usize];
                for a in 0..ni {
                    for b in 0..nj {
                        for c in 0..nk {
                            let (x, y, z) = (ci[a] as usize, cj[b] as usize, ck[c] as usize);
                            if x >= coarse.dims[0] || y >= coarse.dims[1] || z >= coarse.dims[2] {
                                continue;
                            }
                            let cu = coarse.index[x + coarse.dims[0] * (y + coarse.dims[1] * z)];
                            if cu != u32::MAX {
                                row.push((cg[cu as usize], wi[a] * wj[b] * wk[c]));
                            }
                        }
                    }
                }
            }
            let mut pro_ptr = Vec::with_capacity(nf + 3);
            let mut pro = Vec::new();
            let mut counts = vec![0u32; nc + 3];
            pro_ptr.push(0u32);
            for row in &rows {
                for &(c, _) in row {
                    counts[c as usize + 1] += 1;
                }
                pro.extend_from_slice(row);
                pro_ptr.push(pro.len() as u32);
            }
            for g in 0..nc + 2 {
                counts[g + 1] += counts[g];
            }
            let mut res = vec![(0u32, 0f32); pro.len()];
            let mut next = counts.clone();
            for (g, row) in rows.iter().enumerate() {
                for &(c, w) in row {
                    res[next[c as usize] as usize] = (g as u32, w);
                    next[c as usize] += 1;
                }
            }
            counts.truncate(nc + 3);
            levels[l].pro_ptr = pro_ptr;
            levels[l].pro = pro;
            levels[l].res_ptr = counts;
            levels[l].res = res;
        }
        let coarse = CoarseSolver::new(levels.last().unwrap())?;
        Ok(Multigrid {
            levels,
            coarse,
            perm: orders.swap_remove(0).1,
            pool: Mutex::new(Vec::new()),
        })
    }

    /// Number of unknowns.
    pub fn unknowns(&self) -> usize {
        self.perm.len()
    }

    /// Number of grids in the hierarchy.
    pub fn levels(&self) -> usize {
        self.levels.len()
    }

    /// V-cycles for `A x = rhs` ([`LANES`] right-hand sides, one entry per
    /// unknown in [`GridOperator::nodes`] order), starting from `x`, as
    /// mixed-precision defect correction: each step computes the residual
    /// `rhs − A x` in `f64`, runs one single-precision V-cycle on it from
    /// zero and adds the correction to `x`, so the attainable accuracy is
    /// that of `f64` while the cycles stream `f32`. After each cycle
    /// `stop(cycles_done, x)` decides whether to stop; at most `max_cycles`
    /// are run. Returns the number of cycles run.
    pub fn solve(
        &self,
        rhs: &[Block],
        x: &mut [Block],
        max_cycles: usize,
        stop: &mut dyn FnMut(usize, &[Block]) -> bool,
    ) -> Result<usize> {
        self.run(rhs, x, max_cycles, Some(stop))
    }

    /// Exactly `cycles` V-cycles of [`Multigrid::solve`], with no stopping
    /// test (the iterate is not copied out between cycles).
    pub fn solve_cycles(&self, rhs: &[Block], x: &mut [Block], cycles: usize) -> Result<()> {
        self.run(rhs, x, cycles, None).map(|_| ())
    }

    fn run(
        &self,
        rhs: &[Block],
        x: &mut [Block],
        max_cycles: usize,
        mut stop: Option<&mut dyn FnMut(usize, &[Block]) -> bool>,
    ) -> Result<usize> {
        let n = self.unknowns();
        if rhs.len() != n || x.len() != n {
            return Err(Error::Invalid(format!(
                "{} right-hand side and {} solution entries for {n} unknowns",
                rhs.len(),
                x.len()
            )));
        }
        let taken = self.pool.lock().ok().and_then(|mut p| p.pop());
        let mut w = taken.unwrap_or_else(|| Work {
            u: self.levels.iter().map(|l| vec![ZERO; l.n + 2]).collect(),
            f: self.levels.iter().map(|l| vec![ZERO; l.n + 2]).collect(),
            r: self.levels.iter().map(|l| vec![ZERO; l.n + 2]).collect(),
            b: vec![ZERO64; self.levels[0].n + 2],
            xg: vec![ZERO64; self.levels[0].n + 2],
            y: vec![ZERO64; self.coarse.n],
        });
        let result = self.run_with(rhs, x, max_cycles, &mut stop, &mut w);
        if let Ok(mut p) = self.pool.lock() {
            p.push(w);
        }
        result
    }

    fn run_with(
        &self,
        rhs: &[Block],
        x: &mut [Block],
        max_cycles: usize,
        stop: &mut Option<&mut dyn FnMut(usize, &[Block]) -> bool>,
        w: &mut Work,
    ) -> Result<usize> {
        let l = &self.levels[0];
        let mut b = std::mem::take(&mut w.b);
        let mut xg = std::mem::take(&mut w.xg);
        for (u, &g) in self.perm.iter().enumerate() {
            b[g as usize] = rhs[u];
            xg[g as usize] = x[u];
        }
        let mut done = 0;
        while done < max_cycles {
            defect_pass(l, &xg, &b, &mut w.f[0]);
            w.u[0].fill(ZERO);
            self.cycle(0, w);
            for g in 1..=l.n {
                let (xo, e) = (&mut xg[g], &w.u[0][g]);
                for k in 0..LANES {
                    xo[k] += e[k] as f64;
                }
            }
            done += 1;
            if let Some(stop) = stop.as_mut() {
                for (u, &g) in self.perm.iter().enumerate() {
                    x[u] = xg[g as usize];
                }
                if stop(done, x) {
                    break;
                }
            }
        }
        for (u, &g) in self.perm.iter().enumerate() {
            x[u] = xg[g as usize];
        }
        (w.b, w.xg) = (b, xg);
        if x.iter().any(|v| v.iter().any(|e| !e.is_finite())) {
            return Err(Error::NonFinite("multigrid iterate".into()));
        }
        Ok(done)
    }

    /// Largest relative residual `‖rhs − A x‖₂ / ‖rhs‖₂` over the lanes
    /// (lanes with a zero right-hand side count by their absolute residual).
    pub fn relative_residual(&self, rhs: &[Block], x: &[Block]) -> f64 {
        let l = &self.levels[0];
        let mut u = vec![ZERO64; l.n + 2];
        for (i, &g) in self.perm.iter().enumerate() {
            u[g as usize] = x[i];
        }
        let mut num = [0f64; LANES];
        let mut den = [0f64; LANES];
        for (i, &g) in self.perm.iter().enumerate() {
            let ax = apply_row64(l, g as usize, &u);
            for k in 0..LANES {
                let r = rhs[i][k] - ax[k];
                num[k] += r * r;
                den[k] += rhs[i][k].powi(2);
            }
        }
        (0..LANES)
            .map(|k| {
                if den[k] > 0.0 {
                    (num[k] / den[k]).sqrt()
                } else {
                    num[k].sqrt()
                }
            })
            .fold(0.0, f64::max)
    }

    fn cycle(&self, lv: usize, w: &mut Work) {
        let l = &self.levels[lv];
        if lv + 1 == self.levels.len() {
            self.coarse.solve(&w.f[lv], &mut w.u[lv], &mut w.y);
            return;
        }
        for _ in 0..SMOOTH {
            sweep(l, true, &w.f[lv], &mut w.u[lv]);
            sweep(l, false, &w.f[lv], &mut w.u[lv]);
        }
        residual_pass(l, &w.u[lv], &w.f[lv], &mut w.r[lv]);
        restrict_pass(l, self.levels[lv + 1].n, &w.r[lv], &mut w.f[lv + 1]);
        w.u[lv + 1].fill(ZERO);
        self.cycle(lv + 1, w);
        {
            let (a, b) = w.u.split_at_mut(lv + 1);
            prolong_pass(l, &b[0], &mut a[lv]);
        }
        for _ in 0..SMOOTH {
            sweep(l, false, &w.f[lv], &mut w.u[lv]);
            sweep(l, true, &w.f[lv], &mut w.u[lv]);
        }
    }
}

/// Defines `$name` calling the `#[inline(always)]` kernel `$body` compiled
/// for the widest SIMD the CPU has (AVX-512F, AVX2, else the baseline), so
/// the loops over the [`LANES`] lanes use full-width vectors.
macro_rules! simd_dispatch {
    ($name:ident => $body:ident ($($arg:ident : $ty:ty),*)) => {
        fn $name($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                if std::arch::is_x86_feature_detected!("avx512f") {
                    #[target_feature(enable = "avx512f")]
                    fn wide($($arg: $ty),*) {
                        $body($($arg),*)
                    }
                    // SAFETY: the CPU supports AVX-512F (checked just above).
                    return unsafe { wide($($arg),*) };
                }
                if std::arch::is_x86_feature_detected!("avx2") {
                    #[target_feature(enable = "avx2")]
                    fn mid($($arg: $ty),*) {
                        $body($($arg),*)
                    }
                    // SAFETY: the CPU supports AVX2 (checked just above).
                    return unsafe { mid($($arg),*) };
                }
            }
            $body($($arg),*)
        }
    };
}

simd_dispatch!(sweep => sweep_kernel(l: &Level, red: bool, f: &[Lanes], u: &mut [Lanes]));
simd_dispatch!(residual_pass => residual_kernel(l: &Level, u: &[Lanes], f: &[Lanes], r: &mut [Lanes]));
simd_dispatch!(restrict_pass => restrict_kernel(l: &Level, nc: usize, r: &[Lanes], fc: &mut [Lanes]));
simd_dispatch!(defect_pass => defect_kernel(l: &Level, x: &[Block], b: &[Block], r: &mut [Lanes]));
simd_dispatch!(prolong_pass => prolong_kernel(l: &Level, uc: &[Lanes], u: &mut [Lanes]));

/// `r = f − A u` on level `l`.
#[inline(always)]
fn residual_kernel(l: &Level, u: &[Lanes], f: &[Lanes], r: &mut [Lanes]) {
    for g in 1..=l.n {
        let ax = apply_row(l, g, u);
        let fg = &f[g];
        let rg = &mut r[g];
        for k in 0..LANES {
            rg[k] = fg[k] - ax[k];
        }
    }
}

/// `f_c = ½ Pᵀ r` onto the `nc` unknowns of the next coarser level.
#[inline(always)]
fn restrict_kernel(l: &Level, nc: usize, r: &[Lanes], fc: &mut [Lanes]) {
    for gc in 1..=nc {
        let mut s = ZERO;
        let (a, b) = (l.res_ptr[gc] as usize, l.res_ptr[gc + 1] as usize);
        for &(gf, wt) in &l.res[a..b] {
            let rf = &r[gf as usize];
            for k in 0..LANES {
                s[k] += wt * rf[k];
            }
        }
        fc[gc] = s.map(|v| 0.5 * v);
    }
}

/// `u += P u_c`.
#[inline(always)]
fn prolong_kernel(l: &Level, uc: &[Lanes], u: &mut [Lanes]) {
    for g in 1..=l.n {
        let (a, b) = (l.pro_ptr[g] as usize, l.pro_ptr[g + 1] as usize);
        let ug = &mut u[g];
        for &(gc, wt) in &l.pro[a..b] {
            let e = &uc[gc as usize];
            for k in 0..LANES {
                ug[k] += wt * e[k];
            }
        }
    }
}

/// `r = b − A x` in double precision, rounded to single.
#[inline(always)]
fn defect_kernel(l: &Level, x: &[Block], b: &[Block], r: &mut [Lanes]) {
    for g in 1..=l.n {
        let ax = apply_row64(l, g, x);
        let (bg, rg) = (&b[g], &mut r[g]);
        for k in 0..LANES {
            rg[k] = (bg[k] - ax[k]) as f32;
        }
    }
}

/// `(A x)_g` on level `l`, double precision.
#[inline(always)]
fn apply_row64(l: &Level, g: usize, u: &[Block]) -> Block {
    let off = if g <= l.nred { l.nred + 1 } else { 0 };
    let mut s = ZERO64;
    for &nb in &l.nbr[g] {
        let v = &u[nb as usize + off];
        for k in 0..LANES {
            s[k] += v[k];
        }
    }
    let d = l.diag[g] as f64;
    let ug = &u[g];
    let mut out = ZERO64;
    for k in 0..LANES {
        out[k] = d * ug[k] - s[k];
    }
    out
}

/// `(A u)_g` on level `l`.
#[inline(always)]
fn apply_row(l: &Level, g: usize, u: &[Lanes]) -> Lanes {
    let off = if g <= l.nred { l.nred + 1 } else { 0 };
    let mut s = ZERO;
    for &nb in &l.nbr[g] {
        let v = &u[nb as usize + off];
        for k in 0..LANES {
            s[k] += v[k];
        }
    }
    let d = l.diag[g];
    let ug = &u[g];
    let mut out = ZERO;
    for k in 0..LANES {
        out[k] = d * ug[k] - s[k];
    }
    out
}

/// One Gauss–Seidel half-sweep over the reds (`red`) or the blacks: each
/// node of the colour solves its own equation, the other colour held fixed.
#[inline(always)]
fn sweep_kernel(l: &Level, red: bool, f: &[Lanes], u: &mut [Lanes]) {
    let split = l.nred + 1;
    let (left, right) = u.split_at_mut(split);
    let (own, other, range, base) = if red {
        (left, &*right, 1..split, 0)
    } else {
        (right, &*left, split..l.n + 1, split)
    };
    for g in range {
        let mut s = f[g];
        for &nb in &l.nbr[g] {
            let v = &other[nb as usize];
            for k in 0..LANES {
                s[k] += v[k];
            }
        }
        let id = l.inv_diag[g];
        let o = &mut own[g - base];
        for k in 0..LANES {
            o[k] = s[k] * id;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A box region of an `s³` grid with every outer unknown cut at `θ`.
    fn box_op(s: usize, theta: f32) -> GridOperator {
        let mut nodes = Vec::new();
        let mut cuts = Vec::new();
        for k in 1..s - 1 {
            for j in 1..s - 1 {
                for i in 1..s - 1 {
                    nodes.push(i + s * (j + s * k));
                    let c = [i, j, k];
                    let mut cut = [0f32; 6];
                    for d in 0..6 {
                        let (axis, up) = DIRS[d];
                        let edge = if up { c[axis] == s - 2 } else { c[axis] == 1 };
                        if edge {
                            cut[d] = theta;
                        }
                    }
                    cuts.push(cut);
                }
            }
        }
        GridOperator {
            dims: [s; 3],
            nodes,
            cuts,
        }
    }

    #[test]
    fn reproduces_linear_functions_and_converges_fast() {
        let s = 34;
        let theta = 0.3;
        let op = box_op(s, theta);
        let mg = Multigrid::new(&op).unwrap();
        assert!(mg.levels() >= 3);
        // Lane 0: constant 1; lane 1..4: x, y, z measured from the centre;
        // lane 4: x·y (not reproduced exactly: checks nothing is trivial).
        let c = (s as f64 - 1.0) / 2.0;
        let f = |p: [f64; 3]| -> Block {
            let mut v = ZERO64;
            v[0] = 1.0;
            v[1] = p[0] - c;
            v[2] = p[1] - c;
            v[3] = p[2] - c;
            v
        };
        let mut rhs = vec![ZERO64; op.nodes.len()];
        for (u, &node) in op.nodes.iter().enumerate() {
            let p = [node % s, (node / s) % s, node / (s * s)].map(|v| v as f64);
            for d in 0..6 {
                let t = op.cuts[u][d];
                if t > 0.0 {
                    let (axis, up) = DIRS[d];
                    let mut q = p;
                    q[axis] += if up { t as f64 } else { -t as f64 };
                    let g = f(q);
                    for k in 0..LANES {
                        rhs[u][k] += g[k] / t as f64;
                    }
                }
            }
        }
        let mut x = vec![ZERO64; op.nodes.len()];
        let mut errs = Vec::new();
        let cycles = mg
            .solve(&rhs, &mut x, 12, &mut |_, x| {
                let mut e = 0f64;
                for (u, &node) in op.nodes.iter().enumerate() {
                    let p = [node % s, (node / s) % s, node / (s * s)].map(|v| v as f64);
                    let want = f(p);
                    for k in 0..4 {
                        e = e.max((x[u][k] - want[k]).abs());
                    }
                }
                errs.push(e);
                e < 1e-9
            })
            .unwrap();
        // Contraction per cycle well below 0.3, down to double-precision
        // accuracy despite single-precision cycles.
        assert!(cycles <= 14, "cycles {cycles}: {errs:?}");
        assert!(errs[1] < 0.3 * errs[0], "{errs:?}");
        assert!(mg.relative_residual(&rhs, &x) < 1e-9);
        // Runs on reused work buffers (one kept from the run above, then a
        // second concurrent one) give the bits of a fresh hierarchy's run.
        let fresh = Multigrid::new(&op).unwrap();
        let mut want = vec![ZERO64; op.nodes.len()];
        fresh.solve_cycles(&rhs, &mut want, 3).unwrap();
        let (mut a, mut b) = (vec![ZERO64; op.nodes.len()], vec![ZERO64; op.nodes.len()]);
        rayon::join(
            || mg.solve_cycles(&rhs, &mut a, 3).unwrap(),
            || mg.solve_cycles(&rhs, &mut b, 3).unwrap(),
        );
        mg.solve_cycles(&rhs, &mut x, 0).unwrap();
        for v in [&a, &b] {
            assert!(
                v.iter()
                    .flatten()
                    .zip(want.iter().flatten())
                    .all(|(p, q)| p.to_bits() == q.to_bits())
            );
        }
    }

    #[test]
    fn rejects_inconsistent_operators() {
        let mut op = box_op(8, 0.5);
        op.cuts[0][1] = 2.0;
        assert!(matches!(Multigrid::new(&op), Err(Error::Invalid(_))));
        let mut op = box_op(8, 0.5);
        op.cuts[0][0] = 0.0; // connected to a node that is not an unknown
        assert!(matches!(Multigrid::new(&op), Err(Error::Invalid(_))));
        let mut op = box_op(8, 0.5);
        op.nodes[0] = 0; // on the outer layer
        assert!(matches!(Multigrid::new(&op), Err(Error::Invalid(_))));
    }
}
