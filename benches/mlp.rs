//! MLP networks on the device: the fused kernel against the same layers
//! dispatched one by one, with and without the first-layer split, and
//! against the CPU (scalar reference and matrixmultiply sgemm per layer),
//! all in one run; then every MLP kernel shape the device can run
//! (per-invocation, workgroup-tiled, cooperative matrix, emulated
//! cooperative matrix) side by side. Prints GPU times (timestamps, median
//! of 5) and ratios.
//!
//! Run: `cargo bench --bench mlp`

use std::time::Instant;

use criterion::{Criterion, criterion_group, criterion_main};
use nbf::kernels::dense::Dense;
use nbf::kernels::mlp::{FusedMlp, Items, MlpVariant};
use nbf::kernels::reference;
use nbf::kernels::{Precision, Rows};
use nbf::nn::{MlpSpec, MlpWeights, NetSpec};
use nbf::vk::{Context, ContextOptions, Profile};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Median GPU time (ms) of 5 runs after a warm-up, and the last profile.
fn gpu_ms(
    ctx: &Context,
    f: &dyn Fn(&mut nbf::vk::Recorder<'_>) -> nbf::Result<()>,
) -> (f64, Profile) {
    ctx.run(f).expect("warm-up");
    let mut v = Vec::new();
    let mut last = Profile::default();
    for _ in 0..5 {
        last = ctx.run(f).expect("run");
        v.push(last.total_ns() * 1e-6);
    }
    (median(v), last)
}

/// CPU: sgemm per layer (matrixmultiply, one thread) plus bias and activation.
fn cpu_sgemm_mlp(spec: &MlpSpec, w: &MlpWeights, x: &[f32], n: usize) -> Vec<f32> {
    let mut v = x.to_vec();
    for (s, (wl, bl)) in spec.layers().iter().zip(&w.layers) {
        let mut y = vec![0f32; n * s.m];
        // SAFETY: strides describe the row-major shapes of the slices.
        unsafe {
            matrixmultiply::sgemm(
                n,
                s.k,
                s.m,
                1.0,
                v.as_ptr(),
                s.k as isize,
                1,
                wl.as_ptr(),
                1,
                s.k as isize,
                0.0,
                y.as_mut_ptr(),
                s.m as isize,
                1,
            )
        };
        for r in 0..n {
            for i in 0..s.m {
                y[r * s.m + i] = s.act.apply(y[r * s.m + i] + bl[i]);
            }
        }
        v = y;
    }
    v
}

fn seeded(len: usize, seed: u64) -> Vec<f32> {
    let mut s = nbf::hash::Lcg(seed);
    (0..len)
        .map(|_| (s.unit() as f32 * 2.0 - 1.0) * 0.5)
        .collect()
}

struct Report(Vec<String>);
impl Report {
    fn line(&mut self, s: String) {
        eprintln!("{s}");
        self.0.push(s);
    }
}

fn bench_pixels(c: &mut Criterion, ctx: &Context, spec: &MlpSpec, n: usize, rep: &mut Report) {
    let p = Precision::select(ctx.caps(), None).expect("precision");
    let weights = MlpWeights::random(spec, 7);
    let win = spec.input_width();
    let lw = spec.inputs[0];
    let x = seeded(n * win, 1);
    let fused = FusedMlp::new(ctx, spec, &weights, p, false).expect("fused");
    let split = FusedMlp::new(ctx, spec, &weights, p, true).expect("split");
    let xr = Rows::upload(ctx, "x", &x, n, win, p).expect("x");
    let per_row: Vec<f32> = (0..n)
        .flat_map(|r| x[r * win + lw..(r + 1) * win].to_vec())
        .collect();
    let xt = Rows::upload(ctx, "x-per-pixel", &per_row, n, win - lw, p).expect("xt");
    let zl = Rows::upload(ctx, "z_light", &x[..lw], 1, lw, Precision::F32).expect("zl");
    let y = Rows::new(ctx, "y", n, spec.output, p).expect("y");
    let layers: Vec<Dense> = spec
        .layers()
        .iter()
        .zip(&weights.layers)
        .map(|(s, (w, b))| Dense::new(ctx, *s, w, b, p).expect("dense"))
        .collect();
    let acts: Vec<Rows> = spec.widths()[1..]
        .iter()
        .map(|&m| Rows::new(ctx, "act", n, m, p).expect("act"))
        .collect();
    let run_fused = |r: &mut nbf::vk::Recorder<'_>| fused.record(r, &xr, &y, Items::All);
    let run_split = |r: &mut nbf::vk::Recorder<'_>| {
        split.record_light(r, &zl)?;
        split.record(r, &xt, &y, Items::All)
    };
    let run_layers = |r: &mut nbf::vk::Recorder<'_>| {
        for (i, l) in layers.iter().enumerate() {
            if i > 0 {
                r.compute_barrier();
            }
            l.record(r, if i == 0 { &xr } else { &acts[i - 1] }, &acts[i])?;
        }
        Ok(())
    };
    let (t_fused, _) = gpu_ms(ctx, &run_fused);
    let (t_split, prof_split) = gpu_ms(ctx, &run_split);
    let (t_layers, _) = gpu_ms(ctx, &run_layers);
    // CPU: scalar reference on a subset (it is slow), sgemm chain on all rows.
    let sub = n.min(512);
    let t0 = Instant::now();
    std::hint::black_box(reference::mlp(spec, &weights, &x[..sub * win], sub, |v| v));
    let t_ref = t0.elapsed().as_secs_f64() * 1e3 * n as f64 / sub as f64;
    let t0 = Instant::now();
    std::hint::black_box(cpu_sgemm_mlp(spec, &weights, &x, n));
    let t_sgemm = t0.elapsed().as_secs_f64() * 1e3;
    let gflop = 2.0 * spec.macs() as f64 * n as f64 * 1e-9;
    rep.line(format!(
        "\n== {} MLP {:?}, {n} rows, {:.2} GFLOP, {} ==",
        spec.name,
        spec.widths(),
        gflop,
        fused.name()
    ));
    rep.line(format!(
        "  fused, no split        {t_fused:9.1} ms GPU  {:7.1} ns/row  {:5.1} GFLOP/s",
        t_fused * 1e6 / n as f64,
        gflop / t_fused * 1e3
    ));
    rep.line(format!(
        "  fused, first-layer split {t_split:7.1} ms GPU  {:7.1} ns/row  (light term {:.3} ms)",
        t_split * 1e6 / n as f64,
        prof_split.dispatches[0].ns * 1e-6
    ));
    rep.line(format!(
        "  layer by layer         {t_layers:9.1} ms GPU  {:7.1} ns/row",
        t_layers * 1e6 / n as f64
    ));
    // Per layer: each layer alone, its own submission.
    for (i, s) in spec.layers().iter().enumerate() {
        let input = if i == 0 { &xr } else { &acts[i - 1] };
        let (ms, prof) = gpu_ms(ctx, &|r| layers[i].record(r, input, &acts[i]));
        let lf = 2.0 * (s.k * s.m) as f64 * n as f64 * 1e-9;
        rep.line(format!(
            "    layer {i}: {:>4} -> {:<4} {ms:9.1} ms  {:5.1} GFLOP/s  ({} dispatch(es))",
            s.k,
            s.m,
            lf / ms * 1e3,
            prof.dispatches.len()
        ));
    }
    rep.line(format!(
        "  CPU scalar reference   {t_ref:9.1} ms (from {sub} rows)"
    ));
    rep.line(format!("  CPU sgemm chain (1 thread) {t_sgemm:5.1} ms"));
    rep.line(format!(
        "  ratios: layer-by-layer / fused = {:.2}x, no split / split = {:.2}x, CPU reference / fused split = {:.1}x, sgemm / fused split = {:.2}x",
        t_layers / t_fused,
        t_fused / t_split,
        t_ref / t_split,
        t_sgemm / t_split
    ));
    variant_lines(ctx, spec, &weights, p, &zl, &xt, &x, n, rep);
    let mut g = c.benchmark_group(format!("{}_{n}", spec.name));
    g.sample_size(10);
    g.bench_function("fused_split", |b| {
        b.iter(|| ctx.run(run_split).expect("run"))
    });
    g.bench_function("fused", |b| b.iter(|| ctx.run(run_fused).expect("run")));
    g.bench_function("layer_by_layer", |b| {
        b.iter(|| ctx.run(run_layers).expect("run"))
    });
    g.finish();
}

/// Every MLP kernel shape the device can run on the same rows (first-layer
/// split, as the renderer runs it), side by side: time, ratio to the
/// device's choice, and the largest error against the scalar reference on
/// the first rows (the figure that checks a kernel on a device the tests
/// never see).
#[allow(clippy::too_many_arguments)]
fn variant_lines(
    ctx: &Context,
    spec: &MlpSpec,
    weights: &MlpWeights,
    p: Precision,
    zl: &Rows,
    xt: &Rows,
    x: &[f32],
    n: usize,
    rep: &mut Report,
) {
    let sub = n.min(256);
    let (win, lw) = (spec.input_width(), spec.inputs[0]);
    // The split runs every row with row 0's light segment (z_light).
    let mut xs = x[..sub * win].to_vec();
    for r in 1..sub {
        xs.copy_within(0..lw, r * win);
    }
    let want = reference::mlp(spec, weights, &xs, sub, |v| p.round(v));
    let y = Rows::new(ctx, "y-variant", n, spec.output, p).expect("y");
    let chosen = MlpVariant::for_device(ctx.caps());
    let mut rows: Vec<(String, f64, f64)> = Vec::new();
    let mut t_chosen = None;
    for v in MlpVariant::ALL {
        if let Some(why) = v.unsupported_reason(ctx.caps()) {
            rep.line(format!(
                "  variant {:<12} not on this device: {why}",
                v.name()
            ));
            continue;
        }
        let net = FusedMlp::with_variant(ctx, spec, weights, p, true, v).expect("variant");
        if net.variant() != v {
            rep.line(format!(
                "  variant {:<12} does not take this network here: runs as {}",
                v.name(),
                net.variant().name()
            ));
            continue;
        }
        let run = |r: &mut nbf::vk::Recorder<'_>| {
            net.record_light(r, zl)?;
            net.record(r, xt, &y, Items::All)
        };
        let (t, _) = gpu_ms(ctx, &run);
        let got = y.read(ctx).expect("read");
        let err = want
            .iter()
            .zip(&got)
            .map(|(w, g)| ((w - g).abs() / w.abs().max(1.0)) as f64)
            .fold(0.0, f64::max);
        if v == chosen {
            t_chosen = Some(t);
        }
        rows.push((format!("{} ({})", v.name(), net.name()), t, err));
    }
    let base = t_chosen.unwrap_or(rows.first().map_or(1.0, |r| r.1));
    let gflop = 2.0 * spec.macs() as f64 * n as f64 * 1e-9;
    for (name, t, err) in rows {
        rep.line(format!(
            "  variant {name:<34} {t:9.2} ms GPU  {:8.2} ns/row  {:6.1} GFLOP/s  {:5.2}x of {}  max rel err {err:.1e}",
            t * 1e6 / n as f64,
            gflop / t * 1e3,
            base / t,
            chosen.name()
        ));
    }
}

fn bench_rotation(c: &mut Criterion, ctx: &Context, spec: &MlpSpec, rep: &mut Report) {
    let p = Precision::select(ctx.caps(), None).expect("precision");
    let weights = MlpWeights::random(spec, 8);
    let net = FusedMlp::new(ctx, spec, &weights, p, false).expect("rotation");
    let win = spec.input_width();
    rep.line(format!(
        "\n== rotation MLP {:?}, {} ==",
        spec.widths(),
        net.name()
    ));
    let mut g = c.benchmark_group("rotation");
    g.sample_size(10);
    for lights in [1usize, 1024] {
        let x = seeded(lights * win, 3);
        let xr = Rows::upload(ctx, "z+r6", &x, lights, win, p).expect("x");
        let y = Rows::new(ctx, "z'", lights, spec.output, p).expect("y");
        let run = |r: &mut nbf::vk::Recorder<'_>| net.record(r, &xr, &y, Items::All);
        let (t, _) = gpu_ms(ctx, &run);
        let t0 = Instant::now();
        std::hint::black_box(reference::mlp(spec, &weights, &x, lights, |v| v));
        let t_ref = t0.elapsed().as_secs_f64() * 1e3;
        rep.line(format!(
            "  {lights:5} light(s): {t:8.3} ms GPU ({:.1} us/light), CPU reference {t_ref:8.3} ms, ratio CPU/GPU {:.2}x",
            t * 1e3 / lights as f64,
            t_ref / t
        ));
        g.bench_function(format!("{lights}_lights"), |b| {
            b.iter(|| ctx.run(run).expect("run"))
        });
        // Every kernel shape the device can run, for these lights.
        for v in MlpVariant::ALL {
            if v.unsupported_reason(ctx.caps()).is_some() {
                continue;
            }
            let other = FusedMlp::with_variant(ctx, spec, &weights, p, false, v).expect("variant");
            let run = |r: &mut nbf::vk::Recorder<'_>| other.record(r, &xr, &y, Items::All);
            let (tv, _) = gpu_ms(ctx, &run);
            rep.line(format!(
                "    variant {:<12} {tv:8.3} ms GPU  {:5.2}x of {} ({}{})",
                v.name(),
                t / tv,
                net.variant().name(),
                other.name(),
                if other.variant() == v {
                    String::new()
                } else {
                    format!(", runs as {}", other.variant().name())
                }
            ));
        }
    }
    g.finish();
}

fn bench(c: &mut Criterion) {
    let ctx = Context::new(&ContextOptions::default()).expect("Vulkan device");
    let mut rep = Report(Vec::new());
    rep.line(format!(
        "device: {} ({})",
        ctx.caps().device_name,
        ctx.caps().driver
    ));
    let net = NetSpec::default();
    let n = std::env::var("NBF_BENCH_ROWS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(65536);
    bench_pixels(c, &ctx, &net.dpi, n, &mut rep);
    bench_pixels(c, &ctx, &net.tpi, n, &mut rep);
    bench_rotation(c, &ctx, &net.rotation, &mut rep);
    println!("\n{}", rep.0.join("\n"));
}

criterion_group!(benches, bench);
criterion_main!(benches);
