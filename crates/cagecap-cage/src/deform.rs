//! Forward deformation `v = W c`: one frame, whole trajectories, and an
//! `f32` structure-of-arrays path for playback.
//!
//! Every point is a fixed-order dot product of its weight row with the cage
//! coordinates, so results do not depend on the number of threads. The
//! dense `f64` kernels are compiled for AVX-512F, for AVX2+FMA and for the
//! baseline target, the widest one the CPU has being picked at run time
//! (their lane counts differ, so their roundings may); the sparse `f64`
//! kernel reads each cage vertex as one padded `[x, y, z, 0]` vector and
//! adds the terms in row order, the same on every target. The `f64` dense
//! path streams `8·rows·cols` bytes per call (11.3 MB for crane's
//! 10 002 × 141) and is bound by memory bandwidth; [`PlaybackWeights`]
//! stores 4 or 2 bytes per weight for playback.

use crate::weights::{DenseWeights, SparseWeights, Weights};
use crate::{Error, Result};
use rayon::prelude::*;

/// Rows per rayon task: large enough that scheduling costs nothing, small
/// enough that two threads share the work evenly.
const BLOCK: usize = 256;

/// Rows per group of [`deform_trajectory`]: 1024 rows of 141 `f64` weights
/// are 1.1 MiB, within one core's L2 cache here.
const TRAJECTORY_ROWS: usize = 1024;

fn check_sizes(rows: usize, cols: usize, cage: usize, out: usize) -> Result<()> {
    if cage != cols {
        return Err(Error::Invalid(format!(
            "the cage has {cage} vertices but the weights have {cols} columns; \
             use a deformed copy of the binding's rest cage"
        )));
    }
    if out != rows {
        return Err(Error::Invalid(format!(
            "output buffer holds {out} points, the weights have {rows} rows"
        )));
    }
    Ok(())
}

/// Deforms one frame: `out_i = Σ_j W_ij c_j` (Savoye 2014 eq. 2.1; the
/// linear cage deformation every coordinate but Green's uses).
pub fn deform(weights: &Weights, cage: &[[f64; 3]], out: &mut [[f64; 3]]) -> Result<()> {
    check_sizes(weights.rows(), weights.cols(), cage.len(), out.len())?;
    match weights {
        Weights::Dense(d) => {
            let (cx, cy, cz) = soa(cage);
            dense_f64(d, &cx, &cy, &cz, out)
        }
        Weights::Sparse(s) => sparse_f64(s, &padded(cage), out)?,
    }
    Ok(())
}

/// Deforms a whole trajectory: `cages` holds `F` cage frames of
/// `weights.cols()` vertices each, back to back, `out` receives `F` mesh
/// frames of `weights.rows()` points. Frames run in parallel.
pub fn deform_trajectory(
    weights: &Weights,
    cages: &[[f64; 3]],
    out: &mut [[f64; 3]],
) -> Result<()> {
    let m = weights.cols();
    let n = weights.rows();
    if m == 0 || cages.len() % m != 0 {
        return Err(Error::Invalid(format!(
            "{} cage positions are not a whole number of {m}-vertex frames",
            cages.len()
        )));
    }
    let frames = cages.len() / m;
    if out.len() != frames * n {
        return Err(Error::Invalid(format!(
            "output holds {} points, {frames} frames of {n} points need {}",
            out.len(),
            frames * n
        )));
    }
    if n == 0 {
        return Ok(());
    }
    // Rows in groups whose weights stay in a core's cache while every frame
    // is multiplied with them: the weights are read from memory once, not
    // once per frame.
    let cage_soa: Vec<(Vec<f64>, Vec<f64>, Vec<f64>)> = cages.par_chunks(m).map(soa).collect();
    let cage_aos: Vec<Vec<[f64; 4]>> = match weights {
        Weights::Sparse(_) => cages.par_chunks(m).map(padded).collect(),
        Weights::Dense(_) => Vec::new(),
    };
    let mut frames_out: Vec<&mut [[f64; 3]]> = out.chunks_mut(n).collect();
    for g0 in (0..n).step_by(TRAJECTORY_ROWS) {
        let g1 = (g0 + TRAJECTORY_ROWS).min(n);
        frames_out
            .par_iter_mut()
            .zip(cage_soa.par_iter())
            .enumerate()
            .try_for_each(|(f, (o, (cx, cy, cz)))| {
                for b0 in (g0..g1).step_by(BLOCK) {
                    let b1 = (b0 + BLOCK).min(g1);
                    let ob = &mut o[b0..b1];
                    match weights {
                        Weights::Dense(d) => dense_rows_f64(d, b0, cx, cy, cz, ob),
                        Weights::Sparse(s) => sparse_rows_f64(s, b0, &cage_aos[f], ob)?,
                    }
                }
                Ok::<(), Error>(())
            })?;
    }
    Ok(())
}

fn soa(cage: &[[f64; 3]]) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    (
        cage.iter().map(|p| p[0]).collect(),
        cage.iter().map(|p| p[1]).collect(),
        cage.iter().map(|p| p[2]).collect(),
    )
}

/// The cage as padded `[x, y, z, 0]` rows (one vector load per vertex).
fn padded(cage: &[[f64; 3]]) -> Vec<[f64; 4]> {
    cage.iter().map(|p| [p[0], p[1], p[2], 0.0]).collect()
}

fn dense_f64(d: &DenseWeights, cx: &[f64], cy: &[f64], cz: &[f64], out: &mut [[f64; 3]]) {
    out.par_chunks_mut(BLOCK)
        .enumerate()
        .for_each(|(b, ob)| dense_rows_f64(d, b * BLOCK, cx, cy, cz, ob));
}

/// Sparse rows are cheap (a few weights each): a few large tasks per
/// thread, so scheduling does not dominate.
fn sparse_f64(s: &SparseWeights, cage: &[[f64; 4]], out: &mut [[f64; 3]]) -> Result<()> {
    let rows = out
        .len()
        .div_ceil(4 * rayon::current_num_threads())
        .max(BLOCK);
    out.par_chunks_mut(rows)
        .enumerate()
        .try_for_each(|(b, ob)| sparse_rows_f64(s, b * rows, cage, ob))
}

fn dense_rows_f64(
    d: &DenseWeights,
    first: usize,
    cx: &[f64],
    cy: &[f64],
    cz: &[f64],
    out: &mut [[f64; 3]],
) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU supports the features the function is compiled for.
            unsafe { kernels::dense_rows_f64_avx512(d, first, [cx, cy, cz], out) };
            return;
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU supports the features the function is compiled for.
            unsafe { kernels::dense_rows_f64_avx2(d, first, [cx, cy, cz], out) };
            return;
        }
    }
    kernels::dense_rows_f64::<4>(d, first, [cx, cy, cz], out)
}

/// Sparse rows `first..first + out.len()`; an error (and `out` partly
/// written) if the CSR arrays are inconsistent or a column exceeds the cage.
fn sparse_rows_f64(
    s: &SparseWeights,
    first: usize,
    cage: &[[f64; 4]],
    out: &mut [[f64; 3]],
) -> Result<()> {
    let ok = 'k: {
        let Some(rs) = s.row_start.get(first..first + out.len() + 1) else {
            break 'k false;
        };
        let (a, b) = (rs[0], rs[rs.len() - 1]);
        if rs.windows(2).any(|w| w[0] > w[1]) || b > s.col_index.len().min(s.values.len()) {
            break 'k false;
        }
        let (c, v) = (&s.col_index[a..b], &s.values[a..b]);
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports the features the function is compiled for.
            break 'k unsafe { kernels::sparse_rows_f64_avx2(rs, c, v, cage, out) };
        }
        kernels::sparse_rows_f64(rs, c, v, cage, out)
    };
    if ok {
        Ok(())
    } else {
        Err(Error::Invalid(
            "sparse weights: inconsistent CSR arrays or a column beyond the cage (SparseWeights::check says which)"
                .into(),
        ))
    }
}

mod kernels {
    use super::DenseWeights;

    /// Rows sharing each load of the cage coordinates (register blocking:
    /// per step, 3 cage loads and `R` weight loads feed `3R` FMAs).
    const R: usize = 4;

    /// Sparse rows against the padded cage: per row one 4-wide product and
    /// sum per stored weight, in row order (multiply, then add). `rs` are
    /// the rows' offsets (non-decreasing), relative to `rs[0]` into `c` /
    /// `v`; false if a column exceeds the cage.
    #[inline(always)]
    pub(super) fn sparse_rows_f64(
        rs: &[usize],
        c: &[u32],
        v: &[f64],
        cage: &[[f64; 4]],
        out: &mut [[f64; 3]],
    ) -> bool {
        let a = rs[0];
        for (r, o) in out.iter_mut().enumerate() {
            let row = rs[r] - a..rs[r + 1] - a;
            let mut acc = [0.0f64; 4];
            for (&j, &w) in c[row.clone()].iter().zip(&v[row]) {
                let Some(p) = cage.get(j as usize) else {
                    return false;
                };
                for l in 0..4 {
                    acc[l] += w * p[l];
                }
            }
            *o = [acc[0], acc[1], acc[2]];
        }
        true
    }

    /// [`sparse_rows_f64`] with explicit 4-wide vectors: one cage load, one
    /// broadcast, one multiply and one add per stored weight (the same
    /// operations in the same order, so the same bits), four rows of equal
    /// length interleaved so their sums' latencies overlap.
    ///
    /// # Safety
    /// AVX2 available; `rs` as for [`sparse_rows_f64`].
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn sparse_rows_f64_avx2(
        rs: &[usize],
        c: &[u32],
        v: &[f64],
        cage: &[[f64; 4]],
        out: &mut [[f64; 3]],
    ) -> bool {
        use std::arch::x86_64::*;
        let n = out.len();
        let m = cage.len();
        let a = rs[0];
        let cp = cage.as_ptr() as *const f64;
        let put = |o: &mut [f64; 3], acc: __m256d| {
            let mut t = [0.0f64; 4];
            // SAFETY: `t` holds four values; AVX is enabled here.
            unsafe { _mm256_storeu_pd(t.as_mut_ptr(), acc) };
            *o = [t[0], t[1], t[2]];
        };
        let mut r = 0;
        while r < n {
            let s0 = rs[r] - a;
            let len = rs[r + 1] - rs[r];
            if r + 4 <= n && rs[r + 4] - rs[r] == 4 * len && rs[r + 2] - rs[r] == 2 * len {
                let len3 = rs[r + 3] - rs[r];
                if len3 == 3 * len {
                    let (c0, rest) = c[s0..s0 + 4 * len].split_at(len);
                    let (c1, rest) = rest.split_at(len);
                    let (c2, c3) = rest.split_at(len);
                    let (v0, rest) = v[s0..s0 + 4 * len].split_at(len);
                    let (v1, rest) = rest.split_at(len);
                    let (v2, v3) = rest.split_at(len);
                    let mut acc = [_mm256_setzero_pd(); 4];
                    for l in 0..len {
                        let j = [c0[l], c1[l], c2[l], c3[l]];
                        let w = [v0[l], v1[l], v2[l], v3[l]];
                        for q in 0..4 {
                            let jq = j[q] as usize;
                            if jq >= m {
                                return false;
                            }
                            // SAFETY: jq < m: a whole [f64; 4] of the cage.
                            acc[q] = _mm256_add_pd(
                                acc[q],
                                _mm256_mul_pd(_mm256_set1_pd(w[q]), unsafe {
                                    _mm256_loadu_pd(cp.add(4 * jq))
                                }),
                            );
                        }
                    }
                    for q in 0..4 {
                        put(&mut out[r + q], acc[q]);
                    }
                    r += 4;
                    continue;
                }
            }
            let mut acc = _mm256_setzero_pd();
            for (&j, &w) in c[s0..s0 + len].iter().zip(&v[s0..s0 + len]) {
                let j = j as usize;
                if j >= m {
                    return false;
                }
                // SAFETY: j < m: a whole [f64; 4] of the cage.
                acc = _mm256_add_pd(
                    acc,
                    _mm256_mul_pd(_mm256_set1_pd(w), unsafe { _mm256_loadu_pd(cp.add(4 * j)) }),
                );
            }
            put(&mut out[r], acc);
            r += 1;
        }
        true
    }

    /// `R` rows at once; row `r` of the block is `w[r*m..(r+1)*m]`. Every
    /// row's arithmetic (lane partial sums, fixed-order lane reduction,
    /// then the tail) is the same whatever `RR` is, so results do not depend
    /// on how rows are grouped.
    /// `LANES`: the independent partial sums of one dot product (one
    /// vector register of `f64`), vectorized without reassociating a sum.
    #[inline(always)]
    fn dense_block_f64<const RR: usize, const LANES: usize>(
        w: &[f64],
        m: usize,
        c: [&[f64]; 3],
        out: &mut [[f64; 3]],
    ) {
        let full = m / LANES * LANES;
        let mut acc = [[[0.0f64; LANES]; 3]; RR];
        for k in (0..full).step_by(LANES) {
            let xk: [f64; LANES] = c[0][k..k + LANES].try_into().unwrap();
            let yk: [f64; LANES] = c[1][k..k + LANES].try_into().unwrap();
            let zk: [f64; LANES] = c[2][k..k + LANES].try_into().unwrap();
            for r in 0..RR {
                let wk: [f64; LANES] = w[r * m + k..r * m + k + LANES].try_into().unwrap();
                for l in 0..LANES {
                    acc[r][0][l] = wk[l].mul_add(xk[l], acc[r][0][l]);
                    acc[r][1][l] = wk[l].mul_add(yk[l], acc[r][1][l]);
                    acc[r][2][l] = wk[l].mul_add(zk[l], acc[r][2][l]);
                }
            }
        }
        for r in 0..RR {
            let row = &w[r * m..(r + 1) * m];
            let mut o = [0.0; 3];
            for d in 0..3 {
                let mut s = reduce(acc[r][d]);
                for k in full..m {
                    s = row[k].mul_add(c[d][k], s);
                }
                o[d] = s;
            }
            out[r] = o;
        }
    }

    /// Pairwise sum of the lanes, in a fixed tree.
    #[inline(always)]
    fn reduce<T: Copy + std::ops::Add<Output = T>, const LANES: usize>(a: [T; LANES]) -> T {
        let mut v = a;
        let mut w = LANES;
        while w > 1 {
            w /= 2;
            for l in 0..w {
                v[l] = v[2 * l] + v[2 * l + 1];
            }
        }
        v[0]
    }

    #[inline(always)]
    pub(super) fn dense_rows_f64<const LANES: usize>(
        d: &DenseWeights,
        first: usize,
        c: [&[f64]; 3],
        out: &mut [[f64; 3]],
    ) {
        let m = d.cols;
        let n = out.len();
        let blocks = n / R * R;
        for r in (0..blocks).step_by(R) {
            let w = &d.values[(first + r) * m..(first + r + R) * m];
            dense_block_f64::<R, LANES>(w, m, c, &mut out[r..r + R]);
        }
        for r in blocks..n {
            let w = &d.values[(first + r) * m..(first + r + 1) * m];
            dense_block_f64::<1, LANES>(w, m, c, &mut out[r..r + 1]);
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn dense_rows_f64_avx2(
        d: &DenseWeights,
        first: usize,
        c: [&[f64]; 3],
        out: &mut [[f64; 3]],
    ) {
        dense_rows_f64::<4>(d, first, c, out)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,fma")]
    pub(super) unsafe fn dense_rows_f64_avx512(
        d: &DenseWeights,
        first: usize,
        c: [&[f64]; 3],
        out: &mut [[f64; 3]],
    ) {
        dense_rows_f64::<8>(d, first, c, out)
    }
}

/// Rows per playback block: one AVX-512 register of `f32` lanes (two AVX2
/// registers), one row per lane.
const LANES32: usize = 16;

/// Storage of the playback weights.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlaybackPrecision {
    /// `f32` weights: each weight within `2⁻²⁴` of its value relative.
    F32,
    /// 16-bit fixed point per row: row `i` stores `q_ij = round(w_ij / s_i)`
    /// with `s_i = max_j |w_ij| / 32767` (an `f32`), half the bytes of
    /// `F32` (crane's 10 002 × 141 weights: 2.8 MB, 1.4 MB per core on two
    /// threads, within this machine's 2 MiB L2 per core, instead of 5.6 MB
    /// streamed from L3). Dense weights only (sparse weights are small
    /// enough to stay in cache and are always stored as `F32`). Each weight
    /// moves by at most `s_i / 2`, so
    /// a point moves by at most `(s_i / 2) Σ_j ‖c_j − o‖` plus `f32`
    /// rounding (`o` the cage centroid). Measured on crane frame 0 in its
    /// 141-vertex MVC cage: at most 6.3e-5, RMS 1.3e-5 of the mesh diagonal
    /// (IEEE half floats with a power-of-two row scale, the same bytes, gave
    /// 1.6e-4 / 2.8e-5: their 11-bit significand is coarser than 16-bit
    /// fixed point on a row's large weights, which dominate the error).
    Fixed16,
}

/// The instruction set a playback call runs on.
///
/// Every kernel performs, in each row's lane, the same `f32` fused
/// multiply-adds in the same order (see [`PlaybackWeights`]), so all of them
/// give the same bits on every input (tested against [`Portable`]); they
/// differ only in speed. [`PlaybackWeights::deform`] uses
/// [`PlaybackKernel::detect`]; [`PlaybackWeights::deform_with`] picks one,
/// e.g. to time the AVX2 kernels on a machine that also has AVX-512.
///
/// [`Portable`]: PlaybackKernel::Portable
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlaybackKernel {
    /// Plain Rust, any CPU (the fused multiply-adds through `f32::mul_add`,
    /// a library call where the target has no FMA instruction: slow).
    Portable,
    /// x86-64 AVX2 and FMA (Intel since Haswell, AMD since Zen): each
    /// 16-row block as two 8-lane halves.
    Avx2,
    /// x86-64 AVX-512F: one 16-lane register per block.
    Avx512,
}

impl PlaybackKernel {
    /// Every kernel, portable first.
    pub const ALL: [PlaybackKernel; 3] = [
        PlaybackKernel::Portable,
        PlaybackKernel::Avx2,
        PlaybackKernel::Avx512,
    ];

    /// The widest kernel this CPU runs.
    pub fn detect() -> Self {
        if PlaybackKernel::Avx512.is_available() {
            PlaybackKernel::Avx512
        } else if PlaybackKernel::Avx2.is_available() {
            PlaybackKernel::Avx2
        } else {
            PlaybackKernel::Portable
        }
    }

    /// Whether this CPU runs the kernel.
    pub fn is_available(self) -> bool {
        match self {
            PlaybackKernel::Portable => true,
            #[cfg(target_arch = "x86_64")]
            PlaybackKernel::Avx2 => {
                std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
            }
            #[cfg(target_arch = "x86_64")]
            PlaybackKernel::Avx512 => std::arch::is_x86_feature_detected!("avx512f"),
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }
}

/// Weights converted for playback, multiplied with a cage given as three
/// coordinate arrays into three output arrays (`f32` structure of arrays).
///
/// Layout: blocks of 16 consecutive rows, one row per vector lane. A dense
/// block stores for each cage vertex `j` the 16 rows' weights of `j`
/// (column-major inside the block). A sparse block lists the columns any of
/// its 16 rows uses, ascending, and stores for each of them the 16 rows'
/// weights, zero for a row that does not use it (for crane's top-8 MVC
/// rows 27 columns per block on average instead of 141, 1.1 MB in all).
/// Both kernels read each listed cage vertex as three broadcasts and
/// accumulate 16 points per register: no gathers (session 5's slot-major
/// sparse layout gathered each row's `k` cage vertices: 2.5–4× slower) and
/// no horizontal sums.
///
/// The cage is centred on its centroid `o` and each row's exact sum
/// `σ_i = Σ_j w_ij` is kept: `v_i = o σ_i + Σ_j w_ij (c_j − o)`, equal to
/// `W c` in exact arithmetic, with the rounding of the weights scaled by the
/// cage's extent instead of its distance from the origin.
///
/// Calls split the blocks into one contiguous range per rayon thread (sparse
/// blocks by stored columns), the same range to the same thread every call
/// (`rayon::broadcast`), so with two threads each core reads the same half of
/// the weights (with `Fixed16`: 1.4 MB per core for crane's 10 002 × 141,
/// within this machine's 2 MiB L2 per core). Each lane computes
/// `acc ← fma(w_ij, c_j − o, acc)` over its block's columns in ascending
/// order from `acc = 0`, then `v_i = fma(acc, s_i, σ_i o)`, on every
/// instruction set ([`PlaybackKernel`]), so results do not depend on the
/// thread count or on the CPU. A sparse row's zero entries add `±0` and
/// change nothing (but possibly the sign of an exactly zero sum): the result
/// is the row's stored weights summed in ascending column order (duplicate
/// columns of a row merged in `f64` first). Precision: see
/// [`PlaybackPrecision`].
#[derive(Debug, Clone)]
pub struct PlaybackWeights {
    rows: usize,
    cols: usize,
    /// Per row (padded to whole blocks): scale of the stored weights, and
    /// the row sum `σ_i`.
    scale: Vec<f32>,
    sums: Vec<f32>,
    layout: Layout,
}

#[derive(Debug, Clone)]
enum Layout {
    Dense32(Vec<f32>),
    /// Fixed point, scaled per row.
    Dense16(Vec<i16>),
    /// Block `b` uses the columns `cols[start[b]..start[b + 1]]`
    /// (ascending); `values[16 e..16 e + 16]` are the block's 16 rows'
    /// weights of column `cols[e]`.
    Sparse {
        start: Vec<usize>,
        cols: Vec<u32>,
        values: Vec<f32>,
    },
}

/// Playback cage: coordinates relative to the centroid, as `x`, `y`, `z`
/// arrays, and the centroid.
#[derive(Debug, Clone, Default)]
pub struct PlaybackCage {
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
    origin: [f32; 3],
}

/// A weight type the playback kernels read.
trait Stored: Copy + Send + Sync {
    fn value(self) -> f32;
}

impl Stored for f32 {
    #[inline(always)]
    fn value(self) -> f32 {
        self
    }
}

impl Stored for i16 {
    #[inline(always)]
    fn value(self) -> f32 {
        self as f32
    }
}

impl PlaybackWeights {
    /// Converts `weights` with `f32` storage ([`PlaybackPrecision::F32`]).
    pub fn new(weights: &Weights) -> Result<Self> {
        Self::with_precision(weights, PlaybackPrecision::F32)
    }

    /// Converts `weights` with the given storage; sparse weights are always
    /// stored as `f32`. Errors on sparse weights whose arrays are
    /// inconsistent or whose columns exceed the cage, and on non-finite
    /// weights.
    pub fn with_precision(weights: &Weights, precision: PlaybackPrecision) -> Result<Self> {
        let (rows, cols) = (weights.rows(), weights.cols());
        let blocks = rows.div_ceil(LANES32);
        let mut scale = vec![1.0f32; blocks * LANES32];
        let mut sums = vec![0.0f32; blocks * LANES32];
        let layout = match weights {
            Weights::Dense(d) => {
                if let Some(i) = d.values.iter().position(|v| !v.is_finite()) {
                    return Err(Error::Invalid(format!(
                        "weight of point {} and cage vertex {} is not finite",
                        i / cols.max(1),
                        i % cols.max(1)
                    )));
                }
                let len = blocks * cols * LANES32;
                let at =
                    |i: usize, j: usize| (i / LANES32) * cols * LANES32 + j * LANES32 + i % LANES32;
                match precision {
                    PlaybackPrecision::F32 => {
                        let mut v = vec![0.0f32; len];
                        for i in 0..rows {
                            for (j, &w) in d.row(i).iter().enumerate() {
                                v[at(i, j)] = w as f32;
                            }
                        }
                        Layout::Dense32(v)
                    }
                    PlaybackPrecision::Fixed16 => {
                        let mut v = vec![0i16; len];
                        for i in 0..rows {
                            let m = d.row(i).iter().fold(0.0f64, |a, &w| a.max(w.abs()));
                            // The scale as the kernel will use it (f32),
                            // so |w / s| ≤ 32767 up to that rounding.
                            let s = if m == 0.0 {
                                1.0
                            } else {
                                (m / 32767.0) as f32 as f64
                            };
                            scale[i] = s as f32;
                            for (j, &w) in d.row(i).iter().enumerate() {
                                v[at(i, j)] = (w / s).round().clamp(-32767.0, 32767.0) as i16;
                            }
                        }
                        Layout::Dense16(v)
                    }
                }
            }
            Weights::Sparse(s) => {
                s.check()?;
                if let Some(i) = s.values.iter().position(|v| !v.is_finite()) {
                    return Err(Error::Invalid(format!("sparse weight {i} is not finite")));
                }
                let mut start = Vec::with_capacity(blocks + 1);
                start.push(0);
                let (mut block_cols, mut values) = (Vec::new(), Vec::new());
                // (column, lane, weight) of one block, sorted by column and
                // lane (stable: a row's duplicate columns are summed in the
                // order they are stored).
                let mut terms: Vec<(u32, usize, f64)> = Vec::new();
                for b in 0..blocks {
                    terms.clear();
                    for i in b * LANES32..((b + 1) * LANES32).min(rows) {
                        let (c, v) = s.row(i);
                        terms.extend(c.iter().zip(v).map(|(&j, &w)| (j, i % LANES32, w)));
                    }
                    terms.sort_by_key(|t| (t.0, t.1));
                    for group in terms.chunk_by(|a, b| a.0 == b.0) {
                        let mut lanes = [0.0f64; LANES32];
                        for &(_, l, w) in group {
                            lanes[l] += w;
                        }
                        block_cols.push(group[0].0);
                        values.extend(lanes.iter().map(|&w| w as f32));
                    }
                    start.push(block_cols.len());
                }
                Layout::Sparse {
                    start,
                    cols: block_cols,
                    values,
                }
            }
        };
        for (i, s) in sums.iter_mut().enumerate().take(rows) {
            *s = match weights {
                Weights::Dense(d) => d.row(i).iter().sum::<f64>() as f32,
                Weights::Sparse(w) => w.row(i).1.iter().sum::<f64>() as f32,
            };
        }
        Ok(PlaybackWeights {
            rows,
            cols,
            scale,
            sums,
            layout,
        })
    }

    /// Number of points.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Number of cage vertices.
    pub fn cols(&self) -> usize {
        self.cols
    }

    /// How the weights are stored.
    pub fn precision(&self) -> PlaybackPrecision {
        match self.layout {
            Layout::Dense16(_) => PlaybackPrecision::Fixed16,
            _ => PlaybackPrecision::F32,
        }
    }

    /// Converts a cage frame for [`PlaybackWeights::deform`] (centroid and
    /// coordinates relative to it), reusing `into`'s allocation.
    pub fn load_cage(&self, cage: &[[f64; 3]], into: &mut PlaybackCage) -> Result<()> {
        if cage.len() != self.cols {
            return Err(Error::Invalid(format!(
                "the cage has {} vertices but the weights have {} columns",
                cage.len(),
                self.cols
            )));
        }
        if let Some(j) = cage.iter().position(|p| p.iter().any(|c| !c.is_finite())) {
            return Err(Error::Invalid(format!(
                "cage vertex {j} has a non-finite coordinate"
            )));
        }
        let mut o = [0.0f64; 3];
        for p in cage {
            for k in 0..3 {
                o[k] += p[k];
            }
        }
        let n = cage.len().max(1) as f64;
        into.origin = o.map(|v| (v / n) as f32);
        for (k, arr) in [&mut into.x, &mut into.y, &mut into.z]
            .into_iter()
            .enumerate()
        {
            let ok = into.origin[k] as f64;
            arr.clear();
            arr.extend(cage.iter().map(|p| (p[k] - ok) as f32));
        }
        Ok(())
    }

    /// `v = W c` in `f32` into the caller's `x`, `y`, `z` arrays (each of
    /// [`rows`](Self::rows) values), with the widest kernel the CPU has
    /// ([`PlaybackKernel::detect`]).
    pub fn deform(
        &self,
        cage: &PlaybackCage,
        x: &mut [f32],
        y: &mut [f32],
        z: &mut [f32],
    ) -> Result<()> {
        self.deform_with(PlaybackKernel::detect(), cage, x, y, z)
    }

    /// [`deform`](Self::deform) on the given kernel (the same bits on every
    /// kernel); an error if this CPU does not run it.
    pub fn deform_with(
        &self,
        kernel: PlaybackKernel,
        cage: &PlaybackCage,
        x: &mut [f32],
        y: &mut [f32],
        z: &mut [f32],
    ) -> Result<()> {
        if !kernel.is_available() {
            return Err(Error::Invalid(format!(
                "the {kernel:?} playback kernel needs instructions this CPU does not have"
            )));
        }
        if x.len() != self.rows || y.len() != self.rows || z.len() != self.rows {
            return Err(Error::Invalid(format!(
                "output arrays must hold {} values each",
                self.rows
            )));
        }
        if [&cage.x, &cage.y, &cage.z]
            .iter()
            .any(|a| a.len() != self.cols)
        {
            return Err(Error::Invalid(
                "playback cage was not loaded for these weights (use load_cage)".into(),
            ));
        }
        let blocks = self.rows.div_ceil(LANES32);
        let out = OutPtr([x.as_mut_ptr(), y.as_mut_ptr(), z.as_mut_ptr()]);
        let run = |b0: usize, b1: usize| {
            // SAFETY: each call gets a disjoint block range, and the kernels
            // write only rows `< self.rows` of those blocks; the kernel is
            // available (checked above).
            unsafe { self.blocks(kernel, cage, b0, b1, &out) }
        };
        if blocks <= 4 || rayon::current_num_threads() == 1 {
            run(0, blocks);
        } else {
            rayon::broadcast(|ctx| {
                let (b0, b1) = self.split(blocks, ctx.index(), ctx.num_threads());
                run(b0, b1);
            });
        }
        Ok(())
    }

    /// [`deform`](Self::deform) for many loaded cage frames at once:
    /// `result[f][i]` is point `i` of frame `f` as `[x, y, z]`, the same bits
    /// as [`deform`](Self::deform) of `cages[f]` (so the same for any thread
    /// count and kernel). With dense weights each 16-row block's weights are
    /// read once for all frames, eight frames at a time (one
    /// weight load feeds 24 fused multiply-adds), so the cost
    /// is arithmetic, not the bandwidth of one weight stream per frame;
    /// sparse weights deform frame by frame.
    pub fn deform_frames(&self, cages: &[PlaybackCage]) -> Result<Vec<Vec<[f32; 3]>>> {
        self.deform_frames_with(PlaybackKernel::detect(), cages)
    }

    /// [`deform_frames`](Self::deform_frames) on the given kernel (the same
    /// bits on every kernel); an error if this CPU does not run it.
    pub fn deform_frames_with(
        &self,
        kernel: PlaybackKernel,
        cages: &[PlaybackCage],
    ) -> Result<Vec<Vec<[f32; 3]>>> {
        if !kernel.is_available() {
            return Err(Error::Invalid(format!(
                "the {kernel:?} playback kernel needs instructions this CPU does not have"
            )));
        }
        if let Some(f) = cages
            .iter()
            .position(|c| [&c.x, &c.y, &c.z].iter().any(|a| a.len() != self.cols))
        {
            return Err(Error::Invalid(format!(
                "playback cage {f} was not loaded for these weights (use load_cage)"
            )));
        }
        let rows = self.rows;
        let mut out: Vec<Vec<[f32; 3]>> = cages.iter().map(|_| vec![[0.0; 3]; rows]).collect();
        if rows == 0 || cages.is_empty() {
            return Ok(out);
        }
        if let Layout::Sparse { .. } = self.layout {
            out.par_iter_mut().zip(cages).try_for_each(|(o, c)| {
                let (mut x, mut y, mut z) = (vec![0f32; rows], vec![0f32; rows], vec![0f32; rows]);
                self.deform_with(kernel, c, &mut x, &mut y, &mut z)?;
                for (i, p) in o.iter_mut().enumerate() {
                    *p = [x[i], y[i], z[i]];
                }
                Ok::<(), Error>(())
            })?;
            return Ok(out);
        }
        // Cage coordinates interleaved by group: for group `g`, vertex `j`,
        // frame `t` of the group and axis `d`, entry
        // `((g·m + j)·FRAME_GROUP + t)·3 + d` (missing frames of the last
        // group zero), so a kernel broadcasts them from one pointer.
        let m = self.cols;
        let groups = cages.len().div_ceil(FRAME_GROUP);
        let mut packed = vec![0f32; groups * m * FRAME_GROUP * 3];
        packed
            .par_chunks_mut(m * FRAME_GROUP * 3)
            .enumerate()
            .for_each(|(g, dst)| {
                for (t, c) in cages[g * FRAME_GROUP..]
                    .iter()
                    .take(FRAME_GROUP)
                    .enumerate()
                {
                    for j in 0..m {
                        let e = (j * FRAME_GROUP + t) * 3;
                        dst[e] = c.x[j];
                        dst[e + 1] = c.y[j];
                        dst[e + 2] = c.z[j];
                    }
                }
            });
        let origins: Vec<[f32; 3]> = cages.iter().map(|c| c.origin).collect();
        let ptrs = FramesPtr(out.iter_mut().map(|o| o.as_mut_ptr()).collect());
        let fin = FinishFrames {
            scale: &self.scale,
            sums: &self.sums,
            origins: &origins,
            rows,
            out: &ptrs,
        };
        let blocks = rows.div_ceil(LANES32);
        let tasks = blocks.div_ceil(FRAME_TASK_BLOCKS);
        (0..tasks).into_par_iter().for_each(|t| {
            let b0 = t * FRAME_TASK_BLOCKS;
            let b1 = (b0 + FRAME_TASK_BLOCKS).min(blocks);
            // SAFETY: tasks own disjoint block ranges; the kernel is
            // available (checked above); `packed` holds `groups` groups of
            // `m` vertices and the output arrays `rows` points each.
            unsafe {
                match (kernel, &self.layout) {
                    #[cfg(target_arch = "x86_64")]
                    (PlaybackKernel::Avx512, Layout::Dense32(v)) => {
                        playback::frames_avx512(v, m, &packed, b0, b1, &fin)
                    }
                    #[cfg(target_arch = "x86_64")]
                    (PlaybackKernel::Avx512, Layout::Dense16(v)) => {
                        playback::frames_avx512(v, m, &packed, b0, b1, &fin)
                    }
                    #[cfg(target_arch = "x86_64")]
                    (PlaybackKernel::Avx2, Layout::Dense32(v)) => {
                        playback::frames_avx2(v, m, &packed, b0, b1, &fin)
                    }
                    #[cfg(target_arch = "x86_64")]
                    (PlaybackKernel::Avx2, Layout::Dense16(v)) => {
                        playback::frames_avx2(v, m, &packed, b0, b1, &fin)
                    }
                    (_, Layout::Dense32(v)) => {
                        playback::frames_portable(v, m, &packed, b0, b1, &fin)
                    }
                    (_, Layout::Dense16(v)) => {
                        playback::frames_portable(v, m, &packed, b0, b1, &fin)
                    }
                    (_, Layout::Sparse { .. }) => unreachable!("sparse weights deform per frame"),
                }
            }
        });
        Ok(out)
    }

    /// Blocks of part `i` of `p`: equal block counts for dense weights,
    /// about equal stored columns for sparse ones.
    fn split(&self, blocks: usize, i: usize, p: usize) -> (usize, usize) {
        match &self.layout {
            Layout::Sparse { start, .. } => {
                let total = start[blocks];
                let at = |t: usize| {
                    if t == p {
                        blocks
                    } else {
                        start.partition_point(|&e| e < total * t / p).min(blocks)
                    }
                };
                (at(i), at(i + 1))
            }
            _ => (blocks * i / p, blocks * (i + 1) / p),
        }
    }

    /// Blocks `b0..b1` into `out` on `kernel`.
    ///
    /// # Safety
    /// `kernel` is available; `out` points at three arrays of `self.rows`
    /// values, no other thread writes rows of blocks `b0..b1`.
    unsafe fn blocks(
        &self,
        kernel: PlaybackKernel,
        cage: &PlaybackCage,
        b0: usize,
        b1: usize,
        out: &OutPtr,
    ) {
        let c = [&cage.x[..], &cage.y[..], &cage.z[..]];
        let fin = Finish {
            scale: &self.scale,
            sums: &self.sums,
            origin: cage.origin,
            rows: self.rows,
            out,
        };
        let m = self.cols;
        // SAFETY: the caller's contract; sparse columns are below the cage
        // size (checked when the weights were converted, and the cage
        // arrays hold `cols` values, checked by `deform_with`).
        unsafe {
            match (kernel, &self.layout) {
                #[cfg(target_arch = "x86_64")]
                (PlaybackKernel::Avx512, Layout::Dense32(v)) => {
                    playback::dense_avx512(v, m, c, b0, b1, &fin)
                }
                #[cfg(target_arch = "x86_64")]
                (PlaybackKernel::Avx512, Layout::Dense16(v)) => {
                    playback::dense_avx512(v, m, c, b0, b1, &fin)
                }
                #[cfg(target_arch = "x86_64")]
                (
                    PlaybackKernel::Avx512,
                    Layout::Sparse {
                        start,
                        cols,
                        values,
                    },
                ) => playback::sparse_avx512(start, cols, values, c, b0, b1, &fin),
                #[cfg(target_arch = "x86_64")]
                (PlaybackKernel::Avx2, Layout::Dense32(v)) => {
                    playback::dense_avx2(v, m, c, b0, b1, &fin)
                }
                #[cfg(target_arch = "x86_64")]
                (PlaybackKernel::Avx2, Layout::Dense16(v)) => {
                    playback::dense_avx2(v, m, c, b0, b1, &fin)
                }
                #[cfg(target_arch = "x86_64")]
                (
                    PlaybackKernel::Avx2,
                    Layout::Sparse {
                        start,
                        cols,
                        values,
                    },
                ) => playback::sparse_avx2(start, cols, values, c, b0, b1, &fin),
                (_, Layout::Dense32(v)) => playback::dense_portable(v, m, c, b0, b1, &fin),
                (_, Layout::Dense16(v)) => playback::dense_portable(v, m, c, b0, b1, &fin),
                (
                    _,
                    Layout::Sparse {
                        start,
                        cols,
                        values,
                    },
                ) => playback::sparse_portable(start, cols, values, c, b0, b1, &fin),
            }
        }
    }
}

/// The three output arrays of a playback call, written by several threads
/// at disjoint rows.
struct OutPtr([*mut f32; 3]);
// SAFETY: the pointers are only written at rows of disjoint block ranges.
unsafe impl Sync for OutPtr {}

/// What turns a block's 16 lane sums into points: `v = s·acc + σ·o`.
struct Finish<'a> {
    scale: &'a [f32],
    sums: &'a [f32],
    origin: [f32; 3],
    rows: usize,
    out: &'a OutPtr,
}

impl Finish<'_> {
    /// Writes block `b` from lane sums `acc` (portable path).
    ///
    /// # Safety
    /// The caller owns block `b`'s rows of the output.
    #[inline(always)]
    unsafe fn store(&self, b: usize, acc: [[f32; LANES32]; 3]) {
        let r0 = b * LANES32;
        let n = (self.rows - r0).min(LANES32);
        for (d, a) in acc.iter().enumerate() {
            for l in 0..n {
                let v = a[l].mul_add(self.scale[r0 + l], self.sums[r0 + l] * self.origin[d]);
                // SAFETY: row r0 + l < rows, owned by the caller.
                unsafe { *self.out.0[d].add(r0 + l) = v };
            }
        }
    }
}

/// Frames per group of [`PlaybackWeights::deform_frames`]: 8 frames × 3
/// axes are 24 AVX-512 accumulators (of 32 registers).
const FRAME_GROUP: usize = 8;

/// 16-row blocks per task of [`PlaybackWeights::deform_frames`] (crane's
/// 10 002 rows: 20 tasks).
const FRAME_TASK_BLOCKS: usize = 32;

/// The output frames of [`PlaybackWeights::deform_frames`], written by
/// several threads at disjoint rows.
struct FramesPtr(Vec<*mut [f32; 3]>);
// SAFETY: the pointers are only written at rows of disjoint block ranges.
unsafe impl Sync for FramesPtr {}

/// What turns a block's lane sums of frame `f` into points:
/// `v = s·acc + σ·o_f`, the same operations as [`Finish`].
struct FinishFrames<'a> {
    scale: &'a [f32],
    sums: &'a [f32],
    origins: &'a [[f32; 3]],
    rows: usize,
    out: &'a FramesPtr,
}

impl FinishFrames<'_> {
    /// Writes block `b` of frame `f` from lane sums `acc` (portable
    /// finish, as [`Finish::store`]).
    ///
    /// # Safety
    /// The caller owns block `b`'s rows of the output; `f` is a frame.
    #[inline(always)]
    unsafe fn store(&self, b: usize, f: usize, acc: [[f32; LANES32]; 3]) {
        let r0 = b * LANES32;
        let n = (self.rows - r0).min(LANES32);
        let o = self.origins[f];
        for l in 0..n {
            let (s, sg) = (self.scale[r0 + l], self.sums[r0 + l]);
            let v = [0, 1, 2].map(|d| acc[d][l].mul_add(s, sg * o[d]));
            // SAFETY: row r0 + l < rows of frame f, owned by the caller.
            unsafe { *self.out.0[f].add(r0 + l) = v };
        }
    }

    /// Writes the finished points `v` (16 lanes per axis, already
    /// `s·acc + σ·o_f`) of block `b`, frame `f`, as `[x, y, z]` triples.
    ///
    /// # Safety
    /// As [`FinishFrames::store`].
    #[inline(always)]
    unsafe fn store_points(&self, b: usize, f: usize, v: &[[f32; LANES32]; 3]) {
        let r0 = b * LANES32;
        let n = (self.rows - r0).min(LANES32);
        let dst = self.out.0[f];
        for l in 0..n {
            // SAFETY: row r0 + l < rows of frame f, owned by the caller.
            unsafe { *dst.add(r0 + l) = [v[0][l], v[1][l], v[2][l]] };
        }
    }
}

mod playback;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::weights::sparsify;

    fn random_weights(rows: usize, cols: usize) -> DenseWeights {
        let mut d = DenseWeights::zeros(rows, cols);
        let mut rng = cagecap_testkit::Lcg::new(12345);
        for v in d.values.iter_mut() {
            *v = rng.unit() - 0.3;
        }
        d
    }

    #[test]
    fn dense_and_sparse_match_reference() {
        let (n, m) = (1003, 37);
        let d = random_weights(n, m);
        let cage: Vec<[f64; 3]> = (0..m)
            .map(|j| [j as f64, (j * j) as f64 * 0.1, -(j as f64)])
            .collect();
        let mut out = vec![[0.0; 3]; n];
        deform(&Weights::Dense(d.clone()), &cage, &mut out).unwrap();
        for i in 0..n {
            let mut r = [0.0; 3];
            for j in 0..m {
                for k in 0..3 {
                    r[k] += d.row(i)[j] * cage[j][k];
                }
            }
            for k in 0..3 {
                assert!((r[k] - out[i][k]).abs() < 1e-9, "{i} {k}");
            }
        }
        let (s, _) = sparsify(&d, &cage, 8).unwrap();
        let mut o2 = vec![[0.0; 3]; n];
        deform(&Weights::Sparse(s.clone()), &cage, &mut o2).unwrap();
        let dd = s.to_dense();
        let mut o3 = vec![[0.0; 3]; n];
        deform(&Weights::Dense(dd), &cage, &mut o3).unwrap();
        for i in 0..n {
            for k in 0..3 {
                assert!((o2[i][k] - o3[i][k]).abs() < 1e-9);
            }
        }
        // Playback paths: f32 storage to f32 rounding, 16-bit fixed point
        // within its stated bound (each weight within s_i / 2 of its value,
        // s_i = max_j |w_ij| / 32767), on a cage far from the origin (the
        // kernels work relative to the cage centroid).
        let far: Vec<[f64; 3]> = cage
            .iter()
            .map(|p| [p[0] + 1e4, p[1] - 3e3, p[2] + 50.0])
            .collect();
        let o = far
            .iter()
            .fold([0.0; 3], |a, p| [a[0] + p[0], a[1] + p[1], a[2] + p[2]])
            .map(|v| v / m as f64);
        let spread: f64 = far
            .iter()
            .map(|p| (0..3).map(|k| (p[k] - o[k]).powi(2)).sum::<f64>().sqrt())
            .sum();
        for (w, precision) in [
            (Weights::Dense(d.clone()), PlaybackPrecision::F32),
            (Weights::Dense(d.clone()), PlaybackPrecision::Fixed16),
            (Weights::Sparse(s), PlaybackPrecision::F32),
        ] {
            let pb = PlaybackWeights::with_precision(&w, precision).unwrap();
            assert_eq!(pb.precision(), precision);
            let mut pc = PlaybackCage::default();
            pb.load_cage(&far, &mut pc).unwrap();
            let (mut x, mut y, mut z) = (vec![0f32; n], vec![0f32; n], vec![0f32; n]);
            pb.deform(&pc, &mut x, &mut y, &mut z).unwrap();
            let mut reference = vec![[0.0; 3]; n];
            deform(&w, &far, &mut reference).unwrap();
            let dense = w.to_dense();
            for i in 0..n {
                let row = dense.row(i);
                let sum_abs: f64 = row.iter().map(|v| v.abs()).sum();
                // f32 rounding of weights, centred cage and sums, and of
                // the output itself.
                let f32_bound = 4e-7 * (sum_abs * spread + 2.0 * 1.1e4);
                let bound = match precision {
                    PlaybackPrecision::F32 => f32_bound,
                    PlaybackPrecision::Fixed16 => {
                        let s = row.iter().fold(0.0f64, |a, v| a.max(v.abs())) / 32767.0;
                        0.5 * s * (1.0 + 1e-6) * spread + f32_bound
                    }
                };
                let got = [x[i], y[i], z[i]];
                for k in 0..3 {
                    let e = (got[k] as f64 - reference[i][k]).abs();
                    assert!(
                        e <= bound,
                        "{precision:?} point {i} axis {k}: {e} > {bound}"
                    );
                }
            }
        }
    }

    /// Every playback kernel (portable, AVX2, AVX-512) performs the same
    /// operations: the same bits, and the same for any number of threads.
    #[test]
    fn playback_is_the_same_on_every_path_and_thread_count() {
        let (n, m) = (1001, 29);
        let d = random_weights(n, m);
        let cage: Vec<[f64; 3]> = (0..m)
            .map(|j| [(j as f64).sin() * 3.0, (j * j) as f64 * 0.01, -(j as f64)])
            .collect();
        let (s, _) = sparsify(&d, &cage, 6).unwrap();
        // Rows of different lengths, columns out of order and repeated.
        let mut messy = SparseWeights {
            rows: n,
            cols: m,
            row_start: vec![0],
            col_index: vec![],
            values: vec![],
        };
        for i in 0..n {
            for t in 0..(i % 5 + 1) {
                messy.col_index.push(((i * 7 + t * 11) % m) as u32);
                messy.values.push(d.values[i * m + t]);
            }
            if i % 3 == 0 {
                messy.col_index.push((i % m) as u32);
                messy.values.push(0.25);
            }
            messy.row_start.push(messy.values.len());
        }
        for (w, precision) in [
            (Weights::Dense(d.clone()), PlaybackPrecision::F32),
            (Weights::Dense(d.clone()), PlaybackPrecision::Fixed16),
            (Weights::Sparse(s), PlaybackPrecision::F32),
            (Weights::Sparse(messy), PlaybackPrecision::F32),
        ] {
            let pb = PlaybackWeights::with_precision(&w, precision).unwrap();
            let mut pc = PlaybackCage::default();
            pb.load_cage(&cage, &mut pc).unwrap();
            let run = |threads: usize| {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap();
                let (mut x, mut y, mut z) = (vec![0f32; n], vec![0f32; n], vec![0f32; n]);
                pool.install(|| pb.deform(&pc, &mut x, &mut y, &mut z).unwrap());
                (x, y, z)
            };
            let one = run(1);
            assert_eq!(one, run(2), "{precision:?}");
            assert_eq!(one, run(3), "{precision:?}");
            // Every kernel this CPU runs gives the portable kernel's bits.
            let portable = {
                let (mut x, mut y, mut z) = (vec![0f32; n], vec![0f32; n], vec![0f32; n]);
                pb.deform_with(PlaybackKernel::Portable, &pc, &mut x, &mut y, &mut z)
                    .unwrap();
                (x, y, z)
            };
            assert_eq!(one, portable, "{precision:?} portable");
            let mut reference = vec![[0.0; 3]; n];
            deform(&w, &cage, &mut reference).unwrap();
            for i in 0..n {
                let got = [one.0[i], one.1[i], one.2[i]];
                for k in 0..3 {
                    let e = (got[k] as f64 - reference[i][k]).abs();
                    let bound = match precision {
                        PlaybackPrecision::F32 => 1e-4,
                        PlaybackPrecision::Fixed16 => 2e-2,
                    };
                    assert!(e <= bound, "{precision:?} point {i} axis {k}: {e}");
                }
            }
            for kernel in PlaybackKernel::ALL {
                let (mut x, mut y, mut z) = (vec![0f32; n], vec![0f32; n], vec![0f32; n]);
                let r = pb.deform_with(kernel, &pc, &mut x, &mut y, &mut z);
                assert_eq!(r.is_ok(), kernel.is_available(), "{kernel:?}");
                if r.is_ok() {
                    assert_eq!(portable, (x, y, z), "{precision:?} {kernel:?}");
                }
            }
        }
        // Bad inputs are errors.
        let pb = PlaybackWeights::new(&Weights::Dense(d.clone())).unwrap();
        let mut pc = PlaybackCage::default();
        assert!(pb.load_cage(&cage[..m - 1], &mut pc).is_err());
        let mut bad = cage.clone();
        bad[3][1] = f64::NAN;
        assert!(pb.load_cage(&bad, &mut pc).is_err());
        let (mut x, mut y, mut z) = (vec![0f32; n], vec![0f32; n], vec![0f32; n]);
        assert!(
            pb.deform(&pc, &mut x, &mut y, &mut z).is_err(),
            "cage not loaded"
        );
        pb.load_cage(&cage, &mut pc).unwrap();
        assert!(pb.deform(&pc, &mut x[..n - 1], &mut y, &mut z).is_err());
        let mut nan = d.clone();
        nan.values[5] = f64::INFINITY;
        assert!(PlaybackWeights::new(&Weights::Dense(nan)).is_err());
        let (mut s, _) = sparsify(&d, &cage, 4).unwrap();
        s.col_index[7] = m as u32;
        assert!(PlaybackWeights::new(&Weights::Sparse(s)).is_err());
    }

    /// Many frames at once give, frame by frame, the bits of the
    /// one-frame playback call, on every kernel and thread count, for
    /// frame counts that fill no, one or several groups exactly.
    #[test]
    fn playback_frames_equal_one_frame_calls() {
        let (n, m) = (1001, 29);
        let d = random_weights(n, m);
        let base: Vec<[f64; 3]> = (0..m)
            .map(|j| [(j as f64).sin() * 3.0, (j * j) as f64 * 0.01, -(j as f64)])
            .collect();
        let (s, _) = sparsify(&d, &base, 6).unwrap();
        for (w, precision) in [
            (Weights::Dense(d.clone()), PlaybackPrecision::F32),
            (Weights::Dense(d.clone()), PlaybackPrecision::Fixed16),
            (Weights::Sparse(s), PlaybackPrecision::F32),
        ] {
            let pb = PlaybackWeights::with_precision(&w, precision).unwrap();
            for frames in [1usize, 3, 8, 19] {
                let cages: Vec<PlaybackCage> = (0..frames)
                    .map(|f| {
                        let c: Vec<[f64; 3]> = base
                            .iter()
                            .map(|p| {
                                [
                                    p[0] + f as f64 * 0.7,
                                    p[1] * (1.0 + 0.1 * f as f64),
                                    p[2] - 2.0,
                                ]
                            })
                            .collect();
                        let mut pc = PlaybackCage::default();
                        pb.load_cage(&c, &mut pc).unwrap();
                        pc
                    })
                    .collect();
                let expected: Vec<Vec<[f32; 3]>> = cages
                    .iter()
                    .map(|pc| {
                        let (mut x, mut y, mut z) = (vec![0f32; n], vec![0f32; n], vec![0f32; n]);
                        pb.deform_with(PlaybackKernel::Portable, pc, &mut x, &mut y, &mut z)
                            .unwrap();
                        (0..n).map(|i| [x[i], y[i], z[i]]).collect()
                    })
                    .collect();
                for kernel in PlaybackKernel::ALL {
                    for threads in [1, 2, 3] {
                        let pool = rayon::ThreadPoolBuilder::new()
                            .num_threads(threads)
                            .build()
                            .unwrap();
                        let got = pool.install(|| pb.deform_frames_with(kernel, &cages));
                        assert_eq!(got.is_ok(), kernel.is_available(), "{kernel:?}");
                        if let Ok(got) = got {
                            assert!(
                                got == expected,
                                "{precision:?} {kernel:?} {frames} frames {threads} threads"
                            );
                        }
                    }
                }
            }
        }
        // A cage not loaded for these weights is an error naming it.
        let pb = PlaybackWeights::new(&Weights::Dense(d)).unwrap();
        let mut pc = PlaybackCage::default();
        pb.load_cage(&base, &mut pc).unwrap();
        let e = pb
            .deform_frames(&[pc.clone(), PlaybackCage::default()])
            .unwrap_err();
        assert!(e.to_string().contains("cage 1"), "{e}");
        assert!(pb.deform_frames(&[]).unwrap().is_empty());
    }

    #[test]
    fn trajectory_equals_frames_and_sizes_are_checked() {
        let (n, m) = (300, 12);
        let w = Weights::Dense(random_weights(n, m));
        let frames: Vec<[f64; 3]> = (0..m * 5)
            .map(|j| [j as f64, 1.0, (j % 7) as f64])
            .collect();
        let mut out = vec![[0.0; 3]; n * 5];
        deform_trajectory(&w, &frames, &mut out).unwrap();
        for f in 0..5 {
            let mut one = vec![[0.0; 3]; n];
            deform(&w, &frames[f * m..(f + 1) * m], &mut one).unwrap();
            assert_eq!(&out[f * n..(f + 1) * n], &one[..]);
        }
        assert!(deform(&w, &frames[..m - 1], &mut vec![[0.0; 3]; n]).is_err());
        assert!(deform(&w, &frames[..m], &mut vec![[0.0; 3]; n + 1]).is_err());
        assert!(deform_trajectory(&w, &frames[..m * 2 + 1], &mut out).is_err());
        // A sparse column beyond the cage is an error, not a panic.
        let (mut s, _) = sparsify(&w.to_dense(), &frames[..m], 4).unwrap();
        s.col_index[17] = m as u32 + 3;
        let bad = Weights::Sparse(s);
        assert!(deform(&bad, &frames[..m], &mut vec![[0.0; 3]; n]).is_err());
        assert!(deform_trajectory(&bad, &frames, &mut out).is_err());
    }
}
