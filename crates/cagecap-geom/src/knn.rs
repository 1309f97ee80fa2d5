//! Nearest neighbours in point sets: k-nearest and radius queries.
//!
//! [`KdTree`] is a kd-tree (Bentley 1975, "Multidimensional binary search
//! trees used for associative searching"; queries after Friedman, Bentley &
//! Finkel 1977) over `f64` points. Points get a tree of their own rather than
//! going through the triangle [`TriangleBvh`](crate::bvh::TriangleBvh):
//! median splits along the widest axis give a balanced tree in O(n log n)
//! with no surface-area heuristic to evaluate, splitting planes are exact
//! `f64` coordinates (no `f32` boxes to make conservative), a node is one
//! plane (16 bytes instead of a 48-byte box), and the pruning bound is a
//! single subtraction. Leaves also keep the tight box of their points, a
//! second, sharper bound checked before a leaf's points are scanned. Used
//! for correspondences in registration (§4.3) and for neighbourhoods of
//! oriented point clouds (§4.3.2).
//!
//! Leaves are large (up to 64 points, about 40 on crane frame 0) because
//! their scan is cheap and the descent is not: a leaf's coordinates are
//! stored per axis and its distances² computed eight at a time in SIMD
//! lanes, with one mask against the pruning radius². With AVX-512 the
//! sorted k-best list (k ≤ 16) lives in registers and a pair is inserted
//! without a branch (`knn/avx512.rs`); the descent pushes deferred children
//! without a branch too. [`KdTree::knn_many`] takes its queries in Morton
//! order and starts each search with the radius² within which the previous
//! query's k neighbours all lie, a bound on the new k-th distance² that
//! prunes from the first leaf on.
//!
//! Results are deterministic: neighbours are ordered by distance and then by
//! index, and pruning never discards a tie, so the answer is the unique
//! k smallest `(distance, index)` pairs whatever the tree, the query order,
//! the instruction set or the thread count.

use crate::isa::Isa;
use crate::{Error, Result};
use rayon::prelude::*;

#[cfg(target_arch = "x86_64")]
mod avx512;

/// Most points per leaf: small enough to prune well, large enough to
/// amortize the descent (on crane frame 0, with the AVX-512 register list,
/// leaves of at most 16, 32 and 64 points cost 29, 24.5 and 22.5 ms of one
/// thread's CPU per 20 000 k = 10 queries on a loaded host; 96 the same as
/// 64).
const LEAF_SIZE: usize = 64;

/// One node: a leaf holds `[lo, hi)` of the reordered points; an inner node
/// splits at `split` along `axis`, children `left` (coordinates ≤ split) and
/// `left + 1` (coordinates ≥ split).
#[derive(Debug, Clone, Copy)]
struct KdNode {
    split: f64,
    lo: u32,
    hi: u32,
    left: u32,
    /// 0, 1, 2 for inner nodes, `LEAF` for leaves.
    axis: u8,
}

const LEAF: u8 = 3;

/// A kd-tree over a point set for exact nearest-neighbour queries in `f64`.
#[derive(Debug, Clone)]
pub struct KdTree {
    nodes: Vec<KdNode>,
    /// Point coordinates in tree order, one array per axis (a leaf's
    /// distances are computed [`LANES`] points at a time, in SIMD lanes),
    /// followed by `LANES` NaNs so that the last group of any leaf can be
    /// loaded whole.
    coords: [Vec<f64>; 3],
    /// Original index of each point in tree order.
    index: Vec<u32>,
    /// Per node, the tight bounding box `[min, max]` of a leaf's points;
    /// all of space for inner nodes (so that [`KdTree::leaf_bound`] gives 0
    /// there and the descent can take it for every far child).
    leaf_boxes: Vec<[[f64; 3]; 2]>,
    /// Tree-order position of each original point (the inverse of `index`).
    position: Vec<u32>,
    /// The bounding box `[min, max]` of all points.
    bounds: [[f64; 3]; 2],
}

/// The result of [`KdTree::knn_many`]: `k` neighbours per query in one flat
/// buffer each, row `i` at `i*k .. (i+1)*k`, sorted by distance then index.
#[derive(Debug, Clone, PartialEq)]
pub struct Neighbors {
    /// Neighbours per query.
    pub k: usize,
    /// Point indices, `queries × k`.
    pub indices: Vec<u32>,
    /// Euclidean distances, `queries × k`.
    pub distances: Vec<f64>,
}

impl Neighbors {
    /// The neighbours of query `i` as `(indices, distances)`.
    pub fn row(&self, i: usize) -> (&[u32], &[f64]) {
        let r = i * self.k..(i + 1) * self.k;
        (&self.indices[r.clone()], &self.distances[r])
    }
}

impl KdTree {
    /// Builds the tree by recursive median splits along the widest axis of
    /// each node's points. Errors on an empty set, a non-finite point (named
    /// by index) or more than `u32::MAX` points.
    pub fn new(points: &[[f64; 3]]) -> Result<Self> {
        if points.is_empty() {
            return Err(Error::Invalid(
                "cannot build a kd-tree over an empty point set".into(),
            ));
        }
        if points.len() > u32::MAX as usize {
            return Err(Error::Invalid(format!(
                "{} points exceed the u32 index range",
                points.len()
            )));
        }
        if let Some((i, p)) = points
            .iter()
            .enumerate()
            .find(|(_, p)| !p.iter().all(|c| c.is_finite()))
        {
            return Err(Error::Invalid(format!(
                "point {i} has a non-finite coordinate {p:?}"
            )));
        }
        let mut order: Vec<(u32, [f64; 3])> = points
            .iter()
            .enumerate()
            .map(|(i, &p)| (i as u32, p))
            .collect();
        let mut nodes = Vec::with_capacity(2 * points.len() / LEAF_SIZE + 1);
        nodes.push(KdNode {
            split: 0.0,
            lo: 0,
            hi: points.len() as u32,
            left: 0,
            axis: LEAF,
        });
        let mut stack = vec![0usize];
        while let Some(n) = stack.pop() {
            let (lo, hi) = (nodes[n].lo as usize, nodes[n].hi as usize);
            if hi - lo <= LEAF_SIZE {
                continue;
            }
            let slice = &mut order[lo..hi];
            let mut bmin = [f64::INFINITY; 3];
            let mut bmax = [f64::NEG_INFINITY; 3];
            for (_, p) in slice.iter() {
                for k in 0..3 {
                    bmin[k] = bmin[k].min(p[k]);
                    bmax[k] = bmax[k].max(p[k]);
                }
            }
            let axis = (0..3)
                .max_by(|&a, &b| (bmax[a] - bmin[a]).total_cmp(&(bmax[b] - bmin[b])))
                .unwrap_or(0);
            if bmax[axis] == bmin[axis] {
                // All points coincide: keep them in one leaf.
                continue;
            }
            let mid = slice.len() / 2;
            slice.select_nth_unstable_by(mid, |a, b| {
                a.1[axis].total_cmp(&b.1[axis]).then(a.0.cmp(&b.0))
            });
            let split = slice[mid].1[axis];
            let left = nodes.len();
            nodes[n].axis = axis as u8;
            nodes[n].split = split;
            nodes[n].left = left as u32;
            let m = (lo + mid) as u32;
            nodes.push(KdNode {
                split: 0.0,
                lo: lo as u32,
                hi: m,
                left: 0,
                axis: LEAF,
            });
            nodes.push(KdNode {
                split: 0.0,
                lo: m,
                hi: hi as u32,
                left: 0,
                axis: LEAF,
            });
            stack.push(left);
            stack.push(left + 1);
        }
        let leaf_boxes = nodes
            .iter()
            .map(|n| {
                // All of space for inner nodes (a bound of 0).
                let mut b = [[f64::NEG_INFINITY; 3], [f64::INFINITY; 3]];
                if n.axis == LEAF {
                    b = [[f64::INFINITY; 3], [f64::NEG_INFINITY; 3]];
                    for (_, p) in &order[n.lo as usize..n.hi as usize] {
                        for k in 0..3 {
                            b[0][k] = b[0][k].min(p[k]);
                            b[1][k] = b[1][k].max(p[k]);
                        }
                    }
                }
                b
            })
            .collect();
        let mut bounds = [[f64::INFINITY; 3], [f64::NEG_INFINITY; 3]];
        for p in points {
            for a in 0..3 {
                bounds[0][a] = bounds[0][a].min(p[a]);
                bounds[1][a] = bounds[1][a].max(p[a]);
            }
        }
        let mut position = vec![0u32; points.len()];
        for (j, o) in order.iter().enumerate() {
            position[o.0 as usize] = j as u32;
        }
        Ok(KdTree {
            bounds,
            position,
            nodes,
            leaf_boxes,
            coords: [0, 1, 2].map(|k| {
                order
                    .iter()
                    .map(|o| o.1[k])
                    .chain([f64::NAN; LANES])
                    .collect()
            }),
            index: order.iter().map(|o| o.0).collect(),
        })
    }

    /// Number of points indexed.
    pub fn len(&self) -> usize {
        self.index.len()
    }

    /// Always `false`: [`KdTree::new`] rejects empty sets.
    pub fn is_empty(&self) -> bool {
        self.index.is_empty()
    }

    /// The nearest point to `q` as `(index, distance)` (smallest index among
    /// equally near points); `None` when `q` is not finite.
    pub fn nearest(&self, q: [f64; 3]) -> Option<(u32, f64)> {
        self.knn(q, 1).first().copied()
    }

    /// The `k` nearest points to `q` as `(index, distance)`, sorted by
    /// distance then index. Fewer when the tree holds fewer than `k` points;
    /// empty when `k == 0` or `q` is not finite.
    ///
    /// Depth-first descent into the child on `q`'s side first, visiting the
    /// other child only when the splitting plane is no farther than the
    /// current k-th neighbour (Friedman, Bentley & Finkel 1977).
    pub fn knn(&self, q: [f64; 3], k: usize) -> Vec<(u32, f64)> {
        if k == 0 || !q.iter().all(|c| c.is_finite()) {
            return Vec::new();
        }
        let k = k.min(self.len());
        let mut best = vec![EMPTY; k];
        self.search_knn(
            q,
            &mut KBest::new(&mut best, f64::INFINITY),
            &mut Vec::new(),
        );
        best.into_iter().map(|(d2, i)| (i, d2.sqrt())).collect()
    }

    /// [`knn`](Self::knn) for many queries, in parallel (rayon), into one
    /// flat buffer ([`Neighbors`]); the result does not depend on the thread
    /// count. Errors when `k == 0`, `k` exceeds the number of points, or a
    /// query is not finite (named by index).
    ///
    /// The queries are searched in Morton order (Morton 1966; 10 bits per
    /// axis over the points' box), in runs of 256 per task; each
    /// search after the first of a run starts with the pruning radius²
    /// `r0 = max_j |p_j − q|²` over the previous query's neighbours `p_j`:
    /// k points lie within it, so it bounds the k-th distance² from above,
    /// and as a computed distance² of real points it prunes no tie.
    pub fn knn_many(&self, queries: &[[f64; 3]], k: usize) -> Result<Neighbors> {
        if k == 0 {
            return Err(Error::Invalid("k-nearest neighbours need k ≥ 1".into()));
        }
        if k > self.len() {
            return Err(Error::Invalid(format!(
                "asked for {k} nearest neighbours but the tree holds only {} points",
                self.len()
            )));
        }
        if let Some((i, q)) = queries
            .iter()
            .enumerate()
            .find(|(_, q)| !q.iter().all(|c| c.is_finite()))
        {
            return Err(Error::Invalid(format!(
                "query {i} has a non-finite coordinate {q:?}"
            )));
        }
        Ok(self.knn_many_on(queries, k, Isa::detect()))
    }

    /// [`knn_many`](Self::knn_many) for valid arguments (`1 ≤ k ≤ len`,
    /// finite queries) on the instruction set `isa`.
    fn knn_many_on(&self, queries: &[[f64; 3]], k: usize, isa: Isa) -> Neighbors {
        let m = queries.len();
        // Queries in Morton order (10 bits per axis over the points' box,
        // query index breaking ties): consecutive queries are near, so the
        // previous query's neighbours bound the next one's k-th distance.
        let [blo, bhi] = self.bounds;
        let scale = [0, 1, 2].map(|a| {
            let w = bhi[a] - blo[a];
            if w > 0.0 { 1023.0 / w } else { 0.0 }
        });
        let mut keys: Vec<u64> = queries
            .par_iter()
            .enumerate()
            .map(|(j, q)| {
                let cell =
                    [0, 1, 2].map(|a| ((q[a] - blo[a]) * scale[a]).clamp(0.0, 1023.0) as u64);
                (morton3(cell) << 32) | j as u64
            })
            .collect();
        keys.par_sort_unstable();
        let mut found = vec![EMPTY; m * k];
        found
            .par_chunks_mut(k * CHAIN)
            .zip(keys.par_chunks(CHAIN))
            .for_each_init(Vec::new, |stack, (rows, chain)| {
                let mut prev: Option<&[(f64, u32)]> = None;
                for (best, &key) in rows.chunks_exact_mut(k).zip(chain) {
                    let q = queries[(key & 0xffff_ffff) as usize];
                    // Every neighbour of the previous query is within r0.
                    let r0 = prev.map_or(f64::INFINITY, |p| {
                        p.iter()
                            .map(|&(_, i)| self.dist2_to(self.position[i as usize] as usize, q))
                            .fold(0.0, larger)
                    });
                    self.search_into(isa, q, best, stack, r0);
                    prev = Some(best);
                }
            });
        // Back to the caller's order.
        let mut rank = vec![0u32; m];
        for (r, &key) in keys.iter().enumerate() {
            rank[(key & 0xffff_ffff) as usize] = r as u32;
        }
        let mut indices = vec![0u32; m * k];
        let mut distances = vec![0.0f64; m * k];
        indices
            .par_chunks_mut(k)
            .zip(distances.par_chunks_mut(k))
            .zip(rank.par_iter())
            .for_each(|((idx, dist), &r)| {
                let row = &found[r as usize * k..(r as usize + 1) * k];
                for (j, &(d2, i)) in row.iter().enumerate() {
                    idx[j] = i;
                    dist[j] = d2.sqrt();
                }
            });
        Neighbors {
            k,
            indices,
            distances,
        }
    }

    /// Every point within distance `r` of `q` (inclusive) as `(index,
    /// distance)`, sorted by distance then index; empty when `q` or `r` is
    /// not finite or `r < 0`.
    pub fn within_radius(&self, q: [f64; 3], r: f64) -> Vec<(u32, f64)> {
        let mut out: Vec<(f64, u32)> = Vec::new();
        if !(r >= 0.0) || !r.is_finite() || !q.iter().all(|c| c.is_finite()) {
            return Vec::new();
        }
        let r2 = r * r;
        let mut stack = vec![0u32];
        while let Some(n) = stack.pop() {
            let node = &self.nodes[n as usize];
            if node.axis == LEAF {
                for j in node.lo..node.hi {
                    let d2 = self.dist2_to(j as usize, q);
                    if d2 <= r2 {
                        out.push((d2, self.index[j as usize]));
                    }
                }
                continue;
            }
            let diff = q[node.axis as usize] - node.split;
            if diff <= 0.0 || diff * diff <= r2 {
                stack.push(node.left);
            }
            if diff >= 0.0 || diff * diff <= r2 {
                stack.push(node.left + 1);
            }
        }
        out.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        out.into_iter().map(|(d2, i)| (i, d2.sqrt())).collect()
    }

    /// Squared distance from point `j` (tree order) to `q`, rounded as
    /// [`dist2`].
    #[inline]
    fn dist2_to(&self, j: usize, q: [f64; 3]) -> f64 {
        let [x, y, z] = &self.coords;
        dist2([x[j], y[j], z[j]], q)
    }

    /// k-nearest search from the root into `best` (k = `best.len()` ≤ number
    /// of points, every slot [`EMPTY`]), leaving there the k smallest
    /// `(d², index)` pairs in ascending order. `best[k − 1].0` is the
    /// pruning radius² throughout: ∞ until k points have been met.
    ///
    /// Depth-first, near child first, with an explicit stack of deferred far
    /// children. Each deferred child carries the squared distance from `q`
    /// to its cell, `Σ off²` (Arya & Mount 1993, "Algorithms for fast vector
    /// quantization": the per-axis offsets `off` to the cell, updated one
    /// axis at a time), and is visited only when that bound does not exceed
    /// the current k-th distance. The bound is rounded as [`dist2`] (same
    /// terms, same order; rounding is monotone), so it never exceeds the
    /// computed distance of a point in the cell and no tie is ever pruned:
    /// the result is the unique k smallest `(d², index)` pairs.
    #[inline(always)]
    fn search_knn<L: KList>(&self, q: [f64; 3], list: &mut L, stack: &mut Vec<Deferred>) {
        // At most one deferred child per level of the current path, and
        // median splits keep the depth ≤ 33 (see `STACK`).
        if stack.len() < STACK {
            stack.resize(
                STACK,
                Deferred {
                    node: 0,
                    off: [0.0; 3],
                    bound: 0.0,
                },
            );
        }
        let mut top = 0usize;
        let mut cur = 0u32;
        let mut off = [0.0f64; 3];
        loop {
            let node = &self.nodes[cur as usize];
            if node.axis == LEAF {
                if self.leaf_bound(cur as usize, q) <= list.radius() {
                    list.scan_leaf(self, node.lo as usize, node.hi as usize, q);
                }
            } else {
                let axis = node.axis as usize;
                let diff = q[axis] - node.split;
                // Near child: left (0) when q is below the plane, else right.
                let right = (diff >= 0.0) as u32;
                let (near, far) = (node.left + right, node.left + 1 - right);
                let mut far_off = off;
                far_off[axis] = diff;
                // The cell bound, sharpened by the tight box when the far
                // child is a leaf (an inner node's box is all of space:
                // bound 0), all without a branch.
                let bound = larger(
                    far_off[0] * far_off[0] + far_off[1] * far_off[1] + far_off[2] * far_off[2],
                    self.leaf_bound(far as usize, q),
                );
                // Pushed without a branch: written always, kept when within
                // reach.
                stack[top] = Deferred {
                    node: far,
                    off: far_off,
                    bound,
                };
                top += (bound <= list.radius()) as usize;
                cur = near;
                continue;
            }
            // Next deferred child still within reach.
            loop {
                if top == 0 {
                    return;
                }
                top -= 1;
                let next = stack[top];
                if next.bound <= list.radius() {
                    cur = next.node;
                    off = next.off;
                    break;
                }
            }
        }
    }

    /// The k nearest points to `q` into `best` (k = `best.len()` ≤ number
    /// of points) by [`search_knn`](Self::search_knn) on the instruction set
    /// `isa`, `r0` bounding the k-th distance² from above (there are at
    /// least k points within it; ∞ when nothing is known). Every path makes
    /// the same exact selection, so the result is the same.
    fn search_into(
        &self,
        isa: Isa,
        q: [f64; 3],
        best: &mut [(f64, u32)],
        stack: &mut Vec<Deferred>,
        r0: f64,
    ) {
        match isa {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `Isa::detect` chose AVX-512F only when the CPU has it.
            Isa::Avx512 if best.len() <= avx512::MAX_K => unsafe {
                self.search_avx512(q, best, stack, r0)
            },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `Isa::detect` chose AVX2 (or AVX-512F, which implies
            // it) only when the CPU has it.
            Isa::Avx2 | Isa::Avx512 => unsafe { self.search_avx2(q, best, stack, r0) },
            Isa::Portable => {
                best.fill(EMPTY);
                self.search_knn(q, &mut KBest::new(best, r0), stack);
            }
        }
    }

    /// The portable search compiled for AVX2 (the same operations).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn search_avx2(
        &self,
        q: [f64; 3],
        best: &mut [(f64, u32)],
        stack: &mut Vec<Deferred>,
        r0: f64,
    ) {
        best.fill(EMPTY);
        self.search_knn(q, &mut KBest::new(best, r0), stack);
    }

    /// The search with the k-best list in AVX-512 registers.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn search_avx512(
        &self,
        q: [f64; 3],
        best: &mut [(f64, u32)],
        stack: &mut Vec<Deferred>,
        r0: f64,
    ) {
        // SAFETY: this function runs only where AVX-512F is available.
        let mut list = unsafe { avx512::RegBest::new(best.len(), r0) };
        self.search_knn(q, &mut list, stack);
        list.write(best);
    }

    /// Squared distance from `q` to the tight box of leaf `node`: a lower
    /// bound of its points' distances, rounded as [`dist2`] (monotone), so
    /// ties survive.
    #[inline]
    fn leaf_bound(&self, node: usize, q: [f64; 3]) -> f64 {
        let [lo, hi] = &self.leaf_boxes[node];
        let mut bd = [0.0f64; 3];
        for a in 0..3 {
            bd[a] = larger(larger(lo[a] - q[a], q[a] - hi[a]), 0.0);
        }
        bd[0] * bd[0] + bd[1] * bd[1] + bd[2] * bd[2]
    }
}

/// A k-best list being filled: the `len` pairs found so far (sorted by
/// distance² then index, the remaining slots [`EMPTY`]) and the pruning
/// radius², the smaller of a known bound on the k-th distance² and the
/// k-th distance² once `k` pairs are in.
struct KBest<'a> {
    best: &'a mut [(f64, u32)],
    len: usize,
    radius: f64,
}

/// A k-best list that a search fills: its pruning radius and the scan of
/// one leaf's points into it.
trait KList {
    /// The current pruning radius²: no point farther can enter.
    fn radius(&self) -> f64;
    /// Offers the points `lo..hi` (tree order) of a leaf of `tree` within
    /// the radius.
    fn scan_leaf(&mut self, tree: &KdTree, lo: usize, hi: usize, q: [f64; 3]);
}

impl<'a> KBest<'a> {
    /// An empty list over `best` (every slot [`EMPTY`]) whose k-th
    /// distance² is known to be at most `r0`.
    fn new(best: &'a mut [(f64, u32)], r0: f64) -> Self {
        KBest {
            best,
            len: 0,
            radius: r0,
        }
    }
}

impl KList for KBest<'_> {
    #[inline(always)]
    fn radius(&self) -> f64 {
        self.radius
    }

    /// Offers the points `lo..hi` (tree order) of a leaf to the list,
    /// eight at a time: distances² in lanes (the expression of [`dist2`]),
    /// then only those within the radius on entry to the eight are offered.
    #[inline(always)]
    fn scan_leaf(&mut self, tree: &KdTree, lo: usize, hi: usize, q: [f64; 3]) {
        let [xs, ys, zs] = &tree.coords;
        for at in (lo..hi).step_by(LANES) {
            // Lanes past the leaf (the next leaf's points or the padding)
            // are computed and masked off.
            let (cx, cy, cz) = (
                &xs[at..at + LANES],
                &ys[at..at + LANES],
                &zs[at..at + LANES],
            );
            let mut d2 = [0.0f64; LANES];
            for l in 0..LANES {
                let (dx, dy, dz) = (cx[l] - q[0], cy[l] - q[1], cz[l] - q[2]);
                d2[l] = dx * dx + dy * dy + dz * dz;
            }
            let radius = self.radius;
            let mut mask = 0u32;
            for (l, &d) in d2.iter().enumerate() {
                mask |= ((d <= radius) as u32) << l;
            }
            if hi - at < LANES {
                mask &= (1u32 << (hi - at)) - 1;
            }
            while mask != 0 {
                let j = mask.trailing_zeros() as usize;
                mask &= mask - 1;
                self.offer(d2[j], tree.index[at + j]);
            }
        }
    }
}

impl KBest<'_> {
    /// Inserts `(d2, i)` when it comes before the last pair of a full list
    /// (or fits, while the list fills), dropping the pair that falls off.
    /// Insertion from the back, shifting only real pairs: the list is short
    /// (k). A branch-free insertion (count the pairs before, shift every
    /// lane) and a `copy_within` shift were both measured slower for k = 10,
    /// and so were leaf blocks padded to a fixed 16 lanes.
    #[inline(always)]
    fn offer(&mut self, d2: f64, i: u32) {
        if !(d2 <= self.radius) {
            return;
        }
        let k = self.best.len();
        let best = &mut *self.best;
        let mut pos = self.len.min(k - 1);
        let last = best[pos];
        if !(d2 < last.0 || (d2 == last.0 && i < last.1)) {
            return;
        }
        // Farther pairs first (one comparison each), then the rare equally
        // far ones with a larger index.
        while pos > 0 && best[pos - 1].0 > d2 {
            best[pos] = best[pos - 1];
            pos -= 1;
        }
        while pos > 0 && best[pos - 1].0 == d2 && best[pos - 1].1 > i {
            best[pos] = best[pos - 1];
            pos -= 1;
        }
        best[pos] = (d2, i);
        self.len += 1;
        if self.len >= k {
            self.radius = smaller(self.radius, best[k - 1].0);
        }
    }
}

/// An empty slot of a k-best list: after every real pair.
const EMPTY: (f64, u32) = (f64::INFINITY, u32::MAX);

/// Slots of the deferred-children stack of [`KdTree::search_knn`]: more
/// than the tree's depth, which median splits (children of at most ⌈n/2⌉
/// points) keep at most 33 for `u32` point counts.
const STACK: usize = 64;

/// Points per group of the leaf scan (one AVX-512 register of `f64`).
const LANES: usize = 8;

/// Queries searched one after another by one task of
/// [`KdTree::knn_many`], each bounded by its predecessor's neighbours.
const CHAIN: usize = 256;

/// Spreads the low 10 bits of each coordinate over every third bit and
/// interleaves them (x lowest): the Morton code of a 1024³ grid cell.
fn morton3(cell: [u64; 3]) -> u64 {
    fn spread(mut v: u64) -> u64 {
        v &= 0x3ff;
        v = (v | (v << 16)) & 0x0300_00ff;
        v = (v | (v << 8)) & 0x0300_f00f;
        v = (v | (v << 4)) & 0x030c_30c3;
        v = (v | (v << 2)) & 0x0924_9249;
        v
    }
    spread(cell[0]) | (spread(cell[1]) << 1) | (spread(cell[2]) << 2)
}

/// A far child left for later by [`KdTree::search_knn`].
#[derive(Debug, Clone, Copy)]
struct Deferred {
    node: u32,
    /// Per-axis offsets from the query to the child's cell.
    off: [f64; 3],
    /// Σ off², the squared distance to the cell.
    bound: f64,
}

/// The larger of two finite numbers (one `maxsd`; `f64::max` also orders
/// NaN, which costs a compare and a blend on every call).
#[inline(always)]
fn larger(a: f64, b: f64) -> f64 {
    if a > b { a } else { b }
}

/// The smaller of two non-NaN numbers (see [`larger`]).
#[inline(always)]
fn smaller(a: f64, b: f64) -> f64 {
    if a < b { a } else { b }
}

#[inline]
fn dist2(a: [f64; 3], b: [f64; 3]) -> f64 {
    let d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn errors_and_ties() {
        assert!(KdTree::new(&[]).is_err());
        let e = KdTree::new(&[[0.0; 3], [f64::NAN, 0.0, 0.0]]).unwrap_err();
        assert!(e.to_string().contains("point 1"), "{e}");
        // Many coincident points: ties broken by index.
        let pts = vec![[1.0, 2.0, 3.0]; 50];
        let t = KdTree::new(&pts).unwrap();
        let r = t.knn([0.0; 3], 3);
        assert_eq!(r.iter().map(|x| x.0).collect::<Vec<_>>(), vec![0, 1, 2]);
        assert!(t.knn_many(&[[0.0; 3]], 0).is_err());
        assert!(t.knn_many(&[[0.0; 3]], 51).is_err());
        let e = t
            .knn_many(&[[0.0; 3], [0.0, f64::INFINITY, 0.0]], 2)
            .unwrap_err();
        assert!(e.to_string().contains("query 1"), "{e}");
        assert!(t.knn([f64::NAN; 3], 2).is_empty());
        assert_eq!(t.knn([0.0; 3], 100).len(), 50);
        assert_eq!(t.within_radius([1.0, 2.0, 3.0], 0.0).len(), 50);
        assert!(t.within_radius([1.0, 2.0, 3.0], -1.0).is_empty());
    }

    /// Every instruction set this CPU has gives the brute-force k smallest
    /// `(d², index)` pairs, on a lattice full of equal distances, on
    /// scattered points and on a heap of coincident points, for k on both
    /// sides of the register list's 16.
    #[test]
    fn every_instruction_set_matches_brute_force() {
        let isas = Isa::available();
        let mut lattice = Vec::new();
        for i in 0..12 {
            for j in 0..9 {
                for k in 0..7 {
                    lattice.push([i as f64, j as f64, k as f64 * 0.5]);
                }
            }
        }
        let mut rng = cagecap_testkit::Lcg::new(7);
        let mut next = || rng.unit();
        let scattered: Vec<[f64; 3]> = (0..900).map(|_| [next(), next(), next()]).collect();
        // 200 copies of one point: a single leaf larger than LEAF_SIZE,
        // whose scan runs over several groups.
        let clustered = vec![[0.5, 0.5, 0.5]; 200];
        for (points, scale) in [(&lattice, 12.0), (&scattered, 1.0), (&clustered, 1.0)] {
            let tree = KdTree::new(points).unwrap();
            if std::ptr::eq(points, &clustered) {
                assert!(
                    tree.nodes
                        .iter()
                        .any(|n| n.axis == LEAF && (n.hi - n.lo) as usize > LEAF_SIZE)
                );
            }
            // Lattice points themselves, half-steps (many ties) and random
            // queries, some outside the points' box.
            let mut queries: Vec<[f64; 3]> = points.iter().step_by(7).copied().collect();
            queries
                .extend((0..300).map(|_| {
                    [0, 1, 2].map(|_| ((next() * 1.4 - 0.2) * scale * 2.0).round() / 2.0)
                }));
            for k in [1, 5, 10, 16, 17, 40] {
                let want: Vec<Vec<(f64, u32)>> = queries
                    .iter()
                    .map(|&q| {
                        let mut all: Vec<(f64, u32)> = points
                            .iter()
                            .enumerate()
                            .map(|(i, &p)| (dist2(p, q), i as u32))
                            .collect();
                        all.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                        all.truncate(k);
                        all
                    })
                    .collect();
                for &isa in &isas {
                    let got = tree.knn_many_on(&queries, k, isa);
                    for (qi, w) in want.iter().enumerate() {
                        let (idx, dist) = got.row(qi);
                        let w_idx: Vec<u32> = w.iter().map(|x| x.1).collect();
                        let w_dist: Vec<f64> = w.iter().map(|x| x.0.sqrt()).collect();
                        assert_eq!(idx, w_idx.as_slice(), "{isa:?} k={k} query {qi}");
                        assert_eq!(dist, w_dist.as_slice(), "{isa:?} k={k} query {qi}");
                    }
                }
            }
        }
    }

    #[test]
    fn grid_matches_brute_force() {
        let mut pts = Vec::new();
        for i in 0..9 {
            for j in 0..7 {
                for k in 0..5 {
                    pts.push([i as f64, j as f64 * 0.5, k as f64 * 2.0]);
                }
            }
        }
        let t = KdTree::new(&pts).unwrap();
        for q in [
            [3.3, 1.2, 4.1],
            [0.0, 0.0, 0.0],
            [4.0, 1.5, 4.0],
            [-5.0, 9.0, 2.0],
        ] {
            let mut brute: Vec<(f64, u32)> = pts
                .iter()
                .enumerate()
                .map(|(i, &p)| (dist2(p, q), i as u32))
                .collect();
            brute.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            let got = t.knn(q, 12);
            for (g, b) in got.iter().zip(&brute) {
                assert_eq!(g.0, b.1);
                assert_eq!(g.1, b.0.sqrt());
            }
            let within = t.within_radius(q, 1.6);
            let expect: Vec<u32> = brute
                .iter()
                .filter(|b| b.0 <= 1.6 * 1.6)
                .map(|b| b.1)
                .collect();
            assert_eq!(within.iter().map(|w| w.0).collect::<Vec<_>>(), expect);
            assert_eq!(t.nearest(q).unwrap().0, brute[0].1);
        }
    }
}
