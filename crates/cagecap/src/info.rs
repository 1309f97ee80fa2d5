//! `cagecap info <mesh> [--json]`.

use cagecap_geom::topology::Topology;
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

/// Prints size, area, volume, bounding box and topology (closed = every edge
/// shared by exactly two faces; manifold = edge- and vertex-manifold;
/// components = vertex-connected pieces, trimesh's `body_count`; genus =
/// total genus, `null` unless closed, manifold and oriented).
pub fn run(args: Args) -> crate::CliResult {
    let mesh = io::read_mesh(&args.mesh).map_err(|e| e.to_string())?;
    let topology = Topology::new(&mesh);
    let (lo, hi) = geometry::bounding_box(mesh.positions());
    let summary = serde_json::json!({
        "vertices": mesh.vertex_count(),
        "faces": mesh.face_count(),
        "area": geometry::surface_area(&mesh),
        "volume": geometry::signed_volume(&mesh),
        "bbox_min": lo,
        "bbox_max": hi,
        "diagonal": geometry::bounding_box_diagonal(mesh.positions()),
        "closed": topology.is_closed(),
        "manifold": topology.is_manifold(),
        "components": topology.component_count(),
        "genus": topology.genus(),
    });
    if args.json {
        println!("{summary}");
    } else {
        eprintln!("{}", args.mesh.display());
        if let Some(map) = summary.as_object() {
            for (k, v) in map {
                eprintln!("  {k:<11} {v}");
            }
        }
    }
    Ok(())
}
