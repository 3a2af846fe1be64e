//! Joint training of the representation (encoder E, decoder D) with the DPI
//! network, as the paper (the graph and its losses: [`super::product`]),
//! and the rotation net. Lights are stored normalised to mean 1 (see
//! `data`).
//!
//! Adam with decoupled weight decay (AdamW), written here so that its moments
//! are part of the checkpoint: a resumed run continues exactly. Seeded batch
//! sampling; the RNG state is in the checkpoint too.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Device, Result, Tensor, Var};

use super::data::Rng;
use super::model::{TrainConvNet, TrainMlp, l1, relative_l1};
use super::product::{App, ProductModel, head_prediction, losses, make_batch, nhwc};
use super::run::Pairs;
use super::run::{LogPoint, TrainOptions, lr_at};
use nbf::nn::{ConvWeights, MlpWeights, NetSpec};
use nbf::sphere::octahedral::SphericalMap;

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
    let err = |e: nbf::Error| candle_core::Error::Msg(e.to_string());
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
    rots: &[nbf::sphere::rotation::Mat3],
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
fn rotation_rows(z: &Tensor, rots: &[nbf::sphere::rotation::Mat3]) -> Result<Tensor> {
    let r6: Vec<f32> = rots.iter().flat_map(nbf::sphere::rotation::to_r6).collect();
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
