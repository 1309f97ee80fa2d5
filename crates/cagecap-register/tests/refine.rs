//! `--refine` (beyond the book): the exact simplex least squares against a
//! brute force over supports, and the refinement of horse-gallop at the
//! issue's per-frame parameter counts (E_RMS per iteration in the log).

use cagecap_cage::{AutocageOptions, Weights, automatic_cage, mean_value_coordinates};
use cagecap_geom::io::MeshSequence;
use cagecap_register::refine::{
    MAX_HANDLES, RefineOptions, allowed_handles, refine, simplex_least_squares,
};
use faer::linalg::solvers::Solve;
use proptest::prelude::*;

/// ½ wᵀ h w − gᵀ w.
fn objective(h: &[f64], g: &[f64], w: &[f64]) -> f64 {
    let k = g.len();
    let mut e = 0.0;
    for a in 0..k {
        for b in 0..k {
            e += 0.5 * w[a] * h[a * k + b] * w[b];
        }
        e -= g[a] * w[a];
    }
    e
}

/// Minimum over every support S of the equality-constrained optimum on S
/// that is feasible (all weights ≥ 0): the exact answer for small k.
fn brute_force(h: &[f64], g: &[f64]) -> (Vec<f64>, f64) {
    let k = g.len();
    let mut best = (vec![0.0; k], f64::INFINITY);
    for mask in 1u32..(1 << k) {
        let s: Vec<usize> = (0..k).filter(|&a| mask & (1 << a) != 0).collect();
        let m = s.len() + 1;
        // KKT [h_SS 1; 1ᵀ 0] by faer's LU.
        let a = faer::Mat::<f64>::from_fn(m, m, |r, c| match (r < s.len(), c < s.len()) {
            (true, true) => h[s[r] * k + s[c]],
            (true, false) | (false, true) => 1.0,
            _ => 0.0,
        });
        let b = faer::Mat::<f64>::from_fn(m, 1, |r, _| if r < s.len() { g[s[r]] } else { 1.0 });
        let x = a.partial_piv_lu().solve(&b);
        let mut w = vec![0.0f64; k];
        for (r, &i) in s.iter().enumerate() {
            w[i] = x[(r, 0)];
        }
        if w.iter().all(|&v| v >= -1e-12 && v.is_finite()) {
            let e = objective(h, g, &w);
            if e < best.1 {
                best = (w, e);
            }
        }
    }
    best
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]
    #[test]
    fn simplex_least_squares_is_the_exact_optimum(
        k in 1usize..=6,
        frames in 1usize..12,
        seed in any::<u64>(),
    ) {
        // x_a: k trajectories of 3·frames coordinates, y a target.
        let mut s = seed | 1;
        let mut rnd = || {
            s ^= s << 13; s ^= s >> 7; s ^= s << 17;
            (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let d = 3 * frames;
        let x: Vec<Vec<f64>> = (0..k).map(|_| (0..d).map(|_| rnd()).collect()).collect();
        let y: Vec<f64> = (0..d).map(|_| 0.7 * rnd()).collect();
        let h: Vec<f64> = (0..k * k)
            .map(|ab| (0..d).map(|t| x[ab / k][t] * x[ab % k][t]).sum())
            .collect();
        let g: Vec<f64> = (0..k).map(|a| (0..d).map(|t| x[a][t] * y[t]).sum()).collect();
        let mut w = vec![0.0; k];
        simplex_least_squares(&h, &g, &mut w);
        prop_assert!(w.iter().all(|&v| v >= 0.0), "negative weight {w:?}");
        prop_assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        let (_, e_best) = brute_force(&h, &g);
        let e = objective(&h, &g, &w);
        prop_assert!(e <= e_best + 1e-9 * (1.0 + e_best.abs()), "ours {e}, exact {e_best}");
    }
}

fn refine_horse(cage_vertices: usize, bound: f64) {
    let Some(dir) = cagecap_testkit::dataset("horse-gallop") else {
        return;
    };
    let seq = MeshSequence::open(&dir).unwrap();
    let template = seq.template().clone();
    let (cage, _) = automatic_cage(&template, &AutocageOptions::new(cage_vertices)).unwrap();
    let w = Weights::Dense(mean_value_coordinates(&cage, template.positions()));
    let frames: Vec<Vec<[f64; 3]>> = seq.map_frames(|_, m| m.positions().to_vec()).unwrap();
    let all: Vec<usize> = (0..template.vertex_count()).collect();
    let options = RefineOptions::default();
    let t = std::time::Instant::now();
    let mut log = Vec::new();
    let r = refine(
        &template,
        cage.mesh(),
        &w,
        &all,
        &frames,
        &options,
        &mut |i, e| log.push((i, e)),
    )
    .unwrap();
    let seconds = t.elapsed().as_secs_f64();
    eprintln!(
        "horse-gallop refine, cage {} ({} floats/frame): E_RMS {:.3} → {:.3} in {} iterations, {seconds:.2} s (debug profile); per iteration {:?}",
        cage.vertex_count(),
        3 * cage.vertex_count(),
        r.e_rms[0],
        r.e_rms[r.best_iteration],
        r.e_rms.len() - 1,
        log.iter()
            .map(|(_, e)| (e * 1000.0).round() / 1000.0)
            .collect::<Vec<_>>()
    );
    let e = r.e_rms[r.best_iteration];
    assert!(r.best_iteration >= 1 && r.e_rms.iter().all(|&x| x >= e) && e < r.e_rms[0]);
    let handles =
        allowed_handles(&w, template.positions(), cage.positions(), options.handles).unwrap();
    let k = options.handles;
    for i in 0..template.vertex_count() {
        let (c, v) = r.weights.row(i);
        assert!(c.len() <= MAX_HANDLES && !c.is_empty());
        assert!(v.iter().all(|&x| x > 0.0));
        assert!(
            (v.iter().sum::<f64>() - 1.0).abs() < 1e-9,
            "row {i} sums to {}",
            v.iter().sum::<f64>()
        );
        assert!(
            c.iter().all(|j| handles[i * k..(i + 1) * k].contains(j)),
            "row {i} not local"
        );
    }
    assert!(e < bound, "refined E_RMS {e} ≥ {bound}");
}

#[test]
fn horse_gallop_refine_40() {
    refine_horse(40, 5.65);
}
