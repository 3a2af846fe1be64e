//! Visibility, transport and BRDF-slice maps on the device against the CPU,
//! and the physics they must obey.
mod common;

use glam::Vec3;
use nbf::kernels::bvh::BvhTracer;
use nbf::kernels::transport::{
    FLAG_NOTHING_ABOVE, MapKind, PixelRecord, TransportMaps, reference_map,
};
use nbf::kernels::{Precision, Rows};
use nbf::precompute::gbuffer::GBuffer;
use nbf::scene::bvh::SceneBvh;
use nbf::scene::{Scene, builtin};
use nbf::sphere::octahedral::SphericalMap;
use nbf::vk::Context;

fn device_maps(
    ctx: &Context,
    tracer: &BvhTracer,
    p: Precision,
    kind: MapKind,
    px: &[PixelRecord],
    n: usize,
) -> Vec<SphericalMap> {
    let k = TransportMaps::new(ctx, p).unwrap();
    let buf = TransportMaps::upload_pixels(ctx, "px", px).unwrap();
    let maps = Rows::new(ctx, "maps", px.len() * n * n, 3, p).unwrap();
    ctx.run(|rec| k.record(rec, tracer, kind, &buf, px.len(), n, &maps))
        .unwrap();
    let v = maps.read(ctx).unwrap();
    assert_eq!(k.take_saturated(ctx).unwrap(), 0);
    (0..px.len())
        .map(|i| {
            let mut m = SphericalMap::zeros(n);
            for t in 0..n * n {
                let o = 3 * (i * n * n + t);
                m.rgb[t] = [v[o], v[o + 1], v[o + 2]];
            }
            m
        })
        .collect()
}

fn record(p: Vec3, n: Vec3, eps: f32) -> PixelRecord {
    PixelRecord {
        position: p.to_array(),
        eps,
        normal: n.to_array(),
        flags: 0,
        geo_normal: n.to_array(),
        _pad0: 0.0,
        base_color: [0.6, 0.5, 0.4],
        roughness: 0.4,
        view: Vec3::new(0.3, -0.2, 1.0).normalize().to_array(),
        metallic: 0.0,
        specular: 0.5,
        _pad1: [0.0; 3],
    }
}

/// Every kind of map, every precision, an odd resolution: texel by texel
/// equal to the CPU within the storage rounding (2^-11 relative for fp16,
/// fp32 arithmetic differences of 1e-5 relative otherwise), except texels
/// whose shadow ray grazes an edge, where V may flip (at most 0.5 %).
#[test]
fn maps_match_cpu() {
    let ctx = common::ctx();
    let scene = Scene::open("builtin:teapot").unwrap();
    let bvh = SceneBvh::build(&scene.mesh);
    let tracer = BvhTracer::from_bvh(&ctx, &bvh).unwrap();
    let g = GBuffer::trace(&ctx, &tracer, &bvh, &scene, 20, 20).unwrap();
    assert!(g.pixels.len() > 100, "{} valid pixels", g.pixels.len());
    // A spread of valid pixels, flagged ones among them.
    let px: Vec<PixelRecord> = g
        .pixels
        .iter()
        .step_by(g.pixels.len() / 9)
        .copied()
        .collect();
    let flagged = g
        .pixels
        .iter()
        .filter(|p| p.flags & FLAG_NOTHING_ABOVE != 0)
        .count();
    println!(
        "{} valid pixels, {flagged} see no geometry above",
        g.pixels.len()
    );
    let n = 37;
    for p in Precision::ALL {
        for kind in [MapKind::Transport, MapKind::Visibility, MapKind::Brdf] {
            let got = device_maps(&ctx, &tracer, p, kind, &px, n);
            let rel = match p {
                Precision::F32 => 1e-5,
                _ => 2f32.powi(-11) + 1e-5,
            };
            for (i, (g, rec)) in got.iter().zip(&px).enumerate() {
                let want = reference_map(&bvh, rec, kind, n);
                let mut flipped = 0;
                for t in 0..n * n {
                    for c in 0..3 {
                        let (a, b) = (g.rgb[t][c], want.rgb[t][c]);
                        if (a - b).abs() > rel * b.abs() + 1e-7 {
                            // Only a visibility flip may differ more.
                            assert!(
                                kind != MapKind::Brdf,
                                "{p:?} {kind:?} pixel {i} texel {t}: {a} vs {b}"
                            );
                            flipped += 1;
                        }
                    }
                }
                assert!(
                    flipped * 200 <= 3 * n * n,
                    "{p:?} {kind:?} pixel {i}: {flipped} values differ"
                );
                let lit = want.rgb.iter().filter(|t| t[0] > 0.0).count();
                if p == Precision::F16Storage {
                    println!("{kind:?} pixel {i}: {lit} non-zero texels, {flipped} values differ");
                }
            }
        }
    }
    common::assert_clean(&ctx);
}

fn integral(m: &SphericalMap) -> [f64; 3] {
    m.integral()
}

#[test]
fn physics_of_the_maps() {
    let ctx = common::ctx();
    let p = Precision::F32;
    let n = 128;
    // An unoccluded plane under a constant white light: ∫T dω = albedo.
    let mut plane = builtin::plane(5.0, 0.0, Default::default());
    let (m, _) = std::mem::take(&mut plane)
        .finish(std::path::Path::new("plane"), Default::default())
        .unwrap();
    let bvh = SceneBvh::build(&m);
    let tracer = BvhTracer::from_bvh(&ctx, &bvh).unwrap();
    let mut rec = record(Vec3::new(0.3, -0.2, 0.0), Vec3::Z, 1e-4);
    assert!(!bvh.geometry_above(Vec3::from(rec.position), Vec3::Z, 1e-4));
    for flags in [0, FLAG_NOTHING_ABOVE] {
        rec.flags = flags;
        let t = &device_maps(&ctx, &tracer, p, MapKind::Transport, &[rec], n)[0];
        let got = integral(t);
        for (g, &a) in got.iter().zip(&rec.base_color) {
            let albedo = a as f64;
            assert!(
                (g - albedo).abs() < 0.01 * albedo,
                "flags {flags}: ∫T = {g} vs albedo {albedo}"
            );
        }
    }

    // The floor of a closed box sees nothing: V = 0 everywhere.
    let scene = Scene::open("builtin:box").unwrap();
    let bvh = SceneBvh::build(&scene.mesh);
    let tracer = BvhTracer::from_bvh(&ctx, &bvh).unwrap();
    let rec = record(Vec3::new(0.2, 0.1, 0.0), Vec3::Z, 1e-4);
    assert!(bvh.geometry_above(Vec3::from(rec.position), Vec3::Z, 1e-4));
    let v = &device_maps(&ctx, &tracer, p, MapKind::Visibility, &[rec], n)[0];
    assert!(
        v.rgb.iter().all(|t| t[0] == 0.0),
        "light leaks into the closed box"
    );

    // A unit sphere 2 above the plane: seen from the point below its centre it
    // covers a cap of half-angle 30°: occluded solid angle 2π(1 − cos 30°),
    // and ∫T = albedo (1 − sin² 30°).
    let scene = Scene::open("builtin:sphere").unwrap();
    let bvh = SceneBvh::build(&scene.mesh);
    let tracer = BvhTracer::from_bvh(&ctx, &bvh).unwrap();
    let rec = record(Vec3::ZERO, Vec3::Z, 1e-4);
    let maps = device_maps(&ctx, &tracer, p, MapKind::Visibility, &[rec], n);
    let dw = 4.0 * std::f64::consts::PI / (n * n) as f64;
    let occluded: f64 = (0..n * n)
        .filter(|&t| maps[0].texel_direction(t % n, t / n)[2] > 0.0 && maps[0].rgb[t][0] == 0.0)
        .count() as f64
        * dw;
    let want = 2.0 * std::f64::consts::PI * (1.0 - (30f64).to_radians().cos());
    println!("sphere over plane: occluded {occluded:.4} sr, analytic {want:.4}");
    assert!(
        (occluded - want).abs() < 0.03 * want,
        "occluded {occluded} sr vs {want}"
    );
    let t = integral(&device_maps(&ctx, &tracer, p, MapKind::Transport, &[rec], n)[0]);
    let want = rec.base_color[0] as f64 * 0.75;
    println!("sphere over plane: ∫T {:.4}, analytic {want:.4}", t[0]);
    assert!((t[0] - want).abs() < 0.01 * want, "∫T {} vs {want}", t[0]);
    common::assert_clean(&ctx);
}
