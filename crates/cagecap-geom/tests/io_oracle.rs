//! Oracle tests: trimesh loads the real frames to the same arrays, and
//! numpy's `np.load` reads our `.npy` files.

use cagecap_geom::io;
use cagecap_testkit::json;

#[test]
fn trimesh_reads_real_frames_the_same() {
    let Some(oracle) = cagecap_testkit::oracle() else {
        return;
    };
    for (name, frame) in [("crane", 0), ("horse-gallop", 1)] {
        let Some(path) = cagecap_testkit::dataset_frame(name, frame) else {
            return;
        };
        let ours = io::read_mesh(&path).unwrap();
        let dir = std::env::temp_dir().join(format!("cagecap-io-oracle-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // Our PLY (binary) and OFF writers must also load in trimesh identically.
        let ply = dir.join(format!("{name}.ply"));
        let off = dir.join(format!("{name}.off"));
        io::write_mesh(&ply, &ours).unwrap();
        io::write_mesh(&off, &ours).unwrap();
        let got = oracle.run(
            "import trimesh\nres = []\nfor p in data['paths']:\n    m = trimesh.load(p, process=False)\n    res.append({'V': np.ascontiguousarray(m.vertices, dtype='<f8').view('<u8').tolist(), 'F': np.asarray(m.faces).tolist()})\nout(res)",
            &json!({ "paths": [path.to_str().unwrap(), ply.to_str().unwrap(), off.to_str().unwrap()] }),
        );
        for (k, g) in got.as_array().unwrap().iter().enumerate() {
            // f64 bit patterns: JSON decimal text would not carry them exactly
            let v: Vec<[u64; 3]> = serde_json::from_value(g["V"].clone()).unwrap();
            let v: Vec<[f64; 3]> = v.iter().map(|p| p.map(f64::from_bits)).collect();
            let f: Vec<[u32; 3]> = serde_json::from_value(g["F"].clone()).unwrap();
            assert_eq!(v.len(), ours.vertex_count(), "{name} #{k}");
            assert_eq!(f, ours.triangles(), "{name} #{k}: faces differ");
            // exact: both sides parse the same decimal text to the nearest f64,
            // and our PLY/OFF writers keep every bit
            assert_eq!(v, ours.positions(), "{name} #{k}: vertices differ");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}

#[test]
fn numpy_loads_our_npy_and_we_load_numpys() {
    let Some(oracle) = cagecap_testkit::oracle() else {
        return;
    };
    let dir = std::env::temp_dir().join(format!("cagecap-npy-oracle-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let a64 = dir.join("a64.npy");
    let a32 = dir.join("a32.npy");
    let data: Vec<f64> = (0..60)
        .map(|i| (i as f64).sin() * 1e3 + 1.0 / 3.0)
        .collect();
    io::npy::write_npy(&a64, &[5, 4, 3], &data).unwrap();
    let d32: Vec<f32> = data.iter().map(|&v| v as f32).collect();
    io::npy::write_npy(&a32, &[60], &d32).unwrap();
    let theirs = dir.join("theirs.npy");
    let got = oracle.run(
        "a = np.load(data['a64']); b = np.load(data['a32'])\n\
np.save(data['theirs'], np.arange(24, dtype='>f8').reshape(2, 3, 4) / 7)\n\
out({'s64': list(a.shape), 'd64': a.dtype.str, 'v64': a.ravel().view('<u8').tolist(), 'c': bool(a.flags['C_CONTIGUOUS']),\n\
     's32': list(b.shape), 'd32': b.dtype.str, 'v32': b.view('<u4').tolist()})",
        &json!({"a64": a64, "a32": a32, "theirs": theirs}),
    );
    assert_eq!(got["s64"], json!([5, 4, 3]));
    assert_eq!(got["d64"], json!("<f8"));
    assert_eq!(got["c"], json!(true));
    let v: Vec<u64> = serde_json::from_value(got["v64"].clone()).unwrap();
    assert_eq!(v, data.iter().map(|x| x.to_bits()).collect::<Vec<_>>());
    assert_eq!(got["s32"], json!([60]));
    assert_eq!(got["d32"], json!("<f4"));
    let v: Vec<u32> = serde_json::from_value(got["v32"].clone()).unwrap();
    assert_eq!(v, d32.iter().map(|x| x.to_bits()).collect::<Vec<_>>());
    let t = io::npy::read_npy::<f64>(&theirs).unwrap();
    assert_eq!(t.shape, vec![2, 3, 4]);
    assert_eq!(t.data, (0..24).map(|i| i as f64 / 7.0).collect::<Vec<_>>());
    let _ = std::fs::remove_dir_all(&dir);
}
