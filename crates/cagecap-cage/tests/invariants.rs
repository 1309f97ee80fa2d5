//! Invariants of the coordinates as property tests: partition of unity,
//! linear precision (MVC ≤ 1e-9·diag), interpolation at cage vertices,
//! affine invariance of the deformation, non-negativity of harmonic
//! coordinates, and the sparsification re-fit.

use cagecap_cage::{
    Cage, GridOptions, Weights, biharmonic_coordinates, deform, harmonic_coordinates,
    mean_value_coordinates, sparsify,
};
use cagecap_geom::TriMesh;
use proptest::prelude::*;

/// An octahedron-like closed cage: 6 axis points scaled per axis plus 8
/// jittered "corner" points pushed outwards, triangulated as the convex hull
/// of a cube's face centres and corners (a tetrakis hexahedron, 14 vertices).
fn cage(scale: [f64; 3], jitter: &[f64]) -> TriMesh {
    let mut p = Vec::new();
    for k in 0..8 {
        let s = |b: usize| if k & b == 0 { -1.0 } else { 1.0 };
        p.push([s(1) * scale[0], s(2) * scale[1], s(4) * scale[2]]);
    }
    // Face centres pushed out along their axis (keeps the hull convex).
    let axes = [
        [-1.0, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [0.0, -1.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, 0.0, -1.0],
        [0.0, 0.0, 1.0],
    ];
    for (a, d) in axes.iter().enumerate() {
        let j = 1.2 + 0.5 * jitter[a];
        p.push([
            d[0] * scale[0] * j,
            d[1] * scale[1] * j,
            d[2] * scale[2] * j,
        ]);
    }
    // Each cube face (corners in CCW order seen from outside) fans to its centre.
    let faces = [
        (8, [0, 4, 6, 2]),
        (9, [1, 3, 7, 5]),
        (10, [0, 1, 5, 4]),
        (11, [2, 6, 7, 3]),
        (12, [0, 2, 3, 1]),
        (13, [4, 5, 7, 6]),
    ];
    let mut f = Vec::new();
    for (c, q) in faces {
        for k in 0..4 {
            f.push([q[k], q[(k + 1) % 4], c]);
        }
    }
    TriMesh::new(p, f).unwrap()
}

fn point_in(scale: [f64; 3], t: [f64; 3]) -> [f64; 3] {
    [
        0.95 * t[0] * scale[0],
        0.95 * t[1] * scale[1],
        0.95 * t[2] * scale[2],
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn mvc_invariants(
        sx in 0.2f64..3.0, sy in 0.2f64..3.0, sz in 0.2f64..3.0,
        jitter in proptest::collection::vec(0.0f64..1.0, 6),
        ts in proptest::collection::vec((-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0), 1..20),
        out in (-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0),
        affine in proptest::collection::vec(-1.0f64..1.0, 12),
    ) {
        let scale = [sx, sy, sz];
        let (cage, rep) = Cage::new(cage(scale, &jitter)).unwrap();
        prop_assert!(!rep.flipped);
        let diag = cagecap_geom::geometry::bounding_box_diagonal(cage.positions());
        let mut pts: Vec<[f64; 3]> = ts.iter().map(|&(a, b, c)| point_in(scale, [a, b, c])).collect();
        // One point outside: MVC extrapolate with the same invariants.
        // (Far from the cage the extrapolation loses digits to cancellation.)
        let o = [out.0 * sx * 3.0, out.1 * sy * 3.0, out.2 * sz * 3.0];
        if o[0].abs() > 1.8 * sx || o[1].abs() > 1.8 * sy || o[2].abs() > 1.8 * sz {
            pts.push(o);
        } else {
            pts.push([2.5 * sx, 0.3 * sy, -0.2 * sz]);
        }
        // The cage vertices themselves: interpolation.
        pts.extend_from_slice(cage.positions());
        let w = mean_value_coordinates(&cage, &pts);
        for (i, x) in pts.iter().enumerate() {
            let r = w.row(i);
            prop_assert!((r.iter().sum::<f64>() - 1.0).abs() < 1e-12);
            let mut p = [0.0; 3];
            for (j, &v) in r.iter().enumerate() {
                for k in 0..3 { p[k] += v * cage.positions()[j][k]; }
            }
            let e = ((p[0]-x[0]).powi(2) + (p[1]-x[1]).powi(2) + (p[2]-x[2]).powi(2)).sqrt();
            prop_assert!(e <= 1e-9 * diag, "linear precision {} at {:?}", e / diag, x);
        }
        let n_in = ts.len() + 1;
        for j in 0..cage.vertex_count() {
            let r = w.row(n_in + j);
            for (k, &v) in r.iter().enumerate() {
                prop_assert_eq!(v, if k == j { 1.0 } else { 0.0 });
            }
        }
        // Inside a convex cage MVC are positive.
        for i in 0..ts.len() {
            prop_assert!(w.row(i).iter().all(|&v| v > 0.0));
        }
        // An affine map of the cage moves the points by the same map.
        let a = |x: [f64; 3]| -> [f64; 3] {
            let m = |r: usize| affine[4 * r] * x[0] + affine[4 * r + 1] * x[1] + affine[4 * r + 2] * x[2] + affine[4 * r + 3];
            [x[0] + m(0), x[1] + m(1), x[2] + m(2)]
        };
        let moved: Vec<[f64; 3]> = cage.positions().iter().map(|&x| a(x)).collect();
        let mut outp = vec![[0.0; 3]; pts.len()];
        deform(&Weights::Dense(w.clone()), &moved, &mut outp).unwrap();
        for (o, x) in outp.iter().zip(&pts) {
            let y = a(*x);
            for k in 0..3 { prop_assert!((o[k] - y[k]).abs() <= 1e-8 * diag); }
        }
        // Sparsification keeps partition of unity and linear precision.
        let (s, rep) = sparsify(&w, cage.positions(), 6).unwrap();
        prop_assert!(rep.max_precision_loss < 1e-9, "{:?}", rep);
        let d = s.to_dense();
        for i in 0..pts.len() {
            prop_assert!((d.row(i).iter().sum::<f64>() - 1.0).abs() < 1e-9);
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(6))]

    #[test]
    fn grid_coordinate_invariants(
        sx in 0.5f64..2.0, sy in 0.5f64..2.0, sz in 0.5f64..2.0,
        jitter in proptest::collection::vec(0.0f64..1.0, 6),
        ts in proptest::collection::vec((-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0), 1..10),
    ) {
        let scale = [sx, sy, sz];
        let (cage, _) = Cage::new(cage(scale, &jitter)).unwrap();
        let diag = cagecap_geom::geometry::bounding_box_diagonal(cage.positions());
        let pts: Vec<[f64; 3]> = ts.iter().map(|&(a, b, c)| point_in(scale, [a * 0.8, b * 0.8, c * 0.8])).collect();
        let opts = GridOptions { resolution: 24, ..Default::default() };
        for (harmonic, (w, rep)) in [
            (true, harmonic_coordinates(&cage, &pts, &opts).unwrap()),
            (false, biharmonic_coordinates(&cage, &pts, &opts).unwrap()),
        ] {
            if harmonic {
                prop_assert!(rep.residual <= 1e-6, "{:?}", rep);
            } else {
                let bound = cage.vertex_count() as f64 * opts.tolerance;
                prop_assert!(rep.partition_error <= bound && rep.linear_error <= bound, "{:?}", rep);
            }
            for (i, x) in pts.iter().enumerate() {
                let r = w.row(i);
                prop_assert!((r.iter().sum::<f64>() - 1.0).abs() < 1e-9);
                if harmonic { prop_assert!(r.iter().all(|&v| v >= 0.0)); }
                let mut p = [0.0; 3];
                for (j, &v) in r.iter().enumerate() {
                    for k in 0..3 { p[k] += v * cage.positions()[j][k]; }
                }
                let e = ((p[0]-x[0]).powi(2) + (p[1]-x[1]).powi(2) + (p[2]-x[2]).powi(2)).sqrt();
                // Harmonic: the embedded-boundary operator reproduces linear
                // functions exactly, so only the single-precision solve
                // (≈1e-7) is left; biharmonic: the energy vanishes on linear
                // functions, and CG leaves each weight within about the
                // tolerance, so a sum over the m cage vertices within m
                // times that.
                let tol = if harmonic { 1e-5 } else { cage.vertex_count() as f64 * opts.tolerance };
                prop_assert!(e <= tol * diag, "harmonic={} linear precision {} of diag", harmonic, e / diag);
            }
        }
    }
}
