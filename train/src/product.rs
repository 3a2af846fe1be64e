//! The joint stage's candle graph: the model (encoder E, decoder D and the
//! DPI or TPI head), its batches of light × pixel pairs, and its losses
//! 0.05·L_ED + L_DPI (L_ED = L1(D(E(f)), T(f)) in the μ-law domain T;
//! L_DPI = |x − y| / (|y| + 0.01), y = ∫ L·T dω by the 4π/N² quadrature of
//! the uncompressed maps).

use candle_core::{Device, Result, Tensor, Var};

use super::model::{TrainConvNet, TrainMlp, l1, relative_l1};
use super::run::Pairs;
use nbf::nn::{ConvWeights, MlpWeights, NetSpec};
use nbf::sphere::octahedral::SphericalMap;

/// Which product the head network learns: the application's (one type
/// for the renderer, the precompute and training).
pub use nbf::scene::App;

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

pub(crate) fn nhwc(maps: &[&SphericalMap], dev: &Device) -> Result<Tensor> {
    let n = maps[0].n;
    let flat: Vec<f32> = maps
        .iter()
        .flat_map(|m| m.rgb.iter().flatten().copied())
        .collect();
    Tensor::from_vec(flat, (maps.len(), n, n, 3), dev)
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
    let dpi = |a: usize, b: usize| nbf::sphere::octahedral::dpi(l[a], px[0][b]);
    let tpi = |a: usize, b: usize| nbf::sphere::octahedral::tpi(l[a], px[tv][b], px[tb][b]);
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
pub(crate) fn head_prediction(
    net: &TrainMlp,
    z: &Tensor,
    b: &Batch,
    groups: &[usize],
) -> Result<Tensor> {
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
