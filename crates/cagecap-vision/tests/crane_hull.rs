//! Real data: crane frame 0 seen by an 8-camera ring at 1600×1200, carved,
//! polygonized, smoothed and re-rendered against its own silhouettes.

mod common;

use cagecap_geom::geometry::bounding_box;
use cagecap_geom::io::read_mesh;
use cagecap_geom::topology::Topology;
use cagecap_vision::surface::SmoothingOptions;
use cagecap_vision::{
    carve, polygonize, render_silhouette, silhouette_aware_smoothing, silhouette_error,
};
use rayon::prelude::*;

#[test]
fn crane_hull_reprojects_within_the_xor_targets() {
    let Some(path) = cagecap_testkit::dataset_frame("crane", 0) else {
        return;
    };
    let mesh = read_mesh(&path).unwrap();
    let (lo, hi) = bounding_box(mesh.positions());
    let cams = common::ring_rig(lo, hi, 8, 1600, 1200);
    let masks: Vec<_> = cams
        .par_iter()
        .map(|c| render_silhouette(&mesh, c))
        .collect();
    for (res, limit) in [(128usize, 2.5f64), (256, 1.5)] {
        let grid = carve(&cams, &masks, res, None).unwrap();
        // Every ground-truth vertex lies inside the hull or within one voxel.
        let outside: Vec<usize> = (0..mesh.vertex_count())
            .filter(|&v| !grid.occupied_near(mesh.positions()[v], 1.0))
            .collect();
        assert!(
            outside.is_empty(),
            "{res}³: {} ground-truth vertices farther than a voxel from the hull",
            outside.len()
        );
        let raw = polygonize(&grid).unwrap();
        let topo = Topology::new(&raw);
        assert!(
            topo.is_closed() && topo.is_manifold() && topo.is_oriented(),
            "{res}³ hull not watertight"
        );
        let raw_err = silhouette_error(&raw, &cams, &masks).unwrap();
        let smooth = silhouette_aware_smoothing(
            &raw,
            &cams,
            &masks,
            grid.spacing,
            &SmoothingOptions::default(),
        )
        .unwrap();
        let err = silhouette_error(&smooth, &cams, &masks).unwrap();
        eprintln!(
            "crane frame 0, {res}³ (dims {:?}): {} voxels, {} vertices; XOR raw {:.3}%, smoothed {:.3}% (per camera {:?})",
            grid.dims,
            grid.count(),
            smooth.vertex_count(),
            raw_err.percent,
            err.percent,
            err.per_camera
                .iter()
                .map(|p| format!("{p:.2}"))
                .collect::<Vec<_>>()
        );
        assert!(
            err.percent <= limit,
            "{res}³: XOR {:.3}% > {limit}%",
            err.percent
        );
        assert!(
            cagecap_geom::geometry::signed_volume(&smooth) > 0.0,
            "outward orientation"
        );
    }
}
