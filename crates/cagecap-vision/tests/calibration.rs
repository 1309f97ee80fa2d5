//! Every calibration reader against the others on the same rig, and bad
//! calibration input.

use cagecap_vision::calib::{RigSource, matrix_to_quat, read_rig_with_source};
use cagecap_vision::camera::Camera;
use cagecap_vision::capture::Capture;
use cagecap_vision::mask::{Mask, write_mask};
use cagecap_vision::{read_rig, write_cameras_json};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("cagecap-calib-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Four cameras named like the Vlasic layout, around the origin.
fn rig(distortion: bool) -> Vec<Camera> {
    (0..4)
        .map(|i| {
            let a = i as f64 * 1.3 + 0.2;
            let eye = [3.0 * a.cos(), 0.4 + 0.3 * i as f64, 3.0 * a.sin()];
            let mut c = Camera::look_at(
                &format!("Camera{i}"),
                320,
                240,
                300.0 + 7.0 * i as f64,
                eye,
                [0.05, 0.1, -0.02],
                [0.0, 1.0, 0.0],
            )
            .unwrap();
            c.k[1][1] += 1.5 * i as f64;
            c.k[0][2] += 0.3 * i as f64;
            c.k[1][2] -= 0.7;
            if distortion {
                c.distortion = Some([-0.1 + 0.01 * i as f64, 0.02, 0.001, -0.0005 * i as f64, 0.0]);
            }
            c
        })
        .collect()
}

fn close(a: &Camera, b: &Camera) {
    let tol = |x: f64, y: f64| (x - y).abs() <= 1e-9 * (1.0 + y.abs());
    assert_eq!(a.name, b.name);
    assert_eq!((a.width, a.height), (b.width, b.height), "{}", a.name);
    for i in 0..3 {
        for j in 0..3 {
            assert!(
                tol(a.k[i][j], b.k[i][j]),
                "{} K[{i}][{j}]: {} vs {}",
                a.name,
                a.k[i][j],
                b.k[i][j]
            );
            assert!(
                tol(a.r[i][j], b.r[i][j]),
                "{} R[{i}][{j}]: {} vs {}",
                a.name,
                a.r[i][j],
                b.r[i][j]
            );
        }
        assert!(
            tol(a.t[i], b.t[i]),
            "{} t[{i}]: {} vs {}",
            a.name,
            a.t[i],
            b.t[i]
        );
    }
    let (da, db) = (
        a.distortion.unwrap_or([0.0; 5]),
        b.distortion.unwrap_or([0.0; 5]),
    );
    for k in 0..5 {
        assert!(
            tol(da[k], db[k]),
            "{} distortion[{k}]: {} vs {}",
            a.name,
            da[k],
            db[k]
        );
    }
}

fn write_colmap(dir: &Path, cams: &[Camera]) {
    let (mut c, mut im) = (
        String::from("# Camera list\n"),
        String::from("# Image list\n"),
    );
    for (i, cam) in cams.iter().enumerate() {
        let k = &cam.k;
        match cam.distortion {
            None => writeln!(
                c,
                "{} PINHOLE {} {} {} {} {} {}",
                i + 1,
                cam.width,
                cam.height,
                k[0][0],
                k[1][1],
                k[0][2] + 0.5,
                k[1][2] + 0.5
            ),
            Some(d) => writeln!(
                c,
                "{} OPENCV {} {} {} {} {} {} {} {} {} {}",
                i + 1,
                cam.width,
                cam.height,
                k[0][0],
                k[1][1],
                k[0][2] + 0.5,
                k[1][2] + 0.5,
                d[0],
                d[1],
                d[2],
                d[3]
            ),
        }
        .unwrap();
        let q = matrix_to_quat(&cam.r);
        for f in 0..2 {
            writeln!(
                im,
                "{} {} {} {} {} {} {} {} {} {}/{f:06}.png\n1.0 2.0 -1",
                2 * i + f + 1,
                q[0],
                q[1],
                q[2],
                q[3],
                cam.t[0],
                cam.t[1],
                cam.t[2],
                i + 1,
                cam.name
            )
            .unwrap();
        }
    }
    std::fs::write(dir.join("cameras.txt"), c).unwrap();
    std::fs::write(dir.join("images.txt"), im).unwrap();
}

fn projection_text(cam: &Camera) -> String {
    let p = cam.projection_matrix();
    p.iter()
        .map(|r| format!("{} {} {} {}\n", r[0], r[1], r[2], r[3]))
        .collect()
}

fn write_transforms(dir: &Path, cams: &[Camera]) {
    let frames: Vec<serde_json::Value> = cams
        .iter()
        .map(|cam| {
            let c = cam.center();
            let r = &cam.r;
            // camera-to-world rotation Rᵀ, OpenGL axes: negate columns 1, 2.
            let m: Vec<Vec<f64>> = (0..3)
                .map(|i| vec![r[0][i], -r[1][i], -r[2][i], c[i]])
                .chain([vec![0.0, 0.0, 0.0, 1.0]])
                .collect();
            let d = cam.distortion.unwrap_or([0.0; 5]);
            serde_json::json!({
                "file_path": format!("images/{}/000000.png", cam.name),
                "transform_matrix": m,
                "fl_x": cam.k[0][0], "fl_y": cam.k[1][1],
                "cx": cam.k[0][2] + 0.5, "cy": cam.k[1][2] + 0.5,
                "w": cam.width, "h": cam.height,
                "k1": d[0], "k2": d[1], "p1": d[2], "p2": d[3], "k3": d[4],
            })
        })
        .collect();
    let root = serde_json::json!({ "camera_model": "OPENCV", "frames": frames });
    std::fs::write(
        dir.join("transforms.json"),
        serde_json::to_string_pretty(&root).unwrap(),
    )
    .unwrap();
}

fn write_masks_per_camera(dir: &Path, cams: &[Camera]) {
    for c in cams {
        let d = dir.join("silhouettes").join(&c.name);
        std::fs::create_dir_all(&d).unwrap();
        write_mask(d.join("000000.png"), &Mask::new(c.width, c.height)).unwrap();
    }
}

#[test]
fn five_forms_of_one_pinhole_rig_agree() {
    let cams = rig(false);
    let mut got: Vec<(RigSource, Vec<Camera>)> = Vec::new();

    let d = tmp("json");
    write_cameras_json(d.join("cameras.json"), &cams).unwrap();
    let (c, s) = read_rig_with_source(&d).unwrap();
    assert_eq!(c, cams, "cameras.json must round-trip bit for bit");
    got.push((s, c));

    let d = tmp("colmap");
    std::fs::create_dir_all(d.join("sparse/0")).unwrap();
    write_colmap(&d.join("sparse/0"), &cams);
    got.push(read_rig_with_source(&d).unwrap());

    let d = tmp("pmat");
    std::fs::create_dir_all(d.join("calib")).unwrap();
    for c in &cams {
        std::fs::write(
            d.join("calib").join(format!("{}.P", c.name)),
            projection_text(c),
        )
        .unwrap();
    }
    write_masks_per_camera(&d, &cams);
    got.push(read_rig_with_source(&d).unwrap());

    let d = tmp("transforms");
    write_transforms(&d, &cams);
    got.push(read_rig_with_source(&d).unwrap());

    let d = tmp("vlasic");
    std::fs::create_dir_all(d.join("calibration")).unwrap();
    std::fs::create_dir_all(d.join("silhouettes")).unwrap();
    for (i, c) in cams.iter().enumerate() {
        std::fs::write(
            d.join("calibration").join(format!("Camera{i}.Pmat.cal")),
            projection_text(c),
        )
        .unwrap();
        write_mask(
            d.join("silhouettes")
                .join(format!("Silhouette{i}_0000.png")),
            &Mask::new(c.width, c.height),
        )
        .unwrap();
    }
    got.push(read_rig_with_source(&d).unwrap());
    let cap = Capture::open(&d).unwrap();
    assert_eq!(cap.frame_count(), 1);
    assert_eq!(cap.masks(0).unwrap().len(), 4);

    let sources: Vec<RigSource> = got.iter().map(|g| g.0).collect();
    assert_eq!(
        sources,
        [
            RigSource::CamerasJson,
            RigSource::Colmap,
            RigSource::ProjectionMatrices,
            RigSource::Transforms,
            RigSource::Vlasic
        ]
    );
    for (src, c) in &got {
        assert_eq!(c.len(), cams.len(), "{src:?}");
        for (a, b) in c.iter().zip(&cams) {
            close(a, b);
        }
    }
}

#[test]
fn distorted_rig_agrees_across_json_colmap_transforms_and_vlasic_rad() {
    let cams = rig(true);
    let d = tmp("djson");
    write_cameras_json(d.join("cameras.json"), &cams).unwrap();
    assert_eq!(read_rig(&d).unwrap(), cams);
    let d = tmp("dcolmap");
    write_colmap(&d, &cams);
    for (a, b) in read_rig(&d).unwrap().iter().zip(&cams) {
        close(a, b);
    }
    let d = tmp("dtransforms");
    write_transforms(&d, &cams);
    for (a, b) in read_rig(&d).unwrap().iter().zip(&cams) {
        close(a, b);
    }
    // Vlasic .rad holds radial terms only.
    let radial: Vec<Camera> = cams
        .iter()
        .map(|c| {
            let mut c = c.clone();
            c.distortion = c.distortion.map(|d| [d[0], d[1], 0.0, 0.0, 0.0]);
            c
        })
        .collect();
    let d = tmp("dvlasic");
    std::fs::create_dir_all(d.join("calibration")).unwrap();
    std::fs::create_dir_all(d.join("images")).unwrap();
    for (i, c) in radial.iter().enumerate() {
        std::fs::write(
            d.join("calibration").join(format!("Camera{i}.Pmat.cal")),
            projection_text(c),
        )
        .unwrap();
        let dd = c.distortion.unwrap();
        let k = &c.k;
        let rad = if i % 2 == 0 {
            format!("{} {}\n", dd[0], dd[1])
        } else {
            format!(
                "{} {} {}\n{} {} {}\n0 0 1\n{}\n{}\n",
                k[0][0], k[0][1], k[0][2], k[1][0], k[1][1], k[1][2], dd[0], dd[1]
            )
        };
        std::fs::write(d.join("calibration").join(format!("Camera{i}.rad")), rad).unwrap();
        write_mask(
            d.join("images").join(format!("Image{i}_0000.png")),
            &Mask::new(c.width, c.height),
        )
        .unwrap();
    }
    for (a, b) in read_rig(&d).unwrap().iter().zip(&radial) {
        close(a, b);
    }
}

#[test]
fn typos_and_bad_values_are_named() {
    let cams = rig(false);
    let d = tmp("typo");
    write_cameras_json(d.join("cameras.json"), &cams).unwrap();
    let text = std::fs::read_to_string(d.join("cameras.json")).unwrap();
    std::fs::write(
        d.join("cameras.json"),
        text.replacen("\"distortion\"", "\"distorion\"", 1)
            .replacen("\"height\"", "\"heigth\"", 1),
    )
    .unwrap();
    let e = read_rig(&d).unwrap_err().to_string();
    assert!(
        e.contains("cameras.json") && e.contains("line") && e.contains("heigth"),
        "{e}"
    );

    let mut bad = cams.clone();
    bad[2].r[1][1] *= 1.01;
    let e = write_cameras_json(d.join("cameras.json"), &bad)
        .unwrap_err()
        .to_string();
    assert!(e.contains("Camera2") && e.contains("orthonormal"), "{e}");
    // Nothing half-written: the typo'd file is still the one on disk.
    assert!(
        std::fs::read_to_string(d.join("cameras.json"))
            .unwrap()
            .contains("heigth")
    );

    let d = tmp("colmapbad");
    write_colmap(&d, &cams);
    let t = std::fs::read_to_string(d.join("cameras.txt")).unwrap();
    std::fs::write(d.join("cameras.txt"), t.replacen("PINHOLE", "PINHOL", 1)).unwrap();
    let e = read_rig(&d).unwrap_err().to_string();
    assert!(
        e.contains("cameras.txt") && e.contains("line 2") && e.contains("PINHOL"),
        "{e}"
    );

    let d = tmp("pbad");
    std::fs::create_dir_all(d.join("calib")).unwrap();
    write_masks_per_camera(&d, &cams);
    for c in &cams {
        std::fs::write(
            d.join("calib").join(format!("{}.P", c.name)),
            projection_text(c),
        )
        .unwrap();
    }
    std::fs::write(d.join("calib/Camera1.P"), "1 0 0 0\n0 1 0 0\n0 0 x 1\n").unwrap();
    let e = read_rig(&d).unwrap_err().to_string();
    assert!(
        e.contains("Camera1.P") && e.contains("line 3") && e.contains("\"x\""),
        "{e}"
    );

    let e = read_rig(tmp("empty")).unwrap_err().to_string();
    assert!(e.contains("no calibration found"), "{e}");
}

#[test]
fn capture_rejects_missing_frames_and_mismatched_sizes() {
    let cams = rig(false);
    let d = tmp("capture");
    write_cameras_json(d.join("cameras.json"), &cams).unwrap();
    write_masks_per_camera(&d, &cams);
    let cap = Capture::open(&d).unwrap();
    let e = cap.masks(3).unwrap_err().to_string();
    assert!(e.contains("frame 3"), "{e}");
    write_mask(
        d.join("silhouettes/Camera2/000000.png"),
        &Mask::new(100, 100),
    )
    .unwrap();
    let e = cap.masks(0).unwrap_err().to_string();
    assert!(
        e.contains("Camera2") && e.contains("100x100") && e.contains("320x240"),
        "{e}"
    );
    std::fs::write(d.join("silhouettes/Camera2/000000.png"), b"\x89PNG garbage").unwrap();
    let e = cap.masks(0).unwrap_err().to_string();
    assert!(e.contains("000000.png"), "{e}");
    std::fs::remove_dir_all(d.join("silhouettes/Camera3")).unwrap();
    let e = Capture::open(&d).unwrap_err().to_string();
    assert!(e.contains("Camera3"), "{e}");
}
