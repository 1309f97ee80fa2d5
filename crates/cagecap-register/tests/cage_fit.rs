//! Cage placement on a synthetic animation with a known optimum: the frames
//! are made by deforming a cage `C*` and mapping the template through the
//! mean value coordinates of `C*`, so the fixed-weight fit is exact in
//! `C*`; the placement starts from a different cage of the same
//! connectivity and must lower the error while the cage stays valid.

use cagecap_cage::{Cage, Weights, enclosure, mean_value_coordinates, self_intersections};
use cagecap_geom::TriMesh;
use cagecap_register::cage_fit::{PlacementOptions, place_cage, placement_samples};
use cagecap_register::fit::{
    CageFit, CageLaplacian, FitOptions, convert_frames, reconstruct_frames,
};
use cagecap_register::metrics::fidelity;

fn sphere_cage(radius: impl Fn(usize) -> f64) -> Cage {
    let (p, t) = cagecap_testkit::shapes::icosphere(1, 1.0);
    let p = p
        .iter()
        .enumerate()
        .map(|(k, q)| q.map(|c| c * radius(k)))
        .collect();
    Cage::new(TriMesh::new(p, t).unwrap()).unwrap().0
}

/// E_RMS of the exact (every vertex, α = 0) fixed-weight conversion.
fn e_rms(cage: &Cage, rest: &TriMesh, frames: &[Vec<[f64; 3]>]) -> f64 {
    let w = Weights::Dense(mean_value_coordinates(cage, rest.positions()));
    let all: Vec<usize> = (0..rest.vertex_count()).collect();
    let fit = CageFit::for_vertices(
        &w,
        &all,
        cage.mesh(),
        FitOptions {
            alpha: 0.0,
            laplacian: CageLaplacian::Uniform,
        },
    )
    .unwrap();
    let cages = convert_frames(&fit, &all, frames).unwrap();
    let rec = reconstruct_frames(&w, &cages).unwrap();
    fidelity(rest, frames, &rec).unwrap().e_rms
}

#[test]
fn placement_lowers_the_error_of_an_animation_made_by_another_cage() {
    let (tp, tt) = cagecap_testkit::shapes::icosphere(3, 1.0);
    // An ellipsoid template.
    let tp: Vec<[f64; 3]> = tp.iter().map(|p| [1.2 * p[0], p[1], 0.8 * p[2]]).collect();
    let rest = TriMesh::new(tp, tt).unwrap();
    // C*: a lumpy sphere around it.
    let truth = sphere_cage(|k| 1.45 + 0.12 * (1.7 * k as f64).sin());
    assert!(enclosure(&truth, rest.positions()).encloses_all());
    let w = mean_value_coordinates(&truth, rest.positions());
    let frames: Vec<Vec<[f64; 3]>> = (0..6)
        .map(|f| {
            let cage: Vec<[f64; 3]> = truth
                .positions()
                .iter()
                .enumerate()
                .map(|(k, c)| {
                    let s = (0.9 * k as f64 + 1.3 * f as f64).sin();
                    let r = (0.4 * k as f64 - 0.7 * f as f64).cos();
                    [c[0] + 0.25 * s, c[1] + 0.2 * r, c[2] + 0.15 * s * r]
                })
                .collect();
            let mut out = vec![[0.0; 3]; rest.vertex_count()];
            cagecap_cage::deform(&Weights::Dense(w.clone()), &cage, &mut out).unwrap();
            out
        })
        .collect();
    assert!(e_rms(&truth, &rest, &frames) < 1e-6);
    // Start: a differently lumpy sphere of the same connectivity.
    let start = sphere_cage(|k| 1.6 + 0.15 * (2.9 * k as f64).cos());
    let before = e_rms(&start, &rest, &frames);
    let samples = placement_samples(rest.positions(), 300);
    let sampled: Vec<Vec<[f64; 3]>> = frames
        .iter()
        .map(|f| samples.indices.iter().map(|&i| f[i]).collect())
        .collect();
    let margin = 0.05;
    let (placed, report) = place_cage(
        &start,
        rest.positions(),
        &samples,
        &sampled,
        &PlacementOptions {
            iterations: 30,
            margin,
        },
    )
    .unwrap();
    let after = e_rms(&placed, &rest, &frames);
    eprintln!("E_RMS {before:.3} -> {after:.3}; {report:?}");
    assert!(report.objective_after < report.objective_before);
    assert!(after < 0.5 * before, "E_RMS {before} -> {after}");
    let enc = enclosure(&placed, rest.positions());
    assert!(enc.encloses_all());
    assert!(
        enc.min_margin >= margin * (1.0 - 1e-9),
        "margin {}",
        enc.min_margin
    );
    assert!(self_intersections(placed.positions(), placed.triangles()).is_empty());
    assert_eq!(placed.triangles(), start.triangles());
    // Deterministic, whatever the thread count.
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let (again, _) = pool
        .install(|| {
            place_cage(
                &start,
                rest.positions(),
                &samples,
                &sampled,
                &PlacementOptions {
                    iterations: 30,
                    margin,
                },
            )
        })
        .unwrap();
    assert_eq!(again.positions(), placed.positions());
}
