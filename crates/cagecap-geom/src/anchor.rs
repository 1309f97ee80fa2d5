//! Barycentric anchors: a point attached to a face of a mesh, following the
//! surface as the mesh deforms.
//!
//! An anchor `(f, [b0, b1, b2])` stands for the point
//! x = b0·v_{f,0} + b1·v_{f,1} + b2·v_{f,2}, linear in the vertex positions.
//! This is how the book writes sparse positional constraints on the enclosed
//! mesh in CageIK (§2.3.3): a marker or silhouette point is anchored once on
//! the template, and its position after deformation is a fixed sparse row
//! (three weights) applied to the deformed vertices, so inverse solvers can
//! stack it into their least-squares system.

use crate::bvh::TriangleBvh;
use crate::{Error, Result, TriMesh};

/// How far barycentric coordinates may sum from 1 (absolute).
pub const BARY_SUM_TOLERANCE: f64 = 1e-9;

/// A point on a mesh given by a face and barycentric coordinates in its
/// corners (book §2.3.3). Plain data: check it against a mesh with
/// [`Anchor::validate`]; every method taking a mesh validates first.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Anchor {
    /// Index of the face.
    pub face: u32,
    /// Weights of the face's three corners, finite and summing to 1.
    pub bary: [f64; 3],
}

impl Anchor {
    /// An anchor checked to have finite coordinates summing to 1 within
    /// [`BARY_SUM_TOLERANCE`] (the face is checked against a mesh later).
    pub fn new(face: u32, bary: [f64; 3]) -> Result<Self> {
        let a = Anchor { face, bary };
        a.check_bary()?;
        Ok(a)
    }

    fn check_bary(&self) -> Result<()> {
        if !self.bary.iter().all(|b| b.is_finite()) {
            return Err(Error::Invalid(format!(
                "anchor on face {} has non-finite barycentric coordinates {:?}",
                self.face, self.bary
            )));
        }
        let s: f64 = self.bary.iter().sum();
        if (s - 1.0).abs() > BARY_SUM_TOLERANCE {
            return Err(Error::Invalid(format!(
                "anchor on face {} has barycentric coordinates {:?} summing to {s}, not 1",
                self.face, self.bary
            )));
        }
        Ok(())
    }

    /// Checks that the face exists in `mesh` and the coordinates are finite
    /// and sum to 1 within [`BARY_SUM_TOLERANCE`].
    pub fn validate(&self, mesh: &TriMesh) -> Result<()> {
        if self.face as usize >= mesh.face_count() {
            return Err(Error::Invalid(format!(
                "anchor refers to face {}, but the mesh has {} faces",
                self.face,
                mesh.face_count()
            )));
        }
        self.check_bary()
    }

    /// The anchored point on `mesh`: x = Σ_i b_i v_{f,i} (book §2.3.3).
    /// Errors when the anchor does not fit the mesh ([`validate`](Self::validate)).
    pub fn position(&self, mesh: &TriMesh) -> Result<[f64; 3]> {
        self.validate(mesh)?;
        let c = mesh.face_corners(self.face as usize);
        let b = self.bary;
        Ok([0, 1, 2].map(|k| b[0] * c[0][k] + b[1] * c[1][k] + b[2] * c[2][k]))
    }

    /// The anchor's row of the sparse constraint matrix: `(vertex, weight)`
    /// for the face's three corners, so that the position is
    /// Σ weight·v_vertex (book §2.3.3). A face repeating a vertex lists it
    /// twice; the entries are meant to be summed when assembled.
    pub fn weights(&self, mesh: &TriMesh) -> Result<[(u32, f64); 3]> {
        self.validate(mesh)?;
        let t = mesh.triangles()[self.face as usize];
        Ok([0, 1, 2].map(|i| (t[i], self.bary[i])))
    }

    /// Anchors `p` at its closest point on the surface indexed by `bvh`
    /// ([`TriangleBvh::closest_point`]); the face refers to the mesh `bvh`
    /// was built from. Errors when `p` is not finite.
    pub fn from_point(bvh: &TriangleBvh, p: [f64; 3]) -> Result<Self> {
        let c = bvh
            .closest_point(p)
            .ok_or_else(|| Error::Invalid(format!("cannot anchor the non-finite point {p:?}")))?;
        Ok(Anchor {
            face: c.face,
            bary: c.bary,
        })
    }
}

/// Positions of many anchors on `mesh` (for instance a deformed frame);
/// errors on the first anchor that does not fit, naming it.
pub fn anchor_positions(anchors: &[Anchor], mesh: &TriMesh) -> Result<Vec<[f64; 3]>> {
    anchors
        .iter()
        .enumerate()
        .map(|(i, a)| {
            a.position(mesh).map_err(|e| match e {
                Error::Invalid(m) => Error::Invalid(format!("anchor {i}: {m}")),
                e => e,
            })
        })
        .collect()
}
