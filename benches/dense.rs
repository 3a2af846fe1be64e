//! Dense layer N=65536, K=384, M=256 (12.9 GFLOP): the kernel on the Vulkan
//! device next to `matrixmultiply` sgemm on one CPU thread, in one run.
//!
//! Criterion's throughput is in FLOP ("elements" = floating-point ops), so
//! `thrpt` reads as GFLOP/s of wall time. Because lavapipe runs the kernel on
//! every CPU core, the bench also prints GFLOP/s per CPU-second (process CPU
//! time from getrusage), which is the figure comparable with a one-thread sgemm.
//!
//! Run: `cargo bench --bench dense` (on the best device: a discrete GPU first).

use std::time::Instant;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use nbf::kernels::dense::{Activation, Dense, DenseShape};
use nbf::kernels::{Precision, Rows};
use nbf::vk::{Context, ContextOptions};

const N: usize = 65536;
const K: usize = 384;
const M: usize = 256;
const FLOP: u64 = 2 * (N * K * M) as u64;

fn cpu_seconds() -> f64 {
    // SAFETY: getrusage fills the struct we pass.
    unsafe {
        let mut u: libc::rusage = std::mem::zeroed();
        libc::getrusage(libc::RUSAGE_SELF, &mut u);
        let t = |v: libc::timeval| v.tv_sec as f64 + v.tv_usec as f64 * 1e-6;
        t(u.ru_utime) + t(u.ru_stime)
    }
}

fn data(len: usize, seed: u32) -> Vec<f32> {
    (0..len)
        .map(|i| {
            let h = (i as u32)
                .wrapping_mul(2654435761)
                .wrapping_add(seed.wrapping_mul(40503));
            ((h >> 8) as f32 / (1u32 << 24) as f32 - 0.5) * 0.2
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let ctx = Context::new(&ContextOptions::default()).expect("Vulkan device");
    eprintln!("device: {} ({})", ctx.caps().device_name, ctx.caps().driver);
    let w = data(M * K, 1);
    let b = data(M, 2);
    let x = data(N * K, 3);
    let shape = DenseShape {
        k: K,
        m: M,
        act: Activation::Relu,
    };
    let mut g = c.benchmark_group(format!("dense_{N}x{K}x{M}"));
    g.sample_size(10).throughput(Throughput::Elements(FLOP));
    let mut lines = Vec::new();
    let variants: Vec<Precision> = match std::env::var("NBF_BENCH_PRECISION")
        .ok()
        .and_then(|s| Precision::parse(&s))
    {
        Some(p) => vec![p],
        None => vec![Precision::F16Storage, Precision::F32],
    };
    for p in variants {
        let layer = Dense::new(&ctx, shape, &w, &b, p).expect("layer");
        let xr = Rows::upload(&ctx, "x", &x, N, K, p).expect("x");
        let yr = Rows::new(&ctx, "y", N, M, p).expect("y");
        layer.run(&ctx, &xr, &yr).expect("warm-up");
        // CPU time and GPU timestamps over a few runs (outside criterion's loop).
        let reps = 5;
        let (c0, t0) = (cpu_seconds(), Instant::now());
        let mut gpu = Vec::new();
        for _ in 0..reps {
            gpu.push(layer.run(&ctx, &xr, &yr).expect("run").total_ns());
        }
        let (cpu, wall) = (cpu_seconds() - c0, t0.elapsed().as_secs_f64());
        gpu.sort_by(f64::total_cmp);
        lines.push(format!(
            "dense {:<4} device: {:6.2} GFLOP/s wall, {:6.2} GFLOP/s per CPU-second, median dispatch {:.1} ms",
            p.suffix(),
            FLOP as f64 * reps as f64 / wall * 1e-9,
            FLOP as f64 * reps as f64 / cpu * 1e-9,
            gpu[gpu.len() / 2] * 1e-6
        ));
        g.bench_function(format!("vulkan_{}", p.suffix()), |bch| {
            bch.iter(|| layer.run(&ctx, &xr, &yr).expect("run"))
        });
    }
    // matrixmultiply sgemm: Y[N][M] = X[N][K] * W^T (W is M x K row-major).
    let mut y = vec![0f32; N * M];
    let sgemm = |y: &mut [f32]| unsafe {
        // SAFETY: the strides describe the slices' row-major shapes.
        matrixmultiply::sgemm(
            N,
            K,
            M,
            1.0,
            x.as_ptr(),
            K as isize,
            1,
            w.as_ptr(),
            1,
            K as isize,
            0.0,
            y.as_mut_ptr(),
            M as isize,
            1,
        )
    };
    sgemm(&mut y);
    let reps = 5;
    let (c0, t0) = (cpu_seconds(), Instant::now());
    for _ in 0..reps {
        sgemm(&mut y);
    }
    let (cpu, wall) = (cpu_seconds() - c0, t0.elapsed().as_secs_f64());
    lines.push(format!(
        "matrixmultiply sgemm (CPU): {:6.2} GFLOP/s wall, {:6.2} GFLOP/s per CPU-second",
        FLOP as f64 * reps as f64 / wall * 1e-9,
        FLOP as f64 * reps as f64 / cpu * 1e-9
    ));
    g.bench_function("matrixmultiply_sgemm", |bch| bch.iter(|| sgemm(&mut y)));
    g.finish();
    println!(
        "\n== dense N={N} K={K} M={M} ({:.1} GFLOP per call) ==",
        FLOP as f64 * 1e-9
    );
    for l in lines {
        println!("{l}");
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
