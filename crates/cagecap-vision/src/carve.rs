//! Visual hulls by voxel carving (book §4.3.2; Laurentini, "The visual hull
//! concept for silhouette-based image understanding", PAMI 1994; Szeliski,
//! "Rapid octree construction from image sequences", CVGIP 1993).
//!
//! A voxel survives when its centre projects inside every silhouette (the
//! pixel whose centre is nearest, [`crate::camera`]; outside the image
//! counts as background). Carving is coarse-to-fine, octree-style: a block
//! of voxels is decided at once from the rectangle bounding its centres'
//! projections, using a summed-area table of each mask (Crow, SIGGRAPH
//! 1984) — no foreground pixel in the rectangle in some view: the whole
//! block is empty; only foreground in every view: the whole block is full;
//! otherwise its eight children are examined, and views where the block was
//! already full are not looked at again.

use crate::camera::Camera;
use crate::mask::{Mask, pixel_of};
use crate::{Error, Result};
use rayon::prelude::*;

/// Carved occupancy on a regular grid of cubic voxels.
///
/// Voxel `(i, j, k)` is centred at `origin + spacing·(i, j, k)`; its flag is
/// `occupied[i + dims[0]·(j + dims[1]·k)]` (x fastest). The outermost layer
/// of voxels is always empty, so the surface extracted from it is closed.
#[derive(Debug, Clone, PartialEq)]
pub struct VoxelGrid {
    pub origin: [f64; 3],
    pub spacing: f64,
    pub dims: [usize; 3],
    pub occupied: Vec<bool>,
}

impl VoxelGrid {
    /// Linear index of voxel `(i, j, k)`.
    #[inline]
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.dims[0] * (j + self.dims[1] * k)
    }

    /// Centre of voxel `(i, j, k)`.
    #[inline]
    pub fn centre(&self, i: usize, j: usize, k: usize) -> [f64; 3] {
        [
            self.origin[0] + self.spacing * i as f64,
            self.origin[1] + self.spacing * j as f64,
            self.origin[2] + self.spacing * k as f64,
        ]
    }

    /// Number of occupied voxels.
    pub fn count(&self) -> usize {
        self.occupied.iter().filter(|&&o| o).count()
    }

    /// Whether `p` lies in the hull (the union of the occupied voxels'
    /// cubic cells) or within Euclidean distance `radius · spacing` of it.
    pub fn occupied_near(&self, p: [f64; 3], radius: f64) -> bool {
        let reach = radius + 0.5;
        let mut lo = [0usize; 3];
        let mut hi = [0usize; 3];
        let mut g = [0.0; 3];
        for a in 0..3 {
            g[a] = (p[a] - self.origin[a]) / self.spacing;
            let l = (g[a] - reach).ceil();
            let h = (g[a] + reach).floor();
            if !(h >= 0.0 && l <= (self.dims[a] - 1) as f64) {
                return false;
            }
            lo[a] = l.max(0.0) as usize;
            hi[a] = h.min((self.dims[a] - 1) as f64) as usize;
        }
        for k in lo[2]..=hi[2] {
            for j in lo[1]..=hi[1] {
                for i in lo[0]..=hi[0] {
                    if self.occupied[self.index(i, j, k)] {
                        // Distance (in voxels) from p to the cell [c − ½, c + ½]³.
                        let d2: f64 = [i, j, k]
                            .iter()
                            .zip(&g)
                            .map(|(&c, &x)| ((x - c as f64).abs() - 0.5).max(0.0).powi(2))
                            .sum();
                        if d2 <= radius * radius {
                            return true;
                        }
                    }
                }
            }
        }
        false
    }
}

/// Pixels per side of the square tiles of a [`MaskTable`].
const TILE: usize = 4;

/// What a mask shows inside a pixel rectangle, as far as a [`MaskTable`]
/// can tell in O(1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Coverage {
    /// No foreground pixel.
    Empty,
    /// Only foreground pixels, and the rectangle lies inside the image.
    Full,
    /// Possibly both (the table is conservative at tile granularity).
    Mixed,
}

/// Summed-area tables (Crow, SIGGRAPH 1984) over the 4×4-pixel tiles of a
/// mask, counting the tiles that hold any foreground and those that are all
/// foreground. A pixel rectangle is then decided all-out / all-in / mixed in
/// four lookups each, conservatively: the tiles it touches must all agree.
/// Built from the mask packed one bit per pixel ([`BitMask`]), sixteen
/// tiles of a row of tiles per 64-bit word.
#[derive(Debug, Clone)]
pub struct MaskTable {
    width: usize,
    height: usize,
    /// Tiles per row and per column.
    tiles: [usize; 2],
    /// `(tiles[0]+1)·(tiles[1]+1)` prefix sums of tiles with some foreground.
    any: Vec<u32>,
    /// The same for tiles whose in-image pixels are all foreground.
    full: Vec<u32>,
    /// Whether some tile has foreground.
    foreground: bool,
    /// Per tile, row-major: bit 0 = some foreground, bit 1 = all foreground.
    pub(crate) flags: Vec<u8>,
}

impl MaskTable {
    /// Builds the tables: `S(x, y) = Σ_{x'<x, y'<y} tile(x', y')`.
    pub fn new(mask: &Mask) -> MaskTable {
        MaskTable::from_bits(&BitMask::new(mask))
    }

    /// [`MaskTable::new`] from the packed mask: per row of tiles, the OR and
    /// the AND of its (up to) four pixel rows, word by word, then one nibble
    /// per tile (pixels beyond the right edge count as foreground for "all"),
    /// reduced word-wide: bit 0 of nibble `n` of `or | or >> 1 | or >> 2 |
    /// or >> 3` says tile `n` has some foreground, the same with `&` over
    /// `and` that it is all foreground. Both tables come from one pass.
    pub(crate) fn from_bits(bits: &BitMask) -> MaskTable {
        MaskTable::from_bits_with(bits, true)
    }

    /// [`MaskTable::from_bits`], with the summed-area tables only when
    /// `sums` (without them only the tile flags are kept, for the
    /// smoothing's tile distances, and [`MaskTable::coverage`] must not be
    /// called: two prefix passes and 2 × 4 bytes per tile saved).
    pub(crate) fn from_bits_with(bits: &BitMask, sums: bool) -> MaskTable {
        let (w, h) = (bits.width, bits.height);
        let (tw, th) = (w.div_ceil(TILE), h.div_ceil(TILE));
        let pr = bits.per_row;
        // Bits of the last word of a row that lie beyond the image.
        let pad = if w % 64 == 0 { 0 } else { u64::MAX << (w % 64) };
        const LOW: u64 = 0x1111_1111_1111_1111;
        let mut flags = vec![0u8; tw * th];
        flags
            .par_chunks_mut(tw.max(1))
            .enumerate()
            .for_each(|(ty, out)| {
                let rows = &bits.words[ty * TILE * pr..((ty + 1) * TILE).min(h) * pr];
                for (q, out) in out.chunks_mut(16).enumerate() {
                    let (mut or, mut and) = (0u64, u64::MAX);
                    for word in rows.iter().skip(q).step_by(pr) {
                        or |= word;
                        and &= word;
                    }
                    if q + 1 == pr {
                        and |= pad;
                    }
                    let any = (or | or >> 1 | or >> 2 | or >> 3) & LOW;
                    let all = and & and >> 1 & and >> 2 & and >> 3 & LOW;
                    let code = any | all << 1;
                    for (n, f) in out.iter_mut().enumerate() {
                        *f = (code >> (4 * n)) as u8 & 3;
                    }
                }
            });
        let foreground = flags.iter().any(|&f| f & 1 != 0);
        if !sums {
            return MaskTable {
                width: w,
                height: h,
                tiles: [tw, th],
                any: Vec::new(),
                full: Vec::new(),
                foreground,
                flags,
            };
        }
        let stride = tw + 1;
        let mut any = vec![0u32; stride * (th + 1)];
        let mut full = vec![0u32; stride * (th + 1)];
        for ty in 0..th {
            let (a_prev, a_cur) = any[ty * stride..(ty + 2) * stride].split_at_mut(stride);
            let (f_prev, f_cur) = full[ty * stride..(ty + 2) * stride].split_at_mut(stride);
            let (mut ra, mut rf) = (0u32, 0u32);
            for (tx, &f) in flags[ty * tw..(ty + 1) * tw].iter().enumerate() {
                ra += (f & 1) as u32;
                rf += (f >> 1) as u32;
                a_cur[tx + 1] = a_prev[tx + 1] + ra;
                f_cur[tx + 1] = f_prev[tx + 1] + rf;
            }
        }
        MaskTable {
            width: w,
            height: h,
            tiles: [tw, th],
            any,
            full,
            foreground,
            flags,
        }
    }

    /// Image size in pixels.
    pub(crate) fn size(&self) -> [usize; 2] {
        [self.width, self.height]
    }

    /// Tiles per row and per column.
    pub(crate) fn tiles(&self) -> [usize; 2] {
        self.tiles
    }

    /// Whether the mask has any foreground pixel.
    pub fn has_foreground(&self) -> bool {
        self.foreground
    }

    /// What columns `x0..=x1`, rows `y0..=y1` show (outside the image is
    /// background). Every public constructor builds the sums this reads.
    #[inline]
    pub fn coverage(&self, x0: i64, y0: i64, x1: i64, y1: i64) -> Coverage {
        let cx0 = x0.max(0);
        let cy0 = y0.max(0);
        let cx1 = x1.min(self.width as i64 - 1);
        let cy1 = y1.min(self.height as i64 - 1);
        if cx1 < cx0 || cy1 < cy0 {
            return Coverage::Empty;
        }
        let t = TILE as i64;
        let (tx0, ty0) = ((cx0 / t) as usize, (cy0 / t) as usize);
        let (tx1, ty1) = ((cx1 / t) as usize + 1, (cy1 / t) as usize + 1);
        let stride = self.tiles[0] + 1;
        let sum = |s: &[u32]| {
            (s[ty1 * stride + tx1] + s[ty0 * stride + tx0])
                - (s[ty0 * stride + tx1] + s[ty1 * stride + tx0])
        };
        if sum(&self.any) == 0 {
            return Coverage::Empty;
        }
        let inside = x0 >= 0 && y0 >= 0 && x1 < self.width as i64 && y1 < self.height as i64;
        if inside && sum(&self.full) as usize == (tx1 - tx0) * (ty1 - ty0) {
            Coverage::Full
        } else {
            Coverage::Mixed
        }
    }
}

/// What a block's test found.
enum Class {
    Empty,
    Full,
    /// Undecided in the views of this bit set.
    Mixed(u128),
}

/// Whether a block's corners are voxel centres (the carving test) or the
/// corners of its voxels' cells (a conservative test for the bounds).
#[derive(Clone, Copy, PartialEq)]
enum Mode {
    Centres,
    Cells,
}

/// A mask packed one bit per pixel (row-major, 64 pixels per word, pixel
/// `x` at bit `x mod 64`), a quarter of a cache line per 128 pixels for the
/// carving lookups.
pub(crate) struct BitMask {
    width: usize,
    height: usize,
    pub(crate) per_row: usize,
    pub(crate) words: Vec<u64>,
}

/// The high bits of eight mask bytes as one byte (byte `i` → bit `i`): the
/// bits sit 8 apart after the shift, and the product by
/// `Σ_i 2^(56 − 7i)` moves bit `8i` to `56 + i` with no two partial products
/// on one bit (so no carries reach the top byte).
#[inline]
fn pack8(px: [u8; 8]) -> u64 {
    let x = (u64::from_le_bytes(px) >> 7) & 0x0101_0101_0101_0101;
    x.wrapping_mul(0x0102_0408_1020_4080) >> 56
}

/// The high bits of 64 mask bytes as one word (byte `i` → bit `i`): four
/// SSE2 byte-sign masks (`pmovmskb`, sixteen bytes each, part of every
/// x86-64 CPU), or eight [`pack8`] products elsewhere.
#[inline]
fn pack64(px: &[u8; 64]) -> u64 {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{__m128i, _mm_loadu_si128, _mm_movemask_epi8};
        let mut word = 0u64;
        for q in 0..4 {
            // SAFETY: SSE2 is part of the x86-64 baseline, and the load
            // reads bytes 16q..16q + 16 of the 64-byte array (unaligned
            // loads allowed).
            let bits = unsafe {
                _mm_movemask_epi8(_mm_loadu_si128(px.as_ptr().add(16 * q) as *const __m128i))
            };
            word |= (bits as u32 as u64 & 0xFFFF) << (16 * q);
        }
        word
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let mut word = 0u64;
        for (i, e) in px.chunks_exact(8).enumerate() {
            word |= pack8(e.try_into().expect("8 bytes")) << (8 * i);
        }
        word
    }
}

impl BitMask {
    pub(crate) fn new(mask: &Mask) -> BitMask {
        let (w, h) = (mask.width as usize, mask.height as usize);
        let per_row = w.div_ceil(64);
        let mut words = vec![0u64; per_row * h];
        if w > 0 {
            words
                .par_chunks_mut(per_row)
                .zip(mask.data.par_chunks(w))
                .for_each(|(out, row)| {
                    for (o, px) in out.iter_mut().zip(row.chunks(64)) {
                        if let Ok(px) = <&[u8; 64]>::try_from(px) {
                            *o = pack64(px);
                            continue;
                        }
                        let mut eights = px.chunks_exact(8);
                        let mut word = 0u64;
                        for (i, e) in eights.by_ref().enumerate() {
                            word |= pack8(e.try_into().expect("8 bytes")) << (8 * i);
                        }
                        let done = px.len() - eights.remainder().len();
                        for (i, &p) in eights.remainder().iter().enumerate() {
                            word |= ((p >> 7) as u64) << (done + i);
                        }
                        *o = word;
                    }
                });
        }
        BitMask {
            width: w,
            height: h,
            per_row,
            words,
        }
    }

    /// Whether pixel `(x, y)` is foreground; `false` outside the image.
    #[inline]
    pub(crate) fn get(&self, x: i64, y: i64) -> bool {
        // Negative coordinates wrap to huge unsigned ones: one compare each.
        let (x, y) = (x as u64 as usize, y as u64 as usize);
        if x >= self.width || y >= self.height {
            return false;
        }
        self.words[y * self.per_row + x / 64] >> (x % 64) & 1 == 1
    }
}

pub(crate) struct Views<'a> {
    pub(crate) cams: &'a [Camera],
    pub(crate) tables: Vec<MaskTable>,
    /// The masks one bit per pixel.
    pub(crate) bits: Vec<BitMask>,
    /// Per camera `P = K·[R | t]` (pixels from homogeneous world points,
    /// before distortion).
    pub(crate) proj: Vec<[[f64; 4]; 3]>,
}

impl Views<'_> {
    /// Checks the cameras against their masks and builds the summed-area
    /// tables and the bit-packed masks.
    pub(crate) fn new<'a>(cams: &'a [Camera], masks: &[Mask]) -> Result<Views<'a>> {
        Views::build(cams, masks, true)
    }

    /// [`Views::new`] without the summed-area tables (the tile flags
    /// only): for point tests and tile distances, never for
    /// [`MaskTable::coverage`] (carving).
    pub(crate) fn for_points<'a>(cams: &'a [Camera], masks: &[Mask]) -> Result<Views<'a>> {
        Views::build(cams, masks, false)
    }

    fn build<'a>(cams: &'a [Camera], masks: &[Mask], sums: bool) -> Result<Views<'a>> {
        if cams.len() != masks.len() || cams.is_empty() {
            return Err(Error::Invalid(format!(
                "carving needs one mask per camera: {} cameras, {} masks",
                cams.len(),
                masks.len()
            )));
        }
        if cams.len() > 128 {
            return Err(Error::Invalid(format!(
                "carving supports at most 128 cameras, got {}",
                cams.len()
            )));
        }
        for (c, m) in cams.iter().zip(masks) {
            c.validate()?;
            if (c.width, c.height) != (m.width, m.height)
                || m.data.len() != (m.width * m.height) as usize
            {
                return Err(Error::camera(
                    &c.name,
                    format!(
                        "silhouette is {}x{} but the calibration says {}x{}",
                        m.width, m.height, c.width, c.height
                    ),
                ));
            }
        }
        let bits: Vec<BitMask> = masks.par_iter().map(BitMask::new).collect();
        let tables: Vec<MaskTable> = bits
            .par_iter()
            .map(|b| MaskTable::from_bits_with(b, sums))
            .collect();
        let empty: Vec<bool> = tables.iter().map(|t| !t.has_foreground()).collect();
        if let Some(i) = empty.iter().position(|&e| e) {
            return Err(Error::camera(
                &cams[i].name,
                "the silhouette is empty, so the visual hull is empty",
            ));
        }
        let proj = cams.iter().map(Camera::projection_matrix).collect();
        Ok(Views {
            cams,
            tables,
            bits,
            proj,
        })
    }

    pub(crate) fn all(&self) -> u128 {
        if self.cams.len() == 128 {
            u128::MAX
        } else {
            (1u128 << self.cams.len()) - 1
        }
    }

    /// Tests the box `[lo, hi]` in the views of `pending`.
    fn classify(&self, lo: [f64; 3], hi: [f64; 3], mut pending: u128) -> Class {
        let mut bits = pending;
        while bits != 0 {
            let v = bits.trailing_zeros() as usize;
            bits &= bits - 1;
            let cam = &self.cams[v];
            let table = &self.tables[v];
            let (mut umin, mut umax, mut vmin, mut vmax) = (
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::INFINITY,
                f64::NEG_INFINITY,
            );
            let mut behind = false;
            for c in 0..8 {
                let p = [
                    if c & 1 == 0 { lo[0] } else { hi[0] },
                    if c & 2 == 0 { lo[1] } else { hi[1] },
                    if c & 4 == 0 { lo[2] } else { hi[2] },
                ];
                match cam.project(p) {
                    Some([u, w]) => {
                        umin = umin.min(u);
                        umax = umax.max(u);
                        vmin = vmin.min(w);
                        vmax = vmax.max(w);
                    }
                    None => behind = true,
                }
            }
            if behind
                || !(umin.is_finite() && umax.is_finite() && vmin.is_finite() && vmax.is_finite())
            {
                // Part of the box is behind the camera: only an all-empty
                // image decides (never, after Views::new); leave it mixed.
                continue;
            }
            // Distortion bends straight edges: widen the rectangle.
            let m = if cam.distortion.is_some() { 2.0 } else { 0.0 };
            let x0 = pixel_of(umin - m);
            let x1 = pixel_of(umax + m);
            let y0 = pixel_of(vmin - m);
            let y1 = pixel_of(vmax + m);
            match table.coverage(x0, y0, x1, y1) {
                Coverage::Empty => return Class::Empty,
                Coverage::Full => pending &= !(1u128 << v),
                Coverage::Mixed => {}
            }
        }
        if pending == 0 {
            Class::Full
        } else {
            Class::Mixed(pending)
        }
    }

    /// The carving test of one point in the views of `pending`.
    #[inline]
    pub(crate) fn point_inside(&self, p: [f64; 3], pending: u128) -> bool {
        let mut bits = pending;
        while bits != 0 {
            let v = bits.trailing_zeros() as usize;
            bits &= bits - 1;
            match self.cams[v].project(p) {
                Some([u, w]) => {
                    if !self.bits[v].get(pixel_of(u), pixel_of(w)) {
                        return false;
                    }
                }
                None => return false,
            }
        }
        true
    }
}

/// Grid geometry shared by the recursive carve.
#[derive(Clone, Copy)]
struct Lattice {
    origin: [f64; 3],
    spacing: f64,
    dims: [usize; 3],
}

const TOP_BLOCK: usize = 16;

/// Carves `lat` in `mode`, writing occupancy (x fastest) in parallel over
/// z-slabs of [`TOP_BLOCK`] layers.
fn carve_lattice(views: &Views, lat: Lattice, mode: Mode, out: &mut [bool]) {
    let [nx, ny, _] = lat.dims;
    out.par_chunks_mut(TOP_BLOCK * nx * ny)
        .enumerate()
        .for_each(|(s, slab)| {
            let k0 = s * TOP_BLOCK;
            let nz = slab.len() / (nx * ny);
            for j0 in (0..ny).step_by(TOP_BLOCK) {
                for i0 in (0..nx).step_by(TOP_BLOCK) {
                    let size = [TOP_BLOCK.min(nx - i0), TOP_BLOCK.min(ny - j0), nz];
                    block(views, &lat, mode, [i0, j0, k0], size, k0, views.all(), slab);
                }
            }
        });
}

#[allow(clippy::too_many_arguments)]
fn block(
    views: &Views,
    lat: &Lattice,
    mode: Mode,
    start: [usize; 3],
    size: [usize; 3],
    slab_k0: usize,
    pending: u128,
    slab: &mut [bool],
) {
    let [nx, ny, _] = lat.dims;
    let s = lat.spacing;
    let pos = |a: usize, i: usize| lat.origin[a] + s * i as f64;
    let half = if mode == Mode::Cells { 0.5 * s } else { 0.0 };
    let lo = [0, 1, 2].map(|a| pos(a, start[a]) - half);
    let hi = [0, 1, 2].map(|a| pos(a, start[a] + size[a] - 1) + half);
    let set = |slab: &mut [bool], i: usize, j: usize, k: usize| {
        slab[i + nx * (j + ny * (k - slab_k0))] = true;
    };
    match views.classify(lo, hi, pending) {
        Class::Empty => {}
        Class::Full => {
            for k in start[2]..start[2] + size[2] {
                for j in start[1]..start[1] + size[1] {
                    for i in start[0]..start[0] + size[0] {
                        set(slab, i, j, k);
                    }
                }
            }
        }
        Class::Mixed(p) => {
            let big = size.iter().copied().max().unwrap_or(1);
            if mode == Mode::Cells && big == 1 {
                set(slab, start[0], start[1], start[2]);
            } else if mode == Mode::Centres && big <= 2 {
                for k in start[2]..start[2] + size[2] {
                    for j in start[1]..start[1] + size[1] {
                        for i in start[0]..start[0] + size[0] {
                            if views.point_inside([pos(0, i), pos(1, j), pos(2, k)], p) {
                                set(slab, i, j, k);
                            }
                        }
                    }
                }
            } else {
                let h = size.map(|n| n.div_ceil(2));
                for c in 0..8 {
                    let mut st = start;
                    let mut sz = size;
                    let mut empty = false;
                    for a in 0..3 {
                        if c >> a & 1 == 0 {
                            sz[a] = h[a];
                        } else {
                            st[a] = start[a] + h[a];
                            sz[a] = size[a] - h[a];
                            empty |= sz[a] == 0;
                        }
                    }
                    if !empty {
                        block(views, lat, mode, st, sz, slab_k0, p, slab);
                    }
                }
            }
        }
    }
}

/// Axis-aligned bounds of the intersection of the silhouette cones,
/// conservatively (every point inside all silhouettes lies inside).
///
/// Starts from the cube around the cameras' centroid whose half-size is the
/// largest centroid-to-camera distance (the subject is surrounded by the
/// rig), then keeps the cells of a 32³ and a 64³ grid whose projections
/// meet every silhouette, the box shrinking to their bounds each time.
pub fn cone_bounds(cameras: &[Camera], masks: &[Mask]) -> Result<([f64; 3], [f64; 3])> {
    cone_bounds_in(&Views::new(cameras, masks)?)
}

fn cone_bounds_in(views: &Views) -> Result<([f64; 3], [f64; 3])> {
    let cameras = views.cams;
    let n = cameras.len() as f64;
    let mut c = [0.0; 3];
    for cam in cameras {
        let p = cam.center();
        for a in 0..3 {
            c[a] += p[a] / n;
        }
    }
    let r = cameras
        .iter()
        .map(|cam| {
            let p = cam.center();
            ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2)).sqrt()
        })
        .fold(0.0f64, f64::max);
    if !(r > 0.0) {
        return Err(Error::Invalid(
            "the cameras share one centre, so their cones do not bound a volume; give the carving box explicitly".into(),
        ));
    }
    let mut lo = c.map(|v| v - r);
    let mut hi = c.map(|v| v + r);
    for cam in cameras {
        if !cam.sees_box(lo, hi) {
            return Err(Error::camera(
                &cam.name,
                "sees nothing of the volume around the rig; check its pose",
            ));
        }
    }
    for res in [32usize, 64] {
        let ext = (0..3).map(|a| hi[a] - lo[a]).fold(0.0f64, f64::max);
        let s = ext / res as f64;
        let dims = [0, 1, 2].map(|a| (((hi[a] - lo[a]) / s).ceil() as usize).max(1));
        let lat = Lattice {
            origin: [0, 1, 2].map(|a| lo[a] + 0.5 * s),
            spacing: s,
            dims,
        };
        let mut occ = vec![false; dims[0] * dims[1] * dims[2]];
        carve_lattice(views, lat, Mode::Cells, &mut occ);
        let (mut nlo, mut nhi) = ([usize::MAX; 3], [0usize; 3]);
        for (idx, _) in occ.iter().enumerate().filter(|(_, o)| **o) {
            let ijk = [
                idx % dims[0],
                (idx / dims[0]) % dims[1],
                idx / (dims[0] * dims[1]),
            ];
            for a in 0..3 {
                nlo[a] = nlo[a].min(ijk[a]);
                nhi[a] = nhi[a].max(ijk[a]);
            }
        }
        if nlo[0] == usize::MAX {
            return Err(Error::Invalid(
                "the silhouette cones do not intersect: no point projects inside every silhouette (check the calibration and that each mask belongs to its camera)".into(),
            ));
        }
        let (olo, ohi) = (lo, hi);
        for a in 0..3 {
            lo[a] = (olo[a] + s * nlo[a] as f64).max(olo[a]);
            hi[a] = (olo[a] + s * (nhi[a] + 1) as f64).min(ohi[a]);
        }
    }
    Ok((lo, hi))
}

/// Carves the visual hull of `masks` seen by `cameras` on a grid of
/// `resolution` voxels along the longest side of `bounds` (default: the
/// [`cone_bounds`]), plus one empty voxel layer around it.
///
/// Errors (naming the camera where there is one): mask/camera count or
/// size mismatch, an invalid camera, an empty silhouette, a camera that
/// sees nothing of the box, cones that do not intersect, a resolution
/// below 4 or above 2048.
pub fn carve(
    cameras: &[Camera],
    masks: &[Mask],
    resolution: usize,
    bounds: Option<([f64; 3], [f64; 3])>,
) -> Result<VoxelGrid> {
    if !(4..=2048).contains(&resolution) {
        return Err(Error::Invalid(format!(
            "carving resolution {resolution} must be within 4..=2048"
        )));
    }
    let views = Views::new(cameras, masks)?;
    let (lo, hi) = match bounds {
        Some(b) => b,
        None => cone_bounds_in(&views)?,
    };
    if !(0..3).all(|a| lo[a].is_finite() && hi[a].is_finite() && hi[a] > lo[a]) {
        return Err(Error::Invalid(format!(
            "carving box {lo:?}..{hi:?} is empty or not finite"
        )));
    }
    for cam in cameras {
        if !cam.sees_box(lo, hi) {
            return Err(Error::camera(
                &cam.name,
                format!("sees nothing of the carving box {lo:?}..{hi:?}"),
            ));
        }
    }
    let ext = (0..3).map(|a| hi[a] - lo[a]).fold(0.0f64, f64::max);
    let s = ext / (resolution - 2) as f64;
    let dims = [0, 1, 2].map(|a| (((hi[a] - lo[a]) / s - 1e-9).ceil() as usize).max(1) + 2);
    let origin = [0, 1, 2].map(|a| lo[a] - 0.5 * s);
    let lat = Lattice {
        origin,
        spacing: s,
        dims,
    };
    let mut occupied = vec![false; dims[0] * dims[1] * dims[2]];
    carve_lattice(&views, lat, Mode::Centres, &mut occupied);
    if !occupied.par_iter().any(|&o| o) {
        return Err(Error::Invalid(
            "the silhouette cones do not intersect at this resolution: no voxel centre projects inside every silhouette (check the calibration, that each mask belongs to its camera, or raise the resolution)".into(),
        ));
    }
    let mut grid = VoxelGrid {
        origin,
        spacing: s,
        dims,
        occupied,
    };
    // Keep the outermost layer empty (closed surfaces).
    let [nx, ny, nz] = dims;
    for k in 0..nz {
        for j in 0..ny {
            let row = &mut grid.occupied[nx * (j + ny * k)..nx * (j + 1 + ny * k)];
            if k == 0 || k == nz - 1 || j == 0 || j == ny - 1 {
                row.fill(false);
            } else {
                row[0] = false;
                row[nx - 1] = false;
            }
        }
    }
    Ok(grid)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tile_tables_decide_rectangles_conservatively() {
        let mut m = Mask::new(10, 9);
        for y in 0..8 {
            for x in 0..8 {
                m.set(x, y, true);
            }
        }
        m.set(9, 8, true);
        let t = MaskTable::new(&m);
        assert!(t.has_foreground());
        assert_eq!(t.coverage(0, 0, 7, 7), Coverage::Full);
        assert_eq!(t.coverage(1, 2, 6, 7), Coverage::Full);
        assert_eq!(t.coverage(0, 0, 8, 7), Coverage::Mixed);
        assert_eq!(t.coverage(-1, 0, 3, 3), Coverage::Mixed);
        // Tile (2, 2) holds pixel (9, 8): mixed though (8, 8) alone is empty.
        assert_eq!(t.coverage(8, 8, 8, 8), Coverage::Mixed);
        assert_eq!(t.coverage(8, 0, 9, 7), Coverage::Empty);
        assert_eq!(t.coverage(20, 0, 30, 3), Coverage::Empty);
        assert_eq!(t.coverage(3, 0, 2, 3), Coverage::Empty);
        assert!(!MaskTable::new(&Mask::new(5, 5)).has_foreground());
    }

    #[test]
    fn tile_tables_agree_with_pixel_counts() {
        // A pseudo-random mask: every answer must be consistent with the truth.
        let (w, h) = (23u32, 17u32);
        let mut m = Mask::new(w, h);
        let mut rng = cagecap_testkit::Lcg::new(12345);
        for y in 0..h {
            for x in 0..w {
                let s = rng.next_u64();
                m.set(
                    x,
                    y,
                    (s >> 33) % 3 != 0 || (x > 5 && x < 15 && y > 3 && y < 13),
                );
            }
        }
        let t = MaskTable::new(&m);
        for y0 in -2..h as i64 {
            for x0 in -2..w as i64 {
                for (dx, dy) in [(0, 0), (1, 2), (3, 3), (6, 1), (9, 7)] {
                    let (x1, y1) = (x0 + dx, y0 + dy);
                    let mut n = 0;
                    for y in y0..=y1 {
                        for x in x0..=x1 {
                            n += m.get(x, y) as i64;
                        }
                    }
                    match t.coverage(x0, y0, x1, y1) {
                        Coverage::Empty => assert_eq!(n, 0),
                        Coverage::Full => assert_eq!(n, (dx + 1) * (dy + 1)),
                        Coverage::Mixed => {}
                    }
                }
            }
        }
    }

    #[test]
    fn packed_masks_and_tile_flags_match_the_pixels() {
        let mut rng = cagecap_testkit::Lcg::new(777);
        for (w, h) in [(1u32, 1u32), (7, 5), (64, 4), (70, 9), (131, 6), (200, 3)] {
            let mut m = Mask::new(w, h);
            for y in 0..h {
                for x in 0..w {
                    let s = rng.next_u64();
                    // Dense and sparse bands, so full and empty tiles occur.
                    let p = if x % 40 < 20 { 9 } else { 2 };
                    m.data[(y * w + x) as usize] = if (s >> 33) % p != 0 {
                        128 + (s >> 40) as u8 % 128
                    } else {
                        (s >> 40) as u8 % 128
                    };
                }
            }
            let bits = BitMask::new(&m);
            for y in -1..=h as i64 {
                for x in -1..=w as i64 {
                    assert_eq!(bits.get(x, y), m.get(x, y), "{w}x{h} ({x}, {y})");
                }
            }
            let t = MaskTable::from_bits(&bits);
            let [tw, th] = t.tiles();
            for ty in 0..th as i64 {
                for tx in 0..tw as i64 {
                    let px: Vec<bool> = (4 * ty..(4 * ty + 4).min(h as i64))
                        .flat_map(|y| (4 * tx..(4 * tx + 4).min(w as i64)).map(move |x| (x, y)))
                        .map(|(x, y)| m.get(x, y))
                        .collect();
                    let want = px.iter().any(|&p| p) as u8 | ((px.iter().all(|&p| p) as u8) << 1);
                    assert_eq!(
                        t.flags[ty as usize * tw + tx as usize],
                        want,
                        "{w}x{h} tile ({tx}, {ty})"
                    );
                }
            }
        }
    }
}
