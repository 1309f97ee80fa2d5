//! Which template vertices become constraints (Savoye 2014, §3.3.1, the
//! experiments of Fig. 3.19 and 3.21): all, a random p%, a farthest-point
//! sample, or a sample favoring vertices whose incident edges stretch most
//! over the animation. Deterministic for a given seed.

use crate::{Error, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A constraint selection strategy.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Selection {
    /// Uniformly random vertices.
    Random,
    /// Farthest-point sampling (Gonzalez 1985; Eldar et al. 1997): each new
    /// vertex maximizes its Euclidean distance to those already chosen.
    Farthest,
    /// Weighted random sampling without replacement with probability
    /// proportional to the per-vertex edge-length deviation over the
    /// sequence (Efraimidis & Spirakis 2006 keys `u^{1/w}`).
    Deviation,
}

impl Selection {
    /// Parses `random`, `farthest` or `deviation`.
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "random" => Ok(Selection::Random),
            "farthest" => Ok(Selection::Farthest),
            "deviation" => Ok(Selection::Deviation),
            _ => Err(Error::Invalid(format!(
                "unknown selection {s:?}; use random, farthest or deviation"
            ))),
        }
    }
}

/// Chooses `ceil(fraction · N)` of the `N` rest positions (all when
/// `fraction ≥ 1`), sorted ascending. `deviation` (per vertex) is required
/// for [`Selection::Deviation`].
pub fn select_constraints(
    rest: &[[f64; 3]],
    fraction: f64,
    selection: Selection,
    seed: u64,
    deviation: Option<&[f64]>,
) -> Result<Vec<usize>> {
    let n = rest.len();
    if !(fraction > 0.0 && fraction.is_finite()) {
        return Err(Error::Invalid(format!(
            "constraint fraction {fraction} must be in (0, 1]"
        )));
    }
    if fraction >= 1.0 {
        return Ok((0..n).collect());
    }
    let k = ((fraction * n as f64).ceil() as usize).clamp(1, n);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut chosen = match selection {
        Selection::Random => {
            let mut idx: Vec<usize> = (0..n).collect();
            for i in 0..k {
                let j = rng.random_range(i..n);
                idx.swap(i, j);
            }
            idx.truncate(k);
            idx
        }
        Selection::Farthest => farthest_point_sample(rest, k, rng.random_range(0..n)).0,
        Selection::Deviation => {
            let dev = deviation.ok_or_else(|| {
                Error::Invalid(
                    "deviation selection needs the per-vertex edge-length deviation".into(),
                )
            })?;
            if dev.len() != n {
                return Err(Error::Invalid(format!(
                    "{} deviations for {n} vertices",
                    dev.len()
                )));
            }
            let max = dev.iter().cloned().fold(0.0f64, f64::max);
            // A floor keeps rigid regions reachable.
            let floor = if max > 0.0 { 1e-3 * max } else { 1.0 };
            let mut keys: Vec<(f64, usize)> = dev
                .iter()
                .enumerate()
                .map(|(i, &w)| {
                    let u: f64 = rng.random_range(f64::MIN_POSITIVE..1.0);
                    (u.ln() / (w.max(0.0) + floor), i)
                })
                .collect();
            keys.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
            keys.truncate(k);
            keys.into_iter().map(|e| e.1).collect()
        }
    };
    chosen.sort_unstable();
    chosen.dedup();
    Ok(chosen)
}

/// Farthest-point sampling (Gonzalez 1985): `k ≤ rest.len()` indices, the
/// first `start`, each next one the position farthest from those chosen
/// (ties to the smaller index), and for every position the sample nearest
/// to it (ties to the earlier sample). Deterministic; O(k·n).
pub(crate) fn farthest_point_sample(
    rest: &[[f64; 3]],
    k: usize,
    start: usize,
) -> (Vec<usize>, Vec<usize>) {
    let n = rest.len();
    let mut d = vec![f64::INFINITY; n];
    let mut owner = vec![0usize; n];
    let mut out = Vec::with_capacity(k);
    let mut cur = start;
    for s in 0..k {
        out.push(cur);
        let p = rest[cur];
        let mut best = (0usize, -1.0f64);
        for (i, q) in rest.iter().enumerate() {
            let e = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2);
            if e < d[i] {
                d[i] = e;
                owner[i] = s;
            }
            if d[i] > best.1 {
                best = (i, d[i]);
            }
        }
        cur = best.0;
    }
    (out, owner)
}
