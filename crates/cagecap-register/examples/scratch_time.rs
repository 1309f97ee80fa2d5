use cagecap_cage::{AutocageOptions, Weights, automatic_cage, mean_value_coordinates};
use cagecap_geom::io::MeshSequence;
use cagecap_register::fit::*;
use std::time::Instant;
fn main() {
    let dir = cagecap_testkit::dataset("crane").unwrap();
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
    for _ in 0..5 {
        let t = Instant::now();
        let t1 = t.elapsed().as_secs_f64();
        let fit = CageFit::for_vertices(&w, &all, cage.mesh(), opts).unwrap();
        let t2 = t.elapsed().as_secs_f64();
        let cages = convert_frames(&fit, &all, &frames).unwrap();
        let t3 = t.elapsed().as_secs_f64();
        let r = reconstruct_frames(&w, &cages).unwrap();
        let t4 = t.elapsed().as_secs_f64();
        std::hint::black_box(r);
        eprintln!(
            "rows {:.3} fit {:.3} solve {:.3} recon {:.3}",
            t1,
            t2 - t1,
            t3 - t2,
            t4 - t3
        );
    }
}
