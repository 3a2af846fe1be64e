//! Network specifications, weights and the CPU reference forward pass.
//!
//! One [`NetSpec`] describes every network; the kernels, the scalar
//! reference, the weights loader and training all read their shapes from it.

pub mod models;
pub mod reference;
mod spec;
#[cfg(feature = "train")]
pub mod train;
mod weights;

pub use spec::{ConvNetSpec, ConvWeights, LightNorm, MlpSpec, MlpWeights, NetSpec};
pub use weights::{WeightsDtype, encoder_light_norm, metadata_value};
