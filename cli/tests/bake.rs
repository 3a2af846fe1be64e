//! Scene bake (feature `train`): a seeded bake of a tiny view lowers its
//! held-out error by a stated factor, the baked folder opens with
//! `--weights` and refuses other scenes and applications, bad input is an
//! error that writes nothing, and interrupted bakes resume.
#[path = "../../tests/common/mod.rs"]
mod common;
mod run;

use std::path::Path;
use std::process::Command;

use nbf::kernels::Precision;
use nbf::nn::models::{Models, PIXEL_ENCODER_FILE};
use nbf::precompute::App;
use nbf::render::baked::{MANIFEST, STATE, baked_for};
use nbf::scene::Scene;
use nbf::sphere::builtin_sky;
use nbf_train::bake::{BakeErrors, BakeLight, BakeOptions, bake};
use run::{failed, nbf, ok};

/// A tiny bake: the sphere at 20x20 under the built-in sky, 8 training and
/// 2 held-out angles (with 4 training angles, 90° apart, the held-out
/// angles do not improve: the head learns the angles, not the rotation),
/// 60 of the held-out pixels traced and validated on.
fn tiny(out: &Path, steps: usize) -> BakeOptions {
    let mut o = BakeOptions::new(App::Dpi, out);
    o.width = 20;
    o.height = 20;
    o.held_out_sample = 60;
    o.rotations = 8;
    o.held_out_rotations = 2;
    // The factors asserted below are the relative loss's: the neighbour
    // term, which trades some of the fit for an error that varies less from
    // pixel to pixel, has its own test.
    o.smooth = 0.0;
    o.batch = 256;
    o.lr = 1e-3;
    o.steps = steps;
    o.precision = Precision::F32;
    o
}

/// [`tiny`] training the head alone.
fn head_only(out: &Path, steps: usize) -> BakeOptions {
    let mut o = tiny(out, steps);
    o.encoder_tail = false;
    o
}

/// The tiny bakes' view: the sphere under the built-in sky.
fn sphere_under_sky() -> (nbf::vk::Context, Models, Scene, [BakeLight; 1]) {
    let models = Models::shipped().unwrap();
    let n = models.spec.encoder.map_size;
    let lights = [BakeLight {
        name: "builtin:sky".into(),
        map: builtin_sky(n),
    }];
    let scene = Scene::open("builtin:sphere").unwrap();
    (common::ctx(), models, scene, lights)
}

/// 300 tiny-bake steps bring the training pixels down 5x, the pixels the
/// bake never saw 1.6x and the angles it never saw (between the trained
/// ones, 45° apart) 1.3x. The shipped heads start at 0.064 on both held-out
/// sets; the seeded bakes end at 0.033 on the pixels (1.9x) and 0.042–0.046
/// on the angles (1.4–1.5x): the better the start, the less is left to
/// gain, so the factors sit below what the bakes reach. The values print
/// on failure.
fn assert_fitted(b: &BakeErrors, a: &BakeErrors) {
    println!("before {b:?}\nafter {a:?}");
    assert!(
        a.train.rel * 5.0 < b.train.rel,
        "training pixels {b:?} -> {a:?}"
    );
    assert!(
        a.held_out_pixels.rel * 1.6 < b.held_out_pixels.rel,
        "held-out pixels {b:?} -> {a:?}"
    );
    assert!(
        a.held_out_rotations.rel * 1.3 < b.held_out_rotations.rel,
        "held-out rotations {b:?} -> {a:?}"
    );
}

#[test]
fn seeded_bake_lowers_held_out_error_and_resumes() {
    let (ctx, models, scene, lights) = sphere_under_sky();
    let n = models.spec.encoder.map_size;
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("baked");
    let r = bake(
        &ctx,
        &scene,
        &models,
        &lights,
        &head_only(&out, 300),
        |_| {},
    )
    .unwrap();
    common::assert_clean(&ctx);
    assert_eq!(r.steps, 300);
    assert!(!r.resumed);
    // 30 % of the valid pixels, without replacement; the rest held out,
    // 60 of them traced for validation.
    assert_eq!(
        r.train_pixels,
        (r.valid_pixels as f64 * 0.3).round() as usize
    );
    assert!(r.valid_pixels - r.train_pixels > 60, "{}", r.valid_pixels);
    assert_eq!(r.held_out_pixels, 60);
    // The shipped head errs by ~0.1 on this view; 300 steps on 30 % of the
    // pixels and 8 angles (measured 0.102 -> 0.013, 0.099 -> 0.036 and
    // 0.129 -> 0.072).
    let (b, a) = (r.before, r.after);
    assert_fitted(&b, &a);
    // The baked head keeps the light's colour on held-out pairs.
    for c in 0..3 {
        assert!((a.held_out_rotations.ratio[c] - 1.0).abs() < 0.1, "{a:?}");
    }
    // The folder opens as weights: the DPI head baked, the rest unchanged
    // (the pixels' encoder as it started).
    let baked = Models::load(&out).unwrap();
    assert_eq!(baked.pixel_encoder().layers, models.pixel_encoder().layers);
    assert_ne!(baked.dpi.layers, models.dpi.layers);
    assert_eq!(baked.tpi.layers, models.tpi.layers);
    assert_eq!(baked.rotation.layers, models.rotation.layers);
    assert_eq!(baked.encoder.layers, models.encoder.layers);
    assert_eq!(baked.light_norm, models.light_norm);
    let bf = baked_for(&out).unwrap().expect("a manifest");
    assert_eq!((bf.scene.as_str(), bf.app), ("builtin:sphere", App::Dpi));
    let manifest = std::fs::read_to_string(out.join(MANIFEST)).unwrap();
    for key in [
        "\"view\"",
        "\"lights\"",
        "\"steps\":300",
        "\"train_s\"",
        "\"held_out_rotations\"",
        "\"held_out_pixels\"",
    ] {
        assert!(manifest.contains(key), "{key} in {manifest}");
    }

    // Killed while writing: the weights and the manifest are gone, a
    // temporary file of the interrupted write is left. The rerun with the
    // same arguments and a later step limit resumes at step 300.
    for f in [MANIFEST, "dpi.safetensors"] {
        std::fs::remove_file(out.join(f)).unwrap();
    }
    std::fs::write(out.join("dpi.tmp12345"), b"half a file").unwrap();
    let mut steps = Vec::new();
    let r2 = bake(&ctx, &scene, &models, &lights, &head_only(&out, 350), |p| {
        if let nbf_train::bake::Progress::Step { step, .. } = p {
            steps.push(*step);
        }
    })
    .unwrap();
    assert!(r2.resumed);
    assert_eq!((steps.first(), r2.steps), (Some(&301), 350));
    assert!(out.join(MANIFEST).exists());
    Models::load(&out).unwrap();
    // The same folder under other arguments (another light) is refused.
    let other = [BakeLight {
        name: "other".into(),
        map: nbf::sphere::octahedral::SphericalMap::from_fn(n, 1, |d| [1.0 + d[2], 1.0, 1.0]),
    }];
    let e = bake(&ctx, &scene, &models, &other, &head_only(&out, 350), |_| {})
        .unwrap_err()
        .to_string();
    assert!(e.contains(STATE) && e.contains("other arguments"), "{e}");
    common::assert_clean(&ctx);
}

#[test]
fn encoder_tail_bake_writes_the_pixel_encoder_and_resumes() {
    let (ctx, models, scene, lights) = sphere_under_sky();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("baked");
    let with_tail = |steps| tiny(&out, steps);
    assert!(with_tail(1).encoder_tail, "the encoder tail is the default");
    let r = bake(&ctx, &scene, &models, &lights, &with_tail(300), |_| {}).unwrap();
    common::assert_clean(&ctx);
    assert_eq!(r.steps, 300);
    // The same factors as the head-only bake of this view (the tail adds
    // freedom, it must not cost the head its fit): measured 0.102 -> 0.010,
    // 0.099 -> 0.036 and 0.129 -> 0.067.
    let (b, a) = (r.before, r.after);
    assert_fitted(&b, &a);
    // The folder carries the pixels' own encoder: its front as shipped,
    // its last layer trained on from the shipped pixels' encoder; the
    // lights' encoder is the shipped one (the rotation net works in its
    // latent space).
    let baked = Models::load(&out).unwrap();
    assert_eq!(baked.encoder.layers, models.encoder.layers);
    let pe = baked
        .pixel_encoder
        .as_ref()
        .expect("a pixel encoder in the baked folder");
    let k = pe.layers.len();
    let start = models.pixel_encoder();
    assert_eq!(k, start.layers.len());
    assert_eq!(pe.layers[..k - 1], models.encoder.layers[..k - 1]);
    assert_eq!(pe.layers[..k - 1], start.layers[..k - 1]);
    assert_ne!(pe.layers[k - 1], start.layers[k - 1]);
    // Resumed with a later step limit: the head and the tail go on from
    // step 300 together, and the fit holds.
    let mut steps = Vec::new();
    let r2 = bake(&ctx, &scene, &models, &lights, &with_tail(350), |p| {
        if let nbf_train::bake::Progress::Step { step, .. } = p {
            steps.push(*step);
        }
    })
    .unwrap();
    assert!(r2.resumed);
    assert_eq!((steps.first(), r2.steps), (Some(&301), 350));
    assert!(r2.after.train.rel * 5.0 < b.train.rel, "{:?}", r2.after);
    // A head-only bake into the tail's folder is another bake: refused.
    let e = bake(
        &ctx,
        &scene,
        &models,
        &lights,
        &head_only(&out, 350),
        |_| {},
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains(STATE) && e.contains("other arguments"), "{e}");
    common::assert_clean(&ctx);
}

#[test]
fn baked_folder_round_trips_and_refuses_other_scenes() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("baked");
    let o = out.to_str().unwrap();
    let cache = dir.path().join("cache");
    let c = cache.to_str().unwrap();
    let stdout = ok(&nbf(&[
        "--validation",
        "bake",
        "--scene",
        "builtin:sphere",
        "--env",
        "builtin:sky",
        "--res",
        "16x16",
        "--steps",
        "30",
        "--rotations",
        "3",
        "--held-out-rotations",
        "1",
        "--batch",
        "128",
        "--cache",
        c,
        "--quiet",
        "--out",
        o,
    ]));
    assert!(stdout.contains("relative error after"), "{stdout}");
    // render, compare (rotated) and stress take the folder.
    // A render of the sphere at 30° with the weights in `w`, into `to`.
    let render = |w: &Path, to: &str| {
        let r = dir.path().join(to);
        ok(&nbf(&[
            "--validation",
            "render",
            "--scene",
            "builtin:sphere",
            "--res",
            "16x16",
            "--rotate",
            "30",
            "--weights",
            w.to_str().unwrap(),
            "--cache",
            c,
            "--quiet",
            "--out",
            r.to_str().unwrap(),
        ]));
        let (img, _) = nbf::sphere::envmap::load_equirect(&r.join("render-neural.exr")).unwrap();
        img.rgb
    };
    let baked_frame = render(&out, "r");
    // The pixels' latents are the baked pixel encoder's: the same folder
    // without it renders another frame.
    assert!(out.join(PIXEL_ENCODER_FILE).exists());
    let plain = dir.path().join("plain");
    std::fs::create_dir(&plain).unwrap();
    for e in std::fs::read_dir(&out).unwrap() {
        let e = e.unwrap();
        let name = e.file_name();
        if e.file_type().unwrap().is_file() && name != PIXEL_ENCODER_FILE {
            std::fs::copy(e.path(), plain.join(&name)).unwrap();
        }
    }
    assert_ne!(
        baked_frame,
        render(&plain, "r2"),
        "the pixel encoder changed nothing"
    );
    let cmp = dir.path().join("cmp");
    ok(&nbf(&[
        "--validation",
        "compare",
        "--scene",
        "builtin:sphere",
        "--res",
        "16x16",
        "--rotate",
        "70",
        "--weights",
        o,
        "--cache",
        c,
        "--quiet",
        "--out",
        cmp.to_str().unwrap(),
    ]));
    let csv = std::fs::read_to_string(cmp.join("metrics.csv")).unwrap();
    let neural = csv.lines().find(|l| l.starts_with("neural,")).unwrap();
    let f: Vec<&str> = neural.split(',').collect();
    assert_eq!((f[7], f[8]), (o, "70"), "{neural}");
    // Another scene, or the other application, is refused by name.
    for args in [
        &["render", "--scene", "builtin:box"][..],
        &["render", "--scene", "builtin:sphere", "--app", "tpi"][..],
    ] {
        let mut a = args.to_vec();
        a.extend(["--res", "16x16", "--weights", o, "--quiet", "--out"]);
        let x = dir.path().join("x");
        a.push(x.to_str().unwrap());
        let e = failed(&nbf(&a));
        assert!(
            e.contains(MANIFEST) && e.contains("baked for builtin:sphere"),
            "{e}"
        );
        assert!(!x.join("render-neural.exr").exists());
    }
    // A bake into that folder for another scene is refused too.
    let e = failed(&nbf(&[
        "bake",
        "--scene",
        "builtin:box",
        "--env",
        "builtin:sky",
        "--res",
        "16x16",
        "--steps",
        "1",
        "--quiet",
        "--out",
        o,
    ]));
    assert!(e.contains("baked for builtin:sphere"), "{e}");
}

#[test]
fn bad_bake_input_is_an_error_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("baked");
    let o = out.to_str().unwrap();
    let base = [
        "bake",
        "--scene",
        "builtin:sphere",
        "--res",
        "16x16",
        "--steps",
        "1",
    ];
    // No light.
    let mut a = base.to_vec();
    a.extend(["--out", o]);
    let e = failed(&nbf(&a));
    assert!(e.contains("--env"), "{e}");
    // An unreadable light names its file.
    let mut a = base.to_vec();
    a.extend(["--env", "/no/such/light.exr", "--out", o]);
    let e = failed(&nbf(&a));
    assert!(e.contains("/no/such/light.exr"), "{e}");
    assert!(!out.exists(), "nothing written for a bad light");
    // A covering share outside [0, 1] is named.
    let mut a = base.to_vec();
    a.extend(["--env", "builtin:sky", "--cover", "1.5", "--out", o]);
    let e = failed(&nbf(&a));
    assert!(e.contains("covering share of 1.5"), "{e}");
    assert!(!out.exists(), "nothing written for a bad share");
    // So is a negative neighbour-term weight.
    let mut a = base.to_vec();
    a.extend(["--env", "builtin:sky", "--smooth=-2", "--out", o]);
    let e = failed(&nbf(&a));
    assert!(e.contains("neighbour-term weight of -2"), "{e}");
    assert!(!out.exists(), "nothing written for a bad weight");
    // An output that cannot be a folder (below a file) is named.
    let file = dir.path().join("a-file");
    std::fs::write(&file, b"x").unwrap();
    let bad_out = file.join("baked");
    let mut a = base.to_vec();
    a.extend(["--env", "builtin:sky", "--out", bad_out.to_str().unwrap()]);
    let e = failed(&nbf(&a));
    assert!(e.contains(bad_out.to_str().unwrap()), "{e}");
    // A folder that holds something else is not overwritten.
    let other = dir.path().join("mine");
    std::fs::create_dir(&other).unwrap();
    std::fs::write(other.join("notes.txt"), b"keep me").unwrap();
    let mut a = base.to_vec();
    a.extend(["--env", "builtin:sky", "--out", other.to_str().unwrap()]);
    let e = failed(&nbf(&a));
    assert!(e.contains("not empty"), "{e}");
    assert_eq!(std::fs::read_dir(&other).unwrap().count(), 1);
    // A weights folder that is no bake manifest's: a clear error.
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join(MANIFEST), b"{\"junk\":1}").unwrap();
    let e = failed(&nbf(&[
        "render",
        "--scene",
        "builtin:sphere",
        "--res",
        "16x16",
        "--weights",
        o,
        "--quiet",
        "--out",
        o,
    ]));
    assert!(
        e.contains(MANIFEST) && e.contains("not a bake manifest"),
        "{e}"
    );
}

#[test]
fn killed_bake_leaves_no_weights_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("baked");
    let o = out.to_str().unwrap();
    let args = [
        "bake",
        "--scene",
        "builtin:sphere",
        "--env",
        "builtin:sky",
        "--res",
        "16x16",
        "--rotations",
        "3",
        "--held-out-rotations",
        "1",
        "--batch",
        "64",
        "--no-cache",
        "--quiet",
        "--out",
        o,
    ];
    let mut child = Command::new(env!("CARGO_BIN_EXE_nbf"))
        .args(args)
        .args(["--steps", "1000000"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // The training checkpoints every 10 s: wait for the first, then kill.
    let ckpt = out.join(STATE).join("checkpoint.safetensors");
    let t0 = std::time::Instant::now();
    while !ckpt.exists() {
        assert!(
            t0.elapsed().as_secs() < 120,
            "no checkpoint after 2 minutes"
        );
        assert!(child.try_wait().unwrap().is_none(), "the bake ended early");
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    for f in [
        MANIFEST,
        "dpi.safetensors",
        "encoder.safetensors",
        PIXEL_ENCODER_FILE,
    ] {
        assert!(!out.join(f).exists(), "{f} written by a killed bake");
    }
    // The rerun resumes past the checkpoint and finishes (a step limit
    // below the checkpoint's step ends it at once).
    let mut a = args.to_vec();
    a.extend(["--steps", "1"]);
    let stdout = ok(&nbf(&a));
    assert!(stdout.contains("(resumed)"), "{stdout}");
    Models::load(&out).unwrap();
    assert!(baked_for(&out).unwrap().is_some());
}

#[test]
fn split_first_layer_equals_the_concatenated_forward() {
    use candle_core::{Device, Tensor};
    let spec = nbf::nn::NetSpec::default();
    let dev = Device::Cpu;
    let w = nbf::nn::MlpWeights::random(&spec.dpi, 3);
    let net = nbf_train::TrainMlp::from_weights(&spec.dpi, &w, &dev).unwrap();
    // The light row is the latent and the light features; the rest, the transport latent.
    let (l0, l1) = (
        spec.dpi.inputs[0],
        spec.dpi.input_width() - spec.dpi.inputs[0],
    );
    let mut rng = nbf_train::data::Rng::new(9);
    let first: Vec<f32> = (0..5 * l0).map(|_| rng.range(-1.0, 1.0)).collect();
    let rest: Vec<f32> = (0..37 * l1).map(|_| rng.range(-1.0, 1.0)).collect();
    let pick: Vec<u32> = (0..37).map(|_| rng.below(5) as u32).collect();
    let mut cat = Vec::new();
    for (i, &k) in pick.iter().enumerate() {
        cat.extend_from_slice(&first[k as usize * l0..(k as usize + 1) * l0]);
        cat.extend_from_slice(&rest[i * l1..(i + 1) * l1]);
    }
    let a: Vec<f32> = net
        .forward(&Tensor::from_vec(cat, (37, l0 + l1), &dev).unwrap())
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    let b: Vec<f32> = net
        .forward_split(
            &Tensor::from_vec(first, (5, l0), &dev).unwrap(),
            &Tensor::from_vec(pick, 37, &dev).unwrap(),
            &Tensor::from_vec(rest, (37, l1), &dev).unwrap(),
        )
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    // The same sums in another association: W·[zL; zT] = WL·zL + WT·zT.
    // fp32 over 456 terms of |w·x| ≲ 0.1 and 3 more layers: 1e-4 absolute
    // on outputs of order 1 is ~100 ulps of headroom.
    for (x, y) in a.iter().zip(&b) {
        assert!((x - y).abs() <= 1e-4 * (1.0 + x.abs()), "{x} vs {y}");
    }
}

/// The covering split: the share asked for, disjoint and complete, seeded,
/// and every left-out pixel nearer a chosen one than under the random split
/// (on a clustered set whose rare cluster a random third can miss).
#[test]
fn covering_split_reaches_the_rare_pixels() {
    use nbf_train::bake::{split_pixels, split_pixels_covering};
    // 600 points in 7-D: 590 around the origin, 10 in a far cluster.
    let (count, width) = (600usize, 7usize);
    let mut rng = nbf_train::data::Rng::new(4);
    let z: Vec<f32> = (0..count)
        .flat_map(|p| {
            let off = if p % 60 == 17 { 8.0 } else { 0.0 };
            (0..width)
                .map(|_| off + rng.range(-1.0, 1.0))
                .collect::<Vec<_>>()
        })
        .collect();
    let far = |chosen: &[u32], left: &[u32]| -> f32 {
        left.iter()
            .map(|&p| {
                chosen
                    .iter()
                    .map(|&c| {
                        (0..width)
                            .map(|d| {
                                (z[p as usize * width + d] - z[c as usize * width + d]).powi(2)
                            })
                            .sum::<f32>()
                    })
                    .fold(f32::INFINITY, f32::min)
            })
            .fold(0.0, f32::max)
    };
    for seed in [1u64, 2, 3] {
        let (a, b, random) = split_pixels_covering(&z, width, 0.05, 0.5, seed);
        assert_eq!(a.len(), 30, "5 % of 600");
        assert_eq!(random.len(), 15, "half of them at random");
        assert!(random.iter().all(|p| a.binary_search(p).is_ok()));
        let mut all: Vec<u32> = a.iter().chain(&b).copied().collect();
        all.sort_unstable();
        assert_eq!(
            all,
            (0..count as u32).collect::<Vec<_>>(),
            "disjoint and complete"
        );
        assert!(a.windows(2).all(|w| w[0] < w[1]) && b.windows(2).all(|w| w[0] < w[1]));
        assert_eq!(
            (a.clone(), b.clone(), random),
            split_pixels_covering(&z, width, 0.05, 0.5, seed),
            "seeded"
        );
        let (ra, rb) = split_pixels(count, 0.05, seed);
        let (cover, random) = (far(&a, &b), far(&ra, &rb));
        println!("seed {seed}: farthest left-out pixel {cover} (covering) vs {random} (random)");
        assert!(cover < random, "seed {seed}: {cover} vs {random}");
        // Nothing covered: the random split itself.
        assert_eq!(
            split_pixels_covering(&z, width, 0.05, 0.0, seed),
            (ra.clone(), rb, ra)
        );
    }
}

/// The neighbour term's candidates: exactly the other members within the
/// window, clipped at the view's edges (no wrap to the next row).
#[test]
fn neighbour_lists_are_the_members_in_the_window() {
    use nbf_train::bake::neighbour_lists;
    let width = 7u32;
    // Raster indices of 12 traced pixels of a 7-wide view; members are
    // positions into this list.
    let raster: Vec<u32> = vec![0, 6, 7, 8, 13, 15, 20, 24, 30, 34, 40, 41];
    let members: Vec<u32> = vec![0, 1, 2, 3, 4, 6, 8, 9, 11];
    for radius in [1usize, 2] {
        let got = neighbour_lists(&raster, &members, width, radius);
        assert_eq!(got.len(), members.len());
        for (m, list) in members.iter().zip(&got) {
            let q = raster[*m as usize] as i64;
            let (x, y) = (q % 7, q / 7);
            let mut want: Vec<u32> = members
                .iter()
                .copied()
                .filter(|&o| {
                    let r = raster[o as usize] as i64;
                    let (ox, oy) = (r % 7, r / 7);
                    o != *m && (ox - x).abs() <= radius as i64 && (oy - y).abs() <= radius as i64
                })
                .collect();
            let mut list = list.clone();
            want.sort_unstable();
            list.sort_unstable();
            assert_eq!(list, want, "member {m} (x {x}, y {y}), radius {radius}");
        }
    }
    // Pixel 6 (x 6) and pixel 7 (x 0 of the next row) are adjacent in
    // raster order only: not neighbours.
    let got = neighbour_lists(&raster, &members, width, 1);
    assert!(!got[1].contains(&2), "{:?}", got[1]);
    assert!(got[1].contains(&4), "{:?}", got[1]);
}

/// The neighbour term in a tiny bake: it changes what the head learns (the
/// weights differ from the same seeded bake without it), the bake still
/// fits (from the shipped heads measured 0.083 -> 0.024 on the training
/// pixels and 0.081 -> 0.055 on held-out ones, the window scaled to the
/// 20-pixel view: 1 pixel; the better the shipped heads, the less the
/// held-out pixels have to gain, so the bar there is 1.3×, below the
/// measured 1.48×), and the manifest records it.
#[test]
fn neighbour_term_bake_fits_and_is_recorded() {
    let (ctx, models, scene, lights) = sphere_under_sky();
    let dir = tempfile::tempdir().unwrap();
    let (with, without) = (dir.path().join("with"), dir.path().join("without"));
    let mut o = head_only(&with, 300);
    o.smooth = 10.0;
    o.smooth_radius = 1;
    let r = bake(&ctx, &scene, &models, &lights, &o, |_| {}).unwrap();
    let (b, a) = (r.before, r.after);
    println!("before {b:?}\nafter {a:?}");
    assert!(a.train.rel * 3.0 < b.train.rel, "{b:?} -> {a:?}");
    assert!(
        a.held_out_pixels.rel * 1.3 < b.held_out_pixels.rel,
        "{b:?} -> {a:?}"
    );
    bake(
        &ctx,
        &scene,
        &models,
        &lights,
        &head_only(&without, 300),
        |_| {},
    )
    .unwrap();
    common::assert_clean(&ctx);
    let (m1, m0) = (
        Models::load(&with).unwrap(),
        Models::load(&without).unwrap(),
    );
    assert_ne!(m1.dpi.layers, m0.dpi.layers);
    let manifest = std::fs::read_to_string(with.join(MANIFEST)).unwrap();
    let v: serde_json::Value = serde_json::from_str(&manifest).unwrap();
    assert!(
        v["smooth"].as_f64() == Some(10.0) && v["smooth_radius"].as_u64() == Some(1),
        "{manifest}"
    );
}
