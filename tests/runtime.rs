//! The Vulkan runtime: device selection, validation, interface checks,
//! descriptor paths, fallbacks, the pipeline cache and profiling.
mod common;

use common::Rng;
use nbf::Error;
use nbf::kernels::dense::{Activation, Dense, DenseShape};
use nbf::kernels::{Precision, Rows, all_modules};
use nbf::vk::{Binding, Context, ContextOptions, KernelDesc, check_interface, raw};

fn small_dense(ctx: &Context, p: Precision) -> (Dense, Rows, Rows, Vec<f32>) {
    let mut rng = Rng::new(42);
    let shape = DenseShape {
        k: 24,
        m: 20,
        act: Activation::Relu,
    };
    let w: Vec<f32> = rng
        .vec(20 * 24, 0.4)
        .into_iter()
        .map(|v| p.round(v))
        .collect();
    let b: Vec<f32> = rng.vec(20, 0.1).into_iter().map(|v| p.round(v)).collect();
    let x: Vec<f32> = rng
        .vec(77 * 24, 1.0)
        .into_iter()
        .map(|v| p.round(v))
        .collect();
    let want = nbf::kernels::dense::reference(&x, 77, shape, &w, &b);
    let layer = Dense::new(ctx, shape, &w, &b, p).unwrap();
    let xr = Rows::upload(ctx, "x", &x, 77, 24, p).unwrap();
    let yr = Rows::new(ctx, "y", 77, 20, p).unwrap();
    (layer, xr, yr, want)
}

fn assert_close(got: &[f32], want: &[f32]) {
    // 24-term sums of O(1) values: fp16 output rounding (2^-11 relative) dominates.
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g - w).abs() <= 1e-3 * w.abs().max(1.0),
            "output {i}: {g} vs {w}"
        );
    }
}

#[test]
fn validation_layer_catches_a_real_error() {
    // The check that every other test relies on must be able to fail.
    let ctx = common::ctx();
    assert_eq!(ctx.validation().errors(), 0);
    let bad = raw::BufferCreateInfo::default()
        .size(0) // VUID-VkBufferCreateInfo-size-00912
        .usage(raw::BufferUsageFlags::STORAGE_BUFFER);
    // SAFETY: deliberately invalid create info, to provoke the validation layer;
    // a buffer that lavapipe creates anyway is destroyed at once.
    unsafe {
        if let Ok(b) = ctx.device().create_buffer(&bad, None) {
            ctx.device().destroy_buffer(b, None);
        }
    }
    assert!(
        ctx.validation().errors() >= 1,
        "the debug messenger did not count the error"
    );
    assert!(
        ctx.validation()
            .messages()
            .iter()
            .any(|m| m.contains("00912"))
    );
}

#[test]
fn every_shipped_module_matches_its_launcher() {
    let modules = all_modules();
    assert!(modules.len() >= 6);
    for d in &modules {
        check_interface(d).unwrap_or_else(|e| panic!("{e}"));
    }
}

#[test]
fn interface_mismatch_names_the_kernel() {
    let ctx = common::ctx();
    let good = nbf::kernels::dense::desc(
        Precision::F16Storage,
        nbf::kernels::dense::WeightBinding::Texel,
    );
    let wrong_push = KernelDesc {
        push_size: good.push_size + 4,
        ..good
    };
    let e = ctx
        .pipeline(&wrong_push, &[])
        .err()
        .expect("push size mismatch");
    assert!(
        matches!(&e, Error::KernelInterface { kernel, .. } if kernel == "dense_f16s"),
        "{e}"
    );
    assert!(e.to_string().contains("push constants"), "{e}");
    let wrong_kinds = KernelDesc {
        bindings: &[Binding::Storage; 4],
        ..good
    };
    let e = ctx
        .pipeline(&wrong_kinds, &[])
        .err()
        .expect("binding kinds mismatch");
    assert!(
        e.to_string().contains("dense_f16s") && e.to_string().contains("declares"),
        "{e}"
    );
    let too_few = KernelDesc {
        bindings: &[Binding::TexelRgba32Uint, Binding::Storage],
        ..good
    };
    assert!(ctx.pipeline(&too_few, &[]).is_err());
    let not_spirv = KernelDesc {
        spv: b"not spir-v at all",
        ..good
    };
    assert!(ctx.pipeline(&not_spirv, &[]).is_err());
    common::assert_clean(&ctx);
}

#[test]
fn device_selection_by_name_and_index() {
    let by_name = common::ctx_with(ContextOptions {
        device: Some("LLVMPIPE".into()),
        ..Default::default()
    });
    assert!(
        by_name
            .caps()
            .device_name
            .to_lowercase()
            .contains("llvmpipe")
    );
    let by_index = common::ctx_with(ContextOptions {
        device: Some("0".into()),
        ..Default::default()
    });
    assert!(!by_index.caps().device_name.is_empty());
    let e = Context::new(&ContextOptions {
        device: Some("no-such-gpu".into()),
        ..Default::default()
    })
    .err()
    .expect("unknown device");
    assert!(matches!(e, Error::DeviceNotFound { .. }), "{e}");
    assert!(
        e.to_string().contains("llvmpipe"),
        "the error lists the devices: {e}"
    );
    common::assert_clean(&by_name);
    common::assert_clean(&by_index);
}

#[test]
fn capabilities_on_lavapipe() {
    let ctx = common::ctx();
    let c = ctx.caps();
    assert!(c.is_cpu(), "tests run on lavapipe: {c:?}");
    assert!(c.storage_buffer_16bit && c.shader_float16);
    assert!(c.subgroup_size >= 1 && c.timestamps && c.unified_memory && c.push_descriptor);
    assert_eq!(Precision::select(c, None).unwrap(), Precision::F16Storage);
    assert!(c.limits.max_storage_buffer_range >= 1 << 27);
}

#[test]
fn descriptor_pool_path_without_push_descriptors() {
    let ctx = common::ctx_with(ContextOptions {
        no_push_descriptor: true,
        ..Default::default()
    });
    assert!(!ctx.caps().push_descriptor);
    let (layer, x, y, want) = small_dense(&ctx, Precision::F16Storage);
    for _ in 0..3 {
        layer.run(&ctx, &x, &y).unwrap();
    }
    assert_close(&y.read(&ctx).unwrap(), &want);
    common::assert_clean(&ctx);
}

#[test]
fn fp32_fallback_without_16bit_storage() {
    let ctx = common::ctx_with(ContextOptions {
        no_fp16: true,
        ..Default::default()
    });
    let c = ctx.caps();
    assert!(!c.storage_buffer_16bit && !c.shader_float16);
    assert_eq!(Precision::select(c, None).unwrap(), Precision::F32);
    assert!(Precision::select(c, Some(Precision::F16Arith)).is_err());
    assert!(Precision::select(c, Some(Precision::F16Storage)).is_err());
    let (layer, x, y, want) = small_dense(&ctx, Precision::F32);
    layer.run(&ctx, &x, &y).unwrap();
    assert_close(&y.read(&ctx).unwrap(), &want);
    common::assert_clean(&ctx);
}

#[test]
fn pipeline_cache_on_disk() {
    let dir = tempfile::tempdir().unwrap();
    let opts = ContextOptions {
        pipeline_cache_dir: Some(dir.path().to_path_buf()),
        ..Default::default()
    };
    {
        let ctx = common::ctx_with(opts.clone());
        let (layer, x, y, want) = small_dense(&ctx, Precision::F16Storage);
        layer.run(&ctx, &x, &y).unwrap();
        assert_close(&y.read(&ctx).unwrap(), &want);
        common::assert_clean(&ctx);
    }
    let files: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(files.len(), 1, "{files:?}");
    let name = files[0].file_name().unwrap().to_string_lossy().into_owned();
    assert!(
        name.starts_with("nbf-pipelines-") && name.ends_with(".bin"),
        "{name}"
    );
    assert!(std::fs::metadata(&files[0]).unwrap().len() >= 32);
    // A second context reads it; a corrupt one is ignored, not fatal.
    for corrupt in [false, true] {
        if corrupt {
            let mut bytes = std::fs::read(&files[0]).unwrap();
            bytes.truncate(40);
            bytes[20] ^= 0xff;
            std::fs::write(&files[0], bytes).unwrap();
        }
        let ctx = common::ctx_with(opts.clone());
        let (layer, x, y, want) = small_dense(&ctx, Precision::F16Storage);
        layer.run(&ctx, &x, &y).unwrap();
        assert_close(&y.read(&ctx).unwrap(), &want);
        common::assert_clean(&ctx);
    }
}

#[test]
fn profile_has_one_entry_per_dispatch() {
    let ctx = common::ctx();
    let (layer, x, y, _) = small_dense(&ctx, Precision::F16Storage);
    let prof = ctx
        .run(|rec| {
            layer.record(rec, &x, &y)?;
            rec.compute_barrier();
            layer.record(rec, &x, &y)
        })
        .unwrap();
    assert_eq!(prof.dispatches.len(), 2);
    assert!(
        prof.dispatches
            .iter()
            .all(|d| d.label == "dense_f16s" && d.ns > 0.0)
    );
    let s = prof.summary();
    assert_eq!(s.len(), 1);
    assert_eq!(s[0].count, 2);
    assert!(s[0].total_ns >= s[0].median_ns && s[0].median_ns >= s[0].min_ns);
    assert!(prof.to_string().contains("dense_f16s"));
    common::assert_clean(&ctx);
}

#[test]
fn contexts_on_two_threads() {
    let handles: Vec<_> = (0..2)
        .map(|_| {
            std::thread::spawn(|| {
                let ctx = common::ctx();
                let (layer, x, y, want) = small_dense(&ctx, Precision::F16Storage);
                for _ in 0..5 {
                    layer.run(&ctx, &x, &y).unwrap();
                }
                assert_close(&y.read(&ctx).unwrap(), &want);
                common::assert_clean(&ctx);
            })
        })
        .collect();
    for h in handles {
        h.join().unwrap();
    }
}

#[test]
fn create_and_drop_contexts() {
    for _ in 0..5 {
        let ctx = common::ctx();
        let (layer, x, y, want) = small_dense(&ctx, Precision::F16Storage);
        layer.run(&ctx, &x, &y).unwrap();
        assert_close(&y.read(&ctx).unwrap(), &want);
        common::assert_clean(&ctx);
    }
}

#[test]
fn staging_path_for_device_local_memory() {
    let ctx = common::ctx_with(ContextOptions {
        force_staging: true,
        ..Default::default()
    });
    let (layer, x, y, want) = small_dense(&ctx, Precision::F16Storage);
    layer.run(&ctx, &x, &y).unwrap();
    assert_close(&y.read(&ctx).unwrap(), &want);
    // Partial upload at an offset and typed round trips.
    let buf = ctx.create_buffer("bytes", 64).unwrap();
    ctx.upload(&buf, 0, &[0u32; 16]).unwrap();
    ctx.upload(&buf, 8, &[7u32, 8, 9]).unwrap();
    let back: Vec<u32> = ctx.download(&buf, 0, 6).unwrap();
    assert_eq!(back, [0, 0, 7, 8, 9, 0]);
    assert!(
        ctx.upload(&buf, 60, &[1u32, 2]).is_err(),
        "writes past the end are refused"
    );
    common::assert_clean(&ctx);
}
