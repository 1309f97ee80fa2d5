mod common;

use cagecap_solve::grid::grid_laplacian;
use cagecap_solve::iterative::{
    FnOperator, Identity, IncompleteCholesky, IterativeParams, Jacobi, LinearOperator, cgls,
    conjugate_gradient, conjugate_gradient_columns,
};
use cagecap_solve::{Error, Factorization, Method, SparseCholesky, SymmetricMatrix};
use common::{qr_reference, random_problem, rel_diff};
use rand::{Rng, SeedableRng};

/// Interior of a ball in an `s³` grid.
fn ball(s: usize) -> cagecap_solve::grid::GridLaplacian {
    let c = (s as f64 - 1.0) / 2.0;
    let rad = c - 1.0;
    let mask: Vec<bool> = (0..s * s * s)
        .map(|i| {
            let (x, y, z) = ((i % s) as f64, ((i / s) % s) as f64, (i / (s * s)) as f64);
            (x - c).powi(2) + (y - c).powi(2) + (z - c).powi(2) < rad * rad
        })
        .collect();
    grid_laplacian([s, s, s], &mask).unwrap()
}

fn random_vec(seed: u64, n: usize) -> Vec<f64> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n).map(|_| rng.random_range(-1.0..1.0)).collect()
}

#[test]
fn grid_laplacian_is_the_7_point_stencil() {
    let g = ball(12);
    let a = &g.matrix;
    assert!(SymmetricMatrix::new(a.n, a.offsets.clone(), a.cols.clone(), a.vals.clone()).is_ok());
    for i in 0..a.n {
        assert_eq!(a.get(i, i), Some(6.0));
        let off = a.offsets[i + 1] - a.offsets[i] - 1;
        assert!(off <= 6);
    }
    // Constant field: row sums are 6 − (#interior neighbours) ≥ 0, > 0 at the rim.
    let mut y = vec![0.0; a.n];
    a.mul(&vec![1.0; a.n], &mut y);
    assert!(y.iter().all(|&v| v >= 0.0) && y.iter().any(|&v| v > 0.0));
    assert!(grid_laplacian([3, 3, 3], &[true; 27]).is_err());
}

#[test]
fn sparse_cholesky_solves_many_right_hand_sides() {
    let g = ball(16);
    let a = &g.matrix;
    let r = 5;
    let b = random_vec(1, a.n * r);
    let mut x = b.clone();
    let chol = SparseCholesky::factorize(a).unwrap();
    assert!(chol.factor_nnz() >= a.nnz() / 2);
    chol.solve_columns_in_place(&mut x, r).unwrap();
    let mut ax = vec![0.0; a.n];
    for c in 0..r {
        a.mul(&x[c * a.n..(c + 1) * a.n], &mut ax);
        assert!(rel_diff(&ax, &b[c * a.n..(c + 1) * a.n]) < 1e-12);
    }
    // Row-major variant gives the same numbers.
    let mut xr = vec![0.0; a.n * r];
    for i in 0..a.n {
        for c in 0..r {
            xr[i * r + c] = b[c * a.n + i];
        }
    }
    chol.solve_in_place(&mut xr, r).unwrap();
    for i in 0..a.n {
        for c in 0..r {
            assert!((xr[i * r + c] - x[c * a.n + i]).abs() < 1e-12);
        }
    }
}

#[test]
fn sparse_cholesky_refactorizes_and_reports_errors() {
    let g = ball(10);
    let mut a = g.matrix.clone();
    let mut chol = SparseCholesky::factorize(&a).unwrap();
    for v in a.vals.iter_mut() {
        *v *= 2.0;
    }
    chol.refactorize(&a).unwrap();
    let b = random_vec(2, a.n);
    let mut x = b.clone();
    chol.solve_columns_in_place(&mut x, 1).unwrap();
    let mut x2 = b.clone();
    SparseCholesky::factorize(&a)
        .unwrap()
        .solve_columns_in_place(&mut x2, 1)
        .unwrap();
    assert!(rel_diff(&x, &x2) < 1e-14);
    let other = ball(11).matrix;
    assert_eq!(chol.refactorize(&other).unwrap_err(), Error::PatternChanged);
    // Indefinite: a negative diagonal entry at unknown 7.
    let mut bad = g.matrix.clone();
    let p = bad.offsets[7]
        + bad.cols[bad.offsets[7]..bad.offsets[8]]
            .binary_search(&7)
            .unwrap();
    bad.vals[p] = -6.0;
    assert_eq!(
        SparseCholesky::factorize(&bad).unwrap_err(),
        Error::NotPositiveDefinite { unknown: 7 }
    );
    // Asymmetric values are rejected by the checked constructor.
    let mut asym = g.matrix.clone();
    let q = asym.offsets[0];
    asym.vals[q + 1] = -2.0;
    assert!(SymmetricMatrix::new(asym.n, asym.offsets, asym.cols, asym.vals).is_err());
}

#[test]
fn cg_converges_to_the_direct_solution_and_warm_start_helps() {
    let g = ball(18);
    let a = &g.matrix;
    let b = random_vec(3, a.n);
    let mut direct = b.clone();
    SparseCholesky::factorize(a)
        .unwrap()
        .solve_columns_in_place(&mut direct, 1)
        .unwrap();
    let params = IterativeParams {
        tolerance: 1e-11,
        max_iterations: 2000,
    };
    let mut its = Vec::new();
    let jacobi = Jacobi::new(a).unwrap();
    let ic = IncompleteCholesky::new(a).unwrap();
    for pre in [
        &Identity as &dyn cagecap_solve::iterative::Preconditioner,
        &jacobi,
        &ic,
    ] {
        let mut x = vec![0.0; a.n];
        let rep = conjugate_gradient(a, pre, &b, &mut x, params).unwrap();
        assert!(rep.converged, "{rep:?}");
        assert!(rel_diff(&x, &direct) < 1e-9, "{}", rel_diff(&x, &direct));
        its.push(rep.iterations);
    }
    assert!(its[2] < its[1], "IC(0) beats Jacobi: {its:?}");
    // Warm start from a nearby solution (the previous frame's).
    let b2: Vec<f64> = b
        .iter()
        .zip(random_vec(4, a.n))
        .map(|(x, y)| x + 1e-3 * y)
        .collect();
    let mut cold = vec![0.0; a.n];
    let cold_rep = conjugate_gradient(a, &ic, &b2, &mut cold, params).unwrap();
    let mut warm = direct.clone();
    let warm_rep = conjugate_gradient(a, &ic, &b2, &mut warm, params).unwrap();
    assert!(
        warm_rep.converged && warm_rep.iterations < cold_rep.iterations,
        "{warm_rep:?} vs {cold_rep:?}"
    );
    assert!(rel_diff(&warm, &cold) < 1e-8);
    // An iteration cap is honoured and reported.
    let mut x = vec![0.0; a.n];
    let capped = conjugate_gradient(
        a,
        &Identity,
        &b,
        &mut x,
        IterativeParams {
            tolerance: 1e-14,
            max_iterations: 3,
        },
    )
    .unwrap();
    assert_eq!(capped.iterations, 3);
    assert!(!capped.converged);
}

#[test]
fn matrix_free_and_multi_column_cg_match() {
    let g = ball(12);
    let a = &g.matrix;
    let op = FnOperator {
        n: a.n,
        f: |x: &[f64], y: &mut [f64]| a.mul(x, y),
    };
    assert_eq!(op.dim(), a.n);
    let r = 4;
    let b = random_vec(5, a.n * r);
    let mut x = vec![0.0; a.n * r];
    let params = IterativeParams {
        tolerance: 1e-12,
        max_iterations: 1000,
    };
    let reps =
        conjugate_gradient_columns(&op, &Jacobi::new(a).unwrap(), &b, &mut x, r, params).unwrap();
    assert!(reps.iter().all(|r| r.converged));
    let mut direct = b.clone();
    SparseCholesky::factorize(a)
        .unwrap()
        .solve_columns_in_place(&mut direct, r)
        .unwrap();
    assert!(rel_diff(&x, &direct) < 1e-9);
}

#[test]
fn cgls_matches_the_direct_least_squares_solution() {
    let p = random_problem(21, 150, 300, 4, 3, 2);
    let direct = Factorization::new(&p, Method::Sparse)
        .unwrap()
        .solve(&p)
        .unwrap();
    assert!(rel_diff(&direct, &qr_reference(&p)) < 1e-9);
    let params = IterativeParams {
        tolerance: 1e-12,
        max_iterations: 5000,
    };
    let mut x = vec![0.0; 150 * 3];
    let reps = cgls(&p, &mut x, params).unwrap();
    assert!(reps.iter().all(|r| r.converged), "{reps:?}");
    assert!(rel_diff(&x, &direct) < 1e-8, "{}", rel_diff(&x, &direct));
    for (u, v) in &p.fixed {
        assert_eq!(&x[u * 3..u * 3 + 3], &v[..]);
    }
    // Warm start from the solution converges at once.
    let reps = cgls(&p, &mut x, params).unwrap();
    assert!(reps.iter().all(|r| r.iterations <= 2), "{reps:?}");
}
