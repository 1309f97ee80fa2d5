//! The cage fit shared by CageIK (§2.3) and animation conversion (§3.3):
//!
//! `min_C  Σ_k γ_k ‖w_k · C − p_k‖² + α ‖L_C C − δ‖²`
//!
//! with `w_k` the binding's weights of constraint `k` (a template vertex, or
//! a barycentric anchor `Σ_j b_j w_{v_j}` on a face, §2.3.3), `p_k` its
//! target, `L_C` the cage Laplacian (uniform row-normalized or cotangent,
//! §2.3.1) and `δ = L_C C_rest` the rest cage's differential coordinates
//! (Sorkine et al. 2004, "Laplacian surface editing"). The normal matrix
//! depends only on the constraint set and the weights, so one
//! factorization serves every frame and every drag.

use crate::{Error, Result};
use cagecap_cage::{PlaybackCage, PlaybackWeights, Weights};
use cagecap_geom::TriMesh;
use cagecap_geom::laplacian::{cotangent_laplacian, normalized_uniform_laplacian};
use cagecap_geom::topology::Topology;
use cagecap_solve::{DenseRows, Energy, Factorization, Method, Problem, Rows, SparseRows};
use faer::linalg::matmul::matmul;
use faer::{Accum, Par};
use rayon::prelude::*;

/// Which cage Laplacian regularizes the fit (§2.3.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CageLaplacian {
    /// Row-normalized umbrella operator `I − D⁻¹A`.
    Uniform,
    /// Cotangent Laplacian (Pinkall & Polthier 1993), book Fig. 2.11.
    Cotangent,
}

/// The rows of the cage Laplacian `L_C` of `cage`.
pub fn cage_laplacian(cage: &TriMesh, kind: CageLaplacian) -> Result<SparseRows> {
    let m = match kind {
        CageLaplacian::Uniform => normalized_uniform_laplacian(&Topology::new(cage)),
        CageLaplacian::Cotangent => cotangent_laplacian(cage),
    };
    // CSC → CSR.
    let n = cage.vertex_count();
    let (sym, vals) = m.parts();
    let (ptr, idx) = (sym.col_ptr(), sym.row_idx());
    let mut rows: Vec<Vec<(usize, f64)>> = vec![Vec::new(); n];
    for j in 0..n {
        for p in ptr[j]..ptr[j + 1] {
            rows[idx[p]].push((j, vals[p]));
        }
    }
    Ok(SparseRows::from_rows(n, &rows)?)
}

/// The regularization energy `α ‖L_C C − δ‖²` with `δ = L_C reference`
/// (the rest cage, or the current pose).
pub fn laplacian_energy(rows: SparseRows, reference: &[[f64; 3]], alpha: f64) -> Result<Energy> {
    if reference.len() != rows.ncols {
        return Err(Error::Invalid(format!(
            "reference cage has {} vertices, the Laplacian {}",
            reference.len(),
            rows.ncols
        )));
    }
    let flat: Vec<f64> = reference.iter().flatten().copied().collect();
    let mut delta = vec![0.0; rows.nrows() * 3];
    rows.mul(&flat, 3, &mut delta);
    Ok(Energy::new(rows, delta).with_weight(alpha))
}

/// The binding's weight rows of the given template vertices.
pub fn vertex_rows(weights: &Weights, vertices: &[usize]) -> Result<SparseRows> {
    let n = weights.rows();
    let m = weights.cols();
    let mut rows = Vec::with_capacity(vertices.len());
    for &v in vertices {
        if v >= n {
            return Err(Error::Invalid(format!(
                "constraint vertex {v} out of range ({n} vertices)"
            )));
        }
        rows.push(weight_row(weights, v));
    }
    Ok(SparseRows::from_rows(m, &rows)?)
}

fn weight_row(weights: &Weights, v: usize) -> Vec<(usize, f64)> {
    match weights {
        Weights::Dense(d) => d
            .row(v)
            .iter()
            .enumerate()
            .filter(|e| *e.1 != 0.0)
            .map(|(j, &w)| (j, w))
            .collect(),
        Weights::Sparse(s) => {
            let (c, w) = s.row(v);
            c.iter().zip(w).map(|(&j, &w)| (j as usize, w)).collect()
        }
    }
}

/// A point on the template: face `face` at barycentric coordinates `bary`
/// (§2.3.3's anchors).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Anchor {
    /// Face index.
    pub face: u32,
    /// Barycentric coordinates on the face (summing to 1).
    pub bary: [f64; 3],
}

/// The weight rows of anchors: `Σ_j b_j w_{v_j}` over the face's corners.
pub fn anchor_rows(
    weights: &Weights,
    triangles: &[[u32; 3]],
    anchors: &[Anchor],
) -> Result<SparseRows> {
    let m = weights.cols();
    let mut rows = Vec::with_capacity(anchors.len());
    for (i, a) in anchors.iter().enumerate() {
        let t = triangles.get(a.face as usize).ok_or_else(|| {
            Error::Invalid(format!(
                "anchor {i}: face {} out of range ({} faces)",
                a.face,
                triangles.len()
            ))
        })?;
        if a.bary.iter().any(|b| !b.is_finite()) || (a.bary.iter().sum::<f64>() - 1.0).abs() > 1e-6
        {
            return Err(Error::Invalid(format!(
                "anchor {i}: barycentric coordinates {:?} must sum to 1",
                a.bary
            )));
        }
        let mut acc = vec![0.0; m];
        for (c, &b) in t.iter().zip(&a.bary) {
            for (j, w) in weight_row(weights, *c as usize) {
                acc[j] += b * w;
            }
        }
        rows.push(
            acc.into_iter()
                .enumerate()
                .filter(|e| e.1 != 0.0)
                .collect::<Vec<_>>(),
        );
    }
    Ok(SparseRows::from_rows(m, &rows)?)
}

/// Options of a cage fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitOptions {
    /// Weight α of the cage Laplacian energy (0: data only).
    pub alpha: f64,
    /// Which Laplacian.
    pub laplacian: CageLaplacian,
}

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions {
            alpha: 0.01,
            laplacian: CageLaplacian::Uniform,
        }
    }
}

/// A factorized cage fit for one constraint set: solve it for any targets.
///
/// The stacked energies (constraint rows with their weights γ, and the
/// cage Laplacian when α > 0) are factorized once by cagecap-solve's
/// [`Factorization`]; dense constraint rows (dense weights of template
/// vertices, anchors over dense weights) go in as [`DenseRows`], so the
/// normal matrix is one symmetric rank-k update and a new set of targets
/// costs one product `AᵀΓP` plus the two triangular solves.
pub struct CageFit {
    n_cage: usize,
    n_constraints: usize,
    factorization: Factorization,
    /// `δ` (cage × 3) when α > 0, else empty: the Laplacian energy's targets.
    delta: Vec<f64>,
    /// Dense constraint rows with unit weights (the rows of `A`, shared with
    /// the factorization) and the Laplacian part `α L_Cᵀ δ` of the normal
    /// right-hand side (cage × 3, zero when α = 0): what
    /// [`CageFit::solve_batched`] needs to form `AᵀP` itself, split by
    /// rows of `A`.
    dense: Option<(DenseRows, Vec<f64>)>,
    /// Few constraints (interactive CageIK): what a re-solve needs besides
    /// the factor, precomputed.
    interactive: Option<Interactive>,
}

/// Constraints up to which [`CageFit`] keeps an [`Interactive`] re-solve.
const INTERACTIVE_CONSTRAINTS: usize = 256;

/// The parts of the normal right-hand side `(ΓA)ᵀ P + α L_Cᵀ δ` that do
/// not change when only the targets `P` move (§2.3.5): the weighted rows
/// `γ_k w_k` and the whole Laplacian term. Built with the factorization
/// from the same α, δ and rows, and never updated: a fit with another α,
/// rest cage or constraint set is a new [`CageFit`].
struct Interactive {
    /// `γ_k w_k`, row-major `constraints × cage`.
    rows: Vec<f64>,
    /// `α L_Cᵀ δ` as three contiguous columns of `cage` values (all zero
    /// when α = 0).
    base: Vec<f64>,
}

impl std::fmt::Debug for CageFit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CageFit")
            .field("n_cage", &self.n_cage)
            .field("n_constraints", &self.n_constraints)
            .field("dense", &self.factorization.is_dense())
            .finish()
    }
}

fn check_alpha(alpha: f64) -> Result<()> {
    if alpha < 0.0 || !alpha.is_finite() {
        return Err(Error::Invalid(format!(
            "alpha {alpha} must be finite and ≥ 0"
        )));
    }
    Ok(())
}

/// Largest constraint matrix (entries) stored densely; above it the rows
/// stay sparse.
const DENSE_ENTRIES: usize = 50_000_000;

impl CageFit {
    /// Factorizes the fit for constraint rows `rows` (one per constraint,
    /// over the cage vertices; see [`vertex_rows`], [`anchor_rows`]) with
    /// per-constraint weights `gammas` (empty: all 1) around `rest_cage`.
    /// Rows with at least a quarter of their entries filled are stored
    /// densely for the solve.
    ///
    /// A constraint set that leaves cage vertices undetermined is
    /// [`Error::Solve`] naming them (add constraints or raise α).
    pub fn new(
        rows: SparseRows,
        gammas: Vec<f64>,
        rest_cage: &TriMesh,
        options: FitOptions,
    ) -> Result<Self> {
        check_alpha(options.alpha)?;
        let n_cage = rest_cage.vertex_count();
        if rows.ncols != n_cage {
            return Err(Error::Invalid(format!(
                "constraint rows span {} cage vertices, the cage has {n_cage}",
                rows.ncols
            )));
        }
        let m = rows.nrows();
        if !gammas.is_empty() && gammas.len() != m {
            return Err(Error::Invalid(format!(
                "{} constraint weights for {m} constraints",
                gammas.len()
            )));
        }
        if let Some(g) = gammas.iter().find(|g| !(g.is_finite() && **g >= 0.0)) {
            return Err(Error::Invalid(format!(
                "constraint weight {g} must be finite and ≥ 0"
            )));
        }
        let rows: Rows = if rows.nnz() * 4 >= m * n_cage && m * n_cage <= DENSE_ENTRIES {
            DenseRows::from_sparse(&rows).into()
        } else {
            rows.into()
        };
        Self::factorize(rows, gammas, rest_cage, options)
    }

    /// [`CageFit::new`] for template vertices `vertices` as constraints
    /// (all weights 1): with dense weights the constraint rows are copied
    /// straight from the weight rows.
    pub fn for_vertices(
        weights: &Weights,
        vertices: &[usize],
        rest_cage: &TriMesh,
        options: FitOptions,
    ) -> Result<Self> {
        check_alpha(options.alpha)?;
        let n_cage = rest_cage.vertex_count();
        match weights {
            Weights::Dense(d) if d.cols == n_cage && vertices.len() * n_cage <= DENSE_ENTRIES => {
                if let Some(&v) = vertices.iter().find(|&&v| v >= d.rows) {
                    return Err(Error::Invalid(format!(
                        "constraint vertex {v} out of range ({} vertices)",
                        d.rows
                    )));
                }
                let mut a = Vec::with_capacity(vertices.len() * n_cage);
                for &v in vertices {
                    a.extend_from_slice(d.row(v));
                }
                let rows = DenseRows::new(vertices.len(), n_cage, a)?;
                Self::factorize(rows.into(), Vec::new(), rest_cage, options)
            }
            _ => Self::new(
                vertex_rows(weights, vertices)?,
                Vec::new(),
                rest_cage,
                options,
            ),
        }
    }

    /// The problem `γ`-weighted constraint rows + `α` cage Laplacian,
    /// factorized (targets are given per solve).
    fn factorize(
        rows: Rows,
        gammas: Vec<f64>,
        rest_cage: &TriMesh,
        options: FitOptions,
    ) -> Result<Self> {
        let n_cage = rest_cage.vertex_count();
        let n_constraints = rows.nrows();
        let dense_rows = match &rows {
            Rows::Dense(d) if gammas.is_empty() => Some(d.clone()),
            _ => None,
        };
        let mut problem = Problem::new(n_cage, 3)
            .with_energy(Energy::new(rows, vec![0.0; n_constraints * 3]).with_row_weights(gammas));
        let mut delta = Vec::new();
        if options.alpha > 0.0 {
            let lap = laplacian_energy(
                cage_laplacian(rest_cage, options.laplacian)?,
                rest_cage.positions(),
                options.alpha,
            )?;
            delta = lap.rhs.clone();
            problem.energies.push(lap);
        }
        let factorization = Factorization::new(&problem, Method::Auto)?;
        let interactive = if n_constraints <= INTERACTIVE_CONSTRAINTS {
            let data = &problem.energies[0];
            let mut rows = vec![0.0; n_constraints * n_cage];
            for (k, dst) in rows.chunks_exact_mut(n_cage).enumerate() {
                let g = data.row_weight(k);
                let (cs, vs) = data.rows.row(k);
                for (&c, &v) in cs.iter().zip(vs) {
                    dst[c as usize] += g * v;
                }
            }
            let zeros = vec![0.0; n_constraints * 3];
            let lap = if delta.is_empty() {
                vec![0.0; n_cage * 3]
            } else {
                factorization.normal_rhs_with(&[&zeros, &delta], &[])?
            };
            let mut base = vec![0.0; n_cage * 3];
            for (i, v) in lap.chunks_exact(3).enumerate() {
                for (c, &x) in v.iter().enumerate() {
                    base[c * n_cage + i] = x;
                }
            }
            Some(Interactive { rows, base })
        } else {
            None
        };
        let dense = match dense_rows {
            Some(d) => {
                let lap = if delta.is_empty() {
                    vec![0.0; n_cage * 3]
                } else {
                    let zeros = vec![0.0; n_constraints * 3];
                    factorization.normal_rhs_with(&[&zeros, &delta], &[])?
                };
                Some((d, lap))
            }
            None => None,
        };
        Ok(CageFit {
            n_cage,
            n_constraints,
            factorization,
            delta,
            interactive,
            dense,
        })
    }

    /// Number of constraints.
    pub fn constraint_count(&self) -> usize {
        self.n_constraints
    }

    /// Number of cage vertices.
    pub fn cage_vertex_count(&self) -> usize {
        self.n_cage
    }

    /// The cage that best meets `targets` (one per constraint).
    pub fn solve(&self, targets: &[[f64; 3]]) -> Result<Vec<[f64; 3]>> {
        let mut out = vec![[0.0; 3]; self.n_cage];
        self.solve_into(targets, &mut out)?;
        Ok(out)
    }

    /// [`CageFit::solve`] into `out` (one per cage vertex), the interactive
    /// CageIK re-solve (§2.3.5): the right-hand side `(ΓA)ᵀ P + α L_Cᵀ δ`
    /// with the Laplacian term precomputed at factorization (for up to 256
    /// constraints; then `Σ_k (γ_k w_k) p_kᵀ` is the only work before the
    /// triangular solves, [`Factorization::solve_normal_columns_in_place`]),
    /// else formed and solved in `out` ([`Factorization::solve_into`]).
    pub fn solve_into(&self, targets: &[[f64; 3]], out: &mut [[f64; 3]]) -> Result<()> {
        if targets.len() != self.n_constraints || out.len() != self.n_cage {
            return Err(Error::Invalid(format!(
                "{} targets for {} constraints, {} outputs for {} cage vertices",
                targets.len(),
                self.n_constraints,
                out.len(),
                self.n_cage
            )));
        }
        let flat = targets.as_flattened();
        if flat.iter().any(|v| !v.is_finite()) {
            return Err(Error::Invalid(
                "a target has a non-finite coordinate".into(),
            ));
        }
        if let Some(ia) = &self.interactive {
            let n = self.n_cage;
            let mut x = ia.base.clone();
            anchor_rhs(&ia.rows, targets, n, &mut x);
            self.factorization.solve_normal_columns_in_place(&mut x)?;
            for (i, o) in out.iter_mut().enumerate() {
                *o = [x[i], x[n + i], x[2 * n + i]];
            }
            return Ok(());
        }
        let out = out.as_flattened_mut();
        if self.delta.is_empty() {
            self.factorization.solve_into(&[flat], &[], out)?;
        } else {
            self.factorization
                .solve_into(&[flat, &self.delta], &[], out)?;
        }
        Ok(())
    }
}

/// `x_c += Σ_k p_{k,c} (γ_k w_k)` for the three columns `x_c` (`n` each)
/// of a right-hand side: one axpy over the cage per constraint and
/// coordinate, compiled for AVX-512F or AVX2 with FMA where the CPU has
/// them.
fn anchor_rhs(rows: &[f64], targets: &[[f64; 3]], n: usize, x: &mut [f64]) {
    #[inline(always)]
    fn kernel<const FMA: bool>(rows: &[f64], targets: &[[f64; 3]], n: usize, x: &mut [f64]) {
        for (row, t) in rows.chunks_exact(n).zip(targets) {
            for (xc, &tc) in x.chunks_exact_mut(n).zip(t) {
                for (v, &a) in xc.iter_mut().zip(row) {
                    *v = if FMA { a.mul_add(tc, *v) } else { *v + a * tc };
                }
            }
        }
    }
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("fma")
        {
            #[target_feature(enable = "avx512f,fma")]
            fn wide(rows: &[f64], targets: &[[f64; 3]], n: usize, x: &mut [f64]) {
                kernel::<true>(rows, targets, n, x)
            }
            // SAFETY: the CPU supports AVX-512F and FMA (checked above).
            return unsafe { wide(rows, targets, n, x) };
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            #[target_feature(enable = "avx2,fma")]
            fn mid(rows: &[f64], targets: &[[f64; 3]], n: usize, x: &mut [f64]) {
                kernel::<true>(rows, targets, n, x)
            }
            // SAFETY: the CPU supports AVX2 and FMA (checked above).
            return unsafe { mid(rows, targets, n, x) };
        }
    }
    kernel::<false>(rows, targets, n, x)
}

/// Frames per batch of [`CageFit::solve_many`] (sparse or weighted
/// constraint rows) and [`reconstruct_frames`]: one matrix product per
/// batch; batches run in parallel, each sequentially, so results do not
/// depend on the thread count (`3·16` columns fill the f64 GEMM kernel's
/// 48 rows exactly).
const BATCH: usize = 16;

/// Row ranges of `A` per task of [`CageFit::solve_rows`]: a fixed number,
/// so two (or 4, 8) threads get equal work whatever the frame count,
/// and the partial sums are added in a fixed order.
const ROW_TASKS: usize = 8;

/// Rows of `A` per product inside a task of [`CageFit::solve_rows`]: 256
/// rows of 141 weights (289 KB) and of `3F` targets (175 frames: 1.1 MB)
/// stay in a core's 2 MiB L2 cache while they are multiplied.
const ROW_BLOCK: usize = 256;

/// Frames per call of [`CageFit::solve_rows`] (bounds its partial sums:
/// `ROW_TASKS × cage × 3·256` values, 6.9 MB for 141 cage vertices).
const ROW_FRAMES: usize = 256;

impl CageFit {
    /// Cages for many target sets at once (`targets[f]` one per
    /// constraint). See [`CageFit::solve_batched`].
    pub fn solve_many(&self, targets: &[&[[f64; 3]]]) -> Result<Vec<Vec<[f64; 3]>>> {
        let m = self.n_constraints;
        for (f, t) in targets.iter().enumerate() {
            if t.len() != m {
                return Err(Error::Invalid(format!(
                    "target set {f} has {} targets for {m} constraints",
                    t.len()
                )));
            }
        }
        self.solve_batched(targets, None)
    }

    /// Cages for the target sets `sets`, target `k` of set `f` being
    /// `sets[f][index[k]]` (`sets[f][k]` without an index; the caller has
    /// checked every index is in range). Dense unit-weight rows go through
    /// [`CageFit::solve_rows`]; otherwise each batch of `B` = [`BATCH`] sets
    /// is one multi-right-hand-side solve with `3B`
    /// columns (targets `m × 3B`, gathered row by row so each row of the
    /// batch is written once, `δ` repeated `B` times), so dense rows cost one
    /// product `(ΓA)ᵀ [P_1 … P_B]` and the two triangular solves take all
    /// `3B` columns together.
    fn solve_batched<S: AsRef<[[f64; 3]]> + Sync>(
        &self,
        sets: &[S],
        index: Option<&[usize]>,
    ) -> Result<Vec<Vec<[f64; 3]>>> {
        if let Some((a, lap)) = &self.dense {
            let mut out = Vec::with_capacity(sets.len());
            for (c, chunk) in sets.chunks(ROW_FRAMES).enumerate() {
                out.extend(self.solve_rows(a, lap, chunk, index, c * ROW_FRAMES)?);
            }
            return Ok(out);
        }
        let (n, m) = (self.n_cage, self.n_constraints);
        let count = sets.len();
        let batches: Vec<usize> = (0..count).step_by(BATCH).collect();
        let parts: Vec<Vec<Vec<[f64; 3]>>> = batches
            .par_iter()
            .map(|&first| {
                let b = BATCH.min(count - first);
                let w = 3 * b;
                let frames: Vec<&[[f64; 3]]> =
                    sets[first..first + b].iter().map(|s| s.as_ref()).collect();
                // P: m × 3B row-major, column 3f+d = coordinate d of set f.
                // `bad` stays 0 unless a coordinate is not finite (x − x is
                // NaN for ±∞ and NaN).
                let mut p = vec![0.0; m * w];
                let mut bad = 0.0f64;
                for (k, row) in p.chunks_exact_mut(w).enumerate() {
                    let src = index.map_or(k, |ix| ix[k]);
                    for (dst, fr) in row.chunks_exact_mut(3).zip(&frames) {
                        let t = fr[src];
                        bad += (t[0] - t[0]) + (t[1] - t[1]) + (t[2] - t[2]);
                        dst.copy_from_slice(&t);
                    }
                }
                if bad != 0.0 {
                    return Err(non_finite_target(&frames, index, m, first));
                }
                let mut x = vec![0.0; n * w];
                if self.delta.is_empty() {
                    self.factorization.solve_into(&[&p], &[], &mut x)?;
                } else {
                    let d: Vec<f64> = self
                        .delta
                        .chunks_exact(3)
                        .flat_map(|di| std::iter::repeat_n(di, b).flatten().copied())
                        .collect();
                    self.factorization.solve_into(&[&p, &d], &[], &mut x)?;
                }
                Ok((0..b)
                    .map(|f| {
                        x.chunks_exact(w)
                            .map(|xi| [xi[3 * f], xi[3 * f + 1], xi[3 * f + 2]])
                            .collect()
                    })
                    .collect())
            })
            .collect::<Result<_>>()?;
        Ok(parts.into_iter().flatten().collect())
    }

    /// [`CageFit::solve_batched`] for dense constraint rows `A` with unit
    /// weights: `AᵀP` for all `F` sets at once (`P` = targets `m × 3F`),
    /// split by rows of `A` into [`ROW_TASKS`] fixed ranges. Each task
    /// gathers [`ROW_BLOCK`] rows of targets at a time from the sets (one
    /// cache-resident block, read once) and adds `A_blockᵀ P_block` into its
    /// own `cage × 3F` partial sum; the partials are added in task order,
    /// the Laplacian part `α L_Cᵀ δ` added per set, and the normal
    /// equations solved for all `3F` columns at once. Every sum is in a
    /// fixed order: the result does not depend on the thread count.
    /// `first` numbers the sets in errors.
    fn solve_rows<S: AsRef<[[f64; 3]]> + Sync>(
        &self,
        a: &DenseRows,
        lap: &[f64],
        sets: &[S],
        index: Option<&[usize]>,
        first: usize,
    ) -> Result<Vec<Vec<[f64; 3]>>> {
        let (n, m) = (self.n_cage, self.n_constraints);
        let frames: Vec<&[[f64; 3]]> = sets.iter().map(|s| s.as_ref()).collect();
        let count = frames.len();
        let r = 3 * count;
        if count == 0 {
            return Ok(Vec::new());
        }
        let values = a.values();
        let partials: Vec<Vec<f64>> = (0..ROW_TASKS)
            .into_par_iter()
            .map(|t| {
                let (k0, k1) = (m * t / ROW_TASKS, m * (t + 1) / ROW_TASKS);
                let mut acc = vec![0.0; n * r];
                let mut p = vec![0.0; ROW_BLOCK.min(k1 - k0) * r];
                // `bad` stays 0 unless a coordinate is not finite (x − x
                // is NaN for ±∞ and NaN).
                let mut bad = 0.0f64;
                for b0 in (k0..k1).step_by(ROW_BLOCK) {
                    let b1 = (b0 + ROW_BLOCK).min(k1);
                    let pb = &mut p[..(b1 - b0) * r];
                    // Set by set: each reads one contiguous run of targets
                    // (hundreds of interleaved streams would defeat the
                    // prefetcher) into the cache-resident block.
                    for (f, fr) in frames.iter().enumerate() {
                        let fr = match index {
                            None => &fr[b0..b1],
                            Some(_) => fr,
                        };
                        for (j, row) in pb.chunks_exact_mut(r).enumerate() {
                            let v = match index {
                                None => fr[j],
                                Some(ix) => fr[ix[b0 + j]],
                            };
                            bad += (v[0] - v[0]) + (v[1] - v[1]) + (v[2] - v[2]);
                            row[3 * f..3 * f + 3].copy_from_slice(&v);
                        }
                    }
                    // A_blockᵀ: cage × rows, column-major in A's row-major
                    // storage.
                    let at =
                        faer::MatRef::from_column_major_slice(&values[b0 * n..b1 * n], n, b1 - b0);
                    matmul(
                        faer::MatMut::from_row_major_slice_mut(&mut acc, n, r),
                        Accum::Add,
                        at,
                        faer::MatRef::from_row_major_slice(pb, b1 - b0, r),
                        1.0,
                        Par::Seq,
                    );
                }
                (bad == 0.0).then_some(acc)
            })
            .collect::<Option<Vec<_>>>()
            .ok_or_else(|| non_finite_target(&frames, index, m, first))?;
        // Σ_t partial_t in task order, plus α L_Cᵀ δ, one cage row per item.
        let mut rhs = vec![0.0; n * r];
        rhs.par_chunks_mut(r).enumerate().for_each(|(i, row)| {
            for part in &partials {
                for (x, y) in row.iter_mut().zip(&part[i * r..(i + 1) * r]) {
                    *x += y;
                }
            }
            let l = &lap[3 * i..3 * i + 3];
            for x in row.chunks_exact_mut(3) {
                for d in 0..3 {
                    x[d] += l[d];
                }
            }
        });
        drop(partials);
        self.factorization.solve_normal_in_place(&mut rhs)?;
        Ok((0..count)
            .map(|f| {
                rhs.chunks_exact(r)
                    .map(|xi| [xi[3 * f], xi[3 * f + 1], xi[3 * f + 2]])
                    .collect()
            })
            .collect())
    }
}

/// The error for the first non-finite target, sets in order (set numbers
/// from `first`).
fn non_finite_target(
    frames: &[&[[f64; 3]]],
    index: Option<&[usize]>,
    m: usize,
    first: usize,
) -> Error {
    for (f, fr) in frames.iter().enumerate() {
        for k in 0..m {
            let t = fr[index.map_or(k, |ix| ix[k])];
            if !(t[0].is_finite() && t[1].is_finite() && t[2].is_finite()) {
                return Error::Invalid(format!(
                    "target set {}: target {k} has a non-finite coordinate",
                    first + f
                ));
            }
        }
    }
    Error::Invalid("a target has a non-finite coordinate".into())
}

/// Converts frames to cages (§3.3): for each frame, the targets are the
/// frame's positions at `constraints`; frames are solved in batches
/// ([`CageFit::solve_many`]) straight from the frames, and the result does
/// not depend on the thread count.
pub fn convert_frames(
    fit: &CageFit,
    constraints: &[usize],
    frames: &[Vec<[f64; 3]>],
) -> Result<Vec<Vec<[f64; 3]>>> {
    if constraints.len() != fit.n_constraints {
        return Err(Error::Invalid(format!(
            "{} constraint vertices for a fit of {} constraints",
            constraints.len(),
            fit.n_constraints
        )));
    }
    let highest = constraints.iter().copied().max().unwrap_or(0);
    if let Some(f) = frames.iter().position(|fr| fr.len() <= highest) {
        return Err(Error::Invalid(format!(
            "frame {f} has {} vertices; constraint {highest} is missing",
            frames[f].len()
        )));
    }
    fit.solve_batched(frames, Some(constraints))
}

/// The reconstructed meshes `V_f = W C_f` (the forward deformation of
/// §2.2) of many cage frames: with dense weights, one product
/// `W [C_1 … C_B]` per batch of frames, so `W` is read once per batch
/// rather than once per frame; sparse weights deform frame by frame.
/// Deterministic regardless of the thread count.
pub fn reconstruct_frames(
    weights: &Weights,
    cages: &[Vec<[f64; 3]>],
) -> Result<Vec<Vec<[f64; 3]>>> {
    let (rows, n) = (weights.rows(), weights.cols());
    if let Some(f) = cages.iter().position(|c| c.len() != n) {
        return Err(Error::Invalid(format!(
            "cage frame {f} has {} vertices, the weights {n}",
            cages[f].len()
        )));
    }
    let Weights::Dense(d) = weights else {
        return cages
            .par_iter()
            .map(|c| {
                let mut out = vec![[0.0; 3]; rows];
                cagecap_cage::deform(weights, c, &mut out)?;
                Ok(out)
            })
            .collect();
    };
    // Wᵀ (n × N) is column-major in the weights' row-major storage; the
    // product Rᵀ = [C_1 … C_B]ᵀ Wᵀ puts each vertex's 3B coordinates
    // together, so every frame reads back contiguous triples.
    let wt = faer::MatRef::from_column_major_slice(&d.values, n, rows);
    let batches: Vec<&[Vec<[f64; 3]>]> = cages.chunks(BATCH).collect();
    let parts: Vec<Vec<Vec<[f64; 3]>>> = batches
        .par_iter()
        .map(|batch| {
            let b = batch.len();
            let ct = faer::Mat::<f64>::from_fn(3 * b, n, |r, j| batch[r / 3][j][r % 3]);
            let mut rt = faer::Mat::<f64>::zeros(3 * b, rows);
            matmul(rt.as_mut(), Accum::Replace, ct.as_ref(), wt, 1.0, Par::Seq);
            (0..b)
                .map(|f| {
                    (0..rows)
                        .map(|i| {
                            let c = rt.col_as_slice(i);
                            [c[3 * f], c[3 * f + 1], c[3 * f + 2]]
                        })
                        .collect()
                })
                .collect()
        })
        .collect();
    Ok(parts.into_iter().flatten().collect())
}

/// The reconstructed meshes `V_f = W C_f` (§2.2's forward deformation) of
/// many cage frames, computed in `f32`: reconstruction in f32 through
/// cagecap-cage's playback weights ([`PlaybackWeights::deform_frames`]:
/// weights stored as `f32` or 16-bit fixed point, cage centred on its
/// centroid, every 16-row block of weights read once for all frames).
/// Within `f32` rounding of [`reconstruct_frames`] (crane in its 141-vertex
/// MVC cage: a few 1e-7 of the mesh diagonal), far below E_RMS resolution;
/// conversion writes float32 meshes and trajectories anyway. The cages
/// themselves stay `f64` (the solve is ill-conditioned). Deterministic for
/// any thread count. Errors name the cage frame that is not finite or has
/// the wrong vertex count.
pub fn reconstruct_frames_f32(
    weights: &PlaybackWeights,
    cages: &[Vec<[f64; 3]>],
) -> Result<Vec<Vec<[f32; 3]>>> {
    let mut loaded = vec![PlaybackCage::default(); cages.len()];
    loaded
        .par_iter_mut()
        .zip(cages)
        .enumerate()
        .try_for_each(|(f, (pc, c))| {
            weights
                .load_cage(c, pc)
                .map_err(|e| Error::Invalid(format!("cage frame {f}: {e}")))
        })?;
    Ok(weights.deform_frames(&loaded)?)
}
