//! `nbf self-check`: a check of the kernels on one synthetic DPI frame.

use std::time::Instant;

use nbf::kernels::mlp::{FusedMlp, IndexList, Items};
use nbf::kernels::reference;
use nbf::kernels::{Precision, Rows};
use nbf::nn::{MlpSpec, MlpWeights, NetSpec};
use nbf::vk::{Context, ContextOptions, Profile};

use crate::apps::Requested;

#[derive(clap::Args)]
/// Arguments of `nbf self-check`.
pub struct SelfCheckArgs {
    /// Frame width and height in pixels (rows = width * height).
    #[arg(long, default_value_t = 256)]
    pub size: usize,
}

/// Seeded values in [-scale, scale).
fn seeded(len: usize, seed: u64, scale: f32) -> Vec<f32> {
    let mut s = nbf::hash::Lcg(seed);
    (0..len)
        .map(|_| (s.unit() as f32 * 2.0 - 1.0) * scale)
        .collect()
}

pub fn self_check(opts: &ContextOptions, requested: Requested, size: usize) -> anyhow::Result<()> {
    let t0 = Instant::now();
    let ctx = Context::new(opts)?;
    let p = requested.precision(&ctx)?;
    let variant = requested.mlp_variant(&ctx)?;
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
    let net = FusedMlp::with_variant(&ctx, &spec, &weights, p, true, variant)?;
    let lw = spec.inputs[0];
    let tw = net.row_input_width();
    let valid = disc_pixels(size);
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
    let got = rgb.read(&ctx)?;
    let (checked, max_rel, untouched) =
        against_reference(&spec, &weights, p, &z_light, &z_t, &valid, &got);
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

/// The "G-buffer": pixels inside a disc are hits, the rest background.
fn disc_pixels(size: usize) -> Vec<u32> {
    let c = (size as f32 - 1.0) / 2.0;
    (0..(size * size) as u32)
        .filter(|&i| {
            let (x, y) = (
                (i as usize % size) as f32 - c,
                (i as usize / size) as f32 - c,
            );
            x * x + y * y <= c * c
        })
        .collect()
}

/// The frame `got` against the scalar reference on 64 of the `valid`
/// pixels (full concatenated input): the pixels checked, the largest
/// relative error, and whether the background was left untouched.
fn against_reference(
    spec: &MlpSpec,
    weights: &MlpWeights,
    p: Precision,
    z_light: &[f32],
    z_t: &[f32],
    valid: &[u32],
    got: &[f32],
) -> (usize, f64, bool) {
    let n = got.len() / 3;
    let tw = z_t.len() / n.max(1);
    // Check 64 valid pixels against the scalar reference (full concatenated input).
    let step = (valid.len() / 64).max(1);
    let mut max_rel = 0f64;
    let mut checked = 0;
    for &px in valid.iter().step_by(step) {
        let px = px as usize;
        let mut input: Vec<f32> = z_light.to_vec();
        input.extend_from_slice(&z_t[px * tw..(px + 1) * tw]);
        let want = reference::mlp(spec, weights, &input, 1, |v| p.round(v));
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
    (checked, max_rel, untouched)
}
