//! Mesh and sequence file formats: OBJ, PLY (ascii and binary), OFF, folders
//! of frames, and NumPy `.npy` arrays.
//!
//! Readers never panic: malformed input is an [`Error::Parse`](crate::Error)
//! naming the file and the line (text) or byte offset (binary). Writers never
//! leave a half-written file: they write a temporary file in the destination
//! folder and rename it into place ([`write_atomic`]).
//!
//! A file with vertices but no faces is read by the format readers
//! ([`obj::read_obj`], [`ply::read_ply`], [`off::read_off`]) as a point set
//! (a [`TriMesh`] with zero faces). [`read_mesh`], the entry point of verbs
//! that need a surface, rejects it with "has no faces"; point clouds are read
//! with [`read_point_cloud`].

pub mod npy;
pub mod obj;
pub mod off;
pub mod ply;
pub mod sequence;

pub use ply::{PlyFormat, PointCloud, read_point_cloud, write_point_cloud};
pub use sequence::{MeshSequence, natural_cmp};

use crate::{Error, Location, Result, TriMesh};
use std::io::Write;
use std::path::Path;

/// The mesh formats [`read_mesh`] and [`write_mesh`] know, by extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MeshFormat {
    /// Wavefront `.obj`.
    Obj,
    /// Stanford `.ply` (ascii or binary).
    Ply,
    /// Geomview `.off`.
    Off,
}

impl MeshFormat {
    /// The format named by a path's extension (case-insensitive), if any.
    pub fn from_path(path: &Path) -> Option<MeshFormat> {
        match extension(path).as_deref() {
            Some("obj") => Some(MeshFormat::Obj),
            Some("ply") => Some(MeshFormat::Ply),
            Some("off") => Some(MeshFormat::Off),
            _ => None,
        }
    }
}

fn unknown_format(path: &Path) -> Error {
    Error::Invalid(format!(
        "{}: unknown mesh format (expected .obj, .ply or .off)",
        path.display()
    ))
}

/// Reads a triangle mesh, choosing the format from the extension (`.obj`,
/// `.ply`, `.off`, case-insensitive).
///
/// A file without faces is an error here ("has no faces"): callers of
/// `read_mesh` need a surface. Use the format's own reader or
/// [`read_point_cloud`] for point sets.
pub fn read_mesh(path: impl AsRef<Path>) -> Result<TriMesh> {
    let path = path.as_ref();
    let mesh = match MeshFormat::from_path(path) {
        Some(MeshFormat::Obj) => obj::read_obj(path)?,
        Some(MeshFormat::Ply) => ply::read_ply(path)?,
        Some(MeshFormat::Off) => off::read_off(path)?,
        None => return Err(unknown_format(path)),
    };
    if mesh.face_count() == 0 {
        return Err(Error::parse(
            path,
            Location::File,
            format!(
                "has no faces ({} vertices): a point set, not a surface mesh",
                mesh.vertex_count()
            ),
        ));
    }
    Ok(mesh)
}

/// Writes a mesh, choosing the format from the extension (`.obj`, `.ply`,
/// `.off`, case-insensitive). PLY is written as binary little endian.
pub fn write_mesh(path: impl AsRef<Path>, mesh: &TriMesh) -> Result<()> {
    let path = path.as_ref();
    match MeshFormat::from_path(path) {
        Some(MeshFormat::Obj) => obj::write_obj(path, mesh),
        Some(MeshFormat::Ply) => ply::write_ply(path, mesh),
        Some(MeshFormat::Off) => off::write_off(path, mesh),
        None => Err(unknown_format(path)),
    }
}

pub(crate) fn extension(path: &Path) -> Option<String> {
    path.extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase())
}

/// Reads a whole file, naming it on failure.
pub(crate) fn read_bytes(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|e| Error::io(path, e))
}

/// Writes a file all at once or not at all: `write` fills a temporary file in
/// the same folder, which is then flushed and renamed over `path`. On any
/// error the temporary file is removed and `path` is left as it was.
pub fn write_atomic(
    path: impl AsRef<Path>,
    write: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> Result<()> {
    let path = path.as_ref();
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => std::path::PathBuf::from("."),
    };
    let name = path
        .file_name()
        .ok_or_else(|| Error::Invalid(format!("{}: not a file path", path.display())))?;
    // Unique per process and per call, so concurrent writers never share one.
    static COUNTER: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let tmp = dir.join(format!(
        ".{}.tmp{}-{n}",
        name.to_string_lossy(),
        std::process::id()
    ));
    let result = (|| {
        let file = std::fs::File::create(&tmp)?;
        let mut w = std::io::BufWriter::with_capacity(1 << 20, file);
        write(&mut w)?;
        let file = w.into_inner().map_err(|e| e.into_error())?;
        file.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(Error::io(path, e));
    }
    Ok(())
}

/// 1-based line number of byte offset `pos` in `bytes`.
pub(crate) fn line_of(bytes: &[u8], pos: usize) -> usize {
    1 + memchr_count(b'\n', &bytes[..pos.min(bytes.len())])
}

fn memchr_count(b: u8, s: &[u8]) -> usize {
    s.iter().filter(|&&c| c == b).count()
}

/// Parses an ASCII decimal float token, finite only.
pub(crate) fn parse_f64(tok: &[u8]) -> std::result::Result<f64, String> {
    let s = std::str::from_utf8(tok).map_err(|_| format!("bad number {}", show(tok)))?;
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => Err(format!("non-finite coordinate {s:?}")),
        Err(_) => Err(format!("bad number {s:?}")),
    }
}

/// Parses an ASCII decimal integer token (optional sign).
pub(crate) fn parse_i64(tok: &[u8]) -> Option<i64> {
    let (neg, digits) = match tok.first() {
        Some(b'-') => (true, &tok[1..]),
        Some(b'+') => (false, &tok[1..]),
        _ => (false, tok),
    };
    if digits.is_empty() || digits.len() > 18 {
        return None;
    }
    let mut v: i64 = 0;
    for &d in digits {
        if !d.is_ascii_digit() {
            return None;
        }
        v = v * 10 + (d - b'0') as i64;
    }
    Some(if neg { -v } else { v })
}

/// A token for an error message, shortened and made printable.
pub(crate) fn show(tok: &[u8]) -> String {
    let s = String::from_utf8_lossy(&tok[..tok.len().min(40)]);
    format!("{s:?}")
}

/// Splits on ASCII spaces and tabs (and other ASCII whitespace).
pub(crate) fn tokens(line: &[u8]) -> impl Iterator<Item = &[u8]> {
    line.split(|c| c.is_ascii_whitespace())
        .filter(|t| !t.is_empty())
}
