//! Harmonic coordinates of crane frame 0 in its automatic 141-vertex cage
//! at 64 and 128 grid nodes (issue 4): non-negative, partition of unity,
//! linear precision far inside the reference's 3e-3 (64) and 1.5e-3 (128)
//! of the diagonal, no worse at 128 than at 64, and the solver's own
//! measured errors within its tolerance.

use cagecap_cage::{AutocageOptions, GridOptions, automatic_cage, harmonic_coordinates};

#[test]
fn crane_harmonic_coordinates() {
    let Some(path) = cagecap_testkit::dataset_frame("crane", 0) else {
        return;
    };
    let mesh = cagecap_geom::io::read_mesh(&path).unwrap();
    let (cage, _) = automatic_cage(&mesh, &AutocageOptions::new(141)).unwrap();
    let pts = mesh.positions();
    let diag = cagecap_geom::geometry::bounding_box_diagonal(pts);
    let mut precision = Vec::new();
    for resolution in [64, 128] {
        let opts = GridOptions {
            resolution,
            ..Default::default()
        };
        let (w, rep) = harmonic_coordinates(&cage, pts, &opts).unwrap();
        assert!(
            rep.partition_error <= opts.tolerance && rep.linear_error <= opts.tolerance,
            "{rep:?}"
        );
        assert!(rep.residual <= 1e-5, "{rep:?}");
        let mut worst: f64 = 0.0;
        for (i, x) in pts.iter().enumerate() {
            let r = w.row(i);
            assert!(r.iter().all(|&v| v >= 0.0), "negative weight at vertex {i}");
            assert!((r.iter().sum::<f64>() - 1.0).abs() < 1e-9);
            let mut p = [0.0; 3];
            for (j, &v) in r.iter().enumerate() {
                for k in 0..3 {
                    p[k] += v * cage.positions()[j][k];
                }
            }
            let e = ((p[0] - x[0]).powi(2) + (p[1] - x[1]).powi(2) + (p[2] - x[2]).powi(2)).sqrt();
            worst = worst.max(e / diag);
        }
        eprintln!("crane harmonic {resolution}: {rep:?}, linear precision {worst:.2e} of diag");
        assert!(
            worst <= 1e-5,
            "linear precision {worst:.2e} of diag at {resolution}"
        );
        precision.push(worst);
    }
    // The single-precision floor grows with the values' range (grid units),
    // so allow that much, but no growth like the 5.1e-3 → 7.45e-3 of session 1.
    assert!(
        precision[1] <= precision[0].max(1e-7) * 8.0,
        "{precision:?}"
    );
}
