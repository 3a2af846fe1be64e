//! The scene's BVH: built on the CPU with obvhs (PLOC BVH2, up to 8
//! triangles per leaf), flattened to the layout the traversal kernels read
//! (`glsl/include/bvh.glsl`):
//!
//! - `nodes`: per node two texels of 4 × u32: (min.xyz, first), (max.xyz,
//!   count), floats as bits; a leaf (count > 0) holds triangles
//!   first..first+count−1, an inner node (count = 0) has children first and
//!   first+1; the root is node 0.
//! - `tris`: per triangle three texels: (v0.xyz, original triangle index),
//!   (v1.xyz, material id), (v2.xyz, 0), in leaf order.
//!
//! The CPU side keeps the obvhs tree, so the same rays can be traversed on
//! the CPU (`closest`, `any`) with the same watertight test as the kernel.

use glam::{Vec3, Vec3A};
use obvhs::bvh2::Bvh2;
use obvhs::ray::{Ray, RayHit};

use super::mesh::Mesh;

/// A ray prepared for the watertight test (Woop, Benthin, Wald 2013), the
/// same arithmetic as `prepare_ray` in bvh.glsl.
#[derive(Clone, Copy, Debug)]
pub struct PreparedRay {
    org: Vec3,
    kz: usize,
    swap: bool,
    shear: Vec3,
}

impl PreparedRay {
    /// The ray from `org` along `dir`, set up for the watertight test.
    pub fn new(org: Vec3, dir: Vec3) -> PreparedRay {
        let a = dir.abs();
        let kz = if a.x >= a.y {
            if a.x >= a.z { 0 } else { 2 }
        } else if a.y >= a.z {
            1
        } else {
            2
        };
        let mut r = PreparedRay {
            org,
            kz,
            swap: dir[kz] < 0.0,
            shear: Vec3::ZERO,
        };
        let d = r.permute(dir);
        r.shear = Vec3::new(d.x / d.z, d.y / d.z, 1.0 / d.z);
        r
    }

    fn permute(&self, v: Vec3) -> Vec3 {
        let p = match self.kz {
            0 => Vec3::new(v.y, v.z, v.x),
            1 => Vec3::new(v.z, v.x, v.y),
            _ => v,
        };
        if self.swap {
            Vec3::new(p.y, p.x, p.z)
        } else {
            p
        }
    }

    /// (t, u, v) when the ray hits triangle (v0, v1, v2) at tmin < t < tmax
    /// (u, v: the barycentric weights of v1 and v2).
    pub fn triangle(&self, v: [Vec3; 3], tmin: f32, tmax: f32) -> Option<(f32, f32, f32)> {
        let [a, b, c] = v.map(|p| self.permute(p - self.org));
        let s = self.shear;
        let (ax, ay) = (a.x - s.x * a.z, a.y - s.y * a.z);
        let (bx, by) = (b.x - s.x * b.z, b.y - s.y * b.z);
        let (cx, cy) = (c.x - s.x * c.z, c.y - s.y * c.z);
        let u = cx * by - cy * bx;
        let v = ax * cy - ay * cx;
        let w = bx * ay - by * ax;
        if (u < 0.0 || v < 0.0 || w < 0.0) && (u > 0.0 || v > 0.0 || w > 0.0) {
            return None;
        }
        let det = u + v + w;
        if det == 0.0 {
            return None;
        }
        let t = (u * s.z * a.z + v * s.z * b.z + w * s.z * c.z) / det;
        (t > tmin && t < tmax).then_some((t, v / det, w / det))
    }
}

/// A ray: origin, direction (need not be unit), and the open interval (tmin, tmax).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TraceRay {
    /// Origin.
    pub org: Vec3,
    /// Start of the interval.
    pub tmin: f32,
    /// Direction.
    pub dir: Vec3,
    /// End of the interval.
    pub tmax: f32,
}

impl TraceRay {
    /// The kernels' layout: (origin, tmin), (direction, tmax).
    pub fn to_gpu(&self) -> [f32; 8] {
        [
            self.org.x, self.org.y, self.org.z, self.tmin, self.dir.x, self.dir.y, self.dir.z,
            self.tmax,
        ]
    }
}

/// A closest hit: distance, original triangle index, barycentrics of v1, v2.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Distance along the ray (in units of its direction).
    pub t: f32,
    /// The mesh's triangle index.
    pub triangle: u32,
    /// Barycentric coordinate of v1.
    pub u: f32,
    /// Barycentric coordinate of v2.
    pub v: f32,
}

/// A scene's BVH in the GPU layout, built on the CPU with obvhs.
pub struct SceneBvh {
    /// GPU layout (see the module docs).
    pub nodes: Vec<[u32; 8]>,
    /// Triangles in leaf order (see the module docs).
    pub tris: Vec<[u32; 12]>,
    /// Nodes on the longest root-to-leaf path (sizes the kernel's stack).
    pub depth: usize,
    /// Identity of the geometry the BVH was built from ([`geometry_key`]).
    pub key: u64,
    bvh: Bvh2,
    /// Triangle vertices in leaf order (what obvhs's primitive ids index).
    ordered: Vec<[Vec3; 3]>,
    /// Original triangle index of each leaf-order triangle.
    original: Vec<u32>,
}

/// FNV-1a over the mesh's positions and triangles: the same geometry gives
/// the same key on every machine and run (used to skip rebuilds and, on
/// disk, as part of cache keys).
pub fn geometry_key(mesh: &Mesh) -> u64 {
    let mut h = crate::hash::FNV_OFFSET;
    let mut eat = |bytes: &[u8]| crate::hash::fnv1a(&mut h, bytes);
    eat(bytemuck::cast_slice(&mesh.positions));
    eat(bytemuck::cast_slice(&mesh.triangles));
    eat(bytemuck::cast_slice(&mesh.material_ids));
    h
}

impl SceneBvh {
    /// Builds the BVH of `mesh`.
    pub fn build(mesh: &Mesh) -> SceneBvh {
        let tris: Vec<obvhs::triangle::Triangle> = mesh
            .triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| Vec3A::from(mesh.positions[i as usize]));
                obvhs::triangle::Triangle {
                    v0: a,
                    v1: b,
                    v2: c,
                }
            })
            .collect();
        let bvh = obvhs::bvh2::builder::build_bvh2_from_tris(
            &tris,
            obvhs::BvhBuildParams::medium_build(),
            &mut std::time::Duration::default(),
        );
        let original = bvh.primitive_indices.clone();
        let ordered: Vec<[Vec3; 3]> = original
            .iter()
            .map(|&i| mesh.triangles[i as usize].map(|v| mesh.positions[v as usize]))
            .collect();
        let bits = |v: Vec3| [v.x.to_bits(), v.y.to_bits(), v.z.to_bits()];
        let nodes: Vec<[u32; 8]> = bvh
            .nodes
            .iter()
            .map(|n| {
                let (lo, hi) = (bits(n.aabb.min.into()), bits(n.aabb.max.into()));
                [
                    lo[0],
                    lo[1],
                    lo[2],
                    n.first_index,
                    hi[0],
                    hi[1],
                    hi[2],
                    n.prim_count,
                ]
            })
            .collect();
        let tris_gpu: Vec<[u32; 12]> = ordered
            .iter()
            .zip(&original)
            .map(|(v, &orig)| {
                let [a, b, c] = v.map(bits);
                let mat = mesh.material_ids.get(orig as usize).copied().unwrap_or(0);
                [
                    a[0], a[1], a[2], orig, b[0], b[1], b[2], mat, c[0], c[1], c[2], 0,
                ]
            })
            .collect();
        // Depth by an explicit walk (the kernel's stack holds at most one
        // node per level).
        let mut depth = 0;
        let mut todo = vec![(0usize, 1usize)];
        while let Some((i, d)) = todo.pop() {
            depth = depth.max(d);
            let n = &bvh.nodes[i];
            if n.prim_count == 0 && !bvh.nodes.is_empty() {
                todo.push((n.first_index as usize, d + 1));
                todo.push((n.first_index as usize + 1, d + 1));
            }
        }
        SceneBvh {
            nodes,
            tris: tris_gpu,
            depth,
            key: geometry_key(mesh),
            bvh,
            ordered,
            original,
        }
    }

    /// Whether any triangle has a vertex more than `eps` above the plane
    /// through `p` with normal `n`: if none does, nothing can occlude the
    /// hemisphere above it. Walks the flattened nodes, skipping every box
    /// entirely below the plane.
    pub fn geometry_above(&self, p: Vec3, n: Vec3, eps: f32) -> bool {
        let f = |b: &[u32]| {
            Vec3::new(
                f32::from_bits(b[0]),
                f32::from_bits(b[1]),
                f32::from_bits(b[2]),
            )
        };
        let np = n.dot(p);
        let mut todo = vec![0usize];
        while let Some(i) = todo.pop() {
            let node = &self.nodes[i];
            let (lo, hi) = (f(&node[0..3]), f(&node[4..7]));
            // The box corner furthest along n.
            let top = Vec3::select(n.cmpge(Vec3::ZERO), hi, lo);
            if n.dot(top) - np <= eps {
                continue;
            }
            let (first, count) = (node[3] as usize, node[7] as usize);
            if count == 0 {
                todo.push(first);
                todo.push(first + 1);
            } else if self.ordered[first..first + count]
                .iter()
                .any(|t| t.iter().any(|&v| n.dot(v) - np > eps))
            {
                return true;
            }
        }
        false
    }

    fn obvhs_ray(r: &TraceRay) -> Ray {
        Ray::new(Vec3A::from(r.org), Vec3A::from(r.dir), r.tmin, r.tmax)
    }

    /// Closest hit on the CPU: obvhs's traversal with nbf's watertight test.
    pub fn closest(&self, r: &TraceRay) -> Option<Hit> {
        let pr = PreparedRay::new(r.org, r.dir);
        let mut hit = RayHit::none();
        self.bvh
            .ray_traverse(Self::obvhs_ray(r), &mut hit, |ray, id| {
                pr.triangle(self.ordered[id], ray.tmin, ray.tmax)
                    .map_or(f32::INFINITY, |h| h.0)
            });
        (hit.t < r.tmax).then(|| {
            let id = hit.primitive_id as usize;
            let (t, u, v) = pr
                .triangle(self.ordered[id], r.tmin, f32::INFINITY)
                .expect("obvhs kept a hit");
            Hit {
                t,
                triangle: self.original[id],
                u,
                v,
            }
        })
    }

    /// Any hit on the CPU (early exit).
    pub fn any(&self, r: &TraceRay) -> bool {
        let pr = PreparedRay::new(r.org, r.dir);
        // ray_traverse_miss returns true when nothing was hit.
        !self.bvh.ray_traverse_miss(Self::obvhs_ray(r), |ray, id| {
            match pr.triangle(self.ordered[id], ray.tmin, ray.tmax) {
                Some((t, _, _)) => t,
                None => f32::INFINITY,
            }
        })
    }
}
