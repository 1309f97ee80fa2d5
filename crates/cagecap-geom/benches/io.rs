//! I/O benchmarks on the real crane capture: parsing one OBJ frame from
//! memory (`io/obj_parse_crane0`) and streaming all 175 frames from disk
//! with the connectivity check (`io/sequence_crane`).
//! Peers: `xtask/peers/obj_parse.py`, `xtask/peers/sequence_stream.py`.

use cagecap_geom::io::{MeshSequence, obj};
use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use std::time::Duration;

fn benches(c: &mut Criterion) {
    let Some(frame) = cagecap_testkit::dataset_frame("crane", 0) else {
        return;
    };
    let bytes = std::fs::read(&frame).unwrap();
    let mut g = c.benchmark_group("io");
    g.bench_function("obj_parse_crane0", |b| {
        b.iter(|| obj::parse_obj(black_box(&bytes), &frame).unwrap())
    });
    let dir = frame.parent().unwrap().to_path_buf();
    g.sample_size(10).measurement_time(Duration::from_secs(15));
    g.bench_function("sequence_crane", |b| {
        b.iter(|| {
            let seq = MeshSequence::open(&dir).unwrap();
            let mut n = 0;
            for f in &seq {
                n += f.unwrap().vertex_count();
            }
            assert_eq!(n, 175 * 10_002);
            n
        })
    });
    g.finish();
}

criterion_group!(io, benches);
criterion_main!(io);
