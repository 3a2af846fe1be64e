//! Environment maps: equirectangular Radiance .hdr and OpenEXR files,
//! resampled to the equal-area octahedral map without losing energy.
//!
//! Equirectangular convention (z up, like the octahedral map): pixel (c, r)
//! of a W×H map has θ = π(r + ½)/H from +z and φ = 2π(c + ½)/W, direction
//! (sin θ cos φ, sin θ sin φ, cos θ), and solid angle (2π/W)(cos θ₀ − cos θ₁).

use std::f64::consts::PI;
use std::path::Path;

use super::octahedral::{SphericalMap, sphere_to_square, texel_solid_angle};
use crate::error::{Error, Result};

/// An equirectangular RGB map, row-major (row 0 at +z).
#[derive(Clone, Debug)]
pub struct Equirect {
    /// Width in texels.
    pub width: usize,
    /// Height in texels.
    pub height: usize,
    /// Linear RGB, row-major, top row first.
    pub rgb: Vec<[f32; 3]>,
}

/// What loading found and fixed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LoadReport {
    /// Negative texel values clamped to 0 (DWAB compression leaves some).
    pub negative_clamped: usize,
}

fn bad(path: &Path, why: impl Into<String>) -> Error {
    Error::BadFile {
        path: path.to_path_buf(),
        why: why.into(),
    }
}

/// Loads a `.hdr` or `.exr` equirectangular map. NaN/Inf texels are an
/// error with their count; negative values are clamped and counted.
pub fn load_equirect(path: &Path) -> Result<(Equirect, LoadReport)> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    if ext != "hdr" && ext != "exr" {
        return Err(bad(
            path,
            "unknown environment map format: use a Radiance .hdr or an OpenEXR .exr file",
        ));
    }
    let bytes = std::fs::read(path).map_err(|e| bad(path, format!("cannot read it: {e}")))?;
    load_equirect_bytes(&bytes, &ext, path)
}

/// [`load_equirect`] of a file's bytes: `ext` "hdr" or "exr", `path` names
/// it in errors. What the fuzz target `envmap` feeds.
pub fn load_equirect_bytes(bytes: &[u8], ext: &str, path: &Path) -> Result<(Equirect, LoadReport)> {
    if bytes.is_empty() {
        return Err(bad(path, "the file is empty"));
    }
    let mut eq = match ext {
        "hdr" => {
            let mut reader = image::ImageReader::with_format(
                std::io::Cursor::new(bytes),
                image::ImageFormat::Hdr,
            );
            // The decoder allocates what the header announces: cap it.
            let mut limits = image::Limits::default();
            limits.max_alloc = Some(3 * 4 * MAX_TEXELS as u64);
            reader.limits(limits);
            let img = reader
                .decode()
                .map_err(|e| bad(path, format!("not a readable Radiance .hdr file: {e}")))?;
            // The decoded image is the one copy: a 16k × 8k map is 1.5 GiB,
            // and old-style RLE lets a 60 KB file decode 82 M texels, so
            // every copy of them would cost another gigabyte.
            let img = img.into_rgb32f();
            let (width, height) = (img.width() as usize, img.height() as usize);
            let raw: Vec<f32> = img.into_raw();
            let rgb: Vec<[f32; 3]> = match bytemuck::allocation::try_cast_vec(raw) {
                Ok(v) => v,
                // A capacity not a multiple of 3 cannot be reinterpreted.
                Err((_, raw)) => bytemuck::cast_slice(&raw).to_vec(),
            };
            Equirect { width, height, rgb }
        }
        "exr" => load_exr(bytes, path)?,
        _ => {
            return Err(bad(
                path,
                "unknown environment map format: use a Radiance .hdr or an OpenEXR .exr file",
            ));
        }
    };
    if eq.width < 2 || eq.height < 1 {
        return Err(bad(
            path,
            format!(
                "{}x{} is too small for an environment map",
                eq.width, eq.height
            ),
        ));
    }
    let non_finite = eq.rgb.iter().flatten().filter(|v| !v.is_finite()).count();
    if non_finite > 0 {
        return Err(bad(
            path,
            format!(
                "{non_finite} texel value(s) are NaN or infinite: refused (nbf does not guess what they meant)"
            ),
        ));
    }
    let mut report = LoadReport::default();
    for v in eq.rgb.iter_mut().flatten() {
        if *v < 0.0 {
            *v = 0.0;
            report.negative_clamped += 1;
        }
    }
    // The caller warns with the report (a library does not print).
    Ok((eq, report))
}

/// The largest environment map nbf reads (16k × 8k texels; 1.5 GiB as fp32).
pub const MAX_TEXELS: usize = 16384 * 8192;

/// The largest OpenEXR tile nbf reads (bytes, all channels): 4096 × 4096
/// RGBA fp32; the tiles of real maps are 32–256 texels on a side.
pub const MAX_TILE_BYTES: usize = 4096 * 4096 * 16;

fn load_exr(bytes: &[u8], path: &Path) -> Result<Equirect> {
    use exr::prelude::*;
    let meta = exr::meta::MetaData::read_from_buffered(std::io::Cursor::new(bytes), false)
        .map_err(|e| bad(path, format!("not a readable OpenEXR file: {e}")))?;
    let dwa = meta.headers.iter().any(|h| {
        matches!(
            h.compression,
            exr::compression::Compression::DWAA(_) | exr::compression::Compression::DWAB(_)
        )
    });
    check_exr_sizes(&meta, path)?;
    let img = read()
        .no_deep_data()
        .largest_resolution_level()
        .rgba_channels(
            |res, _| (res.width(), vec![[0f32; 3]; res.width() * res.height()]),
            |(w, px): &mut (usize, Vec<[f32; 3]>), pos, (r, g, b, _a): (f32, f32, f32, f32)| {
                px[pos.y() * *w + pos.x()] = [r, g, b];
            },
        )
        .first_valid_layer()
        .all_attributes()
        .from_buffered(std::io::Cursor::new(bytes))
        .map_err(|e| exr_read_error(&e, path, dwa))?;
    let size = img.layer_data.size;
    Ok(Equirect {
        width: size.width(),
        height: size.height(),
        rgb: img.layer_data.channel_data.pixels.1,
    })
}

/// Refuses layer and tile sizes no environment map has, before the decoder
/// allocates what the header announces.
fn check_exr_sizes(meta: &exr::meta::MetaData, path: &Path) -> Result<()> {
    // The decoder allocates what the header announces: refuse sizes no
    // environment map has before it does (a 16-byte header can ask for
    // terabytes).
    if let Some(h) = meta
        .headers
        .iter()
        .find(|h| h.layer_size.area() > MAX_TEXELS)
    {
        return Err(bad(
            path,
            format!(
                "a {}x{} layer: more than the {MAX_TEXELS} texels nbf reads from an environment map",
                h.layer_size.width(),
                h.layer_size.height()
            ),
        ));
    }
    // The exr crate also sizes its block buffers by the header: a 483-byte
    // file with 8x4 pixels in tiles of 64x167772224 would make it fill
    // 1.9 GB before finding the data missing. A layer may hold at
    // most a 16k x 8k RGBA fp32 map's bytes, a tile at most 256 MiB.
    for h in meta.headers.iter() {
        let bpp = h.channels.bytes_per_pixel.max(1);
        let layer = h.layer_size.area().saturating_mul(bpp);
        if layer > MAX_TEXELS * 16 {
            return Err(bad(
                path,
                format!(
                    "a {}x{} layer of {bpp} bytes per pixel: more than the {} bytes nbf reads from an environment map",
                    h.layer_size.width(),
                    h.layer_size.height(),
                    MAX_TEXELS * 16
                ),
            ));
        }
        if let exr::meta::BlockDescription::Tiles(t) = &h.blocks
            && t.tile_size.area().saturating_mul(bpp) > MAX_TILE_BYTES
        {
            return Err(bad(
                path,
                format!(
                    "tiles of {}x{} pixels ({bpp} bytes each): more than the {MAX_TILE_BYTES} bytes per tile nbf reads",
                    t.tile_size.width(),
                    t.tile_size.height()
                ),
            ));
        }
    }
    Ok(())
}

/// The error of a failed read: truncated, DWAA/DWAB the crate cannot
/// decode (with the command that converts it), or unreadable.
fn exr_read_error(e: &exr::error::Error, path: &Path, dwa: bool) -> Error {
    let convert = |path: &Path| {
        format!(
            "convert it once with `oiiotool {} --clamp:min=0 -o {}` (apt-get install openimageio-tools)",
            path.display(),
            path.with_extension("hdr").display()
        )
    };
    let short = e.to_string().contains("missing bytes");
    if short && !dwa {
        // The pixel data ends early: the header promised more.
        bad(path, format!("truncated or corrupt OpenEXR file ({e})"))
    } else if short {
        bad(
            path,
            format!(
                "truncated or corrupt, or a DWAA/DWAB-compressed OpenEXR the exr crate cannot decode ({e}); if the file is whole, {}",
                convert(path)
            ),
        )
    } else if dwa {
        bad(
            path,
            format!(
                "DWAA/DWAB-compressed OpenEXR that the exr crate cannot decode ({e}); {}",
                convert(path)
            ),
        )
    } else {
        bad(path, format!("not a readable OpenEXR file: {e}"))
    }
}

impl Equirect {
    /// Solid angle of a texel in row `r`.
    pub fn texel_solid_angle(&self, r: usize) -> f64 {
        let h = self.height as f64;
        let (t0, t1) = (PI * r as f64 / h, PI * (r + 1) as f64 / h);
        2.0 * PI / self.width as f64 * (t0.cos() - t1.cos())
    }

    /// ∫ L dω per channel.
    pub fn integral(&self) -> [f64; 3] {
        let mut s = [0f64; 3];
        for r in 0..self.height {
            let dw = self.texel_solid_angle(r);
            for c in 0..self.width {
                let v = self.rgb[r * self.width + c];
                for k in 0..3 {
                    s[k] += v[k] as f64 * dw;
                }
            }
        }
        s
    }

    /// Resamples to an N×N octahedral map by splatting: each equirect texel is
    /// split into `sub`×`sub` parts of equal solid angle (uniform in φ and in
    /// cos θ), and each part's energy L·ΔΩ/sub² goes to the octahedral texel
    /// its centre falls in; texel values are energy / (4π/N²). The integral
    /// over the sphere is therefore kept exactly (up to rounding), a one-texel
    /// sun included.
    pub fn to_octahedral(&self, n: usize, sub: usize) -> SphericalMap {
        let sub = sub.max(1);
        let mut energy = vec![[0f64; 3]; n * n];
        let (w, h) = (self.width as f64, self.height as f64);
        for r in 0..self.height {
            let dw = self.texel_solid_angle(r) / (sub * sub) as f64;
            let (c0, c1) = ((PI * r as f64 / h).cos(), (PI * (r + 1) as f64 / h).cos());
            for c in 0..self.width {
                let v = self.rgb[r * self.width + c];
                if v == [0.0; 3] {
                    continue;
                }
                for sy in 0..sub {
                    let z = c0 + (c1 - c0) * (sy as f64 + 0.5) / sub as f64;
                    let s = (1.0 - z * z).max(0.0).sqrt();
                    for sx in 0..sub {
                        let phi = 2.0 * PI * (c as f64 + (sx as f64 + 0.5) / sub as f64) / w;
                        let p = sphere_to_square([
                            (s * phi.cos()) as f32,
                            (s * phi.sin()) as f32,
                            z as f32,
                        ]);
                        let ix = ((p[0] * n as f32) as usize).min(n - 1);
                        let iy = ((p[1] * n as f32) as usize).min(n - 1);
                        for k in 0..3 {
                            energy[iy * n + ix][k] += v[k] as f64 * dw;
                        }
                    }
                }
            }
        }
        let inv = 1.0 / texel_solid_angle(n) as f64;
        SphericalMap {
            n,
            rgb: energy.iter().map(|e| e.map(|v| (v * inv) as f32)).collect(),
        }
    }
}
