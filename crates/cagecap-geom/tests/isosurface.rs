use cagecap_geom::geometry::signed_volume;
use cagecap_geom::isosurface::{ScalarGrid, extract_isosurface};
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
