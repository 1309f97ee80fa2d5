//! # cagecap
//!
//! Cage-based performance capture after Y. Savoye, *Cage-based Performance
//! Capture* (Springer 2014). This facade only re-exports the layers; each is
//! usable on its own (see `docs/architecture.md`):
//!
//! | module | crate | owns |
//! |---|---|---|
//! | [`geom`] | `cagecap-geom` | meshes, I/O, topology, Laplacians, spatial queries |
//! | [`solve`] | `cagecap-solve` | weighted sparse/dense least squares |
//! | [`cage`] | `cagecap-cage` | cages, coordinates, bindings, deformation |
//! | [`vision`] | `cagecap-vision` | cameras, silhouettes, rasterizer, visual hulls |
//! | [`register`] | `cagecap-register` | CageIK, conversion, registration, metrics |
//! | [`stylize`] | `cagecap-stylize` | cartoon filter, skeletons, toon rendering |
//! | [`synth`] | `cagecap-synth` | synthetic performers and captures |

pub use cagecap_cage as cage;
pub use cagecap_geom as geom;
pub use cagecap_register as register;
pub use cagecap_solve as solve;
pub use cagecap_stylize as stylize;
pub use cagecap_synth as synth;
pub use cagecap_vision as vision;
