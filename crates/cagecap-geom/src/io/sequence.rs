//! Mesh sequences: a folder of frames (`mesh_0000.obj`, `mesh_0001.obj`, …)
//! that all share one connectivity, read lazily frame by frame.

use super::MeshFormat;
use crate::{Error, Result, TriMesh};
use rayon::prelude::*;
use std::cmp::Ordering;
use std::collections::VecDeque;
use std::path::{Path, PathBuf};

/// Compares two names in natural order: runs of ASCII digits compare as
/// numbers (`2 < 10`, `mesh_9 < mesh_10`), everything else byte by byte.
/// Equal numbers with different zero padding (`01`, `1`) order the shorter
/// first, and names equal up to that fall back to plain byte order, so the
/// order is total and deterministic.
pub fn natural_cmp(a: &str, b: &str) -> Ordering {
    let (x, y) = (a.as_bytes(), b.as_bytes());
    let (mut i, mut j) = (0, 0);
    let mut padding = Ordering::Equal;
    while i < x.len() && j < y.len() {
        if x[i].is_ascii_digit() && y[j].is_ascii_digit() {
            let (si, sj) = (i, j);
            while i < x.len() && x[i].is_ascii_digit() {
                i += 1;
            }
            while j < y.len() && y[j].is_ascii_digit() {
                j += 1;
            }
            let strip = |s: &[u8]| {
                let z = s.iter().take_while(|&&c| c == b'0').count();
                s[z..].to_vec()
            };
            let (na, nb) = (strip(&x[si..i]), strip(&y[sj..j]));
            let ord = na.len().cmp(&nb.len()).then_with(|| na.cmp(&nb));
            if ord != Ordering::Equal {
                return ord;
            }
            if padding == Ordering::Equal {
                padding = (i - si).cmp(&(j - sj));
            }
        } else {
            let ord = x[i].cmp(&y[j]);
            if ord != Ordering::Equal {
                return ord;
            }
            i += 1;
            j += 1;
        }
    }
    (x.len() - i)
        .cmp(&(y.len() - j))
        .then(padding)
        .then_with(|| x.cmp(y))
}

/// A folder of mesh frames in natural file-name order, all with the
/// connectivity of frame 0 (the template).
///
/// Frames are read on demand: [`MeshSequence::frame`] reads one file,
/// [`MeshSequence::iter`] streams them in order (reading a few ahead in
/// parallel), [`MeshSequence::map_frames`] processes all of them in parallel.
/// Every frame read is checked against the template; the error names the
/// frame and what differs.
#[derive(Debug, Clone)]
pub struct MeshSequence {
    dir: PathBuf,
    paths: Vec<PathBuf>,
    template: TriMesh,
}

impl MeshSequence {
    /// Lists the `.obj`, `.ply` or `.off` files of `dir` (case-insensitive;
    /// hidden files skipped) in [`natural_cmp`] order and reads frame 0.
    ///
    /// Errors when the folder cannot be read, holds no frames, mixes several
    /// mesh formats (which of them would be the sequence is ambiguous), or
    /// frame 0 is not a readable mesh with faces.
    pub fn open(dir: impl AsRef<Path>) -> Result<Self> {
        let dir = dir.as_ref().to_path_buf();
        let rd = std::fs::read_dir(&dir).map_err(|e| Error::io(&dir, e))?;
        let mut named: Vec<(String, PathBuf, MeshFormat)> = Vec::new();
        for entry in rd {
            let entry = entry.map_err(|e| Error::io(&dir, e))?;
            let path = entry.path();
            let Some(name) = path.file_name().and_then(|n| n.to_str()).map(str::to_owned) else {
                continue;
            };
            if name.starts_with('.') {
                continue;
            }
            let Some(fmt) = MeshFormat::from_path(&path) else {
                continue;
            };
            if path.is_file() {
                named.push((name, path, fmt));
            }
        }
        if named.is_empty() {
            return Err(Error::Sequence {
                path: dir,
                message: "no mesh frames (.obj, .ply or .off files) in this folder".into(),
            });
        }
        let first = named[0].2;
        if let Some(other) = named.iter().find(|n| n.2 != first) {
            return Err(Error::Sequence {
                path: dir,
                message: format!(
                    "mixes mesh formats ({} and {}); keep one format per sequence folder",
                    named[0].0, other.0
                ),
            });
        }
        named.sort_by(|a, b| natural_cmp(&a.0, &b.0));
        let paths: Vec<PathBuf> = named.into_iter().map(|n| n.1).collect();
        let template = super::read_mesh(&paths[0])?;
        Ok(MeshSequence {
            dir,
            paths,
            template,
        })
    }

    /// The folder the sequence was opened from.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Number of frames (at least 1).
    pub fn len(&self) -> usize {
        self.paths.len()
    }

    /// Always `false`: an opened sequence has at least its template frame.
    pub fn is_empty(&self) -> bool {
        self.paths.is_empty()
    }

    /// File of frame `i` (panics if `i >= len()`, like slice indexing).
    pub fn path(&self, i: usize) -> &Path {
        &self.paths[i]
    }

    /// All frame files, in order.
    pub fn paths(&self) -> &[PathBuf] {
        &self.paths
    }

    /// Frame 0, whose connectivity every frame must share.
    pub fn template(&self) -> &TriMesh {
        &self.template
    }

    /// Reads frame `i` and checks it has the template's vertex count and
    /// triangles. Errors (not panics) when `i` is out of range.
    pub fn frame(&self, i: usize) -> Result<TriMesh> {
        let Some(path) = self.paths.get(i) else {
            return Err(Error::Sequence {
                path: self.dir.clone(),
                message: format!("frame {i} requested, the sequence has {}", self.len()),
            });
        };
        if i == 0 {
            return Ok(self.template.clone());
        }
        let mesh = super::read_mesh(path)?;
        self.check(i, &mesh)?;
        Ok(mesh)
    }

    fn check(&self, i: usize, mesh: &TriMesh) -> Result<()> {
        let t = &self.template;
        let tname = self.paths[0]
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let err = |message: String| Error::Sequence {
            path: self.paths[i].clone(),
            message,
        };
        if mesh.vertex_count() != t.vertex_count() {
            return Err(err(format!(
                "frame {i} has {} vertices, the template (frame 0, {tname}) has {}",
                mesh.vertex_count(),
                t.vertex_count()
            )));
        }
        if let Some((f, (a, b))) = mesh
            .triangles()
            .iter()
            .zip(t.triangles())
            .enumerate()
            .find(|(_, (a, b))| a != b)
        {
            return Err(err(format!(
                "frame {i} differs from the template (frame 0, {tname}) at face {f}: {a:?} instead of {b:?}"
            )));
        }
        if mesh.face_count() != t.face_count() {
            return Err(err(format!(
                "frame {i} has {} faces, the template (frame 0, {tname}) has {}",
                mesh.face_count(),
                t.face_count()
            )));
        }
        Ok(())
    }

    /// Streams the frames in order, each checked against the template. A
    /// few frames are read ahead in parallel (one batch per rayon thread,
    /// times two); results and errors come in frame order regardless of the
    /// thread count.
    pub fn iter(&self) -> Frames<'_> {
        Frames {
            seq: self,
            next: 0,
            ready: VecDeque::new(),
        }
    }

    /// Reads every frame in parallel and applies `f(index, frame)`, returning
    /// the results in frame order. On failure returns the error of the
    /// lowest-numbered failing frame, whatever the thread count.
    pub fn map_frames<T, F>(&self, f: F) -> Result<Vec<T>>
    where
        T: Send,
        F: Fn(usize, TriMesh) -> T + Sync + Send,
    {
        (0..self.len())
            .into_par_iter()
            .map(|i| self.frame(i).map(|m| f(i, m)))
            .collect::<Vec<Result<T>>>()
            .into_iter()
            .collect()
    }
}

impl<'a> IntoIterator for &'a MeshSequence {
    type Item = Result<TriMesh>;
    type IntoIter = Frames<'a>;
    fn into_iter(self) -> Frames<'a> {
        self.iter()
    }
}

/// Iterator over the frames of a [`MeshSequence`], from [`MeshSequence::iter`].
#[derive(Debug)]
pub struct Frames<'a> {
    seq: &'a MeshSequence,
    next: usize,
    ready: VecDeque<Result<TriMesh>>,
}

impl Iterator for Frames<'_> {
    type Item = Result<TriMesh>;
    fn next(&mut self) -> Option<Result<TriMesh>> {
        if self.ready.is_empty() && self.next < self.seq.len() {
            let batch = (2 * rayon::current_num_threads()).max(1);
            let end = (self.next + batch).min(self.seq.len());
            let seq = self.seq;
            let got: Vec<Result<TriMesh>> = (self.next..end)
                .into_par_iter()
                .map(|i| seq.frame(i))
                .collect();
            self.ready.extend(got);
            self.next = end;
        }
        self.ready.pop_front()
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        let n = self.ready.len() + self.seq.len() - self.next;
        (n, Some(n))
    }
}

impl ExactSizeIterator for Frames<'_> {}
