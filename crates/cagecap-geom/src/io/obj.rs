//! Wavefront OBJ: `v` and `f` records; polygons are fan-triangulated.

use crate::{Error, Location, Result, TriMesh};
use std::io::Write;
use std::path::Path;

/// Reads an OBJ file (positions and faces; other records are ignored).
pub fn read_obj(path: impl AsRef<Path>) -> Result<TriMesh> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    parse_obj(&bytes, path)
}

/// Parses OBJ text; `path` is only used in error messages.
pub fn parse_obj(bytes: &[u8], path: &Path) -> Result<TriMesh> {
    let mut positions: Vec<[f64; 3]> = Vec::new();
    let mut triangles: Vec<[u32; 3]> = Vec::new();
    let mut poly: Vec<u32> = Vec::new();
    for (ln, line) in bytes.split(|&b| b == b'\n').enumerate() {
        let line_no = ln + 1;
        let err = |m: String| Error::parse(path, Location::Line(line_no), m);
        let line = std::str::from_utf8(line).map_err(|_| err("not UTF-8 text".into()))?;
        let line = line.split('#').next().unwrap_or("");
        let mut it = line.split_ascii_whitespace();
        match it.next() {
            Some("v") => {
                let mut p = [0.0; 3];
                for c in &mut p {
                    let tok = it
                        .next()
                        .ok_or_else(|| err("vertex with fewer than 3 coordinates".into()))?;
                    *c = tok
                        .parse::<f64>()
                        .map_err(|_| err(format!("bad coordinate {tok:?}")))?;
                    if !c.is_finite() {
                        return Err(err(format!("non-finite coordinate {tok:?}")));
                    }
                }
                positions.push(p);
            }
            Some("f") => {
                poly.clear();
                for tok in it {
                    let idx = tok.split('/').next().unwrap_or("");
                    let i: i64 = idx
                        .parse()
                        .map_err(|_| err(format!("bad face index {tok:?}")))?;
                    let n = positions.len() as i64;
                    let abs = if i > 0 { i - 1 } else { n + i };
                    if i == 0 || abs < 0 || abs >= n {
                        return Err(err(format!(
                            "face index {i} out of range (there are {n} vertices so far)"
                        )));
                    }
                    poly.push(abs as u32);
                }
                if poly.len() < 3 {
                    return Err(err(format!("face with {} vertices", poly.len())));
                }
                for k in 1..poly.len() - 1 {
                    triangles.push([poly[0], poly[k], poly[k + 1]]);
                }
            }
            _ => {}
        }
    }
    TriMesh::new(positions, triangles)
        .map_err(|e| Error::parse(path, Location::File, e.to_string()))
}

/// Writes positions and triangles as OBJ (`v x y z`, `f a b c`, 1-based),
/// with full `f64` round-trip precision.
pub fn write_obj(path: impl AsRef<Path>, mesh: &TriMesh) -> Result<()> {
    super::write_atomic(path, |w| {
        for p in mesh.positions() {
            writeln!(w, "v {} {} {}", p[0], p[1], p[2])?;
        }
        for t in mesh.triangles() {
            writeln!(w, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1)?;
        }
        Ok(())
    })
}
