//! BVH traversal kernels against the brute-force CPU loop: the same hit/miss
//! for every ray except those within a documented epsilon band of an edge
//! (`in_epsilon_band`, 1e-5 in barycentric terms, checked in fp64), and hit
//! distances within 1e-4 relative.
mod common;

use glam::Vec3;
use nbf::kernels::bvh::{BvhTracer, Query, in_epsilon_band, reference_any, reference_closest};
use nbf::scene::bvh::{SceneBvh, TraceRay};
use nbf::scene::{Mesh, Scene};
use rayon::prelude::*;

const BAND: f64 = 1e-5;

/// Rays from a sphere around the mesh towards random points in its bounds
/// (mostly hits), and from random points inside the bounds in random
/// directions, some with a finite tmax (shadow-ray like).
fn random_rays(mesh: &Mesh, n: usize, seed: u64) -> Vec<TraceRay> {
    let (lo, hi) = mesh.bounds();
    let (c, r) = (0.5 * (lo + hi), 0.5 * (hi - lo).length());
    let mut rng = common::Rng::new(seed);
    let unit = |rng: &mut common::Rng| loop {
        let v = Vec3::new(rng.sym(), rng.sym(), rng.sym());
        if v.length_squared() > 1e-4 && v.length_squared() <= 1.0 {
            return v.normalize();
        }
    };
    let inside = |rng: &mut common::Rng| {
        lo + (hi - lo)
            * Vec3::new(
                rng.sym() * 0.5 + 0.5,
                rng.sym() * 0.5 + 0.5,
                rng.sym() * 0.5 + 0.5,
            )
    };
    (0..n)
        .map(|i| {
            if i % 10 < 7 {
                let org = c + 2.0 * r * unit(&mut rng);
                let dir = inside(&mut rng) - org;
                TraceRay {
                    org,
                    tmin: 0.0,
                    dir,
                    tmax: f32::INFINITY,
                }
            } else {
                let org = inside(&mut rng);
                let dir = unit(&mut rng);
                let tmax = if i % 10 == 9 {
                    r * (rng.sym() * 0.5 + 0.5)
                } else {
                    f32::INFINITY
                };
                TraceRay {
                    org,
                    tmin: 1e-4 * r,
                    dir,
                    tmax,
                }
            }
        })
        .collect()
}

struct Outcome {
    rays: usize,
    hits: usize,
    band: usize,
}

fn check_against_brute_force(ctx: &nbf::vk::Context, mesh: &Mesh, rays: &[TraceRay]) -> Outcome {
    let tracer = BvhTracer::new(ctx, mesh).unwrap();
    let n = rays.len();
    let rb = BvhTracer::upload_rays(ctx, "rays", rays).unwrap();
    let closest = BvhTracer::result_buffer(ctx, "closest", Query::Closest, n).unwrap();
    let any = BvhTracer::result_buffer(ctx, "any", Query::Any, n).unwrap();
    let t0 = std::time::Instant::now();
    let prof = ctx
        .run(|rec| {
            tracer.record(rec, Query::Closest, &rb, n, &closest)?;
            tracer.record(rec, Query::Any, &rb, n, &any)
        })
        .unwrap();
    println!(
        "{n} rays: closest + any {:.1} ms GPU ({:.1} s with pipeline creation)",
        prof.total_ns() * 1e-6,
        t0.elapsed().as_secs_f64()
    );
    let t0 = std::time::Instant::now();
    let got = BvhTracer::read_hits(ctx, &closest, n).unwrap();
    let got_any = BvhTracer::read_any(ctx, &any, n).unwrap();
    let want: Vec<_> = rays
        .par_iter()
        .map(|r| reference_closest(mesh, r))
        .collect();
    println!("brute force: {:.1} s", t0.elapsed().as_secs_f64());
    let mut band = 0;
    let mut hits = 0;
    for i in 0..n {
        let r = &rays[i];
        // Any-hit answers agree with the reference's any-hit, and with the
        // kernel's own closest hit.
        assert_eq!(
            got_any[i],
            got[i].is_some(),
            "ray {i}: any-hit vs closest-hit kernels"
        );
        match (got[i], want[i]) {
            (Some(g), Some(w)) => {
                hits += 1;
                assert!(
                    (g.t - w.t).abs() <= 1e-4 * w.t.abs(),
                    "ray {i}: t {} vs {}",
                    g.t,
                    w.t
                );
                // The same triangle, or another one at the same distance (a shared edge).
                if g.triangle != w.triangle {
                    assert!(
                        in_epsilon_band(
                            mesh,
                            &TraceRay {
                                tmax: w.t * (1.0 + 1e-4),
                                ..*r
                            },
                            BAND
                        ) || (g.t - w.t).abs() <= 1e-5 * w.t,
                        "ray {i}: triangle {} vs {}",
                        g.triangle,
                        w.triangle
                    );
                }
            }
            (None, None) => {}
            (g, w) => {
                assert!(
                    in_epsilon_band(mesh, r, BAND),
                    "ray {i} {r:?}: kernel {g:?}, reference {w:?}, not near an edge"
                );
                band += 1;
            }
        }
        // The reference has a hit in (tmin, tmax) iff it has a closest one.
        if got_any[i] != want[i].is_some() {
            assert!(
                in_epsilon_band(mesh, r, BAND),
                "ray {i} any-hit {} vs {:?}",
                got_any[i],
                want[i]
            );
        }
    }
    common::assert_clean(ctx);
    Outcome {
        rays: n,
        hits,
        band,
    }
}

#[test]
fn traversal_matches_brute_force_on_the_builtin_teapot() {
    let ctx = common::ctx();
    let scene = Scene::open("builtin:teapot").unwrap();
    let o = check_against_brute_force(&ctx, &scene.mesh, &random_rays(&scene.mesh, 20_011, 1));
    println!(
        "teapot: {} rays, {} hits, {} in the epsilon band",
        o.rays, o.hits, o.band
    );
    assert!(
        o.hits > o.rays / 3,
        "the rays should mostly hit: {}",
        o.hits
    );
    assert!(o.band * 1000 <= o.rays, "band too wide: {}", o.band);
}

#[test]
fn traversal_matches_brute_force_on_30k_rays_over_the_bunny() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/meshes/bunny.obj");
    if !path.exists() {
        assert!(
            std::env::var_os("CI").is_none(),
            "data/meshes is missing in CI: run scripts/fetch-data.sh"
        );
        eprintln!("SKIPPED: no data/meshes/bunny.obj (run scripts/fetch-data.sh)");
        return;
    }
    let (mesh, report) = Mesh::load(&path).unwrap();
    println!(
        "bunny: {} triangles ({} degenerate dropped)",
        mesh.triangles.len(),
        report.degenerate_dropped
    );
    let ctx = common::ctx();
    // 30,000 rays (16,373 of them hit): the brute-force reference tests
    // every ray against all 69,666 triangles, about 40 s on 2 cores.
    let o = check_against_brute_force(&ctx, &mesh, &random_rays(&mesh, 30_000, 2));
    println!(
        "bunny: {} rays, {} hits, {} in the epsilon band",
        o.rays, o.hits, o.band
    );
    assert!(o.hits > o.rays / 4);
    assert!(o.band * 1000 <= o.rays, "band too wide: {}", o.band);
}

#[test]
fn cpu_traversal_agrees_and_unchanged_geometry_is_not_rebuilt() {
    let ctx = common::ctx();
    let scene = Scene::open("builtin:sphere").unwrap();
    let bvh = SceneBvh::build(&scene.mesh);
    for r in random_rays(&scene.mesh, 3001, 5) {
        let (a, b) = (bvh.closest(&r), reference_closest(&scene.mesh, &r));
        assert_eq!(a.is_some(), b.is_some(), "{r:?}");
        if let (Some(a), Some(b)) = (a, b) {
            assert!((a.t - b.t).abs() <= 1e-5 * b.t);
        }
        assert_eq!(bvh.any(&r), reference_any(&scene.mesh, &r));
    }
    let mut tracer = BvhTracer::from_bvh(&ctx, &bvh).unwrap();
    assert!(
        !tracer.update(&ctx, &scene.mesh).unwrap(),
        "same geometry: nothing rebuilt"
    );
    let mut moved = scene.mesh.clone();
    moved.positions[10].z += 0.5;
    assert!(
        tracer.update(&ctx, &moved).unwrap(),
        "changed geometry: rebuilt"
    );
    assert_ne!(tracer.key(), bvh.key);
    // Bad rays are refused with the ray's index.
    let bad = [TraceRay {
        org: Vec3::ZERO,
        tmin: 0.0,
        dir: Vec3::ZERO,
        tmax: 1.0,
    }];
    let e = BvhTracer::upload_rays(&ctx, "rays", &bad)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("ray 0"), "{e}");
    common::assert_clean(&ctx);
}
