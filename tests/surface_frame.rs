//! Frames of surface points: the camera's primary rays on the device
//! against the brute-force reference, and the per-pixel rows (barycentric
//! interpolation and masking) against the scalar reference in every
//! precision, on odd image sizes and row widths.
mod common;

use nbf::kernels::surface::{
    CameraHits, PixelRows, SurfaceInterp, reference_camera_hits, reference_interpolate,
};
use nbf::kernels::{Precision, Rows};
use nbf::scene::Scene;
use nbf::scene::bvh::Hit;
use nbf::scene::surface::SurfacePoints;

#[test]
fn camera_hits_match_the_brute_force_reference() {
    let ctx = common::ctx();
    let scene = Scene::open("builtin:box").unwrap();
    let surface = SurfacePoints::tessellate(&scene, Some(1.0)).unwrap();
    let hits = CameraHits::new(&ctx, &surface).unwrap();
    for (camera, wh) in [
        (scene.camera, (23u32, 17u32)),
        (
            scene.camera.with_spec("eye=7:5:4,fov=30").unwrap(),
            (16, 31),
        ),
    ] {
        let n = (wh.0 * wh.1) as usize;
        let buf = CameraHits::hits_buffer(&ctx, wh.0, wh.1).unwrap();
        ctx.run(|rec| hits.record(rec, &camera, wh, &buf)).unwrap();
        let got = CameraHits::read_hits(&ctx, &buf, n).unwrap();
        let want = reference_camera_hits(&surface, &camera, wh);
        assert!(want.iter().filter(|h| h.is_some()).count() > n / 4);
        let mut differ = 0;
        for (i, (g, w)) in got.iter().zip(&want).enumerate() {
            match (g, w) {
                (Some(g), Some(w)) if g.triangle == w.triangle => {
                    // The same ray and test up to the ray direction's last
                    // bits (GLSL's normalize against glam's).
                    assert!(
                        (g.t - w.t).abs() <= 1e-4 * w.t,
                        "pixel {i}: t {} vs {}",
                        g.t,
                        w.t
                    );
                    assert!(
                        (g.u - w.u).abs() <= 1e-4 && (g.v - w.v).abs() <= 1e-4,
                        "pixel {i}"
                    );
                }
                (None, None) => {}
                // A shared edge or a silhouette: the last bits of the ray's
                // direction may give another answer, on a few pixels only.
                _ => differ += 1,
            }
        }
        assert!(differ * 100 <= n, "{differ} of {n} pixels differ");
    }
    common::assert_clean(&ctx);
}

/// Seeded values in [-2, 2).
fn values(n: usize, seed: u64) -> Vec<f32> {
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 40) as f32 / (1u64 << 24) as f32 * 4.0 - 2.0
        })
        .collect()
}

#[test]
fn interpolation_and_masking_match_the_reference() {
    let ctx = common::ctx();
    let scene = Scene::open("builtin:box").unwrap();
    let surface = SurfacePoints::tessellate(&scene, Some(2.0)).unwrap();
    let points = surface.len();
    let tris = surface.mesh.triangles.len();
    // 37 pixels: every seventh misses, the others on seeded triangles at
    // seeded barycentric coordinates (corners and edges included).
    let r = values(2 * 37, 9);
    let hits: Vec<Option<Hit>> = (0..37)
        .map(|i| {
            (i % 7 != 3).then(|| {
                let (a, b) = ((r[2 * i] + 2.0) / 4.0, (r[2 * i + 1] + 2.0) / 4.0);
                let (u, v) = match i % 5 {
                    0 => (0.0, 0.0),
                    1 => (1.0, 0.0),
                    2 => (a, 1.0 - a),
                    _ if a + b > 1.0 => (1.0 - a, 1.0 - b),
                    _ => (a, b),
                };
                Hit {
                    t: 1.0,
                    triangle: (i * 7919 % tris) as u32,
                    u,
                    v,
                }
            })
        })
        .collect();
    let raw: Vec<[f32; 4]> = hits
        .iter()
        .map(|h| match h {
            Some(h) => [h.t, f32::from_bits(h.triangle), h.u, h.v],
            None => [f32::INFINITY, f32::from_bits(u32::MAX), 0.0, 0.0],
        })
        .collect();
    let hit_buf = ctx.buffer_from("hits", &raw).unwrap();
    for p in Precision::ALL {
        if Precision::select(ctx.caps(), Some(p)).is_err() {
            continue;
        }
        let interp = SurfaceInterp::new(&ctx, &surface, p).unwrap();
        for cols in [3, 5, 192] {
            let vals: Vec<f32> = values(points * cols, cols as u64)
                .into_iter()
                .map(|v| p.round(v))
                .collect();
            let x = Rows::upload(&ctx, "points", &vals, points, cols, p).unwrap();
            let out = Rows::new(&ctx, "pixels", 37, cols, p).unwrap();
            ctx.run(|rec| interp.record(rec, &hit_buf, 37, PixelRows::Interpolate(&x), &out))
                .unwrap();
            let got = out.read(&ctx).unwrap();
            let want = reference_interpolate(&hits, &surface.mesh.triangles, &vals, cols, |v| v);
            // fp32: the reference's arithmetic up to fused multiply-adds (a
            // few ulp of the terms); fp16 storage: one rounding of the sum
            // on store (2^-11 relative) plus that; fp16 arithmetic: each of
            // the three products and two sums rounded (5 · 2^-11 of the
            // terms' magnitude).
            let rel = match p {
                Precision::F32 => 4.0 * f32::EPSILON,
                Precision::F16Storage => 2f32.powi(-11) + 4.0 * f32::EPSILON,
                Precision::F16Arith => 5.0 * 2f32.powi(-11),
            };
            for (px, h) in hits.iter().enumerate() {
                for c in 0..cols {
                    let (g, w) = (got[px * cols + c], want[px * cols + c]);
                    let scale = match h {
                        Some(h) => {
                            let t = surface.mesh.triangles[h.triangle as usize];
                            let wts = [1.0 - h.u - h.v, h.u, h.v];
                            (0..3)
                                .map(|k| (wts[k] * vals[t[k] as usize * cols + c]).abs())
                                .sum::<f32>()
                        }
                        None => 0.0,
                    };
                    assert!(
                        (g - w).abs() <= rel * scale.max(w.abs()),
                        "{p:?} {cols} columns, pixel {px} value {c}: {g} vs {w}"
                    );
                }
            }
            // Masking keeps a hit pixel's own row exactly, zeroes a missed one.
            let own: Vec<f32> = values(37 * cols, 77)
                .into_iter()
                .map(|v| p.round(v))
                .collect();
            let rows = Rows::upload(&ctx, "own", &own, 37, cols, p).unwrap();
            ctx.run(|rec| interp.record(rec, &hit_buf, 37, PixelRows::Mask(&rows), &out))
                .unwrap();
            let masked = out.read(&ctx).unwrap();
            for (px, h) in hits.iter().enumerate() {
                let want = if h.is_some() {
                    &own[px * cols..(px + 1) * cols]
                } else {
                    &[0.0; 192][..cols]
                };
                assert_eq!(
                    &masked[px * cols..(px + 1) * cols],
                    want,
                    "{p:?} pixel {px}"
                );
            }
        }
        assert_eq!(interp.take_saturated(&ctx).unwrap(), 0);
        // Rows of the wrong shape or precision are refused.
        let other = if p == Precision::F32 {
            Precision::F16Storage
        } else {
            Precision::F32
        };
        let x = Rows::new(&ctx, "x", points, 3, other).unwrap();
        let out = Rows::new(&ctx, "o", 37, 3, p).unwrap();
        assert!(
            ctx.run(|rec| interp.record(rec, &hit_buf, 37, PixelRows::Interpolate(&x), &out))
                .is_err()
        );
        let x = Rows::new(&ctx, "x", points - 1, 3, p).unwrap();
        assert!(
            ctx.run(|rec| interp.record(rec, &hit_buf, 37, PixelRows::Interpolate(&x), &out))
                .is_err()
        );
    }
    common::assert_clean(&ctx);
}

/// A plane under a light from every direction: every point sees the same
/// transport, so every point's colour is the same and interpolating them
/// must give that colour at every pixel, in both modes.
#[test]
fn interpolation_is_exact_on_a_plane_under_a_constant_light() {
    use nbf::kernels::encoder::Encoder;
    use nbf::nn::models::Models;
    use nbf::precompute::surface::precompute_surface;
    use nbf::render::surface::{ShadeMode, SurfaceShading};
    use nbf::scene::{Camera, Material, MeshReport};
    let ctx = common::ctx();
    let models = Models::shipped().unwrap();
    let albedo = [0.6, 0.5, 0.4];
    let mesh = nbf::scene::builtin::plane(
        1.0,
        0.0,
        Material {
            base_color: albedo,
            ..Material::default()
        },
    );
    let camera = Camera {
        eye: glam::Vec3::new(0.2, -0.2, 1.5),
        target: glam::Vec3::ZERO,
        fov_y: 30.0,
    };
    let scene = Scene::new("plane".into(), mesh, camera, MeshReport::default());
    let surface = SurfacePoints::tessellate(&scene, Some(0.7)).unwrap();
    let p = Precision::F16Storage;
    let enc = Encoder::new(&ctx, &models.spec.encoder, models.pixel_encoder(), p).unwrap();
    let ok = |_: usize, _: usize, _: u64, _: &[half::f16]| Ok(());
    let (lat, _) = precompute_surface(&ctx, &scene, &surface, &enc, 64, Vec::new(), ok).unwrap();
    let n = models.spec.encoder.map_size;
    let white = nbf::sphere::octahedral::SphericalMap::from_fn(n, 1, |_| [1.0; 3]);
    let (w, h) = (19, 13);
    let mut frames = Vec::new();
    for mode in [ShadeMode::Points, ShadeMode::Pixels] {
        let mut s = SurfaceShading::new(&ctx, &models, &surface, &lat, mode, (w, h), p).unwrap();
        s.set_light(&ctx, &white).unwrap();
        let t = s.frame(&ctx, &camera, None).unwrap();
        assert!(
            t.shading > 0.0 && t.primary > 0.0 && t.interpolation > 0.0,
            "{t:?}"
        );
        let rgb = s.read_rgb(&ctx).unwrap();
        let seen = s.read_coverage(&ctx).unwrap();
        assert!(seen.iter().all(|&c| c), "the plane fills the view");
        // One colour everywhere: the points' colours differ by nothing but
        // the fp16 rounding of identical inputs, interpolation by the
        // rounding of weights that sum to 1 and of the store.
        let c0 = rgb[0];
        for (i, c) in rgb.iter().enumerate() {
            for k in 0..3 {
                assert!(
                    (c[k] - c0[k]).abs() <= 2e-3 * c0[k],
                    "{mode:?} pixel {i}: {c:?} vs {c0:?}"
                );
            }
        }
        // Against the exact answer, the albedo (∫ max(0, n·ω)/π dω = 1):
        // the shipped network's own error, a few percent.
        for k in 0..3 {
            assert!(
                (c0[k] / albedo[k] - 1.0).abs() < 0.1,
                "{mode:?}: {c0:?} vs {albedo:?}"
            );
        }
        // Only the camera moves: the points mode runs no network.
        let moved = camera.with_spec("eye=-0.2:0.1:1.4").unwrap();
        let t2 = s.frame(&ctx, &moved, None).unwrap();
        match mode {
            ShadeMode::Points => assert_eq!(t2.shading, 0.0, "{t2:?}"),
            ShadeMode::Pixels => assert!(t2.shading > 0.0),
        }
        frames.push(c0);
    }
    for k in 0..3 {
        assert!(
            (frames[0][k] - frames[1][k]).abs() <= 2e-3 * frames[0][k],
            "{frames:?}"
        );
    }
    common::assert_clean(&ctx);
}

/// A baked scene's frames recorded into one command buffer each — a light
/// change and its frame together, rotations, a moving camera, in both
/// shading modes — are the frames the standalone renderer gives the same
/// lights, rotations and cameras, value for value, validation clean.
#[test]
fn recorded_frames_equal_the_standalone_ones() {
    use nbf::kernels::encoder::Encoder;
    use nbf::nn::models::Models;
    use nbf::precompute::scene_key;
    use nbf::precompute::surface::precompute_surface;
    use nbf::precompute::surface_file::BakedSurface;
    use nbf::render::baked::BakedScene;
    use nbf::render::surface::{ShadeMode, SurfaceShading};
    use nbf::sphere::rotation::{axis_angle, to_r6};

    let ctx = common::ctx();
    let models = Models::shipped().unwrap();
    let scene = Scene::open("builtin:box").unwrap();
    let surface = SurfacePoints::tessellate(&scene, Some(1.0)).unwrap();
    let p = Precision::F16Storage;
    let enc = Encoder::new(&ctx, &models.spec.encoder, models.pixel_encoder(), p).unwrap();
    let (latents, _) = precompute_surface(
        &ctx,
        &scene,
        &surface,
        &enc,
        64,
        Vec::new(),
        |_, _, _, _| Ok(()),
    )
    .unwrap();
    let baked = BakedSurface {
        scene_key: scene_key(&scene),
        camera: scene.camera,
        surface,
        latents,
    };
    let n = models.spec.encoder.map_size;
    let sky = nbf::sphere::builtin_sky(n);
    let mut warm = sky.clone();
    for t in &mut warm.rgb {
        *t = [t[0] * 1.3, t[1] * 0.9, t[2] * 0.6];
    }
    let r6 = |deg: f32| to_r6(&axis_angle([0.0, 0.0, 1.0], deg.to_radians()));
    // (light change, rotation, camera) per frame.
    type FrameSpec<'a> = (
        Option<&'a nbf::sphere::octahedral::SphericalMap>,
        Option<[f32; 6]>,
        &'a str,
    );
    let frames: Vec<FrameSpec<'_>> = vec![
        (Some(&sky), None, "eye=6:-5:4"),
        (None, None, "eye=5:6:4"),
        (None, Some(r6(40.0)), "eye=5:6:4"),
        (None, Some(r6(40.0)), "eye=-6:2:5"),
        (Some(&warm), Some(r6(40.0)), "eye=-6:2:5"),
        (None, Some(r6(-75.0)), "eye=3:-7:6"),
    ];
    let size = (29u32, 21u32);
    for mode in [ShadeMode::Points, ShadeMode::Pixels] {
        let mut engine = BakedScene::new(&ctx, &models, &baked, size, p, mode).unwrap();
        let s = &baked.surface;
        let mut own = SurfaceShading::new(&ctx, &models, s, &baked.latents, mode, size, p).unwrap();
        for (i, (light, rot, eye)) in frames.iter().enumerate() {
            let camera = scene.camera.with_spec(eye).unwrap();
            if let Some(l) = light {
                engine.set_light(&ctx, l).unwrap();
                own.set_light(&ctx, l).unwrap();
            }
            ctx.run(|rec| engine.record_frame(rec, &camera, *rot))
                .unwrap();
            own.frame(&ctx, &camera, *rot).unwrap();
            let (got, want) = (engine.read_rgb(&ctx).unwrap(), own.read_rgb(&ctx).unwrap());
            assert!(want.iter().filter(|c| c[1] > 0.0).count() > 50, "frame {i}");
            assert!(got == want, "{mode:?} frame {i} differs");
        }
    }
    common::assert_clean(&ctx);
}
