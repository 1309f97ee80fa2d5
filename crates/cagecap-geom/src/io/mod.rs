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
///
/// Plain decimals (`[+-]digits[.digits][e[+-]digits]`) of at most 19
/// significant digits whose value is `m · 10^e` with `m < 2^53` and
/// `|e| ≤ 22` take Clinger's fast path (Clinger 1990, "How to read floating
/// point numbers accurately"): `m` and `10^|e|` are exact doubles, so one
/// multiplication or division gives the correctly rounded result, the same
/// bits as the standard library's parser. Every other token (more digits,
/// large exponents, `inf`, malformed text) goes through `str::parse`.
pub(crate) fn parse_f64(tok: &[u8]) -> std::result::Result<f64, String> {
    if let Some(v) = parse_f64_fast(tok) {
        return Ok(v);
    }
    parse_f64_std(tok)
}

/// Clinger's fast path of [`parse_f64`], `None` when it does not apply.
#[inline]
fn parse_f64_fast(tok: &[u8]) -> Option<f64> {
    const POW10: [f64; 23] = [
        1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16,
        1e17, 1e18, 1e19, 1e20, 1e21, 1e22,
    ];
    let (neg, mut i) = match tok.first()? {
        b'-' => (true, 1),
        b'+' => (false, 1),
        _ => (false, 0),
    };
    let mut m: u64 = 0;
    let mut digits = 0usize;
    let mut int_digits = 0usize;
    while i < tok.len() && tok[i].is_ascii_digit() {
        m = m.wrapping_mul(10).wrapping_add((tok[i] - b'0') as u64);
        i += 1;
        int_digits += 1;
    }
    digits += int_digits;
    let mut frac_digits = 0usize;
    if i < tok.len() && tok[i] == b'.' {
        i += 1;
        while i < tok.len() && tok[i].is_ascii_digit() {
            m = m.wrapping_mul(10).wrapping_add((tok[i] - b'0') as u64);
            i += 1;
            frac_digits += 1;
        }
        digits += frac_digits;
    }
    if digits == 0 || digits > 19 {
        return None;
    }
    let mut exp: i64 = 0;
    if i < tok.len() && (tok[i] == b'e' || tok[i] == b'E') {
        i += 1;
        let eneg = match tok.get(i) {
            Some(b'-') => {
                i += 1;
                true
            }
            Some(b'+') => {
                i += 1;
                false
            }
            _ => false,
        };
        let start = i;
        while i < tok.len() && tok[i].is_ascii_digit() && i - start < 4 {
            exp = exp * 10 + (tok[i] - b'0') as i64;
            i += 1;
        }
        if i == start {
            return None;
        }
        if eneg {
            exp = -exp;
        }
    }
    if i != tok.len() || m >= 1 << 53 {
        return None;
    }
    let e = exp - frac_digits as i64;
    let v = m as f64;
    let v = if e >= 0 {
        v * *POW10.get(e as usize)?
    } else {
        v / *POW10.get((-e) as usize)?
    };
    Some(if neg { -v } else { v })
}

/// The standard library's parser behind [`parse_f64`].
fn parse_f64_std(tok: &[u8]) -> std::result::Result<f64, String> {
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The fast path gives the standard parser's bits wherever it applies,
    /// and declines (so the standard parser decides) everywhere else.
    #[test]
    fn fast_float_path_matches_std() {
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let mut tokens: Vec<String> = [
            "0",
            "-0",
            "+0.0",
            "0.993908",
            "-0.338578",
            "1.",
            ".5",
            "-.5",
            "1e5",
            "1E-5",
            "1e+22",
            "1e23",
            "1e-22",
            "3.14e-30",
            "9007199254740993",
            "9007199254740992",
            "12345678901234567890",
            "1234567890123456789",
            "0.1",
            "1e",
            "1e+",
            ".",
            "-",
            "",
            "1.2.3",
            "1e0005",
            "inf",
            "NaN",
            "1x",
            "0x10",
            "4.9e-324",
            "1.7976931348623157e308",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        for _ in 0..20_000 {
            let r = next();
            let int = (r % 100_000) as i64 - 50_000;
            let frac = next() % 10u64.pow((r >> 20) as u32 % 12);
            let width = (r >> 24) as usize % 12;
            let exp = (r >> 32) as i64 % 60 - 30;
            tokens.push(format!("{int}.{frac:0width$}"));
            tokens.push(format!("{int}.{frac:0width$}e{exp}"));
            tokens.push(format!("{}", f64::from_bits(next() >> 2)));
        }
        for t in &tokens {
            let std = t.parse::<f64>().ok().filter(|v| v.is_finite());
            if let Some(fast) = parse_f64_fast(t.as_bytes()) {
                assert_eq!(Some(fast.to_bits()), std.map(f64::to_bits), "{t}");
            }
            let ours = parse_f64(t.as_bytes()).ok();
            assert_eq!(ours.map(f64::to_bits), std.map(f64::to_bits), "{t}");
        }
        assert!(parse_f64_fast(b"0.993908").is_some());
        assert!(parse_f64_fast(b"-1.25e-3").is_some());
    }
}
