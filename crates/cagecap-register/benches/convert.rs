//! Conversion speed on crane (issue 7's target: all 175 frames, 141-vertex
//! cage, every vertex constrained, binding excluded) and CageIK re-solves.

use cagecap_cage::{
    AutocageOptions, PlaybackWeights, Weights, automatic_cage, deform, mean_value_coordinates,
};
use cagecap_geom::io::MeshSequence;
use cagecap_register::fit::{
    Anchor, CageFit, FitOptions, anchor_rows, convert_frames, reconstruct_frames,
    reconstruct_frames_f32,
};
use cagecap_register::refine::{RefineOptions, refine};
use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;

fn benches(c: &mut Criterion) {
    let Some(dir) = cagecap_testkit::dataset("crane") else {
        return;
    };
    let seq = MeshSequence::open(&dir).unwrap();
    let template = seq.template().clone();
    let (cage, _) = automatic_cage(&template, &AutocageOptions::new(141)).unwrap();
    let w = Weights::Dense(mean_value_coordinates(&cage, template.positions()));
    let frames: Vec<Vec<[f64; 3]>> = seq.map_frames(|_, m| m.positions().to_vec()).unwrap();
    let all: Vec<usize> = (0..template.vertex_count()).collect();
    let opts = FitOptions {
        alpha: 0.0,
        ..Default::default()
    };
    let mut g = c.benchmark_group("convert");
    g.sample_size(10);
    g.bench_function("crane_175_all_fit_and_solve", |b| {
        b.iter(|| {
            let fit = CageFit::for_vertices(&w, &all, cage.mesh(), opts).unwrap();
            convert_frames(&fit, black_box(&all), &frames).unwrap()
        })
    });
    // What `cagecap convert` does per constraint set: factor, solve every
    // frame (f64), convert the weights for playback and reconstruct every
    // frame in f32.
    g.bench_function("crane_175_all_convert", |b| {
        b.iter(|| {
            let fit = CageFit::for_vertices(&w, &all, cage.mesh(), opts).unwrap();
            let cages = convert_frames(&fit, black_box(&all), &frames).unwrap();
            let pb = PlaybackWeights::new(&w).unwrap();
            reconstruct_frames_f32(&pb, &cages).unwrap()
        })
    });
    let fit = CageFit::for_vertices(&w, &all, cage.mesh(), opts).unwrap();
    let cages = convert_frames(&fit, &all, &frames).unwrap();
    g.bench_function("crane_175_reconstruct", |b| {
        b.iter(|| reconstruct_frames(&w, black_box(&cages)).unwrap())
    });
    g.bench_function("crane_playback_weights", |b| {
        b.iter(|| PlaybackWeights::new(black_box(&w)).unwrap())
    });
    let pb = PlaybackWeights::new(&w).unwrap();
    g.bench_function("crane_175_reconstruct_f32", |b| {
        b.iter(|| reconstruct_frames_f32(&pb, black_box(&cages)).unwrap())
    });
    let mut out = vec![[0.0; 3]; template.vertex_count()];
    g.bench_function("crane_reconstruct_frame", |b| {
        b.iter(|| deform(&w, black_box(&cages[7]), &mut out).unwrap())
    });
    g.finish();

    let mut g = c.benchmark_group("ik");
    let anchors: Vec<Anchor> = (0..16)
        .map(|k| Anchor {
            face: (k * 1249) as u32,
            bary: [0.2, 0.3, 0.5],
        })
        .collect();
    let fit = CageFit::new(
        anchor_rows(&w, template.triangles(), &anchors).unwrap(),
        Vec::new(),
        cage.mesh(),
        FitOptions::default(),
    )
    .unwrap();
    let targets: Vec<[f64; 3]> = (0..16).map(|k| [0.01 * k as f64, 0.5, -0.2]).collect();
    let mut cage_out = vec![[0.0; 3]; cage.mesh().vertex_count()];
    g.bench_function("crane_resolve_16_anchors", |b| {
        b.iter(|| fit.solve_into(black_box(&targets), &mut cage_out).unwrap())
    });
    g.finish();
}

fn refine_bench(c: &mut Criterion) {
    let Some(dir) = cagecap_testkit::dataset("horse-gallop") else {
        return;
    };
    let seq = MeshSequence::open(&dir).unwrap();
    let template = seq.template().clone();
    let (cage, _) = automatic_cage(&template, &AutocageOptions::new(40)).unwrap();
    let w = Weights::Dense(mean_value_coordinates(&cage, template.positions()));
    let frames: Vec<Vec<[f64; 3]>> = seq.map_frames(|_, m| m.positions().to_vec()).unwrap();
    let all: Vec<usize> = (0..template.vertex_count()).collect();
    let mut g = c.benchmark_group("refine");
    g.sample_size(10);
    g.bench_function("horse_40", |b| {
        b.iter(|| {
            refine(
                &template,
                cage.mesh(),
                &w,
                &all,
                &frames,
                &RefineOptions::default(),
                &mut |_, _| {},
            )
            .unwrap()
        })
    });
    g.finish();
}

criterion_group!(group, benches, refine_bench);
criterion_main!(group);
