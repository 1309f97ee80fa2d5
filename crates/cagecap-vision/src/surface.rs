//! Watertight hull surfaces and oriented point clouds (book §4.3.2).
//!
//! [`polygonize`] turns carved voxels into a closed, 2-manifold,
//! outward-oriented mesh (marching tetrahedra, `cagecap_geom::isosurface`),
//! [`silhouette_aware_smoothing`] removes the voxel staircase while keeping
//! the surface on the silhouette cones, and [`sample_oriented_points`]
//! draws the oriented points that registration fits to.

use crate::camera::{Camera, cross, dot, norm, scale3, sub};
use crate::carve::{Views, VoxelGrid};
use crate::mask::Mask;
use crate::{Error, Result};
use cagecap_geom::TriMesh;
use cagecap_geom::isosurface::{ScalarGrid, extract_isosurface};
use cagecap_geom::topology::Topology;
use rayon::prelude::*;

/// The boundary of the occupied voxels as a closed, 2-manifold,
/// outward-oriented mesh: the level ½ of the occupancy indicator sampled at
/// voxel centres, extracted by marching tetrahedra (Doi & Koide 1991) so
/// surface vertices sit at the midpoints between kept and carved centres.
/// The grid's empty outer layer guarantees closure.
pub fn polygonize(grid: &VoxelGrid) -> Result<TriMesh> {
    let values: Vec<f64> = grid
        .occupied
        .par_iter()
        .map(|&o| if o { -0.5 } else { 0.5 })
        .collect();
    let sg = ScalarGrid {
        origin: grid.origin,
        spacing: grid.spacing,
        dims: grid.dims,
        values,
    };
    let mesh = extract_isosurface(&sg, 0.0)?;
    if mesh.face_count() == 0 {
        return Err(Error::Invalid(
            "the visual hull is empty: no voxel survived carving".into(),
        ));
    }
    Ok(mesh)
}

/// Options of [`silhouette_aware_smoothing`].
#[derive(Debug, Clone, PartialEq)]
pub struct SmoothingOptions {
    /// Rounds of (Laplacian step, projection onto the cones).
    pub iterations: usize,
    /// Umbrella step size `λ` of each Laplacian step (0 < λ ≤ 1).
    pub lambda: f64,
    /// Bisection steps of the projection along the normal (precision
    /// `spacing / 2^steps`).
    pub bisection_steps: usize,
}

impl Default for SmoothingOptions {
    fn default() -> Self {
        SmoothingOptions {
            iterations: 3,
            lambda: 0.5,
            bisection_steps: 6,
        }
    }
}

/// Area-weighted vertex normals (unit; zero for isolated vertices).
pub(crate) fn area_normals(positions: &[[f64; 3]], triangles: &[[u32; 3]]) -> Vec<[f64; 3]> {
    let mut acc = vec![[0.0f64; 3]; positions.len()];
    for t in triangles {
        let [a, b, c] = t.map(|i| positions[i as usize]);
        let n = cross(sub(b, a), sub(c, a));
        for &i in t {
            let v = &mut acc[i as usize];
            v[0] += n[0];
            v[1] += n[1];
            v[2] += n[2];
        }
    }
    acc.into_iter()
        .map(|v| {
            let l = norm(v);
            if l > 0.0 {
                scale3(v, 1.0 / l)
            } else {
                [0.0; 3]
            }
        })
        .collect()
}

/// Moves `p` along `n` (outward) to where the carving predicate (inside
/// every silhouette) changes, within `±2·step`, by bracketing and
/// bisection; returns `p` when no change lies in that range.
fn project_to_cones(
    views: &Views,
    p: [f64; 3],
    n: [f64; 3],
    step: f64,
    bisections: usize,
) -> [f64; 3] {
    let all = views.all();
    let at = |s: f64| [p[0] + s * n[0], p[1] + s * n[1], p[2] + s * n[2]];
    let inside0 = views.point_inside(p, all);
    let dir = if inside0 { 1.0 } else { -1.0 };
    let (mut a, mut b) = (0.0, f64::NAN);
    for i in 1..=4 {
        let s = dir * step * 0.5 * i as f64;
        if views.point_inside(at(s), all) != inside0 {
            b = s;
            break;
        }
        a = s;
    }
    if b.is_nan() {
        return p;
    }
    // a keeps inside0's state, b the other one.
    for _ in 0..bisections {
        let m = 0.5 * (a + b);
        if views.point_inside(at(m), all) == inside0 {
            a = m;
        } else {
            b = m;
        }
    }
    at(0.5 * (a + b))
}

/// Silhouette-aware smoothing of a hull surface (book §4.3.2): rounds of
/// one umbrella Laplacian step, `p ← p + λ·(mean of the one-ring − p)`
/// (Taubin 1995, Desbrun et al. 1999), which removes the voxel staircase,
/// followed by a projection of every vertex along its normal onto the
/// boundary of the silhouette cones (the point where "projects inside every
/// silhouette" changes, found by bisection to `spacing / 2^steps`), which
/// pulls the surface back onto the contours with subvoxel accuracy
/// (Franco & Boyer, "Exact polyhedral visual hulls", BMVC 2003, reach the
/// same boundary exactly). `spacing` is the voxel size of the carve.
pub fn silhouette_aware_smoothing(
    mesh: &TriMesh,
    cameras: &[Camera],
    masks: &[Mask],
    spacing: f64,
    options: &SmoothingOptions,
) -> Result<TriMesh> {
    if !(options.lambda > 0.0 && options.lambda <= 1.0) {
        return Err(Error::Invalid(format!(
            "smoothing step λ = {} must lie in (0, 1]",
            options.lambda
        )));
    }
    if !(spacing > 0.0 && spacing.is_finite()) {
        return Err(Error::Invalid(format!(
            "voxel spacing {spacing} must be positive"
        )));
    }
    let views = Views::new(cameras, masks, false)?;
    let topo = Topology::new(mesh);
    let (off, nbr) = topo.neighbor_csr();
    let tris = mesh.triangles();
    let mut pos = mesh.positions().to_vec();
    let lambda = options.lambda;
    for _ in 0..options.iterations {
        let smoothed: Vec<[f64; 3]> = (0..pos.len())
            .into_par_iter()
            .map(|v| {
                let ring = &nbr[off[v] as usize..off[v + 1] as usize];
                if ring.is_empty() {
                    return pos[v];
                }
                let mut m = [0.0; 3];
                for &u in ring {
                    for a in 0..3 {
                        m[a] += pos[u as usize][a];
                    }
                }
                let k = 1.0 / ring.len() as f64;
                [0, 1, 2].map(|a| pos[v][a] + lambda * (m[a] * k - pos[v][a]))
            })
            .collect();
        let normals = area_normals(&smoothed, tris);
        pos = smoothed
            .par_iter()
            .zip(&normals)
            .map(|(&p, &n)| {
                if dot(n, n) == 0.0 {
                    p
                } else {
                    project_to_cones(&views, p, n, spacing, options.bisection_steps)
                }
            })
            .collect();
    }
    Ok(TriMesh::new(pos, tris.to_vec())?)
}

/// `count` points on a mesh with their unit normals, area-uniform and
/// deterministic: stratified positions along the cumulative face-area
/// distribution choose the faces, the R2 low-discrepancy sequence
/// (Roberts 2018) the barycentric coordinates (folded into the triangle),
/// and normals interpolate the area-weighted vertex normals (Turk 1992,
/// "Re-tiling polygonal surfaces", for area-weighted sampling). These are
/// the registration targets of §4.3.2.
pub fn sample_oriented_points(mesh: &TriMesh, count: usize) -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
    let p = mesh.positions();
    let tris = mesh.triangles();
    let mut cdf = Vec::with_capacity(tris.len());
    let mut total = 0.0;
    for t in tris {
        let [a, b, c] = t.map(|i| p[i as usize]);
        total += 0.5 * norm(cross(sub(b, a), sub(c, a)));
        cdf.push(total);
    }
    if count == 0 || !(total > 0.0) {
        return (Vec::new(), Vec::new());
    }
    let vn = area_normals(p, tris);
    let (g1, g2) = (0.754_877_666_246_692_7, 0.569_840_290_998_053_2);
    (0..count)
        .into_par_iter()
        .map(|i| {
            let target = (i as f64 + 0.5) / count as f64 * total;
            let f = cdf.partition_point(|&c| c < target).min(tris.len() - 1);
            let (mut u, mut w) = ((0.5 + g1 * i as f64).fract(), (0.5 + g2 * i as f64).fract());
            if u + w > 1.0 {
                (u, w) = (1.0 - u, 1.0 - w);
            }
            let [ia, ib, ic] = tris[f].map(|k| k as usize);
            let b0 = 1.0 - u - w;
            let x = [0, 1, 2].map(|k| b0 * p[ia][k] + u * p[ib][k] + w * p[ic][k]);
            let mut n = [0, 1, 2].map(|k| b0 * vn[ia][k] + u * vn[ib][k] + w * vn[ic][k]);
            let l = norm(n);
            if l > 0.0 {
                n = scale3(n, 1.0 / l);
            } else {
                let [a, b, c] = [p[ia], p[ib], p[ic]];
                let fnrm = cross(sub(b, a), sub(c, a));
                n = scale3(fnrm, 1.0 / norm(fnrm).max(f64::MIN_POSITIVE));
            }
            (x, n)
        })
        .unzip()
}
