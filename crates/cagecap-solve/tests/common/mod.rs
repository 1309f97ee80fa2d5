//! Random well-posed problems and a dense QR reference shared by the tests.
#![allow(dead_code)]

use cagecap_solve::{Energy, Problem, SparseRows};
use faer::Mat;
use faer::prelude::SolveLstsq;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A random problem over `n` unknowns with `r` right-hand sides: a data
/// energy of `m` rows with `k` entries each, a weak Laplacian-like
/// smoothness energy on a chain, and `n_fixed` fixed unknowns.
pub fn random_problem(
    seed: u64,
    n: usize,
    m: usize,
    k: usize,
    r: usize,
    n_fixed: usize,
) -> Problem {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut rows = Vec::new();
    for _ in 0..m {
        let mut row: Vec<(usize, f64)> = Vec::new();
        for _ in 0..k {
            row.push((rng.random_range(0..n), rng.random_range(-1.0..1.0)));
        }
        rows.push(row);
    }
    // Every unknown appears at least once in the data, so the problem is
    // well posed with the chain term.
    for i in 0..n {
        rows.push(vec![(i, rng.random_range(0.5..1.5))]);
    }
    let m = rows.len();
    let data = SparseRows::from_rows(n, &rows).unwrap();
    let rhs: Vec<f64> = (0..m * r).map(|_| rng.random_range(-2.0..2.0)).collect();
    let gammas: Vec<f64> = (0..m).map(|_| rng.random_range(0.1..2.0)).collect();
    let chain: Vec<Vec<(usize, f64)>> = (0..n.saturating_sub(1))
        .map(|i| vec![(i, 1.0), (i + 1, -1.0)])
        .collect();
    let smooth = SparseRows::from_rows(n, &chain).unwrap();
    let srhs: Vec<f64> = (0..chain.len() * r)
        .map(|_| rng.random_range(-0.1..0.1))
        .collect();
    let mut p = Problem::new(n, r)
        .with_energy(Energy::new(data, rhs).with_row_weights(gammas))
        .with_energy(Energy::new(smooth, srhs).with_weight(rng.random_range(0.01..1.0)));
    let mut fixed: Vec<usize> = (0..n).collect();
    for i in 0..n_fixed.min(n - 1) {
        let j = rng.random_range(i..n);
        fixed.swap(i, j);
        let v: Vec<f64> = (0..r).map(|_| rng.random_range(-1.0..1.0)).collect();
        p.fixed.push((fixed[i], v));
    }
    p
}

/// Reference solution by dense QR of the stacked `Γ^½ A` with fixed columns
/// moved to the right-hand side (faer's dense Householder QR least squares).
pub fn qr_reference(p: &Problem) -> Vec<f64> {
    let n = p.n_unknowns;
    let r = p.n_rhs;
    let mut is_fixed = vec![None; n];
    for (u, v) in &p.fixed {
        is_fixed[*u] = Some(v.clone());
    }
    let free: Vec<usize> = (0..n).filter(|&u| is_fixed[u].is_none()).collect();
    let mut col = vec![usize::MAX; n];
    for (i, &u) in free.iter().enumerate() {
        col[u] = i;
    }
    let m: usize = p.energies.iter().map(|e| e.rows.nrows()).sum();
    let mut a = Mat::<f64>::zeros(m, free.len());
    let mut b = Mat::<f64>::zeros(m, r);
    let mut row = 0;
    for e in &p.energies {
        for k in 0..e.rows.nrows() {
            let s = e.row_weight(k).sqrt();
            for c in 0..r {
                b[(row, c)] = s * e.rhs[k * r + c];
            }
            let (cs, vs) = e.rows.row(k);
            for (&c, &v) in cs.iter().zip(vs) {
                match &is_fixed[c as usize] {
                    Some(val) => {
                        for d in 0..r {
                            b[(row, d)] -= s * v * val[d];
                        }
                    }
                    None => a[(row, col[c as usize])] += s * v,
                }
            }
            row += 1;
        }
    }
    let sol = a.qr().solve_lstsq(&b);
    let mut x = vec![0.0; n * r];
    for (i, &u) in free.iter().enumerate() {
        for c in 0..r {
            x[u * r + c] = sol[(i, c)];
        }
    }
    for (u, v) in &p.fixed {
        x[u * r..(u + 1) * r].copy_from_slice(v);
    }
    x
}

pub fn rel_diff(a: &[f64], b: &[f64]) -> f64 {
    let num: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt();
    let den: f64 = b.iter().map(|y| y * y).sum::<f64>().sqrt();
    num / den.max(1e-300)
}
