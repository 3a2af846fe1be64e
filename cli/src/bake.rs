//! `nbf bake`: the scene's own shading net (the work is in `nbf_train::bake`).

use std::path::PathBuf;

use nbf::kernels::Precision;
use nbf::vk::{Context, ContextOptions};
use nbf_train::bake::{BakeErrors, BakeLight, BakeOptions, Progress};

use crate::apps::CommonArgs;
use crate::apps::{Requested, check_validation, load_light, warn_precompute};
use crate::choices::Res;

/// `nbf bake`.
#[derive(clap::Args)]
pub struct BakeArgs {
    /// builtin:teapot, builtin:glossy, builtin:sphere, builtin:box, or an .obj/.ply mesh.
    #[arg(long, default_value = "builtin:teapot")]
    pub scene: String,
    /// The lights the scene is shown under (repeat for several): .exr/.hdr files or
    /// builtin:sky. They are rotated about the up axis during the bake.
    #[arg(long = "env", required = true)]
    pub envs: Vec<String>,
    /// The view's resolution WxH (the pixels the bake samples from; not with --surface).
    #[arg(long, default_value = "128x128")]
    pub res: Res,
    /// Bake on the scene's surface points instead of one view's pixels (DPI): the folder
    /// then holds the points and their latents, and renders from any --camera.
    #[arg(long)]
    pub surface: bool,
    /// With --surface: the longest edge of the tessellation, in scene units (default:
    /// 1/64 of the scene's bounding-box diagonal).
    #[arg(long)]
    pub max_edge: Option<f32>,
    /// Training steps, the bake's budget (default 14000 for DPI, 10000 for TPI): the same
    /// steps, and so the same baked weights, on any machine.
    #[arg(long)]
    pub steps: Option<usize>,
    /// A wall-clock cap in minutes on the targets and the training: the bake stops at
    /// whichever of --steps and the cap comes first (a capped bake depends on the
    /// machine's speed).
    #[arg(long)]
    pub minutes: Option<f64>,
    /// Share of the valid pixels (or surface points) trained on, the rest held out
    /// (default 0.3 of a view's pixels; 0.9 of the surface points: a frame shades every
    /// point, and the one tracing pass gives the targets of all of them).
    #[arg(long)]
    pub fraction: Option<f64>,
    /// The most pixels (or points) trained on (default: all of --fraction).
    #[arg(long)]
    pub max_train: Option<usize>,
    /// Share of the training pixels chosen to cover the pixels' latent space
    /// (each the pixel farthest from those chosen so far) instead of at random:
    /// rare pixels (creases, silhouettes) get trained on.
    #[arg(long, default_value_t = 0.3)]
    pub cover: f64,
    /// Weight of the neighbour term: the errors of training pixels near each other
    /// in the view (within --smooth-radius pixels, at one angle) pulled together,
    /// against the speckle SSIM punishes; 0 turns it off.
    #[arg(long, default_value_t = 10.0)]
    pub smooth: f64,
    /// The neighbour term's window half-width in pixels of the view (with --surface: in
    /// edges of the tessellated mesh).
    #[arg(long, default_value_t = 3)]
    pub smooth_radius: usize,
    /// With --surface: positions inside the triangles (whose corners all train) where
    /// the colour a frame interpolates is charged against the truth (0: none).
    #[arg(long, default_value_t = 0)]
    pub interior: usize,
    /// With --surface: the weight of that interpolated term.
    #[arg(long, default_value_t = 1.0)]
    pub interior_weight: f64,
    /// With --surface: after the training, each point's latent is fitted to its own
    /// targets under the training angles for this many steps, the head fixed (0: the
    /// latents stay the baked encoder's).
    #[arg(long, default_value_t = nbf_train::refine::REFINE_STEPS)]
    pub refine_steps: usize,
    /// The training angles each refinement step reads per point.
    #[arg(long, default_value_t = 12)]
    pub refine_rows: usize,
    /// The refinement's starting learning rate.
    #[arg(long, default_value_t = 1e-3)]
    pub refine_lr: f64,
    /// Weight of the refinement's pull towards the encoder's latent.
    #[arg(long, default_value_t = 0.0)]
    pub refine_prior: f64,
    /// Held-out pixels validated on (a seeded sample of the rest; the bake traces
    /// targets for the training pixels and these only).
    #[arg(long, default_value_t = 2048)]
    pub held_out_pixels: usize,
    /// Training angles per light about the up axis (0 degrees is one).
    #[arg(long, default_value_t = 24)]
    pub rotations: usize,
    /// Held-out angles per light (validation).
    #[arg(long, default_value_t = 8)]
    pub held_out_rotations: usize,
    /// Pairs (light angle, pixel) per step.
    #[arg(long, default_value_t = 1024)]
    pub batch: usize,
    /// Starting learning rate (cosine decay to a tenth).
    #[arg(long, default_value_t = 3e-3)]
    pub lr: f64,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Train the head alone: the pixels keep the starting encoder (by
    /// default the last layer of the pixels' encoder trains beside the head,
    /// the lights keep theirs, and the folder gets its own pixel encoder)
    #[arg(long)]
    pub head_only: bool,
    /// The baked weights folder (new, empty, or this bake's own to resume).
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub common: CommonArgs,
}

fn errors_line(e: &BakeErrors) -> String {
    format!(
        "train {:.4}, held-out pixels {:.4}, held-out rotations {:.4} (prediction/truth R {:.2} G {:.2} B {:.2})",
        e.train.rel,
        e.held_out_pixels.rel,
        e.held_out_rotations.rel,
        e.held_out_rotations.ratio[0],
        e.held_out_rotations.ratio[1],
        e.held_out_rotations.ratio[2]
    )
}

pub fn bake(opts: &ContextOptions, requested: Requested, a: BakeArgs) -> anyhow::Result<()> {
    let t0 = std::time::Instant::now();
    // The starting weights are given by --weights; the output folder is not them.
    let (scene, app) = a.common.scene(&a.scene)?;
    let Res { w, h } = a.res;
    let ctx = Context::new(opts)?;
    let p = requested.precision(&ctx)?;
    let models = a.common.models()?;
    let n = models.spec.encoder.map_size;
    let lights = a
        .envs
        .iter()
        .map(|e| {
            Ok(BakeLight {
                name: e.clone(),
                map: load_light(e, n)?,
            })
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let o = bake_options(&a, app, p)?;
    let on = if a.surface {
        "its surface points".to_string()
    } else {
        format!("{w}x{h}")
    };
    println!(
        "nbf bake: {} under {} at {on}, {} head, {} of the {}{} x {} training angles per light ({} held out), {} steps{}; into {}",
        scene.name,
        a.envs.join(", "),
        app.name().to_uppercase(),
        o.train_fraction,
        if a.surface { "points" } else { "pixels" },
        o.max_train
            .map_or(String::new(), |m| format!(" (at most {m})")),
        a.rotations,
        a.held_out_rotations,
        o.steps,
        o.budget_s
            .map_or(String::new(), |b| format!(" or {:.1} min", b / 60.0)),
        a.out.display()
    );
    let mut bar = BakeBar::new(a.common.quiet, &a.out)?;
    let report = nbf_train::bake::bake(&ctx, &scene, &models, &lights, &o, |pr| bar.show(pr));
    drop(bar);
    let r = report?;
    warn_precompute(&r.precompute);
    if let Some(s) = &r.surface {
        println!(
            "  surface: {} points, {} triangles (edges up to {:.4}); every point's maps traced once ({:.1} s) for the targets and the latents through the baked encoder",
            s.points, s.triangles, s.max_edge, r.targets_s
        );
    }
    println!(
        "  {} valid {}, {} trained on, {} held out validated on; {} steps; targets {:.1} s, training {:.1} s{}",
        r.valid_pixels,
        if r.surface.is_some() {
            "points"
        } else {
            "pixels"
        },
        r.train_pixels,
        r.held_out_pixels,
        r.steps,
        r.targets_s,
        r.train_s,
        if r.resumed { " (resumed)" } else { "" }
    );
    println!("  relative error before: {}", errors_line(&r.before));
    println!("  relative error after:  {}", errors_line(&r.after));
    if let Some(e) = &r.refined {
        println!(
            "  with the points' latents refined ({} steps, {:.1} s): train {:.4}, held-out rotations {:.4}",
            a.refine_steps, r.refine_s, e.train.rel, e.held_out_rotations.rel
        );
    }
    println!(
        "wrote the baked weights and {} into {} in {:.1} s; use them with --weights {}",
        nbf::render::baked::MANIFEST,
        r.out.display(),
        t0.elapsed().as_secs_f64(),
        r.out.display()
    );
    check_validation(&ctx)
}

/// The share of a surface's points a surface bake trains on by default.
const SURFACE_FRACTION: f64 = 0.9;

/// The bake's options from the command line (`p`: the render's precision).
fn bake_options(a: &BakeArgs, app: nbf::App, p: Precision) -> anyhow::Result<BakeOptions> {
    let Res { w, h } = a.res;
    let mut o = BakeOptions::new(app, &a.out);
    o.width = w;
    o.height = h;
    if a.surface {
        if app != nbf::App::Dpi {
            anyhow::bail!(
                "--surface bakes DPI scenes: glossy transport depends on the view (bake {} without --surface)",
                a.scene
            );
        }
        o.samples = nbf_train::bake::BakeSamples::Surface {
            max_edge: a.max_edge,
        };
        o.max_train = a.max_train;
    } else if a.max_edge.is_some() {
        anyhow::bail!("--max-edge is the surface tessellation's: give it with --surface");
    } else {
        o.max_train = a.max_train;
    }
    if o.max_train == Some(0) {
        anyhow::bail!("--max-train 0: the bake needs a point or pixel to train on");
    }
    if let Some(m) = a.minutes {
        if !(m > 0.0 && m.is_finite()) {
            anyhow::bail!("--minutes {m}: a positive number of minutes");
        }
        o.budget_s = Some(m * 60.0);
    }
    if let Some(steps) = a.steps {
        o.steps = steps;
    }
    o.train_fraction = a.fraction.unwrap_or(if a.surface {
        SURFACE_FRACTION
    } else {
        o.train_fraction
    });
    o.cover = a.cover;
    o.smooth = a.smooth;
    o.smooth_radius = a.smooth_radius;
    o.held_out_sample = a.held_out_pixels;
    o.interior = a.interior;
    if !(a.interior_weight >= 0.0 && a.interior_weight.is_finite()) {
        anyhow::bail!(
            "--interior-weight {}: a finite weight of at least 0",
            a.interior_weight
        );
    }
    o.interior_weight = a.interior_weight;
    if !(a.refine_lr > 0.0 && a.refine_lr.is_finite()) {
        anyhow::bail!("--refine-lr {}: a positive learning rate", a.refine_lr);
    }
    if !(a.refine_prior >= 0.0 && a.refine_prior.is_finite()) {
        anyhow::bail!(
            "--refine-prior {}: a finite weight of at least 0",
            a.refine_prior
        );
    }
    o.refine = nbf_train::refine::RefineSettings {
        steps: a.refine_steps,
        rows_per_step: a.refine_rows.max(1),
        lr: a.refine_lr,
        prior: a.refine_prior,
        seed: a.seed,
    };
    o.rotations = a.rotations;
    o.held_out_rotations = a.held_out_rotations;
    o.batch = a.batch.max(1);
    o.lr = a.lr;
    o.seed = a.seed;
    o.encoder_tail = !a.head_only;
    o.precision = p;
    o.cache_dir = a.common.cache_dir();
    o.base = a
        .common
        .weights
        .as_ref()
        .map_or("shipped".into(), |d| d.display().to_string());
    Ok(o)
}

/// The bake's progress: the precompute's bar while the view's latents are
/// traced, then one bar for the targets and one for the training steps.
struct BakeBar {
    bar: indicatif::ProgressBar,
    target_style: indicatif::ProgressStyle,
    points_style: indicatif::ProgressStyle,
    interior_style: indicatif::ProgressStyle,
    refine_style: indicatif::ProgressStyle,
    train_style: indicatif::ProgressStyle,
    stage: u8,
    last_val: f32,
    latents: Option<crate::progress::PrecomputeBar>,
    quiet: bool,
    out: PathBuf,
}

impl BakeBar {
    fn new(quiet: bool, out: &std::path::Path) -> anyhow::Result<BakeBar> {
        let bar = if quiet {
            indicatif::ProgressBar::hidden()
        } else {
            indicatif::ProgressBar::new(1)
        };
        let style = |t: &str| -> anyhow::Result<indicatif::ProgressStyle> {
            Ok(indicatif::ProgressStyle::with_template(t)?.progress_chars("=> "))
        };
        Ok(BakeBar {
            bar,
            target_style: style("{spinner} targets [{bar:30}] {pos}/{len} samples ETA {eta}")?,
            points_style: style(
                "{spinner} surface points' maps [{bar:30}] {pos}/{len} points ETA {eta}",
            )?,
            interior_style: style(
                "{spinner} inside the triangles [{bar:30}] {pos}/{len} samples ETA {eta}",
            )?,
            refine_style: style(
                "{spinner} refining the points' latents [{bar:30}] {pos}/{len} points ETA {eta}",
            )?,
            train_style: style("{spinner} bake [{bar:30}] {msg} ETA {eta}")?,
            stage: 0,
            last_val: f32::NAN,
            latents: Some(crate::progress::PrecomputeBar::new(quiet)),
            quiet,
            out: out.to_path_buf(),
        })
    }

    fn show(&mut self, pr: &Progress) {
        let bar = &self.bar;
        match pr {
            Progress::Latents { done, all, rays } => {
                let quiet = self.quiet;
                self.latents
                    .get_or_insert_with(|| crate::progress::PrecomputeBar::new(quiet))
                    .update(*done, *all, *rays);
            }
            Progress::Targets { done, all } => {
                self.latents = None;
                if self.stage != 1 {
                    self.stage = 1;
                    bar.set_style(self.target_style.clone());
                    bar.set_length(*all as u64);
                    bar.reset_eta();
                }
                bar.set_position(*done as u64);
            }
            Progress::Resumed { step, spent_s } => {
                bar.println(format!(
                    "resuming the bake in {} at step {step} ({spent_s:.0} s spent)",
                    self.out.display()
                ));
            }
            Progress::Points { done, all }
            | Progress::Interior { done, all }
            | Progress::Refine { done, all } => {
                self.latents = None;
                let (stage, style) = match pr {
                    Progress::Points { .. } => (4, &self.points_style),
                    Progress::Interior { .. } => (5, &self.interior_style),
                    _ => (6, &self.refine_style),
                };
                if self.stage != stage {
                    self.stage = stage;
                    bar.set_style(style.clone());
                    bar.set_length(*all as u64);
                    bar.reset_eta();
                }
                bar.set_position(*done as u64);
            }
            Progress::Step {
                step,
                steps,
                spent_s,
                budget_s,
                loss,
                val,
            } => {
                self.latents = None;
                if self.stage != 2 {
                    self.stage = 2;
                    bar.set_style(self.train_style.clone());
                    bar.reset_eta();
                    bar.set_length(1000);
                }
                // Progress is whichever of the steps and the cap binds first.
                let f = (*step as f64 / (*steps).max(1) as f64)
                    .max(budget_s.map_or(0.0, |b| spent_s / b))
                    .min(1.0);
                bar.set_position((f * 1000.0) as u64);
                if val.is_finite() {
                    self.last_val = *val;
                }
                bar.set_message(format!(
                    "step {step}/{steps}, loss {loss:.4}, held-out {:.4}, {spent_s:.0} s",
                    self.last_val
                ));
            }
        }
    }
}

impl Drop for BakeBar {
    fn drop(&mut self) {
        self.bar.finish_and_clear();
    }
}
