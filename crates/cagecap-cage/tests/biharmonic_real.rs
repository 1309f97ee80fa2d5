//! Biharmonic coordinates (64 grid nodes) and bounded biharmonic weights
//! (32 nodes) of crane frame 0 in its automatic 141-vertex cage (issue 4):
//! partition
//! of unity, linear precision within the solver's error (the discrete
//! energy vanishes on linear functions), bounded weights in [0, 1] summing
//! to one. 128 nodes are measured by the `cage` bench (too slow for the
//! test profile's opt-level 1).

use cagecap_cage::{
    AutocageOptions, DenseWeights, GridOptions, automatic_cage, biharmonic_coordinates,
    bounded_biharmonic_weights,
};

fn linear_precision(w: &DenseWeights, cage: &[[f64; 3]], pts: &[[f64; 3]]) -> f64 {
    let diag = cagecap_geom::geometry::bounding_box_diagonal(pts);
    let mut worst: f64 = 0.0;
    for (i, x) in pts.iter().enumerate() {
        let mut p = [0.0; 3];
        for (j, &v) in w.row(i).iter().enumerate() {
            for k in 0..3 {
                p[k] += v * cage[j][k];
            }
        }
        let e = ((p[0] - x[0]).powi(2) + (p[1] - x[1]).powi(2) + (p[2] - x[2]).powi(2)).sqrt();
        worst = worst.max(e / diag);
    }
    worst
}

#[test]
fn crane_biharmonic_coordinates() {
    let Some(path) = cagecap_testkit::dataset_frame("crane", 0) else {
        return;
    };
    let mesh = cagecap_geom::io::read_mesh(&path).unwrap();
    let (cage, _) = automatic_cage(&mesh, &AutocageOptions::new(141)).unwrap();
    let pts = mesh.positions();
    let m = cage.vertex_count() as f64;
    let opts = GridOptions::default();
    let t = std::time::Instant::now();
    let (w, rep) = biharmonic_coordinates(&cage, pts, &opts).unwrap();
    let lin = linear_precision(&w, cage.positions(), pts);
    eprintln!(
        "crane biharmonic 64: {rep:?}, linear precision {lin:.2e} of diag, {:.1} s",
        t.elapsed().as_secs_f64()
    );
    // Each weight is within about the tolerance; a sum over the m cage
    // vertices within m times that.
    let bound = m * opts.tolerance;
    assert!(
        rep.partition_error <= bound && rep.linear_error <= bound,
        "{rep:?}"
    );
    assert!(lin <= bound, "linear precision {lin:.2e} of diag");
    for i in 0..pts.len() {
        assert!((w.row(i).iter().sum::<f64>() - 1.0).abs() < 1e-12);
    }

    // Bounded weights at 32 nodes: the active-set rounds cost several
    // biharmonic solves (64 is measured by the `cage` bench).
    let opts = GridOptions {
        resolution: 32,
        ..Default::default()
    };
    let t = std::time::Instant::now();
    let (b, rep) = bounded_biharmonic_weights(&cage, pts, &opts).unwrap();
    let lin = linear_precision(&b, cage.positions(), pts);
    eprintln!(
        "crane bbw 32: {rep:?}, linear precision {lin:.2e} of diag, {:.1} s",
        t.elapsed().as_secs_f64()
    );
    for i in 0..pts.len() {
        let r = b.row(i);
        assert!(r.iter().all(|&v| (0.0..=1.0).contains(&v)), "row {i}");
        assert!((r.iter().sum::<f64>() - 1.0).abs() < 1e-12);
    }
    // The bounds are active on this cage: the biharmonic weights on the
    // same grid go negative. Where a bound is active linear precision is
    // lost (measured 1.2e-2 of the diagonal at 32 nodes); 5e-2 catches a
    // broken active set, which moves points by a tenth of it or more.
    let (w32, _) = biharmonic_coordinates(&cage, pts, &opts).unwrap();
    let min = w32.values.iter().copied().fold(f64::INFINITY, f64::min);
    assert!(min < -1e-3, "smallest biharmonic weight {min}");
    assert!(
        lin < 5e-2,
        "bounded weights' linear precision {lin:.2e} of diag"
    );
}
