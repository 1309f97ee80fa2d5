//! `cagecap demo [-o out/demo] [--frames N] [--cage-vertices N]
//! [--constraints 100%|5%|1%] [--refine] [--json]`: the main job on the embedded
//! synthetic performer, end to end and in memory.
//!
//! 1. The default performer of cagecap-synth (about 10 000 vertices, seed 0)
//!    plays its medley motion at 30 fps (skinning plus secondary dynamics);
//!    frames stay in memory, no capture is rendered.
//! 2. Its rest template gets an automatic cage (voxelize–decimate–push,
//!    about 141 vertices) bound with mean value coordinates (Ju, Schaefer &
//!    Warren 2005; book §2.2).
//! 3. The whole animation is converted into a cage animation (book §3.3)
//!    by [`crate::convert::convert_to_folder`], the same code and output
//!    layout as `cagecap convert`: `meshes/`, `cages/`, `trajectories.npy`,
//!    `binding.ccb`, `animation.ccq` and `report.json`.
//!
//! A fidelity and timing summary goes to stderr; `--json` prints the report
//! (with the demo's stage timings) as one JSON object on stdout.

use crate::convert::{Settings, convert_to_folder, parse_percent};
use cagecap_cage::{AutocageOptions, automatic_cage};
use cagecap_register::selection::Selection;
use cagecap_synth::motion::{Motion, MotionParams, animate};
use cagecap_synth::performer::{Preset, performer, secondary_dynamics};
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
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// Frames per second of the performance.
const FPS: f64 = 30.0;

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

    let stage = Instant::now();
    let template = perf.template;
    let (cage, _) = automatic_cage(&template, &AutocageOptions::new(args.cage_vertices))
        .map_err(|e| format!("autocage: {e}"))?;
    let seconds_autocage = stage.elapsed().as_secs_f64();
    eprintln!(
        "cagecap demo: performer of {} vertices, {} frames (medley), cage of {} vertices",
        template.vertex_count(),
        frames.len(),
        cage.vertex_count()
    );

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
        refine: args.refine.then_some(50),
        capture: None,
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
        report["seconds"] = total.into();
        println!("{report}");
    }
    eprintln!(
        "  fidelity: E_RMS {:.3}, mean {:.5} / max {:.5} of the diagonal, {} of {} vertices constrained\n  \
         cage: {} vertices, {} floats per frame; {} → {} bytes ({:.1}× compression)\n  \
         seconds: synth {:.2}, autocage {:.2}, bind {:.2}, factorize {:.2}, frames {:.2}, compress {:.2}, total {:.2}\n  \
         written to {}",
        fid.e_rms,
        fid.mean_rel,
        fid.max_rel,
        done.constraints,
        template.vertex_count(),
        cage.vertex_count(),
        cage.vertex_count() * 3,
        done.bytes_raw,
        done.bytes_compressed,
        done.bytes_raw as f64 / done.bytes_compressed as f64,
        seconds_synth,
        seconds_autocage,
        done.seconds_bind,
        done.seconds_factorize,
        done.seconds_frames,
        done.seconds_compress,
        total,
        args.output.display()
    );
    Ok(())
}
