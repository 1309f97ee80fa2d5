//! # cagecap-stylize
//!
//! Stylization of cage animation (Savoye 2014, §2.4, §3.4): the cartoon
//! animation filter over cage trajectories, in-betweens, BVH skeletons,
//! squash-and-stretch and video-infused toon appearance.
//!
//! Status: no issue has specified this layer yet; it is an empty crate.
