//! Per-pixel shading cost of every method on the same device, in one run:
//! the baselines' kernels (SH, wavelet and SG, DPI and TPI) next
//! to the neural DPI and TPI networks (fused, first-layer split), and each
//! kernel against its CPU version (one thread). Prints GPU times
//! (timestamps, median of 5), ns per pixel and ratios.
//!
//! Run: `cargo bench --bench baselines` (`NBF_BENCH_ROWS` pixels, default 65536)

use std::time::Instant;

use criterion::{Criterion, criterion_group, criterion_main};
use nbf::basis::{haar, sg, sh};
use nbf::kernels::baselines::{HaarDpi, HaarTpi, SgDpi, SgTpi, ShDpi, ShTpi};
use nbf::kernels::mlp::{FusedMlp, Items};
use nbf::kernels::{Precision, Rows};
use nbf::nn::{MlpSpec, MlpWeights, NetSpec};
use nbf::vk::{Context, ContextOptions, Recorder};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Median GPU time (ms) of 5 runs after a warm-up.
fn gpu_ms(ctx: &Context, f: &dyn Fn(&mut Recorder<'_>) -> nbf::Result<()>) -> f64 {
    ctx.run(f).expect("warm-up");
    median(
        (0..5)
            .map(|_| ctx.run(f).expect("run").total_ns() * 1e-6)
            .collect(),
    )
}

/// CPU time (ms) of `f` over `sub` pixels, scaled to `n`.
fn cpu_ms(n: usize, sub: usize, f: impl Fn(usize) -> [f64; 3]) -> f64 {
    let t0 = Instant::now();
    for i in 0..sub {
        std::hint::black_box(f(i));
    }
    t0.elapsed().as_secs_f64() * 1e3 * n as f64 / sub as f64
}

struct Rng(nbf::hash::Lcg);
impl Rng {
    fn sym(&mut self) -> f64 {
        self.0.unit() * 2.0 - 1.0
    }
}

fn sh_coeffs(rng: &mut Rng, c: usize) -> [Vec<f64>; 3] {
    [0, 1, 2].map(|_| {
        (0..c)
            .map(|k| {
                if k == 0 {
                    2.0
                } else {
                    rng.sym() / (1.0 + k as f64)
                }
            })
            .collect()
    })
}

fn sparse(rng: &mut Rng, n_map: usize, k: usize) -> haar::Sparse {
    let n2 = (n_map * n_map) as f64;
    let mut idx: Vec<u32> = (0..k)
        .map(|_| 1 + ((rng.sym() * 0.5 + 0.5) * (n2 - 2.0)) as u32)
        .collect();
    idx.sort_unstable();
    idx.dedup();
    haar::Sparse {
        n: n_map,
        scaling: 1.0,
        details: idx.into_iter().map(|i| (i, rng.sym())).collect(),
    }
}

fn lobes(rng: &mut Rng, j: usize, ch: usize) -> Vec<sg::Lobe> {
    (0..j)
        .map(|_| {
            let a = [rng.sym(), rng.sym(), rng.sym() + 1e-3];
            let n = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
            let mut amplitude = [0.0; 3];
            amplitude[ch] = 1.0 + rng.sym() * 0.5;
            sg::Lobe {
                axis: a.map(|v| v / n),
                sharpness: 0.5 * (rng.sym() * 3.0 + 3.0).exp(),
                amplitude,
            }
        })
        .collect()
}

struct Line {
    method: &'static str,
    storage: usize,
    gpu: f64,
    cpu: f64,
}

fn neural(ctx: &Context, spec: &MlpSpec, n: usize, p: Precision) -> f64 {
    let weights = MlpWeights::random(spec, 7);
    let net = FusedMlp::new(ctx, spec, &weights, p, true).expect("net");
    let lw = spec.inputs[0];
    let mut rng = Rng(nbf::hash::Lcg(5));
    let per: Vec<f32> = (0..n * (spec.input_width() - lw))
        .map(|_| rng.sym() as f32 * 0.5)
        .collect();
    let xt = Rows::upload(ctx, "x", &per, n, spec.input_width() - lw, p).expect("x");
    let zl: Vec<f32> = (0..lw).map(|_| rng.sym() as f32 * 0.5).collect();
    let zl = Rows::upload(ctx, "z_light", &zl, 1, lw, Precision::F32).expect("zl");
    let y = Rows::new(ctx, "y", n, spec.output, p).expect("y");
    gpu_ms(ctx, &|r| {
        net.record_light(r, &zl)?;
        net.record(r, &xt, &y, Items::All)
    })
}

fn bench(c: &mut Criterion) {
    let ctx = Context::new(&ContextOptions::default()).expect("Vulkan device");
    let p = Precision::select(ctx.caps(), None).expect("precision");
    let n: usize = std::env::var("NBF_BENCH_ROWS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(65536);
    let sub = n.min(2048);
    let mut rng = Rng(nbf::hash::Lcg(1));
    let y = Rows::new(&ctx, "y", n, 3, p).expect("y");
    let mut lines = Vec::new();
    let mut g = c.benchmark_group(format!("baselines_{n}"));
    g.sample_size(10);

    // SH, L = 7: 64 coefficients per channel.
    let shd = ShDpi::new(&ctx, 7, p).expect("sh_dpi");
    let light = sh_coeffs(&mut rng, 64);
    let px: Vec<_> = (0..n).map(|_| sh_coeffs(&mut rng, 64)).collect();
    shd.set_light(&ctx, &light).expect("light");
    let t = shd.upload_transport(&ctx, "t", &px).expect("t");
    let run = |r: &mut Recorder<'_>| shd.record(r, &t, &y);
    lines.push(Line {
        method: "SH DPI (L=7)",
        storage: 64,
        gpu: gpu_ms(&ctx, &run),
        cpu: cpu_ms(n, sub, |i| [0, 1, 2].map(|c| sh::dpi(&light[c], &px[i][c]))),
    });
    g.bench_function("sh_dpi", |b| b.iter(|| ctx.run(run).expect("run")));

    let mut sht = ShTpi::new(&ctx, 7, p).expect("sh_tpi");
    sht.set_light(&ctx, &light).expect("light");
    let brdf: Vec<_> = (0..n).map(|_| sh_coeffs(&mut rng, 64)).collect();
    let b = sht.upload_coefficients(&ctx, "b", &brdf).expect("b");
    let v = sht.upload_coefficients(&ctx, "v", &px).expect("v");
    let run = |r: &mut Recorder<'_>| sht.record(r, &v, &b, &y);
    let gaunt = sh::Gaunt::new(7);
    lines.push(Line {
        method: "SH TPI (L=7)",
        storage: 64,
        gpu: gpu_ms(&ctx, &run),
        cpu: cpu_ms(n, sub.min(256), |i| {
            [0, 1, 2].map(|c| gaunt.tpi(&light[c], &px[i][c], &brdf[i][c]))
        }),
    });
    g.bench_function("sh_tpi", |b| b.iter(|| ctx.run(run).expect("run")));

    // Haar, 128x128, scaling + 31 (value + index).
    let hd = HaarDpi::new(&ctx, 128, 31, p).expect("haar_dpi");
    let hl = [0, 1, 2].map(|_| sparse(&mut rng, 128, 31));
    let hp: Vec<[haar::Sparse; 3]> = (0..n)
        .map(|_| [0, 1, 2].map(|_| sparse(&mut rng, 128, 31)))
        .collect();
    hd.set_light(&ctx, &hl).expect("light");
    let ht = hd.upload_transport(&ctx, "t", &hp).expect("t");
    let run = |r: &mut Recorder<'_>| hd.record(r, &ht, &y);
    lines.push(Line {
        method: "wavelet DPI (1+31)",
        storage: 63,
        gpu: gpu_ms(&ctx, &run),
        cpu: cpu_ms(n, sub, |i| [0, 1, 2].map(|c| haar::dpi(&hl[c], &hp[i][c]))),
    });
    g.bench_function("haar_dpi", |b| b.iter(|| ctx.run(run).expect("run")));

    // Haar TPI: the same light, visibility = the DPI's transport, a second
    // sparse set as the BRDF (tripling theorem, binary searches).
    let htk = HaarTpi::new(&ctx, 128, 31, p).expect("haar_tpi");
    htk.set_light(&ctx, &hl).expect("light");
    let hb: Vec<[haar::Sparse; 3]> = (0..n)
        .map(|_| [0, 1, 2].map(|_| sparse(&mut rng, 128, 31)))
        .collect();
    let hv = htk.upload(&ctx, "v", &hp).expect("v");
    let hbb = htk.upload(&ctx, "b", &hb).expect("b");
    let run = |r: &mut Recorder<'_>| htk.record(r, &hv, &hbb, &y);
    lines.push(Line {
        method: "wavelet TPI (1+31)",
        storage: 63,
        gpu: gpu_ms(&ctx, &run),
        cpu: cpu_ms(n, sub.min(1024), |i| {
            [0, 1, 2].map(|c| haar::tpi(&hl[c], &hp[i][c], &hb[i][c]))
        }),
    });
    g.bench_function("haar_tpi", |b| b.iter(|| ctx.run(run).expect("run")));

    // SG, 16 lobes per channel for light and transport.
    let sd = SgDpi::new(&ctx, 16, 16, p).expect("sg_dpi");
    let sl = [0, 1, 2].map(|ch| lobes(&mut rng, 16, ch));
    let sp: Vec<[Vec<sg::Lobe>; 3]> = (0..n)
        .map(|_| [0, 1, 2].map(|ch| lobes(&mut rng, 16, ch)))
        .collect();
    sd.set_light(&ctx, &sl).expect("light");
    let st = sd.upload_transport(&ctx, "t", &sp).expect("t");
    let run = |r: &mut Recorder<'_>| sd.record(r, &st, &y);
    lines.push(Line {
        method: "SG DPI (16 lobes)",
        storage: 64,
        gpu: gpu_ms(&ctx, &run),
        cpu: cpu_ms(n, sub, |i| [0, 1, 2].map(|c| sg::dpi(&sl[c], &sp[i][c])[c])),
    });
    g.bench_function("sg_dpi", |b| b.iter(|| ctx.run(run).expect("run")));

    // SG TPI: 16 lobes each for light, visibility and BRDF (4,096 lobe
    // triples per channel).
    let stk = SgTpi::new(&ctx, 16, 16, p).expect("sg_tpi");
    stk.set_light(&ctx, &sl).expect("light");
    let sb: Vec<[Vec<sg::Lobe>; 3]> = (0..n)
        .map(|_| [0, 1, 2].map(|ch| lobes(&mut rng, 16, ch)))
        .collect();
    let sv = stk.upload_lobes(&ctx, "v", &sp).expect("v");
    let sbb = stk.upload_lobes(&ctx, "b", &sb).expect("b");
    let run = |r: &mut Recorder<'_>| stk.record(r, &sv, &sbb, &y);
    lines.push(Line {
        method: "SG TPI (16 lobes)",
        storage: 64,
        gpu: gpu_ms(&ctx, &run),
        cpu: cpu_ms(n, sub.min(64), |i| {
            [0, 1, 2].map(|c| sg::tpi(&sl[c], &sp[i][c], &sb[i][c])[c])
        }),
    });
    g.bench_function("sg_tpi", |b| b.iter(|| ctx.run(run).expect("run")));
    g.finish();

    let net = NetSpec::default();
    let t_dpi = neural(&ctx, &net.dpi, n, p);
    let t_tpi = neural(&ctx, &net.tpi, n, p);
    let mut out = vec![
        format!(
            "device: {} ({}), {n} pixels, precision {:?}",
            ctx.caps().device_name,
            ctx.caps().driver,
            p
        ),
        format!(
            "  {:<20} {:>9} {:>10} {:>9} {:>11} {:>9} {:>11}",
            "method", "floats/ch", "GPU ms", "ns/px", "CPU 1T ms", "CPU/GPU", "GPU/neural"
        ),
    ];
    for l in &lines {
        let neural = if l.method.contains("TPI") {
            t_tpi
        } else {
            t_dpi
        };
        out.push(format!(
            "  {:<20} {:>9} {:>10.2} {:>9.1} {:>11.1} {:>9.1} {:>11.3}",
            l.method,
            l.storage,
            l.gpu,
            l.gpu * 1e6 / n as f64,
            l.cpu,
            l.cpu / l.gpu,
            l.gpu / neural
        ));
    }
    for (m, t) in [("neural DPI (split)", t_dpi), ("neural TPI (split)", t_tpi)] {
        out.push(format!(
            "  {:<20} {:>9} {:>10.2} {:>9.1}",
            m,
            64,
            t,
            t * 1e6 / n as f64
        ));
    }
    println!("\n{}", out.join("\n"));
}

criterion_group!(benches, bench);
criterion_main!(benches);
