//! The procedural performer: a human-like body built from smooth implicit
//! primitives, its skeleton, skinning weights, surface colour, and the
//! deformation of every frame (linear blend skinning plus secondary motion).
//!
//! **Shape.** The body is the zero set of a signed distance field
//! `φ(p) = smin_k(φ_1(p), …, φ_n(p))` over tapered capsules, ellipsoids and
//! a flared skirt, blended by the polynomial smooth minimum
//! `smin_k(a, b) = min(a, b) − h²k/4`, `h = max(k − |a − b|, 0)/k`
//! (Quilez, "Smooth minimum", 2013; the blending of implicit surfaces goes
//! back to Blinn, "A generalization of algebraic surface drawing", ACM TOG
//! 1982). The field is sampled on a grid and polygonized by
//! [`cagecap_geom::isosurface::extract_isosurface`], which makes the template
//! closed and 2-manifold by construction, then evened out by
//! [`taubin_smooth`].
//!
//! **Skinning.** Linear blend skinning (Magnenat-Thalmann et al., "Joint-
//! dependent local deformations for hand animation and object grasping",
//! 1988; book §1.2): `x_i = Σ_j w_ij · M_j · x̄_i` with
//! `M_j = W_j(pose) · W_j(rest)⁻¹`. The weights come from the primitives:
//! `w_ij ∝ Σ_{primitives p of bone j} exp(−(φ_p(x̄_i) − min_q φ_q(x̄_i)) / τ)`,
//! the four largest kept and normalized.
//!
//! **Secondary motion** (what no skeleton explains, and what cage-based
//! capture is for, book §1.1 and §3.1): a skirt that flares with the hips'
//! angular speed and sways behind their motion, breathing of the chest, and
//! jiggle of the soft tissue driven by the hips' vertical acceleration
//! through damped springs (Kass & Anderson-style secondary dynamics).

use crate::motion::smoothstep;
use crate::skeleton::{Joint, Pose, RigidTransform, Skeleton, joint_transforms};
use crate::{Error, Result, SplitMix64};
use cagecap_geom::TriMesh;
use cagecap_geom::isosurface::{ScalarGrid, extract_isosurface};
use glam::DVec3;
use rayon::prelude::*;

/// Joint indices of [`performer_skeleton`] (depth-first BVH order).
pub mod joints {
    pub const HIPS: usize = 0;
    pub const SPINE: usize = 1;
    pub const CHEST: usize = 2;
    pub const NECK: usize = 3;
    pub const HEAD: usize = 4;
    pub const LEFT_ARM: usize = 5;
    pub const LEFT_FORE_ARM: usize = 6;
    pub const LEFT_HAND: usize = 7;
    pub const RIGHT_ARM: usize = 8;
    pub const RIGHT_FORE_ARM: usize = 9;
    pub const RIGHT_HAND: usize = 10;
    pub const LEFT_UP_LEG: usize = 11;
    pub const LEFT_LEG: usize = 12;
    pub const LEFT_FOOT: usize = 13;
    pub const RIGHT_UP_LEG: usize = 14;
    pub const RIGHT_LEG: usize = 15;
    pub const RIGHT_FOOT: usize = 16;
    /// Number of joints.
    pub const COUNT: usize = 17;
}
use joints as J;

/// Body proportions (metres); [`Proportions::from_seed`] varies them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Proportions {
    /// Overall scale (1 = a 1.7 m performer).
    pub scale: f64,
    /// Half the distance between the shoulder joints.
    pub shoulder_half_width: f64,
    /// Radius of the skirt's hem.
    pub hem_radius: f64,
    /// Outward angle of the hanging arms from the vertical, degrees.
    pub arm_angle: f64,
}

impl Proportions {
    /// Seed 0 gives the nominal performer; other seeds vary each proportion
    /// by a few percent.
    pub fn from_seed(seed: u64) -> Self {
        if seed == 0 {
            return Proportions {
                scale: 1.0,
                shoulder_half_width: 0.18,
                hem_radius: 0.29,
                arm_angle: 28.0,
            };
        }
        let mut r = SplitMix64::new(seed ^ 0x5eed_b0d1);
        Proportions {
            scale: r.range(0.94, 1.06),
            shoulder_half_width: r.range(0.165, 0.195),
            hem_radius: r.range(0.26, 0.32),
            arm_angle: r.range(25.0, 31.0),
        }
    }
}

/// The performer's skeleton in BVH order (see [`joints`]), Y up, facing +Z,
/// its left on +X. The root's offset is zero: its height above the floor is
/// the root translation of [`Performer::rest_pose`].
pub fn performer_skeleton(p: &Proportions) -> Skeleton {
    let s = p.scale;
    let a = p.arm_angle.to_radians();
    let (sa, ca) = a.sin_cos();
    // Legs stand 3° apart, so a coarse cage can pass between them.
    let (sl, cl) = 3f64.to_radians().sin_cos();
    let j = |name: &str, parent: Option<usize>, o: [f64; 3], end: Option<[f64; 3]>| Joint {
        name: name.into(),
        parent,
        offset: o.map(|c| c * s),
        end_site: end.map(|e| e.map(|c| c * s)),
    };
    let sw = p.shoulder_half_width / s;
    Skeleton {
        joints: vec![
            j("Hips", None, [0.0; 3], None),
            j("Spine", Some(J::HIPS), [0.0, 0.12, 0.0], None),
            j("Chest", Some(J::SPINE), [0.0, 0.18, 0.0], None),
            j("Neck", Some(J::CHEST), [0.0, 0.22, 0.0], None),
            j(
                "Head",
                Some(J::NECK),
                [0.0, 0.10, 0.0],
                Some([0.0, 0.20, 0.0]),
            ),
            j("LeftArm", Some(J::CHEST), [sw, 0.17, 0.0], None),
            j(
                "LeftForeArm",
                Some(J::LEFT_ARM),
                [0.28 * sa, -0.28 * ca, 0.0],
                None,
            ),
            j(
                "LeftHand",
                Some(J::LEFT_FORE_ARM),
                [0.25 * sa, -0.25 * ca, 0.0],
                Some([0.15 * sa, -0.15 * ca, 0.0]),
            ),
            j("RightArm", Some(J::CHEST), [-sw, 0.17, 0.0], None),
            j(
                "RightForeArm",
                Some(J::RIGHT_ARM),
                [-0.28 * sa, -0.28 * ca, 0.0],
                None,
            ),
            j(
                "RightHand",
                Some(J::RIGHT_FORE_ARM),
                [-0.25 * sa, -0.25 * ca, 0.0],
                Some([-0.15 * sa, -0.15 * ca, 0.0]),
            ),
            j("LeftUpLeg", Some(J::HIPS), [0.10, -0.05, 0.0], None),
            j(
                "LeftLeg",
                Some(J::LEFT_UP_LEG),
                [0.42 * sl, -0.42 * cl, 0.0],
                None,
            ),
            j(
                "LeftFoot",
                Some(J::LEFT_LEG),
                [0.41 * sl, -0.41 * cl, 0.0],
                Some([0.0, -0.05, 0.15]),
            ),
            j("RightUpLeg", Some(J::HIPS), [-0.10, -0.05, 0.0], None),
            j(
                "RightLeg",
                Some(J::RIGHT_UP_LEG),
                [-0.42 * sl, -0.42 * cl, 0.0],
                None,
            ),
            j(
                "RightFoot",
                Some(J::RIGHT_LEG),
                [-0.41 * sl, -0.41 * cl, 0.0],
                Some([0.0, -0.05, 0.15]),
            ),
        ],
    }
}

/// Which part of the costume a primitive is (it chooses the colour).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Region {
    Skin,
    Shirt,
    Skirt,
    Legs,
    Shoes,
    Hair,
}

#[derive(Debug, Clone, Copy)]
enum Shape {
    /// Segment `a→b` with radius varying linearly from `ra` to `rb`.
    Capsule {
        a: DVec3,
        b: DVec3,
        ra: f64,
        rb: f64,
    },
    /// Axis-aligned ellipsoid.
    Ellipsoid { c: DVec3, r: DVec3 },
    /// Vertical frustum from `top` (radius `rt`) down to `bottom_y` (radius
    /// `rb`), cross-section stretched by `x_over_z` in x, rims rounded.
    Skirt {
        top: DVec3,
        bottom_y: f64,
        rt: f64,
        rb: f64,
        x_over_z: f64,
    },
}

#[derive(Debug, Clone, Copy)]
struct Primitive {
    shape: Shape,
    bone: usize,
    region: Region,
}

/// Polynomial smooth minimum `min(a,b) − h²k/4`, `h = max(k − |a−b|, 0)/k`.
pub fn smooth_min(a: f64, b: f64, k: f64) -> f64 {
    let h = (k - (a - b).abs()).max(0.0) / k;
    a.min(b) - h * h * k * 0.25
}

/// Smooth maximum, `−smin(−a, −b)`.
fn smooth_max(a: f64, b: f64, k: f64) -> f64 {
    -smooth_min(-a, -b, k)
}

impl Shape {
    fn distance(&self, p: DVec3) -> f64 {
        match *self {
            Shape::Capsule { a, b, ra, rb } => {
                let ba = b - a;
                let t = ((p - a).dot(ba) / ba.length_squared()).clamp(0.0, 1.0);
                (p - (a + ba * t)).length() - (ra + (rb - ra) * t)
            }
            Shape::Ellipsoid { c, r } => {
                let q = (p - c) / r;
                (q.length() - 1.0) * r.min_element()
            }
            Shape::Skirt {
                top,
                bottom_y,
                rt,
                rb,
                x_over_z,
            } => {
                let d = p - top;
                let h = top.y - bottom_y;
                let q = (d.x * d.x / (x_over_z * x_over_z) + d.z * d.z).sqrt();
                let t = (-d.y / h).clamp(0.0, 1.0);
                let slope = (rb - rt) / h;
                let side = (q - (rt + (rb - rt) * t)) / (1.0 + slope * slope).sqrt();
                let caps = (d.y).max(bottom_y - p.y);
                smooth_max(side, caps, 0.03)
            }
        }
    }
    fn bounds(&self) -> (DVec3, DVec3) {
        match *self {
            Shape::Capsule { a, b, ra, rb } => {
                let r = ra.max(rb);
                (a.min(b) - r, a.max(b) + r)
            }
            Shape::Ellipsoid { c, r } => (c - r, c + r),
            Shape::Skirt {
                top,
                bottom_y,
                rt,
                rb,
                x_over_z,
            } => {
                let r = rt.max(rb);
                (
                    DVec3::new(top.x - r * x_over_z, bottom_y, top.z - r),
                    DVec3::new(top.x + r * x_over_z, top.y, top.z + r),
                )
            }
        }
    }
}

/// The implicit body: primitives at the rest pose and the blend radius.
#[derive(Debug, Clone)]
pub struct BodyField {
    primitives: Vec<Primitive>,
    blend: f64,
    scale: f64,
    skirt_top: f64,
    skirt_bottom: f64,
}

impl BodyField {
    /// Builds the primitives around the rest-pose joints of `skeleton`.
    pub fn new(skeleton: &Skeleton, rest: &Pose, p: &Proportions) -> Self {
        let w: Vec<DVec3> = crate::skeleton::joint_positions(skeleton, rest)
            .into_iter()
            .map(DVec3::from_array)
            .collect();
        let s = p.scale;
        let tip = |j: usize| {
            let t = crate::skeleton::joint_transforms(skeleton, rest)[j];
            DVec3::from_array(t.apply(skeleton.joints[j].end_site.unwrap_or([0.0; 3])))
        };
        let cap = |a: DVec3, b: DVec3, ra: f64, rb: f64, bone: usize, region: Region| Primitive {
            shape: Shape::Capsule {
                a,
                b,
                ra: ra * s,
                rb: rb * s,
            },
            bone,
            region,
        };
        let ell = |c: DVec3, r: [f64; 3], bone: usize, region: Region| Primitive {
            shape: Shape::Ellipsoid {
                c,
                r: DVec3::from_array(r) * s,
            },
            bone,
            region,
        };
        let up = DVec3::Y * s;
        let mut prims = vec![
            ell(
                w[J::HIPS] + up * 0.02,
                [0.15, 0.11, 0.11],
                J::HIPS,
                Region::Skirt,
            ),
            ell(
                w[J::SPINE] + up * 0.06,
                [0.135, 0.13, 0.10],
                J::SPINE,
                Region::Shirt,
            ),
            ell(
                w[J::CHEST] + up * 0.08,
                [0.165, 0.15, 0.105],
                J::CHEST,
                Region::Shirt,
            ),
            cap(
                w[J::NECK] - up * 0.02,
                w[J::HEAD],
                0.05,
                0.045,
                J::NECK,
                Region::Skin,
            ),
            ell(
                w[J::HEAD] + up * 0.09 + DVec3::Z * 0.01 * s,
                [0.085, 0.11, 0.095],
                J::HEAD,
                Region::Skin,
            ),
            ell(
                w[J::HEAD] + up * 0.12 - DVec3::Z * 0.015 * s,
                [0.088, 0.095, 0.09],
                J::HEAD,
                Region::Hair,
            ),
        ];
        for (arm, fore, hand) in [
            (J::LEFT_ARM, J::LEFT_FORE_ARM, J::LEFT_HAND),
            (J::RIGHT_ARM, J::RIGHT_FORE_ARM, J::RIGHT_HAND),
        ] {
            prims.push(cap(w[arm], w[fore], 0.052, 0.04, arm, Region::Shirt));
            prims.push(cap(w[fore], w[hand], 0.04, 0.03, fore, Region::Skin));
            prims.push(cap(w[hand], tip(hand), 0.033, 0.022, hand, Region::Skin));
        }
        for (up_leg, leg, foot) in [
            (J::LEFT_UP_LEG, J::LEFT_LEG, J::LEFT_FOOT),
            (J::RIGHT_UP_LEG, J::RIGHT_LEG, J::RIGHT_FOOT),
        ] {
            prims.push(cap(w[up_leg], w[leg], 0.08, 0.052, up_leg, Region::Legs));
            prims.push(cap(w[leg], w[foot], 0.05, 0.035, leg, Region::Legs));
            prims.push(cap(w[foot], tip(foot), 0.042, 0.032, foot, Region::Shoes));
        }
        let top = w[J::HIPS] + up * 0.08;
        let bottom_y = w[J::HIPS].y - 0.30 * s;
        prims.push(Primitive {
            shape: Shape::Skirt {
                top,
                bottom_y,
                rt: 0.115 * s,
                rb: p.hem_radius * s * 0.8,
                x_over_z: 1.25,
            },
            bone: J::HIPS,
            region: Region::Skirt,
        });
        BodyField {
            primitives: prims,
            blend: 0.035 * s,
            scale: s,
            skirt_top: top.y,
            skirt_bottom: bottom_y,
        }
    }

    /// The performer's overall scale (1 = nominal).
    pub fn scale(&self) -> f64 {
        self.scale
    }

    /// The signed distance (negative inside) of the blended body at `p`.
    pub fn distance(&self, p: [f64; 3]) -> f64 {
        let p = DVec3::from_array(p);
        let mut d = f64::INFINITY;
        for prim in &self.primitives {
            let di = prim.shape.distance(p);
            d = if d.is_infinite() {
                di
            } else {
                smooth_min(d, di, self.blend)
            };
        }
        d
    }

    /// Axis-aligned bounds of the body, `(min, max)`.
    pub fn bounds(&self) -> ([f64; 3], [f64; 3]) {
        let mut lo = DVec3::splat(f64::INFINITY);
        let mut hi = DVec3::splat(f64::NEG_INFINITY);
        for p in &self.primitives {
            let (a, b) = p.shape.bounds();
            lo = lo.min(a);
            hi = hi.max(b);
        }
        (lo.to_array(), hi.to_array())
    }

    /// The same body with every capsule radius raised to at least `r_min`,
    /// so a coarse grid (spacing ≈ `r_min`/0.7) still resolves the wrists
    /// and ankles as one connected surface.
    pub fn with_min_radius(&self, r_min: f64) -> BodyField {
        let mut f = self.clone();
        for p in &mut f.primitives {
            if let Shape::Capsule { ra, rb, .. } = &mut p.shape {
                *ra = ra.max(r_min);
                *rb = rb.max(r_min);
            }
        }
        f
    }

    /// Samples `distance − offset` on a grid of `spacing` covering the body
    /// with two empty cells of border, so every border sample is outside.
    pub fn sample(&self, spacing: f64, offset: f64) -> ScalarGrid {
        let (lo, hi) = self.bounds();
        let pad = 2.0 * spacing + offset.max(0.0);
        let origin = [lo[0] - pad, lo[1] - pad, lo[2] - pad];
        let dims = [0, 1, 2].map(|i| ((hi[i] - lo[i] + 2.0 * pad) / spacing).ceil() as usize + 1);
        ScalarGrid::from_fn(origin, spacing, dims, |p| self.distance(p) - offset)
    }

    /// Outward unit normal of the field at `p` (central differences).
    fn normal(&self, p: DVec3) -> DVec3 {
        let e = 1e-4;
        let d = |q: DVec3| self.distance(q.to_array());
        DVec3::new(
            d(p + DVec3::X * e) - d(p - DVec3::X * e),
            d(p + DVec3::Y * e) - d(p - DVec3::Y * e),
            d(p + DVec3::Z * e) - d(p - DVec3::Z * e),
        )
        .normalize_or_zero()
    }
}

/// Taubin's λ|μ smoothing (Taubin, "A signal processing approach to fair
/// surface design", SIGGRAPH 1995): `iterations` pairs of steps
/// `x ← x + λ·Δx` then `x ← x + μ·Δx` (μ < −λ < 0) with the uniform
/// Laplacian `Δx_i = mean_{j∈N(i)} x_j − x_i`, a low-pass filter that, unlike
/// plain Laplacian smoothing, does not shrink the surface. Connectivity is
/// untouched, so a closed manifold stays one.
pub fn taubin_smooth(mesh: &mut TriMesh, iterations: usize, lambda: f64, mu: f64) {
    let topo = cagecap_geom::topology::Topology::new(mesh);
    let (offsets, neighbours) = topo.neighbor_csr();
    let mut x: Vec<DVec3> = mesh
        .positions()
        .iter()
        .map(|&p| DVec3::from_array(p))
        .collect();
    for _ in 0..iterations {
        for step in [lambda, mu] {
            x = (0..x.len())
                .into_par_iter()
                .map(|i| {
                    let ring = &neighbours[offsets[i] as usize..offsets[i + 1] as usize];
                    if ring.is_empty() {
                        return x[i];
                    }
                    let mean =
                        ring.iter().map(|&j| x[j as usize]).sum::<DVec3>() / ring.len() as f64;
                    x[i] + step * (mean - x[i])
                })
                .collect();
        }
    }
    for (p, q) in mesh.positions_mut().iter_mut().zip(&x) {
        *p = q.to_array();
    }
}

/// Up to four bone influences per vertex, weights summing to one.
#[derive(Debug, Clone, PartialEq)]
pub struct SkinWeights {
    /// Bone (joint) index of each influence.
    pub bones: Vec<[u16; 4]>,
    /// Weight of each influence (unused slots are 0).
    pub weights: Vec<[f64; 4]>,
}

/// Linear blend skinning, `x_i = Σ_j w_ij · M_j · x̄_i`, with `skinning[j]`
/// the transform `M_j = W_j(pose) · W_j(rest)⁻¹` of bone `j` (see
/// [`skinning_transforms`]). Magnenat-Thalmann et al. 1988; book §1.2.
pub fn linear_blend_skinning(
    rest: &[[f64; 3]],
    weights: &SkinWeights,
    skinning: &[RigidTransform],
) -> Vec<[f64; 3]> {
    let m: Vec<(glam::DMat3, DVec3)> = skinning
        .iter()
        .map(|t| (t.matrix(), DVec3::from_array(t.translation)))
        .collect();
    rest.par_iter()
        .zip(weights.bones.par_iter().zip(weights.weights.par_iter()))
        .map(|(&x, (b, w))| {
            let x = DVec3::from_array(x);
            let mut y = DVec3::ZERO;
            for k in 0..4 {
                if w[k] != 0.0 {
                    let (r, t) = m[b[k] as usize];
                    y += w[k] * (r * x + t);
                }
            }
            y.to_array()
        })
        .collect()
}

/// The skinning transforms `M_j = W_j(pose) · W_j(rest)⁻¹` of every joint.
pub fn skinning_transforms(skeleton: &Skeleton, rest: &Pose, pose: &Pose) -> Vec<RigidTransform> {
    let r = joint_transforms(skeleton, rest);
    let p = joint_transforms(skeleton, pose);
    r.iter()
        .zip(&p)
        .map(|(r, p)| {
            let (rr, rt) = (r.matrix(), DVec3::from_array(r.translation));
            let (pr, pt) = (p.matrix(), DVec3::from_array(p.translation));
            let m = pr * rr.transpose();
            RigidTransform::from_glam(m, pt - m * rt)
        })
        .collect()
}

/// Amplitude of the cloth ripple along the normal (metres).
pub const RIPPLE_AMPLITUDE: f64 = 0.005;
/// Wavenumber of the cloth ripple (radians per metre; a 25 cm wavelength).
pub const RIPPLE_WAVENUMBER: f64 = 25.0;

/// Per-frame state of the secondary dynamics (see [`secondary_dynamics`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SecondaryState {
    /// Radial flare of the skirt's hem (metres).
    pub flare: f64,
    /// Phase of the travelling wave around the hem (radians).
    pub wave_phase: f64,
    /// Horizontal lag of the skirt behind the hips (world x, z; metres).
    pub sway: [f64; 2],
    /// Chest expansion along the normal (metres).
    pub breath: f64,
    /// Vertical displacement of soft tissue (metres).
    pub jiggle: f64,
    /// Phase of the cloth ripple travelling down the costume (radians).
    pub ripple_phase: f64,
}

/// Integrates the secondary dynamics over a pose sequence: damped springs
/// (stiffness `k`, damping `c`, unit mass, `ẍ = −k(x − x*) − c·ẋ + f`)
/// driven by the hips' motion, stepped with semi-implicit Euler at 16
/// substeps per frame so the result does not depend on anything but the
/// poses.
///
/// - flare: target `x* = 1.1e-4 · |ω|` (ω the hips' yaw rate in °/s),
///   capped at 0.12 m;
/// - sway: forced by minus the hips' horizontal acceleration;
/// - jiggle: forced by minus the hips' vertical acceleration;
/// - breath: `0.012 · sin(2π · 0.3 t)`, no dynamics;
/// - cloth ripple phase: `2π · 1.5 t`.
pub fn secondary_dynamics(poses: &[Pose], fps: f64) -> Vec<SecondaryState> {
    let n = poses.len();
    let dt = 1.0 / fps;
    let pos = |f: usize| DVec3::from_array(poses[f.min(n - 1)].root_translation);
    let yaw = |f: usize| poses[f.min(n - 1)].rotations_zxy[J::HIPS][2];
    let mut out = Vec::with_capacity(n);
    let (mut flare, mut flare_v) = (0.0f64, 0.0f64);
    let (mut sway, mut sway_v) = (glam::DVec2::ZERO, glam::DVec2::ZERO);
    let (mut jig, mut jig_v) = (0.0f64, 0.0f64);
    let mut phase = 0.0f64;
    const SUB: usize = 16;
    for f in 0..n {
        if f > 0 {
            let prev = f - 1;
            let omega = (yaw(f) - yaw(prev)) / dt;
            let next = (f + 1).min(n - 1);
            let acc = (pos(next) - 2.0 * pos(f) + pos(prev)) / (dt * dt);
            let target = (1.1e-4 * omega.abs()).min(0.12);
            let h = dt / SUB as f64;
            for _ in 0..SUB {
                flare_v += h * (-40.0 * (flare - target) - 9.0 * flare_v);
                flare += h * flare_v;
                let a2 = glam::DVec2::new(acc.x, acc.z);
                sway_v += h * (-60.0 * sway - 6.0 * sway_v - 0.5 * a2);
                sway += h * sway_v;
                jig_v += h * (-150.0 * jig - 5.0 * jig_v - 0.3 * acc.y);
                jig += h * jig_v;
            }
            phase += dt * (std::f64::consts::TAU * 0.9 + omega.to_radians() * 0.5);
        }
        let t = f as f64 * dt;
        let clamp2 = |v: glam::DVec2, m: f64| {
            if v.length() > m {
                v * (m / v.length())
            } else {
                v
            }
        };
        out.push(SecondaryState {
            flare: flare.clamp(0.0, 0.14),
            wave_phase: phase,
            sway: clamp2(sway, 0.08).to_array(),
            breath: 0.012 * (std::f64::consts::TAU * 0.3 * t).sin(),
            ripple_phase: std::f64::consts::TAU * 1.5 * t,
            jiggle: jig.clamp(-0.03, 0.03),
        });
    }
    out
}

/// Presets of [`performer`] and of the captures made from it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Preset {
    /// About 2 000 vertices; 4 cameras at 320×240, 10 frames (tests).
    Tiny,
    /// About 10 000 vertices; 8 cameras at 1600×1200, 60 frames (the demo).
    Default,
}

impl Preset {
    /// Parses `tiny` or `default`.
    pub fn parse(s: &str) -> Option<Preset> {
        match s {
            "tiny" => Some(Preset::Tiny),
            "default" => Some(Preset::Default),
            _ => None,
        }
    }
    /// The name [`Preset::parse`] accepts.
    pub fn name(self) -> &'static str {
        match self {
            Preset::Tiny => "tiny",
            Preset::Default => "default",
        }
    }
    /// Target template vertex count.
    pub fn vertices(self) -> usize {
        match self {
            Preset::Tiny => 2_000,
            Preset::Default => 10_000,
        }
    }
    /// Number of cameras of the rig.
    pub fn cameras(self) -> usize {
        match self {
            Preset::Tiny => 4,
            Preset::Default => 8,
        }
    }
    /// Image size `(width, height)`.
    pub fn size(self) -> (u32, u32) {
        match self {
            Preset::Tiny => (320, 240),
            Preset::Default => (1600, 1200),
        }
    }
    /// Number of frames.
    pub fn frames(self) -> usize {
        match self {
            Preset::Tiny => 10,
            Preset::Default => 60,
        }
    }
}

/// A skinned, coloured performer ready to be animated.
#[derive(Debug, Clone)]
pub struct Performer {
    /// The closed, 2-manifold template in the rest pose.
    pub template: TriMesh,
    /// The skeleton (BVH order, see [`joints`]).
    pub skeleton: Skeleton,
    /// The rest pose the template and the weights belong to.
    pub rest_pose: Pose,
    /// Skinning weights of the template's vertices.
    pub weights: SkinWeights,
    /// Linear RGB albedo in `[0, 1]` of each vertex.
    pub colours: Vec<[f32; 3]>,
    /// The implicit body the template was polygonized from.
    pub field: BodyField,
    /// Skirt factor (0 above the waist, up to 1 at the hem) of each vertex.
    skirt: Vec<f64>,
    /// Breathing factor (chest) of each vertex.
    chest: Vec<f64>,
    /// Soft-tissue factor (belly, chest, thighs) of each vertex.
    soft: Vec<f64>,
    /// Cloth factor (shirt and skirt) of each vertex.
    cloth: Vec<f64>,
    /// Outward unit normal of each template vertex (field gradient).
    rest_normals: Vec<DVec3>,
}

/// Builds the performer: proportions from `seed`, template polygonized at
/// the grid spacing that gives about `target_vertices` vertices (the vertex
/// count of a polygonized surface scales as `area / spacing²`, so one
/// corrected resampling lands within a few percent), weights, colours and
/// secondary-motion factors.
pub fn performer(target_vertices: usize, seed: u64) -> Result<Performer> {
    if !(200..=2_000_000).contains(&target_vertices) {
        return Err(Error::Invalid(format!(
            "a performer of {target_vertices} vertices cannot be built; ask for 200 to 2 000 000"
        )));
    }
    let prop = Proportions::from_seed(seed);
    let skeleton = performer_skeleton(&prop);
    let mut rest_pose = skeleton.rest_pose();
    // Hips above the floor: hip joint drop, legs, and the foot below the
    // ankle (its tip 5 cm lower, radius 3.2 cm), so the soles touch y = 0.
    rest_pose.root_translation = [
        0.0,
        (0.05 + 0.83 * 3f64.to_radians().cos() + 0.082) * prop.scale,
        0.0,
    ];
    let base_field = BodyField::new(&skeleton, &rest_pose, &prop);
    // Surface area of the nominal performer ≈ 2.1 m²; the first guess
    // assumes ≈ 1 vertex per spacing² of area, the resampling corrects it.
    let area = 2.1 * prop.scale * prop.scale;
    let mut spacing = (area / target_vertices as f64).sqrt();
    let mut field = base_field.with_min_radius(0.75 * spacing);
    let mut mesh = extract_isosurface(&field.sample(spacing, 0.0), 0.0)?;
    let ratio = mesh.vertex_count() as f64 / target_vertices as f64;
    if (ratio - 1.0).abs() > 0.05 {
        spacing *= ratio.sqrt();
        field = base_field.with_min_radius(0.75 * spacing);
        mesh = extract_isosurface(&field.sample(spacing, 0.0), 0.0)?;
    }
    if mesh.vertex_count() == 0 {
        return Err(Error::Invalid(
            "the performer's field has no surface".into(),
        ));
    }
    // Even out the polygonization's terracing without shrinking the body.
    taubin_smooth(&mut mesh, 3, 0.5, -0.53);
    let rest = mesh.positions().to_vec();
    let colour_seed = seed;
    let per_vertex: Vec<_> = rest
        .par_iter()
        .map(|&x| vertex_attributes(&field, x, colour_seed))
        .collect();
    let mut bones = Vec::with_capacity(rest.len());
    let mut weights = Vec::with_capacity(rest.len());
    let mut colours = Vec::with_capacity(rest.len());
    let (mut skirt, mut chest, mut soft, mut cloth, mut rest_normals) =
        (vec![], vec![], vec![], vec![], vec![]);
    for a in per_vertex {
        bones.push(a.bones);
        weights.push(a.weights);
        colours.push(a.colour);
        skirt.push(a.skirt);
        chest.push(a.chest);
        soft.push(a.soft);
        cloth.push(a.cloth);
        rest_normals.push(a.normal);
    }
    Ok(Performer {
        template: mesh,
        skeleton,
        rest_pose,
        weights: SkinWeights { bones, weights },
        colours,
        field,
        skirt,
        chest,
        soft,
        cloth,
        rest_normals,
    })
}

struct VertexAttributes {
    bones: [u16; 4],
    weights: [f64; 4],
    colour: [f32; 3],
    skirt: f64,
    chest: f64,
    soft: f64,
    cloth: f64,
    normal: DVec3,
}

fn palette(seed: u64) -> [[f32; 3]; 6] {
    // skin, shirt, skirt, legs, shoes, hair
    let base = [
        [0.80, 0.60, 0.48],
        [0.85, 0.80, 0.25],
        [0.70, 0.12, 0.15],
        [0.12, 0.14, 0.30],
        [0.08, 0.06, 0.05],
        [0.22, 0.13, 0.07],
    ];
    if seed == 0 {
        return base;
    }
    let mut r = SplitMix64::new(seed ^ 0xc010_0125);
    base.map(|c| c.map(|v| (v as f64 * r.range(0.8, 1.2)).clamp(0.0, 1.0) as f32))
}

fn vertex_attributes(field: &BodyField, x: [f64; 3], seed: u64) -> VertexAttributes {
    let p = DVec3::from_array(x);
    let d: Vec<f64> = field
        .primitives
        .iter()
        .map(|q| q.shape.distance(p))
        .collect();
    let dmin = d.iter().copied().fold(f64::INFINITY, f64::min);
    let tau = field.blend * 0.6;
    let mut per_bone = [0.0f64; J::COUNT];
    let mut region_w = [0.0f64; 6];
    let mut skirt_share = 0.0;
    let mut chest_share = 0.0;
    let mut soft_share = 0.0;
    let mut total = 0.0;
    for (q, &di) in field.primitives.iter().zip(&d) {
        let w = (-(di - dmin) / tau).exp();
        total += w;
        per_bone[q.bone] += w;
        region_w[q.region as usize] += w;
        match (q.region, q.bone) {
            (Region::Skirt, J::HIPS) if matches!(q.shape, Shape::Skirt { .. }) => skirt_share += w,
            (Region::Shirt, J::CHEST) => {
                chest_share += w;
                soft_share += w;
            }
            (Region::Shirt, J::SPINE) | (Region::Skirt, J::HIPS) => soft_share += w,
            (Region::Legs, J::LEFT_UP_LEG | J::RIGHT_UP_LEG) => soft_share += 0.5 * w,
            _ => {}
        }
    }
    // Four strongest bones, ties broken by index (deterministic).
    let mut order: Vec<usize> = (0..J::COUNT).collect();
    order.sort_by(|&a, &b| per_bone[b].total_cmp(&per_bone[a]).then(a.cmp(&b)));
    let mut bones = [0u16; 4];
    let mut weights = [0.0f64; 4];
    let kept: f64 = order[..4].iter().map(|&j| per_bone[j]).sum();
    for k in 0..4 {
        bones[k] = order[k] as u16;
        let w = per_bone[order[k]] / kept;
        weights[k] = if w < 1e-4 { 0.0 } else { w };
    }
    let s: f64 = weights.iter().sum();
    weights.iter_mut().for_each(|w| *w /= s);

    let depth = ((field.skirt_top - p.y) / (field.skirt_top - field.skirt_bottom)).clamp(0.0, 1.0);
    let skirt = (skirt_share / total) * smoothstep(depth).powf(1.5);
    let normal = field.normal(p);
    let chest = chest_share / total * smoothstep(0.5 + normal.z);

    // Colour: region blend, with stripes on the shirt and pleats on the skirt.
    let pal = palette(seed);
    let mut c = [0.0f64; 3];
    let rs: f64 = region_w.iter().sum();
    for (r, w) in region_w.iter().enumerate() {
        let mut base = pal[r].map(f64::from);
        if r == Region::Shirt as usize {
            let stripe = 0.5 + 0.5 * (p.y * 70.0).sin();
            base = base.map(|v| v * (0.75 + 0.25 * stripe));
        }
        if r == Region::Skirt as usize {
            let pleat = 0.5 + 0.5 * (p.z.atan2(p.x) * 12.0).sin();
            base = base.map(|v| v * (0.7 + 0.3 * pleat));
        }
        for i in 0..3 {
            c[i] += w / rs * base[i];
        }
    }
    VertexAttributes {
        bones,
        weights,
        colour: c.map(|v| v.clamp(0.0, 1.0) as f32),
        skirt,
        chest,
        soft: soft_share / total,
        cloth: (region_w[Region::Shirt as usize] + region_w[Region::Skirt as usize]) / rs,
        normal,
    }
}

impl Performer {
    /// The vertices of `pose` by linear blend skinning alone.
    pub fn skin(&self, pose: &Pose) -> Vec<[f64; 3]> {
        let m = skinning_transforms(&self.skeleton, &self.rest_pose, pose);
        linear_blend_skinning(self.template.positions(), &self.weights, &m)
    }

    /// The vertices of `pose` with secondary motion: skinning plus the skirt
    /// flare and sway, breathing and jiggle of `state`. The skirt
    /// displacement at a vertex of skirt factor `s`, rest angle `θ` about the
    /// hips and outward direction `r̂` (hips frame) is
    /// `s · (r̂ · (flare + a_w · sin(3θ − wave_phase)) + ŷ · flare/2) + s · sway`.
    pub fn deform(&self, pose: &Pose, state: &SecondaryState) -> Vec<[f64; 3]> {
        let transforms = joint_transforms(&self.skeleton, pose);
        let rest_t = joint_transforms(&self.skeleton, &self.rest_pose);
        let hips_r = transforms[J::HIPS].matrix() * rest_t[J::HIPS].matrix().transpose();
        let chest_r = transforms[J::CHEST].matrix() * rest_t[J::CHEST].matrix().transpose();
        let hips_rest = DVec3::from_array(rest_t[J::HIPS].translation);
        let mut out = self.skin(pose);
        let wave_amp = 0.012 + 0.25 * state.flare;
        let sway = DVec3::new(state.sway[0], 0.0, state.sway[1]);
        out.par_iter_mut().enumerate().for_each(|(i, y)| {
            let x = DVec3::from_array(self.template.positions()[i]);
            let mut d = DVec3::ZERO;
            let s = self.skirt[i];
            if s > 0.0 {
                let rel = x - hips_rest;
                let radial = DVec3::new(rel.x, 0.0, rel.z).normalize_or_zero();
                let theta = rel.z.atan2(rel.x);
                let local = radial
                    * (state.flare + wave_amp * (3.0 * theta - state.wave_phase).sin())
                    + DVec3::Y * (0.5 * state.flare);
                d += s * (hips_r * local + sway);
            }
            if self.chest[i] > 0.0 {
                d += self.chest[i] * state.breath * (chest_r * self.rest_normals[i]);
            }
            if self.soft[i] > 0.0 {
                d += self.soft[i] * state.jiggle * DVec3::Y;
            }
            if self.cloth[i] > 0.0 {
                let phase = RIPPLE_WAVENUMBER * (x.y + 0.4 * x.x) - state.ripple_phase;
                d += self.cloth[i]
                    * RIPPLE_AMPLITUDE
                    * phase.sin()
                    * (hips_r * self.rest_normals[i]);
            }
            *y = (DVec3::from_array(*y) + d).to_array();
        });
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smooth_min_is_below_both_and_exact_far_apart() {
        assert_eq!(smooth_min(0.0, 1.0, 0.1), 0.0);
        assert!(smooth_min(0.5, 0.5, 0.1) < 0.5);
        assert!((smooth_min(0.5, 0.5, 0.1) - (0.5 - 0.025)).abs() < 1e-12);
    }

    #[test]
    fn skinning_transforms_are_identity_at_rest() {
        let p = Proportions::from_seed(0);
        let sk = performer_skeleton(&p);
        sk.validate().unwrap();
        let rest = sk.rest_pose();
        for t in skinning_transforms(&sk, &rest, &rest) {
            let m = t.matrix();
            assert!(
                (m - glam::DMat3::IDENTITY)
                    .abs()
                    .to_cols_array()
                    .iter()
                    .all(|v| *v < 1e-12)
            );
            assert!(t.translation.iter().all(|v| v.abs() < 1e-12));
        }
    }

    #[test]
    fn field_is_negative_inside_the_torso_and_positive_far_away() {
        let p = Proportions::from_seed(0);
        let sk = performer_skeleton(&p);
        let mut rest = sk.rest_pose();
        rest.root_translation = [0.0, 0.925, 0.0];
        let f = BodyField::new(&sk, &rest, &p);
        assert!(f.distance([0.0, 1.2, 0.0]) < -0.02);
        assert!(f.distance([0.0, 1.2, 1.0]) > 0.5);
        assert!(
            f.distance([0.0, 1.8, 0.0]) > 0.0,
            "the head's top is below 1.8 m"
        );
    }
}
