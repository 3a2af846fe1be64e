//! nbf: neural basis functions for all-frequency shading (Xu et al. 2022) as
//! hand-written Vulkan compute kernels, each checked against a scalar Rust
//! reference.
//!
//! - [`vk`]: the runtime (device, buffers, pipelines, recording, profiling).
//! - [`kernels`]: one module per kernel family: the typed launcher and the
//!   scalar reference side by side.
//! - [`bake`]: a scene's own fine-tuned shading net, the paper's per-scene
//!   regime (the training itself needs the feature `train`).

pub mod bake;
pub mod basis;
pub mod error;
pub mod kernels;
pub mod metrics;
pub mod nn;
pub mod render;
pub mod scene;
pub mod sphere;
pub mod vk;

pub use error::{Error, Result};
