//! Shared test rigs.
#![allow(dead_code)]

use cagecap_vision::Camera;

/// `count` pinhole cameras on a ring around `mesh_lo..mesh_hi` (y up),
/// alternating between 20° and 0° elevation, at `width`×`height`, with the
/// focal length chosen so that the subject spans ≈ 70% of the image height.
pub fn ring_rig(lo: [f64; 3], hi: [f64; 3], count: usize, width: u32, height: u32) -> Vec<Camera> {
    let c = [0, 1, 2].map(|a| 0.5 * (lo[a] + hi[a]));
    let h = hi[1] - lo[1];
    let dist = 2.5 * h;
    let focal = 0.7 * height as f64 * dist / h;
    (0..count)
        .map(|i| {
            let az = std::f64::consts::TAU * i as f64 / count as f64 + 0.1;
            let el = if i % 2 == 0 { 20f64.to_radians() } else { 0.0 };
            let eye = [
                c[0] + dist * el.cos() * az.cos(),
                c[1] + dist * el.sin(),
                c[2] + dist * el.cos() * az.sin(),
            ];
            Camera::look_at(
                &format!("cam{i}"),
                width,
                height,
                focal,
                eye,
                c,
                [0.0, 1.0, 0.0],
            )
            .unwrap()
        })
        .collect()
}
