//! Resource hygiene, device limits and concurrency: contexts
//! created and dropped 100 times running every kernel family leak nothing
//! (the validation layer reports undestroyed objects when the device is
//! destroyed) and the process does not grow; the whole render path under
//! tiny device limits and without 16-bit storage equals the normal frame;
//! an allocation the device cannot make is an error and frees what it took;
//! two contexts render at once on two threads and agree.
mod common;
mod kernels_once;

use kernels_once::every_kernel;

use nbf::kernels::encoder::Encoder;
use nbf::kernels::{Precision, Rows};
use nbf::nn::models::Models;
use nbf::render::shading::NeuralShading;
use nbf::sphere::builtin_sky;
use nbf::vk::{Context, ContextOptions, LimitsOverride};

#[test]
fn the_render_path_under_tiny_limits_and_without_fp16_equals_the_normal_frame() {
    let m = Models::shipped().unwrap();
    let light = builtin_sky(m.spec.encoder.map_size);
    let normal_ctx = common::ctx();
    let want = every_kernel(&normal_ctx, &m, &light, Precision::F32);
    common::assert_clean(&normal_ctx);
    drop(normal_ctx);
    // Limits small enough that every launcher splits its work: 16 workgroups
    // per dimension, 4 MiB per storage binding (eight 128x128 fp32 maps:
    // the tracing passes clamp their batches to it; the largest net's fp32
    // weights, 1.8 MiB, must fit one binding), and the spec's minimum of
    // texel-buffer elements (65,536: the BVH is one texel buffer, refused
    // with a clear error beyond it — no storage-buffer fallback yet).
    let tiny = common::ctx_with(ContextOptions {
        limits_override: LimitsOverride {
            max_storage_buffer_range: Some(1 << 22),
            max_uniform_buffer_range: Some(1 << 12),
            max_texel_buffer_elements: Some(1 << 16),
            max_workgroup_count: Some([16, 16, 16]),
        },
        ..Default::default()
    });
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        every_kernel(&tiny, &m, &light, Precision::F32)
    })) {
        Ok(got) => {
            for (g, w) in got.iter().zip(&want) {
                for (a, b) in g.iter().zip(w) {
                    for c in 0..3 {
                        // Split dispatches sum in the same order per row: equal
                        // up to fp32 rounding of the split's partial products.
                        assert!(
                            (a[c] - b[c]).abs() <= 1e-5 * b[c].abs().max(1e-3),
                            "{a:?} vs {b:?}"
                        );
                    }
                }
            }
        }
        Err(_) => panic!("the render path failed under tiny limits (see above)"),
    }
    common::assert_clean(&tiny);
    drop(tiny);
    // A device without 16-bit storage: the fp32 variants, selected by default.
    let no16 = common::ctx_with(ContextOptions {
        no_fp16: true,
        ..Default::default()
    });
    let p = Precision::select(no16.caps(), None).unwrap();
    assert_eq!(p, Precision::F32);
    assert!(Precision::select(no16.caps(), Some(Precision::F16Storage)).is_err());
    let got = every_kernel(&no16, &m, &light, p);
    assert_eq!(got, want, "the same fp32 kernels");
    common::assert_clean(&no16);
}

#[test]
fn an_allocation_the_device_cannot_make_is_an_error() {
    let ctx = common::ctx();
    let before = ctx
        .allocator()
        .lock()
        .unwrap()
        .generate_report()
        .total_allocated_bytes;
    // 1 TiB: beyond any device's heap (lavapipe's is the machine's memory).
    let e = ctx.create_buffer("huge", 1 << 40).err().expect("refused");
    let msg = e.to_string();
    println!("{msg}");
    assert!(msg.contains("huge"), "{msg}");
    // Rows beyond maxStorageBufferRange per binding are fine to create (the
    // launchers split); beyond the heap they are an error too.
    assert!(Rows::new(&ctx, "huge rows", 1 << 37, 8, Precision::F32).is_err());
    let after = ctx
        .allocator()
        .lock()
        .unwrap()
        .generate_report()
        .total_allocated_bytes;
    assert_eq!(before, after, "nothing held by the failed allocations");
    // The context still works.
    let r = Rows::upload(&ctx, "small", &[1.0, 2.0, 3.0], 1, 3, Precision::F32).unwrap();
    assert_eq!(r.read(&ctx).unwrap(), [1.0, 2.0, 3.0]);
    common::assert_clean(&ctx);
}

#[test]
fn two_contexts_render_at_once_on_two_threads() {
    let m = std::sync::Arc::new(Models::shipped().unwrap());
    let light = std::sync::Arc::new(builtin_sky(m.spec.encoder.map_size));
    let one = {
        let ctx = common::ctx();
        let f = every_kernel(&ctx, &m, &light, Precision::F32);
        common::assert_clean(&ctx);
        f
    };
    let threads: Vec<_> = (0..2)
        .map(|_| {
            let (m, light) = (m.clone(), light.clone());
            std::thread::spawn(move || {
                let ctx = common::ctx();
                let mut last = Vec::new();
                for _ in 0..3 {
                    last = every_kernel(&ctx, &m, &light, Precision::F32);
                }
                common::assert_clean(&ctx);
                last
            })
        })
        .collect();
    for t in threads {
        assert_eq!(t.join().unwrap(), one, "no interference between contexts");
    }
    // One context shared by two threads (Context is Send + Sync; the queue
    // is locked per submission).
    let ctx = std::sync::Arc::new(common::ctx());
    let threads: Vec<_> = (0..2)
        .map(|_| {
            let (ctx, m, light) = (ctx.clone(), m.clone(), light.clone());
            std::thread::spawn(move || every_kernel(&ctx, &m, &light, Precision::F32))
        })
        .collect();
    for t in threads {
        assert_eq!(t.join().unwrap(), one, "one shared context, two threads");
    }
    common::assert_clean(&ctx);
}

/// What the kernel objects document about threads, checked by the compiler.
#[test]
fn thread_safety_is_what_the_docs_say() {
    fn send_sync<T: Send + Sync>() {}
    send_sync::<Context>();
    send_sync::<Rows>();
    send_sync::<Encoder>();
    send_sync::<nbf::kernels::mlp::FusedMlp>();
    send_sync::<nbf::kernels::dense::Dense>();
    send_sync::<nbf::kernels::baselines::ShDpi>();
    send_sync::<nbf::kernels::baselines::HaarDpi>();
    send_sync::<nbf::kernels::baselines::SgDpi>();
    send_sync::<nbf::kernels::baselines::HaarTpi>();
    send_sync::<nbf::kernels::baselines::SgTpi>();
    send_sync::<nbf::kernels::bvh::BvhTracer>();
    send_sync::<nbf::kernels::surface::CameraHits>();
    send_sync::<nbf::kernels::surface::SurfaceInterp>();
    send_sync::<NeuralShading>();
    send_sync::<nbf::render::surface::SurfaceShading>();
    send_sync::<nbf::render::baked::BakedScene>();
    send_sync::<nbf::shade::ShaderNet>();
}
