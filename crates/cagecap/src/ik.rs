//! `cagecap ik --binding <binding.ccb> --constraints <constraints.json> -o
//! <mesh.obj> [--cage-out <cage.obj>]`: CageIK (Savoye 2014, §2.3), the
//! least-squares cage that brings anchors on the template to 3D targets,
//! regularized by the cage Laplacian of the rest cage.
//!
//! `constraints.json`: `{"alpha": 1, "beta": 1, "anchors": [{"face": f,
//! "bary": [a, b, c], "target": [x, y, z]}, …]}` where `alpha` weighs the
//! anchors and `beta` the cage Laplacian. Screen-space `"drags"` need the
//! rasterizer of cagecap-vision and are refused until it exists.

use cagecap_cage::{Binding, deform};
use cagecap_geom::{TriMesh, io};
use cagecap_register::fit::{Anchor, CageFit, CageLaplacian, FitOptions, anchor_rows};
use serde_json::Value;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Binding file written by `cagecap bind` or `cagecap convert`.
    #[arg(long)]
    binding: PathBuf,
    /// Constraints JSON (see docs/formats.md).
    #[arg(long)]
    constraints: PathBuf,
    /// Deformed mesh output.
    #[arg(short, long)]
    output: PathBuf,
    /// Also write the solved cage.
    #[arg(long)]
    cage_out: Option<PathBuf>,
    /// Use the cotangent instead of the uniform cage Laplacian.
    #[arg(long)]
    cotangent: bool,
    /// Print a JSON summary on stdout.
    #[arg(long)]
    json: bool,
}

fn number(v: &Value, what: &str, file: &str) -> Result<f64, String> {
    v.as_f64()
        .filter(|x| x.is_finite())
        .ok_or_else(|| format!("{file}: {what} must be a finite number"))
}

fn triple(v: &Value, what: &str, file: &str) -> Result<[f64; 3], String> {
    let a = v
        .as_array()
        .filter(|a| a.len() == 3)
        .ok_or_else(|| format!("{file}: {what} must be an array of 3 numbers"))?;
    Ok([
        number(&a[0], what, file)?,
        number(&a[1], what, file)?,
        number(&a[2], what, file)?,
    ])
}

/// Parsed `constraints.json`: (alpha, beta, anchors with targets).
fn parse(text: &str, file: &str) -> Result<(f64, f64, Vec<(Anchor, [f64; 3])>), String> {
    let v: Value =
        serde_json::from_str(text).map_err(|e| format!("{file}: line {}: {e}", e.line()))?;
    let alpha = v
        .get("alpha")
        .map(|x| number(x, "alpha", file))
        .transpose()?
        .unwrap_or(1.0);
    let beta = v
        .get("beta")
        .map(|x| number(x, "beta", file))
        .transpose()?
        .unwrap_or(1.0);
    if alpha <= 0.0 || beta < 0.0 {
        return Err(format!("{file}: alpha must be > 0 and beta ≥ 0"));
    }
    if v.get("drags")
        .and_then(|d| d.as_array())
        .is_some_and(|d| !d.is_empty())
    {
        return Err(format!(
            "{file}: screen-space drags need the rasterizer of cagecap-vision, which this build lacks; give 3D anchors"
        ));
    }
    let anchors = v
        .get("anchors")
        .and_then(|a| a.as_array())
        .ok_or_else(|| format!("{file}: \"anchors\" must be an array"))?;
    let mut out = Vec::with_capacity(anchors.len());
    for (i, a) in anchors.iter().enumerate() {
        let face = a
            .get("face")
            .and_then(|f| f.as_u64())
            .filter(|&f| f <= u32::MAX as u64)
            .ok_or_else(|| format!("{file}: anchors[{i}].face must be a face index"))?;
        let bary = triple(
            a.get("bary").unwrap_or(&Value::Null),
            &format!("anchors[{i}].bary"),
            file,
        )?;
        let target = triple(
            a.get("target").unwrap_or(&Value::Null),
            &format!("anchors[{i}].target"),
            file,
        )?;
        out.push((
            Anchor {
                face: face as u32,
                bary,
            },
            target,
        ));
    }
    if out.is_empty() {
        return Err(format!("{file}: no anchors"));
    }
    Ok((alpha, beta, out))
}

pub fn run(args: Args) -> crate::CliResult {
    let file = args.constraints.display().to_string();
    let text = std::fs::read_to_string(&args.constraints).map_err(|e| format!("{file}: {e}"))?;
    let (alpha, beta, anchors) = parse(&text, &file)?;
    let binding = Binding::load(&args.binding).map_err(|e| e.to_string())?;
    let (list, targets): (Vec<Anchor>, Vec<[f64; 3]>) = anchors.into_iter().unzip();
    let rows = anchor_rows(&binding.weights, binding.template.triangles(), &list)
        .map_err(|e| format!("{file}: {e}"))?;
    // The energy is α Σ‖w_k·C − p_k‖² + β ‖L C − δ‖²; only the ratio matters.
    let options = FitOptions {
        alpha: beta / alpha,
        laplacian: if args.cotangent {
            CageLaplacian::Cotangent
        } else {
            CageLaplacian::Uniform
        },
    };
    let fit = CageFit::new(rows, Vec::new(), binding.rest_cage.mesh(), options)
        .map_err(|e| e.to_string())?;
    let cage = fit.solve(&targets).map_err(|e| e.to_string())?;
    let mut mesh = vec![[0.0; 3]; binding.template.vertex_count()];
    deform(&binding.weights, &cage, &mut mesh).map_err(|e| e.to_string())?;
    // Anchor error after the solve.
    let tris = binding.template.triangles();
    let worst = list
        .iter()
        .zip(&targets)
        .map(|(a, t)| {
            let f = tris[a.face as usize];
            (0..3)
                .map(|d| {
                    let p: f64 = (0..3).map(|c| a.bary[c] * mesh[f[c] as usize][d]).sum();
                    (p - t[d]).powi(2)
                })
                .sum::<f64>()
                .sqrt()
        })
        .fold(0.0f64, f64::max);
    let out_mesh = TriMesh::new(mesh, tris.to_vec()).map_err(|e| e.to_string())?;
    io::write_mesh(&args.output, &out_mesh).map_err(|e| e.to_string())?;
    if let Some(p) = &args.cage_out {
        let cm = TriMesh::new(cage, binding.rest_cage.triangles().to_vec())
            .map_err(|e| e.to_string())?;
        io::write_mesh(p, &cm).map_err(|e| e.to_string())?;
    }
    if args.json {
        println!(
            "{}",
            serde_json::json!({"anchors": list.len(), "max_anchor_error": worst, "output": args.output})
        );
    } else {
        eprintln!(
            "cagecap ik: {} anchors, largest anchor error {worst:.3e}; wrote {}",
            list.len(),
            args.output.display()
        );
    }
    Ok(())
}
