//! Per-mesh geometry: bounding boxes, areas, volume, normals, edge lengths.

use crate::TriMesh;
use glam::DVec3;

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

/// Total surface area.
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
