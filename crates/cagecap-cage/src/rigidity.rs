//! The handle rigidity field Ψ (Savoye 2014 §4.3.4, after Au, Fu, Tai and
//! Cohen-Or, "Handle-Aware Isolines for Scalable Shape Editing", 2007).

use crate::Result;
use crate::weights::DenseWeights;
use rayon::prelude::*;

/// `Ψ(x) = sqrt(Σ_k ‖∇w_k(x)‖²)` at every point: how fast the coordinates
/// change there, i.e. how little the cage constrains the neighbourhood to
/// move rigidly (large near cage vertices, small deep inside). An analysis
/// output.
///
/// The gradients are central differences of the coordinate function
/// `coords` (any of this crate's: MVC, harmonic, biharmonic), with step
/// `step` along each axis: `∂w/∂x ≈ (w(x + s e) − w(x − s e)) / 2s`. For grid
/// coordinates pick a step below the grid spacing so the difference stays
/// inside one trilinear cell.
pub fn rigidity_field(
    points: &[[f64; 3]],
    step: f64,
    coords: &dyn Fn(&[[f64; 3]]) -> Result<DenseWeights>,
) -> Result<Vec<f64>> {
    if !(step > 0.0 && step.is_finite()) {
        return Err(crate::Error::Invalid(
            "rigidity field: the step must be positive".into(),
        ));
    }
    let n = points.len();
    // Six shifted copies of the points: ±x, ±y, ±z.
    let mut shifted = Vec::with_capacity(6 * n);
    for axis in 0..3 {
        for sign in [1.0, -1.0] {
            shifted.extend(points.iter().map(|p| {
                let mut q = *p;
                q[axis] += sign * step;
                q
            }));
        }
    }
    let w = coords(&shifted)?;
    let m = w.cols;
    Ok((0..n)
        .into_par_iter()
        .map(|i| {
            let mut s = 0.0;
            for axis in 0..3 {
                let plus = w.row((2 * axis) * n + i);
                let minus = w.row((2 * axis + 1) * n + i);
                for k in 0..m {
                    let g = (plus[k] - minus[k]) / (2.0 * step);
                    s += g * g;
                }
            }
            s.sqrt()
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cage::Cage;
    use crate::cage::tests::box_cage;
    use crate::mvc::mean_value_coordinates;

    #[test]
    fn rigidity_grows_towards_the_cage() {
        let (cage, _) = Cage::new(box_cage([-1.0; 3], [1.0; 3])).unwrap();
        let pts = [[0.0; 3], [0.5, 0.5, 0.5], [0.9, 0.9, 0.9]];
        let psi = rigidity_field(&pts, 1e-5, &|p| Ok(mean_value_coordinates(&cage, p))).unwrap();
        assert!(
            psi[0] > 0.0 && psi[0] < psi[1] && psi[1] < psi[2],
            "{psi:?}"
        );
        // At the centre of a box, by symmetry of the 8 corner weights'
        // gradients (each ‖∇w‖ equal): finite and positive.
        assert!(psi[0].is_finite());
        assert!(rigidity_field(&pts, 0.0, &|p| Ok(mean_value_coordinates(&cage, p))).is_err());
    }
}
