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
use crate::kernels::encoder::{Encoder, EncoderScratch};
use crate::kernels::mlp::{FusedMlp, Items, MlpVariant};
use crate::kernels::transport::TransportMaps;
use crate::kernels::{Precision, Rows};
use crate::nn::light_features::LightFeatures;
use crate::nn::models::Models;
use crate::precompute::gbuffer::GBuffer;
use crate::precompute::{App, Latents};
use crate::scene::Scene;
use crate::sphere::octahedral::SphericalMap;
use crate::vk::{Context, Profile};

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

fn ms(p: &Profile) -> f64 {
    p.total_ns() * 1e-6
}

/// The neural renderer of one view (DPI or TPI, as its precompute):
/// device buffers for the light, its latent, the pixels' latents and their
/// RGB, allocated once.
///
/// Threads: `Send + Sync`; `set_light` and `frame` take `&mut self` (one
/// light state per renderer), `record_shading` takes `&self`.
pub struct NeuralShading {
    target: App,
    n: usize,
    latent: usize,
    precision: Precision,
    encoder: Encoder,
    scratch: EncoderScratch,
    light_map: Rows,
    z_light: Rows,
    rotation: FusedMlp,
    /// The rotation net's input: the light's latent (copied on the device
    /// from the encoder's output), then the rotation's 6D code.
    rot_in: Rows,
    z_rot: Rows,
    /// A light was uploaded and its encoding is not recorded yet.
    encode_pending: bool,
    last_r6: Option<[f32; 6]>,
    /// The head's light features (none when its spec has none), those of
    /// the current light, and the head's light rows — latent then features,
    /// unrotated and rotated — when it has features.
    features: LightFeatures,
    f_host: Vec<f32>,
    light_rows: Option<[Rows; 2]>,
    net: FusedMlp,
    z_t: Rows,
    rgb: Rows,
    pixels: usize,
    light_norm: crate::nn::LightNorm,
    /// The factors divided out of the current light, per channel.
    scale: [f64; 3],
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
        let n = spec.encoder.map_size;
        let pixels = latents.index.len();
        // The light's path (one map, one latent row) runs in fp32: the
        // first-layer light term takes an fp32 latent, and its cost is
        // once per light, not per pixel.
        let f32p = Precision::F32;
        let encoder = Encoder::new(ctx, &spec.encoder, &models.encoder, f32p)?;
        let scratch = encoder.scratch(ctx, 1)?;
        let net = FusedMlp::with_variant(ctx, net_spec, net_weights, precision, true, variant)?;
        let features = LightFeatures::new(net_spec, n);
        // Rows the device fills only in part are zeroed once, padding
        // included.
        let zeroed = |name, cols| -> Result<Rows> {
            let r = Rows::new(ctx, name, 1, cols, f32p)?;
            r.write(ctx, &vec![0.0; cols])?;
            Ok(r)
        };
        let light_rows = if features.width() > 0 {
            let row = |name| zeroed(name, net_spec.inputs[0]);
            Some([row("render.light_row")?, row("render.light_row_rotated")?])
        } else {
            None
        };
        Ok(NeuralShading {
            features,
            f_host: Vec::new(),
            light_rows,
            target: latents.target,
            n,
            latent: spec.latent,
            precision,
            scratch,
            light_map: Rows::new(ctx, "render.light", n * n, 3, f32p)?,
            z_light: Rows::new(ctx, "render.z_light", 1, spec.latent, f32p)?,
            rotation: FusedMlp::with_variant(
                ctx,
                &spec.rotation,
                &models.rotation,
                f32p,
                false,
                variant,
            )?,
            rot_in: zeroed("render.rot_in", spec.latent + 6)?,
            z_rot: Rows::new(ctx, "render.z_rot", 1, spec.latent, f32p)?,
            encode_pending: false,
            last_r6: None,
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
            encoder,
            pixels,
            light_norm: models.light_norm,
            scale: [1.0; 3],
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
        self.upload_light(ctx, light)?;
        let prof = ctx.run(|rec| self.record_light(rec, None).map(|_| ()))?;
        Ok(ms(&prof))
    }

    /// Uploads a new light — its normalised map and its light features,
    /// computed on the host from the map — without encoding it: the next
    /// [`NeuralShading::record_light`] records the encoding (an engine's
    /// command buffer can hold the light change and its frame).
    pub fn upload_light(&mut self, ctx: &Context, light: &SphericalMap) -> Result<()> {
        check_light(light, self.n, "render light")?;
        let mut m = light.clone();
        let scale = self.light_norm.normalize(&mut m);
        let flat: Vec<f32> = m.rgb.iter().flatten().copied().collect();
        self.light_map.write(ctx, &flat)?;
        self.f_host = self.features.of(std::slice::from_ref(&m)).remove(0);
        if let Some([row, _]) = &self.light_rows {
            // The latent's columns are the encoder's, copied in on the device.
            row.write(ctx, &[&vec![0.0; self.latent][..], &self.f_host].concat())?;
        }
        self.scale = scale;
        self.last_r6 = None;
        self.encode_pending = true;
        Ok(())
    }

    /// Records what the light needs before a frame under `r6` (None:
    /// unrotated), all on the device: the encoding of a light uploaded since
    /// the last call, its latent copied into the rotation net's input and the
    /// light row, then, when `r6` differs from the last rotation, the 6D code
    /// written into the command buffer, the rotation net, and its output and
    /// the rotated light features copied into the rotated light row.
    /// Returns whether anything was recorded (the shading must then run
    /// again). Barriers are placed between these steps and after them.
    pub fn record_light(
        &mut self,
        rec: &mut crate::vk::Recorder<'_>,
        r6: Option<[f32; 6]>,
    ) -> Result<bool> {
        let mut recorded = false;
        if self.encode_pending {
            self.encoder
                .record(rec, &self.light_map, &self.scratch, &self.z_light)?;
            rec.compute_to_transfer_barrier();
            self.z_light
                .record_copy_into(rec, &self.rot_in, 0, self.latent)?;
            if let Some([row, _]) = &self.light_rows {
                self.z_light.record_copy_into(rec, row, 0, self.latent)?;
            }
            rec.transfer_to_compute_barrier();
            self.encode_pending = false;
            recorded = true;
        }
        if let Some(r) = r6
            && self.last_r6 != Some(r)
        {
            self.record_rotation(rec, r)?;
            recorded = true;
        }
        Ok(recorded)
    }

    /// The rotation's part of [`NeuralShading::record_light`].
    fn record_rotation(&mut self, rec: &mut crate::vk::Recorder<'_>, r: [f32; 6]) -> Result<()> {
        let rot = rotation_of(&r)?;
        // Earlier dispatches of this command buffer may still read the rows
        // written here.
        rec.compute_to_transfer_barrier();
        self.rot_in.record_write(rec, self.latent, &r)?;
        rec.transfer_to_compute_barrier();
        self.rotation
            .record(rec, &self.rot_in, &self.z_rot, Items::All)?;
        if let Some([_, row]) = &self.light_rows {
            rec.compute_to_transfer_barrier();
            self.z_rot.record_copy_into(rec, row, 0, self.latent)?;
            row.record_write(rec, self.latent, &self.features.rotate(&self.f_host, &rot))?;
            rec.transfer_to_compute_barrier();
        }
        self.last_r6 = Some(r);
        Ok(())
    }

    /// Forgets the last rotation, so that the next rotated frame reruns the
    /// rotation net (to time it, or after the net's weights changed).
    pub fn forget_rotation(&mut self) {
        self.last_r6 = None;
    }

    /// One frame under the current light rotated by `r6` (None: unrotated;
    /// the rotation net runs only when `r6` changed). Returns the RGB of
    /// every valid pixel and the per-stage device times.
    pub fn frame(
        &mut self,
        ctx: &Context,
        r6: Option<[f32; 6]>,
    ) -> Result<(Vec<[f32; 3]>, FrameTimes)> {
        let mut t = FrameTimes::default();
        if self.encode_pending {
            let p = ctx.run(|rec| self.record_light(rec, None).map(|_| ()))?;
            t.encode_light = ms(&p);
        }
        if let Some(r) = r6 {
            t.rotation = self.rotate_light(ctx, r)?;
        }
        if self.pixels > 0 {
            let rotated = r6.is_some();
            let p = ctx.run(|rec| self.record_shading(rec, rotated))?;
            t.light_term = p.dispatches.first().map_or(0.0, |d| d.ns * 1e-6);
            t.per_pixel = p.dispatches.iter().skip(1).map(|d| d.ns).sum::<f64>() * 1e-6;
        }
        Ok((self.read_rgb(ctx)?, t))
    }

    /// Runs what the light needs before a frame under `r6` (before
    /// [`NeuralShading::record_shading`]): the encoding of a light uploaded
    /// since ([`NeuralShading::upload_light`]) and the rotation net when `r6`
    /// differs from the last rotation. Returns the device ms (0 when
    /// nothing ran); whether the shading must run again is
    /// [`NeuralShading::record_light`]'s answer.
    pub fn prepare_light(&mut self, ctx: &Context, r6: Option<[f32; 6]>) -> Result<f64> {
        let pending = self.encode_pending || r6.is_some_and(|r| self.last_r6 != Some(r));
        if !pending {
            return Ok(0.0);
        }
        let p = ctx.run(|rec| self.record_light(rec, r6).map(|_| ()))?;
        Ok(ms(&p))
    }

    /// The per-pixel latent rows the shading net reads (one row per valid
    /// pixel or point): the precompute's, or what a caller's kernel writes
    /// into them before [`NeuralShading::record_shading`].
    pub fn latent_rows(&self) -> &Rows {
        &self.z_t
    }

    /// Runs the rotation net on the light's latent when `r6` differs from
    /// the last rotation; returns its device ms (0 when it did not run).
    fn rotate_light(&mut self, ctx: &Context, r: [f32; 6]) -> Result<f64> {
        if self.last_r6 == Some(r) && !self.encode_pending {
            return Ok(0.0);
        }
        let p = ctx.run(|rec| self.record_light(rec, Some(r)).map(|_| ()))?;
        Ok(ms(&p))
    }

    /// The light row the shading net takes for the current light rotated
    /// by `r6`: E(light) unrotated, else the rotation net's R(E(light), r6),
    /// computed by the same kernels and precision as a frame, then the
    /// light features (rotated exactly) when the net has them. A scene bake
    /// trains the shading net on exactly these inputs; they are read back
    /// for it (a frame reads nothing back).
    pub fn light_input(&mut self, ctx: &Context, r6: Option<[f32; 6]>) -> Result<Vec<f32>> {
        if self.encode_pending {
            ctx.run(|rec| self.record_light(rec, None).map(|_| ()))?;
        }
        let (rows, features) = match r6 {
            None => (&self.z_light, self.f_host.clone()),
            Some(r) => {
                self.rotate_light(ctx, r)?;
                (
                    &self.z_rot,
                    self.features.rotate(&self.f_host, &rotation_of(&r)?),
                )
            }
        };
        let mut z = rows.read(ctx)?;
        z.truncate(self.latent);
        z.extend(features);
        Ok(z)
    }

    /// Records the per-frame shading — the light term, then the per-pixel
    /// MLP into the RGB rows — into a caller's recording (an engine's command
    /// buffer, see `examples/embed.rs`); `rotated`: use the latent of the
    /// last rotation [`NeuralShading::frame`] computed. Read the result with
    /// [`NeuralShading::read_rgb`] once the work has completed.
    pub fn record_shading(&self, rec: &mut crate::vk::Recorder<'_>, rotated: bool) -> Result<()> {
        if self.encode_pending {
            return Err(Error::arg(
                "render",
                "the light was uploaded but its encoding not recorded: record_light comes first",
            ));
        }
        self.net.record_light(rec, self.light_row(rotated))?;
        self.net.record(rec, &self.z_t, &self.rgb, Items::All)
    }

    /// The device row the shading net's light segment reads: the light's
    /// latent (then its features, where the net has them), unrotated or,
    /// with `rotated`, of the last rotation recorded. What an engine's own
    /// shader takes its light term from ([`crate::shade::ShaderNet::record_light_term`]),
    /// valid once [`NeuralShading::record_light`] is recorded before it.
    pub fn light_row(&self, rotated: bool) -> &Rows {
        let rotated = rotated && self.last_r6.is_some();
        match (&self.light_rows, rotated) {
            (Some([_, row]), true) => row,
            (Some([row, _]), false) => row,
            (None, true) => &self.z_rot,
            (None, false) => &self.z_light,
        }
    }

    /// The RGB rows (device) the shading writes: one row of 3 per valid pixel,
    /// in units of the normalised light (multiply by [`NeuralShading::light_scale`]).
    pub fn rgb_rows(&self) -> &Rows {
        &self.rgb
    }

    /// Values the encoder, the rotation net and the shading net saturated on
    /// store (fp16 range) since the last call (after the work completed).
    pub fn take_saturated(&self, ctx: &Context) -> Result<u32> {
        Ok(self.encoder.take_saturated(ctx)?
            + self.rotation.take_saturated(ctx)?
            + self.net.take_saturated(ctx)?)
    }

    /// The factors the current light was divided by, per channel (see
    /// [`crate::nn::LightNorm`]; 0 for a channel the light lacks).
    pub fn light_scale(&self) -> [f64; 3] {
        self.scale
    }

    /// How this renderer scales lights before encoding them (the weights').
    pub fn light_norm(&self) -> crate::nn::LightNorm {
        self.light_norm
    }

    /// The last shading's RGB per valid pixel, scaled back to the light's units.
    pub fn read_rgb(&self, ctx: &Context) -> Result<PixelValues> {
        let v = self.rgb.read(ctx)?;
        let s = self.scale.map(|x| x as f32);
        Ok((0..self.pixels)
            .map(|i| [v[3 * i] * s[0], v[3 * i + 1] * s[1], v[3 * i + 2] * s[2]])
            .collect())
    }
}

/// The rotation a 6D code encodes, or an error naming it.
fn rotation_of(r: &[f32; 6]) -> Result<crate::sphere::rotation::Mat3> {
    crate::sphere::rotation::from_r6(r).ok_or_else(|| {
        Error::arg(
            "render",
            format!("{r:?} encodes no rotation (6D code of two parallel or zero columns)"),
        )
    })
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
