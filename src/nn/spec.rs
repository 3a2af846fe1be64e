use crate::error::{Error, Result};

/// Activation after the affine map.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Activation {
    /// The identity.
    None,
    /// max(0, x).
    Relu,
    /// LeakyReLU with this negative slope.
    LeakyRelu(f32),
}

impl Activation {
    /// The code the kernels' activation specialization constant carries
    /// (glsl/activation.glsl).
    pub fn code(self) -> u32 {
        match self {
            Activation::None => 1,
            Activation::Relu => 2,
            Activation::LeakyRelu(_) => 3,
        }
    }
    /// The negative slope (0 unless leaky).
    pub fn slope(self) -> f32 {
        match self {
            Activation::LeakyRelu(s) => s,
            _ => 0.0,
        }
    }
    /// The activation of `v`.
    pub fn apply(self, v: f32) -> f32 {
        match self {
            Activation::None => v,
            Activation::Relu => v.max(0.0),
            Activation::LeakyRelu(s) => {
                if v >= 0.0 {
                    v
                } else {
                    v * s
                }
            }
        }
    }
}

/// Shape of one dense layer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DenseShape {
    /// Inputs.
    pub k: usize,
    /// Outputs.
    pub m: usize,
    /// Activation after the affine map.
    pub act: Activation,
}

/// Border handling.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Padding {
    /// The equal-area octahedral map's border wrap (square maps only).
    Wrap,
    /// Zeros outside the map.
    Zero,
}

/// Shape of one convolution layer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ConvShape {
    /// Input channels.
    pub cin: usize,
    /// Output channels.
    pub cout: usize,
    /// Kernel size (square).
    pub kernel: usize,
    /// Stride.
    pub stride: usize,
    /// Padding on each side.
    pub pad: usize,
    /// How the border is padded.
    pub padding: Padding,
    /// Activation after the affine map.
    pub act: Activation,
    /// μ for the input compression T(x) = ln(1+μx)/ln(1+μ), or None.
    pub mu_law: Option<f32>,
    /// A transposed convolution (PyTorch ConvTranspose2d: outputs outside
    /// the map are cropped; only [`Padding::Zero`]).
    pub transposed: bool,
}

impl ConvShape {
    /// The output size of an h × w input, or None when it is empty.
    pub fn out_size(&self, h: usize, w: usize) -> Option<(usize, usize)> {
        let f = |n: usize| {
            if self.transposed {
                ((n.checked_sub(1)?) * self.stride + self.kernel).checked_sub(2 * self.pad)
            } else {
                (n + 2 * self.pad)
                    .checked_sub(self.kernel)
                    .map(|v| v / self.stride + 1)
            }
        };
        Some((f(h)?, f(w)?)).filter(|&(a, b)| a > 0 && b > 0)
    }
}

/// An MLP: inputs (concatenated segments, e.g. [light latent, transport
/// latent] for DPI), hidden layers, output.
#[derive(Clone, Debug, PartialEq)]
pub struct MlpSpec {
    /// The network's name (its tensors' prefix in a weights file).
    pub name: &'static str,
    /// Widths of the concatenated input segments; segment 0 is the one the
    /// first-layer split precomputes once per frame (the light latent, then
    /// the light features of [`MlpSpec::light_sh`]).
    pub inputs: Vec<usize>,
    /// A shading head's light features: the normalised light's SH bands
    /// 1..=`light_sh` per channel after the light latent in segment 0
    /// ([`crate::nn::light_features`]); 0 for none (and for nets that are
    /// not shading heads).
    pub light_sh: usize,
    /// Hidden layer widths.
    pub hidden: Vec<usize>,
    /// Output width.
    pub output: usize,
    /// Activation of the hidden layers.
    pub hidden_act: Activation,
    /// Activation of the output layer.
    pub output_act: Activation,
}

impl MlpSpec {
    /// The safetensors metadata key of a head's file that records its
    /// [`MlpSpec::light_sh`] (absent: 0).
    pub const LIGHT_SH_KEY: &'static str = "light_sh";

    /// This head with light features of degree `l` (segment 0 widened or
    /// narrowed accordingly).
    pub fn with_light_sh(&self, l: usize) -> MlpSpec {
        let mut s = self.clone();
        let width = super::light_features::count;
        s.inputs[0] = s.inputs[0] - width(self.light_sh) + width(l);
        s.light_sh = l;
        s
    }

    /// The widest hidden layer a head's file may give ([`MlpSpec::with_hidden`]).
    /// At this width the workgroup variant of the tiled kernel still fits
    /// 48 KiB of shared memory on a one-row tile in fp32 (two activation
    /// rows and an 8-deep weight slice: 40 KiB); wider layers would run on
    /// the per-invocation variant only, and no head needs them.
    pub const MAX_HIDDEN: usize = 1024;

    /// This MLP with hidden layers of `hidden` widths (inputs and output as
    /// they are); refused when a width is 0 or over [`MlpSpec::MAX_HIDDEN`],
    /// or when there is no hidden layer.
    pub fn with_hidden(&self, hidden: &[usize]) -> Result<MlpSpec> {
        if hidden.is_empty() || hidden.iter().any(|&w| w == 0 || w > Self::MAX_HIDDEN) {
            return Err(Error::arg(
                self.name,
                format!(
                    "hidden widths {hidden:?}: one layer or more, each 1..={}",
                    Self::MAX_HIDDEN
                ),
            ));
        }
        let mut s = self.clone();
        s.hidden = hidden.to_vec();
        Ok(s)
    }

    /// Width of the light latent in segment 0 (without the light features).
    pub fn light_latent_width(&self) -> usize {
        self.with_light_sh(0).inputs[0]
    }

    /// All inputs together.
    pub fn input_width(&self) -> usize {
        self.inputs.iter().sum()
    }
    /// [input, hidden..., output].
    pub fn widths(&self) -> Vec<usize> {
        let mut v = vec![self.input_width()];
        v.extend(&self.hidden);
        v.push(self.output);
        v
    }
    /// The dense layers in order.
    pub fn layers(&self) -> Vec<DenseShape> {
        let w = self.widths();
        let n = w.len() - 1;
        (0..n)
            .map(|i| DenseShape {
                k: w[i],
                m: w[i + 1],
                act: if i + 1 == n {
                    self.output_act
                } else {
                    self.hidden_act
                },
            })
            .collect()
    }
    /// Multiply-adds per row.
    pub fn macs(&self) -> usize {
        self.layers().iter().map(|l| l.k * l.m).sum()
    }
}

/// A convolutional network on square maps (the encoder).
#[derive(Clone, Debug, PartialEq)]
pub struct ConvNetSpec {
    /// The network's name (its tensors' prefix in a weights file).
    pub name: &'static str,
    /// Input map size (square).
    pub map_size: usize,
    /// The layers in order.
    pub layers: Vec<ConvShape>,
}

impl ConvNetSpec {
    /// Map sizes before each layer and after the last.
    pub fn sizes(&self) -> Vec<usize> {
        let mut v = vec![self.map_size];
        for l in &self.layers {
            let s = *v.last().expect("non-empty");
            v.push(l.out_size(s, s).map_or(0, |(h, _)| h));
        }
        v
    }
    /// Width of the flattened output (the latent): Ho·Wo·Cout.
    pub fn output_width(&self) -> usize {
        let s = *self.sizes().last().expect("non-empty");
        s * s * self.layers.last().map_or(0, |l| l.cout)
    }
    /// Multiply-adds per map (unpadded channels).
    pub fn macs(&self) -> usize {
        let sizes = self.sizes();
        self.layers
            .iter()
            .zip(&sizes[1..])
            .map(|(l, &s)| s * s * l.cout * l.cin * l.kernel * l.kernel)
            .sum()
    }
}

/// Every weight and bias of `layers` through `f`.
fn map_layers(
    layers: &[(Vec<f32>, Vec<f32>)],
    f: impl Fn(f32) -> f32,
) -> Vec<(Vec<f32>, Vec<f32>)> {
    layers
        .iter()
        .map(|(w, b)| {
            (
                w.iter().map(|&v| f(v)).collect(),
                b.iter().map(|&v| f(v)).collect(),
            )
        })
        .collect()
}

/// Seeded He-uniform layers: (fan-in, weight count, bias count) each.
pub(crate) fn random_layers(
    shapes: &[(usize, usize, usize)],
    seed: u64,
) -> Vec<(Vec<f32>, Vec<f32>)> {
    let mut s = seed ^ 0x9E37_79B9_7F4A_7C15;
    let mut next = move || {
        s = s.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = s;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0
    };
    shapes
        .iter()
        .map(|&(fan_in, nw, nb)| {
            let a = (6.0 / fan_in as f32).sqrt();
            let w = (0..nw).map(|_| next() * a).collect();
            let b = (0..nb).map(|_| next() * 0.05).collect();
            (w, b)
        })
        .collect()
}

/// The networks of nbf (docs/architecture.md, "Networks"). Latents are 3×8×8 = 192 floats.
#[derive(Clone, Debug, PartialEq)]
pub struct NetSpec {
    /// Values per latent (3×8×8 = 192).
    pub latent: usize,
    /// E: 3×128×128 (μ-law compressed on load) -> 3×8×8, stride-2 4×4
    /// convolutions with octahedral wrap padding.
    pub encoder: ConvNetSpec,
    /// D: 3×8×8 latents -> 3×128×128 (in the μ-law domain), transposed 4×4
    /// stride-2 convolutions mirroring E (reconstruction and training only).
    pub decoder: ConvNetSpec,
    /// The DPI head.
    pub dpi: MlpSpec,
    /// The TPI head.
    pub tpi: MlpSpec,
    /// The rotation network.
    pub rotation: MlpSpec,
}

/// The shipped heads' light-feature degree ([`MlpSpec::light_sh`]): SH
/// bands 1–4, 72 numbers beside the 192 of the light latent (measured in
/// docs/training.md against bands 1–2 and none).
pub const LIGHT_SH: usize = 4;

impl NetSpec {
    /// These networks with both shading heads reading light features of
    /// degree `l` (0: none, as the joint stage trains them).
    pub fn with_light_sh(&self, l: usize) -> NetSpec {
        let mut s = self.clone();
        s.dpi = s.dpi.with_light_sh(l);
        s.tpi = s.tpi.with_light_sh(l);
        s
    }
}

impl Default for NetSpec {
    fn default() -> NetSpec {
        let latent = 3 * 8 * 8;
        let light = super::light_features::count(LIGHT_SH);
        let leaky = Activation::LeakyRelu(0.01);
        let conv = |cin, cout, act, mu_law| ConvShape {
            cin,
            cout,
            kernel: 4,
            stride: 2,
            pad: 1,
            padding: Padding::Wrap,
            act,
            mu_law,
            transposed: false,
        };
        let deconv = |cin, cout, act| ConvShape {
            transposed: true,
            padding: Padding::Zero,
            ..conv(cin, cout, act, None)
        };
        NetSpec {
            latent,
            encoder: ConvNetSpec {
                name: "encoder",
                map_size: 128,
                layers: vec![
                    conv(3, 32, leaky, Some(16.0)),
                    conv(32, 64, leaky, None),
                    conv(64, 64, leaky, None),
                    conv(64, 3, Activation::None, None),
                ],
            },
            decoder: ConvNetSpec {
                name: "decoder",
                map_size: 8,
                layers: vec![
                    deconv(3, 64, leaky),
                    deconv(64, 64, leaky),
                    deconv(64, 32, leaky),
                    deconv(32, 3, Activation::None),
                ],
            },
            dpi: MlpSpec {
                name: "dpi",
                inputs: vec![latent + light, latent],
                light_sh: LIGHT_SH,
                hidden: vec![256, 256, 256],
                output: 3,
                hidden_act: leaky,
                output_act: Activation::None,
            },
            tpi: MlpSpec {
                name: "tpi",
                inputs: vec![latent + light, latent, latent],
                light_sh: LIGHT_SH,
                hidden: vec![256, 256, 256],
                output: 3,
                hidden_act: leaky,
                output_act: Activation::None,
            },
            rotation: MlpSpec {
                name: "rotation",
                inputs: vec![latent, 6],
                light_sh: 0,
                hidden: vec![512, 512],
                output: latent,
                hidden_act: leaky,
                output_act: Activation::None,
            },
        }
    }
}

/// Weights of an MLP, per layer: `w` is m × k row-major (PyTorch layout), `b` is m.
#[derive(Clone, Debug)]
pub struct MlpWeights {
    /// (w, b) per layer.
    pub layers: Vec<(Vec<f32>, Vec<f32>)>,
}

impl MlpWeights {
    /// Divides output `c` of the last layer (its row of weights and its
    /// bias) by `ratio[c]`: for a linear output layer, the network's output
    /// c divided by it. A ratio that is not finite and positive leaves its
    /// output as it was.
    pub fn divide_outputs(&mut self, ratio: &[f64]) {
        if let Some((w, b)) = self.layers.last_mut() {
            let k = w.len() / b.len().max(1);
            for (c, &r) in ratio.iter().enumerate().take(b.len()) {
                if r.is_finite() && r > 0.0 {
                    w[c * k..(c + 1) * k]
                        .iter_mut()
                        .for_each(|v| *v = (*v as f64 / r) as f32);
                    b[c] = (b[c] as f64 / r) as f32;
                }
            }
        }
    }

    /// These weights of head `from` as weights of `to`, the same head with
    /// light features where `from` has none: zero columns for the features
    /// after the light latent, so the head computes exactly what it did
    /// until training moves them.
    pub fn with_light_features(&self, from: &MlpSpec, to: &MlpSpec) -> Result<MlpWeights> {
        self.check(from)?;
        if from == to {
            return Ok(self.clone());
        }
        if from.light_sh != 0 || *from != to.with_light_sh(0) {
            return Err(Error::arg(
                to.name,
                format!(
                    "cannot start a head with light features of degree {} from one with degree {}",
                    to.light_sh, from.light_sh
                ),
            ));
        }
        let (k_from, k_to) = (from.input_width(), to.input_width());
        let latent = from.inputs[0];
        let mut layers = self.layers.clone();
        let (w, _) = &mut layers[0];
        let widened: Vec<f32> = w
            .chunks_exact(k_from)
            .flat_map(|row| {
                row[..latent]
                    .iter()
                    .copied()
                    .chain(std::iter::repeat_n(0.0, k_to - k_from))
                    .chain(row[latent..].iter().copied())
            })
            .collect();
        *w = widened;
        Ok(MlpWeights { layers })
    }

    /// Seeded He-uniform weights (U(±sqrt(6/k))) and small biases: the scale
    /// of a freshly initialised network, for tests until trained weights exist.
    pub fn random(spec: &MlpSpec, seed: u64) -> MlpWeights {
        let shapes: Vec<_> = spec
            .layers()
            .iter()
            .map(|l| (l.k, l.m * l.k, l.m))
            .collect();
        MlpWeights {
            layers: random_layers(&shapes, seed),
        }
    }

    /// These weights of `from` grown to the wider hidden layers of `to`
    /// (same inputs, output and depth; every layer as wide or wider), the
    /// function unchanged: each new unit reads its inputs through seeded
    /// He-uniform weights but feeds every old unit and the output through
    /// zeros, so training starts from the smaller head's outputs and the new
    /// units grow in through their outgoing weights' gradients.
    pub fn widened(&self, from: &MlpSpec, to: &MlpSpec, seed: u64) -> Result<MlpWeights> {
        self.check(from)?;
        let grows = from.inputs == to.inputs
            && from.output == to.output
            && from.hidden.len() == to.hidden.len()
            && from.hidden.iter().zip(&to.hidden).all(|(a, b)| a <= b);
        if !grows {
            return Err(Error::arg(
                to.name,
                format!(
                    "cannot grow a head of hidden widths {:?} to {:?}: the same inputs, output and \
                     number of layers, each layer as wide or wider",
                    from.hidden, to.hidden
                ),
            ));
        }
        let mut out = MlpWeights::random(to, seed);
        for ((old, new), (ls, lt)) in self
            .layers
            .iter()
            .zip(&mut out.layers)
            .zip(from.layers().iter().zip(to.layers()))
        {
            let ((ow, ob), (nw, nb)) = (old, new);
            for i in 0..ls.m {
                let row = &mut nw[i * lt.k..(i + 1) * lt.k];
                row[..ls.k].copy_from_slice(&ow[i * ls.k..(i + 1) * ls.k]);
                row[ls.k..].fill(0.0);
                nb[i] = ob[i];
            }
        }
        Ok(out)
    }

    /// Checks the shapes against `spec` and that every value is finite.
    pub fn check(&self, spec: &MlpSpec) -> Result<()> {
        let shapes = spec.layers();
        if shapes.len() != self.layers.len() {
            return Err(Error::arg(
                spec.name,
                format!(
                    "{} weight layers for a {}-layer network",
                    self.layers.len(),
                    shapes.len()
                ),
            ));
        }
        for (i, (s, (w, b))) in shapes.iter().zip(&self.layers).enumerate() {
            if w.len() != s.k * s.m || b.len() != s.m {
                return Err(Error::arg(
                    spec.name,
                    format!(
                        "layer {i}: weight {} / bias {} values for {}x{}",
                        w.len(),
                        b.len(),
                        s.m,
                        s.k
                    ),
                ));
            }
            if let Some(j) = w.iter().chain(b).position(|v| !v.is_finite()) {
                return Err(Error::arg(
                    spec.name,
                    format!("layer {i}: value {j} is not finite"),
                ));
            }
        }
        Ok(())
    }

    /// Every value rounded as `f` rounds it (e.g. through fp16).
    pub fn rounded(&self, f: impl Fn(f32) -> f32) -> MlpWeights {
        MlpWeights {
            layers: map_layers(&self.layers, f),
        }
    }
}

/// Weights of a convolutional network, per layer: `w` in PyTorch's Conv2d
/// layout `[cout][cin][k][k]`, `b` `[cout]`.
#[derive(Clone, Debug)]
pub struct ConvWeights {
    /// (w, b) per layer.
    pub layers: Vec<(Vec<f32>, Vec<f32>)>,
}

impl ConvWeights {
    /// Seeded He-uniform weights (fan-in cin·k·k).
    pub fn random(spec: &ConvNetSpec, seed: u64) -> ConvWeights {
        let shapes: Vec<_> = spec
            .layers
            .iter()
            .map(|l| {
                let fan = l.cin * l.kernel * l.kernel;
                (fan, l.cout * fan, l.cout)
            })
            .collect();
        ConvWeights {
            layers: random_layers(&shapes, seed),
        }
    }

    /// Every weight and bias through `f` (e.g. rounded to fp16).
    pub fn rounded(&self, f: impl Fn(f32) -> f32) -> ConvWeights {
        ConvWeights {
            layers: map_layers(&self.layers, f),
        }
    }
}

/// How a light map is scaled before the encoder sees it; the shading is
/// scaled back by the factors divided out. An encoder is trained on one rule
/// and records it (metadata of its weights file, see [`LightNorm::METADATA_KEY`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum LightNorm {
    /// One factor: the mean over texels and channels (the map keeps its colour).
    #[default]
    Mean,
    /// One factor per channel: every channel scaled to mean 1, so the networks
    /// only ever see a colour-balanced light. The DPI and TPI are linear in the
    /// light channel by channel, so scaling each output channel back is exact:
    /// a uniform light of any colour shades as white does, and a channel the
    /// light lacks shades to exactly zero. A channel darker than
    /// [`LightNorm::DARK`] of the brightest is dropped (factor 0) and filled,
    /// texel by texel, with the mean of the kept channels, so the encoder's
    /// input stays in the range it was trained on.
    PerChannel,
}

impl LightNorm {
    /// The safetensors metadata key of an encoder's file that names its rule.
    pub const METADATA_KEY: &'static str = "light_normalization";
    /// Relative channel mean below which [`LightNorm::PerChannel`] drops a
    /// channel: its true shading is at most this fraction of the brightest
    /// channel's, below fp16's resolution of the output.
    pub const DARK: f64 = 1e-6;

    /// The rule's name in files and on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            LightNorm::Mean => "mean",
            LightNorm::PerChannel => "per-channel",
        }
    }

    /// A rule by its name.
    pub fn parse(s: &str) -> Option<LightNorm> {
        match s {
            "mean" => Some(LightNorm::Mean),
            "per-channel" => Some(LightNorm::PerChannel),
            _ => None,
        }
    }

    /// Scales `m` in place by the rule; returns the factor divided out of
    /// each channel (0 for a dropped channel), all 0 for a black map (left as is).
    pub fn normalize(self, m: &mut crate::sphere::octahedral::SphericalMap) -> [f64; 3] {
        let texels = m.rgb.len().max(1) as f64;
        let mut mean = [0.0f64; 3];
        for v in &m.rgb {
            for c in 0..3 {
                mean[c] += v[c] as f64;
            }
        }
        mean.iter_mut().for_each(|x| *x /= texels);
        let grey = (mean[0] + mean[1] + mean[2]) / 3.0;
        let brightest = mean[0].max(mean[1]).max(mean[2]);
        if !(brightest > 0.0 && brightest.is_finite()) {
            return [0.0; 3];
        }
        match self {
            LightNorm::Mean => {
                let inv = (1.0 / grey) as f32;
                m.rgb.iter_mut().flatten().for_each(|x| *x *= inv);
                [grey; 3]
            }
            LightNorm::PerChannel => {
                let kept = mean.map(|x| x > Self::DARK * brightest);
                let inv = [0, 1, 2].map(|c| if kept[c] { (1.0 / mean[c]) as f32 } else { 0.0 });
                let n_kept = kept.iter().filter(|&&k| k).count() as f32;
                for v in m.rgb.iter_mut() {
                    let mut fill = 0.0;
                    for c in 0..3 {
                        v[c] *= inv[c];
                        fill += v[c];
                    }
                    let fill = fill / n_kept;
                    for c in 0..3 {
                        if !kept[c] {
                            v[c] = fill;
                        }
                    }
                }
                [0, 1, 2].map(|c| if kept[c] { mean[c] } else { 0.0 })
            }
        }
    }
}

#[cfg(test)]
mod light_norm_tests {
    use super::LightNorm;
    use crate::sphere::octahedral::SphericalMap;

    #[test]
    fn per_channel_balances_and_drops_dark_channels() {
        // Green above, red below, no blue.
        let mut m = SphericalMap::from_fn(8, 1, |d| {
            if d[2] > 0.0 {
                [0.0, 3.0, 0.0]
            } else {
                [0.5, 0.0, 0.0]
            }
        });
        let orig = m.clone();
        let s = LightNorm::PerChannel.normalize(&mut m);
        assert_eq!(s[2], 0.0);
        assert!(s[0] > 0.0 && s[1] > 0.0);
        let texels = m.rgb.len() as f64;
        for c in 0..3 {
            let mean: f64 = m.rgb.iter().map(|v| v[c] as f64).sum::<f64>() / texels;
            assert!((mean - 1.0).abs() < 1e-5, "channel {c} mean {mean}");
        }
        // Scaling back the kept channels restores the map.
        for (a, b) in m.rgb.iter().zip(&orig.rgb) {
            for c in 0..2 {
                assert!((a[c] as f64 * s[c] - b[c] as f64).abs() < 1e-5);
            }
            assert!((a[2] - (a[0] + a[1]) / 2.0).abs() < 1e-6);
        }
        // The mean rule keeps the colour and divides one factor out.
        let mut g = orig.clone();
        let s = LightNorm::Mean.normalize(&mut g);
        assert!(s[0] == s[1] && s[1] == s[2] && s[0] > 0.0);
        assert!((g.rgb[0][1] as f64 * s[1] - orig.rgb[0][1] as f64).abs() < 1e-5);
        // Black maps are left alone.
        let mut z = SphericalMap::zeros(4);
        assert_eq!(LightNorm::PerChannel.normalize(&mut z), [0.0; 3]);
        assert_eq!(LightNorm::parse("per-channel"), Some(LightNorm::PerChannel));
        assert_eq!(
            LightNorm::parse(LightNorm::Mean.as_str()),
            Some(LightNorm::Mean)
        );
        assert_eq!(LightNorm::parse("grey"), None);
    }
}

#[cfg(test)]
mod light_feature_spec_tests {
    use super::{MlpWeights, NetSpec};

    /// A head without light features, widened: the feature columns are zero
    /// and the others unchanged, so the first layer computes W·[z, f, t] =
    /// W_old·[z, t] for any features f; a head cannot narrow or change degree.
    #[test]
    fn widening_a_head_keeps_its_outputs() {
        let spec = NetSpec::default();
        let (from, to) = (spec.dpi.with_light_sh(0), spec.dpi.with_light_sh(2));
        assert_eq!(to.inputs[0], from.inputs[0] + 24);
        assert_eq!(to.light_latent_width(), spec.latent);
        let w = MlpWeights::random(&from, 5);
        let wide = w.with_light_features(&from, &to).unwrap();
        wide.check(&to).unwrap();
        let (k0, k1) = (from.input_width(), to.input_width());
        let l = spec.latent;
        for (row, wrow) in w.layers[0].0.chunks(k0).zip(wide.layers[0].0.chunks(k1)) {
            assert_eq!(&wrow[..l], &row[..l]);
            assert!(wrow[l..l + 24].iter().all(|&v| v == 0.0));
            assert_eq!(&wrow[l + 24..], &row[l..]);
        }
        assert_eq!(w.layers[1..].len(), wide.layers[1..].len());
        assert!(wide.with_light_features(&to, &from).is_err());
        assert!(
            wide.with_light_features(&to, &spec.dpi.with_light_sh(3))
                .is_err()
        );
    }
}
