//! [`Binding`]: a template bound to a rest cage by a weight matrix, and its
//! versioned, checksummed binary file.
//!
//! File layout (little-endian), version 1:
//!
//! | bytes | content |
//! |---|---|
//! | 8 | magic `CAGECAPB` |
//! | 4 | version `u32` (= 1) |
//! | 8 | payload length `u64` |
//! | 8 | FNV-1a 64 checksum of the payload |
//! | … | payload |
//!
//! Payload: kind `u8` (0 mean value, 1 harmonic, 2 biharmonic, 3 Green,
//! 4 bounded biharmonic), grid `u32`, sparsify `u32` (0 = dense); the rest cage
//! and the template as (`u64` vertex count, `u64` face count, `f64`
//! positions, `u32` triangles); the weights as tag `u8` (0 dense, 1 CSR),
//! `u64` rows, `u64` cols, then dense `f64` values or (`u64` nnz, `u64` row
//! offsets, `u32` columns, `f64` values); then `u8` (1 when Green face
//! weights follow as `u64` rows, `u64` cols, `f64` values). A wrong magic,
//! another version, a short file, a checksum mismatch or inconsistent
//! contents is an [`Error::BindingFile`] naming the file and the byte.

use crate::cage::Cage;
use crate::deform::deform;
use crate::green::{GreenCoordinates, green_deform};
use crate::weights::{DenseWeights, SparseWeights, Weights};
use crate::{Error, Result};
use cagecap_geom::TriMesh;
use std::path::Path;

const MAGIC: &[u8; 8] = b"CAGECAPB";
const VERSION: u32 = 1;
const HEADER: usize = 8 + 4 + 8 + 8;

/// Which generalized barycentric coordinates a binding holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CoordinateKind {
    /// Mean value coordinates (Ju et al. 2005).
    MeanValue,
    /// Harmonic coordinates (Joshi et al. 2007).
    Harmonic,
    /// Biharmonic coordinates (Savoye 2014 §4.3.4).
    Biharmonic,
    /// Bounded biharmonic weights (Jacobson et al. 2011), file code 4.
    BoundedBiharmonic,
    /// Green coordinates (Lipman et al. 2008): vertex and face weights.
    Green,
}

impl CoordinateKind {
    fn code(self) -> u8 {
        match self {
            CoordinateKind::MeanValue => 0,
            CoordinateKind::Harmonic => 1,
            CoordinateKind::Biharmonic => 2,
            CoordinateKind::Green => 3,
            CoordinateKind::BoundedBiharmonic => 4,
        }
    }
    fn from_code(c: u8) -> Option<Self> {
        Some(match c {
            0 => CoordinateKind::MeanValue,
            1 => CoordinateKind::Harmonic,
            2 => CoordinateKind::Biharmonic,
            3 => CoordinateKind::Green,
            4 => CoordinateKind::BoundedBiharmonic,
            _ => return None,
        })
    }
    /// The CLI name: `mvc`, `harmonic`, `biharmonic`, `bbw`, `green`.
    pub fn name(self) -> &'static str {
        match self {
            CoordinateKind::MeanValue => "mvc",
            CoordinateKind::Harmonic => "harmonic",
            CoordinateKind::Biharmonic => "biharmonic",
            CoordinateKind::Green => "green",
            CoordinateKind::BoundedBiharmonic => "bbw",
        }
    }
}

/// A template mesh bound to its rest cage: `template_i = Σ_j W_ij rest_j`
/// (up to the coordinates' precision), so any deformed copy of the cage
/// deforms the template by `v = W c` (Savoye 2014 §2.2).
#[derive(Debug, Clone, PartialEq)]
pub struct Binding {
    /// The rest cage.
    pub rest_cage: Cage,
    /// The template mesh in its rest pose.
    pub template: TriMesh,
    /// One row per template vertex, one column per cage vertex. For Green
    /// coordinates these are the vertex weights φ.
    pub weights: Weights,
    /// Green face weights ψ (one column per cage face), Green bindings only.
    pub face_weights: Option<DenseWeights>,
    /// The coordinates' kind.
    pub kind: CoordinateKind,
    /// Grid nodes along the longest axis for grid-based coordinates, else 0.
    pub grid: u32,
    /// Weights kept per vertex after sparsification, 0 when dense.
    pub sparsify: u32,
}

impl Binding {
    /// Checks that the parts fit together (sizes, CSR invariants).
    pub fn check(&self) -> Result<()> {
        let n = self.template.vertex_count();
        let m = self.rest_cage.vertex_count();
        if self.weights.rows() != n || self.weights.cols() != m {
            return Err(Error::Invalid(format!(
                "binding: weights are {}×{} but the template has {n} vertices and the cage {m}",
                self.weights.rows(),
                self.weights.cols()
            )));
        }
        if let Weights::Sparse(s) = &self.weights {
            s.check()?;
        }
        if let Weights::Dense(d) = &self.weights
            && d.values.len() != d.rows * d.cols
        {
            return Err(Error::Invalid(
                "binding: dense weight array has the wrong length".into(),
            ));
        }
        match (&self.face_weights, self.kind) {
            (Some(f), CoordinateKind::Green) => {
                if f.rows != n
                    || f.cols != self.rest_cage.face_count()
                    || f.values.len() != n * f.cols
                {
                    return Err(Error::Invalid(
                        "binding: Green face weights have the wrong size".into(),
                    ));
                }
            }
            (None, CoordinateKind::Green) => {
                return Err(Error::Invalid(
                    "binding: Green coordinates need face weights".into(),
                ));
            }
            (Some(_), _) => {
                return Err(Error::Invalid(
                    "binding: face weights only belong to Green coordinates".into(),
                ));
            }
            (None, _) => {}
        }
        Ok(())
    }

    /// Deforms the template with a deformed copy of the rest cage (same
    /// vertex count and order) into `out`: `v = W c`, or for Green
    /// coordinates `v = Σ φ_j c_j + Σ ψ_f s_f n_f` (see [`green_deform`]).
    pub fn deform(&self, cage: &[[f64; 3]], out: &mut [[f64; 3]]) -> Result<()> {
        match (&self.face_weights, self.kind) {
            (Some(psi), CoordinateKind::Green) => {
                let Weights::Dense(phi) = &self.weights else {
                    return Err(Error::Invalid("Green bindings hold dense weights".into()));
                };
                let g = GreenCoordinates {
                    vertex: phi.clone(),
                    face: psi.clone(),
                };
                green_deform(&g, &self.rest_cage, cage, out)
            }
            _ => deform(&self.weights, cage, out),
        }
    }

    /// Writes the binding file (all at once or not at all).
    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        self.check()?;
        let bytes = self.to_bytes();
        cagecap_geom::io::write_atomic(path.as_ref(), |w| w.write_all(&bytes))?;
        Ok(())
    }

    /// Reads and verifies a binding file.
    pub fn load(path: impl AsRef<Path>) -> Result<Binding> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Binding::from_bytes(&bytes).map_err(|(offset, message)| Error::BindingFile {
            path: path.to_path_buf(),
            offset,
            message,
        })
    }

    /// The file's bytes (header and payload).
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut p = Vec::new();
        p.push(self.kind.code());
        p.extend_from_slice(&self.grid.to_le_bytes());
        p.extend_from_slice(&self.sparsify.to_le_bytes());
        put_mesh(&mut p, self.rest_cage.mesh());
        put_mesh(&mut p, &self.template);
        match &self.weights {
            Weights::Dense(d) => {
                p.push(0);
                put_dense(&mut p, d);
            }
            Weights::Sparse(s) => {
                p.push(1);
                put_u64(&mut p, s.rows as u64);
                put_u64(&mut p, s.cols as u64);
                put_u64(&mut p, s.values.len() as u64);
                for &o in &s.row_start {
                    put_u64(&mut p, o as u64);
                }
                for &c in &s.col_index {
                    p.extend_from_slice(&c.to_le_bytes());
                }
                for &v in &s.values {
                    p.extend_from_slice(&v.to_le_bytes());
                }
            }
        }
        match &self.face_weights {
            Some(f) => {
                p.push(1);
                put_dense(&mut p, f);
            }
            None => p.push(0),
        }
        let mut out = Vec::with_capacity(HEADER + p.len());
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&VERSION.to_le_bytes());
        out.extend_from_slice(&(p.len() as u64).to_le_bytes());
        out.extend_from_slice(&fnv1a64(&p).to_le_bytes());
        out.extend_from_slice(&p);
        out
    }

    /// Parses and verifies a binding file's bytes; errors carry the byte
    /// offset and the problem.
    pub fn from_bytes(bytes: &[u8]) -> std::result::Result<Binding, (u64, String)> {
        if bytes.len() < HEADER {
            return Err((
                bytes.len() as u64,
                format!("truncated header ({} bytes)", bytes.len()),
            ));
        }
        if &bytes[..8] != MAGIC {
            return Err((0, "not a cagecap binding file (bad magic)".into()));
        }
        let version = u32::from_le_bytes(bytes[8..12].try_into().unwrap());
        if version != VERSION {
            return Err((
                8,
                format!("binding file version {version}, this build reads {VERSION}"),
            ));
        }
        let len = u64::from_le_bytes(bytes[12..20].try_into().unwrap());
        let sum = u64::from_le_bytes(bytes[20..28].try_into().unwrap());
        let payload = &bytes[HEADER..];
        if (payload.len() as u64) < len {
            return Err((
                bytes.len() as u64,
                format!("truncated: payload has {} of {len} bytes", payload.len()),
            ));
        }
        if payload.len() as u64 > len {
            return Err((
                HEADER as u64 + len,
                "trailing bytes after the payload".into(),
            ));
        }
        if fnv1a64(payload) != sum {
            return Err((20, "checksum mismatch: the file is corrupt".into()));
        }
        let mut r = Reader { b: payload, at: 0 };
        let bad = |r: &Reader, m: String| (HEADER as u64 + r.at as u64, m);
        let kind_code = r.u8()?;
        let kind = CoordinateKind::from_code(kind_code)
            .ok_or_else(|| bad(&r, format!("unknown coordinate kind {kind_code}")))?;
        let grid = r.u32()?;
        let sparsify = r.u32()?;
        let cage_mesh = r.mesh()?;
        let at = r.at;
        let (rest_cage, _) =
            Cage::new(cage_mesh).map_err(|e| (HEADER as u64 + at as u64, e.to_string()))?;
        let template = r.mesh()?;
        let tag = r.u8()?;
        let weights = match tag {
            0 => Weights::Dense(r.dense()?),
            1 => {
                let rows = r.len()?;
                let cols = r.len()?;
                let nnz = r.len()?;
                r.need(
                    rows.saturating_add(1)
                        .saturating_mul(8)
                        .saturating_add(nnz.saturating_mul(12)),
                )?;
                let row_start = (0..=rows)
                    .map(|_| r.u64().map(|v| v as usize))
                    .collect::<std::result::Result<Vec<_>, _>>()?;
                let col_index = (0..nnz)
                    .map(|_| r.u32())
                    .collect::<std::result::Result<Vec<_>, _>>()?;
                let values = (0..nnz)
                    .map(|_| r.f64())
                    .collect::<std::result::Result<Vec<_>, _>>()?;
                Weights::Sparse(SparseWeights {
                    rows,
                    cols,
                    row_start,
                    col_index,
                    values,
                })
            }
            t => return Err(bad(&r, format!("unknown weight storage tag {t}"))),
        };
        let face_weights = match r.u8()? {
            0 => None,
            1 => Some(r.dense()?),
            t => return Err(bad(&r, format!("unknown face-weight tag {t}"))),
        };
        if r.at != r.b.len() {
            return Err(bad(&r, "unread bytes at the end of the payload".into()));
        }
        let b = Binding {
            rest_cage,
            template,
            weights,
            face_weights,
            kind,
            grid,
            sparsify,
        };
        b.check().map_err(|e| (HEADER as u64, e.to_string()))?;
        Ok(b)
    }
}

fn put_u64(p: &mut Vec<u8>, v: u64) {
    p.extend_from_slice(&v.to_le_bytes());
}

fn put_mesh(p: &mut Vec<u8>, m: &TriMesh) {
    put_u64(p, m.vertex_count() as u64);
    put_u64(p, m.face_count() as u64);
    for v in m.positions() {
        for c in v {
            p.extend_from_slice(&c.to_le_bytes());
        }
    }
    for t in m.triangles() {
        for i in t {
            p.extend_from_slice(&i.to_le_bytes());
        }
    }
}

fn put_dense(p: &mut Vec<u8>, d: &DenseWeights) {
    put_u64(p, d.rows as u64);
    put_u64(p, d.cols as u64);
    for v in &d.values {
        p.extend_from_slice(&v.to_le_bytes());
    }
}

/// FNV-1a, 64 bits (Fowler, Noll, Vo): detects truncation-free corruption
/// such as flipped bits or overwritten blocks.
fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

struct Reader<'a> {
    b: &'a [u8],
    at: usize,
}

type ReadResult<T> = std::result::Result<T, (u64, String)>;

impl Reader<'_> {
    fn need(&self, n: usize) -> ReadResult<()> {
        if self.b.len() - self.at < n {
            return Err((
                (HEADER + self.at) as u64,
                format!("needs {n} more bytes, {} left", self.b.len() - self.at),
            ));
        }
        Ok(())
    }
    fn take<const N: usize>(&mut self) -> ReadResult<[u8; N]> {
        self.need(N)?;
        let a = self.b[self.at..self.at + N].try_into().unwrap();
        self.at += N;
        Ok(a)
    }
    fn u8(&mut self) -> ReadResult<u8> {
        Ok(self.take::<1>()?[0])
    }
    fn u32(&mut self) -> ReadResult<u32> {
        Ok(u32::from_le_bytes(self.take()?))
    }
    fn u64(&mut self) -> ReadResult<u64> {
        Ok(u64::from_le_bytes(self.take()?))
    }
    fn f64(&mut self) -> ReadResult<f64> {
        Ok(f64::from_le_bytes(self.take()?))
    }
    /// A count that must fit in the remaining bytes (guards allocations).
    fn len(&mut self) -> ReadResult<usize> {
        let at = self.at;
        let v = self.u64()?;
        if v > self.b.len() as u64 {
            return Err((
                (HEADER + at) as u64,
                format!("count {v} exceeds the file size"),
            ));
        }
        Ok(v as usize)
    }
    fn mesh(&mut self) -> ReadResult<TriMesh> {
        let at = self.at;
        let nv = self.len()?;
        let nf = self.len()?;
        self.need(nv.saturating_mul(24).saturating_add(nf.saturating_mul(12)))?;
        let mut p = Vec::with_capacity(nv);
        for _ in 0..nv {
            p.push([self.f64()?, self.f64()?, self.f64()?]);
        }
        let mut f = Vec::with_capacity(nf);
        for _ in 0..nf {
            f.push([self.u32()?, self.u32()?, self.u32()?]);
        }
        TriMesh::new(p, f).map_err(|e| ((HEADER + at) as u64, e.to_string()))
    }
    fn dense(&mut self) -> ReadResult<DenseWeights> {
        let rows = self.len()?;
        let cols = self.len()?;
        let n = rows.saturating_mul(cols);
        self.need(n.saturating_mul(8))?;
        let mut values = Vec::with_capacity(n);
        for _ in 0..n {
            values.push(self.f64()?);
        }
        Ok(DenseWeights { rows, cols, values })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cage::tests::box_cage;
    use crate::mvc::mean_value_coordinates;
    use crate::weights::sparsify;

    fn sample() -> Binding {
        let (cage, _) = Cage::new(box_cage([-1.0; 3], [1.0; 3])).unwrap();
        let template = TriMesh::new(
            vec![[0.1, 0.2, 0.3], [-0.5, 0.1, 0.0], [0.0, -0.4, 0.6]],
            vec![[0, 1, 2]],
        )
        .unwrap();
        let w = mean_value_coordinates(&cage, template.positions());
        Binding {
            rest_cage: cage,
            template,
            weights: Weights::Dense(w),
            face_weights: None,
            kind: CoordinateKind::MeanValue,
            grid: 0,
            sparsify: 0,
        }
    }

    #[test]
    fn round_trip_dense_and_sparse() {
        let b = sample();
        let dir = std::env::temp_dir().join(format!("cagecap-binding-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("b.bind");
        b.save(&path).unwrap();
        assert_eq!(Binding::load(&path).unwrap(), b);
        let Weights::Dense(d) = &b.weights else {
            unreachable!()
        };
        let (s, _) = sparsify(d, b.rest_cage.positions(), 4).unwrap();
        let b2 = Binding {
            weights: Weights::Sparse(s),
            sparsify: 4,
            ..b.clone()
        };
        b2.save(&path).unwrap();
        assert_eq!(Binding::load(&path).unwrap(), b2);
        // Every kind but Green (which needs face weights) keeps its code.
        for kind in [
            CoordinateKind::Harmonic,
            CoordinateKind::Biharmonic,
            CoordinateKind::BoundedBiharmonic,
        ] {
            let b3 = Binding {
                kind,
                grid: 32,
                ..b.clone()
            };
            b3.save(&path).unwrap();
            assert_eq!(Binding::load(&path).unwrap().kind, kind);
        }
        // Deformation reproduces the template at rest.
        let mut out = vec![[0.0; 3]; 3];
        b.deform(b.rest_cage.positions(), &mut out).unwrap();
        for (o, t) in out.iter().zip(b.template.positions()) {
            for k in 0..3 {
                assert!((o[k] - t[k]).abs() < 1e-12);
            }
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn corruption_and_truncation_are_errors() {
        let bytes = sample().to_bytes();
        for cut in [0, 5, 20, 27, 28, 100, bytes.len() - 1] {
            let e = Binding::from_bytes(&bytes[..cut]).unwrap_err();
            assert!(e.1.contains("truncated"), "cut {cut}: {}", e.1);
        }
        for at in [40, 200, bytes.len() - 3] {
            let mut b = bytes.clone();
            b[at] ^= 0x10;
            let e = Binding::from_bytes(&b).unwrap_err();
            assert!(e.1.contains("checksum"), "{}", e.1);
        }
        let mut b = bytes.clone();
        b[0] = b'X';
        assert!(Binding::from_bytes(&b).unwrap_err().1.contains("magic"));
        let mut b = bytes.clone();
        b[8] = 9;
        assert!(Binding::from_bytes(&b).unwrap_err().1.contains("version"));
        let mut b = bytes;
        b.push(0);
        assert!(Binding::from_bytes(&b).unwrap_err().1.contains("trailing"));
    }

    #[test]
    fn load_names_the_file() {
        let dir = std::env::temp_dir().join(format!("cagecap-binding-bad-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("bad.bind");
        std::fs::write(&path, b"CAGECAPB\x01\x00\x00\x00").unwrap();
        let e = Binding::load(&path).unwrap_err().to_string();
        assert!(e.contains("bad.bind") && e.contains("truncated"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
