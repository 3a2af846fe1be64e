//! The paper's two applications on the device: all-frequency shading of
//! diffuse scenes with shadows (DPI: ∫ L·T over each pixel's transport map)
//! and relighting of glossy scenes from a fixed view (TPI: ∫ L·V·B over each
//! pixel's visibility and BRDF slice).
//!
//! Per frame: the light map is normalised to mean 1 (the networks were
//! trained on such lights; both products are linear in the light, so the
//! frame is scaled back by the mean), encoded once to z_L, rotated in latent
//! space by the rotation net (only when the rotation changed), folded into
//! the DPI or TPI net's first layer once (c = W_L z_L + b), and the per-pixel
//! MLP runs over the valid pixels only, on their precomputed latents (one
//! transport latent, or visibility then BRDF). The ground truth is the
//! brute-force 4π/N² quadrature over the same maps (traced again, in
//! batches, never all held at once).

use crate::error::{Error, Result};
use crate::kernels::mlp::{FusedMlp, Items, MlpVariant};
use crate::kernels::transport::TransportMaps;
use crate::kernels::{Precision, Rows};
use crate::nn::models::Models;
use crate::precompute::gbuffer::GBuffer;
use crate::precompute::{App, Latents};
use crate::render::light_path::LightPath;
use crate::scene::Scene;
use crate::sphere::octahedral::SphericalMap;
use crate::vk::Context;

/// Mean over texels of the luminance-free channel mean (the light's scale).
pub(crate) fn light_scale(m: &SphericalMap) -> f64 {
    let s: f64 = m
        .rgb
        .iter()
        .map(|v| (v[0] as f64 + v[1] as f64 + v[2] as f64) / 3.0)
        .sum();
    s / m.rgb.len() as f64
}

/// Refuses maps the networks cannot take: wrong size, NaN/Inf or negative
/// texels, an all-black light.
pub fn check_light(m: &SphericalMap, n: usize, what: &str) -> Result<f64> {
    if m.n != n {
        return Err(Error::arg(
            what,
            format!("a {0}x{0} light map; the encoder takes {n}x{n}", m.n),
        ));
    }
    if let Some(i) = m.rgb.iter().position(|v| v.iter().any(|x| !x.is_finite())) {
        return Err(Error::arg(what, format!("texel {i} is NaN or infinite")));
    }
    if let Some(i) = m.rgb.iter().position(|v| v.iter().any(|&x| x < 0.0)) {
        return Err(Error::arg(what, format!("texel {i} is negative")));
    }
    let s = light_scale(m);
    if s <= 0.0 {
        return Err(Error::arg(what, "the light is black everywhere"));
    }
    Ok(s)
}

/// Per-stage device times of one frame, ms (0 for a stage that was skipped).
#[derive(Clone, Copy, Debug, Default)]
pub struct FrameTimes {
    /// Encoding the light (0 unless it changed).
    pub encode_light: f64,
    /// The rotation net (0 unless the light moved).
    pub rotation: f64,
    /// The light term of the first layer.
    pub light_term: f64,
    /// The fused MLP over the valid pixels.
    pub per_pixel: f64,
}

impl FrameTimes {
    /// The sum of the stages.
    pub fn total(&self) -> f64 {
        self.encode_light + self.rotation + self.light_term + self.per_pixel
    }
}

/// The neural renderer of one view (DPI or TPI, as its precompute):
/// device buffers for the light, its latent, the pixels' latents and their
/// RGB, allocated once.
///
/// Threads: `Send + Sync`; `set_light` and `frame` take `&mut self` (one
/// light state per renderer), `record_shading` takes `&self`.
pub struct NeuralShading {
    target: App,
    precision: Precision,
    /// The light's encoding, rotation and features for the shading net.
    light: LightPath,
    net: FusedMlp,
    z_t: Rows,
    rgb: Rows,
    pixels: usize,
}

impl NeuralShading {
    /// `latents`: the precompute of the view; its target picks the
    /// application (`App::Dpi`: the DPI net on transport latents,
    /// `App::Tpi`: the TPI net on visibility + BRDF latents). The MLP
    /// kernels are the device's shape ([`MlpVariant::for_device`]).
    pub fn new(
        ctx: &Context,
        models: &Models,
        latents: &Latents,
        precision: Precision,
    ) -> Result<NeuralShading> {
        let variant = MlpVariant::for_device(ctx.caps());
        Self::with_variant(ctx, models, latents, precision, variant)
    }

    /// [`NeuralShading::new`] with the MLP kernel shape given: an error
    /// where the device cannot run it; a network it cannot take here falls
    /// back as [`FusedMlp::with_variant`] says ([`NeuralShading::mlp_variant`]
    /// tells which one runs the per-pixel net).
    pub fn with_variant(
        ctx: &Context,
        models: &Models,
        latents: &Latents,
        precision: Precision,
        variant: MlpVariant,
    ) -> Result<NeuralShading> {
        let spec = &models.spec;
        let (net_spec, net_weights) = match latents.target {
            App::Dpi => (&spec.dpi, &models.dpi),
            App::Tpi => (&spec.tpi, &models.tpi),
        };
        let per_pixel = latents.maps_per_pixel() * latents.latent;
        if latents.latent != spec.latent
            || net_spec.light_latent_width() != spec.latent
            || net_spec.input_width() != net_spec.inputs[0] + per_pixel
        {
            return Err(Error::arg(
                "render",
                format!(
                    "the {} net takes {} values per pixel after the light's {}; the precompute has {} latents of {}",
                    net_spec.name,
                    net_spec.input_width().saturating_sub(net_spec.inputs[0]),
                    spec.latent,
                    latents.maps_per_pixel(),
                    latents.latent
                ),
            ));
        }
        let pixels = latents.index.len();
        let net = FusedMlp::with_variant(ctx, net_spec, net_weights, precision, true, variant)?;
        Ok(NeuralShading {
            target: latents.target,
            precision,
            light: LightPath::new(ctx, models, net_spec, variant)?,
            z_t: Rows::upload_f16(
                ctx,
                "render.z_transport",
                &latents.data,
                pixels.max(1),
                per_pixel,
                precision,
            )?,
            rgb: Rows::new(ctx, "render.rgb", pixels.max(1), 3, precision)?,
            net,
            pixels,
        })
    }

    /// The kernels' precision.
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// The kernel shape that runs the per-pixel net.
    pub fn mlp_variant(&self) -> MlpVariant {
        self.net.variant()
    }

    /// The application: DPI or TPI.
    pub fn target(&self) -> App {
        self.target
    }

    /// Encodes a new light (once per light change); returns the device ms.
    /// Nothing is read back: the latent goes from the encoder to the
    /// rotation net's input and the light rows by copies on the device.
    pub fn set_light(&mut self, ctx: &Context, light: &SphericalMap) -> Result<f64> {
        self.light.upload(ctx, light)?;
        Ok(self.light.prepare(ctx, None)?.encode)
    }

    /// The light's path: upload a light, record its encoding and rotation
    /// into an engine's command buffer ([`LightPath::record`]).
    pub fn light_mut(&mut self) -> &mut LightPath {
        &mut self.light
    }

    /// The light's path: its row, its scale, its generation.
    pub fn light(&self) -> &LightPath {
        &self.light
    }

    /// One frame under the current light rotated by `r6` (None: unrotated;
    /// the rotation net runs only when `r6` changed). Returns the RGB of
    /// every valid pixel and the per-stage device times.
    pub fn frame(
        &mut self,
        ctx: &Context,
        r6: Option<[f32; 6]>,
    ) -> Result<(Vec<[f32; 3]>, FrameTimes)> {
        let lt = self.light.prepare(ctx, r6)?;
        let mut t = FrameTimes {
            encode_light: lt.encode,
            rotation: lt.rotation,
            ..Default::default()
        };
        if self.pixels > 0 {
            let p = ctx.run(|rec| self.record_shading(rec))?;
            t.light_term = p.dispatches.first().map_or(0.0, |d| d.ns * 1e-6);
            t.per_pixel = p.dispatches.iter().skip(1).map(|d| d.ns).sum::<f64>() * 1e-6;
        }
        Ok((self.read_rgb(ctx)?, t))
    }

    /// The per-pixel latent rows the shading net reads (one row per valid
    /// pixel or point): the precompute's, or what a caller's kernel writes
    /// into them before [`NeuralShading::record_shading`].
    pub fn latent_rows(&self) -> &Rows {
        &self.z_t
    }

    /// Records the per-frame shading — the light term from the light's
    /// live row, then the per-pixel MLP into the RGB rows — into a caller's
    /// recording (an engine's command buffer, see `examples/embed.rs`),
    /// after the light's own [`LightPath::record`]. Read the result with
    /// [`NeuralShading::read_rgb`] once the work has completed.
    pub fn record_shading(&self, rec: &mut crate::vk::Recorder<'_>) -> Result<()> {
        self.light.check_recorded()?;
        self.net.record_light(rec, self.light.row())?;
        self.net.record(rec, &self.z_t, &self.rgb, Items::All)
    }

    /// The RGB rows (device) the shading writes: one row of 3 per valid pixel,
    /// in units of the normalised light (multiply by [`NeuralShading::light_scale`]).
    pub fn rgb_rows(&self) -> &Rows {
        &self.rgb
    }

    /// Values the encoder, the rotation net and the shading net saturated on
    /// store (fp16 range) since the last call (after the work completed).
    pub fn take_saturated(&self, ctx: &Context) -> Result<u32> {
        Ok(self.light.take_saturated(ctx)? + self.net.take_saturated(ctx)?)
    }

    /// The factors the current light was divided by, per channel (see
    /// [`crate::nn::LightNorm`]; 0 for a channel the light lacks).
    pub fn light_scale(&self) -> [f64; 3] {
        self.light.scale()
    }

    /// How this renderer scales lights before encoding them (the weights').
    pub fn light_norm(&self) -> crate::nn::LightNorm {
        self.light.light_norm()
    }

    /// The last shading's RGB per valid pixel, scaled back to the light's units.
    pub fn read_rgb(&self, ctx: &Context) -> Result<PixelValues> {
        let v = self.rgb.read(ctx)?;
        let s = self.light.scale().map(|x| x as f32);
        Ok((0..self.pixels)
            .map(|i| [v[3 * i] * s[0], v[3 * i + 1] * s[1], v[3 * i + 2] * s[2]])
            .collect())
    }
}

/// RGB per valid pixel of a view.
pub type PixelValues = Vec<[f32; 3]>;

/// Traces the maps `target` needs (DPI: transport; TPI: visibility, BRDF
/// slice) of the valid pixels of a `width`×`height` view (the same
/// G-buffer as the precompute: the same pixels, in order) at `n`×`n`,
/// `batch` pixels at a time, and hands each batch to `each` (its first
/// pixel's position among those traced, and per pixel its maps, one after
/// another): the maps are never all held at once. `subset` lists the
/// positions in the valid-pixel order to trace (None: all of them).
/// Returns the raster index of every valid pixel, traced or not.
#[allow(clippy::too_many_arguments)]
pub fn trace_view(
    ctx: &Context,
    scene: &Scene,
    width: u32,
    height: u32,
    n: usize,
    target: App,
    batch: usize,
    subset: Option<&[u32]>,
    each: impl FnMut(usize, &[SphericalMap]) -> Result<()>,
) -> Result<Vec<u32>> {
    let bvh = scene.bvh();
    let tracer = crate::kernels::bvh::BvhTracer::from_bvh(ctx, &bvh)?;
    let g = GBuffer::trace(ctx, &tracer, &bvh, scene, width, height)?;
    let chosen: Vec<_>;
    let pixels = match subset {
        None => &g.pixels[..],
        Some(list) => {
            if let Some(&bad) = list.iter().find(|&&i| i as usize >= g.pixels.len()) {
                return Err(Error::arg(
                    "trace_view",
                    format!(
                        "pixel {bad} of a subset, the view has {} valid pixels",
                        g.pixels.len()
                    ),
                ));
            }
            chosen = list.iter().map(|&i| g.pixels[i as usize]).collect();
            &chosen[..]
        }
    };
    trace_records(ctx, &tracer, pixels, n, target, batch, each)?;
    Ok(g.index)
}
/// Traces the maps `target` needs at each of `records` (shading points of
/// a view or a surface), `batch` at a time, and hands each batch to `each`
/// (its first record's position in `records`, and per record its maps, one
/// after another).
pub fn trace_records(
    ctx: &Context,
    tracer: &crate::kernels::bvh::BvhTracer,
    records: &[crate::kernels::transport::PixelRecord],
    n: usize,
    target: App,
    batch: usize,
    mut each: impl FnMut(usize, &[SphericalMap]) -> Result<()>,
) -> Result<()> {
    let kernel = TransportMaps::new(ctx, Precision::F32)?;
    let batch = batch.clamp(1, TransportMaps::max_batch(ctx, n, Precision::F32));
    let kinds = target.kinds();
    let maps: Vec<Rows> = kinds
        .iter()
        .map(|_| Rows::new(ctx, "view.maps", batch * n * n, 3, Precision::F32))
        .collect::<Result<_>>()?;
    for (b, chunk) in records.chunks(batch).enumerate() {
        let buf = TransportMaps::upload_pixels(ctx, "view.pixels", chunk)?;
        ctx.run(|rec| {
            for (&kind, m) in kinds.iter().zip(&maps) {
                kernel.record(rec, tracer, kind, &buf, chunk.len(), n, m)?;
            }
            Ok(())
        })?;
        let v: Vec<Vec<f32>> = maps.iter().map(|m| m.read(ctx)).collect::<Result<_>>()?;
        let mut list = Vec::with_capacity(chunk.len() * kinds.len());
        for i in 0..chunk.len() {
            for vk in &v {
                list.push(SphericalMap {
                    n,
                    rgb: vk[3 * i * n * n..3 * (i + 1) * n * n]
                        .chunks_exact(3)
                        .map(|t| [t[0], t[1], t[2]])
                        .collect(),
                });
            }
        }
        each(b * batch, &list)?;
    }
    Ok(())
}

/// The ground truth of a view: per valid pixel ∫ L·T dω (DPI) or
/// ∫ L·V·B dω (TPI) by the 4π/N² quadrature over its maps (fp64 sums), for
/// each of `lights`.
pub fn ground_truth(
    ctx: &Context,
    scene: &Scene,
    width: u32,
    height: u32,
    target: App,
    lights: &[&SphericalMap],
    batch: usize,
) -> Result<(Vec<u32>, Vec<PixelValues>)> {
    let n = lights.first().map_or(128, |l| l.n);
    for l in lights {
        check_light(l, n, "ground-truth light")?;
    }
    let mut out: Vec<PixelValues> = vec![Vec::new(); lights.len()];
    let index = trace_view(
        ctx,
        scene,
        width,
        height,
        n,
        target,
        batch,
        None,
        |_, maps| {
            for (li, l) in lights.iter().enumerate() {
                out[li].extend(maps.chunks(target.kinds().len()).map(|m| product(l, m)));
            }
            Ok(())
        },
    )?;
    Ok((index, out))
}

/// The exact product of a light with one pixel's maps (DPI: `[T]`, TPI:
/// `[V, B]`) by quadrature.
pub fn product(light: &SphericalMap, maps: &[SphericalMap]) -> [f32; 3] {
    use crate::sphere::octahedral::{dpi, tpi};
    match maps {
        [t] => dpi(light, t),
        [v, b] => tpi(light, v, b),
        _ => [f64::NAN; 3],
    }
    .map(|x| x as f32)
}

/// Scatters per-valid-pixel RGB into a black w×h image.
pub fn to_image(width: u32, height: u32, index: &[u32], rgb: &[[f32; 3]]) -> crate::metrics::Image {
    let mut img = crate::metrics::Image::new(width as usize, height as usize);
    for (&i, v) in index.iter().zip(rgb) {
        img.rgb[i as usize] = *v;
    }
    img
}
