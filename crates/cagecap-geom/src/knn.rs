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
//! single subtraction. Used for correspondences in registration (§4.3) and
//! for neighbourhoods of oriented point clouds (§4.3.2).
//!
//! Results are deterministic: neighbours are ordered by distance and then by
//! index, and pruning never discards a tie, so the answer is the unique
//! k smallest `(distance, index)` pairs whatever the tree or thread count.

use crate::{Error, Result};
use rayon::prelude::*;

/// Points per leaf: small enough to prune well, large enough to amortize
/// the descent.
const LEAF_SIZE: usize = 16;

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
    /// Points in tree order.
    points: Vec<[f64; 3]>,
    /// Original index of each entry of `points`.
    index: Vec<u32>,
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
        Ok(KdTree {
            nodes,
            points: order.iter().map(|o| o.1).collect(),
            index: order.iter().map(|o| o.0).collect(),
        })
    }

    /// Number of points indexed.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Always `false`: [`KdTree::new`] rejects empty sets.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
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
        let mut heap = Vec::with_capacity(k.min(self.len()) + 1);
        self.search_knn(q, k, &mut heap);
        heap.into_iter().map(|(d2, i)| (i, d2.sqrt())).collect()
    }

    /// [`knn`](Self::knn) for many queries, in parallel (rayon), into one
    /// flat buffer ([`Neighbors`]); the result does not depend on the thread
    /// count. Errors when `k == 0`, `k` exceeds the number of points, or a
    /// query is not finite (named by index).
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
        let mut indices = vec![0u32; queries.len() * k];
        let mut distances = vec![0.0f64; queries.len() * k];
        indices
            .par_chunks_mut(k)
            .zip(distances.par_chunks_mut(k))
            .zip(queries.par_iter())
            .for_each_init(
                || Vec::with_capacity(k + 1),
                |heap, ((idx, dist), &q)| {
                    heap.clear();
                    self.search_knn(q, k, heap);
                    for (j, &(d2, i)) in heap.iter().enumerate() {
                        idx[j] = i;
                        dist[j] = d2.sqrt();
                    }
                },
            );
        Ok(Neighbors {
            k,
            indices,
            distances,
        })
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
                    let d2 = dist2(self.points[j as usize], q);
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

    /// k-nearest search from the root, leaving in `best` the k smallest
    /// `(d², index)` pairs in ascending order.
    fn search_knn(&self, q: [f64; 3], k: usize, best: &mut Vec<(f64, u32)>) {
        self.descend(0, q, k, &mut [0.0; 3], best);
    }

    /// Depth-first search of node `n`, whose cell lies at least `off[a]`
    /// from `q` along each axis a. The far child is visited only when its
    /// lower bound `Σ off²` (Arya & Mount 1993, "Algorithms for fast vector
    /// quantization": the distance to the cell, updated one axis at a time)
    /// does not exceed the current k-th distance. The bound is rounded the
    /// same way as [`dist2`] (same terms, same order; rounding is monotone), so
    /// it never exceeds the computed distance of a point in the cell and no
    /// tie is ever pruned.
    fn descend(
        &self,
        n: u32,
        q: [f64; 3],
        k: usize,
        off: &mut [f64; 3],
        best: &mut Vec<(f64, u32)>,
    ) {
        let node = &self.nodes[n as usize];
        if node.axis == LEAF {
            let points = &self.points[node.lo as usize..node.hi as usize];
            let index = &self.index[node.lo as usize..node.hi as usize];
            for (p, &i) in points.iter().zip(index) {
                let key = (dist2(*p, q), i);
                if best.len() == k {
                    let last = best[k - 1];
                    if !(key.0 < last.0 || (key.0 == last.0 && key.1 < last.1)) {
                        continue;
                    }
                    best.pop();
                }
                // Insertion from the back: the list is short (k).
                let mut pos = best.len();
                while pos > 0 {
                    let e = best[pos - 1];
                    if e.0 < key.0 || (e.0 == key.0 && e.1 < key.1) {
                        break;
                    }
                    pos -= 1;
                }
                best.insert(pos, key);
            }
            return;
        }
        let axis = node.axis as usize;
        let diff = q[axis] - node.split;
        let (near, far) = if diff < 0.0 {
            (node.left, node.left + 1)
        } else {
            (node.left + 1, node.left)
        };
        self.descend(near, q, k, off, best);
        let old = off[axis];
        off[axis] = diff;
        let bound = off[0] * off[0] + off[1] * off[1] + off[2] * off[2];
        if best.len() < k || bound <= best[k - 1].0 {
            self.descend(far, q, k, off, best);
        }
        off[axis] = old;
    }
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
