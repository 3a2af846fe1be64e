//! What a kernel is before a device runs it: its description (SPIR-V,
//! bindings, push constants), naga's reflection of the module and the
//! interface check against it, the pipeline object a context caches, and
//! the on-disk pipeline cache. Nothing here needs a context.

use std::io::Write;
use std::path::{Path, PathBuf};

use ash::vk;

use crate::error::{Error, Result};

/// The Rust side of one kernel variant: what its launcher binds and pushes.
/// Bindings are 0..n-1 in set 0, in the order inputs, outputs, weights,
/// biases (docs/architecture.md, "Kernel conventions").
#[derive(Clone, Copy, Debug)]
pub struct KernelDesc {
    /// Kernel variant name, e.g. `dense_f16s` (also the profile label).
    pub name: &'static str,
    /// The SPIR-V module.
    pub spv: &'static [u8],
    /// Its bindings in order.
    pub bindings: &'static [Binding],
    /// Push-constant block size in bytes (0 for none).
    pub push_size: u32,
}

/// The kind of one descriptor binding.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Binding {
    /// `buffer` block (SSBO).
    Storage,
    /// `uniform` block (UBO): at most maxUniformBufferRange bytes, but on
    /// lavapipe loads at lane-uniform offsets are single scalar loads.
    Uniform,
    /// `usamplerBuffer` over a `R32G32B32A32_UINT` view: one fetch returns a
    /// uvec4 (8 halves). On lavapipe a texel fetch is a plain gather, about 2x
    /// cheaper than an SSBO load at a lane-varying address (docs/architecture.md,
    /// "Why the kernels are shaped for lavapipe").
    TexelRgba32Uint,
}

impl Binding {
    pub(crate) fn descriptor_type(self) -> vk::DescriptorType {
        match self {
            Binding::Storage => vk::DescriptorType::STORAGE_BUFFER,
            Binding::Uniform => vk::DescriptorType::UNIFORM_BUFFER,
            Binding::TexelRgba32Uint => vk::DescriptorType::UNIFORM_TEXEL_BUFFER,
        }
    }
}

/// Specialization constants: (constant_id, 32-bit value).
pub type SpecConstants = Vec<(u32, u32)>;

#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub(crate) struct PipelineKey {
    pub(crate) name: &'static str,
    pub(crate) spv: usize,
    pub(crate) spec: SpecConstants,
}

/// A compute pipeline; created once per (kernel, specialization) and cached
/// in the context.
pub struct Pipeline {
    pub(crate) name: &'static str,
    pub(crate) pipeline: vk::Pipeline,
    pub(crate) layout: vk::PipelineLayout,
    pub(crate) set_layout: vk::DescriptorSetLayout,
    pub(crate) bindings: &'static [Binding],
    pub(crate) push_size: u32,
    pub(crate) push_descriptor: bool,
}

impl Pipeline {
    /// The kernel variant's name.
    pub fn name(&self) -> &'static str {
        self.name
    }
    /// # Safety
    /// Only from Shared::drop, with the device idle.
    pub(crate) unsafe fn destroy(&self, device: &ash::Device) {
        // SAFETY: caller guarantees the device is idle and these are ours.
        unsafe {
            device.destroy_pipeline(self.pipeline, None);
            device.destroy_pipeline_layout(self.layout, None);
            device.destroy_descriptor_set_layout(self.set_layout, None);
        }
    }
}

/// What naga reads off a module: buffer bindings of set 0 (sorted by
/// binding number), anything else it binds, and the push-constant block size.
#[derive(Debug, PartialEq, Eq)]
pub struct Reflection {
    /// Buffer bindings of set 0, by binding number.
    pub buffer_bindings: Vec<(u32, Binding)>,
    /// Other bindings: (set, binding, kind).
    pub other_bindings: Vec<(u32, u32, String)>,
    /// Push-constant block size in bytes.
    pub push_size: u32,
}

/// Reflects a SPIR-V module with naga.
pub fn reflect(name: &str, spv: &[u8]) -> Result<Reflection> {
    let iface = |why: String| Error::KernelInterface {
        kernel: name.to_string(),
        why,
    };
    let words = for_reflection(spv).ok_or_else(|| iface("not a SPIR-V module".into()))?;
    let module =
        naga::front::spv::Frontend::new(words.into_iter(), &naga::front::spv::Options::default())
            .parse()
            .map_err(|e| iface(format!("naga cannot parse the SPIR-V: {e}")))?;
    if !module
        .entry_points
        .iter()
        .any(|e| e.name == "main" && e.stage == naga::ShaderStage::Compute)
    {
        return Err(iface("no compute entry point `main`".into()));
    }
    let mut r = Reflection {
        buffer_bindings: Vec::new(),
        other_bindings: Vec::new(),
        push_size: 0,
    };
    for (_, g) in module.global_variables.iter() {
        match (&g.space, &g.binding) {
            (naga::AddressSpace::Storage { .. }, Some(b)) if b.group == 0 => {
                r.buffer_bindings.push((b.binding, Binding::Storage))
            }
            (naga::AddressSpace::Uniform, Some(b)) if b.group == 0 => {
                r.buffer_bindings.push((b.binding, Binding::Uniform))
            }
            // A texel buffer, seen by naga as the 1D image `for_reflection` made of it.
            (naga::AddressSpace::Handle, Some(b))
                if b.group == 0
                    && matches!(
                        module.types[g.ty].inner,
                        naga::TypeInner::Image {
                            dim: naga::ImageDimension::D1,
                            arrayed: false,
                            class: naga::ImageClass::Sampled {
                                kind: naga::ScalarKind::Uint,
                                multi: false
                            },
                        }
                    ) =>
            {
                r.buffer_bindings
                    .push((b.binding, Binding::TexelRgba32Uint))
            }
            (naga::AddressSpace::Immediate, _) => {
                r.push_size = module.types[g.ty].inner.size(module.to_ctx());
            }
            (space, Some(b)) => r
                .other_bindings
                .push((b.group, b.binding, format!("{space:?}"))),
            _ => {}
        }
    }
    r.buffer_bindings.sort_unstable_by_key(|b| b.0);
    Ok(r)
}

/// The SPIR-V opcodes, decorations, capabilities and enumerants that the
/// rewrite for reflection reads.
mod op {
    pub(super) const OP_CAPABILITY: u32 = 17;
    pub(super) const OP_TYPE_BOOL: u32 = 20;
    pub(super) const OP_TYPE_INT: u32 = 21;
    pub(super) const OP_TYPE_IMAGE: u32 = 25;
    pub(super) const OP_CONSTANT_TRUE: u32 = 41;
    pub(super) const OP_CONSTANT: u32 = 43;
    pub(super) const OP_CONSTANT_NULL: u32 = 46;
    pub(super) const OP_DECORATE: u32 = 71;
    pub(super) const DECORATION_SPEC_ID: u32 = 1;
    pub(super) const OP_SPEC_CONSTANT_TRUE: u32 = 48;
    pub(super) const OP_SPEC_CONSTANT_FALSE: u32 = 49;
    pub(super) const OP_SPEC_CONSTANT: u32 = 50;
    pub(super) const OP_SPEC_CONSTANT_COMPOSITE: u32 = 51;
    pub(super) const OP_SPEC_CONSTANT_OP: u32 = 52;
    pub(super) const OP_UNDEF: u32 = 1;
    pub(super) const OP_MEMORY_MODEL: u32 = 14;
    pub(super) const OP_LOAD: u32 = 61;
    pub(super) const OP_STORE: u32 = 62;
    pub(super) const MEMORY_MODEL_GLSL450: u32 = 1;
    pub(super) const MEMORY_MODEL_VULKAN: u32 = 3;
    pub(super) const CAP_VULKAN_MEMORY_MODEL: u32 = 5345;
    pub(super) const OP_EXTENSION: u32 = 10;
    pub(super) const OP_TYPE_VECTOR: u32 = 23;
    pub(super) const OP_CONSTANT_COMPOSITE: u32 = 44;
    pub(super) const OP_COMPOSITE_CONSTRUCT: u32 = 80;
    pub(super) const CAP_COOP_MATRIX_NV: u32 = 5357;
    pub(super) const OP_TYPE_COOP_MATRIX_NV: u32 = 5358;
    pub(super) const OP_COOP_MATRIX_LOAD_NV: u32 = 5359;
    pub(super) const OP_COOP_MATRIX_STORE_NV: u32 = 5360;
    pub(super) const OP_COOP_MATRIX_MUL_ADD_NV: u32 = 5361;
    pub(super) const OP_COOP_MATRIX_LENGTH_NV: u32 = 5362;
    pub(super) const DIM_1D: u32 = 0;
    pub(super) const DIM_BUFFER: u32 = 5;
    pub(super) const CAP_SAMPLED_1D: u32 = 43;
    pub(super) const CAP_IMAGE_1D: u32 = 44;
    pub(super) const CAP_SAMPLED_BUFFER: u32 = 46;
    pub(super) const CAP_IMAGE_BUFFER: u32 = 47;
}

/// The module's words rewritten for naga, whose SPIR-V front end lacks two
/// things nbf's kernels use; neither changes the interface that is reflected:
/// - specialization constants: `OpSpecConstant{,True,False,Composite}`
///   become the plain constants with their default values (their SpecId
///   decorations are dropped), and
///   `OpSpecConstantOp` (glslang emits it for `gl_WorkGroupSize.x`, for
///   arithmetic on specialization constants and for array sizes computed
///   from them) becomes a constant of the same type and id: 1 for integers
///   (a valid array size), true for booleans, null otherwise;
/// - texel buffers (`Dim Buffer` images, capabilities SampledBuffer and
///   ImageBuffer) become 1D images, which reflection maps back to
///   [`Binding::TexelRgba32Uint`] (only `utextureBuffer` is accepted there);
/// - cooperative matrices (SPV_NV_cooperative_matrix, which naga does not
///   know): the extension and its capability are dropped, matrix types
///   become 4-vectors of their component type, matrix loads and products
///   undefined values of that type, matrix stores nothing, and matrix
///   constants null; the Vulkan memory model they need becomes GLSL450,
///   without its capability and the memory operands of loads and stores.
///   Only function bodies change: the bindings, their types and the push
///   constants are the module's own.
fn for_reflection(spv: &[u8]) -> Option<Vec<u32>> {
    if !spv.len().is_multiple_of(4) || spv.len() < 20 {
        return None;
    }
    let words: Vec<u32> = spv
        .chunks_exact(4)
        .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    if words[0] != 0x0723_0203 {
        return None;
    }
    let mut rewrite = ReflectionRewrite::default();
    let mut out = words[..5].to_vec();
    let mut i = 5;
    while i < words.len() {
        let count = (words[i] >> 16) as usize;
        if count == 0 || i + count > words.len() {
            return None;
        }
        rewrite.push(&words[i..i + count], &mut out);
        i += count;
    }
    Some(out)
}

/// The types [`for_reflection`] has seen so far: integer widths, booleans
/// and cooperative-matrix types, by result id.
#[derive(Default)]
struct ReflectionRewrite {
    int_width: std::collections::HashMap<u32, u32>,
    bools: std::collections::HashSet<u32>,
    matrices: std::collections::HashSet<u32>,
}

impl ReflectionRewrite {
    /// Appends the instruction `w` (all its words) to `out`, rewritten.
    fn push(&mut self, w: &[u32], out: &mut Vec<u32>) {
        use op::*;
        let (op, count) = (w[0] & 0xffff, w.len());
        match op {
            OP_TYPE_INT if count >= 3 => {
                self.int_width.insert(w[1], w[2]);
            }
            OP_TYPE_BOOL if count >= 2 => {
                self.bools.insert(w[1]);
            }
            _ => {}
        }
        let at = out.len();
        self.rewrite(w, out);
        // OpSpecConstant{True,False,,Composite} (48..51) -> OpConstant{True,False,,Composite} (41..44).
        if matches!(
            op,
            OP_SPEC_CONSTANT_TRUE
                | OP_SPEC_CONSTANT_FALSE
                | OP_SPEC_CONSTANT
                | OP_SPEC_CONSTANT_COMPOSITE
        ) {
            out[at] = (out[at] & 0xffff_0000) | (op - 7);
        }
        if op == OP_TYPE_IMAGE && count >= 4 && out[at + 3] == DIM_BUFFER {
            out[at + 3] = DIM_1D;
        }
        if op == OP_CAPABILITY && count == 2 && out.len() > at {
            match out[at + 1] {
                CAP_SAMPLED_BUFFER => out[at + 1] = CAP_SAMPLED_1D,
                CAP_IMAGE_BUFFER => out[at + 1] = CAP_IMAGE_1D,
                _ => {}
            }
        }
    }

    /// The instruction `w` as reflection takes it: dropped, replaced, cut
    /// short or kept (see [`for_reflection`]).
    fn rewrite(&mut self, w: &[u32], out: &mut Vec<u32>) {
        use op::*;
        let (op, count) = (w[0] & 0xffff, w.len());
        let ext_name = |w: &[u32]| -> Vec<u8> {
            w.iter()
                .flat_map(|x| x.to_le_bytes())
                .take_while(|&b| b != 0)
                .collect()
        };
        if op == OP_DECORATE && count >= 3 && w[2] == DECORATION_SPEC_ID {
            // Dropped with the specialization: the constants are plain now.
        } else if (op == OP_EXTENSION && ext_name(&w[1..]) == b"SPV_NV_cooperative_matrix")
            || (op == OP_CAPABILITY
                && count == 2
                && matches!(w[1], CAP_COOP_MATRIX_NV | CAP_VULKAN_MEMORY_MODEL))
            || op == OP_COOP_MATRIX_STORE_NV
        {
            // Cooperative matrices: dropped (see for_reflection).
        } else if op == OP_TYPE_COOP_MATRIX_NV && count >= 3 {
            self.matrices.insert(w[1]);
            out.extend_from_slice(&[(4 << 16) | OP_TYPE_VECTOR, w[1], w[2], 4]);
        } else if matches!(
            op,
            OP_COOP_MATRIX_LOAD_NV | OP_COOP_MATRIX_MUL_ADD_NV | OP_COOP_MATRIX_LENGTH_NV
        ) && count >= 3
            || (op == OP_COMPOSITE_CONSTRUCT && count >= 3 && self.matrices.contains(&w[1]))
        {
            out.extend_from_slice(&[(3 << 16) | OP_UNDEF, w[1], w[2]]);
        } else if op == OP_MEMORY_MODEL && count == 3 && w[2] == MEMORY_MODEL_VULKAN {
            out.extend_from_slice(&[w[0], w[1], MEMORY_MODEL_GLSL450]);
        } else if (op == OP_LOAD && count > 4) || (op == OP_STORE && count > 3) {
            let keep = if op == OP_LOAD { 4 } else { 3 };
            out.push(((keep as u32) << 16) | op);
            out.extend_from_slice(&w[1..keep]);
        } else if op == OP_CONSTANT_COMPOSITE && count >= 3 && self.matrices.contains(&w[1]) {
            out.extend_from_slice(&[(3 << 16) | OP_CONSTANT_NULL, w[1], w[2]]);
        } else if op == OP_SPEC_CONSTANT_OP && count >= 4 {
            let (ty, id) = (w[1], w[2]);
            match self.int_width.get(&ty) {
                Some(64) => out.extend_from_slice(&[(5 << 16) | OP_CONSTANT, ty, id, 1, 0]),
                Some(_) => out.extend_from_slice(&[(4 << 16) | OP_CONSTANT, ty, id, 1]),
                None if self.bools.contains(&ty) => {
                    out.extend_from_slice(&[(3 << 16) | OP_CONSTANT_TRUE, ty, id])
                }
                None => out.extend_from_slice(&[(3 << 16) | OP_CONSTANT_NULL, ty, id]),
            }
        } else {
            out.extend_from_slice(w);
        }
    }
}

/// Checks a kernel's Rust description against the module.
pub fn check_interface(desc: &KernelDesc) -> Result<()> {
    let r = reflect(desc.name, desc.spv)?;
    let iface = |why: String| Error::KernelInterface {
        kernel: desc.name.to_string(),
        why,
    };
    if !r.other_bindings.is_empty() {
        return Err(iface(format!(
            "the module has bindings the launcher does not bind: {:?} (only storage and uniform buffers in set 0 are supported)",
            r.other_bindings
        )));
    }
    let expect: Vec<(u32, Binding)> = desc
        .bindings
        .iter()
        .enumerate()
        .map(|(i, &b)| (i as u32, b))
        .collect();
    if r.buffer_bindings != expect {
        return Err(iface(format!(
            "the launcher binds {expect:?} but the module declares {:?}",
            r.buffer_bindings
        )));
    }
    if r.push_size != desc.push_size {
        return Err(iface(format!(
            "the launcher pushes {} bytes of push constants but the module's block is {} bytes",
            desc.push_size, r.push_size
        )));
    }
    Ok(())
}

fn cache_file(dir: &Path, uuid: &[u8; 16]) -> std::path::PathBuf {
    let hex: String = uuid.iter().map(|b| format!("{b:02x}")).collect();
    dir.join(format!("nbf-pipelines-{hex}.bin"))
}

/// Creates the VkPipelineCache, seeded from disk when a file for this
/// device's pipelineCacheUUID exists and its header matches.
/// (and the file it is kept in, when `dir` is given).
pub(crate) fn create_cache(
    device: &ash::Device,
    uuid: &[u8; 16],
    dir: Option<&Path>,
) -> Result<(vk::PipelineCache, Option<PathBuf>)> {
    let mut initial = Vec::new();
    let path = dir.map(|d| cache_file(d, uuid));
    if let Some(path) = &path
        && let Ok(bytes) = std::fs::read(path)
    {
        // Header (VkPipelineCacheHeaderVersionOne): length, version, vendor, device, uuid.
        if bytes.len() >= 32 && bytes[16..32] == *uuid {
            initial = bytes;
        }
    }
    let ci = vk::PipelineCacheCreateInfo::default().initial_data(&initial);
    // SAFETY: valid create info; the driver validates the data it is given.
    let cache = match unsafe { device.create_pipeline_cache(&ci, None) } {
        Ok(c) => c,
        // A rejected cache file is not fatal: start empty.
        Err(_) if !initial.is_empty() => unsafe {
            device
                .create_pipeline_cache(&vk::PipelineCacheCreateInfo::default(), None)
                .map_err(Error::vk("vkCreatePipelineCache"))?
        },
        Err(e) => {
            return Err(Error::Vk {
                call: "vkCreatePipelineCache",
                result: e,
            });
        }
    };
    Ok((cache, path))
}

/// Writes the cache atomically (temporary file, then rename). Best effort:
/// a failure to write a cache must not fail the caller's work.
pub(crate) fn save_cache(device: &ash::Device, cache: vk::PipelineCache, path: Option<&Path>) {
    let Some(path) = path else { return };
    if cache == vk::PipelineCache::null() {
        return;
    }
    // SAFETY: live cache.
    let Ok(data) = (unsafe { device.get_pipeline_cache_data(cache) }) else {
        return;
    };
    if let Some(dir) = path.parent() {
        let _ = std::fs::create_dir_all(dir);
    }
    let tmp = path.with_extension(format!("tmp{}", std::process::id()));
    let ok = std::fs::File::create(&tmp)
        .and_then(|mut f| f.write_all(&data).and_then(|_| f.sync_all()))
        .and_then(|_| std::fs::rename(&tmp, path));
    if ok.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
}
