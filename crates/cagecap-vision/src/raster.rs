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
use rayon::prelude::*;

/// Face id of a pixel that shows no triangle.
pub const NO_FACE: u32 = u32::MAX;

/// Rows per band: the unit of binning and of parallel work.
const BAND: usize = 16;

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

/// Bounding boxes narrower than this many pixels are scanned pixel by pixel.
const NARROW: i32 = 24;

/// One screen-space triangle ready for filling.
#[derive(Clone, Copy)]
struct ScreenTri {
    face: u32,
    /// Edge `k` (opposite corner `k`) as `E(X, Y) = A·X + B·Y + C` over
    /// subpixel coordinates, `≥ 0` inside; exact integers.
    edge: [[i64; 3]; 3],
    /// Corner 0 in pixels, the origin of the attribute planes.
    origin: [f64; 2],
    /// Affine screen-space planes `[value at origin, ∂/∂x, ∂/∂y]` of the
    /// perspective-correct attributes `1/z`, `β₁/z`, `β₂/z`.
    plane: [[f64; 3]; 3],
    /// Inclusive pixel bounding box `[x0, x1, y0, y1]`, clipped to the image.
    bb: [i32; 4],
}

impl ScreenTri {
    #[inline]
    fn attr(&self, k: usize, x: f64, y: f64) -> f64 {
        let p = &self.plane[k];
        p[0] + p[1] * (x - self.origin[0]) + p[2] * (y - self.origin[1])
    }

    /// Calls `span(y, xa, xb)` for every row `y` of `y0..=y1` with the
    /// inclusive run of pixel centres inside or on the triangle.
    ///
    /// Boxes narrower than [`NARROW`] pixels are scanned with the edge values
    /// stepped exactly; on wider ones the run's ends are first estimated in
    /// floating point from the edge lines, one pixel wider, then settled by
    /// the exact edge tests. Either way pixels on a shared edge belong to
    /// both triangles and none is lost.
    #[inline]
    fn spans(&self, y0: i32, y1: i32, mut span: impl FnMut(i32, i32, i32)) {
        let ys = self.bb[2].max(y0);
        let ye = self.bb[3].min(y1);
        let (xs, xe) = (self.bb[0], self.bb[1]);
        let step = self.edge.map(|e| e[0] * SUB);
        if xe - xs < NARROW {
            // Narrow box: scan it with the edge values stepped exactly.
            for y in ys..=ye {
                let yy = y as i64 * SUB;
                let mut e = self.edge.map(|c| c[1] * yy + c[2] + c[0] * SUB * xs as i64);
                let mut x = xs;
                while x <= xe && (e[0] | e[1] | e[2]) < 0 {
                    x += 1;
                    (0..3).for_each(|k| e[k] += step[k]);
                }
                let xa = x;
                while x <= xe && (e[0] | e[1] | e[2]) >= 0 {
                    x += 1;
                    (0..3).for_each(|k| e[k] += step[k]);
                }
                if xa < x {
                    span(y, xa, x - 1);
                }
            }
            return;
        }
        let inv = step.map(|a| if a != 0 { 1.0 / a as f64 } else { 0.0 });
        for y in ys..=ye {
            let yy = y as i64 * SUB;
            let r = self.edge.map(|e| e[1] * yy + e[2]);
            let mut lo = xs as f64;
            let mut hi = xe as f64;
            for k in 0..3 {
                if step[k] > 0 {
                    lo = lo.max(-(r[k] as f64) * inv[k]);
                } else if step[k] < 0 {
                    hi = hi.min(-(r[k] as f64) * inv[k]);
                } else if r[k] < 0 {
                    hi = f64::NEG_INFINITY;
                }
            }
            if !(lo <= hi + 2.0) {
                continue;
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
            if xa <= xb {
                span(y, xa, xb);
            }
        }
    }
}

/// Renders a mesh: depth, face ids and barycentric coordinates per pixel
/// (z-buffer algorithm, Catmull 1974; integer edge functions, Pineda 1988,
/// on corners snapped to 1/4096 pixel), parallel over bands of rows with
/// the triangles binned per band, deterministic (equal depths keep the
/// smaller face id).
///
/// The depth test compares the screen-affine `1/z` in a per-thread band
/// buffer; depth and the perspective-correct barycentric coordinates are
/// resolved once per pixel, for the visible triangle only, and every
/// output pixel is written once.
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
    render(mesh, camera, out, true);
}

/// The depth buffer and face ids of [`rasterize_into`] without the
/// barycentric map (`out.bary` is left empty, so
/// [`Raster::surface_point`] answers `None`): what visibility, silhouettes
/// and depth tests need, for about half the memory traffic. Depths and
/// face ids equal [`rasterize`]'s.
pub fn rasterize_depth_into(mesh: &TriMesh, camera: &Camera, out: &mut Raster) {
    render(mesh, camera, out, false);
}

/// Per-thread band buffers of the depth test: the nearest `1/z` so far and
/// the index of its screen triangle, all `0` / [`NO_FACE`] between bands.
#[derive(Default)]
struct BandScratch {
    iz: Vec<f32>,
    tri: Vec<u32>,
}

thread_local! {
    static SCRATCH: std::cell::RefCell<BandScratch> = std::cell::RefCell::default();
}

fn render(mesh: &TriMesh, camera: &Camera, out: &mut Raster, with_bary: bool) {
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
    let tris = setup(mesh, camera);
    let (start, bins) = bin(&tris, h);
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
        .for_each(|(b, ((depth, face), bary))| {
            SCRATCH.with_borrow_mut(|s| {
                if s.iz.len() < BAND * w {
                    s.iz = vec![0.0; BAND * w];
                    s.tri = vec![NO_FACE; BAND * w];
                }
                let y0 = (b * BAND) as i32;
                let rows = depth.len() / w;
                // Touched columns per row, inclusive.
                let mut lo = [i32::MAX; BAND];
                let mut hi = [-1i32; BAND];
                for &ti in &bins[start[b] as usize..start[b + 1] as usize] {
                    let t = &tris[ti as usize];
                    let p = &t.plane[0];
                    t.spans(y0, y0 + rows as i32 - 1, |y, xa, xb| {
                        let r = (y - y0) as usize;
                        lo[r] = lo[r].min(xa);
                        hi[r] = hi[r].max(xb);
                        let base = p[0] + p[2] * (y as f64 - t.origin[1]) - p[1] * t.origin[0];
                        let row = r * w;
                        let d = &mut s.iz[row + xa as usize..=row + xb as usize];
                        let f = &mut s.tri[row + xa as usize..=row + xb as usize];
                        for (x, (d, f)) in (xa..=xb).zip(d.iter_mut().zip(f.iter_mut())) {
                            let iz = (base + p[1] * x as f64) as f32;
                            if iz > *d || (iz == *d && iz > 0.0 && t.face < tris[*f as usize].face)
                            {
                                *d = iz;
                                *f = ti;
                            }
                        }
                    });
                }
                // Resolve: depth, face id and barycentric map of the winners.
                for r in 0..rows {
                    let o = r * w;
                    let (drow, frow) = (&mut depth[o..o + w], &mut face[o..o + w]);
                    let (a, z) = if lo[r] <= hi[r] {
                        (lo[r] as usize, hi[r] as usize + 1)
                    } else {
                        (0, 0)
                    };
                    for range in [0..a, z..w] {
                        drow[range.clone()].fill(f32::INFINITY);
                        frow[range.clone()].fill(NO_FACE);
                        if let Some(bary) = bary.as_deref_mut() {
                            bary[o..o + w][range].fill([0.0; 2]);
                        }
                    }
                    let (iz, ti) = (&mut s.iz[o + a..o + z], &mut s.tri[o + a..o + z]);
                    for (x, (d, f)) in (a..z).zip(drow[a..z].iter_mut().zip(&mut frow[a..z])) {
                        let i = x - a;
                        if ti[i] == NO_FACE {
                            *d = f32::INFINITY;
                            *f = NO_FACE;
                        } else {
                            *d = (1.0 / iz[i] as f64) as f32;
                            *f = tris[ti[i] as usize].face;
                        }
                    }
                    if let Some(bary) = bary.as_deref_mut() {
                        let y = (y0 as usize + r) as f64;
                        for (x, bc) in (a..z).zip(&mut bary[o + a..o + z]) {
                            let i = x - a;
                            *bc = if ti[i] == NO_FACE {
                                [0.0; 2]
                            } else {
                                let t = &tris[ti[i] as usize];
                                let x = x as f64;
                                let iz = t.attr(0, x, y);
                                [(t.attr(1, x, y) / iz) as f32, (t.attr(2, x, y) / iz) as f32]
                            };
                        }
                    }
                    iz.fill(0.0);
                    ti.fill(NO_FACE);
                }
            })
        });
}

/// Triangle indices per band of [`BAND`] rows (CSR: `bins[start[b]..start[b + 1]]`),
/// ascending within a band.
fn bin(tris: &[ScreenTri], h: usize) -> (Vec<u32>, Vec<u32>) {
    let nb = h.div_ceil(BAND);
    let mut start = vec![0u32; nb + 1];
    for t in tris {
        for b in (t.bb[2] as usize / BAND)..=(t.bb[3] as usize / BAND) {
            start[b + 1] += 1;
        }
    }
    for b in 0..nb {
        start[b + 1] += start[b];
    }
    let mut fill = start.clone();
    let mut bins = vec![0u32; start[nb] as usize];
    for (i, t) in tris.iter().enumerate() {
        for b in (t.bb[2] as usize / BAND)..=(t.bb[3] as usize / BAND) {
            bins[fill[b] as usize] = i as u32;
            fill[b] += 1;
        }
    }
    (start, bins)
}

/// Screen triangles of every face, in face order; faces crossing the near
/// plane or reaching beyond the guard band follow, clipped.
fn setup(mesh: &TriMesh, camera: &Camera) -> Vec<ScreenTri> {
    let cam: Vec<[f64; 3]> = mesh
        .positions()
        .par_iter()
        .map(|&p| camera.to_camera(p))
        .collect();
    let zmax = cam.iter().fold(0.0f64, |m, c| m.max(c[2]));
    if zmax <= 0.0 {
        return Vec::new();
    }
    let znear = zmax * 1e-6;
    let (w, h) = (camera.width as f64, camera.height as f64);
    let pix: Vec<Option<[f64; 2]>> = cam
        .par_iter()
        .map(|c| {
            if c[2] > znear {
                let p = camera.normalized_to_pixel([c[0] / c[2], c[1] / c[2]]);
                let ok = p[0].abs() < GUARD && p[1].abs() < GUARD;
                ok.then_some(p)
            } else {
                None
            }
        })
        .collect();
    let bounds = (camera.width as i32, camera.height as i32);
    let corner_attr = [[1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [1.0, 0.0, 1.0]];
    let tris = mesh.triangles();
    let mut out: Vec<ScreenTri> = tris
        .par_iter()
        .enumerate()
        .filter_map(|(f, t)| {
            let idx = t.map(|i| i as usize);
            let p = [pix[idx[0]]?, pix[idx[1]]?, pix[idx[2]]?];
            let a = [0, 1, 2].map(|k| corner_attr[k].map(|v| v / cam[idx[k]][2]));
            screen_tri(f as u32, p, a, bounds)
        })
        .collect();
    // The rare rest: near-plane clipping in camera space (Sutherland–
    // Hodgman against z = znear, carrying (β₁, β₂)), then guard-band
    // clipping in the image plane.
    for (f, t) in tris.iter().enumerate() {
        let idx = t.map(|i| i as usize);
        if idx.iter().all(|&i| pix[i].is_some()) {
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
            if let Some(s) = screen_tri(f as u32, tri.map(|t| t.0), tri.map(|t| t.1), bounds) {
                out.push(s);
            }
        }
    }
    out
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

/// A screen triangle from pixel corners `p` (within the guard band) and
/// their attributes `a` (`1/z`, `β₁/z`, `β₂/z`), or `None` when it is
/// degenerate at subpixel precision or covers no pixel centre.
fn screen_tri(
    face: u32,
    p: [[f64; 2]; 3],
    a: [[f64; 3]; 3],
    (w, h): (i32, i32),
) -> Option<ScreenTri> {
    if !p
        .iter()
        .flatten()
        .all(|v| v.is_finite() && v.abs() <= GUARD)
    {
        return None;
    }
    let q = p.map(|c| c.map(|v| floor_i64(v * SUB as f64 + 0.5)));
    let area =
        (q[1][0] - q[0][0]) * (q[2][1] - q[0][1]) - (q[2][0] - q[0][0]) * (q[1][1] - q[0][1]);
    if area == 0 {
        return None;
    }
    let lo = |k: usize| q.iter().map(|c| c[k]).min().unwrap_or(0);
    let hi = |k: usize| q.iter().map(|c| c[k]).max().unwrap_or(0);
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
    let edge = [0, 1, 2].map(|k| {
        let (i, j) = (q[(k + 1) % 3], q[(k + 2) % 3]);
        let (dx, dy) = (j[0] - i[0], j[1] - i[1]);
        [-dy * sign, dx * sign, (dy * i[0] - dx * i[1]) * sign]
    });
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
    let plane = [0, 1, 2].map(|k| {
        let (a1, a2) = (a[1][k] - a[0][k], a[2][k] - a[0][k]);
        [
            a[0][k],
            (a1 * d2[1] - a2 * d1[1]) * inv,
            (a2 * d1[0] - a1 * d2[0]) * inv,
        ]
    });
    Some(ScreenTri {
        face,
        edge,
        origin: c[0],
        plane,
        bb: [x0 as i32, x1 as i32, y0 as i32, y1 as i32],
    })
}

/// The silhouette of a mesh seen by a camera: foreground where
/// [`rasterize`] finds a face, computed by the same exact coverage without
/// depths, face ids or barycentric coordinates.
pub fn render_silhouette(mesh: &TriMesh, camera: &Camera) -> Mask {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let mut mask = Mask::new(camera.width, camera.height);
    if w == 0 || h == 0 {
        return mask;
    }
    let tris = setup(mesh, camera);
    let (start, bins) = bin(&tris, h);
    mask.data
        .par_chunks_mut(BAND * w)
        .enumerate()
        .for_each(|(b, band)| {
            let y0 = (b * BAND) as i32;
            let y1 = y0 + (band.len() / w) as i32 - 1;
            for &ti in &bins[start[b] as usize..start[b + 1] as usize] {
                tris[ti as usize].spans(y0, y1, |y, xa, xb| {
                    let row = (y - y0) as usize * w;
                    band[row + xa as usize..=row + xb as usize].fill(255);
                });
            }
        });
    mask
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
}
