//! `nbf stress`: the numerical stress report.

use std::time::Instant;

use nbf::kernels::Precision;
use nbf::precompute::App;
use nbf::render::methods::{Budgets, SgFit};
use nbf::render::{output, shading};
use nbf::sphere::octahedral::SphericalMap;
use nbf::vk::ContextOptions;

use crate::apps::*;
use crate::choices::*;

/// `nbf stress`.
#[derive(clap::Args)]
pub struct StressArgs {
    #[arg(long, default_value = "builtin:teapot")]
    pub scene: String,
    #[arg(long, default_value = "builtin:sky")]
    pub env: String,
    #[arg(long, default_value = "24x24")]
    pub res: Res,
    #[arg(long, default_value = "out/stress")]
    pub out: std::path::PathBuf,
    #[command(flatten)]
    pub common: CommonArgs,
}

pub fn stress(opts: &ContextOptions, requested: Requested, a: StressArgs) -> anyhow::Result<()> {
    use nbf_cli::lab::stress::{self as st, StressLight};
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
    println!(
        "nbf stress: {} under {}, {w}x{h}, {}, on {} ({p:?})",
        scene.name,
        a.env,
        app.name().to_uppercase(),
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
    let ctx_m = Nets {
        ctx: &ctx,
        models: &models,
        mlp_variant: variant,
    };
    md += &dynamic_range_table(ctx_m, (&nv.lat, &v), &lights, &precisions)?;
    if app == App::Dpi {
        md += &colour_table(ctx_m, (&nv.lat, &v), gt_lights.len() - 1, p)?;
    }
    md += &refused_lights(&light, n);
    md += &special_maps_table(ctx_m, &light, &a.env, p)?;
    md += &rotation_chains_table(ctx_m, &light)?;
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

use nbf_cli::lab::stress::Nets;

/// The view's latents and its traced coefficients and ground truths.
type View<'a> = (
    &'a nbf::precompute::Latents,
    &'a nbf::render::methods::ViewCoefficients,
);

/// Every method under the scaled and the extreme lights, per precision:
/// relative L1 against the ground truth, non-finite outputs, saturations.
fn dynamic_range_table(
    nets: Nets,
    (lat, v): View,
    lights: &[nbf_cli::lab::stress::StressLight],
    precisions: &[Precision],
) -> anyhow::Result<String> {
    use nbf_cli::lab::stress as st;
    let mut md = String::new();
    md += &format!(
        "## Dynamic range ({} pixels; relative L1 vs GT, non-finite outputs, fp16 saturations)\n\n| light | precision | neural | sh | wavelet | sg | non-finite | saturated |\n|---|---|---|---|---|---|---|---|\n",
        v.pixels()
    );
    for &q in precisions {
        let rows = st::lights(nets, lat, v, lights, q)?;
        for l in lights {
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
    Ok(md)
}

/// Uniform lights of saturated colours (DPI is linear per channel: a
/// channel the light lacks must stay dark); `white` is the view's index of
/// its white light's ground truth.
fn colour_table(nets: Nets, (lat, v): View, white: usize, p: Precision) -> anyhow::Result<String> {
    use nbf_cli::lab::stress as st;
    let cols = st::check_colours(6, 1);
    let rows = st::colours(nets, lat, v, white, &cols, p)?;
    let mut md = String::from(
        "\n## Colour (uniform lights; per-channel mean of the frame, neural vs GT)\n\n| light R, G, B | neural R, G, B | GT R, G, B | worst lit channel: relative error | dark channels: error / brightest GT |\n|---|---|---|---|---|\n",
    );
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
    Ok(md)
}

/// Lights the renderer must refuse, and what it said.
fn refused_lights(light: &SphericalMap, n: usize) -> String {
    let mut md = String::new();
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
    md
}

/// The special transport maps (fully occluded, fully open, grazing, a
/// one-texel opening) under `light` (named `env`).
fn special_maps_table(
    nets: Nets,
    light: &SphericalMap,
    env: &str,
    p: Precision,
) -> anyhow::Result<String> {
    use nbf_cli::lab::stress as st;
    let mut md = String::new();
    let sp = st::special(nets, light, p)?;
    md += &format!(
        "\n## Special transport maps (DPI under {}; neural on the device in {p:?}, the bases on the CPU)\n\n| map | GT (lum) | neural | sh | wavelet | sg |\n|---|---|---|---|---|---|\n",
        env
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
    Ok(md)
}

/// Chains of small rotations against one rotation by their sum.
fn rotation_chains_table(nets: Nets, light: &SphericalMap) -> anyhow::Result<String> {
    use nbf_cli::lab::stress as st;
    let mut md = String::new();
    let drift = st::rotation_drift(nets, light, 3.6, &[1, 10, 100])?;
    md += "\n## Rotation chains (k steps of 3.6 deg about a tilted axis vs one rotation by 3.6k deg)\n\n| k | neural chain vs E(rotated map) | neural once vs E(rotated map) | SH chain vs once (L2) | wavelet: map resampled k times vs once (L2) |\n|---|---|---|---|---|\n";
    for d in &drift {
        md += &format!(
            "| {} | {:.4} | {:.4} | {:.2e} | {:.4} |\n",
            d.steps, d.neural_chain, d.neural_once, d.sh_chain, d.wavelet_chain
        );
    }
    Ok(md)
}
