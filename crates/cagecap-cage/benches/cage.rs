//! Benchmarks of issue 4 on crane frame 0 (10 002 vertices) in its automatic
//! 141-vertex cage: MVC, harmonic coordinates at 64 and 128 nodes,
//! biharmonic coordinates at 64 (bounded biharmonic weights at 64 and the
//! 128-node biharmonic solve are timed once and printed, with the peak
//! memory), dense
//! and sparse deformation (f64 and the playback paths: f32 and 16-bit fixed
//! point weights, with their error against f64 printed) and the automatic
//! cage itself. The cage is written to `target/cagecap-bench/crane_cage141.obj`
//! so the Python peers (`xtask/peers/{mvc,harmonic}.py`) use the same one.

use cagecap_cage::{
    AutocageOptions, DenseWeights, GridOptions, PlaybackCage, PlaybackKernel, PlaybackPrecision,
    PlaybackWeights, Weights, automatic_cage, biharmonic_coordinates, bounded_biharmonic_weights,
    deform, harmonic_coordinates, mean_value_coordinates, sparsify,
};
use cagecap_geom::io;
use criterion::{Criterion, criterion_group, criterion_main};

fn benches(c: &mut Criterion) {
    let Some(path) = cagecap_testkit::dataset_frame("crane", 0) else {
        return;
    };
    let mesh = io::read_mesh(&path).unwrap();
    let t = std::time::Instant::now();
    let (cage, report) = automatic_cage(&mesh, &AutocageOptions::new(141)).unwrap();
    eprintln!(
        "crane frame 0, autocage N=141 in {:.2} s: {report:?}",
        t.elapsed().as_secs_f64()
    );
    let out_dir = cagecap_testkit::workspace_root()
        .join("target")
        .join("cagecap-bench");
    std::fs::create_dir_all(&out_dir).unwrap();
    io::write_mesh(out_dir.join("crane_cage141.obj"), cage.mesh()).unwrap();
    let pts = mesh.positions();

    let mut g = c.benchmark_group("autocage");
    g.sample_size(10);
    g.bench_function("crane141", |b| {
        b.iter(|| automatic_cage(&mesh, &AutocageOptions::new(141)).unwrap())
    });
    g.finish();

    let linear = |w: &DenseWeights| {
        let diag = cagecap_geom::geometry::bounding_box_diagonal(pts);
        let worst = (0..pts.len())
            .map(|i| {
                let mut p = [0.0; 3];
                for (j, &v) in w.row(i).iter().enumerate() {
                    for k in 0..3 {
                        p[k] += v * cage.positions()[j][k];
                    }
                }
                ((p[0] - pts[i][0]).powi(2)
                    + (p[1] - pts[i][1]).powi(2)
                    + (p[2] - pts[i][2]).powi(2))
                .sqrt()
            })
            .fold(0.0, f64::max);
        worst / diag
    };
    eprintln!(
        "mvc: linear precision {:.2e} of the mesh diagonal",
        linear(&mean_value_coordinates(&cage, pts))
    );
    let mut g = c.benchmark_group("mvc");
    g.sample_size(20);
    g.bench_function("crane141", |b| {
        b.iter(|| mean_value_coordinates(&cage, pts))
    });
    g.finish();

    let mut g = c.benchmark_group("harmonic");
    g.sample_size(10);
    for res in [64, 128] {
        let opts = GridOptions {
            resolution: res,
            ..Default::default()
        };
        let (w, rep) = harmonic_coordinates(&cage, pts, &opts).unwrap();
        eprintln!(
            "harmonic {res}: {rep:?}, linear precision {:.2e} of diag",
            linear(&w)
        );
        g.bench_function(format!("crane141_{res}"), |b| {
            b.iter(|| harmonic_coordinates(&cage, pts, &opts).unwrap())
        });
    }
    g.finish();

    let peak = || {
        std::fs::read_to_string("/proc/self/status")
            .ok()
            .and_then(|s| {
                s.lines()
                    .find(|l| l.starts_with("VmHWM"))
                    .map(|l| l.to_string())
            })
            .unwrap_or_default()
    };
    let mut g = c.benchmark_group("biharmonic");
    g.sample_size(10);
    for res in [64, 128] {
        let opts = GridOptions {
            resolution: res,
            ..Default::default()
        };
        let before = peak();
        let t = std::time::Instant::now();
        let (w, rep) = biharmonic_coordinates(&cage, pts, &opts).unwrap();
        eprintln!(
            "biharmonic {res}: {:.2} s, {rep:?}, linear precision {:.2e} of diag, peak memory {before} -> {}",
            t.elapsed().as_secs_f64(),
            linear(&w),
            peak()
        );
        if res == 128 {
            // Bounded weights at 128 take minutes (active-set rounds).
            continue;
        }
        let t = std::time::Instant::now();
        let (w, rep) = bounded_biharmonic_weights(&cage, pts, &opts).unwrap();
        let min = w.values.iter().copied().fold(f64::INFINITY, f64::min);
        eprintln!(
            "bbw {res}: {:.2} s, {rep:?}, linear precision {:.2e} of diag, min weight {min:e}, peak memory {}",
            t.elapsed().as_secs_f64(),
            linear(&w),
            peak()
        );
        if res == 64 {
            g.bench_function("crane141_64", |b| {
                b.iter(|| biharmonic_coordinates(&cage, pts, &opts).unwrap())
            });
        }
    }
    g.finish();

    let w = mean_value_coordinates(&cage, pts);
    let (s, rep) = sparsify(&w, cage.positions(), 8).unwrap();
    eprintln!("sparsify k=8: {rep:?}");
    let dense = Weights::Dense(w);
    let sparse = Weights::Sparse(s);
    let mut out = vec![[0.0; 3]; pts.len()];
    let mut g = c.benchmark_group("deform");
    g.bench_function("dense141_f64", |b| {
        b.iter(|| deform(&dense, cage.positions(), &mut out).unwrap())
    });
    g.bench_function("sparse8_f64", |b| {
        b.iter(|| deform(&sparse, cage.positions(), &mut out).unwrap())
    });
    let diag = cagecap_geom::geometry::bounding_box_diagonal(pts);
    for (name, wts, precision) in [
        ("dense141_f32", &dense, PlaybackPrecision::F32),
        ("dense141_fixed16", &dense, PlaybackPrecision::Fixed16),
        ("sparse8_f32", &sparse, PlaybackPrecision::F32),
    ] {
        let pb = PlaybackWeights::with_precision(wts, precision).unwrap();
        let mut pc = PlaybackCage::default();
        pb.load_cage(cage.positions(), &mut pc).unwrap();
        let n = pts.len();
        let (mut x, mut y, mut z) = (vec![0f32; n], vec![0f32; n], vec![0f32; n]);
        pb.deform(&pc, &mut x, &mut y, &mut z).unwrap();
        deform(wts, cage.positions(), &mut out).unwrap();
        let (mut worst, mut sq) = (0.0f64, 0.0f64);
        for i in 0..n {
            let e = [x[i], y[i], z[i]]
                .iter()
                .zip(&out[i])
                .map(|(&a, &b)| (a as f64 - b).powi(2))
                .sum::<f64>()
                .sqrt()
                / diag;
            worst = worst.max(e);
            sq += e * e;
        }
        eprintln!(
            "{name}: playback vs f64 deformation max {worst:.2e}, rms {:.2e} of the mesh diagonal",
            (sq / n as f64).sqrt()
        );
        g.bench_function(name, |b| {
            b.iter(|| pb.deform(&pc, &mut x, &mut y, &mut z).unwrap())
        });
        // The AVX2 kernels (what machines without AVX-512 run), and one
        // thread (the cost without the broadcast to the pool).
        if PlaybackKernel::detect() != PlaybackKernel::Avx2 && PlaybackKernel::Avx2.is_available() {
            g.bench_function(format!("{name}_avx2"), |b| {
                b.iter(|| {
                    pb.deform_with(PlaybackKernel::Avx2, &pc, &mut x, &mut y, &mut z)
                        .unwrap()
                })
            });
        }
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        g.bench_function(format!("{name}_1thread"), |b| {
            one.install(|| b.iter(|| pb.deform(&pc, &mut x, &mut y, &mut z).unwrap()))
        });
    }
    g.finish();
}

criterion_group!(cage_benches, benches);
criterion_main!(cage_benches);
