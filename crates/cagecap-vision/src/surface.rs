//! Watertight hull surfaces and oriented point clouds (book §4.3.2).
//!
//! [`polygonize`] turns carved voxels into a closed, 2-manifold,
//! outward-oriented mesh (marching tetrahedra on bit-packed occupancy),
//! [`silhouette_aware_smoothing`] removes the voxel staircase while keeping
//! the surface on the silhouette cones, and [`sample_oriented_points`]
//! draws the oriented points that registration fits to.

use crate::camera::{Camera, cross, norm, scale3, sub};
use crate::carve::{Coverage, MaskTable, Views, VoxelGrid};
use crate::mask::{Mask, pixel_of};
use crate::{Error, Result};
use cagecap_geom::TriMesh;
use cagecap_geom::isosurface::extract_boundary;
use rayon::prelude::*;

/// The boundary of the occupied voxels as a closed, 2-manifold,
/// outward-oriented mesh: the level ½ of the occupancy indicator sampled at
/// voxel centres, extracted by marching tetrahedra on the Freudenthal
/// lattice (Doi & Koide 1991; [`cagecap_geom::isosurface::extract_boundary`],
/// bit-packed, visiting only the cells whose corners disagree) so surface
/// vertices sit at the midpoints of the lattice edges between kept and
/// carved centres. The grid's empty outer layer guarantees closure; a PL
/// level set of a triangulation is always a manifold.
pub fn polygonize(grid: &VoxelGrid) -> Result<TriMesh> {
    let [nx, ny, nz] = grid.dims;
    if nx < 2 || ny < 2 || nz < 2 || grid.occupied.len() != nx * ny * nz {
        return Err(Error::Invalid(format!(
            "voxel grid {nx}×{ny}×{nz} with {} flags cannot be polygonized",
            grid.occupied.len()
        )));
    }
    let mesh = extract_boundary(grid.origin, grid.spacing, grid.dims, &grid.occupied)?;
    if mesh.face_count() == 0 {
        return Err(Error::Invalid(
            "the visual hull is empty: no voxel survived carving".into(),
        ));
    }
    Ok(mesh)
}

/// Options of [`silhouette_aware_smoothing`].
#[derive(Debug, Clone, PartialEq)]
pub struct SmoothingOptions {
    /// Rounds of (Laplacian steps, projection onto the cones).
    pub iterations: usize,
    /// Umbrella step size `λ` of each Laplacian step (0 < λ ≤ 1).
    pub lambda: f64,
    /// Umbrella steps per round, before its projection (at least 1).
    pub laplacian_steps: usize,
    /// Precision of the projection along the normal: the change of the
    /// carving predicate is bracketed to `spacing / 2^bisection_steps`
    /// (by bisection from the nearest bracket, 1/16 to 2 voxels wide).
    pub bisection_steps: usize,
}

/// Two rounds of two umbrella steps and a projection to `spacing / 32`.
/// One umbrella step per round leaves risers of the voxel staircase that
/// face sideways or inward (the projection moves vertices along their
/// normals, so it never straightens them): on the 64³ sphere of the CLI
/// test 124 inward faces after two such rounds, 11 after three, none after
/// two rounds of two steps (crane 256³ XOR 0.356 %, 128³ 0.562 %).
impl Default for SmoothingOptions {
    fn default() -> Self {
        SmoothingOptions {
            iterations: 2,
            lambda: 0.5,
            laplacian_steps: 2,
            bisection_steps: 5,
        }
    }
}

/// Area-weighted vertex normals (unit; zero for isolated vertices).
pub(crate) fn area_normals(positions: &[[f64; 3]], triangles: &[[u32; 3]]) -> Vec<[f64; 3]> {
    let mut acc = vec![[0.0f64; 3]; positions.len()];
    for t in triangles {
        let [a, b, c] = t.map(|i| positions[i as usize]);
        let n = cross(sub(b, a), sub(c, a));
        for &i in t {
            let v = &mut acc[i as usize];
            v[0] += n[0];
            v[1] += n[1];
            v[2] += n[2];
        }
    }
    acc.into_iter()
        .map(|v| {
            let l = norm(v);
            if l > 0.0 {
                scale3(v, 1.0 / l)
            } else {
                [0.0; 3]
            }
        })
        .collect()
}

/// Pixels per side of a [`MaskTable`] tile, `2^TILE_SHIFT`.
const TILE: i64 = 4;
const TILE_SHIFT: u32 = 2;

/// Tile classes of a [`TileDistance`].
const EMPTY: u8 = 0;
const FULL: u8 = 1;
const MIXED: u8 = 2;

/// Per 4×4-pixel tile of a mask (the tiles of its [`MaskTable`]): its class
/// (no foreground / only foreground / both) and the chessboard distance, in
/// tiles, to the nearest tile next to a tile of another class (computed by
/// the two-pass chamfer transform with unit weights, exact for the
/// chessboard metric; Rosenfeld & Pfaltz 1966). Outside the image counts
/// as empty tiles. A tile at distance `k` sees only its own class within
/// `k` tiles, so a pixel rectangle within `k` tiles of it is decided by
/// one lookup; the summed-area table decides the rest the same way.
struct TileDistance {
    tiles: [usize; 2],
    /// `class << 6 | min(distance, 63)` per tile, row-major.
    code: Vec<u8>,
}

impl TileDistance {
    fn new(table: &MaskTable) -> TileDistance {
        let [w, h] = table.size();
        let [tw, th] = table.tiles();
        // Classes with a border of empty tiles (outside the image), so
        // every tile has eight neighbours to compare with.
        let pw = tw + 2;
        let mut class = vec![EMPTY; pw * (th + 2)];
        let partial_col = w % TILE as usize != 0;
        for ty in 0..th {
            let partial_row = (ty + 1) * TILE as usize > h;
            let row = &mut class[(ty + 1) * pw + 1..(ty + 1) * pw + 1 + tw];
            for (c, &f) in row.iter_mut().zip(&table.flags[ty * tw..(ty + 1) * tw]) {
                *c = match f {
                    0 => EMPTY,
                    3 if !partial_row => FULL,
                    _ => MIXED,
                };
            }
            if partial_col && tw > 0 && row[tw - 1] == FULL {
                row[tw - 1] = MIXED;
            }
        }
        // Distances with a border of 63 (never lowers a neighbour, as if
        // nothing propagated through the outside). Seeds (0): mixed tiles
        // and tiles with a neighbour of another class.
        let mut d = vec![63u8; pw * (th + 2)];
        for y in 0..th {
            let (up, mid, down) = (
                &class[y * pw..(y + 1) * pw],
                &class[(y + 1) * pw..(y + 2) * pw],
                &class[(y + 2) * pw..(y + 3) * pw],
            );
            let out = &mut d[(y + 1) * pw + 1..(y + 1) * pw + 1 + tw];
            for (x, o) in out.iter_mut().enumerate() {
                let c = mid[x + 1];
                let differs = (c == MIXED)
                    | (up[x] != c)
                    | (up[x + 1] != c)
                    | (up[x + 2] != c)
                    | (mid[x] != c)
                    | (mid[x + 2] != c)
                    | (down[x] != c)
                    | (down[x + 1] != c)
                    | (down[x + 2] != c);
                *o = if differs { 0 } else { 63 };
            }
        }
        // The two chamfer passes of unit weights: from the row above
        // (below) first, then the running scan along the row.
        for y in 1..=th {
            let (prev, cur) = d.split_at_mut(y * pw);
            chamfer_from_row(&prev[(y - 1) * pw..], &mut cur[..pw]);
            let row = &mut cur[1..=tw];
            for x in 1..tw {
                row[x] = row[x].min(row[x - 1] + 1);
            }
        }
        for y in (1..=th).rev() {
            let (cur, next) = d.split_at_mut((y + 1) * pw);
            chamfer_from_row(&next[..pw], &mut cur[y * pw..]);
            let row = &mut cur[y * pw + 1..=y * pw + tw];
            for x in (0..tw.saturating_sub(1)).rev() {
                row[x] = row[x].min(row[x + 1] + 1);
            }
        }
        let mut code = Vec::with_capacity(tw * th);
        for y in 1..=th {
            let (c, dd) = (
                &class[y * pw + 1..=y * pw + tw],
                &d[y * pw + 1..=y * pw + tw],
            );
            code.extend(c.iter().zip(dd).map(|(&c, &d)| c << 6 | d));
        }
        TileDistance {
            tiles: [tw, th],
            code,
        }
    }

    /// What columns `x0..=x1`, rows `y0..=y1` show, when the tile around
    /// their centre is far enough from any change of class to tell, or
    /// [`Coverage::Mixed`] when that tile is mixed (or on the image border,
    /// where the summed-area table could still call a rectangle full: the
    /// answer is then only conservative); `None` otherwise.
    #[inline]
    fn coverage(&self, x0: i64, y0: i64, x1: i64, y1: i64) -> Option<Coverage> {
        // ⌊x / 4⌋ and ⌊(a + b) / 2⌋ by arithmetic shifts.
        let (tx0, tx1) = (x0 >> TILE_SHIFT, x1 >> TILE_SHIFT);
        let (ty0, ty1) = (y0 >> TILE_SHIFT, y1 >> TILE_SHIFT);
        let (cx, cy) = ((tx0 + tx1) >> 1, (ty0 + ty1) >> 1);
        let [tw, th] = self.tiles;
        if cx < 0 || cy < 0 || cx >= tw as i64 || cy >= th as i64 {
            return None;
        }
        let k = (tx1 - cx).max(cy - ty0).max(ty1 - cy).max(cx - tx0);
        let code = self.code[cy as usize * tw + cx as usize];
        let (class, dist) = (code >> 6, (code & 63) as i64);
        if class == MIXED {
            // The rectangle holds this tile, which has both (or lies on
            // the image border): never decided.
            return Some(Coverage::Mixed);
        }
        if dist < k {
            return None;
        }
        Some(if class == FULL {
            Coverage::Full
        } else {
            Coverage::Empty
        })
    }
}

/// `cur[x] = min(cur[x], min(prev[x − 1], prev[x], prev[x + 1]) + 1)` for
/// the inner entries of two padded rows of distances (≤ 63, so `+ 1` never
/// overflows), the chamfer step from a neighbouring row.
fn chamfer_from_row(prev: &[u8], cur: &mut [u8]) {
    let n = cur.len().min(prev.len());
    let (prev, cur) = (&prev[..n], &mut cur[..n]);
    for x in 1..n - 1 {
        let m = prev[x - 1].min(prev[x]).min(prev[x + 1]);
        cur[x] = cur[x].min(m + 1);
    }
}

/// One view of a smoothing step's line `p + s·n`: the homogeneous pixel
/// coordinates `h(s) = hp + s·hn` of its points (pinhole cameras; `None`
/// for cameras with distortion, which project point by point).
struct LineView {
    view: usize,
    line: Option<([f64; 3], [f64; 3])>,
}

/// The views that can change the carving predicate within the ball of
/// radius `rho` around `p`, as a bit set (cameras with distortion always
/// count), or `None` when some view shows no foreground anywhere over the
/// ball's projection (no point of the ball is inside). Views whose
/// silhouette is full over it accept every point of it and are left out.
///
/// For a pinhole camera and camera-space centre `(x, y, z)`, `z > ρ`, a
/// point `δ` away (`|δ| ≤ ρ`) moves in the image by at most
/// `ρ·((|f_x| + |s|)·z + |f_x·x + s·y|) / (z·(z − ρ))` along `u` and
/// `ρ·(|f_y|·z + |f_y·y|) / (z·(z − ρ))` along `v` (`s` the skew), which
/// bounds the rectangle looked up.
fn ball_views(views: &Views, near: &[TileDistance], p: [f64; 3], rho: f64) -> Option<u128> {
    let mut mixed = 0u128;
    for (v, cam) in views.cams.iter().enumerate() {
        let c = cam.to_camera(p);
        let z = c[2];
        if cam.distortion.is_some() || !(z > rho) {
            mixed |= 1 << v;
            continue;
        }
        let k = &cam.k;
        let (fx, sk, fy) = (k[0][0], k[0][1], k[1][1]);
        let iz = 1.0 / z;
        let (a, b) = (fx * c[0] + sk * c[1], fy * c[1]);
        let (u, w) = (a * iz + k[0][2], b * iz + k[1][2]);
        // A hair wider than the bound, for its own rounding.
        let g = rho * iz / (z - rho) * (1.0 + 1e-9);
        let bu = ((fx.abs() + sk.abs()) * z + a.abs()) * g + 1e-9;
        let bv = (fy.abs() * z + b.abs()) * g + 1e-9;
        let (x0, x1) = (pixel_of(u - bu), pixel_of(u + bu));
        let (y0, y1) = (pixel_of(w - bv), pixel_of(w + bv));
        let coverage = near[v]
            .coverage(x0, y0, x1, y1)
            .unwrap_or_else(|| views.tables[v].coverage(x0, y0, x1, y1));
        match coverage {
            Coverage::Full => {}
            Coverage::Empty => return None,
            Coverage::Mixed => mixed |= 1 << v,
        }
    }
    Some(mixed)
}

/// The lines `p + s·n` of the views in `mask`, in homogeneous pixel
/// coordinates (pinhole cameras) or to be projected point by point.
fn line_views(views: &Views, mask: u128, p: [f64; 3], n: [f64; 3], out: &mut Vec<LineView>) {
    out.clear();
    let mut bits = mask;
    while bits != 0 {
        let v = bits.trailing_zeros() as usize;
        bits &= bits - 1;
        let cam = &views.cams[v];
        if cam.distortion.is_some() {
            out.push(LineView {
                view: v,
                line: None,
            });
            continue;
        }
        let m = &views.proj[v];
        let row =
            |x: [f64; 3], w: f64| m.map(|r| r[0] * x[0] + r[1] * x[1] + r[2] * x[2] + w * r[3]);
        out.push(LineView {
            view: v,
            line: Some((row(p, 1.0), row(n, 0.0))),
        });
    }
}

/// The offsets, in voxels, at which [`project_to_cones`] brackets the
/// change of the predicate: doubling from 1/16 to 1, then up to 2.
const BRACKETS: [f64; 7] = [0.0625, 0.125, 0.25, 0.5, 1.0, 1.5, 2.0];

/// Moves `p` along `n` (outward) to where the carving predicate (inside
/// every silhouette of `lines`' views) changes, within `±2·step`: the
/// nearest of the [`BRACKETS`] offsets (in the direction that leaves the
/// state of `p`) where the predicate differs brackets the change with the
/// previous one, and bisection narrows the bracket to `tol`
/// (`step / 2^bisection_steps`); the result is its midpoint. Returns `p` when no
/// change lies in that range.
fn project_to_cones(
    views: &Views,
    p: [f64; 3],
    n: [f64; 3],
    step: f64,
    tol: f64,
    lines: &[LineView],
) -> [f64; 3] {
    let at = |s: f64| [p[0] + s * n[0], p[1] + s * n[1], p[2] + s * n[2]];
    let inside = |s: f64| {
        lines.iter().all(|lv| match lv.line {
            Some((hp, hn)) => {
                let z = hp[2] + s * hn[2];
                z > 0.0 && {
                    let iz = 1.0 / z;
                    let u = (hp[0] + s * hn[0]) * iz;
                    let w = (hp[1] + s * hn[1]) * iz;
                    views.bits[lv.view].get(pixel_of(u), pixel_of(w))
                }
            }
            None => views.point_inside(at(s), 1u128 << lv.view),
        })
    };
    let inside0 = inside(0.0);
    let dir = if inside0 { step } else { -step };
    // Bracket outwards from the vertex, finest first: after a first round
    // the change is usually within a small fraction of a voxel.
    let (mut a, mut b) = (0.0, f64::NAN);
    for f in BRACKETS {
        let s = dir * f;
        if inside(s) != inside0 {
            b = s;
            break;
        }
        a = s;
    }
    if b.is_nan() {
        return p;
    }
    // a keeps inside0's state, b the other one.
    while (b - a).abs() > tol {
        let m = 0.5 * (a + b);
        if inside(m) == inside0 {
            a = m;
        } else {
            b = m;
        }
    }
    at(0.5 * (a + b))
}

/// One umbrella step `out = p + λ·(mean of the one-ring − p)`, the mean
/// over the two other corners of every face around the vertex (each
/// neighbour counts once per face it shares with the vertex, twice on a
/// closed 2-manifold: the plain mean).
fn umbrella(pos: &[[f64; 3]], out: &mut [[f64; 3]], ring: &FaceRing, lambda: f64) {
    out.par_iter_mut().enumerate().for_each(|(v, out)| {
        let around = ring.around(v);
        let p = pos[v];
        if around.is_empty() {
            *out = p;
            return;
        }
        let mut m = [0.0; 3];
        for &[a, b] in around {
            let (qa, qb) = (pos[a as usize], pos[b as usize]);
            m[0] += qa[0] + qb[0];
            m[1] += qa[1] + qb[1];
            m[2] += qa[2] + qb[2];
        }
        let k = 1.0 / (2 * around.len()) as f64;
        *out = [0, 1, 2].map(|a| p[a] + lambda * (m[a] * k - p[a]));
    });
}

/// Per vertex, the faces around it as the pairs of their other two
/// corners in the face's order (`[next, previous]` after the vertex), CSR:
/// `corners[offsets[v]..offsets[v + 1]]`. Built once, so an umbrella step
/// reads two positions per face and no triangle, and the face normal
/// around `v` is `(p_next − p_v) × (p_prev − p_v)`.
struct FaceRing {
    offsets: Vec<u32>,
    corners: Vec<[u32; 2]>,
}

impl FaceRing {
    fn new(vertices: usize, triangles: &[[u32; 3]]) -> FaceRing {
        let mut offsets = vec![0u32; vertices + 1];
        for t in triangles {
            for &v in t {
                offsets[v as usize + 1] += 1;
            }
        }
        for v in 0..vertices {
            offsets[v + 1] += offsets[v];
        }
        let mut fill = offsets.clone();
        let mut corners = vec![[0u32; 2]; offsets[vertices] as usize];
        for &[a, b, c] in triangles {
            for (v, next, prev) in [(a, b, c), (b, c, a), (c, a, b)] {
                corners[fill[v as usize] as usize] = [next, prev];
                fill[v as usize] += 1;
            }
        }
        FaceRing { offsets, corners }
    }

    #[inline]
    fn around(&self, v: usize) -> &[[u32; 2]] {
        &self.corners[self.offsets[v] as usize..self.offsets[v + 1] as usize]
    }
}

/// Silhouette-aware smoothing of a hull surface (book §4.3.2): rounds of
/// `laplacian_steps` umbrella Laplacian steps,
/// `p ← p + λ·(mean of the one-ring − p)` (Taubin 1995, Desbrun et al.
/// 1999), which remove the voxel staircase, followed by a projection of
/// every vertex along its normal onto the boundary of the silhouette cones
/// (the point where "projects inside every silhouette" changes, bracketed
/// from 1/16 voxel outwards and bisected to `spacing / 2^bisection_steps`), which
/// pulls the surface back onto the contours with subvoxel accuracy
/// (Franco & Boyer, "Exact polyhedral visual hulls", BMVC 2003, reach the
/// same boundary exactly). `spacing` is the voxel size of the carve.
///
/// The one-ring mean is gathered over the faces around each vertex, each
/// neighbour weighted by the faces it shares with the vertex: on a closed
/// 2-manifold (what [`polygonize`] returns) every neighbour shares two, so
/// this is the plain umbrella operator. Along each normal, views whose
/// silhouette is full over the projection of a ball of radius `4·spacing`
/// around the vertex are skipped (one lookup in a distance transform of
/// the mask tiles, else the summed-area tables); the ball and its views
/// are kept for the next rounds while the vertex stays within `2·spacing`
/// of its centre (the whole search segment stays inside the ball), so
/// later rounds project to the few views that can matter. This leaves
/// the result exactly that of testing every view.
pub fn silhouette_aware_smoothing(
    mesh: &TriMesh,
    cameras: &[Camera],
    masks: &[Mask],
    spacing: f64,
    options: &SmoothingOptions,
) -> Result<TriMesh> {
    if !(options.lambda > 0.0 && options.lambda <= 1.0) {
        return Err(Error::Invalid(format!(
            "smoothing step λ = {} must lie in (0, 1]",
            options.lambda
        )));
    }
    if options.laplacian_steps == 0 {
        return Err(Error::Invalid(
            "smoothing needs at least one Laplacian step per round".into(),
        ));
    }
    if !(spacing > 0.0 && spacing.is_finite()) {
        return Err(Error::Invalid(format!(
            "voxel spacing {spacing} must be positive"
        )));
    }
    let views = Views::new(cameras, masks)?;
    let near: Vec<TileDistance> = views.tables.par_iter().map(TileDistance::new).collect();
    let tris = mesh.triangles();
    let ring = FaceRing::new(mesh.vertex_count(), tris);
    let mut pos = mesh.positions().to_vec();
    // Per vertex: the centre of a ball of radius 4·spacing and the views
    // that can change the predicate in it, found once and kept for the
    // following rounds while the vertex stays near the centre.
    let mut views_near = vec![([f64::NAN; 3], None::<u128>); pos.len()];
    let lambda = options.lambda;
    let tol = spacing * 0.5f64.powi(options.bisection_steps.min(60) as i32);
    let mut smoothed = vec![[0.0; 3]; pos.len()];
    for _ in 0..options.iterations {
        umbrella(&pos, &mut smoothed, &ring, lambda);
        for _ in 1..options.laplacian_steps {
            umbrella(&smoothed, &mut pos, &ring, lambda);
            std::mem::swap(&mut pos, &mut smoothed);
        }
        pos.par_iter_mut()
            .zip(views_near.par_iter_mut())
            .enumerate()
            .for_each_init(Vec::new, |lines, (v, (out, (anchor, near_views)))| {
                let p = smoothed[v];
                *out = p;
                let mut n = [0.0; 3];
                for &[a, b] in ring.around(v) {
                    let fnrm = cross(sub(smoothed[a as usize], p), sub(smoothed[b as usize], p));
                    for i in 0..3 {
                        n[i] += fnrm[i];
                    }
                }
                let l = norm(n);
                if l > 0.0 {
                    let n = scale3(n, 1.0 / l);
                    // The search segment stays within the ball while the
                    // vertex is within 2·spacing of the ball's centre.
                    if !(norm(sub(p, *anchor)) <= 2.0 * spacing) {
                        *anchor = p;
                        *near_views = ball_views(&views, &near, p, 4.0 * spacing);
                    }
                    if let Some(mask) = *near_views {
                        if mask != 0 {
                            line_views(&views, mask, p, n, lines);
                            *out = project_to_cones(&views, p, n, spacing, tol, lines);
                        }
                    }
                }
            });
    }
    // Same connectivity as the input (already checked): only the new
    // positions need checking.
    let mut out = mesh.clone();
    out.set_positions(pos)?;
    Ok(out)
}

/// `count` points on a mesh with their unit normals, area-uniform and
/// deterministic: stratified positions along the cumulative face-area
/// distribution choose the faces, the R2 low-discrepancy sequence
/// (Roberts 2018) the barycentric coordinates (folded into the triangle),
/// and normals interpolate the area-weighted vertex normals (Turk 1992,
/// "Re-tiling polygonal surfaces", for area-weighted sampling). These are
/// the registration targets of §4.3.2.
pub fn sample_oriented_points(mesh: &TriMesh, count: usize) -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
    let p = mesh.positions();
    let tris = mesh.triangles();
    let mut cdf = Vec::with_capacity(tris.len());
    let mut total = 0.0;
    for t in tris {
        let [a, b, c] = t.map(|i| p[i as usize]);
        total += 0.5 * norm(cross(sub(b, a), sub(c, a)));
        cdf.push(total);
    }
    if count == 0 || !(total > 0.0) {
        return (Vec::new(), Vec::new());
    }
    let vn = area_normals(p, tris);
    let (g1, g2) = (0.754_877_666_246_692_7, 0.569_840_290_998_053_2);
    (0..count)
        .into_par_iter()
        .map(|i| {
            let target = (i as f64 + 0.5) / count as f64 * total;
            let f = cdf.partition_point(|&c| c < target).min(tris.len() - 1);
            let (mut u, mut w) = ((0.5 + g1 * i as f64).fract(), (0.5 + g2 * i as f64).fract());
            if u + w > 1.0 {
                (u, w) = (1.0 - u, 1.0 - w);
            }
            let [ia, ib, ic] = tris[f].map(|k| k as usize);
            let b0 = 1.0 - u - w;
            let x = [0, 1, 2].map(|k| b0 * p[ia][k] + u * p[ib][k] + w * p[ic][k]);
            let mut n = [0, 1, 2].map(|k| b0 * vn[ia][k] + u * vn[ib][k] + w * vn[ic][k]);
            let l = norm(n);
            if l > 0.0 {
                n = scale3(n, 1.0 / l);
            } else {
                let [a, b, c] = [p[ia], p[ib], p[ic]];
                let fnrm = cross(sub(b, a), sub(c, a));
                n = scale3(fnrm, 1.0 / norm(fnrm).max(f64::MIN_POSITIVE));
            }
            (x, n)
        })
        .unzip()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    #[test]
    fn tile_distance_decides_only_what_the_pixels_say() {
        // Blobs and noise on an image whose size is not a multiple of 4.
        let (w, h) = (61u32, 47u32);
        let mut m = Mask::new(w, h);
        let mut s = 99u64;
        for y in 0..h {
            for x in 0..w {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let (dx, dy) = (x as f64 - 25.0, y as f64 - 22.0);
                let blob = dx * dx + dy * dy < 300.0 || (x > 48 && y < 10);
                m.set(x, y, blob != ((s >> 33) % 97 == 0));
            }
        }
        let table = MaskTable::new(&m);
        let near = TileDistance::new(&table);
        let (mut decided, mut mixed) = (0, 0);
        for y0 in -6..h as i64 + 2 {
            for x0 in -6..w as i64 + 2 {
                for (dx, dy) in [(0, 0), (2, 1), (5, 5), (11, 3), (17, 13)] {
                    let (x1, y1) = (x0 + dx, y0 + dy);
                    let Some(c) = near.coverage(x0, y0, x1, y1) else {
                        continue;
                    };
                    let mut n = 0;
                    for y in y0..=y1 {
                        for x in x0..=x1 {
                            n += m.get(x, y) as i64;
                        }
                    }
                    match c {
                        Coverage::Empty => assert_eq!(n, 0, "{x0} {y0} {x1} {y1}"),
                        Coverage::Full => assert_eq!(n, (dx + 1) * (dy + 1), "{x0} {y0}"),
                        Coverage::Mixed => {
                            // Undecided (always allowed: the view is tested).
                            mixed += 1;
                            continue;
                        }
                    }
                    decided += 1;
                    assert_eq!(table.coverage(x0, y0, x1, y1), c);
                }
            }
        }
        assert!(decided > 1000 && mixed > 100, "{decided} {mixed}");
    }

    #[test]
    fn polygonize_gives_watertight_midpoint_surfaces() {
        use cagecap_geom::topology::Topology;
        let mut s = 7u64;
        for (dims, fill) in [
            ([13, 11, 9], 2u64),
            ([70, 6, 5], 3),
            ([5, 67, 4], 2),
            ([4, 4, 4], 1),
        ] {
            let [nx, ny, nz] = dims;
            let mut occupied = vec![false; nx * ny * nz];
            for k in 1..nz - 1 {
                for j in 1..ny - 1 {
                    for i in 1..nx - 1 {
                        s = s
                            .wrapping_mul(6364136223846793005)
                            .wrapping_add(1442695040888963407);
                        occupied[i + nx * (j + ny * k)] = (s >> 33) % (fill + 1) != 0;
                    }
                }
            }
            let grid = VoxelGrid {
                origin: [0.25, -1.0, 3.0],
                spacing: 0.125,
                dims,
                occupied,
            };
            let ours = polygonize(&grid).unwrap();
            let topo = Topology::new(&ours);
            assert!(topo.is_closed() && topo.is_manifold() && topo.is_oriented());
            assert!(cagecap_geom::geometry::signed_volume(&ours) > 0.0);
            // Every vertex is used and sits once at the midpoint of a
            // lattice edge between a kept and a carved voxel centre.
            let mut seen = HashMap::new();
            for p in ours.positions() {
                let k = [0, 1, 2]
                    .map(|a| ((p[a] - grid.origin[a]) / grid.spacing * 2.0).round() as i64);
                assert!(seen.insert(k, ()).is_none());
                let lo = k.map(|h| h.div_euclid(2) as usize);
                let hi = k.map(|h| (h + 1).div_euclid(2) as usize);
                assert_ne!(
                    grid.occupied[grid.index(lo[0], lo[1], lo[2])],
                    grid.occupied[grid.index(hi[0], hi[1], hi[2])]
                );
            }
            let mut used = vec![false; ours.vertex_count()];
            for t in ours.triangles() {
                for &v in t {
                    used[v as usize] = true;
                }
            }
            assert!(used.iter().all(|&u| u));
        }
        let empty = VoxelGrid {
            origin: [0.0; 3],
            spacing: 1.0,
            dims: [4, 4, 4],
            occupied: vec![false; 64],
        };
        assert!(polygonize(&empty).is_err());
    }
}
