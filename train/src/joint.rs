//! The joint stage (encoder, decoder and the DPI or TPI head, loss
//! 0.05·L_ED + L_head as [`super::product`] states it; the shared stage a
//! TPI head beside the DPI head, + L_TPI) without a tensor graph: [`DenseConvNet`] for the encoder and the decoder,
//! [`DenseTrainer`] for the head, the latents' gradient summed from the
//! decoder's and the head's.
//!
//! The head reads its pairs through the first-layer split: a batch of B
//! lights and B pixels gives B² pairs, and the lights' B latents enter the
//! first layer once each. The numbers are those of the candle graph
//! ([`super::product::losses`] and [`super::trainer::AdamW`]) up to
//! summation order (a test compares the gradients and a step), and the
//! checkpoint has the candle stage's layout, so either path resumes the
//! other's.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Device, Tensor};
use rayon::prelude::*;

use super::dense::{DenseInput, DenseLoss, DenseTrainer, loss_gradient, ordered_sum};
use super::dense_conv::DenseConvNet;
use super::product::{App, Batch, ProductModel};
use super::{TrainConvNet, TrainMlp};
use nbf::nn::{ConvWeights, MlpWeights, NetSpec};

/// The shared stage's TPI head beside the joint stage's DPI head: its
/// trainer and the buffers of a step. It reads the batch's lights (group
/// 0) and its pixels' visibility and BRDF maps (groups 2 and 3).
pub struct SideHead {
    pub net: DenseTrainer,
    bufs: HeadBuffers,
}

/// A head's buffers of a step: per pair its pixel latents, their gradient
/// and that of the light rows, the targets and the loss's gradient at the
/// output.
#[derive(Default)]
struct HeadBuffers {
    rest: Vec<f32>,
    d_first: Vec<f32>,
    d_rest: Vec<f32>,
    target: Vec<f32>,
    d_out: Vec<f32>,
}

/// Where a batch's latents are: every map's latent (`z`, `lat` each), the
/// first `light_rows` the lights', each group's first row, and per pair its
/// light (`pick`) and its pixel.
struct PairLayout<'a> {
    z: &'a [f32],
    lat: usize,
    light_rows: usize,
    offsets: &'a [usize],
    pick: &'a [u32],
    pixel_of_pair: &'a [u32],
}

impl HeadBuffers {
    /// `net` on the pairs, reading the pixel latents of `groups`: the loss
    /// (relative), its gradient kept.
    fn forward(
        &mut self,
        net: &mut DenseTrainer,
        at: &PairLayout,
        groups: &[usize],
    ) -> nbf::Result<f32> {
        gather_rows(
            at.z,
            at.lat,
            at.offsets,
            groups,
            at.pixel_of_pair,
            &mut self.rest,
        );
        let x = DenseInput::Split {
            first: &at.z[..at.light_rows * at.lat],
            pick: at.pick,
            rest: &self.rest,
        };
        let c = net.spec().output;
        let out = net.forward(x)?;
        self.d_out.resize(out.len(), 0.0);
        Ok(loss_gradient(
            DenseLoss::Relative,
            out,
            &self.target,
            c,
            &mut self.d_out,
        ))
    }

    /// `net`'s parameter gradients for the last forward, and its input
    /// gradient added to the latents' (`d_z`, laid out as `at.z`).
    fn backward(
        &mut self,
        net: &mut DenseTrainer,
        at: &PairLayout,
        groups: &[usize],
        d_z: &mut [f32],
    ) -> nbf::Result<()> {
        let x = DenseInput::Split {
            first: &at.z[..at.light_rows * at.lat],
            pick: at.pick,
            rest: &self.rest,
        };
        net.backward_from(x, &self.d_out)?;
        net.input_gradient(x, &mut self.d_first, &mut self.d_rest)?;
        for (d, &g) in d_z.iter_mut().zip(&self.d_first) {
            *d += g;
        }
        scatter_rows(
            d_z,
            at.lat,
            at.offsets,
            groups,
            at.pixel_of_pair,
            &self.d_rest,
        );
        Ok(())
    }
}

/// The batch groups the side head reads per pixel.
const SIDE_GROUPS: [usize; 2] = [2, 3];

/// The three networks of the joint stage (four with the shared stage's
/// TPI head) and the buffers of a step.
pub struct JointTrainer {
    pub spec: NetSpec,
    pub head: App,
    pub encoder: DenseConvNet,
    pub decoder: DenseConvNet,
    pub net: DenseTrainer,
    /// Weight of the pooled linear-energy term of the representation loss
    /// ([`pooled_energy`]; 0: off, the candle graph's loss).
    pub energy: f32,
    /// The shared stage's TPI head ([`JointTrainer::add_tpi_head`]): the
    /// encoder then sees transport, visibility and BRDF maps.
    pub tpi: Option<SideHead>,
    maps: Vec<f32>,
    d_rec: Vec<f32>,
    z: Vec<f32>,
    d_z: Vec<f32>,
    pick: Vec<u32>,
    /// The main head's buffers.
    bufs: HeadBuffers,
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
    /// The pooled linear-energy term before its weight (0 when off).
    pub l_energy: f32,
    /// The shared stage's L_TPI (0 without its TPI head).
    pub l_tpi: f32,
}

fn flat(t: &Tensor) -> nbf::Result<Vec<f32>> {
    t.flatten_all()
        .and_then(|t| t.to_vec1())
        .map_err(|e| nbf::Error::arg("joint trainer", e.to_string()))
}

fn candle(e: candle_core::Error) -> nbf::Error {
    nbf::Error::arg("joint trainer", e.to_string())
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
    ) -> nbf::Result<JointTrainer> {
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
            energy: 0.0,
            tpi: None,
            maps: Vec::new(),
            d_rec: Vec::new(),
            z: Vec::new(),
            d_z: Vec::new(),
            pick: Vec::new(),
            bufs: HeadBuffers::default(),
            pixel_of_pair: Vec::new(),
            offsets: Vec::new(),
            light_rows: 0,
        })
    }

    /// The stage at a candle model's parameters.
    pub fn from_model(m: &ProductModel, lr: f64) -> nbf::Result<JointTrainer> {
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
    pub fn to_model(&self) -> nbf::Result<ProductModel> {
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

    /// Adds the shared stage's TPI head at these weights (AdamW moments
    /// zero, its own step 0): batches then carry transport, visibility and
    /// BRDF maps, and the loss is 0.05·L_ED + L_DPI + L_TPI.
    pub fn add_tpi_head(&mut self, w: &MlpWeights, lr: f64) -> nbf::Result<()> {
        if self.head != App::Dpi {
            return Err(nbf::Error::arg(
                "joint trainer",
                "the shared stage's TPI head goes beside a DPI head",
            ));
        }
        self.tpi = Some(SideHead {
            net: DenseTrainer::from_weights(&self.spec.tpi, w, lr)?,
            bufs: HeadBuffers::default(),
        });
        Ok(())
    }

    pub fn step(&self) -> usize {
        self.net.step
    }

    pub fn set_lr(&mut self, lr: f64) {
        self.encoder.lr = lr;
        self.decoder.lr = lr;
        self.net.lr = lr;
        if let Some(h) = &mut self.tpi {
            h.net.lr = lr;
        }
    }

    /// The batch groups the main head reads per pixel.
    fn main_groups(&self) -> std::ops::RangeInclusive<usize> {
        1..=self.head.kinds().len()
    }

    /// Refuses a batch of map groups this trainer's heads do not read.
    fn check_batch(&self, b: &Batch) -> nbf::Result<()> {
        let groups = b.groups.len();
        let side = if self.tpi.is_some() { 2 } else { 0 };
        if groups != 1 + self.head.kinds().len() + side || (side > 0) != b.tpi_target.is_some() {
            return Err(nbf::Error::arg(
                "joint trainer",
                format!(
                    "a batch of {groups} map groups for a {:?} head{}",
                    self.head,
                    if side > 0 {
                        " and the shared stage's TPI head"
                    } else {
                        ""
                    }
                ),
            ));
        }
        Ok(())
    }

    /// The forward pass of one batch: the losses, and their gradients at
    /// the outputs kept for [`JointTrainer::backward`].
    pub fn forward(&mut self, b: &Batch) -> nbf::Result<JointLosses> {
        self.check_batch(b)?;
        let mut sizes = Vec::new();
        self.maps.clear();
        for g in &b.groups {
            sizes.push(g.dim(0).map_err(candle)?);
            self.maps.extend(flat(g)?);
        }
        self.pick = flat_u32(&b.pairs.0)?;
        self.pixel_of_pair = flat_u32(&b.pairs.1)?;
        self.bufs.target = flat(&b.target)?;
        let lat = self.spec.latent;

        // Encode every map; decode every latent.
        let z = self.encoder.forward(&self.maps)?;
        self.z.clear();
        self.z.extend_from_slice(z);
        let rec = self.decoder.forward(&self.z)?;
        if rec.len() != self.maps.len() {
            return Err(nbf::Error::arg(
                "joint trainer",
                "the decoder's maps are not the encoder's size",
            ));
        }
        // L_ED: L1 in the μ-law domain (the encoder's compressed input is
        // the target), its gradient weighted by 0.05.
        if self.spec.encoder.layers[0].mu_law.is_none() {
            return Err(nbf::Error::arg(
                "joint trainer",
                "the encoder's first layer applies no μ-law: L_ED has no target domain",
            ));
        }
        let l_ed = reconstruction_l1(rec, self.encoder.layer_input(), &mut self.d_rec);
        let l_energy = if self.energy > 0.0 {
            let n = self.spec.encoder.map_size;
            let mu = self.spec.encoder.layers[0].mu_law.unwrap_or(16.0);
            pooled_energy(
                rec,
                &self.maps,
                n,
                ENERGY_POOL.min(n),
                mu,
                self.energy,
                &mut self.d_rec,
            )
        } else {
            0.0
        };

        // The head on the pairs: the lights' latents once each, the pixels'
        // latents per pair.
        self.offsets = sizes
            .iter()
            .scan(0, |s, &k| {
                let o = *s;
                *s += k;
                Some(o)
            })
            .collect();
        self.light_rows = sizes[0];
        let main: Vec<usize> = self.main_groups().collect();
        let at = PairLayout {
            z: &self.z,
            lat,
            light_rows: self.light_rows,
            offsets: &self.offsets,
            pick: &self.pick,
            pixel_of_pair: &self.pixel_of_pair,
        };
        let l_head = self.bufs.forward(&mut self.net, &at, &main)?;
        let l_tpi = match (&mut self.tpi, &b.tpi_target) {
            (Some(h), Some(t)) => {
                h.bufs.target = flat(t)?;
                h.bufs.forward(&mut h.net, &at, &SIDE_GROUPS)?
            }
            _ => 0.0,
        };
        Ok(JointLosses {
            total: 0.05 * l_ed + self.energy * l_energy + l_head + l_tpi,
            l_ed,
            l_head,
            l_energy,
            l_tpi,
        })
    }

    /// Every parameter's gradient for the last forward's losses.
    pub fn backward(&mut self) -> nbf::Result<()> {
        // The latents' gradient: the decoder's plus the heads'.
        self.decoder.backward_from(&self.d_rec, true)?;
        self.d_z.clear();
        self.d_z.extend_from_slice(self.decoder.input_gradient()?);
        let main: Vec<usize> = self.main_groups().collect();
        let at = PairLayout {
            z: &self.z,
            lat: self.spec.latent,
            light_rows: self.light_rows,
            offsets: &self.offsets,
            pick: &self.pick,
            pixel_of_pair: &self.pixel_of_pair,
        };
        self.bufs
            .backward(&mut self.net, &at, &main, &mut self.d_z)?;
        if let Some(h) = &mut self.tpi {
            h.bufs
                .backward(&mut h.net, &at, &SIDE_GROUPS, &mut self.d_z)?;
        }
        self.encoder.backward_from(&self.d_z, false)?;
        Ok(())
    }

    /// One AdamW update of every network.
    pub fn update(&mut self) {
        self.encoder.update();
        self.decoder.update();
        self.net.update();
        if let Some(h) = &mut self.tpi {
            h.net.update();
        }
    }

    /// backward and update: the step's losses (before the update).
    pub fn train_step(&mut self, b: &Batch) -> nbf::Result<JointLosses> {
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
        if let Some(h) = &self.tpi {
            for s in h.net.spec().layers() {
                v.push(vec![s.m, s.k]);
                v.push(vec![s.m]);
            }
        }
        v
    }

    /// Parameters, AdamW moments, the step and `rng_state` into `path` in
    /// the layout of [`super::trainer::save_checkpoint`] (through a
    /// temporary file and a rename); the shared stage's TPI head after the
    /// DPI head's parameters, its step a fourth number of the state.
    pub fn save(&self, path: &Path, rng_state: u64) -> candle_core::Result<()> {
        let dev = Device::Cpu;
        let mut t: HashMap<String, Tensor> = HashMap::new();
        let (em, ev) = self.encoder.moments();
        let (dm, dv) = self.decoder.moments();
        let (hp, hm, hv) = self.net.state();
        let side = self.tpi.as_ref().map(|h| h.net.state());
        let parts = flat_parts(self.encoder.params(), em, ev)
            .chain(flat_parts(self.decoder.params(), dm, dv))
            .chain(flat_parts(hp, hm, hv))
            .chain(side.into_iter().flat_map(|(p, m, v)| flat_parts(p, m, v)));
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
        let mut state = vec![step as u32, (rng_state >> 32) as u32, rng_state as u32];
        if let Some(h) = &self.tpi {
            state.push(h.net.step as u32);
        }
        let n = state.len();
        t.insert("state".into(), Tensor::from_vec(state, n, &dev)?);
        let tmp = path.with_extension("tmp");
        candle_core::safetensors::save(&t, &tmp)?;
        std::fs::rename(&tmp, path)?;
        Ok(())
    }

    /// What [`JointTrainer::save`] (or the candle stage) wrote: parameters,
    /// moments and step set; the RNG state returned. With the shared
    /// stage's TPI head, a checkpoint without one (a DPI stage's) loads the
    /// rest and leaves that head as it is, its step 0: the DPI stage goes on
    /// as a shared one.
    pub fn load(&mut self, path: &Path) -> candle_core::Result<u64> {
        let t = candle_core::safetensors::load(path, &Device::Cpu)?;
        let mut shapes = self.shapes();
        let side_layers = self.tpi.as_ref().map_or(0, |h| h.net.spec().layers().len());
        let base = shapes.len() - 2 * side_layers;
        let has_side = t.contains_key(&format!("param.{base:03}"));
        if side_layers > 0 && !has_side {
            shapes.truncate(base);
        }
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
        let want = if side_layers > 0 && has_side { 4 } else { 3 };
        if s.len() != want {
            candle_core::bail!(
                "{}: the state tensor has {} values, not {want}",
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
        let msg = |e: nbf::Error| candle_core::Error::Msg(format!("{}: {e}", path.display()));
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
        if let Some(h) = &mut self.tpi {
            if has_side {
                let (p, m, v) = take(side_layers);
                h.net.set_state(p, m, v).map_err(msg)?;
                h.net.step = s[3] as usize;
            } else {
                h.net.step = 0;
            }
        }
        Ok(((s[1] as u64) << 32) | s[2] as u64)
    }
}

/// The side, in texels, of the cells [`pooled_energy`] compares: 8 of a
/// 128×128 map is a 16×16 grid of equal-area cells about 14° across, so a
/// small sun's energy has to land in its own cell, not merely somewhere.
pub const ENERGY_POOL: usize = 8;

/// The pooled linear-energy term of the representation loss: the mean,
/// over maps, channels and `pool`×`pool` cells of the `n`×`n` maps
/// (channels last), of |mean of μ⁻¹(rec) − mean of max(map, 0)| in the
/// cell; `weight` times its gradient is added to `d_rec`. Returns the term
/// before the weight.
///
/// The μ-law L1 of L_ED compresses a sun of a few bright texels to a few
/// slightly larger numbers, so dropping it costs that loss almost nothing;
/// in linear units the same texels hold much of the light, and what
/// shading integrates is the energy per region, which this term charges
/// directly (the cells' average, not each texel: where inside its cell
/// the energy lies the μ-law term still sees).
pub fn pooled_energy(
    rec: &[f32],
    maps: &[f32],
    n: usize,
    pool: usize,
    mu: f32,
    weight: f32,
    d_rec: &mut [f32],
) -> f32 {
    let per_map = n * n * 3;
    let cells = n / pool;
    if per_map == 0 || cells == 0 || rec.len() != maps.len() || rec.len() != d_rec.len() {
        return 0.0;
    }
    let count = (rec.len() / per_map) * 3 * cells * cells;
    let ln = mu.ln_1p();
    // μ⁻¹(y) = ((1 + μ)^y − 1) / μ, continued below 0 (a smooth pull up
    // where the decoder undershoots) and capped above so that a wild
    // output cannot overflow (e^(20·ln 17) ≈ 4e24 is far past any light).
    let inv = |y: f32| ((y.min(20.0) * ln).exp() - 1.0) / mu;
    let slope = |y: f32| {
        if y < 20.0 {
            ln * (y * ln).exp() / mu
        } else {
            0.0
        }
    };
    let scale = weight / (count as f32 * (pool * pool) as f32);
    let sum = ordered_sum(
        d_rec
            .par_chunks_mut(per_map)
            .zip(rec.par_chunks(per_map))
            .zip(maps.par_chunks(per_map))
            .map(|((d, r), t)| {
                let mut s = 0f64;
                for cy in 0..cells {
                    for cx in 0..cells {
                        let texels = || {
                            (cy * pool..(cy + 1) * pool).flat_map(move |y| {
                                (cx * pool..(cx + 1) * pool).map(move |x| (y * n + x) * 3)
                            })
                        };
                        let (mut p, mut q) = ([0f32; 3], [0f32; 3]);
                        for i in texels() {
                            for c in 0..3 {
                                p[c] += inv(r[i + c]);
                                q[c] += t[i + c].max(0.0);
                            }
                        }
                        let area = (pool * pool) as f32;
                        let mut sign = [0f32; 3];
                        for c in 0..3 {
                            let e = (p[c] - q[c]) / area;
                            s += e.abs() as f64;
                            sign[c] = if e > 0.0 {
                                scale
                            } else if e < 0.0 {
                                -scale
                            } else {
                                0.0
                            };
                        }
                        for i in texels() {
                            for c in 0..3 {
                                d[i + c] += sign[c] * slope(r[i + c]);
                            }
                        }
                    }
                }
                s
            }),
    );
    (sum / count as f64) as f32
}

/// `rest`: per pair, the latents of its pixel in each of `groups` (batch
/// groups; `offsets` their first latent rows), one after the other.
fn gather_rows(
    z: &[f32],
    lat: usize,
    offsets: &[usize],
    groups: &[usize],
    pixel_of_pair: &[u32],
    rest: &mut Vec<f32>,
) {
    rest.clear();
    for &p in pixel_of_pair {
        for &g in groups {
            let row = offsets[g] + p as usize;
            rest.extend_from_slice(&z[row * lat..][..lat]);
        }
    }
}

/// The transpose of [`gather_rows`]: each pair's gradient of its pixel
/// latents added to those latents' rows of `d_z`.
fn scatter_rows(
    d_z: &mut [f32],
    lat: usize,
    offsets: &[usize],
    groups: &[usize],
    pixel_of_pair: &[u32],
    d_rest: &[f32],
) {
    let w = groups.len() * lat;
    for (k, &p) in pixel_of_pair.iter().enumerate() {
        for (j, &g) in groups.iter().enumerate() {
            let row = offsets[g] + p as usize;
            let src = &d_rest[k * w + j * lat..][..lat];
            for (d, &s) in d_z[row * lat..][..lat].iter_mut().zip(src) {
                *d += s;
            }
        }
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

fn flat_u32(t: &Tensor) -> nbf::Result<Vec<u32>> {
    t.to_vec1().map_err(candle)
}

/// L_ED: the mean L1 of the reconstruction `rec` against `tmaps` (the
/// encoder's μ-law-compressed input), its gradient weighted by 0.05 into
/// `d_rec`.
fn reconstruction_l1(rec: &[f32], tmaps: &[f32], d_rec: &mut Vec<f32>) -> f32 {
    let count = rec.len() as f32;
    d_rec.resize(rec.len(), 0.0);
    let l_ed = ordered_sum(
        d_rec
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
            }),
    );
    (l_ed / count as f64) as f32
}

#[cfg(test)]
mod tests {
    use super::pooled_energy;

    fn mu_law(v: f32, mu: f32) -> f32 {
        (v.max(0.0) * mu).ln_1p() / mu.ln_1p()
    }

    /// Two 4×4 maps in 2×2 cells: the term is 0 where the decoder returns
    /// the μ-law of the map, and its gradient is the loss's slope.
    #[test]
    fn pooled_energy_is_zero_at_the_target_and_its_gradient_is_the_slope() {
        let (n, pool, mu) = (4, 2, 16.0);
        let len = 2 * n * n * 3;
        // A fixed pseudo-random pattern: maps in [0, 6), decoder outputs
        // offset from their μ-law by up to ±0.3.
        let mut x = 0x9e37_79b9u32;
        let mut next = || {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            (x >> 8) as f32 / (1u32 << 24) as f32
        };
        let maps: Vec<f32> = (0..len).map(|_| 6.0 * next()).collect();
        let exact: Vec<f32> = maps.iter().map(|&v| mu_law(v, mu)).collect();
        let mut d = vec![0f32; len];
        let l0 = pooled_energy(&exact, &maps, n, pool, mu, 1.0, &mut d);
        // μ⁻¹(μ(v)) in f32: a few ulps of values up to 6.
        assert!(l0 < 1e-5, "{l0}");

        let rec: Vec<f32> = exact.iter().map(|&y| y + 0.6 * (next() - 0.5)).collect();
        let mut d = vec![0f32; len];
        let w = 0.5;
        let l = pooled_energy(&rec, &maps, n, pool, mu, w, &mut d);
        assert!(l > 0.01, "{l}");
        let h = 1e-3;
        let mut scratch = vec![0f32; len];
        for i in (0..len).step_by(5) {
            let mut up = rec.clone();
            up[i] += h;
            let mut dn = rec.clone();
            dn[i] -= h;
            let fd = w
                * (pooled_energy(&up, &maps, n, pool, mu, 1.0, &mut scratch)
                    - pooled_energy(&dn, &maps, n, pool, mu, 1.0, &mut scratch))
                / (2.0 * h);
            // Central differences of an f32 loss near 1 with h = 1e-3: a
            // rounding error of about 1e-7 / 1e-3 relative to the slope,
            // and no cell's error crosses 0 within h (checked by the sign
            // agreeing), so 2 % is generous.
            assert!(
                (fd - d[i]).abs() <= 0.02 * d[i].abs().max(1e-4),
                "texel {i}: analytic {} finite difference {fd}",
                d[i]
            );
        }
    }
}
