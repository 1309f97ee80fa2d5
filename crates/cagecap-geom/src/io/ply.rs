//! Stanford PLY: ascii, binary little endian and binary big endian.
//!
//! Read: a header with `comment` / `obj_info` lines and any elements. The
//! `vertex` element gives `x`, `y`, `z` of any scalar type (`char`, `uchar`,
//! `short`, `ushort`, `int`, `uint`, `float`, `double` and the `int8` …
//! `float64` aliases); its other properties, lists included, are skipped
//! (`nx`, `ny`, `nz` are kept by [`read_point_cloud`]). The `face` element's
//! `vertex_indices` (or `vertex_index`) list, of any integer count and index
//! type, gives polygons, which are fan-triangulated. Other elements are
//! skipped. Errors give the line (header, ascii body) or the byte offset
//! (binary body).
//!
//! Written: binary little endian by default ([`write_ply`]), or any
//! [`PlyFormat`] ([`write_ply_with`]); positions as `double` so they survive
//! exactly, faces as `list uchar int vertex_indices`.

use super::{parse_i64, show, tokens};
use crate::{Error, Location, Result, TriMesh};
use std::io::Write;
use std::path::Path;

/// The three encodings of a PLY body.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PlyFormat {
    /// Whitespace-separated decimal text.
    Ascii,
    /// Little-endian binary (the default: compact and exact).
    #[default]
    BinaryLittleEndian,
    /// Big-endian binary.
    BinaryBigEndian,
}

/// Points with optional per-point normals, as read by [`read_point_cloud`].
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PointCloud {
    /// One `[x, y, z]` per point.
    pub points: Vec<[f64; 3]>,
    /// One `[nx, ny, nz]` per point, when the file has all three.
    pub normals: Option<Vec<[f64; 3]>>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(name: &[u8]) -> Option<Scalar> {
        Some(match name {
            b"char" | b"int8" => Scalar::I8,
            b"uchar" | b"uint8" => Scalar::U8,
            b"short" | b"int16" => Scalar::I16,
            b"ushort" | b"uint16" => Scalar::U16,
            b"int" | b"int32" => Scalar::I32,
            b"uint" | b"uint32" => Scalar::U32,
            b"float" | b"float32" => Scalar::F32,
            b"double" | b"float64" => Scalar::F64,
            _ => return None,
        })
    }
    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }
    fn is_int(self) -> bool {
        !matches!(self, Scalar::F32 | Scalar::F64)
    }
}

#[derive(Debug, Clone)]
enum PropKind {
    Scalar(Scalar),
    List { count: Scalar, item: Scalar },
}

#[derive(Debug, Clone)]
struct Property {
    name: String,
    kind: PropKind,
}

#[derive(Debug, Clone)]
struct Element {
    name: String,
    count: u64,
    props: Vec<Property>,
}

struct Header {
    format: PlyFormat,
    elements: Vec<Element>,
    /// Byte offset where the body starts.
    body: usize,
    /// 1-based line on which the body starts (for ascii errors).
    body_line: usize,
}

fn parse_header(bytes: &[u8], path: &Path) -> Result<Header> {
    let perr = |line: usize, m: String| Error::parse(path, Location::Line(line), m);
    if bytes.is_empty() {
        return Err(Error::parse(path, Location::File, "empty file"));
    }
    if !bytes.starts_with(b"ply") || !matches!(bytes.get(3), Some(b'\n' | b'\r')) {
        return Err(perr(
            1,
            "not a PLY file (the first line must be \"ply\")".into(),
        ));
    }
    let mut format = None;
    let mut elements: Vec<Element> = Vec::new();
    let mut pos = 0usize;
    let mut line_no = 0usize;
    loop {
        line_no += 1;
        let Some(nl) = bytes[pos..].iter().position(|&b| b == b'\n') else {
            return Err(perr(
                line_no,
                "truncated header: no \"end_header\" line".into(),
            ));
        };
        let raw = &bytes[pos..pos + nl];
        pos += nl + 1;
        let line = raw.strip_suffix(b"\r").unwrap_or(raw);
        let mut it = tokens(line);
        let Some(key) = it.next() else { continue };
        match key {
            b"ply" if line_no == 1 => {}
            b"comment" | b"obj_info" => {}
            b"format" => {
                let f = match it.next() {
                    Some(b"ascii") => PlyFormat::Ascii,
                    Some(b"binary_little_endian") => PlyFormat::BinaryLittleEndian,
                    Some(b"binary_big_endian") => PlyFormat::BinaryBigEndian,
                    other => {
                        return Err(perr(
                            line_no,
                            format!("unknown format {}", show(other.unwrap_or(b""))),
                        ));
                    }
                };
                match it.next() {
                    Some(b"1.0") | Some(b"1") => {}
                    v => {
                        return Err(perr(
                            line_no,
                            format!("unsupported PLY version {}", show(v.unwrap_or(b""))),
                        ));
                    }
                }
                format = Some(f);
            }
            b"element" => {
                let (Some(name), Some(count)) = (it.next(), it.next()) else {
                    return Err(perr(line_no, "element needs a name and a count".into()));
                };
                let count = parse_i64(count)
                    .filter(|&c| c >= 0)
                    .ok_or_else(|| perr(line_no, format!("bad element count {}", show(count))))?;
                elements.push(Element {
                    name: String::from_utf8_lossy(name).into_owned(),
                    count: count as u64,
                    props: Vec::new(),
                });
            }
            b"property" => {
                let Some(el) = elements.last_mut() else {
                    return Err(perr(line_no, "property before any element".into()));
                };
                let bad_type =
                    |t: &[u8]| perr(line_no, format!("unknown property type {}", show(t)));
                let Some(t) = it.next() else {
                    return Err(perr(line_no, "property without a type".into()));
                };
                let kind = if t == b"list" {
                    let (Some(c), Some(i)) = (it.next(), it.next()) else {
                        return Err(perr(line_no, "list property needs two types".into()));
                    };
                    let count = Scalar::parse(c).ok_or_else(|| bad_type(c))?;
                    let item = Scalar::parse(i).ok_or_else(|| bad_type(i))?;
                    if !count.is_int() {
                        return Err(perr(line_no, "list count type must be an integer".into()));
                    }
                    PropKind::List { count, item }
                } else {
                    PropKind::Scalar(Scalar::parse(t).ok_or_else(|| bad_type(t))?)
                };
                let Some(name) = it.next() else {
                    return Err(perr(line_no, "property without a name".into()));
                };
                el.props.push(Property {
                    name: String::from_utf8_lossy(name).into_owned(),
                    kind,
                });
            }
            b"end_header" => break,
            other => {
                return Err(perr(
                    line_no,
                    format!("unknown header line {}", show(other)),
                ));
            }
        }
    }
    let format = format.ok_or_else(|| perr(line_no, "header has no \"format\" line".into()))?;
    Ok(Header {
        format,
        elements,
        body: pos,
        body_line: line_no + 1,
    })
}

/// What to pull out of a vertex element.
struct VertexLayout {
    xyz: [usize; 3],
    normal: Option<[usize; 3]>,
}

fn vertex_layout(el: &Element, path: &Path) -> Result<VertexLayout> {
    let find = |n: &str| el.props.iter().position(|p| p.name == n);
    let mut xyz = [0; 3];
    for (k, n) in ["x", "y", "z"].iter().enumerate() {
        let i = find(n).ok_or_else(|| {
            Error::parse(
                path,
                Location::File,
                format!("vertex element has no {n:?} property"),
            )
        })?;
        if matches!(el.props[i].kind, PropKind::List { .. }) {
            return Err(Error::parse(
                path,
                Location::File,
                format!("vertex property {n:?} is a list"),
            ));
        }
        xyz[k] = i;
    }
    let normal = match (find("nx"), find("ny"), find("nz")) {
        (Some(a), Some(b), Some(c))
            if [a, b, c]
                .iter()
                .all(|&i| matches!(el.props[i].kind, PropKind::Scalar(_))) =>
        {
            Some([a, b, c])
        }
        _ => None,
    };
    Ok(VertexLayout { xyz, normal })
}

fn face_list(el: &Element, path: &Path) -> Result<Option<usize>> {
    let Some(i) = el
        .props
        .iter()
        .position(|p| p.name == "vertex_indices" || p.name == "vertex_index")
    else {
        return Ok(None);
    };
    match el.props[i].kind {
        PropKind::List { item, .. } if item.is_int() => Ok(Some(i)),
        _ => Err(Error::parse(
            path,
            Location::File,
            format!(
                "face property {:?} must be a list of integers",
                el.props[i].name
            ),
        )),
    }
}

/// Everything read from a PLY body.
struct PlyData {
    positions: Vec<[f64; 3]>,
    normals: Option<Vec<[f64; 3]>>,
    triangles: Vec<[u32; 3]>,
}

/// A value of a scalar property, as read.
#[derive(Clone, Copy)]
enum Num {
    Int(i64),
    Float(f64),
}

impl Num {
    fn as_f64(self) -> f64 {
        match self {
            Num::Int(i) => i as f64,
            Num::Float(f) => f,
        }
    }
}

/// Reads the values of one body encoding, knowing where it is for errors.
trait Body {
    fn scalar(&mut self, t: Scalar) -> std::result::Result<Num, String>;
    fn location(&self) -> Location;
    fn remaining_hint(&self) -> usize;
}

struct Binary<'a> {
    bytes: &'a [u8],
    pos: usize,
    big: bool,
}

impl Body for Binary<'_> {
    #[inline]
    fn scalar(&mut self, t: Scalar) -> std::result::Result<Num, String> {
        let n = t.size();
        let Some(b) = self.bytes.get(self.pos..self.pos + n) else {
            return Err(format!(
                "truncated: file ends at byte {} inside a {n}-byte value",
                self.bytes.len()
            ));
        };
        self.pos += n;
        let mut buf = [0u8; 8];
        buf[..n].copy_from_slice(b);
        if self.big {
            buf[..n].reverse();
        }
        Ok(match t {
            Scalar::I8 => Num::Int(buf[0] as i8 as i64),
            Scalar::U8 => Num::Int(buf[0] as i64),
            Scalar::I16 => Num::Int(i16::from_le_bytes([buf[0], buf[1]]) as i64),
            Scalar::U16 => Num::Int(u16::from_le_bytes([buf[0], buf[1]]) as i64),
            Scalar::I32 => Num::Int(i32::from_le_bytes([buf[0], buf[1], buf[2], buf[3]]) as i64),
            Scalar::U32 => Num::Int(u32::from_le_bytes([buf[0], buf[1], buf[2], buf[3]]) as i64),
            Scalar::F32 => Num::Float(f32::from_le_bytes([buf[0], buf[1], buf[2], buf[3]]) as f64),
            Scalar::F64 => Num::Float(f64::from_le_bytes(buf)),
        })
    }
    fn location(&self) -> Location {
        Location::Byte(self.pos as u64)
    }
    fn remaining_hint(&self) -> usize {
        self.bytes.len().saturating_sub(self.pos)
    }
}

struct Ascii<'a> {
    bytes: &'a [u8],
    pos: usize,
    line: usize,
    /// Line of the last token read (where errors point).
    tok_line: usize,
}

impl Ascii<'_> {
    fn next_token(&mut self) -> Option<&[u8]> {
        let b = self.bytes;
        while self.pos < b.len() && b[self.pos].is_ascii_whitespace() {
            if b[self.pos] == b'\n' {
                self.line += 1;
            }
            self.pos += 1;
        }
        if self.pos >= b.len() {
            return None;
        }
        let start = self.pos;
        while self.pos < b.len() && !b[self.pos].is_ascii_whitespace() {
            self.pos += 1;
        }
        self.tok_line = self.line;
        Some(&b[start..self.pos])
    }
}

impl Body for Ascii<'_> {
    fn scalar(&mut self, t: Scalar) -> std::result::Result<Num, String> {
        let line = self.line;
        let Some(tok) = self.next_token() else {
            self.tok_line = line;
            return Err("truncated: the file ends before all elements are read".into());
        };
        if t.is_int() {
            parse_i64(tok)
                .map(Num::Int)
                .ok_or_else(|| format!("bad integer {}", show(tok)))
        } else {
            let s = std::str::from_utf8(tok).map_err(|_| format!("bad number {}", show(tok)))?;
            s.parse::<f64>()
                .map(Num::Float)
                .map_err(|_| format!("bad number {s:?}"))
        }
    }
    fn location(&self) -> Location {
        Location::Line(self.tok_line)
    }
    fn remaining_hint(&self) -> usize {
        self.bytes.len().saturating_sub(self.pos) / 2
    }
}

fn read_body<B: Body>(
    b: &mut B,
    header: &Header,
    want_normals: bool,
    path: &Path,
) -> Result<PlyData> {
    let mut data = PlyData {
        positions: Vec::new(),
        normals: None,
        triangles: Vec::new(),
    };
    let vertex_count = header
        .elements
        .iter()
        .find(|e| e.name == "vertex")
        .map(|e| e.count)
        .ok_or_else(|| Error::parse(path, Location::File, "no \"vertex\" element"))?;
    let mut seen_vertex = false;
    let mut poly: Vec<u32> = Vec::new();
    let mut vals: Vec<f64> = Vec::new();
    for el in &header.elements {
        let is_vertex = el.name == "vertex" && !seen_vertex;
        let layout = if is_vertex {
            seen_vertex = true;
            Some(vertex_layout(el, path)?)
        } else {
            None
        };
        let flist = if el.name == "face" {
            face_list(el, path)?
        } else {
            None
        };
        // Never trust a header count for allocation beyond what the file holds.
        let cap = (el.count as usize).min(b.remaining_hint());
        if let Some(l) = &layout {
            data.positions.reserve(cap);
            if want_normals && l.normal.is_some() {
                data.normals = Some(Vec::with_capacity(cap));
            }
        } else if flist.is_some() {
            data.triangles.reserve(cap);
        }
        if el.props.is_empty() {
            // Instances without properties occupy no bytes; a huge count must
            // not become a long empty loop.
            continue;
        }
        for row in 0..el.count {
            let err_at = |b: &B, m: String| {
                Error::parse(path, b.location(), format!("{} {row}: {m}", el.name))
            };
            vals.clear();
            for (pi, p) in el.props.iter().enumerate() {
                match p.kind {
                    PropKind::Scalar(t) => {
                        let v = b.scalar(t).map_err(|m| err_at(b, m))?;
                        if layout.is_some() {
                            vals.push(v.as_f64());
                        }
                    }
                    PropKind::List { count, item } => {
                        let n = match b.scalar(count).map_err(|m| err_at(b, m))? {
                            Num::Int(n) if n >= 0 => n as usize,
                            _ => return Err(err_at(b, "negative list length".into())),
                        };
                        let keep = flist == Some(pi);
                        if keep {
                            poly.clear();
                        }
                        if layout.is_some() {
                            vals.push(0.0);
                        }
                        for _ in 0..n {
                            let v = b.scalar(item).map_err(|m| err_at(b, m))?;
                            if keep {
                                let i = match v {
                                    Num::Int(i) => i,
                                    Num::Float(f) => {
                                        return Err(err_at(b, format!("non-integer index {f}")));
                                    }
                                };
                                if i < 0 || i as u64 >= vertex_count {
                                    return Err(err_at(
                                        b,
                                        format!(
                                            "vertex index {i} out of range (the file has {vertex_count} vertices)"
                                        ),
                                    ));
                                }
                                poly.push(i as u32);
                            }
                        }
                        if keep {
                            if poly.len() < 3 {
                                return Err(err_at(
                                    b,
                                    format!("face with {} corners (at least 3 needed)", poly.len()),
                                ));
                            }
                            for k in 1..poly.len() - 1 {
                                data.triangles.push([poly[0], poly[k], poly[k + 1]]);
                            }
                        }
                    }
                }
            }
            if let Some(l) = &layout {
                let p = l.xyz.map(|i| vals[i]);
                if !p.iter().all(|c| c.is_finite()) {
                    return Err(err_at(b, format!("non-finite coordinate {p:?}")));
                }
                data.positions.push(p);
                if let (Some(n), Some(ns)) = (l.normal, data.normals.as_mut()) {
                    ns.push(n.map(|i| vals[i]));
                }
            }
        }
    }
    Ok(data)
}

fn parse_ply_data(bytes: &[u8], path: &Path, want_normals: bool) -> Result<PlyData> {
    let header = parse_header(bytes, path)?;
    let data = match header.format {
        PlyFormat::Ascii => {
            let mut b = Ascii {
                bytes,
                pos: header.body,
                line: header.body_line,
                tok_line: header.body_line,
            };
            read_body(&mut b, &header, want_normals, path)?
        }
        PlyFormat::BinaryLittleEndian | PlyFormat::BinaryBigEndian => {
            let mut b = Binary {
                bytes,
                pos: header.body,
                big: header.format == PlyFormat::BinaryBigEndian,
            };
            read_body(&mut b, &header, want_normals, path)?
        }
    };
    Ok(data)
}

/// Reads a PLY file as a triangle mesh (zero faces when it has no face element).
pub fn read_ply(path: impl AsRef<Path>) -> Result<TriMesh> {
    let path = path.as_ref();
    let bytes = super::read_bytes(path)?;
    parse_ply(&bytes, path)
}

/// Parses PLY bytes; `path` is only used in error messages.
pub fn parse_ply(bytes: &[u8], path: &Path) -> Result<TriMesh> {
    let d = parse_ply_data(bytes, path, false)?;
    TriMesh::new(d.positions, d.triangles)
        .map_err(|e| Error::parse(path, Location::File, e.to_string()))
}

/// Reads the vertices of a PLY file as points, with their normals when the
/// vertex element has `nx`, `ny`, `nz`. Faces, if any, are ignored.
pub fn read_point_cloud(path: impl AsRef<Path>) -> Result<PointCloud> {
    let path = path.as_ref();
    let bytes = super::read_bytes(path)?;
    parse_point_cloud(&bytes, path)
}

/// Parses PLY bytes as a point cloud; `path` is only used in error messages.
pub fn parse_point_cloud(bytes: &[u8], path: &Path) -> Result<PointCloud> {
    let d = parse_ply_data(bytes, path, true)?;
    Ok(PointCloud {
        points: d.positions,
        normals: d.normals,
    })
}

/// Writes a mesh as binary little-endian PLY.
pub fn write_ply(path: impl AsRef<Path>, mesh: &TriMesh) -> Result<()> {
    write_ply_with(path, mesh, PlyFormat::BinaryLittleEndian)
}

/// Writes a mesh as PLY in the given encoding: `double x, y, z` (exact
/// round-trip) and `list uchar int vertex_indices`.
pub fn write_ply_with(path: impl AsRef<Path>, mesh: &TriMesh, format: PlyFormat) -> Result<()> {
    super::write_atomic(path, |w| write_ply_to(w, mesh, format))
}

fn format_name(f: PlyFormat) -> &'static str {
    match f {
        PlyFormat::Ascii => "ascii",
        PlyFormat::BinaryLittleEndian => "binary_little_endian",
        PlyFormat::BinaryBigEndian => "binary_big_endian",
    }
}

/// Writes PLY to any writer (what [`write_ply_with`] puts in the file).
pub fn write_ply_to(w: &mut dyn Write, mesh: &TriMesh, format: PlyFormat) -> std::io::Result<()> {
    write!(
        w,
        "ply\nformat {} 1.0\ncomment written by cagecap\nelement vertex {}\n\
         property double x\nproperty double y\nproperty double z\n\
         element face {}\nproperty list uchar int vertex_indices\nend_header\n",
        format_name(format),
        mesh.vertex_count(),
        mesh.face_count()
    )?;
    match format {
        PlyFormat::Ascii => {
            for p in mesh.positions() {
                writeln!(w, "{} {} {}", p[0], p[1], p[2])?;
            }
            for t in mesh.triangles() {
                writeln!(w, "3 {} {} {}", t[0], t[1], t[2])?;
            }
        }
        PlyFormat::BinaryLittleEndian | PlyFormat::BinaryBigEndian => {
            let big = format == PlyFormat::BinaryBigEndian;
            let mut buf = Vec::with_capacity(mesh.vertex_count() * 24 + mesh.face_count() * 13);
            for p in mesh.positions() {
                for c in p {
                    buf.extend_from_slice(&if big {
                        c.to_be_bytes()
                    } else {
                        c.to_le_bytes()
                    });
                }
            }
            for t in mesh.triangles() {
                buf.push(3);
                for &i in t {
                    let i = i as i32;
                    buf.extend_from_slice(&if big {
                        i.to_be_bytes()
                    } else {
                        i.to_le_bytes()
                    });
                }
            }
            w.write_all(&buf)?;
        }
    }
    Ok(())
}

/// Writes points (and optional normals) as binary little-endian PLY with
/// `float x y z [nx ny nz]` vertex properties and no faces, the form point
/// cloud tools (MeshLab, Open3D, Poisson reconstruction) read.
///
/// Errors when `normals` has a different length than `points` or a value is
/// not finite (nothing is written then).
pub fn write_point_cloud(
    path: impl AsRef<Path>,
    points: &[[f64; 3]],
    normals: Option<&[[f64; 3]]>,
) -> Result<()> {
    let path = path.as_ref();
    if let Some(n) = normals
        && n.len() != points.len()
    {
        return Err(Error::Invalid(format!(
            "{}: {} normals given for {} points",
            path.display(),
            n.len(),
            points.len()
        )));
    }
    let bad = |what: &str, i: usize| {
        Error::Invalid(format!("{}: {what} {i} is not finite", path.display()))
    };
    if let Some(i) = points.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
        return Err(bad("point", i));
    }
    if let Some(i) = normals.and_then(|n| n.iter().position(|p| !p.iter().all(|c| c.is_finite()))) {
        return Err(bad("normal", i));
    }
    super::write_atomic(path, |w| {
        write!(
            w,
            "ply\nformat binary_little_endian 1.0\ncomment written by cagecap\n\
             element vertex {}\nproperty float x\nproperty float y\nproperty float z\n",
            points.len()
        )?;
        if normals.is_some() {
            write!(
                w,
                "property float nx\nproperty float ny\nproperty float nz\n"
            )?;
        }
        write!(w, "end_header\n")?;
        let per = if normals.is_some() { 24 } else { 12 };
        let mut buf = Vec::with_capacity(points.len() * per);
        for (i, p) in points.iter().enumerate() {
            for &c in p {
                buf.extend_from_slice(&(c as f32).to_le_bytes());
            }
            if let Some(n) = normals {
                for &c in &n[i] {
                    buf.extend_from_slice(&(c as f32).to_le_bytes());
                }
            }
        }
        w.write_all(&buf)
    })
}
