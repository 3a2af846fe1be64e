//! Embedding nbf in an engine: the engine owns the Vulkan instance, device,
//! queue and command buffers; nbf wraps them with `Context::from_raw` and
//! opens a scene baked on its surface (`nbf bake --surface`) as a
//! `BakedScene`. Per frame the engine begins its command buffer, does its
//! own work, and nbf *records* the frame for the engine's camera and light
//! rotation into it — a light change and its frame in the same command
//! buffer, nothing read back to the host in between — then the engine
//! submits, waits and reads the image. The camera moves every frame.
//!
//! `cargo run --release --example embed -- [BAKED_DIR]` (writes
//! out/embed.png, one tile per frame). Without a folder the example makes
//! a surface scene of the built-in box from the shipped weights at load
//! time. The Khronos validation layer with synchronization validation is
//! on; any message fails the run.

use ash::vk;
use nbf::kernels::Precision;
use nbf::kernels::encoder::Encoder;
use nbf::metrics::Image;
use nbf::nn::models::Models;
use nbf::precompute::scene_key;
use nbf::precompute::surface::precompute_surface;
use nbf::precompute::surface_file::BakedSurface;
use nbf::render::baked::BakedScene;
use nbf::render::surface::ShadeMode;
use nbf::scene::surface::SurfacePoints;
use nbf::scene::{Camera, Scene};
use nbf::sphere::builtin_sky;
use nbf::sphere::rotation::{axis_angle, to_r6};
use nbf::vk::Context;

#[path = "common/engine.rs"]
mod engine;
use engine::Engine;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    engine::run_with(vk::QueueFlags::COMPUTE, frames)
}

/// Opens the scene twice (the engine's, and one nbf renders standalone to
/// check against) and runs the frames of a moving camera.
fn frames(engine: &Engine) -> Result<(), Box<dyn std::error::Error>> {
    // ---- nbf on the engine's device, set up at load time ----------------
    let ctx = engine.nbf_context()?;
    let p = Precision::select(ctx.caps(), None)?;
    let size = (64u32, 48u32);
    let folder = std::env::args().nth(1).map(std::path::PathBuf::from);
    let open = || -> Result<BakedScene, Box<dyn std::error::Error>> {
        Ok(match &folder {
            Some(dir) => BakedScene::open(&ctx, dir, size, p, ShadeMode::Points)?,
            None => box_scene(&ctx, size, p)?,
        })
    };
    let mut scene = open()?;
    let mut standalone = open()?;
    let n = Models::shipped()?.spec.encoder.map_size;
    let sky = builtin_sky(n);
    let mut dusk = sky.clone();
    for t in &mut dusk.rgb {
        *t = [t[0] * 1.4, t[1] * 0.8, t[2] * 0.5];
    }
    let framing = scene.camera();
    // A command buffer of the engine's pool, freed below.
    let cmd = engine.command_buffer()?;
    let count = 6;
    let mut tiles = Vec::new();
    for f in 0..count {
        // The engine's camera on a circle about the scene; the light set
        // before the first frame and changed before the fourth, turning
        // from the third frame on.
        let camera = orbit(&framing, f as f32 / count as f32);
        let light = match f {
            0 => Some(&sky),
            3 => Some(&dusk),
            _ => None,
        };
        let r6 =
            (f >= 2).then(|| to_r6(&axis_angle([0.0, 0.0, 1.0], (25.0 * f as f32).to_radians())));
        if let Some(l) = light {
            scene.set_light(&ctx, l)?;
            standalone.set_light(&ctx, l)?;
        }
        // SAFETY: `cmd` is idle (the last frame's fence was waited on).
        let profile = unsafe { engine_frame(engine, cmd, &ctx, &mut scene, &camera, r6)? };
        let embedded = scene.read_rgb(&ctx)?;
        ctx.run(|rec| standalone.record_frame(rec, &camera, r6))?;
        if embedded != standalone.read_rgb(&ctx)? {
            return Err(
                format!("frame {f}: the embedded frame differs from the standalone one").into(),
            );
        }
        println!(
            "frame {f}: camera at ({:.2}, {:.2}, {:.2}){}{}, {} dispatches in the engine's command buffer, {:.3} ms device",
            camera.eye.x,
            camera.eye.y,
            camera.eye.z,
            if light.is_some() { ", new light" } else { "" },
            if r6.is_some() { ", light turned" } else { "" },
            profile.dispatches.len(),
            profile.total_ns() * 1e-6
        );
        tiles.push(embedded);
    }
    let (points, triangles) = scene.size();
    std::fs::create_dir_all("out")?;
    let img = strip(&tiles, size);
    nbf::render::output::write_png(
        std::path::Path::new("out/embed.png"),
        &img,
        nbf::render::output::auto_exposure(&img),
    )?;
    println!(
        "{count} frames of a moving camera over {points} surface points ({triangles} triangles) at {}x{}, each equal to the standalone frame; wrote out/embed.png",
        size.0, size.1
    );
    // SAFETY: the work is complete.
    unsafe { engine.device.free_command_buffers(engine.pool, &[cmd]) };
    Ok(())
}

/// One frame in the engine's command buffer: the engine's own work (here:
/// clearing the image rows nbf overwrites) and the barrier nbf's contract
/// asks for, nbf's recording, the barrier to the engine's readers; submit
/// and wait.
unsafe fn engine_frame(
    engine: &Engine,
    cmd: vk::CommandBuffer,
    ctx: &Context,
    scene: &mut BakedScene,
    camera: &Camera,
    r6: Option<[f32; 6]>,
) -> Result<nbf::vk::Profile, Box<dyn std::error::Error>> {
    let device = &engine.device;
    // SAFETY: `cmd` is idle and of a pool that allows resets; the
    // recording lives until the fence says the work is done.
    unsafe {
        device.reset_command_buffer(cmd, vk::CommandBufferResetFlags::empty())?;
        device.begin_command_buffer(cmd, &vk::CommandBufferBeginInfo::default())?;
        let rgb = scene.rgb_rows();
        device.cmd_fill_buffer(cmd, rgb.buffer.raw(), 0, vk::WHOLE_SIZE, 0);
        barrier(
            device,
            cmd,
            (
                vk::PipelineStageFlags::TRANSFER,
                vk::AccessFlags::TRANSFER_WRITE,
            ),
            (
                vk::PipelineStageFlags::COMPUTE_SHADER,
                vk::AccessFlags::SHADER_READ | vk::AccessFlags::SHADER_WRITE,
            ),
        );
        let mut rec = ctx.recorder(cmd, true);
        scene.record_frame(&mut rec, camera, r6)?;
        let recording = rec.finish();
        barrier(
            device,
            cmd,
            (
                vk::PipelineStageFlags::COMPUTE_SHADER,
                vk::AccessFlags::SHADER_WRITE,
            ),
            (
                vk::PipelineStageFlags::HOST | vk::PipelineStageFlags::TRANSFER,
                vk::AccessFlags::HOST_READ | vk::AccessFlags::TRANSFER_READ,
            ),
        );
        device.end_command_buffer(cmd)?;
        engine.submit_and_wait(cmd)?;
        Ok(recording.profile()?)
    }
}

/// The built-in box as a surface scene from the shipped weights, traced at
/// load time (what `nbf bake --surface` writes, without the bake).
fn box_scene(
    ctx: &Context,
    size: (u32, u32),
    p: Precision,
) -> Result<BakedScene, Box<dyn std::error::Error>> {
    let models = Models::shipped()?;
    let scene = Scene::open("builtin:box")?;
    let surface = SurfacePoints::tessellate(&scene, Some(1.0))?;
    let encoder = Encoder::new(ctx, &models.spec.encoder, models.pixel_encoder(), p)?;
    let (latents, _) = precompute_surface(
        ctx,
        &scene,
        &surface,
        &encoder,
        64,
        Vec::new(),
        |_, _, _, _| Ok(()),
    )?;
    let baked = BakedSurface {
        scene_key: scene_key(&scene),
        camera: scene.camera,
        surface,
        latents,
    };
    Ok(BakedScene::new(
        ctx,
        &models,
        &baked,
        size,
        p,
        ShadeMode::Points,
    )?)
}

/// `framing` turned about the vertical through its target by `turn` of a
/// full circle.
fn orbit(framing: &Camera, turn: f32) -> Camera {
    let a = turn * std::f32::consts::TAU;
    let d = framing.eye - framing.target;
    let (s, c) = a.sin_cos();
    Camera {
        eye: framing.target + glam::Vec3::new(c * d.x - s * d.y, s * d.x + c * d.y, d.z),
        ..*framing
    }
}

/// One memory barrier in the engine's command buffer.
unsafe fn barrier(
    device: &ash::Device,
    cmd: vk::CommandBuffer,
    (src_stage, src): (vk::PipelineStageFlags, vk::AccessFlags),
    (dst_stage, dst): (vk::PipelineStageFlags, vk::AccessFlags),
) {
    let mb = [vk::MemoryBarrier::default()
        .src_access_mask(src)
        .dst_access_mask(dst)];
    // SAFETY: cmd is recording (the caller's contract).
    unsafe {
        device.cmd_pipeline_barrier(
            cmd,
            src_stage,
            dst_stage,
            vk::DependencyFlags::empty(),
            &mb,
            &[],
            &[],
        )
    };
}

/// The frames side by side.
fn strip(tiles: &[Vec<[f32; 3]>], (w, h): (u32, u32)) -> Image {
    let (w, h) = (w as usize, h as usize);
    let mut rgb = vec![[0f32; 3]; tiles.len() * w * h];
    for (k, t) in tiles.iter().enumerate() {
        for y in 0..h {
            for x in 0..w {
                rgb[y * w * tiles.len() + k * w + x] = t[y * w + x];
            }
        }
    }
    Image {
        width: w * tiles.len(),
        height: h,
        rgb,
    }
}
