//! `cagecap info` run as a process: the JSON summary of a real frame, and a
//! one-line error with exit code 1 on a bad file.

use std::process::Command;

fn cagecap() -> Command {
    Command::new(env!("CARGO_BIN_EXE_cagecap"))
}

#[test]
fn info_json_on_crane_frame_0() {
    let Some(path) = cagecap_testkit::dataset_frame("crane", 0) else {
        return;
    };
    let out = cagecap()
        .arg("info")
        .arg(&path)
        .arg("--json")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8(out.stdout).unwrap();
    assert_eq!(
        stdout.trim().lines().count(),
        1,
        "exactly one JSON object: {stdout}"
    );
    let v: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    let keys = [
        "vertices",
        "faces",
        "area",
        "volume",
        "bbox_min",
        "bbox_max",
        "diagonal",
        "closed",
        "manifold",
        "components",
        "genus",
    ];
    let obj = v.as_object().unwrap();
    assert_eq!(obj.len(), keys.len(), "{v}");
    for k in keys {
        assert!(obj.contains_key(k), "missing {k}: {v}");
    }
    assert_eq!(v["vertices"], 10002);
    assert_eq!(v["faces"], 20000);
    assert!(v["area"].as_f64().unwrap() > 0.0);
    assert!(v["diagonal"].as_f64().unwrap() > 0.0);
    // Agrees with the library on the same file.
    let mesh = cagecap::geom::io::read_mesh(&path).unwrap();
    let t = cagecap::geom::topology::Topology::new(&mesh);
    assert_eq!(v["closed"], t.is_closed());
    assert_eq!(v["manifold"], t.is_manifold());
    assert_eq!(v["components"], t.component_count());
    assert_eq!(v["genus"], serde_json::json!(t.genus()));
    if !t.is_closed() {
        assert!(v["genus"].is_null());
    }
}

#[test]
fn info_on_a_bad_file_fails_with_one_line() {
    let dir = std::env::temp_dir().join(format!("cagecap-cli-info-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad.obj");
    std::fs::write(&bad, "v 0 0 0\nv 1 0 0\nf 1 2 9\n").unwrap();
    for path in [bad.clone(), dir.join("missing.obj")] {
        let out = cagecap()
            .arg("info")
            .arg(&path)
            .arg("--json")
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(1));
        assert!(out.stdout.is_empty(), "nothing on stdout on error");
        let err = String::from_utf8(out.stderr).unwrap();
        assert_eq!(err.trim_end().lines().count(), 1, "one-line error: {err}");
        assert!(
            err.starts_with("error: ") && err.contains(path.file_name().unwrap().to_str().unwrap()),
            "{err}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
