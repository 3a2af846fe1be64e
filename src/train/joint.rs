//! The joint stage (encoder, decoder and the DPI or TPI head, loss
//! 0.05·L_ED + L_head as [`super::trainer`] states it) without a tensor
//! graph: [`DenseConvNet`] for the encoder and the decoder,
//! [`DenseTrainer`] for the head, the latents' gradient summed from the
//! decoder's and the head's.
//!
//! The head reads its pairs through the first-layer split: a batch of B
//! lights and B pixels gives B² pairs, and the lights' B latents enter the
//! first layer once each. The numbers are those of the candle graph
//! ([`super::trainer::losses`] and [`super::trainer::AdamW`]) up to
//! summation order (a test compares the gradients and a step), and the
//! checkpoint has the candle stage's layout, so either path resumes the
//! other's.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Device, Tensor};
use rayon::prelude::*;

use super::dense::{DenseInput, DenseLoss, DenseTrainer, loss_gradient};
use super::dense_conv::DenseConvNet;
use super::trainer::{App, Batch, ProductModel};
use super::{TrainConvNet, TrainMlp};
use crate::nn::{ConvWeights, MlpWeights, NetSpec};

/// The three networks of the joint stage and the buffers of a step.
pub struct JointTrainer {
    pub spec: NetSpec,
    pub head: App,
    pub encoder: DenseConvNet,
    pub decoder: DenseConvNet,
    pub net: DenseTrainer,
    maps: Vec<f32>,
    d_rec: Vec<f32>,
    z: Vec<f32>,
    d_z: Vec<f32>,
    pick: Vec<u32>,
    rest: Vec<f32>,
    d_first: Vec<f32>,
    d_rest: Vec<f32>,
    target: Vec<f32>,
    d_out: Vec<f32>,
    /// The last forward's pixel of each pair and first latent row of each
    /// map group.
    pixel_of_pair: Vec<u32>,
    offsets: Vec<usize>,
    light_rows: usize,
}

/// The losses of one step: (total, L_ED, L_head), before the update.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointLosses {
    pub total: f32,
    pub l_ed: f32,
    pub l_head: f32,
}

fn flat(t: &Tensor) -> crate::Result<Vec<f32>> {
    t.flatten_all()
        .and_then(|t| t.to_vec1())
        .map_err(|e| crate::Error::arg("joint trainer", e.to_string()))
}

fn candle(e: candle_core::Error) -> crate::Error {
    crate::Error::arg("joint trainer", e.to_string())
}

impl JointTrainer {
    /// The stage at these weights, AdamW moments zero, step 0.
    pub fn from_weights(
        spec: &NetSpec,
        head: App,
        encoder: &ConvWeights,
        decoder: &ConvWeights,
        net: &MlpWeights,
        lr: f64,
    ) -> crate::Result<JointTrainer> {
        let hs = match head {
            App::Dpi => &spec.dpi,
            App::Tpi => &spec.tpi,
        };
        Ok(JointTrainer {
            spec: spec.clone(),
            head,
            encoder: DenseConvNet::from_weights(&spec.encoder, encoder, lr)?,
            decoder: DenseConvNet::from_weights(&spec.decoder, decoder, lr)?,
            net: DenseTrainer::from_weights(hs, net, lr)?,
            maps: Vec::new(),
            d_rec: Vec::new(),
            z: Vec::new(),
            d_z: Vec::new(),
            pick: Vec::new(),
            rest: Vec::new(),
            d_first: Vec::new(),
            d_rest: Vec::new(),
            target: Vec::new(),
            d_out: Vec::new(),
            pixel_of_pair: Vec::new(),
            offsets: Vec::new(),
            light_rows: 0,
        })
    }

    /// The stage at a candle model's parameters.
    pub fn from_model(m: &ProductModel, lr: f64) -> crate::Result<JointTrainer> {
        JointTrainer::from_weights(
            &m.spec,
            m.head,
            &m.encoder.export().map_err(candle)?,
            &m.decoder.export().map_err(candle)?,
            &m.net.export().map_err(candle)?,
            lr,
        )
    }

    /// The candle model at this stage's parameters (evaluation, export).
    pub fn to_model(&self) -> crate::Result<ProductModel> {
        let dev = Device::Cpu;
        let hs = match self.head {
            App::Dpi => &self.spec.dpi,
            App::Tpi => &self.spec.tpi,
        };
        Ok(ProductModel {
            spec: self.spec.clone(),
            head: self.head,
            encoder: TrainConvNet::from_weights(&self.spec.encoder, &self.encoder.export(), &dev)
                .map_err(candle)?,
            decoder: TrainConvNet::from_weights(&self.spec.decoder, &self.decoder.export(), &dev)
                .map_err(candle)?,
            net: TrainMlp::from_weights(hs, &self.net.export(), &dev).map_err(candle)?,
        })
    }

    pub fn step(&self) -> usize {
        self.net.step
    }

    pub fn set_lr(&mut self, lr: f64) {
        self.encoder.lr = lr;
        self.decoder.lr = lr;
        self.net.lr = lr;
    }

    /// The forward pass of one batch: the losses, and their gradients at
    /// the outputs kept for [`JointTrainer::backward`].
    pub fn forward(&mut self, b: &Batch) -> crate::Result<JointLosses> {
        let groups = b.groups.len();
        if groups != 1 + self.head.kinds().len() {
            return Err(crate::Error::arg(
                "joint trainer",
                format!("a batch of {groups} map groups for a {:?} head", self.head),
            ));
        }
        let mut sizes = Vec::new();
        self.maps.clear();
        for g in &b.groups {
            sizes.push(g.dim(0).map_err(candle)?);
            self.maps.extend(flat(g)?);
        }
        self.pick = flat_u32(&b.pairs.0)?;
        self.pixel_of_pair = flat_u32(&b.pairs.1)?;
        self.target = flat(&b.target)?;
        let lat = self.spec.latent;

        // Encode every map; decode every latent.
        let z = self.encoder.forward(&self.maps)?;
        self.z.clear();
        self.z.extend_from_slice(z);
        let rec = self.decoder.forward(&self.z)?;
        if rec.len() != self.maps.len() {
            return Err(crate::Error::arg(
                "joint trainer",
                "the decoder's maps are not the encoder's size",
            ));
        }
        // L_ED: L1 in the μ-law domain (the encoder's compressed input is
        // the target), its gradient weighted by 0.05.
        if self.spec.encoder.layers[0].mu_law.is_none() {
            return Err(crate::Error::arg(
                "joint trainer",
                "the encoder's first layer applies no μ-law: L_ED has no target domain",
            ));
        }
        let tmaps = self.encoder.layer_input();
        let count = rec.len() as f32;
        self.d_rec.resize(rec.len(), 0.0);
        let l_ed: f64 = self
            .d_rec
            .par_chunks_mut(4096)
            .zip(rec.par_chunks(4096))
            .zip(tmaps.par_chunks(4096))
            .map(|((d, r), t)| {
                let mut s = 0f64;
                for ((dv, &rv), &tv) in d.iter_mut().zip(r).zip(t) {
                    let e = rv - tv;
                    s += e.abs() as f64;
                    *dv = if e > 0.0 {
                        0.05 / count
                    } else if e < 0.0 {
                        -0.05 / count
                    } else {
                        0.0
                    };
                }
                s
            })
            .sum();
        let l_ed = (l_ed / count as f64) as f32;

        // The head on the pairs: the lights' latents once each, the pixels'
        // latents per pair.
        let per = self.head.kinds().len();
        self.offsets = sizes
            .iter()
            .scan(0, |s, &k| {
                let o = *s;
                *s += k;
                Some(o)
            })
            .collect();
        self.light_rows = sizes[0];
        self.rest.clear();
        for &p in &self.pixel_of_pair {
            for g in 1..=per {
                let row = self.offsets[g] + p as usize;
                self.rest.extend_from_slice(&self.z[row * lat..][..lat]);
            }
        }
        let x = DenseInput::Split {
            first: &self.z[..self.light_rows * lat],
            pick: &self.pick,
            rest: &self.rest,
        };
        let c = self.net.spec().output;
        let out = self.net.forward(x)?;
        self.d_out.resize(out.len(), 0.0);
        let l_head = loss_gradient(DenseLoss::Relative, out, &self.target, c, &mut self.d_out);
        Ok(JointLosses {
            total: 0.05 * l_ed + l_head,
            l_ed,
            l_head,
        })
    }

    /// Every parameter's gradient for the last forward's losses.
    pub fn backward(&mut self) -> crate::Result<()> {
        let lat = self.spec.latent;
        let per = self.head.kinds().len();
        let x = DenseInput::Split {
            first: &self.z[..self.light_rows * lat],
            pick: &self.pick,
            rest: &self.rest,
        };
        self.net.backward_from(x, &self.d_out)?;
        self.net
            .input_gradient(x, &mut self.d_first, &mut self.d_rest)?;

        // The latents' gradient: the decoder's plus the head's.
        self.decoder.backward_from(&self.d_rec, true)?;
        self.d_z.clear();
        self.d_z.extend_from_slice(self.decoder.input_gradient()?);
        for (d, &g) in self.d_z.iter_mut().zip(&self.d_first) {
            *d += g;
        }
        let w = per * lat;
        for (k, &p) in self.pixel_of_pair.iter().enumerate() {
            for g in 1..=per {
                let row = self.offsets[g] + p as usize;
                let src = &self.d_rest[k * w + (g - 1) * lat..][..lat];
                for (d, &s) in self.d_z[row * lat..][..lat].iter_mut().zip(src) {
                    *d += s;
                }
            }
        }
        self.encoder.backward_from(&self.d_z, false)?;
        Ok(())
    }

    /// One AdamW update of all three networks.
    pub fn update(&mut self) {
        self.encoder.update();
        self.decoder.update();
        self.net.update();
    }

    /// backward and update: the step's losses (before the update).
    pub fn train_step(&mut self, b: &Batch) -> crate::Result<JointLosses> {
        let l = self.forward(b)?;
        self.backward()?;
        self.update();
        Ok(l)
    }

    /// Every parameter in the candle stage's order (encoder, decoder, head;
    /// per layer w then b) with its shape.
    fn shapes(&self) -> Vec<Vec<usize>> {
        let mut v = Vec::new();
        for net in [&self.spec.encoder, &self.spec.decoder] {
            for l in &net.layers {
                let (a, b) = if l.transposed {
                    (l.cin, l.cout)
                } else {
                    (l.cout, l.cin)
                };
                v.push(vec![a, b, l.kernel, l.kernel]);
                v.push(vec![l.cout]);
            }
        }
        for s in self.net.spec().layers() {
            v.push(vec![s.m, s.k]);
            v.push(vec![s.m]);
        }
        v
    }

    /// Parameters, AdamW moments, the step and `rng_state` into `path` in
    /// the layout of [`super::trainer::save_checkpoint`] (through a
    /// temporary file and a rename).
    pub fn save(&self, path: &Path, rng_state: u64) -> candle_core::Result<()> {
        let dev = Device::Cpu;
        let mut t: HashMap<String, Tensor> = HashMap::new();
        let (em, ev) = self.encoder.moments();
        let (dm, dv) = self.decoder.moments();
        let (hp, hm, hv) = self.net.state();
        let parts = flat_parts(self.encoder.params(), em, ev)
            .chain(flat_parts(self.decoder.params(), dm, dv))
            .chain(flat_parts(hp, hm, hv));
        for (i, ((p, m, v), shape)) in parts.zip(self.shapes()).enumerate() {
            t.insert(
                format!("param.{i:03}"),
                Tensor::from_slice(p, &shape[..], &dev)?,
            );
            t.insert(
                format!("adam_m.{i:03}"),
                Tensor::from_slice(m, &shape[..], &dev)?,
            );
            t.insert(
                format!("adam_v.{i:03}"),
                Tensor::from_slice(v, &shape[..], &dev)?,
            );
        }
        let step = self.step();
        t.insert(
            "state".into(),
            Tensor::from_vec(
                vec![step as u32, (rng_state >> 32) as u32, rng_state as u32],
                3,
                &dev,
            )?,
        );
        let tmp = path.with_extension("tmp");
        candle_core::safetensors::save(&t, &tmp)?;
        std::fs::rename(&tmp, path)?;
        Ok(())
    }

    /// What [`JointTrainer::save`] (or the candle stage) wrote: parameters,
    /// moments and step set; the RNG state returned.
    pub fn load(&mut self, path: &Path) -> candle_core::Result<u64> {
        let t = candle_core::safetensors::load(path, &Device::Cpu)?;
        let shapes = self.shapes();
        let get = |k: &str, shape: &[usize]| -> candle_core::Result<Vec<f32>> {
            let x = t.get(k).ok_or_else(|| {
                candle_core::Error::Msg(format!("{}: no tensor {k}", path.display()))
            })?;
            if x.dims() != shape {
                candle_core::bail!(
                    "{}: {k} has shape {:?}, the model {:?}",
                    path.display(),
                    x.dims(),
                    shape
                );
            }
            x.flatten_all()?.to_vec1()
        };
        let mut all = Vec::new();
        for (i, shape) in shapes.iter().enumerate() {
            all.push((
                get(&format!("param.{i:03}"), shape)?,
                get(&format!("adam_m.{i:03}"), shape)?,
                get(&format!("adam_v.{i:03}"), shape)?,
            ));
        }
        let s: Vec<u32> = t
            .get("state")
            .ok_or_else(|| candle_core::Error::Msg(format!("{}: no state", path.display())))?
            .to_vec1()?;
        if s.len() != 3 {
            candle_core::bail!(
                "{}: the state tensor has {} values, not 3",
                path.display(),
                s.len()
            );
        }
        let mut it = all.into_iter();
        let mut take = |layers: usize| {
            let (mut p, mut m, mut v) = (Vec::new(), Vec::new(), Vec::new());
            for _ in 0..layers {
                let (wp, wm, wv) = it.next().expect("counted");
                let (bp, bm, bv) = it.next().expect("counted");
                p.push((wp, bp));
                m.push((wm, bm));
                v.push((wv, bv));
            }
            (p, m, v)
        };
        let msg = |e: crate::Error| candle_core::Error::Msg(format!("{}: {e}", path.display()));
        let (p, m, v) = take(self.spec.encoder.layers.len());
        self.encoder.set_state(p, m, v).map_err(msg)?;
        let (p, m, v) = take(self.spec.decoder.layers.len());
        self.decoder.set_state(p, m, v).map_err(msg)?;
        let (p, m, v) = take(self.net.spec().layers().len());
        self.net.set_state(p, m, v).map_err(msg)?;
        let step = s[0] as usize;
        self.encoder.step = step;
        self.decoder.step = step;
        self.net.step = step;
        Ok(((s[1] as u64) << 32) | s[2] as u64)
    }
}

type Layers = [(Vec<f32>, Vec<f32>)];

/// Per parameter (w, then b, per layer): the values and both moments.
fn flat_parts<'a>(
    p: &'a Layers,
    m: &'a Layers,
    v: &'a Layers,
) -> impl Iterator<Item = (&'a [f32], &'a [f32], &'a [f32])> + 'a {
    p.iter().zip(m).zip(v).flat_map(|((p, m), v)| {
        [
            (&p.0[..], &m.0[..], &v.0[..]),
            (&p.1[..], &m.1[..], &v.1[..]),
        ]
    })
}

fn flat_u32(t: &Tensor) -> crate::Result<Vec<u32>> {
    t.to_vec1().map_err(candle)
}
