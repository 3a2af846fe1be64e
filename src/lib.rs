//! nbf: neural basis functions for all-frequency shading (Xu et al. 2022) as
//! hand-written Vulkan compute kernels, each checked against a scalar Rust
//! reference.
//!
//! Layers, lowest first (docs/architecture.md has them with one frame's
//! data flow and the kernel conventions):
//! - [`vk`] (the runtime: device, buffers, pipelines, recording,
//!   profiling), [`sphere`] (the octahedral map, environment maps,
//!   rotation), [`basis`] (SH, Haar wavelets, spherical Gaussians),
//!   [`metrics`], and the network shapes of [`nn`];
//! - [`kernels`]: one module per kernel family, the typed launcher and the
//!   scalar reference side by side;
//! - [`scene`]: meshes, camera and materials, and the precompute that
//!   traces and encodes a view's per-pixel maps;
//! - [`render`]: frames per method, comparisons, benches, stress;
//! - training (`nn::train`, feature `train`) and [`bake`], a scene's own
//!   fine-tuned shading net (the paper's per-scene regime).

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
