//! Motion-aware start cages (scratch exploration).

use cagecap_cage::{
    AutocageOptions, Cage, Weights, automatic_cage, deform, enclosure, mean_value_coordinates,
    self_intersections,
};
use cagecap_geom::TriMesh;
use cagecap_geom::geometry::signed_volume;
use cagecap_geom::io::MeshSequence;
use cagecap_register::cage_fit::{PlacementOptions, place_cage, placement_samples};
use cagecap_register::cage_start::{FitResidual, StartOptions, start_cage};
use cagecap_register::fit::{CageFit, CageLaplacian, FitOptions, convert_frames};
use cagecap_register::metrics::FidelityAccumulator;
use cagecap_register::selection::{Selection, select_constraints};

const DENSITIES: [(&str, f64, f64); 3] =
    [("100%", 1.0, 0.0), ("5%", 0.05, 0.01), ("1%", 0.01, 0.01)];

fn e_rms(
    cage: &Cage,
    template: &TriMesh,
    frames: &[Vec<[f64; 3]>],
    fraction: f64,
    alpha: f64,
) -> f64 {
    let w = Weights::Dense(mean_value_coordinates(cage, template.positions()));
    let constraints =
        select_constraints(template.positions(), fraction, Selection::Farthest, 1, None).unwrap();
    let fit = CageFit::for_vertices(
        &w,
        &constraints,
        cage.mesh(),
        FitOptions {
            alpha,
            laplacian: CageLaplacian::Uniform,
        },
    )
    .unwrap();
    let cages = convert_frames(&fit, &constraints, frames).unwrap();
    let mut acc = FidelityAccumulator::new(template).unwrap();
    let mut out = vec![[0.0; 3]; template.vertex_count()];
    for (c, f) in cages.iter().zip(frames) {
        deform(&w, c, &mut out).unwrap();
        acc.add_frame(f, &out).unwrap();
    }
    acc.finish().e_rms
}

fn table(tag: &str, cage: &Cage, template: &TriMesh, frames: &[Vec<[f64; 3]>], margin: f64) {
    let enc = enclosure(cage, template.positions());
    assert!(enc.encloses_all());
    assert!(self_intersections(cage.positions(), cage.triangles()).is_empty());
    let vol = signed_volume(cage.mesh()) / signed_volume(template).abs();
    let e: Vec<String> = DENSITIES
        .iter()
        .map(|&(_, f, a)| format!("{:.3}", e_rms(cage, template, frames, f, a)))
        .collect();
    eprintln!(
        "{tag}: n={} E_RMS {} vol {vol:.2}x margin {:.5} (min {:.5})",
        cage.vertex_count(),
        e.join(" / "),
        margin,
        enc.min_margin
    );
}

#[test]
fn explore() {
    let Ok(name) = std::env::var("CAGE40_NAME") else {
        return;
    };
    let n: usize = std::env::var("CAGE40_N").unwrap().parse().unwrap();
    let fine: usize = std::env::var("CAGE40_FINE").unwrap().parse().unwrap();
    let k: usize = std::env::var("CAGE40_K").unwrap().parse().unwrap();
    let baseline = std::env::var("CAGE40_BASE").is_ok();
    let dir = cagecap_testkit::dataset(&name).unwrap();
    let seq = MeshSequence::open(&dir).unwrap();
    let template = seq.template().clone();
    let frames: Vec<Vec<[f64; 3]>> = seq.map_frames(|_, m| m.positions().to_vec()).unwrap();
    let samples = placement_samples(template.positions(), PlacementOptions::SAMPLES);
    let sampled: Vec<Vec<[f64; 3]>> = frames
        .iter()
        .map(|f| samples.indices.iter().map(|&i| f[i]).collect())
        .collect();
    let residual = FitResidual::new(template.positions(), &samples, &sampled).unwrap();
    if baseline {
        let t = std::time::Instant::now();
        let options = AutocageOptions::new(n);
        let (cage, rep) = automatic_cage(&template, &options).unwrap();
        let margin = options.margin * rep.offset;
        eprintln!(
            "base autocage {:.2}s R {:.3}",
            t.elapsed().as_secs_f64(),
            residual.e_rms(residual.evaluate(&cage).unwrap())
        );
        table("base built", &cage, &template, &frames, margin);
        let (placed, pr) = place_cage(
            &cage,
            template.positions(),
            &samples,
            &sampled,
            &PlacementOptions::new(n, margin),
        )
        .unwrap();
        eprintln!(
            "base placed {:.2}s obj {:.3}->{:.3} total {:.2}s",
            pr.seconds,
            pr.objective_before,
            pr.objective_after,
            t.elapsed().as_secs_f64()
        );
        table("base placed", &placed, &template, &frames, margin);
    }
    let t = std::time::Instant::now();
    let mut opts = StartOptions::new(n);
    opts.fine_vertices = fine;
    opts.candidates = k;
    if let Ok(o) = std::env::var("CAGE40_OFFSET") {
        opts.offset = Some(o.parse().unwrap());
    }
    let (cage, rep) = start_cage(&template, &residual, &opts).unwrap();
    eprintln!(
        "start {:.2}s fine {} -> {} evals {} rejected {} obj {:.3} -> {:.3} (decim {:.2}s)",
        t.elapsed().as_secs_f64(),
        rep.fine.vertices,
        rep.decimation.vertices,
        rep.decimation.evaluations,
        rep.decimation.rejected,
        rep.decimation.objective_before,
        rep.decimation.objective_after,
        rep.decimation.seconds
    );
    table("start built", &cage, &template, &frames, rep.margin);
    let (placed, pr) = place_cage(
        &cage,
        template.positions(),
        &samples,
        &sampled,
        &PlacementOptions::new(n, rep.margin),
    )
    .unwrap();
    eprintln!(
        "start placed {:.2}s obj {:.3}->{:.3} total {:.2}s",
        pr.seconds,
        pr.objective_before,
        pr.objective_after,
        t.elapsed().as_secs_f64()
    );
    table("start placed", &placed, &template, &frames, rep.margin);
}
