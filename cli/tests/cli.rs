//! The `nbf` binary: the main job, `nbf info`, and clear errors.
use std::process::Command;

/// The stdout of a run that must have succeeded (else both streams in the failure).
fn succeeded(out: &std::process::Output) -> String {
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

fn nbf(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_nbf"))
        .args(args)
        .output()
        .expect("run nbf")
}

#[test]
fn self_check_matches_the_scalar_reference() {
    let out = nbf(&["--validation", "self-check", "--size", "48"]);
    let stdout = succeeded(&out);
    assert!(stdout.contains("per-stage GPU time"), "{stdout}");
    assert!(stdout.contains("background untouched: true"), "{stdout}");
    assert!(stdout.contains("check vs scalar reference"), "{stdout}");
    assert!(!String::from_utf8_lossy(&out.stderr).contains("[vulkan validation]"));
}

#[test]
fn info_lists_device_and_variants() {
    let out = nbf(&["--validation", "info"]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}");
    assert!(!String::from_utf8_lossy(&out.stderr).contains("[vulkan validation]"));
    for needle in [
        "llvmpipe",
        "maxStorageBufferRange",
        "storageBuffer16BitAccess",
        "dense_f16s",
    ] {
        assert!(stdout.contains(needle), "missing {needle:?} in:\n{stdout}");
    }
    let out = nbf(&["--validation", "--precision", "f32", "info"]);
    assert!(String::from_utf8_lossy(&out.stdout).contains("dense_f32"));
}

#[test]
fn unknown_device_and_precision_are_clear_errors() {
    let out = nbf(&["--device", "no-such-gpu", "info"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("no Vulkan device matches") && err.contains("available"),
        "{err}"
    );
    let out = nbf(&["--precision", "f8", "info"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("'f8'") && err.contains("f16s") && err.contains("f32"),
        "{err}"
    );
}

#[test]
fn no_vulkan_driver_names_the_package() {
    // Point the loader at no driver at all: the error must say what to install.
    let out = Command::new(env!("CARGO_BIN_EXE_nbf"))
        .arg("self-check")
        .env("VK_ICD_FILENAMES", "/nonexistent/icd.json")
        .env("VK_DRIVER_FILES", "/nonexistent/icd.json")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("mesa-vulkan-drivers"), "{err}");
}

#[test]
fn compare_bases_writes_grid_and_metrics() {
    let dir = tempfile::tempdir().unwrap();
    let env = dir.path().join("sky.exr");
    // A small equirect sky with a bright spot, written with the exr crate.
    exr::prelude::write_rgb_file(&env, 64, 32, |x, y| {
        let sun = if (x, y) == (20, 8) { 500.0f32 } else { 0.0 };
        let sky = 0.2 + 0.8 * (1.0 - y as f32 / 32.0);
        (sky + sun, sky * 0.9 + sun, sky * 1.1 + sun)
    })
    .unwrap();
    let out_dir = dir.path().join("out");
    let out = nbf(&[
        "compare-bases",
        env.to_str().unwrap(),
        "--out",
        out_dir.to_str().unwrap(),
        "--n",
        "32",
    ]);
    let stdout = succeeded(&out);
    for m in ["sh", "wavelet", "sg"] {
        assert!(stdout.contains(&format!("  {m}")), "{stdout}");
    }
    let png = image::open(out_dir.join("sky_bases.png")).unwrap();
    // Four panels upscaled x8 to 256 pixels, two caption lines of 10 pixels
    // (method, DSSIM) under them.
    assert_eq!((png.width(), png.height()), (4 * 256, 256 + 2 * 10 + 4));
    let png = png.to_rgb8();
    for k in 0..4 {
        let lit = (k * 256..(k + 1) * 256)
            .filter(|&x| (256..png.height()).any(|y| png.get_pixel(x, y)[0] == 255))
            .count();
        assert!(lit > 20, "no caption under panel {k}");
    }
    let csv = std::fs::read_to_string(out_dir.join("sky_metrics.csv")).unwrap();
    assert_eq!(csv.lines().count(), 4, "{csv}");
    assert!(csv.starts_with("map,method,storage_floats_per_channel,dssim,rel_l1,psnr,cpu_seconds"));
    // Every method at (about) 64 numbers per channel; DSSIM in [0, 1].
    for line in csv.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let storage: usize = f[2].parse().unwrap();
        assert!((63..=64).contains(&storage), "{line}");
        let dssim: f64 = f[3].parse().unwrap();
        assert!((0.0..=1.0).contains(&dssim), "{line}");
    }
    // A bad map is a clear error, not a panic.
    let bad = dir.path().join("bad.exr");
    std::fs::write(&bad, b"nope").unwrap();
    let out = nbf(&[
        "compare-bases",
        bad.to_str().unwrap(),
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("bad.exr"));
}

#[test]
fn precompute_writes_then_reuses_the_cache() {
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("cache");
    let args = [
        "--validation",
        "precompute",
        "--scene",
        "builtin:teapot",
        "--res",
        "10x8",
        "--cache",
        cache.to_str().unwrap(),
        "--quiet",
    ];
    let first = nbf(&args);
    let stdout = succeeded(&first);
    assert!(
        stdout.contains("valid pixels") && stdout.contains("wrote"),
        "{stdout}"
    );
    assert_eq!(std::fs::read_dir(&cache).unwrap().count(), 1);
    let second = nbf(&args);
    let stdout = String::from_utf8_lossy(&second.stdout);
    assert!(
        second.status.success() && stdout.contains("reused"),
        "{stdout}"
    );
    // Bad arguments are clear errors.
    for (bad, what) in [
        (["--scene", "builtin:nope"], "built-in scenes are"),
        (["--res", "12"], "expected WxH"),
        (["--target", "xyz"], "possible values: dpi, tpi"),
    ] {
        let out = nbf(&[&["precompute", "--quiet"][..], &bad[..]].concat());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains(what), "{err}");
    }
}

#[test]
fn render_writes_neural_and_ground_truth() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("out");
    let out = nbf(&[
        "--validation",
        "render",
        "--scene",
        "builtin:sphere",
        "--res",
        "12x9",
        "--rotate",
        "30",
        "--no-cache",
        "--quiet",
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    let stdout = succeeded(&out);
    for s in [
        "encode light",
        "rotation net",
        "light term",
        "per-pixel MLP",
        "neural vs ground truth: DSSIM",
    ] {
        assert!(stdout.contains(s), "{s}: {stdout}");
    }
    for f in ["render-neural", "render-gt"] {
        for ext in ["exr", "png"] {
            let p = out_dir.join(format!("{f}.{ext}"));
            assert!(std::fs::metadata(&p).unwrap().len() > 0, "{}", p.display());
        }
    }
    assert!(!String::from_utf8_lossy(&out.stderr).contains("[vulkan validation]"));
    // A light that is not there: an error naming it, nothing written.
    let bad = nbf(&["render", "--env", "/nonexistent/sky.exr", "--quiet"]);
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(!bad.status.success() && err.contains("sky.exr"), "{err}");
}

#[test]
fn compare_writes_the_grid_and_metrics() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("cmp");
    let out = nbf(&[
        "--validation",
        "compare",
        "--scene",
        "builtin:box",
        "--res",
        "13x11",
        "--no-cache",
        "--quiet",
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    succeeded(&out);
    let csv = std::fs::read_to_string(out_dir.join("metrics.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(
        lines.next(),
        Some(
            "method,app,storage_floats,dssim,rel_l1,psnr,ms_per_frame,weights,rotate_deg,mean_r,mean_g,mean_b"
        )
    );
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    let methods: Vec<&str> = rows.iter().map(|r| r[0]).collect();
    assert_eq!(methods, ["gt", "neural", "sh", "wavelet", "sg"]);
    for r in &rows[1..] {
        assert_eq!(r.len(), 12);
        assert_eq!((r[7], r[8]), ("shipped", "0"), "{r:?}");
        let mean: f64 = r[9].parse().unwrap();
        assert!(mean.is_finite(), "{r:?}");
        assert_eq!(r[1], "dpi", "builtin:box is diffuse: auto picks DPI");
        let dssim: f64 = r[3].parse().unwrap();
        let ms: f64 = r[6].parse().unwrap();
        assert!((0.0..=1.0).contains(&dssim) && ms > 0.0, "{r:?}");
    }
    for f in ["compare.png", "errors.png", "gt.exr", "neural.exr"] {
        assert!(out_dir.join(f).exists(), "{f}");
    }
    let small = nbf(&["compare", "--res", "11x7", "--quiet"]);
    let err = String::from_utf8_lossy(&small.stderr);
    assert!(!small.status.success() && err.contains("11x11"), "{err}");
}

#[test]
fn compare_reads_its_traced_view_back_from_the_cache() {
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("cache");
    let run = |out: &str| {
        let out_dir = dir.path().join(out);
        let o = nbf(&[
            "--validation",
            "compare",
            "--scene",
            "builtin:box",
            "--res",
            "13x11",
            "--rotate",
            "30",
            "--quiet",
            "--cache",
            cache.to_str().unwrap(),
            "--out",
            out_dir.to_str().unwrap(),
        ]);
        let stdout = succeeded(&o);
        assert!(!String::from_utf8_lossy(&o.stderr).contains("[vulkan validation]"));
        // Every column but the per-frame time (noise).
        let csv = std::fs::read_to_string(out_dir.join("metrics.csv")).unwrap();
        let rows: Vec<String> = csv
            .lines()
            .map(|l| {
                let mut f: Vec<&str> = l.split(',').collect();
                f.remove(6);
                f.join(",")
            })
            .collect();
        (stdout, rows)
    };
    let (first, rows) = run("a");
    assert!(!first.contains("read from the cache"), "{first}");
    let views: Vec<_> = std::fs::read_dir(&cache)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "nbfview"))
        .collect();
    assert_eq!(views.len(), 1, "{views:?}");
    let (second, again) = run("b");
    assert!(
        second.contains("traced view read from the cache"),
        "{second}"
    );
    assert_eq!(rows, again, "the cached view scores as the traced one");
    // A damaged file is named, not trusted, and replaced by a fresh trace.
    let mut b = std::fs::read(&views[0]).unwrap();
    let mid = b.len() / 2;
    b[mid] ^= 0xff;
    std::fs::write(&views[0], &b).unwrap();
    let (third, rows3) = run("c");
    assert!(
        third.contains("view cache not used") && third.contains("checksum"),
        "{third}"
    );
    assert_eq!(rows, rows3);
    let (fourth, _) = run("d");
    assert!(
        fourth.contains("traced view read from the cache"),
        "{fourth}"
    );
}

#[test]
fn compare_picks_tpi_for_glossy_materials() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("cmp");
    // The sphere made glossy by --material: auto picks TPI.
    let out = nbf(&[
        "--validation",
        "compare",
        "--scene",
        "builtin:sphere",
        "--material",
        "glossy,roughness=0.4",
        "--res",
        "12x11",
        "--no-cache",
        "--quiet",
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    let stdout = succeeded(&out);
    assert!(stdout.contains("TPI"), "{stdout}");
    let csv = std::fs::read_to_string(out_dir.join("metrics.csv")).unwrap();
    let rows: Vec<Vec<&str>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    assert_eq!(rows.len(), 5);
    for r in &rows {
        assert_eq!(r[1], "tpi", "{r:?}");
    }
    for r in &rows[1..] {
        let dssim: f64 = r[3].parse().unwrap();
        assert!((0.0..=1.0).contains(&dssim), "{r:?}");
    }
    assert!(!String::from_utf8_lossy(&out.stderr).contains("[vulkan validation]"));
    let bad = nbf(&["compare", "--material", "shiny", "--quiet"]);
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(
        !bad.status.success() && err.contains("diffuse, glossy or metal"),
        "{err}"
    );
}

#[test]
fn render_classical_methods() {
    let dir = tempfile::tempdir().unwrap();
    for m in ["sh", "wavelet", "sg"] {
        let out_dir = dir.path().join(m);
        let out = nbf(&[
            "--validation",
            "render",
            "--scene",
            "builtin:sphere",
            "--method",
            m,
            "--rotate",
            "45",
            "--res",
            "9x8",
            "--quiet",
            "--out",
            out_dir.to_str().unwrap(),
        ]);
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "{m}: {stdout}\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(
            stdout.contains("light projection") && stdout.contains("tonemap"),
            "{stdout}"
        );
        assert!(out_dir.join(format!("render-{m}.png")).exists());
        assert!(out_dir.join(format!("render-{m}.exr")).exists());
    }
}

#[test]
fn bench_sweeps_storage_and_writes_the_pareto_plot() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("bench");
    let out = nbf(&[
        "--validation",
        "bench",
        "--scene",
        "builtin:sphere",
        "--scene",
        "builtin:box",
        "--rotations",
        "2",
        "--scales",
        "1,2",
        "--sg-max",
        "16",
        "--res",
        "12x12",
        "--no-cache",
        "--quiet",
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    succeeded(&out);
    let csv = std::fs::read_to_string(out_dir.join("bench.csv")).unwrap();
    let mut lines = csv.lines();
    assert!(
        lines
            .next()
            .unwrap()
            .starts_with("method,app,storage_floats,dssim,rel_l1,psnr,ms_per_frame")
    );
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    // 2 scenes x 1 light x 2 rotations x (2 neural + 2 SH + 2 wavelet + 1 SG).
    assert_eq!(rows.len(), 2 * 2 * 7, "{csv}");
    let storages: Vec<usize> = rows
        .iter()
        .filter(|r| r[0] == "sh")
        .map(|r| r[2].parse().unwrap())
        .collect();
    assert!(
        storages.contains(&64) && storages.contains(&121),
        "{storages:?}"
    );
    for r in &rows {
        let d: f64 = r[3].parse().unwrap();
        let ms: f64 = r[6].parse().unwrap();
        assert!((0.0..=1.0).contains(&d) && ms > 0.0, "{r:?}");
    }
    let md = std::fs::read_to_string(out_dir.join("bench.md")).unwrap();
    assert!(
        md.contains("storage each basis needs to match neural"),
        "{md}"
    );
    let png = image::open(out_dir.join("pareto.png")).unwrap();
    assert!(png.width() >= 800);
    assert!(!String::from_utf8_lossy(&out.stderr).contains("[vulkan validation]"));
    let bad = nbf(&["bench", "--scales", "0", "--quiet"]);
    assert!(!bad.status.success());
}

#[test]
fn animate_writes_frames_and_the_stability_figure() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("anim");
    let out = nbf(&[
        "--validation",
        "animate",
        "--scene",
        "builtin:sphere",
        "--frames",
        "4",
        "--res",
        "12x11",
        "--no-cache",
        "--quiet",
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    let stdout = succeeded(&out);
    for m in ["neural", "sh", "wavelet", "sg", "gt"] {
        for k in 0..4 {
            assert!(
                out_dir.join(m).join(format!("frame_{k:03}.png")).exists(),
                "{m} {k}"
            );
        }
    }
    assert!(out_dir.join("stability.png").exists());
    let csv = std::fs::read_to_string(out_dir.join("stability.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 5 * 4);
    assert!(stdout.contains("temporal error"), "{stdout}");
    let bad = nbf(&["animate", "--frames", "1", "--quiet"]);
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(
        !bad.status.success() && err.contains("at least 2 frames"),
        "{err}"
    );
}

#[test]
fn no_fp16_runs_the_fp32_variants() {
    let dir = tempfile::tempdir().unwrap();
    let out = nbf(&[
        "--validation",
        "--no-fp16",
        "render",
        "--scene",
        "builtin:sphere",
        "--res",
        "8x6",
        "--no-cache",
        "--quiet",
        "--out",
        dir.path().to_str().unwrap(),
    ]);
    let stdout = succeeded(&out);
    assert!(stdout.contains("(F32, MLP kernel"), "{stdout}");
    let bad = nbf(&["--no-fp16", "--precision", "f16s", "render", "--quiet"]);
    assert!(!bad.status.success());
}

#[test]
fn builtin_lights_are_parsed_and_bad_ones_refused() {
    for (env, why) in [
        ("builtin:uniform:1,2", "three"),
        ("builtin:uniform:0,0,0", "black"),
        ("builtin:uniform:1,-1,0", "non-negative"),
        ("builtin:uniform:a,b,c", "three numbers"),
        ("builtin:split:1,0,0", "builtin:split:R,G,B:R,G,B"),
        ("builtin:split:0,0,0:0,0,0", "black"),
        ("builtin:split:0,1,0:1,-1,0", "non-negative"),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let r = render_8x8(env, dir.path());
        let err = String::from_utf8_lossy(&r.stderr);
        assert!(!r.status.success() && err.contains(why), "{env}: {err}");
        assert!(
            std::fs::read_dir(dir.path()).unwrap().next().is_none(),
            "{env}: wrote files"
        );
    }
    for env in ["builtin:uniform:0,1,0", "builtin:split:0,1,0:1,0,0"] {
        let dir = tempfile::tempdir().unwrap();
        succeeded(&render_8x8(env, dir.path()));
    }
}

/// `nbf render --env ENV` at 8x8 into `out`, without the latent cache.
fn render_8x8(env: &str, out: &std::path::Path) -> std::process::Output {
    nbf(&[
        "render",
        "--env",
        env,
        "--res",
        "8x8",
        "--no-cache",
        "--quiet",
        "--out",
        out.to_str().unwrap(),
    ])
}

#[test]
fn an_error_names_its_cause_once() {
    let r = nbf(&["render", "--weights", "/nonexistent/weights", "--quiet"]);
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(!r.status.success(), "{err}");
    assert!(err.contains("/nonexistent/weights"), "{err}");
    assert_eq!(err.matches("No such file or directory").count(), 1, "{err}");
}
