//! Cotangent Laplacian, mass matrix and topology build on crane frame 0
//! (10 002 vertices, 20 000 faces). Side-by-side with libigl through
//! `cargo xtask bench cotmatrix` (peer `xtask/peers/cotmatrix.py`).

use cagecap_geom::laplacian::{cotangent_laplacian, cotangent_laplacian_with, mass_matrix};
use cagecap_geom::topology::Topology;
use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;

fn crane() -> Option<cagecap_geom::TriMesh> {
    let path = match std::env::var("CAGECAP_BENCH_INPUTS") {
        Ok(s) if !s.trim().is_empty() => s.lines().next().unwrap().into(),
        _ => cagecap_testkit::dataset_frame("crane", 0)?,
    };
    Some(cagecap_geom::io::read_mesh(&path).expect("crane frame 0 reads"))
}

fn bench(c: &mut Criterion) {
    let Some(mesh) = crane() else { return };
    let mut g = c.benchmark_group("laplacian");
    g.bench_function("cotangent_crane", |b| {
        b.iter(|| cotangent_laplacian(black_box(&mesh)))
    });
    let topology = Topology::new(&mesh);
    g.bench_function("cotangent_with_topology_crane", |b| {
        b.iter(|| cotangent_laplacian_with(&topology, black_box(mesh.positions())).unwrap())
    });
    g.bench_function("mass_voronoi_crane", |b| {
        b.iter(|| mass_matrix(black_box(&mesh)))
    });
    g.bench_function("topology_crane", |b| {
        b.iter(|| Topology::new(black_box(&mesh)))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
