use cagecap_geom::geometry::signed_volume;
use cagecap_geom::isosurface::{ScalarGrid, extract_boundary, extract_isosurface};
use proptest::prelude::*;
use std::collections::HashMap;

/// Every directed edge appears once and its reverse once: closed,
/// edge-manifold and consistently oriented.
fn assert_closed_oriented(m: &cagecap_geom::TriMesh) {
    let mut count: HashMap<(u32, u32), i32> = HashMap::new();
    for t in m.triangles() {
        for e in 0..3 {
            *count.entry((t[e], t[(e + 1) % 3])).or_default() += 1;
        }
    }
    for (&(a, b), &c) in &count {
        assert_eq!(c, 1, "directed edge {a}->{b} used {c} times");
        assert_eq!(count.get(&(b, a)), Some(&1), "edge {a}->{b} has no twin");
    }
    // Vertex-manifold: the faces around each vertex form a single fan.
    let mut next: HashMap<u32, HashMap<u32, u32>> = HashMap::new();
    for t in m.triangles() {
        for e in 0..3 {
            next.entry(t[e])
                .or_default()
                .insert(t[(e + 1) % 3], t[(e + 2) % 3]);
        }
    }
    for (v, ring) in &next {
        let start = *ring.keys().next().unwrap();
        let (mut cur, mut n) = (start, 0);
        loop {
            cur = ring[&cur];
            n += 1;
            if cur == start {
                break;
            }
            assert!(n <= ring.len(), "vertex {v} fan does not close");
        }
        assert_eq!(n, ring.len(), "vertex {v} has more than one fan");
    }
}

#[test]
fn sphere_is_closed_outward_and_accurate() {
    let r = 0.8;
    let h = 0.05;
    let g = ScalarGrid::from_fn([-1.0; 3], h, [41; 3], |p| {
        (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() - r
    });
    let m = extract_isosurface(&g, 0.0).unwrap();
    assert_closed_oriented(&m);
    let exact = 4.0 / 3.0 * std::f64::consts::PI * r * r * r;
    let vol = signed_volume(&m);
    assert!(
        (vol - exact).abs() / exact < 0.02,
        "volume {vol} vs {exact}"
    );
    for p in m.positions() {
        let d = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
        assert!((d - r).abs() < h, "vertex off the sphere by {}", d - r);
    }
}

#[test]
fn torus_has_one_handle() {
    let g = ScalarGrid::from_fn([-1.2, -1.2, -0.6], 0.04, [61, 61, 31], |p| {
        let q = (p[0] * p[0] + p[1] * p[1]).sqrt() - 0.8;
        (q * q + p[2] * p[2]).sqrt() - 0.3
    });
    let m = extract_isosurface(&g, 0.0).unwrap();
    assert_closed_oriented(&m);
    let mut edges = std::collections::HashSet::new();
    for t in m.triangles() {
        for e in 0..3 {
            let (a, b) = (t[e], t[(e + 1) % 3]);
            edges.insert((a.min(b), a.max(b)));
        }
    }
    let chi = m.vertex_count() as i64 - edges.len() as i64 + m.face_count() as i64;
    assert_eq!(chi, 0, "a torus has Euler characteristic 0");
    assert!(signed_volume(&m) > 0.0);
}

#[test]
fn empty_and_invalid_grids() {
    let g = ScalarGrid::from_fn([0.0; 3], 1.0, [3; 3], |_| 1.0);
    assert_eq!(extract_isosurface(&g, 0.0).unwrap().face_count(), 0);
    let mut bad = g.clone();
    bad.values.pop();
    assert!(extract_isosurface(&bad, 0.0).is_err());
    let mut nan = g.clone();
    nan.values[4] = f64::NAN;
    assert!(extract_isosurface(&nan, 0.0).is_err());
    let flat = ScalarGrid {
        dims: [1, 3, 3],
        values: vec![0.0; 9],
        ..g
    };
    assert!(extract_isosurface(&flat, 0.0).is_err());
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]
    /// Any field (random values, exact ties with the level included) whose
    /// border is outside gives a closed, oriented 2-manifold.
    #[test]
    fn random_fields_are_watertight(seed in any::<u64>(), n in 3usize..9) {
        let mut s = seed | 1;
        let mut rnd = move || { s ^= s << 13; s ^= s >> 7; s ^= s << 17; s };
        let dims = [n, n + 1, n + 2];
        let mut values = Vec::new();
        for k in 0..dims[2] { for j in 0..dims[1] { for i in 0..dims[0] {
            let border = i == 0 || j == 0 || k == 0 || i == dims[0] - 1 || j == dims[1] - 1 || k == dims[2] - 1;
            values.push(if border { 1.0 } else { (rnd() % 5) as f64 - 2.0 });
        }}}
        let g = ScalarGrid { origin: [0.0; 3], spacing: 1.0, dims, values };
        let m = extract_isosurface(&g, 0.0).unwrap();
        assert_closed_oriented(&m);
        if m.face_count() > 0 { prop_assert!(signed_volume(&m) > 0.0); }
    }
}

/// Reference marching tetrahedra, one tetrahedron at a time: every
/// triangle as its three crossing points (interpolated on the tet edges),
/// oriented so its normal points from the inside corners to the outside
/// ones.
fn reference_triangles(g: &ScalarGrid, iso: f64) -> Vec<[[f64; 3]; 3]> {
    const TETS: [[usize; 4]; 6] = [
        [0, 1, 3, 7],
        [0, 1, 5, 7],
        [0, 2, 3, 7],
        [0, 2, 6, 7],
        [0, 4, 5, 7],
        [0, 4, 6, 7],
    ];
    let [nx, ny, nz] = g.dims;
    let mut out = Vec::new();
    for k in 0..nz - 1 {
        for j in 0..ny - 1 {
            for i in 0..nx - 1 {
                let node = |c: usize| [i + (c & 1), j + (c >> 1 & 1), k + (c >> 2 & 1)];
                for tet in TETS {
                    let n = tet.map(node);
                    let v = n.map(|q| g.values[g.index(q[0], q[1], q[2])]);
                    let p = n.map(|q| g.node(q[0], q[1], q[2]));
                    let ins: Vec<usize> = (0..4).filter(|&m| v[m] < iso).collect();
                    let outs: Vec<usize> = (0..4).filter(|&m| v[m] >= iso).collect();
                    let cross = |a: usize, b: usize| {
                        let t = ((iso - v[a]) / (v[b] - v[a])).clamp(1e-9, 1.0 - 1e-9);
                        [0, 1, 2].map(|c| p[a][c] + t * (p[b][c] - p[a][c]))
                    };
                    let polys: Vec<Vec<[f64; 3]>> = match ins.len() {
                        1 => vec![outs.iter().map(|&o| cross(ins[0], o)).collect()],
                        3 => vec![ins.iter().map(|&m| cross(m, outs[0])).collect()],
                        2 => {
                            let q = [
                                cross(ins[0], outs[0]),
                                cross(ins[0], outs[1]),
                                cross(ins[1], outs[1]),
                                cross(ins[1], outs[0]),
                            ];
                            vec![vec![q[0], q[1], q[2]], vec![q[0], q[2], q[3]]]
                        }
                        _ => vec![],
                    };
                    let mean = |s: &[usize]| {
                        [0, 1, 2].map(|c| s.iter().map(|&m| p[m][c]).sum::<f64>() / s.len() as f64)
                    };
                    if polys.is_empty() {
                        continue;
                    }
                    let (mi, mo) = (mean(&ins), mean(&outs));
                    let dir = [0, 1, 2].map(|c| mo[c] - mi[c]);
                    for t in polys {
                        let mut t = [t[0], t[1], t[2]];
                        let (u, w) = (
                            [0, 1, 2].map(|c| t[1][c] - t[0][c]),
                            [0, 1, 2].map(|c| t[2][c] - t[0][c]),
                        );
                        let nrm = [
                            u[1] * w[2] - u[2] * w[1],
                            u[2] * w[0] - u[0] * w[2],
                            u[0] * w[1] - u[1] * w[0],
                        ];
                        if nrm[0] * dir[0] + nrm[1] * dir[1] + nrm[2] * dir[2] < 0.0 {
                            t.swap(1, 2);
                        }
                        out.push(t);
                    }
                }
            }
        }
    }
    out
}

/// Triangles as integer position triples (positions on a fine lattice),
/// each rotated to start at its smallest corner (orientation kept), sorted.
fn canonical(tris: impl Iterator<Item = [[f64; 3]; 3]>) -> Vec<[[i64; 3]; 3]> {
    let mut v: Vec<[[i64; 3]; 3]> = tris
        .map(|t| {
            let k = t.map(|p| p.map(|x| (x * 1e6).round() as i64));
            let m = (0..3).min_by_key(|&i| k[i]).unwrap();
            [k[m], k[(m + 1) % 3], k[(m + 2) % 3]]
        })
        .collect();
    v.sort();
    v
}

#[test]
fn bit_packed_extraction_matches_the_per_tetrahedron_reference() {
    let mut s = 12345u64;
    let mut rnd = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        s
    };
    // Rows longer than a 64-bit word, and border nodes inside too.
    for dims in [[9usize, 8, 7], [70, 5, 4], [5, 66, 3], [130, 3, 3]] {
        let [nx, ny, nz] = dims;
        let values: Vec<f64> = (0..nx * ny * nz)
            .map(|_| (rnd() % 7) as f64 * 0.5 - 1.25)
            .collect();
        let g = ScalarGrid {
            origin: [0.5, -1.0, 2.0],
            spacing: 0.25,
            dims,
            values,
        };
        let m = extract_isosurface(&g, 0.0).unwrap();
        let ours = canonical(
            m.triangles()
                .iter()
                .map(|t| t.map(|v| m.positions()[v as usize])),
        );
        assert_eq!(
            ours,
            canonical(reference_triangles(&g, 0.0).into_iter()),
            "{dims:?}"
        );
        // The indicator's boundary: the same triangles at edge midpoints.
        let inside: Vec<bool> = g.values.iter().map(|&v| v < 0.0).collect();
        let b = extract_boundary(g.origin, g.spacing, dims, &inside).unwrap();
        let ind = ScalarGrid {
            values: inside.iter().map(|&i| if i { -0.5 } else { 0.5 }).collect(),
            ..g.clone()
        };
        assert_eq!(
            canonical(
                b.triangles()
                    .iter()
                    .map(|t| t.map(|v| b.positions()[v as usize]))
            ),
            canonical(reference_triangles(&ind, 0.0).into_iter()),
            "{dims:?}"
        );
        // Each vertex is one lattice edge's crossing: no duplicates.
        let mut keys: Vec<[i64; 3]> = b
            .positions()
            .iter()
            .map(|p| p.map(|x| (x * 1e6).round() as i64))
            .collect();
        keys.sort();
        keys.dedup();
        assert_eq!(keys.len(), b.vertex_count());
    }
    assert!(extract_boundary([0.0; 3], 1.0, [3, 3, 3], &[false; 26]).is_err());
    assert!(extract_boundary([0.0; 3], 0.0, [3, 3, 3], &[false; 27]).is_err());
    let none = extract_boundary([0.0; 3], 1.0, [3, 3, 3], &[false; 27]).unwrap();
    assert_eq!(none.face_count(), 0);
}
