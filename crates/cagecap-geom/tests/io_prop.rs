//! Property tests: write → read round-trips of every format, and readers fed
//! random bytes and mutated valid files never panic.

use cagecap_geom::TriMesh;
use cagecap_geom::io::{PlyFormat, npy, obj, off, ply};
use proptest::prelude::*;
use std::path::Path;

fn coord() -> impl Strategy<Value = f64> {
    prop_oneof![
        proptest::num::f64::NORMAL | proptest::num::f64::SUBNORMAL | proptest::num::f64::ZERO,
        -10.0..10.0f64,
    ]
}

fn mesh() -> impl Strategy<Value = TriMesh> {
    (1usize..40).prop_flat_map(|n| {
        (
            proptest::collection::vec([coord(), coord(), coord()], n),
            proptest::collection::vec([0..n as u32, 0..n as u32, 0..n as u32], 0..60),
        )
            .prop_map(|(p, t)| TriMesh::new(p, t).unwrap())
    })
}

fn bits(m: &TriMesh) -> Vec<[u64; 3]> {
    m.positions().iter().map(|p| p.map(f64::to_bits)).collect()
}

fn encode(m: &TriMesh, fmt: &str) -> Vec<u8> {
    let mut v = Vec::new();
    match fmt {
        "obj" => obj::write_obj_to(&mut v, m).unwrap(),
        "off" => off::write_off_to(&mut v, m).unwrap(),
        "ply-ascii" => ply::write_ply_to(&mut v, m, PlyFormat::Ascii).unwrap(),
        "ply-le" => ply::write_ply_to(&mut v, m, PlyFormat::BinaryLittleEndian).unwrap(),
        "ply-be" => ply::write_ply_to(&mut v, m, PlyFormat::BinaryBigEndian).unwrap(),
        _ => unreachable!(),
    }
    v
}

const FORMATS: [&str; 5] = ["obj", "off", "ply-ascii", "ply-le", "ply-be"];

/// Every reader on the same bytes; only the absence of a panic is checked
/// here (the corpus and format tests check the errors themselves).
fn all_readers(bytes: &[u8]) {
    let p = Path::new("fuzz");
    let _ = obj::parse_obj(bytes, p);
    let _ = off::parse_off(bytes, p);
    let _ = ply::parse_ply(bytes, p);
    let _ = ply::parse_point_cloud(bytes, p);
    let _ = npy::parse_npy::<f64>(bytes, p);
    let _ = npy::parse_npy::<f32>(bytes, p);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn round_trips_are_exact(m in mesh()) {
        let p = Path::new("rt");
        for fmt in FORMATS {
            let bytes = encode(&m, fmt);
            let r = match fmt {
                "obj" => obj::parse_obj(&bytes, p),
                "off" => off::parse_off(&bytes, p),
                _ => ply::parse_ply(&bytes, p),
            };
            let r = r.map_err(|e| TestCaseError::fail(format!("{fmt}: {e}")))?;
            prop_assert_eq!(bits(&r), bits(&m), "{}", fmt);
            prop_assert_eq!(r.triangles(), m.triangles(), "{}", fmt);
        }
    }

    #[test]
    fn npy_round_trips(shape in proptest::collection::vec(0usize..5, 0..4), seed in any::<u64>()) {
        let n: usize = shape.iter().product();
        let d64: Vec<f64> = (0..n).map(|i| f64::from_bits(seed.wrapping_mul(i as u64 + 1).rotate_left(17))).collect();
        let d32: Vec<f32> = (0..n).map(|i| f32::from_bits((seed >> 7) as u32 ^ (i as u32).wrapping_mul(2654435761))).collect();
        let p = Path::new("rt.npy");
        let a = npy::parse_npy::<f64>(&npy::encode_npy(&shape, &d64).unwrap(), p).unwrap();
        prop_assert_eq!(&a.shape, &shape);
        prop_assert_eq!(a.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), d64.iter().map(|v| v.to_bits()).collect::<Vec<_>>());
        let b = npy::parse_npy::<f32>(&npy::encode_npy(&shape, &d32).unwrap(), p).unwrap();
        prop_assert_eq!(b.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), d32.iter().map(|v| v.to_bits()).collect::<Vec<_>>());
    }

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
        all_readers(&bytes);
        // and the same bytes behind each format's valid magic
        for magic in [&b"ply\nformat binary_little_endian 1.0\n"[..], b"ply\nformat ascii 1.0\n", b"OFF\n", b"\x93NUMPY\x01\x00", b"v 1 2 3\nf "] {
            let mut v = magic.to_vec();
            v.extend_from_slice(&bytes);
            all_readers(&v);
        }
    }

    #[test]
    fn mutated_valid_files_never_panic(
        m in mesh(),
        fmt in 0usize..6,
        edits in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>(), 0u8..4), 1..8),
    ) {
        let mut bytes = if fmt == 5 {
            let flat: Vec<f64> = m.positions().iter().flatten().copied().collect();
            npy::encode_npy(&[m.vertex_count(), 3], &flat).unwrap()
        } else {
            encode(&m, FORMATS[fmt])
        };
        for (at, byte, op) in edits {
            if bytes.is_empty() { break; }
            let i = at.index(bytes.len());
            match op {
                0 => bytes[i] = byte,
                1 => bytes.truncate(i),
                2 => bytes.insert(i, byte),
                _ => { bytes.remove(i); }
            }
        }
        all_readers(&bytes);
    }
}
