//! `nbf render`: one frame by one method (or the neural frame and the
//! ground truth side by side), with the per-stage times.

use std::time::Instant;

use nbf::metrics::Image;
use nbf::render::methods::{LightCoefficients, Method, SgFit};
use nbf::render::{compare as cmp, output, shading};
use nbf::vk::ContextOptions;

use crate::apps::*;
use crate::choices::*;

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
    #[arg(long, value_enum, default_value_t = RenderMethod::Both)]
    pub method: RenderMethod,
    /// Light rotation about the up (z) axis in degrees: the rotation net in latent space
    /// (SH and SG rotate exactly, the wavelets and the ground truth rotate the map).
    #[arg(long, default_value_t = 0.0)]
    pub rotate: f32,
    #[arg(long, default_value = "128x128")]
    pub res: Res,
    /// Output folder.
    #[arg(long, default_value = "out")]
    pub out: std::path::PathBuf,
    #[command(flatten)]
    pub surface: crate::surface::SurfaceArgs,
    #[command(flatten)]
    pub common: CommonArgs,
}

pub fn render(opts: &ContextOptions, requested: Requested, a: RenderArgs) -> anyhow::Result<()> {
    let t0 = Instant::now();
    let (scene, app) = a.common.scene(&a.scene)?;
    let Setup {
        w,
        h,
        ctx,
        p,
        variant,
        models,
        n,
    } = a.common.setup(opts, requested, a.res, 1, &a.out)?;
    let light = load_light(&a.env, n)?;
    let rot = light_rotation(a.rotate);
    let r6 = light_r6(a.rotate);
    println!(
        "nbf render: {} ({} triangles) under {}{}, {w}x{h}, {}, {} on {} ({:?}, MLP kernel {})",
        scene.name,
        scene.mesh.triangles.len(),
        a.env,
        rotated_about_z(a.rotate),
        app.name().to_uppercase(),
        a.method.name(),
        ctx.caps().device_name,
        p,
        variant.name()
    );
    if a.surface.surface || crate::surface::surface_baked(&a.common)? {
        if app != nbf::precompute::App::Dpi || a.method != RenderMethod::Both {
            anyhow::bail!(
                "--surface shades DPI scenes by the neural method beside the ground truth \
                 (--method both); glossy transport depends on the view"
            );
        }
        let s = &a.surface;
        let (c, out) = (&a.common, &a.out);
        crate::surface::render_surface(
            &ctx,
            p,
            &models,
            &scene,
            s,
            c,
            &light,
            a.rotate,
            (w, h),
            out,
        )?;
        println!("done in {:.1} s", t0.elapsed().as_secs_f64());
        return check_validation(&ctx);
    }
    let lit = crate::apps::rotated_light(&light, a.rotate);
    let methods = a.method.methods();
    let mut images: Vec<(String, Image)> = Vec::new();
    if methods.contains(&Method::Neural) {
        let v = neural_view(&ctx, p, &models, &scene, app, (w, h), &a.common)?;
        print_precompute(&v);
        let mut shading = nbf::NeuralShading::with_variant(&ctx, &models, &v.lat, p, variant)?;
        let f = neural_frame(&ctx, &mut shading, &light, r6)?;
        print_neural_stages(&f, v.lat.index.len(), r6.is_some(), app);
        images.push((
            "neural".into(),
            shading::to_image(w, h, &v.lat.index, &f.rgb),
        ));
    }
    if let Some(&Method::Basis(basis)) = methods.iter().find(|m| matches!(m, Method::Basis(_))) {
        let turn = (a.rotate != 0.0).then_some((&rot, &lit));
        let img = basis_image(
            &ctx,
            p,
            &scene,
            app,
            basis,
            (&light, turn),
            (w, h),
            &a.common,
        )?;
        images.push((basis.name().into(), img));
    }
    if methods.contains(&Method::GroundTruth) {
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
    write_images(&a.out, &images)?;
    println!("done in {:.1} s", t0.elapsed().as_secs_f64());
    check_validation(&ctx)
}

/// Writes each image as EXR and tonemapped PNG (one exposure for all: the
/// last image's, the ground truth's when there is one) and prints the
/// neural frame's scores when it and the ground truth were made.
fn write_images(out: &std::path::Path, images: &[(String, Image)]) -> anyhow::Result<()> {
    // One exposure for every image (the ground truth's when there is one).
    let e = output::auto_exposure(&images.last().expect("a method ran").1);
    let mut tonemap_ms = 0.0;
    for (name, img) in images {
        let exr = out.join(format!("render-{name}.exr"));
        let png = out.join(format!("render-{name}.png"));
        output::write_exr(&exr, img)?;
        let tt = Instant::now();
        let rgb8 = output::to_rgb8(img, e);
        tonemap_ms += tt.elapsed().as_secs_f64() * 1e3;
        output::write_rgb8_png(&png, &rgb8)?;
        println!("  wrote {} and {}", exr.display(), png.display());
    }
    println!("  tonemap (CPU) {tonemap_ms:.2} ms");
    if let [(_, nimg), (_, gimg)] = images {
        let s = cmp::score(nimg, gimg, e);
        println!(
            "  neural vs ground truth: DSSIM {:.4}, relative L1 {:.4}, PSNR {:.2} dB",
            s.dssim, s.rel_l1, s.psnr
        );
    }
    Ok(())
}

/// One basis's frame of the view under `light` (turned by `turn`, the
/// rotation and the rotated map, where some), its stages printed.
#[allow(clippy::too_many_arguments)]
fn basis_image(
    ctx: &nbf::vk::Context,
    p: nbf::kernels::Precision,
    scene: &nbf::scene::Scene,
    app: nbf::precompute::App,
    basis: nbf::render::methods::Basis,
    (light, turn): (
        &nbf::sphere::octahedral::SphericalMap,
        Option<(
            &nbf::sphere::rotation::Mat3,
            &nbf::sphere::octahedral::SphericalMap,
        )>,
    ),
    (w, h): (u32, u32),
    common: &CommonArgs,
) -> anyhow::Result<Image> {
    let lit = turn.map_or(light, |t| t.1);
    let b = basis.budgets();
    let fit = SgFit::default();
    let tc = Instant::now();
    let v = traced_view(ctx, scene, (w, h), app, &[lit], &b, fit, common)?;
    println!(
        "  precompute: {} valid pixels, maps traced and projected ({:.2} s)",
        v.pixels(),
        tc.elapsed().as_secs_f64()
    );
    let tl = Instant::now();
    // The light projected once (SH and SG rotate exactly; the
    // wavelets re-project the rotated map).
    let lc = LightCoefficients::new(light, &b, fit);
    let lr = lc.rotated(turn);
    println!(
        "  light projection (once per light, CPU) {:.1} ms",
        tl.elapsed().as_secs_f64() * 1e3
    );
    let f = basis.frame(ctx, &v, &lr, p)?;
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
    Ok(cmp::frame_image(&v, &f.rgb))
}
