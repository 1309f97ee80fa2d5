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
