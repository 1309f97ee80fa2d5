//! Spatial queries over the triangles of a mesh: closest point, ray casts and
//! inside/outside by the generalized winding number.
//!
//! [`TriangleBvh`] is a binary bounding volume hierarchy built as a linear
//! BVH (Lauterbach et al. 2009, "Fast BVH construction on GPUs"): the faces
//! sorted once by the Morton code of their centroid (21 bits per axis on a
//! cubic grid over the mesh's box, the face index breaking ties), each node
//! split where the highest Morton bit that differs across its run of codes
//! changes (Karras 2012), leaves of at most 4 triangles, subtrees of more than
//! 2048 triangles built in parallel (the tree does not depend on the thread
//! count), exact `f64` boxes (the extremes of the triangle corners), collapsed into
//! an eight-wide tree for closest points (see `wide`). Every query
//! prunes with exact `f64` boxes and evaluates the exact `f64` primitive
//! tests: the results do not depend on the tree's shape (ties are broken by
//! the smaller face index).
//!
//! Measured on crane frame 0 (20 000 faces, CPU time of one thread, medians
//! under the shared machine's load; session 2): the SAH top levels cut the
//! triangles tested per closest-point query from 29 to 25 (16 with the
//! per-triangle box test) and the closest-point and ray-crossing times by
//! 15–18 % against pure median splits, for about 2 ms more build. obvhs'
//! PLOC builder (Meister & Bittner 2018, minimum search distance, the
//! configuration session 1 used) took 3.2–7.7 ms for the `f32` tree alone,
//! against 5.9–8.0 ms for our whole median-split build with `f64` boxes, and
//! would still need the conversion and `f64` refit; so the tree is our own,
//! not obvhs'.
//!
//! Session 5 (same mesh, 10 000 closest points, one thread's CPU under the
//! shared machine's load, medians of interleaved runs): the four-wide
//! collapse (`wide`) with triangles as slots and their degenerate test done
//! once at build time took 3.2 → 2.5 µs per query (callgrind: 10.8k → 6.7k
//! instructions) with the same answers to the bit. The collapse costs the
//! build more than packed-key median selection and the parallel refit save:
//! 49 → 41 M instructions, but 8.6 → 10.2 ms of CPU on two threads (1.3 MB
//! more of fresh nodes per build). Dropped after measuring: ordering the four
//! children by a sorting network (data-dependent swaps mispredict: no faster
//! than the binary tree), a branch-free four-lane Ericson test in plain
//! arrays (not vectorized well by the compiler: 3.5 µs), and outward-rounded
//! `f32` boxes (half the node size, no faster).
//!
//! Session 6 (same queries, one thread's CPU under load 12–18, medians of
//! five interleaved runs): eight-wide nodes whose boxes are tested in one
//! AVX-512 compare, triangles as a prefix of each node's slots, stored in
//! node order as nine coordinate arrays and tested all at once by a
//! branch-free AVX-512 form of Ericson's routine (every region's candidate
//! by the scalar operations, one quotient per lane; the same bits, tested
//! against the portable path), 25.9 → 18.2 ms for 10 000 queries. The
//! collapse's closed-cycle companion moved from beside the parallel build to
//! beside the (serial) collapse; one-thread build CPU 12.2 → 10.7 ms, page
//! faults per build 1 600 → 450 (the eight-wide tree is half the four-wide
//! one's memory). Dropped after measuring: collapsing subtrees in parallel
//! into preassigned triangle ranges (more page faults than it saved: 1-thread
//! CPU 11.4 → 14.7 ms, no gain on two threads under load), and four
//! quotients per triangle batch instead of one (no measurable difference).
//!
//! Session 7 (same build, callgrind instructions of one build on one thread,
//! the tree identical to the bit: nodes, wide nodes, triangle order): the
//! collapse allocates every array once at its final size and fills nodes in
//! place (8.8 → 5.8 M, of which 1.8 M are corner gathers now run in
//! parallel after it), face degeneracy and boxes come from the parallel face
//! pass, SAH bins are computed once per node, children's centroid boxes come
//! from the parent's bins or median write-back, and the closed-cycle test
//! sums signed edge multiplicities in a scratch array instead of sorting
//! (4.8 → 3.5 M); 43.9 → 40.9 M per build. What remains is the split itself
//! (≈ 23 M: SAH binning ≈ 7 M, median key building and selection ≈ 7 M,
//! centroid boxes ≈ 3.5 M), spread over two threads. Tried and dropped: SAH down to 64 or 16 faces instead of 256
//! (41.1 M and 43.8 M per build, closest-point instructions only 1–3 %
//! lower), corner arrays filled by pushes in one pass (6.25 M instead of
//! 5.8 M in the collapse).
//!
//! Session 8 (same mesh, callgrind instructions on one thread, AVX2 query
//! path): the SAH-and-median builder of sessions 2–7 is replaced by the
//! Morton sort and Karras splits above, 40.9 → 24.1 M instructions per
//! build (the splits were 23 M: SAH binning, median selection, centroid
//! boxes; now a parallel sort of 20 000 keys and one binary search per
//! node); the corners, boxes and degeneracy are then computed in leaf order
//! (the refit and the collapse read them in order), and the nodes above
//! 2 048 faces are made in place before the subtrees below them are built
//! in parallel and copied once (the recursive join had copied every node
//! once per parallel level: a fifth of the build's time in stalls),
//! 24.1 → 22.9 M; one thread's CPU per build 8.5 → 5.5 ms. Query cost on
//! the new tree: closest point 8.37k → 8.41k instructions per query,
//! closed-mesh inside test (ray crossings) 6.68k → 7.29k. Measured on the
//! way: keeping SAH above 256, 1 024 or 4 096 faces with Morton splits below
//! cost 36.5, 33.6 and 31.7 M per build for the same query cost
//! (8.44k–8.51k, 7.07k–7.21k); halving each Morton run by count instead of
//! at its highest differing bit made queries 12 % (closest point) and 37 %
//! (inside tests) dearer; collapsing the root's subtrees in parallel
//! (+1.1 M instructions) and running the closed-cycle test beside the whole
//! build instead of beside the collapse were no faster under load.
//!
//! Used across the book for sparse constraints and registration (closest
//! points, §2.3.3 and §4.3) and for inside tests of cages and hulls (§4.3.2).

use crate::{Error, Result, TriMesh};
use rayon::prelude::*;
use std::f64::consts::PI;
use std::sync::OnceLock;

mod wide;

/// A point of the surface closest to a query: see [`TriangleBvh::closest_point`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClosestPoint {
    /// Euclidean distance from the query to [`point`](Self::point).
    pub distance: f64,
    /// The closest surface point.
    pub point: [f64; 3],
    /// Index of the face holding it (the smallest index among equally close faces).
    pub face: u32,
    /// Barycentric coordinates of `point` in `face`'s corners (sum to 1, each in `[0, 1]`).
    pub bary: [f64; 3],
}

/// A ray–triangle intersection: see [`TriangleBvh::ray_cast`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RayHit {
    /// Ray parameter: the hit is at `origin + t * dir` (in units of `|dir|`).
    pub t: f64,
    /// Index of the face hit.
    pub face: u32,
    /// Barycentric coordinates of the hit in `face`'s corners.
    pub bary: [f64; 3],
}

/// One node of the hierarchy, boxes in exact `f64`.
#[derive(Debug, Clone, Copy)]
struct Node {
    min: [f64; 3],
    max: [f64; 3],
    /// Inner node: index of the first child (the second is `first + 1`).
    /// Leaf: index of the first triangle in [`TriangleBvh::tris`].
    first: u32,
    /// Number of triangles; 0 for an inner node.
    count: u32,
}

/// The ball a query must stay out of for a node's far field to be used.
#[derive(Debug, Clone, Copy)]
struct FarBall {
    /// Area-weighted centroid p̃ of the node's triangles (the expansion centre).
    center: [f64; 3],
    /// (β·r)², β = [`FAR_FIELD_RATIO`] and r the largest distance from p̃ to
    /// a corner of the node's triangles (exact for leaves, a tight upper
    /// bound for inner nodes, see `compute_far_field`).
    limit2: f64,
}

/// Far-field moments of a node about its centre p̃ (Barill et al. 2018 §3.2),
/// with N_f = a_f n_f the area vector of triangle f and δ = x − p̃:
#[derive(Debug, Clone, Copy, Default)]
struct Expansion {
    /// Order 0: N = Σ_f N_f.
    area_normal: [f64; 3],
    /// Order 1: `first[k][j]` = Σ_f (c_f − p̃)_k N_f,j, c_f the centroid
    /// (exact: ∫_f δ dA = a_f (c_f − p̃)).
    first: [[f64; 3]; 3],
    /// Order 2: `second[i]` = Σ_f N_f,i (1/a_f)∫_f δ δᵀ dA as the symmetric
    /// (xx, yy, zz, xy, xz, yz), exact for flat triangles.
    second: [[f64; 6]; 3],
    /// w = 2u + v with u_k = Σ_i second[i]_(i,k) and v_i = tr second[i], the
    /// vector that the order-2 term contracts with r.
    w: [f64; 3],
}

/// β of Barill et al. 2018: a node whose centre p̃ is farther than β·r from
/// the query contributes its order-2 expansion; nearer nodes are opened down
/// to exact per-triangle sums. With β = 2.5 the relative truncation error of
/// one node is below (1/β)³ = 1/16 of its own solid angle and in practice far
/// smaller (the worst cases are points deep inside, where many equally sized
/// nodes are expanded; measured in `tests/bvh.rs`). β = 2 left errors up to
/// 5.3e-3 with the SAH tree of sessions 2–7; the winding number is no longer on the hot path
/// of closed-mesh inside tests (see [`TriangleBvh::contains`]), so accuracy
/// won.
const FAR_FIELD_RATIO: f64 = 2.5;

/// Largest number of triangles in a leaf: small leaves
/// keep the closest-point and near-field winding-number work local.
const MAX_LEAF_TRIANGLES: u32 = 4;

/// Traversal stacks live in a fixed array when the tree is at most this deep
/// (Morton splits over n triangles are O(log n) deep unless the centroids
/// are strongly clustered; deeper trees use a heap stack).
const INLINE_STACK: usize = 64;

/// Relative tolerance of the ray–triangle barycentric bounds, so that a ray
/// through an edge shared by two triangles hits at least one of them.
const RAY_EDGE_TOLERANCE: f64 = 1e-12;

/// A bounding volume hierarchy over the triangles of a [`TriMesh`], answering
/// closest-point, ray and inside/outside queries exactly in `f64`.
///
/// Built once per frame (≈ milliseconds for 20 000 triangles); queries are
/// `&self` and can run from many threads. It keeps its own copy of the
/// triangle corners, so the mesh may be dropped or changed afterwards (the
/// face indices returned still refer to the mesh it was built from).
#[derive(Debug, Clone)]
pub struct TriangleBvh {
    nodes: Vec<Node>,
    /// The eight-wide collapse of `nodes` that closest-point queries walk.
    wide: wide::Wide,
    /// Winding-number far field, on first use.
    far_field: OnceLock<FarField>,
    /// Triangle corners in leaf order.
    tris: Vec<[[f64; 3]; 3]>,
    /// Original face index of each entry of `tris`.
    faces: Vec<u32>,
    /// Depth of the tree (root = 1), bounding traversal stacks.
    depth: usize,
    /// The triangles form a closed 2-cycle (see [`is_closed_cycle`]): inside
    /// tests may count signed ray crossings instead of summing solid angles.
    closed: bool,
}

/// The far field of every node, for [`TriangleBvh::winding_number`].
#[derive(Debug, Clone)]
struct FarField {
    balls: Vec<FarBall>,
    expansions: Vec<Expansion>,
}

/// Per-triangle data of the far-field build, in leaf order.
#[derive(Clone, Copy)]
struct TriangleMoments {
    area: f64,
    centroid: [f64; 3],
    /// N_f = ½ (b − a) × (c − a).
    area_normal: [f64; 3],
    /// (1/a_f)∫_f (x − c_f)(x − c_f)ᵀ dA = (1/12) Σ_i (v_i − c_f)(v_i − c_f)ᵀ
    /// as (xx, yy, zz, xy, xz, yz).
    covariance: [f64; 6],
}

impl TriangleMoments {
    fn of(t: &[[f64; 3]; 3]) -> Self {
        let n = cross(sub(t[1], t[0]), sub(t[2], t[0]));
        let c = [0, 1, 2].map(|k| (t[0][k] + t[1][k] + t[2][k]) / 3.0);
        let mut cov = [0.0; 6];
        for v in t {
            let d = sub(*v, c);
            let o = outer_sym(d, d);
            for q in 0..6 {
                cov[q] += o[q] / 12.0;
            }
        }
        TriangleMoments {
            area: 0.5 * norm(n),
            centroid: c,
            area_normal: scale3(n, 0.5),
            covariance: cov,
        }
    }
}

impl TriangleBvh {
    /// Builds the hierarchy over every face of `mesh` (degenerate faces
    /// included: they are closest points like any other and never hit by rays).
    ///
    /// Errors when the mesh has no faces.
    pub fn new(mesh: &TriMesh) -> Result<Self> {
        let m = mesh.face_count();
        if m == 0 {
            return Err(Error::Invalid(
                "cannot build a triangle BVH over a mesh with no faces".into(),
            ));
        }
        if m > wide::MAX_FACES {
            return Err(Error::Invalid(format!(
                "{m} faces exceed the BVH's limit of {} faces",
                wide::MAX_FACES
            )));
        }
        // A linear BVH (Lauterbach et al. 2009): the faces sorted by the
        // Morton code of their centroid, each node split where the Morton
        // grid cuts its run of codes (see `morton_split`), leaves of at most
        // MAX_LEAF_TRIANGLES faces; nodes are laid out with siblings
        // adjacent and children after their parent, and each leaf's
        // triangles are contiguous in `tris`, so every subtree owns a
        // contiguous range.
        // The Morton grid: cubic, over the vertices' box (the centroids lie
        // inside it), 2^21 cells per axis.
        let (vmin, vmax) = mesh.positions().iter().fold(EMPTY_BOX, |mut b, &v| {
            grow(&mut b, v);
            b
        });
        let extent = (0..3).map(|k| vmax[k] - vmin[k]).fold(0.0, f64::max);
        let grid = if extent > 0.0 {
            MORTON_CELLS as f64 / extent
        } else {
            0.0
        };
        // One parallel pass over the faces: the sort keys (Morton code,
        // then face index: unique, so the order does not depend on the sort).
        let mut keys: Vec<u128> = (0..m)
            .into_par_iter()
            .with_min_len(4096)
            .map(|f| {
                let t = mesh.face_corners(f);
                let c = [0, 1, 2].map(|k| (t[0][k] + t[1][k] + t[2][k]) / 3.0);
                (morton_code(c, vmin, grid) as u128) << 32 | f as u128
            })
            .collect();
        keys.par_sort_unstable();
        // One parallel pass in leaf order: the codes for the splits, the
        // corners, their boxes (read in order by the refit and the collapse)
        // and which triangles the closest-point routine must treat as edges.
        #[allow(clippy::type_complexity)]
        let ((codes, faces), (tris, (boxes, degenerate))): (
            (Vec<u64>, Vec<u32>),
            (Vec<[[f64; 3]; 3]>, (Vec<Aabb>, Vec<bool>)),
        ) = keys
            .par_iter()
            .with_min_len(4096)
            .map(|&key| {
                let f = key as u32;
                let t = mesh.face_corners(f as usize);
                let lo = [0, 1, 2].map(|k| lesser(lesser(t[0][k], t[1][k]), t[2][k]));
                let hi = [0, 1, 2].map(|k| greater(greater(t[0][k], t[1][k]), t[2][k]));
                let degenerate = is_degenerate(&t);
                (((key >> 32) as u64, f), (t, ((lo, hi), degenerate)))
            })
            .unzip();
        drop(keys);
        let (nodes, depth) = build_tree(&codes, &boxes);
        drop(codes);
        debug_assert_eq!(tris.len(), m, "every face in exactly one leaf");
        // The collapse is serial: the closed-cycle test runs beside it
        // rather than beside the parallel build.
        let (wide, closed) = rayon::join(
            || wide::collapse(&nodes, &tris, &faces, &boxes, &degenerate),
            || is_closed_cycle(mesh.vertex_count(), mesh.triangles()),
        );
        let out = TriangleBvh {
            nodes,
            wide,
            far_field: OnceLock::new(),
            tris,
            faces,
            depth,
            closed,
        };
        Ok(out)
    }

    /// Number of triangles indexed.
    pub fn face_count(&self) -> usize {
        self.tris.len()
    }

    /// The far-field data of the winding number, built on first use: only
    /// open surfaces and ambiguous inside tests need it, so a tree built
    /// for closest points or closed-mesh inside tests never pays for it.
    fn far_field(&self) -> &FarField {
        self.far_field.get_or_init(|| self.compute_far_field())
    }

    /// The far-field centres, moments and radii of every node, bottom-up
    /// (boxes already refit).
    fn compute_far_field(&self) -> FarField {
        let count = self.nodes.len();
        let moments: Vec<TriangleMoments> = self.tris.iter().map(TriangleMoments::of).collect();
        let mut expansions = vec![Expansion::default(); count];
        let mut centers = vec![[0.0; 3]; count];
        let mut areas = vec![0.0; count];
        for i in (0..count).rev() {
            let node = self.nodes[i];
            let (lo, hi) = (node.min, node.max);
            let mut area = 0.0;
            let mut weighted = [0.0; 3];
            if node.count > 0 {
                let range = node.first as usize..(node.first + node.count) as usize;
                for tm in &moments[range.clone()] {
                    area += tm.area;
                    for k in 0..3 {
                        weighted[k] += tm.area * tm.centroid[k];
                    }
                }
                let center = node_center(area, weighted, lo, hi);
                let e = &mut expansions[i];
                for tm in &moments[range] {
                    let dc = sub(tm.centroid, center);
                    let mut q = outer_sym(dc, dc);
                    for (qv, cv) in q.iter_mut().zip(tm.covariance) {
                        *qv += cv;
                    }
                    let nf = tm.area_normal;
                    for a in 0..3 {
                        e.area_normal[a] += nf[a];
                        for b in 0..3 {
                            e.first[a][b] += dc[a] * nf[b];
                        }
                        for s in 0..6 {
                            e.second[a][s] += nf[a] * q[s];
                        }
                    }
                }
                centers[i] = center;
            } else {
                let l = node.first as usize;
                for c in [l, l + 1] {
                    for k in 0..3 {
                        weighted[k] += areas[c] * centers[c][k];
                    }
                    area += areas[c];
                }
                let center = node_center(area, weighted, lo, hi);
                // Shift each child's moments from its centre q to p̃
                // (s = q − p̃, δ' = δ + s):
                //   first'[k][j]  = first[k][j] + s_k N_j,
                //   second'[i]_jk = second[i]_jk + first[j][i] s_k + s_j first[k][i] + s_j s_k N_i.
                let mut e = Expansion::default();
                for c in [l, l + 1] {
                    let ce = &expansions[c];
                    let s = sub(centers[c], center);
                    for a in 0..3 {
                        e.area_normal[a] += ce.area_normal[a];
                        for b in 0..3 {
                            e.first[a][b] += ce.first[a][b] + s[a] * ce.area_normal[b];
                        }
                        for (q, (j, k)) in SYM.iter().enumerate() {
                            e.second[a][q] += ce.second[a][q]
                                + ce.first[*j][a] * s[*k]
                                + s[*j] * ce.first[*k][a]
                                + s[*j] * s[*k] * ce.area_normal[a];
                        }
                    }
                }
                expansions[i] = e;
                centers[i] = center;
            }
            areas[i] = area;
        }
        for e in &mut expansions {
            let mut w = [0.0; 3];
            for a in 0..3 {
                for k in 0..3 {
                    // u_k = Σ_i second[i]_(i,k), v_i = Σ_j second[i]_(j,j).
                    w[k] += 2.0 * e.second[a][sym_index(a, k)];
                }
                w[a] += e.second[a][0] + e.second[a][1] + e.second[a][2];
            }
            e.w = w;
        }
        // Radii, bottom-up: a leaf's is exactly the farthest corner of its
        // triangles from p̃; an inner node's is the smaller of two upper bounds
        // of its farthest corner, the children's balls seen from p̃ and the
        // farthest corner of its box (O(nodes) instead of rescanning every
        // subtree). An upper bound only opens a node a little earlier: the
        // result is as accurate, never less.
        let mut radii = vec![0.0f64; count];
        for i in (0..count).rev() {
            let node = &self.nodes[i];
            let c = centers[i];
            radii[i] = if node.count > 0 {
                self.tris[node.first as usize..(node.first + node.count) as usize]
                    .iter()
                    .flatten()
                    .map(|&v| norm(sub(v, c)))
                    .fold(0.0, f64::max)
            } else {
                let l = node.first as usize;
                let balls = [l, l + 1].map(|ch| norm(sub(centers[ch], c)) + radii[ch]);
                let mut r2 = 0.0;
                for k in 0..3 {
                    let d = (c[k] - node.min[k]).abs().max((node.max[k] - c[k]).abs());
                    r2 += d * d;
                }
                r2.sqrt().min(balls[0].max(balls[1]))
            };
        }
        let balls = centers
            .iter()
            .zip(&radii)
            .map(|(&center, &r)| FarBall {
                center,
                limit2: (FAR_FIELD_RATIO * r) * (FAR_FIELD_RATIO * r),
            })
            .collect();
        FarField { balls, expansions }
    }

    /// The point of the surface closest to `p`, with its face and barycentric
    /// coordinates; `None` when `p` is not finite.
    ///
    /// Exact point–triangle distance by the Voronoi-region method of Ericson,
    /// *Real-Time Collision Detection* (2005) §5.1.5, in `f64`, with a
    /// nearest-child-first traversal pruned by the exact squared distance to
    /// each node's box (a node is skipped only when strictly farther than the
    /// best so far, so every tie is seen). Among equally close faces the
    /// smallest index wins. Used for the closest-point constraints of §2.3.3
    /// and the ICP-like registration of §4.3.
    pub fn closest_point(&self, p: [f64; 3]) -> Option<ClosestPoint> {
        if !p.iter().all(|c| c.is_finite()) {
            return None;
        }
        let found = self.closest_with(p, false);
        found.map(|(d2, face, point, bary)| ClosestPoint {
            distance: d2.sqrt(),
            point,
            face,
            bary,
        })
    }

    /// The closest point by [`wide::closest`] as `(squared distance, face,
    /// point, barycentric coordinates)`; `portable` skips the AVX-512 path.
    fn closest_with(&self, p: [f64; 3], portable: bool) -> Option<(f64, u32, [f64; 3], [f64; 3])> {
        // Each wide node visited leaves at most WIDTH − 1 siblings pending.
        let need = (wide::WIDTH - 1) * self.wide.depth + 1;
        if need <= INLINE_STACK {
            wide::closest(&self.wide, p, &mut [(0, 0.0); INLINE_STACK], portable)
        } else {
            wide::closest(&self.wide, p, &mut vec![(0, 0.0); need], portable)
        }
    }

    /// [`closest_point`](Self::closest_point) for many points, in parallel
    /// (rayon); the result does not depend on the thread count.
    pub fn closest_points(&self, points: &[[f64; 3]]) -> Vec<Option<ClosestPoint>> {
        points
            .par_iter()
            .with_min_len(64)
            .map(|&p| self.closest_point(p))
            .collect()
    }

    /// The first face hit by the ray `origin + t·dir`, `0 ≤ t ≤ t_max`;
    /// `None` on a miss or a non-finite or zero ray.
    ///
    /// Möller & Trumbore (1997), "Fast, minimum storage ray–triangle
    /// intersection", in `f64`, with barycentric bounds widened by a relative
    /// 1e-12 so a ray through an edge or vertex shared by several triangles
    /// hits at least one of them (it may report either; among equal `t` the
    /// smallest face index wins). Triangles parallel to the ray are never hit.
    pub fn ray_cast(&self, origin: [f64; 3], dir: [f64; 3], t_max: f64) -> Option<RayHit> {
        let ray = Ray::new(origin, dir, t_max)?;
        let mut best: Option<RayHit> = None;
        let mut limit = t_max;
        let mut stack: Vec<(u32, f64)> = Vec::with_capacity(self.depth + 2);
        if let Some(t) = ray.box_entry(&self.nodes[0], limit) {
            stack.push((0, t));
        }
        while let Some((i, t_enter)) = stack.pop() {
            if t_enter > limit {
                continue;
            }
            let node = &self.nodes[i as usize];
            if node.count > 0 {
                for k in node.first..node.first + node.count {
                    if let Some((t, bary)) =
                        ray_triangle_intersection(origin, dir, self.tris[k as usize])
                    {
                        let face = self.faces[k as usize];
                        let better = t <= limit
                            && match best {
                                None => true,
                                Some(b) => t < b.t || (t == b.t && face < b.face),
                            };
                        if better {
                            limit = t;
                            best = Some(RayHit { t, face, bary });
                        }
                    }
                }
            } else {
                let l = node.first;
                let tl = ray.box_entry(&self.nodes[l as usize], limit);
                let tr = ray.box_entry(&self.nodes[l as usize + 1], limit);
                match (tl, tr) {
                    (Some(a), Some(b)) if a <= b => {
                        stack.push((l + 1, b));
                        stack.push((l, a));
                    }
                    (Some(a), Some(b)) => {
                        stack.push((l, a));
                        stack.push((l + 1, b));
                    }
                    (Some(a), None) => stack.push((l, a)),
                    (None, Some(b)) => stack.push((l + 1, b)),
                    (None, None) => {}
                }
            }
        }
        best
    }

    /// Every face hit by the ray `origin + t·dir`, `0 ≤ t ≤ t_max`, sorted by
    /// `t` then face index (same intersection test as
    /// [`ray_cast`](Self::ray_cast)). A ray through an edge shared by two faces
    /// may list both, at the same `t`.
    pub fn ray_cast_all(&self, origin: [f64; 3], dir: [f64; 3], t_max: f64) -> Vec<RayHit> {
        let mut hits = Vec::new();
        let Some(ray) = Ray::new(origin, dir, t_max) else {
            return hits;
        };
        let mut stack: Vec<u32> = Vec::with_capacity(self.depth + 2);
        stack.push(0);
        while let Some(i) = stack.pop() {
            let node = &self.nodes[i as usize];
            if ray.box_entry(node, t_max).is_none() {
                continue;
            }
            if node.count > 0 {
                for k in node.first..node.first + node.count {
                    if let Some((t, bary)) =
                        ray_triangle_intersection(origin, dir, self.tris[k as usize])
                        && t <= t_max
                    {
                        hits.push(RayHit {
                            t,
                            face: self.faces[k as usize],
                            bary,
                        });
                    }
                }
            } else {
                stack.push(node.first + 1);
                stack.push(node.first);
            }
        }
        hits.sort_by(|a, b| a.t.total_cmp(&b.t).then(a.face.cmp(&b.face)));
        hits
    }

    /// Generalized winding number of the surface at `p` (NaN when `p` is not
    /// finite): 1 inside and 0 outside a closed, outward-oriented surface, −1
    /// inside an inward-oriented one, and a smooth measure of insideness for
    /// open or self-intersecting surfaces.
    ///
    /// w(p) = Σ_f Ω_f(p) / 4π (Jacobson, Kavan & Sorkine-Hornung 2013, "Robust
    /// inside-outside segmentation using generalized winding numbers"), each
    /// triangle's signed solid angle Ω_f by Van Oosterom & Strackee (1983),
    /// see [`triangle_solid_angle`]. Evaluated hierarchically after Barill et
    /// al. 2018, "Fast winding numbers for soups and clouds", §3.2: a node
    /// whose area-weighted centre p̃ is farther from `p` than β = 2.5 times its
    /// radius r (the largest distance from p̃ to a corner of its triangles)
    /// contributes its order-2 Taylor expansion about p̃ (see `far_field`);
    /// every nearer node is opened, down to the exact Van Oosterom–Strackee
    /// sum over its triangles. So the result is **exact near the surface**:
    /// every triangle within 2.5r of `p` for the r of each of its enclosing
    /// nodes, in particular every triangle of every leaf within 2.5 times its own
    /// radius, is summed exactly; the far-field truncation error is measured up
    /// to 1.0e-3 on the test shapes (tested at 5e-3) (`tests/bvh.rs`), far inside the ½ margin that
    /// [`contains`](Self::contains) uses. [`winding_number_exact`] is the
    /// brute-force reference.
    pub fn winding_number(&self, p: [f64; 3]) -> f64 {
        if !p.iter().all(|c| c.is_finite()) {
            return f64::NAN;
        }
        let sum = if self.depth <= INLINE_STACK {
            self.solid_angle_with(p, &mut [0; INLINE_STACK])
        } else {
            self.solid_angle_with(p, &mut vec![0; self.depth])
        };
        sum / (4.0 * PI)
    }

    /// Σ_f Ω_f(p) by the hierarchical evaluation, with a traversal stack of
    /// at least `depth` entries.
    fn solid_angle_with(&self, p: [f64; 3], stack: &mut [u32]) -> f64 {
        let far = self.far_field();
        let mut sum = 0.0;
        let mut sp = 0usize;
        let mut cur = 0u32;
        loop {
            let ball = &far.balls[cur as usize];
            let d = sub(ball.center, p);
            let dist2 = dot(d, d);
            let node = &self.nodes[cur as usize];
            if dist2 > ball.limit2 {
                sum += far_field(&far.expansions[cur as usize], d, dist2);
            } else if node.count > 0 {
                for t in &self.tris[node.first as usize..(node.first + node.count) as usize] {
                    sum += triangle_solid_angle(p, *t);
                }
            } else {
                stack[sp] = node.first + 1;
                sp += 1;
                cur = node.first;
                continue;
            }
            if sp == 0 {
                return sum;
            }
            sp -= 1;
            cur = stack[sp];
        }
    }

    /// Whether `p` is inside the surface: its generalized winding number is
    /// ≥ ½ (Jacobson et al. 2013). `false` for a non-finite `p`. Robust to
    /// small holes and self-intersections; for an inward-oriented surface
    /// nothing is inside.
    ///
    /// For a **closed** surface (every edge run as often in each direction,
    /// [`is_closed_cycle`]) the winding number at a point off the surface is
    /// an integer, and it equals the signed number of crossings of any ray
    /// from the point (+1 leaving through a face, −1 entering; the degree of
    /// the surface around the point). So a closed mesh is tested by one ray
    /// walk through the tree instead of a solid-angle sum: that gives the
    /// exact winding number at the cost of a ray cast (≈ 30× less work than
    /// the hierarchical sum on crane). The crossing predicate is the
    /// orientation of the ray's line against each triangle edge, a triple
    /// product whose sign flips exactly between the two faces of a shared
    /// edge (no crack, no double count). A point on a face (within a
    /// relative 1e-10 of its plane, clearly inside it) gets the exact
    /// winding number there, the mean of the two sides' (½ on a closed
    /// outward surface), so points on the surface count as inside (the
    /// hierarchical sum there is ½ only up to its truncation error, and
    /// costs ≈ 20× the ray walk). Whenever a crossing is
    /// ambiguous — the line passes within a relative 1e-10 of an edge or
    /// vertex, or the point lies within that of a crossed face's plane
    /// without being on the face — another direction is tried (three in
    /// all), and after that the point is decided by the hierarchical
    /// [`winding_number`](Self::winding_number), which is exact near the
    /// surface. Open surfaces always use the winding number.
    pub fn contains(&self, p: [f64; 3]) -> bool {
        if !p.iter().all(|c| c.is_finite()) {
            return false;
        }
        if self.closed {
            for dir in self.ray_directions(p).into_iter().take(3) {
                // Twice the winding number: w ≥ ½.
                if let Some(w2) = self.signed_crossings(p, dir) {
                    return w2 >= 1;
                }
            }
        }
        self.winding_number(p) >= 0.5
    }

    /// The six axis directions, each slightly tilted off its axis (so that
    /// the ray does not run along the grid lines of axis-aligned meshes),
    /// nearest exit of the root box first: shorter rays open fewer nodes.
    fn ray_directions(&self, p: [f64; 3]) -> [[f64; 3]; 6] {
        let root = &self.nodes[0];
        let mut exits = [(0.0f64, 0usize); 6];
        for k in 0..3 {
            exits[2 * k] = (root.max[k] - p[k], 2 * k);
            exits[2 * k + 1] = (p[k] - root.min[k], 2 * k + 1);
        }
        exits.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        // Tilts with no simple ratio between them.
        const TILT: [f64; 2] = [0.013_547_291_8, 0.021_861_503_7];
        exits.map(|(_, i)| {
            let (axis, sign) = (i / 2, if i % 2 == 0 { 1.0 } else { -1.0 });
            let mut d = [0.0; 3];
            d[axis] = sign;
            d[(axis + 1) % 3] = TILT[0];
            d[(axis + 2) % 3] = TILT[1];
            d
        })
    }

    /// Twice the signed number of crossings of the ray `p + t·dir`, t > 0,
    /// with the triangles (+2 where the ray leaves through the front of a
    /// face, ±1 for a face that `p` lies on, see [`line_crossing`]): twice
    /// the winding number at `p`. `None` when a crossing is ambiguous (see
    /// [`contains`](Self::contains)).
    fn signed_crossings(&self, p: [f64; 3], dir: [f64; 3]) -> Option<i64> {
        let ray = Ray::new(p, dir, f64::INFINITY)?;
        let mut count = 0i64;
        let mut stack = [0u32; INLINE_STACK];
        let mut heap_stack: Vec<u32> = Vec::new();
        let deep = self.depth > INLINE_STACK;
        let mut sp = 0usize;
        let mut cur = 0u32;
        if ray.box_entry(&self.nodes[0], f64::INFINITY).is_none() {
            return Some(0);
        }
        loop {
            let node = &self.nodes[cur as usize];
            if node.count > 0 {
                for t in &self.tris[node.first as usize..(node.first + node.count) as usize] {
                    count += line_crossing(p, dir, t)? as i64;
                }
            } else {
                let l = node.first;
                let hit_l = ray
                    .box_entry(&self.nodes[l as usize], f64::INFINITY)
                    .is_some();
                let hit_r = ray
                    .box_entry(&self.nodes[l as usize + 1], f64::INFINITY)
                    .is_some();
                match (hit_l, hit_r) {
                    (true, true) => {
                        if deep {
                            heap_stack.push(l + 1);
                        } else {
                            stack[sp] = l + 1;
                            sp += 1;
                        }
                        cur = l;
                        continue;
                    }
                    (true, false) => {
                        cur = l;
                        continue;
                    }
                    (false, true) => {
                        cur = l + 1;
                        continue;
                    }
                    (false, false) => {}
                }
            }
            if deep {
                match heap_stack.pop() {
                    Some(n) => cur = n,
                    None => return Some(count),
                }
            } else {
                if sp == 0 {
                    return Some(count);
                }
                sp -= 1;
                cur = stack[sp];
            }
        }
    }

    /// [`contains`](Self::contains) for many points, in parallel (rayon); the
    /// result does not depend on the thread count.
    pub fn contains_many(&self, points: &[[f64; 3]]) -> Vec<bool> {
        points
            .par_iter()
            .with_min_len(64)
            .map(|&p| self.contains(p))
            .collect()
    }
}

/// Subtrees of at most this many faces are built by one task each (see [`build_tree`]).
const PARALLEL_BUILD: usize = 2048;

const BLANK: Node = Node {
    min: [0.0; 3],
    max: [0.0; 3],
    first: 0,
    count: 0,
};

/// A box as `(min, max)` corners.
type Aabb = ([f64; 3], [f64; 3]);

/// The empty box: +∞ below, −∞ above.
const EMPTY_BOX: Aabb = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);

/// Grows `b` to hold the point `c`.
#[inline(always)]
fn grow(b: &mut Aabb, c: [f64; 3]) {
    for k in 0..3 {
        b.0[k] = lesser(b.0[k], c[k]);
        b.1[k] = greater(b.1[k], c[k]);
    }
}

/// Cells per axis of the Morton grid, minus one (21 bits per axis: the
/// three interleaved fit in a `u64`).
const MORTON_CELLS: u32 = (1 << 21) - 1;

/// The Morton code (Morton 1966; as used for BVHs by Lauterbach et al.
/// 2009, "Fast BVH construction on GPUs") of the point `c`: its cell on the
/// cubic grid of `grid` cells per unit length from `origin`, the three
/// 21-bit cell coordinates' bits interleaved (x lowest). Points below the
/// grid (and NaN) clamp to cell 0, points above it to the last cell.
#[inline]
fn morton_code(c: [f64; 3], origin: [f64; 3], grid: f64) -> u64 {
    // `as u32` saturates (NaN to 0).
    let cell = |k: usize| (((c[k] - origin[k]) * grid) as u32).min(MORTON_CELLS) as u64;
    spread_bits(cell(0)) | spread_bits(cell(1)) << 1 | spread_bits(cell(2)) << 2
}

/// The 21 low bits of `x` moved to bits 0, 3, 6, …, 60.
#[inline]
fn spread_bits(x: u64) -> u64 {
    let mut x = x & 0x1f_ffff;
    x = (x | x << 32) & 0x001f_0000_0000_ffff;
    x = (x | x << 16) & 0x001f_0000_ff00_00ff;
    x = (x | x << 8) & 0x100f_00f0_0f00_f00f;
    x = (x | x << 4) & 0x10c3_0c30_c30c_30c3;
    x = (x | x << 2) & 0x1249_2492_4924_9249;
    x
}

/// Where a run of sorted Morton codes (more than a leaf) is split: at the
/// highest bit in which its first and last codes differ (the codes before
/// have it clear, those after set: the plane of the Morton grid that cuts
/// the run; Karras 2012, "Maximizing parallelism in the construction of
/// BVHs, octrees, and k-d trees"), or, for a run of equal codes, in half,
/// the left part getting half the leaves it needs (rounded up), each full.
#[inline]
fn morton_split(codes: &[u64]) -> usize {
    let n = codes.len();
    let (first, last) = (codes[0], codes[n - 1]);
    if first == last {
        let leaf = MAX_LEAF_TRIANGLES as usize;
        return (n.div_ceil(leaf).div_ceil(2) * leaf).min(n - 1);
    }
    let bit = 1u64 << (63 - (first ^ last).leading_zeros());
    codes.partition_point(|&c| c & bit == 0)
}

/// A node still to build: (index in its node vector, range of the leaf
/// order, depth).
type Pending = (usize, usize, usize, usize);

/// Splits pending node `(dst, lo, hi, d)` at [`morton_split`]: appends its
/// two children (adjacent, left first) and pushes them on `stack`, the left
/// one on top, so the build proceeds depth first from left to right.
fn split_node(
    codes: &[u64],
    nodes: &mut Vec<Node>,
    stack: &mut Vec<Pending>,
    (dst, lo, hi, d): Pending,
) {
    let mid = lo + morton_split(&codes[lo..hi]);
    let child = nodes.len();
    nodes[dst].first = child as u32;
    nodes.push(BLANK);
    nodes.push(BLANK);
    stack.push((child + 1, mid, hi, d + 1));
    stack.push((child, lo, mid, d + 1));
}

/// Builds the tree over the faces in leaf order (sorted by their Morton
/// codes `codes`; `boxes` holds every face's box in leaf order), splitting
/// each node by [`morton_split`]. Returns its nodes (root first, siblings
/// adjacent, children after their parent) and its depth.
///
/// The nodes of more than [`PARALLEL_BUILD`] faces are made first, in
/// place; the subtrees below them are then built in parallel (see
/// [`build_subtree`]) and appended in order, each copied once, and the top
/// nodes' boxes refit from their children. The tree is the same whatever
/// the thread count.
fn build_tree(codes: &[u64], boxes: &[Aabb]) -> (Vec<Node>, usize) {
    let m = codes.len();
    let mut nodes = vec![BLANK];
    // (node, range of the leaf order, depth) of each subtree left to
    // build_subtree, from left to right.
    let mut frontier = Vec::new();
    let mut stack = vec![(0usize, 0usize, m, 1usize)];
    while let Some((dst, lo, hi, d)) = stack.pop() {
        if hi - lo <= PARALLEL_BUILD {
            frontier.push((dst, lo, hi, d));
            continue;
        }
        split_node(codes, &mut nodes, &mut stack, (dst, lo, hi, d));
    }
    let top = nodes.len();
    let parts: Vec<(Vec<Node>, usize)> = frontier
        .par_iter()
        .map(|&(_, lo, hi, _)| build_subtree(&codes[lo..hi], lo, boxes))
        .collect();
    nodes.reserve(parts.iter().map(|(p, _)| p.len() - 1).sum());
    let mut depth = 0;
    for (&(dst, _, _, d), (part, part_depth)) in frontier.iter().zip(&parts) {
        // A part is [its root, the rest], inner nodes' `first` local to it.
        let base = nodes.len();
        let shift = |n: Node| {
            if n.count > 0 {
                n
            } else {
                Node {
                    first: (n.first as usize - 1 + base) as u32,
                    ..n
                }
            }
        };
        nodes[dst] = shift(part[0]);
        nodes.extend(part[1..].iter().map(|&n| shift(n)));
        depth = depth.max(d - 1 + part_depth);
    }
    // The top's inner nodes are those whose children are top nodes too.
    for i in (0..top).rev() {
        let n = nodes[i];
        if n.count == 0 && (n.first as usize) < top {
            (nodes[i].min, nodes[i].max) =
                union_box(&nodes[n.first as usize], &nodes[n.first as usize + 1]);
        }
    }
    (nodes, depth)
}

/// Builds the subtree over the faces `offset..offset + codes.len()` of the
/// leaf order (sorted by their Morton codes `codes`; `boxes` holds every
/// face's box in leaf order), splitting each node by [`morton_split`].
/// Returns its nodes (root first, siblings adjacent, children after their
/// parent; inner nodes' `first` local to this vector, leaves' `first`
/// global) and its depth.
fn build_subtree(codes: &[u64], offset: usize, boxes: &[Aabb]) -> (Vec<Node>, usize) {
    let m = codes.len();
    let mut nodes: Vec<Node> = Vec::with_capacity(2 * m / MAX_LEAF_TRIANGLES as usize + 2);
    nodes.push(BLANK);
    let mut depth = 0;
    // (node, range of `order`, depth)
    let mut stack = vec![(0usize, 0usize, m, 1usize)];
    while let Some((dst, lo, hi, d)) = stack.pop() {
        depth = depth.max(d);
        let n = hi - lo;
        if n <= MAX_LEAF_TRIANGLES as usize {
            nodes[dst].first = (offset + lo) as u32;
            nodes[dst].count = n as u32;
            continue;
        }
        split_node(codes, &mut nodes, &mut stack, (dst, lo, hi, d));
    }
    // Exact boxes bottom-up (children come after their parent): a leaf's
    // is the union of its faces' boxes, the extremes of its corners.
    for i in (0..nodes.len()).rev() {
        let n = nodes[i];
        let (lo, hi) = if n.count > 0 {
            let start = n.first as usize;
            let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
            for (bl, bh) in &boxes[start..start + n.count as usize] {
                for k in 0..3 {
                    lo[k] = lesser(lo[k], bl[k]);
                    hi[k] = greater(hi[k], bh[k]);
                }
            }
            (lo, hi)
        } else {
            union_box(&nodes[n.first as usize], &nodes[n.first as usize + 1])
        };
        nodes[i].min = lo;
        nodes[i].max = hi;
    }
    (nodes, depth)
}

/// The smallest box holding the boxes of `a` and `b`.
#[inline]
fn union_box(a: &Node, b: &Node) -> ([f64; 3], [f64; 3]) {
    (
        [0, 1, 2].map(|k| lesser(a.min[k], b.min[k])),
        [0, 1, 2].map(|k| greater(a.max[k], b.max[k])),
    )
}

/// Relative size below which a crossing predicate counts as ambiguous.
const CROSSING_TOLERANCE: f64 = 1e-10;

/// How the ray `p + t·dir` (t > 0) meets triangle `t`, as twice its
/// contribution to the winding number at `p`: +2 when it crosses the face
/// towards its front (`dir · n > 0`), −2 towards its back, 0 when it misses,
/// ±1 when `p` lies on the face, `None` when that is ambiguous.
///
/// With a, b, c the corners relative to `p`, the ray's line passes through
/// the triangle when the three edge orientations `dir · (a × b)`,
/// `dir · (b × c)`, `dir · (c × a)` have one sign (their sum is `dir · n`,
/// n = (b − a) × (c − a)), and the crossing is ahead of `p` when
/// `a · (b × c)` (six times the signed volume of p and the face) has that
/// sign too. A shared edge gets exactly opposite orientations in its two
/// faces (the cross product of swapped floats is negated exactly), so a ray
/// near an edge crosses exactly one of them; orientations within a relative
/// [`CROSSING_TOLERANCE`] of 0 (the line grazes an edge or vertex) are
/// reported as ambiguous.
///
/// When the line crosses the face with `p` within that relative tolerance
/// of its plane, and `p` projects clearly inside the face (the orientations
/// `n · (a × b)`, `n · (b × c)`, `n · (c × a)` all clear and positive), `p`
/// is on the face's interior, where the winding number is the mean of its
/// values on the two sides (½ on a closed outward surface, Jacobson et al.
/// 2013): the ray from just behind the face crosses it once more than the
/// ray from just in front of it, so the face counts half (±1 here). Any
/// other crossing that close to the plane is ambiguous.
#[inline]
fn line_crossing(p: [f64; 3], dir: [f64; 3], t: &[[f64; 3]; 3]) -> Option<i8> {
    const TOL2: f64 = CROSSING_TOLERANCE * CROSSING_TOLERANCE;
    let a = sub(t[0], p);
    let b = sub(t[1], p);
    let c = sub(t[2], p);
    let bc = cross(b, c);
    let (ab, ca) = (cross(a, b), cross(c, a));
    let s = [dot(dir, ab), dot(dir, bc), dot(dir, ca)];
    let (la2, lb2, lc2) = (dot(a, a), dot(b, b), dot(c, c));
    let ld2 = dot(dir, dir);
    // |s_i| > tol·|dir|·|u|·|v|, compared squared.
    let pairs = [la2 * lb2, lb2 * lc2, lc2 * la2];
    let bound = pairs.map(|x| TOL2 * ld2 * x);
    let clear = [0, 1, 2].map(|i| s[i] * s[i] > bound[i]);
    let clear_pos = (0..3).any(|i| clear[i] && s[i] > 0.0);
    let clear_neg = (0..3).any(|i| clear[i] && s[i] < 0.0);
    if clear_pos && clear_neg {
        return Some(0);
    }
    if !(clear[0] && clear[1] && clear[2]) {
        return None;
    }
    // The line crosses the triangle's interior, towards its front when
    // dir · n = Σ s_i > 0.
    let front = s[0] > 0.0;
    let vol = dot(a, bc);
    if vol * vol <= TOL2 * la2 * lb2 * lc2 {
        // p on the plane: on the face when it projects inside it.
        let n = add(add(ab, bc), ca);
        let ln2 = dot(n, n);
        let o = [dot(n, ab), dot(n, bc), dot(n, ca)];
        let inside = (0..3).all(|i| o[i] > 0.0 && o[i] * o[i] > TOL2 * ln2 * pairs[i]);
        return inside.then_some(if front { 1 } else { -1 });
    }
    Some(match (front, vol > 0.0) {
        (true, true) => 2,
        (false, false) => -2,
        _ => 0,
    })
}

/// Whether `triangles` form a closed 2-cycle: every undirected edge is run
/// as many times from a to b as from b to a (a closed, consistently oriented
/// surface satisfies this; so do several such surfaces, touching or
/// intersecting). Sides joining a vertex to itself are ignored. Then the
/// winding number is an integer off the surface and equals the signed ray
/// crossing count (used by [`TriangleBvh::contains`]).
pub fn is_closed_cycle(vertex_count: usize, triangles: &[[u32; 3]]) -> bool {
    if triangles.is_empty() {
        return false;
    }
    // Counting sort of the directed sides by their lower vertex, then the
    // signed multiplicity of each edge within its bucket, summed in a
    // per-upper-vertex scratch array (no sort: one pass to add, one to check
    // and clear).
    let mut start = vec![0u32; vertex_count + 1];
    for t in triangles {
        for i in 0..3 {
            let (a, b) = (t[i], t[(i + 1) % 3]);
            if a != b {
                start[a.min(b) as usize + 1] += 1;
            }
        }
    }
    for v in 0..vertex_count {
        start[v + 1] += start[v];
    }
    let mut fill = start.clone();
    // Upper vertex, and +1 for a side from the lower vertex, −1 towards it.
    let mut sides = vec![(0u32, 0i32); start[vertex_count] as usize];
    for t in triangles {
        for i in 0..3 {
            let (a, b) = (t[i], t[(i + 1) % 3]);
            if a != b {
                let lo = a.min(b) as usize;
                sides[fill[lo] as usize] = (a.max(b), if a < b { 1 } else { -1 });
                fill[lo] += 1;
            }
        }
    }
    drop(fill);
    let mut balance = vec![0i32; vertex_count];
    for v in 0..vertex_count {
        let bucket = &sides[start[v] as usize..start[v + 1] as usize];
        for &(hi, dir) in bucket {
            balance[hi as usize] += dir;
        }
        for &(hi, _) in bucket {
            if balance[hi as usize] != 0 {
                return false;
            }
            balance[hi as usize] = 0;
        }
    }
    true
}

/// Order-2 far-field solid angle of a node seen from p, with r = p̃ − p
/// (`d`), ρ = |r|: the Taylor expansion of Σ_f ∫_f n_f·(x − p)/|x − p|³ dA
/// about p̃ (Barill et al. 2018 §3.2), i.e. of −∇(1/|y|) at y = r + δ:
///
/// Ω ≈ r·N/ρ³ + (tr M − 3 rᵀMr/ρ²)/ρ³ − (3/2)(w·r)/ρ⁵ + (15/2) C[r,r,r]/ρ⁷
///
/// with N, M = `first`, C = `second` and w the moments of [`Expansion`]
/// (the last two terms are −½ Σ_ijk ∂³(1/ρ)/∂r_i∂r_j∂r_k C_ijk).
#[inline]
fn far_field(e: &Expansion, d: [f64; 3], dist2: f64) -> f64 {
    let inv2 = 1.0 / dist2;
    let inv3 = inv2 * inv2.sqrt();
    let m = &e.first;
    let trace = m[0][0] + m[1][1] + m[2][2];
    let rmr = d[0] * dot(m[0], d) + d[1] * dot(m[1], d) + d[2] * dot(m[2], d);
    let mut crrr = 0.0;
    for (i, c) in e.second.iter().enumerate() {
        let q = c[0] * d[0] * d[0]
            + c[1] * d[1] * d[1]
            + c[2] * d[2] * d[2]
            + 2.0 * (c[3] * d[0] * d[1] + c[4] * d[0] * d[2] + c[5] * d[1] * d[2]);
        crrr += d[i] * q;
    }
    inv3 * (dot(d, e.area_normal) + trace - 3.0 * rmr * inv2
        + inv2 * (-1.5 * dot(e.w, d) + 7.5 * crrr * inv2))
}

/// The pairs (j, k) of the symmetric 3×3 storage (xx, yy, zz, xy, xz, yz).
const SYM: [(usize, usize); 6] = [(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)];

/// Index of the pair (j, k) in [`SYM`].
#[inline]
fn sym_index(j: usize, k: usize) -> usize {
    match (j.min(k), j.max(k)) {
        (0, 0) => 0,
        (1, 1) => 1,
        (2, 2) => 2,
        (0, 1) => 3,
        (0, 2) => 4,
        _ => 5,
    }
}

/// a bᵀ in the symmetric storage of [`SYM`] (callers pass a = b).
#[inline]
fn outer_sym(a: [f64; 3], b: [f64; 3]) -> [f64; 6] {
    SYM.map(|(j, k)| a[j] * b[k])
}

/// Expansion centre of a node: the area-weighted centroid, or the box centre
/// when the node has no area.
fn node_center(area: f64, weighted: [f64; 3], lo: [f64; 3], hi: [f64; 3]) -> [f64; 3] {
    if area > 0.0 {
        weighted.map(|w| w / area)
    } else {
        [0, 1, 2].map(|k| 0.5 * (lo[k] + hi[k]))
    }
}

/// Generalized winding number of `mesh` at `p` by the exact sum over every
/// triangle, Σ_f Ω_f(p) / 4π (Jacobson et al. 2013): O(faces) per point, the
/// reference that [`TriangleBvh::winding_number`] approximates far away.
pub fn winding_number_exact(mesh: &TriMesh, p: [f64; 3]) -> f64 {
    (0..mesh.face_count())
        .map(|f| triangle_solid_angle(p, mesh.face_corners(f)))
        .sum::<f64>()
        / (4.0 * PI)
}

/// Signed solid angle subtended at `p` by the triangle `t` (positive when `p`
/// sees its back, i.e. lies on the inner side of a counter-clockwise face).
///
/// Van Oosterom & Strackee (1983), "The solid angle of a plane triangle":
/// with a, b, c the corners relative to `p`,
/// tan(Ω/2) = a·(b×c) / (|a||b||c| + (a·b)|c| + (b·c)|a| + (c·a)|b|),
/// evaluated with `atan2` so Ω ∈ (−2π, 2π]. Zero for `p` on the triangle's plane.
pub fn triangle_solid_angle(p: [f64; 3], t: [[f64; 3]; 3]) -> f64 {
    let a = sub(t[0], p);
    let b = sub(t[1], p);
    let c = sub(t[2], p);
    let (la, lb, lc) = (norm(a), norm(b), norm(c));
    let num = dot(a, cross(b, c));
    let den = la * lb * lc + dot(a, b) * lc + dot(b, c) * la + dot(c, a) * lb;
    2.0 * num.atan2(den)
}

/// The point of triangle `t` closest to `p`, and its barycentric coordinates.
///
/// Ericson, *Real-Time Collision Detection* (2005) §5.1.5: classify `p`
/// against the Voronoi regions of the vertices, edges and face and project
/// accordingly. A degenerate triangle (zero area: repeated or collinear
/// corners) is treated as the union of its three edges.
pub fn closest_point_on_triangle(p: [f64; 3], t: [[f64; 3]; 3]) -> ([f64; 3], [f64; 3]) {
    if is_degenerate(&t) {
        closest_point_on_edges(p, t)
    } else {
        closest_point_on_proper_triangle(p, t)
    }
}

/// Whether `t` has (relatively) zero area: |(b − a) × (c − a)| ≤ 1e-14 times
/// its longest squared side. [`closest_point_on_triangle`] treats such a
/// triangle as its three edges.
#[inline]
fn is_degenerate(t: &[[f64; 3]; 3]) -> bool {
    let [a, b, c] = *t;
    let ab = sub(b, a);
    let ac = sub(c, a);
    let n = cross(ab, ac);
    let scale = greater(greater(dot(ab, ab), dot(ac, ac)), dot(sub(c, b), sub(c, b)));
    dot(n, n) <= (1e-14 * scale) * (1e-14 * scale)
}

/// [`closest_point_on_triangle`] for a triangle that is not degenerate
/// ([`is_degenerate`] false): Ericson's Voronoi-region classification.
#[inline]
fn closest_point_on_proper_triangle(p: [f64; 3], t: [[f64; 3]; 3]) -> ([f64; 3], [f64; 3]) {
    let [a, b, c] = t;
    let ab = sub(b, a);
    let ac = sub(c, a);
    let ap = sub(p, a);
    let d1 = dot(ab, ap);
    let d2 = dot(ac, ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return (a, [1.0, 0.0, 0.0]);
    }
    let bp = sub(p, b);
    let d3 = dot(ab, bp);
    let d4 = dot(ac, bp);
    if d3 >= 0.0 && d4 <= d3 {
        return (b, [0.0, 1.0, 0.0]);
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return (add(a, scale3(ab, v)), [1.0 - v, v, 0.0]);
    }
    let cp = sub(p, c);
    let d5 = dot(ab, cp);
    let d6 = dot(ac, cp);
    if d6 >= 0.0 && d5 <= d6 {
        return (c, [0.0, 0.0, 1.0]);
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return (add(a, scale3(ac, w)), [1.0 - w, 0.0, w]);
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return (add(b, scale3(sub(c, b), w)), [0.0, 1.0 - w, w]);
    }
    let denom = 1.0 / (va + vb + vc);
    let v = vb * denom;
    let w = vc * denom;
    let u = 1.0 - v - w;
    let q = add(a, add(scale3(ab, v), scale3(ac, w)));
    (q, [u, v, w])
}

/// Closest point on the three edges of a (degenerate) triangle.
fn closest_point_on_edges(p: [f64; 3], t: [[f64; 3]; 3]) -> ([f64; 3], [f64; 3]) {
    let mut best = (f64::INFINITY, t[0], [1.0, 0.0, 0.0]);
    for (i, j) in [(0usize, 1usize), (1, 2), (2, 0)] {
        let e = sub(t[j], t[i]);
        let len2 = dot(e, e);
        let s = if len2 > 0.0 {
            (dot(sub(p, t[i]), e) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let q = add(t[i], scale3(e, s));
        let d = sub(q, p);
        let d2 = dot(d, d);
        if d2 < best.0 {
            let mut bary = [0.0; 3];
            bary[i] = 1.0 - s;
            bary[j] += s;
            best = (d2, q, bary);
        }
    }
    (best.1, best.2)
}

/// Intersection of the ray `origin + t·dir`, `t ≥ 0`, with triangle `tri`:
/// `(t, [1−u−v, u, v])`, or `None` (parallel or missed).
///
/// Möller & Trumbore (1997): solve origin + t·dir = a + u(b−a) + v(c−a) by
/// Cramer's rule with triple products; u, v, 1−u−v are accepted down to a
/// relative −1e-12 so shared edges are not missed.
pub fn ray_triangle_intersection(
    origin: [f64; 3],
    dir: [f64; 3],
    tri: [[f64; 3]; 3],
) -> Option<(f64, [f64; 3])> {
    let e1 = sub(tri[1], tri[0]);
    let e2 = sub(tri[2], tri[0]);
    let pvec = cross(dir, e2);
    let det = dot(e1, pvec);
    if det == 0.0 || !det.is_finite() {
        return None;
    }
    let inv = 1.0 / det;
    let tvec = sub(origin, tri[0]);
    let u = dot(tvec, pvec) * inv;
    let lo = -RAY_EDGE_TOLERANCE;
    let hi = 1.0 + RAY_EDGE_TOLERANCE;
    if !(lo..=hi).contains(&u) {
        return None;
    }
    let qvec = cross(tvec, e1);
    let v = dot(dir, qvec) * inv;
    if v < lo || u + v > hi {
        return None;
    }
    let t = dot(e2, qvec) * inv;
    if !(t >= 0.0) {
        return None;
    }
    Some((t, [1.0 - u - v, u, v]))
}

/// A ray prepared for slab tests against `f64` boxes.
struct Ray {
    origin: [f64; 3],
    inv_dir: [f64; 3],
    /// Axes along which the ray does not move.
    flat: [bool; 3],
}

impl Ray {
    fn new(origin: [f64; 3], dir: [f64; 3], t_max: f64) -> Option<Ray> {
        let finite = origin.iter().chain(dir.iter()).all(|c| c.is_finite());
        if !finite || dir == [0.0; 3] || t_max.is_nan() || t_max < 0.0 {
            return None;
        }
        Some(Ray {
            origin,
            inv_dir: dir.map(|d| 1.0 / d),
            flat: dir.map(|d| d == 0.0),
        })
    }

    /// Parameter where the ray enters `node`'s box within `[0, t_max]`, or
    /// `None`. The exit parameter is widened by 1 + 2γ₃ (Pharr, Jakob &
    /// Humphreys, *PBRT* 3rd ed. §3.9.2) so rounding never loses a box the
    /// ray grazes.
    fn box_entry(&self, node: &Node, t_max: f64) -> Option<f64> {
        const GAMMA3: f64 = 3.0 * f64::EPSILON / (1.0 - 3.0 * f64::EPSILON);
        let mut t0 = 0.0f64;
        let mut t1 = t_max;
        for k in 0..3 {
            if self.flat[k] {
                if self.origin[k] < node.min[k] || self.origin[k] > node.max[k] {
                    return None;
                }
                continue;
            }
            let a = (node.min[k] - self.origin[k]) * self.inv_dir[k];
            let b = (node.max[k] - self.origin[k]) * self.inv_dir[k];
            let (near, far) = if a <= b { (a, b) } else { (b, a) };
            t0 = t0.max(near);
            t1 = t1.min(far * (1.0 + 2.0 * GAMMA3));
        }
        (t0 <= t1).then_some(t0)
    }
}

/// The smaller of `a` and `b` (either when equal), for values that are
/// never NaN: one compare-and-select (`f64::min` also orders NaN).
#[inline(always)]
fn lesser(a: f64, b: f64) -> f64 {
    if b < a { b } else { a }
}

/// The larger of `a` and `b` (either when equal), for values that are never
/// NaN: one compare-and-select.
#[inline(always)]
fn greater(a: f64, b: f64) -> f64 {
    if b > a { b } else { a }
}

#[inline]
fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
#[inline]
fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
#[inline]
fn scale3(a: [f64; 3], s: f64) -> [f64; 3] {
    [a[0] * s, a[1] * s, a[2] * s]
}
#[inline]
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
#[inline]
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
#[inline]
fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tetra() -> TriMesh {
        // Outward-oriented (counter-clockwise seen from outside).
        TriMesh::new(
            vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [0.0, 0.0, 1.0],
            ],
            vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
        )
        .unwrap()
    }

    #[test]
    fn closed_cycle_counts_each_edge_both_ways() {
        let t = tetra().triangles().to_vec();
        assert!(is_closed_cycle(4, &t));
        // One face flipped: three edges run the same way twice.
        let mut flipped = t.clone();
        flipped[3] = [1, 3, 2];
        assert!(!is_closed_cycle(4, &flipped));
        // Two copies of the surface, and a face beside its reverse.
        let twice: Vec<[u32; 3]> = t.iter().chain(&t).copied().collect();
        assert!(is_closed_cycle(4, &twice));
        assert!(is_closed_cycle(3, &[[0, 1, 2], [0, 2, 1]]));
        // The same edge balanced at one vertex pair but not at another
        // (the scratch counts must not leak between vertices).
        assert!(!is_closed_cycle(4, &[[0, 1, 2], [0, 2, 1], [0, 1, 3]]));
        // Sides from a vertex to itself are ignored; an empty list is not
        // a surface.
        let mut with_sliver = t.clone();
        with_sliver.push([2, 2, 2]);
        assert!(is_closed_cycle(4, &with_sliver));
        assert!(!is_closed_cycle(4, &[]));
    }

    #[test]
    fn morton_codes_interleave_cells_and_clamp() {
        // Bit i of the cell on axis k lands at bit 3i + k.
        assert_eq!(spread_bits(0b1011), 0b001_000_001_001);
        assert_eq!(spread_bits(MORTON_CELLS as u64), 0x1249_2492_4924_9249);
        let o = [0.0; 3];
        assert_eq!(morton_code([1.0, 0.0, 0.0], o, 1.0), 0b001);
        assert_eq!(morton_code([0.0, 1.0, 0.0], o, 1.0), 0b010);
        assert_eq!(morton_code([0.0, 0.0, 1.0], o, 1.0), 0b100);
        assert_eq!(morton_code([3.0, 2.0, 1.0], o, 1.0), 0b11101);
        // Below the grid, NaN and above it clamp.
        assert_eq!(morton_code([-5.0, f64::NAN, 0.0], o, 1.0), 0);
        assert_eq!(morton_code([1e30, 1e30, 1e30], o, 1.0), u64::MAX >> 1);
    }

    #[test]
    fn morton_split_cuts_at_the_highest_differing_bit() {
        // Runs of equal codes: halved into full leaves, the left part larger.
        for n in 5..=600 {
            let left = morton_split(&vec![7u64; n]);
            assert!(left > 0 && left < n, "{n}");
            assert_eq!(left % MAX_LEAF_TRIANGLES as usize, 0, "{n}");
            assert!(left >= n - left, "{n}");
        }
        assert_eq!(morton_split(&[3u64; 256]), 128);
        assert_eq!(morton_split(&[3u64; 5]), 4);
        // Highest differing bit 0b1000: the first code with it set.
        assert_eq!(
            morton_split(&[0b0001, 0b0011, 0b0111, 0b1000, 0b1001, 0b1111]),
            3
        );
        // Shared high bits are ignored.
        assert_eq!(
            morton_split(&[0b1_0000, 0b1_0001, 0b1_0010, 0b1_0011, 0b1_0011]),
            2
        );
        assert_eq!(morton_split(&[0, 0, 0, 0, u64::MAX >> 1]), 4);
    }

    /// A bumpy UV sphere with a collapsed pole fan (degenerate triangles)
    /// and duplicated faces (exact ties).
    fn bumpy_sphere(nu: usize, nv: usize) -> TriMesh {
        let mut pos = Vec::new();
        for j in 0..=nv {
            let th = PI * j as f64 / nv as f64;
            for i in 0..nu {
                let ph = 2.0 * PI * i as f64 / nu as f64;
                let r = 1.0 + 0.1 * (3.0 * ph).sin() * (2.0 * th).cos();
                pos.push([
                    r * th.sin() * ph.cos(),
                    r * th.sin() * ph.sin(),
                    r * th.cos(),
                ]);
            }
        }
        let id = |i: usize, j: usize| (j * nu + i % nu) as u32;
        let mut tris = Vec::new();
        for j in 0..nv {
            for i in 0..nu {
                tris.push([id(i, j), id(i, j + 1), id(i + 1, j + 1)]);
                tris.push([id(i, j), id(i + 1, j + 1), id(i + 1, j)]);
            }
        }
        let dup: Vec<[u32; 3]> = tris.iter().step_by(7).copied().collect();
        tris.extend(dup);
        TriMesh::new(pos, tris).unwrap()
    }

    #[test]
    fn avx512_and_portable_closest_points_agree_to_the_bit() {
        let m = bumpy_sphere(48, 24);
        let bvh = TriangleBvh::new(&m).unwrap();
        let mut seed = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut points: Vec<[f64; 3]> = (0..4000)
            .map(|_| [0, 1, 2].map(|_| 3.0 * next() - 1.5))
            .collect();
        points.extend(m.positions().iter().copied());
        if let Some(path) = cagecap_testkit::dataset_frame("crane", 0) {
            let crane = crate::io::read_mesh(path).unwrap();
            let cb = TriangleBvh::new(&crane).unwrap();
            for f in (0..crane.face_count()).step_by(3) {
                let [a, b, c] = crane.face_corners(f);
                let s = (f % 5) as f64 * 0.01 - 0.02;
                let q = [0, 1, 2].map(|k| (a[k] + b[k] + c[k]) / 3.0 + s);
                assert_eq!(cb.closest_with(q, false), cb.closest_with(q, true), "{q:?}");
            }
        }
        for p in points {
            let fast = bvh.closest_with(p, false);
            let portable = bvh.closest_with(p, true);
            assert_eq!(fast, portable, "{p:?}");
            let (d2, face, _, _) = fast.unwrap();
            let mut brute = (f64::INFINITY, u32::MAX);
            for f in 0..m.face_count() {
                let (q, _) = closest_point_on_triangle(p, m.face_corners(f));
                let e = sub(q, p);
                if dot(e, e) < brute.0 {
                    brute = (dot(e, e), f as u32);
                }
            }
            assert_eq!((d2.to_bits(), face), (brute.0.to_bits(), brute.1), "{p:?}");
        }
    }

    #[test]
    fn empty_mesh_is_an_error() {
        let m = TriMesh::new(vec![[0.0; 3]], vec![]).unwrap();
        let e = TriangleBvh::new(&m).unwrap_err();
        assert!(e.to_string().contains("no faces"), "{e}");
    }

    #[test]
    fn tetra_inside_outside_and_sign() {
        let m = tetra();
        let bvh = TriangleBvh::new(&m).unwrap();
        let w = bvh.winding_number([0.1, 0.1, 0.1]);
        assert!((w - 1.0).abs() < 1e-12, "{w}");
        let w = bvh.winding_number([2.0, 2.0, 2.0]);
        assert!(w.abs() < 1e-3, "{w}");
        assert!(winding_number_exact(&m, [2.0, 2.0, 2.0]).abs() < 1e-12);
        assert!(bvh.contains([0.2, 0.2, 0.2]));
        assert!(!bvh.contains([-0.1, 0.2, 0.2]));
        assert!(!bvh.contains([f64::NAN, 0.0, 0.0]));
        assert!(bvh.winding_number([f64::INFINITY, 0.0, 0.0]).is_nan());
    }

    #[test]
    fn closest_point_regions() {
        let t = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        let (q, b) = closest_point_on_triangle([0.25, 0.25, 3.0], t);
        assert_eq!(q, [0.25, 0.25, 0.0]);
        assert!((b[0] - 0.5).abs() < 1e-15 && (b[1] - 0.25).abs() < 1e-15);
        assert_eq!(closest_point_on_triangle([-1.0, -1.0, 0.0], t).0, [0.0; 3]);
        assert_eq!(
            closest_point_on_triangle([2.0, 2.0, 0.0], t).0,
            [0.5, 0.5, 0.0]
        );
        // Degenerate (collinear) triangle: closest point on its segments.
        let d = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]];
        let (q, b) = closest_point_on_triangle([1.5, 1.0, 0.0], d);
        assert_eq!(q, [1.5, 0.0, 0.0]);
        let back = [0, 1, 2].map(|k| b[0] * d[0][k] + b[1] * d[1][k] + b[2] * d[2][k]);
        assert_eq!(back, q);
        let (q, _) = closest_point_on_triangle([0.0, 5.0, 0.0], [[1.0; 3]; 3]);
        assert_eq!(q, [1.0; 3]);
    }

    #[test]
    fn crossing_through_a_vertex_is_ambiguous_and_falls_back() {
        // A tetrahedron whose apex is not a corner of its box, so a ray
        // through the apex meets the box.
        let m = TriMesh::new(
            vec![
                [0.0, 0.0, 0.0],
                [2.0, 0.0, 0.0],
                [0.0, 2.0, 0.0],
                [0.5, 0.5, 2.0],
            ],
            tetra().triangles().to_vec(),
        )
        .unwrap();
        let bvh = TriangleBvh::new(&m).unwrap();
        assert!(bvh.closed);
        // An inside point whose ray along a tried direction runs exactly
        // through the apex: ambiguous, so another direction decides.
        let d = bvh.ray_directions([1.5, 0.5, 1.9])[0];
        let p = [0, 1, 2].map(|k| m.positions()[3][k] - d[k]);
        assert_eq!(bvh.signed_crossings(p, d), None);
        assert!((winding_number_exact(&m, p) - 1.0).abs() < 1e-9);
        assert!(bvh.contains(p));
        // Inside: +1 crossing; outside through the middle of two faces: 0.
        assert_eq!(
            bvh.signed_crossings([0.1, 0.2, 0.3], [1.0, 0.01, 0.02]),
            Some(2)
        );
        assert_eq!(
            bvh.signed_crossings([-1.0, 0.2, 0.3], [1.0, 0.01, 0.02]),
            Some(0)
        );
        // An open mesh is not a closed cycle.
        let open = TriMesh::new(m.positions().to_vec(), m.triangles()[1..].to_vec()).unwrap();
        assert!(!is_closed_cycle(4, open.triangles()));
        assert!(!TriangleBvh::new(&open).unwrap().closed);
    }

    #[test]
    fn ray_through_shared_edge_hits() {
        let m = tetra();
        let bvh = TriangleBvh::new(&m).unwrap();
        // Through the edge (1,0,0)-(0,1,0) of faces 0 and 3, from outside.
        let hit = bvh
            .ray_cast([0.5, 0.5, -1.0], [0.0, 0.0, 1.0], f64::INFINITY)
            .expect("edge ray must hit");
        assert!((hit.t - 1.0).abs() < 1e-12);
        assert!(
            bvh.ray_cast([0.5, 0.5, -1.0], [0.0, 0.0, 1.0], 0.5)
                .is_none()
        );
        assert!(bvh.ray_cast([0.0; 3], [0.0; 3], 1.0).is_none());
        let all = bvh.ray_cast_all([0.2, 0.2, -1.0], [0.0, 0.0, 1.0], f64::INFINITY);
        assert_eq!(all.len(), 2);
        assert!(all[0].t < all[1].t);
        assert_eq!(all[0].face, 0);
        assert_eq!(all[1].face, 3);
    }
}
