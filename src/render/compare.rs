//! Every method at equal storage on one view and light (`nbf compare`, and
//! the shaded views of `nbf eval`, which score the same frames): the
//! neural frame, the bases' frames, their scores against the ground truth
//! (DSSIM, relative L1, PSNR on the images) and the error heat maps of
//! `nbf compare` / `nbf bench`.

use std::time::Instant;

use crate::error::{Error, Result};
use crate::kernels::Precision;
use crate::metrics::{self, Image};
use crate::nn::models::Models;
use crate::precompute::Latents;
use crate::sphere::octahedral::SphericalMap;
use crate::sphere::rotation::{Mat3, to_r6};
use crate::vk::Context;

use super::methods::{Basis, LightCoefficients, MethodFrame, SgFit, ViewCoefficients};
use super::output::auto_exposure;
use super::shading::{FrameTimes, NeuralShading, PixelValues, to_image};

/// Error metrics of one frame against the ground truth, on the images
/// (background black in both), tonemapped with the ground truth's exposure.
#[derive(Clone, Copy, Debug)]
pub struct Scores {
    /// (1 − SSIM) / 2 of the tonemapped images.
    pub dssim: f64,
    /// Σ|img − gt| / Σ|gt| over every channel (linear values).
    pub rel_l1: f64,
    /// Peak signal-to-noise ratio in dB.
    pub psnr: f64,
}

/// The scores of `img` against `gt`, both tonemapped with `exposure`.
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

/// One timed neural frame: the light encoded, a warm-up frame (lavapipe
/// compiles pipelines on first use), then the timed frame (the rotation
/// net rerun for it when `r6` is some).
pub struct NeuralFrame {
    /// Encoding the light, ms.
    pub encode_ms: f64,
    /// The frame's RGB per valid pixel.
    pub rgb: PixelValues,
    /// The frame's stage times.
    pub times: FrameTimes,
    /// Wall-clock time of the frame, readback included, ms.
    pub wall_ms: f64,
}

/// The frame of the view `r` shades under `light` (rotated by `r6` through
/// the rotation net when some).
pub fn neural_frame(
    ctx: &Context,
    r: &mut NeuralShading,
    light: &SphericalMap,
    r6: Option<[f32; 6]>,
) -> Result<NeuralFrame> {
    let encode_ms = r.set_light(ctx, light)?;
    r.frame(ctx, r6)?;
    r.light_mut().forget_rotation();
    let tf = Instant::now();
    let (rgb, times) = r.frame(ctx, r6)?;
    Ok(NeuralFrame {
        encode_ms,
        rgb,
        times,
        wall_ms: tf.elapsed().as_secs_f64() * 1e3,
    })
}

/// A neural frame as a [`MethodFrame`] (its time: light term + per-pixel
/// MLP, what a frame costs under an unrotated light).
pub fn neural_method(f: &NeuralFrame, models: &Models, p: Precision) -> MethodFrame {
    MethodFrame {
        method: "neural",
        config: format!("{p:?}"),
        storage_floats: models.spec.latent / 3,
        rgb: f.rgb.clone(),
        ms: f.times.light_term + f.times.per_pixel,
        device: true,
        saturated: 0,
    }
}

/// A light turned by a rotation, as the methods take it: the rotation (the
/// neural method's rotation net and the exact SH and SG rotations) and the
/// rotated map (the wavelets' re-projection; the ground truth is traced
/// under it).
#[derive(Clone, Copy)]
pub struct Turn<'a> {
    /// The rotation.
    pub rotation: &'a Mat3,
    /// The rotated map.
    pub rotated: &'a SphericalMap,
}

/// One method's frame as an image, scored against the ground truth.
pub struct ScoredFrame {
    /// The method's frame.
    pub frame: MethodFrame,
    /// The frame as an image.
    pub image: Image,
    /// Its scores.
    pub scores: Scores,
    /// Mean of each channel over the valid pixels.
    pub mean: [f64; 3],
}

/// Every method at equal storage on one view under one light: what
/// `nbf compare` prints and `nbf eval`'s shaded views score.
pub struct LightComparison {
    /// The neural frame's stage times.
    pub neural: NeuralFrame,
    /// The ground truth's image.
    pub gt: Image,
    /// The ground truth's exposure: every frame is tonemapped with it.
    pub exposure: f32,
    /// Mean of each channel of the ground truth over the valid pixels.
    pub gt_mean: [f64; 3],
    /// Neural first, then [`Basis::EQUAL_STORAGE`] in order.
    pub frames: Vec<ScoredFrame>,
}

/// Mean of each channel of `img` over the raster positions `index`.
pub fn frame_mean(index: &[u32], img: &Image) -> [f64; 3] {
    let mut m = [0f64; 3];
    for &i in index {
        for (acc, &x) in m.iter_mut().zip(&img.rgb[i as usize]) {
            *acc += x as f64;
        }
    }
    m.map(|x| x / index.len().max(1) as f64)
}

/// The neural frame (`shading`, made from the precompute `lat`) and each basis at equal
/// storage (from the traced `view`) under `light`, turned by `turn` where
/// some, scored against the view's ground truth under its light `li` (which
/// must be `light`, or `turn.rotated` where the light turns). The view must
/// have been traced with the equal-storage budgets and `fit`.
#[allow(clippy::too_many_arguments)]
pub fn compare_light(
    ctx: &Context,
    shading: &mut NeuralShading,
    models: &Models,
    lat: &Latents,
    view: &ViewCoefficients,
    li: usize,
    light: &SphericalMap,
    turn: Option<Turn>,
    fit: SgFit,
) -> Result<LightComparison> {
    if lat.index != view.index {
        return Err(Error::arg(
            "compare",
            "the precompute and the tracing pass saw different pixels",
        ));
    }
    let gt_rgb = view.gt.get(li).ok_or_else(|| {
        Error::arg(
            "compare",
            format!(
                "light {li}: the view was traced under {} lights",
                view.gt.len()
            ),
        )
    })?;
    let r6 = turn.map(|t| to_r6(t.rotation));
    let p = shading.precision();
    let neural = neural_frame(ctx, shading, light, r6)?;
    // The light projected once, unrotated; SH and SG rotate their
    // coefficients exactly, the wavelets re-project the rotated map.
    let lc = LightCoefficients::new(light, &view.budgets, fit);
    let lr = lc.rotated(turn.map(|t| (t.rotation, t.rotated)));
    let mut frames = vec![neural_method(&neural, models, p)];
    for basis in Basis::EQUAL_STORAGE {
        frames.push(basis.frame(ctx, view, &lr, p)?);
    }
    let gt = frame_image(view, gt_rgb);
    let exposure = auto_exposure(&gt);
    let frames = frames
        .into_iter()
        .map(|frame| {
            let image = frame_image(view, &frame.rgb);
            ScoredFrame {
                scores: score(&image, &gt, exposure),
                mean: frame_mean(&view.index, &image),
                image,
                frame,
            }
        })
        .collect();
    Ok(LightComparison {
        neural,
        gt_mean: frame_mean(&view.index, &gt),
        gt,
        exposure,
        frames,
    })
}
