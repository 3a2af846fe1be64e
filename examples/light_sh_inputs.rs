//! Measures what the DPI head gains on held-out lights when it reads, beside
//! the light's latent, the light's exact spherical-harmonic coefficients
//! (bands 1..=L per channel; band 0 is the same for every light under the
//! per-channel light rule). The light side of the first layer is computed
//! once per frame, so such inputs cost a frame nothing per pixel.
//!
//! Fine-tunes the shipped DPI head (models/fp32, in the latent space of the
//! shipped encoder models/fp32/encoder.safetensors) on the second stage's data
//! for STEPS steps, once as it is and once per L with the new first-layer
//! columns starting at zero (so every arm starts from the shipped head's
//! outputs), and prints the held-out relative error of each:
//!
//! ```sh
//! cargo run --release --features train --example light_sh_inputs -- DATA STEPS MIXES L...
//! cargo run --release --features train --example light_sh_inputs -- data/t3 4000 4096 2 4
//! ```
//!
//! DATA holds the datasets of scripts/train-models.sh (train, lights, val).

use std::path::Path;

use candle_core::{Device, Tensor};
use nbf::basis::sh;
use nbf::nn::{ConvWeights, MlpWeights, NetSpec};
use nbf::sphere::octahedral::SphericalMap;
use nbf::train::TrainConvNet;
use nbf::train::data::apply_light_norm;
use nbf::train::latent::{LatentData, train_head};
use nbf::train::model::HeadLoss;
use nbf::train::stages::load_maps;
use nbf::train::trainer::{Pairs, TrainOptions};

/// Bands 1..=l_max of each channel, scaled by Y₀₀ (so that a mean-1 map's
/// band 0 would be 1), through the batched projection the bases use.
fn sh_inputs(maps: &[SphericalMap], l_max: usize) -> Vec<Vec<f32>> {
    let s = (1.0 / (4.0 * std::f64::consts::PI).sqrt()) as f32;
    sh::Projector::new(l_max, maps[0].n)
        .project(maps)
        .iter()
        .map(|c| {
            c.iter()
                .flat_map(|ch| ch[1..].iter().map(|x| x * s))
                .collect()
        })
        .collect()
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 4 {
        return Err("usage: light_sh_inputs DATA STEPS MIXES L... (see the file's header)".into());
    }
    let dir = Path::new(&args[0]);
    let steps: usize = args[1].parse()?;
    let mixes: usize = args[2].parse()?;
    let bands: Vec<usize> = args[3..]
        .iter()
        .map(|a| a.parse())
        .collect::<Result<_, _>>()?;
    let spec = NetSpec::default();
    let dev = Device::Cpu;
    let (enc_w, norm) =
        ConvWeights::load_encoder(Path::new("models/fp32/encoder.safetensors"), &spec.encoder)?;
    let enc = TrainConvNet::from_weights(&spec.encoder, &enc_w, &dev)?;
    let load =
        |d: &str, extra: Option<&Path>, mixes: usize| -> Result<_, Box<dyn std::error::Error>> {
            let (mut lights, pp) =
                load_maps(&dir.join(d), extra, &["transport"], spec.encoder.map_size)?;
            apply_light_norm(&mut lights, norm);
            let refs: Vec<&[_]> = pp.iter().map(|v| &v[..]).collect();
            Ok((
                LatentData::new(&enc, &lights, &refs, mixes, 1, norm, &dev)?,
                lights,
            ))
        };
    let t0 = std::time::Instant::now();
    let extra = dir.join("lights");
    let (train, train_lights) = load("train", Some(&extra), mixes)?;
    let (val, val_lights) = load("val", None, 0)?;
    println!(
        "{} training lights ({} of them mixtures) x {} pixels, {} x {} held-out pairs; encoded in {:.0} s",
        train.n_lights,
        train.mixes.len(),
        train.n_pixels,
        val.n_lights,
        val.n_pixels,
        t0.elapsed().as_secs_f64()
    );
    let shipped = MlpWeights::load(Path::new("models/fp32/dpi.safetensors"), "dpi", &spec.dpi)?;
    let opts = |name: String| TrainOptions {
        steps,
        batch: 512,
        lr: 3e-4,
        seed: 1,
        every: steps,
        out: std::env::temp_dir().join(name),
        pairs: Pairs::All,
    };
    let run = |hs: &nbf::nn::MlpSpec,
               init: &MlpWeights,
               train: &LatentData,
               val: &LatentData,
               name: String|
     -> Result<f32, Box<dyn std::error::Error>> {
        let o = opts(name);
        let _ = std::fs::remove_dir_all(&o.out);
        let (_, log, _) = train_head("dpi", hs, init, train, val, &o, HeadLoss::Relative, |_| {})?;
        let _ = std::fs::remove_dir_all(&o.out);
        Ok(log
            .iter()
            .rev()
            .find(|p| p.val_dpi.is_finite())
            .map_or(f32::NAN, |p| p.val_dpi))
    };
    let before = val.error(&nbf::train::TrainMlp::from_weights(
        &spec.dpi, &shipped, &dev,
    )?)?;
    println!("shipped head: held-out relative error {before:.4}");
    let t = std::time::Instant::now();
    let base = run(
        &spec.dpi,
        &shipped,
        &train,
        &val,
        "light-sh-inputs-0".into(),
    )?;
    println!(
        "latent only, {steps} more steps: {base:.4} ({:.0} s)",
        t.elapsed().as_secs_f64()
    );
    for &l_max in &bands {
        let mut train_x = sh_inputs(&train_lights, l_max);
        // A mixture's coefficients are its lights' combined as the maps were
        // (projection is linear), times the tint per channel.
        for m in &train.mixes {
            let mut v = vec![0f32; train_x[0].len()];
            let per = v.len() / 3;
            for (&i, &w) in m.lights.iter().zip(&m.weights) {
                for (k, x) in v.iter_mut().enumerate() {
                    *x += w * m.tint[k / per] * train_x[i][k];
                }
            }
            train_x.push(v);
        }
        let val_x = sh_inputs(&val_lights, l_max);
        let append = |d: &LatentData, x: &[Vec<f32>]| -> candle_core::Result<LatentData> {
            let w = x[0].len();
            let t = Tensor::from_vec(x.concat(), (x.len(), w), &dev)?;
            Ok(LatentData {
                lights: Tensor::cat(&[d.lights.clone(), t], 1)?,
                pixels: d.pixels.clone(),
                targets: d.targets.clone(),
                n_lights: d.n_lights,
                n_pixels: d.n_pixels,
                mixes: d.mixes.clone(),
            })
        };
        let (tr, va) = (append(&train, &train_x)?, append(&val, &val_x)?);
        let extra = train_x[0].len();
        let mut hs = spec.dpi.clone();
        let (lat, k) = (hs.inputs[0], hs.input_width());
        hs.inputs[0] += extra;
        let mut init = shipped.clone();
        let w0 = &mut init.layers[0].0;
        *w0 = w0
            .chunks(k)
            .flat_map(|row| {
                let mut r = row[..lat].to_vec();
                r.extend(std::iter::repeat_n(0.0, extra));
                r.extend_from_slice(&row[lat..]);
                r
            })
            .collect();
        let t = std::time::Instant::now();
        let e = run(&hs, &init, &tr, &va, format!("light-sh-inputs-{l_max}"))?;
        println!(
            "latent + SH bands 1..={l_max} ({extra} numbers), {steps} more steps: {e:.4} ({:.0} s)",
            t.elapsed().as_secs_f64()
        );
    }
    Ok(())
}
