//! `nbf animate`: the light rotating about z, every method's frames and
//! their temporal error.

use std::time::Instant;

use nbf::kernels::Precision;
use nbf::render::methods::{Basis, Budgets, LightCoefficients, Method, SgFit};
use nbf::render::{compare as cmp, output, shading};
use nbf::sphere::octahedral::SphericalMap;
use nbf::vk::ContextOptions;

use crate::apps::*;
use crate::choices::*;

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
    pub res: Res,
    /// Methods besides the ground truth.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "neural,sh,wavelet,sg"
    )]
    pub methods: Vec<MethodChoice>,
    #[arg(long, default_value = "out/animate")]
    pub out: std::path::PathBuf,
    /// A moving camera instead of a turning light: N views on a circle about the scene,
    /// shaded from its surface points in both modes (points and pixels) beside the ground
    /// truth; frames.csv, contact.png and orbit.png in the output folder.
    #[arg(long, value_name = "N")]
    pub orbit: Option<usize>,
    /// With --orbit: the light's rotation about z over the orbit, in degrees.
    #[arg(long, default_value_t = 0.0)]
    pub light_degrees: f32,
    /// With --orbit: the longest edge of the surface tessellation, in scene units (default:
    /// 1/64 of the scene's bounding-box diagonal).
    #[arg(long)]
    pub max_edge: Option<f32>,
    #[command(flatten)]
    pub common: CommonArgs,
}

pub fn animate(opts: &ContextOptions, requested: Requested, a: AnimateArgs) -> anyhow::Result<()> {
    let t0 = Instant::now();
    if a.frames < 2 {
        anyhow::bail!(
            "--frames {}: an animation needs at least 2 frames",
            a.frames
        );
    }
    let (scene, app) = a.common.scene(&a.scene)?;
    if let Some(views) = a.orbit {
        return orbit_command(opts, requested, &a, &scene, app, views);
    }
    refuse_surface_bake(&a)?;
    let Setup {
        w,
        h,
        ctx,
        p,
        variant,
        models,
        n,
    } = a.common.setup(opts, requested, a.res, 11, &a.out)?;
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
        app.name().to_uppercase(),
        ctx.caps().device_name
    );
    let want = |m: &str| a.methods.iter().any(|&x| Method::from(x).name() == m);
    let mut b = Budgets::equal_storage();
    b.sh_degrees.retain(|_| want("sh"));
    b.haar_details.retain(|_| want("wavelet"));
    b.sg_lobes.retain(|_| want("sg"));
    let fit = SgFit::default();
    let rotated: Vec<SphericalMap> = degs
        .iter()
        .map(|&d| crate::apps::rotated_light(&light, d))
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
    let mut runs: Vec<MethodRun> = Vec::new();
    if want("neural") {
        let nv = neural_view(&ctx, p, &models, &scene, app, (w, h), &a.common)?;
        print_precompute(&nv);
        same_pixels(&v.index, &nv.lat.index)?;
        let mut r = shading::NeuralShading::with_variant(&ctx, &models, &nv.lat, p, variant)?;
        r.set_light(&ctx, &light)?;
        runs.push(neural_frames(&ctx, &mut r, &degs)?);
    }
    for basis in Basis::EQUAL_STORAGE {
        if want(basis.name()) {
            runs.push(basis_frames(&ctx, basis, (&v, &lc), (&degs, &rotated), p)?);
        }
    }
    runs.push(("gt".into(), v.gt.clone(), vec![f64::NAN; f_n]));
    let tonemap_ms = write_frames(&a.out, &runs, &v)?;
    let (fig, csv_path) = write_stability(&a.out, &runs, &v, &ctx.caps().device_name)?;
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

/// The frame-to-frame change per method: stability.csv and its chart,
/// stability.png (the paths returned in that order).
fn write_stability(
    out: &std::path::Path,
    runs: &[MethodRun],
    v: &nbf::render::methods::ViewCoefficients,
    device: &str,
) -> anyhow::Result<(std::path::PathBuf, std::path::PathBuf)> {
    use nbf_cli::lab::plot;
    let f_n = runs.first().map_or(0, |r| r.1.len());
    let (csv, series) = stability_report(runs, v, f_n);
    let title = format!(
        "frame-to-frame change per method, {} frames on {}",
        f_n, device
    );
    let chart = plot::chart(
        &series,
        &plot::Axes {
            title: &title,
            x_label: "frame",
            y_label: "mean |frame t - frame t-1| / mean of the ground truth",
            log_x: false,
            log_y: true,
        },
    )?;
    let fig = out.join("stability.png");
    output::write_rgb8_png(&fig, &chart)?;
    let csv_path = out.join("stability.csv");
    output::write_text(&csv_path, &csv)?;
    Ok((fig, csv_path))
}

/// A surface bake's folder animates with a moving camera (`--orbit`).
fn refuse_surface_bake(a: &AnimateArgs) -> anyhow::Result<()> {
    if crate::surface::surface_baked(&a.common)? {
        anyhow::bail!(
            "the weights in {} were baked on the surface: animate them with a moving camera, --orbit N (and --light-degrees D to turn the light)",
            a.common
                .weights
                .as_ref()
                .map_or(String::new(), |d| d.display().to_string())
        );
    }
    Ok(())
}

/// `nbf animate --orbit N`.
fn orbit_command(
    opts: &ContextOptions,
    requested: Requested,
    a: &AnimateArgs,
    scene: &nbf::scene::Scene,
    app: nbf::precompute::App,
    views: usize,
) -> anyhow::Result<()> {
    let t0 = Instant::now();
    if views < 2 {
        anyhow::bail!("--orbit {views}: an orbit needs at least 2 views");
    }
    if app != nbf::precompute::App::Dpi {
        anyhow::bail!("--orbit shades DPI scenes: glossy transport depends on the view");
    }
    let setup = a.common.setup(opts, requested, a.res, 11, &a.out)?;
    let light = load_light(&a.env, setup.n)?;
    println!(
        "nbf animate: {} under {}, the camera on a circle of {views} views{}, {}x{}, DPI from surface points, on {} ({:?})",
        scene.name,
        a.env,
        if a.light_degrees != 0.0 {
            format!(", the light turning {}° about z", a.light_degrees)
        } else {
            String::new()
        },
        setup.w,
        setup.h,
        setup.ctx.caps().device_name,
        setup.p
    );
    let (c, out) = (&a.common, &a.out);
    crate::orbit::orbit(
        &setup,
        scene,
        a.max_edge,
        c,
        &light,
        views,
        a.light_degrees,
        out,
    )?;
    println!("done in {:.1} s", t0.elapsed().as_secs_f64());
    check_validation(&setup.ctx)
}

/// One method's animation: its name, its frames (per valid pixel) and
/// each frame's time in ms.
type MethodRun = (String, Vec<shading::PixelValues>, Vec<f64>);

/// The neural frames: the rotation net every frame, frame 0 (identity)
/// included (the light moves every frame, and skipping the net at 0° would
/// make a jump of the net's own error between frames 0 and 1); prints the
/// median stage times.
fn neural_frames(
    ctx: &nbf::vk::Context,
    r: &mut shading::NeuralShading,
    degs: &[f32],
) -> anyhow::Result<MethodRun> {
    let r6 = |d: f32| Some(nbf::sphere::rotation::to_r6(&light_rotation(d)));
    r.frame(ctx, r6(1.0))?; // warm-up: pipelines compile on first use
    let (mut fr, mut ms, mut stages) = (Vec::new(), Vec::new(), Vec::new());
    for &d in degs {
        let (rgb, t) = r.frame(ctx, r6(d))?;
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
    Ok(("neural".into(), fr, ms))
}

/// A basis's frames, each by its own rule (the wavelets project the
/// rotated map again, every frame).
fn basis_frames(
    ctx: &nbf::vk::Context,
    basis: Basis,
    (v, lc): (&nbf::render::methods::ViewCoefficients, &LightCoefficients),
    (degs, rotated): (&[f32], &[SphericalMap]),
    p: Precision,
) -> anyhow::Result<MethodRun> {
    let (mut fr, mut ms) = (Vec::new(), Vec::new());
    for (k, &d) in degs.iter().enumerate() {
        let lr = lc.rotated(Some((&light_rotation(d), &rotated[k])));
        let f = basis.frame(ctx, v, &lr, p)?;
        fr.push(f.rgb);
        ms.push(f.ms);
    }
    Ok((basis.name().into(), fr, ms))
}

/// Every method's frames as PNGs in OUT/METHOD/, with one exposure for the
/// whole animation (the ground truth's first frame); the ms spent
/// tonemapping.
fn write_frames(
    out: &std::path::Path,
    runs: &[MethodRun],
    v: &nbf::render::methods::ViewCoefficients,
) -> anyhow::Result<f64> {
    let e = output::auto_exposure(&cmp::frame_image(v, &v.gt[0]));
    let mut tonemap_ms = 0.0;
    for (m, fr, _) in runs {
        let dir = out.join(m);
        create_dir(&dir)?;
        for (k, rgb) in fr.iter().enumerate() {
            let tt = Instant::now();
            let img = output::to_rgb8(&cmp::frame_image(v, rgb), e);
            tonemap_ms += tt.elapsed().as_secs_f64() * 1e3;
            output::write_rgb8_png(&dir.join(format!("frame_{k:03}.png")), &img)?;
        }
    }
    Ok(tonemap_ms)
}

/// Prints the stability table; the csv (a row per method and frame) and
/// the chart's series (frame-to-frame change per method).
fn stability_report(
    runs: &[MethodRun],
    v: &nbf::render::methods::ViewCoefficients,
    f_n: usize,
) -> (String, Vec<nbf_cli::lab::plot::Series>) {
    use nbf_cli::lab::bench::stability;
    use nbf_cli::lab::plot;
    println!(
        "\n| method | mean DSSIM | mean frame-to-frame change | GT's | temporal error | median ms/frame |"
    );
    println!("|---|---|---|---|---|---|");
    let mut series = Vec::new();
    let mut csv = String::from("method,frame,change,gt_change,dssim,ms\n");
    for (m, fr, ms) in runs {
        let st = stability(fr, &v.gt);
        let dssim: Vec<f64> = fr
            .iter()
            .zip(&v.gt)
            .map(|(x, g)| {
                let gi = cmp::frame_image(v, g);
                let ge = output::auto_exposure(&gi);
                cmp::score(&cmp::frame_image(v, x), &gi, ge).dssim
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
    (csv, series)
}
