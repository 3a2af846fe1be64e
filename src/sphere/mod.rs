//! Spherical functions: the equal-area octahedral map and rotations.

pub mod envmap;
pub mod octahedral;
pub mod rotation;
pub mod sky;
