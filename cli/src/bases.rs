//! `nbf compare-bases`: one environment map through every basis at equal storage.

use std::time::Instant;

use nbf::basis::{Basis, HaarBasis, SgBasis, ShBasis};
use nbf::metrics::{self, Image};
use nbf::render::output;
use nbf::sphere::envmap::{Equirect, load_equirect};
use nbf::sphere::octahedral::SphericalMap;

#[derive(clap::Args)]
pub struct CompareBasesArgs {
    /// Equirectangular .hdr or .exr map.
    pub env: std::path::PathBuf,
    /// Output folder.
    #[arg(long)]
    pub out: std::path::PathBuf,
    /// Octahedral map size (a power of two for the wavelets).
    #[arg(long, default_value_t = 128)]
    pub n: usize,
}

pub fn compare_bases(env: &std::path::Path, out: &std::path::Path, n: usize) -> anyhow::Result<()> {
    if !n.is_power_of_two() || n < 16 {
        anyhow::bail!("--n must be a power of two of at least 16 (the Haar transform), got {n}");
    }
    let (eq, report) = load_equirect(env)?;
    let gt = eq.to_octahedral(n, 4);
    let name = env
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("env")
        .to_string();
    let [sh, haar, sg] = reconstructions(&eq, &gt, n);
    // Tonemap: a fixed exposure per map, mean luminance to 0.18.
    let mean: f64 = gt
        .rgb
        .iter()
        .map(|v| (0.2126 * v[0] + 0.7152 * v[1] + 0.0722 * v[2]) as f64)
        .sum::<f64>()
        / (n * n) as f64;
    let exposure = (0.18 / mean.max(1e-12)) as f32;
    let image = |m: &SphericalMap| Image {
        width: n,
        height: n,
        rgb: m.rgb.clone(),
    };
    let gt_img = image(&gt);
    let gt_tm = metrics::tonemap(&gt_img, exposure);
    std::fs::create_dir_all(out).map_err(|e| anyhow::anyhow!("{}: {e}", out.display()))?;
    let methods: [(&str, &str, &SphericalMap, usize, f64); 4] = [
        ("gt", "GT", &gt, 0, 0.0),
        ("sh", "SH L=7", &sh.0, sh.1, sh.2),
        ("wavelet", "wavelet 1+31", &haar.0, haar.1, haar.2),
        ("sg", "SG 16 lobes", &sg.0, sg.1, sg.2),
    ];
    let mut panels: Vec<(image::RgbImage, Vec<String>)> = Vec::new();
    let mut csv =
        String::from("map,method,storage_floats_per_channel,dssim,rel_l1,psnr,cpu_seconds\n");
    println!(
        "{name}: {}x{} equirect, {} negative texels clamped, octahedral {n}x{n}, exposure {exposure:.3}",
        eq.width, eq.height, report.negative_clamped
    );
    println!(
        "  {:<8} {:>8} {:>10} {:>10} {:>8} {:>8}",
        "method", "storage", "DSSIM", "rel L1", "PSNR", "CPU s"
    );
    for (k, (label, caption, m, storage, secs)) in methods.iter().enumerate() {
        let img = image(m);
        let tm = metrics::tonemap(&img, exposure);
        let mut panel = image::RgbImage::new(n as u32, n as u32);
        for (i, p) in tm.rgb.iter().enumerate() {
            let px = p.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8);
            panel.put_pixel((i % n) as u32, (i / n) as u32, image::Rgb(px));
        }
        let mut lines = vec![caption.to_string()];
        if k == 0 {
            lines.push(format!("{n}x{n} octahedral"));
        }
        if k > 0 {
            let dssim = metrics::dssim(&tm, &gt_tm).unwrap_or(f64::NAN);
            let l1 = metrics::relative_l1(&img, &gt_img);
            let psnr = metrics::psnr(&img, &gt_img);
            println!("  {label:<8} {storage:>8} {dssim:>10.5} {l1:>10.4} {psnr:>8.2} {secs:>8.2}");
            lines.push(format!("DSSIM {dssim:.4}"));
            csv.push_str(&format!(
                "{name},{label},{storage},{dssim:.6},{l1:.6},{psnr:.3},{secs:.3}\n"
            ));
        }
        panels.push((panel, lines));
    }
    let refs: Vec<(&image::RgbImage, Vec<String>)> =
        panels.iter().map(|(p, c)| (p, c.clone())).collect();
    // Panels at least 256 pixels wide, so that the captions fit.
    let grid = nbf_cli::lab::figure::panel_row(&refs, 256);
    let png = out.join(format!("{name}_bases.png"));
    output::write_rgb8_png(&png, &grid)?;
    let csv_path = out.join(format!("{name}_metrics.csv"));
    output::write_text(&csv_path, &csv)?;
    println!(
        "wrote {} (GT | SH | wavelet | SG, DSSIM under each) and {}",
        png.display(),
        csv_path.display()
    );
    Ok(())
}

/// A map through one basis: its reconstruction, the floats it stores per
/// channel, and the CPU seconds of projecting and reconstructing.
fn run_basis<B: Basis>(b: &B, fit_on: &SphericalMap, n: usize) -> (SphericalMap, usize, f64) {
    let t0 = Instant::now();
    let c = b.project(fit_on);
    let m = b.reconstruct(&c, n);
    (m, b.storage_floats(&c), t0.elapsed().as_secs_f64())
}

/// SH (degree 7), Haar (scaling + 31) and 16 SG lobes, all about 64
/// numbers per channel, through the one basis interface. SG lobes are
/// fitted on a 64x64 copy (the fit's cost grows with texels).
fn reconstructions(eq: &Equirect, gt: &SphericalMap, n: usize) -> [(SphericalMap, usize, f64); 3] {
    let fit_map = if n > 64 {
        eq.to_octahedral(64, 4)
    } else {
        gt.clone()
    };
    let sg = SgBasis {
        lobes: 16,
        steps: 400,
    };
    [
        run_basis(&ShBasis::new(7), gt, n),
        run_basis(&HaarBasis { k: 31 }, gt, n),
        run_basis(&sg, &fit_map, n),
    ]
}
