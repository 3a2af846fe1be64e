//! The Vulkan runtime: device, memory, pipelines, recording and profiling.

mod context;
mod kernel;
mod memory;
mod pipeline;
mod record;
mod validation;

pub use ash::vk as raw;
pub use context::{
    Capabilities, Context, ContextOptions, CoopMatrixShape, Limits, LimitsOverride, RawDevice,
    describe_device,
};
pub use kernel::{
    Binding, KernelDesc, Pipeline, Reflection, SpecConstants, check_interface, reflect,
};
pub use memory::{Buffer, BufferRange};
pub use record::{Dispatch, KernelSummary, Profile, Recorder, Recording};
pub use validation::ValidationLog;
