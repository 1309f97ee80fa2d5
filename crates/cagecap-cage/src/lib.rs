//! # cagecap-cage
//!
//! Cages and the coordinates that bind a template mesh inside them (Savoye
//! 2014, ch. 2–3): automatic cage generation, mean value (Ju et al. 2005),
//! harmonic (Joshi et al. 2007), biharmonic and Green (Lipman et al. 2008)
//! coordinates, bindings and forward deformation `v = W c`.
//!
//! Status: this layer is specified in issue 4 and not built yet.
