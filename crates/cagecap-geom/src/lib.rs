//! # cagecap-geom
//!
//! The first layer of cagecap: triangle meshes as plain arrays ([`TriMesh`]:
//! `f64` positions, `u32` triangles, libigl's `V`/`F`), their file formats and
//! sequences, topology, differential geometry (normals, areas, volume,
//! Laplacians), spatial queries (BVH closest point, rays, generalized winding
//! numbers, kNN) and barycentric anchors.
//!
//! Every algorithm is one free function named for what it computes, taking
//! slices or a `&TriMesh` and documented with its equation and source, e.g.
//! [`laplacian::cotangent_laplacian`]. User input never panics: every failure
//! is an [`Error`] naming the file and the place.

pub mod anchor;
pub mod bvh;
mod error;
pub mod geometry;
pub mod io;
pub mod isa;
pub mod isosurface;
pub mod knn;
pub mod laplacian;
mod mesh;
pub mod topology;

pub use error::{Error, Location, Result};
pub use mesh::TriMesh;
