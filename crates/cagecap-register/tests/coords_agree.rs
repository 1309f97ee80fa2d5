//! Issue 7: "MVC and harmonic agree within a few percent; a larger gap is a
//! bug." Both real captures are converted with the same automatic 141-vertex
//! cage (as built, not placed: placement optimizes the cage for MVC) under
//! mean value coordinates and under harmonic coordinates on a 64-node grid,
//! at every vertex and at 5 % of them; E_RMS must agree within 5 %.
//!
//! α = 1e-6 at 100 %: harmonic weights leave cage vertices that weigh on no
//! template vertex, so the unregularized system is singular (`convert`
//! defaults to the same α for harmonic bindings).

mod common;

use cagecap_cage::{
    AutocageOptions, GridOptions, Weights, automatic_cage, harmonic_coordinates,
    mean_value_coordinates,
};

fn agree(name: &str) {
    let Some((template, frames)) = common::capture(name) else {
        return;
    };
    let (cage, _) = automatic_cage(&template, &AutocageOptions::new(141)).unwrap();
    let mvc = Weights::Dense(mean_value_coordinates(&cage, template.positions()));
    let grid = GridOptions {
        resolution: 64,
        ..Default::default()
    };
    let (harmonic, _) = harmonic_coordinates(&cage, template.positions(), &grid).unwrap();
    let harmonic = Weights::Dense(harmonic);
    for (label, fraction, alpha) in [("100%", 1.0, 1e-6), ("5%", 0.05, 0.01)] {
        let m = common::convert_at(&mvc, &template, cage.mesh(), &frames, fraction, alpha)
            .0
            .e_rms;
        let h = common::convert_at(&harmonic, &template, cage.mesh(), &frames, fraction, alpha)
            .0
            .e_rms;
        let gap = (h - m).abs() / m;
        eprintln!(
            "{name} 141 {label}: E_RMS MVC {m:.3}, harmonic-64 {h:.3}, gap {:.1} %",
            100.0 * gap
        );
        assert!(
            m.is_finite() && h.is_finite() && gap <= 0.05,
            "{name} {label}: MVC {m:.3} and harmonic {h:.3} differ by {:.1} %",
            100.0 * gap
        );
    }
}

#[test]
fn horse_gallop_mvc_and_harmonic_agree() {
    agree("horse-gallop");
}

#[test]
fn crane_mvc_and_harmonic_agree() {
    agree("crane");
}
