//! Rendering a capture's images: binary silhouettes and shaded colour
//! frames on a green screen, from the vision layer's rasterizer (its
//! per-pixel face id and barycentric map, book §2.3.3), encoded as PNG with
//! fixed settings so the bytes never depend on the machine.
//!
//! Shading is Lambertian (`c = albedo · (a + (1 − a) · max(0, n·l))`,
//! ambient `a = 0.3`) under a light at the camera raised by 30°, with the
//! vertex normals and albedos interpolated by the barycentric map (Gouraud-
//! style attribute interpolation, Phong normals), then encoded in sRGB.

use crate::{Error, Result};
use cagecap_geom::TriMesh;
use cagecap_vision::{Camera, Raster};
use image::ImageEncoder;
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use std::path::Path;

/// The chroma-key green of the background, sRGB 8-bit.
pub const GREEN_SCREEN: [u8; 3] = [0, 177, 64];

/// The silhouette of a raster: 255 where a face covers the pixel, 0 elsewhere.
pub fn silhouette_pixels(raster: &Raster) -> Vec<u8> {
    raster
        .face
        .iter()
        .map(|&f| if f == u32::MAX { 0 } else { 255 })
        .collect()
}

/// A shaded RGB image (row-major, 3 bytes per pixel) of `mesh` as
/// rasterized in `raster` by `camera`, with per-vertex `normals` and linear
/// `albedo`; uncovered pixels are [`GREEN_SCREEN`].
pub fn shade(
    mesh: &TriMesh,
    normals: &[[f64; 3]],
    albedo: &[[f32; 3]],
    camera: &Camera,
    raster: &Raster,
) -> Vec<u8> {
    // Light direction in world coordinates: towards the camera, raised.
    let r = camera.r;
    let back = [-r[2][0], -r[2][1], -r[2][2]]; // minus the viewing direction
    let upc = [-r[1][0], -r[1][1], -r[1][2]]; // camera up (its y points down)
    let (s, c) = 30f64.to_radians().sin_cos();
    let mut l = [0.0; 3];
    for i in 0..3 {
        l[i] = c * back[i] + s * upc[i];
    }
    let tris = mesh.triangles();
    let mut out = vec![0u8; raster.face.len() * 3];
    for (px, (&f, bary)) in raster.face.iter().zip(&raster.bary).enumerate() {
        let rgb = if f == u32::MAX {
            GREEN_SCREEN
        } else {
            let t = tris[f as usize];
            let [b1, b2] = bary.map(f64::from);
            let w = [1.0 - b1 - b2, b1, b2];
            let mut n = [0.0; 3];
            let mut a = [0.0; 3];
            for k in 0..3 {
                let v = t[k] as usize;
                for i in 0..3 {
                    n[i] += w[k] * normals[v][i];
                    a[i] += w[k] * albedo[v][i] as f64;
                }
            }
            let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt().max(1e-12);
            let ndl = ((n[0] * l[0] + n[1] * l[1] + n[2] * l[2]) / len).max(0.0);
            let k = 0.3 + 0.7 * ndl;
            a.map(|v| linear_to_srgb8(v * k))
        };
        out[px * 3..px * 3 + 3].copy_from_slice(&rgb);
    }
    out
}

/// Linear `[0, 1]` to 8-bit sRGB (IEC 61966-2-1 transfer curve):
/// `s = 12.92·v` for `v ≤ 0.0031308`, else `1.055·v^(1/2.4) − 0.055`, then
/// `⌊255·s + ½⌋`. Evaluated by binary search over the 255 thresholds where
/// the 8-bit value steps up (found once, exactly, by bisection on the
/// curve), so each call costs eight comparisons and returns exactly the
/// curve's value.
pub fn linear_to_srgb8(v: f64) -> u8 {
    static STEPS: std::sync::OnceLock<Vec<f64>> = std::sync::OnceLock::new();
    let steps = STEPS.get_or_init(|| {
        (1..=255u32)
            .map(|k| {
                // Smallest v in [0, 1] with srgb8_curve(v) ≥ k.
                let (mut lo, mut hi) = (0.0f64, 1.0f64);
                while hi - lo > 0.0 {
                    let mid = lo + 0.5 * (hi - lo);
                    if mid == lo || mid == hi {
                        break;
                    }
                    if srgb8_curve(mid) as u32 >= k {
                        hi = mid;
                    } else {
                        lo = mid;
                    }
                }
                if srgb8_curve(lo) as u32 >= k { lo } else { hi }
            })
            .collect()
    });
    steps.partition_point(|&t| t <= v) as u8
}

/// The transfer curve of [`linear_to_srgb8`] evaluated directly.
fn srgb8_curve(v: f64) -> u8 {
    let v = v.clamp(0.0, 1.0);
    let s = if v <= 0.003_130_8 {
        12.92 * v
    } else {
        1.055 * v.powf(1.0 / 2.4) - 0.055
    };
    (s * 255.0 + 0.5).floor() as u8
}

/// PNG bytes of an 8-bit grey (`channels` 1) or RGB (`channels` 3) image,
/// with fixed compression (fast) and filter (adaptive) settings.
pub fn encode_png(
    pixels: &[u8],
    width: u32,
    height: u32,
    channels: u8,
    path: &Path,
) -> Result<Vec<u8>> {
    let colour = match channels {
        1 => image::ExtendedColorType::L8,
        3 => image::ExtendedColorType::Rgb8,
        _ => {
            return Err(Error::Invalid(format!(
                "{channels} channels: PNG output takes 1 or 3"
            )));
        }
    };
    let mut bytes = Vec::new();
    PngEncoder::new_with_quality(&mut bytes, CompressionType::Fast, FilterType::Adaptive)
        .write_image(pixels, width, height, colour)
        .map_err(|e| Error::Image {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
    Ok(bytes)
}

/// Encodes and writes a PNG atomically (see [`encode_png`]).
pub fn write_png(path: &Path, pixels: &[u8], width: u32, height: u32, channels: u8) -> Result<()> {
    let bytes = encode_png(pixels, width, height, channels, path)?;
    cagecap_geom::io::write_atomic(path, |w| w.write_all(&bytes))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn srgb_curve_end_points_and_monotonicity() {
        assert_eq!(linear_to_srgb8(0.0), 0);
        assert_eq!(linear_to_srgb8(1.0), 255);
        assert_eq!(linear_to_srgb8(0.5), 188);
        let mut prev = 0;
        for i in 0..=1000 {
            let v = linear_to_srgb8(i as f64 / 1000.0);
            assert!(v >= prev);
            prev = v;
        }
    }

    #[test]
    fn srgb_steps_equal_the_curve() {
        let mut x = 0x9e37_79b9_7f4a_7c15u64;
        for i in 0..200_000u32 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let v = match i % 4 {
                0 => (x >> 11) as f64 / (1u64 << 53) as f64,
                1 => (x >> 11) as f64 / (1u64 << 53) as f64 * 0.01,
                2 => (x >> 11) as f64 / (1u64 << 53) as f64 * 1.4 - 0.2,
                _ => i as f64 / 200_000.0,
            };
            assert_eq!(linear_to_srgb8(v), srgb8_curve(v), "{v}");
        }
        for k in 0..=255u32 {
            // Around every step, to the last bit.
            let t = (0..=1_000_000u32)
                .map(|i| i as f64 / 1e6)
                .find(|&v| srgb8_curve(v) as u32 >= k)
                .unwrap();
            for v in [
                t,
                f64::from_bits(t.to_bits().saturating_sub(1)),
                f64::from_bits(t.to_bits() + 1),
            ] {
                assert_eq!(linear_to_srgb8(v), srgb8_curve(v), "{v}");
            }
        }
        assert_eq!(linear_to_srgb8(f64::NAN), srgb8_curve(f64::NAN));
    }

    #[test]
    fn png_round_trips() {
        let px: Vec<u8> = (0..12 * 10 * 3).map(|i| (i * 7 % 256) as u8).collect();
        let bytes = encode_png(&px, 12, 10, 3, Path::new("x.png")).unwrap();
        let img = image::load_from_memory(&bytes).unwrap().to_rgb8();
        assert_eq!(img.as_raw(), &px);
        assert_eq!(
            bytes,
            encode_png(&px, 12, 10, 3, Path::new("x.png")).unwrap()
        );
        assert!(encode_png(&px, 12, 10, 2, Path::new("x.png")).is_err());
    }
}
