//! 2D convolution over batches of maps (`glsl/conv2d.comp`): the encoder's
//! layers. Octahedral wrap padding (the map is a closed sphere), bias and
//! activation fused, optional μ-law compression of the input (first layer)
//! and an optional latent output layout (last layer: rows the MLP kernels
//! read). Weights in PyTorch's Conv2d layout `W[co][ci][ky][kx]`.
//!
//! Maps are [`Rows`] in channels-last order: row `(b*H + y)*W + x` holds the
//! C channels of one texel, padded to 8 with zeros.

use crate::error::{Error, Result};
use crate::kernels::{
    Precision, Rows, SaturationCounter, buffer_in, check_finite, spv_variants, variant_desc,
};
pub use crate::nn::{Activation, ConvShape, Padding};
pub use crate::sphere::octahedral::wrap_texel;
use crate::vk::{Binding, Buffer, Context, KernelDesc, Recorder};

const R: usize = 8;
const BLOCK: usize = 16;
const WORKGROUP_SIZE: u32 = 64;
const PUSH_SIZE: u32 = 32;
/// x (texels), x (scalars: latent input), y (words), y (scalars: latent
/// output), saturation counter, w, b.
const BINDINGS: &[Binding] = &[
    Binding::TexelRgba32Uint,
    Binding::Storage,
    Binding::Storage,
    Binding::Storage,
    Binding::Storage,
    Binding::TexelRgba32Uint,
    Binding::Storage,
];
static VARIANTS: [(Precision, &str, &[u8]); 3] = spv_variants!("conv2d");

/// The kernel variant of precision `p`.
pub fn desc(p: Precision) -> KernelDesc {
    variant_desc(&VARIANTS, p, BINDINGS, PUSH_SIZE)
}

/// What a convolution reads.
pub enum ConvInput<'a> {
    /// Maps (channels-last rows, batch × H × W rows of Cin).
    Maps(&'a Rows),
    /// One row per map of H·W·Cin values in (y, x, c) order (the decoder's
    /// first layer reads latents).
    Latent(&'a Rows),
}

/// Where a convolution writes.
pub enum ConvOutput<'a> {
    /// Maps (channels-last rows, batch × Ho × Wo rows of Cout).
    Maps(&'a Rows),
    /// One row per map of Ho·Wo·Cout values in (y, x, c) order: latents.
    Latent(&'a Rows),
}

/// One convolution layer with its weights on the device, for H × W inputs.
///
/// Threads: `Send + Sync`; recording takes `&self` (tests/hygiene.rs).
pub struct Conv2d {
    /// The layer's shape.
    pub shape: ConvShape,
    /// Storage and arithmetic precision.
    pub precision: Precision,
    /// Input height.
    pub h: usize,
    /// Input width.
    pub w: usize,
    /// Output height.
    pub ho: usize,
    /// Output width.
    pub wo: usize,
    spec: Vec<(u32, u32)>,
    weights: Buffer,
    bias: Buffer,
    saturated: SaturationCounter,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Push {
    n: u32,
    h: u32,
    wd: u32,
    ho: u32,
    wo: u32,
    ls: u32,
    slope: f32,
    mu: f32,
}

impl Conv2d {
    /// Uploads the layer's weights for H × W inputs.
    pub fn new(
        ctx: &Context,
        shape: ConvShape,
        h: usize,
        w: usize,
        weights: &[f32],
        bias: &[f32],
        precision: Precision,
    ) -> Result<Conv2d> {
        let name = desc(precision).name;
        let ConvShape {
            cin,
            cout,
            kernel: k,
            ..
        } = shape;
        if cin == 0 || cout == 0 || k == 0 || shape.stride == 0 {
            return Err(Error::arg(name, format!("empty convolution {shape:?}")));
        }
        if shape.transposed && shape.padding == Padding::Wrap {
            return Err(Error::arg(
                name,
                "transposed convolutions crop (Padding::Zero); wrap is not implemented for them",
            ));
        }
        if shape.padding == Padding::Wrap && (h != w || shape.pad >= h) {
            return Err(Error::arg(
                name,
                format!("wrap padding needs a square map larger than the padding, got {h}x{w}"),
            ));
        }
        let (ho, wo) = shape.out_size(h, w).ok_or_else(|| {
            Error::arg(
                name,
                format!(
                    "a {k}x{k} kernel does not fit a {h}x{w} map with padding {}",
                    shape.pad
                ),
            )
        })?;
        if weights.len() != cout * cin * k * k || bias.len() != cout {
            return Err(Error::arg(
                name,
                format!(
                    "{} weights / {} biases for {cout}x{cin}x{k}x{k}",
                    weights.len(),
                    bias.len()
                ),
            ));
        }
        check_finite(name, weights, bias)?;
        let cs = cin.next_multiple_of(8);
        let blocks = cout.div_ceil(BLOCK);
        let per_block = k * k * cs * BLOCK;
        let mut wt = vec![0f32; blocks * per_block];
        for co in 0..cout {
            for ci in 0..cin {
                for tap in 0..k * k {
                    // Conv2d is [co][ci][ky][kx], ConvTranspose2d [ci][co][ky][kx].
                    let src = if shape.transposed {
                        (ci * cout + co) * k * k + tap
                    } else {
                        (co * cin + ci) * k * k + tap
                    };
                    wt[(co / BLOCK) * per_block + (tap * cs + ci) * BLOCK + co % BLOCK] =
                        weights[src];
                }
            }
        }
        let mut bp = vec![0f32; blocks * BLOCK];
        bp[..cout].copy_from_slice(bias);
        let spec = vec![
            (0, WORKGROUP_SIZE),
            (1, cin as u32),
            (2, cout as u32),
            (3, k as u32),
            (4, shape.stride as u32),
            (5, shape.pad as u32),
            (6, (shape.padding == Padding::Wrap) as u32),
            (7, shape.act.code()),
            (8, shape.mu_law.is_some() as u32),
            (10, shape.transposed as u32),
        ];
        // The plain pipeline now, so that interface errors surface here.
        ctx.pipeline(&desc(precision), &with_io(&spec, false, false))?;
        Ok(Conv2d {
            shape,
            precision,
            h,
            w,
            ho,
            wo,
            spec,
            weights: buffer_in(ctx, "conv.w", &wt, precision)?,
            bias: buffer_in(ctx, "conv.b", &bp, precision)?,
            saturated: SaturationCounter::new(ctx)?,
        })
    }

    /// The kernel variant's name (the profile label).
    pub fn name(&self) -> &'static str {
        desc(self.precision).name
    }

    /// Values saturated on store since the last call.
    pub fn take_saturated(&self, ctx: &Context) -> Result<u32> {
        self.saturated.take(ctx)
    }

    /// The input's rows, whether they are latents, and how many maps they hold.
    fn check_input<'a>(&self, input: ConvInput<'a>) -> Result<(&'a Rows, bool, usize)> {
        let name = self.name();
        let per_in = self.h * self.w;
        let (x, latent_in) = match input {
            ConvInput::Maps(x) => (x, false),
            ConvInput::Latent(x) => (x, true),
        };
        let maps = if latent_in {
            if x.cols != per_in * self.shape.cin {
                return Err(Error::arg(
                    name,
                    format!(
                        "latent input rows of {}, expected {}",
                        x.cols,
                        per_in * self.shape.cin
                    ),
                ));
            }
            x.n
        } else {
            if x.cols != self.shape.cin || !x.n.is_multiple_of(per_in) {
                return Err(Error::arg(
                    name,
                    format!(
                        "x has {} rows of {}; the layer takes {}x{} maps of {} channels",
                        x.n, x.cols, self.h, self.w, self.shape.cin
                    ),
                ));
            }
            x.n / per_in
        };
        if x.precision != self.precision {
            return Err(Error::arg(name, "input precision differs from the layer's"));
        }
        Ok((x, latent_in, maps))
    }

    /// The output's rows for `maps` maps and whether they are latents.
    fn check_output<'a>(&self, out: ConvOutput<'a>, maps: usize) -> Result<(&'a Rows, bool)> {
        let name = self.name();
        let per_out = self.ho * self.wo;
        let (y, latent) = match out {
            ConvOutput::Maps(y) => {
                if y.cols != self.shape.cout || y.n != maps * per_out {
                    return Err(Error::arg(
                        name,
                        format!(
                            "y has {} rows of {}, expected {} rows of {}",
                            y.n,
                            y.cols,
                            maps * per_out,
                            self.shape.cout
                        ),
                    ));
                }
                (y, false)
            }
            ConvOutput::Latent(y) => {
                let width = per_out * self.shape.cout;
                if y.cols != width || y.n != maps || !width.is_multiple_of(8) {
                    return Err(Error::arg(
                        name,
                        format!(
                            "latents are {} rows of {}, expected {maps} rows of {width} (a multiple of 8)",
                            y.n, y.cols
                        ),
                    ));
                }
                (y, true)
            }
        };
        if y.precision != self.precision {
            return Err(Error::arg(
                name,
                "output precision differs from the layer's",
            ));
        }
        Ok((y, latent))
    }

    /// Records the convolution of every map of `input` into `out` (a latent
    /// input and a latent output in one layer are not supported).
    pub fn record(
        &self,
        rec: &mut Recorder<'_>,
        input: ConvInput<'_>,
        out: ConvOutput<'_>,
    ) -> Result<()> {
        let name = self.name();
        let per_in = self.h * self.w;
        let per_out = self.ho * self.wo;
        let (x, latent_in, maps) = self.check_input(input)?;
        let (y, latent) = self.check_output(out, maps)?;
        if latent && latent_in {
            return Err(Error::arg(
                name,
                "a latent input and a latent output in one layer",
            ));
        }
        if maps == 0 {
            return Ok(());
        }
        let in_bytes = if latent_in {
            x.row_bytes()
        } else {
            per_in as u64 * x.row_bytes()
        };
        let out_bytes = if latent {
            y.row_bytes()
        } else {
            per_out as u64 * y.row_bytes()
        };
        let lim = *rec.context().limits();
        let chunk = maps_per_dispatch(&lim, in_bytes, out_bytes, latent_in, maps)?;
        let slope = match self.shape.act {
            Activation::LeakyRelu(s) => s,
            _ => 0.0,
        };
        let pipe = rec.context().pipeline(
            &desc(self.precision),
            &with_io(&self.spec, latent, latent_in),
        )?;
        let mut m0 = 0;
        while m0 < maps {
            let nm = chunk.min(maps - m0);
            if m0 > 0 {
                rec.compute_barrier(); // the saturation counter
            }
            let n = nm * per_out;
            let push = Push {
                n: n as u32,
                h: self.h as u32,
                wd: self.w as u32,
                ho: self.ho as u32,
                wo: self.wo as u32,
                ls: if latent_in {
                    x.stride as u32
                } else {
                    y.stride as u32
                },
                slope,
                mu: self.shape.mu_law.unwrap_or(0.0),
            };
            let yr = y
                .buffer
                .range(m0 as u64 * out_bytes, nm as u64 * out_bytes)?;
            let xr = x.buffer.range(m0 as u64 * in_bytes, nm as u64 * in_bytes)?;
            // The scalar input binding is read only for latent inputs; otherwise
            // it gets a token range (a whole batch may exceed maxStorageBufferRange).
            let xs = if latent_in {
                xr
            } else {
                x.buffer.range(0, 16)?
            };
            let bufs = [
                xr,
                xs,
                yr,
                yr,
                self.saturated.binding(),
                self.weights.whole(),
                self.bias.whole(),
            ];
            let groups = [
                n.div_ceil(R * WORKGROUP_SIZE as usize) as u32,
                self.shape.cout.div_ceil(BLOCK) as u32,
                1,
            ];
            rec.dispatch(&pipe, name, &bufs, bytemuck::bytes_of(&push), groups)?;
            m0 += nm;
        }
        Ok(())
    }
}

/// Chunks of whole maps that fit the texel and storage ranges (a latent
/// input is also bound as a storage buffer, for scalar loads).
fn maps_per_dispatch(
    lim: &crate::vk::Limits,
    in_bytes: u64,
    out_bytes: u64,
    latent_in: bool,
    maps: usize,
) -> Result<usize> {
    let storage = |bytes| {
        (
            bytes,
            lim.max_storage_buffer_range,
            lim.min_storage_buffer_offset_alignment,
        )
    };
    let texel_in = (
        in_bytes,
        lim.max_texel_buffer_elements * 16,
        lim.min_texel_buffer_offset_alignment,
    );
    let storage_in = if latent_in {
        storage(in_bytes)
    } else {
        (1, u64::MAX, 1)
    };
    crate::kernels::dense::chunk_rows(&[texel_in, storage(out_bytes), storage_in], maps)
}

fn with_io(spec: &[(u32, u32)], latent_out: bool, latent_in: bool) -> Vec<(u32, u32)> {
    let mut s = spec.to_vec();
    s.extend([(9, latent_out as u32), (11, latent_in as u32)]);
    s
}

/// Scalar reference: `x` is maps × H × W × Cin (channels last, unpadded),
/// the result maps × Ho × Wo × Cout; f64 accumulation in index order.
pub fn reference(
    shape: &ConvShape,
    h: usize,
    w: usize,
    x: &[f32],
    weights: &[f32],
    bias: &[f32],
) -> Vec<f32> {
    let ConvShape {
        cin,
        cout,
        kernel: k,
        stride,
        pad,
        ..
    } = *shape;
    let (ho, wo) = shape.out_size(h, w).expect("kernel fits");
    let maps = x.len() / (h * w * cin);
    if shape.transposed {
        return reference_transposed(shape, h, w, x, weights, bias);
    }
    let t = |v: f32| match shape.mu_law {
        Some(mu) => ((1.0 + mu as f64 * v.max(0.0) as f64).ln() / (1.0 + mu as f64).ln()) as f32,
        None => v,
    };
    let mut y = vec![0f32; maps * ho * wo * cout];
    for b in 0..maps {
        for oy in 0..ho {
            for ox in 0..wo {
                for co in 0..cout {
                    let mut s = bias[co] as f64;
                    for ky in 0..k {
                        for kx in 0..k {
                            let (mut iy, mut ix) = (
                                (oy * stride + ky) as i64 - pad as i64,
                                (ox * stride + kx) as i64 - pad as i64,
                            );
                            match shape.padding {
                                Padding::Wrap => (iy, ix) = wrap_texel(iy, ix, h as i64),
                                Padding::Zero
                                    if iy < 0 || ix < 0 || iy >= h as i64 || ix >= w as i64 =>
                                {
                                    continue;
                                }
                                Padding::Zero => {}
                            }
                            for ci in 0..cin {
                                let xv = t(x[((b * h + iy as usize) * w + ix as usize) * cin + ci]);
                                s +=
                                    xv as f64 * weights[((co * cin + ci) * k + ky) * k + kx] as f64;
                            }
                        }
                    }
                    y[((b * ho + oy) * wo + ox) * cout + co] = shape.act.apply(s as f32);
                }
            }
        }
    }
    y
}

/// Transposed convolution by its definition (scatter): input (iy, ix) adds
/// W[ci][co][ky][kx]·x to output (iy·S − P + ky, ix·S − P + kx) when that is
/// inside the output map.
fn reference_transposed(
    shape: &ConvShape,
    h: usize,
    w: usize,
    x: &[f32],
    weights: &[f32],
    bias: &[f32],
) -> Vec<f32> {
    let ConvShape {
        cin,
        cout,
        kernel: k,
        stride,
        pad,
        ..
    } = *shape;
    let (ho, wo) = shape.out_size(h, w).expect("kernel fits");
    let maps = x.len() / (h * w * cin);
    let mut acc = vec![0f64; maps * ho * wo * cout];
    for b in 0..maps {
        for iy in 0..h {
            for ix in 0..w {
                for ky in 0..k {
                    for kx in 0..k {
                        let (oy, ox) = (
                            (iy * stride + ky) as i64 - pad as i64,
                            (ix * stride + kx) as i64 - pad as i64,
                        );
                        if oy < 0 || ox < 0 || oy >= ho as i64 || ox >= wo as i64 {
                            continue;
                        }
                        for ci in 0..cin {
                            let xv = x[((b * h + iy) * w + ix) * cin + ci] as f64;
                            for co in 0..cout {
                                acc[((b * ho + oy as usize) * wo + ox as usize) * cout + co] +=
                                    xv * weights[((ci * cout + co) * k + ky) * k + kx] as f64;
                            }
                        }
                    }
                }
            }
        }
    }
    acc.iter()
        .enumerate()
        .map(|(i, &s)| shape.act.apply((s + bias[i % cout] as f64) as f32))
        .collect()
}
