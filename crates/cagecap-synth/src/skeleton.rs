//! Skeletons, poses, forward kinematics and the BioVision (BVH) writer.
//!
//! A [`Skeleton`] is a list of joints in depth-first order (every parent
//! before its children, siblings in file order), each with a fixed offset
//! from its parent in the parent's frame: exactly the `HIERARCHY` section of
//! a BVH file. A [`Pose`] holds the root translation and one Euler rotation
//! per joint in the BVH channel order `Zrotation Xrotation Yrotation`
//! (degrees), so a pose is a `MOTION` line verbatim.
//!
//! Forward kinematics (the usual BVH convention, e.g. Meredith & Maddock,
//! "Motion capture file formats explained", 2001): the world transform of
//! joint `j` is `W_j = W_parent(j) · T(offset_j) · R_j`, with
//! `R_j = Rz(z)·Rx(x)·Ry(y)` and, for the root, `T(offset + root translation)`.

use glam::{DMat3, DVec3};

/// One joint of a [`Skeleton`].
#[derive(Debug, Clone, PartialEq)]
pub struct Joint {
    /// Name as written in the BVH file (no whitespace).
    pub name: String,
    /// Index of the parent joint; `None` for the root (joint 0 only).
    pub parent: Option<usize>,
    /// Offset from the parent joint, in the parent's frame (metres).
    pub offset: [f64; 3],
    /// `End Site` offset for a leaf joint (the tip of the last bone).
    pub end_site: Option<[f64; 3]>,
}

/// A joint hierarchy in depth-first order (the BVH `HIERARCHY`).
#[derive(Debug, Clone, PartialEq)]
pub struct Skeleton {
    /// Joints, parents before children; joint 0 is the root.
    pub joints: Vec<Joint>,
}

/// One frame of skeletal motion: root translation and per-joint Euler angles
/// in the BVH channel order `[z, x, y]`, degrees (the BVH `MOTION` line).
#[derive(Debug, Clone, PartialEq)]
pub struct Pose {
    /// Translation of the root joint (added to its offset), metres.
    pub root_translation: [f64; 3],
    /// `[Zrotation, Xrotation, Yrotation]` of each joint, degrees.
    pub rotations_zxy: Vec<[f64; 3]>,
}

/// A rigid transform `x ↦ R·x + t` as plain arrays (`rotation` row-major).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigidTransform {
    /// Rotation matrix, row-major.
    pub rotation: [[f64; 3]; 3],
    /// Translation.
    pub translation: [f64; 3],
}

impl RigidTransform {
    pub(crate) fn from_glam(r: DMat3, t: DVec3) -> Self {
        let rt = r.transpose(); // columns of the transpose are the rows of r
        RigidTransform {
            rotation: [
                rt.x_axis.to_array(),
                rt.y_axis.to_array(),
                rt.z_axis.to_array(),
            ],
            translation: t.to_array(),
        }
    }
    pub(crate) fn matrix(&self) -> DMat3 {
        DMat3::from_cols_array_2d(&self.rotation).transpose()
    }
    /// Applies the transform to a point.
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        (self.matrix() * DVec3::from_array(p) + DVec3::from_array(self.translation)).to_array()
    }
}

impl Skeleton {
    /// Checks the invariants every function here relies on: a single root at
    /// index 0, parents before children in depth-first order, names without
    /// whitespace, finite offsets.
    pub fn validate(&self) -> Result<(), String> {
        if self.joints.is_empty() {
            return Err("a skeleton needs at least one joint".into());
        }
        // Depth-first order: the parent of joint j is j-1 or an ancestor of j-1.
        for (j, joint) in self.joints.iter().enumerate() {
            if joint.name.is_empty() || joint.name.chars().any(char::is_whitespace) {
                return Err(format!(
                    "joint {j} has an empty or spaced name {:?}",
                    joint.name
                ));
            }
            if !joint.offset.iter().all(|c| c.is_finite()) {
                return Err(format!("joint {} has a non-finite offset", joint.name));
            }
            match (j, joint.parent) {
                (0, None) => {}
                (0, Some(_)) => return Err("joint 0 must be the root".into()),
                (_, None) => return Err(format!("joint {} has no parent", joint.name)),
                (_, Some(p)) => {
                    let mut a = Some(j - 1);
                    while let Some(k) = a {
                        if k == p {
                            break;
                        }
                        a = self.joints[k].parent;
                    }
                    if a.is_none() {
                        return Err(format!(
                            "joint {} is not in depth-first order after its parent",
                            joint.name
                        ));
                    }
                }
            }
        }
        Ok(())
    }

    /// Index of the joint called `name`.
    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// The rest pose: zero translation and rotations.
    pub fn rest_pose(&self) -> Pose {
        Pose {
            root_translation: [0.0; 3],
            rotations_zxy: vec![[0.0; 3]; self.joints.len()],
        }
    }

    /// Children of each joint.
    pub fn children(&self) -> Vec<Vec<usize>> {
        let mut c = vec![Vec::new(); self.joints.len()];
        for (j, joint) in self.joints.iter().enumerate() {
            if let Some(p) = joint.parent {
                c[p].push(j);
            }
        }
        c
    }
}

/// `Rz(z)·Rx(x)·Ry(y)` for BVH angles `[z, x, y]` in degrees.
pub fn euler_zxy_matrix(zxy_deg: [f64; 3]) -> [[f64; 3]; 3] {
    RigidTransform::from_glam(euler_zxy(zxy_deg), DVec3::ZERO).rotation
}

pub(crate) fn euler_zxy(zxy_deg: [f64; 3]) -> DMat3 {
    let [z, x, y] = zxy_deg.map(f64::to_radians);
    DMat3::from_rotation_z(z) * DMat3::from_rotation_x(x) * DMat3::from_rotation_y(y)
}

/// World transform of every joint: `W_j = W_parent · T(offset_j) · R_j` (see
/// the module documentation), in joint order.
pub fn joint_transforms(skeleton: &Skeleton, pose: &Pose) -> Vec<RigidTransform> {
    let mut rot: Vec<DMat3> = Vec::with_capacity(skeleton.joints.len());
    let mut pos: Vec<DVec3> = Vec::with_capacity(skeleton.joints.len());
    for (j, joint) in skeleton.joints.iter().enumerate() {
        let r_local = euler_zxy(pose.rotations_zxy[j]);
        let off = DVec3::from_array(joint.offset);
        match joint.parent {
            None => {
                rot.push(r_local);
                pos.push(off + DVec3::from_array(pose.root_translation));
            }
            Some(p) => {
                rot.push(rot[p] * r_local);
                pos.push(pos[p] + rot[p] * off);
            }
        }
    }
    rot.into_iter()
        .zip(pos)
        .map(|(r, t)| RigidTransform::from_glam(r, t))
        .collect()
}

/// World position of every joint in `pose` (the translations of
/// [`joint_transforms`]).
pub fn joint_positions(skeleton: &Skeleton, pose: &Pose) -> Vec<[f64; 3]> {
    joint_transforms(skeleton, pose)
        .into_iter()
        .map(|t| t.translation)
        .collect()
}

/// Writes `skeleton` and `poses` as BioVision Hierarchy text: a `HIERARCHY`
/// section (`ROOT`/`JOINT`/`End Site` blocks with `OFFSET` and `CHANNELS`;
/// six channels `Xposition Yposition Zposition Zrotation Xrotation Yrotation`
/// on the root, three rotations elsewhere) and a `MOTION` section (`Frames:`,
/// `Frame Time:`, one line of channel values per frame).
///
/// Numbers are printed with 6 decimals (micrometres, microdegrees), so the
/// text is identical on every machine.
pub fn bvh_text(skeleton: &Skeleton, poses: &[Pose], frame_time: f64) -> Result<String, String> {
    use std::fmt::Write;
    skeleton.validate()?;
    if !(frame_time.is_finite() && frame_time > 0.0) {
        return Err(format!("frame time {frame_time} is not positive"));
    }
    for (f, p) in poses.iter().enumerate() {
        if p.rotations_zxy.len() != skeleton.joints.len() {
            return Err(format!(
                "pose {f} has {} rotations for {} joints",
                p.rotations_zxy.len(),
                skeleton.joints.len()
            ));
        }
    }
    let children = skeleton.children();
    let mut s = String::from("HIERARCHY\n");
    fn num(x: f64) -> String {
        // -0.000000 and 0.000000 print alike.
        let v = format!("{x:.6}");
        if v == "-0.000000" {
            "0.000000".into()
        } else {
            v
        }
    }
    fn triple(p: [f64; 3]) -> String {
        format!("{} {} {}", num(p[0]), num(p[1]), num(p[2]))
    }
    fn write_joint(s: &mut String, sk: &Skeleton, children: &[Vec<usize>], j: usize, depth: usize) {
        let ind = "  ".repeat(depth);
        let joint = &sk.joints[j];
        let kind = if j == 0 { "ROOT" } else { "JOINT" };
        let _ = writeln!(s, "{ind}{kind} {}", joint.name);
        let _ = writeln!(s, "{ind}{{");
        let _ = writeln!(s, "{ind}  OFFSET {}", triple(joint.offset));
        if j == 0 {
            let _ = writeln!(
                s,
                "{ind}  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"
            );
        } else {
            let _ = writeln!(s, "{ind}  CHANNELS 3 Zrotation Xrotation Yrotation");
        }
        for &c in &children[j] {
            write_joint(s, sk, children, c, depth + 1);
        }
        if children[j].is_empty() {
            let tip = joint.end_site.unwrap_or([0.0; 3]);
            let _ = writeln!(s, "{ind}  End Site");
            let _ = writeln!(s, "{ind}  {{");
            let _ = writeln!(s, "{ind}    OFFSET {}", triple(tip));
            let _ = writeln!(s, "{ind}  }}");
        }
        let _ = writeln!(s, "{ind}}}");
    }
    write_joint(&mut s, skeleton, &children, 0, 0);
    let _ = writeln!(s, "MOTION");
    let _ = writeln!(s, "Frames: {}", poses.len());
    let _ = writeln!(s, "Frame Time: {}", num(frame_time));
    for p in poses {
        let mut line = triple(p.root_translation);
        for r in &p.rotations_zxy {
            line.push(' ');
            line.push_str(&triple(*r));
        }
        let _ = writeln!(s, "{line}");
    }
    Ok(s)
}

/// Writes [`bvh_text`] to `path` atomically.
pub fn write_bvh(
    path: impl AsRef<std::path::Path>,
    skeleton: &Skeleton,
    poses: &[Pose],
    frame_time: f64,
) -> crate::Result<()> {
    let text = bvh_text(skeleton, poses, frame_time).map_err(crate::Error::Invalid)?;
    cagecap_geom::io::write_atomic(path, |w| w.write_all(text.as_bytes()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chain() -> Skeleton {
        Skeleton {
            joints: vec![
                Joint {
                    name: "a".into(),
                    parent: None,
                    offset: [0.0; 3],
                    end_site: None,
                },
                Joint {
                    name: "b".into(),
                    parent: Some(0),
                    offset: [0.0, 1.0, 0.0],
                    end_site: None,
                },
                Joint {
                    name: "c".into(),
                    parent: Some(1),
                    offset: [0.0, 1.0, 0.0],
                    end_site: Some([0.0, 0.5, 0.0]),
                },
                Joint {
                    name: "d".into(),
                    parent: Some(0),
                    offset: [1.0, 0.0, 0.0],
                    end_site: Some([1.0, 0.0, 0.0]),
                },
            ],
        }
    }

    #[test]
    fn forward_kinematics_rotates_children() {
        let sk = chain();
        sk.validate().unwrap();
        let mut pose = sk.rest_pose();
        pose.root_translation = [0.0, 0.0, 2.0];
        pose.rotations_zxy[1] = [90.0, 0.0, 0.0]; // about z: +y goes to -x
        let p = joint_positions(&sk, &pose);
        let close = |a: [f64; 3], b: [f64; 3]| (0..3).all(|i| (a[i] - b[i]).abs() < 1e-12);
        assert!(close(p[1], [0.0, 1.0, 2.0]));
        assert!(close(p[2], [-1.0, 1.0, 2.0]), "{:?}", p[2]);
        assert!(close(p[3], [1.0, 0.0, 2.0]));
    }

    #[test]
    fn euler_order_is_z_then_x_then_y() {
        let m = DMat3::from_cols_array_2d(&euler_zxy_matrix([30.0, 40.0, 50.0])).transpose();
        let e = DMat3::from_rotation_z(30f64.to_radians())
            * DMat3::from_rotation_x(40f64.to_radians())
            * DMat3::from_rotation_y(50f64.to_radians());
        assert!((m - e).abs().to_cols_array().iter().all(|v| *v < 1e-12));
    }

    #[test]
    fn validate_rejects_out_of_order() {
        let mut sk = chain();
        sk.joints.swap(1, 2);
        sk.joints[1].parent = Some(2);
        sk.joints[2].parent = Some(0);
        assert!(sk.validate().is_err());
        let mut sk = chain();
        sk.joints[2].name = "has space".into();
        assert!(sk.validate().is_err());
    }

    #[test]
    fn bvh_has_both_sections_and_one_line_per_frame() {
        let sk = chain();
        let poses = vec![sk.rest_pose(); 3];
        let text = bvh_text(&sk, &poses, 1.0 / 30.0).unwrap();
        assert!(text.starts_with("HIERARCHY\nROOT a\n"));
        assert!(text.contains("MOTION\nFrames: 3\nFrame Time: 0.033333\n"));
        assert_eq!(text.matches("End Site").count(), 2);
        let motion = text.split("Frame Time: 0.033333\n").nth(1).unwrap();
        assert_eq!(motion.lines().count(), 3);
        assert_eq!(motion.lines().next().unwrap().split(' ').count(), 6 + 3 * 3);
        assert!(bvh_text(&sk, &poses, 0.0).is_err());
    }
}
