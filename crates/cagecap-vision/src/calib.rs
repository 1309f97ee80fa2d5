//! Calibration import and export: `cameras.json` (ours), COLMAP text,
//! per-camera projection matrices, nerfstudio `transforms.json`, and the
//! layout of the Vlasic et al. 2008 datasets. `docs/formats.md` describes
//! each form; every reader returns the same [`Camera`]s (OpenCV convention)
//! for the same rig.

use crate::camera::{Camera, mat_vec, neg, transpose};
use crate::{Error, Result};
use cagecap_geom::io::write_atomic;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct CameraJson {
    name: String,
    width: u32,
    height: u32,
    #[serde(rename = "K")]
    k: [[f64; 3]; 3],
    #[serde(rename = "R")]
    r: [[f64; 3]; 3],
    t: [f64; 3],
    #[serde(default, skip_serializing_if = "Option::is_none")]
    distortion: Option<[f64; 5]>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RigJson {
    cameras: Vec<CameraJson>,
}

/// Which calibration form [`read_rig`] found in a capture folder.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RigSource {
    /// `cameras.json`.
    CamerasJson,
    /// COLMAP `cameras.txt` + `images.txt` (in the folder or `sparse/0/`).
    Colmap,
    /// `calib/<camera>.P` projection matrices.
    ProjectionMatrices,
    /// nerfstudio `transforms.json`.
    Transforms,
    /// Vlasic et al. 2008: `calibration/CameraN.Pmat.cal` (+ `CameraN.rad`).
    Vlasic,
}

/// Reads the cameras of a capture folder: `cameras.json`, else COLMAP text,
/// else `calib/*.P`, else `transforms.json`, else the Vlasic layout. Every
/// camera is validated ([`Camera::validate`]) and names must be unique.
pub fn read_rig(capture_dir: impl AsRef<Path>) -> Result<Vec<Camera>> {
    read_rig_with_source(capture_dir).map(|(c, _)| c)
}

/// [`read_rig`], also telling which form was read.
pub fn read_rig_with_source(capture_dir: impl AsRef<Path>) -> Result<(Vec<Camera>, RigSource)> {
    let dir = capture_dir.as_ref();
    if !dir.is_dir() {
        return Err(Error::Missing {
            path: dir.to_path_buf(),
            message: "capture folder does not exist".into(),
        });
    }
    let (cams, source) = if dir.join("cameras.json").is_file() {
        (
            read_cameras_json(dir.join("cameras.json"))?,
            RigSource::CamerasJson,
        )
    } else if let Some(colmap) = colmap_dir(dir) {
        (read_colmap(&colmap)?, RigSource::Colmap)
    } else if dir.join("calib").is_dir() && !list_with_suffix(&dir.join("calib"), ".P")?.is_empty()
    {
        (read_projection_dir(dir)?, RigSource::ProjectionMatrices)
    } else if dir.join("transforms.json").is_file() {
        (
            read_transforms_json(dir.join("transforms.json"))?,
            RigSource::Transforms,
        )
    } else if dir.join("calibration").is_dir() {
        (read_vlasic(dir)?, RigSource::Vlasic)
    } else {
        return Err(Error::Missing {
            path: dir.to_path_buf(),
            message:
                "no calibration found: expected cameras.json, COLMAP cameras.txt + images.txt, \
                      calib/<camera>.P, transforms.json or calibration/CameraN.Pmat.cal"
                    .into(),
        });
    };
    check_rig(&cams)?;
    Ok((cams, source))
}

/// Validates every camera and checks that names are unique and non-empty.
pub fn check_rig(cams: &[Camera]) -> Result<()> {
    if cams.is_empty() {
        return Err(Error::Invalid("the rig has no cameras".into()));
    }
    for (i, c) in cams.iter().enumerate() {
        c.validate()?;
        if cams[..i].iter().any(|d| d.name == c.name) {
            return Err(Error::camera(&c.name, "two cameras share this name"));
        }
    }
    Ok(())
}

/// Reads a `cameras.json` file (format in `docs/formats.md`). Unknown keys
/// are errors, so a typo in a key is reported with its line and column.
pub fn read_cameras_json(path: impl AsRef<Path>) -> Result<Vec<Camera>> {
    let path = path.as_ref();
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let rig: RigJson = serde_json::from_str(&text).map_err(|e| {
        Error::parse(
            path,
            format!("line {}, column {}", e.line(), e.column()),
            e.to_string(),
        )
    })?;
    let cams: Vec<Camera> = rig
        .cameras
        .into_iter()
        .map(|c| Camera {
            name: c.name,
            width: c.width,
            height: c.height,
            k: c.k,
            r: c.r,
            t: c.t,
            distortion: c.distortion,
        })
        .collect();
    for c in &cams {
        c.validate()
            .map_err(|e| Error::parse(path, "cameras", e.to_string()))?;
    }
    Ok(cams)
}

/// Writes `cameras.json` atomically (all or nothing). Values are written in
/// shortest round-trip form, so reading gives back the same bits.
pub fn write_cameras_json(path: impl AsRef<Path>, cameras: &[Camera]) -> Result<()> {
    check_rig(cameras)?;
    let rig = RigJson {
        cameras: cameras
            .iter()
            .map(|c| CameraJson {
                name: c.name.clone(),
                width: c.width,
                height: c.height,
                k: c.k,
                r: c.r,
                t: c.t,
                distortion: c.distortion,
            })
            .collect(),
    };
    let text = serde_json::to_string_pretty(&rig).map_err(|e| Error::Invalid(e.to_string()))?;
    write_atomic(path, |w| w.write_all(text.as_bytes()).map(|_| ()))?;
    Ok(())
}

fn colmap_dir(dir: &Path) -> Option<PathBuf> {
    [
        dir.to_path_buf(),
        dir.join("sparse").join("0"),
        dir.join("sparse"),
    ]
    .into_iter()
    .find(|d| d.join("cameras.txt").is_file() && d.join("images.txt").is_file())
}

/// Lines of a text file without comments (`#`) and surrounding blanks,
/// with their 1-based line numbers; `keep_empty` keeps blank lines.
fn text_lines(path: &Path, keep_empty: bool) -> Result<Vec<(usize, String)>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    Ok(text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim_start().starts_with('#'))
        .map(|(i, l)| (i + 1, l.trim().to_string()))
        .filter(|(_, l)| keep_empty || !l.is_empty())
        .collect())
}

fn parse_f64(path: &Path, line: usize, tok: &str) -> Result<f64> {
    let v: f64 = tok.parse().map_err(|_| {
        Error::parse(
            path,
            format!("line {line}"),
            format!("{tok:?} is not a number"),
        )
    })?;
    if !v.is_finite() {
        return Err(Error::parse(
            path,
            format!("line {line}"),
            format!("{tok:?} is not finite"),
        ));
    }
    Ok(v)
}

/// Reads COLMAP's text model (`cameras.txt` + `images.txt` in `dir`;
/// Schönberger & Frahm, "Structure-from-Motion Revisited", CVPR 2016).
/// Models SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL and OPENCV. A
/// camera is named by the first path component of its image NAME without
/// extension; several images of one camera (a video) must share its pose.
/// COLMAP's principal point is shifted by −½ pixel into the OpenCV
/// convention (COLMAP puts the top-left pixel's centre at (0.5, 0.5)).
pub fn read_colmap(dir: impl AsRef<Path>) -> Result<Vec<Camera>> {
    let dir = dir.as_ref();
    let cam_path = dir.join("cameras.txt");
    let mut intrinsics: Vec<(u64, u32, u32, [[f64; 3]; 3], Option<[f64; 5]>)> = Vec::new();
    for (ln, line) in text_lines(&cam_path, false)? {
        let toks: Vec<&str> = line.split_ascii_whitespace().collect();
        let bad = |m: String| Error::parse(&cam_path, format!("line {ln}"), m);
        if toks.len() < 4 {
            return Err(bad("expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]".into()));
        }
        let id: u64 = toks[0]
            .parse()
            .map_err(|_| bad(format!("bad CAMERA_ID {:?}", toks[0])))?;
        let w: u32 = toks[2]
            .parse()
            .map_err(|_| bad(format!("bad WIDTH {:?}", toks[2])))?;
        let h: u32 = toks[3]
            .parse()
            .map_err(|_| bad(format!("bad HEIGHT {:?}", toks[3])))?;
        let p = toks[4..]
            .iter()
            .map(|t| parse_f64(&cam_path, ln, t))
            .collect::<Result<Vec<f64>>>()?;
        let need = match toks[1] {
            "SIMPLE_PINHOLE" => 3,
            "PINHOLE" => 4,
            "SIMPLE_RADIAL" => 4,
            "RADIAL" => 5,
            "OPENCV" => 8,
            m => {
                return Err(bad(format!(
                    "camera model {m:?} is not supported (SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV)"
                )));
            }
        };
        if p.len() != need {
            return Err(bad(format!(
                "model {} takes {need} parameters, found {}",
                toks[1],
                p.len()
            )));
        }
        let (fx, fy, cx, cy, d) = match toks[1] {
            "SIMPLE_PINHOLE" => (p[0], p[0], p[1], p[2], None),
            "PINHOLE" => (p[0], p[1], p[2], p[3], None),
            "SIMPLE_RADIAL" => (p[0], p[0], p[1], p[2], Some([p[3], 0.0, 0.0, 0.0, 0.0])),
            "RADIAL" => (p[0], p[0], p[1], p[2], Some([p[3], p[4], 0.0, 0.0, 0.0])),
            _ => (p[0], p[1], p[2], p[3], Some([p[4], p[5], p[6], p[7], 0.0])),
        };
        let k = [[fx, 0.0, cx - 0.5], [0.0, fy, cy - 0.5], [0.0, 0.0, 1.0]];
        intrinsics.push((id, w, h, k, d));
    }
    let img_path = dir.join("images.txt");
    let lines = text_lines(&img_path, true)?;
    // Drop leading blank lines; then image lines alternate with point lines.
    let mut it = lines.iter().skip_while(|(_, l)| l.is_empty());
    let mut cams: Vec<Camera> = Vec::new();
    while let Some((ln, line)) = it.next() {
        if line.is_empty() {
            continue;
        }
        let toks: Vec<&str> = line.split_ascii_whitespace().collect();
        let bad = |m: String| Error::parse(&img_path, format!("line {ln}"), m);
        if toks.len() < 10 {
            return Err(bad(
                "expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME".into()
            ));
        }
        let v = toks[1..8]
            .iter()
            .map(|t| parse_f64(&img_path, *ln, t))
            .collect::<Result<Vec<f64>>>()?;
        let cam_id: u64 = toks[8]
            .parse()
            .map_err(|_| bad(format!("bad CAMERA_ID {:?}", toks[8])))?;
        let name_field = toks[9..].join(" ");
        let name = image_camera_name(&name_field);
        let Some(&(_, w, h, k, d)) = intrinsics.iter().find(|c| c.0 == cam_id) else {
            return Err(bad(format!("CAMERA_ID {cam_id} is not in cameras.txt")));
        };
        let qn = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2] + v[3] * v[3]).sqrt();
        if !(qn > 0.0) {
            return Err(bad("zero quaternion".into()));
        }
        let r = quat_to_matrix([v[0] / qn, v[1] / qn, v[2] / qn, v[3] / qn]);
        let cam = Camera {
            name: name.clone(),
            width: w,
            height: h,
            k,
            r,
            t: [v[4], v[5], v[6]],
            distortion: d,
        };
        // The points line that follows each image line.
        let _ = it.next();
        if let Some(prev) = cams.iter().find(|c| c.name == name) {
            if !same_camera(prev, &cam, 1e-9) {
                return Err(bad(format!(
                    "image {name_field:?} gives camera {name:?} a different calibration than an earlier image"
                )));
            }
            continue;
        }
        cams.push(cam);
    }
    if cams.is_empty() {
        return Err(Error::parse(&img_path, "file", "no images"));
    }
    Ok(cams)
}

fn image_camera_name(path: &str) -> String {
    let first = path.split(['/', '\\']).next().unwrap_or(path);
    match first.rfind('.') {
        Some(i) if i > 0 => first[..i].to_string(),
        _ => first.to_string(),
    }
}

fn same_camera(a: &Camera, b: &Camera, tol: f64) -> bool {
    let close = |x: &[f64], y: &[f64]| {
        x.iter()
            .zip(y)
            .all(|(p, q)| (p - q).abs() <= tol * (1.0 + p.abs()))
    };
    a.width == b.width
        && a.height == b.height
        && close(a.k.as_flattened(), b.k.as_flattened())
        && close(a.r.as_flattened(), b.r.as_flattened())
        && close(&a.t, &b.t)
        && a.distortion.is_some() == b.distortion.is_some()
        && close(
            &a.distortion.unwrap_or([0.0; 5]),
            &b.distortion.unwrap_or([0.0; 5]),
        )
}

/// Rotation matrix of a unit quaternion `(w, x, y, z)` (Hamilton convention, as COLMAP).
pub fn quat_to_matrix([w, x, y, z]: [f64; 4]) -> [[f64; 3]; 3] {
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

/// Unit quaternion `(w, x, y, z)` of a rotation matrix (Shepperd's method), `w ≥ 0`.
pub fn matrix_to_quat(r: &[[f64; 3]; 3]) -> [f64; 4] {
    let tr = r[0][0] + r[1][1] + r[2][2];
    let q = if tr > 0.0 {
        let s = (tr + 1.0).sqrt() * 2.0;
        [
            0.25 * s,
            (r[2][1] - r[1][2]) / s,
            (r[0][2] - r[2][0]) / s,
            (r[1][0] - r[0][1]) / s,
        ]
    } else if r[0][0] > r[1][1] && r[0][0] > r[2][2] {
        let s = (1.0 + r[0][0] - r[1][1] - r[2][2]).sqrt() * 2.0;
        [
            (r[2][1] - r[1][2]) / s,
            0.25 * s,
            (r[0][1] + r[1][0]) / s,
            (r[0][2] + r[2][0]) / s,
        ]
    } else if r[1][1] > r[2][2] {
        let s = (1.0 + r[1][1] - r[0][0] - r[2][2]).sqrt() * 2.0;
        [
            (r[0][2] - r[2][0]) / s,
            (r[0][1] + r[1][0]) / s,
            0.25 * s,
            (r[1][2] + r[2][1]) / s,
        ]
    } else {
        let s = (1.0 + r[2][2] - r[0][0] - r[1][1]).sqrt() * 2.0;
        [
            (r[1][0] - r[0][1]) / s,
            (r[0][2] + r[2][0]) / s,
            (r[1][2] + r[2][1]) / s,
            0.25 * s,
        ]
    };
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    let s = if q[0] < 0.0 { -1.0 / n } else { 1.0 / n };
    q.map(|v| v * s)
}

/// Reads a text file of twelve numbers, a 3×4 matrix in row order.
pub fn read_matrix_3x4(path: impl AsRef<Path>) -> Result<[[f64; 4]; 3]> {
    let path = path.as_ref();
    let mut vals = Vec::with_capacity(12);
    for (ln, line) in text_lines(path, false)? {
        for tok in line.split(|c: char| c.is_ascii_whitespace() || c == ',') {
            if !tok.is_empty() {
                if vals.len() == 12 {
                    return Err(Error::parse(
                        path,
                        format!("line {ln}"),
                        "more than 12 numbers in a 3×4 matrix",
                    ));
                }
                vals.push(parse_f64(path, ln, tok)?);
            }
        }
    }
    if vals.len() != 12 {
        return Err(Error::parse(
            path,
            "file",
            format!("a 3×4 matrix needs 12 numbers, found {}", vals.len()),
        ));
    }
    Ok([0, 1, 2].map(|i| {
        [
            vals[4 * i],
            vals[4 * i + 1],
            vals[4 * i + 2],
            vals[4 * i + 3],
        ]
    }))
}

fn list_with_suffix(dir: &Path, suffix: &str) -> Result<Vec<PathBuf>> {
    let mut out: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| Error::io(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.is_file()
                && p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.ends_with(suffix))
        })
        .collect();
    out.sort_by(|a, b| crate::capture::natural_cmp(&a.to_string_lossy(), &b.to_string_lossy()));
    Ok(out)
}

/// Size of the first image in `dir` whose file name starts with `prefix`.
fn first_image_size(dir: &Path, prefix: &str) -> Option<(u32, u32, PathBuf)> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .ok()?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with(prefix))
                && crate::mask::is_image_path(p)
        })
        .collect();
    files.sort_by(|a, b| crate::capture::natural_cmp(&a.to_string_lossy(), &b.to_string_lossy()));
    let p = files.into_iter().next()?;
    let (w, h) = crate::mask::image_size(&p).ok()?;
    Some((w, h, p))
}

/// Reads `calib/<camera>.P` projection matrices (three rows of four numbers),
/// each decomposed by RQ ([`crate::camera::decompose_projection`]). A `.P`
/// file carries no image size, so it is taken from the camera's first
/// silhouette (`silhouettes/<camera>/`), else its first colour frame
/// (`images/<camera>/`).
pub fn read_projection_dir(capture_dir: impl AsRef<Path>) -> Result<Vec<Camera>> {
    let dir = capture_dir.as_ref();
    let mut cams = Vec::new();
    for p in list_with_suffix(&dir.join("calib"), ".P")? {
        let name = p
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or_default()
            .to_string();
        let m = read_matrix_3x4(&p)?;
        let (w, h, _) = first_image_size(&dir.join("silhouettes").join(&name), "")
            .or_else(|| first_image_size(&dir.join("images").join(&name), ""))
            .ok_or_else(|| {
                Error::camera(
                    &name,
                    format!(
                        "{} gives no image size; put its masks in silhouettes/{name}/ or its frames in images/{name}/",
                        p.display()
                    ),
                )
            })?;
        cams.push(Camera::from_projection_matrix(&name, w, h, &m)?);
    }
    Ok(cams)
}

/// Reads nerfstudio's `transforms.json` (Tancik et al., "Nerfstudio", 2023):
/// camera-to-world 4×4 `transform_matrix` in OpenGL axes (x right, y up,
/// z backwards), intrinsics `fl_x, fl_y, cx, cy, w, h` and distortion
/// `k1, k2, k3, p1, p2` shared at the top level or given per frame.
/// Principal points shift by −½ pixel (nerfstudio, like COLMAP, puts the
/// top-left pixel's centre at (0.5, 0.5)). A frame's camera is named by the
/// folder holding its image after a leading `images/` (`images/cam3/0001.png`
/// → `cam3`), or by the file stem when the image sits directly in `images/`.
pub fn read_transforms_json(path: impl AsRef<Path>) -> Result<Vec<Camera>> {
    let path = path.as_ref();
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let root: serde_json::Value = serde_json::from_str(&text).map_err(|e| {
        Error::parse(
            path,
            format!("line {}, column {}", e.line(), e.column()),
            e.to_string(),
        )
    })?;
    let bad = |place: String, m: String| Error::parse(path, place, m);
    if let Some(model) = root.get("camera_model").and_then(|m| m.as_str()) {
        if model != "OPENCV" && model != "PINHOLE" {
            return Err(bad(
                "camera_model".into(),
                format!("camera model {model:?} is not supported (OPENCV, PINHOLE)"),
            ));
        }
    }
    let frames = root
        .get("frames")
        .and_then(|f| f.as_array())
        .ok_or_else(|| bad("frames".into(), "missing \"frames\" array".into()))?;
    let mut cams: Vec<Camera> = Vec::new();
    for (i, f) in frames.iter().enumerate() {
        let place = format!("frames[{i}]");
        let num = |key: &str| -> Result<Option<f64>> {
            match f.get(key).or_else(|| root.get(key)) {
                None => Ok(None),
                Some(v) => v
                    .as_f64()
                    .filter(|x| x.is_finite())
                    .map(Some)
                    .ok_or_else(|| bad(place.clone(), format!("\"{key}\" is not a finite number"))),
            }
        };
        let need = |key: &str| -> Result<f64> {
            num(key)?.ok_or_else(|| bad(place.clone(), format!("missing \"{key}\"")))
        };
        let fx = need("fl_x")?;
        let fy = num("fl_y")?.unwrap_or(fx);
        let (w, h) = (need("w")?, need("h")?);
        if w.fract() != 0.0
            || h.fract() != 0.0
            || w <= 0.0
            || h <= 0.0
            || w > u32::MAX as f64
            || h > u32::MAX as f64
        {
            return Err(bad(
                place,
                format!("image size {w}x{h} is not a positive integer size"),
            ));
        }
        let cx = num("cx")?.unwrap_or(w / 2.0);
        let cy = num("cy")?.unwrap_or(h / 2.0);
        if num("k4")?.is_some_and(|v| v != 0.0) {
            return Err(bad(
                place,
                "k4 (fisheye) distortion is not supported".into(),
            ));
        }
        let d = [num("k1")?, num("k2")?, num("p1")?, num("p2")?, num("k3")?];
        let distortion = d
            .iter()
            .any(|v| v.is_some_and(|x| x != 0.0))
            .then(|| d.map(|v| v.unwrap_or(0.0)));
        let file = f
            .get("file_path")
            .and_then(|p| p.as_str())
            .ok_or_else(|| bad(place.clone(), "missing \"file_path\"".into()))?;
        let m = f
            .get("transform_matrix")
            .and_then(|m| m.as_array())
            .filter(|rows| rows.len() >= 3)
            .ok_or_else(|| bad(place.clone(), "missing 4×4 \"transform_matrix\"".into()))?;
        let mut c2w = [[0.0; 4]; 3];
        for (r, row) in m.iter().take(3).enumerate() {
            let row = row.as_array().filter(|r| r.len() == 4).ok_or_else(|| {
                bad(
                    place.clone(),
                    format!("transform_matrix row {r} is not 4 numbers"),
                )
            })?;
            for (c, v) in row.iter().enumerate() {
                c2w[r][c] = v.as_f64().filter(|x| x.is_finite()).ok_or_else(|| {
                    bad(
                        place.clone(),
                        format!("transform_matrix[{r}][{c}] is not a finite number"),
                    )
                })?;
            }
        }
        // OpenGL camera axes (y up, z back) to OpenCV (y down, z forward):
        // negate the second and third columns of the rotation.
        let rc2w = [0, 1, 2].map(|r| [c2w[r][0], -c2w[r][1], -c2w[r][2]]);
        let r = transpose(&rc2w);
        let t = neg(mat_vec(&r, [c2w[0][3], c2w[1][3], c2w[2][3]]));
        let name = transforms_camera_name(file);
        let cam = Camera {
            name: name.clone(),
            width: w as u32,
            height: h as u32,
            k: [[fx, 0.0, cx - 0.5], [0.0, fy, cy - 0.5], [0.0, 0.0, 1.0]],
            r,
            t,
            distortion,
        };
        if let Some(prev) = cams.iter().find(|c| c.name == name) {
            if !same_camera(prev, &cam, 1e-9) {
                return Err(bad(
                    place,
                    format!("camera {name:?} appears with two different calibrations"),
                ));
            }
            continue;
        }
        cams.push(cam);
    }
    if cams.is_empty() {
        return Err(bad("frames".into(), "no frames".into()));
    }
    Ok(cams)
}

fn transforms_camera_name(file: &str) -> String {
    let parts: Vec<&str> = file
        .split(['/', '\\'])
        .filter(|p| !p.is_empty() && *p != ".")
        .collect();
    let parts = match parts.first() {
        Some(&"images") => &parts[1..],
        _ => &parts[..],
    };
    if parts.len() >= 2 {
        parts[0].to_string()
    } else {
        let last = parts.last().copied().unwrap_or(file);
        image_camera_name(last)
    }
}

/// Reads the layout of the Vlasic et al. 2008 datasets ("Articulated Mesh
/// Animation from Multi-view Silhouettes", SIGGRAPH 2008) as distributed:
/// `calibration/CameraN.Pmat.cal` (a 3×4 projection matrix, decomposed by
/// RQ), optional `calibration/CameraN.rad` (the radial coefficients `k1 k2`,
/// optionally preceded by the 3×3 intrinsic matrix, which is then
/// cross-checked against the decomposed one), image size from
/// `silhouettes/SilhouetteN_0000.png` or `images/ImageN_0000.png`. Cameras
/// are named `CameraN`.
pub fn read_vlasic(capture_dir: impl AsRef<Path>) -> Result<Vec<Camera>> {
    let dir = capture_dir.as_ref();
    let calib = dir.join("calibration");
    let files = list_with_suffix(&calib, ".Pmat.cal")?;
    if files.is_empty() {
        return Err(Error::Missing {
            path: calib,
            message: "no CameraN.Pmat.cal files".into(),
        });
    }
    let mut cams = Vec::new();
    for p in files {
        let fname = p.file_name().and_then(|n| n.to_str()).unwrap_or_default();
        let name = fname.trim_end_matches(".Pmat.cal").to_string();
        let Some(index) = vlasic_index(&name) else {
            return Err(Error::parse(
                &p,
                "file name",
                "expected CameraN.Pmat.cal with N a number",
            ));
        };
        let m = read_matrix_3x4(&p)?;
        let (w, h, _) = first_image_size(&dir.join("silhouettes"), &format!("Silhouette{index}_"))
            .or_else(|| first_image_size(&dir.join("images"), &format!("Image{index}_")))
            .ok_or_else(|| {
                Error::camera(
                    &name,
                    format!("no silhouettes/Silhouette{index}_*.png or images/Image{index}_*.png to take the image size from"),
                )
            })?;
        let mut cam = Camera::from_projection_matrix(&name, w, h, &m)?;
        let rad = calib.join(format!("{name}.rad"));
        if rad.is_file() {
            let mut vals = Vec::new();
            for (ln, line) in text_lines(&rad, false)? {
                for tok in line.split_ascii_whitespace() {
                    vals.push(parse_f64(&rad, ln, tok)?);
                }
            }
            let (k1, k2) = match vals.len() {
                2 => (vals[0], vals[1]),
                11 => {
                    for i in 0..3 {
                        for j in 0..3 {
                            let (a, b) = (vals[3 * i + j], cam.k[i][j]);
                            if (a - b).abs() > 1e-3 * (1.0 + b.abs()) {
                                return Err(Error::parse(
                                    &rad,
                                    "intrinsics",
                                    format!(
                                        "K[{i}][{j}] = {a} disagrees with {b} from {}",
                                        p.display()
                                    ),
                                ));
                            }
                        }
                    }
                    (vals[9], vals[10])
                }
                n => {
                    return Err(Error::parse(
                        &rad,
                        "file",
                        format!("expected 2 numbers (k1 k2) or 11 (3×3 K, k1 k2), found {n}"),
                    ));
                }
            };
            if k1 != 0.0 || k2 != 0.0 {
                cam.distortion = Some([k1, k2, 0.0, 0.0, 0.0]);
            }
        }
        cams.push(cam);
    }
    Ok(cams)
}

/// `N` of a Vlasic camera name `CameraN`.
pub(crate) fn vlasic_index(name: &str) -> Option<usize> {
    name.strip_prefix("Camera")?.parse().ok()
}
