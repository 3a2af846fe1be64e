//! Bulk measurements and their pictures.

pub mod bench;
pub mod curve;
pub mod figure;
pub mod plot;
pub mod stress;
