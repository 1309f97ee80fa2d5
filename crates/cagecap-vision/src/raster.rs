//! The software rasterizer: depth buffer, per-pixel face ids and
//! barycentric coordinates (the book's "barycentric map", §2.3.3),
//! silhouettes and per-vertex visibility.
//!
//! Conventions: pixel `(i, j)` is sampled at its centre, the integer point
//! `(u, v) = (i, j)` of the OpenCV convention ([`crate::camera`]). A pixel
//! belongs to a triangle when its centre lies inside or on the triangle's
//! projection (both orientations: there is no back-face culling, so a
//! pixel shows the nearest surface like a ray cast through its centre).
//! Vertices are projected with the camera's distortion and triangles are
//! filled as straight-edged in the image (exact for a pinhole camera).
//! Triangles crossing the near plane (`z = z_near`, a tiny fraction of the
//! farthest vertex depth) are clipped in camera space.

use crate::camera::Camera;
use crate::mask::{Mask, floor_i64};
use cagecap_geom::TriMesh;
use cagecap_geom::isa::Isa;
use rayon::prelude::*;

/// Face id of a pixel that shows no triangle.
pub const NO_FACE: u32 = u32::MAX;

/// Rows per band: the unit of binning and of parallel work.
const BAND: usize = 32;

/// A rendered view, row-major (`index = v * width + u`).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Raster {
    pub width: u32,
    pub height: u32,
    /// Camera-space depth `z_c` of the nearest surface; `f32::INFINITY` where empty.
    pub depth: Vec<f32>,
    /// Index of the visible triangle; [`NO_FACE`] where empty.
    pub face: Vec<u32>,
    /// Perspective-correct barycentric coordinates `(β₁, β₂)` of the pixel
    /// centre's surface point on that triangle's corners 1 and 2 (corner 0
    /// has `1 − β₁ − β₂`); `[0, 0]` where empty.
    pub bary: Vec<[f32; 2]>,
}

impl Raster {
    /// The surface point seen at a pixel, `Σ βᵢ·pᵢ`, or `None` where empty
    /// or when the raster has no barycentric map ([`rasterize_depth_into`]).
    pub fn surface_point(&self, mesh: &TriMesh, u: u32, v: u32) -> Option<[f64; 3]> {
        if u >= self.width || v >= self.height {
            return None;
        }
        let i = v as usize * self.width as usize + u as usize;
        let f = *self.face.get(i)?;
        if f == NO_FACE || f as usize >= mesh.face_count() {
            return None;
        }
        let [a, b, c] = mesh.face_corners(f as usize);
        let [b1, b2] = self.bary.get(i)?.map(|x| x as f64);
        let b0 = 1.0 - b1 - b2;
        Some([0, 1, 2].map(|k| b0 * a[k] + b1 * b[k] + b2 * c[k]))
    }

    /// The silhouette: foreground where a face is visible.
    pub fn silhouette(&self) -> Mask {
        Mask {
            width: self.width,
            height: self.height,
            data: self
                .face
                .iter()
                .map(|&f| if f == NO_FACE { 0 } else { 255 })
                .collect(),
        }
    }
}

/// Subpixel units per pixel: corners are snapped to `1/SUB` pixel so edge
/// functions are evaluated exactly in integers.
const SUB: i64 = 1 << SHIFT;
const SHIFT: u32 = 12;

/// Largest corner coordinate, in pixels, handled by the exact integer edge
/// functions (`2¹⁶` px, `2²⁸` subpixel units: products stay below `2⁵⁸`).
/// Triangles reaching farther are clipped in the image plane to
/// `[-GUARD/2, size + GUARD/2]` (images up to 32 768 pixels a side).
const GUARD: f64 = 65_536.0;

/// Horizontally adjacent pixels tested at once: edge functions, depth test
/// and resolve run on fixed arrays of this many lanes, which LLVM turns
/// into one AVX-512 register of `i32`/`f32` (two with AVX2).
const LANES: usize = 16;

/// Pixel-centre bounding boxes at most this many pixels wide take the
/// small-triangle path (per-pixel edge tests over the box, [`small_mask`]);
/// wider ones find each row's run first ([`ScreenTri::span`]).
const SMALL_WIDTH: i32 = 4 * LANES as i32;

/// `0.0, 1.0, …` per lane.
const LANE_F64: [f64; LANES] = {
    let mut a = [0.0; LANES];
    let mut l = 0;
    while l < LANES {
        a[l] = l as f64;
        l += 1;
    }
    a
};

/// One screen-space triangle ready for filling: the 128-byte record (two
/// cache lines, aligned) that the coverage kernels read per triangle and
/// band. The barycentric planes, needed only by the resolve of the visible
/// triangles, live apart in [`Planes`].
#[derive(Clone, Copy)]
#[repr(C, align(64))]
struct ScreenTri {
    /// Inclusive pixel bounding box `[x0, x1, y0, y1]`, clipped to the image.
    bb: [i32; 4],
    /// Edge `k` (opposite corner `k`) as `E(X, Y) = A·X + B·Y + C` over
    /// subpixel coordinates, `≥ 0` inside, exact: `[A, B]` (differences of
    /// snapped corners within the guard band, below `2³⁰` in magnitude).
    ab: [[i32; 2]; 3],
    /// `⌊C / SUB⌋` of each edge (pixel centres are multiples of `SUB`).
    c: [i64; 3],
    /// The screen-affine `1/z` plane through corner 0 `(x₀, y₀)`:
    /// `[1/z₀, ∂/∂y, y₀, ∂/∂x · x₀, ∂/∂x]`, so that row `y` has
    /// `1/z = (1/z₀ + ∂/∂y · (y − y₀)) − ∂/∂x · x₀ + ∂/∂x · x`.
    iz: [f64; 5],
    face: u32,
    /// The small-triangle path applies: the box is at most [`SMALL_WIDTH`]
    /// pixels wide and the edge functions at pixel centres, divided by
    /// `SUB`, stay within `±2²⁹` over the box and a chunk beyond it.
    small: bool,
}

/// The perspective-correct attribute planes of a screen triangle, read by
/// the resolve for the barycentric map only.
#[derive(Clone, Copy)]
struct Planes {
    /// Corner 0 in pixels, the origin of the planes.
    origin: [f64; 2],
    /// Affine screen-space planes `[value at origin, ∂/∂x, ∂/∂y]` of
    /// `1/z`, `β₁/z`, `β₂/z`.
    plane: [[f64; 3]; 3],
}

impl Planes {
    const EMPTY: Planes = Planes {
        origin: [0.0; 2],
        plane: [[0.0; 3]; 3],
    };

    #[inline]
    fn attr(&self, k: usize, x: f64, y: f64) -> f64 {
        let p = &self.plane[k];
        p[0] + p[1] * (x - self.origin[0]) + p[2] * (y - self.origin[1])
    }
}

impl ScreenTri {
    /// The entry of a face with nothing to fill.
    const EMPTY: ScreenTri = ScreenTri {
        bb: [0, -1, 0, -1],
        ab: [[0; 2]; 3],
        c: [0; 3],
        iz: [0.0; 5],
        face: NO_FACE,
        small: true,
    };

    /// `∂(1/z)/∂x`.
    #[inline(always)]
    fn dx(&self) -> f64 {
        self.iz[4]
    }

    /// The screen-affine `1/z` of row `y` at `x = 0`: `1/z = base + ∂/∂x · x`.
    #[inline(always)]
    fn iz_row(&self, y: i32) -> f64 {
        let p = &self.iz;
        p[0] + p[1] * (y as f64 - p[2]) - p[3]
    }

    /// The per-pixel steps `A` of the edge values.
    #[inline(always)]
    fn step_x(&self) -> [i32; 3] {
        self.ab.map(|e| e[0])
    }

    /// The per-row steps `B` of the edge values.
    #[inline(always)]
    fn step_y(&self) -> [i32; 3] {
        self.ab.map(|e| e[1])
    }

    /// The pixel-centre edge values `n_k = ⌊E_k(x·SUB, y·SUB) / SUB⌋` at
    /// `(x, y)`: `E_k ≥ 0 ⇔ n_k ≥ 0` (pixel centres have subpixel
    /// coordinates that are multiples of `SUB`, so `E_k = SUB·(A·x + B·y) + C`).
    #[inline(always)]
    fn pixel_edges(&self, x: i32, y: i32) -> [i64; 3] {
        [0, 1, 2]
            .map(|k| self.ab[k][0] as i64 * x as i64 + self.ab[k][1] as i64 * y as i64 + self.c[k])
    }

    /// The inclusive run `(xa, xb)` of pixel centres of row `y` inside or on
    /// the triangle, within its box, if any: the run's ends are estimated
    /// in floating point from the edge lines, one pixel wider, then settled
    /// by the exact edge tests, so pixels on a shared edge belong to both
    /// triangles and none is lost.
    #[inline(always)]
    fn span(&self, y: i32) -> Option<(i32, i32)> {
        let (xs, xe) = (self.bb[0], self.bb[1]);
        let r = self.pixel_edges(0, y);
        let step = self.step_x().map(i64::from);
        let mut lo = xs as f64;
        let mut hi = xe as f64;
        for k in 0..3 {
            if step[k] > 0 {
                lo = lo.max(-(r[k] as f64) / step[k] as f64);
            } else if step[k] < 0 {
                hi = hi.min(-(r[k] as f64) / step[k] as f64);
            } else if r[k] < 0 {
                return None;
            }
        }
        // lo and hi are finite: integer quotients with nonzero divisors.
        if lo > hi + 2.0 {
            return None;
        }
        let inside = |x: i32| (0..3).all(|k| r[k] + step[k] * x as i64 >= 0);
        // ⌈lo⌉ − 1 and ⌊hi⌋ + 1 (lo, hi are within the box).
        let mut xa = ((-floor_i64(-lo)) as i32 - 1).max(xs);
        let mut xb = (floor_i64(hi) as i32 + 1).min(xe);
        while xa <= xb && !inside(xa) {
            xa += 1;
        }
        while xb >= xa && !inside(xb) {
            xb -= 1;
        }
        (xa <= xb).then_some((xa, xb))
    }
}

/// Which of the [`LANES`] pixels `x + l` of a small triangle's row are
/// inside or on it: `n` are its [`ScreenTri::pixel_edges`] at `x`, `a` their
/// steps per pixel, `count` the pixels left in the box.
#[inline(always)]
fn small_mask(n: [i32; 3], a: [i32; 3], count: i32) -> [bool; LANES] {
    let mut m = [false; LANES];
    for (l, m) in m.iter_mut().enumerate() {
        let l = l as i32;
        // All three non-negative ⇔ the sign bit of their OR is clear.
        *m = ((n[0] + a[0] * l) | (n[1] + a[1] * l) | (n[2] + a[2] * l)) >= 0 && l < count;
    }
    m
}

/// The first `count` lanes.
#[inline(always)]
fn run_mask(count: i32) -> [bool; LANES] {
    std::array::from_fn(|l| (l as i32) < count)
}

/// Records columns `x0..=x1` of scratch rows `r0..=r1` as touched.
#[inline(always)]
fn touch(lo: &mut [i32; BAND], hi: &mut [i32; BAND], r0: usize, r1: usize, x0: i32, x1: i32) {
    for (lo, hi) in lo[r0..=r1].iter_mut().zip(&mut hi[r0..=r1]) {
        *lo = (*lo).min(x0);
        *hi = (*hi).max(x1);
    }
}

/// Calls `chunk(row, x, inside)` for every run of [`LANES`] pixels
/// `x..x + LANES` of row `row` (relative to `y0`) that a triangle may cover
/// within rows `y0..y0 + rows`, with the lanes it covers, and records the
/// touched columns per row in `lo`/`hi`.
#[inline(always)]
fn cover(
    t: &ScreenTri,
    y0: i32,
    rows: usize,
    lo: &mut [i32; BAND],
    hi: &mut [i32; BAND],
    mut chunk: impl FnMut(usize, i32, &[bool; LANES]),
) {
    let ys = t.bb[2].max(y0);
    let ye = t.bb[3].min(y0 + rows as i32 - 1);
    let (x0, x1) = (t.bb[0], t.bb[1]);
    if ys > ye {
        return;
    }
    if t.small {
        // The bounds of `small` keep every value below in i32.
        let a = t.step_x();
        touch(lo, hi, (ys - y0) as usize, (ye - y0) as usize, x0, x1);
        for y in ys..=ye {
            let r = (y - y0) as usize;
            let n = t.pixel_edges(x0, y).map(|v| v as i32);
            let mut x = x0;
            while x <= x1 {
                let k = x - x0;
                let m = small_mask([0, 1, 2].map(|e| n[e] + a[e] * k), a, x1 - x + 1);
                if m.iter().any(|&b| b) {
                    chunk(r, x, &m);
                }
                x += LANES as i32;
            }
        }
    } else {
        for y in ys..=ye {
            let Some((xa, xb)) = t.span(y) else { continue };
            let r = (y - y0) as usize;
            lo[r] = lo[r].min(xa);
            hi[r] = hi[r].max(xb);
            let mut x = xa;
            while x <= xb {
                chunk(r, x, &run_mask(xb - x + 1));
                x += LANES as i32;
            }
        }
    }
}

/// `fn $name(isa, args…)`: `$imp(args…)` compiled for each [`Isa`] and
/// dispatched on `isa`. The band kernels are the same plain loops in each
/// set (exact integer edge tests, IEEE `f64`/`f32` arithmetic without
/// contraction), so every one gives the same pixels.
macro_rules! multiversion {
    ($name:ident => $imp:ident($($arg:ident: $ty:ty),* $(,)?)) => {
        fn $name(isa: Isa, $($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx512bw,avx512dq,avx512vl")]
                fn avx512($($arg: $ty),*) {
                    $imp($($arg),*)
                }
                #[target_feature(enable = "avx2")]
                fn avx2($($arg: $ty),*) {
                    $imp($($arg),*)
                }
                match isa {
                    // SAFETY: `Isa::Avx512` and `Isa::Avx2` come only from
                    // `Isa::detect`'s runtime checks of these features.
                    Isa::Avx512 => return unsafe { avx512($($arg),*) },
                    Isa::Avx2 => return unsafe { avx2($($arg),*) },
                    Isa::Portable => {}
                }
            }
            let _ = isa;
            $imp($($arg),*)
        }
    };
}

/// Renders a mesh: depth, face ids and barycentric coordinates per pixel
/// (z-buffer algorithm, Catmull 1974; integer edge functions, Pineda 1988,
/// on corners snapped to 1/4096 pixel), parallel over bands of rows with
/// the triangles binned per band, deterministic (equal depths keep the
/// smaller face id; the same pixels for any thread count).
///
/// Coverage is tested [`LANES`] pixels at a time: small triangles (most of
/// a detailed mesh's at camera resolution) test every pixel of their box,
/// larger ones find each row's exact run first. The depth test compares
/// the screen-affine `1/z` in a per-thread band buffer; depth and the
/// perspective-correct barycentric coordinates are resolved once per
/// pixel, for the visible triangle only, and every output pixel is written
/// once.
pub fn rasterize(mesh: &TriMesh, camera: &Camera) -> Raster {
    let n = camera.width as usize * camera.height as usize;
    // Zeroed allocations are lazy (no pass over the memory before the
    // one that writes every pixel).
    let mut r = Raster {
        width: camera.width,
        height: camera.height,
        depth: vec![0.0; n],
        face: vec![0; n],
        bary: vec![[0.0; 2]; n],
    };
    rasterize_into(mesh, camera, &mut r);
    r
}

/// [`rasterize`] into caller-provided buffers (resized as needed), for
/// loops that render many frames.
pub fn rasterize_into(mesh: &TriMesh, camera: &Camera, out: &mut Raster) {
    render(Isa::detect(), mesh, camera, out, true);
}

/// The depth buffer and face ids of [`rasterize_into`] without the
/// barycentric map (`out.bary` is left empty, so
/// [`Raster::surface_point`] answers `None`): what visibility, silhouettes
/// and depth tests need, for about half the memory traffic. Depths and
/// face ids equal [`rasterize`]'s.
pub fn rasterize_depth_into(mesh: &TriMesh, camera: &Camera, out: &mut Raster) {
    render(Isa::detect(), mesh, camera, out, false);
}

/// Per-thread band buffers (row stride `width + LANES`): the nearest `1/z`
/// so far, its screen triangle's index plus one, and silhouette coverage;
/// all zero between bands.
#[derive(Default)]
struct BandScratch {
    iz: Vec<f32>,
    slot: Vec<u32>,
    cover: Vec<u8>,
}

impl BandScratch {
    fn ensure(&mut self, n: usize) {
        if self.iz.len() < n {
            *self = BandScratch {
                iz: vec![0.0; n],
                slot: vec![0; n],
                cover: vec![0; n],
            };
        }
    }
}

thread_local! {
    static SCRATCH: std::cell::RefCell<BandScratch> = std::cell::RefCell::default();
}

fn render(isa: Isa, mesh: &TriMesh, camera: &Camera, out: &mut Raster, with_bary: bool) {
    let (w, h) = (camera.width as usize, camera.height as usize);
    out.width = camera.width;
    out.height = camera.height;
    // Every pixel is written below: no clearing of reused buffers.
    out.depth.resize(w * h, 0.0);
    out.face.resize(w * h, 0);
    if with_bary {
        out.bary.resize(w * h, [0.0; 2]);
    } else {
        out.bary.clear();
    }
    if w == 0 || h == 0 {
        return;
    }
    let screen = setup(mesh, camera, with_bary);
    let nb = h.div_ceil(BAND);
    let mut bary: Vec<Option<&mut [[f32; 2]]>> = if with_bary {
        out.bary.chunks_mut(BAND * w).map(Some).collect()
    } else {
        (0..nb).map(|_| None).collect()
    };
    out.depth
        .par_chunks_mut(BAND * w)
        .zip(out.face.par_chunks_mut(BAND * w))
        .zip(bary.par_iter_mut())
        .enumerate()
        // One band (chunk) per task: stealing balances the threads by
        // the work of each, not by its share of the rows.
        .with_max_len(1)
        .for_each(|(b, ((depth, face), bary))| {
            SCRATCH.with_borrow_mut(|s| {
                s.ensure(BAND * (w + LANES));
                let band = DepthBand {
                    screen: &screen,
                    b,
                    y0: (b * BAND) as i32,
                    w,
                    stream: isa_streams(isa),
                };
                depth_band(isa, &band, depth, face, bary.as_deref_mut(), s);
            })
        });
    screen.recycle();
}

/// The shared inputs of one band's depth pass.
struct DepthBand<'a> {
    /// The binned triangles (with their planes for the barycentric map).
    screen: &'a Screen,
    /// The band's index.
    b: usize,
    /// First row of the band.
    y0: i32,
    w: usize,
    /// Write the background with streaming stores ([`isa_streams`]).
    stream: bool,
}

/// Coverage of one band's triangles (`list`, ascending indices into
/// `tris`, whose first is the view's triangle `offset`) over rows
/// `y0..y0 + rows` into scratch rows of stride `ws` (`width + LANES`):
/// with `DEPTH`, the nearest `1/z` and its slot (view-wide triangle index plus one)
/// per pixel in `iz`/`slot` (ascending order and a strict `>` keep the
/// smaller face id on equal depths), otherwise `0xFF` per covered pixel in
/// `cov`; the touched columns per row in `lo`/`hi`.
#[allow(clippy::too_many_arguments)]
fn cover_band<const DEPTH: bool>(
    isa: Isa,
    tris: &[ScreenTri],
    offset: u32,
    list: &[u32],
    y0: i32,
    rows: usize,
    ws: usize,
    iz: &mut [f32],
    slot: &mut [u32],
    cov: &mut [u8],
    lo: &mut [i32; BAND],
    hi: &mut [i32; BAND],
) {
    #[cfg(target_arch = "x86_64")]
    {
        #[allow(clippy::too_many_arguments)]
        #[target_feature(enable = "avx2")]
        fn avx2<const DEPTH: bool>(
            tris: &[ScreenTri],
            offset: u32,
            list: &[u32],
            y0: i32,
            rows: usize,
            ws: usize,
            iz: &mut [f32],
            slot: &mut [u32],
            cov: &mut [u8],
            lo: &mut [i32; BAND],
            hi: &mut [i32; BAND],
        ) {
            cover_band_portable::<DEPTH>(tris, offset, list, y0, rows, ws, iz, slot, cov, lo, hi)
        }
        match isa {
            // SAFETY: `Isa::Avx512` and `Isa::Avx2` come only from
            // `Isa::detect`'s runtime checks of these features.
            Isa::Avx512 => {
                return unsafe {
                    avx512::cover_band::<DEPTH>(
                        tris, offset, list, y0, rows, ws, iz, slot, cov, lo, hi,
                    )
                };
            }
            Isa::Avx2 => {
                return unsafe {
                    avx2::<DEPTH>(tris, offset, list, y0, rows, ws, iz, slot, cov, lo, hi)
                };
            }
            Isa::Portable => {}
        }
    }
    let _ = isa;
    cover_band_portable::<DEPTH>(tris, offset, list, y0, rows, ws, iz, slot, cov, lo, hi)
}

/// [`cover_band`] as plain loops over [`LANES`]-pixel chunks.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn cover_band_portable<const DEPTH: bool>(
    tris: &[ScreenTri],
    offset: u32,
    list: &[u32],
    y0: i32,
    rows: usize,
    ws: usize,
    iz: &mut [f32],
    slot: &mut [u32],
    cov: &mut [u8],
    lo: &mut [i32; BAND],
    hi: &mut [i32; BAND],
) {
    for &ti in list {
        let t = &tris[ti as usize];
        let id = offset + ti + 1;
        let dx = t.dx();
        cover(t, y0, rows, lo, hi, |r, x, m| {
            let o = r * ws + x as usize;
            if DEPTH {
                let base = t.iz_row(y0 + r as i32);
                let d: &mut [f32; LANES] = (&mut iz[o..o + LANES]).try_into().unwrap();
                let f: &mut [u32; LANES] = (&mut slot[o..o + LANES]).try_into().unwrap();
                let xf = x as f64;
                for l in 0..LANES {
                    let z = (base + dx * (xf + LANE_F64[l])) as f32;
                    let win = m[l] & (z > d[l]);
                    d[l] = if win { z } else { d[l] };
                    f[l] = if win { id } else { f[l] };
                }
            } else {
                let c: &mut [u8; LANES] = (&mut cov[o..o + LANES]).try_into().unwrap();
                for l in 0..LANES {
                    c[l] |= (m[l] as u8).wrapping_neg();
                }
            }
        });
    }
}

/// One band of [`render`]: coverage and depth test in the scratch buffers,
/// then the resolve into the output rows, which clears the scratch again.
fn depth_band(
    isa: Isa,
    band: &DepthBand,
    depth: &mut [f32],
    face: &mut [u32],
    bary: Option<&mut [[f32; 2]]>,
    s: &mut BandScratch,
) {
    let ws = band.w + LANES;
    let rows = depth.len() / band.w;
    // Touched columns per row, inclusive.
    let mut lo = [i32::MAX; BAND];
    let mut hi = [-1i32; BAND];
    for (chunk, list) in band.screen.band(band.b) {
        cover_band::<true>(
            isa,
            &chunk.tris,
            chunk.offset,
            list,
            band.y0,
            rows,
            ws,
            &mut s.iz,
            &mut s.slot,
            &mut [],
            &mut lo,
            &mut hi,
        );
    }
    #[cfg(target_arch = "x86_64")]
    if band.stream && bary.is_none() && !band.screen.pieces {
        // SAFETY: `stream` only with `Isa::Avx512`, which comes from
        // `Isa::detect`'s runtime checks.
        unsafe { avx512::resolve_depth(band.w, (&lo, &hi), depth, face, s) };
        return;
    }
    resolve(isa, band, (&lo, &hi), depth, face, bary, s);
}

/// Whether the resolve writes the background with streaming
/// (non-temporal) stores: with AVX-512, where [`avx512::stream_fill`] exists.
fn isa_streams(isa: Isa) -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        isa == Isa::Avx512
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = isa;
        false
    }
}

multiversion!(resolve => resolve_impl(
    band: &DepthBand,
    touched: (&[i32; BAND], &[i32; BAND]),
    depth: &mut [f32],
    face: &mut [u32],
    bary: Option<&mut [[f32; 2]]>,
    s: &mut BandScratch,
));

/// Depth, face id and barycentric map of the winners of a band, every
/// output pixel written once (the background with streaming stores when
/// `band.stream`: a view is mostly background, and those stores skip
/// reading the lines they overwrite); the touched scratch (columns
/// `lo[r]..=hi[r]` of row `r` in `touched = (lo, hi)`) is cleared.
#[inline(always)]
fn resolve_impl(
    band: &DepthBand,
    (lo, hi): (&[i32; BAND], &[i32; BAND]),
    depth: &mut [f32],
    face: &mut [u32],
    mut bary: Option<&mut [[f32; 2]]>,
    s: &mut BandScratch,
) {
    let (w, y0, stream) = (band.w, band.y0, band.stream);
    let ws = w + LANES;
    let rows = depth.len() / w;
    for r in 0..rows {
        let o = r * w;
        let so = r * ws;
        let (drow, frow) = (&mut depth[o..o + w], &mut face[o..o + w]);
        let (a, z) = if lo[r] <= hi[r] {
            (lo[r] as usize, hi[r] as usize + 1)
        } else {
            (0, 0)
        };
        for range in [0..a, z..w] {
            #[cfg(target_arch = "x86_64")]
            if stream {
                // SAFETY: `stream` only with `Isa::Avx512`, which comes
                // from `Isa::detect`'s runtime checks.
                unsafe { avx512::stream_fill(&mut drow[range.clone()], &mut frow[range.clone()]) };
            } else {
                drow[range.clone()].fill(f32::INFINITY);
                frow[range.clone()].fill(NO_FACE);
            }
            #[cfg(not(target_arch = "x86_64"))]
            {
                let _ = stream;
                drow[range.clone()].fill(f32::INFINITY);
                frow[range.clone()].fill(NO_FACE);
            }
            if let Some(bary) = bary.as_deref_mut() {
                bary[o..o + w][range].fill([0.0; 2]);
            }
        }
        let (iz, slot) = (&mut s.iz[so + a..so + z], &mut s.slot[so + a..so + z]);
        // An empty pixel has 1/z = 0: depth +∞. The scratch is cleared as it
        // is read. The f32 quotient equals the f64 one rounded to f32
        // (double rounding is innocuous for a quotient when the wide format
        // has at least 2·24 + 2 bits: Figueroa 1995).
        for (d, v) in drow[a..z].iter_mut().zip(iz.iter_mut()) {
            *d = 1.0 / *v;
            *v = 0.0;
        }
        if band.screen.pieces {
            for (f, &k) in frow[a..z].iter_mut().zip(slot.iter()) {
                *f = match k {
                    0 => NO_FACE,
                    k => band.screen.tri(k as usize - 1).face,
                };
            }
        } else {
            // Triangle index = face id (0 − 1 wraps to NO_FACE).
            for (f, &k) in frow[a..z].iter_mut().zip(slot.iter()) {
                *f = k.wrapping_sub(1);
            }
        }
        if let Some(bary) = bary.as_deref_mut() {
            let y = (y0 as usize + r) as f64;
            for (x, (bc, &k)) in (a..z).zip(bary[o + a..o + z].iter_mut().zip(slot.iter())) {
                *bc = if k == 0 {
                    [0.0; 2]
                } else {
                    let t = band.screen.planes(k as usize - 1);
                    let x = x as f64;
                    let iz = t.attr(0, x, y);
                    [(t.attr(1, x, y) / iz) as f32, (t.attr(2, x, y) / iz) as f32]
                };
            }
        }
        slot.fill(0);
    }
    #[cfg(target_arch = "x86_64")]
    if stream {
        // Streaming stores are weakly ordered: fence them before the band
        // is handed back to other threads.
        // SAFETY: SSE is part of x86-64.
        unsafe { std::arch::x86_64::_mm_sfence() };
    }
}

/// The AVX-512 coverage kernel: [`cover`] with the [`LANES`] edge tests,
/// the `1/z` planes and the depth test in registers and masked stores of
/// the winners (the portable loops leave LLVM shuffling `bool` lanes).
/// Same integer edge values and the same `f64` operations in the same
/// order, rounded to `f32` the same way: the same pixels.
#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::{BAND, LANES, ScreenTri};
    use std::arch::x86_64::*;

    /// Lanes per row when two rows share a register.
    const HALF: usize = LANES / 2;

    /// `d.fill(∞)` and `f.fill(NO_FACE)` (equal lengths) with streaming
    /// stores for the 64-byte-aligned middle; the caller fences
    /// (`_mm_sfence`) before other threads read.
    #[target_feature(enable = "avx512f")]
    pub(super) fn stream_fill(d: &mut [f32], f: &mut [u32]) {
        stream_u32(f, super::NO_FACE);
        // SAFETY: f32 and u32 have the same size and alignment, and every
        // u32 is a valid f32 bit pattern.
        let d = unsafe { std::slice::from_raw_parts_mut(d.as_mut_ptr().cast::<u32>(), d.len()) };
        stream_u32(d, f32::INFINITY.to_bits());
    }

    #[target_feature(enable = "avx512f")]
    fn stream_u32(x: &mut [u32], v: u32) {
        let head = x.as_ptr().align_offset(64).min(x.len());
        let body = (x.len() - head) / LANES * LANES;
        x[..head].fill(v);
        let vv = _mm512_set1_epi32(v as i32);
        for c in x[head..head + body].chunks_exact_mut(LANES) {
            // SAFETY: `c` is LANES u32 = 64 bytes, 64-byte aligned.
            unsafe { _mm512_stream_si512(c.as_mut_ptr().cast(), vv) };
        }
        x[head + body..].fill(v);
    }

    /// The touched columns of the [`BAND`] rows of a band, `[lo, hi]` per
    /// row, in registers ([`LANES`] rows each): [`super::touch`] for a run
    /// of rows as masked minima and maxima.
    struct Touched {
        lo: [__m512i; BAND / LANES],
        hi: [__m512i; BAND / LANES],
    }

    const _: () = assert!(BAND % LANES == 0 && BAND <= 64);

    impl Touched {
        #[inline]
        #[target_feature(enable = "avx512f")]
        fn new() -> Touched {
            Touched {
                lo: [_mm512_set1_epi32(i32::MAX); BAND / LANES],
                hi: [_mm512_set1_epi32(-1); BAND / LANES],
            }
        }

        /// Columns `x0..=x1` of rows `r0..=r1` (`r0 ≤ r1 < BAND`).
        #[inline]
        #[target_feature(enable = "avx512f")]
        fn add(&mut self, r0: u32, r1: u32, x0: i32, x1: i32) {
            let rows = (u64::MAX >> (63 - r1)) & (u64::MAX << r0);
            let (a, b) = (_mm512_set1_epi32(x0), _mm512_set1_epi32(x1));
            for h in 0..BAND / LANES {
                let m = (rows >> (LANES * h)) as u16;
                self.lo[h] = _mm512_mask_min_epi32(self.lo[h], m, self.lo[h], a);
                self.hi[h] = _mm512_mask_max_epi32(self.hi[h], m, self.hi[h], b);
            }
        }

        /// Folds the registers into `lo`/`hi`.
        #[inline]
        #[target_feature(enable = "avx512f")]
        fn merge_into(&self, lo: &mut [i32; BAND], hi: &mut [i32; BAND]) {
            for h in 0..BAND / LANES {
                let (l, u) = (&mut lo[h * LANES..], &mut hi[h * LANES..]);
                // SAFETY: each part holds LANES i32.
                unsafe {
                    let pl = l.as_mut_ptr().cast();
                    let pu = u.as_mut_ptr().cast();
                    _mm512_storeu_si512(pl, _mm512_min_epi32(_mm512_loadu_si512(pl), self.lo[h]));
                    _mm512_storeu_si512(pu, _mm512_max_epi32(_mm512_loadu_si512(pu), self.hi[h]));
                }
            }
        }
    }

    /// [`super::resolve`] of a band without barycentric map or clipped
    /// pieces (face id = slot − 1): each output row written in one pass of
    /// streaming stores, [`LANES`] pixels at a time, the covered ones
    /// from the scratch and the rest as background, the read scratch
    /// cleared (no read of the output lines, no second pass). The same
    /// values: an untouched scratch pixel is zero, whose `1/0` is `+∞` and
    /// slot `0 − 1` is [`NO_FACE`](super::NO_FACE).
    #[target_feature(enable = "avx512f")]
    pub(super) fn resolve_depth(
        w: usize,
        (lo, hi): (&[i32; BAND], &[i32; BAND]),
        depth: &mut [f32],
        face: &mut [u32],
        s: &mut super::BandScratch,
    ) {
        let ws = w + LANES;
        let as_bits = |x: &mut [f32]| {
            // SAFETY: f32 and u32 have the same size and alignment, and
            // every u32 is a valid f32 bit pattern.
            unsafe { std::slice::from_raw_parts_mut(x.as_mut_ptr().cast::<u32>(), x.len()) }
        };
        let (depth, iz) = (as_bits(depth), as_bits(&mut s.iz));
        let one = _mm512_set1_ps(1.0);
        for r in 0..depth.len() / w {
            let (a, z) = if lo[r] <= hi[r] {
                (lo[r] as usize, hi[r] as usize + 1)
            } else {
                (0, 0)
            };
            let sr = r * ws..(r + 1) * ws;
            resolve_row(
                &mut depth[r * w..(r + 1) * w],
                &mut iz[sr.clone()],
                (a, z),
                |v| _mm512_castps_si512(_mm512_div_ps(one, _mm512_castsi512_ps(v))),
                |v| (1.0 / f32::from_bits(v)).to_bits(),
            );
            resolve_row(
                &mut face[r * w..(r + 1) * w],
                &mut s.slot[sr],
                (a, z),
                |v| _mm512_sub_epi32(v, _mm512_set1_epi32(1)),
                |v| v.wrapping_sub(1),
            );
        }
        // Streaming stores are weakly ordered: fence them before the band
        // is handed back to other threads.
        _mm_sfence();
    }

    /// One output row `out` from its scratch row `scratch` (`LANES` longer)
    /// touched in columns `a..z`: `vf`/`sf` map scratch bits to output
    /// bits (the background from a zero); the 64-byte-aligned middle with
    /// streaming stores, chunks outside `a..z` without reading the scratch.
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn resolve_row(
        out: &mut [u32],
        scratch: &mut [u32],
        (a, z): (usize, usize),
        vf: impl Fn(__m512i) -> __m512i,
        sf: impl Fn(u32) -> u32,
    ) {
        let n = out.len();
        assert!(scratch.len() >= n + LANES);
        let head = out.as_ptr().align_offset(64).min(n);
        let body = head + (n - head) / LANES * LANES;
        let background = _mm512_set1_epi32(sf(0) as i32);
        for i in (0..head).chain(body..n) {
            out[i] = sf(scratch[i]);
            scratch[i] = 0;
        }
        let (o, sp) = (out.as_mut_ptr(), scratch.as_mut_ptr());
        for x in (head..body).step_by(LANES) {
            // SAFETY: x + LANES ≤ body ≤ n ≤ scratch.len() (asserted), and
            // out[x..] is 64-byte aligned.
            unsafe {
                let v = if x + LANES <= a || x >= z {
                    background
                } else {
                    let v = _mm512_loadu_si512(sp.add(x).cast());
                    _mm512_storeu_si512(sp.add(x).cast(), _mm512_setzero_si512());
                    vf(v)
                };
                _mm512_stream_si512(o.add(x).cast(), v);
            }
        }
    }

    /// How many triangles ahead [`cover_band`] prefetches.
    const PREFETCH: usize = 6;

    /// The first `count` lanes (`count ≥ 1`).
    #[inline]
    fn run(count: i32) -> u16 {
        if count >= LANES as i32 {
            u16::MAX
        } else {
            (1u16 << count) - 1
        }
    }

    /// Coverage of one band's triangles (`list`, ascending indices into
    /// `tris`, the first of which is the view's triangle `offset`) over rows
    /// `y0..y0 + rows`, into scratch rows of stride `ws`: with `DEPTH`, the
    /// nearest `1/z` and slot (`offset + index + 1`) per pixel in `iz`/`slot`,
    /// otherwise `0xFF` per covered pixel in `cov`; touched columns per row
    /// in `lo`/`hi`.
    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx512f,avx512bw,avx512dq,avx512vl")]
    pub(super) fn cover_band<const DEPTH: bool>(
        tris: &[ScreenTri],
        offset: u32,
        list: &[u32],
        y0: i32,
        rows: usize,
        ws: usize,
        iz: &mut [f32],
        slot: &mut [u32],
        cov: &mut [u8],
        lo: &mut [i32; BAND],
        hi: &mut [i32; BAND],
    ) {
        let lane = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
        let lane_lo = _mm512_setr_pd(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0);
        let lane_hi = _mm512_setr_pd(8.0, 9.0, 10.0, 11.0, 12.0, 13.0, 14.0, 15.0);
        let half_x = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 0, 1, 2, 3, 4, 5, 6, 7);
        let half_y = _mm512_setr_epi32(0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1, 1, 1);
        let mut touched = Touched::new();
        for (j, &ti) in list.iter().enumerate() {
            // A band's triangles are scattered over the array: fetch the
            // lines of one a few places ahead.
            if let Some(&next) = list.get(j + PREFETCH) {
                let p = tris.as_ptr().wrapping_add(next as usize).cast::<i8>();
                for line in 0..std::mem::size_of::<ScreenTri>().div_ceil(64) {
                    // Prefetching is a hint and never faults.
                    _mm_prefetch::<_MM_HINT_T0>(p.wrapping_add(64 * line));
                }
            }
            let t = &tris[ti as usize];
            let ys = t.bb[2].max(y0);
            let ye = t.bb[3].min(y0 + rows as i32 - 1);
            if ys > ye {
                continue;
            }
            let dx = _mm512_set1_pd(t.dx());
            let id = _mm512_set1_epi32((offset + ti + 1) as i32);
            // The test and stores of chunk `x..x + LANES` of scratch row `r`.
            let mut chunk = |r: usize, x: i32, m: u16, base: f64| {
                let o = r * ws + x as usize;
                if DEPTH {
                    let d = &mut iz[o..o + LANES];
                    let s = &mut slot[o..o + LANES];
                    let xf = _mm512_set1_pd(x as f64);
                    let b = _mm512_set1_pd(base);
                    let zl = _mm512_cvtpd_ps(_mm512_add_pd(
                        b,
                        _mm512_mul_pd(dx, _mm512_add_pd(xf, lane_lo)),
                    ));
                    let zh = _mm512_cvtpd_ps(_mm512_add_pd(
                        b,
                        _mm512_mul_pd(dx, _mm512_add_pd(xf, lane_hi)),
                    ));
                    let z = _mm512_insertf32x8::<1>(_mm512_castps256_ps512(zl), zh);
                    // SAFETY: `d` and `s` hold LANES elements.
                    unsafe {
                        let cur = _mm512_loadu_ps(d.as_ptr());
                        let win = _mm512_mask_cmp_ps_mask::<_CMP_GT_OQ>(m, z, cur);
                        _mm512_mask_storeu_ps(d.as_mut_ptr(), win, z);
                        _mm512_mask_storeu_epi32(s.as_mut_ptr().cast(), win, id);
                    }
                } else {
                    let c = &mut cov[o..o + LANES];
                    // SAFETY: `c` holds LANES bytes.
                    unsafe { _mm_mask_storeu_epi8(c.as_mut_ptr().cast(), m, _mm_set1_epi8(-1)) };
                }
            };
            if t.small && t.bb[1] - t.bb[0] < HALF as i32 {
                // Boxes at most HALF pixels wide: two rows per register,
                // row y in lanes 0–7 and row y + 1 in lanes 8–15.
                let (x0, x1) = (t.bb[0], t.bb[1]);
                let a = t.step_x();
                let b = t.step_y();
                let va = [0, 1, 2].map(|i| {
                    _mm512_add_epi32(
                        _mm512_mullo_epi32(_mm512_set1_epi32(a[i]), half_x),
                        _mm512_mullo_epi32(_mm512_set1_epi32(b[i]), half_y),
                    )
                });
                let cols = run(x1 - x0 + 1) & 0xFF;
                let n = t.pixel_edges(x0, ys).map(|v| v as i32);
                // The edge values of the row pair, stepped by two rows.
                let mut e = [0, 1, 2].map(|i| _mm512_add_epi32(_mm512_set1_epi32(n[i]), va[i]));
                let e_step = b.map(|b| _mm512_set1_epi32(2 * b));
                // iz_row of rows y and y + 1 in the two lanes of one
                // register: the same operations in the same order.
                let [p0, p1, p2, p3] = [0, 1, 2, 3].map(|k| _mm_set1_pd(t.iz[k]));
                let xf = _mm512_add_pd(_mm512_set1_pd(x0 as f64), lane_lo);
                let step = _mm512_mul_pd(dx, xf);
                touched.add((ys - y0) as u32, (ye - y0) as u32, x0, x1);
                // The farthest element any row below reaches.
                let end = (ye - y0) as usize * ws + x0 as usize + HALF;
                if DEPTH {
                    assert!(end <= iz.len() && end <= slot.len());
                }
                let mut y = ys;
                while y <= ye {
                    let two = y < ye;
                    let r = (y - y0) as usize;
                    let v = _mm512_or_si512(_mm512_or_si512(e[0], e[1]), e[2]);
                    let lanes = if two { cols | cols << HALF } else { cols };
                    let m = _mm512_mask_cmpge_epi32_mask(lanes, v, _mm512_setzero_si512());
                    if m != 0 {
                        let o0 = r * ws + x0 as usize;
                        // A lone last row pairs with itself, its lanes off.
                        let o1 = if two { o0 + ws } else { o0 };
                        if DEPTH {
                            // Without a second row, row y + 1's lanes
                            // are off and its value unused.
                            let yy = _mm_cvtepi32_pd(_mm_setr_epi32(y, y + 1, 0, 0));
                            let bb =
                                _mm_sub_pd(_mm_add_pd(p0, _mm_mul_pd(p1, _mm_sub_pd(yy, p2))), p3);
                            let b0 = _mm512_broadcastsd_pd(bb);
                            let b1 = _mm512_broadcastsd_pd(_mm_unpackhi_pd(bb, bb));
                            let zl = _mm512_cvtpd_ps(_mm512_add_pd(b0, step));
                            let zh = _mm512_cvtpd_ps(_mm512_add_pd(b1, step));
                            let z = _mm512_insertf32x8::<1>(_mm512_castps256_ps512(zl), zh);
                            let (dp, sp) = (iz.as_mut_ptr(), slot.as_mut_ptr().cast::<i32>());
                            // SAFETY: o0 ≤ o1 and o1 + HALF ≤ end, within
                            // both buffers (asserted above).
                            unsafe {
                                let cur = _mm512_insertf32x8::<1>(
                                    _mm512_castps256_ps512(_mm256_loadu_ps(dp.add(o0))),
                                    _mm256_loadu_ps(dp.add(o1)),
                                );
                                let win = _mm512_mask_cmp_ps_mask::<_CMP_GT_OQ>(m, z, cur);
                                let (w0, w1) = (win as u8, (win >> HALF) as u8);
                                _mm256_mask_storeu_ps(dp.add(o0), w0, zl);
                                _mm256_mask_storeu_ps(dp.add(o1), w1, zh);
                                let id = _mm512_castsi512_si256(id);
                                _mm256_mask_storeu_epi32(sp.add(o0), w0, id);
                                _mm256_mask_storeu_epi32(sp.add(o1), w1, id);
                            }
                        } else {
                            let ones = _mm_set1_epi8(-1);
                            let c0 = &mut cov[o0..o0 + LANES];
                            // SAFETY: `c0` holds LANES bytes.
                            unsafe { _mm_mask_storeu_epi8(c0.as_mut_ptr().cast(), m & 0xFF, ones) };
                            let c1 = &mut cov[o1..o1 + LANES];
                            // SAFETY: `c1` holds LANES bytes.
                            unsafe {
                                _mm_mask_storeu_epi8(c1.as_mut_ptr().cast(), m >> HALF, ones)
                            };
                        }
                    }
                    for i in 0..3 {
                        e[i] = _mm512_add_epi32(e[i], e_step[i]);
                    }
                    y += 2;
                }
            } else if t.small {
                // The bounds of `small` keep every value below in i32.
                let (x0, x1) = (t.bb[0], t.bb[1]);
                let a = t.step_x();
                let b = t.step_y();
                let va = a.map(|a| _mm512_mullo_epi32(_mm512_set1_epi32(a), lane));
                let mut n = t.pixel_edges(x0, ys).map(|v| v as i32);
                touched.add((ys - y0) as u32, (ye - y0) as u32, x0, x1);
                for y in ys..=ye {
                    let r = (y - y0) as usize;
                    let base = if DEPTH { t.iz_row(y) } else { 0.0 };
                    let mut x = x0;
                    while x <= x1 {
                        let k = x - x0;
                        let e =
                            |i: usize| _mm512_add_epi32(_mm512_set1_epi32(n[i] + a[i] * k), va[i]);
                        let v = _mm512_or_si512(_mm512_or_si512(e(0), e(1)), e(2));
                        let m = _mm512_mask_cmpge_epi32_mask(
                            run(x1 - x + 1),
                            v,
                            _mm512_setzero_si512(),
                        );
                        if m != 0 {
                            chunk(r, x, m, base);
                        }
                        x += LANES as i32;
                    }
                    for i in 0..3 {
                        n[i] += b[i];
                    }
                }
            } else {
                for y in ys..=ye {
                    let Some((xa, xb)) = t.span(y) else { continue };
                    let r = (y - y0) as usize;
                    lo[r] = lo[r].min(xa);
                    hi[r] = hi[r].max(xb);
                    let base = if DEPTH { t.iz_row(y) } else { 0.0 };
                    let mut x = xa;
                    while x <= xb {
                        chunk(r, x, run(xb - x + 1), base);
                        x += LANES as i32;
                    }
                }
            }
        }
        touched.merge_into(lo, hi);
    }
}

/// Calls `f` with the index of every screen triangle of `tris` (a view's
/// faces, then the pieces of clipped faces, [`setup`]) in face order: face
/// `f`'s entry, then its clipped pieces.
fn in_face_order(tris: &[ScreenTri], faces: usize, f: &mut dyn FnMut(usize)) {
    let faces = faces.min(tris.len());
    if faces == tris.len() {
        (0..faces).for_each(f);
        return;
    }
    let mut p = faces;
    for i in 0..faces {
        f(i);
        while p < tris.len() && tris[p].face as usize == i {
            f(p);
            p += 1;
        }
    }
}

/// Faces per chunk, `2^CHUNK_SHIFT`. Chunks are set up and binned in
/// parallel, each into its own triangles and per-band lists, and a band
/// reads the chunks' lists one after the other: the triangles still arrive
/// in face order, for any thread count.
const BIN_CHUNK: usize = 1 << CHUNK_SHIFT;
const CHUNK_SHIFT: u32 = 11;

/// A run of a view's screen triangles with their attribute planes and
/// their lists per band of [`BAND`] rows: a CSR with band `b`'s part
/// `list[start[b]..start[b + 1]]` (indices into `tris`, ascending).
#[derive(Default)]
struct Chunk {
    tris: Vec<ScreenTri>,
    /// `planes[i]` belongs to `tris[i]`; empty unless asked for.
    planes: Vec<Planes>,
    start: Vec<u32>,
    list: Vec<u32>,
    /// The view-wide index of `tris[0]`.
    offset: u32,
}

/// The screen triangles of a view, in chunks ([`setup`]).
#[derive(Default)]
struct Screen {
    chunks: Vec<Chunk>,
    /// Every chunk but the last holds `2^shift` triangles: triangle `i` is
    /// `chunks[i >> shift].tris[i & (2^shift − 1)]`.
    shift: u32,
    /// Some faces were clipped into pieces (triangle indices past the face
    /// count); otherwise triangle `i` is face `i`.
    pieces: bool,
}

thread_local! {
    /// The buffers of the last [`Screen`] this thread set up and
    /// [recycled](Screen::recycle), for the next one: a view's triangles
    /// are megabytes, and fresh allocations cost page faults per call.
    static SCREEN: std::cell::Cell<Option<Screen>> = const { std::cell::Cell::new(None) };
}

impl Screen {
    /// Hands the buffers back to this thread's [`SCREEN`].
    fn recycle(self) {
        SCREEN.set(Some(self));
    }

    /// Triangle `i` (view-wide index).
    #[inline]
    fn tri(&self, i: usize) -> &ScreenTri {
        &self.chunks[i >> self.shift].tris[i & ((1 << self.shift) - 1)]
    }

    /// The attribute planes of triangle `i` (set up with planes only).
    #[inline]
    fn planes(&self, i: usize) -> &Planes {
        &self.chunks[i >> self.shift].planes[i & ((1 << self.shift) - 1)]
    }

    /// Band `b`'s triangles, ascending: each chunk's list in order, with
    /// the chunk.
    fn band(&self, b: usize) -> impl Iterator<Item = (&Chunk, &[u32])> {
        self.chunks
            .iter()
            .map(move |c| (c, &c.list[c.start[b] as usize..c.start[b + 1] as usize]))
            .filter(|(_, l)| !l.is_empty())
    }
}

/// The bands that triangle `t` reaches (none when empty).
#[inline]
fn bands_of(t: &ScreenTri) -> std::ops::Range<usize> {
    if t.bb[0] > t.bb[1] {
        0..0
    } else {
        t.bb[2] as usize / BAND..t.bb[3] as usize / BAND + 1
    }
}

/// The CSR `(start, list)` of the triangles that `order` visits (in its
/// order) over `nb` bands, into reused vectors: a counting pass, prefix
/// sums, a filling pass.
fn bin_csr(
    tris: &[ScreenTri],
    nb: usize,
    order: impl Fn(&mut dyn FnMut(usize)),
    start: &mut Vec<u32>,
    list: &mut Vec<u32>,
) {
    start.clear();
    start.resize(nb + 1, 0);
    order(&mut |i| {
        for b in bands_of(&tris[i]) {
            start[b + 1] += 1;
        }
    });
    for b in 0..nb {
        start[b + 1] += start[b];
    }
    let mut fill = start[..nb].to_vec();
    list.clear();
    list.resize(start[nb] as usize, 0);
    order(&mut |i| {
        for b in bands_of(&tris[i]) {
            list[fill[b] as usize] = i as u32;
            fill[b] += 1;
        }
    });
}

/// A projected vertex: pixel position, the same snapped ([`snap`]), `1/z`;
/// `iz = 0` (never a vertex's `1/z`) marks one on or behind the near plane
/// or beyond the guard band.
#[derive(Clone, Copy)]
struct Corner {
    p: [f64; 2],
    /// Within the guard band: `|q| ≤ 2²⁸`.
    q: [i32; 2],
    iz: f64,
}

/// Projects the mesh and sets up every triangle once, with the barycentric
/// planes when `with_planes`, and bins them by band: in parallel over
/// chunks of [`BIN_CHUNK`] faces, each binned while its triangles are
/// still in cache. Faces crossing the near plane or the guard band get an
/// empty entry, and their clipped pieces follow in one sequential pass
/// that rebins the view in face order ([`in_face_order`]).
fn setup(mesh: &TriMesh, camera: &Camera, with_planes: bool) -> Screen {
    let nb = (camera.height as usize).div_ceil(BAND);
    // Reused buffers (a nested call on this thread, from a rayon task run
    // while waiting, finds none and allocates).
    let mut screen = SCREEN.take().unwrap_or_default();
    screen.shift = CHUNK_SHIFT;
    screen.pieces = false;
    let cam: Vec<[f64; 3]> = mesh
        .positions()
        .par_iter()
        .map(|&p| camera.to_camera(p))
        .collect();
    let zmax = cam.iter().fold(0.0f64, |m, c| m.max(c[2]));
    if zmax <= 0.0 {
        screen.chunks.clear();
        return screen;
    }
    let znear = zmax * 1e-6;
    let (w, h) = (camera.width as f64, camera.height as f64);
    // Pixel and snapped subpixel position and 1/z of every vertex in front
    // of the near plane and within the guard band.
    let pix: Vec<Corner> = cam
        .par_iter()
        .map(|c| {
            let mut v = Corner {
                p: [0.0; 2],
                q: [0; 2],
                iz: 0.0,
            };
            if c[2] > znear {
                let p = camera.normalized_to_pixel([c[0] / c[2], c[1] / c[2]]);
                if p[0].abs() < GUARD && p[1].abs() < GUARD {
                    // |p| < 2¹⁶: the snapped values fit in i32.
                    v = Corner {
                        p,
                        q: snap(p).map(|v| v as i32),
                        iz: 1.0 / c[2],
                    };
                }
            }
            v
        })
        .collect();
    let bounds = (camera.width as i32, camera.height as i32);
    let corner_attr = [[1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [1.0, 0.0, 1.0]];
    let faces = mesh.triangles();
    screen
        .chunks
        .resize_with(faces.len().div_ceil(BIN_CHUNK), Chunk::default);
    screen
        .chunks
        .par_iter_mut()
        .zip(faces.par_chunks(BIN_CHUNK))
        .enumerate()
        // One band (chunk) per task: stealing balances the threads by
        // the work of each, not by its share of the rows.
        .with_max_len(1)
        .for_each(|(c, (chunk, fs))| {
            let Chunk {
                tris,
                planes,
                start,
                list,
                offset,
            } = chunk;
            tris.clear();
            planes.clear();
            for (k, t) in fs.iter().enumerate() {
                let f = (c * BIN_CHUNK + k) as u32;
                let [v0, v1, v2] = t.map(|i| pix[i as usize]);
                let piece = if v0.iz > 0.0 && v1.iz > 0.0 && v2.iz > 0.0 {
                    let (p, q) = (
                        [v0.p, v1.p, v2.p],
                        [v0.q, v1.q, v2.q].map(|q| q.map(i64::from)),
                    );
                    // (1/z, β₁/z, β₂/z) at the corners.
                    let a = [[v0.iz, 0.0, 0.0], [v1.iz, v1.iz, 0.0], [v2.iz, 0.0, v2.iz]];
                    if with_planes {
                        screen_tri::<true>(f, p, q, a, bounds)
                    } else {
                        screen_tri::<false>(f, p, q, a, bounds)
                    }
                } else {
                    None
                };
                let (t, pl) = piece.unwrap_or((ScreenTri::EMPTY, Planes::EMPTY));
                tris.push(t);
                if with_planes {
                    planes.push(pl);
                }
            }
            bin_csr(tris, nb, |f| (0..tris.len()).for_each(f), start, list);
            *offset = (c * BIN_CHUNK) as u32;
        });
    if pix.iter().all(|v| v.iz > 0.0) {
        return screen;
    }
    // The rare rest: near-plane clipping in camera space (Sutherland–
    // Hodgman against z = znear, carrying (β₁, β₂)), then guard-band
    // clipping in the image plane, appended to one chunk of all faces.
    let chunks = &mut screen.chunks;
    let mut tris: Vec<ScreenTri> = chunks.iter().flat_map(|c| c.tris.iter().copied()).collect();
    let mut planes: Vec<Planes> = chunks.iter_mut().flat_map(|c| c.planes.drain(..)).collect();
    chunks.truncate(1);
    for (f, t) in faces.iter().enumerate() {
        let idx = t.map(|i| i as usize);
        if idx.iter().all(|&i| pix[i].iz > 0.0) {
            continue;
        }
        let zs = idx.map(|i| cam[i][2]);
        if zs.iter().all(|&z| z <= znear) {
            continue;
        }
        let v: [([f64; 3], [f64; 2]); 3] =
            [0, 1, 2].map(|k| (cam[idx[k]], [corner_attr[k][1], corner_attr[k][2]]));
        let mut poly: Vec<([f64; 3], [f64; 2])> = Vec::with_capacity(4);
        for k in 0..3 {
            let (c, n) = (v[k], v[(k + 1) % 3]);
            let (cin, nin) = (c.0[2] > znear, n.0[2] > znear);
            if cin {
                poly.push(c);
            }
            if cin != nin {
                let s = (znear - c.0[2]) / (n.0[2] - c.0[2]);
                let lerp = |a: f64, b: f64| a + s * (b - a);
                poly.push((
                    [lerp(c.0[0], n.0[0]), lerp(c.0[1], n.0[1]), znear],
                    [lerp(c.1[0], n.1[0]), lerp(c.1[1], n.1[1])],
                ));
            }
        }
        let mut screen: Vec<([f64; 2], [f64; 3])> = poly
            .iter()
            .map(|q| {
                let iz = 1.0 / q.0[2];
                (
                    camera.normalized_to_pixel([q.0[0] * iz, q.0[1] * iz]),
                    [iz, q.1[0] * iz, q.1[1] * iz],
                )
            })
            .collect();
        // Attributes over z are affine in the image plane: clip linearly.
        for (axis, limit, keep_below) in [
            (0, -GUARD * 0.5, false),
            (0, w + GUARD * 0.5, true),
            (1, -GUARD * 0.5, false),
            (1, h + GUARD * 0.5, true),
        ] {
            screen = clip_polygon(&screen, axis, limit, keep_below);
        }
        for k in 1..screen.len().saturating_sub(1) {
            let tri = [screen[0], screen[k], screen[k + 1]];
            let p = tri.map(|t| t.0);
            if !p
                .iter()
                .flatten()
                .all(|v| v.is_finite() && v.abs() <= GUARD)
            {
                continue;
            }
            let (q, a) = (p.map(snap), tri.map(|t| t.1));
            let piece = if with_planes {
                screen_tri::<true>(f as u32, p, q, a, bounds)
            } else {
                screen_tri::<false>(f as u32, p, q, a, bounds)
            };
            if let Some((t, pl)) = piece {
                tris.push(t);
                if with_planes {
                    planes.push(pl);
                }
            }
        }
    }
    screen.pieces = tris.len() > faces.len();
    screen.shift = usize::BITS - 1;
    let chunk = &mut screen.chunks[0];
    let order = |f: &mut dyn FnMut(usize)| in_face_order(&tris, faces.len(), f);
    bin_csr(&tris, nb, order, &mut chunk.start, &mut chunk.list);
    (chunk.tris, chunk.planes, chunk.offset) = (tris, planes, 0);
    screen
}

/// Corner snapped to `1/SUB` pixel.
fn snap(p: [f64; 2]) -> [i64; 2] {
    p.map(|v| floor_i64(v * SUB as f64 + 0.5))
}
/// Sutherland–Hodgman clipping of an image-plane polygon with attributes
/// against `p[axis] ≤ limit` (`keep_below`) or `p[axis] ≥ limit`.
fn clip_polygon(
    poly: &[([f64; 2], [f64; 3])],
    axis: usize,
    limit: f64,
    keep_below: bool,
) -> Vec<([f64; 2], [f64; 3])> {
    let keep = |p: &[f64; 2]| {
        if keep_below {
            p[axis] <= limit
        } else {
            p[axis] >= limit
        }
    };
    let mut out = Vec::with_capacity(poly.len() + 1);
    for k in 0..poly.len() {
        let (c, n) = (poly[k], poly[(k + 1) % poly.len()]);
        let (cin, nin) = (keep(&c.0), keep(&n.0));
        if cin {
            out.push(c);
        }
        if cin != nin {
            let s = (limit - c.0[axis]) / (n.0[axis] - c.0[axis]);
            let mut p: [f64; 2] = std::array::from_fn(|i| c.0[i] + s * (n.0[i] - c.0[i]));
            p[axis] = limit;
            out.push((p, std::array::from_fn(|i| c.1[i] + s * (n.1[i] - c.1[i]))));
        }
    }
    out
}

/// A screen triangle from pixel corners `p` (finite, within the guard band), the
/// same snapped to `1/SUB` pixel (`q`, [`snap`]) and their attributes `a`
/// (`1/z`, `β₁/z`, `β₂/z`), with the planes of all three when `PLANES`
/// (only that of `1/z` otherwise), or `None` when it is degenerate at
/// subpixel precision or covers no pixel centre.
#[inline(always)]
fn screen_tri<const PLANES: bool>(
    face: u32,
    p: [[f64; 2]; 3],
    q: [[i64; 2]; 3],
    a: [[f64; 3]; 3],
    (w, h): (i32, i32),
) -> Option<(ScreenTri, Planes)> {
    let area =
        (q[1][0] - q[0][0]) * (q[2][1] - q[0][1]) - (q[2][0] - q[0][0]) * (q[1][1] - q[0][1]);
    if area == 0 {
        return None;
    }
    let lo = |k: usize| q[0][k].min(q[1][k]).min(q[2][k]);
    let hi = |k: usize| q[0][k].max(q[1][k]).max(q[2][k]);
    // Pixel centres inside the box, clamped to the image.
    // ⌈lo / SUB⌉ and ⌊hi / SUB⌋ by arithmetic shifts (SUB = 2¹²).
    let x0 = (lo(0) + SUB - 1) >> SHIFT;
    let x1 = hi(0) >> SHIFT;
    let y0 = (lo(1) + SUB - 1) >> SHIFT;
    let y1 = hi(1) >> SHIFT;
    let (x0, x1) = (x0.max(0), x1.min(w as i64 - 1));
    let (y0, y1) = (y0.max(0), y1.min(h as i64 - 1));
    if x0 > x1 || y0 > y1 {
        return None;
    }
    let sign = area.signum();
    // Edge k runs from corner k+1 to corner k+2 and is positive at corner k.
    let edge_of = |i: [i64; 2], j: [i64; 2]| {
        let (dx, dy) = (j[0] - i[0], j[1] - i[1]);
        [-dy * sign, dx * sign, (dy * i[0] - dx * i[1]) * sign]
    };
    let edge = [
        edge_of(q[1], q[2]),
        edge_of(q[2], q[0]),
        edge_of(q[0], q[1]),
    ];
    // Attribute planes through the exact (unsnapped) corners, so the
    // barycentric map is that of the true projection; the snapped corners
    // stand in for a triangle too thin to have a float area.
    let mut c = p;
    let diffs = |c: &[[f64; 2]; 3]| {
        let (d1, d2) = (
            [c[1][0] - c[0][0], c[1][1] - c[0][1]],
            [c[2][0] - c[0][0], c[2][1] - c[0][1]],
        );
        (d1, d2, d1[0] * d2[1] - d2[0] * d1[1])
    };
    let (mut d1, mut d2, mut det) = diffs(&c);
    if det == 0.0 || !det.is_finite() {
        c = q.map(|c| c.map(|v| v as f64 / SUB as f64));
        (d1, d2, det) = diffs(&c);
    }
    let inv = 1.0 / det;
    let plane_of = |k: usize| {
        let (a1, a2) = (a[1][k] - a[0][k], a[2][k] - a[0][k]);
        [
            a[0][k],
            (a1 * d2[1] - a2 * d1[1]) * inv,
            (a2 * d1[0] - a1 * d2[0]) * inv,
        ]
    };
    let plane = if PLANES {
        [plane_of(0), plane_of(1), plane_of(2)]
    } else {
        [plane_of(0), [0.0; 3], [0.0; 3]]
    };
    // |E| at the pixel centres of the box and of a chunk beyond it (x up to
    // x1 + LANES − 1, y up to y1 + 2, where the kernels' stepped values
    // end): at most W·(H + 2·SUB) + H·(W + LANES·SUB) for the snapped
    // extents W, H; below 2⁴¹ the values divided by SUB fit in i32.
    let (ew, eh) = (hi(0) - lo(0), hi(1) - lo(1));
    let reach = ew * (eh + 2 * SUB) + eh * (ew + LANES as i64 * SUB);
    let small = x1 - x0 < SMALL_WIDTH as i64 && reach < 1 << 41;
    let iz = plane[0];
    let origin = c[0];
    Some((
        ScreenTri {
            bb: [x0 as i32, x1 as i32, y0 as i32, y1 as i32],
            // |A|, |B| are differences of snapped corners within the guard
            // band (below 2²⁹).
            ab: edge.map(|e| [e[0] as i32, e[1] as i32]),
            c: edge.map(|e| e[2] >> SHIFT),
            iz: [iz[0], iz[2], origin[1], iz[1] * origin[0], iz[1]],
            face,
            small,
        },
        Planes { origin, plane },
    ))
}

/// The silhouette of a mesh seen by a camera: foreground where
/// [`rasterize`] finds a face, computed by the same exact coverage without
/// depths, face ids or barycentric coordinates.
pub fn render_silhouette(mesh: &TriMesh, camera: &Camera) -> Mask {
    silhouette(Isa::detect(), mesh, camera)
}

fn silhouette(isa: Isa, mesh: &TriMesh, camera: &Camera) -> Mask {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let mut mask = Mask::new(camera.width, camera.height);
    if w == 0 || h == 0 {
        return mask;
    }
    let screen = setup(mesh, camera, false);
    mask.data
        .par_chunks_mut(BAND * w)
        .enumerate()
        // One band (chunk) per task: stealing balances the threads by
        // the work of each, not by its share of the rows.
        .with_max_len(1)
        .for_each(|(b, out)| {
            SCRATCH.with_borrow_mut(|s| {
                s.ensure(BAND * (w + LANES));
                silhouette_band(isa, screen.band(b), (b * BAND) as i32, w, out, s);
            })
        });
    screen.recycle();
    mask
}

/// One band of [`render_silhouette`]: coverage of its triangles in the
/// scratch buffer, copied into the (zeroed) output rows, scratch cleared.
fn silhouette_band<'a>(
    isa: Isa,
    lists: impl Iterator<Item = (&'a Chunk, &'a [u32])>,
    y0: i32,
    w: usize,
    out: &mut [u8],
    s: &mut BandScratch,
) {
    let ws = w + LANES;
    let rows = out.len() / w;
    let mut lo = [i32::MAX; BAND];
    let mut hi = [-1i32; BAND];
    for (chunk, list) in lists {
        cover_band::<false>(
            isa,
            &chunk.tris,
            chunk.offset,
            list,
            y0,
            rows,
            ws,
            &mut [],
            &mut [],
            &mut s.cover,
            &mut lo,
            &mut hi,
        );
    }
    for r in 0..rows {
        if lo[r] <= hi[r] {
            let (a, z) = (lo[r] as usize, hi[r] as usize + 1);
            let c = &mut s.cover[r * ws + a..r * ws + z];
            out[r * w + a..r * w + z].copy_from_slice(c);
            c.fill(0);
        }
    }
}

/// Per-vertex visibility in a rendered view: a vertex is visible when it is
/// in front of the camera, projects into the image, and is not farther than
/// the nearest depth of the 3×3 pixels around its projection by more than
/// `1e-3` of its depth (occlusion test against the z-buffer, as in shadow
/// mapping; Williams 1978). `raster` must be `rasterize(mesh, camera)`.
pub fn vertex_visibility(mesh: &TriMesh, camera: &Camera, raster: &Raster) -> Vec<bool> {
    let (w, h) = (raster.width as i64, raster.height as i64);
    mesh.positions()
        .par_iter()
        .map(|&p| {
            let Some((uv, z)) = camera.project_with_depth(p) else {
                return false;
            };
            if !camera.in_image(uv) {
                return false;
            }
            let (u, v) = (uv[0].round() as i64, uv[1].round() as i64);
            let limit = z * (1.0 - 1e-3);
            for y in (v - 1).max(0)..=(v + 1).min(h - 1) {
                for x in (u - 1).max(0)..=(u + 1).min(w - 1) {
                    if raster.depth[(y * w + x) as usize] as f64 >= limit {
                        return true;
                    }
                }
            }
            false
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quad_camera() -> Camera {
        let mut c = Camera::look_at(
            "c",
            64,
            48,
            50.0,
            [0.0, 0.0, -5.0],
            [0.0; 3],
            [0.0, -1.0, 0.0],
        )
        .unwrap();
        c.k[0][2] = 32.0;
        c.k[1][2] = 24.0;
        c
    }

    #[test]
    fn two_triangles_tile_a_square_without_gaps_or_overlap() {
        let c = quad_camera();
        // A square at z = 0 spanning ±1.01 (±10.1 px around the centre).
        let a = 1.01;
        let m = TriMesh::new(
            vec![[-a, -a, 0.0], [a, -a, 0.0], [a, a, 0.0], [-a, a, 0.0]],
            vec![[0, 1, 2], [0, 2, 3]],
        )
        .unwrap();
        let r = rasterize(&m, &c);
        let covered = r.face.iter().filter(|&&f| f != NO_FACE).count();
        // 21×21 pixel centres lie within ±10 px inclusive.
        assert_eq!(covered, 21 * 21);
        for (i, &f) in r.face.iter().enumerate() {
            if f != NO_FACE {
                assert!((r.depth[i] - 5.0).abs() < 1e-5);
                let (u, v) = ((i % 64) as u32, (i / 64) as u32);
                let p = r.surface_point(&m, u, v).unwrap();
                let (o, d) = c.ray(u as f64, v as f64);
                let s = 5.0 / d[2];
                for k in 0..2 {
                    assert!((p[k] - (o[k] + s * d[k])).abs() < 1e-5, "{p:?}");
                }
            }
        }
        let vis = vertex_visibility(&m, &c, &r);
        assert_eq!(vis, vec![true; 4]);
    }

    #[test]
    fn nearer_triangle_wins_and_hides_vertices() {
        let c = quad_camera();
        let m = TriMesh::new(
            vec![
                [-2.0, -2.0, 1.0],
                [2.0, -2.0, 1.0],
                [0.0, 2.0, 1.0],
                [-0.2, -0.2, 0.0],
                [0.2, -0.2, 0.0],
                [0.0, 0.2, 0.0],
                [-0.5, -0.5, -1.0],
                [0.5, -0.5, -1.0],
                [0.0, 0.5, -1.0],
            ],
            vec![[0, 1, 2], [3, 4, 5], [6, 7, 8]],
        )
        .unwrap();
        let r = rasterize(&m, &c);
        let centre = 24 * 64 + 32;
        assert!(r.face[centre] == 2, "{}", r.face[centre]);
        let vis = vertex_visibility(&m, &c, &r);
        assert!(!vis[3] && !vis[4] && !vis[5]);
        assert!(vis[6] && vis[7] && vis[8]);
    }

    #[test]
    fn depth_only_raster_matches_the_full_one_and_reused_buffers_are_rewritten() {
        let c = quad_camera();
        let (p, t) = cagecap_testkit::shapes::uv_sphere(24, [0.0, 0.0, 0.0]);
        let m = TriMesh::new(p, t).unwrap();
        let full = rasterize(&m, &c);
        assert!(full.face.iter().filter(|&&f| f != NO_FACE).count() > 200);
        // Reused buffers holding another view are fully overwritten.
        let mut r = rasterize(&m, &quad_camera());
        r.face.fill(7);
        r.depth.fill(-1.0);
        r.bary.fill([9.0; 2]);
        rasterize_into(&m, &c, &mut r);
        assert_eq!(r, full);
        rasterize_depth_into(&m, &c, &mut r);
        assert_eq!(r.face, full.face);
        assert_eq!(r.depth, full.depth);
        assert!(r.bary.is_empty());
        assert_eq!(r.surface_point(&m, 32, 24), None);
    }

    #[test]
    fn clipped_triangle_behind_camera_does_not_panic() {
        let c = quad_camera();
        let m = TriMesh::new(
            vec![[-1.0, -1.0, -10.0], [1.0, -1.0, 0.0], [0.0, 1.0, 0.0]],
            vec![[0, 1, 2]],
        )
        .unwrap();
        let r = rasterize(&m, &c);
        assert!(r.face.iter().any(|&f| f == 0));
        for (i, &f) in r.face.iter().enumerate() {
            if f == 0 {
                assert!(r.depth[i] > 0.0);
                let [b1, b2] = r.bary[i];
                assert!(b1 >= -1e-4 && b2 >= -1e-4 && b1 + b2 <= 1.0 + 1e-4);
            }
        }
    }

    /// A camera looking down +z from `z = −5` with 10 px per world unit on
    /// the plane `z = 0` and pixel `(0, 0)` at world `(0, 0)`: world
    /// `(u/10, v/10, 0)` projects exactly onto pixel centre `(u, v)`.
    fn pixel_camera(width: u32, height: u32) -> Camera {
        let mut c = Camera::look_at(
            "p",
            width,
            height,
            50.0,
            [0.0, 0.0, -5.0],
            [0.0; 3],
            [0.0, -1.0, 0.0],
        )
        .unwrap();
        c.k[0][2] = 0.0;
        c.k[1][2] = 0.0;
        c
    }

    /// A planar grid of `n × n` cells of `cell` pixels from pixel `(o, o)`,
    /// interior vertices moved by whole pixels (so edges run through pixel
    /// centres), cells split along alternating diagonals; returns the mesh
    /// and the integer pixel corners of its faces.
    fn pixel_grid(n: i64, cell: i64, o: i64) -> (TriMesh, Vec<[[i64; 2]; 3]>) {
        let mut px = Vec::new();
        for j in 0..=n {
            for i in 0..=n {
                let interior = i > 0 && j > 0 && i < n && j < n;
                let jit = if interior {
                    ((i * 7 + j * 3) % 3) - 1
                } else {
                    0
                };
                let jit2 = if interior {
                    ((i * 5 + j * 11) % 3) - 1
                } else {
                    0
                };
                px.push([o + i * cell + jit, o + j * cell + jit2]);
            }
        }
        let id = |i: i64, j: i64| (j * (n + 1) + i) as u32;
        let mut faces = Vec::new();
        for j in 0..n {
            for i in 0..n {
                let (a, b, c, d) = (id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1));
                if (i + j) % 2 == 0 {
                    faces.extend([[a, b, c], [a, c, d]]);
                } else {
                    faces.extend([[a, b, d], [b, c, d]]);
                }
            }
        }
        let pos = px
            .iter()
            .map(|p| [p[0] as f64 / 10.0, p[1] as f64 / 10.0, 0.0])
            .collect();
        let corners = faces.iter().map(|f| f.map(|v| px[v as usize])).collect();
        (TriMesh::new(pos, faces).unwrap(), corners)
    }

    /// Whether pixel centre `p` lies inside or on the triangle (exact).
    fn contains(t: &[[i64; 2]; 3], p: [i64; 2]) -> bool {
        let e = |a: [i64; 2], b: [i64; 2]| {
            (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
        };
        let s = [e(t[0], t[1]), e(t[1], t[2]), e(t[2], t[0])];
        s.iter().all(|&v| v >= 0) || s.iter().all(|&v| v <= 0)
    }

    #[test]
    fn shared_edges_leave_no_cracks_and_each_pixel_one_owner() {
        // Small cells (the per-pixel path) and cells wider than
        // SMALL_WIDTH (the run-per-row path); every depth is equal, so
        // pixels on shared edges and corners go to the smallest face id.
        for (n, cell, o, w, h) in [(10, 6, 3, 70, 70), (3, 90, 5, 290, 280)] {
            let (m, corners) = pixel_grid(n, cell, o);
            let c = pixel_camera(w, h);
            let r = rasterize(&m, &c);
            let sil = render_silhouette(&m, &c);
            for v in 0..h as i64 {
                for u in 0..w as i64 {
                    let i = (v * w as i64 + u) as usize;
                    let owner = corners.iter().position(|t| contains(t, [u, v]));
                    let inside = (o..=o + n * cell).contains(&u) && (o..=o + n * cell).contains(&v);
                    assert_eq!(owner.is_some(), inside, "pixel ({u}, {v})");
                    let want = owner.map_or(NO_FACE, |f| f as u32);
                    assert_eq!(r.face[i], want, "pixel ({u}, {v}) of the {cell}-px grid");
                    assert_eq!(sil.data[i], if inside { 255 } else { 0 });
                }
            }
        }
    }

    /// A scene with small, large, near-plane-clipped and overlapping
    /// triangles over several bands.
    fn busy_scene() -> (TriMesh, Camera) {
        let c = Camera::look_at(
            "b",
            203,
            150,
            180.0,
            [0.3, 0.2, -4.0],
            [0.0; 3],
            [0.0, -1.0, 0.0],
        )
        .unwrap();
        let (mut p, mut t) = cagecap_testkit::shapes::uv_sphere(40, [0.0, 0.0, 0.0]);
        let mut add = |q: [[f64; 3]; 3], p: &mut Vec<[f64; 3]>| {
            let k = p.len() as u32;
            p.extend(q);
            t.push([k, k + 1, k + 2]);
        };
        // Large triangles behind and through the sphere, and one crossing
        // the camera plane.
        add(
            [[-3.0, -3.0, 1.5], [3.0, -2.5, 0.5], [0.0, 3.0, 1.0]],
            &mut p,
        );
        add(
            [[-2.0, 1.0, -0.2], [2.0, 0.8, 0.3], [0.1, -0.4, 0.0]],
            &mut p,
        );
        add(
            [[-1.0, -1.0, -9.0], [1.0, -0.6, 0.5], [0.2, 1.2, 0.2]],
            &mut p,
        );
        (TriMesh::new(p, t).unwrap(), c)
    }

    #[test]
    fn every_instruction_set_gives_the_same_pixels() {
        let (m, c) = busy_scene();
        let isas = Isa::available();
        let mut want = Raster::default();
        render(Isa::Portable, &m, &c, &mut want, true);
        assert!(want.face.iter().filter(|&&f| f != NO_FACE).count() > 5000);
        assert!(want.face.iter().any(|&f| f as usize == m.face_count() - 1));
        // The depth-only resolve of a view without clipped pieces (its own
        // AVX-512 path), 203 pixels wide: rows start off the 64-byte lines.
        let (p, t) = cagecap_testkit::shapes::uv_sphere(40, [0.0, 0.0, 0.0]);
        let sphere = TriMesh::new(p, t).unwrap();
        let mut want_sphere = Raster::default();
        render(Isa::Portable, &sphere, &c, &mut want_sphere, true);
        assert!(want_sphere.face.iter().filter(|&&f| f != NO_FACE).count() > 5000);
        for isa in isas {
            let mut r = Raster::default();
            render(isa, &m, &c, &mut r, true);
            assert!(r == want, "{isa:?}");
            assert_eq!(silhouette(isa, &m, &c), want.silhouette(), "{isa:?}");
            render(isa, &m, &c, &mut r, false);
            assert!(r.face == want.face && r.depth == want.depth, "{isa:?}");
            // Reused buffers holding the other scene are fully rewritten.
            render(isa, &sphere, &c, &mut r, false);
            assert_eq!(r.face, want_sphere.face, "{isa:?}");
            assert_eq!(r.depth, want_sphere.depth, "{isa:?}");
        }
    }

    #[test]
    fn chunked_binning_keeps_face_order() {
        // More faces than one binning chunk, none clipped: the chunks'
        // lists of every band, read in order, are one pass's in face order.
        let c = quad_camera();
        let (p, t) = cagecap_testkit::shapes::uv_sphere(48, [0.0, 0.0, 0.0]);
        let m = TriMesh::new(p, t).unwrap();
        let screen = setup(&m, &c, false);
        assert!(screen.chunks.len() > 1, "{} faces", m.face_count());
        let tris: Vec<ScreenTri> = screen.chunks.iter().flat_map(|c| c.tris.clone()).collect();
        assert_eq!(tris.len(), m.face_count());
        let nb = (c.height as usize).div_ceil(BAND);
        let (mut start, mut list) = (Vec::new(), Vec::new());
        bin_csr(
            &tris,
            nb,
            |f| (0..tris.len()).for_each(f),
            &mut start,
            &mut list,
        );
        let mut seen = 0;
        for b in 0..nb {
            let got: Vec<u32> = screen
                .band(b)
                .flat_map(|(c, l)| l.iter().map(|&i| c.offset + i))
                .collect();
            assert_eq!(
                got,
                list[start[b] as usize..start[b + 1] as usize],
                "band {b}"
            );
            seen += got.len();
        }
        let filled = tris.iter().filter(|t| t.bb[0] <= t.bb[1]).count();
        assert!(
            filled > 500 && seen >= filled,
            "{filled} filled, {seen} binned"
        );
    }

    #[test]
    fn same_pixels_for_any_thread_count() {
        let (m, c) = busy_scene();
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| (rasterize(&m, &c), render_silhouette(&m, &c)))
        };
        let one = run(1);
        for threads in [2, 3] {
            assert!(run(threads) == one, "{threads} threads");
        }
    }
}
