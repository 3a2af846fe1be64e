//! Kernel families. Each module holds the typed launcher and the scalar Rust
//! reference side by side; the SPIR-V variants are embedded from spv/.

pub mod baselines;
pub mod bvh;
pub mod conv;
pub mod dense;
pub mod encoder;
pub mod mlp;
pub mod reference;
pub mod rotation;
mod rows;
pub mod surface;
pub mod transport;

pub use mlp::MlpVariant;
pub use rows::Rows;

use crate::error::{Error, Result};
use crate::vk::{Binding, Buffer, BufferRange, Capabilities, Pipeline, Recorder};

/// A device counter of the values a kernel saturated on store: results the
/// storage type cannot hold (beyond fp16's ±65504, or Inf) are clamped and NaN
/// becomes 0 (`sfp_saturate` in precision.glsl), so no Inf/NaN reaches a
/// buffer; this says how many there were. Every dispatch of a kernel adds to
/// it (atomically), so it is one of the kernel's outputs for synchronization.
pub struct SaturationCounter {
    buffer: crate::vk::Buffer,
}

impl SaturationCounter {
    /// A zeroed counter on the device.
    pub fn new(ctx: &crate::vk::Context) -> Result<SaturationCounter> {
        let buffer = ctx.create_buffer("saturation-counter", 16)?;
        ctx.upload(&buffer, 0, &[0u32; 4])?;
        Ok(SaturationCounter { buffer })
    }
    pub(crate) fn binding(&self) -> crate::vk::BufferRange {
        self.buffer.whole()
    }
    /// Reads and resets the count (after the work that wrote it completed).
    pub fn take(&self, ctx: &crate::vk::Context) -> Result<u32> {
        let n: Vec<u32> = ctx.download(&self.buffer, 0, 1)?;
        ctx.upload(&self.buffer, 0, &[0u32])?;
        Ok(n[0])
    }
}

/// Storage and arithmetic precision of a kernel variant (docs/architecture.md,
/// "Kernel conventions").
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Precision {
    /// fp16 storage, fp32 arithmetic (`*_f16s.spv`): the default where the
    /// device has 16-bit storage.
    F16Storage,
    /// fp16 storage, fp16 arithmetic (`*_f16a.spv`): needs `shaderFloat16`;
    /// for GPUs with fast fp16 ALUs (on lavapipe it is emulated and slower).
    F16Arith,
    /// fp32 storage and arithmetic (`*_f32.spv`): the fallback without 16-bit storage.
    F32,
}

impl Precision {
    /// Every precision.
    pub const ALL: [Precision; 3] = [Precision::F16Storage, Precision::F16Arith, Precision::F32];

    /// The unit roundoff u of the arithmetic (2⁻¹¹ for fp16, 2⁻²⁴ for fp32):
    /// the tests' error bounds are multiples of it.
    pub fn unit_roundoff(self) -> f64 {
        match self {
            Precision::F16Arith => 2f64.powi(-11),
            Precision::F16Storage | Precision::F32 => 2f64.powi(-24),
        }
    }

    /// The unit roundoff of the storage type (what rounding a stored value
    /// costs): 2⁻¹¹ for fp16 storage, 2⁻²⁴ for fp32.
    pub fn storage_roundoff(self) -> f64 {
        match self {
            Precision::F32 => 2f64.powi(-24),
            Precision::F16Storage | Precision::F16Arith => 2f64.powi(-11),
        }
    }

    /// Suffix of the SPIR-V file.
    pub fn suffix(self) -> &'static str {
        match self {
            Precision::F16Storage => "f16s",
            Precision::F16Arith => "f16a",
            Precision::F32 => "f32",
        }
    }

    /// Bytes per stored element.
    pub fn storage_bytes(self) -> usize {
        match self {
            Precision::F32 => 4,
            _ => 2,
        }
    }

    /// `f16s`, `f16a` or `f32` (and their long forms).
    pub fn parse(s: &str) -> Option<Precision> {
        match s.trim().to_ascii_lowercase().as_str() {
            "f16s" | "f16" | "fp16" | "f16-storage" => Some(Precision::F16Storage),
            "f16a" | "f16-arith" => Some(Precision::F16Arith),
            "f32" | "fp32" => Some(Precision::F32),
            _ => None,
        }
    }

    /// The variant to use on a device: `requested` if the device supports
    /// it, else fp16 storage where the device enabled 16-bit storage, else
    /// fp32.
    ///
    /// The f16s kernels read halves packed in 32-bit words, so they would run
    /// without `storageBuffer16BitAccess`; the rule still keys on it so that a
    /// device reported without 16-bit support gets the fp32 path for every
    /// kernel family alike.
    pub fn select(caps: &Capabilities, requested: Option<Precision>) -> Result<Precision> {
        match requested {
            Some(Precision::F16Arith) if !caps.shader_float16 => Err(Error::Unsupported {
                device: caps.device_name.clone(),
                why: "the fp16-arithmetic variant needs shaderFloat16".into(),
            }),
            Some(Precision::F16Storage) if !caps.storage_buffer_16bit => Err(Error::Unsupported {
                device: caps.device_name.clone(),
                why: "the fp16-storage variant was requested but storageBuffer16BitAccess is not enabled".into(),
            }),
            Some(p) => Ok(p),
            None if caps.storage_buffer_16bit => Ok(Precision::F16Storage),
            None => Ok(Precision::F32),
        }
    }

    /// Stored values per 16-byte word (the shaders' SFP_PER_UVEC4).
    pub fn storage_per_uvec4(self) -> usize {
        match self {
            Precision::F32 => 4,
            _ => 8,
        }
    }

    /// Rounds a value the way storage in this precision does (the scalar
    /// references see exactly the values the kernels read).
    /// Values beyond fp16's range are clamped to ±65504, as [`Rows::write`]
    /// and the kernels' saturation do.
    pub fn round(self, v: f32) -> f32 {
        match self {
            Precision::F32 => v,
            _ => {
                let max = half::f16::MAX.to_f32();
                half::f16::from_f32(v.clamp(-max, max)).to_f32()
            }
        }
    }
}

/// The `KernelDesc` of precision `p` from a table built by `spv_variants!`.
pub(crate) fn variant_desc(
    table: &'static [(Precision, &'static str, &'static [u8])],
    p: Precision,
    bindings: &'static [crate::vk::Binding],
    push_size: u32,
) -> crate::vk::KernelDesc {
    let (_, name, spv) = table
        .iter()
        .find(|v| v.0 == p)
        .expect("every precision is built");
    crate::vk::KernelDesc {
        name,
        spv,
        bindings,
        push_size,
    }
}

/// Refuses NaN/Inf in a layer's weights and biases, naming the kernel.
pub(crate) fn check_finite(kernel: &str, w: &[f32], b: &[f32]) -> Result<()> {
    match w.iter().chain(b).position(|v| !v.is_finite()) {
        Some(i) => Err(Error::arg(
            kernel,
            format!("weight or bias value {i} is not finite"),
        )),
        None => Ok(()),
    }
}

/// A buffer holding `data` in the storage type of `p` (fp32, or fp16).
pub(crate) fn buffer_in(
    ctx: &crate::vk::Context,
    name: &str,
    data: &[f32],
    p: Precision,
) -> Result<crate::vk::Buffer> {
    match p {
        Precision::F32 => ctx.buffer_from(name, data),
        _ => {
            let h: Vec<half::f16> = data.iter().map(|&x| half::f16::from_f32(x)).collect();
            ctx.buffer_from(name, &h)
        }
    }
}

/// Embeds the three precision variants of kernel `$name` from spv/.
/// `$suffix` names a further variant axis (e.g. `"_wssbo"`), empty by default.
macro_rules! spv_variants {
    ($name:literal) => {
        $crate::kernels::spv_variants!($name, "")
    };
    ($name:literal, $suffix:literal) => {
        [
            (
                $crate::kernels::Precision::F16Storage,
                concat!($name, "_f16s", $suffix),
                include_bytes!(concat!(
                    env!("CARGO_MANIFEST_DIR"),
                    "/spv/",
                    $name,
                    "_f16s",
                    $suffix,
                    ".spv"
                ))
                .as_slice(),
            ),
            (
                $crate::kernels::Precision::F16Arith,
                concat!($name, "_f16a", $suffix),
                include_bytes!(concat!(
                    env!("CARGO_MANIFEST_DIR"),
                    "/spv/",
                    $name,
                    "_f16a",
                    $suffix,
                    ".spv"
                ))
                .as_slice(),
            ),
            (
                $crate::kernels::Precision::F32,
                concat!($name, "_f32", $suffix),
                include_bytes!(concat!(
                    env!("CARGO_MANIFEST_DIR"),
                    "/spv/",
                    $name,
                    "_f32",
                    $suffix,
                    ".spv"
                ))
                .as_slice(),
            ),
        ]
    };
}
pub(crate) use spv_variants;

/// Every embedded module, for `nbf info` and the interface tests.
pub fn all_modules() -> Vec<crate::vk::KernelDesc> {
    use dense::WeightBinding::{Storage, Texel};
    Precision::ALL
        .iter()
        .flat_map(|&p| {
            [
                dense::desc(p, Texel),
                dense::desc(p, Storage),
                mlp::desc(p, Texel),
                mlp::desc(p, Storage),
                conv::desc(p),
            ]
            .into_iter()
            .chain(baselines::descs(p))
            .chain([transport::desc(p), surface::interp_desc(p)])
        })
        .chain(mlp::tiled_modules())
        .chain([
            bvh::desc(bvh::Query::Closest),
            bvh::desc(bvh::Query::Any),
            surface::camera_desc(),
        ])
        .collect()
}

/// Workgroup size (local_size_x) of the one-invocation-per-item kernels.
pub const ITEMS_PER_WORKGROUP: u32 = 64;

/// Records `pipe` (one invocation per item, [`ITEMS_PER_WORKGROUP`] per
/// workgroup, push constant = the item count) over `n` items, split so that every per-pixel binding
/// (given as (rows' buffer, bytes per row, kind), outputs included, in binding
/// order) fits its range; `fixed` follow (counters, weights).
pub(crate) fn record_items(
    rec: &mut Recorder<'_>,
    pipe: &Pipeline,
    label: &'static str,
    per_row: &[(&Buffer, u64, Binding)],
    fixed: &[BufferRange],
    n: usize,
) -> Result<()> {
    if n == 0 {
        return Ok(());
    }
    let lim = *rec.context().limits();
    let bounds: Vec<(u64, u64, u64)> = per_row
        .iter()
        .map(|&(_, rb, kind)| match kind {
            Binding::TexelRgba32Uint => (
                rb,
                lim.max_texel_buffer_elements * 16,
                lim.min_texel_buffer_offset_alignment,
            ),
            _ => (
                rb,
                lim.max_storage_buffer_range,
                lim.min_storage_buffer_offset_alignment,
            ),
        })
        .collect();
    let chunk = crate::kernels::dense::chunk_rows(&bounds, n)?;
    let mut r0 = 0;
    while r0 < n {
        let m = chunk.min(n - r0);
        if r0 > 0 {
            rec.compute_barrier(); // dispatches may add to a shared counter
        }
        let mut bufs = Vec::with_capacity(per_row.len() + fixed.len());
        for &(b, rb, _) in per_row {
            bufs.push(b.range(r0 as u64 * rb, m as u64 * rb)?);
        }
        bufs.extend_from_slice(fixed);
        let groups = (m as u32).div_ceil(ITEMS_PER_WORKGROUP);
        rec.dispatch(
            pipe,
            label,
            &bufs,
            bytemuck::bytes_of(&(m as u32)),
            [groups, 1, 1],
        )?;
        r0 += m;
    }
    Ok(())
}
