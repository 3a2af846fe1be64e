//! Compute pipelines from embedded SPIR-V: specialization constants, an
//! interface check against naga's reflection of the module, push-descriptor
//! or pooled descriptor-set layouts, and an on-disk pipeline cache.

use std::io::Write;
use std::path::Path;
use std::sync::Arc;

use ash::vk;

use super::context::{Context, Shared};
use crate::error::{Error, Result};

/// The Rust side of one kernel variant: what its launcher binds and pushes.
/// Bindings are 0..n-1 in set 0, in the order inputs, outputs, weights,
/// biases (docs/architecture.md, "Kernel conventions").
#[derive(Clone, Copy, Debug)]
pub struct KernelDesc {
    /// Kernel variant name, e.g. `dense_f16s` (also the profile label).
    pub name: &'static str,
    pub spv: &'static [u8],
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
    name: &'static str,
    spv: usize,
    spec: SpecConstants,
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
    pub buffer_bindings: Vec<(u32, Binding)>,
    pub other_bindings: Vec<(u32, u32, String)>,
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
///   [`Binding::TexelRgba32Uint`] (only `utextureBuffer` is accepted there).
fn for_reflection(spv: &[u8]) -> Option<Vec<u32>> {
    const OP_CAPABILITY: u32 = 17;
    const OP_TYPE_BOOL: u32 = 20;
    const OP_TYPE_INT: u32 = 21;
    const OP_TYPE_IMAGE: u32 = 25;
    const OP_CONSTANT_TRUE: u32 = 41;
    const OP_CONSTANT: u32 = 43;
    const OP_CONSTANT_NULL: u32 = 46;
    const OP_DECORATE: u32 = 71;
    const DECORATION_SPEC_ID: u32 = 1;
    const OP_SPEC_CONSTANT_TRUE: u32 = 48;
    const OP_SPEC_CONSTANT_FALSE: u32 = 49;
    const OP_SPEC_CONSTANT: u32 = 50;
    const OP_SPEC_CONSTANT_COMPOSITE: u32 = 51;
    const OP_SPEC_CONSTANT_OP: u32 = 52;
    const DIM_1D: u32 = 0;
    const DIM_BUFFER: u32 = 5;
    const CAP_SAMPLED_1D: u32 = 43;
    const CAP_IMAGE_1D: u32 = 44;
    const CAP_SAMPLED_BUFFER: u32 = 46;
    const CAP_IMAGE_BUFFER: u32 = 47;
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
    let mut int_width = std::collections::HashMap::new();
    let mut bools = std::collections::HashSet::new();
    let mut out = words[..5].to_vec();
    let mut i = 5;
    while i < words.len() {
        let count = (words[i] >> 16) as usize;
        if count == 0 || i + count > words.len() {
            return None;
        }
        let op = words[i] & 0xffff;
        let at = out.len();
        match op {
            OP_TYPE_INT if count >= 3 => {
                int_width.insert(words[i + 1], words[i + 2]);
            }
            OP_TYPE_BOOL if count >= 2 => {
                bools.insert(words[i + 1]);
            }
            _ => {}
        }
        if op == OP_DECORATE && count >= 3 && words[i + 2] == DECORATION_SPEC_ID {
            // Dropped with the specialization: the constants are plain now.
        } else if op == OP_SPEC_CONSTANT_OP && count >= 4 {
            let (ty, id) = (words[i + 1], words[i + 2]);
            match int_width.get(&ty) {
                Some(64) => out.extend_from_slice(&[(5 << 16) | OP_CONSTANT, ty, id, 1, 0]),
                Some(_) => out.extend_from_slice(&[(4 << 16) | OP_CONSTANT, ty, id, 1]),
                None if bools.contains(&ty) => {
                    out.extend_from_slice(&[(3 << 16) | OP_CONSTANT_TRUE, ty, id])
                }
                None => out.extend_from_slice(&[(3 << 16) | OP_CONSTANT_NULL, ty, id]),
            }
        } else {
            out.extend_from_slice(&words[i..i + count]);
        }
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
        if op == OP_CAPABILITY && count == 2 {
            match out[at + 1] {
                CAP_SAMPLED_BUFFER => out[at + 1] = CAP_SAMPLED_1D,
                CAP_IMAGE_BUFFER => out[at + 1] = CAP_IMAGE_1D,
                _ => {}
            }
        }
        i += count;
    }
    Some(out)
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

impl Context {
    /// The pipeline for `desc` with `spec` constants, created on first use
    /// (after the interface check) and cached for the context's lifetime.
    pub fn pipeline(&self, desc: &KernelDesc, spec: &[(u32, u32)]) -> Result<Arc<Pipeline>> {
        let key = PipelineKey {
            name: desc.name,
            spv: desc.spv.as_ptr() as usize,
            spec: spec.to_vec(),
        };
        let sh = &self.shared;
        if let Some(p) = sh.pipelines.lock().ok().and_then(|m| m.get(&key).cloned()) {
            return Ok(p);
        }
        if desc.push_size > self.limits().max_push_constants_size {
            return Err(Error::Limit {
                what: format!(
                    "kernel {}'s push constants ({} bytes)",
                    desc.name, desc.push_size
                ),
                limit_name: "maxPushConstantsSize",
                limit: self.limits().max_push_constants_size as u64,
            });
        }
        check_interface(desc)?;
        let p = Arc::new(create_pipeline(sh, desc, spec)?);
        let mut map = sh
            .pipelines
            .lock()
            .map_err(|_| Error::arg(desc.name, "pipeline map lock poisoned"))?;
        // Another thread may have raced us; keep the first one, ours is destroyed.
        if let Some(existing) = map.get(&key) {
            // SAFETY: ours was never used.
            unsafe { p.destroy(&sh.device) };
            return Ok(existing.clone());
        }
        map.insert(key, p.clone());
        Ok(p)
    }

    /// Writes the pipeline cache now (it is also written when the context is dropped).
    pub fn save_pipeline_cache(&self) {
        save_cache(&self.shared);
    }
}

fn create_pipeline(sh: &Shared, desc: &KernelDesc, spec: &[(u32, u32)]) -> Result<Pipeline> {
    let dev = &sh.device;
    let code = ash::util::read_spv(&mut std::io::Cursor::new(desc.spv)).map_err(|e| {
        Error::KernelInterface {
            kernel: desc.name.into(),
            why: format!("not SPIR-V: {e}"),
        }
    })?;
    let push_descriptor = sh.push_desc.is_some();
    let binds: Vec<_> = desc
        .bindings
        .iter()
        .enumerate()
        .map(|(i, b)| {
            vk::DescriptorSetLayoutBinding::default()
                .binding(i as u32)
                .descriptor_type(b.descriptor_type())
                .descriptor_count(1)
                .stage_flags(vk::ShaderStageFlags::COMPUTE)
        })
        .collect();
    let mut dsl = vk::DescriptorSetLayoutCreateInfo::default().bindings(&binds);
    if push_descriptor {
        dsl = dsl.flags(vk::DescriptorSetLayoutCreateFlags::PUSH_DESCRIPTOR_KHR);
    }
    // Objects are destroyed in reverse on any failure below.
    struct Guard<'a> {
        dev: &'a ash::Device,
        module: vk::ShaderModule,
        set_layout: vk::DescriptorSetLayout,
        layout: vk::PipelineLayout,
        keep: bool,
    }
    impl Drop for Guard<'_> {
        fn drop(&mut self) {
            // SAFETY: created below, not used by any submitted work.
            unsafe {
                self.dev.destroy_shader_module(self.module, None);
                if !self.keep {
                    self.dev.destroy_pipeline_layout(self.layout, None);
                    self.dev
                        .destroy_descriptor_set_layout(self.set_layout, None);
                }
            }
        }
    }
    let mut g = Guard {
        dev,
        module: vk::ShaderModule::null(),
        set_layout: vk::DescriptorSetLayout::null(),
        layout: vk::PipelineLayout::null(),
        keep: false,
    };
    // SAFETY: valid create infos throughout.
    unsafe {
        g.set_layout = dev
            .create_descriptor_set_layout(&dsl, None)
            .map_err(Error::vk("vkCreateDescriptorSetLayout"))?;
        let ranges = [vk::PushConstantRange::default()
            .stage_flags(vk::ShaderStageFlags::COMPUTE)
            .offset(0)
            .size(desc.push_size)];
        let set_layouts = [g.set_layout];
        let mut pli = vk::PipelineLayoutCreateInfo::default().set_layouts(&set_layouts);
        if desc.push_size > 0 {
            pli = pli.push_constant_ranges(&ranges);
        }
        g.layout = dev
            .create_pipeline_layout(&pli, None)
            .map_err(Error::vk("vkCreatePipelineLayout"))?;
        g.module = dev
            .create_shader_module(&vk::ShaderModuleCreateInfo::default().code(&code), None)
            .map_err(Error::vk("vkCreateShaderModule"))?;
        let entries: Vec<_> = spec
            .iter()
            .enumerate()
            .map(|(i, &(id, _))| vk::SpecializationMapEntry {
                constant_id: id,
                offset: (i * 4) as u32,
                size: 4,
            })
            .collect();
        let data: Vec<u32> = spec.iter().map(|&(_, v)| v).collect();
        let si = vk::SpecializationInfo::default()
            .map_entries(&entries)
            .data(bytemuck::cast_slice(&data));
        let stage = vk::PipelineShaderStageCreateInfo::default()
            .stage(vk::ShaderStageFlags::COMPUTE)
            .module(g.module)
            .name(c"main")
            .specialization_info(&si);
        // DISPATCH_BASE: work beyond maxComputeWorkGroupCount is split with vkCmdDispatchBase.
        let ci = [vk::ComputePipelineCreateInfo::default()
            .stage(stage)
            .layout(g.layout)
            .flags(vk::PipelineCreateFlags::DISPATCH_BASE)];
        let pipeline = dev
            .create_compute_pipelines(sh.pipeline_cache, &ci, None)
            .map_err(|(_, e)| Error::Vk {
                call: "vkCreateComputePipelines",
                result: e,
            })?[0];
        g.keep = true;
        Ok(Pipeline {
            name: desc.name,
            pipeline,
            layout: g.layout,
            set_layout: g.set_layout,
            bindings: desc.bindings,
            push_size: desc.push_size,
            push_descriptor,
        })
    }
}

fn cache_file(dir: &Path, uuid: &[u8; 16]) -> std::path::PathBuf {
    let hex: String = uuid.iter().map(|b| format!("{b:02x}")).collect();
    dir.join(format!("nbf-pipelines-{hex}.bin"))
}

/// Creates the VkPipelineCache, seeded from disk when a file for this
/// device's pipelineCacheUUID exists and its header matches.
pub(crate) fn create_cache(sh: &mut Shared, dir: Option<&Path>) -> Result<()> {
    let mut initial = Vec::new();
    if let Some(dir) = dir {
        let path = cache_file(dir, &sh.caps.pipeline_cache_uuid);
        if let Ok(bytes) = std::fs::read(&path) {
            // Header (VkPipelineCacheHeaderVersionOne): length, version, vendor, device, uuid.
            if bytes.len() >= 32 && bytes[16..32] == sh.caps.pipeline_cache_uuid {
                initial = bytes;
            }
        }
        sh.cache_path = Some(path);
    }
    let ci = vk::PipelineCacheCreateInfo::default().initial_data(&initial);
    // SAFETY: valid create info; the driver validates the data it is given.
    sh.pipeline_cache = match unsafe { sh.device.create_pipeline_cache(&ci, None) } {
        Ok(c) => c,
        // A rejected cache file is not fatal: start empty.
        Err(_) if !initial.is_empty() => unsafe {
            sh.device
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
    Ok(())
}

/// Writes the cache atomically (temporary file, then rename). Best effort:
/// a failure to write a cache must not fail the caller's work.
pub(crate) fn save_cache(sh: &Shared) {
    let Some(path) = &sh.cache_path else { return };
    if sh.pipeline_cache == vk::PipelineCache::null() {
        return;
    }
    // SAFETY: live cache.
    let Ok(data) = (unsafe { sh.device.get_pipeline_cache_data(sh.pipeline_cache) }) else {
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
