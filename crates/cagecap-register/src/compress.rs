//! A compact container for a converted animation (the claim of Savoye 2014,
//! §3.5, measured): cage trajectories quantized to 16 bits per coordinate
//! over their bounding box, plus the binding's weights sparsified to the
//! `k` largest per point, renormalized to a partition of unity and
//! quantized to 16 bits.
//!
//! Layout (little endian): `b"CCQ1"`, `u32` frames F, cage vertices n,
//! points N, weights per point k; `f64 × 6` trajectory box (lo, hi); `f32 × 2`
//! weight range (lo, hi); `F·n·3 × u16` coordinates; `N·k × (u16 cage
//! vertex, u16 weight)`.

use crate::{Error, Result};
use cagecap_cage::{SparseWeights, Weights};

const MAGIC: &[u8; 4] = b"CCQ1";
const HEADER: usize = 4 + 4 * 4 + 6 * 8 + 2 * 4;

/// A decoded container.
#[derive(Debug, Clone)]
pub struct Decoded {
    /// Cage positions per frame.
    pub cages: Vec<Vec<[f64; 3]>>,
    /// Sparsified weights (rows sum to 1).
    pub weights: SparseWeights,
}

/// Encodes `cages` (F frames of n vertices) and `weights` (N × n) keeping
/// the `k` largest weights per point.
pub fn encode(cages: &[Vec<[f64; 3]>], weights: &Weights, k: usize) -> Result<Vec<u8>> {
    let n = weights.cols();
    let npts = weights.rows();
    if n > u16::MAX as usize + 1 {
        return Err(Error::Invalid(format!(
            "{n} cage vertices do not fit 16-bit indices"
        )));
    }
    if k == 0 {
        return Err(Error::Invalid("keep at least one weight per point".into()));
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
    // Sparsify: k largest |w| per point, renormalized.
    let dense = weights.to_dense();
    let mut kept: Vec<(u16, f64)> = Vec::with_capacity(npts * k);
    for i in 0..npts {
        let row = dense.row(i);
        let mut idx: Vec<usize> = (0..n).collect();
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
    let mut out = Vec::with_capacity(HEADER + cages.len() * n * 6 + npts * k * 4);
    out.extend_from_slice(MAGIC);
    for v in [cages.len(), n, npts, k] {
        out.extend_from_slice(&(v as u32).to_le_bytes());
    }
    for v in lo.iter().chain(&hi) {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(&wlo.to_le_bytes());
    out.extend_from_slice(&whi.to_le_bytes());
    for c in cages {
        for p in c {
            for d in 0..3 {
                out.extend_from_slice(&quantize(p[d], lo[d], hi[d]).to_le_bytes());
            }
        }
    }
    for (j, w) in kept {
        out.extend_from_slice(&j.to_le_bytes());
        out.extend_from_slice(&quantize(w, wlo as f64, whi as f64).to_le_bytes());
    }
    Ok(out)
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

/// Decodes a container written by [`encode`]; malformed input is
/// [`Error::Corrupt`] with the byte offset.
pub fn decode(bytes: &[u8]) -> Result<Decoded> {
    let corrupt = |offset: usize, message: &str| Error::Corrupt {
        offset,
        message: message.to_string(),
    };
    if bytes.len() < HEADER {
        return Err(corrupt(bytes.len(), "truncated header"));
    }
    if &bytes[..4] != MAGIC {
        return Err(corrupt(0, "not a cagecap compressed animation (bad magic)"));
    }
    let u32_at = |o: usize| u32::from_le_bytes(bytes[o..o + 4].try_into().unwrap()) as usize;
    let f64_at = |o: usize| f64::from_le_bytes(bytes[o..o + 8].try_into().unwrap());
    let f32_at = |o: usize| f32::from_le_bytes(bytes[o..o + 4].try_into().unwrap()) as f64;
    let u16_at = |o: usize| u16::from_le_bytes(bytes[o..o + 2].try_into().unwrap());
    let (frames, n, npts, k) = (u32_at(4), u32_at(8), u32_at(12), u32_at(16));
    if k == 0 || k > n {
        return Err(corrupt(16, "weights per point out of range"));
    }
    let mut lo = [0.0; 3];
    let mut hi = [0.0; 3];
    for d in 0..3 {
        lo[d] = f64_at(20 + 8 * d);
        hi[d] = f64_at(44 + 8 * d);
    }
    let (wlo, whi) = (f32_at(68), f32_at(72));
    if lo.iter().chain(&hi).any(|v| !v.is_finite()) || !(wlo.is_finite() && whi.is_finite()) {
        return Err(corrupt(20, "non-finite ranges"));
    }
    let need =
        (frames as u128) * (n as u128) * 6 + (npts as u128) * (k as u128) * 4 + HEADER as u128;
    if need != bytes.len() as u128 {
        return Err(corrupt(
            bytes.len().min(need.min(usize::MAX as u128) as usize),
            "size does not match the header",
        ));
    }
    let mut o = HEADER;
    let mut cages = Vec::with_capacity(frames);
    for _ in 0..frames {
        let mut c = Vec::with_capacity(n);
        for _ in 0..n {
            let mut p = [0.0; 3];
            for d in 0..3 {
                p[d] = dequantize(u16_at(o), lo[d], hi[d]);
                o += 2;
            }
            c.push(p);
        }
        cages.push(c);
    }
    let mut row_start = Vec::with_capacity(npts + 1);
    let mut col_index = Vec::with_capacity(npts * k);
    let mut values = Vec::with_capacity(npts * k);
    row_start.push(0);
    for _ in 0..npts {
        let start = values.len();
        for _ in 0..k {
            let j = u16_at(o) as usize;
            if j >= n {
                return Err(corrupt(o, "cage vertex index out of range"));
            }
            col_index.push(j as u32);
            values.push(dequantize(u16_at(o + 2), wlo, whi));
            o += 4;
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
        .map_err(|e| corrupt(HEADER + frames * n * 6, &e.to_string()))?;
    Ok(Decoded { cages, weights })
}
