//! Environment maps: .hdr and .exr loading, and energy-preserving
//! resampling to the octahedral map.
use std::path::Path;

use nbf::Error;
use nbf::sphere::envmap::{Equirect, load_equirect};

/// A sky gradient with a one-texel sun of 30,000.
fn synthetic(w: usize, h: usize) -> Vec<[f32; 3]> {
    let mut v = Vec::with_capacity(w * h);
    for r in 0..h {
        for c in 0..w {
            let z = (std::f32::consts::PI * (r as f32 + 0.5) / h as f32).cos();
            let sky = 0.2 + 0.8 * z.max(0.0);
            v.push(if (r, c) == (h / 5, w / 3) {
                [30000.0, 29000.0, 25000.0]
            } else {
                [sky * 0.6, sky * 0.8, sky]
            });
        }
    }
    v
}

fn write_exr(
    path: &Path,
    w: usize,
    h: usize,
    px: &[[f32; 3]],
    compression: exr::compression::Compression,
) {
    use exr::prelude::*;
    let channels = SpecificChannels::rgb(|Vec2(x, y): Vec2<usize>| {
        let p = px[y * w + x];
        (p[0], p[1], p[2])
    });
    let layer = Layer::new(
        (w, h),
        LayerAttributes::named("rgb"),
        Encoding {
            compression,
            ..Encoding::default()
        },
        channels,
    );
    Image::from_layer(layer).write().to_file(path).unwrap();
}

fn write_hdr(path: &Path, w: usize, h: usize, px: &[[f32; 3]]) {
    let data: Vec<image::Rgb<f32>> = px.iter().map(|p| image::Rgb(*p)).collect();
    let f = std::fs::File::create(path).unwrap();
    image::codecs::hdr::HdrEncoder::new(f)
        .encode(&data, w, h)
        .unwrap();
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1e-30)
}

#[test]
fn hdr_and_exr_resample_without_losing_energy() {
    let dir = tempfile::tempdir().unwrap();
    let (w, h) = (256, 128);
    let px = synthetic(w, h);
    let exr_path = dir.path().join("sky.exr");
    let hdr_path = dir.path().join("sky.hdr");
    write_exr(&exr_path, w, h, &px, exr::compression::Compression::ZIP16);
    write_hdr(&hdr_path, w, h, &px);
    for path in [&exr_path, &hdr_path] {
        let (eq, report) = load_equirect(path).unwrap();
        assert_eq!((eq.width, eq.height, report.negative_clamped), (w, h, 0));
        let before = eq.integral();
        for (n, sub) in [(128, 4), (32, 2), (9, 1)] {
            let m = eq.to_octahedral(n, sub);
            let after = m.integral();
            for c in 0..3 {
                // Splatting moves energy, it does not create or lose it: only f32 rounding remains.
                assert!(
                    rel(after[c], before[c]) < 1e-5,
                    "{}: N={n} channel {c}: {} vs {}",
                    path.display(),
                    after[c],
                    before[c]
                );
            }
        }
        // The sun dominates the integral: keeping the total means keeping the sun.
        let sun_energy = 30000.0 * eq.texel_solid_angle(h / 5);
        assert!(sun_energy > 0.3 * before[0]);
    }
}

#[test]
fn orientation_z_up_and_texel_values() {
    // L(d) = 1 + d.z sampled on the equirect grid must give ~2 at the
    // octahedral map's centre (+z) and ~0 near its corners (-z).
    let (w, h) = (512, 256);
    let mut rgb = Vec::new();
    for r in 0..h {
        let z = (std::f64::consts::PI * (r as f64 + 0.5) / h as f64).cos() as f32;
        for _ in 0..w {
            rgb.push([1.0 + z; 3]);
        }
    }
    let eq = Equirect {
        width: w,
        height: h,
        rgb,
    };
    let m = eq.to_octahedral(32, 4);
    for iy in 0..32 {
        for ix in 0..32 {
            let d = m.texel_direction(ix, iy);
            let v = m.rgb[iy * 32 + ix][0];
            // Splatting assigns sub-texel parts by their centres: a texel's value
            // is its mean to within the equirect texel size (0.7°) over its 11°.
            assert!(
                (v - (1.0 + d[2])).abs() < 0.1,
                "texel ({ix},{iy}) dir {d:?}: {v}"
            );
        }
    }
}

#[test]
fn bad_maps_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let (w, h) = (16, 8);
    let mut px = synthetic(w, h);
    // NaN and Inf texels: an error with the count.
    px[3][1] = f32::NAN;
    px[20][0] = f32::INFINITY;
    let p = dir.path().join("nan.exr");
    write_exr(&p, w, h, &px, exr::compression::Compression::Uncompressed);
    let e = load_equirect(&p).unwrap_err().to_string();
    assert!(
        e.contains("nan.exr") && e.contains("2 texel value(s) are NaN or infinite"),
        "{e}"
    );
    // Negative texels: clamped and counted.
    let mut px = synthetic(w, h);
    px[5] = [-0.5, 1.0, -2.0];
    let p = dir.path().join("neg.exr");
    write_exr(&p, w, h, &px, exr::compression::Compression::Uncompressed);
    let (eq, report) = load_equirect(&p).unwrap();
    assert_eq!(report.negative_clamped, 2);
    assert_eq!(eq.rgb[5], [0.0, 1.0, 0.0]);
    // Wrong formats, garbage, truncation.
    let p = dir.path().join("map.png");
    std::fs::write(&p, b"x").unwrap();
    assert!(
        load_equirect(&p)
            .unwrap_err()
            .to_string()
            .contains("unknown environment map format")
    );
    for name in ["garbage.exr", "garbage.hdr"] {
        let p = dir.path().join(name);
        std::fs::write(&p, b"definitely not an image").unwrap();
        let e = load_equirect(&p).unwrap_err();
        assert!(
            matches!(e, Error::BadFile { .. }) && e.to_string().contains(name),
            "{e}"
        );
    }
    let good = dir.path().join("good.exr");
    write_exr(
        &good,
        w,
        h,
        &synthetic(w, h),
        exr::compression::Compression::ZIP16,
    );
    let bytes = std::fs::read(&good).unwrap();
    let p = dir.path().join("truncated.exr");
    std::fs::write(&p, &bytes[..bytes.len() * 2 / 3]).unwrap();
    assert!(
        load_equirect(&p)
            .unwrap_err()
            .to_string()
            .contains("truncated.exr")
    );
    assert!(load_equirect(Path::new("/nonexistent/sky.exr")).is_err());
}

#[test]
fn dwab_that_cannot_be_decoded_names_the_conversion() {
    let dir = tempfile::tempdir().unwrap();
    let (w, h) = (64, 32);
    let p = dir.path().join("dwab.exr");
    write_exr(
        &p,
        w,
        h,
        &synthetic(w, h),
        exr::compression::Compression::DWAB(None),
    );
    // This exr version may decode DWAB itself; a damaged one must say what to do.
    if let Ok((eq, _)) = load_equirect(&p) {
        assert_eq!((eq.width, eq.height), (w, h));
    }
    let bytes = std::fs::read(&p).unwrap();
    let cut = dir.path().join("dwab-cut.exr");
    std::fs::write(&cut, &bytes[..bytes.len() - 40]).unwrap();
    let e = load_equirect(&cut).unwrap_err().to_string();
    assert!(
        e.contains("dwab-cut.exr") && e.contains("oiiotool") && e.contains("DWA"),
        "{e}"
    );
}

/// Old-style Radiance RLE repeats the previous pixel n << 8k times for k
/// consecutive run markers, so a few bytes per scanline decode a wide map:
/// the decoded values must be exact, and the load keeps one copy of the
/// texels (a 60 KB file decodes 16384 × 5000 texels, so every copy costs
/// about 1 GB).
#[test]
fn old_rle_hdr_decodes_a_wide_map_from_few_bytes() {
    let (w, h) = (16384usize, 3usize);
    let mut b = format!("#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y {h} +X {w}\n").into_bytes();
    for y in 0..h as u8 {
        // One RGBE pixel (mantissas 128+y, 64, 32, exponent 129: values
        // m/256 · 2^(129-128)), then runs of 255 and 63·256: 1 + 255 + 16128.
        b.extend_from_slice(&[128 + y, 64, 32, 129, 1, 1, 1, 255, 1, 1, 1, 63]);
    }
    let (eq, _) =
        nbf::sphere::envmap::load_equirect_bytes(&b, "hdr", Path::new("rle.hdr")).unwrap();
    assert_eq!((eq.width, eq.height, eq.rgb.len()), (w, h, w * h));
    for y in 0..h {
        // The image crate decodes RGBE as m / 256 · 2^(e - 128): exact in f32.
        let want = [128.0 + y as f32, 64.0, 32.0].map(|m| m / 256.0 * 2.0);
        for x in [0, 1, 255, 256, w - 1] {
            let got = eq.rgb[y * w + x];
            for c in 0..3 {
                assert_eq!(got[c], want[c], "({x},{y})");
            }
        }
    }
}

/// A 483-byte EXR of 8 × 4 pixels in tiles of 64 × 167772224 (the envmap
/// fuzz target's): the exr crate sizes its block buffer by the tile and
/// would fill 1.9 GB before finding the data missing, so the header is
/// refused. (The file's first byte is the fuzz target's format pick.)
#[test]
fn exr_tiles_beyond_the_cap_are_refused_before_decoding() {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fuzz/regressions/envmap/exr-tiles-64x167772224");
    let b = std::fs::read(&p).unwrap();
    let e = nbf::sphere::envmap::load_equirect_bytes(&b[1..], "exr", &p)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("exr-tiles") && e.contains("tiles of 64x167772224"),
        "{e}"
    );
}
