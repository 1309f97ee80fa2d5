//! `cagecap synth`: synthetic multi-view captures with ground truth, from a
//! mesh sequence or from the procedural performer (cagecap-synth).

use cagecap_synth::capture::{
    CaptureOptions, CaptureSummary, FrameRange, PerformerOptions, synth_from_sequence,
    synth_performer,
};
use cagecap_synth::motion::Motion;
use cagecap_synth::performer::Preset;
use cagecap_synth::rig::RigSpec;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Render this folder of mesh frames (natural order) instead of the performer.
    #[arg(long, value_name = "FOLDER")]
    from_sequence: Option<PathBuf>,
    /// Output capture folder.
    #[arg(short, long)]
    output: PathBuf,
    /// Performer preset: tiny (tests) or default (demo).
    #[arg(long, default_value = "default")]
    preset: String,
    /// Frames: a count N for the performer, a range a..b (or a..=b, a..) of
    /// positions for a sequence.
    #[arg(long)]
    frames: Option<String>,
    /// Performer seed (proportions, colours, motion amplitude; 0 = nominal).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Performer motion: walk, kick, spin or medley.
    #[arg(long, default_value = "medley")]
    motion: String,
    /// Number of cameras (default: 8, tiny preset 4).
    #[arg(long)]
    cameras: Option<usize>,
    /// Image size WxH (default: 1600x1200, tiny preset 320x240).
    #[arg(long)]
    size: Option<String>,
    /// Up axis of a sequence: x, y or z (the ring of cameras turns about it).
    #[arg(long, default_value = "y")]
    up: String,
    /// Skip the shaded colour images (silhouettes only).
    #[arg(long)]
    no_images: bool,
    /// Skip the performer's cage.
    #[arg(long)]
    no_cage: bool,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("--size {s:?}: write WIDTHxHEIGHT, e.g. 1600x1200"))?;
    let p = |t: &str| {
        t.trim()
            .parse::<u32>()
            .map_err(|_| format!("--size {s:?}: {t:?} is not a pixel count"))
    };
    Ok((p(w)?, p(h)?))
}

pub fn run(args: Args) -> crate::CliResult {
    let preset = Preset::parse(&args.preset)
        .ok_or_else(|| format!("--preset {:?}: expected tiny or default", args.preset))?;
    let (mut w, mut h) = preset.size();
    if let Some(s) = &args.size {
        (w, h) = parse_size(s)?;
    }
    let mut rig = RigSpec::new(args.cameras.unwrap_or(preset.cameras()), w, h);
    rig.up = match args.up.as_str() {
        "x" => [1.0, 0.0, 0.0],
        "y" => [0.0, 1.0, 0.0],
        "z" => [0.0, 0.0, 1.0],
        other => return Err(format!("--up {other:?}: expected x, y or z")),
    };
    let capture = CaptureOptions {
        rig,
        images: !args.no_images,
    };
    let last = std::sync::atomic::AtomicUsize::new(0);
    let progress = |done: usize, total: usize| {
        let pct = done * 10 / total.max(1);
        if last.fetch_max(pct, std::sync::atomic::Ordering::Relaxed) < pct {
            eprintln!("synth: {}% ({done}/{total})", pct * 10);
        }
    };
    let start = std::time::Instant::now();
    let summary: CaptureSummary = if let Some(input) = &args.from_sequence {
        let range = match &args.frames {
            Some(f) => FrameRange::parse(f).map_err(|e| e.to_string())?,
            None => FrameRange::ALL,
        };
        synth_from_sequence(input, &args.output, range, &capture, &progress)
            .map_err(|e| e.to_string())?
    } else {
        let mut opts = PerformerOptions::new(preset);
        opts.frames = match &args.frames {
            Some(f) => Some(
                f.parse()
                    .map_err(|_| format!("--frames {f:?}: the performer takes a frame count"))?,
            ),
            None => None,
        };
        opts.seed = args.seed;
        opts.motion = Motion::parse(&args.motion).ok_or_else(|| {
            format!(
                "--motion {:?}: expected walk, kick, spin or medley",
                args.motion
            )
        })?;
        opts.capture = capture;
        opts.cage = !args.no_cage;
        synth_performer(&args.output, &opts, &progress).map_err(|e| e.to_string())?
    };
    let seconds = start.elapsed().as_secs_f64();
    let json = serde_json::json!({
        "output": args.output.display().to_string(),
        "frames": summary.frames.len(),
        "first_frame": summary.frames.first(),
        "cameras": summary.cameras,
        "vertices": summary.vertices,
        "faces": summary.faces,
        "coverage": summary.coverage,
        "files": summary.files,
        "seconds": seconds,
    });
    if args.json {
        println!("{json}");
    } else {
        eprintln!(
            "synth: wrote {} frames x {} cameras ({} vertices) to {} in {seconds:.2} s",
            summary.frames.len(),
            summary.cameras.len(),
            summary.vertices,
            args.output.display()
        );
    }
    Ok(())
}
