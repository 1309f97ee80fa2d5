use cagecap_cage::{Cage, Weights, deform, mean_value_coordinates};
use cagecap_geom::TriMesh;
use cagecap_register::fit::{
    Anchor, CageFit, CageLaplacian, FitOptions, anchor_rows, convert_frames, vertex_rows,
};
use cagecap_register::metrics::{FidelityAccumulator, fidelity};
use cagecap_register::selection::{Selection, select_constraints};

fn icosahedron(r: f64) -> TriMesh {
    let (p, f) = cagecap_testkit::shapes::icosahedron(r);
    TriMesh::new(p, f).unwrap()
}

/// A squashed icosphere: a template mesh that is not symmetric.
fn sphere(r: f64, levels: usize) -> TriMesh {
    let (mut v, f) = cagecap_testkit::shapes::icosphere(levels, r);
    for p in &mut v {
        p[1] *= 0.7;
        p[2] += 0.1 * p[0];
    }
    TriMesh::new(v, f).unwrap()
}

fn setup() -> (Cage, TriMesh, Weights) {
    let (cage, _) = Cage::new(icosahedron(2.0)).unwrap();
    let template = sphere(1.0, 2);
    let w = Weights::Dense(mean_value_coordinates(&cage, template.positions()));
    (cage, template, w)
}

fn deformed_cage(rest: &[[f64; 3]], f: usize) -> Vec<[f64; 3]> {
    let t = f as f64 * 0.3;
    rest.iter()
        .map(|p| {
            [
                p[0] + 0.2 * (t + p[1]).sin(),
                p[1] * (1.0 + 0.1 * t.cos()),
                p[2] + 0.15 * (2.0 * t + p[0]).cos(),
            ]
        })
        .collect()
}

fn rel(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
    let num: f64 = a
        .iter()
        .zip(b)
        .map(|(p, q)| (0..3).map(|c| (p[c] - q[c]).powi(2)).sum::<f64>())
        .sum();
    let den: f64 = b.iter().map(|q| q.iter().map(|x| x * x).sum::<f64>()).sum();
    (num / den).sqrt()
}

#[test]
fn round_trip_recovers_the_deforming_cage_exactly() {
    let (cage, template, w) = setup();
    let frames_cage: Vec<Vec<[f64; 3]>> =
        (0..8).map(|f| deformed_cage(cage.positions(), f)).collect();
    let frames: Vec<Vec<[f64; 3]>> = frames_cage
        .iter()
        .map(|c| {
            let mut out = vec![[0.0; 3]; template.vertex_count()];
            deform(&w, c, &mut out).unwrap();
            out
        })
        .collect();
    let all: Vec<usize> = (0..template.vertex_count()).collect();
    let fit = CageFit::new(
        vertex_rows(&w, &all).unwrap(),
        Vec::new(),
        cage.mesh(),
        FitOptions {
            alpha: 0.0,
            laplacian: CageLaplacian::Uniform,
        },
    )
    .unwrap();
    let got = convert_frames(&fit, &all, &frames).unwrap();
    // The batched path equals frame-by-frame solves.
    for (g, f) in got.iter().zip(&frames) {
        assert!(rel(g, &fit.solve(f).unwrap()) < 1e-12);
    }
    let mut recon = Vec::new();
    for (g, truth) in got.iter().zip(&frames_cage) {
        assert!(rel(g, truth) < 1e-9, "{}", rel(g, truth));
        let mut out = vec![[0.0; 3]; template.vertex_count()];
        deform(&w, g, &mut out).unwrap();
        recon.push(out);
    }
    let fid = fidelity(&template, &frames, &recon).unwrap();
    assert!(fid.e_rms < 1e-6 && fid.max_rel < 1e-9, "{fid:?}");
    // With the cotangent Laplacian as a (weak) regularizer the answer stays close.
    let fit = CageFit::new(
        vertex_rows(&w, &all).unwrap(),
        Vec::new(),
        cage.mesh(),
        FitOptions {
            alpha: 1e-4,
            laplacian: CageLaplacian::Cotangent,
        },
    )
    .unwrap();
    let got = convert_frames(&fit, &all, &frames).unwrap();
    assert!(rel(&got[3], &frames_cage[3]) < 1e-2);
    assert!(rel(&got[5], &fit.solve(&frames[5]).unwrap()) < 1e-12);
}

#[test]
fn one_anchor_drag_translates_the_cage_coherently() {
    let (cage, template, w) = setup();
    let anchor = Anchor {
        face: 17,
        bary: [0.2, 0.3, 0.5],
    };
    let rows = anchor_rows(&w, template.triangles(), &[anchor]).unwrap();
    let fit = CageFit::new(rows, Vec::new(), cage.mesh(), FitOptions::default()).unwrap();
    let t = template.triangles()[17];
    let mut p = [0.0; 3];
    for (c, b) in t.iter().zip(anchor.bary) {
        for d in 0..3 {
            p[d] += b * template.positions()[*c as usize][d];
        }
    }
    let target = [p[0] + 0.3, p[1] - 0.1, p[2] + 0.05];
    let moved = fit.solve(&[target]).unwrap();
    let mut mesh = vec![[0.0; 3]; template.vertex_count()];
    deform(&w, &moved, &mut mesh).unwrap();
    let mut q = [0.0; 3];
    for (c, b) in t.iter().zip(anchor.bary) {
        for d in 0..3 {
            q[d] += b * mesh[*c as usize][d];
        }
    }
    for d in 0..3 {
        assert!((q[d] - target[d]).abs() < 1e-9, "anchor reaches its target");
    }
    // One constraint plus the Laplacian: the cage moves rigidly by the drag.
    for (a, b) in moved.iter().zip(cage.positions()) {
        for d in 0..3 {
            assert!((a[d] - b[d] - (target[d] - p[d])).abs() < 1e-9);
        }
    }
    // Without the regularizer one anchor cannot determine 12 cage vertices.
    let rows = anchor_rows(&w, template.triangles(), &[anchor]).unwrap();
    let err = CageFit::new(
        rows,
        Vec::new(),
        cage.mesh(),
        FitOptions {
            alpha: 0.0,
            ..Default::default()
        },
    )
    .unwrap_err();
    assert!(
        err.to_string().contains("singular") || err.to_string().contains("no constraint"),
        "{err}"
    );
    // Bad anchors are errors, not panics.
    assert!(
        anchor_rows(
            &w,
            template.triangles(),
            &[Anchor {
                face: 99_999,
                bary: [1.0, 0.0, 0.0]
            }]
        )
        .is_err()
    );
    assert!(
        anchor_rows(
            &w,
            template.triangles(),
            &[Anchor {
                face: 0,
                bary: [1.0, 1.0, 0.0]
            }]
        )
        .is_err()
    );
}

#[test]
fn selections_are_deterministic_and_sized() {
    let template = sphere(1.0, 3);
    let p = template.positions();
    let n = p.len();
    for sel in [Selection::Random, Selection::Farthest, Selection::Deviation] {
        let dev: Vec<f64> = (0..n)
            .map(|i| if i % 10 == 0 { 5.0 } else { 0.01 })
            .collect();
        let a = select_constraints(p, 0.05, sel, 7, Some(&dev)).unwrap();
        let b = select_constraints(p, 0.05, sel, 7, Some(&dev)).unwrap();
        assert_eq!(a, b);
        assert_eq!(a.len(), (0.05 * n as f64).ceil() as usize);
        assert!(a.windows(2).all(|w| w[0] < w[1]));
        if sel == Selection::Deviation {
            let hot = a.iter().filter(|&&i| i % 10 == 0).count();
            assert!(
                hot * 2 > a.len(),
                "deviation favours stretching vertices: {hot}/{}",
                a.len()
            );
        }
    }
    assert_eq!(
        select_constraints(p, 1.0, Selection::Random, 0, None)
            .unwrap()
            .len(),
        n
    );
    assert!(select_constraints(p, 0.0, Selection::Random, 0, None).is_err());
    assert!(select_constraints(p, 0.1, Selection::Deviation, 0, None).is_err());
    // Farthest-point samples spread out more than random ones.
    let min_gap = |s: &[usize]| {
        let mut m = f64::INFINITY;
        for (i, &a) in s.iter().enumerate() {
            for &b in &s[i + 1..] {
                m = m.min((0..3).map(|c| (p[a][c] - p[b][c]).powi(2)).sum::<f64>());
            }
        }
        m
    };
    let far = select_constraints(p, 0.03, Selection::Farthest, 1, None).unwrap();
    let rnd = select_constraints(p, 0.03, Selection::Random, 1, None).unwrap();
    assert!(min_gap(&far) > min_gap(&rnd));
}

#[test]
fn metrics_match_their_definitions() {
    let template = sphere(1.0, 2);
    let p = template.positions().to_vec();
    let mut acc = FidelityAccumulator::new(&template).unwrap();
    acc.add_frame(&p, &p).unwrap();
    let f = acc.finish();
    assert_eq!(
        (
            f.e_rms,
            f.max_rel,
            f.edge_length_variation,
            f.volume_change_rms
        ),
        (0.0, 0.0, 0.0, 0.0)
    );
    // A uniform shift by t: E_RMS = 1000 · t/√3 · 2/diag, every distance t/diag.
    let t = 0.01;
    let shifted: Vec<[f64; 3]> = p.iter().map(|q| [q[0] + t, q[1], q[2]]).collect();
    let diag = cagecap_geom::geometry::bounding_box_diagonal(&p);
    let f = fidelity(
        &template,
        &[p.clone(), p.clone()],
        &[shifted.clone(), shifted],
    )
    .unwrap();
    assert!((f.e_rms - 1000.0 * t / 3f64.sqrt() * 2.0 / diag).abs() < 1e-9);
    assert!((f.mean_rel - t / diag).abs() < 1e-12 && (f.max_rel - t / diag).abs() < 1e-12);
    assert!(f.edge_length_variation < 1e-12 && f.volume_change_rms < 1e-12);
    // Scaling by s changes every edge by |s − 1| and the volume by s³ − 1.
    let s = 1.1;
    let scaled: Vec<[f64; 3]> = p.iter().map(|q| [q[0] * s, q[1] * s, q[2] * s]).collect();
    let f = fidelity(&template, &[p.clone()], &[scaled]).unwrap();
    assert!((f.edge_length_variation - 0.1).abs() < 1e-9);
    assert!((f.volume_change_rms - (s * s * s - 1.0)).abs() < 1e-9);
    assert!(acc.add_frame(&p[1..], &p).is_err());
}

#[test]
fn screen_drag_lands_the_grabbed_point_on_the_target_ray() {
    use cagecap_register::drag::screen_drag;
    use cagecap_vision::Camera;
    use cagecap_vision::raster::rasterize;
    let (cage, template, w) = setup();
    let camera = Camera::look_at(
        "front",
        320,
        240,
        300.0,
        [0.3, 0.2, 5.0],
        [0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
    )
    .unwrap();
    let raster = rasterize(&template, &camera);
    let (from, to) = ([150.0, 110.0], [190.0, 85.0]);
    let drag = screen_drag(&template, &camera, &raster, from, to).unwrap();
    // The target is on the target pixel's ray, at the source's depth.
    let (o, d) = camera.ray(to[0], to[1]);
    let v = [0, 1, 2].map(|k| drag.target[k] - o[k]);
    let along: f64 = (0..3).map(|k| v[k] * d[k]).sum();
    let off: f64 = (0..3)
        .map(|k| (v[k] - along * d[k]).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(off < 1e-9, "target is {off} off the ray");
    let depth = |p: [f64; 3]| camera.to_camera(p)[2];
    assert!((depth(drag.target) - depth(drag.source)).abs() < 1e-9);
    // The source is the surface point seen at the source pixel.
    let seen = camera.project(drag.source).unwrap();
    assert!((seen[0] - from[0]).abs() < 1e-3 && (seen[1] - from[1]).abs() < 1e-3);
    // CageIK with the drag: the grabbed point reaches the ray.
    let rows = anchor_rows(&w, template.triangles(), &[drag.anchor]).unwrap();
    let fit = CageFit::new(rows, Vec::new(), cage.mesh(), FitOptions::default()).unwrap();
    let moved = fit.solve(&[drag.target]).unwrap();
    let mut mesh = vec![[0.0; 3]; template.vertex_count()];
    deform(&w, &moved, &mut mesh).unwrap();
    let t = template.triangles()[drag.anchor.face as usize];
    let q = [0, 1, 2].map(|k| {
        (0..3)
            .map(|c| drag.anchor.bary[c] * mesh[t[c] as usize][k])
            .sum::<f64>()
    });
    let landed = camera.project(q).unwrap();
    assert!(
        (landed[0] - to[0]).abs() < 1e-6 && (landed[1] - to[1]).abs() < 1e-6,
        "dragged point projects to {landed:?}, not {to:?}"
    );
    // A pixel that sees no surface, or outside the image, is an error.
    let err = screen_drag(&template, &camera, &raster, [2.0, 2.0], to).unwrap_err();
    assert!(err.to_string().contains("sees no surface"), "{err}");
    assert!(screen_drag(&template, &camera, &raster, [-9.0, 2.0], to).is_err());
    assert!(screen_drag(&template, &camera, &raster, [f64::NAN, 2.0], to).is_err());
}

/// The interactive re-solve (weighted rows and the Laplacian term
/// precomputed at factorization) equals the stacked problem solved from
/// scratch with cagecap-solve, for per-anchor weights γ, two α and two
/// target sets each (1e-12 relative); a fit with another α gives another
/// cage (nothing is carried over between fits).
#[test]
fn interactive_resolve_matches_a_fresh_solve_for_every_alpha() {
    use cagecap_register::fit::{cage_laplacian, laplacian_energy};
    use cagecap_solve::{Energy, Problem, Rows, factorize};
    let (cage, template, w) = setup();
    let anchors: Vec<Anchor> = (0..5)
        .map(|k| Anchor {
            face: (k * 13 + 2) as u32,
            bary: [0.2, 0.3, 0.5],
        })
        .collect();
    let gammas = vec![1.0, 0.5, 2.0, 1.5, 0.25];
    let targets = |s: f64| -> Vec<[f64; 3]> {
        (0..5)
            .map(|k| {
                let k = k as f64;
                [0.3 * (k + s).sin(), 0.2 * (k * s).cos(), 0.1 * k - s]
            })
            .collect()
    };
    let mut previous: Option<Vec<[f64; 3]>> = None;
    for alpha in [0.01, 0.5] {
        let rows = anchor_rows(&w, template.triangles(), &anchors).unwrap();
        let opts = FitOptions {
            alpha,
            ..Default::default()
        };
        let fit = CageFit::new(rows.clone(), gammas.clone(), cage.mesh(), opts).unwrap();
        let lap = laplacian_energy(
            cage_laplacian(cage.mesh(), CageLaplacian::Uniform).unwrap(),
            cage.positions(),
            alpha,
        )
        .unwrap();
        for s in [0.0, 1.7] {
            let t = targets(s);
            let problem = Problem::new(cage.positions().len(), 3)
                .with_energy(
                    Energy::new(Rows::Sparse(rows.clone()), t.as_flattened().to_vec())
                        .with_row_weights(gammas.clone()),
                )
                .with_energy(lap.clone());
            let want: Vec<[f64; 3]> = factorize(&problem)
                .unwrap()
                .solve(&problem)
                .unwrap()
                .chunks_exact(3)
                .map(|v| [v[0], v[1], v[2]])
                .collect();
            let mut got = vec![[0.0; 3]; cage.positions().len()];
            fit.solve_into(&t, &mut got).unwrap();
            assert!(
                rel(&got, &want) < 1e-12,
                "alpha {alpha} shift {s}: {:e}",
                rel(&got, &want)
            );
            if s == 0.0 {
                if let Some(p) = &previous {
                    assert!(
                        rel(&got, p) > 1e-3,
                        "alpha {alpha} reuses another fit's term"
                    );
                }
                previous = Some(got);
            }
        }
    }
}
