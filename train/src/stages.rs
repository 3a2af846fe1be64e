//! The training stages as whole jobs, as `nbf train` and `nbf eval` run
//! them: each reads its data folders, trains (resuming from the output
//! folder's checkpoint), and writes what it made — the fp16 weights the
//! kernels read, fp32 masters in `fp32/` (to fine-tune from without the
//! checkpoint), the training curve (csv) and a manifest. Progress
//! goes to a callback; the caller shows it and prints the report.
//!
//! - [`joint_stage`]: encoder, decoder and the DPI (or TPI) head together;
//! - [`head_stage`]: a head alone in a fixed encoder's latent space;
//! - [`rotation_stage`]: the rotation net in a fixed encoder's latent space;
//! - [`evaluate_run`] and [`ship`]: the held-out comparison of a run, and
//!   its weights copied (with masters and a manifest) to a models folder.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::Device;

use super::cache::MatrixCache;
use super::data::{Shard, apply_light_norm, load_kind, load_kind_shards};
use super::latent::{CacheKeys, LatentData, PixelTail, encode_all, train_head};
use super::manifest_text;
use super::model::HeadLoss;
use super::product::{App, ProductModel};
use super::run::{LogPoint, TrainOptions};
use super::tail::EncoderTail;
use super::trainer::{rotation_error, train_product, train_rotation, validate, validate_with};
use super::{TrainConvNet, TrainMlp, eval};
use nbf::error::{Error, Result};
use nbf::hash::fnv1a_of;
use nbf::nn::models::{PIXEL_ENCODER_FILE, PIXEL_ENCODER_NAME};
use nbf::nn::{ConvWeights, LightNorm, MlpSpec, MlpWeights, NetSpec, WeightsDtype};
use nbf::render::shading::NeuralShading;
use nbf::sphere::octahedral::SphericalMap;
use nbf::vk::Context;

/// A candle error of a stage, named by what the stage was doing.
fn tr(stage: &str) -> impl FnOnce(candle_core::Error) -> Error + '_ {
    move |e| Error::Training {
        stage: stage.to_string(),
        why: e.to_string(),
    }
}

/// The per-pixel map kinds of an application's training data.
pub fn per_pixel_kinds(app: App) -> &'static [&'static str] {
    match app {
        App::Dpi => &["transport"],
        App::Tpi => &["visibility", "brdf"],
    }
}

/// The per-pixel map kinds the joint stage loads: the application's, and
/// with the shared stage's TPI head beside a DPI head the TPI kinds after.
pub fn joint_kinds(app: App, with_tpi: bool) -> Vec<&'static str> {
    let mut kinds = per_pixel_kinds(app).to_vec();
    if with_tpi {
        kinds.extend(per_pixel_kinds(App::Tpi));
    }
    kinds
}

/// The network spec of an application's head.
fn head_spec(spec: &NetSpec, app: App) -> &MlpSpec {
    match app {
        App::Dpi => &spec.dpi,
        App::Tpi => &spec.tpi,
    }
}

/// The light maps of `dir` (and of each of `extra`) and its per-pixel maps of
/// `kinds`, refused when a kind is missing or a map is not `n`×`n`.
#[allow(clippy::type_complexity)]
pub fn load_maps(
    dir: &Path,
    extra: &[PathBuf],
    kinds: &[&str],
    n: usize,
) -> Result<(Vec<SphericalMap>, Vec<Vec<SphericalMap>>)> {
    let m = load_shards(dir, extra, kinds, n)?;
    Ok((m.lights, m.per_pixel))
}

/// Maps as [`load_maps`] reads them, with the shards they came from.
pub struct LoadedMaps {
    pub lights: Vec<SphericalMap>,
    pub light_shards: Vec<Shard>,
    /// Per kind of `kinds`.
    pub per_pixel: Vec<Vec<SphericalMap>>,
    pub pixel_shards: Vec<Vec<Shard>>,
}

/// [`load_maps`] with every map's shard.
pub fn load_shards(dir: &Path, extra: &[PathBuf], kinds: &[&str], n: usize) -> Result<LoadedMaps> {
    let bad = |d: &Path, why: String| Error::BadFile {
        path: d.to_path_buf(),
        why,
    };
    let (mut lights, mut light_shards) = load_kind_shards(dir, "light")?;
    for e in extra {
        let (more, shards) = load_kind_shards(e, "light")?;
        if more.is_empty() {
            return Err(bad(e, "no light shards".into()));
        }
        lights.extend(more);
        light_shards.extend(shards);
    }
    let (per_pixel, pixel_shards): (Vec<_>, Vec<_>) = kinds
        .iter()
        .map(|k| load_kind_shards(dir, k))
        .collect::<Result<Vec<_>>>()?
        .into_iter()
        .unzip();
    for (what, m) in
        std::iter::once(("light", &lights)).chain(kinds.iter().copied().zip(&per_pixel))
    {
        if m.is_empty() {
            return Err(bad(dir, format!("no {what} shards")));
        }
        if let Some(x) = m.iter().find(|x| x.n != n) {
            return Err(bad(
                dir,
                format!("{what} maps of {0}x{0}, the networks take {n}x{n}", x.n),
            ));
        }
    }
    Ok(LoadedMaps {
        lights,
        light_shards,
        per_pixel,
        pixel_shards,
    })
}

/// The light rule of a stage on a fixed encoder: the encoder file's
/// (`norm`), and an error when the caller asked for another.
pub fn check_light_norm(
    asked: Option<LightNorm>,
    norm: LightNorm,
    encoder: &Path,
) -> Result<LightNorm> {
    if let Some(asked) = asked.filter(|&a| a != norm) {
        return Err(Error::BadFile {
            path: encoder.to_path_buf(),
            why: format!(
                "trained on the {} light rule, not the {} rule asked for",
                norm.as_str(),
                asked.as_str()
            ),
        });
    }
    Ok(norm)
}

/// A training curve file: `curve` (created with its header when new) open
/// for appending.
fn open_curve(curve: &Path) -> Result<std::fs::File> {
    if !curve.exists() {
        std::fs::write(curve, "step,loss,l_ed,l_dpi,val_dpi\n").map_err(Error::io(curve))?;
    }
    std::fs::OpenOptions::new()
        .append(true)
        .open(curve)
        .map_err(Error::io(curve))
}

/// Writes `w` as OUT/FILE (fp16) and OUT/fp32/FILE (fp32).
fn save_fp16_and_master(
    out: &Path,
    file: &str,
    mut save: impl FnMut(&Path, WeightsDtype) -> Result<()>,
) -> Result<()> {
    let masters = out.join("fp32");
    std::fs::create_dir_all(&masters).map_err(Error::io(&masters))?;
    save(&out.join(file), WeightsDtype::F16)?;
    save(&masters.join(file), WeightsDtype::F32)
}

/// A stage's data folders (`nbf dataset` output).
#[derive(Clone, Copy, Debug)]
pub struct Folders<'a> {
    /// Training data.
    pub data: &'a Path,
    /// Validation data (`nbf dataset --validation`).
    pub val: &'a Path,
}

/// What a stage reached.
#[derive(Clone, Debug)]
pub struct StageReport {
    /// The step the weights are from.
    pub step: usize,
    /// The last logged training loss (NaN when none was logged).
    pub loss: f32,
    /// The validation error of the written weights (the stage's own
    /// measure: the relative error of a head, the latent L1 of the rotation net).
    pub val: f32,
    /// Wall-clock seconds of the stage.
    pub seconds: f64,
    /// The training curve the stage appended to (`curve.csv` of the joint
    /// stage, `NAME-curve.csv` of a head stage; [`crate::curve::read_csv`]
    /// reads it); None for a stage without one.
    pub curve: Option<std::path::PathBuf>,
}

/// What [`joint_stage`] and [`head_stage`] tell before they train.
#[derive(Clone, Debug)]
pub struct StageData {
    pub lights: usize,
    pub pixels: usize,
    /// Samples the validation runs on.
    pub validation: usize,
    /// Seconds spent loading (and for a head stage, encoding) the data.
    pub load_s: f64,
    /// A head stage's cached matrices (latents of a shard, targets of a
    /// light shard): (read back, computed); None without a cache.
    pub cached: Option<(usize, usize)>,
}

/// The joint stage's `manifest.json`.
#[derive(serde::Serialize)]
struct JointManifest {
    netspec: String,
    light_norm: &'static str,
    data: String,
    steps: usize,
    batch: usize,
    lr: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    lr_decay: Option<f64>,
    seed: u64,
    #[serde(skip_serializing_if = "Option::is_none")]
    energy: Option<f32>,
    final_loss: f32,
    final_l_ed: f32,
    final_l_dpi: f32,
    val_dpi_rel_error: f32,
    #[serde(skip_serializing_if = "Option::is_none")]
    with_tpi: Option<bool>,
    #[serde(skip_serializing_if = "Option::is_none")]
    val_tpi_rel_error: Option<f32>,
}

/// The joint stage: encoder, decoder and `app`'s head trained together on
/// DATA (validated on VAL) into `o.out`: the weights, `fp32/` masters,
/// `curve.csv` and `manifest.json`.
pub fn joint_stage(
    spec: &NetSpec,
    app: App,
    Folders { data, val }: Folders,
    o: &TrainOptions,
    norm: LightNorm,
    on_data: impl FnOnce(&StageData),
    mut on_step: impl FnMut(&LogPoint),
) -> Result<StageReport> {
    let t0 = Instant::now();
    // The joint stage trains its head on latents alone (the second stage
    // adds any light features, starting their columns at zero).
    let spec = &spec.with_light_sh(0);
    let name = app.name();
    let kinds = &joint_kinds(app, o.with_tpi)[..];
    let (mut lights, per_pixel) = load_maps(data, &[], kinds, spec.encoder.map_size)?;
    let (mut vl, vpp) = load_maps(val, &[], kinds, spec.encoder.map_size)?;
    apply_light_norm(&mut lights, norm);
    apply_light_norm(&mut vl, norm);
    let pp: Vec<&[_]> = per_pixel.iter().map(|v| &v[..]).collect();
    let vp: Vec<&[_]> = vpp.iter().map(|v| &v[..]).collect();
    on_data(&StageData {
        lights: lights.len(),
        pixels: pp[0].len(),
        validation: vp.iter().map(|v| v.len()).fold(vl.len(), usize::min),
        load_s: t0.elapsed().as_secs_f64(),
        cached: None,
    });
    let out = &o.out;
    std::fs::create_dir_all(out).map_err(Error::io(out))?;
    let curve = out.join("curve.csv");
    let mut csv = open_curve(&curve)?;
    let (m, log, step, tpi) = train_product(spec, app, (&lights, &pp), (&vl, &vp), o, |p| {
        let _ = writeln!(
            csv,
            "{},{},{},{},{}",
            p.step, p.loss, p.l_ed, p.l_dpi, p.val_dpi
        );
        on_step(p);
    })
    .map_err(tr("joint stage"))?;
    drop(csv);
    let points = super::curve::read_csv(&curve)?;
    let export = tr("exporting the joint stage's weights");
    let (enc, dec, net) = (
        m.encoder.export().map_err(export)?,
        m.decoder.export().map_err(tr("exporting the decoder"))?,
        m.net.export().map_err(tr("exporting the head"))?,
    );
    save_fp16_and_master(out, "encoder.safetensors", |p, d| {
        enc.save_encoder(p, &spec.encoder, d, norm)
    })?;
    save_fp16_and_master(out, "decoder.safetensors", |p, d| {
        dec.save(p, "decoder", &spec.decoder, d)
    })?;
    save_fp16_and_master(out, &format!("{name}.safetensors"), |p, d| {
        net.save(p, name, head_spec(spec, app), d)
    })?;
    if let Some(w) = &tpi {
        save_fp16_and_master(out, "tpi.safetensors", |p, d| {
            w.save(p, "tpi", &spec.tpi, d)
        })?;
    }
    // The last logged losses (of this run, or from curve.csv when the
    // checkpoint was already at `steps`), and the validation error now.
    let last = log
        .last()
        .copied()
        .or_else(|| points.iter().rev().find(|p| p.step == step).copied())
        .unwrap_or(LogPoint {
            step,
            ..Default::default()
        });
    // Validated at the last step already (every checkpoint step is): reuse it.
    let val_last = match log.last() {
        Some(p) if p.step == step && p.val_dpi.is_finite() => p.val_dpi,
        // The DPI head's error (the shared stage's first per-pixel list).
        _ => validate(&m, &vl, &vp[..app.kinds().len()], &Device::Cpu).map_err(tr("validation"))?,
    };
    // Fields only some runs use are written only then, so that earlier
    // runs' manifests read as before.
    let with_tpi = o.with_tpi.then_some(true);
    let manifest = JointManifest {
        netspec: format!("{:016x}", fnv1a_of(format!("{spec:?}").as_bytes())),
        light_norm: norm.as_str(),
        data: data.display().to_string(),
        steps: last.step,
        batch: o.batch,
        lr: o.lr,
        lr_decay: (o.lr_decay > 0.0).then_some(o.lr_decay),
        seed: o.seed,
        energy: (o.energy > 0.0).then_some(o.energy),
        final_loss: last.loss,
        final_l_ed: last.l_ed,
        final_l_dpi: last.l_dpi,
        val_dpi_rel_error: val_last,
        with_tpi,
        val_tpi_rel_error: log.last().map(|p| p.val_tpi).filter(|_| o.with_tpi),
    };
    let manifest = manifest_text(&manifest);
    let mp = out.join("manifest.json");
    std::fs::write(&mp, manifest).map_err(Error::io(&mp))?;
    Ok(StageReport {
        step: last.step,
        loss: last.loss,
        val: val_last,
        seconds: t0.elapsed().as_secs_f64(),
        curve: Some(curve),
    })
}

/// A head stage's inputs beyond the options.
#[derive(Clone, Debug)]
pub struct HeadStage<'a> {
    pub app: App,
    /// Training data (lights and per-pixel maps).
    pub data: &'a Path,
    /// A folder of more training lights added to DATA's.
    pub extra_lights: &'a [PathBuf],
    /// Validation data.
    pub val: &'a Path,
    /// The fixed encoder whose latent space the head works in.
    pub encoder: &'a Path,
    /// The head's starting weights (None: seeded He initialisation).
    pub init: Option<&'a Path>,
    /// Tinted mixtures of three training lights added as lights.
    pub mixes: usize,
    pub loss: HeadLoss,
    /// The light rule asked for (None: the encoder's).
    pub light_norm: Option<LightNorm>,
    /// Ends the stage with one gain per output channel: the ratio of the
    /// head's sums to the targets' on training pairs, folded into its last
    /// layer (see [`GAIN_PAIRS`]).
    pub channel_gains: bool,
    /// A folder for the latents and targets computed from the data
    /// ([`MatrixCache`]; None: computed every time, nothing written).
    pub cache: Option<&'a Path>,
    /// The encoder of the per-pixel maps where it is not `encoder` (a
    /// pixels' encoder an earlier stage trained; the lights keep
    /// `encoder`, whose latent space the rotation net works in).
    pub pixel_encoder: Option<&'a Path>,
    /// Also train the last layer of the pixels' encoder beside the head, at
    /// the head's learning rate times this factor: the stage then writes
    /// its own pixels' encoder ([`PIXEL_ENCODER_FILE`]).
    pub tail_lr_scale: Option<f64>,
}

/// Training pairs the channel gains of [`HeadStage::channel_gains`] are
/// fitted on: a seeded sample (a sum over 2¹⁸ pairs has a relative standard
/// error far below the gains' size, about 1e-3 where they correct 2–4 %).
pub const GAIN_PAIRS: usize = 1 << 18;

/// The spec a head stage trains: `base` with `app`'s head of `hidden` widths,
/// or, without them, of the widths of the `init` head's file (a pass that
/// goes on from a wider head keeps its shape), else `base`'s.
pub fn head_stage_spec(
    base: &NetSpec,
    app: App,
    hidden: Option<&[usize]>,
    init: Option<&Path>,
) -> Result<NetSpec> {
    let mut spec = base.clone();
    let hs = match app {
        App::Dpi => &mut spec.dpi,
        App::Tpi => &mut spec.tpi,
    };
    let widths = match (hidden, init) {
        (Some(h), _) => h.to_vec(),
        (None, Some(p)) => {
            let bytes = std::fs::read(p).map_err(Error::io(p))?;
            nbf::nn::head_spec(&bytes, p, app.name(), hs)?.hidden
        }
        (None, None) => return Ok(spec),
    };
    *hs = hs.with_hidden(&widths)?;
    Ok(spec)
}

/// The second stage: `s.app`'s head alone on the fixed encoder's latents
/// (see [`crate::latent`]); writes OUT/NAME.safetensors (and its
/// master), OUT/NAME-manifest.json and OUT/NAME-curve.csv.
pub fn head_stage(
    spec: &NetSpec,
    s: &HeadStage,
    o: &TrainOptions,
    on_data: impl FnOnce(&StageData),
    mut on_step: impl FnMut(&LogPoint),
) -> Result<StageReport> {
    let name = s.app.name();
    let hs = head_spec(spec, s.app);
    let kinds = per_pixel_kinds(s.app);
    let dev = Device::Cpu;
    let (enc_w, norm) = ConvWeights::load_encoder(s.encoder, &spec.encoder)?;
    let norm = check_light_norm(s.light_norm, norm, s.encoder)?;
    let enc = TrainConvNet::from_weights(&spec.encoder, &enc_w, &dev)
        .map_err(tr("loading the encoder"))?;
    let init_w = starting_head(hs, s, o.seed)?;
    let t0 = Instant::now();
    let encoder_bytes = std::fs::read(s.encoder).map_err(Error::io(s.encoder))?;
    let encoder_key = nbf::hash::fnv1a_words(&encoder_bytes);
    let cache = s.cache.map(MatrixCache::new);
    let loader = StageLoader {
        spec,
        hs,
        kinds,
        norm,
        enc: &enc,
        cache: cache.as_ref(),
        encoder_key,
        seed: o.seed,
        keep_maps: s.pixel_encoder.is_some() || s.tail_lr_scale.is_some(),
    };
    let (mut train, train_maps) = loader.load(s.data, s.extra_lights, s.mixes)?;
    let (mut vald, val_maps) = loader.load(s.val, &[], 0)?;
    let pix_w = match s.pixel_encoder {
        Some(p) => Some(ConvWeights::load(p, "encoder", &spec.encoder)?),
        None => None,
    };
    let encoders = PixelEncoders {
        spec,
        weights: pix_w.as_ref().unwrap_or(&enc_w),
        given: pix_w.is_some(),
        tail_lr: s.tail_lr_scale.map(|x| o.lr * x),
    };
    let mut tails = encoders.apply((&mut train, train_maps), (&mut vald, val_maps))?;
    on_data(&StageData {
        lights: train.n_lights,
        pixels: train.n_pixels,
        validation: vald.n_lights * vald.n_pixels,
        load_s: t0.elapsed().as_secs_f64(),
        cached: cache.as_ref().map(MatrixCache::counts),
    });
    let out = &o.out;
    std::fs::create_dir_all(out).map_err(Error::io(out))?;
    let curve = out.join(format!("{name}-curve.csv"));
    let mut csv = open_curve(&curve)?;
    let t1 = Instant::now();
    let pixel_tail = match (&mut tails, s.tail_lr_scale) {
        (Some((t, v)), Some(lr_scale)) => Some(PixelTail {
            train: t,
            val: v,
            lr_scale,
        }),
        _ => None,
    };
    let (net, log, step) = train_head(
        name,
        hs,
        &init_w,
        &mut train,
        &mut vald,
        o,
        s.loss,
        o.lr_decay,
        pixel_tail,
        |p| {
            let _ = writeln!(csv, "{},{},,{},{}", p.step, p.loss, p.l_dpi, p.val_dpi);
            on_step(p);
        },
    )
    .map_err(tr("head stage"))?;
    drop(csv);
    let (net, w, gains) = channel_gains(net, hs, &train, s.channel_gains.then_some(o.seed))?;
    save_fp16_and_master(out, &format!("{name}.safetensors"), |p, d| {
        w.save(p, name, hs, d)
    })?;
    save_pixel_encoder(out, spec, &tails, s.pixel_encoder.zip(pix_w.as_ref()))?;
    let val_last = match log.last() {
        Some(p) if gains.is_none() && p.step == step && p.val_dpi.is_finite() => p.val_dpi,
        _ => vald.error(&net).map_err(tr("validation"))?,
    };
    let last_loss = log.last().map_or(f32::NAN, |p| p.loss);
    let mp = out.join(format!("{name}-manifest.json"));
    let facts = HeadFacts {
        hs,
        encoder_fnv1a: fnv1a_of(&encoder_bytes),
        train: &train,
        step,
        last_loss,
        gains: gains.as_deref(),
        val_last,
    };
    std::fs::write(&mp, head_manifest(s, o, &facts)).map_err(Error::io(&mp))?;
    Ok(StageReport {
        step,
        loss: last_loss,
        val: val_last,
        seconds: t1.elapsed().as_secs_f64(),
        curve: Some(curve),
    })
}

/// The head's weights, with a gain per output channel divided out where
/// `seed` is some. The relative loss is median-like: its optimum can leave
/// a channel's sum a few percent under the targets' (a colour cast). A gain
/// per channel fitted on training pairs removes it; nothing held out is
/// seen.
fn channel_gains(
    net: TrainMlp,
    hs: &MlpSpec,
    train: &LatentData,
    seed: Option<u64>,
) -> Result<(TrainMlp, MlpWeights, Option<Vec<f64>>)> {
    let mut w = net.export().map_err(tr("exporting the head"))?;
    let Some(seed) = seed else {
        return Ok((net, w, None));
    };
    let r = train
        .channel_ratio(&net, GAIN_PAIRS, seed ^ 0x6A1E)
        .map_err(tr("fitting the channel gains"))?;
    w.divide_outputs(&r);
    let net = TrainMlp::from_weights(hs, &w, &Device::Cpu).map_err(tr("the gained head"))?;
    Ok((net, w, Some(r)))
}

/// What a head stage's manifest records beside its options.
struct HeadFacts<'a> {
    hs: &'a MlpSpec,
    encoder_fnv1a: u64,
    train: &'a LatentData,
    step: usize,
    last_loss: f32,
    gains: Option<&'a [f64]>,
    val_last: f32,
}

/// A head stage's `NAME-manifest.json`.
#[derive(serde::Serialize)]
struct HeadManifest<'a> {
    encoder: String,
    encoder_fnv1a: String,
    init: String,
    hidden: &'a [usize],
    data: String,
    extra_lights: String,
    lights: usize,
    mixes: usize,
    pixels: usize,
    steps: usize,
    batch: usize,
    lr: f64,
    lr_decay: f64,
    seed: u64,
    loss: &'static str,
    final_loss: f32,
    channel_gains: Option<&'a [f64]>,
    pixel_encoder: Option<String>,
    tail_lr_scale: Option<f64>,
    val_rel_error: f32,
}

fn head_manifest(s: &HeadStage, o: &TrainOptions, f: &HeadFacts) -> String {
    let train = f.train;
    manifest_text(&HeadManifest {
        encoder: s.encoder.display().to_string(),
        encoder_fnv1a: format!("{:016x}", f.encoder_fnv1a),
        init: s.init.map_or("he".into(), |p| p.display().to_string()),
        hidden: &f.hs.hidden,
        data: s.data.display().to_string(),
        extra_lights: s
            .extra_lights
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(","),
        lights: train.n_lights - train.mixes.len(),
        mixes: train.mixes.len(),
        pixels: train.n_pixels,
        steps: f.step,
        batch: o.batch,
        lr: o.lr,
        lr_decay: o.lr_decay,
        seed: o.seed,
        loss: s.loss.name(),
        final_loss: f.last_loss,
        channel_gains: f.gains,
        pixel_encoder: s.pixel_encoder.map(|p| p.display().to_string()),
        tail_lr_scale: s.tail_lr_scale,
        val_rel_error: f.val_last,
    })
}

/// The head a stage starts from: `s.init` (a joint stage's head, without
/// light features, starts one with them at zero feature columns; a
/// narrower head grows to this stage's widths, its function kept), else
/// seeded He weights.
fn starting_head(hs: &MlpSpec, s: &HeadStage, seed: u64) -> Result<MlpWeights> {
    let name = s.app.name();
    let Some(p) = s.init else {
        return Ok(MlpWeights::random(hs, seed));
    };
    let (w, from) = MlpWeights::load_head(p, name, &hs.with_light_sh(0))?;
    let same = hs.with_hidden(&from.hidden)?;
    let w = w.with_light_features(&from, &same)?;
    if same == *hs {
        return Ok(w);
    }
    w.widened(&same, hs, seed).map_err(|e| Error::BadFile {
        path: p.to_path_buf(),
        why: e.to_string(),
    })
}

/// Loads a head stage's data folders: the latents and targets through the
/// fixed encoder (and the cache, where there is one), and the per-pixel
/// maps when the pixels have an encoder of their own (else dropped).
struct StageLoader<'a> {
    spec: &'a NetSpec,
    hs: &'a MlpSpec,
    kinds: &'a [&'a str],
    norm: LightNorm,
    enc: &'a TrainConvNet,
    cache: Option<&'a MatrixCache>,
    encoder_key: u64,
    seed: u64,
    keep_maps: bool,
}

impl StageLoader<'_> {
    fn load(
        &self,
        dir: &Path,
        extra: &[PathBuf],
        mixes: usize,
    ) -> Result<(LatentData, Vec<Vec<SphericalMap>>)> {
        let dev = Device::Cpu;
        let mut m = load_shards(dir, extra, self.kinds, self.spec.encoder.map_size)?;
        apply_light_norm(&mut m.lights, self.norm);
        let refs: Vec<&[_]> = m.per_pixel.iter().map(|v| &v[..]).collect();
        let (lights, seed, sh, norm, enc) =
            (&m.lights, self.seed, self.hs.light_sh, self.norm, self.enc);
        let d = match self.cache {
            None => LatentData::new(enc, lights, &refs, mixes, seed, norm, sh, &dev),
            Some(cache) => {
                let per_pixel: Vec<(&str, Vec<Shard>)> = self
                    .kinds
                    .iter()
                    .copied()
                    .zip(m.pixel_shards.clone())
                    .collect();
                let keys = CacheKeys {
                    cache,
                    encoder: self.encoder_key,
                    lights: &m.light_shards,
                    per_pixel: &per_pixel,
                };
                LatentData::cached(enc, lights, &refs, mixes, seed, norm, sh, &dev, Some(&keys))
            }
        }
        .map_err(tr("encoding the data"))?;
        Ok((
            d,
            if self.keep_maps {
                m.per_pixel
            } else {
                Vec::new()
            },
        ))
    }
}

/// The pixels' own encoder of a head stage: given (`given`), or the
/// shared one's last layer trained beside the head (`tail_lr`: its
/// learning rate).
struct PixelEncoders<'a> {
    spec: &'a NetSpec,
    weights: &'a ConvWeights,
    given: bool,
    tail_lr: Option<f64>,
}

impl PixelEncoders<'_> {
    /// Its latents replace the pixels' of the training and validation data.
    /// With a tail, its front's features of every pixel's maps are kept (the
    /// tail trains on them): the tails of both sets. Without, the maps are
    /// encoded once, as the data's.
    #[allow(clippy::type_complexity)]
    fn apply(
        &self,
        (train, train_maps): (&mut LatentData, Vec<Vec<SphericalMap>>),
        (vald, val_maps): (&mut LatentData, Vec<Vec<SphericalMap>>),
    ) -> Result<Option<(EncoderTail, EncoderTail)>> {
        let dev = Device::Cpu;
        let Some(lr) = self.tail_lr else {
            if !self.given {
                return Ok(None);
            }
            let net = TrainConvNet::from_weights(&self.spec.encoder, self.weights, &dev)
                .map_err(tr("the pixels' encoder"))?;
            for (d, maps) in [(train, train_maps), (vald, val_maps)] {
                for (z, kind) in d.pixels.iter_mut().zip(&maps) {
                    *z = encode_all(&net, kind, &dev).map_err(tr("the pixels' encoder"))?;
                }
            }
            return Ok(None);
        };
        let make = |d: &mut LatentData, maps: Vec<Vec<SphericalMap>>| -> Result<EncoderTail> {
            let mut t =
                EncoderTail::new(&self.spec.encoder, self.weights, d.n_pixels, maps.len(), lr)?;
            for first in (0..d.n_pixels).step_by(16) {
                let chunk: Vec<SphericalMap> = (first..(first + 16).min(d.n_pixels))
                    .flat_map(|p| maps.iter().map(move |k| k[p].clone()))
                    .collect();
                t.push_maps(first, &chunk)?;
            }
            d.set_pixel_latents(&t.all_latents()?)
                .map_err(tr("the pixels' encoder"))?;
            Ok(t)
        };
        Ok(Some((make(train, train_maps)?, make(vald, val_maps)?)))
    }
}

/// The pixels' encoder the head reads beside it: trained here (`tails`),
/// or the one given (its fp32 master copied where it has one beside it, so
/// a given fp16 file does not replace the trained master).
fn save_pixel_encoder(
    out: &Path,
    spec: &NetSpec,
    tails: &Option<(EncoderTail, EncoderTail)>,
    given: Option<(&Path, &ConvWeights)>,
) -> Result<()> {
    if let Some((t, _)) = tails {
        let pw = t.weights();
        return save_fp16_and_master(out, PIXEL_ENCODER_FILE, |p, d| {
            pw.save(p, "encoder", &spec.encoder, d)
        });
    }
    let Some((given, pw)) = given else {
        return Ok(());
    };
    let dst = out.join(PIXEL_ENCODER_FILE);
    let same = |a: &Path, b: &Path| match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    if same(given, &dst) {
        return Ok(());
    }
    pw.save(&dst, "encoder", &spec.encoder, WeightsDtype::F16)?;
    let masters = out.join("fp32");
    std::fs::create_dir_all(&masters).map_err(Error::io(&masters))?;
    let master = given.with_file_name("fp32").join(PIXEL_ENCODER_FILE);
    let dst32 = masters.join(PIXEL_ENCODER_FILE);
    if master.exists() {
        std::fs::copy(&master, &dst32).map_err(Error::io(&master))?;
    } else {
        pw.save(&dst32, "encoder", &spec.encoder, WeightsDtype::F32)?;
    }
    Ok(())
}

/// The rotation net in the latent space of the fixed `encoder`, trained on
/// DATA's lights (validated on VAL's) into OUT/rotation.safetensors (and
/// its master) with OUT/rotation-manifest.json.
pub fn rotation_stage(
    spec: &NetSpec,
    Folders { data, val }: Folders,
    encoder: &Path,
    light_norm: Option<LightNorm>,
    o: &TrainOptions,
    on_data: impl FnOnce(usize),
    on_step: impl FnMut(&LogPoint),
) -> Result<StageReport> {
    let t0 = Instant::now();
    let (enc, norm) = ConvWeights::load_encoder(encoder, &spec.encoder)?;
    let norm = check_light_norm(light_norm, norm, encoder)?;
    let (mut lights, mut vl) = (load_kind(data, "light")?, load_kind(val, "light")?);
    apply_light_norm(&mut lights, norm);
    apply_light_norm(&mut vl, norm);
    on_data(lights.len());
    let (net, log, step) =
        train_rotation(spec, &enc, &lights, &vl, o, on_step).map_err(tr("rotation stage"))?;
    let out = &o.out;
    let w = net.export().map_err(tr("exporting the rotation net"))?;
    save_fp16_and_master(out, "rotation.safetensors", |p, d| {
        w.save(p, "rotation", &spec.rotation, d)
    })?;
    let val = log
        .iter()
        .rev()
        .find(|p| p.val_dpi.is_finite())
        .map_or(f32::NAN, |p| p.val_dpi);
    let mp = out.join("rotation-manifest.json");
    #[derive(serde::Serialize)]
    struct RotationManifest {
        encoder: String,
        steps: usize,
        val_latent_l1: f32,
    }
    let manifest = RotationManifest {
        encoder: encoder.display().to_string(),
        steps: step,
        val_latent_l1: val,
    };
    std::fs::write(&mp, manifest_text(&manifest)).map_err(Error::io(&mp))?;
    Ok(StageReport {
        step,
        loss: log.last().map_or(f32::NAN, |p| p.loss),
        val,
        seconds: t0.elapsed().as_secs_f64(),
        curve: None,
    })
}

/// The weights file of `name`: from the heads folder when it has one, else RUN's.
pub fn head_file(run: &Path, heads: Option<&Path>, name: &str) -> Option<PathBuf> {
    let f = format!("{name}.safetensors");
    heads
        .map(|h| h.join(&f))
        .filter(|p| p.exists())
        .or_else(|| Some(run.join(&f)).filter(|p| p.exists()))
}

/// A training run's networks, loaded for evaluation.
pub struct RunModels {
    /// Encoder, decoder and the DPI head.
    pub dpi: ProductModel,
    pub dpi_file: PathBuf,
    pub tpi: Option<TrainMlp>,
    pub rotation: Option<TrainMlp>,
    pub light_norm: LightNorm,
    /// The per-pixel maps' own encoder, where the heads were trained on one
    /// (`PIXEL_ENCODER_FILE` in HEADS, else in RUN).
    pub pixel_encoder: Option<(TrainConvNet, PathBuf)>,
}

/// The pixels' encoder file of a run's heads: HEADS's, else RUN's.
pub fn pixel_encoder_file(run: &Path, heads: Option<&Path>) -> Option<PathBuf> {
    heads
        .map(|h| h.join(PIXEL_ENCODER_FILE))
        .filter(|p| p.exists())
        .or_else(|| Some(run.join(PIXEL_ENCODER_FILE)).filter(|p| p.exists()))
}

/// Loads RUN's encoder and decoder and the DPI, TPI and rotation heads
/// (from HEADS where it has them, else RUN's; the TPI and rotation heads
/// when there are any).
pub fn load_run(spec: &NetSpec, run: &Path, heads: Option<&Path>) -> Result<RunModels> {
    let dev = Device::Cpu;
    // Each head's light features and hidden widths are what its file
    // records (`MlpWeights::load_head` reads them with the weights).
    let mut spec = spec.with_light_sh(0);
    let dpi_file = head_file(run, heads, "dpi").ok_or_else(|| Error::BadFile {
        path: run.to_path_buf(),
        why: "no dpi.safetensors".into(),
    })?;
    let (dpi_w, dpi_spec) = MlpWeights::load_head(&dpi_file, "dpi", &spec.dpi)?;
    let tpi = head_file(run, heads, "tpi")
        .map(|p| MlpWeights::load_head(&p, "tpi", &spec.tpi))
        .transpose()?;
    spec.dpi = dpi_spec;
    if let Some((_, s)) = &tpi {
        spec.tpi = s.clone();
    }
    let spec = &spec;
    let (encoder, norm) =
        ConvWeights::load_encoder(&run.join("encoder.safetensors"), &spec.encoder)?;
    let load = tr("loading the run's networks");
    let dpi = ProductModel {
        spec: spec.clone(),
        head: App::Dpi,
        encoder: TrainConvNet::from_weights(&spec.encoder, &encoder, &dev).map_err(load)?,
        decoder: TrainConvNet::from_weights(
            &spec.decoder,
            &ConvWeights::load(&run.join("decoder.safetensors"), "decoder", &spec.decoder)?,
            &dev,
        )
        .map_err(tr("loading the decoder"))?,
        net: TrainMlp::from_weights(&spec.dpi, &dpi_w, &dev).map_err(tr("loading the DPI head"))?,
    };
    let to_net = |hs: &MlpSpec, w: &MlpWeights| {
        TrainMlp::from_weights(hs, w, &dev).map_err(tr("loading a head"))
    };
    let rotation = match head_file(run, heads, "rotation") {
        Some(p) => Some(to_net(
            &spec.rotation,
            &MlpWeights::load(&p, "rotation", &spec.rotation)?,
        )?),
        None => None,
    };
    let pixel_encoder = match pixel_encoder_file(run, heads) {
        Some(p) => {
            let w = ConvWeights::load(&p, "encoder", &spec.encoder)?;
            let net = TrainConvNet::from_weights(&spec.encoder, &w, &dev)
                .map_err(tr("loading the pixels' encoder"))?;
            Some((net, p))
        }
        None => None,
    };
    Ok(RunModels {
        tpi: tpi.map(|(w, s)| to_net(&s, &w)).transpose()?,
        rotation,
        dpi,
        dpi_file,
        light_norm: norm,
        pixel_encoder,
    })
}

/// A run's networks as the renderer takes them: the fp16 files of RUN
/// (the heads from HEADS where it has them), what a user who renders with
/// `--weights` gets. A run without a TPI head or a rotation net takes the
/// shipped ones in their place: the DPI views shade unrotated lights, so
/// they run neither.
fn view_models(
    run: &Path,
    heads: Option<&Path>,
    dpi_file: &Path,
) -> Result<nbf::nn::models::Models> {
    let mut m = nbf::nn::models::Models::load_files(
        &run.join("encoder.safetensors"),
        &run.join("decoder.safetensors"),
        dpi_file,
        head_file(run, heads, "tpi").as_deref(),
        head_file(run, heads, "rotation").as_deref(),
    )?;
    m.pixel_encoder = pixel_encoder_file(run, heads)
        .map(|p| ConvWeights::load(&p, "encoder", &m.spec.encoder))
        .transpose()?;
    Ok(m)
}

/// The DPI frames of `scene`'s view at `size`² under each of `lights`, made
/// and scored as `nbf compare` makes them (the device's precision, the
/// equal-storage budgets, the default SG fit); one tracing pass for every
/// light, no cache.
pub fn view_comparison(
    ctx: &Context,
    models: &nbf::nn::models::Models,
    scene: &nbf::scene::Scene,
    size: u32,
    lights: &[&SphericalMap],
) -> Result<eval::ViewComparison> {
    use nbf::precompute::{App, PrecomputeOptions};
    use nbf::render::methods::{Budgets, SgFit, ViewRequest, trace_view_coefficients};
    let p = nbf::kernels::Precision::select(ctx.caps(), None)?;
    let encoder =
        nbf::kernels::encoder::Encoder::new(ctx, &models.spec.encoder, models.pixel_encoder(), p)?;
    let popts = PrecomputeOptions {
        width: size,
        height: size,
        target: App::Dpi,
        batch: 64,
    };
    let (lat, _) = nbf::precompute::precompute(ctx, scene, &encoder, &popts, |_, _, _| {})?;
    let fit = SgFit::default();
    let budgets = Budgets::equal_storage();
    let view = trace_view_coefficients(
        ctx,
        &ViewRequest {
            scene,
            size: (size, size),
            app: App::Dpi,
            lights,
            budgets: &budgets,
            fit,
        },
        64,
    )?;
    let view_lights = lights;
    let lights = lights
        .iter()
        .enumerate()
        .map(|(i, l)| {
            let mut shading = NeuralShading::new(ctx, models, &lat, p)?;
            let s = &mut shading;
            nbf::render::compare::compare_light(ctx, s, models, &lat, &view, i, l, None, fit)
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(eval::ViewComparison {
        width: size,
        height: size,
        pixels: view.pixels(),
        bright_share: view_lights
            .iter()
            .map(|l| eval::bright_share(l, 0.01))
            .collect(),
        lights,
    })
}

/// The held-out comparison of a run (see [`eval::evaluate`]): VAL's lights
/// and per-pixel maps, and the view of `view_scene` at `view_size`², each
/// method at equal storage. Returns the report's text (markdown).
#[allow(clippy::too_many_arguments)]
pub fn evaluate_run(
    ctx: &Context,
    m: &RunModels,
    run: &Path,
    heads: Option<&Path>,
    val: &Path,
    view_scene: &str,
    view_size: u32,
    sg_maps: usize,
) -> Result<String> {
    let raw_lights = load_kind(val, "light")?;
    let mut vl = raw_lights.clone();
    apply_light_norm(&mut vl, m.light_norm);
    let vt = load_kind(val, "transport")?;
    let vv = load_kind(val, "visibility")?;
    let vb = load_kind(val, "brdf")?;
    let scene = nbf::scene::Scene::open(view_scene)?;
    let opts = eval::EvalOptions {
        sg_maps,
        ..Default::default()
    };
    let models = view_models(run, heads, &m.dpi_file)?;
    let view_lights: Vec<&SphericalMap> = raw_lights.iter().take(opts.view_lights).collect();
    let sv = view_comparison(ctx, &models, &scene, view_size, &view_lights)?;
    let mut t = format!(
        "weights: {} (encoder, decoder), {} (DPI){}{}{}; held-out data {}; shaded view {} at {}x{}\n\n",
        run.display(),
        m.dpi_file.display(),
        m.pixel_encoder
            .as_ref()
            .map_or(String::new(), |(_, p)| format!(
                ", {} (the pixels' encoder)",
                p.display()
            )),
        m.tpi.as_ref().map_or(String::new(), |_| ", TPI".into()),
        m.rotation
            .as_ref()
            .map_or(String::new(), |_| ", rotation".into()),
        val.display(),
        scene.name,
        view_size,
        view_size
    );
    t += &eval::evaluate(
        &m.dpi,
        eval::Heads {
            tpi: m.tpi.as_ref(),
            rotation: m.rotation.as_ref(),
            pixel_encoder: m.pixel_encoder.as_ref().map(|(e, _)| e),
        },
        &eval::HeldOut {
            lights: &vl,
            transport: &vt,
            visibility: &vv,
            brdf: &vb,
            view: Some(&sv),
        },
        &opts,
    )
    .map_err(tr("evaluation"))?;
    Ok(t)
}

/// A shipped folder's `manifest.json`: the run's and the heads' manifests
/// as they were written, the data's identity, the regression sets' errors
/// and the evaluation table.
#[derive(serde::Serialize)]
struct ShipManifest<'a> {
    run: Box<serde_json::value::RawValue>,
    heads: std::collections::BTreeMap<&'static str, Box<serde_json::value::RawValue>>,
    data_manifest_fnv1a: String,
    regression_dpi_rel_error: f32,
    #[serde(skip_serializing_if = "Option::is_none")]
    regression_tpi_rel_error: Option<f32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    regression_rotation_latent_l1: Option<f32>,
    eval: &'a str,
}

/// A manifest's text as JSON kept verbatim, or an error naming its file.
fn raw_json(text: &str, path: &Path) -> Result<Box<serde_json::value::RawValue>> {
    serde_json::value::RawValue::from_string(text.trim().to_string()).map_err(|e| Error::BadFile {
        path: path.to_path_buf(),
        why: format!("not JSON: {e}"),
    })
}

/// What [`ship`] copied.
#[derive(Clone, Debug)]
pub struct ShipReport {
    /// The networks shipped (encoder, decoder, dpi, and tpi/rotation when present).
    pub networks: Vec<&'static str>,
    /// The DPI head's error on the fixed regression set.
    pub regression_dpi: f32,
}

/// Copies a run's weights (the heads from HEADS where it has them) to DIR
/// with their fp32 masters and a manifest holding the run's manifest, the
/// heads' manifests, the evaluation `table` and the errors on the fixed
/// regression sets (the guards a later change is checked against). Every
/// file is written to a temporary name and renamed.
pub fn ship(
    ctx: &Context,
    m: &RunModels,
    run: &Path,
    heads: Option<&Path>,
    dir: &Path,
    table: &str,
) -> Result<ShipReport> {
    // Everything the manifest needs is read first, so a run that cannot
    // be shipped leaves DIR as it was (and fails before the regression sets).
    let rm = run.join("manifest.json");
    let run_manifest = std::fs::read_to_string(&rm).map_err(Error::io(&rm))?;
    // The training data's manifest, named by the run's manifest ("data":"DIR").
    #[derive(serde::Deserialize)]
    struct RunData {
        data: String,
    }
    let run_data: RunData = serde_json::from_str(&run_manifest).map_err(|e| Error::BadFile {
        path: rm.clone(),
        why: format!("names no training data (\"data\":\"DIR\"): {e}"),
    })?;
    let run_json = raw_json(&run_manifest, &rm)?;
    let dm = Path::new(&run_data.data).join("manifest.json");
    let data_manifest = std::fs::read(&dm).map_err(Error::io(&dm))?;
    let spec = &m.dpi.spec;
    let dev = Device::Cpu;
    let norm = m.light_norm;
    let (rl, rt) = super::data::regression_set(ctx, spec.encoder.map_size, norm)?;
    let pixels = m.pixel_encoder.as_ref().map(|(e, _)| e);
    let reg = validate_with(&m.dpi, pixels, &rl, &[&rt[..]], &dev).map_err(tr("regression set"))?;
    // The TPI and rotation guards, when those heads ship.
    let (mut reg_tpi, mut reg_rotation) = (None, None);
    if let Some(net) = &m.tpi {
        let [tl, tv, tb] = super::data::regression_tpi_set(ctx, spec.encoder.map_size, norm)?;
        let mt = ProductModel {
            spec: spec.clone(),
            head: App::Tpi,
            encoder: m.dpi.encoder.clone(),
            decoder: m.dpi.decoder.clone(),
            net: net.clone(),
        };
        let e = validate_with(&mt, pixels, &tl, &[&tv[..], &tb[..]], &dev)
            .map_err(tr("TPI regression set"))?;
        reg_tpi = Some(e);
    }
    if let Some(net) = &m.rotation {
        let e = rotation_error(&m.dpi.encoder, net, &rl).map_err(tr("rotation regression set"))?;
        reg_rotation = Some(e);
    }
    std::fs::create_dir_all(dir.join("fp32")).map_err(Error::io(dir))?;
    let mut files = vec![
        (run.join("encoder.safetensors"), "encoder"),
        (run.join("decoder.safetensors"), "decoder"),
        (m.dpi_file.clone(), "dpi"),
    ];
    for name in ["tpi", "rotation"] {
        if let Some(p) = head_file(run, heads, name) {
            files.push((p, name));
        }
    }
    if let Some((_, p)) = &m.pixel_encoder {
        files.push((p.clone(), PIXEL_ENCODER_NAME));
    }
    let copy = |src: &Path, dst: &Path| -> Result<()> {
        let tmp = dst.with_extension("tmp");
        std::fs::copy(src, &tmp).map_err(Error::io(src))?;
        std::fs::rename(&tmp, dst).map_err(Error::io(dst))
    };
    let mut heads_json = std::collections::BTreeMap::new();
    for (src, name) in &files {
        copy(src, &dir.join(format!("{name}.safetensors")))?;
        // The fp32 master beside it, when the stage wrote one; else from
        // the stage's checkpoint (fp32 parameters).
        let master = src
            .with_file_name("fp32")
            .join(format!("{name}.safetensors"));
        let dst = dir.join("fp32").join(format!("{name}.safetensors"));
        if master.exists() {
            copy(&master, &dst)?;
        } else {
            master_from_checkpoint(spec, src, name, &dst)?;
        }
        // The second stage's manifest, when the file came from one.
        let hm = src.with_file_name(format!("{name}-manifest.json"));
        if let Ok(j) = std::fs::read_to_string(&hm) {
            heads_json.insert(*name, raw_json(&j, &hm)?);
        }
    }
    let manifest = manifest_text(&ShipManifest {
        run: run_json,
        heads: heads_json,
        data_manifest_fnv1a: format!("{:016x}", fnv1a_of(&data_manifest)),
        regression_dpi_rel_error: reg,
        regression_tpi_rel_error: reg_tpi,
        regression_rotation_latent_l1: reg_rotation,
        eval: table,
    });
    let mp = dir.join("manifest.json");
    let tmp = mp.with_extension("tmp");
    std::fs::write(&tmp, manifest).map_err(Error::io(&tmp))?;
    std::fs::rename(&tmp, &mp).map_err(Error::io(&mp))?;
    Ok(ShipReport {
        networks: files.iter().map(|f| f.1).collect(),
        regression_dpi: reg,
    })
}

/// Writes the fp32 master of network `name` to `dst` from the checkpoint
/// of the stage that wrote `src` (NAME-checkpoint.safetensors beside it for
/// a second-stage head, else the joint stage's checkpoint.safetensors);
/// nothing when there is none.
pub fn master_from_checkpoint(spec: &NetSpec, src: &Path, name: &str, dst: &Path) -> Result<()> {
    use super::dense::DenseTrainer;
    use super::joint::JointTrainer;
    let dir = src.parent().unwrap_or(Path::new("."));
    let f32 = WeightsDtype::F32;
    // A head's master has the shape of its fp16 file.
    let head = |base: &MlpSpec| -> Result<MlpSpec> {
        let bytes = std::fs::read(src).map_err(Error::io(src))?;
        nbf::nn::head_spec(&bytes, src, name, base)
    };
    let mlp_spec = match name {
        "dpi" => Some(head(&spec.dpi)?),
        "tpi" => Some(head(&spec.tpi)?),
        "rotation" => Some(spec.rotation.clone()),
        _ => None,
    };
    let bad = |p: &Path, e: candle_core::Error| Error::BadFile {
        path: p.to_path_buf(),
        why: e.to_string(),
    };
    let own = dir.join(format!("{name}-checkpoint.safetensors"));
    if let (Some(ms), true) = (&mlp_spec, own.exists()) {
        let mut t = DenseTrainer::from_weights(ms, &MlpWeights::random(ms, 0), 0.0)?;
        t.load(&own).map_err(|e| bad(&own, e))?;
        return t.export().save(dst, name, ms, f32);
    }
    let joint = dir.join("checkpoint.safetensors");
    if !joint.exists() {
        return Ok(());
    }
    let spec = &spec.with_light_sh(0);
    let mut t = JointTrainer::from_weights(
        spec,
        App::Dpi,
        &ConvWeights::random(&spec.encoder, 0),
        &ConvWeights::random(&spec.decoder, 0),
        &MlpWeights::random(&spec.dpi, 0),
        0.0,
    )?;
    t.load(&joint).map_err(|e| bad(&joint, e))?;
    match name {
        "encoder" => {
            let bytes = std::fs::read(src).map_err(Error::io(src))?;
            let norm = nbf::nn::encoder_light_norm(&bytes, src)?;
            t.encoder
                .export()
                .save_encoder(dst, &spec.encoder, f32, norm)
        }
        "decoder" => t.decoder.export().save(dst, name, &spec.decoder, f32),
        "dpi" => t.net.export().save(dst, name, &spec.dpi, f32),
        _ => Ok(()),
    }
}
