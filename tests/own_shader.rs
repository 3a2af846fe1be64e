//! `glsl/include/nbf_shade.glsl` in an engine's own shaders — the compute
//! and the fragment shader of `examples/own_shader.rs`, run through that
//! example's own pass — against nbf's fused kernel and the scalar
//! reference on the same latents (DPI and TPI), against nbf's renderer on a
//! scene, and refused at pipeline creation when compiled for other
//! bindings or another precision. Lavapipe, validation on.
mod common;

#[path = "../examples/own_shader/pass.rs"]
#[allow(dead_code)]
mod pass;

use common::Rng;
use half::f16;
use nbf::kernels::encoder::Encoder;
use nbf::kernels::mlp::{FusedMlp, Items};
use nbf::kernels::{Precision, Rows, reference};
use nbf::nn::{MlpSpec, MlpWeights};
use nbf::render::light_path::LightPath;
use nbf::shade::{ShaderInterface, ShaderNet};
use nbf::sphere::builtin_sky;
use nbf::sphere::rotation::{axis_angle, to_r6};
use nbf::vk::Context;
use nbf::{App, Models, NeuralShading, PrecomputeOptions, Scene};
use pass::{Frame, LightingPass};

/// An odd G-buffer: 23 x 17 pixels, every fifth one background.
const SIZE: (u32, u32) = (23, 17);

fn gbuffer_rows() -> (Vec<u32>, usize) {
    let mut rows = Vec::new();
    let mut n = 0;
    for px in 0..(SIZE.0 * SIZE.1) {
        if px % 5 == 3 {
            rows.push(u32::MAX);
        } else {
            rows.push(n as u32);
            n += 1;
        }
    }
    (rows, n)
}

/// Where a pass's light term comes from: a row of the test's own, or a
/// renderer's light path.
enum LightSource<'a> {
    Row(&'a Rows),
    Path(&'a LightPath),
}

/// Runs the example's pass over `latents` under the light term of
/// `light`; returns the compute and the fragment image.
fn run_pass(
    ctx: &Context,
    net: &ShaderNet,
    shaders: &pass::Shaders,
    rows: &[u32],
    latents: &[f16],
    light: LightSource<'_>,
    scale: [f32; 3],
) -> [Vec<[f32; 4]>; 2] {
    let pass = LightingPass::new(ctx, net, shaders, SIZE, rows, latents).unwrap();
    let readers =
        ash::vk::PipelineStageFlags::COMPUTE_SHADER | ash::vk::PipelineStageFlags::FRAGMENT_SHADER;
    ctx.run(|rec| {
        match light {
            LightSource::Row(row) => net.record_light_term_from_row(rec, row, readers)?,
            LightSource::Path(path) => net.record_light_term(rec, path, readers)?,
        }
        let frame = Frame {
            light_scale: [scale[0], scale[1], scale[2], 0.0],
            background: [-7.0; 4],
        };
        // SAFETY: nbf's recording command buffer on the pass's device; the
        // pass's images are idle.
        unsafe { pass.record(rec.command_buffer(), &frame) };
        Ok(())
    })
    .unwrap();
    pass.read().unwrap()
}

/// Checks both images, pixel by pixel, against `want` (RGB per shaded
/// item, in the order of `rows`) within `tol` per value; background pixels
/// must hold the background colour.
fn check_images(images: &[Vec<[f32; 4]>; 2], rows: &[u32], want: &[f32], tol: &[f64], what: &str) {
    for (img, stage) in images.iter().zip(["compute", "fragment"]) {
        for (px, &row) in rows.iter().enumerate() {
            if row == u32::MAX {
                assert_eq!(img[px][0], -7.0, "{what} {stage}: background pixel {px}");
                continue;
            }
            for (c, &got) in img[px][..3].iter().enumerate() {
                let i = row as usize * 3 + c;
                let err = (got as f64 - want[i] as f64).abs();
                assert!(
                    err <= tol[i],
                    "{what} {stage}: pixel {px} channel {c}: got {got}, want {}, err {err:e} > tol {:e}",
                    want[i],
                    tol[i]
                );
            }
        }
    }
}

/// The reference of `spec` on rows of [light, latents], and the fused
/// kernel's tolerance for each output (`common::mlp_tolerance`).
fn reference_and_tolerance(
    spec: &MlpSpec,
    w: &MlpWeights,
    light: &[f32],
    latents: &[f16],
    n: usize,
    p: Precision,
) -> (Vec<f32>, Vec<f64>) {
    let per = latents.len() / n;
    let x: Vec<f32> = (0..n)
        .flat_map(|r| {
            light
                .iter()
                .copied()
                .chain(latents[r * per..(r + 1) * per].iter().map(|h| h.to_f32()))
        })
        .collect();
    let want = reference::mlp(spec, w, &x, n, |v| p.round(v));
    let scale = reference::mlp_abs_scale(spec, w, &x, n);
    let tol = (0..want.len())
        .map(|i| common::mlp_tolerance(spec, p, scale[i] as f64, want[i] as f64))
        .collect();
    (want, tol)
}

/// DPI and TPI with the shipped weights, in every precision, on random
/// latents: the include through both shaders against the scalar reference
/// and against nbf's own fused kernel on the same rows, each within the
/// fused kernel's tolerance (its declared bound against the reference;
/// against the kernel, twice that, both being within it of the reference).
#[test]
fn include_matches_the_fused_kernel_and_the_reference() {
    let ctx = common::ctx();
    let models = Models::shipped().unwrap();
    let (rows, n) = gbuffer_rows();
    for p in Precision::ALL {
        // fp16 arithmetic is emulated on lavapipe, several times slower:
        // there the DPI net only.
        let nets = match p {
            Precision::F16Arith => vec![(&models.spec.dpi, &models.dpi)],
            _ => vec![
                (&models.spec.dpi, &models.dpi),
                (&models.spec.tpi, &models.tpi),
            ],
        };
        for (spec, weights) in nets {
            let w = weights.rounded(|v| p.round(v));
            let mut rng = Rng::new(41 + spec.input_width() as u64);
            let lw = spec.inputs[0];
            let light: Vec<f32> = rng.vec(lw, 1.0).into_iter().map(|v| p.round(v)).collect();
            let per = spec.input_width() - lw;
            let latents: Vec<f16> = rng
                .vec(n * per, 1.0)
                .into_iter()
                .map(f16::from_f32)
                .collect();
            let net = ShaderNet::new(&ctx, spec, &w, p).unwrap();
            let light_row = Rows::upload(&ctx, "light", &light, 1, lw, Precision::F32).unwrap();
            let (want, tol) = reference_and_tolerance(spec, &w, &light, &latents, n, p);
            // The weights as a texel buffer (fp16 storage) and as a storage buffer.
            let mut variants = vec![pass::storage_buffer_shaders(p)];
            if pass::shaders(p).texel_weights {
                variants.push(pass::shaders(p));
            }
            let mut images = Vec::new();
            for shaders in &variants {
                let img = run_pass(
                    &ctx,
                    &net,
                    shaders,
                    &rows,
                    &latents,
                    LightSource::Row(&light_row),
                    [1.0; 3],
                );
                let what = format!("{} {p:?} texel {}", spec.name, shaders.texel_weights);
                check_images(&img, &rows, &want, &tol, &format!("{what} vs reference"));
                images.push((what, img));
            }
            // nbf's own kernel on the same rows and light.
            let fused = FusedMlp::new(&ctx, spec, &w, p, true).unwrap();
            let lat32: Vec<f32> = latents.iter().map(|h| h.to_f32()).collect();
            let x = Rows::upload(&ctx, "x", &lat32, n, per, p).unwrap();
            let y = Rows::new(&ctx, "y", n, 3, p).unwrap();
            ctx.run(|rec| {
                fused.record_light(rec, &light_row)?;
                fused.record(rec, &x, &y, Items::All)
            })
            .unwrap();
            let kernel = y.read(&ctx).unwrap();
            let tol2: Vec<f64> = tol.iter().map(|t| 2.0 * t).collect();
            for (what, img) in &images {
                check_images(
                    img,
                    &rows,
                    &kernel,
                    &tol2,
                    &format!("{what} vs nbf's kernel"),
                );
            }
        }
    }
    common::assert_clean(&ctx);
}

/// A scene as `nbf render` shades it (the built-in box, its precomputed
/// latents, the built-in sky, unrotated and turned 40°): both shaders'
/// images equal nbf's renderer's within the fused kernel's tolerance,
/// derived from the reference on the renderer's own light row.
#[test]
fn scene_images_match_nbf_render() {
    let ctx = common::ctx();
    let p = Precision::F16Storage;
    let models = Models::shipped().unwrap();
    let scene = Scene::open("builtin:box").unwrap();
    let encoder = Encoder::new(&ctx, &models.spec.encoder, models.pixel_encoder(), p).unwrap();
    let opts = PrecomputeOptions {
        width: SIZE.0,
        height: SIZE.1,
        target: App::Dpi,
        batch: 128,
    };
    let (latents, _) =
        nbf::precompute::precompute(&ctx, &scene, &encoder, &opts, |_, _, _| {}).unwrap();
    let mut rows = vec![u32::MAX; (SIZE.0 * SIZE.1) as usize];
    for (row, &px) in latents.index.iter().enumerate() {
        rows[px as usize] = row as u32;
    }
    let n = latents.index.len();
    assert!(n > 100, "the box covers {n} pixels");
    let mut shading = NeuralShading::new(&ctx, &models, &latents, p).unwrap();
    shading
        .set_light(&ctx, &builtin_sky(models.spec.encoder.map_size))
        .unwrap();
    let net = ShaderNet::for_app(&ctx, &models, App::Dpi, p).unwrap();
    let w = models.dpi.rounded(|v| p.round(v));
    for turn in [None, Some(40.0f32)] {
        let r6 = turn.map(|d| to_r6(&axis_angle([0.0, 0.0, 1.0], d.to_radians())));
        let (rgb, _) = shading.frame(&ctx, r6).unwrap();
        let light = shading.light_mut().read_row(&ctx, r6).unwrap();
        let s = shading.light_scale().map(|x| x as f32);
        let images = run_pass(
            &ctx,
            &net,
            &pass::shaders(p),
            &rows,
            &latents.data,
            LightSource::Path(shading.light()),
            s,
        );
        let (want, tol) =
            reference_and_tolerance(&models.spec.dpi, &w, &light, &latents.data, n, p);
        let scaled =
            |v: &[f32]| -> Vec<f32> { v.iter().enumerate().map(|(i, x)| x * s[i % 3]).collect() };
        let tol_s: Vec<f64> = tol
            .iter()
            .enumerate()
            .map(|(i, t)| t * s[i % 3] as f64 * 1.0001)
            .collect();
        let what = format!("box at {turn:?}°");
        check_images(
            &images,
            &rows,
            &scaled(&want),
            &tol_s,
            &format!("{what} vs reference"),
        );
        let own: Vec<f32> = rgb.iter().flatten().copied().collect();
        let tol2: Vec<f64> = tol_s.iter().map(|t| 2.0 * t).collect();
        check_images(
            &images,
            &rows,
            &own,
            &tol2,
            &format!("{what} vs nbf render"),
        );
    }
    common::assert_clean(&ctx);
}

/// Shaders compiled for another interface are refused by the check the
/// pass runs before creating its pipelines, with the macro named.
#[test]
fn mismatched_shaders_are_refused_at_pipeline_creation() {
    let ctx = common::ctx();
    let models = Models::shipped().unwrap();
    let (rows, n) = gbuffer_rows();
    let latents = vec![f16::ZERO; n * 192];
    let net = ShaderNet::for_app(&ctx, &models, App::Dpi, Precision::F16Storage).unwrap();
    let err = |shaders: pass::Shaders| match LightingPass::new(
        &ctx, &net, &shaders, SIZE, &rows, &latents,
    ) {
        Ok(_) => panic!("a mismatched shader was accepted"),
        Err(e) => e.to_string(),
    };
    let f16s = pass::storage_buffer_shaders(Precision::F16Storage);
    let f32s = pass::storage_buffer_shaders(Precision::F32);
    let e = err(pass::Shaders {
        comp: f32s.comp,
        ..f16s
    });
    assert!(
        e.contains("own_shader.comp") && e.contains("32-bit") && e.contains("NBF_F16S"),
        "{e}"
    );
    let e = err(pass::Shaders {
        frag: f32s.frag,
        ..f16s
    });
    assert!(
        e.contains("own_shader.frag") && e.contains("NBF_F16S"),
        "{e}"
    );
    let binding6: &[u8] = include_bytes!("../spv/example_own_shader_comp_f16s_binding6.spv");
    let e = err(pass::Shaders {
        comp: binding6,
        ..f16s
    });
    assert!(
        e.contains("binding 6") && e.contains("binding 2") && e.contains("NBF_BINDING"),
        "{e}"
    );
    // A storage-buffer module where the interface says texel buffer, and
    // the other way round.
    let texel = pass::shaders(Precision::F16Storage);
    assert!(texel.texel_weights);
    let e = err(pass::Shaders {
        comp: f16s.comp,
        ..texel
    });
    assert!(
        e.contains("storage buffer") && e.contains("NBF_WEIGHTS_TEXEL"),
        "{e}"
    );
    let e = err(pass::Shaders {
        frag: texel.frag,
        ..f16s
    });
    assert!(
        e.contains("own_shader.frag") && e.contains("NBF_WEIGHTS_TEXEL"),
        "{e}"
    );
    // The Rust side told another first constant id than the shader's.
    let other = ShaderInterface {
        first_constant_id: 0,
        ..pass::IFACE
    };
    let e = net
        .check_module("own_shader.comp", f16s.comp, &other)
        .unwrap_err()
        .to_string();
    assert!(e.contains("NBF_CONSTANT_ID"), "{e}");
    let e = net
        .check_module("junk", b"not a module, just text", &pass::IFACE)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("junk") && e.contains("not a SPIR-V module"),
        "{e}"
    );
    // And the matching shaders pass the same check.
    net.check_module("own_shader.comp", f16s.comp, &pass::IFACE)
        .unwrap();
    net.check_module("own_shader.frag", f16s.frag, &pass::IFACE)
        .unwrap();
    net.check_module("own_shader.comp", texel.comp, &texel.iface())
        .unwrap();
    common::assert_clean(&ctx);
}
