//! Weight refinement (beyond the book): alternate the per-frame cage fits of
//! §3.3 with a re-fit of the binding's weights from the data, keeping each
//! template vertex bound to at most `k ≤ 8` nearby cage vertices so the cage
//! stays an editing rig.
//!
//! The model is the book's `v_{i,f} = Σ_j w_ij c_{j,f}` (§2.2); conversion
//! keeps the geometric weights `w` fixed and solves for the cages. Here both
//! are unknown, as in skinning decomposition (SSDR, Le & Deng 2012; Kavan et
//! al. 2010): block coordinate descent on
//!
//! `E(W, C) = Σ_f Σ_i ‖Σ_{j ∈ S_i} w_ij c_{j,f} − v_{i,f}‖² (+ α‖L_C C_f − δ‖²)`
//!
//! subject to `w_ij ≥ 0`, `Σ_j w_ij = 1` and `w_ij = 0` outside the allowed
//! handles `S_i`. With the cages fixed, `E` splits into one small
//! simplex-constrained least squares per vertex ([`simplex_least_squares`],
//! solved exactly by an active-set method); with the weights fixed it is the
//! conversion fit ([`crate::fit::CageFit`]) with the new weights. Each step
//! minimizes `E` exactly, so `E` never rises (for `α = 0`; the Laplacian
//! term makes it the sum that never rises). The rest pose (rest cage →
//! template) is one more data frame of the weight fit, so the refined
//! binding still maps the rest cage close to the template.

use crate::fit::{CageFit, FitOptions, convert_frames, reconstruct_frames};
use crate::{Error, Result};
use cagecap_cage::{SparseWeights, Weights};
use cagecap_geom::TriMesh;
use cagecap_geom::geometry::bounding_box_diagonal;
use rayon::prelude::*;

/// Most handles a refined vertex may keep.
pub const MAX_HANDLES: usize = 8;

/// Options of [`refine`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefineOptions {
    /// Allowed cage vertices per template vertex (1 to [`MAX_HANDLES`]).
    pub handles: usize,
    /// Most alternations (weight fit + cage fit).
    pub max_iterations: usize,
    /// Stop when an iteration lowers E_RMS by less than this fraction.
    pub min_improvement: f64,
    /// The cage fit of every iteration. Its α also keeps cage vertices that
    /// lose all their weight determined (by the cage Laplacian).
    pub fit: FitOptions,
}

impl Default for RefineOptions {
    fn default() -> Self {
        RefineOptions {
            handles: MAX_HANDLES,
            max_iterations: 50,
            min_improvement: 1e-3,
            fit: FitOptions {
                alpha: 1e-4,
                ..FitOptions::default()
            },
        }
    }
}

/// What [`refine`] found.
#[derive(Debug, Clone)]
pub struct Refinement {
    /// The refined weights: non-negative, rows summing to 1, at most
    /// `handles` entries per row, all among the vertex's allowed handles.
    pub weights: SparseWeights,
    /// The cage of every frame fitted with [`Refinement::weights`].
    pub cages: Vec<Vec<[f64; 3]>>,
    /// E_RMS (Kavan et al. 2010) of the initial weights' conversion, then
    /// after every iteration run (the last may have stopped improving).
    pub e_rms: Vec<f64>,
    /// The iteration whose weights and cages are returned (the lowest
    /// E_RMS over iterations ≥ 1, so the weights are always the refined,
    /// local ones even when the initial binding already fitted exactly).
    pub best_iteration: usize,
}

/// The `k` cage vertices each template vertex may be bound to: its `k`
/// largest initial weights (ties and zero weights broken by rest-pose
/// distance to the cage vertex), fixed before any iteration. Row-major
/// `points × k`.
pub fn allowed_handles(
    weights: &Weights,
    points: &[[f64; 3]],
    cage: &[[f64; 3]],
    k: usize,
) -> Result<Vec<u32>> {
    let (rows, n) = (weights.rows(), weights.cols());
    if points.len() != rows || cage.len() != n {
        return Err(Error::Invalid(format!(
            "weights are {rows} × {n} but there are {} points and {} cage vertices",
            points.len(),
            cage.len()
        )));
    }
    if k == 0 || k > MAX_HANDLES || k > n {
        return Err(Error::Invalid(format!(
            "{k} handles per vertex: ask for 1 to {} (and at most the {n} cage vertices)",
            MAX_HANDLES
        )));
    }
    let dense = weights.to_dense();
    let mut out = vec![0u32; rows * k];
    out.par_chunks_mut(k).enumerate().for_each(|(i, o)| {
        let w = dense.row(i);
        let p = points[i];
        let d2 = |j: usize| (0..3).map(|c| (cage[j][c] - p[c]).powi(2)).sum::<f64>();
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&a, &b| {
            w[b].total_cmp(&w[a])
                .then(d2(a).total_cmp(&d2(b)))
                .then(a.cmp(&b))
        });
        for (o, &j) in o.iter_mut().zip(&order) {
            *o = j as u32;
        }
        o.sort_unstable();
    });
    Ok(out)
}

/// `argmin_w ‖Σ_a w_a x_a − y‖²` subject to `w ≥ 0`, `Σ_a w_a = 1`, given
/// the Gram matrix `h = [x_a · x_b]` (`k × k` row-major) and `g = [x_a · y]`:
/// the quadratic program `min ½ wᵀ h w − gᵀ w` over the probability simplex.
///
/// Primal active-set method (Nocedal & Wright 2006, Algorithm 16.3; the
/// non-negative least squares of Lawson & Hanson 1974 with the sum-to-one
/// constraint kept in the KKT system): start at the best single vertex of
/// the simplex, solve the equality-constrained problem on the free set
/// exactly, step back to feasibility when a weight would turn negative, and
/// free the weight whose multiplier is most negative until none is. Exact
/// for `k ≤ 8` in at most a few dozen small solves; `h` gets a ridge of
/// `1e-12 · trace` so degenerate handles (equal trajectories) stay solvable.
pub fn simplex_least_squares(h: &[f64], g: &[f64], w: &mut [f64]) {
    let k = g.len();
    debug_assert!(h.len() == k * k && w.len() == k && k <= MAX_HANDLES);
    if k == 0 {
        return;
    }
    let trace: f64 = (0..k).map(|a| h[a * k + a]).sum();
    let ridge = 1e-12 * trace.abs().max(f64::MIN_POSITIVE);
    let hh = |a: usize, b: usize| h[a * k + b] + if a == b { ridge } else { 0.0 };
    // Start: the best single handle, objective ½ h_aa − g_a.
    let start = (0..k)
        .min_by(|&a, &b| (0.5 * hh(a, a) - g[a]).total_cmp(&(0.5 * hh(b, b) - g[b])))
        .unwrap_or(0);
    w.fill(0.0);
    w[start] = 1.0;
    let mut free = [false; MAX_HANDLES];
    free[start] = true;
    let scale = g.iter().map(|v| v.abs()).fold(trace.abs(), f64::max);
    let tol = 1e-13 * scale.max(f64::MIN_POSITIVE);
    let mut z = [0.0; MAX_HANDLES];
    for _ in 0..8 * k + 8 {
        let nu = solve_kkt(&hh, g, &free[..k], &mut z[..k]);
        if let Some(t) = (0..k)
            .filter(|&a| free[a] && z[a] <= 0.0)
            .map(|a| w[a] / (w[a] - z[a]))
            .min_by(|a, b| a.total_cmp(b))
        {
            // Step toward z until the first free weight hits zero; drop it.
            let mut dropped = false;
            for a in 0..k {
                if free[a] {
                    w[a] += t * (z[a] - w[a]);
                    if z[a] <= 0.0 && w[a] <= 1e-15 && !dropped {
                        w[a] = 0.0;
                        free[a] = false;
                        dropped = true;
                    }
                }
            }
            if !dropped {
                // Rounding: drop the smallest free weight instead.
                if let Some(a) = (0..k)
                    .filter(|&a| free[a])
                    .min_by(|&a, &b| w[a].total_cmp(&w[b]))
                {
                    w[a] = 0.0;
                    free[a] = false;
                }
            }
            let s: f64 = w.iter().sum();
            w.iter_mut().for_each(|v| *v /= s);
            continue;
        }
        w[..k].copy_from_slice(&z[..k]);
        // Multipliers of the bound constraints: μ_a = (h w − g)_a + ν.
        let best = (0..k)
            .filter(|&a| !free[a])
            .map(|a| {
                let hw: f64 = (0..k).map(|b| hh(a, b) * w[b]).sum();
                (a, hw - g[a] + nu)
            })
            .min_by(|x, y| x.1.total_cmp(&y.1));
        match best {
            Some((a, mu)) if mu < -tol => free[a] = true,
            _ => return,
        }
    }
}

/// Solves the KKT system of `min ½ zᵀ h z − gᵀ z` s.t. `Σ z = 1` over the
/// free indices (others 0): `[h_FF 1; 1ᵀ 0] [z_F; ν] = [g_F; 1]`, by
/// Gaussian elimination with partial pivoting. Returns ν.
fn solve_kkt(h: &dyn Fn(usize, usize) -> f64, g: &[f64], free: &[bool], z: &mut [f64]) -> f64 {
    let idx: Vec<usize> = (0..g.len()).filter(|&a| free[a]).collect();
    let m = idx.len() + 1;
    let mut a = [[0.0f64; MAX_HANDLES + 2]; MAX_HANDLES + 1];
    for (r, &i) in idx.iter().enumerate() {
        for (c, &j) in idx.iter().enumerate() {
            a[r][c] = h(i, j);
        }
        a[r][m - 1] = 1.0;
        a[r][m] = g[i];
    }
    for c in 0..m - 1 {
        a[m - 1][c] = 1.0;
    }
    a[m - 1][m - 1] = 0.0;
    a[m - 1][m] = 1.0;
    for c in 0..m {
        let p = (c..m)
            .max_by(|&x, &y| a[x][c].abs().total_cmp(&a[y][c].abs()))
            .unwrap_or(c);
        a.swap(c, p);
        let d = a[c][c];
        if d == 0.0 {
            continue;
        }
        for r in 0..m {
            if r != c {
                let f = a[r][c] / d;
                if f != 0.0 {
                    for cc in c..=m {
                        a[r][cc] -= f * a[c][cc];
                    }
                }
            }
        }
    }
    let x = |r: usize| {
        if a[r][r] != 0.0 {
            a[r][m] / a[r][r]
        } else {
            0.0
        }
    };
    z.fill(0.0);
    for (r, &i) in idx.iter().enumerate() {
        z[i] = x(r);
    }
    x(m - 1)
}

/// The weight step of [`refine`]: for every point `i`, the simplex least
/// squares ([`simplex_least_squares`]) of its positions `targets[f][i]`
/// over the trajectories of its allowed handles `handles[i·k..(i+1)·k]` in
/// `cages[f]`, all frames together. Rayon over points; each point's result
/// depends only on its data. Zero weights are not stored.
pub fn fit_local_weights(
    cages: &[&[[f64; 3]]],
    targets: &[&[[f64; 3]]],
    handles: &[u32],
    k: usize,
) -> Result<SparseWeights> {
    if cages.len() != targets.len() || cages.is_empty() {
        return Err(Error::Invalid(format!(
            "{} cage frames for {} target frames (need the same, at least one)",
            cages.len(),
            targets.len()
        )));
    }
    if k == 0 || k > MAX_HANDLES || handles.len() % k != 0 {
        return Err(Error::Invalid(format!(
            "{} handles is not a multiple of {k} per point (1 to {MAX_HANDLES})",
            handles.len()
        )));
    }
    let (rows, n) = (handles.len() / k, cages[0].len());
    if let Some(f) = (0..cages.len()).find(|&f| cages[f].len() != n || targets[f].len() != rows) {
        return Err(Error::Invalid(format!(
            "frame {f} has {} cage vertices and {} points, expected {n} and {rows}",
            cages[f].len(),
            targets[f].len()
        )));
    }
    if let Some(&j) = handles.iter().find(|&&j| j as usize >= n) {
        return Err(Error::Invalid(format!(
            "handle {j} out of range ({n} cage vertices)"
        )));
    }
    // Gram of the cage trajectories: G_ab = Σ_f c_{a,f} · c_{b,f}.
    let gram: Vec<f64> = (0..n * n)
        .into_par_iter()
        .map(|ab| {
            let (a, b) = (ab / n, ab % n);
            cages
                .iter()
                .map(|c| c[a][0] * c[b][0] + c[a][1] * c[b][1] + c[a][2] * c[b][2])
                .sum()
        })
        .collect();
    let solved: Vec<[f64; MAX_HANDLES]> = (0..rows)
        .into_par_iter()
        .map(|i| {
            let s = &handles[i * k..(i + 1) * k];
            let mut h = [0.0; MAX_HANDLES * MAX_HANDLES];
            let mut g = [0.0; MAX_HANDLES];
            for a in 0..k {
                for b in 0..k {
                    h[a * k + b] = gram[s[a] as usize * n + s[b] as usize];
                }
                g[a] = cages
                    .iter()
                    .zip(targets)
                    .map(|(c, t)| {
                        let (c, y) = (c[s[a] as usize], t[i]);
                        c[0] * y[0] + c[1] * y[1] + c[2] * y[2]
                    })
                    .sum();
            }
            let mut w = [0.0; MAX_HANDLES];
            simplex_least_squares(&h[..k * k], &g[..k], &mut w[..k]);
            w
        })
        .collect();
    let mut row_start = Vec::with_capacity(rows + 1);
    let mut col_index = Vec::with_capacity(rows * k);
    let mut values = Vec::with_capacity(rows * k);
    row_start.push(0);
    for (i, w) in solved.iter().enumerate() {
        for a in 0..k {
            if w[a] > 0.0 {
                col_index.push(handles[i * k + a]);
                values.push(w[a]);
            }
        }
        row_start.push(values.len());
    }
    Ok(SparseWeights {
        rows,
        cols: n,
        row_start,
        col_index,
        values,
    })
}

/// E_RMS (Kavan et al. 2010, see [`crate::metrics::Fidelity::e_rms`]) of
/// reconstructions against frames, `diag` the rest pose's diagonal.
fn e_rms(frames: &[Vec<[f64; 3]>], recon: &[Vec<[f64; 3]>], diag: f64) -> f64 {
    let sq: f64 = frames
        .par_iter()
        .zip(recon)
        .map(|(a, b)| {
            a.iter()
                .zip(b)
                .map(|(p, q)| (0..3).map(|c| (p[c] - q[c]).powi(2)).sum::<f64>())
                .sum::<f64>()
        })
        .collect::<Vec<f64>>()
        .iter()
        .sum();
    let count = frames.len() * frames.first().map_or(0, |f| f.len());
    1000.0 * sq.sqrt() / ((3 * count) as f64).sqrt() * 2.0 / diag
}

/// Refines a binding on an animation: converts `frames` with the initial
/// `weights` (constraints `constraints`, fit `options.fit`), then alternates
/// the weight step ([`fit_local_weights`] over the allowed handles of
/// [`allowed_handles`], every frame plus the rest pose) with the cage step
/// (a new [`CageFit`] with the refined weights, [`convert_frames`]) until
/// an iteration lowers E_RMS by less than `options.min_improvement` or
/// `options.max_iterations` have run; returns the best iteration.
///
/// `template` is the rest pose bound to `rest_cage`; every frame has its
/// vertex count. The per-frame parameter count is unchanged (the cage's
/// `3n` floats); the weights stay local and sparse.
pub fn refine(
    template: &TriMesh,
    rest_cage: &TriMesh,
    weights: &Weights,
    constraints: &[usize],
    frames: &[Vec<[f64; 3]>],
    options: &RefineOptions,
    progress: &mut dyn FnMut(usize, f64),
) -> Result<Refinement> {
    if frames.is_empty() {
        return Err(Error::Invalid("refine needs at least one frame".into()));
    }
    let n_points = template.vertex_count();
    if let Some(f) = frames.iter().position(|fr| fr.len() != n_points) {
        return Err(Error::Invalid(format!(
            "frame {f} has {} vertices, the template {n_points}",
            frames[f].len()
        )));
    }
    let diag = bounding_box_diagonal(template.positions());
    if !(diag > 0.0) {
        return Err(Error::Invalid(
            "the template has an empty bounding box".into(),
        ));
    }
    let k = options.handles;
    let handles = allowed_handles(weights, template.positions(), rest_cage.positions(), k)?;
    let fit = CageFit::for_vertices(weights, constraints, rest_cage, options.fit)?;
    let mut cages = convert_frames(&fit, constraints, frames)?;
    let mut errors = vec![e_rms(frames, &reconstruct_frames(weights, &cages)?, diag)];
    progress(0, errors[0]);
    if options.max_iterations == 0 {
        return Err(Error::Invalid("refine needs at least one iteration".into()));
    }
    let mut best: Option<(usize, SparseWeights, Vec<Vec<[f64; 3]>>)> = None;
    for iteration in 1..=options.max_iterations {
        let mut cage_refs: Vec<&[[f64; 3]]> = cages.iter().map(|c| &c[..]).collect();
        let mut target_refs: Vec<&[[f64; 3]]> = frames.iter().map(|f| &f[..]).collect();
        cage_refs.push(rest_cage.positions());
        target_refs.push(template.positions());
        let w = fit_local_weights(&cage_refs, &target_refs, &handles, k)?;
        let sparse = Weights::Sparse(w.clone());
        let fit = CageFit::for_vertices(&sparse, constraints, rest_cage, options.fit)?;
        let new_cages = convert_frames(&fit, constraints, frames)?;
        let e = e_rms(frames, &reconstruct_frames(&sparse, &new_cages)?, diag);
        progress(iteration, e);
        let last = *errors.last().expect("initial error");
        errors.push(e);
        if best.as_ref().is_none_or(|b| e < errors[b.0]) {
            best = Some((iteration, w, new_cages.clone()));
        }
        if !(e < last * (1.0 - options.min_improvement)) {
            break;
        }
        cages = new_cages;
    }
    let (best_iteration, weights, cages) = best.expect("at least one iteration ran");
    Ok(Refinement {
        weights,
        cages,
        e_rms: errors,
        best_iteration,
    })
}
