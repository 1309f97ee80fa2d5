//! Forward deformation `v = W c`: one frame, whole trajectories, and an
//! `f32` structure-of-arrays path for playback.
//!
//! Every point is a fixed-order dot product of its weight row with the cage
//! coordinates, so results do not depend on the number of threads. The
//! dense kernels are compiled for AVX-512F, for AVX2+FMA and for the
//! baseline target, the widest one the CPU has being picked at run time
//! (their lane counts differ, so their roundings may); the sparse `f64`
//! kernel reads each cage vertex as one padded `[x, y, z, 0]` vector and
//! adds the terms in row order, the same on every target.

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
        Weights::Sparse(s) => sparse_f64(s, &padded(cage), out),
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
            .for_each(|(f, (o, (cx, cy, cz)))| {
                for b0 in (g0..g1).step_by(BLOCK) {
                    let b1 = (b0 + BLOCK).min(g1);
                    let ob = &mut o[b0..b1];
                    match weights {
                        Weights::Dense(d) => dense_rows_f64(d, b0, cx, cy, cz, ob),
                        Weights::Sparse(s) => sparse_rows_f64(s, b0, &cage_aos[f], ob),
                    }
                }
            });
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

fn sparse_f64(s: &SparseWeights, cage: &[[f64; 4]], out: &mut [[f64; 3]]) {
    out.par_chunks_mut(BLOCK)
        .enumerate()
        .for_each(|(b, ob)| sparse_rows_f64(s, b * BLOCK, cage, ob));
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

fn sparse_rows_f64(s: &SparseWeights, first: usize, cage: &[[f64; 4]], out: &mut [[f64; 3]]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports the features the function is compiled for.
        unsafe { kernels::sparse_rows_f64_avx2(s, first, cage, out) };
        return;
    }
    kernels::sparse_rows_f64(s, first, cage, out)
}

mod kernels {
    use super::DenseWeights;

    use crate::weights::SparseWeights;

    /// Rows sharing each load of the cage coordinates (register blocking:
    /// per step, 3 cage loads and `R` weight loads feed `3R` FMAs).
    const R: usize = 4;

    /// Sparse rows against the padded cage: per row one 4-wide product and
    /// sum per stored weight, in row order (multiply, then add).
    #[inline(always)]
    pub(super) fn sparse_rows_f64(
        s: &SparseWeights,
        first: usize,
        cage: &[[f64; 4]],
        out: &mut [[f64; 3]],
    ) {
        for (r, o) in out.iter_mut().enumerate() {
            let (c, v) = s.row(first + r);
            let mut acc = [0.0f64; 4];
            for (&j, &w) in c.iter().zip(v) {
                let p = &cage[j as usize];
                for l in 0..4 {
                    acc[l] += w * p[l];
                }
            }
            *o = [acc[0], acc[1], acc[2]];
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn sparse_rows_f64_avx2(
        s: &SparseWeights,
        first: usize,
        cage: &[[f64; 4]],
        out: &mut [[f64; 3]],
    ) {
        sparse_rows_f64(s, first, cage, out)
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

    /// Playback rows are padded to a multiple of this many `f32` (one
    /// AVX-512 register; two AVX2 ones).
    pub(super) const PAD32: usize = 16;

    #[inline(always)]
    fn dense_block_f32<const RR: usize, const LANES: usize>(
        w: &[f32],
        stride: usize,
        c: [&[f32]; 3],
        out: [&mut [f32]; 3],
    ) {
        let mut acc = [[[0.0f32; LANES]; 3]; RR];
        for k in (0..stride).step_by(LANES) {
            let xk: [f32; LANES] = c[0][k..k + LANES].try_into().unwrap();
            let yk: [f32; LANES] = c[1][k..k + LANES].try_into().unwrap();
            let zk: [f32; LANES] = c[2][k..k + LANES].try_into().unwrap();
            for r in 0..RR {
                let wk: [f32; LANES] = w[r * stride + k..r * stride + k + LANES]
                    .try_into()
                    .unwrap();
                for l in 0..LANES {
                    acc[r][0][l] = wk[l].mul_add(xk[l], acc[r][0][l]);
                    acc[r][1][l] = wk[l].mul_add(yk[l], acc[r][1][l]);
                    acc[r][2][l] = wk[l].mul_add(zk[l], acc[r][2][l]);
                }
            }
        }
        let [ox, oy, oz] = out;
        for r in 0..RR {
            ox[r] = reduce(acc[r][0]);
            oy[r] = reduce(acc[r][1]);
            oz[r] = reduce(acc[r][2]);
        }
    }

    #[inline(always)]
    pub(super) fn dense_rows_f32<const LANES: usize>(
        w: &[f32],
        stride: usize,
        first: usize,
        c: [&[f32]; 3],
        out: [&mut [f32]; 3],
    ) {
        let [ox, oy, oz] = out;
        let n = ox.len();
        let blocks = n / R * R;
        for r in (0..blocks).step_by(R) {
            let wr = &w[(first + r) * stride..(first + r + R) * stride];
            dense_block_f32::<R, LANES>(
                wr,
                stride,
                c,
                [&mut ox[r..r + R], &mut oy[r..r + R], &mut oz[r..r + R]],
            );
        }
        for r in blocks..n {
            let wr = &w[(first + r) * stride..(first + r + 1) * stride];
            dense_block_f32::<1, LANES>(
                wr,
                stride,
                c,
                [&mut ox[r..r + 1], &mut oy[r..r + 1], &mut oz[r..r + 1]],
            );
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn dense_rows_f32_avx2(
        w: &[f32],
        stride: usize,
        first: usize,
        c: [&[f32]; 3],
        out: [&mut [f32]; 3],
    ) {
        dense_rows_f32::<8>(w, stride, first, c, out)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,fma")]
    pub(super) unsafe fn dense_rows_f32_avx512(
        w: &[f32],
        stride: usize,
        first: usize,
        c: [&[f32]; 3],
        out: [&mut [f32]; 3],
    ) {
        dense_rows_f32::<16>(w, stride, first, c, out)
    }

    #[inline(always)]
    pub(super) fn sparse_rows_f32<const K: usize>(
        idx: &[u32],
        w: &[f32],
        first: usize,
        c: [&[f32]; 3],
        out: [&mut [f32]; 3],
    ) {
        let [ox, oy, oz] = out;
        for r in 0..ox.len() {
            let base = (first + r) * K;
            let ix = &idx[base..base + K];
            let wk = &w[base..base + K];
            let (mut sx, mut sy, mut sz) = (0.0f32, 0.0f32, 0.0f32);
            for l in 0..K {
                let j = ix[l] as usize;
                // Plain multiply-add: `mul_add` outside an FMA-enabled
                // function is a libm call, which made this path slower
                // than the f64 one.
                sx += wk[l] * c[0][j];
                sy += wk[l] * c[1][j];
                sz += wk[l] * c[2][j];
            }
            ox[r] = sx;
            oy[r] = sy;
            oz[r] = sz;
        }
    }
}

/// Weights converted for playback: `f32`, rows padded to a multiple of 16
/// lanes (dense) or to a fixed `k` per row (sparse), multiplied with a cage
/// given as three coordinate arrays into three output arrays.
/// Precision: `f32` rounding, about `1e-6` of the cage's extent.
#[derive(Debug, Clone)]
pub struct PlaybackWeights {
    rows: usize,
    cols: usize,
    layout: Layout,
}

#[derive(Debug, Clone)]
enum Layout {
    Dense {
        stride: usize,
        values: Vec<f32>,
    },
    Sparse {
        k: usize,
        index: Vec<u32>,
        values: Vec<f32>,
    },
}

/// Playback cage: `x`, `y`, `z` arrays padded for the dense kernel.
#[derive(Debug, Clone, Default)]
pub struct PlaybackCage {
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
}

impl PlaybackWeights {
    /// Converts `weights`; sparse rows are padded with zero weights to the
    /// longest row.
    pub fn new(weights: &Weights) -> Self {
        match weights {
            Weights::Dense(d) => {
                let stride = d.cols.div_ceil(kernels::PAD32) * kernels::PAD32;
                let mut values = vec![0.0f32; d.rows * stride];
                for i in 0..d.rows {
                    for (o, &v) in values[i * stride..].iter_mut().zip(d.row(i)) {
                        *o = v as f32;
                    }
                }
                PlaybackWeights {
                    rows: d.rows,
                    cols: d.cols,
                    layout: Layout::Dense { stride, values },
                }
            }
            Weights::Sparse(s) => {
                let k = (0..s.rows)
                    .map(|i| s.row_start[i + 1] - s.row_start[i])
                    .max()
                    .unwrap_or(0)
                    .max(1);
                let mut index = vec![0u32; s.rows * k];
                let mut values = vec![0.0f32; s.rows * k];
                for i in 0..s.rows {
                    let (c, v) = s.row(i);
                    for l in 0..c.len() {
                        index[i * k + l] = c[l];
                        values[i * k + l] = v[l] as f32;
                    }
                }
                PlaybackWeights {
                    rows: s.rows,
                    cols: s.cols,
                    layout: Layout::Sparse { k, index, values },
                }
            }
        }
    }

    /// Number of points.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Number of cage vertices.
    pub fn cols(&self) -> usize {
        self.cols
    }

    /// Converts a cage frame for [`PlaybackWeights::deform`], reusing `into`'s
    /// allocation.
    pub fn load_cage(&self, cage: &[[f64; 3]], into: &mut PlaybackCage) -> Result<()> {
        if cage.len() != self.cols {
            return Err(Error::Invalid(format!(
                "the cage has {} vertices but the weights have {} columns",
                cage.len(),
                self.cols
            )));
        }
        let pad = match &self.layout {
            Layout::Dense { stride, .. } => *stride,
            Layout::Sparse { .. } => self.cols,
        };
        for (k, arr) in [&mut into.x, &mut into.y, &mut into.z]
            .into_iter()
            .enumerate()
        {
            arr.clear();
            arr.extend(cage.iter().map(|p| p[k] as f32));
            arr.resize(pad, 0.0);
        }
        Ok(())
    }

    /// `v = W c` in `f32` into the caller's `x`, `y`, `z` arrays (each of
    /// [`rows`](Self::rows) values).
    pub fn deform(
        &self,
        cage: &PlaybackCage,
        x: &mut [f32],
        y: &mut [f32],
        z: &mut [f32],
    ) -> Result<()> {
        if x.len() != self.rows || y.len() != self.rows || z.len() != self.rows {
            return Err(Error::Invalid(format!(
                "output arrays must hold {} values each",
                self.rows
            )));
        }
        let c = [&cage.x[..], &cage.y[..], &cage.z[..]];
        let need = match &self.layout {
            Layout::Dense { stride, .. } => *stride,
            Layout::Sparse { .. } => self.cols,
        };
        if c.iter().any(|a| a.len() != need) {
            return Err(Error::Invalid(
                "playback cage was not loaded for these weights (use load_cage)".into(),
            ));
        }
        let blocks = x
            .par_chunks_mut(BLOCK)
            .zip(y.par_chunks_mut(BLOCK))
            .zip(z.par_chunks_mut(BLOCK))
            .enumerate();
        match &self.layout {
            Layout::Dense { stride, values } => blocks.for_each(|(b, ((ox, oy), oz))| {
                let out = [ox, oy, oz];
                #[cfg(target_arch = "x86_64")]
                {
                    if std::arch::is_x86_feature_detected!("avx512f") {
                        // SAFETY: the CPU supports the features the function is compiled for.
                        unsafe {
                            kernels::dense_rows_f32_avx512(values, *stride, b * BLOCK, c, out)
                        };
                        return;
                    }
                    if std::arch::is_x86_feature_detected!("avx2")
                        && std::arch::is_x86_feature_detected!("fma")
                    {
                        // SAFETY: the CPU supports the features the function is compiled for.
                        unsafe { kernels::dense_rows_f32_avx2(values, *stride, b * BLOCK, c, out) };
                        return;
                    }
                }
                kernels::dense_rows_f32::<8>(values, *stride, b * BLOCK, c, out)
            }),
            Layout::Sparse { k, index, values } => blocks.for_each(|(b, ((ox, oy), oz))| {
                let first = b * BLOCK;
                match *k {
                    4 => kernels::sparse_rows_f32::<4>(index, values, first, c, [ox, oy, oz]),
                    8 => kernels::sparse_rows_f32::<8>(index, values, first, c, [ox, oy, oz]),
                    16 => kernels::sparse_rows_f32::<16>(index, values, first, c, [ox, oy, oz]),
                    _ => {
                        for r in 0..ox.len() {
                            let base = (first + r) * k;
                            let (mut sx, mut sy, mut sz) = (0.0f32, 0.0f32, 0.0f32);
                            for l in 0..*k {
                                let j = index[base + l] as usize;
                                let w = values[base + l];
                                sx += w * c[0][j];
                                sy += w * c[1][j];
                                sz += w * c[2][j];
                            }
                            ox[r] = sx;
                            oy[r] = sy;
                            oz[r] = sz;
                        }
                    }
                }
            }),
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::weights::sparsify;

    fn random_weights(rows: usize, cols: usize) -> DenseWeights {
        let mut d = DenseWeights::zeros(rows, cols);
        let mut s = 12345u64;
        for v in d.values.iter_mut() {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            *v = ((s >> 11) as f64 / (1u64 << 53) as f64) - 0.3;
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
        // Playback path agrees to f32 precision.
        for w in [Weights::Dense(d.clone()), Weights::Sparse(s)] {
            let pb = PlaybackWeights::new(&w);
            let mut pc = PlaybackCage::default();
            pb.load_cage(&cage, &mut pc).unwrap();
            let (mut x, mut y, mut z) = (vec![0f32; n], vec![0f32; n], vec![0f32; n]);
            pb.deform(&pc, &mut x, &mut y, &mut z).unwrap();
            let mut reference = vec![[0.0; 3]; n];
            deform(&w, &cage, &mut reference).unwrap();
            for i in 0..n {
                let scale = 1.0 + reference[i].iter().map(|v| v.abs()).fold(0.0, f64::max);
                assert!((x[i] as f64 - reference[i][0]).abs() < 1e-4 * scale * m as f64);
                assert!((y[i] as f64 - reference[i][1]).abs() < 1e-4 * scale * m as f64);
                assert!((z[i] as f64 - reference[i][2]).abs() < 1e-4 * scale * m as f64);
            }
        }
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
    }
}
