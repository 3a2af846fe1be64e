//! candle versions of the MLP and the convolutional encoder/decoder, built
//! from the same specs as the kernels.
//!
//! Layouts match the kernels': MLP weights m × k (PyTorch `Linear`); conv
//! weights `[cout][cin][k][k]`, transposed conv `[cin][cout][k][k]` (PyTorch);
//! maps NHWC (channels last) at the interface, latents in (y, x, c) order.
//! Octahedral wrap padding is folded into the convolutions' patch gather,
//! through the same `wrap_texel` the kernels use.

use candle_core::{Device, Result, Tensor, Var};

use nbf::kernels::conv::{Padding, wrap_texel};
use nbf::kernels::dense::Activation;
use nbf::nn::{ConvNetSpec, ConvWeights, MlpSpec, MlpWeights};

fn activate(x: &Tensor, a: Activation) -> Result<Tensor> {
    match a {
        Activation::None => Ok(x.clone()),
        Activation::Relu => x.relu(),
        Activation::LeakyRelu(s) if s > 0.0 => x.contiguous()?.apply_op1(Leaky(s)),
        Activation::LeakyRelu(s) => candle_nn::ops::leaky_relu(x, s as f64),
    }
}

fn var(data: &[f32], shape: &[usize], dev: &Device) -> Result<Var> {
    Var::from_tensor(&Tensor::from_slice(data, shape, dev)?)
}

/// An MLP (`MlpSpec`) with trainable parameters (a clone shares them).
#[derive(Clone)]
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

    /// The forward pass with the first layer split as the kernels split it:
    /// the first input segment (the light latent) comes as a few distinct
    /// rows `first` (u × `inputs[0]`) that `pick` (n row indices into them)
    /// selects, the other segments as `rest` (n × the remaining width).
    /// W_L·z_L is computed once per distinct row instead of once per
    /// sample — the same values as [`TrainMlp::forward`] on the
    /// concatenation, a fifth less work for DPI when u ≪ n.
    pub fn forward_split(&self, first: &Tensor, pick: &Tensor, rest: &Tensor) -> Result<Tensor> {
        let shapes = self.spec.layers();
        let k0 = self.spec.inputs[0];
        let (w0, b0) = &self.layers[0];
        let w = w0.as_tensor();
        let wl = w.narrow(1, 0, k0)?;
        let wr = w.narrow(1, k0, w.dim(1)? - k0)?;
        let light = first.matmul(&wl.t()?)?.index_select(pick, 0)?;
        let mut v = (rest.matmul(&wr.t()?)? + light)?.broadcast_add(b0.as_tensor())?;
        v = activate(&v, shapes[0].act)?;
        for (s, (w, b)) in shapes.iter().zip(&self.layers).skip(1) {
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
///
/// Every layer is a gather and a matrix product, channels last throughout
/// (stock candle's conv backward is far slower on the CPU): a
/// convolution gathers each output's K×K patch (the octahedral wrap or the
/// zero padding folded into the gather index; a zero row appended for zero
/// padding) and multiplies by W as a (K²·Cin) × Cout matrix; a transposed
/// convolution splits its outputs into the S² classes of equal tap sets
/// ((K/S)² taps each), gathers and multiplies per class with that class's
/// sub-kernel, then permutes the outputs back to raster order. The gathers'
/// backward is candle's scatter-add.
#[derive(Clone)]
pub struct TrainConvNet {
    pub spec: ConvNetSpec,
    pub layers: Vec<(Var, Var)>,
    plans: Vec<LayerPlan>,
}

#[derive(Clone)]
enum LayerPlan {
    /// Gather index (Ho·Wo·K²) into the input's H·W texels (H·W = the zero row).
    Conv { gather: Gather, out: usize },
    /// Per class: gather index (|class|·T, H·W = the zero row) and the ky,
    /// kx of its taps; then the permutation to raster order.
    Transposed {
        classes: Vec<(Gather, Tensor, Tensor)>,
        to_raster: Gather,
        out: usize,
    },
}

fn u32s(v: Vec<u32>, dev: &Device) -> Result<Tensor> {
    let n = v.len();
    Tensor::from_vec(v, n, dev)
}

fn plan(l: &nbf::kernels::conv::ConvShape, h: usize, dev: &Device) -> Result<LayerPlan> {
    let (k, s, p) = (l.kernel as i64, l.stride as i64, l.pad as i64);
    let hi = h as i64;
    let zero = (h * h) as u32;
    if !l.transposed {
        let out = l.out_size(h, h).map_or(0, |o| o.0);
        let mut g = Vec::with_capacity(out * out * (k * k) as usize);
        for oy in 0..out as i64 {
            for ox in 0..out as i64 {
                for ky in 0..k {
                    for kx in 0..k {
                        let (iy, ix) = (oy * s - p + ky, ox * s - p + kx);
                        let inside = iy >= 0 && ix >= 0 && iy < hi && ix < hi;
                        g.push(match l.padding {
                            Padding::Wrap => {
                                let (wy, wx) = wrap_texel(iy, ix, hi);
                                (wy * hi + wx) as u32
                            }
                            Padding::Zero if inside => (iy * hi + ix) as u32,
                            Padding::Zero => zero,
                        });
                    }
                }
            }
        }
        return Ok(LayerPlan::Conv {
            gather: Gather {
                index: std::sync::Arc::new(g),
                rows: h * h,
            },
            out,
        });
    }
    let out = ((h as i64 - 1) * s - 2 * p + k) as usize;
    let mut classes = Vec::new();
    let mut order: Vec<u32> = Vec::new(); // raster index of each row of the concatenation
    for a in 0..s {
        for b in 0..s {
            let kys: Vec<i64> = (0..k).filter(|ky| ky % s == a).collect();
            let kxs: Vec<i64> = (0..k).filter(|kx| kx % s == b).collect();
            let mut g = Vec::new();
            for oy in 0..out as i64 {
                if (oy + p).rem_euclid(s) != a {
                    continue;
                }
                for ox in 0..out as i64 {
                    if (ox + p).rem_euclid(s) != b {
                        continue;
                    }
                    order.push((oy * out as i64 + ox) as u32);
                    for &ky in &kys {
                        for &kx in &kxs {
                            let (ny, nx) = (oy + p - ky, ox + p - kx);
                            let (iy, ix) = (ny.div_euclid(s), nx.div_euclid(s));
                            let ok = ny.rem_euclid(s) == 0
                                && nx.rem_euclid(s) == 0
                                && iy >= 0
                                && ix >= 0
                                && iy < hi
                                && ix < hi;
                            g.push(if ok { (iy * hi + ix) as u32 } else { zero });
                        }
                    }
                }
            }
            classes.push((
                Gather {
                    index: std::sync::Arc::new(g),
                    rows: h * h,
                },
                u32s(kys.iter().map(|&v| v as u32).collect(), dev)?,
                u32s(kxs.iter().map(|&v| v as u32).collect(), dev)?,
            ));
        }
    }
    let mut to_raster = vec![0u32; order.len()];
    for (row, &r) in order.iter().enumerate() {
        to_raster[r as usize] = row as u32;
    }
    Ok(LayerPlan::Transposed {
        classes,
        to_raster: Gather {
            index: std::sync::Arc::new(to_raster),
            rows: out * out,
        },
        out,
    })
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
        let mut plans = Vec::new();
        for (i, (l, (wl, bl))) in spec.layers.iter().zip(&w.layers).enumerate() {
            let shape = if l.transposed {
                [l.cin, l.cout, l.kernel, l.kernel]
            } else {
                [l.cout, l.cin, l.kernel, l.kernel]
            };
            layers.push((var(wl, &shape, dev)?, var(bl, &[l.cout], dev)?));
            plans.push(plan(l, sizes[i], dev)?);
        }
        Ok(TrainConvNet {
            spec: spec.clone(),
            layers,
            plans,
        })
    }

    /// Maps as (B, H·W, C) rows, channels last, through every layer (μ-law
    /// applied to the first layer's input where the spec says so).
    pub fn forward_rows(&self, x: &Tensor) -> Result<Tensor> {
        let mut v = x.clone();
        for ((l, (w, b)), plan) in self.spec.layers.iter().zip(&self.layers).zip(&self.plans) {
            if let Some(mu) = l.mu_law {
                v = (((v.relu()? * mu as f64)? + 1.0)?.log()? / (1.0 + mu as f64).ln())?;
            }
            let bs = v.dim(0)?;
            let v0 = v.contiguous()?;
            v = match plan {
                LayerPlan::Conv { gather, out } => {
                    let k2 = l.kernel * l.kernel;
                    let patches = v0
                        .apply_op1(gather.clone())?
                        .reshape((bs * out * out, k2 * l.cin))?;
                    // W [co][ci][ky][kx] as a (ky, kx, ci) x co matrix.
                    let wm = w
                        .as_tensor()
                        .permute((2, 3, 1, 0))?
                        .reshape((k2 * l.cin, l.cout))?;
                    patches.matmul(&wm)?.reshape((bs, out * out, l.cout))?
                }
                LayerPlan::Transposed {
                    classes, to_raster, ..
                } => {
                    let mut parts = Vec::new();
                    for (gather, kys, kxs) in classes {
                        let t = kys.dim(0)? * kxs.dim(0)?;
                        let rows = gather.index.len() / t;
                        let patches = v0
                            .apply_op1(gather.clone())?
                            .reshape((bs * rows, t * l.cin))?;
                        // W [ci][co][ky][kx], this class's taps, as a (ky, kx, ci) x co matrix.
                        let wc = w
                            .as_tensor()
                            .index_select(kys, 2)?
                            .index_select(kxs, 3)?
                            .permute((2, 3, 0, 1))?
                            .reshape((t * l.cin, l.cout))?;
                        parts.push(patches.matmul(&wc)?.reshape((bs, rows, l.cout))?);
                    }
                    Tensor::cat(&parts, 1)?.apply_op1(to_raster.clone())?
                }
            };
            v = v.broadcast_add(&b.as_tensor().reshape((1, 1, l.cout))?)?;
            v = activate(&v, l.act)?;
        }
        Ok(v)
    }

    /// Encoder: maps B × H × W × C (NHWC) → latents B × (Ho·Wo·Cout) in (y, x, c) order.
    pub fn encode(&self, maps_nhwc: &Tensor) -> Result<Tensor> {
        let (b, h, w, c) = maps_nhwc.dims4()?;
        self.forward_rows(&maps_nhwc.reshape((b, h * w, c))?)?
            .flatten_from(1)
    }

    /// Decoder: latents B × (H·W·C) in (y, x, c) order → maps B × Ho × Wo × Cout (NHWC).
    pub fn decode(&self, latents: &Tensor) -> Result<Tensor> {
        let s = self.spec.map_size;
        let c = self.spec.layers[0].cin;
        let b = latents.dim(0)?;
        let y = self.forward_rows(&latents.reshape((b, s * s, c))?)?;
        let out = match self.plans.last() {
            Some(LayerPlan::Conv { out, .. }) | Some(LayerPlan::Transposed { out, .. }) => *out,
            None => s,
        };
        let cout = self.spec.layers.last().map_or(c, |l| l.cout);
        y.reshape((b, out, out, cout))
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

/// The relative L1 with one scale per sample shared by its channels:
/// |x − y| / (mean_c |y| + 0.01). Against [`relative_l1`], a channel's own
/// target no longer weighs its error: minimising Σ|x − y|/|y| under
/// uncertainty pulls predictions low (a median weighted by 1/y), and the
/// per-channel loss did so most on the channels the latents hold least
/// (held-out DPI: Σ prediction / Σ target R 0.86, G 0.98, B 0.80).
pub fn shared_relative_l1(x: &Tensor, y: &Tensor) -> Result<Tensor> {
    let scale = (y.abs()?.mean_keepdim(1)? + 0.01)?;
    (x - y)?.abs()?.broadcast_div(&scale)?.mean_all()
}

/// The second stage's head loss.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum HeadLoss {
    /// [`relative_l1`], per channel (the joint stage's, and the default).
    #[default]
    Relative,
    /// [`shared_relative_l1`], one scale per sample.
    Shared,
}

impl HeadLoss {
    pub fn of(self, x: &Tensor, y: &Tensor) -> Result<Tensor> {
        match self {
            HeadLoss::Relative => relative_l1(x, y),
            HeadLoss::Shared => shared_relative_l1(x, y),
        }
    }
    pub fn parse(s: &str) -> Option<HeadLoss> {
        match s {
            "relative" => Some(HeadLoss::Relative),
            "shared" => Some(HeadLoss::Shared),
            _ => None,
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            HeadLoss::Relative => "relative",
            HeadLoss::Shared => "shared",
        }
    }
}

/// Mean absolute error.
pub fn l1(x: &Tensor, y: &Tensor) -> Result<Tensor> {
    (x - y)?.abs()?.mean_all()
}

/// The contiguous f32 slice of a CPU storage, or an error naming the op.
fn f32_slice<'a>(
    op: &str,
    s: &'a candle_core::CpuStorage,
    l: &candle_core::Layout,
) -> Result<&'a [f32]> {
    match (s, l.contiguous_offsets()) {
        (candle_core::CpuStorage::F32(v), Some((a, b))) => Ok(&v[a..b]),
        _ => candle_core::bail!("{op}: needs a contiguous f32 tensor"),
    }
}

/// LeakyReLU as one op with a cheap backward (the gradient is 1 or the slope
/// by the sign of the output): candle's max/min formulation costs ~300 ms of
/// backward per 16-map step of the encoder and decoder.
struct Leaky(f32);

impl candle_core::CustomOp1 for Leaky {
    fn name(&self) -> &'static str {
        "nbf-leaky-relu"
    }
    fn cpu_fwd(
        &self,
        s: &candle_core::CpuStorage,
        l: &candle_core::Layout,
    ) -> Result<(candle_core::CpuStorage, candle_core::Shape)> {
        let x = f32_slice(self.name(), s, l)?;
        let a = self.0;
        let y: Vec<f32> = x
            .iter()
            .map(|&v| if v >= 0.0 { v } else { a * v })
            .collect();
        Ok((candle_core::CpuStorage::F32(y), l.shape().clone()))
    }
    fn bwd(&self, _arg: &Tensor, res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(res.contiguous()?.apply_op2_no_bwd(
            &grad.contiguous()?,
            &LeakyGrad(self.0),
        )?))
    }
}

/// d leaky / dx from the output's sign (slope > 0 keeps the sign), times the incoming gradient.
struct LeakyGrad(f32);

impl candle_core::CustomOp2 for LeakyGrad {
    fn name(&self) -> &'static str {
        "nbf-leaky-relu-grad"
    }
    fn cpu_fwd(
        &self,
        s1: &candle_core::CpuStorage,
        l1: &candle_core::Layout,
        s2: &candle_core::CpuStorage,
        l2: &candle_core::Layout,
    ) -> Result<(candle_core::CpuStorage, candle_core::Shape)> {
        let (y, g) = (
            f32_slice(self.name(), s1, l1)?,
            f32_slice(self.name(), s2, l2)?,
        );
        let a = self.0;
        let out: Vec<f32> = y
            .iter()
            .zip(g)
            .map(|(&y, &g)| if y >= 0.0 { g } else { a * g })
            .collect();
        Ok((candle_core::CpuStorage::F32(out), l1.shape().clone()))
    }
}

/// Row gather of a (B, R, C) tensor: out[b][i] = in[b][index[i]], index R
/// giving a zero row (zero padding without concatenating one). Its backward
/// is [`Scatter`], a tight scatter-add (candle's index_add is far slower).
#[derive(Clone)]
struct Gather {
    index: std::sync::Arc<Vec<u32>>,
    rows: usize,
}

impl candle_core::CustomOp1 for Gather {
    fn name(&self) -> &'static str {
        "nbf-gather-rows"
    }
    fn cpu_fwd(
        &self,
        s: &candle_core::CpuStorage,
        l: &candle_core::Layout,
    ) -> Result<(candle_core::CpuStorage, candle_core::Shape)> {
        let x = f32_slice(self.name(), s, l)?;
        let (b, r, c) = l.shape().dims3()?;
        if r != self.rows {
            candle_core::bail!("{}: {r} rows, the index is for {}", self.name(), self.rows);
        }
        let n = self.index.len();
        let mut y = vec![0f32; b * n * c];
        for bi in 0..b {
            let src = &x[bi * r * c..(bi + 1) * r * c];
            let dst = &mut y[bi * n * c..(bi + 1) * n * c];
            for (i, &k) in self.index.iter().enumerate() {
                let k = k as usize;
                if k < r {
                    dst[i * c..(i + 1) * c].copy_from_slice(&src[k * c..(k + 1) * c]);
                }
            }
        }
        Ok((candle_core::CpuStorage::F32(y), (b, n, c).into()))
    }
    fn bwd(&self, _arg: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(grad.contiguous()?.apply_op1(Scatter(self.clone()))?))
    }
}

/// The adjoint of [`Gather`]: out[b][index[i]] += in[b][i].
struct Scatter(Gather);

impl candle_core::CustomOp1 for Scatter {
    fn name(&self) -> &'static str {
        "nbf-scatter-rows"
    }
    fn cpu_fwd(
        &self,
        s: &candle_core::CpuStorage,
        l: &candle_core::Layout,
    ) -> Result<(candle_core::CpuStorage, candle_core::Shape)> {
        let g = f32_slice(self.name(), s, l)?;
        let (b, n, c) = l.shape().dims3()?;
        let r = self.0.rows;
        if n != self.0.index.len() {
            candle_core::bail!(
                "{}: {n} rows, the index has {}",
                self.name(),
                self.0.index.len()
            );
        }
        let mut y = vec![0f32; b * r * c];
        for bi in 0..b {
            let src = &g[bi * n * c..(bi + 1) * n * c];
            let dst = &mut y[bi * r * c..(bi + 1) * r * c];
            for (i, &k) in self.0.index.iter().enumerate() {
                let k = k as usize;
                if k < r {
                    for (d, s) in dst[k * c..(k + 1) * c]
                        .iter_mut()
                        .zip(&src[i * c..(i + 1) * c])
                    {
                        *d += s;
                    }
                }
            }
        }
        Ok((candle_core::CpuStorage::F32(y), (b, r, c).into()))
    }
    fn bwd(&self, _arg: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(grad.contiguous()?.apply_op1(self.0.clone())?))
    }
}
