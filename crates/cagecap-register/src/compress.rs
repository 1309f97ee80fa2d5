//! A compact container for a converted animation (the claim of Savoye 2014,
//! §3.5, measured), whose error is bounded where it is seen: on the mesh.
//!
//! The container holds the weights `W̃` it decodes with ([`WeightCoding`]:
//! mean value coordinates recomputed from the stored rest cage and
//! template points, or stored weights sparsified to the `k` largest per
//! point) and the cage trajectories in one of three [`Coding`]s, quantized
//! in the *mesh metric*: a cage error δC costs what it moves the decoded
//! mesh, `‖W̃ δC‖_F`, not its size in cage space. That matters because the
//! fits are ill-conditioned: with α = 0 the cage takes large motions that
//! barely move the mesh, so a 16-bit grid over the cages' bounding box
//! took horse-gallop's E_RMS from 7.8 to 43, and keeping the 16 largest of
//! 141 weights (even with the cages re-projected onto them) to 15; the
//! same amplification makes weight errors cost as much as cage errors.
//!
//! **The metric.** With `W̃` (N × n) the decoded sparse weights, `G̃ = W̃ᵀW̃`
//! and a small ridge `ε = 10⁻⁶ · tr(G̃)/n` (so cage directions no vertex
//! sees stay determined), `G̃ + εI = L Lᵀ` (Cholesky). Each frame is coded
//! as `z_f = Lᵀ C̃_f` (n × 3), where `C̃_f = (G̃ + εI)⁻¹ (W̃ᵀ W C_f + ε C_f)`
//! is the fit cage re-projected onto the decoded weights (the cage that
//! best reproduces the fit's mesh `W C_f` with `W̃`), so `z_f = L⁻¹(W̃ᵀW C_f
//! + ε C_f)`. Then `‖W̃ δC‖² + ε ‖δC‖² = ‖δz‖²`: an error in `z` is exactly
//! a mesh error (plus a cage-space term that only makes it an upper
//! bound), and the decoder recovers `C_f = L⁻ᵀ z_f` from the weights it
//! already has (no basis is stored; every operation is in a fixed order,
//! so encoder and decoder compute the same `L` bit for bit).
//!
//! **The tolerance** `max_rms` bounds the RMS distance between the decoded
//! animation `W̃ Ĉ_f` and the encoded fit `W C_f` over all `3·N·F`
//! coordinates. The encoder measures the weights' share (`‖W C − W̃ C̃‖`,
//! which is orthogonal to range(W̃) up to the ridge), gives the rest to the
//! trajectory coding, then decodes its own output and checks the bound on
//! the meshes, tightening the step until it holds. Against the input
//! frames `A`, the triangle inequality gives `E_RMS(decoded) ≤ E_RMS(fit)
//! + 2000 · max_rms / diag`: `cagecap convert --compression-tolerance 2%`
//! sets `max_rms` so that E_RMS rises by at most 2 %.
//!
//! **Codings** of `Z` (F × 3n), all with one step Δ (uniform in the mesh
//! metric), integers written as Rice codes with one parameter per column
//! ([`crate::compress_bits`]):
//! - [`Coding::Quantized`]: `q = round(z / Δ)` per frame, minus the
//!   column's minimum.
//! - [`Coding::Delta`]: the same integers as frame-to-frame differences
//!   (`q_f − q_{f−1}`, `q_{−1} = 0`), small for smooth motion.
//! - [`Coding::Pca`]: `Z ≈ 1 μᵀ + U_r Σ_r V_rᵀ`, the mean frame plus a
//!   truncated SVD (Alexa & Müller 2000, *Representing animations by
//!   principal components*) — in the mesh metric, so its Eckart–Young
//!   truncation error is a mesh error. Steps equalize every stored
//!   number's share of the error: `Δ/√F` for the mean (used by F frames),
//!   Δ for the coefficients `U_r σ_r` (delta-coded over time), `Δ/σ_r` for
//!   basis vector r. The rank minimizes the coded size among those whose
//!   tail `Σ_{i>r} σ_i²` fits the budget.
//!
//! Layout (little endian, version 3): `b"CCQ3"`; `u8` coding (0 quantized,
//! 1 delta, 2 PCA); `u32` frames F, cage vertices n, points N; `f64`
//! max_rms; weights: `u8` kind, then for kind 0 (stored) `u32` k, `f32 × 2`
//! weight range, `u32` byte count and a bit stream of 2 × 6-bit Rice
//! parameters and per point its k ascending cage vertex indices (first,
//! then gaps − 1) and 16-bit quantized weights (zigzagged offsets from the
//! grid point nearest 0); for kind 1 (mean value) `u32` cage face count m,
//! `f32 × 3n` rest cage, `f32 × 3N` points, `u32 × 3m` cage faces;
//! trajectories: `f64` ε, `u32` rank r (0 unless PCA),
//! `f64` Δ, for PCA `f64` mean step and r × `f64` basis steps, `u32` byte
//! count, then the coding's bit stream (per column / component a 6-bit Rice
//! parameter then its values; quantized columns start with their minimum);
//! finally `u32` CRC-32 (IEEE) of every byte before it. A corrupt or
//! truncated file fails the checksum or a bounds check and is an
//! [`Error::Corrupt`] naming the byte offset; version 2 files (16-bit
//! cage-space grids) are refused with a message to re-run the conversion.
//!
//! Measured sizes and errors are in `tests/compress.rs`'s log and
//! docs/benchmarks.md.

use crate::compress_bits::{BitReader, BitWriter, best_rice_parameter, unzigzag, zigzag};
use crate::fit::reconstruct_frames;
use crate::{Error, Result};
use cagecap_cage::{Cage, SparseWeights, Weights, mean_value_coordinates};
use cagecap_geom::TriMesh;
use faer::Mat;
use rayon::prelude::*;

const MAGIC: &[u8; 4] = b"CCQ3";

/// Ridge of the mesh metric, relative to the mean of diag(W̃ᵀW̃).
const RIDGE: f64 = 1e-6;

/// Largest |z / Δ| quantized (integers stay exact in f64 and i64).
const MAX_INTEGER: f64 = (1u64 << 52) as f64;

/// How the cage trajectories are coded (see the module docs for the
/// equations).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Coding {
    /// Each frame's mesh-metric coordinates on the uniform grid of step Δ.
    Quantized,
    /// The same integers as frame-to-frame differences (smaller codes for
    /// smooth motion).
    Delta,
    /// Mean frame plus truncated SVD over time in the mesh metric, rank
    /// chosen for the smallest file within the tolerance.
    Pca,
}

impl Coding {
    /// The default coding: PCA, the smallest files on the real captures
    /// at the same mesh tolerance (docs/benchmarks.md).
    pub const DEFAULT: Coding = Coding::Pca;

    /// Short name (`quantized`, `delta`, `pca`), as in reports.
    pub fn name(&self) -> &'static str {
        match self {
            Coding::Quantized => "quantized",
            Coding::Delta => "delta",
            Coding::Pca => "pca",
        }
    }

    /// The coding named `name` (see [`Coding::name`]).
    pub fn parse(name: &str) -> Result<Coding> {
        match name {
            "quantized" => Ok(Coding::Quantized),
            "delta" => Ok(Coding::Delta),
            "pca" => Ok(Coding::Pca),
            other => Err(Error::Invalid(format!(
                "unknown compression coding {other:?}: use quantized, delta or pca"
            ))),
        }
    }

    fn byte(&self) -> u8 {
        match self {
            Coding::Quantized => 0,
            Coding::Delta => 1,
            Coding::Pca => 2,
        }
    }
}

/// How the container carries the weights `W̃` its animation is decoded with.
#[derive(Debug, Clone, Copy)]
pub enum WeightCoding<'a> {
    /// Mean value coordinates (Ju, Schaefer & Warren 2005; book §2.2) of
    /// `points` (the template's rest positions) in `rest_cage`, both stored
    /// as f32 and recomputed by the decoder: the binding's own dense
    /// weights in 3N + 3n floats, with no sparsification error (which the
    /// ill-conditioned α = 0 cages amplify: E_RMS 15 on horse-gallop with
    /// the 16 largest of 141 weights). For MVC bindings.
    MeanValue {
        /// The rest cage the weights were computed in.
        rest_cage: &'a Cage,
        /// The points (template rest positions), one per weight row.
        points: &'a [[f64; 3]],
    },
    /// The `k` largest weights per point, renormalized and quantized to 16
    /// bits, `k` starting at `keep` and doubled (up to n) until the weights'
    /// share of the error is at most half the tolerance. For any binding.
    Sparse {
        /// Fewest weights kept per point.
        keep: usize,
    },
}

/// What [`encode`] wrote and measured.
#[derive(Debug, Clone)]
pub struct Encoded {
    /// The container.
    pub bytes: Vec<u8>,
    /// RMS distance between the decoded animation `W̃ Ĉ_f` and the encoded
    /// one `W C_f` over all coordinates, measured on the meshes (≤ the
    /// requested `max_rms`).
    pub mesh_rms: f64,
    /// The share of the sparsified, quantized weights alone: the RMS of
    /// `W C_f − W̃ C̃_f` with the re-projected cages before quantization.
    pub weights_rms: f64,
    /// PCA rank (0 for the other codings).
    pub rank: usize,
    /// Weights kept per point ([`WeightCoding::Sparse`]; 0 when recomputed).
    pub keep: usize,
}

/// A decoded container.
#[derive(Debug, Clone)]
pub struct Decoded {
    /// Cage positions per frame (for the decoded weights).
    pub cages: Vec<Vec<[f64; 3]>>,
    /// The weights to deform with: dense mean value coordinates or the
    /// sparsified stored weights (rows sum to 1).
    pub weights: Weights,
    /// Weights kept per point (0 when recomputed as mean value coordinates).
    pub keep: usize,
    /// The coding the trajectories were stored with.
    pub coding: Coding,
    /// The mesh-space RMS tolerance the container was written for.
    pub max_rms: f64,
    /// PCA rank (0 for the other codings).
    pub rank: usize,
    /// Bytes taken by the trajectory section.
    pub trajectory_bytes: usize,
    /// Bytes taken by the weight section.
    pub weight_bytes: usize,
}

/// Encodes `cages` (F frames of n vertices, fitted with `weights`, N × n)
/// with the weights carried as `weight_coding` and the trajectories coded
/// by `coding`, so that the decoded animation stays within RMS distance
/// `max_rms` (mesh units) of `W C_f` (see the module docs). Errors when the
/// tolerance is not a positive number or cannot be met.
pub fn encode(
    cages: &[Vec<[f64; 3]>],
    weights: &Weights,
    weight_coding: WeightCoding,
    coding: Coding,
    max_rms: f64,
) -> Result<Encoded> {
    let n = weights.cols();
    let npts = weights.rows();
    if n > u16::MAX as usize + 1 {
        return Err(Error::Invalid(format!(
            "{n} cage vertices do not fit 16-bit indices"
        )));
    }
    if n == 0 || npts == 0 {
        return Err(Error::Invalid("empty cage or mesh".into()));
    }
    if !(max_rms > 0.0 && max_rms.is_finite()) {
        return Err(Error::Invalid(format!(
            "compression tolerance {max_rms} must be a positive number"
        )));
    }
    for (f, c) in cages.iter().enumerate() {
        if c.len() != n {
            return Err(Error::Invalid(format!(
                "cage frame {f} has {} vertices, weights {n}",
                c.len()
            )));
        }
        if c.iter().flatten().any(|v| !v.is_finite()) {
            return Err(Error::Invalid(format!(
                "cage frame {f} has a non-finite coordinate"
            )));
        }
    }
    let frames = cages.len();
    let width = 3 * n;
    let count = (3 * npts * frames) as f64;
    let budget_sq = max_rms * max_rms * count;
    let mut prefix = Vec::new();
    prefix.extend_from_slice(MAGIC);
    prefix.push(coding.byte());
    for v in [frames, n, npts] {
        prefix.extend_from_slice(&(v as u32).to_le_bytes());
    }
    prefix.extend_from_slice(&max_rms.to_le_bytes());
    // The weight section, read back the way the decoder will, and the
    // mesh-metric coordinates of the cages for those weights.
    let (header, decoded_weights, keep, metric, z, weights_sq) = {
        let attempt = |k: usize| -> Result<_> {
            let mut header = prefix.clone();
            let at = header.len();
            match weight_coding {
                WeightCoding::MeanValue { rest_cage, points } => {
                    if points.len() != npts || rest_cage.vertex_count() != n {
                        return Err(Error::Invalid(format!(
                            "mean value weights of {} points in a cage of {} vertices for weights {npts} × {n}",
                            points.len(),
                            rest_cage.vertex_count()
                        )));
                    }
                    encode_mean_value(rest_cage.mesh(), points, &mut header);
                }
                WeightCoding::Sparse { .. } => encode_weights(weights, k, &mut header)?,
            }
            let decoded = read_weight_section(&mut Reader { bytes: &header, at }, npts, n)?;
            let metric = Metric::new(&decoded.0, None)?;
            let z = metric.coordinates(weights, &decoded.0, cages);
            let sq = mesh_error_sq(weights, cages, &decoded.0, &metric.cages(&z))?;
            Ok((header, decoded.0, decoded.1, metric, z, sq))
        };
        match weight_coding {
            WeightCoding::MeanValue { .. } => attempt(0)?,
            WeightCoding::Sparse { keep } => {
                if keep == 0 {
                    return Err(Error::Invalid("keep at least one weight per point".into()));
                }
                let mut k = keep.min(n);
                loop {
                    let a = attempt(k)?;
                    if frames == 0 || a.5 <= 0.5 * budget_sq || k == n {
                        break a;
                    }
                    k = (2 * k).min(n);
                }
            }
        }
    };
    if frames > 0 && weights_sq > 0.9 * budget_sq {
        return Err(Error::Invalid(format!(
            "the container's weights ({}) already move the mesh by RMS {:.3e}, \
             above 90 % of the tolerance {max_rms:.3e}: loosen the tolerance",
            if keep == 0 {
                "mean value coordinates of f32 points".to_string()
            } else {
                format!("{keep} per point")
            },
            (weights_sq / count).sqrt()
        )));
    }
    let mut z_budget_sq = (budget_sq - weights_sq) * 0.99;
    for _ in 0..12 {
        let mut trajectories = Vec::new();
        trajectories.extend_from_slice(&metric.ridge.to_le_bytes());
        let (stream, rank) = match coding {
            Coding::Quantized | Coding::Delta => {
                let step = grid_step(&z, z_budget_sq)?;
                trajectories.extend_from_slice(&0u32.to_le_bytes());
                trajectories.extend_from_slice(&step.to_le_bytes());
                let q = quantize_all(&z, step)?;
                let stream = if coding == Coding::Quantized {
                    write_columns_plain(&q, frames, width)
                } else {
                    write_columns_delta(&q, frames, width)
                };
                (stream, 0)
            }
            Coding::Pca => {
                let pca = pca_code(&z, frames, width, z_budget_sq)?;
                trajectories.extend_from_slice(&(pca.rank as u32).to_le_bytes());
                trajectories.extend_from_slice(&pca.step.to_le_bytes());
                trajectories.extend_from_slice(&pca.mean_step.to_le_bytes());
                for s in &pca.basis_steps {
                    trajectories.extend_from_slice(&s.to_le_bytes());
                }
                (pca.stream, pca.rank)
            }
        };
        trajectories.extend_from_slice(&(stream.len() as u32).to_le_bytes());
        trajectories.extend_from_slice(&stream);
        let mut bytes = header.clone();
        bytes.extend_from_slice(&trajectories);
        let crc = crc32(&bytes);
        bytes.extend_from_slice(&crc.to_le_bytes());
        let decoded = decode_with(
            &bytes,
            Some((&decoded_weights, keep, header.len() - prefix.len())),
        )?;
        let err_sq = mesh_error_sq(weights, cages, &decoded_weights, &decoded.cages)?;
        if err_sq <= budget_sq {
            let rms = |sq: f64| {
                if count > 0.0 {
                    (sq / count).sqrt()
                } else {
                    0.0
                }
            };
            return Ok(Encoded {
                bytes,
                mesh_rms: rms(err_sq),
                weights_rms: rms(weights_sq),
                rank,
                keep,
            });
        }
        // The ridge's cross term or rounding in the cage solve took some
        // of the budget: tighten the trajectories' share.
        z_budget_sq *= 0.7;
    }
    Err(Error::Invalid(format!(
        "could not meet the compression tolerance {max_rms:.3e}: loosen it"
    )))
}

/// `Σ_f ‖W C_f − W₂ C₂_f‖²` over all frames, in chunks of 32 frames.
fn mesh_error_sq(
    w: &Weights,
    cages: &[Vec<[f64; 3]>],
    w2: &Weights,
    cages2: &[Vec<[f64; 3]>],
) -> Result<f64> {
    let mut total = 0.0;
    for (a, b) in cages.chunks(32).zip(cages2.chunks(32)) {
        let ra = reconstruct_frames(w, a)?;
        let rb = reconstruct_frames(w2, b)?;
        let parts: Vec<f64> = ra
            .par_iter()
            .zip(rb.par_iter())
            .map(|(p, q)| {
                p.iter()
                    .zip(q)
                    .map(|(p, q)| (0..3).map(|d| (p[d] - q[d]).powi(2)).sum::<f64>())
                    .sum::<f64>()
            })
            .collect();
        total += parts.iter().sum::<f64>();
    }
    Ok(total)
}

/// The grid step whose rounding error `‖round(z/Δ)Δ − z‖²` fits `budget_sq`:
/// from the uniform-error estimate `count · Δ²/12`, tightened until the
/// exact error fits.
fn grid_step(z: &[f64], budget_sq: f64) -> Result<f64> {
    let count = z.len().max(1) as f64;
    let mut step = (12.0 * budget_sq / count).sqrt();
    for _ in 0..40 {
        let err = rounding_error_sq(z, step);
        if err <= budget_sq {
            return Ok(step);
        }
        step *= 0.97 * (budget_sq / err).sqrt().min(1.0);
    }
    Err(Error::Invalid(
        "no quantization step meets the compression tolerance: loosen it".into(),
    ))
}

fn rounding_error_sq(z: &[f64], step: f64) -> f64 {
    z.iter()
        .map(|&v| ((v / step).round() * step - v).powi(2))
        .sum()
}

fn quantize_all(values: &[f64], step: f64) -> Result<Vec<i64>> {
    values.iter().map(|&v| quantize_int(v, step)).collect()
}

fn quantize_int(v: f64, step: f64) -> Result<i64> {
    let q = (v / step).round();
    if !(q.abs() < MAX_INTEGER) {
        return Err(Error::Invalid(format!(
            "a coordinate of {v:.3e} is more than 2^52 quantization steps of {step:.3e}: \
             the compression tolerance is too tight for this animation"
        )));
    }
    Ok(q as i64)
}

/// Quantized coding: per column its minimum, a Rice parameter and the
/// frames' integers minus the minimum.
fn write_columns_plain(q: &[i64], frames: usize, width: usize) -> Vec<u8> {
    let mut w = BitWriter::default();
    let mut column = Vec::with_capacity(frames);
    for c in 0..width {
        let min = (0..frames).map(|f| q[f * width + c]).min().unwrap_or(0);
        column.clear();
        column.extend((0..frames).map(|f| (q[f * width + c] - min) as u64));
        w.wide(zigzag(min));
        write_rice_run(&mut w, &column);
    }
    w.finish()
}

/// Delta coding: per column a Rice parameter and the zigzagged
/// frame-to-frame differences.
fn write_columns_delta(q: &[i64], frames: usize, width: usize) -> Vec<u8> {
    let mut w = BitWriter::default();
    let mut column = Vec::with_capacity(frames);
    for c in 0..width {
        column.clear();
        let mut prev = 0;
        for f in 0..frames {
            let v = q[f * width + c];
            column.push(zigzag(v - prev));
            prev = v;
        }
        write_rice_run(&mut w, &column);
    }
    w.finish()
}

/// Writes a 6-bit Rice parameter and `values` with it.
fn write_rice_run(w: &mut BitWriter, values: &[u64]) {
    let k = best_rice_parameter(values);
    w.bits(k as u64, 6);
    for &z in values {
        w.rice(z, k);
    }
}

/// Bits [`write_rice_run`] takes.
fn rice_run_bits(values: &[u64]) -> u64 {
    let k = best_rice_parameter(values);
    6 + values
        .iter()
        .map(|&z| crate::compress_bits::rice_bits(z, k))
        .sum::<u64>()
}

/// A PCA coding of Z.
struct PcaCode {
    rank: usize,
    step: f64,
    mean_step: f64,
    basis_steps: Vec<f64>,
    stream: Vec<u8>,
}

/// The integers of a PCA coding at steps (Δ, Δ/√F, Δ/σ_r): mean, then per
/// component coefficients and basis.
struct PcaIntegers {
    mean: Vec<i64>,
    coefficients: Vec<Vec<i64>>,
    basis: Vec<Vec<i64>>,
    mean_step: f64,
    basis_steps: Vec<f64>,
}

/// The SVD of the centered Z, sequential so the result does not depend on
/// the thread count.
struct Components {
    mean: Vec<f64>,
    u: Mat<f64>,
    s: Vec<f64>,
    v: Mat<f64>,
}

fn components(z: &[f64], frames: usize, width: usize) -> Result<Components> {
    let mean: Vec<f64> = (0..width)
        .map(|c| (0..frames).map(|f| z[f * width + c]).sum::<f64>() / frames.max(1) as f64)
        .collect();
    let size = frames.min(width);
    let x = Mat::<f64>::from_fn(frames, width, |f, c| z[f * width + c] - mean[c]);
    let mut u = Mat::<f64>::zeros(frames, size);
    let mut v = Mat::<f64>::zeros(width, size);
    let mut s = faer::diag::Diag::<f64>::zeros(size);
    if size > 0 {
        use faer::dyn_stack::{MemBuffer, MemStack};
        use faer::linalg::svd::{ComputeSvdVectors, svd, svd_scratch};
        let par = faer::Par::Seq;
        let scratch = svd_scratch::<f64>(
            frames,
            width,
            ComputeSvdVectors::Thin,
            ComputeSvdVectors::Thin,
            par,
            Default::default(),
        );
        let mut mem = MemBuffer::try_new(scratch)
            .map_err(|_| Error::Invalid("out of memory for the SVD of the trajectories".into()))?;
        svd(
            x.as_ref(),
            s.as_mut(),
            Some(u.as_mut()),
            Some(v.as_mut()),
            par,
            MemStack::new(&mut mem),
            Default::default(),
        )
        .map_err(|e| Error::Invalid(format!("SVD of the cage trajectories failed: {e:?}")))?;
    }
    let s = (0..size).map(|i| s.column_vector()[i]).collect();
    Ok(Components { mean, u, s, v })
}

fn pca_integers(
    comps: &Components,
    frames: usize,
    width: usize,
    rank: usize,
    step: f64,
) -> Result<PcaIntegers> {
    let mean_step = step / (frames.max(1) as f64).sqrt();
    let mean = quantize_all(&comps.mean, mean_step)?;
    let mut coefficients = Vec::with_capacity(rank);
    let mut basis = Vec::with_capacity(rank);
    let mut basis_steps = Vec::with_capacity(rank);
    for r in 0..rank {
        let sigma = comps.s[r];
        let a: Vec<f64> = (0..frames).map(|f| comps.u[(f, r)] * sigma).collect();
        coefficients.push(quantize_all(&a, step)?);
        let bstep = if sigma > 0.0 { step / sigma } else { 1.0 };
        let b: Vec<f64> = (0..width).map(|c| comps.v[(c, r)]).collect();
        basis.push(quantize_all(&b, bstep)?);
        basis_steps.push(bstep);
    }
    Ok(PcaIntegers {
        mean,
        coefficients,
        basis,
        mean_step,
        basis_steps,
    })
}

/// Zigzagged differences over time (`a_{−1} = 0`).
fn deltas(values: &[i64]) -> Vec<u64> {
    let mut prev = 0;
    values
        .iter()
        .map(|&v| {
            let d = zigzag(v - prev);
            prev = v;
            d
        })
        .collect()
}

fn zigzags(values: &[i64]) -> Vec<u64> {
    values.iter().map(|&v| zigzag(v)).collect()
}

fn pca_bits(ints: &PcaIntegers) -> u64 {
    rice_run_bits(&zigzags(&ints.mean))
        + ints
            .coefficients
            .iter()
            .zip(&ints.basis)
            .map(|(a, b)| 64 + rice_run_bits(&deltas(a)) + rice_run_bits(&zigzags(b)))
            .sum::<u64>()
}

/// The decoded Z of a PCA coding (the decoder's own reconstruction).
fn pca_reconstruct(
    frames: usize,
    width: usize,
    mean: &[f64],
    coefficients: &[Vec<f64>],
    basis: &[Vec<f64>],
) -> Vec<f64> {
    let mut z = Vec::with_capacity(frames * width);
    for _ in 0..frames {
        z.extend_from_slice(mean);
    }
    for (a, b) in coefficients.iter().zip(basis) {
        for (f, &c) in a.iter().enumerate() {
            for (x, &v) in z[f * width..(f + 1) * width].iter_mut().zip(b) {
                *x += c * v;
            }
        }
    }
    z
}

fn pca_dequantize(ints: &PcaIntegers, step: f64) -> (Vec<f64>, Vec<Vec<f64>>, Vec<Vec<f64>>) {
    let mean = ints
        .mean
        .iter()
        .map(|&q| q as f64 * ints.mean_step)
        .collect();
    let coefficients = ints
        .coefficients
        .iter()
        .map(|a| a.iter().map(|&q| q as f64 * step).collect())
        .collect();
    let basis = ints
        .basis
        .iter()
        .zip(&ints.basis_steps)
        .map(|(b, &s)| b.iter().map(|&q| q as f64 * s).collect())
        .collect();
    (mean, coefficients, basis)
}

/// The PCA coding of Z within `budget_sq`: for each rank whose SVD tail
/// leaves room, the step that spreads the rest evenly over the stored
/// numbers (`tail + S Δ²/12 = budget`, S numbers); the rank with the
/// fewest bits is kept and its step tightened until the exact error fits.
fn pca_code(z: &[f64], frames: usize, width: usize, budget_sq: f64) -> Result<PcaCode> {
    let comps = components(z, frames, width)?;
    let size = comps.s.len();
    let mut tail = vec![0.0; size + 1];
    for r in (0..size).rev() {
        tail[r] = tail[r + 1] + comps.s[r] * comps.s[r];
    }
    let step_for = |r: usize| {
        let stored = (width + r * (frames + width)) as f64;
        (12.0 * (budget_sq - tail[r]).max(0.0) / stored).sqrt()
    };
    let mut best: Option<(u64, usize)> = None;
    let mut worse_in_a_row = 0;
    for r in 0..=size {
        if tail[r] > 0.9 * budget_sq {
            continue;
        }
        let bits = pca_bits(&pca_integers(&comps, frames, width, r, step_for(r))?);
        match best {
            Some((b, _)) if bits >= b => {
                worse_in_a_row += 1;
                if worse_in_a_row >= 8 {
                    break;
                }
            }
            _ => {
                best = Some((bits, r));
                worse_in_a_row = 0;
            }
        }
    }
    let Some((_, rank)) = best else {
        return Err(Error::Invalid(
            "no PCA rank meets the compression tolerance: loosen it".into(),
        ));
    };
    let mut step = step_for(rank);
    for _ in 0..40 {
        let ints = pca_integers(&comps, frames, width, rank, step)?;
        let (mean, coefficients, basis) = pca_dequantize(&ints, step);
        let approx = pca_reconstruct(frames, width, &mean, &coefficients, &basis);
        let err: f64 = approx.iter().zip(z).map(|(a, b)| (a - b).powi(2)).sum();
        if err <= budget_sq {
            let mut w = BitWriter::default();
            write_rice_run(&mut w, &zigzags(&ints.mean));
            for (a, b) in ints.coefficients.iter().zip(&ints.basis) {
                write_rice_run(&mut w, &deltas(a));
                write_rice_run(&mut w, &zigzags(b));
            }
            return Ok(PcaCode {
                rank,
                step,
                mean_step: ints.mean_step,
                basis_steps: ints.basis_steps,
                stream: w.finish(),
            });
        }
        let quant = (err - tail[rank]).max(1e-300);
        let room = (budget_sq - tail[rank]).max(0.0);
        step *= 0.97 * (room / quant).sqrt().min(1.0);
    }
    Err(Error::Invalid(
        "no PCA quantization step meets the compression tolerance: loosen it".into(),
    ))
}

/// Sparsifies to the k largest |w| per point, renormalized, and writes the
/// weight section: range, byte count, bit stream.
fn encode_weights(weights: &Weights, k: usize, out: &mut Vec<u8>) -> Result<()> {
    let (npts, n) = (weights.rows(), weights.cols());
    let mut kept: Vec<(usize, f64)> = Vec::with_capacity(npts * k);
    let mut row: Vec<f64> = vec![0.0; n];
    let mut idx: Vec<usize> = Vec::with_capacity(n);
    for i in 0..npts {
        row.fill(0.0);
        match weights {
            Weights::Dense(d) => row.copy_from_slice(d.row(i)),
            Weights::Sparse(s) => {
                let (c, v) = s.row(i);
                for (&c, &v) in c.iter().zip(v) {
                    row[c as usize] += v;
                }
            }
        }
        idx.clear();
        idx.extend(0..n);
        idx.sort_by(|&a, &b| row[b].abs().total_cmp(&row[a].abs()).then(a.cmp(&b)));
        idx.truncate(k);
        idx.sort_unstable();
        let s: f64 = idx.iter().map(|&j| row[j]).sum();
        if !(s.abs() > 1e-12) || !s.is_finite() {
            return Err(Error::Invalid(format!(
                "point {i}: its {k} largest weights sum to {s}; keep more"
            )));
        }
        kept.extend(idx.iter().map(|&j| (j, row[j] / s)));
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
    let (wlo, whi) = (wlo.next_down(), whi.next_up());
    // Weights are coded as offsets from the grid point nearest 0.
    let zero = quantize16(0.0, wlo as f64, whi as f64);
    let mut gaps = Vec::with_capacity(kept.len());
    let mut values = Vec::with_capacity(kept.len());
    for i in 0..npts {
        let mut prev: Option<usize> = None;
        for &(j, w) in &kept[i * k..(i + 1) * k] {
            gaps.push(match prev {
                None => j as u64,
                Some(p) => (j - p - 1) as u64,
            });
            prev = Some(j);
            values.push(zigzag(
                quantize16(w, wlo as f64, whi as f64) as i64 - zero as i64,
            ));
        }
    }
    let (kg, kv) = (best_rice_parameter(&gaps), best_rice_parameter(&values));
    let mut w = BitWriter::default();
    w.bits(kg as u64, 6);
    w.bits(kv as u64, 6);
    for (&g, &v) in gaps.iter().zip(&values) {
        w.rice(g, kg);
        w.rice(v, kv);
    }
    let stream = w.finish();
    out.push(0);
    out.extend_from_slice(&(k as u32).to_le_bytes());
    out.extend_from_slice(&wlo.to_le_bytes());
    out.extend_from_slice(&whi.to_le_bytes());
    out.extend_from_slice(&(stream.len() as u32).to_le_bytes());
    out.extend_from_slice(&stream);
    Ok(())
}

/// The mean-value weight section: kind 1, the rest cage (f32 positions,
/// u32 faces) and the points (f32).
fn encode_mean_value(cage: &TriMesh, points: &[[f64; 3]], out: &mut Vec<u8>) {
    out.push(1);
    out.extend_from_slice(&(cage.face_count() as u32).to_le_bytes());
    for v in cage
        .positions()
        .iter()
        .flatten()
        .chain(points.iter().flatten())
    {
        out.extend_from_slice(&(*v as f32).to_le_bytes());
    }
    for t in cage.triangles().iter().flatten() {
        out.extend_from_slice(&t.to_le_bytes());
    }
}

/// Reads a weight section: the weights and the count kept per point (0
/// for recomputed mean value coordinates).
fn read_weight_section(r: &mut Reader, npts: usize, n: usize) -> Result<(Weights, usize)> {
    let at = r.at;
    match r.take(1, "weight kind")?[0] {
        0 => {
            let k = r.u32("weights per point")?;
            if k == 0 || k > n {
                return Err(corrupt(r.at - 4, "weights per point out of range"));
            }
            Ok((Weights::Sparse(read_weights(r, npts, n, k)?), k))
        }
        1 => {
            let faces = r.u32("cage face count")?;
            r.expect(n + npts, 12, "cage and points")?;
            let point = |r: &mut Reader| -> Result<[f64; 3]> {
                Ok([
                    r.f32("cage and points")?,
                    r.f32("cage and points")?,
                    r.f32("cage and points")?,
                ])
            };
            let cage: Vec<[f64; 3]> = (0..n).map(|_| point(r)).collect::<Result<_>>()?;
            let points: Vec<[f64; 3]> = (0..npts).map(|_| point(r)).collect::<Result<_>>()?;
            r.expect(faces, 12, "cage faces")?;
            let mut triangles = Vec::with_capacity(faces);
            for _ in 0..faces {
                let mut t = [0u32; 3];
                for c in &mut t {
                    *c = r.u32("cage faces")? as u32;
                }
                triangles.push(t);
            }
            let mesh = TriMesh::new(cage, triangles)
                .map_err(|e| corrupt(at, &format!("rest cage: {e}")))?;
            let (cage, _) = Cage::new(mesh).map_err(|e| corrupt(at, &format!("rest cage: {e}")))?;
            Ok((Weights::Dense(mean_value_coordinates(&cage, &points)), 0))
        }
        other => Err(corrupt(at, &format!("unknown weight kind {other}"))),
    }
}

fn quantize16(v: f64, lo: f64, hi: f64) -> u16 {
    (((v - lo) / (hi - lo)) * 65535.0)
        .round()
        .clamp(0.0, 65535.0) as u16
}

fn dequantize16(q: u16, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * q as f64 / 65535.0
}

/// `AᵀB` (n × n, row-major) of two weight matrices with the same rows:
/// one sequential product when both are dense, else a sum over rows in
/// blocks added in order, so the result does not depend on the thread
/// count.
fn gram(a: &Weights, b: &Weights) -> Vec<f64> {
    let n = a.cols();
    if let (Weights::Dense(da), Weights::Dense(db)) = (a, b) {
        let ma = faer::MatRef::from_row_major_slice(&da.values, da.rows, n);
        let mb = faer::MatRef::from_row_major_slice(&db.values, db.rows, n);
        let mut g = Mat::<f64>::zeros(n, n);
        faer::linalg::matmul::matmul(
            g.as_mut(),
            faer::Accum::Replace,
            ma.transpose(),
            mb,
            1.0,
            faer::Par::Seq,
        );
        return (0..n * n).map(|i| g[(i / n, i % n)]).collect();
    }
    let row = |w: &Weights, i: usize, out: &mut Vec<(usize, f64)>| {
        out.clear();
        match w {
            Weights::Dense(d) => out.extend(d.row(i).iter().copied().enumerate()),
            Weights::Sparse(s) => {
                let (c, v) = s.row(i);
                out.extend(c.iter().map(|&c| c as usize).zip(v.iter().copied()));
            }
        }
    };
    let rows: Vec<usize> = (0..a.rows()).collect();
    let blocks: Vec<Vec<f64>> = rows
        .par_chunks(1024)
        .map(|block| {
            let mut g = vec![0.0; n * n];
            let (mut ra, mut rb) = (Vec::new(), Vec::new());
            for &i in block {
                row(a, i, &mut ra);
                row(b, i, &mut rb);
                for &(p, x) in &ra {
                    let out = &mut g[p * n..(p + 1) * n];
                    for &(q, y) in &rb {
                        out[q] += x * y;
                    }
                }
            }
            g
        })
        .collect();
    let mut g = vec![0.0; n * n];
    for block in &blocks {
        for (o, x) in g.iter_mut().zip(block) {
            *o += x;
        }
    }
    g
}

/// The mesh metric of the decoded weights: `G̃ + εI = L Lᵀ` (see the
/// module docs). Built in a fixed order by plain loops, so the encoder and
/// any decoder compute the same factor.
struct Metric {
    n: usize,
    ridge: f64,
    /// Lower-triangular factor, row-major n × n.
    l: Vec<f64>,
}

impl Metric {
    /// The metric of `w`; `ridge` as stored in a container, or `None` to
    /// choose it (`ε = RIDGE · tr(G̃) / n`).
    fn new(w: &Weights, ridge: Option<f64>) -> Result<Metric> {
        let n = w.cols();
        let mut g = gram(w, w);
        let trace: f64 = (0..n).map(|j| g[j * n + j]).sum();
        let ridge = ridge.unwrap_or(RIDGE * trace / n as f64);
        if !(ridge > 0.0 && ridge.is_finite()) {
            return Err(Error::Invalid(format!(
                "mesh-metric ridge {ridge} is not a positive number"
            )));
        }
        for j in 0..n {
            g[j * n + j] += ridge;
        }
        // Cholesky, row by row: L[i][j] = (G[i][j] − Σ_{p<j} L[i][p] L[j][p]) / L[j][j].
        let mut l = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..=i {
                let mut s = g[i * n + j];
                for p in 0..j {
                    s -= l[i * n + p] * l[j * n + p];
                }
                if i == j {
                    if !(s > 0.0) {
                        return Err(Error::Invalid(format!(
                            "the decoded weights' metric is not positive definite at cage vertex {i}"
                        )));
                    }
                    l[i * n + i] = s.sqrt();
                } else {
                    l[i * n + j] = s / l[j * n + j];
                }
            }
        }
        Ok(Metric { n, ridge, l })
    }

    /// `z_f = L⁻¹ (W̃ᵀ W C_f + ε C_f)` for every frame (F × 3n, entry
    /// `f·3n + 3j + d`), `w_tilde` being the weights this metric was made of.
    fn coordinates(&self, w: &Weights, w_tilde: &Weights, cages: &[Vec<[f64; 3]>]) -> Vec<f64> {
        let n = self.n;
        let b = gram(w_tilde, w);
        let per_frame: Vec<Vec<f64>> = cages
            .par_iter()
            .map(|c| {
                let mut z = vec![0.0; 3 * n];
                for a in 0..n {
                    let row = &b[a * n..(a + 1) * n];
                    for d in 0..3 {
                        let s: f64 = row.iter().zip(c).map(|(&x, p)| x * p[d]).sum();
                        z[3 * a + d] = s + self.ridge * c[a][d];
                    }
                }
                self.forward(&mut z);
                z
            })
            .collect();
        per_frame.concat()
    }

    /// Solves `L y = x` in place, x holding 3 interleaved columns.
    fn forward(&self, x: &mut [f64]) {
        let n = self.n;
        for i in 0..n {
            let row = &self.l[i * n..i * n + i];
            for d in 0..3 {
                let mut s = x[3 * i + d];
                for (p, &lip) in row.iter().enumerate() {
                    s -= lip * x[3 * p + d];
                }
                x[3 * i + d] = s / self.l[i * n + i];
            }
        }
    }

    /// Solves `Lᵀ y = x` in place, x holding 3 interleaved columns.
    fn backward(&self, x: &mut [f64]) {
        let n = self.n;
        for i in (0..n).rev() {
            for d in 0..3 {
                let mut s = x[3 * i + d];
                for p in i + 1..n {
                    s -= self.l[p * n + i] * x[3 * p + d];
                }
                x[3 * i + d] = s / self.l[i * n + i];
            }
        }
    }

    /// The cages `C_f = L⁻ᵀ z_f` of mesh-metric coordinates.
    fn cages(&self, z: &[f64]) -> Vec<Vec<[f64; 3]>> {
        z.par_chunks_exact(3 * self.n)
            .map(|zf| {
                let mut x = zf.to_vec();
                self.backward(&mut x);
                x.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect()
            })
            .collect()
    }
}

/// Reads the weight section written by [`encode_weights`] (the encoder
/// reads its own bytes back with it, so both sides hold the same `W̃`).
fn read_weights(r: &mut Reader, npts: usize, n: usize, k: usize) -> Result<SparseWeights> {
    let at = r.at;
    let (wlo, whi) = (r.f32("weight range")?, r.f32("weight range")?);
    if !(wlo < whi) {
        return Err(corrupt(at, "empty weight range"));
    }
    let len = r.u32("weight byte count")?;
    let start = r.at;
    let stream = r.take(len, "weights")?;
    // Every entry takes at least 2 bits.
    if (npts as u128) * (k as u128) * 2 > len as u128 * 8 {
        return Err(corrupt(start, "weight stream shorter than the points"));
    }
    let mut bits = BitReader::new(stream, start);
    let kg = bits.bits(6, "weights")? as u32;
    let kv = bits.bits(6, "weights")? as u32;
    let zero = quantize16(0.0, wlo, whi) as i64;
    let mut row_start = Vec::with_capacity(npts + 1);
    let mut col_index = Vec::with_capacity(npts * k);
    let mut values = Vec::with_capacity(npts * k);
    row_start.push(0);
    for _ in 0..npts {
        let first = values.len();
        let mut next = 0u64;
        for e in 0..k {
            let at = bits.offset();
            let gap = bits.rice(kg, "weights")?;
            let j = if e == 0 {
                gap
            } else {
                next.saturating_add(gap)
            };
            if j >= n as u64 {
                return Err(corrupt(at, "cage vertex index out of range"));
            }
            next = j + 1;
            let q = unzigzag(bits.rice(kv, "weights")?) + zero;
            if !(0..=65535).contains(&q) {
                return Err(corrupt(bits.offset(), "weight outside its 16-bit range"));
            }
            col_index.push(j as u32);
            values.push(dequantize16(q as u16, wlo, whi));
        }
        // Quantization moves the sum off 1 by ~1e-5; restore the partition of unity.
        let s: f64 = values[first..].iter().sum();
        if !(s.abs() > 1e-9) {
            return Err(corrupt(bits.offset(), "a point's weights sum to zero"));
        }
        for v in &mut values[first..] {
            *v /= s;
        }
        row_start.push(values.len());
    }
    bits.finish("weights")?;
    let weights = SparseWeights {
        rows: npts,
        cols: n,
        row_start,
        col_index,
        values,
    };
    weights.check().map_err(|e| corrupt(at, &e.to_string()))?;
    Ok(weights)
}

/// Decodes a container written by [`encode`]; a bad magic, version,
/// checksum or size is [`Error::Corrupt`] with the byte offset.
pub fn decode(bytes: &[u8]) -> Result<Decoded> {
    decode_with(bytes, None)
}

/// [`decode`], taking the weights from `known` (what the encoder already
/// read back from the same weight section, with that section's length)
/// instead of rebuilding them.
fn decode_with(bytes: &[u8], known: Option<(&Weights, usize, usize)>) -> Result<Decoded> {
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
                "container version '{}' is not supported (this build reads version 3; \
                 version 2 stored cage-space grids: convert the animation again)",
                bytes[3].escape_ascii()
            ),
        ));
    }
    if bytes.len() < 4 + 1 + 12 + 8 + 1 + 4 {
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
    let coding = match r.take(1, "coding")?[0] {
        0 => Coding::Quantized,
        1 => Coding::Delta,
        2 => Coding::Pca,
        other => return Err(corrupt(4, &format!("unknown coding {other}"))),
    };
    let frames = r.u32("frame count")?;
    let n = r.u32("cage vertex count")?;
    let npts = r.u32("point count")?;
    if n == 0 || npts == 0 || n > u16::MAX as usize + 1 {
        return Err(corrupt(r.at - 4, "sizes out of range"));
    }
    let max_rms = r.f64("tolerance")?;
    let weights_at = r.at;
    let (weights, keep) = match known {
        Some((w, keep, len)) => {
            r.take(len, "weights")?;
            (w.clone(), keep)
        }
        None => read_weight_section(&mut r, npts, n)?,
    };
    let weight_bytes = r.at - weights_at;

    let trajectory_at = r.at;
    let ridge = r.f64("metric ridge")?;
    let rank = r.u32("PCA rank")?;
    let step = r.f64("quantization step")?;
    if !(ridge > 0.0 && step > 0.0) {
        return Err(corrupt(trajectory_at, "ridge and step must be positive"));
    }
    let width = 3 * n;
    let mut pca_steps = None;
    if coding == Coding::Pca {
        if rank > frames.min(width) {
            return Err(corrupt(r.at - 12, "PCA rank above min(frames, 3n)"));
        }
        let mean_step = r.f64("PCA mean step")?;
        r.expect(rank, 8, "PCA basis steps")?;
        let basis_steps = (0..rank)
            .map(|_| r.f64("PCA basis steps"))
            .collect::<Result<Vec<f64>>>()?;
        pca_steps = Some((mean_step, basis_steps));
    } else if rank != 0 {
        return Err(corrupt(r.at - 12, "rank set for a non-PCA coding"));
    }
    let len = r.u32("trajectory byte count")?;
    let start = r.at;
    let stream = r.take(len, "trajectories")?;
    // Every coded integer takes at least one bit.
    let numbers = match &pca_steps {
        None => frames as u128 * width as u128,
        Some(_) => (width + rank * (frames + width)) as u128,
    };
    // A PCA file's frames cost no bits of their own: bound what they ask for.
    if frames as u128 * width as u128 > 1 << 32 {
        return Err(corrupt(5, "implausible frame count"));
    }
    if numbers > len as u128 * 8 {
        return Err(corrupt(start, "trajectory stream shorter than the frames"));
    }
    let mut bits = BitReader::new(stream, start);
    let what = "trajectories";
    let z = match pca_steps {
        None => {
            let mut z = vec![0.0; frames * width];
            let mut column = vec![0i64; frames];
            for c in 0..width {
                let min = if coding == Coding::Quantized {
                    unzigzag(bits.wide(what)?)
                } else {
                    0
                };
                let kc = bits.bits(6, what)? as u32;
                let mut prev = 0i64;
                for q in column.iter_mut() {
                    let v = bits.rice(kc, what)?;
                    *q = if coding == Coding::Quantized {
                        min.wrapping_add(v as i64)
                    } else {
                        prev = prev.wrapping_add(unzigzag(v));
                        prev
                    };
                }
                for (f, &q) in column.iter().enumerate() {
                    z[f * width + c] = q as f64 * step;
                }
            }
            z
        }
        Some((mean_step, basis_steps)) => {
            let read_run = |bits: &mut BitReader, count: usize, delta: bool| -> Result<Vec<i64>> {
                let kc = bits.bits(6, what)? as u32;
                let mut prev = 0i64;
                (0..count)
                    .map(|_| {
                        let v = unzigzag(bits.rice(kc, what)?);
                        if delta {
                            prev = prev.wrapping_add(v);
                            Ok(prev)
                        } else {
                            Ok(v)
                        }
                    })
                    .collect()
            };
            let mean = read_run(&mut bits, width, false)?;
            let mut ints = PcaIntegers {
                mean,
                coefficients: Vec::with_capacity(rank),
                basis: Vec::with_capacity(rank),
                mean_step,
                basis_steps,
            };
            for _ in 0..rank {
                ints.coefficients.push(read_run(&mut bits, frames, true)?);
                ints.basis.push(read_run(&mut bits, width, false)?);
            }
            let (mean, coefficients, basis) = pca_dequantize(&ints, step);
            pca_reconstruct(frames, width, &mean, &coefficients, &basis)
        }
    };
    bits.finish(what)?;
    if r.at != body_len {
        return Err(corrupt(r.at, "bytes left after the trajectories"));
    }
    if z.iter().any(|v| !v.is_finite()) {
        return Err(corrupt(start, "non-finite decoded coordinate"));
    }
    let metric =
        Metric::new(&weights, Some(ridge)).map_err(|e| corrupt(weights_at, &e.to_string()))?;
    let cages = metric.cages(&z);
    Ok(Decoded {
        cages,
        weights,
        keep,
        coding,
        max_rms,
        rank,
        trajectory_bytes: body_len - trajectory_at,
        weight_bytes,
    })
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

#[cfg(test)]
mod tests {
    use super::crc32;

    #[test]
    fn crc32_matches_the_standard_check_value() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
    }
}
