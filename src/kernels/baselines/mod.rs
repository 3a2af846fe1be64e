//! The classical bases' per-pixel work on the device, so that run-time
//! comparisons with the neural basis happen on the same device: SH double and
//! triple products (`glsl/sh_dpi.comp`, `glsl/sh_tpi.comp`), the Haar-wavelet
//! sparse double product and tripling-theorem triple product
//! (`glsl/haar_dpi.comp`, `glsl/haar_tpi.comp`) and the spherical-Gaussian
//! double and triple products (`glsl/sg_dpi.comp`, `glsl/sg_tpi.comp`).
//! One file per basis (`spherical_harmonics`, `wavelets`, `gaussians`), each
//! launcher next to its scalar reference, which runs the CPU implementation
//! of [`crate::basis`] on exactly the values the kernel reads (rounded to the
//! storage type).
//!
//! Per frame a launcher takes the light (`set_light`); per pixel it reads a
//! transport (or visibility and BRDF) record uploaded by its
//! `upload_*` helper, and writes RGB as [`Rows`] of 3 columns, the layout
//! the DPI/TPI networks write. Per-pixel records keep every channel padded to
//! a multiple of 8 stored values, so that no texel straddles two channels.

use crate::basis::{haar, sg, sh};
use crate::error::{Error, Result};
use crate::kernels::{Precision, Rows, SaturationCounter, spv_variants, variant_desc};
use crate::vk::{Binding, Buffer, Context, KernelDesc, Recorder};

/// Invocations per workgroup (local_size_x); one invocation per pixel.
pub const WORKGROUP_SIZE: u32 = crate::kernels::ITEMS_PER_WORKGROUP;
const PUSH_SIZE: u32 = 4;

static SH_DPI: [(Precision, &str, &[u8]); 3] = spv_variants!("sh_dpi");
static SH_TPI: [(Precision, &str, &[u8]); 3] = spv_variants!("sh_tpi");
static HAAR_DPI: [(Precision, &str, &[u8]); 3] = spv_variants!("haar_dpi");
static HAAR_TPI: [(Precision, &str, &[u8]); 3] = spv_variants!("haar_tpi");
static SG_DPI: [(Precision, &str, &[u8]); 3] = spv_variants!("sg_dpi");
static SG_TPI: [(Precision, &str, &[u8]); 3] = spv_variants!("sg_tpi");

use Binding::{Storage, TexelRgba32Uint as Texel};
/// t, y, saturation counter, light.
const SH_DPI_BINDINGS: &[Binding] = &[Texel, Storage, Storage, Storage];
/// v, b, y, saturation counter, light product matrices.
const SH_TPI_BINDINGS: &[Binding] = &[Texel, Texel, Storage, Storage, Storage];
/// values, indices, y, saturation counter, light coefficients.
const HAAR_DPI_BINDINGS: &[Binding] = &[Texel, Texel, Storage, Storage, Texel];
/// v values, v indices, b values, b indices, y, saturation counter, light
/// coefficients and square values.
const HAAR_TPI_BINDINGS: &[Binding] = &[Texel, Texel, Texel, Texel, Storage, Storage, Texel];
/// t, y, saturation counter, light lobes.
const SG_DPI_BINDINGS: &[Binding] = &[Texel, Storage, Storage, Storage];
/// v, b, y, saturation counter, light lobes.
const SG_TPI_BINDINGS: &[Binding] = &[Texel, Texel, Storage, Storage, Storage];

/// Every baseline module of precision `p` (for `nbf info` and the interface tests).
pub fn descs(p: Precision) -> [KernelDesc; 6] {
    [
        variant_desc(&SH_DPI, p, SH_DPI_BINDINGS, PUSH_SIZE),
        variant_desc(&SH_TPI, p, SH_TPI_BINDINGS, PUSH_SIZE),
        variant_desc(&HAAR_DPI, p, HAAR_DPI_BINDINGS, PUSH_SIZE),
        variant_desc(&HAAR_TPI, p, HAAR_TPI_BINDINGS, PUSH_SIZE),
        variant_desc(&SG_DPI, p, SG_DPI_BINDINGS, PUSH_SIZE),
        variant_desc(&SG_TPI, p, SG_TPI_BINDINGS, PUSH_SIZE),
    ]
}

/// A per-channel width rounded up to whole texels of 8 stored values.
pub fn pad8(w: usize) -> usize {
    w.div_ceil(8).max(1) * 8
}

/// The light as the kernels see it: fp32, except that the fp16-arithmetic
/// variants convert it to fp16 on load.
fn light_round(p: Precision, v: f64) -> f64 {
    match p {
        Precision::F16Arith => p.round(v as f32) as f64,
        _ => v as f32 as f64,
    }
}

fn store_round(p: Precision, v: f64) -> f64 {
    p.round(v as f32) as f64
}

/// Refuses a kernel shape whose invocations would run more loop iterations
/// than the device allows (llvmpipe ends them silently past its limit: the
/// frame would be wrong, not slow).
fn check_loop_iterations(ctx: &Context, kernel: &str, shape: &str, iterations: u64) -> Result<()> {
    match ctx.caps().loop_iteration_limit() {
        Some(limit) if iterations > limit => Err(Error::Limit {
            what: format!(
                "kernel {kernel}: {shape} runs {iterations} loop iterations per invocation, which"
            ),
            limit_name: "of llvmpipe's loop iterations per invocation (Mesa's LP_MAX_TGSI_LOOP_ITERATIONS; loops past it end silently)",
            limit,
        }),
        _ => Ok(()),
    }
}

fn not_finite(kernel: &str, what: &str) -> Error {
    Error::arg(kernel, format!("{what} is not finite"))
}

/// Uploads `n` records of 3 channels × `w` values (`data`, channel-major per
/// record) as rows of 3 × [`pad8`]`(w)` values, each channel zero padded.
fn channel_rows(
    ctx: &Context,
    name: &str,
    data: &[f32],
    n: usize,
    w: usize,
    precision: Precision,
) -> Result<Rows> {
    if data.len() != n * 3 * w {
        return Err(Error::arg(
            name,
            format!("{} values given for {n} records of 3 x {w}", data.len()),
        ));
    }
    let w8 = pad8(w);
    let mut padded = vec![0f32; n * 3 * w8];
    for (r, src) in data.chunks_exact(w).enumerate() {
        padded[r * w8..r * w8 + w].copy_from_slice(src);
    }
    rows_of(ctx, name, &padded, n, 3 * w8, precision)
}

/// `Rows::upload`, but also for 0 rows (a 1-row buffer with `n` = 0, since
/// a buffer cannot be empty).
fn rows_of(
    ctx: &Context,
    name: &str,
    data: &[f32],
    n: usize,
    cols: usize,
    precision: Precision,
) -> Result<Rows> {
    if n == 0 {
        let mut rows = Rows::new(ctx, name, 1, cols, precision)?;
        rows.n = 0;
        return Ok(rows);
    }
    Rows::upload(ctx, name, data, n, cols, precision)
}

/// Checks one per-pixel input and the RGB output.
fn check_rows(kernel: &str, x: &Rows, cols: usize, y: &Rows, p: Precision) -> Result<()> {
    Rows::check_io(kernel, x, y, cols, 3, p)
}

/// What every baseline launcher holds besides its shape: the frame's light
/// (or light product matrix) and the saturation counter, and how it records.
struct PixelKernel {
    light: Buffer,
    saturated: SaturationCounter,
}

impl PixelKernel {
    fn new(ctx: &Context, light_name: &str, light_bytes: u64) -> Result<PixelKernel> {
        Ok(PixelKernel {
            light: ctx.create_buffer(light_name, light_bytes)?,
            saturated: SaturationCounter::new(ctx)?,
        })
    }

    /// Records `desc` over `n` pixels: per-pixel bindings, then the counter and the light.
    fn record(
        &self,
        rec: &mut Recorder<'_>,
        desc: &KernelDesc,
        spec: &[(u32, u32)],
        per_row: &[(&Buffer, u64, Binding)],
        n: usize,
    ) -> Result<()> {
        let pipe = rec.context().pipeline(desc, spec)?;
        crate::kernels::record_items(
            rec,
            &pipe,
            desc.name,
            per_row,
            &[self.saturated.binding(), self.light.whole()],
            n,
        )
    }
}

/// A reference result: the value and the sum of the magnitudes of its terms
/// (what rounding errors scale with).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RefRgb {
    /// The value.
    pub rgb: [f64; 3],
    /// The sum of the magnitudes of its terms.
    pub abs: [f64; 3],
}

impl RefRgb {
    /// The largest excess of |got − rgb| over a tolerance of `rel_terms` × abs
    /// + `rel_out` × |rgb| over the channels (≤ 0 means within tolerance).
    pub fn excess(&self, got: &[f32], rel_terms: f64, rel_out: f64) -> f64 {
        (0..3)
            .map(|c| {
                (got[c] as f64 - self.rgb[c]).abs()
                    - rel_terms * self.abs[c]
                    - rel_out * self.rgb[c].abs()
            })
            .fold(f64::NEG_INFINITY, f64::max)
    }
}

mod gaussians;
mod spherical_harmonics;
mod wavelets;

pub use gaussians::{SgDpi, SgTpi, oct_decode, oct_encode};
pub use spherical_harmonics::{ShDpi, ShTpi};
pub use wavelets::{HaarDpi, HaarTpi, HaarTransport};
