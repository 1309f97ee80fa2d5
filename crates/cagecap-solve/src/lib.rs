//! # cagecap-solve
//!
//! Stacked weighted linear least squares, the book's `min Σ_e w_e ‖A_e X − B_e‖²`
//! (Savoye 2014, §2.3.4, §3.3.3, §4.3.4), over faer: cached sparse Cholesky of
//! the normal equations, a dense path for cage-sized systems, and CG/LSQR.
//!
//! Status: this layer is specified in issue 3 and not built yet.
