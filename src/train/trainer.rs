//! Joint training of the representation (encoder E, decoder D) with the DPI
//! network, as the paper: loss = 0.05·L_ED + L_DPI with
//! L_ED = L1(D(E(f)), T(f)) in the μ-law domain T and
//! L_DPI = |x − y| / (|y| + 0.01), y = ∫ L·T dω by the 4π/N² quadrature of the
//! uncompressed maps. Lights are stored normalised to mean 1 (see `data`).
//!
//! Adam with decoupled weight decay (AdamW), written here so that its moments
//! are part of the checkpoint: a resumed run continues exactly. Seeded batch
//! sampling; the RNG state is in the checkpoint too.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{Device, Result, Tensor, Var};

use super::data::Rng;
use super::model::{TrainConvNet, TrainMlp, l1, relative_l1};
use crate::nn::{ConvWeights, MlpWeights, NetSpec};
use crate::sphere::octahedral::SphericalMap;

/// AdamW over a set of variables, moments kept as tensors.
pub struct AdamW {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub weight_decay: f64,
    pub step: usize,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
}

impl AdamW {
    pub fn new(vars: &[Var], lr: f64) -> Result<AdamW> {
        Ok(AdamW {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 1e-5,
            step: 0,
            m: vars.iter().map(|v| v.zeros_like()).collect::<Result<_>>()?,
            v: vars.iter().map(|v| v.zeros_like()).collect::<Result<_>>()?,
        })
    }

    pub fn update(&mut self, vars: &[Var], grads: &candle_core::backprop::GradStore) -> Result<()> {
        self.step += 1;
        let t = self.step as i32;
        let (c1, c2) = (1.0 - self.beta1.powi(t), 1.0 - self.beta2.powi(t));
        for (i, var) in vars.iter().enumerate() {
            let Some(g) = grads.get(var.as_tensor()) else {
                continue;
            };
            // Detached: otherwise every moment would keep the graph of every
            // earlier step alive (memory grows without bound).
            self.m[i] = ((&self.m[i] * self.beta1)? + (g * (1.0 - self.beta1))?)?.detach();
            self.v[i] = ((&self.v[i] * self.beta2)? + (g.sqr()? * (1.0 - self.beta2))?)?.detach();
            let mh = (&self.m[i] / c1)?;
            let vh = (&self.v[i] / c2)?;
            let upd = (mh / (vh.sqrt()? + self.eps)?)?;
            let decayed = (var.as_tensor() * (1.0 - self.lr * self.weight_decay))?;
            var.set(&(decayed - (upd * self.lr)?)?.detach())?;
        }
        Ok(())
    }
}

/// Which product the head network learns: the application's (one type
/// for the renderer, the precompute and training).
pub use crate::scene::App;

/// The networks trained together: E, D and the DPI or TPI head.
pub struct ProductModel {
    pub spec: NetSpec,
    pub head: App,
    pub encoder: TrainConvNet,
    pub decoder: TrainConvNet,
    pub net: TrainMlp,
}

impl ProductModel {
    /// Seeded He initialisation (the same as the kernels' tests).
    pub fn new(spec: &NetSpec, head: App, seed: u64, dev: &Device) -> Result<ProductModel> {
        let hs = match head {
            App::Dpi => &spec.dpi,
            App::Tpi => &spec.tpi,
        };
        Ok(ProductModel {
            spec: spec.clone(),
            head,
            encoder: TrainConvNet::from_weights(
                &spec.encoder,
                &ConvWeights::random(&spec.encoder, seed),
                dev,
            )?,
            decoder: TrainConvNet::from_weights(
                &spec.decoder,
                &ConvWeights::random(&spec.decoder, seed + 1),
                dev,
            )?,
            net: TrainMlp::from_weights(hs, &MlpWeights::random(hs, seed + 2), dev)?,
        })
    }

    pub fn vars(&self) -> Vec<Var> {
        let mut v = self.encoder.vars();
        v.extend(self.decoder.vars());
        v.extend(self.net.vars());
        v
    }
}

/// One batch: the maps of each input NHWC (lights first), the samples as
/// (light, pixel) index pairs into them, and the targets of the samples.
pub struct Batch {
    pub groups: Vec<Tensor>,
    /// Per sample: its light's and its pixel's row in `groups` (u32).
    pub pairs: (Tensor, Tensor),
    pub target: Tensor,
    /// The shared stage's batch (four groups: lights, transport, visibility,
    /// BRDF): the TPI targets of the same pairs, `target` being the DPI ones.
    pub tpi_target: Option<Tensor>,
}

fn nhwc(maps: &[&SphericalMap], dev: &Device) -> Result<Tensor> {
    let n = maps[0].n;
    let flat: Vec<f32> = maps
        .iter()
        .flat_map(|m| m.rgb.iter().flatten().copied())
        .collect();
    Tensor::from_vec(flat, (maps.len(), n, n, 3), dev)
}

/// Which (light, pixel) combinations of a batch's maps are samples.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pairs {
    /// Light k with pixel k (validation: fixed pairs).
    Diagonal,
    /// Every light with every pixel: B² samples for the price of encoding
    /// 2B maps (the encoder dominates a step; the head and the targets are
    /// cheap), so the head sees 8× more products at B = 8.
    All,
}

/// The maps `lights[li[a]]` and the per-pixel maps `per_pixel[j][pi[b]]`
/// (one list for DPI, visibility and BRDF for TPI, aligned by pixel; all
/// three, transport first, for the shared stage: DPI and TPI targets); the
/// samples (a, b) chosen by `pairs`, their targets by the 4π/N² quadrature
/// of the uncompressed maps.
pub fn make_batch(
    lights: &[SphericalMap],
    per_pixel: &[&[SphericalMap]],
    li: &[usize],
    pi: &[usize],
    pairs: Pairs,
    dev: &Device,
) -> Result<Batch> {
    let l: Vec<&SphericalMap> = li.iter().map(|&i| &lights[i]).collect();
    let px: Vec<Vec<&SphericalMap>> = per_pixel
        .iter()
        .map(|list| pi.iter().map(|&i| &list[i]).collect())
        .collect();
    let samples: Vec<(u32, u32)> = match pairs {
        Pairs::Diagonal => (0..li.len().min(pi.len()) as u32).map(|k| (k, k)).collect(),
        Pairs::All => (0..li.len() as u32)
            .flat_map(|a| (0..pi.len() as u32).map(move |b| (a, b)))
            .collect(),
    };
    if !(1..=3).contains(&px.len()) {
        candle_core::bail!(
            "a batch takes 1 (DPI), 2 (TPI) or 3 (both) per-pixel map lists, not {}",
            px.len()
        );
    }
    // TPI's visibility and BRDF lists: the last two.
    let (tv, tb) = if px.len() == 3 { (1, 2) } else { (0, 1) };
    let targets = |f: &dyn Fn(usize, usize) -> [f64; 3]| -> Vec<f32> {
        samples
            .iter()
            .flat_map(|&(a, b)| f(a as usize, b as usize).map(|x| x as f32))
            .collect()
    };
    let dpi = |a: usize, b: usize| crate::sphere::octahedral::dpi(l[a], px[0][b]);
    let tpi = |a: usize, b: usize| crate::sphere::octahedral::tpi(l[a], px[tv][b], px[tb][b]);
    let (target, tpi_target) = match px.len() {
        1 => (targets(&dpi), None),
        2 => (targets(&tpi), None),
        _ => (targets(&dpi), Some(targets(&tpi))),
    };
    let mut groups = vec![nhwc(&l, dev)?];
    for g in &px {
        groups.push(nhwc(g, dev)?);
    }
    let ns = samples.len();
    let (sa, sb): (Vec<u32>, Vec<u32>) = samples.into_iter().unzip();
    Ok(Batch {
        groups,
        pairs: (
            Tensor::from_vec(sa, ns, dev)?,
            Tensor::from_vec(sb, ns, dev)?,
        ),
        target: Tensor::from_vec(target, (ns, 3), dev)?,
        tpi_target: tpi_target
            .map(|t| Tensor::from_vec(t, (ns, 3), dev))
            .transpose()?,
    })
}

/// The losses of one forward pass: (total, L_ED, L_DPI or L_TPI).
pub fn losses(m: &ProductModel, b: &Batch) -> Result<(Tensor, Tensor, Tensor)> {
    if b.tpi_target.is_some() {
        candle_core::bail!("a shared stage's batch: shared_losses, not losses");
    }
    let (z, l_ed) = representation(m, b)?;
    let groups: Vec<usize> = (1..b.groups.len()).collect();
    let pred = head_prediction(&m.net, &z, b, &groups)?;
    let l_dpi = relative_l1(&pred, &b.target)?;
    let total = ((&l_ed * 0.05)? + &l_dpi)?;
    Ok((total, l_ed, l_dpi))
}

/// The shared stage's losses (a batch of [`make_batch`]'s four groups; `m`
/// the DPI model, `tpi` the TPI head on the same latents): (total, L_ED,
/// L_DPI, L_TPI), total = 0.05·L_ED + L_DPI + L_TPI, L_ED over every map
/// of the batch.
pub fn shared_losses(
    m: &ProductModel,
    tpi: &TrainMlp,
    b: &Batch,
) -> Result<(Tensor, Tensor, Tensor, Tensor)> {
    let Some(tpi_target) = &b.tpi_target else {
        candle_core::bail!("shared_losses takes a batch with TPI targets (four map groups)");
    };
    if b.groups.len() != 4 || m.head != App::Dpi {
        candle_core::bail!("the shared stage is a DPI model and four map groups");
    }
    let (z, l_ed) = representation(m, b)?;
    let l_dpi = relative_l1(&head_prediction(&m.net, &z, b, &[1])?, &b.target)?;
    let l_tpi = relative_l1(&head_prediction(tpi, &z, b, &[2, 3])?, tpi_target)?;
    let total = (((&l_ed * 0.05)? + &l_dpi)? + &l_tpi)?;
    Ok((total, l_ed, l_dpi, l_tpi))
}

/// Every map of the batch encoded (the latents, in the groups' order) and
/// L_ED: the L1 of the decoded maps in the μ-law domain.
fn representation(m: &ProductModel, b: &Batch) -> Result<(Tensor, Tensor)> {
    let maps = Tensor::cat(&b.groups, 0)?;
    let mu = m.spec.encoder.layers[0].mu_law.unwrap_or(16.0) as f64;
    let tmaps = (((maps.relu()? * mu)? + 1.0)?.log()? / (1.0 + mu).ln())?;
    let z = m.encoder.encode(&maps)?;
    let rec = m.decoder.decode(&z)?;
    let l_ed = l1(&rec, &tmaps)?;
    Ok((z, l_ed))
}

/// A head's predictions for the batch's pairs: its input the light's latent
/// (and light features where it reads them), then the latents of the
/// per-pixel `groups` (indices into the batch's groups, after the lights).
fn head_prediction(net: &TrainMlp, z: &Tensor, b: &Batch, groups: &[usize]) -> Result<Tensor> {
    let mut starts = Vec::with_capacity(b.groups.len());
    let mut start = 0;
    for maps in &b.groups {
        starts.push(start);
        start += maps.dim(0)?;
    }
    let group = |g: usize| -> Result<Tensor> {
        let idx = if g == 0 { &b.pairs.0 } else { &b.pairs.1 };
        z.narrow(0, starts[g], b.groups[g].dim(0)?)?
            .index_select(idx, 0)
    };
    let mut zs = vec![group(0)?];
    for &g in groups {
        zs.push(group(g)?);
    }
    if net.spec.light_sh > 0 {
        // A second-stage head with light features (validation only: the
        // joint stage trains heads without them) reads them after the
        // light latent, computed from the batch's light maps.
        let lights = &b.groups[0];
        let (k, n) = (lights.dim(0)?, lights.dim(1)?);
        let maps = SphericalMap::from_rows(n, &lights.flatten_all()?.to_vec1::<f32>()?);
        let zl = z.narrow(0, 0, k)?;
        let rows = super::latent::with_light_features(&zl, &maps, &net.spec)?;
        zs[0] = rows.index_select(&b.pairs.0, 0)?;
    }
    net.forward(&Tensor::cat(&zs, 1)?)
}

#[derive(Clone, Debug)]
pub struct TrainOptions {
    pub steps: usize,
    pub batch: usize,
    pub lr: f64,
    pub seed: u64,
    /// Steps between checkpoints (and validation).
    pub every: usize,
    pub out: PathBuf,
    /// Samples per batch of `batch` lights and `batch` pixels.
    pub pairs: Pairs,
    /// Joint stage: the weight of the pooled linear-energy term of the
    /// representation loss ([`super::joint::pooled_energy`]; 0: off).
    pub energy: f32,
    /// Joint stage with a DPI head: a TPI head trains beside it on the
    /// same batch's lights and its pixels' visibility and BRDF maps, so the
    /// encoder sees all three per-pixel kinds (loss 0.05·L_ED + L_DPI +
    /// L_TPI; the shared stage).
    pub with_tpi: bool,
    /// The last fraction of the steps over which the learning rate anneals
    /// to zero ([`lr_at`]; 0: constant): the joint stage and the head stages.
    pub lr_decay: f64,
}

/// A half cosine from `lr` at `frac` 0 down to `floor`·`lr` at 1 (the
/// head stage's annealed tail, the bake's whole budget).
pub fn cosine_lr(lr: f64, frac: f64, floor: f64) -> f64 {
    lr * (floor + (1.0 - floor) * 0.5 * (1.0 + (std::f64::consts::PI * frac).cos()))
}

/// The learning rate of step `step` (0-based) of `steps`: `lr` until the
/// last `decay` fraction of the steps, then a half cosine down to zero at
/// the last step. A constant rate leaves the head stage's error still
/// falling when it stops; annealing it lets the weights settle into the
/// minimum the noise of a constant rate keeps them around. A function of
/// the step alone, so a resumed run follows the same schedule.
pub fn lr_at(lr: f64, step: usize, steps: usize, decay: f64) -> f64 {
    let start = steps as f64 * (1.0 - decay.clamp(0.0, 1.0));
    let s = step as f64;
    if decay <= 0.0 || s < start || steps == 0 {
        return lr;
    }
    cosine_lr(
        lr,
        ((s - start) / (steps as f64 - start).max(1.0)).min(1.0),
        0.0,
    )
}

/// One logged point of the training curve.
#[derive(Clone, Copy, Debug, Default)]
pub struct LogPoint {
    pub step: usize,
    pub loss: f32,
    pub l_ed: f32,
    pub l_dpi: f32,
    /// Mean relative DPI error on the validation pairs (NaN when not measured).
    pub val_dpi: f32,
    /// The shared stage's TPI error on them (NaN when not measured; not in
    /// the curve's csv).
    pub val_tpi: f32,
}

/// A checkpoint: parameters, Adam moments, step and RNG state, one file.
pub fn save_checkpoint(path: &Path, m: &ProductModel, opt: &AdamW, rng_state: u64) -> Result<()> {
    save_params(path, &m.vars(), opt, rng_state)
}

/// Restores a checkpoint into `m` and `opt`; returns the RNG state.
pub fn load_checkpoint(path: &Path, m: &ProductModel, opt: &mut AdamW) -> Result<u64> {
    load_params(path, &m.vars(), opt)
}

/// The step a checkpoint was written at.
pub fn checkpoint_step(path: &Path) -> Result<usize> {
    let t = candle_core::safetensors::load(path, &Device::Cpu)?;
    let s: Vec<u32> = t
        .get("state")
        .ok_or_else(|| candle_core::Error::Msg(format!("{}: not a checkpoint", path.display())))?
        .to_vec1()?;
    Ok(s[0] as usize)
}

/// Mean relative DPI/TPI error on fixed validation samples (light k with
/// the per-pixel maps k).
pub fn validate(
    m: &ProductModel,
    lights: &[SphericalMap],
    per_pixel: &[&[SphericalMap]],
    dev: &Device,
) -> Result<f32> {
    validate_with(m, None, lights, per_pixel, dev)
}

/// [`validate`] with the per-pixel maps through `pixels`, their own
/// encoder, where the heads were trained on one (None: `m`'s encoder, and
/// the numbers of [`validate`]).
pub fn validate_with(
    m: &ProductModel,
    pixels: Option<&TrainConvNet>,
    lights: &[SphericalMap],
    per_pixel: &[&[SphericalMap]],
    dev: &Device,
) -> Result<f32> {
    let k = per_pixel
        .iter()
        .map(|l| l.len())
        .fold(lights.len(), usize::min);
    if k == 0 {
        return Ok(f32::NAN);
    }
    let mut sum = 0.0;
    let mut count = 0;
    for c0 in (0..k).step_by(16) {
        let idx: Vec<usize> = (c0..(c0 + 16).min(k)).collect();
        let b = make_batch(lights, per_pixel, &idx, &idx, Pairs::Diagonal, dev)?;
        let l = match pixels {
            None => losses(m, &b)?.2,
            Some(pe) => {
                let zl = m.encoder.encode(&b.groups[0])?;
                let zp = pe.encode(&Tensor::cat(&b.groups[1..], 0)?)?;
                let z = Tensor::cat(&[zl, zp], 0)?;
                let groups: Vec<usize> = (1..b.groups.len()).collect();
                relative_l1(&head_prediction(&m.net, &z, &b, &groups)?, &b.target)?
            }
        };
        sum += l.to_scalar::<f32>()? * idx.len() as f32;
        count += idx.len();
    }
    Ok(sum / count as f32)
}

/// [`validate`] through the graph-free stage (its forward only: the same
/// numbers up to summation order, without building the candle model); the
/// shared stage's TPI error beside it (NaN without its TPI head).
fn validate_dense(
    t: &mut super::joint::JointTrainer,
    lights: &[SphericalMap],
    per_pixel: &[&[SphericalMap]],
    dev: &Device,
) -> Result<(f32, f32)> {
    let k = per_pixel
        .iter()
        .map(|l| l.len())
        .fold(lights.len(), usize::min);
    if k == 0 {
        return Ok((f32::NAN, f32::NAN));
    }
    let (mut sum, mut sum_tpi) = (0.0, 0.0);
    for c0 in (0..k).step_by(16) {
        let idx: Vec<usize> = (c0..(c0 + 16).min(k)).collect();
        let b = make_batch(lights, per_pixel, &idx, &idx, Pairs::Diagonal, dev)?;
        let l = t
            .forward(&b)
            .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
        sum += l.l_head * idx.len() as f32;
        sum_tpi += l.l_tpi * idx.len() as f32;
    }
    let tpi = if t.tpi.is_some() {
        sum_tpi / k as f32
    } else {
        f32::NAN
    };
    Ok((sum / k as f32, tpi))
}

/// Trains (resuming from `out/checkpoint.safetensors` when it exists) up to
/// step `o.steps`; `on_step` sees every logged point (progress bar, curves).
/// Returns the model, the points of this run, the step reached (a
/// checkpoint already at or past `o.steps` just loads) and, with
/// `o.with_tpi`, the shared stage's TPI head.
///
/// With `o.with_tpi` the per-pixel lists are transport, visibility and
/// BRDF; a checkpoint of a DPI stage without a TPI head continues as a
/// shared one, its TPI head starting from seeded He initialisation.
pub fn train_product(
    spec: &NetSpec,
    head: App,
    train: (&[SphericalMap], &[&[SphericalMap]]),
    val: (&[SphericalMap], &[&[SphericalMap]]),
    o: &TrainOptions,
    mut on_step: impl FnMut(&LogPoint),
) -> Result<(ProductModel, Vec<LogPoint>, usize, Option<MlpWeights>)> {
    let dev = Device::Cpu;
    let (lights, per_pixel) = train;
    let pixels = per_pixel.first().map_or(0, |l| l.len());
    if o.with_tpi && head != App::Dpi {
        candle_core::bail!("the shared stage (a TPI head beside the joint head) needs a DPI head");
    }
    let lists = head.kinds().len() + if o.with_tpi { 2 } else { 0 };
    if per_pixel.len() != lists || per_pixel.iter().any(|l| l.len() != pixels) {
        candle_core::bail!("{head:?} takes {lists} aligned per-pixel map lists");
    }
    if lights.is_empty() || pixels == 0 {
        candle_core::bail!(
            "no training data: {} lights, {pixels} per-pixel maps",
            lights.len()
        );
    }
    // The step runs graph-free (`joint::JointTrainer`: the same numbers as
    // `losses` and `AdamW`, several times faster); the candle model is
    // what validation and the caller read.
    let init = ProductModel::new(spec, head, o.seed, &dev)?;
    let err = |e: crate::Error| candle_core::Error::Msg(e.to_string());
    let mut t = super::joint::JointTrainer::from_model(&init, o.lr).map_err(err)?;
    t.energy = o.energy;
    if o.with_tpi {
        let w = MlpWeights::random(&spec.tpi, o.seed + 3);
        t.add_tpi_head(&w, o.lr).map_err(err)?;
    }
    std::fs::create_dir_all(&o.out)?;
    let ckpt = o.out.join("checkpoint.safetensors");
    let mut rng = Rng::new(o.seed);
    if ckpt.exists() {
        rng = Rng::from_state(t.load(&ckpt)?);
    }
    let mut log = Vec::new();
    while t.step() < o.steps {
        t.set_lr(lr_at(o.lr, t.step(), o.steps, o.lr_decay));
        let li: Vec<usize> = (0..o.batch).map(|_| rng.below(lights.len())).collect();
        let pi: Vec<usize> = (0..o.batch).map(|_| rng.below(pixels)).collect();
        let b = make_batch(lights, per_pixel, &li, &pi, o.pairs, &dev)?;
        let l = t.train_step(&b).map_err(err)?;
        let step = t.step();
        let mut p = LogPoint {
            step,
            loss: l.total,
            l_ed: l.l_ed,
            l_dpi: l.l_head,
            val_dpi: f32::NAN,
            val_tpi: f32::NAN,
        };
        if step % o.every == 0 || step == o.steps {
            (p.val_dpi, p.val_tpi) = validate_dense(&mut t, val.0, val.1, &dev)?;
            t.save(&ckpt, rng.state())?;
        }
        on_step(&p);
        log.push(p);
    }
    let step = t.step();
    let tpi = t.tpi.as_ref().map(|h| h.net.export());
    Ok((t.to_model().map_err(err)?, log, step, tpi))
}

/// A small NetSpec on `map`×`map` maps (three stride-2 layers of `ch`
/// channels: latent 3×(map/8)²) for smoke tests and quick experiments; the
/// same architecture family as [`NetSpec::default`].
pub fn small_spec(map: usize, ch: usize) -> NetSpec {
    let mut s = NetSpec::default().with_light_sh(0);
    let last = s.encoder.layers.len() - 1;
    s.encoder.map_size = map;
    s.encoder.layers.remove(1);
    s.encoder.layers[0].cout = ch;
    s.encoder.layers[1].cin = ch;
    s.encoder.layers[1].cout = ch;
    s.encoder.layers[last - 1].cin = ch;
    s.decoder.layers.remove(1);
    s.decoder.map_size = map / 8;
    s.decoder.layers[0].cout = ch;
    s.decoder.layers[1].cin = ch;
    s.decoder.layers[1].cout = ch;
    s.decoder.layers[last - 1].cin = ch;
    s.latent = s.encoder.output_width();
    for m in [&mut s.dpi, &mut s.tpi] {
        for w in m.inputs.iter_mut() {
            *w = 3 * (map / 8) * (map / 8);
        }
        m.hidden = vec![64, 64];
    }
    s.rotation.inputs[0] = s.latent;
    s.rotation.output = s.latent;
    s.rotation.hidden = vec![64];
    s
}

/// Trains the rotation network R(z, r6) → z' with the encoder frozen, as the
/// paper: L1 between R(E(f), α) and E(rotate(f, α)) in latent space, α a
/// uniformly random rotation (6D code of Zhou et al.: the first two columns).
/// Batches of `o.batch` lights, each under a fresh rotation; the rotated maps
/// are resampled on the CPU (2×2 supersampled). Resumes like [`train_product`].
pub fn train_rotation(
    spec: &NetSpec,
    encoder: &ConvWeights,
    lights: &[SphericalMap],
    val: &[SphericalMap],
    o: &TrainOptions,
    mut on_step: impl FnMut(&LogPoint),
) -> Result<(TrainMlp, Vec<LogPoint>, usize)> {
    let dev = Device::Cpu;
    if lights.is_empty() {
        candle_core::bail!("no training lights");
    }
    let enc = TrainConvNet::from_weights(&spec.encoder, encoder, &dev)?;
    let net = TrainMlp::from_weights(
        &spec.rotation,
        &MlpWeights::random(&spec.rotation, o.seed),
        &dev,
    )?;
    let vars = net.vars();
    let mut opt = AdamW::new(&vars, o.lr)?;
    std::fs::create_dir_all(&o.out)?;
    let ckpt = o.out.join("rotation-checkpoint.safetensors");
    let mut rng = Rng::new(o.seed);
    if ckpt.exists() {
        rng = Rng::from_state(load_params(&ckpt, &vars, &mut opt)?);
    }
    // E(f) of every training light once: a step then encodes only its
    // rotated maps (the same numbers as encoding both each step).
    let z_lights = super::latent::encode_all(&enc, lights, &dev)?;
    let mut log = Vec::new();
    while opt.step < o.steps {
        let picks: Vec<u32> = (0..o.batch)
            .map(|_| rng.below(lights.len()) as u32)
            .collect();
        let rots: Vec<_> = picks.iter().map(|_| rng.rotation()).collect();
        let maps: Vec<&SphericalMap> = picks.iter().map(|&i| &lights[i as usize]).collect();
        let z = z_lights.index_select(&Tensor::from_vec(picks, o.batch, &dev)?, 0)?;
        let (x, y) = (
            rotation_rows(&z, &rots)?,
            rotated_latents(&enc, &maps, &rots)?,
        );
        let loss = l1(&net.forward(&x)?, &y)?;
        let grads = loss.backward()?;
        opt.update(&vars, &grads)?;
        let mut p = LogPoint {
            step: opt.step,
            loss: loss.to_scalar()?,
            l_ed: f32::NAN,
            l_dpi: f32::NAN,
            val_dpi: f32::NAN,
            val_tpi: f32::NAN,
        };
        if opt.step % o.every == 0 || opt.step == o.steps {
            if !val.is_empty() {
                p.val_dpi = rotation_error(&enc, &net, &val[..val.len().min(16)])?;
            }
            save_params(&ckpt, &vars, &opt, rng.state())?;
        }
        on_step(&p);
        log.push(p);
    }
    Ok((net, log, opt.step))
}

/// One rotation batch: rows (E(f), r6(α)) and targets E(rotate(f, α)) for
/// a fresh random rotation α per map.
pub fn rotation_batch(
    enc: &TrainConvNet,
    rng: &mut Rng,
    maps: &[&SphericalMap],
) -> Result<(Tensor, Tensor)> {
    let rots: Vec<_> = maps.iter().map(|_| rng.rotation()).collect();
    let z = enc.encode(&nhwc(maps, &Device::Cpu)?)?.detach();
    Ok((
        rotation_rows(&z, &rots)?,
        rotated_latents(enc, maps, &rots)?,
    ))
}

/// E(rotate(f, α)) of each map under its rotation, the maps resampled on
/// rayon's threads (2×2 supersampled).
fn rotated_latents(
    enc: &TrainConvNet,
    maps: &[&SphericalMap],
    rots: &[crate::sphere::rotation::Mat3],
) -> Result<Tensor> {
    use rayon::prelude::*;
    let rotated: Vec<SphericalMap> = maps
        .par_iter()
        .zip(rots)
        .map(|(m, r)| m.rotated(r, 2))
        .collect();
    Ok(enc
        .encode(&nhwc(&rotated.iter().collect::<Vec<_>>(), &Device::Cpu)?)?
        .detach())
}

/// The rotation net's input rows: each latent followed by its rotation's 6D code.
fn rotation_rows(z: &Tensor, rots: &[crate::sphere::rotation::Mat3]) -> Result<Tensor> {
    let r6: Vec<f32> = rots
        .iter()
        .flat_map(crate::sphere::rotation::to_r6)
        .collect();
    let r6 = Tensor::from_vec(r6, (rots.len(), 6), z.device())?;
    Tensor::cat(&[z, &r6], 1)
}

/// Latent L1 of the rotation net on `lights` under fixed rotations (seed 1):
/// the validation figure of [`train_rotation`] and the shipped weights'
/// regression guard.
pub fn rotation_error(enc: &TrainConvNet, net: &TrainMlp, lights: &[SphericalMap]) -> Result<f32> {
    let mut rng = Rng::new(1);
    let maps: Vec<&SphericalMap> = lights.iter().collect();
    let (x, y) = rotation_batch(enc, &mut rng, &maps)?;
    l1(&net.forward(&x)?, &y)?.to_scalar()
}

/// A checkpoint of a bare set of parameters with their Adam state.
pub(crate) fn save_params(path: &Path, vars: &[Var], opt: &AdamW, rng_state: u64) -> Result<()> {
    save_params_extra(path, vars, opt, rng_state, &[])
}

/// [`save_params`] with `extra` numbers of the caller's (e.g. seconds spent).
pub(crate) fn save_params_extra(
    path: &Path,
    vars: &[Var],
    opt: &AdamW,
    rng_state: u64,
    extra: &[f64],
) -> Result<()> {
    let mut t: HashMap<String, Tensor> = HashMap::new();
    if !extra.is_empty() {
        t.insert(
            "extra".into(),
            Tensor::from_slice(extra, extra.len(), &Device::Cpu)?,
        );
    }
    for (i, v) in vars.iter().enumerate() {
        t.insert(format!("param.{i:03}"), v.as_tensor().clone());
        t.insert(format!("adam_m.{i:03}"), opt.m[i].clone());
        t.insert(format!("adam_v.{i:03}"), opt.v[i].clone());
    }
    t.insert(
        "state".into(),
        Tensor::from_vec(
            vec![opt.step as u32, (rng_state >> 32) as u32, rng_state as u32],
            3,
            &Device::Cpu,
        )?,
    );
    let tmp = path.with_extension("tmp");
    candle_core::safetensors::save(&t, &tmp)?;
    std::fs::rename(&tmp, path)?;
    Ok(())
}

pub(crate) fn load_params(path: &Path, vars: &[Var], opt: &mut AdamW) -> Result<u64> {
    Ok(load_params_extra(path, vars, opt)?.0)
}

/// [`load_params`], also returning the numbers [`save_params_extra`] stored.
pub(crate) fn load_params_extra(
    path: &Path,
    vars: &[Var],
    opt: &mut AdamW,
) -> Result<(u64, Vec<f64>)> {
    let t = candle_core::safetensors::load(path, &Device::Cpu)?;
    let extra: Vec<f64> = match t.get("extra") {
        Some(e) => e.to_vec1()?,
        None => Vec::new(),
    };
    let get = |k: &str| {
        t.get(k)
            .cloned()
            .ok_or_else(|| candle_core::Error::Msg(format!("{}: no tensor {k}", path.display())))
    };
    for (i, v) in vars.iter().enumerate() {
        let p = get(&format!("param.{i:03}"))?;
        if p.dims() != v.dims() {
            candle_core::bail!(
                "{}: parameter {i} has shape {:?}, the model {:?}",
                path.display(),
                p.dims(),
                v.dims()
            );
        }
        v.set(&p)?;
        opt.m[i] = get(&format!("adam_m.{i:03}"))?;
        opt.v[i] = get(&format!("adam_v.{i:03}"))?;
    }
    let s: Vec<u32> = get("state")?.to_vec1()?;
    if s.len() != 3 {
        candle_core::bail!(
            "{}: the state tensor has {} values, not 3",
            path.display(),
            s.len()
        );
    }
    opt.step = s[0] as usize;
    Ok((((s[1] as u64) << 32) | s[2] as u64, extra))
}

#[cfg(test)]
mod tests {
    use super::lr_at;

    /// Constant before the annealed tail, then monotone down to zero at the
    /// last step, continuous where the tail starts; no decay is constant.
    #[test]
    fn lr_schedule_anneals_the_tail_only() {
        let (lr, steps) = (3e-4, 1000);
        assert_eq!(lr_at(lr, 0, steps, 0.0), lr);
        assert_eq!(lr_at(lr, 999, steps, 0.0), lr);
        assert_eq!(lr_at(lr, 699, steps, 0.3), lr);
        assert!((lr_at(lr, 700, steps, 0.3) - lr).abs() < 1e-12);
        assert!((lr_at(lr, 850, steps, 0.3) - lr * 0.5).abs() < 1e-12);
        assert!(lr_at(lr, 1000, steps, 0.3).abs() < 1e-12);
        let tail: Vec<f64> = (700..=1000).map(|s| lr_at(lr, s, steps, 0.3)).collect();
        assert!(tail.windows(2).all(|w| w[1] <= w[0]));
        // The whole run annealed.
        assert!((lr_at(lr, 500, steps, 1.0) - lr * 0.5).abs() < 1e-12);
    }
}
