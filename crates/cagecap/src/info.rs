//! `cagecap info <mesh> [--json]`.

use cagecap_geom::{geometry, io};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Mesh file (.obj, .ply, .off).
    mesh: PathBuf,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> crate::CliResult {
    let mesh = io::read_mesh(&args.mesh).map_err(|e| e.to_string())?;
    let (lo, hi) = geometry::bounding_box(mesh.positions());
    let summary = serde_json::json!({
        "vertices": mesh.vertex_count(),
        "faces": mesh.face_count(),
        "area": geometry::surface_area(&mesh),
        "volume": geometry::signed_volume(&mesh),
        "bbox_min": lo,
        "bbox_max": hi,
        "diagonal": geometry::bounding_box_diagonal(mesh.positions()),
    });
    if args.json {
        println!("{summary}");
    } else {
        eprintln!("{}", args.mesh.display());
        for (k, v) in summary.as_object().unwrap() {
            eprintln!("  {k:<11} {v}");
        }
    }
    Ok(())
}
