//! The encoder (3×128×128 → 192-float latent) on the device for 64 and
//! 1,024 maps, next to the scalar CPU reference, in one run.
//!
//! Run: `cargo bench --bench encoder`

use std::time::Instant;

use criterion::{Criterion, criterion_group, criterion_main};
use nbf::kernels::encoder::Encoder;
use nbf::kernels::reference;
use nbf::kernels::{Precision, Rows};
use nbf::nn::{ConvWeights, NetSpec};
use nbf::vk::{Context, ContextOptions};

fn bench(c: &mut Criterion) {
    let ctx = Context::new(&ContextOptions::default()).expect("Vulkan device");
    let p = Precision::select(ctx.caps(), None).expect("precision");
    let spec = NetSpec::default().encoder;
    let w = ConvWeights::random(&spec, 1);
    let enc = Encoder::new(&ctx, &spec, &w, p).expect("encoder");
    let mut lines = vec![format!(
        "device: {} ({}), {}",
        ctx.caps().device_name,
        ctx.caps().driver,
        enc.layers()[0].name()
    )];
    // CPU reference on one map, per map.
    let one: Vec<f32> = (0..128 * 128 * 3)
        .map(|i| ((i * 7919) % 1000) as f32 * 0.01)
        .collect();
    let t0 = Instant::now();
    std::hint::black_box(reference::encoder(&spec, &w, &one, |v| v));
    let ref_ms = t0.elapsed().as_secs_f64() * 1e3;
    let mut g = c.benchmark_group("encoder");
    g.sample_size(10);
    for maps in [64usize, 1024] {
        let x: Vec<f32> = (0..maps).flat_map(|_| one.iter().copied()).collect();
        let xr = Rows::upload(&ctx, "maps", &x, maps * 128 * 128, 3, p).expect("maps");
        let scratch = enc.scratch(&ctx, maps).expect("scratch");
        let z = Rows::new(&ctx, "latents", maps, 192, p).expect("latents");
        let run = |r: &mut nbf::vk::Recorder<'_>| enc.record(r, &xr, &scratch, &z);
        ctx.run(run).expect("warm-up");
        let mut t = Vec::new();
        let mut per_layer = [0.0; 4];
        for _ in 0..3 {
            let mut starts = Vec::new();
            let prof = ctx
                .run(|r| enc.record_marked(r, &xr, &scratch, &z, &mut starts))
                .expect("run");
            starts.push(prof.dispatches.len());
            t.push(prof.total_ns() * 1e-6);
            for (i, pl) in per_layer.iter_mut().enumerate() {
                *pl += prof.dispatches[starts[i]..starts[i + 1]]
                    .iter()
                    .map(|d| d.ns)
                    .sum::<f64>()
                    * 1e-6
                    / 3.0;
            }
        }
        t.sort_by(f64::total_cmp);
        let ms = t[1];
        let gflop = 2.0 * spec.macs() as f64 * maps as f64 * 1e-9;
        lines.push(format!(
            "{maps:5} maps: {ms:9.1} ms GPU ({:.3} ms/map, {:.1} GFLOP/s); layers {:?} ms; CPU reference {:.1} ms/map -> {:.1}x",
            ms / maps as f64,
            gflop / ms * 1e3,
            per_layer.iter().map(|v| (v * 10.0f64).round() / 10.0).collect::<Vec<_>>(),
            ref_ms,
            ref_ms * maps as f64 / ms
        ));
        g.bench_function(format!("{maps}_maps"), |b| {
            b.iter(|| ctx.run(run).expect("run"))
        });
    }
    g.finish();
    println!("\n== encoder {:?} ==\n{}", spec.sizes(), lines.join("\n"));
}

criterion_group!(benches, bench);
criterion_main!(benches);
