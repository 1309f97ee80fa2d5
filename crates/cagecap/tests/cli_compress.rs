//! `cagecap convert --compression … --compression-tolerance …`: each coding
//! keeps the decoded animation's E_RMS within the stated budget of the
//! fit's, `animation.ccq` reads back with that coding, and bad options are
//! usage or user errors with one line.

use cagecap::cage::Cage;
use cagecap::geom::{TriMesh, io};
use cagecap::register::compress::{Coding, decode};
use std::path::{Path, PathBuf};
use std::process::Command;

/// A 162-vertex sphere inside an icosahedral cage, moving by bumps no cage
/// reproduces exactly (so the fit's E_RMS is well above zero).
fn sequence(dir: &Path) -> (PathBuf, PathBuf) {
    let _ = std::fs::remove_dir_all(dir);
    let seq = dir.join("seq");
    std::fs::create_dir_all(&seq).unwrap();
    let (p, f) = cagecap_testkit::shapes::icosahedron(2.0);
    let cage = TriMesh::new(p, f).unwrap();
    Cage::new(cage.clone()).unwrap();
    io::write_mesh(dir.join("cage.obj"), &cage).unwrap();
    let (v, t) = cagecap_testkit::shapes::icosphere(2, 1.0);
    for frame in 0..12 {
        let s = frame as f64 * 0.3;
        let moved: Vec<[f64; 3]> = v
            .iter()
            .map(|p| {
                let bump = 0.08 * (3.0 * p[0] + s).sin() * (2.0 * p[1] - s).cos();
                [
                    p[0] * (1.0 + bump) + 0.1 * s.sin(),
                    p[1] * (1.0 + bump),
                    p[2] * (1.0 + bump),
                ]
            })
            .collect();
        io::write_mesh(
            seq.join(format!("f{frame:03}.obj")),
            &TriMesh::new(moved, t.clone()).unwrap(),
        )
        .unwrap();
    }
    (seq, dir.join("cage.obj"))
}

fn convert(seq: &Path, cage: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_cagecap"))
        .arg("convert")
        .arg(seq)
        .arg("--cage")
        .arg(cage)
        .arg("-o")
        .arg(out)
        .arg("--json")
        .args(extra)
        .output()
        .unwrap()
}

#[test]
fn every_coding_keeps_the_decoded_e_rms_within_its_budget() {
    let dir = std::env::temp_dir().join(format!("cagecap-cli-compress-{}", std::process::id()));
    let (seq, cage) = sequence(&dir);
    for (coding, tolerance) in [
        ("quantized", "2%"),
        ("delta", "2%"),
        ("pca", "2%"),
        ("pca", "0.5"),
    ] {
        let out_dir = dir.join(format!("out-{coding}-{tolerance}"));
        let out = convert(
            &seq,
            &cage,
            &out_dir,
            &[
                "--compression",
                coding,
                "--compression-tolerance",
                tolerance,
            ],
        );
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{coding} {tolerance}: {stderr}");
        let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        let e_rms = report["e_rms"].as_f64().unwrap();
        let decoded = report["e_rms_decoded"].as_f64().unwrap();
        let budget = report["compression_tolerance_e_rms"].as_f64().unwrap();
        assert!(e_rms > 0.1, "the fit should not be exact: {report}");
        let expected_budget = if tolerance == "2%" { 0.02 * e_rms } else { 0.5 };
        assert!((budget - expected_budget).abs() <= 1e-12 * expected_budget);
        assert!(
            decoded <= e_rms + budget,
            "{coding} {tolerance}: E_RMS {e_rms} → {decoded}, budget {budget}"
        );
        assert_eq!(report["compression_coding"], coding);
        let bytes = std::fs::read(out_dir.join("animation.ccq")).unwrap();
        assert_eq!(report["bytes_compressed"], bytes.len());
        let d = decode(&bytes).unwrap();
        assert_eq!(d.coding, Coding::parse(coding).unwrap());
        assert_eq!(d.cages.len(), 12);
        assert_eq!(report["compression_rank"], d.rank);
        assert_eq!(report["bytes_trajectories_compressed"], d.trajectory_bytes);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_compression_options_are_errors() {
    let dir = std::env::temp_dir().join(format!("cagecap-cli-compress-bad-{}", std::process::id()));
    let (seq, cage) = sequence(&dir);
    let out_dir = dir.join("out");
    for bad in ["0%", "-1", "lots", "nan%"] {
        let option = format!("--compression-tolerance={bad}");
        let out = convert(&seq, &cage, &out_dir, &[option.as_str()]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{bad}: {stderr}");
        assert_eq!(stderr.trim().lines().count(), 1, "{bad}: {stderr}");
        assert!(stderr.contains("--compression-tolerance"), "{stderr}");
    }
    let out = convert(&seq, &cage, &out_dir, &["--compression", "zip"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        !out_dir.exists(),
        "a rejected convert wrote {}",
        out_dir.display()
    );
    let _ = std::fs::remove_dir_all(&dir);
}
