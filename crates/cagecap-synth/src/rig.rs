//! Fitting a ring of calibrated cameras around a moving subject.
//!
//! The cameras stand on a circle around the vertical axis through the centre
//! of the subject's bounding box over the whole sequence, at alternating
//! elevations, all looking at that centre (the layout of the multi-view
//! studios of the book's chapter 4, §4.3.1, and of Vlasic et al. 2008). Each
//! camera's focal length and principal point are then chosen so that the
//! subject, over the whole sequence, spans `fill` of the image height and is
//! centred: with `(u', v') = (x/z, y/z)` the normalized projections of every
//! point of every frame, `f = fill · H / (v'_max − v'_min)` (reduced if the
//! width would overflow 95% of `W`) and
//! `c = ((W−1)/2, (H−1)/2) − f · (u'_max + u'_min, v'_max + v'_min)/2`.
//! Cameras follow OpenCV: `x_cam = R·X + t`, pixel `(f·x/z + cx, f·y/z + cy)`,
//! `v` pointing down.

use crate::{Error, Result};
use cagecap_vision::Camera;
use glam::DVec3;
use rayon::prelude::*;

/// What rig to build.
#[derive(Debug, Clone, PartialEq)]
pub struct RigSpec {
    /// Number of cameras on the ring (at least 1).
    pub cameras: usize,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Fraction of the image height the subject spans (0.7).
    pub fill: f64,
    /// The world's up direction (unit length after normalization).
    pub up: [f64; 3],
    /// Elevations of even and odd cameras above the horizon, degrees.
    pub elevations_deg: [f64; 2],
    /// Distance of the cameras from the centre, in subject heights.
    pub distance: f64,
}

impl RigSpec {
    /// `cameras` at `width`×`height`, 70% fill, Y up, elevations 8° and 25°,
    /// at 2.3 subject heights.
    pub fn new(cameras: usize, width: u32, height: u32) -> Self {
        RigSpec {
            cameras,
            width,
            height,
            fill: 0.7,
            up: [0.0, 1.0, 0.0],
            elevations_deg: [8.0, 25.0],
            distance: 2.3,
        }
    }
}

/// Builds the ring rig of `spec` around every point of every frame of
/// `frames` (see the module documentation). Camera `i` is named `cam<i>`,
/// stands at azimuth `2πi/n` (camera 0 on the side of the horizontal axis
/// least aligned with `up`, i.e. +Z for Y up, in front of the performer)
/// and has no distortion.
pub fn fit_ring_rig(frames: &[Vec<[f64; 3]>], spec: &RigSpec) -> Result<Vec<Camera>> {
    if spec.cameras == 0 || spec.width < 8 || spec.height < 8 {
        return Err(Error::Invalid(format!(
            "a rig of {} cameras at {}x{} cannot be built: ask for at least 1 camera of 8x8 pixels",
            spec.cameras, spec.width, spec.height
        )));
    }
    if !(spec.fill > 0.05 && spec.fill <= 1.0) || !(spec.distance > 0.5) {
        return Err(Error::Invalid(format!(
            "fill {} must be in (0.05, 1] and distance {} above 0.5 subject heights",
            spec.fill, spec.distance
        )));
    }
    if spec.elevations_deg.iter().any(|e| !(e.abs() < 80.0)) {
        return Err(Error::Invalid(
            "camera elevations must be within ±80°".into(),
        ));
    }
    let up = DVec3::from_array(spec.up).normalize_or_zero();
    if up == DVec3::ZERO || !up.is_finite() {
        return Err(Error::Invalid(
            "the up direction must be a non-zero vector".into(),
        ));
    }
    let mut lo = DVec3::splat(f64::INFINITY);
    let mut hi = DVec3::splat(f64::NEG_INFINITY);
    let mut count = 0usize;
    for f in frames {
        for &p in f {
            let p = DVec3::from_array(p);
            lo = lo.min(p);
            hi = hi.max(p);
        }
        count += f.len();
    }
    if count == 0 {
        return Err(Error::Invalid(
            "the sequence has no vertices to frame".into(),
        ));
    }
    let centre = (lo + hi) * 0.5;
    // Horizontal basis: the world axis least aligned with up, orthogonalized.
    let axis = [DVec3::Z, DVec3::X, DVec3::Y]
        .into_iter()
        .min_by(|a, b| a.dot(up).abs().total_cmp(&b.dot(up).abs()))
        .unwrap();
    let a1 = (axis - up * axis.dot(up)).normalize();
    let a2 = up.cross(a1);
    // Subject height along up, and radius about the vertical axis.
    let (mut hmin, mut hmax, mut radius) = (f64::INFINITY, f64::NEG_INFINITY, 0.0f64);
    for f in frames {
        for &p in f {
            let d = DVec3::from_array(p) - centre;
            let h = d.dot(up);
            hmin = hmin.min(h);
            hmax = hmax.max(h);
            radius = radius.max((d - up * h).length());
        }
    }
    let height = (hmax - hmin).max(radius).max(1e-9);
    let dist = (spec.distance * height).max(3.0 * radius);
    let (w, h) = (spec.width as f64, spec.height as f64);
    (0..spec.cameras)
        .map(|i| {
            let az = std::f64::consts::TAU * i as f64 / spec.cameras as f64;
            let el = spec.elevations_deg[i % 2].to_radians();
            let dir = a1 * az.cos() + a2 * az.sin();
            let eye = centre + dist * (dir * el.cos() + up * el.sin());
            let z = (centre - eye).normalize();
            let x = z.cross(up).normalize();
            let y = z.cross(x);
            let r = glam::DMat3::from_cols(x, y, z).transpose();
            let t = -(r * eye);
            let name = format!("cam{i}");
            // Normalized projection extents over every point of every frame.
            let ext = frames
                .par_iter()
                .map(|f| {
                    let mut e = [
                        f64::INFINITY,
                        f64::NEG_INFINITY,
                        f64::INFINITY,
                        f64::NEG_INFINITY,
                        f64::INFINITY,
                    ];
                    for &p in f {
                        let c = r * DVec3::from_array(p) + t;
                        let (u, v) = (c.x / c.z, c.y / c.z);
                        e = [
                            e[0].min(u),
                            e[1].max(u),
                            e[2].min(v),
                            e[3].max(v),
                            e[4].min(c.z),
                        ];
                    }
                    e
                })
                .reduce(
                    || {
                        [
                            f64::INFINITY,
                            f64::NEG_INFINITY,
                            f64::INFINITY,
                            f64::NEG_INFINITY,
                            f64::INFINITY,
                        ]
                    },
                    |a, b| {
                        [
                            a[0].min(b[0]),
                            a[1].max(b[1]),
                            a[2].min(b[2]),
                            a[3].max(b[3]),
                            a[4].min(b[4]),
                        ]
                    },
                );
            if !(ext[4] > 0.05 * dist) {
                return Err(Error::Invalid(format!(
                    "{name}: part of the subject is behind the camera; increase the rig distance"
                )));
            }
            let mut f = spec.fill * h / (ext[3] - ext[2]).max(1e-12);
            if f * (ext[1] - ext[0]) > 0.95 * w {
                f = 0.95 * w / (ext[1] - ext[0]);
            }
            let cx = (w - 1.0) * 0.5 - f * (ext[0] + ext[1]) * 0.5;
            let cy = (h - 1.0) * 0.5 - f * (ext[2] + ext[3]) * 0.5;
            let rt = r.transpose();
            let cam = Camera {
                name,
                width: spec.width,
                height: spec.height,
                k: [[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]],
                r: [
                    rt.x_axis.to_array(),
                    rt.y_axis.to_array(),
                    rt.z_axis.to_array(),
                ],
                t: t.to_array(),
                distortion: None,
            };
            cam.validate()?;
            Ok(cam)
        })
        .collect()
}
