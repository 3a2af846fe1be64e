//! Dense layer `y = act(W x + b)` over a batch of rows: the launcher for
//! `glsl/dense.comp` and its scalar reference.
//!
//! Weights are given in PyTorch's `nn.Linear` layout, `W[m][k]` (out × in),
//! and packed on upload into the kernel's layout: k-major `W^T[k][MP]` with
//! MP = M rounded up to [`OUTPUTS_PER_INVOCATION`], zero padded, in the
//! storage precision.

use std::sync::Arc;

use crate::error::{Error, Result};
use crate::kernels::{
    Precision, Rows, SaturationCounter, buffer_in, check_finite, spv_variants, variant_desc,
};
pub use crate::nn::{Activation, DenseShape};
use crate::vk::{Binding, Buffer, Context, KernelDesc, Pipeline, Recorder};

/// MT in dense.comp: outputs per invocation, and the width of one weight block.
pub const OUTPUTS_PER_INVOCATION: usize = 16;
/// R in dense.comp: rows per invocation.
pub const ROWS_PER_INVOCATION: u32 = 8;
/// Invocations per workgroup (local_size_x).
pub const WORKGROUP_SIZE: u32 = 64;
const PUSH_SIZE: u32 = 36;

/// x, y, saturation counter, w, b.
const X_Y_W_B_TEXEL: &[Binding] = &[
    Binding::TexelRgba32Uint,
    Binding::Storage,
    Binding::Storage,
    Binding::TexelRgba32Uint,
    Binding::Storage,
];
const X_Y_W_B_SSBO: &[Binding] = &[
    Binding::TexelRgba32Uint,
    Binding::Storage,
    Binding::Storage,
    Binding::Storage,
    Binding::Storage,
];

static VARIANTS: [(Precision, &str, &[u8]); 3] = spv_variants!("dense");
static VARIANTS_WSSBO: [(Precision, &str, &[u8]); 3] = spv_variants!("dense", "_wssbo");

/// How a kernel reads its weights: as a texel buffer (the fast path on
/// lavapipe: a texel fetch is a plain gather, an SSBO load a per-lane loop),
/// or, where the weights exceed maxTexelBufferElements, a storage buffer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WeightBinding {
    /// A texel buffer.
    Texel,
    /// A storage buffer.
    Storage,
}

/// The kernel variant of precision `p` reading its weights through `wb`.
pub fn desc(p: Precision, wb: WeightBinding) -> KernelDesc {
    let (table, bindings) = match wb {
        WeightBinding::Texel => (&VARIANTS, X_Y_W_B_TEXEL),
        WeightBinding::Storage => (&VARIANTS_WSSBO, X_Y_W_B_SSBO),
    };
    variant_desc(table, p, bindings, PUSH_SIZE)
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
    block0: u32,
    wbs: u32,
}

/// A dense layer with its weights on the device.
///
/// Threads: `Send + Sync`; recording takes `&self` (tests/hygiene.rs).
pub struct Dense {
    /// The layer's shape.
    pub shape: DenseShape,
    /// Storage and arithmetic precision.
    pub precision: Precision,
    pipeline: Arc<Pipeline>,
    weights: Buffer,
    bias: Buffer,
    saturated: SaturationCounter,
    specialized: bool,
    weight_binding: WeightBinding,
    /// Words (16 bytes) per weight block, padded to the offset alignment.
    block_words: u64,
    blocks: usize,
    /// Output blocks one dispatch can bind.
    blocks_per_dispatch: usize,
}

impl Dense {
    /// Uploads `w` (m × k, row-major, PyTorch layout) and `b` (m) and creates
    /// the pipeline with K, M and the activation as specialization constants.
    pub fn new(
        ctx: &Context,
        shape: DenseShape,
        w: &[f32],
        b: &[f32],
        precision: Precision,
    ) -> Result<Dense> {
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
        let name = desc(precision, WeightBinding::Texel).name;
        let DenseShape { k, m, .. } = shape;
        if k == 0 || m == 0 {
            return Err(Error::arg(name, format!("empty layer k={k} m={m}")));
        }
        if w.len() != m * k || b.len() != m {
            return Err(Error::arg(
                name,
                format!(
                    "weights have {} values and bias {} for k={k} m={m}",
                    w.len(),
                    b.len()
                ),
            ));
        }
        check_finite(name, w, b)?;
        // Blocked, k-major layout (see dense.comp): block j = W^T[k][j*MT..j*MT+MT)
        // for k < K8, each block padded to the binding offset alignment.
        let lim = *ctx.limits();
        let mt = OUTPUTS_PER_INVOCATION;
        let k8 = k.next_multiple_of(8);
        let mp = m.next_multiple_of(mt);
        let blocks = mp / mt;
        let per_word = 16 / precision.storage_bytes();
        // Blocks are padded so that a binding may start at any block.
        let align_words = (lim
            .min_texel_buffer_offset_alignment
            .max(lim.min_storage_buffer_offset_alignment)
            / 16)
            .max(1);
        let block_words = ((k8 * mt / per_word) as u64).next_multiple_of(align_words);
        let texel_blocks = (lim.max_texel_buffer_elements / block_words) as usize;
        let (weight_binding, blocks_per_dispatch) = if texel_blocks >= 1 {
            (WeightBinding::Texel, texel_blocks)
        } else {
            let fit = (lim.max_storage_buffer_range / (block_words * 16)) as usize;
            if fit == 0 {
                return Err(Error::Limit {
                    what: format!("one weight block of K={k} x {mt} outputs"),
                    limit_name: "maxStorageBufferRange",
                    limit: lim.max_storage_buffer_range,
                });
            }
            (WeightBinding::Storage, fit)
        };
        let d = desc(precision, weight_binding);
        let elems_per_block = block_words as usize * per_word;
        let mut wt = vec![0f32; blocks * elems_per_block];
        for mi in 0..m {
            let (blk, col) = (mi / mt, mi % mt);
            for ki in 0..k {
                wt[blk * elems_per_block + ki * mt + col] = w[mi * k + ki];
            }
        }
        let mut bp = vec![0f32; mp];
        bp[..m].copy_from_slice(b);
        let weights = buffer_in(ctx, "dense.w", &wt, precision)?;
        let bias = buffer_in(ctx, "dense.b", &bp, precision)?;
        let spec = if specialized {
            vec![
                (0, WORKGROUP_SIZE),
                (1, k as u32),
                (2, m as u32),
                (3, shape.act.code()),
            ]
        } else {
            vec![(0, WORKGROUP_SIZE)]
        };
        let pipeline = ctx.pipeline(&d, &spec)?;
        Ok(Dense {
            shape,
            precision,
            pipeline,
            weights,
            bias,
            saturated: SaturationCounter::new(ctx)?,
            specialized,
            weight_binding,
            block_words,
            blocks,
            blocks_per_dispatch,
        })
    }

    /// Whether K, M and the activation are specialization constants.
    pub fn is_specialized(&self) -> bool {
        self.specialized
    }

    /// Whether the weights are bound as a texel or a storage buffer.
    pub fn weight_binding(&self) -> WeightBinding {
        self.weight_binding
    }

    /// The kernel variant's name (also its profile label).
    pub fn name(&self) -> &'static str {
        self.pipeline.name()
    }

    /// Records `y = act(W x + b)` for every row of `x` into `rec` (see the
    /// synchronization contract in [`crate::vk::Recorder`]). Rows beyond
    /// maxStorageBufferRange or maxComputeWorkGroupCount are split into
    /// several independent dispatches.
    pub fn record(&self, rec: &mut Recorder<'_>, x: &Rows, y: &Rows) -> Result<()> {
        let name = self.pipeline.name();
        let DenseShape { k, m, act } = self.shape;
        Rows::check_io(name, x, y, k, m, self.precision)?;
        if x.n == 0 {
            return Ok(());
        }
        let lim = *rec.context().limits();
        let chunk = Rows::texel_to_storage_chunk(&lim, x, y, usize::MAX)?;
        let rows_per_group = (WORKGROUP_SIZE * ROWS_PER_INVOCATION) as usize;
        let block_bytes = self.block_words * 16;
        let mut r0 = 0;
        while r0 < x.n {
            let n = chunk.min(x.n - r0);
            let xr = x
                .buffer
                .range(r0 as u64 * x.row_bytes(), n as u64 * x.row_bytes())?;
            let yr = y
                .buffer
                .range(r0 as u64 * y.row_bytes(), n as u64 * y.row_bytes())?;
            let mut b0 = 0;
            while b0 < self.blocks {
                let nb = self.blocks_per_dispatch.min(self.blocks - b0);
                let push = Push {
                    n: n as u32,
                    k: k as u32,
                    m: m as u32,
                    xs: x.stride as u32,
                    ys: y.stride as u32,
                    act: act.code(),
                    slope: act.slope(),
                    block0: b0 as u32,
                    wbs: self.block_words as u32,
                };
                if r0 > 0 || b0 > 0 {
                    // Every dispatch adds to the saturation counter.
                    rec.compute_barrier();
                }
                let bufs = [
                    xr,
                    yr,
                    self.saturated.binding(),
                    self.weights
                        .range(b0 as u64 * block_bytes, nb as u64 * block_bytes)?,
                    self.bias.whole(),
                ];
                let groups_x = n.div_ceil(rows_per_group) as u32;
                rec.dispatch(
                    &self.pipeline,
                    name,
                    &bufs,
                    bytemuck::bytes_of(&push),
                    [groups_x, nb as u32, 1],
                )?;
                b0 += nb;
            }
            r0 += n;
        }
        Ok(())
    }

    /// Values saturated on store since the last call (see [`SaturationCounter`]).
    pub fn take_saturated(&self, ctx: &Context) -> Result<u32> {
        self.saturated.take(ctx)
    }

    /// Standalone: record, submit, wait; returns the GPU profile.
    pub fn run(&self, ctx: &Context, x: &Rows, y: &Rows) -> Result<crate::vk::Profile> {
        ctx.run(|rec| self.record(rec, x, y))
    }
}

/// The most rows per dispatch such that every per-row binding, given as
/// (bytes per row, largest range, offset alignment), fits its range and every
/// chunk's offset stays aligned.
pub(crate) fn chunk_rows(bindings: &[(u64, u64, u64)], n: usize) -> Result<usize> {
    let mut rows = n as u64;
    let mut align_rows = 1u64;
    for &(rb, max, align) in bindings {
        let fit = max / rb;
        if fit == 0 {
            return Err(Error::Limit {
                what: format!("one row of {rb} bytes"),
                limit_name: "maxStorageBufferRange / maxTexelBufferElements",
                limit: max,
            });
        }
        rows = rows.min(fit);
        let a = align.max(1);
        align_rows = lcm(align_rows, a / gcd(rb, a));
    }
    if rows < n as u64 {
        rows = (rows / align_rows) * align_rows;
        if rows == 0 {
            return Err(Error::Limit {
                what: format!("an aligned chunk of {align_rows} rows"),
                limit_name: "maxStorageBufferRange / maxTexelBufferElements",
                limit: bindings.iter().map(|b| b.1).min().unwrap_or(0),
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
            let s: f64 = xr
                .iter()
                .zip(wr)
                .map(|(&a, &c)| a as f64 * c as f64)
                .sum::<f64>()
                + b[i] as f64;
            y[r * m + i] = act.apply(s as f32);
        }
    }
    y
}

/// `Σ_k |w[i][k] x[r][k]| + |b[i]|` per output: the scale of each output's
/// rounding error, from which the tests derive their tolerances.
pub fn abs_scale(x: &[f32], n: usize, shape: DenseShape, w: &[f32], b: &[f32]) -> Vec<f32> {
    let DenseShape { k, m, .. } = shape;
    let mut s = vec![0f32; n * m];
    for r in 0..n {
        for i in 0..m {
            let acc: f64 = (0..k)
                .map(|j| (x[r * k + j] as f64 * w[i * k + j] as f64).abs())
                .sum::<f64>()
                + (b[i] as f64).abs();
            s[r * m + i] = acc as f32;
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chunks_fit_ranges_and_alignment() {
        // Everything fits: one chunk.
        assert_eq!(
            chunk_rows(&[(80, 1 << 20, 16), (48, 1 << 20, 16)], 1003).unwrap(),
            1003
        );
        // 4096-byte ranges of 80-byte rows: 51 rows, a multiple of 1 (80 % 16 == 0).
        assert_eq!(chunk_rows(&[(80, 4096, 16)], 1003).unwrap(), 51);
        // 256-byte offset alignment with 80-byte rows: chunks are multiples of 16 rows.
        assert_eq!(chunk_rows(&[(80, 4096, 256)], 1003).unwrap(), 48);
        // A row larger than the range cannot be split.
        assert!(chunk_rows(&[(8192, 4096, 16)], 10).is_err());
    }

    #[test]
    fn reference_is_the_textbook_formula() {
        let shape = DenseShape {
            k: 2,
            m: 2,
            act: Activation::LeakyRelu(0.5),
        };
        // y = act([[1, 2], [3, -4]] x + [0.5, -1]), x = [1, 1]
        let y = reference(&[1.0, 1.0], 1, shape, &[1.0, 2.0, 3.0, -4.0], &[0.5, -1.0]);
        assert_eq!(y, vec![3.5, -1.0]);
        assert_eq!(
            abs_scale(&[1.0, 1.0], 1, shape, &[1.0, 2.0, 3.0, -4.0], &[0.5, -1.0]),
            vec![3.5, 8.0]
        );
    }
}
