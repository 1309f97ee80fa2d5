//! `cagecap demo` end to end on a short performance: every output of the
//! conversion layout is written, the report is consistent with the stdout
//! JSON, and the reconstruction error is finite and within the bound
//! measured for the default performer. Bad options give exit 1 with one line.

use std::path::Path;
use std::process::Command;

/// E_RMS measured for 8 frames, 141-vertex MVC cage, every vertex
/// constrained, measured 5.01 (max_rel 0.062) on the dev build; the bound leaves
/// room for small changes of the performer or the autocage.
const E_RMS_BOUND: f64 = 10.0;

fn temp_dir(tag: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("cagecap-demo-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn nonempty(p: &Path) -> bool {
    std::fs::metadata(p).map(|m| m.len() > 0).unwrap_or(false)
}

#[test]
fn demo_writes_the_conversion_and_a_sane_report() {
    let dir = temp_dir("run");
    let out = Command::new(env!("CARGO_BIN_EXE_cagecap"))
        .args(["demo", "--frames", "8", "--json", "-o"])
        .arg(&dir)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "demo failed: {stderr}");
    eprintln!("{stderr}");
    assert!(stderr.contains("E_RMS"), "no summary on stderr: {stderr}");

    for f in 0..8 {
        let name = format!("{f:06}.obj");
        assert!(nonempty(&dir.join("meshes").join(&name)), "meshes/{name}");
        assert!(nonempty(&dir.join("cages").join(&name)), "cages/{name}");
    }
    assert!(!dir.join("meshes").join("000008.obj").exists());
    for f in [
        "binding.ccb",
        "animation.ccq",
        "trajectories.npy",
        "report.json",
    ] {
        assert!(nonempty(&dir.join(f)), "{f} missing or empty");
    }

    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap();
    let stdout: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&out.stdout).trim()).unwrap();
    assert_eq!(report["frames"], 8);
    assert_eq!(report["vertices"], stdout["vertices"]);
    assert_eq!(report["e_rms"], stdout["e_rms"]);
    let cage_vertices = report["cage_vertices"].as_u64().unwrap() as usize;
    assert!(
        (60..=200).contains(&cage_vertices),
        "cage of {cage_vertices} vertices for a target of 141"
    );
    assert_eq!(report["per_frame_floats"], (3 * cage_vertices) as u64);
    assert_eq!(report["constraints"], report["vertices"]);
    let vertices = report["vertices"].as_u64().unwrap();
    assert!((9_000..=11_000).contains(&vertices), "{vertices} vertices");

    let e_rms = report["e_rms"].as_f64().unwrap();
    assert!(
        e_rms.is_finite() && e_rms > 0.0 && e_rms < E_RMS_BOUND,
        "E_RMS {e_rms} outside (0, {E_RMS_BOUND})"
    );
    let max_rel = report["max_rel"].as_f64().unwrap();
    assert!(max_rel.is_finite() && max_rel < 0.2, "max_rel {max_rel}");
    assert!(report["compression_ratio"].as_f64().unwrap() > 1.0);
    // The container adds at most 2 % to E_RMS (its default tolerance).
    let decoded = report["e_rms_decoded"].as_f64().unwrap();
    assert!(decoded <= 1.02 * e_rms, "E_RMS {e_rms} → {decoded} decoded");
    // Silhouettes of the reconstruction against the demo's capture.
    let xor = report["xor_percent"].as_f64().unwrap();
    let xor_max = report["xor_percent_max"].as_f64().unwrap();
    assert!(
        xor > 0.0 && xor <= xor_max && xor_max < 20.0,
        "XOR {xor} % (max {xor_max} %)"
    );
    assert!(stderr.contains("% XOR"), "{stderr}");
    for cam in 0..4 {
        assert!(
            nonempty(
                &dir.join("capture")
                    .join("silhouettes")
                    .join(format!("cam{cam}"))
                    .join("000007.png")
            ),
            "capture silhouette of camera {cam}"
        );
    }
    for s in [
        "synth",
        "autocage",
        "capture",
        "bind",
        "factorize",
        "frames",
        "compress",
    ] {
        assert!(
            stdout["stage_seconds"][s]
                .as_f64()
                .is_some_and(|t| t >= 0.0),
            "stage {s} not timed"
        );
    }

    // trajectories.npy: F×n×3 float32 in NumPy's format.
    let npy = std::fs::read(dir.join("trajectories.npy")).unwrap();
    assert_eq!(&npy[..6], b"\x93NUMPY");
    let header = String::from_utf8_lossy(&npy[10..128.min(npy.len())]);
    assert!(
        header.contains(&format!("(8, {cage_vertices}, 3)")),
        "npy header {header}"
    );
    let header_len = u16::from_le_bytes([npy[8], npy[9]]) as usize;
    assert_eq!(npy.len(), 10 + header_len + 8 * cage_vertices * 3 * 4);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn demo_bad_options_exit_1_with_one_line() {
    let dir = temp_dir("bad");
    for bad in [
        vec!["--constraints", "0%"],
        vec!["--constraints", "lots"],
        vec!["--frames", "0"],
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_cagecap"))
            .arg("demo")
            .args(&bad)
            .arg("-o")
            .arg(&dir)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{bad:?}: {stderr}");
        assert_eq!(stderr.trim().lines().count(), 1, "{bad:?}: {stderr}");
        assert!(stderr.starts_with("error: "), "{bad:?}: {stderr}");
    }
    assert!(!dir.exists(), "a rejected demo wrote {}", dir.display());
}

#[test]
fn demo_help_has_an_example() {
    let out = Command::new(env!("CARGO_BIN_EXE_cagecap"))
        .args(["demo", "--help"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let help = String::from_utf8_lossy(&out.stdout);
    assert!(help.contains("cagecap demo -o out/demo"), "{help}");
}
