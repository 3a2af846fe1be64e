//! Numerical stress (`nbf stress` prints the same figures): every
//! method across twelve decades of light scale and on lights whose texels
//! span 1e-8 … 1e6, in fp16 storage and fp32; special transport maps; and
//! long chains of small latent rotations.
#[path = "../../tests/common/mod.rs"]
mod common;

use nbf::kernels::Precision;
use nbf::nn::models::Models;
use nbf::precompute::{App, PrecomputeOptions, precompute};
use nbf::render::methods::{Budgets, SgFit, ViewRequest, trace_view_coefficients};
use nbf::scene::Scene;
use nbf::sphere::builtin_sky;
use nbf::sphere::octahedral::SphericalMap;
use nbf_cli::lab::stress::{self, Nets, StressLight};

/// The shipped networks on `ctx` with the device's MLP kernel shape.
fn nets<'a>(ctx: &'a nbf::Context, models: &'a Models) -> Nets<'a> {
    Nets {
        ctx,
        models,
        mlp_variant: nbf::kernels::MlpVariant::for_device(ctx.caps()),
    }
}

fn scaled(m: &SphericalMap, s: f32) -> SphericalMap {
    SphericalMap {
        n: m.n,
        rgb: m.rgb.iter().map(|v| v.map(|x| x * s)).collect(),
    }
}

#[test]
fn every_method_is_scale_invariant_and_finite_across_the_dynamic_range() {
    let ctx = common::ctx();
    let m = Models::shipped().unwrap();
    let n = m.spec.encoder.map_size;
    let light = builtin_sky(n);
    let ext = stress::extreme_light(&light, 1e-8, 1e6);
    let scene = Scene::open("builtin:sphere").unwrap();
    let v = trace_view_coefficients(
        &ctx,
        &ViewRequest {
            scene: &scene,
            size: (9, 8),
            app: App::Dpi,
            lights: &[&light, &ext],
            budgets: &Budgets::equal_storage(),
            fit: SgFit::default(),
        },
        16,
    )
    .unwrap();
    let mut lights: Vec<StressLight> = [1e-6f32, 1.0, 1e6]
        .iter()
        .map(|&s| StressLight {
            label: format!("x{s:e}"),
            map: scaled(&light, s),
            gt: 0,
            gt_scale: s as f64,
        })
        .collect();
    lights.push(StressLight {
        label: "1e-8..1e6".into(),
        map: ext.clone(),
        gt: 1,
        gt_scale: 1.0,
    });
    for p in [Precision::F16Storage, Precision::F32] {
        if Precision::select(ctx.caps(), Some(p)).is_err() {
            continue;
        }
        let enc = nbf::kernels::encoder::Encoder::new(&ctx, &m.spec.encoder, m.pixel_encoder(), p)
            .unwrap();
        let o = PrecomputeOptions {
            width: 9,
            height: 8,
            target: App::Dpi,
            batch: 16,
        };
        let (lat, _) = precompute(&ctx, &scene, &enc, &o, |_, _, _| {}).unwrap();
        let rows = stress::lights(nets(&ctx, &m), &lat, &v, &lights, p).unwrap();
        for r in &rows {
            println!(
                "{p:?} {} {}: rel L1 {:.4}, saturated {}",
                r.light, r.method, r.rel_l1, r.saturated
            );
            // fp16 paths clamp and count; nothing non-finite reaches a frame.
            assert_eq!(r.non_finite, 0, "{p:?} {} {}", r.light, r.method);
            // Every method works on the light normalised to mean 1, so no
            // light scale reaches the fp16 range.
            assert_eq!(r.saturated, 0, "{p:?} {} {}", r.light, r.method);
            assert!(r.rel_l1.is_finite());
        }
        let err = |light: &str, method: &str| {
            rows.iter()
                .find(|r| r.light == light && r.method == method)
                .unwrap()
                .rel_l1
        };
        for method in ["neural", "sh", "wavelet", "sg"] {
            let base = err("x1e0", method);
            for l in ["x1e-6", "x1e6"] {
                // Linear in the light: the error does not depend on its scale.
                // The scaled maps differ from the base by fp32 rounding of
                // the texels only (1e-7 relative); SG's nonlinear fit
                // (Adam from a greedy start) turns that into another local
                // optimum (measured up to 18 %), the linear methods do not.
                let tol = if method == "sg" { 0.3 } else { 1e-3 };
                assert!(
                    (err(l, method) - base).abs() <= tol * base.max(1e-3) + 1e-5,
                    "{p:?} {method} {l}: {} vs {base}",
                    err(l, method)
                );
            }
        }
        // The extreme light: SH degree 7 still tracks it (measured 0.07 on
        // the teapot; a one-texel sun is in every basis' band limit once
        // it shades diffuse transport).
        assert!(err("1e-8..1e6", "sh") < 0.3, "{}", err("1e-8..1e6", "sh"));
    }
    common::assert_clean(&ctx);
}

#[test]
fn special_transport_maps() {
    let ctx = common::ctx();
    let m = Models::shipped().unwrap();
    let light = builtin_sky(m.spec.encoder.map_size);
    let rows = stress::special(
        nets(&ctx, &m),
        &light,
        Precision::select(ctx.caps(), None).unwrap(),
    )
    .unwrap();
    let lum = |c: [f64; 3]| 0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2];
    let open = rows.iter().find(|r| r.name == "fully open").unwrap();
    let open_lum = lum(open.gt);
    assert!(open_lum > 0.1);
    for r in &rows {
        for (method, c) in &r.methods {
            println!("{} {method}: {:.4} (GT {:.4})", r.name, lum(*c), lum(r.gt));
            assert!(c.iter().all(|x| x.is_finite()), "{} {method}", r.name);
        }
        let get = |m: &str| lum(r.methods.iter().find(|x| x.0 == m).unwrap().1);
        if r.name == "fully occluded" {
            assert_eq!(lum(r.gt), 0.0);
            // The linear bases give exactly 0 for a zero map.
            for m in ["sh", "wavelet", "sg"] {
                assert!(get(m).abs() < 1e-9, "{m}: {}", get(m));
            }
            // The network has biases: it gives a small constant (measured
            // 1.7 % of the open hemisphere's value).
            assert!(get("neural").abs() < 0.05 * open_lum, "{}", get("neural"));
        }
        if r.name == "fully open" {
            // Smooth: SH degree 7 is within 2 % (measured 0.9 %).
            assert!((get("sh") - open_lum).abs() < 0.02 * open_lum);
        }
    }
    common::assert_clean(&ctx);
}

#[test]
fn rotation_chains_drift_boundedly() {
    let ctx = common::ctx();
    let m = Models::shipped().unwrap();
    let light = builtin_sky(m.spec.encoder.map_size);
    let d = stress::rotation_drift(nets(&ctx, &m), &light, 3.6, &[1, 10, 100]).unwrap();
    for r in &d {
        println!("{r:?}");
        assert!(r.neural_chain.is_finite() && r.neural_once.is_finite());
        // SH rotations are exact: 100 of them only add rounding (measured 3e-6).
        assert!(r.sh_chain < 1e-4, "{}", r.sh_chain);
    }
    let (one, ten, hundred) = (&d[0], &d[1], &d[2]);
    // One rotation by the net is as good at any angle (measured 0.34–0.35 of
    // the latent's L1), which is what the renderer uses: it always rotates
    // the unrotated light's latent by the whole rotation. Ten chained ones
    // grow the error but stay bounded (measured 0.74). Chaining further is
    // not stable with the shipped rotation net: 100 steps measured 1.9e3
    // (docs/training.md), so only the first ten are held to a bound here.
    for r in &d {
        assert!(r.neural_once < 0.6, "{} steps: {}", r.steps, r.neural_once);
    }
    assert!(ten.neural_chain < 3.0, "{}", ten.neural_chain);
    assert!(ten.neural_chain >= one.neural_chain * 0.9);
    assert!(hundred.neural_chain >= ten.neural_chain * 0.9);
    // Resampling the map for every step blurs it: the wavelets' drift grows
    // with the chain (measured 0.60 at 10, 0.96 at 100).
    assert!(d[2].wavelet_chain > d[1].wavelet_chain && d[1].wavelet_chain > one.wavelet_chain);
    common::assert_clean(&ctx);
}

/// Uniform lights of any colour — the primaries, two mixtures, white and
/// seeded saturated colours — keep their colour through the shipped
/// networks: every channel lit by at least a tenth of the brightest within
/// 5 % of the ground truth's frame mean, and a channel the light lacks
/// exactly zero. Under the per-channel light rule the networks see every
/// such light as white, and a zero channel is scaled back by exactly 0; the
/// 5 % is the white light's own error (measured 2.9 % on the teapot at
/// 48x48) with room for fp16 storage and lavapipe's rounding.
#[test]
fn uniform_lights_keep_their_colour() {
    let ctx = common::ctx();
    let m = Models::shipped().unwrap();
    assert_eq!(m.light_norm, nbf::nn::LightNorm::PerChannel);
    let n = m.spec.encoder.map_size;
    let scene = Scene::open("builtin:teapot").unwrap();
    let white = SphericalMap::from_fn(n, 1, |_| [1.0; 3]);
    let (w, h) = (13, 11);
    let v = trace_view_coefficients(
        &ctx,
        &ViewRequest {
            scene: &scene,
            size: (w, h),
            app: App::Dpi,
            lights: &[&white],
            budgets: &Budgets::equal_storage(),
            fit: SgFit::default(),
        },
        16,
    )
    .unwrap();
    let p = Precision::select(ctx.caps(), None).unwrap();
    let enc =
        nbf::kernels::encoder::Encoder::new(&ctx, &m.spec.encoder, m.pixel_encoder(), p).unwrap();
    let o = PrecomputeOptions {
        width: w,
        height: h,
        target: App::Dpi,
        batch: 16,
    };
    let (lat, _) = precompute(&ctx, &scene, &enc, &o, |_, _, _| {}).unwrap();
    let rows =
        stress::colours(nets(&ctx, &m), &lat, &v, 0, &stress::check_colours(6, 1), p).unwrap();
    for r in &rows {
        println!(
            "light {:?}: neural {:?} GT {:?} (lit {:.4}, dark {:.4})",
            r.colour,
            r.neural,
            r.gt,
            r.worst_lit_error(),
            r.dark_leak()
        );
        assert!(r.worst_lit_error() <= 0.05, "{:?}", r.colour);
        for c in 0..3 {
            if r.colour[c] == 0.0 {
                assert_eq!(r.neural[c], 0.0, "{:?} channel {c}", r.colour);
            }
        }
        assert!(r.dark_leak() <= 0.01, "{:?}: {}", r.colour, r.dark_leak());
    }
    common::assert_clean(&ctx);
}
