//! Watertight hull surfaces and oriented point clouds (book §4.3.2).
//!
//! [`polygonize`] turns carved voxels into a closed, 2-manifold,
//! outward-oriented mesh (marching tetrahedra on bit-packed occupancy),
//! [`silhouette_aware_smoothing`] removes the voxel staircase while keeping
//! the surface on the silhouette cones, and [`sample_oriented_points`]
//! draws the oriented points that registration fits to.

use crate::camera::{Camera, cross, norm, scale3, sub};
use crate::carve::{MaskTable, Views, VoxelGrid};
use crate::mask::Mask;
use crate::{Error, Result};
use cagecap_geom::TriMesh;
use cagecap_geom::isa::Isa;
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

/// Pixels per side of a [`MaskTable`] tile.
const TILE: usize = 4;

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
/// one lookup ([`Kernels::decide`]).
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
        let partial_col = w % TILE != 0;
        for ty in 0..th {
            let partial_row = (ty + 1) * TILE > h;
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

/// The offsets, in voxels, at which [`project_to_cones`] brackets the
/// change of the predicate: doubling from 1/16 to 1, then up to 2.
const BRACKETS: [f64; 7] = [0.0625, 0.125, 0.25, 0.5, 1.0, 1.5, 2.0];

/// Views per group in the projection kernels: four `f64` lanes, one AVX2
/// register.
const LANES: usize = 4;

/// `a < b ? a : b` (what `minpd` computes: `b` when either is NaN).
#[inline(always)]
fn min_sel(a: f64, b: f64) -> f64 {
    if a < b { a } else { b }
}

/// `a > b ? a : b` (what `maxpd` computes: `b` when either is NaN).
#[inline(always)]
fn max_sel(a: f64, b: f64) -> f64 {
    if a > b { a } else { b }
}

/// Up to [`LANES`] pinhole views side by side: `p[r][c][l]` is entry
/// `(r, c)` of `P = K·[R | t]` of view `view[l]`, and `size[0][l]`,
/// `size[1][l]` its image width and height. Lanes past `len` repeat lane 0
/// and are never read back.
#[derive(Clone, Copy)]
struct ViewLanes {
    p: [[[f64; LANES]; 4]; 3],
    size: [[f64; LANES]; 2],
    /// Where each lane's mask starts in the words of all masks, and its
    /// words per row (as `f64`: exact integers below 2⁵³).
    base: [f64; LANES],
    per_row: [f64; LANES],
    /// Where each lane's [`TileDistance`] codes start in the codes of all
    /// views, and its tiles per row and per column.
    code_base: [f64; LANES],
    tiles: [[f64; LANES]; 2],
    view: [u32; LANES],
    len: usize,
}

impl ViewLanes {
    /// The pinhole views of `views`, four per group, in view order (views
    /// with distortion project point by point and are left out); `base[v]`
    /// is where view `v`'s mask starts in the words of all masks and
    /// `code_base[v]` where its tile codes start in the codes of all views.
    fn groups(
        views: &Views,
        near: &[TileDistance],
        base: &[usize],
        code_base: &[usize],
    ) -> Vec<ViewLanes> {
        let pinhole: Vec<usize> = (0..views.cams.len())
            .filter(|&v| views.cams[v].distortion.is_none())
            .collect();
        pinhole
            .chunks(LANES)
            .map(|chunk| {
                let mut g = ViewLanes {
                    p: [[[0.0; LANES]; 4]; 3],
                    size: [[0.0; LANES]; 2],
                    base: [0.0; LANES],
                    per_row: [0.0; LANES],
                    code_base: [0.0; LANES],
                    tiles: [[0.0; LANES]; 2],
                    view: [chunk[0] as u32; LANES],
                    len: chunk.len(),
                };
                for l in 0..LANES {
                    let v = chunk[l.min(chunk.len() - 1)];
                    g.view[l] = v as u32;
                    for (r, row) in views.proj[v].iter().enumerate() {
                        for (c, &e) in row.iter().enumerate() {
                            g.p[r][c][l] = e;
                        }
                    }
                    g.size[0][l] = views.cams[v].width as f64;
                    g.size[1][l] = views.cams[v].height as f64;
                    g.base[l] = base[v] as f64;
                    g.per_row[l] = views.bits[v].per_row as f64;
                    g.code_base[l] = code_base[v] as f64;
                    g.tiles[0][l] = near[v].tiles[0] as f64;
                    g.tiles[1][l] = near[v].tiles[1] as f64;
                }
                g
            })
            .collect()
    }
}

/// The lines `h(s) = hp + s·hn` of a vertex's search segment in the
/// homogeneous pixel coordinates of up to [`LANES`] views (`hp[r][l]`,
/// `hn[r][l]`), with those views' image sizes; lanes past `len` are
/// never read back.
#[derive(Clone, Copy)]
struct LineLanes {
    hp: [[f64; LANES]; 3],
    hn: [[f64; LANES]; 3],
    size: [[f64; LANES]; 2],
    base: [f64; LANES],
    per_row: [f64; LANES],
    view: [u32; LANES],
    len: usize,
}

impl LineLanes {
    const EMPTY: LineLanes = LineLanes {
        hp: [[0.0; LANES], [0.0; LANES], [1.0; LANES]],
        hn: [[0.0; LANES]; 3],
        size: [[0.0; LANES]; 2],
        base: [0.0; LANES],
        per_row: [0.0; LANES],
        view: [0; LANES],
        len: 0,
    };
}

/// The lines of one group of views and the pixel rectangles the segment
/// `|s| ≤ reach` spans in them: `rect = [x0, y0, x1, y1]` per lane,
/// clamped to one pixel outside the image (which changes no answer:
/// outside counts as background), and the bit set `ok` of the lanes whose
/// ends both lie in front of the camera with finite projections (the
/// rectangle is unknown elsewhere).
///
/// `hp = P·(p, 1)` and `hn = P·(n, 0)` per lane. With `z > 0` at both
/// ends, `z` stays positive in between and `u(s) = (hp₀ + s·hn₀) / (hp₂ +
/// s·hn₂)` is monotone (a Möbius map), so the rectangle of the two ends'
/// projections, widened by `10⁻⁹·(1 + |u₀| + |u₁|)` for rounding, holds
/// every pixel a sample of the segment looks up.
#[inline(always)]
fn segment_lanes(
    g: &ViewLanes,
    p: [f64; 3],
    n: [f64; 3],
    reach: f64,
) -> (LineLanes, [[f64; LANES]; 4], u32) {
    let mut line = LineLanes {
        size: g.size,
        base: g.base,
        per_row: g.per_row,
        view: g.view,
        len: g.len,
        ..LineLanes::EMPTY
    };
    for r in 0..3 {
        let m = &g.p[r];
        for l in 0..LANES {
            line.hp[r][l] = m[0][l] * p[0] + m[1][l] * p[1] + m[2][l] * p[2] + m[3][l];
            line.hn[r][l] = m[0][l] * n[0] + m[1][l] * n[1] + m[2][l] * n[2];
        }
    }
    let (hp, hn) = (&line.hp, &line.hn);
    let mut rect = [[0.0; LANES]; 4];
    let mut ok = 0u32;
    for l in 0..LANES {
        let (z0, z1) = (hp[2][l] - reach * hn[2][l], hp[2][l] + reach * hn[2][l]);
        let u0 = (hp[0][l] - reach * hn[0][l]) / z0;
        let u1 = (hp[0][l] + reach * hn[0][l]) / z1;
        let w0 = (hp[1][l] - reach * hn[1][l]) / z0;
        let w1 = (hp[1][l] + reach * hn[1][l]) / z1;
        let mu = 1e-9 * (1.0 + u0.abs() + u1.abs());
        let mw = 1e-9 * (1.0 + w0.abs() + w1.abs());
        let (w, h) = (g.size[0][l], g.size[1][l]);
        let edge = |c: f64, hi: f64| min_sel(max_sel((c + 0.5).floor(), -1.0), hi);
        rect[0][l] = edge(min_sel(u0, u1) - mu, w);
        rect[1][l] = edge(min_sel(w0, w1) - mw, h);
        rect[2][l] = edge(max_sel(u0, u1) + mu, w);
        rect[3][l] = edge(max_sel(w0, w1) + mw, h);
        // Finite ends: `x − x` is 0 for finite x and NaN otherwise.
        let finite = (u0 - u0) + (u1 - u1) + (w0 - w0) + (w1 - w1) == 0.0;
        ok |= (((z0 > 0.0) & (z1 > 0.0) & finite) as u32) << l;
    }
    (line, rect, ok)
}

/// The two lane kernels of a projection round, for one instruction set.
/// Integers are exact in `f64` (all below 2⁵³; `⌊x / 2^k⌋` of an integer
/// is exact).
trait Kernels {
    /// `Σ (q_next − p) × (q_prev − p)` over the faces around vertex `v`
    /// (`ring.around(v)`), its unnormalized area-weighted normal, by
    /// [`cross`] and a running sum per coordinate. `pos` holds every
    /// vertex the ring refers to.
    #[inline(always)]
    fn normal(pos: &[Padded], ring: &FaceRing, v: usize) -> [f64; 3] {
        let at = |v: u32| -> [f64; 3] {
            let q = &pos[v as usize];
            [q[0], q[1], q[2]]
        };
        let p = at(v as u32);
        let mut n = [0.0; 3];
        for &[a, b] in ring.around(v) {
            let fnrm = cross(sub(at(a), p), sub(at(b), p));
            for i in 0..3 {
                n[i] += fnrm[i];
            }
        }
        n
    }

    /// [`segment_lanes`]: the lines of one group of views and the pixel
    /// rectangles of the search segment in them.
    fn segment(
        g: &ViewLanes,
        p: [f64; 3],
        n: [f64; 3],
        reach: f64,
    ) -> (LineLanes, [[f64; LANES]; 4], u32);

    /// Where the sample `h(s)` of each lane's line falls, as the index of
    /// its mask word among the words of all masks and the bit in that word
    /// (pixel `(⌊u + ½⌋, ⌊v + ½⌋)`, see [`crate::mask`]), and the bit set
    /// of the lanes whose sample lies in front of the camera and inside the
    /// image (the index and bit are meaningful only there).
    fn sample(g: &LineLanes, s: f64) -> ([f64; LANES], [f64; LANES], u32);

    /// Whether the sample `h(s)` of every lane `< len` lies in front of its
    /// camera, inside its image and on a foreground pixel of its mask
    /// (`words`: the words of all masks, fewer than 2³¹; see
    /// [`Kernels::sample`]).
    #[inline(always)]
    fn all_inside(g: &LineLanes, s: f64, words: &[u64]) -> bool {
        let (word, bit, ok) = Self::sample(g, s);
        let all = (1u32 << g.len) - 1;
        if ok & all != all {
            return false;
        }
        (0..g.len).all(|l| {
            // SAFETY: `ok`: both are exact non-negative integers, the word
            // inside lane l's mask and the bit below 64.
            let (wi, b) = unsafe {
                (
                    word[l].to_int_unchecked::<usize>(),
                    bit[l].to_int_unchecked::<u32>(),
                )
            };
            words[wi] >> b & 1 == 1
        })
    }

    /// What each lane's silhouette shows over the pixel rectangle
    /// `rect = [x0, y0, x1, y1]` of the lanes in `ok`, from its
    /// [`TileDistance`]: the bit sets `(full, empty)` of the lanes found
    /// all foreground and all background (the others are undecided). The
    /// tile `(cx, cy)` around the rectangle's centre (`cx = ⌊(tx0 + tx1) /
    /// 2⌋` of the corner tiles `tx = ⌊x / 4⌋`, the same along y) decides
    /// when it is not mixed and its distance is at least the rectangle's
    /// reach `k = max(tx1 − cx, cx − tx0, ty1 − cy, cy − ty0)` from it.
    /// `codes` holds the codes of all views and three more bytes.
    fn decide(g: &ViewLanes, rect: &[[f64; LANES]; 4], ok: u32, codes: &[u8]) -> (u32, u32);
}

/// [`Kernels`] in plain scalar code.
struct Portable;

impl Kernels for Portable {
    #[inline(always)]
    fn segment(
        g: &ViewLanes,
        p: [f64; 3],
        n: [f64; 3],
        reach: f64,
    ) -> (LineLanes, [[f64; LANES]; 4], u32) {
        segment_lanes(g, p, n, reach)
    }

    #[inline(always)]
    fn sample(g: &LineLanes, s: f64) -> ([f64; LANES], [f64; LANES], u32) {
        let (mut word, mut bit, mut ok) = ([0.0; LANES], [0.0; LANES], 0u32);
        for l in 0..LANES {
            let z = g.hp[2][l] + s * g.hn[2][l];
            let iz = 1.0 / z;
            let u = (g.hp[0][l] + s * g.hn[0][l]) * iz;
            let w = (g.hp[1][l] + s * g.hn[1][l]) * iz;
            let (fx, fy) = ((u + 0.5).floor(), (w + 0.5).floor());
            let inside =
                (z > 0.0) & (fx >= 0.0) & (fx < g.size[0][l]) & (fy >= 0.0) & (fy < g.size[1][l]);
            ok |= (inside as u32) << l;
            let q = (fx * (1.0 / 64.0)).floor();
            word[l] = g.base[l] + (fy * g.per_row[l] + q);
            bit[l] = fx - q * 64.0;
        }
        (word, bit, ok)
    }

    #[inline(always)]
    fn decide(g: &ViewLanes, rect: &[[f64; LANES]; 4], ok: u32, codes: &[u8]) -> (u32, u32) {
        let (mut full, mut empty) = (0u32, 0u32);
        for l in 0..LANES {
            let [tx0, ty0, tx1, ty1] = [0, 1, 2, 3].map(|c| (rect[c][l] * 0.25).floor());
            let cx = ((tx0 + tx1) * 0.5).floor();
            let cy = ((ty0 + ty1) * 0.5).floor();
            let k = max_sel(max_sel(tx1 - cx, cx - tx0), max_sel(ty1 - cy, cy - ty0));
            let (tw, th) = (g.tiles[0][l], g.tiles[1][l]);
            let valid = (cx >= 0.0) & (cy >= 0.0) & (cx < tw) & (cy < th);
            if !valid || ok >> l & 1 == 0 {
                continue;
            }
            // SAFETY: `valid`: an integer index inside lane l's codes.
            let code =
                codes[unsafe { (g.code_base[l] + (cy * tw + cx)).to_int_unchecked::<usize>() }];
            let (class, dist) = (code >> 6, (code & 63) as f64);
            if class != MIXED && dist >= k {
                full |= ((class == FULL) as u32) << l;
                empty |= ((class == EMPTY) as u32) << l;
            }
        }
        (full, empty)
    }
}

/// [`Kernels`] in AVX2, four lanes at once: the same IEEE operations
/// as [`Portable`] in the same order, so the same bits.
#[cfg(target_arch = "x86_64")]
struct Avx2;

#[cfg(target_arch = "x86_64")]
impl Kernels for Avx2 {
    /// Both differences and the cross product per register: `a.yzx·b.zxy −
    /// a.zxy·b.yzx` lane by lane is [`cross`]'s operations.
    #[inline(always)]
    fn normal(pos: &[Padded], ring: &FaceRing, v: usize) -> [f64; 3] {
        #[target_feature(enable = "avx2")]
        fn kernel(pos: &[Padded], ring: &FaceRing, v: usize) -> [f64; 3] {
            use std::arch::x86_64::*;
            let around = ring.around(v);
            debug_assert!(around.iter().flatten().all(|&q| (q as usize) < pos.len()));
            // SAFETY: the ring's vertices are the mesh's (checked by
            // `TriMesh`, and `pos` has one entry per mesh vertex, see
            // `smoothing_for`): every load reads one `[f64; 4]` of `pos`.
            let ld = |q: u32| unsafe { _mm256_loadu_pd(pos.get_unchecked(q as usize).as_ptr()) };
            // SAFETY: the load reads one `[f64; 4]`.
            let p = unsafe { _mm256_loadu_pd(pos[v].as_ptr()) };
            let mut n = _mm256_setzero_pd();
            for &[a, b] in around {
                let (da, db) = (_mm256_sub_pd(ld(a), p), _mm256_sub_pd(ld(b), p));
                // Lanes [1, 2, 0, 3] and [2, 0, 1, 3].
                let yzx = |x: __m256d| _mm256_permute4x64_pd::<0b11_00_10_01>(x);
                let zxy = |x: __m256d| _mm256_permute4x64_pd::<0b11_01_00_10>(x);
                let c = _mm256_sub_pd(
                    _mm256_mul_pd(yzx(da), zxy(db)),
                    _mm256_mul_pd(zxy(da), yzx(db)),
                );
                n = _mm256_add_pd(n, c);
            }
            let mut out = [0.0; 4];
            // SAFETY: the store writes one `[f64; 4]`.
            unsafe { _mm256_storeu_pd(out.as_mut_ptr(), n) };
            [out[0], out[1], out[2]]
        }
        // SAFETY: this kernel is only used after `Isa::detect` found AVX2.
        unsafe { kernel(pos, ring, v) }
    }

    #[inline(always)]
    fn segment(
        g: &ViewLanes,
        p: [f64; 3],
        n: [f64; 3],
        reach: f64,
    ) -> (LineLanes, [[f64; LANES]; 4], u32) {
        #[target_feature(enable = "avx2")]
        fn kernel(
            g: &ViewLanes,
            p: [f64; 3],
            n: [f64; 3],
            reach: f64,
        ) -> (LineLanes, [[f64; LANES]; 4], u32) {
            use std::arch::x86_64::*;
            // SAFETY: every load reads one `[f64; 4]`.
            let ld = |a: &[f64; LANES]| unsafe { _mm256_loadu_pd(a.as_ptr()) };
            let (px, py, pz) = (
                _mm256_set1_pd(p[0]),
                _mm256_set1_pd(p[1]),
                _mm256_set1_pd(p[2]),
            );
            let (nx, ny, nz) = (
                _mm256_set1_pd(n[0]),
                _mm256_set1_pd(n[1]),
                _mm256_set1_pd(n[2]),
            );
            let row = |r: usize| {
                let m = &g.p[r];
                let hp = _mm256_add_pd(
                    _mm256_add_pd(
                        _mm256_add_pd(_mm256_mul_pd(ld(&m[0]), px), _mm256_mul_pd(ld(&m[1]), py)),
                        _mm256_mul_pd(ld(&m[2]), pz),
                    ),
                    ld(&m[3]),
                );
                let hn = _mm256_add_pd(
                    _mm256_add_pd(_mm256_mul_pd(ld(&m[0]), nx), _mm256_mul_pd(ld(&m[1]), ny)),
                    _mm256_mul_pd(ld(&m[2]), nz),
                );
                (hp, hn)
            };
            let (h0, n0) = row(0);
            let (h1, n1) = row(1);
            let (h2, n2) = row(2);
            let mut line = LineLanes {
                size: g.size,
                base: g.base,
                per_row: g.per_row,
                view: g.view,
                len: g.len,
                ..LineLanes::EMPTY
            };
            // SAFETY: each store writes one `[f64; 4]`.
            unsafe {
                for (r, (h, d)) in [(h0, n0), (h1, n1), (h2, n2)].into_iter().enumerate() {
                    _mm256_storeu_pd(line.hp[r].as_mut_ptr(), h);
                    _mm256_storeu_pd(line.hn[r].as_mut_ptr(), d);
                }
            }
            let rv = _mm256_set1_pd(reach);
            let (z0, z1) = (
                _mm256_sub_pd(h2, _mm256_mul_pd(rv, n2)),
                _mm256_add_pd(h2, _mm256_mul_pd(rv, n2)),
            );
            let u0 = _mm256_div_pd(_mm256_sub_pd(h0, _mm256_mul_pd(rv, n0)), z0);
            let u1 = _mm256_div_pd(_mm256_add_pd(h0, _mm256_mul_pd(rv, n0)), z1);
            let w0 = _mm256_div_pd(_mm256_sub_pd(h1, _mm256_mul_pd(rv, n1)), z0);
            let w1 = _mm256_div_pd(_mm256_add_pd(h1, _mm256_mul_pd(rv, n1)), z1);
            let sign = _mm256_set1_pd(-0.0);
            let abs = |x: __m256d| _mm256_andnot_pd(sign, x);
            let (one, tiny) = (_mm256_set1_pd(1.0), _mm256_set1_pd(1e-9));
            let mu = _mm256_mul_pd(tiny, _mm256_add_pd(_mm256_add_pd(one, abs(u0)), abs(u1)));
            let mw = _mm256_mul_pd(tiny, _mm256_add_pd(_mm256_add_pd(one, abs(w0)), abs(w1)));
            let (half, minus) = (_mm256_set1_pd(0.5), _mm256_set1_pd(-1.0));
            let edge = |c: __m256d, hi: __m256d| {
                _mm256_min_pd(
                    _mm256_max_pd(_mm256_floor_pd(_mm256_add_pd(c, half)), minus),
                    hi,
                )
            };
            let (w, h) = (ld(&g.size[0]), ld(&g.size[1]));
            let mut rect = [[0.0; LANES]; 4];
            let corners = [
                edge(_mm256_sub_pd(_mm256_min_pd(u0, u1), mu), w),
                edge(_mm256_sub_pd(_mm256_min_pd(w0, w1), mw), h),
                edge(_mm256_add_pd(_mm256_max_pd(u0, u1), mu), w),
                edge(_mm256_add_pd(_mm256_max_pd(w0, w1), mw), h),
            ];
            // SAFETY: each store writes one `[f64; 4]`.
            unsafe {
                for (r, c) in rect.iter_mut().zip(corners) {
                    _mm256_storeu_pd(r.as_mut_ptr(), c);
                }
            }
            let d = |x: __m256d| _mm256_sub_pd(x, x);
            let finite = _mm256_cmp_pd::<_CMP_EQ_OQ>(
                _mm256_add_pd(_mm256_add_pd(_mm256_add_pd(d(u0), d(u1)), d(w0)), d(w1)),
                _mm256_setzero_pd(),
            );
            let zero = _mm256_setzero_pd();
            let ok = _mm256_and_pd(
                _mm256_and_pd(
                    _mm256_cmp_pd::<_CMP_GT_OQ>(z0, zero),
                    _mm256_cmp_pd::<_CMP_GT_OQ>(z1, zero),
                ),
                finite,
            );
            (line, rect, _mm256_movemask_pd(ok) as u32)
        }
        // SAFETY: this kernel is only used after `Isa::detect` found AVX2.
        unsafe { kernel(g, p, n, reach) }
    }

    #[inline(always)]
    fn sample(g: &LineLanes, s: f64) -> ([f64; LANES], [f64; LANES], u32) {
        #[target_feature(enable = "avx2")]
        fn kernel(g: &LineLanes, s: f64) -> ([f64; LANES], [f64; LANES], u32) {
            use std::arch::x86_64::*;
            let (word, bit, inside) = avx2_sample(g, s);
            let (mut wo, mut bo) = ([0.0; LANES], [0.0; LANES]);
            // SAFETY: each store writes one `[f64; 4]`.
            unsafe {
                _mm256_storeu_pd(wo.as_mut_ptr(), word);
                _mm256_storeu_pd(bo.as_mut_ptr(), bit);
            }
            (wo, bo, _mm256_movemask_pd(inside) as u32)
        }
        // SAFETY: this kernel is only used after `Isa::detect` found AVX2.
        unsafe { kernel(g, s) }
    }

    /// The mask words of the lanes gathered at once (`vpgatherqq` on
    /// 32-bit indices, only lanes `< len` read), shifted by their bits.
    #[inline(always)]
    fn all_inside(g: &LineLanes, s: f64, words: &[u64]) -> bool {
        #[target_feature(enable = "avx2")]
        fn kernel(g: &LineLanes, s: f64, words: &[u64]) -> bool {
            use std::arch::x86_64::*;
            let (word, bit, inside) = avx2_sample(g, s);
            let all = (1u32 << g.len) - 1;
            if _mm256_movemask_pd(inside) as u32 & all != all {
                return false;
            }
            let lanes = _mm256_cmpgt_epi64(
                _mm256_set1_epi64x(g.len as i64),
                _mm256_setr_epi64x(0, 1, 2, 3),
            );
            // SAFETY: the lanes `< len` are inside their images, so their
            // word indices are exact integers inside `words` (fewer than
            // 2³¹ of them: exact as i32); the other lanes are not read.
            let got = unsafe {
                _mm256_mask_i64gather_epi64::<8>(
                    _mm256_setzero_si256(),
                    words.as_ptr() as *const i64,
                    _mm256_cvtepi32_epi64(_mm256_cvttpd_epi32(word)),
                    lanes,
                )
            };
            let shift = _mm256_cvtepi32_epi64(_mm256_cvttpd_epi32(bit));
            let set = _mm256_and_si256(_mm256_srlv_epi64(got, shift), _mm256_set1_epi64x(1));
            let clear = _mm256_cmpeq_epi64(set, _mm256_setzero_si256());
            _mm256_movemask_pd(_mm256_castsi256_pd(clear)) as u32 & all == 0
        }
        // SAFETY: this kernel is only used after `Isa::detect` found AVX2.
        unsafe { kernel(g, s, words) }
    }

    #[inline(always)]
    fn decide(g: &ViewLanes, rect: &[[f64; LANES]; 4], ok: u32, codes: &[u8]) -> (u32, u32) {
        #[target_feature(enable = "avx2")]
        fn kernel(g: &ViewLanes, rect: &[[f64; LANES]; 4], ok: u32, codes: &[u8]) -> (u32, u32) {
            use std::arch::x86_64::*;
            // SAFETY: every load reads one `[f64; 4]`.
            let ld = |a: &[f64; LANES]| unsafe { _mm256_loadu_pd(a.as_ptr()) };
            let quarter = _mm256_set1_pd(0.25);
            let tile = |c: usize| _mm256_floor_pd(_mm256_mul_pd(ld(&rect[c]), quarter));
            let (tx0, ty0, tx1, ty1) = (tile(0), tile(1), tile(2), tile(3));
            let half = _mm256_set1_pd(0.5);
            let cx = _mm256_floor_pd(_mm256_mul_pd(_mm256_add_pd(tx0, tx1), half));
            let cy = _mm256_floor_pd(_mm256_mul_pd(_mm256_add_pd(ty0, ty1), half));
            let k = _mm256_max_pd(
                _mm256_max_pd(_mm256_sub_pd(tx1, cx), _mm256_sub_pd(cx, tx0)),
                _mm256_max_pd(_mm256_sub_pd(ty1, cy), _mm256_sub_pd(cy, ty0)),
            );
            let (tw, th) = (ld(&g.tiles[0]), ld(&g.tiles[1]));
            let zero = _mm256_setzero_pd();
            let valid = _mm256_and_pd(
                _mm256_and_pd(
                    _mm256_cmp_pd::<_CMP_GE_OQ>(cx, zero),
                    _mm256_cmp_pd::<_CMP_GE_OQ>(cy, zero),
                ),
                _mm256_and_pd(
                    _mm256_cmp_pd::<_CMP_LT_OQ>(cx, tw),
                    _mm256_cmp_pd::<_CMP_LT_OQ>(cy, th),
                ),
            );
            // Index 0 (a real code) where not valid.
            let index = _mm256_and_pd(
                valid,
                _mm256_add_pd(ld(&g.code_base), _mm256_add_pd(_mm256_mul_pd(cy, tw), cx)),
            );
            // SAFETY: every index is inside `codes` (0 or a valid lane's
            // code), and the gather reads four bytes from there: `codes`
            // ends with three spare bytes.
            let code = unsafe {
                _mm_and_si128(
                    _mm_i32gather_epi32::<1>(
                        codes.as_ptr() as *const i32,
                        _mm256_cvttpd_epi32(index),
                    ),
                    _mm_set1_epi32(0xFF),
                )
            };
            let class = _mm_srli_epi32::<6>(code);
            let dist = _mm_and_si128(code, _mm_set1_epi32(63));
            let near = _mm_cmpgt_epi32(_mm256_cvttpd_epi32(k), dist);
            let bits = |m: __m128i| _mm_movemask_ps(_mm_castsi128_ps(m)) as u32;
            let decided = ok
                & _mm256_movemask_pd(valid) as u32
                & !bits(near)
                & !bits(_mm_cmpeq_epi32(class, _mm_set1_epi32(MIXED as i32)));
            (
                decided & bits(_mm_cmpeq_epi32(class, _mm_set1_epi32(FULL as i32))),
                decided & bits(_mm_cmpeq_epi32(class, _mm_set1_epi32(EMPTY as i32))),
            )
        }
        // SAFETY: this kernel is only used after `Isa::detect` found AVX2.
        unsafe { kernel(g, rect, ok, codes) }
    }
}

/// [`Kernels::sample`] in AVX2 registers: the word index, the bit and the
/// in-front-and-inside lane mask, the same IEEE operations as
/// [`Portable::sample`].
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
fn avx2_sample(
    g: &LineLanes,
    s: f64,
) -> (
    std::arch::x86_64::__m256d,
    std::arch::x86_64::__m256d,
    std::arch::x86_64::__m256d,
) {
    use std::arch::x86_64::*;
    // SAFETY: every load reads one `[f64; 4]`.
    let ld = |a: &[f64; LANES]| unsafe { _mm256_loadu_pd(a.as_ptr()) };
    let sv = _mm256_set1_pd(s);
    let at = |r: usize| _mm256_add_pd(ld(&g.hp[r]), _mm256_mul_pd(sv, ld(&g.hn[r])));
    let z = at(2);
    let iz = _mm256_div_pd(_mm256_set1_pd(1.0), z);
    let u = _mm256_mul_pd(at(0), iz);
    let w = _mm256_mul_pd(at(1), iz);
    let half = _mm256_set1_pd(0.5);
    let fx = _mm256_floor_pd(_mm256_add_pd(u, half));
    let fy = _mm256_floor_pd(_mm256_add_pd(w, half));
    let zero = _mm256_setzero_pd();
    let inside = _mm256_and_pd(
        _mm256_and_pd(
            _mm256_and_pd(
                _mm256_cmp_pd::<_CMP_GT_OQ>(z, zero),
                _mm256_cmp_pd::<_CMP_GE_OQ>(fx, zero),
            ),
            _mm256_cmp_pd::<_CMP_LT_OQ>(fx, ld(&g.size[0])),
        ),
        _mm256_and_pd(
            _mm256_cmp_pd::<_CMP_GE_OQ>(fy, zero),
            _mm256_cmp_pd::<_CMP_LT_OQ>(fy, ld(&g.size[1])),
        ),
    );
    let q = _mm256_floor_pd(_mm256_mul_pd(fx, _mm256_set1_pd(1.0 / 64.0)));
    let word = _mm256_add_pd(
        ld(&g.base),
        _mm256_add_pd(_mm256_mul_pd(fy, ld(&g.per_row)), q),
    );
    let bit = _mm256_sub_pd(fx, _mm256_mul_pd(q, _mm256_set1_pd(64.0)));
    (word, bit, inside)
}

/// Views per register of the AVX-512 projection: eight `f64` lanes.
const WIDE: usize = 8;

/// Up to [`WIDE`] pinhole views side by side, the entries of
/// [`ViewLanes`] in eight lanes (one AVX-512 register): every view of a
/// rig of at most eight pinhole cameras at once. Lanes past `len` repeat
/// the last view and are masked out.
#[derive(Clone, Copy)]
struct WideViews {
    p: [[[f64; WIDE]; 4]; 3],
    size: [[f64; WIDE]; 2],
    base: [f64; WIDE],
    per_row: [f64; WIDE],
    code_base: [f64; WIDE],
    tiles: [[f64; WIDE]; 2],
    len: usize,
}

impl WideViews {
    /// The views of `groups` in one register, when there are one to
    /// [`WIDE`] of them.
    fn new(groups: &[ViewLanes]) -> Option<WideViews> {
        let lanes: Vec<(&ViewLanes, usize)> = groups
            .iter()
            .flat_map(|g| (0..g.len).map(move |l| (g, l)))
            .collect();
        if lanes.is_empty() || lanes.len() > WIDE {
            return None;
        }
        let mut w = WideViews {
            p: [[[0.0; WIDE]; 4]; 3],
            size: [[0.0; WIDE]; 2],
            base: [0.0; WIDE],
            per_row: [0.0; WIDE],
            code_base: [0.0; WIDE],
            tiles: [[0.0; WIDE]; 2],
            len: lanes.len(),
        };
        for k in 0..WIDE {
            let (g, l) = lanes[k.min(lanes.len() - 1)];
            for r in 0..3 {
                for c in 0..4 {
                    w.p[r][c][k] = g.p[r][c][l];
                }
            }
            for a in 0..2 {
                w.size[a][k] = g.size[a][l];
                w.tiles[a][k] = g.tiles[a][l];
            }
            w.base[k] = g.base[l];
            w.per_row[k] = g.per_row[l];
            w.code_base[k] = g.code_base[l];
        }
        Some(w)
    }
}

/// [`Projection::chunk`] for a rig of at most eight pinhole views
/// ([`WideViews`]) in AVX-512: per vertex, the segment's lines and pixel
/// rectangles in every view at once ([`segment_lanes`]), one gather of
/// their tile codes ([`Kernels::decide`]), and each sample of the search
/// tests every undecided view in one register (one masked gather of mask
/// words), where the four-lane kernels test them four at a time after
/// packing them. The same IEEE operations in the same order per lane as
/// [`Portable`] (no contraction; `vrndscalepd` rounds down like `floor`,
/// `vminpd`/`vmaxpd` pick as [`min_sel`]/[`max_sel`]), the same decisions
/// and the same [`search_along`], so the same bits.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2")]
fn chunk_avx512(
    pr: &Projection,
    wide: &WideViews,
    smoothed: &[Padded],
    first: usize,
    out: &mut [Padded],
) {
    use std::arch::x86_64::*;
    // SAFETY: every load reads one `[f64; 8]`.
    let ld = |a: &[f64; WIDE]| unsafe { _mm512_loadu_pd(a.as_ptr()) };
    let floor = |x: __m512d| _mm512_roundscale_pd::<0x09>(x);
    let abs = |x: __m512d| {
        _mm512_castsi512_pd(_mm512_and_epi64(
            _mm512_castpd_si512(x),
            _mm512_set1_epi64(i64::MAX),
        ))
    };
    let reach = BRACKETS[BRACKETS.len() - 1] * pr.spacing;
    let lanes: __mmask8 = ((1u32 << wide.len) - 1) as __mmask8;
    let zero = _mm512_setzero_pd();
    let half = _mm512_set1_pd(0.5);
    let (w_img, h_img) = (ld(&wide.size[0]), ld(&wide.size[1]));
    let (base, per_row) = (ld(&wide.base), ld(&wide.per_row));
    for (v, out) in (first..).zip(out.iter_mut()) {
        *out = smoothed[v];
        let p = [out[0], out[1], out[2]];
        let n = Avx2::normal(smoothed, pr.ring, v);
        let l = norm(n);
        if l.is_nan() || l <= 0.0 {
            continue;
        }
        let n = scale3(n, 1.0 / l);
        // The lines h(s) = hp + s·hn in every view (`segment_lanes`).
        let (px, py, pz) = (
            _mm512_set1_pd(p[0]),
            _mm512_set1_pd(p[1]),
            _mm512_set1_pd(p[2]),
        );
        let (nx, ny, nz) = (
            _mm512_set1_pd(n[0]),
            _mm512_set1_pd(n[1]),
            _mm512_set1_pd(n[2]),
        );
        let row = |r: usize| {
            let m = &wide.p[r];
            let hp = _mm512_add_pd(
                _mm512_add_pd(
                    _mm512_add_pd(_mm512_mul_pd(ld(&m[0]), px), _mm512_mul_pd(ld(&m[1]), py)),
                    _mm512_mul_pd(ld(&m[2]), pz),
                ),
                ld(&m[3]),
            );
            let hn = _mm512_add_pd(
                _mm512_add_pd(_mm512_mul_pd(ld(&m[0]), nx), _mm512_mul_pd(ld(&m[1]), ny)),
                _mm512_mul_pd(ld(&m[2]), nz),
            );
            (hp, hn)
        };
        let (h0, n0) = row(0);
        let (h1, n1) = row(1);
        let (h2, n2) = row(2);
        let rv = _mm512_set1_pd(reach);
        let (z0, z1) = (
            _mm512_sub_pd(h2, _mm512_mul_pd(rv, n2)),
            _mm512_add_pd(h2, _mm512_mul_pd(rv, n2)),
        );
        let u0 = _mm512_div_pd(_mm512_sub_pd(h0, _mm512_mul_pd(rv, n0)), z0);
        let u1 = _mm512_div_pd(_mm512_add_pd(h0, _mm512_mul_pd(rv, n0)), z1);
        let w0 = _mm512_div_pd(_mm512_sub_pd(h1, _mm512_mul_pd(rv, n1)), z0);
        let w1 = _mm512_div_pd(_mm512_add_pd(h1, _mm512_mul_pd(rv, n1)), z1);
        let (one, tiny) = (_mm512_set1_pd(1.0), _mm512_set1_pd(1e-9));
        let mu = _mm512_mul_pd(tiny, _mm512_add_pd(_mm512_add_pd(one, abs(u0)), abs(u1)));
        let mw = _mm512_mul_pd(tiny, _mm512_add_pd(_mm512_add_pd(one, abs(w0)), abs(w1)));
        let minus = _mm512_set1_pd(-1.0);
        let edge = |c: __m512d, hi: __m512d| {
            _mm512_min_pd(_mm512_max_pd(floor(_mm512_add_pd(c, half)), minus), hi)
        };
        let x0 = edge(_mm512_sub_pd(_mm512_min_pd(u0, u1), mu), w_img);
        let y0 = edge(_mm512_sub_pd(_mm512_min_pd(w0, w1), mw), h_img);
        let x1 = edge(_mm512_add_pd(_mm512_max_pd(u0, u1), mu), w_img);
        let y1 = edge(_mm512_add_pd(_mm512_max_pd(w0, w1), mw), h_img);
        let d = |x: __m512d| _mm512_sub_pd(x, x);
        let finite = _mm512_cmp_pd_mask::<_CMP_EQ_OQ>(
            _mm512_add_pd(_mm512_add_pd(_mm512_add_pd(d(u0), d(u1)), d(w0)), d(w1)),
            zero,
        );
        let ok = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(z0, zero)
            & _mm512_cmp_pd_mask::<_CMP_GT_OQ>(z1, zero)
            & finite;
        // The tile codes around the rectangles' centres (`decide`).
        let quarter = _mm512_set1_pd(0.25);
        let (tx0, ty0, tx1, ty1) = (
            floor(_mm512_mul_pd(x0, quarter)),
            floor(_mm512_mul_pd(y0, quarter)),
            floor(_mm512_mul_pd(x1, quarter)),
            floor(_mm512_mul_pd(y1, quarter)),
        );
        let cx = floor(_mm512_mul_pd(_mm512_add_pd(tx0, tx1), half));
        let cy = floor(_mm512_mul_pd(_mm512_add_pd(ty0, ty1), half));
        let k = _mm512_max_pd(
            _mm512_max_pd(_mm512_sub_pd(tx1, cx), _mm512_sub_pd(cx, tx0)),
            _mm512_max_pd(_mm512_sub_pd(ty1, cy), _mm512_sub_pd(cy, ty0)),
        );
        let (tw, th) = (ld(&wide.tiles[0]), ld(&wide.tiles[1]));
        let valid = _mm512_cmp_pd_mask::<_CMP_GE_OQ>(cx, zero)
            & _mm512_cmp_pd_mask::<_CMP_GE_OQ>(cy, zero)
            & _mm512_cmp_pd_mask::<_CMP_LT_OQ>(cx, tw)
            & _mm512_cmp_pd_mask::<_CMP_LT_OQ>(cy, th);
        // Index 0 (a real code) where not valid.
        let index = _mm512_maskz_mov_pd(
            valid,
            _mm512_add_pd(
                ld(&wide.code_base),
                _mm512_add_pd(_mm512_mul_pd(cy, tw), cx),
            ),
        );
        // SAFETY: every index is inside `codes` (0 or a valid lane's code),
        // and the gather reads four bytes from there: `codes` ends with
        // three spare bytes.
        let code = unsafe {
            _mm256_and_si256(
                _mm256_i32gather_epi32::<1>(
                    pr.codes.as_ptr() as *const i32,
                    _mm512_cvttpd_epi32(index),
                ),
                _mm256_set1_epi32(0xFF),
            )
        };
        let class = _mm256_srli_epi32::<6>(code);
        let dist = _mm256_and_si256(code, _mm256_set1_epi32(63));
        let bits = |m: __m256i| _mm256_movemask_ps(_mm256_castsi256_ps(m)) as u32;
        let near = bits(_mm256_cmpgt_epi32(_mm512_cvttpd_epi32(k), dist));
        let decided = (ok & valid) as u32
            & !near
            & !bits(_mm256_cmpeq_epi32(class, _mm256_set1_epi32(MIXED as i32)));
        let full = decided & bits(_mm256_cmpeq_epi32(class, _mm256_set1_epi32(FULL as i32)));
        let empty = decided & bits(_mm256_cmpeq_epi32(class, _mm256_set1_epi32(EMPTY as i32)));
        let lanes = lanes as u32;
        if empty & lanes != 0 {
            continue;
        }
        let mixed = (lanes & !full) as __mmask8;
        if mixed == 0 {
            continue;
        }
        // The predicate in the undecided views (`Kernels::all_inside`).
        let words = pr.words;
        let inside = |s: f64| -> bool {
            let sv = _mm512_set1_pd(s);
            let z = _mm512_add_pd(h2, _mm512_mul_pd(sv, n2));
            let iz = _mm512_div_pd(one, z);
            let u = _mm512_mul_pd(_mm512_add_pd(h0, _mm512_mul_pd(sv, n0)), iz);
            let w = _mm512_mul_pd(_mm512_add_pd(h1, _mm512_mul_pd(sv, n1)), iz);
            let fx = floor(_mm512_add_pd(u, half));
            let fy = floor(_mm512_add_pd(w, half));
            let seen = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(z, zero)
                & _mm512_cmp_pd_mask::<_CMP_GE_OQ>(fx, zero)
                & _mm512_cmp_pd_mask::<_CMP_LT_OQ>(fx, w_img)
                & _mm512_cmp_pd_mask::<_CMP_GE_OQ>(fy, zero)
                & _mm512_cmp_pd_mask::<_CMP_LT_OQ>(fy, h_img);
            if seen & mixed != mixed {
                return false;
            }
            let q = floor(_mm512_mul_pd(fx, _mm512_set1_pd(1.0 / 64.0)));
            let word = _mm512_add_pd(base, _mm512_add_pd(_mm512_mul_pd(fy, per_row), q));
            let bit = _mm512_sub_pd(fx, _mm512_mul_pd(q, _mm512_set1_pd(64.0)));
            // SAFETY: the lanes of `mixed` are inside their images, so
            // their word indices are exact integers inside `words` (fewer
            // than 2³¹ of them: exact as i32); the other lanes are not read.
            let got = unsafe {
                _mm512_mask_i32gather_epi64::<8>(
                    _mm512_setzero_si512(),
                    mixed,
                    _mm512_cvttpd_epi32(word),
                    words.as_ptr() as *const i64,
                )
            };
            let shifted = _mm512_srlv_epi64(got, _mm512_cvtepi32_epi64(_mm512_cvttpd_epi32(bit)));
            _mm512_test_epi64_mask(shifted, _mm512_set1_epi64(1)) & mixed == mixed
        };
        let [x, y, z] = search_along(inside, p, n, pr.spacing, pr.tol);
        *out = [x, y, z, 0.0];
    }
}

/// A vertex's search lines, reused from vertex to vertex: the pinhole
/// views that can change the predicate along the segment, [`LANES`] per
/// group.
///
/// The groups are kept from vertex to vertex (only `len` is reset): lanes
/// past a group's `len` keep values of an earlier vertex, which no kernel
/// reads back.
struct SearchLines {
    groups: Vec<LineLanes>,
    /// Groups in use, `groups[..len]`.
    len: usize,
}

impl SearchLines {
    fn new() -> SearchLines {
        SearchLines {
            groups: Vec::new(),
            len: 0,
        }
    }

    /// The groups of the current vertex.
    #[inline(always)]
    fn active(&self) -> &[LineLanes] {
        &self.groups[..self.len]
    }

    #[inline(always)]
    fn clear(&mut self) {
        self.len = 0;
    }

    #[inline(always)]
    fn push(&mut self, from: &LineLanes, l: usize) {
        if self.len == 0 || self.groups[self.len - 1].len == LANES {
            if self.len == self.groups.len() {
                self.groups.push(LineLanes::EMPTY);
            }
            self.groups[self.len].len = 0;
            self.len += 1;
        }
        let g = &mut self.groups[self.len - 1];
        let k = g.len;
        for r in 0..3 {
            g.hp[r][k] = from.hp[r][l];
            g.hn[r][k] = from.hn[r][l];
        }
        g.size[0][k] = from.size[0][l];
        g.size[1][k] = from.size[1][l];
        g.base[k] = from.base[l];
        g.per_row[k] = from.per_row[l];
        g.view[k] = from.view[l];
        g.len += 1;
    }
}

/// Moves `p` along `n` (outward) to where the predicate `inside(s)` (the
/// carving predicate at `p + s·n`) changes, within `±2·spacing`: the
/// nearest of the [`BRACKETS`] offsets (in the direction that leaves the
/// state of `p`) where the predicate differs brackets the change with the
/// previous one, and bisection narrows the bracket to `tol`; the result is
/// its midpoint. Returns `p` when no change lies in that range. Every
/// kernel's search is this one function, so only the predicate differs.
#[inline(always)]
fn search_along(
    inside: impl Fn(f64) -> bool,
    p: [f64; 3],
    n: [f64; 3],
    spacing: f64,
    tol: f64,
) -> [f64; 3] {
    let inside0 = inside(0.0);
    let dir = if inside0 { spacing } else { -spacing };
    // Bracket outwards from the vertex, finest first: after a first
    // round the change is usually within a small fraction of a voxel.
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
    let s = 0.5 * (a + b);
    [p[0] + s * n[0], p[1] + s * n[1], p[2] + s * n[2]]
}

/// What one projection round needs besides the positions.
struct Projection<'a> {
    views: &'a Views<'a>,
    groups: &'a [ViewLanes],
    /// The [`TileDistance`] codes of every view, one after the other (see
    /// [`ViewLanes`]), and three spare bytes for [`Kernels::decide`].
    codes: &'a [u8],
    /// Views with distortion, tested point by point.
    distorted: u128,
    /// The words of every mask, one after the other (see [`ViewLanes`]).
    words: &'a [u64],
    ring: &'a FaceRing,
    spacing: f64,
    tol: f64,
    /// Every view in one AVX-512 register, for rigs of at most eight
    /// views, all pinhole.
    wide: Option<WideViews>,
}

impl Projection<'_> {
    /// Collects into `lines` the pinhole views that can change the carving
    /// predicate along the segment `p + s·n`, `|s| ≤ reach` (the views
    /// whose silhouette is full over the segment's projection accept every
    /// point and are left out, decided by one lookup in the tile distance
    /// transform). Returns `false` when no
    /// point of the segment can be inside (some view shows no foreground
    /// anywhere over its projection) or when no view can change the
    /// predicate.
    #[inline(always)]
    fn segment_views<K: Kernels>(
        &self,
        p: [f64; 3],
        n: [f64; 3],
        reach: f64,
        lines: &mut SearchLines,
    ) -> bool {
        lines.clear();
        for g in self.groups {
            let (line, rect, ok) = K::segment(g, p, n, reach);
            let (full, empty) = K::decide(g, &rect, ok, self.codes);
            let lanes = (1u32 << g.len) - 1;
            if empty & lanes != 0 {
                return false;
            }
            let mut mixed = lanes & !full;
            while mixed != 0 {
                lines.push(&line, mixed.trailing_zeros() as usize);
                mixed &= mixed - 1;
            }
        }
        lines.len != 0 || self.distorted != 0
    }

    /// The carving predicate at `p + s·n` in the views of `lines` and the
    /// views with distortion.
    #[inline(always)]
    fn inside<K: Kernels>(&self, lines: &SearchLines, p: [f64; 3], n: [f64; 3], s: f64) -> bool {
        for g in lines.active() {
            if !K::all_inside(g, s, self.words) {
                return false;
            }
        }
        self.distorted == 0
            || self
                .views
                .point_inside([0, 1, 2].map(|a| p[a] + s * n[a]), self.distorted)
    }

    /// [`search_along`] with the carving predicate of `lines`.
    #[inline(always)]
    fn project<K: Kernels>(&self, lines: &SearchLines, p: [f64; 3], n: [f64; 3]) -> [f64; 3] {
        search_along(
            |s| self.inside::<K>(lines, p, n, s),
            p,
            n,
            self.spacing,
            self.tol,
        )
    }

    /// The projection of vertices `first..first + out.len()` of `smoothed`
    /// into `out`, along their area-weighted normals.
    #[inline(always)]
    fn chunk<K: Kernels>(
        &self,
        smoothed: &[Padded],
        first: usize,
        out: &mut [Padded],
        lines: &mut SearchLines,
    ) {
        let reach = BRACKETS[BRACKETS.len() - 1] * self.spacing;
        for (v, out) in (first..).zip(out.iter_mut()) {
            *out = smoothed[v];
            let p = [out[0], out[1], out[2]];
            let n = K::normal(smoothed, self.ring, v);
            let l = norm(n);
            if l > 0.0 {
                let n = scale3(n, 1.0 / l);
                if self.segment_views::<K>(p, n, reach, lines) {
                    let [x, y, z] = self.project::<K>(lines, p, n);
                    *out = [x, y, z, 0.0];
                }
            }
        }
    }

    /// [`Projection::chunk`] compiled for the instruction set `isa`: the
    /// same IEEE operations in the same order (no contraction), so every
    /// instruction set gives the same bits.
    fn chunk_for(
        &self,
        isa: Isa,
        smoothed: &[Padded],
        first: usize,
        out: &mut [Padded],
        lines: &mut SearchLines,
    ) {
        match isa {
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 if self.wide.is_some() => {
                let wide = self.wide.as_ref().expect("wide views");
                // SAFETY: `Isa::Avx512` is only chosen when the CPU has
                // AVX-512F and AVX2 (`Isa::detect`).
                unsafe { chunk_avx512(self, wide, smoothed, first, out) }
            }
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 | Isa::Avx512 => {
                #[target_feature(enable = "avx2")]
                fn avx2(
                    pr: &Projection,
                    smoothed: &[Padded],
                    first: usize,
                    out: &mut [Padded],
                    lines: &mut SearchLines,
                ) {
                    pr.chunk::<Avx2>(smoothed, first, out, lines)
                }
                // SAFETY: `Isa::Avx2` and `Isa::Avx512` are only chosen
                // when the CPU has AVX2 (`Isa::detect`).
                unsafe { avx2(self, smoothed, first, out, lines) }
            }
            Isa::Portable => self.chunk::<Portable>(smoothed, first, out, lines),
        }
    }

    /// One projection round: every vertex of `smoothed` moved along its
    /// normal onto the cones, into `pos`. Deterministic for any thread
    /// count (each vertex depends only on `smoothed`).
    fn round(&self, isa: Isa, smoothed: &[Padded], pos: &mut [Padded]) {
        pos.par_chunks_mut(CHUNK)
            .enumerate()
            .for_each_init(SearchLines::new, |lines, (c, out)| {
                self.chunk_for(isa, smoothed, c * CHUNK, out, lines)
            });
    }
}

/// A vertex position padded to four `f64` (the last one 0), one AVX2
/// register, so the smoothing reads a neighbour with one load.
type Padded = [f64; 4];

/// Vertices per parallel task of [`umbrella`] and [`Projection::round`].
const CHUNK: usize = 2048;

/// One umbrella step `out = p + λ·(mean of the one-ring − p)`, the mean
/// over the two other corners of every face around the vertex (each
/// neighbour counts once per face it shares with the vertex, twice on a
/// closed 2-manifold: the plain mean), `m += q_next + q_prev` face by face
/// then `p + λ·(m·k − p)` with `k = 1 / (2·faces)`, per coordinate, in
/// AVX2 where the CPU has it (the same IEEE operations in the same order:
/// the same bits). Kept out of line (one parallel pass over chunks of
/// [`CHUNK`] vertices), so profiles show the smoothing's stages apart.
#[inline(never)]
fn umbrella(isa: Isa, pos: &[Padded], out: &mut [Padded], ring: &FaceRing, lambda: f64) {
    out.par_chunks_mut(CHUNK)
        .enumerate()
        .for_each(|(c, out)| match isa {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `Isa::Avx2` and `Isa::Avx512` are only chosen when
            // the CPU has AVX2.
            Isa::Avx2 | Isa::Avx512 => unsafe { umbrella_avx2(pos, c * CHUNK, out, ring, lambda) },
            Isa::Portable => umbrella_portable(pos, c * CHUNK, out, ring, lambda),
        });
}

/// [`umbrella`] of vertices `first..first + out.len()`, scalar.
fn umbrella_portable(
    pos: &[Padded],
    first: usize,
    out: &mut [Padded],
    ring: &FaceRing,
    lambda: f64,
) {
    for (v, out) in (first..).zip(out.iter_mut()) {
        let around = ring.around(v);
        let p = pos[v];
        if around.is_empty() {
            *out = p;
            continue;
        }
        let mut m = [0.0; 4];
        for &[a, b] in around {
            let (qa, qb) = (&pos[a as usize], &pos[b as usize]);
            for c in 0..4 {
                m[c] += qa[c] + qb[c];
            }
        }
        let k = 1.0 / (2 * around.len()) as f64;
        *out = std::array::from_fn(|c| p[c] + lambda * (m[c] * k - p[c]));
    }
}

/// [`umbrella_portable`] in AVX2, one position per register.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn umbrella_avx2(pos: &[Padded], first: usize, out: &mut [Padded], ring: &FaceRing, lambda: f64) {
    use std::arch::x86_64::*;
    debug_assert!(
        ring.corners
            .iter()
            .flatten()
            .all(|&q| (q as usize) < pos.len())
    );
    // SAFETY: the ring's vertices are the mesh's (checked by `TriMesh`),
    // and `pos` has one entry per mesh vertex (`smoothing_for`): every
    // load reads one `[f64; 4]` of `pos`.
    let ld = |v: u32| unsafe { _mm256_loadu_pd(pos.get_unchecked(v as usize).as_ptr()) };
    let lam = _mm256_set1_pd(lambda);
    for (v, out) in (first..).zip(out.iter_mut()) {
        let around = ring.around(v);
        if around.is_empty() {
            *out = pos[v];
            continue;
        }
        let mut m = _mm256_setzero_pd();
        for &[a, b] in around {
            m = _mm256_add_pd(m, _mm256_add_pd(ld(a), ld(b)));
        }
        let k = _mm256_set1_pd(1.0 / (2 * around.len()) as f64);
        // SAFETY: the load reads one `[f64; 4]`.
        let p = unsafe { _mm256_loadu_pd(pos[v].as_ptr()) };
        let r = _mm256_add_pd(p, _mm256_mul_pd(lam, _mm256_sub_pd(_mm256_mul_pd(m, k), p)));
        // SAFETY: the store writes one `[f64; 4]`.
        unsafe { _mm256_storeu_pd(out.as_mut_ptr(), r) };
    }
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
/// this is the plain umbrella operator. Along each normal, the search
/// segment (`±2·spacing`) is projected into every pinhole view at once,
/// four views per AVX2 register where the CPU has it: views whose
/// silhouette is full over the segment's pixel rectangle are skipped, one
/// that is empty over it leaves the vertex where it is (one lookup each in
/// a distance transform of the mask tiles), and the samples of the
/// bracketing and bisection are tested in the remaining views only, four
/// at a time. This leaves the result exactly that of testing every view,
/// and the portable and AVX2 kernels give the same bits.
pub fn silhouette_aware_smoothing(
    mesh: &TriMesh,
    cameras: &[Camera],
    masks: &[Mask],
    spacing: f64,
    options: &SmoothingOptions,
) -> Result<TriMesh> {
    smoothing_for(Isa::detect(), mesh, cameras, masks, spacing, options)
}

/// [`silhouette_aware_smoothing`] with the projection kernels of `isa`.
fn smoothing_for(
    isa: Isa,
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
    // The face rings (one serial pass) are built while the other threads
    // pack the masks and their tile distances.
    let tris = mesh.triangles();
    let (ring, views) = rayon::join(
        || FaceRing::new(mesh.vertex_count(), tris),
        || {
            Views::for_points(cameras, masks).map(|views| {
                let near: Vec<TileDistance> =
                    views.tables.par_iter().map(TileDistance::new).collect();
                (views, near)
            })
        },
    );
    let (views, near) = views?;
    let mut pos: Vec<Padded> = mesh
        .positions()
        .par_iter()
        .map(|&[x, y, z]| [x, y, z, 0.0])
        .collect();
    let lambda = options.lambda;
    let tol = spacing * 0.5f64.powi(options.bisection_steps.min(60) as i32);
    let mut base = Vec::with_capacity(views.bits.len());
    let mut words = Vec::new();
    for b in &views.bits {
        base.push(words.len());
        words.extend_from_slice(&b.words);
    }
    let mut code_base = Vec::with_capacity(near.len());
    let mut codes = Vec::new();
    for t in &near {
        code_base.push(codes.len());
        codes.extend_from_slice(&t.code);
    }
    codes.extend_from_slice(&[0; 3]);
    // The AVX2 gathers take 32-bit indices.
    let isa = if codes.len() > i32::MAX as usize || words.len() > i32::MAX as usize {
        Isa::Portable
    } else {
        isa
    };
    let groups = ViewLanes::groups(&views, &near, &base, &code_base);
    let distorted = (0..cameras.len())
        .filter(|&v| cameras[v].distortion.is_some())
        .fold(0u128, |m, v| m | 1 << v);
    let projection = Projection {
        views: &views,
        groups: &groups,
        codes: &codes,
        distorted,
        words: &words,
        ring: &ring,
        spacing,
        tol,
        wide: if distorted == 0 {
            WideViews::new(&groups)
        } else {
            None
        },
    };
    let mut smoothed = vec![[0.0; 4]; pos.len()];
    for _ in 0..options.iterations {
        umbrella(isa, &pos, &mut smoothed, &ring, lambda);
        for _ in 1..options.laplacian_steps {
            umbrella(isa, &smoothed, &mut pos, &ring, lambda);
            std::mem::swap(&mut pos, &mut smoothed);
        }
        projection.round(isa, &smoothed, &mut pos);
    }
    // Same connectivity as the input (already checked): the new positions
    // are written over the copy's (no third buffer) and checked finite.
    let mut out = mesh.clone();
    out.positions_mut()
        .par_iter_mut()
        .zip(&pos)
        .for_each(|(o, &[x, y, z, _])| *o = [x, y, z]);
    if let Some(v) = out
        .positions()
        .par_iter()
        .position_first(|p| !p.iter().all(|c| c.is_finite()))
    {
        return Err(Error::Invalid(format!(
            "smoothing moved vertex {v} to a non-finite position {:?}",
            out.positions()[v]
        )));
    }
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
    use crate::mask::pixel_of;
    use std::collections::HashMap;

    fn decide(
        isa: Isa,
        g: &ViewLanes,
        rect: &[[f64; LANES]; 4],
        ok: u32,
        codes: &[u8],
    ) -> (u32, u32) {
        match isa {
            Isa::Portable => Portable::decide(g, rect, ok, codes),
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 | Isa::Avx512 => Avx2::decide(g, rect, ok, codes),
        }
    }

    fn sample(isa: Isa, g: &LineLanes, s: f64) -> ([f64; LANES], [f64; LANES], u32) {
        match isa {
            Isa::Portable => Portable::sample(g, s),
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 | Isa::Avx512 => Avx2::sample(g, s),
        }
    }

    #[test]
    fn tile_distance_decides_only_what_the_pixels_say() {
        // Blobs and noise on an image whose size is not a multiple of 4.
        let (w, h) = (61u32, 47u32);
        let mut m = Mask::new(w, h);
        let mut rng = cagecap_testkit::Lcg::new(99);
        for y in 0..h {
            for x in 0..w {
                let s = rng.next_u64();
                let (dx, dy) = (x as f64 - 25.0, y as f64 - 22.0);
                let blob = dx * dx + dy * dy < 300.0 || (x > 48 && y < 10);
                m.set(x, y, blob != ((s >> 33) % 97 == 0));
            }
        }
        let near = TileDistance::new(&MaskTable::new(&m));
        // The codes after another view's 5 codes, as in a projection.
        let mut codes = vec![0u8; 5];
        codes.extend_from_slice(&near.code);
        codes.extend_from_slice(&[0; 3]);
        let g = ViewLanes {
            p: [[[0.0; LANES]; 4]; 3],
            size: [[w as f64; LANES], [h as f64; LANES]],
            base: [0.0; LANES],
            per_row: [0.0; LANES],
            code_base: [5.0; LANES],
            tiles: [[near.tiles[0] as f64; LANES], [near.tiles[1] as f64; LANES]],
            view: [0; LANES],
            len: LANES,
        };
        let truth = |[x0, y0, x1, y1]: [i64; 4]| {
            let mut n = 0;
            for y in y0..=y1 {
                for x in x0..=x1 {
                    n += m.get(x, y) as i64;
                }
            }
            (n == (x1 - x0 + 1) * (y1 - y0 + 1), n == 0)
        };
        let (mut decided, mut mixed) = (0, 0);
        let mut rects = Vec::new();
        for y0 in -6..h as i64 + 2 {
            for x0 in -6..w as i64 + 2 {
                for (dx, dy) in [(0, 0), (2, 1), (5, 5), (11, 3), (17, 13)] {
                    rects.push([x0, y0, x0 + dx, y0 + dy]);
                }
            }
        }
        for (c, batch) in rects.chunks_exact(LANES).enumerate() {
            let mut rect = [[0.0; LANES]; 4];
            for (l, r) in batch.iter().enumerate() {
                for k in 0..4 {
                    rect[k][l] = r[k] as f64;
                }
            }
            // Lanes left out by `ok` are never decided.
            let ok = if c % 7 == 3 { 0b1011 } else { 0b1111 };
            let expect = decide(Isa::Portable, &g, &rect, ok, &codes);
            for isa in Isa::available() {
                assert_eq!(decide(isa, &g, &rect, ok, &codes), expect, "{isa:?}");
            }
            let (full, empty) = expect;
            assert_eq!((full | empty) & !ok, 0);
            assert_eq!(full & empty, 0);
            for (l, &r) in batch.iter().enumerate() {
                let (all, none) = truth(r);
                if full >> l & 1 == 1 {
                    assert!(all, "{r:?} called full");
                } else if empty >> l & 1 == 1 {
                    assert!(none, "{r:?} called empty");
                } else {
                    mixed += 1;
                    continue;
                }
                decided += 1;
            }
        }
        assert!(decided > 1000 && mixed > 100, "{decided} {mixed}");
    }

    #[test]
    fn sample_kernels_agree_on_every_lane() {
        let mut rng = cagecap_testkit::Lcg::new(3);
        let mut next = || rng.unit();
        for _ in 0..20_000 {
            let mut g = LineLanes::EMPTY;
            g.len = LANES;
            for l in 0..LANES {
                let z = 4.0 * next() - 0.5;
                g.hp[2][l] = z;
                g.hp[0][l] = (70.0 * next() - 5.0) * z;
                g.hp[1][l] = (50.0 * next() - 5.0) * z;
                for r in 0..3 {
                    g.hn[r][l] = 20.0 * next() - 10.0;
                }
                g.size[0][l] = 61.0;
                g.size[1][l] = 47.0;
                g.per_row[l] = 1.0;
                g.base[l] = 47.0 * l as f64;
            }
            let t = 2.0 * next() - 1.0;
            let (word, bit, ok) = sample(Isa::Portable, &g, t);
            for isa in Isa::available() {
                let (w2, b2, ok2) = sample(isa, &g, t);
                assert_eq!(ok2, ok, "{isa:?}");
                for l in (0..LANES).filter(|l| ok >> l & 1 == 1) {
                    assert_eq!((w2[l], b2[l]), (word[l], bit[l]), "{isa:?}");
                }
            }
            // The pixel of `pixel_of`, as word and bit.
            for l in 0..LANES {
                let z = g.hp[2][l] + t * g.hn[2][l];
                let iz = 1.0 / z;
                let x = pixel_of((g.hp[0][l] + t * g.hn[0][l]) * iz);
                let y = pixel_of((g.hp[1][l] + t * g.hn[1][l]) * iz);
                let inside = z > 0.0 && (0..61).contains(&x) && (0..47).contains(&y);
                assert_eq!(ok >> l & 1 == 1, inside);
                if inside {
                    assert_eq!(word[l], (47 * l as i64 + y) as f64);
                    assert_eq!(bit[l], x as f64);
                }
            }
        }
    }

    #[test]
    fn smoothing_gives_the_same_bits_on_every_instruction_set() {
        use crate::{carve, render_silhouette};
        use cagecap_geom::isosurface::{ScalarGrid, extract_isosurface};
        // A torus seen by five pinhole cameras and one with distortion.
        let field = ScalarGrid::from_fn([-1.6, -0.7, -1.6], 0.05, [65, 29, 65], |p| {
            let q = (p[0] * p[0] + p[2] * p[2]).sqrt() - 1.0;
            q * q + p[1] * p[1] - 0.16
        });
        let torus = extract_isosurface(&field, 0.0).unwrap();
        let mut cams: Vec<Camera> = (0..6)
            .map(|i| {
                let a = i as f64 * 1.1;
                let eye = [5.0 * a.cos(), 2.0 + 0.5 * (i % 2) as f64, 5.0 * a.sin()];
                Camera::look_at(
                    &format!("c{i}"),
                    160,
                    120,
                    150.0,
                    eye,
                    [0.0; 3],
                    [0.0, 1.0, 0.0],
                )
                .unwrap()
            })
            .collect();
        cams[4].distortion = Some([-0.05, 0.01, 0.001, -0.001, 0.0]);
        let masks: Vec<Mask> = cams.iter().map(|c| render_silhouette(&torus, c)).collect();
        let grid = carve(&cams, &masks, 48, None).unwrap();
        let raw = polygonize(&grid).unwrap();
        let opts = SmoothingOptions::default();
        let expect =
            smoothing_for(Isa::Portable, &raw, &cams, &masks, grid.spacing, &opts).unwrap();
        let moved = raw
            .positions()
            .iter()
            .zip(expect.positions())
            .filter(|(a, b)| a != b)
            .count();
        assert!(moved > raw.vertex_count() / 2, "{moved}");
        for isa in Isa::available() {
            let got = smoothing_for(isa, &raw, &cams, &masks, grid.spacing, &opts).unwrap();
            let same = got
                .positions()
                .iter()
                .zip(expect.positions())
                .all(|(a, b)| a.map(f64::to_bits) == b.map(f64::to_bits));
            assert!(same, "{isa:?}");
        }
    }

    #[test]
    fn pinhole_rigs_give_the_same_bits_on_every_instruction_set() {
        use crate::{carve, render_silhouette};
        use cagecap_geom::isosurface::{ScalarGrid, extract_isosurface};
        // A torus fused with a wavy ball, seen by rigs of pinhole cameras
        // only: those of up to eight views take the eight-lane AVX-512
        // kernel (`chunk_avx512`), with masked lanes below eight views.
        let field = ScalarGrid::from_fn([-1.6, -1.6, -1.6], 0.05, [65, 65, 65], |p| {
            let q = (p[0] * p[0] + p[2] * p[2]).sqrt() - 0.9;
            (q * q + p[1] * p[1] - 0.12).min(
                (p[0] - 0.3).powi(2) + (p[1] - 0.2).powi(2) + p[2] * p[2] - 0.35
                    + 0.1 * (5.0 * p[0]).sin(),
            )
        });
        let blob = extract_isosurface(&field, 0.0).unwrap();
        let all: Vec<Camera> = (0..9)
            .map(|i| {
                let a = i as f64 * 0.8;
                let eye = [5.0 * a.cos(), 2.0 - 0.7 * (i % 3) as f64, 5.0 * a.sin()];
                Camera::look_at(
                    &format!("c{i}"),
                    200,
                    150,
                    180.0,
                    eye,
                    [0.0; 3],
                    [0.0, 1.0, 0.0],
                )
                .unwrap()
            })
            .collect();
        for (views, res) in [(3, 40), (7, 56), (8, 40), (9, 40)] {
            let cams = &all[..views];
            let masks: Vec<Mask> = cams.iter().map(|c| render_silhouette(&blob, c)).collect();
            let grid = carve(cams, &masks, res, None).unwrap();
            let raw = polygonize(&grid).unwrap();
            for opts in [
                SmoothingOptions::default(),
                SmoothingOptions {
                    iterations: 3,
                    bisection_steps: 8,
                    ..SmoothingOptions::default()
                },
            ] {
                let run =
                    |isa| smoothing_for(isa, &raw, cams, &masks, grid.spacing, &opts).unwrap();
                let expect = run(Isa::Portable);
                let moved = raw
                    .positions()
                    .iter()
                    .zip(expect.positions())
                    .filter(|(a, b)| a != b)
                    .count();
                assert!(moved > raw.vertex_count() / 2, "{moved}");
                for isa in Isa::available() {
                    let same = run(isa)
                        .positions()
                        .iter()
                        .zip(expect.positions())
                        .all(|(a, b)| a.map(f64::to_bits) == b.map(f64::to_bits));
                    assert!(same, "{isa:?}, {views} views at {res}³");
                }
            }
        }
    }

    #[test]
    fn polygonize_gives_watertight_midpoint_surfaces() {
        use cagecap_geom::topology::Topology;
        let mut rng = cagecap_testkit::Lcg::new(7);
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
                        let s = rng.next_u64();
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
