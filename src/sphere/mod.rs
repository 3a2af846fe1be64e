//! Spherical functions: the equal-area octahedral map and rotations.

pub mod octahedral;
pub mod rotation;
