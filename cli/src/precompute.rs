//! `nbf precompute`: a view's latents traced, encoded and cached.

use std::time::Instant;

use crate::apps;
use crate::choices::{AppName, Res};

use nbf::vk::{Context, ContextOptions};

#[derive(clap::Args)]
pub struct PrecomputeArgs {
    /// `builtin:teapot`, `builtin:sphere`, `builtin:box`, or an .obj / .ply mesh.
    #[arg(long, default_value = "builtin:teapot")]
    pub scene: String,
    /// Image resolution WxH.
    #[arg(long, default_value = "128x128")]
    pub res: Res,
    /// dpi (transport) or tpi (visibility + BRDF slice).
    #[arg(long, value_enum, default_value_t = AppName::Dpi)]
    pub target: AppName,
    /// Cache folder (default: $NBF_CACHE_DIR, else $XDG_CACHE_HOME/nbf, else ~/.cache/nbf).
    #[arg(long)]
    pub cache: Option<std::path::PathBuf>,
    /// Recompute and do not write the cache.
    #[arg(long)]
    pub no_cache: bool,
    /// Pixels traced and encoded per batch (bounds device memory).
    #[arg(long, default_value_t = 64)]
    pub batch: usize,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// A folder of trained weights (encoder.safetensors, ...) instead of the shipped ones.
    #[arg(long)]
    pub weights: Option<std::path::PathBuf>,
}

/// `nbf precompute`.
pub fn command(
    opts: &ContextOptions,
    requested: apps::Requested,
    a: PrecomputeArgs,
) -> anyhow::Result<()> {
    use crate::apps::default_cache_dir;
    use nbf::kernels::encoder::Encoder;
    use nbf::precompute::{App, PrecomputeOptions, precompute_cached};
    use nbf::scene::Scene;
    let PrecomputeArgs {
        scene,
        res: Res { w, h },
        target,
        cache,
        no_cache,
        batch,
        quiet,
        weights,
    } = a;
    let target = App::from(target);
    let t0 = Instant::now();
    let scene = Scene::open(&scene)?;
    if let Some(warn) = scene.report.warning(std::path::Path::new(&scene.name)) {
        eprintln!("warning: {warn}");
    }
    let ctx = Context::new(opts)?;
    let p = requested.precision(&ctx)?;
    // The shipped encoder (models/), or the user's (--weights DIR; a baked
    // folder's own pixel encoder where it has one).
    let models = match &weights {
        Some(d) => nbf::nn::models::Models::load(d)?,
        None => nbf::nn::models::Models::shipped()?,
    };
    let spec = models.spec.clone();
    let weights = models.pixel_encoder().clone();
    let encoder = Encoder::new(&ctx, &spec.encoder, &weights, p)?;
    let cache_dir = (!no_cache).then(|| cache.unwrap_or_else(default_cache_dir));
    let popts = PrecomputeOptions {
        width: w,
        height: h,
        target,
        batch,
    };
    let mut bar = crate::progress::PrecomputeBar::new(quiet);
    let (lat, stats, path) = precompute_cached(
        &ctx,
        &scene,
        &encoder,
        &weights,
        &popts,
        cache_dir.as_deref(),
        |done, all, rays| bar.update(done, all, rays),
    )?;
    drop(bar);
    apps::warn_precompute(&stats);
    let total = t0.elapsed().as_secs_f64();
    println!(
        "{}: {} triangles, {w}x{h}, {:?}, {}",
        scene.name,
        scene.mesh.triangles.len(),
        target,
        ctx.caps().device_name
    );
    if stats.from_cache {
        println!(
            "  reused {} ({} valid pixels, {} latents of {}) in {total:.3} s",
            path.as_ref()
                .map_or(String::new(), |p| p.display().to_string()),
            lat.index.len(),
            lat.index.len() * lat.maps_per_pixel(),
            lat.latent
        );
        return Ok(());
    }
    let te = stats.trace_and_encode.as_secs_f64();
    println!(
        "  {} valid pixels ({} trace nothing: no geometry above them), {} batch(es) of {batch}",
        stats.valid_pixels, stats.skipped_pixels, stats.batches
    );
    println!(
        "  G-buffer {:.3} s; maps + encoder {te:.2} s ({} shadow rays, {:.2} Mrays/s; {:.2} ms per map)",
        stats.gbuffer.as_secs_f64(),
        stats.rays,
        stats.rays as f64 / te.max(1e-9) * 1e-6,
        te * 1e3 / (stats.valid_pixels * lat.maps_per_pixel()).max(1) as f64
    );
    println!(
        "  device memory held: {:.1} MiB (batch {batch}); latents kept: {:.2} MiB fp16",
        stats.peak_device_bytes as f64 / 1048576.0,
        (lat.data.len() * 2) as f64 / 1048576.0
    );
    match &path {
        Some(p) => println!("  wrote {} in {total:.2} s", p.display()),
        None => println!("  done in {total:.2} s (no cache)"),
    }
    Ok(())
}
