//! Line charts with log-log axes for `nbf bench` (run time or storage
//! against error) and `nbf animate` (frame-to-frame change per frame):
//! plotters draws the grid, the series and their points (bitmap backend,
//! no font dependency); the axis values and the legend are drawn with the
//! 8×8 font of [`crate::render::figure`].

use image::{Rgb, RgbImage};
use plotters::prelude::*;

use super::figure::draw_text;
use crate::error::{Error, Result};

/// One named series of (x, y) points, drawn in order.
pub struct Series {
    pub name: String,
    pub color: [u8; 3],
    pub points: Vec<(f64, f64)>,
}

/// Colours the methods keep in every chart.
pub fn method_color(method: &str) -> [u8; 3] {
    match method {
        "neural" | "neural F16Storage" | "neural F16Arith" => [255, 140, 40],
        "neural F32" => [255, 210, 90],
        "sh" => [90, 170, 255],
        "wavelet" => [120, 230, 120],
        "sg" => [230, 110, 230],
        "gt" => [230, 230, 230],
        _ => [180, 180, 180],
    }
}

/// Axes of a chart.
pub struct Axes<'a> {
    pub title: &'a str,
    pub x_label: &'a str,
    pub y_label: &'a str,
    pub log_x: bool,
    pub log_y: bool,
}

fn range(vals: impl Iterator<Item = f64>, log: bool) -> (f64, f64) {
    let (lo, hi) = vals
        .filter(|v| v.is_finite() && (!log || *v > 0.0))
        .fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(v), b.max(v)));
    if lo > hi {
        return if log { (1e-3, 1.0) } else { (0.0, 1.0) };
    }
    if log {
        let (lo, hi) = if lo == hi {
            (lo / 2.0, hi * 2.0)
        } else {
            (lo, hi)
        };
        (lo / 1.5, hi * 1.5)
    } else {
        let pad = ((hi - lo) * 0.08).max(1e-9);
        (lo - pad, hi + pad)
    }
}

/// Draws `series` into an 800×520 image.
pub fn chart(series: &[Series], axes: &Axes) -> Result<RgbImage> {
    let (w, h) = (800u32, 520u32);
    let mut buf = vec![0u8; (w * h * 3) as usize];
    let bad = |e: String| Error::arg("plot", format!("plotting failed: {e}"));
    let (x0, x1) = range(
        series.iter().flat_map(|s| s.points.iter().map(|p| p.0)),
        axes.log_x,
    );
    let (y0, y1) = range(
        series.iter().flat_map(|s| s.points.iter().map(|p| p.1)),
        axes.log_y,
    );
    // Map to the drawn coordinates (log10 where asked) and draw linear axes:
    // one code path for every combination.
    let tx = |v: f64| if axes.log_x { v.log10() } else { v };
    let ty = |v: f64| if axes.log_y { v.log10() } else { v };
    let (cx0, cx1, cy0, cy1) = (tx(x0), tx(x1), ty(y0), ty(y1));
    let (left, top, right, bottom) = (70u32, 40u32, 190u32, 50u32);
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&BLACK).map_err(|e| bad(e.to_string()))?;
        let area = root.margin(top, bottom, left, right);
        let mut c = ChartBuilder::on(&area)
            .build_cartesian_2d(cx0..cx1, cy0..cy1)
            .map_err(|e| bad(e.to_string()))?;
        c.configure_mesh()
            .x_labels(0)
            .y_labels(0)
            .light_line_style(RGBColor(40, 40, 40))
            .bold_line_style(RGBColor(70, 70, 70))
            .axis_style(RGBColor(150, 150, 150))
            .draw()
            .map_err(|e| bad(e.to_string()))?;
        for s in series {
            let col = RGBColor(s.color[0], s.color[1], s.color[2]);
            let pts: Vec<(f64, f64)> = s
                .points
                .iter()
                .filter(|p| {
                    p.0.is_finite()
                        && p.1.is_finite()
                        && (!axes.log_x || p.0 > 0.0)
                        && (!axes.log_y || p.1 > 0.0)
                })
                .map(|p| (tx(p.0), ty(p.1)))
                .collect();
            c.draw_series(LineSeries::new(pts.clone(), col.stroke_width(2)))
                .map_err(|e| bad(e.to_string()))?;
            c.draw_series(pts.iter().map(|&p| Circle::new(p, 4, col.filled())))
                .map_err(|e| bad(e.to_string()))?;
        }
        root.present().map_err(|e| bad(e.to_string()))?;
    }
    let mut img = RgbImage::from_raw(w, h, buf).expect("buffer of w*h*3");
    let white = Rgb([230, 230, 230]);
    let grey = Rgb([160, 160, 160]);
    draw_text(&mut img, left, 12, axes.title, 1, white);
    let fmt = |v: f64| {
        if v != 0.0 && v.abs() < 1e-3 {
            format!("{v:.1e}")
        } else if v.abs() >= 100.0 {
            format!("{v:.0}")
        } else if v.abs() >= 1.0 {
            format!("{v:.2}")
        } else {
            format!("{v:.4}")
        }
    };
    let (pw, ph) = (w - left - right, h - top - bottom);
    // Axis values at the ends and the middle (geometric middle on log axes).
    for k in 0..3u32 {
        let f = k as f64 / 2.0;
        let xv = if axes.log_x {
            10f64.powf(cx0 + f * (cx1 - cx0))
        } else {
            cx0 + f * (cx1 - cx0)
        };
        let yv = if axes.log_y {
            10f64.powf(cy0 + f * (cy1 - cy0))
        } else {
            cy0 + f * (cy1 - cy0)
        };
        let px = left + (f * pw as f64) as u32;
        draw_text(
            &mut img,
            px.saturating_sub(20),
            top + ph + 6,
            &fmt(xv),
            1,
            grey,
        );
        let py = top + ph - (f * ph as f64) as u32;
        draw_text(&mut img, 4, py.saturating_sub(4), &fmt(yv), 1, grey);
    }
    let log = |on: bool| if on { " (log)" } else { "" };
    draw_text(
        &mut img,
        left,
        h - 18,
        &format!("{}{}", axes.x_label, log(axes.log_x)),
        1,
        white,
    );
    draw_text(
        &mut img,
        4,
        26,
        &format!("{}{}", axes.y_label, log(axes.log_y)),
        1,
        white,
    );
    for (k, s) in series.iter().enumerate() {
        draw_text(
            &mut img,
            w - right + 12,
            top + 14 * k as u32,
            &s.name,
            1,
            Rgb(s.color),
        );
    }
    Ok(img)
}

/// Side by side (same height).
pub fn hstack(images: &[RgbImage]) -> RgbImage {
    let w = images.iter().map(|i| i.width()).sum::<u32>().max(1);
    let h = images.iter().map(|i| i.height()).max().unwrap_or(1);
    let mut out = RgbImage::new(w, h);
    let mut x = 0;
    for i in images {
        image::imageops::replace(&mut out, i, x as i64, 0);
        x += i.width();
    }
    out
}
