//! A baked surface scene's points and latents in one file
//! ([`SURFACE_FILE`] in a baked folder): everything a frame from any camera
//! needs besides the networks — the tessellated mesh the primary rays trace,
//! each point's normals and material, and each point's latent through the
//! baked encoder. An engine loads it and the weights and renders without
//! the scene's source mesh, and without tracing anything but primary rays.
//!
//! Layout, little-endian: an 8-byte magic, the key of the scene it was
//! baked from, the tessellated mesh's geometry key, then points, triangles,
//! materials and latent width (u32 each), the maximum edge length (f32) and
//! a reserved u32; the scene's own camera (eye, target, vertical field of
//! view: 7 f32); then positions, smooth normals and geometric normals
//! (points × 3 f32 each), the points' materials (u32), the triangles
//! (3 u32 each), their materials (u32), the materials (6 f32 each: base
//! colour, roughness, metallic, specular), the latents (points × latent
//! f16), and an FNV-1a checksum of everything before it. Every length,
//! index and value is checked on reading; a file that passes is safe to
//! upload and trace.

use std::path::Path;

use glam::Vec3;
use half::f16;

use super::{Latents, fnv};
use crate::error::{Error, Result};
use crate::scene::bvh::geometry_key;
use crate::scene::mesh::{Material, Mesh};
use crate::scene::surface::{MAX_POINTS, SurfacePoints};
use crate::scene::{App, Camera};

/// The file's name inside a baked surface folder.
pub const SURFACE_FILE: &str = "surface.nbfsurf";

const MAGIC: &[u8; 8] = b"NBFSURF\x01";
const HEADER: usize = 48 + 28;
/// The most triangles a file may announce (a tessellation of
/// [`MAX_POINTS`] points has about twice as many).
const MAX_TRIANGLES: usize = 4 * MAX_POINTS;
const MAX_MATERIALS: usize = 1 << 16;
const MAX_LATENT: usize = 1 << 12;

/// A baked scene's surface: its points and one latent per point.
#[derive(Clone, Debug)]
pub struct BakedSurface {
    /// The key of the scene baked ([`super::scene_key`]).
    pub scene_key: u64,
    /// The scene's own camera: a first view for an engine.
    pub camera: Camera,
    /// The points, their normals and materials, and the tessellated mesh.
    pub surface: SurfacePoints,
    /// One DPI latent per point ([`super::surface::point_latents`]).
    pub latents: Latents,
}

/// Writes `b` to `path` (a temporary name, then a rename).
pub fn write_surface_file(path: &Path, b: &BakedSurface) -> Result<()> {
    let s = &b.surface;
    let m = &s.mesh;
    let points = s.len();
    if b.latents.target != App::Dpi || b.latents.index.len() != points {
        return Err(Error::arg(
            "surface file",
            format!("{} latents for {points} points", b.latents.index.len()),
        ));
    }
    let mut v = Vec::with_capacity(HEADER + points * 44 + m.triangles.len() * 16);
    v.extend_from_slice(MAGIC);
    v.extend_from_slice(&b.scene_key.to_le_bytes());
    v.extend_from_slice(&geometry_key(m).to_le_bytes());
    for n in [
        points,
        m.triangles.len(),
        m.materials.len(),
        b.latents.latent,
    ] {
        v.extend_from_slice(&(n as u32).to_le_bytes());
    }
    v.extend_from_slice(&s.max_edge.to_le_bytes());
    v.extend_from_slice(&0u32.to_le_bytes());
    let c = &b.camera;
    for x in [c.eye.to_array(), c.target.to_array()].concat() {
        v.extend_from_slice(&x.to_le_bytes());
    }
    v.extend_from_slice(&c.fov_y.to_le_bytes());
    for vecs in [&m.positions, &m.normals, &s.geo_normals] {
        for p in vecs.iter() {
            v.extend_from_slice(bytemuck::cast_slice(&p.to_array()));
        }
    }
    v.extend_from_slice(bytemuck::cast_slice(&s.point_materials));
    v.extend_from_slice(bytemuck::cast_slice(&m.triangles));
    v.extend_from_slice(bytemuck::cast_slice(&m.material_ids));
    for mat in &m.materials {
        let f = material_floats(mat);
        v.extend_from_slice(bytemuck::cast_slice(&f));
    }
    v.extend_from_slice(bytemuck::cast_slice(&b.latents.data));
    let mut h = crate::hash::FNV_OFFSET;
    fnv(&mut h, &v);
    v.extend_from_slice(&h.to_le_bytes());
    let tmp = path.with_extension(format!("tmp{}", std::process::id()));
    let r = std::fs::write(&tmp, &v).and_then(|_| std::fs::rename(&tmp, path));
    if r.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    r.map_err(Error::io(path))
}

fn material_floats(m: &Material) -> [f32; 6] {
    let c = m.base_color;
    [c[0], c[1], c[2], m.roughness, m.metallic, m.specular]
}

/// Reads what [`write_surface_file`] wrote.
pub fn read_surface_file(path: &Path) -> Result<BakedSurface> {
    let bytes = std::fs::read(path).map_err(Error::io(path))?;
    parse_surface_file(&bytes, path)
}

/// The counts of a file's header.
struct Counts {
    points: usize,
    triangles: usize,
    materials: usize,
    latent: usize,
}

impl Counts {
    /// The file's length these counts make (None: it overflows).
    fn bytes(&self) -> Option<usize> {
        let per_point = 3 * 12 + 4;
        let body = self
            .points
            .checked_mul(per_point)?
            .checked_add(self.triangles.checked_mul(16)?)?
            .checked_add(self.materials.checked_mul(24)?)?
            .checked_add(self.points.checked_mul(self.latent)?.checked_mul(2)?)?;
        body.checked_add(HEADER + 8)
    }
}

/// A surface file's bytes (`path` names it in errors): every length, index
/// and value checked before it is used.
pub fn parse_surface_file(b: &[u8], path: &Path) -> Result<BakedSurface> {
    let bad = |why: String| Error::BadFile {
        path: path.to_path_buf(),
        why: format!("{why} (bake the scene again with nbf bake --surface)"),
    };
    if b.len() < HEADER + 8 || &b[..8] != MAGIC {
        return Err(bad(
            "not an nbf surface file, or truncated before its header".into(),
        ));
    }
    let u64_at = |o: usize| u64::from_le_bytes(b[o..o + 8].try_into().expect("8 bytes"));
    let u32_at = |o: usize| u32::from_le_bytes(b[o..o + 4].try_into().expect("4 bytes")) as usize;
    let c = Counts {
        points: u32_at(24),
        triangles: u32_at(28),
        materials: u32_at(32),
        latent: u32_at(36),
    };
    let max_edge = f32::from_le_bytes(b[40..44].try_into().expect("4 bytes"));
    if c.points == 0
        || c.points > MAX_POINTS
        || c.triangles == 0
        || c.triangles > MAX_TRIANGLES
        || c.materials == 0
        || c.materials > MAX_MATERIALS
        || c.latent == 0
        || c.latent > MAX_LATENT
        || !(max_edge.is_finite() && max_edge > 0.0)
    {
        return Err(bad(format!(
            "a header of {} points, {} triangles, {} materials, latents of {} and edges up to {max_edge}: corrupt",
            c.points, c.triangles, c.materials, c.latent
        )));
    }
    let want = c
        .bytes()
        .ok_or_else(|| bad("the header's sizes overflow: corrupt".into()))?;
    if b.len() != want {
        return Err(bad(format!(
            "{} bytes where the header announces {want}: truncated or corrupt",
            b.len()
        )));
    }
    let mut h = crate::hash::FNV_OFFSET;
    fnv(&mut h, &b[..want - 8]);
    if h.to_le_bytes() != b[want - 8..] {
        return Err(bad("checksum mismatch: corrupt".into()));
    }
    let f32_at = |o: usize| f32::from_le_bytes(b[o..o + 4].try_into().expect("4 bytes"));
    let cam: Vec<f32> = (0..7).map(|i| f32_at(48 + 4 * i)).collect();
    let camera = Camera {
        eye: Vec3::from_slice(&cam[0..3]),
        target: Vec3::from_slice(&cam[3..6]),
        fov_y: cam[6],
    };
    if cam.iter().any(|x| !x.is_finite())
        || !(camera.fov_y > 0.0 && camera.fov_y < 180.0)
        || (camera.target - camera.eye).length() < 1e-6
    {
        return Err(bad("a camera that is not a view: corrupt".into()));
    }
    let (surface, latents) = parse_body(b, &c, max_edge).map_err(bad)?;
    if geometry_key(&surface.mesh) != u64_at(16) {
        return Err(bad(
            "the mesh does not match its geometry key: corrupt".into()
        ));
    }
    Ok(BakedSurface {
        scene_key: u64_at(8),
        camera,
        surface,
        latents,
    })
}

/// The arrays after the header, in the file's order, checked.
fn parse_body(
    b: &[u8],
    c: &Counts,
    max_edge: f32,
) -> std::result::Result<(SurfacePoints, Latents), String> {
    let mut at = HEADER;
    let mut take = |n: usize| {
        let s = &b[at..at + n];
        at += n;
        s
    };
    let vec3s = |s: &[u8]| -> Vec<Vec3> {
        let f: Vec<f32> = bytemuck::pod_collect_to_vec(s);
        f.chunks_exact(3).map(Vec3::from_slice).collect()
    };
    let p = c.points;
    let positions = vec3s(take(12 * p));
    let normals = vec3s(take(12 * p));
    let geo_normals = vec3s(take(12 * p));
    let point_materials: Vec<u32> = bytemuck::pod_collect_to_vec(take(4 * p));
    let triangles: Vec<[u32; 3]> = bytemuck::pod_collect_to_vec(take(12 * c.triangles));
    let material_ids: Vec<u32> = bytemuck::pod_collect_to_vec(take(4 * c.triangles));
    let mats: Vec<f32> = bytemuck::pod_collect_to_vec(take(24 * c.materials));
    let data: Vec<f16> = bytemuck::pod_collect_to_vec(take(2 * p * c.latent));
    let finite = |v: &[Vec3]| v.iter().all(|x| x.is_finite());
    if !finite(&positions) || !finite(&normals) || !finite(&geo_normals) {
        return Err("a position or normal that is not a finite number: corrupt".into());
    }
    let unit = |v: &[Vec3]| v.iter().all(|n| (n.length() - 1.0).abs() < 1e-3);
    if !unit(&normals) || !unit(&geo_normals) {
        return Err("a normal that is not of unit length: corrupt".into());
    }
    let m = c.materials as u32;
    if point_materials.iter().chain(&material_ids).any(|&i| i >= m) {
        return Err("a material index past the materials: corrupt".into());
    }
    if triangles.iter().flatten().any(|&i| i as usize >= p) {
        return Err("a triangle index past the points: corrupt".into());
    }
    if mats.iter().any(|x| !x.is_finite()) || data.iter().any(|x| !x.is_finite()) {
        return Err("a material or latent value that is not a finite number: corrupt".into());
    }
    let materials = mats
        .chunks_exact(6)
        .map(|f| Material {
            base_color: [f[0], f[1], f[2]],
            roughness: f[3],
            metallic: f[4],
            specular: f[5],
        })
        .collect();
    let mesh = Mesh {
        positions,
        normals,
        triangles,
        material_ids,
        materials,
    };
    let surface = SurfacePoints {
        mesh,
        geo_normals,
        point_materials,
        max_edge,
    };
    let latents = super::surface::point_latents(App::Dpi, p, c.latent, data);
    Ok((surface, latents))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn baked() -> BakedSurface {
        let scene = crate::scene::Scene::open("builtin:box").expect("builtin box");
        let surface = SurfacePoints::tessellate(&scene, Some(1.0)).expect("tessellates");
        let n = surface.len();
        let data = (0..n * 192)
            .map(|i| f16::from_f32((i % 97) as f32 * 0.01))
            .collect();
        BakedSurface {
            scene_key: super::super::scene_key(&scene),
            camera: scene.camera,
            latents: super::super::surface::point_latents(App::Dpi, n, 192, data),
            surface,
        }
    }

    #[test]
    fn a_written_file_reads_back_exactly() {
        let b = baked();
        let dir = std::env::temp_dir().join(format!("nbf-surface-file-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let path = dir.join(SURFACE_FILE);
        write_surface_file(&path, &b).expect("writes");
        let r = read_surface_file(&path).expect("reads");
        assert_eq!(r.scene_key, b.scene_key);
        assert_eq!(r.camera, b.camera);
        assert_eq!(r.latents, b.latents);
        assert_eq!(r.surface.mesh.positions, b.surface.mesh.positions);
        assert_eq!(r.surface.mesh.normals, b.surface.mesh.normals);
        assert_eq!(r.surface.mesh.triangles, b.surface.mesh.triangles);
        assert_eq!(r.surface.mesh.material_ids, b.surface.mesh.material_ids);
        assert_eq!(r.surface.mesh.materials, b.surface.mesh.materials);
        assert_eq!(r.surface.geo_normals, b.surface.geo_normals);
        assert_eq!(r.surface.point_materials, b.surface.point_materials);
        assert_eq!(r.surface.max_edge, b.surface.max_edge);
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// The fuzz corpus's seed, written by fuzz/make-seeds.sh from the
    /// layout in this module's documentation alone, reads as what it holds.
    #[test]
    fn a_file_made_from_the_documented_layout_reads() {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/corpus/surface/triangle.nbfsurf");
        let b = read_surface_file(&p).expect("the seed reads");
        assert_eq!((b.surface.len(), b.surface.mesh.triangles.len()), (3, 1));
        assert_eq!(b.scene_key, 0x1234);
        assert_eq!(b.camera.fov_y, 40.0);
        assert!(b.latents.data.iter().all(|&x| x == f16::from_f32(0.25)));
    }

    #[test]
    fn damaged_files_are_refused_naming_the_file() {
        let b = baked();
        let dir = std::env::temp_dir().join(format!("nbf-surface-bad-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let path = dir.join(SURFACE_FILE);
        write_surface_file(&path, &b).expect("writes");
        let good = std::fs::read(&path).expect("reads");
        let mut flipped = good.clone();
        flipped[HEADER + 5] ^= 0x40;
        let mut big_count = good.clone();
        big_count[24..28].copy_from_slice(&u32::MAX.to_le_bytes());
        let cases: [(&[u8], &str); 4] = [
            (&good[..good.len() - 3], "truncated"),
            (&flipped, "checksum"),
            (&big_count, "corrupt"),
            (
                b"not a surface file at all, just text",
                "not an nbf surface file",
            ),
        ];
        for (bytes, why) in cases {
            let e = parse_surface_file(bytes, &path)
                .expect_err("refused")
                .to_string();
            assert!(e.contains(why) && e.contains(SURFACE_FILE), "{e}");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
