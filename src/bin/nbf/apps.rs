//! The applications on the command line: `nbf render`, `nbf compare`,
//! `nbf bench` and `nbf animate`. The work is in `nbf::render`; this file
//! parses, prints the per-stage times and writes the files.

use std::path::{Path, PathBuf};
use std::time::Instant;

use nbf::kernels::Precision;
use nbf::metrics::Image;
use nbf::nn::models::Models;
use nbf::render::methods::{self, Budgets, LightCoefficients, MethodFrame, SgFit};
use nbf::render::{compare as cmp, figure, output, shading};
use nbf::scene::Scene;
use nbf::scene::precompute::{Latents, PrecomputeOptions, PrecomputeStats, Target};
use nbf::sphere::octahedral::SphericalMap;
use nbf::vk::{Context, ContextOptions};

/// Options every application command shares.
#[derive(clap::Args, Clone, Debug)]
pub struct CommonArgs {
    /// The object's material (not the ground's): a preset (diffuse, glossy, metal) and/or
    /// key=value pairs, e.g. "glossy,base=0.9:0.3:0.2,roughness=0.2". Default: the scene's own.
    #[arg(long)]
    pub material: Option<String>,
    /// The up axis of a mesh file: z (as nbf's scenes) or y (as most OBJ/PLY exporters).
    #[arg(long, default_value = "z", value_parser = ["y", "z"])]
    pub up: String,
    /// The camera: eye=x:y:z, target=x:y:z, fov=degrees (any of them, comma-separated);
    /// default: the scene's framing of its objects.
    #[arg(long)]
    pub camera: Option<String>,
    /// dpi (diffuse shading with shadows), tpi (glossy relighting from the fixed view), or
    /// auto (dpi when every material is diffuse).
    #[arg(long, default_value = "auto", value_parser = ["auto", "dpi", "tpi"])]
    pub app: String,
    /// A folder of trained weights instead of the shipped ones.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// How the neural method scales a light before encoding it: mean (one factor),
    /// per-channel (each channel to mean 1, each output channel scaled back), or
    /// weights (what the encoder's file records).
    #[arg(long, default_value = "weights", value_parser = ["weights", "mean", "per-channel"])]
    pub light_norm: String,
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

impl CommonArgs {
    pub fn cache_dir(&self) -> Option<PathBuf> {
        (!self.no_cache).then(|| {
            self.cache
                .clone()
                .unwrap_or_else(nbf::scene::precompute::default_cache_dir)
        })
    }

    pub fn models(&self) -> anyhow::Result<Models> {
        let mut m = match &self.weights {
            Some(d) => Models::load(d)?,
            None => Models::shipped()?,
        };
        if let Some(n) = nbf::nn::LightNorm::parse(&self.light_norm) {
            m.light_norm = n;
        }
        Ok(m)
    }

    /// Opens the scene, applies --material, warns about repairs, picks the application.
    pub fn scene(&self, spec: &str) -> anyhow::Result<(Scene, Target)> {
        let up = if self.up == "y" {
            nbf::scene::Up::Y
        } else {
            nbf::scene::Up::Z
        };
        let mut scene = Scene::open_up(spec, up)?;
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
        let app = match self.app.as_str() {
            "dpi" => Target::Dpi,
            "tpi" => Target::Tpi,
            _ => scene.app(),
        };
        // A baked folder fits its own scene and application only.
        if let Some(dir) = &self.weights {
            nbf::bake::check_baked_for(dir, &scene, app)?;
        }
        Ok((scene, app))
    }
}

/// What every application command sets up first.
struct Setup {
    w: u32,
    h: u32,
    ctx: Context,
    p: Precision,
    models: Models,
    /// The encoder's map resolution (lights are loaded at it).
    n: usize,
}

impl CommonArgs {
    /// `res` parsed (at least `min`×`min` pixels: 11 where DSSIM's window
    /// scores the frames), the device and its precision, the weights, and
    /// the output folder created.
    fn setup(
        &self,
        opts: &ContextOptions,
        requested: Option<Precision>,
        res: &str,
        min: u32,
        out: &Path,
    ) -> anyhow::Result<Setup> {
        let (w, h) = parse_res(res)?;
        if w < min || h < min {
            anyhow::bail!("--res {res}: DSSIM's 11x11 window needs at least {min}x{min} pixels");
        }
        let ctx = Context::new(opts)?;
        let p = Precision::select(ctx.caps(), requested)?;
        let models = self.models()?;
        let n = models.spec.encoder.map_size;
        create_dir(out)?;
        Ok(Setup {
            w,
            h,
            ctx,
            p,
            models,
            n,
        })
    }
}

/// A view's tracing pass (ground truth and basis coefficients) through the
/// view cache of `--cache` (none under `--no-cache`), saying when it was
/// read back or why a cached file was not used.
#[allow(clippy::too_many_arguments)]
fn traced_view(
    ctx: &nbf::vk::Context,
    scene: &nbf::scene::Scene,
    wh: (u32, u32),
    app: nbf::scene::precompute::Target,
    lights: &[&SphericalMap],
    b: &Budgets,
    fit: SgFit,
    common: &CommonArgs,
) -> anyhow::Result<methods::ViewCoefficients> {
    let (v, used) = nbf::render::view_cache::trace_view_coefficients_cached(
        ctx,
        scene,
        wh,
        app,
        lights,
        b,
        fit,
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
fn same_pixels(a: &[u32], b: &[u32]) -> anyhow::Result<()> {
    if a != b {
        anyhow::bail!("the precompute and the tracing pass saw different pixels");
    }
    Ok(())
}

pub fn app_name(t: Target) -> &'static str {
    match t {
        Target::Dpi => "dpi",
        Target::Tpi => "tpi",
    }
}

pub fn parse_res(res: &str) -> anyhow::Result<(u32, u32)> {
    res.split_once(['x', 'X'])
        .and_then(|(a, b)| Some((a.parse::<u32>().ok()?, b.parse::<u32>().ok()?)))
        .filter(|&(a, b)| a > 0 && b > 0)
        .ok_or_else(|| anyhow::anyhow!("--res {res:?}: expected WxH, e.g. 128x128"))
}

/// The light map of `--env` at the encoder's resolution.
pub fn load_light(env: &str, n: usize) -> anyhow::Result<SphericalMap> {
    if env == "builtin:sky" {
        return Ok(shading::builtin_sky(n));
    }
    // Three finite non-negative radiances "R,G,B".
    let rgb = |text: &str, form: &str| -> anyhow::Result<[f32; 3]> {
        let v: Vec<f32> = text
            .split(',')
            .map(|x| x.trim().parse::<f32>())
            .collect::<Result<_, _>>()
            .map_err(|_| anyhow::anyhow!("--env {env}: expected {form} (R,G,B: three numbers)"))?;
        if v.len() != 3 || v.iter().any(|x| !x.is_finite() || *x < 0.0) {
            anyhow::bail!("--env {env}: expected {form} with three finite non-negative radiances");
        }
        Ok([v[0], v[1], v[2]])
    };
    if let Some(text) = env.strip_prefix("builtin:uniform:") {
        let c = rgb(text, "builtin:uniform:R,G,B")?;
        if c.iter().all(|&x| x == 0.0) {
            anyhow::bail!("--env {env}: the light is black (all three radiances zero)");
        }
        return Ok(SphericalMap::from_fn(n, 1, |_| c));
    }
    if let Some(text) = env.strip_prefix("builtin:split:") {
        // One colour above the horizon (z > 0), another below: a light whose
        // colour varies across the sphere, not only its level.
        let form = "builtin:split:R,G,B:R,G,B (above the horizon, then below)";
        let (up, down) = text
            .split_once(':')
            .ok_or_else(|| anyhow::anyhow!("--env {env}: expected {form}"))?;
        let (up, down) = (rgb(up, form)?, rgb(down, form)?);
        if up.iter().chain(&down).all(|&x| x == 0.0) {
            anyhow::bail!("--env {env}: the light is black (every radiance zero)");
        }
        return Ok(SphericalMap::from_fn(n, 4, |d| {
            if d[2] > 0.0 { up } else { down }
        }));
    }
    let path = Path::new(env);
    let (eq, report) = nbf::sphere::envmap::load_equirect(path)?;
    if report.negative_clamped > 0 {
        eprintln!(
            "warning: {}: {} negative texel values clamped to 0",
            path.display(),
            report.negative_clamped
        );
    }
    Ok(eq.to_octahedral(n, 4))
}

/// `--rotate DEG`: the light's rotation about the up (z) axis.
pub fn light_rotation(deg: f32) -> nbf::sphere::rotation::Mat3 {
    nbf::sphere::rotation::axis_angle([0.0, 0.0, 1.0], deg.to_radians())
}

/// The rotation net's input for `--rotate DEG` (None: unrotated, the net is skipped).
pub fn light_r6(deg: f32) -> Option<[f32; 6]> {
    (deg != 0.0).then(|| nbf::sphere::rotation::to_r6(&light_rotation(deg)))
}

fn create_dir(d: &Path) -> anyhow::Result<()> {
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
    app: Target,
    (w, h): (u32, u32),
    c: &CommonArgs,
) -> anyhow::Result<NeuralView> {
    use nbf::kernels::encoder::Encoder;
    let encoder = Encoder::new(ctx, &models.spec.encoder, &models.encoder, p)?;
    let popts = PrecomputeOptions {
        width: w,
        height: h,
        target: app,
        batch: 64,
        quiet: c.quiet,
    };
    let tp = Instant::now();
    let (lat, stats, _) = nbf::scene::precompute::precompute_cached(
        ctx,
        scene,
        &encoder,
        &models.encoder,
        &popts,
        c.cache_dir().as_deref(),
    )?;
    warn_precompute(&stats);
    Ok(NeuralView {
        lat,
        stats,
        precompute_s: tp.elapsed().as_secs_f64(),
    })
}

/// One timed neural frame: the light encoded, a warm-up frame (lavapipe
/// compiles pipelines on first use), then the timed frame (the rotation
/// net rerun for it when `r6` is some).
pub struct NeuralFrame {
    pub encode_ms: f64,
    pub rgb: shading::PixelValues,
    pub times: shading::FrameTimes,
    pub wall_ms: f64,
}

pub fn neural_frame(
    ctx: &Context,
    p: Precision,
    models: &Models,
    lat: &Latents,
    light: &SphericalMap,
    r6: Option<[f32; 6]>,
) -> anyhow::Result<NeuralFrame> {
    let mut r = shading::NeuralShading::new(ctx, models, lat, p)?;
    let encode_ms = r.set_light(ctx, light)?;
    r.frame(ctx, r6)?;
    r.forget_rotation();
    let tf = Instant::now();
    let (rgb, times) = r.frame(ctx, r6)?;
    Ok(NeuralFrame {
        encode_ms,
        rgb,
        times,
        wall_ms: tf.elapsed().as_secs_f64() * 1e3,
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

fn print_precompute(v: &NeuralView) {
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

fn print_neural_stages(f: &NeuralFrame, pixels: usize, rotated: bool, app: Target) {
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
        app_name(app).to_uppercase(),
        t.per_pixel,
        t.per_pixel * 1e6 / pixels.max(1) as f64
    );
    println!(
        "  frame: {:.3} ms device ({:.1} ms wall, readback included)",
        t.rotation + t.light_term + t.per_pixel,
        f.wall_ms
    );
}

/// `nbf render`.
#[derive(clap::Args)]
pub struct RenderArgs {
    /// builtin:teapot, builtin:glossy, builtin:sphere, builtin:box, or an .obj/.ply mesh.
    #[arg(long, default_value = "builtin:teapot")]
    pub scene: String,
    /// An equirectangular .exr/.hdr environment map, builtin:sky,
    /// builtin:uniform:R,G,B (the same radiance from every direction), or
    /// builtin:split:R,G,B:R,G,B (one radiance above the horizon, one below).
    #[arg(long, default_value = "builtin:sky")]
    pub env: String,
    /// neural, sh, wavelet, sg (at 64 numbers per channel), gt, or both (neural and gt,
    /// with the DSSIM of neural against gt).
    #[arg(long, default_value = "both", value_parser = ["neural", "sh", "wavelet", "sg", "gt", "both"])]
    pub method: String,
    /// Light rotation about the up (z) axis in degrees: the rotation net in latent space
    /// (SH and SG rotate exactly, the wavelets and the ground truth rotate the map).
    #[arg(long, default_value_t = 0.0)]
    pub rotate: f32,
    #[arg(long, default_value = "128x128")]
    pub res: String,
    /// Output folder.
    #[arg(long, default_value = "out")]
    pub out: std::path::PathBuf,
    #[command(flatten)]
    pub common: CommonArgs,
}

pub fn render(
    opts: &ContextOptions,
    requested: Option<Precision>,
    a: RenderArgs,
) -> anyhow::Result<()> {
    let t0 = Instant::now();
    let (scene, app) = a.common.scene(&a.scene)?;
    let Setup {
        w,
        h,
        ctx,
        p,
        models,
        n,
    } = a.common.setup(opts, requested, &a.res, 1, &a.out)?;
    let light = load_light(&a.env, n)?;
    let rot = light_rotation(a.rotate);
    let r6 = light_r6(a.rotate);
    println!(
        "nbf render: {} ({} triangles) under {}{}, {w}x{h}, {}, {} on {} ({:?})",
        scene.name,
        scene.mesh.triangles.len(),
        a.env,
        if a.rotate != 0.0 {
            format!(" rotated {}° about z", a.rotate)
        } else {
            String::new()
        },
        app_name(app).to_uppercase(),
        a.method,
        ctx.caps().device_name,
        p
    );
    let lit = if a.rotate != 0.0 {
        light.rotated(&rot, 2)
    } else {
        light.clone()
    };
    let mut images: Vec<(String, Image)> = Vec::new();
    if a.method == "neural" || a.method == "both" {
        let v = neural_view(&ctx, p, &models, &scene, app, (w, h), &a.common)?;
        print_precompute(&v);
        let f = neural_frame(&ctx, p, &models, &v.lat, &light, r6)?;
        print_neural_stages(&f, v.lat.index.len(), r6.is_some(), app);
        images.push((
            "neural".into(),
            shading::to_image(w, h, &v.lat.index, &f.rgb),
        ));
    }
    if matches!(a.method.as_str(), "sh" | "wavelet" | "sg") {
        let mut b = Budgets::equal_storage();
        b.sh_degrees.retain(|_| a.method == "sh");
        b.haar_details.retain(|_| a.method == "wavelet");
        b.sg_lobes.retain(|_| a.method == "sg");
        let fit = SgFit::default();
        let tc = Instant::now();
        let v = traced_view(&ctx, &scene, (w, h), app, &[&lit], &b, fit, &a.common)?;
        println!(
            "  precompute: {} valid pixels, maps traced and projected ({:.2} s)",
            v.pixels(),
            tc.elapsed().as_secs_f64()
        );
        let tl = Instant::now();
        // The light projected once (SH and SG rotate exactly; the
        // wavelets re-project the rotated map).
        let lc = LightCoefficients::new(&light, &b, fit);
        let lr = lc.rotated((a.rotate != 0.0).then_some((&rot, &lit)));
        let (lsh, lsg, lhaar) = (lr.sh, lr.sg, lr.haar);
        println!(
            "  light projection (once per light, CPU) {:.1} ms",
            tl.elapsed().as_secs_f64() * 1e3
        );
        let f = match a.method.as_str() {
            "sh" => methods::sh_frame(
                &ctx,
                &v,
                lsh.as_ref().expect("sh"),
                lc.scale,
                methods::SH_DEGREE,
                p,
            )?,
            "wavelet" => methods::wavelet_frame(
                &ctx,
                &v,
                lhaar.as_ref().expect("haar"),
                lc.scale,
                methods::HAAR_DETAILS,
                p,
            )?,
            _ => methods::sg_frame(&ctx, &v, &lsg[0], lc.scale, 0, p)?,
        };
        println!(
            "  frame ({}, {}): {:.3} ms {}",
            f.method,
            f.config,
            f.ms,
            if f.device {
                "device (timestamps)"
            } else {
                "CPU (wall clock; no device kernel)"
            }
        );
        images.push((a.method.clone(), cmp::frame_image(&v, &f.rgb)));
    }
    if a.method == "gt" || a.method == "both" {
        let tg = Instant::now();
        let (index, mut vals) = shading::ground_truth(&ctx, &scene, w, h, app, &[&lit], 64)?;
        println!(
            "  ground truth: {} pixels x {} texels quadrature ({:.2} s)",
            index.len(),
            n * n,
            tg.elapsed().as_secs_f64()
        );
        images.push((
            "gt".into(),
            shading::to_image(w, h, &index, &vals.remove(0)),
        ));
    }
    // One exposure for every image (the ground truth's when there is one).
    let e = output::auto_exposure(&images.last().expect("a method ran").1);
    let mut tonemap_ms = 0.0;
    for (name, img) in &images {
        let exr = a.out.join(format!("render-{name}.exr"));
        let png = a.out.join(format!("render-{name}.png"));
        output::write_exr(&exr, img)?;
        let tt = Instant::now();
        let rgb8 = output::to_rgb8(img, e);
        tonemap_ms += tt.elapsed().as_secs_f64() * 1e3;
        output::write_rgb8_png(&png, &rgb8)?;
        println!("  wrote {} and {}", exr.display(), png.display());
    }
    println!("  tonemap (CPU) {tonemap_ms:.2} ms");
    if let [(_, nimg), (_, gimg)] = &images[..] {
        let s = cmp::score(nimg, gimg, e);
        println!(
            "  neural vs ground truth: DSSIM {:.4}, relative L1 {:.4}, PSNR {:.2} dB",
            s.dssim, s.rel_l1, s.psnr
        );
    }
    println!("done in {:.1} s", t0.elapsed().as_secs_f64());
    check_validation(&ctx)
}

/// The neural frame of a view as a [`MethodFrame`] (its time: light term +
/// per-pixel MLP, what a frame costs under an unrotated light).
fn neural_method(f: &NeuralFrame, models: &Models, p: Precision) -> MethodFrame {
    MethodFrame {
        method: "neural",
        config: format!("{p:?}"),
        storage_floats: models.spec.latent / 3,
        rgb: f.rgb.clone(),
        ms: f.times.light_term + f.times.per_pixel,
        device: true,
        saturated: 0,
    }
}

pub const CSV_HEADER: &str = "method,app,storage_floats,dssim,rel_l1,psnr,ms_per_frame,weights,rotate_deg,mean_r,mean_g,mean_b";

/// A CSV field: quoted when it holds a comma, a quote or a line break.
fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// `nbf compare`.
#[derive(clap::Args)]
pub struct CompareArgs {
    #[arg(long, default_value = "builtin:teapot")]
    pub scene: String,
    /// An equirectangular .exr/.hdr environment map, builtin:sky,
    /// builtin:uniform:R,G,B (the same radiance from every direction), or
    /// builtin:split:R,G,B:R,G,B (one radiance above the horizon, one below).
    #[arg(long, default_value = "builtin:sky")]
    pub env: String,
    #[arg(long, default_value = "128x128")]
    pub res: String,
    #[arg(long, default_value = "out/compare")]
    pub out: std::path::PathBuf,
    /// Light rotation about the up (z) axis in degrees, each method by its own rule: the
    /// rotation net in latent space (neural), exact coefficient rotation (SH, SG), the map
    /// rotated and re-projected (wavelet) or rotated (ground truth).
    #[arg(long, default_value_t = 0.0)]
    pub rotate: f32,
    #[command(flatten)]
    pub common: CommonArgs,
}

pub fn compare(
    opts: &ContextOptions,
    requested: Option<Precision>,
    a: CompareArgs,
) -> anyhow::Result<()> {
    let t0 = Instant::now();
    let (scene, app) = a.common.scene(&a.scene)?;
    let Setup {
        w,
        h,
        ctx,
        p,
        models,
        n,
    } = a.common.setup(opts, requested, &a.res, 11, &a.out)?;
    let light = load_light(&a.env, n)?;
    let an = app_name(app);
    let weights = a
        .common
        .weights
        .as_ref()
        .map_or("shipped".to_string(), |d| d.display().to_string());
    println!(
        "nbf compare: {} under {}{}, {w}x{h}, {}, 64 numbers per channel, weights {weights}, on {} ({p:?})",
        scene.name,
        a.env,
        if a.rotate != 0.0 {
            format!(" rotated {}° about z", a.rotate)
        } else {
            String::new()
        },
        an.to_uppercase(),
        ctx.caps().device_name
    );
    let rot = light_rotation(a.rotate);
    let r6 = light_r6(a.rotate);
    let lit = if a.rotate != 0.0 {
        light.rotated(&rot, 2)
    } else {
        light.clone()
    };
    let nv = neural_view(&ctx, p, &models, &scene, app, (w, h), &a.common)?;
    print_precompute(&nv);
    let nf = neural_frame(&ctx, p, &models, &nv.lat, &light, r6)?;
    print_neural_stages(&nf, nv.lat.index.len(), r6.is_some(), app);
    let b = Budgets::equal_storage();
    let fit = SgFit::default();
    let tc = Instant::now();
    let v = traced_view(&ctx, &scene, (w, h), app, &[&lit], &b, fit, &a.common)?;
    println!(
        "  traced {} pixels' maps once for GT, SH, wavelet and SG ({:.1} s)",
        v.pixels(),
        tc.elapsed().as_secs_f64()
    );
    same_pixels(&v.index, &nv.lat.index)?;
    // The light projected once, unrotated; SH and SG rotate their
    // coefficients exactly, the wavelets re-project the rotated map.
    let lc = LightCoefficients::new(&light, &b, fit);
    let lr = lc.rotated((a.rotate != 0.0).then_some((&rot, &lit)));
    let (lsh, lsg, lhaar) = (lr.sh, lr.sg, lr.haar);
    let frames = vec![
        neural_method(&nf, &models, p),
        methods::sh_frame(
            &ctx,
            &v,
            lsh.as_ref().expect("sh"),
            lc.scale,
            methods::SH_DEGREE,
            p,
        )?,
        methods::wavelet_frame(
            &ctx,
            &v,
            lhaar.as_ref().expect("haar"),
            lc.scale,
            methods::HAAR_DETAILS,
            p,
        )?,
        methods::sg_frame(&ctx, &v, &lsg[0], lc.scale, 0, p)?,
    ];
    let gt = cmp::frame_image(&v, &v.gt[0]);
    let e = output::auto_exposure(&gt);
    let mean = |img: &Image| {
        let mut m = [0f64; 3];
        for &i in &v.index {
            for (acc, &x) in m.iter_mut().zip(&img.rgb[i as usize]) {
                *acc += x as f64;
            }
        }
        m.map(|x| x / v.index.len().max(1) as f64)
    };
    let g_mean = mean(&gt);
    let wq = csv_field(&weights);
    let mut csv = format!("{CSV_HEADER}\n");
    csv += &format!(
        "gt,{an},{},0,0,inf,,{wq},{},{:.6},{:.6},{:.6}\n",
        n * n,
        a.rotate,
        g_mean[0],
        g_mean[1],
        g_mean[2]
    );
    let mut tonemap_ms = 0.0;
    let mut tonemap = |img: &Image| {
        let t = Instant::now();
        let out = output::to_rgb8(img, e);
        tonemap_ms += t.elapsed().as_secs_f64() * 1e3;
        out
    };
    let mut panels = vec![(
        tonemap(&gt),
        vec!["ground truth".to_string(), format!("{n}x{n} map")],
    )];
    let mut heat = vec![(cmp::error_map(&gt, &gt), vec!["|error| / mean".to_string()])];
    println!(
        "\n| method | storage/ch | DSSIM | rel. L1 | PSNR dB | ms/frame | mean R, G, B (GT {:.4}, {:.4}, {:.4}) |",
        g_mean[0], g_mean[1], g_mean[2]
    );
    println!("|---|---|---|---|---|---|---|");
    for f in &frames {
        let img = cmp::frame_image(&v, &f.rgb);
        let s = cmp::score(&img, &gt, e);
        let m = mean(&img);
        let on = if f.device { "" } else { " (CPU)" };
        println!(
            "| {} ({}) | {} | {:.4} | {:.4} | {:.2} | {:.3}{on} | {:.4}, {:.4}, {:.4} |",
            f.method, f.config, f.storage_floats, s.dssim, s.rel_l1, s.psnr, f.ms, m[0], m[1], m[2]
        );
        csv += &format!(
            "{},{an},{},{},{},{},{},{wq},{},{:.6},{:.6},{:.6}\n",
            f.method, f.storage_floats, s.dssim, s.rel_l1, s.psnr, f.ms, a.rotate, m[0], m[1], m[2]
        );
        output::write_exr(&a.out.join(format!("{}.exr", f.method)), &img)?;
        panels.push((
            tonemap(&img),
            vec![
                f.method.to_string(),
                format!("DSSIM {:.4}", s.dssim),
                format!("{:.2} ms{on}", f.ms),
            ],
        ));
        heat.push((cmp::error_map(&img, &gt), vec![f.method.to_string()]));
    }
    output::write_exr(&a.out.join("gt.exr"), &gt)?;
    println!(
        "  tonemap (CPU) {tonemap_ms:.2} ms for {} frames",
        frames.len() + 1
    );
    let grid = figure::panel_row(&refs(&panels), 256);
    let hgrid = figure::panel_row(&refs(&heat), 256);
    let g = a.out.join("compare.png");
    output::write_rgb8_png(&g, &grid)?;
    let hm = a.out.join("errors.png");
    output::write_rgb8_png(&hm, &hgrid)?;
    let mp = a.out.join("metrics.csv");
    output::write_text(&mp, &csv)?;
    println!(
        "\nwrote {}, {}, {} and the EXRs in {:.1} s",
        g.display(),
        hm.display(),
        mp.display(),
        t0.elapsed().as_secs_f64()
    );
    check_validation(&ctx)
}

fn refs(v: &[(image::RgbImage, Vec<String>)]) -> Vec<(&image::RgbImage, Vec<String>)> {
    v.iter().map(|(i, c)| (i, c.clone())).collect()
}

/// `nbf bench`.
#[derive(clap::Args)]
pub struct BenchArgs {
    /// Scenes (repeat the option for several).
    #[arg(long = "scene", default_value = "builtin:teapot")]
    pub scenes: Vec<String>,
    /// Lights (repeat for several): .exr/.hdr files or builtin:sky.
    #[arg(long = "env", default_value = "builtin:sky")]
    pub envs: Vec<String>,
    /// Each light also rotated about z by 360/K degree steps (K in all; 1: unrotated only).
    #[arg(long, default_value_t = 2)]
    pub rotations: usize,
    #[arg(long, default_value = "64x64")]
    pub res: String,
    #[arg(long, default_value = "out/bench")]
    pub out: std::path::PathBuf,
    /// Storage multipliers of 64 numbers per channel.
    #[arg(long, value_delimiter = ',', default_value = "1,2,4,8,16,40")]
    pub scales: Vec<f64>,
    /// Largest SG lobe count (the per-pixel fits grow with it).
    #[arg(long, default_value_t = 64)]
    pub sg_max: usize,
    /// Largest SH degree for TPI (the Gaunt product grows as (L+1)^4 per pixel).
    #[arg(long, default_value_t = 15)]
    pub tpi_sh_max: usize,
    #[command(flatten)]
    pub common: CommonArgs,
}

/// The budgets of a sweep: storage 64·s per channel for each scale s
/// (SH degree ⌊√(64s)⌋ − 1, wavelet details (64s − 1)/2, SG lobes 16s up
/// to `sg_max`; TPI's SH up to degree `tpi_sh_max`: its Gaunt product
/// grows as (L+1)⁴ per pixel).
fn sweep_budgets(
    scales: &[f64],
    app: Target,
    sg_max: usize,
    tpi_sh_max: usize,
    n: usize,
) -> Budgets {
    let mut b = Budgets {
        sh_degrees: Vec::new(),
        haar_details: Vec::new(),
        sg_lobes: Vec::new(),
    };
    let push = |v: &mut Vec<usize>, x: usize| {
        if !v.contains(&x) {
            v.push(x);
        }
    };
    for &s in scales {
        let t = (64.0 * s).round().max(4.0) as usize;
        let l = ((t as f64).sqrt().floor() as usize)
            .saturating_sub(1)
            .max(1);
        if app == Target::Dpi || l <= tpi_sh_max {
            push(&mut b.sh_degrees, l);
        }
        push(&mut b.haar_details, ((t - 1) / 2).clamp(1, n * n - 1));
        let j = (t / 4).max(1);
        if j <= sg_max {
            push(&mut b.sg_lobes, j);
        }
    }
    b
}

pub fn bench(
    opts: &ContextOptions,
    requested: Option<Precision>,
    a: BenchArgs,
) -> anyhow::Result<()> {
    use nbf::render::bench::{self as bn, BenchRow};
    use nbf::render::plot;
    let t0 = Instant::now();
    if a.scales.is_empty() || a.scales.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
        anyhow::bail!("--scales: positive storage multipliers, e.g. 1,2,4,8,16,40");
    }
    let Setup {
        w,
        h,
        ctx,
        p,
        models,
        n,
    } = a.common.setup(opts, requested, &a.res, 11, &a.out)?;
    let lights: Vec<(String, SphericalMap)> = a
        .envs
        .iter()
        .map(|e| Ok((e.clone(), load_light(e, n)?)))
        .collect::<anyhow::Result<_>>()?;
    let rotations = a.rotations.max(1);
    let mut precisions = vec![p];
    if p != Precision::F32 {
        precisions.push(Precision::F32);
    }
    println!(
        "nbf bench: {} scene(s) x {} light(s) x {rotations} rotation(s), {w}x{h}, storage x{:?} of 64 per channel, on {} ({p:?})",
        a.scenes.len(),
        lights.len(),
        a.scales,
        ctx.caps().device_name
    );
    let fit = SgFit::default();
    // One application per sweep: its table and plot compare like with like.
    let mut scenes = Vec::new();
    for spec in &a.scenes {
        scenes.push(a.common.scene(spec)?);
    }
    if let Some((s, t)) = scenes.iter().find(|s| s.1 != scenes[0].1) {
        anyhow::bail!(
            "bench one application at a time: {} is {}, {} is {} (pass --app dpi or --app tpi)",
            scenes[0].0.name,
            app_name(scenes[0].1).to_uppercase(),
            s.name,
            app_name(*t).to_uppercase()
        );
    }
    let mut rows: Vec<BenchRow> = Vec::new();
    for (scene, app) in scenes {
        let an = app_name(app);
        let b = sweep_budgets(&a.scales, app, a.sg_max, a.tpi_sh_max, n);
        println!(
            "\n{} ({}): SH degrees {:?}, wavelet details {:?}, SG lobes {:?}",
            scene.name,
            an.to_uppercase(),
            b.sh_degrees,
            b.haar_details,
            b.sg_lobes
        );
        let nv = neural_view(&ctx, p, &models, &scene, app, (w, h), &a.common)?;
        print_precompute(&nv);
        // Every light under every rotation, for the ground truth.
        let mut variants: Vec<(usize, f32, SphericalMap)> = Vec::new();
        for (li, (_, l)) in lights.iter().enumerate() {
            for r in 0..rotations {
                let deg = 360.0 * r as f32 / rotations as f32;
                let m = if deg == 0.0 {
                    l.clone()
                } else {
                    l.rotated(&light_rotation(deg), 2)
                };
                variants.push((li, deg, m));
            }
        }
        let refs: Vec<&SphericalMap> = variants.iter().map(|v| &v.2).collect();
        let tc = Instant::now();
        let v = traced_view(&ctx, &scene, (w, h), app, &refs, &b, fit, &a.common)?;
        println!(
            "  traced {} pixels once: GT under {} lights, SH to degree {}, {} wavelet details, SG fits ({:.1} s)",
            v.pixels(),
            refs.len(),
            b.sh_degrees.iter().max().unwrap_or(&0),
            b.haar_details.iter().max().unwrap_or(&0),
            tc.elapsed().as_secs_f64()
        );
        same_pixels(&v.index, &nv.lat.index)?;
        let mut nets: Vec<shading::NeuralShading> = precisions
            .iter()
            .map(|&q| shading::NeuralShading::new(&ctx, &models, &nv.lat, q))
            .collect::<nbf::error::Result<_>>()?;
        let mut lc_cache: Option<(usize, LightCoefficients)> = None;
        for (vi, (li, deg, rotated)) in variants.iter().enumerate() {
            let (lname, light) = &lights[*li];
            if lc_cache.as_ref().is_none_or(|c| c.0 != *li) {
                let tl = Instant::now();
                lc_cache = Some((*li, LightCoefficients::new(light, &b, fit)));
                for net in nets.iter_mut() {
                    net.set_light(&ctx, light)?;
                }
                println!(
                    "  {lname}: light projected and encoded ({:.1} s)",
                    tl.elapsed().as_secs_f64()
                );
            }
            let lc = &lc_cache.as_ref().expect("set above").1;
            let rot = light_rotation(*deg);
            let r6 = light_r6(*deg);
            let gt = cmp::frame_image(&v, &v.gt[vi]);
            let e = output::auto_exposure(&gt);
            let mut frames: Vec<MethodFrame> = Vec::new();
            for net in nets.iter_mut() {
                // Warm-up (pipelines compile on first use), then the timed frame.
                net.forget_rotation();
                net.frame(&ctx, r6)?;
                net.forget_rotation();
                let (rgb, t) = net.frame(&ctx, r6)?;
                println!(
                    "    neural {:?}: rotation net {:.3} ms, light term {:.3} ms, per-pixel MLP {:.3} ms (device)",
                    net.precision(),
                    t.rotation,
                    t.light_term,
                    t.per_pixel
                );
                frames.push(MethodFrame {
                    method: "neural",
                    config: format!("{:?}", net.precision()),
                    storage_floats: models.spec.latent / 3,
                    rgb,
                    ms: t.light_term + t.per_pixel,
                    device: true,
                    saturated: net.take_saturated(&ctx)?,
                });
            }
            let (lsh, lsg) = if *deg != 0.0 {
                (lc.rotated_sh(&rot), lc.rotated_sg(&rot))
            } else {
                (lc.sh.clone(), lc.sg.clone())
            };
            if let Some(lsh) = &lsh {
                for &l in &b.sh_degrees {
                    frames.push(methods::sh_frame(&ctx, &v, lsh, lc.scale, l, p)?);
                }
            }
            let lhaar = if *deg != 0.0 {
                lc.project_haar(rotated)
            } else {
                lc.haar.clone().expect("haar budgets")
            };
            for &k in &b.haar_details {
                frames.push(methods::wavelet_frame(&ctx, &v, &lhaar, lc.scale, k, p)?);
            }
            for (j, l) in lsg.iter().enumerate() {
                frames.push(methods::sg_frame(&ctx, &v, l, lc.scale, j, p)?);
            }
            for f in frames {
                let s = cmp::score(&cmp::frame_image(&v, &f.rgb), &gt, e);
                rows.push(BenchRow {
                    method: f.method,
                    config: f.config,
                    app: an,
                    storage_floats: f.storage_floats,
                    scene: scene.name.clone(),
                    light: lname.clone(),
                    rotation_deg: *deg,
                    dssim: s.dssim,
                    rel_l1: s.rel_l1,
                    psnr: s.psnr,
                    ms: f.ms,
                    device: f.device,
                });
            }
            println!("    rotated {deg:5.1}°: {} frames scored", rows.len());
        }
    }
    // CSV, table, Pareto plot.
    let mut csv = format!("{}\n", bn::CSV_HEADER);
    for r in &rows {
        csv += &r.csv();
        csv.push('\n');
    }
    let csv_path = a.out.join("bench.csv");
    output::write_text(&csv_path, &csv)?;
    let sum = bn::summarize(&rows);
    let neural_ref = sum
        .iter()
        .find(|s| s.method == "neural" && s.config == format!("{p:?}"))
        .map(|s| s.mean_dssim)
        .unwrap_or(f64::NAN);
    let mut table = String::from(
        "| method | budget | storage/ch | x neural | mean DSSIM | mean rel. L1 | median ms/frame | timed on | frames |\n|---|---|---|---|---|---|---|---|---|\n",
    );
    for s in &sum {
        table += &format!(
            "| {} | {} | {} | {:.1} | {:.4} | {:.4} | {:.3} | {} | {} |\n",
            s.method,
            s.config,
            s.storage_floats,
            s.storage_floats as f64 / (models.spec.latent / 3) as f64,
            s.mean_dssim,
            s.mean_rel_l1,
            s.median_ms,
            if s.device { "device" } else { "CPU" },
            s.frames
        );
    }
    table += &format!(
        "\nstorage each basis needs to match neural ({p:?}, mean DSSIM {neural_ref:.4}), per channel (neural: 64):\n"
    );
    for m in ["sh", "wavelet", "sg"] {
        let pts: Vec<(usize, f64)> = sum
            .iter()
            .filter(|s| s.method == m)
            .map(|s| (s.storage_floats, s.mean_dssim))
            .collect();
        if pts.is_empty() {
            continue;
        }
        let max = pts.iter().map(|q| q.0).max().unwrap_or(0);
        let best = pts.iter().map(|q| q.1).fold(f64::MAX, f64::min);
        table += &match bn::storage_to_match(&pts, neural_ref) {
            Some(st) => format!(
                "- {m}: {st:.0} numbers ({:.1}x)\n",
                st / (models.spec.latent / 3) as f64
            ),
            None => format!(
                "- {m}: not reached up to {max} numbers ({:.1}x; best mean DSSIM {best:.4})\n",
                max as f64 / (models.spec.latent / 3) as f64
            ),
        };
    }
    println!("\n{table}");
    output::write_text(&a.out.join("bench.md"), &table)?;
    let mut series: Vec<plot::Series> = Vec::new();
    let mut storage_series: Vec<plot::Series> = Vec::new();
    for (m, label) in [
        ("neural", None),
        ("sh", Some("sh")),
        ("wavelet", Some("wavelet")),
        ("sg", Some("sg")),
    ] {
        let mut groups: Vec<(String, Vec<&bn::Summary>)> = Vec::new();
        for s in sum.iter().filter(|s| s.method == m) {
            let name = label.map_or(format!("neural {}", s.config), String::from);
            match groups.iter_mut().find(|g| g.0 == name) {
                Some(g) => g.1.push(s),
                None => groups.push((name, vec![s])),
            }
        }
        for (name, g) in groups {
            let color = plot::method_color(&name);
            series.push(plot::Series {
                name: name.clone(),
                color,
                points: g.iter().map(|s| (s.median_ms, s.mean_dssim)).collect(),
            });
            storage_series.push(plot::Series {
                name,
                color,
                points: g
                    .iter()
                    .map(|s| (s.storage_floats as f64, s.mean_dssim))
                    .collect(),
            });
        }
    }
    let c1 = plot::chart(
        &series,
        &plot::Axes {
            title: "run time against error (each point: one budget)",
            x_label: "median ms per frame",
            y_label: "mean DSSIM vs GT",
            log_x: true,
            log_y: true,
        },
    )?;
    let c2 = plot::chart(
        &storage_series,
        &plot::Axes {
            title: "storage against error",
            x_label: "numbers per channel",
            y_label: "mean DSSIM vs GT",
            log_x: true,
            log_y: true,
        },
    )?;
    let png = a.out.join("pareto.png");
    output::write_rgb8_png(&png, &plot::hstack(&[c1, c2]))?;
    println!(
        "wrote {}, {}, {} in {:.1} s",
        csv_path.display(),
        a.out.join("bench.md").display(),
        png.display(),
        t0.elapsed().as_secs_f64()
    );
    check_validation(&ctx)
}

/// `nbf animate`.
#[derive(clap::Args)]
pub struct AnimateArgs {
    #[arg(long, default_value = "builtin:teapot")]
    pub scene: String,
    #[arg(long, default_value = "builtin:sky")]
    pub env: String,
    #[arg(long, default_value_t = 24)]
    pub frames: usize,
    /// The total rotation over the animation (the last frame stops one step short).
    #[arg(long, default_value_t = 360.0)]
    pub degrees: f32,
    #[arg(long, default_value = "64x64")]
    pub res: String,
    /// Methods besides the ground truth.
    #[arg(long, value_delimiter = ',', default_value = "neural,sh,wavelet,sg")]
    pub methods: Vec<String>,
    #[arg(long, default_value = "out/animate")]
    pub out: std::path::PathBuf,
    #[command(flatten)]
    pub common: CommonArgs,
}

pub fn animate(
    opts: &ContextOptions,
    requested: Option<Precision>,
    a: AnimateArgs,
) -> anyhow::Result<()> {
    use nbf::render::bench::stability;
    use nbf::render::plot;
    let t0 = Instant::now();
    if a.frames < 2 {
        anyhow::bail!(
            "--frames {}: an animation needs at least 2 frames",
            a.frames
        );
    }
    for m in &a.methods {
        if !["neural", "sh", "wavelet", "sg"].contains(&m.as_str()) {
            anyhow::bail!("--methods: {m:?} is not one of neural, sh, wavelet, sg");
        }
    }
    let (scene, app) = a.common.scene(&a.scene)?;
    let Setup {
        w,
        h,
        ctx,
        p,
        models,
        n,
    } = a.common.setup(opts, requested, &a.res, 11, &a.out)?;
    let light = load_light(&a.env, n)?;
    let f_n = a.frames;
    let degs: Vec<f32> = (0..f_n)
        .map(|f| a.degrees * f as f32 / f_n as f32)
        .collect();
    println!(
        "nbf animate: {} under {} rotating {}° about z over {f_n} frames, {w}x{h}, {}, on {} ({p:?})",
        scene.name,
        a.env,
        a.degrees,
        app_name(app).to_uppercase(),
        ctx.caps().device_name
    );
    let want = |m: &str| a.methods.iter().any(|x| x == m);
    let mut b = Budgets::equal_storage();
    b.sh_degrees.retain(|_| want("sh"));
    b.haar_details.retain(|_| want("wavelet"));
    b.sg_lobes.retain(|_| want("sg"));
    let fit = SgFit::default();
    let rotated: Vec<SphericalMap> = degs
        .iter()
        .map(|&d| {
            if d == 0.0 {
                light.clone()
            } else {
                light.rotated(&light_rotation(d), 2)
            }
        })
        .collect();
    let refs: Vec<&SphericalMap> = rotated.iter().collect();
    let tc = Instant::now();
    let v = traced_view(&ctx, &scene, (w, h), app, &refs, &b, fit, &a.common)?;
    println!(
        "  traced {} pixels once: GT under {f_n} rotations and the classical coefficients ({:.1} s)",
        v.pixels(),
        tc.elapsed().as_secs_f64()
    );
    let lc = LightCoefficients::new(&light, &b, fit);
    // Per method: its frames (per valid pixel), per-frame ms.
    let mut runs: Vec<(String, Vec<shading::PixelValues>, Vec<f64>)> = Vec::new();
    if want("neural") {
        let nv = neural_view(&ctx, p, &models, &scene, app, (w, h), &a.common)?;
        print_precompute(&nv);
        same_pixels(&v.index, &nv.lat.index)?;
        let mut r = shading::NeuralShading::new(&ctx, &models, &nv.lat, p)?;
        r.set_light(&ctx, &light)?;
        let r6 = |d: f32| Some(nbf::sphere::rotation::to_r6(&light_rotation(d)));
        r.frame(&ctx, r6(1.0))?; // warm-up: pipelines compile on first use
        let (mut fr, mut ms, mut stages) = (Vec::new(), Vec::new(), Vec::new());
        for &d in &degs {
            // The rotation net every frame, frame 0 (identity) included: the
            // light moves every frame, and skipping the net at 0° would make
            // a jump of the net's own error between frames 0 and 1.
            let (rgb, t) = r.frame(&ctx, r6(d))?;
            fr.push(rgb);
            ms.push(t.rotation + t.light_term + t.per_pixel);
            stages.push([t.rotation, t.light_term, t.per_pixel]);
        }
        let med = |k: usize| {
            let mut v: Vec<f64> = stages.iter().map(|s| s[k]).collect();
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        println!(
            "  neural per frame, median (device): rotation net {:.3} ms, light term {:.3} ms, per-pixel MLP {:.3} ms",
            med(0),
            med(1),
            med(2)
        );
        runs.push(("neural".into(), fr, ms));
    }
    for m in ["sh", "wavelet", "sg"] {
        if !want(m) {
            continue;
        }
        let (mut fr, mut ms) = (Vec::new(), Vec::new());
        for (k, &d) in degs.iter().enumerate() {
            let rot = light_rotation(d);
            let f = match m {
                "sh" => {
                    let l = lc.rotated_sh(&rot).expect("sh budget");
                    methods::sh_frame(&ctx, &v, &l, lc.scale, methods::SH_DEGREE, p)?
                }
                // The wavelets cannot rotate their coefficients: the
                // rotated map is projected and truncated again per frame.
                "wavelet" => methods::wavelet_frame(
                    &ctx,
                    &v,
                    &lc.project_haar(&rotated[k]),
                    lc.scale,
                    methods::HAAR_DETAILS,
                    p,
                )?,
                _ => methods::sg_frame(&ctx, &v, &lc.rotated_sg(&rot)[0], lc.scale, 0, p)?,
            };
            fr.push(f.rgb);
            ms.push(f.ms);
        }
        runs.push((m.into(), fr, ms));
    }
    runs.push(("gt".into(), v.gt.clone(), vec![f64::NAN; f_n]));
    // Frames: one exposure for the whole animation (the GT's first frame).
    let e = output::auto_exposure(&cmp::frame_image(&v, &v.gt[0]));
    let mut tonemap_ms = 0.0;
    for (m, fr, _) in &runs {
        let dir = a.out.join(m);
        create_dir(&dir)?;
        for (k, rgb) in fr.iter().enumerate() {
            let tt = Instant::now();
            let img = output::to_rgb8(&cmp::frame_image(&v, rgb), e);
            tonemap_ms += tt.elapsed().as_secs_f64() * 1e3;
            output::write_rgb8_png(&dir.join(format!("frame_{k:03}.png")), &img)?;
        }
    }
    // Stability table and figure.
    println!(
        "\n| method | mean DSSIM | mean frame-to-frame change | GT's | temporal error | median ms/frame |"
    );
    println!("|---|---|---|---|---|---|");
    let mut series = Vec::new();
    let mut csv = String::from("method,frame,change,gt_change,dssim,ms\n");
    for (m, fr, ms) in &runs {
        let st = stability(fr, &v.gt);
        let dssim: Vec<f64> = fr
            .iter()
            .zip(&v.gt)
            .map(|(x, g)| {
                let gi = cmp::frame_image(&v, g);
                let ge = output::auto_exposure(&gi);
                cmp::score(&cmp::frame_image(&v, x), &gi, ge).dssim
            })
            .collect();
        let mut sorted: Vec<f64> = ms.iter().copied().filter(|x| x.is_finite()).collect();
        sorted.sort_by(f64::total_cmp);
        let med = sorted.get(sorted.len() / 2).copied().unwrap_or(f64::NAN);
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
        println!(
            "| {m} | {:.4} | {:.4} | {:.4} | {:.4} | {} |",
            mean(&dssim),
            mean(&st.change),
            mean(&st.gt_change),
            st.temporal_error,
            if med.is_finite() {
                format!("{med:.3}")
            } else {
                "-".into()
            }
        );
        for k in 0..f_n {
            csv += &format!(
                "{m},{k},{},{},{},{}\n",
                if k == 0 { f64::NAN } else { st.change[k - 1] },
                if k == 0 {
                    f64::NAN
                } else {
                    st.gt_change[k - 1]
                },
                dssim[k],
                ms[k]
            );
        }
        series.push(plot::Series {
            name: m.clone(),
            color: plot::method_color(m),
            points: st
                .change
                .iter()
                .enumerate()
                .map(|(k, c)| ((k + 1) as f64, *c))
                .collect(),
        });
    }
    let chart = plot::chart(
        &series,
        &plot::Axes {
            title: "temporal stability: mean |frame t - frame t-1| / mean GT",
            x_label: "frame",
            y_label: "change",
            log_x: false,
            log_y: true,
        },
    )?;
    let fig = a.out.join("stability.png");
    output::write_rgb8_png(&fig, &chart)?;
    let csv_path = a.out.join("stability.csv");
    output::write_text(&csv_path, &csv)?;
    println!(
        "  tonemap (CPU) {tonemap_ms:.1} ms for {} frames",
        f_n * runs.len()
    );
    println!(
        "wrote {}/{{{}}}/frame_*.png, {}, {} in {:.1} s",
        a.out.display(),
        runs.iter()
            .map(|r| r.0.as_str())
            .collect::<Vec<_>>()
            .join(","),
        fig.display(),
        csv_path.display(),
        t0.elapsed().as_secs_f64()
    );
    check_validation(&ctx)
}

/// `nbf stress`.
#[derive(clap::Args)]
pub struct StressArgs {
    #[arg(long, default_value = "builtin:teapot")]
    pub scene: String,
    #[arg(long, default_value = "builtin:sky")]
    pub env: String,
    #[arg(long, default_value = "24x24")]
    pub res: String,
    #[arg(long, default_value = "out/stress")]
    pub out: std::path::PathBuf,
    #[command(flatten)]
    pub common: CommonArgs,
}

pub fn stress(
    opts: &ContextOptions,
    requested: Option<Precision>,
    a: StressArgs,
) -> anyhow::Result<()> {
    use nbf::render::stress::{self as st, StressLight};
    let t0 = Instant::now();
    let (scene, app) = a.common.scene(&a.scene)?;
    let Setup {
        w,
        h,
        ctx,
        p,
        models,
        n,
    } = a.common.setup(opts, requested, &a.res, 1, &a.out)?;
    let light = load_light(&a.env, n)?;
    println!(
        "nbf stress: {} under {}, {w}x{h}, {}, on {} ({p:?})",
        scene.name,
        a.env,
        app_name(app).to_uppercase(),
        ctx.caps().device_name
    );
    let mut md = String::new();
    // Lights: the light scaled over 12 decades (one ground truth, scaled),
    // and two of extreme range (their own ground truths).
    let ext = [
        (
            "texels 1e-8 .. 1e6 (1-texel sun)",
            st::extreme_light(&light, 1e-8, 1e6),
        ),
        (
            "texels 1e-8 .. 1e2 (1-texel sun)",
            st::extreme_light(&light, 1e-8, 1e2),
        ),
    ];
    let white = SphericalMap::from_fn(n, 1, |_| [1.0; 3]);
    let mut gt_lights = vec![&light];
    gt_lights.extend(ext.iter().map(|e| &e.1));
    gt_lights.push(&white);
    let b = Budgets::equal_storage();
    let v = traced_view(
        &ctx,
        &scene,
        (w, h),
        app,
        &gt_lights,
        &b,
        SgFit::default(),
        &a.common,
    )?;
    let nv = neural_view(&ctx, p, &models, &scene, app, (w, h), &a.common)?;
    same_pixels(&v.index, &nv.lat.index)?;
    let mut lights: Vec<StressLight> = [1e-6f64, 1e-3, 1.0, 1e3, 1e6]
        .iter()
        .map(|&s| StressLight {
            label: format!("light x {s:e}"),
            map: SphericalMap {
                n,
                rgb: light.rgb.iter().map(|t| t.map(|x| x * s as f32)).collect(),
            },
            gt: 0,
            gt_scale: s,
        })
        .collect();
    for (i, (label, m)) in ext.iter().enumerate() {
        lights.push(StressLight {
            label: label.to_string(),
            map: m.clone(),
            gt: i + 1,
            gt_scale: 1.0,
        });
    }
    let mut precisions = vec![p];
    if p != Precision::F32 {
        precisions.push(Precision::F32);
    }
    md += &format!(
        "## Dynamic range ({} pixels; relative L1 vs GT, non-finite outputs, fp16 saturations)\n\n| light | precision | neural | sh | wavelet | sg | non-finite | saturated |\n|---|---|---|---|---|---|---|---|\n",
        v.pixels()
    );
    for &q in &precisions {
        let rows = st::lights(&ctx, &models, &nv.lat, &v, &lights, q)?;
        for l in &lights {
            let r: Vec<&st::LightRow> = rows.iter().filter(|r| r.light == l.label).collect();
            let get = |m: &str| {
                r.iter()
                    .find(|x| x.method == m)
                    .map_or("-".into(), |x| format!("{:.4}", x.rel_l1))
            };
            md += &format!(
                "| {} | {q:?} | {} | {} | {} | {} | {} | {} |\n",
                l.label,
                get("neural"),
                get("sh"),
                get("wavelet"),
                get("sg"),
                r.iter().map(|x| x.non_finite).sum::<usize>(),
                r.iter().map(|x| x.saturated).sum::<u32>()
            );
        }
    }
    // Colour: uniform lights of saturated colours (DPI is linear per
    // channel: a channel the light lacks must stay dark).
    if app == Target::Dpi {
        let cols = st::check_colours(6, 1);
        let rows = st::colours(&ctx, &models, &nv.lat, &v, gt_lights.len() - 1, &cols, p)?;
        md += "\n## Colour (uniform lights; per-channel mean of the frame, neural vs GT)\n\n| light R, G, B | neural R, G, B | GT R, G, B | worst lit channel: relative error | dark channels: error / brightest GT |\n|---|---|---|---|---|\n";
        for r in &rows {
            let f = |v: [f64; 3]| format!("{:.3}, {:.3}, {:.3}", v[0], v[1], v[2]);
            md += &format!(
                "| {:.2}, {:.2}, {:.2} | {} | {} | {:.3} | {:.3} |\n",
                r.colour[0],
                r.colour[1],
                r.colour[2],
                f(r.neural),
                f(r.gt),
                r.worst_lit_error(),
                r.dark_leak()
            );
        }
    }
    // Refused inputs.
    md += "\n## Refused lights\n\n";
    let mut nan = light.clone();
    nan.rgb[5][1] = f32::NAN;
    for (what, m) in [
        ("all-zero light", SphericalMap::zeros(n)),
        ("a NaN texel", nan),
    ] {
        let e = shading::check_light(&m, n, what).err();
        md += &format!(
            "- {what}: {}\n",
            e.map_or("ACCEPTED (a bug)".to_string(), |e| format!("refused: {e}"))
        );
    }
    // Special transport maps.
    let sp = st::special(&ctx, &models, &light, p)?;
    md += &format!(
        "\n## Special transport maps (DPI under {}; neural on the device in {p:?}, the bases on the CPU)\n\n| map | GT (lum) | neural | sh | wavelet | sg |\n|---|---|---|---|---|---|\n",
        a.env
    );
    let lum = |c: [f64; 3]| 0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2];
    for r in &sp {
        md += &format!(
            "| {} | {:.4} | {} |\n",
            r.name,
            lum(r.gt),
            r.methods
                .iter()
                .map(|(_, c)| format!("{:.4}", lum(*c)))
                .collect::<Vec<_>>()
                .join(" | ")
        );
    }
    // Rotation chains.
    let drift = st::rotation_drift(&ctx, &models, &light, 3.6, &[1, 10, 100])?;
    md += "\n## Rotation chains (k steps of 3.6 deg about a tilted axis vs one rotation by 3.6k deg)\n\n| k | neural chain vs E(rotated map) | neural once vs E(rotated map) | SH chain vs once (L2) | wavelet: map resampled k times vs once (L2) |\n|---|---|---|---|---|\n";
    for d in &drift {
        md += &format!(
            "| {} | {:.4} | {:.4} | {:.2e} | {:.4} |\n",
            d.steps, d.neural_chain, d.neural_once, d.sh_chain, d.wavelet_chain
        );
    }
    println!("\n{md}");
    let path = a.out.join("stress.md");
    output::write_text(&path, &md)?;
    println!(
        "wrote {} in {:.1} s",
        path.display(),
        t0.elapsed().as_secs_f64()
    );
    check_validation(&ctx)
}
