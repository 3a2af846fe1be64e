//! Training on the CPU with candle (feature `train`): the networks of
//! [`crate::nn::NetSpec`] as candle graphs whose parameters export to (and
//! import from) the same [`MlpWeights`](crate::nn::MlpWeights) / [`ConvWeights`](crate::nn::ConvWeights) the kernels and the
//! scalar reference read, so a trained model runs unchanged on the device.

pub mod cache;
pub mod curve;
pub mod data;
pub mod dense;
pub mod dense_conv;
pub mod eval;
pub mod joint;
pub mod latent;
pub mod model;
pub mod stages;
pub mod tail;
pub mod trainer;

pub use model::{TrainConvNet, TrainMlp};

/// A number for the JSON manifests, or null for NaN/Inf (which JSON cannot
/// hold); printed as the value's own type prints it (an f32 keeps its short
/// form).
pub(crate) fn json_num<T: Copy + Into<f64> + std::fmt::Display>(v: T) -> String {
    if v.into().is_finite() {
        v.to_string()
    } else {
        "null".into()
    }
}
