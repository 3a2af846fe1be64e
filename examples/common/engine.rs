//! The engine side that nbf's examples share: a Vulkan instance with the
//! Khronos validation layer (synchronization validation on) whose messages
//! are counted, a device with one queue, a command pool and a fence, and
//! nbf's context over that device (`Context::from_raw`). Any validation
//! message fails the example (`Engine::messages`).

use std::ffi::c_void;
use std::sync::atomic::{AtomicU32, Ordering};

use ash::vk;
use nbf::vk::{Context, ContextOptions, RawDevice};

/// Validation errors and warnings so far.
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

/// The engine's Vulkan objects.
pub struct Engine {
    pub entry: ash::Entry,
    pub instance: ash::Instance,
    pub debug: ash::ext::debug_utils::Instance,
    pub messenger: vk::DebugUtilsMessengerEXT,
    pub pd: vk::PhysicalDevice,
    pub family: u32,
    pub device: ash::Device,
    pub queue: vk::Queue,
    pub pool: vk::CommandPool,
    pub fence: vk::Fence,
}

impl Engine {
    /// The instance with the validation layer (synchronization validation
    /// on), a device with a queue of a family that has `queue_flags`
    /// (compute, and graphics for a render pass), a command pool and a fence.
    pub unsafe fn create(
        queue_flags: vk::QueueFlags,
    ) -> Result<Engine, Box<dyn std::error::Error>> {
        // SAFETY: plain object creation; destroyed in `destroy`.
        unsafe {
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
                .position(|f| f.queue_flags.contains(queue_flags))
                .ok_or(format!("no queue family with {queue_flags:?}"))?
                as u32;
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
                &vk::CommandPoolCreateInfo::default()
                    .queue_family_index(family)
                    .flags(vk::CommandPoolCreateFlags::RESET_COMMAND_BUFFER),
                None,
            )?;
            let fence = device.create_fence(&vk::FenceCreateInfo::default(), None)?;
            Ok(Engine {
                entry,
                instance,
                debug: du,
                messenger,
                pd,
                family,
                device,
                queue,
                pool,
                fence,
            })
        }
    }

    /// nbf on the engine's device.
    pub fn nbf_context(&self) -> Result<Context, Box<dyn std::error::Error>> {
        Ok(Context::from_raw(
            RawDevice {
                entry: self.entry.clone(),
                instance: self.instance.clone(),
                physical_device: self.pd,
                device: self.device.clone(),
                queue_family: self.family,
                queue: self.queue,
                allocator: None,
                storage_buffer_16bit: true,
                shader_float16: true,
                shader_int8: false,
                push_descriptor: true,
            },
            &ContextOptions::default(),
        )?)
    }

    /// Teardown, after every nbf object on the device is dropped.
    pub unsafe fn destroy(self) {
        // SAFETY: nothing uses these objects any more.
        unsafe {
            self.device.destroy_fence(self.fence, None);
            self.device.destroy_command_pool(self.pool, None);
            self.device.destroy_device(None);
            self.debug
                .destroy_debug_utils_messenger(self.messenger, None);
            self.instance.destroy_instance(None);
        }
    }

    /// A primary command buffer of the engine's pool (the caller frees it).
    pub fn command_buffer(&self) -> Result<vk::CommandBuffer, vk::Result> {
        // SAFETY: a live device and pool.
        let cmds = unsafe {
            self.device.allocate_command_buffers(
                &vk::CommandBufferAllocateInfo::default()
                    .command_pool(self.pool)
                    .level(vk::CommandBufferLevel::PRIMARY)
                    .command_buffer_count(1),
            )?
        };
        Ok(cmds[0])
    }

    /// Submits `cmd` (ended) and waits for it.
    ///
    /// # Safety
    /// `cmd` is a command buffer of this device, recorded and ended, and
    /// what it uses lives until this returns.
    pub unsafe fn submit_and_wait(&self, cmd: vk::CommandBuffer) -> Result<(), vk::Result> {
        let cmds = [cmd];
        // SAFETY: the caller's contract; the fence is ours and idle.
        unsafe {
            self.device.reset_fences(&[self.fence])?;
            self.device.queue_submit(
                self.queue,
                &[vk::SubmitInfo::default().command_buffers(&cmds)],
                self.fence,
            )?;
            self.device.wait_for_fences(&[self.fence], true, u64::MAX)
        }
    }
}

/// Validation errors and warnings reported so far (any fails an example).
pub fn messages() -> u32 {
    MESSAGES.load(Ordering::SeqCst)
}

/// An example's whole life: the engine with a queue of `queue_flags`,
/// `work` on it (every nbf object made inside it is dropped when it
/// returns), the engine's teardown, and an error for any validation
/// message.
pub fn run_with(
    queue_flags: vk::QueueFlags,
    work: impl FnOnce(&Engine) -> Result<(), Box<dyn std::error::Error>>,
) -> Result<(), Box<dyn std::error::Error>> {
    // SAFETY: the engine's objects outlive every nbf object (dropped inside
    // `work`), and are destroyed once.
    let engine = unsafe { Engine::create(queue_flags)? };
    let r = work(&engine);
    unsafe { engine.destroy() };
    r?;
    match messages() {
        0 => Ok(()),
        n => Err(format!("{n} validation messages").into()),
    }
}
