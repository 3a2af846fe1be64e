//! Network specifications, weights and the CPU reference forward pass.
//!
//! One [`NetSpec`] describes every network; the kernels, the scalar
//! reference, the weights loader and training all read their shapes from it.

pub mod light_features;
pub mod models;
mod spec;
mod weights;

pub use spec::{
    Activation, ConvNetSpec, ConvShape, ConvWeights, DenseShape, LIGHT_SH, LightNorm, MlpSpec,
    MlpWeights, NetSpec, Padding,
};
pub use weights::{WeightsDtype, encoder_light_norm, head_light_sh, head_spec, metadata_value};
