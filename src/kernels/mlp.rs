//! Fully fused MLP (`glsl/mlp_fused.comp`): all layers of a network in one
//! dispatch per row chunk, activations kept in each invocation's private
//! arrays. With the first-layer split, the light segment's contribution
//! `c = W_L z_L + b0` is computed once per frame by a one-row [`Dense`]
//! dispatch (fp32) and the per-pixel kernel takes only the other segments.
//!
//! The scalar reference is [`crate::kernels::reference::mlp`].

use std::sync::Arc;

use crate::error::{Error, Result};
use crate::kernels::dense::{Activation, Dense, DenseShape, WeightBinding};
use crate::kernels::{Precision, Rows, SaturationCounter, buffer_in, spv_variants, variant_desc};
use crate::nn::{MlpSpec, MlpWeights};
use crate::vk::{Binding, Buffer, Capabilities, Context, KernelDesc, Pipeline, Recorder};

/// The shape of kernel that runs the MLPs ([`FusedMlp`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum MlpVariant {
    /// `glsl/mlp_fused.comp`: every invocation carries its rows through all
    /// layers in private arrays; the fastest shape on CPU devices (lavapipe).
    Invocation,
    /// `glsl/mlp_tiled.comp`: a workgroup per tile of rows, the activations
    /// in shared memory (fp16 for the fp16 precisions), each layer's weights
    /// staged through shared memory in slices that the whole tile reuses.
    Workgroup,
    /// `mlp_tiled.comp` with VK_NV_cooperative_matrix: 16 x 16 x 16 fp16
    /// matrix products with fp32 accumulation, per subgroup.
    CoopMatrix,
    /// The cooperative-matrix kernel with its three matrix operations done
    /// by plain arithmetic: runs anywhere with fp16 storage and arithmetic,
    /// so that its tiling and layouts are checked where the extension is not.
    CoopMatrixEmulated,
}

impl MlpVariant {
    /// Every variant.
    pub const ALL: [MlpVariant; 4] = [
        MlpVariant::Invocation,
        MlpVariant::Workgroup,
        MlpVariant::CoopMatrix,
        MlpVariant::CoopMatrixEmulated,
    ];

    /// The variant's name (as [`MlpVariant::parse`] reads it).
    pub fn name(self) -> &'static str {
        match self {
            MlpVariant::Invocation => "invocation",
            MlpVariant::Workgroup => "workgroup",
            MlpVariant::CoopMatrix => "coopmat",
            MlpVariant::CoopMatrixEmulated => "coopmat-emu",
        }
    }

    /// A variant by its name.
    pub fn parse(s: &str) -> Option<MlpVariant> {
        MlpVariant::ALL
            .into_iter()
            .find(|v| v.name().eq_ignore_ascii_case(s.trim()))
    }

    /// Why this device cannot run the variant at all (`None`: it can).
    /// Whether a given network fits (shared memory, precision) is the
    /// launcher's to decide; it falls back to the next shape when not.
    pub fn unsupported_reason(self, caps: &Capabilities) -> Option<String> {
        let fp16 = caps.storage_buffer_16bit && caps.shader_float16;
        match self {
            MlpVariant::Invocation => None,
            MlpVariant::Workgroup => (caps.limits.max_workgroup_invocations < 64)
                .then(|| "fewer than 64 invocations per workgroup".into()),
            MlpVariant::CoopMatrixEmulated => {
                (!fp16).then(|| "it needs storageBuffer16BitAccess and shaderFloat16".into())
            }
            MlpVariant::CoopMatrix => {
                if !fp16 {
                    Some("it needs storageBuffer16BitAccess and shaderFloat16".into())
                } else if !caps.cooperative_matrix.iter().any(|s| s.is_f16_16x16x16()) {
                    Some(if caps.cooperative_matrix.is_empty() {
                        "the device has no VK_NV_cooperative_matrix".into()
                    } else {
                        "VK_NV_cooperative_matrix has no 16x16x16 fp16 x fp16 + fp32 subgroup shape"
                            .into()
                    })
                } else if caps.subgroup_size < 32 {
                    // The kernel keeps one accumulator scratch per 32 invocations.
                    Some(format!(
                        "subgroups of {} invocations (it needs 32 or more)",
                        caps.subgroup_size
                    ))
                } else {
                    None
                }
            }
        }
    }

    /// The device's choice: CPU devices the per-invocation shape (shared
    /// memory and barriers cost there what they save on a GPU), GPUs the
    /// cooperative-matrix kernel where the extension has its shape, else the
    /// workgroup-tiled one.
    pub fn for_device(caps: &Capabilities) -> MlpVariant {
        if caps.is_cpu() {
            MlpVariant::Invocation
        } else if MlpVariant::CoopMatrix.unsupported_reason(caps).is_none() {
            MlpVariant::CoopMatrix
        } else {
            MlpVariant::Workgroup
        }
    }

    /// `requested`, else [`MlpVariant::for_device`]; a variant the device
    /// cannot run is an error.
    pub fn select(caps: &Capabilities, requested: Option<MlpVariant>) -> Result<MlpVariant> {
        match requested {
            None => Ok(MlpVariant::for_device(caps)),
            Some(v) => match v.unsupported_reason(caps) {
                None => Ok(v),
                Some(why) => Err(Error::Unsupported {
                    device: caps.device_name.clone(),
                    why: format!("the {} MLP variant: {why}", v.name()),
                }),
            },
        }
    }
}

/// MT in mlp_fused.comp.
const BLOCK: usize = 16;
/// (invocations per workgroup, rows per invocation): the kernel shapes the
/// launcher picks from, largest first. 64 x 8 reuses each weight over 8 rows;
/// the small ones keep a single light (the rotation net) from computing 512
/// rows: on lavapipe 1 row took 21 ms with 64 x 8, about 64x the work.
const CONFIGS: [(u32, u32); 3] = [(64, 8), (8, 8), (8, 1)];
/// Workgroups the launcher wants at least (both CPU cores of lavapipe busy).
const MIN_GROUPS: usize = 2;
/// Layers the shader is written for.
pub const MAX_LAYERS: usize = 5;
const PUSH_SIZE: u32 = 16;

/// x, idx, c (layer-0 bias, fp32), y, saturation counter, w, b.
const BINDINGS_TEXEL: &[Binding] = &[
    Binding::TexelRgba32Uint,
    Binding::Storage,
    Binding::Storage,
    Binding::Storage,
    Binding::Storage,
    Binding::TexelRgba32Uint,
    Binding::Storage,
];
const BINDINGS_SSBO: &[Binding] = &[
    Binding::TexelRgba32Uint,
    Binding::Storage,
    Binding::Storage,
    Binding::Storage,
    Binding::Storage,
    Binding::Storage,
    Binding::Storage,
];

static VARIANTS: [(Precision, &str, &[u8]); 3] = spv_variants!("mlp_fused");
static VARIANTS_WSSBO: [(Precision, &str, &[u8]); 3] = spv_variants!("mlp_fused", "_wssbo");
static TILED: [(Precision, &str, &[u8]); 3] = spv_variants!("mlp_tiled");
static TILED_COOPMAT: (&str, &[u8]) = (
    "mlp_tiled_f16s_coopmat",
    include_bytes!(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/spv/mlp_tiled_f16s_coopmat.spv"
    )),
);
static TILED_CMEMU: (&str, &[u8]) = (
    "mlp_tiled_f16s_cmemu",
    include_bytes!(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/spv/mlp_tiled_f16s_cmemu.spv"
    )),
);
/// x (texel), idx, c, y, saturation counter, w, b: the tiled kernel reads
/// its weights cooperatively, so an SSBO serves (coalesced on a GPU).
const BINDINGS_TILED: &[Binding] = BINDINGS_SSBO;
/// Workgroup size of the tiled kernel on GPUs (4 subgroups of 32) and where
/// fewer invocations are allowed or the device is a CPU.
const TILED_WG: u32 = 128;
const TILED_WG_SMALL: u32 = 64;
/// Tile heights the tiled launcher tries, largest first; the matrix
/// variants need multiples of 16.
const TILE_ROWS: [u32; 7] = [64, 32, 16, 8, 4, 2, 1];
/// Weight-slice depths (inputs per staged slice) the workgroup variant tries.
const SLICES: [u32; 3] = [32, 16, 8];
/// Most rows an invocation of the workgroup variant keeps in registers
/// (16 accumulators each); more tiles than invocations loop instead.
const MAX_RT: u32 = 8;

/// The tiled kernel's module for a variant and precision (`None`: the
/// variant is not the tiled kernel, or the precision has no module).
pub fn tiled_desc(v: MlpVariant, p: Precision) -> Option<KernelDesc> {
    let matrix = |(name, spv): (&'static str, &'static [u8])| KernelDesc {
        name,
        spv,
        bindings: BINDINGS_TILED,
        push_size: PUSH_SIZE,
    };
    match v {
        MlpVariant::Invocation => None,
        MlpVariant::Workgroup => Some(variant_desc(&TILED, p, BINDINGS_TILED, PUSH_SIZE)),
        // The matrix kernels take fp16 in and accumulate in fp32 for both fp16 precisions.
        MlpVariant::CoopMatrix => (p != Precision::F32).then(|| matrix(TILED_COOPMAT)),
        MlpVariant::CoopMatrixEmulated => (p != Precision::F32).then(|| matrix(TILED_CMEMU)),
    }
}

/// Every module of the tiled kernel (for `all_modules`).
pub fn tiled_modules() -> Vec<KernelDesc> {
    let mut v: Vec<KernelDesc> = Precision::ALL
        .iter()
        .filter_map(|&p| tiled_desc(MlpVariant::Workgroup, p))
        .collect();
    v.extend(tiled_desc(MlpVariant::CoopMatrix, Precision::F16Storage));
    v.extend(tiled_desc(
        MlpVariant::CoopMatrixEmulated,
        Precision::F16Storage,
    ));
    v
}

/// How the tiled kernel is shaped for one network on one device.
#[derive(Clone, Copy, Debug)]
struct TiledShape {
    wg: u32,
    /// Widest activation row in shared memory (a multiple of 16).
    amax: u32,
    /// Widest layer output, padded to 16.
    mpmax: u32,
    /// Weight-slice depth (workgroup variant).
    ks: u32,
    /// Tallest tile that fits the device's shared memory.
    tr_max: u32,
    matrix: bool,
}

impl TiledShape {
    /// The shape for `widths` (per-row input, hidden..., output), or `None`
    /// when not even the smallest tile fits in `shared_bytes`.
    fn fit(widths: &[usize], esz: u32, matrix: bool, shared_bytes: u32, wg: u32) -> Option<Self> {
        let nl = widths.len() - 1;
        let r16 = |w: usize| w.next_multiple_of(16) as u32;
        let amax = (0..nl).map(|l| r16(widths[l])).max().unwrap_or(16);
        let mpmax = (0..nl).map(|l| r16(widths[l + 1])).max().unwrap_or(16);
        let candidates = TILE_ROWS
            .iter()
            .copied()
            .filter(|&tr| !matrix || tr % 16 == 0);
        for tr in candidates {
            if matrix {
                // Two activation buffers (rows padded by 8 halves) + a 16 x 16 fp32 scratch per 32 invocations.
                let bytes = 2 * tr * (amax + 8) * 2 + (wg / 32) * 256 * 4;
                if bytes <= shared_bytes {
                    return Some(TiledShape {
                        wg,
                        amax,
                        mpmax,
                        ks: 0,
                        tr_max: tr,
                        matrix,
                    });
                }
            } else {
                for ks in SLICES {
                    let bytes = 2 * tr * amax * esz + ks * mpmax * esz;
                    if bytes <= shared_bytes {
                        return Some(TiledShape {
                            wg,
                            amax,
                            mpmax,
                            ks,
                            tr_max: tr,
                            matrix,
                        });
                    }
                }
            }
        }
        None
    }

    /// (tile rows, rows per invocation) for a dispatch of `items` rows: no
    /// taller than the items need (one light takes the smallest tile).
    fn tile_for(&self, items: usize) -> (u32, u32) {
        let floor = if self.matrix { 16 } else { 1 };
        let need = items.clamp(1, self.tr_max as usize).next_power_of_two() as u32;
        let tr = self.tr_max.min(need.max(floor));
        let blocks = self.mpmax / 16;
        let rt = (tr * blocks)
            .div_ceil(self.wg)
            .next_power_of_two()
            .clamp(1, MAX_RT.min(tr));
        (tr, rt)
    }
}

/// The kernel variant of precision `p` reading its weights through `wb`.
pub fn desc(p: Precision, wb: WeightBinding) -> KernelDesc {
    let (table, bindings) = match wb {
        WeightBinding::Texel => (&VARIANTS, BINDINGS_TEXEL),
        WeightBinding::Storage => (&VARIANTS_WSSBO, BINDINGS_SSBO),
    };
    variant_desc(table, p, bindings, PUSH_SIZE)
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Push {
    n: u32,
    xs: u32,
    ys: u32,
    slope: f32,
}

/// Which rows a dispatch works on.
pub enum Items<'a> {
    /// Every row of x, in order (row i of y from row i of x).
    All,
    /// Only these rows (u32 indices into x and y, e.g. the valid pixels of a
    /// frame); other rows of y are not touched.
    Indexed(&'a IndexList),
}

/// A list of row indices on the device (e.g. the hit pixels of a G-buffer).
///
/// Threads: `Send + Sync`; recording takes `&self` (tests/hygiene.rs).
pub struct IndexList {
    /// The indices (u32).
    pub buffer: Buffer,
    /// How many there are.
    pub len: usize,
}

impl IndexList {
    /// Uploads `indices`.
    pub fn upload(ctx: &Context, indices: &[u32]) -> Result<IndexList> {
        Ok(IndexList {
            buffer: ctx.buffer_from("row-indices", indices)?,
            len: indices.len(),
        })
    }
}

/// An MLP with its weights on the device.
///
/// Threads: `Send + Sync`; recording takes `&self` (tests/hygiene.rs).
pub struct FusedMlp {
    /// The network's shape.
    pub spec: MlpSpec,
    /// Storage and arithmetic precision.
    pub precision: Precision,
    /// Widths the kernel sees: [per-row input, hidden..., output].
    widths: Vec<usize>,
    spec_consts: Vec<(u32, u32)>,
    weights: Buffer,
    biases: Buffer,
    /// Layer-0 bias the kernel reads: b0, or the per-frame light term.
    c: Rows,
    light: Option<Dense>,
    dummy_idx: Buffer,
    saturated: SaturationCounter,
    slope: f32,
    weight_binding: WeightBinding,
    variant: MlpVariant,
    /// The tiled kernel's shape (`None` for the per-invocation kernel).
    tiled: Option<TiledShape>,
}

/// Refuses networks the kernel is not written for; returns the LeakyReLU
/// slope the kernel applies (one for hidden and output layers).
fn check_network(spec: &MlpSpec, precision: Precision, split_first_layer: bool) -> Result<f32> {
    let name = desc(precision, WeightBinding::Texel).name;
    let nl = spec.widths().len() - 1;
    if nl > MAX_LAYERS {
        return Err(Error::arg(
            name,
            format!("{nl} layers; the kernel takes at most {MAX_LAYERS}"),
        ));
    }
    if split_first_layer && spec.inputs.len() < 2 {
        return Err(Error::arg(
            name,
            "the first-layer split needs at least two input segments",
        ));
    }
    if spec.hidden_act != spec.output_act
        && matches!(spec.hidden_act, Activation::LeakyRelu(_))
        && matches!(spec.output_act, Activation::LeakyRelu(_))
        && spec.hidden_act.slope() != spec.output_act.slope()
    {
        return Err(Error::arg(
            name,
            "hidden and output LeakyReLU slopes must be equal",
        ));
    }
    Ok(if matches!(spec.hidden_act, Activation::LeakyRelu(_)) {
        spec.hidden_act.slope()
    } else {
        spec.output_act.slope()
    })
}

/// One layer's weights (row-major, outputs x inputs) and biases.
type Layer = (Vec<f32>, Vec<f32>);

/// The layers the per-row kernel runs (layer 0 without its first `light_w`
/// columns) and, where `light_w > 0`, the one-row fp32 layer of those
/// columns that makes the light term.
fn split_layer0(
    ctx: &Context,
    weights: &MlpWeights,
    full: &[usize],
    light_w: usize,
) -> Result<(Vec<Layer>, Option<Dense>)> {
    let (w0, b0) = &weights.layers[0];
    let (k_full, m0) = (full[0], full[1]);
    let mut layers = weights.layers.clone();
    layers[0].0 = (0..m0)
        .flat_map(|i| w0[i * k_full + light_w..(i + 1) * k_full].iter().copied())
        .collect();
    if light_w == 0 {
        return Ok((layers, None));
    }
    let wl: Vec<f32> = (0..m0)
        .flat_map(|i| w0[i * k_full..i * k_full + light_w].iter().copied())
        .collect();
    let shape = DenseShape {
        k: light_w,
        m: m0,
        act: Activation::None,
    };
    let light = Dense::new(ctx, shape, &wl, b0, Precision::F32)?;
    Ok((layers, Some(light)))
}

/// Which kernel takes a network of per-row `widths`: the variant asked for,
/// or the next one where the network does not fit it (no fp32 matrix
/// kernel; a tile must fit the device's shared memory).
fn kernel_for(
    caps: &Capabilities,
    variant: MlpVariant,
    precision: Precision,
    widths: &[usize],
) -> (MlpVariant, Option<TiledShape>) {
    let wg = if caps.is_cpu() || caps.limits.max_workgroup_invocations < TILED_WG {
        TILED_WG_SMALL
    } else {
        TILED_WG
    };
    let shared = caps.limits.max_shared_memory;
    let esz = if precision == Precision::F32 { 4 } else { 2 };
    let matrix_fit = (precision != Precision::F32
        && matches!(
            variant,
            MlpVariant::CoopMatrix | MlpVariant::CoopMatrixEmulated
        ))
    .then(|| TiledShape::fit(widths, 2, true, shared, wg))
    .flatten();
    match (matrix_fit, variant) {
        (Some(t), v) => (v, Some(t)),
        (None, MlpVariant::Invocation) => (MlpVariant::Invocation, None),
        (None, _) => match TiledShape::fit(widths, esz, false, shared, wg) {
            Some(t) => (MlpVariant::Workgroup, Some(t)),
            None => (MlpVariant::Invocation, None),
        },
    }
}

/// The weights layer after layer, as the kernels read them: blocks of 16
/// outputs x K8 inputs (the per-invocation and workgroup kernels), or W^T
/// [K16][MP] row-major (the matrix kernels); and the biases of layers 1..
/// padded to blocks (layer 0's bias is in the light term `c`).
fn pack_layers(layers: &[Layer], widths: &[usize], matrix: bool) -> (Vec<f32>, Vec<f32>) {
    let mut wt: Vec<f32> = Vec::new();
    let mut bt: Vec<f32> = Vec::new();
    for (l, (w, b)) in layers.iter().enumerate() {
        let (k, m) = (widths[l], widths[l + 1]);
        let mp = m.next_multiple_of(BLOCK);
        let start = wt.len();
        if matrix {
            let k16 = k.next_multiple_of(16);
            wt.resize(start + k16 * mp, 0.0);
            for mi in 0..m {
                for ki in 0..k {
                    wt[start + ki * mp + mi] = w[mi * k + ki];
                }
            }
        } else {
            let k8 = k.next_multiple_of(8);
            wt.resize(start + k8 * mp, 0.0);
            for mi in 0..m {
                let (blk, col) = (mi / BLOCK, mi % BLOCK);
                for ki in 0..k {
                    wt[start + blk * k8 * BLOCK + ki * BLOCK + col] = w[mi * k + ki];
                }
            }
        }
        if l > 0 {
            let s = bt.len();
            bt.resize(s + mp, 0.0);
            bt[s..s + m].copy_from_slice(b);
        }
    }
    bt.resize(bt.len().max(8), 0.0);
    (wt, bt)
}

/// The shader's specialization constants: layer count, widths, activations
/// and the widest hidden layer (in blocks of 16).
fn spec_constants(spec: &MlpSpec, widths: &[usize], nl: usize) -> Vec<(u32, u32)> {
    let hmax = widths[1..nl]
        .iter()
        .map(|w| w.next_multiple_of(BLOCK))
        .max()
        .unwrap_or(BLOCK);
    let mut spec_consts = vec![(1, nl as u32)];
    for i in 0..=MAX_LAYERS {
        spec_consts.push((2 + i as u32, widths.get(i).copied().unwrap_or(8) as u32));
    }
    spec_consts.push((8, spec.hidden_act.code()));
    spec_consts.push((9, spec.output_act.code()));
    spec_consts.push((10, hmax as u32));
    spec_consts
}

/// A texel buffer where the per-invocation kernel's weights fit one, else a
/// storage buffer; an error where they fit neither.
fn weight_binding_for(
    ctx: &Context,
    spec: &MlpSpec,
    weights: &Buffer,
    per_invocation: bool,
) -> Result<WeightBinding> {
    let lim = *ctx.limits();
    if per_invocation && weights.size() <= lim.max_texel_buffer_elements * 16 {
        Ok(WeightBinding::Texel)
    } else if weights.size() <= lim.max_storage_buffer_range {
        Ok(WeightBinding::Storage)
    } else {
        Err(Error::Limit {
            what: format!("the weights of {} ({} bytes)", spec.name, weights.size()),
            limit_name: "maxStorageBufferRange",
            limit: lim.max_storage_buffer_range,
        })
    }
}

impl FusedMlp {
    /// Uploads `weights` for `spec`. With `split_first_layer`, input segment 0
    /// (the light latent) is taken out of the per-row kernel: call
    /// [`FusedMlp::record_light`] once per frame before [`FusedMlp::record`],
    /// and give `record` rows of the remaining segments only.
    ///
    /// The kernel shape is the device's choice ([`MlpVariant::for_device`]);
    /// see [`FusedMlp::with_variant`].
    pub fn new(
        ctx: &Context,
        spec: &MlpSpec,
        weights: &MlpWeights,
        precision: Precision,
        split_first_layer: bool,
    ) -> Result<FusedMlp> {
        let v = MlpVariant::for_device(ctx.caps());
        Self::with_variant(ctx, spec, weights, precision, split_first_layer, v)
    }

    /// [`FusedMlp::new`] with the kernel shape given. A variant the device
    /// cannot run is an error; one that cannot take this network here (the
    /// matrix kernels at fp32, a tile that does not fit the device's shared
    /// memory) falls back to the next: coopmat → workgroup → invocation.
    /// [`FusedMlp::variant`] says which one runs.
    pub fn with_variant(
        ctx: &Context,
        spec: &MlpSpec,
        weights: &MlpWeights,
        precision: Precision,
        split_first_layer: bool,
        variant: MlpVariant,
    ) -> Result<FusedMlp> {
        let net = Self::upload(ctx, spec, weights, precision, split_first_layer, variant)?;
        // The large-batch pipeline now, so that interface errors surface here.
        net.pipeline(ctx, usize::MAX, false)?;
        Ok(net)
    }

    /// [`FusedMlp::with_variant`] without building the per-row kernel's
    /// pipeline: for users of the weights and the light term alone (an
    /// engine's own shader, [`crate::shade::ShaderNet`]).
    pub(crate) fn upload(
        ctx: &Context,
        spec: &MlpSpec,
        weights: &MlpWeights,
        precision: Precision,
        split_first_layer: bool,
        variant: MlpVariant,
    ) -> Result<FusedMlp> {
        weights.check(spec)?;
        if let Some(why) = variant.unsupported_reason(ctx.caps()) {
            return Err(Error::Unsupported {
                device: ctx.caps().device_name.clone(),
                why: format!("the {} MLP variant: {why}", variant.name()),
            });
        }
        let slope = check_network(spec, precision, split_first_layer)?;
        let full = spec.widths();
        let nl = full.len() - 1;
        let light_w = if split_first_layer { spec.inputs[0] } else { 0 };
        let mut widths = full.clone();
        widths[0] -= light_w;
        let (layers, light) = split_layer0(ctx, weights, &full, light_w)?;
        let c = Rows::upload(
            ctx,
            "mlp.c",
            &weights.layers[0].1,
            1,
            full[1],
            Precision::F32,
        )?;
        let (variant, tiled) = kernel_for(ctx.caps(), variant, precision, &widths);
        let matrix = tiled.is_some_and(|t| t.matrix);
        let (wt, bt) = pack_layers(&layers, &widths, matrix);
        let stored = if matrix {
            Precision::F16Storage
        } else {
            precision
        };
        let weights_buf = buffer_in(ctx, "mlp.w", &wt, stored)?;
        let biases = buffer_in(ctx, "mlp.b", &bt, stored)?;
        let weight_binding = weight_binding_for(ctx, spec, &weights_buf, tiled.is_none())?;
        let spec_consts = spec_constants(spec, &widths, nl);
        let net = FusedMlp {
            spec: spec.clone(),
            precision,
            widths,
            spec_consts,
            weights: weights_buf,
            biases,
            c,
            light,
            dummy_idx: ctx.create_buffer("mlp.idx-unused", 16)?,
            saturated: SaturationCounter::new(ctx)?,
            slope,
            weight_binding,
            variant,
            tiled,
        };
        Ok(net)
    }

    /// What the per-invocation kernel reads, in its layout: the packed
    /// weights, the biases of layers 1.., and the layer-0 bias (the light
    /// term with the split); `None` for the tiled kernels, whose layout
    /// differs.
    pub(crate) fn invocation_buffers(&self) -> Option<(&Buffer, &Buffer, &Rows)> {
        self.tiled
            .is_none()
            .then_some((&self.weights, &self.biases, &self.c))
    }

    /// Widths the kernel sees: [per-row input, hidden..., output].
    pub(crate) fn kernel_widths(&self) -> &[usize] {
        &self.widths
    }

    /// The LeakyReLU slope the kernel applies.
    pub(crate) fn slope(&self) -> f32 {
        self.slope
    }

    /// The kernel shape that runs this network.
    pub fn variant(&self) -> MlpVariant {
        self.variant
    }

    /// Values saturated on store (hidden or output) since the last call,
    /// including the light term's (see [`SaturationCounter`]).
    pub fn take_saturated(&self, ctx: &Context) -> Result<u32> {
        let light = match &self.light {
            Some(l) => l.take_saturated(ctx)?,
            None => 0,
        };
        Ok(light + self.saturated.take(ctx)?)
    }

    /// Whether the weights are bound as a texel or a storage buffer.
    pub fn weight_binding(&self) -> WeightBinding {
        self.weight_binding
    }

    /// Per-row input width (the input segments after the split).
    pub fn row_input_width(&self) -> usize {
        self.widths[0]
    }

    /// The kernel variant's name (the profile label).
    pub fn name(&self) -> &'static str {
        match tiled_desc(self.variant, self.precision) {
            Some(d) => d.name,
            None => desc(self.precision, self.weight_binding).name,
        }
    }

    /// The pipeline for `items` work items: the largest kernel shape that
    /// still gives [`MIN_GROUPS`] workgroups, else the smallest.
    fn pipeline(
        &self,
        ctx: &Context,
        items: usize,
        indexed: bool,
    ) -> Result<(Arc<Pipeline>, usize)> {
        if let Some(t) = &self.tiled {
            let tile = t.tile_for(items);
            let p = tiled_pipeline(
                ctx,
                self.variant,
                self.precision,
                &self.spec_consts,
                t,
                tile,
                indexed,
            )?;
            return Ok((p, tile.0 as usize));
        }
        let cfg = CONFIGS
            .iter()
            .copied()
            .find(|&(wg, r)| items.div_ceil((wg * r) as usize) >= MIN_GROUPS)
            .unwrap_or(CONFIGS[CONFIGS.len() - 1]);
        let p = pipeline_for(
            ctx,
            self.precision,
            self.weight_binding,
            &self.spec_consts,
            cfg,
            indexed,
        )?;
        Ok((p, (cfg.0 * cfg.1) as usize))
    }

    /// Rows per workgroup of the largest kernel shape this network uses.
    fn max_rows_per_group(&self) -> usize {
        match &self.tiled {
            Some(t) => t.tr_max as usize,
            None => (CONFIGS[0].0 * CONFIGS[0].1) as usize,
        }
    }

    /// Whether the first layer is split (the light term is per frame).
    pub fn is_split(&self) -> bool {
        self.light.is_some()
    }

    /// Records the per-frame light term `c = W_L z_L + b0` from `z_light`
    /// (one row, fp32, input segment 0), followed by the barrier
    /// [`FusedMlp::record`] needs.
    pub fn record_light(&self, rec: &mut Recorder<'_>, z_light: &Rows) -> Result<()> {
        let light = self.light.as_ref().ok_or_else(|| {
            Error::arg(
                self.name(),
                "record_light on a network built without the first-layer split",
            )
        })?;
        if z_light.n != 1 {
            return Err(Error::arg(
                self.name(),
                format!("the light latent has {} rows, not 1", z_light.n),
            ));
        }
        light.record(rec, z_light, &self.c)?;
        rec.compute_barrier();
        Ok(())
    }

    /// Records the network over `items` of `x` (rows of the per-row input
    /// width), writing rows of y (output width).
    pub fn record(
        &self,
        rec: &mut Recorder<'_>,
        x: &Rows,
        y: &Rows,
        items: Items<'_>,
    ) -> Result<()> {
        let name = self.name();
        let (win, wout) = (self.widths[0], *self.widths.last().expect("layers"));
        Rows::check_io(name, x, y, win, wout, self.precision)?;
        let ctx = rec.context();
        let lim = *ctx.limits();
        let push = |n: usize| Push {
            n: n as u32,
            xs: x.stride as u32,
            ys: y.stride as u32,
            slope: self.slope,
        };
        // Rows one dispatch may take: maxComputeWorkGroupCount.x workgroups
        // of the largest shape (smaller dispatches use smaller shapes).
        let max_items = lim.max_workgroup_count[0] as usize * self.max_rows_per_group();
        let dispatch =
            |rec: &mut Recorder<'_>, bufs: &[crate::vk::BufferRange], n: usize, indexed: bool| {
                let (pipe, rows_per_group) = self.pipeline(rec.context(), n, indexed)?;
                let groups = n.div_ceil(rows_per_group) as u32;
                rec.dispatch(
                    &pipe,
                    name,
                    bufs,
                    bytemuck::bytes_of(&push(n)),
                    [groups, 1, 1],
                )
            };
        match items {
            Items::Indexed(list) => {
                if list.len == 0 {
                    return Ok(());
                }
                // Index sub-ranges start at multiples of the offset alignment.
                let align = (lim.min_storage_buffer_offset_alignment as usize / 4).max(1);
                let per_dispatch = (max_items / align * align).max(align);
                let mut i0 = 0;
                while i0 < list.len {
                    let n = per_dispatch.min(list.len - i0);
                    if i0 > 0 {
                        rec.compute_barrier();
                    }
                    // Indices may point anywhere: x and y are bound whole.
                    let bufs = [
                        x.buffer.range(0, x.n as u64 * x.row_bytes())?,
                        list.buffer.range(i0 as u64 * 4, n as u64 * 4)?,
                        self.c.buffer.whole(),
                        y.buffer.range(0, y.n as u64 * y.row_bytes())?,
                        self.saturated.binding(),
                        self.weights.whole(),
                        self.biases.whole(),
                    ];
                    dispatch(rec, &bufs, n, true)?;
                    i0 += n;
                }
                Ok(())
            }
            Items::All => {
                if x.n == 0 {
                    return Ok(());
                }
                let chunk = Rows::texel_to_storage_chunk(&lim, x, y, max_items)?;
                let mut r0 = 0;
                while r0 < x.n {
                    let n = chunk.min(x.n - r0);
                    if r0 > 0 {
                        // Every dispatch adds to the saturation counter.
                        rec.compute_barrier();
                    }
                    let bufs = [
                        x.buffer
                            .range(r0 as u64 * x.row_bytes(), n as u64 * x.row_bytes())?,
                        self.dummy_idx.whole(),
                        self.c.buffer.whole(),
                        y.buffer
                            .range(r0 as u64 * y.row_bytes(), n as u64 * y.row_bytes())?,
                        self.saturated.binding(),
                        self.weights.whole(),
                        self.biases.whole(),
                    ];
                    dispatch(rec, &bufs, n, false)?;
                    r0 += n;
                }
                Ok(())
            }
        }
    }
}

fn pipeline_for(
    ctx: &Context,
    p: Precision,
    wb: WeightBinding,
    shape: &[(u32, u32)],
    (wg, rows): (u32, u32),
    indexed: bool,
) -> Result<Arc<Pipeline>> {
    let mut spec = shape.to_vec();
    spec.extend([(0, wg), (11, indexed as u32), (12, rows)]);
    ctx.pipeline(&desc(p, wb), &spec)
}

fn tiled_pipeline(
    ctx: &Context,
    v: MlpVariant,
    p: Precision,
    shape: &[(u32, u32)],
    t: &TiledShape,
    (tr, rt): (u32, u32),
    indexed: bool,
) -> Result<Arc<Pipeline>> {
    let desc = tiled_desc(v, p).expect("a tiled variant");
    let mut spec = shape.to_vec();
    spec.extend([
        (0, t.wg),
        (11, indexed as u32),
        (12, tr),
        (13, t.amax),
        (14, rt),
        (15, t.ks.max(8)),
        (16, t.mpmax),
    ]);
    ctx.pipeline(&desc, &spec)
}
