//! # cagecap-cage
//!
//! Cages and the coordinates that bind a template mesh inside them (Savoye
//! 2014, ch. 2–4): validated cages ([`Cage`]), automatic cages
//! ([`automatic_cage`]), mean value (Ju et al. 2005), harmonic (Joshi et al.
//! 2007), biharmonic, bounded biharmonic (Jacobson et al. 2011) and Green (Lipman et al. 2008) coordinates,
//! sparsification, the rigidity field, bindings saved in a checksummed file
//! and forward deformation `v = W c`.

pub mod autocage;
mod bilaplacian;
pub mod binding;
pub mod cage;
pub mod deform;
mod error;
pub mod green;
pub mod harmonic;
pub mod mvc;
pub mod rigidity;
pub mod weights;

pub use autocage::{AutocageOptions, AutocageReport, automatic_cage};
pub use binding::{Binding, CoordinateKind};
pub use cage::{
    Cage, CageReport, EnclosureReport, enclosure, require_enclosure, self_intersections,
    winding_number,
};
pub use deform::{
    PlaybackCage, PlaybackKernel, PlaybackPrecision, PlaybackWeights, deform, deform_trajectory,
};
pub use error::{Error, Result};
pub use green::{GreenCoordinates, green_coordinates, green_deform};
pub use harmonic::{
    GridOptions, GridReport, biharmonic_coordinates, bounded_biharmonic_weights,
    harmonic_coordinates,
};
pub use mvc::mean_value_coordinates;
pub use rigidity::rigidity_field;
pub use weights::{DenseWeights, SparseWeights, SparsifyReport, Weights, sparsify};
