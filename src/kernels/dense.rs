//! Dense layer `y = act(W x + b)` over a batch of rows: the launcher for
//! `glsl/dense.comp` and its scalar reference.
//!
//! Weights are given in PyTorch's `nn.Linear` layout, `W[m][k]` (out × in),
//! and packed on upload into the kernel's layout: k-major `W^T[k][MP]` with
//! MP = M rounded up to [`OUTPUTS_PER_INVOCATION`], zero padded, in the
//! storage precision.

use std::sync::Arc;

use crate::error::{Error, Result};
use crate::kernels::{Precision, Rows, spv_variants};
use crate::vk::{Buffer, Context, KernelDesc, Pipeline, Recorder};

/// MT in dense.comp: outputs per invocation (and output block per workgroup column).
pub const OUTPUTS_PER_INVOCATION: usize = 16;
/// Rows per workgroup (local_size_x).
pub const ROWS_PER_WORKGROUP: u32 = 64;
const PUSH_SIZE: u32 = 28;

static VARIANTS: [(Precision, &str, &[u8]); 3] = spv_variants!("dense");

pub fn desc(p: Precision) -> KernelDesc {
    let (_, name, spv) = VARIANTS.iter().find(|v| v.0 == p).expect("every precision is built");
    KernelDesc {
        name,
        spv,
        bindings: 4,
        push_size: PUSH_SIZE,
    }
}

/// Activation after the affine map.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Activation {
    None,
    Relu,
    /// LeakyReLU with this negative slope.
    LeakyRelu(f32),
}

impl Activation {
    fn code(self) -> u32 {
        match self {
            Activation::None => 1,
            Activation::Relu => 2,
            Activation::LeakyRelu(_) => 3,
        }
    }
    fn slope(self) -> f32 {
        match self {
            Activation::LeakyRelu(s) => s,
            _ => 0.0,
        }
    }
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
    pub k: usize,
    pub m: usize,
    pub act: Activation,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Push {
    n: u32,
    k: u32,
    m: u32,
    xs: u32,
    ys: u32,
    act: u32,
    slope: f32,
}

/// A dense layer with its weights on the device.
pub struct Dense {
    pub shape: DenseShape,
    pub precision: Precision,
    pipeline: Arc<Pipeline>,
    weights: Buffer,
    bias: Buffer,
    specialized: bool,
}

impl Dense {
    /// Uploads `w` (m × k, row-major, PyTorch layout) and `b` (m) and creates
    /// the pipeline with K, M and the activation as specialization constants.
    pub fn new(ctx: &Context, shape: DenseShape, w: &[f32], b: &[f32], precision: Precision) -> Result<Dense> {
        Self::build(ctx, shape, w, b, precision, true)
    }

    /// As [`Dense::new`], but with shapes read from push constants (one
    /// pipeline for every shape; the spec-constant-0 fallback).
    pub fn new_unspecialized(
        ctx: &Context,
        shape: DenseShape,
        w: &[f32],
        b: &[f32],
        precision: Precision,
    ) -> Result<Dense> {
        Self::build(ctx, shape, w, b, precision, false)
    }

    fn build(
        ctx: &Context,
        shape: DenseShape,
        w: &[f32],
        b: &[f32],
        precision: Precision,
        specialized: bool,
    ) -> Result<Dense> {
        let d = desc(precision);
        let DenseShape { k, m, .. } = shape;
        if k == 0 || m == 0 {
            return Err(Error::arg(d.name, format!("empty layer k={k} m={m}")));
        }
        if w.len() != m * k || b.len() != m {
            return Err(Error::arg(
                d.name,
                format!("weights have {} values and bias {} for k={k} m={m}", w.len(), b.len()),
            ));
        }
        if let Some(i) = w.iter().chain(b).position(|v| !v.is_finite()) {
            return Err(Error::arg(d.name, format!("weight or bias value {i} is not finite")));
        }
        let mp = m.next_multiple_of(OUTPUTS_PER_INVOCATION);
        let mut wt = vec![0f32; k * mp];
        for mi in 0..m {
            for ki in 0..k {
                wt[ki * mp + mi] = w[mi * k + ki];
            }
        }
        let mut bp = vec![0f32; mp];
        bp[..m].copy_from_slice(b);
        let (weights, bias) = match precision {
            Precision::F32 => (ctx.buffer_from("dense.w", &wt)?, ctx.buffer_from("dense.b", &bp)?),
            _ => {
                let h = |v: &[f32]| v.iter().map(|&x| half::f16::from_f32(x)).collect::<Vec<_>>();
                (ctx.buffer_from("dense.w", &h(&wt))?, ctx.buffer_from("dense.b", &h(&bp))?)
            }
        };
        let spec = if specialized {
            vec![
                (0, ROWS_PER_WORKGROUP),
                (1, k as u32),
                (2, m as u32),
                (3, shape.act.code()),
            ]
        } else {
            vec![(0, ROWS_PER_WORKGROUP)]
        };
        let pipeline = ctx.pipeline(&d, &spec)?;
        Ok(Dense {
            shape,
            precision,
            pipeline,
            weights,
            bias,
            specialized,
        })
    }

    /// Whether K, M and the activation are specialization constants.
    pub fn is_specialized(&self) -> bool {
        self.specialized
    }

    /// Records `y = act(W x + b)` for every row of `x` into `rec` (see the
    /// synchronization contract in [`crate::vk::Recorder`]). Rows beyond
    /// maxStorageBufferRange or maxComputeWorkGroupCount are split into
    /// several independent dispatches.
    pub fn record(&self, rec: &mut Recorder<'_>, x: &Rows, y: &Rows) -> Result<()> {
        let name = self.pipeline.name();
        let DenseShape { k, m, act } = self.shape;
        if x.cols != k || y.cols != m || x.n != y.n {
            return Err(Error::arg(
                name,
                format!(
                    "x is {}x{}, y is {}x{}, the layer maps {k} -> {m}",
                    x.n, x.cols, y.n, y.cols
                ),
            ));
        }
        if x.precision != self.precision || y.precision != self.precision {
            return Err(Error::arg(
                name,
                format!(
                    "x is {:?}, y is {:?}, the layer is {:?}",
                    x.precision, y.precision, self.precision
                ),
            ));
        }
        if x.n == 0 {
            return Ok(());
        }
        let lim = *rec.context().limits();
        let chunk = chunk_rows(&[x.row_bytes(), y.row_bytes()], &lim, x.n)?;
        let groups_y = (m.next_multiple_of(OUTPUTS_PER_INVOCATION) / OUTPUTS_PER_INVOCATION) as u32;
        let mut r0 = 0;
        while r0 < x.n {
            let n = chunk.min(x.n - r0);
            let push = Push {
                n: n as u32,
                k: k as u32,
                m: m as u32,
                xs: x.stride as u32,
                ys: y.stride as u32,
                act: act.code(),
                slope: act.slope(),
            };
            let bufs = [
                x.buffer.range(r0 as u64 * x.row_bytes(), n as u64 * x.row_bytes())?,
                y.buffer.range(r0 as u64 * y.row_bytes(), n as u64 * y.row_bytes())?,
                self.weights.whole(),
                self.bias.whole(),
            ];
            let groups_x = (n as u32).div_ceil(ROWS_PER_WORKGROUP);
            rec.dispatch(&self.pipeline, name, &bufs, bytemuck::bytes_of(&push), [groups_x, groups_y, 1])?;
            r0 += n;
        }
        Ok(())
    }

    /// Standalone: record, submit, wait; returns the GPU profile.
    pub fn run(&self, ctx: &Context, x: &Rows, y: &Rows) -> Result<crate::vk::Profile> {
        ctx.run(|rec| self.record(rec, x, y))
    }
}

/// The most rows per dispatch such that every per-row buffer's range fits
/// maxStorageBufferRange and every offset stays aligned.
pub(crate) fn chunk_rows(row_bytes: &[u64], lim: &crate::vk::Limits, n: usize) -> Result<usize> {
    let mut rows = n as u64;
    let mut align_rows = 1u64;
    for &rb in row_bytes {
        let fit = lim.max_storage_buffer_range / rb;
        if fit == 0 {
            return Err(Error::Limit {
                what: format!("one row of {rb} bytes"),
                limit_name: "maxStorageBufferRange",
                limit: lim.max_storage_buffer_range,
            });
        }
        rows = rows.min(fit);
        let a = lim.min_storage_buffer_offset_alignment.max(1);
        align_rows = lcm(align_rows, a / gcd(rb, a));
    }
    if rows < n as u64 {
        rows = (rows / align_rows) * align_rows;
        if rows == 0 {
            return Err(Error::Limit {
                what: format!("an aligned chunk of {align_rows} rows"),
                limit_name: "maxStorageBufferRange",
                limit: lim.max_storage_buffer_range,
            });
        }
    }
    Ok(rows as usize)
}

fn gcd(a: u64, b: u64) -> u64 {
    if b == 0 { a } else { gcd(b, a % b) }
}
fn lcm(a: u64, b: u64) -> u64 {
    a / gcd(a, b) * b
}

/// Scalar reference: `y[r][i] = act(Σ_k w[i][k] x[r][k] + b[i])`, accumulated
/// in f64 in index order (independent of the kernel's tiling), rounded to f32.
pub fn reference(x: &[f32], n: usize, shape: DenseShape, w: &[f32], b: &[f32]) -> Vec<f32> {
    let DenseShape { k, m, act } = shape;
    let mut y = vec![0f32; n * m];
    for r in 0..n {
        let xr = &x[r * k..(r + 1) * k];
        for i in 0..m {
            let wr = &w[i * k..(i + 1) * k];
            let s: f64 = xr.iter().zip(wr).map(|(&a, &c)| a as f64 * c as f64).sum::<f64>() + b[i] as f64;
            y[r * m + i] = act.apply(s as f32);
        }
    }
    y
}

/// Σ_k |w[i][k] x[r][k]| + |b[i]| per output: the scale of each output's
/// rounding error, from which the tests derive their tolerances.
pub fn abs_scale(x: &[f32], n: usize, shape: DenseShape, w: &[f32], b: &[f32]) -> Vec<f32> {
    let DenseShape { k, m, .. } = shape;
    let mut s = vec![0f32; n * m];
    for r in 0..n {
        for i in 0..m {
            let acc: f64 = (0..k).map(|j| (x[r * k + j] as f64 * w[i * k + j] as f64).abs()).sum::<f64>()
                + (b[i] as f64).abs();
            s[r * m + i] = acc as f32;
        }
    }
    s
}
