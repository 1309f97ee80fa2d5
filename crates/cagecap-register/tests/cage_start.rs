//! Motion-aware start cages ([`cagecap_register::cage_start`]): the
//! residual `R(C)` against NumPy least squares and its exact zero, the
//! decimation's guarantees (vertex count, valid cage with the margin,
//! determinism) on a synthetic bending animation, bad input, and, in
//! release (`--ignored`), the horse-gallop / crane table of the session-6
//! pipeline against the motion-aware start.

mod common;

use cagecap_cage::{
    AutocageOptions, Cage, Weights, automatic_cage, enclosure, mean_value_coordinates,
    self_intersections,
};
use cagecap_geom::TriMesh;
use cagecap_geom::geometry::signed_volume;
use cagecap_register::cage_fit::{
    FitResidual, PlacementOptions, PlacementSamples, place_cage, placement_samples,
};
use cagecap_register::cage_start::{
    DecimationOptions, StartOptions, motion_aware_decimation, start_cage,
};

const DENSITIES: [(&str, f64, f64); 3] =
    [("100%", 1.0, 0.0), ("5%", 0.05, 0.01), ("1%", 0.01, 0.01)];

/// Checks `cage` (encloses `template` with `margin`, no self-intersection)
/// and logs its E_RMS at every density and volume ratio; returns the 100 %
/// E_RMS.
fn table(tag: &str, cage: &Cage, template: &TriMesh, frames: &[Vec<[f64; 3]>], margin: f64) -> f64 {
    let enc = enclosure(cage, template.positions());
    assert!(
        enc.encloses_all(),
        "{tag}: {} vertices outside",
        enc.outside.len()
    );
    assert!(
        enc.min_margin >= margin * (1.0 - 1e-9),
        "{tag}: margin {}",
        enc.min_margin
    );
    assert!(self_intersections(cage.positions(), cage.triangles()).is_empty());
    let vol = signed_volume(cage.mesh()) / signed_volume(template).abs();
    let values: Vec<f64> = DENSITIES
        .iter()
        .map(|&(_, f, a)| {
            let w = Weights::Dense(mean_value_coordinates(cage, template.positions()));
            common::convert_at(&w, template, cage.mesh(), frames, f, a)
                .0
                .e_rms
        })
        .collect();
    let e: Vec<String> = values.iter().map(|v| format!("{v:.3}")).collect();
    eprintln!(
        "{tag}: n={} E_RMS {} vol {vol:.2}x margin {:.5} (min {:.5})",
        cage.vertex_count(),
        e.join(" / "),
        margin,
        enc.min_margin
    );
    values[0]
}

/// The session-6 pipeline (automatic cage of `n` vertices, placed) against
/// the motion-aware start ([`start_cage`] with its defaults, placed), E_RMS
/// at every density in the log; returns the two placed 100 % E_RMS.
fn compare(name: &str, n: usize) -> Option<(f64, f64)> {
    let (template, frames) = common::capture(name)?;
    let samples = placement_samples(template.positions(), PlacementOptions::SAMPLES);
    let sampled: Vec<Vec<[f64; 3]>> = frames
        .iter()
        .map(|f| samples.indices.iter().map(|&i| f[i]).collect())
        .collect();
    let t = std::time::Instant::now();
    let options = AutocageOptions::new(n);
    let (cage, rep) = automatic_cage(&template, &options).unwrap();
    let margin = options.margin * rep.offset;
    let (placed, pr) = place_cage(
        &cage,
        template.positions(),
        &samples,
        &sampled,
        &PlacementOptions::new(n, margin),
    )
    .unwrap();
    eprintln!(
        "{name} {n}, session 6: autocage + placement {:.2}s, sample E_RMS {:.3} -> {:.3}",
        t.elapsed().as_secs_f64(),
        pr.objective_before,
        pr.objective_after
    );
    table(
        &format!("{name} {n} session-6 built"),
        &cage,
        &template,
        &frames,
        margin,
    );
    let base = table(
        &format!("{name} {n} session-6 placed"),
        &placed,
        &template,
        &frames,
        margin,
    );
    let t = std::time::Instant::now();
    let residual = FitResidual::new(template.positions(), &samples, &sampled).unwrap();
    let (start, sr) = start_cage(&template, &residual, &StartOptions::new(n)).unwrap();
    let start_seconds = t.elapsed().as_secs_f64();
    let (placed, pr) = place_cage(
        &start,
        template.positions(),
        &samples,
        &sampled,
        &PlacementOptions::new(n, sr.margin),
    )
    .unwrap();
    eprintln!(
        "{name} {n}, start cage: {:.2}s (fine cage {} vertices, decimation {:.2}s, {} evaluations, \
         {} flips), sample E_RMS {:.3} -> {:.3}; placement {:.2}s -> {:.3}",
        start_seconds,
        sr.fine.vertices,
        sr.decimation.seconds,
        sr.decimation.evaluations,
        sr.decimation.flips,
        sr.decimation.objective_before,
        sr.decimation.objective_after,
        pr.seconds,
        pr.objective_after
    );
    assert_eq!(start.vertex_count(), n);
    table(
        &format!("{name} {n} start built"),
        &start,
        &template,
        &frames,
        sr.margin,
    );
    let ours = table(
        &format!("{name} {n} start placed"),
        &placed,
        &template,
        &frames,
        sr.margin,
    );
    Some((base, ours))
}

#[test]
#[ignore = "release, about a minute: cargo test --release -p cagecap-register --test cage_start -- --ignored"]
fn horse_gallop_40_start_cage() {
    if let Some((base, ours)) = compare("horse-gallop", 40) {
        assert!(
            ours < base && ours <= 10.0,
            "horse 40: {ours} (session 6: {base})"
        );
    }
}

#[test]
#[ignore = "release, about two minutes: cargo test --release -p cagecap-register --test cage_start -- --ignored"]
fn crane_40_start_cage() {
    if let Some((base, ours)) = compare("crane", 40) {
        assert!(ours < base, "crane 40: {ours} (session 6: {base})");
    }
}

#[test]
#[ignore = "release, about two minutes: cargo test --release -p cagecap-register --test cage_start -- --ignored"]
fn horse_gallop_141_start_cage() {
    if let Some((base, ours)) = compare("horse-gallop", 141) {
        assert!(
            ours < base && ours <= 5.0,
            "horse 141: {ours} (session 6: {base})"
        );
    }
}

#[test]
#[ignore = "release, about four minutes: cargo test --release -p cagecap-register --test cage_start -- --ignored"]
fn crane_141_start_cage() {
    if let Some((base, ours)) = compare("crane", 141) {
        assert!(ours <= 6.5, "crane 141: {ours} (session 6: {base})");
    }
}

/// An ellipsoid template (642 vertices) whose right half bends about the z
/// axis through frames, and a lumpy 162-vertex sphere cage around it.
fn bending() -> (TriMesh, Cage, Vec<Vec<[f64; 3]>>) {
    let (tp, tt) = cagecap_testkit::shapes::icosphere(3, 1.0);
    let tp: Vec<[f64; 3]> = tp
        .iter()
        .map(|p| [1.6 * p[0], 0.7 * p[1], 0.6 * p[2]])
        .collect();
    let rest = TriMesh::new(tp, tt).unwrap();
    let (cp, ct) = cagecap_testkit::shapes::icosphere(2, 1.0);
    let cp: Vec<[f64; 3]> = cp
        .iter()
        .enumerate()
        .map(|(k, p)| {
            let r = 1.25 + 0.05 * (1.3 * k as f64).sin();
            [1.6 * r * p[0], 0.7 * r * p[1], 0.6 * r * p[2]]
        })
        .collect();
    let cage = Cage::new(TriMesh::new(cp, ct).unwrap()).unwrap().0;
    let frames = (0..6)
        .map(|f| {
            let angle = 0.15 * f as f64;
            rest.positions()
                .iter()
                .map(|p| {
                    // Smooth blend of a rotation about (0.4, 0, 0) for x > 0.
                    let t = ((p[0] - 0.2) / 0.6).clamp(0.0, 1.0);
                    let a = angle * t * t * (3.0 - 2.0 * t);
                    let (s, c) = a.sin_cos();
                    let x = p[0] - 0.4;
                    [0.4 + c * x - s * p[1], s * x + c * p[1], p[2]]
                })
                .collect()
        })
        .collect();
    (rest, cage, frames)
}

/// An axis-aligned box `[lo, hi]`: 8 vertices, 12 outward faces.
fn box_mesh(lo: [f64; 3], hi: [f64; 3]) -> TriMesh {
    let p = (0..8)
        .map(|k| {
            [
                if k & 1 == 0 { lo[0] } else { hi[0] },
                if k & 2 == 0 { lo[1] } else { hi[1] },
                if k & 4 == 0 { lo[2] } else { hi[2] },
            ]
        })
        .collect();
    let t = vec![
        [0, 2, 1],
        [1, 2, 3],
        [4, 5, 6],
        [5, 7, 6],
        [0, 1, 4],
        [1, 5, 4],
        [2, 6, 3],
        [3, 6, 7],
        [0, 4, 2],
        [2, 4, 6],
        [1, 3, 5],
        [3, 7, 5],
    ];
    TriMesh::new(p, t).unwrap()
}

fn sampled(frames: &[Vec<[f64; 3]>], samples: &PlacementSamples) -> Vec<Vec<[f64; 3]>> {
    frames
        .iter()
        .map(|f| samples.indices.iter().map(|&i| f[i]).collect())
        .collect()
}

#[test]
fn residual_matches_numpy_least_squares() {
    let Some(oracle) = cagecap_testkit::oracle() else {
        return;
    };
    let (rest, cage, frames) = bending();
    let samples = placement_samples(rest.positions(), 200);
    let sf = sampled(&frames, &samples);
    let residual = FitResidual::new(rest.positions(), &samples, &sf).unwrap();
    let r = residual.evaluate(&cage).unwrap();
    let points: Vec<[f64; 3]> = samples
        .indices
        .iter()
        .map(|&i| rest.positions()[i])
        .collect();
    let w = mean_value_coordinates(&cage, &points);
    let rows: Vec<Vec<f64>> = (0..w.rows).map(|i| w.row(i).to_vec()).collect();
    let answer = oracle.run(
        "W = np.array(data['W']); A = np.array(data['A']); s = np.sqrt(np.array(data['omega']))\n\
         A = np.concatenate([A[f] for f in range(A.shape[0])], axis=1)\n\
         X = np.linalg.lstsq(s[:, None] * W, s[:, None] * A, rcond=None)[0]\n\
         out(float(np.sum((s[:, None] * (A - W @ X)) ** 2)))",
        &cagecap_testkit::json!({ "W": rows, "A": sf, "omega": samples.weights }),
    );
    let expected = answer.as_f64().unwrap();
    assert!(expected > 0.0);
    // The reduction to the leading singular subspace drops at most 1e-7 of
    // ‖Ω^{1/2}A‖² (and can only lower R by that much).
    let norm: f64 = sf
        .iter()
        .flat_map(|f| f.iter().zip(&samples.weights))
        .map(|(p, w)| w * (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]))
        .sum();
    let slack = 1e-7 * norm;
    assert!(
        r <= expected * (1.0 + 1e-9) && r >= expected - slack - 1e-9 * expected,
        "R {r} against NumPy {expected} (slack {slack})"
    );
    // Without the reduction's slack it is the same number to 1e-3.
    assert!(
        (r - expected).abs() <= 1e-3 * expected,
        "R {r} against NumPy {expected}"
    );
}

#[test]
fn residual_vanishes_for_frames_made_by_the_cage() {
    let (rest, cage, _) = bending();
    let w = mean_value_coordinates(&cage, rest.positions());
    // Frames v = W(C) c_f for cages c_f twisted about x.
    let frames: Vec<Vec<[f64; 3]>> = (0..4)
        .map(|f| {
            let c: Vec<[f64; 3]> = cage
                .positions()
                .iter()
                .map(|p| {
                    let a = 0.2 * f as f64 * p[0];
                    let (s, co) = a.sin_cos();
                    [p[0], co * p[1] - s * p[2], s * p[1] + co * p[2]]
                })
                .collect();
            (0..w.rows)
                .map(|i| {
                    let mut v = [0.0; 3];
                    for (k, &wk) in w.row(i).iter().enumerate() {
                        for d in 0..3 {
                            v[d] += wk * c[k][d];
                        }
                    }
                    v
                })
                .collect()
        })
        .collect();
    let samples = placement_samples(rest.positions(), 300);
    let residual =
        FitResidual::new(rest.positions(), &samples, &sampled(&frames, &samples)).unwrap();
    let exact = residual.e_rms(residual.evaluate(&cage).unwrap());
    assert!(
        exact < 1e-6,
        "E_RMS {exact} in the cage that made the frames"
    );
    // Another cage (a box around the template) does not explain them.
    let (lo, hi) = cagecap_geom::geometry::bounding_box(cage.positions());
    let other = Cage::new(box_mesh(lo, hi)).unwrap().0;
    assert!(residual.e_rms(residual.evaluate(&other).unwrap()) > 1.0);
}

#[test]
fn decimation_keeps_a_valid_cage_and_is_deterministic() {
    let (rest, cage, frames) = bending();
    let samples = placement_samples(rest.positions(), 300);
    let residual =
        FitResidual::new(rest.positions(), &samples, &sampled(&frames, &samples)).unwrap();
    let start_margin = enclosure(&cage, rest.positions()).min_margin;
    let margin = 0.5 * start_margin;
    let options = DecimationOptions {
        vertices: 30,
        margin,
        candidates: 4,
        flip_passes: 2,
    };
    let (small, report) =
        motion_aware_decimation(&cage, rest.positions(), &residual, &options).unwrap();
    assert_eq!(small.vertex_count(), 30);
    assert_eq!(report.vertices, 30);
    assert_eq!(report.start_vertices, cage.vertex_count());
    // Closed, 2-manifold and outward (a valid Cage, not flipped), enclosing
    // the template with the margin, without self-intersections.
    let (_, check) = Cage::new(small.mesh().clone()).unwrap();
    assert!(!check.flipped);
    let enc = enclosure(&small, rest.positions());
    assert!(enc.encloses_all());
    assert!(
        enc.min_margin >= margin * (1.0 - 1e-9),
        "{} < {margin}",
        enc.min_margin
    );
    assert!(self_intersections(small.positions(), small.triangles()).is_empty());
    let r = residual.e_rms(residual.evaluate(&small).unwrap());
    assert!((r - report.objective_after).abs() <= 1e-9 * r.max(1.0));
    // Same input, same cage, on any thread count.
    let again = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap()
        .install(|| motion_aware_decimation(&cage, rest.positions(), &residual, &options))
        .unwrap()
        .0;
    assert_eq!(again, small);
}

#[test]
fn bad_input_is_an_error() {
    let (rest, cage, frames) = bending();
    let samples = placement_samples(rest.positions(), 100);
    let mut sf = sampled(&frames, &samples);
    let residual = FitResidual::new(rest.positions(), &samples, &sf).unwrap();
    // A cage that leaves the template partly outside.
    let small = Cage::new(box_mesh([-0.5; 3], [0.5; 3])).unwrap().0;
    let options = DecimationOptions {
        vertices: 6,
        margin: 0.0,
        candidates: 2,
        flip_passes: 0,
    };
    let err = motion_aware_decimation(&small, rest.positions(), &residual, &options).unwrap_err();
    assert!(err.to_string().contains("outside"), "{err}");
    // Targets below 4 vertices or no candidates.
    for (vertices, candidates) in [(3, 2), (20, 0)] {
        let o = DecimationOptions {
            vertices,
            margin: 0.0,
            candidates,
            flip_passes: 0,
        };
        assert!(motion_aware_decimation(&cage, rest.positions(), &residual, &o).is_err());
    }
    // Frames of the wrong size, non-finite positions, no frames.
    sf[2].pop();
    assert!(FitResidual::new(rest.positions(), &samples, &sf).is_err());
    sf[2].push([f64::NAN, 0.0, 0.0]);
    assert!(FitResidual::new(rest.positions(), &samples, &sf).is_err());
    assert!(FitResidual::new(rest.positions(), &samples, &[]).is_err());
    let template = rest.clone();
    let o = StartOptions {
        fine_vertices: 10,
        ..StartOptions::new(40)
    };
    assert!(start_cage(&template, &residual, &o).is_err());
}
