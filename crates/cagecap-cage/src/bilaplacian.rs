//! The bi-Laplacian grid solve behind [`crate::biharmonic_coordinates`] and
//! [`crate::bounded_biharmonic_weights`]; the discretization is described
//! in the `harmonic` module docs ("Biharmonic").
//!
//! Unknowns are the grid nodes inside the cage (the same as for harmonic
//! coordinates). The energy is `E(u) = ‖K u − d‖²` over two kinds of rows:
//!
//! - every inside node `i`: the embedded-boundary Laplacian
//!   `(A u)_i − Σ_cuts φ/θ` of `cagecap_solve::multigrid` (Dirichlet values
//!   at the exact cage crossings);
//! - every outside node `o` next to an inside one: the 7-point Laplacian
//!   `6 g_o − Σ_n u_n`, with `u_n` the unknown at an inside neighbour and
//!   the mean value coordinates `g` at the node itself and its outside
//!   neighbours (the second boundary condition).
//!
//! Normal equations `KᵀK u = Kᵀ d`, matrix-free, solved per block of
//! [`LANES`] cage vertices by conjugate gradients preconditioned with
//! `B²`, `B` one V-cycle of the harmonic multigrid (`A⁻² ≈ (KᵀK)⁻¹`: the
//! inside rows are `A`).

use crate::cage::Cage;
use crate::harmonic::{
    Cut, GridOptions, GridReport, Term, build_grid, cells_near_cage, evaluate_plan,
    harmonic_operator, interpolation_plan,
};
use crate::weights::DenseWeights;
use crate::{Error, Result};
use cagecap_solve::multigrid::{Block, LANES, MIN_CUT, Multigrid};
use glam::DVec3;
use rayon::prelude::*;

const ZERO: Block = [0.0; LANES];
/// Rounds of the primal–dual active-set method (bounded weights).
const ACTIVE_SET_ROUNDS: usize = 12;
/// Inner tolerance of the active-set rounds whose active set still moves.
const LOOSE: f64 = 1e-3;
/// Fraction of the entries whose change marks the active set as moving.
const SETTLED: f64 = 1e-3;

/// The assembled operator: everything a block solve needs.
pub(crate) struct Setup {
    pub(crate) m: usize,
    /// Diagonal of `A` per unknown (`Σ_sides 1` or `1/θ`).
    pub(crate) diag: Vec<f64>,
    /// Connected neighbours of each unknown (`u32::MAX` on a cut side).
    pub(crate) nbr: Vec<[u32; 6]>,
    /// Cut sides, grouped by unknown (ascending).
    pub(crate) cuts: Vec<Cut>,
    /// Outside rows: their inside neighbours, CSR.
    pub(crate) row_ptr: Vec<u32>,
    pub(crate) row_in: Vec<u32>,
    /// Per unknown, its outside rows, CSR.
    pub(crate) unk_ptr: Vec<u32>,
    pub(crate) unk_rows: Vec<u32>,
    /// Per outside row, the data `d_o = Σ_{outside n} g_n − 6 g_o` for every
    /// cage vertex (row-major, `m` per row).
    pub(crate) row_data: Vec<f64>,
    /// The harmonic multigrid (preconditioner).
    pub(crate) mg: Multigrid,
    /// Grid coordinates of each unknown (for the linear-precision measure).
    pub(crate) coords: Vec<[f64; 3]>,
}

impl Setup {
    fn nu(&self) -> usize {
        self.diag.len()
    }
    fn outside_rows(&self) -> usize {
        self.row_ptr.len() - 1
    }

    /// `y = A v`.
    fn apply_a(&self, v: &[Block], y: &mut [Block]) {
        for (u, yu) in y.iter_mut().enumerate() {
            let d = self.diag[u];
            let mut s = v[u].map(|x| d * x);
            for &n in &self.nbr[u] {
                if n != u32::MAX {
                    let vn = &v[n as usize];
                    for k in 0..LANES {
                        s[k] -= vn[k];
                    }
                }
            }
            *yu = s;
        }
    }

    /// `y_o = (K v)_o = −Σ_{inside n} v_n` on the outside rows.
    fn apply_outside(&self, v: &[Block], y: &mut [Block]) {
        for (o, yo) in y.iter_mut().enumerate() {
            let mut s = ZERO;
            for &n in &self.row_in[self.row_ptr[o] as usize..self.row_ptr[o + 1] as usize] {
                let vn = &v[n as usize];
                for k in 0..LANES {
                    s[k] -= vn[k];
                }
            }
            *yo = s;
        }
    }

    /// `out = KᵀK v`; `av` (unknowns) and `yo` (outside rows) are scratch.
    fn apply_normal(&self, v: &[Block], out: &mut [Block], av: &mut [Block], yo: &mut [Block]) {
        self.apply_a(v, av);
        self.apply_a(av, out);
        self.apply_outside(v, yo);
        self.add_outside_transpose(yo, out);
    }

    /// `out += K_outᵀ y` (for each outside row, `−y_o` at each of its inside
    /// neighbours).
    fn add_outside_transpose(&self, y: &[Block], out: &mut [Block]) {
        for (u, ou) in out.iter_mut().enumerate() {
            for &o in &self.unk_rows[self.unk_ptr[u] as usize..self.unk_ptr[u + 1] as usize] {
                let yr = &y[o as usize];
                for k in 0..LANES {
                    ou[k] -= yr[k];
                }
            }
        }
    }

    /// The inside rows' data `d_i = Σ_cuts φ/θ` for the block of cage
    /// vertices starting at `j0`.
    fn inside_data(&self, j0: usize) -> Vec<Block> {
        let mut d = vec![ZERO; self.nu()];
        for cut in &self.cuts {
            for (&v, &b) in cut.verts.iter().zip(&cut.bary) {
                let lane = (v as usize).wrapping_sub(j0);
                if lane < LANES {
                    d[cut.unknown as usize][lane] += b / cut.theta as f64;
                }
            }
        }
        d
    }

    /// The outside rows' data for the block starting at `j0`.
    fn outside_data(&self, j0: usize) -> Vec<Block> {
        let width = LANES.min(self.m - j0);
        (0..self.outside_rows())
            .map(|o| {
                let mut b = ZERO;
                b[..width]
                    .copy_from_slice(&self.row_data[o * self.m + j0..o * self.m + j0 + width]);
                b
            })
            .collect()
    }

    /// `Kᵀ d` for the block starting at `j0`.
    pub(crate) fn rhs(&self, j0: usize) -> Vec<Block> {
        let din = self.inside_data(j0);
        let dout = self.outside_data(j0);
        let mut out = vec![ZERO; self.nu()];
        self.apply_a(&din, &mut out);
        self.add_outside_transpose(&dout, &mut out);
        out
    }

    /// The energy `‖K u − d‖²` per lane (block starting at `j0`).
    #[cfg(test)]
    pub(crate) fn energy(&self, j0: usize, u: &[Block]) -> Block {
        let din = self.inside_data(j0);
        let dout = self.outside_data(j0);
        let mut au = vec![ZERO; self.nu()];
        self.apply_a(u, &mut au);
        let mut yo = vec![ZERO; self.outside_rows()];
        self.apply_outside(u, &mut yo);
        let mut e = ZERO;
        for (a, d) in au.iter().zip(&din).chain(yo.iter().zip(&dout)) {
            for k in 0..LANES {
                e[k] += (a[k] - d[k]).powi(2);
            }
        }
        e
    }
}

/// Builds the operator of the cage's grid (see the module docs); also
/// returns the interpolation plan of `points` (which checks enclosure).
pub(crate) fn setup(
    cage: &Cage,
    points: &[[f64; 3]],
    options: &GridOptions,
) -> Result<(Setup, Vec<Vec<(Term, f64)>>, [usize; 3], f64)> {
    let grid = build_grid(cage, options.resolution)?;
    let bvh = cagecap_geom::bvh::TriangleBvh::new(cage.mesh())?;
    let m = cage.vertex_count();
    let (op, cuts, index) = harmonic_operator(&grid, &bvh, cage);
    let near = cells_near_cage(&grid, cage);
    let plan = interpolation_plan(&grid, &bvh, cage, &index, &near, points)?;
    let mg = Multigrid::new(&op).map_err(|e| Error::Invalid(format!("biharmonic grid: {e}")))?;
    let [nx, ny, nz] = grid.dims;
    let strides = [1, nx, nx * ny];
    let nu = op.nodes.len();
    let mut diag = vec![0.0; nu];
    let mut nbr = vec![[u32::MAX; 6]; nu];
    for (u, &id) in op.nodes.iter().enumerate() {
        for d in 0..6 {
            let t = op.cuts[u][d];
            if t > 0.0 {
                diag[u] += 1.0 / t.max(MIN_CUT) as f64;
            } else {
                diag[u] += 1.0;
                let s = strides[d / 2];
                nbr[u][d] = index[if d % 2 == 1 { id + s } else { id - s }];
            }
        }
    }
    // Outside rows: outside nodes with an inside 6-neighbour, in node order.
    let total = index.len();
    let in_grid = |id: usize, d: usize| -> Option<usize> {
        let c = [id % nx, (id / nx) % ny, id / (nx * ny)];
        let (a, up) = (d / 2, d % 2 == 1);
        let n = [nx, ny, nz][a];
        if up {
            (c[a] + 1 < n).then(|| id + strides[a])
        } else {
            (c[a] > 0).then(|| id - strides[a])
        }
    };
    let mut row_of = vec![u32::MAX; total];
    let mut rows: Vec<usize> = Vec::new();
    for &id in &op.nodes {
        for d in 0..6 {
            if let Some(n) = in_grid(id, d)
                && index[n] == u32::MAX
            {
                row_of[n] = 0;
            }
        }
    }
    for (id, r) in row_of.iter_mut().enumerate() {
        if *r == 0 {
            *r = rows.len() as u32;
            rows.push(id);
        }
    }
    let mut row_ptr = vec![0u32];
    let mut row_in = Vec::new();
    // Band: the rows and their outside neighbours, where MVC are needed.
    let mut band_of = vec![u32::MAX; total];
    let mut band: Vec<usize> = Vec::new();
    let mut mark = |id: usize, band: &mut Vec<usize>| {
        if band_of[id] == u32::MAX {
            band_of[id] = band.len() as u32;
            band.push(id);
        }
    };
    for &o in &rows {
        mark(o, &mut band);
        for d in 0..6 {
            if let Some(n) = in_grid(o, d) {
                if index[n] != u32::MAX {
                    row_in.push(index[n]);
                } else {
                    mark(n, &mut band);
                }
            }
        }
        row_ptr.push(row_in.len() as u32);
    }
    let mut unk_lists: Vec<Vec<u32>> = vec![Vec::new(); nu];
    for o in 0..rows.len() {
        for &u in &row_in[row_ptr[o] as usize..row_ptr[o + 1] as usize] {
            unk_lists[u as usize].push(o as u32);
        }
    }
    let mut unk_ptr = vec![0u32];
    let mut unk_rows = Vec::new();
    for l in unk_lists {
        unk_rows.extend(l);
        unk_ptr.push(unk_rows.len() as u32);
    }
    let pts: Vec<[f64; 3]> = band.iter().map(|&id| grid.node(id).to_array()).collect();
    let g = crate::mvc::mean_value_coordinates(cage, &pts).values;
    let mut row_data = vec![0.0; rows.len() * m];
    row_data
        .par_chunks_mut(m)
        .zip(rows.par_iter())
        .for_each(|(out, &o)| {
            let b = band_of[o] as usize;
            for (x, &v) in out.iter_mut().zip(&g[b * m..(b + 1) * m]) {
                *x = -6.0 * v;
            }
            for d in 0..6 {
                if let Some(n) = in_grid(o, d)
                    && index[n] == u32::MAX
                {
                    let b = band_of[n] as usize;
                    for (x, &v) in out.iter_mut().zip(&g[b * m..(b + 1) * m]) {
                        *x += v;
                    }
                }
            }
        });
    let coords = op
        .nodes
        .iter()
        .map(|&id| grid.node(id).to_array())
        .collect();
    Ok((
        Setup {
            m,
            diag,
            nbr,
            cuts,
            row_ptr,
            row_in,
            unk_ptr,
            unk_rows,
            row_data,
            mg,
            coords,
        },
        plan,
        grid.dims,
        grid.h,
    ))
}

fn dot(a: &[Block], b: &[Block]) -> Block {
    let mut s = ZERO;
    for (x, y) in a.iter().zip(b) {
        for k in 0..LANES {
            s[k] += x[k] * y[k];
        }
    }
    s
}

/// Lanes held fixed at a node: bit `k` set when lane `k` is fixed.
type Mask = u16;

fn apply_mask(v: &mut [Block], fixed: Option<&[Mask]>) {
    if let Some(f) = fixed {
        for (x, &m) in v.iter_mut().zip(f) {
            if m != 0 {
                for (k, xk) in x.iter_mut().enumerate() {
                    if m >> k & 1 == 1 {
                        *xk = 0.0;
                    }
                }
            }
        }
    }
}

/// Conjugate gradients on `KᵀK x = rhs` over the free entries (lanes not
/// fixed by `fixed`), from `x`, preconditioned by two V-cycles; stops per
/// lane when the preconditioned residual is within `tol` at every node.
/// Returns (iterations, largest `‖r‖/bnorm`).
fn pcg(
    s: &Setup,
    rhs: &[Block],
    x: &mut [Block],
    fixed: Option<&[Mask]>,
    bnorm: &Block,
    tol: f64,
    max_it: usize,
) -> Result<(usize, f64)> {
    let nu = s.nu();
    let mut av = vec![ZERO; nu];
    let mut yo = vec![ZERO; s.outside_rows()];
    let mut q = vec![ZERO; nu];
    s.apply_normal(x, &mut q, &mut av, &mut yo);
    let mut r: Vec<Block> = rhs
        .iter()
        .zip(&q)
        .map(|(b, a)| std::array::from_fn(|k| b[k] - a[k]))
        .collect();
    apply_mask(&mut r, fixed);
    let precondition = |r: &[Block], z: &mut [Block]| -> Result<()> {
        let mut t = vec![ZERO; nu];
        let err = |e: cagecap_solve::Error| Error::Invalid(format!("biharmonic grid: {e}"));
        s.mg.solve_cycles(r, &mut t, 1).map_err(err)?;
        z.fill(ZERO);
        s.mg.solve_cycles(&t, z, 1).map_err(err)?;
        apply_mask(z, fixed);
        Ok(())
    };
    let mut z = vec![ZERO; nu];
    precondition(&r, &mut z)?;
    let mut p = z.clone();
    let mut rz = dot(&r, &z);
    let rel = |r: &[Block]| -> Block {
        let rr = dot(r, r);
        std::array::from_fn(|k| {
            if bnorm[k] > 0.0 {
                rr[k].sqrt() / bnorm[k]
            } else {
                0.0
            }
        })
    };
    // `z = P r ≈ (KᵀK)⁻¹ r` estimates the error of each weight, so a lane
    // stops once it is within `tol` at every node.
    let est = |z: &[Block]| -> Block {
        let mut e = ZERO;
        for zu in z {
            for k in 0..LANES {
                e[k] = e[k].max(zu[k].abs());
            }
        }
        e
    };
    let mut it = 0;
    loop {
        let e = est(&z);
        if e.iter().all(|&v| v <= tol) || it >= max_it {
            let worst = rel(&r).iter().copied().fold(0.0, f64::max);
            return Ok((it, worst));
        }
        it += 1;
        s.apply_normal(&p, &mut q, &mut av, &mut yo);
        apply_mask(&mut q, fixed);
        let pq = dot(&p, &q);
        let alpha: Block = std::array::from_fn(|k| {
            if e[k] > tol && pq[k] > 0.0 {
                rz[k] / pq[k]
            } else {
                0.0
            }
        });
        for u in 0..nu {
            for k in 0..LANES {
                x[u][k] += alpha[k] * p[u][k];
                r[u][k] -= alpha[k] * q[u][k];
            }
        }
        precondition(&r, &mut z)?;
        let rz_new = dot(&r, &z);
        let beta: Block = std::array::from_fn(|k| {
            if alpha[k] != 0.0 && rz[k] != 0.0 {
                rz_new[k] / rz[k]
            } else {
                0.0
            }
        });
        for u in 0..nu {
            for k in 0..LANES {
                p[u][k] = z[u][k] + beta[k] * p[u][k];
            }
        }
        rz = rz_new;
    }
}

/// Node values of one block of cage vertices (starting at `j0`), with the
/// solver's iterations and final relative residual.
pub(crate) fn solve_block(
    s: &Setup,
    j0: usize,
    options: &GridOptions,
    bounded: bool,
) -> Result<(Vec<Block>, usize, f64)> {
    let nu = s.nu();
    let width = LANES.min(s.m - j0);
    let rhs = s.rhs(j0);
    let bnorm = dot(&rhs, &rhs).map(f64::sqrt);
    let mut x = vec![ZERO; nu];
    // The bounded weights' first solve only proposes the first active set.
    let first_tol = if bounded {
        options.tolerance.max(LOOSE)
    } else {
        options.tolerance
    };
    let (mut iterations, mut residual) = pcg(
        s,
        &rhs,
        &mut x,
        None,
        &bnorm,
        first_tol,
        options.max_iterations,
    )?;
    if !bounded {
        return Ok((x, iterations, residual));
    }
    // Primal–dual active set (Hintermüller, Ito, Kunisch 2002) per lane on
    // the bounds 0 ≤ w ≤ 1: a node leaves a bound when the energy's
    // gradient says it wants to move inward, enters it when the iterate
    // crosses it.
    let mut lower = vec![0 as Mask; nu];
    let mut upper = vec![0 as Mask; nu];
    let lanes: Mask = if width == LANES {
        Mask::MAX
    } else {
        (1 << width) - 1
    };
    let mut av = vec![ZERO; nu];
    let mut yo = vec![ZERO; s.outside_rows()];
    let mut grad = vec![ZERO; nu];
    // Inner solves to `LOOSE` while the active set still moves by more than
    // `SETTLED` of the entries (their solutions only decide the next active
    // set), then to the requested tolerance; a last tight solve if the
    // rounds ended on a loose one. At 64 nodes on crane frame 0 in its
    // 141-vertex cage this cut the worst block from 303 to 123 CG
    // iterations; the weights moved by at most 3.3e-4.
    let mut loose = true;
    let mut fixed: Vec<Mask> = vec![0; nu];
    for _ in 0..ACTIVE_SET_ROUNDS {
        s.apply_normal(&x, &mut grad, &mut av, &mut yo);
        let mut changes = 0usize;
        for u in 0..nu {
            let (mut lo, mut hi) = (lower[u], upper[u]);
            for k in 0..width {
                let bit: Mask = 1 << k;
                let g = grad[u][k] - rhs[u][k];
                if lo & bit != 0 {
                    if g < 0.0 {
                        lo &= !bit;
                    }
                } else if hi & bit != 0 {
                    if g > 0.0 {
                        hi &= !bit;
                    }
                } else if x[u][k] < 0.0 {
                    lo |= bit;
                } else if x[u][k] > 1.0 {
                    hi |= bit;
                }
            }
            lo &= lanes;
            hi &= lanes;
            changes += ((lo ^ lower[u]) | (hi ^ upper[u])).count_ones() as usize;
            lower[u] = lo;
            upper[u] = hi;
        }
        if changes == 0 {
            break;
        }
        for (f, (a, b)) in fixed.iter_mut().zip(lower.iter().zip(&upper)) {
            *f = a | b;
        }
        for u in 0..nu {
            for k in 0..width {
                if lower[u] >> k & 1 == 1 {
                    x[u][k] = 0.0;
                } else if upper[u] >> k & 1 == 1 {
                    x[u][k] = 1.0;
                }
            }
        }
        loose = changes as f64 > SETTLED * (nu * width) as f64;
        let tol = if loose {
            options.tolerance.max(LOOSE)
        } else {
            options.tolerance
        };
        let (it, res) = pcg(
            s,
            &rhs,
            &mut x,
            Some(&fixed),
            &bnorm,
            tol,
            options.max_iterations,
        )?;
        iterations += it;
        residual = res;
    }
    if loose {
        let (it, res) = pcg(
            s,
            &rhs,
            &mut x,
            Some(&fixed),
            &bnorm,
            options.tolerance,
            options.max_iterations,
        )?;
        iterations += it;
        residual = res;
    }
    for xu in x.iter_mut() {
        for v in xu[..width].iter_mut() {
            *v = v.clamp(0.0, 1.0);
        }
    }
    Ok((x, iterations, residual))
}

/// Biharmonic coordinates (`bounded = false`) or bounded biharmonic
/// weights (`bounded = true`) at `points`.
pub(crate) fn biharmonic_grid(
    cage: &Cage,
    points: &[[f64; 3]],
    options: &GridOptions,
    bounded: bool,
) -> Result<(DenseWeights, GridReport)> {
    let (s, plan, dims, spacing) = setup(cage, points, options)?;
    let m = s.m;
    let nu = s.nu();
    let blocks = m.div_ceil(LANES);
    // Per block: the point values, iterations, residual and per-node sums
    // (Σ w, Σ w c) for the partition and linear-precision measures.
    type Solved = (Vec<Block>, usize, f64, Vec<[f64; 4]>);
    let solved: Vec<Solved> = (0..blocks)
        .into_par_iter()
        .map(|blk| {
            let j0 = blk * LANES;
            let width = LANES.min(m - j0);
            let (x, it, res) = solve_block(&s, j0, options, bounded)?;
            let sums = x
                .iter()
                .map(|xu| {
                    let mut acc = [0.0; 4];
                    for (k, &v) in xu[..width].iter().enumerate() {
                        let c = cage.positions()[j0 + k];
                        acc[0] += v;
                        for a in 0..3 {
                            acc[1 + a] += v * c[a];
                        }
                    }
                    acc
                })
                .collect();
            let vals = evaluate_plan(&plan, &x, j0);
            Ok((vals, it, res, sums))
        })
        .collect::<Result<_>>()?;
    let mut out = DenseWeights::zeros(points.len(), m);
    let (mut iterations, mut residual) = (0, 0f64);
    let mut sums = vec![[0.0; 4]; nu];
    for (blk, (vals, it, res, bs)) in solved.iter().enumerate() {
        iterations = iterations.max(*it);
        residual = residual.max(*res);
        let j0 = blk * LANES;
        let width = LANES.min(m - j0);
        for (row, v) in out.values.chunks_mut(m).zip(vals) {
            row[j0..j0 + width].copy_from_slice(&v[..width]);
        }
        for (a, b) in sums.iter_mut().zip(bs) {
            for k in 0..4 {
                a[k] += b[k];
            }
        }
    }
    let (lo, hi) = cagecap_geom::geometry::bounding_box(cage.positions());
    let diag = (DVec3::from(hi) - DVec3::from(lo)).length();
    let (mut partition_error, mut linear_error) = (0f64, 0f64);
    for (sm, c) in sums.iter().zip(&s.coords) {
        partition_error = partition_error.max((sm[0] - 1.0).abs());
        let e = DVec3::new(sm[1] - c[0], sm[2] - c[1], sm[3] - c[2]).length();
        linear_error = linear_error.max(e / diag);
    }
    // Rows sum to one within the solver's tolerance (biharmonic) or by the
    // bounded weights' normalization (Jacobson et al. 2011 normalize after
    // the solve).
    out.values.par_chunks_mut(m).for_each(|row| {
        if bounded {
            // Barycentric coordinates of cage crossings can round to −1e-17.
            for v in row.iter_mut() {
                *v = v.max(0.0);
            }
        }
        let s: f64 = row.iter().sum();
        if s > 0.0 {
            for v in row.iter_mut() {
                *v /= s;
            }
        }
    });
    Ok((
        out,
        GridReport {
            dims,
            spacing,
            unknowns: nu,
            iterations,
            residual,
            partition_error,
            linear_error,
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{biharmonic_coordinates, bounded_biharmonic_weights};

    /// A torus cage (48 vertices, three blocks of lanes): not convex, so
    /// biharmonic coordinates go negative somewhere.
    fn torus_cage() -> Cage {
        let (p, f) = cagecap_testkit::shapes::torus(1.0, 0.45, 8, 6);
        Cage::new(cagecap_geom::TriMesh::new(p, f).unwrap())
            .unwrap()
            .0
    }

    /// Points inside the torus tube, then one within 1e-7 of each cage
    /// vertex (on it the enclosure check refuses them).
    fn torus_points(cage: &Cage) -> (Vec<[f64; 3]>, usize) {
        let mut pts: Vec<[f64; 3]> = (0..60)
            .map(|i| {
                let t = i as f64 / 60.0;
                let u = t * std::f64::consts::TAU;
                let v = (t * 7.0).fract() * std::f64::consts::TAU;
                let r = 0.3 * (t * 3.0).fract();
                let rr = 1.0 + r * v.cos();
                [rr * u.cos(), rr * u.sin(), r * v.sin()]
            })
            .collect();
        let inner = pts.len();
        // Each cage vertex moved 1e-7 towards the tube's centre line.
        pts.extend(cage.positions().iter().map(|&[x, y, z]| {
            let r = (x * x + y * y).sqrt();
            let c = [x / r, y / r, 0.0];
            [
                x + 1e-7 * (c[0] - x),
                y + 1e-7 * (c[1] - y),
                z + 1e-7 * (c[2] - z),
            ]
        }));
        (pts, inner)
    }

    fn opts(resolution: usize) -> GridOptions {
        GridOptions {
            resolution,
            ..Default::default()
        }
    }

    fn linear_error(cage: &Cage, w: &DenseWeights, pts: &[[f64; 3]]) -> f64 {
        let diag = cagecap_geom::geometry::bounding_box_diagonal(cage.positions());
        (0..pts.len())
            .map(|i| {
                let mut p = DVec3::ZERO;
                for (j, &v) in w.row(i).iter().enumerate() {
                    p += DVec3::from(cage.positions()[j]) * v;
                }
                (p - DVec3::from(pts[i])).length() / diag
            })
            .fold(0.0, f64::max)
    }

    /// Harmonic node values of a block: `A x = d_in` to 1e-12.
    fn harmonic_nodes(s: &Setup, j0: usize) -> Vec<Block> {
        let d = s.inside_data(j0);
        let mut x = vec![ZERO; s.nu()];
        s.mg.solve(&d, &mut x, 200, &mut |_, x| {
            s.mg.relative_residual(&d, x) < 1e-12
        })
        .unwrap();
        x
    }

    /// The discrete Dirichlet energy up to a constant, `uᵀA u − 2 uᵀ d_in`,
    /// which the harmonic values minimize.
    fn dirichlet(s: &Setup, j0: usize, u: &[Block]) -> Block {
        let d = s.inside_data(j0);
        let mut au = vec![ZERO; s.nu()];
        s.apply_a(u, &mut au);
        let (a, b) = (dot(u, &au), dot(u, &d));
        std::array::from_fn(|k| a[k] - 2.0 * b[k])
    }

    #[test]
    fn biharmonic_coordinates_on_a_torus() {
        let cage = torus_cage();
        let (pts, inner) = torus_points(&cage);
        let (w, rep) = biharmonic_coordinates(&cage, &pts, &opts(32)).unwrap();
        assert!(rep.residual <= 1e-6, "{rep:?}");
        // The energy vanishes on linear functions with linear data, so the
        // nodes reproduce them up to the solver's error: each weight within
        // about the tolerance, a sum of m = 48 of them within m times that.
        let bound = 48.0 * opts(32).tolerance;
        assert!(
            rep.partition_error <= bound && rep.linear_error <= bound,
            "{rep:?}"
        );
        for i in 0..pts.len() {
            assert!((w.row(i).iter().sum::<f64>() - 1.0).abs() < 1e-12);
        }
        let lin = linear_error(&cage, &w, &pts);
        assert!(lin <= bound, "linear precision {lin:.2e} of diag");
        // Interpolation at the cage vertices: the hat functions.
        for (j, i) in (inner..pts.len()).enumerate() {
            for (k, &v) in w.row(i).iter().enumerate() {
                let want = if k == j { 1.0 } else { 0.0 };
                assert!((v - want).abs() < 1e-5, "vertex {j}: w_{k} = {v}");
            }
        }
        // Not convex: some weight goes negative (what the bounded weights
        // remove).
        let min = w.values.iter().copied().fold(f64::INFINITY, f64::min);
        assert!(min < -1e-4, "smallest weight {min}");
    }

    /// On the same grid, harmonic values minimize the Dirichlet energy and
    /// biharmonic ones the bi-Laplacian energy `E`, and the two differ.
    #[test]
    fn biharmonic_and_harmonic_are_ordered_by_their_energies() {
        let cage = torus_cage();
        let (pts, _) = torus_points(&cage);
        let (s, _, _, _) = setup(&cage, &pts, &opts(32)).unwrap();
        let o = GridOptions {
            tolerance: 1e-10,
            ..opts(32)
        };
        for j0 in [0, 16, 32] {
            let (b, _, res) = solve_block(&s, j0, &o, false).unwrap();
            assert!(res <= 1e-10, "{res}");
            let h = harmonic_nodes(&s, j0);
            let (eb, eh) = (s.energy(j0, &b), s.energy(j0, &h));
            let (db, dh) = (dirichlet(&s, j0, &b), dirichlet(&s, j0, &h));
            let mut gap: f64 = 0.0;
            for u in 0..s.nu() {
                for k in 0..LANES {
                    gap = gap.max((b[u][k] - h[u][k]).abs());
                }
            }
            assert!(gap > 1e-2, "biharmonic equals harmonic ({gap})");
            for k in 0..LANES {
                assert!(
                    eb[k] <= eh[k] * (1.0 + 1e-9),
                    "lane {k}: E {} > {}",
                    eb[k],
                    eh[k]
                );
                assert!(
                    dh[k] <= db[k] + 1e-9 * db[k].abs(),
                    "lane {k}: Dirichlet {} > {}",
                    dh[k],
                    db[k]
                );
            }
        }
    }

    #[test]
    fn bounded_weights_on_a_torus() {
        let cage = torus_cage();
        let (pts, inner) = torus_points(&cage);
        let (w, rep) = bounded_biharmonic_weights(&cage, &pts, &opts(32)).unwrap();
        assert!(rep.residual <= 1e-6, "{rep:?}");
        for i in 0..pts.len() {
            let r = w.row(i);
            assert!(
                r.iter().all(|&v| (0.0..=1.0).contains(&v)),
                "row {i}: {r:?}"
            );
            assert!((r.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        }
        for (j, i) in (inner..pts.len()).enumerate() {
            assert!((w.row(i)[j] - 1.0).abs() < 1e-5, "vertex {j}");
        }
        // The bounds cost energy: per lane, the bounded node values have at
        // least the unconstrained minimum, and satisfy the bounds.
        let (s, _, _, _) = setup(&cage, &pts, &opts(32)).unwrap();
        for j0 in [0, 16, 32] {
            let (b, _, _) = solve_block(&s, j0, &opts(32), true).unwrap();
            let (f, _, _) = solve_block(&s, j0, &opts(32), false).unwrap();
            let (eb, ef) = (s.energy(j0, &b), s.energy(j0, &f));
            for k in 0..LANES {
                assert!(
                    eb[k] >= ef[k] * (1.0 - 1e-6),
                    "lane {k}: {} < {}",
                    eb[k],
                    ef[k]
                );
            }
            assert!(b.iter().flatten().all(|&v| (0.0..=1.0).contains(&v)));
        }
        // The bounded weights stay close to the biharmonic ones where
        // those are already in bounds (the negative lobes are small).
        let (wb, _) = biharmonic_coordinates(&cage, &pts, &opts(32)).unwrap();
        let gap = w
            .values
            .iter()
            .zip(&wb.values)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(gap < 0.2, "bounded vs biharmonic {gap}");
    }
}
