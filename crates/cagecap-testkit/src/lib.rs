//! # cagecap-testkit
//!
//! What every cagecap test needs and no library should carry: the real mesh
//! animations of `../shared/data` and the Python oracle (trimesh, libigl,
//! SciPy) installed by `cargo xtask test`. A dev-dependency only.
//!
//! ## Real data
//! [`dataset`] finds `$CAGECAP_DATA` or `<repo>/../shared/data`, unpacks the
//! named archive once into `<repo>/target/cagecap-data/` (never into the source
//! tree) and returns the folder of frames. Where the data is absent it prints
//! one line saying the test was skipped and returns `None`.
//!
//! ## Oracle
//! [`oracle`] returns the Python that `cargo xtask test` installed, named by
//! `$CAGECAP_PYTHON`. When the variable is set the oracle is required: a
//! missing interpreter or module fails the test. When it is unset (plain
//! `cargo test`) it prints a skip line and returns `None`.
//! [`Oracle::run`] sends a JSON value to a Python script (on stdin, as the
//! variable `data`) and returns the JSON the script prints as its last line.
//!
//! ## Shapes
//! [`shapes`] generates closed test meshes (icosahedron, icosphere, torus)
//! as plain arrays.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

pub use serde_json::{Value, json};

pub mod shapes;

/// The workspace root (the folder holding the top-level `Cargo.toml`).
pub fn workspace_root() -> PathBuf {
    let here = Path::new(env!("CARGO_MANIFEST_DIR"));
    here.ancestors()
        .nth(2)
        .expect("testkit lives at <root>/crates/cagecap-testkit")
        .to_path_buf()
}

/// Where the shared datasets live, if they exist here.
pub fn data_dir() -> Option<PathBuf> {
    if let Some(d) = std::env::var_os("CAGECAP_DATA") {
        let d = PathBuf::from(d);
        return d.is_dir().then_some(d);
    }
    let d = workspace_root().join("..").join("shared").join("data");
    d.is_dir().then_some(d)
}

/// The unpacked folder of the named dataset (`"crane"`, `"horse-gallop"`), or
/// `None` with a printed skip message when the data is absent.
///
/// Under CI (`CI` set) a missing dataset is a failure, since CI always has it.
pub fn dataset(name: &str) -> Option<PathBuf> {
    let Some(dir) = data_dir() else {
        if std::env::var_os("CI").is_some() {
            panic!("CI is set but ../shared/data (or $CAGECAP_DATA) is missing");
        }
        eprintln!(
            "skipped: real dataset {name:?} not found (set CAGECAP_DATA or provide ../shared/data)"
        );
        return None;
    };
    let archive = dir.join(format!("{name}.tar.gz"));
    let already = dir.join(name);
    if already.is_dir() {
        return Some(already);
    }
    assert!(archive.is_file(), "{} is missing", archive.display());
    let cache = workspace_root().join("target").join("cagecap-data");
    let out = cache.join(name);
    if out.join(".complete").is_file() {
        return Some(out);
    }
    std::fs::create_dir_all(&cache).unwrap();
    // Unpack into a private folder, then rename: concurrent test processes
    // never see a half-unpacked dataset.
    let tmp = cache.join(format!(
        ".{name}.{}.{:?}",
        std::process::id(),
        std::thread::current().id()
    ));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).unwrap();
    let file = std::fs::File::open(&archive).unwrap();
    tar::Archive::new(flate2::read::GzDecoder::new(file))
        .unpack(&tmp)
        .unwrap_or_else(|e| panic!("unpacking {}: {e}", archive.display()));
    let inner = tmp.join(name);
    let src = if inner.is_dir() { inner } else { tmp.clone() };
    std::fs::write(src.join(".complete"), b"").unwrap();
    if std::fs::rename(&src, &out).is_err() {
        // Another process won the race; its copy is complete.
        assert!(out.join(".complete").is_file(), "could not unpack {name}");
    }
    let _ = std::fs::remove_dir_all(&tmp);
    Some(out)
}

/// The frames of a dataset in natural order (plain file listing; the library's
/// own sequence reader is what tests exercise, this is only for locating files).
pub fn dataset_frame(name: &str, index: usize) -> Option<PathBuf> {
    let dir = dataset(name)?;
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "obj"))
        .collect();
    files.sort();
    Some(files[index].clone())
}

/// The Python oracle installed by `cargo xtask test`.
pub struct Oracle {
    python: PathBuf,
}

/// The oracle, or `None` (with a skip message) under plain `cargo test`.
/// Panics when `$CAGECAP_PYTHON` is set but unusable: under `cargo xtask
/// test` an oracle test must not pass silently.
pub fn oracle() -> Option<Oracle> {
    match std::env::var_os("CAGECAP_PYTHON") {
        None => {
            eprintln!("skipped: oracle test needs CAGECAP_PYTHON (run `cargo xtask test`)");
            None
        }
        Some(p) => {
            let python = PathBuf::from(p);
            assert!(
                python.is_file(),
                "CAGECAP_PYTHON={} does not exist",
                python.display()
            );
            Some(Oracle { python })
        }
    }
}

impl Oracle {
    /// Path of the interpreter.
    pub fn python(&self) -> &Path {
        &self.python
    }

    /// Runs `script` with `data` (the JSON `input`) defined, and `np`
    /// (numpy) imported; the script calls `out(value)` once to answer.
    /// Panics with the script's stderr when it fails.
    pub fn run(&self, script: &str, input: &Value) -> Value {
        let prelude = "import sys, json\nimport numpy as np\ndata = json.loads(sys.stdin.read())\n\
def out(v):\n    sys.stdout.write('\\n' + json.dumps(v, default=lambda o: o.tolist() if hasattr(o, 'tolist') else float(o)) + '\\n')\n";
        let dir = std::env::temp_dir().join(format!("cagecap-oracle-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // One file per call: tests of one process run in parallel threads,
        // and two of them running the same script must not rewrite the
        // file the other's interpreter is reading.
        static CALLS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        let call = CALLS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let path = dir.join(format!("{:x}-{call}.py", hash(script)));
        std::fs::write(&path, format!("{prelude}{script}\n")).unwrap();
        let mut child = Command::new(&self.python)
            .arg(&path)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {}: {e}", self.python.display()));
        let body = serde_json::to_vec(input).unwrap();
        let mut stdin = child.stdin.take().unwrap();
        let writer = std::thread::spawn(move || stdin.write_all(&body));
        let output = child.wait_with_output().unwrap();
        writer.join().unwrap().unwrap();
        let _ = std::fs::remove_file(&path);
        assert!(
            output.status.success(),
            "oracle script failed:\n{}",
            String::from_utf8_lossy(&output.stderr)
        );
        let stdout = String::from_utf8_lossy(&output.stdout);
        let last = stdout
            .lines()
            .rev()
            .find(|l| !l.trim().is_empty())
            .unwrap_or("");
        serde_json::from_str(last)
            .unwrap_or_else(|e| panic!("oracle printed no JSON ({e}): {stdout}"))
    }
}

fn hash(s: &str) -> u64 {
    use std::hash::{Hash, Hasher};
    let mut h = std::collections::hash_map::DefaultHasher::new();
    s.hash(&mut h);
    h.finish()
}

/// A mesh as the oracle's JSON: `{"V": [[x,y,z]…], "F": [[a,b,c]…]}`.
pub fn mesh_json(positions: &[[f64; 3]], triangles: &[[u32; 3]]) -> Value {
    json!({ "V": positions, "F": triangles })
}

/// The spatial benchmarks' queries, the rule the Python peers share
/// (`xtask/peers/_spatial_queries.py`): each face's centroid moved along
/// its unit normal by `0.02 · diag · ((f mod 5) − 2) / 2`, with `diag` the
/// mesh's bounding-box diagonal, so the queries lie on five layers from
/// −2 % to +2 % of the diagonal around the surface.
pub fn displaced_centroids(
    positions: &[[f64; 3]],
    triangles: &[[u32; 3]],
    diag: f64,
) -> Vec<[f64; 3]> {
    triangles
        .iter()
        .enumerate()
        .map(|(f, t)| {
            let [a, b, c] = t.map(|i| positions[i as usize]);
            let e1 = [0, 1, 2].map(|k| b[k] - a[k]);
            let e2 = [0, 1, 2].map(|k| c[k] - a[k]);
            let n = [
                e1[1] * e2[2] - e1[2] * e2[1],
                e1[2] * e2[0] - e1[0] * e2[2],
                e1[0] * e2[1] - e1[1] * e2[0],
            ];
            let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt().max(1e-300);
            let s = 0.02 * diag * ((f % 5) as f64 - 2.0) / 2.0;
            [0, 1, 2].map(|k| (a[k] + b[k] + c[k]) / 3.0 + s * n[k] / len)
        })
        .collect()
}

/// The deterministic pseudo-random numbers the tests share: Knuth's MMIX
/// linear congruential generator `s ← 6364136223846793005 s +
/// 1442695040888963407 (mod 2⁶⁴)`, seeded with any `u64`.
#[derive(Debug, Clone)]
pub struct Lcg(u64);

impl Lcg {
    /// A generator whose first step starts from `seed`.
    pub fn new(seed: u64) -> Self {
        Lcg(seed)
    }

    /// The next state (all 64 bits; the high ones are the better mixed).
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        self.0
    }

    /// The next state's top 53 bits as a uniform `f64` in `[0, 1)`.
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
}
