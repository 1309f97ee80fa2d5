//! Geometry: areas, volume and normals against trimesh and libigl; the
//! edge-length deviation against closed forms and numpy.

mod topology_shapes;

use cagecap_geom::TriMesh;
use cagecap_geom::geometry::{
    EdgeLengthDeviation, bounding_box_diagonal, edge_lengths, face_areas, face_normals,
    signed_volume, surface_area, vertex_normals,
};
use cagecap_geom::topology::Topology;
use cagecap_testkit::{Value, json, mesh_json};
use topology_shapes::{grid, icosphere, slivers, torus};

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1e-300)
}

fn as_vec3s(v: &Value) -> Vec<[f64; 3]> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|r| {
            let r = r.as_array().unwrap();
            [0, 1, 2].map(|i| r[i].as_f64().unwrap())
        })
        .collect()
}

fn max_diff(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .flat_map(|(x, y)| (0..3).map(move |i| (x[i] - y[i]).abs()))
        .fold(0.0, f64::max)
}

#[test]
fn closed_form_shapes() {
    // Unit cube from 12 triangles, outward oriented.
    let p = vec![
        [0., 0., 0.],
        [1., 0., 0.],
        [1., 1., 0.],
        [0., 1., 0.],
        [0., 0., 1.],
        [1., 0., 1.],
        [1., 1., 1.],
        [0., 1., 1.],
    ];
    let f = vec![
        [0, 2, 1],
        [0, 3, 2],
        [4, 5, 6],
        [4, 6, 7],
        [0, 1, 5],
        [0, 5, 4],
        [1, 2, 6],
        [1, 6, 5],
        [2, 3, 7],
        [2, 7, 6],
        [3, 0, 4],
        [3, 4, 7],
    ];
    let cube = TriMesh::new(p, f).unwrap();
    assert!(rel(surface_area(&cube), 6.0) < 1e-15);
    assert!(rel(signed_volume(&cube), 1.0) < 1e-15);
    assert!(rel(bounding_box_diagonal(cube.positions()), 3f64.sqrt()) < 1e-15);
    let n = vertex_normals(&cube);
    let s = 1.0 / 3f64.sqrt();
    assert!(max_diff(&n[..1], &[[-s, -s, -s]]) < 1e-15, "{:?}", n[0]);
    assert_eq!(face_normals(&cube)[0], [0.0, 0.0, -1.0]);
    // A fine icosphere approaches the unit sphere.
    let sphere = icosphere(4);
    assert!(rel(surface_area(&sphere), 4.0 * std::f64::consts::PI) < 2e-3);
    assert!(rel(signed_volume(&sphere), 4.0 / 3.0 * std::f64::consts::PI) < 4e-3);
    for (q, n) in sphere.positions().iter().zip(vertex_normals(&sphere)) {
        assert!(max_diff(&[*q], &[n]) < 1e-2);
    }
}

#[test]
fn degenerate_triangles_give_no_nan() {
    let p = vec![[0.0; 3], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
    let m = TriMesh::new(p, vec![[0, 1, 2], [0, 0, 3], [0, 1, 3]]).unwrap();
    assert_eq!(face_areas(&m)[..2], [0.0, 0.0]);
    assert_eq!(face_normals(&m)[..2], [[0.0; 3], [0.0; 3]]);
    let n = vertex_normals(&m);
    assert!(n.iter().flatten().all(|c| c.is_finite()));
    assert_eq!(n[2], [0.0; 3], "vertex only on a degenerate face");
    assert_eq!(n[0], [0.0, 0.0, 1.0]);
}

/// Oracle: trimesh area, volume, face and vertex normals, and libigl's
/// angle-weighted vertex normals.
fn compare_with_oracle(mesh: &TriMesh) {
    let Some(oracle) = cagecap_testkit::oracle() else {
        return;
    };
    let script = r#"
import trimesh, igl
V = np.array(data["V"], dtype=np.float64); F = np.array(data["F"], dtype=np.int64)
m = trimesh.Trimesh(V, F, process=False)
out({"area": m.area, "volume": m.volume, "fn": m.face_normals, "vn": m.vertex_normals,
     "igl_vn": igl.per_vertex_normals(V, F, igl.PER_VERTEX_NORMALS_WEIGHTING_TYPE_ANGLE)})
"#;
    let o = oracle.run(script, &mesh_json(mesh.positions(), mesh.triangles()));
    let area = surface_area(mesh);
    assert!(
        rel(area, o["area"].as_f64().unwrap()) < 1e-9,
        "area {area} vs {}",
        o["area"]
    );
    let vol = signed_volume(mesh);
    let ovol = o["volume"].as_f64().unwrap();
    // trimesh's volume is meaningful (and compared) only for closed meshes.
    if Topology::new(mesh).is_closed() {
        assert!(rel(vol, ovol) < 1e-9, "volume {vol} vs {ovol}");
    }
    // Unit vectors: absolute tolerance.
    let d = max_diff(&face_normals(mesh), &as_vec3s(&o["fn"]));
    assert!(d < 1e-9, "face normals differ by {d}");
    let ours = vertex_normals(mesh);
    let d = max_diff(&ours, &as_vec3s(&o["igl_vn"]));
    assert!(d < 1e-9, "vertex normals differ from igl ANGLE by {d}");
    let d = max_diff(&ours, &as_vec3s(&o["vn"]));
    assert!(d < 1e-9, "vertex normals differ from trimesh by {d}");
}

#[test]
fn generated_shapes_match_oracle() {
    for m in [icosphere(3), torus(2.0, 0.5, 24, 12), grid(5, 4), slivers()] {
        compare_with_oracle(&m);
    }
}

#[test]
fn crane_frame_0_matches_oracle() {
    let Some(path) = cagecap_testkit::dataset_frame("crane", 0) else {
        return;
    };
    compare_with_oracle(&cagecap_geom::io::read_mesh(&path).unwrap());
}

#[test]
fn horse_frame_1_matches_oracle() {
    let Some(path) = cagecap_testkit::dataset_frame("horse-gallop", 1) else {
        return;
    };
    compare_with_oracle(&cagecap_geom::io::read_mesh(&path).unwrap());
}

#[test]
fn deviation_of_rigid_and_scaled_motions() {
    let m = torus(2.0, 0.5, 16, 8);
    let t = Topology::new(&m);
    // Rigid motion (rotation + translation): every edge keeps its length.
    let mut rigid = EdgeLengthDeviation::new(&t);
    for k in 0..5 {
        let a = 0.3 * k as f64;
        let (c, s) = (a.cos(), a.sin());
        let frame: Vec<[f64; 3]> = m
            .positions()
            .iter()
            .map(|p| {
                [
                    c * p[0] - s * p[1] + k as f64,
                    s * p[0] + c * p[1],
                    p[2] - 1.0,
                ]
            })
            .collect();
        rigid.add_frame(&frame).unwrap();
    }
    let (e, v) = rigid.finish();
    assert_eq!(e.len(), t.edge_count());
    assert!(e.iter().chain(&v).all(|&d| d.abs() < 1e-12));
    // Uniform scaling by s_t: every edge has deviation std(s)/mean(s).
    let scales = [1.0, 1.5, 0.5, 2.0];
    let mut scaled = EdgeLengthDeviation::new(&t);
    for s in scales {
        let frame: Vec<[f64; 3]> = m.positions().iter().map(|p| p.map(|c| c * s)).collect();
        scaled.add_frame(&frame).unwrap();
    }
    let mean = scales.iter().sum::<f64>() / 4.0;
    let sd = (scales.iter().map(|s| (s - mean).powi(2)).sum::<f64>() / 4.0).sqrt();
    let (e, v) = scaled.finish();
    assert!(e.iter().chain(&v).all(|&d| rel(d, sd / mean) < 1e-12));
    // A wrong-sized frame is an error naming both sizes, not a panic.
    let err = scaled.add_frame(&[[0.0; 3]]).unwrap_err().to_string();
    assert!(
        err.contains("1 vertices") && err.contains(&m.vertex_count().to_string()),
        "{err}"
    );
    assert_eq!(scaled.frame_count(), 4);
}

#[test]
fn deviation_of_crane_frames_matches_numpy() {
    let Some(dir) = cagecap_testkit::dataset("crane") else {
        return;
    };
    let frames: Vec<TriMesh> = (0..4)
        .map(|i| {
            let p = cagecap_testkit::dataset_frame("crane", i * 40).unwrap();
            cagecap_geom::io::read_mesh(p).unwrap()
        })
        .collect();
    let t = Topology::new(&frames[0]);
    let mut acc = EdgeLengthDeviation::new(&t);
    for f in &frames {
        acc.add_frame(f.positions()).unwrap();
    }
    let (per_edge, per_vertex) = acc.finish();
    assert!(
        per_edge
            .iter()
            .chain(&per_vertex)
            .all(|d| d.is_finite() && *d >= 0.0)
    );
    // A capture of a moving body: not isometric, but close to it.
    let mean = per_edge.iter().sum::<f64>() / per_edge.len() as f64;
    assert!(
        mean > 0.0 && mean < 0.5,
        "mean deviation {mean} ({})",
        dir.display()
    );
    let Some(oracle) = cagecap_testkit::oracle() else {
        return;
    };
    let lengths: Vec<Vec<f64>> = frames
        .iter()
        .map(|f| edge_lengths(f.positions(), t.edges()))
        .collect();
    let script = r#"
import trimesh
L = []
for V in data["V"]:
    m = trimesh.Trimesh(np.array(V), np.array(data["F"]), process=False)
    e = m.edges_unique
    e = e[np.lexsort((e[:, 1], e[:, 0]))]
    L.append(np.linalg.norm(m.vertices[e[:, 1]] - m.vertices[e[:, 0]], axis=1))
L = np.array(L)
out({"dev": L.std(axis=0) / L.mean(axis=0), "len0": L[0]})
"#;
    let input = json!({
        "V": frames.iter().map(|f| f.positions()).collect::<Vec<_>>(),
        "F": frames[0].triangles(),
    });
    let o = oracle.run(script, &input);
    let dev = o["dev"].as_array().unwrap();
    let len0 = o["len0"].as_array().unwrap();
    assert_eq!(dev.len(), per_edge.len());
    for e in 0..per_edge.len() {
        let (d, l) = (dev[e].as_f64().unwrap(), len0[e].as_f64().unwrap());
        assert!(
            (per_edge[e] - d).abs() <= 1e-9 * d.max(1e-6),
            "edge {e}: {} vs {d}",
            per_edge[e]
        );
        assert!(rel(lengths[0][e], l) < 1e-12);
    }
    // Per vertex: the mean over incident edges.
    for v in [0usize, 17, 5000, 10001] {
        let es = t.vertex_neighbor_edges(v);
        let m = es.iter().map(|&e| per_edge[e as usize]).sum::<f64>() / es.len() as f64;
        assert!(rel(per_vertex[v], m) < 1e-12);
    }
}
