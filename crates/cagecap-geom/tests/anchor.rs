//! Barycentric anchors: validation, position ↔ closest point, sparse weights.

use cagecap_geom::TriMesh;
use cagecap_geom::anchor::{Anchor, anchor_positions};
use cagecap_geom::bvh::TriangleBvh;
use proptest::prelude::*;

fn octahedron() -> TriMesh {
    TriMesh::new(
        vec![
            [1.0, 0.0, 0.0],
            [-1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, -1.0, 0.0],
            [0.0, 0.0, 1.0],
            [0.0, 0.0, -1.0],
        ],
        vec![
            [0, 2, 4],
            [2, 1, 4],
            [1, 3, 4],
            [3, 0, 4],
            [2, 0, 5],
            [1, 2, 5],
            [3, 1, 5],
            [0, 3, 5],
        ],
    )
    .unwrap()
}

#[test]
fn invalid_anchors_are_errors() {
    let m = octahedron();
    let e = Anchor {
        face: 8,
        bary: [1.0, 0.0, 0.0],
    }
    .position(&m)
    .unwrap_err();
    assert!(e.to_string().contains("face 8"), "{e}");
    assert!(e.to_string().contains("8 faces"), "{e}");
    let e = Anchor::new(0, [0.5, 0.5, 0.5]).unwrap_err();
    assert!(e.to_string().contains("summing to 1.5"), "{e}");
    assert!(Anchor::new(0, [f64::NAN, 0.5, 0.5]).is_err());
    assert!(
        Anchor {
            face: 0,
            bary: [0.2, f64::INFINITY, 0.0]
        }
        .weights(&m)
        .is_err()
    );
    let bvh = TriangleBvh::new(&m).unwrap();
    assert!(Anchor::from_point(&bvh, [f64::NAN, 0.0, 0.0]).is_err());
    let good = Anchor::new(3, [0.2, 0.3, 0.5]).unwrap();
    let e = anchor_positions(
        &[
            good,
            Anchor {
                face: 99,
                bary: [1.0, 0.0, 0.0],
            },
        ],
        &m,
    )
    .unwrap_err();
    assert!(e.to_string().starts_with("anchor 1:"), "{e}");
}

#[test]
fn weights_reproduce_position_on_a_deformed_frame() {
    let mut m = octahedron();
    let a = Anchor::new(5, [0.1, 0.6, 0.3]).unwrap();
    let moved: Vec<[f64; 3]> = m
        .positions()
        .iter()
        .map(|p| [2.0 * p[0] + 1.0, p[1] - p[2], 0.5 * p[2] + p[0] * p[1]])
        .collect();
    m.set_positions(moved).unwrap();
    let w = a.weights(&m).unwrap();
    assert_eq!(w.map(|x| x.0), m.triangles()[5]);
    let by_weights = [0, 1, 2].map(|k| {
        w.iter()
            .map(|&(v, b)| b * m.positions()[v as usize][k])
            .sum::<f64>()
    });
    let p = a.position(&m).unwrap();
    for k in 0..3 {
        assert!((by_weights[k] - p[k]).abs() < 1e-15);
    }
}

proptest! {
    #[test]
    fn from_point_then_position_is_the_closest_point(
        p in prop::array::uniform3(-2.0f64..2.0),
    ) {
        let m = octahedron();
        let bvh = TriangleBvh::new(&m).unwrap();
        let a = Anchor::from_point(&bvh, p).unwrap();
        a.validate(&m).unwrap();
        let c = bvh.closest_point(p).unwrap();
        let x = a.position(&m).unwrap();
        for k in 0..3 {
            prop_assert!((x[k] - c.point[k]).abs() < 1e-12);
        }
        // A point on the surface anchors to itself.
        let again = Anchor::from_point(&bvh, x).unwrap().position(&m).unwrap();
        for k in 0..3 {
            prop_assert!((again[k] - x[k]).abs() < 1e-12);
        }
    }
}
