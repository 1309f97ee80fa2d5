//! [`TriMesh`]: the plain triangle mesh every layer passes around.

use crate::{Error, Result};

/// A triangle mesh as two plain arrays, libigl's `V` (n×3, `f64`) and `F`
/// (m×3, `u32`).
///
/// Invariants, checked by [`TriMesh::new`]: every position is finite and every
/// index is `< vertex_count()`. A mesh may have zero faces (a point set) but
/// triangles with repeated indices are allowed (they are degenerate, and the
/// geometry functions treat them as zero-area).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TriMesh {
    positions: Vec<[f64; 3]>,
    triangles: Vec<[u32; 3]>,
}

impl TriMesh {
    /// Builds a mesh, rejecting non-finite coordinates and out-of-range indices.
    pub fn new(positions: Vec<[f64; 3]>, triangles: Vec<[u32; 3]>) -> Result<Self> {
        check_positions(&positions)?;
        let n = positions.len();
        if n > u32::MAX as usize {
            return Err(Error::InvalidMesh(format!(
                "{n} vertices exceed the u32 index range"
            )));
        }
        for (f, t) in triangles.iter().enumerate() {
            if let Some(&bad) = t.iter().find(|&&i| i as usize >= n) {
                return Err(Error::InvalidMesh(format!(
                    "face {f} refers to vertex {bad}, but the mesh has {n} vertices"
                )));
            }
        }
        Ok(TriMesh {
            positions,
            triangles,
        })
    }

    /// Vertex positions, one `[x, y, z]` per vertex.
    pub fn positions(&self) -> &[[f64; 3]] {
        &self.positions
    }

    /// Triangles as vertex-index triples, counter-clockwise seen from outside.
    pub fn triangles(&self) -> &[[u32; 3]] {
        &self.triangles
    }

    /// Number of vertices.
    pub fn vertex_count(&self) -> usize {
        self.positions.len()
    }

    /// Number of triangles.
    pub fn face_count(&self) -> usize {
        self.triangles.len()
    }

    /// The three corner positions of face `f`.
    pub fn face_corners(&self, f: usize) -> [[f64; 3]; 3] {
        let [a, b, c] = self.triangles[f];
        [
            self.positions[a as usize],
            self.positions[b as usize],
            self.positions[c as usize],
        ]
    }

    /// Replaces the positions (same vertex count, finite), keeping connectivity:
    /// this is how a frame of an animation is applied to a template.
    pub fn set_positions(&mut self, positions: Vec<[f64; 3]>) -> Result<()> {
        if positions.len() != self.positions.len() {
            return Err(Error::InvalidMesh(format!(
                "{} positions given for a mesh of {} vertices",
                positions.len(),
                self.positions.len()
            )));
        }
        check_positions(&positions)?;
        self.positions = positions;
        Ok(())
    }

    /// Mutable positions for hot loops that write deformed frames in place.
    /// The caller keeps them finite.
    pub fn positions_mut(&mut self) -> &mut [[f64; 3]] {
        &mut self.positions
    }

    /// Consumes the mesh, returning `(positions, triangles)`.
    pub fn into_parts(self) -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
        (self.positions, self.triangles)
    }
}

fn check_positions(positions: &[[f64; 3]]) -> Result<()> {
    if let Some((i, p)) = positions
        .iter()
        .enumerate()
        .find(|(_, p)| !p.iter().all(|c| c.is_finite()))
    {
        return Err(Error::InvalidMesh(format!(
            "vertex {i} has a non-finite coordinate {p:?}"
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_bad_index_and_nan() {
        let p = vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        assert!(TriMesh::new(p.clone(), vec![[0, 1, 2]]).is_ok());
        let e = TriMesh::new(p.clone(), vec![[0, 1, 3]]).unwrap_err();
        assert!(e.to_string().contains("face 0 refers to vertex 3"), "{e}");
        let mut q = p;
        q[1][2] = f64::NAN;
        let e = TriMesh::new(q, vec![[0, 1, 2]]).unwrap_err();
        assert!(e.to_string().contains("vertex 1"), "{e}");
    }
}
