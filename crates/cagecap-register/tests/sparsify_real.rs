//! What sparsification costs in fidelity on a real animation (issue 4:
//! "Sparsification cost measured with MVC on horse-gallop: top-16 +2 %
//! E_RMS, top-8 +15 %, top-4 +72 %; keep the re-fit at least that good").
//!
//! Horse-gallop (48 frames) in its 141-vertex automatic cage, MVC weights,
//! every vertex constrained: E_RMS of the dense weights against the top-k
//! weights re-fitted by `sparsify` (linear precision kept). The 5 %
//! density is printed for the log. α = 1e-6 keeps cage vertices that lose
//! every weight at k = 4 or 8 determined (as `convert` does).

mod common;

use cagecap_cage::{AutocageOptions, Weights, automatic_cage, mean_value_coordinates, sparsify};

#[test]
fn horse_gallop_sparsification_cost() {
    let Some((template, frames)) = common::capture("horse-gallop") else {
        return;
    };
    let (cage, _) = automatic_cage(&template, &AutocageOptions::new(141)).unwrap();
    let dense = mean_value_coordinates(&cage, template.positions());
    // The reference increase per k at 100 % constraints.
    let reference = [(16, 0.02), (8, 0.15), (4, 0.72)];
    for (fraction, alpha) in [(1.0, 1e-6), (0.05, 0.01)] {
        let dense_weights = Weights::Dense(dense.clone());
        let base = common::convert_at(
            &dense_weights,
            &template,
            cage.mesh(),
            &frames,
            fraction,
            alpha,
        )
        .0
        .e_rms;
        for (k, allowed) in reference {
            let (s, rep) = sparsify(&dense, cage.positions(), k).unwrap();
            let sparse = Weights::Sparse(s);
            let e = common::convert_at(&sparse, &template, cage.mesh(), &frames, fraction, alpha)
                .0
                .e_rms;
            let change = e / base - 1.0;
            eprintln!(
                "horse-gallop 141, {}% constraints: dense E_RMS {base:.3}, top-{k} {e:.3} ({:+.1} %; \
                 reference +{:.0} % at 100 %), precision loss max {:.1e}·diag",
                100.0 * fraction,
                100.0 * change,
                100.0 * allowed,
                rep.max_precision_loss
            );
            if fraction == 1.0 {
                assert!(
                    change <= allowed,
                    "top-{k} raises E_RMS by {:.1} % (reference {:.0} %)",
                    100.0 * change,
                    100.0 * allowed
                );
            }
        }
    }
}
