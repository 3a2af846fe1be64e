use crate::error::{Error, Result};
use crate::kernels::dense::{Activation, DenseShape};

/// An MLP: inputs (concatenated segments, e.g. [light latent, transport
/// latent] for DPI), hidden layers, output.
#[derive(Clone, Debug, PartialEq)]
pub struct MlpSpec {
    pub name: &'static str,
    /// Widths of the concatenated input segments; segment 0 is the one the
    /// first-layer split precomputes once per frame (the light latent).
    pub inputs: Vec<usize>,
    pub hidden: Vec<usize>,
    pub output: usize,
    pub hidden_act: Activation,
    pub output_act: Activation,
}

impl MlpSpec {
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

/// The networks of nbf (DESIGN.md §3). Latents are 3×8×8 = 192 floats.
#[derive(Clone, Debug, PartialEq)]
pub struct NetSpec {
    pub latent: usize,
    pub dpi: MlpSpec,
    pub tpi: MlpSpec,
    pub rotation: MlpSpec,
}

impl Default for NetSpec {
    fn default() -> NetSpec {
        let latent = 3 * 8 * 8;
        let leaky = Activation::LeakyRelu(0.01);
        NetSpec {
            latent,
            dpi: MlpSpec {
                name: "dpi",
                inputs: vec![latent, latent],
                hidden: vec![256, 256, 256],
                output: 3,
                hidden_act: leaky,
                output_act: Activation::None,
            },
            tpi: MlpSpec {
                name: "tpi",
                inputs: vec![latent, latent, latent],
                hidden: vec![256, 256, 256],
                output: 3,
                hidden_act: leaky,
                output_act: Activation::None,
            },
            rotation: MlpSpec {
                name: "rotation",
                inputs: vec![latent, 6],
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
    pub layers: Vec<(Vec<f32>, Vec<f32>)>,
}

impl MlpWeights {
    /// Seeded He-uniform weights (U(±sqrt(6/k))) and small biases: the scale
    /// of a freshly initialised network, for tests until trained weights exist.
    pub fn random(spec: &MlpSpec, seed: u64) -> MlpWeights {
        let mut s = seed ^ 0x9E37_79B9_7F4A_7C15;
        let mut next = move || {
            s = s.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = s;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0
        };
        let layers = spec
            .layers()
            .iter()
            .map(|l| {
                let a = (6.0 / l.k as f32).sqrt();
                let w = (0..l.m * l.k).map(|_| next() * a).collect();
                let b = (0..l.m).map(|_| next() * 0.05).collect();
                (w, b)
            })
            .collect();
        MlpWeights { layers }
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
            layers: self
                .layers
                .iter()
                .map(|(w, b)| {
                    (
                        w.iter().map(|&v| f(v)).collect(),
                        b.iter().map(|&v| f(v)).collect(),
                    )
                })
                .collect(),
        }
    }
}
