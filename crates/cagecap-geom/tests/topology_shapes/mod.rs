//! Generated test shapes shared by the topology, geometry and Laplacian
//! tests (a folder, so Cargo does not build it as a test target of its own).
#![allow(dead_code)]

use cagecap_geom::TriMesh;
use cagecap_testkit::shapes;

/// Icosphere of radius 1: an icosahedron subdivided `levels` times,
/// outward oriented, closed, genus 0.
pub fn icosphere(levels: usize) -> TriMesh {
    let (p, f) = shapes::icosphere(levels, 1.0);
    TriMesh::new(p, f).unwrap()
}

/// Torus with radii `big` and `small`, `nu × nv` quads split in two,
/// outward oriented, closed, genus 1.
pub fn torus(big: f64, small: f64, nu: u32, nv: u32) -> TriMesh {
    let (p, f) = shapes::torus(big, small, nu, nv);
    TriMesh::new(p, f).unwrap()
}

/// An open `nx × ny` grid of unit squares in the z = 0 plane, lightly
/// bent (z = 0.1 sin x cos y) so that it is not planar.
pub fn grid(nx: u32, ny: u32) -> TriMesh {
    let mut p = Vec::new();
    for j in 0..=ny {
        for i in 0..=nx {
            let (x, y) = (i as f64, j as f64);
            p.push([x, y, 0.1 * x.sin() * y.cos()]);
        }
    }
    let id = |i: u32, j: u32| j * (nx + 1) + i;
    let mut f = Vec::new();
    for j in 0..ny {
        for i in 0..nx {
            f.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
            f.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
        }
    }
    TriMesh::new(p, f).unwrap()
}

/// A grid whose vertices are pushed around so that it has strongly obtuse
/// triangles and near-degenerate slivers (aspect ratios around 10⁶) but no
/// numerically degenerate one.
pub fn slivers() -> TriMesh {
    let g = grid(6, 5);
    let (mut p, f) = g.into_parts();
    // Squash one row of vertices almost onto the next: thin slivers.
    for (k, q) in p.iter_mut().enumerate() {
        let (i, j) = (k % 7, k / 7);
        if j == 2 {
            q[1] = 1.0 + 1e-6 * (1.0 + i as f64 * 0.1);
        }
        if j == 4 && i % 2 == 1 {
            // Pull a vertex sideways: very obtuse corners.
            q[0] += 0.45;
            q[1] -= 0.4;
        }
    }
    TriMesh::new(p, f).unwrap()
}
