//! Automatic cages on the real meshes (crane frame 0, horse-gallop frame 1 (0001.obj))
//! and on generated shapes: closed, manifold, outward, no self-intersection,
//! every template vertex inside (our winding number, and trimesh's
//! `contains` under the oracle), vertex count within 15% of the target.

use cagecap_cage::{AutocageOptions, automatic_cage, self_intersections, winding_number};
use cagecap_geom::{TriMesh, io};

fn check(name: &str, template: &TriMesh, n: usize) -> (TriMesh, f64) {
    let (cage, rep) = automatic_cage(template, &AutocageOptions::new(n))
        .unwrap_or_else(|e| panic!("{name} N={n}: {e}"));
    eprintln!("{name} N={n}: {rep:?}");
    let nv = cage.vertex_count() as f64;
    assert!(
        (nv - n as f64).abs() <= 0.15 * n as f64,
        "{name}: {nv} vertices for N={n}"
    );
    assert!(self_intersections(cage.positions(), cage.triangles()).is_empty());
    for (i, &p) in template.positions().iter().enumerate() {
        let w = winding_number(cage.positions(), cage.triangles(), p);
        assert!(w > 0.5, "{name}: vertex {i} outside (w={w})");
    }
    assert!(rep.encloses_all && rep.min_margin > 0.0 && rep.self_intersections == 0);
    // No sliver or near-zero face (spiky MVC/Green weights, ill-conditioned
    // cage Laplacian). Crane's 141-vertex cage used to keep a face of
    // 1.4e-12·diag² at 0.014° (three isosurface vertices within 5 µm around a
    // grid node valued at the offset level); the offset field now keeps its
    // values off the level, and every cage meets the same bound.
    let (min_area, min_angle) = face_quality(cage.positions(), cage.triangles());
    let d2 = rep.diagonal * rep.diagonal;
    eprintln!(
        "{name} N={n}: min face area {:.2e}·diag², min angle {min_angle:.3}°",
        min_area / d2
    );
    assert!(min_area > 1e-7 * d2, "{name} N={n}: face area {min_area:e}");
    assert!(min_angle > 0.25, "{name} N={n}: angle {min_angle}°");
    (cage.into_mesh(), rep.volume_ratio)
}

/// Smallest face area and smallest corner angle (degrees) of a mesh.
fn face_quality(p: &[[f64; 3]], t: &[[u32; 3]]) -> (f64, f64) {
    let sub = |a: [f64; 3], b: [f64; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let cross = |a: [f64; 3], b: [f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let (mut area, mut angle) = (f64::INFINITY, f64::INFINITY);
    for f in t {
        let c = f.map(|i| p[i as usize]);
        let n = cross(sub(c[1], c[0]), sub(c[2], c[0]));
        area = area.min(0.5 * dot(n, n).sqrt());
        for k in 0..3 {
            let (u, v) = (sub(c[(k + 1) % 3], c[k]), sub(c[(k + 2) % 3], c[k]));
            let s = cross(u, v);
            angle = angle.min(dot(s, s).sqrt().atan2(dot(u, v)).to_degrees());
        }
    }
    (area, angle)
}

fn oracle_contains(cage: &TriMesh, points: &[[f64; 3]]) {
    let Some(o) = cagecap_testkit::oracle() else {
        return;
    };
    let v = o.run(
        "import trimesh\nm = trimesh.Trimesh(vertices=np.array(data['V']), faces=np.array(data['F']), process=False)\n\
out({'watertight': bool(m.is_watertight), 'winding': bool(m.is_winding_consistent), 'volume': float(m.volume), 'inside': int(m.contains(np.array(data['P'])).sum())})",
        &cagecap_testkit::json!({"V": cage.positions(), "F": cage.triangles(), "P": points}),
    );
    assert_eq!(v["watertight"], true, "{v}");
    assert_eq!(v["winding"], true, "{v}");
    assert!(v["volume"].as_f64().unwrap() > 0.0, "{v}");
    assert_eq!(v["inside"].as_u64().unwrap() as usize, points.len(), "{v}");
}

#[test]
fn crane_frame_0() {
    real_mesh("crane", 0);
}

#[test]
fn horse_gallop_frame_1() {
    real_mesh("horse-gallop", 0);
}

fn real_mesh(name: &str, frame: usize) {
    {
        let Some(path) = cagecap_testkit::dataset_frame(name, frame) else {
            return;
        };
        let mesh = io::read_mesh(&path).unwrap();
        for n in [40, 80, 141] {
            let (cage, ratio) = check(name, &mesh, n);
            if n == 141 {
                assert!(ratio < 2.5, "{name}: volume ratio {ratio}");
            }
            oracle_contains(&cage, mesh.positions());
        }
    }
}

/// Generated shapes: a genus-1 torus (the hole must stay open) and two
/// separate spheres (two components, one cage around both), at N = 40 and
/// 80; the same checks as the real meshes.
#[test]
fn generated_shapes() {
    use cagecap_testkit::shapes::{icosphere, torus};
    let (tp, tf) = torus(1.0, 0.3, 48, 16);
    let torus = TriMesh::new(tp, tf).unwrap();
    let (mut sp, mut sf) = icosphere(3, 0.5);
    let (p2, f2) = icosphere(3, 0.5);
    let off = sp.len() as u32;
    sp.extend(p2.iter().map(|p| [p[0] + 1.6, p[1], p[2]]));
    sf.extend(f2.iter().map(|t| t.map(|i| i + off)));
    let spheres = TriMesh::new(sp, sf).unwrap();
    for (name, mesh) in [("torus", &torus), ("two spheres", &spheres)] {
        for n in [40, 80] {
            let (cage, _) = check(name, mesh, n);
            oracle_contains(&cage, mesh.positions());
        }
    }
}
