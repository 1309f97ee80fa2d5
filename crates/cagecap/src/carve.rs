//! `cagecap carve <capture> --frame F [--resolution 128] -o hull.obj [--points points.ply] [--json]`.

use cagecap_geom::io::{self, ply};
use cagecap_geom::topology::Topology;
use cagecap_vision::surface::SmoothingOptions;
use cagecap_vision::{
    Capture, carve, polygonize, sample_oriented_points, silhouette_aware_smoothing,
    silhouette_error,
};
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(clap::Args)]
pub struct Args {
    /// Capture folder (cameras.json or another calibration, silhouettes/<camera>/<frame:06>.png).
    capture: PathBuf,
    /// Frame number (position in natural order, from 0).
    #[arg(long)]
    frame: usize,
    /// Voxels along the longest side of the carving box.
    #[arg(long, default_value_t = 128)]
    resolution: usize,
    /// Output hull mesh (.obj, .ply, .off).
    #[arg(short, long)]
    output: PathBuf,
    /// Also write an oriented point cloud (binary PLY: x y z nx ny nz).
    #[arg(long)]
    points: Option<PathBuf>,
    /// Number of points sampled for --points.
    #[arg(long, default_value_t = 20000)]
    point_count: usize,
    /// Rounds of silhouette-aware smoothing (0 keeps the raw voxel surface).
    #[arg(long, default_value_t = 2)]
    smoothing: usize,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

fn check_output(path: &Path, what: &str) -> Result<(), String> {
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    if !dir.is_dir() {
        return Err(format!(
            "{}: the folder for the {what} does not exist",
            path.display()
        ));
    }
    Ok(())
}

pub fn run(args: Args) -> crate::CliResult {
    let start = Instant::now();
    if io::MeshFormat::from_path(&args.output).is_none() {
        return Err(format!(
            "{}: unknown mesh format (expected .obj, .ply or .off)",
            args.output.display()
        ));
    }
    check_output(&args.output, "hull")?;
    if let Some(p) = &args.points {
        check_output(p, "points")?;
    }
    let e = |e: cagecap_vision::Error| e.to_string();
    let capture = Capture::open(&args.capture).map_err(e)?;
    let masks = capture.masks(args.frame).map_err(e)?;
    let cams = capture.cameras();
    eprintln!("carving {} views at {}³", cams.len(), args.resolution);
    let grid = carve(cams, &masks, args.resolution, None).map_err(e)?;
    let raw = polygonize(&grid).map_err(e)?;
    let opts = SmoothingOptions {
        iterations: args.smoothing,
        ..SmoothingOptions::default()
    };
    let hull = silhouette_aware_smoothing(&raw, cams, &masks, grid.spacing, &opts).map_err(e)?;
    let topo = Topology::new(&hull);
    let err = silhouette_error(&hull, cams, &masks).map_err(e)?;
    let points = args
        .points
        .as_ref()
        .map(|_| sample_oriented_points(&hull, args.point_count));
    if let (Some(path), Some((p, n))) = (&args.points, &points) {
        ply::write_point_cloud(path, p, Some(n)).map_err(|e| e.to_string())?;
    }
    io::write_mesh(&args.output, &hull).map_err(|e| e.to_string())?;
    let summary = serde_json::json!({
        "voxels_kept": grid.count(),
        "grid": grid.dims,
        "vertices": hull.vertex_count(),
        "faces": hull.face_count(),
        "closed": topo.is_closed(),
        "manifold": topo.is_manifold(),
        "xor_percent": err.percent,
        "points": points.as_ref().map(|p| p.0.len()).unwrap_or(0),
        "seconds": start.elapsed().as_secs_f64(),
    });
    if args.json {
        println!("{summary}");
    } else {
        eprintln!("wrote {}", args.output.display());
        for (k, v) in summary.as_object().into_iter().flatten() {
            eprintln!("  {k:<12} {v}");
        }
    }
    Ok(())
}
