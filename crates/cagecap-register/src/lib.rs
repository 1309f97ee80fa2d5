//! # cagecap-register
//!
//! Inverse cage fitting (Savoye 2014, §2.3, §3.3, §4.3): the cage Laplacian
//! energy, CageIK, conversion of mesh animations into cage animations,
//! ICP-like registration to silhouettes, fidelity metrics and compression.
//!
//! Status: this layer is specified in issue 7 and not built yet.
