//! The `nbf` command line: a dispatcher. Each command's arguments and the
//! code that prints and writes its results live in their own file; the work
//! itself is the library's.
//!
//! `nbf` with no subcommand runs the main job (`nbf render`); `nbf info` describes the device.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod animate;
mod apps;
mod bake;
mod bases;
mod bench;
mod choices;
mod compare;
mod info;
mod orbit;
mod precompute;
mod progress;
mod render;
mod selfcheck;
mod stress;
mod surface;
mod train;
mod training;

use nbf::kernels::Precision;
use nbf::vk::ContextOptions;

#[derive(Parser)]
#[command(
    name = "nbf",
    version,
    about = "Neural basis functions on Vulkan compute"
)]
struct Cli {
    /// Device index (see `nbf info`) or name substring; default: the best.
    #[arg(long, global = true)]
    device: Option<String>,
    /// Kernel precision (default: f16s where the device has 16-bit
    /// storage, else f32).
    #[arg(long, global = true, value_enum)]
    precision: Option<choices::PrecisionChoice>,
    /// Enable the Khronos validation layer.
    #[arg(long, global = true)]
    validation: bool,
    /// Do not enable 16-bit storage or fp16 arithmetic: behave as a device without them
    /// (the fp32 kernel variants).
    #[arg(long, global = true)]
    no_fp16: bool,
    /// The MLP kernel shape (default: the device's choice: invocation
    /// on CPU devices, coopmat on GPUs with VK_NV_cooperative_matrix, else workgroup;
    /// `nbf info` prints it).
    #[arg(long, global = true, value_enum)]
    mlp_variant: Option<choices::MlpVariantChoice>,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// Lists the devices and the chosen one's capabilities and kernel variants.
    ///
    /// Print the devices, the chosen device's capabilities and limits, and the kernel
    /// variants it uses.
    Info,
    /// Renders one frame of a scene under an environment light.
    ///
    /// Renders a scene under an environment light (the default command): DPI (diffuse
    /// shading with shadows) or TPI (glossy relighting from the fixed view) by the neural
    /// method on the device, a classical basis, or the brute-force ground truth over the
    /// same maps; writes linear EXR and tonemapped PNG and prints the per-stage times.
    Render(render::RenderArgs),
    /// Renders one scene and light by every method at equal storage and scores them.
    ///
    /// One scene, one light, every method at equal storage (64 numbers per channel): a PNG
    /// grid GT | neural | SH | wavelet | SG with DSSIM and per-frame time under each, error
    /// heat maps, and DIR/metrics.csv
    /// (method,app,storage_floats,dssim,rel_l1,psnr,ms_per_frame).
    Compare(compare::CompareArgs),
    /// Run time against error: every method at storage from 1x to 40x the latent's.
    ///
    /// Run time against error: every method at storage budgets from 1x to 40x the neural
    /// latent's 64 numbers per channel (SH degree, wavelet details, SG lobes; neural in its
    /// precisions), over scenes x lights x rotations, scored against the ground truth;
    /// writes DIR/bench.csv, DIR/bench.md (the table, and the storage each basis needs to
    /// match neural) and DIR/pareto.png (time vs error, storage vs error).
    Bench(bench::BenchArgs),
    /// Rotates the light over several frames and measures each method's flicker.
    ///
    /// The light rotating about z over F frames: every method's frames (PNG per frame),
    /// DIR/stability.png (mean frame-to-frame change per method against the ground
    /// truth's), DIR/stability.csv, and the temporal error table.
    Animate(animate::AnimateArgs),
    /// Numerical stress: light scales, extreme texels, special maps, rotation chains.
    ///
    /// Numerical stress: every method across 12 decades of light scale and on lights with
    /// texels from 1e-8 to 1e6 (a one-texel sun), in fp16 storage and fp32 (relative L1,
    /// non-finite outputs, fp16 saturations); refused lights; special transport maps (fully
    /// occluded, fully open, grazing, a one-texel opening); rotation chains (100 small
    /// rotations vs one). Prints the report and writes DIR/stress.md.
    Stress(stress::StressArgs),
    /// Reconstructs an environment map with SH, Haar wavelets and SGs.
    ///
    /// Reconstructs an environment map with SH (degree 7), Haar wavelets (scaling + 31
    /// largest) and 16 spherical Gaussians per channel, all at 64 stored numbers per
    /// channel, and writes a PNG grid (GT | SH | wavelet | SG, octahedral maps) and
    /// metrics.csv; prints DSSIM.
    CompareBases(bases::CompareBasesArgs),
    /// Traces a view's per-pixel maps and encodes them to cached latents.
    ///
    /// Traces the per-pixel spherical functions of a scene (DPI: transport; TPI: visibility
    /// and BRDF slice) as 128x128 octahedral maps on the device and encodes them to latents
    /// in batches, keeping only the latents; cached on disk and reused.
    Precompute(precompute::PrecomputeArgs),
    /// Writes training data: light and transport maps as safetensors shards.
    ///
    /// Writes training data: light maps and transport maps as safetensors shards with a
    /// manifest.
    Dataset(train::DatasetArgs),
    /// Trains the networks (joint stage, a head, or the rotation net).
    ///
    /// Trains the encoder, decoder and DPI (or TPI) head jointly;
    /// with --encoder, a head alone in that encoder's fixed latent space (the second
    /// stage); --head rotation, the rotation net. Resumes from OUT's checkpoint; writes the
    /// fp16 weights, a manifest and the training curve (csv, png) into OUT.
    Train(train::TrainArgs),
    /// Fine-tunes the shading net on one scene's pixels and lights.
    ///
    /// Bakes the scene's own shading net (the paper's per-scene regime): from the shipped (or --weights) networks, the DPI or TPI head fine-tuned on
    /// a sample of the view's pixels under the given lights rotated about the up axis,
    /// within a time budget; writes a weights folder for --weights (with bake.json: the
    /// view, lights, steps, time and the error on held-out pixels and rotations). Rerunning
    /// resumes.
    Bake(bake::BakeArgs),
    /// Evaluates trained weights on held-out data against SH, Haar and SG.
    ///
    /// Evaluates trained weights (RUN/*.safetensors from nbf train) on held-out data
    /// against SH, Haar and SG at equal storage; prints the table and writes RUN/eval.md.
    Eval(train::EvalArgs),
    /// Checks the kernels on this device against the scalar reference.
    ///
    /// Checks the kernels on this device: one synthetic DPI frame (random weights, a
    /// synthetic mask of valid pixels) through the fused MLP with the light term once per
    /// frame, compared with the scalar reference, with per-stage GPU times.
    SelfCheck(selfcheck::SelfCheckArgs),
}

/// The training stages free and reallocate buffers of several MiB every
/// step (batches, candle's tensors); glibc hands each back to the kernel
/// (mmap above its threshold, trimming above another) and the next step
/// faults the pages in again, zeroed by the kernel. Higher thresholds keep
/// them in the heap.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn keep_freed_buffers() {
    // SAFETY: mallopt only sets allocator parameters; called before any
    // thread starts.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 64 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 512 << 20);
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn keep_freed_buffers() {}

fn main() -> ExitCode {
    keep_freed_buffers();
    let cli = Cli::parse();
    match real_main(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", error_text(&e));
            ExitCode::FAILURE
        }
    }
}

/// The error and its causes, each once: the library's errors already name
/// their cause in their own message (a file's path and the I/O error), so a
/// cause is added only when the text so far does not contain it.
fn error_text(e: &anyhow::Error) -> String {
    let mut text = e.to_string();
    for cause in e.chain().skip(1) {
        let c = cause.to_string();
        if !text.contains(&c) {
            text.push_str(": ");
            text.push_str(&c);
        }
    }
    text
}

fn real_main(cli: Cli) -> anyhow::Result<()> {
    let requested = apps::Requested {
        precision: cli.precision.map(Precision::from),
        mlp_variant: cli.mlp_variant.map(Into::into),
    };
    let opts = ContextOptions {
        device: cli.device.clone(),
        validation: cli.validation,
        no_fp16: cli.no_fp16,
        ..Default::default()
    };
    // No subcommand: `nbf render` with its own defaults (one source for them).
    let command = match cli.command {
        Some(c) => c,
        None => Cli::parse_from(["nbf", "render"])
            .command
            .expect("render parses"),
    };
    match command {
        Command::Info => info::info(&opts, requested),
        Command::Compare(args) => compare::compare(&opts, requested, args),
        Command::Render(args) => render::render(&opts, requested, args),
        Command::Bench(args) => bench::bench(&opts, requested, args),
        Command::Animate(args) => animate::animate(&opts, requested, args),
        Command::Stress(args) => stress::stress(&opts, requested, args),
        Command::SelfCheck(args) => selfcheck::self_check(&opts, requested, args.size),
        Command::CompareBases(a) => bases::compare_bases(&a.env, &a.out, a.n),
        Command::Precompute(a) => precompute::command(&opts, requested, a),
        Command::Dataset(a) => train::dataset(&opts, a),
        Command::Train(a) => train::train(a),
        Command::Bake(args) => bake_command(&opts, requested, args),
        Command::Eval(a) => train::eval(&opts, a),
    }
}

fn bake_command(
    opts: &ContextOptions,
    requested: apps::Requested,
    args: bake::BakeArgs,
) -> anyhow::Result<()> {
    bake::bake(opts, requested, args)
}
