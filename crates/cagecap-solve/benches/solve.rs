//! Benchmarks of cagecap-solve on the systems of issue 3, built by formulas
//! that `xtask/peers/{solve_cage,scipy_sparse,harmonic_system}.py` repeat
//! exactly, so both sides factor identical matrices.
//!
//! - `cage/*`: n = 141 unknown points, 4 000 data rows of 141 dense weights
//!   ([`DenseRows`]) or the top 16 per row (sparse rows), plus a cage
//!   Laplacian energy (β = 0.1); `resolve_*` re-solve for new targets with
//!   the factorization kept (`resolve_dense_into`: into a kept buffer, the
//!   interactive path);
//! - `harmonic/*`: 7-point grid Laplacian of the ball inscribed in an s³
//!   grid (s = 60: ≈ 97 000 interior unknowns, the size of crane's
//!   harmonic-coordinate system at 128 nodes), 141 right-hand sides, by
//!   sparse Cholesky (`factor_solve_141`) and by the matrix-free multigrid
//!   (`multigrid_141`, to a relative residual of 1e-8).
//!   `CAGECAP_BENCH_GRID=<s>` changes the size for scaling runs.

use cagecap_solve::grid::{GridLaplacian, grid_laplacian};
use cagecap_solve::multigrid::{Block, GridOperator, LANES, Multigrid};
use cagecap_solve::{
    DenseRows, Energy, Factorization, Method, Problem, Rows, SparseCholesky, SparseRows,
};
use criterion::{Criterion, criterion_group, criterion_main};
use rayon::prelude::*;
use std::hint::black_box;

const N: usize = 141;
const M: usize = 4000;

/// Row k of the data weights: `1.5 + sin(0.37 k + 1.13 i)`, normalized to
/// sum 1; with `top`, only the `top` largest are kept (renormalized).
fn weights(k: usize, top: Option<usize>) -> Vec<(usize, f64)> {
    let mut w: Vec<(usize, f64)> = (0..N)
        .map(|i| (i, 1.5 + (0.37 * k as f64 + 1.13 * i as f64).sin()))
        .collect();
    if let Some(t) = top {
        w.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
        w.truncate(t);
        w.sort_by_key(|e| e.0);
    }
    let s: f64 = w.iter().map(|e| e.1).sum();
    w.iter().map(|&(i, v)| (i, v / s)).collect()
}

/// Targets `cos(0.1 k + c + shift)`.
fn targets(shift: f64) -> Vec<f64> {
    (0..M * 3)
        .map(|j| (0.1 * (j / 3) as f64 + (j % 3) as f64 + shift).cos())
        .collect()
}

/// Uniform Laplacian rows `x_i − ¼ Σ x_j` over neighbours i±1, i±7 (mod n).
fn laplacian() -> SparseRows {
    let rows: Vec<Vec<(usize, f64)>> = (0..N)
        .map(|i| {
            let mut r = vec![(i, 1.0)];
            for d in [1, N - 1, 7, N - 7] {
                r.push(((i + d) % N, -0.25));
            }
            r
        })
        .collect();
    SparseRows::from_rows(N, &rows).unwrap()
}

/// The cage system: with `top`, the data rows are sparse (`top` weights
/// each); without, the 141 dense weights per row as [`DenseRows`].
fn cage_problem(top: Option<usize>) -> Problem {
    let data: Rows = match top {
        Some(_) => {
            let rows: Vec<Vec<(usize, f64)>> = (0..M).map(|k| weights(k, top)).collect();
            SparseRows::from_rows(N, &rows).unwrap().into()
        }
        None => {
            let values = (0..M).flat_map(|k| weights(k, None).into_iter().map(|e| e.1));
            DenseRows::new(M, N, values.collect()).unwrap().into()
        }
    };
    Problem::new(N, 3)
        .with_energy(Energy::new(data, targets(0.0)))
        .with_energy(Energy::new(laplacian(), vec![0.0; N * 3]).with_weight(0.1))
}

fn ball(s: usize) -> GridLaplacian {
    let c = (s as f64 - 1.0) / 2.0;
    let r2 = (c - 1.0) * (c - 1.0);
    let mask: Vec<bool> = (0..s * s * s)
        .map(|i| {
            let (x, y, z) = ((i % s) as f64, ((i / s) % s) as f64, (i / (s * s)) as f64);
            (x - c).powi(2) + (y - c).powi(2) + (z - c).powi(2) < r2
        })
        .collect();
    grid_laplacian([s, s, s], &mask).unwrap()
}

fn cage(c: &mut Criterion) {
    let mut g = c.benchmark_group("cage");
    let dense = cage_problem(None);
    g.bench_function("dense_assemble_factor", |b| {
        b.iter(|| Factorization::new(black_box(&dense), Method::Dense).unwrap())
    });
    let top16 = cage_problem(Some(16));
    g.bench_function("top16_assemble_factor", |b| {
        b.iter(|| Factorization::new(black_box(&top16), Method::Dense).unwrap())
    });
    g.bench_function("top16_sparse_path", |b| {
        b.iter(|| Factorization::new(black_box(&top16), Method::Sparse).unwrap())
    });
    let f = Factorization::new(&dense, Method::Dense).unwrap();
    let mut moved = dense.clone();
    moved.energies[0].rhs = targets(0.5);
    let rhs = f.normal_rhs(&moved).unwrap();
    g.bench_function("resolve_triangular", |b| {
        b.iter(|| {
            let mut y = rhs.clone();
            f.solve_normal_in_place(black_box(&mut y)).unwrap();
            y
        })
    });
    g.bench_function("resolve_dense_rhs", |b| {
        b.iter(|| f.normal_rhs(black_box(&moved)).unwrap())
    });
    g.bench_function("resolve_dense_full", |b| {
        b.iter(|| f.solve(black_box(&moved)).unwrap())
    });
    let moved_targets: Vec<&[f64]> = moved.energies.iter().map(|e| &e.rhs[..]).collect();
    let mut x = vec![0.0; N * 3];
    g.bench_function("resolve_dense_into", |b| {
        b.iter(|| {
            f.solve_into(black_box(&moved_targets), &[], &mut x)
                .unwrap()
        })
    });
    let f16 = Factorization::new(&top16, Method::Dense).unwrap();
    let mut moved16 = top16.clone();
    moved16.energies[0].rhs = targets(0.5);
    g.bench_function("resolve_top16_full", |b| {
        b.iter(|| f16.solve(black_box(&moved16)).unwrap())
    });
    g.finish();
}

fn harmonic(c: &mut Criterion) {
    let s: usize = std::env::var("CAGECAP_BENCH_GRID")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(60);
    let grid = ball(s);
    let a = &grid.matrix;
    let r = 141;
    // Right-hand side column j: the value 1 on the rim nodes nearest to a
    // direction j (a stand-in for one cage vertex's Dirichlet data).
    let mut rhs = vec![0.0; a.n * r];
    for i in 0..a.n {
        let deg = a.offsets[i + 1] - a.offsets[i];
        if deg < 7 {
            rhs[(i % r) * a.n + i] = (7 - deg) as f64;
        }
    }
    let mut g = c.benchmark_group("harmonic");
    g.sample_size(10);
    g.bench_function("factor_solve_141", |b| {
        b.iter(|| {
            let chol = SparseCholesky::factorize(black_box(a)).unwrap();
            let mut x = rhs.clone();
            chol.solve_columns_in_place(&mut x, r).unwrap();
            x
        })
    });
    // The identical system through the matrix-free multigrid: the ball's
    // nodes, every side to a node outside the ball cut at θ = 1 (the plain
    // 7-point Dirichlet stencil), the same 141 right-hand sides, solved to a
    // relative residual of 1e-8 per right-hand side (build included).
    let op = GridOperator {
        dims: grid.dims,
        nodes: grid.nodes.clone(),
        cuts: grid
            .nodes
            .iter()
            .map(|&node| {
                let strides = [1, s, s * s];
                let mut c = [0f32; 6];
                for (d, cd) in c.iter_mut().enumerate() {
                    let st = strides[d / 2];
                    let nb = if d % 2 == 1 { node + st } else { node - st };
                    if grid.index[nb] == u32::MAX {
                        *cd = 1.0;
                    }
                }
                c
            })
            .collect(),
    };
    let blocks: Vec<Vec<Block>> = (0..r.div_ceil(LANES))
        .map(|blk| {
            (0..a.n)
                .map(|i| {
                    let mut v = [0.0; LANES];
                    for (l, vl) in v.iter_mut().enumerate() {
                        let col = blk * LANES + l;
                        if col < r {
                            *vl = rhs[col * a.n + i];
                        }
                    }
                    v
                })
                .collect()
        })
        .collect();
    g.bench_function("multigrid_141", |b| {
        b.iter(|| {
            let mg = Multigrid::new(black_box(&op)).unwrap();
            blocks
                .par_iter()
                .map(|rhs| {
                    let mut x = vec![[0.0; LANES]; rhs.len()];
                    mg.solve(rhs, &mut x, 40, &mut |_, x| {
                        mg.relative_residual(rhs, x) <= 1e-8
                    })
                    .unwrap();
                    x
                })
                .collect::<Vec<_>>()
        })
    });
    g.finish();
}

criterion_group!(benches, cage, harmonic);
criterion_main!(benches);
