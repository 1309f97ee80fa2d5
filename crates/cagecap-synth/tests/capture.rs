//! Captures: silhouettes agree with the ground truth re-rendered through the
//! written calibration, the rig frames the subject at ≈70% of the image
//! height, frame numbering follows the input's positions, and the same
//! arguments give byte-identical files whatever the thread count.

use cagecap_synth::capture::{
    CaptureOptions, FrameRange, PerformerOptions, synth_from_sequence, synth_performer,
};
use cagecap_synth::motion::{MotionParams, animate};
use cagecap_synth::performer::{Preset, performer};
use cagecap_synth::rig::RigSpec;
use cagecap_synth::skeleton::joint_positions;
use cagecap_vision::mask::read_mask;
use cagecap_vision::{read_rig, render_silhouette};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

mod bvh_reader;

fn tmp(name: &str) -> PathBuf {
    let d =
        Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("synth-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn tiny_capture() -> &'static Path {
    static D: OnceLock<PathBuf> = OnceLock::new();
    D.get_or_init(|| {
        let d = tmp("tiny");
        synth_performer(&d, &PerformerOptions::new(Preset::Tiny), &|_, _| {}).unwrap();
        d
    })
}

/// XOR of every silhouette against its ground-truth mesh re-rendered, in
/// percent of foreground pixels, and the vertical fill of each camera.
fn check_silhouettes(dir: &Path, frames: &[usize], max_xor_percent: f64) -> Vec<f64> {
    let cams = read_rig(dir).unwrap();
    let template = cagecap_geom::io::read_mesh(dir.join("template.obj")).unwrap();
    let mut fills = Vec::new();
    for cam in &cams {
        let (mut top, mut bottom) = (u32::MAX, 0u32);
        for &f in frames {
            let gt =
                cagecap_geom::io::read_mesh(dir.join("gt").join(format!("{f:06}.obj"))).unwrap();
            assert_eq!(gt.triangles(), template.triangles());
            let mask = read_mask(
                dir.join("silhouettes")
                    .join(&cam.name)
                    .join(format!("{f:06}.png")),
            )
            .unwrap();
            assert_eq!((mask.width, mask.height), (cam.width, cam.height));
            let again = render_silhouette(&gt, cam);
            let fg = mask.count();
            assert!(fg > 0, "{} frame {f}: empty silhouette", cam.name);
            let xor = mask
                .data
                .iter()
                .zip(&again.data)
                .filter(|(a, b)| (**a > 127) != (**b > 127))
                .count();
            let pct = 100.0 * xor as f64 / fg as f64;
            assert!(
                pct <= max_xor_percent,
                "{} frame {f}: XOR {pct:.3}%",
                cam.name
            );
            for y in 0..mask.height {
                if (0..mask.width).any(|x| mask.get(x as i64, y as i64)) {
                    top = top.min(y);
                    bottom = bottom.max(y);
                }
            }
            assert!(
                (0..mask.width)
                    .all(|x| !mask.get(x as i64, 0) && !mask.get(x as i64, mask.height as i64 - 1)),
                "{} frame {f}: the subject touches the image border",
                cam.name
            );
        }
        fills.push((bottom - top + 1) as f64 / cam.height as f64);
    }
    fills
}

#[test]
fn performer_silhouettes_match_the_ground_truth_and_fill_seventy_percent() {
    let dir = tiny_capture();
    let frames: Vec<usize> = (0..Preset::Tiny.frames()).collect();
    let fills = check_silhouettes(dir, &frames, 0.1);
    assert_eq!(fills.len(), 4);
    for f in fills {
        assert!(
            (0.66..0.74).contains(&f),
            "the subject spans {:.1}% of the height",
            100.0 * f
        );
    }
    for name in [
        "cameras.json",
        "template.obj",
        "cage.obj",
        "motion.bvh",
        "synth.json",
    ] {
        assert!(dir.join(name).is_file(), "{name} missing");
    }
    let img = image::open(dir.join("images/cam0/000000.png"))
        .unwrap()
        .to_rgb8();
    assert_eq!(img.dimensions(), (320, 240));
    assert_eq!(img.get_pixel(0, 0).0, cagecap_synth::render::GREEN_SCREEN);
    let mask = read_mask(dir.join("silhouettes/cam0/000000.png")).unwrap();
    let shaded = (0..240u32)
        .flat_map(|y| (0..320u32).map(move |x| (x, y)))
        .filter(|&(x, y)| mask.get(x as i64, y as i64))
        .filter(|&(x, y)| img.get_pixel(x, y).0 != cagecap_synth::render::GREEN_SCREEN)
        .count();
    assert_eq!(
        shaded,
        mask.count(),
        "every silhouette pixel is shaded, none is green"
    );
}

fn all_files(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push((
                    p.strip_prefix(dir).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                ));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn byte_identical_on_one_and_three_threads() {
    let mut opts = PerformerOptions::new(Preset::Tiny);
    opts.frames = Some(4);
    opts.seed = 5;
    let (a, b) = (tmp("det1"), tmp("det3"));
    rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap()
        .install(|| synth_performer(&a, &opts, &|_, _| {}).unwrap());
    rayon::ThreadPoolBuilder::new()
        .num_threads(3)
        .build()
        .unwrap()
        .install(|| synth_performer(&b, &opts, &|_, _| {}).unwrap());
    let (fa, fb) = (all_files(&a), all_files(&b));
    assert_eq!(fa.len(), fb.len());
    assert!(fa.len() > 20);
    for ((pa, ba), (pb, bb)) in fa.iter().zip(&fb) {
        assert_eq!(pa, pb);
        assert!(ba == bb, "{} differs between thread counts", pa.display());
    }
    let _ = std::fs::remove_dir_all(&a);
    let _ = std::fs::remove_dir_all(&b);
}

#[test]
fn bad_requests_are_errors() {
    let mut opts = PerformerOptions::new(Preset::Tiny);
    opts.frames = Some(0);
    assert!(synth_performer(&tmp("bad"), &opts, &|_, _| {}).is_err());
    let mut opts = PerformerOptions::new(Preset::Tiny);
    opts.capture.rig.cameras = 0;
    let e = synth_performer(&tmp("bad2"), &opts, &|_, _| {}).unwrap_err();
    assert!(e.to_string().contains("camera"), "{e}");
    let missing = tmp("no-such-sequence");
    let opts = CaptureOptions {
        rig: RigSpec::new(2, 64, 48),
        images: false,
    };
    let e = synth_from_sequence(&missing, &tmp("bad3"), FrameRange::ALL, &opts, &|_, _| {})
        .unwrap_err();
    assert!(e.to_string().contains("no-such-sequence"), "{e}");
}

#[test]
fn crane_frames_become_a_capture_numbered_by_position() {
    let Some(crane) = cagecap_testkit::dataset("crane") else {
        return;
    };
    let out = tmp("crane");
    let opts = CaptureOptions {
        rig: RigSpec::new(4, 400, 300),
        images: true,
    };
    let range = FrameRange::parse("5..8").unwrap();
    let s = synth_from_sequence(&crane, &out, range, &opts, &|_, _| {}).unwrap();
    assert_eq!(s.frames, vec![5, 6, 7]);
    assert!(out.join("gt/000005.obj").is_file() && !out.join("gt/000000.obj").exists());
    assert!(out.join("images/cam3/000007.png").is_file());
    let template = cagecap_geom::io::read_mesh(out.join("template.obj")).unwrap();
    let frame5 =
        cagecap_geom::io::read_mesh(cagecap_testkit::dataset_frame("crane", 5).unwrap()).unwrap();
    assert_eq!(template, frame5, "the template is the first selected frame");
    let fills = check_silhouettes(&out, &[5, 6, 7], 0.1);
    // Three frames of a crane kick span most of the fitted height.
    assert!(
        fills.iter().all(|&f| (0.66..0.74).contains(&f)),
        "{fills:?}"
    );
    let e = synth_from_sequence(
        &crane,
        &tmp("crane-bad"),
        FrameRange::parse("170..200").unwrap(),
        &opts,
        &|_, _| {},
    )
    .unwrap_err();
    assert!(e.to_string().contains("175 frames"), "{e}");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn written_motion_bvh_reads_back_to_the_performers_joint_positions() {
    // The file on disk, not just the writer's text: same joints, frames,
    // frame time and joint positions (to 1e-5 m) as the motion that posed
    // the ground truth.
    let dir = tiny_capture();
    let text = std::fs::read_to_string(dir.join("motion.bvh")).unwrap();
    let bvh = bvh_reader::parse(&text).unwrap();
    let opts = PerformerOptions::new(Preset::Tiny);
    let p = performer(Preset::Tiny.vertices(), opts.seed).unwrap();
    let poses = animate(
        opts.motion,
        &MotionParams {
            hip_height: p.rest_pose.root_translation[1],
            fps: opts.fps,
            frames: Preset::Tiny.frames(),
            amplitude: 1.0,
        },
    );
    assert_eq!(bvh.frames.len(), poses.len());
    assert!((bvh.frame_time - 1.0 / opts.fps).abs() < 1e-6);
    assert_eq!(bvh.joints.len(), p.skeleton.joints.len());
    for (a, b) in bvh.joints.iter().zip(&p.skeleton.joints) {
        assert_eq!((&a.name, a.parent), (&b.name, b.parent));
    }
    for (f, pose) in poses.iter().enumerate() {
        let ours = joint_positions(&p.skeleton, pose);
        for (j, (a, b)) in ours.iter().zip(&bvh.joint_positions(f)).enumerate() {
            let d = (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt();
            assert!(d < 1e-5, "frame {f} joint {j}: {a:?} vs {b:?}");
        }
    }
}
