//! # cagecap-register
//!
//! Inverse cage fitting (Savoye 2014, §2.3, §3.3): the cage Laplacian
//! energy, CageIK, conversion of mesh animations into cage animations,
//! fidelity metrics and compression.
//!
//! - [`fit`]: `min Σ γ_k ‖w_k·C − p_k‖² + α‖L_C C − δ‖²` factorized once per
//!   constraint set ([`fit::CageFit`]), solved per frame or per drag;
//!   [`fit::convert_frames`] over frames in parallel;
//! - [`selection`]: all / random / farthest-point / edge-deviation constraints;
//! - [`metrics`]: E_RMS (Kavan et al. 2010) and the other fidelity numbers;
//! - [`refine`]: `--refine`, alternating cage fits with a local, sparse,
//!   non-negative re-fit of the weights (beyond the book);
//! - [`compress`]: checksummed container whose error is bounded on the
//!   mesh: trajectories quantized, delta- or PCA-coded in the metric of the
//!   decoded weights (recomputed mean value coordinates or stored sparse
//!   weights).
//!
//! - [`cage_fit`]: cage vertices placed to fit the animation under fixed
//!   mean value weights (beyond the book);
//! - [`drag`]: screen-space drags (§2.3.3) from the rasterizer's
//!   barycentric map.
//!
//! ICP-like registration to silhouettes (§4.3) is not built yet.

pub mod cage_fit;
pub mod cage_start;
pub mod compress;
mod compress_bits;
pub mod drag;
mod error;
pub mod fit;
pub mod metrics;
pub mod refine;
pub mod selection;

pub use error::{Error, Result};
