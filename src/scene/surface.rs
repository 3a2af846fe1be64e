//! Surface points: a scene's shading points independent of any camera.
//!
//! Diffuse transport does not depend on the view, so it can be traced once
//! at points on the surface and interpolated for any camera (classic PRT
//! stores it per vertex). The points are the mesh's vertices after
//! tessellation to a maximum edge length: edges longer than it are split at
//! their midpoints, the same split for both triangles of an edge, so the
//! tessellated mesh has no T-junctions and interpolation is continuous
//! across every edge. Each vertex belongs to one material (a vertex that
//! triangles of two materials share is duplicated), so a point's albedo is
//! its triangles'. The tessellated triangles lie in the original ones: the
//! geometry is unchanged, only its vertices are denser.
//!
//! A view's G-buffer turns each normal towards the camera; points have no
//! camera, and meshes often wind parts of themselves inside out (the Utah
//! teapot's spout and handle). So each connected part is oriented by its
//! points: where most of them find the hemisphere behind their normal open
//! and the one in front enclosed, the part's normals are turned round.

use std::collections::HashMap;

use glam::Vec3;

use crate::error::{Error, Result};
use crate::scene::Scene;
use crate::scene::bvh::{SceneBvh, TraceRay};
use crate::scene::mesh::Mesh;

/// The most points a tessellation may make (each point traces one map of
/// 128 × 128 rays; 4 M points would be hours of tracing and gigabytes of
/// latents).
pub const MAX_POINTS: usize = 4 << 20;

/// The default maximum edge length: this fraction of the scene's bounding
/// box diagonal. On the built-in teapot scene it gives the ground plane a
/// point every 1/64 of the diagonal, dense enough to resolve the spout's
/// and the body's contact shadows.
pub const DEFAULT_EDGE_FRACTION: f32 = 1.0 / 64.0;

/// A scene's surface points and the triangles that index them.
#[derive(Clone, Debug)]
pub struct SurfacePoints {
    /// The tessellated mesh: one vertex per point (position, smooth
    /// normal), triangles indexing the points, their materials. The
    /// primary rays of a frame trace it; its triangles cover the same
    /// surface as the scene's.
    pub mesh: Mesh,
    /// Per point: its unit geometric normal (the area-weighted mean of its
    /// triangles' face normals, on the side of the smooth normal).
    pub geo_normals: Vec<Vec3>,
    /// Per point: its material (an index into `mesh.materials`).
    pub point_materials: Vec<u32>,
    /// The maximum edge length the mesh was tessellated to.
    pub max_edge: f32,
}

impl SurfacePoints {
    /// `scene`'s mesh tessellated so that no edge is longer than `max_edge`
    /// (scene units; `None`: [`DEFAULT_EDGE_FRACTION`] of the bounding box
    /// diagonal), its parts oriented against the scene's own BVH. An error
    /// for a non-positive or non-finite length, or one that would make more
    /// than [`MAX_POINTS`] points.
    pub fn tessellate(scene: &Scene, max_edge: Option<f32>) -> Result<SurfacePoints> {
        let mesh = &scene.mesh;
        let (lo, hi) = mesh.bounds();
        let max_edge = max_edge.unwrap_or((hi - lo).length() * DEFAULT_EDGE_FRACTION);
        if !max_edge.is_finite() || max_edge <= 0.0 {
            return Err(Error::arg(
                "surface points",
                format!("a maximum edge length of {max_edge}; it must be positive"),
            ));
        }
        let mut t = Tessellation::per_material(mesh);
        while t.split_long_edges(max_edge)? {}
        t.orient_parts(&scene.bvh(), mesh.ray_offset());
        Ok(t.finish(mesh, max_edge))
    }

    /// The number of points.
    pub fn len(&self) -> usize {
        self.mesh.positions.len()
    }

    /// Whether there are no points.
    pub fn is_empty(&self) -> bool {
        self.mesh.positions.is_empty()
    }
}

/// The tessellation in progress: vertices (position, smooth normal,
/// material) and triangles with their materials.
struct Tessellation {
    positions: Vec<Vec3>,
    normals: Vec<Vec3>,
    materials: Vec<u32>,
    triangles: Vec<[u32; 3]>,
    triangle_materials: Vec<u32>,
}

impl Tessellation {
    /// The mesh with each vertex duplicated per material that uses it.
    fn per_material(mesh: &Mesh) -> Tessellation {
        let mut t = Tessellation {
            positions: Vec::new(),
            normals: Vec::new(),
            materials: Vec::new(),
            triangles: Vec::with_capacity(mesh.triangles.len()),
            triangle_materials: mesh.material_ids.clone(),
        };
        let mut vertex: HashMap<(u32, u32), u32> = HashMap::new();
        for (tri, &mat) in mesh.triangles.iter().zip(&mesh.material_ids) {
            let corners = tri.map(|v| {
                *vertex.entry((v, mat)).or_insert_with(|| {
                    t.positions.push(mesh.positions[v as usize]);
                    t.normals.push(mesh.normals[v as usize]);
                    t.materials.push(mat);
                    (t.positions.len() - 1) as u32
                })
            });
            t.triangles.push(corners);
        }
        t
    }

    /// Splits every edge longer than `max_edge` at its midpoint and
    /// re-triangulates each triangle by how many of its edges were split
    /// (one: two triangles, two: three, three: four). Returns whether any
    /// edge was split.
    fn split_long_edges(&mut self, max_edge: f32) -> Result<bool> {
        let mut mid: HashMap<(u32, u32), u32> = HashMap::new();
        for tri in &self.triangles {
            for k in 0..3 {
                let (a, b) = (tri[k], tri[(k + 1) % 3]);
                let key = (a.min(b), a.max(b));
                let long =
                    (self.positions[a as usize] - self.positions[b as usize]).length() > max_edge;
                if long && !mid.contains_key(&key) {
                    mid.insert(key, self.positions.len() as u32 + mid.len() as u32);
                }
            }
        }
        if mid.is_empty() {
            return Ok(false);
        }
        if self.positions.len() + mid.len() > MAX_POINTS {
            return Err(Error::arg(
                "surface points",
                format!(
                    "a maximum edge length of {max_edge} makes more than {MAX_POINTS} points; \
                     give a longer one"
                ),
            ));
        }
        let mut order: Vec<(&(u32, u32), &u32)> = mid.iter().collect();
        order.sort_by_key(|&(_, &v)| v);
        for (&(a, b), _) in order {
            let (a, b) = (a as usize, b as usize);
            self.positions
                .push(0.5 * (self.positions[a] + self.positions[b]));
            let n = self.normals[a] + self.normals[b];
            self.normals.push(n.normalize_or(self.normals[a]));
            self.materials.push(self.materials[a]);
        }
        let edge_mid = |a: u32, b: u32| mid.get(&(a.min(b), a.max(b))).copied();
        let mut triangles = Vec::with_capacity(self.triangles.len() * 2);
        let mut mats = Vec::with_capacity(self.triangles.len() * 2);
        for (tri, &m) in self.triangles.iter().zip(&self.triangle_materials) {
            for t in split_triangle(*tri, edge_mid, &self.positions) {
                triangles.push(t);
                mats.push(m);
            }
        }
        self.triangles = triangles;
        self.triangle_materials = mats;
        Ok(true)
    }

    /// Turns round the normals of each connected part (triangles sharing
    /// points) that faces inwards: more than half its points see an
    /// enclosed hemisphere in front of the normal and an open one behind it
    /// (a quarter more of [`ORIENT_RAYS`] rays escaping behind). Open
    /// surfaces (a ground plane) see both sides open and keep their normals.
    fn orient_parts(&mut self, bvh: &SceneBvh, eps: f32) {
        use rayon::prelude::*;
        let n = self.positions.len();
        let mut part: Vec<usize> = (0..n).collect();
        fn root(part: &mut [usize], mut i: usize) -> usize {
            while part[i] != i {
                part[i] = part[part[i]];
                i = part[i];
            }
            i
        }
        for t in &self.triangles {
            let a = root(&mut part, t[0] as usize);
            for &v in &t[1..] {
                let b = root(&mut part, v as usize);
                part[b] = a;
            }
        }
        let inward: Vec<bool> = (0..n)
            .into_par_iter()
            .map(|i| {
                let (p, nrm) = (self.positions[i], self.normals[i]);
                let open = |side: Vec3| escaping(bvh, p + eps * side, side);
                open(-nrm) > open(nrm) + ORIENT_RAYS / 4
            })
            .collect();
        let mut votes: HashMap<usize, (usize, usize)> = HashMap::new();
        for (i, &flip) in inward.iter().enumerate() {
            let e = votes.entry(root(&mut part, i)).or_default();
            e.0 += flip as usize;
            e.1 += 1;
        }
        for i in 0..n {
            let (flip, all) = votes[&root(&mut part, i)];
            if 2 * flip > all {
                self.normals[i] = -self.normals[i];
            }
        }
        for t in &mut self.triangles {
            let r = root(&mut part, t[0] as usize);
            let (flip, all) = votes[&r];
            if 2 * flip > all {
                t.swap(1, 2);
            }
        }
    }

    /// The points and their mesh; geometric normals from the triangles.
    fn finish(self, mesh: &Mesh, max_edge: f32) -> SurfacePoints {
        let mut geo = vec![Vec3::ZERO; self.positions.len()];
        for tri in &self.triangles {
            let [a, b, c] = tri.map(|v| self.positions[v as usize]);
            // Twice the area times the unit normal: area-weighted.
            let w = (b - a).cross(c - a);
            for &v in tri {
                geo[v as usize] += w;
            }
        }
        let geo_normals = geo
            .iter()
            .zip(&self.normals)
            .map(|(&g, &n)| {
                let g = g.normalize_or(n);
                if g.dot(n) < 0.0 { -g } else { g }
            })
            .collect();
        SurfacePoints {
            mesh: Mesh {
                positions: self.positions,
                normals: self.normals,
                triangles: self.triangles,
                material_ids: self.triangle_materials,
                materials: mesh.materials.clone(),
            },
            geo_normals,
            point_materials: self.materials,
            max_edge,
        }
    }
}

/// Rays per hemisphere that decide a point's open side.
const ORIENT_RAYS: usize = 16;

/// How many of [`ORIENT_RAYS`] directions spread over the hemisphere
/// around `n` escape the scene from `p`.
fn escaping(bvh: &SceneBvh, p: Vec3, n: Vec3) -> usize {
    let (t, b) = n.any_orthonormal_pair();
    (0..ORIENT_RAYS)
        .filter(|&k| {
            // A Fibonacci spiral over the hemisphere, cosine-spaced in height.
            let z = 1.0 - (k as f32 + 0.5) / ORIENT_RAYS as f32;
            let r = (1.0 - z * z).max(0.0).sqrt();
            let phi = k as f32 * 2.399_963;
            let d = r * phi.cos() * t + r * phi.sin() * b + z * n;
            !bvh.any(&TraceRay {
                org: p,
                tmin: 0.0,
                dir: d,
                tmax: f32::INFINITY,
            })
        })
        .count()
}

/// `tri` re-triangulated by the midpoints `edge_mid` gives for its edges,
/// in the same winding. Two split edges leave a quad, cut along its shorter
/// diagonal.
fn split_triangle(
    tri: [u32; 3],
    edge_mid: impl Fn(u32, u32) -> Option<u32>,
    positions: &[Vec3],
) -> Vec<[u32; 3]> {
    let mids = [0, 1, 2].map(|k| edge_mid(tri[k], tri[(k + 1) % 3]));
    let split = mids.iter().filter(|m| m.is_some()).count();
    // Rotate the corners so that the pattern starts at edge 0.
    let start = match split {
        1 => mids.iter().position(|m| m.is_some()),
        2 => mids.iter().position(|m| m.is_none()).map(|k| (k + 1) % 3),
        _ => Some(0),
    }
    .unwrap_or(0);
    let [a, b, c] = [0, 1, 2].map(|k| tri[(start + k) % 3]);
    let [mab, mbc, mca] = [0, 1, 2].map(|k| mids[(start + k) % 3]);
    match (mab, mbc, mca) {
        (None, None, None) => vec![[a, b, c]],
        (Some(m), None, None) => vec![[a, m, c], [m, b, c]],
        (Some(m1), Some(m2), None) => {
            let len = |x: u32, y: u32| (positions[x as usize] - positions[y as usize]).length();
            let mut t = vec![[m1, b, m2]];
            if len(a, m2) <= len(m1, c) {
                t.extend([[a, m1, m2], [a, m2, c]]);
            } else {
                t.extend([[a, m1, c], [m1, m2, c]]);
            }
            t
        }
        (Some(m1), Some(m2), Some(m3)) => {
            vec![[a, m1, m3], [m1, b, m2], [m3, m2, c], [m1, m2, m3]]
        }
        // The rotation puts the split edges first.
        _ => unreachable!("split edges rotated to the front"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::builtin;
    use crate::scene::mesh::{Material, MeshReport};

    fn tessellate(m: &Mesh, max_edge: f32) -> Result<SurfacePoints> {
        let (lo, hi) = m.bounds();
        let camera = crate::scene::Camera::framing(lo, hi);
        let scene = Scene::new("test".into(), m.clone(), camera, MeshReport::default());
        SurfacePoints::tessellate(&scene, Some(max_edge))
    }

    fn edges_within(s: &SurfacePoints, max_edge: f32) -> bool {
        s.mesh.triangles.iter().all(|t| {
            (0..3).all(|k| {
                let (a, b) = (t[k] as usize, t[(k + 1) % 3] as usize);
                (s.mesh.positions[a] - s.mesh.positions[b]).length() <= max_edge * 1.0001
            })
        })
    }

    fn area(m: &Mesh) -> f32 {
        m.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|v| m.positions[v as usize]);
                0.5 * (b - a).cross(c - a).length()
            })
            .sum()
    }

    #[test]
    fn a_plane_is_tessellated_without_t_junctions_and_keeps_its_area() {
        let plane = builtin::plane(1.0, 0.0, Material::default());
        let s = tessellate(&plane, 0.3).unwrap();
        assert!(edges_within(&s, 0.3));
        assert!((area(&s.mesh) - area(&plane)).abs() < 1e-4 * area(&plane));
        // Conforming: every interior edge is shared by exactly two triangles
        // (a T-junction would leave an edge with one).
        let mut uses: HashMap<(u32, u32), usize> = HashMap::new();
        for t in &s.mesh.triangles {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                *uses.entry((a.min(b), a.max(b))).or_default() += 1;
            }
        }
        let boundary = uses.values().filter(|&&u| u == 1).count();
        assert!(uses.values().all(|&u| u <= 2));
        // The boundary of a square split to edges of at most 0.3: 4 sides of
        // length 2 in 8 pieces each.
        assert_eq!(boundary, 32, "{} boundary edges", boundary);
        // Winding kept: every face normal points up as the plane's.
        for (t, _) in s.mesh.triangles.iter().zip(0..) {
            let [a, b, c] = t.map(|v| s.mesh.positions[v as usize]);
            assert!((b - a).cross(c - a).z > 0.0);
        }
        assert!(s.geo_normals.iter().all(|n| (n.z - 1.0).abs() < 1e-5));
    }

    #[test]
    fn vertices_shared_by_two_materials_become_two_points() {
        let mut m = builtin::plane(1.0, 0.0, Material::default());
        m.materials.push(Material {
            base_color: [0.1, 0.2, 0.3],
            ..Material::default()
        });
        m.material_ids[1] = 1;
        let s = tessellate(&m, 10.0).unwrap();
        // Two triangles sharing a diagonal: 4 corners, 2 of them shared.
        assert_eq!(s.len(), 6);
        for (t, &mat) in s.mesh.triangles.iter().zip(&s.mesh.material_ids) {
            assert!(t.iter().all(|&v| s.point_materials[v as usize] == mat));
        }
    }

    #[test]
    fn a_part_wound_inside_out_is_turned_round_and_the_ground_is_not() {
        let c = Vec3::new(0.0, 0.0, 1.2);
        let mut ball = builtin::sphere(c, 0.8, 8, 12, Material::default());
        for t in &mut ball.triangles {
            t.swap(1, 2);
        }
        ball.normals.iter_mut().for_each(|n| *n = -*n);
        let mut m = builtin::plane(3.0, 0.2, Material::default());
        m.append(&ball);
        let s = tessellate(&m, 0.5).unwrap();
        for (i, p) in s.mesh.positions.iter().enumerate() {
            let n = s.mesh.normals[i];
            if (p.z - 0.2).abs() < 1e-6 && (p.truncate() - c.truncate()).length() > 0.9 {
                assert!(n.z > 0.99, "ground point {i} {p}: {n}");
            } else if ((*p - c).length() - 0.8).abs() < 1e-3 {
                assert!(n.dot((*p - c).normalize()) > 0.5, "ball point {i} {p}: {n}");
                assert!(s.geo_normals[i].dot(n) > 0.0);
            }
        }
    }

    #[test]
    fn bad_edge_lengths_are_refused() {
        let plane = builtin::plane(1.0, 0.0, Material::default());
        for e in [0.0, -1.0, f32::NAN, f32::INFINITY] {
            assert!(tessellate(&plane, e).is_err(), "{e}");
        }
        let e = tessellate(&plane, 1e-4).unwrap_err();
        assert!(e.to_string().contains("points"), "{e}");
    }
}
