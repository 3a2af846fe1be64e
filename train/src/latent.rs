//! The second training stage: a DPI or TPI head alone, in the latent space
//! of a fixed encoder. With E frozen every latent and every target is
//! computed once: the latents of all training maps by one encoder pass, the
//! targets of every (light, pixel) pair as one matrix product per channel
//! (∫ L·T dω = 4π/N² · Σ_texels L T; for TPI the per-pixel product V·B is
//! formed first, so ∫ L·V·B is the same product). A step is then the MLP
//! alone on a batch of random pairs drawn from all nl × np of them —
//! hundreds of pairs per step at a small fraction of a joint step's cost,
//! where the joint stage (`trainer::train_product`) pays for two encoder
//! passes per map. Resumable like the other stages (own checkpoint).

use candle_core::{DType, Device, Result, Tensor};
use std::path::Path;

use super::cache::{MatrixCache, key};
use super::data::{Rng, Shard};
use super::dense::{DenseInput, DenseLoss, DenseTrainer};
use super::model::{HeadLoss, TrainConvNet, TrainMlp, relative_l1};
use super::run::{LogPoint, TrainOptions};
use super::tail::EncoderTail;
use nbf::nn::light_features::LightFeatures;
use nbf::nn::{LightNorm, MlpSpec, MlpWeights};
use nbf::sphere::octahedral::{SphericalMap, texel_solid_angle};

/// Latents of the lights and of each per-pixel kind, and the table of every
/// pair's target.
pub struct LatentData {
    /// (lights, latent + light features): the head's light rows.
    pub lights: Tensor,
    /// Per kind (transport; or visibility, BRDF): (pixels, latent).
    pub pixels: Vec<Tensor>,
    /// (lights · pixels, 3): row l · pixels + p is ∫ of light l with pixel p.
    pub targets: Tensor,
    pub n_lights: usize,
    pub n_pixels: usize,
    /// The mixtures appended after the plain lights (rows n_lights − mixes.len() ..).
    pub mixes: Vec<Mixture>,
}

/// One augmented light: `tint ⊙ Σ weights[j] · lights[lights[j]]`.
#[derive(Clone, Debug)]
pub struct Mixture {
    pub lights: [usize; 3],
    /// Convex weights (sum 1).
    pub weights: [f32; 3],
    /// Per-channel tint (channels may be zero), normalised to mean 1.
    pub tint: [f32; 3],
}

impl Mixture {
    /// Under [`LightNorm::PerChannel`] the tint is 1: the lights already have
    /// every channel at mean 1, so their convex combination does too, and a
    /// tint would be divided out again by the normalisation.
    fn draw(rng: &mut Rng, n: usize, norm: LightNorm) -> Mixture {
        let lights = [0; 3].map(|_| rng.below(n));
        let mut weights = [0; 3].map(|_| rng.f() + 1e-3);
        let sum: f32 = weights.iter().sum();
        weights.iter_mut().for_each(|x| *x /= sum);
        // Any colour of the full palette, dark channels included (DPI is
        // linear per channel: a tint that zeroes a channel zeroes its
        // target), scaled to mean 1.
        let mut tint = super::data::palette_color(rng, super::data::Palette::Full, 0.5);
        let m = (tint[0] + tint[1] + tint[2]) / 3.0;
        tint.iter_mut().for_each(|x| *x /= m);
        if norm == LightNorm::PerChannel {
            tint = [1.0; 3];
        }
        Mixture {
            lights,
            weights,
            tint,
        }
    }

    /// The mixed map.
    pub fn map(&self, lights: &[SphericalMap]) -> SphericalMap {
        let mut m = SphericalMap::zeros(lights[0].n);
        for (&i, &w) in self.lights.iter().zip(&self.weights) {
            for (o, v) in m.rgb.iter_mut().zip(&lights[i].rgb) {
                for ch in 0..3 {
                    o[ch] += self.tint[ch] * w * v[ch];
                }
            }
        }
        m
    }
}

/// E(maps) as (maps, latent), in chunks of 16 maps (bounds memory).
pub fn encode_all(enc: &TrainConvNet, maps: &[SphericalMap], dev: &Device) -> Result<Tensor> {
    let mut out = Vec::new();
    for chunk in maps.chunks(16) {
        let n = chunk[0].n;
        let flat: Vec<f32> = chunk
            .iter()
            .flat_map(|m| m.rgb.iter().flatten().copied())
            .collect();
        let x = Tensor::from_vec(flat, (chunk.len(), n, n, 3), dev)?;
        out.push(enc.encode(&x)?.detach());
    }
    Tensor::cat(&out, 0)
}

/// The head's light rows of `maps`: E(map), then the light features.
pub fn light_rows(
    enc: &TrainConvNet,
    maps: &[SphericalMap],
    features: &LightFeatures,
    dev: &Device,
) -> Result<Tensor> {
    let z = encode_all(enc, maps, dev)?;
    if features.width() == 0 {
        return Ok(z);
    }
    let f: Vec<f32> = features.of(maps).concat();
    let f = Tensor::from_vec(f, (maps.len(), features.width()), dev)?;
    Tensor::cat(&[z, f], 1)
}

/// `z` (maps × latent, the latents of `maps`) followed by the light
/// features `spec` takes, when it takes any.
pub fn with_light_features(z: &Tensor, maps: &[SphericalMap], spec: &MlpSpec) -> Result<Tensor> {
    if spec.light_sh == 0 || maps.is_empty() {
        return Ok(z.clone());
    }
    let features = LightFeatures::new(spec, maps[0].n);
    let f = Tensor::from_vec(
        features.of(maps).concat(),
        (maps.len(), features.width()),
        z.device(),
    )?;
    Tensor::cat(&[z, &f], 1)
}

/// Channel `c` of the maps as a (maps, texels) matrix.
fn channel<'a>(
    maps: impl ExactSizeIterator<Item = &'a SphericalMap> + Clone,
    c: usize,
    dev: &Device,
) -> Result<Tensor> {
    let count = maps.len();
    let v: Vec<f32> = maps.flat_map(|m| m.rgb.iter().map(move |t| t[c])).collect();
    let texels = v.len().checked_div(count).unwrap_or(0);
    Tensor::from_vec(v, (count, texels), dev)
}

/// Per channel, the per-pixel side of the product table as a (pixels,
/// texels) matrix: the maps of one list, or the texel-wise product of two
/// (TPI's V·B).
fn pixel_channels(per_pixel: &[&[SphericalMap]], dev: &Device) -> Result<Vec<Tensor>> {
    (0..3)
        .map(|c| {
            let mut p = channel(per_pixel[0].iter(), c, dev)?;
            for more in &per_pixel[1..] {
                p = (p * channel(more.iter(), c, dev)?)?;
            }
            Ok(p)
        })
        .collect()
}

/// The targets of `lights` × the pixels of `pixels` (from
/// [`pixel_channels`]), (lights · pixels, 3).
fn light_products<'a>(
    lights: impl ExactSizeIterator<Item = &'a SphericalMap> + Clone,
    pixels: &[Tensor],
    dev: &Device,
) -> Result<Tensor> {
    let Some(n) = lights.clone().next().map(|m| m.n) else {
        return Tensor::zeros((0, 3), DType::F32, dev);
    };
    let dw = texel_solid_angle(n) as f64;
    let mut cols = Vec::new();
    for (c, p) in pixels.iter().enumerate() {
        let l = channel(lights.clone(), c, dev)?;
        // (lights, pixels) → flattened column.
        let t = (l.matmul(&p.t()?)? * dw)?;
        cols.push(t.flatten_all()?.unsqueeze(1)?);
    }
    Tensor::cat(&cols, 1)
}

/// The targets of every (light, pixel) pair, (lights · pixels, 3): the DPI
/// with one per-pixel list, the TPI with two (their texel-wise product).
/// fp32 sums of N² non-negative terms (candle's matmul): relative error
/// ~1e-6, far below the loss's 0.01 floor.
pub fn product_table(
    lights: &[SphericalMap],
    per_pixel: &[&[SphericalMap]],
    dev: &Device,
) -> Result<Tensor> {
    light_products(lights.iter(), &pixel_channels(per_pixel, dev)?, dev)
}

/// What [`LatentData::cached`] keeps its latents and targets in, and the
/// hashes of what they are computed from.
pub struct CacheKeys<'a> {
    pub cache: &'a MatrixCache,
    /// Hash of the encoder file's bytes.
    pub encoder: u64,
    /// The lights' shards, in the lights' order.
    pub lights: &'a [Shard],
    /// Each per-pixel kind's name and shards, in the order of `per_pixel`.
    pub per_pixel: &'a [(&'a str, Vec<Shard>)],
}

impl CacheKeys<'_> {
    /// The key of a light shard's light rows (latent and features).
    fn light_rows(&self, shard: u64, norm: LightNorm, light_sh: usize) -> u64 {
        key(&[
            b"light-rows",
            &self.encoder.to_le_bytes(),
            norm.as_str().as_bytes(),
            &(light_sh as u64).to_le_bytes(),
            &shard.to_le_bytes(),
        ])
    }

    /// The key of a per-pixel shard's latents.
    fn pixel_latents(&self, shard: u64) -> u64 {
        key(&[
            b"pixel-latents",
            &self.encoder.to_le_bytes(),
            &shard.to_le_bytes(),
        ])
    }

    /// The key of a light shard's targets against every pixel (no encoder:
    /// the targets are quadratures of the maps).
    fn targets(&self, shard: u64, norm: LightNorm) -> u64 {
        let mut parts: Vec<Vec<u8>> = vec![
            b"targets".to_vec(),
            norm.as_str().as_bytes().to_vec(),
            shard.to_le_bytes().to_vec(),
        ];
        for (kind, shards) in self.per_pixel {
            parts.push(kind.as_bytes().to_vec());
            parts.push(shards.iter().flat_map(|s| s.hash.to_le_bytes()).collect());
        }
        key(&parts.iter().map(|p| &p[..]).collect::<Vec<_>>())
    }

    /// The key of the light rows of `count` mixtures of these lights drawn from `seed`.
    fn mix_rows(&self, norm: LightNorm, light_sh: usize, count: usize, seed: u64) -> u64 {
        let lights: Vec<u8> = self
            .lights
            .iter()
            .flat_map(|s| s.hash.to_le_bytes())
            .collect();
        key(&[
            b"mix-rows",
            &self.encoder.to_le_bytes(),
            norm.as_str().as_bytes(),
            &(light_sh as u64).to_le_bytes(),
            &(count as u64).to_le_bytes(),
            &seed.to_le_bytes(),
            &lights,
        ])
    }
}

/// Rows of `maps` (`cols` each) by `compute`: at once without a cache, else
/// shard by shard through it (`key_of` a shard's hash).
#[allow(clippy::too_many_arguments)]
fn rows_by_shard(
    cache: Option<(&MatrixCache, &[Shard])>,
    what: &str,
    key_of: impl Fn(u64) -> u64,
    maps: &[SphericalMap],
    cols: usize,
    compute: impl Fn(&[SphericalMap]) -> Result<Tensor>,
    dev: &Device,
) -> Result<Tensor> {
    let Some((cache, shards)) = cache else {
        return compute(maps);
    };
    let mut all = Vec::with_capacity(maps.len() * cols);
    let mut at = 0;
    for s in shards {
        let part = &maps[at..at + s.len];
        all.extend(cache.get_or(what, key_of(s.hash), cols, || {
            compute(part)?.flatten_all()?.to_vec1::<f32>()
        })?);
        at += s.len;
    }
    Tensor::from_vec(all, (maps.len(), cols), dev)
}

/// Lights whose targets are computed in one product per channel (bounds the
/// light side's matrix to about 270 MB).
const TARGET_CHUNK: usize = 4096;

impl LatentData {
    /// Latents and targets of `lights` × `per_pixel`, plus `mixes` extra
    /// lights made from them (see [`LatentData::add_mixes`]); each light row
    /// carries the light features of degree `light_sh` after its latent
    /// (see [`nbf::nn::light_features`]; `lights` are normalised already).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        enc: &TrainConvNet,
        lights: &[SphericalMap],
        per_pixel: &[&[SphericalMap]],
        mixes: usize,
        seed: u64,
        norm: LightNorm,
        light_sh: usize,
        dev: &Device,
    ) -> Result<LatentData> {
        Self::cached(
            enc, lights, per_pixel, mixes, seed, norm, light_sh, dev, None,
        )
    }

    /// [`LatentData::new`] through a cache (when `keys` is Some): every
    /// shard's latents and every light shard's targets (and the mixtures'
    /// latents) are read from `keys.cache` when a file of theirs is there
    /// and computed (then written) when not. The same numbers as `new`: the
    /// light shards missing from the cache have their targets computed in
    /// other groups than `new`'s one product, which gemm sums alike (bit for
    /// bit in tests/train_smoke.rs and in a 13,312-light pass).
    #[allow(clippy::too_many_arguments)]
    pub fn cached(
        enc: &TrainConvNet,
        lights: &[SphericalMap],
        per_pixel: &[&[SphericalMap]],
        mixes: usize,
        seed: u64,
        norm: LightNorm,
        light_sh: usize,
        dev: &Device,
        keys: Option<&CacheKeys>,
    ) -> Result<LatentData> {
        let count = |s: &[Shard]| s.iter().map(|s| s.len).sum::<usize>();
        if let Some(k) = keys
            && (count(k.lights) != lights.len()
                || k.per_pixel.len() != per_pixel.len()
                || k.per_pixel
                    .iter()
                    .zip(per_pixel)
                    .any(|((_, s), m)| count(s) != m.len()))
        {
            candle_core::bail!("the cache's shard lists do not add up to the maps");
        }
        let features = LightFeatures::with_degree(light_sh, lights.first().map_or(1, |m| m.n));
        let mut d = Self::plain(enc, lights, per_pixel, &features, norm, dev, keys)?;
        if mixes > 0 {
            d.add_mixes(enc, lights, mixes, seed, norm, &features, keys)?;
        }
        Ok(d)
    }

    /// Light augmentation that costs no quadrature: the products are linear
    /// in the light, so a tinted convex combination L' = c ⊙ Σ w_i L_i of
    /// three lights has the targets c ⊙ Σ w_i y_i, a row combination of the
    /// table. Only L' is encoded (its latent is not linear in the lights).
    /// The tint c (per channel, mean 1) and the weights are seeded; `norm`:
    /// how `lights` were normalised (see [`Mixture`]'s tint).
    #[allow(clippy::too_many_arguments)]
    pub fn add_mixes(
        &mut self,
        enc: &TrainConvNet,
        lights: &[SphericalMap],
        count: usize,
        seed: u64,
        norm: LightNorm,
        features: &LightFeatures,
        keys: Option<&CacheKeys>,
    ) -> Result<()> {
        let dev = self.lights.device().clone();
        let mut rng = Rng::new(seed ^ 0x11C7_5EED);
        let base = self.n_lights;
        let mix: Vec<Mixture> = (0..count)
            .map(|_| Mixture::draw(&mut rng, base, norm))
            .collect();
        // The mixed maps are made 16 at a time (bounds memory).
        let encode = || -> Result<Tensor> {
            let parts = mix
                .chunks(16)
                .map(|c| {
                    let maps: Vec<SphericalMap> = c.iter().map(|x| x.map(lights)).collect();
                    light_rows(enc, &maps, features, &dev)
                })
                .collect::<Result<Vec<_>>>()?;
            Tensor::cat(&parts, 0)
        };
        let rows = match keys {
            None => encode()?,
            Some(k) => {
                let cols = self.lights.dim(1)?;
                let key = k.mix_rows(norm, features.degree(), count, seed);
                let v = k.cache.get_or("mix-rows", key, cols, || {
                    encode()?.flatten_all()?.to_vec1::<f32>()
                })?;
                Tensor::from_vec(v, (count, cols), &dev)?
            }
        };
        let mut ts = vec![self.targets.clone()];
        for x in &mix {
            let mut t = Tensor::zeros((self.n_pixels, 3), DType::F32, &dev)?;
            for (&i, &w) in x.lights.iter().zip(&x.weights) {
                let r = self.targets.narrow(0, i * self.n_pixels, self.n_pixels)?;
                t = (t + (r * w as f64)?)?;
            }
            let tint = Tensor::from_vec(x.tint.to_vec(), (1, 3), &dev)?;
            ts.push(t.broadcast_mul(&tint)?);
        }
        self.mixes.extend(mix);
        self.lights = Tensor::cat(&[self.lights.clone(), rows], 0)?;
        self.targets = Tensor::cat(&ts, 0)?;
        self.n_lights = base + count;
        Ok(())
    }

    fn plain(
        enc: &TrainConvNet,
        lights: &[SphericalMap],
        per_pixel: &[&[SphericalMap]],
        features: &LightFeatures,
        norm: LightNorm,
        dev: &Device,
        keys: Option<&CacheKeys>,
    ) -> Result<LatentData> {
        let n_pixels = per_pixel.first().map_or(0, |l| l.len());
        if lights.is_empty() || n_pixels == 0 || per_pixel.iter().any(|l| l.len() != n_pixels) {
            candle_core::bail!(
                "latent data needs lights ({}) and aligned per-pixel lists (lengths {:?})",
                lights.len(),
                per_pixel.iter().map(|l| l.len()).collect::<Vec<_>>()
            );
        }
        let latent = enc.spec.output_width();
        let light_sh = features.degree();
        let light_cache = keys.map(|k| (k.cache, k.lights));
        let light_rows = rows_by_shard(
            light_cache,
            "light-rows",
            |h| keys.map_or(0, |k| k.light_rows(h, norm, light_sh)),
            lights,
            latent + features.width(),
            |m| light_rows(enc, m, features, dev),
            dev,
        )?;
        let pixels = per_pixel
            .iter()
            .enumerate()
            .map(|(i, l)| {
                rows_by_shard(
                    keys.map(|k| (k.cache, &k.per_pixel[i].1[..])),
                    "pixel-latents",
                    |h| keys.map_or(0, |k| k.pixel_latents(h)),
                    l,
                    latent,
                    |m| encode_all(enc, m, dev),
                    dev,
                )
            })
            .collect::<Result<_>>()?;
        let targets = match keys {
            None => product_table(lights, per_pixel, dev)?,
            Some(k) => Self::cached_targets(k, lights, per_pixel, norm, dev)?,
        };
        Ok(LatentData {
            lights: light_rows,
            pixels,
            targets,
            n_lights: lights.len(),
            n_pixels,
            mixes: Vec::new(),
        })
    }

    /// The target table shard by shard through the cache: the shards found
    /// are read, the others computed together (in products of up to
    /// [`TARGET_CHUNK`] lights) and written.
    fn cached_targets(
        k: &CacheKeys,
        lights: &[SphericalMap],
        per_pixel: &[&[SphericalMap]],
        norm: LightNorm,
        dev: &Device,
    ) -> Result<Tensor> {
        let np = per_pixel[0].len();
        let cols = 3;
        let mut parts: Vec<Option<Vec<f32>>> = Vec::with_capacity(k.lights.len());
        let mut missing = Vec::new();
        let mut at = 0;
        for (i, s) in k.lights.iter().enumerate() {
            let key = k.targets(s.hash, norm);
            let got = k.cache.read("targets", key, cols);
            if got.is_none() {
                missing.push((i, at, key));
            }
            parts.push(got);
            at += s.len;
        }
        let hits = k.lights.len() - missing.len();
        if !missing.is_empty() {
            let px = pixel_channels(per_pixel, dev)?;
            let mut start = 0;
            while start < missing.len() {
                // Shards while their lights fit the chunk (at least one).
                let mut end = start + 1;
                let mut n = k.lights[missing[start].0].len;
                while end < missing.len() && n + k.lights[missing[end].0].len <= TARGET_CHUNK {
                    n += k.lights[missing[end].0].len;
                    end += 1;
                }
                let group = &missing[start..end];
                let maps = group
                    .iter()
                    .flat_map(|&(i, at, _)| &lights[at..at + k.lights[i].len]);
                let t: Vec<f32> = light_products(maps.collect::<Vec<_>>().into_iter(), &px, dev)?
                    .flatten_all()?
                    .to_vec1()?;
                let mut off = 0;
                for &(i, _, key) in group {
                    let len = k.lights[i].len * np * cols;
                    let v = t[off..off + len].to_vec();
                    k.cache
                        .write("targets", key, cols, &v)
                        .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
                    parts[i] = Some(v);
                    off += len;
                }
                start = end;
            }
        }
        k.cache.count(hits, missing.len());
        let all: Vec<f32> = parts.into_iter().flatten().flatten().collect();
        Tensor::from_vec(all, (lights.len() * np, cols), dev)
    }

    /// Every pixel's latents replaced by `z` (pixels × the kinds' latents
    /// side by side, in the kinds' order: what [`EncoderTail::all_latents`]
    /// gives).
    pub fn set_pixel_latents(&mut self, z: &[f32]) -> Result<()> {
        let widths: Vec<usize> = self
            .pixels
            .iter()
            .map(|t| t.dim(1))
            .collect::<Result<_>>()?;
        let w: usize = widths.iter().sum();
        if z.len() != self.n_pixels * w {
            candle_core::bail!(
                "{} pixel latent values for {} pixels of {w}",
                z.len(),
                self.n_pixels
            );
        }
        let dev = self.lights.device().clone();
        let mut at = 0;
        for (t, &kw) in self.pixels.iter_mut().zip(&widths) {
            let v: Vec<f32> = z
                .chunks_exact(w)
                .flat_map(|r| r[at..at + kw].iter().copied())
                .collect();
            *t = Tensor::from_vec(v, (self.n_pixels, kw), &dev)?;
            at += kw;
        }
        Ok(())
    }

    /// The head's input rows and the targets of pairs (`li[k]`, `pi[k]`).
    pub fn batch(&self, li: &[u32], pi: &[u32]) -> Result<(Tensor, Tensor)> {
        let dev = self.lights.device();
        let rows: Vec<u32> = li
            .iter()
            .zip(pi)
            .map(|(&l, &p)| l * self.n_pixels as u32 + p)
            .collect();
        let lt = Tensor::from_vec(li.to_vec(), li.len(), dev)?;
        let pt = Tensor::from_vec(pi.to_vec(), pi.len(), dev)?;
        let mut x = vec![self.lights.index_select(&lt, 0)?];
        for k in &self.pixels {
            x.push(k.index_select(&pt, 0)?);
        }
        let rt = Tensor::from_vec(rows.clone(), rows.len(), dev)?;
        Ok((Tensor::cat(&x, 1)?, self.targets.index_select(&rt, 0)?))
    }

    /// Mean relative error of `net` over every pair (chunks of 4096).
    pub fn error(&self, net: &TrainMlp) -> Result<f32> {
        let total = self.n_lights * self.n_pixels;
        let mut sum = 0f64;
        for start in (0..total).step_by(4096) {
            let k: Vec<u32> = (start as u32..(start + 4096).min(total) as u32).collect();
            let li: Vec<u32> = k.iter().map(|r| r / self.n_pixels as u32).collect();
            let pi: Vec<u32> = k.iter().map(|r| r % self.n_pixels as u32).collect();
            let (x, y) = self.batch(&li, &pi)?;
            let e = relative_l1(&net.forward(&x)?, &y)?.to_dtype(DType::F64)?;
            sum += e.to_scalar::<f64>()? * k.len() as f64;
        }
        Ok((sum / total as f64) as f32)
    }
}

impl LatentData {
    /// Σ prediction / Σ target of `net` per output channel over `pairs`
    /// pairs drawn at random (seeded) from every light × pixel; all of them
    /// when there are no more.
    pub fn channel_ratio(&self, net: &TrainMlp, pairs: usize, seed: u64) -> Result<Vec<f64>> {
        let total = self.n_lights * self.n_pixels;
        let mut rng = Rng::new(seed);
        let rows: Vec<usize> = if pairs >= total {
            (0..total).collect()
        } else {
            (0..pairs).map(|_| rng.below(total)).collect()
        };
        let c = self.targets.dim(1)?;
        let (mut pred, mut truth) = (vec![0f64; c], vec![0f64; c]);
        for chunk in rows.chunks(4096) {
            let li: Vec<u32> = chunk.iter().map(|r| (r / self.n_pixels) as u32).collect();
            let pi: Vec<u32> = chunk.iter().map(|r| (r % self.n_pixels) as u32).collect();
            let (x, y) = self.batch(&li, &pi)?;
            let p: Vec<f32> = net.forward(&x)?.flatten_all()?.to_vec1()?;
            let y: Vec<f32> = y.flatten_all()?.to_vec1()?;
            for (k, (a, b)) in p.iter().zip(&y).enumerate() {
                pred[k % c] += *a as f64;
                truth[k % c] += *b as f64;
            }
        }
        Ok(pred
            .iter()
            .zip(&truth)
            .map(|(p, t)| p / t.max(1e-30))
            .collect())
    }
}

/// Trains the head `spec` from `init` (the joint stage's head, or seeded He
/// weights when None) on random pairs of `data`, `o.batch` per step, with
/// `loss` and the learning rate of [`super::run::lr_at`] (`lr_decay`:
/// the annealed fraction of the steps), validating on every pair of `val`
/// (always by the per-channel relative error, so that runs compare); checkpoint
/// `o.out/NAME-checkpoint.safetensors`.
#[allow(clippy::too_many_arguments)]
pub fn train_head(
    name: &str,
    spec: &MlpSpec,
    init: &MlpWeights,
    data: &mut LatentData,
    val: &mut LatentData,
    o: &TrainOptions,
    loss_fn: HeadLoss,
    lr_decay: f64,
    mut tail: Option<PixelTail>,
    mut on_step: impl FnMut(&LogPoint),
) -> Result<(TrainMlp, Vec<LogPoint>, usize)> {
    let dev = Device::Cpu;
    let err = |e: nbf::Error| candle_core::Error::Msg(e.to_string());
    let mut net = DenseTrainer::from_weights(spec, init, o.lr).map_err(err)?;
    std::fs::create_dir_all(&o.out)?;
    let ckpt = o.out.join(format!("{name}-checkpoint.safetensors"));
    let tail_ckpt = o.out.join(format!("{name}-encoder-tail.safetensors"));
    let mut rng = resume_head(&mut net, tail.as_mut(), (&ckpt, &tail_ckpt), o.seed)?;
    let dense_loss = match loss_fn {
        HeadLoss::Relative => DenseLoss::Relative,
        HeadLoss::Shared => DenseLoss::SharedRelative,
    };
    let as_candle = |net: &DenseTrainer| TrainMlp::from_weights(spec, &net.export(), &dev);
    let rows = HeadRows::of(data)?;
    let (lw, width) = (rows.lw, rows.width);
    let mut x = vec![0f32; o.batch * width];
    let mut log = Vec::new();
    // With a tail, each drawn pixel serves TAIL_ROWS_PER_PIXEL rows (each
    // with its own light): the tail's cost is per distinct pixel. Row k
    // reads pixel k mod `distinct`. Without one every row draws its own,
    // the stream of a head alone.
    let distinct = match tail {
        Some(_) => o.batch.div_ceil(TAIL_ROWS_PER_PIXEL),
        None => o.batch,
    };
    let pw = width - lw;
    let (mut d_first, mut d_rest) = (Vec::new(), Vec::new());
    let mut d_pix = vec![0f32; distinct * pw];
    while net.step < o.steps {
        let li: Vec<u32> = (0..o.batch)
            .map(|_| rng.below(data.n_lights) as u32)
            .collect();
        let drawn: Vec<u32> = (0..distinct)
            .map(|_| rng.below(data.n_pixels) as u32)
            .collect();
        let pi: Vec<u32> = (0..o.batch).map(|k| drawn[k % distinct]).collect();
        let z = match tail.as_mut() {
            Some(t) => Some(
                t.train
                    .forward(drawn.iter().map(|&p| p as usize))
                    .map_err(err)?,
            ),
            None => None,
        };
        rows.fill(&mut x, (&li, &pi), z.map(|z| (z, distinct)));
        let pairs: Vec<u32> = li
            .iter()
            .zip(&pi)
            .map(|(&l, &p)| l * data.n_pixels as u32 + p)
            .collect();
        let rt = Tensor::from_vec(pairs, o.batch, &dev)?;
        let y: Vec<f32> = data
            .targets
            .index_select(&rt, 0)?
            .flatten_all()?
            .to_vec1()?;
        net.lr = super::run::lr_at(o.lr, net.step, o.steps, lr_decay);
        let loss = match tail.as_mut() {
            None => net
                .train_step(DenseInput::Rows(&x), &y, dense_loss)
                .map_err(err)?,
            Some(t) => {
                let g = TailGrads {
                    d_first: &mut d_first,
                    d_rest: &mut d_rest,
                    d_pix: &mut d_pix,
                    distinct,
                    lw,
                    width,
                };
                step_with_tail(&mut net, t, (&x, &y), dense_loss, g).map_err(err)?
            }
        };
        let mut p = LogPoint {
            step: net.step,
            loss,
            l_ed: f32::NAN,
            l_dpi: loss,
            val_dpi: f32::NAN,
            val_tpi: f32::NAN,
        };
        if net.step % o.every == 0 || net.step == o.steps {
            if let Some(t) = tail.as_mut() {
                t.val.restart(&t.train.weights(), 0.0).map_err(err)?;
                val.set_pixel_latents(&t.val.all_latents().map_err(err)?)?;
                t.train.save(&tail_ckpt)?;
            }
            p.val_dpi = val.error(&as_candle(&net)?)?;
            net.save(&ckpt, rng.state(), &[])?;
        }
        on_step(&p);
        log.push(p);
    }
    let steps = net.step;
    if let Some(t) = tail.as_mut() {
        // The training pixels' latents as trained (the channel gains read them).
        let z = t.train.all_latents().map_err(err)?;
        data.set_pixel_latents(&z)?;
        t.val.restart(&t.train.weights(), 0.0).map_err(err)?;
        val.set_pixel_latents(&t.val.all_latents().map_err(err)?)?;
    }
    Ok((as_candle(&net)?, log, steps))
}

/// Picks up a head stage's checkpoint (and its encoder tail's) where there
/// is one: the RNG to go on with. The head and the tail resume together or
/// not at all: a kill between their two renames leaves the steps unequal.
fn resume_head(
    net: &mut DenseTrainer,
    tail: Option<&mut PixelTail>,
    (ckpt, tail_ckpt): (&Path, &Path),
    seed: u64,
) -> Result<Rng> {
    if !ckpt.exists() {
        return Ok(Rng::new(seed));
    }
    let rng = Rng::from_state(net.load(ckpt)?.0);
    if let Some(t) = tail {
        if !tail_ckpt.exists() {
            candle_core::bail!(
                "{} has no encoder tail beside it ({}): remove it to start over",
                ckpt.display(),
                tail_ckpt.display()
            );
        }
        t.train.load(tail_ckpt)?;
        if t.train.tail.step != net.step {
            candle_core::bail!(
                "{} is at step {}, its encoder tail {} at {}: remove both to start over",
                ckpt.display(),
                net.step,
                tail_ckpt.display(),
                t.train.tail.step
            );
        }
    }
    Ok(rng)
}

/// Plain rows for a head step: the latents of every light and pixel kind,
/// gathered per batch into buffers kept between steps.
struct HeadRows {
    lights: Vec<f32>,
    kinds: Vec<Vec<f32>>,
    /// Width of a light's row.
    lw: usize,
    /// Width of each pixel kind's latent.
    kw: Vec<usize>,
    /// Width of a whole input row.
    width: usize,
}

impl HeadRows {
    fn of(data: &LatentData) -> Result<HeadRows> {
        let lights: Vec<f32> = data.lights.flatten_all()?.to_vec1()?;
        let kinds: Vec<Vec<f32>> = data
            .pixels
            .iter()
            .map(|t| t.flatten_all()?.to_vec1())
            .collect::<Result<_>>()?;
        let lw = data.lights.dim(1)?;
        let kw: Vec<usize> = data
            .pixels
            .iter()
            .map(|t| t.dim(1))
            .collect::<Result<_>>()?;
        let width = lw + kw.iter().sum::<usize>();
        Ok(HeadRows {
            lights,
            kinds,
            lw,
            kw,
            width,
        })
    }

    /// Row k of `x`: light `li[k]`'s row, then pixel `pi[k]`'s latents, or,
    /// with the tail's latents `z` of `distinct` drawn pixels, row k mod
    /// `distinct` of them.
    fn fill(&self, x: &mut [f32], (li, pi): (&[u32], &[u32]), z: Option<(&[f32], usize)>) {
        let (lw, width) = (self.lw, self.width);
        let pw = width - lw;
        for (k, (&l, &p)) in li.iter().zip(pi).enumerate() {
            let row = &mut x[k * width..][..width];
            row[..lw].copy_from_slice(&self.lights[l as usize * lw..][..lw]);
            if let Some((z, distinct)) = z {
                row[lw..].copy_from_slice(&z[(k % distinct) * pw..][..pw]);
                continue;
            }
            let mut at = lw;
            for (v, &w) in self.kinds.iter().zip(&self.kw) {
                row[at..at + w].copy_from_slice(&v[p as usize * w..][..w]);
                at += w;
            }
        }
    }
}

/// The buffers of a step that trains the encoder tail beside the head.
struct TailGrads<'a> {
    d_first: &'a mut Vec<f32>,
    d_rest: &'a mut Vec<f32>,
    d_pix: &'a mut [f32],
    /// Distinct pixels of the batch.
    distinct: usize,
    /// Width of a light's row (the pixel columns follow it).
    lw: usize,
    /// Width of a whole input row.
    width: usize,
}

/// One step of the head and the tail on the rows `x` with targets `y`: the
/// pixel columns' gradient back into the tail (each distinct pixel's, the
/// sum over its rows), at the head's learning rate times the tail's scale.
fn step_with_tail(
    net: &mut DenseTrainer,
    t: &mut PixelTail,
    (x, y): (&[f32], &[f32]),
    loss: DenseLoss,
    g: TailGrads,
) -> nbf::Result<f32> {
    let xs = DenseInput::Rows(x);
    net.forward(xs)?;
    let value = net.backward(xs, y, loss)?;
    net.input_gradient(xs, g.d_first, g.d_rest)?;
    let (width, pw) = (g.width, g.width - g.lw);
    g.d_pix.fill(0.0);
    for (k, r) in g.d_rest.chunks_exact(width).enumerate() {
        let d = &mut g.d_pix[(k % g.distinct) * pw..][..pw];
        for (a, b) in d.iter_mut().zip(&r[g.lw..]) {
            *a += b;
        }
    }
    t.train.tail.lr = net.lr * t.lr_scale;
    t.train.backward_update(g.d_pix)?;
    net.update();
    Ok(value)
}

/// Batch rows per distinct pixel in a step that trains the encoder tail.
pub const TAIL_ROWS_PER_PIXEL: usize = 4;

/// The pixels' encoder tail trained beside a head ([`train_head`]): on the
/// training pixels' features, and a copy on the validation pixels' that
/// takes the trained weights before each validation. Its learning rate is
/// the head's times `lr_scale`.
pub struct PixelTail<'a> {
    pub train: &'a mut EncoderTail,
    pub val: &'a mut EncoderTail,
    pub lr_scale: f64,
}
