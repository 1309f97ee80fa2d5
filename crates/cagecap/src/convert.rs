//! `cagecap convert <sequence> [--cage <cage.obj> | --cage-vertices N]
//! [--coords mvc|harmonic|biharmonic|bbw] [--constraints 100%|5%|1%]
//! [--selection random|farthest|deviation] [--alpha A] [--refine]
//! [--capture <folder>] [--compression quantized|delta|pca]
//! [--compression-tolerance 2%|E] [--no-cage-fit] [--cage-fit-iterations N]
//! [--cage-start auto|geometric|motion] -o <out>`
//!
//! When the cage is built automatically and the sequence has more than one
//! frame, it starts (`--cage-start`; `auto`: `motion` up to 80 cage
//! vertices) either as `cagecap autocage` builds it (`geometric`) or as a
//! finer automatic cage decimated by the animation's fit error
//! ([`cagecap_register::cage_start::start_cage`], `motion`: horse-gallop at
//! 40 vertices E_RMS 9.56 → 8.29 after placement), and its vertices are then placed to fit the animation
//! ([`cagecap_register::cage_fit::place_cage`]: the fixed-weight conversion
//! error of a farthest-point sample of the template, plus a penalty on
//! template vertices approaching the cage, is lowered while the cage stays
//! valid around the rest template with the autocage margin);
//! `--no-cage-fit` keeps the automatic cage as built,
//! `--cage-fit-iterations` sets the effort. Report key `cage_fit`:
//! `{start: {kind, …}, iterations, accepted, evaluations, samples, rank, objective_before,
//! objective_after, rejected: {shape, intersection, enclosure, no_decrease},
//! seconds}` (objectives in E_RMS units, estimated on the sample with every
//! vertex constrained; `rejected` counts the trial steps turned down, by
//! reason). The default effort is
//! [`PlacementOptions::default_iterations`] of the cage's size (10 at 141
//! vertices, more for smaller cages).
//!
//! `--compression` picks the coding of `animation.ccq`
//! ([`cagecap_register::compress`]); `--compression-tolerance` bounds its
//! error on the mesh: `2%` lets the decoded animation's E_RMS exceed the
//! fit's by at most 2 % (floor [`E_RMS_FLOOR`] for exact fits), a plain
//! number `E` by at most `E` E_RMS units.
//!
//! `--capture` compares every reconstructed frame with that capture's
//! silhouettes (cagecap-vision's XOR error, §3.3.4): report keys
//! `xor_percent` (mean over frames) and `xor_percent_max`.
//!
//! Converts a mesh animation into a cage animation (Savoye 2014, §3.3) with
//! [`convert_to_folder`], shared with `cagecap demo`: one
//! factorization for the constraint set, frames streamed in chunks solved in
//! parallel, the reconstruction in f32 ([`reconstruct_frames_f32`]: the
//! cages are solved in f64, the meshes `W c_f` computed and written in
//! f32, within a few 1e-7 of the diagonal of the f64 product). Writes
//! `meshes/<input names>` (reconstruction), `cages/<input
//! names>`, `trajectories.npy` (F×n×3 float32), `binding.ccb`,
//! `animation.ccq` (compressed) and `report.json`.
//!
//! `--refine` (beyond the book) re-fits the weights from the data
//! ([`cagecap_register::refine::refine`]: local, sparse, non-negative,
//! partition of unity) alternating with the cage fits; the sequence is then
//! held in memory, and the saved binding carries the refined sparse
//! weights, so `deform` and `ik` use them.

use cagecap_cage::{
    AutocageOptions, Binding, Cage, CoordinateKind, GridOptions, PlaybackWeights, Weights,
    automatic_cage, biharmonic_coordinates, bounded_biharmonic_weights, harmonic_coordinates,
    mean_value_coordinates,
};
use cagecap_geom::TriMesh;
use cagecap_geom::geometry::{EdgeLengthDeviation, bounding_box_diagonal};
use cagecap_geom::io::{self, MeshSequence};
use cagecap_geom::topology::Topology;
use cagecap_register::cage_fit::{FitResidual, PlacementOptions, place_cage, placement_samples};
use cagecap_register::cage_start::{StartOptions, start_cage};
use cagecap_register::compress;
use cagecap_register::fit::{
    CageFit, CageLaplacian, FitOptions, convert_frames, reconstruct_frames, reconstruct_frames_f32,
};
use cagecap_register::metrics::{Fidelity, FidelityAccumulator};
use cagecap_register::refine::{RefineOptions, Refinement, refine};
use cagecap_register::selection::{Selection, select_constraints};
use cagecap_vision::silhouette::silhouette_error;
use rayon::prelude::*;
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct Args {
    /// Folder of mesh frames with one connectivity (the first is the template).
    sequence: PathBuf,
    /// Output folder.
    #[arg(short, long)]
    output: PathBuf,
    /// Use this cage (.obj/.ply/.off) instead of building one.
    #[arg(long, conflicts_with = "cage_vertices")]
    cage: Option<PathBuf>,
    /// Build an automatic cage with about this many vertices.
    #[arg(long, default_value_t = 141)]
    cage_vertices: usize,
    /// Coordinates binding the template to the cage.
    #[arg(long, default_value = "mvc", value_parser = ["mvc", "harmonic", "biharmonic", "bbw"])]
    coords: String,
    /// Share of template vertices constrained, e.g. 100%, 5%, 1%.
    #[arg(long, default_value = "100%")]
    constraints: String,
    /// How constrained vertices are chosen.
    #[arg(long, default_value = "farthest", value_parser = ["random", "farthest", "deviation"])]
    selection: String,
    /// Seed of the random and farthest-point selections.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Weight α of the cage Laplacian regularization (default: 0 with all
    /// vertices constrained — 1e-6 if some cage vertex weighs on no template
    /// vertex — and 0.01 otherwise).
    #[arg(long)]
    alpha: Option<f64>,
    /// Use the cotangent instead of the uniform cage Laplacian.
    #[arg(long)]
    cotangent: bool,
    /// Fewest weights kept per vertex in the compressed container when it
    /// stores them (harmonic, biharmonic or refined weights; mean value
    /// weights are recomputed from the rest cage and template).
    #[arg(long, default_value_t = 16)]
    keep_weights: usize,
    /// Coding of the cage trajectories in animation.ccq.
    #[arg(long, default_value = "pca", value_parser = ["quantized", "delta", "pca"])]
    compression: String,
    /// Error allowed to animation.ccq on the mesh: `2%` = the decoded
    /// E_RMS exceeds the fit's by at most 2 %; a plain number = by at most
    /// that many E_RMS units.
    #[arg(long, default_value = "2%")]
    compression_tolerance: String,
    /// Re-fit the weights from the data, alternating with the cage fits
    /// (sparse, non-negative, ≤ 8 local cage vertices per vertex).
    #[arg(long)]
    refine: bool,
    /// Most refinement iterations.
    #[arg(long, default_value_t = 50)]
    refine_iterations: usize,
    /// Capture folder (cameras + silhouettes, one frame per sequence
    /// frame): report the reconstruction's silhouette XOR error (§3.3.4).
    #[arg(long)]
    capture: Option<PathBuf>,
    /// Keep the automatic cage as built (no placement of its vertices to
    /// fit the animation).
    #[arg(long)]
    no_cage_fit: bool,
    /// How the automatic cage starts before its vertices are placed:
    /// `motion` decimates a finer automatic cage by the animation's fit
    /// error (slower, lower error), `geometric` is `cagecap autocage`'s
    /// cage, `auto` takes `motion` up to 80 cage vertices.
    #[arg(long, value_enum, default_value = "auto")]
    cage_start: CageStart,
    /// Most iterations of the cage placement (its effort; each takes one
    /// gradient of the fit error over the sampled template). Default: 10
    /// at 141 cage vertices and more, up to 60 for smaller cages
    /// (10 × (141 / N)²).
    #[arg(long)]
    cage_fit_iterations: Option<usize>,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    json: bool,
}

/// How the automatic cage of `convert` and `demo` starts before its
/// vertices are placed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum CageStart {
    /// `motion` up to [`StartOptions::AUTO_MAX_VERTICES`] cage vertices,
    /// `geometric` above.
    Auto,
    /// The automatic cage as `cagecap autocage` builds it.
    Geometric,
    /// A finer automatic cage decimated by the fit error of the animation
    /// ([`start_cage`]).
    Motion,
}

/// The automatic cage of `vertices` vertices around `template` for the
/// animation whose frame `i` is `frame(i)`: started as `start` says, then,
/// unless `iterations` is `Some(0)`, placed to fit the animation
/// ([`place_cage`] over `PlacementOptions::SAMPLES` farthest-point samples,
/// frames read once, in parallel; `None` is the default effort). Returns
/// the cage, the `cage_fit` report object when it was placed, and the
/// seconds spent starting and placing it.
pub(crate) fn automatic_animation_cage(
    template: &TriMesh,
    vertices: usize,
    start: CageStart,
    frame_count: usize,
    frame: &(dyn Fn(usize) -> Result<Vec<[f64; 3]>, String> + Sync),
    iterations: Option<usize>,
) -> Result<(Cage, Option<serde_json::Value>, [f64; 2]), String> {
    let clock = std::time::Instant::now();
    let iterations = iterations.unwrap_or(PlacementOptions::default_iterations(vertices));
    let motion = match start {
        CageStart::Auto => vertices <= StartOptions::AUTO_MAX_VERTICES,
        CageStart::Geometric => false,
        CageStart::Motion => true,
    } && frame_count >= 2;
    let fit = iterations > 0 && frame_count >= 2;
    if !motion && !fit {
        let (cage, _) = automatic_cage(template, &AutocageOptions::new(vertices))
            .map_err(|e| format!("autocage: {e}"))?;
        return Ok((cage, None, [clock.elapsed().as_secs_f64(), 0.0]));
    }
    let samples = placement_samples(template.positions(), PlacementOptions::SAMPLES);
    let sampled: Vec<Vec<[f64; 3]>> = (0..frame_count)
        .into_par_iter()
        .map(|i| {
            let f = frame(i)?;
            samples
                .indices
                .iter()
                .map(|&k| {
                    f.get(k).copied().ok_or_else(|| {
                        format!("frame {i} has {} vertices, the template more", f.len())
                    })
                })
                .collect()
        })
        .collect::<Result<_, String>>()?;
    let (cage, margin, start_json) = if motion {
        let residual = FitResidual::new(template.positions(), &samples, &sampled)
            .map_err(|e| e.to_string())?;
        let options = StartOptions::new(vertices);
        let (cage, r) = start_cage(template, &residual, &options).map_err(|e| e.to_string())?;
        let json = serde_json::json!({
            "kind": "motion",
            "fine_vertices": r.decimation.start_vertices,
            "evaluations": r.decimation.evaluations,
            "flips": r.decimation.flips,
            "objective_before": r.decimation.objective_before,
            "objective_after": r.decimation.objective_after,
        });
        (cage, r.margin, json)
    } else {
        let options = AutocageOptions::new(vertices);
        let (cage, report) =
            automatic_cage(template, &options).map_err(|e| format!("autocage: {e}"))?;
        let json = serde_json::json!({ "kind": "geometric" });
        (cage, options.margin * report.offset, json)
    };
    let seconds_start = clock.elapsed().as_secs_f64();
    if !fit {
        return Ok((cage, None, [seconds_start, 0.0]));
    }
    let placement = PlacementOptions { iterations, margin };
    let (placed, r) = place_cage(&cage, template.positions(), &samples, &sampled, &placement)
        .map_err(|e| format!("cage placement: {e}"))?;
    let json = serde_json::json!({
        "start": start_json,
        "iterations": r.iterations,
        "accepted": r.accepted,
        "evaluations": r.evaluations,
        "samples": r.samples,
        "rank": r.rank,
        "objective_before": r.objective_before,
        "objective_after": r.objective_after,
        "rejected": {
            "shape": r.rejected.shape,
            "intersection": r.rejected.intersection,
            "enclosure": r.rejected.enclosure,
            "no_decrease": r.rejected.no_decrease,
        },
        "seconds": r.seconds,
    });
    Ok((
        placed,
        Some(json),
        [seconds_start, clock.elapsed().as_secs_f64() - seconds_start],
    ))
}

pub(crate) fn parse_percent(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .trim_end_matches('%')
        .parse()
        .map_err(|_| format!("--constraints {s:?}: expected a percentage like 5%"))?;
    if !(v > 0.0 && v <= 100.0) {
        return Err(format!("--constraints {s:?}: must be in (0%, 100%]"));
    }
    Ok(v / 100.0)
}

/// How much E_RMS the compressed container may add (see
/// `--compression-tolerance`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum CompressionTolerance {
    /// A fraction of the fit's E_RMS (at least [`E_RMS_FLOOR`]).
    Relative(f64),
    /// E_RMS units.
    Absolute(f64),
}

/// The smallest E_RMS a relative tolerance allows (exact fits have E_RMS
/// ≈ 0): 10⁻³, i.e. an RMS of 5·10⁻⁷ of the bounding-box diagonal.
pub(crate) const E_RMS_FLOOR: f64 = 1e-3;

impl CompressionTolerance {
    /// `2%` or a plain positive number.
    pub(crate) fn parse(s: &str) -> Result<Self, String> {
        let bad = || {
            format!(
                "--compression-tolerance {s:?}: expected a percentage like 2% or a positive E_RMS like 0.1"
            )
        };
        let (text, relative) = match s.strip_suffix('%') {
            Some(t) => (t, true),
            None => (s, false),
        };
        let v: f64 = text.trim().parse().map_err(|_| bad())?;
        if !(v > 0.0 && v.is_finite()) {
            return Err(bad());
        }
        Ok(if relative {
            CompressionTolerance::Relative(v / 100.0)
        } else {
            CompressionTolerance::Absolute(v)
        })
    }

    /// The E_RMS allowed on top of a fit of E_RMS `e_rms`.
    pub(crate) fn e_rms(&self, e_rms: f64) -> f64 {
        match *self {
            CompressionTolerance::Relative(f) => (f * e_rms).max(E_RMS_FLOOR),
            CompressionTolerance::Absolute(e) => e,
        }
    }
}

pub fn run(args: Args) -> crate::CliResult {
    let start = std::time::Instant::now();
    let fraction = parse_percent(&args.constraints)?;
    let compression = compress::Coding::parse(&args.compression).map_err(|e| e.to_string())?;
    let compression_tolerance = CompressionTolerance::parse(&args.compression_tolerance)?;
    let selection = Selection::parse(&args.selection).map_err(|e| e.to_string())?;
    let seq = MeshSequence::open(&args.sequence).map_err(|e| e.to_string())?;
    let template = seq.template().clone();
    let capture = match &args.capture {
        Some(p) => {
            let c = cagecap_vision::capture::Capture::open(p).map_err(|e| e.to_string())?;
            if c.frame_count() < seq.len() {
                return Err(format!(
                    "{}: the capture has {} frames, fewer than the sequence's {}",
                    p.display(),
                    c.frame_count(),
                    seq.len()
                ));
            }
            Some(c)
        }
        None => None,
    };
    let frame = |i: usize| {
        seq.frame(i)
            .map(|m| m.positions().to_vec())
            .map_err(|e| e.to_string())
    };
    let mut cage_fit = None;
    let cage = match &args.cage {
        Some(p) => {
            let mesh = io::read_mesh(p).map_err(|e| e.to_string())?;
            Cage::new(mesh)
                .map_err(|e| format!("{}: {e}", p.display()))?
                .0
        }
        None => {
            let iterations = if args.no_cage_fit {
                Some(0)
            } else {
                args.cage_fit_iterations
            };
            let (cage, json, _) = automatic_animation_cage(
                &template,
                args.cage_vertices,
                args.cage_start,
                seq.len(),
                &frame,
                iterations,
            )?;
            cage_fit = json;
            cage
        }
    };
    eprintln!(
        "cagecap convert: {} frames, {} vertices, cage {} vertices",
        seq.len(),
        template.vertex_count(),
        cage.vertex_count()
    );
    let names: Vec<PathBuf> = (0..seq.len()).map(|i| file_name(seq.path(i))).collect();
    let settings = Settings {
        coords: args.coords.clone(),
        fraction,
        selection,
        seed: args.seed,
        alpha: args.alpha,
        cotangent: args.cotangent,
        keep_weights: args.keep_weights,
        compression,
        compression_tolerance,
        refine: args.refine.then_some(args.refine_iterations),
        capture,
        cage_fit,
    };
    let done = convert_to_folder(
        &template,
        &cage,
        &names,
        &frame,
        &settings,
        &args.output,
        start,
    )?;
    if args.json {
        println!("{}", done.report);
    } else {
        eprintln!(
            "cagecap convert: E_RMS {:.3} ({:.3} decoded from animation.ccq), max distance {:.4} of the diagonal, {} → {} bytes ({:.1}×), {:.2} s; written to {}",
            done.fidelity.e_rms,
            done.report["e_rms_decoded"].as_f64().unwrap_or(f64::NAN),
            done.fidelity.max_rel,
            done.bytes_raw,
            done.bytes_compressed,
            done.bytes_raw as f64 / done.bytes_compressed as f64,
            start.elapsed().as_secs_f64(),
            args.output.display()
        );
    }
    Ok(())
}

/// How [`convert_to_folder`] binds, selects constraints and fits.
pub(crate) struct Settings {
    /// `mvc`, `harmonic`, `biharmonic` or `bbw`.
    pub coords: String,
    /// Share of template vertices constrained, in (0, 1].
    pub fraction: f64,
    /// How constrained vertices are chosen.
    pub selection: Selection,
    /// Seed of the random and farthest-point selections.
    pub seed: u64,
    /// α of the cage Laplacian (default: 0 at 100 %, 0.01 otherwise).
    pub alpha: Option<f64>,
    /// Cotangent instead of uniform cage Laplacian.
    pub cotangent: bool,
    /// Weights kept per vertex in the compressed container.
    pub keep_weights: usize,
    /// Coding of the container's trajectories.
    pub compression: compress::Coding,
    /// E_RMS the container may add.
    pub compression_tolerance: CompressionTolerance,
    /// Refine the weights with at most this many iterations.
    pub refine: Option<usize>,
    /// A capture whose silhouettes the reconstruction is compared with
    /// (frame `i` of the capture ↔ frame `i` of the sequence; the capture
    /// may be longer).
    pub capture: Option<cagecap_vision::capture::Capture>,
    /// The `cage_fit` report object when the cage's vertices were placed
    /// to fit the animation ([`automatic_animation_cage`]).
    pub cage_fit: Option<serde_json::Value>,
}

/// What [`convert_to_folder`] wrote and measured.
pub(crate) struct Converted {
    /// The `report.json` object (also written to disk).
    pub report: serde_json::Value,
    /// Fidelity of the reconstruction against the input frames.
    pub fidelity: Fidelity,
    /// Constrained template vertices.
    pub constraints: usize,
    /// Size of the input as raw float32 positions.
    pub bytes_raw: usize,
    /// Size of `animation.ccq`.
    pub bytes_compressed: usize,
    /// Seconds spent binding (weights and `binding.ccb`).
    pub seconds_bind: f64,
    /// Seconds spent selecting constraints and factorizing the fit.
    pub seconds_factorize: f64,
    /// Seconds spent solving, reconstructing and writing the frames.
    pub seconds_frames: f64,
    /// Seconds spent writing `trajectories.npy` and `animation.ccq`.
    pub seconds_compress: f64,
}

/// The animation conversion of Savoye 2014, §3.3, into an output folder:
/// binds `template` to `cage` (weights `w_ij`, so `v_i = Σ_j w_ij c_j`),
/// selects the constrained vertices, factorizes the least squares
/// `min_C Σ_k ‖Σ_j w_kj c_j − v_k‖² + α ‖L_C C − δ‖²` (§2.3.1) once, then
/// solves and reconstructs the frames in parallel chunks of 32, streaming
/// them through `frame(i)` (positions of frame `i`, template connectivity).
/// Writes `meshes/<names>`, `cages/<names>`, `trajectories.npy`,
/// `binding.ccb`, `animation.ccq` and `report.json` (its `seconds` counted
/// from `start`) under `output`.
pub(crate) fn convert_to_folder(
    template: &TriMesh,
    cage: &Cage,
    names: &[PathBuf],
    frame: &(dyn Fn(usize) -> Result<Vec<[f64; 3]>, String> + Sync),
    settings: &Settings,
    output: &Path,
    start: std::time::Instant,
) -> Result<Converted, String> {
    let frame_count = names.len();
    if frame_count == 0 {
        return Err("the animation has no frames".into());
    }
    let stage = std::time::Instant::now();
    let (weights, kind, grid) = bind(cage, template, &settings.coords)?;
    for sub in ["meshes", "cages"] {
        std::fs::create_dir_all(output.join(sub))
            .map_err(|e| format!("{}: {e}", output.join(sub).display()))?;
    }
    let seconds_bind = stage.elapsed().as_secs_f64();

    let stage = std::time::Instant::now();
    let deviation = if settings.selection == Selection::Deviation {
        let topo = Topology::new(template);
        let mut dev = EdgeLengthDeviation::new(&topo);
        for i in 0..frame_count {
            dev.add_frame(&frame(i)?).map_err(|e| e.to_string())?;
        }
        Some(dev.finish().1)
    } else {
        None
    };
    let constraints = select_constraints(
        template.positions(),
        settings.fraction,
        settings.selection,
        settings.seed,
        deviation.as_deref(),
    )
    .map_err(|e| e.to_string())?;
    let alpha = settings.alpha.unwrap_or(if settings.fraction < 1.0 {
        0.01
    } else if every_cage_vertex_moves(&weights, &constraints) {
        0.0
    } else {
        // Local coordinates (harmonic, sparsified) can leave a cage vertex
        // with no weight on any template vertex: only the Laplacian places it.
        UNINFLUENCED_ALPHA
    });
    let laplacian = if settings.cotangent {
        CageLaplacian::Cotangent
    } else {
        CageLaplacian::Uniform
    };
    let fit = CageFit::for_vertices(
        &weights,
        &constraints,
        cage.mesh(),
        FitOptions { alpha, laplacian },
    )
    .map_err(|e| e.to_string())?;
    let seconds_factorize = stage.elapsed().as_secs_f64();

    let stage = std::time::Instant::now();
    let mut refined: Option<(Refinement, Vec<Vec<[f64; 3]>>)> = None;
    if let Some(iterations) = settings.refine {
        let all: Vec<Vec<[f64; 3]>> = (0..frame_count)
            .into_par_iter()
            .map(frame)
            .collect::<Result<_, _>>()?;
        let options = RefineOptions {
            max_iterations: iterations,
            fit: FitOptions {
                alpha: alpha.max(RefineOptions::default().fit.alpha),
                laplacian,
            },
            ..RefineOptions::default()
        };
        let bar = indicatif::ProgressBar::new(iterations as u64);
        let r = refine(
            template,
            cage.mesh(),
            &weights,
            &constraints,
            &all,
            &options,
            &mut |i, e| {
                bar.set_position(i as u64);
                bar.set_message(format!("E_RMS {e:.3}"));
            },
        )
        .map_err(|e| e.to_string())?;
        bar.finish_and_clear();
        refined = Some((r, all));
    }
    let seconds_refine = stage.elapsed().as_secs_f64();
    let (weights, sparsify) = match &refined {
        Some((r, _)) => (
            Weights::Sparse(r.weights.clone()),
            RefineOptions::default().handles as u32,
        ),
        None => (weights, 0),
    };
    let binding = Binding {
        rest_cage: cage.clone(),
        template: template.clone(),
        weights,
        face_weights: None,
        kind,
        grid,
        sparsify,
    };
    binding
        .save(output.join("binding.ccb"))
        .map_err(|e| e.to_string())?;
    let weights = &binding.weights;
    let playback = PlaybackWeights::new(weights).map_err(|e| e.to_string())?;

    let stage = std::time::Instant::now();
    let bar = indicatif::ProgressBar::new(frame_count as u64);
    let mut acc = FidelityAccumulator::new(template).map_err(|e| e.to_string())?;
    let mut trajectory: Vec<f32> = Vec::with_capacity(frame_count * cage.vertex_count() * 3);
    let mut cages_all: Vec<Vec<[f64; 3]>> = Vec::with_capacity(frame_count);
    let mut xor_percent: Vec<f64> = Vec::new();
    let chunk = 32;
    for first in (0..frame_count).step_by(chunk) {
        let idx: Vec<usize> = (first..(first + chunk).min(frame_count)).collect();
        let (frames, cages) = match &refined {
            Some((r, all)) => (
                all[idx[0]..=idx[idx.len() - 1]].to_vec(),
                r.cages[idx[0]..=idx[idx.len() - 1]].to_vec(),
            ),
            None => {
                let frames: Vec<Vec<[f64; 3]>> = idx
                    .par_iter()
                    .map(|&i| frame(i))
                    .collect::<Result<_, _>>()?;
                let cages =
                    convert_frames(&fit, &constraints, &frames).map_err(|e| e.to_string())?;
                (frames, cages)
            }
        };
        let recon32 = reconstruct_frames_f32(&playback, &cages).map_err(|e| e.to_string())?;
        let recon: Vec<Vec<[f64; 3]>> = recon32
            .par_iter()
            .map(|r| r.iter().map(|p| p.map(f64::from)).collect())
            .collect();
        if let Some(capture) = &settings.capture {
            for (k, &i) in idx.iter().enumerate() {
                let masks = capture.masks(i).map_err(|e| e.to_string())?;
                let mesh = TriMesh::new(recon[k].clone(), template.triangles().to_vec())
                    .map_err(|e| e.to_string())?;
                let err = silhouette_error(&mesh, capture.cameras(), &masks)
                    .map_err(|e| format!("{}: frame {i}: {e}", capture.dir().display()))?;
                xor_percent.push(err.percent);
            }
        }
        for (k, &i) in idx.iter().enumerate() {
            acc.add_frame(&frames[k], &recon[k])
                .map_err(|e| e.to_string())?;
            write_obj_f32(
                &output.join("meshes").join(&names[i]),
                &recon32[k],
                template.triangles(),
            )?;
            write_obj(
                &output.join("cages").join(&names[i]),
                cages[k].clone(),
                cage.triangles(),
            )?;
            trajectory.extend(cages[k].iter().flatten().map(|&v| v as f32));
        }
        cages_all.extend(cages);
        bar.inc(idx.len() as u64);
    }
    bar.finish_and_clear();
    let seconds_frames = stage.elapsed().as_secs_f64();

    let stage = std::time::Instant::now();
    io::npy::write_npy(
        output.join("trajectories.npy"),
        &[frame_count, cage.vertex_count(), 3],
        &trajectory,
    )
    .map_err(|e| e.to_string())?;
    // The container may add `tolerance_e_rms` to the fit's E_RMS: by the
    // triangle inequality, a mesh RMS of tolerance · diag / 2000 from the fit.
    let fid = acc.finish();
    let tolerance_e_rms = settings.compression_tolerance.e_rms(fid.e_rms);
    let max_rms = tolerance_e_rms * bounding_box_diagonal(template.positions()) / 2000.0;
    // Mean value weights are recomputed by the decoder from the rest cage
    // and template (exact, and smaller than sparsified weights); any other
    // weights are stored sparsified.
    let weight_coding = if binding.kind == CoordinateKind::MeanValue && refined.is_none() {
        compress::WeightCoding::MeanValue {
            rest_cage: cage,
            points: template.positions(),
        }
    } else {
        compress::WeightCoding::Sparse {
            keep: settings.keep_weights,
        }
    };
    let encoded = compress::encode(
        &cages_all,
        weights,
        weight_coding,
        settings.compression,
        max_rms,
    )
    .map_err(|e| format!("animation.ccq: {e}"))?;
    let packed = &encoded.bytes;
    // E_RMS of the animation as decoded from the container (sparsified,
    // quantized weights and coded trajectories) against the input frames.
    let unpacked = compress::decode(packed).map_err(|e| e.to_string())?;
    let decoded_weights = unpacked.weights;
    let mut acc_decoded = FidelityAccumulator::new(template).map_err(|e| e.to_string())?;
    for first in (0..frame_count).step_by(chunk) {
        let idx: Vec<usize> = (first..(first + chunk).min(frame_count)).collect();
        let frames: Vec<Vec<[f64; 3]>> = match &refined {
            Some((_, all)) => all[idx[0]..=idx[idx.len() - 1]].to_vec(),
            None => idx
                .par_iter()
                .map(|&i| frame(i))
                .collect::<Result<_, _>>()?,
        };
        let recon = reconstruct_frames(
            &decoded_weights,
            &unpacked.cages[idx[0]..=idx[idx.len() - 1]],
        )
        .map_err(|e| e.to_string())?;
        for (f, r) in frames.iter().zip(&recon) {
            acc_decoded.add_frame(f, r).map_err(|e| e.to_string())?;
        }
    }
    let e_rms_decoded = acc_decoded.finish().e_rms;
    let packed_path = output.join("animation.ccq");
    io::write_atomic(&packed_path, |w| w.write_all(packed)).map_err(|e| e.to_string())?;
    let seconds_compress = stage.elapsed().as_secs_f64();
    let bytes_raw = frame_count * template.vertex_count() * 3 * 4;
    let mut report = serde_json::json!({
        "frames": fid.frames,
        "vertices": fid.vertices,
        "cage_vertices": cage.vertex_count(),
        "constraints": constraints.len(),
        "coords": settings.coords,
        "alpha": alpha,
        "per_frame_floats": cage.vertex_count() * 3,
        "e_rms": fid.e_rms,
        "mean_rel": fid.mean_rel,
        "max_rel": fid.max_rel,
        "edge_length_variation": fid.edge_length_variation,
        "volume_change_rms": fid.volume_change_rms,
        "seconds": start.elapsed().as_secs_f64(),
        "stage_seconds": {
            "bind": seconds_bind,
            "factorize": seconds_factorize,
            "frames": seconds_frames,
            "compress": seconds_compress,
        },
        "bytes_raw": bytes_raw,
        "bytes_compressed": packed.len(),
        "compression_ratio": bytes_raw as f64 / packed.len() as f64,
        "compression_coding": settings.compression.name(),
        "compression_tolerance_e_rms": tolerance_e_rms,
        "compression_rank": encoded.rank,
        "bytes_trajectories_compressed": unpacked.trajectory_bytes,
        "bytes_weights_compressed": unpacked.weight_bytes,
        "e_rms_decoded": e_rms_decoded,
    });
    if !xor_percent.is_empty() {
        report["xor_percent"] = (xor_percent.iter().sum::<f64>() / xor_percent.len() as f64).into();
        report["xor_percent_max"] = xor_percent.iter().copied().fold(0.0, f64::max).into();
    }
    if let Some(c) = &settings.cage_fit {
        report["cage_fit"] = c.clone();
    }
    if let Some((r, _)) = &refined {
        report["e_rms_before_refine"] = r.e_rms[0].into();
        report["refine_iterations"] = (r.e_rms.len() - 1).into();
        report["refine_best_iteration"] = r.best_iteration.into();
        report["refine_e_rms"] = r.e_rms.clone().into();
        report["refine_handles"] = RefineOptions::default().handles.into();
        report["stage_seconds"]["refine"] = seconds_refine.into();
    }
    let text = serde_json::to_string_pretty(&report).expect("JSON of numbers");
    io::write_atomic(output.join("report.json"), |w| w.write_all(text.as_bytes()))
        .map_err(|e| e.to_string())?;
    Ok(Converted {
        report,
        fidelity: fid,
        constraints: constraints.len(),
        bytes_raw,
        bytes_compressed: packed.len(),
        seconds_bind,
        seconds_factorize,
        seconds_frames,
        seconds_compress,
    })
}

fn bind(
    cage: &Cage,
    template: &TriMesh,
    coords: &str,
) -> Result<(Weights, CoordinateKind, u32), String> {
    let p = template.positions();
    Ok(match coords {
        "mvc" => (
            Weights::Dense(mean_value_coordinates(cage, p)),
            CoordinateKind::MeanValue,
            0,
        ),
        "harmonic" | "biharmonic" | "bbw" => {
            let opts = GridOptions::default();
            let (solved, kind) = match coords {
                "harmonic" => (
                    harmonic_coordinates(cage, p, &opts),
                    CoordinateKind::Harmonic,
                ),
                "biharmonic" => (
                    biharmonic_coordinates(cage, p, &opts),
                    CoordinateKind::Biharmonic,
                ),
                _ => (
                    bounded_biharmonic_weights(cage, p, &opts),
                    CoordinateKind::BoundedBiharmonic,
                ),
            };
            let (w, _) = solved.map_err(|e| e.to_string())?;
            (Weights::Dense(w), kind, opts.resolution as u32)
        }
        other => {
            return Err(format!(
                "--coords {other:?}: use mvc, harmonic, biharmonic or bbw"
            ));
        }
    })
}

fn file_name(p: &Path) -> PathBuf {
    let mut name = PathBuf::from(p.file_name().unwrap_or_default());
    // Outputs are OBJ whatever the input format.
    name.set_extension("obj");
    name
}

fn write_obj(path: &Path, positions: Vec<[f64; 3]>, triangles: &[[u32; 3]]) -> crate::CliResult {
    let mesh = TriMesh::new(positions, triangles.to_vec())
        .map_err(|e| format!("{}: {e}", path.display()))?;
    io::write_mesh(path, &mesh).map_err(|e| e.to_string())
}

/// Writes an f32 reconstruction as OBJ text: each coordinate in the
/// shortest decimal that reads back as the same `f32`.
fn write_obj_f32(path: &Path, positions: &[[f32; 3]], triangles: &[[u32; 3]]) -> crate::CliResult {
    io::write_atomic(path, |w| {
        for p in positions {
            writeln!(w, "v {} {} {}", p[0], p[1], p[2])?;
        }
        for t in triangles {
            writeln!(w, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1)?;
        }
        Ok(())
    })
    .map_err(|e| e.to_string())
}

/// Default α with every vertex constrained when some cage vertex weighs on
/// no template vertex: small enough to leave the data fit unchanged (≈ 1 %
/// of E_RMS on horse-gallop), large enough to place those vertices by the
/// cage Laplacian instead of failing as undetermined.
const UNINFLUENCED_ALPHA: f64 = 1e-6;

/// Whether every cage vertex has a nonzero weight on at least one of the
/// constrained template `vertices` (otherwise the α = 0 fit is singular).
fn every_cage_vertex_moves(weights: &Weights, vertices: &[usize]) -> bool {
    let mut moved = vec![false; weights.cols()];
    for &v in vertices {
        match weights {
            Weights::Dense(d) => {
                for (m, &w) in moved.iter_mut().zip(d.row(v)) {
                    *m |= w != 0.0;
                }
            }
            Weights::Sparse(s) => {
                let (cols, ws) = s.row(v);
                for (&c, &w) in cols.iter().zip(ws) {
                    moved[c as usize] |= w != 0.0;
                }
            }
        }
    }
    moved.into_iter().all(|m| m)
}

#[cfg(test)]
mod tests {
    use super::*;
    use cagecap_cage::{DenseWeights, SparseWeights};

    #[test]
    fn a_cage_vertex_without_weight_on_the_constraints_is_detected() {
        // 3 points × 3 cage vertices; cage vertex 2 weighs only on point 2.
        let dense = Weights::Dense(DenseWeights {
            rows: 3,
            cols: 3,
            values: vec![0.5, 0.5, 0.0, 1.0, 0.0, 0.0, 0.0, 0.2, 0.8],
        });
        assert!(every_cage_vertex_moves(&dense, &[0, 2]));
        assert!(!every_cage_vertex_moves(&dense, &[0, 1]));
        let sparse = Weights::Sparse(SparseWeights {
            rows: 3,
            cols: 3,
            row_start: vec![0, 2, 3, 5],
            col_index: vec![0, 1, 0, 1, 2],
            values: vec![0.5, 0.5, 1.0, 0.2, 0.8],
        });
        assert!(every_cage_vertex_moves(&sparse, &[1, 2]));
        assert!(!every_cage_vertex_moves(&sparse, &[0, 1]));
    }
}
