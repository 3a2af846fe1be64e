//! Embedding: an engine owns the instance, device and command buffer; nbf
//! wraps them with `Context::from_raw` and only records.
mod common;

use std::ffi::c_void;
use std::sync::atomic::{AtomicU32, Ordering};

use ash::vk;
use nbf::kernels::dense::{self, Activation, Dense, DenseShape};
use nbf::kernels::{Precision, Rows};
use nbf::vk::{Context, ContextOptions, RawDevice};

static ENGINE_VALIDATION_MESSAGES: AtomicU32 = AtomicU32::new(0);

unsafe extern "system" fn engine_callback(
    severity: vk::DebugUtilsMessageSeverityFlagsEXT,
    _: vk::DebugUtilsMessageTypeFlagsEXT,
    data: *const vk::DebugUtilsMessengerCallbackDataEXT<'_>,
    _: *mut c_void,
) -> vk::Bool32 {
    if severity.intersects(
        vk::DebugUtilsMessageSeverityFlagsEXT::ERROR
            | vk::DebugUtilsMessageSeverityFlagsEXT::WARNING,
    ) {
        ENGINE_VALIDATION_MESSAGES.fetch_add(1, Ordering::SeqCst);
        // SAFETY: the layer passes a valid callback data struct.
        let msg = unsafe { (*data).message_as_c_str() }.map(|s| s.to_string_lossy().into_owned());
        eprintln!("[engine validation] {msg:?}");
    }
    vk::FALSE
}

#[test]
fn record_into_the_engines_command_buffer() {
    // SAFETY: a minimal engine-side Vulkan setup, torn down in reverse order.
    unsafe {
        let entry = ash::Entry::load().expect("Vulkan loader");
        let app = vk::ApplicationInfo::default().api_version(vk::API_VERSION_1_3);
        let layers = [c"VK_LAYER_KHRONOS_validation".as_ptr()];
        let exts = [ash::ext::debug_utils::NAME.as_ptr()];
        let enables = [vk::ValidationFeatureEnableEXT::SYNCHRONIZATION_VALIDATION];
        let mut features =
            vk::ValidationFeaturesEXT::default().enabled_validation_features(&enables);
        let instance = entry
            .create_instance(
                &vk::InstanceCreateInfo::default()
                    .application_info(&app)
                    .enabled_layer_names(&layers)
                    .enabled_extension_names(&exts)
                    .push_next(&mut features),
                None,
            )
            .expect("instance with validation (apt-get install vulkan-validationlayers)");
        let du = ash::ext::debug_utils::Instance::new(&entry, &instance);
        let messenger = du
            .create_debug_utils_messenger(
                &vk::DebugUtilsMessengerCreateInfoEXT::default()
                    .message_severity(
                        vk::DebugUtilsMessageSeverityFlagsEXT::ERROR
                            | vk::DebugUtilsMessageSeverityFlagsEXT::WARNING,
                    )
                    .message_type(
                        vk::DebugUtilsMessageTypeFlagsEXT::GENERAL
                            | vk::DebugUtilsMessageTypeFlagsEXT::VALIDATION
                            | vk::DebugUtilsMessageTypeFlagsEXT::PERFORMANCE,
                    )
                    .pfn_user_callback(Some(engine_callback)),
                None,
            )
            .unwrap();
        let pd = instance.enumerate_physical_devices().unwrap()[0];
        let family = instance
            .get_physical_device_queue_family_properties(pd)
            .iter()
            .position(|f| f.queue_flags.contains(vk::QueueFlags::COMPUTE))
            .unwrap() as u32;
        let mut f11 =
            vk::PhysicalDeviceVulkan11Features::default().storage_buffer16_bit_access(true);
        let mut f12 = vk::PhysicalDeviceVulkan12Features::default().shader_float16(true);
        let prio = [1.0];
        let qci = [vk::DeviceQueueCreateInfo::default()
            .queue_family_index(family)
            .queue_priorities(&prio)];
        let dexts = [ash::khr::push_descriptor::NAME.as_ptr()];
        let device = instance
            .create_device(
                pd,
                &vk::DeviceCreateInfo::default()
                    .queue_create_infos(&qci)
                    .enabled_extension_names(&dexts)
                    .push_next(&mut f11)
                    .push_next(&mut f12),
                None,
            )
            .unwrap();
        let queue = device.get_device_queue(family, 0);

        {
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
            )
            .unwrap();
            let p = Precision::select(ctx.caps(), None).unwrap();
            let mut rng = common::Rng::new(5);
            let shape = DenseShape {
                k: 40,
                m: 24,
                act: Activation::LeakyRelu(0.1),
            };
            let w: Vec<f32> = rng
                .vec(24 * 40, 0.3)
                .into_iter()
                .map(|v| p.round(v))
                .collect();
            let b: Vec<f32> = rng.vec(24, 0.1).into_iter().map(|v| p.round(v)).collect();
            let x: Vec<f32> = rng
                .vec(300 * 40, 1.0)
                .into_iter()
                .map(|v| p.round(v))
                .collect();
            let layer = Dense::new(&ctx, shape, &w, &b, p).unwrap();
            let xr = Rows::upload(&ctx, "x", &x, 300, 40, p).unwrap();
            let yr = Rows::new(&ctx, "y", 300, 24, p).unwrap();

            // The engine's own frame: its own pool, command buffer, work and barriers.
            let pool = device
                .create_command_pool(
                    &vk::CommandPoolCreateInfo::default().queue_family_index(family),
                    None,
                )
                .unwrap();
            let cmd = device
                .allocate_command_buffers(
                    &vk::CommandBufferAllocateInfo::default()
                        .command_pool(pool)
                        .level(vk::CommandBufferLevel::PRIMARY)
                        .command_buffer_count(1),
                )
                .unwrap()[0];
            device
                .begin_command_buffer(cmd, &vk::CommandBufferBeginInfo::default())
                .unwrap();
            // Engine work before nbf: clear y with a transfer (nbf overwrites it).
            device.cmd_fill_buffer(cmd, yr.buffer.raw(), 0, vk::WHOLE_SIZE, 0x7e00_7e00);
            let before = [vk::MemoryBarrier::default()
                .src_access_mask(vk::AccessFlags::TRANSFER_WRITE)
                .dst_access_mask(vk::AccessFlags::SHADER_WRITE | vk::AccessFlags::SHADER_READ)];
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
            layer.record(&mut rec, &xr, &yr).unwrap();
            let recording = rec.finish();
            let after = [vk::MemoryBarrier::default()
                .src_access_mask(vk::AccessFlags::SHADER_WRITE)
                .dst_access_mask(vk::AccessFlags::HOST_READ)];
            device.cmd_pipeline_barrier(
                cmd,
                vk::PipelineStageFlags::COMPUTE_SHADER,
                vk::PipelineStageFlags::HOST,
                vk::DependencyFlags::empty(),
                &after,
                &[],
                &[],
            );
            device.end_command_buffer(cmd).unwrap();
            let fence = device
                .create_fence(&vk::FenceCreateInfo::default(), None)
                .unwrap();
            let cmds = [cmd];
            device
                .queue_submit(
                    queue,
                    &[vk::SubmitInfo::default().command_buffers(&cmds)],
                    fence,
                )
                .unwrap();
            device.wait_for_fences(&[fence], true, u64::MAX).unwrap();
            let prof = recording.profile().unwrap();
            assert_eq!(prof.dispatches.len(), 1);
            drop(recording);
            let got = yr.read(&ctx).unwrap();
            let want = dense::reference(&x, 300, shape, &w, &b);
            for (i, (g, r)) in got.iter().zip(&want).enumerate() {
                assert!(
                    (g - r).abs() <= 1e-3 * r.abs().max(1.0),
                    "output {i}: {g} vs {r}"
                );
            }
            device.destroy_fence(fence, None);
            device.destroy_command_pool(pool, None);
            // nbf objects (and the context) drop here; the device stays the engine's.
        }
        device.destroy_device(None);
        du.destroy_debug_utils_messenger(messenger, None);
        instance.destroy_instance(None);
    }
    assert_eq!(
        ENGINE_VALIDATION_MESSAGES.load(Ordering::SeqCst),
        0,
        "validation messages (see stderr)"
    );
}
