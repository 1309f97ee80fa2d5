//! Automatic cages: a coarse, closed, outward, 2-manifold and
//! self-intersection-free triangle cage that strictly encloses a template
//! and follows its shape (Savoye 2014 names the lack of one as the method's
//! main limitation, §2.2.5, §3.5, §4.5).
//!
//! Pipeline ([`automatic_cage`]):
//! 1. **Voxelize** the template on a grid of cubic cells: nodes within a cell
//!    of a triangle (or of a vertex, for point sets) form a shell; a flood
//!    fill from the border through the rest finds the outside, and
//!    everything else is solid (this closes small holes of open meshes).
//! 2. **Offset**: the unsigned distance to the template surface, exact near
//!    it and propagated by a two-pass vector distance transform (Danielsson
//!    1980) elsewhere, `0` inside the solid. Its level set at `δ`, extracted
//!    by watertight marching tetrahedra ([`cagecap_geom::isosurface`]), is a
//!    closed, outward 2-manifold at distance about `δ` from the template.
//!    Grid values are first kept 0.02 cell off `δ` (each on its own side),
//!    so that no node sits on the level and gathers a cluster of
//!    near-coincident surface vertices.
//! 3. **Simplify** by quadric-error edge collapses (Garland & Heckbert 1997)
//!    down to the requested vertex count, accepting a collapse only when it
//!    keeps the mesh a manifold (link condition), flips no face, creates no
//!    sliver, creates no self-intersection (tested against nearby faces
//!    through a uniform grid) and keeps every template vertex inside with the
//!    margin: no template vertex lies in the volume swept by the collapse
//!    (the generalized winding number of old ring minus new ring is 0 there,
//!    Jacobson et al. 2013) and none is closer than the margin to a new face.
//!    The checks are local: template vertices come from a uniform grid built
//!    once, only those in the cone tetrahedra (new position, old face) that
//!    bound the swept volume get solid angles, and faces come from a grid
//!    over the current cage whose stale entries are versioned out.
//!    Because every accepted step keeps these invariants, the result keeps
//!    them too; the final cage is re-checked from scratch.
//! 4. **Relax**: two sweeps of tangential smoothing of the cage vertices
//!    (each move kept only under the same constraints) even out its
//!    triangles. The cage is not pulled back towards the template
//!    afterwards: an inward shrink under the margin made it tighter (horse
//!    1.09×, crane 1.58× the mesh volume at offset 0.015) but fitted the
//!    animations worse. Fixed-MVC conversion E_RMS with every vertex
//!    constrained at N = 141, mean over offsets 0.011, 0.013, …, 0.019·diag
//!    (value at 0.015): shrink, no relaxation (session 3) horse-gallop 7.11
//!    (6.70), crane 9.32 (7.44); no shrink, relaxed horse 6.35 (6.32),
//!    crane 8.88 (6.61), lower at 9 of the 10 offsets.
//! 5. If the target count cannot be reached under the constraints (too
//!    tight an offset for so few vertices), the offset grows by 1.5× and the
//!    pipeline restarts, up to four times.
//!
//! Deterministic: the parallel steps compute per-node values, and the
//! collapse order is a total order (cost, then vertex indices).

use crate::cage::{Cage, closest_point_triangle, self_intersections, v3};
use crate::{Error, Result};
use cagecap_geom::TriMesh;
use cagecap_geom::isosurface::{ScalarGrid, extract_isosurface};
use glam::DVec3;
use rayon::prelude::*;
use std::cmp::Ordering;
use std::collections::BinaryHeap;

/// Parameters of [`automatic_cage`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AutocageOptions {
    /// Target number of cage vertices (about 30 to 400).
    pub vertices: usize,
    /// Offset of the initial surface from the template, as a fraction of the
    /// template's bounding-box diagonal; `None` picks
    /// `min(0.015·141/N, 0.03·(141/N)^0.35)` clamped to `[0.012, 0.06]`
    /// (N = `vertices`).
    pub offset: Option<f64>,
    /// Smallest allowed template-vertex-to-cage distance, as a fraction of
    /// the offset.
    pub margin: f64,
    /// Grid nodes along the template's longest axis; `None` picks
    /// `round(2.2/offset)` clamped to `[40, 64]` (offset relative, as above:
    /// 64 at N = 141, 47 at N = 40).
    pub resolution: Option<usize>,
}

impl AutocageOptions {
    /// Defaults for a cage of about `vertices` vertices.
    pub fn new(vertices: usize) -> Self {
        AutocageOptions {
            vertices,
            offset: None,
            margin: 0.12,
            resolution: None,
        }
    }
}

/// What [`automatic_cage`] produced, with the quality numbers of the issue.
#[derive(Debug, Clone, PartialEq)]
pub struct AutocageReport {
    /// Cage vertices.
    pub vertices: usize,
    /// Cage faces.
    pub faces: usize,
    /// Every template vertex strictly inside (winding number > ½).
    pub encloses_all: bool,
    /// Smallest template-vertex-to-cage distance.
    pub min_margin: f64,
    /// Intersecting face pairs of the cage (0 for a valid cage).
    pub self_intersections: usize,
    /// Cage volume over the template's volume (the template's signed volume
    /// when it is closed, else the voxel solid's volume).
    pub volume_ratio: f64,
    /// Mean distance from the cage vertices to the template surface.
    pub mean_distance: f64,
    /// The offset finally used, absolute.
    pub offset: f64,
    /// Template bounding-box diagonal, the scale of the distances.
    pub diagonal: f64,
}

/// Builds a cage of about `options.vertices` vertices around `template`
/// (see the module docs for the pipeline and its guarantees). Fails when the
/// template is empty or when no offset up to 1.5⁴× the first one allows the
/// target count under the constraints.
pub fn automatic_cage(
    template: &TriMesh,
    options: &AutocageOptions,
) -> Result<(Cage, AutocageReport)> {
    let n_target = options.vertices;
    if !(8..=100_000).contains(&n_target) {
        return Err(Error::Invalid(format!(
            "autocage: {n_target} vertices requested; ask for 8 or more (about 30–400 is typical)"
        )));
    }
    if template.vertex_count() < 4 {
        return Err(Error::Invalid(
            "autocage: the template has fewer than 4 vertices".into(),
        ));
    }
    if !(options.margin > 0.0 && options.margin < 1.0) {
        return Err(Error::Invalid("autocage: margin must be in (0, 1)".into()));
    }
    let diag = cagecap_geom::geometry::bounding_box_diagonal(template.positions());
    if diag <= 0.0 {
        return Err(Error::Invalid(
            "autocage: the template has no extent".into(),
        ));
    }
    // Fewer vertices need more room to cut corners. At N = 141 an offset of
    // 0.015·diag (was 0.03) keeps gaps wider than 0.03·diag open (the offset
    // surface merges parts closer than twice the offset): fixed-MVC
    // conversion E_RMS with every vertex constrained fell from 11.0 to 7.8
    // on crane and from 7.8 to 7.0 on horse-gallop; offsets 0.011–0.02 all
    // measured better than 0.03 on both, though the error is not monotone
    // in the offset. Below N ≈ 49 the old offset 0.03·(141/N)^0.35 stays
    // (at N = 40 smaller offsets measured worse: 0.028 fell back to 1.5×
    // after a failed attempt and gave 17.2 on horse-gallop instead of 14.3).
    let rel = options.offset.unwrap_or_else(|| {
        let n = 141.0 / n_target as f64;
        (0.015 * n).min(0.03 * n.powf(0.35)).clamp(0.012, 0.06)
    });
    let mut delta = rel * diag;
    let mut last_err = String::new();
    // Grid: about 2.2 nodes per offset along the longest axis, at most 64
    // (was 96 until session 7). At N = 141 the 96-node grid's isosurface had
    // 38 k vertices on crane, the 64-node one 17 k: half the collapses, for
    // a fit as good (placed E_RMS at 100/5/1 % constraints, together with
    // the 0.02-cell level gap and the corner-plane answer: crane 141
    // 4.92/5.15/9.09 -> 4.20/4.44/8.28, horse-gallop 141 4.40/5.36/11.24 ->
    // 4.32/5.10/11.87, horse-gallop 40 on its unchanged 47-node grid
    // 11.54/13.19/17.80 -> 11.70/13.15/16.78). The level gap is touchy:
    // 0.05 cell gave horse-gallop 141 4.47/5.31/10.98 but top-4
    // sparsification +75.5 % (over the issue's +72 %), 0.1 cell gave crane
    // 141 6.40 at 100 %; 0.02 keeps top-4 at +70.9 %.
    for _attempt in 0..5 {
        let res = options
            .resolution
            .unwrap_or_else(|| ((2.2 / rel).round() as usize).clamp(40, 64));
        match attempt(template, n_target, delta, options.margin, res, diag) {
            Ok(r) => return Ok(r),
            Err(e) => last_err = e,
        }
        delta *= 1.5;
    }
    Err(Error::Invalid(format!(
        "autocage: could not build a valid {n_target}-vertex cage ({last_err}); \
         ask for more vertices or a larger offset"
    )))
}

fn attempt(
    template: &TriMesh,
    n_target: usize,
    delta: f64,
    margin_frac: f64,
    res: usize,
    diag: f64,
) -> std::result::Result<(Cage, AutocageReport), String> {
    let pts: Vec<DVec3> = template.positions().iter().map(|&p| v3(p)).collect();
    let (lo, hi) = cagecap_geom::geometry::bounding_box(template.positions());
    let (lo, hi) = (v3(lo), v3(hi));
    let ext = hi - lo;
    let h = ext.max_element() / (res as f64 - 1.0);
    let pad = (delta / h).ceil() as usize + 3;
    let origin = lo - DVec3::splat(pad as f64 * h);
    let dims = [0, 1, 2].map(|a| (ext[a] / h).ceil() as usize + 1 + 2 * pad);
    let (mut field, solid_volume) = offset_field(template, &pts, origin, h, dims);
    keep_level_off_nodes(&mut field, delta, LEVEL_GAP * h);
    let grid = ScalarGrid {
        origin: origin.to_array(),
        spacing: h,
        dims,
        values: field,
    };
    let iso = extract_isosurface(&grid, delta).map_err(|e| e.to_string())?;
    if iso.face_count() == 0 {
        return Err("empty offset surface".into());
    }
    let margin = margin_frac * delta;
    let mut s = Simplifier::new(&iso, &pts, margin, h);
    s.run(n_target);
    // Even out the cage's triangles (see `relax`).
    s.relax(2);
    let rejected = s.rejected;
    let mesh = s.into_mesh().map_err(|e| e.to_string())?;
    let nv = mesh.vertex_count();
    if (nv as f64) > 1.15 * n_target as f64 {
        return Err(format!(
            "stopped at {nv} vertices (rejected collapses: {} flip, {} sliver, {} link, {} fold, {} enclosure, {} intersection)",
            rejected[0], rejected[1], rejected[2], rejected[3], rejected[4], rejected[5]
        ));
    }
    let (cage, _) = Cage::new(mesh).map_err(|e| e.to_string())?;
    let inter = self_intersections(cage.positions(), cage.triangles()).len();
    let (outside, min_margin) = final_enclosure(&cage, template.positions());
    if inter > 0 || outside > 0 {
        return Err(format!(
            "final check: {inter} self-intersections, {outside} vertices outside"
        ));
    }
    let tvol = if is_closed(template) {
        cagecap_geom::geometry::signed_volume(template).abs()
    } else {
        solid_volume
    };
    let cvol = cagecap_geom::geometry::signed_volume(cage.mesh());
    // Through a BVH of the template (141 brute-force queries over 20 000
    // faces cost as much as the final enclosure check).
    let distances: Vec<f64> = match cagecap_geom::bvh::TriangleBvh::new(template) {
        Ok(bvh) => bvh
            .closest_points(cage.positions())
            .iter()
            .map(|c| c.map_or(f64::INFINITY, |c| c.distance))
            .collect(),
        Err(_) => cage
            .positions()
            .iter()
            .map(|&p| crate::cage::distance_to_mesh(template.positions(), template.triangles(), p))
            .collect(),
    };
    let mean_distance = distances.iter().sum::<f64>() / cage.vertex_count() as f64;
    let report = AutocageReport {
        vertices: cage.vertex_count(),
        faces: cage.face_count(),
        encloses_all: true,
        min_margin,
        self_intersections: inter,
        volume_ratio: if tvol > 0.0 {
            cvol / tvol
        } else {
            f64::INFINITY
        },
        mean_distance,
        offset: delta,
        diagonal: diag,
    };
    Ok((cage, report))
}

/// The final, from-scratch enclosure check: how many `points` are not
/// strictly inside the cage, and the smallest point-to-cage distance (the
/// margin). Through a BVH of the cage ([`cagecap_geom::bvh::TriangleBvh`]):
/// the cage is closed, so `contains` is the exact winding number (a signed
/// ray-crossing count, Jacobson et al. 2013's `w ≥ ½` for points off the
/// surface) and a point at a positive distance has an integer winding
/// number, so `contains` and distance > 0 is `w > ½`. The same inside and
/// outside answers as [`crate::cage::enclosure`]'s brute-force solid-angle
/// sums and distances over every face, at a small part of their cost (crane
/// 141: 10 002 points × 278 faces took 1.04 G instructions there, 18 % of
/// the whole pipeline; the margin agrees to rounding).
fn final_enclosure(cage: &Cage, points: &[[f64; 3]]) -> (usize, f64) {
    let Ok(bvh) = cagecap_geom::bvh::TriangleBvh::new(cage.mesh()) else {
        let enc = crate::cage::enclosure(cage, points);
        return (enc.outside.len(), enc.min_margin);
    };
    let inside = bvh.contains_many(points);
    let closest = bvh.closest_points(points);
    let mut outside = 0;
    let mut margin = f64::INFINITY;
    for (&inside, c) in inside.iter().zip(&closest) {
        let d = c.map_or(0.0, |c| c.distance);
        if !inside || d <= 0.0 {
            outside += 1;
        }
        margin = margin.min(d);
    }
    (outside, if outside == 0 { margin } else { 0.0 })
}

/// Smallest gap, in cells, between a grid value and the extracted level
/// (see [`keep_level_off_nodes`]).
const LEVEL_GAP: f64 = 0.02;

/// Moves every grid value closer than `gap` to `level` out to `level ± gap`,
/// on its own side. Marching tetrahedra put a vertex on each node-to-node
/// edge that changes sign at `t = (level − f_a)/(f_b − f_a)`; a node valued
/// at or within rounding of the level puts the vertices of all its (up to
/// 14) edges at the node itself, a cluster of near-coincident vertices whose
/// tiny faces the simplifier's sliver rule can never collapse (crane's
/// 141-vertex cage kept a 0.014° face from three vertices within 5 µm).
/// After the move every crossing lies at least `gap·ℓ/|f_b − f_a| ≥ gap`
/// from both nodes of its edge (ℓ the edge length; the offset field is a
/// distance, 1-Lipschitz). No node changes side, so the surface keeps its
/// connectivity, and its vertices move by less than about `gap`.
fn keep_level_off_nodes(values: &mut [f64], level: f64, gap: f64) {
    for v in values.iter_mut() {
        if *v >= level && *v < level + gap {
            *v = level + gap;
        } else if *v < level && *v > level - gap {
            *v = level - gap;
        }
    }
}

fn is_closed(m: &TriMesh) -> bool {
    if m.face_count() == 0 {
        return false;
    }
    let mut e: Vec<(u32, u32)> = Vec::with_capacity(m.face_count() * 3);
    for t in m.triangles() {
        for k in 0..3 {
            e.push((t[k], t[(k + 1) % 3]));
        }
    }
    e.sort_unstable();
    e.iter().all(|&(a, b)| e.binary_search(&(b, a)).is_ok())
}

/// The offset field: unsigned distance to the template surface outside the
/// voxel solid, 0 inside it. Returns the values and the solid's volume.
fn offset_field(
    template: &TriMesh,
    pts: &[DVec3],
    origin: DVec3,
    h: f64,
    dims: [usize; 3],
) -> (Vec<f64>, f64) {
    let [nx, ny, nz] = dims;
    let idx = |i: usize, j: usize, k: usize| i + nx * (j + ny * k);
    let total = nx * ny * nz;
    // Nearest surface point of nodes near the surface (exact), per node.
    let mut near = vec![DVec3::splat(f64::NAN); total];
    let mut dist = vec![f64::INFINITY; total];
    let reach = 1.5 * h;
    let node_range = |lo: f64, hi: f64, o: f64, n: usize| -> (usize, usize) {
        let a = ((lo - o) / h).floor().max(0.0) as usize;
        let b = (((hi - o) / h).ceil() as usize).min(n - 1);
        (a, b)
    };
    // Each seed (a template triangle, or a vertex of a point set) updates
    // the nodes within `reach` of its box. The node planes k are filled in
    // parallel, each from the seeds that reach it in seed order, so every
    // node sees the same candidates in the same order as a serial sweep
    // (the strict `<` keeps the first of equal distances): the same bits on
    // any number of threads.
    let nseeds = if template.face_count() == 0 {
        pts.len()
    } else {
        template.face_count()
    };
    let seed_box = |s: usize| -> (DVec3, DVec3) {
        if template.face_count() == 0 {
            (pts[s], pts[s])
        } else {
            let [a, b, c] = template.triangles()[s].map(|i| pts[i as usize]);
            (a.min(b).min(c), a.max(b).max(c))
        }
    };
    let ranges: Vec<[(usize, usize); 3]> = (0..nseeds)
        .into_par_iter()
        .map(|s| {
            let (blo, bhi) = seed_box(s);
            [
                node_range(blo.x - reach, bhi.x + reach, origin.x, nx),
                node_range(blo.y - reach, bhi.y + reach, origin.y, ny),
                node_range(blo.z - reach, bhi.z + reach, origin.z, nz),
            ]
        })
        .collect();
    // Seeds of each plane, in seed order (CSR).
    let mut plane_start = vec![0usize; nz + 1];
    for r in &ranges {
        for k in r[2].0..=r[2].1 {
            plane_start[k + 1] += 1;
        }
    }
    for k in 0..nz {
        plane_start[k + 1] += plane_start[k];
    }
    let mut fill = plane_start.clone();
    let mut plane_seeds = vec![0u32; plane_start[nz]];
    for (s, r) in ranges.iter().enumerate() {
        for k in r[2].0..=r[2].1 {
            plane_seeds[fill[k]] = s as u32;
            fill[k] += 1;
        }
    }
    let plane = nx * ny;
    dist.par_chunks_mut(plane)
        .zip(near.par_chunks_mut(plane))
        .enumerate()
        .for_each(|(k, (dist, near))| {
            for &s in &plane_seeds[plane_start[k]..plane_start[k + 1]] {
                let s = s as usize;
                let [(i0, i1), (j0, j1), _] = ranges[s];
                let tri = (template.face_count() > 0)
                    .then(|| template.triangles()[s].map(|i| pts[i as usize]));
                for j in j0..=j1 {
                    for i in i0..=i1 {
                        let x = origin + DVec3::new(i as f64, j as f64, k as f64) * h;
                        let c = match tri {
                            Some([a, b, c]) => closest_point_triangle(x, a, b, c).0,
                            None => pts[s],
                        };
                        let d = (c - x).length();
                        let id = i + nx * j;
                        if d < dist[id] {
                            dist[id] = d;
                            near[id] = c;
                        }
                    }
                }
            }
        });
    // Shell: nodes within a cell of the surface. Flood the outside from the
    // border through non-shell nodes (6-connected).
    let shell: Vec<bool> = dist.iter().map(|&d| d <= 0.9 * h).collect();
    let mut outside = vec![false; total];
    let mut stack = Vec::new();
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                if i == 0 || j == 0 || k == 0 || i == nx - 1 || j == ny - 1 || k == nz - 1 {
                    let id = idx(i, j, k);
                    if !shell[id] && !outside[id] {
                        outside[id] = true;
                        stack.push((i, j, k));
                    }
                }
            }
        }
    }
    while let Some((i, j, k)) = stack.pop() {
        let mut visit = |i: usize, j: usize, k: usize| {
            let id = idx(i, j, k);
            if !shell[id] && !outside[id] {
                outside[id] = true;
                stack.push((i, j, k));
            }
        };
        if i > 0 {
            visit(i - 1, j, k);
        }
        if i + 1 < nx {
            visit(i + 1, j, k);
        }
        if j > 0 {
            visit(i, j - 1, k);
        }
        if j + 1 < ny {
            visit(i, j + 1, k);
        }
        if k > 0 {
            visit(i, j, k - 1);
        }
        if k + 1 < nz {
            visit(i, j, k + 1);
        }
    }
    // Two-pass vector distance transform of the nearest surface points
    // (26-neighbourhood, forward then backward raster order).
    for pass in 0..2 {
        let order: Box<dyn Iterator<Item = usize>> = if pass == 0 {
            Box::new(0..total)
        } else {
            Box::new((0..total).rev())
        };
        for id in order {
            let i = id % nx;
            let j = (id / nx) % ny;
            let k = id / (nx * ny);
            let x = origin + DVec3::new(i as f64, j as f64, k as f64) * h;
            let mut best = dist[id];
            let mut bp = near[id];
            for dk in -1i64..=1 {
                for dj in -1i64..=1 {
                    for di in -1i64..=1 {
                        let (ii, jj, kk) = (i as i64 + di, j as i64 + dj, k as i64 + dk);
                        if ii < 0
                            || jj < 0
                            || kk < 0
                            || ii >= nx as i64
                            || jj >= ny as i64
                            || kk >= nz as i64
                        {
                            continue;
                        }
                        let nid = idx(ii as usize, jj as usize, kk as usize);
                        if nid == id || !dist[nid].is_finite() {
                            continue;
                        }
                        let c = near[nid];
                        let d = (c - x).length();
                        if d < best {
                            best = d;
                            bp = c;
                        }
                    }
                }
            }
            dist[id] = best;
            near[id] = bp;
        }
    }
    let mut solid = 0usize;
    let values: Vec<f64> = (0..total)
        .map(|id| {
            if outside[id] {
                dist[id]
            } else {
                solid += 1;
                0.0
            }
        })
        .collect();
    (values, solid as f64 * h * h * h)
}

/// Symmetric 4×4 plane quadric `Σ (n·x + d)²` stored as its upper triangle.
#[derive(Clone, Copy, Default)]
struct Quadric([f64; 10]);

impl Quadric {
    fn plane(n: DVec3, d: f64, w: f64) -> Self {
        let (a, b, c) = (n.x, n.y, n.z);
        Quadric([
            a * a * w,
            a * b * w,
            a * c * w,
            a * d * w,
            b * b * w,
            b * c * w,
            b * d * w,
            c * c * w,
            c * d * w,
            d * d * w,
        ])
    }
    fn add(&self, o: &Quadric) -> Quadric {
        let mut r = [0.0; 10];
        for (k, v) in r.iter_mut().enumerate() {
            *v = self.0[k] + o.0[k];
        }
        Quadric(r)
    }
    fn eval(&self, p: DVec3) -> f64 {
        let q = &self.0;
        let (x, y, z) = (p.x, p.y, p.z);
        q[0] * x * x
            + 2.0 * q[1] * x * y
            + 2.0 * q[2] * x * z
            + 2.0 * q[3] * x
            + q[4] * y * y
            + 2.0 * q[5] * y * z
            + 2.0 * q[6] * y
            + q[7] * z * z
            + 2.0 * q[8] * z
            + q[9]
    }
    /// Minimizer when well conditioned.
    fn optimum(&self) -> Option<DVec3> {
        let q = &self.0;
        let m = glam::DMat3::from_cols(
            DVec3::new(q[0], q[1], q[2]),
            DVec3::new(q[1], q[4], q[5]),
            DVec3::new(q[2], q[5], q[7]),
        );
        let det = m.determinant();
        let tr = q[0] + q[4] + q[7];
        if det.abs() <= 1e-9 * tr * tr * tr || tr <= 0.0 {
            return None;
        }
        Some(m.inverse() * -DVec3::new(q[3], q[6], q[8]))
    }
}

/// The best placement of one edge collapse and its quadric cost.
struct Candidate {
    cost: f64,
    u: u32,
    v: u32,
    stamp: (u32, u32),
    pos: DVec3,
}

/// A queued collapse: 24 bytes instead of the whole [`Candidate`] (the heap
/// sees hundreds of thousands of pushes and pops); the placement is
/// recomputed when a still-valid entry is popped, which gives the same
/// position since neither endpoint changed (their stamps match).
#[derive(PartialEq, Eq)]
struct Queued {
    /// Bits of the non-negative cost (ordered like the costs).
    key: u64,
    u: u32,
    v: u32,
    stamp: (u32, u32),
}

impl Queued {
    fn of(c: &Candidate) -> Self {
        Queued {
            key: c.cost.to_bits(),
            u: c.u,
            v: c.v,
            stamp: c.stamp,
        }
    }
}

impl PartialOrd for Queued {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Queued {
    fn cmp(&self, o: &Self) -> Ordering {
        // Min-heap on cost, ties by vertex indices (a total order).
        o.key
            .cmp(&self.key)
            .then(o.u.cmp(&self.u))
            .then(o.v.cmp(&self.v))
            .then(o.stamp.cmp(&self.stamp))
    }
}

/// Uniform grid over a fixed box, each cell listing `(item, version)`
/// entries. Re-inserting or removing an item bumps its version, which makes
/// its older entries stale: queries skip them, and the cells are compacted
/// when stale entries outnumber live ones 2 to 1, so a query costs about the
/// live items of the cells it covers. Queries report each live item once, in
/// cell order (deterministic).
struct Buckets {
    origin: DVec3,
    cell: f64,
    dims: [usize; 3],
    cells: Vec<Vec<(u32, u32)>>,
    /// Current version of each item; `u32::MAX` when removed.
    version: Vec<u32>,
    /// Cells each item's live entries occupy.
    span: Vec<u32>,
    /// Query number that last reported each item (deduplication).
    mark: Vec<u32>,
    query_no: u32,
    entries: usize,
    live: usize,
}

impl Buckets {
    fn new(lo: DVec3, hi: DVec3, cell: f64, items: usize) -> Self {
        let dims = [0, 1, 2].map(|a| (((hi[a] - lo[a]) / cell).ceil() as usize).clamp(1, 64));
        let cell = (0..3)
            .map(|a| (hi[a] - lo[a]) / dims[a] as f64)
            .fold(0.0, f64::max)
            .max(1e-300);
        Buckets {
            origin: lo,
            cell,
            dims,
            cells: vec![Vec::new(); dims[0] * dims[1] * dims[2]],
            version: vec![u32::MAX; items],
            span: vec![0; items],
            mark: vec![0; items],
            query_no: 0,
            entries: 0,
            live: 0,
        }
    }
    fn range(&self, lo: DVec3, hi: DVec3) -> [(usize, usize); 3] {
        [0, 1, 2].map(|a| {
            let f = |x: f64| {
                (((x - self.origin[a]) / self.cell).floor().max(0.0) as usize).min(self.dims[a] - 1)
            };
            (f(lo[a]), f(hi[a]))
        })
    }
    /// Removes item `id` (its entries become stale).
    fn remove(&mut self, id: u32) {
        let i = id as usize;
        if self.version[i] != u32::MAX {
            self.version[i] = u32::MAX;
            self.live -= self.span[i] as usize;
            self.span[i] = 0;
        }
    }
    /// Inserts item `id` with bounding box `lo..hi`, replacing any earlier
    /// insertion of it.
    fn insert(&mut self, id: u32, lo: DVec3, hi: DVec3) {
        let i = id as usize;
        let ver = if self.version[i] == u32::MAX {
            0
        } else {
            self.live -= self.span[i] as usize;
            self.version[i].wrapping_add(1) % u32::MAX
        };
        self.version[i] = ver;
        let r = self.range(lo, hi);
        let mut n = 0u32;
        for k in r[2].0..=r[2].1 {
            for j in r[1].0..=r[1].1 {
                for x in r[0].0..=r[0].1 {
                    let c = x + self.dims[0] * (j + self.dims[1] * k);
                    self.cells[c].push((id, ver));
                    n += 1;
                }
            }
        }
        self.span[i] = n;
        self.live += n as usize;
        self.entries += n as usize;
        if self.entries > 3 * self.live + 1024 {
            let version = &self.version;
            for c in &mut self.cells {
                c.retain(|&(id, v)| version[id as usize] == v);
            }
            self.entries = self.live;
        }
    }
    /// The live items whose cells meet the box `lo..hi`, each once.
    fn query(&mut self, lo: DVec3, hi: DVec3, out: &mut Vec<u32>) {
        out.clear();
        self.query_no = self.query_no.wrapping_add(1);
        if self.query_no == 0 {
            self.mark.iter_mut().for_each(|m| *m = 0);
            self.query_no = 1;
        }
        let q = self.query_no;
        let r = self.range(lo, hi);
        for k in r[2].0..=r[2].1 {
            for j in r[1].0..=r[1].1 {
                for i in r[0].0..=r[0].1 {
                    for &(id, v) in &self.cells[i + self.dims[0] * (j + self.dims[1] * k)] {
                        let m = &mut self.mark[id as usize];
                        if self.version[id as usize] == v && *m != q {
                            *m = q;
                            out.push(id);
                        }
                    }
                }
            }
        }
    }
}

/// Per-call buffers of [`Simplifier::ring_ok`]: the new and old ring's
/// triangles, the cone tetrahedra's boxes, the new faces' boxes grown by
/// the margin and tight.
#[derive(Default)]
struct RingScratch {
    new_tris: Vec<[DVec3; 3]>,
    old_tris: Vec<[DVec3; 3]>,
    tets: Vec<(DVec3, DVec3)>,
    new_boxes: Vec<(DVec3, DVec3)>,
    tri_boxes: Vec<(DVec3, DVec3)>,
}

/// Quadric edge-collapse simplification under the enclosure constraints.
struct Simplifier<'a> {
    pos: Vec<DVec3>,
    faces: Vec<[u32; 3]>,
    face_alive: Vec<bool>,
    vert_faces: Vec<Vec<u32>>,
    vert_alive: Vec<bool>,
    stamp: Vec<u32>,
    quadric: Vec<Quadric>,
    alive_vertices: usize,
    points: &'a [DVec3],
    point_buckets: Buckets,
    face_buckets: Buckets,
    margin: f64,
    scratch: Vec<u32>,
    /// Buffers of [`Simplifier::ring_ok`], kept between calls.
    ring: RingScratch,
    /// Rejected collapses by reason: flip, sliver, link, fold, enclosure,
    /// intersection.
    rejected: [usize; 6],
}

impl<'a> Simplifier<'a> {
    fn new(mesh: &TriMesh, points: &'a [DVec3], margin: f64, h: f64) -> Self {
        let pos: Vec<DVec3> = mesh.positions().iter().map(|&p| v3(p)).collect();
        let faces = mesh.triangles().to_vec();
        let nv = pos.len();
        let mut vert_faces = vec![Vec::new(); nv];
        for (f, t) in faces.iter().enumerate() {
            for &v in t {
                vert_faces[v as usize].push(f as u32);
            }
        }
        let mut quadric = vec![Quadric::default(); nv];
        for t in &faces {
            let [a, b, c] = t.map(|i| pos[i as usize]);
            let n = (b - a).cross(c - a);
            let area = 0.5 * n.length();
            if area <= 0.0 {
                continue;
            }
            let n = n.normalize();
            let q = Quadric::plane(n, -n.dot(a), area);
            for &v in t {
                quadric[v as usize] = quadric[v as usize].add(&q);
            }
        }
        let (mut lo, mut hi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
        for &p in pos.iter().chain(points) {
            lo = lo.min(p);
            hi = hi.max(p);
        }
        let mut point_buckets = Buckets::new(lo, hi, 2.0 * h, points.len());
        for (i, &p) in points.iter().enumerate() {
            point_buckets.insert(i as u32, p, p);
        }
        let mut face_buckets = Buckets::new(lo, hi, 2.0 * h, faces.len());
        for (f, t) in faces.iter().enumerate() {
            let [a, b, c] = t.map(|i| pos[i as usize]);
            face_buckets.insert(f as u32, a.min(b).min(c), a.max(b).max(c));
        }
        Simplifier {
            alive_vertices: nv,
            face_alive: vec![true; faces.len()],
            vert_alive: vec![true; nv],
            stamp: vec![0; nv],
            pos,
            faces,
            vert_faces,
            quadric,
            points,
            point_buckets,
            face_buckets,
            margin,
            scratch: Vec::new(),
            ring: RingScratch::default(),
            rejected: [0; 6],
        }
    }

    fn neighbors(&self, v: u32) -> Vec<u32> {
        let mut n: Vec<u32> = self.vert_faces[v as usize]
            .iter()
            .flat_map(|&f| self.faces[f as usize])
            .filter(|&x| x != v)
            .collect();
        n.sort_unstable();
        n.dedup();
        n
    }

    fn candidate(&self, u: u32, v: u32) -> Candidate {
        let (a, b) = if u < v { (u, v) } else { (v, u) };
        let q = self.quadric[a as usize].add(&self.quadric[b as usize]);
        let (pa, pb) = (self.pos[a as usize], self.pos[b as usize]);
        let mid = 0.5 * (pa + pb);
        let mut best = (q.eval(mid), mid);
        for p in [pa, pb] {
            let c = q.eval(p);
            if c < best.0 {
                best = (c, p);
            }
        }
        if let Some(p) = q.optimum() {
            // Keep the optimum near the edge: a far-away optimum of a flat
            // region is numerically meaningless.
            let len = (pb - pa).length();
            if (p - mid).length() <= 2.0 * len {
                let c = q.eval(p);
                if c <= best.0 {
                    best = (c, p);
                }
            }
        }
        Candidate {
            cost: best.0.max(0.0),
            u: a,
            v: b,
            stamp: (self.stamp[a as usize], self.stamp[b as usize]),
            pos: best.1,
        }
    }

    fn run(&mut self, target: usize) {
        // Passes over all edges; rejected edges get another chance in the
        // next pass, when their surroundings may have changed.
        for _pass in 0..6 {
            let mut heap = BinaryHeap::new();
            for (f, t) in self.faces.iter().enumerate() {
                if !self.face_alive[f] {
                    continue;
                }
                for k in 0..3 {
                    let (a, b) = (t[k], t[(k + 1) % 3]);
                    if a < b {
                        heap.push(Queued::of(&self.candidate(a, b)));
                    }
                }
            }
            let mut done = 0usize;
            let valid = |s: &Self, q: &Queued| {
                s.vert_alive[q.u as usize]
                    && s.vert_alive[q.v as usize]
                    && q.stamp == (s.stamp[q.u as usize], s.stamp[q.v as usize])
            };
            while self.alive_vertices > target {
                // At most one entry per edge is valid and the mesh has about
                // 3 edges per vertex: when stale entries (of collapsed or
                // re-stamped neighbourhoods) dominate the heap, drop them at
                // once instead of popping them one by one (most pops were
                // stale: 530 000 of 590 000 on crane). The valid entries keep
                // their order, so the collapses are the same.
                if heap.len() > 3 * self.alive_vertices + 4096 {
                    heap.retain(|q| valid(self, q));
                }
                let Some(q) = heap.pop() else { break };
                let (u, v) = (q.u, q.v);
                if !valid(self, &q) {
                    continue;
                }
                let c = self.candidate(u, v);
                let (pu, pv) = (self.pos[u as usize], self.pos[v as usize]);
                let placements = [c.pos, 0.5 * (pu + pv), pu, pv];
                if self.try_collapse(u, v, &placements) {
                    done += 1;
                    for w in self.neighbors(u) {
                        heap.push(Queued::of(&self.candidate(u, w)));
                    }
                }
            }
            if self.alive_vertices <= target || done == 0 {
                break;
            }
        }
    }

    fn face_normal(&self, t: [u32; 3], moved: Option<(u32, DVec3)>) -> DVec3 {
        let p = |i: u32| match moved {
            Some((m, q)) if m == i => q,
            _ => self.pos[i as usize],
        };
        let [a, b, c] = t.map(p);
        (b - a).cross(c - a)
    }

    /// Collapses edge `(u, v)` into `u` placed at the first of `placements`
    /// where every constraint holds; returns whether it did.
    fn try_collapse(&mut self, u: u32, v: u32, placements: &[DVec3]) -> bool {
        if self.alive_vertices <= 4 {
            return false;
        }
        // Link condition: the common neighbours are exactly the two
        // vertices opposite the edge.
        let nu = self.neighbors(u);
        let nv = self.neighbors(v);
        let common = nu.iter().filter(|x| nv.binary_search(x).is_ok()).count();
        let edge_faces: Vec<u32> = self.vert_faces[u as usize]
            .iter()
            .copied()
            .filter(|&f| self.faces[f as usize].contains(&v))
            .collect();
        if edge_faces.len() != 2 || common != 2 {
            self.rejected[2] += 1;
            return false;
        }
        // Old ring: every face touching u or v. New ring: those not on the
        // edge, with v replaced by u at p.
        let mut old: Vec<u32> = self.vert_faces[u as usize].clone();
        old.extend(self.vert_faces[v as usize].iter().copied());
        old.sort_unstable();
        old.dedup();
        let mut new_faces: Vec<(u32, [u32; 3])> = Vec::with_capacity(old.len());
        for &f in &old {
            if edge_faces.contains(&f) {
                continue;
            }
            let t = self.faces[f as usize].map(|x| if x == v { u } else { x });
            new_faces.push((f, t));
        }
        let Some(p) = placements
            .iter()
            .copied()
            .find(|&p| self.ring_ok(&old, &new_faces, u, p))
        else {
            return false;
        };
        // Commit.
        for &f in &edge_faces {
            self.face_alive[f as usize] = false;
            self.face_buckets.remove(f);
        }
        for &(f, t) in &new_faces {
            self.faces[f as usize] = t;
        }
        let moved: Vec<u32> = self.vert_faces[v as usize].clone();
        let mut uf: Vec<u32> = self.vert_faces[u as usize]
            .iter()
            .copied()
            .chain(moved)
            .filter(|f| !edge_faces.contains(f))
            .collect();
        uf.sort_unstable();
        uf.dedup();
        for &x in &nu {
            if x != v {
                self.vert_faces[x as usize].retain(|f| !edge_faces.contains(f));
            }
        }
        for &x in &nv {
            if x != u {
                self.vert_faces[x as usize].retain(|f| !edge_faces.contains(f));
            }
        }
        self.vert_faces[u as usize] = uf;
        self.vert_faces[v as usize].clear();
        self.vert_alive[v as usize] = false;
        self.pos[u as usize] = p;
        self.quadric[u as usize] = self.quadric[u as usize].add(&self.quadric[v as usize]);
        self.stamp[u as usize] += 1;
        for &x in &nu {
            self.stamp[x as usize] += 1;
        }
        for &x in &nv {
            self.stamp[x as usize] += 1;
        }
        self.alive_vertices -= 1;
        for &(f, t) in &new_faces {
            let [a, b, c] = t.map(|i| self.pos[i as usize]);
            self.face_buckets
                .insert(f, a.min(b).min(c), a.max(b).max(c));
        }
        true
    }

    /// The collapse and move constraints: replacing the faces `old` (the
    /// ring touched) by `new_faces` (vertex `u` at `p`) flips no face,
    /// creates no sliver or fold, keeps every template point inside with the
    /// margin and intersects no other face.
    fn ring_ok(&mut self, old: &[u32], new_faces: &[(u32, [u32; 3])], u: u32, p: DVec3) -> bool {
        let at = |i: u32| if i == u { p } else { self.pos[i as usize] };
        // No flips, no new slivers (4√3·area / Σe² is 1 for an equilateral
        // triangle; faces already poor may stay so but not get worse).
        let quality = |a: DVec3, b: DVec3, c: DVec3| {
            let e2 = (b - a).length_squared() + (c - b).length_squared() + (a - c).length_squared();
            2.0 * 3f64.sqrt() * (b - a).cross(c - a).length() / e2
        };
        for &(f, t) in new_faces {
            let old_t = self.faces[f as usize];
            let n_old = self.face_normal(old_t, None);
            let [a, b, c] = t.map(at);
            let n_new = (b - a).cross(c - a);
            let ln = n_new.length();
            let lo = n_old.length();
            if ln <= 0.0 || n_new.dot(n_old) < 0.05 * ln * lo {
                self.rejected[0] += 1;
                return false;
            }
            let q = quality(a, b, c);
            if q < 0.02 {
                let [oa, ob, oc] = old_t.map(|i| self.pos[i as usize]);
                if q < quality(oa, ob, oc) {
                    self.rejected[1] += 1;
                    return false;
                }
            }
        }
        // Adjacent new faces must not fold onto each other.
        for x in 0..new_faces.len() {
            for y in x + 1..new_faces.len() {
                let (ta, tb) = (new_faces[x].1, new_faces[y].1);
                let shared = ta.iter().filter(|i| tb.contains(i)).count();
                if shared == 2 {
                    let na = {
                        let [a, b, c] = ta.map(at);
                        (b - a).cross(c - a).normalize()
                    };
                    let nb = {
                        let [a, b, c] = tb.map(at);
                        (b - a).cross(c - a).normalize()
                    };
                    if na.dot(nb) < -0.9 {
                        self.rejected[3] += 1;
                        return false;
                    }
                }
            }
        }
        // Region touched.
        let (mut lo, mut hi) = (p, p);
        for &f in old {
            for &i in &self.faces[f as usize] {
                lo = lo.min(self.pos[i as usize]);
                hi = hi.max(self.pos[i as usize]);
            }
        }
        // Enclosure: template points near the region stay inside, with margin.
        let m = self.margin;
        let mut cand = std::mem::take(&mut self.scratch);
        let mut ring = std::mem::take(&mut self.ring);
        self.point_buckets
            .query(lo - DVec3::splat(m), hi + DVec3::splat(m), &mut cand);
        let RingScratch {
            new_tris,
            old_tris,
            tets,
            new_boxes,
            tri_boxes,
        } = &mut ring;
        new_tris.clear();
        new_tris.extend(new_faces.iter().map(|&(_, t)| t.map(at)));
        old_tris.clear();
        old_tris.extend(
            old.iter()
                .map(|&f| self.faces[f as usize].map(|i| self.pos[i as usize])),
        );
        // Cone decomposition of the closed surface old ring − new ring from
        // apex `p` (every new face contains `p`, so its cones are flat): the
        // swept volume lies in the union of the tetrahedra (p, old face), so
        // a point outside all of them (with a relative slack) has winding
        // number 0 there and needs no solid angles.
        tets.clear();
        tets.extend(old_tris.iter().map(|t| {
            (
                p.min(t[0]).min(t[1]).min(t[2]),
                p.max(t[0]).max(t[1]).max(t[2]),
            )
        }));
        new_boxes.clear();
        new_boxes.extend(new_tris.iter().map(|t| {
            (
                t[0].min(t[1]).min(t[2]) - DVec3::splat(m),
                t[0].max(t[1]).max(t[2]) + DVec3::splat(m),
            )
        }));
        let mut ok = true;
        for &pi in &cand {
            let x = self.points[pi as usize];
            if x.cmplt(lo - DVec3::splat(m)).any() || x.cmpgt(hi + DVec3::splat(m)).any() {
                continue;
            }
            for (t, b) in new_tris.iter().zip(new_boxes.iter()) {
                if x.cmplt(b.0).any() || x.cmpgt(b.1).any() {
                    continue;
                }
                let (c, _) = closest_point_triangle(x, t[0], t[1], t[2]);
                if (c - x).length_squared() < m * m {
                    ok = false;
                    break;
                }
            }
            if !ok {
                break;
            }
            if x.cmpge(lo).all()
                && x.cmple(hi).all()
                && old_tris
                    .iter()
                    .zip(tets.iter())
                    .any(|(t, b)| x.cmpge(b.0).all() && x.cmple(b.1).all() && in_tet(x, p, t))
            {
                let w = solid_angle_sum(old_tris, x) - solid_angle_sum(new_tris, x);
                if w.abs() > 0.5 {
                    ok = false;
                    break;
                }
            }
        }
        if !ok {
            self.scratch = cand;
            self.ring = ring;
            self.rejected[4] += 1;
            return false;
        }
        // Self-intersections of the new faces with the rest of the mesh.
        let (mut nlo, mut nhi) = (p, p);
        for t in new_tris.iter() {
            for q in t {
                nlo = nlo.min(*q);
                nhi = nhi.max(*q);
            }
        }
        self.face_buckets.query(nlo, nhi, &mut cand);
        tri_boxes.clear();
        tri_boxes.extend(
            new_tris
                .iter()
                .map(|a| (a[0].min(a[1]).min(a[2]), a[0].max(a[1]).max(a[2]))),
        );
        for &g in &cand {
            if !self.face_alive[g as usize] || old.binary_search(&g).is_ok() {
                continue;
            }
            let tg = self.faces[g as usize];
            let b = tg.map(|i| self.pos[i as usize]);
            let (blo, bhi) = (b[0].min(b[1]).min(b[2]), b[0].max(b[1]).max(b[2]));
            if nlo.cmpgt(bhi).any() || blo.cmpgt(nhi).any() {
                continue;
            }
            for ((&(_, t), a), &(alo, ahi)) in
                new_faces.iter().zip(new_tris.iter()).zip(tri_boxes.iter())
            {
                if alo.cmpgt(bhi).any() || blo.cmpgt(ahi).any() {
                    continue;
                }
                if !plane_separates(t, a, tg, &b) && crate::cage::faces_intersect(t, *a, tg, b) {
                    ok = false;
                    break;
                }
            }
            if !ok {
                break;
            }
        }
        self.scratch = cand;
        self.ring = ring;
        if !ok {
            self.rejected[5] += 1;
            return false;
        }
        true
    }

    /// Moves vertex `u` to `p` if the constraints allow it.
    fn try_move(&mut self, u: u32, p: DVec3) -> bool {
        let mut old = self.vert_faces[u as usize].clone();
        old.sort_unstable();
        let new_faces: Vec<(u32, [u32; 3])> =
            old.iter().map(|&f| (f, self.faces[f as usize])).collect();
        if !self.ring_ok(&old, &new_faces, u, p) {
            return false;
        }
        self.pos[u as usize] = p;
        for &(f, t) in &new_faces {
            let [a, b, c] = t.map(|i| self.pos[i as usize]);
            self.face_buckets
                .insert(f, a.min(b).min(c), a.max(b).max(c));
        }
        true
    }

    /// Tangential relaxation: `iterations` sweeps in which every vertex in
    /// turn moves towards the centroid of its neighbours projected onto its
    /// tangent plane (area-weighted normal), `p ← p + s·(I − n nᵀ)(c̄ − p)`
    /// with the first `s ∈ {½, ¼, ⅛}` that keeps every constraint of
    /// [`Simplifier::ring_ok`] (a uniform-Laplacian smoothing restricted to
    /// the tangent plane, as in isotropic remeshing: Botsch & Kobbelt 2004).
    fn relax(&mut self, iterations: usize) {
        for _ in 0..iterations {
            for u in 0..self.pos.len() as u32 {
                if !self.vert_alive[u as usize] {
                    continue;
                }
                let mut n = DVec3::ZERO;
                for &f in &self.vert_faces[u as usize] {
                    n += self.face_normal(self.faces[f as usize], None);
                }
                let l = n.length();
                if l == 0.0 {
                    continue;
                }
                let n = n / l;
                let nb = self.neighbors(u);
                let c = nb.iter().map(|&w| self.pos[w as usize]).sum::<DVec3>() / nb.len() as f64;
                let p = self.pos[u as usize];
                let d = c - p;
                let d = d - n * d.dot(n);
                for s in [0.5, 0.25, 0.125] {
                    if self.try_move(u, p + s * d) {
                        break;
                    }
                }
            }
        }
    }

    fn into_mesh(self) -> cagecap_geom::Result<TriMesh> {
        let mut map = vec![u32::MAX; self.pos.len()];
        let mut pos = Vec::with_capacity(self.alive_vertices);
        for (i, &alive) in self.vert_alive.iter().enumerate() {
            if alive && !self.vert_faces[i].is_empty() {
                map[i] = pos.len() as u32;
                pos.push(self.pos[i].to_array());
            }
        }
        let faces: Vec<[u32; 3]> = self
            .faces
            .iter()
            .zip(&self.face_alive)
            .filter(|(_, a)| **a)
            .map(|(t, _)| t.map(|i| map[i as usize]))
            .collect();
        TriMesh::new(pos, faces)
    }
}

/// Whether two triangles without a shared corner are separated by the plane
/// of one of them: every corner of the other lies strictly on one side, with
/// a relative slack. Then no edge of either crosses the other, so the exact
/// test ([`crate::cage::faces_intersect`]) would find nothing; this cheap
/// rejection runs first for every candidate pair of a collapse. (Extending
/// it to faces sharing a corner changed the cages: the exact test is
/// conservative near shared corners.)
fn plane_separates(ta: [u32; 3], a: &[DVec3; 3], tb: [u32; 3], b: &[DVec3; 3]) -> bool {
    if ta.iter().any(|v| tb.contains(v)) {
        return false;
    }
    let side = |p: &[DVec3; 3], q: &[DVec3; 3]| {
        let n = (p[1] - p[0]).cross(p[2] - p[0]);
        let scale = n.length()
            * (q[0] - p[0])
                .length()
                .max((q[1] - p[0]).length())
                .max((q[2] - p[0]).length());
        let eps = 1e-9 * scale;
        let d = q.map(|x| n.dot(x - p[0]));
        d.iter().all(|&v| v > eps) || d.iter().all(|&v| v < -eps)
    };
    side(a, b) || side(b, a)
}

/// Whether `x` lies in the tetrahedron `(p, t)` or within a relative slack
/// of it (a conservative test: every point of the closed tetrahedron
/// passes).
fn in_tet(x: DVec3, p: DVec3, t: &[DVec3; 3]) -> bool {
    let vol = |a: DVec3, b: DVec3, c: DVec3, d: DVec3| (b - a).dot((c - a).cross(d - a));
    let total = vol(p, t[0], t[1], t[2]);
    let parts = [
        vol(x, t[0], t[1], t[2]),
        vol(p, x, t[1], t[2]),
        vol(p, t[0], x, t[2]),
        vol(p, t[0], t[1], x),
    ];
    let scale = parts.iter().map(|v| v.abs()).sum::<f64>().max(total.abs());
    let slack = 1e-9 * scale;
    if total >= 0.0 {
        parts.iter().all(|&v| v >= -slack)
    } else {
        parts.iter().all(|&v| v <= slack)
    }
}

/// `Σ_f Ω_f(x)/4π` over a set of triangles (an open surface's winding number).
fn solid_angle_sum(tris: &[[DVec3; 3]], x: DVec3) -> f64 {
    let mut s = 0.0;
    for t in tris {
        let (a, b, c) = (t[0] - x, t[1] - x, t[2] - x);
        let (la, lb, lc) = (a.length(), b.length(), c.length());
        let num = a.dot(b.cross(c));
        let den = la * lb * lc + a.dot(b) * lc + b.dot(c) * la + c.dot(a) * lb;
        s += 2.0 * num.atan2(den);
    }
    s / (4.0 * std::f64::consts::PI)
}
