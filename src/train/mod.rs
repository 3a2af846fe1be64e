//! Training on the CPU with candle (feature `train`): the networks of
//! [`crate::nn::NetSpec`] as candle graphs whose parameters export to (and
//! import from) the same [`MlpWeights`](crate::nn::MlpWeights) / [`ConvWeights`](crate::nn::ConvWeights) the kernels and the
//! scalar reference read, so a trained model runs unchanged on the device.

pub mod curve;
pub mod data;
pub mod dense;
pub mod dense_conv;
pub mod eval;
pub mod joint;
pub mod latent;
pub mod model;
pub mod stages;
pub mod trainer;

pub use model::{TrainConvNet, TrainMlp};
