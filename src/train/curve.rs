//! Training curves as a PNG: plotters draws the series and the grid (its
//! bitmap backend, no font dependency); the captions are drawn with the
//! 8×8 bitmap font of [`crate::render::figure`].

use std::path::Path;

use plotters::prelude::*;

use super::trainer::LogPoint;
use crate::error::{Error, Result};

/// Loss (total, L_ED, L_DPI; moving average over 50 steps) and the
/// validation DPI error against the step, log-scale y, 800×480.
pub fn plot(points: &[LogPoint], path: &Path) -> Result<()> {
    let (w, h) = (800u32, 480u32);
    let mut buf = vec![0u8; (w * h * 3) as usize];
    let bad = |e: String| Error::BadFile {
        path: path.to_path_buf(),
        why: format!("plotting failed: {e}"),
    };
    let smooth = |f: &dyn Fn(&LogPoint) -> f32| -> Vec<(f32, f32)> {
        let mut out = Vec::new();
        let mut acc = std::collections::VecDeque::new();
        for p in points {
            acc.push_back(f(p));
            if acc.len() > 50 {
                acc.pop_front();
            }
            out.push((p.step as f32, acc.iter().sum::<f32>() / acc.len() as f32));
        }
        out
    };
    let series = [
        (smooth(&|p| p.loss), RGBColor(240, 240, 240), "loss"),
        (smooth(&|p| p.l_ed), RGBColor(90, 170, 255), "L_ED"),
        (smooth(&|p| p.l_dpi), RGBColor(255, 150, 60), "L_DPI"),
        (
            points
                .iter()
                .filter(|p| p.val_dpi.is_finite())
                .map(|p| (p.step as f32, p.val_dpi))
                .collect(),
            RGBColor(120, 230, 120),
            "validation DPI",
        ),
    ];
    let vals = series
        .iter()
        .flat_map(|s| s.0.iter().map(|p| p.1))
        .filter(|v| *v > 0.0);
    let (lo, hi) = vals.fold((f32::MAX, f32::MIN), |(a, b), v| (a.min(v), b.max(v)));
    let (lo, hi) = if lo < hi {
        (lo * 0.8, hi * 1.25)
    } else {
        (1e-3, 10.0)
    };
    let steps = points.last().map_or(1, |p| p.step.max(1)) as f32;
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&BLACK).map_err(|e| bad(e.to_string()))?;
        let mut chart = ChartBuilder::on(&root)
            .margin(30)
            .build_cartesian_2d(0f32..steps, (lo..hi).log_scale())
            .map_err(|e| bad(e.to_string()))?;
        chart
            .configure_mesh()
            .x_labels(0)
            .y_labels(0)
            .light_line_style(RGBColor(40, 40, 40))
            .bold_line_style(RGBColor(70, 70, 70))
            .axis_style(RGBColor(150, 150, 150))
            .draw()
            .map_err(|e| bad(e.to_string()))?;
        for (pts, color, _) in &series {
            let pts: Vec<(f32, f32)> = pts.iter().copied().filter(|p| p.1 > 0.0).collect();
            chart
                .draw_series(LineSeries::new(pts, color.stroke_width(2)))
                .map_err(|e| bad(e.to_string()))?;
        }
        root.present().map_err(|e| bad(e.to_string()))?;
    }
    let mut img = image::RgbImage::from_raw(w, h, buf).expect("buffer of w*h*3");
    use crate::render::figure::draw_text;
    let white = image::Rgb([230, 230, 230]);
    draw_text(
        &mut img,
        30,
        8,
        &format!("step 0 .. {steps}; y log scale {lo:.3} .. {hi:.3}"),
        1,
        white,
    );
    for (k, (_, c, name)) in series.iter().enumerate() {
        draw_text(
            &mut img,
            560,
            40 + 12 * k as u32,
            name,
            1,
            image::Rgb([c.0, c.1, c.2]),
        );
    }
    crate::render::output::write_rgb8_png(path, &img)
}

/// Reads the `curve.csv` that `nbf train` appends to (step,loss,l_ed,l_dpi,val_dpi);
/// a resumed run repeats the steps after its checkpoint: the last row of a step wins.
pub fn read_csv(path: &Path) -> Result<Vec<LogPoint>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::Io {
        path: path.to_path_buf(),
        source: e,
    })?;
    Ok(text
        .lines()
        .skip(1)
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f.len() == 5).then(|| LogPoint {
                step: f[0].parse().unwrap_or(0),
                loss: f[1].parse().unwrap_or(f32::NAN),
                l_ed: f[2].parse().unwrap_or(f32::NAN),
                l_dpi: f[3].parse().unwrap_or(f32::NAN),
                val_dpi: f[4].parse().unwrap_or(f32::NAN),
                val_tpi: f32::NAN,
            })
        })
        .fold(Vec::<LogPoint>::new(), |mut v, p| {
            while v.last().is_some_and(|q| q.step >= p.step) {
                v.pop();
            }
            v.push(p);
            v
        }))
}
