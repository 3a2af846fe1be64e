//! `nbf animate --orbit N`: a moving camera over a surface scene. N views
//! on a circle about the vertical through the scene's framing target (the
//! light fixed, or turning by `--light-degrees` over the orbit); per frame
//! and shading mode the neural frame's DSSIM against the ground truth traced
//! at each pixel's own point, and its device time split into primary rays,
//! shading and interpolation. Writes frames.csv, contact.png (a row per
//! method, a column per frame) and orbit.png (error and time per frame).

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

/// One neural frame of the orbit.
struct OrbitFrame {
    mode: ShadeMode,
    image: Image,
    times: SurfaceFrameTimes,
}

/// `nbf animate --orbit N` on `scene` (DPI), `frames` views.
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
    let Setup {
        w,
        h,
        ctx,
        p,
        models,
        ..
    } = setup;
    let (w, h) = (*w, *h);
    if scene.app() != App::Dpi {
        anyhow::bail!("--orbit shades DPI scenes: glossy transport depends on the view");
    }
    let sv = surface_view(ctx, *p, models, scene, max_edge, common)?;
    let mut renderers = Vec::new();
    for mode in [ShadeMode::Points, ShadeMode::Pixels] {
        let mut r = SurfaceShading::new(ctx, models, &sv.surface, &sv.lat, mode, (w, h), *p)?;
        r.set_light(ctx, light)?;
        // Warm-up: pipelines compile on first use.
        r.frame(ctx, &scene.camera, light_r6(0.5))?;
        renderers.push(r);
    }
    let mut rows: Vec<(usize, OrbitFrame, f64)> = Vec::new();
    let mut gts: Vec<Image> = Vec::new();
    let mut exposure = None;
    for k in 0..frames {
        let camera = orbit_camera(&scene.camera, k, frames);
        let deg = light_degrees * k as f32 / frames as f32;
        let lit = if deg != 0.0 {
            light.rotated(&light_rotation(deg), 2)
        } else {
            light.clone()
        };
        let mut view = scene.clone();
        view.camera = camera;
        let (index, mut vals) = shading::ground_truth(ctx, &view, w, h, App::Dpi, &[&lit], 64)?;
        let gt = shading::to_image(w, h, &index, &vals.remove(0));
        let e = *exposure.get_or_insert_with(|| output::auto_exposure(&gt));
        for r in renderers.iter_mut() {
            let times = r.frame(ctx, &camera, light_r6(deg))?;
            let image = full_image(w, h, r.read_rgb(ctx)?);
            let dssim = cmp::score(&image, &gt, e).dssim;
            let mode = r.mode();
            rows.push((k, OrbitFrame { mode, image, times }, dssim));
        }
        gts.push(gt);
        if !common.quiet {
            let d: Vec<String> = rows
                .iter()
                .rev()
                .take(2)
                .map(|r| format!("{:.4}", r.2))
                .collect();
            println!("  frame {k}: DSSIM points {}, pixels {}", d[1], d[0]);
        }
    }
    let e = exposure.unwrap_or(1.0);
    write_orbit(out, &rows, &gts, e, &ctx.caps().device_name)
}

/// frames.csv, contact.png and orbit.png; prints the medians per mode.
fn write_orbit(
    out: &Path,
    rows: &[(usize, OrbitFrame, f64)],
    gts: &[Image],
    exposure: f32,
    device: &str,
) -> anyhow::Result<()> {
    let mut csv =
        String::from("frame,method,mode,dssim,ms,primary_ms,shading_ms,interpolation_ms\n");
    for (k, f, d) in rows {
        let t = &f.times;
        csv += &format!(
            "{k},neural,{},{d:.6},{:.4},{:.4},{:.4},{:.4}\n",
            f.mode.name(),
            t.total(),
            t.primary,
            t.shading,
            t.interpolation
        );
    }
    output::write_text(&out.join("frames.csv"), &csv)?;
    println!("\n| mode | median DSSIM | median ms/frame | primary | shading | interpolation |");
    println!("|---|---|---|---|---|---|");
    let mut dssim_series = Vec::new();
    let mut ms_series = Vec::new();
    for mode in [ShadeMode::Points, ShadeMode::Pixels] {
        let of: Vec<&(usize, OrbitFrame, f64)> = rows.iter().filter(|r| r.1.mode == mode).collect();
        let med = |f: &dyn Fn(&(usize, OrbitFrame, f64)) -> f64| {
            let mut v: Vec<f64> = of.iter().map(|r| f(r)).collect();
            v.sort_by(f64::total_cmp);
            v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
        };
        println!(
            "| {} | {:.4} | {:.3} | {:.3} | {:.3} | {:.3} |",
            mode.name(),
            med(&|r| r.2),
            med(&|r| r.1.times.total()),
            med(&|r| r.1.times.primary),
            med(&|r| r.1.times.shading),
            med(&|r| r.1.times.interpolation)
        );
        let color = if mode == ShadeMode::Points {
            [31, 119, 180]
        } else {
            [214, 39, 40]
        };
        let name = format!("neural, {}", mode.name());
        let pts = |f: &dyn Fn(&(usize, OrbitFrame, f64)) -> f64| {
            of.iter().map(|r| (r.0 as f64, f(r))).collect::<Vec<_>>()
        };
        dssim_series.push(plot::Series {
            name: name.clone(),
            color,
            points: pts(&|r| r.2),
        });
        ms_series.push(plot::Series {
            name,
            color,
            points: pts(&|r| r.1.times.total()),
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
        log_y: false,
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

/// A row of frames per method (ground truth, then each mode), captioned.
fn contact_sheet(rows: &[(usize, OrbitFrame, f64)], gts: &[Image], e: f32) -> image::RgbImage {
    let tm = |img: &Image| output::to_rgb8(img, e);
    let mut strips = Vec::new();
    let gt: Vec<image::RgbImage> = gts.iter().map(tm).collect();
    let caps: Vec<Vec<String>> = (0..gts.len()).map(|k| vec![format!("gt {k}")]).collect();
    strips.push(figure::panel_row(
        &gt.iter().zip(caps).collect::<Vec<_>>(),
        128,
    ));
    for mode in [ShadeMode::Points, ShadeMode::Pixels] {
        let of: Vec<&(usize, OrbitFrame, f64)> = rows.iter().filter(|r| r.1.mode == mode).collect();
        let imgs: Vec<image::RgbImage> = of.iter().map(|r| tm(&r.1.image)).collect();
        let caps = of
            .iter()
            .map(|r| vec![format!("{} {:.4}", mode.name(), r.2)]);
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
