//! # cagecap-synth
//!
//! Synthetic performers and multi-view captures whose truth is known, for the
//! demo, the fixtures and the tests (issue 6).
//!
//! Two sources of captures, both written in the capture-folder format of
//! `docs/formats.md` (`cameras.json`, `silhouettes/<camera>/<frame:06>.png`,
//! `images/<camera>/<frame:06>.png`, `template.obj`, `gt/<frame:06>.obj`):
//!
//! - any mesh sequence ([`capture::synth_from_sequence`]): a ring rig fitted
//!   to the whole sequence ([`rig::fit_ring_rig`]) renders every frame;
//! - the procedural performer ([`capture::synth_performer`]): a closed,
//!   2-manifold body of smooth primitives ([`performer::performer`]), a
//!   skeleton with walk/kick/spin motions ([`motion::animate`]), linear blend
//!   skinning plus non-rigid secondary motion
//!   ([`performer::Performer::deform`]), a procedural surface colour, the
//!   motion as BVH ([`skeleton::write_bvh`]) and a coarse cage
//!   ([`cage::performer_cage`]).
//!
//! Everything is deterministic: the same arguments give byte-identical files
//! whatever the number of threads (every output is a pure function of its
//! inputs, PNG settings are fixed, numbers are printed by Rust's
//! shortest-round-trip or fixed-decimal formatting, no hash-map order
//! reaches a file).

pub mod cage;
pub mod capture;
mod error;
pub mod motion;
pub mod performer;
pub mod render;
pub mod rig;
pub mod skeleton;

pub use error::{Error, Result};

/// SplitMix64 (Steele, Lea & Flood, "Fast splittable pseudorandom number
/// generators", OOPSLA 2014): the seeded, platform-independent random
/// numbers behind `--seed`.
#[derive(Debug, Clone)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    /// A generator started at `seed`.
    pub fn new(seed: u64) -> Self {
        SplitMix64(seed)
    }
    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    /// A uniform number in `[lo, hi)`.
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        let u = (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        lo + (hi - lo) * u
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn splitmix_is_reproducible_and_in_range() {
        let mut a = super::SplitMix64::new(7);
        let mut b = super::SplitMix64::new(7);
        for _ in 0..100 {
            let x = a.range(2.0, 3.0);
            assert_eq!(x, b.range(2.0, 3.0));
            assert!((2.0..3.0).contains(&x));
        }
        // First output of SplitMix64 seeded with 0 (reference value of the algorithm).
        assert_eq!(super::SplitMix64::new(0).next_u64(), 0xe220_a839_7b1d_cdaf);
    }
}
