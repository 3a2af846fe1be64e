//! Resource hygiene, alone in its test binary so that the
//! process's resident memory is this test's: contexts created and dropped
//! 100 times leak no Vulkan object and do not grow the process.
mod common;
mod kernels_once;

use kernels_once::every_kernel;
use nbf::kernels::{Precision, Rows};
use nbf::nn::models::Models;
use nbf::sphere::builtin_sky;
use nbf::vk::{Context, ContextOptions};

fn rss_bytes() -> u64 {
    let s = std::fs::read_to_string("/proc/self/statm").unwrap_or_default();
    let pages: u64 = s
        .split_whitespace()
        .nth(1)
        .and_then(|x| x.parse().ok())
        .unwrap_or(0);
    pages * 4096
}

/// A small dense layer and a round trip (what most cycles run).
fn one_dense(ctx: &Context) -> Vec<f32> {
    use nbf::kernels::dense::{Activation, Dense, DenseShape};
    let shape = DenseShape {
        k: 8,
        m: 5,
        act: Activation::Relu,
    };
    let w: Vec<f32> = (0..40).map(|i| (i as f32 * 0.37).sin()).collect();
    let d = Dense::new(ctx, shape, &w, &[0.1; 5], Precision::F32).unwrap();
    let x = Rows::upload(ctx, "x", &vec![0.5; 13 * 8], 13, 8, Precision::F32).unwrap();
    let y = Rows::new(ctx, "y", 13, 5, Precision::F32).unwrap();
    d.run(ctx, &x, &y).unwrap();
    y.read(ctx).unwrap()
}

#[test]
fn contexts_created_and_dropped_100_times_leak_nothing() {
    let m = Models::shipped().unwrap();
    let light = builtin_sky(m.spec.encoder.map_size);
    let cache = tempfile::tempdir().unwrap();
    let runs: usize = std::env::var("NBF_HYGIENE_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(100);
    let mut base = 0;
    let mut reference: Option<Vec<Vec<[f32; 3]>>> = None;
    let mut dense_ref: Option<Vec<f32>> = None;
    let t = std::time::Instant::now();
    for i in 0..runs {
        let ctx = common::ctx_with(ContextOptions {
            pipeline_cache_dir: Some(cache.path().to_path_buf()),
            ..Default::default()
        });
        let log = ctx.validation_log();
        let p = Precision::select(ctx.caps(), None).unwrap();
        // Every kernel family in every tenth context (lavapipe compiles each
        // pipeline anew per context: ~2 s), a dense layer in the others.
        if i % 10 == 0 {
            let frames = every_kernel(&ctx, &m, &light, p);
            match &reference {
                None => reference = Some(frames),
                Some(r) => assert_eq!(&frames, r, "run {i}: another context, the same frames"),
            }
        }
        let y = one_dense(&ctx);
        match &dense_ref {
            None => dense_ref = Some(y),
            Some(r) => assert_eq!(&y, r),
        }
        drop(ctx);
        // Reports made while the device was destroyed (undestroyed objects) count too.
        assert_eq!(
            (log.errors(), log.warnings()),
            (0, 0),
            "run {i}:\n{}",
            log.messages().join("\n")
        );
        // The allocator, the drivers and the caches settle in the first runs.
        if i == 10.min(runs - 1) {
            base = rss_bytes();
        }
    }
    let grown = rss_bytes().saturating_sub(base);
    let per = grown as f64 / (runs.saturating_sub(11).max(1)) as f64;
    println!(
        "{runs} contexts in {:.1} s; resident memory grew {:.1} MiB after run 11 ({:.0} KiB per context)",
        t.elapsed().as_secs_f64(),
        grown as f64 / (1 << 20) as f64,
        per / 1024.0
    );
    // No Vulkan object outlives its context (the layer says so above). What
    // the process keeps is the driver's: lavapipe's JIT keeps ~60 KiB per
    // context and compiled pipeline without validation, ~140 KiB with it
    // (examples measured a dense layer alone), ~2 MiB for a context that
    // compiled every kernel. One context's device buffers for this work
    // are ~40 MiB: a buffer leak would pass the bound within a few runs.
    assert!(per < (1 << 20) as f64, "grew {per:.0} bytes per context");
}
