//! Carving crane frame 0 from 8 views at 1600×1200 (masks rendered by the
//! ring rig), at 128³ and 256³, and polygonization + silhouette-aware
//! smoothing at 256³. Peer: `xtask/peers/carve.py`.

#[path = "../tests/common/mod.rs"]
mod common;

use cagecap_geom::geometry::bounding_box;
use cagecap_vision::surface::SmoothingOptions;
use cagecap_vision::{carve, polygonize, render_silhouette, silhouette_aware_smoothing};
use criterion::{Criterion, criterion_group, criterion_main};

fn bench(c: &mut Criterion) {
    let Some(path) = cagecap_testkit::dataset_frame("crane", 0) else {
        return;
    };
    let mesh = cagecap_geom::io::read_mesh(&path).unwrap();
    let (lo, hi) = bounding_box(mesh.positions());
    let cams = common::ring_rig(lo, hi, 8, 1600, 1200);
    let masks: Vec<_> = cams
        .iter()
        .map(|cam| render_silhouette(&mesh, cam))
        .collect();
    let mut g = c.benchmark_group("carve");
    g.sample_size(20);
    for res in [128usize, 256] {
        g.bench_function(format!("crane_8x1600x1200_{res}"), |b| {
            b.iter(|| carve(&cams, &masks, res, None).unwrap())
        });
    }
    let grid = carve(&cams, &masks, 256, None).unwrap();
    g.bench_function("polygonize_256", |b| b.iter(|| polygonize(&grid).unwrap()));
    g.bench_function("surface_256", |b| {
        b.iter(|| {
            let raw = polygonize(&grid).unwrap();
            silhouette_aware_smoothing(
                &raw,
                &cams,
                &masks,
                grid.spacing,
                &SmoothingOptions::default(),
            )
            .unwrap()
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
