//! Watertight isosurfaces of scalar fields sampled on a regular grid.
//!
//! [`extract_isosurface`] is marching tetrahedra (Doi & Koide 1991) over the
//! Freudenthal (Kuhn) triangulation of the cubic lattice: each cell is split
//! into six tetrahedra around its main diagonal, which tile space without
//! cracks, and the surface is the zero set of the piecewise-linear
//! interpolant of `value − iso` over that triangulation. Samples equal to
//! `iso` count as outside, so no surface vertex sits on a sample and every
//! crossing lies strictly inside a lattice edge.
//!
//! Guarantee: when every sample on the grid's border is outside (`≥ iso`),
//! the result is a closed, 2-manifold, consistently outward-oriented
//! triangle mesh (normals point towards larger values). This is what the
//! visual hull, the automatic cage and the synthetic performer build on.
//! Marching cubes' ambiguous cases, which can tear or pinch a surface, do
//! not arise: a PL level set of a triangulation is always a manifold.

use crate::{Error, Result, TriMesh};
use rayon::prelude::*;

/// Samples of a scalar field at the nodes of a regular grid with cubic cells.
///
/// Node `(i, j, k)` sits at `origin + spacing·(i, j, k)` and its value is
/// `values[i + dims[0]·(j + dims[1]·k)]` (x fastest).
#[derive(Debug, Clone, PartialEq)]
pub struct ScalarGrid {
    pub origin: [f64; 3],
    pub spacing: f64,
    pub dims: [usize; 3],
    pub values: Vec<f64>,
}

impl ScalarGrid {
    /// Samples `f` at every node, in parallel (deterministic: each value
    /// depends only on its node).
    pub fn from_fn(
        origin: [f64; 3],
        spacing: f64,
        dims: [usize; 3],
        f: impl Fn([f64; 3]) -> f64 + Sync,
    ) -> Self {
        let [nx, ny, nz] = dims;
        let mut values = vec![0.0; nx * ny * nz];
        values
            .par_chunks_mut((nx * ny).max(1))
            .enumerate()
            .for_each(|(k, slab)| {
                for j in 0..ny {
                    for i in 0..nx {
                        slab[i + nx * j] = f([
                            origin[0] + spacing * i as f64,
                            origin[1] + spacing * j as f64,
                            origin[2] + spacing * k as f64,
                        ]);
                    }
                }
            });
        ScalarGrid {
            origin,
            spacing,
            dims,
            values,
        }
    }

    /// Linear index of node `(i, j, k)`.
    #[inline]
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.dims[0] * (j + self.dims[1] * k)
    }

    /// Position of node `(i, j, k)`.
    #[inline]
    pub fn node(&self, i: usize, j: usize, k: usize) -> [f64; 3] {
        [
            self.origin[0] + self.spacing * i as f64,
            self.origin[1] + self.spacing * j as f64,
            self.origin[2] + self.spacing * k as f64,
        ]
    }

    fn check(&self) -> Result<()> {
        let [nx, ny, nz] = self.dims;
        if nx < 2 || ny < 2 || nz < 2 {
            return Err(Error::Invalid(format!(
                "isosurface grid {nx}×{ny}×{nz} needs at least 2 nodes along each axis"
            )));
        }
        let n = nx.checked_mul(ny).and_then(|v| v.checked_mul(nz));
        if n != Some(self.values.len()) {
            return Err(Error::Invalid(format!(
                "isosurface grid {nx}×{ny}×{nz} has {} values",
                self.values.len()
            )));
        }
        if n.unwrap() > u32::MAX as usize {
            return Err(Error::Invalid(
                "isosurface grid has more than 2³² nodes".into(),
            ));
        }
        if !(self.spacing.is_finite() && self.spacing > 0.0)
            || !self.origin.iter().all(|c| c.is_finite())
        {
            return Err(Error::Invalid(
                "isosurface grid needs a finite origin and a positive spacing".into(),
            ));
        }
        if let Some(i) = self.values.iter().position(|v| v.is_nan()) {
            return Err(Error::Invalid(format!("isosurface grid value {i} is NaN")));
        }
        Ok(())
    }
}

/// The six Freudenthal tetrahedra of a cell, as corner codes (bit 0 = +x,
/// bit 1 = +y, bit 2 = +z), all sharing the diagonal from corner 0 to 7.
const TETS: [[u8; 4]; 6] = [
    [0, 1, 3, 7],
    [0, 1, 5, 7],
    [0, 2, 3, 7],
    [0, 2, 6, 7],
    [0, 4, 5, 7],
    [0, 4, 6, 7],
];

/// Extracts the surface `value = iso` of `grid` (`value < iso` is inside).
///
/// Returns a closed, 2-manifold, outward-oriented mesh whenever the border
/// samples are all `≥ iso` (see the module docs); an empty mesh when nothing
/// is inside. Each vertex sits where the linear interpolant crosses `iso`
/// on its lattice edge. Deterministic regardless of the thread count.
pub fn extract_isosurface(grid: &ScalarGrid, iso: f64) -> Result<TriMesh> {
    grid.check()?;
    if !iso.is_finite() {
        return Err(Error::Invalid(format!(
            "isosurface level {iso} is not finite"
        )));
    }
    let v = &grid.values;
    let bits = Bits::from_fn(grid.dims, |idx| v[idx] < iso);
    march(&bits, |[i, j, k], d| {
        let (a, b) = (
            grid.index(i, j, k),
            grid.index(i + dx(d), j + dy(d), k + dz(d)),
        );
        let (va, vb) = (v[a], v[b]);
        // One end is < iso and the other ≥ iso, so va ≠ vb and t ∈ (0, 1].
        let t = ((iso - va) / (vb - va)).clamp(1e-9, 1.0 - 1e-9);
        let off = [dx(d), dy(d), dz(d)];
        let n = [i, j, k];
        std::array::from_fn(|c| grid.origin[c] + grid.spacing * (n[c] as f64 + t * off[c] as f64))
    })
}

/// The boundary of a set of grid nodes: the level ½ of their indicator
/// (1 at the nodes flagged in `inside`, `inside[i + dims[0]·(j + dims[1]·k)]`,
/// 0 elsewhere) by the same marching tetrahedra as [`extract_isosurface`],
/// so each vertex sits at the midpoint of a lattice edge between an inside
/// and an outside node. Node `(i, j, k)` is at `origin + spacing·(i, j, k)`.
/// Closed, 2-manifold and outward-oriented when no border node is inside;
/// empty when none is. This is how voxel occupancy (a carved visual hull)
/// becomes a watertight surface without a scalar field in memory.
pub fn extract_boundary(
    origin: [f64; 3],
    spacing: f64,
    dims: [usize; 3],
    inside: &[bool],
) -> Result<TriMesh> {
    let [nx, ny, nz] = dims;
    if nx < 2 || ny < 2 || nz < 2 {
        return Err(Error::Invalid(format!(
            "boundary grid {nx}×{ny}×{nz} needs at least 2 nodes along each axis"
        )));
    }
    if nx.checked_mul(ny).and_then(|v| v.checked_mul(nz)) != Some(inside.len()) {
        return Err(Error::Invalid(format!(
            "boundary grid {nx}×{ny}×{nz} has {} flags",
            inside.len()
        )));
    }
    if !(spacing.is_finite() && spacing > 0.0) || !origin.iter().all(|c| c.is_finite()) {
        return Err(Error::Invalid(
            "boundary grid needs a finite origin and a positive spacing".into(),
        ));
    }
    let bits = Bits::from_bools(dims, inside);
    march(&bits, |[i, j, k], d| {
        let n = [
            i as f64 + 0.5 * dx(d) as f64,
            j as f64 + 0.5 * dy(d) as f64,
            k as f64 + 0.5 * dz(d) as f64,
        ];
        std::array::from_fn(|c| origin[c] + spacing * n[c])
    })
}

#[inline]
fn dx(d: u8) -> usize {
    (d & 1) as usize
}
#[inline]
fn dy(d: u8) -> usize {
    (d >> 1 & 1) as usize
}
#[inline]
fn dz(d: u8) -> usize {
    (d >> 2 & 1) as usize
}

/// Triangles of one tetrahedron for one inside pattern, as lattice edges
/// `(lower corner, direction)` of the cell, outward-oriented, and their
/// number (0, 1 or 2).
type TetCase = ([[(u8, u8); 3]; 2], u8);

/// The marching-tetrahedra cases of every tetrahedron of [`TETS`]:
/// `[tet][pattern]`, pattern bit `m` set when the tet's corner `m` is
/// inside. Along each tet every corner's bits contain the previous one's,
/// so every tet edge is a lattice edge `(corner, direction)` with a
/// direction in `1..=7`. Orientation: away from the inside corners
/// (towards larger values).
fn tet_cases() -> [[TetCase; 16]; 6] {
    let pos = |c: u8| [(c & 1) as f64, (c >> 1 & 1) as f64, (c >> 2 & 1) as f64];
    let edge = |a: u8, b: u8| if a < b { (a, a ^ b) } else { (b, a ^ b) };
    let mid = |a: u8, b: u8| {
        let (p, q) = (pos(a), pos(b));
        [0, 1, 2].map(|k| 0.5 * (p[k] + q[k]))
    };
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
                    // One corner apart from the others: a triangle around it.
                    let (apex, others, apex_inside) = if ins.len() == 1 {
                        (ins[0], [outs[0], outs[1], outs[2]], true)
                    } else {
                        (outs[0], [ins[0], ins[1], ins[2]], false)
                    };
                    let mut tri = others.map(|o| edge(apex, o));
                    let q = others.map(|o| mid(apex, o));
                    let towards_apex = dot(normal(q), sub(pos(apex), centroid(&q))) > 0.0;
                    if towards_apex == apex_inside {
                        tri.swap(1, 2);
                    }
                    *case = ([tri, tri], 1);
                }
                2 => {
                    // The quad i0o0 – i0o1 – i1o1 – i1o0 is a cycle around the tet.
                    let (i0, i1, o0, o1) = (ins[0], ins[1], outs[0], outs[1]);
                    let quad = [edge(i0, o0), edge(i0, o1), edge(i1, o1), edge(i1, o0)];
                    let q = [mid(i0, o0), mid(i0, o1), mid(i1, o1), mid(i1, o0)];
                    let n = add(normal([q[0], q[1], q[2]]), normal([q[0], q[2], q[3]]));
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

/// The triangles of the six tetrahedra of a cell, in [`TETS`] order, for
/// each of the 256 inside patterns of its corners (bit `c` = corner `c`):
/// `tris[start[code]..start[code + 1]]`, each corner as the [`EdgeRef`] of
/// its lattice edge.
struct CellCases {
    start: [u16; 257],
    tris: Vec<[EdgeRef; 3]>,
}

/// A lattice edge `(corner, direction)` of a cell, decoded for
/// [`slab_triangles`]: the corner's row `r = corner >> 1` (bit 0: +y, bit
/// 1: +z) lies in window `win = r & 1` at crossing slot `slot = (r >> 1)·7
/// + direction − 1`, its first vertex id is `row_base[rb]` with `rb = r·7 +
/// direction − 1`, and its node is the cell's `i + dx`, `dx = corner & 1`.
#[derive(Clone, Copy)]
struct EdgeRef {
    win: u8,
    slot: u8,
    rb: u8,
    dx: u8,
}

impl EdgeRef {
    fn new((corner, dir): (u8, u8)) -> EdgeRef {
        let (r, d) = (corner >> 1, dir - 1);
        EdgeRef {
            win: r & 1,
            slot: (r >> 1) * 7 + d,
            rb: r * 7 + d,
            dx: corner & 1,
        }
    }
}

impl CellCases {
    fn new() -> CellCases {
        let cases = tet_cases();
        let mut start = [0u16; 257];
        let mut tris = Vec::new();
        for code in 0..256usize {
            start[code] = tris.len() as u16;
            for (t, tet) in TETS.iter().enumerate() {
                let pattern = (0..4).fold(0u8, |p, m| p | ((code >> tet[m]) as u8 & 1) << m);
                let (tt, n) = &cases[t][pattern as usize];
                tris.extend(tt[..*n as usize].iter().map(|t| t.map(EdgeRef::new)));
            }
        }
        start[256] = tris.len() as u16;
        CellCases { start, tris }
    }

    #[inline]
    fn of(&self, code: u8) -> &[[EdgeRef; 3]] {
        &self.tris[self.start[code as usize] as usize..self.start[code as usize + 1] as usize]
    }
}

/// Inside flags of a grid's nodes packed 64 per word, row by row
/// (`words[(j + ny·k)·per_row + i/64]`, bit `i % 64`).
struct Bits {
    dims: [usize; 3],
    per_row: usize,
    words: Vec<u64>,
}

impl Bits {
    fn from_fn(dims: [usize; 3], inside: impl Fn(usize) -> bool + Sync) -> Bits {
        let [nx, ny, nz] = dims;
        let per_row = nx.div_ceil(64);
        let mut words = vec![0u64; per_row * ny * nz];
        words
            .par_chunks_mut(per_row)
            .enumerate()
            .for_each(|(r, w)| {
                for i in 0..nx {
                    w[i / 64] |= (inside(r * nx + i) as u64) << (i % 64);
                }
            });
        Bits {
            dims,
            per_row,
            words,
        }
    }

    /// [`Bits::from_fn`] of a slice of flags, eight at a time: the flags'
    /// bytes (0 or 1) gathered into one byte by a product by
    /// `Σ_i 2^(56 − 7i)`, which moves bit `8i` to `56 + i` with no two
    /// partial products on one bit.
    fn from_bools(dims: [usize; 3], inside: &[bool]) -> Bits {
        let [nx, ny, nz] = dims;
        let per_row = nx.div_ceil(64);
        let mut words = vec![0u64; per_row * ny * nz];
        words
            .par_chunks_mut(per_row)
            .zip(inside.par_chunks(nx))
            .for_each(|(w, row)| {
                for (o, chunk) in w.iter_mut().zip(row.chunks(64)) {
                    let mut word = 0u64;
                    let mut eights = chunk.chunks_exact(8);
                    for (b, eight) in eights.by_ref().enumerate() {
                        let flags: [bool; 8] = eight.try_into().expect("8 flags");
                        let x = u64::from_le_bytes(flags.map(u8::from));
                        word |= (x.wrapping_mul(0x0102_0408_1020_4080) >> 56) << (8 * b);
                    }
                    let done = chunk.len() - eights.remainder().len();
                    for (i, &f) in eights.remainder().iter().enumerate() {
                        word |= (f as u64) << (done + i);
                    }
                    *o = word;
                }
            });
        Bits {
            dims,
            per_row,
            words,
        }
    }

    fn row(&self, j: usize, k: usize) -> &[u64] {
        let r = (j + self.dims[1] * k) * self.per_row;
        &self.words[r..r + self.per_row]
    }

    /// Word `w` of the row shifted so bit `i` holds node `i + dx`.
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
        if j + dy(d) >= ny || k + dz(d) >= nz {
            out.fill(0);
            return;
        }
        let (a, b) = (self.row(j, k), self.row(j + dy(d), k + dz(d)));
        let valid = nx - dx(d);
        for (w, o) in out.iter_mut().enumerate() {
            let mut x = a[w] ^ Self::shifted(b, w, dx(d));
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

/// Marching tetrahedra over the inside bits: only the cells whose corners
/// disagree are visited (found word by word); vertices are numbered by
/// lattice edge in the order `(z, y, direction, x)` and found by counting
/// crossing bits, so nothing is hashed and the result does not depend on
/// the thread count. `vertex(node, direction)` places the vertex of the
/// lattice edge from `node` to `node + direction`.
///
/// Three passes over `z` slabs in parallel, each with its own buffers:
/// crossing counts per row and direction (their prefix sums are every
/// row's first vertex id), the vertices written in place, and the
/// triangles, whose vertex ids come from running popcounts of the crossing
/// words of the cell's four corner rows. The triangle pass slides along
/// `y`, so each row's crossings are found once per slab. Rows without an
/// inside node next to them are skipped. Hardware `popcnt` is used where
/// the CPU has it (runtime detection; same results).
fn march(bits: &Bits, vertex: impl Fn([usize; 3], u8) -> [f64; 3] + Sync) -> Result<TriMesh> {
    let [_, ny, nz] = bits.dims;
    let popcnt = has_popcnt();
    // Crossing counts per (row, direction), then global bases in vertex order.
    let mut counts = vec![[0u32; 7]; ny * nz];
    counts
        .par_chunks_mut(ny)
        .enumerate()
        .for_each_init(Vec::new, |buf, (k, slab)| {
            with_popcnt(popcnt, || slab_counts(bits, k, slab, buf))
        });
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
            "the isosurface has more than 2³² vertices".into(),
        ));
    }
    // Each slab's vertices, in place.
    let mut positions = vec![[0.0f64; 3]; total as usize];
    let mut slabs = Vec::with_capacity(nz);
    let mut rest = positions.as_mut_slice();
    for k in 0..nz {
        let end = if k + 1 < nz {
            base[(k + 1) * ny][0] as usize
        } else {
            total as usize
        };
        let (slab, tail) = rest.split_at_mut(end - base[k * ny][0] as usize);
        slabs.push(slab);
        rest = tail;
    }
    slabs
        .into_par_iter()
        .enumerate()
        .for_each_init(Vec::new, |buf, (k, out)| {
            slab_vertices(bits, k, out, buf, &vertex)
        });
    let cases = CellCases::new();
    let triangles: Vec<Vec<[u32; 3]>> = (0..nz - 1)
        .into_par_iter()
        .map_init(SlabWindows::default, |win, k| {
            with_popcnt(popcnt, || slab_triangles(bits, &cases, &base, k, win))
        })
        .collect();
    TriMesh::new(positions, triangles.concat())
}

/// Whether this CPU has the `popcnt` instruction.
fn has_popcnt() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        is_x86_feature_detected!("popcnt")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Runs `f` (inlined) compiled with `popcnt` when `popcnt` is set (which
/// only [`has_popcnt`] does), so its `count_ones` become one instruction.
#[inline(always)]
fn with_popcnt<T>(popcnt: bool, f: impl FnOnce() -> T) -> T {
    #[cfg(target_arch = "x86_64")]
    if popcnt {
        #[target_feature(enable = "popcnt")]
        fn run<T>(f: impl FnOnce() -> T) -> T {
            f()
        }
        // SAFETY: `popcnt` comes from `has_popcnt`: the CPU has it.
        return unsafe { run(f) };
    }
    let _ = popcnt;
    f()
}

/// Whether row `(j, k)` or the row of its lattice edges in direction `d`
/// can hold a crossing (one of them has an inside node).
#[inline(always)]
fn row_pair_empty(bits: &Bits, j: usize, k: usize, d: u8) -> bool {
    let [_, ny, nz] = bits.dims;
    if j + dy(d) >= ny || k + dz(d) >= nz {
        return true;
    }
    let zero = |r: &[u64]| r.iter().all(|&w| w == 0);
    zero(bits.row(j, k)) && zero(bits.row(j + dy(d), k + dz(d)))
}

/// The crossing counts of slab `k`'s rows, per direction.
#[inline(always)]
fn slab_counts(bits: &Bits, k: usize, out: &mut [[u32; 7]], buf: &mut Vec<u64>) {
    buf.resize(bits.per_row, 0);
    for (j, c) in out.iter_mut().enumerate() {
        for d in 1..=7u8 {
            c[d as usize - 1] = if row_pair_empty(bits, j, k, d) {
                0
            } else {
                bits.crossings(j, k, d, buf);
                buf.iter().map(|w| w.count_ones()).sum()
            };
        }
    }
}

/// The vertices of slab `k`'s lattice edges, in vertex order, into `out`.
fn slab_vertices(
    bits: &Bits,
    k: usize,
    out: &mut [[f64; 3]],
    buf: &mut Vec<u64>,
    vertex: &impl Fn([usize; 3], u8) -> [f64; 3],
) {
    buf.resize(bits.per_row, 0);
    let mut o = 0;
    for j in 0..bits.dims[1] {
        for d in 1..=7u8 {
            if row_pair_empty(bits, j, k, d) {
                continue;
            }
            bits.crossings(j, k, d, buf);
            for (w, &word) in buf.iter().enumerate() {
                let mut x = word;
                while x != 0 {
                    let i = w * 64 + x.trailing_zeros() as usize;
                    x &= x - 1;
                    out[o] = vertex([i, j, k], d);
                    o += 1;
                }
            }
        }
    }
    debug_assert_eq!(o, out.len());
}

/// The crossing words of the rows `(j, k)` and `(j, k + 1)` for the seven
/// directions, with their running popcounts (`prefix[s + w]` counts the
/// crossings of words `0..w` of slot `s`), for the vertex ids of the
/// cells between `y = j − 1, j` and `y = j, j + 1`. `j` is `usize::MAX`
/// while the window holds nothing.
struct Window {
    j: usize,
    cross: Vec<u64>,
    prefix: Vec<u32>,
}

impl Window {
    fn fill(&mut self, bits: &Bits, j: usize, k: usize) {
        let pr = bits.per_row;
        self.cross.resize(2 * 7 * pr, 0);
        self.prefix.resize(2 * 7 * pr, 0);
        for dzk in 0..2 {
            for d in 0..7 {
                let slot = (dzk * 7 + d) * pr;
                let cross = &mut self.cross[slot..slot + pr];
                if row_pair_empty(bits, j, k + dzk, d as u8 + 1) {
                    cross.fill(0);
                } else {
                    bits.crossings(j, k + dzk, d as u8 + 1, cross);
                }
                let mut run = 0;
                for (p, c) in self.prefix[slot..slot + pr].iter_mut().zip(cross.iter()) {
                    *p = run;
                    run += c.count_ones();
                }
            }
        }
        self.j = j;
    }
}

/// The two [`Window`]s a slab's triangle pass slides along `y`.
struct SlabWindows {
    lo: Window,
    hi: Window,
}

impl Default for SlabWindows {
    fn default() -> Self {
        let empty = || Window {
            j: usize::MAX,
            cross: Vec::new(),
            prefix: Vec::new(),
        };
        SlabWindows {
            lo: empty(),
            hi: empty(),
        }
    }
}

/// The triangles of the cells between `z = k` and `z = k + 1`, in the
/// order `(y, x, tetrahedron)`.
#[inline(always)]
fn slab_triangles(
    bits: &Bits,
    cases: &CellCases,
    base: &[[u32; 7]],
    k: usize,
    win: &mut SlabWindows,
) -> Vec<[u32; 3]> {
    let [nx, ny, _] = bits.dims;
    let pr = bits.per_row;
    let mut tris = Vec::new();
    let mut any = vec![0u64; pr];
    let mut all = vec![0u64; pr];
    win.lo.j = usize::MAX;
    win.hi.j = usize::MAX;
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
        // Rows y = j and y = j + 1 of both z; the upper one of the last
        // cell row is this one's lower.
        if win.lo.j != j {
            if win.hi.j == j {
                std::mem::swap(&mut win.lo, &mut win.hi);
            } else {
                win.lo.fill(bits, j, k);
            }
        }
        if win.hi.j != j + 1 {
            win.hi.fill(bits, j + 1, k);
        }
        let cross = [&win.lo.cross[..], &win.hi.cross[..]];
        let prefix = [&win.lo.prefix[..], &win.hi.prefix[..]];
        // The first vertex id of each corner row's edges (row r: bit 0
        // +y, bit 1 +z), per direction: `row_base[r·7 + direction − 1]`.
        let row_base: [u32; 28] =
            std::array::from_fn(|e| base[j + (e / 7 & 1) + ny * (k + (e / 14))][e % 7]);
        // The vertex id of lattice edge `e` of cell `i`: the row's first id
        // and the crossings before node `i + dx` in that row, from the
        // window's running popcounts.
        let id = |e: EdgeRef, i: usize| -> u32 {
            let x = i + e.dx as usize;
            let q = e.slot as usize * pr + x / 64;
            let w = (e.win & 1) as usize;
            let below = cross[w][q] & ((1u64 << (x % 64)) - 1);
            row_base[e.rb as usize] + prefix[w][q] + below.count_ones()
        };
        let bit = |r: usize, i: usize| rows[r][i / 64] >> (i % 64) & 1 == 1;
        for w in 0..pr {
            // Cell i mixes inside and outside corners.
            let mut m =
                (any[w] | Bits::shifted(&any, w, 1)) & !(all[w] & Bits::shifted(&all, w, 1));
            let first = w * 64;
            if nx - 1 <= first {
                m = 0;
            } else if nx - 1 - first < 64 {
                m &= (1u64 << (nx - 1 - first)) - 1;
            }
            while m != 0 {
                let i = first + m.trailing_zeros() as usize;
                m &= m - 1;
                let mut code = 0u8;
                for c in 0..8 {
                    code |= (bit(c >> 1, i + (c & 1)) as u8) << c;
                }
                for &[a, b, c] in cases.of(code) {
                    tris.push([id(a, i), id(b, i), id(c, i)]);
                }
            }
        }
    }
    tris
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn normal(q: [[f64; 3]; 3]) -> [f64; 3] {
    let (u, v) = (sub(q[1], q[0]), sub(q[2], q[0]));
    [
        u[1] * v[2] - u[2] * v[1],
        u[2] * v[0] - u[0] * v[2],
        u[0] * v[1] - u[1] * v[0],
    ]
}
fn centroid(q: &[[f64; 3]; 3]) -> [f64; 3] {
    std::array::from_fn(|c| (q[0][c] + q[1][c] + q[2][c]) / 3.0)
}
