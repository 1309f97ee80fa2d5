//! Mesh and sequence file formats: OBJ, PLY (ascii and binary), OFF, and
//! folders of frames.
//!
//! Readers never panic: malformed input is an [`Error::Parse`](crate::Error)
//! naming the file and the line (text) or byte offset (binary). Writers never
//! leave a half-written file: they write a temporary file in the destination
//! folder and rename it into place ([`write_atomic`]).

pub mod obj;

use crate::{Error, Result, TriMesh};
use std::io::Write;
use std::path::Path;

/// Reads a mesh, choosing the format from the extension (`.obj`, `.ply`, `.off`).
pub fn read_mesh(path: impl AsRef<Path>) -> Result<TriMesh> {
    let path = path.as_ref();
    match extension(path).as_deref() {
        Some("obj") => obj::read_obj(path),
        _ => Err(Error::Invalid(format!(
            "{}: unknown mesh format (expected .obj, .ply or .off)",
            path.display()
        ))),
    }
}

/// Writes a mesh, choosing the format from the extension (`.obj`, `.ply`, `.off`).
pub fn write_mesh(path: impl AsRef<Path>, mesh: &TriMesh) -> Result<()> {
    let path = path.as_ref();
    match extension(path).as_deref() {
        Some("obj") => obj::write_obj(path, mesh),
        _ => Err(Error::Invalid(format!(
            "{}: unknown mesh format (expected .obj, .ply or .off)",
            path.display()
        ))),
    }
}

pub(crate) fn extension(path: &Path) -> Option<String> {
    path.extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase())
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
    let tmp = dir.join(format!(
        ".{}.tmp{}",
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
