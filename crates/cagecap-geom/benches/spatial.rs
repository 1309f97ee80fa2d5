//! Spatial queries on crane frame 0: BVH build, closest points, first ray
//! hits, inside tests, kd-tree build and kNN. Peers: `xtask/peers/{closest_point,contains,knn}.py`.
//!
//! Queries (same rule in the peers): for face f, its centroid moved along the
//! unit face normal by `0.02 · diag · ((f mod 5) − 2) / 2`. Closest points and
//! inside tests use the even faces (10 000 points), kNN all 20 000 faces.

use cagecap_geom::TriMesh;
use cagecap_geom::bvh::TriangleBvh;
use cagecap_geom::knn::KdTree;
use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;

fn mesh() -> Option<TriMesh> {
    let path = match std::env::var("CAGECAP_BENCH_INPUTS") {
        Ok(s) if !s.trim().is_empty() => s.lines().next().unwrap().into(),
        _ => cagecap_testkit::dataset_frame("crane", 0)?,
    };
    Some(cagecap_geom::io::read_mesh(path).expect("crane frame 0 reads"))
}

/// Displaced face centroids, the rule shared with the Python peers.
fn queries(m: &TriMesh) -> Vec<[f64; 3]> {
    let diag = cagecap_geom::geometry::bounding_box_diagonal(m.positions());
    cagecap_testkit::displaced_centroids(m.positions(), m.triangles(), diag)
}

fn spatial(c: &mut Criterion) {
    let Some(m) = mesh() else {
        return;
    };
    let all = queries(&m);
    let even: Vec<[f64; 3]> = all.iter().step_by(2).copied().collect();
    let mut g = c.benchmark_group("spatial");
    g.bench_function("bvh_build", |b| {
        b.iter(|| TriangleBvh::new(black_box(&m)).unwrap())
    });
    let bvh = TriangleBvh::new(&m).unwrap();
    g.bench_function("closest_point_10k", |b| {
        b.iter(|| {
            let mut s = 0.0;
            for &q in &even {
                s += bvh.closest_point(black_box(q)).unwrap().distance;
            }
            s
        })
    });
    // First hits of 10 000 rays from the same points, in eight fixed
    // directions (no Python peer row).
    let dirs: Vec<[f64; 3]> = (0..8)
        .map(|i| {
            let a = i as f64 * std::f64::consts::FRAC_PI_4 + 0.1;
            [a.cos(), a.sin(), 0.3]
        })
        .collect();
    g.bench_function("ray_cast_10k", |b| {
        b.iter(|| {
            let mut hits = 0usize;
            for (i, &q) in even.iter().enumerate() {
                hits += bvh
                    .ray_cast(black_box(q), dirs[i % 8], f64::INFINITY)
                    .is_some() as usize;
            }
            hits
        })
    });
    g.bench_function("contains_10k", |b| {
        b.iter(|| bvh.contains_many(black_box(&even)))
    });
    g.bench_function("kdtree_build", |b| {
        b.iter(|| KdTree::new(black_box(m.positions())).unwrap())
    });
    let tree = KdTree::new(m.positions()).unwrap();
    g.bench_function("knn_20k_k10", |b| {
        b.iter(|| tree.knn_many(black_box(&all), 10).unwrap())
    });
    g.finish();
}

criterion_group!(benches, spatial);
criterion_main!(benches);
