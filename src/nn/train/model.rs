//! candle versions of the MLP and the convolutional encoder/decoder, built
//! from the same specs as the kernels.
//!
//! Layouts match the kernels': MLP weights m × k (PyTorch `Linear`); conv
//! weights [cout][cin][k][k], transposed conv [cin][cout][k][k] (PyTorch);
//! maps NHWC (channels last) at the interface, latents in (y, x, c) order.
//! Octahedral wrap padding is an `index_select` of the flattened texels
//! through the same `wrap_texel` the kernels use (its backward is the
//! matching scatter-add).

use candle_core::{Device, Result, Tensor, Var};

use crate::kernels::conv::{Padding, wrap_texel};
use crate::kernels::dense::Activation;
use crate::nn::{ConvNetSpec, ConvWeights, MlpSpec, MlpWeights};

fn activate(x: &Tensor, a: Activation) -> Result<Tensor> {
    match a {
        Activation::None => Ok(x.clone()),
        Activation::Relu => x.relu(),
        Activation::LeakyRelu(s) => candle_nn::ops::leaky_relu(x, s as f64),
    }
}

fn var(data: &[f32], shape: &[usize], dev: &Device) -> Result<Var> {
    Var::from_tensor(&Tensor::from_slice(data, shape, dev)?)
}

/// An MLP (`MlpSpec`) with trainable parameters.
pub struct TrainMlp {
    pub spec: MlpSpec,
    /// Per layer (w: m × k, b: m).
    pub layers: Vec<(Var, Var)>,
}

impl TrainMlp {
    pub fn from_weights(spec: &MlpSpec, w: &MlpWeights, dev: &Device) -> Result<TrainMlp> {
        let shapes = spec.layers();
        if shapes.len() != w.layers.len() {
            candle_core::bail!(
                "{}: {} weight layers for {} layers",
                spec.name,
                w.layers.len(),
                shapes.len()
            );
        }
        let layers = shapes
            .iter()
            .zip(&w.layers)
            .map(|(s, (wl, bl))| Ok((var(wl, &[s.m, s.k], dev)?, var(bl, &[s.m], dev)?)))
            .collect::<Result<Vec<_>>>()?;
        Ok(TrainMlp {
            spec: spec.clone(),
            layers,
        })
    }

    /// `x`: n × input_width → n × output.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let shapes = self.spec.layers();
        let mut v = x.clone();
        for (s, (w, b)) in shapes.iter().zip(&self.layers) {
            v = v
                .matmul(&w.as_tensor().t()?)?
                .broadcast_add(b.as_tensor())?;
            v = activate(&v, s.act)?;
        }
        Ok(v)
    }

    pub fn vars(&self) -> Vec<Var> {
        self.layers
            .iter()
            .flat_map(|(w, b)| [w.clone(), b.clone()])
            .collect()
    }

    pub fn export(&self) -> Result<MlpWeights> {
        Ok(MlpWeights {
            layers: self
                .layers
                .iter()
                .map(|(w, b)| {
                    Ok((
                        w.as_tensor().flatten_all()?.to_vec1()?,
                        b.as_tensor().to_vec1()?,
                    ))
                })
                .collect::<Result<Vec<_>>>()?,
        })
    }
}

/// A convolutional network (`ConvNetSpec`: the encoder or the decoder) with
/// trainable parameters.
pub struct TrainConvNet {
    pub spec: ConvNetSpec,
    pub layers: Vec<(Var, Var)>,
    /// Per layer with wrap padding: the gather index of the padded texels.
    wrap: Vec<Option<Tensor>>,
}

/// Index of every texel of the map padded by `p` on each side, into the
/// flattened n × n map, by the octahedral wrap.
fn wrap_index(n: usize, p: usize, dev: &Device) -> Result<Tensor> {
    let m = n + 2 * p;
    let mut idx = Vec::with_capacity(m * m);
    for y in 0..m as i64 {
        for x in 0..m as i64 {
            let (wy, wx) = wrap_texel(y - p as i64, x - p as i64, n as i64);
            idx.push((wy * n as i64 + wx) as u32);
        }
    }
    Tensor::from_vec(idx, m * m, dev)
}

impl TrainConvNet {
    pub fn from_weights(spec: &ConvNetSpec, w: &ConvWeights, dev: &Device) -> Result<TrainConvNet> {
        if spec.layers.len() != w.layers.len() {
            candle_core::bail!(
                "{}: {} weight layers for {} layers",
                spec.name,
                w.layers.len(),
                spec.layers.len()
            );
        }
        let sizes = spec.sizes();
        let mut layers = Vec::new();
        let mut wrap = Vec::new();
        for (i, (l, (wl, bl))) in spec.layers.iter().zip(&w.layers).enumerate() {
            let shape = if l.transposed {
                [l.cin, l.cout, l.kernel, l.kernel]
            } else {
                [l.cout, l.cin, l.kernel, l.kernel]
            };
            layers.push((var(wl, &shape, dev)?, var(bl, &[l.cout], dev)?));
            wrap.push(match l.padding {
                Padding::Wrap if !l.transposed && l.pad > 0 => {
                    Some(wrap_index(sizes[i], l.pad, dev)?)
                }
                _ => None,
            });
        }
        Ok(TrainConvNet {
            spec: spec.clone(),
            layers,
            wrap,
        })
    }

    /// NCHW maps through every layer (μ-law applied to the first layer's
    /// input where the spec says so).
    pub fn forward_nchw(&self, x: &Tensor) -> Result<Tensor> {
        let mut v = x.clone();
        for ((l, (w, b)), wrap) in self.spec.layers.iter().zip(&self.layers).zip(&self.wrap) {
            if let Some(mu) = l.mu_law {
                v = (((v.relu()? * mu as f64)? + 1.0)?.log()? / (1.0 + mu as f64).ln())?;
            }
            v = if l.transposed {
                v.conv_transpose2d(w.as_tensor(), l.pad, 0, l.stride, 1)?
            } else if let Some(idx) = wrap {
                let (bs, c, h, wd) = v.dims4()?;
                let m = h + 2 * l.pad;
                let padded = v.reshape((bs, c, h * wd))?.index_select(idx, 2)?.reshape((
                    bs,
                    c,
                    m,
                    wd + 2 * l.pad,
                ))?;
                padded.conv2d(w.as_tensor(), 0, l.stride, 1, 1)?
            } else {
                v.conv2d(w.as_tensor(), l.pad, l.stride, 1, 1)?
            };
            v = v.broadcast_add(&b.as_tensor().reshape((1, l.cout, 1, 1))?)?;
            v = activate(&v, l.act)?;
        }
        Ok(v)
    }

    /// Encoder: maps B × H × W × C (NHWC) → latents B × (Ho·Wo·Cout) in (y, x, c) order.
    pub fn encode(&self, maps_nhwc: &Tensor) -> Result<Tensor> {
        let y = self.forward_nchw(&maps_nhwc.permute((0, 3, 1, 2))?.contiguous()?)?;
        y.permute((0, 2, 3, 1))?.contiguous()?.flatten_from(1)
    }

    /// Decoder: latents B × (H·W·C) in (y, x, c) order → maps B × Ho × Wo × Cout (NHWC).
    pub fn decode(&self, latents: &Tensor) -> Result<Tensor> {
        let s = self.spec.map_size;
        let c = self.spec.layers[0].cin;
        let b = latents.dim(0)?;
        let x = latents
            .reshape((b, s, s, c))?
            .permute((0, 3, 1, 2))?
            .contiguous()?;
        self.forward_nchw(&x)?.permute((0, 2, 3, 1))?.contiguous()
    }

    pub fn vars(&self) -> Vec<Var> {
        self.layers
            .iter()
            .flat_map(|(w, b)| [w.clone(), b.clone()])
            .collect()
    }

    pub fn export(&self) -> Result<ConvWeights> {
        Ok(ConvWeights {
            layers: self
                .layers
                .iter()
                .map(|(w, b)| {
                    Ok((
                        w.as_tensor().flatten_all()?.to_vec1()?,
                        b.as_tensor().to_vec1()?,
                    ))
                })
                .collect::<Result<Vec<_>>>()?,
        })
    }
}

/// Mean over the batch of |x − y| / (|y| + 0.01): the paper's DPI/TPI loss.
pub fn relative_l1(x: &Tensor, y: &Tensor) -> Result<Tensor> {
    ((x - y)?.abs()? / (y.abs()? + 0.01)?)?.mean_all()
}

/// Mean absolute error.
pub fn l1(x: &Tensor, y: &Tensor) -> Result<Tensor> {
    (x - y)?.abs()?.mean_all()
}
