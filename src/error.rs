//! One error type for the library: every failure a caller can meet, typed, with
//! enough context (file, kernel, tensor, limit) to act on it.

use std::path::PathBuf;

use ash::vk;

/// Result alias used across nbf.
pub type Result<T, E = Error> = std::result::Result<T, E>;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The Vulkan loader (libvulkan.so.1) could not be opened.
    #[error(
        "no Vulkan loader found ({0}); install one, e.g. `apt-get install libvulkan1 mesa-vulkan-drivers` \
         (mesa-vulkan-drivers provides lavapipe, a CPU Vulkan device)"
    )]
    NoLoader(String),
    /// The loader works but lists no usable physical device.
    #[error(
        "no Vulkan device found{0}; install a driver, e.g. `apt-get install mesa-vulkan-drivers` for lavapipe (CPU)"
    )]
    NoDevice(String),
    /// `NBF_DEVICE` / `ContextOptions::device` named no device.
    #[error("no Vulkan device matches {selector:?}; available: {available}")]
    DeviceNotFound { selector: String, available: String },
    /// The device lacks something nbf needs.
    #[error("device {device:?} is not supported: {why}")]
    Unsupported { device: String, why: String },
    /// A Vulkan call failed.
    #[error("Vulkan call {call} failed: {result}")]
    Vk {
        call: &'static str,
        result: vk::Result,
    },
    /// gpu-allocator failed (out of memory, no suitable memory type...).
    #[error("allocating {what} ({bytes} bytes) failed: {source}")]
    Alloc {
        what: String,
        bytes: u64,
        #[source]
        source: gpu_allocator::AllocationError,
    },
    /// The Rust side of a kernel disagrees with the SPIR-V module's reflection.
    #[error("kernel {kernel}: {why}")]
    KernelInterface { kernel: String, why: String },
    /// A kernel was called with arguments it cannot take.
    #[error("kernel {kernel}: {why}")]
    InvalidArgument { kernel: String, why: String },
    /// A request exceeds a device limit and cannot be split.
    #[error("{what} exceeds the device limit {limit_name} = {limit}")]
    Limit {
        what: String,
        limit_name: &'static str,
        limit: u64,
    },
    /// A weights file is unusable: `tensor` names the tensor (empty when the
    /// file as a whole is the problem).
    #[error("{path}: {}{why}", if tensor.is_empty() { String::new() } else { format!("tensor {tensor:?}: ") })]
    Weights {
        path: PathBuf,
        tensor: String,
        why: String,
    },
    /// A file's contents are unusable (format, values); `why` says what to do.
    #[error("{path}: {why}")]
    BadFile { path: PathBuf, why: String },
    /// A light named by a `builtin:` form that does not parse or is black.
    #[error("environment variable {name}: {why}")]
    BadEnv { name: &'static str, why: String },

    #[error("light {spec}: {why}")]
    BadLight { spec: String, why: String },
    /// A training stage failed inside the tensor library.
    #[error("training ({stage}): {why}")]
    Training { stage: String, why: String },
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

impl Error {
    pub(crate) fn vk(call: &'static str) -> impl FnOnce(vk::Result) -> Error {
        move |result| Error::Vk { call, result }
    }
    /// Maps an I/O error on `path` (`.map_err(Error::io(path))`).
    pub(crate) fn io(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
        move |source| Error::Io {
            path: path.to_path_buf(),
            source,
        }
    }
    pub(crate) fn arg(kernel: &str, why: impl Into<String>) -> Error {
        Error::InvalidArgument {
            kernel: kernel.to_string(),
            why: why.into(),
        }
    }
}
