//! The malformed-input corpus of `fixtures/bad/`: every file is an error that
//! names the file and the place, never a panic.

use cagecap_geom::io::{self, obj, off, ply};
use cagecap_geom::{Error, Location};
use std::path::PathBuf;

fn bad(name: &str) -> PathBuf {
    cagecap_testkit::workspace_root()
        .join("fixtures")
        .join("bad")
        .join(name)
}

/// Reads `name` with `read_mesh` and checks the error's file, place and words.
fn expect(name: &str, location: Location, words: &str) {
    let path = bad(name);
    let e = io::read_mesh(&path).expect_err(name);
    let text = e.to_string();
    assert!(
        text.contains(name),
        "{name}: error does not name the file: {text}"
    );
    assert!(
        text.contains(words),
        "{name}: expected {words:?} in: {text}"
    );
    match e {
        Error::Parse { location: l, .. } => assert_eq!(l, location, "{name}: {text}"),
        other => panic!("{name}: expected a parse error, got {other:?}"),
    }
}

#[test]
fn truncated_binary_ply_names_the_byte() {
    // header 169 bytes + 3 vertices * 12 = 205, the face's count byte at 205,
    // its int indices at 206, 210, 214; the file ends at 213, inside the second.
    expect(
        "truncated_binary.ply",
        Location::Byte(210),
        "face 0: truncated",
    );
}

#[test]
fn truncated_header_ply() {
    expect(
        "truncated_header.ply",
        Location::Line(4),
        "no \"end_header\"",
    );
}

#[test]
fn out_of_range_indices() {
    expect(
        "out_of_range.obj",
        Location::Line(5),
        "face index 4 out of range",
    );
    expect(
        "out_of_range.ply",
        Location::Line(14),
        "vertex index 7 out of range",
    );
    expect(
        "out_of_range.off",
        Location::Line(6),
        "vertex index 3 out of range",
    );
}

#[test]
fn nan_vertices() {
    expect("nan_vertex.obj", Location::Line(2), "non-finite coordinate");
    // Second vertex record ends at header + 24 bytes.
    let e = io::read_mesh(bad("nan_vertex_binary.ply")).unwrap_err();
    let text = e.to_string();
    assert!(
        text.contains("nan_vertex_binary.ply") && text.contains("vertex 1"),
        "{text}"
    );
    assert!(
        matches!(
            e,
            Error::Parse {
                location: Location::Byte(_),
                ..
            }
        ),
        "{text}"
    );
}

#[test]
fn garbage_is_rejected_by_every_reader() {
    expect("garbage.obj", Location::Line(1), "NUL byte");
    expect("garbage.ply", Location::Line(1), "not a PLY file");
    let e = io::read_mesh(bad("garbage.off")).unwrap_err();
    assert!(e.to_string().contains("not an OFF file"), "{e}");
}

#[test]
fn empty_files() {
    expect("empty.obj", Location::File, "has no faces");
    expect("empty.ply", Location::File, "empty file");
    expect("empty.off", Location::File, "empty file");
}

#[test]
fn zero_face_meshes_are_point_sets_but_not_meshes() {
    for name in ["no_faces.obj", "no_faces.ply", "no_faces.off"] {
        expect(name, Location::File, "has no faces (3 vertices)");
    }
    let m = obj::read_obj(bad("no_faces.obj")).unwrap();
    assert_eq!((m.vertex_count(), m.face_count()), (3, 0));
    let m = ply::read_ply(bad("no_faces.ply")).unwrap();
    assert_eq!((m.vertex_count(), m.face_count()), (3, 0));
    let m = off::read_off(bad("no_faces.off")).unwrap();
    assert_eq!((m.vertex_count(), m.face_count()), (3, 0));
    let pc = io::read_point_cloud(bad("no_faces.ply")).unwrap();
    assert_eq!(pc.points[1], [1.0, 0.0, 0.0]);
    assert!(pc.normals.is_none());
}

#[test]
fn every_corpus_file_fails_every_reader_without_panic() {
    let dir = cagecap_testkit::workspace_root()
        .join("fixtures")
        .join("bad");
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        let bytes = std::fs::read(&path).unwrap();
        // Any result is fine here; reaching the end without a panic is the test.
        let _ = obj::parse_obj(&bytes, &path);
        let _ = ply::parse_ply(&bytes, &path);
        let _ = ply::parse_point_cloud(&bytes, &path);
        let _ = off::parse_off(&bytes, &path);
        let _ = io::npy::parse_npy::<f64>(&bytes, &path);
        if path.extension().is_some_and(|e| e != "md") {
            assert!(
                io::read_mesh(&path).is_err(),
                "{} was accepted",
                path.display()
            );
        }
    }
}

#[test]
fn missing_file_and_unknown_extension() {
    let e = io::read_mesh(bad("does_not_exist.obj")).unwrap_err();
    assert!(matches!(e, Error::Io { .. }), "{e}");
    assert!(e.to_string().contains("does_not_exist.obj"), "{e}");
    let e = io::read_mesh(bad("README.md")).unwrap_err();
    assert!(e.to_string().contains("unknown mesh format"), "{e}");
}
