//! `cagecap eval <capture> --frame F --mesh <mesh> [--json]`: silhouette
//! XOR error of any mesh against a capture (book §3.3.4).

use cagecap_vision::{Capture, silhouette_error};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Capture folder.
    capture: PathBuf,
    /// Frame number (position in natural order, from 0).
    #[arg(long)]
    frame: usize,
    /// Mesh to evaluate (.obj, .ply, .off).
    #[arg(long)]
    mesh: PathBuf,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> crate::CliResult {
    let mesh = cagecap_geom::io::read_mesh(&args.mesh).map_err(|e| e.to_string())?;
    let capture = Capture::open(&args.capture).map_err(|e| e.to_string())?;
    let masks = capture.masks(args.frame).map_err(|e| e.to_string())?;
    let err = silhouette_error(&mesh, capture.cameras(), &masks).map_err(|e| e.to_string())?;
    let per_camera: serde_json::Map<String, serde_json::Value> = capture
        .cameras()
        .iter()
        .zip(&err.per_camera)
        .map(|(c, p)| (c.name.clone(), serde_json::json!(p)))
        .collect();
    let summary = serde_json::json!({
        "xor_percent": err.percent,
        "per_camera": per_camera,
        "xor_pixels": err.xor_pixels.iter().sum::<u64>(),
        "foreground_pixels": err.foreground_pixels.iter().sum::<u64>(),
    });
    if args.json {
        println!("{summary}");
    } else {
        eprintln!(
            "{} against {} frame {}: XOR {:.3}%",
            args.mesh.display(),
            args.capture.display(),
            args.frame,
            err.percent
        );
        for (c, p) in capture.cameras().iter().zip(&err.per_camera) {
            eprintln!("  {:<12} {p:.3}%", c.name);
        }
    }
    Ok(())
}
