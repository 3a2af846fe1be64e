//! Frames of surface points from any camera: the camera's primary rays
//! traced on the device (`glsl/camera_hits.comp`), and per-pixel rows from
//! the hits (`glsl/surface_interp.comp`): the barycentric interpolation of
//! the rows of each pixel's triangle's points (shaded colours, or latents for
//! the network to run per pixel), or a pixel's own row masked by its hit.
//! Next to them the scalar references.

use glam::Vec3;

use crate::error::{Error, Result};
use crate::kernels::bvh::BvhTracer;
use crate::kernels::dense::chunk_rows;
use crate::kernels::{Precision, Rows, SaturationCounter, spv_variants, variant_desc};
use crate::scene::Camera;
use crate::scene::bvh::{Hit, TraceRay};
use crate::scene::surface::SurfacePoints;
use crate::vk::{Binding, Buffer, Context, KernelDesc, Recorder};

/// Bytes of one pixel's hit: (t, triangle bits, u, v).
pub const HIT_BYTES: u64 = 16;

static CAMERA_HITS: &[u8] = include_bytes!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/spv/camera_hits_closest.spv"
));
/// hits, BVH nodes, BVH triangles.
const CAMERA_BINDINGS: &[Binding] = &[
    Binding::Storage,
    Binding::TexelRgba32Uint,
    Binding::TexelRgba32Uint,
];
/// eye, forward, right, up (vec4 each), width, height, first, n.
const CAMERA_PUSH: u32 = 80;

/// The camera kernel.
pub fn camera_desc() -> KernelDesc {
    KernelDesc {
        name: "camera_hits",
        spv: CAMERA_HITS,
        bindings: CAMERA_BINDINGS,
        push_size: CAMERA_PUSH,
    }
}

static INTERP: [(Precision, &str, &[u8]); 3] = spv_variants!("surface_interp");
/// hits, values, out, saturation counter, triangles.
const INTERP_BINDINGS: &[Binding] = &[
    Binding::Storage,
    Binding::Storage,
    Binding::Storage,
    Binding::Storage,
    Binding::TexelRgba32Uint,
];

/// The interpolation kernel of precision `p`.
pub fn interp_desc(p: Precision) -> KernelDesc {
    variant_desc(&INTERP, p, INTERP_BINDINGS, 4)
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct CameraPush {
    eye: [f32; 4],
    fwd: [f32; 4],
    right: [f32; 4],
    up: [f32; 4],
    width: u32,
    height: u32,
    first: u32,
    n: u32,
}

/// The camera's frame for a `w` × `h` image as the kernel takes it: eye,
/// forward, and the right and up vectors scaled to the image plane (the
/// arithmetic of [`Camera::ray`]).
fn camera_frame(c: &Camera, w: u32, h: u32) -> [Vec3; 4] {
    let fwd = (c.target - c.eye).normalize();
    let right = fwd.cross(Vec3::Z).try_normalize().unwrap_or(Vec3::X);
    let up = right.cross(fwd);
    let t = (0.5 * c.fov_y.to_radians()).tan();
    let aspect = w as f32 / h.max(1) as f32;
    [c.eye, fwd, right * (t * aspect), up * t]
}

/// The camera's primary rays against the surface points' mesh.
///
/// Threads: `Send + Sync`; recording takes `&self`.
pub struct CameraHits {
    tracer: BvhTracer,
}

impl CameraHits {
    /// Builds and uploads the BVH of `surface`'s mesh.
    pub fn new(ctx: &Context, surface: &SurfacePoints) -> Result<CameraHits> {
        let tracer = BvhTracer::new(ctx, &surface.mesh)?;
        let me = CameraHits { tracer };
        ctx.pipeline(&camera_desc(), &me.spec())?;
        Ok(me)
    }

    fn spec(&self) -> Vec<(u32, u32)> {
        let (_, _, stack) = self.tracer.device_bvh();
        vec![(0, crate::kernels::ITEMS_PER_WORKGROUP), (1, stack)]
    }

    /// A buffer for the hits of a `w` × `h` image.
    pub fn hits_buffer(ctx: &Context, w: u32, h: u32) -> Result<Buffer> {
        ctx.create_buffer("camera.hits", (w as u64 * h as u64).max(1) * HIT_BYTES)
    }

    /// Records the primary rays of `camera` for a `w` × `h` image into
    /// `hits` (one per pixel in raster order, y down).
    pub fn record(
        &self,
        rec: &mut Recorder<'_>,
        camera: &Camera,
        (w, h): (u32, u32),
        hits: &Buffer,
    ) -> Result<()> {
        let d = camera_desc();
        let n = w as usize * h as usize;
        if hits.size() < n as u64 * HIT_BYTES {
            return Err(Error::arg(
                d.name,
                format!("a hits buffer too small for {w}x{h}"),
            ));
        }
        let [eye, fwd, right, up] = camera_frame(camera, w, h);
        if ![eye, fwd, right, up].iter().all(|v| v.is_finite()) {
            return Err(Error::arg(d.name, "a camera with non-finite vectors"));
        }
        let pipe = rec.context().pipeline(&d, &self.spec())?;
        let lim = *rec.context().limits();
        let bound = [(
            HIT_BYTES,
            lim.max_storage_buffer_range,
            lim.min_storage_buffer_offset_alignment,
        )];
        let chunk = chunk_rows(&bound, n.max(1))?;
        let (nodes, tris, _) = self.tracer.device_bvh();
        let v4 = |v: Vec3| [v.x, v.y, v.z, 0.0];
        let mut first = 0;
        while first < n {
            let m = chunk.min(n - first);
            let push = CameraPush {
                eye: v4(eye),
                fwd: v4(fwd),
                right: v4(right),
                up: v4(up),
                width: w,
                height: h,
                first: first as u32,
                n: m as u32,
            };
            let out = hits.range(first as u64 * HIT_BYTES, m as u64 * HIT_BYTES)?;
            let groups = (m as u32).div_ceil(crate::kernels::ITEMS_PER_WORKGROUP);
            let bufs = [out, nodes.whole(), tris.whole()];
            rec.dispatch(
                &pipe,
                d.name,
                &bufs,
                bytemuck::bytes_of(&push),
                [groups, 1, 1],
            )?;
            first += m;
        }
        Ok(())
    }

    /// Reads `n` hits back.
    pub fn read_hits(ctx: &Context, hits: &Buffer, n: usize) -> Result<Vec<Option<Hit>>> {
        BvhTracer::read_hits(ctx, hits, n)
    }
}

/// Scalar reference: the camera's primary rays against `surface`'s mesh by
/// testing every triangle.
pub fn reference_camera_hits(
    surface: &SurfacePoints,
    camera: &Camera,
    (w, h): (u32, u32),
) -> Vec<Option<Hit>> {
    let [eye, fwd, right, up] = camera_frame(camera, w, h);
    (0..w * h)
        .map(|i| {
            let (x, y) = (i % w, i / w);
            let sx = 2.0 * (x as f32 + 0.5) / w as f32 - 1.0;
            let sy = 1.0 - 2.0 * (y as f32 + 0.5) / h as f32;
            let ray = TraceRay {
                org: eye,
                tmin: 0.0,
                dir: (fwd + sx * right + sy * up).normalize(),
                tmax: f32::INFINITY,
            };
            crate::kernels::bvh::reference_closest(&surface.mesh, &ray)
        })
        .collect()
}

/// How [`SurfaceInterp::record`] makes a pixel's row.
#[derive(Clone, Copy)]
pub enum PixelRows<'a> {
    /// The barycentric combination of the rows of the pixel's triangle's
    /// points (`Rows` of one row per point).
    Interpolate(&'a Rows),
    /// The pixel's own row (`Rows` of one row per pixel), kept where its ray
    /// hit the scene.
    Mask(&'a Rows),
}

/// Per-pixel rows from a frame's hits: zero where a ray missed.
///
/// Threads: `Send + Sync`; recording takes `&self`.
pub struct SurfaceInterp {
    triangles: Buffer,
    points: usize,
    precision: Precision,
    saturated: SaturationCounter,
}

impl SurfaceInterp {
    /// Uploads `surface`'s triangles.
    pub fn new(ctx: &Context, surface: &SurfacePoints, precision: Precision) -> Result<Self> {
        let tris: Vec<[u32; 4]> = surface
            .mesh
            .triangles
            .iter()
            .map(|t| [t[0], t[1], t[2], 0])
            .collect();
        if tris.len() as u64 > ctx.limits().max_texel_buffer_elements {
            return Err(Error::Limit {
                what: format!("surface triangles ({})", tris.len()),
                limit_name: "maxTexelBufferElements",
                limit: ctx.limits().max_texel_buffer_elements,
            });
        }
        let triangles = if tris.is_empty() {
            ctx.create_buffer("surface.triangles", 16)?
        } else {
            ctx.buffer_from("surface.triangles", &tris)?
        };
        Ok(SurfaceInterp {
            triangles,
            points: surface.len(),
            precision,
            saturated: SaturationCounter::new(ctx)?,
        })
    }

    /// The kernel variant's name (the profile label).
    pub fn name(&self) -> &'static str {
        interp_desc(self.precision).name
    }

    /// Records the rows of `pixels` pixels into `out` (one row per pixel,
    /// the values' width) from `hits` and `from`. `hits` must come from a
    /// [`CameraHits`] of the same surface (its triangle indices index this
    /// surface's triangles).
    pub fn record(
        &self,
        rec: &mut Recorder<'_>,
        hits: &Buffer,
        pixels: usize,
        from: PixelRows<'_>,
        out: &Rows,
    ) -> Result<()> {
        let name = self.name();
        let (x, mode, rows_needed) = match from {
            PixelRows::Interpolate(x) => (x, 0, self.points),
            PixelRows::Mask(x) => (x, 1, pixels),
        };
        if x.precision != self.precision || out.precision != self.precision {
            return Err(Error::arg(
                name,
                "rows of another precision than the kernel's",
            ));
        }
        if x.cols != out.cols || x.n < rows_needed || out.n < pixels {
            return Err(Error::arg(
                name,
                format!(
                    "{} rows of {} in, {} rows of {} out, for {pixels} pixels and {} points",
                    x.n, x.cols, out.n, out.cols, self.points
                ),
            ));
        }
        if hits.size() < pixels as u64 * HIT_BYTES {
            return Err(Error::arg(
                name,
                format!("a hits buffer too small for {pixels} pixels"),
            ));
        }
        if pixels == 0 {
            return Ok(());
        }
        let row = out.row_bytes();
        let words = (row / 16) as u32;
        let lim = *rec.context().limits();
        let storage = |b| {
            (
                b,
                lim.max_storage_buffer_range,
                lim.min_storage_buffer_offset_alignment,
            )
        };
        let mut bounds = vec![storage(HIT_BYTES), storage(row)];
        if mode == 1 {
            bounds.push(storage(row));
        } else if x.row_bytes() * self.points as u64 > lim.max_storage_buffer_range {
            return Err(Error::Limit {
                what: format!(
                    "{name}: the points' rows ({} bytes)",
                    x.row_bytes() * self.points as u64
                ),
                limit_name: "maxStorageBufferRange",
                limit: lim.max_storage_buffer_range,
            });
        }
        let chunk = chunk_rows(&bounds, pixels)?;
        let spec = [
            (0, crate::kernels::ITEMS_PER_WORKGROUP),
            (1, words),
            (2, mode),
        ];
        let pipe = rec
            .context()
            .pipeline(&interp_desc(self.precision), &spec)?;
        let mut first = 0;
        while first < pixels {
            let m = chunk.min(pixels - first);
            if first > 0 {
                rec.compute_barrier(); // the saturation counter
            }
            let (f, mm) = (first as u64, m as u64);
            let values = if mode == 1 {
                x.buffer.range(f * row, mm * row)?
            } else {
                x.buffer.range(0, x.row_bytes() * self.points as u64)?
            };
            let bufs = [
                hits.range(f * HIT_BYTES, mm * HIT_BYTES)?,
                values,
                out.buffer.range(f * row, mm * row)?,
                self.saturated.binding(),
                self.triangles.whole(),
            ];
            let items = m as u32 * words;
            let groups = items.div_ceil(crate::kernels::ITEMS_PER_WORKGROUP);
            rec.dispatch(
                &pipe,
                name,
                &bufs,
                bytemuck::bytes_of(&items),
                [groups, 1, 1],
            )?;
            first += m;
        }
        Ok(())
    }

    /// Values saturated on store (beyond fp16) since the last call.
    pub fn take_saturated(&self, ctx: &Context) -> Result<u32> {
        self.saturated.take(ctx)
    }
}

/// Scalar reference of [`PixelRows::Interpolate`]: per hit pixel the
/// barycentric combination of its triangle's points' rows of `cols` values
/// (`values` row-major), zero where the ray missed; each value rounded by
/// `round` (the storage type).
pub fn reference_interpolate(
    hits: &[Option<Hit>],
    triangles: &[[u32; 3]],
    values: &[f32],
    cols: usize,
    round: impl Fn(f32) -> f32,
) -> Vec<f32> {
    let mut out = vec![0.0; hits.len() * cols];
    for (px, h) in hits.iter().enumerate() {
        let Some(h) = h else { continue };
        let t = triangles[h.triangle as usize];
        let w = [1.0 - h.u - h.v, h.u, h.v];
        for c in 0..cols {
            let v: f32 = (0..3)
                .map(|k| w[k] * values[t[k] as usize * cols + c])
                .sum();
            out[px * cols + c] = round(v);
        }
    }
    out
}
