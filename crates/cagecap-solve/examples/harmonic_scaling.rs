//! Scaling of the harmonic-coordinates system: factor + 141 solves of the
//! 7-point Laplacian of the ball inscribed in an s³ grid, with time, factor
//! fill and peak memory (VmHWM). `cargo run --release -p cagecap-solve
//! --example harmonic_scaling -- 60 90`.

use cagecap_solve::SparseCholesky;
use cagecap_solve::grid::grid_laplacian;
use std::time::Instant;

fn peak_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM"))
                .map(|l| l.split_whitespace().nth(1).unwrap_or("0").to_string())
        })
        .and_then(|v| v.parse::<f64>().ok())
        .map_or(f64::NAN, |kib| kib / 1024.0)
}

fn main() {
    for arg in std::env::args().skip(1) {
        let Ok(s) = arg.parse::<usize>() else {
            eprintln!("not a grid size: {arg}");
            std::process::exit(2);
        };
        let c = (s as f64 - 1.0) / 2.0;
        let r2 = (c - 1.0) * (c - 1.0);
        let mask: Vec<bool> = (0..s * s * s)
            .map(|i| {
                let (x, y, z) = ((i % s) as f64, ((i / s) % s) as f64, (i / (s * s)) as f64);
                (x - c).powi(2) + (y - c).powi(2) + (z - c).powi(2) < r2
            })
            .collect();
        let g = grid_laplacian([s, s, s], &mask).expect("ball grid");
        let a = &g.matrix;
        let r = 141;
        let mut rhs = vec![0.0; a.n * r];
        for i in 0..a.n {
            let deg = a.offsets[i + 1] - a.offsets[i];
            if deg < 7 {
                rhs[(i % r) * a.n + i] = (7 - deg) as f64;
            }
        }
        let t = Instant::now();
        let chol = SparseCholesky::factorize(a).expect("SPD");
        let tf = t.elapsed().as_secs_f64();
        let t = Instant::now();
        chol.solve_columns_in_place(&mut rhs, r).expect("finite");
        let ts = t.elapsed().as_secs_f64();
        println!(
            "s={s} n={} nnz(L)={} factor={tf:.2}s solve141={ts:.2}s peak={:.0} MiB",
            a.n,
            chol.factor_nnz(),
            peak_mib()
        );
    }
}
