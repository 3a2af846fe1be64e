//! The training commands' printing: `nbf dataset`, the stages of
//! `nbf train` and `nbf eval`. The stages themselves are
//! `nbf_train::stages`; here they get progress bars, their reports and the
//! plots of their training curves.

use std::path::Path;
use std::time::Instant;

use nbf::nn::{LightNorm, NetSpec};
use nbf::vk::{Context, ContextOptions};
use nbf_train::data::{DatasetOptions, write_dataset};
use nbf_train::product::App;
use nbf_train::run::{LogPoint, TrainOptions};
use nbf_train::stages::{self, Folders, HeadStage, StageData};

use crate::choices::{LossChoice, PairsChoice};

#[allow(clippy::too_many_arguments)]
pub fn dataset(
    opts: &ContextOptions,
    out: &Path,
    lights: usize,
    transport: usize,
    seed: u64,
    n: usize,
    validation: bool,
    envmaps: &Path,
    palette: nbf_train::data::Palette,
    skies: f32,
    points: f32,
) -> anyhow::Result<()> {
    let ctx = Context::new(opts)?;
    let bunny_path = Path::new("data/meshes/bunny.obj");
    let bunny = if bunny_path.exists() {
        Some(nbf::scene::Mesh::load(bunny_path)?.0)
    } else {
        None
    };
    let t0 = Instant::now();
    let o = DatasetOptions {
        dir: out.to_path_buf(),
        n,
        lights,
        transports: transport,
        seed,
        validation,
        envmaps: envmaps.exists().then(|| envmaps.to_path_buf()),
        bunny,
        palette,
        skies,
        points,
    };
    if o.envmaps.is_none() {
        eprintln!(
            "warning: {} not found: procedural lights only (run scripts/fetch-data.sh)",
            envmaps.display()
        );
    }
    let hash = write_dataset(&ctx, &o, |what, done, all| {
        eprintln!("  {what}: {done}/{all}");
    })?;
    println!(
        "wrote {lights} lights and {transport} transport maps ({n}x{n}) to {} in {:.1} s; manifest fnv1a {hash}",
        out.display(),
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

/// A step counter bar (hidden under --quiet).
fn step_bar(steps: usize, quiet: bool) -> anyhow::Result<indicatif::ProgressBar> {
    let bar = if quiet {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(steps as u64)
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} train [{bar:30}] {pos}/{len} {msg} ETA {eta}",
        )?
        .progress_chars("=> "),
    );
    Ok(bar)
}

/// The progress callback of a head stage: the bar, the rate since the first
/// step of this run, and the validation lines.
fn head_progress<'a>(
    bar: &'a indicatif::ProgressBar,
    what: &'a str,
    joint: bool,
) -> impl FnMut(&LogPoint) + 'a {
    let t0 = Instant::now();
    let mut first_step = None;
    move |p: &LogPoint| {
        let s0 = *first_step.get_or_insert(p.step);
        let rate = (p.step - s0 + 1) as f64 / t0.elapsed().as_secs_f64().max(1e-9);
        bar.set_position(p.step as u64);
        if joint {
            bar.set_message(format!(
                "loss {:.4} (ED {:.4}, DPI {:.4}) {rate:.2} steps/s",
                p.loss, p.l_ed, p.l_dpi
            ));
        } else {
            bar.set_message(format!("rel. error {:.4} {rate:.1} steps/s", p.loss));
        }
        if p.val_dpi.is_finite() {
            let tpi = if p.val_tpi.is_finite() {
                format!(", TPI {:.4}", p.val_tpi)
            } else {
                String::new()
            };
            bar.println(format!(
                "step {}: validation {what} relative error {:.4}{tpi} ({rate:.2} steps/s)",
                p.step, p.val_dpi
            ));
        }
    }
}

/// The joint stage (`nbf train` without --encoder).
pub fn train(
    data: &Path,
    val: &Path,
    out: &Path,
    app: App,
    t: TrainOptionsCli,
    quiet: bool,
) -> anyhow::Result<()> {
    let o = t.options(out);
    let spec = NetSpec::default();
    let norm = t.light_norm.unwrap_or(LightNorm::PerChannel);
    let bar = step_bar(o.steps, quiet)?;
    let name = app.name();
    let kinds = stages::joint_kinds(app, o.with_tpi).join(" + ");
    let name = if o.with_tpi { "dpi and tpi" } else { name };
    let r = stages::joint_stage(
        &spec,
        app,
        Folders { data, val },
        &o,
        norm,
        |d: &StageData| {
            println!(
                "training {name}: {} lights x {} pixels ({kinds}), validating on {} samples; {} steps of {} x {} maps ({:?} pairs)",
                d.lights, d.pixels, d.validation, o.steps, o.batch, o.batch, o.pairs
            )
        },
        head_progress(&bar, "DPI", true),
    )?;
    bar.finish_and_clear();
    plot_curve(&r, &format!("joint stage ({name})"))?;
    println!(
        "trained to step {} in {:.0} s: loss {:.4}, validation DPI error {:.4}; weights in {}",
        r.step,
        r.seconds,
        r.loss,
        r.val,
        out.display()
    );
    Ok(())
}

/// `nbf eval`: the held-out comparison, and with `ship` the weights copied.
pub fn eval(
    opts: &ContextOptions,
    run: &Path,
    val: &Path,
    sg_maps: usize,
    heads: Option<&Path>,
    view: (&str, u32),
    ship: Option<&Path>,
) -> anyhow::Result<()> {
    let spec = NetSpec::default();
    let t0 = Instant::now();
    let m = stages::load_run(&spec, run, heads)?;
    let ctx = Context::new(opts)?;
    let t = stages::evaluate_run(&ctx, &m, run, heads, val, view.0, view.1, sg_maps)?;
    print!("{t}");
    println!("(evaluated in {:.0} s)", t0.elapsed().as_secs_f64());
    std::fs::write(run.join("eval.md"), &t)?;
    if let Some(dir) = ship {
        let r = stages::ship(&ctx, &m, run, heads, dir, &t)?;
        println!(
            "shipped {} to {} (regression-set DPI error {:.5})",
            r.networks.join(", "),
            dir.display(),
            r.regression_dpi
        );
    }
    Ok(())
}

/// `nbf train --head rotation`.
pub fn train_rotation_cli(
    data: &Path,
    val: &Path,
    out: &Path,
    encoder: Option<&Path>,
    t: TrainOptionsCli,
    quiet: bool,
) -> anyhow::Result<()> {
    let spec = NetSpec::default();
    let enc_path = encoder.ok_or_else(|| {
        anyhow::anyhow!("--head rotation needs --encoder RUN/encoder.safetensors")
    })?;
    let o = t.options(out);
    let bar = if quiet {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(t.steps as u64)
    };
    let r = stages::rotation_stage(
        &spec,
        Folders { data, val },
        enc_path,
        t.light_norm,
        &o,
        |lights| {
            println!(
                "training rotation on {lights} lights (encoder {})",
                enc_path.display()
            )
        },
        |p| {
            bar.set_position(p.step as u64);
            bar.set_message(format!("latent L1 {:.4}", p.loss));
            if p.val_dpi.is_finite() {
                bar.println(format!(
                    "step {}: validation latent L1 {:.4}",
                    p.step, p.val_dpi
                ));
            }
        },
    )?;
    bar.finish_and_clear();
    println!(
        "trained rotation to step {}: validation latent L1 {:.4}; weights in {}",
        r.step,
        r.val,
        out.display()
    );
    Ok(())
}

/// The second stage: a head alone in a fixed encoder's latent space.
#[allow(clippy::too_many_arguments)]
pub fn train_latent(
    data: &Path,
    extra_lights: &[std::path::PathBuf],
    val: &Path,
    out: &Path,
    encoder: &Path,
    init: Option<&Path>,
    (pixel_encoder, tail_lr_scale): (Option<&Path>, Option<f64>),
    cache: Option<&Path>,
    app: App,
    t: TrainOptionsCli,
    quiet: bool,
) -> anyhow::Result<()> {
    let o = t.options(out);
    let spec = t
        .light_sh
        .map_or_else(NetSpec::default, |l| NetSpec::default().with_light_sh(l));
    let spec = stages::head_stage_spec(&spec, app, t.hidden.as_deref(), init)?;
    let name = app.name();
    let kinds = stages::per_pixel_kinds(app).join(" + ");
    let bar = step_bar(o.steps, quiet)?;
    let s = HeadStage {
        app,
        data,
        extra_lights,
        val,
        encoder,
        init,
        mixes: t.mixes,
        loss: t.loss.into(),
        light_norm: t.light_norm,
        channel_gains: t.channel_gains,
        cache,
        pixel_encoder,
        tail_lr_scale,
    };
    let r = stages::head_stage(
        &spec,
        &s,
        &o,
        |d: &StageData| {
            println!(
                "training {name} on the latents of {} (fixed): {} lights x {} pixels ({kinds}), validating on all {} pairs; encoded in {:.0} s",
                encoder.display(),
                d.lights,
                d.pixels,
                d.validation,
                d.load_s
            );
            if let (Some((read, computed)), Some(dir)) = (d.cached, cache) {
                println!(
                    "  cache {}: {read} matrices read back, {computed} computed",
                    dir.display()
                );
            }
        },
        head_progress(&bar, name, false),
    )?;
    bar.finish_and_clear();
    plot_curve(&r, &format!("{name} head"))?;
    println!(
        "trained {name} to step {} in {:.0} s: validation relative error {:.4} (all pairs); weights in {}",
        r.step,
        r.seconds,
        r.val,
        out.display()
    );
    Ok(())
}

/// `nbf train`'s options shared by its stages.
pub struct TrainOptionsCli {
    pub steps: usize,
    pub batch: usize,
    pub lr: f64,
    pub seed: u64,
    pub every: usize,
    pub pairs: PairsChoice,
    pub mixes: usize,
    pub loss: LossChoice,
    pub light_norm: Option<LightNorm>,
    /// A head's light-feature degree (None: the shipped heads').
    pub light_sh: Option<usize>,
    /// A head's hidden widths (None: the --init head's, else the shipped heads').
    pub hidden: Option<Vec<usize>>,
    /// The annealed fraction of a head's steps.
    pub lr_decay: f64,
    /// A head's stage ends with per-channel gains.
    pub channel_gains: bool,
    /// The joint stage's pooled linear-energy weight.
    pub energy: f32,
    /// The joint stage trains a TPI head beside its DPI head.
    pub with_tpi: bool,
}

impl TrainOptionsCli {
    fn options(&self, out: &Path) -> TrainOptions {
        TrainOptions {
            steps: self.steps,
            batch: self.batch,
            lr: self.lr,
            seed: self.seed,
            every: self.every.max(1),
            out: out.to_path_buf(),
            pairs: self.pairs.into(),
            energy: self.energy,
            with_tpi: self.with_tpi,
            lr_decay: self.lr_decay,
        }
    }
}

/// The stage's training curve as a PNG beside its csv (`curve.png`,
/// `NAME-curve.png`), titled `what`.
fn plot_curve(r: &stages::StageReport, what: &str) -> anyhow::Result<()> {
    if let Some(csv) = &r.curve {
        let points = nbf_train::curve::read_csv(csv)?;
        let title = format!("{what}: training loss and validation error (CPU)");
        nbf_cli::lab::curve::plot(&points, &title, &csv.with_extension("png"))?;
    }
    Ok(())
}
