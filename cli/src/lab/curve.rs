//! Training curves as a PNG, drawn by the charts of [`super::plot`].

use std::path::Path;

use nbf::error::Result;
use nbf_train::run::LogPoint;

use super::plot::{Axes, Series, chart};

/// The colours of the curve's series: total loss, L_ED, L_DPI, validation.
pub const COLORS: [[u8; 3]; 4] = [[60, 60, 60], [20, 100, 220], [230, 110, 0], [30, 150, 50]];

/// Loss (total, L_ED, L_DPI; moving average over 50 steps) and the
/// validation DPI error against the step, log-scale y, 800×520, titled
/// `title` (the stage, and where it trained).
pub fn plot(points: &[LogPoint], title: &str, path: &Path) -> Result<()> {
    let smooth = |f: &dyn Fn(&LogPoint) -> f32| -> Vec<(f64, f64)> {
        let mut out = Vec::new();
        let mut acc = std::collections::VecDeque::new();
        for p in points {
            acc.push_back(f(p));
            if acc.len() > 50 {
                acc.pop_front();
            }
            let mean = acc.iter().sum::<f32>() / acc.len() as f32;
            out.push((p.step as f64, mean as f64));
        }
        out
    };
    let series = [
        ("loss (50-step mean)", smooth(&|p| p.loss)),
        ("L_ED", smooth(&|p| p.l_ed)),
        ("L_DPI", smooth(&|p| p.l_dpi)),
        (
            "validation DPI",
            points
                .iter()
                .filter(|p| p.val_dpi.is_finite())
                .map(|p| (p.step as f64, p.val_dpi as f64))
                .collect(),
        ),
    ];
    let series: Vec<Series> = series
        .into_iter()
        .zip(COLORS)
        .filter(|((_, pts), _)| pts.iter().any(|p| p.1.is_finite() && p.1 > 0.0))
        .map(|((name, points), color)| Series {
            name: name.into(),
            color,
            points,
        })
        .collect();
    let img = chart(
        &series,
        &Axes {
            title,
            x_label: "training step",
            y_label: "loss, relative error",
            log_x: false,
            log_y: true,
        },
    )?;
    nbf::render::output::write_rgb8_png(path, &img)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_curve_plots_every_series() {
        let points: Vec<LogPoint> = (0..200)
            .map(|s| LogPoint {
                step: s,
                loss: 1.0 / (1.0 + s as f32),
                l_ed: 0.5 / (1.0 + s as f32),
                l_dpi: 0.8 / (1.0 + s as f32),
                val_dpi: if s % 50 == 0 {
                    0.9 / (1.0 + s as f32)
                } else {
                    f32::NAN
                },
                val_tpi: f32::NAN,
            })
            .collect();
        let dir = tempfile::tempdir().unwrap();
        let png = dir.path().join("curve.png");
        plot(&points, "joint stage on the CPU", &png).unwrap();
        let img = image::open(&png).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (800, 520));
        for c in COLORS {
            assert!(img.pixels().any(|p| p.0 == c), "series {c:?} is drawn");
        }
    }
}
