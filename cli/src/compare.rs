//! `nbf compare`: every method at equal storage on one view and light, or
//! from any camera on a surface scene's points.

use std::time::Instant;

use nbf::metrics::Image;
use nbf::render::methods::{Budgets, SgFit};
use nbf::render::{compare as cmp, output};
use nbf::vk::ContextOptions;
use nbf_cli::lab::figure;

use nbf::render::shading;
use nbf::render::surface::{ShadeMode, SurfaceShading};
use nbf::scene::Scene;
use nbf::scene::surface::SurfacePoints;
use nbf::vk::Context;

use crate::apps::*;
use crate::choices::*;
use crate::surface::{full_image, surface_view};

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
    pub res: Res,
    #[arg(long, default_value = "out/compare")]
    pub out: std::path::PathBuf,
    /// Light rotation about the up (z) axis in degrees, each method by its own rule: the
    /// rotation net in latent space (neural), exact coefficient rotation (SH, SG), the map
    /// rotated and re-projected (wavelet) or rotated (ground truth).
    #[arg(long, default_value_t = 0.0)]
    pub rotate: f32,
    /// With a surface scene: also the frame of the exact products at the points,
    /// interpolated as every method's colours are (the interpolation's own error; it
    /// traces every point's map).
    #[arg(long)]
    pub exact_points: bool,
    #[command(flatten)]
    pub surface: crate::surface::SurfaceArgs,
    #[command(flatten)]
    pub common: CommonArgs,
}

pub fn compare(opts: &ContextOptions, requested: Requested, a: CompareArgs) -> anyhow::Result<()> {
    let t0 = Instant::now();
    let (scene, app) = a.common.scene(&a.scene)?;
    let setup = a.common.setup(opts, requested, a.res, 11, &a.out)?;
    let light = load_light(&a.env, setup.n)?;
    let weights = a
        .common
        .weights
        .as_ref()
        .map_or("shipped".to_string(), |d| d.display().to_string());
    if a.surface.surface || crate::surface::surface_baked(&a.common)? {
        return compare_surface_command(&setup, &scene, app, &a, &light, &weights, t0);
    }
    let Setup {
        w,
        h,
        ctx,
        p,
        variant,
        models,
        n,
    } = setup;
    let an = app.name();
    println!(
        "nbf compare: {} under {}{}, {w}x{h}, {}, 64 numbers per channel, weights {weights}, on {} ({p:?}, MLP kernel {})",
        scene.name,
        a.env,
        rotated_about_z(a.rotate),
        an.to_uppercase(),
        ctx.caps().device_name,
        variant.name()
    );
    let rot = light_rotation(a.rotate);
    let lit = rotated_light(&light, a.rotate);
    let turn = (a.rotate != 0.0).then_some(cmp::Turn {
        rotation: &rot,
        rotated: &lit,
    });
    let nv = neural_view(&ctx, p, &models, &scene, app, (w, h), &a.common)?;
    print_precompute(&nv);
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
    let mut shading = nbf::NeuralShading::with_variant(&ctx, &models, &nv.lat, p, variant)?;
    let s = &mut shading;
    let c = cmp::compare_light(&ctx, s, &models, &nv.lat, &v, 0, &light, turn, fit)?;
    print_neural_stages(&c.neural, nv.lat.index.len(), turn.is_some(), app);
    let scored = Scored {
        gt: &c.gt,
        exposure: c.exposure,
        gt_mean: c.gt_mean,
        frames: &c.frames,
    };
    write_comparison(&a, &scored, n, an, &weights)?;
    print_written(&a.out, t0);
    check_validation(&ctx)
}

/// `nbf compare --surface`.
fn compare_surface_command(
    setup: &Setup,
    scene: &nbf::scene::Scene,
    app: nbf::precompute::App,
    a: &CompareArgs,
    light: &nbf::sphere::octahedral::SphericalMap,
    weights: &str,
    t0: Instant,
) -> anyhow::Result<()> {
    if app != nbf::precompute::App::Dpi {
        anyhow::bail!("--surface shades DPI scenes: glossy transport depends on the view");
    }
    println!(
        "nbf compare: {} under {}{}, {}x{}, DPI from surface points, 64 numbers per channel, weights {weights}, on {} ({:?})",
        scene.name,
        a.env,
        rotated_about_z(a.rotate),
        setup.w,
        setup.h,
        setup.ctx.caps().device_name,
        setup.p
    );
    compare_surface(setup, scene, a, light, weights)?;
    print_written(&a.out, t0);
    check_validation(&setup.ctx)
}

/// The files a comparison wrote, and its wall time.
fn print_written(out: &std::path::Path, t0: Instant) {
    println!(
        "\nwrote {}, {}, {} and the EXRs in {:.1} s",
        out.join("compare.png").display(),
        out.join("errors.png").display(),
        out.join("metrics.csv").display(),
        t0.elapsed().as_secs_f64()
    );
}

/// Every method's frame scored against the ground truth.
pub(crate) struct Scored<'a> {
    pub gt: &'a Image,
    pub exposure: f32,
    pub gt_mean: [f64; 3],
    pub frames: &'a [cmp::ScoredFrame],
}

/// Prints the table of `c` and writes each frame's EXR, metrics.csv and
/// the panels (compare.png, errors.png) into the output folder.
pub(crate) fn write_comparison(
    a: &CompareArgs,
    c: &Scored,
    n: usize,
    an: &str,
    weights: &str,
) -> anyhow::Result<()> {
    let (gt, e, g_mean) = (c.gt, c.exposure, c.gt_mean);
    let wq = csv_field(weights);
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
        tonemap(gt),
        vec!["ground truth".to_string(), format!("{n}x{n} map")],
    )];
    let mut heat = vec![(cmp::error_map(gt, gt), vec!["|error| / mean".to_string()])];
    println!(
        "\n| method | storage/ch | DSSIM | rel. L1 | PSNR dB | ms/frame | mean R, G, B (GT {:.4}, {:.4}, {:.4}) |",
        g_mean[0], g_mean[1], g_mean[2]
    );
    println!("|---|---|---|---|---|---|---|");
    for sf in c.frames {
        let (f, img, s, m) = (&sf.frame, &sf.image, sf.scores, sf.mean);
        let on = if f.device { "" } else { " (CPU)" };
        println!(
            "| {} ({}) | {} | {:.4} | {:.4} | {:.2} | {:.3}{on} | {:.4}, {:.4}, {:.4} |",
            f.method, f.config, f.storage_floats, s.dssim, s.rel_l1, s.psnr, f.ms, m[0], m[1], m[2]
        );
        csv += &format!(
            "{},{an},{},{},{},{},{},{wq},{},{:.6},{:.6},{:.6}\n",
            f.method, f.storage_floats, s.dssim, s.rel_l1, s.psnr, f.ms, a.rotate, m[0], m[1], m[2]
        );
        output::write_exr(&a.out.join(format!("{}.exr", f.method)), img)?;
        panels.push((
            tonemap(img),
            vec![
                f.method.to_string(),
                format!("DSSIM {:.4}", s.dssim),
                format!("{:.2} ms{on}", f.ms),
            ],
        ));
        heat.push((cmp::error_map(img, gt), vec![f.method.to_string()]));
    }
    output::write_exr(&a.out.join("gt.exr"), gt)?;
    println!(
        "  tonemap (CPU) {tonemap_ms:.2} ms for {} frames",
        c.frames.len() + 1
    );
    let grid = figure::panel_row(&refs(&panels), 256);
    let hgrid = figure::panel_row(&refs(&heat), 256);
    let g = a.out.join("compare.png");
    output::write_rgb8_png(&g, &grid)?;
    let hm = a.out.join("errors.png");
    output::write_rgb8_png(&hm, &hgrid)?;
    let mp = a.out.join("metrics.csv");
    output::write_text(&mp, &csv)?;
    Ok(())
}

/// `nbf compare --surface`: the neural frame of the surface points and
/// every basis at equal storage with its coefficients per point, all
/// interpolated per pixel alike, against the ground truth traced at each
/// pixel's own point; the same files as `nbf compare`.
fn compare_surface(
    setup: &crate::apps::Setup,
    scene: &Scene,
    a: &CompareArgs,
    light: &nbf::sphere::octahedral::SphericalMap,
    weights: &str,
) -> anyhow::Result<()> {
    use nbf::render::methods::{Basis, Budgets, LightCoefficients, MethodFrame, SgFit};
    use nbf::render::view_cache::trace_point_coefficients_cached;
    let crate::apps::Setup {
        w,
        h,
        ctx,
        p,
        variant,
        models,
        n,
    } = setup;
    let (w, h, p, n) = (*w, *h, *p, *n);
    let s = &a.surface;
    let sv = surface_view(ctx, p, models, scene, s.max_edge, &a.common)?;
    let mode = ShadeMode::from(s.shade);
    let size = (w, h);
    let mut r =
        SurfaceShading::with_variant(ctx, models, &sv.surface, &sv.lat, mode, size, p, *variant)?;
    r.set_light(ctx, light)?;
    let r6 = crate::apps::light_r6(a.rotate);
    r.frame(ctx, &scene.camera, crate::apps::light_r6(a.rotate + 0.5))?; // warm-up
    let t = r.frame(ctx, &scene.camera, r6)?;
    let neural = full_image(w, h, r.read_rgb(ctx)?);
    let rot = crate::apps::light_rotation(a.rotate);
    let lit = rotated_light(light, a.rotate);
    let (b, fit) = (Budgets::equal_storage(), SgFit::default());
    let tc = Instant::now();
    let cache = a.common.cache_dir();
    let (pc, used) =
        trace_point_coefficients_cached(ctx, scene, &sv.surface, (&b, fit), 64, cache.as_deref())?;
    println!(
        "  the points' SH, wavelet and SG coefficients {} ({:.1} s)",
        if used.read.is_some() {
            "from the cache"
        } else {
            "traced"
        },
        tc.elapsed().as_secs_f64()
    );
    let (index, mut vals) =
        shading::ground_truth(ctx, scene, w, h, nbf::precompute::App::Dpi, &[&lit], 64)?;
    let gt = shading::to_image(w, h, &index, &vals.remove(0));
    let e = output::auto_exposure(&gt);
    let scored = |frame: MethodFrame, image: Image| cmp::ScoredFrame {
        frame,
        scores: cmp::score(&image, &gt, e),
        mean: cmp::frame_mean(&index, &image),
        image,
    };
    let neural_frame = MethodFrame {
        method: "neural",
        config: format!("{p:?}, {}", mode.name()),
        storage_floats: models.spec.latent / 3,
        rgb: neural.rgb.clone(),
        ms: t.total(),
        device: true,
        saturated: r.take_saturated(ctx)?,
    };
    let mut frames = vec![scored(neural_frame, neural)];
    // The light projected once, unrotated; SH and SG rotate their
    // coefficients exactly, the wavelets re-project the rotated map.
    let lc = LightCoefficients::new(light, &b, fit);
    let lr = lc.rotated((a.rotate != 0.0).then_some((&rot, &lit)));
    for basis in Basis::EQUAL_STORAGE {
        let f = basis.frame(ctx, &pc, &lr, p)?;
        let (rgb, interp_ms) = r.interpolate_points(ctx, &f.rgb)?;
        let image = full_image(w, h, rgb);
        let frame = MethodFrame {
            // Each method pays the frame's primary rays and its interpolation.
            ms: f.ms + interp_ms + t.primary,
            rgb: image.rgb.clone(),
            ..f
        };
        frames.push(scored(frame, image));
    }
    if a.exact_points {
        let f = exact_points_frame(ctx, scene, &sv.surface, &lit, n, &r)?;
        let image = full_image(w, h, f.rgb.clone());
        frames.push(scored(
            MethodFrame {
                ms: f.ms + t.primary,
                ..f
            },
            image,
        ));
    }
    println!(
        "  neural frame ({} mode): primary {:.3} ms, rotation {:.3} ms, shading {:.3} ms, interpolation {:.3} ms",
        mode.name(),
        t.primary,
        t.rotation,
        t.shading,
        t.interpolation
    );
    let c = Scored {
        gt: &gt,
        exposure: e,
        gt_mean: cmp::frame_mean(&index, &gt),
        frames: &frames,
    };
    write_comparison(a, &c, n, "dpi", weights)?;
    write_edge_scores(&a.out, &gt, e, &frames)
}

/// The exact product of `light` with every point's map, interpolated by
/// `r` as the methods' point colours are: what the frame would be with no
/// error at the points (the "points exact" row of `compare --exact-points`).
fn exact_points_frame(
    ctx: &Context,
    scene: &Scene,
    surface: &SurfacePoints,
    light: &nbf::sphere::octahedral::SphericalMap,
    n: usize,
    r: &SurfaceShading,
) -> anyhow::Result<nbf::render::methods::MethodFrame> {
    let bvh = scene.bvh();
    let tracer = nbf::kernels::bvh::BvhTracer::from_bvh(ctx, &bvh)?;
    let records = nbf::precompute::surface::point_records(surface, &bvh);
    let mut exact = Vec::with_capacity(records.len());
    let dpi = nbf::precompute::App::Dpi;
    shading::trace_records(ctx, &tracer, &records, n, dpi, 64, |_, maps| {
        exact.extend(
            maps.iter()
                .map(|m| shading::product(light, std::slice::from_ref(m))),
        );
        Ok(())
    })?;
    let (rgb, interp_ms) = r.interpolate_points(ctx, &exact)?;
    Ok(nbf::render::methods::MethodFrame {
        method: "points exact",
        config: format!("{n}x{n} map, interpolated"),
        storage_floats: n * n,
        rgb,
        ms: interp_ms,
        device: true,
        saturated: 0,
    })
}

/// The luminance jump between neighbours of the tonemapped ground truth
/// that counts as a sharp edge (a tenth of the display range), and the
/// band's half-width around it in pixels.
const EDGE_JUMP: f32 = 0.1;
const EDGE_BAND: usize = 2;

/// Each frame's DSSIM inside the band around the ground truth's sharp
/// edges (its shadows' boundaries under a sun, and silhouettes): a frame
/// that softens a hard shadow scores worse there than over the image.
/// Printed, and written to `edges.csv`.
fn write_edge_scores(
    out: &std::path::Path,
    gt: &Image,
    exposure: f32,
    frames: &[cmp::ScoredFrame],
) -> anyhow::Result<()> {
    use nbf::metrics;
    let gt_display = metrics::tonemap(gt, exposure);
    let band = metrics::sharp_edges(&gt_display, EDGE_JUMP, EDGE_BAND);
    let pixels = band.iter().filter(|&&b| b).count();
    let mut csv = String::from("method,band_pixels,dssim_band,dssim\n");
    let mut line = format!("  sharp edges of the ground truth ({pixels} pixels): DSSIM inside");
    for f in frames {
        let inside = metrics::dssim_in(&metrics::tonemap(&f.image, exposure), &gt_display, &band);
        let shown = inside.map_or("-".to_string(), |d| format!("{d:.4}"));
        line += &format!(" {} {shown},", f.frame.method);
        csv += &format!(
            "{},{pixels},{},{}\n",
            f.frame.method,
            inside.map_or(String::new(), |d| d.to_string()),
            f.scores.dssim
        );
    }
    println!("{}", line.trim_end_matches(','));
    output::write_text(&out.join("edges.csv"), &csv)?;
    Ok(())
}
