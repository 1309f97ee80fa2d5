//! Per-mesh geometry: bounding boxes, areas, volume, face and vertex normals,
//! edge lengths, and the edge-length deviation of an animation (book §3.3.1).
//!
//! Degenerate triangles (zero area, repeated vertices) never produce NaN:
//! their normal is the zero vector and they carry no weight in vertex
//! normals.

use crate::topology::Topology;
use crate::{Error, Result, TriMesh};
use glam::DVec3;
use rayon::prelude::*;

#[inline]
pub(crate) fn v3(p: [f64; 3]) -> DVec3 {
    DVec3::from_array(p)
}

/// Axis-aligned bounding box `(min, max)` of a point set; `([0;3],[0;3])` when empty.
pub fn bounding_box(points: &[[f64; 3]]) -> ([f64; 3], [f64; 3]) {
    if points.is_empty() {
        return ([0.0; 3], [0.0; 3]);
    }
    let mut lo = DVec3::splat(f64::INFINITY);
    let mut hi = DVec3::splat(f64::NEG_INFINITY);
    for &p in points {
        lo = lo.min(v3(p));
        hi = hi.max(v3(p));
    }
    (lo.to_array(), hi.to_array())
}

/// Length of the bounding-box diagonal, the scale every relative error uses.
pub fn bounding_box_diagonal(points: &[[f64; 3]]) -> f64 {
    let (lo, hi) = bounding_box(points);
    (v3(hi) - v3(lo)).length()
}

/// Area of each triangle, `½‖(b−a)×(c−a)‖`.
pub fn face_areas(mesh: &TriMesh) -> Vec<f64> {
    (0..mesh.face_count())
        .map(|f| {
            let [a, b, c] = mesh.face_corners(f).map(v3);
            0.5 * (b - a).cross(c - a).length()
        })
        .collect()
}

/// Total surface area, `Σ_f ½‖(b−a)×(c−a)‖`.
pub fn surface_area(mesh: &TriMesh) -> f64 {
    face_areas(mesh).iter().sum()
}

/// Signed volume by the divergence theorem, `Σ_f a·(b×c) / 6`: positive for a
/// closed, outward-oriented mesh; meaningful only when the mesh is closed.
pub fn signed_volume(mesh: &TriMesh) -> f64 {
    (0..mesh.face_count())
        .map(|f| {
            let [a, b, c] = mesh.face_corners(f).map(v3);
            a.dot(b.cross(c))
        })
        .sum::<f64>()
        / 6.0
}

/// Unit normal of each triangle, `(b−a)×(c−a) / ‖(b−a)×(c−a)‖` (right-hand
/// rule over the corner order); the zero vector for a degenerate triangle.
pub fn face_normals(mesh: &TriMesh) -> Vec<[f64; 3]> {
    (0..mesh.face_count())
        .map(|f| {
            let [a, b, c] = mesh.face_corners(f).map(v3);
            (b - a).cross(c - a).normalize_or_zero().to_array()
        })
        .collect()
}

/// Angle-weighted vertex normals (Thürmer & Wüthrich 1998, "Computing vertex
/// normals from polygonal facets"): `n_v = normalize(Σ_{f∋v} θ_f(v) n_f)`, with
/// `θ_f(v)` the interior angle of face `f` at `v` and `n_f` its unit normal.
/// Independent of how the surface is triangulated; this is libigl's
/// `per_vertex_normals(…, ANGLE)` and trimesh's `vertex_normals`. A vertex
/// with no non-degenerate face gets the zero vector.
pub fn vertex_normals(mesh: &TriMesh) -> Vec<[f64; 3]> {
    let p = mesh.positions();
    let mut acc = vec![DVec3::ZERO; mesh.vertex_count()];
    for t in mesh.triangles() {
        let c = t.map(|i| v3(p[i as usize]));
        let n = (c[1] - c[0]).cross(c[2] - c[0]).normalize_or_zero();
        if n == DVec3::ZERO {
            continue;
        }
        for i in 0..3 {
            let u = c[(i + 1) % 3] - c[i];
            let w = c[(i + 2) % 3] - c[i];
            // atan2(|u×w|, u·w) is accurate for all angles, unlike acos.
            let angle = u.cross(w).length().atan2(u.dot(w));
            acc[t[i] as usize] += angle * n;
        }
    }
    acc.into_iter()
        .map(|a| a.normalize_or_zero().to_array())
        .collect()
}

/// Euclidean length of each edge `[a, b]`, `‖p_b − p_a‖`.
///
/// # Panics
/// If an edge refers to a vertex outside `positions` (edges from a
/// [`Topology`] of the same mesh never do).
pub fn edge_lengths(positions: &[[f64; 3]], edges: &[[u32; 2]]) -> Vec<f64> {
    edges
        .iter()
        .map(|&[a, b]| (v3(positions[b as usize]) - v3(positions[a as usize])).length())
        .collect()
}

/// Streaming edge-length deviation of a mesh animation (book §3.3.1, where
/// it measures how far a capture is from an isometric motion and selects
/// the rigid parts that anchor the cage conversion).
///
/// For each edge e with lengths `ℓ_e(t)` over frames `t = 1..T`:
/// `σ_e / μ_e` with `μ_e = (1/T) Σ_t ℓ_e(t)` and the population standard
/// deviation `σ_e = sqrt((1/T) Σ_t (ℓ_e(t) − μ_e)²)`; an edge of zero mean
/// length has deviation 0. Per vertex, the average over its incident edges
/// (0 for a vertex without edges). Means and variances are accumulated with
/// Welford's update, so long sequences stay accurate; frames are added one
/// at a time and need not be kept in memory.
#[derive(Debug, Clone)]
pub struct EdgeLengthDeviation<'t> {
    topology: &'t Topology,
    frames: usize,
    mean: Vec<f64>,
    m2: Vec<f64>,
}

impl<'t> EdgeLengthDeviation<'t> {
    /// An empty accumulator over the edges of `topology`.
    pub fn new(topology: &'t Topology) -> Self {
        let e = topology.edge_count();
        EdgeLengthDeviation {
            topology,
            frames: 0,
            mean: vec![0.0; e],
            m2: vec![0.0; e],
        }
    }

    /// Number of frames added so far.
    pub fn frame_count(&self) -> usize {
        self.frames
    }

    /// Adds one frame's positions (one per vertex of the topology).
    pub fn add_frame(&mut self, positions: &[[f64; 3]]) -> Result<()> {
        if positions.len() != self.topology.vertex_count() {
            return Err(Error::Invalid(format!(
                "edge-length deviation: frame {} has {} vertices, the template has {}",
                self.frames,
                positions.len(),
                self.topology.vertex_count()
            )));
        }
        self.frames += 1;
        let k = self.frames as f64;
        let edges = self.topology.edges();
        self.mean
            .par_iter_mut()
            .zip(self.m2.par_iter_mut())
            .zip(edges.par_iter())
            .with_min_len(4096)
            .for_each(|((mean, m2), &[a, b])| {
                let l = (v3(positions[b as usize]) - v3(positions[a as usize])).length();
                let d = l - *mean;
                *mean += d / k;
                *m2 += d * (l - *mean);
            });
        Ok(())
    }

    /// The deviations `(per_edge, per_vertex)`, edges in
    /// [`Topology::edges`] order. With no frame added, every value is 0.
    pub fn finish(&self) -> (Vec<f64>, Vec<f64>) {
        let t = self.frames.max(1) as f64;
        let per_edge: Vec<f64> = self
            .mean
            .iter()
            .zip(&self.m2)
            .map(|(&mean, &m2)| {
                if mean > 0.0 {
                    (m2.max(0.0) / t).sqrt() / mean
                } else {
                    0.0
                }
            })
            .collect();
        let per_vertex = (0..self.topology.vertex_count())
            .map(|v| {
                let es = self.topology.vertex_neighbor_edges(v);
                if es.is_empty() {
                    0.0
                } else {
                    es.iter().map(|&e| per_edge[e as usize]).sum::<f64>() / es.len() as f64
                }
            })
            .collect();
        (per_edge, per_vertex)
    }
}
