//! Criterion benchmarks of cagecap-synth: the whole tiny-preset capture
//! (issue 6 target: ≤ 1 s), building the default performer, rendering one
//! default-preset frame for 8 cameras at 1600×1200 with its files (a
//! 60-frame default capture is 60 such frames, target ≤ 20 s in all), and
//! the per-view pipeline without I/O (rasterize, silhouette, shade, encode
//! both PNGs: 480 of these make the default capture's CPU work).

use cagecap_synth::capture::{PerformerOptions, synth_performer, write_capture};
use cagecap_synth::motion::{Motion, MotionParams, animate};
use cagecap_synth::performer::{Preset, performer, secondary_dynamics};
use cagecap_synth::render::{encode_png, shade_into, silhouette_into};
use cagecap_synth::rig::fit_ring_rig;
use cagecap_vision::Raster;
use cagecap_vision::raster::rasterize_into;
use criterion::{Criterion, criterion_group, criterion_main};

fn benches(c: &mut Criterion) {
    let dir = std::env::temp_dir().join(format!("cagecap-synth-bench-{}", std::process::id()));
    let mut g = c.benchmark_group("synth");
    g.sample_size(10);
    g.bench_function("tiny_capture", |b| {
        b.iter(|| {
            synth_performer(
                &dir.join("tiny"),
                &PerformerOptions::new(Preset::Tiny),
                &|_, _| {},
            )
            .unwrap()
        })
    });
    g.bench_function("default_performer", |b| {
        b.iter(|| performer(Preset::Default.vertices(), 0).unwrap())
    });
    let p = performer(Preset::Default.vertices(), 0).unwrap();
    let poses = animate(
        Motion::Medley,
        &MotionParams {
            hip_height: p.rest_pose.root_translation[1],
            fps: 30.0,
            frames: 60,
            amplitude: 1.0,
        },
    );
    let states = secondary_dynamics(&poses, 30.0);
    let frame = vec![(30usize, p.deform(&poses[30], &states[30]))];
    let opts = PerformerOptions::new(Preset::Default);
    let cams = fit_ring_rig(&[frame[0].1.clone()], &opts.capture.rig).unwrap();
    g.bench_function("default_frame_8_views", |b| {
        b.iter(|| {
            write_capture(
                &dir.join("frame"),
                &p.template,
                &frame,
                &p.colours,
                &cams,
                true,
                &|_, _| {},
            )
            .unwrap()
        })
    });
    let mesh = {
        let mut m = p.template.clone();
        m.set_positions(frame[0].1.clone()).unwrap();
        m
    };
    let normals = cagecap_geom::geometry::vertex_normals(&mesh);
    let (mut raster, mut pixels) = (Raster::default(), Vec::new());
    let path = std::path::Path::new("view.png");
    g.bench_function("default_view_pipeline", |b| {
        b.iter(|| {
            let cam = &cams[1];
            rasterize_into(&mesh, cam, &mut raster);
            silhouette_into(&raster, &mut pixels);
            let sil = encode_png(&pixels, cam.width, cam.height, 1, path).unwrap();
            shade_into(&mesh, &normals, &p.colours, cam, &raster, &mut pixels);
            let rgb = encode_png(&pixels, cam.width, cam.height, 3, path).unwrap();
            (sil.len(), rgb.len())
        })
    });
    g.finish();
    let _ = std::fs::remove_dir_all(&dir);
}

criterion_group!(synth, benches);
criterion_main!(synth);
