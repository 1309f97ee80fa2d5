//! Geomview OFF (Object File Format), ascii and binary.
//!
//! Read: an `OFF` keyword (or the `COFF`, `NOFF`, `CNOFF`, `STOFF`, …
//! variants, whose extra per-vertex texture, colour and normal values are
//! skipped), the counts `vertices faces [edges]` on the same line or the
//! next, one vertex per line, then one polygon per line `n i1 … in [colour]`
//! (0-based indices, fan-triangulated). `#` starts a comment; blank lines
//! are skipped. Binary OFF (`OFF BINARY` on the header line, Geomview's
//! format): after the header line, big-endian 32-bit integer counts
//! `vertices faces edges`, per vertex 32-bit floats `x y z` followed by the
//! variant's normal (3), colour (4) and texture (2) floats, per face the
//! 32-bit corner count, the corner indices and a colour count followed by
//! that many floats; errors there name the byte offset. 4-D (`4OFF`,
//! `nOFF`) is rejected with an error saying so. Written: `OFF`, counts, vertices in shortest round-trip
//! decimal form, `3 a b c` faces.

use super::{parse_f64, parse_i64, show, tokens};
use crate::{Error, Location, Result, TriMesh};
use std::io::Write;
use std::path::Path;

/// Reads an OFF file as a triangle mesh.
pub fn read_off(path: impl AsRef<Path>) -> Result<TriMesh> {
    let path = path.as_ref();
    let bytes = super::read_bytes(path)?;
    parse_off(&bytes, path)
}

/// Parses OFF text; `path` is only used in error messages.
pub fn parse_off(bytes: &[u8], path: &Path) -> Result<TriMesh> {
    let mut lines = bytes
        .split(|&b| b == b'\n')
        .enumerate()
        .map(|(i, l)| {
            let l = l.strip_suffix(b"\r").unwrap_or(l);
            let l = match l.iter().position(|&b| b == b'#') {
                Some(c) => &l[..c],
                None => l,
            };
            (i + 1, l)
        })
        .filter(|(_, l)| l.iter().any(|b| !b.is_ascii_whitespace()));
    let Some((hl, header)) = lines.next() else {
        return Err(Error::parse(
            path,
            Location::File,
            "empty file (no OFF header)",
        ));
    };
    let perr = |line: usize, m: String| Error::parse(path, Location::Line(line), m);
    let mut ht = tokens(header);
    let key = ht.next().unwrap_or(b"");
    let Some(prefix) = key.strip_suffix(b"OFF") else {
        return Err(perr(hl, format!("not an OFF file (header {})", show(key))));
    };
    let mut rest = prefix;
    let mut tags = [false; 3];
    for (k, tag) in [&b"ST"[..], b"C", b"N"].into_iter().enumerate() {
        if let Some(r) = rest.strip_prefix(tag) {
            tags[k] = true;
            rest = r;
        }
    }
    if rest == b"4" || rest == b"n" || rest == b"4n" {
        return Err(perr(
            hl,
            format!("{}: only 3-D OFF is supported", show(key)),
        ));
    }
    if !rest.is_empty() {
        return Err(perr(hl, format!("not an OFF file (header {})", show(key))));
    }
    let mut counts: Vec<&[u8]> = ht.collect();
    let mut cl = hl;
    if counts.first() == Some(&&b"BINARY"[..]) {
        // The binary data starts after the header line's newline.
        let start = bytes
            .split_inclusive(|&b| b == b'\n')
            .take(hl)
            .map(<[u8]>::len)
            .sum();
        let [st, c, n] = tags;
        let extra = 2 * st as usize + 4 * c as usize + 3 * n as usize;
        return parse_off_binary(bytes, start, extra, path);
    }
    if counts.is_empty() {
        let Some((l, c)) = lines.next() else {
            return Err(perr(hl, "truncated: no vertex and face counts".into()));
        };
        cl = l;
        counts = tokens(c).collect();
    }
    let count = |k: usize, what: &str| {
        counts
            .get(k)
            .and_then(|t| parse_i64(t))
            .filter(|&n| n >= 0)
            .map(|n| n as usize)
            .ok_or_else(|| perr(cl, format!("bad {what} count")))
    };
    let nv = count(0, "vertex")?;
    let nf = count(1, "face")?;
    if nv > u32::MAX as usize {
        return Err(perr(
            cl,
            format!("{nv} vertices exceed the u32 index range"),
        ));
    }
    let cap = bytes.len() / 8;
    let mut positions = Vec::with_capacity(nv.min(cap));
    for v in 0..nv {
        let Some((l, line)) = lines.next() else {
            return Err(Error::parse(
                path,
                Location::File,
                format!("truncated: {v} of {nv} vertices"),
            ));
        };
        let mut t = tokens(line);
        let mut p = [0.0; 3];
        for c in &mut p {
            let tok = t
                .next()
                .ok_or_else(|| perr(l, "vertex with fewer than 3 coordinates".into()))?;
            *c = parse_f64(tok).map_err(|m| perr(l, m))?;
        }
        positions.push(p);
    }
    let mut triangles = Vec::with_capacity(nf.min(cap));
    let mut poly = Vec::new();
    for f in 0..nf {
        let Some((l, line)) = lines.next() else {
            return Err(Error::parse(
                path,
                Location::File,
                format!("truncated: {f} of {nf} faces"),
            ));
        };
        let mut t = tokens(line);
        let n = t
            .next()
            .and_then(parse_i64)
            .filter(|&n| n >= 0)
            .ok_or_else(|| perr(l, "bad face corner count".into()))? as usize;
        if n < 3 {
            return Err(perr(
                l,
                format!("face with {n} corners (at least 3 needed)"),
            ));
        }
        poly.clear();
        for _ in 0..n {
            let tok = t
                .next()
                .ok_or_else(|| perr(l, format!("face lists fewer than its {n} corners")))?;
            let i = parse_i64(tok).ok_or_else(|| perr(l, format!("bad index {}", show(tok))))?;
            if i < 0 || i as usize >= nv {
                return Err(perr(
                    l,
                    format!("vertex index {i} out of range (the file has {nv} vertices)"),
                ));
            }
            poly.push(i as u32);
        }
        for k in 1..n - 1 {
            triangles.push([poly[0], poly[k], poly[k + 1]]);
        }
    }
    TriMesh::new(positions, triangles)
        .map_err(|e| Error::parse(path, Location::File, e.to_string()))
}

/// Binary OFF from byte `start` (just after the header line), with `extra`
/// floats after each vertex's x y z.
fn parse_off_binary(bytes: &[u8], start: usize, extra: usize, path: &Path) -> Result<TriMesh> {
    let mut at = start;
    let berr = |at: usize, m: String| Error::parse(path, Location::Byte(at as u64), m);
    // The next big-endian 32-bit word; `what` names it when it is missing.
    let word = |at: &mut usize, what: &dyn Fn() -> String| -> Result<[u8; 4]> {
        let w = bytes
            .get(*at..*at + 4)
            .ok_or_else(|| berr(*at, format!("truncated binary OFF: {} missing", what())))?;
        *at += 4;
        Ok([w[0], w[1], w[2], w[3]])
    };
    let mut counts = [0usize; 3];
    for (k, name) in ["vertex", "face", "edge"].into_iter().enumerate() {
        let pos = start + 4 * k;
        let c = i32::from_be_bytes(word(&mut at, &|| format!("{name} count"))?);
        if c < 0 {
            return Err(berr(pos, format!("negative {name} count {c}")));
        }
        counts[k] = c as usize;
    }
    let [nv, nf, _] = counts;
    let left = bytes.len().saturating_sub(start + 12);
    // Each vertex takes at least 12 bytes and each face at least 8.
    if nv.saturating_mul(12) > left || nf.saturating_mul(8) > left {
        return Err(berr(
            start,
            format!(
                "truncated binary OFF: {nv} vertices and {nf} faces announced, {left} bytes follow"
            ),
        ));
    }
    let mut positions = Vec::with_capacity(nv);
    for v in 0..nv {
        let pos = at;
        let mut p = [0.0f64; 3];
        for c in &mut p {
            *c = f32::from_be_bytes(word(&mut at, &|| format!("vertex {v}"))?) as f64;
        }
        if !p.iter().all(|c| c.is_finite()) {
            return Err(berr(
                pos,
                format!("vertex {v} has a non-finite coordinate {p:?}"),
            ));
        }
        for _ in 0..extra {
            word(&mut at, &|| format!("vertex {v}"))?;
        }
        positions.push(p);
    }
    let mut triangles = Vec::with_capacity(nf);
    let mut poly = Vec::new();
    for f in 0..nf {
        let pos = at;
        let n = i32::from_be_bytes(word(&mut at, &|| format!("face {f}"))?);
        if n < 3 {
            return Err(berr(
                pos,
                format!("face {f} with {n} corners (at least 3 needed)"),
            ));
        }
        poly.clear();
        for _ in 0..n {
            let ipos = at;
            let i = i32::from_be_bytes(word(&mut at, &|| format!("face {f}"))?);
            if i < 0 || i as usize >= nv {
                return Err(berr(
                    ipos,
                    format!("face {f}: vertex index {i} out of range (the file has {nv} vertices)"),
                ));
            }
            poly.push(i as u32);
        }
        let cpos = at;
        let colours = i32::from_be_bytes(word(&mut at, &|| format!("face {f}'s colour count"))?);
        if !(0..=4).contains(&colours) {
            return Err(berr(
                cpos,
                format!("face {f}: colour count {colours} (0 to 4 expected)"),
            ));
        }
        for _ in 0..colours {
            word(&mut at, &|| format!("face {f}'s colour"))?;
        }
        for k in 1..poly.len() - 1 {
            triangles.push([poly[0], poly[k], poly[k + 1]]);
        }
    }
    TriMesh::new(positions, triangles)
        .map_err(|e| Error::parse(path, Location::File, e.to_string()))
}

/// Writes a mesh as ascii OFF with full `f64` round-trip precision.
pub fn write_off(path: impl AsRef<Path>, mesh: &TriMesh) -> Result<()> {
    super::write_atomic(path, |w| write_off_to(w, mesh))
}

/// Writes OFF text to any writer (what [`write_off`] puts in the file).
pub fn write_off_to(w: &mut dyn Write, mesh: &TriMesh) -> std::io::Result<()> {
    writeln!(w, "OFF\n{} {} 0", mesh.vertex_count(), mesh.face_count())?;
    for p in mesh.positions() {
        writeln!(w, "{} {} {}", p[0], p[1], p[2])?;
    }
    for t in mesh.triangles() {
        writeln!(w, "3 {} {} {}", t[0], t[1], t[2])?;
    }
    Ok(())
}
