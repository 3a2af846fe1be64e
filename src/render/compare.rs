//! Scoring frames against the ground truth (DSSIM, relative L1, PSNR on
//! the images) and the error heat maps of `nbf compare` / `nbf bench`.

use crate::metrics::{self, Image};

use super::methods::ViewCoefficients;
use super::shading::to_image;

/// Error metrics of one frame against the ground truth, on the images
/// (background black in both), tonemapped with the ground truth's exposure.
#[derive(Clone, Copy, Debug)]
pub struct Scores {
    pub dssim: f64,
    pub rel_l1: f64,
    pub psnr: f64,
}

pub fn score(img: &Image, gt: &Image, exposure: f32) -> Scores {
    Scores {
        dssim: metrics::dssim(
            &metrics::tonemap(img, exposure),
            &metrics::tonemap(gt, exposure),
        )
        .unwrap_or(f64::NAN),
        rel_l1: metrics::relative_l1(img, gt),
        psnr: metrics::psnr(img, gt),
    }
}

/// A heat map of |img − gt| (luminance) relative to the ground truth's mean
/// luminance over its lit pixels: black 0, white ≥ 100 %.
pub fn error_map(img: &Image, gt: &Image) -> image::RgbImage {
    let lum = |p: &[f32; 3]| 0.2126 * p[0] + 0.7152 * p[1] + 0.0722 * p[2];
    let lit: Vec<f32> = gt.rgb.iter().map(lum).filter(|&l| l > 0.0).collect();
    let mean = lit.iter().sum::<f32>() / lit.len().max(1) as f32;
    let mut out = image::RgbImage::new(img.width as u32, img.height as u32);
    for (o, (a, b)) in out.pixels_mut().zip(img.rgb.iter().zip(&gt.rgb)) {
        let e = ((lum(a) - lum(b)).abs() / mean.max(1e-12)).clamp(0.0, 1.0);
        // Black → red → yellow → white.
        let r = (3.0 * e).min(1.0);
        let g = (3.0 * e - 1.0).clamp(0.0, 1.0);
        let bl = (3.0 * e - 2.0).clamp(0.0, 1.0);
        *o = image::Rgb([r, g, bl].map(|x| (x * 255.0 + 0.5) as u8));
    }
    out
}

/// The frame of `rgb` (per valid pixel) as an image of the view.
pub fn frame_image(v: &ViewCoefficients, rgb: &[[f32; 3]]) -> Image {
    to_image(v.width, v.height, &v.index, rgb)
}
