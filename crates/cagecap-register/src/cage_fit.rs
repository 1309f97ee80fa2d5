//! Cage vertices placed to fit an animation (beyond the book): the cage
//! stays an automatic, valid, editable cage and the weights stay its fixed
//! geometric mean value coordinates (Savoye 2014, §3.3) — only where the
//! cage's vertices sit is chosen from the motion.
//!
//! With fixed weights `W(C)` (template vertices × cage vertices, mean value
//! coordinates of Ju, Schaefer & Warren 2005 in the rest cage `C`) and every
//! vertex constrained, conversion is the least-squares projection of each
//! frame onto `span W(C)`, so its error depends on `C` alone:
//!
//! `R(C) = Σ_f ‖(I − P_{W(C)}) A_f‖²_Ω`,  `P_W = W (WᵀΩW)⁻¹ WᵀΩ`,
//!
//! `A_f` the frame's positions. [`place_cage`] lowers `R` over a
//! farthest-point subsample of the template ([`placement_samples`], each
//! sample weighted in `Ω` by the number of template vertices nearest to it,
//! so `R` estimates the sum over all vertices). The frames enter only
//! through `A = [A_1 … A_F]`, reduced once to its leading right singular
//! subspace (`A ≈ A V_r V_rᵀ`, `r ≤ 3F`, dropping a tail of at most 10⁻⁷ of
//! `‖A‖²`), so an evaluation costs the same for any number of frames.
//!
//! Gradient (envelope theorem: the optimal cages `X = (WᵀΩW)⁻¹WᵀΩA` need no
//! derivative): `∂R/∂W = G = 2 Ω (W X − A) Xᵀ`. With `w_i = u_i / S_i`
//! (raw mean value weights `u_i`, their sum `S_i`), `∂R/∂u_ik = (G_ik −
//! g_i) / S_i`, `g_i = Σ_k G_ik w_ik`, and each face adds its three raw
//! weights `u_a = (n_a·m) / (d_a n_a·û_a)` (`û_a` the unit vectors to the
//! face's corners at distances `d_a`, `n_a` the unit normal of the plane
//! through the point and the edge opposite corner `a`, `θ_a` that edge's
//! arc, `m = ½ Σ_a θ_a n_a` the face's mean vector, Ju et al. 2005 §3.2);
//! the product with `∂u/∂c` is taken by reverse-mode differentiation of that
//! formula, one pass per point and face.
//!
//! Optimizer: limited-memory BFGS (Nocedal 1980) with a trust radius on the
//! largest vertex move and Armijo backtracking, on `F = R + μ P`, where the
//! enclosure penalty `P = Σ_q max(0, 1 − (d_q − m)/δ)²` sums over the rest
//! template vertices `q` whose distance `d_q` to the cage is within a band
//! `δ` (0.2 mean cage edges) above the margin `m`, and `μ = R(C₀)/n` (`n`
//! template vertices). The penalty makes the optimizer slide along the
//! surface instead of stopping at the first vertex that touches the margin
//! (a quadratic exterior penalty, Nocedal & Wright 2006 §17.1, applied to
//! the band in front of the hard constraint; horse-gallop N = 40, 36
//! iterations: E_RMS 11.54 → 10.0). Only valid cages are accepted:
//! every rest template vertex inside (generalized winding number,
//! Jacobson et al. 2013) at least the margin away from the cage, no
//! self-intersection, no face flipped, folded onto a neighbour, or turned
//! into a sliver (quality `4√3·area / Σe²` below `min(0.02, before)`).
//! A step that breaks a constraint is retried with the cage vertices that
//! break it held still, then shortened. Every accepted step lowers `F`;
//! the cage returned is the accepted one with the lowest `R`, so the result
//! is never worse than the start on the subsample.
//!
//! Deterministic: fixed iteration order, products and gradient sums split
//! in fixed blocks, so the result does not depend on the thread count.

use crate::{Error, Result};
use cagecap_cage::{Cage, mean_value_coordinates, self_intersections, winding_number};
use cagecap_geom::bvh::closest_point_on_triangle;
use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, MatRef, Par};
use glam::DVec3;
use rayon::prelude::*;

/// Template vertices the placement fits, with their weights.
#[derive(Debug, Clone, PartialEq)]
pub struct PlacementSamples {
    /// Sampled template vertices (farthest-point order, the first is 0).
    pub indices: Vec<usize>,
    /// Weight of each sample: the number of template vertices whose nearest
    /// sample it is (they sum to the vertex count).
    pub weights: Vec<f64>,
}

/// Farthest-point sample of `count` rest positions (Gonzalez 1985; all of
/// them when `count ≥ rest.len()`), starting from vertex 0, each weighted by
/// the size of its Voronoi cell among the rest positions (ties go to the
/// earlier sample). Deterministic.
pub fn placement_samples(rest: &[[f64; 3]], count: usize) -> PlacementSamples {
    let k = count.min(rest.len());
    let (indices, owner) = crate::selection::farthest_point_sample(rest, k, 0);
    let mut weights = vec![0.0; k];
    if k > 0 {
        for &o in &owner {
            weights[o] += 1.0;
        }
    }
    PlacementSamples { indices, weights }
}

/// Parameters of [`place_cage`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlacementOptions {
    /// Most optimizer iterations (one gradient each); the effort.
    pub iterations: usize,
    /// Smallest allowed distance from a rest template vertex to the cage
    /// (absolute); the cage's own smallest distance is used if it is
    /// already closer.
    pub margin: f64,
}

impl PlacementOptions {
    /// Default effort at 141 cage vertices and more: most of the gain
    /// (horse-gallop, N = 141: sample E_RMS 6.38 → 4.06 in 10 iterations)
    /// at about 7 s of one core in release.
    pub const ITERATIONS: usize = 10;

    /// Default sample count for [`placement_samples`].
    pub const SAMPLES: usize = 1500;

    /// Default effort for a cage of `cage_vertices` vertices: an iteration
    /// costs about in proportion to the cage's size and a smaller cage
    /// needs more of them to converge, so the count grows with the square
    /// of 141 / N — [`PlacementOptions::ITERATIONS`] × (141 / N)², between
    /// 1× and 6× (horse-gallop, N = 40: 60 iterations, E_RMS 14.77 → 9.56
    /// at 100 %, where 36 reach 10.0 and 80 reach 9.50).
    pub fn default_iterations(cage_vertices: usize) -> usize {
        let n = cage_vertices.max(1);
        (Self::ITERATIONS * 141 * 141)
            .div_ceil(n * n)
            .clamp(Self::ITERATIONS, 6 * Self::ITERATIONS)
    }

    /// [`PlacementOptions::default_iterations`] for a cage of
    /// `cage_vertices` vertices, with the given margin.
    pub fn new(cage_vertices: usize, margin: f64) -> Self {
        PlacementOptions {
            iterations: Self::default_iterations(cage_vertices),
            margin,
        }
    }
}

/// What [`place_cage`] did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlacementReport {
    /// Optimizer iterations run (gradients taken).
    pub iterations: usize,
    /// Accepted steps.
    pub accepted: usize,
    /// Objective evaluations (cages whose weights were computed).
    pub evaluations: usize,
    /// Samples fitted.
    pub samples: usize,
    /// Rank kept of the sampled animation.
    pub rank: usize,
    /// The objective before, as the E_RMS it estimates for every vertex
    /// constrained (`1000·sqrt(R / (3·F·ΣΩ))·2/diag`).
    pub objective_before: f64,
    /// The objective after, same units.
    pub objective_after: f64,
    /// Trial steps turned down, by reason.
    pub rejected: Rejections,
    /// Wall seconds.
    pub seconds: f64,
}

/// Trial steps [`place_cage`] turned down, by reason (a step may be tried
/// several times, with vertices held or shortened).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Rejections {
    /// A face flipped, folded onto a neighbour, or became a sliver.
    pub shape: usize,
    /// The cage intersected itself.
    pub intersection: usize,
    /// A rest template vertex came closer than the margin or left the cage.
    pub enclosure: usize,
    /// Valid, but the objective did not drop enough (Armijo).
    pub no_decrease: usize,
}

/// Why a trial step was turned down (index into the counters).
#[derive(Debug, Clone, Copy)]
enum Rejection {
    Shape,
    Intersection,
    Enclosure,
    NoDecrease,
}

/// Moves the vertices of `cage` to lower the fixed-weight conversion error
/// `R(C)` of the animation (module docs), keeping the cage valid around
/// the `rest` template. `frames[f][k]` is sample `k`'s position in frame `f`
/// (`samples.indices[k]` of the template). Returns the new cage (same
/// connectivity) and a report. A cage that does not enclose `rest` with
/// the margin, or frames of the wrong size or with non-finite positions,
/// are [`Error::Invalid`].
pub fn place_cage(
    cage: &Cage,
    rest: &[[f64; 3]],
    samples: &PlacementSamples,
    frames: &[Vec<[f64; 3]>],
    options: &PlacementOptions,
) -> Result<(Cage, PlacementReport)> {
    let start = std::time::Instant::now();
    if !(options.margin >= 0.0 && options.margin.is_finite()) {
        return Err(Error::Invalid(format!(
            "cage placement: margin {} must be finite and ≥ 0",
            options.margin
        )));
    }
    let diag = cagecap_geom::geometry::bounding_box_diagonal(rest);
    let n = cage.vertex_count();
    let tris = cage.triangles().to_vec();
    let start_pos = cage.positions().to_vec();

    let mean_edge = mean_edge_length(&start_pos, &tris);
    // Validity state of the starting cage.
    let band = PENALTY_BAND * mean_edge;
    let mut validity = Validity::new(&tris, rest, &start_pos, options.margin, band, diag)?;

    let problem = FitResidual::new(rest, samples, frames)?;
    let mut evaluations = 1;
    let mut cur = problem.evaluate_at(cage, &start_pos)?;
    let before = cur.r;
    // F = R + μ P (module docs), μ = R(C₀) / n.
    let mu = before / rest.len() as f64;
    let mut cur_f = cur.r + mu * validity.penalty(&validity.lower);
    let objective_gradient = |p: &[[f64; 3]], e: &Eval, v: &Validity| -> Result<Vec<f64>> {
        let mut g = problem.gradient(cage, &x_of(p), e)?;
        let b = v.penalty_gradient(p, &v.lower);
        g.iter_mut().zip(b).for_each(|(g, b)| *g += mu * b);
        Ok(g)
    };
    let (mut x, mut grad) = (
        start_pos.clone(),
        objective_gradient(&start_pos, &cur, &validity)?,
    );
    // The accepted cage with the lowest R (F drops at every step, R may not).
    let (mut best, mut best_r) = (start_pos.clone(), cur.r);

    let mut radius = 0.25 * mean_edge;
    let (max_radius, min_radius) = (1.5 * mean_edge, 1e-4 * mean_edge);
    let mut memory: Vec<(Vec<f64>, Vec<f64>)> = Vec::new();
    let (mut iterations, mut accepted) = (0, 0);
    let mut rejected = [0usize; 4];
    let mut stalled = 0;
    while iterations < options.iterations && radius > min_radius {
        iterations += 1;
        let g = grad.clone();
        let mut d = lbfgs_direction(&g, &memory);
        if dot(&g, &d) >= 0.0 {
            d = g.iter().map(|v| -v).collect();
        }
        // Trust radius on the largest vertex move.
        let longest = max_move(&d);
        if longest > radius {
            let k = radius / longest;
            d.iter_mut().for_each(|v| *v *= k);
        }
        let mut held = vec![false; n];
        let mut t = 1.0;
        let mut step: Option<(Vec<[f64; 3]>, Eval, Vec<f64>, f64)> = None;
        'search: for _halving in 0..6 {
            for _hold in 0..4 {
                let dd: Vec<f64> = d
                    .iter()
                    .enumerate()
                    .map(|(i, v)| if held[i / 3] { 0.0 } else { t * v })
                    .collect();
                let slope = dot(&g, &dd);
                if slope >= 0.0 {
                    break 'search;
                }
                let trial: Vec<[f64; 3]> = x
                    .iter()
                    .enumerate()
                    .map(|(j, p)| [p[0] + dd[3 * j], p[1] + dd[3 * j + 1], p[2] + dd[3 * j + 2]])
                    .collect();
                match validity.check(&x, &trial) {
                    Err((bad, why)) => {
                        rejected[why as usize] += 1;
                        for (h, b) in held.iter_mut().zip(bad) {
                            *h |= b;
                        }
                        continue;
                    }
                    Ok(lb) => {
                        evaluations += 1;
                        let e = problem.evaluate_at(cage, &trial)?;
                        let f = e.r + mu * validity.penalty(&lb);
                        if f <= cur_f + 1e-4 * slope {
                            step = Some((trial, e, lb, f));
                            break 'search;
                        }
                        rejected[Rejection::NoDecrease as usize] += 1;
                        break;
                    }
                }
            }
            t *= 0.5;
        }
        let Some((trial, e, lb, f)) = step else {
            radius *= 0.25;
            memory.clear();
            continue;
        };
        accepted += 1;
        if t == 1.0 && !held.iter().any(|&h| h) {
            radius = (radius * 2.0).min(max_radius);
        } else if t < 0.5 {
            radius *= 0.5;
        }
        let gain = (cur_f - f) / cur_f.max(f64::MIN_POSITIVE);
        validity.accept(lb);
        let new_grad = objective_gradient(&trial, &e, &validity)?;
        let sk: Vec<f64> = x_of(&trial)
            .iter()
            .zip(x_of(&x))
            .map(|(a, b)| a - b)
            .collect();
        let yk: Vec<f64> = new_grad.iter().zip(&grad).map(|(a, b)| a - b).collect();
        let sy = dot(&sk, &yk);
        if sy > 1e-12 * dot(&sk, &sk).sqrt() * dot(&yk, &yk).sqrt() {
            memory.push((sk, yk));
            if memory.len() > 8 {
                memory.remove(0);
            }
        }
        x = trial;
        cur = e;
        cur_f = f;
        grad = new_grad;
        if cur.r < best_r {
            best_r = cur.r;
            best = x.clone();
        }
        stalled = if gain < 1e-5 { stalled + 1 } else { 0 };
        if stalled >= 3 {
            break;
        }
    }
    let x = best;
    let placed = Cage::new(cage.with_positions(&x)?.into_mesh())?.0;
    let report = PlacementReport {
        iterations,
        accepted,
        evaluations,
        samples: samples.indices.len(),
        rank: problem.rank(),
        objective_before: problem.e_rms(before),
        objective_after: problem.e_rms(best_r),
        rejected: Rejections {
            shape: rejected[Rejection::Shape as usize],
            intersection: rejected[Rejection::Intersection as usize],
            enclosure: rejected[Rejection::Enclosure as usize],
            no_decrease: rejected[Rejection::NoDecrease as usize],
        },
        seconds: start.elapsed().as_secs_f64(),
    };
    Ok((placed, report))
}

fn x_of(p: &[[f64; 3]]) -> Vec<f64> {
    p.iter().flatten().copied().collect()
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn max_move(d: &[f64]) -> f64 {
    d.chunks_exact(3)
        .map(|v| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt())
        .fold(0.0, f64::max)
}

fn mean_edge_length(p: &[[f64; 3]], tris: &[[u32; 3]]) -> f64 {
    let mut sum = 0.0;
    for t in tris {
        for k in 0..3 {
            let (a, b) = (v3(p[t[k] as usize]), v3(p[t[(k + 1) % 3] as usize]));
            sum += (a - b).length();
        }
    }
    sum / (3 * tris.len()).max(1) as f64
}

#[inline]
fn v3(p: [f64; 3]) -> DVec3 {
    DVec3::from_array(p)
}

/// Two-loop recursion of limited-memory BFGS (Nocedal 1980): `−H g`.
fn lbfgs_direction(g: &[f64], memory: &[(Vec<f64>, Vec<f64>)]) -> Vec<f64> {
    let mut q = g.to_vec();
    let mut alphas = Vec::with_capacity(memory.len());
    for (s, y) in memory.iter().rev() {
        let rho = 1.0 / dot(y, s);
        let a = rho * dot(s, &q);
        q.iter_mut().zip(y).for_each(|(qi, yi)| *qi -= a * yi);
        alphas.push((rho, a));
    }
    if let Some((s, y)) = memory.last() {
        let gamma = dot(s, y) / dot(y, y);
        q.iter_mut().for_each(|v| *v *= gamma);
    }
    for ((s, y), (rho, a)) in memory.iter().zip(alphas.into_iter().rev()) {
        let b = rho * dot(y, &q);
        q.iter_mut().zip(s).for_each(|(qi, si)| *qi += (a - b) * si);
    }
    q.iter_mut().for_each(|v| *v = -*v);
    q
}

/// The fixed-weight conversion error `R(C)` of a sampled animation, for any
/// cage (module docs): every sample constrained and weighted by
/// `samples.weights` (`Ω`), the frames reduced once to the leading right
/// singular subspace of `Ω^{1/2} A` (dropping at most 10⁻⁷ of `‖A‖²`), so
/// an evaluation costs one mean value coordinate matrix and one small normal
/// solve whatever the number of frames. The objective [`place_cage`] lowers
/// and the cost [`crate::cage_start`] decimates by.
#[derive(Debug, Clone)]
pub struct FitResidual {
    points: Vec<[f64; 3]>,
    sqrt_w: Vec<f64>,
    /// `Ω^{1/2} A V_r` (samples × rank).
    a: Mat<f64>,
    /// `‖Ω^{1/2} A V_r‖²`.
    total: f64,
    /// `3 · F · ΣΩ`, the E_RMS normalization, and the diagonal.
    count: f64,
    diag: f64,
}

/// One evaluated cage: the objective, its sample weights and optimal cages.
struct Eval {
    r: f64,
    /// Raw mean value weights of the samples (samples × cage, row-major).
    w: Vec<f64>,
    /// `X = (WᵀΩW)⁻¹ WᵀΩA V_r` (cage × rank).
    x: Mat<f64>,
}

/// Columns per block of the parallel products: each block is one
/// sequential product, so the result does not depend on the thread count.
const COLUMNS: usize = 16;

/// `a · b`, blocks of [`COLUMNS`] columns of the result in parallel.
fn product(a: MatRef<'_, f64>, b: MatRef<'_, f64>) -> Mat<f64> {
    let (m, k, n) = (a.nrows(), a.ncols(), b.ncols());
    debug_assert_eq!(k, b.nrows());
    let blocks: Vec<Mat<f64>> = (0..n.div_ceil(COLUMNS))
        .into_par_iter()
        .map(|c| {
            let j0 = c * COLUMNS;
            let w = COLUMNS.min(n - j0);
            let mut out = Mat::<f64>::zeros(m, w);
            matmul(
                out.as_mut(),
                Accum::Replace,
                a,
                b.subcols(j0, w),
                1.0,
                Par::Seq,
            );
            out
        })
        .collect();
    Mat::from_fn(m, n, |i, j| blocks[j / COLUMNS][(i, j % COLUMNS)])
}

/// In-place Cholesky `A = LLᵀ` of an `n × n` symmetric matrix (lower
/// triangle read and written). False if it is not positive definite.
fn cholesky(a: &mut Mat<f64>) -> bool {
    let n = a.nrows();
    for j in 0..n {
        let mut d = a[(j, j)];
        for k in 0..j {
            d -= a[(j, k)] * a[(j, k)];
        }
        if !(d > 0.0) {
            return false;
        }
        let d = d.sqrt();
        a[(j, j)] = d;
        for i in j + 1..n {
            let mut v = a[(i, j)];
            for k in 0..j {
                v -= a[(i, k)] * a[(j, k)];
            }
            a[(i, j)] = v / d;
        }
    }
    true
}

/// Solves `LLᵀ X = B` in place, every column of `b`.
fn cholesky_solve(l: &Mat<f64>, b: &mut Mat<f64>) {
    let n = l.nrows();
    for c in 0..b.ncols() {
        let col = b.col_as_slice_mut(c);
        for i in 0..n {
            let mut v = col[i];
            for k in 0..i {
                v -= l[(i, k)] * col[k];
            }
            col[i] = v / l[(i, i)];
        }
        for i in (0..n).rev() {
            let mut v = col[i];
            for k in i + 1..n {
                v -= l[(k, i)] * col[k];
            }
            col[i] = v / l[(i, i)];
        }
    }
}

impl FitResidual {
    /// The residual of the animation whose frame `f` puts sample `k`
    /// (`samples.indices[k]` of `rest`) at `frames[f][k]`. Frames of the
    /// wrong size, non-finite positions or samples out of range are
    /// [`Error::Invalid`].
    pub fn new(
        rest: &[[f64; 3]],
        samples: &PlacementSamples,
        frames: &[Vec<[f64; 3]>],
    ) -> Result<Self> {
        let s = samples.indices.len();
        if s == 0 || samples.weights.len() != s {
            return Err(Error::Invalid(format!(
                "sampled animation: {s} samples with {} weights",
                samples.weights.len()
            )));
        }
        if let Some(&i) = samples.indices.iter().find(|&&i| i >= rest.len()) {
            return Err(Error::Invalid(format!(
                "sampled animation: sample {i} out of range ({} template vertices)",
                rest.len()
            )));
        }
        if frames.is_empty() {
            return Err(Error::Invalid("sampled animation: no frames".into()));
        }
        for (f, fr) in frames.iter().enumerate() {
            if fr.len() != s {
                return Err(Error::Invalid(format!(
                    "sampled animation: frame {f} has {} sampled positions for {s} samples",
                    fr.len()
                )));
            }
            if fr.iter().flatten().any(|v| !v.is_finite()) {
                return Err(Error::Invalid(format!(
                    "sampled animation: frame {f} has a non-finite position"
                )));
            }
        }
        let diag = cagecap_geom::geometry::bounding_box_diagonal(rest);
        let cols = 3 * frames.len();
        let sqrt_w: Vec<f64> = samples.weights.iter().map(|w| w.max(0.0).sqrt()).collect();
        let full = Mat::from_fn(s, cols, |i, c| sqrt_w[i] * frames[c / 3][i][c % 3]);
        // Leading right singular subspace from the Gram matrix AᵀΩA.
        let gram = product(full.transpose(), full.as_ref());
        let mut values = faer::diag::Diag::<f64>::zeros(cols);
        let mut vectors = Mat::<f64>::zeros(cols, cols);
        let par = Par::Seq;
        let params = Default::default();
        let mut buf =
            faer::dyn_stack::MemBuffer::new(faer::linalg::evd::self_adjoint_evd_scratch::<f64>(
                cols,
                faer::linalg::evd::ComputeEigenvectors::Yes,
                par,
                params,
            ));
        faer::linalg::evd::self_adjoint_evd(
            gram.as_ref(),
            values.as_mut(),
            Some(vectors.as_mut()),
            par,
            faer::dyn_stack::MemStack::new(&mut buf),
            params,
        )
        .map_err(|e| Error::Invalid(format!("cage placement: eigendecomposition failed: {e:?}")))?;
        let lam: Vec<f64> = (0..cols).map(|i| values[i].max(0.0)).collect();
        let sum: f64 = lam.iter().sum();
        // Ascending eigenvalues: drop the smallest while their sum stays
        // below 1e-7 of the whole.
        let mut dropped = 0.0;
        let mut first = 0;
        while first < cols && dropped + lam[first] <= 1e-7 * sum {
            dropped += lam[first];
            first += 1;
        }
        let rank = (cols - first).max(1);
        let first = cols - rank;
        let v = vectors.subcols(first, rank);
        let a = product(full.as_ref(), v);
        let total = (0..rank)
            .map(|c| a.col_as_slice(c).iter().map(|x| x * x).sum::<f64>())
            .sum();
        let points = samples.indices.iter().map(|&i| rest[i]).collect();
        Ok(FitResidual {
            points,
            sqrt_w,
            a,
            total,
            count: (cols as f64) * samples.weights.iter().sum::<f64>(),
            diag,
        })
    }

    /// Rank kept of the sampled animation.
    pub fn rank(&self) -> usize {
        self.a.ncols()
    }

    /// `R` as the E_RMS it estimates for every vertex constrained
    /// (Kavan et al. 2010: `1000·sqrt(R / (3·F·ΣΩ))·2/diag`).
    pub fn e_rms(&self, r: f64) -> f64 {
        1000.0 * (r.max(0.0) / self.count).sqrt() * 2.0 / self.diag
    }

    /// `R(C)`: `‖Ω^{1/2}A‖² − tr(BᵀX)`, `B = WᵀΩA`, `X = (WᵀΩW)⁻¹B`, `W`
    /// the mean value coordinates (Ju, Schaefer & Warren 2005) of the
    /// samples in `cage`. A cage whose weights do not determine it (fewer
    /// samples than independent weight columns) is [`Error::Invalid`].
    pub fn evaluate(&self, cage: &Cage) -> Result<f64> {
        Ok(self.evaluate_at(cage, cage.positions())?.r)
    }

    /// `R(C)` for `cage`'s connectivity at positions `p`, with the weights
    /// and optimal cages the gradient needs.
    fn evaluate_at(&self, cage: &Cage, p: &[[f64; 3]]) -> Result<Eval> {
        let c = cage.with_positions(p)?;
        let n = p.len();
        let s = self.points.len();
        let w = mean_value_coordinates(&c, &self.points).values;
        let ws = Mat::from_fn(s, n, |i, k| self.sqrt_w[i] * w[i * n + k]);
        let mut normal = product(ws.transpose(), ws.as_ref());
        let b = product(ws.transpose(), self.a.as_ref());
        if !cholesky(&mut normal) {
            return Err(Error::Invalid(
                "sampled animation: the sample weights do not determine the cage (add samples)"
                    .into(),
            ));
        }
        let mut x = b.clone();
        cholesky_solve(&normal, &mut x);
        let explained: f64 = (0..b.ncols())
            .map(|c| {
                b.col_as_slice(c)
                    .iter()
                    .zip(x.col_as_slice(c))
                    .map(|(u, v)| u * v)
                    .sum::<f64>()
            })
            .sum();
        Ok(Eval {
            r: (self.total - explained).max(0.0),
            w,
            x,
        })
    }

    /// `∂R/∂C` (flattened cage × 3) at an evaluated cage.
    fn gradient(&self, cage: &Cage, x: &[f64], e: &Eval) -> Result<Vec<f64>> {
        let n = cage.vertex_count();
        let s = self.points.len();
        let ws = Mat::from_fn(s, n, |i, k| self.sqrt_w[i] * e.w[i * n + k]);
        // Ω^{1/2}(W X − A), then G = 2 Ω^{1/2} · that · Xᵀ.
        let mut res = product(ws.as_ref(), e.x.as_ref());
        for c in 0..res.ncols() {
            let (r, a) = (res.col_as_slice_mut(c), self.a.col_as_slice(c));
            r.iter_mut().zip(a).for_each(|(r, a)| *r -= a);
        }
        let g = product(res.as_ref(), e.x.transpose());
        let p: Vec<[f64; 3]> = x.chunks_exact(3).map(|v| [v[0], v[1], v[2]]).collect();
        let tris = cage.triangles();
        const CHUNK: usize = 32;
        let parts: Vec<Vec<f64>> = (0..s.div_ceil(CHUNK))
            .into_par_iter()
            .map(|c| {
                let mut acc = vec![0.0; 3 * n];
                let mut point = vec![0.0; 3 * n];
                let mut h = vec![0.0; n];
                for i in c * CHUNK..(c * CHUNK + CHUNK).min(s) {
                    let q = v3(self.points[i]);
                    // h = G_i − g_i (g_i = Σ_k G_ik w_ik with the normalized
                    // weights); the raw sum S_i comes out of the same pass
                    // and divides the point's gradient at the end.
                    let gi: Vec<f64> = (0..n).map(|k| 2.0 * self.sqrt_w[i] * g[(i, k)]).collect();
                    let wi = &e.w[i * n..(i + 1) * n];
                    let mean: f64 = gi.iter().zip(wi).map(|(a, b)| a * b).sum();
                    for k in 0..n {
                        h[k] = gi[k] - mean;
                    }
                    point.iter_mut().for_each(|v| *v = 0.0);
                    let mut sum = 0.0;
                    for t in tris {
                        let e = t.map(|j| v3(p[j as usize]) - q);
                        let hf = t.map(|j| h[j as usize]);
                        if let Some((wf, ge)) = face_weights_vjp(e, hf) {
                            sum += wf[0] + wf[1] + wf[2];
                            for a in 0..3 {
                                let j = t[a] as usize;
                                point[3 * j] += ge[a].x;
                                point[3 * j + 1] += ge[a].y;
                                point[3 * j + 2] += ge[a].z;
                            }
                        }
                    }
                    if sum.abs() > 0.0 {
                        acc.iter_mut().zip(&point).for_each(|(a, v)| *a += v / sum);
                    }
                }
                acc
            })
            .collect();
        let mut out = vec![0.0; 3 * n];
        for part in parts {
            out.iter_mut().zip(part).for_each(|(o, v)| *o += v);
        }
        Ok(out)
    }
}

/// Width of the enclosure penalty's band above the margin, in mean cage
/// edge lengths (horse-gallop N = 40, 36 iterations: 0.2 reached E_RMS
/// 10.0, 0.5 reached 10.4 with a cage 1.5× as large).
const PENALTY_BAND: f64 = 0.2;

/// Smallest `|det[û₀ û₁ û₂]|` and arc for which a face's raw weights and
/// their derivatives are evaluated; a face seen (nearly) edge-on contributes
/// (nearly) nothing and is skipped in the gradient.
const EDGE_ON: f64 = 1e-9;

/// The raw mean value weights `u_a` one face adds to its corners for the
/// point at the origin, `e_a` the corners relative to it (module docs), and
/// `∂(Σ_a h_a u_a)/∂e_b` by reverse-mode differentiation of that formula.
/// `None` when the face is seen (nearly) edge-on, where its weights vanish,
/// or a corner is at the point.
fn face_weights_vjp(e: [DVec3; 3], h: [f64; 3]) -> Option<([f64; 3], [DVec3; 3])> {
    let d = e.map(|v| v.length());
    if d.iter().any(|&l| !(l > 0.0)) {
        return None;
    }
    let u = [e[0] / d[0], e[1] / d[1], e[2] / d[2]];
    let det = u[0].dot(u[1].cross(u[2]));
    if det.abs() < EDGE_ON {
        return None;
    }
    let mut theta = [0.0; 3];
    let mut nrm = [DVec3::ZERO; 3];
    let mut len = [0.0; 3];
    let mut diff = [DVec3::ZERO; 3];
    let mut sum = [DVec3::ZERO; 3];
    let mut m = DVec3::ZERO;
    for a in 0..3 {
        let (b, c) = (u[(a + 1) % 3], u[(a + 2) % 3]);
        let cr = b.cross(c);
        let l = cr.length();
        if !(l > EDGE_ON) {
            return None;
        }
        diff[a] = b - c;
        sum[a] = b + c;
        theta[a] = 2.0 * diff[a].length().atan2(sum[a].length());
        nrm[a] = cr / l;
        len[a] = l;
        m += 0.5 * theta[a] * nrm[a];
    }
    // Forward values, then adjoints.
    let num = [0, 1, 2].map(|a| nrm[a].dot(m));
    let den = [0, 1, 2].map(|a| nrm[a].dot(u[a]));
    let w = [0, 1, 2].map(|a| num[a] / (den[a] * d[a]));
    let mut u_bar = [DVec3::ZERO; 3];
    let mut d_bar = [0.0; 3];
    let mut n_bar = [DVec3::ZERO; 3];
    let mut m_bar = DVec3::ZERO;
    for a in 0..3 {
        let num_bar = h[a] / (den[a] * d[a]);
        let den_bar = -h[a] * w[a] / den[a];
        d_bar[a] -= h[a] * w[a] / d[a];
        n_bar[a] += num_bar * m + den_bar * u[a];
        m_bar += num_bar * nrm[a];
        u_bar[a] += den_bar * nrm[a];
    }
    for a in 0..3 {
        let (ib, ic) = ((a + 1) % 3, (a + 2) % 3);
        let theta_bar = 0.5 * m_bar.dot(nrm[a]);
        n_bar[a] += 0.5 * theta[a] * m_bar;
        // n = c / |c|.
        let c_bar = (n_bar[a] - nrm[a] * nrm[a].dot(n_bar[a])) / len[a];
        // c = u_b × u_c.
        u_bar[ib] += u[ic].cross(c_bar);
        u_bar[ic] += c_bar.cross(u[ib]);
        // θ = 2 atan2(p, q), p = |u_b − u_c|, q = |u_b + u_c|, p² + q² = 4.
        let (p, q) = (diff[a].length(), sum[a].length());
        let (p_bar, q_bar) = (theta_bar * q * 0.5, -theta_bar * p * 0.5);
        if p > 0.0 {
            let g = diff[a] * (p_bar / p);
            u_bar[ib] += g;
            u_bar[ic] -= g;
        }
        if q > 0.0 {
            let g = sum[a] * (q_bar / q);
            u_bar[ib] += g;
            u_bar[ic] += g;
        }
    }
    // u = e / |e|, d = |e|.
    Some((
        w,
        [0, 1, 2].map(|a| (u_bar[a] - u[a] * u[a].dot(u_bar[a])) / d[a] + d_bar[a] * u[a]),
    ))
}

/// The constraints a placed cage keeps, and per template vertex a lower
/// bound of its distance to the current cage.
struct Validity<'a> {
    tris: &'a [[u32; 3]],
    /// Face pairs sharing an edge.
    adjacent: Vec<(usize, usize)>,
    rest: &'a [[f64; 3]],
    margin: f64,
    lower: Vec<f64>,
    min_area2: f64,
    /// Width of the barrier band above the margin.
    band: f64,
}

fn face_normal(p: &[[f64; 3]], t: [u32; 3]) -> DVec3 {
    let [a, b, c] = t.map(|i| v3(p[i as usize]));
    (b - a).cross(c - a)
}

fn quality(p: &[[f64; 3]], t: [u32; 3]) -> f64 {
    let [a, b, c] = t.map(|i| v3(p[i as usize]));
    let e2 = (b - a).length_squared() + (c - b).length_squared() + (a - c).length_squared();
    2.0 * 3f64.sqrt() * (b - a).cross(c - a).length() / e2
}

/// Distance from `q` to a closed outward mesh, the nearest face, and
/// whether `q` is inside: `Some` when the closest point is inside a face
/// (the side of its plane decides), `None` when it is on an edge or vertex.
fn nearest_face(p: &[[f64; 3]], tris: &[[u32; 3]], q: [f64; 3]) -> (f64, usize, Option<bool>) {
    let mut best = (f64::INFINITY, 0, false);
    for (f, t) in tris.iter().enumerate() {
        let (x, bary) = closest_point_on_triangle(q, t.map(|i| p[i as usize]));
        let d = v3(x).distance_squared(v3(q));
        // Inside the face (not on its boundary) when every coordinate is
        // positive; degenerate faces are their edges (never interior).
        let interior = bary.iter().all(|&b| b > 0.0);
        if d < best.0 {
            best = (d, f, interior);
        }
    }
    let t = tris[best.1];
    let inside = best.2.then(|| {
        let [a, b, c] = t.map(|i| v3(p[i as usize]));
        (v3(q) - a).dot((b - a).cross(c - a)) < 0.0
    });
    (best.0.sqrt(), best.1, inside)
}

impl<'a> Validity<'a> {
    fn new(
        tris: &'a [[u32; 3]],
        rest: &'a [[f64; 3]],
        p: &[[f64; 3]],
        margin: f64,
        band: f64,
        diag: f64,
    ) -> Result<Self> {
        let mut edges: std::collections::HashMap<(u32, u32), usize> =
            std::collections::HashMap::new();
        let mut adjacent = Vec::new();
        for (f, t) in tris.iter().enumerate() {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                if let Some(g) = edges.remove(&(b, a)) {
                    adjacent.push((g, f));
                } else {
                    edges.insert((a, b), f);
                }
            }
        }
        let dist: Vec<(f64, bool)> = rest
            .par_iter()
            .map(|&q| (nearest_face(p, tris, q).0, winding_number(p, tris, q) > 0.5))
            .collect();
        if let Some(i) = dist.iter().position(|d| !d.1) {
            return Err(Error::Invalid(format!(
                "cage placement: template vertex {i} is outside the cage"
            )));
        }
        let lowest = dist.iter().map(|d| d.0).fold(f64::INFINITY, f64::min);
        Ok(Validity {
            tris,
            adjacent,
            rest,
            margin: margin.min(lowest),
            lower: dist.into_iter().map(|d| d.0).collect(),
            min_area2: 1e-10 * diag * diag,
            band,
        })
    }

    /// Whether the move `old → new` keeps every constraint: `Ok` with the
    /// new distance bounds, or `Err` marking the cage vertices to hold.
    fn check(
        &self,
        old: &[[f64; 3]],
        new: &[[f64; 3]],
    ) -> std::result::Result<Vec<f64>, (Vec<bool>, Rejection)> {
        let n = old.len();
        let mut bad = vec![false; n];
        let mark = |t: [u32; 3], bad: &mut Vec<bool>| {
            for i in t {
                bad[i as usize] = true;
            }
        };
        for &t in self.tris {
            let (n0, n1) = (face_normal(old, t), face_normal(new, t));
            let (l0, l1) = (n0.length(), n1.length());
            let q1 = quality(new, t);
            // A face already that small may stay (its vertices held), not shrink.
            if (l1 <= self.min_area2 && l1 < l0)
                || n0.dot(n1) < 0.05 * l0 * l1
                || (q1 < 0.02 && q1 < quality(old, t))
            {
                mark(t, &mut bad);
            }
        }
        for &(f, g) in &self.adjacent {
            let (tf, tg) = (self.tris[f], self.tris[g]);
            let cos = |p: &[[f64; 3]]| {
                let (a, b) = (face_normal(p, tf), face_normal(p, tg));
                a.dot(b) / (a.length() * b.length())
            };
            let c1 = cos(new);
            if c1 < -0.9 && c1 < cos(old) {
                mark(tf, &mut bad);
                mark(tg, &mut bad);
            }
        }
        if bad.iter().any(|&b| b) {
            return Err((bad, Rejection::Shape));
        }
        let pairs = self_intersections(new, self.tris);
        if !pairs.is_empty() {
            for (f, g) in pairs {
                mark(self.tris[f], &mut bad);
                mark(self.tris[g], &mut bad);
            }
            return Err((bad, Rejection::Intersection));
        }
        let mu = old
            .iter()
            .zip(new)
            .map(|(a, b)| (v3(*a) - v3(*b)).length())
            .fold(0.0, f64::max);
        let margin = self.margin;
        // Points whose bound stays above the margin after the largest move
        // cannot have reached the cage; the others are measured again (and,
        // if the move could have crossed them, tested for inside).
        let checked: Vec<(f64, Option<usize>)> = self
            .rest
            .par_iter()
            .zip(&self.lower)
            .map(|(&q, &lb)| {
                if lb - mu >= margin + self.band {
                    return (lb - mu, None);
                }
                let (d, f, inside) = nearest_face(new, self.tris, q);
                let outside = lb - mu <= 0.0
                    && !inside.unwrap_or_else(|| winding_number(new, self.tris, q) > 0.5);
                if d < margin || outside {
                    (d, Some(f))
                } else {
                    (d, None)
                }
            })
            .collect();
        for (_, f) in &checked {
            if let Some(f) = f {
                mark(self.tris[*f], &mut bad);
            }
        }
        if bad.iter().any(|&b| b) {
            return Err((bad, Rejection::Enclosure));
        }
        Ok(checked.into_iter().map(|c| c.0).collect())
    }

    /// The enclosure penalty `P = Σ_q max(0, 1 − (d_q − m)/δ)²` over the
    /// rest vertices (module docs), from their distances `lower` to the
    /// cage (exact for every vertex in the band: [`Validity::check`]
    /// measures those).
    fn penalty(&self, lower: &[f64]) -> f64 {
        lower
            .iter()
            .map(|&d| {
                let s = 1.0 - (d - self.margin) / self.band;
                if s > 0.0 { s * s } else { 0.0 }
            })
            .sum()
    }

    /// `∂P/∂C` (flattened cage × 3) at cage positions `p` whose distances
    /// are `lower`: a vertex `q` in the band, nearest to the point
    /// `x = Σ_a β_a c_a` of face `f`, adds `−2 s/δ · β_a (x − q)/d_q` to
    /// corner `a` (`s = 1 − (d_q − m)/δ`). Summed in fixed blocks.
    fn penalty_gradient(&self, p: &[[f64; 3]], lower: &[f64]) -> Vec<f64> {
        let n = p.len();
        let near: Vec<usize> = (0..lower.len())
            .filter(|&q| lower[q] < self.margin + self.band)
            .collect();
        const CHUNK: usize = 64;
        let parts: Vec<Vec<f64>> = near
            .par_chunks(CHUNK)
            .map(|chunk| {
                let mut acc = vec![0.0; 3 * n];
                for &k in chunk {
                    let q = self.rest[k];
                    let (d, f, _) = nearest_face(p, self.tris, q);
                    let s = 1.0 - (d - self.margin) / self.band;
                    if !(s > 0.0 && d > 0.0) {
                        continue;
                    }
                    let t = self.tris[f];
                    let (x, bary) = closest_point_on_triangle(q, t.map(|i| p[i as usize]));
                    let dir = (v3(x) - v3(q)) * (-2.0 * s / (self.band * d));
                    for a in 0..3 {
                        let j = t[a] as usize;
                        acc[3 * j] += bary[a] * dir.x;
                        acc[3 * j + 1] += bary[a] * dir.y;
                        acc[3 * j + 2] += bary[a] * dir.z;
                    }
                }
                acc
            })
            .collect();
        let mut out = vec![0.0; 3 * n];
        for part in parts {
            out.iter_mut().zip(part).for_each(|(o, v)| *o += v);
        }
        out
    }

    fn accept(&mut self, lower: Vec<f64>) {
        self.lower = lower;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tet_cage() -> Cage {
        let p = vec![
            [1.0, 1.0, 1.0],
            [-1.0, -1.0, 1.0],
            [-1.0, 1.0, -1.0],
            [1.0, -1.0, -1.0],
        ];
        let t = vec![[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]];
        Cage::new(cagecap_geom::TriMesh::new(p, t).unwrap())
            .unwrap()
            .0
    }

    #[test]
    fn face_weights_normalized_are_mean_value_coordinates() {
        let cage = tet_cage();
        let pts = [[0.1, 0.2, -0.05], [0.3, -0.2, 0.1], [-0.4, 0.1, 0.2]];
        let w = mean_value_coordinates(&cage, &pts);
        for (i, q) in pts.iter().enumerate() {
            let mut u = [0.0; 4];
            for t in cage.triangles() {
                let e = t.map(|j| v3(cage.positions()[j as usize]) - v3(*q));
                let wf = face_weights_vjp(e, [0.0; 3]).unwrap().0;
                for a in 0..3 {
                    u[t[a] as usize] += wf[a];
                }
            }
            let s: f64 = u.iter().sum();
            for k in 0..4 {
                assert!((u[k] / s - w.row(i)[k]).abs() < 1e-12, "{i} {k}");
            }
        }
    }

    #[test]
    fn faces_below_the_area_floor_may_grow_or_stay_but_not_shrink() {
        // Every face of the tetrahedron below the floor: a cage that starts
        // with a tiny face must still be able to move its other vertices.
        let cage = tet_cage();
        let p = cage.positions().to_vec();
        let rest = [[0.0, 0.0, 0.0], [0.1, -0.1, 0.05]];
        let mut v = Validity::new(cage.triangles(), &rest, &p, 0.0, 0.0, 1.0).unwrap();
        v.min_area2 = 100.0;
        let mut grown = p.clone();
        grown[0] = [1.2, 1.2, 1.2];
        assert!(v.check(&p, &grown).is_ok());
        let mut shrunk = p.clone();
        shrunk[0] = [0.8, 0.8, 0.8];
        match v.check(&p, &shrunk) {
            Err((bad, Rejection::Shape)) => assert!(bad[0]),
            other => panic!("shrinking faces below the floor accepted: {other:?}"),
        }
    }

    #[test]
    fn penalty_gradient_matches_finite_differences() {
        // Rest points inside the tetrahedron, all in the band, each with a
        // unique nearest face (a tie is not differentiable).
        let cage = tet_cage();
        let p = cage.positions().to_vec();
        let rest = [
            [0.2, 0.1, 0.25],
            [-0.3, -0.35, 0.2],
            [0.55, 0.45, 0.5],
            [0.1, -0.2, -0.05],
        ];
        let v = Validity::new(cage.triangles(), &rest, &p, 0.05, 0.6, 1.0).unwrap();
        let dist = |p: &[[f64; 3]]| -> Vec<f64> {
            rest.iter()
                .map(|&q| nearest_face(p, cage.triangles(), q).0)
                .collect()
        };
        let p0 = v.penalty(&dist(&p));
        assert!(p0 > 0.0, "no point in the band");
        let g = v.penalty_gradient(&p, &dist(&p));
        let h = 1e-6;
        for i in 0..p.len() {
            for k in 0..3 {
                let (mut pp, mut pm) = (p.clone(), p.clone());
                pp[i][k] += h;
                pm[i][k] -= h;
                let fd = (v.penalty(&dist(&pp)) - v.penalty(&dist(&pm))) / (2.0 * h);
                assert!(
                    (fd - g[3 * i + k]).abs() < 1e-6 * (1.0 + fd.abs()),
                    "vertex {i} axis {k}: {fd} vs {}",
                    g[3 * i + k]
                );
            }
        }
    }

    #[test]
    fn face_weights_vjp_matches_finite_differences() {
        let e = [
            DVec3::new(0.9, 0.3, 0.8),
            DVec3::new(-0.7, 0.6, 0.9),
            DVec3::new(0.1, -0.8, 1.1),
        ];
        let h = [0.3, -1.2, 0.7];
        let f = |e: [DVec3; 3]| {
            let w = face_weights_vjp(e, h).unwrap().0;
            h[0] * w[0] + h[1] * w[1] + h[2] * w[2]
        };
        let g = face_weights_vjp(e, h).unwrap().1;
        let eps = 1e-6;
        for a in 0..3 {
            for k in 0..3 {
                let mut ep = e;
                let mut em = e;
                ep[a][k] += eps;
                em[a][k] -= eps;
                let fd = (f(ep) - f(em)) / (2.0 * eps);
                assert!(
                    (fd - g[a][k]).abs() < 1e-7 * (1.0 + fd.abs()),
                    "{a} {k}: {fd} vs {}",
                    g[a][k]
                );
            }
        }
    }

    #[test]
    fn gradient_matches_finite_differences_of_the_objective() {
        // Template inside a tetrahedron-like cage, frames from two random
        // affine-plus-bend motions.
        // A tetrahedron's coordinates are barycentric (span W = affine maps,
        // whatever the cage): the icosahedron's depend on its vertices.
        let (ip, it) = cagecap_testkit::shapes::icosahedron(1.0);
        let ip: Vec<[f64; 3]> = ip
            .iter()
            .enumerate()
            .map(|(k, p)| p.map(|c| c * (1.0 + 0.1 * (k as f64).sin())))
            .collect();
        let cage = Cage::new(cagecap_geom::TriMesh::new(ip, it).unwrap())
            .unwrap()
            .0;
        let (sp, _) = cagecap_testkit::shapes::icosphere(1, 0.3);
        let rest: Vec<[f64; 3]> = sp
            .iter()
            .map(|p| [p[0] + 0.05, p[1], p[2] - 0.02])
            .collect();
        let samples = placement_samples(&rest, rest.len());
        let frames: Vec<Vec<[f64; 3]>> = (0..3)
            .map(|f| {
                let k = f as f64 + 1.0;
                rest.iter()
                    .map(|p| {
                        [
                            p[0] + 0.1 * k * p[1] * p[1],
                            p[1] + 0.05 * k * (3.0 * p[2]).sin(),
                            p[2] * (1.0 + 0.1 * k),
                        ]
                    })
                    .collect()
            })
            .collect();
        let problem = FitResidual::new(&rest, &samples, &frames).unwrap();
        let p0 = cage.positions().to_vec();
        let e0 = problem.evaluate_at(&cage, &p0).unwrap();
        let g = problem.gradient(&cage, &x_of(&p0), &e0).unwrap();
        let scale = g.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let h = 1e-6;
        for i in 0..p0.len() {
            for k in 0..3 {
                let (mut pp, mut pm) = (p0.clone(), p0.clone());
                pp[i][k] += h;
                pm[i][k] -= h;
                let fd = (problem.evaluate_at(&cage, &pp).unwrap().r
                    - problem.evaluate_at(&cage, &pm).unwrap().r)
                    / (2.0 * h);
                assert!(
                    (fd - g[3 * i + k]).abs() < 1e-4 * scale,
                    "vertex {i} axis {k}: {fd} vs {}",
                    g[3 * i + k]
                );
            }
        }
    }
}
