//! nbf: neural basis functions for all-frequency shading (Xu et al. 2022) as
//! hand-written Vulkan compute kernels, each checked against a scalar Rust
//! reference.
//!
//! Layers, lowest first; a module imports only from layers below it or its
//! own (docs/architecture.md has them with one frame's data flow and the
//! kernel conventions):
//! - [`vk`] (the runtime: device, buffers, pipelines, recording,
//!   profiling), [`sphere`] (the octahedral map, environment maps,
//!   rotation), [`basis`] (SH, Haar wavelets, spherical Gaussians),
//!   [`metrics`], [`hash`] (cache keys, seeded numbers), [`nn`] (the
//!   networks' shapes, weights and light rule) and [`scene`] (meshes,
//!   camera, materials, the CPU-built BVH);
//! - [`kernels`]: one module per kernel family, the typed launcher and the
//!   scalar reference side by side;
//! - [`precompute`]: tracing a view's per-pixel maps and encoding them into
//!   latents, with the latent cache;
//! - [`render`]: frames per method, comparisons, benches, stress;
//! - training (`train`, feature `train`) and [`bake`], a scene's own
//!   fine-tuned shading net (the paper's per-scene regime).

pub mod bake;
pub mod basis;
pub mod error;
pub mod hash;
pub mod kernels;
pub mod metrics;
pub mod nn;
pub mod precompute;
pub mod render;
pub mod scene;
pub mod sphere;
#[cfg(feature = "train")]
pub mod train;
pub mod vk;

pub use error::{Error, Result};
