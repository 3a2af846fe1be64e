//! The DPI renderer (`render::shading`): a neural frame equals the scalar chain
//! (reference encoder on the normalised light, reference rotation net,
//! reference DPI net on the precomputed latents, scaled back); the ground
//! truth equals the quadrature of CPU-traced transport maps; bad lights are
//! refused; frames are written whole or not at all.
mod common;

use nbf::kernels::Precision;
use nbf::kernels::encoder::Encoder;
use nbf::nn::models::Models;
use nbf::nn::reference;
use nbf::render::shading::{NeuralShading, builtin_sky, check_light, ground_truth};
use nbf::scene::Scene;
use nbf::scene::precompute::{PrecomputeOptions, Target, precompute};
use nbf::sphere::octahedral::SphericalMap;

#[test]
fn neural_frame_matches_the_scalar_chain() {
    let ctx = common::ctx();
    let m = Models::shipped().unwrap();
    let spec = &m.spec;
    let scene = Scene::open("builtin:sphere").unwrap();
    let light = builtin_sky(spec.encoder.map_size);
    let scale = light
        .rgb
        .iter()
        .map(|v| (v[0] + v[1] + v[2]) as f64 / 3.0)
        .sum::<f64>()
        / light.rgb.len() as f64;
    let flat: Vec<f32> = light
        .rgb
        .iter()
        .flat_map(|v| v.map(|x| x * (1.0 / scale) as f32))
        .collect();
    // The light path runs in fp32 in every precision.
    let z_l = reference::encoder(&spec.encoder, &m.encoder, &flat, |v| v);
    let rot = nbf::sphere::rotation::axis_angle([0.3, -0.2, 0.9], 0.7);
    let r6 = nbf::sphere::rotation::to_r6(&rot);
    let mut x = z_l.clone();
    x.extend_from_slice(&r6);
    let z_r = reference::mlp(&spec.rotation, &m.rotation, &x, 1, |v| v);
    for p in [Precision::F32, Precision::F16Storage] {
        if Precision::select(ctx.caps(), Some(p)).is_err() {
            continue;
        }
        let enc = Encoder::new(&ctx, &spec.encoder, &m.encoder, p).unwrap();
        // An odd view: 9x7 pixels, batches of 5.
        let o = PrecomputeOptions {
            width: 9,
            height: 7,
            target: Target::Dpi,
            batch: 5,
            quiet: true,
        };
        let (lat, _) = precompute(&ctx, &scene, &enc, &o, |_, _, _| {}).unwrap();
        assert!(
            lat.index.len() > 10,
            "the sphere scene fills part of the view"
        );
        let mut r = NeuralShading::new(&ctx, &m, &lat, p).unwrap();
        r.set_light(&ctx, &light).unwrap();
        for (zl, r6) in [(&z_l, None), (&z_r, Some(r6))] {
            let (got, t) = r.frame(&ctx, r6).unwrap();
            assert_eq!(
                r6.is_some(),
                t.rotation > 0.0,
                "the rotation net runs only when rotated"
            );
            let mut worst = 0f64;
            for (i, g) in got.iter().enumerate() {
                let mut x = zl.clone();
                x.extend(lat.get(i, 0).iter().map(|v| v.to_f32()));
                let want = reference::mlp(&spec.dpi, &m.dpi, &x, 1, |v| p.round(v));
                for c in 0..3 {
                    let w = want[c] as f64 * scale;
                    // fp32: only the summation order differs (measured 1e-6
                    // relative); fp16 storage: the kernel also rounds the split's
                    // c = W_L z_L + b to fp16 where the reference rounds only the
                    // activations: four half-ulps (2^-12 ≈ 2.4e-4 each) through the
                    // layers (measured 4.6e-4).
                    let tol = match p {
                        Precision::F32 => 1e-5,
                        _ => 2e-3,
                    } * w.abs().max(0.05 * scale);
                    let e = (g[c] as f64 - w).abs();
                    worst = worst.max(e / tol);
                    assert!(e <= tol, "{p:?} pixel {i} channel {c}: {} vs {w}", g[c]);
                }
            }
            println!(
                "{p:?} rotated={}: worst error {worst:.3} of the tolerance",
                r6.is_some()
            );
        }
        // The same rotation again: the rotation net is skipped.
        let (_, t) = r.frame(&ctx, Some(r6)).unwrap();
        assert_eq!(t.rotation, 0.0);
    }
    common::assert_clean(&ctx);
}

#[test]
fn ground_truth_is_the_quadrature_of_the_transport_maps() {
    use nbf::kernels::bvh::BvhTracer;
    use nbf::kernels::transport::{MapKind, reference_map};
    use nbf::scene::bvh::SceneBvh;
    use nbf::scene::gbuffer::GBuffer;
    let ctx = common::ctx();
    let scene = Scene::open("builtin:sphere").unwrap();
    let n = 32;
    let light = builtin_sky(n);
    let (index, vals) =
        ground_truth(&ctx, &scene, 7, 5, Target::Dpi, &[&light, &light], 3).unwrap();
    let bvh = SceneBvh::build(&scene.mesh);
    let tracer = BvhTracer::from_bvh(&ctx, &bvh).unwrap();
    let g = GBuffer::trace(&ctx, &tracer, &bvh, &scene, 7, 5).unwrap();
    assert_eq!(index, g.index);
    assert_eq!(vals.len(), 2);
    for (i, px) in g.pixels.iter().enumerate() {
        let t = reference_map(&bvh, px, MapKind::Transport, n);
        let want = nbf::sphere::octahedral::dpi(&light, &t);
        for c in 0..3 {
            // The device maps equal the CPU's texel for texel on these scenes
            // (tests/transport.rs); what remains is fp32 vs fp64 summation.
            let tol = 1e-4 * want[c].abs() + 1e-6;
            assert!(
                (vals[0][i][c] as f64 - want[c]).abs() <= tol,
                "pixel {i} channel {c}: {} vs {}",
                vals[0][i][c],
                want[c]
            );
            assert_eq!(vals[0][i][c], vals[1][i][c]);
        }
    }
    common::assert_clean(&ctx);
}

#[test]
fn bad_lights_are_refused_with_the_texel() {
    let mut m = builtin_sky(16);
    assert!(check_light(&m, 16, "l").is_ok());
    let e = check_light(&m, 128, "l").unwrap_err().to_string();
    assert!(e.contains("16x16") && e.contains("128x128"), "{e}");
    m.rgb[37][1] = f32::NAN;
    let e = check_light(&m, 16, "l").unwrap_err().to_string();
    assert!(e.contains("texel 37") && e.contains("NaN"), "{e}");
    m.rgb[37][1] = -1.0;
    let e = check_light(&m, 16, "l").unwrap_err().to_string();
    assert!(e.contains("texel 37") && e.contains("negative"), "{e}");
    let e = check_light(&SphericalMap::zeros(16), 16, "l")
        .unwrap_err()
        .to_string();
    assert!(e.contains("black"), "{e}");
}

#[test]
fn frames_are_written_whole_or_not_at_all() {
    use nbf::metrics::Image;
    use nbf::render::output::{write_exr, write_png};
    let dir = tempfile::tempdir().unwrap();
    let mut img = Image::new(5, 3);
    for (i, v) in img.rgb.iter_mut().enumerate() {
        *v = [i as f32 * 0.25, 1e-3, 1e4];
    }
    let exr = dir.path().join("a.exr");
    write_exr(&exr, &img).unwrap();
    let back = exr::prelude::read_first_rgba_layer_from_file(
        &exr,
        |r, _| vec![[0f32; 3]; r.width() * r.height()],
        |px: &mut Vec<[f32; 3]>, p, (r, g, b, _a): (f32, f32, f32, f32)| {
            px[p.y() * 5 + p.x()] = [r, g, b]
        },
    )
    .unwrap();
    assert_eq!(
        back.layer_data.channel_data.pixels, img.rgb,
        "EXR is lossless fp32"
    );
    let png = dir.path().join("a.png");
    write_png(&png, &img, 1.0).unwrap();
    assert_eq!(image::open(&png).unwrap().to_rgb8().dimensions(), (5, 3));
    // A folder that does not exist: an error naming the file, nothing left behind.
    let bad = dir.path().join("missing").join("b.exr");
    let e = write_exr(&bad, &img).unwrap_err().to_string();
    assert!(e.contains("b.exr"), "{e}");
    let left: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(left.len(), 2, "only the two frames: {left:?}");
}
