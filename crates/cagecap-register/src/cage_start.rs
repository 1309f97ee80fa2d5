//! Motion-aware start cages for small vertex budgets (beyond the book).
//!
//! With fixed mean value weights (Savoye 2014, §3.3) and every vertex
//! constrained, the conversion error depends on the rest cage `C` alone:
//!
//! `R(C) = Σ_f ‖(I − P_{W(C)}) A_f‖²_Ω`,  `P_W = W (WᵀΩW)⁻¹ WᵀΩ`
//!
//! (the objective of [`crate::cage_fit::place_cage`], evaluated by
//! [`FitResidual`]).
//! [`crate::cage_fit::place_cage`] only moves vertices, so it keeps the
//! connectivity that the purely geometric decimation of
//! [`cagecap_cage::automatic_cage`] chose. [`motion_aware_decimation`]
//! chooses that connectivity from the motion instead: starting from a finer
//! valid cage, each step collapses one edge (Hoppe 1996's edge collapse),
//! picking among the few cheapest valid collapses by quadric error
//! (Garland & Heckbert 1997) the one whose cage has the lowest `R`, so the
//! vertex budget goes where the frames need it (joints, legs, neck) and the
//! rigid parts get few vertices. After the decimation, edge flips that
//! lower `R` change the connectivity at the same vertex count.
//! [`start_cage`] builds the finer cage with the automatic pipeline at the
//! target's offset and margin, and decimates it; the result is the start
//! for [`crate::cage_fit::place_cage`].
//!
//! Measured (E_RMS at 100 / 5 / 1 % constraints after placement with its
//! default effort, mean value coordinates, 1 500 samples; release test
//! `--ignored` of `tests/cage_start.rs`): horse-gallop N = 40, automatic
//! cage 11.54 / 13.19 / 17.80, this start 8.54 / 9.84 / 14.42; crane
//! N = 40, 17.69 / 18.86 / 20.76 against 12.23 / 13.09 / 15.20; N = 141
//! (finer cage of 221): horse-gallop 4.40 / 5.36 / 11.24 against 3.80 /
//! 4.73 / 10.68, crane 4.92 / 5.15 / 9.09 against 4.35 / 4.62 / 8.95. The
//! cost is in the decimation (about 0.75 s per collapse-step and 100
//! candidate cages at N = 141 under a shared host's load). The greedy
//! choice is not smooth in its settings: horse-gallop 40 placed at 100 %
//! from finer cages of 80 / 100 / 120 / 140 / 160 vertices (600 samples in
//! the decimation where marked) gave 10.74, 10.00†, 9.10 (9.55†), 10.08†,
//! 9.70 without flips and 9.89†, 9.77†, 9.64† (100 / 120 / 140) with
//! them; 4 candidates instead of 8 gave 10.20, 24 from 80 gave 11.28.
//! Flips always lower the start's `R` (horse 40: 11.29 → 10.97), less
//! reliably the placed result.
//!
//! Every intermediate cage stays valid: a collapse is taken only when it
//! keeps the mesh a closed 2-manifold (link condition, Dey et al. 1999),
//! flips or folds no face and makes no sliver, creates no self-intersection
//! (all face pairs checked, [`cagecap_cage::self_intersections`]), keeps
//! every rest template vertex inside (the generalized winding number,
//! Jacobson et al. 2013, of the closed surface old ring − new ring is 0 at
//! every template vertex) and at least the margin away from the new faces.
//!
//! Deterministic: candidates in a total order (cost, then vertex indices),
//! candidates evaluated independently, ties to the earlier candidate.

use crate::cage_fit::FitResidual;
use crate::{Error, Result};
use cagecap_cage::{AutocageOptions, Cage, automatic_cage};
use cagecap_cage::{enclosure, self_intersections};
use cagecap_geom::TriMesh;
use cagecap_geom::bvh::closest_point_on_triangle;
use glam::DVec3;
use rayon::prelude::*;

/// Parameters of [`motion_aware_decimation`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DecimationOptions {
    /// Vertex count to reach.
    pub vertices: usize,
    /// Smallest allowed distance from a rest template vertex to a new cage
    /// face (absolute); the start cage's own smallest distance is used if
    /// it is already closer.
    pub margin: f64,
    /// Valid collapses, cheapest by quadric error first, whose `R` is
    /// evaluated per step (1 is plain quadric decimation).
    pub candidates: usize,
    /// Passes of edge flips that lower `R` after the decimation (0: none).
    pub flip_passes: usize,
}

/// What [`motion_aware_decimation`] did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DecimationReport {
    /// Vertices of the start cage.
    pub start_vertices: usize,
    /// Vertices of the result.
    pub vertices: usize,
    /// Residual evaluations (cages whose weights were computed).
    pub evaluations: usize,
    /// Collapses turned down by the validity checks.
    pub rejected: usize,
    /// Edge flips made after the decimation.
    pub flips: usize,
    /// `R` of the start cage, in E_RMS units ([`FitResidual::e_rms`]).
    pub objective_before: f64,
    /// `R` of the result, same units.
    pub objective_after: f64,
    /// Wall seconds.
    pub seconds: f64,
}

/// Symmetric 4×4 plane quadric `Σ area · (n, −n·x)(n, −n·x)ᵀ` (Garland &
/// Heckbert 1997), upper triangle row by row.
type Quadric = [f64; 10];

fn face_quadric(p: [DVec3; 3]) -> Quadric {
    let c = (p[1] - p[0]).cross(p[2] - p[0]);
    let len = c.length();
    if len == 0.0 {
        return [0.0; 10];
    }
    let n = c / len;
    let d = -n.dot(p[0]);
    let area = 0.5 * len;
    let v = [n.x, n.y, n.z, d];
    let mut q = [0.0; 10];
    let mut k = 0;
    for i in 0..4 {
        for j in i..4 {
            q[k] = area * v[i] * v[j];
            k += 1;
        }
    }
    q
}

fn quadric_cost(q: &Quadric, p: DVec3) -> f64 {
    let v = [p.x, p.y, p.z, 1.0];
    let mut sum = 0.0;
    let mut k = 0;
    for i in 0..4 {
        for j in i..4 {
            let f = if i == j { 1.0 } else { 2.0 };
            sum += f * q[k] * v[i] * v[j];
            k += 1;
        }
    }
    sum.max(0.0)
}

/// The minimizer of the quadric, when its 3×3 part is well conditioned.
fn quadric_optimum(q: &Quadric) -> Option<DVec3> {
    let m = glam::DMat3::from_cols(
        DVec3::new(q[0], q[1], q[2]),
        DVec3::new(q[1], q[4], q[5]),
        DVec3::new(q[2], q[5], q[7]),
    );
    let det = m.determinant();
    let scale = (q[0] + q[4] + q[7]).powi(3);
    if !(det.abs() > 1e-6 * scale) {
        return None;
    }
    let p = m.inverse() * -DVec3::new(q[3], q[6], q[8]);
    p.is_finite().then_some(p)
}

/// `4√3·area / Σ e²`: 1 for an equilateral triangle, 0 for a degenerate one.
fn quality(p: [DVec3; 3]) -> f64 {
    let e2 = (p[1] - p[0]).length_squared()
        + (p[2] - p[1]).length_squared()
        + (p[0] - p[2]).length_squared();
    if e2 == 0.0 {
        return 0.0;
    }
    2.0 * 3f64.sqrt() * (p[1] - p[0]).cross(p[2] - p[0]).length() / e2
}

/// Smallest quality of a face made by a collapse.
const MIN_QUALITY: f64 = 0.05;

/// Signed solid angle of triangle `t` seen from `q` (Van Oosterom &
/// Strackee 1983), over 4π.
fn solid_angle(t: [DVec3; 3], q: DVec3) -> f64 {
    let (a, b, c) = (t[0] - q, t[1] - q, t[2] - q);
    let (la, lb, lc) = (a.length(), b.length(), c.length());
    let num = a.dot(b.cross(c));
    let den = la * lb * lc + a.dot(b) * lc + b.dot(c) * la + c.dot(a) * lb;
    2.0 * num.atan2(den) / (4.0 * std::f64::consts::PI)
}

/// Six times the signed volume of tetrahedron `abcd`.
fn orient(a: DVec3, b: DVec3, c: DVec3, d: DVec3) -> f64 {
    (b - a).cross(c - a).dot(d - a)
}

/// A cage under decimation: positions, faces and accumulated quadrics.
struct Work {
    pos: Vec<DVec3>,
    tris: Vec<[u32; 3]>,
    quadrics: Vec<Quadric>,
}

/// One collapse: edge `(a, b)`, `b` removed and `a` moved to `p`.
#[derive(Debug, Clone, Copy)]
struct Collapse {
    a: u32,
    b: u32,
    p: DVec3,
}

impl Work {
    fn corners(&self, t: [u32; 3]) -> [DVec3; 3] {
        t.map(|i| self.pos[i as usize])
    }

    /// Faces around each vertex.
    fn vertex_faces(&self) -> Vec<Vec<usize>> {
        let mut vf = vec![Vec::new(); self.pos.len()];
        for (f, t) in self.tris.iter().enumerate() {
            for &v in t {
                vf[v as usize].push(f);
            }
        }
        vf
    }

    /// The compact cage after `c`: `b`'s faces go to `a`, the two faces of
    /// the edge vanish, the vertices after `b` shift down by one.
    fn collapsed(&self, c: &Collapse) -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
        let remap = |v: u32| -> u32 {
            let v = if v == c.b { c.a } else { v };
            if v > c.b { v - 1 } else { v }
        };
        let tris = self
            .tris
            .iter()
            .filter(|t| !(t.contains(&c.a) && t.contains(&c.b)))
            .map(|t| t.map(remap))
            .collect();
        let pos = self
            .pos
            .iter()
            .enumerate()
            .filter(|&(i, _)| i != c.b as usize)
            .map(|(i, &p)| if i == c.a as usize { c.p } else { p }.to_array())
            .collect();
        (pos, tris)
    }

    /// Whether collapse `c` keeps the cage valid around `rest` (module docs).
    fn valid(
        &self,
        c: &Collapse,
        vf: &[Vec<usize>],
        rest: &[DVec3],
        margin: f64,
    ) -> Option<(Vec<[f64; 3]>, Vec<[u32; 3]>)> {
        let (a, b) = (c.a as usize, c.b as usize);
        // Link condition: the only common neighbours of a and b are the
        // apexes of the edge's two faces.
        let neighbours = |v: usize| -> Vec<u32> {
            let mut n: Vec<u32> = vf[v]
                .iter()
                .flat_map(|&f| self.tris[f])
                .filter(|&u| u as usize != v)
                .collect();
            n.sort_unstable();
            n.dedup();
            n
        };
        let (na, nb) = (neighbours(a), neighbours(b));
        let common = na.iter().filter(|u| nb.binary_search(u).is_ok()).count();
        let edge_faces: Vec<usize> = vf[a]
            .iter()
            .copied()
            .filter(|&f| self.tris[f].contains(&c.b))
            .collect();
        if edge_faces.len() != 2 || common != 2 || self.pos.len() <= 4 {
            return None;
        }
        // Old ring (faces of a or b) and the new faces it becomes.
        let mut ring: Vec<usize> = vf[a].iter().chain(&vf[b]).copied().collect();
        ring.sort_unstable();
        ring.dedup();
        let mut old_faces = Vec::with_capacity(ring.len());
        let mut new_faces = Vec::with_capacity(ring.len());
        for &f in &ring {
            let t = self.tris[f];
            let old = self.corners(t);
            old_faces.push(old);
            if edge_faces.contains(&f) {
                continue;
            }
            let new = t.map(|v| {
                if v == c.a || v == c.b {
                    c.p
                } else {
                    self.pos[v as usize]
                }
            });
            let (n0, n1) = (
                (old[1] - old[0]).cross(old[2] - old[0]),
                (new[1] - new[0]).cross(new[2] - new[0]),
            );
            // No flip, no fold past ~78°, no sliver.
            if n0.dot(n1) <= 0.2 * n0.length() * n1.length() || quality(new) < MIN_QUALITY {
                return None;
            }
            new_faces.push(new);
        }
        let (pos, tris) = self.collapsed(c);
        let moved = if c.a > c.b { c.a - 1 } else { c.a };
        let tets: Vec<[DVec3; 4]> = old_faces.iter().map(|f| [c.p, f[0], f[1], f[2]]).collect();
        if !admissible(
            &pos,
            &tris,
            &[moved],
            &old_faces,
            &new_faces,
            &tets,
            rest,
            margin,
        ) {
            return None;
        }
        Some((pos, tris))
    }
}

/// Whether a local change of a valid cage keeps it valid (module docs): the
/// changed cage `pos`, `tris`, whose faces `old_faces` (old positions) were
/// replaced by `new_faces` around the vertices `moved`, the region swept
/// between them being the union of the tetrahedra `tets`.
#[allow(clippy::too_many_arguments)]
fn admissible(
    pos: &[[f64; 3]],
    tris: &[[u32; 3]],
    moved: &[u32],
    old_faces: &[[DVec3; 3]],
    new_faces: &[[DVec3; 3]],
    tets: &[[DVec3; 4]],
    rest: &[DVec3],
    margin: f64,
) -> bool {
    // Dihedral folds between new faces and their neighbours are caught by
    // the self-intersection test below only when they cross; require
    // neighbouring normals within ~165°.
    let normal = |t: [u32; 3]| {
        let p = t.map(|i| DVec3::from_array(pos[i as usize]));
        (p[1] - p[0]).cross(p[2] - p[0]).normalize()
    };
    let around: Vec<usize> = (0..tris.len())
        .filter(|&f| moved.iter().any(|m| tris[f].contains(m)))
        .collect();
    for &f in &around {
        let t = tris[f];
        for k in 0..3 {
            let (u, v) = (t[k], t[(k + 1) % 3]);
            if let Some(g) = tris
                .iter()
                .position(|s| (0..3).any(|j| s[j] == v && s[(j + 1) % 3] == u))
                && normal(t).dot(normal(tris[g])) < -0.966
            {
                return false;
            }
        }
    }
    if !self_intersections(&pos, &tris).is_empty() {
        return false;
    }
    // Enclosure: the winding number of old ring − new ring is 0 at every
    // template vertex. That closed surface bounds the chain of cone
    // tetrahedra `tets`, so only a vertex in one of them can have
    // a non-zero winding number; those (with a tolerance) get the exact
    // solid angles. Then the margin to the new faces.
    let tets: Vec<([DVec3; 4], f64)> = tets
        .iter()
        .map(|&t| (t, orient(t[0], t[1], t[2], t[3])))
        .collect();
    let scale = tets.iter().map(|t| t.1.abs()).fold(0.0, f64::max);
    let tol = 1e-9 * scale.max(f64::MIN_POSITIVE);
    let in_tet = |q: DVec3| {
        tets.iter().any(|(t, vol)| {
            let s = vol.signum();
            let faces = [
                orient(q, t[1], t[2], t[3]),
                orient(t[0], q, t[2], t[3]),
                orient(t[0], t[1], q, t[3]),
                orient(t[0], t[1], t[2], q),
            ];
            faces.iter().all(|&d| s * d >= -tol)
        })
    };
    let boxes: Vec<(DVec3, DVec3)> = new_faces
        .iter()
        .map(|t| {
            let m = DVec3::splat(margin);
            (t[0].min(t[1]).min(t[2]) - m, t[0].max(t[1]).max(t[2]) + m)
        })
        .collect();
    let (mut lo, mut hi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
    for p in old_faces.iter().flatten() {
        lo = lo.min(*p);
        hi = hi.max(*p);
    }
    for p in new_faces.iter().flatten() {
        lo = lo.min(*p);
        hi = hi.max(*p);
    }
    lo -= DVec3::splat(margin);
    hi += DVec3::splat(margin);
    let m2 = margin * margin;
    let bad = rest.par_iter().any(|&q| {
        if q.cmplt(lo).any() || q.cmpgt(hi).any() {
            return false;
        }
        if in_tet(q) {
            let w: f64 = old_faces.iter().map(|&t| solid_angle(t, q)).sum::<f64>()
                - new_faces.iter().map(|&t| solid_angle(t, q)).sum::<f64>();
            if w.abs() > 0.5 {
                return true;
            }
        }
        new_faces.iter().zip(&boxes).any(|(t, (blo, bhi))| {
            if q.cmplt(*blo).any() || q.cmpgt(*bhi).any() {
                return false;
            }
            let (cp, _) = closest_point_on_triangle(q.to_array(), t.map(|p| p.to_array()));
            (DVec3::from_array(cp) - q).length_squared() < m2
        })
    });
    !bad
}

/// Flips the edges of `cage` that lower `R` (connectivity changes at a fixed
/// vertex count), in passes over the edges in index order, each flip taken
/// when it keeps the cage valid ([`admissible`]) and lowers `R` by more than
/// 10⁻⁶ of it; stops after `passes` passes or a pass without a flip.
/// Returns the cage, its `R` and the flips made.
fn flip_edges(
    cage: Cage,
    mut r: f64,
    rest: &[DVec3],
    residual: &FitResidual,
    margin: f64,
    passes: usize,
    evaluations: &mut usize,
) -> Result<(Cage, f64, usize)> {
    let mut current = cage;
    let mut flips = 0;
    for _ in 0..passes {
        let mut changed = false;
        let mut edges: Vec<(u32, u32)> = current
            .triangles()
            .iter()
            .flat_map(|t| (0..3).map(move |k| (t[k], t[(k + 1) % 3])))
            .filter(|&(u, v)| u < v)
            .collect();
        edges.sort_unstable();
        for (u, v) in edges {
            let tris = current.triangles();
            let pos: Vec<DVec3> = current
                .positions()
                .iter()
                .map(|&p| DVec3::from_array(p))
                .collect();
            // Faces (u, v, x) and (v, u, y), rotated so the edge comes first.
            let find = |a: u32, b: u32| {
                tris.iter().enumerate().find_map(|(f, t)| {
                    (0..3)
                        .find(|&k| t[k] == a && t[(k + 1) % 3] == b)
                        .map(|k| (f, t[(k + 2) % 3]))
                })
            };
            let (Some((f1, x)), Some((f2, y))) = (find(u, v), find(v, u)) else {
                continue;
            };
            if x == y || tris.iter().any(|t| t.contains(&x) && t.contains(&y)) {
                continue;
            }
            let (n1, n2) = ([u, y, x], [v, x, y]);
            let corners = |t: [u32; 3]| t.map(|i| pos[i as usize]);
            let old_faces = [corners(tris[f1]), corners(tris[f2])];
            let new_faces = [corners(n1), corners(n2)];
            let sum = {
                let n = |t: [DVec3; 3]| (t[1] - t[0]).cross(t[2] - t[0]);
                n(old_faces[0]) + n(old_faces[1])
            };
            let ok = new_faces.iter().all(|t| {
                let n = (t[1] - t[0]).cross(t[2] - t[0]);
                n.dot(sum) > 0.2 * n.length() * sum.length() && quality(*t) >= MIN_QUALITY
            });
            if !ok {
                continue;
            }
            let mut new_tris = tris.to_vec();
            new_tris[f1] = n1;
            new_tris[f2] = n2;
            let p = current.positions();
            let tets = [[
                pos[u as usize],
                pos[v as usize],
                pos[x as usize],
                pos[y as usize],
            ]];
            if !admissible(
                p,
                &new_tris,
                &[u, v, x, y],
                &old_faces,
                &new_faces,
                &tets,
                rest,
                margin,
            ) {
                continue;
            }
            let Ok((flipped, _)) = Cage::new(TriMesh::new(p.to_vec(), new_tris)?) else {
                continue;
            };
            *evaluations += 1;
            let rf = residual.evaluate(&flipped)?;
            if rf < r * (1.0 - 1e-6) {
                current = flipped;
                r = rf;
                flips += 1;
                changed = true;
            }
        }
        if !changed {
            break;
        }
    }
    Ok((current, r, flips))
}

/// Decimates `cage` to `options.vertices` vertices by edge collapses chosen
/// from the motion (module docs): per step the `options.candidates`
/// cheapest valid collapses by quadric error (optimal, midpoint or endpoint
/// position, the cheapest valid one per edge) are evaluated with
/// `residual`, and the one with the lowest `R` is taken. `cage` must
/// enclose `rest` (the rest template) without self-intersections. Fails
/// with [`Error::Invalid`] when no valid collapse is left before the
/// target count, or the start cage is not valid around `rest`.
pub fn motion_aware_decimation(
    cage: &Cage,
    rest: &[[f64; 3]],
    residual: &FitResidual,
    options: &DecimationOptions,
) -> Result<(Cage, DecimationReport)> {
    let start = std::time::Instant::now();
    if !(options.margin >= 0.0 && options.margin.is_finite()) {
        return Err(Error::Invalid(format!(
            "start cage: margin {} must be finite and ≥ 0",
            options.margin
        )));
    }
    if options.vertices < 4 || options.candidates == 0 {
        return Err(Error::Invalid(format!(
            "start cage: {} vertices and {} candidates asked (need ≥ 4 and ≥ 1)",
            options.vertices, options.candidates
        )));
    }
    let enc = enclosure(cage, rest);
    if !enc.encloses_all() {
        return Err(Error::Invalid(format!(
            "start cage: {} of {} template vertices lie outside the cage",
            enc.outside.len(),
            enc.total
        )));
    }
    if !self_intersections(cage.positions(), cage.triangles()).is_empty() {
        return Err(Error::Invalid(
            "start cage: the cage intersects itself".into(),
        ));
    }
    let margin = options.margin.min(enc.min_margin);
    let rest_v: Vec<DVec3> = rest.iter().map(|&p| DVec3::from_array(p)).collect();
    let mut work = Work {
        pos: cage
            .positions()
            .iter()
            .map(|&p| DVec3::from_array(p))
            .collect(),
        tris: cage.triangles().to_vec(),
        quadrics: vec![[0.0; 10]; cage.vertex_count()],
    };
    for t in &work.tris {
        let q = face_quadric(work.corners(*t));
        for &v in t {
            let acc = &mut work.quadrics[v as usize];
            acc.iter_mut().zip(&q).for_each(|(a, b)| *a += b);
        }
    }
    let before = residual.evaluate(cage)?;
    let mut current = cage.clone();
    let mut current_r = before;
    let (mut evaluations, mut rejected) = (1, 0);
    while work.pos.len() > options.vertices {
        let vf = work.vertex_faces();
        let mut edges: Vec<(u32, u32)> = work
            .tris
            .iter()
            .flat_map(|t| (0..3).map(move |k| (t[k].min(t[(k + 1) % 3]), t[k].max(t[(k + 1) % 3]))))
            .collect();
        edges.sort_unstable();
        edges.dedup();
        // Candidate positions per edge, cheapest first (cost, a, b, kind).
        let mut list: Vec<(f64, u32, u32, usize, DVec3)> = Vec::new();
        for &(a, b) in &edges {
            let mut q = work.quadrics[a as usize];
            q.iter_mut()
                .zip(&work.quadrics[b as usize])
                .for_each(|(x, y)| *x += y);
            let (pa, pb) = (work.pos[a as usize], work.pos[b as usize]);
            let mut spots = vec![0.5 * (pa + pb), pa, pb];
            if let Some(o) = quadric_optimum(&q) {
                spots.insert(0, o);
            }
            for (k, p) in spots.into_iter().enumerate() {
                list.push((quadric_cost(&q, p), a, b, k, p));
            }
        }
        list.sort_by(|x, y| {
            x.0.total_cmp(&y.0)
                .then(x.1.cmp(&y.1))
                .then(x.2.cmp(&y.2))
                .then(x.3.cmp(&y.3))
        });
        let mut chosen: Vec<(Collapse, Vec<[f64; 3]>, Vec<[u32; 3]>)> = Vec::new();
        let mut done: Vec<(u32, u32)> = Vec::new();
        for &(_, a, b, _, p) in &list {
            if chosen.len() >= options.candidates {
                break;
            }
            if done.contains(&(a, b)) {
                continue;
            }
            let c = Collapse { a, b, p };
            match work.valid(&c, &vf, &rest_v, margin) {
                Some((pos, tris)) => {
                    done.push((a, b));
                    chosen.push((c, pos, tris));
                }
                None => rejected += 1,
            }
        }
        if chosen.is_empty() {
            return Err(Error::Invalid(format!(
                "start cage: no valid collapse left at {} vertices (target {})",
                work.pos.len(),
                options.vertices
            )));
        }
        let scored: Vec<Result<(f64, Cage)>> = chosen
            .par_iter()
            .map(|(_, pos, tris)| {
                let (c, _) = Cage::new(TriMesh::new(pos.clone(), tris.clone())?)?;
                Ok((residual.evaluate(&c)?, c))
            })
            .collect();
        evaluations += scored.len();
        let mut best: Option<(usize, f64, Cage)> = None;
        for (i, s) in scored.into_iter().enumerate() {
            let (r, c) = s?;
            if best.as_ref().is_none_or(|b| r < b.1) {
                best = Some((i, r, c));
            }
        }
        let (i, r, c) = best.expect("at least one candidate");
        let col = chosen[i].0;
        let mut q = work.quadrics[col.a as usize];
        q.iter_mut()
            .zip(&work.quadrics[col.b as usize])
            .for_each(|(x, y)| *x += y);
        work.quadrics[col.a as usize] = q;
        work.quadrics.remove(col.b as usize);
        work.pos = c
            .positions()
            .iter()
            .map(|&p| DVec3::from_array(p))
            .collect();
        work.tris = c.triangles().to_vec();
        current = c;
        current_r = r;
    }
    let (current, current_r, flips) = flip_edges(
        current,
        current_r,
        &rest_v,
        residual,
        margin,
        options.flip_passes,
        &mut evaluations,
    )?;
    let report = DecimationReport {
        start_vertices: cage.vertex_count(),
        vertices: current.vertex_count(),
        evaluations,
        rejected,
        flips,
        objective_before: residual.e_rms(before),
        objective_after: residual.e_rms(current_r),
        seconds: start.elapsed().as_secs_f64(),
    };
    Ok((current, report))
}

/// Parameters of [`start_cage`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StartOptions {
    /// Vertex count of the start cage.
    pub vertices: usize,
    /// Vertex count of the finer automatic cage that is decimated.
    pub fine_vertices: usize,
    /// Offset of the automatic cage's surface, as a fraction of the
    /// template's diagonal; `None` takes the automatic cage's default for
    /// `vertices` (not for `fine_vertices`), so the margin is the one an
    /// automatic cage of `vertices` vertices keeps.
    pub offset: Option<f64>,
    /// [`DecimationOptions::candidates`].
    pub candidates: usize,
    /// [`DecimationOptions::flip_passes`].
    pub flip_passes: usize,
}

impl StartOptions {
    /// Candidates evaluated per collapse by default.
    pub const CANDIDATES: usize = 8;

    /// Largest cage for which `cagecap convert`/`demo` start from this cage
    /// by default: at N = 40 it lowers E_RMS after placement by 13 %
    /// (horse-gallop 9.56 → 8.29) and 31 % (crane) for a few seconds, at
    /// N = 141 by 5–8 % for two to three times the cage's cost, so larger
    /// cages keep the automatic cage unless asked (`--cage-start motion`).
    pub const AUTO_MAX_VERTICES: usize = 80;

    /// Defaults for a start cage of `vertices` vertices: a finer cage of
    /// three times as many but at most 80 more (the decimation's cost grows
    /// with the collapses times the cage size), the automatic cage's offset for `vertices`,
    /// [`StartOptions::CANDIDATES`] candidates per collapse, 3 flip passes.
    pub fn new(vertices: usize) -> Self {
        StartOptions {
            vertices,
            fine_vertices: (3 * vertices).min(vertices + 80),
            offset: None,
            candidates: Self::CANDIDATES,
            flip_passes: 3,
        }
    }
}

/// What [`start_cage`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct StartReport {
    /// The finer automatic cage.
    pub fine: cagecap_cage::AutocageReport,
    /// The decimation.
    pub decimation: DecimationReport,
    /// The margin kept (absolute): the automatic cage's margin fraction of
    /// the offset it used. Pass it to [`crate::cage_fit::place_cage`].
    pub margin: f64,
}

/// The automatic cage's default offset for `vertices` (the formula of
/// [`AutocageOptions::offset`]).
fn default_offset(vertices: usize) -> f64 {
    let n = 141.0 / vertices.max(1) as f64;
    (0.015 * n).min(0.03 * n.powf(0.35)).clamp(0.012, 0.06)
}

/// A motion-aware start cage of `options.vertices` vertices around
/// `template` for the animation of `residual` (module docs): an automatic
/// cage of `options.fine_vertices` vertices at the offset of a
/// `options.vertices` cage, decimated by [`motion_aware_decimation`] with
/// the automatic cage's margin. The result is closed, 2-manifold, outward,
/// free of self-intersections and encloses `template`'s vertices with the
/// returned margin; place it with [`crate::cage_fit::place_cage`].
pub fn start_cage(
    template: &TriMesh,
    residual: &FitResidual,
    options: &StartOptions,
) -> Result<(Cage, StartReport)> {
    if options.fine_vertices < options.vertices {
        return Err(Error::Invalid(format!(
            "start cage: finer cage of {} vertices for a {}-vertex cage",
            options.fine_vertices, options.vertices
        )));
    }
    let auto = AutocageOptions {
        offset: Some(options.offset.unwrap_or(default_offset(options.vertices))),
        ..AutocageOptions::new(options.fine_vertices)
    };
    let (fine, report) = automatic_cage(template, &auto)?;
    let margin = auto.margin * report.offset;
    let (cage, decimation) = motion_aware_decimation(
        &fine,
        template.positions(),
        residual,
        &DecimationOptions {
            vertices: options.vertices,
            margin,
            candidates: options.candidates,
            flip_passes: options.flip_passes,
        },
    )?;
    let margin = margin.min(report.min_margin);
    Ok((
        cage,
        StartReport {
            fine: report,
            decimation,
            margin,
        },
    ))
}
