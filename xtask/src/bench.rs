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
    /// Inputs: datasets as `dataset:<name>:<frame>` or plain arguments.
    inputs: &'static [&'static str],
}

const ROWS: &[Row] = &[Row {
    name: "cotmatrix",
    what: "cotangent Laplacian, crane frame 0 (vs igl.cotmatrix)",
    package: "cagecap-geom",
    target: "laplacian",
    id: "laplacian/cotangent_crane",
    peer: "cotmatrix.py",
    inputs: &["dataset:crane:0"],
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
}];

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

/// `dataset:<name>:<frame>` → the unpacked frame's path; anything else as is.
fn resolve_input(spec: &str) -> Result<String, String> {
    let Some(rest) = spec.strip_prefix("dataset:") else {
        return Ok(spec.to_string());
    };
    let (name, frame) = rest
        .split_once(':')
        .ok_or_else(|| format!("bad input spec {spec:?}"))?;
    let frame: usize = frame
        .parse()
        .map_err(|_| format!("bad frame in {spec:?}"))?;
    let path = if frame == usize::MAX {
        cagecap_testkit::dataset(name)
    } else {
        cagecap_testkit::dataset_frame(name, frame)
    }
    .ok_or_else(|| format!("dataset {name} is not available here"))?;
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
