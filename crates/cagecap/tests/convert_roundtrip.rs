//! `cagecap convert` end to end: a sequence made by deforming a known cage
//! is converted back with that cage and every vertex constrained; the
//! report's E_RMS is ~0 and every output is written. Bad inputs give exit 1.

use cagecap::cage::{Cage, Weights, deform, mean_value_coordinates};
use cagecap::geom::{TriMesh, io};
use std::process::Command;

fn icosahedron(r: f64) -> TriMesh {
    let (p, f) = cagecap_testkit::shapes::icosahedron(r);
    TriMesh::new(p, f).unwrap()
}

/// `cagecap ik --binding <binding> --constraints <constraints> <extra...>`.
fn run_ik(
    binding: &std::path::Path,
    constraints: &std::path::Path,
    extra: &[&str],
) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_cagecap"))
        .arg("ik")
        .arg("--binding")
        .arg(binding)
        .arg("--constraints")
        .arg(constraints)
        .args(extra)
        .output()
        .unwrap()
}

#[test]
fn convert_recovers_a_cage_made_sequence() {
    let dir = std::env::temp_dir().join(format!("cagecap-convert-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let seq = dir.join("seq");
    std::fs::create_dir_all(&seq).unwrap();
    let cage_mesh = icosahedron(2.0);
    io::write_mesh(dir.join("cage.obj"), &cage_mesh).unwrap();
    let (cage, _) = Cage::new(cage_mesh).unwrap();
    // Template: a squashed icosahedron inside the cage.
    let small: Vec<[f64; 3]> = icosahedron(1.0)
        .positions()
        .iter()
        .map(|p| [p[0], 0.6 * p[1], p[2] + 0.1 * p[0]])
        .collect();
    let template = TriMesh::new(small, icosahedron(1.0).triangles().to_vec()).unwrap();
    let w = Weights::Dense(mean_value_coordinates(&cage, template.positions()));
    for f in 0..6 {
        let t = f as f64 * 0.4;
        let c: Vec<[f64; 3]> = cage
            .positions()
            .iter()
            .map(|p| {
                [
                    p[0] + 0.2 * (t + p[1]).sin(),
                    p[1] * (1.0 + 0.1 * t.cos()),
                    p[2],
                ]
            })
            .collect();
        let mut out = vec![[0.0; 3]; template.vertex_count()];
        deform(&w, &c, &mut out).unwrap();
        io::write_mesh(
            seq.join(format!("frame_{f:03}.obj")),
            &TriMesh::new(out, template.triangles().to_vec()).unwrap(),
        )
        .unwrap();
    }
    let out_dir = dir.join("out");
    let out = Command::new(env!("CARGO_BIN_EXE_cagecap"))
        .args([
            "convert",
            seq.to_str().unwrap(),
            "--cage",
            dir.join("cage.obj").to_str().unwrap(),
            "-o",
        ])
        .arg(&out_dir)
        .arg("--json")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["frames"], 6);
    assert_eq!(report["cage_vertices"], 12);
    // OBJ output keeps ~1e-6 relative precision? The fit itself is exact:
    assert!(report["e_rms"].as_f64().unwrap() < 1e-3, "{report}");
    for k in [
        "e_rms",
        "mean_rel",
        "max_rel",
        "edge_length_variation",
        "volume_change_rms",
        "seconds",
        "bytes_raw",
        "bytes_compressed",
        "compression_ratio",
        "per_frame_floats",
        "vertices",
    ] {
        assert!(report[k].is_number(), "{k} missing: {report}");
    }
    let on_disk: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("report.json")).unwrap())
            .unwrap();
    assert_eq!(on_disk["frames"], 6);
    assert_eq!(
        std::fs::read_dir(out_dir.join("meshes")).unwrap().count(),
        6
    );
    assert_eq!(std::fs::read_dir(out_dir.join("cages")).unwrap().count(), 6);
    let traj = io::npy::read_npy::<f32>(out_dir.join("trajectories.npy")).unwrap();
    assert_eq!(traj.shape, vec![6, 12, 3]);
    assert!(out_dir.join("binding.ccb").is_file() && out_dir.join("animation.ccq").is_file());
    // CageIK on the binding convert wrote: drag one anchor, the mesh follows.
    let target = {
        let t = template.triangles()[3];
        let p = template.positions();
        let mut q = [0.0; 3];
        for c in 0..3 {
            for d in 0..3 {
                q[d] += p[t[c] as usize][d] / 3.0;
            }
        }
        [q[0] + 0.2, q[1], q[2] - 0.1]
    };
    let cons = dir.join("drag.json");
    std::fs::write(
        &cons,
        serde_json::json!({"alpha": 1, "beta": 0.1, "anchors": [{"face": 3, "bary": [1.0/3.0, 1.0/3.0, 1.0/3.0], "target": target}]})
            .to_string(),
    )
    .unwrap();
    let ik = run_ik(
        &out_dir.join("binding.ccb"),
        &cons,
        &[
            "-o",
            dir.join("posed.obj").to_str().unwrap(),
            "--cage-out",
            dir.join("posed_cage.obj").to_str().unwrap(),
            "--json",
        ],
    );
    assert!(
        ik.status.success(),
        "{}",
        String::from_utf8_lossy(&ik.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&ik.stdout).unwrap();
    assert!(
        summary["max_anchor_error"].as_f64().unwrap() < 1e-6,
        "{summary}"
    );
    assert_eq!(
        io::read_mesh(dir.join("posed.obj")).unwrap().vertex_count(),
        template.vertex_count()
    );
    assert_eq!(
        io::read_mesh(dir.join("posed_cage.obj"))
            .unwrap()
            .vertex_count(),
        12
    );
    // A screen-space drag (§2.3.3) from a camera in cameras.json form.
    let camera = serde_json::json!({
        "name": "front", "width": 200, "height": 160,
        "k": [[200.0, 0.0, 100.0], [0.0, 200.0, 80.0], [0.0, 0.0, 1.0]],
        "r": [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]],
        "t": [0.0, 0.0, 5.0]
    });
    std::fs::write(
        &cons,
        serde_json::json!({"beta": 0.1, "drags": [{"camera": camera, "from": [100, 80], "to": [130, 70]}]})
            .to_string(),
    )
    .unwrap();
    let ik = run_ik(
        &out_dir.join("binding.ccb"),
        &cons,
        &["-o", dir.join("dragged.obj").to_str().unwrap(), "--json"],
    );
    assert!(
        ik.status.success(),
        "{}",
        String::from_utf8_lossy(&ik.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&ik.stdout).unwrap();
    assert_eq!(summary["drags"], 1, "{summary}");
    assert!(
        summary["max_anchor_error"].as_f64().unwrap() < 1e-6,
        "{summary}"
    );
    // A drag starting where the view sees no surface: exit 1, named.
    std::fs::write(
        &cons,
        serde_json::json!({"drags": [{"camera": camera, "from": [2, 2], "to": [130, 70]}]})
            .to_string(),
    )
    .unwrap();
    let bad = run_ik(
        &out_dir.join("binding.ccb"),
        &cons,
        &["-o", dir.join("x.obj").to_str().unwrap()],
    );
    assert_eq!(bad.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("sees no surface"));
    // --refine: the saved binding carries local sparse weights.
    let refined_dir = dir.join("refined");
    let out = Command::new(env!("CARGO_BIN_EXE_cagecap"))
        .args([
            "convert",
            seq.to_str().unwrap(),
            "--cage",
            dir.join("cage.obj").to_str().unwrap(),
            "--refine",
            "--json",
            "-o",
        ])
        .arg(&refined_dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for k in [
        "e_rms_before_refine",
        "refine_iterations",
        "refine_best_iteration",
    ] {
        assert!(report[k].is_number(), "{k} missing: {report}");
    }
    // 8 of the 12 cage vertices per vertex: near the exact fit, not at it.
    assert!(report["e_rms"].as_f64().unwrap() < 0.5, "{report}");
    let b = cagecap_cage::Binding::load(refined_dir.join("binding.ccb")).unwrap();
    let Weights::Sparse(sw) = &b.weights else {
        panic!("refined binding weights are not sparse")
    };
    for i in 0..sw.rows {
        let (c, v) = sw.row(i);
        assert!(c.len() <= 8 && v.iter().all(|&x| x > 0.0));
        assert!((v.iter().sum::<f64>() - 1.0).abs() < 1e-9);
    }
    // Malformed constraints: exit 1 with the file named.
    std::fs::write(
        &cons,
        r#"{"anchors": [{"face": 3, "bary": [1, 0], "target": [0, 0, 0]}]}"#,
    )
    .unwrap();
    let bad = run_ik(
        &out_dir.join("binding.ccb"),
        &cons,
        &["-o", dir.join("x.obj").to_str().unwrap()],
    );
    assert_eq!(bad.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("drag.json"));
    // A missing sequence is a one-line user error with exit code 1.
    let bad = Command::new(env!("CARGO_BIN_EXE_cagecap"))
        .args([
            "convert",
            dir.join("nope").to_str().unwrap(),
            "-o",
            out_dir.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(1));
    let _ = std::fs::remove_dir_all(&dir);
}

/// `--capture`: the reconstruction's silhouette XOR error (§3.3.4) against
/// the committed synth-tiny capture, on its first two ground-truth frames.
#[test]
fn convert_reports_the_silhouette_error_against_a_capture() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/synth-tiny");
    let dir = std::env::temp_dir().join(format!("cagecap-convert-xor-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let seq = dir.join("seq");
    std::fs::create_dir_all(&seq).unwrap();
    for f in ["000000.obj", "000001.obj"] {
        std::fs::copy(root.join("gt").join(f), seq.join(f)).unwrap();
    }
    let out = Command::new(env!("CARGO_BIN_EXE_cagecap"))
        .args(["convert", seq.to_str().unwrap(), "--cage-vertices", "40"])
        .args(["--capture", root.to_str().unwrap(), "--json", "-o"])
        .arg(dir.join("out"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let xor = report["xor_percent"].as_f64().unwrap();
    let worst = report["xor_percent_max"].as_f64().unwrap();
    eprintln!(
        "synth-tiny, 2 frames, 40-vertex cage: E_RMS {}, XOR {xor:.2}% (max {worst:.2}%)",
        report["e_rms"]
    );
    // A faithful reconstruction overlaps the captured silhouettes closely,
    // but not pixel-exactly (cage approximation, mask resolution).
    assert!(xor > 0.0 && xor <= worst && worst < 25.0, "{report}");
    // The automatic cage's vertices were placed to fit the two frames,
    // never raising the sampled fit error.
    let fit = &report["cage_fit"];
    assert!(fit["iterations"].as_u64().unwrap() >= 1, "{report}");
    assert!(
        fit["objective_after"].as_f64().unwrap() <= fit["objective_before"].as_f64().unwrap(),
        "{report}"
    );
    // A capture shorter than the sequence is refused.
    let short = Command::new(env!("CARGO_BIN_EXE_cagecap"))
        .args([
            "convert",
            root.join("gt").to_str().unwrap(),
            "--cage-vertices",
            "40",
        ])
        .args(["--capture", dir.to_str().unwrap(), "-o"])
        .arg(dir.join("out2"))
        .output()
        .unwrap();
    assert_eq!(short.status.code(), Some(1));
    let _ = std::fs::remove_dir_all(&dir);
}
