//! Image metrics (docs/architecture.md, "Metrics"): tonemapping to sRGB, SSIM as Wang et al.
//! (Gaussian window 11, σ = 1.5, k1 = 0.01, k2 = 0.03, data range 1, mean
//! over channels), DSSIM = (1 − SSIM)/2, relative L1 and PSNR on linear HDR.

/// An RGB image, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Linear RGB, row-major.
    pub rgb: Vec<[f32; 3]>,
}

impl Image {
    /// A black image.
    pub fn new(width: usize, height: usize) -> Image {
        Image {
            width,
            height,
            rgb: vec![[0.0; 3]; width * height],
        }
    }
}

/// sRGB OETF of a linear value in [0, 1].
pub fn srgb_oetf(v: f32) -> f32 {
    if v <= 0.003_130_8 {
        12.92 * v
    } else {
        1.055 * v.powf(1.0 / 2.4) - 0.055
    }
}

/// Fixed exposure, clamp to [0, 1], sRGB OETF: what SSIM is computed on.
pub fn tonemap(img: &Image, exposure: f32) -> Image {
    Image {
        width: img.width,
        height: img.height,
        rgb: img
            .rgb
            .iter()
            .map(|p| p.map(|v| srgb_oetf((v * exposure).clamp(0.0, 1.0))))
            .collect(),
    }
}

const RADIUS: usize = 5; // 11 taps: scipy's gaussian_filter truncates at 3.5σ -> int(3.5*1.5+0.5)
const SIGMA: f64 = 1.5;

fn gaussian() -> [f64; 2 * RADIUS + 1] {
    let mut g = [0f64; 2 * RADIUS + 1];
    for (i, v) in g.iter_mut().enumerate() {
        let x = i as f64 - RADIUS as f64;
        *v = (-x * x / (2.0 * SIGMA * SIGMA)).exp();
    }
    let s: f64 = g.iter().sum();
    g.map(|v| v / s)
}

/// Mean SSIM over channels, on images with values in [0, 1] (data range 1),
/// averaged over the pixels whose 11×11 window lies inside the image (as
/// scikit-image does, cropping (11−1)/2 pixels at each border). Population
/// (not sample) covariances. Images smaller than 11×11 give `None`.
pub fn ssim(a: &Image, b: &Image) -> Option<f64> {
    let maps = ssim_maps(a, b)?;
    let (w, h) = (a.width, a.height);
    let mut total = 0f64;
    for map in &maps {
        let mut sum = 0f64;
        let mut count = 0usize;
        for yy in RADIUS..h - RADIUS {
            for xx in RADIUS..w - RADIUS {
                sum += map[yy * w + xx];
                count += 1;
            }
        }
        total += sum / count as f64;
    }
    Some(total / 3.0)
}

/// [`dssim`] over the pixels of `mask` (one flag per pixel) whose window
/// lies inside the image: (1 − their mean SSIM) / 2. `None` for images
/// smaller than 11×11, a mask of another size, or one with no such pixel.
pub fn dssim_in(a: &Image, b: &Image, mask: &[bool]) -> Option<f64> {
    let maps = ssim_maps(a, b)?;
    let (w, h) = (a.width, a.height);
    if mask.len() != w * h {
        return None;
    }
    let (mut sum, mut count) = (0f64, 0usize);
    for yy in RADIUS..h - RADIUS {
        for xx in RADIUS..w - RADIUS {
            let i = yy * w + xx;
            if mask[i] {
                sum += (maps[0][i] + maps[1][i] + maps[2][i]) / 3.0;
                count += 1;
            }
        }
    }
    (count > 0).then(|| (1.0 - sum / count as f64) / 2.0)
}

/// The pixels within `dilate` pixels (in x and in y) of a sharp edge of
/// `img` (values in [0, 1], a tonemapped frame): two neighbours, side by
/// side or one above the other, whose luminances differ by more than
/// `jump`. Under a sun these are its shadows' boundaries, and silhouettes.
pub fn sharp_edges(img: &Image, jump: f32, dilate: usize) -> Vec<bool> {
    let (w, h) = (img.width, img.height);
    let luma: Vec<f32> = img
        .rgb
        .iter()
        .map(|p| 0.2126 * p[0] + 0.7152 * p[1] + 0.0722 * p[2])
        .collect();
    let mut edge = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            for j in [(x + 1 < w).then(|| i + 1), (y + 1 < h).then(|| i + w)]
                .into_iter()
                .flatten()
            {
                if (luma[i] - luma[j]).abs() > jump {
                    edge[i] = true;
                    edge[j] = true;
                }
            }
        }
    }
    let d = dilate as isize;
    let mut band = vec![false; w * h];
    for y in 0..h as isize {
        for x in 0..w as isize {
            let near = (-d..=d).any(|dy| {
                (-d..=d).any(|dx| {
                    let (nx, ny) = (x + dx, y + dy);
                    nx >= 0
                        && ny >= 0
                        && nx < w as isize
                        && ny < h as isize
                        && edge[(ny * w as isize + nx) as usize]
                })
            });
            band[(y * w as isize + x) as usize] = near;
        }
    }
    band
}

/// Per channel, the SSIM of every pixel whose window lies inside the
/// image (0 elsewhere).
fn ssim_maps(a: &Image, b: &Image) -> Option<[Vec<f64>; 3]> {
    if a.width != b.width
        || a.height != b.height
        || a.width < 2 * RADIUS + 1
        || a.height < 2 * RADIUS + 1
    {
        return None;
    }
    let (w, h) = (a.width, a.height);
    let g = gaussian();
    let (c1, c2) = ((0.01f64).powi(2), (0.03f64).powi(2));
    let channel = |c: usize| -> Vec<f64> {
        // Separable weighted sums of x, y, x², y², xy.
        let planes: [Vec<f64>; 5] = {
            let x: Vec<f64> = a.rgb.iter().map(|p| p[c] as f64).collect();
            let y: Vec<f64> = b.rgb.iter().map(|p| p[c] as f64).collect();
            [
                x.clone(),
                y.clone(),
                x.iter().map(|v| v * v).collect(),
                y.iter().map(|v| v * v).collect(),
                x.iter().zip(&y).map(|(p, q)| p * q).collect(),
            ]
        };
        let filtered: Vec<Vec<f64>> = planes
            .iter()
            .map(|p| {
                // Horizontal pass on valid columns, then vertical on valid rows.
                let mut t = vec![0f64; w * h];
                for yy in 0..h {
                    for xx in RADIUS..w - RADIUS {
                        t[yy * w + xx] = (0..=2 * RADIUS)
                            .map(|k| g[k] * p[yy * w + xx + k - RADIUS])
                            .sum();
                    }
                }
                let mut o = vec![0f64; w * h];
                for yy in RADIUS..h - RADIUS {
                    for xx in RADIUS..w - RADIUS {
                        o[yy * w + xx] = (0..=2 * RADIUS)
                            .map(|k| g[k] * t[(yy + k - RADIUS) * w + xx])
                            .sum();
                    }
                }
                o
            })
            .collect();
        let mut map = vec![0f64; w * h];
        for yy in RADIUS..h - RADIUS {
            for xx in RADIUS..w - RADIUS {
                let i = yy * w + xx;
                let (mx, my) = (filtered[0][i], filtered[1][i]);
                let vx = filtered[2][i] - mx * mx;
                let vy = filtered[3][i] - my * my;
                let cxy = filtered[4][i] - mx * my;
                map[i] = ((2.0 * mx * my + c1) * (2.0 * cxy + c2))
                    / ((mx * mx + my * my + c1) * (vx + vy + c2));
            }
        }
        map
    };
    Some([channel(0), channel(1), channel(2)])
}

/// (1 − SSIM) / 2.
pub fn dssim(a: &Image, b: &Image) -> Option<f64> {
    ssim(a, b).map(|s| (1.0 - s) / 2.0)
}

/// Σ|a − ref| / Σ|ref| over all channels (linear values).
pub fn relative_l1(a: &Image, reference: &Image) -> f64 {
    let (mut num, mut den) = (0f64, 0f64);
    for (p, q) in a.rgb.iter().zip(&reference.rgb) {
        for c in 0..3 {
            num += (p[c] as f64 - q[c] as f64).abs();
            den += (q[c] as f64).abs();
        }
    }
    if den == 0.0 {
        if num == 0.0 { 0.0 } else { f64::INFINITY }
    } else {
        num / den
    }
}

/// PSNR in dB with the reference's maximum as the peak (linear HDR).
pub fn psnr(a: &Image, reference: &Image) -> f64 {
    let peak = reference.rgb.iter().flatten().fold(0f32, |m, &v| m.max(v)) as f64;
    let n = (reference.rgb.len() * 3) as f64;
    let mse: f64 = a
        .rgb
        .iter()
        .zip(&reference.rgb)
        .flat_map(|(p, q)| (0..3).map(move |c| (p[c] as f64 - q[c] as f64).powi(2)))
        .sum::<f64>()
        / n;
    if mse == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (peak * peak / mse).log10()
    }
}
