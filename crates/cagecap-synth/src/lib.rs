//! # cagecap-synth
//!
//! Synthetic performers and multi-view captures whose truth is known, for the
//! demo, the fixtures and the tests.
//!
//! Status: this layer is specified in issue 6 and not built yet.
