//! [`Cage`]: a validated closed, 2-manifold, outward-oriented triangle mesh,
//! and the checks around it (enclosure by generalized winding numbers,
//! self-intersections).
//!
//! Every coordinate function of this crate takes a `&Cage`, so the checks run
//! once, when a user's mesh becomes a cage ([`Cage::new`]). A consistently
//! inward cage is repaired by flipping every face (reported in
//! [`CageReport::flipped`]); holes, non-manifold edges or vertices,
//! inconsistent orientation, degenerate faces and unused vertices are errors
//! that name the offending element.

use crate::{Error, Result};
use cagecap_geom::TriMesh;
use glam::DVec3;
use rayon::prelude::*;
use std::collections::HashMap;

#[inline]
pub(crate) fn v3(p: [f64; 3]) -> DVec3 {
    DVec3::from_array(p)
}

/// A closed, 2-manifold, consistently outward-oriented triangle mesh whose
/// faces all have positive area: the control structure of cage-based
/// deformation (Savoye 2014, §2.2).
#[derive(Debug, Clone, PartialEq)]
pub struct Cage {
    mesh: TriMesh,
}

/// What [`Cage::new`] found and repaired.
#[derive(Debug, Clone, PartialEq)]
pub struct CageReport {
    /// Number of cage vertices.
    pub vertices: usize,
    /// Number of cage faces.
    pub faces: usize,
    /// Number of connected components (shells).
    pub components: usize,
    /// True when the faces were consistently inward and have been flipped.
    pub flipped: bool,
    /// Enclosed volume after repair (positive).
    pub volume: f64,
}

impl Cage {
    /// Validates `mesh` as a cage: every edge shared by exactly two faces in
    /// opposite directions (closed, edge-manifold, consistently oriented),
    /// every vertex's faces forming a single fan (vertex-manifold), every face
    /// of positive area and every vertex used. Shells whose signed volume is
    /// negative (consistently inward) are flipped and that is reported.
    pub fn new(mesh: TriMesh) -> Result<(Cage, CageReport)> {
        let (mesh, report) = validate(mesh)?;
        Ok((Cage { mesh }, report))
    }

    /// The cage as a mesh.
    pub fn mesh(&self) -> &TriMesh {
        &self.mesh
    }

    /// Cage vertex positions.
    pub fn positions(&self) -> &[[f64; 3]] {
        self.mesh.positions()
    }

    /// Cage triangles, counter-clockwise seen from outside.
    pub fn triangles(&self) -> &[[u32; 3]] {
        self.mesh.triangles()
    }

    /// Number of cage vertices.
    pub fn vertex_count(&self) -> usize {
        self.mesh.vertex_count()
    }

    /// Number of cage faces.
    pub fn face_count(&self) -> usize {
        self.mesh.face_count()
    }

    /// Consumes the cage, returning its mesh.
    pub fn into_mesh(self) -> TriMesh {
        self.mesh
    }

    /// A cage with the same connectivity at new positions (a deformed cage).
    /// The result is not re-validated: a deformed cage may self-intersect,
    /// which is allowed for forward deformation.
    pub fn with_positions(&self, positions: &[[f64; 3]]) -> Result<Cage> {
        let mut mesh = self.mesh.clone();
        mesh.set_positions(positions.to_vec())?;
        Ok(Cage { mesh })
    }
}

fn validate(mesh: TriMesh) -> Result<(TriMesh, CageReport)> {
    let n = mesh.vertex_count();
    let tris = mesh.triangles();
    if tris.len() < 4 {
        return Err(Error::InvalidCage(format!(
            "{} faces; a closed cage needs at least 4",
            tris.len()
        )));
    }
    let pos = mesh.positions();
    let diag = cagecap_geom::geometry::bounding_box_diagonal(pos);
    for (f, t) in tris.iter().enumerate() {
        if t[0] == t[1] || t[1] == t[2] || t[0] == t[2] {
            return Err(Error::InvalidCage(format!(
                "face {f} repeats a vertex {t:?} (degenerate face)"
            )));
        }
        let [a, b, c] = mesh.face_corners(f).map(v3);
        let area2 = (b - a).cross(c - a).length();
        if area2 <= 1e-14 * diag * diag {
            return Err(Error::InvalidCage(format!(
                "face {f} {t:?} has zero area (degenerate face); remove or fix it"
            )));
        }
    }
    // Directed edge -> face; each undirected edge must appear once per direction.
    let mut directed: HashMap<(u32, u32), usize> = HashMap::with_capacity(tris.len() * 3);
    for (f, t) in tris.iter().enumerate() {
        for k in 0..3 {
            let e = (t[k], t[(k + 1) % 3]);
            if let Some(g) = directed.insert(e, f) {
                return Err(Error::InvalidCage(format!(
                    "edge ({}, {}) is used in the same direction by faces {g} and {f}: \
                     the cage is non-manifold or inconsistently oriented",
                    e.0, e.1
                )));
            }
        }
    }
    for (&(a, b), &f) in &directed {
        if !directed.contains_key(&(b, a)) {
            // Distinguish a hole from an orientation flip.
            return Err(Error::InvalidCage(format!(
                "edge ({a}, {b}) of face {f} has no opposite half-edge: the cage has a hole \
                 or an inconsistently oriented neighbour (close it or fix the orientation)"
            )));
        }
    }
    // Every vertex used, and its faces form one fan (vertex-manifold).
    let mut faces_of: Vec<Vec<usize>> = vec![Vec::new(); n];
    for (f, t) in tris.iter().enumerate() {
        for &v in t {
            faces_of[v as usize].push(f);
        }
    }
    for (v, fs) in faces_of.iter().enumerate() {
        if fs.is_empty() {
            return Err(Error::InvalidCage(format!(
                "vertex {v} is used by no face; remove it"
            )));
        }
        // Walk the fan around v: from face f, the edge (v, next) leads to the
        // face holding (next, v) as a directed edge.
        let start = fs[0];
        let mut f = start;
        let mut steps = 0;
        loop {
            let t = tris[f];
            let k = t.iter().position(|&x| x as usize == v).unwrap();
            let prev = t[(k + 2) % 3];
            // Face across edge (prev, v) holds directed edge (v, prev).
            f = directed[&(v as u32, prev)];
            steps += 1;
            if f == start || steps > fs.len() {
                break;
            }
        }
        if steps != fs.len() {
            return Err(Error::InvalidCage(format!(
                "vertex {v} joins {} faces that form more than one fan (non-manifold vertex)",
                fs.len()
            )));
        }
    }
    // Components and per-shell orientation.
    let mut comp = vec![usize::MAX; tris.len()];
    let mut ncomp = 0;
    for s in 0..tris.len() {
        if comp[s] != usize::MAX {
            continue;
        }
        let mut stack = vec![s];
        comp[s] = ncomp;
        while let Some(f) = stack.pop() {
            let t = tris[f];
            for k in 0..3 {
                let g = directed[&(t[(k + 1) % 3], t[k])];
                if comp[g] == usize::MAX {
                    comp[g] = ncomp;
                    stack.push(g);
                }
            }
        }
        ncomp += 1;
    }
    let mut vol = vec![0.0; ncomp];
    for (f, &c) in comp.iter().enumerate() {
        let [a, b, cc] = mesh.face_corners(f).map(v3);
        vol[c] += a.dot(b.cross(cc)) / 6.0;
    }
    let flip: Vec<bool> = vol.iter().map(|&v| v < 0.0).collect();
    let flipped = flip.iter().any(|&b| b);
    let (positions, mut triangles) = mesh.into_parts();
    if flipped {
        for (f, t) in triangles.iter_mut().enumerate() {
            if flip[comp[f]] {
                t.swap(1, 2);
            }
        }
    }
    let volume: f64 = vol.iter().map(|v| v.abs()).sum();
    if volume <= 1e-12 * diag * diag * diag {
        return Err(Error::InvalidCage("the cage encloses no volume".into()));
    }
    let mesh = TriMesh::new(positions, triangles)?;
    let report = CageReport {
        vertices: n,
        faces: mesh.face_count(),
        components: ncomp,
        flipped,
        volume,
    };
    Ok((mesh, report))
}

/// Generalized winding number of a closed triangle mesh at `q` (Jacobson,
/// Kavan, Sorkine-Hornung 2013): `w(q) = Σ_f Ω_f(q) / 4π`, with the solid
/// angle of each triangle by Van Oosterom & Strackee (1983),
/// `tan(Ω/2) = a·(b×c) / (|a||b||c| + (a·b)|c| + (b·c)|a| + (c·a)|b|)`,
/// `a, b, c` the corners relative to `q`. Brute force over the faces: exact
/// and fast for cage-sized meshes. 1 inside an outward cage, 0 outside.
pub fn winding_number(positions: &[[f64; 3]], triangles: &[[u32; 3]], q: [f64; 3]) -> f64 {
    let q = v3(q);
    let mut sum = 0.0;
    for t in triangles {
        let a = v3(positions[t[0] as usize]) - q;
        let b = v3(positions[t[1] as usize]) - q;
        let c = v3(positions[t[2] as usize]) - q;
        let (la, lb, lc) = (a.length(), b.length(), c.length());
        let num = a.dot(b.cross(c));
        let den = la * lb * lc + a.dot(b) * lc + b.dot(c) * la + c.dot(a) * lb;
        sum += 2.0 * num.atan2(den);
    }
    sum / (4.0 * std::f64::consts::PI)
}

/// Which `points` lie outside the cage, with their generalized winding
/// number (≤ 0.5 is outside); rayon-parallel, deterministic.
#[derive(Debug, Clone, PartialEq)]
pub struct EnclosureReport {
    /// Indices of the points outside (ascending).
    pub outside: Vec<usize>,
    /// Number of points tested.
    pub total: usize,
    /// Smallest unsigned distance of an inside point to the cage surface
    /// (the margin), `0` when some point is outside or on the surface.
    pub min_margin: f64,
}

impl EnclosureReport {
    /// Fraction of the points outside.
    pub fn outside_fraction(&self) -> f64 {
        self.outside.len() as f64 / self.total.max(1) as f64
    }
    /// True when every point is strictly inside.
    pub fn encloses_all(&self) -> bool {
        self.outside.is_empty()
    }
}

/// Tests every point against the cage: generalized winding number for
/// inside/outside and the point-to-triangle distance for the margin.
pub fn enclosure(cage: &Cage, points: &[[f64; 3]]) -> EnclosureReport {
    let pos = cage.positions();
    let tris = cage.triangles();
    let per: Vec<(bool, f64)> = points
        .par_iter()
        .map(|&p| {
            let inside = winding_number(pos, tris, p) > 0.5;
            let d = distance_to_mesh(pos, tris, p);
            (inside, d)
        })
        .collect();
    let outside: Vec<usize> = per
        .iter()
        .enumerate()
        .filter(|(_, (inside, _))| !inside)
        .map(|(i, _)| i)
        .collect();
    let min_margin = if outside.is_empty() {
        per.iter().map(|p| p.1).fold(f64::INFINITY, f64::min)
    } else {
        0.0
    };
    EnclosureReport {
        outside,
        total: points.len(),
        min_margin: if min_margin.is_finite() {
            min_margin
        } else {
            0.0
        },
    }
}

/// Fails with [`Error::NotEnclosed`] unless every point is inside the cage.
pub fn require_enclosure(cage: &Cage, points: &[[f64; 3]]) -> Result<()> {
    let pos = cage.positions();
    let tris = cage.triangles();
    let outside: Vec<usize> = points
        .par_iter()
        .enumerate()
        .filter(|(_, p)| winding_number(pos, tris, **p) <= 0.5)
        .map(|(i, _)| i)
        .collect();
    if outside.is_empty() {
        Ok(())
    } else {
        Err(Error::NotEnclosed {
            outside,
            total: points.len(),
        })
    }
}

/// Closest point on triangle `abc` to `p` (Ericson, *Real-Time Collision
/// Detection*, §5.1.5) and its barycentric coordinates.
pub(crate) fn closest_point_triangle(p: DVec3, a: DVec3, b: DVec3, c: DVec3) -> (DVec3, [f64; 3]) {
    let ab = b - a;
    let ac = c - a;
    let ap = p - a;
    let d1 = ab.dot(ap);
    let d2 = ac.dot(ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return (a, [1.0, 0.0, 0.0]);
    }
    let bp = p - b;
    let d3 = ab.dot(bp);
    let d4 = ac.dot(bp);
    if d3 >= 0.0 && d4 <= d3 {
        return (b, [0.0, 1.0, 0.0]);
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return (a + ab * v, [1.0 - v, v, 0.0]);
    }
    let cp = p - c;
    let d5 = ab.dot(cp);
    let d6 = ac.dot(cp);
    if d6 >= 0.0 && d5 <= d6 {
        return (c, [0.0, 0.0, 1.0]);
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return (a + ac * w, [1.0 - w, 0.0, w]);
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return (b + (c - b) * w, [0.0, 1.0 - w, w]);
    }
    let denom = 1.0 / (va + vb + vc);
    let v = vb * denom;
    let w = vc * denom;
    (a + ab * v + ac * w, [1.0 - v - w, v, w])
}

/// Unsigned distance from `p` to a triangle mesh (brute force over faces).
pub fn distance_to_mesh(positions: &[[f64; 3]], triangles: &[[u32; 3]], p: [f64; 3]) -> f64 {
    let q = v3(p);
    let mut best = f64::INFINITY;
    for t in triangles {
        let (c, _) = closest_point_triangle(
            q,
            v3(positions[t[0] as usize]),
            v3(positions[t[1] as usize]),
            v3(positions[t[2] as usize]),
        );
        best = best.min((c - q).length_squared());
    }
    best.sqrt()
}

/// Pairs of faces of a triangle mesh that intersect other than along the
/// edge or vertex they share (edge–triangle crossing tests, Möller &
/// Trumbore 1997, for disjoint faces; for faces sharing one vertex, none when
/// the plane of either clears the other, else the edges away from it are
/// tested against the other face). O(F²) with a bounding-box reject: meant
/// for cages.
pub fn self_intersections(positions: &[[f64; 3]], triangles: &[[u32; 3]]) -> Vec<(usize, usize)> {
    let nf = triangles.len();
    let boxes: Vec<(DVec3, DVec3)> = triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| v3(positions[i as usize]));
            (a.min(b).min(c), a.max(b).max(c))
        })
        .collect();
    let diag = cagecap_geom::geometry::bounding_box_diagonal(positions);
    let eps = 1e-12 * diag;
    let mut pairs: Vec<(usize, usize)> = (0..nf)
        .into_par_iter()
        .flat_map_iter(|i| {
            let boxes = &boxes;
            (i + 1..nf).filter_map(move |j| {
                let (lo1, hi1) = boxes[i];
                let (lo2, hi2) = boxes[j];
                if lo1.cmpgt(hi2 + eps).any() || lo2.cmpgt(hi1 + eps).any() {
                    return None;
                }
                let ti = triangles[i];
                let tj = triangles[j];
                let a = ti.map(|k| v3(positions[k as usize]));
                let b = tj.map(|k| v3(positions[k as usize]));
                faces_intersect(ti, a, tj, b).then_some((i, j))
            })
        })
        .collect();
    pairs.sort_unstable();
    pairs
}

/// Whether faces `ti` (corners `a`) and `tj` (corners `b`) of one mesh
/// intersect other than along the vertices or edge they share.
pub(crate) fn faces_intersect(ti: [u32; 3], a: [DVec3; 3], tj: [u32; 3], b: [DVec3; 3]) -> bool {
    // Shared corners, counted branch-free (this runs for every candidate
    // face pair of the autocage's collapses): bit `3k + l` set when corner
    // `k` of `ti` is corner `l` of `tj`.
    let mut bits = 0u32;
    for k in 0..3 {
        for l in 0..3 {
            bits |= ((ti[k] == tj[l]) as u32) << (3 * k + l);
        }
    }
    // (Zero and one set bit without a population count: the build targets
    // baseline x86-64, where `count_ones` is a software loop.)
    let shared = if bits == 0 {
        0
    } else if bits & (bits - 1) == 0 {
        1
    } else {
        bits.count_ones()
    };
    match shared {
        0 => triangles_intersect(a, b),
        1 => {
            let at = bits.trailing_zeros() as usize;
            let (ka, kb) = (at / 3, at % 3);
            // Either plane clearing the other face leaves the shared corner
            // as the only common point.
            if plane_clears(&b, &a, ka) || plane_clears(&a, &b, kb) {
                return false;
            }
            let first = ti[ka];
            shared_vertex_intersect(ti, a, b, first) || shared_vertex_intersect(tj, b, a, first)
        }
        2 => shared_edge_fold(ti, a, tj, b),
        _ => true, // duplicated face
    }
}

/// Whether the plane of triangle `p` clears triangle `q`, which shares its
/// corner `shared` with `p`: the two other corners of `q` lie on one side of it,
/// farther than `1e-5·ℓ²·max(ℓ, r)` in `n·(x − p₀)` (`n` the unnormalized
/// normal, `ℓ` the longest edge of `p`, `r` the farthest corner of `q` from
/// `p₀`).
///
/// For two faces sharing one corner, the plane of `p` clearing `q` means
/// that `q` meets that plane only in the shared corner, so the faces meet
/// only there: [`faces_intersect`] answers "no" at once, without the edge
/// crossing tests of either face. (Until session 7 a clearing plane skipped
/// only the tests of `q`'s edges against `p`; the other direction's
/// Möller–Trumbore tests then reported a few false crossings for edges
/// nearly parallel to the other face: crane 141 on the old 96-node grid had
/// 99 collapses rejected for intersections, 82 with the early answer.)
fn plane_clears(p: &[DVec3; 3], q: &[DVec3; 3], shared: usize) -> bool {
    let e0 = p[1] - p[0];
    let e1 = p[2] - p[0];
    let n = e0.cross(e1);
    let l2 = e0
        .length_squared()
        .max(e1.length_squared())
        .max((p[2] - p[1]).length_squared());
    // The shared corner is a corner of `p`: within `ℓ` of `p₀`.
    let r1 = q[(shared + 1) % 3] - p[0];
    let r2 = q[(shared + 2) % 3] - p[0];
    let reach2 = l2.max(r1.length_squared()).max(r2.length_squared());
    let eps = 1e-5 * l2 * reach2.sqrt();
    let (d1, d2) = (n.dot(r1), n.dot(r2));
    d1.min(d2) > eps || d1.max(d2) < -eps
}

/// Segment `p q` against triangle `t` (Möller–Trumbore); returns the segment
/// parameter of a proper crossing.
fn segment_triangle(p: DVec3, q: DVec3, t: [DVec3; 3]) -> Option<f64> {
    let d = q - p;
    let e1 = t[1] - t[0];
    let e2 = t[2] - t[0];
    let h = d.cross(e2);
    let det = e1.dot(h);
    let scale = e1.length() * e2.length() * d.length();
    if det.abs() <= 1e-12 * scale {
        return None;
    }
    let inv = 1.0 / det;
    let s = p - t[0];
    let u = s.dot(h) * inv;
    if !(0.0..=1.0).contains(&u) {
        return None;
    }
    let qv = s.cross(e1);
    let v = d.dot(qv) * inv;
    if v < 0.0 || u + v > 1.0 {
        return None;
    }
    let tt = e2.dot(qv) * inv;
    (0.0..=1.0).contains(&tt).then_some(tt)
}

fn triangles_intersect(a: [DVec3; 3], b: [DVec3; 3]) -> bool {
    for k in 0..3 {
        if segment_triangle(a[k], a[(k + 1) % 3], b).is_some()
            || segment_triangle(b[k], b[(k + 1) % 3], a).is_some()
        {
            return true;
        }
    }
    false
}

fn shared_vertex_intersect(ti: [u32; 3], a: [DVec3; 3], b: [DVec3; 3], s: u32) -> bool {
    let k = ti.iter().position(|&v| v == s).unwrap();
    let o1 = a[(k + 1) % 3];
    let o2 = a[(k + 2) % 3];
    // The edge opposite the shared vertex must not cross the other face.
    if segment_triangle(o1, o2, b).is_some() {
        return true;
    }
    // Edges from the shared vertex may touch the other face only there.
    for o in [o1, o2] {
        if let Some(t) = segment_triangle(a[k], o, b) {
            if t > 1e-9 {
                return true;
            }
        }
    }
    false
}

/// Two faces sharing an edge intersect only if folded onto each other: the
/// opposite vertex of one lies in the other's plane on the same side of the
/// shared edge.
fn shared_edge_fold(ti: [u32; 3], a: [DVec3; 3], tj: [u32; 3], b: [DVec3; 3]) -> bool {
    let oi = (0..3).find(|&k| !tj.contains(&ti[k])).unwrap();
    let oj = (0..3).find(|&k| !ti.contains(&tj[k])).unwrap();
    let na = (a[1] - a[0]).cross(a[2] - a[0]);
    let nb = (b[1] - b[0]).cross(b[2] - b[0]);
    let la = na.length();
    let lb = nb.length();
    if la == 0.0 || lb == 0.0 {
        return true;
    }
    // cos of the angle between normals near -1 means the faces fold back.
    na.dot(nb) / (la * lb) < -1.0 + 1e-10 && {
        let e0 = a[(oi + 1) % 3];
        let e1 = a[(oi + 2) % 3];
        let axis = (e1 - e0).normalize();
        let side = |p: DVec3| {
            let r = p - e0;
            r - axis * r.dot(axis)
        };
        side(a[oi]).dot(side(b[oj])) > 0.0
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// An axis-aligned box cage `[lo, hi]` with 8 vertices and 12 outward faces.
    pub fn box_cage(lo: [f64; 3], hi: [f64; 3]) -> TriMesh {
        let mut p = Vec::new();
        for k in 0..8 {
            p.push([
                if k & 1 == 0 { lo[0] } else { hi[0] },
                if k & 2 == 0 { lo[1] } else { hi[1] },
                if k & 4 == 0 { lo[2] } else { hi[2] },
            ]);
        }
        let f = vec![
            [0, 2, 1],
            [1, 2, 3],
            [4, 5, 6],
            [5, 7, 6],
            [0, 1, 4],
            [1, 5, 4],
            [2, 6, 3],
            [3, 6, 7],
            [0, 4, 2],
            [2, 4, 6],
            [1, 3, 5],
            [3, 7, 5],
        ];
        TriMesh::new(p, f).unwrap()
    }

    #[test]
    fn box_is_valid_and_outward() {
        let (cage, rep) = Cage::new(box_cage([0.0; 3], [1.0, 2.0, 3.0])).unwrap();
        assert!(!rep.flipped);
        assert!((rep.volume - 6.0).abs() < 1e-12);
        assert_eq!(rep.components, 1);
        assert!(
            (winding_number(cage.positions(), cage.triangles(), [0.5, 1.0, 1.0]) - 1.0).abs()
                < 1e-12
        );
        assert!(winding_number(cage.positions(), cage.triangles(), [1.5, 1.0, 1.0]).abs() < 1e-12);
        assert!(self_intersections(cage.positions(), cage.triangles()).is_empty());
    }

    #[test]
    fn inward_cage_is_flipped() {
        let m = box_cage([0.0; 3], [1.0; 3]);
        let (p, mut f) = m.into_parts();
        for t in &mut f {
            t.swap(0, 1);
        }
        let (cage, rep) = Cage::new(TriMesh::new(p, f).unwrap()).unwrap();
        assert!(rep.flipped);
        assert!(cagecap_geom::geometry::signed_volume(cage.mesh()) > 0.0);
    }

    #[test]
    fn bad_cages_are_errors() {
        let (p, f) = box_cage([0.0; 3], [1.0; 3]).into_parts();
        // Hole.
        let e = Cage::new(TriMesh::new(p.clone(), f[1..].to_vec()).unwrap()).unwrap_err();
        assert!(e.to_string().contains("hole"), "{e}");
        // One inward face.
        let mut g = f.clone();
        g[3].swap(0, 1);
        let e = Cage::new(TriMesh::new(p.clone(), g).unwrap()).unwrap_err();
        assert!(e.to_string().contains("orient"), "{e}");
        // Degenerate face.
        let mut g = f.clone();
        g.push([0, 0, 1]);
        let e = Cage::new(TriMesh::new(p.clone(), g).unwrap()).unwrap_err();
        assert!(e.to_string().contains("degenerate"), "{e}");
        // Non-manifold edge: two boxes sharing an edge's two faces' worth.
        let mut q = p.clone();
        q.extend(p.iter().map(|x| [x[0] + 1.0, x[1] + 1.0, x[2]]));
        let mut g = f.clone();
        g.extend(f.iter().map(|t| t.map(|i| i + 8)));
        // Glue: vertex 3 (1,1,0) & 7 (1,1,1) of box A equal vertex 8 & 12 of box B.
        for t in g.iter_mut() {
            for i in t.iter_mut() {
                if *i == 8 {
                    *i = 3;
                } else if *i == 12 {
                    *i = 7;
                }
            }
        }
        let e = Cage::new(TriMesh::new(q, g).unwrap()).unwrap_err();
        assert!(
            e.to_string().contains("non-manifold") || e.to_string().contains("no face"),
            "{e}"
        );
        // Unused vertex.
        let mut q = p.clone();
        q.push([5.0; 3]);
        let e = Cage::new(TriMesh::new(q, f.clone()).unwrap()).unwrap_err();
        assert!(e.to_string().contains("no face"), "{e}");
    }

    #[test]
    fn enclosure_report_names_outside_points() {
        let (cage, _) = Cage::new(box_cage([0.0; 3], [1.0; 3])).unwrap();
        let pts = [
            [0.5, 0.5, 0.5],
            [1.5, 0.5, 0.5],
            [0.1, 0.5, 0.5],
            [0.5, -0.2, 0.5],
        ];
        let r = enclosure(&cage, &pts);
        assert_eq!(r.outside, vec![1, 3]);
        assert!(!r.encloses_all());
        let r = enclosure(&cage, &pts[..1]);
        assert!((r.min_margin - 0.5).abs() < 1e-12);
        let e = require_enclosure(&cage, &pts).unwrap_err();
        assert!(e.to_string().contains("2 of 4"), "{e}");
    }

    /// The plane short cut for faces sharing a corner: on random pairs, many
    /// of them nearly coplanar (normal offsets down to 1e-12 of the edge
    /// length) and with the shared corner at every position of either
    /// triangle, whenever the plane of one face clears the other, (a) the
    /// other face's free corners really lie strictly on one side of it
    /// (signed distances from the shared corner along the unit normal, so
    /// the faces meet only there), and (b) the crossing tests of the other
    /// face's edges against it find nothing; `faces_intersect` answers "no"
    /// then and the crossing tests otherwise.
    #[test]
    fn corner_plane_short_cut_agrees_with_crossing_tests() {
        let mut rng = cagecap_testkit::Lcg::new(0x9e37_79b9_7f4a_7c15);
        let mut rnd = || rng.unit() * 2.0 - 1.0;
        // Whether the free corners of `q` (shared corner `s`) lie strictly
        // on one side of the plane of `p`.
        let one_side = |p: &[DVec3; 3], q: &[DVec3; 3], s: DVec3| {
            let n = (p[1] - p[0]).cross(p[2] - p[0]).normalize();
            let d: Vec<f64> = q
                .iter()
                .filter(|&&x| x != s)
                .map(|&x| n.dot(x - s))
                .collect();
            d.len() == 2 && d[0] * d[1] > 0.0
        };
        let (mut cleared, mut crossing) = (0, 0);
        for case in 0..200_000 {
            let s = DVec3::new(rnd(), rnd(), rnd());
            let e1 = DVec3::new(rnd(), rnd(), rnd());
            let e2 = DVec3::new(rnd(), rnd(), rnd());
            let n = e1.cross(e2).normalize_or_zero();
            let tilt = 10f64.powi(-((case % 13) as i32));
            let mut f = [DVec3::ZERO; 2];
            for x in &mut f {
                *x = e1 * rnd() + e2 * rnd() + n * (tilt * rnd());
            }
            let a = [s, s + e1, s + e2];
            let b = [s, s + f[0], s + f[1]];
            let (ra, rb) = (case % 3, (case / 3) % 3);
            let rot = |t: [DVec3; 3], r: usize| [t[r], t[(r + 1) % 3], t[(r + 2) % 3]];
            let roti = |t: [u32; 3], r: usize| [t[r], t[(r + 1) % 3], t[(r + 2) % 3]];
            let (a, ti) = (rot(a, ra), roti([0, 1, 2], ra));
            let (b, tj) = (rot(b, rb), roti([0, 3, 4], rb));
            let crosses =
                shared_vertex_intersect(ti, a, b, 0) || shared_vertex_intersect(tj, b, a, 0);
            crossing += crosses as usize;
            let clear_b = plane_clears(&b, &a, (3 - ra) % 3);
            if clear_b {
                cleared += 1;
                assert!(one_side(&b, &a, s), "case {case}: {a:?} {b:?}");
                assert!(
                    !shared_vertex_intersect(ti, a, b, 0),
                    "case {case}: {a:?} {b:?}"
                );
            }
            let clear_a = plane_clears(&a, &b, (3 - rb) % 3);
            if clear_a {
                cleared += 1;
                assert!(one_side(&a, &b, s), "case {case}: {a:?} {b:?}");
                assert!(
                    !shared_vertex_intersect(tj, b, a, 0),
                    "case {case}: {a:?} {b:?}"
                );
            }
            assert_eq!(
                faces_intersect(ti, a, tj, b),
                crosses && !(clear_a || clear_b),
                "case {case}"
            );
        }
        assert!(
            cleared > 20_000 && crossing > 20_000,
            "{cleared} {crossing}"
        );
    }

    #[test]
    fn detects_self_intersection() {
        let (p, mut f) = box_cage([0.0; 3], [1.0; 3]).into_parts();
        let mut q = p.clone();
        q.extend(p.iter().map(|x| [x[0] + 0.5, x[1] + 0.5, x[2] + 0.5]));
        f.extend(f.clone().iter().map(|t| t.map(|i| i + 8)));
        let pairs = self_intersections(&q, &f);
        assert!(!pairs.is_empty());
    }
}
