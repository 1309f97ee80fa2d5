//! `cagecap bind --mesh <mesh> --cage <cage> --coords mvc|harmonic|biharmonic|bbw|green
//! [--grid 64] [--sparsify K] -o <binding>`.

use cagecap_cage::{
    Binding, Cage, CoordinateKind, GridOptions, Weights, biharmonic_coordinates,
    bounded_biharmonic_weights, green_coordinates, harmonic_coordinates, mean_value_coordinates,
    sparsify,
};
use cagecap_geom::io;
use std::path::PathBuf;

#[derive(Clone, Copy, clap::ValueEnum)]
pub enum Coords {
    /// Mean value coordinates (Ju et al. 2005); defined outside the cage too.
    Mvc,
    /// Harmonic coordinates on a grid (Joshi et al. 2007).
    Harmonic,
    /// Biharmonic coordinates on a grid (Savoye 2014 §4.3.4).
    Biharmonic,
    /// Bounded biharmonic weights on a grid (Jacobson et al. 2011): in
    /// [0, 1], normalized; linear precision only where no bound is active.
    Bbw,
    /// Green coordinates (Lipman et al. 2008), forward deformation only.
    Green,
}

#[derive(clap::Args)]
pub struct Args {
    /// Template mesh (.obj).
    #[arg(long)]
    mesh: PathBuf,
    /// Cage (.obj): closed, 2-manifold; a consistently inward cage is flipped.
    #[arg(long)]
    cage: PathBuf,
    /// Coordinates.
    #[arg(long, value_enum, default_value = "mvc")]
    coords: Coords,
    /// Grid nodes along the cage's longest axis (harmonic, biharmonic, bbw).
    #[arg(long, default_value_t = 64)]
    grid: usize,
    /// Keep the K largest weights per vertex (re-fitted for linear precision).
    #[arg(long)]
    sparsify: Option<usize>,
    /// Output binding file.
    #[arg(short, long)]
    output: PathBuf,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> crate::CliResult {
    let mesh = io::read_mesh(&args.mesh).map_err(|e| e.to_string())?;
    let cage_mesh = io::read_mesh(&args.cage).map_err(|e| e.to_string())?;
    let (cage, report) =
        Cage::new(cage_mesh).map_err(|e| format!("{}: {e}", args.cage.display()))?;
    if report.flipped {
        eprintln!(
            "{}: the cage was inward-oriented; flipped",
            args.cage.display()
        );
    }
    let enclosure = cagecap_cage::enclosure(&cage, mesh.positions());
    if !enclosure.encloses_all() {
        eprintln!(
            "{}: {} of {} template vertices ({:.2}%) are outside the cage",
            args.cage.display(),
            enclosure.outside.len(),
            enclosure.total,
            100.0 * enclosure.outside_fraction()
        );
    }
    let start = std::time::Instant::now();
    let grid = GridOptions {
        resolution: args.grid,
        ..Default::default()
    };
    let err = |e: cagecap_cage::Error| format!("{}: {e}", args.cage.display());
    let (kind, dense, face) = match args.coords {
        Coords::Mvc => (
            CoordinateKind::MeanValue,
            mean_value_coordinates(&cage, mesh.positions()),
            None,
        ),
        Coords::Harmonic => {
            let (w, _) = harmonic_coordinates(&cage, mesh.positions(), &grid).map_err(err)?;
            (CoordinateKind::Harmonic, w, None)
        }
        Coords::Biharmonic => {
            let (w, _) = biharmonic_coordinates(&cage, mesh.positions(), &grid).map_err(err)?;
            (CoordinateKind::Biharmonic, w, None)
        }
        Coords::Bbw => {
            let (w, _) = bounded_biharmonic_weights(&cage, mesh.positions(), &grid).map_err(err)?;
            (CoordinateKind::BoundedBiharmonic, w, None)
        }
        Coords::Green => {
            let g = green_coordinates(&cage, mesh.positions()).map_err(err)?;
            (CoordinateKind::Green, g.vertex, Some(g.face))
        }
    };
    let mut loss = None;
    let weights = match args.sparsify {
        Some(_) if face.is_some() => {
            return Err("--sparsify does not apply to Green coordinates".into());
        }
        Some(k) => {
            let (s, rep) = sparsify(&dense, cage.positions(), k).map_err(|e| e.to_string())?;
            loss = Some(rep);
            Weights::Sparse(s)
        }
        None => Weights::Dense(dense),
    };
    let seconds = start.elapsed().as_secs_f64();
    let binding = Binding {
        rest_cage: cage,
        template: mesh,
        weights,
        face_weights: face,
        kind,
        grid: if matches!(
            args.coords,
            Coords::Harmonic | Coords::Biharmonic | Coords::Bbw
        ) {
            args.grid as u32
        } else {
            0
        },
        sparsify: args.sparsify.unwrap_or(0) as u32,
    };
    binding.save(&args.output).map_err(|e| e.to_string())?;
    let summary = serde_json::json!({
        "coords": kind.name(),
        "vertices": binding.template.vertex_count(),
        "cage_vertices": binding.rest_cage.vertex_count(),
        "outside": enclosure.outside.len(),
        "sparsify": args.sparsify,
        "max_precision_loss": loss.map(|l| l.max_precision_loss),
        "seconds": seconds,
    });
    if args.json {
        println!("{summary}");
    } else {
        eprintln!(
            "{}: {} binding of {} vertices to {} cage vertices in {:.2} s",
            args.output.display(),
            kind.name(),
            binding.template.vertex_count(),
            binding.rest_cage.vertex_count(),
            seconds
        );
    }
    Ok(())
}
