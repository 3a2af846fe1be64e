//! Line charts with log-log axes for `nbf bench` (run time or storage
//! against error) and `nbf animate` (frame-to-frame change per frame):
//! plotters draws the gridlines, the series and their points (bitmap
//! backend, no font dependency); the title, the tick labels and the legend
//! are drawn with the 8×8 font of [`crate::lab::figure`].

use image::{Rgb, RgbImage};
use plotters::prelude::*;

use super::figure::draw_text;
use nbf::error::{Error, Result};

/// One named series of (x, y) points, drawn in order.
pub struct Series {
    /// The legend's name for it.
    pub name: String,
    /// Its colour (RGB).
    pub color: [u8; 3],
    /// The points, joined by a line.
    pub points: Vec<(f64, f64)>,
}

/// Colours the methods keep in every chart (dark enough to read on white).
pub fn method_color(method: &str) -> [u8; 3] {
    match method {
        "neural" | "neural F16Storage" | "neural F16Arith" => [230, 110, 0],
        "neural F32" => [170, 120, 0],
        "sh" => [20, 100, 220],
        "wavelet" => [30, 150, 50],
        "sg" => [180, 40, 180],
        "gt" => [60, 60, 60],
        _ => [120, 120, 120],
    }
}

/// Axes of a chart: the title says what was measured and on which device,
/// the labels name each axis with its unit.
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

/// Round tick values in [lo, hi]: 1-2-5 steps on a linear axis, decades (and
/// 2 and 5 within them, when the axis spans few) on a log axis, falling back
/// to linear steps when a log axis spans less than a decade.
pub fn ticks(lo: f64, hi: f64, log: bool) -> Vec<f64> {
    if log && lo > 0.0 {
        let (a, b) = (lo.log10().floor() as i32, hi.log10().ceil() as i32);
        let mults: &[f64] = if b - a <= 3 { &[1.0, 2.0, 5.0] } else { &[1.0] };
        let every = ((b - a) as usize).div_ceil(8).max(1);
        let v: Vec<f64> = (a..=b)
            .step_by(every)
            .flat_map(|e| mults.iter().map(move |m| decade(*m, e)))
            .filter(|x| *x >= lo && *x <= hi)
            .collect();
        if v.len() >= 2 {
            return v;
        }
    }
    let raw = (hi - lo) / 6.0;
    if raw.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
        return vec![lo];
    }
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let mut v = Vec::new();
    let mut x = (lo / step).ceil() * step;
    while x <= hi + 1e-9 * step {
        v.push(if x.abs() < 1e-12 * step { 0.0 } else { x });
        x += step;
    }
    v
}

/// m · 10^e, correctly rounded for negative e too.
fn decade(m: f64, e: i32) -> f64 {
    if e < 0 {
        m / 10f64.powi(-e)
    } else {
        m * 10f64.powi(e)
    }
}

/// A tick's label: short, exponent form for very small or large values.
fn tick_label(v: f64) -> String {
    if v == 0.0 {
        return "0".into();
    }
    if v.abs() < 1e-3 || v.abs() >= 1e5 {
        return format!("{v:.0e}");
    }
    let s = format!("{v:.4}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    s.to_string()
}

const INK: Rgb<u8> = Rgb([30, 30, 30]);
const GRID: RGBColor = RGBColor(225, 225, 225);
const FRAME: RGBColor = RGBColor(90, 90, 90);

/// Draws `series` into an 800×520 image: white background, gridlines at
/// the ticks, the legend to the right of the plot so that it covers no data.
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
    let (xt, yt) = (ticks(x0, x1, axes.log_x), ticks(y0, y1, axes.log_y));
    let (left, top, right, bottom) = (78u32, 56u32, 170u32, 48u32);
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| bad(e.to_string()))?;
        let area = root.margin(top, bottom, left, right);
        let mut c = ChartBuilder::on(&area)
            .build_cartesian_2d(cx0..cx1, cy0..cy1)
            .map_err(|e| bad(e.to_string()))?;
        let line = |pts: Vec<(f64, f64)>, col: RGBColor| LineSeries::new(pts, col.stroke_width(1));
        for &x in &xt {
            c.draw_series(line(vec![(tx(x), cy0), (tx(x), cy1)], GRID))
                .map_err(|e| bad(e.to_string()))?;
        }
        for &y in &yt {
            c.draw_series(line(vec![(cx0, ty(y)), (cx1, ty(y))], GRID))
                .map_err(|e| bad(e.to_string()))?;
        }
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
            if pts.len() <= 60 {
                c.draw_series(pts.iter().map(|&p| Circle::new(p, 3, col.filled())))
                    .map_err(|e| bad(e.to_string()))?;
            }
        }
        let frame = [(cx0, cy0), (cx1, cy0), (cx1, cy1), (cx0, cy1), (cx0, cy0)];
        c.draw_series(LineSeries::new(frame, FRAME.stroke_width(1)))
            .map_err(|e| bad(e.to_string()))?;
        root.present().map_err(|e| bad(e.to_string()))?;
    }
    let mut img = RgbImage::from_raw(w, h, buf).expect("buffer of w*h*3");
    label_axes(
        &mut img,
        axes,
        (&xt, &yt),
        (cx0, cx1, cy0, cy1),
        (left, top, right, bottom),
    );
    legend(&mut img, series, w - right + 14, top);
    Ok(img)
}

/// The title, the tick marks with their labels and the axis labels.
fn label_axes(
    img: &mut RgbImage,
    axes: &Axes,
    (xt, yt): (&[f64], &[f64]),
    (cx0, cx1, cy0, cy1): (f64, f64, f64, f64),
    (left, top, right, bottom): (u32, u32, u32, u32),
) {
    let (w, h) = img.dimensions();
    let (pw, ph) = ((w - left - right) as f64, (h - top - bottom) as f64);
    let title_scale = if axes.title.len() * 16 <= (w - 2 * 12) as usize {
        2
    } else {
        1
    };
    draw_text(img, 12, 10, axes.title, title_scale, INK);
    let tx = |v: f64| if axes.log_x { v.log10() } else { v };
    let ty = |v: f64| if axes.log_y { v.log10() } else { v };
    for &x in xt {
        let px = left + ((tx(x) - cx0) / (cx1 - cx0) * pw).round() as u32;
        for d in 0..5 {
            img.put_pixel(px.min(w - 1), top + ph as u32 + d, INK);
        }
        let l = tick_label(x);
        let lx = px.saturating_sub(4 * l.len() as u32);
        draw_text(img, lx, top + ph as u32 + 8, &l, 1, INK);
    }
    for &y in yt {
        let py = top + ph as u32 - ((ty(y) - cy0) / (cy1 - cy0) * ph).round() as u32;
        for d in 1..6 {
            img.put_pixel(left - d, py.min(h - 1), INK);
        }
        let l = tick_label(y);
        let lx = (left - 8).saturating_sub(8 * l.len() as u32);
        draw_text(img, lx, py.saturating_sub(4), &l, 1, INK);
    }
    let log = |on: bool| if on { ", log scale" } else { "" };
    let xl = format!("{}{}", axes.x_label, log(axes.log_x));
    let xl_x = (left + pw as u32 / 2).saturating_sub(4 * xl.len() as u32);
    draw_text(img, xl_x, h - 18, &xl, 1, INK);
    draw_text(
        img,
        12,
        top - 16,
        &format!("{}{}", axes.y_label, log(axes.log_y)),
        1,
        INK,
    );
}

/// One line per series: a swatch of its colour and its name.
fn legend(img: &mut RgbImage, series: &[Series], x: u32, top: u32) {
    for (k, s) in series.iter().enumerate() {
        let y = top + 6 + 16 * k as u32;
        for dx in 0..18 {
            for dy in 0..3 {
                img.put_pixel(x + dx, y + 2 + dy, Rgb(s.color));
            }
        }
        draw_text(img, x + 24, y, &s.name, 1, INK);
    }
}

/// Side by side (same height), on white.
pub fn hstack(images: &[RgbImage]) -> RgbImage {
    let w = images.iter().map(|i| i.width()).sum::<u32>().max(1);
    let h = images.iter().map(|i| i.height()).max().unwrap_or(1);
    let mut out = RgbImage::from_pixel(w, h, Rgb([255, 255, 255]));
    let mut x = 0;
    for i in images {
        image::imageops::replace(&mut out, i, x as i64, 0);
        x += i.width();
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_inside_the_range() {
        assert_eq!(ticks(0.0, 10.0, false), vec![0.0, 2.0, 4.0, 6.0, 8.0, 10.0]);
        assert_eq!(
            ticks(0.002, 0.3, true),
            vec![0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2]
        );
        assert_eq!(
            ticks(1e-4, 1e3, true),
            vec![1e-4, 1e-3, 1e-2, 1e-1, 1.0, 1e1, 1e2, 1e3]
        );
        // Less than a decade on a log axis: linear steps.
        let t = ticks(0.031, 0.049, true);
        assert!(
            t.len() >= 3 && t.iter().all(|v| (0.031..=0.049).contains(v)),
            "{t:?}"
        );
        assert_eq!(tick_label(0.05), "0.05");
        assert_eq!(tick_label(2e-5), "2e-5");
    }

    #[test]
    fn the_legend_sits_beside_the_plot_on_white() {
        let s = [Series {
            name: "sh".into(),
            color: method_color("sh"),
            points: vec![(1.0, 0.1), (10.0, 0.01), (100.0, 0.001)],
        }];
        let axes = Axes {
            title: "t",
            x_label: "ms per frame",
            y_label: "DSSIM",
            log_x: true,
            log_y: true,
        };
        let img = chart(&s, &axes).unwrap();
        assert_eq!(img.get_pixel(799, 519).0, [255, 255, 255]);
        let legend_x = 800 - 170;
        let coloured = |x0: u32, x1: u32| {
            (x0..x1).any(|x| (0..520).any(|y| img.get_pixel(x, y).0 == method_color("sh")))
        };
        assert!(
            coloured(78, legend_x - 1),
            "the series is drawn in the plot"
        );
        assert!(coloured(legend_x, 800), "the legend has its swatch");
    }
}
