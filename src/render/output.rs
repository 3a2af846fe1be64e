//! Writing frames: linear EXR and tonemapped PNG, each to a temporary file
//! in the target folder and renamed into place, so that an interrupted or
//! failed write leaves no partial file behind.

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::metrics::{self, Image};

/// The exposure that maps the image's mean luminance to 0.18 (1 for black).
pub fn auto_exposure(img: &Image) -> f32 {
    let lum: f64 = img
        .rgb
        .iter()
        .map(|p| (0.2126 * p[0] + 0.7152 * p[1] + 0.0722 * p[2]) as f64)
        .sum::<f64>()
        / img.rgb.len().max(1) as f64;
    if lum > 0.0 { (0.18 / lum) as f32 } else { 1.0 }
}

fn temp_for(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.partial"))
}

fn io(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::BadFile {
        path: path.to_path_buf(),
        why: format!("cannot write: {e}"),
    }
}

/// Runs `write` on a temporary path next to `path`, then renames it over
/// `path`; on failure the temporary file is removed.
fn atomically(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let tmp = temp_for(path);
    match write(&tmp).and_then(|()| std::fs::rename(&tmp, path).map_err(|e| io(path, e))) {
        Ok(()) => Ok(()),
        Err(e) => {
            let _ = std::fs::remove_file(&tmp);
            Err(e)
        }
    }
}

/// Linear RGB, 32-bit float EXR.
pub fn write_exr(path: &Path, img: &Image) -> Result<()> {
    atomically(path, |tmp| {
        use exr::prelude::*;
        let w = img.width;
        let layer = Layer::new(
            (img.width, img.height),
            LayerAttributes::named("rgb"),
            Encoding::FAST_LOSSLESS,
            SpecificChannels::rgb(|p: Vec2<usize>| {
                let v = img.rgb[p.y() * w + p.x()];
                (v[0], v[1], v[2])
            }),
        );
        Image::from_layer(layer)
            .write()
            .to_file(tmp)
            .map_err(|e| io(tmp, e))
    })
}

/// Tonemapped (fixed `exposure`, clamp, sRGB) 8-bit RGB.
pub fn to_rgb8(img: &Image, exposure: f32) -> image::RgbImage {
    let t = metrics::tonemap(img, exposure);
    let mut out = image::RgbImage::new(img.width as u32, img.height as u32);
    for (o, v) in out.pixels_mut().zip(&t.rgb) {
        *o = image::Rgb(v.map(|x| (x * 255.0 + 0.5) as u8));
    }
    out
}

/// An 8-bit image as PNG.
pub fn write_rgb8_png(path: &Path, img: &image::RgbImage) -> Result<()> {
    atomically(path, |tmp| {
        img.save_with_format(tmp, image::ImageFormat::Png)
            .map_err(|e| io(tmp, e))
    })
}

/// A text file (CSV, a Markdown table), whole or not at all.
pub fn write_text(path: &Path, text: &str) -> Result<()> {
    atomically(path, |tmp| {
        std::fs::write(tmp, text).map_err(|e| io(tmp, e))
    })
}

/// Tonemapped (fixed `exposure`, clamp, sRGB) 8-bit PNG.
pub fn write_png(path: &Path, img: &Image, exposure: f32) -> Result<()> {
    write_rgb8_png(path, &to_rgb8(img, exposure))
}
