//! Quality on held-out data at equal storage (64 numbers per channel), the
//! table `nbf eval` prints: reconstruction DSSIM of the representation
//! network D(E(f)) against SH (degree 7), Haar (scaling + 31) and SG (16
//! lobes) on held-out lights, and the DPI relative error of the DPI network
//! against the SH and Haar double products on held-out light/transport pairs.

use candle_core::{Device, Result, Tensor};

use super::model::{TrainConvNet, TrainMlp};
use super::product::ProductModel;
use nbf::basis::{Basis, HaarBasis, SgBasis, ShBasis};
use nbf::metrics::{self, Image};
use nbf::sphere::octahedral::{SphericalMap, dpi, tpi};

fn image(m: &SphericalMap) -> Image {
    Image {
        width: m.n,
        height: m.n,
        rgb: m.rgb.clone(),
    }
}

/// DSSIM of `approx` against `gt` after the fixed tonemap (mean luminance to 0.18).
pub fn map_dssim(gt: &SphericalMap, approx: &SphericalMap) -> f64 {
    let g = image(gt);
    let e = nbf::render::output::auto_exposure(&g);
    metrics::dssim(
        &metrics::tonemap(&image(approx), e),
        &metrics::tonemap(&g, e),
    )
    .unwrap_or(f64::NAN)
}

/// D(E(f)) back in linear units.
pub fn reconstruct(m: &ProductModel, maps: &[SphericalMap]) -> Result<Vec<SphericalMap>> {
    decode(m, &latents(m, maps)?)
}

/// The DPI network's predictions for pairs (`lights[k]`, `transports[k]`),
/// the transports through `pixels` where the head has a pixels' encoder
/// (None: the model's encoder).
pub fn neural_dpi(
    m: &ProductModel,
    pixels: Option<&TrainConvNet>,
    lights: &[SphericalMap],
    transports: &[SphericalMap],
) -> Result<Vec<[f64; 3]>> {
    let n = m.spec.encoder.map_size;
    let dev = Device::Cpu;
    let mut out = Vec::new();
    let tensor = |maps: &[SphericalMap]| {
        let flat: Vec<f32> = maps
            .iter()
            .flat_map(|x| x.rgb.iter().flatten().copied())
            .collect();
        Tensor::from_vec(flat, (maps.len(), n, n, 3), &dev)
    };
    for (l, t) in lights.chunks(8).zip(transports.chunks(8)) {
        let zl = m.encoder.encode(&tensor(l)?)?;
        let zt = pixels.unwrap_or(&m.encoder).encode(&tensor(t)?)?;
        let zl = super::latent::with_light_features(&zl, l, &m.net.spec)?;
        let zz = Tensor::cat(&[&zl, &zt], 1)?;
        let p: Vec<f32> = m.net.forward(&zz)?.flatten_all()?.to_vec1()?;
        out.extend(
            p.chunks_exact(3)
                .map(|c| [c[0] as f64, c[1] as f64, c[2] as f64]),
        );
    }
    Ok(out)
}

fn rel(pred: &[f64; 3], gt: &[f64; 3]) -> f64 {
    (0..3)
        .map(|c| (pred[c] - gt[c]).abs() / (gt[c].abs() + 0.01))
        .sum::<f64>()
        / 3.0
}

/// The evaluation of the DPI model alone on lights and transport maps (the
/// reconstruction and DPI sections of [`evaluate`]).
pub fn table(
    m: &ProductModel,
    lights: &[SphericalMap],
    transports: &[SphericalMap],
    sg_maps: usize,
) -> Result<String> {
    evaluate(
        m,
        Heads::default(),
        &HeldOut {
            lights,
            transport: transports,
            visibility: &[],
            brdf: &[],
            view: None,
        },
        &EvalOptions {
            sg_maps,
            ..Default::default()
        },
    )
}

/// The trained heads besides the DPI one (either may be missing: its
/// section is left out).
#[derive(Clone, Copy, Default)]
pub struct Heads<'a> {
    pub tpi: Option<&'a TrainMlp>,
    pub rotation: Option<&'a TrainMlp>,
    /// The per-pixel maps' own encoder (None: the model's).
    pub pixel_encoder: Option<&'a TrainConvNet>,
}

/// The shaded view of a held-out scene under held-out lights, each frame
/// made and scored by [`nbf::render::compare::compare_light`], the code
/// of `nbf compare`: the neural frame from the precompute's fp16 latents
/// through the device kernels, the bases from the traced view, the ground
/// truth by quadrature of the traced maps.
pub struct ViewComparison {
    pub width: u32,
    pub height: u32,
    pub pixels: usize,
    /// Per light.
    pub lights: Vec<nbf::render::compare::LightComparison>,
    /// Per light, the share of its energy in its brightest 1 % of texels
    /// ([`bright_share`]): how far it is from what SH holds.
    pub bright_share: Vec<f64>,
}

/// The share of `m`'s energy (the channels' sum, texels of equal solid
/// angle) in its brightest `fraction` of texels: 0.01 for a uniform light,
/// near 1 for one whose energy is a small sun.
pub fn bright_share(m: &SphericalMap, fraction: f64) -> f64 {
    let mut e: Vec<f64> = m
        .rgb
        .iter()
        .map(|v| v.iter().map(|&x| x.max(0.0) as f64).sum())
        .collect();
    let total: f64 = e.iter().sum();
    e.sort_by(|a, b| b.total_cmp(a));
    let k = ((e.len() as f64 * fraction).ceil() as usize).clamp(1, e.len().max(1));
    if total > 0.0 {
        e[..k].iter().sum::<f64>() / total
    } else {
        0.0
    }
}

/// Held-out data (`nbf dataset --validation`): lights, and per pixel its
/// transport, visibility and BRDF slice (aligned; visibility/BRDF may be empty).
pub struct HeldOut<'a> {
    pub lights: &'a [SphericalMap],
    pub transport: &'a [SphericalMap],
    pub visibility: &'a [SphericalMap],
    pub brdf: &'a [SphericalMap],
    pub view: Option<&'a ViewComparison>,
}

/// How much of the held-out data each (slow) method runs on.
#[derive(Clone, Copy, Debug)]
pub struct EvalOptions {
    /// Maps the SG fit (300 Adam steps per map and channel) runs on.
    pub sg_maps: usize,
    /// Lights paired with every pixel for DPI; lights for TPI.
    pub dpi_lights: usize,
    pub tpi_lights: usize,
    /// Triples the SH Gaunt TPI (O(64³) per triple) runs on.
    pub sh_tpi: usize,
    /// Lights the shaded view is rendered under.
    pub view_lights: usize,
    /// Lights rotated for the rotation section.
    pub rotations: usize,
}

impl Default for EvalOptions {
    fn default() -> Self {
        EvalOptions {
            sg_maps: 8,
            dpi_lights: 64,
            tpi_lights: 16,
            sh_tpi: 256,
            view_lights: 16,
            rotations: 16,
        }
    }
}

/// E(maps) as (maps, latent).
fn latents(m: &ProductModel, maps: &[SphericalMap]) -> Result<Tensor> {
    super::latent::encode_all(&m.encoder, maps, &Device::Cpu)
}

/// The per-pixel maps' latents: through `own` where the heads have a
/// pixels' encoder, else the model's.
fn pixel_latents(
    m: &ProductModel,
    own: Option<&TrainConvNet>,
    maps: &[SphericalMap],
) -> Result<Tensor> {
    super::latent::encode_all(own.unwrap_or(&m.encoder), maps, &Device::Cpu)
}

/// The head's predictions on rows of concatenated latents, chunked.
fn predict(net: &TrainMlp, x: &Tensor) -> Result<Vec<[f64; 3]>> {
    let mut out = Vec::new();
    let rows = x.dim(0)?;
    for s in (0..rows).step_by(4096) {
        let p: Vec<f32> = net
            .forward(&x.narrow(0, s, (rows - s).min(4096))?)?
            .flatten_all()?
            .to_vec1()?;
        out.extend(
            p.chunks_exact(3)
                .map(|c| [c[0] as f64, c[1] as f64, c[2] as f64]),
        );
    }
    Ok(out)
}

/// Rows (light a, pixel b) for every a < na, b < nb (a-major).
fn pair_rows(zl: &Tensor, zp: &[&Tensor], na: usize, nb: usize) -> Result<Tensor> {
    let dev = zl.device();
    let a: Vec<u32> = (0..na as u32)
        .flat_map(|a| std::iter::repeat_n(a, nb))
        .collect();
    let b: Vec<u32> = (0..na).flat_map(|_| 0..nb as u32).collect();
    let (at, bt) = (
        Tensor::from_vec(a, na * nb, dev)?,
        Tensor::from_vec(b, na * nb, dev)?,
    );
    let mut x = vec![zl.index_select(&at, 0)?];
    for z in zp {
        x.push(z.index_select(&bt, 0)?);
    }
    Tensor::cat(&x, 1)
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

fn median(v: &[f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    s[s.len() / 2]
}

fn row(s: &mut String, name: &str, cells: &[Option<f64>]) {
    s.push_str(&format!("| {name} |"));
    for c in cells {
        match c {
            Some(v) if v.is_finite() => s.push_str(&format!(" {v:.4} |")),
            _ => s.push_str(" - |"),
        }
    }
    s.push('\n');
}

/// D(z) back in linear units (the decoder works in the μ-law domain).
pub fn decode(m: &ProductModel, z: &Tensor) -> Result<Vec<SphericalMap>> {
    let n = m.spec.encoder.map_size;
    let mu = m.spec.encoder.layers[0].mu_law.unwrap_or(16.0);
    let mut out = Vec::new();
    let rows = z.dim(0)?;
    for s in (0..rows).step_by(8) {
        let y: Vec<f32> = m
            .decoder
            .decode(&z.narrow(0, s, (rows - s).min(8))?)?
            .flatten_all()?
            .to_vec1()?;
        for c in y.chunks_exact(n * n * 3) {
            out.push(SphericalMap {
                n,
                rgb: c
                    .chunks_exact(3)
                    .map(|t| {
                        [t[0], t[1], t[2]]
                            .map(|v| (((1.0 + mu).powf(v.max(0.0)) - 1.0) / mu).max(0.0))
                    })
                    .collect(),
            });
        }
    }
    Ok(out)
}

/// The radius of [`sun_lights`]' suns, in degrees.
pub const SUN_RADIUS_DEG: f32 = 2.5;
/// The range of the share of the light that [`sun_lights`]' suns carry.
pub const SUN_SHARE: (f32, f32) = (0.3, 0.8);
/// How many maps the evaluation's sun table uses.
pub const SUN_MAPS: usize = 32;

/// A light of [`sun_lights`]: the map (mean 1), its sky alone at the same
/// scale, and the sun's direction.
pub struct SunLight {
    pub map: SphericalMap,
    pub sky: SphericalMap,
    pub dir: glam::Vec3,
}

impl SunLight {
    /// The share of the sun's energy that `approx` puts within `cap_deg`
    /// of the sun's centre, beyond what the sky alone has there:
    /// (∫cap approx − ∫cap sky) / (∫ map − ∫ sky). 1 keeps the sun's
    /// energy where it is; a representation that spreads or drops it
    /// scores lower (a spread one can still keep the map's total).
    pub fn kept(&self, approx: &SphericalMap, cap_deg: f32) -> f64 {
        let cos = cap_deg.to_radians().cos();
        let in_cap = |m: &SphericalMap| -> f64 {
            let mut s = 0f64;
            for iy in 0..m.n {
                for ix in 0..m.n {
                    if glam::Vec3::from(m.texel_direction(ix, iy)).dot(self.dir) >= cos {
                        s += m.rgb[iy * m.n + ix].iter().map(|&v| v as f64).sum::<f64>();
                    }
                }
            }
            s
        };
        let total = |m: &SphericalMap| -> f64 { m.rgb.iter().flatten().map(|&v| v as f64).sum() };
        let sun = total(&self.map) - total(&self.sky);
        (in_cap(approx) - in_cap(&self.sky)) / sun
    }
}

/// Seeded lights with a small sun: a grey sky gradient about a random up
/// (from 0.02 below the horizon to 1 at the zenith), a [`SUN_RADIUS_DEG`]
/// disc 10°–80° above that horizon carrying a share in [`SUN_SHARE`] of the
/// light, scaled to mean 1. The latent has an 8×8 grid per channel, each
/// cell about 30° across, so whether such a sun survives is a question of
/// what the representation's losses charge for, not of its resolution.
pub fn sun_lights(n: usize, count: usize, seed: u64) -> Vec<SunLight> {
    use super::data::Rng;
    use glam::Vec3;
    let mut rng = Rng::new(seed);
    (0..count)
        .map(|_| {
            let up = rng.direction();
            let mut sky = SphericalMap::from_fn(n, 1, |d| {
                let h = Vec3::from(d).dot(up);
                [0.02 + 0.98 * h.max(0.0); 3]
            });
            let az = rng.range(0.0, std::f32::consts::TAU);
            let el = rng.range(10.0, 80.0).to_radians();
            let dir = nbf::sphere::sky::direction_above(up, az, el);
            let share = rng.range(SUN_SHARE.0, SUN_SHARE.1);
            let sky_energy: f64 = sky.integral()[0];
            let r = SUN_RADIUS_DEG.to_radians();
            let sun_energy = sky_energy as f32 * share / (1.0 - share);
            let l = sun_energy / (std::f32::consts::TAU * (1.0 - r.cos()));
            let mut map = sky.clone();
            nbf::sphere::sky::add_disc(&mut map, dir, r, [l; 3]);
            let k = nbf::nn::LightNorm::Mean.normalize(&mut map)[0];
            if k > 0.0 {
                let inv = (1.0 / k) as f32;
                sky.rgb.iter_mut().flatten().for_each(|v| *v *= inv);
            }
            SunLight { map, sky, dir }
        })
        .collect()
}

/// A row without a head: the decoded maps' integral. The decoder reads the
/// shared encoder's latents; where the heads read a pixels' encoder's
/// instead, the label says so.
fn no_head_label(what: &str, heads: Heads) -> String {
    match heads.pixel_encoder {
        None => format!("(no head) {what}"),
        Some(_) => {
            format!("(no head) {what}; E the shared encoder, not the heads' pixels' encoder")
        }
    }
}

/// A table's name for a neural head: which light inputs it reads.
fn neural_label(app: &str, pixel: &str, spec: &nbf::nn::MlpSpec) -> String {
    let light = match spec.light_sh {
        0 => "z_l".to_string(),
        l => format!("z_l + SH 1–{l}"),
    };
    format!("neural {app}({light}, {pixel}) (ours)")
}

/// The evaluation (markdown): reconstruction DSSIM; DPI relative error on
/// every pair of the first `dpi_lights` lights with every transport map, and
/// DSSIM of shaded views; TPI relative error; rotation DSSIM. All at equal
/// storage: 64 numbers per channel (SH degree 7 = 64, Haar scaling + 31
/// details with their indices = 63, SG 16 lobes × 4 = 64, ours 3×8×8 = 192
/// for 3 channels).
pub fn evaluate(m: &ProductModel, heads: Heads, d: &HeldOut, o: &EvalOptions) -> Result<String> {
    let b = Bases::equal_storage();
    let l = LightReps::new(m, &b, d, o)?;
    let mut s = String::new();
    reconstruction_table(&mut s, &b, d, &l);
    sun_table(&mut s, m, &b)?;
    let e = Evaluation {
        m,
        heads,
        b: &b,
        d,
        o,
        l: &l,
    };
    dpi_pairs_table(&mut s, &e)?;
    shaded_view_table(&mut s, d);
    tpi_table(&mut s, &e)?;
    rotation_table(&mut s, &e)?;
    Ok(s)
}

/// What the tables of one evaluation read: the model, its heads, the bases,
/// the held-out data, the options and the lights' representations.
#[derive(Clone, Copy)]
struct Evaluation<'a> {
    m: &'a ProductModel,
    heads: Heads<'a>,
    b: &'a Bases,
    d: &'a HeldOut<'a>,
    o: &'a EvalOptions,
    l: &'a LightReps,
}

/// The classical bases at equal storage (64 numbers per channel).
struct Bases {
    sh: ShBasis,
    haar: HaarBasis,
    sg: SgBasis,
}

impl Bases {
    fn equal_storage() -> Bases {
        Bases {
            sh: ShBasis::new(7),
            haar: HaarBasis { k: 31 },
            sg: SgBasis {
                lobes: 16,
                steps: 300,
            },
        }
    }
}

/// The held-out lights in every representation: their latents and
/// decoded maps, and their SH, Haar and SG coefficients (SG on the first
/// `o.sg_maps`).
struct LightReps {
    zl: Tensor,
    rec: Vec<SphericalMap>,
    sh_l: Vec<<ShBasis as Basis>::Coeffs>,
    haar_l: Vec<<HaarBasis as Basis>::Coeffs>,
    sg_l: Vec<<SgBasis as Basis>::Coeffs>,
}

impl LightReps {
    fn new(m: &ProductModel, b: &Bases, d: &HeldOut, o: &EvalOptions) -> Result<LightReps> {
        let (sh, haar, sg) = (&b.sh, &b.haar, &b.sg);
        let zl = latents(m, d.lights)?;
        let rec = decode(m, &zl)?;
        Ok(LightReps {
            sh_l: d.lights.iter().map(|g| sh.project(g)).collect(),
            haar_l: d.lights.iter().map(|g| haar.project(g)).collect(),
            sg_l: d
                .lights
                .iter()
                .take(o.sg_maps)
                .map(|g| sg.project(g))
                .collect(),
            zl,
            rec,
        })
    }
}

/// Reconstruction of the held-out lights: DSSIM of each method's map.
fn reconstruction_table(s: &mut String, b: &Bases, d: &HeldOut, l: &LightReps) {
    let (sh, haar, sg) = (&b.sh, &b.haar, &b.sg);
    let LightReps {
        rec,
        sh_l,
        haar_l,
        sg_l,
        ..
    } = l;
    let d_neural: Vec<f64> = d
        .lights
        .iter()
        .zip(rec)
        .map(|(g, r)| map_dssim(g, r))
        .collect();
    let d_sh: Vec<f64> = d
        .lights
        .iter()
        .zip(sh_l)
        .map(|(g, c)| map_dssim(g, &sh.reconstruct(c, g.n)))
        .collect();
    let d_haar: Vec<f64> = d
        .lights
        .iter()
        .zip(haar_l)
        .map(|(g, c)| map_dssim(g, &haar.reconstruct(c, g.n)))
        .collect();
    let d_sg: Vec<f64> = d
        .lights
        .iter()
        .zip(sg_l)
        .map(|(g, c)| map_dssim(g, &sg.reconstruct(c, g.n)))
        .collect();
    s.push_str(&format!(
        "## Reconstruction of held-out lights ({} maps; SG on the first {})\n\n| method (64 numbers/channel) | DSSIM mean | DSSIM median |\n|---|---|---|\n",
        d.lights.len(),
        d_sg.len()
    ));
    for (name, v) in [
        ("neural D(E(f)) (ours)", &d_neural),
        ("SH, degree 7", &d_sh),
        ("Haar, scaling + 31", &d_haar),
        ("SG, 16 lobes", &d_sg),
    ] {
        row(s, name, &[Some(mean(v)), Some(median(v))]);
    }
}

/// Small suns through the representation: the share of the sun's energy
/// each method keeps near it.
fn sun_table(s: &mut String, m: &ProductModel, b: &Bases) -> Result<()> {
    let (sh, haar) = (&b.sh, &b.haar);
    let suns = sun_lights(m.spec.encoder.map_size, SUN_MAPS, 7);
    let full: Vec<SphericalMap> = suns.iter().map(|s| s.map.clone()).collect();
    let dec = decode(m, &latents(m, &full)?)?;
    let kept = |approx: &dyn Fn(usize) -> SphericalMap, cap: f32| -> Vec<f64> {
        suns.iter()
            .enumerate()
            .map(|(i, s)| s.kept(&approx(i), cap))
            .collect()
    };
    s.push_str(&format!(
        "\n## A {SUN_RADIUS_DEG}° sun through the representation ({SUN_MAPS} maps: grey sky gradient + a sun of {:.0}–{:.0} % of the light)\n\nshare of the sun's energy within 10° / 20° of it: (∫cap approximation − ∫cap sky) / ∫sun\n\n| method (64 numbers/channel) | 10° mean | 10° min | 20° mean | 20° min |\n|---|---|---|---|---|\n",
        100.0 * SUN_SHARE.0,
        100.0 * SUN_SHARE.1
    ));
    let min = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
    let sh_of = |i: usize| sh.reconstruct(&sh.project(&suns[i].map), suns[i].map.n);
    let haar_of = |i: usize| haar.reconstruct(&haar.project(&suns[i].map), suns[i].map.n);
    for (name, f) in [
        (
            "neural D(E(f)) (ours)",
            &(|i: usize| dec[i].clone()) as &dyn Fn(usize) -> SphericalMap,
        ),
        ("SH, degree 7", &sh_of),
        ("Haar, scaling + 31", &haar_of),
    ] {
        let (a, b) = (kept(f, 10.0), kept(f, 20.0));
        row(
            s,
            name,
            &[Some(mean(&a)), Some(min(&a)), Some(mean(&b)), Some(min(&b))],
        );
    }

    Ok(())
}

/// DPI on every pair of the first `o.dpi_lights` lights with every
/// transport map: relative error per method, per channel and its bias.
fn dpi_pairs_table(s: &mut String, e: &Evaluation) -> Result<()> {
    let Evaluation {
        m,
        heads,
        b,
        d,
        o,
        l,
    } = *e;
    let (sh, haar, sg) = (&b.sh, &b.haar, &b.sg);
    let LightReps {
        zl,
        rec,
        sh_l,
        haar_l,
        sg_l,
    } = l;
    let dpi_label = neural_label("DPI", "z_t", &m.net.spec);
    let na = o.dpi_lights.min(d.lights.len());
    let nb = d.transport.len();
    if na > 0 && nb > 0 {
        let zt = pixel_latents(m, heads.pixel_encoder, d.transport)?;
        let zr = super::latent::with_light_features(zl, d.lights, &m.net.spec)?;
        let pred = predict(&m.net, &pair_rows(&zr, &[&zt], na, nb)?)?;
        let sh_t: Vec<_> = d.transport.iter().map(|g| sh.project(g)).collect();
        let haar_t: Vec<_> = d.transport.iter().map(|g| haar.project(g)).collect();
        let sg_t: Vec<_> = d
            .transport
            .iter()
            .take(o.sg_maps)
            .map(|g| sg.project(g))
            .collect();
        // What the latents keep of the product, without a head: the
        // integral of the decoded maps, and of the exact light with the
        // decoded transport (the light side is exact at run time). Where
        // these are far below the head's error, the head loses what the
        // latents hold.
        // The decoder reads the shared encoder's latents (what it was
        // trained on), also where the heads read a pixels' encoder's.
        let dec_t = match heads.pixel_encoder {
            None => decode(m, &zt)?,
            Some(_) => decode(m, &latents(m, d.transport)?)?,
        };
        let (mut ed, mut ex) = (vec![], vec![]);
        let (mut en, mut esh, mut eh, mut esg) = (vec![], vec![], vec![], vec![]);
        // Per channel: Σ relative error, Σ prediction, Σ ground truth (neural, SH).
        let mut per_channel = [[[0f64; 3]; 3]; 2];
        for a in 0..na {
            for b in 0..nb {
                let gt = dpi(&d.lights[a], &d.transport[b]);
                let shv = sh.dpi(&sh_l[a], &sh_t[b]);
                for (m, x) in [&pred[a * nb + b], &shv].into_iter().enumerate() {
                    for c in 0..3 {
                        per_channel[m][c][0] += (x[c] - gt[c]).abs() / (gt[c].abs() + 0.01);
                        per_channel[m][c][1] += x[c];
                        per_channel[m][c][2] += gt[c];
                    }
                }
                en.push(rel(&pred[a * nb + b], &gt));
                ed.push(rel(&dpi(&rec[a], &dec_t[b]), &gt));
                ex.push(rel(&dpi(&d.lights[a], &dec_t[b]), &gt));
                esh.push(rel(&shv, &gt));
                eh.push(rel(&haar.dpi(&haar_l[a], &haar_t[b]), &gt));
                if a < sg_l.len() && b < sg_t.len() {
                    esg.push(rel(&sg.dpi(&sg_l[a], &sg_t[b]), &gt));
                }
            }
        }
        s.push_str(&format!(
            "\n## DPI on held-out pairs ({na} lights x {nb} transport maps; SG on {} x {})\n\nrelative error |x - y| / (|y| + 0.01) per channel\n\n| method | mean | median |\n|---|---|---|\n",
            sg_l.len(),
            sg_t.len()
        ));
        let no_head_both = no_head_label("∫ D(E(l)) · D(E(t))", heads);
        let no_head_exact = no_head_label("∫ l · D(E(t)), the light exact", heads);
        for (name, v) in [
            (dpi_label.as_str(), &en),
            ("SH, degree 7", &esh),
            ("Haar, scaling + 31", &eh),
            ("SG, 16 lobes", &esg),
            (no_head_both.as_str(), &ed),
            (no_head_exact.as_str(), &ex),
        ] {
            row(s, name, &[Some(mean(v)), Some(median(v))]);
        }
        // Where the error sits by colour channel: a channel whose predictions
        // sum to less than its targets is one the head under-predicts.
        s.push_str(
            "\nper channel: mean relative error, and Σ prediction / Σ target (1 = no bias)\n\n| method | R | G | B | R bias | G bias | B bias |\n|---|---|---|---|---|---|---|\n",
        );
        let pairs = (na * nb) as f64;
        for (m, name) in [dpi_label.as_str(), "SH, degree 7"].iter().enumerate() {
            let pc = &per_channel[m];
            row(
                s,
                name,
                &[
                    Some(pc[0][0] / pairs),
                    Some(pc[1][0] / pairs),
                    Some(pc[2][0] / pairs),
                    Some(pc[0][1] / pc[0][2]),
                    Some(pc[1][1] / pc[1][2]),
                    Some(pc[2][1] / pc[2][2]),
                ],
            );
        }
    }

    Ok(())
}

/// The shaded views of held-out geometry: the frames of `nbf compare`.
fn shaded_view_table(s: &mut String, d: &HeldOut) {
    if let Some(v) = d.view.filter(|v| !v.lights.is_empty()) {
        s.push_str(&format!(
            "\n## DPI shaded view of held-out geometry ({}x{}, {} shaded pixels, {} held-out lights; the frames of `nbf compare`)\n\n| method | image DSSIM mean | max | relative L1 mean |\n|---|---|---|---|\n",
            v.width,
            v.height,
            v.pixels,
            v.lights.len()
        ));
        for k in 0..v.lights[0].frames.len() {
            let f = &v.lights[0].frames[k].frame;
            let name = if f.method == "neural" {
                format!("neural ({}, ours)", f.config)
            } else {
                format!("{} ({})", f.method, f.config)
            };
            let at = |g: &dyn Fn(&nbf::render::compare::Scores) -> f64| -> Vec<f64> {
                v.lights.iter().map(|l| g(&l.frames[k].scores)).collect()
            };
            let dssim = at(&|x| x.dssim);
            row(
                s,
                &name,
                &[
                    Some(mean(&dssim)),
                    Some(dssim.iter().copied().fold(f64::NAN, f64::max)),
                    Some(mean(&at(&|x| x.rel_l1))),
                ],
            );
        }
        s.push_str("\nper light: image DSSIM, and the share of the light's energy in its brightest 1 % of texels\n\n| light | brightest 1 % | ");
        let names: Vec<&str> = v.lights[0].frames.iter().map(|f| f.frame.method).collect();
        s.push_str(&names.join(" | "));
        s.push_str(" |\n|---|---|");
        s.push_str(&"---|".repeat(names.len()));
        s.push('\n');
        for (i, l) in v.lights.iter().enumerate() {
            let mut cells = vec![v.bright_share.get(i).copied()];
            cells.extend(l.frames.iter().map(|f| Some(f.scores.dssim)));
            row(s, &i.to_string(), &cells);
        }
    }
}

/// TPI on triples of a light and a pixel's visibility and BRDF slice.
fn tpi_table(s: &mut String, e: &Evaluation) -> Result<()> {
    let Evaluation {
        m,
        heads,
        b,
        d,
        o,
        l,
    } = *e;
    let (sh, haar, sg) = (&b.sh, &b.haar, &b.sg);
    let LightReps {
        zl,
        sh_l,
        haar_l,
        sg_l,
        ..
    } = l;
    let nb = d.visibility.len().min(d.brdf.len());
    let na = o.tpi_lights.min(d.lights.len());
    if let (Some(tpi_net), true) = (heads.tpi, na > 0 && nb > 0) {
        let zv = pixel_latents(m, heads.pixel_encoder, &d.visibility[..nb])?;
        let zb = pixel_latents(m, heads.pixel_encoder, &d.brdf[..nb])?;
        let tpi_label = neural_label("TPI", "z_v, z_b", &tpi_net.spec);
        let zr = super::latent::with_light_features(zl, d.lights, &tpi_net.spec)?;
        let pred = predict(tpi_net, &pair_rows(&zr, &[&zv, &zb], na, nb)?)?;
        let sh_v: Vec<_> = d.visibility[..nb].iter().map(|g| sh.project(g)).collect();
        let sh_b: Vec<_> = d.brdf[..nb].iter().map(|g| sh.project(g)).collect();
        let haar_v: Vec<_> = d.visibility[..nb].iter().map(|g| haar.project(g)).collect();
        let haar_b: Vec<_> = d.brdf[..nb].iter().map(|g| haar.project(g)).collect();
        let sgn = o.sg_maps.min(nb).min(sg_l.len());
        let sg_v: Vec<_> = d.visibility[..sgn].iter().map(|g| sg.project(g)).collect();
        let sg_b: Vec<_> = d.brdf[..sgn].iter().map(|g| sg.project(g)).collect();
        // As for DPI: the exact light against the decoded visibility and BRDF.
        let (dec_v, dec_b) = match heads.pixel_encoder {
            None => (decode(m, &zv)?, decode(m, &zb)?),
            Some(_) => (
                decode(m, &latents(m, &d.visibility[..nb])?)?,
                decode(m, &latents(m, &d.brdf[..nb])?)?,
            ),
        };
        let mut ex = vec![];
        let (mut en, mut esh, mut eh, mut esg) = (vec![], vec![], vec![], vec![]);
        for a in 0..na {
            for b in 0..nb {
                let gt = tpi(&d.lights[a], &d.visibility[b], &d.brdf[b]);
                en.push(rel(&pred[a * nb + b], &gt));
                ex.push(rel(&tpi(&d.lights[a], &dec_v[b], &dec_b[b]), &gt));
                eh.push(rel(&haar.tpi(&haar_l[a], &haar_v[b], &haar_b[b]), &gt));
                if a * nb + b < o.sh_tpi {
                    esh.push(rel(&sh.tpi(&sh_l[a], &sh_v[b], &sh_b[b]), &gt));
                }
                if a < sgn && b < sgn {
                    esg.push(rel(&sg.tpi(&sg_l[a], &sg_v[b], &sg_b[b]), &gt));
                }
            }
        }
        s.push_str(&format!(
            "\n## TPI on held-out triples ({na} lights x {nb} visibility/BRDF pairs; SH on the first {}, SG on {sgn} x {sgn})\n\n| method | mean | median |\n|---|---|---|\n",
            esh.len()
        ));
        let no_head_exact = no_head_label("∫ l · D(E(v)) · D(E(b)), the light exact", heads);
        for (name, v) in [
            (tpi_label.as_str(), &en),
            ("SH, degree 7 (Gaunt)", &esh),
            ("Haar, scaling + 31", &eh),
            ("SG, 16 lobes", &esg),
            (no_head_exact.as_str(), &ex),
        ] {
            row(s, name, &[Some(mean(v)), Some(median(v))]);
        }
    }

    Ok(())
}

/// Rotation of held-out lights: D(R(z, α)) and D(E(rotate(f, α))) against
/// rotate(f, α), beside the bases' rotations.
fn rotation_table(s: &mut String, e: &Evaluation) -> Result<()> {
    let Evaluation {
        m,
        heads,
        b,
        d,
        o,
        l,
    } = *e;
    let (sh, haar, sg) = (&b.sh, &b.haar, &b.sg);
    let LightReps {
        zl,
        sh_l,
        haar_l,
        sg_l,
        ..
    } = l;
    let nr = o.rotations.min(d.lights.len());
    if let (Some(rot), true) = (heads.rotation, nr > 0) {
        let mut rng = super::data::Rng::new(0xA0_7A7E);
        let rots: Vec<_> = (0..nr).map(|_| rng.rotation()).collect();
        let gt: Vec<SphericalMap> = (0..nr)
            .map(|i| d.lights[i].rotated(&rots[i], SphericalMap::ROTATION_SAMPLES))
            .collect();
        let r6: Vec<f32> = rots.iter().flat_map(nbf::sphere::rotation::to_r6).collect();
        let x = Tensor::cat(
            &[
                &zl.narrow(0, 0, nr)?,
                &Tensor::from_vec(r6, (nr, 6), &Device::Cpu)?,
            ],
            1,
        )?;
        let by_net = decode(m, &rot.forward(&x)?)?;
        let by_reencode = decode(m, &latents(m, &gt)?)?;
        let mut rows: Vec<(&str, Vec<f64>)> = vec![
            (
                "neural D(R(E(f), α)) (ours)",
                (0..nr).map(|i| map_dssim(&gt[i], &by_net[i])).collect(),
            ),
            (
                "neural D(E(rotate(f, α))) (re-encoded)",
                (0..nr)
                    .map(|i| map_dssim(&gt[i], &by_reencode[i]))
                    .collect(),
            ),
            (
                "SH, degree 7 (exact rotation)",
                (0..nr)
                    .map(|i| {
                        map_dssim(
                            &gt[i],
                            &sh.reconstruct(&sh.rotate(&sh_l[i], &rots[i]), gt[i].n),
                        )
                    })
                    .collect(),
            ),
            (
                "Haar, scaling + 31 (re-projected)",
                (0..nr)
                    .map(|i| {
                        map_dssim(
                            &gt[i],
                            &haar.reconstruct(&haar.rotate(&haar_l[i], &rots[i]), gt[i].n),
                        )
                    })
                    .collect(),
            ),
        ];
        if !sg_l.is_empty() {
            rows.push((
                "SG, 16 lobes (exact rotation)",
                (0..nr.min(sg_l.len()))
                    .map(|i| {
                        map_dssim(
                            &gt[i],
                            &sg.reconstruct(&sg.rotate(&sg_l[i], &rots[i]), gt[i].n),
                        )
                    })
                    .collect(),
            ));
        }
        s.push_str(&format!(
            "\n## Rotation of held-out lights ({nr} maps, uniformly random rotations)\n\nDSSIM against the rotated ground truth rotate(f, α)\n\n| method | DSSIM mean | DSSIM median |\n|---|---|---|\n"
        ));
        for (name, v) in &rows {
            row(s, name, &[Some(mean(v)), Some(median(v))]);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::{SUN_SHARE, bright_share, sun_lights};
    use nbf::sphere::octahedral::SphericalMap;

    /// A uniform light has 1 % of its energy in 1 % of its texels (164 of
    /// 16,384 here: 1.0010 %), a light of one lit texel all of it, a black
    /// one none.
    #[test]
    fn bright_share_runs_from_uniform_to_one_texel() {
        let n = 128;
        let mut m = SphericalMap {
            n,
            rgb: vec![[1.0; 3]; n * n],
        };
        assert!((bright_share(&m, 0.01) - 164.0 / 16384.0).abs() < 1e-12);
        m.rgb.iter_mut().for_each(|v| *v = [0.0; 3]);
        assert_eq!(bright_share(&m, 0.01), 0.0);
        m.rgb[77] = [0.0, 5.0, 0.0];
        assert_eq!(bright_share(&m, 0.01), 1.0);
    }

    /// The measure's two ends: the light itself keeps all of its sun (the
    /// disc lies well inside a 10° cap), its sky alone none; the maps have
    /// mean 1 and their suns the share drawn.
    #[test]
    fn a_sun_light_keeps_its_own_sun_and_its_sky_none() {
        for s in sun_lights(64, 4, 3) {
            let mean = s.map.rgb.iter().flatten().map(|&v| v as f64).sum::<f64>()
                / (3 * s.map.rgb.len()) as f64;
            assert!((mean - 1.0).abs() < 1e-4, "{mean}");
            // Summed in f64 from f32 texels: rounding far below 1e-4.
            assert!((s.kept(&s.map, 10.0) - 1.0).abs() < 1e-4);
            assert!(s.kept(&s.sky, 10.0).abs() < 1e-9);
            let sky: f64 = s.sky.rgb.iter().flatten().map(|&v| v as f64).sum();
            let share = 1.0 - sky / (3 * s.map.rgb.len()) as f64;
            assert!(
                (SUN_SHARE.0 as f64 - 1e-3..=SUN_SHARE.1 as f64 + 1e-3).contains(&share),
                "{share}"
            );
        }
    }
}
