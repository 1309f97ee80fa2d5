//! The compressed container: every coding round-trips within its stated
//! error, corrupt and truncated files are errors, and on the real captures
//! (141-vertex automatic cage, fixed MVC weights, all vertices constrained)
//! the size and E_RMS after decoding of each coding go to the test log.

use cagecap_cage::{AutocageOptions, Cage, Weights, automatic_cage, mean_value_coordinates};
use cagecap_geom::TriMesh;
use cagecap_geom::io::MeshSequence;
use cagecap_register::compress::{Coding, decode, encode};
use cagecap_register::fit::{
    CageFit, CageLaplacian, FitOptions, convert_frames, reconstruct_frames,
};
use cagecap_register::metrics::FidelityAccumulator;
use cagecap_register::selection::{Selection, select_constraints};

fn setup() -> (Vec<Vec<[f64; 3]>>, Weights) {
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
    (cages, w)
}

fn bbox(cages: &[Vec<[f64; 3]>]) -> ([f64; 3], [f64; 3]) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in cages.iter().flatten() {
        for d in 0..3 {
            lo[d] = lo[d].min(p[d]);
            hi[d] = hi[d].max(p[d]);
        }
    }
    (lo, hi)
}

fn rms(a: &[Vec<[f64; 3]>], b: &[Vec<[f64; 3]>]) -> f64 {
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

#[test]
fn quantized_and_delta_round_trip_within_half_a_step() {
    let (cages, w) = setup();
    let (lo, hi) = bbox(&cages);
    let q = encode(&cages, &w, 12, Coding::Quantized).unwrap();
    let d = encode(&cages, &w, 12, Coding::Delta).unwrap();
    let (dq, dd) = (decode(&q).unwrap(), decode(&d).unwrap());
    assert_eq!(dq.coding, Coding::Quantized);
    assert_eq!(dd.coding, Coding::Delta);
    assert_eq!(dq.cages.len(), cages.len());
    for (a, b) in dq.cages.iter().flatten().zip(cages.iter().flatten()) {
        for c in 0..3 {
            assert!((a[c] - b[c]).abs() <= (hi[c] - lo[c]) / 131070.0 * (1.0 + 1e-9));
        }
    }
    // Delta coding is lossless over the 16-bit integers.
    assert_eq!(dq.cages, dd.cages);
    assert!(
        dd.trajectory_bytes < dq.trajectory_bytes,
        "delta {} ≥ quantized {}",
        dd.trajectory_bytes,
        dq.trajectory_bytes
    );
    // All 12 weights kept: the weights come back to quantization error.
    let dense = w.to_dense();
    for i in 0..w.rows() {
        let (cols, vals) = dq.weights.row(i);
        assert_eq!(cols.len(), 12);
        for (&j, &v) in cols.iter().zip(vals) {
            assert!((v - dense.row(i)[j as usize]).abs() < 1e-4);
        }
    }
}

#[test]
fn pca_meets_its_tolerance_and_shrinks_with_it() {
    let (cages, w) = setup();
    let (lo, hi) = bbox(&cages);
    let diag = (0..3).map(|d| (hi[d] - lo[d]).powi(2)).sum::<f64>().sqrt();
    let mut last = usize::MAX;
    for tolerance in [1e-5, 1e-4, 1e-3, 1e-2] {
        let bytes = encode(&cages, &w, 12, Coding::Pca { tolerance }).unwrap();
        let d = decode(&bytes).unwrap();
        assert_eq!(d.coding, Coding::Pca { tolerance });
        let e = rms(&d.cages, &cages);
        assert!(
            e <= tolerance * diag,
            "tolerance {tolerance}: rms {e} > {}",
            tolerance * diag
        );
        assert!(d.trajectory_bytes <= last);
        last = d.trajectory_bytes;
        assert!(d.rank <= 36);
    }
    // A loose tolerance keeps few components.
    let d = decode(&encode(&cages, &w, 12, Coding::Pca { tolerance: 1e-2 }).unwrap()).unwrap();
    assert!(d.rank < 10, "rank {}", d.rank);
    assert!(encode(&cages, &w, 12, Coding::Pca { tolerance: 0.0 }).is_err());
    assert!(
        encode(
            &cages,
            &w,
            12,
            Coding::Pca {
                tolerance: f64::NAN
            }
        )
        .is_err()
    );
}

#[test]
fn corrupt_and_truncated_containers_are_errors() {
    let (cages, w) = setup();
    for coding in [Coding::Quantized, Coding::Delta, Coding::DEFAULT] {
        let bytes = encode(&cages, &w, 4, coding).unwrap();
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
        old[3] = b'1';
        let e = decode(&old).unwrap_err().to_string();
        assert!(e.contains("version"), "{e}");
        let mut bad = bytes.clone();
        bad[0] = b'X';
        assert!(decode(&bad).unwrap_err().to_string().contains("magic"));
        let n = bytes.len();
        let mut bad = bytes.clone();
        bad[n / 2] ^= 1;
        assert!(decode(&bad).unwrap_err().to_string().contains("checksum"));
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
    eprintln!(
        "{name}: {} frames, cage {}, raw float32 {raw} B, raw cage float32 {} B, E_RMS before coding {exact:.3}",
        frames.len(),
        cage.vertex_count(),
        cages.len() * cage.vertex_count() * 12
    );
    let mut quantized = None;
    for coding in [
        Coding::Quantized,
        Coding::Delta,
        Coding::Pca { tolerance: 1e-5 },
        Coding::Pca { tolerance: 1e-4 },
        Coding::Pca { tolerance: 1e-3 },
    ] {
        let bytes = encode(&cages, &w, 16, coding).unwrap();
        let d = decode(&bytes).unwrap();
        let after = e_rms(&Weights::Sparse(d.weights.clone()), &d.cages);
        let cage_only = e_rms(&w, &d.cages);
        eprintln!(
            "{name} {:?}: total {} B (ratio {:.1}), trajectories {} B, rank {}, E_RMS after decoding {after:.3} \
             (decoded cages with the exact weights {cage_only:.3})",
            coding,
            bytes.len(),
            raw as f64 / bytes.len() as f64,
            d.trajectory_bytes,
            d.rank
        );
        assert!(after.is_finite() && cage_only.is_finite());
        if coding == Coding::Quantized {
            quantized = Some((bytes.len(), after));
        }
        if coding == Coding::Delta {
            // Lossless over the 16-bit grid: same E_RMS, fewer bytes.
            let (size, e) = quantized.unwrap();
            assert_eq!(after, e);
            assert!(bytes.len() < size);
        }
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
