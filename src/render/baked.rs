//! Baked folders: a weights folder that `nbf bake` (the training crate's
//! `bake`) fine-tuned for one scene carries `bake.json`, naming the scene and
//! application it was made for. Loading such a folder for another scene is
//! refused here, since a bake is worse than the shipped networks anywhere
//! but on its own scene.
//!
//! A folder baked on the scene's surface (`nbf bake --surface`) also holds
//! its points and their latents ([`SURFACE_FILE`]): a complete scene for
//! any camera, which an engine opens as a [`BakedScene`] without the
//! scene's source mesh.

use std::path::Path;

use crate::error::{Error, Result};
use crate::kernels::{Precision, Rows};
use crate::nn::models::Models;
use crate::precompute::surface_file::{BakedSurface, SURFACE_FILE, read_surface_file};
use crate::precompute::{self, App};
use crate::render::surface::{ShadeMode, SurfaceShading};
use crate::scene::{Camera, Scene};
use crate::sphere::octahedral::SphericalMap;
use crate::vk::Context;

/// The manifest a bake writes into its folder.
pub const MANIFEST: &str = "bake.json";
/// The folder of a bake's resumable state inside its output folder.
pub const STATE: &str = ".bake";

/// The scene and application a baked folder was made for, from its manifest.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BakedFor {
    /// The scene's name.
    pub scene: String,
    /// The scene's key ([`crate::precompute::scene_key`]).
    pub scene_key: u64,
    /// The application baked.
    pub app: App,
    /// Baked on the scene's surface points: the folder holds them and
    /// their latents ([`SURFACE_FILE`]) and serves any camera.
    pub surface: bool,
}

/// Reads `DIR/bake.json` when there is one (None: not a baked folder).
pub fn baked_for(dir: &Path) -> Result<Option<BakedFor>> {
    let p = dir.join(MANIFEST);
    let text = match std::fs::read_to_string(&p) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(source) => return Err(Error::Io { path: p, source }),
    };
    let bad = |why: &str| Error::BadFile {
        path: p.clone(),
        why: format!("{why}: not a bake manifest (rerun nbf bake)"),
    };
    let json: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| bad(&format!("not JSON ({e})")))?;
    let field = |key: &str| json.get(key).and_then(|v| v.as_str());
    let scene = field("scene").ok_or_else(|| bad("no scene"))?.to_string();
    let scene_key = field("scene_key")
        .and_then(|k| u64::from_str_radix(k, 16).ok())
        .ok_or_else(|| bad("no scene_key"))?;
    let app = field("app")
        .and_then(App::parse)
        .ok_or_else(|| bad("no app"))?;
    let surface = match field("samples") {
        None | Some("view") => false,
        Some("surface") => true,
        Some(other) => return Err(bad(&format!("samples \"{other}\""))),
    };
    Ok(Some(BakedFor {
        scene,
        scene_key,
        app,
        surface,
    }))
}

/// Refuses a baked folder for a scene or application it was not baked for
/// (a bake fits one scene's pixels and lights; elsewhere it is simply worse
/// than the shipped networks, so its use there is a mistake worth naming).
pub fn check_baked_for(dir: &Path, scene: &Scene, app: App) -> Result<()> {
    if let Some(b) = baked_for(dir)?
        && (b.scene_key != precompute::scene_key(scene) || b.app != app)
    {
        return Err(Error::BadFile {
            path: dir.join(MANIFEST),
            why: format!(
                "these weights were baked for {} ({}), not for {} ({}): bake this scene with nbf bake, or use the shipped weights",
                b.scene,
                b.app.name(),
                scene.name,
                app.name()
            ),
        });
    }
    Ok(())
}

/// The surface points and latents of a folder baked on a scene's surface
/// (`nbf bake --surface`), checked against its manifest and, when given,
/// against `scene`: an error naming the file for a folder that is not a
/// surface bake, a damaged or missing surface file, or one of another scene.
pub fn load_baked_surface(dir: &Path, scene: Option<&Scene>) -> Result<BakedSurface> {
    let manifest = dir.join(MANIFEST);
    let b = baked_for(dir)?.ok_or_else(|| Error::BadFile {
        path: manifest.clone(),
        why: "missing: the folder is not a baked scene (bake one with nbf bake --surface)".into(),
    })?;
    if !b.surface {
        return Err(Error::BadFile {
            path: manifest,
            why: format!(
                "the folder was baked on one view of {}, not on its surface: it holds no surface points (bake with nbf bake --surface)",
                b.scene
            ),
        });
    }
    let path = dir.join(SURFACE_FILE);
    let s = read_surface_file(&path)?;
    let mismatch = |of: &str| Error::BadFile {
        path: path.clone(),
        why: format!(
            "its points are of another scene than {of}: the folder is mixed up (bake it again)"
        ),
    };
    if s.scene_key != b.scene_key {
        return Err(mismatch(&format!("the manifest's ({})", b.scene)));
    }
    if let Some(scene) = scene {
        check_baked_for(dir, scene, App::Dpi)?;
        if s.scene_key != precompute::scene_key(scene) {
            return Err(mismatch(&scene.name));
        }
    }
    Ok(s)
}

/// A scene baked on its surface, as an engine holds it: the baked networks,
/// the points' latents on the device, the tessellated mesh the primary rays
/// trace, and the buffers of frames of one size. Per frame one call,
/// [`BakedScene::record_frame`], records everything into the engine's
/// command buffer for a camera and a light rotation; nothing is read back
/// to the host between a light change and its frame, or inside a frame.
///
/// Threads: `Send + Sync`; `set_light` and `record_frame` take `&mut self`.
pub struct BakedScene {
    shading: SurfaceShading,
    points: usize,
    triangles: usize,
    bounds: (glam::Vec3, glam::Vec3),
    camera: Camera,
}

impl BakedScene {
    /// The baked folder `dir` (`nbf bake --surface`): its networks and its
    /// points, for frames of `size` in `precision`, shaded per point
    /// ([`ShadeMode::Points`]: a frame in which only the camera moved runs
    /// no network) or per pixel.
    pub fn open(
        ctx: &Context,
        dir: &Path,
        size: (u32, u32),
        precision: Precision,
        mode: ShadeMode,
    ) -> Result<BakedScene> {
        let models = Models::load(dir)?;
        let baked = load_baked_surface(dir, None)?;
        Self::new(ctx, &models, &baked, size, precision, mode)
    }

    /// A baked scene from networks and surface points already in memory
    /// (`baked` made with `models`' pixel encoder).
    pub fn new(
        ctx: &Context,
        models: &Models,
        baked: &BakedSurface,
        size: (u32, u32),
        precision: Precision,
        mode: ShadeMode,
    ) -> Result<BakedScene> {
        let s = &baked.surface;
        Ok(BakedScene {
            shading: SurfaceShading::new(ctx, models, s, &baked.latents, mode, size, precision)?,
            points: s.len(),
            triangles: s.mesh.triangles.len(),
            bounds: s.mesh.bounds(),
            camera: baked.camera,
        })
    }

    /// Sets a new light: its map and features are uploaded now; its
    /// encoding is recorded into the next frame's command buffer.
    pub fn set_light(&mut self, ctx: &Context, light: &SphericalMap) -> Result<()> {
        self.shading.light_mut().upload(ctx, light)
    }

    /// Records the frame seen by `camera` under the light rotated by `r6`
    /// (None: unrotated) into `rec` (see [`SurfaceShading::record`] for what
    /// runs and the caller's barriers); the image lands in
    /// [`BakedScene::rgb_rows`].
    pub fn record_frame(
        &mut self,
        rec: &mut crate::vk::Recorder<'_>,
        camera: &Camera,
        r6: Option<[f32; 6]>,
    ) -> Result<()> {
        self.shading.record(rec, camera, r6)
    }

    /// The frame's image on the device: one RGB row per pixel, raster order,
    /// in units of the normalised light ([`BakedScene::light_scale`]).
    pub fn rgb_rows(&self) -> &Rows {
        self.shading.rgb_rows()
    }

    /// The factors the current light was divided by, per channel: the
    /// image's values times these are in the light's own units.
    pub fn light_scale(&self) -> [f64; 3] {
        self.shading.light_scale()
    }

    /// The last frame's RGB per pixel in the light's units, read back (after
    /// the frame's work has completed).
    pub fn read_rgb(&self, ctx: &Context) -> Result<crate::render::shading::PixelValues> {
        self.shading.read_rgb(ctx)
    }

    /// The surface points and the tessellated mesh's triangles.
    pub fn size(&self) -> (usize, usize) {
        (self.points, self.triangles)
    }

    /// The camera of the scene it was baked from: a first view.
    pub fn camera(&self) -> Camera {
        self.camera
    }

    /// The scene's bounding box, ground included.
    pub fn bounds(&self) -> (glam::Vec3, glam::Vec3) {
        self.bounds
    }
}
