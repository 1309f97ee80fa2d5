//! Writing multi-view captures with ground truth, in the capture-folder
//! format of `docs/formats.md`:
//!
//! ```text
//! capture/
//!   cameras.json                          the fitted rig (OpenCV convention)
//!   silhouettes/<camera>/<frame:06>.png   8-bit grey masks, 255 = subject
//!   images/<camera>/<frame:06>.png        shaded colour on a green screen
//!   template.obj                          the template (rest pose / first frame)
//!   gt/<frame:06>.obj                     ground-truth mesh of every frame
//!   motion.bvh, cage.obj                  performer only: skeleton motion, cage
//!   synth.json                            what was generated, from what
//! ```
//!
//! Frame numbers are positions in the input's natural sort order, counted
//! from 0 (a `--frames 10..20` capture starts at `000010`). Every file is
//! written atomically; each is a pure function of the arguments, so the same
//! arguments give the same bytes on any thread count.

use crate::motion::{Motion, MotionParams, animate};
use crate::performer::{Preset, performer, secondary_dynamics};
use crate::render::{encode_png, shade_into, silhouette_into};
use crate::rig::{RigSpec, fit_ring_rig};
use crate::{Error, Result};
use cagecap_geom::TriMesh;
use cagecap_geom::io::{write_atomic, write_mesh};
use cagecap_vision::raster::rasterize_into;
use cagecap_vision::{Camera, Raster, write_cameras_json};
use rayon::prelude::*;
use std::path::Path;

/// A half-open range of frame positions, `a..b` (`b` = `None`: to the end).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameRange {
    /// First frame position.
    pub start: usize,
    /// One past the last frame position, or `None` for all the rest.
    pub end: Option<usize>,
}

impl FrameRange {
    /// Every frame.
    pub const ALL: FrameRange = FrameRange {
        start: 0,
        end: None,
    };

    /// Parses `a..b`, `a..=b`, `a..`, `..b` or a single frame `a`.
    pub fn parse(s: &str) -> Result<FrameRange> {
        let bad = || {
            Error::Invalid(format!(
                "bad frame range {s:?}: write a..b, a..=b, a.. or a"
            ))
        };
        let num = |t: &str| t.trim().parse::<usize>().map_err(|_| bad());
        if let Some((a, b)) = s.split_once("..") {
            let start = if a.trim().is_empty() { 0 } else { num(a)? };
            let end = if let Some(b) = b.strip_prefix('=') {
                Some(num(b)? + 1)
            } else if b.trim().is_empty() {
                None
            } else {
                Some(num(b)?)
            };
            if end.is_some_and(|e| e <= start) {
                return Err(Error::Invalid(format!("frame range {s:?} is empty")));
            }
            Ok(FrameRange { start, end })
        } else {
            let a = num(s)?;
            Ok(FrameRange {
                start: a,
                end: Some(a + 1),
            })
        }
    }

    /// The positions of this range within a sequence of `len` frames, or an
    /// error naming the range and the length.
    pub fn resolve(&self, len: usize) -> Result<std::ops::Range<usize>> {
        let end = self.end.unwrap_or(len);
        if self.start >= len || end > len {
            return Err(Error::Invalid(format!(
                "frames {}..{end} asked for, but the sequence has {len} frames (0..{len})",
                self.start
            )));
        }
        Ok(self.start..end)
    }
}

/// Rig and image options shared by both sources.
#[derive(Debug, Clone, PartialEq)]
pub struct CaptureOptions {
    /// The camera rig to fit.
    pub rig: RigSpec,
    /// Also render shaded colour images (`images/`).
    pub images: bool,
}

/// What a synthesis wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct CaptureSummary {
    /// Frame positions written.
    pub frames: Vec<usize>,
    /// Camera names.
    pub cameras: Vec<String>,
    /// Template vertex and face counts.
    pub vertices: usize,
    /// Template face count.
    pub faces: usize,
    /// Mean fraction of image pixels covered by the subject.
    pub coverage: f64,
    /// Number of files written.
    pub files: usize,
}

/// Options of the procedural performer's capture.
#[derive(Debug, Clone, PartialEq)]
pub struct PerformerOptions {
    /// Mesh size and default rig (see [`Preset`]).
    pub preset: Preset,
    /// Number of frames (default: the preset's).
    pub frames: Option<usize>,
    /// Seed of the proportions and colours (0 = nominal).
    pub seed: u64,
    /// The performance.
    pub motion: Motion,
    /// Frames per second of the motion and of `motion.bvh`.
    pub fps: f64,
    /// Rig and images (default: the preset's).
    pub capture: CaptureOptions,
    /// Also write `cage.obj` (see [`crate::cage::performer_cage`]).
    pub cage: bool,
}

impl PerformerOptions {
    /// The preset's defaults: its frames, cameras and size, medley motion at
    /// 30 fps, images and cage on.
    pub fn new(preset: Preset) -> Self {
        let (w, h) = preset.size();
        PerformerOptions {
            preset,
            frames: None,
            seed: 0,
            motion: Motion::Medley,
            fps: 30.0,
            capture: CaptureOptions {
                rig: RigSpec::new(preset.cameras(), w, h),
                images: true,
            },
            cage: true,
        }
    }
}

/// Progress callback: `(step done, steps total)`.
pub type Progress<'a> = &'a (dyn Fn(usize, usize) + Sync);

fn create_dir(path: &Path) -> Result<()> {
    std::fs::create_dir_all(path).map_err(|e| Error::io(path, e))
}

fn frame_name(f: usize) -> String {
    format!("{f:06}")
}

/// Threads that write finished files. Each file is flushed to disk before
/// its rename (`write_atomic`), which blocks for milliseconds without using
/// the CPU, so the rendering threads hand their encoded files to these
/// instead of waiting.
const WRITERS: usize = 4;

/// Finished files waiting for a writer, at most (bounds the memory held by
/// encoded images when the disk is slower than the renderer).
const WRITE_QUEUE: usize = 64;

/// A file-writing task and its position in the capture (errors are reported
/// for the first position that failed).
type WriteTask<'a> = (usize, Box<dyn FnOnce() -> Result<()> + Send + 'a>);

/// The queue of the I/O threads of [`with_file_writers`].
struct FileWriters<'a> {
    tx: std::sync::mpsc::SyncSender<WriteTask<'a>>,
}

impl<'a> FileWriters<'a> {
    /// Queues `write` (position `at`), waiting while the queue is full.
    fn submit(&self, at: usize, write: impl FnOnce() -> Result<()> + Send + 'a) -> Result<()> {
        self.tx
            .send((at, Box::new(write)))
            .map_err(|_| Error::Invalid("the capture's file writers stopped".into()))
    }
}

/// Runs `body` with [`WRITERS`] I/O threads taking the files it submits;
/// returns when every file is written: `body`'s error if it failed, else
/// the error of the first position whose file failed.
fn with_file_writers<'a, R>(body: impl FnOnce(&FileWriters<'a>) -> Result<R>) -> Result<R> {
    let (tx, rx) = std::sync::mpsc::sync_channel::<WriteTask<'a>>(WRITE_QUEUE);
    let rx = std::sync::Mutex::new(rx);
    let failures = std::sync::Mutex::new(Vec::<(usize, Error)>::new());
    let result = std::thread::scope(|scope| {
        for _ in 0..WRITERS {
            scope.spawn(|| {
                loop {
                    let task = rx.lock().unwrap_or_else(|e| e.into_inner()).recv();
                    let Ok((at, write)) = task else { break };
                    if let Err(e) = write() {
                        failures
                            .lock()
                            .unwrap_or_else(|e| e.into_inner())
                            .push((at, e));
                    }
                }
            });
        }
        // Dropping the queue on every way out of `body` stops the writers.
        let writers = FileWriters { tx };
        body(&writers)
    });
    let mut failures = failures.into_inner().unwrap_or_else(|e| e.into_inner());
    failures.sort_by_key(|f| f.0);
    let value = result?;
    match failures.into_iter().next() {
        Some((_, e)) => Err(e),
        None => Ok(value),
    }
}

/// Per-worker buffers reused across views (no per-view image allocation).
#[derive(Default)]
struct ViewBuffers {
    raster: Raster,
    pixels: Vec<u8>,
}

fn write_bytes(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic(path, |w| w.write_all(bytes))?;
    Ok(())
}

/// Renders and writes every part of a capture common to both sources:
/// `cameras.json`, `template.obj`, `gt/`, `silhouettes/` and (if asked)
/// `images/`. `frames` pairs each frame position with its vertex positions
/// (connectivity of `template`); `albedo` colours the images.
///
/// Each frame's mesh and normals are computed once for all its views; the
/// views are rendered in parallel (one rasterization per view gives both
/// the silhouette and the colour image) and their encoded PNGs are written
/// by [`WRITERS`] I/O threads. Every file is a pure function of the
/// arguments, so the bytes do not depend on the thread count or order.
pub fn write_capture(
    out: &Path,
    template: &TriMesh,
    frames: &[(usize, Vec<[f64; 3]>)],
    albedo: &[[f32; 3]],
    cameras: &[Camera],
    images: bool,
    progress: Progress,
) -> Result<CaptureSummary> {
    with_file_writers(|w| capture_into(w, out, template, frames, albedo, cameras, images, progress))
}

/// [`write_capture`] handing its files to `writers`.
#[allow(clippy::too_many_arguments)]
fn capture_into<'a>(
    writers: &FileWriters<'a>,
    out: &'a Path,
    template: &'a TriMesh,
    frames: &'a [(usize, Vec<[f64; 3]>)],
    albedo: &'a [[f32; 3]],
    cameras: &'a [Camera],
    images: bool,
    progress: Progress<'a>,
) -> Result<CaptureSummary> {
    if albedo.len() != template.vertex_count() {
        return Err(Error::Invalid(format!(
            "{} colours for a template of {} vertices",
            albedo.len(),
            template.vertex_count()
        )));
    }
    create_dir(out)?;
    create_dir(&out.join("gt"))?;
    for c in cameras {
        create_dir(&out.join("silhouettes").join(&c.name))?;
        if images {
            create_dir(&out.join("images").join(&c.name))?;
        }
    }
    writers.submit(0, move || {
        Ok(write_cameras_json(out.join("cameras.json"), cameras)?)
    })?;
    writers.submit(1, move || {
        Ok(write_mesh(out.join("template.obj"), template)?)
    })?;
    let total = frames.len() * (1 + cameras.len());
    let done = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let tick = move || {
        let d = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
        progress(d, total);
    };
    // Per frame: ground truth and normals, once for all its views.
    let meshes: Vec<(TriMesh, Vec<[f64; 3]>)> = frames
        .par_iter()
        .map(|(_, pos)| {
            let mut m = template.clone();
            m.set_positions(pos.clone())?;
            let n = cagecap_geom::geometry::vertex_normals(&m);
            Ok((m, n))
        })
        .collect::<Result<_>>()?;
    let meshes = std::sync::Arc::new(meshes);
    for (i, (f, _)) in frames.iter().enumerate() {
        let path = out.join("gt").join(format!("{}.obj", frame_name(*f)));
        let (meshes, tick) = (meshes.clone(), tick.clone());
        writers.submit(2 + i, move || {
            write_mesh(path, &meshes[i].0)?;
            tick();
            Ok(())
        })?;
    }
    let jobs: Vec<(usize, usize)> = (0..frames.len())
        .flat_map(|i| (0..cameras.len()).map(move |c| (i, c)))
        .collect();
    // Every (frame, camera) view; one set of buffers per worker.
    let covered = jobs
        .par_iter()
        .enumerate()
        .map_init(ViewBuffers::default, |buf, (j, &(i, c))| {
            let cam = &cameras[c];
            let (mesh, normals) = &meshes[i];
            rasterize_into(mesh, cam, &mut buf.raster);
            let name = format!("{}.png", frame_name(frames[i].0));
            let sil_path = out.join("silhouettes").join(&cam.name).join(&name);
            silhouette_into(&buf.raster, &mut buf.pixels);
            let on = buf.pixels.iter().filter(|&&v| v != 0).count();
            let sil = encode_png(&buf.pixels, cam.width, cam.height, 1, &sil_path)?;
            let rgb = if images {
                let path = out.join("images").join(&cam.name).join(&name);
                shade_into(mesh, normals, albedo, cam, &buf.raster, &mut buf.pixels);
                let bytes = encode_png(&buf.pixels, cam.width, cam.height, 3, &path)?;
                Some((path, bytes))
            } else {
                None
            };
            let tick = tick.clone();
            writers.submit(2 + frames.len() + j, move || {
                write_bytes(&sil_path, &sil)?;
                if let Some((path, bytes)) = rgb {
                    write_bytes(&path, &bytes)?;
                }
                tick();
                Ok(())
            })?;
            Ok(on)
        })
        .collect::<Result<Vec<usize>>>()?;
    let pixels: f64 = cameras
        .iter()
        .map(|c| c.width as f64 * c.height as f64)
        .sum::<f64>()
        * frames.len() as f64;
    let files = 2 + frames.len() * (1 + cameras.len() * if images { 2 } else { 1 });
    Ok(CaptureSummary {
        frames: frames.iter().map(|f| f.0).collect(),
        cameras: cameras.iter().map(|c| c.name.clone()).collect(),
        vertices: template.vertex_count(),
        faces: template.face_count(),
        coverage: covered.iter().sum::<usize>() as f64 / pixels.max(1.0),
        files,
    })
}

fn write_json(path: &Path, v: &serde_json::Value) -> Result<()> {
    let text = serde_json::to_string_pretty(v).expect("a JSON value always serializes");
    write_atomic(path, |w| {
        w.write_all(text.as_bytes())?;
        w.write_all(b"\n")
    })?;
    Ok(())
}

/// The procedural performer's capture (see the module documentation):
/// builds the performer, animates it, fits the rig to the whole motion and
/// writes the capture, `motion.bvh`, `cage.obj` and `synth.json` into `out`.
pub fn synth_performer(
    out: &Path,
    opts: &PerformerOptions,
    progress: Progress,
) -> Result<CaptureSummary> {
    let frames = opts.frames.unwrap_or(opts.preset.frames());
    if frames == 0 || frames > 100_000 {
        return Err(Error::Invalid(format!(
            "{frames} frames: ask for 1 to 100 000"
        )));
    }
    if !(opts.fps.is_finite() && opts.fps > 0.0) {
        return Err(Error::Invalid(format!(
            "{} frames per second is not positive",
            opts.fps
        )));
    }
    let perf = performer(opts.preset.vertices(), opts.seed)?;
    let amplitude = if opts.seed == 0 {
        1.0
    } else {
        crate::SplitMix64::new(opts.seed ^ 0xa11a).range(0.9, 1.1)
    };
    let params = MotionParams {
        hip_height: perf.rest_pose.root_translation[1],
        fps: opts.fps,
        frames,
        amplitude,
    };
    let poses = animate(opts.motion, &params);
    let states = secondary_dynamics(&poses, opts.fps);
    let positions: Vec<(usize, Vec<[f64; 3]>)> = poses
        .par_iter()
        .zip(states.par_iter())
        .enumerate()
        .map(|(f, (p, s))| (f, perf.deform(p, s)))
        .collect();
    let all: Vec<Vec<[f64; 3]>> = positions.iter().map(|p| p.1.clone()).collect();
    let cameras = fit_ring_rig(&all, &opts.capture.rig)?;
    with_file_writers(|w| {
        let summary = capture_into(
            w,
            out,
            &perf.template,
            &positions,
            &perf.colours,
            &cameras,
            opts.capture.images,
            progress,
        )?;
        // Positions after the capture's files, for the error order.
        let at = 2 + positions.len() * (1 + cameras.len());
        let (skeleton, poses) = (&perf.skeleton, &poses);
        w.submit(at, move || {
            crate::skeleton::write_bvh(out.join("motion.bvh"), skeleton, poses, 1.0 / opts.fps)
        })?;
        let mut files = summary.files + 2;
        if opts.cage {
            // Built while the writers finish the images.
            let cage = crate::cage::performer_cage(&perf)?;
            w.submit(at + 1, move || Ok(write_mesh(out.join("cage.obj"), &cage)?))?;
            files += 1;
        }
        let json = serde_json::json!({
            "source": "performer",
            "preset": opts.preset.name(),
            "motion": opts.motion.name(),
            "seed": opts.seed,
            "fps": opts.fps,
            "frames": frames,
            "cameras": summary.cameras,
            "vertices": summary.vertices,
            "faces": summary.faces,
            "joints": perf.skeleton.joints.iter().map(|j| j.name.clone()).collect::<Vec<_>>(),
        });
        w.submit(at + 2, move || write_json(&out.join("synth.json"), &json))?;
        Ok(CaptureSummary { files, ..summary })
    })
}

/// Procedural albedo for captures of meshes that have no colour: a light
/// clay tone modulated by smooth bands of the template's positions (so
/// colour images carry texture that moves with the surface).
pub fn clay_albedo(template: &TriMesh) -> Vec<[f32; 3]> {
    let diag = cagecap_geom::geometry::bounding_box_diagonal(template.positions()).max(1e-12);
    let k = std::f64::consts::TAU * 6.0 / diag;
    template
        .positions()
        .iter()
        .map(|p| {
            let b = 0.5
                + 0.5 * ((p[0] * k).sin() * (p[1] * k * 0.7).cos() + (p[2] * k * 1.3).sin()) * 0.5;
            [0.55 + 0.25 * b, 0.50 + 0.15 * b, 0.45 + 0.05 * b].map(|v| v as f32)
        })
        .collect()
}

/// A capture of an existing mesh sequence: the frames of `range` (positions
/// in natural order), a rig fitted to all of them, `template.obj` = the first
/// selected frame, and `synth.json`. `frames` are the vertex positions of
/// the selected frames with the connectivity of `template`, paired with
/// their positions; `source` names the input in `synth.json`.
pub fn synth_from_frames(
    out: &Path,
    source: &Path,
    template: &TriMesh,
    frames: &[(usize, Vec<[f64; 3]>)],
    opts: &CaptureOptions,
    progress: Progress,
) -> Result<CaptureSummary> {
    if frames.is_empty() {
        return Err(Error::Invalid(format!(
            "{}: no frames selected",
            source.display()
        )));
    }
    let all: Vec<Vec<[f64; 3]>> = frames.iter().map(|f| f.1.clone()).collect();
    let cameras = fit_ring_rig(&all, &opts.rig)?;
    let albedo = clay_albedo(template);
    let summary = write_capture(
        out,
        template,
        frames,
        &albedo,
        &cameras,
        opts.images,
        progress,
    )?;
    write_json(
        &out.join("synth.json"),
        &serde_json::json!({
            "source": "sequence",
            "input": source.display().to_string(),
            "frames": summary.frames,
            "cameras": summary.cameras,
            "vertices": summary.vertices,
            "faces": summary.faces,
        }),
    )?;
    Ok(CaptureSummary {
        files: summary.files + 1,
        ..summary
    })
}

/// `cagecap synth --from-sequence`: opens the mesh sequence in `input`
/// (frames in natural order), selects `range`, and writes its capture with
/// [`synth_from_frames`]; `template.obj` is the first selected frame.
pub fn synth_from_sequence(
    input: &Path,
    out: &Path,
    range: FrameRange,
    opts: &CaptureOptions,
    progress: Progress,
) -> Result<CaptureSummary> {
    let seq = cagecap_geom::io::sequence::MeshSequence::open(input)?;
    let r = range.resolve(seq.len())?;
    // Read in parallel; the first failing frame (by position) is reported.
    let frames: Vec<(usize, Vec<[f64; 3]>)> = r
        .clone()
        .into_par_iter()
        .map(|i| seq.frame(i).map(|m| (i, m.into_parts().0)))
        .collect::<Vec<_>>()
        .into_iter()
        .collect::<Result<_, _>>()?;
    let template = seq.frame(r.start)?;
    synth_from_frames(out, input, &template, &frames, opts, progress)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_ranges_parse() {
        assert_eq!(
            FrameRange::parse("3..7").unwrap(),
            FrameRange {
                start: 3,
                end: Some(7)
            }
        );
        assert_eq!(
            FrameRange::parse("3..=7").unwrap(),
            FrameRange {
                start: 3,
                end: Some(8)
            }
        );
        assert_eq!(
            FrameRange::parse("3..").unwrap(),
            FrameRange {
                start: 3,
                end: None
            }
        );
        assert_eq!(
            FrameRange::parse("..4").unwrap(),
            FrameRange {
                start: 0,
                end: Some(4)
            }
        );
        assert_eq!(
            FrameRange::parse("5").unwrap(),
            FrameRange {
                start: 5,
                end: Some(6)
            }
        );
        assert!(FrameRange::parse("7..3").is_err());
        assert!(FrameRange::parse("x..3").is_err());
        assert_eq!(FrameRange::parse("2..").unwrap().resolve(5).unwrap(), 2..5);
        let e = FrameRange::parse("2..9").unwrap().resolve(5).unwrap_err();
        assert!(e.to_string().contains("has 5 frames"), "{e}");
    }
}
