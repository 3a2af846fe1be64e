//! `nbf info`: the devices, the chosen one's capabilities and limits, and
//! the kernel variants it uses.

use nbf::kernels::dense::{Activation, Dense, DenseShape};
use nbf::kernels::mlp::{FusedMlp, MlpVariant};
use nbf::nn::{MlpWeights, NetSpec};
use nbf::vk::{Context, ContextOptions};

use crate::apps::Requested;

pub fn info(opts: &ContextOptions, requested: Requested) -> anyhow::Result<()> {
    println!("Vulkan devices:");
    for d in Context::list_devices()? {
        println!("  {d}");
    }
    let ctx = Context::new(opts)?;
    let c = ctx.caps();
    print_capabilities(c);
    print_limits(&c.limits);
    let p = requested.precision(&ctx)?;
    let variant = requested.mlp_variant(&ctx)?;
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
    let coop = if c.cooperative_matrix.is_empty() {
        "none".to_string()
    } else {
        c.cooperative_matrix
            .iter()
            .map(|s| s.to_string())
            .collect::<Vec<_>>()
            .join(", ")
    };
    println!("  VK_NV_cooperative_matrix:  {coop}");
    println!(
        "  MLP kernel:                {} (chosen for this device: {})",
        variant.name(),
        MlpVariant::for_device(c).name()
    );
    for v in MlpVariant::ALL {
        if let Some(why) = v.unsupported_reason(c) {
            println!("    {:<12} not available: {why}", v.name());
        }
    }
    let net = NetSpec::default();
    // DPI and TPI with the first-layer split, as the renderer runs them.
    for (spec, split) in [(&net.dpi, true), (&net.tpi, true), (&net.rotation, false)] {
        let w = MlpWeights::random(spec, 1);
        let m = FusedMlp::with_variant(&ctx, spec, &w, p, split, variant)?;
        println!(
            "  MLP {:<9} {:?}: {} ({})",
            spec.name,
            spec.widths(),
            m.name(),
            m.variant().name()
        );
    }
    if ctx.validation().errors() + ctx.validation().warnings() > 0 {
        anyhow::bail!("the validation layer reported problems (see above)");
    }
    Ok(())
}

/// What the device offers and what nbf enabled.
fn print_capabilities(c: &nbf::vk::Capabilities) {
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
}

/// The limits nbf respects.
fn print_limits(l: &nbf::vk::Limits) {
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
}
