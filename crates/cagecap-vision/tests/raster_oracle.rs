//! The rasterizer against trimesh ray casting through pixel centres
//! (crane frame 0, and a synthetic sphere when the data is absent).

mod common;

use cagecap_geom::TriMesh;
use cagecap_geom::geometry::bounding_box;
use cagecap_geom::io::read_mesh;
use cagecap_testkit::{json, mesh_json};
use cagecap_vision::{NO_FACE, rasterize};

fn uv_sphere(n: usize) -> TriMesh {
    let (p, t) = cagecap_testkit::shapes::uv_sphere(n, [0.0, 1.0, 0.0]);
    TriMesh::new(p, t).unwrap()
}

const SCRIPT: &str = r#"
import trimesh
m = trimesh.Trimesh(np.array(data["V"]), np.array(data["F"]), process=False)
res = []
for cam in data["cams"]:
    K = np.array(cam["K"]); R = np.array(cam["R"]); t = np.array(cam["t"])
    w, h = cam["w"], cam["h"]
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    pix = np.stack([u.ravel(), v.ravel(), np.ones(w * h)], axis=1)
    d = (R.T @ np.linalg.solve(K, pix.T)).T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.tile(-R.T @ t, (w * h, 1))
    res.append(m.ray.intersects_first(o, d).tolist())
out(res)
"#;

#[test]
fn face_ids_agree_with_trimesh_ray_casting() {
    let Some(oracle) = cagecap_testkit::oracle() else {
        return;
    };
    let mesh = match cagecap_testkit::dataset_frame("crane", 0) {
        Some(p) => read_mesh(p).unwrap(),
        None => uv_sphere(60),
    };
    let (lo, hi) = bounding_box(mesh.positions());
    let cams: Vec<_> = common::ring_rig(lo, hi, 8, 240, 180)
        .into_iter()
        .take(2)
        .collect();
    let mut input = mesh_json(mesh.positions(), mesh.triangles());
    input["cams"] = json!(
        cams.iter()
            .map(|c| json!({"K": c.k, "R": c.r, "t": c.t, "w": c.width, "h": c.height}))
            .collect::<Vec<_>>()
    );
    let all: Vec<Vec<i64>> = serde_json::from_value(oracle.run(SCRIPT, &input)).unwrap();
    for (cam, theirs) in cams.iter().zip(&all) {
        let r = rasterize(&mesh, cam);
        let (mut relevant, mut agree) = (0usize, 0usize);
        for (&ours, &t) in r.face.iter().zip(theirs) {
            let ours = if ours == NO_FACE { -1 } else { ours as i64 };
            if ours >= 0 || t >= 0 {
                relevant += 1;
                agree += (ours == t) as usize;
            }
        }
        let rate = agree as f64 / relevant as f64;
        eprintln!(
            "{}: {agree}/{relevant} covered pixels agree ({:.4}%)",
            cam.name,
            100.0 * rate
        );
        assert!(
            relevant > 1000,
            "the subject should fill a good part of the view"
        );
        assert!(
            rate >= 0.999,
            "{}: face ids agree on only {:.4}% of pixels",
            cam.name,
            100.0 * rate
        );
    }
}
