//! Convolutional networks: the encoder E (maps to latent rows) and the
//! decoder D (latent rows back to maps), chains of [`Conv2d`] layers.

use crate::error::{Error, Result};
use crate::kernels::conv::{Conv2d, ConvInput, ConvOutput};
use crate::kernels::{Precision, Rows};
use crate::nn::{ConvNetSpec, ConvWeights};
use crate::vk::{Context, Recorder};

/// A convolutional encoder (or, recorded from latents, decoder) chain
/// with its weights on the device.
///
/// Threads: `Send + Sync`; recording takes `&self` (tests/hygiene.rs).
pub struct Encoder {
    /// The network's shape.
    pub spec: ConvNetSpec,
    /// Storage and arithmetic precision.
    pub precision: Precision,
    layers: Vec<Conv2d>,
}

/// Intermediate activations for a batch of maps (allocate once per batch size).
pub struct EncoderScratch {
    maps: usize,
    acts: Vec<Rows>,
}

impl Encoder {
    /// Uploads the encoder's weights.
    pub fn new(
        ctx: &Context,
        spec: &ConvNetSpec,
        weights: &ConvWeights,
        precision: Precision,
    ) -> Result<Encoder> {
        if spec.layers.is_empty() || weights.layers.len() != spec.layers.len() {
            return Err(Error::arg(
                spec.name,
                format!(
                    "{} weight layers for {} conv layers",
                    weights.layers.len(),
                    spec.layers.len()
                ),
            ));
        }
        let sizes = spec.sizes();
        let layers = spec
            .layers
            .iter()
            .zip(&weights.layers)
            .enumerate()
            .map(|(i, (l, (w, b)))| Conv2d::new(ctx, *l, sizes[i], sizes[i], w, b, precision))
            .collect::<Result<Vec<_>>>()?;
        Ok(Encoder {
            spec: spec.clone(),
            precision,
            layers,
        })
    }

    /// Intermediate buffers for `maps` maps at once.
    pub fn scratch(&self, ctx: &Context, maps: usize) -> Result<EncoderScratch> {
        let sizes = self.spec.sizes();
        let acts = self.spec.layers[..self.spec.layers.len() - 1]
            .iter()
            .enumerate()
            .map(|(i, l)| {
                Rows::new(
                    ctx,
                    "encoder.act",
                    maps * sizes[i + 1] * sizes[i + 1],
                    l.cout,
                    self.precision,
                )
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(EncoderScratch { maps, acts })
    }

    /// Records E over `maps` (maps × N × N rows of 3 channels, channels last)
    /// into `latents` (one row of [`ConvNetSpec::output_width`] per map).
    pub fn record(
        &self,
        rec: &mut Recorder<'_>,
        maps: &Rows,
        scratch: &EncoderScratch,
        latents: &Rows,
    ) -> Result<()> {
        self.record_marked(rec, maps, scratch, latents, &mut Vec::new())
    }

    /// As [`Encoder::record`], pushing onto `starts` the profile index of each
    /// layer's first dispatch (a layer may be split into several).
    pub fn record_marked(
        &self,
        rec: &mut Recorder<'_>,
        maps: &Rows,
        scratch: &EncoderScratch,
        latents: &Rows,
        starts: &mut Vec<usize>,
    ) -> Result<()> {
        let n = self.spec.map_size;
        if maps.n != scratch.maps * n * n || latents.n != scratch.maps {
            return Err(Error::arg(
                self.spec.name,
                format!(
                    "{} map rows and {} latent rows for a scratch of {} maps of {n}x{n}",
                    maps.n, latents.n, scratch.maps
                ),
            ));
        }
        self.record_io(
            rec,
            ConvInput::Maps(maps),
            scratch,
            ConvOutput::Latent(latents),
            starts,
        )
    }

    /// The chain from any input to any output kind (the decoder reads latents
    /// and writes maps); each layer checks its shapes.
    pub fn record_io(
        &self,
        rec: &mut Recorder<'_>,
        input: ConvInput<'_>,
        scratch: &EncoderScratch,
        output: ConvOutput<'_>,
        starts: &mut Vec<usize>,
    ) -> Result<()> {
        let last = self.layers.len() - 1;
        let mut input = Some(input);
        let mut output = Some(output);
        for (i, layer) in self.layers.iter().enumerate() {
            if i > 0 {
                rec.compute_barrier();
            }
            let inp = if i == 0 {
                input.take().expect("first layer")
            } else {
                ConvInput::Maps(&scratch.acts[i - 1])
            };
            let out = if i == last {
                output.take().expect("last layer")
            } else {
                ConvOutput::Maps(&scratch.acts[i])
            };
            starts.push(rec.profiled_dispatches());
            layer.record(rec, inp, out)?;
        }
        Ok(())
    }

    /// The layers in order.
    pub fn layers(&self) -> &[Conv2d] {
        &self.layers
    }

    /// Values saturated on store in any layer since the last call.
    pub fn take_saturated(&self, ctx: &Context) -> Result<u32> {
        self.layers.iter().map(|l| l.take_saturated(ctx)).sum()
    }
}

/// The decoder is the same chain, recorded from latents to maps with
/// [`Encoder::record_io`].
pub type Decoder = Encoder;
