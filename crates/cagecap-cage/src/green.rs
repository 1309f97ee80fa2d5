//! Green coordinates (Lipman, Levin, Cohen-Or, "Green Coordinates",
//! SIGGRAPH 2008): shape-preserving, quasi-conformal forward deformation.
//!
//! A point is `η = Σ_i φ_i(η) v_i + Σ_j ψ_j(η) n(t_j)`: vertex weights `φ`
//! and face weights `ψ` multiplying the faces' unit normals. The deformed
//! point is `η' = Σ_i φ_i v'_i + Σ_j ψ_j s_j n(t'_j)` with the stretch
//! `s_j` of each face. Because `n(t'_j)` and `s_j` depend non-linearly on the
//! deformed cage, `η'` is not a linear function `W c` of the cage
//! coordinates: the linear inverse solvers of the register layer (CageIK,
//! conversion, registration, which solve for `c` in `W c ≈ targets`) cannot
//! use them. They serve forward deformation only.

use crate::cage::{Cage, v3};
use crate::weights::DenseWeights;
use crate::{Error, Result};
use glam::DVec3;
use rayon::prelude::*;
use std::f64::consts::PI;

/// Green coordinates of a set of points: vertex weights `φ` (points × cage
/// vertices) and face weights `ψ` (points × cage faces).
#[derive(Debug, Clone, PartialEq)]
pub struct GreenCoordinates {
    /// `φ`, one row per point, one column per cage vertex.
    pub vertex: DenseWeights,
    /// `ψ`, one row per point, one column per cage face.
    pub face: DenseWeights,
}

/// Green coordinates (Lipman et al. 2008, Algorithm 1 and its `GCTriInt`
/// appendix; Savoye 2014 §2.2.3) of points inside a closed outward cage.
///
/// For each face `t_j` with corners `v_l` relative to `η` and normal `n`,
/// `p = (v₁·n) n` is the projection of `η` on its plane; with
/// `I_l = GCTriInt(p, v_l, v_{l+1}, 0)`, `II_l = GCTriInt(0, v_{l+1}, v_l, 0)`,
/// `N_l = (v_{l+1} × v_l)/‖·‖` and `s_l` the side of `p` w.r.t. edge `l`:
/// `ψ_j = |Σ_l s_l I_l|`, `w = −ψ_j n + Σ_l N_l II_l` and
/// `φ_{j_l} += (N_{l+1}·w)/(N_{l+1}·v_l)`.
///
/// The coordinates are defined inside the cage; points outside are refused
/// (their extension across faces is not implemented): check with
/// [`crate::cage::require_enclosure`] first.
pub fn green_coordinates(cage: &Cage, points: &[[f64; 3]]) -> Result<GreenCoordinates> {
    crate::cage::require_enclosure(cage, points)?;
    let m = cage.vertex_count();
    let nf = cage.face_count();
    let pos: Vec<DVec3> = cage.positions().iter().map(|&p| v3(p)).collect();
    let tris = cage.triangles();
    let normals: Vec<DVec3> = tris
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| pos[i as usize]);
            (b - a).cross(c - a).normalize()
        })
        .collect();
    let mut vertex = DenseWeights::zeros(points.len(), m);
    let mut face = DenseWeights::zeros(points.len(), nf);
    vertex
        .values
        .par_chunks_mut(m)
        .zip(face.values.par_chunks_mut(nf))
        .zip(points.par_iter())
        .for_each(|((phi, psi), &x)| {
            let eta = v3(x);
            for (j, t) in tris.iter().enumerate() {
                let n = normals[j];
                let v = t.map(|i| pos[i as usize] - eta);
                let p = n * v[0].dot(n);
                let mut ii = [0.0; 3];
                let mut nl = [DVec3::ZERO; 3];
                let mut sum_i = 0.0;
                for l in 0..3 {
                    let a = v[l];
                    let b = v[(l + 1) % 3];
                    let side = (a - p).cross(b - p).dot(n);
                    // p on the edge's line: that triangle is degenerate.
                    let s = if side.abs() <= 1e-14 * (a - b).length_squared() {
                        0.0
                    } else {
                        side.signum()
                    };
                    sum_i += s * gc_tri_int(p, a, b, DVec3::ZERO);
                    ii[l] = gc_tri_int(DVec3::ZERO, b, a, DVec3::ZERO);
                    let q = b.cross(a);
                    let ql = q.length();
                    nl[l] = if ql > 0.0 { q / ql } else { DVec3::ZERO };
                }
                let i_total = -sum_i.abs();
                psi[j] = -i_total;
                let w = n * i_total + nl[0] * ii[0] + nl[1] * ii[1] + nl[2] * ii[2];
                if w.length() > 1e-14 {
                    for l in 0..3 {
                        let nn = nl[(l + 1) % 3];
                        let den = nn.dot(v[l]);
                        if den != 0.0 {
                            phi[t[l] as usize] += nn.dot(w) / den;
                        }
                    }
                }
            }
        });
    Ok(GreenCoordinates { vertex, face })
}

/// The signed-area integral of Lipman et al.'s appendix over the triangle
/// `(p, v1, v2)` seen from `η`.
fn gc_tri_int(p: DVec3, v1: DVec3, v2: DVec3, eta: DVec3) -> f64 {
    let e = v2 - v1;
    let f = p - v1;
    let (le, lf) = (e.length(), f.length());
    let g1 = v1 - p;
    let g2 = v2 - p;
    let (l1, l2) = (g1.length(), g2.length());
    let scale = le.max(lf).max(l1).max(l2);
    if le <= 1e-14 * scale || lf <= 1e-14 * scale || l1 <= 1e-14 * scale || l2 <= 1e-14 * scale {
        return 0.0;
    }
    let alpha = (e.dot(f) / (le * lf)).clamp(-1.0, 1.0).acos();
    let beta = (g1.dot(g2) / (l1 * l2)).clamp(-1.0, 1.0).acos();
    let lambda = lf * lf * alpha.sin().powi(2);
    if lambda <= 1e-28 * scale * scale {
        return 0.0;
    }
    let c = (p - eta).length_squared();
    let sc = c.sqrt();
    let sl = lambda.sqrt();
    let integral = |theta: f64| -> f64 {
        let s = theta.sin();
        let co = theta.cos();
        if s == 0.0 {
            return 0.0;
        }
        let t1 = if sc > 0.0 {
            2.0 * sc * (sc * co / (lambda + s * s * c).sqrt()).atan()
        } else {
            0.0
        };
        let arg = 2.0 * sl * s * s / ((1.0 - co) * (1.0 - co))
            * (1.0
                - 2.0 * c * co
                    / (c * (1.0 + co) + lambda + (lambda * lambda + lambda * c * s * s).sqrt()));
        -s.signum() * 0.5 * (t1 + sl * arg.ln())
    };
    -(integral(PI - alpha) - integral(PI - alpha - beta) - sc * beta).abs() / (4.0 * PI)
}

/// Deforms points with Green coordinates: `η' = Σ_i φ_i v'_i + Σ_j ψ_j s_j
/// n(t'_j)`, where `s_j = sqrt(‖u'‖²‖v‖² − 2(u'·v')(u·v) + ‖v'‖²‖u‖²) /
/// (√8 · area(t_j))` is the stretch of face `j` (edges `u, v` at rest,
/// `u', v'` deformed), so that the deformation is conformal-like and exactly
/// reproduces similarity transformations of the cage.
pub fn green_deform(
    green: &GreenCoordinates,
    rest: &Cage,
    deformed: &[[f64; 3]],
    out: &mut [[f64; 3]],
) -> Result<()> {
    let m = rest.vertex_count();
    let nf = rest.face_count();
    if deformed.len() != m || green.vertex.cols != m || green.face.cols != nf {
        return Err(Error::Invalid(format!(
            "Green deformation: deformed cage has {} vertices, rest cage {m}",
            deformed.len()
        )));
    }
    if out.len() != green.vertex.rows || green.face.rows != green.vertex.rows {
        return Err(Error::Invalid(format!(
            "Green deformation: output holds {} points, the coordinates {}",
            out.len(),
            green.vertex.rows
        )));
    }
    let rp = rest.positions();
    let scaled_normals: Vec<DVec3> = rest
        .triangles()
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| v3(rp[i as usize]));
            let [a2, b2, c2] = t.map(|i| v3(deformed[i as usize]));
            let (u, v) = (b - a, c - a);
            let (u2, v2) = (b2 - a2, c2 - a2);
            let area = 0.5 * u.cross(v).length();
            let num = u2.length_squared() * v.length_squared() - 2.0 * u2.dot(v2) * u.dot(v)
                + v2.length_squared() * u.length_squared();
            let s = num.max(0.0).sqrt() / (8f64.sqrt() * area);
            let n2 = u2.cross(v2);
            let l = n2.length();
            if l > 0.0 { n2 / l * s } else { DVec3::ZERO }
        })
        .collect();
    out.par_iter_mut().enumerate().for_each(|(i, o)| {
        let mut acc = DVec3::ZERO;
        for (j, &w) in green.vertex.row(i).iter().enumerate() {
            acc += v3(deformed[j]) * w;
        }
        for (j, &w) in green.face.row(i).iter().enumerate() {
            acc += scaled_normals[j] * w;
        }
        *o = acc.to_array();
    });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cage::tests::box_cage;

    fn pts() -> Vec<[f64; 3]> {
        vec![
            [0.1, 0.2, -0.3],
            [0.0; 3],
            [0.9, -0.6, 0.7],
            [-0.5, 0.5, 0.95],
        ]
    }

    #[test]
    fn reproduces_points_at_rest() {
        let (cage, _) = Cage::new(box_cage([-1.0; 3], [1.0; 3])).unwrap();
        let p = pts();
        let g = green_coordinates(&cage, &p).unwrap();
        let mut out = vec![[0.0; 3]; p.len()];
        green_deform(&g, &cage, cage.positions(), &mut out).unwrap();
        for (o, x) in out.iter().zip(&p) {
            assert!((v3(*o) - v3(*x)).length() < 1e-9, "{o:?} vs {x:?}");
        }
        // The vertex weights sum to one (translation invariance).
        for i in 0..p.len() {
            let s: f64 = g.vertex.row(i).iter().sum();
            assert!((s - 1.0).abs() < 1e-9, "{s}");
        }
    }

    #[test]
    fn similarity_of_cage_moves_points_by_it() {
        let (cage, _) = Cage::new(box_cage([-1.0, -0.7, -1.2], [1.1, 0.9, 1.0])).unwrap();
        let p = pts();
        let g = green_coordinates(&cage, &p).unwrap();
        let (s, c, sn) = (1.7, 0.6f64.cos(), 0.6f64.sin());
        let map = |x: [f64; 3]| {
            [
                s * (c * x[0] - sn * x[1]) + 0.3,
                s * (sn * x[0] + c * x[1]) - 2.0,
                s * x[2] + 1.0,
            ]
        };
        let moved: Vec<[f64; 3]> = cage.positions().iter().map(|&x| map(x)).collect();
        let mut out = vec![[0.0; 3]; p.len()];
        green_deform(&g, &cage, &moved, &mut out).unwrap();
        for (o, x) in out.iter().zip(&p) {
            assert!(
                (v3(*o) - v3(map(*x))).length() < 1e-8,
                "{o:?} vs {:?}",
                map(*x)
            );
        }
    }

    #[test]
    fn outside_points_are_refused() {
        let (cage, _) = Cage::new(box_cage([-1.0; 3], [1.0; 3])).unwrap();
        assert!(green_coordinates(&cage, &[[2.0, 0.0, 0.0]]).is_err());
    }
}
