//! # cagecap-solve
//!
//! Stacked weighted linear least squares, the book's `min Σ_e w_e ‖A_e X − B_e‖²`
//! (Savoye 2014, §2.3.4, §3.3.3, §4.3.4), over faer.
//!
//! - [`Problem`] of [`Energy`]s ([`Rows`]: sparse [`SparseRows`] or dense
//!   [`DenseRows`]; targets, per-row weights γ, energy weight w) and fixed
//!   unknowns (eliminated exactly);
//! - [`factorize`] / [`Factorization`]: Cholesky of the normal equations,
//!   dense for cage-sized systems (blocked rank-k assembly), sparse with a
//!   kept symbolic analysis otherwise; [`Factorization::refactorize`] when
//!   weights change, [`Factorization::solve`] for new targets;
//!   [`energy_residuals`] per energy;
//! - [`SymmetricMatrix`] and [`SparseCholesky`] for any SPD system with many
//!   right-hand sides (harmonic coordinates, [`grid::grid_laplacian`]);
//! - [`iterative`]: preconditioned CG (Jacobi, IC(0)), matrix-free through
//!   [`iterative::LinearOperator`], warm starts, and CGLS;
//! - [`multigrid`]: matrix-free geometric multigrid for the embedded-boundary
//!   Laplacian of a grid region ([`multigrid::GridOperator`]), many
//!   right-hand sides at once (harmonic coordinates).
//!
//! Diagnostics: [`Error::Unconstrained`] names unknowns no energy touches,
//! [`Error::Singular`] a rank-deficient stack; no solve returns NaN.

/// Runs `$kernel::<FMA>($args)` compiled for AVX-512F + FMA, for AVX2 +
/// FMA (both with `FMA = true`) or for the baseline (`FMA = false`),
/// picked at run time.
macro_rules! dispatch_fma {
    ($kernel:ident($($arg:ident: $ty:ty),*) -> $ret:ty) => {{
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f")
                && std::arch::is_x86_feature_detected!("fma")
            {
                #[target_feature(enable = "avx512f,fma")]
                fn wide($($arg: $ty),*) -> $ret {
                    $kernel::<true>($($arg),*)
                }
                // SAFETY: the CPU supports AVX-512F and FMA (checked above).
                return unsafe { wide($($arg),*) };
            }
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                #[target_feature(enable = "avx2,fma")]
                fn mid($($arg: $ty),*) -> $ret {
                    $kernel::<true>($($arg),*)
                }
                // SAFETY: the CPU supports AVX2 and FMA (checked above).
                return unsafe { mid($($arg),*) };
            }
        }
        $kernel::<false>($($arg),*)
    }};
}

/// `a·b + c`, fused where the variant has FMA.
#[inline(always)]
pub(crate) fn madd<const FMA: bool>(a: f64, b: f64, c: f64) -> f64 {
    if FMA { a.mul_add(b, c) } else { c + a * b }
}

mod dense;
mod error;
pub mod grid;
mod grouped;
pub mod iterative;
mod least_squares;
pub mod multigrid;
mod rows;
mod symmetric;

pub use error::{Error, Result};
pub use least_squares::{
    DENSE_LIMIT, Energy, Factorization, Method, Problem, energy_residuals, factorize,
};
pub use rows::{DenseRows, Rows, SparseRows};
pub use symmetric::{SparseCholesky, SymmetricMatrix};
