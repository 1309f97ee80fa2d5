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
use crate::mask::Mask;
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
    /// The surface point seen at a pixel, `Σ βᵢ·pᵢ`, or `None` where empty.
    pub fn surface_point(&self, mesh: &TriMesh, u: u32, v: u32) -> Option<[f64; 3]> {
        let i = v as usize * self.width as usize + u as usize;
        let f = *self.face.get(i)?;
        if f == NO_FACE || f as usize >= mesh.face_count() {
            return None;
        }
        let [a, b, c] = mesh.face_corners(f as usize);
        let [b1, b2] = self.bary[i].map(|x| x as f64);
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

/// One screen-space triangle ready for filling.
#[derive(Clone, Copy)]
struct ScreenTri {
    face: u32,
    /// Pixel coordinates of the corners.
    p: [[f64; 2]; 3],
    /// Per corner: `1/z`, `β₁/z`, `β₂/z` (perspective-correct attributes).
    a: [[f64; 3]; 3],
    /// Inclusive pixel bounding box `[x0, x1, y0, y1]`.
    bb: [i32; 4],
}

/// Renders a mesh: depth, face ids and barycentric coordinates per pixel
/// (z-buffer algorithm, Catmull 1974; edge functions, Pineda 1988),
/// parallel over bands of rows, deterministic (equal depths keep the
/// smaller face id).
pub fn rasterize(mesh: &TriMesh, camera: &Camera) -> Raster {
    let mut r = Raster::default();
    rasterize_into(mesh, camera, &mut r);
    r
}

/// [`rasterize`] into caller-provided buffers (resized as needed), for
/// loops that render many frames.
pub fn rasterize_into(mesh: &TriMesh, camera: &Camera, out: &mut Raster) {
    let (w, h) = (camera.width as usize, camera.height as usize);
    out.width = camera.width;
    out.height = camera.height;
    out.depth.resize(w * h, f32::INFINITY);
    out.face.resize(w * h, NO_FACE);
    out.bary.resize(w * h, [0.0; 2]);
    if w == 0 || h == 0 {
        return;
    }
    let tris = setup(mesh, camera);
    // Bin triangle indices by band (CSR), ascending face order within a band.
    let nb = h.div_ceil(BAND);
    let mut start = vec![0u32; nb + 1];
    for t in &tris {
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
    out.depth
        .par_chunks_mut(BAND * w)
        .zip(out.face.par_chunks_mut(BAND * w))
        .zip(out.bary.par_chunks_mut(BAND * w))
        .enumerate()
        .for_each(|(b, ((depth, face), bary))| {
            depth.fill(f32::INFINITY);
            face.fill(NO_FACE);
            bary.fill([0.0; 2]);
            let y0 = (b * BAND) as i32;
            let y1 = y0 + (depth.len() / w) as i32 - 1;
            for &ti in &bins[start[b] as usize..start[b + 1] as usize] {
                fill_triangle(&tris[ti as usize], w, y0, y1, depth, face, bary);
            }
        });
}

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
    let pix: Vec<[f64; 2]> = cam
        .par_iter()
        .map(|c| {
            if c[2] > znear {
                camera.normalized_to_pixel([c[0] / c[2], c[1] / c[2]])
            } else {
                [f64::NAN; 2]
            }
        })
        .collect();
    let (w, h) = (camera.width as i32, camera.height as i32);
    let corner_attr = [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]];
    let per_face: Vec<Vec<ScreenTri>> = mesh
        .triangles()
        .par_iter()
        .enumerate()
        .map(|(f, tri)| {
            let idx = tri.map(|i| i as usize);
            let zs = idx.map(|i| cam[i][2]);
            let mut out = Vec::new();
            if zs.iter().all(|&z| z > znear) {
                let p = idx.map(|i| pix[i]);
                let a = [0, 1, 2].map(|k| {
                    let iz = 1.0 / zs[k];
                    [iz, corner_attr[k][0] * iz, corner_attr[k][1] * iz]
                });
                push_tri(f as u32, p, a, w, h, &mut out);
            } else if zs.iter().any(|&z| z > znear) {
                // Sutherland–Hodgman against z = znear, carrying (β₁, β₂).
                let v: [([f64; 3], [f64; 2]); 3] = [0, 1, 2].map(|k| (cam[idx[k]], corner_attr[k]));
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
                let proj = |q: &([f64; 3], [f64; 2])| {
                    let iz = 1.0 / q.0[2];
                    (
                        camera.normalized_to_pixel([q.0[0] * iz, q.0[1] * iz]),
                        [iz, q.1[0] * iz, q.1[1] * iz],
                    )
                };
                let pv: Vec<([f64; 2], [f64; 3])> = poly.iter().map(proj).collect();
                for k in 1..pv.len().saturating_sub(1) {
                    let tri = [pv[0], pv[k], pv[k + 1]];
                    push_tri(f as u32, tri.map(|t| t.0), tri.map(|t| t.1), w, h, &mut out);
                }
            }
            out
        })
        .collect();
    per_face.into_iter().flatten().collect()
}

fn push_tri(
    face: u32,
    p: [[f64; 2]; 3],
    a: [[f64; 3]; 3],
    w: i32,
    h: i32,
    out: &mut Vec<ScreenTri>,
) {
    if !p.iter().flatten().all(|v| v.is_finite()) {
        return;
    }
    let area =
        (p[1][0] - p[0][0]) * (p[2][1] - p[0][1]) - (p[2][0] - p[0][0]) * (p[1][1] - p[0][1]);
    if area == 0.0 || !area.is_finite() {
        return;
    }
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for q in &p {
        for k in 0..2 {
            lo[k] = lo[k].min(q[k]);
            hi[k] = hi[k].max(q[k]);
        }
    }
    // Pixel centres inside the box, clamped to the image.
    let x0 = lo[0].ceil().max(0.0);
    let x1 = hi[0].floor().min((w - 1) as f64);
    let y0 = lo[1].ceil().max(0.0);
    let y1 = hi[1].floor().min((h - 1) as f64);
    if x0 > x1 || y0 > y1 {
        return;
    }
    out.push(ScreenTri {
        face,
        p,
        a,
        bb: [x0 as i32, x1 as i32, y0 as i32, y1 as i32],
    });
}

/// One edge function `E(p) = flip·((b−a) × (p−a))` with the endpoints in a
/// canonical (lexicographic) order, so the two triangles sharing an edge
/// evaluate exactly opposite values: no pixel centre on a shared edge is
/// lost to rounding (it is covered by both, and the depth test picks one).
#[derive(Clone, Copy)]
struct Edge {
    ax: f64,
    ay: f64,
    dx: f64,
    dy: f64,
    flip: f64,
}

impl Edge {
    fn new(p: [f64; 2], q: [f64; 2], sign: f64) -> Edge {
        let (a, b, flip) = if (p[0], p[1]) <= (q[0], q[1]) {
            (p, q, sign)
        } else {
            (q, p, -sign)
        };
        Edge {
            ax: a[0],
            ay: a[1],
            dx: b[0] - a[0],
            dy: b[1] - a[1],
            flip,
        }
    }
    /// `E(x, y)`, positive inside (orientation folded into `flip`).
    #[inline]
    fn at(&self, x: f64, y: f64) -> f64 {
        self.flip * (self.dx * (y - self.ay) - self.dy * (x - self.ax))
    }
}

#[inline]
fn fill_triangle(
    t: &ScreenTri,
    w: usize,
    band_y0: i32,
    band_y1: i32,
    depth: &mut [f32],
    face: &mut [u32],
    bary: &mut [[f32; 2]],
) {
    let [p0, p1, p2] = t.p;
    let area = (p1[0] - p0[0]) * (p2[1] - p0[1]) - (p2[0] - p0[0]) * (p1[1] - p0[1]);
    let sign = area.signum();
    let inv = 1.0 / area.abs();
    // Edge k is opposite corner k; E_k / |area| is corner k's screen barycentric.
    let e = [
        Edge::new(p1, p2, sign),
        Edge::new(p2, p0, sign),
        Edge::new(p0, p1, sign),
    ];
    let ys = t.bb[2].max(band_y0);
    let ye = t.bb[3].min(band_y1);
    let (xs, xe) = (t.bb[0], t.bb[1]);
    for y in ys..=ye {
        let yf = y as f64;
        // Horizontal span where all three edge functions are ≥ 0:
        // E(x) = c − s·x with s = flip·dy.
        let mut lo = xs as f64;
        let mut hi = xe as f64;
        for ed in &e {
            let slope = -ed.flip * ed.dy;
            let c = ed.at(0.0, yf);
            if slope > 0.0 {
                lo = lo.max(-c / slope);
            } else if slope < 0.0 {
                hi = hi.min(-c / slope);
            } else if c < 0.0 {
                hi = lo - 1.0;
            }
        }
        if !(lo <= hi + 2.0) {
            continue;
        }
        let inside = |x: i32| e.iter().all(|ed| ed.at(x as f64, yf) >= 0.0);
        // The span bounds are rounded from divisions; settle them exactly.
        let mut xa = (lo.ceil() as i32).max(xs);
        let mut xb = (hi.floor() as i32).min(xe);
        while xa > xs && inside(xa - 1) {
            xa -= 1;
        }
        while xb < xe && inside(xb + 1) {
            xb += 1;
        }
        while xa <= xb && !inside(xa) {
            xa += 1;
        }
        while xb >= xa && !inside(xb) {
            xb -= 1;
        }
        let row = (y - band_y0) as usize * w;
        for x in xa..=xb {
            let xf = x as f64;
            let l = [0, 1, 2].map(|k| e[k].at(xf, yf).max(0.0) * inv);
            let iz = l[0] * t.a[0][0] + l[1] * t.a[1][0] + l[2] * t.a[2][0];
            if !(iz > 0.0) {
                continue;
            }
            let z = (1.0 / iz) as f32;
            let i = row + x as usize;
            if z < depth[i] {
                depth[i] = z;
                face[i] = t.face;
                let b1 = (l[0] * t.a[0][1] + l[1] * t.a[1][1] + l[2] * t.a[2][1]) / iz;
                let b2 = (l[0] * t.a[0][2] + l[1] * t.a[1][2] + l[2] * t.a[2][2]) / iz;
                bary[i] = [b1 as f32, b2 as f32];
            }
        }
    }
}

/// The silhouette of a mesh seen by a camera (foreground where
/// [`rasterize`] finds a face).
pub fn render_silhouette(mesh: &TriMesh, camera: &Camera) -> Mask {
    rasterize(mesh, camera).silhouette()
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
