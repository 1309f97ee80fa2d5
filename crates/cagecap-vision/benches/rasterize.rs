//! Rasterizing crane frame 0 (20 000 triangles) at 1600×1200, one view of
//! the 8-camera ring rig: the full raster (depth, face ids, barycentric
//! map) freshly allocated and into reused buffers, the depth buffer and
//! face ids alone into reused buffers (what the peer computes, and what
//! the 3 ms target is about), the silhouette alone, and the
//! fixed cost of a call (one triangle into reused buffers: setup, binning
//! and writing the 1.9 M background pixels).
//! Peer: `xtask/peers/rasterize.py`.

#[path = "../tests/common/mod.rs"]
mod common;

use cagecap_geom::geometry::bounding_box;
use cagecap_vision::raster::{Raster, rasterize_depth_into, rasterize_into};
use cagecap_vision::{rasterize, render_silhouette};
use criterion::{Criterion, criterion_group, criterion_main};

fn bench(c: &mut Criterion) {
    let Some(path) = cagecap_testkit::dataset_frame("crane", 0) else {
        return;
    };
    let mesh = cagecap_geom::io::read_mesh(&path).unwrap();
    let (lo, hi) = bounding_box(mesh.positions());
    let cams = common::ring_rig(lo, hi, 8, 1600, 1200);
    let mut g = c.benchmark_group("rasterize");
    g.bench_function("crane_1600x1200", |b| b.iter(|| rasterize(&mesh, &cams[0])));
    let mut buf = Raster::default();
    g.bench_function("crane_1600x1200_reuse", |b| {
        b.iter(|| rasterize_into(&mesh, &cams[0], &mut buf))
    });
    g.bench_function("crane_1600x1200_depth", |b| {
        b.iter(|| rasterize_depth_into(&mesh, &cams[0], &mut buf))
    });
    g.bench_function("crane_1600x1200_silhouette", |b| {
        b.iter(|| render_silhouette(&mesh, &cams[0]))
    });
    let one = cagecap_geom::TriMesh::new(mesh.face_corners(0).to_vec(), vec![[0, 1, 2]]).unwrap();
    g.bench_function("one_triangle_1600x1200_depth", |b| {
        b.iter(|| rasterize_depth_into(&one, &cams[0], &mut buf))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
