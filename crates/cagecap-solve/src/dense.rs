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
pub(crate) fn cholesky_lower(g: &mut [f64], n: usize) -> std::result::Result<(), usize> {
    assert!(g.len() >= n * n);
    dispatch_fma!(cholesky_kernel(g: &mut [f64], n: usize) -> std::result::Result<(), usize>)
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
        j0 += jb;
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

/// `y ← (L Lᵀ)⁻¹ y` for the factor `l` of [`cholesky_lower`] (column-major
/// `n × n`, lower triangle), `inv_diag` the reciprocals of its diagonal,
/// and the right-hand sides `y` as contiguous columns of `n`, by groups of
/// up to four: forward substitution by axpys down the columns of `L`
/// (`x_j = y_j / L_jj`, then `y_i −= L_ij x_j` for `i > j`), back
/// substitution by dot products along them (`x_j = (y_j − Σ_{i>j} L_ij
/// x_i) / L_jj`, sixteen partial sums per right-hand side), each column of
/// `L` loaded once per pass and group for all of the group's fused
/// multiply-adds.
pub(crate) fn llt_solve_columns(l: &[f64], n: usize, inv_diag: &[f64], y: &mut [f64]) {
    assert!(l.len() >= n * n && inv_diag.len() >= n);
    dispatch_fma!(llt_groups(l: &[f64], n: usize, inv_diag: &[f64], y: &mut [f64]) -> ())
}

#[inline(always)]
fn llt_groups<const FMA: bool>(l: &[f64], n: usize, inv_diag: &[f64], y: &mut [f64]) {
    if n == 0 {
        return;
    }
    for group in y.chunks_mut(4 * n) {
        match group.len() / n {
            4 => llt_kernel::<FMA, 4>(l, n, inv_diag, group),
            3 => llt_kernel::<FMA, 3>(l, n, inv_diag, group),
            2 => llt_kernel::<FMA, 2>(l, n, inv_diag, group),
            _ => llt_kernel::<FMA, 1>(l, n, inv_diag, group),
        }
    }
}

#[inline(always)]
fn llt_kernel<const FMA: bool, const R: usize>(
    l: &[f64],
    n: usize,
    inv_diag: &[f64],
    y: &mut [f64],
) {
    let mut it = y.chunks_exact_mut(n);
    let mut ys: [&mut [f64]; R] = std::array::from_fn(|_| it.next().unwrap_or_default());
    for j in 0..n {
        let col = &l[j * n + j + 1..(j + 1) * n];
        let mut xj = [0.0; R];
        for (v, yc) in xj.iter_mut().zip(ys.iter_mut()) {
            *v = yc[j] * inv_diag[j];
            yc[j] = *v;
        }
        for (yc, &v) in ys.iter_mut().zip(&xj) {
            axpy::<FMA>(&mut yc[j + 1..], col, -v);
        }
    }
    for j in (0..n).rev() {
        let col = &l[j * n + j + 1..(j + 1) * n];
        let tails: [&[f64]; R] = ys.each_ref().map(|yc| &yc[j + 1..]);
        let s = dots::<FMA, R>(col, tails);
        for (yc, s) in ys.iter_mut().zip(s) {
            yc[j] = (yc[j] - s) * inv_diag[j];
        }
    }
}

/// `Σ_i a_i b_{c,i}` for each of the `R` vectors `b_c`, sixteen partial
/// sums each (two vector registers) added pairwise, `a` loaded once for
/// all of them.
#[inline(always)]
fn dots<const FMA: bool, const R: usize>(a: &[f64], b: [&[f64]; R]) -> [f64; R] {
    const W: usize = 16;
    let mut acc = [[0.0; W]; R];
    let full = a.len() / W * W;
    for i0 in (0..full).step_by(W) {
        let Ok(x) = <&[f64; W]>::try_from(&a[i0..i0 + W]) else {
            unreachable!()
        };
        for (ac, bc) in acc.iter_mut().zip(&b) {
            let Ok(y) = <&[f64; W]>::try_from(&bc[i0..i0 + W]) else {
                unreachable!()
            };
            for k in 0..W {
                ac[k] = crate::madd::<FMA>(x[k], y[k], ac[k]);
            }
        }
    }
    let mut out = [0.0; R];
    for ((o, ac), bc) in out.iter_mut().zip(&acc).zip(&b) {
        let mut s = 0.0;
        for (x, y) in a[full..].iter().zip(&bc[full..]) {
            s = crate::madd::<FMA>(*x, *y, s);
        }
        let mut h = *ac;
        let mut w = W;
        while w > 1 {
            w /= 2;
            for k in 0..w {
                h[k] += h[k + w];
            }
        }
        *o = h[0] + s;
    }
    out
}

/// `y += a x`.
#[inline(always)]
fn axpy<const FMA: bool>(y: &mut [f64], x: &[f64], a: f64) {
    for (v, &u) in y.iter_mut().zip(x) {
        *v = crate::madd::<FMA>(a, u, *v);
    }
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

    /// The tiled Cholesky and the grouped triangular solves agree with
    /// faer's on random SPD matrices of sizes around every tile edge, for
    /// 1 to 9 right-hand sides, to 1e-12 relative.
    #[test]
    fn cholesky_and_solves_match_faer() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for n in [1, 2, 3, 4, 5, 7, 15, 16, 17, 19, 20, 31, 33, 64, 141, 200] {
            let g = spd(&mut rng, n);
            let (mut ours, mut theirs) = (g.clone(), g.clone());
            cholesky_lower(&mut ours, n).unwrap();
            let inv: Vec<f64> = (0..n).map(|j| 1.0 / ours[j * n + j]).collect();
            faer_cholesky(&mut theirs, n);
            let scale = (0..n).map(|j| theirs[j * n + j]).fold(0.0f64, f64::max);
            for j in 0..n {
                for i in j..n {
                    let d = (ours[j * n + i] - theirs[j * n + i]).abs();
                    assert!(d <= 1e-12 * scale, "n {n} L[{i},{j}] off by {d:e}");
                }
            }
            for r in 1..=9 {
                let b: Vec<f64> = (0..n * r).map(|_| rng.random_range(-1.0..1.0)).collect();
                let mut y = b.clone();
                llt_solve_columns(&ours, n, &inv, &mut y);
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
        for (n, bad) in [(3, 1), (20, 17), (141, 100), (141, 140)] {
            let mut g = spd(&mut rng, n);
            g[bad * n + bad] = -1.0;
            assert_eq!(cholesky_lower(&mut g.clone(), n), Err(bad), "n {n}");
            g[bad * n + bad] = f64::NAN;
            assert_eq!(cholesky_lower(&mut g, n), Err(bad), "n {n}");
        }
    }
}
