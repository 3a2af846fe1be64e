//! nbf's training side, on the CPU: the networks of [`nbf::nn::NetSpec`]
//! as candle graphs and as graph-free trainers whose parameters export to
//! (and import from) the same [`MlpWeights`](nbf::nn::MlpWeights) /
//! [`ConvWeights`](nbf::nn::ConvWeights) the kernels and the scalar
//! reference read, so a trained model runs unchanged on the device; the
//! datasets, the stages of pre-training and evaluation, and the per-scene
//! [`bake`].

pub mod bake;
pub mod cache;
pub mod curve;
pub mod data;
pub mod dense;
pub mod dense_conv;
pub mod eval;
pub mod joint;
pub mod latent;
pub mod model;
pub mod optim;
pub mod product;
pub mod run;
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
