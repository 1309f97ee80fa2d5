//! Conversion speed on crane (issue 7's target: all 175 frames, 141-vertex
//! cage, every vertex constrained, binding excluded) and CageIK re-solves.

use cagecap_cage::{AutocageOptions, Weights, automatic_cage, deform, mean_value_coordinates};
use cagecap_geom::io::MeshSequence;
use cagecap_register::fit::{
    Anchor, CageFit, FitOptions, anchor_rows, convert_frames, vertex_rows,
};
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
    let rows = vertex_rows(&w, &all).unwrap();
    let opts = FitOptions {
        alpha: 0.0,
        ..Default::default()
    };
    let mut g = c.benchmark_group("convert");
    g.sample_size(10);
    g.bench_function("crane_175_all_fit_and_solve", |b| {
        b.iter(|| {
            let fit = CageFit::new(rows.clone(), Vec::new(), cage.mesh(), opts).unwrap();
            convert_frames(&fit, black_box(&all), &frames).unwrap()
        })
    });
    let fit = CageFit::new(rows.clone(), Vec::new(), cage.mesh(), opts).unwrap();
    let cages = convert_frames(&fit, &all, &frames).unwrap();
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
    g.bench_function("crane_resolve_16_anchors", |b| {
        b.iter(|| fit.solve(black_box(&targets)).unwrap())
    });
    g.finish();
}

criterion_group!(group, benches);
criterion_main!(group);
