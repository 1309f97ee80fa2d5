//! Mean value coordinates for closed triangle cages.

use crate::cage::{Cage, v3};
use crate::weights::DenseWeights;
use glam::DVec3;
use rayon::prelude::*;
use std::f64::consts::PI;
use std::mem::MaybeUninit;

/// Mean value coordinates of `points` with respect to a closed triangle cage
/// (Ju, Schaefer, Warren, "Mean Value Coordinates for Closed Triangular
/// Meshes", SIGGRAPH 2005; Savoye 2014 §2.2.3).
///
/// For a point `x`, with `d_j = ‖c_j − x‖` and `u_j = (c_j − x)/d_j`, each
/// face `(i₀,i₁,i₂)` contributes to its three vertices
///
/// `w_i += (θ_i − c_{i+1} θ_{i−1} − c_{i−1} θ_{i+1}) · sin θ_i / (d_i · D)`
///
/// where `θ_i = 2·atan2(‖u_{i+1} − u_{i−1}‖, ‖u_{i+1} + u_{i−1}‖)` are the arc
/// lengths of the spherical triangle, `c_i = 2 sin h sin(h − θ_i) /
/// (sin θ_{i−1} sin θ_{i+1}) − 1` (`h = Σθ/2`) the cosines of its angles, as
/// in Ju et al. (the spherical law of cosines loses precision on far, small
/// faces), and `D = det[u₀ u₁ u₂]`. This is Ju et al.'s formula with
/// `s_i = D / (sin θ_{i−1} sin θ_{i+1})` substituted, which needs no
/// `sqrt(1 − c²)` and stays accurate where the face is seen edge-on. The
/// weights are then normalized to sum to one.
///
/// Robustness: a point within `1e-12·diag` of a cage vertex gets that
/// vertex's indicator; a point on a face (`|D|` vanishing and
/// `Σθ = 2π`) gets the face's barycentric coordinates `sin θ_i d_{i−1} d_{i+1}`
/// (which also covers points on edges); a face seen exactly edge-on from
/// outside it contributes nothing, and one seen nearly edge-on (where the
/// numerators cancel: they vanish like the square of the distance to the
/// face's plane) is evaluated by cancellation-free numerators (see
/// `robust_numerators`); the vectorized path bounds the rounding error of
/// every face's numerators and evaluates those faces again without
/// cancellation where the bound exceeds `1e-12·diag`. Outside the cage the same formula is the
/// smooth extrapolation of the coordinates (partition of unity and linear
/// precision still hold there; positivity does not, even inside non-convex
/// cages).
///
/// Rayon-parallel over points; the result does not depend on the thread
/// count. Output row `i` is point `i`.
pub fn mean_value_coordinates(cage: &Cage, points: &[[f64; 3]]) -> DenseWeights {
    let m = cage.vertex_count();
    let len = points.len() * m;
    // Not zeroed up front (11 MB for crane, one thread): every chunk is
    // zeroed by the thread that computes it, in its cache.
    let mut values: Vec<f64> = Vec::with_capacity(len);
    mvc_fill(cage, points, &mut values.spare_capacity_mut()[..len]);
    // SAFETY: `mvc_fill` initialized all `len` values.
    unsafe { values.set_len(len) };
    DenseWeights {
        rows: points.len(),
        cols: m,
        values,
    }
}

/// [`mean_value_coordinates`] into a caller buffer of `points.len() ×
/// cage.vertex_count()` values (row-major). Panics if the buffer has the
/// wrong length (a programming error, not user input).
///
/// Per point the work is three flat passes over structure-of-arrays data
/// prepared once per cage: unit vectors and distances to the cage vertices,
/// the arc of every cage edge (each shared by two faces, computed once,
/// with [`atan2_nonneg`] instead of libm's `atan2`), then the faces.
pub fn mean_value_coordinates_into(cage: &Cage, points: &[[f64; 3]], out: &mut [f64]) {
    assert_eq!(
        out.len(),
        points.len() * cage.vertex_count(),
        "output buffer size"
    );
    // SAFETY: same layout; `mvc_fill` writes only initialized values.
    let out = unsafe { &mut *(out as *mut [f64] as *mut [MaybeUninit<f64>]) };
    mvc_fill(cage, points, out);
}

/// The work of [`mean_value_coordinates_into`] on a buffer that need not be
/// initialized; every value is written.
fn mvc_fill(cage: &Cage, points: &[[f64; 3]], out: &mut [MaybeUninit<f64>]) {
    let m = cage.vertex_count();
    if points.is_empty() {
        return;
    }
    let prep = Prepared::new(cage);
    let (ne, nf) = (prep.ea.len(), prep.tri.len());
    out.par_chunks_mut(m * 64)
        .zip(points.par_chunks(64))
        .for_each_init(
            || {
                (
                    Scratch::new(m, ne, nf),
                    Lanes::new(m, ne, nf),
                    vec![0.0; m * LANES],
                )
            },
            |(scratch, lanes, pad), (rows, pts)| {
                rows.fill(MaybeUninit::new(0.0));
                // SAFETY: every value of `rows` was just initialized.
                let rows = unsafe { &mut *(rows as *mut [MaybeUninit<f64>] as *mut [f64]) };
                for (rows8, pts8) in rows.chunks_mut(m * LANES).zip(pts.chunks(LANES)) {
                    // A last group of fewer than `LANES` points is padded
                    // with copies of its last point (into a spare buffer).
                    let n = pts8.len();
                    let xs: [[f64; 3]; LANES] = std::array::from_fn(|l| pts8[l.min(n - 1)]);
                    let buf = if n == LANES {
                        &mut rows8[..]
                    } else {
                        &mut pad[..]
                    };
                    let regular = mvc_lanes_dispatch(&prep, xs, lanes, buf);
                    if n < LANES {
                        rows8.copy_from_slice(&pad[..n * m]);
                    }
                    for l in 0..n {
                        if !regular[l] {
                            mvc_point(&prep, v3(xs[l]), scratch, &mut rows8[l * m..(l + 1) * m]);
                        }
                    }
                }
            },
        );
}

/// [`mvc_lanes`] compiled for AVX-512 when the CPU has it (all eight `f64`
/// lanes in one instruction), else AVX2 (two instructions of four), else
/// the baseline target. The AVX2 and baseline builds compile the same
/// operations (no FMA contraction) and give identical results; the AVX-512
/// build takes its square roots and divisions from the hardware estimates
/// refined by Newton steps (see `sqrt_and_inverse`), within an ulp or two
/// of the correctly rounded ones, and evaluates the arctangent's
/// polynomials with fused multiply-adds, so its weights differ from theirs
/// in the last digits (7e-14 at most on crane frame 0 in its 141-vertex
/// cage). On a given machine the result never depends on the thread
/// count.
fn mvc_lanes_dispatch(
    prep: &Prepared,
    xs: [[f64; 3]; LANES],
    s: &mut Lanes,
    rows: &mut [f64],
) -> [bool; LANES] {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512f") {
        #[target_feature(enable = "avx512f")]
        unsafe fn avx512(
            prep: &Prepared,
            xs: [[f64; 3]; LANES],
            s: &mut Lanes,
            rows: &mut [f64],
        ) -> [bool; LANES] {
            mvc_lanes::<true>(prep, xs, s, rows)
        }
        // SAFETY: the CPU supports the feature the function is compiled for.
        return unsafe { avx512(prep, xs, s, rows) };
    }
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        #[target_feature(enable = "avx2")]
        unsafe fn avx2(
            prep: &Prepared,
            xs: [[f64; 3]; LANES],
            s: &mut Lanes,
            rows: &mut [f64],
        ) -> [bool; LANES] {
            mvc_lanes::<false>(prep, xs, s, rows)
        }
        // SAFETY: the CPU supports the feature the function is compiled for.
        return unsafe { avx2(prep, xs, s, rows) };
    }
    mvc_lanes::<false>(prep, xs, s, rows)
}

/// Points evaluated together by [`mvc_lanes`].
const LANES: usize = 8;

/// Arithmetic shared by one `f64` ([`mvc_point`]) and [`L`] (lanes of
/// [`mvc_lanes`]), so both paths run the same formulas.
trait Real:
    Copy
    + std::ops::Add<Output = Self>
    + std::ops::Sub<Output = Self>
    + std::ops::Mul<Output = Self>
    + std::ops::Div<Output = Self>
{
    fn splat(v: f64) -> Self;
    fn abs(self) -> Self;
}

impl Real for f64 {
    #[inline(always)]
    fn splat(v: f64) -> Self {
        v
    }
    #[inline(always)]
    fn abs(self) -> Self {
        f64::abs(self)
    }
}

/// One `f64` per lane (point) of [`mvc_lanes`]; every operation is
/// lane-wise, so it compiles to single vector instructions.
#[derive(Clone, Copy)]
struct L([f64; LANES]);

impl Real for L {
    #[inline(always)]
    fn splat(v: f64) -> Self {
        L([v; LANES])
    }
    #[inline(always)]
    fn abs(self) -> Self {
        let mut out = self.0;
        for v in &mut out {
            *v = v.abs();
        }
        L(out)
    }
}

macro_rules! lane_op {
    ($tr:ident, $f:ident, $op:tt) => {
        impl std::ops::$tr for L {
            type Output = L;
            #[inline(always)]
            fn $f(self, o: L) -> L {
                // A loop, not `array::from_fn`: its closure would not inherit
                // the caller's target features.
                let mut out = self.0;
                for k in 0..LANES {
                    out[k] = out[k] $op o.0[k];
                }
                L(out)
            }
        }
    };
}
lane_op!(Add, add, +);
lane_op!(Sub, sub, -);
lane_op!(Mul, mul, *);
lane_op!(Div, div, /);

/// Per-thread buffers of [`mvc_lanes`]: one `[f64; LANES]` per cage vertex
/// or edge, the lanes being points.
struct Lanes {
    ux: Vec<[f64; LANES]>,
    uy: Vec<[f64; LANES]>,
    uz: Vec<[f64; LANES]>,
    inv_d: Vec<[f64; LANES]>,
    sn: Vec<[f64; LANES]>,
    hs: Vec<[f64; LANES]>,
    hc: Vec<[f64; LANES]>,
    th: Vec<[f64; LANES]>,
    acc: Vec<[f64; LANES]>,
    /// Per face, the rounding bound of [`face_terms`].
    bound: Vec<[f64; LANES]>,
}

impl Lanes {
    fn new(m: usize, ne: usize, nf: usize) -> Self {
        let z = [0.0; LANES];
        Lanes {
            ux: vec![z; m],
            uy: vec![z; m],
            uz: vec![z; m],
            inv_d: vec![z; m],
            sn: vec![z; ne],
            hs: vec![z; ne],
            hc: vec![z; ne],
            th: vec![z; ne],
            acc: vec![z; m],
            bound: vec![z; nf],
        }
    }
}

/// [`mvc_point`]'s regular case for `LANES` points at once, the lanes of
/// every array being the points (so every loop is straight-line SIMD
/// without gathers across lanes), with one division per face (see
/// [`face_terms`]). Returns, per lane, whether the point was regular (no
/// cage vertex within `1e-12·diag`, no face with a vanishing determinant or
/// arc); irregular lanes are left for [`mvc_point`].
///
/// Where the rounding bound of a lane's numerators exceeds what
/// `1e-12·diag` allows (faces seen nearly edge-on, whose numerators cancel),
/// the faces that carry most of the bound (each more than its share of the
/// allowance, so the faces kept stay within it) are corrected by
/// [`robust_correction`].
#[inline(always)]
fn mvc_lanes<const FAST: bool>(
    prep: &Prepared,
    xs: [[f64; 3]; LANES],
    s: &mut Lanes,
    rows: &mut [f64],
) -> [bool; LANES] {
    let m = prep.px.len();
    let mut ok = [true; LANES];
    for j in 0..m {
        let mut dx = [0.0; LANES];
        let mut dy = [0.0; LANES];
        let mut dz = [0.0; LANES];
        let mut d2 = [0.0; LANES];
        for l in 0..LANES {
            dx[l] = prep.px[j] - xs[l][0];
            dy[l] = prep.py[j] - xs[l][1];
            dz[l] = prep.pz[j] - xs[l][2];
            d2[l] = dx[l] * dx[l] + dy[l] * dy[l] + dz[l] * dz[l];
        }
        let (d, inv_d) = sqrt_and_inverse::<FAST>(L(d2));
        let mut ux = [0.0; LANES];
        let mut uy = [0.0; LANES];
        let mut uz = [0.0; LANES];
        for l in 0..LANES {
            ok[l] &= d.0[l] >= prep.eps_vertex;
            ux[l] = dx[l] * inv_d.0[l];
            uy[l] = dy[l] * inv_d.0[l];
            uz[l] = dz[l] * inv_d.0[l];
        }
        s.ux[j] = ux;
        s.uy[j] = uy;
        s.uz[j] = uz;
        s.inv_d[j] = inv_d.0;
    }
    for e in 0..prep.ea.len() {
        let (a, b) = (prep.ea[e] as usize, prep.eb[e] as usize);
        let (ax, ay, az) = (s.ux[a], s.uy[a], s.uz[a]);
        let (bx, by, bz) = (s.ux[b], s.uy[b], s.uz[b]);
        // As `arc`, lane-wise.
        let mut dd = [0.0; LANES];
        let mut ss = [0.0; LANES];
        for l in 0..LANES {
            let (dx, dy, dz) = (ax[l] - bx[l], ay[l] - by[l], az[l] - bz[l]);
            let (sx, sy, sz) = (ax[l] + bx[l], ay[l] + by[l], az[l] + bz[l]);
            dd[l] = dx * dx + dy * dy + dz * dz;
            ss[l] = sx * sx + sy * sy + sz * sz;
        }
        let half = L::splat(0.5);
        let hs = half * sqrt_lanes::<FAST>(L(dd));
        let hc = half * sqrt_lanes::<FAST>(L(ss));
        let th = L::splat(2.0) * atan2_lanes::<FAST>(hs, hc);
        s.sn[e] = (L::splat(2.0) * hs * hc).0;
        s.hs[e] = hs.0;
        s.hc[e] = hc.0;
        s.th[e] = th.0;
    }
    s.acc.fill([0.0; LANES]);
    let mut bad = [false; LANES];
    for f in 0..prep.tri.len() {
        let (t, fa) = (prep.tri[f], prep.arc[f]);
        let (i0, i1, i2) = (t[0] as usize, t[1] as usize, t[2] as usize);
        let (e0, e1, e2) = (fa[0] as usize, fa[1] as usize, fa[2] as usize);
        // Every quantity below is one value per lane (point), so each
        // operation is one vector instruction. (Array literals, not
        // closures: a closure does not inherit the caller's target
        // features and is not inlined into it.)
        let sn = [L(s.sn[e0]), L(s.sn[e1]), L(s.sn[e2])];
        let hs = [L(s.hs[e0]), L(s.hs[e1]), L(s.hs[e2])];
        let hc = [L(s.hc[e0]), L(s.hc[e1]), L(s.hc[e2])];
        let th = [L(s.th[e0]), L(s.th[e1]), L(s.th[e2])];
        let ux = [L(s.ux[i0]), L(s.ux[i1]), L(s.ux[i2])];
        let uy = [L(s.uy[i0]), L(s.uy[i1]), L(s.uy[i2])];
        let uz = [L(s.uz[i0]), L(s.uz[i1]), L(s.uz[i2])];
        let det = determinant(ux, uy, uz);
        let pp = sn[0] * sn[1] * sn[2];
        for l in 0..LANES {
            bad[l] |= !(det.0[l].abs() >= 1e-14 && pp.0[l] > 1e-300);
        }
        let (terms, bound) = face_terms(sn, hs, hc, th, pp, recip::<FAST>(pp * det));
        s.acc[i0] = (L(s.acc[i0]) + terms[0] * L(s.inv_d[i0])).0;
        s.acc[i1] = (L(s.acc[i1]) + terms[1] * L(s.inv_d[i1])).0;
        s.acc[i2] = (L(s.acc[i2]) + terms[2] * L(s.inv_d[i2])).0;
        s.bound[f] = bound.0;
    }
    let mut sum = [0.0; LANES];
    for a in &s.acc {
        for l in 0..LANES {
            sum[l] += a[l];
        }
    }
    let mut total = [0.0; LANES];
    for b in &s.bound {
        for l in 0..LANES {
            total[l] += b[l];
        }
    }
    for l in 0..LANES {
        ok[l] &= !bad[l] && sum[l] != 0.0 && sum[l].is_finite();
        if !ok[l] {
            continue;
        }
        // The numerators cancel where a face is seen nearly edge-on (they
        // vanish quadratically with the distance to its plane): when their
        // rounding could move the point by more than 1e-12·diag, the faces
        // that carry the bound are evaluated again without cancellation.
        let allowance = prep.eps_vertex * sum[l].abs() / (4.0 * f64::EPSILON);
        if total[l] > allowance {
            let per_face = allowance / prep.tri.len() as f64;
            for f in 0..prep.tri.len() {
                if s.bound[f][l] > per_face {
                    let (t, fa) = (prep.tri[f], prep.arc[f]);
                    let i = [t[0] as usize, t[1] as usize, t[2] as usize];
                    let e = [fa[0] as usize, fa[1] as usize, fa[2] as usize];
                    let delta = robust_correction(
                        [s.sn[e[0]][l], s.sn[e[1]][l], s.sn[e[2]][l]],
                        [s.hs[e[0]][l], s.hs[e[1]][l], s.hs[e[2]][l]],
                        [s.hc[e[0]][l], s.hc[e[1]][l], s.hc[e[2]][l]],
                        [s.th[e[0]][l], s.th[e[1]][l], s.th[e[2]][l]],
                        [s.ux[i[0]][l], s.ux[i[1]][l], s.ux[i[2]][l]],
                        [s.uy[i[0]][l], s.uy[i[1]][l], s.uy[i[2]][l]],
                        [s.uz[i[0]][l], s.uz[i[1]][l], s.uz[i[2]][l]],
                    );
                    for k in 0..3 {
                        s.acc[i[k]][l] += delta[k] * s.inv_d[i[k]][l];
                    }
                }
            }
            sum[l] = s.acc.iter().map(|a| a[l]).sum();
            if sum[l] == 0.0 || !sum[l].is_finite() {
                ok[l] = false;
                continue;
            }
        }
        let inv = 1.0 / sum[l];
        for (w, a) in rows[l * m..(l + 1) * m].iter_mut().zip(&s.acc) {
            *w = a[l] * inv;
        }
    }
    ok
}

/// What [`robust_numerators`] change in one face's [`face_terms`] (the
/// faces of a point whose rounding bound is too large), from the same
/// inputs for one point.
#[cold]
fn robust_correction(
    sn: [f64; 3],
    hs: [f64; 3],
    hc: [f64; 3],
    th: [f64; 3],
    ux: [f64; 3],
    uy: [f64; 3],
    uz: [f64; 3],
) -> [f64; 3] {
    let det = determinant(ux, uy, uz);
    let fast = {
        let pp = sn[0] * sn[1] * sn[2];
        face_terms(sn, hs, hc, th, pp, 1.0 / (pp * det)).0
    };
    let num = robust_numerators(hs, hc, th, sn, det);
    let inv_det = 1.0 / det;
    [
        num[0] * sn[0] * inv_det - fast[0],
        num[1] * sn[1] * inv_det - fast[1],
        num[2] * sn[2] * inv_det - fast[2],
    ]
}

/// `D = u₀ · (u₁ × u₂)` for the three corners' unit vectors.
#[inline(always)]
fn determinant<T: Real>(ux: [T; 3], uy: [T; 3], uz: [T; 3]) -> T {
    ux[0] * (uy[1] * uz[2] - uy[2] * uz[1])
        + uy[0] * (uz[1] * ux[2] - uz[2] * ux[1])
        + uz[0] * (ux[1] * uy[2] - ux[2] * uy[1])
}

/// One face's contributions `(θ_k − c_{k+1} θ_{k−1} − c_{k−1} θ_{k+1}) ·
/// sin θ_k / D` to its corners `k` (before the division by `d_k`), with one
/// division: with `P = sin θ₀ sin θ₁ sin θ₂` and `C_k` from
/// [`angle_cosine_numerators`] (so `c_k = C_k sin θ_k / P`), the
/// contribution is `(θ_k P − C_{k+1} sin θ_{k+1} θ_{k−1} − C_{k−1}
/// sin θ_{k−1} θ_{k+1}) · sin θ_k / (P D)`, `r = 1/(P D)` given. Also returns the rounding bound
/// `Σ_k (|terms|) · |sin θ_k / (P D)|` of the numerators, in units of the
/// position error they cause times the weights' sum.
#[inline(always)]
fn face_terms<T: Real>(sn: [T; 3], hs: [T; 3], hc: [T; 3], th: [T; 3], pp: T, r: T) -> ([T; 3], T) {
    let cn = angle_cosine_numerators(hs, hc, sn);
    let cc = [cn[0] * sn[0], cn[1] * sn[1], cn[2] * sn[2]];
    let mut out = [T::splat(0.0); 3];
    let mut bound = T::splat(0.0);
    for k in 0..3 {
        let kp = (k + 1) % 3;
        let km = (k + 2) % 3;
        let (a, b, c) = (th[k] * pp, cc[kp] * th[km], cc[km] * th[kp]);
        let f = sn[k] * r;
        out[k] = (a - b - c) * f;
        bound = bound + (a.abs() + b.abs() + c.abs()) * f.abs();
    }
    (out, bound)
}

/// `(√x, 1/√x)` lane-wise: with `FAST` (the AVX-512 path) from the
/// hardware estimate `vrsqrt14pd` (relative error below 2⁻¹⁴) and two
/// coupled Newton (Goldschmidt) steps with FMA, which square the error
/// (2⁻²⁸, then below 2⁻⁵²), and a last residual correction of the square
/// root; otherwise libm's correctly rounded `sqrt` and a division. `√0 = 0`.
#[inline(always)]
fn sqrt_and_inverse<const FAST: bool>(x: L) -> (L, L) {
    #[cfg(target_arch = "x86_64")]
    if FAST {
        // SAFETY: `FAST` is only instantiated by the AVX-512 path.
        return unsafe { avx512::sqrt_and_inverse(x) };
    }
    let mut r = x.0;
    let mut inv = x.0;
    for l in 0..LANES {
        r[l] = x.0[l].sqrt();
        inv[l] = 1.0 / r[l];
    }
    (L(r), L(inv))
}

/// `√x` lane-wise (the cage edges' arcs need no inverse): with `FAST` from
/// `vrsqrt14pd` and one coupled Newton step (relative error below 2⁻²⁷)
/// followed by the residual correction, which squares that error (below
/// 2⁻⁵⁴, so within an ulp of the correctly rounded root); otherwise libm's
/// `sqrt`. `√0 = 0`.
#[inline(always)]
fn sqrt_lanes<const FAST: bool>(x: L) -> L {
    #[cfg(target_arch = "x86_64")]
    if FAST {
        // SAFETY: `FAST` is only instantiated by the AVX-512 path.
        return unsafe { avx512::sqrt(x) };
    }
    let mut r = x.0;
    for v in &mut r {
        *v = v.sqrt();
    }
    L(r)
}

/// `a / b` lane-wise: with `FAST` from the estimate `vrcp14pd` refined by
/// one Newton step (relative error below 2⁻²⁸) and one residual
/// correction of the quotient (FMA), which squares that error; otherwise a
/// division.
#[inline(always)]
fn div<const FAST: bool>(a: L, b: L) -> L {
    #[cfg(target_arch = "x86_64")]
    if FAST {
        // SAFETY: `FAST` is only instantiated by the AVX-512 path.
        return unsafe { avx512::div(a, b) };
    }
    a / b
}

/// `1 / b` lane-wise, as [`div`].
#[inline(always)]
fn recip<const FAST: bool>(b: L) -> L {
    #[cfg(target_arch = "x86_64")]
    if FAST {
        // SAFETY: `FAST` is only instantiated by the AVX-512 path.
        return unsafe { avx512::recip(b) };
    }
    L::splat(1.0) / b
}

/// [`atan2_nonneg`] lane-wise with [`div`] for its two divisions.
#[inline(always)]
fn atan2_lanes<const FAST: bool>(y: L, x: L) -> L {
    use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};
    let mut zn = [0.0; LANES];
    let mut zd = [1.0; LANES];
    let mut off = [0.0; LANES];
    for l in 0..LANES {
        let ax = x.0[l].abs();
        let (num, den) = if y.0[l] > ax {
            (ax, y.0[l])
        } else {
            (y.0[l], ax)
        };
        let big = num > 0.66 * den;
        (zn[l], zd[l], off[l]) = if big {
            (num - den, num + den, FRAC_PI_4)
        } else {
            (num, den, 0.0)
        };
    }
    let q = div::<FAST>(L(zn), L(zd));
    let mut z = [0.0; LANES];
    for l in 0..LANES {
        z[l] = if zd[l] > 0.0 { q.0[l] } else { 0.0 };
    }
    let z = L(z);
    let z2 = z * z;
    let (p, q) = if FAST {
        atan_rational_fma(z2)
    } else {
        atan_rational(z2)
    };
    let r = L(off) + z + div::<FAST>(z * z2 * p, q);
    let mut out = [0.0; LANES];
    for l in 0..LANES {
        let ax = x.0[l].abs();
        let r = if y.0[l] > ax {
            FRAC_PI_2 - r.0[l]
        } else {
            r.0[l]
        };
        out[l] = if x.0[l] < 0.0 { PI - r } else { r };
    }
    L(out)
}

/// Cephes' coefficients of `P₄` (see [`atan_rational`]).
const ATAN_P: [f64; 5] = [
    -8.750_608_600_031_904_122_785e-1,
    -1.615_753_718_733_365_076_637e1,
    -7.500_855_792_314_704_667_340e1,
    -1.228_866_684_490_136_173_410e2,
    -6.485_021_904_942_025_371_773e1,
];
/// Cephes' coefficients of the monic `Q₅` (see [`atan_rational`]).
const ATAN_Q: [f64; 5] = [
    2.485_846_490_142_306_297_962e1,
    1.650_270_098_316_988_542_046e2,
    4.328_810_604_912_902_668_951e2,
    4.853_903_996_359_136_964_868e2,
    1.945_506_571_482_613_964_425e2,
];

/// Cephes' `P₄(z²)` and `Q₅(z²)` of `atan z ≈ z + z³ P/Q` (see
/// [`atan2_nonneg`]).
#[inline(always)]
fn atan_rational<T: Real>(z2: T) -> (T, T) {
    const P: [f64; 5] = ATAN_P;
    const Q: [f64; 5] = ATAN_Q;
    let c = T::splat;
    let p = (((c(P[0]) * z2 + c(P[1])) * z2 + c(P[2])) * z2 + c(P[3])) * z2 + c(P[4]);
    let q = ((((z2 + c(Q[0])) * z2 + c(Q[1])) * z2 + c(Q[2])) * z2 + c(Q[3])) * z2 + c(Q[4]);
    (p, q)
}

/// [`atan_rational`] with fused multiply-adds (the AVX-512 path).
#[inline(always)]
fn atan_rational_fma(z2: L) -> (L, L) {
    const P: [f64; 5] = ATAN_P;
    const Q: [f64; 5] = ATAN_Q;
    let mut p = [0.0; LANES];
    let mut q = [0.0; LANES];
    for l in 0..LANES {
        let z = z2.0[l];
        let mut a = P[0];
        for &c in &P[1..] {
            a = a.mul_add(z, c);
        }
        p[l] = a;
        let mut b = z + Q[0];
        for &c in &Q[1..] {
            b = b.mul_add(z, c);
        }
        q[l] = b;
    }
    (L(p), L(q))
}

/// The AVX-512 path's square roots and divisions from the hardware
/// estimates plus Newton steps (FMA): the divider unit (about 16 cycles per
/// 8-lane `vdivpd`/`vsqrtpd`) was the kernel's bottleneck, four of them per
/// cage edge.
#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::{L, LANES};
    use std::arch::x86_64::*;

    #[inline]
    #[target_feature(enable = "avx512f")]
    fn load(x: L) -> __m512d {
        // SAFETY: `x.0` holds `LANES` = 8 values.
        unsafe { _mm512_loadu_pd(x.0.as_ptr()) }
    }

    #[inline]
    #[target_feature(enable = "avx512f")]
    fn store(v: __m512d) -> L {
        let mut out = [0.0; LANES];
        // SAFETY: `out` holds `LANES` = 8 values.
        unsafe { _mm512_storeu_pd(out.as_mut_ptr(), v) };
        L(out)
    }

    /// See [`super::sqrt_and_inverse`].
    #[inline]
    #[target_feature(enable = "avx512f")]
    pub(super) fn sqrt_and_inverse(x: L) -> (L, L) {
        let x = load(x);
        let half = _mm512_set1_pd(0.5);
        let y = _mm512_rsqrt14_pd(x);
        let mut g = _mm512_mul_pd(x, y);
        let mut h = _mm512_mul_pd(half, y);
        for _ in 0..2 {
            let r = _mm512_fnmadd_pd(g, h, half);
            g = _mm512_fmadd_pd(g, r, g);
            h = _mm512_fmadd_pd(h, r, h);
        }
        let res = _mm512_fnmadd_pd(g, g, x);
        g = _mm512_fmadd_pd(res, h, g);
        // √0 = 0 (the estimate of 1/√0 is ∞, and 0·∞ is NaN).
        let pos = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(x, _mm512_setzero_pd());
        g = _mm512_maskz_mov_pd(pos, g);
        (store(g), store(_mm512_add_pd(h, h)))
    }

    /// See [`super::sqrt_lanes`].
    #[inline]
    #[target_feature(enable = "avx512f")]
    pub(super) fn sqrt(x: L) -> L {
        let x = load(x);
        let half = _mm512_set1_pd(0.5);
        let y = _mm512_rsqrt14_pd(x);
        let g = _mm512_mul_pd(x, y);
        let h = _mm512_mul_pd(half, y);
        let r = _mm512_fnmadd_pd(g, h, half);
        let g = _mm512_fmadd_pd(g, r, g);
        let h = _mm512_fmadd_pd(h, r, h);
        let res = _mm512_fnmadd_pd(g, g, x);
        let g = _mm512_fmadd_pd(res, h, g);
        let pos = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(x, _mm512_setzero_pd());
        store(_mm512_maskz_mov_pd(pos, g))
    }

    /// `1/b` after `STEPS` Newton steps (each squares the relative error,
    /// 2⁻¹⁴ for the estimate).
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn reciprocal<const STEPS: usize>(b: __m512d) -> __m512d {
        let one = _mm512_set1_pd(1.0);
        let mut r = _mm512_rcp14_pd(b);
        for _ in 0..STEPS {
            let e = _mm512_fnmadd_pd(b, r, one);
            r = _mm512_fmadd_pd(r, e, r);
        }
        r
    }

    /// See [`super::recip`].
    #[inline]
    #[target_feature(enable = "avx512f")]
    pub(super) fn recip(b: L) -> L {
        store(reciprocal::<2>(load(b)))
    }

    /// See [`super::div`].
    #[inline]
    #[target_feature(enable = "avx512f")]
    pub(super) fn div(a: L, b: L) -> L {
        let (a, b) = (load(a), load(b));
        let r = reciprocal::<1>(b);
        let q = _mm512_mul_pd(a, r);
        let res = _mm512_fnmadd_pd(b, q, a);
        store(_mm512_fmadd_pd(res, r, q))
    }
}

/// Per-cage data shared by every point, as flat arrays.
struct Prepared {
    px: Vec<f64>,
    py: Vec<f64>,
    pz: Vec<f64>,
    /// Endpoints of each cage edge.
    ea: Vec<u32>,
    eb: Vec<u32>,
    /// Corners of each face and the edge (arc) opposite each corner.
    tri: Vec<[u32; 3]>,
    arc: Vec<[u32; 3]>,
    eps_vertex: f64,
}

impl Prepared {
    fn new(cage: &Cage) -> Self {
        let tris = cage.triangles();
        let mut edges: Vec<(u32, u32)> = tris
            .iter()
            .flat_map(|t| (0..3).map(move |k| (t[k].min(t[(k + 1) % 3]), t[k].max(t[(k + 1) % 3]))))
            .collect();
        edges.sort_unstable();
        edges.dedup();
        // Every face edge is in `edges` by construction.
        let edge_of = |a: u32, b: u32| {
            edges
                .binary_search(&(a.min(b), a.max(b)))
                .expect("edge of a face") as u32
        };
        let arc = tris
            .iter()
            .map(|t| {
                [
                    edge_of(t[1], t[2]),
                    edge_of(t[2], t[0]),
                    edge_of(t[0], t[1]),
                ]
            })
            .collect();
        let pos = cage.positions();
        Prepared {
            px: pos.iter().map(|p| p[0]).collect(),
            py: pos.iter().map(|p| p[1]).collect(),
            pz: pos.iter().map(|p| p[2]).collect(),
            ea: edges.iter().map(|e| e.0).collect(),
            eb: edges.iter().map(|e| e.1).collect(),
            tri: tris.to_vec(),
            arc,
            eps_vertex: 1e-12 * cagecap_geom::geometry::bounding_box_diagonal(pos),
        }
    }
}

/// Per-thread buffers of [`mvc_point`].
struct Scratch {
    ux: Vec<f64>,
    uy: Vec<f64>,
    uz: Vec<f64>,
    d: Vec<f64>,
    inv_d: Vec<f64>,
    sn: Vec<f64>,
    hs: Vec<f64>,
    hc: Vec<f64>,
    th: Vec<f64>,
    /// Per face, the rounding bound of [`face_terms`] (negative for a face
    /// that contributes nothing).
    bound: Vec<f64>,
}

impl Scratch {
    fn new(m: usize, ne: usize, nf: usize) -> Self {
        Scratch {
            ux: vec![0.0; m],
            uy: vec![0.0; m],
            uz: vec![0.0; m],
            d: vec![0.0; m],
            inv_d: vec![0.0; m],
            sn: vec![0.0; ne],
            hs: vec![0.0; ne],
            hc: vec![0.0; ne],
            th: vec![0.0; ne],
            bound: vec![0.0; nf],
        }
    }
}

/// `atan2(y, x)` for `y ≥ 0` (the result is in `[0, π]`), to within a few
/// ulp: reduction to `atan(z)` with `z ∈ [−0.21, 0.66]`, then Cephes' rational
/// minimax approximation of `atan` (Moshier 1989, `atan.c`: `P₄/Q₅` in
/// `z²`, relative error below 2e-16 on `|z| ≤ 0.66`). Branch-free apart
/// from selects, so the edge loop vectorizes.
#[inline(always)]
pub(crate) fn atan2_nonneg(y: f64, x: f64) -> f64 {
    use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};
    let ax = x.abs();
    let (num, den) = if y > ax { (ax, y) } else { (y, ax) };
    // a = num / den ∈ [0, 1]; above 0.66 (Cephes' threshold) use
    // atan a = π/4 + atan((a − 1)/(a + 1)).
    let big = num > 0.66 * den;
    let (zn, zd, off) = if big {
        (num - den, num + den, FRAC_PI_4)
    } else {
        (num, den, 0.0)
    };
    let z = if zd > 0.0 { zn / zd } else { 0.0 };
    let z2 = z * z;
    let (p, q) = atan_rational(z2);
    let r = off + z + z * z2 * p / q;
    let r = if y > ax { FRAC_PI_2 - r } else { r };
    if x < 0.0 { PI - r } else { r }
}

/// The arc between unit vectors `a` and `b` as `[sin θ/2, cos θ/2, θ, sin θ]`,
/// from `‖a − b‖/2` and `‖a + b‖/2`: accurate for every `θ ∈ [0, π]`, and the
/// half-angles feed [`angle_cosine_numerators`] without cancellation.
#[inline(always)]
fn arc(ax: f64, ay: f64, az: f64, bx: f64, by: f64, bz: f64) -> [f64; 4] {
    let (dx, dy, dz) = (ax - bx, ay - by, az - bz);
    let (sx, sy, sz) = (ax + bx, ay + by, az + bz);
    let hs = 0.5 * (dx * dx + dy * dy + dz * dz).sqrt();
    let hc = 0.5 * (sx * sx + sy * sy + sz * sz).sqrt();
    [hs, hc, 2.0 * atan2_nonneg(hs, hc), 2.0 * hs * hc]
}

/// `c_k · sin θ_{k+1} sin θ_{k−1}` for the cosines `c_k` of a spherical
/// triangle's angles, by Ju et al.'s half-perimeter form
/// `c_k = 2 sin h sin(h − θ_k) / (sin θ_{k+1} sin θ_{k−1}) − 1`,
/// `h = (θ₀+θ₁+θ₂)/2`, with `sin h` and `sin(h − θ_k)` expanded from the
/// half-angles' sines `hs` and cosines `hc`. The spherical law of cosines
/// (`cos θ_k − cos θ_{k+1} cos θ_{k−1}`) loses `1/θ²` of its precision on
/// small (far) faces: it cost up to 6e-5·diag of linear precision on
/// horse-gallop in its 141-vertex cage; this form keeps 1e-13.
#[inline(always)]
fn angle_cosine_numerators<T: Real>(hs: [T; 3], hc: [T; 3], sn: [T; 3]) -> [T; 3] {
    let mut out = [T::splat(0.0); 3];
    // sin h = sin(a₀ + a₁ + a₂), a_k = θ_k / 2.
    let s01 = hs[0] * hc[1] + hc[0] * hs[1];
    let c01 = hc[0] * hc[1] - hs[0] * hs[1];
    let sin_h = s01 * hc[2] + c01 * hs[2];
    for k in 0..3 {
        let (kp, km) = ((k + 1) % 3, (k + 2) % 3);
        // sin(h − θ_k) = sin((a_{k+1} + a_{k−1}) − a_k).
        let s = hs[kp] * hc[km] + hc[kp] * hs[km];
        let c = hc[kp] * hc[km] - hs[kp] * hs[km];
        let sin_hk = s * hc[k] - c * hs[k];
        out[k] = T::splat(2.0) * sin_h * sin_hk - sn[kp] * sn[km];
    }
    out
}

/// The face numerators `θ_k − c_{k+1} θ_{k−1} − c_{k−1} θ_{k+1}` of
/// [`mean_value_coordinates`], without cancellation where the face is seen
/// nearly edge-on from outside it (the spherical triangle degenerates to an
/// arc: one angle tends to π, two to 0, and every numerator vanishes like
/// the square of the point's distance to the face's plane while its terms
/// stay of the order of θ).
///
/// With `h = Σθ/2`, `S₀ = sin h`, `S_j = sin(h − θ_j)`, the half-angle
/// formulas give `1 + c_k = 2 S₀ S_k / (sin θ_{k+1} sin θ_{k−1})` and
/// `1 − c_k = 2 S_{k+1} S_{k−1} / (sin θ_{k+1} sin θ_{k−1})`, each accurate
/// to a few ulp relative once the `S` are. Writing `c_j = σ_j (1 − τ_j)`
/// with `σ_j = sign c_j` and `τ_j = 1 − |c_j|` taken from the formula that
/// does not cancel, the numerator is
/// `θ_k − σ_{k+1} θ_{k−1} − σ_{k−1} θ_{k+1} + σ_{k+1} τ_{k+1} θ_{k−1} +
/// σ_{k−1} τ_{k−1} θ_{k+1}`, whose leading part is `±2(h − θ_j)` or `2h`
/// and is evaluated as such. The smallest `S_j` (the one that loses its
/// digits in the half-angle expansion when the triangle is thin) is taken
/// instead from the spherical Heron identity `D² = 4 sin h Π_j sin(h − θ_j)`
/// with `D = det[u₀ u₁ u₂]` (the sine of the spherical triangle).
fn robust_numerators(hs: [f64; 3], hc: [f64; 3], th: [f64; 3], sn: [f64; 3], det: f64) -> [f64; 3] {
    // sin and cos of h = a₀ + a₁ + a₂, a_k = θ_k / 2.
    let s01 = hs[0] * hc[1] + hc[0] * hs[1];
    let c01 = hc[0] * hc[1] - hs[0] * hs[1];
    let sin_h = s01 * hc[2] + c01 * hs[2];
    // sin and cos of h − θ_k = (a_{k+1} + a_{k−1}) − a_k.
    let mut sg = [0.0; 3];
    let mut cg = [0.0; 3];
    for k in 0..3 {
        let (kp, km) = ((k + 1) % 3, (k + 2) % 3);
        let s = hs[kp] * hc[km] + hc[kp] * hs[km];
        let c = hc[kp] * hc[km] - hs[kp] * hs[km];
        sg[k] = (s * hc[k] - c * hs[k]).max(0.0);
        cg[k] = c * hc[k] + s * hs[k];
    }
    // The smallest S_j, from the identity, where its neighbours carry it.
    let j = (0..3).min_by(|&a, &b| sg[a].total_cmp(&sg[b])).unwrap_or(0);
    let rest = 4.0 * sin_h * sg[(j + 1) % 3] * sg[(j + 2) % 3];
    if sg[j] < 0.5 && rest > 0.0 {
        sg[j] = (det * det / rest).min(1.0);
    }
    let g = |k: usize| atan2_nonneg(sg[k], cg[k]);
    let mut sigma = [0.0; 3];
    let mut tau = [0.0; 3];
    for k in 0..3 {
        let (kp, km) = ((k + 1) % 3, (k + 2) % 3);
        let q = 2.0 / (sn[kp] * sn[km]);
        let one_plus = q * sin_h * sg[k];
        let one_minus = q * sg[kp] * sg[km];
        if one_plus >= one_minus {
            sigma[k] = 1.0;
            tau[k] = one_minus;
        } else {
            sigma[k] = -1.0;
            tau[k] = one_plus;
        }
    }
    let mut out = [0.0; 3];
    for k in 0..3 {
        let (kp, km) = ((k + 1) % 3, (k + 2) % 3);
        let lead = match (sigma[kp] > 0.0, sigma[km] > 0.0) {
            (true, true) => -2.0 * g(k),
            (false, true) => 2.0 * g(kp),
            (true, false) => 2.0 * g(km),
            (false, false) => th[0] + th[1] + th[2],
        };
        out[k] = lead + sigma[kp] * tau[kp] * th[km] + sigma[km] * tau[km] * th[kp];
    }
    out
}

/// Mean value coordinates of one point into `row` (see
/// [`mean_value_coordinates`]): the points [`mvc_lanes`] leaves (near a
/// cage vertex, on a face's plane, vanishing arcs). Faces go through
/// [`face_terms`] and, when the rounding bound exceeds what `1e-12·diag`
/// allows, those carrying it through [`robust_correction`], as in the lanes.
fn mvc_point(prep: &Prepared, x: DVec3, s: &mut Scratch, row: &mut [f64]) {
    let m = prep.px.len();
    let mut nearest = (f64::INFINITY, 0usize);
    for j in 0..m {
        let (dx, dy, dz) = (prep.px[j] - x.x, prep.py[j] - x.y, prep.pz[j] - x.z);
        let dj = (dx * dx + dy * dy + dz * dz).sqrt();
        if dj < nearest.0 {
            nearest = (dj, j);
        }
        s.d[j] = dj;
        let inv = 1.0 / dj;
        s.inv_d[j] = inv;
        s.ux[j] = dx * inv;
        s.uy[j] = dy * inv;
        s.uz[j] = dz * inv;
    }
    if nearest.0 < prep.eps_vertex {
        row.fill(0.0);
        row[nearest.1] = 1.0;
        return;
    }
    for e in 0..prep.ea.len() {
        let (a, b) = (prep.ea[e] as usize, prep.eb[e] as usize);
        let [hs, hc, th, sn] = arc(s.ux[a], s.uy[a], s.uz[a], s.ux[b], s.uy[b], s.uz[b]);
        s.hs[e] = hs;
        s.hc[e] = hc;
        s.th[e] = th;
        s.sn[e] = sn;
    }
    row.fill(0.0);
    let mut total = 0.0;
    for f in 0..prep.tri.len() {
        let (t, fa) = (prep.tri[f], prep.arc[f]);
        let i = [t[0] as usize, t[1] as usize, t[2] as usize];
        let e = [fa[0] as usize, fa[1] as usize, fa[2] as usize];
        // Arc opposite vertex k: between u_{k+1} and u_{k-1}.
        let sn = [s.sn[e[0]], s.sn[e[1]], s.sn[e[2]]];
        let hs = [s.hs[e[0]], s.hs[e[1]], s.hs[e[2]]];
        let hc = [s.hc[e[0]], s.hc[e[1]], s.hc[e[2]]];
        let th = [s.th[e[0]], s.th[e[1]], s.th[e[2]]];
        let ux = [s.ux[i[0]], s.ux[i[1]], s.ux[i[2]]];
        let uy = [s.uy[i[0]], s.uy[i[1]], s.uy[i[2]]];
        let uz = [s.uz[i[0]], s.uz[i[1]], s.uz[i[2]]];
        let det = determinant(ux, uy, uz);
        s.bound[f] = -1.0;
        if det.abs() < 1e-14 {
            let h = 0.5 * (th[0] + th[1] + th[2]);
            if PI - h < 1e-7 {
                // x lies on this face: barycentric coordinates.
                row.fill(0.0);
                let b = [
                    sn[0] * s.d[i[2]] * s.d[i[1]],
                    sn[1] * s.d[i[0]] * s.d[i[2]],
                    sn[2] * s.d[i[1]] * s.d[i[0]],
                ];
                let sum = b[0] + b[1] + b[2];
                for k in 0..3 {
                    row[i[k]] = b[k] / sum;
                }
                return;
            }
            // In the face's plane, outside it: no contribution.
            continue;
        }
        let pp = sn[0] * sn[1] * sn[2];
        if pp <= 1e-300 {
            continue;
        }
        let (terms, bound) = face_terms(sn, hs, hc, th, pp, 1.0 / (pp * det));
        s.bound[f] = bound;
        total += bound;
        for k in 0..3 {
            row[i[k]] += terms[k] * s.inv_d[i[k]];
        }
    }
    let sum: f64 = row.iter().sum();
    let allowance = prep.eps_vertex * sum.abs() / (4.0 * f64::EPSILON);
    if total > allowance {
        let per_face = allowance / prep.tri.len() as f64;
        for f in 0..prep.tri.len() {
            if s.bound[f] > per_face {
                let (t, fa) = (prep.tri[f], prep.arc[f]);
                let i = [t[0] as usize, t[1] as usize, t[2] as usize];
                let e = [fa[0] as usize, fa[1] as usize, fa[2] as usize];
                let delta = robust_correction(
                    [s.sn[e[0]], s.sn[e[1]], s.sn[e[2]]],
                    [s.hs[e[0]], s.hs[e[1]], s.hs[e[2]]],
                    [s.hc[e[0]], s.hc[e[1]], s.hc[e[2]]],
                    [s.th[e[0]], s.th[e[1]], s.th[e[2]]],
                    [s.ux[i[0]], s.ux[i[1]], s.ux[i[2]]],
                    [s.uy[i[0]], s.uy[i[1]], s.uy[i[2]]],
                    [s.uz[i[0]], s.uz[i[1]], s.uz[i[2]]],
                );
                for k in 0..3 {
                    row[i[k]] += delta[k] * s.inv_d[i[k]];
                }
            }
        }
    }
    let sum: f64 = row.iter().sum();
    if sum != 0.0 && sum.is_finite() {
        let inv = 1.0 / sum;
        for w in row.iter_mut() {
            *w *= inv;
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::cage::tests::box_cage;
    use cagecap_geom::TriMesh;

    fn check_row(cage: &Cage, w: &[f64], x: [f64; 3], tol: f64) {
        let s: f64 = w.iter().sum();
        assert!((s - 1.0).abs() < 1e-12, "sum {s} at {x:?}");
        let mut p = DVec3::ZERO;
        for (j, &wj) in w.iter().enumerate() {
            p += v3(cage.positions()[j]) * wj;
        }
        assert!((p - v3(x)).length() < tol, "reproduced {p:?} for {x:?}");
    }

    #[test]
    fn vertices_faces_edges_and_near_points() {
        let (cage, _) = Cage::new(box_cage([-1.0; 3], [1.0; 3])).unwrap();
        let mut pts = vec![
            [1.0, 1.0, 1.0],  // vertex
            [0.3, -0.2, 1.0], // face interior
            [1.0, 0.4, 1.0],  // edge
            [0.0, 0.0, 1.0],  // on a diagonal of a face (shared by two triangles)
            [3.0, 0.5, -2.0], // outside
        ];
        for e in [1e-3, 1e-6, 1e-9, 1e-12, 1e-15] {
            pts.push([0.3, -0.2, 1.0 - e]);
            pts.push([1.0 - e, 0.4, 1.0 - e]);
            pts.push([1.0 - e, 1.0 - e, 1.0 - e]);
            pts.push([0.3, -0.2, 1.0 + e]);
            pts.push([1.0 + e, 0.4, 1.0 + e]);
        }
        let w = mean_value_coordinates(&cage, &pts);
        for (i, &x) in pts.iter().enumerate() {
            check_row(&cage, w.row(i), x, 1e-9 * 12f64.sqrt());
            assert!(w.row(i).iter().all(|v| v.is_finite()));
        }
        assert_eq!(w.row(0)[7], 1.0);
        // On a face the weights are the face's barycentric coordinates: only
        // its corners are non-zero.
        assert_eq!(w.row(1).iter().filter(|&&v| v != 0.0).count(), 3);
    }

    /// Points approaching the plane of a face from outside the cage (and
    /// from inside a non-convex one): the face is seen edge-on and its
    /// numerators vanish quadratically. The plain formula lost 5e-8·diag
    /// here (a proptest case); the robust numerators stay below 1e-10·diag
    /// (2.4e-11 measured at worst, 3.7 cage lengths away).
    #[test]
    fn near_edge_on_faces_keep_linear_precision() {
        let (cage, _) = Cage::new(box_cage([-1.0, -0.1, -0.1], [1.0, 0.1, 0.1])).unwrap();
        let (lp, _) = Cage::new(l_prism()).unwrap();
        for (c, scale) in [(&cage, 2.0f64), (&lp, 3.0)] {
            let diag = cagecap_geom::geometry::bounding_box_diagonal(c.positions());
            let mut pts = Vec::new();
            for p in c.positions() {
                for q in c.positions() {
                    // Along the line through two cage vertices, beyond them,
                    // then nudged off it: inside every face plane containing both.
                    for t in [1.3, 2.0, 3.7] {
                        for e in [0.0, 1e-15, 1e-12, 1e-9, 1e-7, 1e-5, 1e-3] {
                            let x = [
                                p[0] + t * (q[0] - p[0]) + e,
                                p[1] + t * (q[1] - p[1]) - 0.7 * e,
                                p[2] + t * (q[2] - p[2]) + 0.3 * e,
                            ];
                            if x.iter().all(|v| v.is_finite() && v.abs() < scale * 10.0) {
                                pts.push(x);
                            }
                        }
                    }
                }
            }
            let w = mean_value_coordinates(c, &pts);
            for (i, &x) in pts.iter().enumerate() {
                check_row(c, w.row(i), x, 1e-10 * diag);
            }
        }
    }

    #[test]
    fn fast_atan2_matches_libm() {
        // Every octant, both signs of x, the reduction thresholds and zeros.
        let mut worst = 0.0f64;
        for i in 0..=20_000 {
            let a = std::f64::consts::PI * i as f64 / 20_000.0;
            for r in [1e-300, 1e-12, 0.37, 1.0, 3.0e7] {
                let (y, x) = (r * a.sin().abs(), r * a.cos());
                let e = (atan2_nonneg(y, x) - y.atan2(x)).abs();
                worst = worst.max(e);
            }
        }
        for (y, x) in [
            (0.0, 0.0),
            (0.0, 1.0),
            (0.0, -1.0),
            (1.0, 0.0),
            (0.66, 1.0),
            (1.0, 0.66),
        ] {
            worst = worst.max((atan2_nonneg(y, x) - f64::atan2(y, x)).abs());
        }
        assert!(worst < 2e-15, "worst error {worst:e}");
    }

    /// The lane helpers of the AVX-512 path (hardware estimates refined by
    /// Newton steps) against libm, where the CPU has AVX-512: square roots,
    /// their inverses and quotients within 2 ulp, the lanes' `atan2` within
    /// 2e-15 like the scalar one. Elsewhere the exact path is checked.
    #[test]
    fn lane_helpers_match_libm() {
        fn run<const FAST: bool>() {
            let mut worst = [0.0f64; 4];
            for i in 0..4000 {
                let t = i as f64 / 4000.0;
                let x = L(std::array::from_fn(|l| {
                    (t + l as f64 * 0.37).fract() * 10f64.powi(l as i32 - 4)
                }));
                let y = L(std::array::from_fn(|l| {
                    0.1 + (t * 7.0 + l as f64 * 0.11).fract()
                }));
                let (r, inv) = sqrt_and_inverse::<FAST>(x);
                let r1 = sqrt_lanes::<FAST>(x);
                let q = div::<FAST>(y, x);
                let rc = recip::<FAST>(y);
                for l in 0..LANES {
                    let rel = |a: f64, b: f64| {
                        if b == 0.0 {
                            a.abs()
                        } else {
                            (a / b - 1.0).abs()
                        }
                    };
                    let e = x.0[l].sqrt();
                    worst[0] = worst[0].max(rel(r.0[l], e)).max(rel(r1.0[l], e));
                    if x.0[l] > 0.0 {
                        worst[1] = worst[1].max(rel(inv.0[l], 1.0 / e));
                        worst[2] = worst[2].max(rel(q.0[l], y.0[l] / x.0[l]));
                    }
                    worst[2] = worst[2].max(rel(rc.0[l], 1.0 / y.0[l]));
                }
                let a = L(std::array::from_fn(|l| {
                    std::f64::consts::PI * (t + l as f64 / 8.0).fract()
                }));
                let (sy, sx) = (L(a.0.map(|v| v.sin().abs())), L(a.0.map(f64::cos)));
                let at = atan2_lanes::<FAST>(sy, sx);
                for l in 0..LANES {
                    worst[3] = worst[3].max((at.0[l] - sy.0[l].atan2(sx.0[l])).abs());
                }
            }
            let ulp = f64::EPSILON;
            assert!(
                worst[0] <= 2.0 * ulp && worst[1] <= 2.0 * ulp,
                "sqrt {worst:?}"
            );
            assert!(worst[2] <= 2.0 * ulp, "division {worst:?}");
            assert!(worst[3] < 2e-15, "atan2 {worst:?}");
            let (z, _) = sqrt_and_inverse::<FAST>(L::splat(0.0));
            assert!(z.0.iter().all(|&v| v == 0.0));
            assert!(
                sqrt_lanes::<FAST>(L::splat(0.0))
                    .0
                    .iter()
                    .all(|&v| v == 0.0)
            );
        }
        run::<false>();
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx512f") {
            run::<true>();
        }
    }

    #[test]
    fn interior_of_convex_cage_is_positive() {
        let (cage, _) = Cage::new(box_cage([0.0; 3], [1.0, 2.0, 0.5])).unwrap();
        let pts: Vec<[f64; 3]> = (0..200)
            .map(|i| {
                let t = i as f64 / 200.0;
                [
                    0.05 + 0.9 * t,
                    0.1 + 1.8 * (t * 7.0).fract(),
                    0.02 + 0.46 * (t * 13.0).fract(),
                ]
            })
            .collect();
        let w = mean_value_coordinates(&cage, &pts);
        for (i, &x) in pts.iter().enumerate() {
            check_row(&cage, w.row(i), x, 1e-12);
            assert!(w.row(i).iter().all(|&v| v > 0.0));
        }
    }

    #[test]
    fn nonconvex_cage_reproduces_points() {
        // An L-shaped prism (non-convex), triangulated as a closed mesh.
        let (cage, _) = Cage::new(l_prism()).unwrap();
        let pts = [
            [0.5, 0.5, 0.5],
            [1.5, 0.5, 0.2],
            [0.5, 1.5, 0.9],
            [1.5, 1.5, 0.5],
            [-1.0, 4.0, 2.0],
        ];
        let w = mean_value_coordinates(&cage, &pts);
        for (i, &x) in pts.iter().enumerate() {
            check_row(&cage, w.row(i), x, 1e-9 * 3f64.sqrt());
        }
    }

    /// [`cagecap_testkit::shapes::l_prism`] as a mesh.
    pub(crate) fn l_prism() -> TriMesh {
        let (p, f) = cagecap_testkit::shapes::l_prism();
        TriMesh::new(p, f).unwrap()
    }
}
