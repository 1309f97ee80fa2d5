//! Sparse rows of the dense path grouped by column set: their part of the
//! normal matrix `Σ_k w_k a_k a_kᵀ` one dense block per group, and the
//! grouped, weighted copy the right-hand sides `Σ_k w_k a_k b_kᵀ` are formed
//! from.
//!
//! Top-k cage weights repeat the same handful of cage vertices over whole
//! regions of the template (the 4 000 top-16 rows of the `cage_top16`
//! benchmark have 141 distinct sets), so each group's `L × L` block is
//! summed in registers and its triangle scattered into the normal matrix
//! once: `L (L + 1) / 2` scattered updates per group instead of per row.

use crate::madd;
use crate::rows::{SparseRows, rows_strictly_increasing};

/// Sparse rows grouped by their set of columns (over free unknowns, sorted,
/// duplicates merged), weighted: what the dense path keeps of a sparse
/// energy to form its part of new right-hand sides.
///
/// Groups are numbered in order of first appearance and keep their rows in
/// order, so every sum over them has a fixed order.
#[derive(Debug, Clone, Default)]
pub(crate) struct GroupedRows {
    /// Group `g`'s columns (free indices, increasing):
    /// `cols[col_start[g]..col_start[g + 1]]`.
    col_start: Vec<usize>,
    cols: Vec<u32>,
    /// Group `g`'s members: `member_start[g]..member_start[g + 1]` into
    /// `member_row`, their values from `wv[val_start[g]..]`, `L` each.
    member_start: Vec<usize>,
    val_start: Vec<usize>,
    /// The energy's row of each member.
    member_row: Vec<u32>,
    /// `w_k a_k` of each member (its `L` values).
    wv: Vec<f64>,
}

/// Borrowed CSR rows.
struct Csr<'a> {
    offsets: &'a [usize],
    cols: &'a [u32],
    vals: &'a [f64],
}

impl Csr<'_> {
    #[inline(always)]
    fn row(&self, k: usize) -> (&[u32], &[f64]) {
        let (a, b) = (self.offsets[k], self.offsets[k + 1]);
        (&self.cols[a..b], &self.vals[a..b])
    }
}

/// `G += Σ_k w_k a_k a_kᵀ` on the lower triangle of the column-major
/// `nf × nf` `g` for sparse rows (validated: columns below `slot.len()`,
/// `slot` mapping unknowns to free indices or `u32::MAX` when fixed), and
/// the rows grouped for right-hand sides.
///
/// Rows get a group by open addressing on a hash of their column set,
/// compared exactly; a counting sort lists each group's rows in order.
/// Each group's lower block `Σ w_k v_k v_kᵀ` is then summed densely (rows
/// of 16 entries in registers: 24 AVX-512 accumulators over all the
/// group's rows; 8 and other lengths by the same loop over smaller
/// arrays), the weighted rows `w_k v_k` are written out as the group's
/// copy, and its triangle is added to `g`: `L (L + 1) / 2` scattered
/// updates per group.
pub(crate) fn group_rows(
    g: &mut [f64],
    nf: usize,
    rows: &SparseRows,
    w: &[f64],
    slot: &[u32],
) -> GroupedRows {
    if nf == 0 || rows.nrows() == 0 {
        return GroupedRows::default();
    }
    // The rows over free indices, sorted and merged: the rows themselves
    // when every unknown is free and every row strictly increasing, else a
    // compact copy.
    let clean = nf == slot.len() && rows_strictly_increasing(&rows.offsets, &rows.cols);
    let copy;
    let src = if clean {
        Csr {
            offsets: &rows.offsets,
            cols: &rows.cols,
            vals: &rows.vals,
        }
    } else {
        copy = compact_rows(rows, slot);
        Csr {
            offsets: &copy.0,
            cols: &copy.1,
            vals: &copy.2,
        }
    };
    let src = &src;
    dispatch_fma!(grouped_kernel(g: &mut [f64], nf: usize, src: &Csr, w: &[f64]) -> GroupedRows)
}

#[inline(always)]
fn grouped_kernel<const FMA: bool>(g: &mut [f64], nf: usize, src: &Csr, w: &[f64]) -> GroupedRows {
    let m = src.offsets.len() - 1;
    // Group of each row (u32::MAX: no weight or no entry).
    let size = (2 * m).next_power_of_two().max(16);
    let mask = size - 1;
    let mut table = vec![u32::MAX; size];
    let mut first: Vec<u32> = Vec::new();
    let mut count: Vec<usize> = Vec::new();
    let mut group = vec![u32::MAX; m];
    for (k, gk) in group.iter_mut().enumerate() {
        let cs = src.row(k).0;
        if w[k] == 0.0 || cs.is_empty() {
            continue;
        }
        let mut p = column_set_hash(cs) as usize & mask;
        *gk = loop {
            let id = table[p];
            if id == u32::MAX {
                table[p] = first.len() as u32;
                first.push(k as u32);
                count.push(1);
                break table[p];
            }
            if same_columns(src.row(first[id as usize] as usize).0, cs) {
                count[id as usize] += 1;
                break id;
            }
            p = (p + 1) & mask;
        };
    }
    let groups = first.len();
    let mut out = GroupedRows {
        col_start: Vec::with_capacity(groups + 1),
        cols: Vec::new(),
        member_start: Vec::with_capacity(groups + 1),
        val_start: Vec::with_capacity(groups + 1),
        member_row: Vec::new(),
        wv: Vec::new(),
    };
    let (mut c0, mut m0, mut v0) = (0, 0, 0);
    for (&f, &n) in first.iter().zip(&count) {
        let cs = src.row(f as usize).0;
        out.col_start.push(c0);
        out.member_start.push(m0);
        out.val_start.push(v0);
        out.cols.extend_from_slice(cs);
        c0 += cs.len();
        m0 += n;
        v0 += n * cs.len();
    }
    out.col_start.push(c0);
    out.member_start.push(m0);
    out.val_start.push(v0);
    // Rows by group (a counting sort keeps the row order inside a group).
    let mut next: Vec<usize> = out.member_start[..groups].to_vec();
    out.member_row = vec![0; m0];
    for (k, &id) in group.iter().enumerate() {
        if id != u32::MAX {
            out.member_row[next[id as usize]] = k as u32;
            next[id as usize] += 1;
        }
    }
    out.wv = Vec::with_capacity(v0);
    let mut local: Vec<f64> = Vec::new();
    for id in 0..groups {
        let cs = &out.cols[out.col_start[id]..out.col_start[id + 1]];
        let members = &out.member_row[out.member_start[id]..out.member_start[id + 1]];
        let wv = &mut out.wv;
        let l = cs.len();
        local.clear();
        local.resize(l * l, 0.0);
        match l {
            16 => {
                #[cfg(target_arch = "x86_64")]
                {
                    if std::arch::is_x86_feature_detected!("avx512f") {
                        // SAFETY: the CPU supports AVX-512F (checked above).
                        unsafe { block16_avx512(&mut local, members, src, w, wv) };
                        continue_scatter(g, nf, cs, &local);
                        continue;
                    }
                }
                block16::<FMA>(&mut local, members, src, w, wv)
            }
            8 => block_fixed::<FMA, 8>(&mut local, members, src, w, wv),
            _ => block_any::<FMA>(&mut local, l, members, src, w, wv),
        }
        continue_scatter(g, nf, cs, &local);
    }
    out
}

/// Adds the lower triangle of a group's block (`l × l`, row `t` holding
/// entries `u ≥ t`) to `g`: entry `(cs[u], cs[t])` in column `cs[t]`.
#[inline(always)]
fn continue_scatter(g: &mut [f64], nf: usize, cs: &[u32], local: &[f64]) {
    let l = cs.len();
    for (t, lt) in local.chunks_exact(l).enumerate() {
        let col = &mut g[cs[t] as usize * nf..(cs[t] as usize + 1) * nf];
        for (&c, &x) in cs[t..].iter().zip(&lt[t..]) {
            col[c as usize] += x;
        }
    }
}

/// [`block16`] in AVX-512 registers: the 24 accumulators (rows `t < 8`
/// of the block as two vectors, rows `t ≥ 8` as one) stay in registers
/// over all the members; each member is two loads, two multiplies, two
/// stores of its weighted copy, 16 broadcasts and 24 fused
/// multiply-adds. The same operations in the same order as [`block16`]
/// with `FMA`, so the same bits.
///
/// # Safety
/// The CPU must support AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn block16_avx512(
    local: &mut [f64],
    members: &[u32],
    src: &Csr,
    w: &[f64],
    wv: &mut Vec<f64>,
) {
    use std::arch::x86_64::*;
    let z = _mm512_setzero_pd();
    let mut lo = [[z; 2]; 8];
    let mut hi = [z; 8];
    for &k in members {
        let k = k as usize;
        let Ok(v) = <&[f64; 16]>::try_from(src.row(k).1) else {
            unreachable!("a group's rows have its length")
        };
        // SAFETY: `v` and `dst` hold 16 values each.
        let (v0, v1) = unsafe {
            (
                _mm512_loadu_pd(v.as_ptr()),
                _mm512_loadu_pd(v.as_ptr().add(8)),
            )
        };
        let wk = _mm512_set1_pd(w[k]);
        let (s0, s1) = (_mm512_mul_pd(wk, v0), _mm512_mul_pd(wk, v1));
        let mut dst = [0.0f64; 16];
        unsafe {
            _mm512_storeu_pd(dst.as_mut_ptr(), s0);
            _mm512_storeu_pd(dst.as_mut_ptr().add(8), s1);
        }
        wv.extend_from_slice(&dst);
        for (t, a) in lo.iter_mut().enumerate() {
            let st = _mm512_set1_pd(dst[t]);
            a[0] = _mm512_fmadd_pd(st, v0, a[0]);
            a[1] = _mm512_fmadd_pd(st, v1, a[1]);
        }
        for (t, a) in hi.iter_mut().enumerate() {
            let st = _mm512_set1_pd(dst[8 + t]);
            *a = _mm512_fmadd_pd(st, v1, *a);
        }
    }
    for (t, a) in lo.iter().enumerate() {
        // SAFETY: `local` holds 16 × 16 values.
        unsafe {
            _mm512_storeu_pd(local[16 * t..].as_mut_ptr(), a[0]);
            _mm512_storeu_pd(local[16 * t + 8..].as_mut_ptr(), a[1]);
        }
    }
    for (t, a) in hi.iter().enumerate() {
        // SAFETY: as above.
        unsafe { _mm512_storeu_pd(local[16 * (t + 8) + 8..].as_mut_ptr(), *a) };
    }
}

/// Whether two column sets are equal (branch-free over the entries).
#[inline(always)]
fn same_columns(a: &[u32], b: &[u32]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// The block `Σ_k w_k v_k v_kᵀ` (row `t` at `local[16 t..]`, entries
/// `u ≥ t` exact, the others partial) of rows of 16 entries, and their
/// weighted copies in `wv`: rows `t < 8` of the block as two vectors, rows
/// `t ≥ 8` as one (`u ≥ 8`), all held in registers over the members.
#[inline(always)]
fn block16<const FMA: bool>(
    local: &mut [f64],
    members: &[u32],
    src: &Csr,
    w: &[f64],
    wv: &mut Vec<f64>,
) {
    let mut lo = [[0.0f64; 16]; 8];
    let mut hi = [[0.0f64; 8]; 8];
    for &k in members {
        let k = k as usize;
        let Ok(v) = <&[f64; 16]>::try_from(src.row(k).1) else {
            unreachable!("a group's rows have its length")
        };
        let wk = w[k];
        let mut s = [0.0f64; 16];
        for (x, &y) in s.iter_mut().zip(v) {
            *x = wk * y;
        }
        wv.extend_from_slice(&s);
        for (a, &st) in lo.iter_mut().zip(&s[..8]) {
            for (x, &vu) in a.iter_mut().zip(v) {
                *x = madd::<FMA>(st, vu, *x);
            }
        }
        for (a, &st) in hi.iter_mut().zip(&s[8..]) {
            for (x, &vu) in a.iter_mut().zip(&v[8..]) {
                *x = madd::<FMA>(st, vu, *x);
            }
        }
    }
    for (t, a) in lo.iter().enumerate() {
        local[16 * t..16 * t + 16].copy_from_slice(a);
    }
    for (t, a) in hi.iter().enumerate() {
        local[16 * (t + 8) + 8..16 * (t + 9)].copy_from_slice(a);
    }
}

/// [`block16`] for rows of exactly `L` entries, the full block in
/// registers.
#[inline(always)]
fn block_fixed<const FMA: bool, const L: usize>(
    local: &mut [f64],
    members: &[u32],
    src: &Csr,
    w: &[f64],
    wv: &mut Vec<f64>,
) {
    let mut acc = [[0.0f64; L]; L];
    for &k in members {
        let k = k as usize;
        let Ok(v) = <&[f64; L]>::try_from(src.row(k).1) else {
            unreachable!("a group's rows have its length")
        };
        let wk = w[k];
        let mut s = [0.0f64; L];
        for (x, &y) in s.iter_mut().zip(v) {
            *x = wk * y;
        }
        wv.extend_from_slice(&s);
        for (a, &st) in acc.iter_mut().zip(&s) {
            for (x, &vu) in a.iter_mut().zip(v) {
                *x = madd::<FMA>(st, vu, *x);
            }
        }
    }
    for (o, a) in local.chunks_exact_mut(L).zip(&acc) {
        o.copy_from_slice(a);
    }
}

/// [`block16`] for rows of any length `l` (entries `u ≥ t` only).
#[inline(always)]
fn block_any<const FMA: bool>(
    local: &mut [f64],
    l: usize,
    members: &[u32],
    src: &Csr,
    w: &[f64],
    wv: &mut Vec<f64>,
) {
    for &k in members {
        let k = k as usize;
        let (wk, vs) = (w[k], src.row(k).1);
        let start = wv.len();
        wv.extend(vs.iter().map(|&y| wk * y));
        let dst = &wv[start..];
        for (t, lt) in local.chunks_exact_mut(l).enumerate() {
            let st = dst[t];
            for (x, &vu) in lt[t..].iter_mut().zip(&vs[t..]) {
                *x = madd::<FMA>(st, vu, *x);
            }
        }
    }
}

impl GroupedRows {
    /// `out += Σ_k (w_k a_k)ᵀ b_k` (`out` `n_free × r` row-major, `b` the
    /// energy's targets `nrows × r`): per group, the members' weighted rows
    /// times their targets summed into an `L × r` block, added to `out`
    /// once.
    pub(crate) fn add_rhs(&self, b: &[f64], r: usize, out: &mut [f64]) {
        let grouped = self;
        dispatch_fma!(rhs_kernel(grouped: &GroupedRows, b: &[f64], r: usize, out: &mut [f64]) -> ())
    }
}

#[inline(always)]
fn rhs_kernel<const FMA: bool>(grouped: &GroupedRows, b: &[f64], r: usize, out: &mut [f64]) {
    let gr = grouped;
    let mut acc: Vec<f64> = Vec::new();
    for id in 0..gr.member_start.len().saturating_sub(1) {
        let cs = &gr.cols[gr.col_start[id]..gr.col_start[id + 1]];
        let members = &gr.member_row[gr.member_start[id]..gr.member_start[id + 1]];
        let wv = &gr.wv[gr.val_start[id]..gr.val_start[id + 1]];
        let l = cs.len();
        acc.clear();
        acc.resize(l * r, 0.0);
        if r == 3 {
            for (&k, s) in members.iter().zip(wv.chunks_exact(l)) {
                let k = k as usize;
                let Ok(bk) = <&[f64; 3]>::try_from(&b[3 * k..3 * k + 3]) else {
                    unreachable!()
                };
                for (a, &st) in acc.chunks_exact_mut(3).zip(s) {
                    for (x, &bc) in a.iter_mut().zip(bk) {
                        *x = madd::<FMA>(st, bc, *x);
                    }
                }
            }
        } else {
            for (&k, s) in members.iter().zip(wv.chunks_exact(l)) {
                let k = k as usize;
                let bk = &b[r * k..r * (k + 1)];
                for (a, &st) in acc.chunks_exact_mut(r).zip(s) {
                    for (x, &bc) in a.iter_mut().zip(bk) {
                        *x = madd::<FMA>(st, bc, *x);
                    }
                }
            }
        }
        for (&c, a) in cs.iter().zip(acc.chunks_exact(r)) {
            for (o, &x) in out[c as usize * r..(c as usize + 1) * r].iter_mut().zip(a) {
                *o += x;
            }
        }
    }
}

/// A hash of a sorted column set (four independent multiply–xor lanes,
/// mixed at the end).
#[inline(always)]
fn column_set_hash(cs: &[u32]) -> u64 {
    const K: u64 = 0x9e37_79b9_7f4a_7c15;
    let mut h = [1u64, 2, 3, 4];
    let chunks = cs.chunks_exact(4);
    let tail = chunks.remainder();
    for c in chunks {
        for l in 0..4 {
            h[l] = (h[l] ^ u64::from(c[l])).wrapping_mul(K);
        }
    }
    for (l, &c) in tail.iter().enumerate() {
        h[l] = (h[l] ^ u64::from(c)).wrapping_mul(K);
    }
    let x = h[0] ^ h[1].rotate_left(16) ^ h[2].rotate_left(32) ^ h[3].rotate_left(48);
    (x ^ (x >> 29) ^ cs.len() as u64).wrapping_mul(K) >> 7
}

/// `rows` over the free indices `slot` (entries on fixed unknowns and
/// zeros dropped), each row sorted with duplicates added up, as CSR arrays.
fn compact_rows(rows: &SparseRows, slot: &[u32]) -> (Vec<usize>, Vec<u32>, Vec<f64>) {
    let mut offsets = Vec::with_capacity(rows.nrows() + 1);
    offsets.push(0);
    let mut idx: Vec<(u32, f64)> = Vec::with_capacity(rows.nnz());
    for k in 0..rows.nrows() {
        let start = idx.len();
        let (cs, vs) = rows.row(k);
        idx.extend(cs.iter().zip(vs).filter_map(|(&c, &v)| {
            let f = slot[c as usize];
            (f != u32::MAX && v != 0.0).then_some((f, v))
        }));
        let row = &mut idx[start..];
        if row.windows(2).any(|p| p[0].0 >= p[1].0) {
            row.sort_unstable_by_key(|e| e.0);
            let mut merged: Vec<(u32, f64)> = Vec::with_capacity(row.len());
            for &(c, v) in row.iter() {
                match merged.last_mut() {
                    Some(last) if last.0 == c => last.1 += v,
                    _ => merged.push((c, v)),
                }
            }
            idx.truncate(start);
            idx.extend(merged);
        }
        offsets.push(idx.len());
    }
    let (cols, vals) = idx.into_iter().unzip();
    (offsets, cols, vals)
}
