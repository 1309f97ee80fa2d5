//! Mean value coordinates for closed triangle cages.

use crate::cage::{Cage, v3};
use crate::weights::DenseWeights;
use glam::DVec3;
use rayon::prelude::*;
use std::f64::consts::PI;

/// Mean value coordinates of `points` with respect to a closed triangle cage
/// (Ju, Schaefer, Warren, "Mean Value Coordinates for Closed Triangular
/// Meshes", SIGGRAPH 2005; Savoye 2014 §2.2.3).
///
/// For a point `x`, with `d_j = ‖c_j − x‖` and `u_j = (c_j − x)/d_j`, each
/// face `(i₀,i₁,i₂)` contributes to its three vertices
///
/// `w_i += (θ_i − c_{i+1} θ_{i−1} − c_{i−1} θ_{i+1}) · sin θ_i / (d_i · D)`
///
/// where `θ_i = atan2(‖u_{i+1} × u_{i−1}‖, u_{i+1}·u_{i−1})` are the arc lengths of the
/// spherical triangle, `c_i = (cos θ_i − cos θ_{i−1} cos θ_{i+1}) /
/// (sin θ_{i−1} sin θ_{i+1})` the cosines of its angles (spherical law of
/// cosines) and `D = det[u₀ u₁ u₂]`. This is Ju et al.'s formula with
/// `s_i = D / (sin θ_{i−1} sin θ_{i+1})` substituted, which needs no
/// `sqrt(1 − c²)` and stays accurate where the face is seen edge-on. The
/// weights are then normalized to sum to one.
///
/// Robustness: a point within `1e-12·diag` of a cage vertex gets that
/// vertex's indicator; a point on a face (`|D|` vanishing and
/// `Σθ = 2π`) gets the face's barycentric coordinates `sin θ_i d_{i−1} d_{i+1}`
/// (which also covers points on edges); a face seen exactly edge-on from
/// outside it contributes nothing. Outside the cage the same formula is the
/// smooth extrapolation of the coordinates (partition of unity and linear
/// precision still hold there; positivity does not, even inside non-convex
/// cages).
///
/// Rayon-parallel over points; the result does not depend on the thread
/// count. Output row `i` is point `i`.
pub fn mean_value_coordinates(cage: &Cage, points: &[[f64; 3]]) -> DenseWeights {
    let m = cage.vertex_count();
    let mut out = DenseWeights::zeros(points.len(), m);
    mean_value_coordinates_into(cage, points, &mut out.values);
    out
}

/// [`mean_value_coordinates`] into a caller buffer of `points.len() ×
/// cage.vertex_count()` values (row-major). Panics if the buffer has the
/// wrong length (a programming error, not user input).
pub fn mean_value_coordinates_into(cage: &Cage, points: &[[f64; 3]], out: &mut [f64]) {
    let m = cage.vertex_count();
    assert_eq!(out.len(), points.len() * m, "output buffer size");
    let cp: Vec<DVec3> = cage.positions().iter().map(|&p| v3(p)).collect();
    let tris = cage.triangles();
    let diag = cagecap_geom::geometry::bounding_box_diagonal(cage.positions());
    // Each arc (cage edge seen from the point) is shared by two faces:
    // compute its sine, cosine and angle once per point.
    let mut edges: Vec<(u32, u32)> = tris
        .iter()
        .flat_map(|t| (0..3).map(move |k| (t[k].min(t[(k + 1) % 3]), t[k].max(t[(k + 1) % 3]))))
        .collect();
    edges.sort_unstable();
    edges.dedup();
    let edge_of = |a: u32, b: u32| edges.binary_search(&(a.min(b), a.max(b))).unwrap() as u32;
    // Per face, the arc opposite each corner k: edge (k+1, k+2).
    let face_arcs: Vec<[u32; 3]> = tris
        .iter()
        .map(|t| {
            [
                edge_of(t[1], t[2]),
                edge_of(t[2], t[0]),
                edge_of(t[0], t[1]),
            ]
        })
        .collect();
    let ne = edges.len();
    out.par_chunks_mut(m * 64)
        .zip(points.par_chunks(64))
        .for_each_init(
            || (vec![DVec3::ZERO; m], vec![0.0f64; m], vec![[0.0f64; 3]; ne]),
            |(u, d, arcs), (rows, pts)| {
                for (row, &x) in rows.chunks_mut(m).zip(pts) {
                    mvc_point(&cp, tris, &edges, &face_arcs, v3(x), diag, u, d, arcs, row);
                }
            },
        );
}

/// Mean value coordinates of one point into `row` (see
/// [`mean_value_coordinates`]).
#[allow(clippy::too_many_arguments)]
fn mvc_point(
    cp: &[DVec3],
    tris: &[[u32; 3]],
    edges: &[(u32, u32)],
    face_arcs: &[[u32; 3]],
    x: DVec3,
    diag: f64,
    u: &mut [DVec3],
    d: &mut [f64],
    arcs: &mut [[f64; 3]],
    row: &mut [f64],
) {
    let eps_vertex = 1e-12 * diag;
    for j in 0..cp.len() {
        let dv = cp[j] - x;
        let dj = dv.length();
        if dj < eps_vertex {
            row.fill(0.0);
            row[j] = 1.0;
            return;
        }
        d[j] = dj;
        u[j] = dv / dj;
    }
    row.fill(0.0);
    // (sin, cos, angle) of every arc; the sine from the cross product stays
    // accurate for arcs near 0 and near π.
    for (arc, &(a, b)) in arcs.iter_mut().zip(edges) {
        let (ua, ub) = (u[a as usize], u[b as usize]);
        let sn = ua.cross(ub).length();
        let cs = ua.dot(ub);
        *arc = [sn, cs, sn.atan2(cs)];
    }
    for (t, fa) in tris.iter().zip(face_arcs) {
        let i = [t[0] as usize, t[1] as usize, t[2] as usize];
        let uu = [u[i[0]], u[i[1]], u[i[2]]];
        // Arc opposite vertex k: between u_{k+1} and u_{k-1}.
        let mut th = [0.0; 3];
        let mut sn = [0.0; 3];
        let mut cs = [0.0; 3];
        for k in 0..3 {
            let [s_, c_, t_] = arcs[fa[k] as usize];
            sn[k] = s_;
            cs[k] = c_;
            th[k] = t_;
        }
        let det = uu[0].dot(uu[1].cross(uu[2]));
        let h = 0.5 * (th[0] + th[1] + th[2]);
        if det.abs() < 1e-14 {
            if PI - h < 1e-7 {
                // x lies on this face: barycentric coordinates.
                row.fill(0.0);
                let b = [
                    sn[0] * d[i[2]] * d[i[1]],
                    sn[1] * d[i[0]] * d[i[2]],
                    sn[2] * d[i[1]] * d[i[0]],
                ];
                let s = b[0] + b[1] + b[2];
                for k in 0..3 {
                    row[i[k]] = b[k] / s;
                }
                return;
            }
            // In the face's plane, outside it: no contribution.
            continue;
        }
        if sn[0] <= 1e-300 || sn[1] <= 1e-300 || sn[2] <= 1e-300 {
            continue;
        }
        // Cosines of the spherical triangle's angles.
        let c = [
            (cs[0] - cs[1] * cs[2]) / (sn[1] * sn[2]),
            (cs[1] - cs[2] * cs[0]) / (sn[2] * sn[0]),
            (cs[2] - cs[0] * cs[1]) / (sn[0] * sn[1]),
        ];
        for k in 0..3 {
            let kp = (k + 1) % 3;
            let km = (k + 2) % 3;
            let num = th[k] - c[kp] * th[km] - c[km] * th[kp];
            row[i[k]] += num * sn[k] / (d[i[k]] * det);
        }
    }
    let s: f64 = row.iter().sum();
    if s != 0.0 && s.is_finite() {
        let inv = 1.0 / s;
        for w in row.iter_mut() {
            *w *= inv;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cage::tests::box_cage;
    use cagecap_geom::TriMesh;

    fn check_row(cage: &Cage, w: &[f64], x: [f64; 3], tol: f64) {
        let s: f64 = w.iter().sum();
        assert!((s - 1.0).abs() < 1e-12, "sum {s} at {x:?}");
        let mut p = DVec3::ZERO;
        for (j, &wj) in w.iter().enumerate() {
            p += v3(cage.positions()[j]) * wj;
        }
        assert!((p - v3(x)).length() < tol, "reproduced {p:?} for {x:?}");
    }

    #[test]
    fn vertices_faces_edges_and_near_points() {
        let (cage, _) = Cage::new(box_cage([-1.0; 3], [1.0; 3])).unwrap();
        let mut pts = vec![
            [1.0, 1.0, 1.0],  // vertex
            [0.3, -0.2, 1.0], // face interior
            [1.0, 0.4, 1.0],  // edge
            [0.0, 0.0, 1.0],  // on a diagonal of a face (shared by two triangles)
            [3.0, 0.5, -2.0], // outside
        ];
        for e in [1e-3, 1e-6, 1e-9, 1e-12, 1e-15] {
            pts.push([0.3, -0.2, 1.0 - e]);
            pts.push([1.0 - e, 0.4, 1.0 - e]);
            pts.push([1.0 - e, 1.0 - e, 1.0 - e]);
            pts.push([0.3, -0.2, 1.0 + e]);
            pts.push([1.0 + e, 0.4, 1.0 + e]);
        }
        let w = mean_value_coordinates(&cage, &pts);
        for (i, &x) in pts.iter().enumerate() {
            check_row(&cage, w.row(i), x, 1e-9 * 12f64.sqrt());
            assert!(w.row(i).iter().all(|v| v.is_finite()));
        }
        assert_eq!(w.row(0)[7], 1.0);
        // On a face the weights are the face's barycentric coordinates: only
        // its corners are non-zero.
        assert_eq!(w.row(1).iter().filter(|&&v| v != 0.0).count(), 3);
    }

    #[test]
    fn interior_of_convex_cage_is_positive() {
        let (cage, _) = Cage::new(box_cage([0.0; 3], [1.0, 2.0, 0.5])).unwrap();
        let pts: Vec<[f64; 3]> = (0..200)
            .map(|i| {
                let t = i as f64 / 200.0;
                [
                    0.05 + 0.9 * t,
                    0.1 + 1.8 * (t * 7.0).fract(),
                    0.02 + 0.46 * (t * 13.0).fract(),
                ]
            })
            .collect();
        let w = mean_value_coordinates(&cage, &pts);
        for (i, &x) in pts.iter().enumerate() {
            check_row(&cage, w.row(i), x, 1e-12);
            assert!(w.row(i).iter().all(|&v| v > 0.0));
        }
    }

    #[test]
    fn nonconvex_cage_reproduces_points() {
        // An L-shaped prism (non-convex), triangulated as a closed mesh.
        let (cage, _) = Cage::new(l_prism()).unwrap();
        let pts = [
            [0.5, 0.5, 0.5],
            [1.5, 0.5, 0.2],
            [0.5, 1.5, 0.9],
            [1.5, 1.5, 0.5],
            [-1.0, 4.0, 2.0],
        ];
        let w = mean_value_coordinates(&cage, &pts);
        for (i, &x) in pts.iter().enumerate() {
            check_row(&cage, w.row(i), x, 1e-9 * 3f64.sqrt());
        }
    }

    /// L-shaped prism: the square [0,2]² minus [1,2]², extruded over z ∈ [0,1].
    pub(crate) fn l_prism() -> TriMesh {
        let outline = [
            [0.0, 0.0],
            [2.0, 0.0],
            [2.0, 1.0],
            [1.0, 1.0],
            [1.0, 2.0],
            [0.0, 2.0],
        ];
        let mut p = Vec::new();
        for z in [0.0, 1.0] {
            for o in outline {
                p.push([o[0], o[1], z]);
            }
        }
        let mut f: Vec<[u32; 3]> = Vec::new();
        // Caps: fan from vertex 0 works for this L (star-shaped from (0,0)?
        // no: use an explicit triangulation).
        let cap = [[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 5]];
        for t in cap {
            f.push([t[0], t[2], t[1]]); // bottom, facing -z
            f.push([t[0] + 6, t[1] + 6, t[2] + 6]); // top
        }
        for k in 0..6u32 {
            let a = k;
            let b = (k + 1) % 6;
            f.push([a, b, b + 6]);
            f.push([a, b + 6, a + 6]);
        }
        TriMesh::new(p, f).unwrap()
    }
}
