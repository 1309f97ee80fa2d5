//! Dense kernels of the cage-sized path: the symmetric rank-k update that
//! forms a normal matrix from dense rows, and the triangular solves of its
//! Cholesky factor for a few right-hand sides. Each is one
//! `#[inline(always)]` kernel compiled for AVX-512F, for AVX2 + FMA, and
//! for the baseline, picked at run time.

use rayon::prelude::*;

/// Register tile of [`syrk_lower`]: `MR` rows (two AVX-512 vectors) by
/// `NR` columns, 16 accumulators.
const MR: usize = 16;
const NR: usize = 8;
/// Rows per packed chunk (`KC × ⌈n/16⌉·16` doubles: L2-sized for cages).
const KC: usize = 256;
/// Rows per independent partial sum (a fixed split, so the sum order and
/// the result do not depend on the thread count).
const PART: usize = 2048;

/// `G += Σ_k w_k a_k a_kᵀ` on the lower triangle of the column-major
/// `n × n` `g`, for rows `a_k = row(k)` (`m` of them, `n` values each,
/// already restricted to the unknowns of `g`) and weights `w` (`None`: all
/// `uniform`).
///
/// A blocked SYRK: rows are packed by chunks of [`KC`] as `√w_k a_k` into a
/// zero-padded buffer, and every `16 × 8` tile on or below the diagonal
/// accumulates its chunk in registers (`Σ_k a_k[i0..i0+16] a_k[j0..j0+8]ᵀ`:
/// two vector loads, eight broadcasts, sixteen FMAs per row). Parts of
/// [`PART`] rows run in parallel into their own sums, added in order.
pub(crate) fn syrk_lower<'a>(
    g: &mut [f64],
    n: usize,
    m: usize,
    row: &(dyn Fn(usize) -> &'a [f64] + Sync),
    w: Option<&[f64]>,
    uniform: f64,
) {
    if n == 0 || m == 0 {
        return;
    }
    let np = n.div_ceil(MR) * MR;
    let parts: Vec<Vec<f64>> = (0..m.div_ceil(PART))
        .into_par_iter()
        .map(|p| {
            let (k0, k1) = (p * PART, ((p + 1) * PART).min(m));
            let mut acc = vec![0.0; np * np];
            let mut buf = vec![0.0; KC.min(k1 - k0) * np];
            for c0 in (k0..k1).step_by(KC) {
                let kc = KC.min(k1 - c0);
                for (k, dst) in (c0..c0 + kc).zip(buf.chunks_exact_mut(np)) {
                    let s = w.map_or(uniform, |w| w[k]).sqrt();
                    for (d, &v) in dst.iter_mut().zip(row(k)) {
                        *d = s * v;
                    }
                }
                tiles(&buf[..kc * np], np, kc, &mut acc);
            }
            acc
        })
        .collect();
    for acc in &parts {
        for j in 0..n {
            let (dst, src) = (&mut g[j * n + j..(j + 1) * n], &acc[j * np + j..j * np + n]);
            for (d, s) in dst.iter_mut().zip(src) {
                *d += s;
            }
        }
    }
}

fn tiles(s: &[f64], np: usize, kc: usize, acc: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            #[target_feature(enable = "avx512f,fma")]
            fn wide(s: &[f64], np: usize, kc: usize, acc: &mut [f64]) {
                tiles_kernel::<true>(s, np, kc, acc)
            }
            // SAFETY: the CPU supports AVX-512F and FMA (checked above).
            return unsafe { wide(s, np, kc, acc) };
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            #[target_feature(enable = "avx2,fma")]
            fn mid(s: &[f64], np: usize, kc: usize, acc: &mut [f64]) {
                tiles_kernel::<true>(s, np, kc, acc)
            }
            // SAFETY: the CPU supports AVX2 and FMA (checked above).
            return unsafe { mid(s, np, kc, acc) };
        }
    }
    tiles_kernel::<false>(s, np, kc, acc)
}

/// Every `MR × NR` tile with rows `i0 ≥ ⌊j0/MR⌋·MR` of the padded
/// `np × np` column-major `acc`, over the `kc` packed rows of `s`.
#[inline(always)]
fn tiles_kernel<const FMA: bool>(s: &[f64], np: usize, kc: usize, acc: &mut [f64]) {
    for j0 in (0..np).step_by(NR) {
        for i0 in (j0 / MR * MR..np).step_by(MR) {
            let mut t = [[0.0f64; MR]; NR];
            for k in 0..kc {
                let r = &s[k * np..(k + 1) * np];
                let a: &[f64; MR] = r[i0..i0 + MR].try_into().unwrap();
                let b: &[f64; NR] = r[j0..j0 + NR].try_into().unwrap();
                for c in 0..NR {
                    for i in 0..MR {
                        t[c][i] = if FMA {
                            a[i].mul_add(b[c], t[c][i])
                        } else {
                            t[c][i] + a[i] * b[c]
                        };
                    }
                }
            }
            for (c, tc) in t.iter().enumerate() {
                let col = &mut acc[(j0 + c) * np + i0..(j0 + c) * np + i0 + MR];
                for (x, y) in col.iter_mut().zip(tc) {
                    *x += y;
                }
            }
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
