//! `nbf bench`: run time against error over storage budgets.

use std::time::Instant;

use nbf::kernels::Precision;
use nbf::precompute::App;
use nbf::render::methods::{Budgets, SgFit};
use nbf::render::output;
use nbf::sphere::octahedral::SphericalMap;
use nbf::vk::ContextOptions;

use crate::apps::*;
use crate::choices::*;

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
    pub res: Res,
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
    /// Shade from the scene's surface points (with --weights of a surface bake: its
    /// points and latents) at the scene's camera (--camera): every basis gets the same
    /// points and the same interpolation.
    #[command(flatten)]
    pub surface: crate::surface::SurfaceArgs,
    #[command(flatten)]
    pub common: CommonArgs,
}

/// The budgets of a sweep: storage 64·s per channel for each scale s
/// (SH degree ⌊√(64s)⌋ − 1, wavelet details (64s − 1)/2, SG lobes 16s up
/// to `sg_max`; TPI's SH up to degree `tpi_sh_max`: its Gaunt product
/// grows as (L+1)⁴ per pixel).
fn sweep_budgets(scales: &[f64], app: App, sg_max: usize, tpi_sh_max: usize, n: usize) -> Budgets {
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
        if app == App::Dpi || l <= tpi_sh_max {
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

pub fn bench(opts: &ContextOptions, requested: Requested, a: BenchArgs) -> anyhow::Result<()> {
    use nbf_cli::lab::bench::{self as bn, BenchRow};
    let t0 = Instant::now();
    if a.scales.is_empty() || a.scales.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
        anyhow::bail!("--scales: positive storage multipliers, e.g. 1,2,4,8,16,40");
    }
    let setup = a.common.setup(opts, requested, a.res, 11, &a.out)?;
    let (w, h, ctx, p, n) = (setup.w, setup.h, &setup.ctx, setup.p, setup.n);
    let lights: Vec<(String, SphericalMap)> = a
        .envs
        .iter()
        .map(|e| Ok((e.clone(), load_light(e, n)?)))
        .collect::<anyhow::Result<_>>()?;
    println!(
        "nbf bench: {} scene(s) x {} light(s) x {} rotation(s), {w}x{h}, storage x{:?} of 64 per channel, on {} ({p:?}, MLP kernel {})",
        a.scenes.len(),
        lights.len(),
        a.rotations.max(1),
        a.scales,
        ctx.caps().device_name,
        setup.variant.name()
    );
    let on_surface = a.surface.surface || crate::surface::surface_baked(&a.common)?;
    let mut rows: Vec<BenchRow> = Vec::new();
    for (scene, app) in bench_scenes(&a)? {
        rows.extend(if on_surface {
            sweep_surface_scene(&a, &setup, &lights, &scene, app)?
        } else {
            sweep_scene(&a, &setup, &lights, &scene, app)?
        });
    }
    let mut csv = format!("{}\n", bn::CSV_HEADER);
    for r in &rows {
        csv += &r.csv();
        csv.push('\n');
    }
    let csv_path = a.out.join("bench.csv");
    output::write_text(&csv_path, &csv)?;
    let sum = bn::summarize(&rows);
    let table = bench_table(&sum, p, setup.models.spec.latent / 3);
    println!("\n{table}");
    output::write_text(&a.out.join("bench.md"), &table)?;
    let png = a.out.join("pareto.png");
    output::write_rgb8_png(&png, &pareto_charts(&sum, &ctx.caps().device_name)?)?;
    println!(
        "wrote {}, {}, {} in {:.1} s",
        csv_path.display(),
        a.out.join("bench.md").display(),
        png.display(),
        t0.elapsed().as_secs_f64()
    );
    check_validation(ctx)
}

/// The sweep's scenes, all of one application: its table and plot compare
/// like with like.
fn bench_scenes(a: &BenchArgs) -> anyhow::Result<Vec<(nbf::scene::Scene, App)>> {
    let mut scenes = Vec::new();
    for spec in &a.scenes {
        scenes.push(a.common.scene(spec)?);
    }
    if let Some((s, t)) = scenes.iter().find(|s| s.1 != scenes[0].1) {
        anyhow::bail!(
            "bench one application at a time: {} is {}, {} is {} (pass --app dpi or --app tpi)",
            scenes[0].0.name,
            scenes[0].1.name().to_uppercase(),
            s.name,
            t.name().to_uppercase()
        );
    }
    Ok(scenes)
}

/// One scene's rows: its view traced once (the ground truth under every
/// light and rotation, every basis at every budget), then every method at
/// every budget.
fn sweep_scene(
    a: &BenchArgs,
    setup: &Setup,
    lights: &[(String, SphericalMap)],
    scene: &nbf::scene::Scene,
    app: App,
) -> anyhow::Result<Vec<nbf_cli::lab::bench::BenchRow>> {
    use nbf_cli::lab::bench as bn;
    let Setup {
        w,
        h,
        ctx,
        p,
        variant,
        models,
        n,
    } = setup;
    let (w, h, p, n) = (*w, *h, *p, *n);
    let rotations = a.rotations.max(1);
    let mut precisions = vec![p];
    if p != Precision::F32 {
        precisions.push(Precision::F32);
    }
    let fit = SgFit::default();
    let an = app.name();
    let b = sweep_budgets(&a.scales, app, a.sg_max, a.tpi_sh_max, n);
    println!(
        "\n{} ({}): SH degrees {:?}, wavelet details {:?}, SG lobes {:?}",
        scene.name,
        an.to_uppercase(),
        b.sh_degrees,
        b.haar_details,
        b.sg_lobes
    );
    let nv = neural_view(ctx, p, models, scene, app, (w, h), &a.common)?;
    print_precompute(&nv);
    let variants = light_variants(lights, rotations);
    let refs: Vec<&SphericalMap> = variants.iter().map(|v| &v.2).collect();
    let tc = Instant::now();
    let v = traced_view(ctx, scene, (w, h), app, &refs, &b, fit, &a.common)?;
    println!(
        "  traced {} pixels once: GT under {} lights, SH to degree {}, {} wavelet details, SG fits ({:.1} s)",
        v.pixels(),
        refs.len(),
        b.sh_degrees.iter().max().unwrap_or(&0),
        b.haar_details.iter().max().unwrap_or(&0),
        tc.elapsed().as_secs_f64()
    );
    same_pixels(&v.index, &nv.lat.index)?;
    let view = bn::SweepView {
        scene: &scene.name,
        app,
        latents: &nv.lat,
        traced: &v,
        budgets: &b,
        mlp_variant: *variant,
    };
    Ok(bn::sweep_view(
        ctx,
        models,
        &precisions,
        p,
        &view,
        lights,
        &variants,
        fit,
        |line| println!("{line}"),
    )?)
}

/// Every light under every rotation (`rotations` equal steps about z, 0°
/// first): its index, the angle, the rotated map (the ground truth's).
fn light_variants(
    lights: &[(String, SphericalMap)],
    rotations: usize,
) -> Vec<(usize, f32, SphericalMap)> {
    let mut variants = Vec::new();
    for (li, (_, l)) in lights.iter().enumerate() {
        for r in 0..rotations {
            let deg = 360.0 * r as f32 / rotations as f32;
            let m = rotated_light(l, deg);
            variants.push((li, deg, m));
        }
    }
    variants
}

/// One surface scene's rows at its camera: the points and their latents (a
/// surface bake's own, or the surface precompute's), the points' basis
/// coefficients at every budget (through the cache), the frame's ground
/// truth traced at each pixel under every light variant; then the neural
/// frame and every basis at every budget, each basis's point colours
/// interpolated as the neural frame's are.
fn sweep_surface_scene(
    a: &BenchArgs,
    setup: &Setup,
    lights: &[(String, SphericalMap)],
    scene: &nbf::scene::Scene,
    app: App,
) -> anyhow::Result<Vec<nbf_cli::lab::bench::BenchRow>> {
    use nbf::render::methods::LightCoefficients;
    use nbf::render::surface::{ShadeMode, SurfaceShading};
    use nbf::render::{compare as cmp, shading};
    use nbf_cli::lab::bench::BenchRow;
    if app != App::Dpi {
        anyhow::bail!(
            "bench from surface points shades DPI scenes: {} is {}",
            scene.name,
            app.name().to_uppercase()
        );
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
    let (w, h, p, n) = (*w, *h, *p, *n);
    let fit = SgFit::default();
    let b = sweep_budgets(&a.scales, app, a.sg_max, a.tpi_sh_max, n);
    println!(
        "
{} (DPI from surface points): SH degrees {:?}, wavelet details {:?}, SG lobes {:?}",
        scene.name, b.sh_degrees, b.haar_details, b.sg_lobes
    );
    let sv = crate::surface::surface_view(ctx, p, models, scene, a.surface.max_edge, &a.common)?;
    let mode = ShadeMode::from(a.surface.shade);
    let mut r =
        SurfaceShading::with_variant(ctx, models, &sv.surface, &sv.lat, mode, (w, h), p, *variant)?;
    let variants = light_variants(lights, a.rotations.max(1));
    let refs: Vec<&SphericalMap> = variants.iter().map(|v| &v.2).collect();
    let tc = Instant::now();
    let cache = a.common.cache_dir();
    let (pc, _) = nbf::render::view_cache::trace_point_coefficients_cached(
        ctx,
        scene,
        &sv.surface,
        (&b, fit),
        64,
        cache.as_deref(),
    )?;
    let (index, gts) = shading::ground_truth(ctx, scene, w, h, app, &refs, 64)?;
    println!(
        "  {} points' coefficients and the ground truth of {} pixels under {} lights ({:.1} s)",
        sv.surface.len(),
        index.len(),
        refs.len(),
        tc.elapsed().as_secs_f64()
    );
    let mut rows = Vec::new();
    let mut light: Option<(usize, LightCoefficients)> = None;
    for (vi, (li, deg, rotated)) in variants.iter().enumerate() {
        let (lname, map) = &lights[*li];
        if light.as_ref().is_none_or(|l| l.0 != *li) {
            r.set_light(ctx, map)?;
            light = Some((*li, LightCoefficients::new(map, &b, fit)));
        }
        let lc = &light.as_ref().expect("set above").1;
        let gt = shading::to_image(w, h, &index, &gts[vi]);
        let e = output::auto_exposure(&gt);
        // Warm-up at another angle (pipelines compile, the rotation runs),
        // then the timed frame.
        r.frame(ctx, &scene.camera, light_r6(deg + 0.5))?;
        let t = r.frame(ctx, &scene.camera, light_r6(*deg))?;
        let neural = crate::surface::full_image(w, h, r.read_rgb(ctx)?);
        let mut frames = vec![(
            "neural",
            format!("{p:?}, {}", mode.name()),
            models.spec.latent / 3,
            neural,
            t.total(),
            true,
        )];
        let rot = light_rotation(*deg);
        let lr = lc.rotated((*deg != 0.0).then_some((&rot, rotated)));
        for basis in b.bases() {
            let f = basis.frame(ctx, &pc, &lr, p)?;
            let (rgb, interp_ms) = r.interpolate_points(ctx, &f.rgb)?;
            let image = crate::surface::full_image(w, h, rgb);
            // Each basis pays the frame's primary rays and its interpolation.
            let ms = f.ms + interp_ms + t.primary;
            frames.push((f.method, f.config, f.storage_floats, image, ms, f.device));
        }
        for (method, config, storage_floats, image, ms, device) in frames {
            let s = cmp::score(&image, &gt, e);
            rows.push(BenchRow {
                method,
                config,
                app: app.name(),
                storage_floats,
                scene: scene.name.clone(),
                light: lname.clone(),
                rotation_deg: *deg,
                dssim: s.dssim,
                rel_l1: s.rel_l1,
                psnr: s.psnr,
                ms,
                device,
            });
        }
        println!("  {lname} rotated {deg:5.1}°: {} frames scored", rows.len());
    }
    Ok(rows)
}

/// The sweep's table (markdown) and the storage each basis needs to match
/// the neural method at `p` (`per_channel`: the latent's numbers per
/// channel).
fn bench_table(sum: &[nbf_cli::lab::bench::Summary], p: Precision, per_channel: usize) -> String {
    use nbf_cli::lab::bench as bn;
    let neural_ref = sum
        .iter()
        .find(|s| s.method == "neural" && s.config.split(',').next() == Some(&format!("{p:?}")))
        .map(|s| s.mean_dssim)
        .unwrap_or(f64::NAN);
    let mut table = String::from(
        "| method | budget | storage/ch | x neural | mean DSSIM | mean rel. L1 | median ms/frame | timed on | frames |\n|---|---|---|---|---|---|---|---|---|\n",
    );
    for s in sum {
        table += &format!(
            "| {} | {} | {} | {:.1} | {:.4} | {:.4} | {:.3} | {} | {} |\n",
            s.method,
            s.config,
            s.storage_floats,
            s.storage_floats as f64 / per_channel as f64,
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
            Some(st) => format!("- {m}: {st:.0} numbers ({:.1}x)\n", st / per_channel as f64),
            None => format!(
                "- {m}: not reached up to {max} numbers ({:.1}x; best mean DSSIM {best:.4})\n",
                max as f64 / per_channel as f64
            ),
        };
    }
    table
}

/// Time per frame against error, and storage against error, side by side:
/// one line per method (per precision for neural), a point per budget.
fn pareto_charts(
    sum: &[nbf_cli::lab::bench::Summary],
    device: &str,
) -> anyhow::Result<image::RgbImage> {
    use nbf_cli::lab::{bench as bn, plot};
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
    let title1 = format!("time per frame vs error, {device}");
    let title2 = format!(
        "storage vs error ({} frames per point)",
        sum.first().map_or(0, |s| s.frames)
    );
    let c1 = plot::chart(
        &series,
        &plot::Axes {
            title: &title1,
            x_label: "median device time per frame (ms)",
            y_label: "mean DSSIM against the ground truth",
            log_x: true,
            log_y: true,
        },
    )?;
    let c2 = plot::chart(
        &storage_series,
        &plot::Axes {
            title: &title2,
            x_label: "stored numbers per pixel and channel",
            y_label: "mean DSSIM against the ground truth",
            log_x: true,
            log_y: true,
        },
    )?;
    Ok(plot::hstack(&[c1, c2]))
}
