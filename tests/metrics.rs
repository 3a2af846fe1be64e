//! SSIM against scikit-image (an independent implementation) on committed
//! fixtures (tests/fixtures/ssim, made by make_fixtures.py there).
use nbf::metrics::{self, Image};

fn load(name: &str) -> Image {
    let path = format!(
        "{}/tests/fixtures/ssim/{name}.png",
        env!("CARGO_MANIFEST_DIR")
    );
    let img = image::open(&path)
        .unwrap_or_else(|e| panic!("{path}: {e}"))
        .to_rgb8();
    Image {
        width: img.width() as usize,
        height: img.height() as usize,
        rgb: img
            .pixels()
            .map(|p| {
                [
                    p[0] as f32 / 255.0,
                    p[1] as f32 / 255.0,
                    p[2] as f32 / 255.0,
                ]
            })
            .collect(),
    }
}

#[test]
fn ssim_matches_scikit_image() {
    let expected = std::fs::read_to_string(format!(
        "{}/tests/fixtures/ssim/expected.json",
        env!("CARGO_MANIFEST_DIR")
    ))
    .unwrap();
    let base = load("base");
    for name in ["noisy", "blurred", "shifted"] {
        // The value follows "<name>": in the JSON written by make_fixtures.py.
        let at = expected
            .find(&format!("\"{name}\":"))
            .expect("fixture value");
        let rest = &expected[at + name.len() + 3..];
        let want: f64 = rest
            .trim_start()
            .split([',', '\n', '}'])
            .next()
            .unwrap()
            .trim()
            .parse()
            .unwrap();
        let got = metrics::ssim(&base, &load(name)).unwrap();
        // Same formula, both in f64: agreement to rounding (the inputs are 8-bit).
        assert!(
            (got - want).abs() < 1e-6,
            "{name}: {got} vs scikit-image {want}"
        );
        assert!((metrics::dssim(&base, &load(name)).unwrap() - (1.0 - want) / 2.0).abs() < 1e-6);
    }
    assert!((metrics::ssim(&base, &base).unwrap() - 1.0).abs() < 1e-12);
}

#[test]
fn tonemap_l1_and_psnr() {
    let mut a = Image::new(2, 1);
    a.rgb = vec![[0.5, 2.0, 0.001], [0.0, 0.25, 1.0]];
    let t = metrics::tonemap(&a, 1.0);
    assert!((t.rgb[0][0] - 0.735_357).abs() < 1e-5, "sRGB(0.5)");
    assert!((t.rgb[0][1] - 1.0).abs() < 1e-6, "clamped");
    assert!((t.rgb[0][2] - 0.012_92).abs() < 1e-6, "linear segment");
    let mut b = a.clone();
    b.rgb[1][2] = 0.5;
    assert!((metrics::relative_l1(&b, &a) - 0.5 / 3.751).abs() < 1e-6);
    // mse = 0.25/6, peak 2: 10 log10(4 / (0.25/6)).
    assert!((metrics::psnr(&b, &a) - 10.0 * (4.0f64 / (0.25 / 6.0)).log10()).abs() < 1e-5);
    assert!(metrics::psnr(&a, &a).is_infinite());
}

/// A 48×20 image, dark left of column 23 and bright from it on, with a
/// faint gradient so that no two other neighbours differ by much.
fn step_image() -> Image {
    let (w, h) = (48, 20);
    let rgb = (0..w * h)
        .map(|i| {
            let (x, y) = (i % w, i / w);
            let v = if x < 23 { 0.1 } else { 0.8 } + 0.002 * y as f32;
            [v, v, v]
        })
        .collect();
    Image {
        width: w,
        height: h,
        rgb,
    }
}

#[test]
fn sharp_edges_mark_the_band_around_a_jump() {
    let img = step_image();
    let band = metrics::sharp_edges(&img, 0.1, 2);
    for (i, &b) in band.iter().enumerate() {
        let x = i % img.width;
        // Columns 22 and 23 differ; two more on each side are the dilation.
        assert_eq!(b, (20..=25).contains(&x), "pixel {i} (column {x})");
    }
    assert!(metrics::sharp_edges(&img, 0.8, 2).iter().all(|&b| !b));
}

/// Over every pixel the banded DSSIM is the whole image's (the same mean,
/// summed in another order); an error only at the edge reads larger inside
/// the band than over the image; an empty band or a mask of another size
/// gives None.
#[test]
fn dssim_in_a_band() {
    let gt = step_image();
    let mut soft = gt.clone();
    for (i, p) in soft.rgb.iter_mut().enumerate() {
        let x = i % gt.width;
        if x == 22 || x == 23 {
            *p = [0.45; 3];
        }
    }
    let all = vec![true; gt.rgb.len()];
    let whole = metrics::dssim(&soft, &gt).unwrap();
    let over_all = metrics::dssim_in(&soft, &gt, &all).unwrap();
    assert!((whole - over_all).abs() < 1e-12, "{whole} vs {over_all}");
    let band = metrics::sharp_edges(&gt, 0.1, 2);
    let inside = metrics::dssim_in(&soft, &gt, &band).unwrap();
    assert!(inside > 2.0 * whole, "{inside} vs {whole}");
    assert!(metrics::dssim_in(&soft, &gt, &vec![false; gt.rgb.len()]).is_none());
    assert!(metrics::dssim_in(&soft, &gt, &[true; 3]).is_none());
}
