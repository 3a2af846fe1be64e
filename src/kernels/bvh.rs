//! BVH traversal on the device (`glsl/bvh_trace.comp`): closest hit and any
//! hit for batches of rays, against the scene's BVH in nbf's GPU layout
//! ([`crate::scene::bvh`]); next to it the scalar reference, a brute-force
//! loop over every triangle with the same watertight test.

use crate::error::{Error, Result};
use crate::kernels::record_items;
use crate::scene::Mesh;
use crate::scene::bvh::{Hit, PreparedRay, SceneBvh, TraceRay, geometry_key};
use crate::vk::{Binding, Buffer, Context, KernelDesc, Recorder};

const PUSH_SIZE: u32 = 4;
/// rays, hits, nodes, triangles.
const BINDINGS: &[Binding] = &[
    Binding::Storage,
    Binding::Storage,
    Binding::TexelRgba32Uint,
    Binding::TexelRgba32Uint,
];

static CLOSEST: &[u8] = include_bytes!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/spv/bvh_trace_closest.spv"
));
static ANY: &[u8] = include_bytes!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/spv/bvh_trace_any.spv"
));

/// Which query a dispatch answers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Query {
    /// (t, triangle, u, v) of the nearest hit; 16 bytes per ray.
    Closest,
    /// 1 if anything is hit, else 0; 4 bytes per ray.
    Any,
}

impl Query {
    /// Bytes of one ray's result.
    pub fn result_bytes(self) -> u64 {
        match self {
            Query::Closest => 16,
            Query::Any => 4,
        }
    }
}

/// The kernel of query `q`.
pub fn desc(q: Query) -> KernelDesc {
    let (name, spv) = match q {
        Query::Closest => ("bvh_trace_closest", CLOSEST),
        Query::Any => ("bvh_trace_any", ANY),
    };
    KernelDesc {
        name,
        spv,
        bindings: BINDINGS,
        push_size: PUSH_SIZE,
    }
}

/// The scene's BVH on the device; rebuilt and re-uploaded only when the
/// geometry changes.
///
/// Threads: `Send + Sync`; recording takes `&self` (tests/hygiene.rs).
pub struct BvhTracer {
    nodes: Buffer,
    tris: Buffer,
    stack: u32,
    key: u64,
    triangles: usize,
}

impl BvhTracer {
    /// Builds the BVH of `mesh` and uploads it.
    pub fn new(ctx: &Context, mesh: &Mesh) -> Result<BvhTracer> {
        Self::from_bvh(ctx, &SceneBvh::build(mesh))
    }

    /// Uploads a BVH built already (one per scene, shared by every pass).
    pub fn from_bvh(ctx: &Context, bvh: &SceneBvh) -> Result<BvhTracer> {
        let lim = ctx.limits();
        for (what, texels) in [
            ("BVH nodes", 2 * bvh.nodes.len()),
            ("BVH triangles", 3 * bvh.tris.len()),
        ] {
            if texels as u64 > lim.max_texel_buffer_elements {
                return Err(Error::Limit {
                    what: format!("{what} ({texels} texels)"),
                    limit_name: "maxTexelBufferElements",
                    limit: lim.max_texel_buffer_elements,
                });
            }
        }
        let me = BvhTracer {
            nodes: ctx.buffer_from("bvh.nodes", &bvh.nodes)?,
            tris: ctx.buffer_from("bvh.tris", &bvh.tris)?,
            // One node per level at most waits on the stack.
            stack: bvh.depth.max(2) as u32,
            key: bvh.key,
            triangles: bvh.tris.len(),
        };
        for q in [Query::Closest, Query::Any] {
            ctx.pipeline(&desc(q), &me.spec())?;
        }
        Ok(me)
    }

    fn spec(&self) -> Vec<(u32, u32)> {
        vec![(0, crate::kernels::ITEMS_PER_WORKGROUP), (1, self.stack)]
    }

    /// Rebuilds and re-uploads only if `mesh` differs from the geometry the
    /// BVH was built from; returns whether it did.
    pub fn update(&mut self, ctx: &Context, mesh: &Mesh) -> Result<bool> {
        if geometry_key(mesh) == self.key {
            return Ok(false);
        }
        *self = Self::new(ctx, mesh)?;
        Ok(true)
    }

    /// The node and triangle buffers and the stack depth, for kernels that
    /// traverse the BVH themselves.
    pub(crate) fn device_bvh(&self) -> (&Buffer, &Buffer, u32) {
        (&self.nodes, &self.tris, self.stack)
    }

    /// A hash of the BVH's contents (cache keys).
    pub fn key(&self) -> u64 {
        self.key
    }
    /// Triangles in the BVH.
    pub fn triangles(&self) -> usize {
        self.triangles
    }
    /// The longest root-to-leaf path (the kernel's stack size).
    pub fn stack_depth(&self) -> u32 {
        self.stack
    }

    /// Uploads rays in the kernels' layout (32 bytes each).
    pub fn upload_rays(ctx: &Context, name: &str, rays: &[TraceRay]) -> Result<Buffer> {
        if let Some(i) = rays.iter().position(|r| {
            !r.org.is_finite()
                || !r.dir.is_finite()
                || r.dir == glam::Vec3::ZERO
                || r.tmin.is_nan()
                || r.tmax.is_nan()
        }) {
            return Err(Error::arg(
                name,
                format!(
                    "ray {i} has a non-finite origin, a zero or non-finite direction, or a NaN bound"
                ),
            ));
        }
        let data: Vec<[f32; 8]> = rays.iter().map(|r| r.to_gpu()).collect();
        if data.is_empty() {
            return ctx.create_buffer(name, 32);
        }
        ctx.buffer_from(name, &data)
    }

    /// A buffer for the results of `n` rays of query `q`.
    pub fn result_buffer(ctx: &Context, name: &str, q: Query, n: usize) -> Result<Buffer> {
        ctx.create_buffer(name, (n.max(1) as u64) * q.result_bytes())
    }

    /// Records query `q` for the first `n` rays of `rays` into `out`.
    pub fn record(
        &self,
        rec: &mut Recorder<'_>,
        q: Query,
        rays: &Buffer,
        n: usize,
        out: &Buffer,
    ) -> Result<()> {
        let d = desc(q);
        if rays.size() < n as u64 * 32 || out.size() < n as u64 * q.result_bytes() {
            return Err(Error::arg(
                d.name,
                format!("buffers too small for {n} rays"),
            ));
        }
        let pipe = rec.context().pipeline(&d, &self.spec())?;
        record_items(
            rec,
            &pipe,
            d.name,
            &[
                (rays, 32, Binding::Storage),
                (out, q.result_bytes(), Binding::Storage),
            ],
            &[self.nodes.whole(), self.tris.whole()],
            n,
        )
    }

    /// Reads closest-hit results.
    pub fn read_hits(ctx: &Context, out: &Buffer, n: usize) -> Result<Vec<Option<Hit>>> {
        let v: Vec<[f32; 4]> = ctx.download(out, 0, n)?;
        Ok(v.iter()
            .map(|h| {
                let tri = h[1].to_bits();
                (tri != u32::MAX).then_some(Hit {
                    t: h[0],
                    triangle: tri,
                    u: h[2],
                    v: h[3],
                })
            })
            .collect())
    }

    /// Reads any-hit results.
    pub fn read_any(ctx: &Context, out: &Buffer, n: usize) -> Result<Vec<bool>> {
        let v: Vec<u32> = ctx.download(out, 0, n)?;
        Ok(v.iter().map(|&b| b != 0).collect())
    }
}

/// Scalar reference: the closest hit by testing every triangle (same
/// watertight test, fp32). Ties keep the lowest triangle index.
pub fn reference_closest(mesh: &Mesh, r: &TraceRay) -> Option<Hit> {
    let pr = PreparedRay::new(r.org, r.dir);
    let mut best: Option<Hit> = None;
    for (i, t) in mesh.triangles.iter().enumerate() {
        let v = t.map(|k| mesh.positions[k as usize]);
        let tmax = best.map_or(r.tmax, |b| b.t);
        if let Some((t, u, w)) = pr.triangle(v, r.tmin, tmax) {
            best = Some(Hit {
                t,
                triangle: i as u32,
                u,
                v: w,
            });
        }
    }
    best
}

/// Scalar reference: whether any triangle is hit.
pub fn reference_any(mesh: &Mesh, r: &TraceRay) -> bool {
    let pr = PreparedRay::new(r.org, r.dir);
    mesh.triangles.iter().any(|t| {
        pr.triangle(t.map(|k| mesh.positions[k as usize]), r.tmin, r.tmax)
            .is_some()
    })
}

/// Whether a ray is within `eps` of changing its answer: in fp64, with every
/// triangle grown and shrunk by `eps` in barycentric terms (and the interval
/// widened and narrowed by `eps` relative), the hit/miss answers differ. The
/// rays where fp32 kernels may legitimately disagree with a reference.
pub fn in_epsilon_band(mesh: &Mesh, r: &TraceRay, eps: f64) -> bool {
    let hit = |e: f64| {
        let o = r.org.as_dvec3();
        let d = r.dir.as_dvec3();
        mesh.triangles.iter().any(|t| {
            let [a, b, c] = t.map(|k| mesh.positions[k as usize].as_dvec3());
            // Möller–Trumbore in fp64 with signed slack on the barycentrics.
            let (e1, e2) = (b - a, c - a);
            let p = d.cross(e2);
            let det = e1.dot(p);
            if det.abs() < 1e-300 {
                return false;
            }
            let s = o - a;
            let u = s.dot(p) / det;
            let q = s.cross(e1);
            let v = d.dot(q) / det;
            let t = e2.dot(q) / det;
            let (lo, hi) = (r.tmin as f64, r.tmax as f64);
            u >= -e
                && v >= -e
                && u + v <= 1.0 + e
                && t > lo - e * lo.abs().max(1.0)
                && t < hi + e * hi.abs().max(1.0)
        })
    };
    hit(eps) != hit(-eps)
}
