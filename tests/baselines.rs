//! The baselines' per-pixel kernels (SH, wavelet and SG, DPI and TPI)
//! against their CPU versions, on odd shapes, in every precision variant.
//!
//! Tolerance, for every kernel: |got − ref| ≤ L·u·Σ|terms| + u_out·|ref|,
//! the forward error bound of an accumulation chain of length L in
//! arithmetic of unit roundoff u (2^-24 for fp32, 2^-11 for fp16 arithmetic)
//! over the magnitudes of the summed terms (`RefRgb::abs`), plus the final
//! rounding to the storage type (u_out = 2^-11 for fp16 storage). The
//! references see exactly the stored (rounded) inputs.
mod common;

use nbf::basis::{haar, sg};
use nbf::kernels::baselines::{HaarDpi, HaarTpi, RefRgb, SgDpi, SgTpi, ShDpi, ShTpi};
use nbf::kernels::{Precision, Rows};

const N_PIXELS: usize = 1003; // not a multiple of the workgroup size

/// (arithmetic, storage) unit roundoffs.
fn units(p: Precision) -> (f64, f64) {
    (p.unit_roundoff(), p.storage_roundoff())
}

fn check(kernel: &str, got: &[f32], want: &[RefRgb], rel_terms: f64, rel_out: f64) {
    assert_eq!(got.len(), 3 * want.len());
    for (i, w) in want.iter().enumerate() {
        let g = &got[3 * i..3 * i + 3];
        let ex = w.excess(g, rel_terms, rel_out);
        assert!(
            ex <= 0.0,
            "{kernel} pixel {i}: got {g:?}, want {:?} (|terms| {:?}, over tolerance by {ex:e})",
            w.rgb,
            w.abs
        );
    }
    // The check can fail: on the pixel whose result is largest against its
    // terms, an error of 1 % (10 % with fp16 arithmetic) is refused.
    let w = want
        .iter()
        .max_by(|a, b| (a.rgb[0].abs() / a.abs[0]).total_cmp(&(b.rgb[0].abs() / b.abs[0])))
        .expect("pixels");
    let f = if rel_terms > 1e-4 { 1.1 } else { 1.01 };
    let off = [(w.rgb[0] * f) as f32, w.rgb[1] as f32, w.rgb[2] as f32];
    assert!(
        w.excess(&off, rel_terms, rel_out) > 0.0,
        "{kernel}: tolerance too loose"
    );
}

fn sh_coeffs(rng: &mut common::Rng, c: usize) -> [Vec<f64>; 3] {
    // A dominant DC term and detail decaying with degree, as projections of
    // real (positive) maps have.
    [0, 1, 2].map(|_| {
        (0..c)
            .map(|k| match k {
                0 => 2.0 + 0.5 * rng.sym() as f64,
                _ => rng.sym() as f64 / (1.0 + (k as f64).sqrt()),
            })
            .collect()
    })
}

#[test]
fn sh_dpi_matches_cpu() {
    let ctx = common::ctx_quick_compile();
    for p in Precision::ALL {
        for l_max in [4, 7] {
            let k = ShDpi::new(&ctx, l_max, p).unwrap();
            let c = k.coefficients();
            let mut rng = common::Rng::new(l_max as u64);
            let light = sh_coeffs(&mut rng, c);
            let pixels: Vec<_> = (0..N_PIXELS).map(|_| sh_coeffs(&mut rng, c)).collect();
            k.set_light(&ctx, &light).unwrap();
            let t = k.upload_transport(&ctx, "t", &pixels).unwrap();
            let y = Rows::new(&ctx, "y", N_PIXELS, 3, p).unwrap();
            ctx.run(|rec| k.record(rec, &t, &y)).unwrap();
            let (u, u_out) = units(p);
            // Chain: C/4 per vec4 lane, then 4 lanes.
            let chain = (c / 4 + 4) as f64;
            check(
                k.name(),
                &y.read(&ctx).unwrap(),
                &k.reference(&light, &pixels),
                chain * u,
                u_out,
            );
            assert_eq!(k.take_saturated(&ctx).unwrap(), 0);
        }
    }
    common::assert_clean(&ctx);
}

#[test]
fn sh_tpi_matches_cpu() {
    let ctx = common::ctx_quick_compile();
    for p in Precision::ALL {
        for l_max in [3, 7] {
            let mut k = ShTpi::new(&ctx, l_max, p).unwrap();
            let c = nbf::basis::sh::count(l_max);
            let mut rng = common::Rng::new(10 + l_max as u64);
            let light = sh_coeffs(&mut rng, c);
            let n = 301;
            let vis: Vec<_> = (0..n).map(|_| sh_coeffs(&mut rng, c)).collect();
            let brdf: Vec<_> = (0..n).map(|_| sh_coeffs(&mut rng, c)).collect();
            k.set_light(&ctx, &light).unwrap();
            let v = k.upload_coefficients(&ctx, "v", &vis).unwrap();
            let b = k.upload_coefficients(&ctx, "b", &brdf).unwrap();
            let y = Rows::new(&ctx, "y", n, 3, p).unwrap();
            ctx.run(|rec| k.record(rec, &v, &b, &y)).unwrap();
            let (u, u_out) = units(p);
            // Chain: the row dot (C/4 + 4), the sum over j (C), and the
            // product matrix's own rounding to fp32 (or fp16 on load), 1 step;
            // the fp64 Gaunt table itself is exact to ~1e-12.
            let chain = (c / 4 + 4 + c + 1) as f64;
            check(
                k.name(),
                &y.read(&ctx).unwrap(),
                &k.reference(&light, &vis, &brdf),
                chain * u + 1e-9,
                u_out,
            );
        }
    }
    common::assert_clean(&ctx);
}

fn sparse(rng: &mut common::Rng, n_map: usize, k: usize) -> haar::Sparse {
    let n2 = (n_map * n_map) as u64;
    let mut idx: Vec<u32> = Vec::new();
    while idx.len() < k {
        let i = 1 + (rng.next_u64() % (n2 - 1)) as u32;
        if !idx.contains(&i) {
            idx.push(i);
        }
    }
    // Coarse levels for some, so that light and transport share indices.
    for (j, i) in idx.iter_mut().enumerate().take(k / 3) {
        *i = 1 + j as u32;
    }
    idx.sort_unstable();
    idx.dedup();
    haar::Sparse {
        n: n_map,
        scaling: 1.0 + rng.sym() as f64 * 0.5,
        details: idx.into_iter().map(|i| (i, rng.sym() as f64)).collect(),
    }
}

#[test]
fn haar_dpi_matches_cpu() {
    let ctx = common::ctx_quick_compile();
    for p in Precision::ALL {
        for (n_map, k) in [(32, 13), (128, 31)] {
            let kern = HaarDpi::new(&ctx, n_map, k, p).unwrap();
            let mut rng = common::Rng::new(n_map as u64);
            // The light keeps more coefficients than a pixel (any number is allowed).
            let light = [0, 1, 2].map(|_| sparse(&mut rng, n_map, 3 * k));
            // Pixels keep k or fewer details.
            let pixels: Vec<[haar::Sparse; 3]> = (0..N_PIXELS)
                .map(|i| [0, 1, 2].map(|_| sparse(&mut rng, n_map, k - (i % 4))))
                .collect();
            kern.set_light(&ctx, &light).unwrap();
            let t = kern.upload_transport(&ctx, "t", &pixels).unwrap();
            let y = Rows::new(&ctx, "y", N_PIXELS, 3, p).unwrap();
            ctx.run(|rec| kern.record(rec, &t, &y)).unwrap();
            let (u, u_out) = units(p);
            let chain = (k + 2) as f64;
            check(
                kern.name(),
                &y.read(&ctx).unwrap(),
                &kern.reference(&light, &pixels),
                chain * u,
                u_out,
            );
        }
    }
    common::assert_clean(&ctx);
}

#[test]
fn haar_dpi_refuses_bad_transport() {
    let ctx = common::ctx_quick_compile();
    let kern = HaarDpi::new(&ctx, 32, 4, Precision::F32).unwrap();
    let mut rng = common::Rng::new(3);
    let ok = sparse(&mut rng, 32, 4);
    let mut far = ok.clone();
    far.details[0].0 = 32 * 32; // beyond the map
    // k = 4 pads to 8 pairs: 7 details fit, 8 do not.
    let many = sparse(&mut rng, 32, 8);
    let mut nan = ok.clone();
    nan.details[1].1 = f64::NAN;
    let mut twice = ok.clone();
    twice.details[1].0 = twice.details[0].0;
    for (bad, what) in [
        (far, "outside"),
        (many, "at most"),
        (nan, "not finite"),
        (twice, "increasing"),
    ] {
        let px = [ok.clone(), bad, ok.clone()];
        let e = kern
            .upload_transport(&ctx, "t", &[px])
            .err()
            .expect("refused")
            .to_string();
        assert!(e.contains(what) && e.contains("pixel 0 channel 1"), "{e}");
    }
    assert!(HaarDpi::new(&ctx, 512, 4, Precision::F32).is_err());
    common::assert_clean(&ctx);
}

/// k details, about half of them among the 63 of levels 0–2 (the 8×8
/// corner of the coefficient array: every type of every coarse square), so
/// that the light, the visibility and the BRDF share indices and squares
/// and every case of the tripling theorem occurs.
fn sparse_coarse(rng: &mut common::Rng, n_map: usize, k: usize) -> haar::Sparse {
    let n2 = (n_map * n_map) as u64;
    let mut idx: Vec<u32> = Vec::new();
    while idx.len() < k {
        let i = if rng.next_u64().is_multiple_of(2) {
            let (r, c) = (rng.next_u64() % 8, rng.next_u64() % 8);
            (r * n_map as u64 + c) as u32
        } else {
            (rng.next_u64() % n2) as u32
        };
        if i != 0 && !idx.contains(&i) {
            idx.push(i);
        }
    }
    idx.sort_unstable();
    haar::Sparse {
        n: n_map,
        scaling: 1.0 + rng.sym() as f64 * 0.5,
        details: idx.into_iter().map(|i| (i, rng.sym() as f64)).collect(),
    }
}

#[test]
fn haar_tpi_matches_cpu() {
    let ctx = common::ctx_quick_compile();
    for p in Precision::ALL {
        // 255 details: past llvmpipe's 65,535 loop iterations per
        // invocation had the searches stayed loops (the kernel writes them out).
        for (n_map, k, n) in [(32, 13, 301), (128, 31, 301), (128, 255, 61)] {
            let kern = HaarTpi::new(&ctx, n_map, k, p).unwrap();
            let mut rng = common::Rng::new(70 + n_map as u64);
            let light = [0, 1, 2].map(|_| sparse_coarse(&mut rng, n_map, 3 * k));
            let vis: Vec<[haar::Sparse; 3]> = (0..n)
                .map(|i| [0, 1, 2].map(|_| sparse_coarse(&mut rng, n_map, k - (i % 4))))
                .collect();
            let brdf: Vec<[haar::Sparse; 3]> = (0..n)
                .map(|i| [0, 1, 2].map(|_| sparse_coarse(&mut rng, n_map, k - (i % 3))))
                .collect();
            kern.set_light(&ctx, &light).unwrap();
            let v = kern.upload(&ctx, "v", &vis).unwrap();
            let b = kern.upload(&ctx, "b", &brdf).unwrap();
            let y = Rows::new(&ctx, "y", n, 3, p).unwrap();
            ctx.run(|rec| kern.record(rec, &v, &b, &y)).unwrap();
            let (_, u_out) = units(p);
            // fp32 in every variant: a chain of about 5 roundings per kept
            // detail (the terms of the two loops), 3 per coarser level in a
            // square value, and the light's square values rounded to fp32.
            let levels = n_map.trailing_zeros() as usize;
            let chain = (5 * (k + 1) + 3 * levels + 4) as f64;
            check(
                kern.name(),
                &y.read(&ctx).unwrap(),
                &kern.reference(&light, &vis, &brdf).unwrap(),
                chain * 2f64.powi(-24),
                u_out,
            );
            assert_eq!(kern.take_saturated(&ctx).unwrap(), 0);
        }
    }
    // Transport of the double product (padding 0) is refused, and so are
    // maps beyond 128 (their indices reach the padding's 0xffff).
    let kern = HaarTpi::new(&ctx, 32, 4, Precision::F32).unwrap();
    let dpi = HaarDpi::new(&ctx, 32, 4, Precision::F32).unwrap();
    let mut rng = common::Rng::new(9);
    let px = [0, 1, 2].map(|_| sparse_coarse(&mut rng, 32, 4));
    let t = dpi
        .upload_transport(&ctx, "t", std::slice::from_ref(&px))
        .unwrap();
    let v = kern.upload(&ctx, "v", &[px]).unwrap();
    let y = Rows::new(&ctx, "y", 1, 3, Precision::F32).unwrap();
    let Err(e) = ctx.run(|rec| kern.record(rec, &v, &t, &y)) else {
        panic!("DPI transport taken by the TPI kernel");
    };
    let e = e.to_string();
    assert!(
        e.contains("haar_tpi") && e.contains("another wavelet kernel"),
        "{e}"
    );
    assert!(HaarTpi::new(&ctx, 256, 4, Precision::F32).is_err());
    common::assert_clean(&ctx);
}

fn lobes(rng: &mut common::Rng, j: usize, ch: usize) -> Vec<sg::Lobe> {
    (0..j)
        .map(|_| {
            let a = [rng.sym(), rng.sym(), rng.sym()].map(|v| v as f64);
            let n = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt().max(1e-3);
            let mut amplitude = [0.0; 3];
            amplitude[ch] = 0.2 + rng.sym() as f64;
            sg::Lobe {
                axis: a.map(|v| v / n),
                // Sharpness from broad (0.5) to sharp (~200).
                sharpness: 0.5 * (rng.sym() as f64 * 3.0 + 3.0).exp(),
                amplitude,
            }
        })
        .collect()
}

#[test]
fn sg_dpi_matches_cpu() {
    let ctx = common::ctx_quick_compile();
    for p in Precision::ALL {
        for (j, jl) in [(7, 5), (16, 16)] {
            let k = SgDpi::new(&ctx, j, jl, p).unwrap();
            let mut rng = common::Rng::new(j as u64);
            let light = [0, 1, 2].map(|ch| lobes(&mut rng, jl, ch));
            let mut pixels: Vec<[Vec<sg::Lobe>; 3]> = (0..N_PIXELS)
                .map(|i| [0, 1, 2].map(|ch| lobes(&mut rng, j - i % 2, ch)))
                .collect();
            // A transport lobe opposite a light lobe of equal sharpness: |u| = 0,
            // the kernel's series branch.
            let mut opposite = light[0][0];
            opposite.axis = opposite.axis.map(|v| -v);
            pixels[5][0][0] = opposite;
            k.set_light(&ctx, &light).unwrap();
            let t = k.upload_transport(&ctx, "t", &pixels).unwrap();
            let y = Rows::new(&ctx, "y", N_PIXELS, 3, p).unwrap();
            ctx.run(|rec| k.record(rec, &t, &y)).unwrap();
            let (u, u_out) = units(p);
            let u32 = 2f64.powi(-24);
            // Each lobe pair in fp32 (all variants): exp(|u| − s) with |u| and
            // s up to 2·200 carries an absolute error of ~8·400 ulps in its
            // exponent, and the fp16 oct axis is decoded in fp32 (≈ 200·1e-7
            // relative on |u|); the lobe sums (JL, then J) accumulate in afp.
            let rel_terms = 8.0 * 400.0 * u32 + (jl + j + 2) as f64 * u;
            check(
                k.name(),
                &y.read(&ctx).unwrap(),
                &k.reference(&light, &pixels),
                rel_terms,
                u_out,
            );
        }
    }
    common::assert_clean(&ctx);
}

#[test]
fn sg_tpi_matches_cpu() {
    let ctx = common::ctx_quick_compile();
    for p in Precision::ALL {
        // 64 lobes: past llvmpipe's 65,535 loop iterations per invocation
        // had the light's lobes stayed a loop (the kernel writes them out).
        for (j, jl, n) in [(5, 3, 301), (16, 16, 301), (64, 64, 37)] {
            let k = SgTpi::new(&ctx, j, jl, p).unwrap();
            let mut rng = common::Rng::new(40 + j as u64);
            let light = [0, 1, 2].map(|ch| lobes(&mut rng, jl, ch));
            // Pixels with fewer lobes than the kernel's (padding is skipped).
            let vis: Vec<[Vec<sg::Lobe>; 3]> = (0..n)
                .map(|i| [0, 1, 2].map(|ch| lobes(&mut rng, j - i % 2, ch)))
                .collect();
            let mut brdf: Vec<[Vec<sg::Lobe>; 3]> = (0..n)
                .map(|i| [0, 1, 2].map(|ch| lobes(&mut rng, j - (i / 2) % 2, ch)))
                .collect();
            // A BRDF lobe that cancels a visibility lobe and a light lobe
            // (their λμ sum to 0): the kernel's series branch.
            let (lv, ll) = (vis[7][0][0], light[0][0]);
            let w: Vec<f64> = (0..3)
                .map(|d| -(lv.sharpness * lv.axis[d] + ll.sharpness * ll.axis[d]))
                .collect();
            let norm = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
            brdf[7][0][0] = sg::Lobe {
                axis: [w[0] / norm, w[1] / norm, w[2] / norm],
                sharpness: norm,
                amplitude: [0.7, 0.0, 0.0],
            };
            k.set_light(&ctx, &light).unwrap();
            let v = k.upload_lobes(&ctx, "v", &vis).unwrap();
            let b = k.upload_lobes(&ctx, "b", &brdf).unwrap();
            let y = Rows::new(&ctx, "y", n, 3, p).unwrap();
            ctx.run(|rec| k.record(rec, &v, &b, &y)).unwrap();
            let (_, u_out) = units(p);
            let u32 = 2f64.powi(-24);
            // fp32 in every variant: exp(|u| − S) with S up to 3·200 carries
            // an absolute error of ~8·600 ulps in its exponent (as sg_dpi's
            // 8·400); the sums over the light's lobes, then over the J² lobe
            // pairs, add a chain of JL + J² + 2 roundings.
            let rel_terms = 8.0 * 600.0 * u32 + (jl + j * j + 2) as f64 * u32;
            check(
                k.name(),
                &y.read(&ctx).unwrap(),
                &k.reference(&light, &vis, &brdf),
                rel_terms,
                u_out,
            );
            assert_eq!(k.take_saturated(&ctx).unwrap(), 0);
        }
    }
    common::assert_clean(&ctx);
}

/// Shapes whose loops would pass llvmpipe's 65,535 iterations per
/// invocation (which it ends silently: a wrong frame) are refused there, with
/// the limit named; the TPI kernels' own caps hold on every device.
#[test]
fn loop_heavy_shapes_are_refused_where_the_driver_would_cut_them() {
    let ctx = common::ctx_quick_compile();
    let p = Precision::F16Storage;
    assert!(ShTpi::new(&ctx, 15, p).is_ok());
    let big = ShTpi::new(&ctx, 21, p);
    if ctx.caps().loop_iteration_limit().is_some() {
        let e = big
            .err()
            .expect("degree 21 refused on llvmpipe")
            .to_string();
        assert!(e.contains("sh_tpi") && e.contains("65535"), "{e}");
    } else {
        assert!(big.is_ok());
    }
    assert!(HaarTpi::new(&ctx, 128, 2047, p).is_ok());
    let e = HaarTpi::new(&ctx, 128, 2048, p).err().unwrap().to_string();
    assert!(e.contains("at most 2047"), "{e}");
    assert!(SgTpi::new(&ctx, 128, 64, p).is_ok());
    for (j, jl) in [(129, 16), (16, 65), (16, 0)] {
        let e = SgTpi::new(&ctx, j, jl, p).err().unwrap().to_string();
        assert!(e.contains("sg_tpi"), "{e}");
    }
    common::assert_clean(&ctx);
}

#[test]
fn empty_batches_record_nothing() {
    let ctx = common::ctx_quick_compile();
    let p = Precision::F16Storage;
    let k = ShDpi::new(&ctx, 2, p).unwrap();
    k.set_light(&ctx, &[vec![1.0; 9], vec![0.0; 9], vec![0.5; 9]])
        .unwrap();
    let t = k.upload_transport(&ctx, "t", &[]).unwrap();
    let y = Rows::new(&ctx, "y", 1, 3, p).unwrap();
    let mut y0 = Rows::new(&ctx, "y", 1, 3, p).unwrap();
    y0.n = 0;
    let prof = ctx.run(|rec| k.record(rec, &t, &y0)).unwrap();
    assert!(prof.dispatches.is_empty());
    // Wrong widths are refused, naming the kernel.
    let bad = Rows::new(&ctx, "bad", 1, 8, p).unwrap();
    let e = ctx
        .run(|rec| k.record(rec, &bad, &y))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("sh_dpi"), "{e}");
    common::assert_clean(&ctx);
}

/// Pixels beyond the device limits are split into several dispatches, each
/// of them again split by workgroup count (vkCmdDispatchBase), and the result
/// is the same.
#[test]
fn baselines_split_beyond_limits() {
    use nbf::vk::{ContextOptions, LimitsOverride};
    let ctx = common::ctx_quick_compile_with(ContextOptions {
        limits_override: LimitsOverride {
            max_storage_buffer_range: Some(4096),
            // The 32x32 light's 1024 texels fit; 1003 pixels of 6 texels do not.
            max_texel_buffer_elements: Some(1200),
            max_uniform_buffer_range: None,
            max_workgroup_count: Some([1, 1, 1]),
        },
        ..Default::default()
    });
    let p = Precision::F16Storage;
    let (u, u_out) = units(p);
    let kern = HaarDpi::new(&ctx, 32, 13, p).unwrap();
    let mut rng = common::Rng::new(77);
    let light = [0, 1, 2].map(|_| sparse(&mut rng, 32, 20));
    let pixels: Vec<[haar::Sparse; 3]> = (0..N_PIXELS)
        .map(|_| [0, 1, 2].map(|_| sparse(&mut rng, 32, 13)))
        .collect();
    kern.set_light(&ctx, &light).unwrap();
    let t = kern.upload_transport(&ctx, "t", &pixels).unwrap();
    let y = Rows::new(&ctx, "y", N_PIXELS, 3, p).unwrap();
    let prof = ctx.run(|rec| kern.record(rec, &t, &y)).unwrap();
    assert!(
        prof.dispatches.len() > 5,
        "{} dispatches",
        prof.dispatches.len()
    );
    check(
        kern.name(),
        &y.read(&ctx).unwrap(),
        &kern.reference(&light, &pixels),
        15.0 * u,
        u_out,
    );

    let k = ShDpi::new(&ctx, 7, p).unwrap();
    let light = sh_coeffs(&mut rng, 64);
    let pixels: Vec<_> = (0..N_PIXELS).map(|_| sh_coeffs(&mut rng, 64)).collect();
    k.set_light(&ctx, &light).unwrap();
    let t = k.upload_transport(&ctx, "t", &pixels).unwrap();
    let y = Rows::new(&ctx, "y", N_PIXELS, 3, p).unwrap();
    ctx.run(|rec| k.record(rec, &t, &y)).unwrap();
    check(
        k.name(),
        &y.read(&ctx).unwrap(),
        &k.reference(&light, &pixels),
        20.0 * u,
        u_out,
    );

    // Two per-pixel inputs split together (a 16x16 light: 256 + 85 texels).
    let kern = HaarTpi::new(&ctx, 16, 13, p).unwrap();
    let light = [0, 1, 2].map(|_| sparse_coarse(&mut rng, 16, 20));
    let vis: Vec<[haar::Sparse; 3]> = (0..N_PIXELS)
        .map(|_| [0, 1, 2].map(|_| sparse_coarse(&mut rng, 16, 13)))
        .collect();
    let brdf: Vec<[haar::Sparse; 3]> = (0..N_PIXELS)
        .map(|_| [0, 1, 2].map(|_| sparse_coarse(&mut rng, 16, 13)))
        .collect();
    kern.set_light(&ctx, &light).unwrap();
    let v = kern.upload(&ctx, "v", &vis).unwrap();
    let b = kern.upload(&ctx, "b", &brdf).unwrap();
    let y = Rows::new(&ctx, "y", N_PIXELS, 3, p).unwrap();
    let prof = ctx.run(|rec| kern.record(rec, &v, &b, &y)).unwrap();
    assert!(prof.dispatches.len() > 5);
    check(
        kern.name(),
        &y.read(&ctx).unwrap(),
        &kern.reference(&light, &vis, &brdf).unwrap(),
        (5 * 14 + 12 + 4) as f64 * 2f64.powi(-24),
        u_out,
    );
    common::assert_clean(&ctx);
}
