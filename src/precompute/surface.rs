//! The surface precompute: the DPI transport maps traced at a scene's
//! surface points ([`SurfacePoints`]) and encoded to latents, with no camera
//! anywhere: the latents serve every view. The same batches as a view's
//! precompute; cached under a key of (scene geometry and materials,
//! tessellation, map size, encoder spec and weights), and resumable: with a
//! cache folder, the points done so far are checkpointed to a partial file
//! that a later run continues from.

use std::path::{Path, PathBuf};
use std::time::Instant;

use half::f16;

use super::{
    Latents, MapBatches, PrecomputeStats, cache_path, fnv, hash_encoder, hash_scene, parse_cache,
    read_cache, write_cache,
};
use crate::error::{Error, Result};
use crate::kernels::bvh::BvhTracer;
use crate::kernels::encoder::Encoder;
use crate::kernels::transport::{FLAG_NOTHING_ABOVE, PixelRecord};
use crate::nn::ConvWeights;
use crate::scene::bvh::{SceneBvh, geometry_key};
use crate::scene::surface::SurfacePoints;
use crate::scene::{App, Scene};
use crate::vk::Context;

/// How a surface precompute runs.
#[derive(Clone, Debug)]
pub struct SurfacePrecompute {
    /// Points traced and encoded per batch (bounds device memory).
    pub batch: usize,
    /// The least time between two checkpoints of the points done (with a
    /// cache folder).
    pub checkpoint_every: std::time::Duration,
}

impl Default for SurfacePrecompute {
    fn default() -> SurfacePrecompute {
        SurfacePrecompute {
            batch: 64,
            checkpoint_every: std::time::Duration::from_secs(5),
        }
    }
}

/// The latents of surface points: one row per point, as a `points` × 1
/// image whose index is 0..points (what [`Latents`] of a view holds per
/// valid pixel).
pub fn point_latents(target: App, points: usize, latent: usize, data: Vec<f16>) -> Latents {
    Latents {
        width: points as u32,
        height: 1,
        target,
        index: (0..points as u32).collect(),
        latent,
        data,
    }
}

/// Each point's shading record for the map kernels: position, normals,
/// material, and the flag for points whose hemisphere holds no geometry
/// of `bvh` (the scene's). The view direction, which diffuse transport
/// does not read, is the normal.
pub fn point_records(surface: &SurfacePoints, bvh: &SceneBvh) -> Vec<PixelRecord> {
    let mesh = &surface.mesh;
    let eps = mesh.ray_offset();
    (0..surface.len())
        .map(|i| {
            let p = mesh.positions[i];
            let n = mesh.normals[i];
            let ng = surface.geo_normals[i];
            let m = mesh.materials[surface.point_materials[i] as usize];
            let flags = if bvh.geometry_above(p, ng, eps) {
                0
            } else {
                FLAG_NOTHING_ABOVE
            };
            PixelRecord::shading_point((p, n, ng, n), &m, eps, flags)
        })
        .collect()
}

/// A position inside one triangle of a surface's tessellated mesh: the
/// triangle's index and the barycentric weights of its three corners (in
/// the triangle's vertex order, summing to 1), the weights a frame
/// interpolates the corners' colours by.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InteriorSample {
    /// The triangle (an index into the mesh's triangles).
    pub triangle: u32,
    /// Its corners' weights.
    pub weights: [f32; 3],
}

/// The shading record at each of `samples`, as [`point_records`] makes a
/// point's: the position and the smooth normal interpolated from the
/// triangle's corners, the triangle's face normal on the side of the smooth
/// one, the corners' material. An error names a sample whose triangle is
/// not in the mesh.
pub fn interior_records(
    surface: &SurfacePoints,
    bvh: &SceneBvh,
    samples: &[InteriorSample],
) -> Result<Vec<PixelRecord>> {
    let mesh = &surface.mesh;
    let eps = mesh.ray_offset();
    samples
        .iter()
        .map(|s| {
            let tri = mesh.triangles.get(s.triangle as usize).ok_or_else(|| {
                Error::arg(
                    "interior records",
                    format!(
                        "triangle {} of a mesh of {}",
                        s.triangle,
                        mesh.triangles.len()
                    ),
                )
            })?;
            let [a, b, c] = tri.map(|i| i as usize);
            let [wa, wb, wc] = s.weights;
            let p = mesh.positions[a] * wa + mesh.positions[b] * wb + mesh.positions[c] * wc;
            let n = (mesh.normals[a] * wa + mesh.normals[b] * wb + mesh.normals[c] * wc)
                .normalize_or(surface.geo_normals[a]);
            let face = (mesh.positions[b] - mesh.positions[a])
                .cross(mesh.positions[c] - mesh.positions[a])
                .normalize_or(n);
            let ng = if face.dot(n) < 0.0 { -face } else { face };
            let m = mesh.materials[surface.point_materials[a] as usize];
            let flags = if bvh.geometry_above(p, ng, eps) {
                0
            } else {
                FLAG_NOTHING_ABOVE
            };
            Ok(PixelRecord::shading_point((p, n, ng, n), &m, eps, flags))
        })
        .collect()
}

/// The cache key of a surface precompute: no camera and no resolution in
/// it, so every view of the scene shares it.
pub fn surface_cache_key(
    scene: &Scene,
    surface: &SurfacePoints,
    encoder: &Encoder,
    weights: &ConvWeights,
) -> u64 {
    let mut h = crate::hash::FNV_OFFSET;
    fnv(&mut h, b"nbf-surface-latents-v1");
    hash_scene(&mut h, scene);
    fnv(&mut h, &geometry_key(&surface.mesh).to_le_bytes());
    fnv(&mut h, &surface.max_edge.to_bits().to_le_bytes());
    hash_encoder(&mut h, encoder, weights);
    h
}

/// The partial file of a surface precompute's key in `dir`.
pub fn partial_path(dir: &Path, key: u64) -> PathBuf {
    dir.join(format!("latents-{key:016x}.partial.nbflat"))
}

/// Traces the transport maps of `surface`'s points in `scene` and encodes
/// them (DPI: transport only; the view-dependent TPI maps are refused).
/// `resume` holds the latents of a first run of points already done
/// (checked against the points' count); `progress(done, points, rays,
/// latents so far)` is called after every batch and may fail (a checkpoint
/// that cannot be written stops the run).
pub fn precompute_surface(
    ctx: &Context,
    scene: &Scene,
    surface: &SurfacePoints,
    encoder: &Encoder,
    batch: usize,
    resume: Vec<f16>,
    mut progress: impl FnMut(usize, usize, u64, &[f16]) -> Result<()>,
) -> Result<(Latents, PrecomputeStats)> {
    let latent = encoder.spec.output_width();
    let points = surface.len();
    if batch == 0 || points == 0 || !resume.len().is_multiple_of(latent.max(1)) {
        return Err(Error::arg(
            "surface precompute",
            "points, batch size and the resumed latents must be whole",
        ));
    }
    let first = resume.len() / latent.max(1);
    if first > points {
        return Err(Error::arg(
            "surface precompute",
            format!("{first} points resumed of {points}"),
        ));
    }
    let mut stats = PrecomputeStats::default();
    let t0 = Instant::now();
    let bvh = scene.bvh();
    let tracer = BvhTracer::from_bvh(ctx, &bvh)?;
    let records = point_records(surface, &bvh);
    stats.gbuffer = t0.elapsed();
    stats.valid_pixels = points;
    stats.skipped_pixels = records
        .iter()
        .filter(|r| r.flags & FLAG_NOTHING_ABOVE != 0)
        .count();
    let mut data = resume;
    data.reserve(points * latent - data.len());
    let t1 = Instant::now();
    let batches = MapBatches {
        tracer: &tracer,
        encoder,
        kinds: App::Dpi.kinds(),
        batch,
    };
    batches.trace_and_encode(
        ctx,
        &records[first..],
        &mut stats,
        &mut data,
        |done, rays, d| progress(first + done, points, rays, d),
    )?;
    stats.trace_and_encode = t1.elapsed();
    Ok((point_latents(App::Dpi, points, latent, data), stats))
}

/// [`precompute_surface`] through the cache in `cache_dir` (None: no
/// cache): a cached file is read exactly (a mismatched or corrupt one is
/// recomputed, and `stats.cache_rejected` says why); a partial file of the
/// same key is resumed, and rewritten at most every
/// `opts.checkpoint_every` while the points are traced.
/// `progress(done, points, rays)` is called after each batch; an error it
/// returns stops the run with that error, the points done checkpointed.
#[allow(clippy::too_many_arguments)]
pub fn precompute_surface_cached(
    ctx: &Context,
    scene: &Scene,
    surface: &SurfacePoints,
    encoder: &Encoder,
    weights: &ConvWeights,
    opts: &SurfacePrecompute,
    cache_dir: Option<&Path>,
    mut progress: impl FnMut(usize, usize, u64) -> Result<()>,
) -> Result<(Latents, PrecomputeStats, Option<PathBuf>)> {
    let key = surface_cache_key(scene, surface, encoder, weights);
    let batch = opts.batch;
    let Some(dir) = cache_dir else {
        let plain = |d: usize, p: usize, r: u64, _: &[f16]| progress(d, p, r);
        let (l, stats) =
            precompute_surface(ctx, scene, surface, encoder, batch, Vec::new(), plain)?;
        return Ok((l, stats, None));
    };
    let path = cache_path(dir, key);
    let mut rejected = None;
    match read_cache(&path, key) {
        Ok(Some(l)) if l.index.len() == surface.len() => {
            let stats = PrecomputeStats {
                valid_pixels: l.index.len(),
                from_cache: true,
                ..Default::default()
            };
            return Ok((l, stats, Some(path)));
        }
        Ok(Some(l)) => {
            rejected = Some(format!(
                "{}: {} points where the surface has {}",
                path.display(),
                l.index.len(),
                surface.len()
            ))
        }
        Ok(None) => {}
        Err(e) => rejected = Some(e.to_string()),
    }
    let partial = partial_path(dir, key);
    let latent = encoder.spec.output_width();
    let resume = read_partial(&partial, key, surface.len(), latent);
    let mut last = Instant::now();
    let checkpoint = |done: usize, points: usize, rays: u64, d: &[f16]| -> Result<()> {
        let stop = progress(done, points, rays);
        if done < points && (stop.is_err() || last.elapsed() >= opts.checkpoint_every) {
            let l = point_latents(App::Dpi, done, latent, d.to_vec());
            write_cache(&partial, key, &l)?;
            last = Instant::now();
        }
        stop
    };
    let (l, mut stats) =
        precompute_surface(ctx, scene, surface, encoder, batch, resume, checkpoint)?;
    stats.cache_rejected = rejected;
    write_cache(&path, key, &l)?;
    // The full file is in place: the partial one has served.
    let _ = std::fs::remove_file(&partial);
    Ok((l, stats, Some(path)))
}

/// The latents a partial file holds for `key` (empty when there is none,
/// or it does not fit: more points than the surface, another latent size).
fn read_partial(path: &Path, key: u64, points: usize, latent: usize) -> Vec<f16> {
    let Ok(bytes) = std::fs::read(path) else {
        return Vec::new();
    };
    match parse_cache(&bytes, path, key) {
        Ok(l) if l.latent == latent && l.index.len() <= points && l.target == App::Dpi => l.data,
        _ => Vec::new(),
    }
}
