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
pub mod refine;
pub mod run;
pub mod stages;
pub mod tail;
pub mod trainer;

pub use model::{TrainConvNet, TrainMlp};

/// A manifest as one line of JSON and a newline. The manifests hold
/// plain data (numbers, strings, lists), which serde_json always writes;
/// non-finite numbers are written as null.
pub(crate) fn manifest_text<T: serde::Serialize>(m: &T) -> String {
    let mut s = serde_json::to_string(m).expect("plain data serializes");
    s.push('\n');
    s
}

#[cfg(test)]
mod tests {
    use super::manifest_text;

    /// A manifest reads back as it was written: strings with quotes,
    /// backslashes, control characters and combining marks intact, and a
    /// non-finite number as null.
    #[test]
    fn manifests_read_back_and_write_non_finite_numbers_as_null() {
        #[derive(serde::Serialize)]
        struct M<'a> {
            name: &'a str,
            value: f32,
            bad: f32,
        }
        let name = "a \"q\" \\ b\n\tc\u{1}f\u{303} ° −";
        let text = manifest_text(&M {
            name,
            value: 0.0857,
            bad: f32::NAN,
        });
        assert!(
            text.ends_with("}\n") && !text[..text.len() - 1].contains('\n'),
            "{text}"
        );
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(v["name"].as_str(), Some(name));
        assert_eq!(v["value"].as_f64().map(|x| x as f32), Some(0.0857));
        assert!(v["bad"].is_null(), "{text}");
    }
}
