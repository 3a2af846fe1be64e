//! Surface scenes on the command line: the options that shade a scene from
//! its surface points instead of one view's pixels, the surface precompute
//! with its progress bar, and `nbf render --surface`.

use std::time::Instant;

use nbf::kernels::Precision;
use nbf::kernels::encoder::Encoder;
use nbf::metrics::Image;
use nbf::nn::models::Models;
use nbf::precompute::Latents;
use nbf::precompute::surface::{SurfacePrecompute, precompute_surface_cached};
use nbf::render::surface::{ShadeMode, SurfaceShading};
use nbf::render::{compare as cmp, output, shading};
use nbf::scene::Scene;
use nbf::scene::surface::SurfacePoints;
use nbf::vk::Context;

use crate::apps::{CommonArgs, warn_precompute};

/// `--shade`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ShadeChoice {
    /// The network once per surface point when the light changes; pixels
    /// interpolate the points' colours.
    Points,
    /// The network once per pixel on interpolated latents.
    Pixels,
}

impl From<ShadeChoice> for ShadeMode {
    fn from(c: ShadeChoice) -> ShadeMode {
        match c {
            ShadeChoice::Points => ShadeMode::Points,
            ShadeChoice::Pixels => ShadeMode::Pixels,
        }
    }
}

/// Options of the commands that can shade from surface points.
#[derive(clap::Args, Clone, Debug)]
pub struct SurfaceArgs {
    /// Shade DPI from the scene's surface points (traced once for every camera) instead
    /// of the view's pixels.
    #[arg(long)]
    pub surface: bool,
    /// With --surface: where the network runs.
    #[arg(long, value_enum, default_value_t = ShadeChoice::Points)]
    pub shade: ShadeChoice,
    /// With --surface: the longest edge of the tessellation, in scene units (default:
    /// 1/64 of the scene's bounding-box diagonal).
    #[arg(long)]
    pub max_edge: Option<f32>,
}

/// A scene's surface points and their latents.
pub struct SurfaceView {
    pub surface: SurfacePoints,
    pub lat: Latents,
}

/// Whether `--weights` names a folder baked on a scene's surface (`nbf
/// bake --surface`): its points and latents are in it, and the commands
/// shade from them.
pub fn surface_baked(c: &CommonArgs) -> anyhow::Result<bool> {
    Ok(match &c.weights {
        Some(dir) => nbf::render::baked::baked_for(dir)?.is_some_and(|b| b.surface),
        None => false,
    })
}

/// The surface points of `scene` and their DPI latents: a surface bake's
/// own (`--weights`), or traced through the cache of `--cache` with the
/// precompute's progress bar.
pub fn surface_view(
    ctx: &Context,
    p: Precision,
    models: &Models,
    scene: &Scene,
    max_edge: Option<f32>,
    c: &CommonArgs,
) -> anyhow::Result<SurfaceView> {
    let tp = Instant::now();
    if let Some(dir) = c
        .weights
        .as_ref()
        .filter(|_| surface_baked(c).unwrap_or(false))
    {
        let b = nbf::render::baked::load_baked_surface(dir, Some(scene))?;
        if let Some(e) = max_edge.filter(|&e| e != b.surface.max_edge) {
            anyhow::bail!(
                "--max-edge {e}: the points of {} were tessellated to {} when it was baked; leave --max-edge out",
                dir.display(),
                b.surface.max_edge
            );
        }
        println!(
            "  surface: {} points, {} triangles (edges up to {:.4}); latents of the bake in {} ({:.2} s)",
            b.surface.len(),
            b.surface.mesh.triangles.len(),
            b.surface.max_edge,
            dir.display(),
            tp.elapsed().as_secs_f64()
        );
        return Ok(SurfaceView {
            surface: b.surface,
            lat: b.latents,
        });
    }
    let surface = SurfacePoints::tessellate(scene, max_edge)?;
    let encoder = Encoder::new(ctx, &models.spec.encoder, models.pixel_encoder(), p)?;
    let mut bar = crate::progress::PrecomputeBar::new(c.quiet);
    let (lat, stats, _) = precompute_surface_cached(
        ctx,
        scene,
        &surface,
        &encoder,
        models.pixel_encoder(),
        &SurfacePrecompute::default(),
        c.cache_dir().as_deref(),
        |done, all, rays| {
            bar.update(done, all, rays);
            Ok(())
        },
    )?;
    drop(bar);
    warn_precompute(&stats);
    println!(
        "  surface: {} points, {} triangles (edges up to {:.4}); {} ({:.2} s)",
        surface.len(),
        surface.mesh.triangles.len(),
        surface.max_edge,
        if stats.from_cache {
            "latents from the cache".to_string()
        } else {
            format!(
                "{:.1} M shadow rays traced and encoded",
                stats.rays as f64 * 1e-6
            )
        },
        tp.elapsed().as_secs_f64()
    );
    Ok(SurfaceView { surface, lat })
}

/// The image of a frame's RGB for every pixel of a `w` × `h` image.
pub fn full_image(w: u32, h: u32, rgb: Vec<[f32; 3]>) -> Image {
    Image {
        width: w as usize,
        height: h as usize,
        rgb,
    }
}

/// `nbf render --surface`: the neural frame of the surface points seen by
/// the scene's camera, beside the ground truth traced at each pixel.
#[allow(clippy::too_many_arguments)]
pub fn render_surface(
    ctx: &Context,
    p: Precision,
    models: &Models,
    scene: &Scene,
    s: &SurfaceArgs,
    c: &CommonArgs,
    light: &nbf::sphere::octahedral::SphericalMap,
    rotate: f32,
    (w, h): (u32, u32),
    out: &std::path::Path,
) -> anyhow::Result<()> {
    let sv = surface_view(ctx, p, models, scene, s.max_edge, c)?;
    let mode = ShadeMode::from(s.shade);
    let mut r = SurfaceShading::new(ctx, models, &sv.surface, &sv.lat, mode, (w, h), p)?;
    let encode_ms = r.set_light(ctx, light)?;
    let r6 = crate::apps::light_r6(rotate);
    let first = r.frame(ctx, &scene.camera, r6)?;
    let again = r.frame(ctx, &scene.camera, r6)?;
    let rgb = r.read_rgb(ctx)?;
    println!(
        "  per-stage device time (timestamps), {} mode:",
        mode.name()
    );
    println!("    encode light (once per light)   {encode_ms:9.3} ms");
    for (what, t) in [("first frame", first), ("camera-only frame", again)] {
        println!(
            "    {what:<18} primary {:.3} ms, rotation {:.3} ms, shading {:.3} ms, interpolation {:.3} ms: {:.3} ms",
            t.primary,
            t.rotation,
            t.shading,
            t.interpolation,
            t.total()
        );
    }
    let neural = full_image(w, h, rgb);
    let lit = crate::apps::rotated_light(light, rotate);
    let tg = Instant::now();
    let app = nbf::precompute::App::Dpi;
    let (index, mut vals) = shading::ground_truth(ctx, scene, w, h, app, &[&lit], 64)?;
    println!(
        "  ground truth: {} pixels traced at their own points ({:.2} s)",
        index.len(),
        tg.elapsed().as_secs_f64()
    );
    let gt = shading::to_image(w, h, &index, &vals.remove(0));
    let e = output::auto_exposure(&gt);
    for (name, img) in [("neural", &neural), ("gt", &gt)] {
        let exr = out.join(format!("render-{name}.exr"));
        let png = out.join(format!("render-{name}.png"));
        output::write_exr(&exr, img)?;
        output::write_rgb8_png(&png, &output::to_rgb8(img, e))?;
        println!("  wrote {} and {}", exr.display(), png.display());
    }
    let sc = cmp::score(&neural, &gt, e);
    println!(
        "  neural vs ground truth: DSSIM {:.4}, relative L1 {:.4}, PSNR {:.2} dB",
        sc.dssim, sc.rel_l1, sc.psnr
    );
    Ok(())
}
