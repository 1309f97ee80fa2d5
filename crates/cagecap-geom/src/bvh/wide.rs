//! The eight-wide hierarchy that answers closest-point queries: the binary
//! tree of [`TriangleBvh`](super::TriangleBvh) collapsed so that every node
//! holds the boxes of up to eight children side by side (one array per axis
//! and bound, so the eight box distances are computed lane by lane, one
//! AVX-512 register per array), and single triangles are children like
//! subtrees (a triangle's own box is tested with its siblings', instead of
//! one by one in a leaf).
//!
//! The boxes are the exact `f64` boxes and their distances the binary
//! tree's (same operations, eight lanes at once, no fused multiply-add: every
//! instruction set computes the same bits). Which slots hold triangles,
//! subtrees or degenerate triangles is kept as bit masks, so a node's
//! children are selected by one vector compare and walked bit by bit.
//!
//! Collapsing after Wald et al. 2008, "Getting rid of packets: efficient
//! SIMD single-ray traversal using multi-branching BVHs": starting from a
//! binary node's two children, the child with the largest box surface area
//! is replaced by its own children (a binary leaf by its triangles) while
//! they fit in eight slots. Nodes are laid out depth first (a node's first
//! child right after it).

use super::{Node, closest_point_on_proper_triangle, closest_point_on_triangle, dot, sub};

/// Children per node.
pub(super) const WIDTH: usize = 8;

/// Most faces a tree can index (node and triangle indices are `u32`).
pub(super) const MAX_FACES: usize = u32::MAX as usize;

/// One node of the eight-wide tree: child `i`'s box is
/// `[lo[0][i], hi[0][i]] × [lo[1][i], hi[1][i]] × [lo[2][i], hi[2][i]]`
/// (empty for an unused slot: +∞ below, −∞ above). Triangle slots come
/// first: slots `0..n` hold the triangles `first..first + n` of
/// [`Wide`]'s corner arrays, `n` the number of bits of `triangles`.
#[derive(Debug, Clone, Copy)]
#[repr(C, align(64))]
pub(super) struct WideNode {
    lo: [[f64; WIDTH]; 3],
    hi: [[f64; WIDTH]; 3],
    /// A wide-node index for a subtree slot (in `subtrees`); unused otherwise.
    child: [u32; WIDTH],
    /// Index of the node's first triangle in [`Wide`]'s arrays.
    first: u32,
    /// Bit `i`: slot `i` holds a triangle (a prefix of the slots).
    triangles: u8,
    /// Bit `i`: slot `i` holds a subtree.
    subtrees: u8,
    /// Bit `i`: slot `i` holds a triangle of (relatively) zero area, whose
    /// closest point is on its edges (see `is_degenerate`).
    degenerate: u8,
}

/// The eight-wide tree and its triangles, in the order the nodes hold them
/// (each node's triangles contiguous), as nine coordinate arrays so that a
/// node's triangles load eight lanes at a time.
#[derive(Debug, Clone, Default)]
pub(super) struct Wide {
    nodes: Vec<WideNode>,
    /// `corners[3 * v + k][j]`: coordinate `k` of corner `v` of triangle `j`.
    corners: [Vec<f64>; 9],
    /// Mesh face index of triangle `j`.
    faces: Vec<u32>,
    /// Depth (root = 1).
    pub(super) depth: usize,
}

impl Wide {
    /// The corners of triangle `j`.
    #[inline(always)]
    fn triangle(&self, j: usize) -> [[f64; 3]; 3] {
        let c = &self.corners;
        [
            [c[0][j], c[1][j], c[2][j]],
            [c[3][j], c[4][j], c[5][j]],
            [c[6][j], c[7][j], c[8][j]],
        ]
    }
}

/// What a slot of a node under construction refers to.
#[derive(Clone, Copy)]
enum Slot {
    /// A node of the binary tree.
    Binary(u32),
    /// A triangle (index in leaf order).
    Triangle(u32),
}

/// The eight-wide tree over `nodes` (the binary tree with its boxes, root 0,
/// children of an inner node at `first` and `first + 1`), `tris` (its
/// triangles in leaf order) and `faces` (their mesh face indices), with
/// `boxes` (each triangle's corner extremes) and `degenerate` (each
/// triangle's [`is_degenerate`]), in leaf order, computed beforehand in
/// parallel.
///
/// Every wide node stands for one binary node, so `nodes.len()` bounds the
/// node count and every array is allocated once, at its final size; nodes
/// are filled in place (no copies of the 256-byte node), and the corner
/// arrays are gathered at the end from the triangles' wide order.
pub(super) fn collapse(
    nodes: &[Node],
    tris: &[[[f64; 3]; 3]],
    faces: &[u32],
    boxes: &[([f64; 3], [f64; 3])],
    degenerate: &[bool],
) -> Wide {
    let n = tris.len();
    let mut wnodes: Vec<WideNode> = Vec::with_capacity(nodes.len());
    // Leaf-order index of each wide triangle, in wide order.
    let mut perm: Vec<u32> = Vec::with_capacity(n);
    let mut depth = 0;
    // (binary node, parent wide node and slot to point at it, depth)
    let mut work: Vec<(u32, Option<(usize, usize)>, usize)> = Vec::with_capacity(64);
    work.push((0, None, 1));
    while let Some((b, parent, d)) = work.pop() {
        depth = depth.max(d);
        let index = wnodes.len();
        if let Some((pi, slot)) = parent {
            wnodes[pi].child[slot] = index as u32;
        }
        let (gathered, count) = gather(nodes, b);
        // Triangles first, each group in its gathered order.
        let mut slots = [Slot::Triangle(0); WIDTH];
        let mut k = 0;
        for s in &gathered[..count] {
            if let Slot::Triangle(_) = s {
                slots[k] = *s;
                k += 1;
            }
        }
        for s in &gathered[..count] {
            if let Slot::Binary(_) = s {
                slots[k] = *s;
                k += 1;
            }
        }
        wnodes.push(WideNode {
            lo: [[f64::INFINITY; WIDTH]; 3],
            hi: [[f64::NEG_INFINITY; WIDTH]; 3],
            child: [0; WIDTH],
            first: perm.len() as u32,
            triangles: 0,
            subtrees: 0,
            degenerate: 0,
        });
        let node = &mut wnodes[index];
        for (i, slot) in slots[..count].iter().enumerate() {
            let (lo, hi) = match *slot {
                Slot::Binary(c) => {
                    node.subtrees |= 1 << i;
                    let c = &nodes[c as usize];
                    (c.min, c.max)
                }
                Slot::Triangle(k) => {
                    node.triangles |= 1 << i;
                    if degenerate[k as usize] {
                        node.degenerate |= 1 << i;
                    }
                    perm.push(k);
                    boxes[k as usize]
                }
            };
            for a in 0..3 {
                node.lo[a][i] = lo[a];
                node.hi[a][i] = hi[a];
            }
        }
        // Reversed, so that the first child is built (and placed) next.
        for (i, slot) in slots[..count].iter().enumerate().rev() {
            if let Slot::Binary(c) = *slot {
                work.push((c, Some((index, i)), d + 1));
            }
        }
    }
    debug_assert_eq!(perm.len(), n, "every triangle in exactly one wide node");
    Wide {
        nodes: wnodes,
        corners: corner_arrays(&perm, tris),
        faces: perm.iter().map(|&k| faces[k as usize]).collect(),
        depth,
    }
}

/// Coordinate `A` of corner `V` of the triangles `perm` (leaf-order indices).
fn coordinate<const V: usize, const A: usize>(perm: &[u32], tris: &[[[f64; 3]; 3]]) -> Vec<f64> {
    perm.iter().map(|&k| tris[k as usize][V][A]).collect()
}

/// The nine corner arrays of the triangles `perm`, gathered in parallel
/// (three tasks of three arrays: the collapse itself is serial).
fn corner_arrays(perm: &[u32], tris: &[[[f64; 3]; 3]]) -> [Vec<f64>; 9] {
    let corner = |v: usize| match v {
        0 => [
            coordinate::<0, 0>(perm, tris),
            coordinate::<0, 1>(perm, tris),
            coordinate::<0, 2>(perm, tris),
        ],
        1 => [
            coordinate::<1, 0>(perm, tris),
            coordinate::<1, 1>(perm, tris),
            coordinate::<1, 2>(perm, tris),
        ],
        _ => [
            coordinate::<2, 0>(perm, tris),
            coordinate::<2, 1>(perm, tris),
            coordinate::<2, 2>(perm, tris),
        ],
    };
    let ([a0, a1, a2], ([b0, b1, b2], [c0, c1, c2])) =
        rayon::join(|| corner(0), || rayon::join(|| corner(1), || corner(2)));
    [a0, a1, a2, b0, b1, b2, c0, c1, c2]
}

/// Half the surface area of a binary node's box (the collapse's measure).
#[inline]
fn half_area(n: &Node) -> f64 {
    let e = [0, 1, 2].map(|a| n.max[a] - n.min[a]);
    e[0] * e[1] + e[1] * e[2] + e[2] * e[0]
}

/// The slots of the wide node standing for binary node `b`: its children,
/// the one with the largest box area expanded while its expansion fits
/// (the first such slot among equal areas).
fn gather(nodes: &[Node], b: u32) -> ([Slot; WIDTH], usize) {
    let mut slots = [Slot::Triangle(0); WIDTH];
    let node = &nodes[b as usize];
    if node.count > 0 {
        for i in 0..node.count {
            slots[i as usize] = Slot::Triangle(node.first + i);
        }
        return (slots, node.count as usize);
    }
    // Per slot: the box area and how many slots its expansion adds
    // (WIDTH for a triangle: never expanded).
    let mut area = [0.0f64; WIDTH];
    let mut grows = [WIDTH; WIDTH];
    let set = |slots: &mut [Slot; WIDTH],
               area: &mut [f64; WIDTH],
               grows: &mut [usize; WIDTH],
               i: usize,
               c: u32| {
        slots[i] = Slot::Binary(c);
        let n = &nodes[c as usize];
        area[i] = half_area(n);
        grows[i] = if n.count > 0 { n.count as usize - 1 } else { 1 };
    };
    set(&mut slots, &mut area, &mut grows, 0, node.first);
    set(&mut slots, &mut area, &mut grows, 1, node.first + 1);
    let mut count = 2;
    loop {
        let mut pick: Option<(f64, usize)> = None;
        for i in 0..count {
            if count + grows[i] > WIDTH {
                continue;
            }
            if pick.is_none_or(|(best, _)| area[i] > best) {
                pick = Some((area[i], i));
            }
        }
        let Some((_, i)) = pick else {
            return (slots, count);
        };
        let Slot::Binary(c) = slots[i] else {
            unreachable!("only binary slots are picked")
        };
        let n = &nodes[c as usize];
        if n.count > 0 {
            slots[i] = Slot::Triangle(n.first);
            grows[i] = WIDTH;
            for j in 1..n.count {
                slots[count] = Slot::Triangle(n.first + j);
                grows[count] = WIDTH;
                count += 1;
            }
        } else {
            set(&mut slots, &mut area, &mut grows, i, n.first);
            set(&mut slots, &mut area, &mut grows, count, n.first + 1);
            count += 1;
        }
    }
}

/// Squared distances from `p` to the eight child boxes of `node` (0 inside,
/// +∞ for unused slots), each summed over the axes in order: the binary
/// tree's box test, lane by lane. With the mask of the slots in use whose
/// distance is at most `bound`.
#[inline(always)]
fn box_distances2(node: &WideNode, p: [f64; 3], bound: f64) -> ([f64; WIDTH], u32) {
    let mut d2 = [0.0f64; WIDTH];
    for a in 0..3 {
        for i in 0..WIDTH {
            let below = node.lo[a][i] - p[a];
            let above = p[a] - node.hi[a][i];
            let d = if below > above { below } else { above };
            let d = if d > 0.0 { d } else { 0.0 };
            d2[i] += d * d;
        }
    }
    let mut mask = 0u32;
    for (i, d) in d2.iter().enumerate() {
        mask |= ((*d <= bound) as u32) << i;
    }
    (d2, mask & (node.triangles | node.subtrees) as u32)
}

/// [`box_distances2`] with AVX-512: the same operations (subtract, max,
/// max with 0, multiply, add), eight lanes at once.
///
/// # Safety
/// The CPU must support AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn box_distances2_avx512(node: &WideNode, p: [f64; 3], bound: f64) -> ([f64; WIDTH], u32) {
    use std::arch::x86_64::*;
    let mut d2 = _mm512_setzero_pd();
    let zero = _mm512_setzero_pd();
    for a in 0..3 {
        let pa = _mm512_set1_pd(p[a]);
        // SAFETY: `lo[a]` and `hi[a]` are eight f64 each.
        let (lo, hi) = unsafe {
            (
                _mm512_loadu_pd(node.lo[a].as_ptr()),
                _mm512_loadu_pd(node.hi[a].as_ptr()),
            )
        };
        let below = _mm512_sub_pd(lo, pa);
        let above = _mm512_sub_pd(pa, hi);
        // max(below, above), then max(·, 0): the operands are never NaN
        // (finite query, finite or infinite bounds of one sign), so these
        // select what the portable comparisons select.
        let d = _mm512_max_pd(_mm512_max_pd(below, above), zero);
        d2 = _mm512_add_pd(d2, _mm512_mul_pd(d, d));
    }
    let mask = _mm512_cmp_pd_mask::<_CMP_LE_OQ>(d2, _mm512_set1_pd(bound)) as u32;
    let mut out = [0.0f64; WIDTH];
    // SAFETY: `out` holds eight f64.
    unsafe { _mm512_storeu_pd(out.as_mut_ptr(), d2) };
    (out, mask & (node.triangles | node.subtrees) as u32)
}

/// The best triangle so far: `(squared distance, face, triangle)`, the
/// smallest `(distance, face)` pair.
type Best = (f64, u32, u32);

/// Whether `(d2, face)` comes before `best` (a smaller distance, or an equal
/// one and a smaller face).
#[inline(always)]
fn improves(d2: f64, face: u32, best: &Best) -> bool {
    d2 < best.0 || (d2 == best.0 && face < best.1)
}

/// Squared distance from `p` to its closest point on triangle `t`
/// ([`closest_point_on_triangle`], without its degenerate test when
/// `degenerate` is already known false).
#[inline(always)]
fn triangle_distance2(p: [f64; 3], t: [[f64; 3]; 3], degenerate: bool) -> f64 {
    let (q, _) = if degenerate {
        closest_point_on_triangle(p, t)
    } else {
        closest_point_on_proper_triangle(p, t)
    };
    let e = sub(q, p);
    dot(e, e)
}

/// Tests the triangle slots `lanes` of `node` (box distances `d`) one by
/// one, each only while its box is within the bound.
#[inline(always)]
fn triangles_scalar(
    wide: &Wide,
    node: &WideNode,
    d: &[f64; WIDTH],
    lanes: u32,
    p: [f64; 3],
    best: &mut Best,
) {
    let mut t = lanes;
    while t != 0 {
        let i = t.trailing_zeros() as usize;
        t &= t - 1;
        if d[i] > best.0 {
            continue;
        }
        let j = node.first as usize + i;
        let qd2 = triangle_distance2(p, wide.triangle(j), node.degenerate & (1 << i) != 0);
        let face = wide.faces[j];
        if improves(qd2, face, best) {
            *best = (qd2, face, j as u32);
        }
    }
}

/// The squared distances from `p` to the triangles in lanes `lanes` of the
/// node whose triangles start at `first` (none degenerate), all at once with
/// AVX-512: Ericson's Voronoi-region test of
/// `closest_point_on_proper_triangle` with every region's candidate
/// computed by the same operations in the same order (no fused
/// multiply-add) and the first region that applies selected, so each lane
/// is the scalar routine's result to the bit. Lanes outside `lanes` hold
/// garbage.
///
/// # Safety
/// The CPU must support AVX-512F; `first + 8` need not be in bounds, but
/// every lane of `lanes` must index a triangle.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn triangle_distances2_avx512(
    wide: &Wide,
    first: usize,
    lanes: u8,
    p: [f64; 3],
) -> std::arch::x86_64::__m512d {
    use std::arch::x86_64::*;
    // SAFETY: the masked lanes index triangles of the arrays; the others
    // are not read.
    let ld = |k: usize| unsafe {
        _mm512_maskz_loadu_pd(lanes, wide.corners[k].as_ptr().wrapping_add(first))
    };
    let (ax, ay, az) = (ld(0), ld(1), ld(2));
    let (bx, by, bz) = (ld(3), ld(4), ld(5));
    let (cx, cy, cz) = (ld(6), ld(7), ld(8));
    let (px, py, pz) = (
        _mm512_set1_pd(p[0]),
        _mm512_set1_pd(p[1]),
        _mm512_set1_pd(p[2]),
    );
    let sub = |a, b| _mm512_sub_pd(a, b);
    let add = |a, b| _mm512_add_pd(a, b);
    let mul = |a, b| _mm512_mul_pd(a, b);
    let div = |a, b| _mm512_div_pd(a, b);
    // dot(u, v) = u0 v0 + u1 v1 + u2 v2, left to right.
    let dot = |u: [__m512d; 3], v: [__m512d; 3]| {
        add(add(mul(u[0], v[0]), mul(u[1], v[1])), mul(u[2], v[2]))
    };
    let le = |a, b| _mm512_cmp_pd_mask::<_CMP_LE_OQ>(a, b);
    let ge = |a, b| _mm512_cmp_pd_mask::<_CMP_GE_OQ>(a, b);
    let zero = _mm512_setzero_pd();
    let one = _mm512_set1_pd(1.0);
    let a = [ax, ay, az];
    let b = [bx, by, bz];
    let c = [cx, cy, cz];
    let ab = [sub(bx, ax), sub(by, ay), sub(bz, az)];
    let ac = [sub(cx, ax), sub(cy, ay), sub(cz, az)];
    let ap = [sub(px, ax), sub(py, ay), sub(pz, az)];
    let d1 = dot(ab, ap);
    let d2 = dot(ac, ap);
    let bp = [sub(px, bx), sub(py, by), sub(pz, bz)];
    let d3 = dot(ab, bp);
    let d4 = dot(ac, bp);
    let vc = sub(mul(d1, d4), mul(d3, d2));
    let cp = [sub(px, cx), sub(py, cy), sub(pz, cz)];
    let d5 = dot(ab, cp);
    let d6 = dot(ac, cp);
    let vb = sub(mul(d5, d2), mul(d1, d6));
    let va = sub(mul(d3, d6), mul(d5, d4));
    let d43 = sub(d4, d3);
    let d56 = sub(d5, d6);
    // The regions in the scalar routine's order of tests.
    let r_a = le(d1, zero) & le(d2, zero);
    let r_b = ge(d3, zero) & le(d4, d3);
    let r_ab = le(vc, zero) & ge(d1, zero) & le(d3, zero);
    let r_c = ge(d6, zero) & le(d5, d6);
    let r_ac = le(vb, zero) & ge(d2, zero) & le(d6, zero);
    let r_bc = le(va, zero) & ge(d43, zero) & ge(d56, zero);
    // The first region that applies, in the scalar routine's order of
    // tests: exclusive masks (vertex regions need no quotient).
    let at_b = r_b & !r_a;
    let on_ab = r_ab & !(r_a | r_b);
    let at_c = r_c & !(r_a | r_b | r_ab);
    let on_ac = r_ac & !(r_a | r_b | r_ab | r_c);
    let on_bc = r_bc & !(r_a | r_b | r_ab | r_c | r_ac);
    // The one quotient each lane needs, num / den with the scalar
    // routine's operands: d1/(d1 − d3) on ab, d2/(d2 − d6) on ac,
    // (d4 − d3)/((d4 − d3) + (d5 − d6)) on bc, 1/(va + vb + vc) inside.
    let mut num = one;
    let mut den = add(add(va, vb), vc);
    num = _mm512_mask_blend_pd(on_ab, num, d1);
    den = _mm512_mask_blend_pd(on_ab, den, sub(d1, d3));
    num = _mm512_mask_blend_pd(on_ac, num, d2);
    den = _mm512_mask_blend_pd(on_ac, den, sub(d2, d6));
    num = _mm512_mask_blend_pd(on_bc, num, d43);
    den = _mm512_mask_blend_pd(on_bc, den, add(d43, d56));
    let x = div(num, den);
    // Inside: a + (ab·v + ac·w) with v = vb·x, w = vc·x.
    let v = mul(vb, x);
    let w = mul(vc, x);
    let mut q: [__m512d; 3] = std::array::from_fn(|k| add(a[k], add(mul(ab[k], v), mul(ac[k], w))));
    for k in 0..3 {
        let cb = sub(c[k], b[k]);
        q[k] = _mm512_mask_blend_pd(on_bc, q[k], add(b[k], mul(cb, x)));
        q[k] = _mm512_mask_blend_pd(on_ac, q[k], add(a[k], mul(ac[k], x)));
        q[k] = _mm512_mask_blend_pd(on_ab, q[k], add(a[k], mul(ab[k], x)));
        q[k] = _mm512_mask_blend_pd(at_c, q[k], c[k]);
        q[k] = _mm512_mask_blend_pd(at_b, q[k], b[k]);
        q[k] = _mm512_mask_blend_pd(r_a, q[k], a[k]);
    }
    let e = [sub(q[0], px), sub(q[1], py), sub(q[2], pz)];
    dot(e, e)
}

/// Tests the triangle slots `lanes` of `node` with
/// [`triangle_distances2_avx512`] (degenerate ones one by one) and keeps
/// the smallest `(distance, face)`.
///
/// # Safety
/// The CPU must support AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn triangles_avx512(
    wide: &Wide,
    node: &WideNode,
    d: &[f64; WIDTH],
    lanes: u32,
    p: [f64; 3],
    best: &mut Best,
) {
    use std::arch::x86_64::*;
    let degenerate = lanes & node.degenerate as u32;
    if degenerate != 0 {
        triangles_scalar(wide, node, d, degenerate, p, best);
    }
    let proper = (lanes & !degenerate) as u8;
    if proper == 0 {
        return;
    }
    let first = node.first as usize;
    // SAFETY: AVX-512F is enabled here; `proper` lanes index triangles.
    let d2 = unsafe { triangle_distances2_avx512(wide, first, proper, p) };
    let min = _mm512_mask_reduce_min_pd(proper, d2);
    if min > best.0 {
        return;
    }
    let tied = _mm512_mask_cmp_pd_mask::<_CMP_EQ_OQ>(proper, d2, _mm512_set1_pd(min));
    // The smallest face among the lanes at the minimum distance.
    let mut t = tied as u32;
    let mut pick = (u32::MAX, 0usize);
    while t != 0 {
        let i = t.trailing_zeros() as usize;
        t &= t - 1;
        let face = wide.faces[first + i];
        if face < pick.0 {
            pick = (face, first + i);
        }
    }
    if improves(min, pick.0, best) {
        *best = (min, pick.0, pick.1 as u32);
    }
}

/// The closest point of the triangles to `p` (finite): `(squared distance,
/// face, point, barycentric coordinates)`, the smallest face among equally
/// close ones. `stack` holds at least `(WIDTH − 1) · depth + 1` entries.
/// `AVX512` picks the box and triangle tests (the caller must have checked
/// the CPU); both give the same result.
#[inline(always)]
fn closest_body<const AVX512: bool>(
    wide: &Wide,
    p: [f64; 3],
    stack: &mut [(u32, f64)],
) -> Option<(f64, u32, [f64; 3], [f64; 3])> {
    let mut best: Best = (f64::INFINITY, u32::MAX, u32::MAX);
    let mut sp = 0usize;
    let mut cur = 0usize;
    'walk: loop {
        let node = &wide.nodes[cur];
        #[cfg(target_arch = "x86_64")]
        let (d, hit) = if AVX512 {
            // SAFETY: the caller checked AVX-512F.
            unsafe { box_distances2_avx512(node, p, best.0) }
        } else {
            box_distances2(node, p, best.0)
        };
        #[cfg(not(target_arch = "x86_64"))]
        let (d, hit) = box_distances2(node, p, best.0);
        // Triangles first (they lower the bound the subtrees are judged by).
        let lanes = hit & node.triangles as u32;
        if lanes != 0 {
            #[cfg(target_arch = "x86_64")]
            if AVX512 {
                // SAFETY: the caller checked AVX-512F.
                unsafe { triangles_avx512(wide, node, &d, lanes, p, &mut best) };
            } else {
                triangles_scalar(wide, node, &d, lanes, p, &mut best);
            }
            #[cfg(not(target_arch = "x86_64"))]
            triangles_scalar(wide, node, &d, lanes, p, &mut best);
        }
        // Subtrees still within the bound, nearest first (insertion into
        // at most eight); the others wait on the stack, farthest deepest.
        let mut s = hit & node.subtrees as u32;
        let mut inner = [(0u32, 0.0f64); WIDTH];
        let mut n_inner = 0;
        while s != 0 {
            let i = s.trailing_zeros() as usize;
            s &= s - 1;
            let di = d[i];
            if di > best.0 {
                continue;
            }
            let mut j = n_inner;
            while j > 0 && inner[j - 1].1 > di {
                inner[j] = inner[j - 1];
                j -= 1;
            }
            inner[j] = (node.child[i], di);
            n_inner += 1;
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
            if dc <= best.0 {
                cur = c as usize;
                continue 'walk;
            }
        }
        break;
    }
    if best.2 == u32::MAX {
        return None;
    }
    // The winner's point and coordinates, by the routine that gave its
    // distance (the same operations: the same bits).
    let (q, bary) = closest_point_on_triangle(p, wide.triangle(best.2 as usize));
    Some((best.0, best.1, q, bary))
}

/// [`closest_body`] with the AVX-512 box and triangle tests.
///
/// # Safety
/// The CPU must support AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn closest_avx512(
    wide: &Wide,
    p: [f64; 3],
    stack: &mut [(u32, f64)],
) -> Option<(f64, u32, [f64; 3], [f64; 3])> {
    closest_body::<true>(wide, p, stack)
}

/// [`closest_body`] compiled for AVX2 (the portable box test, vectorized
/// four lanes at a time by the compiler; triangles one by one).
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn closest_avx2(
    wide: &Wide,
    p: [f64; 3],
    stack: &mut [(u32, f64)],
) -> Option<(f64, u32, [f64; 3], [f64; 3])> {
    closest_body::<false>(wide, p, stack)
}

/// The closest point of the triangles to the finite point `p` (see
/// [`closest_body`]), on the best instruction set the CPU has; every path
/// computes the same floating-point operations, so the result is the same.
/// `force_portable` skips the AVX-512 path (for tests comparing the two).
pub(super) fn closest(
    wide: &Wide,
    p: [f64; 3],
    stack: &mut [(u32, f64)],
    force_portable: bool,
) -> Option<(f64, u32, [f64; 3], [f64; 3])> {
    #[cfg(target_arch = "x86_64")]
    {
        if !force_portable && std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: AVX-512F was detected on this CPU.
            return unsafe { closest_avx512(wide, p, stack) };
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: AVX2 was detected on this CPU.
            return unsafe { closest_avx2(wide, p, stack) };
        }
    }
    let _ = force_portable;
    closest_body::<false>(wide, p, stack)
}
