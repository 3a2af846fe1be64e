//! The G-buffer of primary rays (closest hits of the traversal kernel):
//! which pixels see geometry, and for each of them the shading point the
//! precompute traces from.

use glam::Vec3;

use crate::error::Result;
use crate::kernels::bvh::{BvhTracer, Query};
use crate::kernels::transport::{FLAG_NOTHING_ABOVE, PixelRecord};
use crate::scene::Scene;
use crate::scene::bvh::{SceneBvh, TraceRay};
use crate::vk::Context;

/// Valid pixels of a w×h image, in raster order.
pub struct GBuffer {
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Raster index (y·w + x) of each valid pixel.
    pub index: Vec<u32>,
    /// The shading point of each valid pixel.
    pub pixels: Vec<PixelRecord>,
    /// Triangle seen by each valid pixel.
    pub triangle: Vec<u32>,
}

impl GBuffer {
    /// Traces the camera's primary rays on the device and interpolates
    /// position and normal; pixels whose hemisphere holds no geometry (one
    /// CPU query of the BVH against the tangent half-space) are flagged so
    /// that the map kernel traces nothing for them.
    pub fn trace(
        ctx: &Context,
        tracer: &BvhTracer,
        bvh: &SceneBvh,
        scene: &Scene,
        width: u32,
        height: u32,
    ) -> Result<GBuffer> {
        let n = (width * height) as usize;
        let rays: Vec<TraceRay> = (0..height)
            .flat_map(|y| (0..width).map(move |x| (x, y)))
            .map(|(x, y)| {
                let (org, dir) = scene.camera.ray(x, y, width, height);
                TraceRay {
                    org,
                    tmin: 0.0,
                    dir,
                    tmax: f32::INFINITY,
                }
            })
            .collect();
        let rb = BvhTracer::upload_rays(ctx, "primary-rays", &rays)?;
        let out = BvhTracer::result_buffer(ctx, "primary-hits", Query::Closest, n)?;
        ctx.run(|rec| tracer.record(rec, Query::Closest, &rb, n, &out))?;
        let hits = BvhTracer::read_hits(ctx, &out, n)?;
        let mesh = &scene.mesh;
        let eps = mesh.ray_offset();
        let mut g = GBuffer {
            width,
            height,
            index: Vec::new(),
            pixels: Vec::new(),
            triangle: Vec::new(),
        };
        for (i, h) in hits.iter().enumerate() {
            let Some(h) = h else { continue };
            let r = &rays[i];
            let tri = mesh.triangles[h.triangle as usize];
            let w = [1.0 - h.u - h.v, h.u, h.v];
            let p = r.org + h.t * r.dir;
            let mut ng = mesh.face_normal(h.triangle as usize);
            if ng.dot(r.dir) > 0.0 {
                ng = -ng; // seen from its back: the side facing the camera
            }
            let mut n: Vec3 = (0..3)
                .map(|k| w[k] * mesh.normals[tri[k] as usize])
                .sum::<Vec3>()
                .normalize_or(ng);
            if n.dot(ng) < 0.0 {
                n = -n;
            }
            let m = mesh.materials[mesh.material_ids[h.triangle as usize] as usize];
            let flags = if bvh.geometry_above(p, ng, eps) {
                0
            } else {
                FLAG_NOTHING_ABOVE
            };
            g.index.push(i as u32);
            g.triangle.push(h.triangle);
            let view = (-r.dir).normalize();
            g.pixels
                .push(PixelRecord::shading_point((p, n, ng, view), &m, eps, flags));
        }
        Ok(g)
    }
}
