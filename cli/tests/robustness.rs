//! Bad input never takes the caller down: every broken file —
//! weights, environment maps, meshes, latent caches — through the CLI gets
//! an error that names the file and the problem; nothing panics; no output
//! file is left half-written. (The library-level cases are in
//! tests/weights.rs, tests/envmap.rs, src/scene/mesh.rs and
//! tests/precompute.rs.)
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn nbf(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_nbf"))
        .args(args)
        .output()
        .expect("run nbf")
}

/// `nbf render` on a tiny view with `extra` arguments, output into `out`.
fn render(out: &Path, extra: &[&str]) -> Output {
    let mut a = vec![
        "render",
        "--scene",
        "builtin:sphere",
        "--res",
        "6x5",
        "--quiet",
        "--no-cache",
        "--out",
        out.to_str().unwrap(),
    ];
    a.extend_from_slice(extra);
    nbf(&a)
}

/// The command failed cleanly: non-zero exit, an error line holding every
/// one of `needles`, no panic, and nothing written into `out`.
fn refused(o: &Output, out: &Path, needles: &[&str]) {
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "accepted: {err}");
    assert!(!err.contains("panicked"), "panicked: {err}");
    assert!(
        err.starts_with("error:") || err.contains("\nerror:"),
        "{err}"
    );
    for n in needles {
        assert!(err.contains(n), "{n:?} not in: {err}");
    }
    let left: Vec<PathBuf> = std::fs::read_dir(out)
        .map(|d| d.map(|e| e.unwrap().path()).collect())
        .unwrap_or_default();
    assert!(left.is_empty(), "left behind: {left:?}");
}

fn models_copy(dir: &Path) -> PathBuf {
    let w = dir.join("weights");
    std::fs::create_dir_all(&w).unwrap();
    for f in ["encoder", "decoder", "dpi", "tpi", "rotation"] {
        std::fs::copy(
            Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("..")
                .join("models")
                .join(format!("{f}.safetensors")),
            w.join(format!("{f}.safetensors")),
        )
        .unwrap();
    }
    w
}

fn junk(n: usize, seed: u64) -> Vec<u8> {
    let mut s = nbf::hash::Lcg(seed);
    (0..n).map(|_| (s.next_u64() >> 56) as u8).collect()
}

#[test]
fn broken_weights_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let w = models_copy(dir.path());
    let out = dir.path().join("out");
    // The copy itself works.
    let ok = render(
        &out,
        &["--weights", w.to_str().unwrap(), "--method", "neural"],
    );
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    std::fs::remove_dir_all(&out).unwrap();
    let enc = w.join("encoder.safetensors");
    let good = std::fs::read(&enc).unwrap();
    let png = {
        let mut b = Vec::new();
        image::RgbImage::new(4, 4)
            .write_to(&mut std::io::Cursor::new(&mut b), image::ImageFormat::Png)
            .unwrap();
        b
    };
    let dpi = std::fs::read(w.join("dpi.safetensors")).unwrap();
    for (what, bytes) in [
        ("empty", Vec::new()),
        ("truncated", good[..good.len() / 2].to_vec()),
        ("junk", junk(5000, 1)),
        ("a PNG", png),
        ("the DPI net's tensors", dpi),
    ] {
        std::fs::write(&enc, &bytes).unwrap();
        let o = render(&out, &["--weights", w.to_str().unwrap()]);
        println!("{what}: {}", String::from_utf8_lossy(&o.stderr).trim());
        refused(&o, &out, &["encoder.safetensors"]);
    }
    std::fs::write(&enc, &good).unwrap();
    std::fs::remove_file(w.join("rotation.safetensors")).unwrap();
    let o = render(&out, &["--weights", w.to_str().unwrap()]);
    refused(&o, &out, &["rotation.safetensors"]);
    let o = render(&out, &["--weights", "/nonexistent/weights"]);
    refused(&o, &out, &["/nonexistent/weights"]);
}

#[test]
fn broken_environment_maps_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let write = |name: &str, bytes: &[u8]| {
        let p = dir.path().join(name);
        std::fs::write(&p, bytes).unwrap();
        p
    };
    // A valid EXR to cut short, and one with a NaN texel.
    let exr_of = |px: Vec<(f32, f32, f32)>, name: &str| {
        use exr::prelude::*;
        let p = dir.path().join(name);
        let (w, h) = (16usize, 8usize);
        Image::from_channels(
            (w, h),
            SpecificChannels::rgb(|pos: Vec2<usize>| px[pos.y() * w + pos.x()]),
        )
        .write()
        .to_file(&p)
        .unwrap();
        p
    };
    let ok = exr_of(vec![(1.0, 0.5, 0.2); 128], "ok.exr");
    let bytes = std::fs::read(&ok).unwrap();
    let mut nan = vec![(1.0, 0.5, 0.2); 128];
    nan[37].1 = f32::NAN;
    let cases: Vec<(PathBuf, Vec<&str>)> = vec![
        (write("empty.exr", b""), vec!["empty.exr", "empty"]),
        (
            write("junk.exr", &junk(4000, 2)),
            vec!["junk.exr", "OpenEXR"],
        ),
        (
            write("cut.exr", &bytes[..bytes.len() * 2 / 3]),
            vec!["cut.exr", "truncated"],
        ),
        (
            write("junk.hdr", &junk(4000, 3)),
            vec!["junk.hdr", "Radiance"],
        ),
        (
            write(
                "cut.hdr",
                b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 100 +X 200\n\x02\x02",
            ),
            vec!["cut.hdr", "Radiance"],
        ),
        (write("light.txt", b"1 2 3"), vec!["light.txt", ".exr"]),
        (exr_of(nan, "nan.exr"), vec!["nan.exr", "NaN"]),
        (PathBuf::from("/nonexistent/sky.exr"), vec!["sky.exr"]),
    ];
    for (p, needles) in cases {
        let o = render(&out, &["--env", p.to_str().unwrap()]);
        println!(
            "{}: {}",
            p.display(),
            String::from_utf8_lossy(&o.stderr).trim()
        );
        refused(&o, &out, &needles);
    }
    // The valid one renders.
    let o = render(&out, &["--env", ok.to_str().unwrap(), "--method", "gt"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn broken_meshes_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let write = |name: &str, bytes: &[u8]| {
        let p = dir.path().join(name);
        std::fs::write(&p, bytes).unwrap();
        p
    };
    let tri = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n";
    let cases: Vec<(PathBuf, Vec<&str>)> = vec![
        (write("empty.obj", b""), vec!["empty.obj", "no (non-degenerate) triangles"]),
        (write("junk.obj", &junk(3000, 4)), vec!["junk.obj"]),
        (write("junk.ply", &junk(3000, 5)), vec!["junk.ply", "PLY"]),
        (
            write("cut.ply", b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n"),
            vec!["cut.ply", "PLY"],
        ),
        (
            write(
                "short.ply",
                b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n\x00\x00",
            ),
            vec!["short.ply"],
        ),
        (write("nan.obj", b"v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"), vec!["nan.obj"]),
        (write("index.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n"), vec!["index.obj"]),
        (
            write("flat.obj", b"v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n"),
            vec!["flat.obj", "no (non-degenerate) triangles"],
        ),
        (write("mesh.stl", tri.as_bytes()), vec!["mesh.stl"]),
    ];
    for (p, needles) in cases {
        let mut args = vec![
            "render",
            "--scene",
            p.to_str().unwrap(),
            "--res",
            "6x5",
            "--quiet",
            "--no-cache",
            "--out",
            out.to_str().unwrap(),
        ];
        if p.extension().is_some_and(|e| e == "obj") {
            args.extend(["--up", "y"]);
        }
        let o = nbf(&args);
        println!(
            "{}: {}",
            p.display(),
            String::from_utf8_lossy(&o.stderr).trim()
        );
        refused(&o, &out, &needles);
    }
    let ok = write("ok.obj", tri.as_bytes());
    let o = nbf(&[
        "render",
        "--scene",
        ok.to_str().unwrap(),
        "--res",
        "6x5",
        "--quiet",
        "--no-cache",
        "--method",
        "gt",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn broken_caches_are_recomputed_with_a_warning() {
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("cache");
    let out = dir.path().join("out");
    let run = || {
        nbf(&[
            "render",
            "--scene",
            "builtin:sphere",
            "--res",
            "6x5",
            "--quiet",
            "--method",
            "neural",
            "--cache",
            cache.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
    };
    let first = run();
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    let files: Vec<PathBuf> = std::fs::read_dir(&cache)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(files.len(), 1, "{files:?}");
    let file = &files[0];
    let good = std::fs::read(file).unwrap();
    let png = std::fs::read(out.join("render-neural.png")).unwrap();
    let mut flipped = good.clone();
    let mid = flipped.len() / 2;
    flipped[mid] ^= 0x40;
    for (what, bytes) in [
        ("empty", Vec::new()),
        ("truncated", good[..good.len() - 7].to_vec()),
        ("one bit flipped", flipped),
        ("junk", junk(good.len(), 6)),
    ] {
        std::fs::write(file, &bytes).unwrap();
        let o = run();
        let err = String::from_utf8_lossy(&o.stderr);
        println!("{what}: {}", err.trim());
        assert!(o.status.success(), "{what}: {err}");
        assert!(!err.contains("panicked"), "{err}");
        let name = file.file_name().unwrap().to_str().unwrap();
        assert!(
            err.contains("warning") && err.contains(name),
            "{what}: {err}"
        );
        // Recomputed and rewritten: the same latents, the same frame.
        assert_eq!(std::fs::read(file).unwrap(), good, "{what}");
        assert_eq!(std::fs::read(out.join("render-neural.png")).unwrap(), png);
    }
}

#[test]
fn unwritable_outputs_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("a-file");
    std::fs::write(&file, b"x").unwrap();
    let o = render(&file, &["--method", "gt"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && !err.contains("panicked"), "{err}");
    assert!(err.contains("a-file"), "{err}");
    assert_eq!(std::fs::read(&file).unwrap(), b"x", "the file is untouched");
}

#[test]
fn surface_options_that_cannot_work_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    // A glossy scene's transport depends on the view: no surface frames.
    let o = nbf(&[
        "render",
        "--surface",
        "--scene",
        "builtin:glossy",
        "--quiet",
        "--out",
        out.to_str().unwrap(),
    ]);
    refused(&o, &out, &["--surface", "DPI"]);
    for bad in ["0", "-1", "NaN"] {
        let arg = format!("--max-edge={bad}");
        let o = render(&out, &["--surface", &arg]);
        refused(&o, &out, &["maximum edge length"]);
    }
    // An edge so short that the points would not fit in memory.
    let o = render(&out, &["--surface", "--max-edge", "0.00001"]);
    refused(&o, &out, &["points", "longer"]);
    // An orbit needs two views.
    let o = nbf(&[
        "animate",
        "--orbit",
        "1",
        "--quiet",
        "--out",
        out.to_str().unwrap(),
    ]);
    refused(&o, &out, &["--orbit 1", "2 views"]);
}
