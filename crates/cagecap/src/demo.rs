//! `cagecap demo [-o out/demo] [--frames N] [--cage-vertices N]
//! [--constraints 100%|5%|1%] [--refine] [--no-cage-fit] [--json]`: the main job on the embedded
//! synthetic performer, end to end and in memory.
//!
//! 1. The default performer of cagecap-synth (about 10 000 vertices, seed 0)
//!    plays its medley motion at 30 fps (skinning plus secondary dynamics);
//!    frames stay in memory. A capture of its silhouettes is written to
//!    `capture/` (cagecap-synth's ring rig, [`DEMO_CAMERAS`] cameras of
//!    [`DEMO_SIZE`] pixels, every frame, no colour images: smaller than the
//!    preset's 8 × 1600×1200 to keep the demo well under a minute).
//! 2. Its rest template gets an automatic cage (voxelize–decimate–push,
//!    about 141 vertices) bound with mean value coordinates (Ju, Schaefer &
//!    Warren 2005; book §2.2), its vertices placed to fit the animation
//!    first (`cagecap convert`'s cage placement; `--no-cage-fit` skips it).
//! 3. The whole animation is converted into a cage animation (book §3.3)
//!    by [`crate::convert::convert_to_folder`], the same code and output
//!    layout as `cagecap convert`: `meshes/`, `cages/`, `trajectories.npy`,
//!    `binding.ccb`, `animation.ccq` and `report.json`; every converted
//!    frame is rendered by the capture's cameras against its silhouettes,
//!    so the report has the silhouette error `xor_percent` (§3.3.4).
//!
//! A fidelity and timing summary goes to stderr; `--json` prints the report
//! (with the demo's stage timings) as one JSON object on stdout.

use crate::convert::{
    CageStart, CompressionTolerance, Settings, automatic_animation_cage, convert_to_folder,
    parse_percent,
};
use cagecap_register::compress::Coding;
use cagecap_register::selection::Selection;
use cagecap_synth::capture::{clay_albedo, write_capture};
use cagecap_synth::motion::{Motion, MotionParams, animate};
use cagecap_synth::performer::{Preset, performer, secondary_dynamics};
use cagecap_synth::rig::{RigSpec, fit_ring_rig};
use rayon::prelude::*;
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args)]
pub struct Args {
    /// Output folder.
    #[arg(short, long, default_value = "out/demo")]
    output: PathBuf,
    /// Frames of the performance (default: the default preset's 60).
    #[arg(long)]
    frames: Option<usize>,
    /// Target vertex count of the automatic cage.
    #[arg(long, default_value_t = 141)]
    cage_vertices: usize,
    /// Share of template vertices constrained (farthest-point sampling
    /// below 100%), e.g. 100%, 5%, 1%.
    #[arg(long, default_value = "100%")]
    constraints: String,
    /// Re-fit the weights from the animation (see `cagecap convert --refine`).
    #[arg(long)]
    refine: bool,
    /// Keep the automatic cage as built (see `cagecap convert --no-cage-fit`).
    #[arg(long)]
    no_cage_fit: bool,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// Frames per second of the performance.
const FPS: f64 = 30.0;

/// Cameras of the demo's capture.
pub const DEMO_CAMERAS: usize = 4;

/// Image size of the demo's capture.
pub const DEMO_SIZE: (u32, u32) = (800, 600);

pub fn run(args: Args) -> crate::CliResult {
    let start = Instant::now();
    let fraction = parse_percent(&args.constraints)?;
    let preset = Preset::Default;
    let frame_count = args.frames.unwrap_or(preset.frames());
    if !(1..=10_000).contains(&frame_count) {
        return Err(format!("--frames {frame_count}: ask for 1 to 10 000"));
    }

    let stage = Instant::now();
    let perf = performer(preset.vertices(), 0).map_err(|e| format!("performer: {e}"))?;
    let params = MotionParams {
        hip_height: perf.rest_pose.root_translation[1],
        fps: FPS,
        frames: frame_count,
        amplitude: 1.0,
    };
    let poses = animate(Motion::Medley, &params);
    let states = secondary_dynamics(&poses, FPS);
    let frames: Vec<Vec<[f64; 3]>> = poses
        .par_iter()
        .zip(states.par_iter())
        .map(|(p, s)| perf.deform(p, s))
        .collect();
    let seconds_synth = stage.elapsed().as_secs_f64();

    let template = perf.template;
    let (cage, cage_fit, [seconds_autocage, seconds_cage_fit]) = automatic_animation_cage(
        &template,
        args.cage_vertices,
        CageStart::Auto,
        frames.len(),
        &|i| Ok(frames[i].clone()),
        args.no_cage_fit.then_some(0),
    )?;
    eprintln!(
        "cagecap demo: performer of {} vertices, {} frames (medley), cage of {} vertices",
        template.vertex_count(),
        frames.len(),
        cage.vertex_count()
    );

    // The capture the reconstruction is compared with (§3.3.4).
    let stage = Instant::now();
    let rig = RigSpec::new(DEMO_CAMERAS, DEMO_SIZE.0, DEMO_SIZE.1);
    let cameras = fit_ring_rig(&frames, &rig).map_err(|e| format!("rig: {e}"))?;
    let capture_dir = args.output.join("capture");
    let indexed: Vec<(usize, Vec<[f64; 3]>)> = frames.iter().cloned().enumerate().collect();
    write_capture(
        &capture_dir,
        &template,
        &indexed,
        &clay_albedo(&template),
        &cameras,
        false,
        &|_, _| {},
    )
    .map_err(|e| format!("capture: {e}"))?;
    drop(indexed);
    let capture = cagecap_vision::capture::Capture::open(&capture_dir)
        .map_err(|e| format!("capture: {e}"))?;
    let seconds_capture = stage.elapsed().as_secs_f64();

    let names: Vec<PathBuf> = (0..frames.len())
        .map(|f| PathBuf::from(format!("{f:06}.obj")))
        .collect();
    let frame = |i: usize| Ok(frames[i].clone());
    let settings = Settings {
        coords: "mvc".into(),
        fraction,
        selection: Selection::Farthest,
        seed: 1,
        alpha: None,
        cotangent: false,
        keep_weights: 16,
        compression: Coding::DEFAULT,
        compression_tolerance: CompressionTolerance::Relative(0.02),
        refine: args.refine.then_some(50),
        capture: Some(capture),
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
    let total = start.elapsed().as_secs_f64();
    let fid = &done.fidelity;
    if args.json {
        let mut report = done.report.clone();
        report["output"] = args.output.display().to_string().into();
        report["stage_seconds"]["synth"] = seconds_synth.into();
        report["stage_seconds"]["autocage"] = seconds_autocage.into();
        report["stage_seconds"]["cage_fit"] = seconds_cage_fit.into();
        report["stage_seconds"]["capture"] = seconds_capture.into();
        report["seconds"] = total.into();
        println!("{report}");
    }
    let number = |key: &str| done.report[key].as_f64().unwrap_or(f64::NAN);
    eprintln!(
        "  fidelity: E_RMS {:.3}, mean {:.5} / max {:.5} of the diagonal, {} of {} vertices constrained\n  \
         silhouettes: {:.3} % XOR (mean over {} frames × {} cameras, max {:.3} %)\n  \
         cage: {} vertices, {} floats per frame; {} → {} bytes ({:.1}× compression, E_RMS {:.3} decoded)\n  \
         seconds: synth {:.2}, autocage {:.2}, cage fit {:.2}, capture {:.2}, bind {:.2}, factorize {:.2}, frames {:.2}, compress {:.2}, total {:.2}\n  \
         written to {}",
        fid.e_rms,
        fid.mean_rel,
        fid.max_rel,
        done.constraints,
        template.vertex_count(),
        number("xor_percent"),
        frames.len(),
        DEMO_CAMERAS,
        number("xor_percent_max"),
        cage.vertex_count(),
        cage.vertex_count() * 3,
        done.bytes_raw,
        done.bytes_compressed,
        done.bytes_raw as f64 / done.bytes_compressed as f64,
        number("e_rms_decoded"),
        seconds_synth,
        seconds_autocage,
        seconds_cage_fit,
        seconds_capture,
        done.seconds_bind,
        done.seconds_factorize,
        done.seconds_frames,
        done.seconds_compress,
        total,
        args.output.display()
    );
    Ok(())
}
