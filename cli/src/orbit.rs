//! `nbf animate --orbit N`: a moving camera over a surface scene. N views
//! on a circle about the vertical through the scene's framing target (the
//! light fixed, or turning by `--light-degrees` over the orbit); per frame,
//! for the network in both shading modes and for each basis at equal
//! storage, the DSSIM against the ground truth traced at each pixel's own
//! point and the device time split into primary rays, shading and
//! interpolation. Writes frames.csv, contact.png (a row per method, a
//! column per frame) and orbit.png (error and time per frame).

use std::path::Path;

use glam::Quat;
use nbf::metrics::Image;
use nbf::precompute::App;
use nbf::render::surface::{ShadeMode, SurfaceFrameTimes, SurfaceShading};
use nbf::render::{compare as cmp, output, shading};
use nbf::scene::{Camera, Scene};
use nbf::sphere::octahedral::SphericalMap;
use nbf_cli::lab::{figure, plot};

use crate::apps::{Setup, light_r6, light_rotation};
use crate::surface::{full_image, surface_view};

/// The camera of frame `k` of `n`: `c`'s eye turned about the vertical
/// through its target by 360·k/n degrees.
pub fn orbit_camera(c: &Camera, k: usize, n: usize) -> Camera {
    let turn = Quat::from_rotation_z(std::f32::consts::TAU * k as f32 / n.max(1) as f32);
    Camera {
        eye: c.target + turn * (c.eye - c.target),
        ..*c
    }
}

/// One method's frame of the orbit.
struct OrbitRow {
    frame: usize,
    method: &'static str,
    /// Where the network ran (the bases are interpolated as the points mode).
    mode: ShadeMode,
    image: Image,
    times: SurfaceFrameTimes,
    dssim: f64,
}

impl OrbitRow {
    /// The row's series: "neural, points", "neural, pixels", "sh", ….
    fn label(&self) -> String {
        if self.method == "neural" {
            format!("neural, {}", self.mode.name())
        } else {
            self.method.to_string()
        }
    }
}

/// The series of an orbit's rows, in the order they first appear.
fn labels(rows: &[OrbitRow]) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for r in rows {
        if !out.contains(&r.label()) {
            out.push(r.label());
        }
    }
    out
}

/// `nbf animate --orbit N` on `scene` (DPI), `frames` views: the network in
/// both modes and every basis at equal storage, its colours per point
/// interpolated as the network's are.
#[allow(clippy::too_many_arguments)]
pub fn orbit(
    setup: &Setup,
    scene: &Scene,
    max_edge: Option<f32>,
    common: &crate::apps::CommonArgs,
    light: &SphericalMap,
    frames: usize,
    light_degrees: f32,
    out: &Path,
) -> anyhow::Result<()> {
    use nbf::render::methods::{Basis, Budgets, LightCoefficients, SgFit};
    let Setup {
        w,
        h,
        ctx,
        p,
        models,
        ..
    } = setup;
    let (w, h, p) = (*w, *h, *p);
    let sv = surface_view(ctx, p, models, scene, max_edge, common)?;
    let mut renderers = Vec::new();
    for mode in [ShadeMode::Points, ShadeMode::Pixels] {
        let mut r = SurfaceShading::new(ctx, models, &sv.surface, &sv.lat, mode, (w, h), p)?;
        r.set_light(ctx, light)?;
        // Warm-up: pipelines compile on first use.
        r.frame(ctx, &scene.camera, light_r6(0.5))?;
        renderers.push(r);
    }
    let (b, fit) = (Budgets::equal_storage(), SgFit::default());
    let cache = common.cache_dir();
    let (pc, _) = nbf::render::view_cache::trace_point_coefficients_cached(
        ctx,
        scene,
        &sv.surface,
        (&b, fit),
        64,
        cache.as_deref(),
    )?;
    let lc = LightCoefficients::new(light, &b, fit);
    let mut rows: Vec<OrbitRow> = Vec::new();
    let mut gts: Vec<Image> = Vec::new();
    let mut exposure = None;
    // Each basis's colours per point, made again only when the light turns.
    let mut basis_points: Vec<Option<(f32, Vec<[f32; 3]>)>> = vec![None; 3];
    for k in 0..frames {
        let camera = orbit_camera(&scene.camera, k, frames);
        let deg = light_degrees * k as f32 / frames as f32;
        let rot = light_rotation(deg);
        let lit = crate::apps::rotated_light(light, deg);
        let mut view = scene.clone();
        view.camera = camera;
        let (index, mut vals) = shading::ground_truth(ctx, &view, w, h, App::Dpi, &[&lit], 64)?;
        let gt = shading::to_image(w, h, &index, &vals.remove(0));
        let e = *exposure.get_or_insert_with(|| output::auto_exposure(&gt));
        let mut primary = 0.0;
        for r in renderers.iter_mut() {
            let times = r.frame(ctx, &camera, light_r6(deg))?;
            let image = full_image(w, h, r.read_rgb(ctx)?);
            let dssim = cmp::score(&image, &gt, e).dssim;
            primary = times.primary;
            let (frame, mode) = (k, r.mode());
            rows.push(OrbitRow {
                frame,
                method: "neural",
                mode,
                image,
                times,
                dssim,
            });
        }
        let lr = lc.rotated((deg != 0.0).then_some((&rot, &lit)));
        for (basis, cached) in Basis::EQUAL_STORAGE
            .into_iter()
            .zip(basis_points.iter_mut())
        {
            let mut shading_ms = 0.0;
            if cached.as_ref().is_none_or(|c| c.0 != deg) {
                let f = basis.frame(ctx, &pc, &lr, p)?;
                shading_ms = f.ms;
                *cached = Some((deg, f.rgb));
            }
            let colours = &cached.as_ref().expect("made above").1;
            let (rgb, interpolation) = renderers[0].interpolate_points(ctx, colours)?;
            let image = full_image(w, h, rgb);
            let dssim = cmp::score(&image, &gt, e).dssim;
            let times = SurfaceFrameTimes {
                primary,
                rotation: 0.0,
                shading: shading_ms,
                interpolation,
            };
            let (frame, mode, method) = (k, ShadeMode::Points, basis.name());
            rows.push(OrbitRow {
                frame,
                method,
                mode,
                image,
                times,
                dssim,
            });
        }
        gts.push(gt);
        if !common.quiet {
            let d: Vec<String> = rows
                .iter()
                .filter(|r| r.frame == k)
                .map(|r| format!("{} {:.4}", r.label(), r.dssim))
                .collect();
            println!("  frame {k}: DSSIM {}", d.join(", "));
        }
    }
    let e = exposure.unwrap_or(1.0);
    write_orbit(out, &rows, &gts, e, &ctx.caps().device_name)
}

/// frames.csv, contact.png and orbit.png; prints the medians per series.
fn write_orbit(
    out: &Path,
    rows: &[OrbitRow],
    gts: &[Image],
    exposure: f32,
    device: &str,
) -> anyhow::Result<()> {
    let mut csv =
        String::from("frame,method,mode,dssim,ms,primary_ms,shading_ms,interpolation_ms\n");
    for r in rows {
        let t = &r.times;
        csv += &format!(
            "{},{},{},{:.6},{:.4},{:.4},{:.4},{:.4}\n",
            r.frame,
            r.method,
            r.mode.name(),
            r.dssim,
            t.total(),
            t.primary,
            t.shading,
            t.interpolation
        );
    }
    output::write_text(&out.join("frames.csv"), &csv)?;
    println!("\n| method | median DSSIM | median ms/frame | primary | shading | interpolation |");
    println!("|---|---|---|---|---|---|");
    let mut dssim_series = Vec::new();
    let mut ms_series = Vec::new();
    let palette = [[230, 110, 0], [170, 60, 0]];
    for (i, label) in labels(rows).into_iter().enumerate() {
        let of: Vec<&OrbitRow> = rows.iter().filter(|r| r.label() == label).collect();
        let med = |f: &dyn Fn(&OrbitRow) -> f64| {
            let mut v: Vec<f64> = of.iter().map(|r| f(r)).collect();
            v.sort_by(f64::total_cmp);
            v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
        };
        println!(
            "| {label} | {:.4} | {:.3} | {:.3} | {:.3} | {:.3} |",
            med(&|r| r.dssim),
            med(&|r| r.times.total()),
            med(&|r| r.times.primary),
            med(&|r| r.times.shading),
            med(&|r| r.times.interpolation)
        );
        let method = of.first().map_or("", |r| r.method);
        let color = match (method, i) {
            ("neural", i) => palette[i.min(1)],
            (m, _) => plot::method_color(m),
        };
        let pts = |f: &dyn Fn(&OrbitRow) -> f64| {
            of.iter()
                .map(|r| (r.frame as f64, f(r)))
                .collect::<Vec<_>>()
        };
        dssim_series.push(plot::Series {
            name: label.clone(),
            color,
            points: pts(&|r| r.dssim),
        });
        ms_series.push(plot::Series {
            name: label,
            color,
            points: pts(&|r| r.times.total()),
        });
    }
    let titles = [
        format!("DSSIM against the ground truth per frame, {device}"),
        format!("device time per frame, {device}"),
    ];
    let axes = |title, y_label| plot::Axes {
        title,
        x_label: "frame",
        y_label,
        log_x: false,
        log_y: true,
    };
    let charts = [
        plot::chart(&dssim_series, &axes(&titles[0], "DSSIM"))?,
        plot::chart(&ms_series, &axes(&titles[1], "ms"))?,
    ];
    output::write_rgb8_png(&out.join("orbit.png"), &plot::hstack(&charts))?;
    let sheet = contact_sheet(rows, gts, exposure);
    output::write_rgb8_png(&out.join("contact.png"), &sheet)?;
    println!(
        "wrote {}, {} and {}",
        out.join("frames.csv").display(),
        out.join("contact.png").display(),
        out.join("orbit.png").display()
    );
    Ok(())
}

/// A row of frames per series (the ground truth first), captioned.
fn contact_sheet(rows: &[OrbitRow], gts: &[Image], e: f32) -> image::RgbImage {
    let tm = |img: &Image| output::to_rgb8(img, e);
    let mut strips = Vec::new();
    let gt: Vec<image::RgbImage> = gts.iter().map(tm).collect();
    let caps: Vec<Vec<String>> = (0..gts.len()).map(|k| vec![format!("gt {k}")]).collect();
    strips.push(figure::panel_row(
        &gt.iter().zip(caps).collect::<Vec<_>>(),
        128,
    ));
    for label in labels(rows) {
        let of: Vec<&OrbitRow> = rows.iter().filter(|r| r.label() == label).collect();
        let imgs: Vec<image::RgbImage> = of.iter().map(|r| tm(&r.image)).collect();
        let caps = of
            .iter()
            .map(|r| vec![label.clone(), format!("{:.4}", r.dssim)]);
        strips.push(figure::panel_row(
            &imgs.iter().zip(caps).collect::<Vec<_>>(),
            128,
        ));
    }
    let w = strips.iter().map(|s| s.width()).max().unwrap_or(1);
    let h = strips.iter().map(|s| s.height()).sum::<u32>().max(1);
    let mut sheet = image::RgbImage::new(w, h);
    let mut y = 0;
    for s in &strips {
        image::imageops::replace(&mut sheet, s, 0, y as i64);
        y += s.height();
    }
    sheet
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    #[test]
    fn orbit_cameras_circle_the_target() {
        let c = Camera {
            eye: Vec3::new(3.0, -4.0, 2.0),
            target: Vec3::new(0.5, 0.5, 0.0),
            fov_y: 40.0,
        };
        for k in 0..8 {
            let o = orbit_camera(&c, k, 8);
            assert!(((o.eye - o.target).length() - (c.eye - c.target).length()).abs() < 1e-4);
            assert!((o.eye.z - c.eye.z).abs() < 1e-5 && o.target == c.target);
        }
        assert!(
            (orbit_camera(&c, 4, 8).eye - (2.0 * c.target - c.eye).with_z(c.eye.z)).length() < 1e-4
        );
    }
}
