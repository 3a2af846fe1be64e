//! Embedding: an engine owns the instance, device and command buffer; nbf
//! wraps them with `Context::from_raw` and only records.
mod common;

#[path = "../examples/common/engine.rs"]
#[allow(dead_code)]
mod engine;

use ash::vk;
use engine::Engine;
use nbf::kernels::dense::{self, Activation, Dense, DenseShape};
use nbf::kernels::{Precision, Rows};

#[test]
fn record_into_the_engines_command_buffer() {
    // SAFETY: the engine's objects (the examples' engine: instance with
    // validation and synchronization validation, device, pool, fence)
    // outlive nbf's, which drop at the end of the block.
    unsafe {
        let engine = Engine::create(vk::QueueFlags::COMPUTE).expect("the engine's device");
        {
            let device = &engine.device;
            let ctx = engine.nbf_context().unwrap();
            let p = Precision::select(ctx.caps(), None).unwrap();
            let mut rng = common::Rng::new(5);
            let shape = DenseShape {
                k: 40,
                m: 24,
                act: Activation::LeakyRelu(0.1),
            };
            let w: Vec<f32> = rng
                .vec(24 * 40, 0.3)
                .into_iter()
                .map(|v| p.round(v))
                .collect();
            let b: Vec<f32> = rng.vec(24, 0.1).into_iter().map(|v| p.round(v)).collect();
            let x: Vec<f32> = rng
                .vec(300 * 40, 1.0)
                .into_iter()
                .map(|v| p.round(v))
                .collect();
            let layer = Dense::new(&ctx, shape, &w, &b, p).unwrap();
            let xr = Rows::upload(&ctx, "x", &x, 300, 40, p).unwrap();
            let yr = Rows::new(&ctx, "y", 300, 24, p).unwrap();

            // The engine's own frame: its own command buffer, work and barriers.
            let cmd = engine.command_buffer().unwrap();
            device
                .begin_command_buffer(cmd, &vk::CommandBufferBeginInfo::default())
                .unwrap();
            // Engine work before nbf: clear y with a transfer (nbf overwrites it).
            device.cmd_fill_buffer(cmd, yr.buffer.raw(), 0, vk::WHOLE_SIZE, 0x7e00_7e00);
            let before = [vk::MemoryBarrier::default()
                .src_access_mask(vk::AccessFlags::TRANSFER_WRITE)
                .dst_access_mask(vk::AccessFlags::SHADER_WRITE | vk::AccessFlags::SHADER_READ)];
            device.cmd_pipeline_barrier(
                cmd,
                vk::PipelineStageFlags::TRANSFER,
                vk::PipelineStageFlags::COMPUTE_SHADER,
                vk::DependencyFlags::empty(),
                &before,
                &[],
                &[],
            );
            let mut rec = ctx.recorder(cmd, true);
            layer.record(&mut rec, &xr, &yr).unwrap();
            let recording = rec.finish();
            let after = [vk::MemoryBarrier::default()
                .src_access_mask(vk::AccessFlags::SHADER_WRITE)
                .dst_access_mask(vk::AccessFlags::HOST_READ)];
            device.cmd_pipeline_barrier(
                cmd,
                vk::PipelineStageFlags::COMPUTE_SHADER,
                vk::PipelineStageFlags::HOST,
                vk::DependencyFlags::empty(),
                &after,
                &[],
                &[],
            );
            device.end_command_buffer(cmd).unwrap();
            engine.submit_and_wait(cmd).unwrap();
            let prof = recording.profile().unwrap();
            assert_eq!(prof.dispatches.len(), 1);
            drop(recording);
            let got = yr.read(&ctx).unwrap();
            let want = dense::reference(&x, 300, shape, &w, &b);
            for (i, (g, r)) in got.iter().zip(&want).enumerate() {
                assert!(
                    (g - r).abs() <= 1e-3 * r.abs().max(1.0),
                    "output {i}: {g} vs {r}"
                );
            }
            device.free_command_buffers(engine.pool, &[cmd]);
            // nbf objects (and the context) drop here; the device stays the engine's.
        }
        engine.destroy();
    }
    assert_eq!(engine::messages(), 0, "validation messages (see stderr)");
}
