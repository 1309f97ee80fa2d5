//! Analytic shapes seen by synthetic rigs: the carved hull contains the
//! shape, and the smoothed hull surface approaches it as resolution grows.

use cagecap_geom::TriMesh;
use cagecap_geom::topology::Topology;
use cagecap_vision::surface::SmoothingOptions;
use cagecap_vision::{
    Camera, Mask, carve, polygonize, render_silhouette, silhouette_aware_smoothing,
};

/// 12 cameras: three rings at −30°, 0°, +40° elevation, looking at the origin.
fn rig() -> Vec<Camera> {
    (0..12)
        .map(|i| {
            let az = std::f64::consts::TAU * (i % 4) as f64 / 4.0 + 0.3 * (i / 4) as f64;
            let el = [-30f64, 0.0, 40.0][i / 4].to_radians();
            let d = 6.0;
            let eye = [
                d * el.cos() * az.cos(),
                d * el.sin(),
                d * el.cos() * az.sin(),
            ];
            Camera::look_at(
                &format!("c{i}"),
                320,
                240,
                260.0,
                eye,
                [0.0; 3],
                [0.0, 1.0, 0.0],
            )
            .unwrap()
        })
        .collect()
}

/// Mask of the pixels whose centre ray hits the shape (`hit(origin, dir)`).
fn ray_mask(cam: &Camera, hit: impl Fn([f64; 3], [f64; 3]) -> bool) -> Mask {
    let mut m = Mask::new(cam.width, cam.height);
    for v in 0..cam.height {
        for u in 0..cam.width {
            let (o, d) = cam.ray(u as f64, v as f64);
            if hit(o, d) {
                m.set(u, v, true);
            }
        }
    }
    m
}

fn sphere_hit(r: f64) -> impl Fn([f64; 3], [f64; 3]) -> bool {
    move |o, d| {
        let b = o[0] * d[0] + o[1] * d[1] + o[2] * d[2];
        let c = o[0] * o[0] + o[1] * o[1] + o[2] * o[2] - r * r;
        b * b - c >= 0.0 && -b + (b * b - c).max(0.0).sqrt() > 0.0
    }
}

fn box_hit(h: [f64; 3]) -> impl Fn([f64; 3], [f64; 3]) -> bool {
    move |o, d| {
        let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
        for a in 0..3 {
            let (ta, tb) = ((-h[a] - o[a]) / d[a], (h[a] - o[a]) / d[a]);
            t0 = t0.max(ta.min(tb));
            t1 = t1.min(ta.max(tb));
        }
        t0 <= t1
    }
}

fn torus_mesh(rr: f64, r: f64, n: usize) -> TriMesh {
    let mut p = Vec::new();
    let mut t = Vec::new();
    for i in 0..n {
        let a = std::f64::consts::TAU * i as f64 / n as f64;
        for j in 0..n {
            let b = std::f64::consts::TAU * j as f64 / n as f64;
            p.push([
                (rr + r * b.cos()) * a.cos(),
                r * b.sin(),
                (rr + r * b.cos()) * a.sin(),
            ]);
            let q = |i: usize, j: usize| ((i % n) * n + j % n) as u32;
            t.push([q(i, j), q(i, j + 1), q(i + 1, j)]);
            t.push([q(i + 1, j), q(i, j + 1), q(i + 1, j + 1)]);
        }
    }
    TriMesh::new(p, t).unwrap()
}

/// Carves at each resolution; checks containment of `surface_points` and
/// returns the mean `|distance|` of the smoothed hull vertices to the shape.
fn run(
    cams: &[Camera],
    masks: &[Mask],
    surface_points: &[[f64; 3]],
    dist: impl Fn([f64; 3]) -> f64,
) -> Vec<f64> {
    [24usize, 48]
        .iter()
        .map(|&res| {
            let grid = carve(cams, masks, res, None).unwrap();
            let missing = surface_points
                .iter()
                .filter(|&&p| !grid.occupied_near(p, 1.0))
                .count();
            assert_eq!(missing, 0, "{res}: {missing} shape points outside the hull");
            let raw = polygonize(&grid).unwrap();
            let topo = Topology::new(&raw);
            assert!(topo.is_closed() && topo.is_manifold());
            let s = silhouette_aware_smoothing(
                &raw,
                cams,
                masks,
                grid.spacing,
                &SmoothingOptions::default(),
            )
            .unwrap();
            s.positions().iter().map(|&p| dist(p).abs()).sum::<f64>() / s.vertex_count() as f64
        })
        .collect()
}

#[test]
fn sphere_box_and_torus_hulls_contain_the_shape_and_converge() {
    let cams = rig();
    // Sphere of radius 1.
    let masks: Vec<Mask> = cams.iter().map(|c| ray_mask(c, sphere_hit(1.0))).collect();
    let pts: Vec<[f64; 3]> = (0..2000)
        .map(|i| {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / 2000.0;
            let a = i as f64 * 2.399963229728653;
            let r = (1.0 - z * z).sqrt();
            [r * a.cos(), z, r * a.sin()]
        })
        .collect();
    let e = run(&cams, &masks, &pts, |p| {
        (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() - 1.0
    });
    eprintln!("sphere mean |distance| at 24, 48: {e:?}");
    assert!(e[1] < e[0] && e[1] < 0.1, "sphere: {e:?}");

    // Box with half sizes (0.9, 0.6, 0.4).
    let h = [0.9, 0.6, 0.4];
    let masks: Vec<Mask> = cams.iter().map(|c| ray_mask(c, box_hit(h))).collect();
    let mut pts = Vec::new();
    for i in 0..=10 {
        for j in 0..=10 {
            let (a, b) = (i as f64 / 5.0 - 1.0, j as f64 / 5.0 - 1.0);
            for s in [-1.0, 1.0] {
                pts.push([s * h[0], a * h[1], b * h[2]]);
                pts.push([a * h[0], s * h[1], b * h[2]]);
                pts.push([a * h[0], b * h[1], s * h[2]]);
            }
        }
    }
    let box_dist = |p: [f64; 3]| {
        let q = [0, 1, 2].map(|a| p[a].abs() - h[a]);
        let outside = q.iter().map(|v| v.max(0.0).powi(2)).sum::<f64>().sqrt();
        outside + q.iter().copied().fold(f64::NEG_INFINITY, f64::max).min(0.0)
    };
    let e = run(&cams, &masks, &pts, box_dist);
    eprintln!("box mean |distance| at 24, 48: {e:?}");
    assert!(e[1] < e[0] && e[1] < 0.1, "box: {e:?}");

    // Torus R = 0.8, r = 0.3, rendered by the rasterizer from a fine mesh.
    let torus = torus_mesh(0.8, 0.3, 96);
    let masks: Vec<Mask> = cams.iter().map(|c| render_silhouette(&torus, c)).collect();
    let e = run(&cams, &masks, torus.positions(), |p| {
        let q = (p[0] * p[0] + p[2] * p[2]).sqrt() - 0.8;
        (q * q + p[1] * p[1]).sqrt() - 0.3
    });
    eprintln!("torus mean |distance| at 24, 48: {e:?}");
    assert!(e[1] < e[0], "torus: {e:?}");
}

#[test]
fn carving_rejects_bad_requests() {
    let cams = rig();
    let masks: Vec<Mask> = cams.iter().map(|c| ray_mask(c, sphere_hit(1.0))).collect();
    let e = carve(&cams, &masks[..5], 32, None).unwrap_err().to_string();
    assert!(e.contains("12 cameras, 5 masks"), "{e}");
    let mut bad = masks.clone();
    bad[3] = Mask::new(100, 50);
    let e = carve(&cams, &bad, 32, None).unwrap_err().to_string();
    assert!(e.contains("c3") && e.contains("100x50"), "{e}");
    let mut bad = masks.clone();
    bad[7] = Mask::new(320, 240);
    let e = carve(&cams, &bad, 32, None).unwrap_err().to_string();
    assert!(e.contains("c7") && e.contains("empty"), "{e}");
    let e = carve(&cams, &masks, 2, None).unwrap_err().to_string();
    assert!(e.contains("resolution"), "{e}");
    // A box far behind every camera is seen by none.
    let e = carve(&cams, &masks, 32, Some(([100.0; 3], [101.0; 3])))
        .unwrap_err()
        .to_string();
    assert!(e.contains("sees nothing"), "{e}");
    // Masks swapped between cameras so the cones miss each other.
    let mut off: Vec<Mask> = cams
        .iter()
        .map(|c| {
            let mut m = Mask::new(c.width, c.height);
            m.set(2, 2, true);
            m
        })
        .collect();
    off[0] = masks[0].clone();
    let e = carve(&cams, &off, 32, None).unwrap_err().to_string();
    assert!(e.contains("do not intersect"), "{e}");
}
