//! The classical methods of a view, at any storage: spherical harmonics of
//! degree L ((L+1)² numbers per channel), Haar wavelets (the scaling
//! coefficient + K largest details with their indices: 1 + 2K) and
//! spherical Gaussians (J lobes: 4J), for both applications (DPI: light ×
//! transport; TPI: light × visibility × BRDF slice).
//!
//! One tracing pass ([`trace_view_coefficients`]) reduces every pixel's maps
//! to what every budget needs and computes the ground truth under every
//! light, so no map is held beyond its batch: SH to the largest degree (a
//! smaller degree is a prefix), the largest-magnitude Haar details to the
//! largest count, sorted by magnitude (a smaller count is a prefix), and an
//! SG fit per lobe count. Shading then runs per method and budget, every
//! one on the device (the SH, Haar and SG double- and triple-product kernels
//! of `kernels::baselines`), timed by timestamps.

use rayon::prelude::*;

use crate::basis::{haar, sg, sh};
use crate::error::Result;
use crate::kernels::baselines::{HaarDpi, HaarTpi, SgDpi, SgTpi, ShDpi, ShTpi};
use crate::kernels::{Precision, Rows};
use crate::precompute::App;
use crate::scene::Scene;
use crate::sphere::octahedral::SphericalMap;
use crate::vk::Context;

use super::shading::{PixelValues, check_light, product, trace_view};

/// The storage budgets a tracing pass prepares (per channel).
#[derive(Clone, Debug, PartialEq)]
pub struct Budgets {
    /// SH degrees.
    pub sh_degrees: Vec<usize>,
    /// Wavelet detail counts.
    pub haar_details: Vec<usize>,
    /// SG lobe counts.
    pub sg_lobes: Vec<usize>,
}

/// SH degree, wavelet details and SG lobes at the paper's equal storage:
/// 64 numbers per channel (63 for the wavelets).
pub const SH_DEGREE: usize = 7;
/// Wavelet details at equal storage.
pub const HAAR_DETAILS: usize = 31;
/// SG lobes at equal storage.
pub const SG_LOBES: usize = 16;

impl Budgets {
    /// Every basis at every budget, SH first, then the wavelets and SG.
    pub fn bases(&self) -> Vec<Basis> {
        let sh = self.sh_degrees.iter().map(|&degree| Basis::Sh { degree });
        let haar = self
            .haar_details
            .iter()
            .map(|&details| Basis::Wavelet { details });
        let sg = self.sg_lobes.iter().map(|&lobes| Basis::Sg { lobes });
        sh.chain(haar).chain(sg).collect()
    }

    /// One budget per basis, at the neural latent's 64 numbers per channel.
    pub fn equal_storage() -> Budgets {
        Budgets {
            sh_degrees: vec![SH_DEGREE],
            haar_details: vec![HAAR_DETAILS],
            sg_lobes: vec![SG_LOBES],
        }
    }
}

/// A classical basis at one storage budget, and how it shades a view: what
/// every command that runs the bases (`render`, `compare`, `bench`,
/// `animate`, `stress`) dispatches on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Basis {
    /// Spherical harmonics to this degree ((L+1)² numbers per channel).
    Sh {
        /// The highest band.
        degree: usize,
    },
    /// Haar wavelets: the scaling coefficient and this many largest details.
    Wavelet {
        /// Details kept besides the scaling coefficient.
        details: usize,
    },
    /// This many spherical Gaussian lobes.
    Sg {
        /// The lobe count.
        lobes: usize,
    },
}

impl Basis {
    /// Each basis at the neural latent's 64 numbers per channel.
    pub const EQUAL_STORAGE: [Basis; 3] = [
        Basis::Sh { degree: SH_DEGREE },
        Basis::Wavelet {
            details: HAAR_DETAILS,
        },
        Basis::Sg { lobes: SG_LOBES },
    ];

    /// `sh`, `wavelet` or `sg`.
    pub fn name(self) -> &'static str {
        match self {
            Basis::Sh { .. } => "sh",
            Basis::Wavelet { .. } => "wavelet",
            Basis::Sg { .. } => "sg",
        }
    }

    /// A basis by its name, at equal storage.
    pub fn at_equal_storage(name: &str) -> Option<Basis> {
        Basis::EQUAL_STORAGE.into_iter().find(|b| b.name() == name)
    }

    /// How a rotated light reaches this basis.
    pub fn rotation_rule(self) -> &'static str {
        match self {
            Basis::Sh { .. } => "coefficients rotated exactly (per band)",
            Basis::Wavelet { .. } => "the map rotated and projected again",
            Basis::Sg { .. } => "lobe axes rotated exactly",
        }
    }

    /// The budgets a tracing pass prepares for this basis alone.
    pub fn budgets(self) -> Budgets {
        let mut b = Budgets {
            sh_degrees: vec![],
            haar_details: vec![],
            sg_lobes: vec![],
        };
        match self {
            Basis::Sh { degree } => b.sh_degrees.push(degree),
            Basis::Wavelet { details } => b.haar_details.push(details),
            Basis::Sg { lobes } => b.sg_lobes.push(lobes),
        }
        b
    }

    /// This basis's frame of `view` under `light` (its coefficients, already
    /// rotated by [`LightCoefficients::rotated`] where the light turns).
    /// The view and the light must have been prepared for this budget.
    pub fn frame(
        self,
        ctx: &Context,
        view: &ViewCoefficients,
        light: &LightCoefficients,
        p: Precision,
    ) -> Result<MethodFrame> {
        let missing = |what: &str| {
            crate::error::Error::arg(
                "basis",
                format!("{what}: the view or the light was not prepared for it"),
            )
        };
        match self {
            Basis::Sh { degree } => {
                let l = light.sh.as_ref().ok_or_else(|| missing("SH"))?;
                sh_frame(ctx, view, l, light.scale, degree, p)
            }
            Basis::Wavelet { details } => {
                let l = light.haar.as_ref().ok_or_else(|| missing("wavelets"))?;
                wavelet_frame(ctx, view, l, light.scale, details, p)
            }
            Basis::Sg { lobes } => {
                let i = view
                    .budgets
                    .sg_lobes
                    .iter()
                    .position(|&j| j == lobes)
                    .filter(|&i| i < light.sg.len())
                    .ok_or_else(|| missing(&format!("SG with {lobes} lobes")))?;
                sg_frame(ctx, view, &light.sg[i], light.scale, i, p)
            }
        }
    }
}

/// A method a command can run: the neural one, a classical basis, or the
/// ground truth (quadrature over the traced maps).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Method {
    /// The neural method.
    Neural,
    /// A classical basis.
    Basis(Basis),
    /// The ground truth.
    GroundTruth,
}

impl Method {
    /// `neural`, `sh`, `wavelet`, `sg` (at equal storage) or `gt`.
    pub fn parse(s: &str) -> Option<Method> {
        match s {
            "neural" => Some(Method::Neural),
            "gt" => Some(Method::GroundTruth),
            _ => Basis::at_equal_storage(s).map(Method::Basis),
        }
    }

    /// The method's name (as [`Method::parse`] reads it).
    pub fn name(self) -> &'static str {
        match self {
            Method::Neural => "neural",
            Method::Basis(b) => b.name(),
            Method::GroundTruth => "gt",
        }
    }

    /// How a rotated light reaches this method.
    pub fn rotation_rule(self) -> &'static str {
        match self {
            Method::Neural => "the rotation net maps the light's latent",
            Method::Basis(b) => b.rotation_rule(),
            Method::GroundTruth => "the map rotated",
        }
    }
}

/// How the per-pixel SG fits are made (thousands of maps: the cheap fit of
/// [`sg::fit_rgb_fast`]); the light gets the full fit of every channel.
#[derive(Clone, Copy, Debug)]
pub struct SgFit {
    /// Coarse resolution the pixels' lobes are fitted at.
    pub pixel_n: usize,
    /// Optimisation steps of the pixels' fit.
    pub pixel_steps: usize,
    /// Resolution and steps of the light's fit.
    pub light_n: usize,
    /// Optimisation steps of the light's fit.
    pub light_steps: usize,
}

impl Default for SgFit {
    fn default() -> SgFit {
        SgFit {
            pixel_n: 16,
            pixel_steps: 120,
            light_n: 64,
            light_steps: 300,
        }
    }
}

/// A Haar channel kept to the largest count of a sweep: the scaling
/// coefficient and the details by decreasing magnitude.
#[derive(Clone, Debug)]
pub struct HaarChannel {
    /// The scaling coefficient.
    pub scaling: f32,
    /// (index, value) of the details, by decreasing magnitude.
    pub details: Vec<(u32, f32)>,
}

impl HaarChannel {
    fn of(coeffs: &[f64], k: usize) -> HaarChannel {
        let mut idx: Vec<u32> = (1..coeffs.len() as u32).collect();
        let by_mag = |a: &u32, b: &u32| {
            coeffs[*b as usize]
                .abs()
                .total_cmp(&coeffs[*a as usize].abs())
                .then(a.cmp(b))
        };
        let k = k.min(idx.len());
        if k < idx.len() && k > 0 {
            idx.select_nth_unstable_by(k - 1, by_mag);
        }
        idx.truncate(k);
        idx.sort_by(by_mag);
        HaarChannel {
            scaling: coeffs[0] as f32,
            details: idx
                .iter()
                .map(|&i| (i, coeffs[i as usize] as f32))
                .collect(),
        }
    }

    /// The `k` largest details as a [`haar::Sparse`] (what
    /// [`haar::truncate`] keeps: magnitude ties by lower index).
    pub fn sparse(&self, n: usize, k: usize) -> haar::Sparse {
        let mut d: Vec<(u32, f64)> = self.details[..k.min(self.details.len())]
            .iter()
            .map(|&(i, v)| (i, v as f64))
            .collect();
        d.sort_unstable_by_key(|x| x.0);
        haar::Sparse {
            n,
            scaling: self.scaling as f64,
            details: d,
        }
    }
}

/// What the tracing pass keeps per valid pixel.
#[derive(Debug)]
pub struct ViewCoefficients {
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// The application.
    pub app: App,
    /// Octahedral resolution of the traced maps.
    pub n: usize,
    /// Raster index of each valid pixel.
    pub index: Vec<u32>,
    /// Ground truth per light (the order of `lights`), per valid pixel.
    pub gt: Vec<PixelValues>,
    /// The budgets the coefficients were reduced to.
    pub budgets: Budgets,
    /// Per pixel, its maps one after another (DPI: T; TPI: V, B): SH to the
    /// largest degree of `budgets`.
    pub sh: Vec<[Vec<f32>; 3]>,
    /// Per pixel and map: Haar to the largest count of `budgets`.
    pub haar: Vec<[HaarChannel; 3]>,
    /// Per lobe count of `budgets`: per pixel and map, the fitted lobes.
    pub sg: Vec<Vec<[Vec<sg::Lobe>; 3]>>,
}

impl ViewCoefficients {
    /// Maps per pixel (DPI 1, TPI 2).
    pub fn maps_per_pixel(&self) -> usize {
        self.app.kinds().len()
    }
    /// Valid pixels.
    pub fn pixels(&self) -> usize {
        self.index.len()
    }
}

/// What a tracing pass is asked for: the view (scene, camera, size), the
/// application, the lights whose ground truth it keeps, and what each
/// pixel's maps are reduced to for the bases (budgets and the SG fit).
/// It is also the traced view's cache key (`render::view_cache`).
#[derive(Clone, Copy, Debug)]
pub struct ViewRequest<'a> {
    /// The scene (its camera is the view's).
    pub scene: &'a Scene,
    /// Width, height.
    pub size: (u32, u32),
    /// The application.
    pub app: App,
    /// The lights whose ground truth is kept.
    pub lights: &'a [&'a SphericalMap],
    /// The storage budgets.
    pub budgets: &'a Budgets,
    /// The SG fit's settings.
    pub fit: SgFit,
}

/// Traces the view of `req` once (batches of `batch` pixels) and keeps the
/// ground truth under every light and each pixel's coefficients for the
/// budgets.
pub fn trace_view_coefficients(
    ctx: &Context,
    req: &ViewRequest,
    batch: usize,
) -> Result<ViewCoefficients> {
    let ViewRequest {
        scene,
        size: (width, height),
        app,
        lights,
        budgets,
        fit,
    } = *req;
    let mut acc = Coefficients::new(app, lights, budgets, fit)?;
    let n = acc.n;
    let index = trace_view(ctx, scene, width, height, n, app, batch, None, |_, maps| {
        acc.add(maps);
        Ok(())
    })?;
    Ok(acc.finish((width, height), index))
}

/// [`trace_view_coefficients`] at shading points instead of a view's
/// pixels (a surface's points, DPI): the result's "pixels" are the
/// records, as a `records.len()` × 1 image.
pub fn trace_point_coefficients(
    ctx: &Context,
    scene: &Scene,
    records: &[crate::kernels::transport::PixelRecord],
    (lights, budgets, fit): (&[&SphericalMap], &Budgets, SgFit),
    batch: usize,
) -> Result<ViewCoefficients> {
    let mut acc = Coefficients::new(App::Dpi, lights, budgets, fit)?;
    let n = acc.n;
    let bvh = scene.bvh();
    let tracer = crate::kernels::bvh::BvhTracer::from_bvh(ctx, &bvh)?;
    crate::render::shading::trace_records(ctx, &tracer, records, n, App::Dpi, batch, |_, maps| {
        acc.add(maps);
        Ok(())
    })?;
    let index = (0..records.len() as u32).collect();
    Ok(acc.finish((records.len() as u32, 1), index))
}

/// The ground truths and basis coefficients of traced maps, batch by batch.
struct Coefficients<'a> {
    app: App,
    n: usize,
    lights: &'a [&'a SphericalMap],
    budgets: &'a Budgets,
    fit: SgFit,
    projector: Option<sh::Projector>,
    haar_max: Option<usize>,
    gt: Vec<PixelValues>,
    sh: Vec<[Vec<f32>; 3]>,
    haar: Vec<[HaarChannel; 3]>,
    sg: Vec<Vec<[Vec<sg::Lobe>; 3]>>,
}

impl<'a> Coefficients<'a> {
    fn new(
        app: App,
        lights: &'a [&'a SphericalMap],
        budgets: &'a Budgets,
        fit: SgFit,
    ) -> Result<Coefficients<'a>> {
        let n = lights.first().map_or(128, |l| l.n);
        for l in lights {
            check_light(l, n, "compare light")?;
        }
        let sh_max = budgets.sh_degrees.iter().copied().max();
        Ok(Coefficients {
            app,
            n,
            lights,
            budgets,
            fit,
            projector: sh_max.map(|l| sh::Projector::new(l, n)),
            haar_max: budgets.haar_details.iter().copied().max(),
            gt: vec![Vec::new(); lights.len()],
            sh: Vec::new(),
            haar: Vec::new(),
            sg: vec![Vec::new(); budgets.sg_lobes.len()],
        })
    }

    /// One batch's maps (per point, the application's maps one after another).
    fn add(&mut self, maps: &[SphericalMap]) {
        let kinds = self.app.kinds().len();
        for (li, l) in self.lights.iter().enumerate() {
            let v: Vec<[f32; 3]> = maps.par_chunks(kinds).map(|m| product(l, m)).collect();
            self.gt[li].extend(v);
        }
        if let Some(p) = &self.projector {
            self.sh.extend(p.project(maps));
        }
        if let Some(k) = self.haar_max {
            let v: Vec<[HaarChannel; 3]> = maps
                .par_iter()
                .map(|m| haar::project(m).map(|c| HaarChannel::of(&c, k)))
                .collect();
            self.haar.extend(v);
        }
        let fit = self.fit;
        for (j, out) in self.budgets.sg_lobes.iter().zip(self.sg.iter_mut()) {
            let v: Vec<[Vec<sg::Lobe>; 3]> = maps
                .par_iter()
                .map(|m| sg::fit_rgb_fast(m, *j, fit.pixel_n.min(m.n), fit.pixel_steps))
                .collect();
            out.extend(v);
        }
    }

    fn finish(self, (width, height): (u32, u32), index: Vec<u32>) -> ViewCoefficients {
        ViewCoefficients {
            width,
            height,
            app: self.app,
            n: self.n,
            index,
            gt: self.gt,
            budgets: self.budgets.clone(),
            sh: self.sh,
            haar: self.haar,
            sg: self.sg,
        }
    }
}

/// One method's frame and its time per frame (ms; the light's projection
/// or encoding, once per light, is not in it for any method).
#[derive(Clone, Debug)]
pub struct MethodFrame {
    /// neural, sh, wavelet, sg.
    pub method: &'static str,
    /// The budget in the method's own terms, e.g. "degree 7", "31 details".
    pub config: String,
    /// Numbers stored per pixel, map and channel.
    pub storage_floats: usize,
    /// RGB per valid pixel.
    pub rgb: PixelValues,
    /// The frame's time, ms.
    pub ms: f64,
    /// Timed on the device (timestamps) or on the CPU (wall clock).
    pub device: bool,
    /// Values the device kernel saturated on store (fp16 range) while
    /// making this frame (0 on the CPU).
    pub saturated: u32,
}

fn read_rgb(ctx: &Context, y: &Rows, n: usize) -> Result<PixelValues> {
    let v = y.read(ctx)?;
    Ok((0..n)
        .map(|i| [v[3 * i], v[3 * i + 1], v[3 * i + 2]])
        .collect())
}

fn to64(c: &[Vec<f32>; 3], k: usize) -> [Vec<f64>; 3] {
    [0, 1, 2].map(|ch| c[ch][..k].iter().map(|&v| v as f64).collect())
}

/// The light's representations (projected once per light), of the light
/// normalised to mean 1 as the neural path is: the products are linear in
/// the light, so each frame is scaled back by `scale`, and the fp16 paths
/// never see a light's absolute range (a light × 1e6 would saturate them).
#[derive(Clone, Debug)]
pub struct LightCoefficients {
    /// The light's mean (what it was divided by).
    pub scale: f64,
    /// SH: the degree and the coefficients per channel.
    pub sh: Option<(usize, [Vec<f64>; 3])>,
    /// Dense Haar coefficients of each channel (truncated per budget).
    pub haar: Option<[Vec<f64>; 3]>,
    /// Per lobe count of the budgets.
    pub sg: Vec<[Vec<sg::Lobe>; 3]>,
}

impl LightCoefficients {
    /// The light's coefficients for every budget.
    pub fn new(light: &SphericalMap, budgets: &Budgets, fit: SgFit) -> LightCoefficients {
        // The bases are linear in the light: the mean rule only keeps fp16
        // storage in range (a black light, refused by the renderer, stays
        // as it is with scale 1).
        let mut normalized = light.clone();
        let scale = match crate::nn::LightNorm::Mean.normalize(&mut normalized)[0] {
            s if s > 0.0 => s,
            _ => 1.0,
        };
        let light = &normalized;
        let sh_max = budgets.sh_degrees.iter().copied().max();
        let fitted = if fit.light_n < light.n {
            light.downsample(light.n / fit.light_n.max(1))
        } else {
            light.clone()
        };
        LightCoefficients {
            scale,
            sh: sh_max.map(|l| (l, sh::project(light, l))),
            haar: (!budgets.haar_details.is_empty()).then(|| haar::project(light)),
            sg: budgets
                .sg_lobes
                .par_iter()
                .map(|&j| sg::fit_channels(&fitted, j, fit.light_steps))
                .collect(),
        }
    }

    /// Haar coefficients of another map (e.g. the light rotated: the
    /// wavelets cannot rotate their coefficients) on this light's scale.
    pub fn project_haar(&self, map: &SphericalMap) -> [Vec<f64>; 3] {
        let inv = 1.0 / self.scale;
        haar::project(map).map(|c| c.into_iter().map(|x| x * inv).collect())
    }

    /// The SH of a light rotated by `r` (exact: the rotation acts within
    /// each band).
    pub fn rotated_sh(&self, r: &crate::sphere::rotation::Mat3) -> Option<(usize, [Vec<f64>; 3])> {
        self.sh.as_ref().map(|(l, c)| {
            let rot = sh::Rotation::new(&mat64(r), *l);
            (*l, c.clone().map(|ch| rot.apply(&ch)))
        })
    }

    /// The coefficients of the light rotated by `r`, each basis by its own
    /// rule: SH and SG rotate exactly, the wavelets re-project `rotated_map`
    /// (the light's map rotated by `r`). None: unrotated, a copy.
    pub fn rotated(
        &self,
        r: Option<(&crate::sphere::rotation::Mat3, &SphericalMap)>,
    ) -> LightCoefficients {
        match r {
            None => self.clone(),
            Some((r, map)) => LightCoefficients {
                scale: self.scale,
                sh: self.rotated_sh(r),
                haar: self.haar.as_ref().map(|_| self.project_haar(map)),
                sg: self.rotated_sg(r),
            },
        }
    }

    /// The SG lobes rotated by `r` (exact).
    pub fn rotated_sg(&self, r: &crate::sphere::rotation::Mat3) -> Vec<[Vec<sg::Lobe>; 3]> {
        let r = mat64(r);
        self.sg
            .iter()
            .map(|c| c.clone().map(|ch| sg::rotate(&ch, &r)))
            .collect()
    }
}

fn mat64(r: &crate::sphere::rotation::Mat3) -> [[f64; 3]; 3] {
    r.map(|row| row.map(|v| v as f64))
}

/// Runs a recorded shading twice and returns the second run's device ms
/// (lavapipe compiles pipelines on first use).
fn timed(ctx: &Context, f: impl Fn(&mut crate::vk::Recorder<'_>) -> Result<()>) -> Result<f64> {
    ctx.run(&f)?;
    Ok(ctx.run(&f)?.total_ns() * 1e-6)
}

/// Scales a frame made under the normalised light back to the light's units.
fn scaled(rgb: PixelValues, scale: f64) -> PixelValues {
    let s = scale as f32;
    rgb.into_iter().map(|v| v.map(|x| x * s)).collect()
}

/// SH of degree `degree` (≤ the view's and the light's largest); `light`
/// of the normalised light, `scale` its mean ([`LightCoefficients`]).
pub fn sh_frame(
    ctx: &Context,
    v: &ViewCoefficients,
    light: &(usize, [Vec<f64>; 3]),
    scale: f64,
    degree: usize,
    p: Precision,
) -> Result<MethodFrame> {
    let k = sh::count(degree);
    let l = [0, 1, 2].map(|ch| light.1[ch][..k].to_vec());
    let px = v.pixels();
    let (rgb, ms, saturated) = match v.app {
        App::Dpi => {
            let kern = ShDpi::new(ctx, degree, p)?;
            kern.set_light(ctx, &l)?;
            let t: Vec<[Vec<f64>; 3]> = v.sh.iter().map(|c| to64(c, k)).collect();
            let t = kern.upload_transport(ctx, "compare.sh", &t)?;
            let y = Rows::new(ctx, "compare.sh.rgb", px.max(1), 3, p)?;
            let ms = timed(ctx, |rec| kern.record(rec, &t, &y))?;
            (read_rgb(ctx, &y, px)?, ms, kern.take_saturated(ctx)?)
        }
        App::Tpi => {
            let mut kern = ShTpi::new(ctx, degree, p)?;
            kern.set_light(ctx, &l)?;
            let vis: Vec<[Vec<f64>; 3]> = v.sh.iter().step_by(2).map(|c| to64(c, k)).collect();
            let brdf: Vec<[Vec<f64>; 3]> =
                v.sh.iter().skip(1).step_by(2).map(|c| to64(c, k)).collect();
            let vr = kern.upload_coefficients(ctx, "compare.sh.v", &vis)?;
            let br = kern.upload_coefficients(ctx, "compare.sh.b", &brdf)?;
            let y = Rows::new(ctx, "compare.sh.rgb", px.max(1), 3, p)?;
            let ms = timed(ctx, |rec| kern.record(rec, &vr, &br, &y))?;
            (read_rgb(ctx, &y, px)?, ms, kern.take_saturated(ctx)?)
        }
    };
    Ok(MethodFrame {
        method: "sh",
        config: format!("degree {degree}"),
        storage_floats: k,
        rgb: scaled(rgb, scale),
        ms,
        device: true,
        saturated,
    })
}

/// Haar with `k` details: the light keeps its own `k` largest per channel.
pub fn wavelet_frame(
    ctx: &Context,
    v: &ViewCoefficients,
    light: &[Vec<f64>; 3],
    scale: f64,
    k: usize,
    p: Precision,
) -> Result<MethodFrame> {
    let n = v.n;
    let ls = [0, 1, 2].map(|ch| haar::truncate(&light[ch], n, k));
    let px = v.pixels();
    let sparse = |c: &[HaarChannel; 3]| [0, 1, 2].map(|ch| c[ch].sparse(n, k));
    let (rgb, ms, device, saturated) = match v.app {
        App::Dpi => {
            let kern = HaarDpi::new(ctx, n, k, p)?;
            kern.set_light(ctx, &ls)?;
            let t: Vec<[haar::Sparse; 3]> = v.haar.iter().map(sparse).collect();
            let t = kern.upload_transport(ctx, "compare.haar", &t)?;
            let y = Rows::new(ctx, "compare.haar.rgb", px.max(1), 3, p)?;
            let ms = timed(ctx, |rec| kern.record(rec, &t, &y))?;
            (read_rgb(ctx, &y, px)?, ms, true, kern.take_saturated(ctx)?)
        }
        App::Tpi => {
            let kern = HaarTpi::new(ctx, n, k, p)?;
            kern.set_light(ctx, &ls)?;
            let (vis, brdf): (Vec<_>, Vec<_>) = v
                .haar
                .chunks_exact(2)
                .map(|m| (sparse(&m[0]), sparse(&m[1])))
                .unzip();
            let vb = kern.upload(ctx, "compare.haar.v", &vis)?;
            let bb = kern.upload(ctx, "compare.haar.b", &brdf)?;
            let y = Rows::new(ctx, "compare.haar.rgb", px.max(1), 3, p)?;
            let ms = timed(ctx, |rec| kern.record(rec, &vb, &bb, &y))?;
            (read_rgb(ctx, &y, px)?, ms, true, kern.take_saturated(ctx)?)
        }
    };
    Ok(MethodFrame {
        method: "wavelet",
        config: format!("{k} details"),
        storage_floats: 1 + 2 * k,
        rgb: scaled(rgb, scale),
        ms,
        device,
        saturated,
    })
}

/// SG with the `which`-th lobe count of the view's budgets.
pub fn sg_frame(
    ctx: &Context,
    v: &ViewCoefficients,
    light: &[Vec<sg::Lobe>; 3],
    scale: f64,
    which: usize,
    p: Precision,
) -> Result<MethodFrame> {
    let j = v.budgets.sg_lobes[which];
    let px = v.pixels();
    let pix = &v.sg[which];
    let (rgb, ms, device, saturated) = match v.app {
        App::Dpi => {
            let kern = SgDpi::new(ctx, j, light[0].len(), p)?;
            kern.set_light(ctx, light)?;
            let t = kern.upload_transport(ctx, "compare.sg", pix)?;
            let y = Rows::new(ctx, "compare.sg.rgb", px.max(1), 3, p)?;
            let ms = timed(ctx, |rec| kern.record(rec, &t, &y))?;
            (read_rgb(ctx, &y, px)?, ms, true, kern.take_saturated(ctx)?)
        }
        App::Tpi => {
            let kern = SgTpi::new(ctx, j, light[0].len(), p)?;
            kern.set_light(ctx, light)?;
            let (vis, brdf): (Vec<_>, Vec<_>) = pix
                .chunks_exact(2)
                .map(|m| (m[0].clone(), m[1].clone()))
                .unzip();
            let vb = kern.upload_lobes(ctx, "compare.sg.v", &vis)?;
            let bb = kern.upload_lobes(ctx, "compare.sg.b", &brdf)?;
            let y = Rows::new(ctx, "compare.sg.rgb", px.max(1), 3, p)?;
            let ms = timed(ctx, |rec| kern.record(rec, &vb, &bb, &y))?;
            (read_rgb(ctx, &y, px)?, ms, true, kern.take_saturated(ctx)?)
        }
    };
    Ok(MethodFrame {
        method: "sg",
        config: format!("{j} lobes"),
        storage_floats: sg::storage_floats(j),
        rgb: scaled(rgb, scale),
        ms,
        device,
        saturated,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_smaller_haar_budget_is_what_truncate_keeps() {
        let m = SphericalMap::from_fn(16, 1, |d| {
            [
                1.0 + d[2],
                (d[0] * 5.0).sin() + 1.2,
                d[1].max(0.0).powi(12) * 9.0,
            ]
        });
        let c = haar::project(&m);
        for ch in &c {
            let kept = HaarChannel::of(ch, 60);
            for k in [0, 1, 7, 31, 60] {
                assert_eq!(kept.sparse(16, k).details.len(), k);
                let want = haar::truncate(ch, 16, k);
                let got = kept.sparse(16, k);
                assert_eq!(
                    got.details.iter().map(|d| d.0).collect::<Vec<_>>(),
                    want.details.iter().map(|d| d.0).collect::<Vec<_>>(),
                    "k {k}"
                );
                for (a, b) in got.details.iter().zip(&want.details) {
                    // Kept in fp32.
                    assert!((a.1 - b.1).abs() <= 1e-6 * b.1.abs().max(1e-6));
                }
            }
        }
    }
}

#[cfg(test)]
mod method_tests {
    use super::*;

    #[test]
    fn methods_parse_by_their_names() {
        for m in ["neural", "sh", "wavelet", "sg", "gt"] {
            assert_eq!(Method::parse(m).map(Method::name), Some(m));
        }
        assert_eq!(Method::parse("both"), None);
        assert_eq!(
            Method::parse("sh"),
            Some(Method::Basis(Basis::Sh { degree: SH_DEGREE }))
        );
        // Each equal-storage basis prepares only its own budget.
        for b in Basis::EQUAL_STORAGE {
            let bu = b.budgets();
            let counts = [
                bu.sh_degrees.len(),
                bu.haar_details.len(),
                bu.sg_lobes.len(),
            ];
            assert_eq!(counts.iter().sum::<usize>(), 1, "{b:?}");
            assert!(!b.rotation_rule().is_empty());
        }
    }
}
