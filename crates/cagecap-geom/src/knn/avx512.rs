//! The k-best list of a k-nearest search held in AVX-512 registers, for
//! k ≤ 16, and the leaf scan that feeds it.
//!
//! The list is 16 lanes of `(d², index)`, sorted by distance² then index,
//! empty lanes `(+∞, u32::MAX)`: distances² in two `f64 × 8` registers,
//! indices in one `u32 × 16` register. A pair is inserted without a branch:
//! one lexicographic comparison of all lanes gives the prefix of pairs that
//! stay (`before`), the pair lands in the next lane, and every lane above it
//! takes its lower neighbour (a one-lane `valign`). The scalar insertion it
//! replaces mispredicts its loop exit on almost every insertion (about 24
//! per k = 10 query on crane). A leaf's 16 distances² are computed in two
//! registers with the expression of [`dist2`](super::dist2) (subtractions,
//! squares, `(x² + y²) + z²`: no fused multiply-add, so the same bits) and
//! compared with the pruning radius² in one mask.
//!
//! The selection is exact, so the result equals the portable list's.

use super::{KList, KdTree, smaller};
use std::arch::x86_64::*;

/// The largest k the register list holds.
pub(super) const MAX_K: usize = 16;

/// A sorted k-best list in registers (see the module documentation).
pub(super) struct RegBest {
    /// Distances² of lanes 0–7 and 8–15.
    d0: __m512d,
    d1: __m512d,
    /// Indices of lanes 0–15.
    ix: __m512i,
    /// The lanes of the list, `k` low bits (lanes above hold leftovers of
    /// the shifts and are never read).
    kmask: u16,
    k: usize,
    /// The known bound on the k-th distance² the search started with.
    r0: f64,
    /// min(r0, k-th distance²).
    radius: f64,
}

impl RegBest {
    /// An empty list of `k` (1 ≤ k ≤ [`MAX_K`]) lanes whose k-th
    /// distance² is known to be at most `r0`.
    ///
    /// # Safety
    /// The CPU must have AVX-512F (every method relies on it).
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn new(k: usize, r0: f64) -> Self {
        debug_assert!((1..=MAX_K).contains(&k));
        RegBest {
            d0: _mm512_set1_pd(f64::INFINITY),
            d1: _mm512_set1_pd(f64::INFINITY),
            ix: _mm512_set1_epi32(-1),
            kmask: (((1u32 << k) - 1) & 0xffff) as u16,
            k,
            r0,
            radius: r0,
        }
    }

    /// Inserts `(d, i)` at its place among the first k lanes; a pair that
    /// does not come before lane k − 1 changes only the lanes above k.
    #[target_feature(enable = "avx512f")]
    #[inline]
    fn insert(&mut self, d: f64, i: u32) {
        let vd = _mm512_set1_pd(d);
        let vi = _mm512_set1_epi32(i as i32);
        let lt = _mm512_cmp_pd_mask::<_CMP_LT_OQ>(self.d0, vd) as u16
            | (_mm512_cmp_pd_mask::<_CMP_LT_OQ>(self.d1, vd) as u16) << 8;
        let eq = _mm512_cmp_pd_mask::<_CMP_EQ_OQ>(self.d0, vd) as u16
            | (_mm512_cmp_pd_mask::<_CMP_EQ_OQ>(self.d1, vd) as u16) << 8;
        let ilt = _mm512_cmplt_epu32_mask(self.ix, vi);
        // Lanes before the pair: a prefix, the list being sorted.
        let before = (lt | (eq & ilt)) & self.kmask;
        // The pair's lane (none when all k lanes come before it).
        let at = before.wrapping_add(1) & self.kmask;
        let up0 = _mm512_castsi512_pd(_mm512_alignr_epi64::<7>(
            _mm512_castpd_si512(self.d0),
            _mm512_castpd_si512(vd),
        ));
        let up1 = _mm512_castsi512_pd(_mm512_alignr_epi64::<7>(
            _mm512_castpd_si512(self.d1),
            _mm512_castpd_si512(self.d0),
        ));
        let upi = _mm512_alignr_epi32::<15>(self.ix, vi);
        self.d0 = _mm512_mask_mov_pd(_mm512_mask_mov_pd(up0, before as u8, self.d0), at as u8, vd);
        self.d1 = _mm512_mask_mov_pd(
            _mm512_mask_mov_pd(up1, (before >> 8) as u8, self.d1),
            (at >> 8) as u8,
            vd,
        );
        self.ix = _mm512_mask_mov_epi32(_mm512_mask_mov_epi32(upi, before, self.ix), at, vi);
    }

    /// Distance² in lane k − 1 (+∞ while the list is not full).
    #[target_feature(enable = "avx512f")]
    #[inline]
    fn kth(&self) -> f64 {
        let lane = self.k - 1;
        let v = if lane < 8 { self.d0 } else { self.d1 };
        _mm512_cvtsd_f64(_mm512_permutexvar_pd(
            _mm512_set1_epi64((lane & 7) as i64),
            v,
        ))
    }

    /// The list as `(d², index)` pairs into `best` (`best.len()` = k).
    #[target_feature(enable = "avx512f")]
    pub(super) fn write(&self, best: &mut [(f64, u32)]) {
        let mut d = [0.0f64; 16];
        let mut ix = [0u32; 16];
        // SAFETY: both arrays hold 16 lanes.
        unsafe {
            _mm512_storeu_pd(d.as_mut_ptr(), self.d0);
            _mm512_storeu_pd(d.as_mut_ptr().add(8), self.d1);
            _mm512_storeu_si512(ix.as_mut_ptr().cast(), self.ix);
        }
        for (j, b) in best.iter_mut().enumerate() {
            *b = (d[j], ix[j]);
        }
    }

    /// Offers the points `lo..hi` of a leaf within the radius: for up to
    /// [`GROUP`] points at a time, distances² eight per register, one mask
    /// against the radius² on entry, then the survivors inserted and the
    /// radius updated once.
    #[target_feature(enable = "avx512f")]
    #[inline]
    fn scan(&mut self, tree: &KdTree, lo: usize, hi: usize, q: [f64; 3]) {
        let [xs, ys, zs] = &tree.coords;
        let (qx, qy, qz) = (
            _mm512_set1_pd(q[0]),
            _mm512_set1_pd(q[1]),
            _mm512_set1_pd(q[2]),
        );
        let mut d = [0.0f64; GROUP];
        for start in (lo..hi).step_by(GROUP) {
            let end = hi.min(start + GROUP);
            let r = _mm512_set1_pd(self.radius);
            let mut within = 0u64;
            for (c, at) in (start..end).step_by(8).enumerate() {
                let left = end - at;
                let m = if left >= 8 {
                    0xff
                } else {
                    ((1u32 << left) - 1) as u8
                };
                // SAFETY: masked-off lanes are not read, and the lanes read
                // (`at + l < end`) are in bounds of every coordinate array.
                let (x, y, z) = unsafe {
                    (
                        _mm512_maskz_loadu_pd(m, xs.as_ptr().add(at)),
                        _mm512_maskz_loadu_pd(m, ys.as_ptr().add(at)),
                        _mm512_maskz_loadu_pd(m, zs.as_ptr().add(at)),
                    )
                };
                let (dx, dy, dz) = (
                    _mm512_sub_pd(x, qx),
                    _mm512_sub_pd(y, qy),
                    _mm512_sub_pd(z, qz),
                );
                let d2 = _mm512_add_pd(
                    _mm512_add_pd(_mm512_mul_pd(dx, dx), _mm512_mul_pd(dy, dy)),
                    _mm512_mul_pd(dz, dz),
                );
                within |= (_mm512_mask_cmp_pd_mask::<_CMP_LE_OQ>(m, d2, r) as u64) << (8 * c);
                // SAFETY: `d` holds GROUP lanes, 8 per chunk.
                unsafe { _mm512_storeu_pd(d.as_mut_ptr().add(8 * c), d2) };
            }
            if within == 0 {
                continue;
            }
            while within != 0 {
                let j = within.trailing_zeros() as usize;
                within &= within - 1;
                self.insert(d[j], tree.index[start + j]);
            }
            self.radius = smaller(self.r0, self.kth());
        }
    }
}

/// Points whose distances² are computed before their survivors are
/// inserted (one 64-bit mask).
const GROUP: usize = 64;

impl KList for RegBest {
    #[inline(always)]
    fn radius(&self) -> f64 {
        self.radius
    }

    #[inline(always)]
    fn scan_leaf(&mut self, tree: &KdTree, lo: usize, hi: usize, q: [f64; 3]) {
        // SAFETY: a `RegBest` exists only where AVX-512F is (`new`).
        unsafe { self.scan(tree, lo, hi, q) }
    }
}
