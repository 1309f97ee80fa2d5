//! Screen-space drags for CageIK (Savoye 2014, §2.3.3): the user grabs the
//! surface at a pixel and drags it to another pixel of the same view.
//!
//! The anchor is read from the rasterizer's barycentric map at the source
//! pixel (face id and perspective-correct barycentric coordinates of the
//! visible surface point `p`); the 3D target is where the target pixel's
//! viewing ray `o + t·d` meets the plane through `p` parallel to the image
//! plane (normal: the camera's optical axis `a`), `t = (p − o)·a / (d·a)`,
//! so the dragged point keeps its depth (as in the screen-space handles of
//! Sorkine et al. 2004 and the book's interactive editing).

use crate::fit::Anchor;
use crate::{Error, Result};
use cagecap_geom::TriMesh;
use cagecap_vision::Camera;
use cagecap_vision::raster::{NO_FACE, Raster};

/// A drag resolved to CageIK's input: the grabbed anchor, its 3D position
/// before the drag and its target.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Drag {
    /// Face and barycentric coordinates of the grabbed surface point.
    pub anchor: Anchor,
    /// The grabbed point `p` on the mesh as rendered.
    pub source: [f64; 3],
    /// The target ray's intersection with the plane through `p` parallel to
    /// the image plane.
    pub target: [f64; 3],
}

/// Resolves a drag from pixel `from` to pixel `to` (`[u, v]`, OpenCV
/// convention: pixel centres at integers) in `camera`'s view of `mesh`,
/// `raster` being that view ([`cagecap_vision::raster::rasterize`]).
/// Errors when `from` is outside the image or sees no surface, or when the
/// target ray does not meet the plane in front of the camera.
pub fn screen_drag(
    mesh: &TriMesh,
    camera: &Camera,
    raster: &Raster,
    from: [f64; 2],
    to: [f64; 2],
) -> Result<Drag> {
    if (raster.width, raster.height) != (camera.width, camera.height) {
        return Err(Error::Invalid(format!(
            "the raster is {}x{} but camera {:?} is {}x{}",
            raster.width, raster.height, camera.name, camera.width, camera.height
        )));
    }
    if !from.iter().chain(&to).all(|c| c.is_finite()) || !camera.in_image(from) {
        return Err(Error::Invalid(format!(
            "drag source pixel {from:?} is outside camera {:?}'s {}x{} image",
            camera.name, camera.width, camera.height
        )));
    }
    let (u, v) = (from[0].round() as usize, from[1].round() as usize);
    let i = v * raster.width as usize + u;
    let face = raster.face[i];
    if face == NO_FACE || face as usize >= mesh.face_count() {
        return Err(Error::Invalid(format!(
            "drag source pixel ({u}, {v}) of camera {:?} sees no surface; start the drag on the mesh",
            camera.name
        )));
    }
    let [b1, b2] = raster.bary[i].map(f64::from);
    let mut bary = [1.0 - b1 - b2, b1, b2];
    let s: f64 = bary.iter().sum();
    bary.iter_mut().for_each(|b| *b /= s);
    let corners = mesh.face_corners(face as usize);
    let source = [0, 1, 2].map(|k| (0..3).map(|c| bary[c] * corners[c][k]).sum::<f64>());
    // Optical axis in world coordinates: Rᵀ e_z, the third row of R.
    let axis = camera.r[2];
    let (o, d) = camera.ray(to[0], to[1]);
    let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let denom = dot(d, axis);
    let t = dot([source[0] - o[0], source[1] - o[1], source[2] - o[2]], axis) / denom;
    if !(denom > 0.0 && t > 0.0 && t.is_finite()) {
        return Err(Error::Invalid(format!(
            "drag target pixel {to:?} of camera {:?}: its ray does not meet the grabbed point's depth plane in front of the camera",
            camera.name
        )));
    }
    Ok(Drag {
        anchor: Anchor { face, bary },
        source,
        target: [o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]],
    })
}
