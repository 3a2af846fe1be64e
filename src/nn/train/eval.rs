//! Quality on held-out data at equal storage (64 numbers per channel), the
//! table `nbf eval` prints: reconstruction DSSIM of the representation
//! network D(E(f)) against SH (degree 7), Haar (scaling + 31) and SG (16
//! lobes) on held-out lights, and the DPI relative error of the DPI network
//! against the SH and Haar double products on held-out light/transport pairs.

use candle_core::{Device, Result, Tensor};

use super::trainer::ProductModel;
use crate::basis::{Basis, HaarBasis, SgBasis, ShBasis};
use crate::metrics::{self, Image};
use crate::sphere::octahedral::{SphericalMap, dpi};

fn image(m: &SphericalMap) -> Image {
    Image {
        width: m.n,
        height: m.n,
        rgb: m.rgb.clone(),
    }
}

/// DSSIM of `approx` against `gt` after the fixed tonemap (mean luminance to 0.18).
pub fn map_dssim(gt: &SphericalMap, approx: &SphericalMap) -> f64 {
    let mean: f64 = gt
        .rgb
        .iter()
        .map(|v| (0.2126 * v[0] + 0.7152 * v[1] + 0.0722 * v[2]) as f64)
        .sum::<f64>()
        / gt.rgb.len() as f64;
    let e = (0.18 / mean.max(1e-12)) as f32;
    metrics::dssim(
        &metrics::tonemap(&image(approx), e),
        &metrics::tonemap(&image(gt), e),
    )
    .unwrap_or(f64::NAN)
}

/// D(E(f)) back in linear units (the decoder works in the μ-law domain).
pub fn reconstruct(m: &ProductModel, maps: &[SphericalMap]) -> Result<Vec<SphericalMap>> {
    let n = m.spec.encoder.map_size;
    let mu = m.spec.encoder.layers[0].mu_law.unwrap_or(16.0);
    let dev = Device::Cpu;
    let mut out = Vec::new();
    for chunk in maps.chunks(8) {
        let flat: Vec<f32> = chunk
            .iter()
            .flat_map(|x| x.rgb.iter().flatten().copied())
            .collect();
        let x = Tensor::from_vec(flat, (chunk.len(), n, n, 3), &dev)?;
        let y: Vec<f32> = m
            .decoder
            .decode(&m.encoder.encode(&x)?)?
            .flatten_all()?
            .to_vec1()?;
        for c in y.chunks_exact(n * n * 3) {
            out.push(SphericalMap {
                n,
                rgb: c
                    .chunks_exact(3)
                    .map(|t| {
                        [t[0], t[1], t[2]]
                            .map(|v| (((1.0 + mu).powf(v.max(0.0)) - 1.0) / mu).max(0.0))
                    })
                    .collect(),
            });
        }
    }
    Ok(out)
}

/// The DPI network's predictions for pairs (lights[k], transports[k]).
pub fn neural_dpi(
    m: &ProductModel,
    lights: &[SphericalMap],
    transports: &[SphericalMap],
) -> Result<Vec<[f64; 3]>> {
    let n = m.spec.encoder.map_size;
    let dev = Device::Cpu;
    let mut out = Vec::new();
    for (l, t) in lights.chunks(8).zip(transports.chunks(8)) {
        let flat: Vec<f32> = l
            .iter()
            .chain(t)
            .flat_map(|x| x.rgb.iter().flatten().copied())
            .collect();
        let x = Tensor::from_vec(flat, (2 * l.len(), n, n, 3), &dev)?;
        let z = m.encoder.encode(&x)?;
        let zz = Tensor::cat(
            &[&z.narrow(0, 0, l.len())?, &z.narrow(0, l.len(), l.len())?],
            1,
        )?;
        let p: Vec<f32> = m.net.forward(&zz)?.flatten_all()?.to_vec1()?;
        out.extend(
            p.chunks_exact(3)
                .map(|c| [c[0] as f64, c[1] as f64, c[2] as f64]),
        );
    }
    Ok(out)
}

fn rel(pred: &[f64; 3], gt: &[f64; 3]) -> f64 {
    (0..3)
        .map(|c| (pred[c] - gt[c]).abs() / (gt[c].abs() + 0.01))
        .sum::<f64>()
        / 3.0
}

/// The evaluation table (markdown), on `lights` (reconstruction), and the
/// pairs (lights[k], transports[k]) (DPI); `sg_maps` caps the maps the slow
/// SG fit runs on.
pub fn table(
    m: &ProductModel,
    lights: &[SphericalMap],
    transports: &[SphericalMap],
    sg_maps: usize,
) -> Result<String> {
    let sh = ShBasis::new(7);
    let haar = HaarBasis { k: 31 };
    let sg = SgBasis {
        lobes: 16,
        steps: 300,
    };
    let rec = reconstruct(m, lights)?;
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    let d_neural: Vec<f64> = lights
        .iter()
        .zip(&rec)
        .map(|(g, r)| map_dssim(g, r))
        .collect();
    let d_sh: Vec<f64> = lights
        .iter()
        .map(|g| map_dssim(g, &sh.reconstruct(&sh.project(g), g.n)))
        .collect();
    let d_haar: Vec<f64> = lights
        .iter()
        .map(|g| map_dssim(g, &haar.reconstruct(&haar.project(g), g.n)))
        .collect();
    let d_sg: Vec<f64> = lights
        .iter()
        .take(sg_maps)
        .map(|g| map_dssim(g, &sg.reconstruct(&sg.project(g), g.n)))
        .collect();
    let k = lights.len().min(transports.len());
    let gt: Vec<[f64; 3]> = (0..k).map(|i| dpi(&lights[i], &transports[i])).collect();
    let pn = neural_dpi(m, &lights[..k], &transports[..k])?;
    let e_neural: Vec<f64> = pn.iter().zip(&gt).map(|(p, g)| rel(p, g)).collect();
    let e_sh: Vec<f64> = (0..k)
        .map(|i| {
            rel(
                &sh.dpi(&sh.project(&lights[i]), &sh.project(&transports[i])),
                &gt[i],
            )
        })
        .collect();
    let e_haar: Vec<f64> = (0..k)
        .map(|i| {
            rel(
                &haar.dpi(&haar.project(&lights[i]), &haar.project(&transports[i])),
                &gt[i],
            )
        })
        .collect();
    let mut s = String::new();
    s.push_str(&format!(
        "held-out: {} lights (reconstruction; SG on the first {}), {k} light/transport pairs (DPI)\n\n",
        lights.len(),
        d_sg.len()
    ));
    s.push_str("| method (64 numbers/channel) | reconstruction DSSIM | DPI relative error |\n|---|---|---|\n");
    s.push_str(&format!(
        "| neural (ours) | {:.4} | {:.4} |\n",
        mean(&d_neural),
        mean(&e_neural)
    ));
    s.push_str(&format!(
        "| SH, degree 7 | {:.4} | {:.4} |\n",
        mean(&d_sh),
        mean(&e_sh)
    ));
    s.push_str(&format!(
        "| Haar, scaling + 31 | {:.4} | {:.4} |\n",
        mean(&d_haar),
        mean(&e_haar)
    ));
    s.push_str(&format!("| SG, 16 lobes | {:.4} | - |\n", mean(&d_sg)));
    Ok(s)
}
