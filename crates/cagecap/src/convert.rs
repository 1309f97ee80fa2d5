//! `cagecap convert <sequence> [--cage <cage.obj> | --cage-vertices N]
//! [--coords mvc|harmonic|biharmonic] [--constraints 100%|5%|1%]
//! [--selection random|farthest|deviation] [--alpha A] -o <out>`
//!
//! Converts a mesh animation into a cage animation (Savoye 2014, §3.3): one
//! factorization for the constraint set, frames streamed in chunks solved in
//! parallel. Writes `meshes/<input names>` (reconstruction), `cages/<input
//! names>`, `trajectories.npy` (F×n×3 float32), `binding.ccb`,
//! `animation.ccq` (compressed) and `report.json`.

use cagecap_cage::{
    AutocageOptions, Binding, Cage, CoordinateKind, GridOptions, Weights, automatic_cage,
    biharmonic_coordinates, deform, harmonic_coordinates, mean_value_coordinates,
};
use cagecap_geom::TriMesh;
use cagecap_geom::geometry::EdgeLengthDeviation;
use cagecap_geom::io::{self, MeshSequence};
use cagecap_geom::topology::Topology;
use cagecap_register::compress;
use cagecap_register::fit::{CageFit, CageLaplacian, FitOptions, convert_frames, vertex_rows};
use cagecap_register::metrics::FidelityAccumulator;
use cagecap_register::selection::{Selection, select_constraints};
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
    #[arg(long, default_value = "mvc", value_parser = ["mvc", "harmonic", "biharmonic"])]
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
    /// vertices constrained, 0.01 otherwise).
    #[arg(long)]
    alpha: Option<f64>,
    /// Use the cotangent instead of the uniform cage Laplacian.
    #[arg(long)]
    cotangent: bool,
    /// Weights kept per vertex in the compressed container.
    #[arg(long, default_value_t = 16)]
    keep_weights: usize,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    json: bool,
}

fn parse_percent(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .trim_end_matches('%')
        .parse()
        .map_err(|_| format!("--constraints {s:?}: expected a percentage like 5%"))?;
    if !(v > 0.0 && v <= 100.0) {
        return Err(format!("--constraints {s:?}: must be in (0%, 100%]"));
    }
    Ok(v / 100.0)
}

pub fn run(args: Args) -> crate::CliResult {
    let start = std::time::Instant::now();
    let fraction = parse_percent(&args.constraints)?;
    let selection = Selection::parse(&args.selection).map_err(|e| e.to_string())?;
    let seq = MeshSequence::open(&args.sequence).map_err(|e| e.to_string())?;
    let template = seq.template().clone();
    let cage = match &args.cage {
        Some(p) => {
            let mesh = io::read_mesh(p).map_err(|e| e.to_string())?;
            Cage::new(mesh)
                .map_err(|e| format!("{}: {e}", p.display()))?
                .0
        }
        None => {
            automatic_cage(&template, &AutocageOptions::new(args.cage_vertices))
                .map_err(|e| e.to_string())?
                .0
        }
    };
    eprintln!(
        "cagecap convert: {} frames, {} vertices, cage {} vertices",
        seq.len(),
        template.vertex_count(),
        cage.vertex_count()
    );
    let (weights, kind, grid) = bind(&cage, &template, &args.coords)?;
    let deviation = if selection == Selection::Deviation {
        let topo = Topology::new(&template);
        let mut dev = EdgeLengthDeviation::new(&topo);
        for f in seq.iter() {
            let f = f.map_err(|e| e.to_string())?;
            dev.add_frame(f.positions()).map_err(|e| e.to_string())?;
        }
        Some(dev.finish().1)
    } else {
        None
    };
    let constraints = select_constraints(
        template.positions(),
        fraction,
        selection,
        args.seed,
        deviation.as_deref(),
    )
    .map_err(|e| e.to_string())?;
    let alpha = args
        .alpha
        .unwrap_or(if fraction >= 1.0 { 0.0 } else { 0.01 });
    let laplacian = if args.cotangent {
        CageLaplacian::Cotangent
    } else {
        CageLaplacian::Uniform
    };
    let rows = vertex_rows(&weights, &constraints).map_err(|e| e.to_string())?;
    let fit = CageFit::new(
        rows,
        Vec::new(),
        cage.mesh(),
        FitOptions { alpha, laplacian },
    )
    .map_err(|e| e.to_string())?;

    for sub in ["meshes", "cages"] {
        std::fs::create_dir_all(args.output.join(sub))
            .map_err(|e| format!("{}: {e}", args.output.join(sub).display()))?;
    }
    let binding = Binding {
        rest_cage: cage.clone(),
        template: template.clone(),
        weights: weights.clone(),
        face_weights: None,
        kind,
        grid,
        sparsify: 0,
    };
    binding
        .save(args.output.join("binding.ccb"))
        .map_err(|e| e.to_string())?;

    let bar = indicatif::ProgressBar::new(seq.len() as u64);
    let mut acc = FidelityAccumulator::new(&template).map_err(|e| e.to_string())?;
    let mut trajectory: Vec<f32> = Vec::with_capacity(seq.len() * cage.vertex_count() * 3);
    let mut cages_all: Vec<Vec<[f64; 3]>> = Vec::with_capacity(seq.len());
    let chunk = 32;
    for first in (0..seq.len()).step_by(chunk) {
        let idx: Vec<usize> = (first..(first + chunk).min(seq.len())).collect();
        let frames: Vec<Vec<[f64; 3]>> = idx
            .par_iter()
            .map(|&i| seq.frame(i).map(|m| m.positions().to_vec()))
            .collect::<Result<_, _>>()
            .map_err(|e| e.to_string())?;
        let cages = convert_frames(&fit, &constraints, &frames).map_err(|e| e.to_string())?;
        let recon: Vec<Vec<[f64; 3]>> = cages
            .par_iter()
            .map(|c| {
                let mut out = vec![[0.0; 3]; template.vertex_count()];
                deform(&weights, c, &mut out).map(|_| out)
            })
            .collect::<Result<_, _>>()
            .map_err(|e| e.to_string())?;
        for (k, &i) in idx.iter().enumerate() {
            acc.add_frame(&frames[k], &recon[k])
                .map_err(|e| e.to_string())?;
            let name = file_name(seq.path(i));
            write_obj(
                &args.output.join("meshes").join(&name),
                recon[k].clone(),
                template.triangles(),
            )?;
            write_obj(
                &args.output.join("cages").join(&name),
                cages[k].clone(),
                cage.triangles(),
            )?;
            trajectory.extend(cages[k].iter().flatten().map(|&v| v as f32));
        }
        cages_all.extend(cages);
        bar.inc(idx.len() as u64);
    }
    bar.finish_and_clear();
    io::npy::write_npy(
        args.output.join("trajectories.npy"),
        &[seq.len(), cage.vertex_count(), 3],
        &trajectory,
    )
    .map_err(|e| e.to_string())?;
    let packed =
        compress::encode(&cages_all, &weights, args.keep_weights).map_err(|e| e.to_string())?;
    let packed_path = args.output.join("animation.ccq");
    io::write_atomic(&packed_path, |w| w.write_all(&packed)).map_err(|e| e.to_string())?;
    let fid = acc.finish();
    let bytes_raw = seq.len() * template.vertex_count() * 3 * 4;
    let report = serde_json::json!({
        "frames": fid.frames,
        "vertices": fid.vertices,
        "cage_vertices": cage.vertex_count(),
        "constraints": constraints.len(),
        "coords": args.coords,
        "alpha": alpha,
        "per_frame_floats": cage.vertex_count() * 3,
        "e_rms": fid.e_rms,
        "mean_rel": fid.mean_rel,
        "max_rel": fid.max_rel,
        "edge_length_variation": fid.edge_length_variation,
        "volume_change_rms": fid.volume_change_rms,
        "seconds": start.elapsed().as_secs_f64(),
        "bytes_raw": bytes_raw,
        "bytes_compressed": packed.len(),
        "compression_ratio": bytes_raw as f64 / packed.len() as f64,
    });
    let text = serde_json::to_string_pretty(&report).expect("JSON of numbers");
    io::write_atomic(args.output.join("report.json"), |w| {
        w.write_all(text.as_bytes())
    })
    .map_err(|e| e.to_string())?;
    if args.json {
        println!("{report}");
    } else {
        eprintln!(
            "cagecap convert: E_RMS {:.3}, max distance {:.4} of the diagonal, {} → {} bytes ({:.1}×), {:.2} s; written to {}",
            fid.e_rms,
            fid.max_rel,
            bytes_raw,
            packed.len(),
            bytes_raw as f64 / packed.len() as f64,
            start.elapsed().as_secs_f64(),
            args.output.display()
        );
    }
    Ok(())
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
        "harmonic" | "biharmonic" => {
            let opts = GridOptions::default();
            let (w, _) = if coords == "harmonic" {
                harmonic_coordinates(cage, p, &opts)
            } else {
                biharmonic_coordinates(cage, p, &opts)
            }
            .map_err(|e| e.to_string())?;
            let kind = if coords == "harmonic" {
                CoordinateKind::Harmonic
            } else {
                CoordinateKind::Biharmonic
            };
            (Weights::Dense(w), kind, opts.resolution as u32)
        }
        other => {
            return Err(format!(
                "--coords {other:?}: use mvc, harmonic or biharmonic"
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
