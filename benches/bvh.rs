//! BVH traversal: rays/s of the device kernels (closest hit, any hit) next to
//! obvhs's own CPU traversal (one thread, same BVH, same watertight test) on
//! the same rays, in one run. The bunny when data/ has it, else the built-in
//! teapot scene.
//!
//! Run: `cargo bench --bench bvh` (`NBF_BENCH_RAYS` rays, default 100000)

use std::time::Instant;

use criterion::{Criterion, criterion_group, criterion_main};
use glam::Vec3;
use nbf::kernels::bvh::{BvhTracer, Query};
use nbf::scene::bvh::{SceneBvh, TraceRay};
use nbf::scene::{Mesh, Scene};
use nbf::vk::{Context, ContextOptions};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn rays(mesh: &Mesh, n: usize) -> Vec<TraceRay> {
    let (lo, hi) = mesh.bounds();
    let (c, r) = (0.5 * (lo + hi), 0.5 * (hi - lo).length());
    let mut s = nbf::hash::Lcg(1);
    let mut u = || s.unit() as f32;
    (0..n)
        .map(|_| {
            let d = Vec3::new(u() - 0.5, u() - 0.5, u() - 0.5).normalize_or(Vec3::Z);
            let org = c + 2.0 * r * d;
            let target = lo + (hi - lo) * Vec3::new(u(), u(), u());
            TraceRay {
                org,
                tmin: 0.0,
                dir: target - org,
                tmax: f32::INFINITY,
            }
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let ctx = Context::new(&ContextOptions::default()).expect("Vulkan device");
    let bunny = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/meshes/bunny.obj");
    let (name, mesh) = if bunny.exists() {
        ("bunny", Mesh::load(&bunny).expect("bunny").0)
    } else {
        (
            "builtin:teapot",
            Scene::open("builtin:teapot").expect("scene").mesh,
        )
    };
    let n: usize = std::env::var("NBF_BENCH_RAYS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(100_000);
    let t0 = Instant::now();
    let bvh = SceneBvh::build(&mesh);
    let t_build = t0.elapsed().as_secs_f64() * 1e3;
    let tracer = BvhTracer::from_bvh(&ctx, &bvh).expect("tracer");
    let rs = rays(&mesh, n);
    let rb = BvhTracer::upload_rays(&ctx, "rays", &rs).expect("rays");
    let mut lines = vec![format!(
        "device: {}; {name}: {} triangles, {} nodes, depth {}, obvhs build {t_build:.1} ms; {n} rays",
        ctx.caps().device_name,
        mesh.triangles.len(),
        bvh.nodes.len(),
        bvh.depth
    )];
    let mut g = c.benchmark_group(format!("bvh_{n}"));
    g.sample_size(10);
    for q in [Query::Closest, Query::Any] {
        let out = BvhTracer::result_buffer(&ctx, "out", q, n).expect("out");
        let run = |r: &mut nbf::vk::Recorder<'_>| tracer.record(r, q, &rb, n, &out);
        ctx.run(run).expect("warm-up");
        let gpu = median(
            (0..5)
                .map(|_| ctx.run(run).expect("run").total_ns() * 1e-9)
                .collect(),
        );
        let t0 = Instant::now();
        let mut hits = 0usize;
        for r in &rs {
            hits += match q {
                Query::Closest => bvh.closest(r).is_some() as usize,
                Query::Any => bvh.any(r) as usize,
            };
        }
        let cpu = t0.elapsed().as_secs_f64();
        lines.push(format!(
            "  {q:?}: device {:8.2} Mrays/s ({:.1} ms), obvhs CPU 1 thread {:8.2} Mrays/s ({:.1} ms), device/CPU {:.2}x, {hits} hits",
            n as f64 / gpu * 1e-6,
            gpu * 1e3,
            n as f64 / cpu * 1e-6,
            cpu * 1e3,
            cpu / gpu
        ));
        g.bench_function(format!("{q:?}"), |b| b.iter(|| ctx.run(run).expect("run")));
    }
    g.finish();
    println!("\n{}", lines.join("\n"));
}

criterion_group!(benches, bench);
criterion_main!(benches);
