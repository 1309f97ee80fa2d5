//! `cagecap ik --binding <binding.ccb> --constraints <constraints.json> -o
//! <mesh.obj> [--cage-out <cage.obj>]`: CageIK (Savoye 2014, §2.3), the
//! least-squares cage that brings anchors on the template to 3D targets,
//! regularized by the cage Laplacian of the rest cage.
//!
//! `constraints.json`: `{"alpha": 1, "beta": 1, "anchors": [{"face": f,
//! "bary": [a, b, c], "target": [x, y, z]}, …], "drags": [{"camera": {…a
//! cameras.json entry…}, "from": [u, v], "to": [u, v]}, …]}` where `alpha`
//! weighs the constraints and `beta` the cage Laplacian. A drag (§2.3.3)
//! grabs the template (as bound, rendered by cagecap-vision's rasterizer)
//! at pixel `from` and moves that point to where pixel `to`'s ray meets its
//! depth plane ([`cagecap_register::drag::screen_drag`]).

use cagecap_cage::{Binding, deform};
use cagecap_geom::{TriMesh, io};
use cagecap_register::drag::screen_drag;
use cagecap_register::fit::{Anchor, CageFit, CageLaplacian, FitOptions, anchor_rows};
use cagecap_vision::Camera;
use cagecap_vision::raster::rasterize;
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

/// One screen-space drag of `constraints.json`.
struct DragSpec {
    camera: Camera,
    from: [f64; 2],
    to: [f64; 2],
}

/// Parsed `constraints.json`.
struct Constraints {
    alpha: f64,
    beta: f64,
    anchors: Vec<(Anchor, [f64; 3])>,
    drags: Vec<DragSpec>,
}

fn pixel(v: &Value, what: &str, file: &str) -> Result<[f64; 2], String> {
    let a = v
        .as_array()
        .filter(|a| a.len() == 2)
        .ok_or_else(|| format!("{file}: {what} must be an array of 2 numbers"))?;
    Ok([number(&a[0], what, file)?, number(&a[1], what, file)?])
}

fn matrix(v: &Value, what: &str, file: &str) -> Result<[[f64; 3]; 3], String> {
    let a = v
        .as_array()
        .filter(|a| a.len() == 3)
        .ok_or_else(|| format!("{file}: {what} must be a 3×3 array"))?;
    Ok([
        triple(&a[0], what, file)?,
        triple(&a[1], what, file)?,
        triple(&a[2], what, file)?,
    ])
}

/// A camera in the `cameras.json` entry form (docs/formats.md).
fn camera(v: &Value, what: &str, file: &str) -> Result<Camera, String> {
    let field = |k: &str| {
        v.get(k)
            .ok_or_else(|| format!("{file}: {what}.{k} is missing"))
    };
    let size = |k: &str| -> Result<u32, String> {
        field(k)?
            .as_u64()
            .filter(|&x| x > 0 && x <= u32::MAX as u64)
            .map(|x| x as u32)
            .ok_or_else(|| format!("{file}: {what}.{k} must be a positive integer"))
    };
    let distortion = match v.get("distortion") {
        None | Some(Value::Null) => None,
        Some(d) => {
            let a = d
                .as_array()
                .filter(|a| a.len() == 5)
                .ok_or_else(|| format!("{file}: {what}.distortion must be 5 numbers"))?;
            let mut out = [0.0; 5];
            for (o, x) in out.iter_mut().zip(a) {
                *o = number(x, &format!("{what}.distortion"), file)?;
            }
            Some(out)
        }
    };
    let cam = Camera {
        name: v
            .get("name")
            .and_then(|n| n.as_str())
            .unwrap_or("drag")
            .to_string(),
        width: size("width")?,
        height: size("height")?,
        k: matrix(field("k")?, &format!("{what}.k"), file)?,
        r: matrix(field("r")?, &format!("{what}.r"), file)?,
        t: triple(field("t")?, &format!("{what}.t"), file)?,
        distortion,
    };
    cam.validate().map_err(|e| format!("{file}: {what}: {e}"))?;
    Ok(cam)
}

fn parse(text: &str, file: &str) -> Result<Constraints, String> {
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
    let empty = Vec::new();
    let list = |key: &str| -> Result<&Vec<Value>, String> {
        match v.get(key) {
            None => Ok(&empty),
            Some(a) => a
                .as_array()
                .ok_or_else(|| format!("{file}: \"{key}\" must be an array")),
        }
    };
    let mut drags = Vec::new();
    for (i, d) in list("drags")?.iter().enumerate() {
        let what = format!("drags[{i}]");
        drags.push(DragSpec {
            camera: camera(
                d.get("camera").unwrap_or(&Value::Null),
                &format!("{what}.camera"),
                file,
            )?,
            from: pixel(
                d.get("from").unwrap_or(&Value::Null),
                &format!("{what}.from"),
                file,
            )?,
            to: pixel(
                d.get("to").unwrap_or(&Value::Null),
                &format!("{what}.to"),
                file,
            )?,
        });
    }
    let anchors = list("anchors")?;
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
    if out.is_empty() && drags.is_empty() {
        return Err(format!("{file}: no anchors and no drags"));
    }
    Ok(Constraints {
        alpha,
        beta,
        anchors: out,
        drags,
    })
}

pub fn run(args: Args) -> crate::CliResult {
    let file = args.constraints.display().to_string();
    let text = std::fs::read_to_string(&args.constraints).map_err(|e| format!("{file}: {e}"))?;
    let Constraints {
        alpha,
        beta,
        mut anchors,
        drags,
    } = parse(&text, &file)?;
    let binding = Binding::load(&args.binding).map_err(|e| e.to_string())?;
    for (i, d) in drags.iter().enumerate() {
        let raster = rasterize(&binding.template, &d.camera);
        let drag = screen_drag(&binding.template, &d.camera, &raster, d.from, d.to)
            .map_err(|e| format!("{file}: drags[{i}]: {e}"))?;
        anchors.push((drag.anchor, drag.target));
    }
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
            serde_json::json!({"anchors": list.len(), "drags": drags.len(), "max_anchor_error": worst, "output": args.output})
        );
    } else {
        eprintln!(
            "cagecap ik: {} constraints ({} from drags), largest anchor error {worst:.3e}; wrote {}",
            list.len(),
            drags.len(),
            args.output.display()
        );
    }
    Ok(())
}
