//! The `nbf` command line.
//!
//! `nbf` with no subcommand runs the main job (`nbf render`); `nbf info` describes the device.

use std::process::ExitCode;
use std::time::Instant;

use clap::{Parser, Subcommand};

mod apps;
mod bake;
use nbf::kernels::dense::{Activation, Dense, DenseShape};
use nbf::kernels::mlp::{FusedMlp, IndexList, Items};
use nbf::kernels::{Precision, Rows};
use nbf::nn::{MlpWeights, NetSpec, reference};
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
    /// Do not enable 16-bit storage or fp16 arithmetic: behave as a device without them
    /// (the fp32 kernel variants).
    #[arg(long, global = true)]
    no_fp16: bool,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// Print the devices, the chosen device's capabilities and limits, and the kernel variants it uses.
    Info,
    /// Renders a scene under an environment light (the default command): DPI (diffuse
    /// shading with shadows) or TPI (glossy relighting from the fixed view) by the neural
    /// method on the device, a classical basis, or the brute-force ground truth over the
    /// same maps; writes linear EXR and tonemapped PNG and prints the per-stage times.
    Render(apps::RenderArgs),
    /// One scene, one light, every method at equal storage (64 numbers per channel): a PNG
    /// grid GT | neural | SH | wavelet | SG with DSSIM and per-frame time under each, error
    /// heat maps, and DIR/metrics.csv (method,app,storage_floats,dssim,rel_l1,psnr,ms_per_frame).
    Compare(apps::CompareArgs),
    /// Run time against error: every method at storage budgets from 1x to 40x the neural
    /// latent's 64 numbers per channel (SH degree, wavelet details, SG lobes; neural in its
    /// precisions), over scenes x lights x rotations, scored against the ground truth;
    /// writes DIR/bench.csv, DIR/bench.md (the table, and the storage each basis needs to
    /// match neural) and DIR/pareto.png (time vs error, storage vs error).
    Bench(apps::BenchArgs),
    /// The light rotating about z over F frames: every method's frames (PNG per frame),
    /// DIR/stability.png (mean frame-to-frame change per method against the ground
    /// truth's), DIR/stability.csv, and the temporal error table.
    Animate(apps::AnimateArgs),
    /// Numerical stress: every method across 12 decades of light scale and on lights with
    /// texels from 1e-8 to 1e6 (a one-texel sun), in fp16 storage and fp32 (relative L1,
    /// non-finite outputs, fp16 saturations); refused lights; special transport maps (fully
    /// occluded, fully open, grazing, a one-texel opening); rotation chains (100 small
    /// rotations vs one). Prints the report and writes DIR/stress.md.
    Stress(apps::StressArgs),
    /// Reconstructs an environment map with SH (degree 7), Haar wavelets (scaling + 31 largest)
    /// and 16 spherical Gaussians per channel, all at 64 stored numbers per channel, and writes
    /// a PNG grid (GT | SH | wavelet | SG, octahedral maps) and metrics.csv; prints DSSIM.
    CompareBases {
        /// Equirectangular .hdr or .exr map.
        env: std::path::PathBuf,
        /// Output folder.
        #[arg(long)]
        out: std::path::PathBuf,
        /// Octahedral map size (a power of two for the wavelets).
        #[arg(long, default_value_t = 128)]
        n: usize,
    },
    /// Traces the per-pixel spherical functions of a scene (DPI: transport; TPI: visibility
    /// and BRDF slice) as 128x128 octahedral maps on the device and encodes them to latents
    /// in batches, keeping only the latents; cached on disk and reused.
    Precompute {
        /// `builtin:teapot`, `builtin:sphere`, `builtin:box`, or an .obj / .ply mesh.
        #[arg(long, default_value = "builtin:teapot")]
        scene: String,
        /// Image resolution WxH.
        #[arg(long, default_value = "128x128")]
        res: String,
        /// dpi (transport) or tpi (visibility + BRDF slice).
        #[arg(long, default_value = "dpi")]
        target: String,
        /// Cache folder (default: $NBF_CACHE_DIR, else $XDG_CACHE_HOME/nbf, else ~/.cache/nbf).
        #[arg(long)]
        cache: Option<std::path::PathBuf>,
        /// Recompute and do not write the cache.
        #[arg(long)]
        no_cache: bool,
        /// Pixels traced and encoded per batch (bounds device memory).
        #[arg(long, default_value_t = 64)]
        batch: usize,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
        /// A folder of trained weights (encoder.safetensors, ...) instead of the shipped ones.
        #[arg(long)]
        weights: Option<std::path::PathBuf>,
    },
    /// Writes training data: light maps and transport maps as safetensors shards with a
    /// manifest (needs --features train).
    Dataset {
        /// Output folder.
        #[arg(long)]
        out: std::path::PathBuf,
        #[arg(long, default_value_t = 512)]
        lights: usize,
        #[arg(long, default_value_t = 1024)]
        transport: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Map resolution.
        #[arg(long, default_value_t = 128)]
        n: usize,
        /// The validation split: held-out HDRIs, the teapot's geometry.
        #[arg(long)]
        validation: bool,
        /// Folder of the real HDRIs (scripts/fetch-data.sh).
        #[arg(long, default_value = "data/envmaps")]
        envmaps: std::path::PathBuf,
        /// The lights' colours: full (saturated colours and dark channels
        /// too, coloured casts on the real HDRIs) or soft (every channel at
        /// least half of the largest).
        #[arg(long, default_value = "full", value_parser = ["full", "soft"])]
        palette: String,
    },
    /// Trains (needs --features train): the encoder, decoder and DPI (or TPI) head jointly;
    /// with --encoder, a head alone in that encoder's fixed latent space (the second stage);
    /// --head rotation, the rotation net. Resumes from OUT's checkpoint; writes the fp16
    /// weights, a manifest and the training curve (csv, png) into OUT.
    Train {
        /// Training data folder (nbf dataset).
        #[arg(long)]
        data: std::path::PathBuf,
        /// Validation data folder (nbf dataset --validation).
        #[arg(long)]
        val: std::path::PathBuf,
        #[arg(long)]
        out: std::path::PathBuf,
        #[arg(long, default_value_t = 20000)]
        steps: usize,
        /// Light/transport pairs per step.
        #[arg(long, default_value_t = 8)]
        batch: usize,
        #[arg(long, default_value_t = 5e-4)]
        lr: f64,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Steps between checkpoints and validation.
        #[arg(long, default_value_t = 100)]
        every: usize,
        /// dpi (with transport maps), tpi (with visibility and BRDF slices), or rotation
        /// (the rotation net in the latent space of --encoder, which stays fixed).
        #[arg(long, default_value = "dpi")]
        head: String,
        /// A trained encoder (RUN/encoder.safetensors) that stays fixed: the rotation net
        /// works in its latent space; with dpi/tpi only the head trains, on latents and
        /// targets computed once (the fast second stage).
        #[arg(long)]
        encoder: Option<std::path::PathBuf>,
        /// With --encoder: the head's starting weights (e.g. the joint run's dpi.safetensors);
        /// seeded He initialisation without.
        #[arg(long)]
        init: Option<std::path::PathBuf>,
        /// Joint stage: which light/pixel pairs of a batch are samples: all (batch² per
        /// step) or diagonal (batch per step, as runs before it existed).
        #[arg(long, default_value = "all")]
        pairs: String,
        /// With --encoder: extra training lights made as tinted mixtures of three (targets
        /// by linearity, no quadrature), against overfitting to the training lights.
        #[arg(long, default_value_t = 0)]
        mixes: usize,
        /// With --encoder: a folder of more training lights (nbf dataset --transport 0)
        /// added to DATA's.
        #[arg(long)]
        extra_lights: Option<std::path::PathBuf>,
        /// With --encoder (dpi/tpi): the head's loss, relative (|x - y| / (|y| + 0.01) per
        /// channel) or shared (one scale per sample, mean_c |y| + 0.01: no pull towards
        /// low predictions on the channels the latents hold least).
        #[arg(long, default_value = "relative")]
        loss: String,
        /// How lights are scaled before the encoder sees them: per-channel (each channel
        /// to mean 1; the joint stage's default) or mean (one factor). The joint stage
        /// records it in its encoder's file; with --encoder it is the encoder's rule.
        #[arg(long, value_parser = ["mean", "per-channel"])]
        light_norm: Option<String>,
        #[arg(long)]
        quiet: bool,
    },
    /// Bakes the scene's own shading net (the paper's per-scene regime; needs --features
    /// train): from the shipped (or --weights) networks, the DPI or TPI head fine-tuned on a
    /// sample of the view's pixels under the given lights rotated about the up axis, within a
    /// time budget; writes a weights folder for --weights (with bake.json: the view, lights,
    /// steps, time and the error on held-out pixels and rotations). Rerunning resumes.
    Bake(bake::BakeArgs),
    /// Evaluates trained weights (RUN/*.safetensors from nbf train) on held-out data against
    /// SH, Haar and SG at equal storage; prints the table and writes RUN/eval.md
    /// (needs --features train).
    Eval {
        /// The training output folder.
        #[arg(long)]
        run: std::path::PathBuf,
        /// Validation data folder (nbf dataset --validation).
        #[arg(long)]
        val: std::path::PathBuf,
        /// Maps the (slow) SG fit runs on.
        #[arg(long, default_value_t = 8)]
        sg_maps: usize,
        /// A folder of second-stage heads (dpi/tpi/rotation.safetensors from nbf train
        /// --encoder RUN/encoder.safetensors --out DIR) used instead of RUN's.
        #[arg(long)]
        heads: Option<std::path::PathBuf>,
        /// The held-out scene of the shaded-view section, and its view size.
        #[arg(long, default_value = "builtin:teapot")]
        view_scene: String,
        #[arg(long, default_value_t = 48)]
        view_size: u32,
        /// Also copy the weights to this folder (e.g. models/) with a manifest holding the
        /// run's manifest, this table and the error on the fixed regression set.
        #[arg(long)]
        ship: Option<std::path::PathBuf>,
    },
    /// A kernel check: one synthetic DPI frame with the fused MLP over the valid pixels, light
    /// term once per frame, checked against the scalar reference, with per-stage GPU times
    /// (the default command is `render`).
    Run {
        /// Frame width and height in pixels (rows = width * height).
        #[arg(long, default_value_t = 256)]
        size: usize,
    },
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
        Command::Info => info(&opts, requested),
        Command::Compare(args) => apps::compare(&opts, requested, args),
        Command::Render(args) => apps::render(&opts, requested, args),
        Command::Bench(args) => apps::bench(&opts, requested, args),
        Command::Animate(args) => apps::animate(&opts, requested, args),
        Command::Stress(args) => apps::stress(&opts, requested, args),
        Command::Run { size } => run(&opts, requested, size),
        Command::CompareBases { env, out, n } => compare_bases(&env, &out, n),
        Command::Precompute {
            scene,
            res,
            target,
            cache,
            no_cache,
            batch,
            quiet,
            weights,
        } => precompute(
            &opts,
            requested,
            &scene,
            &res,
            &target,
            cache,
            no_cache,
            batch,
            quiet,
            weights.as_deref(),
        ),
        #[cfg(feature = "train")]
        Command::Dataset {
            out,
            lights,
            transport,
            seed,
            n,
            validation,
            envmaps,
            palette,
        } => training::dataset(
            &opts, &out, lights, transport, seed, n, validation, &envmaps, &palette,
        ),
        #[cfg(feature = "train")]
        Command::Train {
            data,
            val,
            out,
            steps,
            batch,
            lr,
            seed,
            every,
            head,
            encoder,
            init,
            pairs,
            mixes,
            extra_lights,
            loss,
            light_norm,
            quiet,
        } => {
            let t = TrainOptionsCli {
                steps,
                batch,
                lr,
                seed,
                every,
                pairs,
                mixes,
                loss,
                light_norm: light_norm.as_deref().and_then(nbf::nn::LightNorm::parse),
            };
            match (head.as_str(), &encoder) {
                ("rotation", _) => {
                    training::train_rotation_cli(&data, &val, &out, encoder.as_deref(), t, quiet)
                }
                (_, Some(enc)) => training::train_latent(
                    &data,
                    extra_lights.as_deref(),
                    &val,
                    &out,
                    enc,
                    init.as_deref(),
                    &head,
                    t,
                    quiet,
                ),
                _ => training::train(&data, &val, &out, &head, t, quiet),
            }
        }
        #[cfg(feature = "train")]
        Command::Bake(args) => bake::bake(&opts, requested, args),
        #[cfg(feature = "train")]
        Command::Eval {
            run,
            val,
            sg_maps,
            heads,
            view_scene,
            view_size,
            ship,
        } => training::eval(
            &opts,
            &run,
            &val,
            sg_maps,
            heads.as_deref(),
            (&view_scene, view_size),
            ship.as_deref(),
        ),
        #[cfg(not(feature = "train"))]
        Command::Dataset { .. }
        | Command::Train { .. }
        | Command::Bake(_)
        | Command::Eval { .. } => Err(anyhow::anyhow!(
            "this nbf was built without training: cargo run --release --features train -- ..."
        )),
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
    if ctx.validation().errors() + ctx.validation().warnings() > 0 {
        anyhow::bail!("the validation layer reported problems (see above)");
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
    let spec = NetSpec::default().dpi;
    let n = size * size;
    println!(
        "nbf: device {} ({:?}), precision {:?}",
        ctx.caps().device_name,
        ctx.caps().device_type,
        p
    );
    println!(
        "kernel check: one DPI frame ({size}x{size}): the fused MLP {:?} over the pixels inside a disc,\n\
         light term once per frame (first-layer split), seeded He-initialised weights, synthetic latents:\n\
         the kernel path of a frame without a scene (`nbf render` shades one).",
        spec.widths()
    );
    let round = |v: Vec<f32>| v.into_iter().map(|x| p.round(x)).collect::<Vec<_>>();
    let weights = MlpWeights::random(&spec, 10).rounded(|v| p.round(v));
    let net = FusedMlp::new(&ctx, &spec, &weights, p, true)?;
    let lw = spec.inputs[0];
    let tw = net.row_input_width();
    // The "G-buffer": pixels inside a disc are hits, the rest background.
    let c = (size as f32 - 1.0) / 2.0;
    let valid: Vec<u32> = (0..n as u32)
        .filter(|&i| {
            let (x, y) = (
                (i as usize % size) as f32 - c,
                (i as usize / size) as f32 - c,
            );
            x * x + y * y <= c * c
        })
        .collect();
    let z_light = seeded(lw, 2, 1.0);
    let z_t = round(seeded(n * tw, 1, 1.0));
    let zl = Rows::upload(&ctx, "z_light", &z_light, 1, lw, Precision::F32)?;
    let xt = Rows::upload(&ctx, "z_transport", &z_t, n, tw, p)?;
    let rgb = Rows::new(&ctx, "rgb", n, spec.output, p)?;
    rgb.write(&ctx, &vec![0.0; n * spec.output])?; // background stays black
    let list = IndexList::upload(&ctx, &valid)?;
    let setup = t0.elapsed();
    let frame = |ctx: &Context| -> nbf::Result<Profile> {
        ctx.run(|rec| {
            net.record_light(rec, &zl)?;
            net.record(rec, &xt, &rgb, Items::Indexed(&list))
        })
    };
    frame(&ctx)?; // warm-up (lavapipe compiles shaders on first use)
    let t1 = Instant::now();
    let prof = frame(&ctx)?;
    let wall = t1.elapsed();
    println!(
        "\nper-stage GPU time (timestamps), {} of {n} pixels valid:",
        valid.len()
    );
    println!(
        "  light term (once per frame)  {:<16} {:9.3} ms",
        prof.dispatches[0].label,
        prof.dispatches[0].ns * 1e-6
    );
    let mlp_ns: f64 = prof.dispatches[1..].iter().map(|d| d.ns).sum();
    println!(
        "  per-pixel MLP (valid only)   {:<16} {:9.3} ms",
        net.name(),
        mlp_ns * 1e-6
    );
    let flop = 2.0 * (spec.macs() - lw * spec.widths()[1]) as f64 * valid.len() as f64;
    println!(
        "frame: {:.3} ms GPU, {:.3} ms wall, {:.1} ns per valid pixel, {:.2} GFLOP/s; setup {:.0} ms",
        prof.total_ns() * 1e-6,
        wall.as_secs_f64() * 1e3,
        mlp_ns / valid.len() as f64,
        flop / mlp_ns,
        setup.as_secs_f64() * 1e3
    );
    // Check 64 valid pixels against the scalar reference (full concatenated input).
    let got = rgb.read(&ctx)?;
    let step = (valid.len() / 64).max(1);
    let mut max_rel = 0f64;
    let mut checked = 0;
    for &px in valid.iter().step_by(step) {
        let px = px as usize;
        let mut input: Vec<f32> = z_light.clone();
        input.extend_from_slice(&z_t[px * tw..(px + 1) * tw]);
        let want = reference::mlp(&spec, &weights, &input, 1, |v| p.round(v));
        for (ch, &w) in want.iter().enumerate() {
            let g = got[px * 3 + ch] as f64;
            max_rel = max_rel.max((g - w as f64).abs() / (w as f64).abs().max(0.1));
        }
        checked += 1;
    }
    // Background pixels were never written.
    let untouched = (0..n as u32)
        .filter(|i| valid.binary_search(i).is_err())
        .all(|i| got[i as usize * 3..i as usize * 3 + 3] == [0.0; 3]);
    println!(
        "check vs scalar reference on {checked} pixels: max relative error {max_rel:.2e}; background untouched: {untouched}"
    );
    // Hidden activations are rounded to fp16 between layers (one ulp of
    // difference per layer at most); 2 % means a broken kernel.
    if max_rel > 2e-2 || !untouched {
        anyhow::bail!(
            "the device result disagrees with the scalar reference (max relative error {max_rel:.2e})"
        );
    }
    if ctx.validation().errors() + ctx.validation().warnings() > 0 {
        anyhow::bail!("the validation layer reported problems (see above)");
    }
    Ok(())
}

fn compare_bases(env: &std::path::Path, out: &std::path::Path, n: usize) -> anyhow::Result<()> {
    use nbf::basis::{Basis, HaarBasis, SgBasis, ShBasis};
    use nbf::metrics::{self, Image};
    use nbf::sphere::envmap::load_equirect;
    use nbf::sphere::octahedral::SphericalMap;
    if !n.is_power_of_two() || n < 16 {
        anyhow::bail!("--n must be a power of two of at least 16 (the Haar transform), got {n}");
    }
    let (eq, report) = load_equirect(env)?;
    let gt = eq.to_octahedral(n, 4);
    let name = env
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("env")
        .to_string();
    // All at ~64 numbers per channel, through the one basis interface.
    fn run_basis<B: Basis>(b: &B, fit_on: &SphericalMap, n: usize) -> (SphericalMap, usize, f64) {
        let t0 = Instant::now();
        let c = b.project(fit_on);
        let m = b.reconstruct(&c, n);
        (m, b.storage_floats(&c), t0.elapsed().as_secs_f64())
    }
    let (sh_map, sh_storage, t_sh) = run_basis(&ShBasis::new(7), &gt, n);
    let (haar_map, haar_storage, t_haar) = run_basis(&HaarBasis { k: 31 }, &gt, n);
    // SG lobes are fitted on a 64x64 copy (the fit's cost grows with texels).
    let fit_map = if n > 64 {
        eq.to_octahedral(64, 4)
    } else {
        gt.clone()
    };
    let (sg_map, sg_storage, t_sg) = run_basis(
        &SgBasis {
            lobes: 16,
            steps: 400,
        },
        &fit_map,
        n,
    );
    // Tonemap: a fixed exposure per map, mean luminance to 0.18.
    let mean: f64 = gt
        .rgb
        .iter()
        .map(|v| (0.2126 * v[0] + 0.7152 * v[1] + 0.0722 * v[2]) as f64)
        .sum::<f64>()
        / (n * n) as f64;
    let exposure = (0.18 / mean.max(1e-12)) as f32;
    let image = |m: &SphericalMap| Image {
        width: n,
        height: n,
        rgb: m.rgb.clone(),
    };
    let gt_img = image(&gt);
    let gt_tm = metrics::tonemap(&gt_img, exposure);
    std::fs::create_dir_all(out).map_err(|e| anyhow::anyhow!("{}: {e}", out.display()))?;
    let methods: [(&str, &str, &SphericalMap, usize, f64); 4] = [
        ("gt", "GT", &gt, 0, 0.0),
        ("sh", "SH L=7", &sh_map, sh_storage, t_sh),
        ("wavelet", "wavelet 1+31", &haar_map, haar_storage, t_haar),
        ("sg", "SG 16 lobes", &sg_map, sg_storage, t_sg),
    ];
    let mut panels: Vec<(image::RgbImage, Vec<String>)> = Vec::new();
    let mut csv =
        String::from("map,method,storage_floats_per_channel,dssim,rel_l1,psnr,cpu_seconds\n");
    println!(
        "{name}: {}x{} equirect, {} negative texels clamped, octahedral {n}x{n}, exposure {exposure:.3}",
        eq.width, eq.height, report.negative_clamped
    );
    println!(
        "  {:<8} {:>8} {:>10} {:>10} {:>8} {:>8}",
        "method", "storage", "DSSIM", "rel L1", "PSNR", "CPU s"
    );
    for (k, (label, caption, m, storage, secs)) in methods.iter().enumerate() {
        let img = image(m);
        let tm = metrics::tonemap(&img, exposure);
        let mut panel = image::RgbImage::new(n as u32, n as u32);
        for (i, p) in tm.rgb.iter().enumerate() {
            let px = p.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8);
            panel.put_pixel((i % n) as u32, (i / n) as u32, image::Rgb(px));
        }
        let mut lines = vec![caption.to_string()];
        if k == 0 {
            lines.push(format!("{n}x{n} octahedral"));
        }
        if k > 0 {
            let dssim = metrics::dssim(&tm, &gt_tm).unwrap_or(f64::NAN);
            let l1 = metrics::relative_l1(&img, &gt_img);
            let psnr = metrics::psnr(&img, &gt_img);
            println!("  {label:<8} {storage:>8} {dssim:>10.5} {l1:>10.4} {psnr:>8.2} {secs:>8.2}");
            lines.push(format!("DSSIM {dssim:.4}"));
            csv.push_str(&format!(
                "{name},{label},{storage},{dssim:.6},{l1:.6},{psnr:.3},{secs:.3}\n"
            ));
        }
        panels.push((panel, lines));
    }
    let refs: Vec<(&image::RgbImage, Vec<String>)> =
        panels.iter().map(|(p, c)| (p, c.clone())).collect();
    // Panels at least 256 pixels wide, so that the captions fit.
    let grid = nbf::render::figure::panel_row(&refs, 256);
    let png = out.join(format!("{name}_bases.png"));
    let tmp = out.join(format!(".{name}_bases.png.tmp"));
    grid.save_with_format(&tmp, image::ImageFormat::Png)
        .map_err(|e| anyhow::anyhow!("{}: {e}", tmp.display()))?;
    std::fs::rename(&tmp, &png).map_err(|e| anyhow::anyhow!("{}: {e}", png.display()))?;
    let csv_path = out.join(format!("{name}_metrics.csv"));
    std::fs::write(&csv_path, csv).map_err(|e| anyhow::anyhow!("{}: {e}", csv_path.display()))?;
    println!(
        "wrote {} (GT | SH | wavelet | SG, DSSIM under each) and {}",
        png.display(),
        csv_path.display()
    );
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn precompute(
    opts: &ContextOptions,
    requested: Option<Precision>,
    scene: &str,
    res: &str,
    target: &str,
    cache: Option<std::path::PathBuf>,
    no_cache: bool,
    batch: usize,
    quiet: bool,
    weights_dir: Option<&std::path::Path>,
) -> anyhow::Result<()> {
    use nbf::kernels::encoder::Encoder;
    use nbf::scene::Scene;
    use nbf::scene::precompute::{PrecomputeOptions, Target, default_cache_dir, precompute_cached};
    let (w, h) = res
        .split_once(['x', 'X'])
        .and_then(|(a, b)| Some((a.parse::<u32>().ok()?, b.parse::<u32>().ok()?)))
        .filter(|&(a, b)| a > 0 && b > 0)
        .ok_or_else(|| anyhow::anyhow!("--res {res:?}: expected WxH, e.g. 128x128"))?;
    let target = Target::parse(target)
        .ok_or_else(|| anyhow::anyhow!("--target {target:?}: use dpi or tpi"))?;
    let t0 = Instant::now();
    let scene = Scene::open(scene)?;
    if let Some(warn) = scene.report.warning(std::path::Path::new(&scene.name)) {
        eprintln!("warning: {warn}");
    }
    let ctx = Context::new(opts)?;
    let p = Precision::select(ctx.caps(), requested)?;
    // The shipped encoder (models/), or the user's (--weights DIR).
    let models = match weights_dir {
        Some(d) => nbf::nn::models::Models::load(d)?,
        None => nbf::nn::models::Models::shipped()?,
    };
    let spec = models.spec.clone();
    let weights = models.encoder.clone();
    let encoder = Encoder::new(&ctx, &spec.encoder, &weights, p)?;
    let cache_dir = (!no_cache).then(|| cache.unwrap_or_else(default_cache_dir));
    let popts = PrecomputeOptions {
        width: w,
        height: h,
        target,
        batch,
        quiet,
    };
    let (lat, stats, path) = precompute_cached(
        &ctx,
        &scene,
        &encoder,
        &weights,
        &popts,
        cache_dir.as_deref(),
    )?;
    apps::warn_precompute(&stats);
    let total = t0.elapsed().as_secs_f64();
    println!(
        "{}: {} triangles, {w}x{h}, {:?}, {}",
        scene.name,
        scene.mesh.triangles.len(),
        target,
        ctx.caps().device_name
    );
    if stats.from_cache {
        println!(
            "  reused {} ({} valid pixels, {} latents of {}) in {total:.3} s",
            path.as_ref()
                .map_or(String::new(), |p| p.display().to_string()),
            lat.index.len(),
            lat.index.len() * lat.maps_per_pixel(),
            lat.latent
        );
        return Ok(());
    }
    let te = stats.trace_and_encode.as_secs_f64();
    println!(
        "  {} valid pixels ({} trace nothing: no geometry above them), {} batch(es) of {batch}",
        stats.valid_pixels, stats.skipped_pixels, stats.batches
    );
    println!(
        "  G-buffer {:.3} s; maps + encoder {te:.2} s ({} shadow rays, {:.2} Mrays/s; {:.2} ms per map)",
        stats.gbuffer.as_secs_f64(),
        stats.rays,
        stats.rays as f64 / te.max(1e-9) * 1e-6,
        te * 1e3 / (stats.valid_pixels * lat.maps_per_pixel()).max(1) as f64
    );
    println!(
        "  device memory held: {:.1} MiB (batch {batch}); latents kept: {:.2} MiB fp16",
        stats.peak_device_bytes as f64 / 1048576.0,
        (lat.data.len() * 2) as f64 / 1048576.0
    );
    match &path {
        Some(p) => println!("  wrote {} in {total:.2} s", p.display()),
        None => println!("  done in {total:.2} s (no cache)"),
    }
    Ok(())
}

/// The optimiser settings of `nbf train` passed on as one value.
#[cfg(feature = "train")]
struct TrainOptionsCli {
    steps: usize,
    batch: usize,
    lr: f64,
    seed: u64,
    every: usize,
    pairs: String,
    mixes: usize,
    loss: String,
    light_norm: Option<nbf::nn::LightNorm>,
}

#[cfg(feature = "train")]
impl TrainOptionsCli {
    /// The light rule of a stage on a fixed encoder: the encoder file's
    /// (`norm`), and an error when --light-norm names another.
    fn check_light_norm(
        &self,
        norm: nbf::nn::LightNorm,
        encoder: &std::path::Path,
    ) -> anyhow::Result<nbf::nn::LightNorm> {
        if let Some(asked) = self.light_norm.filter(|&a| a != norm) {
            anyhow::bail!(
                "--light-norm {}: {} was trained on the {} rule",
                asked.as_str(),
                encoder.display(),
                norm.as_str()
            );
        }
        Ok(norm)
    }

    fn options(
        &self,
        out: &std::path::Path,
    ) -> anyhow::Result<nbf::nn::train::trainer::TrainOptions> {
        use nbf::nn::train::trainer::Pairs;
        Ok(nbf::nn::train::trainer::TrainOptions {
            steps: self.steps,
            batch: self.batch,
            lr: self.lr,
            seed: self.seed,
            every: self.every.max(1),
            out: out.to_path_buf(),
            pairs: match self.pairs.as_str() {
                "all" => Pairs::All,
                "diagonal" => Pairs::Diagonal,
                p => anyhow::bail!("--pairs {p:?}: use all or diagonal"),
            },
        })
    }
}

#[cfg(feature = "train")]
mod training {
    use std::path::Path;
    use std::time::Instant;

    use nbf::nn::train::data::{DatasetOptions, apply_light_norm, load_kind, write_dataset};
    use nbf::nn::train::trainer::{Head, TrainOptions, train_product};
    use nbf::nn::{NetSpec, WeightsDtype};
    use nbf::vk::{Context, ContextOptions};

    #[allow(clippy::too_many_arguments)]
    pub fn dataset(
        opts: &ContextOptions,
        out: &Path,
        lights: usize,
        transport: usize,
        seed: u64,
        n: usize,
        validation: bool,
        envmaps: &Path,
        palette: &str,
    ) -> anyhow::Result<()> {
        let palette = nbf::nn::train::data::Palette::parse(palette)
            .ok_or_else(|| anyhow::anyhow!("--palette {palette}: not full or soft"))?;
        let ctx = Context::new(opts)?;
        let bunny_path = Path::new("data/meshes/bunny.obj");
        let bunny = if bunny_path.exists() {
            Some(nbf::scene::Mesh::load(bunny_path)?.0)
        } else {
            None
        };
        let t0 = Instant::now();
        let o = DatasetOptions {
            dir: out.to_path_buf(),
            n,
            lights,
            transports: transport,
            seed,
            validation,
            envmaps: envmaps.exists().then(|| envmaps.to_path_buf()),
            bunny,
            palette,
        };
        if o.envmaps.is_none() {
            eprintln!(
                "warning: {} not found: procedural lights only (run scripts/fetch-data.sh)",
                envmaps.display()
            );
        }
        let hash = write_dataset(&ctx, &o, |what, done, all| {
            eprintln!("  {what}: {done}/{all}");
        })?;
        println!(
            "wrote {lights} lights and {transport} transport maps ({n}x{n}) to {} in {:.1} s; manifest fnv1a {hash}",
            out.display(),
            t0.elapsed().as_secs_f64()
        );
        Ok(())
    }

    #[allow(clippy::too_many_arguments)]
    pub fn train(
        data: &Path,
        val: &Path,
        out: &Path,
        head: &str,
        t: super::TrainOptionsCli,
        quiet: bool,
    ) -> anyhow::Result<()> {
        let o = t.options(out)?;
        let spec = NetSpec::default();
        let (head, kinds, name, head_spec) = match head {
            "dpi" => (Head::Dpi, &["transport"][..], "dpi", &spec.dpi),
            "tpi" => (Head::Tpi, &["visibility", "brdf"][..], "tpi", &spec.tpi),
            _ => anyhow::bail!("--head {head:?}: use dpi or tpi"),
        };
        let norm = t.light_norm.unwrap_or(nbf::nn::LightNorm::PerChannel);
        let (mut lights, per_pixel) = load_maps(data, None, kinds, spec.encoder.map_size)?;
        let (mut vl, vpp) = load_maps(val, None, kinds, spec.encoder.map_size)?;
        apply_light_norm(&mut lights, norm);
        apply_light_norm(&mut vl, norm);
        let pp: Vec<&[_]> = per_pixel.iter().map(|v| &v[..]).collect();
        let vp: Vec<&[_]> = vpp.iter().map(|v| &v[..]).collect();
        println!(
            "training {name}: {} lights x {} pixels ({}), validating on {} samples; {} steps of {} x {} maps ({:?} pairs)",
            lights.len(),
            pp[0].len(),
            kinds.join(" + "),
            vp.iter().map(|v| v.len()).fold(vl.len(), usize::min),
            o.steps,
            o.batch,
            o.batch,
            o.pairs
        );
        run_training(
            &spec, head, name, head_spec, data, &lights, &pp, &vl, &vp, &o, norm, quiet,
        )
    }

    /// Trains `head` (resuming from OUT's checkpoint) and writes the weights,
    /// manifest and curves into OUT; `data` names the training data in the manifest.
    #[allow(clippy::too_many_arguments)]
    fn run_training(
        spec: &NetSpec,
        head: Head,
        name: &str,
        head_spec: &nbf::nn::MlpSpec,
        data: &Path,
        lights: &[nbf::sphere::octahedral::SphericalMap],
        pp: &[&[nbf::sphere::octahedral::SphericalMap]],
        vl: &[nbf::sphere::octahedral::SphericalMap],
        vp: &[&[nbf::sphere::octahedral::SphericalMap]],
        o: &TrainOptions,
        norm: nbf::nn::LightNorm,
        quiet: bool,
    ) -> anyhow::Result<()> {
        let (out, steps, batch, lr, seed) = (&o.out, o.steps, o.batch, o.lr, o.seed);
        std::fs::create_dir_all(out)?;
        let curve = out.join("curve.csv");
        if !curve.exists() {
            std::fs::write(&curve, "step,loss,l_ed,l_dpi,val_dpi\n")?;
        }
        let mut csv = std::fs::OpenOptions::new().append(true).open(&curve)?;
        let bar = if quiet {
            indicatif::ProgressBar::hidden()
        } else {
            indicatif::ProgressBar::new(steps as u64)
        };
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{spinner} train [{bar:30}] {pos}/{len} {msg} ETA {eta}",
            )?
            .progress_chars("=> "),
        );
        let t0 = Instant::now();
        let mut first_step = None;
        let (m, log, step) = train_product(spec, head, (lights, pp), (vl, vp), o, |p| {
            use std::io::Write;
            let s0 = *first_step.get_or_insert(p.step);
            let rate = (p.step - s0 + 1) as f64 / t0.elapsed().as_secs_f64().max(1e-9);
            bar.set_position(p.step as u64);
            bar.set_message(format!(
                "loss {:.4} (ED {:.4}, DPI {:.4}) {rate:.2} steps/s",
                p.loss, p.l_ed, p.l_dpi
            ));
            let _ = writeln!(
                csv,
                "{},{},{},{},{}",
                p.step, p.loss, p.l_ed, p.l_dpi, p.val_dpi
            );
            if p.val_dpi.is_finite() {
                bar.println(format!(
                    "step {}: validation DPI relative error {:.4} ({rate:.2} steps/s)",
                    p.step, p.val_dpi
                ));
            }
        })?;
        bar.finish_and_clear();
        drop(csv);
        let points = nbf::nn::train::curve::read_csv(&curve)?;
        nbf::nn::train::curve::plot(&points, &out.join("curve.png"))?;
        // The fp16 weights the kernels read, and fp32 masters in fp32/ (to
        // fine-tune from without the checkpoint).
        std::fs::create_dir_all(out.join("fp32"))?;
        let (enc, dec, net) = (m.encoder.export()?, m.decoder.export()?, m.net.export()?);
        for (dir, dtype) in [
            (out.to_path_buf(), WeightsDtype::F16),
            (out.join("fp32"), WeightsDtype::F32),
        ] {
            enc.save_encoder(&dir.join("encoder.safetensors"), &spec.encoder, dtype, norm)?;
            dec.save(
                &dir.join("decoder.safetensors"),
                "decoder",
                &spec.decoder,
                dtype,
            )?;
            net.save(
                &dir.join(format!("{name}.safetensors")),
                name,
                head_spec,
                dtype,
            )?;
        }
        // The last logged losses (of this run, or from curve.csv when the
        // checkpoint was already at `steps`), and the validation error now.
        let last = log
            .last()
            .copied()
            .or_else(|| points.iter().rev().find(|p| p.step == step).copied())
            .unwrap_or(nbf::nn::train::trainer::LogPoint {
                step,
                ..Default::default()
            });
        // Validated at the last step already (every checkpoint step is): reuse it.
        let val_last = match log.last() {
            Some(p) if p.step == step && p.val_dpi.is_finite() => p.val_dpi,
            _ => nbf::nn::train::trainer::validate(&m, vl, vp, &candle_core::Device::Cpu)?,
        };
        let manifest = format!(
            "{{\"netspec\":\"{:016x}\",\"light_norm\":\"{}\",\"data\":\"{}\",\"steps\":{},\"batch\":{batch},\"lr\":{lr},\"seed\":{seed},\"final_loss\":{},\"final_l_ed\":{},\"final_l_dpi\":{},\"val_dpi_rel_error\":{}}}\n",
            fnv(format!("{spec:?}").as_bytes()),
            norm.as_str(),
            data.display(),
            last.step,
            json_num(last.loss),
            json_num(last.l_ed),
            json_num(last.l_dpi),
            json_num(val_last)
        );
        std::fs::write(out.join("manifest.json"), manifest)?;
        println!(
            "trained to step {} in {:.0} s: loss {:.4}, validation DPI error {val_last:.4}; weights in {}",
            last.step,
            t0.elapsed().as_secs_f64(),
            last.loss,
            out.display()
        );
        Ok(())
    }

    /// The weights file of `name`: from the heads folder when it has one, else RUN's.
    fn head_file(run: &Path, heads: Option<&Path>, name: &str) -> Option<std::path::PathBuf> {
        let f = format!("{name}.safetensors");
        heads
            .map(|h| h.join(&f))
            .filter(|p| p.exists())
            .or_else(|| Some(run.join(&f)).filter(|p| p.exists()))
    }

    pub fn eval(
        opts: &ContextOptions,
        run: &Path,
        val: &Path,
        sg_maps: usize,
        heads: Option<&Path>,
        view: (&str, u32),
        ship: Option<&Path>,
    ) -> anyhow::Result<()> {
        use nbf::kernels::transport::MapKind;
        use nbf::nn::train::{
            TrainConvNet, TrainMlp, eval,
            trainer::{Head, ProductModel},
        };
        use nbf::nn::{ConvWeights, MlpWeights};
        let spec = NetSpec::default();
        let dev = candle_core::Device::Cpu;
        let t0 = Instant::now();
        let dpi_file = head_file(run, heads, "dpi")
            .ok_or_else(|| anyhow::anyhow!("{}: no dpi.safetensors", run.display()))?;
        let (encoder, norm) =
            ConvWeights::load_encoder(&run.join("encoder.safetensors"), &spec.encoder)?;
        let m = ProductModel {
            spec: spec.clone(),
            head: Head::Dpi,
            encoder: TrainConvNet::from_weights(&spec.encoder, &encoder, &dev)?,
            decoder: TrainConvNet::from_weights(
                &spec.decoder,
                &ConvWeights::load(&run.join("decoder.safetensors"), "decoder", &spec.decoder)?,
                &dev,
            )?,
            net: TrainMlp::from_weights(
                &spec.dpi,
                &MlpWeights::load(&dpi_file, "dpi", &spec.dpi)?,
                &dev,
            )?,
        };
        let load_head = |name: &str, hs: &nbf::nn::MlpSpec| -> anyhow::Result<Option<TrainMlp>> {
            match head_file(run, heads, name) {
                Some(p) => Ok(Some(TrainMlp::from_weights(
                    hs,
                    &MlpWeights::load(&p, name, hs)?,
                    &dev,
                )?)),
                None => Ok(None),
            }
        };
        let tpi = load_head("tpi", &spec.tpi)?;
        let rotation = load_head("rotation", &spec.rotation)?;
        let mut vl = load_kind(val, "light")?;
        apply_light_norm(&mut vl, norm);
        let vt = load_kind(val, "transport")?;
        let vv = load_kind(val, "visibility")?;
        let vb = load_kind(val, "brdf")?;
        let ctx = Context::new(opts)?;
        let scene = nbf::scene::Scene::open(view.0)?;
        let (index, transport) = nbf::nn::train::data::view_maps(
            &ctx,
            &scene,
            view.1,
            view.1,
            spec.encoder.map_size,
            MapKind::Transport,
        )?;
        let sv = eval::ShadedView {
            width: view.1 as usize,
            height: view.1 as usize,
            index,
            transport,
        };
        let mut t = format!(
            "weights: {} (encoder, decoder), {} (DPI){}{}; held-out data {}; shaded view {} at {}x{}\n\n",
            run.display(),
            dpi_file.display(),
            tpi.as_ref().map_or(String::new(), |_| ", TPI".into()),
            rotation
                .as_ref()
                .map_or(String::new(), |_| ", rotation".into()),
            val.display(),
            scene.name,
            view.1,
            view.1
        );
        t += &eval::evaluate(
            &m,
            eval::Heads {
                tpi: tpi.as_ref(),
                rotation: rotation.as_ref(),
            },
            &eval::HeldOut {
                lights: &vl,
                transport: &vt,
                visibility: &vv,
                brdf: &vb,
                view: Some(&sv),
            },
            &eval::EvalOptions {
                sg_maps,
                ..Default::default()
            },
        )?;
        print!("{t}");
        println!("(evaluated in {:.0} s)", t0.elapsed().as_secs_f64());
        std::fs::write(run.join("eval.md"), &t)?;
        if let Some(dir) = ship {
            let (rl, rt) = nbf::nn::train::data::regression_set(&ctx, spec.encoder.map_size, norm)?;
            let reg = nbf::nn::train::trainer::validate(&m, &rl, &[&rt[..]], &dev)?;
            // The TPI and rotation guards, when those heads ship.
            let mut extra = String::new();
            if let Some(net) = &tpi {
                let [tl, tv, tb] =
                    nbf::nn::train::data::regression_tpi_set(&ctx, spec.encoder.map_size, norm)?;
                let mt = ProductModel {
                    spec: spec.clone(),
                    head: Head::Tpi,
                    encoder: m.encoder.clone(),
                    decoder: m.decoder.clone(),
                    net: net.clone(),
                };
                let e = nbf::nn::train::trainer::validate(&mt, &tl, &[&tv[..], &tb[..]], &dev)?;
                extra += &format!(",\"regression_tpi_rel_error\":{e}");
            }
            if let Some(net) = &rotation {
                let e = nbf::nn::train::trainer::rotation_error(&m.encoder, net, &rl)?;
                extra += &format!(",\"regression_rotation_latent_l1\":{e}");
            }
            std::fs::create_dir_all(dir)?;
            let mut files = vec![
                (run.join("encoder.safetensors"), "encoder"),
                (run.join("decoder.safetensors"), "decoder"),
                (dpi_file.clone(), "dpi"),
            ];
            for name in ["tpi", "rotation"] {
                if let Some(p) = head_file(run, heads, name) {
                    files.push((p, name));
                }
            }
            let mut heads_json = Vec::new();
            std::fs::create_dir_all(dir.join("fp32"))?;
            for (src, name) in &files {
                let dst = dir.join(format!("{name}.safetensors"));
                let tmp = dst.with_extension("tmp");
                std::fs::copy(src, &tmp).map_err(|e| anyhow::anyhow!("{}: {e}", src.display()))?;
                std::fs::rename(&tmp, &dst)?;
                // The fp32 master beside it, when the stage wrote one; else
                // from the stage's checkpoint (fp32 parameters).
                let master = src
                    .with_file_name("fp32")
                    .join(format!("{name}.safetensors"));
                let dst = dir.join("fp32").join(format!("{name}.safetensors"));
                if master.exists() {
                    let tmp = dst.with_extension("tmp");
                    std::fs::copy(&master, &tmp)
                        .map_err(|e| anyhow::anyhow!("{}: {e}", master.display()))?;
                    std::fs::rename(&tmp, &dst)?;
                } else {
                    master_from_checkpoint(&spec, src, name, &dst)?;
                }
                // The second stage's manifest, when the file came from one.
                let hm = src.with_file_name(format!("{name}-manifest.json"));
                if let Ok(j) = std::fs::read_to_string(&hm) {
                    heads_json.push(format!("\"{name}\":{}", j.trim()));
                }
            }
            let run_manifest = std::fs::read_to_string(run.join("manifest.json"))?;
            // The training data's manifest, named by the run's manifest ("data":"DIR").
            let data_dir = run_manifest
                .split("\"data\":\"")
                .nth(1)
                .and_then(|r| r.split('"').next())
                .unwrap_or("");
            let data_manifest = std::fs::read(Path::new(data_dir).join("manifest.json"))
                .map_err(|e| anyhow::anyhow!("{data_dir}/manifest.json: {e}"))?;
            let manifest = format!(
                "{{\"run\":{},\"heads\":{{{}}},\"data_manifest_fnv1a\":\"{:016x}\",\"regression_dpi_rel_error\":{reg}{extra},\"eval\":{:?}}}\n",
                run_manifest.trim(),
                heads_json.join(","),
                fnv(&data_manifest),
                t
            );
            let mp = dir.join("manifest.json");
            std::fs::write(mp.with_extension("tmp"), manifest)?;
            std::fs::rename(mp.with_extension("tmp"), &mp)?;
            println!(
                "shipped {} to {} (regression-set DPI error {reg:.5})",
                files.iter().map(|f| f.1).collect::<Vec<_>>().join(", "),
                dir.display()
            );
        }
        Ok(())
    }

    /// Writes the fp32 master of network `name` to `dst` from the
    /// checkpoint of the stage that wrote `src` (NAME-checkpoint.safetensors
    /// beside it for a second-stage head, else the joint stage's
    /// checkpoint.safetensors); nothing when there is none.
    fn master_from_checkpoint(
        spec: &NetSpec,
        src: &Path,
        name: &str,
        dst: &Path,
    ) -> anyhow::Result<()> {
        use nbf::nn::train::dense::DenseTrainer;
        use nbf::nn::train::joint::JointTrainer;
        use nbf::nn::{ConvWeights, MlpWeights};
        let dir = src.parent().unwrap_or(Path::new("."));
        let f32 = WeightsDtype::F32;
        let mlp_spec = match name {
            "dpi" => Some(&spec.dpi),
            "tpi" => Some(&spec.tpi),
            "rotation" => Some(&spec.rotation),
            _ => None,
        };
        let own = dir.join(format!("{name}-checkpoint.safetensors"));
        if let (Some(ms), true) = (mlp_spec, own.exists()) {
            let mut t = DenseTrainer::from_weights(ms, &MlpWeights::random(ms, 0), 0.0)?;
            t.load(&own)
                .map_err(|e| anyhow::anyhow!("{}: {e}", own.display()))?;
            t.export().save(dst, name, ms, f32)?;
            return Ok(());
        }
        let joint = dir.join("checkpoint.safetensors");
        if !joint.exists() {
            return Ok(());
        }
        let mut t = JointTrainer::from_weights(
            spec,
            Head::Dpi,
            &ConvWeights::random(&spec.encoder, 0),
            &ConvWeights::random(&spec.decoder, 0),
            &MlpWeights::random(&spec.dpi, 0),
            0.0,
        )?;
        t.load(&joint)
            .map_err(|e| anyhow::anyhow!("{}: {e}", joint.display()))?;
        match name {
            "encoder" => {
                let norm = nbf::nn::encoder_light_norm(&std::fs::read(src)?, src)?;
                t.encoder
                    .export()
                    .save_encoder(dst, &spec.encoder, f32, norm)?
            }
            "decoder" => t.decoder.export().save(dst, name, &spec.decoder, f32)?,
            "dpi" => t.net.export().save(dst, name, &spec.dpi, f32)?,
            _ => {}
        }
        Ok(())
    }

    /// A JSON number, or null for NaN/Inf (which JSON cannot hold).
    fn json_num(v: f32) -> String {
        if v.is_finite() {
            v.to_string()
        } else {
            "null".into()
        }
    }

    pub fn train_rotation_cli(
        data: &Path,
        val: &Path,
        out: &Path,
        encoder: Option<&Path>,
        t: super::TrainOptionsCli,
        quiet: bool,
    ) -> anyhow::Result<()> {
        let spec = NetSpec::default();
        let enc_path = encoder.ok_or_else(|| {
            anyhow::anyhow!("--head rotation needs --encoder RUN/encoder.safetensors")
        })?;
        let (enc, norm) = nbf::nn::ConvWeights::load_encoder(enc_path, &spec.encoder)?;
        let norm = t.check_light_norm(norm, enc_path)?;
        let (mut lights, mut vl) = (load_kind(data, "light")?, load_kind(val, "light")?);
        apply_light_norm(&mut lights, norm);
        apply_light_norm(&mut vl, norm);
        println!(
            "training rotation on {} lights (encoder {})",
            lights.len(),
            enc_path.display()
        );
        let o = t.options(out)?;
        let bar = if quiet {
            indicatif::ProgressBar::hidden()
        } else {
            indicatif::ProgressBar::new(t.steps as u64)
        };
        let (net, log, step) =
            nbf::nn::train::trainer::train_rotation(&spec, &enc, &lights, &vl, &o, |p| {
                bar.set_position(p.step as u64);
                bar.set_message(format!("latent L1 {:.4}", p.loss));
                if p.val_dpi.is_finite() {
                    bar.println(format!(
                        "step {}: validation latent L1 {:.4}",
                        p.step, p.val_dpi
                    ));
                }
            })?;
        bar.finish_and_clear();
        std::fs::create_dir_all(out.join("fp32"))?;
        let w = net.export()?;
        for (dir, dtype) in [
            (out.to_path_buf(), WeightsDtype::F16),
            (out.join("fp32"), WeightsDtype::F32),
        ] {
            w.save(
                &dir.join("rotation.safetensors"),
                "rotation",
                &spec.rotation,
                dtype,
            )?;
        }
        let val = log
            .iter()
            .rev()
            .find(|p| p.val_dpi.is_finite())
            .map_or(f32::NAN, |p| p.val_dpi);
        std::fs::write(
            out.join("rotation-manifest.json"),
            format!(
                "{{\"encoder\":\"{}\",\"steps\":{step},\"val_latent_l1\":{}}}\n",
                enc_path.display(),
                json_num(val)
            ),
        )?;
        println!(
            "trained rotation to step {step}: validation latent L1 {val:.4}; weights in {}",
            out.display()
        );
        Ok(())
    }

    /// The light maps of `dir` (and of `extra`) and its per-pixel maps of
    /// `kinds`, refused when a kind is missing or a map is not `n`×`n`.
    #[allow(clippy::type_complexity)]
    fn load_maps(
        dir: &Path,
        extra: Option<&Path>,
        kinds: &[&str],
        n: usize,
    ) -> anyhow::Result<(
        Vec<nbf::sphere::octahedral::SphericalMap>,
        Vec<Vec<nbf::sphere::octahedral::SphericalMap>>,
    )> {
        let mut lights = load_kind(dir, "light")?;
        if let Some(e) = extra {
            let more = load_kind(e, "light")?;
            if more.is_empty() {
                anyhow::bail!("{}: no light shards", e.display());
            }
            lights.extend(more);
        }
        let pp: Vec<_> = kinds
            .iter()
            .map(|k| load_kind(dir, k))
            .collect::<Result<_, _>>()?;
        for (what, m) in std::iter::once(("light", &lights)).chain(kinds.iter().copied().zip(&pp)) {
            if m.is_empty() {
                anyhow::bail!("{}: no {what} shards", dir.display());
            }
            if let Some(x) = m.iter().find(|x| x.n != n) {
                anyhow::bail!(
                    "{}: {what} maps of {1}x{1}, the networks take {2}x{2}",
                    dir.display(),
                    x.n,
                    n
                );
            }
        }
        Ok((lights, pp))
    }

    /// The second stage: the DPI/TPI head alone on a fixed encoder's latents (see
    /// `nn::train::latent`); writes OUT/NAME.safetensors, OUT/NAME-manifest.json and
    /// OUT/NAME-curve.{csv,png}.
    #[allow(clippy::too_many_arguments)]
    pub fn train_latent(
        data: &Path,
        extra_lights: Option<&Path>,
        val: &Path,
        out: &Path,
        encoder: &Path,
        init: Option<&Path>,
        head: &str,
        t: super::TrainOptionsCli,
        quiet: bool,
    ) -> anyhow::Result<()> {
        use nbf::nn::train::TrainConvNet;
        use nbf::nn::train::latent::{LatentData, train_head};
        let o = t.options(out)?;
        let spec = NetSpec::default();
        let (kinds, name, head_spec) = match head {
            "dpi" => (&["transport"][..], "dpi", &spec.dpi),
            "tpi" => (&["visibility", "brdf"][..], "tpi", &spec.tpi),
            _ => anyhow::bail!("--head {head:?}: use dpi, tpi or rotation"),
        };
        let dev = candle_core::Device::Cpu;
        let (enc_w, norm) = nbf::nn::ConvWeights::load_encoder(encoder, &spec.encoder)?;
        let norm = t.check_light_norm(norm, encoder)?;
        let enc = TrainConvNet::from_weights(&spec.encoder, &enc_w, &dev)?;
        let init_w = match init {
            Some(p) => nbf::nn::MlpWeights::load(p, name, head_spec)?,
            None => nbf::nn::MlpWeights::random(head_spec, o.seed),
        };
        let t0 = Instant::now();
        let load = |dir: &Path, extra: Option<&Path>, mixes: usize| -> anyhow::Result<LatentData> {
            let (mut lights, pp) = load_maps(dir, extra, kinds, spec.encoder.map_size)?;
            apply_light_norm(&mut lights, norm);
            let refs: Vec<&[_]> = pp.iter().map(|v| &v[..]).collect();
            Ok(LatentData::new(
                &enc, &lights, &refs, mixes, o.seed, norm, &dev,
            )?)
        };
        let train = load(data, extra_lights, t.mixes)?;
        let vald = load(val, None, 0)?;
        println!(
            "training {name} on the latents of {} (fixed): {} lights x {} pixels ({}), validating on all {} x {} pairs; encoded in {:.0} s",
            encoder.display(),
            train.n_lights,
            train.n_pixels,
            kinds.join(" + "),
            vald.n_lights,
            vald.n_pixels,
            t0.elapsed().as_secs_f64()
        );
        std::fs::create_dir_all(out)?;
        let curve = out.join(format!("{name}-curve.csv"));
        if !curve.exists() {
            std::fs::write(&curve, "step,loss,l_ed,l_dpi,val_dpi\n")?;
        }
        let mut csv = std::fs::OpenOptions::new().append(true).open(&curve)?;
        let bar = if quiet {
            indicatif::ProgressBar::hidden()
        } else {
            indicatif::ProgressBar::new(o.steps as u64)
        };
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{spinner} train [{bar:30}] {pos}/{len} {msg} ETA {eta}",
            )?
            .progress_chars("=> "),
        );
        let t1 = Instant::now();
        let mut first_step = None;
        let loss = nbf::nn::train::model::HeadLoss::parse(&t.loss)
            .ok_or_else(|| anyhow::anyhow!("--loss {:?}: use relative or shared", t.loss))?;
        let (net, log, step) =
            train_head(name, head_spec, &init_w, &train, &vald, &o, loss, |p| {
                use std::io::Write;
                let s0 = *first_step.get_or_insert(p.step);
                let rate = (p.step - s0 + 1) as f64 / t1.elapsed().as_secs_f64().max(1e-9);
                bar.set_position(p.step as u64);
                bar.set_message(format!("rel. error {:.4} {rate:.1} steps/s", p.loss));
                let _ = writeln!(csv, "{},{},,{},{}", p.step, p.loss, p.l_dpi, p.val_dpi);
                if p.val_dpi.is_finite() {
                    bar.println(format!(
                        "step {}: validation {name} relative error {:.4} ({rate:.1} steps/s)",
                        p.step, p.val_dpi
                    ));
                }
            })?;
        bar.finish_and_clear();
        drop(csv);
        let points = nbf::nn::train::curve::read_csv(&curve)?;
        nbf::nn::train::curve::plot(&points, &out.join(format!("{name}-curve.png")))?;
        std::fs::create_dir_all(out.join("fp32"))?;
        let w = net.export()?;
        for (dir, dtype) in [
            (out.to_path_buf(), WeightsDtype::F16),
            (out.join("fp32"), WeightsDtype::F32),
        ] {
            w.save(
                &dir.join(format!("{name}.safetensors")),
                name,
                head_spec,
                dtype,
            )?;
        }
        let val_last = match log.last() {
            Some(p) if p.step == step && p.val_dpi.is_finite() => p.val_dpi,
            _ => vald.error(&net)?,
        };
        let last_loss = log.last().map_or(f32::NAN, |p| p.loss);
        std::fs::write(
            out.join(format!("{name}-manifest.json")),
            format!(
                "{{\"encoder\":\"{}\",\"encoder_fnv1a\":\"{:016x}\",\"init\":\"{}\",\"data\":\"{}\",\"extra_lights\":\"{}\",\"lights\":{},\"mixes\":{},\"pixels\":{},\"steps\":{step},\"batch\":{},\"lr\":{},\"seed\":{},\"loss\":\"{}\",\"final_loss\":{},\"val_rel_error\":{}}}\n",
                encoder.display(),
                fnv(&std::fs::read(encoder)?),
                init.map_or("he".into(), |p| p.display().to_string()),
                data.display(),
                extra_lights.map_or(String::new(), |p| p.display().to_string()),
                train.n_lights - train.mixes.len(),
                train.mixes.len(),
                train.n_pixels,
                o.batch,
                o.lr,
                o.seed,
                loss.name(),
                json_num(last_loss),
                json_num(val_last)
            ),
        )?;
        println!(
            "trained {name} to step {step} in {:.0} s: validation relative error {val_last:.4} (all pairs); weights in {}",
            t1.elapsed().as_secs_f64(),
            out.display()
        );
        Ok(())
    }

    fn fnv(b: &[u8]) -> u64 {
        let mut h = 0xcbf29ce484222325u64;
        for &x in b {
            h ^= x as u64;
            h = h.wrapping_mul(0x100000001b3);
        }
        h
    }
}
