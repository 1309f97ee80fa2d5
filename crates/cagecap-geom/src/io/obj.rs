//! Wavefront OBJ: `v` and `f` records; polygons are fan-triangulated.
//!
//! Read: `v x y z [w | r g b]` (anything after xyz is ignored), `f` with
//! `v`, `v/vt`, `v//vn` and `v/vt/vn` corners, positive (1-based) and
//! negative (relative to the vertices read so far) indices, `#` comments,
//! CRLF line ends and `\` line continuation. `vn`, `vt`, `vp`, `g`, `o`,
//! `s`, `mtllib`, `usemtl`, `l`, `p` and any other record are skipped.
//! Written: `v` and `f` only, coordinates in Rust's shortest round-trip
//! decimal form, so `f64` positions survive a write/read exactly.

use super::{line_of, parse_f64, parse_i64, show};
use crate::{Error, Location, Result, TriMesh};
use std::io::Write;
use std::path::Path;

/// Reads an OBJ file (positions and faces; other records are ignored).
pub fn read_obj(path: impl AsRef<Path>) -> Result<TriMesh> {
    let path = path.as_ref();
    let bytes = super::read_bytes(path)?;
    parse_obj(&bytes, path)
}

/// Parses OBJ text; `path` is only used in error messages.
///
/// Errors name the 1-based line: a malformed or non-finite coordinate, a
/// face with fewer than three corners, an index of 0 or outside the vertex
/// list, NUL bytes (binary data).
pub fn parse_obj(bytes: &[u8], path: &Path) -> Result<TriMesh> {
    if let Some(pos) = bytes.iter().position(|&b| b == 0) {
        return Err(Error::parse(
            path,
            Location::Line(line_of(bytes, pos)),
            "NUL byte: binary data, not OBJ text",
        ));
    }
    let mut st = ObjState {
        positions: Vec::with_capacity(bytes.len() / 64),
        triangles: Vec::with_capacity(bytes.len() / 32),
        poly: Vec::new(),
        max_index: None,
    };
    let mut joined: Vec<u8> = Vec::new();
    let mut joined_start = 0usize;
    for (ln, raw) in bytes.split(|&b| b == b'\n').enumerate() {
        let line = raw.strip_suffix(b"\r").unwrap_or(raw);
        let continued = line.last() == Some(&b'\\');
        if continued || !joined.is_empty() {
            if joined.is_empty() {
                joined_start = ln + 1;
            }
            let body = if continued {
                &line[..line.len() - 1]
            } else {
                line
            };
            joined.extend_from_slice(body);
            joined.push(b' ');
            if continued {
                continue;
            }
            let logical = std::mem::take(&mut joined);
            st.line(&logical, joined_start)
                .map_err(|m| Error::parse(path, Location::Line(joined_start), m))?;
        } else {
            st.line(line, ln + 1)
                .map_err(|m| Error::parse(path, Location::Line(ln + 1), m))?;
        }
    }
    if !joined.is_empty() {
        let logical = std::mem::take(&mut joined);
        st.line(&logical, joined_start)
            .map_err(|m| Error::parse(path, Location::Line(joined_start), m))?;
    }
    let n = st.positions.len();
    if let Some((i, line)) = st.max_index
        && i as usize >= n
    {
        return Err(Error::parse(
            path,
            Location::Line(line),
            format!(
                "face index {} out of range (the file has {n} vertices)",
                i + 1
            ),
        ));
    }
    TriMesh::new(st.positions, st.triangles)
        .map_err(|e| Error::parse(path, Location::File, e.to_string()))
}

/// The whitespace-separated tokens of a line up to its first `#` (the
/// comment), in one pass: the same tokens as cutting the line at `#` and
/// splitting it at ASCII whitespace.
struct Tokens<'a> {
    rest: &'a [u8],
}

impl<'a> Iterator for Tokens<'a> {
    type Item = &'a [u8];
    #[inline]
    fn next(&mut self) -> Option<&'a [u8]> {
        let r = self.rest;
        let mut i = 0;
        while i < r.len() && r[i].is_ascii_whitespace() {
            i += 1;
        }
        let start = i;
        while i < r.len() && !r[i].is_ascii_whitespace() && r[i] != b'#' {
            i += 1;
        }
        if i < r.len() && r[i] == b'#' {
            // Nothing after the comment mark.
            self.rest = &[];
        } else {
            self.rest = &r[i..];
        }
        (i > start).then(|| &r[start..i])
    }
}

struct ObjState {
    positions: Vec<[f64; 3]>,
    triangles: Vec<[u32; 3]>,
    poly: Vec<u32>,
    /// Largest 0-based positive index and its line, checked once all
    /// vertices are known (positive indices may refer forward).
    max_index: Option<(u32, usize)>,
}

impl ObjState {
    fn line(&mut self, line: &[u8], line_no: usize) -> std::result::Result<(), String> {
        let mut it = Tokens { rest: line };
        match it.next() {
            Some(b"v") => {
                let mut p = [0.0; 3];
                for c in &mut p {
                    let tok = it
                        .next()
                        .ok_or_else(|| "vertex with fewer than 3 coordinates".to_string())?;
                    *c = parse_f64(tok)?;
                }
                self.positions.push(p);
            }
            Some(b"f") => {
                self.poly.clear();
                let n = self.positions.len() as i64;
                for tok in it {
                    let first = tok.split(|&b| b == b'/').next().unwrap_or(tok);
                    let i =
                        parse_i64(first).ok_or_else(|| format!("bad face corner {}", show(tok)))?;
                    let abs = if i > 0 {
                        i - 1
                    } else if i < 0 {
                        n + i
                    } else {
                        return Err("face index 0 (OBJ indices start at 1)".into());
                    };
                    if abs < 0 {
                        return Err(format!(
                            "relative face index {i} out of range ({n} vertices so far)"
                        ));
                    }
                    if abs > u32::MAX as i64 - 1 {
                        return Err(format!("face index {i} exceeds the u32 range"));
                    }
                    let abs = abs as u32;
                    if self.max_index.is_none_or(|(m, _)| abs > m) {
                        self.max_index = Some((abs, line_no));
                    }
                    self.poly.push(abs);
                }
                if self.poly.len() < 3 {
                    return Err(format!(
                        "face with {} corners (at least 3 needed)",
                        self.poly.len()
                    ));
                }
                let p = &self.poly;
                for k in 1..p.len() - 1 {
                    self.triangles.push([p[0], p[k], p[k + 1]]);
                }
            }
            _ => {}
        }
        Ok(())
    }
}

/// Writes positions and triangles as OBJ (`v x y z`, `f a b c`, 1-based),
/// with full `f64` round-trip precision.
pub fn write_obj(path: impl AsRef<Path>, mesh: &TriMesh) -> Result<()> {
    super::write_atomic(path, |w| write_obj_to(w, mesh))
}

/// Writes OBJ text to any writer (what [`write_obj`] puts in the file).
pub fn write_obj_to(w: &mut dyn Write, mesh: &TriMesh) -> std::io::Result<()> {
    for p in mesh.positions() {
        writeln!(w, "v {} {} {}", p[0], p[1], p[2])?;
    }
    for t in mesh.triangles() {
        writeln!(w, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One-pass tokens equal cutting at `#` and splitting at whitespace.
    #[test]
    fn tokens_match_cut_and_split() {
        let alphabet = [b' ', b'\t', b'#', b'1', b'v', b'/', b'\r', b'\x0c', b'-'];
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        for _ in 0..20_000 {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            let len = (state >> 60) as usize;
            let mut s = state >> 8;
            let line: Vec<u8> = (0..len)
                .map(|_| {
                    let c = alphabet[(s % alphabet.len() as u64) as usize];
                    s /= alphabet.len() as u64;
                    c
                })
                .collect();
            let cut = match line.iter().position(|&b| b == b'#') {
                Some(c) => &line[..c],
                None => &line[..],
            };
            let expect: Vec<&[u8]> = super::super::tokens(cut).collect();
            let got: Vec<&[u8]> = Tokens { rest: &line }.collect();
            assert_eq!(got, expect, "{:?}", String::from_utf8_lossy(&line));
        }
    }
}
