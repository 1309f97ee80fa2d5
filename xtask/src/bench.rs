//! `cargo xtask bench [row ...]`: each row runs one criterion benchmark of
//! ours and its Python peer (`xtask/peers/<script>`) on the same input in
//! one run, then prints both medians and the ratio peer / ours.
//!
//! Ours: `cargo bench -p <package> --bench <target> -- <id>`, median read
//! from criterion's `target/criterion/<id>/new/estimates.json`.
//! Peer: `python xtask/peers/<script> <inputs...>` printing, as its last
//! line, `{"median_s": <seconds>}` over repeated runs.

use crate::{cargo, oracle, root, run_cmd};
use std::process::Command;

/// One side-by-side comparison.
struct Row {
    /// Name given on the command line.
    name: &'static str,
    /// What is measured, for the table.
    what: &'static str,
    package: &'static str,
    target: &'static str,
    /// Criterion benchmark id (`group/function`).
    id: &'static str,
    /// Peer script in `xtask/peers/`.
    peer: &'static str,
    /// Inputs: `dataset:<name>` (folder), `dataset:<name>:<frame>` or plain arguments.
    inputs: &'static [&'static str],
}

const ROWS: &[Row] = &[
    Row {
        name: "cotmatrix",
        what: "cotangent Laplacian, crane frame 0 (vs igl.cotmatrix)",
        package: "cagecap-geom",
        target: "laplacian",
        id: "laplacian/cotangent_crane",
        peer: "cotmatrix.py",
        inputs: &["dataset:crane:0"],
    },
    Row {
        name: "obj-parse",
        what: "OBJ parse of crane frame 0 from memory (vs trimesh.load)",
        package: "cagecap-geom",
        target: "io",
        id: "io/obj_parse_crane0",
        peer: "obj_parse.py",
        inputs: &["dataset:crane:0"],
    },
    Row {
        name: "sequence-stream",
        what: "stream the 175 crane OBJ frames from disk (vs trimesh.load per frame)",
        package: "cagecap-geom",
        target: "io",
        id: "io/sequence_crane",
        peer: "sequence_stream.py",
        inputs: &["dataset:crane"],
    },
    Row {
        name: "closest-point",
        what: "10 000 closest points on crane frame 0 (one thread) vs trimesh.proximity.closest_point",
        package: "cagecap-geom",
        target: "spatial",
        id: "spatial/closest_point_10k",
        peer: "closest_point.py",
        inputs: &["dataset:crane:0"],
    },
    Row {
        name: "contains",
        what: "10 000 inside tests on crane frame 0 vs trimesh contains",
        package: "cagecap-geom",
        target: "spatial",
        id: "spatial/contains_10k",
        peer: "contains.py",
        inputs: &["dataset:crane:0"],
    },
    Row {
        name: "knn",
        what: "kNN k=10, 20 000 queries vs 10 002 crane vertices vs cKDTree.query(workers=2)",
        package: "cagecap-geom",
        target: "spatial",
        id: "spatial/knn_20k_k10",
        peer: "knn.py",
        inputs: &["dataset:crane:0"],
    },
    Row {
        name: "mvc",
        what: "MVC of crane frame 0 (10 002 points) in its 141-vertex autocage",
        package: "cagecap-cage",
        target: "cage",
        id: "mvc/crane141",
        peer: "mvc.py",
        inputs: &["dataset:crane:0", "target/cagecap-bench/crane_cage141.obj"],
    },
    Row {
        name: "autocage",
        what: "automatic 141-vertex cage of crane frame 0 (vs lazy_cage re-implemented from igl's offset_surface + qslim + winding numbers + tri-tri tests; ours prints vertices/faces/enclosure/self-intersections on stderr, the peer's line is shown below)",
        package: "cagecap-cage",
        target: "cage",
        id: "autocage/crane141",
        peer: "lazy_cage.py",
        inputs: &["dataset:crane:0", "141"],
    },
    Row {
        name: "harmonic64",
        what: "harmonic coordinates, 64 nodes on the longest axis, same inputs",
        package: "cagecap-cage",
        target: "cage",
        id: "harmonic/crane141_64",
        peer: "harmonic.py",
        inputs: &[
            "dataset:crane:0",
            "target/cagecap-bench/crane_cage141.obj",
            "64",
        ],
    },
    Row {
        name: "harmonic128",
        what: "harmonic coordinates, 128 nodes on the longest axis, same inputs",
        package: "cagecap-cage",
        target: "cage",
        id: "harmonic/crane141_128",
        peer: "harmonic.py",
        inputs: &[
            "dataset:crane:0",
            "target/cagecap-bench/crane_cage141.obj",
            "128",
        ],
    },
    Row {
        name: "cage_dense",
        what: "141 unknowns, 4000 dense weight rows + Laplacian: assemble AᵀWA + Cholesky",
        package: "cagecap-solve",
        target: "solve",
        id: "cage/dense_assemble_factor",
        peer: "solve_cage.py",
        inputs: &["dense"],
    },
    Row {
        name: "cage_top16",
        what: "same with top-16 sparse weights per row: assemble + Cholesky",
        package: "cagecap-solve",
        target: "solve",
        id: "cage/top16_assemble_factor",
        peer: "solve_cage.py",
        inputs: &["top16"],
    },
    Row {
        name: "cage_top16_sparse",
        what: "top-16 system through the sparse path (ours: sparse Cholesky; SciPy: splu)",
        package: "cagecap-solve",
        target: "solve",
        id: "cage/top16_sparse_path",
        peer: "scipy_sparse.py",
        inputs: &[],
    },
    Row {
        name: "cage_resolve",
        what: "dense system, new targets with kept factorization: AᵀWB + two triangular solves",
        package: "cagecap-solve",
        target: "solve",
        id: "cage/resolve_dense_full",
        peer: "solve_cage.py",
        inputs: &["resolve"],
    },
    Row {
        name: "harmonic_128",
        what: "grid Laplacian of a ball in 60³ (≈97k unknowns), 141 RHS: factor + solve",
        package: "cagecap-solve",
        target: "solve",
        id: "harmonic/factor_solve_141",
        peer: "harmonic_system.py",
        inputs: &["60"],
    },
    Row {
        name: "harmonic_128_mg",
        what: "same ball system, 141 RHS, matrix-free multigrid to 1e-8 residual (vs SciPy splu)",
        package: "cagecap-solve",
        target: "solve",
        id: "harmonic/multigrid_141",
        peer: "harmonic_system.py",
        inputs: &["60"],
    },
    Row {
        name: "convert",
        what: "crane 175 frames, 141-vertex cage, every vertex constrained: factor + solve all + reconstruct (vs NumPy/SciPy BLAS)",
        package: "cagecap-register",
        target: "convert",
        id: "convert/crane_175_all_convert",
        peer: "convert.py",
        inputs: &["dataset:crane"],
    },
    Row {
        name: "rasterize",
        what: "rasterize crane frame 0 (20k triangles) at 1600×1200 (vs vectorized NumPy z-buffer)",
        package: "cagecap-vision",
        target: "rasterize",
        id: "rasterize/crane_1600x1200",
        peer: "rasterize.py",
        inputs: &["dataset:crane:0"],
    },
    Row {
        name: "rasterize-depth",
        what: "depth buffer + face ids only of crane frame 0 at 1600×1200 into reused buffers (the peer's output; vs vectorized NumPy z-buffer)",
        package: "cagecap-vision",
        target: "rasterize",
        id: "rasterize/crane_1600x1200_depth",
        peer: "rasterize.py",
        inputs: &["dataset:crane:0"],
    },
    Row {
        name: "carve128",
        what: "visual hull, 8 views 1600×1200, 128³, crane frame 0 (vs vectorized NumPy carve)",
        package: "cagecap-vision",
        target: "carve",
        id: "carve/crane_8x1600x1200_128",
        peer: "carve.py",
        inputs: &["dataset:crane:0", "128"],
    },
    Row {
        name: "carve256",
        what: "visual hull, 8 views 1600×1200, 256³, crane frame 0 (vs vectorized NumPy carve)",
        package: "cagecap-vision",
        target: "carve",
        id: "carve/crane_8x1600x1200_256",
        peer: "carve.py",
        inputs: &["dataset:crane:0", "256"],
    },
    Row {
        name: "surface256",
        what: "polygonization + 2 rounds of silhouette-aware smoothing of the crane 256³ hull, 8 views (vs NumPy voxel faces + the same smoothing)",
        package: "cagecap-vision",
        target: "carve",
        id: "carve/surface_256",
        peer: "surface.py",
        inputs: &["dataset:crane:0", "256"],
    },
];

pub fn run(args: &[String]) -> Result<(), String> {
    if args.iter().any(|a| a == "--list") {
        for r in ROWS {
            println!("{:<24} {}", r.name, r.what);
        }
        return Ok(());
    }
    let rows: Vec<&Row> = if args.is_empty() {
        ROWS.iter().collect()
    } else {
        args.iter()
            .map(|a| {
                ROWS.iter()
                    .find(|r| r.name == a)
                    .ok_or_else(|| format!("no bench row {a:?} (see `cargo xtask bench --list`)"))
            })
            .collect::<Result<_, _>>()?
    };
    let python = oracle::ensure()?;
    let mut table = Vec::new();
    for row in rows {
        let inputs = row
            .inputs
            .iter()
            .map(|i| resolve_input(i))
            .collect::<Result<Vec<_>, _>>()?;
        eprintln!("xtask bench: {} (ours)", row.name);
        run_cmd(
            cargo()
                .args([
                    "bench",
                    "-p",
                    row.package,
                    "--bench",
                    row.target,
                    "--",
                    row.id,
                ])
                .env("CAGECAP_BENCH_INPUTS", inputs.join("\n")),
        )?;
        let ours = criterion_median(row.id)?;
        eprintln!("xtask bench: {} (peer {})", row.name, row.peer);
        let out = Command::new(&python)
            .arg(root().join("xtask").join("peers").join(row.peer))
            .args(&inputs)
            .current_dir(root())
            .output()
            .map_err(|e| format!("cannot run peer {}: {e}", row.peer))?;
        if !out.status.success() {
            return Err(format!(
                "peer {} failed:\n{}",
                row.peer,
                String::from_utf8_lossy(&out.stderr)
            ));
        }
        let text = String::from_utf8_lossy(&out.stdout);
        let last = text
            .lines()
            .rev()
            .find(|l| !l.trim().is_empty())
            .unwrap_or("");
        let v: serde_json::Value = serde_json::from_str(last)
            .map_err(|e| format!("peer {} printed no JSON ({e}): {text}", row.peer))?;
        let peer = v["median_s"]
            .as_f64()
            .ok_or_else(|| format!("peer {} gave no median_s", row.peer))?;
        // Lines before the median (a peer's quality figures) are shown as is.
        for line in text.lines().filter(|l| !l.trim().is_empty() && *l != last) {
            println!("peer {}: {line}", row.peer);
        }
        table.push((row.name, row.what, ours, peer));
    }
    println!(
        "\n{:<24} {:>12} {:>12} {:>8}  what",
        "row", "ours", "peer", "ratio"
    );
    for (name, what, ours, peer) in table {
        println!(
            "{:<24} {:>12} {:>12} {:>7.1}x  {}",
            name,
            human(ours),
            human(peer),
            peer / ours,
            what
        );
    }
    Ok(())
}

/// `dataset:<name>` → the unpacked dataset folder, `dataset:<name>:<frame>`
/// → the path of that frame (natural order, from 0); anything else as is.
fn resolve_input(spec: &str) -> Result<String, String> {
    let Some(rest) = spec.strip_prefix("dataset:") else {
        return Ok(spec.to_string());
    };
    let path = match rest.split_once(':') {
        None => cagecap_testkit::dataset(rest),
        Some((name, frame)) => {
            let frame: usize = frame
                .parse()
                .map_err(|_| format!("bad frame in {spec:?}"))?;
            cagecap_testkit::dataset_frame(name, frame)
        }
    }
    .ok_or_else(|| format!("dataset for {spec:?} is not available here"))?;
    Ok(path.display().to_string())
}

fn criterion_median(id: &str) -> Result<f64, String> {
    let path = root()
        .join("target")
        .join("criterion")
        .join(id)
        .join("new")
        .join("estimates.json");
    let text = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    v["median"]["point_estimate"]
        .as_f64()
        .map(|ns| ns * 1e-9)
        .ok_or_else(|| format!("{}: no median", path.display()))
}

fn human(s: f64) -> String {
    if s >= 1.0 {
        format!("{s:.3} s")
    } else if s >= 1e-3 {
        format!("{:.3} ms", s * 1e3)
    } else {
        format!("{:.2} µs", s * 1e6)
    }
}
