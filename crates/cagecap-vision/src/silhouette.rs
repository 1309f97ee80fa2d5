//! Silhouette overlap error (book §3.3.4): the XOR between a mesh's rendered
//! silhouettes and the captured ones.

use crate::camera::Camera;
use crate::mask::Mask;
use crate::raster::render_silhouette;
use crate::{Error, Result};
use cagecap_geom::TriMesh;
use rayon::prelude::*;

/// XOR error of a mesh against captured silhouettes.
#[derive(Debug, Clone, PartialEq)]
pub struct SilhouetteError {
    /// `100 · Σ_c |S_c ⊕ R_c| / Σ_c |S_c|`: XOR pixels over captured
    /// foreground pixels, all cameras together.
    pub percent: f64,
    /// The same ratio per camera, in camera order.
    pub per_camera: Vec<f64>,
    /// `|S_c ⊕ R_c|` per camera.
    pub xor_pixels: Vec<u64>,
    /// `|S_c|` (captured foreground) per camera.
    pub foreground_pixels: Vec<u64>,
}

/// Number of pixels where two masks of the same size differ.
pub fn mask_xor(a: &Mask, b: &Mask) -> u64 {
    a.data
        .iter()
        .zip(&b.data)
        .filter(|(x, y)| (**x > 127) != (**y > 127))
        .count() as u64
}

/// Silhouette overlap error (Savoye 2014 §3.3.4; the silhouette term of
/// Vlasic et al. 2008 and Starck & Hilton 2007): each camera renders the
/// mesh ([`render_silhouette`]) and counts the pixels where the rendering
/// and the captured mask `S_c` disagree, in percent of `|S_c|`. Errors when
/// the counts differ, a mask's size differs from its camera's, or a captured
/// silhouette is empty (the ratio would be undefined).
pub fn silhouette_error(
    mesh: &TriMesh,
    cameras: &[Camera],
    masks: &[Mask],
) -> Result<SilhouetteError> {
    if cameras.len() != masks.len() || cameras.is_empty() {
        return Err(Error::Invalid(format!(
            "silhouette error needs one mask per camera: {} cameras, {} masks",
            cameras.len(),
            masks.len()
        )));
    }
    for (c, m) in cameras.iter().zip(masks) {
        if (c.width, c.height) != (m.width, m.height) {
            return Err(Error::camera(
                &c.name,
                format!(
                    "mask is {}x{} but the camera is {}x{}",
                    m.width, m.height, c.width, c.height
                ),
            ));
        }
    }
    let counts: Vec<(u64, u64)> = cameras
        .par_iter()
        .zip(masks)
        .map(|(c, m)| {
            let r = render_silhouette(mesh, c);
            (mask_xor(&r, m), m.count() as u64)
        })
        .collect();
    if let Some(i) = counts.iter().position(|c| c.1 == 0) {
        return Err(Error::camera(
            &cameras[i].name,
            "the captured silhouette is empty, so the XOR error (relative to it) is undefined",
        ));
    }
    let xor: u64 = counts.iter().map(|c| c.0).sum();
    let fg: u64 = counts.iter().map(|c| c.1).sum();
    Ok(SilhouetteError {
        percent: 100.0 * xor as f64 / fg as f64,
        per_camera: counts
            .iter()
            .map(|c| 100.0 * c.0 as f64 / c.1 as f64)
            .collect(),
        xor_pixels: counts.iter().map(|c| c.0).collect(),
        foreground_pixels: counts.iter().map(|c| c.1).collect(),
    })
}
