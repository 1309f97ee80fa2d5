//! `cagecap deform --binding <binding> --cage <deformed cage.obj> -o <mesh.obj>`.

use cagecap_cage::Binding;
use cagecap_geom::{TriMesh, io};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Binding file written by `cagecap bind`.
    #[arg(long)]
    binding: PathBuf,
    /// Deformed copy of the binding's rest cage (.obj, same vertex order).
    #[arg(long)]
    cage: PathBuf,
    /// Output mesh (.obj).
    #[arg(short, long)]
    output: PathBuf,
}

pub fn run(args: Args) -> crate::CliResult {
    let binding = Binding::load(&args.binding).map_err(|e| e.to_string())?;
    let cage = io::read_mesh(&args.cage).map_err(|e| e.to_string())?;
    if cage.vertex_count() != binding.rest_cage.vertex_count() {
        return Err(format!(
            "{}: {} vertices, but the binding's cage has {}",
            args.cage.display(),
            cage.vertex_count(),
            binding.rest_cage.vertex_count()
        ));
    }
    let mut out = vec![[0.0; 3]; binding.template.vertex_count()];
    binding
        .deform(cage.positions(), &mut out)
        .map_err(|e| e.to_string())?;
    let mesh =
        TriMesh::new(out, binding.template.triangles().to_vec()).map_err(|e| e.to_string())?;
    io::write_mesh(&args.output, &mesh).map_err(|e| e.to_string())?;
    eprintln!(
        "{}: {} vertices",
        args.output.display(),
        mesh.vertex_count()
    );
    Ok(())
}
