//! Compute pipelines on a context: created from a [`KernelDesc`] with its
//! specialization constants after the interface check, with push-descriptor
//! or pooled descriptor-set layouts, through the context's pipeline cache.

use std::sync::Arc;

use ash::vk;

use super::context::{Context, Shared};
use super::kernel::{KernelDesc, Pipeline, PipelineKey, check_interface, save_cache};
use crate::error::{Error, Result};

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
        let sh = &self.shared;
        save_cache(&sh.device, sh.pipeline_cache, sh.cache_path.as_deref());
    }
}

/// A pipeline's objects, destroyed in reverse on a failure before `keep`
/// (the shader module always: the pipeline does not need it).
struct Guard<'a> {
    dev: &'a ash::Device,
    module: vk::ShaderModule,
    set_layout: vk::DescriptorSetLayout,
    layout: vk::PipelineLayout,
    keep: bool,
}

impl Drop for Guard<'_> {
    fn drop(&mut self) {
        // SAFETY: created by create_pipeline, not used by any submitted work.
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

fn create_pipeline(sh: &Shared, desc: &KernelDesc, spec: &[(u32, u32)]) -> Result<Pipeline> {
    let dev = &sh.device;
    let code = ash::util::read_spv(&mut std::io::Cursor::new(desc.spv)).map_err(|e| {
        Error::KernelInterface {
            kernel: desc.name.into(),
            why: format!("not SPIR-V: {e}"),
        }
    })?;
    let push_descriptor = sh.push_desc.is_some();
    let mut g = Guard {
        dev,
        module: vk::ShaderModule::null(),
        set_layout: vk::DescriptorSetLayout::null(),
        layout: vk::PipelineLayout::null(),
        keep: false,
    };
    g.set_layout = create_set_layout(dev, desc, push_descriptor)?;
    g.layout = create_layout(dev, g.set_layout, desc.push_size)?;
    // SAFETY: valid create info.
    g.module = unsafe {
        dev.create_shader_module(&vk::ShaderModuleCreateInfo::default().code(&code), None)
    }
    .map_err(Error::vk("vkCreateShaderModule"))?;
    let pipeline = create_compute(dev, sh.pipeline_cache, g.module, g.layout, spec)?;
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

/// One set of the kernel's bindings, in order (a push-descriptor set where
/// the device has them).
fn create_set_layout(
    dev: &ash::Device,
    desc: &KernelDesc,
    push_descriptor: bool,
) -> Result<vk::DescriptorSetLayout> {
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
    // SAFETY: valid create info.
    unsafe { dev.create_descriptor_set_layout(&dsl, None) }
        .map_err(Error::vk("vkCreateDescriptorSetLayout"))
}

/// The pipeline layout: the set and `push_size` bytes of push constants.
fn create_layout(
    dev: &ash::Device,
    set_layout: vk::DescriptorSetLayout,
    push_size: u32,
) -> Result<vk::PipelineLayout> {
    let ranges = [vk::PushConstantRange::default()
        .stage_flags(vk::ShaderStageFlags::COMPUTE)
        .offset(0)
        .size(push_size)];
    let set_layouts = [set_layout];
    let mut pli = vk::PipelineLayoutCreateInfo::default().set_layouts(&set_layouts);
    if push_size > 0 {
        pli = pli.push_constant_ranges(&ranges);
    }
    // SAFETY: valid create info.
    unsafe { dev.create_pipeline_layout(&pli, None) }.map_err(Error::vk("vkCreatePipelineLayout"))
}

/// The compute pipeline of `module` with the specialization constants `spec`
/// (id, 32-bit value), through the pipeline cache.
fn create_compute(
    dev: &ash::Device,
    cache: vk::PipelineCache,
    module: vk::ShaderModule,
    layout: vk::PipelineLayout,
    spec: &[(u32, u32)],
) -> Result<vk::Pipeline> {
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
        .module(module)
        .name(c"main")
        .specialization_info(&si);
    // DISPATCH_BASE: work beyond maxComputeWorkGroupCount is split with vkCmdDispatchBase.
    let ci = [vk::ComputePipelineCreateInfo::default()
        .stage(stage)
        .layout(layout)
        .flags(vk::PipelineCreateFlags::DISPATCH_BASE)];
    // SAFETY: valid create info; module and layout are live.
    let pipelines =
        unsafe { dev.create_compute_pipelines(cache, &ci, None) }.map_err(|(_, e)| Error::Vk {
            call: "vkCreateComputePipelines",
            result: e,
        })?;
    Ok(pipelines[0])
}
