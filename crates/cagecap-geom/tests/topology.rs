//! Topology: invariants on generated shapes, and trimesh as oracle on the
//! real crane and horse frames.

mod topology_shapes;

use cagecap_geom::TriMesh;
use cagecap_geom::topology::Topology;
use cagecap_testkit::{json, mesh_json};
use topology_shapes::{grid, icosphere, slivers, torus};

fn check_invariants(mesh: &TriMesh, t: &Topology) {
    let edges = t.edges();
    assert!(
        edges.windows(2).all(|w| w[0] < w[1]),
        "edges sorted and unique"
    );
    assert!(edges.iter().all(|&[a, b]| a < b));
    let mut degree_sum = 0;
    for v in 0..mesh.vertex_count() {
        let ring = t.vertex_neighbors(v);
        assert!(
            ring.windows(2).all(|w| w[0] < w[1]),
            "one-ring of {v} sorted"
        );
        degree_sum += ring.len();
        for (&u, &e) in ring.iter().zip(t.vertex_neighbor_edges(v)) {
            let [a, b] = edges[e as usize];
            assert_eq!([a, b], [u.min(v as u32), u.max(v as u32)]);
            assert!(t.vertex_neighbors(u as usize).contains(&(v as u32)));
        }
    }
    assert_eq!(degree_sum, 2 * edges.len());
    for (f, tri) in mesh.triangles().iter().enumerate() {
        let fe = t.face_edges(f);
        for i in 0..3 {
            let (a, b) = (tri[(i + 1) % 3], tri[(i + 2) % 3]);
            assert_eq!(edges[fe[i] as usize], [a.min(b), a.max(b)]);
            assert!(t.edge_faces(fe[i] as usize).contains(&(f as u32)));
        }
    }
    let incidences: usize = (0..t.edge_count()).map(|e| t.edge_faces(e).len()).sum();
    assert_eq!(incidences, 3 * mesh.face_count());
}

#[test]
fn icosphere_is_a_closed_sphere() {
    let m = icosphere(3);
    let t = Topology::new(&m);
    check_invariants(&m, &t);
    assert_eq!(m.face_count(), 20 * 64);
    assert_eq!(t.edge_count(), 30 * 64);
    assert!(t.is_closed() && t.is_manifold() && t.is_oriented());
    assert!(t.boundary_edges().is_empty());
    assert_eq!(t.euler_characteristic(), 2);
    assert_eq!(t.genus(), Some(0));
    assert_eq!(t.component_count(), 1);
}

#[test]
fn torus_has_genus_one() {
    let m = torus(2.0, 0.5, 24, 12);
    let t = Topology::new(&m);
    check_invariants(&m, &t);
    assert!(t.is_closed() && t.is_manifold() && t.is_oriented());
    assert_eq!(t.euler_characteristic(), 0);
    assert_eq!(t.genus(), Some(1));
}

#[test]
fn two_components_add_their_genera() {
    // A sphere and a torus side by side: χ = 2 + 0, c = 2, genus 0 + 1.
    let s = icosphere(1);
    let tor = torus(2.0, 0.5, 16, 8);
    let (mut p, mut f) = s.into_parts();
    let off = p.len() as u32;
    let (tp, tf) = tor.into_parts();
    p.extend(tp.into_iter().map(|q| [q[0] + 10.0, q[1], q[2]]));
    f.extend(tf.into_iter().map(|t| t.map(|i| i + off)));
    let m = TriMesh::new(p, f).unwrap();
    let t = Topology::new(&m);
    assert_eq!(t.component_count(), 2);
    assert_eq!(t.euler_characteristic(), 2);
    assert_eq!(t.genus(), Some(1));
    let c = t.components();
    assert!(c[..off as usize].iter().all(|&x| x == 0));
    assert!(c[off as usize..].iter().all(|&x| x == 1));
}

#[test]
fn open_grid_has_a_boundary_and_no_genus() {
    let m = grid(5, 4);
    let t = Topology::new(&m);
    check_invariants(&m, &t);
    assert!(!t.is_closed());
    assert!(t.is_manifold() && t.is_oriented());
    assert_eq!(t.boundary_edges().len(), 2 * (5 + 4));
    assert_eq!(t.euler_characteristic(), 1);
    assert_eq!(t.genus(), None);
    // Interior vertex (1,1) of a 6-wide row layout: neighbours sorted.
    assert_eq!(t.vertex_neighbors(7), &[0, 1, 6, 8, 13, 14]);
}

#[test]
fn empty_and_faceless_meshes() {
    let t = Topology::new(&TriMesh::default());
    assert!(!t.is_closed());
    assert_eq!(t.component_count(), 0);
    assert_eq!(t.genus(), None);
    let pts = TriMesh::new(vec![[0.0; 3], [1.0; 3]], vec![]).unwrap();
    let t = Topology::new(&pts);
    assert_eq!(t.component_count(), 2);
    assert_eq!(t.euler_characteristic(), 0);
}

#[test]
fn degenerate_faces_do_not_break_the_build() {
    let p = vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]];
    let m = TriMesh::new(p, vec![[0, 1, 2], [1, 1, 3], [2, 2, 2], [1, 3, 2]]).unwrap();
    let t = Topology::new(&m);
    assert_eq!(t.edges(), &[[0, 1], [0, 2], [1, 2], [1, 3], [2, 3]]);
    assert_eq!(t.edge_faces(3), &[1, 3]);
    assert_eq!(t.face_edges(2), [u32::MAX; 3]);
}

/// trimesh's view of a mesh (loaded with `process=False`, as is).
fn trimesh_topology(mesh: &TriMesh) -> Option<cagecap_testkit::Value> {
    let oracle = cagecap_testkit::oracle()?;
    let script = r#"
import trimesh
m = trimesh.Trimesh(np.array(data["V"]), np.array(data["F"]), process=False)
e = m.edges_unique
e = e[np.lexsort((e[:, 1], e[:, 0]))]
out({"euler": m.euler_number, "watertight": bool(m.is_watertight),
     "winding": bool(m.is_winding_consistent), "bodies": int(m.body_count),
     "edges": e.tolist()})
"#;
    Some(oracle.run(script, &mesh_json(mesh.positions(), mesh.triangles())))
}

fn compare_with_trimesh(mesh: &TriMesh) {
    let t = Topology::new(mesh);
    check_invariants(mesh, &t);
    let Some(o) = trimesh_topology(mesh) else {
        return;
    };
    assert_eq!(o["euler"], json!(t.euler_characteristic()));
    assert_eq!(o["watertight"], json!(t.is_closed()));
    assert_eq!(o["winding"], json!(t.is_oriented()));
    assert_eq!(o["bodies"], json!(t.component_count()));
    assert_eq!(o["edges"], json!(t.edges()));
}

#[test]
fn generated_shapes_match_trimesh() {
    for m in [icosphere(2), torus(2.0, 0.5, 24, 12), grid(5, 4), slivers()] {
        compare_with_trimesh(&m);
    }
}

#[test]
fn crane_frame_0_matches_trimesh() {
    let Some(path) = cagecap_testkit::dataset_frame("crane", 0) else {
        return;
    };
    let m = cagecap_geom::io::read_mesh(&path).unwrap();
    compare_with_trimesh(&m);
}

#[test]
fn horse_frame_1_matches_trimesh() {
    let Some(path) = cagecap_testkit::dataset_frame("horse-gallop", 1) else {
        return;
    };
    let m = cagecap_geom::io::read_mesh(&path).unwrap();
    compare_with_trimesh(&m);
}
