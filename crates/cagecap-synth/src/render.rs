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
use cagecap_vision::raster::NO_FACE;
use cagecap_vision::{Camera, Raster};
use image::ImageEncoder;
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use std::path::Path;

/// The chroma-key green of the background, sRGB 8-bit.
pub const GREEN_SCREEN: [u8; 3] = [0, 177, 64];

/// The silhouette of a raster into `out` (resized to the raster): 255 where
/// a face covers the pixel, 0 elsewhere.
pub fn silhouette_into(raster: &Raster, out: &mut Vec<u8>) {
    out.clear();
    out.extend(
        raster
            .face
            .iter()
            .map(|&f| if f == NO_FACE { 0 } else { 255 }),
    );
}

/// A shaded RGB image (row-major, 3 bytes per pixel) of `mesh` as
/// rasterized in `raster` by `camera`, with per-vertex `normals` and linear
/// `albedo`, into `out` (resized to the raster); uncovered pixels are
/// [`GREEN_SCREEN`]. Only covered pixels are shaded.
pub fn shade_into(
    mesh: &TriMesh,
    normals: &[[f64; 3]],
    albedo: &[[f32; 3]],
    camera: &Camera,
    raster: &Raster,
    out: &mut Vec<u8>,
) {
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
    let srgb = SrgbTable::get();
    let shade_pixel = |f: u32, bary: &[f32; 2], rgb: &mut [u8]| {
        let t = tris[f as usize].map(|v| v as usize);
        let [b1, b2] = bary.map(f64::from);
        let w = [1.0 - b1 - b2, b1, b2];
        let (n0, n1, n2) = (&normals[t[0]], &normals[t[1]], &normals[t[2]]);
        let (a0, a1, a2) = (&albedo[t[0]], &albedo[t[1]], &albedo[t[2]]);
        let n: [f64; 3] = std::array::from_fn(|i| w[0] * n0[i] + w[1] * n1[i] + w[2] * n2[i]);
        let a: [f64; 3] = std::array::from_fn(|i| {
            w[0] * a0[i] as f64 + w[1] * a1[i] as f64 + w[2] * a2[i] as f64
        });
        let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt().max(1e-12);
        let ndl = ((n[0] * l[0] + n[1] * l[1] + n[2] * l[2]) / len).max(0.0);
        let k = 0.3 + 0.7 * ndl;
        rgb.copy_from_slice(&a.map(|v| srgb.encode(v * k)));
    };
    // Green screen row by row (one copy per row), then the covered pixels,
    // skipping runs of 16 empty pixels at a time (all ids NO_FACE = all bits set).
    let row: Vec<u8> = GREEN_SCREEN.repeat(raster.width as usize);
    out.clear();
    out.reserve(raster.face.len() * 3);
    for _ in 0..raster.height {
        out.extend_from_slice(&row);
    }
    const RUN: usize = 16;
    for (run, faces) in raster.face.chunks(RUN).enumerate() {
        if faces.iter().fold(NO_FACE, |a, &f| a & f) == NO_FACE {
            continue;
        }
        for (k, &f) in faces.iter().enumerate() {
            if f == NO_FACE {
                continue;
            }
            let px = run * RUN + k;
            shade_pixel(f, &raster.bary[px], &mut out[px * 3..px * 3 + 3]);
        }
    }
}

/// Linear `[0, 1]` to 8-bit sRGB (IEC 61966-2-1 transfer curve):
/// `s = 12.92·v` for `v ≤ 0.0031308`, else `1.055·v^(1/2.4) − 0.055`, then
/// `⌊255·s + ½⌋`. Evaluated on the 255 thresholds where the 8-bit value
/// steps up (found once, exactly, by bisection on the curve), so it returns
/// exactly the curve's value without a power per call.
pub fn linear_to_srgb8(v: f64) -> u8 {
    SrgbTable::get().encode(v)
}

/// Bins of the sRGB threshold table: `v · BINS` is exact (a power of two),
/// and bins are narrower than the closest two thresholds (1/3 295 apart,
/// the curve's steepest slope being 12.92·255), so a bin holds at most one.
const SRGB_BINS: usize = 4096;

/// The 255 thresholds of [`linear_to_srgb8`] and, per bin of `[0, 1]`, how
/// many thresholds lie at or below the bin's start.
struct SrgbTable {
    steps: [f64; 255],
    below: Vec<u8>,
}

impl SrgbTable {
    fn get() -> &'static SrgbTable {
        static TABLE: std::sync::OnceLock<SrgbTable> = std::sync::OnceLock::new();
        TABLE.get_or_init(|| {
            let steps: [f64; 255] = std::array::from_fn(|i| {
                let k = i as u32 + 1;
                // Smallest v in [0, 1] with srgb8_curve(v) ≥ k.
                let (mut lo, mut hi) = (0.0f64, 1.0f64);
                loop {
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
            });
            let below = (0..=SRGB_BINS)
                .map(|b| {
                    let x = b as f64 / SRGB_BINS as f64;
                    steps.partition_point(|&t| t <= x) as u8
                })
                .collect();
            SrgbTable { steps, below }
        })
    }

    /// The number of thresholds `≤ v` (NaN and negatives: 0).
    #[inline]
    fn encode(&self, v: f64) -> u8 {
        // Saturating cast: NaN and negatives give bin 0, beyond 1 the last.
        let bin = ((v * SRGB_BINS as f64) as usize).min(SRGB_BINS);
        let mut k = self.below[bin] as usize;
        while k < 255 && self.steps[k] <= v {
            k += 1;
        }
        k as u8
    }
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
/// with fixed settings: fast compression (fdeflate), the Up filter for grey
/// masks and Paeth for colour. Measured on default-preset views these are
/// the fastest fixed filters at the adaptive filter's size (grey masks
/// 15.0 kB either way; colour 124.7 kB vs 125.5 kB adaptive, half its time).
pub fn encode_png(
    pixels: &[u8],
    width: u32,
    height: u32,
    channels: u8,
    path: &Path,
) -> Result<Vec<u8>> {
    let (colour, filter) = match channels {
        1 => (image::ExtendedColorType::L8, FilterType::Up),
        3 => (image::ExtendedColorType::Rgb8, FilterType::Paeth),
        _ => {
            return Err(Error::Invalid(format!(
                "{channels} channels: PNG output takes 1 or 3"
            )));
        }
    };
    let mut bytes = Vec::new();
    PngEncoder::new_with_quality(&mut bytes, CompressionType::Fast, filter)
        .write_image(pixels, width, height, colour)
        .map_err(|e| Error::Image {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
    Ok(bytes)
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
