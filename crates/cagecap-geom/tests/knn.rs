//! KdTree against scipy.spatial.cKDTree and brute force.

use cagecap_geom::knn::KdTree;
use cagecap_testkit::json;
use proptest::prelude::*;

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
}

fn d2(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|k| (a[k] - b[k]).powi(2)).sum()
}

fn brute(points: &[[f64; 3]], q: [f64; 3]) -> Vec<(u32, f64)> {
    let mut all: Vec<(f64, u32)> = points
        .iter()
        .enumerate()
        .map(|(i, &p)| (d2(p, q), i as u32))
        .collect();
    all.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    all.into_iter().map(|(d, i)| (i, d.sqrt())).collect()
}

fn check(points: Vec<[f64; 3]>, queries: Vec<[f64; 3]>, k: usize, r: f64) {
    let tree = KdTree::new(&points).unwrap();
    let many = tree.knn_many(&queries, k.min(points.len())).unwrap();
    for (qi, &q) in queries.iter().enumerate() {
        let b = brute(&points, q);
        let got = tree.knn(q, k);
        assert_eq!(got, b[..k.min(points.len())].to_vec());
        let (idx, dist) = many.row(qi);
        assert_eq!(idx, got.iter().map(|g| g.0).collect::<Vec<_>>().as_slice());
        assert_eq!(dist, got.iter().map(|g| g.1).collect::<Vec<_>>().as_slice());
        let within: Vec<(u32, f64)> = b.iter().copied().filter(|x| x.1 <= r).collect();
        assert_eq!(tree.within_radius(q, r), within);
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn knn_and_radius_equal_brute_force(
        points in prop::collection::vec(prop::array::uniform3(-10.0f64..10.0), 1..300),
        queries in prop::collection::vec(prop::array::uniform3(-12.0f64..12.0), 1..20),
        k in 1usize..20,
        r in 0.0f64..6.0,
    ) {
        check(points, queries, k, r);
    }

    #[test]
    fn ties_on_an_integer_lattice_break_by_index(
        points in prop::collection::vec(prop::array::uniform3(0i32..4), 1..200),
        queries in prop::collection::vec(prop::array::uniform3(0i32..4), 1..10),
        k in 1usize..30,
    ) {
        let p = points.iter().map(|a| a.map(|c| c as f64)).collect();
        let q = queries.iter().map(|a| a.map(|c| c as f64)).collect();
        check(p, q, k, 1.0);
    }
}

#[test]
fn knn_many_matches_scipy_ckdtree_on_crane() {
    let Some(oracle) = cagecap_testkit::oracle() else {
        return;
    };
    let points = match cagecap_testkit::dataset_frame("crane", 0) {
        Some(p) => cagecap_geom::io::read_mesh(p).unwrap().positions().to_vec(),
        None => {
            let mut rng = Rng(5);
            (0..10_000)
                .map(|_| [rng.next(), rng.next(), rng.next()])
                .collect()
        }
    };
    let (lo, hi) = cagecap_geom::geometry::bounding_box(&points);
    let mut rng = Rng(9);
    let queries: Vec<[f64; 3]> = (0..10_000)
        .map(|_| [0, 1, 2].map(|k| lo[k] + (hi[k] - lo[k]) * (1.2 * rng.next() - 0.1)))
        .collect();
    let k = 10;
    let tree = KdTree::new(&points).unwrap();
    let ours = tree.knn_many(&queries, k).unwrap();
    let r = oracle.run(
        r#"
from scipy.spatial import cKDTree
d, i = cKDTree(np.array(data["points"])).query(np.array(data["queries"]), k=data["k"])
out({"d": d.ravel(), "i": i.ravel()})
"#,
        &json!({"points": points, "queries": queries, "k": k}),
    );
    let sd: Vec<f64> = r["d"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let si: Vec<u32> = r["i"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as u32)
        .collect();
    assert_eq!(sd.len(), ours.distances.len());
    let mut index_differs = 0;
    for j in 0..sd.len() {
        assert!(
            (sd[j] - ours.distances[j]).abs() <= 1e-12 * sd[j].max(1e-300),
            "entry {j}: {} vs scipy {}",
            ours.distances[j],
            sd[j]
        );
        if si[j] != ours.indices[j] {
            // Only equal distances may be ordered differently (SciPy does not
            // break ties by index).
            let q = queries[j / k];
            let a = d2(points[si[j] as usize], q);
            let b = d2(points[ours.indices[j] as usize], q);
            assert_eq!(
                a, b,
                "entry {j}: scipy {} vs ours {}",
                si[j], ours.indices[j]
            );
            index_differs += 1;
        }
    }
    assert!(index_differs < sd.len() / 100);
}

/// The benchmark's queries (benches/spatial.rs): displaced face centroids.
fn displaced_centroids(mesh: &cagecap_geom::TriMesh) -> Vec<[f64; 3]> {
    let diag = cagecap_geom::geometry::bounding_box_diagonal(mesh.positions());
    cagecap_testkit::displaced_centroids(mesh.positions(), mesh.triangles(), diag)
}

/// On real meshes (crane frame 0, horse-gallop frame 1), `knn_many` with
/// k = 10 over every vertex, for the displaced face centroids and the
/// vertices themselves (every query at distance 0 of one point), gives
/// exactly the k smallest `(d², index)` pairs of a brute-force scan, and
/// the same bits at 1, 2 and 3 threads.
#[test]
fn knn_many_equals_brute_force_on_real_meshes_at_any_thread_count() {
    use rayon::prelude::*;
    for (name, frame) in [("crane", 0), ("horse-gallop", 1)] {
        let Some(path) = cagecap_testkit::dataset_frame(name, frame) else {
            return;
        };
        let mesh = cagecap_geom::io::read_mesh(path).unwrap();
        let points = mesh.positions();
        let tree = KdTree::new(points).unwrap();
        let k = 10;
        for queries in [displaced_centroids(&mesh), points.to_vec()] {
            let runs: Vec<_> = [1, 2, 3]
                .into_iter()
                .map(|t| {
                    rayon::ThreadPoolBuilder::new()
                        .num_threads(t)
                        .build()
                        .unwrap()
                        .install(|| tree.knn_many(&queries, k).unwrap())
                })
                .collect();
            assert_eq!(runs[0], runs[1], "{name}: 1 vs 2 threads");
            assert_eq!(runs[0], runs[2], "{name}: 1 vs 3 threads");
            let got = &runs[0];
            let bad = queries
                .par_iter()
                .enumerate()
                .map(|(qi, &q)| {
                    let mut all: Vec<(f64, u32)> = points
                        .iter()
                        .enumerate()
                        .map(|(i, &p)| (d2(p, q), i as u32))
                        .collect();
                    let by =
                        |a: &(f64, u32), b: &(f64, u32)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
                    all.select_nth_unstable_by(k - 1, by);
                    all[..k].sort_by(by);
                    let (idx, dist) = got.row(qi);
                    let ok = all[..k]
                        .iter()
                        .zip(idx.iter().zip(dist))
                        .all(|(w, (&i, &d))| w.1 == i && w.0.sqrt() == d);
                    (!ok) as usize
                })
                .sum::<usize>();
            assert_eq!(bad, 0, "{name}: {bad} of {} rows differ", queries.len());
        }
    }
}
