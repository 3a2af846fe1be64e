//! The encoder's last layer fine-tuned for the per-pixel maps (a scene
//! bake's view, or the second stage's training pixels).
//!
//! The frozen encoder compresses every map the same way, whatever shading
//! will ask of it; trained beside a head on the product, the last layer
//! chooses which 192 numbers a pixel keeps for the lights it meets. Only the last layer trains: the
//! first three are run once per traced map (their outputs, 64 × 16 × 16
//! features a map, kept for the training and the held-out pixels), and the
//! last is a linear convolution on them, so a step costs one small product
//! per pair more than the head alone. The lights keep the original encoder
//! (the rotation net works in its latent space), so the storage per pixel
//! and per light is unchanged: 192 numbers a map.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Device, Tensor};

use crate::dense_conv::DenseConvNet;
use nbf::error::{Error, Result};
use nbf::nn::{ConvNetSpec, ConvWeights};
use nbf::sphere::octahedral::SphericalMap;

/// The front (frozen, forward only) and the tail (trained) of an encoder,
/// and the front's outputs for every traced map.
pub struct EncoderTail {
    front: DenseConvNet,
    pub tail: DenseConvNet,
    /// Per traced pixel, its maps' features in the map order of
    /// [`nbf::precompute::App::kinds`] (`per` × `width` values).
    features: Vec<f32>,
    /// Features per map (the tail's input width).
    width: usize,
    /// Maps per pixel.
    per: usize,
    /// The batch's maps (offsets into `features`), kept between steps.
    maps: Vec<usize>,
}

impl EncoderTail {
    /// `spec`/`w` split before the last layer, for `pixels` traced pixels
    /// of `per` maps each; the tail trains at `lr`.
    pub fn new(
        spec: &ConvNetSpec,
        w: &ConvWeights,
        pixels: usize,
        per: usize,
        lr: f64,
    ) -> Result<EncoderTail> {
        let k = spec.layers.len();
        if k < 2 || w.layers.len() != k {
            return Err(Error::arg(
                "encoder tail",
                "the encoder has no front and last layer to split",
            ));
        }
        let sizes = spec.sizes();
        let front_spec = ConvNetSpec {
            name: "encoder front",
            map_size: spec.map_size,
            layers: spec.layers[..k - 1].to_vec(),
        };
        let tail_spec = ConvNetSpec {
            name: "encoder tail",
            map_size: sizes[k - 1],
            layers: spec.layers[k - 1..].to_vec(),
        };
        let front = DenseConvNet::from_weights(
            &front_spec,
            &ConvWeights {
                layers: w.layers[..k - 1].to_vec(),
            },
            0.0,
        )?;
        let tail = DenseConvNet::from_weights(
            &tail_spec,
            &ConvWeights {
                layers: w.layers[k - 1..].to_vec(),
            },
            lr,
        )?;
        let width = tail.input_width();
        Ok(EncoderTail {
            front,
            tail,
            features: vec![0.0; pixels * per * width],
            width,
            per,
            maps: Vec::new(),
        })
    }

    /// The front's features of traced pixels `first..` from their maps
    /// (`per` a pixel, in order).
    pub fn push_maps(&mut self, first: usize, maps: &[SphericalMap]) -> Result<()> {
        let x: Vec<f32> = maps
            .iter()
            .flat_map(|m| m.rgb.iter().flatten().copied())
            .collect();
        let f = self.front.forward(&x)?;
        let at = first * self.per * self.width;
        let dst = self
            .features
            .get_mut(at..at + f.len())
            .ok_or_else(|| Error::arg("encoder tail", "more traced maps than pixels"))?;
        dst.copy_from_slice(f);
        Ok(())
    }

    /// Per-pixel latent width (`per` latents).
    pub fn pixel_width(&self) -> usize {
        self.per * self.tail.output_width()
    }

    /// The tail's latents of every traced pixel (pixels × `pixel_width`).
    pub fn all_latents(&mut self) -> Result<Vec<f32>> {
        let pixels = self.features.len() / (self.per * self.width).max(1);
        let mut out = Vec::with_capacity(pixels * self.pixel_width());
        let maps: Vec<usize> = (0..pixels * self.per).collect();
        for c in maps.chunks(4096) {
            out.extend_from_slice(self.tail.forward_gathered(&self.features, c)?);
        }
        Ok(out)
    }

    /// The tail's forward on the features of `pixels` (traced positions):
    /// their latents, one row of `pixel_width` each, kept for a backward.
    /// The features are read in place (the gathered path: the last layer's
    /// 64 → 3 product is too skinny for a patch gather and `gemm`).
    pub fn forward(&mut self, pixels: impl Iterator<Item = usize>) -> Result<&[f32]> {
        let per = self.per;
        self.maps.clear();
        self.maps
            .extend(pixels.flat_map(|p| p * per..(p + 1) * per));
        self.tail.forward_gathered(&self.features, &self.maps)
    }

    /// Backward from the latents' gradient (rows of `pixel_width`) and one
    /// AdamW update of the tail.
    pub fn backward_update(&mut self, d_latents: &[f32]) -> Result<()> {
        self.tail.backward_gathered(&self.features, d_latents)?;
        self.tail.update();
        Ok(())
    }

    /// The tail back at `w`'s last layer, moments zero, step 0.
    pub fn restart(&mut self, w: &ConvWeights, lr: f64) -> Result<()> {
        let last = w.layers.len().saturating_sub(1);
        self.tail = DenseConvNet::from_weights(
            &self.tail.spec().clone(),
            &ConvWeights {
                layers: w.layers[last..].to_vec(),
            },
            lr,
        )?;
        Ok(())
    }

    /// The whole encoder: the front as it was, the tail as trained.
    pub fn weights(&self) -> ConvWeights {
        let mut layers = self.front.export().layers;
        layers.extend(self.tail.export().layers);
        ConvWeights { layers }
    }

    /// The tail's parameters, AdamW moments and step into `path` (a
    /// temporary file, then a rename).
    pub fn save(&self, path: &Path) -> candle_core::Result<()> {
        let dev = Device::Cpu;
        let mut t: HashMap<String, Tensor> = HashMap::new();
        let (m, v) = self.tail.moments();
        for (name, layers) in [("param", self.tail.params()), ("adam_m", m), ("adam_v", v)] {
            for (i, (w, b)) in layers.iter().enumerate() {
                t.insert(
                    format!("{name}.{i}.w"),
                    Tensor::from_slice(w, w.len(), &dev)?,
                );
                t.insert(
                    format!("{name}.{i}.b"),
                    Tensor::from_slice(b, b.len(), &dev)?,
                );
            }
        }
        t.insert(
            "step".into(),
            Tensor::from_slice(&[self.tail.step as u32], 1, &dev)?,
        );
        let tmp = path.with_extension("tmp");
        candle_core::safetensors::save(&t, &tmp)?;
        std::fs::rename(&tmp, path)?;
        Ok(())
    }

    /// What [`EncoderTail::save`] wrote, every length checked.
    pub fn load(&mut self, path: &Path) -> candle_core::Result<()> {
        let t = candle_core::safetensors::load(path, &Device::Cpu)?;
        let get = |k: String| -> candle_core::Result<Vec<f32>> {
            t.get(&k)
                .ok_or_else(|| {
                    candle_core::Error::Msg(format!("{}: no tensor {k}", path.display()))
                })?
                .to_vec1()
        };
        let layers = self.tail.params().len();
        let read = |name: &str| -> candle_core::Result<Vec<(Vec<f32>, Vec<f32>)>> {
            (0..layers)
                .map(|i| Ok((get(format!("{name}.{i}.w"))?, get(format!("{name}.{i}.b"))?)))
                .collect()
        };
        let (p, m, v) = (read("param")?, read("adam_m")?, read("adam_v")?);
        self.tail
            .set_state(p, m, v)
            .map_err(|e| candle_core::Error::Msg(format!("{}: {e}", path.display())))?;
        let step: Vec<u32> = t
            .get("step")
            .ok_or_else(|| candle_core::Error::Msg(format!("{}: no step", path.display())))?
            .to_vec1()?;
        self.tail.step = step.first().copied().unwrap_or(0) as usize;
        Ok(())
    }
}
