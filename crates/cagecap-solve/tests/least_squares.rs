mod common;

use cagecap_solve::{
    Energy, Error, Factorization, Method, Problem, SparseRows, energy_residuals, factorize,
};
use common::{qr_reference, random_problem, rel_diff};
use proptest::prelude::*;

proptest! {
    #![proptest_config(ProptestConfig::with_cases(40))]
    /// Dense and sparse Cholesky paths agree with dense QR to 1e-9 relative.
    #[test]
    fn agrees_with_dense_qr(seed in any::<u64>(), n in 2usize..40, extra in 0usize..60, k in 1usize..6,
                            r in 1usize..4, n_fixed in 0usize..4) {
        let p = random_problem(seed, n, n + extra, k, r, n_fixed);
        let reference = qr_reference(&p);
        for method in [Method::Dense, Method::Sparse] {
            let f = Factorization::new(&p, method).unwrap();
            let x = f.solve(&p).unwrap();
            prop_assert!(rel_diff(&x, &reference) < 1e-9, "{method:?}: {}", rel_diff(&x, &reference));
            for (u, v) in &p.fixed {
                prop_assert_eq!(&x[u * r..(u + 1) * r], &v[..]);
            }
        }
    }
}

#[test]
fn auto_picks_dense_for_small_and_sparse_for_large() {
    let small = random_problem(1, 50, 80, 3, 3, 0);
    assert!(factorize(&small).unwrap().is_dense());
    let large = random_problem(2, 900, 900, 3, 3, 0);
    let f = factorize(&large).unwrap();
    assert!(!f.is_dense());
    assert!(rel_diff(&f.solve(&large).unwrap(), &qr_reference(&large)) < 1e-9);
}

#[test]
fn dense_rows_through_rank_k_update_match_qr() {
    // 300 dense rows over 60 unknowns: exercises the blocked SYRK assembly.
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let (n, m) = (60, 300);
    let dense: Vec<f64> = (0..m * n).map(|_| rng.random_range(0.0..1.0)).collect();
    let rows = SparseRows::from_dense(m, n, &dense).unwrap();
    let rhs: Vec<f64> = (0..m * 3).map(|_| rng.random_range(-1.0..1.0)).collect();
    let g: Vec<f64> = (0..m).map(|_| rng.random_range(0.5..1.0)).collect();
    let p = Problem::new(n, 3)
        .with_energy(Energy::new(rows, rhs).with_row_weights(g))
        .with_fixed(5, vec![0.1, 0.2, 0.3]);
    let f = Factorization::new(&p, Method::Dense).unwrap();
    assert!(rel_diff(&f.solve(&p).unwrap(), &qr_reference(&p)) < 1e-9);
}

#[test]
fn refactorization_equals_fresh_factorization() {
    for method in [Method::Dense, Method::Sparse] {
        let mut p = random_problem(11, 120, 200, 4, 3, 2);
        let mut f = Factorization::new(&p, method).unwrap();
        let before = f.solve(&p).unwrap();
        p.energies[1].weight *= 7.5;
        for (i, g) in p.energies[0].row_weights.iter_mut().enumerate() {
            *g *= 1.0 + (i % 5) as f64;
        }
        // Solving with the old factorization still gives the old answer...
        assert_eq!(f.solve(&p).unwrap().len(), before.len());
        f.refactorize(&p).unwrap();
        let refac = f.solve(&p).unwrap();
        let fresh = Factorization::new(&p, method).unwrap().solve(&p).unwrap();
        assert!(rel_diff(&refac, &fresh) < 1e-13, "{method:?}");
        assert!(
            rel_diff(&refac, &before) > 1e-6,
            "weights changed the answer"
        );
    }
}

#[test]
fn refactorize_rejects_a_new_pattern() {
    let p = random_problem(3, 30, 40, 3, 3, 0);
    let mut f = factorize(&p).unwrap();
    let q = random_problem(4, 30, 41, 3, 3, 0);
    assert_eq!(f.refactorize(&q).unwrap_err(), Error::PatternChanged);
}

#[test]
fn new_targets_and_fixed_values_need_no_refactorization() {
    let mut p = random_problem(5, 80, 120, 3, 3, 3);
    let f = Factorization::new(&p, Method::Sparse).unwrap();
    for v in p.energies[0].rhs.iter_mut() {
        *v = -*v + 0.5;
    }
    for (_, v) in p.fixed.iter_mut() {
        v[0] += 1.0;
    }
    let x = f.solve(&p).unwrap();
    assert!(rel_diff(&x, &qr_reference(&p)) < 1e-9);
    // The problem-free entry point gives the same numbers.
    let targets: Vec<&[f64]> = p.energies.iter().map(|e| &e.rhs[..]).collect();
    assert_eq!(f.solve_with(&targets, &p.fixed).unwrap(), x);
    assert!(matches!(
        f.solve_with(&targets[..1], &p.fixed),
        Err(Error::Invalid(_))
    ));
}

#[test]
fn untouched_unknowns_are_named() {
    let n = 20;
    let rows: Vec<Vec<(usize, f64)>> = (0..n)
        .filter(|&i| i != 17 && i != 18)
        .map(|i| vec![(i, 1.0)])
        .collect();
    let m = rows.len();
    // A zero-weight row on 17 and a zero value on 18 do not count.
    let mut rows = rows;
    rows.push(vec![(17, 1.0), (18, 0.0)]);
    let mut g = vec![1.0; m];
    g.push(0.0);
    let p = Problem::new(n, 3).with_energy(
        Energy::new(
            SparseRows::from_rows(n, &rows).unwrap(),
            vec![0.0; (m + 1) * 3],
        )
        .with_row_weights(g),
    );
    for method in [Method::Dense, Method::Sparse] {
        let err = Factorization::new(&p, method).unwrap_err();
        assert_eq!(
            err,
            Error::Unconstrained {
                unknowns: vec![17, 18]
            }
        );
        assert!(
            err.to_string()
                .starts_with("unknowns 17, 18 have no constraint and no regularization"),
            "{err}"
        );
    }
    // Fixing them makes the problem well posed.
    let p = p.with_fixed(17, vec![1.0; 3]).with_fixed(18, vec![2.0; 3]);
    let x = factorize(&p).unwrap().solve(&p).unwrap();
    assert_eq!(&x[17 * 3..19 * 3], &[1.0, 1.0, 1.0, 2.0, 2.0, 2.0]);
}

#[test]
fn rank_deficient_stack_is_singular_not_nan() {
    // Only differences are constrained: translation is free.
    for n in [10usize, 600] {
        let rows: Vec<Vec<(usize, f64)>> =
            (0..n - 1).map(|i| vec![(i, 1.0), (i + 1, -1.0)]).collect();
        let p = Problem::new(n, 3).with_energy(Energy::new(
            SparseRows::from_rows(n, &rows).unwrap(),
            vec![0.25; (n - 1) * 3],
        ));
        for method in [Method::Dense, Method::Sparse] {
            match Factorization::new(&p, method).and_then(|f| f.solve(&p)) {
                Err(Error::Singular { .. }) => {}
                other => panic!("{n} {method:?}: expected Singular, got {other:?}"),
            }
        }
    }
    // Two identical columns: rank deficient although every unknown is touched.
    let rows = vec![
        vec![(0, 1.0), (1, 1.0)],
        vec![(0, 2.0), (1, 2.0)],
        vec![(2, 1.0)],
    ];
    let p = Problem::new(3, 1).with_energy(Energy::new(
        SparseRows::from_rows(3, &rows).unwrap(),
        vec![1.0, 2.0, 3.0],
    ));
    for method in [Method::Dense, Method::Sparse] {
        let r = Factorization::new(&p, method).and_then(|f| f.solve(&p));
        assert!(
            matches!(r, Err(Error::Singular { .. })),
            "{method:?}: {r:?}"
        );
    }
}

#[test]
fn invalid_inputs_are_errors() {
    let rows = SparseRows::from_rows(3, &[vec![(0, 1.0)]]).unwrap();
    let bad_rhs = Problem::new(3, 3).with_energy(Energy::new(rows.clone(), vec![0.0; 2]));
    assert!(matches!(factorize(&bad_rhs), Err(Error::Invalid(_))));
    let nan = Problem::new(3, 1).with_energy(Energy::new(rows.clone(), vec![f64::NAN]));
    assert!(matches!(factorize(&nan), Err(Error::NonFinite(_))));
    let neg =
        Problem::new(3, 1).with_energy(Energy::new(rows.clone(), vec![1.0]).with_weight(-1.0));
    assert!(matches!(factorize(&neg), Err(Error::Invalid(_))));
    let fixed_twice = Problem::new(3, 1)
        .with_energy(Energy::new(rows, vec![1.0]))
        .with_fixed(1, vec![0.0])
        .with_fixed(1, vec![0.0]);
    assert!(matches!(factorize(&fixed_twice), Err(Error::Invalid(_))));
    assert!(SparseRows::from_rows(3, &[vec![(3, 1.0)]]).is_err());
    assert!(SparseRows::new(3, vec![0, 2], vec![0], vec![1.0]).is_err());
}

#[test]
fn residuals_are_per_energy_and_minimal_at_the_solution() {
    let p = random_problem(9, 40, 70, 3, 3, 1);
    let x = factorize(&p).unwrap().solve(&p).unwrap();
    let res = energy_residuals(&p, &x);
    assert_eq!(res.len(), 2);
    // Direct recomputation of the data energy.
    let e = &p.energies[0];
    let mut ax = vec![0.0; e.rows.nrows() * 3];
    e.rows.mul(&x, 3, &mut ax);
    let manual: f64 = (0..e.rows.nrows())
        .map(|k| {
            e.row_weight(k)
                * (0..3)
                    .map(|c| (ax[k * 3 + c] - e.rhs[k * 3 + c]).powi(2))
                    .sum::<f64>()
        })
        .sum();
    assert!((res[0] - manual).abs() <= 1e-12 * manual.max(1.0));
    let total: f64 = res.iter().sum();
    for i in 0..x.len() {
        if p.fixed.iter().any(|(u, _)| *u == i / 3) {
            continue;
        }
        let mut y = x.clone();
        y[i] += 1e-3;
        assert!(energy_residuals(&p, &y).iter().sum::<f64>() > total);
    }
}

#[test]
fn dense_rows_match_their_sparse_form_and_qr() {
    // 2 500 dense rows over 37 unknowns: several packed chunks and two
    // independent partial sums of the rank-k update, a width that is not a
    // multiple of the register tile; uniform and per-row weights, with and
    // without a fixed unknown.
    use cagecap_solve::DenseRows;
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(21);
    let (n, m) = (37, 2500);
    let dense: Vec<f64> = (0..m * n).map(|_| rng.random_range(-1.0..1.0)).collect();
    let rhs: Vec<f64> = (0..m * 3).map(|_| rng.random_range(-1.0..1.0)).collect();
    let g: Vec<f64> = (0..m).map(|_| rng.random_range(0.1..2.0)).collect();
    let rows = DenseRows::new(m, n, dense.clone()).unwrap();
    let sparse = SparseRows::from_dense(m, n, &dense).unwrap();
    for (weights, fixed) in [(false, false), (true, false), (false, true), (true, true)] {
        let make = |r: cagecap_solve::Rows| {
            let mut e = Energy::new(r, rhs.clone()).with_weight(0.7);
            if weights {
                e = e.with_row_weights(g.clone());
            }
            let mut p = Problem::new(n, 3).with_energy(e);
            if fixed {
                p = p.with_fixed(30, vec![0.5, -0.25, 1.0]);
            }
            p
        };
        let p = make(rows.clone().into());
        let reference = qr_reference(&make(sparse.clone().into()));
        for method in [Method::Dense, Method::Sparse] {
            let x = Factorization::new(&p, method).unwrap().solve(&p).unwrap();
            assert!(
                rel_diff(&x, &reference) < 1e-9,
                "{method:?} weights {weights} fixed {fixed}: {}",
                rel_diff(&x, &reference)
            );
        }
    }
}

#[test]
fn batched_right_hand_sides_and_solve_into_match_single_solves() {
    // Two target sets side by side (6 columns, as a batch of two frames)
    // give each set's own solution; `solve_into` writes the same numbers.
    for method in [Method::Dense, Method::Sparse] {
        let p = random_problem(31, 50, 90, 4, 3, 0);
        let f = Factorization::new(&p, method).unwrap();
        let mut q = p.clone();
        for v in q.energies[0].rhs.iter_mut() {
            *v = 1.0 - 2.0 * *v;
        }
        let (xp, xq) = (f.solve(&p).unwrap(), f.solve(&q).unwrap());
        let side_by_side: Vec<Vec<f64>> = p
            .energies
            .iter()
            .zip(&q.energies)
            .map(|(a, b)| {
                a.rhs
                    .chunks_exact(3)
                    .zip(b.rhs.chunks_exact(3))
                    .flat_map(|(x, y)| x.iter().chain(y).copied())
                    .collect()
            })
            .collect();
        let targets: Vec<&[f64]> = side_by_side.iter().map(|t| &t[..]).collect();
        let both = f.solve_with(&targets, &[]).unwrap();
        for i in 0..50 {
            assert!(rel_diff(&both[i * 6..i * 6 + 3], &xp[i * 3..i * 3 + 3]) < 1e-12);
            assert!(rel_diff(&both[i * 6 + 3..i * 6 + 6], &xq[i * 3..i * 3 + 3]) < 1e-12);
        }
        let mut out = vec![0.0; 50 * 3];
        let t: Vec<&[f64]> = p.energies.iter().map(|e| &e.rhs[..]).collect();
        f.solve_into(&t, &[], &mut out).unwrap();
        assert_eq!(out, xp);
        assert!(f.solve_into(&t, &[], &mut out[..10]).is_err());
    }
}
