//! TriangleBvh: closest points, rays and winding numbers against trimesh on
//! crane frame 0 and a generated torus, plus winding-number properties.

use cagecap_geom::TriMesh;
use cagecap_geom::bvh::{TriangleBvh, closest_point_on_triangle, winding_number_exact};
use cagecap_geom::geometry::bounding_box;
use cagecap_testkit::{json, mesh_json};
use proptest::prelude::*;

fn icosphere(levels: usize) -> TriMesh {
    let (p, f) = cagecap_testkit::shapes::icosphere(levels, 1.0);
    TriMesh::new(p, f).unwrap()
}

fn torus(big: f64, r: f64, nu: u32, nv: u32) -> TriMesh {
    let (p, f) = cagecap_testkit::shapes::torus(big, r, nu, nv);
    TriMesh::new(p, f).unwrap()
}
use std::f64::consts::PI;

/// A small deterministic generator (SplitMix64), so the tests need no RNG crate.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
    fn in_box(&mut self, lo: [f64; 3], hi: [f64; 3]) -> [f64; 3] {
        [0, 1, 2].map(|k| lo[k] + (hi[k] - lo[k]) * self.next())
    }
    fn unit(&mut self) -> [f64; 3] {
        let z = 2.0 * self.next() - 1.0;
        let a = 2.0 * PI * self.next();
        let s = (1.0 - z * z).sqrt();
        [s * a.cos(), s * a.sin(), z]
    }
}

fn flipped(m: &TriMesh) -> TriMesh {
    let f = m.triangles().iter().map(|&[a, b, c]| [a, c, b]).collect();
    TriMesh::new(m.positions().to_vec(), f).unwrap()
}

fn crane() -> Option<TriMesh> {
    let path = cagecap_testkit::dataset_frame("crane", 0)?;
    Some(cagecap_geom::io::read_mesh(path).unwrap())
}

fn expanded_box(m: &TriMesh, by: f64) -> ([f64; 3], [f64; 3], f64) {
    let (lo, hi) = bounding_box(m.positions());
    let diag = ((0..3).map(|k| (hi[k] - lo[k]).powi(2)).sum::<f64>()).sqrt();
    (
        [0, 1, 2].map(|k| lo[k] - by * (hi[k] - lo[k])),
        [0, 1, 2].map(|k| hi[k] + by * (hi[k] - lo[k])),
        diag,
    )
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt()
}

#[test]
fn torus_winding_numbers_inside_outside_flipped() {
    let m = torus(1.0, 0.35, 64, 32);
    let bvh = TriangleBvh::new(&m).unwrap();
    let fb = TriangleBvh::new(&flipped(&m)).unwrap();
    let mut rng = Rng(7);
    let mut checked = 0;
    for _ in 0..2000 {
        let p = [
            3.0 * rng.next() - 1.5,
            3.0 * rng.next() - 1.5,
            rng.next() - 0.5,
        ];
        // Distance to the tube's core circle; the polygon deviates from the
        // smooth torus by < 0.01, so stay 0.03 clear of it.
        let rho = (p[0] * p[0] + p[1] * p[1]).sqrt();
        let s = ((rho - 1.0).powi(2) + p[2] * p[2]).sqrt();
        if (s - 0.35).abs() < 0.03 {
            continue;
        }
        let expect = if s < 0.35 { 1.0 } else { 0.0 };
        let w = bvh.winding_number(p);
        assert!(
            (w - expect).abs() < WINDING_TOLERANCE,
            "{p:?}: w = {w}, want {expect}"
        );
        assert!((fb.winding_number(p) + expect).abs() < WINDING_TOLERANCE);
        let e = winding_number_exact(&m, p);
        assert!(
            (e - expect).abs() < 1e-9,
            "{p:?}: exact w = {e}, want {expect}"
        );
        assert_eq!(bvh.contains(p), expect == 1.0);
        assert!(!fb.contains(p));
        checked += 1;
    }
    assert!(checked > 1500);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]
    #[test]
    fn icosphere_winding_number_is_one_inside_zero_outside(
        dir in prop::array::uniform3(-1.0f64..1.0),
        radius in 0.0f64..3.0,
    ) {
        let n = (dir[0] * dir[0] + dir[1] * dir[1] + dir[2] * dir[2]).sqrt();
        prop_assume!(n > 1e-3);
        // The subdivided icosphere lies between radius 0.99 and 1.
        prop_assume!(!(0.97..=1.02).contains(&radius));
        let p = dir.map(|c| c / n * radius);
        let expect = if radius < 0.97 { 1.0 } else { 0.0 };
        let w = sphere_bvh().0.winding_number(p);
        prop_assert!((w - expect).abs() < WINDING_TOLERANCE, "w = {} at r = {}", w, radius);
        let wf = sphere_bvh().1.winding_number(p);
        prop_assert!((wf + expect).abs() < WINDING_TOLERANCE, "flipped w = {}", wf);
        prop_assert!(sphere_bvh().0.contains(p) == (expect == 1.0));
        prop_assert!(!sphere_bvh().1.contains(p));
    }
}

fn sphere_bvh() -> &'static (TriangleBvh, TriangleBvh) {
    static S: std::sync::OnceLock<(TriangleBvh, TriangleBvh)> = std::sync::OnceLock::new();
    S.get_or_init(|| {
        let m = icosphere(3);
        (
            TriangleBvh::new(&m).unwrap(),
            TriangleBvh::new(&flipped(&m)).unwrap(),
        )
    })
}

/// The hierarchical winding number (order 2, β = 2.5) deviates from the exact
/// sum by the truncation of the far-field expansion: measured up to 1.0e-3 on
/// random points in the boxes of the torus and crane (β = 2 reached 5.3e-3)
/// (points deep inside the torus and crane, where many equally sized nodes
/// are expanded), far below the ½ margin of `contains`.
const WINDING_TOLERANCE: f64 = 5e-3;

/// The hierarchical winding number against the exact sum: within 1e-3 far
/// away (outside a ball of twice the bounding diagonal), within
/// [`WINDING_TOLERANCE`] and with the same inside/outside answer everywhere
/// else, including 1e-5·diag off the surface where the nearby triangles are
/// summed exactly.
fn check_hierarchical_against_exact(m: &TriMesh, seed: u64) {
    let bvh = TriangleBvh::new(m).unwrap();
    let (lo, hi, diag) = expanded_box(m, 0.5);
    let mut rng = Rng(seed);
    let centre = [0, 1, 2].map(|k| 0.5 * (lo[k] + hi[k]));
    for _ in 0..200 {
        let u = rng.unit();
        let s = diag * (2.0 + 3.0 * rng.next());
        let p = [0, 1, 2].map(|k| centre[k] + s * u[k]);
        let (w, e) = (bvh.winding_number(p), winding_number_exact(m, p));
        assert!((w - e).abs() < 1e-3, "far {p:?}: {w} vs {e}");
    }
    let mut worst: f64 = 0.0;
    for _ in 0..200 {
        let p = rng.in_box(lo, hi);
        let (w, e) = (bvh.winding_number(p), winding_number_exact(m, p));
        worst = worst.max((w - e).abs());
        let d = bvh.closest_point(p).unwrap().distance;
        if d > 1e-6 * diag {
            assert_eq!(w >= 0.5, e >= 0.5, "{p:?}: {w} vs {e}");
        }
    }
    assert!(worst < WINDING_TOLERANCE, "worst far-field error {worst}");
    // Points 1e-5·diag off the surface, on both sides of random faces.
    for _ in 0..200 {
        let f = (rng.next() * m.face_count() as f64) as usize;
        let c = m.face_corners(f);
        let (a, b) = (rng.next(), rng.next());
        let (a, b) = if a + b > 1.0 {
            (1.0 - a, 1.0 - b)
        } else {
            (a, b)
        };
        let e1 = [0, 1, 2].map(|k| c[1][k] - c[0][k]);
        let e2 = [0, 1, 2].map(|k| c[2][k] - c[0][k]);
        let n = [
            e1[1] * e2[2] - e1[2] * e2[1],
            e1[2] * e2[0] - e1[0] * e2[2],
            e1[0] * e2[1] - e1[1] * e2[0],
        ];
        let nn = dist(n, [0.0; 3]);
        if nn == 0.0 {
            continue;
        }
        for side in [-1.0, 1.0] {
            let p =
                [0, 1, 2].map(|k| c[0][k] + a * e1[k] + b * e2[k] + side * 1e-5 * diag * n[k] / nn);
            let (w, e) = (bvh.winding_number(p), winding_number_exact(m, p));
            assert!((w - e).abs() < WINDING_TOLERANCE, "near {p:?}: {w} vs {e}");
            assert_eq!(w >= 0.5, e >= 0.5, "near {p:?}: {w} vs {e}");
        }
    }
}

#[test]
fn hierarchical_winding_number_matches_exact_torus() {
    check_hierarchical_against_exact(&torus(1.0, 0.3, 48, 24), 11);
}

#[test]
fn hierarchical_winding_number_matches_exact_crane() {
    if let Some(m) = crane() {
        check_hierarchical_against_exact(&m, 12);
    }
}

#[test]
fn closest_point_matches_brute_force() {
    let m = torus(1.0, 0.4, 40, 20);
    let bvh = TriangleBvh::new(&m).unwrap();
    let mut rng = Rng(3);
    for _ in 0..500 {
        let p = rng.in_box([-2.0; 3], [2.0; 3]);
        let c = bvh.closest_point(p).unwrap();
        let (mut bd, mut bf) = (f64::INFINITY, 0);
        for f in 0..m.face_count() {
            let (q, _) = closest_point_on_triangle(p, m.face_corners(f));
            let d = (0..3).map(|k| (p[k] - q[k]).powi(2)).sum::<f64>();
            if d < bd {
                (bd, bf) = (d, f as u32);
            }
        }
        assert_eq!(c.distance, bd.sqrt());
        assert_eq!(c.face, bf);
        let t = m.face_corners(c.face as usize);
        let back = [0, 1, 2].map(|k| (0..3).map(|i| c.bary[i] * t[i][k]).sum::<f64>());
        assert!(dist(back, c.point) < 1e-12);
        assert!((c.bary.iter().sum::<f64>() - 1.0).abs() < 1e-12);
    }
    assert!(bvh.closest_point([f64::NAN, 0.0, 0.0]).is_none());
    let batch = bvh.closest_points(&[[0.0; 3], [3.0, 0.0, 0.0]]);
    assert_eq!(batch[1], bvh.closest_point([3.0, 0.0, 0.0]));
}

/// Closest points, first hits, all-hit counts and `contains` on 10 000 random
/// queries each, against trimesh.
fn compare_with_trimesh(m: &TriMesh, seed: u64) {
    let Some(oracle) = cagecap_testkit::oracle() else {
        return;
    };
    let bvh = TriangleBvh::new(m).unwrap();
    let (lo, hi, diag) = expanded_box(m, 0.1);
    let mut rng = Rng(seed);
    let n = 10_000;
    let points: Vec<[f64; 3]> = (0..n).map(|_| rng.in_box(lo, hi)).collect();
    // trimesh's pure-Python ray engine costs ~10 ms per ray across crane's
    // box here, so rays are fewer than the other queries.
    let n_rays = 2_000;
    let origins: Vec<[f64; 3]> = (0..n_rays).map(|_| rng.in_box(lo, hi)).collect();
    let dirs: Vec<[f64; 3]> = (0..n_rays).map(|_| rng.unit()).collect();
    let input = json!({
        "mesh": mesh_json(m.positions(), m.triangles()),
        "points": points, "origins": origins, "dirs": dirs,
    });
    let script = r#"
import trimesh
mesh = trimesh.Trimesh(np.array(data["mesh"]["V"]), np.array(data["mesh"]["F"]), process=False)
P = np.array(data["points"]); O = np.array(data["origins"]); D = np.array(data["dirs"])
cp, dist, tri = trimesh.proximity.closest_point(mesh, P)
# One all-hits call; the first hit of each ray is its nearest location.
loc, iray, itri = mesh.ray.intersects_location(O, D, multiple_hits=True)
t = np.einsum("ij,ij->i", loc - O[iray], D[iray])
first_t = np.full(len(O), np.inf); first_face = np.full(len(O), -1)
for k in np.argsort(-t):
    first_t[iray[k]] = t[k]; first_face[iray[k]] = itri[k]
first_t[first_face < 0] = -1.0
counts = np.bincount(iray, minlength=len(O))
inside = mesh.contains(P)
out({"cp": cp, "dist": dist, "tri": tri, "first_t": first_t, "first_face": first_face,
     "counts": counts, "inside": inside.astype(int)})
"#;
    let r = oracle.run(script, &input);
    let f64s = |k: &str| -> Vec<f64> {
        r[k].as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect()
    };
    let i64s = |k: &str| -> Vec<i64> {
        r[k].as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_i64().unwrap())
            .collect()
    };
    let (tdist, ttri, first_t, first_face) = (
        f64s("dist"),
        i64s("tri"),
        f64s("first_t"),
        i64s("first_face"),
    );
    let (counts, inside) = (i64s("counts"), i64s("inside"));
    let tcp: Vec<[f64; 3]> = r["cp"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| [0, 1, 2].map(|k| v[k].as_f64().unwrap()))
        .collect();

    // Closest points.
    let ours = bvh.closest_points(&points);
    let mut face_differs = 0;
    let mut trimesh_farther = 0;
    for i in 0..n {
        let c = ours[i].unwrap();
        let tol = 1e-9 * tdist[i].max(1e-9 * diag);
        assert!(
            c.distance <= tdist[i] + tol,
            "query {i}: distance {} but trimesh found {}",
            c.distance,
            tdist[i]
        );
        if c.distance < tdist[i] - tol {
            // trimesh's candidate search occasionally misses the nearest
            // face; then ours must be the brute-force minimum.
            let best = (0..m.face_count())
                .map(|f| {
                    dist(
                        closest_point_on_triangle(points[i], m.face_corners(f)).0,
                        points[i],
                    )
                })
                .fold(f64::INFINITY, f64::min);
            assert!(
                (best - c.distance).abs() <= tol,
                "query {i}: {} vs brute {best}",
                c.distance
            );
            trimesh_farther += 1;
            continue;
        }
        if c.face as i64 != ttri[i] {
            // Then the closest point is not unique: trimesh's face must be
            // exactly as close, and the two points (nearly) the same or tied.
            let (q, _) = closest_point_on_triangle(points[i], m.face_corners(ttri[i] as usize));
            let d = dist(q, points[i]);
            assert!(
                (d - c.distance).abs() <= 1e-9 * c.distance.max(1e-9 * diag),
                "query {i}: face {} at {} but trimesh face {} at {d}",
                c.face,
                c.distance,
                ttri[i]
            );
            face_differs += 1;
        } else {
            assert!(
                dist(c.point, tcp[i]) <= 1e-9 * diag,
                "query {i}: point differs"
            );
        }
    }
    // Ties (closest point on a shared edge or vertex, frequent on crane
    // where most box points are closest to a vertex) never cover every query.
    assert!(face_differs < n, "{face_differs} faces differ");
    assert!(
        trimesh_farther < n / 100,
        "trimesh farther on {trimesh_farther} queries"
    );

    // Rays: first hits and hit counts.
    let mut count_mismatch = 0;
    for i in 0..n_rays {
        let hit = bvh.ray_cast(origins[i], dirs[i], f64::INFINITY);
        match hit {
            None => assert_eq!(first_face[i], -1, "ray {i}: trimesh hits, we miss"),
            Some(h) => {
                assert!(
                    first_face[i] >= 0,
                    "ray {i}: we hit face {} at {}, trimesh misses",
                    h.face,
                    h.t
                );
                assert!(
                    (h.t - first_t[i]).abs() <= 1e-9 * h.t.max(1e-9 * diag),
                    "ray {i}: t = {} vs trimesh {}",
                    h.t,
                    first_t[i]
                );
            }
        }
        let all = bvh.ray_cast_all(origins[i], dirs[i], f64::INFINITY);
        assert!(all.windows(2).all(|w| w[0].t <= w[1].t));
        if all.len() as i64 != counts[i] {
            count_mismatch += 1;
        }
    }
    assert_eq!(
        count_mismatch, 0,
        "all-hit counts differ on {count_mismatch} rays"
    );

    // Inside/outside, away from the surface.
    let ours = bvh.contains_many(&points);
    let mut compared = 0;
    for i in 0..n {
        if tdist[i] > 1e-6 * diag {
            assert_eq!(ours[i], inside[i] == 1, "point {i} {:?}", points[i]);
            compared += 1;
        }
    }
    assert!(compared > n * 9 / 10);
    assert!(ours.iter().any(|&b| b) && ours.iter().any(|&b| !b));
}

#[test]
fn trimesh_oracle_crane() {
    if let Some(m) = crane() {
        compare_with_trimesh(&m, 21);
    }
}

#[test]
fn trimesh_oracle_torus() {
    compare_with_trimesh(&torus(1.0, 0.3, 60, 30), 22);
}

/// Outward-oriented surface of the cube [0, 1]³, each side an n×n grid of
/// squares split into two triangles: axis-aligned edges and vertices on a
/// regular grid, where rays through grid points meet edges exactly.
fn grid_cube(n: usize) -> TriMesh {
    let mut v: Vec<[f64; 3]> = Vec::new();
    let mut f = Vec::new();
    let mut index = std::collections::HashMap::new();
    let mut id = |p: [f64; 3], v: &mut Vec<[f64; 3]>| {
        let key = p.map(|c| (c * n as f64).round() as i64);
        *index.entry(key).or_insert_with(|| {
            v.push(p);
            (v.len() - 1) as u32
        })
    };
    for axis in 0..3 {
        for side in [0.0, 1.0] {
            let (u, w) = ((axis + 1) % 3, (axis + 2) % 3);
            for i in 0..n {
                for j in 0..n {
                    let corner = |di: usize, dj: usize| {
                        let mut p = [0.0; 3];
                        p[axis] = side;
                        p[u] = (i + di) as f64 / n as f64;
                        p[w] = (j + dj) as f64 / n as f64;
                        p
                    };
                    let q = [corner(0, 0), corner(1, 0), corner(1, 1), corner(0, 1)]
                        .map(|p| id(p, &mut v));
                    // (u, w, axis) is right-handed: counter-clockwise in
                    // (u, w) faces +axis, so flip on the low side.
                    if side == 1.0 {
                        f.push([q[0], q[1], q[2]]);
                        f.push([q[0], q[2], q[3]]);
                    } else {
                        f.push([q[0], q[2], q[1]]);
                        f.push([q[0], q[3], q[2]]);
                    }
                }
            }
        }
    }
    TriMesh::new(v, f).unwrap()
}

/// `contains` of closed meshes (signed ray crossings, falling back to the
/// winding number when ambiguous) against the exact winding number, on
/// random points, grid points of an axis-aligned cube (rays through its
/// edges and vertices), points on the surface and near it; plus an open
/// mesh and two overlapping closed spheres (winding number 2).
#[test]
fn contains_matches_exact_winding_number() {
    let cube = grid_cube(6);
    let vol = cagecap_geom::geometry::signed_volume(&cube);
    assert!((vol - 1.0).abs() < 1e-12, "grid cube volume {vol}");
    let torus = torus(1.0, 0.3, 40, 20);
    let sphere = icosphere(2);
    // Two spheres overlapping in a lens, as one (self-intersecting) mesh.
    let mut pos = sphere.positions().to_vec();
    pos.extend(sphere.positions().iter().map(|p| [p[0] + 0.8, p[1], p[2]]));
    let nv = sphere.vertex_count() as u32;
    let mut tris = sphere.triangles().to_vec();
    tris.extend(sphere.triangles().iter().map(|t| t.map(|i| i + nv)));
    let two = TriMesh::new(pos, tris).unwrap();
    // The torus with 10 faces removed: open, decided by the winding number.
    let open = TriMesh::new(torus.positions().to_vec(), torus.triangles()[10..].to_vec()).unwrap();
    let mut rng = Rng(31);
    for (name, m) in [
        ("cube", &cube),
        ("torus", &torus),
        ("two spheres", &two),
        ("open torus", &open),
    ] {
        let bvh = TriangleBvh::new(m).unwrap();
        let (lo, hi, _) = expanded_box(m, 0.2);
        let mut points: Vec<[f64; 3]> = (0..1500).map(|_| rng.in_box(lo, hi)).collect();
        // Grid points (on and off the surface) and vertices.
        for i in 0..=12 {
            for j in 0..=12 {
                points.push([i as f64 / 12.0, j as f64 / 12.0, 0.5]);
                points.push([0.5, i as f64 / 6.0 - 0.5, j as f64 / 6.0 - 0.5]);
            }
        }
        points.extend(m.positions().iter().step_by(7));
        let got = bvh.contains_many(&points);
        let mut inside = 0;
        for (p, &g) in points.iter().zip(&got) {
            let e = winding_number_exact(m, *p);
            let d = bvh.closest_point(*p).unwrap().distance;
            if d > 1e-9 {
                assert_eq!(g, e >= 0.5, "{name} {p:?}: exact w = {e}");
            } else if name == "open torus" {
                // On an open surface the answer is the hierarchical winding number's.
                assert_eq!(g, bvh.winding_number(*p) >= 0.5, "{name} {p:?}");
            } else {
                // On a closed surface: inside on a face (exact w = ½), the
                // hierarchical winding number's answer where every tried ray
                // grazes an edge or vertex.
                assert!(g || bvh.winding_number(*p) < 0.5, "{name} {p:?}");
            }
            inside += g as usize;
        }
        assert!(
            inside > 50 && inside < points.len() - 50,
            "{name}: {inside}"
        );
        assert_eq!(bvh.contains(p_nan()), false);
    }
    // Points on the cube's faces (off its grid lines and diagonals) are
    // inside, points just off them outside.
    let b = TriangleBvh::new(&cube).unwrap();
    for p in [
        [0.0, 0.07, 0.52],
        [1.0, 0.07, 0.52],
        [0.52, 0.07, 1.0],
        [0.31, 0.0, 0.93],
    ] {
        assert!(b.contains(p), "{p:?} on the cube");
        for k in 0..3 {
            if p[k] == 0.0 || p[k] == 1.0 {
                let mut q = p;
                q[k] += if p[k] == 0.0 { -1e-6 } else { 1e-6 };
                assert!(!b.contains(q), "{q:?} just off the cube");
                q[k] = p[k] + if p[k] == 0.0 { 1e-6 } else { -1e-6 };
                assert!(b.contains(q), "{q:?} just inside the cube");
            }
        }
    }
    let b = TriangleBvh::new(&two).unwrap();
    assert!(b.contains([0.4, 0.0, 0.0]));
    assert!((winding_number_exact(&two, [0.4, 0.0, 0.0]) - 2.0).abs() < 1e-9);
}

fn p_nan() -> [f64; 3] {
    [f64::NAN, 0.0, 0.0]
}

/// The brute-force answer with the documented tie rule: the smallest squared
/// distance, the smallest face index among equal ones.
fn brute_closest(m: &TriMesh, p: [f64; 3]) -> (f64, u32) {
    let (mut bd, mut bf) = (f64::INFINITY, 0);
    for f in 0..m.face_count() {
        let (q, _) = closest_point_on_triangle(p, m.face_corners(f));
        let d = (0..3).map(|k| (p[k] - q[k]).powi(2)).sum::<f64>();
        if d < bd {
            (bd, bf) = (d, f as u32);
        }
    }
    (bd, bf)
}

#[test]
fn closest_point_ties_go_to_the_smallest_face() {
    // Axis-aligned grid cube: queries at every vertex (distance 0 to all its
    // faces) and pushed out from the centre (closest to a corner or an edge
    // shared by several faces), plus the icosphere's vertices.
    let cube = grid_cube(3);
    let sphere = icosphere(2);
    let mut ties = 0;
    for m in [&cube, &sphere] {
        let bvh = TriangleBvh::new(m).unwrap();
        let c = [0.5, 0.5, 0.5];
        for v in m.positions() {
            for s in [0.0, 0.25, 1.0] {
                let p = [0, 1, 2].map(|k| v[k] + s * (v[k] - c[k]));
                let got = bvh.closest_point(p).unwrap();
                let (bd, bf) = brute_closest(m, p);
                assert_eq!(got.distance, bd.sqrt(), "{p:?}");
                assert_eq!(got.face, bf, "{p:?}");
                let (q, _) = closest_point_on_triangle(p, m.face_corners(bf as usize));
                let tied = (0..m.face_count()).filter(|&f| {
                    let (r, _) = closest_point_on_triangle(p, m.face_corners(f));
                    let d = (0..3).map(|k| (p[k] - r[k]).powi(2)).sum::<f64>();
                    d == bd && f as u32 != bf && r == q
                });
                ties += tied.count();
            }
        }
    }
    // Most of these queries are exact ties between several faces.
    assert!(ties > 500, "{ties} ties");
}

/// Every answer of the tree, as bits: closest points (distance, face,
/// point, barycentric coordinates), first ray hits, winding numbers (whose
/// far field depends on the tree's shape) and inside tests at `points`.
fn fingerprint(bvh: &TriangleBvh, points: &[[f64; 3]]) -> Vec<u64> {
    let mut out = Vec::new();
    for (i, &p) in points.iter().enumerate() {
        let c = bvh.closest_point(p).unwrap();
        out.push(c.distance.to_bits());
        out.push(c.face as u64);
        out.extend(c.point.iter().chain(&c.bary).map(|x| x.to_bits()));
        let dir = [1.0, 0.3 - (i % 7) as f64 * 0.1, 0.2];
        match bvh.ray_cast(p, dir, f64::INFINITY) {
            Some(h) => out.extend([h.t.to_bits(), h.face as u64]),
            None => out.push(u64::MAX),
        }
        out.push(bvh.winding_number(p).to_bits());
        out.push(bvh.contains(p) as u64);
    }
    out
}

/// The tree (built in parallel above 2 048 faces) and so every answer is the
/// same to the bit with 1, 2 and 3 threads, on a 25 600-face torus and on
/// crane frame 0.
#[test]
fn same_answers_for_any_thread_count() {
    let mut meshes = vec![("torus", torus(1.0, 0.3, 160, 80))];
    if let Some(m) = crane() {
        meshes.push(("crane", m));
    }
    for (name, m) in &meshes {
        let (lo, hi, _) = expanded_box(m, 0.2);
        let mut rng = Rng(21);
        let points: Vec<[f64; 3]> = (0..300).map(|_| rng.in_box(lo, hi)).collect();
        let mut reference: Option<Vec<u64>> = None;
        for threads in [1, 2, 3] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let print = pool.install(|| fingerprint(&TriangleBvh::new(m).unwrap(), &points));
            match &reference {
                None => reference = Some(print),
                Some(r) => assert!(*r == print, "{name}: {threads} threads differ"),
            }
        }
    }
}
