//! The capture folder (layout in `docs/formats.md`): calibration,
//! per-camera silhouettes or colour frames, optional template, cage and
//! ground truth.
//!
//! Frame numbers are positions from 0 in the natural sort order of a
//! camera's files (`silhouettes/<camera>/000000.png` is frame 0 when the
//! files are named `<frame:06>.png`, as [`write_capture_masks`] writes them).

use crate::calib::{RigSource, read_rig_with_source, vlasic_index};
use crate::camera::Camera;
use crate::mask::{
    ChromaKey, Mask, chroma_key, is_image_path, read_color_image, read_mask, write_mask,
};
use crate::{Error, Result};
use cagecap_geom::TriMesh;
use rayon::prelude::*;
use std::path::{Path, PathBuf};

pub(crate) use cagecap_geom::io::natural_cmp;

/// Image files of a folder whose names start with `prefix`, in natural order.
fn images_in(dir: &Path, prefix: &str) -> Vec<PathBuf> {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut v: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.is_file()
                && is_image_path(p)
                && p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with(prefix))
        })
        .collect();
    v.sort_by(|a, b| natural_cmp(&a.to_string_lossy(), &b.to_string_lossy()));
    v
}

/// Where a camera's frames come from.
#[derive(Debug, Clone, PartialEq)]
enum Frames {
    /// Binary masks, one file per frame.
    Silhouettes(Vec<PathBuf>),
    /// Colour frames, keyed into masks on load.
    Images(Vec<PathBuf>),
}

/// An opened capture folder.
#[derive(Debug, Clone)]
pub struct Capture {
    dir: PathBuf,
    cameras: Vec<Camera>,
    source: RigSource,
    frames: Vec<Frames>,
    frame_count: usize,
    /// Chroma-key settings for captures without silhouettes.
    pub key: ChromaKey,
}

impl Capture {
    /// Opens a capture folder: reads its calibration ([`crate::read_rig`])
    /// and lists each camera's silhouettes (or colour frames when it has
    /// none). Every camera must have the same number of frames.
    pub fn open(dir: impl AsRef<Path>) -> Result<Capture> {
        let dir = dir.as_ref().to_path_buf();
        let (cameras, source) = read_rig_with_source(&dir)?;
        let mut frames = Vec::with_capacity(cameras.len());
        for cam in &cameras {
            let (sil, img) = match (source, vlasic_index(&cam.name)) {
                (RigSource::Vlasic, Some(n)) => (
                    images_in(&dir.join("silhouettes"), &format!("Silhouette{n}_")),
                    images_in(&dir.join("images"), &format!("Image{n}_")),
                ),
                _ => (
                    images_in(&dir.join("silhouettes").join(&cam.name), ""),
                    images_in(&dir.join("images").join(&cam.name), ""),
                ),
            };
            frames.push(if !sil.is_empty() {
                Frames::Silhouettes(sil)
            } else if !img.is_empty() {
                Frames::Images(img)
            } else {
                return Err(Error::Missing {
                    path: dir.join("silhouettes").join(&cam.name),
                    message: format!(
                        "camera {:?} has no silhouettes and no colour frames",
                        cam.name
                    ),
                });
            });
        }
        let counts: Vec<usize> = frames
            .iter()
            .map(|f| match f {
                Frames::Silhouettes(v) | Frames::Images(v) => v.len(),
            })
            .collect();
        let frame_count = counts[0];
        if let Some(i) = counts.iter().position(|&c| c != frame_count) {
            return Err(Error::camera(
                &cameras[i].name,
                format!(
                    "has {} frames where camera {:?} has {frame_count}",
                    counts[i], cameras[0].name
                ),
            ));
        }
        Ok(Capture {
            dir,
            cameras,
            source,
            frames,
            frame_count,
            key: ChromaKey::default(),
        })
    }

    /// The capture folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The calibrated cameras, in calibration order.
    pub fn cameras(&self) -> &[Camera] {
        &self.cameras
    }

    /// Which calibration form was read.
    pub fn rig_source(&self) -> RigSource {
        self.source
    }

    /// Number of frames (the same for every camera).
    pub fn frame_count(&self) -> usize {
        self.frame_count
    }

    fn check_frame(&self, frame: usize) -> Result<()> {
        if frame >= self.frame_count {
            return Err(Error::Missing {
                path: self.dir.clone(),
                message: format!(
                    "frame {frame} does not exist: the capture has frames 0..{}",
                    self.frame_count
                ),
            });
        }
        Ok(())
    }

    /// The file camera `camera` (index) holds for `frame`, and whether it is
    /// a mask (`true`) or a colour frame to be keyed (`false`).
    pub fn frame_file(&self, camera: usize, frame: usize) -> Result<(PathBuf, bool)> {
        self.check_frame(frame)?;
        let f = self
            .frames
            .get(camera)
            .ok_or_else(|| Error::Invalid(format!("camera index {camera} out of range")))?;
        Ok(match f {
            Frames::Silhouettes(v) => (v[frame].clone(), true),
            Frames::Images(v) => (v[frame].clone(), false),
        })
    }

    /// The silhouettes of every camera for a frame (read in parallel); each
    /// must have its camera's calibrated size.
    pub fn masks(&self, frame: usize) -> Result<Vec<Mask>> {
        self.check_frame(frame)?;
        (0..self.cameras.len())
            .into_par_iter()
            .map(|c| self.mask(c, frame))
            .collect()
    }

    /// The silhouette of one camera for a frame.
    pub fn mask(&self, camera: usize, frame: usize) -> Result<Mask> {
        let (path, is_mask) = self.frame_file(camera, frame)?;
        let m = if is_mask {
            read_mask(&path)?
        } else {
            chroma_key(&read_color_image(&path)?, &self.key)
        };
        let cam = &self.cameras[camera];
        if (m.width, m.height) != (cam.width, cam.height) {
            return Err(Error::camera(
                &cam.name,
                format!(
                    "{} is {}x{} but the calibration says {}x{}",
                    path.display(),
                    m.width,
                    m.height,
                    cam.width,
                    cam.height
                ),
            ));
        }
        Ok(m)
    }

    /// `template.obj` if the capture has one.
    pub fn template_path(&self) -> Option<PathBuf> {
        Some(self.dir.join("template.obj")).filter(|p| p.is_file())
    }

    /// `cage.obj` if the capture has one.
    pub fn cage_path(&self) -> Option<PathBuf> {
        Some(self.dir.join("cage.obj")).filter(|p| p.is_file())
    }

    /// The ground-truth mesh of a frame (`gt/`, frame = position in natural
    /// order), or `None` when the capture has none.
    pub fn ground_truth(&self, frame: usize) -> Result<Option<TriMesh>> {
        self.check_frame(frame)?;
        let gt = self.dir.join("gt");
        let Ok(rd) = std::fs::read_dir(&gt) else {
            return Ok(None);
        };
        let mut files: Vec<PathBuf> = rd
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.extension()
                    .is_some_and(|e| e == "obj" || e == "ply" || e == "off")
            })
            .collect();
        files.sort_by(|a, b| natural_cmp(&a.to_string_lossy(), &b.to_string_lossy()));
        match files.get(frame) {
            None => Ok(None),
            Some(p) => Ok(Some(cagecap_geom::io::read_mesh(p)?)),
        }
    }
}

/// Writes one frame's silhouettes into a capture folder as
/// `silhouettes/<camera>/<frame:06>.png` (each file atomically).
pub fn write_capture_masks(
    dir: impl AsRef<Path>,
    cameras: &[Camera],
    frame: usize,
    masks: &[Mask],
) -> Result<()> {
    let dir = dir.as_ref();
    if cameras.len() != masks.len() {
        return Err(Error::Invalid(format!(
            "{} cameras but {} masks",
            cameras.len(),
            masks.len()
        )));
    }
    for (c, m) in cameras.iter().zip(masks) {
        if (m.width, m.height) != (c.width, c.height) {
            return Err(Error::camera(
                &c.name,
                format!(
                    "mask is {}x{}, camera is {}x{}",
                    m.width, m.height, c.width, c.height
                ),
            ));
        }
        let d = dir.join("silhouettes").join(&c.name);
        std::fs::create_dir_all(&d).map_err(|e| Error::io(&d, e))?;
        write_mask(d.join(format!("{frame:06}.png")), m)?;
    }
    Ok(())
}
