//! Embedding nbf in an engine: the engine owns the Vulkan instance, device,
//! queue and command buffer; nbf wraps them with `Context::from_raw`, sets up
//! its buffers (precompute, light encoding: standalone, at load time), and
//! per frame only *records* the DPI shading into the engine's command buffer
//! next to the engine's own work. The engine submits, waits, and reads the
//! image back; nbf never submits that frame.
//!
//! `cargo run --release --example embed` (writes out/embed.png). The
//! Khronos validation layer with synchronization validation is on; any
//! message fails the run.

use std::ffi::c_void;
use std::sync::atomic::{AtomicU32, Ordering};

use ash::vk;
use nbf::kernels::Precision;
use nbf::kernels::encoder::Encoder;
use nbf::nn::models::Models;
use nbf::precompute::{App, PrecomputeOptions, precompute};
use nbf::render::shading::{NeuralShading, to_image};
use nbf::scene::Scene;
use nbf::sphere::builtin_sky;
use nbf::vk::{Context, ContextOptions, RawDevice};

static MESSAGES: AtomicU32 = AtomicU32::new(0);

unsafe extern "system" fn on_message(
    severity: vk::DebugUtilsMessageSeverityFlagsEXT,
    _: vk::DebugUtilsMessageTypeFlagsEXT,
    data: *const vk::DebugUtilsMessengerCallbackDataEXT<'_>,
    _: *mut c_void,
) -> vk::Bool32 {
    if severity.intersects(
        vk::DebugUtilsMessageSeverityFlagsEXT::ERROR
            | vk::DebugUtilsMessageSeverityFlagsEXT::WARNING,
    ) {
        MESSAGES.fetch_add(1, Ordering::SeqCst);
        // SAFETY: the layer passes a valid callback data struct.
        let msg = unsafe { (*data).message_as_c_str() }.map(|s| s.to_string_lossy().into_owned());
        eprintln!("[engine validation] {msg:?}");
    }
    vk::FALSE
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // SAFETY: the engine's Vulkan objects are created here and destroyed in
    // reverse order after every nbf object that uses them is dropped.
    unsafe {
        // ---- the engine's device -------------------------------------------
        let entry = ash::Entry::load()?;
        let app = vk::ApplicationInfo::default().api_version(vk::API_VERSION_1_3);
        let layers = [c"VK_LAYER_KHRONOS_validation".as_ptr()];
        let exts = [ash::ext::debug_utils::NAME.as_ptr()];
        let enables = [vk::ValidationFeatureEnableEXT::SYNCHRONIZATION_VALIDATION];
        let mut vf = vk::ValidationFeaturesEXT::default().enabled_validation_features(&enables);
        let instance = entry.create_instance(
            &vk::InstanceCreateInfo::default()
                .application_info(&app)
                .enabled_layer_names(&layers)
                .enabled_extension_names(&exts)
                .push_next(&mut vf),
            None,
        )?;
        let du = ash::ext::debug_utils::Instance::new(&entry, &instance);
        let messenger = du.create_debug_utils_messenger(
            &vk::DebugUtilsMessengerCreateInfoEXT::default()
                .message_severity(
                    vk::DebugUtilsMessageSeverityFlagsEXT::ERROR
                        | vk::DebugUtilsMessageSeverityFlagsEXT::WARNING,
                )
                .message_type(
                    vk::DebugUtilsMessageTypeFlagsEXT::GENERAL
                        | vk::DebugUtilsMessageTypeFlagsEXT::VALIDATION,
                )
                .pfn_user_callback(Some(on_message)),
            None,
        )?;
        let pd = instance.enumerate_physical_devices()?[0];
        let family = instance
            .get_physical_device_queue_family_properties(pd)
            .iter()
            .position(|f| f.queue_flags.contains(vk::QueueFlags::COMPUTE))
            .ok_or("no compute queue")? as u32;
        let mut f11 =
            vk::PhysicalDeviceVulkan11Features::default().storage_buffer16_bit_access(true);
        let mut f12 = vk::PhysicalDeviceVulkan12Features::default().shader_float16(true);
        let prio = [1.0];
        let qci = [vk::DeviceQueueCreateInfo::default()
            .queue_family_index(family)
            .queue_priorities(&prio)];
        let dexts = [ash::khr::push_descriptor::NAME.as_ptr()];
        let device = instance.create_device(
            pd,
            &vk::DeviceCreateInfo::default()
                .queue_create_infos(&qci)
                .enabled_extension_names(&dexts)
                .push_next(&mut f11)
                .push_next(&mut f12),
            None,
        )?;
        let queue = device.get_device_queue(family, 0);
        let pool = device.create_command_pool(
            &vk::CommandPoolCreateInfo::default().queue_family_index(family),
            None,
        )?;
        let fence = device.create_fence(&vk::FenceCreateInfo::default(), None)?;

        {
            // ---- nbf on the engine's device, set up at load time ------------
            let ctx = Context::from_raw(
                RawDevice {
                    entry: entry.clone(),
                    instance: instance.clone(),
                    physical_device: pd,
                    device: device.clone(),
                    queue_family: family,
                    queue,
                    allocator: None,
                    storage_buffer_16bit: true,
                    shader_float16: true,
                    shader_int8: false,
                    push_descriptor: true,
                },
                &ContextOptions::default(),
            )?;
            let p = Precision::select(ctx.caps(), None)?;
            let models = Models::shipped()?;
            let scene = Scene::open("builtin:sphere")?;
            let (w, h) = (64u32, 48u32);
            let encoder = Encoder::new(&ctx, &models.spec.encoder, models.pixel_encoder(), p)?;
            let opts = PrecomputeOptions {
                width: w,
                height: h,
                target: App::Dpi,
                batch: 64,
            };
            let (latents, _) = precompute(&ctx, &scene, &encoder, &opts, |_, _, _| {})?;
            drop(encoder);
            let mut dpi = NeuralShading::new(&ctx, &models, &latents, p)?;
            dpi.set_light(&ctx, &builtin_sky(models.spec.encoder.map_size))?;

            // ---- one frame in the engine's command buffer -------------------
            let cmd = device.allocate_command_buffers(
                &vk::CommandBufferAllocateInfo::default()
                    .command_pool(pool)
                    .level(vk::CommandBufferLevel::PRIMARY)
                    .command_buffer_count(1),
            )?[0];
            device.begin_command_buffer(cmd, &vk::CommandBufferBeginInfo::default())?;
            // The engine's own work first (here: clearing the RGB rows nbf will
            // overwrite), then the barrier nbf's contract asks for.
            let rgb = dpi.rgb_rows();
            device.cmd_fill_buffer(cmd, rgb.buffer.raw(), 0, vk::WHOLE_SIZE, 0);
            let before = [vk::MemoryBarrier::default()
                .src_access_mask(vk::AccessFlags::TRANSFER_WRITE)
                .dst_access_mask(vk::AccessFlags::SHADER_READ | vk::AccessFlags::SHADER_WRITE)];
            device.cmd_pipeline_barrier(
                cmd,
                vk::PipelineStageFlags::TRANSFER,
                vk::PipelineStageFlags::COMPUTE_SHADER,
                vk::DependencyFlags::empty(),
                &before,
                &[],
                &[],
            );
            let mut rec = ctx.recorder(cmd, true);
            dpi.record_shading(&mut rec, false)?;
            let recording = rec.finish();
            let after = [vk::MemoryBarrier::default()
                .src_access_mask(vk::AccessFlags::SHADER_WRITE)
                .dst_access_mask(vk::AccessFlags::HOST_READ | vk::AccessFlags::TRANSFER_READ)];
            device.cmd_pipeline_barrier(
                cmd,
                vk::PipelineStageFlags::COMPUTE_SHADER,
                vk::PipelineStageFlags::HOST | vk::PipelineStageFlags::TRANSFER,
                vk::DependencyFlags::empty(),
                &after,
                &[],
                &[],
            );
            device.end_command_buffer(cmd)?;
            let cmds = [cmd];
            device.queue_submit(
                queue,
                &[vk::SubmitInfo::default().command_buffers(&cmds)],
                fence,
            )?;
            device.wait_for_fences(&[fence], true, u64::MAX)?;
            let profile = recording.profile()?;
            drop(recording);
            let embedded = dpi.read_rgb(&ctx)?;

            // The same frame standalone (nbf submits): the engine's frame must equal it.
            let (standalone, _) = dpi.frame(&ctx, None)?;
            if embedded != standalone {
                return Err("the embedded frame differs from the standalone one".into());
            }
            std::fs::create_dir_all("out")?;
            let img = to_image(w, h, &latents.index, &embedded);
            nbf::render::output::write_png(
                std::path::Path::new("out/embed.png"),
                &img,
                nbf::render::output::auto_exposure(&img),
            )?;
            println!(
                "embedded DPI frame: {} valid pixels of {w}x{h}, {} dispatches in the engine's command buffer, {:.3} ms device; equal to the standalone frame; wrote out/embed.png",
                latents.index.len(),
                profile.dispatches.len(),
                profile.total_ns() * 1e-6
            );
            device.free_command_buffers(pool, &cmds);
        }

        // ---- engine teardown ------------------------------------------------
        device.destroy_fence(fence, None);
        device.destroy_command_pool(pool, None);
        device.destroy_device(None);
        du.destroy_debug_utils_messenger(messenger, None);
        instance.destroy_instance(None);
    }
    let n = MESSAGES.load(Ordering::SeqCst);
    if n > 0 {
        return Err(format!("{n} validation messages").into());
    }
    Ok(())
}
