//! A compact container for a converted animation (the claim of Savoye 2014,
//! §3.5, measured): the cage trajectories in one of three [`Coding`]s plus
//! the binding's weights sparsified to the `k` largest per point,
//! renormalized to a partition of unity and quantized to 16 bits.
//!
//! Trajectory codings (C is the F × 3n matrix of cage coordinates, one row
//! per frame):
//! - [`Coding::Quantized`]: every coordinate as a 16-bit integer over the
//!   trajectories' bounding box, `q = round(65535 (x − lo) / (hi − lo))`;
//!   error ≤ (hi − lo) / 131070 per coordinate.
//! - [`Coding::Delta`]: the same integers, each frame coded as its
//!   difference to the previous one (`d_f = q_f − q_{f−1}`, `q_{−1} = 0`),
//!   zigzag-mapped and written as LEB128 variable-length integers, so the
//!   small frame-to-frame steps of a smooth animation take one byte instead
//!   of two. Lossless over the quantized integers: same error as
//!   `Quantized`.
//! - [`Coding::Pca`]: `C ≈ 1 μᵀ + U_r Σ_r V_rᵀ`, mean frame μ plus the
//!   truncated SVD of the centered matrix (Alexa & Müller 2000,
//!   *Representing animations by principal components*), coefficients
//!   `U_r Σ_r` and basis `V_r` quantized to 16 bits with one range per
//!   component. The rank is the smallest whose *decoded* RMS coordinate
//!   error is ≤ `tolerance` × the bounding-box diagonal (Eckart–Young gives
//!   the start, `√(Σ_{i>r} σ_i² / (3nF))`, then the quantized result is
//!   checked and the rank raised until it holds or is full).
//!
//! Choice of the default, from `tests/compress.rs` (141-vertex automatic
//! cage, fixed MVC weights, all vertices constrained, α = 0; k = 16
//! weights; trajectory bytes, then E_RMS after decoding with the exact
//! weights / with the decoded sparse weights):
//!
//! | coding | crane, 175 frames (E_RMS 11.007 uncoded) | horse-gallop, 48 frames (7.837) |
//! |---|---|---|
//! | raw float32 cages | 296 100 B | 81 216 B |
//! | quantized | 148 098 B, 11.007 / 12.800 | 40 656 B, 43.15 / 48.71 |
//! | delta | 91 176 B, 11.007 / 12.800 | 22 351 B, 43.15 / 48.71 |
//! | PCA 1e-5 | 145 134 B (rank 119), 11.012 / 12.804 | 18 150 B (rank 18), 51.2 / 56.0 |
//! | PCA 1e-4 | 59 082 B (rank 48), 11.487 / 13.212 | 9 528 B (rank 9), 54.2 / 58.7 |
//! | PCA 1e-3 | 20 298 B (rank 16), 32.10 / 32.75 | 4 738 B (rank 4), 59.5 / 63.4 |
//!
//! The raw float32 mesh sequences are 21 004 200 B and 4 856 256 B; the
//! weights (N·k·4 bytes: 640 128 B and 539 584 B) are most of the container
//! whatever the coding. [`Coding::DEFAULT`] is delta coding: it keeps the
//! 16-bit grid's error (none visible on crane) in 0.55–0.6 of its bytes,
//! while PCA's errors, bounded in cage space relative to the box diagonal,
//! are amplified by the fit: the unregularized (α = 0) cages are
//! ill-conditioned, far cage vertices with large weights' gradients, so a
//! cage error of 1e-4 of the diagonal is visible on the mesh. The same
//! amplification makes even the 16-bit grid cost horse-gallop's α = 0 fit
//! E_RMS 7.8 → 43: a tolerance measured on the mesh (through the weights)
//! would be the better criterion for both; it is not built yet.
//!
//! Layout (little endian, version 2): `b"CCQ2"`; `u8` coding (0 quantized,
//! 1 delta, 2 PCA); `u32` frames F, cage vertices n, points N, weights per
//! point k; `f32 × 2` weight range; `N·k × (u16 cage vertex, u16 weight)`;
//! `f64 × 6` trajectory box (lo, hi); then per coding:
//! quantized `F·n·3 × u16`; delta `u32` byte count then the varints;
//! PCA `f64` tolerance, `u32` rank r, `3n × u16` mean (over the box), and
//! per component `f32 × 4` (coefficient range, basis range), `F × u16`
//! coefficients, `3n × u16` basis; finally `u32` CRC-32 (IEEE) of every
//! byte before it. A corrupt or truncated file fails the checksum or a
//! bounds check and is an [`Error::Corrupt`] naming the byte offset.

use crate::{Error, Result};
use cagecap_cage::{SparseWeights, Weights};
use faer::Mat;

const MAGIC: &[u8; 4] = b"CCQ2";

/// How the cage trajectories are coded (see the module docs for the
/// equations and the measured sizes).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Coding {
    /// 16 bits per coordinate over the trajectories' bounding box.
    Quantized,
    /// 16-bit quantization, frame-to-frame differences as zigzag LEB128
    /// varints (same error as `Quantized`, fewer bytes).
    Delta,
    /// Mean frame plus truncated SVD over time, 16-bit basis and
    /// coefficients; decoded RMS coordinate error ≤ `tolerance` × the
    /// bounding-box diagonal (or the quantization floor at full rank).
    Pca {
        /// RMS coordinate error allowed, relative to the box diagonal (> 0).
        tolerance: f64,
    },
}

impl Coding {
    /// The default coding: delta (see the module docs for why).
    pub const DEFAULT: Coding = Coding::Delta;

    /// Short name (`quantized`, `delta`, `pca`), as in reports.
    pub fn name(&self) -> &'static str {
        match self {
            Coding::Quantized => "quantized",
            Coding::Delta => "delta",
            Coding::Pca { .. } => "pca",
        }
    }
}

/// A decoded container.
#[derive(Debug, Clone)]
pub struct Decoded {
    /// Cage positions per frame.
    pub cages: Vec<Vec<[f64; 3]>>,
    /// Sparsified weights (rows sum to 1).
    pub weights: SparseWeights,
    /// The coding the trajectories were stored with.
    pub coding: Coding,
    /// PCA rank (0 for the other codings).
    pub rank: usize,
    /// Bytes taken by the trajectory section (box and coded coordinates).
    pub trajectory_bytes: usize,
}

/// Encodes `cages` (F frames of n vertices) with `coding` and `weights`
/// (N × n) keeping the `k` largest weights per point.
pub fn encode(
    cages: &[Vec<[f64; 3]>],
    weights: &Weights,
    k: usize,
    coding: Coding,
) -> Result<Vec<u8>> {
    let n = weights.cols();
    let npts = weights.rows();
    if n > u16::MAX as usize + 1 {
        return Err(Error::Invalid(format!(
            "{n} cage vertices do not fit 16-bit indices"
        )));
    }
    if k == 0 || n == 0 {
        return Err(Error::Invalid(
            "keep at least one weight per point of a non-empty cage".into(),
        ));
    }
    if let Coding::Pca { tolerance } = coding {
        if !(tolerance > 0.0 && tolerance.is_finite()) {
            return Err(Error::Invalid(format!(
                "PCA tolerance {tolerance} must be a positive number"
            )));
        }
    }
    let k = k.min(n);
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for (f, c) in cages.iter().enumerate() {
        if c.len() != n {
            return Err(Error::Invalid(format!(
                "cage frame {f} has {} vertices, weights {n}",
                c.len()
            )));
        }
        for p in c {
            for d in 0..3 {
                if !p[d].is_finite() {
                    return Err(Error::Invalid(format!(
                        "cage frame {f} has a non-finite coordinate"
                    )));
                }
                lo[d] = lo[d].min(p[d]);
                hi[d] = hi[d].max(p[d]);
            }
        }
    }
    if cages.is_empty() {
        lo = [0.0; 3];
        hi = [0.0; 3];
    }
    let frames = cages.len();
    let mut out = Vec::new();
    out.extend_from_slice(MAGIC);
    out.push(match coding {
        Coding::Quantized => 0,
        Coding::Delta => 1,
        Coding::Pca { .. } => 2,
    });
    for v in [frames, n, npts, k] {
        out.extend_from_slice(&(v as u32).to_le_bytes());
    }
    encode_weights(weights, k, &mut out)?;
    for v in lo.iter().chain(&hi) {
        out.extend_from_slice(&v.to_le_bytes());
    }
    let quantized = || -> Vec<u16> {
        cages
            .iter()
            .flatten()
            .flat_map(|p| [0, 1, 2].map(|d| quantize(p[d], lo[d], hi[d])))
            .collect()
    };
    match coding {
        Coding::Quantized => {
            for q in quantized() {
                out.extend_from_slice(&q.to_le_bytes());
            }
        }
        Coding::Delta => {
            let q = quantized();
            let mut bytes = Vec::with_capacity(q.len());
            let width = 3 * n;
            for (i, &v) in q.iter().enumerate() {
                let prev = if i >= width { q[i - width] } else { 0 };
                let d = v as i32 - prev as i32;
                let mut z = ((d << 1) ^ (d >> 31)) as u32;
                loop {
                    let byte = (z & 0x7f) as u8;
                    z >>= 7;
                    if z == 0 {
                        bytes.push(byte);
                        break;
                    }
                    bytes.push(byte | 0x80);
                }
            }
            out.extend_from_slice(&(bytes.len() as u32).to_le_bytes());
            out.extend_from_slice(&bytes);
        }
        Coding::Pca { tolerance } => {
            out.extend_from_slice(&tolerance.to_le_bytes());
            out.extend_from_slice(&encode_pca(cages, n, lo, hi, tolerance)?);
        }
    }
    let crc = crc32(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    Ok(out)
}

/// Sparsifies to the k largest |w| per point, renormalized, and writes the
/// weight range and the (index, quantized weight) pairs.
fn encode_weights(weights: &Weights, k: usize, out: &mut Vec<u8>) -> Result<()> {
    let (npts, n) = (weights.rows(), weights.cols());
    let dense = weights.to_dense();
    let mut kept: Vec<(u16, f64)> = Vec::with_capacity(npts * k);
    let mut idx: Vec<usize> = Vec::with_capacity(n);
    for i in 0..npts {
        let row = dense.row(i);
        idx.clear();
        idx.extend(0..n);
        idx.sort_by(|&a, &b| row[b].abs().total_cmp(&row[a].abs()).then(a.cmp(&b)));
        idx.truncate(k);
        idx.sort_unstable();
        let s: f64 = idx.iter().map(|&j| row[j]).sum();
        if !(s.abs() > 1e-12) {
            return Err(Error::Invalid(format!(
                "point {i}: its {k} largest weights sum to {s}; keep more"
            )));
        }
        kept.extend(idx.iter().map(|&j| (j as u16, row[j] / s)));
    }
    let wlo = kept
        .iter()
        .map(|e| e.1)
        .fold(f64::INFINITY, f64::min)
        .min(0.0) as f32;
    let whi = kept
        .iter()
        .map(|e| e.1)
        .fold(f64::NEG_INFINITY, f64::max)
        .max(1.0) as f32;
    out.extend_from_slice(&wlo.to_le_bytes());
    out.extend_from_slice(&whi.to_le_bytes());
    for (j, w) in kept {
        out.extend_from_slice(&j.to_le_bytes());
        out.extend_from_slice(&quantize(w, wlo as f64, whi as f64).to_le_bytes());
    }
    Ok(())
}

/// The PCA section after the tolerance: rank, mean, components. The rank
/// grows from the Eckart–Young estimate until the decoded error meets the
/// tolerance.
fn encode_pca(
    cages: &[Vec<[f64; 3]>],
    n: usize,
    lo: [f64; 3],
    hi: [f64; 3],
    tolerance: f64,
) -> Result<Vec<u8>> {
    let (frames, width) = (cages.len(), 3 * n);
    let diag = (0..3).map(|d| (hi[d] - lo[d]).powi(2)).sum::<f64>().sqrt();
    let target = tolerance * diag;
    let x = |f: usize, j: usize| cages[f][j / 3][j % 3];
    let mean_q: Vec<u16> = (0..width)
        .map(|j| {
            let m = (0..frames).map(|f| x(f, j)).sum::<f64>() / frames.max(1) as f64;
            quantize(m, lo[j % 3], hi[j % 3])
        })
        .collect();
    let mean: Vec<f64> = (0..width)
        .map(|j| dequantize(mean_q[j], lo[j % 3], hi[j % 3]))
        .collect();
    // Centered about the quantized mean, so its quantization error is
    // carried by the components.
    let centered = Mat::<f64>::from_fn(frames, width, |f, j| x(f, j) - mean[j]);
    let max_rank = frames.min(width);
    let (u, s, v) = if max_rank == 0 {
        (Mat::zeros(frames, 0), Vec::new(), Mat::zeros(width, 0))
    } else {
        let svd = centered
            .thin_svd()
            .map_err(|e| Error::Invalid(format!("SVD of the cage trajectories failed: {e:?}")))?;
        let s: Vec<f64> = (0..max_rank).map(|i| svd.S().column_vector()[i]).collect();
        (svd.U().to_owned(), s, svd.V().to_owned())
    };
    let count = (frames * width).max(1) as f64;
    let mut tail: f64 = s.iter().map(|v| v * v).sum();
    let mut rank = 0;
    while rank < max_rank && (tail / count).sqrt() > target {
        tail -= s[rank] * s[rank];
        rank += 1;
    }
    loop {
        // Quantize rank components and measure the decoded error.
        let mut section = Vec::new();
        section.extend_from_slice(&(rank as u32).to_le_bytes());
        for q in &mean_q {
            section.extend_from_slice(&q.to_le_bytes());
        }
        let mut approx = vec![0.0; frames * width];
        for r in 0..rank {
            let coef: Vec<f64> = (0..frames).map(|f| u[(f, r)] * s[r]).collect();
            let basis: Vec<f64> = (0..width).map(|j| v[(j, r)]).collect();
            let (clo, chi) = range(&coef);
            let (blo, bhi) = range(&basis);
            for b in [clo, chi, blo, bhi] {
                section.extend_from_slice(&b.to_le_bytes());
            }
            let (clo, chi, blo, bhi) = (clo as f64, chi as f64, blo as f64, bhi as f64);
            let cq: Vec<f64> = coef
                .iter()
                .map(|&c| {
                    let q = quantize(c, clo, chi);
                    section.extend_from_slice(&q.to_le_bytes());
                    dequantize(q, clo, chi)
                })
                .collect();
            let bq: Vec<f64> = basis
                .iter()
                .map(|&b| {
                    let q = quantize(b, blo, bhi);
                    section.extend_from_slice(&q.to_le_bytes());
                    dequantize(q, blo, bhi)
                })
                .collect();
            for (f, c) in cq.iter().enumerate() {
                for (a, b) in approx[f * width..(f + 1) * width].iter_mut().zip(&bq) {
                    *a += c * b;
                }
            }
        }
        let err: f64 = (0..frames * width)
            .map(|i| (centered[(i / width, i % width)] - approx[i]).powi(2))
            .sum::<f64>();
        if (err / count).sqrt() <= target || rank >= max_rank {
            return Ok(section);
        }
        rank += 1;
    }
}

/// The f32 range of `values`, widened so that its ends contain them.
fn range(values: &[f64]) -> (f32, f32) {
    let lo = values.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if lo > hi {
        return (0.0, 0.0);
    }
    let (mut l, mut h) = (lo as f32, hi as f32);
    if l as f64 > lo {
        l = l.next_down();
    }
    if (h as f64) < hi {
        h = h.next_up();
    }
    (l, h)
}

fn quantize(v: f64, lo: f64, hi: f64) -> u16 {
    if hi > lo {
        (((v - lo) / (hi - lo)) * 65535.0)
            .round()
            .clamp(0.0, 65535.0) as u16
    } else {
        0
    }
}

fn dequantize(q: u16, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * q as f64 / 65535.0
}

/// CRC-32 (IEEE 802.3, reflected polynomial 0xEDB88320).
fn crc32(bytes: &[u8]) -> u32 {
    const TABLE: [u32; 256] = {
        let mut t = [0u32; 256];
        let mut i = 0;
        while i < 256 {
            let mut c = i as u32;
            let mut b = 0;
            while b < 8 {
                c = if c & 1 != 0 {
                    0xEDB8_8320 ^ (c >> 1)
                } else {
                    c >> 1
                };
                b += 1;
            }
            t[i] = c;
            i += 1;
        }
        t
    };
    let mut c = !0u32;
    for &b in bytes {
        c = TABLE[((c ^ b as u32) & 0xff) as usize] ^ (c >> 8);
    }
    !c
}

/// Bounds-checked little-endian reader; running past the end is
/// [`Error::Corrupt`] at the offset.
struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl Reader<'_> {
    fn take(&mut self, len: usize, what: &str) -> Result<&[u8]> {
        if self.bytes.len() - self.at < len {
            return Err(corrupt(self.at, &format!("truncated {what}")));
        }
        let s = &self.bytes[self.at..self.at + len];
        self.at += len;
        Ok(s)
    }
    fn u16(&mut self, what: &str) -> Result<u16> {
        Ok(u16::from_le_bytes(self.take(2, what)?.try_into().unwrap()))
    }
    fn u32(&mut self, what: &str) -> Result<usize> {
        Ok(u32::from_le_bytes(self.take(4, what)?.try_into().unwrap()) as usize)
    }
    fn f32(&mut self, what: &str) -> Result<f64> {
        let v = f32::from_le_bytes(self.take(4, what)?.try_into().unwrap()) as f64;
        self.finite(v, what)
    }
    fn f64(&mut self, what: &str) -> Result<f64> {
        let v = f64::from_le_bytes(self.take(8, what)?.try_into().unwrap());
        self.finite(v, what)
    }
    fn finite(&self, v: f64, what: &str) -> Result<f64> {
        if v.is_finite() {
            Ok(v)
        } else {
            Err(corrupt(self.at, &format!("non-finite {what}")))
        }
    }
    /// Errors unless `count` items of `size` bytes fit in what is left.
    fn expect(&self, count: usize, size: usize, what: &str) -> Result<()> {
        if (count as u128) * (size as u128) > (self.bytes.len() - self.at) as u128 {
            Err(corrupt(self.at, &format!("{what} run past the end")))
        } else {
            Ok(())
        }
    }
}

fn corrupt(offset: usize, message: &str) -> Error {
    Error::Corrupt {
        offset,
        message: message.to_string(),
    }
}

/// Decodes a container written by [`encode`]; a bad magic, version,
/// checksum or size is [`Error::Corrupt`] with the byte offset.
pub fn decode(bytes: &[u8]) -> Result<Decoded> {
    if bytes.len() < 4 {
        return Err(corrupt(bytes.len(), "truncated magic"));
    }
    if &bytes[..3] != b"CCQ" {
        return Err(corrupt(0, "not a cagecap compressed animation (bad magic)"));
    }
    if bytes[3] != MAGIC[3] {
        return Err(corrupt(
            3,
            &format!(
                "container version '{}' is not supported (this build reads version 2)",
                bytes[3] as char
            ),
        ));
    }
    if bytes.len() < 4 + 1 + 16 + 8 + 48 + 4 {
        return Err(corrupt(bytes.len(), "truncated header"));
    }
    let body_len = bytes.len() - 4;
    let stored = u32::from_le_bytes(bytes[body_len..].try_into().unwrap());
    if crc32(&bytes[..body_len]) != stored {
        return Err(corrupt(
            body_len,
            "checksum mismatch (the file is corrupt or truncated)",
        ));
    }
    let mut r = Reader {
        bytes: &bytes[..body_len],
        at: 4,
    };
    let coding_byte = r.take(1, "coding")?[0];
    if coding_byte > 2 {
        return Err(corrupt(4, &format!("unknown coding {coding_byte}")));
    }
    let frames = r.u32("frame count")?;
    let n = r.u32("cage vertex count")?;
    let npts = r.u32("point count")?;
    let k = r.u32("weights per point")?;
    if k == 0 || k > n {
        return Err(corrupt(r.at - 4, "weights per point out of range"));
    }
    let (wlo, whi) = (r.f32("weight range")?, r.f32("weight range")?);
    r.expect(npts, k * 4, "weights")?;
    let mut row_start = Vec::with_capacity(npts + 1);
    let mut col_index = Vec::with_capacity(npts * k);
    let mut values = Vec::with_capacity(npts * k);
    row_start.push(0);
    let weights_at = r.at;
    for _ in 0..npts {
        let start = values.len();
        for _ in 0..k {
            let at = r.at;
            let j = r.u16("weights")? as usize;
            if j >= n {
                return Err(corrupt(at, "cage vertex index out of range"));
            }
            col_index.push(j as u32);
            values.push(dequantize(r.u16("weights")?, wlo, whi));
        }
        // Quantization moves the sum off 1 by ~1e-5; restore the partition of unity.
        let s: f64 = values[start..].iter().sum();
        if s.abs() > 1e-9 {
            for v in &mut values[start..] {
                *v /= s;
            }
        }
        row_start.push(values.len());
    }
    let weights = SparseWeights {
        rows: npts,
        cols: n,
        row_start,
        col_index,
        values,
    };
    weights
        .check()
        .map_err(|e| corrupt(weights_at, &e.to_string()))?;

    let trajectory_at = r.at;
    let mut lo = [0.0; 3];
    let mut hi = [0.0; 3];
    for v in lo.iter_mut().chain(hi.iter_mut()) {
        *v = r.f64("trajectory box")?;
    }
    let width = 3 * n;
    let values = frames as u128 * width as u128;
    let (coding, rank, flat): (Coding, usize, Vec<f64>) = match coding_byte {
        0 => {
            r.expect(frames, width * 2, "coordinates")?;
            let mut flat = Vec::with_capacity(frames * width);
            for i in 0..frames * width {
                flat.push(dequantize(r.u16("coordinates")?, lo[i % 3], hi[i % 3]));
            }
            (Coding::Quantized, 0, flat)
        }
        1 => {
            let len = r.u32("delta byte count")?;
            let start = r.at;
            let stream = r.take(len, "delta stream")?;
            if values > len as u128 {
                return Err(corrupt(start, "delta stream shorter than the frames"));
            }
            let mut q: Vec<u16> = Vec::with_capacity(frames * width);
            let mut pos = 0;
            for i in 0..frames * width {
                let mut z: u32 = 0;
                let mut shift = 0;
                loop {
                    let Some(&b) = stream.get(pos) else {
                        return Err(corrupt(start + pos, "truncated delta stream"));
                    };
                    pos += 1;
                    if shift > 14 {
                        return Err(corrupt(start + pos - 1, "delta varint too long"));
                    }
                    z |= ((b & 0x7f) as u32) << shift;
                    shift += 7;
                    if b & 0x80 == 0 {
                        break;
                    }
                }
                let d = (z >> 1) as i32 ^ -((z & 1) as i32);
                let prev = if i >= width { q[i - width] as i32 } else { 0 };
                let v = prev + d;
                if !(0..=65535).contains(&v) {
                    return Err(corrupt(start + pos - 1, "delta leaves the 16-bit range"));
                }
                q.push(v as u16);
            }
            if pos != len {
                return Err(corrupt(start + pos, "bytes left after the delta stream"));
            }
            let flat = q
                .iter()
                .enumerate()
                .map(|(i, &v)| dequantize(v, lo[i % 3], hi[i % 3]))
                .collect();
            (Coding::Delta, 0, flat)
        }
        _ => {
            let tolerance = r.f64("PCA tolerance")?;
            let rank = r.u32("PCA rank")?;
            if rank > frames.min(width) {
                return Err(corrupt(r.at - 4, "PCA rank above min(frames, 3n)"));
            }
            r.expect(width, 2, "PCA mean")?;
            let mut flat = Vec::with_capacity(frames * width);
            let mut mean = Vec::with_capacity(width);
            for j in 0..width {
                mean.push(dequantize(r.u16("PCA mean")?, lo[j % 3], hi[j % 3]));
            }
            for _ in 0..frames {
                flat.extend_from_slice(&mean);
            }
            r.expect(rank, 16 + 2 * (frames + width), "PCA components")?;
            let mut coef = vec![0.0; frames];
            let mut basis = vec![0.0; width];
            for _ in 0..rank {
                let (clo, chi) = (r.f32("PCA range")?, r.f32("PCA range")?);
                let (blo, bhi) = (r.f32("PCA range")?, r.f32("PCA range")?);
                for c in coef.iter_mut() {
                    *c = dequantize(r.u16("PCA coefficients")?, clo, chi);
                }
                for b in basis.iter_mut() {
                    *b = dequantize(r.u16("PCA basis")?, blo, bhi);
                }
                for (f, c) in coef.iter().enumerate() {
                    for (a, b) in flat[f * width..(f + 1) * width].iter_mut().zip(&basis) {
                        *a += c * b;
                    }
                }
            }
            (Coding::Pca { tolerance }, rank, flat)
        }
    };
    if r.at != body_len {
        return Err(corrupt(r.at, "bytes left after the trajectories"));
    }
    // n ≥ k ≥ 1 here, so every frame is one full chunk.
    let cages = flat
        .chunks_exact(width)
        .map(|row| row.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect())
        .collect::<Vec<Vec<[f64; 3]>>>();
    Ok(Decoded {
        cages,
        weights,
        coding,
        rank,
        trajectory_bytes: body_len - trajectory_at,
    })
}

#[cfg(test)]
mod tests {
    use super::crc32;

    #[test]
    fn crc32_matches_the_standard_check_value() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
    }
}
