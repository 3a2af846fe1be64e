//! Per-pixel spherical functions as octahedral maps on the device
//! (`glsl/transport_map.comp`): the DPI transport V·max(0, n·ω)·albedo/π, the
//! visibility V, and the cosine-weighted BRDF slice for TPI, written straight
//! in the encoder's input layout ([`Rows`] of 3 channels, one row per texel,
//! maps one after another). Next to it the scalar reference, the same maps on
//! the CPU with obvhs traversal and the same watertight test.

use glam::Vec3;

use crate::error::{Error, Result};
use crate::kernels::bvh::BvhTracer;
use crate::kernels::{Precision, Rows, SaturationCounter, spv_variants, variant_desc};
use crate::scene::bvh::{SceneBvh, TraceRay};
use crate::scene::mesh::Material;
use crate::sphere::octahedral::SphericalMap;
use crate::vk::{Binding, Buffer, Context, KernelDesc, Recorder};

static VARIANTS: [(Precision, &str, &[u8]); 3] = spv_variants!("transport_map");
const PUSH_SIZE: u32 = 8;
/// pixels, maps, saturation counter, BVH nodes, BVH triangles.
const BINDINGS: &[Binding] = &[
    Binding::Storage,
    Binding::Storage,
    Binding::Storage,
    Binding::TexelRgba32Uint,
    Binding::TexelRgba32Uint,
];

/// The kernel variant of precision `p`.
pub fn desc(p: Precision) -> KernelDesc {
    variant_desc(&VARIANTS, p, BINDINGS, PUSH_SIZE)
}

pub use crate::scene::MapKind;

/// The kernel's map-mode specialization constant.
fn mode(kind: MapKind) -> u32 {
    match kind {
        MapKind::Transport => 0,
        MapKind::Visibility => 1,
        MapKind::Brdf => 2,
    }
}

/// One pixel's shading point, as the kernel reads it (96 bytes).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct PixelRecord {
    /// World-space position.
    pub position: [f32; 3],
    /// Ray origin offset along `geo_normal` (scene-scale dependent).
    pub eps: f32,
    /// Unit shading normal.
    pub normal: [f32; 3],
    /// Bit 0: no geometry above the tangent plane, trace nothing.
    pub flags: u32,
    /// Unit geometric normal, on the side of `normal` and of the viewer.
    pub geo_normal: [f32; 3],
    /// Padding (std430 layout).
    pub _pad0: f32,
    /// Linear base colour.
    pub base_color: [f32; 3],
    /// Perceptual roughness.
    pub roughness: f32,
    /// Unit direction towards the viewer.
    pub view: [f32; 3],
    /// Metalness.
    pub metallic: f32,
    /// Specular reflectance at normal incidence, scaled (Burley's `specular`).
    pub specular: f32,
    /// Padding (std430 layout).
    pub _pad1: [f32; 3],
}

/// [`PixelRecord::flags`] bit: no geometry above the tangent plane.
pub const FLAG_NOTHING_ABOVE: u32 = 1;

impl PixelRecord {
    /// The record of a shading point at `p` with shading normal `n` and
    /// geometric normal `ng` (unit, on the same side), seen from `view`
    /// (unit, towards the viewer), of material `m`; `flags` as
    /// [`PixelRecord::flags`], `eps` the ray offset.
    pub fn shading_point(
        (p, n, ng, view): (Vec3, Vec3, Vec3, Vec3),
        m: &Material,
        eps: f32,
        flags: u32,
    ) -> PixelRecord {
        PixelRecord {
            position: p.to_array(),
            eps,
            normal: n.to_array(),
            flags,
            geo_normal: ng.to_array(),
            _pad0: 0.0,
            base_color: m.base_color,
            roughness: m.roughness,
            view: view.to_array(),
            metallic: m.metallic,
            specular: m.specular,
            _pad1: [0.0; 3],
        }
    }

    /// The pixel's material.
    pub fn material(&self) -> Material {
        Material {
            base_color: self.base_color,
            roughness: self.roughness,
            metallic: self.metallic,
            specular: self.specular,
        }
    }
}

/// The map kernel (all three kinds).
///
/// Threads: `Send + Sync`; recording takes `&self` (tests/hygiene.rs).
pub struct TransportMaps {
    precision: Precision,
    saturated: SaturationCounter,
}

impl TransportMaps {
    /// The most pixels whose `n`×`n` maps fit one storage-buffer binding
    /// (maxStorageBufferRange; at least 1): the batch the precompute and the
    /// tracing passes clamp theirs to.
    pub fn max_batch(ctx: &Context, n: usize, p: Precision) -> usize {
        let map_bytes = (n * n) as u64 * Rows::bytes_for(1, 3, p);
        (ctx.limits().max_storage_buffer_range / map_bytes.max(1)).max(1) as usize
    }

    /// The transport, visibility and BRDF-slice kernels.
    pub fn new(ctx: &Context, precision: Precision) -> Result<TransportMaps> {
        Ok(TransportMaps {
            precision,
            saturated: SaturationCounter::new(ctx)?,
        })
    }

    /// The kernel variant's name (the profile label).
    pub fn name(&self) -> &'static str {
        desc(self.precision).name
    }

    /// Uploads pixel records (refusing non-finite values, naming the pixel).
    pub fn upload_pixels(ctx: &Context, name: &str, px: &[PixelRecord]) -> Result<Buffer> {
        if let Some(i) = px.iter().position(|r| {
            bytemuck::cast_slice::<PixelRecord, f32>(std::slice::from_ref(r))
                .iter()
                .enumerate()
                .any(|(k, v)| k != 7 && !v.is_finite())
        }) {
            return Err(Error::arg(
                name,
                format!("pixel record {i} holds a non-finite value"),
            ));
        }
        if px.is_empty() {
            return ctx.create_buffer(name, 96);
        }
        ctx.buffer_from(name, px)
    }

    /// Records the `kind` maps (N×N) of the first `count` records of
    /// `pixels` into `maps` (count·N² rows of 3 columns).
    #[allow(clippy::too_many_arguments)]
    pub fn record(
        &self,
        rec: &mut Recorder<'_>,
        tracer: &BvhTracer,
        kind: MapKind,
        pixels: &Buffer,
        count: usize,
        n: usize,
        maps: &Rows,
    ) -> Result<()> {
        let name = self.name();
        if n == 0 || maps.cols != 3 || maps.n < count * n * n || maps.precision != self.precision {
            return Err(Error::arg(
                name,
                format!(
                    "maps are {}x{} {:?}, {count} maps of {n}x{n} need {} rows of 3 in {:?}",
                    maps.n,
                    maps.cols,
                    maps.precision,
                    count * n * n,
                    self.precision
                ),
            ));
        }
        if count == 0 {
            return Ok(());
        }
        let (nodes, tris, stack) = tracer.device_bvh();
        let spec = vec![
            (0, crate::kernels::ITEMS_PER_WORKGROUP),
            (1, stack),
            (2, mode(kind)),
        ];
        let pipe = rec.context().pipeline(&desc(self.precision), &spec)?;
        let push = [n as u32, count as u32];
        let groups = [
            ((n * n) as u32).div_ceil(crate::kernels::ITEMS_PER_WORKGROUP),
            count as u32,
            1,
        ];
        rec.dispatch(
            &pipe,
            name,
            &[
                pixels.range(0, count as u64 * 96)?,
                maps.buffer
                    .range(0, (count * n * n) as u64 * maps.row_bytes())?,
                self.saturated.binding(),
                nodes.whole(),
                tris.whole(),
            ],
            bytemuck::cast_slice(&push),
            groups,
        )
    }

    /// Values saturated on store (beyond fp16) since the last call.
    pub fn take_saturated(&self, ctx: &Context) -> Result<u32> {
        self.saturated.take(ctx)
    }
}

/// Scalar reference: the `kind` map of one pixel on the CPU (obvhs traversal
/// of the same BVH with the same watertight test), rounded like the kernel's
/// store is not: compare with a tolerance.
pub fn reference_map(bvh: &SceneBvh, px: &PixelRecord, kind: MapKind, n: usize) -> SphericalMap {
    let mut m = SphericalMap::zeros(n);
    let (p, nrm, ng) = (
        Vec3::from(px.position),
        Vec3::from(px.normal),
        Vec3::from(px.geo_normal),
    );
    let org = p + px.eps * ng;
    let mat = px.material();
    for iy in 0..n {
        for ix in 0..n {
            let w = Vec3::from(m.texel_direction(ix, iy));
            let cosn = nrm.dot(w);
            if cosn <= 0.0 {
                continue;
            }
            let value = if kind == MapKind::Brdf {
                crate::scene::brdf::principled(nrm, w, Vec3::from(px.view), &mat) * cosn
            } else {
                let vis = if ng.dot(w) <= 0.0 {
                    0.0
                } else if px.flags & FLAG_NOTHING_ABOVE != 0 {
                    1.0
                } else {
                    let r = TraceRay {
                        org,
                        tmin: 0.0,
                        dir: w,
                        tmax: 3.0e38,
                    };
                    if bvh.any(&r) { 0.0 } else { 1.0 }
                };
                match kind {
                    MapKind::Transport => {
                        vis * cosn * Vec3::from(px.base_color) / std::f32::consts::PI
                    }
                    _ => Vec3::splat(vis),
                }
            };
            m.rgb[iy * n + ix] = value.to_array();
        }
    }
    m
}
