//! Watertight hull surfaces and oriented point clouds (book §4.3.2).
//!
//! [`polygonize`] turns carved voxels into a closed, 2-manifold,
//! outward-oriented mesh (marching tetrahedra on bit-packed occupancy),
//! [`silhouette_aware_smoothing`] removes the voxel staircase while keeping
//! the surface on the silhouette cones, and [`sample_oriented_points`]
//! draws the oriented points that registration fits to.

use crate::camera::{Camera, cross, dot, norm, scale3, sub};
use crate::carve::{Coverage, Views, VoxelGrid};
use crate::mask::{Mask, pixel_of};
use crate::{Error, Result};
use cagecap_geom::TriMesh;
use rayon::prelude::*;

/// The six Freudenthal tetrahedra of a cell as corner codes (bit 0 = +x,
/// bit 1 = +y, bit 2 = +z), all sharing the diagonal from corner 0 to 7;
/// along each, every corner's bits contain the previous one's, so every
/// tetrahedron edge is a lattice edge `(node, direction)` with a direction
/// in `1..=7` (the same triangulation as `cagecap_geom::isosurface`).
const TETS: [[u8; 4]; 6] = [
    [0, 1, 3, 7],
    [0, 1, 5, 7],
    [0, 2, 3, 7],
    [0, 2, 6, 7],
    [0, 4, 5, 7],
    [0, 4, 6, 7],
];

/// Triangles of one tetrahedron for one inside pattern, as lattice edges
/// `(lower corner, direction)` of the cell, outward-oriented.
type TetCase = ([[(u8, u8); 3]; 2], u8);

/// The marching-tetrahedra cases of every tetrahedron: `[tet][pattern]`,
/// pattern bit `m` set when the tet's corner `m` is inside.
fn tet_cases() -> [[TetCase; 16]; 6] {
    let pos = |c: u8| [(c & 1) as f64, (c >> 1 & 1) as f64, (c >> 2 & 1) as f64];
    let edge = |a: u8, b: u8| if a < b { (a, a ^ b) } else { (b, a ^ b) };
    let mid = |a: u8, b: u8| {
        let (p, q) = (pos(a), pos(b));
        [0, 1, 2].map(|k| 0.5 * (p[k] + q[k]))
    };
    let normal = |q: [[f64; 3]; 3]| cross(sub(q[1], q[0]), sub(q[2], q[0]));
    let mut cases = [[([[(0u8, 0u8); 3]; 2], 0u8); 16]; 6];
    for (t, tet) in TETS.iter().enumerate() {
        for pattern in 0u8..16 {
            let ins: Vec<u8> = (0..4)
                .filter(|m| pattern >> m & 1 == 1)
                .map(|m| tet[m])
                .collect();
            let outs: Vec<u8> = (0..4)
                .filter(|m| pattern >> m & 1 == 0)
                .map(|m| tet[m])
                .collect();
            let case = &mut cases[t][pattern as usize];
            match ins.len() {
                1 | 3 => {
                    let (apex, others, apex_inside) = if ins.len() == 1 {
                        (ins[0], [outs[0], outs[1], outs[2]], true)
                    } else {
                        (outs[0], [ins[0], ins[1], ins[2]], false)
                    };
                    let mut tri = others.map(|o| edge(apex, o));
                    let q = others.map(|o| mid(apex, o));
                    let c = [0, 1, 2].map(|k| (q[0][k] + q[1][k] + q[2][k]) / 3.0);
                    let towards_apex = dot(normal(q), sub(pos(apex), c)) > 0.0;
                    if towards_apex == apex_inside {
                        tri.swap(1, 2);
                    }
                    *case = ([tri, tri], 1);
                }
                2 => {
                    let (i0, i1, o0, o1) = (ins[0], ins[1], outs[0], outs[1]);
                    let quad = [edge(i0, o0), edge(i0, o1), edge(i1, o1), edge(i1, o0)];
                    let q = [mid(i0, o0), mid(i0, o1), mid(i1, o1), mid(i1, o0)];
                    let n = [normal([q[0], q[1], q[2]]), normal([q[0], q[2], q[3]])];
                    let n = [0, 1, 2].map(|k| n[0][k] + n[1][k]);
                    let dir = sub(mid(o0, o1), mid(i0, i1));
                    let [a, b, c, d] = if dot(n, dir) > 0.0 {
                        quad
                    } else {
                        [quad[0], quad[3], quad[2], quad[1]]
                    };
                    *case = ([[a, b, c], [a, c, d]], 2);
                }
                _ => {}
            }
        }
    }
    cases
}

/// The occupancy of a grid packed 64 voxels per word, row by row
/// (`words[(j + ny·k)·per_row + i/64]`, bit `i % 64`).
struct Bits {
    dims: [usize; 3],
    per_row: usize,
    words: Vec<u64>,
}

impl Bits {
    fn new(grid: &VoxelGrid) -> Bits {
        let [nx, ny, nz] = grid.dims;
        let per_row = nx.div_ceil(64);
        let mut words = vec![0u64; per_row * ny * nz];
        words
            .par_chunks_mut(per_row)
            .zip(grid.occupied.par_chunks(nx))
            .for_each(|(w, row)| {
                for (i, &o) in row.iter().enumerate() {
                    w[i / 64] |= (o as u64) << (i % 64);
                }
            });
        Bits {
            dims: grid.dims,
            per_row,
            words,
        }
    }

    fn row(&self, j: usize, k: usize) -> &[u64] {
        let r = (j + self.dims[1] * k) * self.per_row;
        &self.words[r..r + self.per_row]
    }

    /// Word `w` of the row shifted so bit `i` holds voxel `i + dx`.
    #[inline]
    fn shifted(row: &[u64], w: usize, dx: usize) -> u64 {
        if dx == 0 {
            row[w]
        } else {
            row[w] >> 1 | row.get(w + 1).map_or(0, |n| n << 63)
        }
    }

    /// Crossing bits of the lattice edges from the nodes of row `(j, k)` in
    /// direction `d` (bit `i`: node `i` and node `i + d` differ).
    fn crossings(&self, j: usize, k: usize, d: u8, out: &mut [u64]) {
        let [nx, ny, nz] = self.dims;
        let (dx, dy, dz) = (
            (d & 1) as usize,
            (d >> 1 & 1) as usize,
            (d >> 2 & 1) as usize,
        );
        if j + dy >= ny || k + dz >= nz {
            out.fill(0);
            return;
        }
        let (a, b) = (self.row(j, k), self.row(j + dy, k + dz));
        let valid = nx - dx;
        for (w, o) in out.iter_mut().enumerate() {
            let mut x = a[w] ^ Self::shifted(b, w, dx);
            let lo = w * 64;
            if valid <= lo {
                x = 0;
            } else if valid - lo < 64 {
                x &= (1u64 << (valid - lo)) - 1;
            }
            *o = x;
        }
    }
}

/// The boundary of the occupied voxels as a closed, 2-manifold,
/// outward-oriented mesh: the level ½ of the occupancy indicator sampled at
/// voxel centres, extracted by marching tetrahedra on the Freudenthal
/// lattice (Doi & Koide 1991) so surface vertices sit at the midpoints of
/// the lattice edges between kept and carved centres. The grid's empty
/// outer layer guarantees closure; a PL level set of a triangulation is
/// always a manifold.
///
/// Works on the occupancy packed into bits and visits only the cells whose
/// corners disagree; vertices are numbered by lattice edge in the order
/// `(z, y, direction, x)` and found by counting crossing bits, so nothing
/// is hashed and the result does not depend on the thread count.
pub fn polygonize(grid: &VoxelGrid) -> Result<TriMesh> {
    let [nx, ny, nz] = grid.dims;
    if nx < 2 || ny < 2 || nz < 2 || grid.occupied.len() != nx * ny * nz {
        return Err(Error::Invalid(format!(
            "voxel grid {nx}×{ny}×{nz} with {} flags cannot be polygonized",
            grid.occupied.len()
        )));
    }
    let bits = Bits::new(grid);
    let pr = bits.per_row;
    // Crossing counts per (row, direction), then global bases in vertex order.
    let counts: Vec<[u32; 7]> = (0..ny * nz)
        .into_par_iter()
        .map(|r| {
            let mut buf = vec![0u64; pr];
            std::array::from_fn(|d| {
                bits.crossings(r % ny, r / ny, d as u8 + 1, &mut buf);
                buf.iter().map(|w| w.count_ones()).sum()
            })
        })
        .collect();
    let mut base = vec![[0u32; 7]; ny * nz];
    let mut total = 0u64;
    for (b, c) in base.iter_mut().zip(&counts) {
        for d in 0..7 {
            b[d] = total as u32;
            total += c[d] as u64;
        }
    }
    if total > u32::MAX as u64 {
        return Err(Error::Invalid(
            "the hull surface has more than 2³² vertices".into(),
        ));
    }
    let s = grid.spacing;
    let positions: Vec<[f64; 3]> = (0..ny * nz)
        .into_par_iter()
        .flat_map_iter(|r| {
            let (j, k) = (r % ny, r / ny);
            let mut buf = vec![0u64; pr];
            let mut out = Vec::with_capacity(counts[r].iter().sum::<u32>() as usize);
            for d in 1..=7u8 {
                bits.crossings(j, k, d, &mut buf);
                let h = [(d & 1) as f64, (d >> 1 & 1) as f64, (d >> 2 & 1) as f64].map(|v| 0.5 * v);
                for (w, &word) in buf.iter().enumerate() {
                    let mut x = word;
                    while x != 0 {
                        let i = w * 64 + x.trailing_zeros() as usize;
                        x &= x - 1;
                        let n = [i as f64 + h[0], j as f64 + h[1], k as f64 + h[2]];
                        out.push([0, 1, 2].map(|a| grid.origin[a] + s * n[a]));
                    }
                }
            }
            out
        })
        .collect();
    let cases = tet_cases();
    let triangles: Vec<[u32; 3]> = (0..nz - 1)
        .into_par_iter()
        .flat_map_iter(|k| {
            let mut tris = Vec::new();
            // Per corner row (dy, dz) and direction: crossing words and
            // their running popcounts, for O(1) vertex ids.
            let mut cross = vec![0u64; 4 * 7 * pr];
            let mut prefix = vec![0u32; 4 * 7 * pr];
            let mut any = vec![0u64; pr];
            let mut all = vec![0u64; pr];
            for j in 0..ny - 1 {
                let rows = [
                    bits.row(j, k),
                    bits.row(j + 1, k),
                    bits.row(j, k + 1),
                    bits.row(j + 1, k + 1),
                ];
                for w in 0..pr {
                    any[w] = rows.iter().fold(0, |a, r| a | r[w]);
                    all[w] = rows.iter().fold(!0, |a, r| a & r[w]);
                }
                if any.iter().all(|&a| a == 0) {
                    continue;
                }
                for r in 0..4 {
                    for d in 0..7 {
                        let slot = (r * 7 + d) * pr;
                        bits.crossings(
                            j + (r & 1),
                            k + (r >> 1),
                            d as u8 + 1,
                            &mut cross[slot..slot + pr],
                        );
                        let mut run = 0;
                        for w in 0..pr {
                            prefix[slot + w] = run;
                            run += cross[slot + w].count_ones();
                        }
                    }
                }
                let id = |r: usize, d: usize, i: usize| -> u32 {
                    let slot = (r * 7 + d) * pr;
                    let (w, b) = (i / 64, i % 64);
                    let below = cross[slot + w] & ((1u64 << b) - 1);
                    base[j + (r & 1) + ny * (k + (r >> 1))][d]
                        + prefix[slot + w]
                        + below.count_ones()
                };
                let bit = |r: usize, i: usize| rows[r][i / 64] >> (i % 64) & 1 == 1;
                for w in 0..pr {
                    // Cell i mixes inside and outside corners.
                    let mut m = (any[w] | Bits::shifted(&any, w, 1))
                        & !(all[w] & Bits::shifted(&all, w, 1));
                    let lo = w * 64;
                    if nx - 1 <= lo {
                        m = 0;
                    } else if nx - 1 - lo < 64 {
                        m &= (1u64 << (nx - 1 - lo)) - 1;
                    }
                    while m != 0 {
                        let i = lo + m.trailing_zeros() as usize;
                        m &= m - 1;
                        let mut code = 0u8;
                        for c in 0..8 {
                            code |= (bit(c >> 1, i + (c & 1)) as u8) << c;
                        }
                        for (t, tet) in TETS.iter().enumerate() {
                            let pattern = (0..4).fold(0u8, |p, m| p | (code >> tet[m] & 1) << m);
                            let (tt, n) = &cases[t][pattern as usize];
                            for tri in &tt[..*n as usize] {
                                tris.push(tri.map(|(c, d)| {
                                    let c = c as usize;
                                    id(c >> 1, d as usize - 1, i + (c & 1))
                                }));
                            }
                        }
                    }
                }
            }
            tris
        })
        .collect();
    if triangles.is_empty() {
        return Err(Error::Invalid(
            "the visual hull is empty: no voxel survived carving".into(),
        ));
    }
    Ok(TriMesh::new(positions, triangles)?)
}

/// Options of [`silhouette_aware_smoothing`].
#[derive(Debug, Clone, PartialEq)]
pub struct SmoothingOptions {
    /// Rounds of (Laplacian step, projection onto the cones).
    pub iterations: usize,
    /// Umbrella step size `λ` of each Laplacian step (0 < λ ≤ 1).
    pub lambda: f64,
    /// Bisection steps of the projection along the normal (precision
    /// `spacing / 2^steps`).
    pub bisection_steps: usize,
}

impl Default for SmoothingOptions {
    fn default() -> Self {
        SmoothingOptions {
            iterations: 3,
            lambda: 0.5,
            bisection_steps: 6,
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

/// One view of a smoothing step's line `p + s·n`: the homogeneous pixel
/// coordinates `h(s) = hp + s·hn` of its points (pinhole cameras; `None`
/// for cameras with distortion, which project point by point).
struct LineView {
    view: usize,
    line: Option<([f64; 3], [f64; 3])>,
}

/// The carving predicate along the line `p + s·n` restricted to the views
/// that can change along `s ∈ [−reach, reach]`: views whose silhouette is
/// full over the bounding rectangle of the projected segment are dropped
/// (they accept every point of it); `None` when some view is empty over
/// it (no point of the segment is inside).
fn line_views(
    views: &Views,
    p: [f64; 3],
    n: [f64; 3],
    reach: f64,
    out: &mut Vec<LineView>,
) -> Option<()> {
    out.clear();
    for (v, cam) in views.cams.iter().enumerate() {
        if cam.distortion.is_some() {
            out.push(LineView {
                view: v,
                line: None,
            });
            continue;
        }
        let k = &cam.k;
        let row = |x: [f64; 3], w: f64| {
            let c = [0, 1, 2].map(|i| dot(cam.r[i], x) + w * cam.t[i]);
            [
                k[0][0] * c[0] + k[0][1] * c[1] + k[0][2] * c[2],
                k[1][1] * c[1] + k[1][2] * c[2],
                c[2],
            ]
        };
        let (hp, hn) = (row(p, 1.0), row(n, 0.0));
        let ends = [-reach, reach].map(|s| [0, 1, 2].map(|i| hp[i] + s * hn[i]));
        if ends.iter().all(|e| e[2] > 0.0) {
            let px = ends.map(|e| [pixel_of(e[0] / e[2]), pixel_of(e[1] / e[2])]);
            let (x0, x1) = (px[0][0].min(px[1][0]), px[0][0].max(px[1][0]));
            let (y0, y1) = (px[0][1].min(px[1][1]), px[0][1].max(px[1][1]));
            match views.tables[v].coverage(x0, y0, x1, y1) {
                Coverage::Full => continue,
                Coverage::Empty => return None,
                Coverage::Mixed => {}
            }
        }
        out.push(LineView {
            view: v,
            line: Some((hp, hn)),
        });
    }
    Some(())
}

/// Moves `p` along `n` (outward) to where the carving predicate (inside
/// every silhouette) changes, within `±2·step`, by bracketing and
/// bisection; returns `p` when no change lies in that range.
fn project_to_cones(
    views: &Views,
    p: [f64; 3],
    n: [f64; 3],
    step: f64,
    bisections: usize,
    lines: &mut Vec<LineView>,
) -> [f64; 3] {
    let at = |s: f64| [p[0] + s * n[0], p[1] + s * n[1], p[2] + s * n[2]];
    if line_views(views, p, n, 2.0 * step, lines).is_none() {
        return p;
    }
    let inside = |s: f64| {
        lines.iter().all(|lv| match lv.line {
            Some((hp, hn)) => {
                let z = hp[2] + s * hn[2];
                z > 0.0 && {
                    let iz = 1.0 / z;
                    let u = (hp[0] + s * hn[0]) * iz;
                    let w = (hp[1] + s * hn[1]) * iz;
                    views.masks[lv.view].get(pixel_of(u), pixel_of(w))
                }
            }
            None => views.point_inside(at(s), 1u128 << lv.view),
        })
    };
    let inside0 = inside(0.0);
    let dir = if inside0 { 1.0 } else { -1.0 };
    let (mut a, mut b) = (0.0, f64::NAN);
    for i in 1..=4 {
        let s = dir * step * 0.5 * i as f64;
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
    for _ in 0..bisections {
        let m = 0.5 * (a + b);
        if inside(m) == inside0 {
            a = m;
        } else {
            b = m;
        }
    }
    at(0.5 * (a + b))
}

/// Per vertex, the faces around it (CSR: `faces[offsets[v]..offsets[v + 1]]`).
fn vertex_faces(vertices: usize, triangles: &[[u32; 3]]) -> (Vec<u32>, Vec<u32>) {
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
    let mut faces = vec![0u32; offsets[vertices] as usize];
    for (f, t) in triangles.iter().enumerate() {
        for &v in t {
            faces[fill[v as usize] as usize] = f as u32;
            fill[v as usize] += 1;
        }
    }
    (offsets, faces)
}

/// Silhouette-aware smoothing of a hull surface (book §4.3.2): rounds of
/// one umbrella Laplacian step, `p ← p + λ·(mean of the one-ring − p)`
/// (Taubin 1995, Desbrun et al. 1999), which removes the voxel staircase,
/// followed by a projection of every vertex along its normal onto the
/// boundary of the silhouette cones (the point where "projects inside every
/// silhouette" changes, found by bisection to `spacing / 2^steps`), which
/// pulls the surface back onto the contours with subvoxel accuracy
/// (Franco & Boyer, "Exact polyhedral visual hulls", BMVC 2003, reach the
/// same boundary exactly). `spacing` is the voxel size of the carve.
///
/// The one-ring mean is gathered over the faces around each vertex, each
/// neighbour weighted by the faces it shares with the vertex: on a closed
/// 2-manifold (what [`polygonize`] returns) every neighbour shares two, so
/// this is the plain umbrella operator. Along each normal, views whose
/// silhouette is full over the projected search segment are skipped
/// (summed-area tables of the masks decide that in O(1)).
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
    if !(spacing > 0.0 && spacing.is_finite()) {
        return Err(Error::Invalid(format!(
            "voxel spacing {spacing} must be positive"
        )));
    }
    let views = Views::new(cameras, masks, true)?;
    let tris = mesh.triangles();
    let (off, faces) = vertex_faces(mesh.vertex_count(), tris);
    let mut pos = mesh.positions().to_vec();
    let lambda = options.lambda;
    for _ in 0..options.iterations {
        let smoothed: Vec<[f64; 3]> = (0..pos.len())
            .into_par_iter()
            .map(|v| {
                let around = &faces[off[v] as usize..off[v + 1] as usize];
                if around.is_empty() {
                    return pos[v];
                }
                let mut m = [0.0; 3];
                for &f in around {
                    for &u in &tris[f as usize] {
                        for a in 0..3 {
                            m[a] += pos[u as usize][a];
                        }
                    }
                }
                // Each face adds v itself once besides its two neighbours.
                let k = 1.0 / (2 * around.len()) as f64;
                [0, 1, 2].map(|a| {
                    let mean = (m[a] - around.len() as f64 * pos[v][a]) * k;
                    pos[v][a] + lambda * (mean - pos[v][a])
                })
            })
            .collect();
        pos = (0..smoothed.len())
            .into_par_iter()
            .map_init(Vec::new, |lines, v| {
                let p = smoothed[v];
                let mut n = [0.0; 3];
                for &f in &faces[off[v] as usize..off[v + 1] as usize] {
                    let [a, b, c] = tris[f as usize].map(|i| smoothed[i as usize]);
                    let fnrm = cross(sub(b, a), sub(c, a));
                    for i in 0..3 {
                        n[i] += fnrm[i];
                    }
                }
                let l = norm(n);
                if l == 0.0 {
                    p
                } else {
                    let n = scale3(n, 1.0 / l);
                    project_to_cones(&views, p, n, spacing, options.bisection_steps, lines)
                }
            })
            .collect();
    }
    Ok(TriMesh::new(pos, tris.to_vec())?)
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
    use cagecap_geom::isosurface::{ScalarGrid, extract_isosurface};
    use std::collections::HashMap;

    /// Triangles as position triples (in half-voxel units), each rotated to
    /// start at its smallest corner (orientation kept), sorted.
    fn canonical(mesh: &TriMesh, origin: [f64; 3], spacing: f64) -> Vec<[[i64; 3]; 3]> {
        let key =
            |p: [f64; 3]| [0, 1, 2].map(|a| ((p[a] - origin[a]) / spacing * 2.0).round() as i64);
        let mut tris: Vec<[[i64; 3]; 3]> = mesh
            .triangles()
            .iter()
            .map(|t| {
                let k = t.map(|v| key(mesh.positions()[v as usize]));
                let m = (0..3).min_by_key(|&i| k[i]).unwrap();
                [k[m], k[(m + 1) % 3], k[(m + 2) % 3]]
            })
            .collect();
        tris.sort();
        tris
    }

    #[test]
    fn polygonize_matches_marching_tetrahedra_of_the_indicator() {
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
            let sg = ScalarGrid {
                origin: grid.origin,
                spacing: grid.spacing,
                dims,
                values: grid
                    .occupied
                    .iter()
                    .map(|&o| if o { -0.5 } else { 0.5 })
                    .collect(),
            };
            let theirs = extract_isosurface(&sg, 0.0).unwrap();
            assert_eq!(ours.vertex_count(), theirs.vertex_count(), "{dims:?}");
            assert_eq!(
                canonical(&ours, grid.origin, grid.spacing),
                canonical(&theirs, grid.origin, grid.spacing),
                "{dims:?}"
            );
            // Every vertex is used and sits at a lattice-edge midpoint once.
            let mut seen = HashMap::new();
            for p in ours.positions() {
                let k = [0, 1, 2]
                    .map(|a| ((p[a] - grid.origin[a]) / grid.spacing * 2.0).round() as i64);
                assert!(seen.insert(k, ()).is_none());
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
