//! Shared by the real-data tests: one conversion of a captured sequence at
//! one constraint density, as in the book's experiments (§3.3, Fig. 3.19).

use cagecap_cage::{Weights, deform};
use cagecap_geom::TriMesh;
use cagecap_geom::io::MeshSequence;
use cagecap_register::fit::{CageFit, CageLaplacian, FitOptions, convert_frames};
use cagecap_register::metrics::{Fidelity, FidelityAccumulator};
use cagecap_register::selection::{Selection, select_constraints};

/// The template (first frame) and every frame's positions of the real
/// capture `name`, or `None` (with the testkit's skip message) when the
/// data is absent.
pub fn capture(name: &str) -> Option<(TriMesh, Vec<Vec<[f64; 3]>>)> {
    let dir = cagecap_testkit::dataset(name)?;
    let seq = MeshSequence::open(&dir).unwrap();
    let frames = seq.map_frames(|_, m| m.positions().to_vec()).unwrap();
    Some((seq.template().clone(), frames))
}

/// Converts `frames` through `weights` over `cage`, with `fraction` of the
/// template's vertices as farthest-point constraints (seed 1) and a uniform
/// cage Laplacian of weight `alpha`; the meshes `W c_f` are deformed in
/// `f64`. Returns their fidelity, the number of constraints and the cage of
/// every frame.
pub fn convert_at(
    weights: &Weights,
    template: &TriMesh,
    cage: &TriMesh,
    frames: &[Vec<[f64; 3]>],
    fraction: f64,
    alpha: f64,
) -> (Fidelity, usize, Vec<Vec<[f64; 3]>>) {
    let constraints =
        select_constraints(template.positions(), fraction, Selection::Farthest, 1, None).unwrap();
    let options = FitOptions {
        alpha,
        laplacian: CageLaplacian::Uniform,
    };
    let fit = CageFit::for_vertices(weights, &constraints, cage, options).unwrap();
    let cages = convert_frames(&fit, &constraints, frames).unwrap();
    let mut acc = FidelityAccumulator::new(template).unwrap();
    let mut out = vec![[0.0; 3]; template.vertex_count()];
    for (c, f) in cages.iter().zip(frames) {
        deform(weights, c, &mut out).unwrap();
        acc.add_frame(f, &out).unwrap();
    }
    (acc.finish(), constraints.len(), cages)
}
