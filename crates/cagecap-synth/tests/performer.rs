//! The procedural performer: a closed 2-manifold template (our topology and
//! trimesh's `is_watertight`), a motion that keeps it closed, secondary
//! motion that is measurably not articulated, a BVH that reads back to the
//! same joints, and a cage that encloses the template.

mod bvh_reader;

use cagecap_geom::geometry::EdgeLengthDeviation;
use cagecap_geom::topology::Topology;
use cagecap_synth::motion::{Motion, MotionParams, animate};
use cagecap_synth::performer::{Performer, Preset, performer, secondary_dynamics};
use cagecap_synth::skeleton::{bvh_text, joint_positions};
use std::sync::OnceLock;

fn tiny() -> &'static Performer {
    static P: OnceLock<Performer> = OnceLock::new();
    P.get_or_init(|| performer(Preset::Tiny.vertices(), 0).unwrap())
}

fn params(p: &Performer, frames: usize) -> MotionParams {
    MotionParams {
        hip_height: p.rest_pose.root_translation[1],
        fps: 30.0,
        frames,
        amplitude: 1.0,
    }
}

#[test]
fn template_is_closed_manifold_and_near_the_target_size() {
    let p = tiny();
    let n = p.template.vertex_count();
    assert!(
        (1_700..2_300).contains(&n),
        "tiny performer has {n} vertices, want ≈2000"
    );
    let topo = Topology::new(&p.template);
    assert!(topo.is_closed(), "template has boundary edges");
    assert!(topo.is_manifold(), "template is not manifold");
    assert!(topo.is_oriented(), "template is not consistently oriented");
    assert_eq!(topo.component_count(), 1, "the body is one piece");
    assert!(
        cagecap_geom::geometry::signed_volume(&p.template) > 0.0,
        "normals point inward"
    );
    // The nominal performer is ≈1.7 m tall, standing on the floor.
    let (lo, hi) = cagecap_geom::geometry::bounding_box(p.template.positions());
    assert!(
        (1.6..1.85).contains(&(hi[1] - lo[1])),
        "height {}",
        hi[1] - lo[1]
    );
    assert!(lo[1].abs() < 0.03, "feet at {}", lo[1]);
}

#[test]
fn default_preset_has_about_ten_thousand_vertices() {
    let p = performer(Preset::Default.vertices(), 3).unwrap();
    let n = p.template.vertex_count();
    assert!(
        (9_000..11_000).contains(&n),
        "default performer has {n} vertices"
    );
    assert!(Topology::new(&p.template).is_closed());
}

#[test]
fn template_and_a_deformed_frame_are_watertight_for_trimesh() {
    let Some(oracle) = cagecap_testkit::oracle() else {
        return;
    };
    let p = tiny();
    let poses = animate(Motion::Medley, &params(p, 20));
    let states = secondary_dynamics(&poses, 30.0);
    let frame = p.deform(&poses[15], &states[15]);
    for pos in [p.template.positions().to_vec(), frame] {
        let v = cagecap_testkit::mesh_json(&pos, p.template.triangles());
        let r = oracle.run(
            "import trimesh\nm = trimesh.Trimesh(np.array(data['V']), np.array(data['F']), process=False)\n\
             out({'watertight': bool(m.is_watertight), 'winding': bool(m.is_winding_consistent), 'volume': float(m.volume)})",
            &v,
        );
        assert_eq!(r["watertight"], true, "{r}");
        assert_eq!(r["winding"], true, "{r}");
        assert!(r["volume"].as_f64().unwrap() > 0.0, "{r}");
    }
}

#[test]
fn motion_keeps_the_surface_closed_and_non_degenerate() {
    let p = tiny();
    let poses = animate(Motion::Medley, &params(p, 24));
    let states = secondary_dynamics(&poses, 30.0);
    let rest_area = cagecap_geom::geometry::surface_area(&p.template);
    for (f, (pose, s)) in poses.iter().zip(&states).enumerate() {
        let mut m = p.template.clone();
        m.set_positions(p.deform(pose, s)).unwrap();
        assert!(Topology::new(&m).is_closed());
        let area = cagecap_geom::geometry::surface_area(&m);
        assert!(
            (area / rest_area - 1.0).abs() < 0.25,
            "frame {f}: area ratio {}",
            area / rest_area
        );
        let vol = cagecap_geom::geometry::signed_volume(&m);
        assert!(vol > 0.0, "frame {f}: the surface turned inside out");
    }
}

/// Mean and median of the per-edge edge-length deviation (σ_e/μ_e).
fn deviation(p: &Performer, frames: &[Vec<[f64; 3]>]) -> (f64, f64) {
    let topo = Topology::new(&p.template);
    let mut acc = EdgeLengthDeviation::new(&topo);
    for f in frames {
        acc.add_frame(f).unwrap();
    }
    let (mut per_edge, _) = acc.finish();
    let mean = per_edge.iter().sum::<f64>() / per_edge.len() as f64;
    per_edge.sort_by(f64::total_cmp);
    (mean, per_edge[per_edge.len() / 2])
}

#[test]
fn secondary_motion_is_not_articulated() {
    let p = tiny();
    let poses = animate(Motion::Medley, &params(p, 40));
    let states = secondary_dynamics(&poses, 30.0);
    let lbs: Vec<_> = poses.iter().map(|q| p.skin(q)).collect();
    let full: Vec<_> = poses
        .iter()
        .zip(&states)
        .map(|(q, s)| p.deform(q, s))
        .collect();
    let ((mean_lbs, med_lbs), (mean_full, med_full)) = (deviation(p, &lbs), deviation(p, &full));
    // Skinning stretches only the edges near joints, so its typical (median)
    // edge keeps its length; secondary motion stretches the whole costume.
    assert!(
        med_full > 3.0 * med_lbs && mean_full > 1.3 * mean_lbs,
        "edge-length deviation with secondary motion (median {med_full:.5}, mean {mean_full:.5}) \
         is not well above LBS alone (median {med_lbs:.5}, mean {mean_lbs:.5})"
    );
    // And the secondary part is a real displacement, centimetres at the hem.
    let max_disp = lbs
        .iter()
        .zip(&full)
        .flat_map(|(a, b)| {
            a.iter().zip(b).map(|(x, y)| {
                ((x[0] - y[0]).powi(2) + (x[1] - y[1]).powi(2) + (x[2] - y[2]).powi(2)).sqrt()
            })
        })
        .fold(0.0, f64::max);
    assert!(max_disp > 0.03, "secondary displacement only {max_disp} m");
}

#[test]
fn bvh_reads_back_to_the_same_joint_positions() {
    let p = tiny();
    let poses = animate(Motion::Medley, &params(p, 30));
    let text = bvh_text(&p.skeleton, &poses, 1.0 / 30.0).unwrap();
    let bvh = bvh_reader::parse(&text).unwrap();
    assert_eq!(bvh.frames.len(), 30);
    assert!((bvh.frame_time - 1.0 / 30.0).abs() < 1e-6);
    assert_eq!(bvh.joints.len(), p.skeleton.joints.len());
    for (a, b) in bvh.joints.iter().zip(&p.skeleton.joints) {
        assert_eq!(a.name, b.name);
        assert_eq!(a.parent, b.parent, "{}", a.name);
    }
    for (f, pose) in poses.iter().enumerate() {
        let ours = joint_positions(&p.skeleton, pose);
        let read = bvh.joint_positions(f);
        for (j, (a, b)) in ours.iter().zip(&read).enumerate() {
            let d = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
            assert!(d < 1e-5, "frame {f} joint {j}: {a:?} vs {b:?}");
        }
    }
}

/// Ray-parity point-in-mesh test along a fixed, skewed direction.
fn inside(mesh: &cagecap_geom::TriMesh, p: [f64; 3]) -> bool {
    let d = [0.3113, 0.8571, 0.4103];
    let mut hits = 0;
    for f in 0..mesh.face_count() {
        let [a, b, c] = mesh.face_corners(f);
        let sub = |x: [f64; 3], y: [f64; 3]| [x[0] - y[0], x[1] - y[1], x[2] - y[2]];
        let cross = |x: [f64; 3], y: [f64; 3]| {
            [
                x[1] * y[2] - x[2] * y[1],
                x[2] * y[0] - x[0] * y[2],
                x[0] * y[1] - x[1] * y[0],
            ]
        };
        let dot = |x: [f64; 3], y: [f64; 3]| x[0] * y[0] + x[1] * y[1] + x[2] * y[2];
        let (e1, e2) = (sub(b, a), sub(c, a));
        let h = cross(d, e2);
        let det = dot(e1, h);
        if det.abs() < 1e-14 {
            continue;
        }
        let s = sub(p, a);
        let u = dot(s, h) / det;
        let q = cross(s, e1);
        let v = dot(d, q) / det;
        let t = dot(e2, q) / det;
        if u >= 0.0 && v >= 0.0 && u + v <= 1.0 && t > 0.0 {
            hits += 1;
        }
    }
    hits % 2 == 1
}

#[test]
fn cage_is_closed_coarse_and_encloses_the_template() {
    let p = tiny();
    let cage = cagecap_synth::cage::performer_cage(p).unwrap();
    let topo = Topology::new(&cage);
    assert!(
        topo.is_closed() && topo.is_manifold(),
        "cage is not a closed manifold"
    );
    assert_eq!(topo.component_count(), 1, "cage is in several pieces");
    assert!(
        cage.vertex_count() < p.template.vertex_count(),
        "cage has {} vertices",
        cage.vertex_count()
    );
    let outside: Vec<usize> = (0..p.template.vertex_count())
        .filter(|&i| !inside(&cage, p.template.positions()[i]))
        .collect();
    assert!(
        outside.is_empty(),
        "{} template vertices outside the cage, e.g. {:?}",
        outside.len(),
        &outside[..outside.len().min(5)]
    );
}

#[test]
fn seeds_vary_the_performer() {
    let a = performer(Preset::Tiny.vertices(), 1).unwrap();
    let b = performer(Preset::Tiny.vertices(), 1).unwrap();
    assert_eq!(a.template, b.template, "same seed, same performer");
    assert_ne!(a.template.positions(), tiny().template.positions());
    assert!(performer(10, 0).is_err());
}
