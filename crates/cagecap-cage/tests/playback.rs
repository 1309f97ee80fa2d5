//! Precision of the playback paths on realistic weights: mean value
//! coordinates of 4 000 points in a bumpy (non-convex) 162-vertex cage far
//! from the origin, the cage then bent and twisted. The bounds are those
//! `PlaybackPrecision` documents, beyond the two `f32` roundings at the
//! output's magnitude every `f32` result has (here the cage is about twice
//! its size from the origin): `f32` storage within 1e-6 of the mesh
//! diagonal, 16-bit fixed point within `(s_i / 2) Σ_j ‖c_j − o‖` per point
//! and within 2.5e-4 of the diagonal (crane frame 0 measures 6.3e-5).

use cagecap_cage::{
    Cage, PlaybackCage, PlaybackPrecision, PlaybackWeights, Weights, deform, mean_value_coordinates,
};
use cagecap_geom::TriMesh;

const OFFSET: [f64; 3] = [8.0, -3.5, 0.4];

fn bump(p: [f64; 3]) -> f64 {
    1.0 + 0.3 * (3.0 * p[0]).sin() * (2.0 * p[1]).cos() + 0.15 * (4.0 * p[2]).sin()
}

#[test]
fn playback_precision_on_mvc_weights() {
    let (sphere, faces) = cagecap_testkit::shapes::icosphere(2, 1.0);
    let rest: Vec<[f64; 3]> = sphere
        .iter()
        .map(|&p| {
            let r = bump(p);
            [0, 1, 2].map(|k| p[k] * r * [1.6, 1.0, 0.7][k] + OFFSET[k])
        })
        .collect();
    let (cage, _) = Cage::new(TriMesh::new(rest.clone(), faces).unwrap()).unwrap();
    // Points along deterministic directions, at 0.05–0.85 of the cage's
    // radius there.
    let mut rng = cagecap_testkit::Lcg::new(7);
    let mut next = || rng.unit();
    let pts: Vec<[f64; 3]> = (0..4000)
        .map(|_| {
            let (a, b, t) = (next() * std::f64::consts::TAU, next() * 2.0 - 1.0, next());
            let u = [
                (1.0 - b * b).sqrt() * a.cos(),
                (1.0 - b * b).sqrt() * a.sin(),
                b,
            ];
            let r = bump(u) * (0.05 + 0.8 * t);
            [0, 1, 2].map(|k| u[k] * r * [1.6, 1.0, 0.7][k] + OFFSET[k])
        })
        .collect();
    let w = mean_value_coordinates(&cage, &pts);
    // Bend and twist the cage (not an affine map).
    let moved: Vec<[f64; 3]> = rest
        .iter()
        .map(|p| {
            let q = [p[0] - OFFSET[0], p[1] - OFFSET[1], p[2] - OFFSET[2]];
            let (sa, ca) = (0.6 * q[0]).sin_cos();
            [
                q[0] + OFFSET[0],
                ca * q[1] - sa * q[2] + 0.3 * q[0] * q[0] + OFFSET[1],
                sa * q[1] + ca * q[2] + OFFSET[2],
            ]
        })
        .collect();
    let dense = Weights::Dense(w.clone());
    let mut reference = vec![[0.0; 3]; pts.len()];
    deform(&dense, &moved, &mut reference).unwrap();
    let diag = cagecap_geom::geometry::bounding_box_diagonal(&reference);
    let o = moved
        .iter()
        .fold([0.0; 3], |a, p| [a[0] + p[0], a[1] + p[1], a[2] + p[2]])
        .map(|v| v / moved.len() as f64);
    let spread: f64 = moved
        .iter()
        .map(|p| (0..3).map(|k| (p[k] - o[k]).powi(2)).sum::<f64>().sqrt())
        .sum();
    for (precision, max_rel) in [
        (PlaybackPrecision::F32, 1e-6),
        (PlaybackPrecision::Fixed16, 2.5e-4),
    ] {
        let pb = PlaybackWeights::with_precision(&dense, precision).unwrap();
        let mut pc = PlaybackCage::default();
        pb.load_cage(&moved, &mut pc).unwrap();
        let n = pts.len();
        let (mut x, mut y, mut z) = (vec![0f32; n], vec![0f32; n], vec![0f32; n]);
        pb.deform(&pc, &mut x, &mut y, &mut z).unwrap();
        let (mut worst, mut sq) = (0.0f64, 0.0f64);
        for i in 0..n {
            // Two f32 roundings at the output's magnitude (the centroid
            // added back, the result stored) are part of any f32 output.
            let size = reference[i].iter().fold(0.0f64, |a, v| a.max(v.abs()));
            let e = [x[i], y[i], z[i]]
                .iter()
                .zip(&reference[i])
                .map(|(&a, &b)| (a as f64 - b).powi(2))
                .sum::<f64>()
                .sqrt();
            let rounding = 2.0 * 3f64.sqrt() * size * f64::powi(2.0, -24);
            if precision == PlaybackPrecision::Fixed16 {
                let s = w.row(i).iter().fold(0.0f64, |a, v| a.max(v.abs())) / 32767.0;
                let bound = 0.5 * s * (1.0 + 1e-6) * spread + 1e-6 * diag + rounding;
                assert!(e <= bound, "point {i}: {e:e} > {bound:e}");
            }
            assert!(
                e <= max_rel * diag + rounding,
                "{precision:?} point {i}: {e:e}"
            );
            worst = worst.max(e / diag);
            sq += (e / diag).powi(2);
        }
        let rms = (sq / n as f64).sqrt();
        eprintln!("{precision:?}: max {worst:.2e}, rms {rms:.2e} of the diagonal");
    }
}
