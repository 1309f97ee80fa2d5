//! The four-wide hierarchy that answers closest-point queries: the binary
//! tree of [`TriangleBvh`](super::TriangleBvh) collapsed so that every node
//! holds the boxes of up to four children side by side (one array per axis
//! and bound, so the four box distances are computed lane by lane), and
//! single triangles are children like subtrees (a triangle's own box is
//! tested with its siblings', instead of one by one in a leaf).
//!
//! The boxes are the exact `f64` boxes and their distances the binary
//! tree's (same operations, four lanes at once); outward-rounded `f32`
//! boxes, half the memory, measured no faster on crane.
//!
//! Collapsing after Wald et al. 2008, "Getting rid of packets: efficient
//! SIMD single-ray traversal using multi-branching BVHs": starting from a
//! binary node's two children, the child with the largest box surface area
//! is replaced by its own children (a binary leaf by its triangles) while
//! they fit in four slots. Nodes are laid out depth first (a node's first
//! child right after it).

use super::{
    Node, closest_point_on_proper_triangle, closest_point_on_triangle, dot, greater, is_degenerate,
    lesser, sub,
};

/// Child slot tag: the slot holds triangle `child & INDEX` (leaf order).
const TRIANGLE: u32 = 1 << 31;
/// Child slot tag of a triangle with (relatively) zero area, whose closest
/// point is on its edges (see `is_degenerate`).
const DEGENERATE: u32 = 1 << 30;
/// The triangle index bits of a triangle slot.
const INDEX: u32 = DEGENERATE - 1;
/// Most faces a tree can index (triangle slots keep two tag bits).
pub(super) const MAX_FACES: usize = INDEX as usize + 1;
/// An unused slot (its box is empty: +∞ below, −∞ above).
const EMPTY: u32 = u32::MAX;

/// One node of the four-wide tree: child `i`'s box is
/// `[lo[0][i], hi[0][i]] × [lo[1][i], hi[1][i]] × [lo[2][i], hi[2][i]]`.
#[derive(Debug, Clone, Copy)]
#[repr(C, align(64))]
pub(super) struct WideNode {
    lo: [[f64; 4]; 3],
    hi: [[f64; 4]; 3],
    /// A wide-node index, `TRIANGLE | k` (with [`DEGENERATE`] when it is) for
    /// triangle `k`, or [`EMPTY`].
    child: [u32; 4],
}

/// What a slot of a node under construction refers to.
#[derive(Clone, Copy)]
enum Slot {
    /// A node of the binary tree.
    Binary(u32),
    /// A triangle (index in leaf order).
    Triangle(u32),
}

/// The four-wide tree over `nodes` (the binary tree with its boxes, root 0,
/// children of an inner node at `first` and `first + 1`) and `tris` (its
/// triangles in leaf order). Returns the nodes (root first) and the depth.
pub(super) fn collapse(nodes: &[Node], tris: &[[[f64; 3]; 3]]) -> (Vec<WideNode>, usize) {
    // About one wide node per 2.5 binary nodes on crane.
    let mut wide: Vec<WideNode> = Vec::with_capacity(nodes.len() / 2 + 1);
    let mut depth = 0;
    // (binary node, parent wide node and slot to point at it, depth)
    let mut work: Vec<(u32, Option<(usize, usize)>, usize)> = vec![(0, None, 1)];
    while let Some((b, parent, d)) = work.pop() {
        depth = depth.max(d);
        let index = wide.len();
        if let Some((pi, slot)) = parent {
            wide[pi].child[slot] = index as u32;
        }
        let (slots, count) = gather(nodes, b);
        wide.push(wide_node(nodes, tris, &slots[..count]));
        // Reversed, so that the first child is built (and placed) next.
        for (i, slot) in slots[..count].iter().enumerate().rev() {
            if let Slot::Binary(n) = *slot {
                work.push((n, Some((index, i)), d + 1));
            }
        }
    }
    (wide, depth)
}

/// A wide node over `slots`: their boxes, triangle slots tagged, subtree
/// slots left [`EMPTY`] for the caller to point at their nodes.
fn wide_node(nodes: &[Node], tris: &[[[f64; 3]; 3]], slots: &[Slot]) -> WideNode {
    let mut node = WideNode {
        lo: [[f64::INFINITY; 4]; 3],
        hi: [[f64::NEG_INFINITY; 4]; 3],
        child: [EMPTY; 4],
    };
    for (i, slot) in slots.iter().enumerate() {
        let (lo, hi) = match *slot {
            Slot::Binary(n) => {
                let n = &nodes[n as usize];
                (n.min, n.max)
            }
            Slot::Triangle(k) => {
                let t = &tris[k as usize];
                node.child[i] = TRIANGLE | k | if is_degenerate(t) { DEGENERATE } else { 0 };
                (
                    [0, 1, 2].map(|a| lesser(lesser(t[0][a], t[1][a]), t[2][a])),
                    [0, 1, 2].map(|a| greater(greater(t[0][a], t[1][a]), t[2][a])),
                )
            }
        };
        for a in 0..3 {
            node.lo[a][i] = lo[a];
            node.hi[a][i] = hi[a];
        }
    }
    node
}

/// The slots of the wide node standing for binary node `b`: its children,
/// the one with the largest box area expanded while its expansion fits.
fn gather(nodes: &[Node], b: u32) -> ([Slot; 4], usize) {
    let mut slots = [Slot::Triangle(0); 4];
    let node = &nodes[b as usize];
    if node.count > 0 {
        for i in 0..node.count {
            slots[i as usize] = Slot::Triangle(node.first + i);
        }
        return (slots, node.count as usize);
    }
    slots[0] = Slot::Binary(node.first);
    slots[1] = Slot::Binary(node.first + 1);
    let mut count = 2;
    loop {
        let mut pick: Option<(f64, usize)> = None;
        for (i, slot) in slots[..count].iter().enumerate() {
            let Slot::Binary(n) = *slot else { continue };
            let n = &nodes[n as usize];
            let grows = if n.count > 0 { n.count as usize - 1 } else { 1 };
            if count + grows > 4 {
                continue;
            }
            let e = [0, 1, 2].map(|a| n.max[a] - n.min[a]);
            let area = e[0] * e[1] + e[1] * e[2] + e[2] * e[0];
            if pick.is_none_or(|(best, _)| area > best) {
                pick = Some((area, i));
            }
        }
        let Some((_, i)) = pick else {
            return (slots, count);
        };
        let Slot::Binary(n) = slots[i] else {
            unreachable!("only binary slots are picked")
        };
        let n = &nodes[n as usize];
        if n.count > 0 {
            slots[i] = Slot::Triangle(n.first);
            for j in 1..n.count {
                slots[count] = Slot::Triangle(n.first + j);
                count += 1;
            }
        } else {
            slots[i] = Slot::Binary(n.first);
            slots[count] = Slot::Binary(n.first + 1);
            count += 1;
        }
    }
}

/// Squared distances from `p` to the four child boxes of `node` (0 inside,
/// +∞ for empty slots), each summed over the axes in order: the binary
/// tree's box test, lane by lane.
#[inline(always)]
fn box_distances2(node: &WideNode, p: [f64; 3]) -> [f64; 4] {
    let mut d2 = [0.0f64; 4];
    for a in 0..3 {
        for i in 0..4 {
            let below = node.lo[a][i] - p[a];
            let above = p[a] - node.hi[a][i];
            let d = if below > above { below } else { above };
            let d = if d > 0.0 { d } else { 0.0 };
            d2[i] += d * d;
        }
    }
    d2
}

/// The closest point of the triangles to `p` (finite): `(squared distance,
/// face, point, barycentric coordinates)`, the smallest face among equally
/// close ones. `stack` holds at least `3 · depth + 1` entries.
#[inline(always)]
fn closest_body(
    wide: &[WideNode],
    tris: &[[[f64; 3]; 3]],
    faces: &[u32],
    p: [f64; 3],
    stack: &mut [(u32, f64)],
) -> Option<(f64, u32, [f64; 3], [f64; 3])> {
    let mut best_d2 = f64::INFINITY;
    let mut best: Option<(u32, [f64; 3], [f64; 3])> = None;
    let mut sp = 0usize;
    let mut cur = 0usize;
    'walk: loop {
        let node = &wide[cur];
        let d = box_distances2(node, p);
        // Triangles are tested in slot order as their boxes are reached;
        // subtrees are kept nearest first (insertion into at most four).
        let mut inner = [(0u32, 0.0f64); 4];
        let mut n_inner = 0;
        for i in 0..4 {
            let c = node.child[i];
            if d[i] > best_d2 || c == EMPTY {
                continue;
            }
            if c & TRIANGLE == 0 {
                let mut j = n_inner;
                while j > 0 && inner[j - 1].1 > d[i] {
                    inner[j] = inner[j - 1];
                    j -= 1;
                }
                inner[j] = (c, d[i]);
                n_inner += 1;
                continue;
            }
            let k = (c & INDEX) as usize;
            let (q, bary) = if c & DEGENERATE == 0 {
                closest_point_on_proper_triangle(p, tris[k])
            } else {
                closest_point_on_triangle(p, tris[k])
            };
            let e = sub(q, p);
            let qd2 = dot(e, e);
            if qd2 <= best_d2 {
                let face = faces[k];
                let better = match best {
                    None => true,
                    Some((bf, _, _)) => qd2 < best_d2 || face < bf,
                };
                if better {
                    best_d2 = qd2;
                    best = Some((face, q, bary));
                }
            }
        }
        if n_inner > 0 {
            for j in (1..n_inner).rev() {
                stack[sp] = inner[j];
                sp += 1;
            }
            cur = inner[0].0 as usize;
            continue 'walk;
        }
        while sp > 0 {
            sp -= 1;
            let (c, dc) = stack[sp];
            if dc <= best_d2 {
                cur = c as usize;
                continue 'walk;
            }
        }
        break;
    }
    best.map(|(face, q, bary)| (best_d2, face, q, bary))
}

/// [`closest_body`] compiled for AVX2 (four `f64` lanes per box test).
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn closest_avx2(
    wide: &[WideNode],
    tris: &[[[f64; 3]; 3]],
    faces: &[u32],
    p: [f64; 3],
    stack: &mut [(u32, f64)],
) -> Option<(f64, u32, [f64; 3], [f64; 3])> {
    closest_body(wide, tris, faces, p, stack)
}

/// The closest point of the triangles to the finite point `p` (see
/// [`closest_body`]), on the best instruction set the CPU has; every path
/// computes the same floating-point operations, so the result is the same.
pub(super) fn closest(
    wide: &[WideNode],
    tris: &[[[f64; 3]; 3]],
    faces: &[u32],
    p: [f64; 3],
    stack: &mut [(u32, f64)],
) -> Option<(f64, u32, [f64; 3], [f64; 3])> {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: AVX2 was detected on this CPU.
        return unsafe { closest_avx2(wide, tris, faces, p, stack) };
    }
    closest_body(wide, tris, faces, p, stack)
}
