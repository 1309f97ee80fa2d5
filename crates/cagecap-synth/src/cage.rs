//! A coarse cage for the performer's template, from the same primitives.
//!
//! The cage is the offset surface `φ(p) = margin` of the performer's body
//! field (see [`crate::performer`]), polygonized on a coarse grid. Where the
//! field is a distance, that surface lies `margin` outside the template
//! everywhere; the coarse polygonization cuts chords of length about the
//! grid spacing `h`, which dip inside the offset surface by at most the
//! sagitta `r − √(r² − h²/4)` for a local radius of curvature `r` (a few
//! millimetres here), far below the margin, so the cage encloses the
//! template. The cage is closed and 2-manifold like every output of
//! [`cagecap_geom::isosurface::extract_isosurface`]. Cages around a model
//! are the input of every cage-based method (book §1.3, §2.2).

use crate::performer::Performer;
use crate::{Error, Result};
use cagecap_geom::TriMesh;
use cagecap_geom::isosurface::extract_isosurface;

/// The offset surface at `margin` of `performer`'s body field, polygonized
/// with grid spacing `spacing` (both in metres).
pub fn offset_cage(performer: &Performer, margin: f64, spacing: f64) -> Result<TriMesh> {
    if !(margin > 0.0 && spacing > 0.0 && margin.is_finite() && spacing.is_finite()) {
        return Err(Error::Invalid(format!(
            "cage margin {margin} and spacing {spacing} must be positive"
        )));
    }
    let grid = performer.field.sample(spacing, margin);
    let cage = extract_isosurface(&grid, 0.0)?;
    if cage.vertex_count() == 0 {
        return Err(Error::Invalid(format!(
            "no cage at margin {margin} and spacing {spacing}: the grid is coarser than the body"
        )));
    }
    Ok(cage)
}

/// The performer's default cage: margin 5 cm, spacing 10 cm (scaled with
/// the performer), about 1 400 vertices whatever the template's size.
pub fn performer_cage(performer: &Performer) -> Result<TriMesh> {
    let s = performer.field.scale();
    offset_cage(performer, 0.05 * s, 0.1 * s)
}
