//! `cargo xtask fixtures [--check]`: the committed fixtures of cagecap-synth.
//!
//! `fixtures/synth-tiny/` is the capture of the procedural performer at the
//! `tiny` preset (4 cameras at 320×240, 10 frames, ≈2 000 vertices):
//! `cameras.json`, `silhouettes/`, `images/`, `template.obj`, `cage.obj`,
//! `gt/` (the golden meshes), `motion.bvh`, `synth.json`. Its tolerances are
//! in `fixtures/synth-tiny.tolerances.json`.
//!
//! `fixtures` regenerates the folder in place, `fixtures --check` generates
//! into `target/fixtures-check/` and leaves `fixtures/` alone; both then
//! compare what was generated with what was there before and fail on drift:
//! meshes by connectivity and vertex distance, images by decoded pixels,
//! JSON and BVH numbers within a tolerance, other files byte for byte; a
//! file missing on either side is drift too. `fixtures/` must stay under
//! 20 MB.

use crate::root;
use cagecap_synth::capture::{PerformerOptions, synth_performer};
use cagecap_synth::performer::Preset;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

const NAME: &str = "synth-tiny";
const MAX_BYTES: u64 = 20 * 1024 * 1024;

/// Tolerances of the comparison, written next to the fixture.
fn tolerances() -> serde_json::Value {
    serde_json::json!({
        "mesh_max_vertex_distance": 1e-6,
        "silhouette_max_differing_pixels_fraction": 0.001,
        "image_max_channel_difference": 3,
        "image_max_differing_pixels_fraction": 0.001,
        "number_max_difference": 1e-6,
    })
}

pub fn run(args: &[String]) -> Result<(), String> {
    let check = match args {
        [] => false,
        [a] if a == "--check" => true,
        _ => return Err("usage: cargo xtask fixtures [--check]".into()),
    };
    let fixtures = root().join("fixtures");
    let committed = fixtures.join(NAME);
    let out = if check {
        root().join("target").join("fixtures-check").join(NAME)
    } else {
        root().join("target").join("fixtures-new").join(NAME)
    };
    if out.exists() {
        std::fs::remove_dir_all(&out).map_err(|e| format!("{}: {e}", out.display()))?;
    }
    let opts = PerformerOptions::new(Preset::Tiny);
    let t = std::time::Instant::now();
    synth_performer(&out, &opts, &|_, _| {}).map_err(|e| e.to_string())?;
    eprintln!(
        "xtask fixtures: generated {} in {:.2} s",
        out.display(),
        t.elapsed().as_secs_f64()
    );
    let tol = tolerances();
    let drift = if check || committed.exists() {
        compare_dirs(&committed, &out, &tol)?
    } else {
        Vec::new() // first generation: nothing to drift from
    };
    if !check {
        std::fs::create_dir_all(&fixtures).map_err(|e| format!("{}: {e}", fixtures.display()))?;
        if committed.exists() {
            std::fs::remove_dir_all(&committed)
                .map_err(|e| format!("{}: {e}", committed.display()))?;
        }
        std::fs::rename(&out, &committed).map_err(|e| format!("{}: {e}", committed.display()))?;
        let text = serde_json::to_string_pretty(&tol).unwrap() + "\n";
        let tp = fixtures.join(format!("{NAME}.tolerances.json"));
        std::fs::write(&tp, text).map_err(|e| format!("{}: {e}", tp.display()))?;
    }
    let size = dir_size(&fixtures)?;
    if size > MAX_BYTES {
        return Err(format!(
            "fixtures/ holds {size} bytes, more than the 20 MB allowed"
        ));
    }
    if drift.is_empty() {
        eprintln!(
            "xtask fixtures: {NAME} matches what is committed ({:.1} MB in fixtures/)",
            size as f64 / 1e6
        );
        Ok(())
    } else {
        for d in drift.iter().take(20) {
            eprintln!("  drift: {d}");
        }
        Err(format!(
            "{} file(s) of fixtures/{NAME} drifted{}",
            drift.len(),
            if check {
                ""
            } else {
                " (regenerated; review and commit)"
            }
        ))
    }
}

fn dir_size(dir: &Path) -> Result<u64, String> {
    let mut total = 0;
    for f in list(dir)? {
        total += std::fs::metadata(dir.join(&f))
            .map(|m| m.len())
            .unwrap_or(0);
    }
    Ok(total)
}

/// Relative paths of every file under `dir`, sorted (empty if `dir` is absent).
fn list(dir: &Path) -> Result<Vec<PathBuf>, String> {
    fn walk(base: &Path, d: &Path, out: &mut Vec<PathBuf>) -> Result<(), String> {
        let rd = std::fs::read_dir(d).map_err(|e| format!("{}: {e}", d.display()))?;
        for e in rd {
            let p = e.map_err(|e| format!("{}: {e}", d.display()))?.path();
            if p.is_dir() {
                walk(base, &p, out)?;
            } else {
                out.push(p.strip_prefix(base).unwrap().to_path_buf());
            }
        }
        Ok(())
    }
    let mut out = Vec::new();
    if dir.is_dir() {
        walk(dir, dir, &mut out)?;
    }
    out.sort();
    Ok(out)
}

fn compare_dirs(old: &Path, new: &Path, tol: &serde_json::Value) -> Result<Vec<String>, String> {
    let a: BTreeMap<PathBuf, ()> = list(old)?.into_iter().map(|p| (p, ())).collect();
    let b: BTreeMap<PathBuf, ()> = list(new)?.into_iter().map(|p| (p, ())).collect();
    let mut drift = Vec::new();
    for p in a.keys().filter(|p| !b.contains_key(*p)) {
        drift.push(format!("{} is no longer generated", p.display()));
    }
    for p in b.keys() {
        if !a.contains_key(p) {
            drift.push(format!("{} is new", p.display()));
            continue;
        }
        if let Some(why) = compare_file(&old.join(p), &new.join(p), tol)? {
            drift.push(format!("{}: {why}", p.display()));
        }
    }
    Ok(drift)
}

fn compare_file(old: &Path, new: &Path, tol: &serde_json::Value) -> Result<Option<String>, String> {
    let ext = new.extension().and_then(|e| e.to_str()).unwrap_or("");
    let read = |p: &Path| std::fs::read(p).map_err(|e| format!("{}: {e}", p.display()));
    let (x, y) = (read(old)?, read(new)?);
    if x == y {
        return Ok(None);
    }
    match ext {
        "obj" => {
            let a = cagecap_geom::io::read_mesh(old).map_err(|e| e.to_string())?;
            let b = cagecap_geom::io::read_mesh(new).map_err(|e| e.to_string())?;
            if a.triangles() != b.triangles() || a.vertex_count() != b.vertex_count() {
                return Ok(Some(format!(
                    "connectivity changed ({} → {} vertices, {} → {} faces)",
                    a.vertex_count(),
                    b.vertex_count(),
                    a.face_count(),
                    b.face_count()
                )));
            }
            let d = a
                .positions()
                .iter()
                .zip(b.positions())
                .map(|(p, q)| {
                    ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
                })
                .fold(0.0, f64::max);
            let t = tol["mesh_max_vertex_distance"].as_f64().unwrap();
            Ok((d > t).then(|| format!("a vertex moved by {d:e} (tolerance {t:e})")))
        }
        "png" => {
            let dec = |b: &[u8], p: &Path| {
                image::load_from_memory(b)
                    .map(|i| i.to_rgb8())
                    .map_err(|e| format!("{}: {e}", p.display()))
            };
            let (a, b) = (dec(&x, old)?, dec(&y, new)?);
            if a.dimensions() != b.dimensions() {
                return Ok(Some(format!(
                    "size {:?} → {:?}",
                    a.dimensions(),
                    b.dimensions()
                )));
            }
            let silhouette = new.components().any(|c| c.as_os_str() == "silhouettes");
            let max_diff = if silhouette {
                0
            } else {
                tol["image_max_channel_difference"].as_u64().unwrap() as i32
            };
            let frac_tol = if silhouette {
                tol["silhouette_max_differing_pixels_fraction"]
                    .as_f64()
                    .unwrap()
            } else {
                tol["image_max_differing_pixels_fraction"].as_f64().unwrap()
            };
            let n = a.pixels().len();
            let differing = a
                .pixels()
                .zip(b.pixels())
                .filter(|(p, q)| (0..3).any(|i| (p.0[i] as i32 - q.0[i] as i32).abs() > max_diff))
                .count();
            let frac = differing as f64 / n as f64;
            Ok((frac > frac_tol)
                .then(|| format!("{differing} of {n} pixels differ (tolerance {frac_tol})")))
        }
        "json" | "bvh" => {
            let t = tol["number_max_difference"].as_f64().unwrap();
            let (sa, sb) = (String::from_utf8_lossy(&x), String::from_utf8_lossy(&y));
            Ok(compare_numbers(&sa, &sb, t))
        }
        _ => Ok(Some("bytes differ".into())),
    }
}

/// Compares two texts token by token: numbers within `tol` (relative to
/// max(1, |value|)), everything else exactly.
fn compare_numbers(a: &str, b: &str, tol: f64) -> Option<String> {
    let split = |s: &str| -> Vec<String> {
        s.split(|c: char| c.is_whitespace() || ",:[]{}\"".contains(c))
            .filter(|t| !t.is_empty())
            .map(str::to_owned)
            .collect()
    };
    let (ta, tb) = (split(a), split(b));
    if ta.len() != tb.len() {
        return Some(format!("{} → {} tokens", ta.len(), tb.len()));
    }
    for (i, (x, y)) in ta.iter().zip(&tb).enumerate() {
        match (x.parse::<f64>(), y.parse::<f64>()) {
            (Ok(u), Ok(v)) => {
                if (u - v).abs() > tol * u.abs().max(1.0) {
                    return Some(format!("number {i}: {x} → {y}"));
                }
            }
            _ if x != y => return Some(format!("token {i}: {x:?} → {y:?}")),
            _ => {}
        }
    }
    None
}

#[cfg(test)]
mod tests {
    #[test]
    fn numbers_compare_within_tolerance() {
        assert_eq!(
            super::compare_numbers("a 1.0 [2]", "a 1.0000001 [2]", 1e-6),
            None
        );
        assert!(super::compare_numbers("a 1.0", "a 1.1", 1e-6).is_some());
        assert!(super::compare_numbers("a 1.0", "b 1.0", 1e-6).is_some());
        assert!(super::compare_numbers("a 1.0", "a 1.0 2", 1e-6).is_some());
    }
}
