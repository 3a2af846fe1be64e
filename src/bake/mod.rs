//! Scene bake: the paper's per-scene regime. The shipped networks are
//! general; the paper's renders come from networks fine-tuned on the scene
//! shown (a sample of its pixels and the lights it is lit by, the lights then
//! rotated at run time). A bake does that for one view:
//!
//! 1. the view's per-pixel latents come from the precompute (through its
//!    cache), by the frozen encoder the render uses, so the baked head sees
//!    exactly the latents a frame will feed it;
//! 2. each light is rotated about the up axis to a set of training angles
//!    (0° among them) and a set of held-out angles; its latent at each angle
//!    is what a frame computes — E(L) unrotated, the rotation net's
//!    R(E(L), α) otherwise, by the same kernels — so the head learns to read
//!    the rotation net's outputs, errors included;
//! 3. the targets ∫ L_α·T (DPI) or ∫ L_α·V·B (TPI) of the training pixels and
//!    a sample of the others under every rotated light come from one tracing pass over the view's maps
//!    (one matrix product per channel and batch; no map outlives its batch);
//! 4. the DPI or TPI head trains, by default beside the last layer of the
//!    pixels' encoder (AdamW from the starting weights, the per-channel
//!    relative L1 of training), on random pairs of training pixels (a
//!    seeded sample, `train_fraction` of the valid pixels without
//!    replacement, a `cover` share of it chosen to cover the latent space)
//!    × training rotations, within a wall-clock budget, half of each
//!    step's pixels paired with a training pixel near it in the view whose
//!    error the loss pulls its own towards (SSIM punishes speckle); one
//!    gain per output channel, fitted on the randomly drawn training
//!    pixels, ends it;
//! 5. the folder gets all five networks (the baked head, the others as they
//!    were), so `Models::load` opens it, and `bake.json`: the scene, view,
//!    lights, angles, steps, wall time and the error before and after on
//!    held-out pixels and held-out rotations.
//!
//! Interrupted work resumes: the traced data and a checkpoint (parameters,
//! Adam moments, RNG, the seconds spent) live in `DIR/.bake/`, each file
//! written to a temporary name and renamed; rerunning with the same
//! arguments continues where it stopped, and a larger budget trains on.
//! Weights files are written the same way, the manifest last.

use std::path::Path;

use crate::error::{Error, Result};
use crate::precompute::{self, App};
use crate::scene::Scene;

#[cfg(feature = "train")]
mod train;
#[cfg(feature = "train")]
pub use train::*;

/// The manifest a bake writes into its folder.
pub const MANIFEST: &str = "bake.json";
/// The folder of a bake's resumable state inside its output folder.
pub const STATE: &str = ".bake";

/// The scene and application a baked folder was made for, from its manifest.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BakedFor {
    pub scene: String,
    pub scene_key: u64,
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
    let scene = json_str(&text, "scene").ok_or_else(|| bad("no scene"))?;
    let scene_key = json_str(&text, "scene_key")
        .and_then(|k| u64::from_str_radix(&k, 16).ok())
        .ok_or_else(|| bad("no scene_key"))?;
    let app = json_str(&text, "app")
        .and_then(|a| App::parse(&a))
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

/// `"key":"value"` of a flat JSON text.
fn json_str(text: &str, key: &str) -> Option<String> {
    let k = format!("\"{key}\":\"");
    let rest = &text[text.find(&k)? + k.len()..];
    Some(rest[..rest.find('"')?].to_string())
}
