//! Instance, device and queue: created by nbf (`Context::new`) or wrapped from
//! an engine that already owns them (`Context::from_raw`).

use std::collections::HashMap;
use std::ffi::{CStr, c_char};
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use ash::vk;
use gpu_allocator::vulkan::{Allocator, AllocatorCreateDesc};

use super::kernel::{Pipeline, PipelineKey};
use super::validation::{self, ValidationLog};
use crate::error::{Error, Result};

/// How to create a [`Context`].
#[derive(Clone, Debug, Default)]
pub struct ContextOptions {
    /// Device index (as listed by `nbf info`) or a case-insensitive substring of
    /// its name. `None` picks discrete > integrated > CPU.
    pub device: Option<String>,
    /// Enable the Khronos validation layer with synchronization validation and
    /// count its messages (see [`Context::validation`]).
    pub validation: bool,
    /// Folder for an on-disk `VkPipelineCache`, one file per pipelineCacheUUID.
    pub pipeline_cache_dir: Option<PathBuf>,
    /// Use descriptor pools even where VK_KHR_push_descriptor exists (tests the fallback).
    pub no_push_descriptor: bool,
    /// Do not enable 16-bit storage or fp16 arithmetic (tests the fp32 fallback).
    pub no_fp16: bool,
    /// Upload and download through staging buffers and queue copies even on
    /// unified-memory devices (the discrete-GPU path, testable on lavapipe).
    pub force_staging: bool,
    /// Pretend the device has smaller limits, so splitting can be tested cheaply.
    pub limits_override: LimitsOverride,
}

/// One matrix shape VK_NV_cooperative_matrix reports.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CoopMatrixShape {
    /// Rows of A and C.
    pub m: u32,
    /// Columns of B and C.
    pub n: u32,
    /// Columns of A, rows of B.
    pub k: u32,
    /// Component types of A, B, C and D ("f16", "f32", or "other").
    pub types: [&'static str; 4],
    /// Subgroup scope (the only scope the kernels use).
    pub subgroup_scope: bool,
}

impl CoopMatrixShape {
    /// The shape mlp_tiled.comp's coopmat variant is written for.
    pub fn is_f16_16x16x16(&self) -> bool {
        (self.m, self.n, self.k) == (16, 16, 16)
            && self.types == ["f16", "f16", "f32", "f32"]
            && self.subgroup_scope
    }
}

impl std::fmt::Display for CoopMatrixShape {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let [a, b, c, d] = self.types;
        write!(
            f,
            "{}x{}x{} {a} x {b} + {c} -> {d}{}",
            self.m,
            self.n,
            self.k,
            if self.subgroup_scope {
                ""
            } else {
                " (not subgroup scope)"
            }
        )
    }
}

/// Smaller-than-real limits for tests; `None` keeps the device's value.
#[derive(Clone, Copy, Debug, Default)]
pub struct LimitsOverride {
    /// maxStorageBufferRange.
    pub max_storage_buffer_range: Option<u64>,
    /// maxUniformBufferRange.
    pub max_uniform_buffer_range: Option<u64>,
    /// maxTexelBufferElements.
    pub max_texel_buffer_elements: Option<u64>,
    /// maxComputeWorkGroupCount.
    pub max_workgroup_count: Option<[u32; 3]>,
}

/// The limits nbf's launchers respect.
#[derive(Clone, Copy, Debug)]
pub struct Limits {
    /// maxStorageBufferRange.
    pub max_storage_buffer_range: u64,
    /// maxUniformBufferRange.
    pub max_uniform_buffer_range: u64,
    /// maxTexelBufferElements.
    pub max_texel_buffer_elements: u64,
    /// maxComputeWorkGroupCount.
    pub max_workgroup_count: [u32; 3],
    /// maxComputeWorkGroupSize.
    pub max_workgroup_size: [u32; 3],
    /// maxComputeWorkGroupInvocations.
    pub max_workgroup_invocations: u32,
    /// maxComputeSharedMemorySize.
    pub max_shared_memory: u32,
    /// maxPushConstantsSize.
    pub max_push_constants_size: u32,
    /// minStorageBufferOffsetAlignment.
    pub min_storage_buffer_offset_alignment: u64,
    /// minUniformBufferOffsetAlignment.
    pub min_uniform_buffer_offset_alignment: u64,
    /// minTexelBufferOffsetAlignment.
    pub min_texel_buffer_offset_alignment: u64,
}

/// What the device offers and what nbf enabled on it.
#[derive(Clone, Debug)]
pub struct Capabilities {
    /// The device's name.
    pub device_name: String,
    /// Discrete, integrated, CPU, ...
    pub device_type: vk::PhysicalDeviceType,
    /// The device's Vulkan version.
    pub api_version: u32,
    /// The driver's name and version.
    pub driver: String,
    /// `storageBuffer16BitAccess` enabled.
    pub storage_buffer_16bit: bool,
    /// `shaderFloat16` enabled.
    pub shader_float16: bool,
    /// `shaderInt8` enabled.
    pub shader_int8: bool,
    /// The subgroup size of compute shaders.
    pub subgroup_size: u32,
    /// Subgroup operations in compute shaders.
    pub subgroup_ops: vk::SubgroupFeatureFlags,
    /// VK_KHR_push_descriptor enabled.
    pub push_descriptor: bool,
    /// Timestamps on the compute queue, and the tick length in ns.
    pub timestamps: bool,
    /// Nanoseconds per timestamp tick.
    pub timestamp_period_ns: f32,
    /// Host-visible memory is device memory (CPU device or integrated GPU): no staging.
    pub unified_memory: bool,
    /// The pipeline cache's UUID (names its file).
    pub pipeline_cache_uuid: [u8; 16],
    /// The limits nbf respects.
    pub limits: Limits,
    /// Shapes of VK_NV_cooperative_matrix, where nbf enabled it (empty: none).
    pub cooperative_matrix: Vec<CoopMatrixShape>,
}

impl Capabilities {
    /// A CPU device (lavapipe, SwiftShader).
    pub fn is_cpu(&self) -> bool {
        self.device_type == vk::PhysicalDeviceType::CPU
    }

    /// The most loop iterations one shader invocation may run, where the
    /// driver has such a limit: llvmpipe (lavapipe) counts the iterations of
    /// every loop of an invocation together and ends them all, silently, at
    /// 65,535 (Mesa gallivm's LP_MAX_TGSI_LOOP_ITERATIONS). Kernels whose
    /// loop count grows with their shape check it (`kernels::baselines`).
    pub fn loop_iteration_limit(&self) -> Option<u64> {
        self.device_name
            .contains("llvmpipe")
            .then_some(LLVMPIPE_LOOP_ITERATIONS)
    }
}

/// Mesa gallivm's LP_MAX_TGSI_LOOP_ITERATIONS.
pub const LLVMPIPE_LOOP_ITERATIONS: u64 = 65535;

/// A device the caller already owns, for [`Context::from_raw`].
pub struct RawDevice {
    /// Keeps the Vulkan loader loaded for as long as anything uses the device.
    #[allow(dead_code)]
    pub entry: ash::Entry,
    /// The engine's instance.
    pub instance: ash::Instance,
    /// The physical device.
    pub physical_device: vk::PhysicalDevice,
    /// The engine's device.
    pub device: ash::Device,
    /// A queue family with COMPUTE, and the queue nbf submits to in `run()`.
    pub queue_family: u32,
    /// The queue nbf submits to in `run()`.
    pub queue: vk::Queue,
    /// The caller's allocator, shared; `None` makes nbf create one on the device.
    pub allocator: Option<Arc<Mutex<Allocator>>>,
    /// Features the caller enabled when it created the device.
    pub storage_buffer_16bit: bool,
    /// `shaderFloat16` enabled.
    pub shader_float16: bool,
    /// `shaderInt8` enabled.
    pub shader_int8: bool,
    /// Whether the caller enabled VK_KHR_push_descriptor.
    pub push_descriptor: bool,
}

/// State shared by the context and everything created from it (buffers,
/// pipelines, recordings); destroyed when the last of them is dropped.
pub(crate) struct Shared {
    /// Keeps the Vulkan loader loaded for as long as anything uses the device.
    #[allow(dead_code)]
    pub entry: ash::Entry,
    pub instance: ash::Instance,
    pub physical: vk::PhysicalDevice,
    pub device: ash::Device,
    pub queue: Mutex<vk::Queue>,
    pub queue_family: u32,
    pub allocator: Option<Arc<Mutex<Allocator>>>,
    pub caps: Capabilities,
    pub push_desc: Option<ash::khr::push_descriptor::Device>,
    pub cmd_pool: Mutex<vk::CommandPool>,
    pub pipeline_cache: vk::PipelineCache,
    pub cache_path: Option<PathBuf>,
    pub pipelines: Mutex<HashMap<PipelineKey, Arc<Pipeline>>>,
    pub force_staging: bool,
    owned: bool,
    debug: Option<(ash::ext::debug_utils::Instance, vk::DebugUtilsMessengerEXT)>,
    pub validation: Arc<ValidationLog>,
}

impl Shared {
    pub fn allocator(&self) -> &Arc<Mutex<Allocator>> {
        self.allocator
            .as_ref()
            .expect("allocator lives as long as Shared")
    }
}

impl Drop for Shared {
    fn drop(&mut self) {
        // SAFETY: everything below was created from this device/instance, and
        // every object that used it holds an Arc<Shared>, so none is alive.
        unsafe {
            let _ = self.device.device_wait_idle();
            super::kernel::save_cache(
                &self.device,
                self.pipeline_cache,
                self.cache_path.as_deref(),
            );
            if let Ok(mut p) = self.pipelines.lock() {
                for (_, pipe) in p.drain() {
                    pipe.destroy(&self.device);
                }
            }
            self.device
                .destroy_pipeline_cache(self.pipeline_cache, None);
            if let Ok(pool) = self.cmd_pool.lock() {
                self.device.destroy_command_pool(*pool, None);
            }
            // Our allocator must free its blocks while the device lives.
            self.allocator.take();
            if self.owned {
                self.device.destroy_device(None);
            }
            if let Some((du, m)) = self.debug.take() {
                du.destroy_debug_utils_messenger(m, None);
            }
            if self.owned {
                self.instance.destroy_instance(None);
            }
        }
    }
}

/// The nbf runtime on one device and one compute queue. Cheap to share
/// (`&Context` across threads: it is `Send + Sync`; submissions lock the queue).
pub struct Context {
    pub(crate) shared: Arc<Shared>,
}

const VK_12: u32 = vk::API_VERSION_1_2;

fn cstr_array(a: &[c_char]) -> String {
    // SAFETY: Vulkan fixed-size name arrays are NUL-terminated.
    unsafe { CStr::from_ptr(a.as_ptr()) }
        .to_string_lossy()
        .into_owned()
}

/// One line per physical device, for errors and `nbf info`.
pub fn describe_device(instance: &ash::Instance, pd: vk::PhysicalDevice, index: usize) -> String {
    // SAFETY: pd comes from this instance.
    let p = unsafe { instance.get_physical_device_properties(pd) };
    format!(
        "[{index}] {} ({:?}, Vulkan {}.{})",
        cstr_array(&p.device_name),
        p.device_type,
        vk::api_version_major(p.api_version),
        vk::api_version_minor(p.api_version)
    )
}

fn type_rank(t: vk::PhysicalDeviceType) -> u32 {
    match t {
        vk::PhysicalDeviceType::DISCRETE_GPU => 4,
        vk::PhysicalDeviceType::INTEGRATED_GPU => 3,
        vk::PhysicalDeviceType::VIRTUAL_GPU => 2,
        vk::PhysicalDeviceType::CPU => 1,
        _ => 0,
    }
}

fn compute_family(instance: &ash::Instance, pd: vk::PhysicalDevice) -> Option<(u32, u32)> {
    // SAFETY: pd comes from this instance.
    let fams = unsafe { instance.get_physical_device_queue_family_properties(pd) };
    // Prefer a compute-only family (async compute on GPUs), else any with COMPUTE.
    let pick = |only: bool| {
        fams.iter().enumerate().find(|(_, f)| {
            f.queue_flags.contains(vk::QueueFlags::COMPUTE)
                && (!only || !f.queue_flags.contains(vk::QueueFlags::GRAPHICS))
        })
    };
    pick(true)
        .or_else(|| pick(false))
        .map(|(i, f)| (i as u32, f.timestamp_valid_bits))
}

/// Picks a physical device: explicit selector (index or name substring), else
/// the best-ranked type (discrete > integrated > virtual > CPU).
fn select_device(
    instance: &ash::Instance,
    selector: Option<&str>,
) -> Result<(vk::PhysicalDevice, u32, u32)> {
    // SAFETY: plain query on a live instance.
    let pds = unsafe { instance.enumerate_physical_devices() }
        .map_err(|e| Error::NoDevice(format!(" (vkEnumeratePhysicalDevices: {e})")))?;
    if pds.is_empty() {
        return Err(Error::NoDevice(String::new()));
    }
    let available = || {
        pds.iter()
            .enumerate()
            .map(|(i, &pd)| describe_device(instance, pd, i))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let usable = |pd: vk::PhysicalDevice| {
        // SAFETY: pd from this instance.
        let p = unsafe { instance.get_physical_device_properties(pd) };
        p.api_version >= VK_12 && compute_family(instance, pd).is_some()
    };
    let chosen = if let Some(sel) = selector.filter(|s| !s.trim().is_empty()) {
        let sel = sel.trim();
        let found = if let Ok(i) = sel.parse::<usize>() {
            pds.get(i).copied()
        } else {
            let low = sel.to_lowercase();
            pds.iter().copied().find(|&pd| {
                // SAFETY: pd from this instance.
                let p = unsafe { instance.get_physical_device_properties(pd) };
                cstr_array(&p.device_name).to_lowercase().contains(&low)
            })
        };
        let pd = found.ok_or_else(|| Error::DeviceNotFound {
            selector: sel.to_string(),
            available: available(),
        })?;
        if !usable(pd) {
            return Err(Error::Unsupported {
                device: describe_device(instance, pd, 0),
                why: "nbf needs Vulkan 1.2 and a queue family with COMPUTE".into(),
            });
        }
        pd
    } else {
        pds.iter()
            .copied()
            .filter(|&pd| usable(pd))
            .max_by_key(|&pd| {
                // SAFETY: pd from this instance.
                type_rank(unsafe { instance.get_physical_device_properties(pd) }.device_type)
            })
            .ok_or_else(|| {
                Error::NoDevice(format!(
                    " with Vulkan 1.2 and a compute queue (found: {})",
                    available()
                ))
            })?
    };
    let (family, ts_bits) = compute_family(instance, chosen).expect("checked usable");
    Ok((chosen, family, ts_bits))
}

impl Context {
    /// Creates an instance and a device (see [`ContextOptions`]).
    pub fn new(opts: &ContextOptions) -> Result<Context> {
        // SAFETY: loading the system Vulkan loader.
        let entry = unsafe { ash::Entry::load() }.map_err(|e| Error::NoLoader(e.to_string()))?;
        let log = Arc::new(ValidationLog::default());
        let (instance, debug) = create_instance(&entry, opts.validation, &log)?;
        let opened = open_device(&entry, &instance, opts);
        let d = match opened {
            Ok(d) => d,
            Err(e) => {
                // SAFETY: no device was created.
                unsafe {
                    if let Some((du, m)) = debug {
                        du.destroy_debug_utils_messenger(m, None);
                    }
                    instance.destroy_instance(None);
                }
                return Err(e);
            }
        };
        Self::assemble(Assemble {
            entry,
            instance,
            physical: d.physical,
            device: d.device,
            queue: d.queue,
            queue_family: d.family,
            allocator: None,
            s16: d.enabled.s16,
            f16: d.enabled.f16,
            i8: d.enabled.i8,
            push: d.enabled.push,
            coop: d.enabled.coop,
            owned: true,
            debug,
            log,
            opts: opts.clone(),
        })
    }

    /// Wraps a device the caller owns. nbf creates its own command pool,
    /// pipeline cache and (unless given one) allocator on it, and destroys only
    /// those: the instance and device stay the caller's, and must outlive every
    /// nbf object made from this context.
    pub fn from_raw(raw: RawDevice, opts: &ContextOptions) -> Result<Context> {
        Self::assemble(Assemble {
            entry: raw.entry,
            instance: raw.instance,
            physical: raw.physical_device,
            device: raw.device,
            queue: raw.queue,
            queue_family: raw.queue_family,
            allocator: raw.allocator,
            s16: raw.storage_buffer_16bit && !opts.no_fp16,
            f16: raw.shader_float16 && !opts.no_fp16,
            i8: raw.shader_int8,
            push: raw.push_descriptor && !opts.no_push_descriptor,
            // Not known to be enabled on the caller's device.
            coop: Vec::new(),
            owned: false,
            debug: None,
            log: Arc::new(ValidationLog::default()),
            opts: opts.clone(),
        })
    }

    fn assemble(a: Assemble) -> Result<Context> {
        let Assemble {
            entry,
            instance,
            physical,
            device,
            queue,
            queue_family,
            allocator,
            s16,
            f16,
            i8,
            push,
            coop,
            owned,
            debug,
            log,
            opts,
        } = a;
        // From here on, Shared's Drop cleans up whatever was created.
        let mut caps = query_caps(&instance, physical, queue_family, s16, f16, i8, push, &opts);
        caps.cooperative_matrix = coop;
        let push_desc = push.then(|| ash::khr::push_descriptor::Device::new(&instance, &device));
        let mut shared = Shared {
            entry,
            instance,
            physical,
            device,
            queue: Mutex::new(queue),
            queue_family,
            allocator: None,
            caps,
            push_desc,
            cmd_pool: Mutex::new(vk::CommandPool::null()),
            pipeline_cache: vk::PipelineCache::null(),
            cache_path: None,
            pipelines: Mutex::new(HashMap::new()),
            force_staging: opts.force_staging,
            owned,
            debug,
            validation: log,
        };
        shared.allocator = Some(match allocator {
            Some(a) => a,
            None => {
                let a = Allocator::new(&AllocatorCreateDesc {
                    instance: shared.instance.clone(),
                    device: shared.device.clone(),
                    physical_device: physical,
                    debug_settings: Default::default(),
                    buffer_device_address: false,
                    allocation_sizes: Default::default(),
                })
                .map_err(|e| Error::Alloc {
                    what: "the allocator".into(),
                    bytes: 0,
                    source: e,
                })?;
                Arc::new(Mutex::new(a))
            }
        });
        let pci = vk::CommandPoolCreateInfo::default()
            .queue_family_index(queue_family)
            .flags(
                vk::CommandPoolCreateFlags::TRANSIENT
                    | vk::CommandPoolCreateFlags::RESET_COMMAND_BUFFER,
            );
        // SAFETY: valid create info.
        let pool = unsafe { shared.device.create_command_pool(&pci, None) }
            .map_err(Error::vk("vkCreateCommandPool"))?;
        *shared.cmd_pool.get_mut().expect("fresh mutex") = pool;
        (shared.pipeline_cache, shared.cache_path) = super::kernel::create_cache(
            &shared.device,
            &shared.caps.pipeline_cache_uuid,
            opts.pipeline_cache_dir.as_deref(),
        )?;
        Ok(Context {
            shared: Arc::new(shared),
        })
    }

    /// What the device offers and what nbf enabled.
    pub fn caps(&self) -> &Capabilities {
        &self.shared.caps
    }
    /// The limits nbf respects (after any override).
    pub fn limits(&self) -> &Limits {
        &self.shared.caps.limits
    }
    /// The validation log (all zero when validation is off).
    pub fn validation(&self) -> &ValidationLog {
        &self.shared.validation
    }
    /// The validation log, kept past the context's end: what the layer
    /// reports while the device is destroyed (objects never destroyed, i.e.
    /// leaks) lands here after the last `Context` handle is dropped.
    pub fn validation_log(&self) -> std::sync::Arc<ValidationLog> {
        self.shared.validation.clone()
    }
    /// The device.
    pub fn device(&self) -> &ash::Device {
        &self.shared.device
    }
    /// The instance.
    pub fn instance(&self) -> &ash::Instance {
        &self.shared.instance
    }
    /// The physical device.
    pub fn physical_device(&self) -> vk::PhysicalDevice {
        self.shared.physical
    }
    /// The compute queue's family.
    pub fn queue_family(&self) -> u32 {
        self.shared.queue_family
    }
    /// The allocator nbf uses (the caller's one, for `from_raw` with an allocator).
    pub fn allocator(&self) -> Arc<Mutex<Allocator>> {
        self.shared.allocator().clone()
    }
    /// Lists every physical device the loader sees (for `nbf info`).
    pub fn list_devices() -> Result<Vec<String>> {
        // SAFETY: loader + throwaway instance.
        unsafe {
            let entry = ash::Entry::load().map_err(|e| Error::NoLoader(e.to_string()))?;
            let app = vk::ApplicationInfo::default().api_version(VK_12);
            let inst = entry
                .create_instance(
                    &vk::InstanceCreateInfo::default().application_info(&app),
                    None,
                )
                .map_err(instance_error)?;
            let pds = inst.enumerate_physical_devices().unwrap_or_default();
            let v = pds
                .iter()
                .enumerate()
                .map(|(i, &pd)| describe_device(&inst, pd, i))
                .collect();
            inst.destroy_instance(None);
            Ok(v)
        }
    }
}

/// vkCreateInstance fails with INCOMPATIBLE_DRIVER when the loader finds no
/// driver at all: say so, with the package that provides one.
fn instance_error(result: vk::Result) -> Error {
    match result {
        vk::Result::ERROR_INCOMPATIBLE_DRIVER | vk::Result::ERROR_INITIALIZATION_FAILED => {
            Error::NoDevice(format!(
                " (vkCreateInstance: {result}: the loader found no Vulkan driver)"
            ))
        }
        result => Error::Vk {
            call: "vkCreateInstance",
            result,
        },
    }
}

/// The validation layer's messenger on an instance.
type Messenger = (ash::ext::debug_utils::Instance, vk::DebugUtilsMessengerEXT);

/// A Vulkan 1.2+ instance; with `validation`, the Khronos layer with
/// synchronization validation and a messenger counting into `log`.
fn create_instance(
    entry: &ash::Entry,
    validation: bool,
    log: &Arc<ValidationLog>,
) -> Result<(ash::Instance, Option<Messenger>)> {
    // SAFETY: plain queries.
    let inst_version = unsafe { entry.try_enumerate_instance_version() }
        .map_err(Error::vk("vkEnumerateInstanceVersion"))?
        .unwrap_or(vk::API_VERSION_1_0);
    if inst_version < VK_12 {
        return Err(Error::NoDevice(format!(
            " (the Vulkan loader is version {}.{}; nbf needs 1.2)",
            vk::api_version_major(inst_version),
            vk::api_version_minor(inst_version)
        )));
    }
    let api = inst_version.min(vk::API_VERSION_1_3);
    let app = vk::ApplicationInfo::default()
        .application_name(c"nbf")
        .engine_name(c"nbf")
        .api_version(api);
    let mut layers: Vec<*const c_char> = Vec::new();
    let mut exts: Vec<*const c_char> = Vec::new();
    if validation {
        // SAFETY: plain query.
        let have = unsafe { entry.enumerate_instance_layer_properties() }
            .map_err(Error::vk("vkEnumerateInstanceLayerProperties"))?;
        if !have
            .iter()
            .any(|l| cstr_array(&l.layer_name) == validation::LAYER_NAME.to_str().unwrap())
        {
            return Err(Error::Unsupported {
                device: "instance".into(),
                why: "validation was requested but VK_LAYER_KHRONOS_validation is not installed \
                      (apt-get install vulkan-validationlayers)"
                    .into(),
            });
        }
        layers.push(validation::LAYER_NAME.as_ptr());
        exts.push(ash::ext::debug_utils::NAME.as_ptr());
    }
    let enables = [vk::ValidationFeatureEnableEXT::SYNCHRONIZATION_VALIDATION];
    let mut vfeatures = vk::ValidationFeaturesEXT::default().enabled_validation_features(&enables);
    let mut inst_messenger = validation::messenger_info(log);
    let mut ici = vk::InstanceCreateInfo::default()
        .application_info(&app)
        .enabled_layer_names(&layers)
        .enabled_extension_names(&exts);
    if validation {
        ici = ici.push_next(&mut vfeatures).push_next(&mut inst_messenger);
    }
    // SAFETY: valid create info.
    let instance = unsafe { entry.create_instance(&ici, None) }.map_err(instance_error)?;
    if !validation {
        return Ok((instance, None));
    }
    let du = ash::ext::debug_utils::Instance::new(entry, &instance);
    // SAFETY: valid create info; log outlives the messenger (both in Shared).
    match unsafe { du.create_debug_utils_messenger(&validation::messenger_info(log), None) } {
        Ok(m) => Ok((instance, Some((du, m)))),
        Err(e) => {
            // SAFETY: nothing else was created from the instance.
            unsafe { instance.destroy_instance(None) };
            Err(Error::Vk {
                call: "vkCreateDebugUtilsMessengerEXT",
                result: e,
            })
        }
    }
}

/// What nbf enables on a device: 16-bit storage, fp16 and int8 arithmetic,
/// push descriptors, and the cooperative-matrix shapes (empty: not enabled).
struct Enabled {
    s16: bool,
    f16: bool,
    i8: bool,
    push: bool,
    coop: Vec<CoopMatrixShape>,
    memory_model: bool,
}

/// A device created by nbf, its queue and what was enabled on it.
struct OpenedDevice {
    physical: vk::PhysicalDevice,
    family: u32,
    device: ash::Device,
    queue: vk::Queue,
    enabled: Enabled,
}

/// Queries `pd`'s features and extensions and picks what nbf can use.
fn device_features(
    entry: &ash::Entry,
    instance: &ash::Instance,
    pd: vk::PhysicalDevice,
    opts: &ContextOptions,
) -> Result<Enabled> {
    let mut f11 = vk::PhysicalDeviceVulkan11Features::default();
    let mut f12 = vk::PhysicalDeviceVulkan12Features::default();
    {
        let mut f2 = vk::PhysicalDeviceFeatures2::default()
            .push_next(&mut f11)
            .push_next(&mut f12);
        // SAFETY: device supports 1.2 (checked), so these structs are valid.
        unsafe { instance.get_physical_device_features2(pd, &mut f2) };
    }
    let want16 = !opts.no_fp16;
    let s16 = want16 && f11.storage_buffer16_bit_access == vk::TRUE;
    let f16 = want16 && f12.shader_float16 == vk::TRUE;
    let i8 = f12.shader_int8 == vk::TRUE;
    // SAFETY: plain query.
    let dev_exts = unsafe { instance.enumerate_device_extension_properties(pd) }
        .map_err(Error::vk("vkEnumerateDeviceExtensionProperties"))?;
    let has_ext = |name: &CStr| {
        dev_exts
            .iter()
            .any(|e| cstr_array(&e.extension_name) == name.to_str().unwrap_or(""))
    };
    let push = !opts.no_push_descriptor && has_ext(ash::khr::push_descriptor::NAME);
    // Cooperative matrices: only with fp16 (the kernel's inputs), and only
    // when the feature is there; the shapes decide whether the kernel runs.
    // The kernel's GLSL (GL_KHR_memory_scope_semantics) puts the module
    // in the Vulkan memory model: that feature too.
    let coop = if s16
        && f16
        && f12.vulkan_memory_model == vk::TRUE
        && has_ext(ash::nv::cooperative_matrix::NAME)
    {
        coop_matrix_shapes(entry, instance, pd)
    } else {
        Vec::new()
    };
    Ok(Enabled {
        s16,
        f16,
        i8,
        push,
        memory_model: !coop.is_empty(),
        coop,
    })
}

/// Selects the device `opts` names (or the best) and creates it with one
/// compute queue and what [`device_features`] picked.
fn open_device(
    entry: &ash::Entry,
    instance: &ash::Instance,
    opts: &ContextOptions,
) -> Result<OpenedDevice> {
    let (pd, family, _ts_bits) = select_device(instance, opts.device.as_deref())?;
    let enabled = device_features(entry, instance, pd, opts)?;
    let mut dexts: Vec<*const c_char> = Vec::new();
    if enabled.push {
        dexts.push(ash::khr::push_descriptor::NAME.as_ptr());
    }
    if !enabled.coop.is_empty() {
        dexts.push(ash::nv::cooperative_matrix::NAME.as_ptr());
    }
    let mut ecoop =
        vk::PhysicalDeviceCooperativeMatrixFeaturesNV::default().cooperative_matrix(true);
    let mut e11 =
        vk::PhysicalDeviceVulkan11Features::default().storage_buffer16_bit_access(enabled.s16);
    let mut e12 = vk::PhysicalDeviceVulkan12Features::default()
        .shader_float16(enabled.f16)
        .shader_int8(enabled.i8)
        .vulkan_memory_model(enabled.memory_model);
    let prio = [1.0f32];
    let qci = [vk::DeviceQueueCreateInfo::default()
        .queue_family_index(family)
        .queue_priorities(&prio)];
    let dci = vk::DeviceCreateInfo::default()
        .queue_create_infos(&qci)
        .enabled_extension_names(&dexts)
        .push_next(&mut e11)
        .push_next(&mut e12);
    let dci = if enabled.coop.is_empty() {
        dci
    } else {
        dci.push_next(&mut ecoop)
    };
    // SAFETY: valid create info for this physical device.
    let device =
        unsafe { instance.create_device(pd, &dci, None) }.map_err(Error::vk("vkCreateDevice"))?;
    // SAFETY: queue 0 of the family we created.
    let queue = unsafe { device.get_device_queue(family, 0) };
    Ok(OpenedDevice {
        physical: pd,
        family,
        device,
        queue,
        enabled,
    })
}

struct Assemble {
    entry: ash::Entry,
    instance: ash::Instance,
    physical: vk::PhysicalDevice,
    device: ash::Device,
    queue: vk::Queue,
    queue_family: u32,
    allocator: Option<Arc<Mutex<Allocator>>>,
    s16: bool,
    f16: bool,
    i8: bool,
    push: bool,
    coop: Vec<CoopMatrixShape>,
    owned: bool,
    debug: Option<(ash::ext::debug_utils::Instance, vk::DebugUtilsMessengerEXT)>,
    log: Arc<ValidationLog>,
    opts: ContextOptions,
}

#[allow(clippy::too_many_arguments)]
fn query_caps(
    instance: &ash::Instance,
    pd: vk::PhysicalDevice,
    family: u32,
    s16: bool,
    f16: bool,
    i8: bool,
    push: bool,
    opts: &ContextOptions,
) -> Capabilities {
    let mut sg = vk::PhysicalDeviceSubgroupProperties::default();
    let mut drv = vk::PhysicalDeviceDriverProperties::default();
    let mut p2 = vk::PhysicalDeviceProperties2::default()
        .push_next(&mut sg)
        .push_next(&mut drv);
    // SAFETY: 1.2 device; valid chain.
    unsafe { instance.get_physical_device_properties2(pd, &mut p2) };
    let p = p2.properties;
    // SAFETY: plain query.
    let fams = unsafe { instance.get_physical_device_queue_family_properties(pd) };
    let ts_bits = fams
        .get(family as usize)
        .map_or(0, |f| f.timestamp_valid_bits);
    let l = p.limits;
    let o = opts.limits_override;
    let limits = Limits {
        max_storage_buffer_range: o
            .max_storage_buffer_range
            .unwrap_or(u64::MAX)
            .min(l.max_storage_buffer_range as u64),
        max_uniform_buffer_range: o
            .max_uniform_buffer_range
            .unwrap_or(u64::MAX)
            .min(l.max_uniform_buffer_range as u64),
        max_texel_buffer_elements: o
            .max_texel_buffer_elements
            .unwrap_or(u64::MAX)
            .min(l.max_texel_buffer_elements as u64),
        max_workgroup_count: match o.max_workgroup_count {
            Some(c) => [
                c[0].min(l.max_compute_work_group_count[0]),
                c[1].min(l.max_compute_work_group_count[1]),
                c[2].min(l.max_compute_work_group_count[2]),
            ],
            None => l.max_compute_work_group_count,
        },
        max_workgroup_size: l.max_compute_work_group_size,
        max_workgroup_invocations: l.max_compute_work_group_invocations,
        max_shared_memory: l.max_compute_shared_memory_size,
        max_push_constants_size: l.max_push_constants_size,
        min_storage_buffer_offset_alignment: l.min_storage_buffer_offset_alignment,
        min_uniform_buffer_offset_alignment: l.min_uniform_buffer_offset_alignment,
        min_texel_buffer_offset_alignment: l.min_texel_buffer_offset_alignment,
    };
    let unified = matches!(
        p.device_type,
        vk::PhysicalDeviceType::CPU | vk::PhysicalDeviceType::INTEGRATED_GPU
    );
    Capabilities {
        device_name: cstr_array(&p.device_name),
        device_type: p.device_type,
        api_version: p.api_version,
        driver: format!(
            "{} {}",
            cstr_array(&drv.driver_name),
            cstr_array(&drv.driver_info)
        ),
        storage_buffer_16bit: s16,
        shader_float16: f16,
        shader_int8: i8,
        subgroup_size: sg.subgroup_size,
        subgroup_ops: sg.supported_operations,
        push_descriptor: push,
        // timestamp_valid_bits > 0 is what makes timestamps valid on this queue family.
        timestamps: ts_bits > 0,
        timestamp_period_ns: l.timestamp_period,
        unified_memory: unified,
        pipeline_cache_uuid: p.pipeline_cache_uuid,
        limits,
        cooperative_matrix: Vec::new(),
    }
}

/// The shapes VK_NV_cooperative_matrix reports for `pd`.
fn coop_matrix_shapes(
    entry: &ash::Entry,
    instance: &ash::Instance,
    pd: vk::PhysicalDevice,
) -> Vec<CoopMatrixShape> {
    let mut feat = vk::PhysicalDeviceCooperativeMatrixFeaturesNV::default();
    let mut f2 = vk::PhysicalDeviceFeatures2::default().push_next(&mut feat);
    // SAFETY: the extension is present on pd; valid chain.
    unsafe { instance.get_physical_device_features2(pd, &mut f2) };
    let mut props = vk::PhysicalDeviceCooperativeMatrixPropertiesNV::default();
    let mut p2 = vk::PhysicalDeviceProperties2::default().push_next(&mut props);
    // SAFETY: as above.
    unsafe { instance.get_physical_device_properties2(pd, &mut p2) };
    let compute = props
        .cooperative_matrix_supported_stages
        .contains(vk::ShaderStageFlags::COMPUTE);
    if feat.cooperative_matrix != vk::TRUE || !compute {
        return Vec::new();
    }
    let ext = ash::nv::cooperative_matrix::Instance::new(entry, instance);
    let get = ext
        .fp()
        .get_physical_device_cooperative_matrix_properties_nv;
    let mut n = 0u32;
    // SAFETY: count query, then a fill of exactly that many default structs.
    let props = unsafe {
        if get(pd, &mut n, std::ptr::null_mut()) != vk::Result::SUCCESS {
            return Vec::new();
        }
        let mut v = vec![vk::CooperativeMatrixPropertiesNV::default(); n as usize];
        let r = get(pd, &mut n, v.as_mut_ptr());
        if r != vk::Result::SUCCESS && r != vk::Result::INCOMPLETE {
            return Vec::new();
        }
        v.truncate(n as usize);
        v
    };
    let ty = |t: vk::ComponentTypeNV| match t {
        vk::ComponentTypeNV::FLOAT16 => "f16",
        vk::ComponentTypeNV::FLOAT32 => "f32",
        _ => "other",
    };
    props
        .iter()
        .map(|p| CoopMatrixShape {
            m: p.m_size,
            n: p.n_size,
            k: p.k_size,
            types: [ty(p.a_type), ty(p.b_type), ty(p.c_type), ty(p.d_type)],
            subgroup_scope: p.scope == vk::ScopeNV::SUBGROUP,
        })
        .collect()
}
