//! Conversion of the real captures (crane: 175 frames, horse-gallop: 48)
//! into cage animations at every constraint density, with automatic cages
//! whose vertices are placed to fit the animation
//! ([`cagecap_register::cage_fit::place_cage`], as `cagecap convert` does by
//! default) and mean value coordinates. E_RMS of the cage as built and as
//! placed goes to the test log; the bounds hold for the placed cage, with
//! some slack over what it reaches (issue 7's targets are reported).

mod common;

use cagecap_cage::{
    AutocageOptions, Cage, PlaybackWeights, Weights, automatic_cage, enclosure,
    mean_value_coordinates, self_intersections,
};
use cagecap_geom::TriMesh;
use cagecap_geom::geometry::signed_volume;
use cagecap_register::cage_fit::{FitResidual, PlacementOptions, place_cage, placement_samples};
use cagecap_register::cage_start::{StartOptions, start_cage};
use cagecap_register::fit::reconstruct_frames_f32;
use cagecap_register::metrics::{Fidelity, FidelityAccumulator};

const DENSITIES: [(&str, f64, f64); 3] =
    [("100%", 1.0, 0.0), ("5%", 0.05, 0.01), ("1%", 0.01, 0.01)];

fn fidelity(
    cage: &Cage,
    template: &TriMesh,
    frames: &[Vec<[f64; 3]>],
    fraction: f64,
    alpha: f64,
) -> (Fidelity, usize) {
    let w = Weights::Dense(mean_value_coordinates(cage, template.positions()));
    let (fid, count, cages) =
        common::convert_at(&w, template, cage.mesh(), frames, fraction, alpha);
    // The f32 reconstruction `cagecap convert` writes measures the same to
    // well under 1e-4 relative.
    let recon = reconstruct_frames_f32(&PlaybackWeights::new(&w).unwrap(), &cages).unwrap();
    let mut acc = FidelityAccumulator::new(template).unwrap();
    for (r, f) in recon.iter().zip(frames) {
        let r: Vec<[f64; 3]> = r.iter().map(|p| p.map(f64::from)).collect();
        acc.add_frame(f, &r).unwrap();
    }
    let f32 = acc.finish();
    let rel = |a: f64, b: f64| (a - b).abs() / b.abs();
    eprintln!(
        "  f32 reconstruction: E_RMS {:.6} (f64 {:.6}), mean_rel {:.7} ({:.7}), max_rel {:.6} ({:.6})",
        f32.e_rms, fid.e_rms, f32.mean_rel, fid.mean_rel, f32.max_rel, fid.max_rel
    );
    for (a, b) in [
        (f32.e_rms, fid.e_rms),
        (f32.mean_rel, fid.mean_rel),
        (f32.max_rel, fid.max_rel),
    ] {
        assert!(rel(a, b) < 1e-4, "f32 reconstruction {a} against f64 {b}");
    }
    (fid, count)
}

/// Converts `name` with an automatic cage of `cage_vertices`, placed to fit;
/// `bounds[k]` bounds E_RMS of the placed cage at density `DENSITIES[k]`.
fn convert(name: &str, cage_vertices: usize, bounds: &[f64]) {
    let Some((template, frames)) = common::capture(name) else {
        return;
    };
    let samples = placement_samples(template.positions(), PlacementOptions::SAMPLES);
    let sampled: Vec<Vec<[f64; 3]>> = frames
        .iter()
        .map(|f| samples.indices.iter().map(|&i| f[i]).collect())
        .collect();
    // The start `cagecap convert --cage-start auto` takes: motion-aware up
    // to `StartOptions::AUTO_MAX_VERTICES`, the automatic cage above.
    let (cage, margin, floor, volume_built) = if cage_vertices <= StartOptions::AUTO_MAX_VERTICES {
        let residual = FitResidual::new(template.positions(), &samples, &sampled).unwrap();
        let (cage, r) =
            start_cage(&template, &residual, &StartOptions::new(cage_vertices)).unwrap();
        let volume = signed_volume(cage.mesh()) / signed_volume(&template).abs();
        (cage, r.margin, r.margin, volume)
    } else {
        let options = AutocageOptions::new(cage_vertices);
        let (cage, rep) = automatic_cage(&template, &options).unwrap();
        (
            cage,
            options.margin * rep.offset,
            rep.min_margin,
            rep.volume_ratio,
        )
    };
    let (placed, report) = place_cage(
        &cage,
        template.positions(),
        &samples,
        &sampled,
        &PlacementOptions::new(cage.vertex_count(), margin),
    )
    .unwrap();
    let volume = signed_volume(placed.mesh()) / signed_volume(&template).abs();
    eprintln!(
        "{name}, cage {}: placement {} iterations ({} accepted, {} evals, rank {}, rejected {:?}) in {:.2}s, \
         sample E_RMS {:.3} -> {:.3}; volume {:.2}× -> {:.2}×",
        cage.vertex_count(),
        report.iterations,
        report.accepted,
        report.evaluations,
        report.rank,
        report.rejected,
        report.seconds,
        report.objective_before,
        report.objective_after,
        volume_built,
        volume
    );
    // The placed cage is valid around the rest template.
    let enc = enclosure(&placed, template.positions());
    assert!(
        enc.encloses_all(),
        "{name}: placed cage leaves {} vertices out",
        enc.outside.len()
    );
    assert!(enc.min_margin >= margin.min(floor) * (1.0 - 1e-9));
    assert!(self_intersections(placed.positions(), placed.triangles()).is_empty());
    for ((label, fraction, alpha), &bound) in DENSITIES.into_iter().zip(bounds) {
        let (built, _) = fidelity(&cage, &template, &frames, fraction, alpha);
        let (fid, count) = fidelity(&placed, &template, &frames, fraction, alpha);
        eprintln!(
            "{name}, cage {}, {label} constraints ({count}), α={alpha}: E_RMS {:.3} (as built {:.3}), \
             mean_rel {:.5}, max_rel {:.4}, edge var {:.4}, volume rms {:.4}",
            cage.vertex_count(),
            fid.e_rms,
            built.e_rms,
            fid.mean_rel,
            fid.max_rel,
            fid.edge_length_variation,
            fid.volume_change_rms,
        );
        assert_eq!(fid.frames, frames.len());
        assert!(
            fid.e_rms.is_finite() && fid.e_rms < bound,
            "{name} {label}: E_RMS {} ≥ {bound}",
            fid.e_rms
        );
    }
}

#[test]
fn crane_141() {
    convert("crane", 141, &[5.2, 5.4, 9.3]);
}

#[test]
fn horse_gallop_141() {
    convert("horse-gallop", 141, &[4.4, 5.5, 11.5]);
}

#[test]
fn horse_gallop_40() {
    convert("horse-gallop", 40, &[9.5, 11.5, 16.0]);
}
