//! Training data (`nbf dataset`): spherical functions as N×N octahedral maps,
//! written as safetensors shards with a manifest.
//!
//! - Lights: the real HDRIs of scripts/fetch-data.sh under random rotations and
//!   exposures (two held out for validation), and procedural lights reaching
//!   all frequencies: a sun disc of 0.5°–10° over a sky gradient, rectangular
//!   and spot lights, several small lights. Every light is stored normalised
//!   to mean 1 over the sphere and channels (DPI is linear in the light: the
//!   renderer scales the result back), in fp32 (suns exceed fp16).
//! - Transport: maps traced by the precompute kernels from random scenes
//!   (random boxes and spheres on a plane, touching: crevices; the built-in
//!   scenes; the bunny when data/ has it) seen from random cameras, with
//!   random albedos; fp16. Validation geometry: the built-in teapot only.
//!
//! Targets (DPI by the 4π/N² quadrature) are computed at training time from
//! the uncompressed maps, so any light pairs with any transport.

use std::path::{Path, PathBuf};

use glam::Vec3;

use nbf::error::{Error, Result};
use nbf::kernels::Precision;
use nbf::kernels::bvh::BvhTracer;
use nbf::kernels::transport::{MapKind, TransportMaps};
use nbf::nn::LightNorm;
use nbf::precompute::gbuffer::GBuffer;
use nbf::scene::{Camera, Material, Mesh, MeshReport, Scene, builtin};
use nbf::sphere::octahedral::SphericalMap;
use nbf::vk::Context;

/// SplitMix64: seeded, reproducible data on every machine.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Rng {
        Rng(seed ^ 0x5DEECE66D)
    }
    /// The generator's state (checkpoints store it).
    pub fn state(&self) -> u64 {
        self.0
    }
    pub fn from_state(s: u64) -> Rng {
        Rng(s)
    }
    pub fn next_u64(&mut self) -> u64 {
        let mut s = nbf::hash::SplitMix64(self.0);
        let v = s.next_u64();
        self.0 = s.0;
        v
    }
    /// Uniform in [0, 1).
    pub fn f(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }
    pub fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.f()
    }
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n.max(1) as u64) as usize
    }
    /// Uniform on the unit sphere.
    pub fn direction(&mut self) -> Vec3 {
        let z = self.range(-1.0, 1.0);
        let phi = self.range(0.0, std::f32::consts::TAU);
        let s = (1.0 - z * z).max(0.0).sqrt();
        Vec3::new(s * phi.cos(), s * phi.sin(), z)
    }
    /// A uniformly random rotation (unit quaternion from four Gaussians).
    pub fn rotation(&mut self) -> nbf::sphere::rotation::Mat3 {
        let mut g = || {
            let (u1, u2) = (self.f().max(1e-7), self.f());
            (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
        };
        let q = glam::Quat::from_xyzw(g(), g(), g(), g()).normalize();
        let m = glam::Mat3::from_quat(q);
        // Row-major [[f32; 3]; 3] (Mat3 of sphere::rotation).
        let (c0, c1, c2) = (m.x_axis, m.y_axis, m.z_axis);
        [[c0.x, c1.x, c2.x], [c0.y, c1.y, c2.y], [c0.z, c1.z, c2.z]]
    }
}

/// Scales a map to mean 1 over texels and channels (the stored form of a
/// dataset's lights: [`LightNorm::Mean`], the renderer's rule); returns the
/// factor divided out (0 for a black map, left as it is).
pub fn normalize_light(m: &mut SphericalMap) -> f32 {
    LightNorm::Mean.normalize(m)[0] as f32
}

use nbf::sphere::sky::add_disc;

fn color(rng: &mut Rng, sat: f32) -> [f32; 3] {
    let base = [rng.f(), rng.f(), rng.f()];
    base.map(|c| 1.0 - sat + sat * c)
}

/// How the colours of procedural lights (and of tints) are drawn.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Palette {
    /// Every channel at least half of the largest (`1 − s + s·U`, s ≤ 0.5):
    /// the regression set's lights, and datasets made before `Full`.
    Soft,
    /// Saturated colours as well: a quarter near-neutral, then every
    /// saturation up to pure primaries and secondaries, channels at zero
    /// included (DPI is linear per channel, so a network that never sees a
    /// dark channel does not learn to keep it dark).
    #[default]
    Full,
}

impl Palette {
    pub fn name(self) -> &'static str {
        match self {
            Palette::Soft => "soft",
            Palette::Full => "full",
        }
    }
    pub fn parse(s: &str) -> Option<Palette> {
        match s {
            "soft" => Some(Palette::Soft),
            "full" => Some(Palette::Full),
            _ => None,
        }
    }
}

/// A colour of `palette`; `sat` is the `Soft` palette's saturation. The
/// largest channel of a `Full` colour is 1.
pub fn palette_color(rng: &mut Rng, palette: Palette, sat: f32) -> [f32; 3] {
    match palette {
        Palette::Soft => color(rng, sat),
        Palette::Full => {
            let u = rng.f();
            let mut c = if u < 0.25 {
                color(rng, sat)
            } else if u < 0.6 {
                // Any saturation: 1 − s + s·U with s uniform in [0, 1].
                let s = rng.f();
                color(rng, s)
            } else if u < 0.8 {
                // One channel dark (at most a tenth, often zero).
                let mut c = [1.0, rng.f(), 0.1 * rng.f() * rng.below(2) as f32];
                permute(rng, &mut c);
                c
            } else {
                // One channel alone (the others at most a tenth, often zero).
                let k = 0.1 * rng.below(2) as f32;
                let mut c = [1.0, k * rng.f(), k * rng.f()];
                permute(rng, &mut c);
                c
            };
            let m = c.iter().fold(0f32, |a, &b| a.max(b)).max(1e-6);
            c.iter_mut().for_each(|v| *v /= m);
            c
        }
    }
}

fn permute(rng: &mut Rng, c: &mut [f32; 3]) {
    for i in (1..3).rev() {
        c.swap(i, rng.below(i + 1));
    }
}

/// A procedural light of one of four families (chosen by `rng`), colours
/// of the `Soft` palette.
pub fn procedural_light(rng: &mut Rng, n: usize) -> SphericalMap {
    procedural_light_in(rng, n, Palette::Soft)
}

/// A procedural light of one of four families (chosen by `rng`), colours of
/// `palette`. With `Full`, a sun lies on its sky's up side, and a fifth of
/// the lights are tinted as a whole by one more colour of the palette (a
/// coloured environment, not only coloured sources in it).
/// A light of one to three lit texels: a point source each (uniform over
/// the sphere: the map's texels have equal solid angle), the first the
/// brightest, the others 5–100 % of its power, each in its own colour of
/// the palette, over nothing (half of them) or over a uniform floor of at
/// most 1e-3 of the mean. What no smooth basis holds and what a sun of less
/// than a texel is; the DPI of each is one texel of the transport map.
pub fn point_light(rng: &mut Rng, n: usize, palette: Palette) -> SphericalMap {
    let texels = n * n;
    let floor = if rng.below(2) == 0 {
        0.0
    } else {
        rng.range(0.0, 1e-3)
    };
    let mut m = SphericalMap::zeros(n);
    for j in 0..1 + rng.below(3) {
        let power = if j == 0 { 1.0 } else { rng.range(0.05, 1.0) };
        let c = palette_color(rng, palette, 0.3);
        let t = &mut m.rgb[rng.below(texels)];
        for k in 0..3 {
            t[k] += c[k] * power * texels as f32;
        }
    }
    // The floor relative to the points' mean over texels and channels.
    let mean = m.rgb.iter().flatten().sum::<f32>() / (3 * texels) as f32;
    for v in m.rgb.iter_mut().flatten() {
        *v += floor * mean;
    }
    m
}

pub fn procedural_light_in(rng: &mut Rng, n: usize, palette: Palette) -> SphericalMap {
    let kind = rng.below(4);
    let up = rng.direction();
    let sky = palette_color(rng, palette, 0.4);
    let sky_level = rng.range(0.02, 1.0);
    let horizon = rng.range(0.0, 1.0);
    // Sky gradient around a random "up".
    let mut m = SphericalMap::from_fn(n, 1, |d| {
        let h = Vec3::from(d).dot(up);
        let g = sky_level * (horizon + (1.0 - horizon) * h.max(0.0)) + 0.02 * sky_level;
        sky.map(|c| c * g)
    });
    let color = |rng: &mut Rng, sat: f32| palette_color(rng, palette, sat);
    let sun_direction = |rng: &mut Rng| {
        let d = rng.direction();
        if palette == Palette::Full && d.dot(up) < 0.0 {
            d - 2.0 * d.dot(up) * up
        } else {
            d
        }
    };
    match kind {
        0 => {
            // Sun: 0.5°–10°, carrying 1–50x the sky's energy.
            let r = rng.range(0.5, 10.0).to_radians();
            let e = rng.range(1.0, 50.0) * 4.0 * std::f32::consts::PI * sky_level;
            let l = e / (std::f32::consts::TAU * (1.0 - r.cos()));
            let dir = sun_direction(rng);
            add_disc(&mut m, dir, r, color(rng, 0.3).map(|c| c * l));
        }
        1 => {
            // Rectangular area light: a box in (u, v) around a direction.
            let c = rng.direction();
            let t = c.any_orthonormal_vector();
            let b = c.cross(t);
            let (hu, hv) = (rng.range(0.05, 0.6), rng.range(0.05, 0.6));
            let l = rng.range(2.0, 30.0) * sky_level.max(0.1);
            let col = color(rng, 0.3);
            let rect = SphericalMap::from_fn(n, 4, |d| {
                let d = Vec3::from(d);
                let z = d.dot(c);
                if z <= 0.0 {
                    return [0.0; 3];
                }
                let (u, v) = (d.dot(t) / z, d.dot(b) / z);
                if u.abs() <= hu && v.abs() <= hv {
                    col.map(|k| k * l)
                } else {
                    [0.0; 3]
                }
            });
            for (a, r) in m.rgb.iter_mut().zip(&rect.rgb) {
                for k in 0..3 {
                    a[k] += r[k];
                }
            }
        }
        2 => {
            // Spot: a smooth lobe with a sharp cut-off.
            let c = rng.direction();
            let cut = rng.range(5.0, 40.0).to_radians().cos();
            let l = rng.range(2.0, 20.0) * sky_level.max(0.1);
            let col = color(rng, 0.3);
            let spot = SphericalMap::from_fn(n, 4, |d| {
                let z = Vec3::from(d).dot(c);
                if z < cut {
                    [0.0; 3]
                } else {
                    col.map(|k| k * l * ((z - cut) / (1.0 - cut)).powf(0.5))
                }
            });
            for (a, r) in m.rgb.iter_mut().zip(&spot.rgb) {
                for k in 0..3 {
                    a[k] += r[k];
                }
            }
        }
        _ => {
            // Several small lights.
            for _ in 0..2 + rng.below(6) {
                let r = rng.range(0.5, 4.0).to_radians();
                let e = rng.range(0.5, 10.0) * sky_level.max(0.05);
                let l = e / (std::f32::consts::TAU * (1.0 - r.cos()));
                add_disc(&mut m, rng.direction(), r, color(rng, 0.5).map(|c| c * l));
            }
        }
    }
    if palette == Palette::Full && rng.below(5) == 0 {
        let t = palette_color(rng, Palette::Full, 0.4);
        m.rgb
            .iter_mut()
            .for_each(|v| *v = [v[0] * t[0], v[1] * t[1], v[2] * t[2]]);
    }
    m
}

/// A clear daylight sky of the Preetham model ([`nbf::sphere::sky`])
/// around a random up axis: turbidity 2–6, the sun 2°–80° above the
/// horizon at a random azimuth, drawn 0.5°–3° wide (its energy is the
/// model's at any size), the ground's albedo 0.05–0.4 with a ±20 % tint per
/// channel. Its colours are the atmosphere's (blue sky, a sun that reddens
/// as it sets), not a palette's.
pub fn physical_sky(rng: &mut Rng, n: usize) -> SphericalMap {
    let up = rng.direction();
    let az = rng.range(0.0, std::f32::consts::TAU);
    let el = rng.range(2.0, 80.0).to_radians();
    let albedo = rng.range(0.05, 0.4);
    let sky = nbf::sphere::sky::Sky {
        turbidity: rng.range(2.0, 6.0),
        up,
        sun: nbf::sphere::sky::direction_above(up, az, el),
        sun_radius: rng.range(0.5, 3.0).to_radians(),
        ground_albedo: [0, 1, 2].map(|_| albedo * rng.range(0.8, 1.2)),
    };
    sky.map(n)
}

/// `count` procedural lights, each normalised to mean 1 (as stored in shards).
pub fn procedural_lights(rng: &mut Rng, count: usize, n: usize) -> Vec<SphericalMap> {
    (0..count)
        .map(|_| {
            let mut m = procedural_light(rng, n);
            normalize_light(&mut m);
            m
        })
        .collect()
}

/// A real HDRI under a random rotation and exposure (2^±2); `hdri` is its
/// octahedral projection (`Equirect::to_octahedral(n, 2)`, made once per
/// HDRI rather than once per light).
pub fn real_light(rng: &mut Rng, hdri: &SphericalMap) -> SphericalMap {
    real_light_in(rng, hdri, Palette::Soft)
}

/// [`real_light`], and with the `Full` palette a colour cast on half of
/// them (white balance, tinted glass: any colour of the palette, the
/// cast applied before the normalisation so that it stays).
pub fn real_light_in(rng: &mut Rng, hdri: &SphericalMap, palette: Palette) -> SphericalMap {
    let n = hdri.n;
    let m = hdri.rotated(&rng.rotation(), 2);
    let e = 2f32.powf(rng.range(-2.0, 2.0));
    let tint = if palette == Palette::Full && rng.below(2) == 0 {
        palette_color(rng, palette, 0.3)
    } else {
        [1.0; 3]
    };
    SphericalMap {
        n,
        rgb: m
            .rgb
            .iter()
            .map(|t| [0, 1, 2].map(|c| t[c] * e * tint[c]))
            .collect(),
    }
}

/// Random boxes and spheres on a ground plane, some touching (crevices).
pub fn random_primitives(rng: &mut Rng) -> Mesh {
    let mut m = builtin::plane(6.0, 0.0, Material::default());
    let count = 2 + rng.below(5);
    let mut x = rng.range(-1.5, -0.5);
    for _ in 0..count {
        let size = rng.range(0.3, 1.2);
        let y = rng.range(-1.0, 1.0);
        if rng.below(2) == 0 {
            let h = rng.range(0.3, 2.0);
            m.append(&builtin::cuboid(
                Vec3::new(x, y - size / 2.0, 0.0),
                Vec3::new(x + size, y + size / 2.0, h),
                Material::default(),
            ));
        } else {
            let z = if rng.below(2) == 0 {
                size / 2.0
            } else {
                rng.range(size, 2.5)
            };
            m.append(&builtin::sphere(
                Vec3::new(x + size / 2.0, y, z),
                size / 2.0,
                16,
                32,
                Material::default(),
            ));
        }
        // The next one touches or overlaps this one half the time.
        x += size * rng.range(0.7, 1.5);
    }
    m
}

/// `count` transport maps from random scenes (see the module docs); the
/// built-in teapot only when `validation`.
pub fn transport_maps(
    ctx: &Context,
    rng: &mut Rng,
    count: usize,
    n: usize,
    bunny: Option<&Mesh>,
    validation: bool,
) -> Result<Vec<SphericalMap>> {
    Ok(pixel_maps(ctx, rng, count, n, bunny, validation, &[MapKind::Transport])?.remove(0))
}

/// For `count` random pixels of random scenes, one map per kind in `kinds`
/// (lists aligned by pixel: the visibility and BRDF slice of TPI sample k
/// belong to one pixel). BRDF parameters are randomised (roughness 0.05–1,
/// metallic 0 or 1, specular 0–1) only when a BRDF slice is asked for.
pub fn pixel_maps(
    ctx: &Context,
    rng: &mut Rng,
    count: usize,
    n: usize,
    bunny: Option<&Mesh>,
    validation: bool,
    kinds: &[MapKind],
) -> Result<Vec<Vec<SphericalMap>>> {
    let kernel = TransportMaps::new(ctx, Precision::F32)?;
    let mut lists: Vec<Vec<SphericalMap>> =
        kinds.iter().map(|_| Vec::with_capacity(count)).collect();
    while lists[0].len() < count {
        let done = lists[0].len();
        let mesh = if validation {
            builtin::scene("teapot").expect("built in").0
        } else {
            match rng.below(5) {
                0 => builtin::scene("sphere").expect("built in").0,
                1 => builtin::scene("box").expect("built in").0,
                2 if bunny.is_some() => {
                    let b = bunny.expect("checked");
                    let (lo, hi) = b.bounds();
                    let s = 2.0 / (hi - lo).max_element().max(1e-6);
                    let mut scaled = b.clone();
                    for p in &mut scaled.positions {
                        *p = (*p - Vec3::new(0.5 * (lo.x + hi.x), 0.5 * (lo.y + hi.y), lo.z)) * s;
                    }
                    let mut m = builtin::plane(6.0, 0.0, Material::default());
                    m.append(&scaled);
                    m
                }
                _ => random_primitives(rng),
            }
        };
        let (mesh, _) = mesh.finish(Path::new("dataset scene"), MeshReport::default())?;
        let (lo, hi) = mesh.bounds();
        let target = Vec3::new(0.0, 0.0, rng.range(0.0, 1.0));
        let dir = Vec3::new(
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
            rng.range(0.2, 1.0),
        )
        .normalize();
        let dist = rng.range(4.0, 9.0).min((hi - lo).length());
        let camera = Camera {
            eye: target + dist * dir,
            target,
            fov_y: 40.0,
        };
        let scene = Scene::new("dataset".into(), mesh, camera, MeshReport::default());
        let bvh = scene.bvh();
        let tracer = BvhTracer::from_bvh(ctx, &bvh)?;
        let g = GBuffer::trace(ctx, &tracer, &bvh, &scene, 24, 24)?;
        if g.pixels.is_empty() {
            continue;
        }
        let take = (count - done).min(16);
        let mut px: Vec<_> = (0..take)
            .map(|_| g.pixels[rng.below(g.pixels.len())])
            .collect();
        for p in &mut px {
            p.base_color = [
                rng.range(0.05, 0.95),
                rng.range(0.05, 0.95),
                rng.range(0.05, 0.95),
            ];
            if kinds.contains(&MapKind::Brdf) {
                p.roughness = rng.range(0.05, 1.0);
                p.metallic = if rng.below(4) == 0 { 1.0 } else { 0.0 };
                p.specular = rng.f();
            }
        }
        trace_maps(ctx, &kernel, &tracer, &px, n, kinds, &mut lists)?;
    }
    Ok(lists)
}

/// Appends to `lists[k]` the `kinds[k]` map of every pixel record.
fn trace_maps(
    ctx: &Context,
    kernel: &TransportMaps,
    tracer: &BvhTracer,
    px: &[nbf::kernels::transport::PixelRecord],
    n: usize,
    kinds: &[MapKind],
    lists: &mut [Vec<SphericalMap>],
) -> Result<()> {
    let buf = TransportMaps::upload_pixels(ctx, "dataset.pixels", px)?;
    let maps = nbf::kernels::Rows::new(ctx, "dataset.maps", px.len() * n * n, 3, Precision::F32)?;
    for (&kind, out) in kinds.iter().zip(lists.iter_mut()) {
        ctx.run(|rec| kernel.record(rec, tracer, kind, &buf, px.len(), n, &maps))?;
        let v = maps.read(ctx)?;
        for i in 0..px.len() {
            let mut m = SphericalMap::zeros(n);
            for t in 0..n * n {
                let o = 3 * (i * n * n + t);
                m.rgb[t] = [v[o], v[o + 1], v[o + 2]];
            }
            out.push(m);
        }
    }
    Ok(())
}

/// One shard: maps of one kind, stored as a safetensors tensor "maps"
/// (count × N × N × 3; fp32 for lights, fp16 for transport).
pub fn write_shard(path: &Path, maps: &[SphericalMap], f16: bool) -> Result<u64> {
    let n = maps.first().map_or(0, |m| m.n);
    let flat: Vec<f32> = maps
        .iter()
        .flat_map(|m| m.rgb.iter().flatten().copied())
        .collect();
    let (dtype, bytes): (safetensors::Dtype, Vec<u8>) = if f16 {
        (
            safetensors::Dtype::F16,
            flat.iter()
                .flat_map(|&x| half::f16::from_f32(x).to_le_bytes())
                .collect(),
        )
    } else {
        (
            safetensors::Dtype::F32,
            bytemuck::cast_slice(&flat).to_vec(),
        )
    };
    let view = safetensors::tensor::TensorView::new(dtype, vec![maps.len(), n, n, 3], &bytes)
        .map_err(|e| bad(path, e.to_string()))?;
    let data =
        safetensors::serialize([("maps", view)], None).map_err(|e| bad(path, e.to_string()))?;
    let h = nbf::hash::fnv1a_of(&data);
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, &data).map_err(|e| Error::Io {
        path: tmp.clone(),
        source: e,
    })?;
    std::fs::rename(&tmp, path).map_err(|e| Error::Io {
        path: path.to_path_buf(),
        source: e,
    })?;
    Ok(h)
}

fn bad(path: &Path, why: String) -> Error {
    Error::BadFile {
        path: path.to_path_buf(),
        why,
    }
}

/// Reads a shard written by [`write_shard`].
pub fn read_shard(path: &Path) -> Result<Vec<SphericalMap>> {
    Ok(read_shard_hashed(path)?.0)
}

/// [`read_shard`] and a hash of the file's bytes ([`nbf::hash::fnv1a_words`]).
pub fn read_shard_hashed(path: &Path) -> Result<(Vec<SphericalMap>, u64)> {
    let bytes = std::fs::read(path).map_err(|e| Error::Io {
        path: path.to_path_buf(),
        source: e,
    })?;
    let hash = nbf::hash::fnv1a_words(&bytes);
    let st = safetensors::SafeTensors::deserialize(&bytes)
        .map_err(|e| bad(path, format!("not a shard: {e}")))?;
    let t = st
        .tensor("maps")
        .map_err(|e| bad(path, format!("no tensor \"maps\": {e}")))?;
    let s = t.shape();
    if s.len() != 4 || s[1] != s[2] || s[3] != 3 {
        return Err(bad(
            path,
            format!("maps of shape {s:?}, expected [count, N, N, 3]"),
        ));
    }
    let vals: Vec<f32> = match t.dtype() {
        safetensors::Dtype::F32 => bytemuck::pod_collect_to_vec(t.data()),
        safetensors::Dtype::F16 => t
            .data()
            .chunks_exact(2)
            .map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f32())
            .collect(),
        d => return Err(bad(path, format!("maps of dtype {d:?}"))),
    };
    if let Some(i) = vals.iter().position(|v| !v.is_finite()) {
        return Err(bad(path, format!("value {i} is not finite")));
    }
    Ok((SphericalMap::from_rows(s[1], &vals), hash))
}

/// What `nbf dataset` writes: `light-*.safetensors`, `transport-*.safetensors`
/// and `manifest.json` in `dir`.
pub struct DatasetOptions {
    pub dir: PathBuf,
    pub n: usize,
    pub lights: usize,
    pub transports: usize,
    pub seed: u64,
    pub validation: bool,
    /// Folder of the real HDRIs (data/envmaps), if present.
    pub envmaps: Option<PathBuf>,
    pub bunny: Option<Mesh>,
    /// The lights' colours.
    pub palette: Palette,
    /// The share of the procedural lights drawn as [`physical_sky`]s (0:
    /// none, and the data as without the option).
    pub skies: f32,
    /// The share of the lights drawn as [`point_light`]s, the real HDRIs'
    /// share included (0: none, and the data as without the option).
    pub points: f32,
}

/// The real HDRIs held out for validation.
pub const HELD_OUT: [&str; 2] = ["courtyard", "sunset"];

/// The real HDRIs of `o.envmaps` on this side of the split (the held-out
/// ones for a validation set, the others for training), at `o.n`.
fn real_hdris(o: &DatasetOptions) -> Result<Vec<SphericalMap>> {
    let mut real = Vec::new();
    let Some(d) = &o.envmaps else {
        return Ok(real);
    };
    for name in [
        "city",
        "courtyard",
        "forest",
        "interior",
        "night",
        "studio",
        "sunrise",
        "sunset",
    ] {
        if HELD_OUT.contains(&name) != o.validation {
            continue;
        }
        let p = d.join(format!("{name}.exr"));
        if p.exists() {
            real.push(
                nbf::sphere::envmap::load_equirect(&p)?
                    .0
                    .to_octahedral(o.n, 2),
            );
        }
    }
    Ok(real)
}

/// One light of the mix `o` asks for: a point light, a real HDRI's
/// variation, a physical sky or a procedural light; normalised.
fn draw_light(rng: &mut Rng, o: &DatasetOptions, real: &[SphericalMap]) -> SphericalMap {
    let mut m = if o.points > 0.0 && rng.f() < o.points {
        point_light(rng, o.n, o.palette)
    } else if !real.is_empty() && rng.below(2) == 0 {
        let i = rng.below(real.len());
        real_light_in(rng, &real[i], o.palette)
    } else if o.skies > 0.0 && rng.f() < o.skies {
        physical_sky(rng, o.n)
    } else {
        procedural_light_in(rng, o.n, o.palette)
    };
    normalize_light(&mut m);
    m
}

/// The dataset's manifest, written as text of a fixed layout: its bytes
/// identify the data (their FNV-1a is what a shipped manifest records), so
/// the same data always gets the same bytes, and an option is recorded
/// only when used.
fn dataset_manifest(o: &DatasetOptions, real_hdris: usize, entries: &[String]) -> String {
    let mut skies = if o.skies > 0.0 {
        format!(",\"skies\":{}", o.skies)
    } else {
        String::new()
    };
    if o.points > 0.0 {
        skies += &format!(",\"points\":{}", o.points);
    }
    format!(
        "{{\"n\":{},\"seed\":{},\"palette\":\"{}\"{skies},\"validation\":{},\"real_hdris\":{},\"held_out\":{:?},\"shards\":[\n  {}\n]}}\n",
        o.n,
        o.seed,
        o.palette.name(),
        o.validation,
        real_hdris,
        HELD_OUT,
        entries.join(",\n  ")
    )
}

pub fn write_dataset(
    ctx: &Context,
    o: &DatasetOptions,
    mut progress: impl FnMut(&str, usize, usize),
) -> Result<String> {
    std::fs::create_dir_all(&o.dir).map_err(|e| Error::Io {
        path: o.dir.clone(),
        source: e,
    })?;
    let mut rng = Rng::new(o.seed);
    let real = real_hdris(o)?;
    let per_shard = 64;
    let mut entries = Vec::new();
    let mut done = 0;
    while done < o.lights {
        let k = per_shard.min(o.lights - done);
        let maps: Vec<SphericalMap> = (0..k).map(|_| draw_light(&mut rng, o, &real)).collect();
        let file = format!("light-{:03}.safetensors", entries.len());
        let h = write_shard(&o.dir.join(&file), &maps, false)?;
        entries.push(format!(
            "{{\"file\":\"{file}\",\"kind\":\"light\",\"count\":{k},\"fnv1a\":\"{h:016x}\"}}"
        ));
        done += k;
        progress("lights", done, o.lights);
    }
    // Per pixel: its transport (DPI), and its visibility and BRDF slice
    // (TPI), shards aligned by pixel.
    let mut done = 0;
    let mut t = 0;
    let kinds = [MapKind::Transport, MapKind::Visibility, MapKind::Brdf];
    while done < o.transports {
        let k = per_shard.min(o.transports - done);
        let lists = pixel_maps(
            ctx,
            &mut rng,
            k,
            o.n,
            o.bunny.as_ref(),
            o.validation,
            &kinds,
        )?;
        for (name, maps) in ["transport", "visibility", "brdf"].iter().zip(&lists) {
            let file = format!("{name}-{t:03}.safetensors");
            // BRDF slices of glossy metals exceed fp16: fp32 for them.
            let h = write_shard(&o.dir.join(&file), maps, *name != "brdf")?;
            entries.push(format!(
                "{{\"file\":\"{file}\",\"kind\":\"{name}\",\"count\":{k},\"fnv1a\":\"{h:016x}\"}}"
            ));
        }
        t += 1;
        done += k;
        progress("per-pixel maps", done, o.transports);
    }
    let manifest = dataset_manifest(o, real.len(), &entries);
    let h = nbf::hash::fnv1a_of(manifest.as_bytes());
    let p = o.dir.join("manifest.json");
    std::fs::write(&p, &manifest).map_err(|e| Error::Io { path: p, source: e })?;
    Ok(format!("{h:016x}"))
}

/// The shard files of `kind` in `dir`, in name order.
fn shard_files(dir: &Path, kind: &str) -> Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| Error::Io {
            path: dir.to_path_buf(),
            source: e,
        })?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|s| s.to_str())
                .is_some_and(|s| s.starts_with(&format!("{kind}-")) && s.ends_with(".safetensors"))
        })
        .collect();
    files.sort();
    Ok(files)
}

/// Loads every shard of `kind` ("light" or "transport") in `dir`, in name order.
pub fn load_kind(dir: &Path, kind: &str) -> Result<Vec<SphericalMap>> {
    Ok(load_kind_shards(dir, kind)?.0)
}

/// One shard file's place in a loaded list: how many maps it holds and a
/// hash of its bytes (what cached latents and targets are keyed by).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    pub len: usize,
    pub hash: u64,
}

/// [`load_kind`] with each shard's [`Shard`]; the files are read on every
/// core.
pub fn load_kind_shards(dir: &Path, kind: &str) -> Result<(Vec<SphericalMap>, Vec<Shard>)> {
    use rayon::prelude::*;
    let read: Vec<(Vec<SphericalMap>, u64)> = shard_files(dir, kind)?
        .par_iter()
        .map(|f| read_shard_hashed(f))
        .collect::<Result<_>>()?;
    let shards = read
        .iter()
        .map(|(m, h)| Shard {
            len: m.len(),
            hash: *h,
        })
        .collect();
    Ok((read.into_iter().flat_map(|(m, _)| m).collect(), shards))
}

/// Brings lights as datasets store them (mean 1, see [`normalize_light`]) to
/// the rule an encoder is trained on: nothing for [`LightNorm::Mean`], every
/// channel to mean 1 for [`LightNorm::PerChannel`] (the rule is scale-free,
/// so the stored scaling does not matter).
pub fn apply_light_norm(lights: &mut [SphericalMap], norm: LightNorm) {
    if norm == LightNorm::PerChannel {
        lights.iter_mut().for_each(|m| {
            norm.normalize(m);
        });
    }
}

/// The fixed small set the shipped weights' manifest records its error on
/// (the CI regression guard): 16 seeded procedural lights and 16 transport
/// maps of the validation geometry, at `n`; the lights under `norm` (the
/// weights' rule).
pub fn regression_set(
    ctx: &Context,
    n: usize,
    norm: LightNorm,
) -> Result<(Vec<SphericalMap>, Vec<SphericalMap>)> {
    let mut rng = Rng::new(20261213);
    let mut lights = procedural_lights(&mut rng, 16, n);
    apply_light_norm(&mut lights, norm);
    let transports = transport_maps(ctx, &mut rng, 16, n, None, true)?;
    Ok((lights, transports))
}

/// The TPI regression set: 16 seeded procedural lights and the visibility
/// maps and BRDF slices of 16 pixels of the validation geometry.
pub fn regression_tpi_set(
    ctx: &Context,
    n: usize,
    norm: LightNorm,
) -> Result<[Vec<SphericalMap>; 3]> {
    let mut rng = Rng::new(20261214);
    let mut lights = procedural_lights(&mut rng, 16, n);
    apply_light_norm(&mut lights, norm);
    let mut px = pixel_maps(
        ctx,
        &mut rng,
        16,
        n,
        None,
        true,
        &[MapKind::Visibility, MapKind::Brdf],
    )?;
    let brdf = px.pop().unwrap_or_default();
    let vis = px.pop().unwrap_or_default();
    Ok([lights, vis, brdf])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_suns_keep_their_energy() {
        for r_deg in [0.5f32, 2.0, 10.0] {
            let mut m = SphericalMap::zeros(64);
            let r = r_deg.to_radians();
            add_disc(
                &mut m,
                Vec3::new(0.3, -0.5, 0.8).normalize(),
                r,
                [1.0, 2.0, 3.0],
            );
            let e = m.integral();
            let exact = std::f64::consts::TAU * (1.0 - (r as f64).cos());
            for (c, &k) in [1.0, 2.0, 3.0].iter().enumerate() {
                assert!(
                    (e[c] - k * exact).abs() < 1e-3 * k * exact,
                    "{r_deg}°: {} vs {}",
                    e[c],
                    k * exact
                );
            }
        }
    }

    /// Training stores lights under the mean rule and brings them to the
    /// encoder's rule on load; the renderer applies the rule to the raw
    /// light. Both must hand the encoder the same map.
    #[test]
    fn training_and_rendering_normalise_lights_identically() {
        let mut rng = Rng::new(11);
        for _ in 0..6 {
            let raw = procedural_light_in(&mut rng, 16, Palette::Full);
            let raw = SphericalMap {
                n: raw.n,
                rgb: raw.rgb.iter().map(|v| v.map(|x| 37.0 * x)).collect(),
            };
            for norm in [LightNorm::Mean, LightNorm::PerChannel] {
                let mut stored = vec![raw.clone()];
                normalize_light(&mut stored[0]);
                apply_light_norm(&mut stored, norm);
                let mut shaded = raw.clone();
                norm.normalize(&mut shaded);
                for (a, b) in stored[0].rgb.iter().zip(&shaded.rgb) {
                    for c in 0..3 {
                        assert!((a[c] - b[c]).abs() <= 1e-5 * (1.0 + b[c].abs()), "{norm:?}");
                    }
                }
            }
        }
    }

    #[test]
    fn lights_are_normalised_and_rotations_orthonormal() {
        let mut rng = Rng::new(3);
        for _ in 0..8 {
            let mut m = procedural_light(&mut rng, 32);
            assert!(m.rgb.iter().flatten().all(|v| v.is_finite() && *v >= 0.0));
            normalize_light(&mut m);
            let mean =
                m.rgb.iter().flatten().map(|&v| v as f64).sum::<f64>() / (3 * m.rgb.len()) as f64;
            assert!((mean - 1.0).abs() < 1e-4);
            let r = rng.rotation();
            for i in 0..3 {
                for j in 0..3 {
                    let d: f32 = (0..3).map(|k| r[i][k] * r[j][k]).sum();
                    assert!((d - if i == j { 1.0 } else { 0.0 }).abs() < 1e-5);
                }
            }
        }
    }

    #[test]
    fn the_full_palette_reaches_dark_channels_and_soft_does_not() {
        let ratio = |c: [f32; 3]| {
            let mx = c.iter().fold(0f32, |a, &b| a.max(b));
            c.iter().fold(f32::MAX, |a, &b| a.min(b)) / mx
        };
        let mut rng = Rng::new(9);
        let full: Vec<f32> = (0..2000)
            .map(|_| ratio(palette_color(&mut rng, Palette::Full, 0.4)))
            .collect();
        let soft: Vec<f32> = (0..2000)
            .map(|_| ratio(palette_color(&mut rng, Palette::Soft, 0.4)))
            .collect();
        let share = |v: &[f32], below: f32| {
            v.iter().filter(|&&r| r < below).count() as f32 / v.len() as f32
        };
        // A fifth of the full palette has a channel at zero, two fifths one
        // below a tenth of the largest; the soft one never goes below 0.6.
        assert!(share(&full, 1e-6) > 0.15, "{}", share(&full, 1e-6));
        assert!(share(&full, 0.1) > 0.35, "{}", share(&full, 0.1));
        assert!(share(&soft, 0.59) == 0.0);
        // Every channel is in turn the dark one.
        let mut dark = [0; 3];
        for _ in 0..600 {
            let c = palette_color(&mut rng, Palette::Full, 0.4);
            for k in (0..3).filter(|&k| c[k] < 1e-6) {
                dark[k] += 1;
            }
        }
        assert!(dark.iter().all(|&d| d > 40), "{dark:?}");
        // Full lights stay finite and non-negative, and keep a sky.
        for _ in 0..6 {
            let m = procedural_light_in(&mut rng, 32, Palette::Full);
            assert!(m.rgb.iter().flatten().all(|v| v.is_finite() && *v >= 0.0));
            assert!(m.rgb.iter().flatten().any(|&v| v > 0.0));
        }
    }

    /// One to three texels carry the light; the rest is a floor of at most
    /// 1e-3 of the mean (or nothing), and after the normalisation the
    /// brightest texel holds at least a quarter of the energy.
    #[test]
    fn point_lights_are_one_to_three_texels() {
        let mut rng = Rng::new(9);
        let (mut bare, mut counts) = (0, [0; 4]);
        for _ in 0..200 {
            let mut m = point_light(&mut rng, 32, Palette::Full);
            normalize_light(&mut m);
            let sum = |v: &[f32; 3]| (v[0] + v[1] + v[2]) as f64;
            let total: f64 = m.rgb.iter().map(sum).sum();
            let mean = total / m.rgb.len() as f64;
            let lit = m.rgb.iter().filter(|v| sum(v) > 0.01 * mean).count();
            assert!((1..=3).contains(&lit), "{lit} lit texels");
            counts[lit] += 1;
            let floor = m.rgb.iter().map(sum).fold(f64::INFINITY, f64::min);
            assert!(
                floor <= 1e-3 * mean * 1.01,
                "floor {floor} against mean {mean}"
            );
            bare += usize::from(floor == 0.0);
            let peak = m.rgb.iter().map(sum).fold(0.0, f64::max);
            assert!(peak >= 0.25 * total, "{peak} of {total}");
        }
        assert!(bare > 60 && bare < 140, "{bare} of 200 over nothing");
        assert!(counts[1..].iter().all(|&c| c > 30), "{counts:?}");
    }
}
