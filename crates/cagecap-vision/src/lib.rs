//! # cagecap-vision
//!
//! The multi-view capture front end (Savoye 2014, §4.3.1–4.3.2, §3.3.4):
//! calibrated cameras ([`Camera`], [`read_rig`]), silhouettes ([`Mask`],
//! chroma keying), a software rasterizer with barycentric maps
//! ([`rasterize`]), silhouette overlap error, visual hulls by voxel
//! carving, watertight surfaces and oriented point clouds.
//!
//! Conventions: OpenCV cameras, `x_c = R·X + t`, pixel centres at integer
//! coordinates (see [`camera`]). File formats: `docs/formats.md`.

pub mod calib;
pub mod camera;
pub mod capture;
pub mod carve;
mod error;
pub mod mask;
pub mod raster;
pub mod silhouette;
pub mod surface;

pub use calib::{read_rig, write_cameras_json};
pub use camera::Camera;
pub use capture::Capture;
pub use carve::{VoxelGrid, carve, cone_bounds};
pub use error::{Error, Result};
pub use mask::Mask;
pub use raster::{
    NO_FACE, Raster, rasterize, rasterize_depth_into, render_silhouette, vertex_visibility,
};
pub use silhouette::{SilhouetteError, silhouette_error};
pub use surface::{
    SmoothingOptions, polygonize, sample_oriented_points, silhouette_aware_smoothing,
};
