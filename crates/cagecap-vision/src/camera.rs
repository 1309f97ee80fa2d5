//! The pinhole camera with OpenCV radial-tangential distortion (book §4.3.1).
//!
//! Conventions (OpenCV): a world point `X` maps to camera coordinates
//! `x_c = R·X + t` (`z` forward, `y` down); the normalized image point
//! `(x, y) = (x_c/z_c, y_c/z_c)` is distorted to `(x_d, y_d)` and mapped to
//! pixels by `K`: `u = f_x·x_d + s·y_d + c_x`, `v = f_y·y_d + c_y`. Pixel
//! centres lie at integer coordinates: pixel `(i, j)` (column `i`, row `j`)
//! covers `[i−½, i+½) × [j−½, j+½)`, so the image spans
//! `[−½, width−½) × [−½, height−½)`.

use crate::{Error, Result};

/// A calibrated camera (Hartley & Zisserman, *Multiple View Geometry*, ch. 6;
/// Savoye 2014 §4.3.1): intrinsics `K`, rotation `R`, translation `t` and the
/// optional OpenCV distortion `[k1, k2, p1, p2, k3]` (Brown 1966; Bradski &
/// Kaehler, *Learning OpenCV*), `x_c = R·X + t`.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    /// Unique name (the folder name of its silhouettes).
    pub name: String,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Intrinsics `[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`.
    pub k: [[f64; 3]; 3],
    /// World-to-camera rotation (orthonormal, det +1).
    pub r: [[f64; 3]; 3],
    /// World-to-camera translation.
    pub t: [f64; 3],
    /// OpenCV `[k1, k2, p1, p2, k3]`; `None` for an ideal pinhole.
    pub distortion: Option<[f64; 5]>,
}

/// Tolerance on `‖RᵀR − I‖` accepted by [`Camera::validate`].
pub const ROTATION_TOLERANCE: f64 = 1e-6;

impl Camera {
    /// An ideal pinhole camera looking from `eye` at `target`, `up` giving
    /// the image's upward direction (v decreases along it), with focal length
    /// `focal` pixels and the principal point at the image centre.
    pub fn look_at(
        name: &str,
        width: u32,
        height: u32,
        focal: f64,
        eye: [f64; 3],
        target: [f64; 3],
        up: [f64; 3],
    ) -> Result<Camera> {
        let fwd = normalize(sub(target, eye));
        let right = normalize(cross(fwd, up));
        if !(fwd.iter().chain(&right).all(|c| c.is_finite())) {
            return Err(Error::camera(
                name,
                "look_at needs distinct eye and target and an up vector not parallel to the view",
            ));
        }
        let down = cross(fwd, right);
        let r = [right, down, fwd];
        let t = neg(mat_vec(&r, eye));
        let cam = Camera {
            name: name.to_string(),
            width,
            height,
            k: [
                [focal, 0.0, (width as f64 - 1.0) / 2.0],
                [0.0, focal, (height as f64 - 1.0) / 2.0],
                [0.0, 0.0, 1.0],
            ],
            r,
            t,
            distortion: None,
        };
        cam.validate()?;
        Ok(cam)
    }

    /// Checks that the camera is usable: positive size, finite values, `K`
    /// upper triangular with positive focal lengths and `K[2] = [0, 0, 1]`,
    /// `R` orthonormal (within [`ROTATION_TOLERANCE`]) with det +1. The error
    /// names the camera and the problem.
    pub fn validate(&self) -> Result<()> {
        let err = |m: String| Err(Error::camera(&self.name, m));
        if self.name.is_empty() {
            return err("the camera has an empty name".into());
        }
        if self.width == 0 || self.height == 0 {
            return err(format!(
                "image size {}x{} is empty",
                self.width, self.height
            ));
        }
        let finite = self.k.iter().flatten().all(|v| v.is_finite())
            && self.r.iter().flatten().all(|v| v.is_finite())
            && self.t.iter().all(|v| v.is_finite())
            && self
                .distortion
                .is_none_or(|d| d.iter().all(|v| v.is_finite()));
        if !finite {
            return err("K, R, t or distortion holds a non-finite value".into());
        }
        let k = &self.k;
        if k[1][0] != 0.0 || k[2][0] != 0.0 || k[2][1] != 0.0 || k[2][2] != 1.0 {
            return err(format!(
                "K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got {k:?}"
            ));
        }
        if k[0][0] <= 0.0 || k[1][1] <= 0.0 {
            return err(format!(
                "focal lengths must be positive, got fx = {}, fy = {}",
                k[0][0], k[1][1]
            ));
        }
        let rtr = mat_mul(&transpose(&self.r), &self.r);
        let mut dev: f64 = 0.0;
        for (i, row) in rtr.iter().enumerate() {
            for (j, v) in row.iter().enumerate() {
                dev = dev.max((v - if i == j { 1.0 } else { 0.0 }).abs());
            }
        }
        if dev > ROTATION_TOLERANCE {
            return err(format!("R is not orthonormal (max |RᵀR − I| = {dev:.3e})"));
        }
        if det3(&self.r) < 0.0 {
            return err("R is a reflection (det R = −1); a rotation needs det R = +1".into());
        }
        Ok(())
    }

    /// World point to camera coordinates, `x_c = R·X + t`.
    #[inline]
    pub fn to_camera(&self, x: [f64; 3]) -> [f64; 3] {
        add(mat_vec(&self.r, x), self.t)
    }

    /// The optical centre in world coordinates, `C = −Rᵀ·t`.
    pub fn center(&self) -> [f64; 3] {
        neg(mat_vec(&transpose(&self.r), self.t))
    }

    /// Pixel coordinates of a world point, or `None` when it lies on or behind
    /// the camera plane (`z_c ≤ 0`). Points outside the image still project.
    #[inline]
    pub fn project(&self, x: [f64; 3]) -> Option<[f64; 2]> {
        self.project_with_depth(x).map(|(p, _)| p)
    }

    /// [`project`](Self::project) plus the camera-space depth `z_c`.
    #[inline]
    pub fn project_with_depth(&self, x: [f64; 3]) -> Option<([f64; 2], f64)> {
        let c = self.to_camera(x);
        if c[2] <= 0.0 || !c[2].is_finite() {
            return None;
        }
        Some((self.normalized_to_pixel([c[0] / c[2], c[1] / c[2]]), c[2]))
    }

    /// Normalized (undistorted) image point to pixels: distortion, then `K`.
    #[inline]
    pub fn normalized_to_pixel(&self, n: [f64; 2]) -> [f64; 2] {
        let [x, y] = self.distort(n);
        let k = &self.k;
        [k[0][0] * x + k[0][1] * y + k[0][2], k[1][1] * y + k[1][2]]
    }

    /// Pixel to normalized (undistorted) image point: `K⁻¹`, then the
    /// iterative inverse of the distortion ([`undistort`](Self::undistort)).
    pub fn pixel_to_normalized(&self, u: f64, v: f64) -> [f64; 2] {
        let k = &self.k;
        let yd = (v - k[1][2]) / k[1][1];
        let xd = (u - k[0][2] - k[0][1] * yd) / k[0][0];
        self.undistort([xd, yd])
    }

    /// OpenCV radial-tangential distortion of a normalized point:
    /// `x_d = x·(1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x y + p2 (r² + 2x²)`,
    /// `y_d = y·(1 + k1 r² + k2 r⁴ + k3 r⁶) + p1 (r² + 2y²) + 2 p2 x y`
    /// (Brown 1966, "Decentering distortion of lenses").
    #[inline]
    pub fn distort(&self, n: [f64; 2]) -> [f64; 2] {
        match &self.distortion {
            None => n,
            Some(d) => distort(d, n).0,
        }
    }

    /// Inverse of [`distort`](Self::distort) by Newton's method on the 2×2
    /// system `distort(x) = x_d`, started at `x_d` (OpenCV's
    /// `undistortPoints` uses the slower fixed-point form of the same
    /// equation). Converges to machine precision inside the region where the
    /// distortion is invertible; returns the best iterate otherwise.
    pub fn undistort(&self, nd: [f64; 2]) -> [f64; 2] {
        let Some(d) = &self.distortion else {
            return nd;
        };
        let mut x = nd;
        let mut best = (f64::INFINITY, x);
        for _ in 0..60 {
            let (f, j) = distort(d, x);
            let r = [f[0] - nd[0], f[1] - nd[1]];
            let res = r[0].abs().max(r[1].abs());
            if res < best.0 {
                best = (res, x);
            }
            if res < 1e-16 {
                break;
            }
            let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
            if det.abs() < 1e-300 || !det.is_finite() {
                break;
            }
            let dx = (j[1][1] * r[0] - j[0][1] * r[1]) / det;
            let dy = (j[0][0] * r[1] - j[1][0] * r[0]) / det;
            x = [x[0] - dx, x[1] - dy];
        }
        best.1
    }

    /// The viewing ray through pixel `(u, v)`: `(origin, unit direction)` in
    /// world coordinates, origin at the optical centre, `d ∝ Rᵀ·(x, y, 1)`
    /// with `(x, y)` the undistorted normalized point.
    pub fn ray(&self, u: f64, v: f64) -> ([f64; 3], [f64; 3]) {
        let [x, y] = self.pixel_to_normalized(u, v);
        let d = mat_vec(&transpose(&self.r), [x, y, 1.0]);
        (self.center(), normalize(d))
    }

    /// Whether pixel coordinates fall inside the image
    /// (`−½ ≤ u < width−½`, `−½ ≤ v < height−½`).
    #[inline]
    pub fn in_image(&self, p: [f64; 2]) -> bool {
        p[0] >= -0.5
            && p[1] >= -0.5
            && p[0] < self.width as f64 - 0.5
            && p[1] < self.height as f64 - 0.5
    }

    /// Whether a world point is in front of the camera and projects into the image.
    pub fn sees_point(&self, x: [f64; 3]) -> bool {
        self.project(x).is_some_and(|p| self.in_image(p))
    }

    /// Frustum test: `false` only when the axis-aligned box `[lo, hi]`
    /// certainly lies outside the viewing frustum (all eight corners beyond
    /// one of its planes, or behind the camera). Conservative: a `true` may
    /// be a box that just misses a frustum corner. The frustum's side planes
    /// pass through the undistorted image border (sampled along each side,
    /// so distortion widens rather than narrows it).
    pub fn sees_box(&self, lo: [f64; 3], hi: [f64; 3]) -> bool {
        let [xmin, xmax, ymin, ymax] = self.normalized_bounds();
        let corners: Vec<[f64; 3]> = (0..8)
            .map(|i| {
                let p = [
                    if i & 1 == 0 { lo[0] } else { hi[0] },
                    if i & 2 == 0 { lo[1] } else { hi[1] },
                    if i & 4 == 0 { lo[2] } else { hi[2] },
                ];
                self.to_camera(p)
            })
            .collect();
        let planes: [fn(&[f64; 3], f64) -> f64; 4] = [
            |c, b| c[0] - b * c[2],
            |c, b| b * c[2] - c[0],
            |c, b| c[1] - b * c[2],
            |c, b| b * c[2] - c[1],
        ];
        if corners.iter().all(|c| c[2] <= 0.0) {
            return false;
        }
        for (plane, b) in planes.iter().zip([xmin, xmax, ymin, ymax]) {
            if corners.iter().all(|c| plane(c, b) < 0.0) {
                return false;
            }
        }
        true
    }

    /// Bounds `[x_min, x_max, y_min, y_max]` of the image border in
    /// normalized undistorted coordinates (border sampled every few pixels).
    pub fn normalized_bounds(&self) -> [f64; 4] {
        let (w, h) = (self.width as f64 - 0.5, self.height as f64 - 0.5);
        let mut b = [
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ];
        let steps = if self.distortion.is_some() { 32 } else { 1 };
        for s in 0..=steps {
            let a = s as f64 / steps as f64;
            for (u, v) in [
                (-0.5 + a * (w + 0.5), -0.5),
                (-0.5 + a * (w + 0.5), h),
                (-0.5, -0.5 + a * (h + 0.5)),
                (w, -0.5 + a * (h + 0.5)),
            ] {
                let [x, y] = self.pixel_to_normalized(u, v);
                b[0] = b[0].min(x);
                b[1] = b[1].max(x);
                b[2] = b[2].min(y);
                b[3] = b[3].max(y);
            }
        }
        b
    }

    /// The 3×4 projection matrix `P = K·[R | t]` (ignores distortion).
    pub fn projection_matrix(&self) -> [[f64; 4]; 3] {
        let kr = mat_mul(&self.k, &self.r);
        let kt = mat_vec(&self.k, self.t);
        [0, 1, 2].map(|i| [kr[i][0], kr[i][1], kr[i][2], kt[i]])
    }

    /// A camera from a 3×4 projection matrix, by the RQ decomposition of
    /// [`decompose_projection`]. `P` is taken up to scale and sign.
    pub fn from_projection_matrix(
        name: &str,
        width: u32,
        height: u32,
        p: &[[f64; 4]; 3],
    ) -> Result<Camera> {
        let (k, r, t) = decompose_projection(p).map_err(|m| Error::camera(name, m))?;
        let cam = Camera {
            name: name.to_string(),
            width,
            height,
            k,
            r,
            t,
            distortion: None,
        };
        cam.validate()?;
        Ok(cam)
    }
}

/// RQ decomposition of a projection matrix `P = λ·K·[R | t]` (Hartley &
/// Zisserman, *Multiple View Geometry*, §6.2.4): `K` upper triangular with
/// positive focal lengths and `K[2][2] = 1`, `R` a rotation (det +1), `t =
/// K⁻¹·p₄/λ`. Since `P` is homogeneous its sign is chosen so that
/// `det M > 0` (`M` the left 3×3 block), which puts the scene in front.
/// Computed by Gram–Schmidt on the rows of `M` from the last one up.
pub fn decompose_projection(
    p: &[[f64; 4]; 3],
) -> std::result::Result<([[f64; 3]; 3], [[f64; 3]; 3], [f64; 3]), String> {
    if !p.iter().flatten().all(|v| v.is_finite()) {
        return Err("the projection matrix holds a non-finite value".into());
    }
    let mut m = [0, 1, 2].map(|i| [p[i][0], p[i][1], p[i][2]]);
    let mut p4 = [p[0][3], p[1][3], p[2][3]];
    let det = det3(&m);
    let scale = m.iter().flatten().fold(0.0f64, |a, v| a.max(v.abs()));
    if det.abs() <= 1e-12 * scale.powi(3) || scale == 0.0 {
        return Err("the projection matrix's left 3×3 block is singular".into());
    }
    if det < 0.0 {
        m = m.map(|row| neg(row));
        p4 = neg(p4);
    }
    let k33 = norm(m[2]);
    let r3 = scale3(m[2], 1.0 / k33);
    let k23 = dot(m[1], r3);
    let q2 = sub(m[1], scale3(r3, k23));
    let k22 = norm(q2);
    let r2 = scale3(q2, 1.0 / k22);
    let k13 = dot(m[0], r3);
    let k12 = dot(m[0], r2);
    let q1 = sub(sub(m[0], scale3(r2, k12)), scale3(r3, k13));
    let k11 = norm(q1);
    let r1 = scale3(q1, 1.0 / k11);
    // t = K_raw⁻¹ p4 by back substitution.
    let t3 = p4[2] / k33;
    let t2 = (p4[1] - k23 * t3) / k22;
    let t1 = (p4[0] - k12 * t2 - k13 * t3) / k11;
    let k = [
        [k11 / k33, k12 / k33, k13 / k33],
        [0.0, k22 / k33, k23 / k33],
        [0.0, 0.0, 1.0],
    ];
    Ok((k, [r1, r2, r3], [t1, t2, t3]))
}

/// Distortion of a normalized point and its 2×2 Jacobian.
#[inline]
fn distort(d: &[f64; 5], [x, y]: [f64; 2]) -> ([f64; 2], [[f64; 2]; 2]) {
    let [k1, k2, p1, p2, k3] = *d;
    let r2 = x * x + y * y;
    let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
    let dr = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2); // d radial / d r²
    let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
    let yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
    let jxx = radial + 2.0 * x * x * dr + 2.0 * p1 * y + 6.0 * p2 * x;
    let jxy = 2.0 * x * y * dr + 2.0 * p1 * x + 2.0 * p2 * y;
    let jyx = 2.0 * x * y * dr + 2.0 * p1 * x + 2.0 * p2 * y;
    let jyy = radial + 2.0 * y * y * dr + 6.0 * p1 * y + 2.0 * p2 * x;
    ([xd, yd], [[jxx, jxy], [jyx, jyy]])
}

// Small 3-vector / 3×3 helpers on plain arrays.
#[inline]
pub(crate) fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
#[inline]
pub(crate) fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
#[inline]
pub(crate) fn neg(a: [f64; 3]) -> [f64; 3] {
    [-a[0], -a[1], -a[2]]
}
#[inline]
pub(crate) fn scale3(a: [f64; 3], s: f64) -> [f64; 3] {
    [a[0] * s, a[1] * s, a[2] * s]
}
#[inline]
pub(crate) fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
#[inline]
pub(crate) fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
#[inline]
pub(crate) fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}
#[inline]
pub(crate) fn normalize(a: [f64; 3]) -> [f64; 3] {
    scale3(a, 1.0 / norm(a))
}
#[inline]
pub(crate) fn mat_vec(m: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [dot(m[0], v), dot(m[1], v), dot(m[2], v)]
}
pub(crate) fn transpose(m: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    [0, 1, 2].map(|i| [m[0][i], m[1][i], m[2][i]])
}
pub(crate) fn mat_mul(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let bt = transpose(b);
    [0, 1, 2].map(|i| [0, 1, 2].map(|j| dot(a[i], bt[j])))
}
pub(crate) fn det3(m: &[[f64; 3]; 3]) -> f64 {
    dot(m[0], cross(m[1], m[2]))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn test_camera() -> Camera {
        let mut c = Camera::look_at(
            "c",
            1600,
            1200,
            1500.0,
            [3.0, 1.0, 2.0],
            [0.0, 0.2, 0.0],
            [0.0, 1.0, 0.0],
        )
        .unwrap();
        c.k[0][2] = 803.2;
        c.k[1][2] = 597.9;
        c.k[0][1] = 0.7;
        c.k[1][1] = 1490.0;
        c.distortion = Some([-0.21, 0.08, 0.0012, -0.0007, -0.012]);
        c
    }

    #[test]
    fn projection_and_ray_agree() {
        let c = test_camera();
        for &(u, v) in &[
            (0.0, 0.0),
            (800.0, 600.0),
            (1599.0, 1199.0),
            (10.5, 1100.25),
        ] {
            let (o, d) = c.ray(u, v);
            assert!((norm(d) - 1.0).abs() < 1e-12);
            for s in [0.5, 2.0, 7.0] {
                let p = c.project(add(o, scale3(d, s))).unwrap();
                assert!(
                    (p[0] - u).abs() < 1e-9 && (p[1] - v).abs() < 1e-9,
                    "{p:?} vs {u},{v}"
                );
            }
        }
        assert!(
            c.project(add(c.center(), scale3(c.ray(800.0, 600.0).1, -1.0)))
                .is_none()
        );
    }

    #[test]
    fn distortion_round_trips_to_1e9_pixels() {
        let c = test_camera();
        for i in 0..=40 {
            for j in 0..=30 {
                let (u, v) = (i as f64 * 40.0 - 0.5, j as f64 * 40.0 - 0.5);
                let n = c.pixel_to_normalized(u, v);
                let p = c.normalized_to_pixel(n);
                assert!(
                    (p[0] - u).abs() < 1e-9 && (p[1] - v).abs() < 1e-9,
                    "({u},{v}) -> {p:?}"
                );
            }
        }
    }

    #[test]
    fn rq_round_trips() {
        let c = test_camera();
        let p = c.projection_matrix();
        for s in [1.0, -3.5, 1e-3] {
            let ps = p.map(|row| row.map(|v| v * s));
            let (k, r, t) = decompose_projection(&ps).unwrap();
            for i in 0..3 {
                for j in 0..3 {
                    assert!((k[i][j] - c.k[i][j]).abs() < 1e-9 * 1500.0, "K {k:?}");
                    assert!((r[i][j] - c.r[i][j]).abs() < 1e-12, "R");
                }
                assert!((t[i] - c.t[i]).abs() < 1e-10, "t");
            }
        }
        let singular = [
            [1.0, 2.0, 3.0, 0.0],
            [2.0, 4.0, 6.0, 0.0],
            [0.0, 0.0, 1.0, 1.0],
        ];
        assert!(decompose_projection(&singular).is_err());
    }

    #[test]
    fn validation_names_the_camera() {
        let mut c = test_camera();
        c.r[0][0] += 0.01;
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("\"c\"") && e.contains("orthonormal"), "{e}");
        let mut c = test_camera();
        c.t[1] = f64::NAN;
        assert!(c.validate().unwrap_err().to_string().contains("non-finite"));
        let mut c = test_camera();
        c.r[2] = neg(c.r[2]);
        assert!(c.validate().unwrap_err().to_string().contains("reflection"));
    }

    #[test]
    fn frustum_test() {
        let c = test_camera();
        assert!(c.sees_box([-0.1; 3], [0.1; 3]));
        // Behind the camera.
        let behind = sub(c.center(), scale3(c.ray(800.0, 600.0).1, 2.0));
        assert!(!c.sees_box(sub(behind, [0.1; 3]), add(behind, [0.1; 3])));
        // Far off to the side.
        let side = add(c.center(), scale3(c.r[0], 50.0));
        assert!(!c.sees_box(sub(side, [0.1; 3]), add(side, [0.1; 3])));
        assert!(c.sees_point([0.0, 0.2, 0.0]));
    }
}
