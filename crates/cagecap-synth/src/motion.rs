//! Procedural skeletal motions of the performer: walk, kick, spin and a
//! medley of the three.
//!
//! Each motion is a function of the normalized time `u ∈ [0, 1]` of the whole
//! sequence (and, for the walk cycle, of absolute time), producing one
//! [`Pose`] per frame: joint angles in the BVH channel order. Keyed curves
//! are interpolated with smoothstep (C¹, Perlin's ease curve), cyclic ones
//! are sinusoids, and the medley cross-fades the three by smoothstep
//! weights. The skeleton is [`crate::performer::performer_skeleton`]'s; the
//! performer faces +Z with +Y up and +X on its left.

use crate::performer::joints as J;
use crate::skeleton::Pose;

/// Which performance to generate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Motion {
    /// A walk along +Z (one stride per second), arms swinging.
    Walk,
    /// A crane kick: arms rise, the left knee lifts, the leg kicks, returns.
    Kick,
    /// A full turn about the vertical axis with the arms out (the skirt flares).
    Spin,
    /// Walk (first 40% of the frames), then kick (30%), then spin (30%).
    Medley,
}

impl Motion {
    /// Parses `walk`, `kick`, `spin`, `medley`.
    pub fn parse(s: &str) -> Option<Motion> {
        match s {
            "walk" => Some(Motion::Walk),
            "kick" => Some(Motion::Kick),
            "spin" => Some(Motion::Spin),
            "medley" => Some(Motion::Medley),
            _ => None,
        }
    }
    /// The name [`Motion::parse`] accepts.
    pub fn name(self) -> &'static str {
        match self {
            Motion::Walk => "walk",
            Motion::Kick => "kick",
            Motion::Spin => "spin",
            Motion::Medley => "medley",
        }
    }
}

/// Smoothstep `3x² − 2x³` on `[0, 1]`, clamped outside.
pub(crate) fn smoothstep(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

/// Value of a keyed curve at `u`: smoothstep between consecutive keys
/// `(u_k, value_k)` (sorted by `u_k`), constant outside.
fn keyed(u: f64, keys: &[(f64, f64)]) -> f64 {
    if u <= keys[0].0 {
        return keys[0].1;
    }
    for w in keys.windows(2) {
        let ((u0, v0), (u1, v1)) = (w[0], w[1]);
        if u <= u1 {
            let s = smoothstep((u - u0) / (u1 - u0));
            return v0 + (v1 - v0) * s;
        }
    }
    keys[keys.len() - 1].1
}

/// Everything a motion needs to know about the performer and the sequence.
#[derive(Debug, Clone, Copy)]
pub struct MotionParams {
    /// Height of the hips above the floor in the rest pose (metres).
    pub hip_height: f64,
    /// Frames per second.
    pub fps: f64,
    /// Number of frames of the whole sequence.
    pub frames: usize,
    /// Scale of every joint angle (1 = nominal; seeds vary it by ±10%).
    pub amplitude: f64,
}

struct Channels {
    root: [f64; 3],
    rot: [[f64; 3]; J::COUNT],
}

impl Channels {
    fn rest(hip_height: f64) -> Self {
        Channels {
            root: [0.0, hip_height, 0.0],
            rot: [[0.0; 3]; J::COUNT],
        }
    }
    // Channel order is [z, x, y].
    fn z(&mut self, j: usize, v: f64) {
        self.rot[j][0] += v;
    }
    fn x(&mut self, j: usize, v: f64) {
        self.rot[j][1] += v;
    }
    fn y(&mut self, j: usize, v: f64) {
        self.rot[j][2] += v;
    }
}

fn walk(c: &mut Channels, t: f64, a: f64) {
    let w = std::f64::consts::TAU * t; // one stride cycle per second
    let (s, co) = w.sin_cos();
    c.root[1] += 0.015 * (2.0 * w).cos() - 0.012;
    c.y(J::HIPS, 6.0 * a * s);
    c.z(J::HIPS, 3.0 * a * s);
    c.y(J::SPINE, -4.0 * a * s);
    c.y(J::CHEST, -4.0 * a * s);
    c.x(J::SPINE, 3.0);
    // Legs: negative X swings a leg forward.
    c.x(J::LEFT_UP_LEG, -28.0 * a * s);
    c.x(J::RIGHT_UP_LEG, 28.0 * a * s);
    c.x(J::LEFT_LEG, a * (5.0 + 45.0 * co.max(0.0).powf(1.5)));
    c.x(J::RIGHT_LEG, a * (5.0 + 45.0 * (-co).max(0.0).powf(1.5)));
    c.x(J::LEFT_FOOT, -8.0 * a * co);
    c.x(J::RIGHT_FOOT, 8.0 * a * co);
    // Arms swing against the legs.
    c.x(J::LEFT_ARM, 22.0 * a * s);
    c.x(J::RIGHT_ARM, -22.0 * a * s);
    c.z(J::LEFT_ARM, 6.0);
    c.z(J::RIGHT_ARM, -6.0);
    c.x(J::LEFT_FORE_ARM, -a * (20.0 + 12.0 * (1.0 - s)));
    c.x(J::RIGHT_FORE_ARM, -a * (20.0 + 12.0 * (1.0 + s)));
    c.y(J::HEAD, 3.0 * a * s);
}

fn kick(c: &mut Channels, u: f64, a: f64) {
    let arms = keyed(u, &[(0.0, 6.0), (0.25, 80.0), (0.75, 80.0), (1.0, 6.0)]);
    c.z(J::LEFT_ARM, a * arms);
    c.z(J::RIGHT_ARM, -a * arms);
    let fore = keyed(
        u,
        &[(0.0, -15.0), (0.25, -35.0), (0.75, -35.0), (1.0, -15.0)],
    );
    c.x(J::LEFT_FORE_ARM, a * fore);
    c.x(J::RIGHT_FORE_ARM, a * fore);
    // Standing (right) leg bends a little; the body lowers with it.
    let bend = keyed(u, &[(0.0, 0.0), (0.25, 1.0), (0.75, 1.0), (1.0, 0.0)]);
    c.x(J::RIGHT_UP_LEG, -12.0 * a * bend);
    c.x(J::RIGHT_LEG, 24.0 * a * bend);
    c.x(J::RIGHT_FOOT, -12.0 * a * bend);
    c.root[1] -= 0.035 * bend;
    // Kicking (left) leg: lift the knee, extend, retract, put down.
    let thigh = [
        (0.0, 0.0),
        (0.3, -75.0),
        (0.45, -80.0),
        (0.55, -95.0),
        (0.7, -70.0),
        (1.0, 0.0),
    ];
    let knee = [
        (0.0, 0.0),
        (0.3, 100.0),
        (0.45, 100.0),
        (0.55, 10.0),
        (0.7, 90.0),
        (1.0, 0.0),
    ];
    let foot = [
        (0.0, 0.0),
        (0.3, 25.0),
        (0.55, -15.0),
        (0.7, 20.0),
        (1.0, 0.0),
    ];
    c.x(J::LEFT_UP_LEG, a * keyed(u, &thigh));
    c.x(J::LEFT_LEG, a * keyed(u, &knee));
    c.x(J::LEFT_FOOT, a * keyed(u, &foot));
    let lean = keyed(u, &[(0.0, 0.0), (0.55, -10.0), (1.0, 0.0)]);
    c.x(J::SPINE, a * lean);
    c.z(
        J::HIPS,
        a * keyed(u, &[(0.0, 0.0), (0.3, -4.0), (0.7, -4.0), (1.0, 0.0)]),
    );
}

fn spin(c: &mut Channels, u: f64, a: f64) {
    c.y(J::HIPS, 360.0 * smoothstep(u));
    let arms = keyed(u, &[(0.0, 6.0), (0.2, 70.0), (0.8, 70.0), (1.0, 6.0)]);
    c.z(J::LEFT_ARM, a * arms);
    c.z(J::RIGHT_ARM, -a * arms);
    c.x(J::LEFT_FORE_ARM, -10.0 * a);
    c.x(J::RIGHT_FORE_ARM, -10.0 * a);
    let rise = keyed(u, &[(0.0, 0.0), (0.2, 1.0), (0.8, 1.0), (1.0, 0.0)]);
    c.root[1] += 0.02 * rise;
    c.x(J::LEFT_FOOT, 15.0 * a * rise);
    c.x(J::RIGHT_FOOT, 15.0 * a * rise);
    c.z(J::LEFT_UP_LEG, 4.0 * a * rise);
    c.z(J::RIGHT_UP_LEG, -4.0 * a * rise);
    c.x(J::HEAD, -5.0 * a * rise);
}

/// The poses of `motion` for every frame of the sequence described by `p`.
///
/// Walk translates the root along +Z by at most 0.8 m, centred on the
/// origin; the other motions stay in place. The medley keeps the walk's
/// final position for the kick and the spin.
pub fn animate(motion: Motion, p: &MotionParams) -> Vec<Pose> {
    let n = p.frames.max(1);
    let duration = (n.saturating_sub(1)) as f64 / p.fps;
    (0..n)
        .map(|f| {
            let t = f as f64 / p.fps;
            let u = if n > 1 {
                f as f64 / (n - 1) as f64
            } else {
                0.0
            };
            let mut c = Channels::rest(p.hip_height);
            let a = p.amplitude;
            match motion {
                Motion::Walk => {
                    walk(&mut c, t, a);
                    c.root[2] += (0.4 * duration).min(0.8) * (u - 0.5);
                }
                Motion::Kick => kick(&mut c, u, a),
                Motion::Spin => spin(&mut c, u, a),
                Motion::Medley => {
                    let (e1, e2, blend) = (0.4, 0.7, 0.06);
                    let w_walk = 1.0 - smoothstep((u - e1 + blend) / (2.0 * blend));
                    let w_spin = smoothstep((u - e2 + blend) / (2.0 * blend));
                    let w_kick = 1.0 - w_walk - w_spin;
                    let mut parts = Vec::new();
                    if w_walk > 0.0 {
                        let mut w = Channels::rest(p.hip_height);
                        walk(&mut w, t, a);
                        parts.push((w_walk, w));
                    }
                    if w_kick > 0.0 {
                        let mut k = Channels::rest(p.hip_height);
                        kick(&mut k, ((u - e1) / (e2 - e1)).clamp(0.0, 1.0), a);
                        parts.push((w_kick, k));
                    }
                    if w_spin > 0.0 {
                        let mut s = Channels::rest(p.hip_height);
                        spin(&mut s, ((u - e2) / (1.0 - e2)).clamp(0.0, 1.0), a);
                        parts.push((w_spin, s));
                    }
                    c.root = [0.0; 3];
                    c.rot = [[0.0; 3]; J::COUNT];
                    for (w, part) in &parts {
                        for i in 0..3 {
                            c.root[i] += w * part.root[i];
                        }
                        for j in 0..J::COUNT {
                            for i in 0..3 {
                                c.rot[j][i] += w * part.rot[j][i];
                            }
                        }
                    }
                    let walked = (0.4 * duration * e1).min(0.6);
                    c.root[2] += walked * ((u / e1).min(1.0) - 0.5);
                }
            }
            Pose {
                root_translation: c.root,
                rotations_zxy: c.rot.to_vec(),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keyed_curves_hit_their_keys() {
        let k = [(0.0, 1.0), (0.5, 3.0), (1.0, -1.0)];
        assert_eq!(keyed(-1.0, &k), 1.0);
        assert_eq!(keyed(0.5, &k), 3.0);
        assert_eq!(keyed(2.0, &k), -1.0);
        assert!((keyed(0.25, &k) - 2.0).abs() < 1e-12);
    }

    #[test]
    fn spin_turns_once_and_medley_is_continuous() {
        let p = MotionParams {
            hip_height: 0.95,
            fps: 30.0,
            frames: 61,
            amplitude: 1.0,
        };
        let s = animate(Motion::Spin, &p);
        assert_eq!(s[0].rotations_zxy[J::HIPS][2], 0.0);
        assert!((s[60].rotations_zxy[J::HIPS][2] - 360.0).abs() < 1e-9);
        let m = animate(Motion::Medley, &p);
        for w in m.windows(2) {
            for j in 0..J::COUNT {
                for i in 0..3 {
                    let d = (w[1].rotations_zxy[j][i] - w[0].rotations_zxy[j][i]).abs();
                    assert!(d < 90.0, "joint {j} jumps by {d} degrees");
                }
            }
        }
        assert_eq!(Motion::parse("kick"), Some(Motion::Kick));
        assert_eq!(Motion::parse(Motion::Medley.name()), Some(Motion::Medley));
    }
}
