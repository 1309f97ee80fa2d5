//! Silhouettes: binary masks read from PNG / JPEG / EXR, written as PNG,
//! and derived from colour frames by chroma keying (book §4.3.1).

use crate::{Error, Result};
use cagecap_geom::io::write_atomic;
use std::path::Path;

/// A binary silhouette, row-major (`data[y * width + x]`), 255 = foreground,
/// 0 = background. Pixel `(x, y)` is centred at integer coordinates (see
/// [`crate::camera`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mask {
    pub width: u32,
    pub height: u32,
    /// 0 or 255 per pixel.
    pub data: Vec<u8>,
}

impl Mask {
    /// An all-background mask.
    pub fn new(width: u32, height: u32) -> Mask {
        Mask {
            width,
            height,
            data: vec![0; width as usize * height as usize],
        }
    }

    /// Whether pixel `(x, y)` is foreground; `false` outside the image.
    #[inline]
    pub fn get(&self, x: i64, y: i64) -> bool {
        x >= 0
            && y >= 0
            && x < self.width as i64
            && y < self.height as i64
            && self.data[y as usize * self.width as usize + x as usize] > 127
    }

    /// Sets pixel `(x, y)` (which must be inside the image).
    #[inline]
    pub fn set(&mut self, x: u32, y: u32, on: bool) {
        self.data[y as usize * self.width as usize + x as usize] = if on { 255 } else { 0 };
    }

    /// Number of foreground pixels.
    pub fn count(&self) -> usize {
        self.data.iter().filter(|&&v| v > 127).count()
    }
}

/// Whether a path names an image format this crate reads (png, jpg, jpeg, exr).
pub fn is_image_path(p: &Path) -> bool {
    matches!(
        p.extension()
            .and_then(|e| e.to_str())
            .map(|e| e.to_ascii_lowercase())
            .as_deref(),
        Some("png" | "jpg" | "jpeg" | "exr")
    )
}

/// Width and height of an image file, read from its header only.
pub fn image_size(path: &Path) -> Result<(u32, u32)> {
    if ext(path) == "exr" {
        let m = read_mask(path)?;
        return Ok((m.width, m.height));
    }
    image::image_dimensions(path).map_err(|e| Error::image(path, e.to_string()))
}

fn ext(path: &Path) -> String {
    path.extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase())
        .unwrap_or_default()
}

/// Reads a mask: 8/16-bit grey (foreground > 127 of 255), the alpha channel
/// of grey+alpha or RGBA, the luminance of RGB (PNG, JPEG); from EXR the
/// `A` channel if present, else `Y`, else the first channel (foreground > 0.5).
pub fn read_mask(path: impl AsRef<Path>) -> Result<Mask> {
    let path = path.as_ref();
    if !path.is_file() {
        return Err(Error::Missing {
            path: path.to_path_buf(),
            message: "mask file does not exist".into(),
        });
    }
    if ext(path) == "exr" {
        return read_exr_mask(path);
    }
    let img = image::open(path).map_err(|e| Error::image(path, e.to_string()))?;
    let (width, height) = (img.width(), img.height());
    let data: Vec<u8> = if img.color().has_alpha() {
        img.to_luma_alpha8()
            .pixels()
            .map(|p| if p.0[1] > 127 { 255 } else { 0 })
            .collect()
    } else {
        img.to_luma8()
            .pixels()
            .map(|p| if p.0[0] > 127 { 255 } else { 0 })
            .collect()
    };
    Ok(Mask {
        width,
        height,
        data,
    })
}

fn read_exr_mask(path: &Path) -> Result<Mask> {
    let img = exr::prelude::read_first_flat_layer_from_file(path)
        .map_err(|e| Error::image(path, e.to_string()))?;
    let layer = &img.layer_data;
    let (w, h) = (layer.size.0, layer.size.1);
    let list = &layer.channel_data.list;
    let ch = list
        .iter()
        .find(|c| c.name.eq("A"))
        .or_else(|| list.iter().find(|c| c.name.eq("Y")))
        .or_else(|| list.first())
        .ok_or_else(|| Error::image(path, "EXR layer has no channels"))?;
    let data: Vec<u8> = ch
        .sample_data
        .values_as_f32()
        .map(|v| if v > 0.5 { 255 } else { 0 })
        .collect();
    if data.len() != w * h {
        return Err(Error::image(
            path,
            "EXR channel is subsampled; masks need one sample per pixel",
        ));
    }
    Ok(Mask {
        width: w as u32,
        height: h as u32,
        data,
    })
}

/// Writes a mask as an 8-bit grey PNG, atomically.
pub fn write_mask(path: impl AsRef<Path>, mask: &Mask) -> Result<()> {
    use image::ImageEncoder;
    let path = path.as_ref();
    if mask.data.len() != mask.width as usize * mask.height as usize {
        return Err(Error::image(path, "mask data does not match its size"));
    }
    let mut buf = Vec::new();
    image::codecs::png::PngEncoder::new_with_quality(
        &mut buf,
        image::codecs::png::CompressionType::Fast,
        image::codecs::png::FilterType::Sub,
    )
    .write_image(
        &mask.data,
        mask.width,
        mask.height,
        image::ExtendedColorType::L8,
    )
    .map_err(|e| Error::image(path, e.to_string()))?;
    write_atomic(path, |w| w.write_all(&buf))?;
    Ok(())
}

/// An 8-bit RGB colour frame, row-major.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ColorImage {
    pub width: u32,
    pub height: u32,
    pub data: Vec<[u8; 3]>,
}

/// Reads a colour frame (PNG or JPEG).
pub fn read_color_image(path: impl AsRef<Path>) -> Result<ColorImage> {
    let path = path.as_ref();
    let img = image::open(path).map_err(|e| Error::image(path, e.to_string()))?;
    let rgb = img.to_rgb8();
    Ok(ColorImage {
        width: rgb.width(),
        height: rgb.height(),
        data: rgb.pixels().map(|p| p.0).collect(),
    })
}

/// Chroma-key settings for [`chroma_key`].
#[derive(Debug, Clone, PartialEq)]
pub struct ChromaKey {
    /// The screen colour (sRGB); `None` estimates it as the median CIELAB
    /// colour of the image border, which a green or blue screen fills.
    pub screen: Option<[u8; 3]>,
    /// A pixel is background when its CIELAB distance ΔE*ab (CIE 1976) to
    /// the screen colour is below this.
    pub threshold: f64,
    /// Radius (pixels) of the square opening that removes foreground specks.
    pub open_radius: u32,
    /// Radius (pixels) of the square closing that bridges thin background cracks.
    pub close_radius: u32,
}

impl Default for ChromaKey {
    fn default() -> Self {
        ChromaKey {
            screen: None,
            threshold: 40.0,
            open_radius: 1,
            close_radius: 2,
        }
    }
}

/// sRGB (8-bit) to CIELAB (D65), the perceptual space of chroma keying.
pub fn srgb_to_lab(c: [u8; 3]) -> [f64; 3] {
    let lin = |v: u8| {
        let v = v as f64 / 255.0;
        if v <= 0.04045 {
            v / 12.92
        } else {
            ((v + 0.055) / 1.055).powf(2.4)
        }
    };
    let [r, g, b] = c.map(lin);
    let x = (0.4124 * r + 0.3576 * g + 0.1805 * b) / 0.95047;
    let y = 0.2126 * r + 0.7152 * g + 0.0722 * b;
    let z = (0.0193 * r + 0.1192 * g + 0.9505 * b) / 1.08883;
    let f = |t: f64| {
        if t > 216.0 / 24389.0 {
            t.cbrt()
        } else {
            (24389.0 / 27.0 * t + 16.0) / 116.0
        }
    };
    let (fx, fy, fz) = (f(x), f(y), f(z));
    [116.0 * fy - 16.0, 500.0 * (fx - fy), 200.0 * (fy - fz)]
}

/// Foreground mask of a colour frame shot against a green or blue screen:
/// background where ΔE*ab to the screen colour is below the threshold
/// (Smith & Blinn, "Blue screen matting", SIGGRAPH 1996, here in CIELAB),
/// then a morphological opening and closing (Serra 1982) and hole filling
/// (background not connected to the image border becomes foreground).
pub fn chroma_key(image: &ColorImage, key: &ChromaKey) -> Mask {
    let (w, h) = (image.width as usize, image.height as usize);
    let screen = match key.screen {
        Some(c) => srgb_to_lab(c),
        None => border_median_lab(image),
    };
    let t2 = key.threshold * key.threshold;
    let mut fg: Vec<u8> = image
        .data
        .iter()
        .map(|&c| {
            let l = srgb_to_lab(c);
            let d = (l[0] - screen[0]).powi(2)
                + (l[1] - screen[1]).powi(2)
                + (l[2] - screen[2]).powi(2);
            if d < t2 { 0 } else { 255 }
        })
        .collect();
    if key.open_radius > 0 {
        fg = morph(&fg, w, h, key.open_radius as usize, false);
        fg = morph(&fg, w, h, key.open_radius as usize, true);
    }
    if key.close_radius > 0 {
        fg = morph(&fg, w, h, key.close_radius as usize, true);
        fg = morph(&fg, w, h, key.close_radius as usize, false);
    }
    let mut m = Mask {
        width: image.width,
        height: image.height,
        data: fg,
    };
    fill_holes(&mut m);
    m
}

fn border_median_lab(image: &ColorImage) -> [f64; 3] {
    let (w, h) = (image.width as usize, image.height as usize);
    let mut border: Vec<[f64; 3]> = Vec::new();
    for x in 0..w {
        border.push(srgb_to_lab(image.data[x]));
        border.push(srgb_to_lab(image.data[(h - 1) * w + x]));
    }
    for y in 0..h {
        border.push(srgb_to_lab(image.data[y * w]));
        border.push(srgb_to_lab(image.data[y * w + w - 1]));
    }
    [0, 1, 2].map(|c| {
        let mut v: Vec<f64> = border.iter().map(|p| p[c]).collect();
        v.sort_by(|a, b| a.total_cmp(b));
        v.get(v.len() / 2).copied().unwrap_or(0.0)
    })
}

/// Square dilation (`max`, `dilate = true`) or erosion (`min`) of radius `r`,
/// separable; outside the image counts as background for dilation and as
/// foreground for erosion, so neither moves the border.
fn morph(src: &[u8], w: usize, h: usize, r: usize, dilate: bool) -> Vec<u8> {
    let pick = |a: u8, b: u8| if dilate { a.max(b) } else { a.min(b) };
    let mut tmp = src.to_vec();
    for y in 0..h {
        let row = &src[y * w..(y + 1) * w];
        for x in 0..w {
            let (a, b) = (x.saturating_sub(r), (x + r).min(w - 1));
            tmp[y * w + x] = row[a..=b].iter().copied().fold(row[x], pick);
        }
    }
    let mut out = tmp.clone();
    for y in 0..h {
        let (a, b) = (y.saturating_sub(r), (y + r).min(h - 1));
        for x in 0..w {
            let mut v = tmp[y * w + x];
            for yy in a..=b {
                v = pick(v, tmp[yy * w + x]);
            }
            out[y * w + x] = v;
        }
    }
    out
}

/// Fills holes: background pixels not 4-connected to the image border
/// become foreground.
pub fn fill_holes(mask: &mut Mask) {
    let (w, h) = (mask.width as usize, mask.height as usize);
    let mut outside = vec![false; w * h];
    let mut stack: Vec<usize> = Vec::new();
    let seed = |i: usize, stack: &mut Vec<usize>, outside: &mut Vec<bool>| {
        if mask.data[i] <= 127 && !outside[i] {
            outside[i] = true;
            stack.push(i);
        }
    };
    for x in 0..w {
        seed(x, &mut stack, &mut outside);
        seed((h - 1) * w + x, &mut stack, &mut outside);
    }
    for y in 0..h {
        seed(y * w, &mut stack, &mut outside);
        seed(y * w + w - 1, &mut stack, &mut outside);
    }
    while let Some(i) = stack.pop() {
        let (x, y) = (i % w, i / w);
        if x > 0 {
            seed(i - 1, &mut stack, &mut outside);
        }
        if x + 1 < w {
            seed(i + 1, &mut stack, &mut outside);
        }
        if y > 0 {
            seed(i - w, &mut stack, &mut outside);
        }
        if y + 1 < h {
            seed(i + w, &mut stack, &mut outside);
        }
    }
    for (v, o) in mask.data.iter_mut().zip(&outside) {
        if !o {
            *v = 255;
        }
    }
}

/// `⌊x⌋` as an integer, saturating, without a libm call (the default x86-64
/// target has no SSE4.1 rounding instruction); `0` for NaN, like `as`.
#[inline]
pub(crate) fn floor_i64(x: f64) -> i64 {
    if x.abs() < 4_503_599_627_370_496.0 {
        // SAFETY: |x| < 2^52, so x is finite and its truncation fits an
        // i64 (one cvttsd2si, without the saturation checks of `as`).
        let t = unsafe { x.to_int_unchecked::<i64>() };
        t - ((t as f64) > x) as i64
    } else {
        let t = x as i64;
        t.saturating_sub(((t as f64) > x) as i64)
    }
}

/// The pixel whose centre (integer coordinates, [`crate::camera`]) is
/// nearest to image coordinate `c`: `⌊c + ½⌋`.
#[inline]
pub(crate) fn pixel_of(c: f64) -> i64 {
    floor_i64(c + 0.5)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floor_i64_is_the_saturating_floor() {
        let mut rng = cagecap_testkit::Lcg::new(5);
        let mut xs = vec![
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.0,
            -1.0,
            -1e-300,
            4_503_599_627_370_495.5,
            -4_503_599_627_370_495.5,
            4_503_599_627_370_496.0,
            -4_503_599_627_370_497.0,
            1e19,
            -1e19,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ];
        for _ in 0..20_000 {
            let s = rng.next_u64();
            let m = (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
            xs.push(m * 10f64.powi((s % 40) as i32 - 10));
        }
        for x in xs {
            assert_eq!(floor_i64(x), x.floor() as i64, "{x}");
        }
        assert_eq!(floor_i64(f64::NAN), 0);
    }

    #[test]
    fn chroma_key_recovers_a_disc_with_a_hole_and_specks() {
        let (w, h) = (120u32, 90u32);
        let mut img = ColorImage {
            width: w,
            height: h,
            data: vec![[40, 190, 60]; (w * h) as usize],
        };
        let mut truth = Mask::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let (dx, dy) = (x as f64 - 60.0, y as f64 - 45.0);
                let r = (dx * dx + dy * dy).sqrt();
                if r < 30.0 {
                    truth.set(x, y, true);
                    // Skin-ish colour, with a greenish blotch inside (a "hole").
                    img.data[(y * w + x) as usize] = if r < 5.0 {
                        [45, 185, 62]
                    } else {
                        [200, 150, 120]
                    };
                }
            }
        }
        // An isolated pixel of noise in the background.
        img.data[(10 * w + 10) as usize] = [250, 20, 20];
        let m = chroma_key(&img, &ChromaKey::default());
        let wrong = m
            .data
            .iter()
            .zip(&truth.data)
            .filter(|(a, b)| a != b)
            .count();
        assert!(wrong < 20, "{wrong} pixels wrong");
        assert!(!m.get(10, 10));
        assert!(m.get(60, 45));
    }

    #[test]
    fn masks_from_jpeg_and_exr() {
        let dir = std::env::temp_dir().join(format!("cagecap-mask-fmt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (w, h) = (40u32, 30u32);
        let on = |x: u32, y: u32| (10..30).contains(&x) && (8..22).contains(&y);
        let grey =
            image::GrayImage::from_fn(w, h, |x, y| image::Luma([if on(x, y) { 255 } else { 0 }]));
        let jpg = dir.join("m.jpg");
        grey.save(&jpg).unwrap();
        let m = read_mask(&jpg).unwrap();
        assert_eq!((m.width, m.height), (w, h));
        // JPEG ringing may flip a pixel right at the edge, never deep inside.
        assert!(m.get(20, 15) && !m.get(2, 2));
        let wrong = (0..h)
            .flat_map(|y| (0..w).map(move |x| (x, y)))
            .filter(|&(x, y)| m.get(x as i64, y as i64) != on(x, y))
            .count();
        assert!(wrong < 10, "{wrong}");
        let exr_path = dir.join("m.exr");
        exr::prelude::write_rgba_file(&exr_path, w as usize, h as usize, |x, y| {
            let a = if on(x as u32, y as u32) { 1.0f32 } else { 0.0 };
            (0.2f32, 0.3f32, 0.4f32, a)
        })
        .unwrap();
        let m = read_mask(&exr_path).unwrap();
        for y in 0..h {
            for x in 0..w {
                assert_eq!(m.get(x as i64, y as i64), on(x, y), "({x}, {y})");
            }
        }
        let bad = dir.join("bad.exr");
        std::fs::write(&bad, b"v/1\x01 not exr").unwrap();
        assert!(read_mask(&bad).unwrap_err().to_string().contains("bad.exr"));
    }

    #[test]
    fn mask_png_round_trip_and_bad_file() {
        let dir = std::env::temp_dir().join(format!("cagecap-mask-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut m = Mask::new(7, 5);
        m.set(3, 2, true);
        m.set(6, 4, true);
        let p = dir.join("m.png");
        write_mask(&p, &m).unwrap();
        assert_eq!(read_mask(&p).unwrap(), m);
        let bad = dir.join("bad.png");
        std::fs::write(&bad, b"not a png").unwrap();
        let e = read_mask(&bad).unwrap_err().to_string();
        assert!(e.contains("bad.png"), "{e}");
    }
}
