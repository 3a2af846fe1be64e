//! Scalar CPU references, independent of any kernel's tiling.

use crate::kernels::{conv, dense};
use crate::nn::{ConvNetSpec, ConvWeights, MlpSpec, MlpWeights};

/// The MLP's forward pass on `n` rows of `x` (n × input width), each layer by
/// [`dense::reference`]; `round` is applied to every hidden activation (the
/// identity for fp32 arithmetic, fp16 rounding for the fp16-arithmetic variant).
pub fn mlp(
    spec: &MlpSpec,
    weights: &MlpWeights,
    x: &[f32],
    n: usize,
    round: impl Fn(f32) -> f32,
) -> Vec<f32> {
    let shapes = spec.layers();
    let mut v = x.to_vec();
    for (i, (s, (w, b))) in shapes.iter().zip(&weights.layers).enumerate() {
        v = dense::reference(&v, n, *s, w, b);
        if i + 1 < shapes.len() {
            v.iter_mut().for_each(|a| *a = round(*a));
        }
    }
    v
}

/// Per output, the sum over the last layer of |w|·|input| where the inputs
/// are the reference activations in absolute value: the scale of the
/// rounding error (tests derive tolerances from it and the total depth).
pub fn mlp_abs_scale(spec: &MlpSpec, weights: &MlpWeights, x: &[f32], n: usize) -> Vec<f32> {
    let shapes = spec.layers();
    let mut v: Vec<f32> = x.iter().map(|a| a.abs()).collect();
    let mut out = Vec::new();
    for (s, (w, b)) in shapes.iter().zip(&weights.layers) {
        let wa: Vec<f32> = w.iter().map(|a| a.abs()).collect();
        let ba: Vec<f32> = b.iter().map(|a| a.abs()).collect();
        out = dense::reference(
            &v,
            n,
            dense::DenseShape {
                act: dense::Activation::None,
                ..*s
            },
            &wa,
            &ba,
        );
        v = out.clone();
    }
    out
}

/// The encoder's forward pass on maps (channels last, maps × N × N × 3):
/// one latent row (Ho·Wo·Cout, (y, x, c) order) per map; `round` is applied
/// to every intermediate activation (fp16 storage between layers).
pub fn encoder(
    spec: &ConvNetSpec,
    weights: &ConvWeights,
    maps: &[f32],
    round: impl Fn(f32) -> f32,
) -> Vec<f32> {
    let sizes = spec.sizes();
    let mut v = maps.to_vec();
    let last = spec.layers.len() - 1;
    for (i, (l, (w, b))) in spec.layers.iter().zip(&weights.layers).enumerate() {
        v = conv::reference(l, sizes[i], sizes[i], &v, w, b);
        if i < last {
            v.iter_mut().for_each(|a| *a = round(*a));
        }
    }
    v
}

/// The decoder's forward pass from latent rows ((y, x, c) order, which is the
/// unpadded channels-last layout of an 8×8×3 map) to maps × N × N × 3.
pub fn decoder(
    spec: &ConvNetSpec,
    weights: &ConvWeights,
    latents: &[f32],
    round: impl Fn(f32) -> f32,
) -> Vec<f32> {
    encoder(spec, weights, latents, round)
}
