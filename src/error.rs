//! One error type for the library: every failure a caller can meet, typed, with
//! enough context (file, kernel, tensor, limit) to act on it.

use std::path::PathBuf;

use ash::vk;

/// Result alias used across nbf.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Everything that can go wrong in nbf, each naming what failed and, where
/// a user can act on it, what to do. Later versions may add variants: a
/// `match` outside nbf keeps a wildcard arm.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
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
    /// `ContextOptions::device` named no device.
    #[error("no Vulkan device matches {selector:?}; available: {available}")]
    DeviceNotFound {
        /// The index or name substring asked for.
        selector: String,
        /// The devices there are, with their indices.
        available: String,
    },
    /// The device lacks something nbf needs.
    #[error("device {device:?} is not supported: {why}")]
    Unsupported {
        /// The device's name.
        device: String,
        /// What it lacks.
        why: String,
    },
    /// A Vulkan call failed.
    #[error("Vulkan call {call} failed: {result}")]
    Vk {
        /// The Vulkan function.
        call: &'static str,
        /// What it returned.
        result: vk::Result,
    },
    /// gpu-allocator failed (out of memory, no suitable memory type...).
    #[error("allocating {what} ({bytes} bytes) failed: {source}")]
    Alloc {
        /// The buffer's name.
        what: String,
        /// Its size.
        bytes: u64,
        /// The allocator's error.
        #[source]
        source: gpu_allocator::AllocationError,
    },
    /// The Rust side of a kernel disagrees with the SPIR-V module's reflection.
    #[error("kernel {kernel}: {why}")]
    KernelInterface {
        /// The kernel.
        kernel: String,
        /// The disagreement.
        why: String,
    },
    /// An engine's shader that calls `nbf_shade.glsl` was compiled for
    /// another interface than the one its weights were set up for
    /// (bindings, specialization constants or precision).
    #[error("shader {shader}: {why}")]
    ShaderInterface {
        /// The engine's name for the module.
        shader: String,
        /// The disagreement, naming the macro that decides it.
        why: String,
    },
    /// A kernel was called with arguments it cannot take.
    #[error("kernel {kernel}: {why}")]
    InvalidArgument {
        /// The kernel or operation.
        kernel: String,
        /// What is wrong with the argument.
        why: String,
    },
    /// A request exceeds a device limit and cannot be split.
    #[error("{what} exceeds the device limit {limit_name} = {limit}")]
    Limit {
        /// The request.
        what: String,
        /// The limit's Vulkan name.
        limit_name: &'static str,
        /// The device's value of it.
        limit: u64,
    },
    /// A weights file is unusable: `tensor` names the tensor (empty when the
    /// file as a whole is the problem).
    #[error("{path}: {}{why}", if tensor.is_empty() { String::new() } else { format!("tensor {tensor:?}: ") })]
    Weights {
        /// The weights file.
        path: PathBuf,
        /// The tensor, or empty.
        tensor: String,
        /// What is wrong.
        why: String,
    },
    /// A file's contents are unusable (format, values); `why` says what to do.
    #[error("{path}: {why}")]
    BadFile {
        /// The file (or folder).
        path: PathBuf,
        /// What is wrong and what to do.
        why: String,
    },
    /// A light named by a `builtin:` form that does not parse or is black.
    #[error("light {spec}: {why}")]
    BadLight {
        /// The light as written.
        spec: String,
        /// What is wrong with it.
        why: String,
    },
    /// A training stage failed inside the tensor library.
    #[error("training ({stage}): {why}")]
    Training {
        /// The stage.
        stage: String,
        /// The tensor library's message.
        why: String,
    },
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
}

impl Error {
    pub(crate) fn vk(call: &'static str) -> impl FnOnce(vk::Result) -> Error {
        move |result| Error::Vk { call, result }
    }
    /// Maps an I/O error on `path` (`.map_err(Error::io(path))`).
    pub fn io(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
        move |source| Error::Io {
            path: path.to_path_buf(),
            source,
        }
    }
    /// An [`Error::InvalidArgument`] of `kernel` (or the operation named).
    pub fn arg(kernel: &str, why: impl Into<String>) -> Error {
        Error::InvalidArgument {
            kernel: kernel.to_string(),
            why: why.into(),
        }
    }
}
