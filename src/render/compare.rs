//! One scene, one light, every method side by side at equal storage (64
//! numbers per channel): the ground truth, the neural DPI, spherical
//! harmonics (degree 7) and Haar wavelets (scaling + 31 details with their
//! indices). The per-pixel transport maps are traced once; in that pass each
//! batch is reduced to what every method keeps (SH coefficients, the kept
//! wavelet coefficients, the ground-truth values), so no map is held beyond
//! its batch. The classical methods shade on the device with the
//! `kernels::baselines` launchers, so the per-frame times compare kernels on
//! one device.

use crate::basis::{Basis, HaarBasis, ShBasis, haar};
use crate::error::Result;
use crate::kernels::baselines::{HaarDpi, ShDpi};
use crate::kernels::{Precision, Rows};
use crate::metrics::{self, Image};
use crate::scene::Scene;
use crate::sphere::octahedral::SphericalMap;
use crate::vk::Context;

use super::dpi::{PixelValues, check_light, to_image, trace_view};

/// What the tracing pass keeps per valid pixel.
pub struct ViewCoefficients {
    pub width: u32,
    pub height: u32,
    pub index: Vec<u32>,
    /// Ground truth under the light.
    pub gt: PixelValues,
    pub sh: Vec<[Vec<f64>; 3]>,
    pub haar: Vec<[haar::Sparse; 3]>,
}

/// SH degree and wavelet details at 64 numbers per channel.
pub const SH_DEGREE: usize = 7;
pub const HAAR_DETAILS: usize = 31;

/// Traces the view once (batches of `batch` pixels) and keeps the ground
/// truth under `light` and every pixel's SH and Haar coefficients.
pub fn trace_coefficients(
    ctx: &Context,
    scene: &Scene,
    width: u32,
    height: u32,
    light: &SphericalMap,
    batch: usize,
) -> Result<ViewCoefficients> {
    check_light(light, light.n, "compare light")?;
    let sh = ShBasis::new(SH_DEGREE);
    let hb = HaarBasis { k: HAAR_DETAILS };
    let (mut gt, mut shc, mut hc) = (Vec::new(), Vec::new(), Vec::new());
    let index = trace_view(ctx, scene, width, height, light.n, batch, |_, maps| {
        for t in maps {
            gt.push(crate::sphere::octahedral::dpi(light, t).map(|x| x as f32));
            shc.push(sh.project(t));
            hc.push(hb.project(t));
        }
        Ok(())
    })?;
    Ok(ViewCoefficients {
        width,
        height,
        index,
        gt,
        sh: shc,
        haar: hc,
    })
}

/// One method's frame and its device time (ms; the light's projection or
/// encoding, once per light, is not in it for any method).
pub struct MethodFrame {
    pub name: &'static str,
    /// Numbers stored per pixel and channel.
    pub storage_floats: usize,
    pub rgb: PixelValues,
    pub ms: f64,
}

fn read_rgb(ctx: &Context, y: &Rows, n: usize) -> Result<PixelValues> {
    let v = y.read(ctx)?;
    Ok((0..n)
        .map(|i| [v[3 * i], v[3 * i + 1], v[3 * i + 2]])
        .collect())
}

/// SH (degree 7) shading of the view on the device: the light projected on
/// the CPU, a 64-term dot per channel per pixel. Timed on the second run
/// (lavapipe compiles pipelines on first use).
pub fn sh_frame(
    ctx: &Context,
    v: &ViewCoefficients,
    light: &SphericalMap,
    p: Precision,
) -> Result<MethodFrame> {
    let basis = ShBasis::new(SH_DEGREE);
    let k = ShDpi::new(ctx, SH_DEGREE, p)?;
    k.set_light(ctx, &basis.project(light))?;
    let t = k.upload_transport(ctx, "compare.sh", &v.sh)?;
    let y = Rows::new(ctx, "compare.sh.rgb", v.sh.len().max(1), 3, p)?;
    ctx.run(|rec| k.record(rec, &t, &y))?;
    let prof = ctx.run(|rec| k.record(rec, &t, &y))?;
    Ok(MethodFrame {
        name: "sh",
        storage_floats: crate::basis::sh::count(SH_DEGREE),
        rgb: read_rgb(ctx, &y, v.sh.len())?,
        ms: prof.total_ns() * 1e-6,
    })
}

/// Haar (scaling + 31) shading of the view on the device: the light's
/// dense coefficients against each pixel's kept ones.
pub fn wavelet_frame(
    ctx: &Context,
    v: &ViewCoefficients,
    light: &SphericalMap,
    p: Precision,
) -> Result<MethodFrame> {
    let hb = HaarBasis { k: HAAR_DETAILS };
    let k = HaarDpi::new(ctx, light.n, HAAR_DETAILS, p)?;
    // The light keeps its own 31 largest details (equal storage for both).
    k.set_light(ctx, &hb.project(light))?;
    let t = k.upload_transport(ctx, "compare.haar", &v.haar)?;
    let y = Rows::new(ctx, "compare.haar.rgb", v.haar.len().max(1), 3, p)?;
    ctx.run(|rec| k.record(rec, &t, &y))?;
    let prof = ctx.run(|rec| k.record(rec, &t, &y))?;
    Ok(MethodFrame {
        name: "wavelet",
        storage_floats: 1 + 2 * HAAR_DETAILS,
        rgb: read_rgb(ctx, &y, v.haar.len())?,
        ms: prof.total_ns() * 1e-6,
    })
}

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
