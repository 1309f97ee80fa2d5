//! `cagecap autocage <mesh> --vertices N -o cage.obj [--json]`.

use cagecap_cage::{AutocageOptions, automatic_cage};
use cagecap_geom::io;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Template mesh (.obj).
    mesh: PathBuf,
    /// Target number of cage vertices (about 30 to 400; the result is within 15%).
    #[arg(long, short = 'n', default_value_t = 141)]
    vertices: usize,
    /// Initial offset from the template, as a fraction of its bounding-box diagonal.
    #[arg(long)]
    offset: Option<f64>,
    /// Output cage (.obj).
    #[arg(short, long)]
    output: PathBuf,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> crate::CliResult {
    let mesh = io::read_mesh(&args.mesh).map_err(|e| e.to_string())?;
    let start = std::time::Instant::now();
    let mut options = AutocageOptions::new(args.vertices);
    options.offset = args.offset;
    let (cage, rep) =
        automatic_cage(&mesh, &options).map_err(|e| format!("{}: {e}", args.mesh.display()))?;
    let seconds = start.elapsed().as_secs_f64();
    io::write_mesh(&args.output, cage.mesh()).map_err(|e| e.to_string())?;
    let summary = serde_json::json!({
        "vertices": rep.vertices,
        "faces": rep.faces,
        "encloses_all": rep.encloses_all,
        "min_margin": rep.min_margin,
        "self_intersections": rep.self_intersections,
        "volume_ratio": rep.volume_ratio,
        "mean_distance": rep.mean_distance,
        "seconds": seconds,
    });
    if args.json {
        println!("{summary}");
    } else {
        eprintln!(
            "{}: {} vertices, {} faces, encloses all, margin {:.4}, volume {:.2}× the mesh, {:.2} s",
            args.output.display(),
            rep.vertices,
            rep.faces,
            rep.min_margin,
            rep.volume_ratio,
            seconds
        );
    }
    Ok(())
}
