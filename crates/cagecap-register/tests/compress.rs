//! The compressed container: every coding round-trips within its stated
//! mesh-space tolerance (measured here on the reconstructed meshes),
//! corrupt and truncated files are errors, and on the real captures
//! (141-vertex automatic cage, fixed MVC weights, all vertices constrained,
//! α = 0) a 2 % E_RMS budget holds and the sizes go to the test log.

use cagecap_cage::{AutocageOptions, Cage, Weights, automatic_cage, mean_value_coordinates};
use cagecap_geom::TriMesh;
use cagecap_geom::io::MeshSequence;
use cagecap_register::compress::{Coding, WeightCoding, decode, encode};
use cagecap_register::fit::{
    CageFit, CageLaplacian, FitOptions, convert_frames, reconstruct_frames,
};
use cagecap_register::metrics::FidelityAccumulator;
use cagecap_register::selection::{Selection, select_constraints};

fn setup() -> (Vec<Vec<[f64; 3]>>, Weights, Cage, Vec<[f64; 3]>) {
    let (p, f) = cagecap_testkit::shapes::icosahedron(2.0);
    let (cage, _) = Cage::new(TriMesh::new(p, f).unwrap()).unwrap();
    let (v, _) = cagecap_testkit::shapes::icosphere(2, 1.0);
    let w = Weights::Dense(mean_value_coordinates(&cage, &v));
    // 40 frames of a smooth motion with three independent time signals.
    let cages = (0..40)
        .map(|f| {
            let t = f as f64 * 0.15;
            cage.positions()
                .iter()
                .map(|p| {
                    [
                        p[0] + 0.2 * (t + p[1]).sin(),
                        p[1] * (1.0 + 0.1 * t.cos()),
                        p[2] + 0.15 * (2.0 * t + p[0]).cos(),
                    ]
                })
                .collect()
        })
        .collect();
    (cages, w, cage, v)
}

/// RMS over all coordinates between the meshes `W C_f` and `W₂ C₂_f`.
fn mesh_rms(w: &Weights, cages: &[Vec<[f64; 3]>], w2: &Weights, cages2: &[Vec<[f64; 3]>]) -> f64 {
    let a = reconstruct_frames(w, cages).unwrap();
    let b = reconstruct_frames(w2, cages2).unwrap();
    let mut s = 0.0;
    let mut count = 0;
    for (p, q) in a.iter().flatten().zip(b.iter().flatten()) {
        for d in 0..3 {
            s += (p[d] - q[d]).powi(2);
            count += 1;
        }
    }
    (s / count as f64).sqrt()
}

const CODINGS: [Coding; 3] = [Coding::Quantized, Coding::Delta, Coding::Pca];

#[test]
fn every_coding_meets_its_mesh_tolerance_and_shrinks_with_it() {
    let (cages, w, cage, points) = setup();
    let mean_value = WeightCoding::MeanValue {
        rest_cage: &cage,
        points: &points,
    };
    // 16-bit sparse weights alone move this mesh by ~2.5e-5 RMS.
    for (weights, tolerances) in [
        (mean_value, &[1e-6, 1e-5, 1e-4, 1e-3][..]),
        (WeightCoding::Sparse { keep: 6 }, &[1e-4, 1e-3][..]),
    ] {
        for coding in CODINGS {
            let mut last = usize::MAX;
            for &max_rms in tolerances {
                let e = encode(&cages, &w, weights, coding, max_rms).unwrap();
                let d = decode(&e.bytes).unwrap();
                assert_eq!(d.coding, coding);
                assert_eq!(d.max_rms, max_rms);
                assert_eq!(d.keep, e.keep);
                assert_eq!(d.cages.len(), cages.len());
                let measured = mesh_rms(&w, &cages, &d.weights, &d.cages);
                assert!(
                    measured <= max_rms,
                    "{weights:?} {coding:?} at {max_rms}: mesh RMS {measured}"
                );
                // The encoder's own figure is the same measurement.
                assert!((measured - e.mesh_rms).abs() <= 1e-9 * max_rms.max(measured));
                assert!(e.weights_rms <= e.mesh_rms * (1.0 + 1e-9));
                assert!(
                    d.trajectory_bytes <= last,
                    "{coding:?}: {} bytes at {max_rms}, {last} at a tighter tolerance",
                    d.trajectory_bytes
                );
                last = d.trajectory_bytes;
            }
        }
    }
    // A loose tolerance keeps few principal components.
    let e = encode(&cages, &w, mean_value, Coding::Pca, 1e-3).unwrap();
    assert!(e.rank < 10, "rank {}", e.rank);
    // Sparse weights start at `keep` and grow until they fit half the budget.
    let e = encode(
        &cages,
        &w,
        WeightCoding::Sparse { keep: 2 },
        Coding::Delta,
        1e-3,
    )
    .unwrap();
    assert!(e.keep > 2 && e.keep <= 12, "keep {}", e.keep);
}

#[test]
fn huge_cage_motions_keep_the_mesh_bound() {
    // One cage vertex swings 10⁴ times the cage's size, as α = 0 fits'
    // far vertices do: the bound is on the mesh whatever the cage range.
    let (mut cages, w, cage, points) = setup();
    for (f, c) in cages.iter_mut().enumerate() {
        c[0][0] += 1e4 * (f as f64 * 0.7).sin();
    }
    let weights = WeightCoding::MeanValue {
        rest_cage: &cage,
        points: &points,
    };
    for coding in CODINGS {
        let e = encode(&cages, &w, weights, coding, 1e-4).unwrap();
        let d = decode(&e.bytes).unwrap();
        let measured = mesh_rms(&w, &cages, &d.weights, &d.cages);
        assert!(measured <= 1e-4, "{coding:?}: {measured}");
    }
}

#[test]
fn bad_requests_are_errors() {
    let (cages, w, cage, points) = setup();
    let weights = WeightCoding::MeanValue {
        rest_cage: &cage,
        points: &points,
    };
    for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        assert!(encode(&cages, &w, weights, Coding::Pca, bad).is_err());
    }
    // 16-bit weights, even all 12, move the mesh far more than 1e-9.
    let e = encode(
        &cages,
        &w,
        WeightCoding::Sparse { keep: 1 },
        Coding::Delta,
        1e-9,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("loosen the tolerance"), "{e}");
    assert!(
        encode(
            &cages,
            &w,
            WeightCoding::Sparse { keep: 0 },
            Coding::Delta,
            1e-3
        )
        .is_err()
    );
    let wrong = WeightCoding::MeanValue {
        rest_cage: &cage,
        points: &points[1..],
    };
    assert!(encode(&cages, &w, wrong, Coding::Delta, 1e-3).is_err());
    assert_eq!(Coding::parse("delta").unwrap(), Coding::Delta);
    assert!(Coding::parse("zip").is_err());
    let mut short = cages.clone();
    short[3].pop();
    assert!(encode(&short, &w, weights, Coding::Pca, 1e-4).is_err());
}

#[test]
fn corrupt_and_truncated_containers_are_errors() {
    let (cages, w, cage, points) = setup();
    let mean_value = WeightCoding::MeanValue {
        rest_cage: &cage,
        points: &points,
    };
    for weights in [mean_value, WeightCoding::Sparse { keep: 4 }] {
        for coding in CODINGS {
            let bytes = encode(&cages, &w, weights, coding, 1e-3).unwrap().bytes;
            assert!(decode(&bytes).is_ok());
            for cut in (0..bytes.len()).step_by(61).chain([bytes.len() - 1]) {
                let e = decode(&bytes[..cut]).unwrap_err().to_string();
                assert!(e.contains("compressed animation: byte"), "{e}");
            }
            for at in (0..bytes.len()).step_by(37) {
                let mut bad = bytes.clone();
                bad[at] ^= 0x10;
                assert!(decode(&bad).is_err(), "{} flip at {at}", coding.name());
            }
            let mut old = bytes.clone();
            old[3] = b'2';
            let e = decode(&old).unwrap_err().to_string();
            assert!(e.contains("version '2'") && e.contains("convert"), "{e}");
            let mut bad = bytes.clone();
            bad[0] = b'X';
            assert!(decode(&bad).unwrap_err().to_string().contains("magic"));
            let n = bytes.len();
            let mut bad = bytes.clone();
            bad[n / 2] ^= 1;
            assert!(decode(&bad).unwrap_err().to_string().contains("checksum"));
        }
    }
}

fn measure(name: &str) {
    let Some(dir) = cagecap_testkit::dataset(name) else {
        return;
    };
    let seq = MeshSequence::open(&dir).unwrap();
    let template = seq.template().clone();
    let (cage, _) = automatic_cage(&template, &AutocageOptions::new(141)).unwrap();
    let w = Weights::Dense(mean_value_coordinates(&cage, template.positions()));
    let frames: Vec<Vec<[f64; 3]>> = seq.map_frames(|_, m| m.positions().to_vec()).unwrap();
    let constraints =
        select_constraints(template.positions(), 1.0, Selection::Farthest, 1, None).unwrap();
    let fit = CageFit::for_vertices(
        &w,
        &constraints,
        cage.mesh(),
        FitOptions {
            alpha: 0.0,
            laplacian: CageLaplacian::Uniform,
        },
    )
    .unwrap();
    let cages = convert_frames(&fit, &constraints, &frames).unwrap();
    let e_rms = |weights: &Weights, cages: &[Vec<[f64; 3]>]| {
        let recon = reconstruct_frames(weights, cages).unwrap();
        let mut acc = FidelityAccumulator::new(&template).unwrap();
        for (f, r) in frames.iter().zip(&recon) {
            acc.add_frame(f, r).unwrap();
        }
        acc.finish().e_rms
    };
    let exact = e_rms(&w, &cages);
    let raw = frames.len() * template.vertex_count() * 12;
    let diag = cagecap_geom::geometry::bounding_box_diagonal(template.positions());
    // E_RMS may rise by at most 2 %: max_rms = 0.02 · E_RMS · diag / 2000.
    let max_rms = 0.02 * exact * diag / 2000.0;
    eprintln!(
        "{name}: {} frames, cage {}, raw float32 {raw} B, raw cage float32 {} B, \
         E_RMS before coding {exact:.3}, mesh tolerance {max_rms:.3e} (2 %)",
        frames.len(),
        cage.vertex_count(),
        cages.len() * cage.vertex_count() * 12
    );
    let weights = WeightCoding::MeanValue {
        rest_cage: &cage,
        points: template.positions(),
    };
    for coding in CODINGS {
        let e = encode(&cages, &w, weights, coding, max_rms).unwrap();
        let d = decode(&e.bytes).unwrap();
        let after = e_rms(&d.weights, &d.cages);
        let measured = mesh_rms(&w, &cages, &d.weights, &d.cages);
        eprintln!(
            "{name} {coding:?}: total {} B (ratio {:.1}), weights {} B, trajectories {} B, rank {}, \
             E_RMS after decoding {after:.3}, mesh RMS to the fit {measured:.3e} (weights alone {:.3e})",
            e.bytes.len(),
            raw as f64 / e.bytes.len() as f64,
            d.weight_bytes,
            d.trajectory_bytes,
            d.rank,
            e.weights_rms
        );
        assert!(
            measured <= max_rms,
            "{name} {coding:?}: {measured} > {max_rms}"
        );
        assert!(
            after <= 1.02 * exact,
            "{name} {coding:?}: E_RMS {exact} → {after}"
        );
        assert!(
            e.bytes.len() * 20 < raw,
            "{name} {coding:?}: ratio under 20"
        );
    }
}
#[test]
fn crane_sizes_and_e_rms_after_decoding() {
    measure("crane");
}

#[test]
fn horse_gallop_sizes_and_e_rms_after_decoding() {
    measure("horse-gallop");
}
