//! Spherical functions: rotations (and, later, octahedral maps).

pub mod rotation;
