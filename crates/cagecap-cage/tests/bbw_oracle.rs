//! Bounded biharmonic weights against libigl's `igl.bbw` (Jacobson et al.
//! 2011's own active-set solve) on a tetrahedral mesh of the same
//! non-convex cage (an L-shaped prism, 12 vertices), the cage's vertices as
//! handles and the hat functions as boundary values on every boundary
//! vertex. The discretizations differ (libigl: linear tetrahedra, the
//! bi-Laplacian `L M⁻¹ L` with natural boundary rows; ours: the grid, with
//! the mean value coordinates' normal derivative as second boundary
//! condition), so the comparison is qualitative: both non-negative, each
//! weight largest next to its own handle, the same dominant handle where
//! one clearly dominates, and close values on average.

use cagecap_cage::{Cage, GridOptions, bounded_biharmonic_weights};
use cagecap_geom::TriMesh;
use serde_json::json;

/// The L-shaped prism of [`cagecap_testkit::shapes::l_prism`].
fn l_prism() -> TriMesh {
    let (p, f) = cagecap_testkit::shapes::l_prism();
    TriMesh::new(p, f).unwrap()
}

const SCRIPT: &str = r#"
import igl
C = np.array(data["V"]); F = np.array(data["F"], dtype=np.int64)
s = data["step"]
n = [int(round(2 / s)) + 1, int(round(2 / s)) + 1, int(round(1 / s)) + 1]
idx = -np.ones(n, dtype=np.int64)
V = []
def keep(i, j):  # cube (i, j) lies in the L
    return i * s < 1 - 1e-9 or j * s < 1 - 1e-9
for k in range(n[2]):
    for j in range(n[1]):
        for i in range(n[0]):
            x, y = i * s, j * s
            if x <= 1 + 1e-9 or y <= 1 + 1e-9:
                idx[i, j, k] = len(V); V.append([x, y, k * s])
V = np.array(V)
T = []
perms = [(0,1,2),(0,2,1),(1,0,2),(1,2,0),(2,0,1),(2,1,0)]
for k in range(n[2] - 1):
    for j in range(n[1] - 1):
        for i in range(n[0] - 1):
            if not keep(i, j): continue
            for p in perms:
                c = [0, 0, 0]; tet = [idx[i, j, k]]
                for a in p:
                    c[a] += 1; tet.append(idx[i + c[0], j + c[1], k + c[2]])
                a, b, cc, d = V[tet]
                if np.dot(np.cross(b - a, cc - a), d - a) < 0: tet[1], tet[2] = tet[2], tet[1]
                T.append(tet)
T = np.array(T, dtype=np.int64)
# Boundary vertices: on a cage face; values = barycentric coordinates there.
b = []; bc = []
for vi, x in enumerate(V):
    for f in F:
        A, B, D = C[f]
        nrm = np.cross(B - A, D - A); area = np.linalg.norm(nrm); nrm /= area
        if abs(np.dot(x - A, nrm)) > 1e-9: continue
        l0 = np.dot(np.cross(D - B, x - B), nrm) / area
        l1 = np.dot(np.cross(A - D, x - D), nrm) / area
        l2 = 1 - l0 - l1
        if min(l0, l1, l2) >= -1e-9:
            row = np.zeros(len(C)); row[f] = [l0, l1, l2]
            b.append(vi); bc.append(np.clip(row, 0, 1)); break
b = np.array(b, dtype=np.int64); bc = np.array(bc)
W = igl.bbw(V, T, b, bc, partition_unity=False, max_iter=200)
W = W / W.sum(axis=1, keepdims=True)
inner = np.setdiff1d(np.arange(len(V)), b)
out({"points": V[inner].tolist(), "W": W[inner].tolist()})
"#;

#[test]
fn bounded_weights_match_libigl_bbw_qualitatively() {
    let Some(oracle) = cagecap_testkit::oracle() else {
        return;
    };
    let mesh = l_prism();
    let (cage, _) = Cage::new(mesh.clone()).unwrap();
    let m = cage.vertex_count();
    let res = oracle.run(
        SCRIPT,
        &json!({ "V": mesh.positions(), "F": mesh.triangles(), "step": 0.125 }),
    );
    let pts: Vec<[f64; 3]> = serde_json::from_value(res["points"].clone()).unwrap();
    let theirs: Vec<Vec<f64>> = serde_json::from_value(res["W"].clone()).unwrap();
    assert!(pts.len() > 500, "{} interior vertices", pts.len());
    let (ours, rep) = bounded_biharmonic_weights(
        &cage,
        &pts,
        &GridOptions {
            // Measured: mean |Δw| 0.012, max 0.099, the same dominant
            // handle at 706/706 points (0.012, 0.078, 710/710 at 49 nodes).
            resolution: 25,
            ..Default::default()
        },
    )
    .unwrap();
    let (mut sum_diff, mut max_diff) = (0.0, 0f64);
    let (mut dominant, mut agree) = (0, 0);
    for (i, t) in theirs.iter().enumerate() {
        let o = ours.row(i);
        assert!(t.iter().all(|&v| v >= -1e-6), "igl row {i}: {t:?}");
        for (a, b) in o.iter().zip(t) {
            sum_diff += (a - b).abs();
            max_diff = max_diff.max((a - b).abs());
        }
        let top = |w: &[f64]| {
            let mut idx: Vec<usize> = (0..w.len()).collect();
            idx.sort_by(|&a, &b| w[b].total_cmp(&w[a]));
            (idx[0], w[idx[0]] - w[idx[1]])
        };
        let ((jo, mo), (jt, mt)) = (top(o), top(t));
        if mo > 0.1 && mt > 0.1 {
            dominant += 1;
            agree += usize::from(jo == jt);
        }
    }
    let mean_diff = sum_diff / (theirs.len() * m) as f64;
    eprintln!(
        "bbw vs igl.bbw: {} points, mean |Δw| {mean_diff:.3}, max {max_diff:.3}, dominant handle agrees at {agree}/{dominant}; {rep:?}",
        pts.len()
    );
    // Each handle's weight peaks next to it, in both.
    for j in 0..m {
        let c = cage.positions()[j];
        let dist = |p: [f64; 3]| {
            ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2)).sqrt()
        };
        let argmax = |w: &dyn Fn(usize) -> f64| {
            (0..pts.len())
                .max_by(|&a, &b| w(a).total_cmp(&w(b)))
                .unwrap()
        };
        let io = argmax(&|i| ours.row(i)[j]);
        let it = argmax(&|i| theirs[i][j]);
        assert!(
            dist(pts[io]) < 0.35,
            "our w_{j} peaks {} away",
            dist(pts[io])
        );
        assert!(
            dist(pts[it]) < 0.35,
            "igl w_{j} peaks {} away",
            dist(pts[it])
        );
    }
    assert!(dominant > 50, "{dominant} points with a dominant handle");
    assert!(
        agree as f64 >= 0.9 * dominant as f64,
        "dominant handle agrees at {agree}/{dominant}"
    );
    assert!(mean_diff < 0.05, "mean |Δw| {mean_diff}");
}
