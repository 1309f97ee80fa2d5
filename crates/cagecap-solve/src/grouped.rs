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
use crate::rows::SparseRows;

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
/// `nf × nf` `g` for sparse rows, and the rows grouped for right-hand
/// sides; `slot` maps unknowns to free indices (`u32::MAX` when fixed).
///
/// The rows' offsets must be valid ([`SparseRows::validate_structure`]);
/// their entries are checked here, fused into the passes that read them:
/// `None` when a column is out of range or a value is not finite (the
/// caller names the entry by [`SparseRows::validate`]).
///
/// When every unknown is free, one pass over the columns checks each row
/// (strictly increasing, in range) and gives it a group: the previous
/// row's group when it has the same columns (neighbouring template points
/// share their top-k set), else by open addressing on a hash of its
/// columns, compared exactly (16 columns: one AVX-512 register). A row
/// that is not strictly increasing, or fixed unknowns, send the rows
/// through a compact copy over free indices (sorted, duplicates merged)
/// instead. A counting sort lists each group's rows in order. Each group's
/// lower block `Σ w_k v_k v_kᵀ` is then summed densely (rows of 16 entries
/// in registers: 24 AVX-512 accumulators over all the group's rows; 8 and
/// other lengths by the same loop over smaller arrays), the values checked
/// finite on the way (`Σ (v − v)` is NaN exactly when some `v` is not
/// finite), the weighted rows `w_k v_k` written out as the group's copy,
/// and its triangle added to `g`: `L (L + 1) / 2` scattered updates per
/// group.
pub(crate) fn group_rows(
    g: &mut [f64],
    nf: usize,
    rows: &SparseRows,
    w: &[f64],
    slot: &[u32],
) -> Option<GroupedRows> {
    if nf == 0 || rows.nrows() == 0 {
        return rows.validate_content().is_ok().then(GroupedRows::default);
    }
    let direct = Csr {
        offsets: &rows.offsets,
        cols: &rows.cols,
        vals: &rows.vals,
    };
    let clean = if nf == slot.len() {
        assign_clean(&direct, rows.ncols, w)
    } else {
        None
    };
    let copy;
    let (src, assignment) = match clean {
        Some(Ok(a)) => (direct, a),
        Some(Err(Unclean::Invalid)) => return None,
        Some(Err(Unclean::Unsorted)) | None => {
            rows.validate_content().ok()?;
            copy = compact_rows(rows, slot);
            let src = Csr {
                offsets: &copy.0,
                cols: &copy.1,
                vals: &copy.2,
            };
            let a = assign_any(&src, w);
            (src, a)
        }
    };
    let (grouped, bad) = sum_groups(g, nf, &src, w, &assignment);
    (bad == 0.0).then_some(grouped)
}

/// [`grouped_kernel`] for the CPU: the grouped rows and `Σ (v − v)` over
/// their values.
fn sum_groups(
    g: &mut [f64],
    nf: usize,
    src: &Csr,
    w: &[f64],
    assignment: &Assignment,
) -> (GroupedRows, f64) {
    dispatch_fma!(grouped_kernel(g: &mut [f64], nf: usize, src: &Csr, w: &[f64], assignment: &Assignment) -> (GroupedRows, f64))
}

/// The group of each row (`u32::MAX`: no weight or no entry), and each
/// group's first row and number of rows, groups numbered in order of first
/// appearance.
struct Assignment {
    group: Vec<u32>,
    first: Vec<u32>,
    count: Vec<usize>,
    /// Group `g`'s columns: `cols[col_start[g]..col_start[g + 1]]`.
    cols: Vec<u32>,
    col_start: Vec<usize>,
    /// Every row has 16 entries, row `k` at `16 k`.
    stride16: bool,
}

/// Why rows cannot be grouped as they are.
enum Unclean {
    /// A row is not strictly increasing (it may still be valid).
    Unsorted,
    /// A column is out of range or a value of a row without weight is not
    /// finite.
    Invalid,
}

/// Open addressing over group ids by a 64-bit hash of their column set:
/// slot `h >> (64 − bits)` and on, each slot holding the id in its low 32
/// bits and the hash's high 32 bits above (so a probe compares the hash
/// without reading elsewhere), grown ×2 when half full (the ids are
/// re-inserted by their kept hashes).
struct Table {
    slots: Vec<u64>,
    bits: u32,
    hashes: Vec<u64>,
}

/// An empty [`Table`] slot.
const EMPTY: u64 = u64::MAX;

impl Table {
    fn new() -> Self {
        Table {
            slots: vec![EMPTY; 1024],
            bits: 10,
            hashes: Vec::new(),
        }
    }

    /// The id of the group with hash `h` for which `same(id)`, or a new id
    /// (the next one) inserted; with whether it is new.
    #[inline(always)]
    fn find_or_insert(&mut self, h: u64, mut same: impl FnMut(u32) -> bool) -> (u32, bool) {
        let mask = self.slots.len() - 1;
        let mut p = (h >> (64 - self.bits)) as usize;
        loop {
            let e = self.slots[p];
            if e == EMPTY {
                let id = self.hashes.len() as u32;
                self.slots[p] = (h & !0xffff_ffff) | u64::from(id);
                self.hashes.push(h);
                if 2 * self.hashes.len() > self.slots.len() {
                    self.grow();
                }
                return (id, true);
            }
            if (e ^ h) >> 32 == 0 && same(e as u32) {
                return (e as u32, false);
            }
            p = (p + 1) & mask;
        }
    }

    #[cold]
    fn grow(&mut self) {
        self.bits += 1;
        self.slots = vec![EMPTY; 1 << self.bits];
        let mask = self.slots.len() - 1;
        for (id, &h) in self.hashes.iter().enumerate() {
            let mut p = (h >> (64 - self.bits)) as usize;
            while self.slots[p] != EMPTY {
                p = (p + 1) & mask;
            }
            self.slots[p] = (h & !0xffff_ffff) | id as u64;
        }
    }
}

/// Groups rows that are strictly increasing and in range (`ncols`), the
/// check fused into the pass; rows without weight are only checked (in
/// range, finite). 16-column rows are read as one AVX-512 register where
/// the CPU has it.
fn assign_clean(src: &Csr, ncols: usize, w: &[f64]) -> Option<Result<Assignment, Unclean>> {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            let m = w.len();
            if src.cols.len() == 16 * m && uniform_offsets(src.offsets, 16) {
                // SAFETY: the CPU supports AVX-512F (checked above); every
                // row has 16 entries at 16 k.
                if let Some(a) = unsafe { assign_uniform16_avx512(src, ncols, w) } {
                    return Some(Ok(a));
                }
            }
            // SAFETY: the CPU supports AVX-512F (checked above).
            return Some(unsafe { assign_clean_avx512(src, ncols, w) });
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            #[target_feature(enable = "avx2")]
            fn mid(src: &Csr, ncols: usize, w: &[f64]) -> Result<Assignment, Unclean> {
                assign_clean_scalar(src, ncols, w)
            }
            // SAFETY: the CPU supports AVX2 (checked above).
            return Some(unsafe { mid(src, ncols, w) });
        }
    }
    Some(assign_clean_scalar(src, ncols, w))
}

/// A weightless row's check: columns in range, values finite.
#[inline(always)]
fn weightless_ok(cs: &[u32], vs: &[f64], ncols: usize) -> bool {
    let top = cs.iter().fold(0u32, |a, &c| a.max(c));
    let nan = vs.iter().fold(0.0f64, |a, &v| a + (v - v));
    (top as usize) < ncols && nan == 0.0
}

/// Whether `cs` is strictly increasing and below `ncols` (16 columns as a
/// fixed-size array, which the compiler unrolls into vector compares).
#[inline(always)]
fn increasing_below(cs: &[u32], ncols: usize) -> bool {
    if let Ok(a) = <&[u32; 16]>::try_from(cs) {
        let descents = a[..15]
            .iter()
            .zip(&a[1..])
            .fold(0u32, |acc, (&x, &y)| acc | u32::from(x >= y));
        return descents == 0 && (a[15] as usize) < ncols;
    }
    let next = cs.get(1..).unwrap_or(&[]);
    let descents = cs
        .iter()
        .zip(next)
        .fold(0u32, |a, (&x, &y)| a | u32::from(x >= y));
    descents == 0 && cs.last().is_none_or(|&c| (c as usize) < ncols)
}

/// Bookkeeping shared by the grouping passes: besides the
/// [`Assignment`], each group's columns, packed (compared with new rows
/// there, not in the rows).
struct Groups {
    table: Table,
    group: Vec<u32>,
    first: Vec<u32>,
    count: Vec<usize>,
    cols: Vec<u32>,
    col_start: Vec<usize>,
}

impl Groups {
    fn new(m: usize) -> Self {
        Groups {
            table: Table::new(),
            group: vec![u32::MAX; m],
            first: Vec::new(),
            count: Vec::new(),
            cols: Vec::new(),
            col_start: vec![0],
        }
    }

    /// Row `k` (columns `cs`) into group `id` (new: `k` is its first row).
    #[inline(always)]
    fn add(&mut self, k: usize, id: u32, new: bool, cs: &[u32]) {
        if new {
            self.first.push(k as u32);
            self.count.push(1);
            self.cols.extend_from_slice(cs);
            self.col_start.push(self.cols.len());
        } else {
            self.count[id as usize] += 1;
        }
        self.group[k] = id;
    }

    /// Gives row `k` (columns `cs`) its group by the scalar rule: the
    /// group of the previous grouped row `prev` when the columns are the
    /// same, else found or made by [`column_set_hash`];
    /// [`Unclean::Unsorted`] when `cs` is not strictly increasing below
    /// `ncols`.
    #[inline(always)]
    fn assign_scalar(
        &mut self,
        k: usize,
        cs: &[u32],
        prev: (&[u32], u32),
        ncols: usize,
    ) -> Result<u32, Unclean> {
        if same_columns(prev.0, cs) {
            self.add(k, prev.1, false, cs);
            return Ok(prev.1);
        }
        if !increasing_below(cs, ncols) {
            return Err(Unclean::Unsorted);
        }
        let (cols, col_start) = (&self.cols, &self.col_start);
        let (id, new) = self.table.find_or_insert(column_set_hash(cs), |id| {
            Groups::has(cols, col_start, id, cs)
        });
        self.add(k, id, new, cs);
        Ok(id)
    }

    /// Whether group `id` has the columns `cs`.
    #[inline(always)]
    fn has(cols: &[u32], col_start: &[usize], id: u32, cs: &[u32]) -> bool {
        let id = id as usize;
        same_columns(&cols[col_start[id]..col_start[id + 1]], cs)
    }

    fn done(self) -> Assignment {
        Assignment {
            group: self.group,
            first: self.first,
            count: self.count,
            cols: self.cols,
            col_start: self.col_start,
            stride16: false,
        }
    }
}

/// [`assign_clean`] on any CPU: rows compared with the previous grouped
/// row first, then hashed by [`column_set_hash`].
#[inline(always)]
fn assign_clean_scalar(src: &Csr, ncols: usize, w: &[f64]) -> Result<Assignment, Unclean> {
    let m = src.offsets.len() - 1;
    let mut gs = Groups::new(m);
    let mut prev: (&[u32], u32) = (&[], u32::MAX);
    for k in 0..m {
        let (cs, vs) = src.row(k);
        if cs.is_empty() {
            continue;
        }
        if w[k] == 0.0 {
            if !weightless_ok(cs, vs, ncols) {
                return Err(Unclean::Invalid);
            }
            continue;
        }
        let id = gs.assign_scalar(k, cs, prev, ncols)?;
        prev = (cs, id);
    }
    Ok(gs.done())
}

/// Groups rows already known valid, strictly increasing and over free
/// indices (the compact copy): as [`assign_clean_scalar`] without checks.
fn assign_any(src: &Csr, w: &[f64]) -> Assignment {
    let m = src.offsets.len() - 1;
    let mut gs = Groups::new(m);
    for k in 0..m {
        let cs = src.row(k).0;
        if w[k] == 0.0 || cs.is_empty() {
            continue;
        }
        let (cols, col_start) = (&gs.cols, &gs.col_start);
        let (id, new) = gs.table.find_or_insert(column_set_hash(cs), |id| {
            Groups::has(cols, col_start, id, cs)
        });
        gs.add(k, id, new, cs);
    }
    gs.done()
}

/// Odd lane multipliers of the 16-column hash (AVX-512 grouping passes).
const LANE_K: [u32; 16] = [
    0x9e37_79b1,
    0x85eb_ca77,
    0xc2b2_ae3d,
    0x27d4_eb2f,
    0x1656_67b1,
    0xd3a2_646d,
    0xfd70_46c5,
    0xb55a_4f09,
    0x8ebc_6af1,
    0x7fe3_1d2b,
    0x4cf5_ad43,
    0xa24b_aed5,
    0x68e3_1da5,
    0x3c6e_f373,
    0xe654_6b65,
    0x5bd1_e995,
];

/// [`assign_clean_scalar`] with rows of 16 columns in one AVX-512
/// register: checked (each lane below the next, the last below `ncols`),
/// compared with the previous row and with the group's columns (kept as
/// one register per group) in one compare each, hashed by a lane-wise
/// multiply and a sum spread by a 64-bit multiply (other lengths: the
/// scalar way).
///
/// # Safety
/// The CPU must support AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn assign_clean_avx512(src: &Csr, ncols: usize, w: &[f64]) -> Result<Assignment, Unclean> {
    use std::arch::x86_64::*;
    let m = src.offsets.len() - 1;
    let mut gs = Groups::new(m);
    // Each group's columns as one register when it has 16 (else all
    // `u32::MAX`, which no strictly increasing row equals), by id.
    let mut keys: Vec<__m512i> = Vec::new();
    // SAFETY: 16 values.
    let k1 = unsafe { _mm512_loadu_si512(LANE_K.as_ptr().cast()) };
    let mut prev: (&[u32], u32) = (&[], u32::MAX);
    // The last hashed 16-column row and its group.
    let (mut prev16, mut prev16_id) = (_mm512_set1_epi32(-1), u32::MAX);
    for k in 0..m {
        let (cs, vs) = src.row(k);
        if cs.is_empty() {
            continue;
        }
        if w[k] == 0.0 {
            if !weightless_ok(cs, vs, ncols) {
                return Err(Unclean::Invalid);
            }
            continue;
        }
        let id = if cs.len() == 16 {
            // SAFETY: `cs` holds 16 values.
            let v = unsafe { _mm512_loadu_si512(cs.as_ptr().cast()) };
            if _mm512_cmpneq_epi32_mask(v, prev16) == 0 {
                gs.add(k, prev16_id, false, cs);
                prev16_id
            } else {
                // SAFETY: lanes 0..15 read cs[1..16]; lane 15 is masked
                // off and not read.
                let next = unsafe { _mm512_maskz_loadu_epi32(0x7fff, cs.as_ptr().add(1).cast()) };
                if _mm512_mask_cmplt_epu32_mask(0x7fff, v, next) != 0x7fff
                    || cs[15] as usize >= ncols
                {
                    return Err(Unclean::Unsorted);
                }
                // Σ c_i K_i over the lanes (odd K_i: two sets that differ
                // in one column always differ), spread by a 64-bit
                // multiply.
                let x = _mm512_reduce_add_epi32(_mm512_mullo_epi32(v, k1)) as u32;
                let h = (u64::from(x) | (16 << 32)).wrapping_mul(0x9e37_79b9_7f4a_7c15);
                let (id, new) = gs
                    .table
                    .find_or_insert(h, |id| _mm512_cmpneq_epi32_mask(v, keys[id as usize]) == 0);
                if new {
                    keys.push(v);
                }
                gs.add(k, id, new, cs);
                (prev16, prev16_id) = (v, id);
                id
            }
        } else {
            let id = gs.assign_scalar(k, cs, prev, ncols)?;
            if keys.len() < gs.first.len() {
                keys.push(_mm512_set1_epi32(-1));
            }
            id
        };
        prev = (cs, id);
    }
    Ok(gs.done())
}

/// Whether row `k` starts at `len · k` for every `k` (one branch-free
/// pass).
fn uniform_offsets(offsets: &[usize], len: usize) -> bool {
    offsets
        .iter()
        .enumerate()
        .fold(0, |a, (k, &o)| a | (o ^ (len * k)))
        == 0
}

/// [`assign_clean_avx512`] for rows of exactly 16 entries each (row `k`
/// at `16 k`), in three short loops instead of one long one (each keeps
/// its few values in registers; fused, the same work ran at about half
/// the rate):
/// 1. per row, its check (strictly increasing, below `ncols`) folded into
///    one mask tested once at the end, and its hash as there;
/// 2. per row, its group: the previous row's when the hash is
///    the same, else the first group in the table with the same high hash
///    half (no exact compare on the way, so no branch waits for one);
/// 3. every grouped row compared with its group's first row, a mismatch
///    only recorded.
///
/// The same groups in the same order as [`assign_clean_avx512`]. `None`
/// when a row fails the check, two column sets shared a hash (1 in 2³²
/// per pair) or a row has no weight (its check differs): the general
/// pass then decides (and names any error).
///
/// # Safety
/// The CPU must support AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn assign_uniform16_avx512(src: &Csr, ncols: usize, w: &[f64]) -> Option<Assignment> {
    use std::arch::x86_64::*;
    let m = w.len();
    assert!(src.cols.len() == 16 * m && src.vals.len() == 16 * m);
    if w.iter().fold(false, |a, &x| a | (x == 0.0)) {
        return None;
    }
    let cp = src.cols.as_ptr();
    // SAFETY (every load of row k below): row k's 16 columns are in
    // `cols` (asserted above).
    let row = |k: usize| unsafe { _mm512_loadu_si512(cp.add(16 * k).cast()) };
    // SAFETY: 16 values.
    let k1 = unsafe { _mm512_loadu_si512(LANE_K.as_ptr().cast()) };
    let limit = _mm512_set1_epi32(ncols.min(u32::MAX as usize) as u32 as i32);
    let mut hashes: Vec<u64> = Vec::with_capacity(m);
    // Lanes that failed the check, over all rows.
    let mut bad: u16 = 0;
    for k in 0..m {
        let v = row(k);
        // Lane i < 15 against lane i + 1 (lane 15 against lane 0, masked
        // off), every lane below ncols.
        let next = _mm512_alignr_epi32::<1>(v, v);
        bad |= !(_mm512_mask_cmplt_epu32_mask(0x7fff, v, next) | 0x8000);
        bad |= !_mm512_cmplt_epu32_mask(v, limit);
        let x = _mm512_reduce_add_epi32(_mm512_mullo_epi32(v, k1)) as u32;
        hashes.push((u64::from(x) | (16 << 32)).wrapping_mul(0x9e37_79b9_7f4a_7c15));
    }
    if bad != 0 {
        return None;
    }
    let mut table = Table::new();
    let mut group = vec![0u32; m];
    let mut count: Vec<u32> = Vec::new();
    let mut first: Vec<u32> = Vec::new();
    // (No hash is 0: it has the length 16 in its high half before the
    // multiply by an odd constant.)
    let (mut prev_h, mut prev_id) = (0u64, u32::MAX);
    for (k, (&h, id_k)) in hashes.iter().zip(&mut group).enumerate() {
        let id = if h == prev_h {
            prev_id
        } else {
            let (id, new) = table.find_or_insert(h, |_| true);
            if new {
                first.push(k as u32);
                count.push(0);
            }
            (prev_h, prev_id) = (h, id);
            id
        };
        // SAFETY: every id is below count.len() (one count per id).
        unsafe { *count.get_unchecked_mut(id as usize) += 1 };
        *id_k = id;
    }
    // Lanes where a row differed from its group's first row.
    let mut collided: u16 = 0;
    for (k, &id) in group.iter().enumerate() {
        // SAFETY: every id is below first.len(), every first row below m.
        let f = unsafe { *first.get_unchecked(id as usize) } as usize;
        collided |= _mm512_cmpneq_epi32_mask(row(k), row(f));
    }
    if collided != 0 {
        return None;
    }
    let mut cols = Vec::with_capacity(16 * first.len());
    for &f in &first {
        cols.extend_from_slice(&src.cols[16 * f as usize..16 * f as usize + 16]);
    }
    let col_start = (0..=count.len()).map(|g| 16 * g).collect();
    Some(Assignment {
        group,
        first,
        count: count.into_iter().map(|c| c as usize).collect(),
        cols,
        col_start,
        stride16: true,
    })
}

#[inline(always)]
fn grouped_kernel<const FMA: bool>(
    g: &mut [f64],
    nf: usize,
    src: &Csr,
    w: &[f64],
    assignment: &Assignment,
) -> (GroupedRows, f64) {
    let Assignment {
        group,
        first,
        count,
        cols,
        col_start,
        stride16,
    } = assignment;
    let groups = first.len();
    let mut out = GroupedRows {
        col_start: col_start.clone(),
        cols: cols.clone(),
        member_start: Vec::with_capacity(groups + 1),
        val_start: Vec::with_capacity(groups + 1),
        member_row: Vec::new(),
        wv: Vec::new(),
    };
    let (mut m0, mut v0) = (0, 0);
    for (id, &n) in count.iter().enumerate() {
        out.member_start.push(m0);
        out.val_start.push(v0);
        m0 += n;
        v0 += n * (col_start[id + 1] - col_start[id]);
    }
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
    let mut bad = 0.0;
    for id in 0..groups {
        let cs = &out.cols[out.col_start[id]..out.col_start[id + 1]];
        let members = &out.member_row[out.member_start[id]..out.member_start[id + 1]];
        let wv = &mut out.wv;
        let l = cs.len();
        if let ([k], true) = (members, l != 16) {
            // One row (e.g. a Laplacian row): its products added straight
            // into `g`, the same products as the block kernels' (`w v_t`
            // times `v_u`, rounded, then added).
            bad += single_row(g, nf, cs, src.row(*k as usize).1, w[*k as usize], wv);
            continue;
        }
        // The 16- and 8-entry kernels write every entry the scatter reads
        // (`u ≥ t`); the general one accumulates into zeros.
        if l == 16 || l == 8 {
            local.resize(l * l, 0.0);
            local.truncate(l * l);
        } else {
            local.clear();
            local.resize(l * l, 0.0);
        }
        bad += match l {
            16 => {
                #[cfg(target_arch = "x86_64")]
                {
                    if std::arch::is_x86_feature_detected!("avx512f") {
                        // SAFETY: the CPU supports AVX-512F (checked above).
                        bad +=
                            unsafe { block16_avx512(&mut local, members, src, *stride16, w, wv) };
                        continue_scatter(g, nf, cs, &local);
                        continue;
                    }
                }
                block16::<FMA>(&mut local, members, src, w, wv)
            }
            8 => block_fixed::<FMA, 8>(&mut local, members, src, w, wv),
            _ => block_any::<FMA>(&mut local, l, members, src, w, wv),
        };
        continue_scatter(g, nf, cs, &local);
    }
    (out, bad)
}

/// A group of one row (columns `cs`, values `vs`, weight `wk`): `w v_t v_u`
/// (`u ≥ t`) added to `g` as [`continue_scatter`] adds a block, `w v` to
/// `wv`; returns `Σ (v − v)`.
#[inline(always)]
fn single_row(g: &mut [f64], nf: usize, cs: &[u32], vs: &[f64], wk: f64, wv: &mut Vec<f64>) -> f64 {
    let start = wv.len();
    wv.extend(vs.iter().map(|&y| wk * y));
    let s = &wv[start..];
    for (t, &st) in s.iter().enumerate() {
        let col = &mut g[cs[t] as usize * nf..(cs[t] as usize + 1) * nf];
        for (&c, &vu) in cs[t..].iter().zip(&vs[t..]) {
            col[c as usize] += st * vu;
        }
    }
    vs.iter().fold(0.0, |a, &y| a + (y - y))
}

/// Adds the lower triangle of a group's block (`l × l`, row `t` holding
/// entries `u ≥ t`) to `g`: entry `(cs[u], cs[t])` in column `cs[t]`.
/// 16 columns: [`scatter16`].
#[inline(always)]
fn continue_scatter(g: &mut [f64], nf: usize, cs: &[u32], local: &[f64]) {
    if let (Ok(cs), Some(local)) = (<&[u32; 16]>::try_from(cs), local.first_chunk::<256>()) {
        return scatter16(g, nf, cs, local);
    }
    let l = cs.len();
    // A group's columns increase: the last is the largest.
    let Some(&top) = cs.last() else { return };
    assert!((top as usize) < nf && g.len() >= nf * nf && local.len() >= l * l);
    for (t, lt) in local.chunks_exact(l).enumerate() {
        let col = &mut g[cs[t] as usize * nf..(cs[t] as usize + 1) * nf];
        for (&c, &x) in cs[t..].iter().zip(&lt[t..]) {
            // SAFETY: c ≤ top < nf = col.len() (checked above).
            unsafe { *col.get_unchecked_mut(c as usize) += x };
        }
    }
}

/// [`continue_scatter`] of a 16-column group with constant loop bounds:
/// the 136 updates unrolled into straight-line code (the 16 inner loops
/// of lengths 16 … 1 each ended in a mispredicted branch).
#[inline(always)]
fn scatter16(g: &mut [f64], nf: usize, cs: &[u32; 16], local: &[f64; 256]) {
    let top = cs[15] as usize;
    assert!(cs.iter().all(|&c| c as usize <= top) && top < nf && g.len() >= nf * nf);
    for t in 0..16 {
        let col = cs[t] as usize * nf;
        for u in t..16 {
            // SAFETY: col + cs[u] < nf² (every column ≤ top < nf, above).
            unsafe { *g.get_unchecked_mut(col + cs[u] as usize) += local[16 * t + u] };
        }
    }
}

/// [`block16`] in AVX-512 registers: the 24 accumulators (rows `t < 8`
/// of the block as two vectors, rows `t ≥ 8` as one) stay in registers
/// over all the members; each member is two loads, two multiplies
/// (`w_k v`, stored as its weighted copy), 16 broadcasts of its own
/// values from memory (no shuffles on the multiply-add ports) and 24
/// fused multiply-adds `v_t · (w_k v)`. The same operations in the same
/// order as [`block16`] with `FMA`, so the same bits.
///
/// The values are not checked on the way: each `v_t` reaches the block's
/// diagonal entry `Σ w_k v_t²` (weights positive), which is NaN or
/// infinite whenever some `v_t` is, so only a group whose diagonal is not
/// finite has its members' values summed as `Σ (v − v)` (a finite but
/// huge value can overflow the diagonal; the sum tells them apart).
///
/// # Safety
/// The CPU must support AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn block16_avx512(
    local: &mut [f64],
    members: &[u32],
    src: &Csr,
    stride16: bool,
    w: &[f64],
    wv: &mut Vec<f64>,
) -> f64 {
    use std::arch::x86_64::*;
    // Rows at 16 k: addressed without reading the offsets (one load
    // less on each member's address chain).
    assert!(!stride16 || src.vals.len() == 16 * w.len());
    let z = _mm512_setzero_pd();
    let mut lo = [[z; 2]; 8];
    let mut hi = [z; 8];
    let base = wv.len();
    wv.reserve(16 * members.len());
    // SAFETY: `wv` has room for the members' 16 values each (reserved
    // above); every one is written before `set_len` below.
    let out = unsafe { wv.as_mut_ptr().add(base) };
    for (i, &k) in members.iter().enumerate() {
        let k = k as usize;
        let row = if stride16 {
            &src.vals[16 * k..16 * k + 16]
        } else {
            src.row(k).1
        };
        let Ok(v) = <&[f64; 16]>::try_from(row) else {
            unreachable!("a group's rows have its length")
        };
        // SAFETY: `v` holds 16 values, `dst` has room for 16.
        let dst = unsafe { out.add(16 * i) };
        let (v0, v1) = unsafe {
            (
                _mm512_loadu_pd(v.as_ptr()),
                _mm512_loadu_pd(v.as_ptr().add(8)),
            )
        };
        let wk = _mm512_set1_pd(w[k]);
        let (s0, s1) = (_mm512_mul_pd(wk, v0), _mm512_mul_pd(wk, v1));
        // SAFETY: as above.
        unsafe {
            _mm512_storeu_pd(dst, s0);
            _mm512_storeu_pd(dst.add(8), s1);
        }
        // Broadcasts of the row's own values (loads from memory, no
        // shuffles competing with the multiply-adds).
        for (t, a) in lo.iter_mut().enumerate() {
            let vt = _mm512_set1_pd(v[t]);
            a[0] = _mm512_fmadd_pd(vt, s0, a[0]);
            a[1] = _mm512_fmadd_pd(vt, s1, a[1]);
        }
        for (t, a) in hi.iter_mut().enumerate() {
            let vt = _mm512_set1_pd(v[8 + t]);
            *a = _mm512_fmadd_pd(vt, s1, *a);
        }
    }
    // SAFETY: the members' values were all written.
    unsafe { wv.set_len(base + 16 * members.len()) };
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
    let diagonal = (0..16).fold(0.0, |a, t| a + (local[17 * t] - local[17 * t]));
    if diagonal == 0.0 {
        return 0.0;
    }
    members.iter().fold(0.0, |a, &k| {
        src.row(k as usize).1.iter().fold(a, |a, &y| a + (y - y))
    })
}

/// Whether two column sets are equal (branch-free over the entries; 16
/// columns as fixed-size arrays, which the compiler unrolls into vector
/// compares).
#[inline(always)]
fn same_columns(a: &[u32], b: &[u32]) -> bool {
    if let (Ok(x), Ok(y)) = (<&[u32; 16]>::try_from(a), <&[u32; 16]>::try_from(b)) {
        return x.iter().zip(y).fold(0, |acc, (p, q)| acc | (p ^ q)) == 0;
    }
    a.len() == b.len() && a.iter().zip(b).fold(0, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// The block `Σ_k w_k v_k v_kᵀ` (row `t` at `local[16 t..]`, entries
/// `u ≥ t` exact, the others partial; entry `(t, u)` summed as
/// `v_t · (w_k v_u)`) of rows of 16 entries, and their weighted copies in
/// `wv`: rows `t < 8` of the block as two vectors, rows `t ≥ 8` as one
/// (`u ≥ 8`), all held in registers over the members.
#[inline(always)]
fn block16<const FMA: bool>(
    local: &mut [f64],
    members: &[u32],
    src: &Csr,
    w: &[f64],
    wv: &mut Vec<f64>,
) -> f64 {
    let mut lo = [[0.0f64; 16]; 8];
    let mut hi = [[0.0f64; 8]; 8];
    let mut bad = [0.0f64; 16];
    for &k in members {
        let k = k as usize;
        let Ok(v) = <&[f64; 16]>::try_from(src.row(k).1) else {
            unreachable!("a group's rows have its length")
        };
        let wk = w[k];
        let mut s = [0.0f64; 16];
        for ((x, &y), b) in s.iter_mut().zip(v).zip(&mut bad) {
            *x = wk * y;
            *b += y - y;
        }
        wv.extend_from_slice(&s);
        for (a, &vt) in lo.iter_mut().zip(&v[..8]) {
            for (x, &su) in a.iter_mut().zip(&s) {
                *x = madd::<FMA>(vt, su, *x);
            }
        }
        for (a, &vt) in hi.iter_mut().zip(&v[8..]) {
            for (x, &su) in a.iter_mut().zip(&s[8..]) {
                *x = madd::<FMA>(vt, su, *x);
            }
        }
    }
    for (t, a) in lo.iter().enumerate() {
        local[16 * t..16 * t + 16].copy_from_slice(a);
    }
    for (t, a) in hi.iter().enumerate() {
        local[16 * (t + 8) + 8..16 * (t + 9)].copy_from_slice(a);
    }
    bad.iter().sum()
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
) -> f64 {
    let mut acc = [[0.0f64; L]; L];
    let mut bad = [0.0f64; L];
    for &k in members {
        let k = k as usize;
        let Ok(v) = <&[f64; L]>::try_from(src.row(k).1) else {
            unreachable!("a group's rows have its length")
        };
        let wk = w[k];
        let mut s = [0.0f64; L];
        for ((x, &y), b) in s.iter_mut().zip(v).zip(&mut bad) {
            *x = wk * y;
            *b += y - y;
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
    bad.iter().sum()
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
) -> f64 {
    let mut bad = 0.0;
    for &k in members {
        let k = k as usize;
        let (wk, vs) = (w[k], src.row(k).1);
        bad += vs.iter().fold(0.0, |a, &y| a + (y - y));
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
    bad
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

/// A hash of a column set: its columns two at a time as 64-bit words,
/// each xor-ed in and mixed by a multiply and a rotation, the length
/// first and a final xor-shift multiply.
#[inline(always)]
fn column_set_hash(cs: &[u32]) -> u64 {
    const K: u64 = 0x9e37_79b9_7f4a_7c15;
    let pairs = cs.chunks_exact(2);
    let tail = pairs.remainder().first().map_or(0, |&c| u64::from(c) + 1);
    let mut h = (cs.len() as u64).wrapping_mul(K);
    for p in pairs {
        h = (h ^ (u64::from(p[0]) | u64::from(p[1]) << 32))
            .wrapping_mul(K)
            .rotate_left(29);
    }
    let x = (h ^ tail).wrapping_mul(K);
    (x ^ (x >> 32)).wrapping_mul(K)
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
            // Duplicates merged in place: `kept` entries so far.
            let mut kept = 0;
            for i in 0..row.len() {
                if kept > 0 && row[kept - 1].0 == row[i].0 {
                    row[kept - 1].1 += row[i].1;
                } else {
                    row[kept] = row[i];
                    kept += 1;
                }
            }
            idx.truncate(start + kept);
        }
        offsets.push(idx.len());
    }
    let (cols, vals) = idx.into_iter().unzip();
    (offsets, cols, vals)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two 16-column sets with the same hash (lanes 14 and 15 moved so
    /// that their multipliers cancel mod 2³²) are not merged: the fast
    /// pass sees the mismatch and declines, and the exact pass it falls
    /// back to gives them two groups.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn hash_collisions_fall_back_to_the_exact_pass() {
        if !std::arch::is_x86_feature_detected!("avx512f") {
            return;
        }
        // inv(K15) mod 2^32 by Newton's iteration (K15 odd).
        let k15 = LANE_K[15];
        let mut inv = k15;
        for _ in 0..5 {
            inv = inv.wrapping_mul(2u32.wrapping_sub(k15.wrapping_mul(inv)));
        }
        assert_eq!(k15.wrapping_mul(inv), 1);
        let d15 = LANE_K[14].wrapping_neg().wrapping_mul(inv);
        let a: Vec<u32> = (0..16).collect();
        let mut b = a.clone();
        b[14] += 1;
        b[15] += d15;
        assert!(b[15] > b[14] && b[15] < u32::MAX);
        let cols: Vec<u32> = [a.clone(), b, a].concat();
        let offsets: Vec<usize> = (0..=3).map(|k| 16 * k).collect();
        let vals = vec![1.0; 48];
        let src = Csr {
            offsets: &offsets,
            cols: &cols,
            vals: &vals,
        };
        let w = [1.0; 3];
        let ncols = u32::MAX as usize;
        // SAFETY: the CPU supports AVX-512F (checked above).
        assert!(unsafe { assign_uniform16_avx512(&src, ncols, &w) }.is_none());
        let Some(Ok(exact)) = assign_clean(&src, ncols, &w) else {
            panic!("the exact pass groups valid rows")
        };
        assert_eq!(exact.group, [0, 1, 0]);
        assert_eq!(exact.count, [2, 1]);
        // Two sets without a collision: the fast pass takes them.
        let two: Vec<u32> = (0..32).collect();
        let src = Csr {
            offsets: &offsets[..3],
            cols: &two,
            vals: &vals[..32],
        };
        // SAFETY: as above.
        let fast = unsafe { assign_uniform16_avx512(&src, ncols, &w[..2]) }.unwrap();
        assert_eq!(fast.group, [0, 1]);
        assert_eq!(fast.first, [0, 1]);
    }
}
