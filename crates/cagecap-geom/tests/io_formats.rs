//! Format details of the readers and writers: OBJ records and index forms,
//! PLY encodings and scalar types, OFF variants, extension dispatch, NPY,
//! and mesh sequences.

use cagecap_geom::io::{self, PlyFormat, npy, obj, off, ply, sequence};
use cagecap_geom::{Error, Location, TriMesh};
use std::cmp::Ordering;
use std::path::{Path, PathBuf};

fn p() -> &'static Path {
    Path::new("test.obj")
}

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("cagecap-io-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn quad() -> TriMesh {
    TriMesh::new(
        vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [1.0, 1.0, 0.0],
            [0.0, 1.0, 0.25],
        ],
        vec![[0, 1, 2], [0, 2, 3]],
    )
    .unwrap()
}

#[test]
fn obj_corner_forms_negative_indices_and_ignored_records() {
    let text = b"# header comment\r\nmtllib a.mtl\r\no thing\r\ng group\r\ns 1\r\n\
v 0 0 0 1 0 0\r\nv 1 0 0\r\nv 1 1 0 # trailing comment\r\nv 0 1 0.25\r\n\
vt 0 0\r\nvn 0 0 1\r\nvp 0.5\r\nusemtl m\r\nl 1 2\r\np 3\r\n\
f 1/1/1 2/2/1 3//1\r\nf -4/1 -2 \\\r\n -1\r\n";
    let m = obj::parse_obj(text, p()).unwrap();
    assert_eq!(m, quad());
}

#[test]
fn obj_polygons_are_fan_triangulated_and_forward_refs_allowed() {
    let text = b"f 1 2 3 4 5\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv -1 0.5 0\n";
    let m = obj::parse_obj(text, p()).unwrap();
    assert_eq!(m.triangles(), &[[0, 1, 2], [0, 2, 3], [0, 3, 4]]);
}

#[test]
fn obj_errors_name_the_line() {
    let cases: &[(&[u8], usize, &str)] = &[
        (b"v 0 0 0\nv 1 0\n", 2, "fewer than 3"),
        (b"v 0 0 0\nv 1 x 0\n", 2, "bad number"),
        (b"v 0 0 0\nv 0 0 inf\n", 2, "non-finite"),
        (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2\n", 4, "2 corners"),
        (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n", 4, "index 0"),
        (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf -4 1 2\n", 4, "out of range"),
        (
            b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf a 1 2\n",
            4,
            "bad face corner",
        ),
        (b"v 0 0 0\n\nv 1 0 0\nf 1 2 9\nv 0 1 0\n", 4, "face index 9"),
    ];
    for (text, line, words) in cases {
        let e = obj::parse_obj(text, p()).unwrap_err();
        let s = e.to_string();
        assert!(s.contains(words), "{s}");
        assert!(s.starts_with("test.obj: line"), "{s}");
        assert!(
            matches!(e, Error::Parse { location: Location::Line(l), .. } if l == *line),
            "{s}"
        );
    }
}

#[test]
fn obj_writer_round_trips_f64_exactly() {
    let d = tmpdir("objexact");
    let m = TriMesh::new(
        vec![
            [0.1, 1.0 / 3.0, -2.5e-300],
            [1e300, f64::MIN_POSITIVE, 7.0],
            [-0.0, 5e-324, 123456789.123456789],
        ],
        vec![[0, 1, 2]],
    )
    .unwrap();
    let path = d.join("m.OBJ");
    io::write_mesh(&path, &m).unwrap();
    let r = io::read_mesh(&path).unwrap();
    for (a, b) in r.positions().iter().zip(m.positions()) {
        for k in 0..3 {
            assert_eq!(a[k].to_bits(), b[k].to_bits());
        }
    }
}

/// A PLY header + body with every scalar type for x, y, z, extra properties
/// (including a list) on vertices, an extra element, and a quad face.
fn typed_ply(fmt: &str, xyz_type: &str, count_t: &str, index_t: &str) -> Vec<u8> {
    let mut h = format!(
        "ply\r\nformat {fmt} 1.0\r\ncomment made by a test\r\nobj_info nothing\r\n\
element vertex 4\r\nproperty uchar red\r\nproperty {xyz_type} x\r\nproperty list uchar float junk\r\n\
property {xyz_type} y\r\nproperty {xyz_type} z\r\n\
element edge 1\r\nproperty int vertex1\r\nproperty int vertex2\r\n\
element face 1\r\nproperty uchar flags\r\nproperty list {count_t} {index_t} vertex_index\r\nend_header\r\n"
    )
    .into_bytes();
    let verts = [[0i32, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 2]];
    let big = fmt == "binary_big_endian";
    let put = |out: &mut Vec<u8>, t: &str, v: f64| {
        let mut b: Vec<u8> = match t {
            "char" | "int8" => vec![v as i8 as u8],
            "uchar" | "uint8" => vec![v as u8],
            "short" | "int16" => (v as i16).to_le_bytes().to_vec(),
            "ushort" | "uint16" => (v as u16).to_le_bytes().to_vec(),
            "int" | "int32" => (v as i32).to_le_bytes().to_vec(),
            "uint" | "uint32" => (v as u32).to_le_bytes().to_vec(),
            "float" | "float32" => (v as f32).to_le_bytes().to_vec(),
            "double" | "float64" => v.to_le_bytes().to_vec(),
            _ => unreachable!(),
        };
        if big {
            b.reverse();
        }
        out.extend(b);
    };
    if fmt == "ascii" {
        for v in verts {
            h.extend(format!("7 {} 2 0.5 0.25 {} {}\n", v[0], v[1], v[2]).bytes());
        }
        h.extend(b"0 1\n9 4 0 1 2 3\n");
    } else {
        for v in verts {
            put(&mut h, "uchar", 7.0);
            put(&mut h, xyz_type, v[0] as f64);
            put(&mut h, "uchar", 2.0);
            put(&mut h, "float", 0.5);
            put(&mut h, "float", 0.25);
            put(&mut h, xyz_type, v[1] as f64);
            put(&mut h, xyz_type, v[2] as f64);
        }
        put(&mut h, "int", 0.0);
        put(&mut h, "int", 1.0);
        put(&mut h, "uchar", 9.0);
        put(&mut h, count_t, 4.0);
        for i in 0..4 {
            put(&mut h, index_t, i as f64);
        }
    }
    h
}

#[test]
fn ply_every_encoding_and_scalar_type() {
    let want = TriMesh::new(
        vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [1.0, 1.0, 0.0],
            [0.0, 1.0, 2.0],
        ],
        vec![[0, 1, 2], [0, 2, 3]],
    )
    .unwrap();
    let types = [
        "char", "uchar", "short", "ushort", "int", "uint", "float", "double", "int8", "uint8",
        "int16", "uint16", "int32", "uint32", "float32", "float64",
    ];
    let ints = [
        "uchar", "char", "ushort", "short", "uint", "int", "int8", "uint32",
    ];
    for fmt in ["ascii", "binary_little_endian", "binary_big_endian"] {
        for (k, t) in types.iter().enumerate() {
            let ct = ints[k % ints.len()];
            let it = ints[(k + 3) % ints.len()];
            let bytes = typed_ply(fmt, t, ct, it);
            let m = ply::parse_ply(&bytes, Path::new("t.ply"))
                .unwrap_or_else(|e| panic!("{fmt} {t} {ct} {it}: {e}"));
            assert_eq!(m, want, "{fmt} {t}");
        }
    }
}

#[test]
fn ply_errors_give_line_or_byte() {
    let path = Path::new("t.ply");
    // ascii: bad number on body line 2 of the vertex element
    let mut a = typed_ply("ascii", "float", "uchar", "int");
    let pos = a.windows(5).position(|w| w == b"\n7 1 ").unwrap() + 3;
    a[pos] = b'x';
    let e = ply::parse_ply(&a, path).unwrap_err();
    assert!(
        matches!(
            e,
            Error::Parse {
                location: Location::Line(19),
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("vertex 1: bad number"), "{e}");
    // binary: cut in the middle of vertex 2
    let b = typed_ply("binary_little_endian", "double", "uchar", "int");
    let header = b.windows(12).position(|w| w == b"end_header\r\n").unwrap() + 12;
    let rec = 1 + 8 + 1 + 8 + 8 + 8;
    let cut = header + 2 * rec + 5;
    let e = ply::parse_ply(&b[..cut], path).unwrap_err();
    assert!(
        matches!(e, Error::Parse { location: Location::Byte(o), .. } if o as usize == header + 2 * rec + 1),
        "{e}"
    );
    assert!(e.to_string().contains("vertex 2: truncated"), "{e}");
    // header problems
    for (text, words) in [
        (
            "ply\nformat ascii 1.0\nelement vertex 1\nproperty quad x\nend_header\n",
            "unknown property type",
        ),
        (
            "ply\nformat ascii 2.0\nend_header\n",
            "unsupported PLY version",
        ),
        (
            "ply\nformat ascii 1.0\nelement face 0\nend_header\n",
            "no \"vertex\" element",
        ),
        (
            "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n0 0\n",
            "no \"z\"",
        ),
        ("ply\nelement vertex 0\nend_header\n", "no \"format\""),
        (
            "ply\nformat ascii 1.0\nelement vertex 99999999999\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n",
            "truncated",
        ),
    ] {
        let e = ply::parse_ply(text.as_bytes(), path).unwrap_err();
        assert!(e.to_string().contains(words), "{words}: {e}");
    }
}

#[test]
fn point_cloud_round_trip_with_and_without_normals() {
    let d = tmpdir("pc");
    let pts = vec![[0.5, -1.25, 3.0], [1e3, 2.0, -0.125]];
    let nrm = vec![[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]];
    let path = d.join("cloud.ply");
    io::write_point_cloud(&path, &pts, Some(&nrm)).unwrap();
    let pc = io::read_point_cloud(&path).unwrap();
    assert_eq!(pc.points, pts);
    assert_eq!(pc.normals.as_deref(), Some(&nrm[..]));
    io::write_point_cloud(&path, &pts, None).unwrap();
    let pc = io::read_point_cloud(&path).unwrap();
    assert_eq!((pc.points, pc.normals), (pts.clone(), None));
    // Values are stored as float: f32 rounding, not f64.
    io::write_point_cloud(&path, &[[0.1, 0.2, 0.3]], None).unwrap();
    let pc = io::read_point_cloud(&path).unwrap();
    assert_eq!(pc.points[0], [0.1f32 as f64, 0.2f32 as f64, 0.3f32 as f64]);
    assert!(io::write_point_cloud(&path, &pts, Some(&nrm[..1])).is_err());
    assert!(io::write_point_cloud(&path, &[[f64::NAN, 0.0, 0.0]], None).is_err());
}

#[test]
fn off_variants_and_errors() {
    let path = Path::new("t.off");
    let m = off::parse_off(
        b"# comment first\nOFF 4 1 0\n0 0 0\n1 0 0 # c\n\n1 1 0\n0 1 0.25\n4 0 1 2 3 255 0 0\n",
        path,
    )
    .unwrap();
    assert_eq!(m, quad());
    let m = off::parse_off(
        b"NOFF\n4 1 4\n0 0 0 0 0 1\n1 0 0 0 0 1\n1 1 0 0 0 1\n0 1 0.25 0 0 1\n4 0 1 2 3\n",
        path,
    )
    .unwrap();
    assert_eq!(m, quad());
    let m = off::parse_off(
        b"COFF\r\n4 2 0\r\n0 0 0 1 0 0 1\r\n1 0 0 1 0 0 1\r\n1 1 0 1 0 0 1\r\n0 1 0.25 1 0 0 1\r\n3 0 1 2\r\n3 0 2 3\r\n",
        path,
    )
    .unwrap();
    assert_eq!(m, quad());
    for (text, line, words) in [
        (&b"4OFF\n1 0 0\n0 0 0 0\n"[..], Some(1), "only 3-D"),
        (b"PLY\n", Some(1), "not an OFF file"),
        (b"OFF\n3 1\n0 0 0\n1 0\n", Some(4), "fewer than 3"),
        (
            b"OFF\n3 1\n0 0 0\n1 0 0\n0 1 0\n2 0 1\n",
            Some(6),
            "2 corners",
        ),
        (
            b"OFF\n3 1\n0 0 0\n1 0 0\n0 1 0\n3 0 1\n",
            Some(6),
            "fewer than its 3",
        ),
        (b"OFF\nx 1\n", Some(2), "bad vertex count"),
        (b"OFF\n3 1\n0 0 0\n", None, "truncated: 1 of 3"),
    ] {
        let e = off::parse_off(text, path).unwrap_err();
        assert!(e.to_string().contains(words), "{words}: {e}");
        if let Some(l) = line {
            assert!(
                matches!(e, Error::Parse { location: Location::Line(x), .. } if x == l),
                "{e}"
            );
        }
    }
}

/// Binary OFF (big-endian 32-bit words) of the quad: a quad face with a
/// colour, then a triangle; `NOFF` adds three normal floats per vertex.
fn binary_off(normals: bool) -> Vec<u8> {
    let mut b: Vec<u8> = if normals {
        b"NOFF BINARY\n".to_vec()
    } else {
        b"OFF BINARY\n".to_vec()
    };
    let int = |b: &mut Vec<u8>, x: i32| b.extend_from_slice(&x.to_be_bytes());
    let float = |b: &mut Vec<u8>, x: f32| b.extend_from_slice(&x.to_be_bytes());
    for c in [4, 2, 0] {
        int(&mut b, c);
    }
    for p in quad().positions() {
        for &c in p {
            float(&mut b, c as f32);
        }
        if normals {
            for c in [0.0, 0.0, 1.0] {
                float(&mut b, c);
            }
        }
    }
    // Face 0: the triangle (0 1 2) with an RGB colour; face 1: (0 2 3).
    for (face, colours) in [([0, 1, 2], 3), ([0, 2, 3], 0)] {
        int(&mut b, 3);
        for i in face {
            int(&mut b, i);
        }
        int(&mut b, colours);
        for _ in 0..colours {
            float(&mut b, 0.5);
        }
    }
    b
}

#[test]
fn binary_off_reads_and_errors_name_the_byte() {
    let path = Path::new("quad.off");
    for normals in [false, true] {
        let m = off::parse_off(&binary_off(normals), path).unwrap();
        assert_eq!(m, quad(), "normals: {normals}");
    }
    let b = binary_off(false);
    // Cut inside the last face.
    let e = off::parse_off(&b[..b.len() - 6], path).unwrap_err();
    assert!(e.to_string().contains("truncated binary OFF"), "{e}");
    assert!(
        matches!(
            e,
            Error::Parse {
                location: Location::Byte(_),
                ..
            }
        ),
        "{e}"
    );
    // Header only: no counts.
    let e = off::parse_off(b"OFF BINARY\n", path).unwrap_err();
    assert!(e.to_string().contains("vertex count"), "{e}");
    // Index 7 in the second face.
    let mut bad = b.clone();
    let at = bad.len() - 8;
    bad[at..at + 4].copy_from_slice(&7i32.to_be_bytes());
    let e = off::parse_off(&bad, path).unwrap_err();
    assert!(e.to_string().contains("vertex index 7 out of range"), "{e}");
    assert!(
        matches!(e, Error::Parse { location: Location::Byte(x), .. } if x == at as u64),
        "{e}"
    );
    // Announced counts far beyond the data.
    let mut huge = b.clone();
    huge[11..15].copy_from_slice(&i32::MAX.to_be_bytes());
    let e = off::parse_off(&huge, path).unwrap_err();
    assert!(e.to_string().contains("announced"), "{e}");
}

#[test]
fn dispatch_is_case_insensitive_for_every_format() {
    let d = tmpdir("dispatch");
    let m = quad();
    for name in ["a.obj", "b.OBJ", "c.ply", "d.Ply", "e.off", "f.OFF"] {
        let path = d.join(name);
        io::write_mesh(&path, &m).unwrap();
        assert_eq!(io::read_mesh(&path).unwrap(), m, "{name}");
    }
    let bytes = std::fs::read(d.join("c.ply")).unwrap();
    assert!(bytes.starts_with(b"ply\nformat binary_little_endian 1.0\n"));
    for f in [PlyFormat::Ascii, PlyFormat::BinaryBigEndian] {
        let path = d.join("g.ply");
        ply::write_ply_with(&path, &m, f).unwrap();
        assert_eq!(ply::read_ply(&path).unwrap(), m, "{f:?}");
    }
    assert!(io::write_mesh(d.join("x.stl"), &m).is_err());
    // nothing half-written is left behind
    let left: Vec<_> = std::fs::read_dir(&d)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(left.is_empty(), "{left:?}");
}

#[test]
fn npy_round_trip_shapes_and_errors() {
    let d = tmpdir("npy");
    let path = d.join("a.npy");
    let data: Vec<f64> = (0..24).map(|i| i as f64 * 0.1 - 1.0).collect();
    npy::write_npy(&path, &[2, 3, 4], &data).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!((bytes.len() - 24 * 8) % 64, 0, "header is 64-byte aligned");
    let a = npy::read_npy::<f64>(&path).unwrap();
    assert_eq!((a.shape, a.data), (vec![2, 3, 4], data.clone()));
    // f32 reads as f32 and losslessly as f64; f64 as f32 is refused
    let small: Vec<f32> = vec![1.5, -2.25, 3.0];
    npy::write_npy(&path, &[3], &small).unwrap();
    assert_eq!(npy::read_npy::<f32>(&path).unwrap().data, small);
    assert_eq!(
        npy::read_npy::<f64>(&path).unwrap().data,
        vec![1.5, -2.25, 3.0]
    );
    npy::write_npy(&path, &[], &[7.0f64]).unwrap();
    assert_eq!(
        npy::read_npy::<f64>(&path).unwrap().shape,
        Vec::<usize>::new()
    );
    npy::write_npy(&path, &[0, 3], &[] as &[f64]).unwrap();
    assert_eq!(npy::read_npy::<f64>(&path).unwrap().shape, vec![0, 3]);
    npy::write_npy(&path, &[2], &[1.0f64, 2.0]).unwrap();
    assert!(
        npy::read_npy::<f32>(&path)
            .unwrap_err()
            .to_string()
            .contains("lose precision")
    );
    assert!(npy::write_npy(&path, &[2, 2], &[1.0f64]).is_err());
    // truncated body names the data offset
    let good = npy::encode_npy(&[4], &[1.0f64, 2.0, 3.0, 4.0]).unwrap();
    let e = npy::parse_npy::<f64>(&good[..good.len() - 3], &path).unwrap_err();
    assert!(
        matches!(
            e,
            Error::Parse {
                location: Location::Byte(128),
                ..
            }
        ),
        "{e}"
    );
    // Fortran order, other dtypes, big endian
    let header = |h: &str| {
        let mut v = b"\x93NUMPY\x01\x00".to_vec();
        v.extend((h.len() as u16).to_le_bytes());
        v.extend(h.bytes());
        v
    };
    let f = header("{'descr': '<f8', 'fortran_order': True, 'shape': (1,), }\n");
    assert!(
        npy::parse_npy::<f64>(&f, &path)
            .unwrap_err()
            .to_string()
            .contains("Fortran")
    );
    let i = header("{'descr': '<i8', 'fortran_order': False, 'shape': (1,), }\n");
    assert!(
        npy::parse_npy::<f64>(&i, &path)
            .unwrap_err()
            .to_string()
            .contains("not supported")
    );
    let mut be = header("{\"shape\": (2,), \"descr\": \">f8\", \"fortran_order\": False}\n");
    be.extend(2.5f64.to_be_bytes());
    be.extend((-1.0f64).to_be_bytes());
    assert_eq!(
        npy::parse_npy::<f64>(&be, &path).unwrap().data,
        vec![2.5, -1.0]
    );
}

#[test]
fn natural_order() {
    let mut names = vec![
        "10.obj",
        "2.obj",
        "mesh_0010.obj",
        "1.obj",
        "mesh_0002.obj",
        "mesh_2.obj",
        "a.obj",
        "mesh_0000.obj",
    ];
    names.sort_by(|a, b| sequence::natural_cmp(a, b));
    assert_eq!(
        names,
        [
            "1.obj",
            "2.obj",
            "10.obj",
            "a.obj",
            "mesh_0000.obj",
            "mesh_2.obj",
            "mesh_0002.obj",
            "mesh_0010.obj"
        ]
    );
    assert_eq!(sequence::natural_cmp("x9y", "x10y"), Ordering::Less);
    assert_eq!(sequence::natural_cmp("abc", "abc"), Ordering::Equal);
    assert_eq!(sequence::natural_cmp("ab", "abc"), Ordering::Less);
    assert_eq!(
        sequence::natural_cmp("99999999999999999999999", "100000000000000000000000"),
        Ordering::Less
    );
}

#[test]
fn sequence_order_lazy_frames_and_connectivity_errors() {
    let d = tmpdir("seq");
    let mut m = quad();
    for i in [0usize, 1, 2, 10] {
        m.positions_mut()[0][2] = i as f64;
        obj::write_obj(d.join(format!("{i}.obj")), &m).unwrap();
    }
    std::fs::write(d.join("notes.txt"), "not a frame").unwrap();
    std::fs::write(d.join(".hidden.obj"), "garbage").unwrap();
    let s = io::MeshSequence::open(&d).unwrap();
    assert_eq!(s.len(), 4);
    assert!(!s.is_empty());
    assert!(s.path(3).ends_with("10.obj"));
    assert_eq!(s.template().positions()[0][2], 0.0);
    let z: Vec<f64> = s.iter().map(|f| f.unwrap().positions()[0][2]).collect();
    assert_eq!(z, [0.0, 1.0, 2.0, 10.0]);
    assert_eq!(s.iter().len(), 4);
    let z2 = s.map_frames(|i, f| (i, f.positions()[0][2])).unwrap();
    assert_eq!(z2, [(0, 0.0), (1, 1.0), (2, 2.0), (3, 10.0)]);
    assert!(s.frame(4).is_err());

    // frame 2 with a different face, frame 10 with a different vertex count
    let bad = TriMesh::new(quad().positions().to_vec(), vec![[0, 1, 2], [0, 3, 2]]).unwrap();
    obj::write_obj(d.join("2.obj"), &bad).unwrap();
    let e = s.frame(2).unwrap_err().to_string();
    assert!(
        e.contains("2.obj") && e.contains("frame 2") && e.contains("face 1"),
        "{e}"
    );
    let short = TriMesh::new(quad().positions()[..3].to_vec(), vec![[0, 1, 2]]).unwrap();
    obj::write_obj(d.join("10.obj"), &short).unwrap();
    let e = s.frame(3).unwrap_err().to_string();
    assert!(
        e.contains("10.obj") && e.contains("3 vertices") && e.contains("has 4"),
        "{e}"
    );
    // streaming and parallel map report the first failing frame in order
    let results: Vec<_> = s.iter().collect();
    assert!(results[1].is_ok() && results[2].is_err() && results[3].is_err());
    let e = s
        .map_frames(|_, f| f.vertex_count())
        .unwrap_err()
        .to_string();
    assert!(e.contains("2.obj"), "{e}");

    // folder errors
    let empty = tmpdir("seq-empty");
    let e = io::MeshSequence::open(&empty).unwrap_err();
    assert!(
        matches!(e, Error::Sequence { .. }) && e.to_string().contains("no mesh frames"),
        "{e}"
    );
    let mixed = tmpdir("seq-mixed");
    io::write_mesh(mixed.join("0.obj"), &quad()).unwrap();
    io::write_mesh(mixed.join("1.ply"), &quad()).unwrap();
    let e = io::MeshSequence::open(&mixed).unwrap_err();
    assert!(e.to_string().contains("mixes mesh formats"), "{e}");
    assert!(io::MeshSequence::open(empty.join("nope")).is_err());
    for dir in [d, empty, mixed] {
        let _ = std::fs::remove_dir_all(dir);
    }
}

#[test]
fn ply_property_less_element_with_huge_count_is_instant() {
    let text = b"ply\nformat binary_little_endian 1.0\nelement nothing 999999999999999999\n\
element vertex 3\nproperty double x\nproperty double y\nproperty double z\nend_header\n";
    let mut bytes = text.to_vec();
    for v in [[0.0f64, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]] {
        for c in v {
            bytes.extend(c.to_le_bytes());
        }
    }
    let m = ply::parse_ply(&bytes, Path::new("t.ply")).unwrap();
    assert_eq!((m.vertex_count(), m.face_count()), (3, 0));
}
