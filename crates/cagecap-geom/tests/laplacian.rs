//! Laplacians: libigl `cotmatrix` / `massmatrix` as oracle on real and
//! generated meshes, and row-sum / symmetry properties on random meshes.

mod topology_shapes;

use cagecap_geom::TriMesh;
use cagecap_geom::geometry::surface_area;
use cagecap_geom::laplacian::{
    SparseMatrix, cotangent_laplacian, cotangent_laplacian_with, diagonal_matrix, mass_matrix,
    normalized_uniform_laplacian, uniform_laplacian,
};
use cagecap_geom::topology::Topology;
use cagecap_testkit::{Value, mesh_json};
use proptest::prelude::*;
use std::collections::HashMap;
use topology_shapes::{grid, icosphere, slivers, torus};

fn entries(m: &SparseMatrix) -> HashMap<(usize, usize), f64> {
    m.triplet_iter().map(|t| ((t.row, t.col), *t.val)).collect()
}

/// Row sums relative to the largest magnitude in the row.
fn max_relative_row_sum(m: &SparseMatrix) -> f64 {
    let n = m.nrows();
    let mut sum = vec![0.0f64; n];
    let mut big = vec![0.0f64; n];
    for t in m.triplet_iter() {
        sum[t.row] += *t.val;
        big[t.row] = big[t.row].max(t.val.abs());
    }
    sum.iter()
        .zip(&big)
        .map(|(s, b)| if *b > 0.0 { s.abs() / b } else { s.abs() })
        .fold(0.0, f64::max)
}

fn asymmetry(m: &SparseMatrix) -> f64 {
    let e = entries(m);
    e.iter()
        .map(|(&(i, j), &v)| (v - e.get(&(j, i)).copied().unwrap_or(0.0)).abs())
        .fold(0.0, f64::max)
}

/// Entrywise comparison to an oracle's COO triplets: every entry within
/// `|ours − libigl| ≤ 1e-9 |libigl| + 1e-14 × (largest |entry| of its row)`:
/// relative, plus an absolute floor of a few rounding errors for entries
/// whose terms cancel to ~0 (e.g. two angles summing to π).
fn assert_matches(ours: &SparseMatrix, coo: &Value, what: &str) {
    let get = |k: &str| coo[k].as_array().unwrap().clone();
    let (i, j, v) = (get("i"), get("j"), get("v"));
    let mut theirs: HashMap<(usize, usize), f64> = HashMap::new();
    for k in 0..v.len() {
        let key = (
            i[k].as_u64().unwrap() as usize,
            j[k].as_u64().unwrap() as usize,
        );
        *theirs.entry(key).or_default() += v[k].as_f64().unwrap();
    }
    let ours = entries(ours);
    let mut row_max = vec![0.0f64; coo["n"].as_u64().unwrap() as usize];
    for (&(r, _), &x) in &theirs {
        row_max[r] = row_max[r].max(x.abs());
    }
    let mut keys: Vec<_> = ours.keys().chain(theirs.keys()).copied().collect();
    keys.sort_unstable();
    keys.dedup();
    let mut worst = 0.0f64;
    for key in keys {
        let a = ours.get(&key).copied().unwrap_or(0.0);
        let b = theirs.get(&key).copied().unwrap_or(0.0);
        assert!(a.is_finite(), "{what}: entry {key:?} is {a}");
        let allowed = 1e-9 * b.abs() + 1e-14 * row_max[key.0];
        assert!(
            (a - b).abs() <= allowed,
            "{what}: entry {key:?}: ours {a}, libigl {b}"
        );
        if b.abs() > 1e-6 * row_max[key.0] {
            worst = worst.max((a - b).abs() / b.abs());
        }
    }
    eprintln!("{what}: worst relative difference {worst:.2e} (entries above 1e-6 × row max)");
}

/// Same pattern and the same bits in every value.
fn assert_identical(a: &SparseMatrix, b: &SparseMatrix, what: &str) {
    assert_eq!(a.nrows(), b.nrows(), "{what}: rows");
    assert_eq!(a.col_ptr(), b.col_ptr(), "{what}: column pointers");
    assert_eq!(a.row_idx(), b.row_idx(), "{what}: row indices");
    let bits = |m: &SparseMatrix| m.val().iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    assert!(bits(a) == bits(b), "{what}: values differ");
}

/// `cotangent_laplacian` gives, bit for bit, the matrix of the
/// topology-based path, with 1, 2, 3 and 5 threads.
fn assert_same_as_topology_path(mesh: &TriMesh, name: &str) {
    let reference = cotangent_laplacian_with(&Topology::new(mesh), mesh.positions()).unwrap();
    for threads in [1, 2, 3, 5] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let l = pool.install(|| cotangent_laplacian(mesh));
        assert_identical(&l, &reference, &format!("{name}, {threads} threads"));
    }
}

fn compare_with_libigl(mesh: &TriMesh, name: &str) {
    assert_same_as_topology_path(mesh, name);
    let l = cotangent_laplacian(mesh);
    let mass = mass_matrix(mesh);
    assert!(max_relative_row_sum(&l) < 1e-12, "{name}: row sums");
    assert!(asymmetry(&l) == 0.0, "{name}: symmetric by construction");
    let area: f64 = mass.iter().sum();
    assert!(
        (area - surface_area(mesh)).abs() <= 1e-12 * area,
        "{name}: Σ mass = area"
    );
    let Some(oracle) = cagecap_testkit::oracle() else {
        return;
    };
    let script = r#"
import igl
V = np.array(data["V"], dtype=np.float64); F = np.array(data["F"], dtype=np.int64)
def coo(A):
    A = A.tocoo()
    return {"i": A.row, "j": A.col, "v": A.data, "n": A.shape[0]}
out({"L": coo(igl.cotmatrix(V, F)), "M": coo(igl.massmatrix(V, F, igl.MASSMATRIX_TYPE_VORONOI))})
"#;
    let o = oracle.run(script, &mesh_json(mesh.positions(), mesh.triangles()));
    assert_matches(&l, &o["L"], &format!("{name} cotmatrix"));
    assert_matches(
        &diagonal_matrix(&mass),
        &o["M"],
        &format!("{name} massmatrix"),
    );
}

#[test]
fn generated_shapes_match_libigl() {
    compare_with_libigl(&icosphere(3), "icosphere");
    compare_with_libigl(&torus(2.0, 0.5, 24, 12), "torus");
    compare_with_libigl(&grid(5, 4), "grid");
    compare_with_libigl(&slivers(), "slivers");
}

#[test]
fn crane_frame_0_matches_libigl() {
    let Some(path) = cagecap_testkit::dataset_frame("crane", 0) else {
        return;
    };
    compare_with_libigl(&cagecap_geom::io::read_mesh(&path).unwrap(), "crane");
}

#[test]
fn horse_frame_1_matches_libigl() {
    let Some(path) = cagecap_testkit::dataset_frame("horse-gallop", 1) else {
        return;
    };
    compare_with_libigl(&cagecap_geom::io::read_mesh(&path).unwrap(), "horse");
}

#[test]
fn degenerate_triangles_give_finite_matrices() {
    // Collinear, repeated-index and coincident-vertex faces beside a good one.
    let p = vec![
        [0.0; 3],
        [1.0, 0.0, 0.0],
        [2.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0; 3],
    ];
    let m = TriMesh::new(p, vec![[0, 1, 2], [0, 0, 3], [0, 1, 3], [0, 4, 3]]).unwrap();
    assert_same_as_topology_path(&m, "degenerate");
    let l = cotangent_laplacian(&m);
    let mass = mass_matrix(&m);
    assert!(l.val().iter().chain(&mass).all(|v| v.is_finite()));
    // Only the right triangle [0,1,3] counts: cot 90° = 0, cot 45° = 1.
    let e = entries(&l);
    assert_eq!(e[&(1, 3)], 0.0);
    assert!((e[&(0, 1)] - 0.5).abs() < 1e-15 && (e[&(0, 3)] - 0.5).abs() < 1e-15);
    assert_eq!(e[&(1, 2)], 0.0);
    assert!((mass.iter().sum::<f64>() - 0.5).abs() < 1e-15);
}

#[test]
fn large_non_manifold_mesh_any_thread_count() {
    // 3 000 vertices (three column ranges from 3 threads on), 9 000 random
    // faces: sides in up to many faces, repeated and degenerate faces.
    let mut rng = cagecap_testkit::Lcg::new(0x9e37_79b9_7f4a_7c15);
    let mut next = move || rng.next_u64() >> 33;
    let n = 3000u64;
    let positions: Vec<[f64; 3]> = (0..n)
        .map(|_| [0, 1, 2].map(|_| (next() % 1000) as f64 / 997.0))
        .collect();
    let mut triangles = Vec::new();
    for f in 0..9000u64 {
        let a = next() % n;
        // Mostly local faces, so that sides repeat.
        let b = (a + 1 + next() % 7) % n;
        let c = if f % 97 == 0 {
            a
        } else {
            (a + 1 + next() % 9) % n
        };
        triangles.push([a, b, c].map(|i| i as u32));
        if f % 13 == 0 {
            triangles.push([b, c, a].map(|i| i as u32));
        }
    }
    let mesh = TriMesh::new(positions, triangles).unwrap();
    assert_same_as_topology_path(&mesh, "random 3000");
}

#[test]
fn uniform_laplacians_of_a_grid() {
    let m = grid(3, 3);
    let t = Topology::new(&m);
    let l = entries(&uniform_laplacian(&t));
    assert_eq!(l[&(5, 5)], 6.0);
    assert_eq!(l[&(5, 4)], -1.0);
    // Corner (0,0) has neighbours (1,0), (0,1) and (1,1) across the diagonal;
    // corner (3,0) only (2,0) and (3,1).
    assert_eq!(l[&(0, 0)], 3.0);
    assert_eq!(l[&(3, 3)], 2.0);
    let n = entries(&normalized_uniform_laplacian(&t));
    assert_eq!(n[&(3, 2)], -0.5);
    assert_eq!(
        n[&(2, 3)],
        -0.25,
        "not symmetric: row 2 has four neighbours"
    );
}

#[test]
fn frames_reuse_the_topology() {
    let m = torus(2.0, 0.5, 12, 8);
    let t = Topology::new(&m);
    let moved: Vec<[f64; 3]> = m
        .positions()
        .iter()
        .map(|p| [p[0] * 1.3, p[1], p[2]])
        .collect();
    let mut m2 = m.clone();
    m2.set_positions(moved.clone()).unwrap();
    let a = cotangent_laplacian_with(&t, &moved).unwrap();
    assert_eq!(entries(&a), entries(&cotangent_laplacian(&m2)));
    assert!(cotangent_laplacian_with(&t, &moved[1..]).is_err());
}

fn random_mesh() -> impl Strategy<Value = TriMesh> {
    (4usize..24).prop_flat_map(|n| {
        let pos = prop::collection::vec(prop::array::uniform3(-1.0f64..1.0), n);
        let face = (0..n as u32, 0..n as u32, 0..n as u32)
            .prop_filter("distinct corners", |(a, b, c)| a != b && b != c && a != c)
            .prop_map(|(a, b, c)| [a, b, c]);
        (pos, prop::collection::vec(face, 1..40)).prop_map(|(p, f)| TriMesh::new(p, f).unwrap())
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, failure_persistence: None, ..ProptestConfig::default() })]
    #[test]
    fn laplacian_rows_sum_to_zero(mesh in random_mesh()) {
        let t = Topology::new(&mesh);
        let cot = cotangent_laplacian(&mesh);
        let reference = cotangent_laplacian_with(&t, mesh.positions()).unwrap();
        prop_assert_eq!(cot.col_ptr(), reference.col_ptr());
        prop_assert_eq!(cot.row_idx(), reference.row_idx());
        prop_assert!(cot.val().iter().zip(reference.val()).all(|(a, b)| a.to_bits() == b.to_bits()));
        let uni = uniform_laplacian(&t);
        let nrm = normalized_uniform_laplacian(&t);
        prop_assert!(cot.val().iter().all(|v| v.is_finite()));
        prop_assert!(max_relative_row_sum(&cot) < 1e-12);
        prop_assert!(max_relative_row_sum(&uni) == 0.0);
        prop_assert!(max_relative_row_sum(&nrm) < 1e-15);
        prop_assert!(asymmetry(&cot) == 0.0);
        prop_assert!(asymmetry(&uni) == 0.0);
        // I − D⁻¹A: unit diagonal where the vertex has neighbours.
        for (&(i, j), &v) in &entries(&nrm) {
            if i == j {
                prop_assert_eq!(v, if t.degree(i) > 0 { 1.0 } else { 0.0 });
            } else {
                prop_assert_eq!(v, -1.0 / t.degree(i) as f64);
            }
        }
        let mass = mass_matrix(&mesh);
        prop_assert!(mass.iter().all(|&a| a.is_finite() && a >= 0.0));
        let area = surface_area(&mesh);
        prop_assert!((mass.iter().sum::<f64>() - area).abs() <= 1e-12 * area.max(1e-300));
    }
}
