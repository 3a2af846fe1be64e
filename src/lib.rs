#![warn(missing_docs)]
//! nbf: neural basis functions for all-frequency shading (Xu et al. 2022) as
//! hand-written Vulkan compute kernels, each checked against a scalar Rust
//! reference.
//!
//! A spherical function (an environment light, a pixel's transport) is a
//! 3×128×128 equal-area octahedral map; an encoder compresses it to a 3×8×8
//! latent, and small MLPs shade from latents alone: the DPI network gives a
//! diffuse pixel's colour with all-frequency shadows, the TPI network a
//! glossy pixel's, the rotation network rotates a light's latent.
//!
//! # One frame
//!
//! A frame of the DPI application, standalone (nbf submits and waits):
//!
//! ```
//! use nbf::{App, Context, ContextOptions, Models, NeuralShading, PrecomputeOptions, Precision, Scene};
//! use nbf::kernels::encoder::Encoder;
//! use nbf::render::shading::to_image;
//! use nbf::sphere::builtin_sky;
//!
//! # fn main() -> nbf::Result<()> {
//! // The device: nbf's own (Context::from_raw wraps an engine's instead).
//! let ctx = Context::new(&ContextOptions { validation: true, ..Default::default() })?;
//! let precision = Precision::select(ctx.caps(), None)?;
//! let models = Models::shipped()?; // or Models::load(dir) for a baked scene
//!
//! // The scene and its per-pixel latents: traced and encoded once (a real
//! // application keeps them with precompute::precompute_cached).
//! let scene = Scene::open("builtin:sphere")?;
//! let encoder = Encoder::new(&ctx, &models.spec.encoder, models.pixel_encoder(), precision)?;
//! let opts = PrecomputeOptions { width: 12, height: 10, target: App::Dpi, batch: 64 };
//! let (latents, _) = nbf::precompute::precompute(&ctx, &scene, &encoder, &opts, |_, _, _| {})?;
//!
//! // The light, encoded once; then the frame (the light term once, the
//! // fused MLP over the valid pixels), read back as linear RGB.
//! let mut shading = NeuralShading::new(&ctx, &models, &latents, precision)?;
//! shading.set_light(&ctx, &builtin_sky(models.spec.encoder.map_size))?;
//! let (rgb, times) = shading.frame(&ctx, None)?;
//! let image = to_image(latents.width, latents.height, &latents.index, &rgb);
//! assert_eq!(rgb.len(), latents.index.len());
//! assert!(rgb.iter().flatten().all(|v| v.is_finite() && *v >= 0.0));
//! assert_eq!(image.width, 12);
//! println!("{} pixels in {:.3} ms of device time", rgb.len(), times.total());
//! assert_eq!(ctx.validation().errors() + ctx.validation().warnings(), 0);
//! # Ok(())
//! # }
//! ```
//!
//! Into an engine's own command buffer, the last step is
//! [`NeuralShading::record_shading`] on a [`vk::Recorder`] made from the
//! engine's command buffer (`Context::recorder`); docs/guide.md and
//! `examples/embed.rs` show the barriers around it.
//!
//! # Layers
//!
//! Lowest first; a module imports only from layers below it or its own
//! (docs/architecture.md has them with one frame's data flow and the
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
//! - [`render`]: frames per method, the comparison of one light, the
//!   cache of traced views, baked folders, output.
//!
//! Training (pre-training, evaluation, the per-scene bake) is the crate
//! `nbf-train`; the `nbf` command line and its lab tools are `nbf-cli`.
//! The library reads no environment variables and draws nothing: options
//! are arguments, long work reports to a callback.

pub mod basis;
pub mod error;
pub mod hash;
pub mod kernels;
pub mod metrics;
pub mod nn;
pub mod precompute;
pub mod render;
pub mod scene;
pub mod shade;
pub mod sphere;
pub mod vk;

pub use error::{Error, Result};
pub use kernels::Precision;
pub use nn::models::Models;
pub use precompute::{App, Latents, PrecomputeOptions};
pub use render::shading::NeuralShading;
pub use scene::Scene;
pub use sphere::octahedral::SphericalMap;
pub use vk::{Context, ContextOptions, RawDevice};
