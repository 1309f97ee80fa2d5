//! Fidelity of a reconstructed animation against the original, the numbers
//! every fitting mode reports (Savoye 2014, §3.3.4; Kavan et al. 2010).

use crate::{Error, Result};
use cagecap_geom::TriMesh;
use cagecap_geom::geometry::bounding_box_diagonal;
use cagecap_geom::topology::Topology;

/// Fidelity of `F` reconstructed frames of `N` vertices.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Fidelity {
    /// Frames compared.
    pub frames: usize,
    /// Vertices per frame.
    pub vertices: usize,
    /// `E_RMS = 1000 · ‖A − A'‖_F / sqrt(3·F·N) · 2 / diag`, `diag` the rest
    /// pose's bounding-box diagonal (Kavan, Sloan & O'Sullivan 2010, "Fast
    /// and efficient skinning of animated meshes", the measure of SSDR and
    /// Hyperspectral Inverse Skinning).
    pub e_rms: f64,
    /// Mean per-vertex distance `‖a − a'‖ / diag` over all frames.
    pub mean_rel: f64,
    /// Max per-vertex distance `‖a − a'‖ / diag` over all frames.
    pub max_rel: f64,
    /// Mean over frames and edges of `|ℓ' − ℓ| / ℓ`, the relative change of
    /// each edge's length from the original frame to the reconstruction.
    pub edge_length_variation: f64,
    /// `sqrt(mean_f ((V'_f − V_f) / V_f)²)`, enclosed volumes (§3.3.4).
    pub volume_change_rms: f64,
}

/// Accumulates [`Fidelity`] frame by frame, so sequences stream.
#[derive(Debug, Clone)]
pub struct FidelityAccumulator {
    triangles: Vec<[u32; 3]>,
    edges: Vec<[u32; 2]>,
    vertices: usize,
    diag: f64,
    frames: usize,
    sq: f64,
    dist_sum: f64,
    dist_max: f64,
    edge_sum: f64,
    edge_count: usize,
    vol_sq: f64,
}

impl FidelityAccumulator {
    /// Starts with the rest pose (its bounding-box diagonal normalizes).
    pub fn new(rest: &TriMesh) -> Result<Self> {
        let diag = bounding_box_diagonal(rest.positions());
        if !(diag > 0.0) {
            return Err(Error::Invalid(
                "the rest pose has an empty bounding box".into(),
            ));
        }
        let topo = Topology::new(rest);
        Ok(FidelityAccumulator {
            triangles: rest.triangles().to_vec(),
            edges: topo.edges().to_vec(),
            vertices: rest.vertex_count(),
            diag,
            frames: 0,
            sq: 0.0,
            dist_sum: 0.0,
            dist_max: 0.0,
            edge_sum: 0.0,
            edge_count: 0,
            vol_sq: 0.0,
        })
    }

    /// Adds one frame: the original positions and their reconstruction.
    pub fn add_frame(&mut self, original: &[[f64; 3]], reconstructed: &[[f64; 3]]) -> Result<()> {
        if original.len() != self.vertices || reconstructed.len() != self.vertices {
            return Err(Error::Invalid(format!(
                "frame {} has {} original and {} reconstructed vertices, expected {}",
                self.frames,
                original.len(),
                reconstructed.len(),
                self.vertices
            )));
        }
        for (a, b) in original.iter().zip(reconstructed) {
            let d2 = (0..3).map(|c| (a[c] - b[c]).powi(2)).sum::<f64>();
            self.sq += d2;
            let d = d2.sqrt() / self.diag;
            self.dist_sum += d;
            self.dist_max = self.dist_max.max(d);
        }
        let len = |p: &[[f64; 3]], e: [u32; 2]| {
            let (a, b) = (p[e[0] as usize], p[e[1] as usize]);
            ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
        };
        for &e in &self.edges {
            let l = len(original, e);
            if l > 0.0 {
                self.edge_sum += (len(reconstructed, e) - l).abs() / l;
                self.edge_count += 1;
            }
        }
        let v0 = volume(original, &self.triangles);
        let v1 = volume(reconstructed, &self.triangles);
        if v0 != 0.0 {
            self.vol_sq += ((v1 - v0) / v0).powi(2);
        }
        self.frames += 1;
        Ok(())
    }

    /// The fidelity over the frames added so far.
    pub fn finish(&self) -> Fidelity {
        let (f, n) = (self.frames, self.vertices);
        if f == 0 {
            return Fidelity {
                vertices: n,
                ..Default::default()
            };
        }
        Fidelity {
            frames: f,
            vertices: n,
            e_rms: 1000.0 * self.sq.sqrt() / ((3 * f * n) as f64).sqrt() * 2.0 / self.diag,
            mean_rel: self.dist_sum / (f * n) as f64,
            max_rel: self.dist_max,
            edge_length_variation: if self.edge_count > 0 {
                self.edge_sum / self.edge_count as f64
            } else {
                0.0
            },
            volume_change_rms: (self.vol_sq / f as f64).sqrt(),
        }
    }
}

fn volume(p: &[[f64; 3]], t: &[[u32; 3]]) -> f64 {
    // geom::geometry::signed_volume on raw positions (no TriMesh per frame).
    t.iter()
        .map(|f| {
            let (a, b, c) = (p[f[0] as usize], p[f[1] as usize], p[f[2] as usize]);
            (a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0])
                + a[2] * (b[0] * c[1] - b[1] * c[0]))
                / 6.0
        })
        .sum()
}

/// [`Fidelity`] of whole in-memory sequences (`originals[f]` vs
/// `reconstructions[f]`), with `rest` giving topology and the diagonal.
pub fn fidelity(
    rest: &TriMesh,
    originals: &[Vec<[f64; 3]>],
    reconstructions: &[Vec<[f64; 3]>],
) -> Result<Fidelity> {
    if originals.len() != reconstructions.len() {
        return Err(Error::Invalid(format!(
            "{} original frames but {} reconstructed",
            originals.len(),
            reconstructions.len()
        )));
    }
    let mut acc = FidelityAccumulator::new(rest)?;
    for (a, b) in originals.iter().zip(reconstructions) {
        acc.add_frame(a, b)?;
    }
    Ok(acc.finish())
}
