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
//!    × training rotations, for a count of steps, half of each
//!    step's pixels paired with a training pixel near it in the view whose
//!    error the loss pulls its own towards (SSIM punishes speckle); one
//!    gain per output channel, fitted on the randomly drawn training
//!    pixels, ends it;
//! 5. the folder gets all five networks (the baked head, the others as they
//!    were), so `Models::load` opens it, and `bake.json`: the scene, view,
//!    lights, angles, steps, wall time and the error before and after on
//!    held-out pixels and held-out rotations.
//!
//! A surface bake ([`BakeSamples::Surface`]) traces every point's map once,
//! and that one pass gives all it needs: the targets of every point under
//! every rotated light (so any share of the points can train), the frozen
//! front of the pixels' encoder run on each map, and from those features
//! the starting latents and, after training, the folder's latents through
//! the baked encoder. No map is traced twice and none outlives its batch.
//!
//! Interrupted work resumes: the traced data and a checkpoint (parameters,
//! Adam moments, RNG, the seconds spent) live in `DIR/.bake/`, each file
//! written to a temporary name and renamed; rerunning with the same
//! arguments continues where it stopped and, since the schedule follows the
//! step count, ends with the weights an uninterrupted bake makes; more
//! steps train on. Weights files are written the same way, the manifest
//! last.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::time::Instant;

use candle_core::{DType, Device, Tensor};

use crate::data::Rng;
use crate::dense::{
    DenseInput, DenseLoss, DenseTrainer, interpolated_loss_gradient, loss_gradient,
    pair_loss_gradient,
};
use crate::model::relative_l1;
use crate::tail::EncoderTail;
use crate::{TrainMlp, manifest_text};
use nbf::error::{Error, Result};
use nbf::hash::fnv1a as fnv;
use nbf::kernels::Precision;
use nbf::kernels::encoder::Encoder;
use nbf::nn::models::{Models, PIXEL_ENCODER_FILE};
use nbf::nn::{ConvWeights, MlpSpec, MlpWeights, WeightsDtype};
use nbf::precompute::surface::{InteriorSample, interior_records, point_latents, point_records};
use nbf::precompute::surface_file::{BakedSurface, SURFACE_FILE, write_surface_file};
use nbf::precompute::{self, App, Latents, PrecomputeOptions, PrecomputeStats};
use nbf::render::baked::{MANIFEST, STATE, check_baked_for};
use nbf::render::shading::{self, NeuralShading};
use nbf::scene::Scene;
use nbf::scene::bvh::geometry_key;
use nbf::scene::surface::SurfacePoints;
use nbf::sphere::octahedral::{SphericalMap, texel_solid_angle};
use nbf::vk::Context;

/// One light of a bake: its name (the `--env` it came from) and its map at
/// the encoder's resolution, in its own units (the bake normalises it by
/// the rule a frame uses).
#[derive(Clone, Debug)]
pub struct BakeLight {
    pub name: String,
    pub map: SphericalMap,
}

/// The default steps of a DPI bake.
pub const DPI_STEPS: usize = 14_000;
/// The default steps of a TPI bake (its head reads one more latent per pixel).
pub const TPI_STEPS: usize = 10_000;

/// A step draws one interior sample per this many point rows (each sample
/// adds three rows, its triangle's corners).
const INTERIOR_SHARE: usize = 16;

/// Batch rows per distinct pixel in a step that trains the encoder tail.
const TAIL_ROWS_PER_PIXEL: usize = 4;

/// What a bake samples and trains on.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum BakeSamples {
    /// The valid pixels of the scene's view at `width` × `height`.
    View,
    /// The scene's surface points ([`SurfacePoints`]), tessellated to edges
    /// of at most `max_edge` (None: the default); DPI only. The folder
    /// gets the points and their latents ([`SURFACE_FILE`]) and serves
    /// every camera.
    Surface { max_edge: Option<f32> },
}

/// What to bake and how.
#[derive(Clone, Debug)]
pub struct BakeOptions {
    pub app: App,
    /// Pixels of a view, or surface points.
    pub samples: BakeSamples,
    /// The view's size (view bakes only).
    pub width: u32,
    pub height: u32,
    /// Share of the valid pixels the head trains on (the rest are held out).
    pub train_fraction: f64,
    /// The most samples trained on (None: `train_fraction` of them): the
    /// targets' tracing, inside the budget, grows with the sample, and a
    /// large mesh's surface has many times a view's pixels.
    pub max_train: Option<usize>,
    /// Share of those training pixels chosen to cover the pixels' latent
    /// space (k-centre on the starting encoder's latents) rather than at
    /// random: [`split_pixels_covering`].
    pub cover: f64,
    /// Weight of the neighbour term of the loss: pairs of training pixels
    /// within `smooth_radius` of each other in the view, at one angle,
    /// whose errors are pulled together ([`pair_loss_gradient`]). SSIM,
    /// which the frame is scored by, punishes an error that changes from
    /// pixel to pixel far more than a smooth one of the same size. 0: off.
    pub smooth: f64,
    /// The neighbours' window half-width in pixels.
    pub smooth_radius: usize,
    /// Positions inside the surface's triangles whose ground truth a
    /// surface bake traces (seeded, area-weighted, in triangles whose three
    /// corners all train; 0: none). The loss then also charges, at each, the
    /// colour a frame interpolates there from the corners' outputs against
    /// the truth: frames are drawn from interpolated points, so the corners
    /// are fitted for the triangle's inside, not only for themselves.
    pub interior: usize,
    /// Weight of the interpolated term against the points' own relative L1.
    pub interior_weight: f64,
    /// Held-out pixels the bake traces targets for, a seeded sample of the
    /// rest (validation only: the tracing pass is most of a bake's fixed
    /// cost, and a few thousand pixels measure the held-out error well).
    pub held_out_sample: usize,
    /// Training angles per light about the up axis (0° is one of them).
    pub rotations: usize,
    /// Held-out angles per light (validation only).
    pub held_out_rotations: usize,
    /// Training steps: the bake's budget, and the length of its learning
    /// rate's schedule. A count of steps rather than seconds, so that one
    /// command trains the same steps, and bakes the same weights, on any
    /// machine; the time it took is reported beside it.
    pub steps: usize,
    /// An optional wall-clock cap in seconds on the targets and the
    /// training: the bake stops at whichever of `steps` and the cap comes
    /// first (the schedule then follows the larger share spent), so a
    /// capped bake depends on the machine's speed.
    pub budget_s: Option<f64>,
    /// Set (from another thread: a Ctrl-C handler, an engine's UI) to stop
    /// the bake at the next step: the state is checkpointed and
    /// [`bake`] returns an error saying so; a rerun with the same arguments
    /// resumes, and ends with the weights an uninterrupted bake makes.
    pub cancel: Option<std::sync::Arc<std::sync::atomic::AtomicBool>>,
    /// Pairs per step.
    pub batch: usize,
    /// Starting learning rate (cosine decay to a tenth over the budget).
    pub lr: f64,
    pub seed: u64,
    /// The precision of the per-pixel latents: the render's.
    pub precision: Precision,
    /// The latent cache (None: no cache).
    pub cache_dir: Option<PathBuf>,
    /// Where the weights, the manifest and the state go.
    pub out: PathBuf,
    /// The starting weights' name in the manifest ("shipped" or a folder).
    pub base: String,
    /// Also fine-tune the last layer of the pixels' encoder (the lights
    /// keep theirs): the folder gets its own pixel encoder. On by default:
    /// at an equal budget it lowers the held-out error of every bake
    /// measured (docs/training.md, "Scene bake").
    pub encoder_tail: bool,
    /// After the training, each surface point's latent fitted to its own
    /// targets under the training angles with the head fixed
    /// ([`crate::refine`]; `steps` 0: the latents stay the encoder's).
    pub refine: crate::refine::RefineSettings,
}

impl BakeOptions {
    /// The defaults for `app` into `out`: 128×128, 30 % of the pixels (2,048
    /// of the rest held out for validation), 24 training and 8 held-out
    /// angles, 1024 pairs per step, lr 3e-3, [`DPI_STEPS`] or [`TPI_STEPS`]
    /// steps and no wall-clock cap.
    pub fn new(app: App, out: &Path) -> BakeOptions {
        BakeOptions {
            app,
            samples: BakeSamples::View,
            width: 128,
            height: 128,
            train_fraction: 0.3,
            max_train: None,
            cover: 0.3,
            smooth: 10.0,
            smooth_radius: 3,
            held_out_sample: 2048,
            interior: 0,
            interior_weight: 1.0,
            rotations: 24,
            held_out_rotations: 8,
            steps: match app {
                App::Dpi => DPI_STEPS,
                App::Tpi => TPI_STEPS,
            },
            budget_s: None,
            cancel: None,
            batch: 1024,
            lr: 3e-3,
            seed: 1,
            precision: Precision::F16Storage,
            cache_dir: None,
            out: out.to_path_buf(),
            base: "shipped".into(),
            encoder_tail: true,
            refine: crate::refine::RefineSettings::default(),
        }
    }
}

/// What a bake reports while it runs.
#[derive(Clone, Debug)]
pub enum Progress {
    /// Tracing and encoding the view's latents (skipped when they are
    /// cached): pixels done of all, rays traced.
    Latents { done: usize, all: usize, rays: u64 },
    /// Tracing the view's maps for the targets: pixels done of all.
    Targets { done: usize, all: usize },
    /// Tracing every surface point's maps once (a surface bake): the
    /// targets, the encoder's features and the points' latents come from
    /// this one pass. Points done of all.
    Points { done: usize, all: usize },
    /// Tracing the positions inside triangles of a surface bake's
    /// interpolated term: samples done of all.
    Interior { done: usize, all: usize },
    /// One training step of `steps`: seconds spent (targets included), and
    /// the wall-clock cap when one was given.
    Step {
        step: usize,
        steps: usize,
        spent_s: f64,
        budget_s: Option<f64>,
        loss: f32,
        /// Relative error on held-out pixels (NaN when not measured now).
        val: f32,
    },
    /// Refining the surface points' latents: points done of all.
    Refine { done: usize, all: usize },
    /// The state on disk was picked up.
    Resumed { step: usize, spent_s: f64 },
}

/// Mean relative error |x − y| / (|y| + 0.01) and the per-channel ratio
/// Σ prediction / Σ target of one validation set.
#[derive(Clone, Copy, Debug, Default)]
pub struct SetError {
    pub rel: f32,
    pub ratio: [f32; 3],
}

/// The errors of a head on the bake's three pair sets.
#[derive(Clone, Copy, Debug, Default)]
pub struct BakeErrors {
    /// Training pixels × training angles.
    pub train: SetError,
    /// Held-out pixels × training angles.
    pub held_out_pixels: SetError,
    /// Held-out pixels × held-out angles.
    pub held_out_rotations: SetError,
}

/// What a bake did.
#[derive(Clone, Debug)]
pub struct BakeReport {
    pub out: PathBuf,
    pub head: &'static str,
    pub valid_pixels: usize,
    pub train_pixels: usize,
    /// The held-out pixels validated on (a sample of the rest).
    pub held_out_pixels: usize,
    pub steps: usize,
    /// Seconds spent on the targets and on training (all runs of a resumed bake).
    pub targets_s: f64,
    pub train_s: f64,
    /// Seconds refining the points' latents (0 without refinement).
    pub refine_s: f64,
    pub before: BakeErrors,
    /// After the training, with the latents of the baked encoder.
    pub after: BakeErrors,
    /// With the refined latents the folder holds (a surface bake with
    /// refinement steps). Every point is refined against its own targets
    /// under the training angles, so here the held-out points are held out
    /// from the training of the head only; the held-out angles stay unseen.
    pub refined: Option<BakeErrors>,
    pub precompute: PrecomputeStats,
    /// The state was resumed (an earlier run had stopped).
    pub resumed: bool,
    /// A surface bake's points and the final precompute of their latents.
    pub surface: Option<SurfaceReport>,
}

/// What a surface bake wrote besides the weights.
#[derive(Clone, Debug)]
pub struct SurfaceReport {
    pub points: usize,
    pub triangles: usize,
    pub max_edge: f32,
}

fn candle(what: &Path) -> impl FnOnce(candle_core::Error) -> Error + '_ {
    move |e| Error::BadFile {
        path: what.to_path_buf(),
        why: e.to_string(),
    }
}

/// The angles of a bake: per light, `rotations` training angles (0°, then
/// one at a random place in each of the other equal sectors) and
/// `held_out` angles uniformly at random, in degrees.
pub fn bake_angles(rotations: usize, held_out: usize, seed: u64) -> (Vec<f32>, Vec<f32>) {
    let mut rng = Rng::new(seed ^ 0xA9_61E5);
    let r = rotations.max(1);
    let train: Vec<f32> = (0..r)
        .map(|k| {
            if k == 0 {
                0.0
            } else {
                (k as f32 + rng.f()) * 360.0 / r as f32
            }
        })
        .collect();
    let held = (0..held_out).map(|_| rng.f() * 360.0).collect();
    (train, held)
}

/// The seeded training sample: `fraction` of `count` pixels, without
/// replacement, in increasing order; the rest are held out.
pub fn split_pixels(count: usize, fraction: f64, seed: u64) -> (Vec<u32>, Vec<u32>) {
    split_count(count, sample_size(count, fraction), seed)
}

/// `fraction` of `count`, at least one (when there is one).
fn sample_size(count: usize, fraction: f64) -> usize {
    ((count as f64 * fraction).round() as usize).clamp(1.min(count), count)
}

/// [`split_pixels`] by the training sample's size `k`.
fn split_count(count: usize, k: usize, seed: u64) -> (Vec<u32>, Vec<u32>) {
    let mut idx: Vec<u32> = (0..count as u32).collect();
    let mut rng = Rng::new(seed ^ 0x5A_3B1E);
    for i in (1..idx.len()).rev() {
        idx.swap(i, rng.below(i + 1));
    }
    let (mut a, mut b) = (idx[..k].to_vec(), idx[k..].to_vec());
    a.sort_unstable();
    b.sort_unstable();
    (a, b)
}

/// The training sample with part of it chosen to cover the pixels' latent
/// space: a random `fraction × (1 − cover)` of the pixels first, then,
/// greedily, the pixel farthest (L2 in latent space) from every pixel
/// chosen so far until `fraction` is reached (k-centre). `latents` holds
/// `width` values per pixel. Returns the training pixels, the rest, and
/// the training pixels drawn at random (a fair sample of the view, unlike
/// the covering ones), each in increasing order.
///
/// A random third of a view can miss whole kinds of pixel (a crease, a
/// silhouette, a patch lit through a gap), which the head then shades from
/// what it learnt elsewhere; the covering picks reach them. All-covering
/// over-samples such outliers and thins the common pixels, hence a share.
/// The pixels left are nearer the trained ones than a random split's, so
/// the held-out error it reports reads lower than the frame's.
pub fn split_pixels_covering(
    latents: &[f32],
    width: usize,
    fraction: f64,
    cover: f64,
    seed: u64,
) -> (Vec<u32>, Vec<u32>, Vec<u32>) {
    let count = latents.len() / width.max(1);
    let k = sample_size(count, fraction);
    let (start, _) = split_count(count, sample_size(k, 1.0 - cover), seed);
    let mut chosen = vec![false; count];
    let mut dist = vec![f32::INFINITY; count];
    // Squared distances to the nearest chosen pixel, relaxed by each new
    // one; 16 partial sums a pixel so that the loop vectorises.
    let relax = |dist: &mut [f32], c: usize| {
        use rayon::prelude::*;
        let zc = &latents[c * width..][..width];
        dist.par_chunks_mut(256)
            .enumerate()
            .for_each(|(chunk, ds)| {
                for (i, d) in ds.iter_mut().enumerate() {
                    let p = chunk * 256 + i;
                    let zp = &latents[p * width..][..width];
                    let mut acc = [0f32; 16];
                    let (a16, a_rest) = zp.split_at(width / 16 * 16);
                    let (b16, b_rest) = zc.split_at(width / 16 * 16);
                    for (a, b) in a16.chunks_exact(16).zip(b16.chunks_exact(16)) {
                        for l in 0..16 {
                            let e = a[l] - b[l];
                            acc[l] += e * e;
                        }
                    }
                    let mut e: f32 = acc.iter().sum();
                    for (a, b) in a_rest.iter().zip(b_rest) {
                        e += (a - b) * (a - b);
                    }
                    if e < *d {
                        *d = e;
                    }
                }
            });
    };
    for &p in &start {
        chosen[p as usize] = true;
        relax(&mut dist, p as usize);
    }
    for _ in start.len()..k {
        let far = (0..count)
            .filter(|&p| !chosen[p])
            .max_by(|&a, &b| dist[a].total_cmp(&dist[b]))
            .expect("fewer chosen than pixels");
        chosen[far] = true;
        relax(&mut dist, far);
    }
    let a = (0..count as u32).filter(|&p| chosen[p as usize]).collect();
    let b = (0..count as u32).filter(|&p| !chosen[p as usize]).collect();
    (a, b, start)
}

/// The bake's data: light latents per (light, angle) row, the latents of
/// every valid pixel, and the target of every (row, pixel) pair.
struct BakeData {
    /// (rows, latent): per light, its training angles then its held-out ones.
    light_z: Tensor,
    /// (pixels, per-pixel width).
    pixel_z: Tensor,
    /// (rows · pixels, 3), normalised light units.
    targets: Tensor,
    pixels: usize,
    train_rows: Vec<u32>,
    held_rows: Vec<u32>,
    train_pixels: Vec<u32>,
    /// The training pixels drawn at random (all of them without a
    /// covering share): a fair sample of the view, which the channel gains
    /// are fitted on.
    gain_pixels: Vec<u32>,
    held_pixels: Vec<u32>,
    /// Each pixel's raster index (y · width + x) in the view.
    raster: Vec<u32>,
    /// A surface bake's interior samples (None for a view).
    interior: Option<InteriorTargets>,
}

/// Positions inside the surface's triangles and their ground truth: what a
/// frame's interpolation is charged against.
struct InteriorTargets {
    /// Per sample, its triangle's corners (sample positions of the bake).
    corners: Vec<[u32; 3]>,
    /// Per sample, the corners' barycentric weights.
    weights: Vec<[f32; 3]>,
    /// (rows · samples, 3): ∫ L·T at the sample under every light row.
    targets: Vec<f32>,
}

impl BakeData {
    fn batch(&self, rows: &[u32], px: &[u32]) -> candle_core::Result<(Tensor, Tensor)> {
        let dev = self.light_z.device();
        let r = Tensor::from_slice(rows, rows.len(), dev)?;
        let p = Tensor::from_slice(px, px.len(), dev)?;
        let flat: Vec<u32> = rows
            .iter()
            .zip(px)
            .map(|(&r, &p)| r * self.pixels as u32 + p)
            .collect();
        let f = Tensor::from_vec(flat, rows.len(), dev)?;
        let x = Tensor::cat(
            &[
                self.light_z.index_select(&r, 0)?,
                self.pixel_z.index_select(&p, 0)?,
            ],
            1,
        )?;
        Ok((x, self.targets.index_select(&f, 0)?))
    }

    /// The error of `net` on every pair of `rows` × `px` (up to `limit`
    /// pairs, a fixed seeded sample beyond that).
    fn error(
        &self,
        net: &TrainMlp,
        rows: &[u32],
        px: &[u32],
        limit: usize,
    ) -> candle_core::Result<SetError> {
        let mut pairs: Vec<(u32, u32)> = rows
            .iter()
            .flat_map(|&r| px.iter().map(move |&p| (r, p)))
            .collect();
        if pairs.len() > limit {
            let mut rng = Rng::new(0xE7A1);
            for i in (1..pairs.len()).rev() {
                pairs.swap(i, rng.below(i + 1));
            }
            pairs.truncate(limit);
        }
        if pairs.is_empty() {
            return Ok(SetError {
                rel: f32::NAN,
                ratio: [f32::NAN; 3],
            });
        }
        let (mut sum, mut pred, mut truth) = (0f64, [0f64; 3], [0f64; 3]);
        for chunk in pairs.chunks(8192) {
            let r: Vec<u32> = chunk.iter().map(|p| p.0).collect();
            let q: Vec<u32> = chunk.iter().map(|p| p.1).collect();
            let (x, y) = self.batch(&r, &q)?;
            let out = net.forward(&x)?;
            sum += relative_l1(&out, &y)?
                .to_dtype(DType::F64)?
                .to_scalar::<f64>()?
                * chunk.len() as f64;
            let ps: Vec<f32> = out.sum(0)?.to_vec1()?;
            let ts: Vec<f32> = y.sum(0)?.to_vec1()?;
            for c in 0..3 {
                pred[c] += ps[c] as f64;
                truth[c] += ts[c] as f64;
            }
        }
        Ok(SetError {
            rel: (sum / pairs.len() as f64) as f32,
            ratio: [0, 1, 2].map(|c| (pred[c] / truth[c].max(1e-30)) as f32),
        })
    }

    /// Replaces every traced pixel's latents (an encoder tail's, as it trains).
    fn set_pixel_latents(&mut self, z: Vec<f32>) -> Result<()> {
        let width = self.pixel_z.dim(1).map_err(candle(Path::new("bake")))?;
        self.pixel_z = Tensor::from_vec(z, (self.pixels, width), &Device::Cpu)
            .map_err(candle(Path::new("bake")))?;
        Ok(())
    }

    fn errors(&self, net: &TrainMlp, limit: usize) -> candle_core::Result<BakeErrors> {
        Ok(BakeErrors {
            train: self.error(net, &self.train_rows, &self.train_pixels, limit)?,
            held_out_pixels: self.error(net, &self.train_rows, &self.held_pixels, limit)?,
            held_out_rotations: self.error(net, &self.held_rows, &self.held_pixels, limit)?,
        })
    }

    fn save(&self, path: &Path, fingerprint: u64, targets_s: f64) -> candle_core::Result<()> {
        let dev = Device::Cpu;
        let u = |v: &[u32]| Tensor::from_slice(v, v.len(), &dev);
        let mut t: HashMap<String, Tensor> = HashMap::new();
        t.insert("light_z".into(), self.light_z.clone());
        t.insert("pixel_z".into(), self.pixel_z.clone());
        t.insert("targets".into(), self.targets.clone());
        t.insert("train_rows".into(), u(&self.train_rows)?);
        t.insert("held_rows".into(), u(&self.held_rows)?);
        t.insert("train_pixels".into(), u(&self.train_pixels)?);
        t.insert("gain_pixels".into(), u(&self.gain_pixels)?);
        t.insert("raster".into(), u(&self.raster)?);
        t.insert("held_pixels".into(), u(&self.held_pixels)?);
        t.insert(
            "fingerprint".into(),
            u(&[(fingerprint >> 32) as u32, fingerprint as u32])?,
        );
        t.insert(
            "targets_s".into(),
            Tensor::from_slice(&[targets_s], 1, &dev)?,
        );
        let tmp = path.with_extension("tmp");
        candle_core::safetensors::save(&t, &tmp)?;
        std::fs::rename(&tmp, path)?;
        Ok(())
    }

    /// The data of `path` when it was made for `fingerprint` (None otherwise).
    fn load(path: &Path, fingerprint: u64) -> candle_core::Result<Option<(BakeData, f64)>> {
        if !path.exists() {
            return Ok(None);
        }
        let t = candle_core::safetensors::load(path, &Device::Cpu)?;
        let get = |k: &str| {
            t.get(k)
                .cloned()
                .ok_or_else(|| candle_core::Error::Msg(format!("no tensor {k}")))
        };
        let fp: Vec<u32> = get("fingerprint")?.to_vec1()?;
        if fp.len() != 2 || ((fp[0] as u64) << 32 | fp[1] as u64) != fingerprint {
            return Ok(None);
        }
        let pixel_z = get("pixel_z")?;
        let pixels = pixel_z.dim(0)?;
        let d = BakeData {
            light_z: get("light_z")?,
            targets: get("targets")?,
            pixel_z,
            pixels,
            train_rows: get("train_rows")?.to_vec1()?,
            held_rows: get("held_rows")?.to_vec1()?,
            train_pixels: get("train_pixels")?.to_vec1()?,
            gain_pixels: get("gain_pixels")?.to_vec1()?,
            held_pixels: get("held_pixels")?.to_vec1()?,
            raster: get("raster")?.to_vec1()?,
            interior: None,
        };
        let rows = d.light_z.dim(0)?;
        let ok = d.targets.dims() == [rows * pixels, 3]
            && d.train_rows
                .iter()
                .chain(&d.held_rows)
                .all(|&r| (r as usize) < rows)
            && d.train_pixels
                .iter()
                .chain(&d.gain_pixels)
                .chain(&d.held_pixels)
                .all(|&p| (p as usize) < pixels)
            && !d.train_rows.is_empty()
            && !d.train_pixels.is_empty()
            && !d.gain_pixels.is_empty()
            && d.raster.len() == pixels;
        if !ok {
            candle_core::bail!("inconsistent sizes");
        }
        let ts: Vec<f64> = get("targets_s")?.to_vec1()?;
        Ok(Some((d, ts.first().copied().unwrap_or(0.0))))
    }
}

/// The identity of a bake's arguments: a rerun with the same one resumes.
/// The budget and the step limit are not part of it (a rerun with more
/// minutes trains on).
fn fingerprint(
    scene: &Scene,
    source: &Source,
    models: &Models,
    lights: &[BakeLight],
    o: &BakeOptions,
) -> u64 {
    let mut h = nbf::hash::FNV_OFFSET;
    fnv(&mut h, b"nbf-bake-v2");
    fnv(&mut h, &precompute::scene_key(scene).to_le_bytes());
    let dims = match source {
        Source::View => {
            precompute::hash_camera(&mut h, &scene.camera);
            format!("{}x{}", o.width, o.height)
        }
        Source::Surface(s) => {
            fnv(&mut h, b"surface");
            fnv(&mut h, &geometry_key(&s.mesh).to_le_bytes());
            fnv(&mut h, &s.max_edge.to_bits().to_le_bytes());
            String::new()
        }
    };
    fnv(
        &mut h,
        format!(
            "{:?}{}{}/{}/{}/{}/{}{}{}{}{}{}{:?}{}",
            o.app,
            dims,
            o.train_fraction,
            o.cover,
            o.smooth,
            o.smooth_radius,
            o.held_out_sample,
            o.rotations,
            o.held_out_rotations,
            o.batch,
            o.lr,
            o.seed,
            o.precision,
            if o.encoder_tail { "/tail" } else { "" }
        )
        .as_bytes(),
    );
    for l in lights {
        fnv(&mut h, l.name.as_bytes());
        fnv(&mut h, bytemuck::cast_slice(&l.map.rgb));
    }
    // The targets are in the units of the light rule: another rule is
    // another bake.
    fnv(&mut h, models.light_norm.as_str().as_bytes());
    if let Some(m) = o.max_train {
        fnv(&mut h, format!("max-train {m}").as_bytes());
    }
    if let Source::Surface(_) = source {
        fnv(
            &mut h,
            format!("interior {} {}", o.interior, o.interior_weight).as_bytes(),
        );
    }
    let head = match o.app {
        App::Dpi => &models.dpi,
        App::Tpi => &models.tpi,
    };
    for w in [&models.encoder, models.pixel_encoder(), &models.decoder] {
        for (a, b) in &w.layers {
            fnv(&mut h, bytemuck::cast_slice(a));
            fnv(&mut h, bytemuck::cast_slice(b));
        }
    }
    for w in [head, &models.rotation] {
        for (a, b) in &w.layers {
            fnv(&mut h, bytemuck::cast_slice(a));
            fnv(&mut h, bytemuck::cast_slice(b));
        }
    }
    h
}

/// Checks that `out` can take a bake of `scene`: missing, empty, or holding
/// a bake of the same scene and application (its own earlier run).
fn check_out(out: &Path, scene: &Scene, app: App) -> Result<()> {
    match std::fs::read_dir(out) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(source) => Err(Error::Io {
            path: out.to_path_buf(),
            source,
        }),
        Ok(mut entries) => {
            if entries.next().is_none() {
                return Ok(());
            }
            if out.join(STATE).is_dir() || out.join(MANIFEST).exists() {
                return check_baked_for(out, scene, app);
            }
            Err(Error::BadFile {
                path: out.to_path_buf(),
                why: "the folder is not empty and holds no bake: nbf bake writes weights into a new or empty folder (or resumes its own)".into(),
            })
        }
    }
}

/// Bakes the DPI or TPI head of `models` for `scene` under `lights`
/// (see the module's documentation); writes the weights folder `o.out`.
pub fn bake(
    ctx: &Context,
    scene: &Scene,
    models: &Models,
    lights: &[BakeLight],
    o: &BakeOptions,
    mut progress: impl FnMut(&Progress),
) -> Result<BakeReport> {
    let scales = check_bake(models, lights, o)?;
    check_out(&o.out, scene, o.app)?;
    let source = Source::new(scene, o)?;
    let files = StateFiles::open(scene, &source, models, lights, o)?;
    let mut tail = None;
    let (lat, pstats, mut data, targets_s) = match &source {
        Source::View => {
            let (lat, pstats) = view_samples(ctx, scene, models, o, &mut progress)?;
            let (data, targets_s) = bake_data(
                ctx,
                (scene, models, lights, &lat),
                o,
                &files,
                &mut tail,
                &mut progress,
            )?;
            (lat, pstats, data, targets_s)
        }
        Source::Surface(s) => {
            let t = Instant::now();
            let pass = surface_pass(ctx, scene, s, models, lights, o, &mut progress)?;
            let (lat, data) = surface_data(
                ctx,
                (scene, s),
                (models, lights),
                o,
                pass,
                &mut tail,
                &mut progress,
            )?;
            (
                lat,
                PrecomputeStats::default(),
                data,
                t.elapsed().as_secs_f64(),
            )
        }
    };
    let head = Head::of(models, o.app);
    let base = head.candle(head.weights, &o.out)?;
    let before = data.errors(&base, ERROR_PAIRS).map_err(candle(&o.out))?;
    let mut run = resume(models, head, o, &files, &mut tail, targets_s, &mut progress)?;
    let neighbours = if o.smooth > 0.0 {
        source.neighbours(&data, o.width, o.smooth_radius)
    } else {
        Vec::new()
    };
    train_within_budget(
        &mut run,
        (&mut data, &neighbours),
        tail.as_mut(),
        head,
        o,
        &files,
        targets_s,
        &mut progress,
    )?;
    let pixel_encoder = match tail.as_mut() {
        Some(t) => {
            data.set_pixel_latents(t.all_latents()?)?;
            Some(t.weights())
        }
        None => models.pixel_encoder.clone(),
    };
    let baked = with_channel_gains(&run.net, &data, head, o)?;
    let after = data
        .errors(&head.candle(&baked, &o.out)?, ERROR_PAIRS)
        .map_err(candle(&o.out))?;
    let t_refine = Instant::now();
    let refined = match &source {
        Source::Surface(_) if o.refine.steps > 0 => {
            refine_points(&mut data, &baked, head, o, &mut progress)?;
            Some(data.errors(&head.candle(&baked, &o.out)?, ERROR_PAIRS))
        }
        _ => None,
    };
    let refine_s = t_refine.elapsed().as_secs_f64();
    let refined = refined.transpose().map_err(candle(&o.out))?;

    // The folder: every network (Models::load opens it), the baked head
    // replacing the starting one, a surface bake's points and latents; the
    // manifest last.
    write_models(&o.out, models, o.app, &baked, pixel_encoder.as_ref())?;
    let surface = match &source {
        Source::View => None,
        Source::Surface(s) => Some(write_surface(scene, s, &data, o)?),
    };
    let report = BakeReport {
        surface,
        out: o.out.clone(),
        head: head.name,
        valid_pixels: lat.index.len(),
        train_pixels: data.train_pixels.len(),
        held_out_pixels: data.held_pixels.len(),
        steps: run.net.step,
        targets_s,
        train_s: run.train_s,
        refine_s,
        before,
        after,
        refined,
        precompute: pstats,
        resumed: run.resumed,
    };
    let (train_angles, held_angles) = bake_angles(o.rotations, o.held_out_rotations, o.seed);
    let manifest = manifest_json(
        scene,
        lights,
        &scales,
        o,
        &report,
        &train_angles,
        &held_angles,
    );
    write_atomic(&o.out.join(MANIFEST), manifest.as_bytes())?;
    Ok(report)
}

/// Pairs per set of a before-and-after error check: 2^17 bound its time.
const ERROR_PAIRS: usize = 1 << 17;

/// Refuses what a bake cannot run with; the lights' scales (their means,
/// which the manifest records).
fn check_bake(models: &Models, lights: &[BakeLight], o: &BakeOptions) -> Result<Vec<f64>> {
    if lights.is_empty() {
        return Err(Error::arg(
            "bake",
            "no light to bake for (give one or more)",
        ));
    }
    let n = models.spec.encoder.map_size;
    let mut scales = Vec::new();
    for l in lights {
        scales.push(shading::check_light(&l.map, n, &l.name)?);
    }
    if o.steps == 0 {
        return Err(Error::arg(
            "bake",
            "0 training steps (the budget is a count of steps: give at least one)",
        ));
    }
    let view = o.samples == BakeSamples::View;
    if view && (o.width == 0 || o.height == 0) {
        return Err(Error::arg(
            "bake",
            format!("a {}x{} view (it needs pixels)", o.width, o.height),
        ));
    }
    if !(o.train_fraction > 0.0 && o.train_fraction < 1.0) {
        return Err(Error::arg(
            "bake",
            format!(
                "a training share of {} (it must lie in (0, 1): the rest is held out)",
                o.train_fraction
            ),
        ));
    }
    if !view && o.app != App::Dpi {
        return Err(Error::arg(
            "bake",
            "a surface bake of a TPI scene: glossy transport depends on the view, so surface scenes shade DPI only",
        ));
    }
    if !(0.0..=1.0).contains(&o.cover) {
        return Err(Error::arg(
            "bake",
            format!(
                "a covering share of {} (the share of the training pixels chosen to cover the latent space must lie in [0, 1])",
                o.cover
            ),
        ));
    }
    if !(o.smooth >= 0.0 && o.smooth.is_finite()) {
        return Err(Error::arg(
            "bake",
            format!(
                "a neighbour-term weight of {} (it must be a finite number ≥ 0; 0 turns it off)",
                o.smooth
            ),
        ));
    }
    Ok(scales)
}

/// The files of a bake's resumable state in `OUT/.bake/`.
struct StateFiles {
    /// The fingerprint of the bake's arguments.
    fingerprint: u64,
    /// The traced data.
    data: PathBuf,
    /// The head's checkpoint.
    head: PathBuf,
    /// The encoder tail's checkpoint.
    tail: PathBuf,
}

impl StateFiles {
    /// Makes the state folder, refusing one left by a bake of other
    /// arguments, and records this bake's fingerprint in it.
    fn open(
        scene: &Scene,
        source: &Source,
        models: &Models,
        lights: &[BakeLight],
        o: &BakeOptions,
    ) -> Result<StateFiles> {
        let state = o.out.join(STATE);
        std::fs::create_dir_all(&state).map_err(Error::io(&state))?;
        let fp = fingerprint(scene, source, models, lights, o);
        if let Some(prev) = read_state_fingerprint(&state)?
            && prev != fp
        {
            return Err(Error::BadFile {
                path: state.clone(),
                why: "an unfinished bake with other arguments (scene, view, lights, options or starting weights) is here: rerun it with its own arguments, or bake into another folder".into(),
            });
        }
        write_atomic(
            &state.join("fingerprint"),
            format!("{fp:016x}\n").as_bytes(),
        )?;
        Ok(StateFiles {
            fingerprint: fp,
            data: state.join("data.safetensors"),
            head: state.join("checkpoint.safetensors"),
            tail: state.join("encoder-tail.safetensors"),
        })
    }
}

/// The view's latents (through the cache): the render's own per-pixel
/// inputs, by the encoder a frame uses; refused when the view has too few
/// valid pixels to train and hold out.
fn view_samples(
    ctx: &Context,
    scene: &Scene,
    models: &Models,
    o: &BakeOptions,
    progress: &mut impl FnMut(&Progress),
) -> Result<(Latents, PrecomputeStats)> {
    let encoder = Encoder::new(
        ctx,
        &models.spec.encoder,
        models.pixel_encoder(),
        o.precision,
    )?;
    let popts = PrecomputeOptions {
        width: o.width,
        height: o.height,
        target: o.app,
        batch: 64,
    };
    let (lat, pstats, _) = precompute::precompute_cached(
        ctx,
        scene,
        &encoder,
        models.pixel_encoder(),
        &popts,
        o.cache_dir.as_deref(),
        |done, all, rays| progress(&Progress::Latents { done, all, rays }),
    )?;
    if lat.index.len() < 2 {
        return Err(Error::arg(
            "bake",
            format!(
                "the {}x{} view of {} has {} valid samples: nothing to train and hold out",
                o.width,
                o.height,
                scene.name,
                lat.index.len()
            ),
        ));
    }
    Ok((lat, pstats))
}

/// The bake's traced data and the seconds its tracing took: read back from
/// the state folder, or traced (and saved) when it is missing, of other
/// arguments or unreadable. With the encoder tail the data is always
/// traced again (the tail's features are not kept on disk), and `tail` is
/// set up.
fn bake_data(
    ctx: &Context,
    (scene, models, lights, lat): (&Scene, &Models, &[BakeLight], &Latents),
    o: &BakeOptions,
    files: &StateFiles,
    tail: &mut Option<EncoderTail>,
    progress: &mut impl FnMut(&Progress),
) -> Result<(BakeData, f64)> {
    let loaded = if o.encoder_tail {
        None
    } else {
        BakeData::load(&files.data, files.fingerprint)
            .ok()
            .flatten()
    };
    if let Some(d) = loaded {
        return Ok(d);
    }
    let t = Instant::now();
    let d = make_data(ctx, scene, models, lights, lat, o, tail, progress)?;
    let s = t.elapsed().as_secs_f64();
    d.save(&files.data, files.fingerprint, s)
        .map_err(candle(&files.data))?;
    Ok((d, s))
}

/// The head a bake trains: its name, shape and starting weights.
#[derive(Clone, Copy)]
struct Head<'a> {
    name: &'static str,
    spec: &'a MlpSpec,
    weights: &'a MlpWeights,
}

impl<'a> Head<'a> {
    fn of(models: &'a Models, app: App) -> Head<'a> {
        match app {
            App::Dpi => Head {
                name: "dpi",
                spec: &models.spec.dpi,
                weights: &models.dpi,
            },
            App::Tpi => Head {
                name: "tpi",
                spec: &models.spec.tpi,
                weights: &models.tpi,
            },
        }
    }

    /// `w` as a candle network of the head's shape (for the error checks).
    fn candle(&self, w: &MlpWeights, out: &Path) -> Result<TrainMlp> {
        TrainMlp::from_weights(self.spec, w, &Device::Cpu).map_err(candle(out))
    }
}

/// A bake's training state: the head, the RNG of its draws, the seconds
/// trained so far, and whether they were picked up from disk.
struct BakeRun {
    net: DenseTrainer,
    rng: Rng,
    train_s: f64,
    resumed: bool,
}

/// The training state to go on from: the checkpoints in the state folder
/// when the head's and the tail's agree on the step, else a fresh start.
fn resume(
    models: &Models,
    head: Head,
    o: &BakeOptions,
    files: &StateFiles,
    tail: &mut Option<EncoderTail>,
    targets_s: f64,
    progress: &mut impl FnMut(&Progress),
) -> Result<BakeRun> {
    let fresh = || -> Result<BakeRun> {
        Ok(BakeRun {
            net: DenseTrainer::from_weights(head.spec, head.weights, o.lr)?,
            rng: Rng::new(o.seed ^ 0xBA4E),
            train_s: 0.0,
            resumed: false,
        })
    };
    let mut run = fresh()?;
    if !(files.head.exists() && (tail.is_none() || files.tail.exists())) {
        return Ok(run);
    }
    let (state, extra) = run.net.load(&files.head).map_err(candle(&files.head))?;
    let tail_step = match tail.as_mut() {
        Some(t) => {
            t.load(&files.tail).map_err(candle(&files.tail))?;
            Some(t.tail.step)
        }
        None => None,
    };
    if tail_step.is_some_and(|s| s != run.net.step) {
        // A head and a tail of different steps: start over.
        if let Some(t) = tail.as_mut() {
            t.restart(models.pixel_encoder(), o.lr)?;
        }
        return fresh();
    }
    run.rng = Rng::from_state(state);
    run.train_s = extra.first().copied().unwrap_or(0.0);
    run.resumed = true;
    progress(&Progress::Resumed {
        step: run.net.step,
        spent_s: targets_s + run.train_s,
    });
    Ok(run)
}

/// What a training step reads, as plain rows: the training angles' light
/// latents (the first layer's light term is computed once per angle and
/// step, not once per pair), every pixel's latents and every pair's target.
struct StepInputs {
    train_z: Vec<f32>,
    pixel_z: Vec<f32>,
    targets: Vec<f32>,
}

impl StepInputs {
    fn of(data: &BakeData, out: &Path) -> Result<StepInputs> {
        let flat = |t: &Tensor| -> candle_core::Result<Vec<f32>> { t.flatten_all()?.to_vec1() };
        (|| -> candle_core::Result<_> {
            let r = &data.train_rows;
            let rows = Tensor::from_slice(r, r.len(), &Device::Cpu)?;
            Ok(StepInputs {
                train_z: flat(&data.light_z.index_select(&rows, 0)?)?,
                pixel_z: flat(&data.pixel_z)?,
                targets: flat(&data.targets)?,
            })
        })()
        .map_err(candle(out))
    }
}

/// One step's batch and the buffers of its backward, kept between steps.
///
/// With a tail, each drawn pixel serves [`TAIL_ROWS_PER_PIXEL`] rows (at
/// independent angles): the tail's product and its feature copy are per
/// distinct pixel, and dominate the step otherwise. Row k < `batch` reads
/// pixel k mod `distinct`. The neighbour term: the first half of the
/// distinct pixels drawn at random, the second half each a training pixel
/// near its partner in the view (pixel j and j + half), read at the same
/// angles. A surface bake's interior samples follow: sample j is rows
/// `batch + 3j ..+ 3`, its triangle's corners at one angle, each its own
/// distinct pixel (`distinct + 3j + i`).
struct StepBatch {
    batch: usize,
    width: usize,
    distinct: usize,
    half: usize,
    /// Interior samples per step.
    interior: usize,
    interior_weight: f32,
    picks: Vec<u32>,
    pix: Vec<usize>,
    paired: Vec<bool>,
    row_pairs: Vec<(usize, usize)>,
    /// The step's interior samples (indices into the bake's).
    samples: Vec<usize>,
    rest: Vec<f32>,
    y: Vec<f32>,
    y_interior: Vec<f32>,
    w_interior: Vec<[f32; 3]>,
    d_first: Vec<f32>,
    d_rest: Vec<f32>,
    d_pix: Vec<f32>,
    d_out: Vec<f32>,
}

impl StepBatch {
    fn new(
        o: &BakeOptions,
        width: usize,
        tail: bool,
        neighbours: bool,
        interior: bool,
    ) -> StepBatch {
        let distinct = if tail {
            o.batch.div_ceil(TAIL_ROWS_PER_PIXEL)
        } else {
            o.batch
        };
        let half = if neighbours { distinct / 2 } else { 0 };
        let samples = if interior {
            o.batch.div_ceil(INTERIOR_SHARE)
        } else {
            0
        };
        let rows = o.batch + 3 * samples;
        StepBatch {
            batch: o.batch,
            width,
            distinct,
            half,
            interior: samples,
            interior_weight: o.interior_weight as f32,
            picks: Vec::new(),
            pix: vec![0; distinct + 3 * samples],
            paired: vec![false; half],
            row_pairs: Vec::new(),
            samples: vec![0; samples],
            rest: vec![0f32; rows * width],
            y: vec![0f32; o.batch * 3],
            y_interior: vec![0f32; samples * 3],
            w_interior: vec![[0f32; 3]; samples],
            d_first: Vec::new(),
            d_rest: Vec::new(),
            d_pix: vec![0f32; (distinct + 3 * samples) * width],
            d_out: Vec::new(),
        }
    }

    /// The distinct pixel row `k` reads.
    fn distinct_of(&self, k: usize) -> usize {
        if k < self.batch {
            k % self.distinct
        } else {
            self.distinct + (k - self.batch)
        }
    }

    /// Draws the batch's angles and pixels, the row pairs of the
    /// neighbour term, and the interior samples with their angles.
    fn draw(&mut self, rng: &mut Rng, data: &BakeData, neighbours: &[Vec<u32>]) {
        let (half, distinct) = (self.half, self.distinct);
        self.picks.clear();
        self.picks
            .extend((0..self.batch).map(|_| rng.below(data.train_rows.len()) as u32));
        self.paired.fill(false);
        for j in 0..half {
            let i = rng.below(data.train_pixels.len());
            self.pix[j] = data.train_pixels[i] as usize;
            let nb = &neighbours[i];
            if nb.is_empty() {
                self.pix[half + j] = data.train_pixels[rng.below(data.train_pixels.len())] as usize;
            } else {
                self.pix[half + j] = nb[rng.below(nb.len())] as usize;
                self.paired[j] = true;
            }
        }
        // Without the term, and the odd one out of an odd count: at random.
        for q in self.pix[..distinct].iter_mut().skip(2 * half) {
            *q = data.train_pixels[rng.below(data.train_pixels.len())] as usize;
        }
        // Partners' rows at the same angles; the row pairs the term reads.
        let (batch, paired) = (self.batch, &self.paired);
        self.row_pairs.clear();
        self.row_pairs.extend(
            (0..batch)
                .filter(|&k| {
                    let j = k % distinct;
                    j < half && k + half < batch && paired[j]
                })
                .map(|k| (k, k + half)),
        );
        for &(k, k2) in &self.row_pairs {
            self.picks[k2] = self.picks[k];
        }
        if let Some(interior) = data.interior.as_ref().filter(|_| self.interior > 0) {
            for j in 0..self.interior {
                let q = rng.below(interior.corners.len());
                let pick = rng.below(data.train_rows.len()) as u32;
                self.samples[j] = q;
                for (i, &corner) in interior.corners[q].iter().enumerate() {
                    self.pix[distinct + 3 * j + i] = corner as usize;
                    self.picks.push(pick);
                }
            }
        }
    }

    /// The drawn rows' pixel latents (through the tail when there is one)
    /// and targets, the interior samples' blend weights and targets.
    fn fill(
        &mut self,
        data: &BakeData,
        inputs: &StepInputs,
        tail: Option<&mut EncoderTail>,
    ) -> Result<()> {
        let width = self.width;
        for (k, &pick) in self.picks.iter().enumerate() {
            let p = self.pix[self.distinct_of(k)];
            if tail.is_none() {
                self.rest[k * width..][..width]
                    .copy_from_slice(&inputs.pixel_z[p * width..][..width]);
            }
            if k < self.batch {
                let pair = data.train_rows[pick as usize] as usize * data.pixels + p;
                self.y[k * 3..][..3].copy_from_slice(&inputs.targets[pair * 3..][..3]);
            }
        }
        if let Some(interior) = data.interior.as_ref().filter(|_| self.interior > 0) {
            let count = interior.corners.len();
            for (j, &q) in self.samples.iter().enumerate() {
                let row = data.train_rows[self.picks[self.batch + 3 * j] as usize] as usize;
                self.y_interior[j * 3..][..3]
                    .copy_from_slice(&interior.targets[(row * count + q) * 3..][..3]);
                self.w_interior[j] = interior.weights[q];
            }
        }
        if let Some(t) = tail {
            let z = t.forward(self.pix.iter().copied())?;
            for k in 0..self.picks.len() {
                let d = self.distinct_of(k);
                self.rest[k * width..][..width].copy_from_slice(&z[d * width..][..width]);
            }
        }
        Ok(())
    }

    /// The head's step on the filled batch (the relative loss, the
    /// neighbour term and the interpolated term), and the tail's from the
    /// latents' gradient: each distinct pixel's, the sum over its rows.
    /// The loss.
    fn step(
        &mut self,
        net: &mut DenseTrainer,
        train_z: &[f32],
        smooth: f32,
        tail: Option<&mut EncoderTail>,
    ) -> Result<f32> {
        let x = DenseInput::Split {
            first: train_z,
            pick: &self.picks,
            rest: &self.rest,
        };
        let out = net.forward(x)?;
        self.d_out.resize(out.len(), 0.0);
        let (points, corners) = out.split_at(self.batch * 3);
        let (d_points, d_corners) = self.d_out.split_at_mut(self.batch * 3);
        let mut loss = loss_gradient(DenseLoss::Relative, points, &self.y, 3, d_points);
        loss += pair_loss_gradient(points, &self.y, 3, &self.row_pairs, smooth, d_points);
        if self.interior > 0 {
            loss += interpolated_loss_gradient(
                corners,
                &self.w_interior,
                &self.y_interior,
                3,
                self.interior_weight,
                d_corners,
            );
        }
        net.backward_from(x, &self.d_out)?;
        if let Some(t) = tail {
            net.input_gradient(x, &mut self.d_first, &mut self.d_rest)?;
            let width = self.width;
            self.d_pix.fill(0.0);
            for k in 0..self.picks.len() {
                let d = self.distinct_of(k);
                let (dst, src) = (
                    &mut self.d_pix[d * width..][..width],
                    &self.d_rest[k * width..][..width],
                );
                for (a, b) in dst.iter_mut().zip(src) {
                    *a += b;
                }
            }
            t.backward_update(&self.d_pix)?;
        }
        net.update();
        Ok(loss)
    }
}

/// Trains the head (and the tail) until the budget or the step limit,
/// checkpointing about every 10 s, and saves the last state.
#[allow(clippy::too_many_arguments)]
fn train_within_budget(
    run: &mut BakeRun,
    (data, neighbours): (&mut BakeData, &[Vec<u32>]),
    mut tail: Option<&mut EncoderTail>,
    head: Head,
    o: &BakeOptions,
    files: &StateFiles,
    targets_s: f64,
    progress: &mut impl FnMut(&Progress),
) -> Result<()> {
    let inputs = StepInputs::of(data, &o.out)?;
    let width = head.spec.input_width() - head.spec.inputs[0];
    let interior = data
        .interior
        .as_ref()
        .is_some_and(|t| !t.corners.is_empty());
    let mut batch = StepBatch::new(o, width, tail.is_some(), !neighbours.is_empty(), interior);
    let t0 = Instant::now();
    let start_s = run.train_s;
    let mut last_save = Instant::now();
    let budget_train = o.budget_s.map(|b| (b - targets_s).max(0.0));
    loop {
        let spent = start_s + t0.elapsed().as_secs_f64();
        if run.net.step >= o.steps || budget_train.is_some_and(|b| spent >= b) {
            break;
        }
        if o.cancel.as_ref().is_some_and(|c| c.load(Ordering::Relaxed)) {
            save_run(run, tail.as_deref(), files, spent)?;
            return Err(Error::Training {
                stage: "bake".into(),
                why: format!(
                    "interrupted at step {} of {}: the state is in {}; rerun the same command to resume",
                    run.net.step,
                    o.steps,
                    files.head.parent().unwrap_or(&o.out).display()
                ),
            });
        }
        // Cosine decay over the steps (or over the cap when it binds first).
        let by_steps = run.net.step as f64 / o.steps.max(1) as f64;
        let frac = budget_train
            .map_or(by_steps, |b| by_steps.max(spent / b.max(1e-9)))
            .min(1.0);
        run.net.lr = crate::run::cosine_lr(o.lr, frac, 0.1);
        batch.draw(&mut run.rng, data, neighbours);
        batch.fill(data, &inputs, tail.as_deref_mut())?;
        let loss = batch.step(
            &mut run.net,
            &inputs.train_z,
            o.smooth as f32,
            tail.as_deref_mut(),
        )?;
        let mut val = f32::NAN;
        if last_save.elapsed().as_secs_f64() > 10.0 {
            val = held_out_error(run, data, tail.as_deref_mut(), head, o)?;
            save_run(
                run,
                tail.as_deref(),
                files,
                start_s + t0.elapsed().as_secs_f64(),
            )?;
            last_save = Instant::now();
        }
        progress(&Progress::Step {
            step: run.net.step,
            steps: o.steps,
            spent_s: targets_s + start_s + t0.elapsed().as_secs_f64(),
            budget_s: o.budget_s,
            loss,
            val,
        });
    }
    run.train_s = start_s + t0.elapsed().as_secs_f64();
    save_run(run, tail.as_deref(), files, run.train_s)
}

/// The head's relative error on a sample of the held-out pixels at the
/// training angles, the tail's latents refreshed first.
fn held_out_error(
    run: &BakeRun,
    data: &mut BakeData,
    tail: Option<&mut EncoderTail>,
    head: Head,
    o: &BakeOptions,
) -> Result<f32> {
    if let Some(t) = tail {
        data.set_pixel_latents(t.all_latents()?)?;
    }
    let net = head.candle(&run.net.export(), &o.out)?;
    let e = data
        .error(&net, &data.train_rows, &data.held_pixels, 1 << 13)
        .map_err(candle(&o.out))?;
    Ok(e.rel)
}

/// Both checkpoints, `train_s` seconds trained: two files, each renamed
/// into place. A kill between the two renames leaves their steps unequal,
/// which the resume refuses (it starts over rather than pair a head with
/// another step's tail).
fn save_run(
    run: &BakeRun,
    tail: Option<&EncoderTail>,
    files: &StateFiles,
    train_s: f64,
) -> Result<()> {
    if let Some(t) = tail {
        t.save(&files.tail).map_err(candle(&files.tail))?;
    }
    run.net
        .save(&files.head, run.rng.state(), &[train_s])
        .map_err(candle(&files.head))
}

/// Every surface point's latent refined against its targets under the
/// training angles, the baked head fixed ([`crate::refine`]).
fn refine_points(
    data: &mut BakeData,
    baked: &MlpWeights,
    head: Head,
    o: &BakeOptions,
    progress: &mut impl FnMut(&Progress),
) -> Result<()> {
    let inputs = StepInputs::of(data, &o.out)?;
    let pixels = data.pixels;
    let mut targets = Vec::with_capacity(data.train_rows.len() * pixels * 3);
    for &r in &data.train_rows {
        targets.extend_from_slice(&inputs.targets[r as usize * pixels * 3..][..pixels * 3]);
    }
    let input = crate::refine::RefineInputs {
        spec: head.spec,
        weights: baked,
        light_rows: &inputs.train_z,
        targets: &targets,
    };
    let mut z = inputs.pixel_z;
    progress(&Progress::Refine {
        done: 0,
        all: pixels,
    });
    crate::refine::refine_latents(&input, &mut z, &o.refine, &mut |done, all| {
        progress(&Progress::Refine { done, all })
    })?;
    data.set_pixel_latents(z)
}

/// The trained head with one gain per output channel folded into its last
/// layer (the output is linear in it): the ratio of sums on the training
/// pairs. The relative loss is a median-like one, and its optimum can leave
/// a channel's sum a few percent off; the gains remove that bias without
/// touching anything held out. The sums run over the randomly drawn
/// training pixels only: the covering ones over-represent rare pixels.
fn with_channel_gains(
    net: &DenseTrainer,
    data: &BakeData,
    head: Head,
    o: &BakeOptions,
) -> Result<MlpWeights> {
    let mut baked = net.export();
    let fit = data
        .error(
            &head.candle(&baked, &o.out)?,
            &data.train_rows,
            &data.gain_pixels,
            ERROR_PAIRS,
        )
        .map_err(candle(&o.out))?;
    baked.divide_outputs(&fit.ratio.map(f64::from));
    Ok(baked)
}

fn read_state_fingerprint(state: &Path) -> Result<Option<u64>> {
    let p = state.join("fingerprint");
    match std::fs::read_to_string(&p) {
        Ok(t) => Ok(u64::from_str_radix(t.trim(), 16).ok()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(source) => Err(Error::Io { path: p, source }),
    }
}

/// Writes `bytes` to a temporary name beside `path`, then renames it.
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension(format!("tmp{}", std::process::id()));
    let r = std::fs::write(&tmp, bytes).and_then(|_| std::fs::rename(&tmp, path));
    if r.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    r.map_err(Error::io(path))
}

/// All five networks into `dir`, `baked` in place of `app`'s head.
fn write_models(
    dir: &Path,
    m: &Models,
    app: App,
    baked: &MlpWeights,
    pixel_encoder: Option<&ConvWeights>,
) -> Result<()> {
    let s = &m.spec;
    let f16 = WeightsDtype::F16;
    if let Some(e) = pixel_encoder {
        e.save(&dir.join(PIXEL_ENCODER_FILE), "encoder", &s.encoder, f16)?;
    }
    m.encoder.save_encoder(
        &dir.join("encoder.safetensors"),
        &s.encoder,
        f16,
        m.light_norm,
    )?;
    m.decoder
        .save(&dir.join("decoder.safetensors"), "decoder", &s.decoder, f16)?;
    let (dpi, tpi) = match app {
        App::Dpi => (baked, &m.tpi),
        App::Tpi => (&m.dpi, baked),
    };
    dpi.save(&dir.join("dpi.safetensors"), "dpi", &s.dpi, f16)?;
    tpi.save(&dir.join("tpi.safetensors"), "tpi", &s.tpi, f16)?;
    m.rotation.save(
        &dir.join("rotation.safetensors"),
        "rotation",
        &s.rotation,
        f16,
    )?;
    Ok(())
}

/// The light rows of a bake: per light and angle (the training angles,
/// then the held-out ones), the row a frame feeds the head, and which rows
/// train and which are held out.
struct LightRows {
    light_z: Vec<f32>,
    train_rows: Vec<u32>,
    held_rows: Vec<u32>,
}

/// Light rows (latents, then any light features) as a frame computes them
/// (fp32 light path), for every light under every angle.
fn light_rows(
    ctx: &Context,
    models: &Models,
    lat: &Latents,
    lights: &[BakeLight],
    (train_angles, held_angles): (&[f32], &[f32]),
) -> Result<LightRows> {
    let per_light = train_angles.len() + held_angles.len();
    let mut r = NeuralShading::new(ctx, models, lat, Precision::F32)?;
    let mut out = LightRows {
        light_z: Vec::new(),
        train_rows: Vec::new(),
        held_rows: Vec::new(),
    };
    for (li, l) in lights.iter().enumerate() {
        r.set_light(ctx, &l.map)?;
        for (ai, &deg) in train_angles.iter().chain(held_angles).enumerate() {
            let row = (li * per_light + ai) as u32;
            if ai < train_angles.len() {
                out.train_rows.push(row);
            } else {
                out.held_rows.push(row);
            }
            let rot = nbf::sphere::rotation::axis_angle([0.0, 0.0, 1.0], deg.to_radians());
            let r6 = (deg != 0.0).then(|| nbf::sphere::rotation::to_r6(&rot));
            out.light_z.extend(r.light_mut().read_row(ctx, r6)?);
        }
    }
    Ok(out)
}

/// Every light under every angle in the order of [`light_rows`], as the
/// ground truth sees it: the map rotated as a rendered frame's is, in the
/// units the renderer scales its output from (the unrotated light
/// normalised by the weights' rule; per-channel factors and fills commute
/// with the rotation).
fn rotated_lights(
    models: &Models,
    lights: &[BakeLight],
    (train_angles, held_angles): (&[f32], &[f32]),
) -> Vec<SphericalMap> {
    let mut out = Vec::new();
    for l in lights {
        let mut normalized = l.map.clone();
        models.light_norm.normalize(&mut normalized);
        for &deg in train_angles.iter().chain(held_angles) {
            out.push(if deg != 0.0 {
                let rot = nbf::sphere::rotation::axis_angle([0.0, 0.0, 1.0], deg.to_radians());
                normalized.rotated(&rot, SphericalMap::ROTATION_SAMPLES)
            } else {
                normalized.clone()
            });
        }
    }
    out
}

/// The pixels a bake traces (valid-pixel positions, sorted) and, as
/// positions in that list, its training pixels, held-out sample and the
/// pixels the channel gains are fitted on.
struct TracedPixels {
    traced: Vec<u32>,
    train_pixels: Vec<u32>,
    held_pixels: Vec<u32>,
    gain_pixels: Vec<u32>,
}

/// The training sample and a sample of the rest, in the valid-pixel order;
/// `all`: every sample is kept (a surface bake's pass has traced them all),
/// so the positions are the samples themselves.
fn split_samples(lat: &Latents, o: &BakeOptions, all: bool) -> TracedPixels {
    let count = lat.index.len().max(1);
    let fraction = o.max_train.map_or(o.train_fraction, |m| {
        o.train_fraction.min(m as f64 / count as f64)
    });
    let (train_all, held_all, random_all) = if o.cover > 0.0 {
        let w = lat.maps_per_pixel() * lat.latent;
        let z: Vec<f32> = lat.data.iter().map(|v| v.to_f32()).collect();
        split_pixels_covering(&z, w, fraction, o.cover, o.seed)
    } else {
        let (a, b) = split_pixels(lat.index.len(), fraction, o.seed);
        (a.clone(), b, a)
    };
    let held_sample = sample_sorted(&held_all, o.held_out_sample.max(1), o.seed ^ 0x4E1D);
    let mut traced: Vec<u32> = if all {
        (0..lat.index.len() as u32).collect()
    } else {
        train_all.iter().chain(&held_sample).copied().collect()
    };
    traced.sort_unstable();
    let position = |list: &[u32]| -> Vec<u32> {
        list.iter()
            .map(|p| traced.binary_search(p).expect("traced holds it") as u32)
            .collect()
    };
    TracedPixels {
        train_pixels: position(&train_all),
        held_pixels: position(&held_sample),
        gain_pixels: position(&random_all),
        traced,
    }
}

/// Builds the bake's data: light latents per angle (the frame's own
/// kernels), the view's targets under every rotated light, the pixel split.
#[allow(clippy::too_many_arguments)]
fn make_data(
    ctx: &Context,
    scene: &Scene,
    models: &Models,
    lights: &[BakeLight],
    lat: &Latents,
    o: &BakeOptions,
    tail: &mut Option<EncoderTail>,
    progress: &mut impl FnMut(&Progress),
) -> Result<BakeData> {
    let n = models.spec.encoder.map_size;
    let (train_angles, held_angles) = bake_angles(o.rotations, o.held_out_rotations, o.seed);
    let LightRows {
        light_z,
        train_rows,
        held_rows,
    } = light_rows(ctx, models, lat, lights, (&train_angles, &held_angles))?;
    let rotated = rotated_lights(models, lights, (&train_angles, &held_angles));
    let rows = rotated.len();
    let TracedPixels {
        traced,
        train_pixels,
        held_pixels,
        gain_pixels,
    } = split_samples(lat, o, false);
    if o.encoder_tail {
        *tail = Some(EncoderTail::new(
            &models.spec.encoder,
            models.pixel_encoder(),
            traced.len(),
            lat.maps_per_pixel(),
            o.lr,
        )?);
    }
    let targets = view_targets(
        ctx,
        scene,
        o,
        (n, &rotated),
        lat,
        &traced,
        |first, maps| match tail.as_mut() {
            Some(t) => t.push_maps(first, maps),
            None => Ok(()),
        },
        progress,
    )?;
    let pixels = traced.len();
    let width = lat.maps_per_pixel() * lat.latent;
    let pz: Vec<f32> = traced
        .iter()
        .flat_map(|&p| &lat.data[p as usize * width..(p as usize + 1) * width])
        .map(|v| v.to_f32())
        .collect();
    let dev = Device::Cpu;
    let t = |e: candle_core::Error| Error::arg("bake", e.to_string());
    let light_width = match lat.target {
        App::Dpi => models.spec.dpi.inputs[0],
        App::Tpi => models.spec.tpi.inputs[0],
    };
    Ok(BakeData {
        light_z: Tensor::from_vec(light_z, (rows, light_width), &dev).map_err(t)?,
        pixel_z: Tensor::from_vec(pz, (pixels, width), &dev).map_err(t)?,
        targets: Tensor::from_vec(targets, (rows * pixels, 3), &dev).map_err(t)?,
        pixels,
        train_rows,
        held_rows,
        train_pixels,
        gain_pixels,
        held_pixels,
        raster: traced.iter().map(|&p| lat.index[p as usize]).collect(),
        interior: None,
    })
}

/// For each of `members` (positions into `raster`, each pixel's raster
/// index y · width + x in a view `width` wide), the other members within
/// `radius` pixels of it in x and in y: the neighbour term's candidates.
pub fn neighbour_lists(
    raster: &[u32],
    members: &[u32],
    width: u32,
    radius: usize,
) -> Vec<Vec<u32>> {
    let w = width.max(1) as i64;
    let r = radius as i64;
    let at: HashMap<u32, u32> = members
        .iter()
        .filter_map(|&p| Some((*raster.get(p as usize)?, p)))
        .collect();
    members
        .iter()
        .map(|&p| {
            let Some(&q) = raster.get(p as usize) else {
                return Vec::new();
            };
            let (x, y) = (q as i64 % w, q as i64 / w);
            let mut v = Vec::new();
            for dy in -r..=r {
                for dx in -r..=r {
                    let (nx, ny) = (x + dx, y + dy);
                    if (dx, dy) == (0, 0) || nx < 0 || nx >= w || ny < 0 {
                        continue;
                    }
                    if let Some(&m) = at.get(&((ny * w + nx) as u32)) {
                        v.push(m);
                    }
                }
            }
            v
        })
        .collect()
}

/// `count` of `list` drawn without replacement (seeded), in `list`'s order;
/// all of it when it holds no more.
fn sample_sorted(list: &[u32], count: usize, seed: u64) -> Vec<u32> {
    if list.len() <= count {
        return list.to_vec();
    }
    let mut idx = list.to_vec();
    let mut rng = Rng::new(seed);
    for i in 0..count {
        let j = i + rng.below(idx.len() - i);
        idx.swap(i, j);
    }
    idx.truncate(count);
    idx.sort_unstable();
    idx
}

/// The products ∫ L·T of traced maps with every light, as (light, traced
/// sample, channel) rows: each batch of maps reduced by one fp32 matrix
/// product per channel (sums of N² non-negative terms: relative error
/// ~1e-6, far below the loss's 0.01 floor).
struct TargetSums {
    /// Per channel, the lights as a (k, texels) matrix.
    lmat: Vec<Vec<f32>>,
    k: usize,
    texels: usize,
    samples: usize,
    /// Maps per sample.
    per: usize,
    dw: f32,
    out: Vec<f32>,
}

impl TargetSums {
    fn new(lights: &[SphericalMap], n: usize, samples: usize, per: usize) -> TargetSums {
        let lmat = (0..3)
            .map(|c| {
                lights
                    .iter()
                    .flat_map(|l| l.rgb.iter().map(move |t| t[c]))
                    .collect()
            })
            .collect();
        TargetSums {
            lmat,
            k: lights.len(),
            texels: n * n,
            samples,
            per,
            dw: texel_solid_angle(n),
            out: vec![0f32; lights.len() * samples * 3],
        }
    }

    /// Adds the batch of samples `first..` (`per` maps each, in order).
    fn add(&mut self, first: usize, maps: &[SphericalMap]) {
        let (k, texels) = (self.k, self.texels);
        let b = maps.len() / self.per;
        let mut pm = vec![0f32; b * texels];
        let mut c_out = vec![0f32; k * b];
        for c in 0..3 {
            for (i, m) in maps.chunks(self.per).enumerate() {
                let row = &mut pm[i * texels..(i + 1) * texels];
                for (t, v) in row.iter_mut().enumerate() {
                    *v = m.iter().map(|x| x.rgb[t][c]).product();
                }
            }
            // c_out (k × b) = L (k × texels) · P^T (texels × b).
            unsafe {
                matrixmultiply::sgemm(
                    k,
                    texels,
                    b,
                    self.dw,
                    self.lmat[c].as_ptr(),
                    texels as isize,
                    1,
                    pm.as_ptr(),
                    1,
                    texels as isize,
                    0.0,
                    c_out.as_mut_ptr(),
                    b as isize,
                    1,
                );
            }
            for li in 0..k {
                for i in 0..b {
                    self.out[(li * self.samples + first + i) * 3 + c] = c_out[li * b + i];
                }
            }
        }
    }
}

/// The product of each pixel of `traced` (positions in the valid-pixel
/// order) with every light of `lights`, as (light, traced pixel, channel)
/// rows: the view's maps traced in batches (one tracing pass), each batch
/// handed to `on_maps` too.
#[allow(clippy::too_many_arguments)]
fn view_targets(
    ctx: &Context,
    scene: &Scene,
    o: &BakeOptions,
    (n, lights): (usize, &[SphericalMap]),
    lat: &Latents,
    traced: &[u32],
    mut on_maps: impl FnMut(usize, &[SphericalMap]) -> Result<()>,
    progress: &mut impl FnMut(&Progress),
) -> Result<Vec<f32>> {
    let all = traced.len();
    let mut sums = TargetSums::new(lights, n, all, o.app.kinds().len());
    let mut done = 0;
    let each = |first: usize, maps: &[SphericalMap]| -> Result<()> {
        on_maps(first, maps)?;
        sums.add(first, maps);
        done += maps.len() / sums.per;
        progress(&Progress::Targets { done, all });
        Ok(())
    };
    let (w, h) = (o.width, o.height);
    let index = shading::trace_view(ctx, scene, w, h, n, o.app, 64, Some(traced), each)?;
    if index != lat.index {
        return Err(Error::arg(
            "bake",
            "the precompute and the tracing pass saw different pixels",
        ));
    }
    Ok(sums.out)
}

/// The samples of a bake, set up: a view's pixels or the scene's surface
/// points.
enum Source {
    View,
    Surface(SurfacePoints),
}

impl Source {
    fn new(scene: &Scene, o: &BakeOptions) -> Result<Source> {
        match o.samples {
            BakeSamples::View => Ok(Source::View),
            BakeSamples::Surface { max_edge } => {
                Ok(Source::Surface(SurfacePoints::tessellate(scene, max_edge)?))
            }
        }
    }

    /// For each training sample, the other training samples near it: within
    /// `radius` pixels in the view, or `radius` edges on the surface.
    fn neighbours(&self, data: &BakeData, width: u32, radius: usize) -> Vec<Vec<u32>> {
        match self {
            Source::View => neighbour_lists(&data.raster, &data.train_pixels, width, radius),
            Source::Surface(s) => surface_neighbour_lists(
                &s.mesh.triangles,
                s.len(),
                &data.raster,
                &data.train_pixels,
                radius,
            ),
        }
    }
}

/// For each of `members` (positions into `points`, each a surface point's
/// index among `count`), the other members at most `rings` edges away from
/// it on the mesh of `triangles`: the neighbour term's candidates.
pub fn surface_neighbour_lists(
    triangles: &[[u32; 3]],
    count: usize,
    points: &[u32],
    members: &[u32],
    rings: usize,
) -> Vec<Vec<u32>> {
    let mut adjacent: Vec<Vec<u32>> = vec![Vec::new(); count];
    for t in triangles {
        for k in 0..3 {
            let (a, b) = (t[k] as usize, t[(k + 1) % 3] as usize);
            if a < count && b < count {
                adjacent[a].push(b as u32);
                adjacent[b].push(a as u32);
            }
        }
    }
    for a in &mut adjacent {
        a.sort_unstable();
        a.dedup();
    }
    let mut member_at: Vec<Option<u32>> = vec![None; count];
    for &m in members {
        if let Some(&p) = points.get(m as usize)
            && (p as usize) < count
        {
            member_at[p as usize] = Some(m);
        }
    }
    // Breadth-first to `rings` edges, `seen` stamped with the search's id.
    let mut seen = vec![u32::MAX; count];
    let (mut front, mut next) = (Vec::new(), Vec::new());
    members
        .iter()
        .enumerate()
        .map(|(id, &m)| {
            let mut v = Vec::new();
            let Some(&start) = points.get(m as usize).filter(|&&p| (p as usize) < count) else {
                return v;
            };
            front.clear();
            front.push(start);
            seen[start as usize] = id as u32;
            for _ in 0..rings {
                next.clear();
                for &p in &front {
                    for &q in &adjacent[p as usize] {
                        if seen[q as usize] != id as u32 {
                            seen[q as usize] = id as u32;
                            next.push(q);
                            if let Some(other) = member_at[q as usize] {
                                v.push(other);
                            }
                        }
                    }
                }
                std::mem::swap(&mut front, &mut next);
            }
            v.sort_unstable();
            v
        })
        .collect()
}

/// What one tracing pass over a surface's points gives a bake: every
/// point's encoder features (the frozen front of the pixels' encoder) and
/// its targets under every light row, in the point order; and what the
/// pass set up that the interior samples' pass reuses (the bake's angles,
/// the rotated lights, the tracer).
struct SurfacePass {
    encoder: EncoderTail,
    targets: Vec<f32>,
    stats: PrecomputeStats,
    angles: (Vec<f32>, Vec<f32>),
    rotated: Vec<SphericalMap>,
    tracer: nbf::kernels::bvh::BvhTracer,
}

/// Traces every point's transport map once and keeps what the bake needs
/// of it: the encoder front's features (so that the starting latents, the
/// tail's training and the folder's latents through the baked encoder all
/// come from them, with no second tracing pass) and the targets ∫ L·T under
/// every rotated light (so that every point can be trained on). The front
/// runs on the CPU in fp32; the maps do not outlive their batch.
fn surface_pass(
    ctx: &Context,
    scene: &Scene,
    surface: &SurfacePoints,
    models: &Models,
    lights: &[BakeLight],
    o: &BakeOptions,
    progress: &mut impl FnMut(&Progress),
) -> Result<SurfacePass> {
    let points = surface.len();
    if points < 2 {
        return Err(Error::arg(
            "bake",
            format!(
                "the surface of {} has {points} points: nothing to train and hold out",
                scene.name
            ),
        ));
    }
    let t0 = Instant::now();
    let n = models.spec.encoder.map_size;
    let angles = bake_angles(o.rotations, o.held_out_rotations, o.seed);
    let rotated = rotated_lights(models, lights, (&angles.0, &angles.1));
    let mut encoder = EncoderTail::new(
        &models.spec.encoder,
        models.pixel_encoder(),
        points,
        1,
        o.lr,
    )?;
    let mut sums = TargetSums::new(&rotated, n, points, 1);
    let bvh = scene.bvh();
    let tracer = nbf::kernels::bvh::BvhTracer::from_bvh(ctx, &bvh)?;
    let records = point_records(surface, &bvh);
    let mut done = 0;
    shading::trace_records(ctx, &tracer, &records, n, App::Dpi, 64, |first, maps| {
        encoder.push_maps(first, maps)?;
        sums.add(first, maps);
        done += maps.len();
        progress(&Progress::Points { done, all: points });
        Ok(())
    })?;
    let stats = PrecomputeStats {
        valid_pixels: points,
        trace_and_encode: t0.elapsed(),
        ..Default::default()
    };
    Ok(SurfacePass {
        encoder,
        targets: sums.out,
        stats,
        angles,
        rotated,
        tracer,
    })
}

/// A surface bake's data from its pass: every point is a sample (the
/// split chooses which train), the starting latents are the front's
/// features through the starting last layer. The encoder becomes the
/// bake's tail when the tail trains.
fn surface_data(
    ctx: &Context,
    (scene, surface): (&Scene, &SurfacePoints),
    (models, lights): (&Models, &[BakeLight]),
    o: &BakeOptions,
    mut pass: SurfacePass,
    tail: &mut Option<EncoderTail>,
    progress: &mut impl FnMut(&Progress),
) -> Result<(Latents, BakeData)> {
    let points = pass.stats.valid_pixels;
    let start = pass.encoder.all_latents()?;
    let latent = models.spec.encoder.output_width();
    let lat = point_latents(
        App::Dpi,
        points,
        latent,
        start.iter().map(|&v| half::f16::from_f32(v)).collect(),
    );
    let angles = (&pass.angles.0[..], &pass.angles.1[..]);
    let rows = light_rows(ctx, models, &lat, lights, angles)?;
    let split = split_samples(&lat, o, true);
    let n = models.spec.encoder.map_size;
    let interior = interior_targets(ctx, (scene, surface), &pass, n, o, &split, progress)?;
    let t = |e: candle_core::Error| Error::arg("bake", e.to_string());
    let dev = Device::Cpu;
    let light_width = models.spec.dpi.inputs[0];
    let count = rows.train_rows.len() + rows.held_rows.len();
    let data = BakeData {
        light_z: Tensor::from_vec(rows.light_z, (count, light_width), &dev).map_err(t)?,
        pixel_z: Tensor::from_vec(start, (points, latent), &dev).map_err(t)?,
        targets: Tensor::from_vec(pass.targets, (count * points, 3), &dev).map_err(t)?,
        pixels: points,
        train_rows: rows.train_rows,
        held_rows: rows.held_rows,
        train_pixels: split.train_pixels,
        gain_pixels: split.gain_pixels,
        held_pixels: split.held_pixels,
        raster: split.traced,
        interior: Some(interior),
    };
    if o.encoder_tail {
        *tail = Some(pass.encoder);
    }
    Ok((lat, data))
}

/// `count` seeded positions inside the triangles of `surface` whose three
/// corners are all marked in `train`: each triangle drawn with probability
/// proportional to its area (a frame's pixels fall on a triangle in
/// proportion to its area, seen head-on), the position uniform in it.
pub fn interior_samples(
    surface: &SurfacePoints,
    train: &[bool],
    count: usize,
    seed: u64,
) -> Vec<InteriorSample> {
    let mesh = &surface.mesh;
    let mut eligible = Vec::new();
    let mut cumulative = Vec::new();
    let mut total = 0f64;
    for (t, tri) in mesh.triangles.iter().enumerate() {
        if !tri.iter().all(|&i| train.get(i as usize) == Some(&true)) {
            continue;
        }
        let [a, b, c] = tri.map(|i| mesh.positions[i as usize]);
        let area = 0.5 * (b - a).cross(c - a).length() as f64;
        if area > 0.0 {
            total += area;
            eligible.push(t as u32);
            cumulative.push(total);
        }
    }
    if eligible.is_empty() {
        return Vec::new();
    }
    let mut rng = Rng::new(seed ^ 0x1A7E_C0DE);
    (0..count)
        .map(|_| {
            let x = rng.f() as f64 * total;
            let k = cumulative
                .partition_point(|&c| c <= x)
                .min(eligible.len() - 1);
            let (r1, r2) = (rng.f().sqrt(), rng.f());
            InteriorSample {
                triangle: eligible[k],
                weights: [1.0 - r1, r1 * (1.0 - r2), r1 * r2],
            }
        })
        .collect()
}

/// The interior samples of a surface bake ([`BakeOptions::interior`]) and
/// their targets under every light row: their maps traced once (targets
/// only: the frame never encodes them).
fn interior_targets(
    ctx: &Context,
    (scene, surface): (&Scene, &SurfacePoints),
    pass: &SurfacePass,
    n: usize,
    o: &BakeOptions,
    split: &TracedPixels,
    progress: &mut impl FnMut(&Progress),
) -> Result<InteriorTargets> {
    let mut train = vec![false; surface.len()];
    for &p in &split.train_pixels {
        train[split.traced[p as usize] as usize] = true;
    }
    let samples = interior_samples(surface, &train, o.interior, o.seed);
    let mesh = &surface.mesh;
    let corners: Vec<[u32; 3]> = samples
        .iter()
        .map(|s| mesh.triangles[s.triangle as usize])
        .collect();
    let weights = samples.iter().map(|s| s.weights).collect();
    if samples.is_empty() {
        return Ok(InteriorTargets {
            corners,
            weights,
            targets: Vec::new(),
        });
    }
    let mut sums = TargetSums::new(&pass.rotated, n, samples.len(), 1);
    let records = interior_records(surface, &scene.bvh(), &samples)?;
    let all = samples.len();
    let mut done = 0;
    shading::trace_records(
        ctx,
        &pass.tracer,
        &records,
        n,
        App::Dpi,
        64,
        |first, maps| {
            sums.add(first, maps);
            done += maps.len();
            progress(&Progress::Interior { done, all });
            Ok(())
        },
    )?;
    Ok(InteriorTargets {
        corners,
        weights,
        targets: sums.out,
    })
}

/// The folder's surface file: the points and the bake's final latents of
/// every point (through the baked encoder).
fn write_surface(
    scene: &Scene,
    surface: &SurfacePoints,
    data: &BakeData,
    o: &BakeOptions,
) -> Result<SurfaceReport> {
    let z: Vec<f32> = data
        .pixel_z
        .flatten_all()
        .and_then(|t| t.to_vec1())
        .map_err(candle(&o.out))?;
    let latent = z.len() / surface.len().max(1);
    let latents = point_latents(
        App::Dpi,
        surface.len(),
        latent,
        z.iter().map(|&v| half::f16::from_f32(v)).collect(),
    );
    let baked = BakedSurface {
        scene_key: precompute::scene_key(scene),
        camera: scene.camera,
        surface: surface.clone(),
        latents,
    };
    write_surface_file(&o.out.join(SURFACE_FILE), &baked)?;
    Ok(SurfaceReport {
        points: surface.len(),
        triangles: surface.mesh.triangles.len(),
        max_edge: surface.max_edge,
    })
}

/// A set's errors as `bake.json` records them.
#[derive(serde::Serialize)]
struct SetJson {
    rel_error: f32,
    ratio_rgb: [f32; 3],
}

impl From<&SetError> for SetJson {
    fn from(e: &SetError) -> SetJson {
        SetJson {
            rel_error: e.rel,
            ratio_rgb: e.ratio,
        }
    }
}

/// The three sets' errors as `bake.json` records them.
#[derive(serde::Serialize)]
struct ErrorsJson {
    train: SetJson,
    held_out_pixels: SetJson,
    held_out_rotations: SetJson,
}

impl From<&BakeErrors> for ErrorsJson {
    fn from(e: &BakeErrors) -> ErrorsJson {
        ErrorsJson {
            train: (&e.train).into(),
            held_out_pixels: (&e.held_out_pixels).into(),
            held_out_rotations: (&e.held_out_rotations).into(),
        }
    }
}

/// The surface points a bake trained on and wrote.
#[derive(serde::Serialize)]
struct SurfaceJson {
    file: &'static str,
    points: usize,
    triangles: usize,
    max_edge: f32,
}

/// The view a bake trained on.
#[derive(serde::Serialize)]
struct ViewJson {
    width: u32,
    height: u32,
    eye: [f32; 3],
    target: [f32; 3],
    fov_y: f32,
}

/// A light a bake trained under, and the factor the light rule divided it by.
#[derive(serde::Serialize)]
struct LightJson<'a> {
    name: &'a str,
    scale: f64,
}

/// `bake.json`: what [`crate::bake`] read and made, for the folder's user
/// and for [`nbf::render::baked::baked_for`].
#[derive(serde::Serialize)]
struct BakeManifest<'a> {
    scene: &'a str,
    scene_key: String,
    app: &'static str,
    trained: String,
    base_weights: &'a str,
    /// "view" or "surface".
    samples: &'static str,
    #[serde(skip_serializing_if = "Option::is_none")]
    view: Option<ViewJson>,
    #[serde(skip_serializing_if = "Option::is_none")]
    surface: Option<SurfaceJson>,
    lights: Vec<LightJson<'a>>,
    train_angles_deg: Vec<f64>,
    held_out_angles_deg: Vec<f64>,
    valid_pixels: usize,
    train_pixels: usize,
    held_out_pixels: usize,
    train_fraction: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    max_train: Option<usize>,
    cover: f64,
    smooth: f64,
    smooth_radius: usize,
    steps: usize,
    batch: usize,
    lr: f64,
    seed: u64,
    precision: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    budget_s: Option<f64>,
    targets_s: f64,
    train_s: f64,
    before: ErrorsJson,
    after: ErrorsJson,
    /// Refinement of the points' latents: its settings and errors.
    #[serde(skip_serializing_if = "Option::is_none")]
    refine: Option<RefineJson>,
}

#[derive(serde::Serialize)]
struct RefineJson {
    seconds: f64,
    steps: usize,
    rows_per_step: usize,
    lr: f64,
    prior: f64,
    train: SetJson,
    held_out_rotations: SetJson,
}

/// `x` rounded to `digits` decimals (the manifest's angles and seconds).
fn rounded(x: f64, digits: i32) -> f64 {
    let k = 10f64.powi(digits);
    (x * k).round() / k
}

fn manifest_json(
    scene: &Scene,
    lights: &[BakeLight],
    scales: &[f64],
    o: &BakeOptions,
    r: &BakeReport,
    train_angles: &[f32],
    held_angles: &[f32],
) -> String {
    let c = &scene.camera;
    let angles = |a: &[f32]| a.iter().map(|&x| rounded(x as f64, 3)).collect();
    let trained = format!(
        "{} head{}",
        r.head,
        if o.encoder_tail {
            " and the pixels' encoder's last layer (the lights' encoder, the decoder and the rotation net as given)"
        } else {
            " (encoder, decoder and rotation net as given)"
        }
    );
    manifest_text(&BakeManifest {
        scene: &scene.name,
        scene_key: format!("{:016x}", precompute::scene_key(scene)),
        app: o.app.name(),
        trained,
        base_weights: &o.base,
        samples: match r.surface {
            None => "view",
            Some(_) => "surface",
        },
        view: r.surface.is_none().then(|| ViewJson {
            width: o.width,
            height: o.height,
            eye: c.eye.to_array(),
            target: c.target.to_array(),
            fov_y: c.fov_y,
        }),
        surface: r.surface.as_ref().map(|s| SurfaceJson {
            file: SURFACE_FILE,
            points: s.points,
            triangles: s.triangles,
            max_edge: s.max_edge,
        }),
        lights: lights
            .iter()
            .zip(scales)
            .map(|(l, &scale)| LightJson {
                name: &l.name,
                scale,
            })
            .collect(),
        train_angles_deg: angles(train_angles),
        held_out_angles_deg: angles(held_angles),
        valid_pixels: r.valid_pixels,
        train_pixels: r.train_pixels,
        held_out_pixels: r.held_out_pixels,
        train_fraction: o.train_fraction,
        max_train: o.max_train,
        cover: o.cover,
        smooth: o.smooth,
        smooth_radius: o.smooth_radius,
        steps: r.steps,
        batch: o.batch,
        lr: o.lr,
        seed: o.seed,
        precision: format!("{:?}", o.precision),
        budget_s: o.budget_s,
        targets_s: rounded(r.targets_s, 1),
        train_s: rounded(r.train_s, 1),
        before: (&r.before).into(),
        after: (&r.after).into(),
        refine: r.refined.as_ref().map(|e| RefineJson {
            seconds: rounded(r.refine_s, 1),
            steps: o.refine.steps,
            rows_per_step: o.refine.rows_per_step,
            lr: o.refine.lr,
            prior: o.refine.prior,
            train: (&e.train).into(),
            held_out_rotations: (&e.held_out_rotations).into(),
        }),
    })
}
