//! Dense kernels of the cage-sized path: the symmetric rank-k update that
//! forms a normal matrix from dense rows (blocked over faer's GEMM), and
//! the triangular solves of its Cholesky factor for a few right-hand sides
//! (one `#[inline(always)]` kernel compiled for AVX-512F, for AVX2 + FMA,
//! and for the baseline, picked at run time).

use faer::linalg::matmul::matmul;
use faer::reborrow::ReborrowMut;
use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;

/// Rows per weighted chunk of [`syrk_lower`] (`KC × n` doubles, L2-sized
/// for cages).
const KC: usize = 256;
/// Rows per independent partial sum (a fixed split, so the sum order and
/// the result do not depend on the thread count).
const PART: usize = 2048;
/// Column panel width of [`panels`].
const PANEL: usize = 48;

/// `G += Σ_k w_k a_k a_kᵀ` on the lower triangle of the column-major
/// `n × n` `g`, for the rows `a_k` = columns of `s` (`n × m`, i.e. `Aᵀ`
/// already restricted to the unknowns of `g`) and weights `w` (`None`: all
/// `uniform`).
///
/// A blocked SYRK: with uniform weights straight from `s`, else by chunks
/// of [`KC`] rows copied as `√w_k a_k`; each block goes through
/// [`panels`] (rectangular GEMMs on the lower trapezoids only). Parts of
/// [`PART`] rows run in parallel into their own sums, added in order.
pub(crate) fn syrk_lower(
    g: &mut [f64],
    n: usize,
    s: MatRef<'_, f64>,
    w: Option<&[f64]>,
    uniform: f64,
) {
    let m = s.ncols();
    if n == 0 || m == 0 {
        return;
    }
    let part = |k0: usize, k1: usize, acc: &mut [f64]| match w {
        None => panels(acc, n, s.subcols(k0, k1 - k0), uniform),
        Some(w) => {
            let mut buf = vec![0.0; KC.min(k1 - k0) * n];
            for c0 in (k0..k1).step_by(KC) {
                let kc = KC.min(k1 - c0);
                for (k, dst) in (c0..c0 + kc).zip(buf.chunks_exact_mut(n)) {
                    let sq = w[k].sqrt();
                    for (i, d) in dst.iter_mut().enumerate() {
                        *d = sq * s[(i, k)];
                    }
                }
                panels(
                    acc,
                    n,
                    MatRef::from_column_major_slice(&buf[..kc * n], n, kc),
                    1.0,
                );
            }
        }
    };
    if m <= PART {
        part(0, m, g);
        return;
    }
    let sums: Vec<Vec<f64>> = (0..m.div_ceil(PART))
        .into_par_iter()
        .map(|p| {
            let mut acc = vec![0.0; n * n];
            part(p * PART, ((p + 1) * PART).min(m), &mut acc);
            acc
        })
        .collect();
    for acc in &sums {
        for j in 0..n {
            for i in j..n {
                g[j * n + i] += acc[j * n + i];
            }
        }
    }
}

/// `G += α S Sᵀ` on the lower triangle of the column-major `n × n` `g` by
/// column panels: panel `[j0, j0 + 48)` is one rectangular product
/// `S[j0.., :] S[j0..j0+48, :]ᵀ` into `G[j0.., j0..j0+48]` (faer's GEMM),
/// so about half the full product's flops. The diagonal blocks' upper
/// parts get the same sums and are never read.
fn panels(g: &mut [f64], n: usize, s: MatRef<'_, f64>, alpha: f64) {
    let mut gm = MatMut::from_column_major_slice_mut(g, n, n);
    for j0 in (0..n).step_by(PANEL) {
        let jb = PANEL.min(n - j0);
        matmul(
            gm.rb_mut().submatrix_mut(j0, j0, n - j0, jb),
            Accum::Add,
            s.subrows(j0, n - j0),
            s.subrows(j0, jb).transpose(),
            alpha,
            Par::Seq,
        );
    }
}

/// In-place Cholesky `G = L Lᵀ` of the lower triangle of the column-major
/// `n × n` `g` (the strict upper triangle is scratch: overwritten, never
/// read as input). `Err(j)` at the first pivot `j` that is not positive
/// and finite (columns before it are factored, the rest undefined).
///
/// Left-looking by blocks of [`CJ`] columns (Golub & Van Loan, *Matrix
/// Computations*, §4.2): block `J`'s rows `i ≥ j0` first receive
/// `G_{iJ} −= L_{i,<j0} L_{J,<j0}ᵀ` in register tiles of [`CI`] rows ×
/// [`CJ`] columns (each column `k` of `L` loaded once per tile, `CI · CJ`
/// fused multiply-adds per step), then the block's own columns are
/// factored one after the other. About `n³/6` multiply-adds, no scratch:
/// for cage-sized systems faer's general recursion (scratch, dispatch,
/// recursion down to small blocks) cost several times that.
///
/// With AVX-512F (and `n ≥ 24`) the same left-looking order in wider
/// tiles over a packed copy, [`cholesky_avx512`]; the portable kernel is
/// the one above.
pub(crate) fn cholesky_lower(g: &mut [f64], n: usize) -> std::result::Result<(), usize> {
    assert!(g.len() >= n * n);
    #[cfg(target_arch = "x86_64")]
    {
        if n >= AVX512_MIN
            && std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU supports AVX-512F and FMA (checked above).
            return unsafe { cholesky_avx512(g, n) };
        }
    }
    dispatch_fma!(cholesky_kernel(g: &mut [f64], n: usize) -> std::result::Result<(), usize>)
}

/// Rows (lanes) per block of [`cholesky_avx512`]'s packed copy, and its
/// column block width.
const WJ: usize = 8;
/// Least order for [`cholesky_avx512`] (below, the portable kernel).
const AVX512_MIN: usize = 24;

/// [`cholesky_lower`] in AVX-512 registers: left-looking by blocks of
/// [`WJ`] = 8 columns, as the portable kernel, with each factored column
/// also copied, by blocks of 8 rows, into a packed copy `P` where block
/// `b` of column `k` (`L[8b..8b + 8, k]`, one register) lies right after
/// that of column `k − 1`. Block `J`'s rows `i ≥ j0` receive
/// `G_{iJ} −= L_{i,<j0} L_{J,<j0}ᵀ` in tiles of up to 3 row blocks × 8
/// columns, up to 24 accumulators held in registers over `k < j0`: per
/// `k`, one aligned load from each of the tile's row streams of `P`,
/// eight broadcasts from the column block's stream and 24 fused
/// multiply-adds, every stream sequential (the column-major matrix
/// itself would be read 1 128 bytes apart at n = 141). Then the block's
/// columns are factored, the diagonal block by scalars and the rows
/// below it by 8-row registers, and packed ([`factor_block_avx512`]).
/// Rows past `n` are zeros in `P` and never stored.
///
/// # Safety
/// The CPU must support AVX-512F and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
unsafe fn cholesky_avx512(g: &mut [f64], n: usize) -> std::result::Result<(), usize> {
    assert!(g.len() >= n * n);
    let nb = n.div_ceil(WJ);
    // Block b of column k at packed[b · n + k] (64-byte aligned; not
    // zeroed: every block read is written first).
    let mut packed: Vec<std::arch::x86_64::__m512d> = Vec::with_capacity(nb * n);
    let pp: *mut f64 = packed.as_mut_ptr().cast();
    let mut j0 = 0;
    while j0 < n {
        let jb = WJ.min(n - j0);
        let bj = j0 / WJ;
        if j0 > 0 {
            let mut b0 = bj;
            while b0 < nb {
                let rows = (nb - b0).min(3);
                // SAFETY: blocks b0..b0 + rows < nb and bj < nb of columns
                // k < j0 ≤ n are in `packed`; the stores stay in g (rows
                // masked below n, columns below n).
                unsafe {
                    match rows {
                        3 => update_tile_avx512::<3>(g, n, pp, b0, bj, j0),
                        2 => update_tile_avx512::<2>(g, n, pp, b0, bj, j0),
                        _ => update_tile_avx512::<1>(g, n, pp, b0, bj, j0),
                    }
                }
                b0 += rows;
            }
        }
        // SAFETY: as the function's contract (AVX-512F, FMA, n² values).
        unsafe { factor_block_avx512(g, n, pp, j0, jb)? };
        j0 += jb;
    }
    Ok(())
}

/// [`factor_block`] in AVX-512 registers, with the packing of
/// [`cholesky_avx512`]: the diagonal `jb × jb` block factored by scalars
/// (the same operations as [`factor_block`]), then each block of 8 rows
/// below it solved against it in registers, `x_c = (g_c − Σ_{t<c} l_{ct}
/// x_t) / l_cc` (8 rows per register, the same operations per entry as
/// [`factor_block`]'s axpys), stored into `g` and into the packed copy.
///
/// # Safety
/// AVX-512F and FMA; `g` holds `n²` values; `pp` has room for the packed
/// copy's `⌈n / 8⌉ · n` blocks.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
unsafe fn factor_block_avx512(
    g: &mut [f64],
    n: usize,
    pp: *mut f64,
    j0: usize,
    jb: usize,
) -> std::result::Result<(), usize> {
    use std::arch::x86_64::*;
    let end = j0 + jb;
    let mut inv = [0.0f64; WJ];
    for j in j0..end {
        for k in j0..j {
            let s = -g[k * n + j];
            for i in j..end {
                g[j * n + i] = s.mul_add(g[k * n + i], g[j * n + i]);
            }
        }
        let d = g[j * n + j];
        if !(d > 0.0 && d.is_finite()) {
            return Err(j);
        }
        let d = d.sqrt();
        g[j * n + j] = d;
        let r = 1.0 / d;
        inv[j - j0] = r;
        for i in j + 1..end {
            g[j * n + i] *= r;
        }
    }
    if end == n {
        return Ok(());
    }
    // A full block (jb = 8) with rows below it, from row block end / 8.
    debug_assert!(jb == WJ);
    let nb = n.div_ceil(WJ);
    let p = g.as_mut_ptr();
    for b in end / WJ..nb {
        let row = WJ * b;
        let valid = (n - row).min(WJ);
        let m: __mmask8 = (0xffu16 >> (WJ - valid)) as u8;
        let mut x = [_mm512_setzero_pd(); WJ];
        for c in 0..WJ {
            // SAFETY: rows row..row + valid of column j0 + c < n; block
            // (b, j0 + c) of the packed copy.
            unsafe {
                let col = p.add((j0 + c) * n);
                let mut v = _mm512_maskz_loadu_pd(m, col.add(row));
                for (t, xt) in x.iter().enumerate().take(c) {
                    let lct = -*p.add((j0 + t) * n + j0 + c);
                    v = _mm512_fmadd_pd(_mm512_set1_pd(lct), *xt, v);
                }
                v = _mm512_mul_pd(v, _mm512_set1_pd(inv[c]));
                x[c] = v;
                _mm512_mask_storeu_pd(col.add(row), m, v);
                _mm512_store_pd(pp.add((b * n + j0 + c) * WJ), v);
            }
        }
    }
    Ok(())
}

/// One tile of [`cholesky_avx512`]: rows of blocks `b0..b0 + R`, columns
/// `8 bj..` (below `n`), `G −= Σ_{k < kmax} P[b, k] P[bj, k]ᵀ`.
///
/// # Safety
/// AVX-512F and FMA; blocks `b0 + R − 1` and `bj` of columns `< kmax`
/// packed in `pp`; `g` holds `n²` values.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
#[inline]
unsafe fn update_tile_avx512<const R: usize>(
    g: &mut [f64],
    n: usize,
    pp: *const f64,
    b0: usize,
    bj: usize,
    kmax: usize,
) {
    use std::arch::x86_64::*;
    let z = _mm512_setzero_pd();
    let mut acc = [[z; WJ]; R];
    for k in 0..kmax {
        // SAFETY: as the caller promises.
        unsafe {
            let bc = pp.add((bj * n + k) * WJ);
            let mut a = [z; R];
            for (r, ar) in a.iter_mut().enumerate() {
                *ar = _mm512_load_pd(pp.add(((b0 + r) * n + k) * WJ));
            }
            for c in 0..WJ {
                let b = _mm512_set1_pd(*bc.add(c));
                for r in 0..R {
                    acc[r][c] = _mm512_fmadd_pd(a[r], b, acc[r][c]);
                }
            }
        }
    }
    let cols = (n - WJ * bj).min(WJ);
    for c in 0..cols {
        let col = (WJ * bj + c) * n;
        for (r, ar) in acc.iter().enumerate() {
            let row = WJ * (b0 + r);
            let valid = (n - row).min(WJ);
            let m: __mmask8 = (0xffu16 >> (WJ - valid)) as u8;
            // SAFETY: rows row..row + valid of column WJ bj + c < n.
            unsafe {
                let dst = g.as_mut_ptr().add(col + row);
                let v = _mm512_maskz_loadu_pd(m, dst);
                _mm512_mask_storeu_pd(dst, m, _mm512_sub_pd(v, ar[c]));
            }
        }
    }
}

/// Column block width of [`cholesky_lower`].
const CJ: usize = 4;
/// Row tile height of [`cholesky_lower`].
const CI: usize = 16;

#[inline(always)]
fn cholesky_kernel<const FMA: bool>(g: &mut [f64], n: usize) -> std::result::Result<(), usize> {
    let mut j0 = 0;
    while j0 < n {
        let jb = CJ.min(n - j0);
        if j0 > 0 {
            if n >= CI {
                // Tiles of CI × CJ; the last row tile and a short last
                // column block are windows shifted back into the matrix
                // whose extra rows / columns are computed and dropped.
                let jw = j0.min(n - CJ);
                let mut i0 = j0;
                while i0 < n {
                    let iw = i0.min(n - CI);
                    update_tile::<FMA>(g, n, iw, jw, j0, i0 - iw, j0 - jw);
                    i0 += CI;
                }
            } else {
                for c in j0..j0 + jb {
                    for i in j0..n {
                        let mut s = 0.0;
                        for k in 0..j0 {
                            s = crate::madd::<FMA>(g[k * n + c], g[k * n + i], s);
                        }
                        g[c * n + i] -= s;
                    }
                }
            }
        }
        factor_block::<FMA>(g, n, j0, jb)?;
        j0 += jb;
    }
    Ok(())
}

/// Factors columns `j0..j0 + jb` of `g` once every earlier column's
/// contribution has been subtracted from them: column `j` receives the
/// block's earlier columns `k ∈ [j0, j)` by axpys down rows `j..n`, then
/// is divided by the square root of its pivot; `Err(j)` at a pivot that
/// is not positive and finite.
#[inline(always)]
fn factor_block<const FMA: bool>(
    g: &mut [f64],
    n: usize,
    j0: usize,
    jb: usize,
) -> std::result::Result<(), usize> {
    for j in j0..j0 + jb {
        let (done, rest) = g.split_at_mut(j * n);
        let colj = &mut rest[j..n];
        for k in j0..j {
            let s = -done[k * n + j];
            for (x, &l) in colj.iter_mut().zip(&done[k * n + j..(k + 1) * n]) {
                *x = crate::madd::<FMA>(s, l, *x);
            }
        }
        let d = colj[0];
        if !(d > 0.0 && d.is_finite()) {
            return Err(j);
        }
        let d = d.sqrt();
        colj[0] = d;
        let inv = 1.0 / d;
        for x in &mut colj[1..] {
            *x *= inv;
        }
    }
    Ok(())
}

/// `G[iw + ii, jw + c] −= Σ_{k < kmax} L[iw + ii, k] L[jw + c, k]` for the
/// tile's rows `ii ≥ skip_i` and columns `c ≥ skip_j` (the others are
/// computed from in-bounds entries and dropped).
#[inline(always)]
fn update_tile<const FMA: bool>(
    g: &mut [f64],
    n: usize,
    iw: usize,
    jw: usize,
    kmax: usize,
    skip_i: usize,
    skip_j: usize,
) {
    let mut acc = [[0.0f64; CI]; CJ];
    for k in 0..kmax {
        let col = &g[k * n..(k + 1) * n];
        let Ok(lk) = <&[f64; CI]>::try_from(&col[iw..iw + CI]) else {
            unreachable!()
        };
        let Ok(lj) = <&[f64; CJ]>::try_from(&col[jw..jw + CJ]) else {
            unreachable!()
        };
        for (a, &s) in acc.iter_mut().zip(lj) {
            for (x, &l) in a.iter_mut().zip(lk) {
                *x = crate::madd::<FMA>(s, l, *x);
            }
        }
    }
    for (c, a) in acc.iter().enumerate().skip(skip_j) {
        let dst = &mut g[(jw + c) * n + iw..(jw + c) * n + iw + CI];
        for (x, &v) in dst.iter_mut().zip(a).skip(skip_i) {
            *x -= v;
        }
    }
}

/// `y ← (L Lᵀ)⁻¹ y` for `L` column-major `n × n` lower triangular and the
/// right-hand sides `y` as contiguous columns of `n`: forward substitution
/// by axpys down the columns of `L`, back substitution by dot products
/// along them, each column of `L` read once per pass for all of them.
pub(crate) fn llt_solve_columns(l: &[f64], n: usize, y: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            #[target_feature(enable = "avx512f,fma")]
            fn wide(l: &[f64], n: usize, y: &mut [f64]) {
                llt_kernel::<true>(l, n, y)
            }
            // SAFETY: the CPU supports AVX-512F and FMA (checked above).
            return unsafe { wide(l, n, y) };
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            #[target_feature(enable = "avx2,fma")]
            fn mid(l: &[f64], n: usize, y: &mut [f64]) {
                llt_kernel::<true>(l, n, y)
            }
            // SAFETY: the CPU supports AVX2 and FMA (checked above).
            return unsafe { mid(l, n, y) };
        }
    }
    llt_kernel::<false>(l, n, y)
}

#[inline(always)]
fn llt_kernel<const FMA: bool>(l: &[f64], n: usize, y: &mut [f64]) {
    for j in 0..n {
        let col = &l[j * n + j + 1..(j + 1) * n];
        let d = l[j * n + j];
        for yc in y.chunks_exact_mut(n) {
            let yj = yc[j] / d;
            yc[j] = yj;
            for (v, &lij) in yc[j + 1..].iter_mut().zip(col) {
                *v = if FMA {
                    (-lij).mul_add(yj, *v)
                } else {
                    *v - lij * yj
                };
            }
        }
    }
    for j in (0..n).rev() {
        let col = &l[j * n + j + 1..(j + 1) * n];
        let d = l[j * n + j];
        for yc in y.chunks_exact_mut(n) {
            let s = dot::<FMA>(col, &yc[j + 1..]);
            yc[j] = (yc[j] - s) / d;
        }
    }
}

/// `Σ a_i b_i` with eight independent partial sums (vectorizes).
#[inline(always)]
fn dot<const FMA: bool>(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            acc[k] = if FMA {
                x[k].mul_add(y[k], acc[k])
            } else {
                acc[k] + x[k] * y[k]
            };
        }
    }
    let mut s = acc.iter().sum::<f64>();
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use faer::dyn_stack::{MemBuffer, MemStack};
    use faer::linalg::cholesky::llt::factor::{cholesky_in_place, cholesky_in_place_scratch};
    use faer::linalg::triangular_solve::{
        solve_lower_triangular_in_place, solve_upper_triangular_in_place,
    };
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A random SPD matrix `B Bᵀ + n I` (column-major, both triangles;
    /// the strict upper one then overwritten with garbage, which the
    /// factorizations must not read).
    fn spd(rng: &mut ChaCha8Rng, n: usize) -> Vec<f64> {
        let b: Vec<f64> = (0..n * n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let mut g = vec![0.0; n * n];
        for j in 0..n {
            for i in j..n {
                let s: f64 = (0..n).map(|k| b[i * n + k] * b[j * n + k]).sum();
                g[j * n + i] = s + if i == j { n as f64 } else { 0.0 };
            }
            for i in 0..j {
                g[j * n + i] = 1e300;
            }
        }
        g
    }

    fn faer_cholesky(g: &mut [f64], n: usize) {
        let mut mem = MemBuffer::new(cholesky_in_place_scratch::<f64>(
            n,
            Par::Seq,
            Default::default(),
        ));
        cholesky_in_place(
            MatMut::from_column_major_slice_mut(g, n, n),
            Default::default(),
            Par::Seq,
            MemStack::new(&mut mem),
            Default::default(),
        )
        .unwrap();
    }

    /// The tiled Cholesky and the triangular solves agree with
    /// faer's on random SPD matrices of sizes around every tile edge, for
    /// 1 to 9 right-hand sides, to 1e-12 relative.
    #[test]
    fn cholesky_and_solves_match_faer() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for n in [
            1, 2, 3, 4, 5, 7, 15, 16, 17, 19, 20, 23, 24, 25, 31, 33, 40, 47, 48, 49, 64, 141, 200,
        ] {
            let g = spd(&mut rng, n);
            let (mut ours, mut theirs) = (g.clone(), g.clone());
            cholesky_lower(&mut ours, n).unwrap();
            faer_cholesky(&mut theirs, n);
            // The portable kernel too (the dispatch picks AVX-512 here).
            let mut portable = g.clone();
            cholesky_kernel::<false>(&mut portable, n).unwrap();
            let scale = (0..n).map(|j| theirs[j * n + j]).fold(0.0f64, f64::max);
            for j in 0..n {
                for i in j..n {
                    let d = (ours[j * n + i] - theirs[j * n + i]).abs();
                    assert!(d <= 1e-12 * scale, "n {n} L[{i},{j}] off by {d:e}");
                    let d = (portable[j * n + i] - theirs[j * n + i]).abs();
                    assert!(d <= 1e-12 * scale, "n {n} portable L[{i},{j}] off by {d:e}");
                }
            }
            for r in 1..=9 {
                let b: Vec<f64> = (0..n * r).map(|_| rng.random_range(-1.0..1.0)).collect();
                let mut y = b.clone();
                llt_solve_columns(&ours, n, &mut y);
                let mut want = b.clone();
                let lm = MatRef::from_column_major_slice(&theirs, n, n);
                let mut wm = MatMut::from_column_major_slice_mut(&mut want, n, r);
                solve_lower_triangular_in_place(lm, wm.rb_mut(), Par::Seq);
                solve_upper_triangular_in_place(lm.transpose(), wm, Par::Seq);
                let norm = want.iter().fold(0.0f64, |a, v| a.max(v.abs()));
                for (p, q) in y.iter().zip(&want) {
                    assert!((p - q).abs() <= 1e-12 * norm, "n {n} r {r}: {p} vs {q}");
                }
            }
        }
    }

    /// A matrix that is not positive definite fails at the first bad
    /// pivot (a negative diagonal entry stays negative after the earlier
    /// columns' squares are subtracted), and a NaN is no pivot either.
    #[test]
    fn cholesky_reports_the_failed_pivot() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for (n, bad) in [(3, 1), (20, 17), (30, 0), (30, 29), (141, 100), (141, 140)] {
            let mut g = spd(&mut rng, n);
            g[bad * n + bad] = -1.0;
            assert_eq!(cholesky_lower(&mut g.clone(), n), Err(bad), "n {n}");
            g[bad * n + bad] = f64::NAN;
            assert_eq!(cholesky_lower(&mut g, n), Err(bad), "n {n}");
        }
    }
}
