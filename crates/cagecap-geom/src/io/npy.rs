//! NumPy `.npy` arrays of `f32` / `f64` (format version 1.0 written; 1.0,
//! 2.0 and 3.0 read), as `np.save` / `np.load` use them: the magic
//! `\x93NUMPY`, a version, a little-endian header length, a Python-literal
//! header `{'descr': '<f8', 'fortran_order': False, 'shape': (n, 3), }`
//! padded with spaces to a multiple of 64 bytes and ended by `\n`, then the
//! data in C (row-major) order.
//!
//! Written: little endian. Read: `<f4`, `<f8`, `>f4`, `>f8` (and `=`/`|`
//! native markers taken as little endian), C order; Fortran order is
//! rejected with an error saying so. An `f32` file reads losslessly as
//! `f64`; an `f64` file read as `f32` is an error (it would lose precision).

use crate::{Error, Location, Result};
use std::path::Path;

const MAGIC: &[u8] = b"\x93NUMPY";

mod sealed {
    pub trait Sealed {}
    impl Sealed for f32 {}
    impl Sealed for f64 {}
}

/// The element types `.npy` files can hold here: `f32` and `f64`.
pub trait NpyElement: Copy + sealed::Sealed + Send + Sync + 'static {
    /// NumPy's little-endian type string (`<f4`, `<f8`).
    const DESCR: &'static str;
    /// Appends the little-endian bytes of `self`.
    fn put(self, out: &mut Vec<u8>);
    /// Converts a value read from a file of either float width, or `None`
    /// when that conversion would lose precision.
    fn from_f32(v: f32) -> Self;
    /// See [`NpyElement::from_f32`]; `None` for `f32` targets.
    fn from_f64(v: f64) -> Option<Self>;
}

impl NpyElement for f32 {
    const DESCR: &'static str = "<f4";
    fn put(self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.to_le_bytes());
    }
    fn from_f32(v: f32) -> Self {
        v
    }
    fn from_f64(_: f64) -> Option<Self> {
        None
    }
}

impl NpyElement for f64 {
    const DESCR: &'static str = "<f8";
    fn put(self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.to_le_bytes());
    }
    fn from_f32(v: f32) -> Self {
        v as f64
    }
    fn from_f64(v: f64) -> Option<Self> {
        Some(v)
    }
}

/// An n-dimensional array read from a `.npy` file: `data` in C order,
/// `data.len() == shape.iter().product()` (1 for a 0-d array).
#[derive(Debug, Clone, PartialEq)]
pub struct NpyArray<T> {
    /// Extent of each axis, slowest-varying first.
    pub shape: Vec<usize>,
    /// The elements, row-major.
    pub data: Vec<T>,
}

/// Writes `data` with the given `shape` as a version 1.0 `.npy` file (little
/// endian, C order), atomically. Errors when `data.len()` is not the
/// product of `shape`.
pub fn write_npy<T: NpyElement>(path: impl AsRef<Path>, shape: &[usize], data: &[T]) -> Result<()> {
    let path = path.as_ref();
    let bytes =
        encode_npy(shape, data).map_err(|m| Error::Invalid(format!("{}: {m}", path.display())))?;
    super::write_atomic(path, |w| w.write_all(&bytes))
}

/// The bytes of a `.npy` file holding `data` with `shape` (what [`write_npy`] writes).
pub fn encode_npy<T: NpyElement>(
    shape: &[usize],
    data: &[T],
) -> std::result::Result<Vec<u8>, String> {
    let n = shape
        .iter()
        .try_fold(1usize, |a, &b| a.checked_mul(b))
        .ok_or("shape overflows")?;
    if n != data.len() {
        return Err(format!(
            "shape {shape:?} holds {n} elements but {} were given",
            data.len()
        ));
    }
    let shape_str = match shape {
        [] => "()".to_string(),
        [a] => format!("({a},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(|s| s.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let mut header = format!(
        "{{'descr': '{}', 'fortran_order': False, 'shape': {shape_str}, }}",
        T::DESCR
    );
    // magic(6) + version(2) + length(2) + header + '\n' ≡ 0 (mod 64)
    let unpadded = MAGIC.len() + 4 + header.len() + 1;
    header.extend(std::iter::repeat_n(' ', (64 - unpadded % 64) % 64));
    header.push('\n');
    if header.len() > u16::MAX as usize {
        return Err("shape too long for a version 1.0 header".into());
    }
    let mut out = Vec::with_capacity(10 + header.len() + n * std::mem::size_of::<T>());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[1, 0]);
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    for &v in data {
        v.put(&mut out);
    }
    Ok(out)
}

/// Reads a `.npy` file of `f32` or `f64` into `T`.
pub fn read_npy<T: NpyElement>(path: impl AsRef<Path>) -> Result<NpyArray<T>> {
    let path = path.as_ref();
    let bytes = super::read_bytes(path)?;
    parse_npy(&bytes, path)
}

/// Parses `.npy` bytes; `path` is only used in error messages. Errors give
/// the byte offset of the problem.
pub fn parse_npy<T: NpyElement>(bytes: &[u8], path: &Path) -> Result<NpyArray<T>> {
    let err = |at: usize, m: String| Error::parse(path, Location::Byte(at as u64), m);
    if bytes.is_empty() {
        return Err(Error::parse(path, Location::File, "empty file"));
    }
    if !bytes.starts_with(MAGIC) {
        return Err(err(0, "not a .npy file (no \\x93NUMPY magic)".into()));
    }
    let (major, minor) = match bytes.get(6..8) {
        Some(v) => (v[0], v[1]),
        None => return Err(err(bytes.len(), "truncated before the version".into())),
    };
    let (hlen, hstart): (usize, usize) = match major {
        1 => match bytes.get(8..10) {
            Some(b) => (u16::from_le_bytes([b[0], b[1]]) as usize, 10),
            None => {
                return Err(err(
                    bytes.len(),
                    "truncated before the header length".into(),
                ));
            }
        },
        2 | 3 => match bytes.get(8..12) {
            Some(b) => (u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize, 12),
            None => {
                return Err(err(
                    bytes.len(),
                    "truncated before the header length".into(),
                ));
            }
        },
        _ => return Err(err(6, format!("unsupported .npy version {major}.{minor}"))),
    };
    let Some(hbytes) = bytes.get(hstart..hstart.saturating_add(hlen)) else {
        return Err(err(
            bytes.len(),
            format!("truncated header ({hlen} bytes announced)"),
        ));
    };
    let header =
        std::str::from_utf8(hbytes).map_err(|_| err(hstart, "header is not text".into()))?;
    let h = parse_header(header).map_err(|m| err(hstart, m))?;
    if h.fortran {
        return Err(err(
            hstart,
            "Fortran-order array; save it in C order (np.ascontiguousarray)".into(),
        ));
    }
    let (big, width) = match h.descr.as_str() {
        "<f4" | "=f4" | "|f4" => (false, 4),
        "<f8" | "=f8" | "|f8" => (false, 8),
        ">f4" => (true, 4),
        ">f8" => (true, 8),
        d => {
            return Err(err(
                hstart,
                format!("dtype {d:?} is not supported (float32 or float64 only)"),
            ));
        }
    };
    let n = h
        .shape
        .iter()
        .try_fold(1usize, |a, &b| a.checked_mul(b))
        .ok_or_else(|| err(hstart, "shape overflows".into()))?;
    let start = hstart + hlen;
    let body = &bytes[start..];
    if Some(body.len()) != n.checked_mul(width) {
        return Err(err(
            start,
            format!(
                "shape {:?} of {width}-byte values needs {} data bytes, the file has {}",
                h.shape,
                n.saturating_mul(width),
                body.len()
            ),
        ));
    }
    let mut data = Vec::with_capacity(n);
    if width == 4 {
        for c in body.chunks_exact(4) {
            let a = [c[0], c[1], c[2], c[3]];
            data.push(T::from_f32(if big {
                f32::from_be_bytes(a)
            } else {
                f32::from_le_bytes(a)
            }));
        }
    } else {
        for c in body.chunks_exact(8) {
            let a: [u8; 8] = [c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]];
            let v = if big {
                f64::from_be_bytes(a)
            } else {
                f64::from_le_bytes(a)
            };
            let Some(v) = T::from_f64(v) else {
                return Err(err(
                    hstart,
                    "float64 data read as f32 would lose precision; read it as f64".into(),
                ));
            };
            data.push(v);
        }
    }
    Ok(NpyArray {
        shape: h.shape,
        data,
    })
}

struct Header {
    descr: String,
    fortran: bool,
    shape: Vec<usize>,
}

/// Parses the header dict: `{'descr': '<f8', 'fortran_order': False, 'shape': (2, 3), }`,
/// keys in any order, single or double quotes.
fn parse_header(h: &str) -> std::result::Result<Header, String> {
    let s = h.trim();
    let inner = s
        .strip_prefix('{')
        .and_then(|s| s.strip_suffix('}'))
        .ok_or("header is not a {...} dict")?;
    let mut descr = None;
    let mut fortran = None;
    let mut shape = None;
    let mut rest = inner.trim_start();
    while !rest.is_empty() {
        let (key, after) = quoted(rest).ok_or("expected a quoted key in the header")?;
        let after = after
            .trim_start()
            .strip_prefix(':')
            .ok_or("expected ':' after a header key")?
            .trim_start();
        rest = match key {
            "descr" => {
                let (v, a) = quoted(after).ok_or("descr must be a quoted string")?;
                descr = Some(v.to_string());
                a
            }
            "fortran_order" => {
                if let Some(a) = after.strip_prefix("False") {
                    fortran = Some(false);
                    a
                } else if let Some(a) = after.strip_prefix("True") {
                    fortran = Some(true);
                    a
                } else {
                    return Err("fortran_order must be True or False".into());
                }
            }
            "shape" => {
                let a = after.strip_prefix('(').ok_or("shape must be a tuple")?;
                let close = a.find(')').ok_or("unclosed shape tuple")?;
                let dims = a[..close]
                    .split(',')
                    .map(str::trim)
                    .filter(|d| !d.is_empty())
                    .map(|d| {
                        d.strip_suffix('L')
                            .unwrap_or(d)
                            .parse::<usize>()
                            .map_err(|_| format!("bad shape entry {d:?}"))
                    })
                    .collect::<std::result::Result<Vec<_>, _>>()?;
                shape = Some(dims);
                &a[close + 1..]
            }
            k => return Err(format!("unknown header key {k:?}")),
        };
        rest = rest.trim_start();
        rest = rest.strip_prefix(',').unwrap_or(rest).trim_start();
    }
    Ok(Header {
        descr: descr.ok_or("header has no 'descr'")?,
        fortran: fortran.ok_or("header has no 'fortran_order'")?,
        shape: shape.ok_or("header has no 'shape'")?,
    })
}

/// A `'…'` or `"…"` string at the start of `s`, and what follows it.
fn quoted(s: &str) -> Option<(&str, &str)> {
    let q = s.chars().next().filter(|&c| c == '\'' || c == '"')?;
    let body = &s[1..];
    let end = body.find(q)?;
    Some((&body[..end], &body[end + 1..]))
}
