//! Conversion of the real captures (crane: 175 frames, horse-gallop: 48)
//! into 141-vertex cage animations at every constraint density, with
//! automatic cages and mean value coordinates. E_RMS goes to the test log;
//! the bounds are the NumPy reference of issue 7 with some slack (the
//! issue's tighter targets are reported, not asserted).

use cagecap_cage::{AutocageOptions, Weights, automatic_cage, deform, mean_value_coordinates};
use cagecap_geom::io::MeshSequence;
use cagecap_register::fit::{CageFit, CageLaplacian, FitOptions, convert_frames};
use cagecap_register::metrics::FidelityAccumulator;
use cagecap_register::selection::{Selection, select_constraints};

fn convert(name: &str, cage_vertices: usize, bounds: [f64; 3]) {
    let Some(dir) = cagecap_testkit::dataset(name) else {
        return;
    };
    let seq = MeshSequence::open(&dir).unwrap();
    let template = seq.template().clone();
    let (cage, rep) = automatic_cage(&template, &AutocageOptions::new(cage_vertices)).unwrap();
    let w = Weights::Dense(mean_value_coordinates(&cage, template.positions()));
    let frames: Vec<Vec<[f64; 3]>> = seq.map_frames(|_, m| m.positions().to_vec()).unwrap();
    let n = template.vertex_count();
    for ((label, fraction, alpha), bound) in
        [("100%", 1.0, 0.0), ("5%", 0.05, 0.01), ("1%", 0.01, 0.01)]
            .into_iter()
            .zip(bounds)
    {
        let constraints =
            select_constraints(template.positions(), fraction, Selection::Farthest, 1, None)
                .unwrap();
        let t = std::time::Instant::now();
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
        let cages = convert_frames(&fit, &constraints, &frames).unwrap();
        let solve_s = t.elapsed().as_secs_f64();
        let mut acc = FidelityAccumulator::new(&template).unwrap();
        let mut out = vec![[0.0; 3]; n];
        for (c, f) in cages.iter().zip(&frames) {
            deform(&w, c, &mut out).unwrap();
            acc.add_frame(f, &out).unwrap();
        }
        let fid = acc.finish();
        eprintln!(
            "{name}, cage {} ({:.2}× volume), {label} constraints ({}), α={alpha}: E_RMS {:.3}, mean_rel {:.5}, max_rel {:.4}, \
             edge var {:.4}, volume rms {:.4}; fit+solve {} frames {:.3}s",
            cage.vertex_count(),
            rep.volume_ratio,
            constraints.len(),
            fid.e_rms,
            fid.mean_rel,
            fid.max_rel,
            fid.edge_length_variation,
            fid.volume_change_rms,
            frames.len(),
            solve_s
        );
        assert_eq!(fid.frames, frames.len());
        assert!(
            fid.e_rms.is_finite() && fid.e_rms < bound,
            "{name} {label}: E_RMS {} ≥ {bound}",
            fid.e_rms
        );
    }
}

#[test]
fn crane_141() {
    convert("crane", 141, [12.0, 14.0, 25.0]);
}

#[test]
fn horse_gallop_141() {
    convert("horse-gallop", 141, [8.0, 10.0, 22.0]);
}
