//! nbf's network inside an engine's own shaders: the engine's deferred
//! lighting — a compute shader, and the fragment shader of a full-screen
//! pass in a render pass — reads its G-buffer and calls `nbf_shade` from
//! `glsl/include/nbf_shade.glsl` per pixel. nbf records only the light's
//! work (encoding, rotation, the first layer's light term); the per-pixel
//! network runs in the engine's shaders, on the engine's latent buffer.
//!
//! `cargo run --release --example own_shader` renders the built-in box at
//! 48×48 under the built-in sky, unrotated and turned 40°, checks both
//! shaders' images against nbf's own renderer on the same pixels, and
//! writes out/own_shader.png (per frame: compute | fragment | nbf). The
//! Khronos validation layer with synchronization validation is on; any
//! message fails the run.

use ash::vk;
use nbf::kernels::encoder::Encoder;
use nbf::render::shading::to_image;
use nbf::shade::ShaderNet;
use nbf::sphere::builtin_sky;
use nbf::sphere::rotation::{axis_angle, to_r6};
use nbf::{App, Models, NeuralShading, Precision, PrecomputeOptions, Scene};

#[path = "common/engine.rs"]
mod engine;
#[path = "own_shader/pass.rs"]
mod pass;
use engine::Engine;
use pass::{Frame, LightingPass};

type Failure = Box<dyn std::error::Error>;

const SIZE: (u32, u32) = (48, 48);

fn main() -> Result<(), Failure> {
    engine::run_with(vk::QueueFlags::COMPUTE | vk::QueueFlags::GRAPHICS, run)
}

fn run(engine: &Engine) -> Result<(), Failure> {
    // ---- load time: the scene's latents, nbf's light path, the engine's pass
    let ctx = engine.nbf_context()?;
    let p = Precision::select(ctx.caps(), None)?;
    let models = Models::shipped()?;
    let scene = Scene::open("builtin:box")?;
    let encoder = Encoder::new(&ctx, &models.spec.encoder, models.pixel_encoder(), p)?;
    let opts = PrecomputeOptions {
        width: SIZE.0,
        height: SIZE.1,
        target: App::Dpi,
        batch: 256,
    };
    let (latents, _) = nbf::precompute::precompute(&ctx, &scene, &encoder, &opts, |_, _, _| {})?;
    // nbf's standalone renderer keeps the light's path (and is the
    // reference the engine's images are checked against).
    let mut shading = NeuralShading::new(&ctx, &models, &latents, p)?;
    let net = ShaderNet::for_app(&ctx, &models, App::Dpi, p)?;
    let mut rows = vec![u32::MAX; (SIZE.0 * SIZE.1) as usize];
    for (row, &px) in latents.index.iter().enumerate() {
        rows[px as usize] = row as u32;
    }
    let pass = LightingPass::new(&ctx, &net, &pass::shaders(p), SIZE, &rows, &latents.data)?;
    shading
        .light_mut()
        .upload(&ctx, &builtin_sky(models.spec.encoder.map_size))?;
    // A command buffer of the engine's pool, freed below.
    let cmd = engine.command_buffer()?;
    let mut tiles = Vec::new();
    for (f, turn) in [None, Some(40.0f32)].into_iter().enumerate() {
        let r6 = turn.map(|deg| to_r6(&axis_angle([0.0, 0.0, 1.0], deg.to_radians())));
        // SAFETY: `cmd` is idle (the last frame was waited on).
        unsafe { frame(engine, cmd, &ctx, &mut shading, &net, &pass, r6)? };
        let [computed, fragment] = pass.read()?;
        let (rgb, _) = shading.frame(&ctx, r6)?;
        let own = to_image(SIZE.0, SIZE.1, &latents.index, &rgb);
        let diff = |img: &[[f32; 4]]| {
            img.iter()
                .zip(&own.rgb)
                .flat_map(|(a, b)| (0..3).map(move |c| (a[c] - b[c]).abs() / b[c].abs().max(1e-3)))
                .fold(0f32, f32::max)
        };
        let (dc, df) = (diff(&computed), diff(&fragment));
        if let Some([c, fr]) = pass.times_ms()? {
            println!(
                "frame {f}: the engine's compute pass {c:.2} ms, its render pass {fr:.2} ms (device)"
            );
        }
        println!(
            "frame {f}{}: {} pixels shaded in the engine's compute and fragment shaders; largest relative difference to nbf's renderer {dc:.2e} (compute), {df:.2e} (fragment)",
            turn.map_or(String::new(), |d| format!(" (light turned {d}°)")),
            latents.index.len()
        );
        // fp16 outputs: two renderings of one network agree to a few fp16
        // ulps (2^-10 relative each); more means the shader computes
        // something else.
        if dc > 4e-3 || df > 4e-3 {
            return Err(
                format!("frame {f}: the engine's images differ from nbf's renderer").into(),
            );
        }
        tiles.extend([rgb_of(&computed), rgb_of(&fragment), own.rgb]);
    }
    // SAFETY: the work is complete.
    unsafe { engine.device.free_command_buffers(engine.pool, &[cmd]) };
    let img = strip(&tiles);
    std::fs::create_dir_all("out")?;
    nbf::render::output::write_png(
        std::path::Path::new("out/own_shader.png"),
        &img,
        nbf::render::output::auto_exposure(&img),
    )?;
    println!(
        "wrote out/own_shader.png (per frame: compute | fragment | nbf); the engine's latents {} bytes",
        pass.latent_bytes()
    );
    Ok(())
}

/// One frame in the engine's command buffer: nbf records the light's work
/// and the light term, the engine its lighting pass; submit and wait.
unsafe fn frame(
    engine: &Engine,
    cmd: vk::CommandBuffer,
    ctx: &nbf::Context,
    shading: &mut NeuralShading,
    net: &ShaderNet,
    pass: &LightingPass<'_>,
    r6: Option<[f32; 6]>,
) -> Result<(), Failure> {
    let device = &engine.device;
    let readers = vk::PipelineStageFlags::COMPUTE_SHADER | vk::PipelineStageFlags::FRAGMENT_SHADER;
    // SAFETY: `cmd` is idle, of a pool that allows resets; everything it
    // uses lives until the fence says the work is done.
    unsafe {
        device.reset_command_buffer(cmd, vk::CommandBufferResetFlags::empty())?;
        device.begin_command_buffer(cmd, &vk::CommandBufferBeginInfo::default())?;
        let mut rec = ctx.recorder(cmd, false);
        shading.light_mut().record(&mut rec, r6)?;
        net.record_light_term(&mut rec, shading.light(), readers)?;
        // nbf's recording holds objects the command buffer uses (texel
        // buffer views): it lives until the work is done.
        let recording = rec.finish();
        let s = shading.light_scale().map(|x| x as f32);
        pass.record(
            cmd,
            &Frame {
                light_scale: [s[0], s[1], s[2], 0.0],
                background: [0.0; 4],
            },
        );
        device.end_command_buffer(cmd)?;
        engine.submit_and_wait(cmd)?;
        drop(recording);
    }
    Ok(())
}

fn rgb_of(img: &[[f32; 4]]) -> Vec<[f32; 3]> {
    img.iter().map(|v| [v[0], v[1], v[2]]).collect()
}

/// The tiles side by side.
fn strip(tiles: &[Vec<[f32; 3]>]) -> nbf::metrics::Image {
    let (w, h) = (SIZE.0 as usize, SIZE.1 as usize);
    let mut img = nbf::metrics::Image::new(w * tiles.len(), h);
    for (k, t) in tiles.iter().enumerate() {
        for y in 0..h {
            for x in 0..w {
                img.rgb[y * w * tiles.len() + k * w + x] = t[y * w + x];
            }
        }
    }
    img
}
