//! Generated test shapes shared by the topology, geometry and Laplacian
//! tests (a folder, so Cargo does not build it as a test target of its own).
#![allow(dead_code)]

use cagecap_geom::TriMesh;
use std::collections::HashMap;

/// Icosphere of radius 1: an icosahedron subdivided `levels` times,
/// outward oriented, closed, genus 0.
pub fn icosphere(levels: usize) -> TriMesh {
    let t = (1.0 + 5f64.sqrt()) / 2.0;
    let mut p: Vec<[f64; 3]> = vec![
        [-1.0, t, 0.0],
        [1.0, t, 0.0],
        [-1.0, -t, 0.0],
        [1.0, -t, 0.0],
        [0.0, -1.0, t],
        [0.0, 1.0, t],
        [0.0, -1.0, -t],
        [0.0, 1.0, -t],
        [t, 0.0, -1.0],
        [t, 0.0, 1.0],
        [-t, 0.0, -1.0],
        [-t, 0.0, 1.0],
    ];
    let mut f: Vec<[u32; 3]> = vec![
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    for _ in 0..levels {
        let mut mid: HashMap<(u32, u32), u32> = HashMap::new();
        let mut next = Vec::with_capacity(f.len() * 4);
        for &[a, b, c] in &f {
            let mut m = |i: u32, j: u32| {
                *mid.entry((i.min(j), i.max(j))).or_insert_with(|| {
                    let (x, y) = (p[i as usize], p[j as usize]);
                    p.push([
                        (x[0] + y[0]) / 2.0,
                        (x[1] + y[1]) / 2.0,
                        (x[2] + y[2]) / 2.0,
                    ]);
                    (p.len() - 1) as u32
                })
            };
            let (ab, bc, ca) = (m(a, b), m(b, c), m(c, a));
            next.extend([[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
        }
        f = next;
    }
    for q in &mut p {
        let l = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt();
        *q = q.map(|c| c / l);
    }
    TriMesh::new(p, f).unwrap()
}

/// Torus with radii `big` and `small`, `nu × nv` quads split in two,
/// outward oriented, closed, genus 1.
pub fn torus(big: f64, small: f64, nu: u32, nv: u32) -> TriMesh {
    let mut p = Vec::new();
    for i in 0..nu {
        let u = i as f64 / nu as f64 * std::f64::consts::TAU;
        for j in 0..nv {
            let v = j as f64 / nv as f64 * std::f64::consts::TAU;
            let r = big + small * v.cos();
            p.push([r * u.cos(), r * u.sin(), small * v.sin()]);
        }
    }
    let id = |i: u32, j: u32| (i % nu) * nv + (j % nv);
    let mut f = Vec::new();
    for i in 0..nu {
        for j in 0..nv {
            let (a, b, c, d) = (id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1));
            f.push([a, b, c]);
            f.push([a, c, d]);
        }
    }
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
