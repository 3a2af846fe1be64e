//! The `nbf` command line.
//!
//! `nbf` with no subcommand runs the main job; `nbf info` describes the device.

use std::process::ExitCode;
use std::time::Instant;

use clap::{Parser, Subcommand};
use nbf::kernels::dense::{self, Activation, Dense, DenseShape};
use nbf::kernels::{Precision, Rows};
use nbf::vk::{Context, ContextOptions, Profile};

#[derive(Parser)]
#[command(
    name = "nbf",
    version,
    about = "Neural basis functions on Vulkan compute"
)]
struct Cli {
    /// Device index (see `nbf info`) or name substring; default: NBF_DEVICE, else the best.
    #[arg(long, global = true)]
    device: Option<String>,
    /// Kernel precision: f16s (fp16 storage, fp32 math), f16a (fp16 math) or f32.
    #[arg(long, global = true)]
    precision: Option<String>,
    /// Enable the Khronos validation layer.
    #[arg(long, global = true)]
    validation: bool,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// Print the devices, the chosen device's capabilities and limits, and the kernel variants it uses.
    Info,
    /// The main job (the default): the per-pixel DPI network shape on one frame, on the device,
    /// checked against the scalar reference, with per-layer GPU times.
    Run {
        /// Frame width and height in pixels (rows = width * height).
        #[arg(long, default_value_t = 256)]
        size: usize,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match real_main(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn real_main(cli: Cli) -> anyhow::Result<()> {
    let requested = match cli.precision.as_deref() {
        None => None,
        Some(s) => Some(
            Precision::parse(s)
                .ok_or_else(|| anyhow::anyhow!("unknown precision {s:?}: use f16s, f16a or f32"))?,
        ),
    };
    let opts = ContextOptions {
        device: cli.device.clone(),
        validation: cli.validation,
        ..Default::default()
    };
    match cli.command.unwrap_or(Command::Run { size: 256 }) {
        Command::Info => info(&opts, requested),
        Command::Run { size } => run(&opts, requested, size),
    }
}

fn info(opts: &ContextOptions, requested: Option<Precision>) -> anyhow::Result<()> {
    println!("Vulkan devices:");
    for d in Context::list_devices()? {
        println!("  {d}");
    }
    let ctx = Context::new(opts)?;
    let c = ctx.caps();
    let l = c.limits;
    println!("\nselected: {} ({:?})", c.device_name, c.device_type);
    println!("  driver:                    {}", c.driver);
    println!(
        "  Vulkan:                    {}.{}.{}",
        ash::vk::api_version_major(c.api_version),
        ash::vk::api_version_minor(c.api_version),
        ash::vk::api_version_patch(c.api_version)
    );
    println!("  storageBuffer16BitAccess:  {}", c.storage_buffer_16bit);
    println!("  shaderFloat16:             {}", c.shader_float16);
    println!("  shaderInt8:                {}", c.shader_int8);
    println!(
        "  subgroup size / ops:       {} / {:?}",
        c.subgroup_size, c.subgroup_ops
    );
    println!("  push descriptors:          {}", c.push_descriptor);
    println!(
        "  timestamps:                {} ({} ns/tick)",
        c.timestamps, c.timestamp_period_ns
    );
    println!("  unified memory:            {}", c.unified_memory);
    println!("limits:");
    println!(
        "  maxStorageBufferRange:     {} MiB",
        l.max_storage_buffer_range >> 20
    );
    println!(
        "  maxUniformBufferRange:     {} KiB",
        l.max_uniform_buffer_range >> 10
    );
    println!(
        "  maxTexelBufferElements:    {}",
        l.max_texel_buffer_elements
    );
    println!("  maxComputeWorkGroupCount:  {:?}", l.max_workgroup_count);
    println!(
        "  maxComputeWorkGroupSize:   {:?} ({} invocations)",
        l.max_workgroup_size, l.max_workgroup_invocations
    );
    println!(
        "  maxComputeSharedMemory:    {} KiB",
        l.max_shared_memory >> 10
    );
    println!(
        "  maxPushConstantsSize:      {} B",
        l.max_push_constants_size
    );
    let p = Precision::select(c, requested)?;
    println!("kernel variants:");
    for (what, k, m) in [
        ("DPI first layer", 384, 256),
        ("TPI first layer", 576, 256),
        ("hidden layer", 256, 256),
    ] {
        let shape = DenseShape {
            k,
            m,
            act: Activation::Relu,
        };
        let layer = Dense::new(&ctx, shape, &vec![0.0; k * m], &vec![0.0; m], p)?;
        println!(
            "  dense {k:>3} -> {m}  ({what}): {} (weights in a {:?} buffer)",
            layer.name(),
            layer.weight_binding()
        );
    }
    Ok(())
}

/// Seeded values in [-scale, scale).
fn seeded(len: usize, seed: u64, scale: f32) -> Vec<f32> {
    let mut s = seed;
    (0..len)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0) * scale
        })
        .collect()
}

fn run(opts: &ContextOptions, requested: Option<Precision>, size: usize) -> anyhow::Result<()> {
    let t0 = Instant::now();
    let ctx = Context::new(opts)?;
    let p = Precision::select(ctx.caps(), requested)?;
    let n = size * size;
    println!(
        "nbf: device {} ({:?}), precision {:?}",
        ctx.caps().device_name,
        ctx.caps().device_type,
        p
    );
    println!(
        "main job: the per-pixel DPI network shape (concat(z_light, z_transport) 384 -> 256 -> 256 -> 256 -> 3)\n\
         on a {size}x{size} frame ({n} rows) with seeded He-initialised weights and synthetic latents.\n\
         (Trained weights, the embedded default scene and rendering arrive with the training and\n\
         application issues; this run exercises the kernel path they will use.)"
    );
    let widths = [384, 256, 256, 256, 3];
    let round = |v: Vec<f32>| v.into_iter().map(|x| p.round(x)).collect::<Vec<_>>();
    let mut layers = Vec::new();
    let mut host = Vec::new();
    for (i, win) in widths.windows(2).enumerate() {
        let (k, m) = (win[0], win[1]);
        let act = if i + 2 == widths.len() {
            Activation::None
        } else {
            Activation::LeakyRelu(0.01)
        };
        let shape = DenseShape { k, m, act };
        let w = round(seeded(m * k, 10 + i as u64, (6.0 / k as f32).sqrt()));
        let b = round(seeded(m, 20 + i as u64, 0.05));
        layers.push(Dense::new(&ctx, shape, &w, &b, p)?);
        host.push((shape, w, b));
    }
    let x = round(seeded(n * 384, 1, 1.0));
    let mut acts = vec![Rows::upload(&ctx, "latents", &x, n, 384, p)?];
    for &m in &widths[1..] {
        acts.push(Rows::new(&ctx, "activations", n, m, p)?);
    }
    let setup = t0.elapsed();
    let record = |ctx: &Context| -> nbf::Result<(Profile, Vec<usize>)> {
        let mut starts = Vec::new();
        let prof = ctx.run(|rec| {
            for (i, layer) in layers.iter().enumerate() {
                if i > 0 {
                    rec.compute_barrier();
                }
                starts.push(rec.profiled_dispatches());
                layer.record(rec, &acts[i], &acts[i + 1])?;
            }
            Ok(())
        })?;
        starts.push(prof.dispatches.len());
        Ok((prof, starts))
    };
    record(&ctx)?; // warm-up (lavapipe compiles shaders on first use)
    let t1 = Instant::now();
    let (prof, starts) = record(&ctx)?;
    let frame = t1.elapsed();
    println!("\nper-layer GPU time (timestamps):");
    for (i, (shape, ..)) in host.iter().enumerate() {
        let d = &prof.dispatches[starts[i]..starts[i + 1]];
        let ms: f64 = d.iter().map(|d| d.ns).sum::<f64>() * 1e-6;
        println!(
            "  layer {i}: {:<12} {:>4} -> {:<4} {:9.3} ms  ({} dispatch{})",
            layers[i].name(),
            shape.k,
            shape.m,
            ms,
            d.len(),
            if d.len() == 1 { "" } else { "es" }
        );
    }
    let flop: f64 = host
        .iter()
        .map(|(s, ..)| 2.0 * (n * s.k * s.m) as f64)
        .sum();
    println!(
        "frame: {:.3} ms GPU, {:.3} ms wall, {:.2} GFLOP/s; setup {:.0} ms",
        prof.total_ns() * 1e-6,
        frame.as_secs_f64() * 1e3,
        flop / (prof.total_ns() * 1e-9) * 1e-9,
        setup.as_secs_f64() * 1e3
    );
    // Check 64 rows of the final output against the scalar reference chain.
    let got = acts.last().expect("output").read(&ctx)?;
    let rows: Vec<usize> = (0..64)
        .map(|i| i * (n / 64).max(1))
        .filter(|&r| r < n)
        .collect();
    let mut max_rel = 0f64;
    for &r in &rows {
        let mut v = x[r * 384..(r + 1) * 384].to_vec();
        for (shape, w, b) in &host {
            v = dense::reference(&v, 1, *shape, w, b)
                .into_iter()
                .map(|y| p.round(y))
                .collect();
        }
        for (c, &want) in v.iter().enumerate() {
            let g = got[r * 3 + c] as f64;
            max_rel = max_rel.max((g - want as f64).abs() / (want as f64).abs().max(0.1));
        }
    }
    println!(
        "check vs scalar reference on {} rows: max relative error {max_rel:.2e}",
        rows.len()
    );
    // Each layer rounds its outputs to the storage type (2^-11 relative for
    // fp16) and the error grows through 4 layers; 2 % means a broken kernel.
    if max_rel > 2e-2 {
        anyhow::bail!(
            "the device result disagrees with the scalar reference (max relative error {max_rel:.2e})"
        );
    }
    if ctx.validation().errors() + ctx.validation().warnings() > 0 {
        anyhow::bail!("the validation layer reported problems (see above)");
    }
    Ok(())
}
