//! The scene precompute: for every valid pixel the spherical functions the
//! renderer needs (DPI: the transport map; TPI: the visibility map and the
//! BRDF slice), traced on the device and encoded to latents on the device
//! in batches, streaming: only the fp16 latents are kept, so peak memory is
//! bounded by the batch size (300k maps of 3×128×128 would be 59 GB).
//!
//! Results are cached on disk under a key of (scene geometry and materials,
//! camera, resolution, map size, target, encoder spec and weights): a changed
//! key recomputes, a truncated or corrupt file is detected by its length and
//! checksum and recomputed, never half-read; files are written atomically.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use half::f16;

use crate::error::{Error, Result};
use crate::kernels::bvh::BvhTracer;
use crate::kernels::encoder::Encoder;
use crate::kernels::transport::{FLAG_NOTHING_ABOVE, MapKind, PixelRecord, TransportMaps};
use crate::kernels::{Precision, Rows};
use crate::nn::ConvWeights;
use crate::scene::Scene;
use crate::scene::bvh::geometry_key;
use crate::vk::Context;
use gbuffer::GBuffer;

pub use crate::scene::App;

pub mod gbuffer;
pub mod surface;
pub mod surface_file;

/// What to precompute.
#[derive(Clone, Debug)]
pub struct PrecomputeOptions {
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// The application (its maps per pixel).
    pub target: App,
    /// Pixels traced and encoded per batch (bounds device memory).
    pub batch: usize,
}

/// The per-pixel latents of one image.
#[derive(Clone, Debug, PartialEq)]
pub struct Latents {
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// The application the latents are for.
    pub target: App,
    /// Raster index of each valid pixel.
    pub index: Vec<u32>,
    /// Values per latent.
    pub latent: usize,
    /// Per valid pixel, `target.kinds().len()` latents one after another.
    pub data: Vec<f16>,
}

impl Latents {
    /// Latents per pixel (DPI 1: transport; TPI 2: visibility, BRDF slice).
    pub fn maps_per_pixel(&self) -> usize {
        self.target.kinds().len()
    }
    /// The `k`-th latent of valid pixel `i`.
    pub fn get(&self, i: usize, k: usize) -> &[f16] {
        let o = (i * self.maps_per_pixel() + k) * self.latent;
        &self.data[o..o + self.latent]
    }
}

/// What a precompute did.
#[derive(Clone, Debug, Default)]
pub struct PrecomputeStats {
    /// Pixels that see geometry.
    pub valid_pixels: usize,
    /// Valid pixels that traced nothing (no geometry above their tangent plane).
    pub skipped_pixels: usize,
    /// Shadow rays traced (texels above both horizons of pixels that trace).
    pub rays: u64,
    /// Time of the primary rays.
    pub gbuffer: Duration,
    /// Time of tracing and encoding.
    pub trace_and_encode: Duration,
    /// Batches traced.
    pub batches: usize,
    /// Device memory held while the batches ran (gpu-allocator's live
    /// allocations, BVH and scene buffers included).
    pub peak_device_bytes: u64,
    /// The latents came from the cache file.
    pub from_cache: bool,
    /// Map values beyond fp16's range that the tracing clamped (sharp
    /// specular peaks in BRDF slices); 0 in fp32 storage.
    pub saturated: u64,
    /// Why an existing cache file was not used (corrupt, truncated, another
    /// version): it was recomputed and rewritten. A library does not print;
    /// the caller decides whether to warn.
    pub cache_rejected: Option<String>,
}

/// FNV-1a, the cache keys' hash (stable across machines and runs).
pub(crate) use crate::hash::fnv1a as fnv;

/// Adds a camera (eye, target, field of view) to an FNV-1a hash.
pub fn hash_camera(h: &mut u64, c: &crate::scene::camera::Camera) {
    for v in c
        .eye
        .to_array()
        .iter()
        .chain(&c.target.to_array())
        .chain(&[c.fov_y])
    {
        fnv(h, &v.to_bits().to_le_bytes());
    }
}

pub(crate) fn hash_scene(h: &mut u64, scene: &Scene) {
    fnv(h, &geometry_key(&scene.mesh).to_le_bytes());
    for m in &scene.mesh.materials {
        for v in m
            .base_color
            .iter()
            .chain(&[m.roughness, m.metallic, m.specular])
        {
            fnv(h, &v.to_bits().to_le_bytes());
        }
    }
}

/// The identity of a scene's geometry and materials (not its camera): the
/// same scene gives the same key on every machine and run. A baked weights
/// folder records it, so that it is not used on another scene by mistake.
pub fn scene_key(scene: &Scene) -> u64 {
    let mut h = crate::hash::FNV_OFFSET;
    fnv(&mut h, b"nbf-scene-v1");
    hash_scene(&mut h, scene);
    h
}

/// The cache key of a precompute.
pub fn cache_key(
    scene: &Scene,
    opts: &PrecomputeOptions,
    encoder: &Encoder,
    weights: &ConvWeights,
) -> u64 {
    let mut h = crate::hash::FNV_OFFSET;
    fnv(&mut h, b"nbf-latents-v1");
    hash_scene(&mut h, scene);
    hash_camera(&mut h, &scene.camera);
    for v in [opts.width, opts.height, opts.target.code()] {
        fnv(&mut h, &v.to_le_bytes());
    }
    hash_encoder(&mut h, encoder, weights);
    h
}

/// Adds an encoder's spec, precision and weights to a hash.
pub(crate) fn hash_encoder(h: &mut u64, encoder: &Encoder, weights: &ConvWeights) {
    fnv(
        h,
        format!("{:?}{:?}", encoder.spec, encoder.precision).as_bytes(),
    );
    for (w, b) in &weights.layers {
        fnv(h, bytemuck::cast_slice(w));
        fnv(h, bytemuck::cast_slice(b));
    }
}

const MAGIC: &[u8; 8] = b"NBFLAT\x00\x01";

/// The cache file of a key in `dir`.
pub fn cache_path(dir: &Path, key: u64) -> PathBuf {
    dir.join(format!("latents-{key:016x}.nbflat"))
}

/// Writes `l` under `key` atomically (a temporary file renamed into place).
pub fn write_cache(path: &Path, key: u64, l: &Latents) -> Result<()> {
    let mut b = Vec::with_capacity(48 + 4 * l.index.len() + 2 * l.data.len());
    b.extend_from_slice(MAGIC);
    b.extend_from_slice(&key.to_le_bytes());
    for v in [
        l.width,
        l.height,
        l.target.code(),
        l.latent as u32,
        l.index.len() as u32,
        0,
    ] {
        b.extend_from_slice(&v.to_le_bytes());
    }
    b.extend_from_slice(bytemuck::cast_slice(&l.index));
    b.extend_from_slice(bytemuck::cast_slice(&l.data));
    let mut h = crate::hash::FNV_OFFSET;
    fnv(&mut h, &b);
    b.extend_from_slice(&h.to_le_bytes());
    let io = |e| Error::Io {
        path: path.to_path_buf(),
        source: e,
    };
    if let Some(d) = path.parent() {
        std::fs::create_dir_all(d).map_err(io)?;
    }
    let tmp = path.with_extension(format!("tmp{}", std::process::id()));
    std::fs::write(&tmp, &b).map_err(|e| Error::Io {
        path: tmp.clone(),
        source: e,
    })?;
    std::fs::rename(&tmp, path).map_err(io)
}

/// Reads the cache file of `key`: `Ok(None)` when it is missing; an error
/// (which callers treat as "recompute") when it is truncated, corrupt, or
/// holds another key.
pub fn read_cache(path: &Path, key: u64) -> Result<Option<Latents>> {
    let b = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => {
            return Err(Error::Io {
                path: path.to_path_buf(),
                source: e,
            });
        }
    };
    parse_cache(&b, path, key).map(Some)
}

/// A cache file's bytes (what [`read_cache`] reads; `path` names it in
/// errors): every length is checked before it is used, and so are the
/// pixel indices (inside the image, strictly increasing), so a file that
/// passes is safe to scatter into its image. What the fuzz target `cache`
/// feeds.
pub fn parse_cache(b: &[u8], path: &Path, key: u64) -> Result<Latents> {
    let bad = |why: &str| Error::BadFile {
        path: path.to_path_buf(),
        why: why.to_string(),
    };
    if b.len() < 48 || &b[..8] != MAGIC {
        return Err(bad(
            "not an nbf latent cache file, or truncated before its header",
        ));
    }
    let u32_at = |o: usize| u32::from_le_bytes(b[o..o + 4].try_into().expect("4 bytes"));
    let stored_key = u64::from_le_bytes(b[8..16].try_into().expect("8 bytes"));
    let (width, height, target, latent, count) = (
        u32_at(16),
        u32_at(20),
        u32_at(24),
        u32_at(28) as usize,
        u32_at(32) as usize,
    );
    let target = match target {
        0 => App::Dpi,
        1 => App::Tpi,
        _ => return Err(bad("unknown target")),
    };
    let want = count
        .checked_mul(target.kinds().len())
        .and_then(|v| v.checked_mul(latent))
        .and_then(|values| {
            4usize
                .checked_mul(count)?
                .checked_add(values.checked_mul(2)?)?
                .checked_add(48)
        });
    let Some(want) = want else {
        return Err(bad("the header's sizes overflow: corrupt"));
    };
    if b.len() != want {
        return Err(bad(&format!(
            "{} bytes where the header announces {want}: truncated or corrupt",
            b.len()
        )));
    }
    let mut h = crate::hash::FNV_OFFSET;
    fnv(&mut h, &b[..want - 8]);
    if h.to_le_bytes() != b[want - 8..] {
        return Err(bad("checksum mismatch: corrupt"));
    }
    if stored_key != key {
        return Err(bad("written for another key"));
    }
    let index: Vec<u32> = bytemuck::pod_collect_to_vec(&b[40..40 + 4 * count]);
    let pixels = width as u64 * height as u64;
    if index.iter().any(|&i| i as u64 >= pixels) || index.windows(2).any(|w| w[0] >= w[1]) {
        return Err(bad(
            "pixel indices outside the image or not increasing: corrupt",
        ));
    }
    let data: Vec<f16> = bytemuck::pod_collect_to_vec(&b[40 + 4 * count..want - 8]);
    Ok(Latents {
        width,
        height,
        target,
        index,
        latent,
        data,
    })
}

fn device_bytes(ctx: &Context) -> u64 {
    ctx.allocator()
        .lock()
        .map(|a| a.generate_report().total_allocated_bytes)
        .unwrap_or(0)
}

/// Per-batch device buffers, (re)allocated only when the batch size changes.
struct BatchBuffers {
    pixels: usize,
    maps: Rows,
    scratch: crate::kernels::encoder::EncoderScratch,
    latents: Rows,
}

/// The map tracing and encoding of a precompute, for any shading points.
pub(crate) struct MapBatches<'a> {
    /// The scene's BVH on the device.
    pub tracer: &'a BvhTracer,
    /// The maps' encoder.
    pub encoder: &'a Encoder,
    /// The maps of each point, in the order of its latents.
    pub kinds: &'a [MapKind],
    /// Points traced and encoded per batch (clamped to one storage binding).
    pub batch: usize,
}

impl MapBatches<'_> {
    /// Traces the maps of `records`, encodes them and appends each record's
    /// latents (one per kind) to `data`, in batches; `after_batch(done,
    /// rays, data)` is called after each with the records done so far.
    pub fn trace_and_encode(
        &self,
        ctx: &Context,
        records: &[PixelRecord],
        stats: &mut PrecomputeStats,
        data: &mut Vec<f16>,
        mut after_batch: impl FnMut(usize, u64, &[f16]) -> Result<()>,
    ) -> Result<()> {
        let encoder = self.encoder;
        let n = encoder.spec.map_size;
        let p: Precision = encoder.precision;
        let kernel = TransportMaps::new(ctx, p)?;
        let latent = encoder.spec.output_width();
        let batch = self.batch.max(1).min(TransportMaps::max_batch(ctx, n, p));
        // Texel directions once, to count the rays a point traces.
        let dirs: Vec<glam::Vec3> = (0..n * n)
            .map(|t| {
                glam::Vec3::from(crate::sphere::octahedral::square_to_sphere([
                    ((t % n) as f32 + 0.5) / n as f32,
                    ((t / n) as f32 + 0.5) / n as f32,
                ]))
            })
            .collect();
        let mut bufs: Option<BatchBuffers> = None;
        let mut done = 0;
        for chunk in records.chunks(batch) {
            let count = chunk.len();
            if bufs.as_ref().map(|b| b.pixels) != Some(count) {
                // Free the old size first: peak memory stays one batch.
                drop(bufs.take());
                bufs = Some(BatchBuffers {
                    pixels: count,
                    maps: Rows::new(ctx, "precompute.maps", count * n * n, 3, p)?,
                    scratch: encoder.scratch(ctx, count)?,
                    latents: Rows::new(ctx, "precompute.latents", count, latent, p)?,
                });
            }
            let b = bufs.as_ref().expect("allocated above");
            let px = TransportMaps::upload_pixels(ctx, "precompute.pixels", chunk)?;
            let mut batch_latents = Vec::with_capacity(self.kinds.len());
            for &kind in self.kinds {
                ctx.run(|rec| {
                    kernel.record(rec, self.tracer, kind, &px, count, n, &b.maps)?;
                    rec.compute_barrier();
                    encoder.record(rec, &b.maps, &b.scratch, &b.latents)
                })?;
                batch_latents.push(b.latents.read_f16(ctx)?);
                stats.peak_device_bytes = stats.peak_device_bytes.max(device_bytes(ctx));
            }
            for i in 0..count {
                for l in &batch_latents {
                    data.extend_from_slice(&l[i * latent..(i + 1) * latent]);
                }
            }
            if self.kinds.iter().any(|&k| k != MapKind::Brdf) {
                for r in chunk.iter().filter(|r| r.flags & FLAG_NOTHING_ABOVE == 0) {
                    let (nrm, ng) = (glam::Vec3::from(r.normal), glam::Vec3::from(r.geo_normal));
                    stats.rays += dirs
                        .iter()
                        .filter(|w| nrm.dot(**w) > 0.0 && ng.dot(**w) > 0.0)
                        .count() as u64;
                }
            }
            stats.batches += 1;
            done += count;
            after_batch(done, stats.rays, data)?;
        }
        stats.saturated += kernel.take_saturated(ctx)? as u64;
        Ok(())
    }
}

/// Traces and encodes the latents of `scene` at `opts` (no cache; see
/// [`precompute_cached`]). `encoder` is the per-pixel maps' encoder, built
/// from [`Models::pixel_encoder`](crate::nn::models::Models::pixel_encoder)
/// (the shipped heads read its latents, not the lights' encoder's).
/// `progress` is called after every batch with (pixels done, pixels in
/// all, rays so far).
pub fn precompute(
    ctx: &Context,
    scene: &Scene,
    encoder: &Encoder,
    opts: &PrecomputeOptions,
    mut progress: impl FnMut(usize, usize, u64),
) -> Result<(Latents, PrecomputeStats)> {
    if opts.width == 0 || opts.height == 0 || opts.batch == 0 {
        return Err(Error::arg(
            "precompute",
            "resolution and batch size must be positive",
        ));
    }
    let mut stats = PrecomputeStats::default();
    let t0 = Instant::now();
    let bvh = scene.bvh();
    let tracer = BvhTracer::from_bvh(ctx, &bvh)?;
    let g = GBuffer::trace(ctx, &tracer, &bvh, scene, opts.width, opts.height)?;
    stats.gbuffer = t0.elapsed();
    stats.valid_pixels = g.pixels.len();
    stats.skipped_pixels = g
        .pixels
        .iter()
        .filter(|r| r.flags & FLAG_NOTHING_ABOVE != 0)
        .count();
    let latent = encoder.spec.output_width();
    let mut data: Vec<f16> =
        Vec::with_capacity(g.pixels.len() * opts.target.kinds().len() * latent);
    let t1 = Instant::now();
    let total = g.pixels.len();
    let batches = MapBatches {
        tracer: &tracer,
        encoder,
        kinds: opts.target.kinds(),
        batch: opts.batch,
    };
    batches.trace_and_encode(ctx, &g.pixels, &mut stats, &mut data, |done, rays, _| {
        progress(done, total, rays);
        Ok(())
    })?;
    stats.trace_and_encode = t1.elapsed();
    Ok((
        Latents {
            width: opts.width,
            height: opts.height,
            target: opts.target,
            index: g.index,
            latent,
            data,
        },
        stats,
    ))
}

/// [`precompute`] through the cache in `cache_dir` (None: no cache).
/// `progress(done, pixels, rays)` is called after each batch of traced
/// pixels (not when the cache has the latents), for the caller to draw.
pub fn precompute_cached(
    ctx: &Context,
    scene: &Scene,
    encoder: &Encoder,
    weights: &ConvWeights,
    opts: &PrecomputeOptions,
    cache_dir: Option<&Path>,
    progress: impl FnMut(usize, usize, u64),
) -> Result<(Latents, PrecomputeStats, Option<PathBuf>)> {
    let key = cache_key(scene, opts, encoder, weights);
    let path = cache_dir.map(|d| cache_path(d, key));
    let mut rejected = None;
    if let Some(path) = &path {
        match read_cache(path, key) {
            Ok(Some(l)) => {
                let stats = PrecomputeStats {
                    valid_pixels: l.index.len(),
                    from_cache: true,
                    ..Default::default()
                };
                return Ok((l, stats, Some(path.clone())));
            }
            Ok(None) => {}
            Err(e) => rejected = Some(e.to_string()),
        }
    }
    let (l, mut stats) = precompute(ctx, scene, encoder, opts, progress)?;
    stats.cache_rejected = rejected;
    if let Some(path) = &path {
        write_cache(path, key, &l)?;
    }
    Ok((l, stats, path))
}
