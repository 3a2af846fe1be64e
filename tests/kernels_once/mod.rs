//! Every kernel family once on a tiny view (shared by tests/hygiene.rs and
//! tests/leaks.rs).
#![allow(dead_code)]

use nbf::kernels::conv::{ConvInput, ConvOutput};
use nbf::kernels::encoder::{Decoder, Encoder};
use nbf::kernels::{Precision, Rows};
use nbf::nn::models::Models;
use nbf::precompute::{App, PrecomputeOptions, precompute};
use nbf::render::methods::{
    Budgets, LightCoefficients, SgFit, ViewRequest, sg_frame, sh_frame, trace_view_coefficients,
    wavelet_frame,
};
use nbf::render::shading::NeuralShading;
use nbf::scene::Scene;
use nbf::sphere::builtin_sky;
use nbf::sphere::octahedral::SphericalMap;
use nbf::vk::Context;

/// Every kernel family once on a tiny view: BVH trace + G-buffer,
/// transport/visibility/BRDF maps, the encoder (conv), the decoder
/// (transposed conv), the fused DPI and TPI MLPs with the dense light term,
/// the rotation net, and the SH (DPI, TPI), Haar and SG baselines. Returns
/// the frames (neural DPI rotated, neural TPI, SH DPI).
pub fn every_kernel(
    ctx: &Context,
    m: &Models,
    light: &SphericalMap,
    p: Precision,
) -> Vec<Vec<[f32; 3]>> {
    let scene = Scene::open("builtin:glossy").unwrap();
    let enc = Encoder::new(ctx, &m.spec.encoder, m.pixel_encoder(), p).unwrap();
    let mut frames = Vec::new();
    for target in [App::Dpi, App::Tpi] {
        let o = PrecomputeOptions {
            width: 4,
            height: 3,
            target,
            batch: 4,
        };
        let (lat, _) = precompute(ctx, &scene, &enc, &o, |_, _, _| {}).unwrap();
        let mut r = NeuralShading::new(ctx, m, &lat, p).unwrap();
        r.set_light(ctx, light).unwrap();
        let r6 =
            nbf::sphere::rotation::to_r6(&nbf::sphere::rotation::axis_angle([0.0, 0.0, 1.0], 0.5));
        frames.push(r.frame(ctx, Some(r6)).unwrap().0);
    }
    let dec = Decoder::new(ctx, &m.spec.decoder, &m.decoder, p).unwrap();
    let scratch = dec.scratch(ctx, 1).unwrap();
    let z = Rows::upload(ctx, "z", &vec![0.1; m.spec.latent], 1, m.spec.latent, p).unwrap();
    let n = m.spec.encoder.map_size;
    let out = Rows::new(ctx, "decoded", n * n, 3, p).unwrap();
    ctx.run(|rec| {
        dec.record_io(
            rec,
            ConvInput::Latent(&z),
            &scratch,
            ConvOutput::Maps(&out),
            &mut Vec::new(),
        )
    })
    .unwrap();
    let b = Budgets {
        sh_degrees: vec![3],
        haar_details: vec![8],
        sg_lobes: vec![2],
    };
    let fit = SgFit {
        pixel_n: 8,
        pixel_steps: 10,
        light_n: 16,
        light_steps: 10,
    };
    let small = builtin_sky(32);
    let lc = LightCoefficients::new(&small, &b, fit);
    for app in [App::Dpi, App::Tpi] {
        let req = ViewRequest {
            scene: &scene,
            size: (3, 3),
            app,
            lights: &[&small],
            budgets: &b,
            fit,
        };
        let v = trace_view_coefficients(ctx, &req, 4).unwrap();
        let f = sh_frame(ctx, &v, lc.sh.as_ref().unwrap(), lc.scale, 3, p).unwrap();
        if app == App::Dpi {
            frames.push(f.rgb);
            wavelet_frame(ctx, &v, lc.haar.as_ref().unwrap(), lc.scale, 8, p).unwrap();
            sg_frame(ctx, &v, &lc.sg[0], lc.scale, 0, p).unwrap();
        }
    }
    frames
}
