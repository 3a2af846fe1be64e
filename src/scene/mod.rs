//! Scenes: meshes, materials, the camera, and the BVH the traversal kernels
//! read (built on the CPU with obvhs, flattened to nbf's GPU layout).

pub mod brdf;
pub mod builtin;
pub mod bvh;
pub mod camera;
pub mod mesh;
pub mod surface;

pub use bvh::SceneBvh;
pub use camera::Camera;
pub use mesh::{Material, Mesh, MeshReport};

use crate::error::{Error, Result};

/// Which function of ω a per-pixel map holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum MapKind {
    /// T(ω) = V(ω)·max(0, n·ω)·albedo/π (RGB): what DPI integrates against the light.
    Transport,
    /// V(ω) in all three channels (TPI's visibility).
    Visibility,
    /// f_r(ω, ω_o)·max(0, n·ω) of the principled BRDF subset (TPI's BRDF slice).
    Brdf,
}

/// The application a view is shaded by: what its pixels' maps are, which
/// network shades them, and what the latents of a precompute are for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum App {
    /// Diffuse shading with all-frequency shadows: one map per pixel (the
    /// transport), the double product integral.
    Dpi,
    /// Glossy relighting from a fixed view: two maps per pixel (visibility,
    /// then the BRDF slice), the triple product integral.
    Tpi,
}

impl App {
    /// The maps of one pixel, in the order the latents and networks take them.
    pub fn kinds(self) -> &'static [MapKind] {
        match self {
            App::Dpi => &[MapKind::Transport],
            App::Tpi => &[MapKind::Visibility, MapKind::Brdf],
        }
    }
    /// The code cache files store.
    pub(crate) fn code(self) -> u32 {
        match self {
            App::Dpi => 0,
            App::Tpi => 1,
        }
    }
    /// `dpi` or `tpi` (any case).
    pub fn parse(s: &str) -> Option<App> {
        match s.to_ascii_lowercase().as_str() {
            "dpi" => Some(App::Dpi),
            "tpi" => Some(App::Tpi),
            _ => None,
        }
    }
    /// `dpi` or `tpi`.
    pub fn name(self) -> &'static str {
        match self {
            App::Dpi => "dpi",
            App::Tpi => "tpi",
        }
    }
}

/// The up axis of a mesh file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Up {
    /// Y up (most OBJ and PLY exporters).
    Y,
    /// Z up (nbf's own).
    Z,
}

/// A scene: its mesh and the camera it is seen from.
///
/// The scene keeps its BVH once built ([`Scene::bvh`]), so the passes that
/// trace it (the G-buffer, the precompute, the ground truth, training data)
/// share one.
#[derive(Clone, Debug)]
pub struct Scene {
    /// `builtin:NAME` or the mesh file's path.
    pub name: String,
    /// The geometry, ground plane included.
    pub mesh: Mesh,
    /// The default camera framing the objects.
    pub camera: Camera,
    /// What loading dropped or repaired.
    pub report: MeshReport,
    bvh: BvhCache,
}

/// The BVH a scene built last, shared by clones of the scene.
#[derive(Default)]
struct BvhCache(std::sync::Mutex<Option<std::sync::Arc<bvh::SceneBvh>>>);

impl std::fmt::Debug for BvhCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let built = self.0.lock().map(|b| b.is_some()).unwrap_or(false);
        write!(f, "BvhCache {{ built: {built} }}")
    }
}

impl Clone for BvhCache {
    fn clone(&self) -> BvhCache {
        let held = self.0.lock().unwrap_or_else(|e| e.into_inner()).clone();
        BvhCache(std::sync::Mutex::new(held))
    }
}

impl Scene {
    /// `builtin:teapot` / `builtin:glossy` / `builtin:sphere` / `builtin:box`, or a mesh file
    /// (.obj or .ply, on a ground plane under it), framed by the default camera.
    pub fn open(spec: &str) -> Result<Scene> {
        Scene::open_up(spec, Up::Z)
    }

    /// [`Scene::open`] for a mesh file whose up axis is `up` (most OBJ/PLY
    /// exporters write y up; nbf's scenes are z up): the object is turned to
    /// z up before it is stood on the ground. Built-in scenes are z up.
    pub fn open_up(spec: &str, up: Up) -> Result<Scene> {
        let path = std::path::Path::new(spec);
        let (mesh, camera, report) = match spec.strip_prefix("builtin:") {
            Some(name) => {
                let (mesh, camera) = builtin::scene(name).ok_or_else(|| Error::BadFile {
                    path: path.to_path_buf(),
                    why: format!(
                        "no built-in scene {name:?}; the built-in scenes are {}",
                        builtin::NAMES.map(|n| format!("builtin:{n}")).join(", ")
                    ),
                })?;
                let (mesh, report) = mesh.finish(path, MeshReport::default())?;
                (mesh, camera, report)
            }
            None => {
                let (mut m, report) = Mesh::load(path)?;
                if up == Up::Y {
                    // A quarter turn about x: y → z, z → −y (right-handed).
                    let turn = |v: glam::Vec3| glam::Vec3::new(v.x, -v.z, v.y);
                    m.positions.iter_mut().for_each(|p| *p = turn(*p));
                    m.normals.iter_mut().for_each(|n| *n = turn(*n));
                }
                // Stand the object on a ground plane at its lowest point.
                let (lo, hi) = m.bounds();
                let half = 2.0 * (hi - lo).max_element().max(1e-3);
                let mut scene = builtin::plane(
                    half,
                    lo.z,
                    Material {
                        base_color: [0.7, 0.7, 0.7],
                        ..Material::default()
                    },
                );
                scene.append(&m);
                (scene, Camera::framing(lo, hi), report)
            }
        };
        Ok(Scene::new(spec.to_string(), mesh, camera, report))
    }

    /// A scene of `mesh` seen by `camera`; `report` says what loading the
    /// mesh repaired.
    pub fn new(name: String, mesh: Mesh, camera: Camera, report: MeshReport) -> Scene {
        Scene {
            name,
            mesh,
            camera,
            report,
            bvh: BvhCache::default(),
        }
    }

    /// The scene's BVH: built on first use, then shared, and built again
    /// only if the mesh's geometry has changed since ([`bvh::geometry_key`]).
    pub fn bvh(&self) -> std::sync::Arc<bvh::SceneBvh> {
        let key = bvh::geometry_key(&self.mesh);
        let mut held = self.bvh.0.lock().unwrap_or_else(|e| e.into_inner());
        match &*held {
            Some(b) if b.key == key => b.clone(),
            _ => {
                let b = std::sync::Arc::new(bvh::SceneBvh::build(&self.mesh));
                *held = Some(b.clone());
                b
            }
        }
    }
}

impl Scene {
    /// The application the scene needs: DPI when every triangle's material
    /// is diffuse (the cosine-weighted transport is all there is to shade),
    /// TPI (visibility × BRDF slice, fixed view) otherwise.
    pub fn app(&self) -> App {
        let glossy = self
            .mesh
            .material_ids
            .iter()
            .any(|&m| !self.mesh.materials[m as usize].is_diffuse());
        if glossy { App::Tpi } else { App::Dpi }
    }

    /// Gives every triangle but the ground plane's (the first two, in every
    /// scene [`Scene::open`] makes) the material `m`.
    pub fn set_object_material(&mut self, m: Material) {
        let id = self.mesh.materials.len() as u32;
        self.mesh.materials.push(m);
        for t in self.mesh.material_ids.iter_mut().skip(2) {
            *t = id;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn y_up_meshes_are_turned_to_z_up() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("tall.obj");
        // A thin tall triangle along +y (y up: it stands), normal +z.
        std::fs::write(
            &p,
            "v 0 0 0\nv 1 0 0\nv 0 3 0\nvn 0 0 1\nf 1//1 2//1 3//1\n",
        )
        .unwrap();
        let spec = p.to_str().unwrap();
        let z = Scene::open(spec).unwrap();
        let y = Scene::open_up(spec, Up::Y).unwrap();
        // The object is after the ground's 4 vertices.
        let height = |s: &Scene| {
            let zs = s.mesh.positions[4..].iter().map(|v| v.z);
            zs.clone().fold(f32::MIN, f32::max) - zs.fold(f32::MAX, f32::min)
        };
        assert_eq!(height(&z), 0.0, "as written, z up: flat");
        assert!((height(&y) - 3.0).abs() < 1e-6, "turned: 3 tall");
        let n = y.mesh.normals[4];
        assert!((n - glam::Vec3::new(0.0, -1.0, 0.0)).length() < 1e-6, "{n}");
        assert_eq!(y.app(), App::Dpi, "no .mtl: diffuse");
    }
}
