//! # cagecap-vision
//!
//! The multi-view capture front end (Savoye 2014, §4.3.1–4.3.2, §3.3.4):
//! calibrated cameras, silhouettes, a software rasterizer with barycentric
//! maps, silhouette overlap error, visual hulls by voxel carving, watertight
//! surfaces and oriented point clouds.
//!
//! Status: this layer is specified in issue 5 and not built yet.
