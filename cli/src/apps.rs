//! What the application commands share (`nbf render`, `compare`, `bench`,
//! `animate`, `stress`): the common arguments, loading a scene and a light,
//! the neural view and frame, and printing the precompute and the stages.
//! The work is in `nbf::render`; each command's file parses, prints and
//! writes.

use std::path::{Path, PathBuf};
use std::time::Instant;

use nbf::kernels::{MlpVariant, Precision};
use nbf::nn::models::Models;
use nbf::precompute::{App, Latents, PrecomputeOptions, PrecomputeStats};
pub use nbf::render::compare::{NeuralFrame, neural_frame};
use nbf::render::methods::{self, Budgets, SgFit};
use nbf::scene::Scene;
use nbf::sphere::octahedral::SphericalMap;
use nbf::vk::{Context, ContextOptions};

use crate::choices::{AppChoice, LightNormChoice, Res, UpChoice};

/// Options every application command shares.
#[derive(clap::Args, Clone, Debug)]
pub struct CommonArgs {
    /// The object's material (not the ground's): a preset (diffuse, glossy, metal) and/or
    /// key=value pairs, e.g. "glossy,base=0.9:0.3:0.2,roughness=0.2". Default: the scene's own.
    #[arg(long)]
    pub material: Option<String>,
    /// The up axis of a mesh file: z (as nbf's scenes) or y (as most OBJ/PLY exporters).
    #[arg(long, value_enum, default_value_t = UpChoice::Z)]
    pub up: UpChoice,
    /// The camera: eye=x:y:z, target=x:y:z, fov=degrees (any of them, comma-separated);
    /// default: the scene's framing of its objects.
    #[arg(long)]
    pub camera: Option<String>,
    /// dpi (diffuse shading with shadows), tpi (glossy relighting from the fixed view), or
    /// auto (dpi when every material is diffuse).
    #[arg(long, value_enum, default_value_t = AppChoice::Auto)]
    pub app: AppChoice,
    /// A folder of trained weights instead of the shipped ones.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// How the neural method scales a light before encoding it: mean (one factor),
    /// per-channel (each channel to mean 1, each output channel scaled back), or
    /// weights (what the encoder's file records).
    #[arg(long, value_enum, default_value_t = LightNormChoice::Weights)]
    pub light_norm: LightNormChoice,
    /// Cache folder of latents and traced views (default: $NBF_CACHE_DIR, else
    /// $XDG_CACHE_HOME/nbf, else ~/.cache/nbf).
    #[arg(long)]
    pub cache: Option<PathBuf>,
    /// Recompute the latents and trace the view again; write no cache.
    #[arg(long)]
    pub no_cache: bool,
    /// No progress bars.
    #[arg(long)]
    pub quiet: bool,
}

/// The cache folder when none is given: `$NBF_CACHE_DIR`, else
/// `$XDG_CACHE_HOME/nbf`, else `~/.cache/nbf`, else `.nbf-cache` in the
/// working directory.
pub fn default_cache_dir() -> PathBuf {
    if let Some(d) = std::env::var_os("NBF_CACHE_DIR") {
        return PathBuf::from(d);
    }
    if let Some(d) = std::env::var_os("XDG_CACHE_HOME") {
        return PathBuf::from(d).join("nbf");
    }
    if let Some(h) = std::env::var_os("HOME") {
        return PathBuf::from(h).join(".cache/nbf");
    }
    PathBuf::from(".nbf-cache")
}

impl CommonArgs {
    pub fn cache_dir(&self) -> Option<PathBuf> {
        (!self.no_cache).then(|| self.cache.clone().unwrap_or_else(default_cache_dir))
    }

    pub fn models(&self) -> anyhow::Result<Models> {
        let mut m = match &self.weights {
            Some(d) => Models::load(d)?,
            None => Models::shipped()?,
        };
        if let Some(n) = self.light_norm.rule() {
            m.light_norm = n;
        }
        Ok(m)
    }

    /// Opens the scene, applies --material, warns about repairs, picks the application.
    pub fn scene(&self, spec: &str) -> anyhow::Result<(Scene, App)> {
        let mut scene = Scene::open_up(spec, self.up.into())?;
        if let Some(warn) = scene.report.warning(Path::new(&scene.name)) {
            eprintln!("warning: {warn}");
        }
        if let Some(m) = &self.material {
            let m = nbf::scene::Material::parse(m)
                .map_err(|e| anyhow::anyhow!("--material {m:?}: {e}"))?;
            scene.set_object_material(m);
        }
        if let Some(c) = &self.camera {
            scene.camera = scene
                .camera
                .with_spec(c)
                .map_err(|e| anyhow::anyhow!("--camera {c:?}: {e}"))?;
        }
        let app = self.app.resolve(&scene);
        // A baked folder fits its own scene and application only.
        if let Some(dir) = &self.weights {
            nbf::render::baked::check_baked_for(dir, &scene, app)?;
        }
        Ok((scene, app))
    }
}

/// The kernels the user asked for (`--precision`, `--mlp-variant`);
/// `None` takes the device's choice.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct Requested {
    pub precision: Option<Precision>,
    pub mlp_variant: Option<MlpVariant>,
}

impl Requested {
    /// The precision on `ctx`'s device (an error where it cannot run it).
    pub fn precision(&self, ctx: &Context) -> nbf::Result<Precision> {
        Precision::select(ctx.caps(), self.precision)
    }
    /// The MLP kernel shape on `ctx`'s device (an error where it cannot run it).
    pub fn mlp_variant(&self, ctx: &Context) -> nbf::Result<MlpVariant> {
        MlpVariant::select(ctx.caps(), self.mlp_variant)
    }
}

/// " rotated D° about z" for a light turned by `deg`, "" for none: the
/// commands' headings.
pub(crate) fn rotated_about_z(deg: f32) -> String {
    if deg != 0.0 {
        format!(" rotated {deg}° about z")
    } else {
        String::new()
    }
}

/// What every application command sets up first.
pub(crate) struct Setup {
    pub w: u32,
    pub h: u32,
    pub ctx: Context,
    pub p: Precision,
    /// The MLP kernel shape asked for or the device's.
    pub variant: MlpVariant,
    pub models: Models,
    /// The encoder's map resolution (lights are loaded at it).
    pub n: usize,
}

impl CommonArgs {
    /// `res` parsed (at least `min`×`min` pixels: 11 where DSSIM's window
    /// scores the frames), the device and its precision, the weights, and
    /// the output folder created.
    pub(crate) fn setup(
        &self,
        opts: &ContextOptions,
        requested: Requested,
        res: Res,
        min: u32,
        out: &Path,
    ) -> anyhow::Result<Setup> {
        let Res { w, h } = res;
        if w < min || h < min {
            anyhow::bail!("--res {res}: DSSIM's 11x11 window needs at least {min}x{min} pixels");
        }
        let ctx = Context::new(opts)?;
        let p = requested.precision(&ctx)?;
        let variant = requested.mlp_variant(&ctx)?;
        let models = self.models()?;
        let n = models.spec.encoder.map_size;
        create_dir(out)?;
        Ok(Setup {
            w,
            h,
            ctx,
            p,
            variant,
            models,
            n,
        })
    }
}

/// A view's tracing pass (ground truth and basis coefficients) through the
/// view cache of `--cache` (none under `--no-cache`), saying when it was
/// read back or why a cached file was not used.
#[allow(clippy::too_many_arguments)]
pub(crate) fn traced_view(
    ctx: &nbf::vk::Context,
    scene: &nbf::scene::Scene,
    wh: (u32, u32),
    app: nbf::precompute::App,
    lights: &[&SphericalMap],
    b: &Budgets,
    fit: SgFit,
    common: &CommonArgs,
) -> anyhow::Result<methods::ViewCoefficients> {
    let req = methods::ViewRequest {
        scene,
        size: wh,
        app,
        lights,
        budgets: b,
        fit,
    };
    let (v, used) = nbf::render::view_cache::trace_view_coefficients_cached(
        ctx,
        &req,
        64,
        common.cache_dir().as_deref(),
    )?;
    if let Some(why) = &used.rejected {
        println!("  view cache not used ({why}); traced again");
    }
    if let Some(p) = &used.read {
        println!("  traced view read from the cache ({})", p.display());
    }
    Ok(v)
}

/// The precompute and a tracing pass must see the same valid pixels.
pub(crate) fn same_pixels(a: &[u32], b: &[u32]) -> anyhow::Result<()> {
    if a != b {
        anyhow::bail!("the precompute and the tracing pass saw different pixels");
    }
    Ok(())
}

/// The light map of `--env` at the encoder's resolution (a file's clamped
/// negative texels reported as a warning).
pub fn load_light(env: &str, n: usize) -> anyhow::Result<SphericalMap> {
    let l = nbf::render::light::Light::open(env, n)?;
    if l.negative_clamped > 0 {
        eprintln!(
            "warning: {env}: {} negative texel values clamped to 0",
            l.negative_clamped
        );
    }
    Ok(l.map)
}

/// `--rotate DEG`: the light's rotation about the up (z) axis.
pub fn light_rotation(deg: f32) -> nbf::sphere::rotation::Mat3 {
    nbf::sphere::rotation::axis_angle([0.0, 0.0, 1.0], deg.to_radians())
}

/// `light` as the ground truth sees it turned `deg` about the up axis (the
/// light itself unrotated).
pub fn rotated_light(
    light: &nbf::sphere::octahedral::SphericalMap,
    deg: f32,
) -> nbf::sphere::octahedral::SphericalMap {
    if deg == 0.0 {
        return light.clone();
    }
    let samples = nbf::sphere::octahedral::SphericalMap::ROTATION_SAMPLES;
    light.rotated(&light_rotation(deg), samples)
}

/// The rotation net's input for `--rotate DEG` (None: unrotated, the net is skipped).
pub fn light_r6(deg: f32) -> Option<[f32; 6]> {
    (deg != 0.0).then(|| nbf::sphere::rotation::to_r6(&light_rotation(deg)))
}

pub(crate) fn create_dir(d: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(d).map_err(|e| anyhow::anyhow!("{}: {e}", d.display()))
}

pub fn check_validation(ctx: &Context) -> anyhow::Result<()> {
    if ctx.validation().errors() + ctx.validation().warnings() > 0 {
        anyhow::bail!("the validation layer reported problems (see above)");
    }
    Ok(())
}

/// A view's latents (precompute, cached) and the neural renderer on them.
pub struct NeuralView {
    pub lat: Latents,
    pub stats: PrecomputeStats,
    /// Precompute wall seconds (tracing + encoding, or the cache read).
    pub precompute_s: f64,
}

pub fn neural_view(
    ctx: &Context,
    p: Precision,
    models: &Models,
    scene: &Scene,
    app: App,
    (w, h): (u32, u32),
    c: &CommonArgs,
) -> anyhow::Result<NeuralView> {
    use nbf::kernels::encoder::Encoder;
    let encoder = Encoder::new(ctx, &models.spec.encoder, models.pixel_encoder(), p)?;
    let popts = PrecomputeOptions {
        width: w,
        height: h,
        target: app,
        batch: 64,
    };
    let tp = Instant::now();
    let mut bar = crate::progress::PrecomputeBar::new(c.quiet);
    let (lat, stats, _) = nbf::precompute::precompute_cached(
        ctx,
        scene,
        &encoder,
        models.pixel_encoder(),
        &popts,
        c.cache_dir().as_deref(),
        |done, all, rays| bar.update(done, all, rays),
    )?;
    drop(bar);
    warn_precompute(&stats);
    Ok(NeuralView {
        lat,
        stats,
        precompute_s: tp.elapsed().as_secs_f64(),
    })
}

/// The precompute's warnings (printed even with --quiet: they say that
/// something was not as the user left it).
pub fn warn_precompute(stats: &PrecomputeStats) {
    if let Some(why) = &stats.cache_rejected {
        eprintln!("warning: {why}; recomputing");
    }
    if stats.saturated > 0 {
        eprintln!(
            "warning: {} map values beyond fp16's range were clamped (sharp specular peaks)",
            stats.saturated
        );
    }
}

pub(crate) fn print_precompute(v: &NeuralView) {
    println!(
        "  precompute: {} valid pixels, {} ({:.2} s)",
        v.lat.index.len(),
        if v.stats.from_cache {
            "latents from the cache".to_string()
        } else {
            format!(
                "{:.1} M shadow rays traced and encoded",
                v.stats.rays as f64 * 1e-6
            )
        },
        v.precompute_s
    );
}

pub(crate) fn print_neural_stages(f: &NeuralFrame, pixels: usize, rotated: bool, app: App) {
    let t = &f.times;
    println!("  per-stage device time (timestamps):");
    println!("    encode light (once per light)   {:9.3} ms", f.encode_ms);
    println!(
        "    rotation net (when it moved)    {:9.3} ms{}",
        t.rotation,
        if rotated { "" } else { " (skipped: unrotated)" }
    );
    println!(
        "    light term (once per frame)     {:9.3} ms",
        t.light_term
    );
    println!(
        "    per-pixel MLP ({}, {pixels} px) {:9.3} ms ({:.0} ns/pixel)",
        app.name().to_uppercase(),
        t.per_pixel,
        t.per_pixel * 1e6 / pixels.max(1) as f64
    );
    println!(
        "  frame: {:.3} ms device ({:.1} ms wall, readback included)",
        t.rotation + t.light_term + t.per_pixel,
        f.wall_ms
    );
}

pub const CSV_HEADER: &str = "method,app,storage_floats,dssim,rel_l1,psnr,ms_per_frame,weights,rotate_deg,mean_r,mean_g,mean_b";

/// A CSV field: quoted when it holds a comma, a quote or a line break.
pub(crate) fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

pub(crate) fn refs(v: &[(image::RgbImage, Vec<String>)]) -> Vec<(&image::RgbImage, Vec<String>)> {
    v.iter().map(|(i, c)| (i, c.clone())).collect()
}
