//! Mean value coordinates against an independent implementation: Ju,
//! Schaefer & Warren's (2005) pseudo-code as printed (arc lengths from
//! `2·asin(‖u_i − u_j‖/2)`, angles from the half-perimeter `h`, signs from
//! `det`), in NumPy, on a non-convex cage with points inside and outside.
//! Ours uses a different but equivalent form (arcs by `atan2`, spherical law
//! of cosines, a polynomial `atan`), so agreement to 1e-10 checks both.

use cagecap_cage::{Cage, mean_value_coordinates};
use cagecap_geom::TriMesh;

/// A non-convex cage: [`cagecap_testkit::shapes::l_prism`] with its top
/// lifted unevenly (`z += 0.3·x·y/4`).
fn l_prism() -> TriMesh {
    let (mut p, f) = cagecap_testkit::shapes::l_prism();
    for q in &mut p[6..] {
        q[2] += 0.3 * q[0] * q[1] / 4.0;
    }
    TriMesh::new(p, f).unwrap()
}

#[test]
fn mvc_matches_ju_2005_pseudocode() {
    let (cage, _) = Cage::new(l_prism()).unwrap();
    // 240 points in the L (both arms, near faces and the re-entrant edge)
    // and 60 outside, from a fixed low-discrepancy sequence.
    let mut pts = Vec::new();
    for i in 0..300 {
        let t = [
            (i as f64 * 0.618_033_988_75).fract(),
            (i as f64 * 0.754_877_666_2).fract(),
            (i as f64 * 0.569_840_290_9).fract(),
        ];
        if i < 240 {
            let (x, y) = if i % 2 == 0 {
                (0.02 + 1.96 * t[0], 0.02 + 0.96 * t[1])
            } else {
                (0.02 + 0.96 * t[0], 0.02 + 1.96 * t[1])
            };
            pts.push([x, y, 0.02 + 0.96 * t[2]]);
        } else {
            pts.push([3.0 * t[0] - 0.5, 3.0 * t[1] - 0.5, 2.0 + t[2]]);
        }
    }
    let w = mean_value_coordinates(&cage, &pts);
    let Some(o) = cagecap_testkit::oracle() else {
        return;
    };
    let theirs = o.run(
        r#"
V = np.array(data['V']); F = np.array(data['F']); P = np.array(data['P'])
W = np.zeros((len(P), len(V)))
for p, x in enumerate(P):
    d = np.linalg.norm(V - x, axis=1); u = (V - x) / d[:, None]
    for t in F:
        l = [np.linalg.norm(u[t[(k + 1) % 3]] - u[t[(k + 2) % 3]]) for k in range(3)]
        th = [2 * np.arcsin(l[k] / 2) for k in range(3)]
        h = sum(th) / 2
        c = [2 * np.sin(h) * np.sin(h - th[k]) / (np.sin(th[(k + 1) % 3]) * np.sin(th[(k + 2) % 3])) - 1 for k in range(3)]
        sg = np.sign(np.linalg.det(np.array([u[t[0]], u[t[1]], u[t[2]]])))
        s = [sg * np.sqrt(max(0.0, 1 - c[k] ** 2)) for k in range(3)]
        for k in range(3):
            kp, km = (k + 1) % 3, (k + 2) % 3
            W[p, t[k]] += (th[k] - c[kp] * th[km] - c[km] * th[kp]) / (d[t[k]] * np.sin(th[kp]) * s[km])
    W[p] /= W[p].sum()
out({'W': W.tolist()})
"#,
        &cagecap_testkit::json!({"V": cage.positions(), "F": cage.triangles(), "P": pts}),
    );
    let theirs = theirs["W"].as_array().unwrap();
    let mut worst = 0.0f64;
    for (i, row) in theirs.iter().enumerate() {
        for (j, v) in row.as_array().unwrap().iter().enumerate() {
            worst = worst.max((v.as_f64().unwrap() - w.row(i)[j]).abs());
        }
    }
    assert!(
        worst < 1e-10,
        "largest difference from Ju et al.'s pseudo-code: {worst:e}"
    );
}

/// A large, far-reaching cage (an elongated, 642-vertex jittered sphere)
/// seen from points deep inside: most faces subtend tiny spherical
/// triangles, where the spherical law of cosines lost up to 6e-5·diag of
/// linear precision (measured on horse-gallop in its 141-vertex cage).
#[test]
fn linear_precision_with_many_small_far_faces() {
    let mesh = cagecap_testkit::shapes::icosphere(3, 1.0);
    let pos: Vec<[f64; 3]> = mesh
        .0
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let j = 1.0 + 0.05 * ((i as f64 * 1.618).sin());
            [4.0 * p[0] * j, p[1] * j, 0.6 * p[2] * j]
        })
        .collect();
    let (cage, _) = Cage::new(TriMesh::new(pos, mesh.1).unwrap()).unwrap();
    let pts: Vec<[f64; 3]> = (0..400)
        .map(|i| {
            let t = i as f64;
            [
                3.0 * ((t * 0.618_034).fract() - 0.5) * 2.0,
                0.7 * ((t * 0.754_878).fract() - 0.5) * 2.0,
                0.4 * ((t * 0.569_840).fract() - 0.5) * 2.0,
            ]
        })
        .collect();
    let w = mean_value_coordinates(&cage, &pts);
    let diag = cagecap_geom::geometry::bounding_box_diagonal(cage.positions());
    let mut worst = 0.0f64;
    for (i, x) in pts.iter().enumerate() {
        let mut p = [0.0; 3];
        for (j, &v) in w.row(i).iter().enumerate() {
            for k in 0..3 {
                p[k] += v * cage.positions()[j][k];
            }
        }
        let e = ((p[0] - x[0]).powi(2) + (p[1] - x[1]).powi(2) + (p[2] - x[2]).powi(2)).sqrt();
        worst = worst.max(e / diag);
    }
    assert!(worst < 1e-11, "linear precision {worst:e} of diag");
}
