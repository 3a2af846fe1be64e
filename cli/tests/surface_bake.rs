//! Surface bakes: a tiny `nbf bake --surface` lowers its held-out error,
//! its folder holds the points and their latents through the baked
//! encoder, `--weights` renders from them at a camera the bake never saw
//! (the very frame the library shades from the folder), and a damaged or
//! mismatched folder is refused naming the file.
#[path = "../../tests/common/mod.rs"]
mod common;
mod run;

use std::path::Path;

use nbf::kernels::Precision;
use nbf::kernels::encoder::Encoder;
use nbf::nn::models::Models;
use nbf::nn::models::PIXEL_ENCODER_FILE;
use nbf::precompute::App;
use nbf::precompute::surface::precompute_surface;
use nbf::precompute::surface_file::{SURFACE_FILE, read_surface_file, write_surface_file};
use nbf::render::baked::{MANIFEST, STATE, baked_for, load_baked_surface};
use nbf::render::surface::{ShadeMode, SurfaceShading};
use nbf::scene::Scene;
use nbf::scene::surface::SurfacePoints;
use nbf::sphere::builtin_sky;
use nbf_train::bake::{BakeLight, BakeOptions, BakeSamples, Progress, bake};
use run::{failed, nbf, ok};

const EDGE: f32 = 1.0;
const CAMERA: &str = "eye=6:-5:4";

/// The box scene's points at edges of 1 (669 points) under the built-in
/// sky: 8 training angles and 2 held out, 150 points trained on (of the
/// 201 that 30 % would take), 60 held-out points validated on.
fn tiny(out: &Path, steps: usize) -> BakeOptions {
    let mut o = BakeOptions::new(App::Dpi, out);
    o.samples = BakeSamples::Surface {
        max_edge: Some(EDGE),
    };
    o.held_out_sample = 60;
    o.max_train = Some(150);
    o.rotations = 8;
    o.held_out_rotations = 2;
    o.batch = 256;
    o.lr = 1e-3;
    o.steps = steps;
    o.precision = Precision::F16Storage;
    o
}

/// The device, the shipped networks, the box scene and the built-in sky.
fn box_under_sky() -> (nbf::vk::Context, Models, Scene, [BakeLight; 1]) {
    let models = Models::shipped().unwrap();
    let n = models.spec.encoder.map_size;
    let lights = [BakeLight {
        name: "builtin:sky".into(),
        map: builtin_sky(n),
    }];
    let scene = Scene::open("builtin:box").unwrap();
    (common::ctx(), models, scene, lights)
}

/// The pixels of an EXR the CLI wrote.
fn read_exr(path: &Path) -> Vec<[f32; 3]> {
    use exr::prelude::*;
    let img = read_first_rgba_layer_from_file(
        path,
        |res, _| vec![[0f32; 3]; res.width() * res.height()],
        |px: &mut Vec<[f32; 3]>, pos, (r, g, b, _a): (f32, f32, f32, f32)| {
            px[pos.y() * 32 + pos.x()] = [r, g, b];
        },
    )
    .expect("reads the EXR");
    img.layer_data.channel_data.pixels
}

#[test]
fn a_tiny_surface_bake_renders_any_camera_through_weights() {
    let (ctx, models, scene, lights) = box_under_sky();
    let n = models.spec.encoder.map_size;
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("baked");
    // The latents as the baked encoder gives them (no refinement): checked
    // against the device's encoder below.
    let mut o = tiny(&out, 150);
    o.refine.steps = 0;
    let r = bake(&ctx, &scene, &models, &lights, &o, |_| {}).unwrap();
    common::assert_clean(&ctx);
    assert!(r.refined.is_none());
    let s = r.surface.as_ref().expect("a surface report");
    let points = SurfacePoints::tessellate(&scene, Some(EDGE)).unwrap();
    assert_eq!((s.points, r.valid_pixels), (points.len(), points.len()));
    assert_eq!((r.train_pixels, r.held_out_pixels), (150, 60));
    // The shipped head errs by 0.77 on the held-out points at the held-out
    // angles (the box's flat faces under the sky are far from its training
    // data); 150 steps bring that to 0.022 (measured), asserted below a tenth.
    let (b, a) = (r.before, r.after);
    println!("before {b:?}\nafter {a:?}");
    assert!(
        a.held_out_rotations.rel * 10.0 < b.held_out_rotations.rel,
        "{b:?} -> {a:?}"
    );
    // The folder's latents are the baked encoder's of every point: the
    // bake's fp32 chain on the CPU, rounded to fp16, against the surface
    // precompute's kernels in fp32 on the device rounded the same way. The
    // two chains sum the same products in other orders through four layers
    // of 1,024-term sums, which moves a latent by up to ~1e-4 of the
    // latents' largest magnitude (measured 1.1e-4 on this bake); rounding
    // to fp16 then adds at most one step (2^-10 relative). Allowed: one
    // step plus 4e-4 of that magnitude.
    let baked = Models::load(&out).unwrap();
    assert_ne!(baked.pixel_encoder().layers, models.pixel_encoder().layers);
    let file = read_surface_file(&out.join(SURFACE_FILE)).unwrap();
    assert_eq!(file.surface.mesh.positions, points.mesh.positions);
    assert_eq!(file.surface.mesh.triangles, points.mesh.triangles);
    let enc = Encoder::new(
        &ctx,
        &baked.spec.encoder,
        baked.pixel_encoder(),
        Precision::F32,
    )
    .unwrap();
    let (fresh, _) =
        precompute_surface(&ctx, &scene, &points, &enc, 64, Vec::new(), |_, _, _, _| {
            Ok(())
        })
        .unwrap();
    assert_eq!(
        (file.latents.index.len(), file.latents.latent),
        (fresh.index.len(), fresh.latent)
    );
    let scale = fresh
        .data
        .iter()
        .map(|b| b.to_f32().abs())
        .fold(0f32, f32::max);
    let worst = file
        .latents
        .data
        .iter()
        .zip(&fresh.data)
        .map(|(a, b)| {
            let (a, b) = (a.to_f32(), b.to_f32());
            (a - b).abs() / (b.abs() * 2f32.powi(-10) + 4e-4 * scale)
        })
        .fold(0f32, f32::max);
    assert!(worst <= 1.0, "{worst} times the allowed difference");
    assert!(baked_for(&out).unwrap().expect("a manifest").surface);

    // `nbf render --weights` at a camera of its own: the frame the library
    // shades from the folder, and nothing traced but the frame's rays and
    // the ground truth.
    let render_out = dir.path().join("render");
    let w = out.to_str().unwrap();
    let o = render_out.to_str().unwrap();
    let args = [
        "--precision",
        "f16s",
        "render",
        "--scene",
        "builtin:box",
        "--env",
        "builtin:sky",
        "--weights",
        w,
        "--camera",
        CAMERA,
        "--res",
        "32x32",
        "--out",
        o,
        "--quiet",
    ];
    let text = ok(&nbf(&args));
    assert!(text.contains("latents of the bake"), "{text}");
    assert!(!text.contains("shadow rays traced"), "{text}");
    let mut camera_scene = Scene::open("builtin:box").unwrap();
    camera_scene.camera = camera_scene.camera.with_spec(CAMERA).unwrap();
    let loaded = load_baked_surface(&out, Some(&scene)).unwrap();
    let p = Precision::F16Storage;
    let mut sh = SurfaceShading::new(
        &ctx,
        &baked,
        &loaded.surface,
        &loaded.latents,
        ShadeMode::Points,
        (32, 32),
        p,
    )
    .unwrap();
    sh.set_light(&ctx, &builtin_sky(n)).unwrap();
    sh.frame(&ctx, &camera_scene.camera, None).unwrap();
    let want = sh.read_rgb(&ctx).unwrap();
    common::assert_clean(&ctx);
    let got = read_exr(&render_out.join("render-neural.exr"));
    // The same kernels on the same inputs in the same precision: the EXR
    // holds the frame's f32 values, so they agree to the last bit.
    assert_eq!(got.len(), want.len());
    assert!(got.iter().zip(&want).all(|(g, w)| g == w));
    assert!(want.iter().any(|c| c[0] > 0.0));
    compare_from_the_points(dir.path(), &out);
    bench_from_the_points(dir.path(), &out);
    damaged_folders_are_refused(dir.path(), &out);
}

/// `nbf compare --weights --exact-points` on a surface bake: every
/// method's frame, the exact products at the points interpolated the same
/// way (closer to the truth than the 31 wavelet details), and each frame's
/// DSSIM inside the band around the ground truth's sharp edges.
fn compare_from_the_points(root: &Path, out: &Path) {
    let cmp_out = root.join("compare");
    let args = [
        "compare",
        "--scene",
        "builtin:box",
        "--env",
        "builtin:sky",
        "--weights",
        out.to_str().unwrap(),
        "--camera",
        CAMERA,
        "--res",
        "32x32",
        "--exact-points",
        "--no-cache",
        "--quiet",
        "--out",
        cmp_out.to_str().unwrap(),
    ];
    let text = ok(&nbf(&args));
    assert!(text.contains("sharp edges of the ground truth"), "{text}");
    let csv = std::fs::read_to_string(cmp_out.join("metrics.csv")).unwrap();
    let dssim = |method: &str| -> f64 {
        let line = csv
            .lines()
            .find(|l| l.starts_with(&format!("{method},")))
            .unwrap_or_else(|| panic!("{method} in {csv}"));
        line.split(',').nth(3).unwrap().parse().unwrap()
    };
    assert!(dssim("points exact") < dssim("wavelet"), "{csv}");
    let edges = std::fs::read_to_string(cmp_out.join("edges.csv")).unwrap();
    for method in ["neural,", "sh,", "wavelet,", "sg,", "points exact,"] {
        assert!(
            edges.lines().any(|l| l.starts_with(method)),
            "{method} in {edges}"
        );
    }
}

/// `nbf bench --weights` on a surface bake: the neural frame from its
/// points, every basis at every budget on the same points and
/// interpolation, and the storage each needs to match neural.
fn bench_from_the_points(root: &Path, out: &Path) {
    let bench_out = root.join("bench");
    let w = out.to_str().unwrap();
    let args = [
        "bench",
        "--scene",
        "builtin:box",
        "--weights",
        w,
        "--camera",
        CAMERA,
        "--res",
        "16x16",
        "--scales",
        "1,2",
        "--rotations",
        "1",
        "--sg-max",
        "16",
        "--no-cache",
        "--quiet",
        "--out",
        bench_out.to_str().unwrap(),
    ];
    let text = ok(&nbf(&args));
    assert!(text.contains("DPI from surface points"), "{text}");
    let csv = std::fs::read_to_string(bench_out.join("bench.csv")).unwrap();
    // neural, SH 7 and 10, wavelets 31 and 63, SG 16: one frame each.
    assert_eq!(csv.lines().count(), 1 + 6, "{csv}");
    assert!(
        csv.contains("neural,dpi,64,") && csv.contains("points"),
        "{csv}"
    );
    for method in ["sh,", "wavelet,", "sg,"] {
        assert!(
            csv.lines().any(|l| l.starts_with(method)),
            "{method} in {csv}"
        );
    }
    let md = std::fs::read_to_string(bench_out.join("bench.md")).unwrap();
    assert!(
        md.contains("storage each basis needs to match neural"),
        "{md}"
    );
    assert!(bench_out.join("pareto.png").exists());
}

/// A copy of the baked folder `out` in `root/name`.
fn copy_of(root: &Path, out: &Path, name: &str) -> std::path::PathBuf {
    let to = root.join(name);
    std::fs::create_dir_all(&to).unwrap();
    for e in std::fs::read_dir(out).unwrap() {
        let e = e.unwrap();
        if e.file_type().unwrap().is_file() {
            std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
        }
    }
    to
}

fn render_with(weights: &Path, scene: &str, extra: &[&str]) -> String {
    let w = weights.to_str().unwrap();
    let o = weights.join("render-out");
    let mut args = vec![
        "render",
        "--scene",
        scene,
        "--env",
        "builtin:sky",
        "--weights",
        w,
        "--res",
        "16x16",
        "--quiet",
        "--out",
    ];
    args.push(o.to_str().unwrap());
    args.extend_from_slice(extra);
    failed(&nbf(&args))
}

/// Corrupt, missing and mismatched surface files, another scene and
/// another tessellation: each refused with the file or the option named.
fn damaged_folders_are_refused(root: &Path, out: &Path) {
    let flipped = copy_of(root, out, "flipped");
    let f = flipped.join(SURFACE_FILE);
    let mut bytes = std::fs::read(&f).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x10;
    std::fs::write(&f, bytes).unwrap();
    let e = render_with(&flipped, "builtin:box", &[]);
    assert!(e.contains(SURFACE_FILE) && e.contains("checksum"), "{e}");

    let missing = copy_of(root, out, "missing");
    std::fs::remove_file(missing.join(SURFACE_FILE)).unwrap();
    let e = render_with(&missing, "builtin:box", &[]);
    assert!(e.contains(SURFACE_FILE), "{e}");

    // Points of another scene under this bake's manifest.
    let swapped = copy_of(root, out, "swapped");
    let mut s = read_surface_file(&swapped.join(SURFACE_FILE)).unwrap();
    s.scene_key ^= 1;
    write_surface_file(&swapped.join(SURFACE_FILE), &s).unwrap();
    let e = render_with(&swapped, "builtin:box", &[]);
    assert!(
        e.contains(SURFACE_FILE) && e.contains("another scene"),
        "{e}"
    );

    let e = render_with(out, "builtin:sphere", &[]);
    assert!(
        e.contains("bake.json") && e.contains("baked for builtin:box"),
        "{e}"
    );
    let e = render_with(out, "builtin:box", &["--max-edge", "0.5"]);
    assert!(
        e.contains("--max-edge") && e.contains("leave --max-edge out"),
        "{e}"
    );
}

#[test]
fn surface_bakes_of_what_they_cannot_bake_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("glossy");
    let o = out.to_str().unwrap();
    let args = [
        "bake",
        "--scene",
        "builtin:glossy",
        "--env",
        "builtin:sky",
        "--surface",
        "--out",
        o,
    ];
    let e = failed(&nbf(&args));
    assert!(
        e.contains("--surface") && e.contains("glossy transport"),
        "{e}"
    );
    let args = [
        "bake",
        "--scene",
        "builtin:box",
        "--env",
        "builtin:sky",
        "--max-edge",
        "1",
        "--out",
        o,
    ];
    let e = failed(&nbf(&args));
    assert!(e.contains("--max-edge") && e.contains("--surface"), "{e}");
    let base = [
        "bake",
        "--scene",
        "builtin:box",
        "--env",
        "builtin:sky",
        "--surface",
        "--out",
        o,
    ];
    let e = failed(&nbf(&[&base[..], &["--max-train", "0"]].concat()));
    assert!(e.contains("--max-train 0"), "{e}");
    let e = failed(&nbf(&[&base[..], &["--steps", "0"]].concat()));
    assert!(e.contains("0 training steps"), "{e}");
    let e = failed(&nbf(&[&base[..], &["--interior-weight=-1"]].concat()));
    assert!(e.contains("--interior-weight -1"), "{e}");
    let e = failed(&nbf(&[&base[..], &["--refine-lr", "0"]].concat()));
    assert!(e.contains("--refine-lr 0"), "{e}");
    let e = failed(&nbf(&[&base[..], &["--refine-prior=-1"]].concat()));
    assert!(e.contains("--refine-prior -1"), "{e}");
    let e = failed(&nbf(&[&base[..], &["--minutes", "0"]].concat()));
    assert!(e.contains("--minutes 0"), "{e}");
    assert!(!out.exists());
}

/// The refinement fits every point's latent to its targets under the
/// training angles: the training pairs' error falls (measured 0.033 to
/// 0.014 on this bake, asserted by a fifth), the held-out angles, which
/// it never reads, do not get worse by more than a tenth (measured: 0.044
/// to 0.030), and the folder holds the refined latents, which the manifest
/// says.
#[test]
fn refined_latents_fit_the_training_angles() {
    let (ctx, models, scene, lights) = box_under_sky();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("baked");
    let r = bake(&ctx, &scene, &models, &lights, &tiny(&out, 150), |_| {}).unwrap();
    common::assert_clean(&ctx);
    let (a, f) = (r.after, r.refined.expect("refined errors"));
    println!("after {a:?}\nrefined {f:?}");
    assert!(f.train.rel < 0.8 * a.train.rel, "{a:?} -> {f:?}");
    assert!(
        f.held_out_rotations.rel < 1.1 * a.held_out_rotations.rel,
        "{a:?} -> {f:?}"
    );
    let manifest = std::fs::read_to_string(out.join(MANIFEST)).unwrap();
    assert!(
        manifest.contains("\"steps\":60,\"rows_per_step\":12"),
        "{manifest}"
    );
    assert!(r.refine_s > 0.0);
}

/// Stopped at step 50 through its cancel flag, a surface bake keeps its
/// state and writes no weights; the rerun resumes at step 51 and ends with
/// the files an uninterrupted bake of the same arguments writes, byte for
/// byte (the budget is a count of steps and the schedule follows it, the
/// checkpoint holds the parameters, the Adam moments and the RNG).
#[test]
fn an_interrupted_surface_bake_resumes_to_the_uninterrupted_weights() {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};
    let (ctx, models, scene, lights) = box_under_sky();
    let dir = tempfile::tempdir().unwrap();
    let whole = dir.path().join("whole");
    let r = bake(&ctx, &scene, &models, &lights, &tiny(&whole, 120), |_| {}).unwrap();
    assert!(!r.resumed);
    let parts = dir.path().join("parts");
    let cancel = Arc::new(AtomicBool::new(false));
    let mut o = tiny(&parts, 120);
    o.cancel = Some(cancel.clone());
    let stop = |p: &Progress| {
        if let Progress::Step { step: 50, .. } = p {
            cancel.store(true, Ordering::Relaxed);
        }
    };
    let e = bake(&ctx, &scene, &models, &lights, &o, stop)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("interrupted at step 50") && e.contains(STATE),
        "{e}"
    );
    for f in [MANIFEST, "dpi.safetensors", SURFACE_FILE] {
        assert!(
            !parts.join(f).exists(),
            "{f} written by an interrupted bake"
        );
    }
    cancel.store(false, Ordering::Relaxed);
    let mut steps = Vec::new();
    let r = bake(&ctx, &scene, &models, &lights, &o, |p| {
        if let Progress::Step { step, .. } = p {
            steps.push(*step);
        }
    })
    .unwrap();
    common::assert_clean(&ctx);
    assert!(r.resumed);
    assert_eq!((steps.first(), r.steps), (Some(&51), 120));
    for f in ["dpi.safetensors", PIXEL_ENCODER_FILE, SURFACE_FILE] {
        let (a, b) = (whole.join(f), parts.join(f));
        assert!(
            std::fs::read(&a).unwrap() == std::fs::read(&b).unwrap(),
            "{f}: the resumed bake's differs from the uninterrupted one's"
        );
    }
}
