//! The engine's lighting pass of `examples/own_shader.rs`, written as an
//! engine would write it: its own G-buffer image, latent buffer, descriptor
//! set, pipelines and render pass, and its own shaders
//! (`examples/own_shader/*.{comp,vert,frag}`) that call `nbf_shade`. nbf
//! adds three bindings and its specialization constants to the engine's
//! objects and records the light term; the per-pixel work is the engine's.
//! (`tests/own_shader.rs` runs this same pass.)

use ash::vk;
use gpu_allocator::MemoryLocation;
use gpu_allocator::vulkan::{Allocation, AllocationCreateDesc, AllocationScheme};
use half::f16;
use nbf::kernels::Precision;
use nbf::shade::{ShaderInterface, ShaderNet};
use nbf::vk::{Buffer, Context};

type Failure = Box<dyn std::error::Error>;

/// Where the engine's shaders put nbf's resources (`gbuffer.glsl`): after
/// its own bindings 0 and 1, and after its own specialization constants;
/// the weights as a storage buffer (the texel modules say otherwise in
/// [`Shaders::iface`]).
pub const IFACE: ShaderInterface = ShaderInterface {
    set: 0,
    first_binding: 2,
    first_constant_id: 8,
    texel_weights: false,
};
/// The engine's binding of the compute pass's output image.
const SHADED_BINDING: u32 = 5;
const FORMAT: vk::Format = vk::Format::R32G32B32A32_SFLOAT;

/// The engine's three SPIR-V modules for weights of one precision.
#[derive(Clone, Copy)]
pub struct Shaders {
    /// The compute pass.
    pub comp: &'static [u8],
    /// The full-screen triangle.
    pub vert: &'static [u8],
    /// The fragment shader of the full-screen pass.
    pub frag: &'static [u8],
    /// Whether they were compiled with `NBF_WEIGHTS_TEXEL`.
    pub texel_weights: bool,
}

impl Shaders {
    /// The interface these modules were compiled for.
    pub fn iface(&self) -> ShaderInterface {
        ShaderInterface {
            texel_weights: self.texel_weights,
            ..IFACE
        }
    }
}

macro_rules! spv {
    ($name:literal) => {
        include_bytes!(concat!(env!("CARGO_MANIFEST_DIR"), "/spv/", $name))
    };
}

/// The shaders compiled with the precision macro for weights of `p`, the
/// weights as a texel buffer where the example ships such modules (fp16
/// storage), else as a storage buffer.
pub fn shaders(p: Precision) -> Shaders {
    match p {
        Precision::F16Storage => Shaders {
            comp: spv!("example_own_shader_comp_f16s_texel.spv"),
            vert: spv!("example_own_shader_vert.spv"),
            frag: spv!("example_own_shader_frag_f16s_texel.spv"),
            texel_weights: true,
        },
        _ => storage_buffer_shaders(p),
    }
}

/// The shaders for weights of `p` bound as a storage buffer.
pub fn storage_buffer_shaders(p: Precision) -> Shaders {
    let vert = spv!("example_own_shader_vert.spv");
    match p {
        Precision::F32 => Shaders {
            comp: spv!("example_own_shader_comp_f32.spv"),
            vert,
            frag: spv!("example_own_shader_frag_f32.spv"),
            texel_weights: false,
        },
        Precision::F16Arith => Shaders {
            comp: spv!("example_own_shader_comp_f16a.spv"),
            vert,
            frag: spv!("example_own_shader_frag_f16a.spv"),
            texel_weights: false,
        },
        Precision::F16Storage => Shaders {
            comp: spv!("example_own_shader_comp_f16s.spv"),
            vert,
            frag: spv!("example_own_shader_frag_f16s.spv"),
            texel_weights: false,
        },
    }
}

/// The pass's push constants (`gbuffer.glsl`'s `Frame`).
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Frame {
    /// The light's scale per channel (w unused).
    pub light_scale: [f32; 4],
    /// The colour of pixels that see nothing.
    pub background: [f32; 4],
}

/// An image with its memory and view.
struct Image {
    image: vk::Image,
    view: vk::ImageView,
    alloc: Option<Allocation>,
}

/// The engine's lighting pass at one resolution.
pub struct LightingPass<'c> {
    ctx: &'c Context,
    width: u32,
    height: u32,
    gbuffer_rows: Buffer,
    latents: Buffer,
    readback: [Buffer; 2],
    gbuffer: Image,
    shaded: Image,
    colour: Image,
    set_layout: vk::DescriptorSetLayout,
    layout: vk::PipelineLayout,
    pool: vk::DescriptorPool,
    set: vk::DescriptorSet,
    compute: vk::Pipeline,
    render_pass: vk::RenderPass,
    framebuffer: vk::Framebuffer,
    graphics: vk::Pipeline,
    /// Timestamps before and after the compute pass and the render pass
    /// (`None` where the queue has no timestamps).
    queries: Option<vk::QueryPool>,
}

impl<'c> LightingPass<'c> {
    /// The pass for a `width`×`height` G-buffer (`rows`: per pixel, row
    /// major, the pixel's latent row or `u32::MAX`) over `latents` (rows of
    /// `net.input_width()` halves), shading with `net`. Both shaders are
    /// checked against nbf's interface before their pipelines are made.
    pub fn new(
        ctx: &'c Context,
        net: &ShaderNet,
        shaders: &Shaders,
        (width, height): (u32, u32),
        rows: &[u32],
        latents: &[f16],
    ) -> Result<LightingPass<'c>, Failure> {
        if rows.len() != (width * height) as usize {
            return Err("the G-buffer has the wrong number of pixels".into());
        }
        let iface = shaders.iface();
        net.check_module("own_shader.comp", shaders.comp, &iface)?;
        net.check_module("own_shader.frag", shaders.frag, &iface)?;
        let mut halves = latents.to_vec();
        halves.resize(halves.len().next_multiple_of(2).max(2), f16::ZERO);
        let words: Vec<u32> = bytemuck::cast_slice::<f16, u32>(&halves).to_vec();
        let gbuffer_rows = ctx.buffer_from("engine.gbuffer-rows", rows)?;
        let latents = ctx.buffer_from("engine.latents", &words)?;
        let bytes = u64::from(width * height) * 16;
        let readback = [
            ctx.create_buffer("engine.readback-compute", bytes)?,
            ctx.create_buffer("engine.readback-fragment", bytes)?,
        ];
        let [gbuffer, shaded, colour] = images(ctx, (width, height))?;
        let device = ctx.device();
        // SAFETY: plain object creation on a live device; destroyed in `Drop`.
        unsafe {
            let (set_layout, layout) = layouts(device, &iface)?;
            let (pool, set) = descriptor_set(device, set_layout)?;
            write_set(device, set, net, &iface, [&gbuffer, &shaded], &latents)?;
            let spec = net.specialization(&iface);
            let compute = compute_pipeline(device, layout, shaders.comp, &spec.info())?;
            let render_pass = render_pass(device)?;
            let attachments = [colour.view];
            let framebuffer = device.create_framebuffer(
                &vk::FramebufferCreateInfo::default()
                    .render_pass(render_pass)
                    .attachments(&attachments)
                    .width(width)
                    .height(height)
                    .layers(1),
                None,
            )?;
            let graphics = graphics_pipeline(
                device,
                layout,
                render_pass,
                shaders,
                &spec.info(),
                (width, height),
            )?;
            let queries = match ctx.caps().timestamps {
                true => Some(
                    device.create_query_pool(
                        &vk::QueryPoolCreateInfo::default()
                            .query_type(vk::QueryType::TIMESTAMP)
                            .query_count(4),
                        None,
                    )?,
                ),
                false => None,
            };
            Ok(LightingPass {
                ctx,
                width,
                height,
                gbuffer_rows,
                latents,
                readback,
                gbuffer,
                shaded,
                colour,
                set_layout,
                layout,
                pool,
                set,
                compute,
                render_pass,
                framebuffer,
                graphics,
                queries,
            })
        }
    }

    /// Records the pass into `cmd` after nbf's light term (recorded before
    /// it, with its barrier to the compute and fragment stages): the
    /// G-buffer upload, the compute pass into one image, the full-screen
    /// render pass into another, and both copied to the host-readable
    /// buffers that [`LightingPass::read`] reads.
    ///
    /// # Safety
    /// `cmd` is recording, on this pass's device, and no earlier work on
    /// these images is still running.
    pub unsafe fn record(&self, cmd: vk::CommandBuffer, frame: &Frame) {
        let push = bytemuck::bytes_of(frame);
        // SAFETY: the caller's contract; every object here is live.
        unsafe {
            self.record_gbuffer_upload(cmd);
            if let Some(q) = self.queries {
                self.ctx.device().cmd_reset_query_pool(cmd, q, 0, 4);
            }
            self.record_compute(cmd, push);
            self.record_render_pass(cmd, push);
            self.record_readback(cmd);
        }
    }

    /// The G-buffer copied in and made readable by both passes; the compute
    /// pass's image made writable.
    unsafe fn record_gbuffer_upload(&self, cmd: vk::CommandBuffer) {
        let d = self.ctx.device();
        let stages =
            vk::PipelineStageFlags::COMPUTE_SHADER | vk::PipelineStageFlags::FRAGMENT_SHADER;
        let (w, h) = (self.width, self.height);
        // SAFETY: `record`'s contract.
        unsafe {
            image_barrier(
                d,
                cmd,
                self.gbuffer.image,
                (
                    vk::ImageLayout::UNDEFINED,
                    vk::ImageLayout::TRANSFER_DST_OPTIMAL,
                ),
                (stages, vk::AccessFlags::empty()),
                (
                    vk::PipelineStageFlags::TRANSFER,
                    vk::AccessFlags::TRANSFER_WRITE,
                ),
            );
            d.cmd_copy_buffer_to_image(
                cmd,
                self.gbuffer_rows.raw(),
                self.gbuffer.image,
                vk::ImageLayout::TRANSFER_DST_OPTIMAL,
                &[copy_region(w, h)],
            );
            image_barrier(
                d,
                cmd,
                self.gbuffer.image,
                (
                    vk::ImageLayout::TRANSFER_DST_OPTIMAL,
                    vk::ImageLayout::GENERAL,
                ),
                (
                    vk::PipelineStageFlags::TRANSFER,
                    vk::AccessFlags::TRANSFER_WRITE,
                ),
                (stages, vk::AccessFlags::SHADER_READ),
            );
            image_barrier(
                d,
                cmd,
                self.shaded.image,
                (vk::ImageLayout::UNDEFINED, vk::ImageLayout::GENERAL),
                (vk::PipelineStageFlags::TRANSFER, vk::AccessFlags::empty()),
                (
                    vk::PipelineStageFlags::COMPUTE_SHADER,
                    vk::AccessFlags::SHADER_WRITE,
                ),
            );
        }
    }

    /// A timestamp into query `i` (where the queue has them).
    unsafe fn stamp(&self, cmd: vk::CommandBuffer, i: u32) {
        if let Some(q) = self.queries {
            // SAFETY: `record`'s contract; the query was reset this frame.
            unsafe {
                self.ctx.device().cmd_write_timestamp(
                    cmd,
                    vk::PipelineStageFlags::BOTTOM_OF_PIPE,
                    q,
                    i,
                )
            };
        }
    }

    unsafe fn record_compute(&self, cmd: vk::CommandBuffer, push: &[u8]) {
        let d = self.ctx.device();
        let push_stages = vk::ShaderStageFlags::COMPUTE | vk::ShaderStageFlags::FRAGMENT;
        let (w, h) = (self.width, self.height);
        // SAFETY: `record`'s contract.
        unsafe {
            // The compute pass: one invocation per pixel.
            d.cmd_bind_pipeline(cmd, vk::PipelineBindPoint::COMPUTE, self.compute);
            d.cmd_bind_descriptor_sets(
                cmd,
                vk::PipelineBindPoint::COMPUTE,
                self.layout,
                0,
                &[self.set],
                &[],
            );
            d.cmd_push_constants(cmd, self.layout, push_stages, 0, push);
            self.stamp(cmd, 0);
            d.cmd_dispatch(cmd, w.div_ceil(8), h.div_ceil(8), 1);
            self.stamp(cmd, 1);
        }
    }

    unsafe fn record_render_pass(&self, cmd: vk::CommandBuffer, push: &[u8]) {
        let d = self.ctx.device();
        let push_stages = vk::ShaderStageFlags::COMPUTE | vk::ShaderStageFlags::FRAGMENT;
        let (w, h) = (self.width, self.height);
        // SAFETY: `record`'s contract.
        unsafe {
            // The full-screen pass: one fragment per pixel.
            let clear = [vk::ClearValue {
                color: vk::ClearColorValue { float32: [0.0; 4] },
            }];
            self.stamp(cmd, 2);
            d.cmd_begin_render_pass(
                cmd,
                &vk::RenderPassBeginInfo::default()
                    .render_pass(self.render_pass)
                    .framebuffer(self.framebuffer)
                    .render_area(vk::Rect2D {
                        offset: vk::Offset2D::default(),
                        extent: vk::Extent2D {
                            width: w,
                            height: h,
                        },
                    })
                    .clear_values(&clear),
                vk::SubpassContents::INLINE,
            );
            d.cmd_bind_pipeline(cmd, vk::PipelineBindPoint::GRAPHICS, self.graphics);
            d.cmd_bind_descriptor_sets(
                cmd,
                vk::PipelineBindPoint::GRAPHICS,
                self.layout,
                0,
                &[self.set],
                &[],
            );
            d.cmd_push_constants(cmd, self.layout, push_stages, 0, push);
            d.cmd_draw(cmd, 3, 1, 0, 0);
            d.cmd_end_render_pass(cmd);
            self.stamp(cmd, 3);
        }
    }

    /// Both images copied to the host-readable buffers.
    unsafe fn record_readback(&self, cmd: vk::CommandBuffer) {
        let d = self.ctx.device();
        let (w, h) = (self.width, self.height);
        // SAFETY: `record`'s contract.
        unsafe {
            image_barrier(
                d,
                cmd,
                self.shaded.image,
                (
                    vk::ImageLayout::GENERAL,
                    vk::ImageLayout::TRANSFER_SRC_OPTIMAL,
                ),
                (
                    vk::PipelineStageFlags::COMPUTE_SHADER,
                    vk::AccessFlags::SHADER_WRITE,
                ),
                (
                    vk::PipelineStageFlags::TRANSFER,
                    vk::AccessFlags::TRANSFER_READ,
                ),
            );
            let regions = [copy_region(w, h)];
            d.cmd_copy_image_to_buffer(
                cmd,
                self.shaded.image,
                vk::ImageLayout::TRANSFER_SRC_OPTIMAL,
                self.readback[0].raw(),
                &regions,
            );
            d.cmd_copy_image_to_buffer(
                cmd,
                self.colour.image,
                vk::ImageLayout::TRANSFER_SRC_OPTIMAL,
                self.readback[1].raw(),
                &regions,
            );
            let mb = [vk::MemoryBarrier::default()
                .src_access_mask(vk::AccessFlags::TRANSFER_WRITE)
                .dst_access_mask(vk::AccessFlags::HOST_READ | vk::AccessFlags::TRANSFER_READ)];
            d.cmd_pipeline_barrier(
                cmd,
                vk::PipelineStageFlags::TRANSFER,
                vk::PipelineStageFlags::HOST | vk::PipelineStageFlags::TRANSFER,
                vk::DependencyFlags::empty(),
                &mb,
                &[],
                &[],
            );
        }
    }

    /// The two images of the last recorded frame, once its work completed:
    /// (the compute pass's, the fragment pass's), RGBA per pixel, row major.
    pub fn read(&self) -> Result<[Vec<[f32; 4]>; 2], Failure> {
        let n = (self.width * self.height) as usize;
        let read = |b: &Buffer| -> Result<Vec<[f32; 4]>, Failure> {
            let v: Vec<f32> = self.ctx.download(b, 0, 4 * n)?;
            Ok(v.chunks_exact(4)
                .map(|c| [c[0], c[1], c[2], c[3]])
                .collect())
        };
        Ok([read(&self.readback[0])?, read(&self.readback[1])?])
    }

    /// Device ms of the last frame's compute pass and render pass (`None`
    /// without timestamps), once its work completed.
    pub fn times_ms(&self) -> Result<Option<[f64; 2]>, Failure> {
        let Some(q) = self.queries else {
            return Ok(None);
        };
        let mut t = [0u64; 4];
        // SAFETY: the four queries were written by the completed frame.
        unsafe {
            self.ctx.device().get_query_pool_results(
                q,
                0,
                &mut t,
                vk::QueryResultFlags::TYPE_64 | vk::QueryResultFlags::WAIT,
            )?
        };
        let ms = |a: u64, b: u64| {
            b.saturating_sub(a) as f64 * self.ctx.caps().timestamp_period_ns as f64 * 1e-6
        };
        Ok(Some([ms(t[0], t[1]), ms(t[2], t[3])]))
    }

    /// The latent buffer (the engine's; nbf never reads it).
    pub fn latent_bytes(&self) -> u64 {
        self.latents.size()
    }
}

impl Drop for LightingPass<'_> {
    fn drop(&mut self) {
        let d = self.ctx.device();
        // SAFETY: the owner waited for the pass's work (its contract with
        // `record`); each object is destroyed once.
        unsafe {
            let _ = d.device_wait_idle();
            if let Some(q) = self.queries {
                d.destroy_query_pool(q, None);
            }
            d.destroy_pipeline(self.graphics, None);
            d.destroy_framebuffer(self.framebuffer, None);
            d.destroy_render_pass(self.render_pass, None);
            d.destroy_pipeline(self.compute, None);
            d.destroy_descriptor_pool(self.pool, None);
            d.destroy_pipeline_layout(self.layout, None);
            d.destroy_descriptor_set_layout(self.set_layout, None);
        }
        for img in [&mut self.gbuffer, &mut self.shaded, &mut self.colour] {
            // SAFETY: as above.
            unsafe {
                d.destroy_image_view(img.view, None);
                d.destroy_image(img.image, None);
            }
            if let Some(a) = img.alloc.take()
                && let Ok(mut al) = self.ctx.allocator().lock()
            {
                let _ = al.free(a);
            }
        }
    }
}

/// The G-buffer (r32ui, filled by a copy), the compute pass's output
/// (a storage image) and the render pass's colour attachment.
fn images(ctx: &Context, size: (u32, u32)) -> Result<[Image; 3], Failure> {
    let storage = vk::ImageUsageFlags::STORAGE;
    Ok([
        image(
            ctx,
            size,
            vk::Format::R32_UINT,
            storage | vk::ImageUsageFlags::TRANSFER_DST,
        )?,
        image(
            ctx,
            size,
            FORMAT,
            storage | vk::ImageUsageFlags::TRANSFER_SRC,
        )?,
        image(
            ctx,
            size,
            FORMAT,
            vk::ImageUsageFlags::COLOR_ATTACHMENT | vk::ImageUsageFlags::TRANSFER_SRC,
        )?,
    ])
}

/// A 2D image of `format` with its memory (device-local) and view.
fn image(
    ctx: &Context,
    (w, h): (u32, u32),
    format: vk::Format,
    usage: vk::ImageUsageFlags,
) -> Result<Image, Failure> {
    let d = ctx.device();
    // SAFETY: plain creation; the memory is bound before the view is made.
    unsafe {
        let image = d.create_image(
            &vk::ImageCreateInfo::default()
                .image_type(vk::ImageType::TYPE_2D)
                .format(format)
                .extent(vk::Extent3D {
                    width: w,
                    height: h,
                    depth: 1,
                })
                .mip_levels(1)
                .array_layers(1)
                .samples(vk::SampleCountFlags::TYPE_1)
                .tiling(vk::ImageTiling::OPTIMAL)
                .usage(usage)
                .initial_layout(vk::ImageLayout::UNDEFINED),
            None,
        )?;
        let req = d.get_image_memory_requirements(image);
        let alloc = ctx
            .allocator()
            .lock()
            .map_err(|_| "allocator lock poisoned")?
            .allocate(&AllocationCreateDesc {
                name: "engine.image",
                requirements: req,
                location: MemoryLocation::GpuOnly,
                linear: false,
                allocation_scheme: AllocationScheme::GpuAllocatorManaged,
            })?;
        d.bind_image_memory(image, alloc.memory(), alloc.offset())?;
        let view = d.create_image_view(
            &vk::ImageViewCreateInfo::default()
                .image(image)
                .view_type(vk::ImageViewType::TYPE_2D)
                .format(format)
                .subresource_range(colour_range()),
            None,
        )?;
        Ok(Image {
            image,
            view,
            alloc: Some(alloc),
        })
    }
}

fn colour_range() -> vk::ImageSubresourceRange {
    vk::ImageSubresourceRange {
        aspect_mask: vk::ImageAspectFlags::COLOR,
        base_mip_level: 0,
        level_count: 1,
        base_array_layer: 0,
        layer_count: 1,
    }
}

fn copy_region(w: u32, h: u32) -> vk::BufferImageCopy {
    vk::BufferImageCopy {
        buffer_offset: 0,
        buffer_row_length: 0,
        buffer_image_height: 0,
        image_subresource: vk::ImageSubresourceLayers {
            aspect_mask: vk::ImageAspectFlags::COLOR,
            mip_level: 0,
            base_array_layer: 0,
            layer_count: 1,
        },
        image_offset: vk::Offset3D::default(),
        image_extent: vk::Extent3D {
            width: w,
            height: h,
            depth: 1,
        },
    }
}

/// One image layout transition with its dependency.
unsafe fn image_barrier(
    d: &ash::Device,
    cmd: vk::CommandBuffer,
    image: vk::Image,
    (old, new): (vk::ImageLayout, vk::ImageLayout),
    (src_stage, src): (vk::PipelineStageFlags, vk::AccessFlags),
    (dst_stage, dst): (vk::PipelineStageFlags, vk::AccessFlags),
) {
    let b = [vk::ImageMemoryBarrier::default()
        .old_layout(old)
        .new_layout(new)
        .src_access_mask(src)
        .dst_access_mask(dst)
        .src_queue_family_index(vk::QUEUE_FAMILY_IGNORED)
        .dst_queue_family_index(vk::QUEUE_FAMILY_IGNORED)
        .image(image)
        .subresource_range(colour_range())];
    // SAFETY: the caller's recording command buffer.
    unsafe {
        d.cmd_pipeline_barrier(
            cmd,
            src_stage,
            dst_stage,
            vk::DependencyFlags::empty(),
            &[],
            &[],
            &b,
        )
    };
}

/// The engine's set layout (its G-buffer, latents and output image, and
/// nbf's three buffers) and the pipeline layout with the push constants.
unsafe fn layouts(
    d: &ash::Device,
    iface: &ShaderInterface,
) -> Result<(vk::DescriptorSetLayout, vk::PipelineLayout), Failure> {
    let stages = vk::ShaderStageFlags::COMPUTE | vk::ShaderStageFlags::FRAGMENT;
    let one = |binding, ty| {
        vk::DescriptorSetLayoutBinding::default()
            .binding(binding)
            .descriptor_type(ty)
            .descriptor_count(1)
            .stage_flags(stages)
    };
    let mut bindings = vec![
        one(0, vk::DescriptorType::STORAGE_IMAGE),
        one(1, vk::DescriptorType::STORAGE_BUFFER),
        one(SHADED_BINDING, vk::DescriptorType::STORAGE_IMAGE),
    ];
    bindings.extend(ShaderNet::layout_bindings(iface, stages));
    // SAFETY: valid create infos.
    unsafe {
        let set_layout = d.create_descriptor_set_layout(
            &vk::DescriptorSetLayoutCreateInfo::default().bindings(&bindings),
            None,
        )?;
        let ranges = [vk::PushConstantRange {
            stage_flags: stages,
            offset: 0,
            size: std::mem::size_of::<Frame>() as u32,
        }];
        let sets = [set_layout];
        let layout = d.create_pipeline_layout(
            &vk::PipelineLayoutCreateInfo::default()
                .set_layouts(&sets)
                .push_constant_ranges(&ranges),
            None,
        )?;
        Ok((set_layout, layout))
    }
}

unsafe fn descriptor_set(
    d: &ash::Device,
    layout: vk::DescriptorSetLayout,
) -> Result<(vk::DescriptorPool, vk::DescriptorSet), Failure> {
    let sizes = [
        vk::DescriptorPoolSize {
            ty: vk::DescriptorType::STORAGE_IMAGE,
            descriptor_count: 2,
        },
        vk::DescriptorPoolSize {
            ty: vk::DescriptorType::STORAGE_BUFFER,
            descriptor_count: 4,
        },
        vk::DescriptorPoolSize {
            ty: vk::DescriptorType::UNIFORM_TEXEL_BUFFER,
            descriptor_count: 1,
        },
    ];
    // SAFETY: valid create and allocate infos.
    unsafe {
        let pool = d.create_descriptor_pool(
            &vk::DescriptorPoolCreateInfo::default()
                .max_sets(1)
                .pool_sizes(&sizes),
            None,
        )?;
        let layouts = [layout];
        let set = d.allocate_descriptor_sets(
            &vk::DescriptorSetAllocateInfo::default()
                .descriptor_pool(pool)
                .set_layouts(&layouts),
        )?[0];
        Ok((pool, set))
    }
}

/// Points the set at the engine's images and latents and at nbf's buffers.
unsafe fn write_set(
    d: &ash::Device,
    set: vk::DescriptorSet,
    net: &ShaderNet,
    iface: &ShaderInterface,
    [gbuffer, shaded]: [&Image; 2],
    latents: &Buffer,
) -> Result<(), Failure> {
    let img = |v| {
        [vk::DescriptorImageInfo {
            sampler: vk::Sampler::null(),
            image_view: v,
            image_layout: vk::ImageLayout::GENERAL,
        }]
    };
    let (g, s) = (img(gbuffer.view), img(shaded.view));
    let lat = [vk::DescriptorBufferInfo {
        buffer: latents.raw(),
        offset: 0,
        range: vk::WHOLE_SIZE,
    }];
    let nbf = net.buffer_infos();
    let view = [net.weights_view().unwrap_or_default()];
    if iface.texel_weights && view[0] == vk::BufferView::null() {
        return Err("the weights have no texel view on this device".into());
    }
    let write = |binding, ty| {
        vk::WriteDescriptorSet::default()
            .dst_set(set)
            .dst_binding(binding)
            .descriptor_type(ty)
    };
    let mut writes = vec![
        write(0, vk::DescriptorType::STORAGE_IMAGE).image_info(&g),
        write(1, vk::DescriptorType::STORAGE_BUFFER).buffer_info(&lat),
        write(SHADED_BINDING, vk::DescriptorType::STORAGE_IMAGE).image_info(&s),
    ];
    for (i, info) in nbf.iter().enumerate() {
        let binding = iface.first_binding + i as u32;
        writes.push(if i == 0 && iface.texel_weights {
            write(binding, vk::DescriptorType::UNIFORM_TEXEL_BUFFER).texel_buffer_view(&view)
        } else {
            write(binding, vk::DescriptorType::STORAGE_BUFFER)
                .buffer_info(std::slice::from_ref(info))
        });
    }
    // SAFETY: the set is not in use; every resource is live.
    unsafe { d.update_descriptor_sets(&writes, &[]) };
    Ok(())
}

unsafe fn module(d: &ash::Device, spv: &[u8]) -> Result<vk::ShaderModule, Failure> {
    let words = ash::util::read_spv(&mut std::io::Cursor::new(spv))?;
    // SAFETY: words of a SPIR-V module.
    Ok(unsafe {
        d.create_shader_module(&vk::ShaderModuleCreateInfo::default().code(&words), None)?
    })
}

unsafe fn compute_pipeline(
    d: &ash::Device,
    layout: vk::PipelineLayout,
    spv: &[u8],
    spec: &vk::SpecializationInfo<'_>,
) -> Result<vk::Pipeline, Failure> {
    // SAFETY: valid module and create info; the module is destroyed after use.
    unsafe {
        let m = module(d, spv)?;
        let stage = vk::PipelineShaderStageCreateInfo::default()
            .stage(vk::ShaderStageFlags::COMPUTE)
            .module(m)
            .name(c"main")
            .specialization_info(spec);
        let r = d.create_compute_pipelines(
            vk::PipelineCache::null(),
            &[vk::ComputePipelineCreateInfo::default()
                .stage(stage)
                .layout(layout)],
            None,
        );
        d.destroy_shader_module(m, None);
        Ok(r.map_err(|(_, e)| e)?[0])
    }
}

/// One colour attachment, cleared, left ready for a copy.
unsafe fn render_pass(d: &ash::Device) -> Result<vk::RenderPass, Failure> {
    let att = [vk::AttachmentDescription::default()
        .format(FORMAT)
        .samples(vk::SampleCountFlags::TYPE_1)
        .load_op(vk::AttachmentLoadOp::CLEAR)
        .store_op(vk::AttachmentStoreOp::STORE)
        .stencil_load_op(vk::AttachmentLoadOp::DONT_CARE)
        .stencil_store_op(vk::AttachmentStoreOp::DONT_CARE)
        .initial_layout(vk::ImageLayout::UNDEFINED)
        .final_layout(vk::ImageLayout::TRANSFER_SRC_OPTIMAL)];
    let refs = [vk::AttachmentReference {
        attachment: 0,
        layout: vk::ImageLayout::COLOR_ATTACHMENT_OPTIMAL,
    }];
    let sub = [vk::SubpassDescription::default()
        .pipeline_bind_point(vk::PipelineBindPoint::GRAPHICS)
        .color_attachments(&refs)];
    let colour_out = vk::PipelineStageFlags::COLOR_ATTACHMENT_OUTPUT;
    let deps = [
        // The last frame's copy out of the attachment before this frame's clear.
        vk::SubpassDependency::default()
            .src_subpass(vk::SUBPASS_EXTERNAL)
            .dst_subpass(0)
            .src_stage_mask(vk::PipelineStageFlags::TRANSFER)
            .dst_stage_mask(colour_out)
            .src_access_mask(vk::AccessFlags::TRANSFER_READ)
            .dst_access_mask(vk::AccessFlags::COLOR_ATTACHMENT_WRITE),
        // The attachment's writes before the copy out of it.
        vk::SubpassDependency::default()
            .src_subpass(0)
            .dst_subpass(vk::SUBPASS_EXTERNAL)
            .src_stage_mask(colour_out)
            .dst_stage_mask(vk::PipelineStageFlags::TRANSFER)
            .src_access_mask(vk::AccessFlags::COLOR_ATTACHMENT_WRITE)
            .dst_access_mask(vk::AccessFlags::TRANSFER_READ),
    ];
    // SAFETY: valid create info.
    Ok(unsafe {
        d.create_render_pass(
            &vk::RenderPassCreateInfo::default()
                .attachments(&att)
                .subpasses(&sub)
                .dependencies(&deps),
            None,
        )?
    })
}

unsafe fn graphics_pipeline(
    d: &ash::Device,
    layout: vk::PipelineLayout,
    render_pass: vk::RenderPass,
    shaders: &Shaders,
    spec: &vk::SpecializationInfo<'_>,
    (w, h): (u32, u32),
) -> Result<vk::Pipeline, Failure> {
    // SAFETY: valid modules and create info; the modules are destroyed after use.
    unsafe {
        let (vm, fm) = (module(d, shaders.vert)?, module(d, shaders.frag)?);
        let stages = [
            vk::PipelineShaderStageCreateInfo::default()
                .stage(vk::ShaderStageFlags::VERTEX)
                .module(vm)
                .name(c"main"),
            vk::PipelineShaderStageCreateInfo::default()
                .stage(vk::ShaderStageFlags::FRAGMENT)
                .module(fm)
                .name(c"main")
                .specialization_info(spec),
        ];
        let vertex = vk::PipelineVertexInputStateCreateInfo::default();
        let assembly = vk::PipelineInputAssemblyStateCreateInfo::default()
            .topology(vk::PrimitiveTopology::TRIANGLE_LIST);
        let viewports = [vk::Viewport {
            x: 0.0,
            y: 0.0,
            width: w as f32,
            height: h as f32,
            min_depth: 0.0,
            max_depth: 1.0,
        }];
        let scissors = [vk::Rect2D {
            offset: vk::Offset2D::default(),
            extent: vk::Extent2D {
                width: w,
                height: h,
            },
        }];
        let viewport = vk::PipelineViewportStateCreateInfo::default()
            .viewports(&viewports)
            .scissors(&scissors);
        let raster = vk::PipelineRasterizationStateCreateInfo::default()
            .polygon_mode(vk::PolygonMode::FILL)
            .cull_mode(vk::CullModeFlags::NONE)
            .line_width(1.0);
        let ms = vk::PipelineMultisampleStateCreateInfo::default()
            .rasterization_samples(vk::SampleCountFlags::TYPE_1);
        let blend_att = [vk::PipelineColorBlendAttachmentState::default()
            .color_write_mask(vk::ColorComponentFlags::RGBA)];
        let blend = vk::PipelineColorBlendStateCreateInfo::default().attachments(&blend_att);
        let info = vk::GraphicsPipelineCreateInfo::default()
            .stages(&stages)
            .vertex_input_state(&vertex)
            .input_assembly_state(&assembly)
            .viewport_state(&viewport)
            .rasterization_state(&raster)
            .multisample_state(&ms)
            .color_blend_state(&blend)
            .layout(layout)
            .render_pass(render_pass)
            .subpass(0);
        let r = d.create_graphics_pipelines(vk::PipelineCache::null(), &[info], None);
        d.destroy_shader_module(vm, None);
        d.destroy_shader_module(fm, None);
        Ok(r.map_err(|(_, e)| e)?[0])
    }
}
