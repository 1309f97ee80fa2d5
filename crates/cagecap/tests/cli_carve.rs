//! `cagecap carve` and `cagecap eval` run as processes on a small synthetic
//! capture (a sphere seen by six cameras), and their bad-input errors.

use cagecap_geom::TriMesh;
use cagecap_vision::capture::write_capture_masks;
use cagecap_vision::{Camera, render_silhouette, write_cameras_json};
use std::path::{Path, PathBuf};
use std::process::Command;

fn cagecap() -> Command {
    Command::new(env!("CARGO_BIN_EXE_cagecap"))
}

fn sphere(n: usize) -> TriMesh {
    let (p, t) = cagecap_testkit::shapes::uv_sphere(n, [0.0; 3]);
    TriMesh::new(p, t).unwrap()
}

fn capture(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cagecap-cli-carve-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let cams: Vec<Camera> = (0..6)
        .map(|i| {
            let a = i as f64 * std::f64::consts::TAU / 6.0;
            let el: f64 = if i % 2 == 0 { 0.4 } else { -0.2 };
            let eye = [
                5.0 * el.cos() * a.cos(),
                5.0 * el.sin(),
                5.0 * el.cos() * a.sin(),
            ];
            Camera::look_at(
                &format!("cam{i}"),
                320,
                240,
                250.0,
                eye,
                [0.0; 3],
                [0.0, 1.0, 0.0],
            )
            .unwrap()
        })
        .collect();
    write_cameras_json(dir.join("cameras.json"), &cams).unwrap();
    let mesh = sphere(40);
    let masks: Vec<_> = cams.iter().map(|c| render_silhouette(&mesh, c)).collect();
    write_capture_masks(&dir, &cams, 0, &masks).unwrap();
    cagecap_geom::io::write_mesh(dir.join("sphere.obj"), &mesh).unwrap();
    dir
}

fn json_of(out: &std::process::Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = String::from_utf8_lossy(&out.stdout);
    assert_eq!(s.trim().lines().count(), 1, "one JSON object: {s}");
    serde_json::from_str(s.trim()).unwrap()
}

fn fails(out: &std::process::Output, needle: &str) {
    assert_eq!(
        out.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(e.contains(needle), "expected {needle:?} in: {e}");
    assert_eq!(e.trim().lines().count(), 1, "one-line reason: {e}");
}

fn run(args: &[&dyn AsRef<std::ffi::OsStr>]) -> std::process::Output {
    let mut c = cagecap();
    for a in args {
        c.arg(a);
    }
    c.output().unwrap()
}

#[test]
fn carve_and_eval_a_sphere_capture() {
    let dir = capture("ok");
    let hull = dir.join("hull.obj");
    let pts = dir.join("points.ply");
    let v = json_of(&run(&[
        &"carve",
        &dir,
        &"--frame",
        &"0",
        &"--resolution",
        &"64",
        &"-o",
        &hull,
        &"--points",
        &pts,
        &"--json",
    ]));
    for k in [
        "voxels_kept",
        "vertices",
        "faces",
        "closed",
        "manifold",
        "xor_percent",
        "seconds",
    ] {
        assert!(v.get(k).is_some(), "missing {k}: {v}");
    }
    assert_eq!(v["closed"], true);
    assert_eq!(v["manifold"], true);
    assert!(v["xor_percent"].as_f64().unwrap() < 3.0, "{v}");
    let cloud = cagecap_geom::io::ply::read_point_cloud(&pts).unwrap();
    assert_eq!(cloud.points.len(), 20000);
    // The hull surrounds the unit sphere closely and normals point outward.
    for (p, n) in cloud.points.iter().zip(cloud.normals.as_ref().unwrap()) {
        let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
        assert!((r - 1.0).abs() < 0.15, "point at radius {r}");
        assert!(p[0] * n[0] + p[1] * n[1] + p[2] * n[2] > 0.0);
    }
    let e = json_of(&run(&[
        &"eval", &dir, &"--frame", &"0", &"--mesh", &hull, &"--json",
    ]));
    assert!((e["xor_percent"].as_f64().unwrap() - v["xor_percent"].as_f64().unwrap()).abs() < 1e-6);
    assert_eq!(e["per_camera"].as_object().unwrap().len(), 6);
    let e = json_of(&run(&[
        &"eval",
        &dir,
        &"--frame",
        &"0",
        &"--mesh",
        &dir.join("sphere.obj"),
        &"--json",
    ]));
    assert_eq!(
        e["xor_percent"].as_f64().unwrap(),
        0.0,
        "the mesh that made the masks matches them exactly"
    );
}

#[test]
fn bad_input_is_one_line_and_writes_nothing() {
    let dir = capture("bad");
    let hull = dir.join("hull.obj");
    let gone = |p: &Path| assert!(!p.exists(), "{} was written", p.display());
    fails(
        &run(&[&"carve", &dir, &"--frame", &"5", &"-o", &hull]),
        "frame 5",
    );
    gone(&hull);
    fails(
        &run(&[&"carve", &dir.join("nope"), &"--frame", &"0", &"-o", &hull]),
        "does not exist",
    );
    fails(
        &run(&[
            &"carve",
            &dir,
            &"--frame",
            &"0",
            &"-o",
            &dir.join("missing/hull.obj"),
        ]),
        "does not exist",
    );
    fails(
        &run(&[
            &"carve",
            &dir,
            &"--frame",
            &"0",
            &"-o",
            &dir.join("hull.xyz"),
        ]),
        "unknown mesh format",
    );
    std::fs::write(
        dir.join("silhouettes/cam3/000000.png"),
        b"\x89PNG\r\n\x1a\nbroken",
    )
    .unwrap();
    fails(
        &run(&[&"carve", &dir, &"--frame", &"0", &"-o", &hull]),
        "cam3",
    );
    gone(&hull);
    fails(
        &run(&[
            &"eval",
            &dir,
            &"--frame",
            &"0",
            &"--mesh",
            &dir.join("sphere.obj"),
        ]),
        "000000.png",
    );
    let text = std::fs::read_to_string(dir.join("cameras.json")).unwrap();
    std::fs::write(
        dir.join("cameras.json"),
        text.replacen("\"width\"", "\"widht\"", 1),
    )
    .unwrap();
    fails(
        &run(&[
            &"eval",
            &dir,
            &"--frame",
            &"0",
            &"--mesh",
            &dir.join("sphere.obj"),
        ]),
        "widht",
    );
    let out = run(&[&"carve", &dir]);
    assert_eq!(out.status.code(), Some(2), "bad usage exits 2");
}
