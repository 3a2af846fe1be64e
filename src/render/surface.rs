//! Frames of a camera-free scene: DPI latents at the scene's surface points
//! ([`crate::precompute::surface`]), shaded for any camera. A frame traces
//! the camera's primary rays on the device; each pixel gets its triangle and
//! barycentric coordinates, and then, by [`ShadeMode`]:
//! - *points*: the DPI network runs once per surface point when the light
//!   changes or turns, and each pixel interpolates its triangle's shaded
//!   colours: a frame in which only the camera moved runs no network;
//! - *pixels*: each pixel interpolates its triangle's latents and the
//!   network runs per pixel.
//!
//! Diffuse transport does not depend on the view, so both are exact at the
//! points; between them the interpolation's error is the method's, charged
//! against a ground truth traced at each pixel's own surface point.

use crate::error::{Error, Result};
use crate::kernels::Rows;
use crate::kernels::surface::{CameraHits, PixelRows, SurfaceInterp};
use crate::kernels::{MlpVariant, Precision};
use crate::nn::models::Models;
use crate::precompute::{App, Latents};
use crate::render::light_path::LightPath;
use crate::render::shading::{NeuralShading, PixelValues};
use crate::scene::Camera;
use crate::scene::surface::SurfacePoints;
use crate::sphere::octahedral::SphericalMap;
use crate::vk::{Buffer, Context, Profile};

/// Where a surface scene's network runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ShadeMode {
    /// Once per surface point when the light changes; pixels interpolate
    /// the points' colours.
    Points,
    /// Once per pixel, on latents interpolated from the points'.
    Pixels,
}

impl ShadeMode {
    /// `points` or `pixels`.
    pub fn name(self) -> &'static str {
        match self {
            ShadeMode::Points => "points",
            ShadeMode::Pixels => "pixels",
        }
    }
}

/// Device times of one frame, ms (0 for a stage that did not run).
#[derive(Clone, Copy, Debug, Default)]
pub struct SurfaceFrameTimes {
    /// The camera's primary rays.
    pub primary: f64,
    /// The rotation net (only when the light turned).
    pub rotation: f64,
    /// The light term and the network (per point when the light changed,
    /// or per pixel).
    pub shading: f64,
    /// The per-pixel interpolation (and the mask of the pixels mode).
    pub interpolation: f64,
}

impl SurfaceFrameTimes {
    /// The sum of the stages.
    pub fn total(&self) -> f64 {
        self.primary + self.rotation + self.shading + self.interpolation
    }
}

/// The neural renderer of a surface scene at one image size: device
/// buffers for the hits, the points' or pixels' latents and the frame's
/// RGB, allocated once; the camera and the light rotation per frame.
///
/// Threads: `Send + Sync`; `set_light` and `frame` take `&mut self`.
pub struct SurfaceShading {
    mode: ShadeMode,
    size: (u32, u32),
    camera: CameraHits,
    interp: SurfaceInterp,
    /// Points mode: the network over the points' latents; pixels mode: over
    /// one row per pixel that the interpolation writes.
    net: NeuralShading,
    /// Pixels mode: the points' latents the interpolation reads.
    point_latents: Option<Rows>,
    hits: Buffer,
    rgb: Rows,
    /// Points mode: the light path's generation the points' colours were
    /// shaded under (None: not shaded yet).
    shaded: Option<u64>,
}

impl SurfaceShading {
    /// A renderer of `surface` whose points' DPI latents are `latents`
    /// (one row per point, [`crate::precompute::surface`]), for images of
    /// `size`, in `precision` with the device's MLP kernel shape.
    pub fn new(
        ctx: &Context,
        models: &Models,
        surface: &SurfacePoints,
        latents: &Latents,
        mode: ShadeMode,
        size: (u32, u32),
        precision: Precision,
    ) -> Result<SurfaceShading> {
        let variant = MlpVariant::for_device(ctx.caps());
        Self::with_variant(
            ctx, models, surface, latents, mode, size, precision, variant,
        )
    }

    /// [`SurfaceShading::new`] with the MLP kernel shape given.
    #[allow(clippy::too_many_arguments)]
    pub fn with_variant(
        ctx: &Context,
        models: &Models,
        surface: &SurfacePoints,
        latents: &Latents,
        mode: ShadeMode,
        (w, h): (u32, u32),
        precision: Precision,
        variant: MlpVariant,
    ) -> Result<SurfaceShading> {
        if latents.target != App::Dpi || latents.index.len() != surface.len() {
            return Err(Error::arg(
                "surface shading",
                format!(
                    "{} {} latents for {} surface points; surface scenes shade DPI, one latent per point",
                    latents.index.len(),
                    latents.target.name().to_uppercase(),
                    surface.len()
                ),
            ));
        }
        let pixels = w as usize * h as usize;
        if pixels == 0 {
            return Err(Error::arg("surface shading", "an image of no pixels"));
        }
        let (net, point_latents) = match mode {
            ShadeMode::Points => (
                NeuralShading::with_variant(ctx, models, latents, precision, variant)?,
                None,
            ),
            ShadeMode::Pixels => {
                let rows = Rows::upload_f16(
                    ctx,
                    "surface.point_latents",
                    &latents.data,
                    latents.index.len(),
                    latents.latent,
                    precision,
                )?;
                let per_pixel = Latents {
                    width: w,
                    height: h,
                    target: App::Dpi,
                    index: (0..pixels as u32).collect(),
                    latent: latents.latent,
                    data: vec![half::f16::ZERO; pixels * latents.latent],
                };
                let net = NeuralShading::with_variant(ctx, models, &per_pixel, precision, variant)?;
                (net, Some(rows))
            }
        };
        Ok(SurfaceShading {
            mode,
            size: (w, h),
            camera: CameraHits::new(ctx, surface)?,
            interp: SurfaceInterp::new(ctx, surface, precision)?,
            net,
            point_latents,
            hits: CameraHits::hits_buffer(ctx, w, h)?,
            rgb: Rows::new(ctx, "surface.rgb", pixels, 3, precision)?,
            shaded: None,
        })
    }

    /// The shading mode.
    pub fn mode(&self) -> ShadeMode {
        self.mode
    }

    /// Encodes a new light (once per light change); returns the device ms.
    pub fn set_light(&mut self, ctx: &Context, light: &SphericalMap) -> Result<f64> {
        self.net.set_light(ctx, light)
    }

    /// The light's path: [`LightPath::upload`] a light whose encoding the
    /// next [`SurfaceShading::record`] records with the frame.
    pub fn light_mut(&mut self) -> &mut LightPath {
        self.net.light_mut()
    }

    /// Records one frame seen by `camera` under the current light rotated
    /// by `r6` (None: unrotated) into a caller's recording — an engine's
    /// command buffer — with nothing read back: the encoding of a light
    /// uploaded since the last frame, the rotation net when the rotation
    /// changed, the network (per point only when one of those changed, in
    /// the points mode), the primary rays and the interpolation into
    /// [`SurfaceShading::rgb_rows`]. The caller places the barrier from the
    /// compute writes to whatever reads the image, keeps the recording alive
    /// until the work completes, and does not reuse the image rows before.
    pub fn record(
        &mut self,
        rec: &mut crate::vk::Recorder<'_>,
        camera: &Camera,
        r6: Option<[f32; 6]>,
    ) -> Result<()> {
        if self.net.light_mut().record(rec, r6)?.any() {
            rec.compute_barrier();
        }
        self.record_shaded_frame(rec, camera)
    }

    /// The frame's image on the device: one RGB row per pixel (raster
    /// order, y down; zero where the ray missed), in units of the
    /// normalised light (multiply by [`SurfaceShading::light_scale`]).
    pub fn rgb_rows(&self) -> &Rows {
        &self.rgb
    }

    /// The factors the current light was divided by, per channel.
    pub fn light_scale(&self) -> [f64; 3] {
        self.net.light_scale()
    }

    /// One frame seen by `camera` under the current light rotated by `r6`
    /// (None: unrotated). In the points mode the network runs only when the
    /// light or its rotation changed since the last frame. Read the image
    /// with [`SurfaceShading::read_rgb`].
    pub fn frame(
        &mut self,
        ctx: &Context,
        camera: &Camera,
        r6: Option<[f32; 6]>,
    ) -> Result<SurfaceFrameTimes> {
        // The rotation (and a light uploaded without its encoding) first,
        // timed apart from the frame.
        let light = self.net.light_mut().prepare(ctx, r6)?;
        let mut t = SurfaceFrameTimes {
            rotation: light.encode + light.rotation,
            ..Default::default()
        };
        let prof = ctx.run(|rec| self.record_shaded_frame(rec, camera))?;
        Self::stage_times(&prof, &mut t);
        Ok(t)
    }

    /// Records a frame under the light's live row: the points' colours are
    /// shaded again only when that row changed since they last were (the
    /// pixels mode shades every frame).
    fn record_shaded_frame(
        &mut self,
        rec: &mut crate::vk::Recorder<'_>,
        camera: &Camera,
    ) -> Result<()> {
        let generation = self.net.light().generation();
        let reshade = self.mode == ShadeMode::Pixels || self.shaded != Some(generation);
        self.record_frame(rec, camera, reshade)?;
        if self.mode == ShadeMode::Points {
            self.shaded = Some(generation);
        }
        Ok(())
    }

    /// Records a frame: primary rays, then (points) the per-point network
    /// when `reshade` and the interpolation of the colours, or (pixels) the
    /// interpolation of the latents, the network and the mask.
    fn record_frame(
        &self,
        rec: &mut crate::vk::Recorder<'_>,
        camera: &Camera,
        reshade: bool,
    ) -> Result<()> {
        let pixels = self.size.0 as usize * self.size.1 as usize;
        self.camera.record(rec, camera, self.size, &self.hits)?;
        match &self.point_latents {
            None => {
                if reshade {
                    self.net.record_shading(rec)?;
                }
                rec.compute_barrier();
                let colours = PixelRows::Interpolate(self.net.rgb_rows());
                self.interp
                    .record(rec, &self.hits, pixels, colours, &self.rgb)
            }
            Some(z) => {
                rec.compute_barrier();
                let latents = self.net.latent_rows();
                self.interp
                    .record(rec, &self.hits, pixels, PixelRows::Interpolate(z), latents)?;
                rec.compute_barrier();
                self.net.record_shading(rec)?;
                rec.compute_barrier();
                let own = PixelRows::Mask(self.net.rgb_rows());
                self.interp.record(rec, &self.hits, pixels, own, &self.rgb)
            }
        }
    }

    /// The stages' device times from a frame's profile, by kernel.
    fn stage_times(prof: &Profile, t: &mut SurfaceFrameTimes) {
        for d in &prof.dispatches {
            let ms = d.ns * 1e-6;
            if d.label == crate::kernels::surface::camera_desc().name {
                t.primary += ms;
            } else if d.label.starts_with("surface_interp") {
                t.interpolation += ms;
            } else {
                t.shading += ms;
            }
        }
    }

    /// The last frame's RGB of every pixel (raster order, y down; zero
    /// where the ray missed), scaled back to the light's units.
    pub fn read_rgb(&self, ctx: &Context) -> Result<PixelValues> {
        let v = self.rgb.read(ctx)?;
        let s = self.net.light_scale().map(|x| x as f32);
        Ok(v.chunks(3)
            .map(|c| [c[0] * s[0], c[1] * s[1], c[2] * s[2]])
            .collect())
    }

    /// Another method's colours at the surface points (one RGB per point, in
    /// the light's units), interpolated for the last frame's camera as the
    /// points mode does; returns every pixel's RGB and the interpolation's
    /// device ms. The bases at equal storage get the same points and the
    /// same interpolation as the network.
    pub fn interpolate_points(
        &self,
        ctx: &Context,
        point_rgb: &[[f32; 3]],
    ) -> Result<(PixelValues, f64)> {
        let points = point_rgb.len();
        let flat: Vec<f32> = point_rgb.iter().flatten().copied().collect();
        let p = self.rgb.precision;
        let x = Rows::upload(ctx, "surface.point_rgb", &flat, points, 3, p)?;
        let out = Rows::new(ctx, "surface.basis_rgb", self.rgb.n, 3, p)?;
        let pixels = self.size.0 as usize * self.size.1 as usize;
        let prof = ctx.run(|rec| {
            self.interp
                .record(rec, &self.hits, pixels, PixelRows::Interpolate(&x), &out)
        })?;
        let v = out.read(ctx)?;
        let rgb = v.chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
        Ok((rgb, prof.total_ns() * 1e-6))
    }

    /// Which pixels of the last frame saw the scene (raster order).
    pub fn read_coverage(&self, ctx: &Context) -> Result<Vec<bool>> {
        let n = self.size.0 as usize * self.size.1 as usize;
        Ok(CameraHits::read_hits(ctx, &self.hits, n)?
            .iter()
            .map(Option::is_some)
            .collect())
    }

    /// Values the kernels saturated on store (fp16 range) since the last call.
    pub fn take_saturated(&self, ctx: &Context) -> Result<u32> {
        Ok(self.net.take_saturated(ctx)? + self.interp.take_saturated(ctx)?)
    }
}
