//! The network inside an engine's own shader (`glsl/include/nbf_shade.glsl`
//! called per pixel by `examples/own_shader`'s compute shader and by the
//! fragment shader of its full-screen render pass) against nbf's own fused
//! kernel (first-layer split, the device's kernel shape) on the same rows
//! and light: device time per pixel, median of 5 after a warm-up, and the
//! ratios, for the DPI and the TPI net with the shipped weights.
//!
//! Run: `cargo bench --bench own_shader` (`NBF_BENCH_ROWS`: pixels, a
//! multiple of 256; default 4096).

#[path = "../examples/own_shader/pass.rs"]
#[allow(dead_code)]
mod pass;

use half::f16;
use nbf::kernels::mlp::{FusedMlp, Items};
use nbf::kernels::{Precision, Rows};
use nbf::nn::{MlpSpec, MlpWeights};
use nbf::shade::ShaderNet;
use nbf::vk::{Context, ContextOptions};
use nbf::{App, Models};
use pass::{Frame, LightingPass};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn seeded(len: usize, seed: u64) -> Vec<f32> {
    let mut s = nbf::hash::Lcg(seed);
    (0..len)
        .map(|_| (s.unit() as f32 * 2.0 - 1.0) * 0.5)
        .collect()
}

/// The inputs of one net: its spec and weights, a light row and `n` rows
/// of latents (seeded).
struct Case<'m> {
    spec: &'m MlpSpec,
    weights: &'m MlpWeights,
    light: Rows,
    latents: Vec<f16>,
}

impl<'m> Case<'m> {
    fn new(ctx: &Context, models: &'m Models, app: App, n: usize) -> Case<'m> {
        let (spec, weights) = match app {
            App::Dpi => (&models.spec.dpi, &models.dpi),
            App::Tpi => (&models.spec.tpi, &models.tpi),
        };
        let lw = spec.inputs[0];
        let per = spec.input_width() - lw;
        let light =
            Rows::upload(ctx, "light", &seeded(lw, 3), 1, lw, Precision::F32).expect("light");
        let latents = seeded(n * per, 4).into_iter().map(f16::from_f32).collect();
        Case {
            spec,
            weights,
            light,
            latents,
        }
    }
}

/// nbf's own dispatch (first-layer split) over the rows: median device ms
/// of the per-row kernel.
fn own_kernel_ms(ctx: &Context, case: &Case<'_>, p: Precision, n: usize) -> f64 {
    let fused = FusedMlp::new(ctx, case.spec, case.weights, p, true).expect("fused");
    let lat32: Vec<f32> = case.latents.iter().map(|h| h.to_f32()).collect();
    let x = Rows::upload(ctx, "x", &lat32, n, fused.row_input_width(), p).expect("x");
    let y = Rows::new(ctx, "y", n, 3, p).expect("y");
    let run = |r: &mut nbf::vk::Recorder<'_>| {
        fused.record_light(r, &case.light)?;
        fused.record(r, &x, &y, Items::All)
    };
    let mut t = Vec::new();
    for i in 0..6 {
        let prof = ctx.run(run).expect("fused");
        if i > 0 {
            t.push(prof.dispatches.iter().skip(1).map(|d| d.ns).sum::<f64>() * 1e-6);
        }
    }
    median(t)
}

/// The engine's compute and render pass over a G-buffer of `n` pixels
/// (64 wide, every pixel shaded): median device ms of each.
fn include_ms(
    ctx: &Context,
    case: &Case<'_>,
    p: Precision,
    shaders: &pass::Shaders,
    n: usize,
) -> [f64; 2] {
    let size = (64u32, (n / 64) as u32);
    let rows: Vec<u32> = (0..n as u32).collect();
    let net = ShaderNet::new(ctx, case.spec, case.weights, p).expect("shader net");
    let pass = LightingPass::new(ctx, &net, shaders, size, &rows, &case.latents).expect("pass");
    let readers =
        ash::vk::PipelineStageFlags::COMPUTE_SHADER | ash::vk::PipelineStageFlags::FRAGMENT_SHADER;
    let frame = Frame {
        light_scale: [1.0; 4],
        background: [0.0; 4],
    };
    let (mut comp, mut frag) = (Vec::new(), Vec::new());
    for i in 0..6 {
        ctx.run(|rec| {
            net.record_light_term_from_row(rec, &case.light, readers)?;
            // SAFETY: nbf's recording command buffer; the pass is idle.
            unsafe { pass.record(rec.command_buffer(), &frame) };
            Ok(())
        })
        .expect("pass");
        let [c, f] = pass
            .times_ms()
            .expect("timestamps")
            .expect("a queue with timestamps");
        if i > 0 {
            comp.push(c);
            frag.push(f);
        }
    }
    [median(comp), median(frag)]
}

fn main() {
    let n: usize = std::env::var("NBF_BENCH_ROWS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(4096);
    // Whole 8 x 8 workgroups of the 64-wide compute pass.
    let n = n.next_multiple_of(512);
    let ctx = Context::new(&ContextOptions::default()).expect("context");
    let models = Models::shipped().expect("models");
    let p = Precision::select(ctx.caps(), None).expect("precision");
    println!(
        "nbf_shade.glsl in an engine's shaders vs nbf's fused kernel, {n} pixels, {:?}, {}",
        p,
        ctx.caps().device_name
    );
    let cases = [App::Dpi, App::Tpi].map(|app| (app, Case::new(&ctx, &models, app, n)));
    // nbf's kernels are timed before any render pass has run: on lavapipe,
    // compute timestamps taken after one read a few microseconds for the
    // whole dispatch.
    let own: Vec<f64> = cases
        .iter()
        .map(|(_, c)| own_kernel_ms(&ctx, c, p, n))
        .collect();
    for ((app, case), own) in cases.iter().zip(own) {
        let ns = |ms: f64| ms * 1e6 / n as f64;
        println!(
            "  {app:?}: nbf's kernel {own:8.2} ms ({:7.1} ns/pixel)",
            ns(own)
        );
        let mut variants = vec![pass::shaders(p)];
        if variants[0].texel_weights {
            variants.push(pass::storage_buffer_shaders(p));
        }
        for shaders in &variants {
            let [comp, frag] = include_ms(&ctx, case, p, shaders, n);
            println!(
                "    include, weights as a {:14} compute pass {comp:8.2} ms ({:8.1} ns/pixel, {:5.2}x nbf's) | fragment pass {frag:8.2} ms ({:8.1} ns/pixel, {:5.2}x)",
                if shaders.texel_weights {
                    "texel buffer:"
                } else {
                    "storage buffer:"
                },
                ns(comp),
                comp / own,
                ns(frag),
                frag / own
            );
        }
    }
}
