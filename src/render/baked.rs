//! Baked folders: a weights folder that `nbf bake` (the training crate's
//! `bake`) fine-tuned for one scene carries `bake.json`, naming the scene and
//! application it was made for. Loading such a folder for another scene is
//! refused here, since a bake is worse than the shipped networks anywhere
//! but on its own scene.

use std::path::Path;

use crate::error::{Error, Result};
use crate::precompute::{self, App};
use crate::scene::Scene;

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
    Ok(Some(BakedFor {
        scene,
        scene_key,
        app,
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
