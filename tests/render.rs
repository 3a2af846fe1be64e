//! The DPI renderer (`render::shading`): a neural frame equals the scalar chain
//! (reference encoder on the normalised light, reference rotation net,
//! light features, reference DPI net on the precomputed latents, scaled
//! back); the ground truth equals the quadrature of CPU-traced transport
//! maps; bad lights are refused; frames are written whole or not at all.
mod common;

use nbf::kernels::Precision;
use nbf::kernels::encoder::Encoder;
use nbf::kernels::reference;
use nbf::nn::light_features::LightFeatures;
use nbf::nn::models::Models;
use nbf::precompute::{App, PrecomputeOptions, precompute};
use nbf::render::shading::{NeuralShading, check_light, ground_truth};
use nbf::scene::Scene;
use nbf::sphere::builtin_sky;
use nbf::sphere::octahedral::SphericalMap;

/// The light as the renderer normalises it under the weights' rule, written
/// out independently of `LightNorm`: the factor divided out of each channel
/// (mean: one mean over texels and channels; per-channel: each channel's own
/// mean, every channel of these test lights lit) and the map divided by it,
/// as the encoder's input rows.
fn normalised(light: &SphericalMap, norm: nbf::nn::LightNorm) -> ([f64; 3], Vec<f32>) {
    let texels = light.rgb.len() as f64;
    let channel_mean = |c: usize| light.rgb.iter().map(|v| v[c] as f64).sum::<f64>() / texels;
    let means = [channel_mean(0), channel_mean(1), channel_mean(2)];
    let scale = match norm {
        nbf::nn::LightNorm::Mean => [(means[0] + means[1] + means[2]) / 3.0; 3],
        nbf::nn::LightNorm::PerChannel => means,
    };
    let flat = light
        .rgb
        .iter()
        .flat_map(|v| [0, 1, 2].map(|c| v[c] * (1.0 / scale[c]) as f32))
        .collect();
    (scale, flat)
}

#[test]
fn neural_frame_matches_the_scalar_chain() {
    let ctx = common::ctx();
    let m = Models::shipped().unwrap();
    let spec = &m.spec;
    let scene = Scene::open("builtin:sphere").unwrap();
    let light = builtin_sky(spec.encoder.map_size);
    let (scale, flat) = normalised(&light, m.light_norm);
    // The light path runs in fp32 in every precision.
    let z_l = reference::encoder(&spec.encoder, &m.encoder, &flat, |v| v);
    let rot = nbf::sphere::rotation::axis_angle([0.3, -0.2, 0.9], 0.7);
    let r6 = nbf::sphere::rotation::to_r6(&rot);
    let mut x = z_l.clone();
    x.extend_from_slice(&r6);
    let mut z_r = reference::mlp(&spec.rotation, &m.rotation, &x, 1, |v| v);
    // The head's light rows: the latent, then its light features (SH of the
    // normalised light; rotated exactly for the rotated light).
    let features = LightFeatures::new(&spec.dpi, spec.encoder.map_size);
    let f = features
        .of(&[SphericalMap::from_rows(spec.encoder.map_size, &flat).remove(0)])
        .remove(0);
    let mut z_l = z_l;
    z_l.extend_from_slice(&f);
    z_r.extend(features.rotate(&f, &rot));
    assert_eq!(z_l.len(), spec.dpi.inputs[0]);
    for p in [Precision::F32, Precision::F16Storage] {
        if Precision::select(ctx.caps(), Some(p)).is_err() {
            continue;
        }
        let enc = Encoder::new(&ctx, &spec.encoder, m.pixel_encoder(), p).unwrap();
        // An odd view: 9x7 pixels, batches of 5.
        let o = PrecomputeOptions {
            width: 9,
            height: 7,
            target: App::Dpi,
            batch: 5,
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
                    let w = want[c] as f64 * scale[c];
                    // fp32: only the summation order differs (measured 1e-6
                    // relative); fp16 storage: the kernel also rounds the split's
                    // c = W_L z_L + b to fp16 where the reference rounds only the
                    // activations: four half-ulps (2^-12 ≈ 2.4e-4 each) through the
                    // layers (measured 4.6e-4).
                    let tol = match p {
                        Precision::F32 => 1e-5,
                        _ => 2e-3,
                    } * w.abs().max(0.05 * scale[c]);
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
fn the_light_path_records_what_each_rotation_still_needs() {
    use nbf::kernels::MlpVariant;
    use nbf::render::light_path::{LightPath, LightRecorded};
    let ctx = common::ctx();
    let m = Models::shipped().unwrap();
    let spec = &m.spec;
    let light = builtin_sky(spec.encoder.map_size);
    let (_, flat) = normalised(&light, m.light_norm);
    let z_l = reference::encoder(&spec.encoder, &m.encoder, &flat, |v| v);
    let turn = |deg: f32| {
        nbf::sphere::rotation::to_r6(&nbf::sphere::rotation::axis_angle(
            [0.0, 0.0, 1.0],
            deg.to_radians(),
        ))
    };
    let (a, b) = (Some(turn(30.0)), Some(turn(75.0)));
    let variant = MlpVariant::for_device(ctx.caps());
    let mut path = LightPath::new(&ctx, &m, &spec.dpi, variant).unwrap();
    path.upload(&ctx, &light).unwrap();
    assert!(
        path.check_recorded().is_err(),
        "an uploaded light is not encoded yet"
    );
    let rec = |encoded, rotated, row_changed| LightRecorded {
        encoded,
        rotated,
        row_changed,
    };
    // Each request, what it must record, and whether the live row changes.
    let steps = [
        (None, rec(true, false, true)),
        (None, rec(false, false, false)),
        (a, rec(false, true, true)),
        (a, rec(false, false, false)),
        (None, rec(false, false, true)),
        (a, rec(false, false, true)),
        (b, rec(false, true, true)),
    ];
    for (k, (r6, want)) in steps.into_iter().enumerate() {
        let before = path.generation();
        let mut got = LightRecorded::default();
        ctx.run(|r| {
            got = path.record(r, r6)?;
            Ok(())
        })
        .unwrap();
        assert_eq!(got, want, "step {k}");
        assert_eq!(path.generation() != before, want.row_changed, "step {k}");
    }
    path.check_recorded().unwrap();
    // The live row is the one last asked for: unrotated, the encoder's
    // latent (fp32 path: the summation order only, 1e-5 relative).
    ctx.run(|r| path.record(r, None).map(|_| ())).unwrap();
    let row = path.row().read(&ctx).unwrap();
    for (i, (g, w)) in row.iter().zip(&z_l).enumerate() {
        assert!(
            (g - w).abs() <= 1e-5 * w.abs().max(1.0),
            "latent {i}: {g} vs {w}"
        );
    }
    // A new light asks for its encoding again, and a rotation after it for
    // the rotation net, in one record.
    path.upload(&ctx, &light).unwrap();
    let mut got = LightRecorded::default();
    ctx.run(|r| {
        got = path.record(r, b)?;
        Ok(())
    })
    .unwrap();
    assert_eq!(got, rec(true, true, true));
    common::assert_clean(&ctx);
}

#[test]
fn ground_truth_is_the_quadrature_of_the_transport_maps() {
    use nbf::kernels::bvh::BvhTracer;
    use nbf::kernels::transport::{MapKind, reference_map};
    use nbf::precompute::gbuffer::GBuffer;
    use nbf::scene::bvh::SceneBvh;
    let ctx = common::ctx();
    let scene = Scene::open("builtin:sphere").unwrap();
    let n = 32;
    let light = builtin_sky(n);
    let (index, vals) = ground_truth(&ctx, &scene, 7, 5, App::Dpi, &[&light, &light], 3).unwrap();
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

#[test]
fn tpi_frame_matches_the_scalar_chain_and_its_ground_truth() {
    // The glossy application: visibility and BRDF latents per pixel into the
    // TPI net, the light folded into its first layer.
    let ctx = common::ctx();
    let m = Models::shipped().unwrap();
    let spec = &m.spec;
    let scene = Scene::open("builtin:glossy").unwrap();
    assert_eq!(scene.app(), App::Tpi, "a copper teapot is not diffuse");
    assert_eq!(Scene::open("builtin:teapot").unwrap().app(), App::Dpi);
    let light = builtin_sky(spec.encoder.map_size);
    let (scale, flat) = normalised(&light, m.light_norm);
    let mut z_l = reference::encoder(&spec.encoder, &m.encoder, &flat, |v| v);
    let features = LightFeatures::new(&spec.tpi, spec.encoder.map_size);
    z_l.extend(
        features
            .of(&[SphericalMap::from_rows(spec.encoder.map_size, &flat).remove(0)])
            .remove(0),
    );
    assert_eq!(z_l.len(), spec.tpi.inputs[0]);
    let p = Precision::F32;
    let enc = Encoder::new(&ctx, &spec.encoder, m.pixel_encoder(), p).unwrap();
    let o = PrecomputeOptions {
        width: 7,
        height: 6,
        target: App::Tpi,
        batch: 4,
    };
    let (lat, _) = precompute(&ctx, &scene, &enc, &o, |_, _, _| {}).unwrap();
    assert!(lat.index.len() > 8);
    let mut r = NeuralShading::new(&ctx, &m, &lat, p).unwrap();
    assert_eq!(r.target(), App::Tpi);
    r.set_light(&ctx, &light).unwrap();
    let (got, _) = r.frame(&ctx, None).unwrap();
    for (i, g) in got.iter().enumerate() {
        let mut x = z_l.clone();
        for k in 0..2 {
            x.extend(lat.get(i, k).iter().map(|v| v.to_f32()));
        }
        let want = reference::mlp(&spec.tpi, &m.tpi, &x, 1, |v| v);
        for c in 0..3 {
            let w = want[c] as f64 * scale[c];
            // fp32 throughout: only the summation order differs (as DPI).
            let tol = 1e-5 * w.abs().max(0.05 * scale[c]);
            assert!(
                (g[c] as f64 - w).abs() <= tol,
                "pixel {i} channel {c}: {} vs {w}",
                g[c]
            );
        }
    }
    // The target of the latents picks the net.
    let o_dpi = PrecomputeOptions {
        target: App::Dpi,
        ..o.clone()
    };
    let (lat_dpi, _) = precompute(&ctx, &scene, &enc, &o_dpi, |_, _, _| {}).unwrap();
    let d = NeuralShading::new(&ctx, &m, &lat_dpi, p).unwrap();
    assert_eq!(d.target(), App::Dpi);
    // TPI ground truth = ∫ L·V·B of CPU-traced visibility and BRDF maps.
    use nbf::kernels::bvh::BvhTracer;
    use nbf::kernels::transport::{MapKind, reference_map};
    use nbf::precompute::gbuffer::GBuffer;
    use nbf::scene::bvh::SceneBvh;
    let n = 32;
    let small = builtin_sky(n);
    let (index, vals) = ground_truth(&ctx, &scene, 7, 6, App::Tpi, &[&small], 3).unwrap();
    let bvh = SceneBvh::build(&scene.mesh);
    let tracer = BvhTracer::from_bvh(&ctx, &bvh).unwrap();
    let g = GBuffer::trace(&ctx, &tracer, &bvh, &scene, 7, 6).unwrap();
    assert_eq!(index, g.index);
    for (i, px) in g.pixels.iter().enumerate() {
        let v = reference_map(&bvh, px, MapKind::Visibility, n);
        let b = reference_map(&bvh, px, MapKind::Brdf, n);
        let want = nbf::sphere::octahedral::tpi(&small, &v, &b);
        for c in 0..3 {
            // Device maps equal the CPU's up to fp32 BRDF arithmetic
            // (tests/transport.rs); fp32 vs fp64 sums.
            let tol = 1e-3 * want[c].abs() + 1e-6;
            assert!(
                (vals[0][i][c] as f64 - want[c]).abs() <= tol,
                "pixel {i} channel {c}: {} vs {}",
                vals[0][i][c],
                want[c]
            );
        }
    }
    common::assert_clean(&ctx);
}

#[test]
fn classical_frames_equal_their_scalar_bases() {
    // Every basis of render::methods, both applications, against the CPU
    // products of nbf::basis on the same coefficients; a budget below the
    // largest is the prefix the tracing pass promises.
    use nbf::basis::{haar, sg, sh};
    use nbf::render::methods::{
        Budgets, LightCoefficients, SgFit, ViewRequest, sg_frame, sh_frame,
        trace_view_coefficients, wavelet_frame,
    };
    let ctx = common::ctx();
    let n = 32;
    let light = builtin_sky(n);
    let b = Budgets {
        sh_degrees: vec![3, 5],
        haar_details: vec![10, 40],
        sg_lobes: vec![4],
    };
    let fit = SgFit {
        pixel_n: 8,
        pixel_steps: 30,
        light_n: 32,
        light_steps: 50,
    };
    let lc = LightCoefficients::new(&light, &b, fit);
    for (name, app) in [("builtin:sphere", App::Dpi), ("builtin:glossy", App::Tpi)] {
        let scene = Scene::open(name).unwrap();
        let req = ViewRequest {
            scene: &scene,
            size: (6, 5),
            app,
            lights: &[&light],
            budgets: &b,
            fit,
        };
        let v = trace_view_coefficients(&ctx, &req, 4).unwrap();
        assert!(v.pixels() > 3, "{name}");
        let k = v.maps_per_pixel();
        let check = |got: &[[f32; 3]], want: &dyn Fn(usize) -> [f64; 3], what: &str, tol: f64| {
            for (i, g) in got.iter().enumerate() {
                let w = want(i);
                let s = w.iter().fold(0f64, |a, x| a.max(x.abs())).max(1e-6);
                for c in 0..3 {
                    assert!(
                        (g[c] as f64 - w[c]).abs() <= tol * s,
                        "{name} {what} pixel {i} ch {c}: {} vs {}",
                        g[c],
                        w[c]
                    );
                }
            }
        };
        let p = Precision::F32;
        // fp32 storage and sums over ≤ 64 terms (1e-4 of the largest channel).
        let lsh = lc.sh.as_ref().unwrap();
        let ls = lc.scale;
        let f = sh_frame(&ctx, &v, lsh, ls, 3, p).unwrap();
        assert_eq!(f.storage_floats, 16);
        let gaunt = sh::Gaunt::new(3);
        let c16 = |x: &[f32]| x[..16].iter().map(|&a| a as f64).collect::<Vec<_>>();
        check(
            &f.rgb,
            &|i| {
                [0, 1, 2].map(|c| {
                    let l = &lsh.1[c][..16];
                    ls * if k == 1 {
                        sh::dpi(l, &c16(&v.sh[i][c]))
                    } else {
                        gaunt.tpi(l, &c16(&v.sh[2 * i][c]), &c16(&v.sh[2 * i + 1][c]))
                    }
                })
            },
            "sh",
            1e-4,
        );
        let lh = lc.haar.as_ref().unwrap();
        let f = wavelet_frame(&ctx, &v, lh, ls, 10, p).unwrap();
        assert_eq!(f.storage_floats, 21);
        check(
            &f.rgb,
            &|i| {
                [0, 1, 2].map(|c| {
                    let l = haar::truncate(&lh[c], n, 10);
                    let t = |j: usize| v.haar[j][c].sparse(n, 10);
                    ls * if k == 1 {
                        haar::dpi(&l, &t(i))
                    } else {
                        haar::tpi(&l, &t(2 * i), &t(2 * i + 1))
                    }
                })
            },
            "wavelet",
            1e-4,
        );
        let f = sg_frame(&ctx, &v, &lc.sg[0], ls, 0, p).unwrap();
        assert_eq!(f.storage_floats, 16);
        check(
            &f.rgb,
            &|i| {
                [0, 1, 2].map(|c| {
                    let px = &v.sg[0];
                    ls * if k == 1 {
                        sg::dpi(&lc.sg[0][c], &px[i][c])[c]
                    } else {
                        sg::tpi(&lc.sg[0][c], &px[2 * i][c], &px[2 * i + 1][c])[c]
                    }
                })
            },
            "sg",
            // The kernel stores axes octahedrally encoded in fp32.
            1e-3,
        );
    }
    common::assert_clean(&ctx);
}

#[test]
fn compare_light_scores_each_method_against_its_own_light() {
    // `nbf compare` and `nbf eval`'s shaded views score their frames through
    // render::compare::compare_light. The view is traced under two lights;
    // scored against the second (uniform white), the SH frame is exact up to
    // fp16 storage (a constant light is SH band 0, whose product with the
    // transport's band 0 is the quadrature itself: 1e-2 leaves room for the
    // fp16 rows, while the sky's ground truth in its place would miss by
    // tens of percent), and the neural frame keeps each channel's mean
    // within 5 % (the uniform-light bar of `nbf stress`).
    use nbf::render::compare::{compare_light, frame_mean};
    use nbf::render::methods::{Budgets, SgFit, ViewRequest, trace_view_coefficients};
    let ctx = common::ctx();
    let models = Models::shipped().unwrap();
    let n = models.spec.encoder.map_size;
    let p = Precision::select(ctx.caps(), None).unwrap();
    let scene = Scene::open("builtin:sphere").unwrap();
    let sky = builtin_sky(n);
    let white = SphericalMap {
        n,
        rgb: vec![[1.0; 3]; n * n],
    };
    let (w, h) = (12, 11);
    let fit = SgFit::default();
    let budgets = Budgets::equal_storage();
    let view = trace_view_coefficients(
        &ctx,
        &ViewRequest {
            scene: &scene,
            size: (w, h),
            app: App::Dpi,
            lights: &[&sky, &white],
            budgets: &budgets,
            fit,
        },
        32,
    )
    .unwrap();
    let encoder = Encoder::new(&ctx, &models.spec.encoder, models.pixel_encoder(), p).unwrap();
    let popts = PrecomputeOptions {
        width: w,
        height: h,
        target: App::Dpi,
        batch: 32,
    };
    let (lat, _) = precompute(&ctx, &scene, &encoder, &popts, |_, _, _| {}).unwrap();
    let mut shading = NeuralShading::new(&ctx, &models, &lat, p).unwrap();
    let s = &mut shading;
    let c = compare_light(&ctx, s, &models, &lat, &view, 1, &white, None, fit).unwrap();
    let names: Vec<&str> = c.frames.iter().map(|f| f.frame.method).collect();
    assert_eq!(names, ["neural", "sh", "wavelet", "sg"]);
    assert!(c.gt_mean.iter().all(|&g| g > 0.1), "{:?}", c.gt_mean);
    assert_eq!(c.gt_mean, frame_mean(&view.index, &c.gt));
    let sh = &c.frames[1];
    assert!(
        sh.scores.rel_l1 < 1e-2,
        "SH under a uniform light: {:?}",
        sh.scores
    );
    for (ch, (m, g)) in c.frames[0].mean.iter().zip(&c.gt_mean).enumerate() {
        assert!(
            (m / g - 1.0).abs() < 0.05,
            "neural channel {ch}: {m} against {g}"
        );
    }
    // A light the view was not traced under, and another view's pixels.
    assert!(compare_light(&ctx, s, &models, &lat, &view, 2, &white, None, fit).is_err());
    let mut other = lat.clone();
    other.index.pop();
    other.data.truncate(other.index.len() * other.latent);
    let mut shading = NeuralShading::new(&ctx, &models, &other, p).unwrap();
    let s = &mut shading;
    assert!(compare_light(&ctx, s, &models, &other, &view, 1, &white, None, fit).is_err());
    common::assert_clean(&ctx);
}
