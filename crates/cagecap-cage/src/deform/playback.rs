//! Playback kernels: blocks `b0..b1` of a [`super::PlaybackWeights`] layout
//! times the centred cage, one row per lane. The portable, AVX2 and AVX-512
//! versions perform, lane by lane, the same fused multiply-adds in the same
//! order (columns ascending, then the finish `fma(acc, s, σ o)`), so they
//! give the same bits.

use super::{FRAME_GROUP, Finish, FinishFrames, LANES32, Stored};

/// Dense blocks `b0..b1`: `acc_l ← fma(w_lj, c_j, acc_l)` over `j` in order,
/// one lane per row.
///
/// # Safety
/// As [`super::PlaybackWeights::blocks`].
pub(super) unsafe fn dense_portable<E: Stored>(
    w: &[E],
    m: usize,
    c: [&[f32]; 3],
    b0: usize,
    b1: usize,
    fin: &Finish,
) {
    for b in b0..b1 {
        let wb = &w[b * m * LANES32..(b + 1) * m * LANES32];
        let mut acc = [[0.0f32; LANES32]; 3];
        for j in 0..m {
            let wj = &wb[j * LANES32..(j + 1) * LANES32];
            for d in 0..3 {
                for l in 0..LANES32 {
                    acc[d][l] = wj[l].value().mul_add(c[d][j], acc[d][l]);
                }
            }
        }
        // SAFETY: the caller owns block b.
        unsafe { fin.store(b, acc) };
    }
}

/// Sparse blocks `b0..b1`: `acc_l ← fma(w_le, c_{col_e}, acc_l)` over the
/// block's stored columns `e` in order.
///
/// # Safety
/// As [`super::PlaybackWeights::blocks`].
pub(super) unsafe fn sparse_portable(
    start: &[usize],
    cols: &[u32],
    w: &[f32],
    c: [&[f32]; 3],
    b0: usize,
    b1: usize,
    fin: &Finish,
) {
    for b in b0..b1 {
        let mut acc = [[0.0f32; LANES32]; 3];
        for e in start[b]..start[b + 1] {
            let j = cols[e] as usize;
            let we = &w[e * LANES32..(e + 1) * LANES32];
            for d in 0..3 {
                let cj = c[d][j];
                for l in 0..LANES32 {
                    acc[d][l] = we[l].mul_add(cj, acc[d][l]);
                }
            }
        }
        // SAFETY: the caller owns block b.
        unsafe { fin.store(b, acc) };
    }
}

/// Dense blocks `b0..b1` of every frame: for each block and each frame
/// group, `acc_{t,l} ← fma(w_lj, c_{t,j}, acc_{t,l})` over `j` in order
/// (`packed` as built by [`super::PlaybackWeights::deform_frames`]).
///
/// # Safety
/// As [`super::PlaybackWeights::deform_frames`]'s tasks: no other thread
/// writes rows of blocks `b0..b1`.
pub(super) unsafe fn frames_portable<E: Stored>(
    w: &[E],
    m: usize,
    packed: &[f32],
    b0: usize,
    b1: usize,
    fin: &FinishFrames,
) {
    let frames = fin.origins.len();
    for b in b0..b1 {
        let wb = &w[b * m * LANES32..(b + 1) * m * LANES32];
        for f in 0..frames {
            let (g, t) = (f / FRAME_GROUP, f % FRAME_GROUP);
            let cg = &packed[g * m * FRAME_GROUP * 3..(g + 1) * m * FRAME_GROUP * 3];
            let mut acc = [[0.0f32; LANES32]; 3];
            for j in 0..m {
                let wj = &wb[j * LANES32..(j + 1) * LANES32];
                let c = &cg[(j * FRAME_GROUP + t) * 3..(j * FRAME_GROUP + t) * 3 + 3];
                for d in 0..3 {
                    for l in 0..LANES32 {
                        acc[d][l] = wj[l].value().mul_add(c[d], acc[d][l]);
                    }
                }
            }
            // SAFETY: the caller owns block b.
            unsafe { fin.store(b, f, acc) };
        }
    }
}

#[cfg(target_arch = "x86_64")]
pub(super) use x86::{
    dense_avx2, dense_avx512, frames_avx2, frames_avx512, sparse_avx2, sparse_avx512,
};

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{FRAME_GROUP, Finish, FinishFrames, LANES32};
    use std::arch::x86_64::*;

    /// Stored weights as `f32` lanes: 16 (AVX-512) or 8 (AVX2) at a time.
    pub(in super::super) trait Load: Copy {
        /// # Safety
        /// `p` points at 16 readable values; AVX-512F available.
        unsafe fn load16(p: *const Self) -> __m512;
        /// # Safety
        /// `p` points at 8 readable values; AVX2 available.
        unsafe fn load8(p: *const Self) -> __m256;
    }
    impl Load for f32 {
        #[inline(always)]
        unsafe fn load16(p: *const f32) -> __m512 {
            // SAFETY: the caller's contract.
            unsafe { _mm512_loadu_ps(p) }
        }
        #[inline(always)]
        unsafe fn load8(p: *const f32) -> __m256 {
            // SAFETY: the caller's contract.
            unsafe { _mm256_loadu_ps(p) }
        }
    }
    impl Load for i16 {
        #[inline(always)]
        unsafe fn load16(p: *const i16) -> __m512 {
            // SAFETY: the caller's contract (32 bytes readable).
            unsafe {
                _mm512_cvtepi32_ps(_mm512_cvtepi16_epi32(_mm256_loadu_si256(
                    p as *const __m256i,
                )))
            }
        }
        #[inline(always)]
        unsafe fn load8(p: *const i16) -> __m256 {
            // SAFETY: the caller's contract (16 bytes readable).
            unsafe {
                _mm256_cvtepi32_ps(_mm256_cvtepi16_epi32(_mm_loadu_si128(p as *const __m128i)))
            }
        }
    }

    /// `v = fma(acc, s, σ·o)` for block `b`, stored (masked for the last
    /// block's missing rows).
    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn store16(fin: &Finish, b: usize, acc: [__m512; 3]) {
        let r0 = b * LANES32;
        let n = (fin.rows - r0).min(LANES32);
        let mask: __mmask16 = if n == LANES32 { !0 } else { (1u16 << n) - 1 };
        // SAFETY: scale and sums hold whole blocks; rows < fin.rows of
        // block b are the caller's.
        unsafe {
            let s = _mm512_loadu_ps(fin.scale.as_ptr().add(r0));
            let sg = _mm512_loadu_ps(fin.sums.as_ptr().add(r0));
            for d in 0..3 {
                let v =
                    _mm512_fmadd_ps(acc[d], s, _mm512_mul_ps(sg, _mm512_set1_ps(fin.origin[d])));
                _mm512_mask_storeu_ps(fin.out.0[d].add(r0), mask, v);
            }
        }
    }

    /// [`store16`] for two 8-lane halves.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn store8x2(fin: &Finish, b: usize, acc: [[__m256; 2]; 3]) {
        let r0 = b * LANES32;
        let n = (fin.rows - r0).min(LANES32);
        // SAFETY: scale and sums hold whole blocks; rows < fin.rows of
        // block b are the caller's.
        unsafe {
            for h in 0..2 {
                let s = _mm256_loadu_ps(fin.scale.as_ptr().add(r0 + 8 * h));
                let sg = _mm256_loadu_ps(fin.sums.as_ptr().add(r0 + 8 * h));
                for d in 0..3 {
                    let v = _mm256_fmadd_ps(
                        acc[d][h],
                        s,
                        _mm256_mul_ps(sg, _mm256_set1_ps(fin.origin[d])),
                    );
                    let dst = fin.out.0[d].add(r0 + 8 * h);
                    if n == LANES32 {
                        _mm256_storeu_ps(dst, v);
                    } else {
                        let mut t = [0.0f32; 8];
                        _mm256_storeu_ps(t.as_mut_ptr(), v);
                        for (l, &tv) in t.iter().enumerate().take(n.saturating_sub(8 * h)) {
                            *dst.add(l) = tv;
                        }
                    }
                }
            }
        }
    }

    /// Dense blocks `b0..b1`, two blocks per pass (six independent
    /// accumulator chains), cage coordinates broadcast from memory.
    ///
    /// # Safety
    /// AVX-512F available; as [`super::super::PlaybackWeights::blocks`].
    #[target_feature(enable = "avx512f")]
    pub(in super::super) unsafe fn dense_avx512<E: Load>(
        w: &[E],
        m: usize,
        c: [&[f32]; 3],
        b0: usize,
        b1: usize,
        fin: &Finish,
    ) {
        assert!(w.len() >= b1 * m * LANES32 && c.iter().all(|a| a.len() >= m));
        let (cx, cy, cz) = (c[0].as_ptr(), c[1].as_ptr(), c[2].as_ptr());
        let mut b = b0;
        // SAFETY: every read is below b1·m·16 weights and m cage values
        // (checked above).
        unsafe {
            while b + 2 <= b1 {
                let p0 = w.as_ptr().add(b * m * LANES32);
                let p1 = p0.add(m * LANES32);
                let z = _mm512_setzero_ps();
                let (mut x0, mut y0, mut z0, mut x1, mut y1, mut z1) = (z, z, z, z, z, z);
                for j in 0..m {
                    let w0 = E::load16(p0.add(j * LANES32));
                    let w1 = E::load16(p1.add(j * LANES32));
                    let bx = _mm512_set1_ps(*cx.add(j));
                    let by = _mm512_set1_ps(*cy.add(j));
                    let bz = _mm512_set1_ps(*cz.add(j));
                    x0 = _mm512_fmadd_ps(w0, bx, x0);
                    y0 = _mm512_fmadd_ps(w0, by, y0);
                    z0 = _mm512_fmadd_ps(w0, bz, z0);
                    x1 = _mm512_fmadd_ps(w1, bx, x1);
                    y1 = _mm512_fmadd_ps(w1, by, y1);
                    z1 = _mm512_fmadd_ps(w1, bz, z1);
                }
                store16(fin, b, [x0, y0, z0]);
                store16(fin, b + 1, [x1, y1, z1]);
                b += 2;
            }
            if b < b1 {
                let p0 = w.as_ptr().add(b * m * LANES32);
                let z = _mm512_setzero_ps();
                let (mut x0, mut y0, mut z0) = (z, z, z);
                for j in 0..m {
                    let w0 = E::load16(p0.add(j * LANES32));
                    x0 = _mm512_fmadd_ps(w0, _mm512_set1_ps(*cx.add(j)), x0);
                    y0 = _mm512_fmadd_ps(w0, _mm512_set1_ps(*cy.add(j)), y0);
                    z0 = _mm512_fmadd_ps(w0, _mm512_set1_ps(*cz.add(j)), z0);
                }
                store16(fin, b, [x0, y0, z0]);
            }
        }
    }

    /// [`dense_avx512`] in 8-lane halves: two blocks per pass (twelve
    /// accumulators, the weights as memory operands of the FMAs).
    ///
    /// # Safety
    /// AVX2 and FMA available; as [`super::super::PlaybackWeights::blocks`].
    #[target_feature(enable = "avx2,fma")]
    pub(in super::super) unsafe fn dense_avx2<E: Load>(
        w: &[E],
        m: usize,
        c: [&[f32]; 3],
        b0: usize,
        b1: usize,
        fin: &Finish,
    ) {
        assert!(w.len() >= b1 * m * LANES32 && c.iter().all(|a| a.len() >= m));
        let cp = [c[0].as_ptr(), c[1].as_ptr(), c[2].as_ptr()];
        let mut b = b0;
        // SAFETY: every read is below b1·m·16 weights and m cage values
        // (checked above).
        unsafe {
            while b + 2 <= b1 {
                let p0 = w.as_ptr().add(b * m * LANES32);
                let p1 = p0.add(m * LANES32);
                let z = _mm256_setzero_ps();
                let mut a0 = [[z; 2]; 3];
                let mut a1 = [[z; 2]; 3];
                for j in 0..m {
                    let w00 = E::load8(p0.add(j * LANES32));
                    let w01 = E::load8(p0.add(j * LANES32 + 8));
                    let w10 = E::load8(p1.add(j * LANES32));
                    let w11 = E::load8(p1.add(j * LANES32 + 8));
                    for d in 0..3 {
                        let bc = _mm256_broadcast_ss(&*cp[d].add(j));
                        a0[d][0] = _mm256_fmadd_ps(w00, bc, a0[d][0]);
                        a0[d][1] = _mm256_fmadd_ps(w01, bc, a0[d][1]);
                        a1[d][0] = _mm256_fmadd_ps(w10, bc, a1[d][0]);
                        a1[d][1] = _mm256_fmadd_ps(w11, bc, a1[d][1]);
                    }
                }
                store8x2(fin, b, a0);
                store8x2(fin, b + 1, a1);
                b += 2;
            }
            if b < b1 {
                let p0 = w.as_ptr().add(b * m * LANES32);
                let mut a0 = [[_mm256_setzero_ps(); 2]; 3];
                for j in 0..m {
                    let w00 = E::load8(p0.add(j * LANES32));
                    let w01 = E::load8(p0.add(j * LANES32 + 8));
                    for d in 0..3 {
                        let bc = _mm256_broadcast_ss(&*cp[d].add(j));
                        a0[d][0] = _mm256_fmadd_ps(w00, bc, a0[d][0]);
                        a0[d][1] = _mm256_fmadd_ps(w01, bc, a0[d][1]);
                    }
                }
                store8x2(fin, b, a0);
            }
        }
    }

    /// Checks the sparse arrays cover blocks `..b1` with columns of the
    /// cage (`m` values per coordinate array).
    fn check_sparse(start: &[usize], cols: &[u32], w: &[f32], c: [&[f32]; 3], b1: usize) {
        assert!(start.len() > b1);
        let end = start[b1];
        assert!(cols.len() >= end && w.len() >= end * LANES32);
        assert!(c[1].len() == c[0].len() && c[2].len() == c[0].len());
    }

    /// Sparse blocks `b0..b1`: per stored column one weight vector and three
    /// broadcast cage coordinates; two blocks interleaved over their common
    /// number of columns (six independent accumulator chains).
    ///
    /// # Safety
    /// AVX-512F available; every stored column `< c[d].len()` (checked when
    /// the weights were converted); as [`super::super::PlaybackWeights::blocks`].
    #[target_feature(enable = "avx512f")]
    pub(in super::super) unsafe fn sparse_avx512(
        start: &[usize],
        cols: &[u32],
        w: &[f32],
        c: [&[f32]; 3],
        b0: usize,
        b1: usize,
        fin: &Finish,
    ) {
        check_sparse(start, cols, w, c, b1);
        let cp = [c[0].as_ptr(), c[1].as_ptr(), c[2].as_ptr()];
        // SAFETY: entries below start[b1] (checked above); stored columns
        // index the cage arrays (the caller's contract).
        let term = |acc: &mut [__m512; 3], e: usize| unsafe {
            let j = *cols.get_unchecked(e) as usize;
            let wv = _mm512_loadu_ps(w.as_ptr().add(e * LANES32));
            for d in 0..3 {
                acc[d] = _mm512_fmadd_ps(wv, _mm512_set1_ps(*cp[d].add(j)), acc[d]);
            }
        };
        let mut b = b0;
        // SAFETY: blocks below b1, owned by the caller.
        unsafe {
            while b + 2 <= b1 {
                let (e0, e1, e2) = (start[b], start[b + 1], start[b + 2]);
                let common = (e1 - e0).min(e2 - e1);
                let mut a0 = [_mm512_setzero_ps(); 3];
                let mut a1 = a0;
                for t in 0..common {
                    term(&mut a0, e0 + t);
                    term(&mut a1, e1 + t);
                }
                for e in e0 + common..e1 {
                    term(&mut a0, e);
                }
                for e in e1 + common..e2 {
                    term(&mut a1, e);
                }
                store16(fin, b, a0);
                store16(fin, b + 1, a1);
                b += 2;
            }
            if b < b1 {
                let mut a0 = [_mm512_setzero_ps(); 3];
                for e in start[b]..start[b + 1] {
                    term(&mut a0, e);
                }
                store16(fin, b, a0);
            }
        }
    }

    /// [`sparse_avx512`] in 8-lane halves, two blocks interleaved.
    ///
    /// # Safety
    /// AVX2 and FMA available; as [`sparse_avx512`].
    #[target_feature(enable = "avx2,fma")]
    pub(in super::super) unsafe fn sparse_avx2(
        start: &[usize],
        cols: &[u32],
        w: &[f32],
        c: [&[f32]; 3],
        b0: usize,
        b1: usize,
        fin: &Finish,
    ) {
        check_sparse(start, cols, w, c, b1);
        let cp = [c[0].as_ptr(), c[1].as_ptr(), c[2].as_ptr()];
        // SAFETY: as in sparse_avx512.
        let term = |acc: &mut [[__m256; 2]; 3], e: usize| unsafe {
            let j = *cols.get_unchecked(e) as usize;
            let wl = _mm256_loadu_ps(w.as_ptr().add(e * LANES32));
            let wh = _mm256_loadu_ps(w.as_ptr().add(e * LANES32 + 8));
            for d in 0..3 {
                let bc = _mm256_broadcast_ss(&*cp[d].add(j));
                acc[d][0] = _mm256_fmadd_ps(wl, bc, acc[d][0]);
                acc[d][1] = _mm256_fmadd_ps(wh, bc, acc[d][1]);
            }
        };
        let mut b = b0;
        // SAFETY: blocks below b1, owned by the caller.
        unsafe {
            while b + 2 <= b1 {
                let (e0, e1, e2) = (start[b], start[b + 1], start[b + 2]);
                let common = (e1 - e0).min(e2 - e1);
                let mut a0 = [[_mm256_setzero_ps(); 2]; 3];
                let mut a1 = a0;
                for t in 0..common {
                    term(&mut a0, e0 + t);
                    term(&mut a1, e1 + t);
                }
                for e in e0 + common..e1 {
                    term(&mut a0, e);
                }
                for e in e1 + common..e2 {
                    term(&mut a1, e);
                }
                store8x2(fin, b, a0);
                store8x2(fin, b + 1, a1);
                b += 2;
            }
            if b < b1 {
                let mut a0 = [[_mm256_setzero_ps(); 2]; 3];
                for e in start[b]..start[b + 1] {
                    term(&mut a0, e);
                }
                store8x2(fin, b, a0);
            }
        }
    }

    /// Checks `packed` covers every frame group of `m` vertices.
    fn check_packed(w_len: usize, m: usize, packed: &[f32], b1: usize, frames: usize) {
        assert!(w_len >= b1 * m * LANES32);
        assert!(packed.len() >= frames.div_ceil(FRAME_GROUP) * m * FRAME_GROUP * 3);
    }

    /// [`super::frames_portable`] with one 16-lane register per axis and
    /// frame: a group's 8 frames are 24 accumulator chains fed by one
    /// weight load per cage vertex (the cage coordinates broadcast from
    /// memory); the points finished as [`store16`] does, then interleaved.
    ///
    /// # Safety
    /// AVX-512F available; as [`super::frames_portable`].
    #[target_feature(enable = "avx512f")]
    pub(in super::super) unsafe fn frames_avx512<E: Load>(
        w: &[E],
        m: usize,
        packed: &[f32],
        b0: usize,
        b1: usize,
        fin: &FinishFrames,
    ) {
        let frames = fin.origins.len();
        check_packed(w.len(), m, packed, b1, frames);
        let stride = FRAME_GROUP * 3;
        // SAFETY: every read is below b1·m·16 weights and within the
        // packed groups (checked above); the caller owns blocks b0..b1.
        unsafe {
            for b in b0..b1 {
                let wb = w.as_ptr().add(b * m * LANES32);
                let r0 = b * LANES32;
                let s = _mm512_loadu_ps(fin.scale.as_ptr().add(r0));
                let sg = _mm512_loadu_ps(fin.sums.as_ptr().add(r0));
                for g in 0..frames.div_ceil(FRAME_GROUP) {
                    let cg = packed.as_ptr().add(g * m * stride);
                    let mut acc = [[_mm512_setzero_ps(); 3]; FRAME_GROUP];
                    for j in 0..m {
                        let wv = E::load16(wb.add(j * LANES32));
                        let c = cg.add(j * stride);
                        for (t, a) in acc.iter_mut().enumerate() {
                            for (d, ad) in a.iter_mut().enumerate() {
                                *ad = _mm512_fmadd_ps(wv, _mm512_set1_ps(*c.add(t * 3 + d)), *ad);
                            }
                        }
                    }
                    let f0 = g * FRAME_GROUP;
                    for (t, a) in acc.iter().enumerate().take(frames - f0) {
                        let o = fin.origins[f0 + t];
                        let mut v = [[0.0f32; LANES32]; 3];
                        for d in 0..3 {
                            let x =
                                _mm512_fmadd_ps(a[d], s, _mm512_mul_ps(sg, _mm512_set1_ps(o[d])));
                            _mm512_storeu_ps(v[d].as_mut_ptr(), x);
                        }
                        fin.store_points(b, f0 + t, &v);
                    }
                }
            }
        }
    }

    /// [`frames_avx512`] in 8-lane halves, two frames of a group at a time
    /// (twelve accumulators).
    ///
    /// # Safety
    /// AVX2 and FMA available; as [`super::frames_portable`].
    #[target_feature(enable = "avx2,fma")]
    pub(in super::super) unsafe fn frames_avx2<E: Load>(
        w: &[E],
        m: usize,
        packed: &[f32],
        b0: usize,
        b1: usize,
        fin: &FinishFrames,
    ) {
        let frames = fin.origins.len();
        check_packed(w.len(), m, packed, b1, frames);
        let stride = FRAME_GROUP * 3;
        // SAFETY: as in frames_avx512.
        unsafe {
            for b in b0..b1 {
                let wb = w.as_ptr().add(b * m * LANES32);
                let r0 = b * LANES32;
                for f0 in (0..frames).step_by(2) {
                    let (g, t0) = (f0 / FRAME_GROUP, f0 % FRAME_GROUP);
                    let cg = packed.as_ptr().add(g * m * stride + t0 * 3);
                    let mut acc = [[[_mm256_setzero_ps(); 2]; 3]; 2];
                    for j in 0..m {
                        let wl = E::load8(wb.add(j * LANES32));
                        let wh = E::load8(wb.add(j * LANES32 + 8));
                        let c = cg.add(j * stride);
                        for (t, a) in acc.iter_mut().enumerate() {
                            for (d, ad) in a.iter_mut().enumerate() {
                                let bc = _mm256_broadcast_ss(&*c.add(t * 3 + d));
                                ad[0] = _mm256_fmadd_ps(wl, bc, ad[0]);
                                ad[1] = _mm256_fmadd_ps(wh, bc, ad[1]);
                            }
                        }
                    }
                    for (t, a) in acc.iter().enumerate().take(frames - f0) {
                        let o = fin.origins[f0 + t];
                        let mut v = [[0.0f32; LANES32]; 3];
                        for d in 0..3 {
                            for h in 0..2 {
                                let s = _mm256_loadu_ps(fin.scale.as_ptr().add(r0 + 8 * h));
                                let sg = _mm256_loadu_ps(fin.sums.as_ptr().add(r0 + 8 * h));
                                let x = _mm256_fmadd_ps(
                                    a[d][h],
                                    s,
                                    _mm256_mul_ps(sg, _mm256_set1_ps(o[d])),
                                );
                                _mm256_storeu_ps(v[d].as_mut_ptr().add(8 * h), x);
                            }
                        }
                        fin.store_points(b, f0 + t, &v);
                    }
                }
            }
        }
    }
}
