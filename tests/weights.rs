//! safetensors weights: round trips, and every way a file can be wrong is a
//! clear error naming the file and the tensor.
mod common;

use std::path::Path;

use nbf::Error;
use nbf::kernels::mlp::{FusedMlp, Items};
use nbf::kernels::reference;
use nbf::kernels::{Precision, Rows};
use nbf::nn::{MlpSpec, MlpWeights, NetSpec, WeightsDtype};

type RawTensor = (String, safetensors::Dtype, Vec<usize>, Vec<u8>);

fn raw_file(tensors: &[(&str, safetensors::Dtype, Vec<usize>, Vec<u8>)]) -> Vec<u8> {
    let views: Vec<_> = tensors
        .iter()
        .map(|(n, d, s, data)| {
            (
                n.to_string(),
                safetensors::tensor::TensorView::new(*d, s.clone(), data).unwrap(),
            )
        })
        .collect();
    safetensors::serialize(views, None).unwrap()
}

fn expect_err(bytes: &[u8], what: &[&str]) {
    let spec = NetSpec::default().dpi;
    let e = MlpWeights::from_bytes(bytes, Path::new("models/dpi.safetensors"), "dpi", &spec)
        .expect_err("must be refused");
    assert!(matches!(e, Error::Weights { .. }), "{e}");
    let msg = e.to_string();
    assert!(msg.contains("models/dpi.safetensors"), "{msg}");
    for w in what {
        assert!(msg.contains(w), "{msg:?} lacks {w:?}");
    }
}

fn valid_file(dtype: WeightsDtype) -> (Vec<u8>, MlpWeights) {
    let spec = NetSpec::default().dpi;
    let w = MlpWeights::random(&spec, 1);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("w.safetensors");
    w.save(&path, "dpi", &spec, dtype).unwrap();
    (std::fs::read(&path).unwrap(), w)
}

#[test]
fn round_trip_fp32_and_fp16() {
    let spec = NetSpec::default().dpi;
    for dtype in [WeightsDtype::F32, WeightsDtype::F16] {
        let (bytes, w) = valid_file(dtype);
        let back = MlpWeights::from_bytes(&bytes, Path::new("w"), "dpi", &spec).unwrap();
        for ((w0, b0), (w1, b1)) in w.layers.iter().zip(&back.layers) {
            let tol = if dtype == WeightsDtype::F32 {
                0.0
            } else {
                2f32.powi(-11)
            };
            for (a, b) in w0.iter().chain(b0).zip(w1.iter().chain(b1)) {
                assert!((a - b).abs() <= tol * a.abs() + 1e-7, "{a} vs {b}");
            }
        }
    }
}

#[test]
fn broken_files_name_the_file_and_the_tensor() {
    let (good, _) = valid_file(WeightsDtype::F16);
    expect_err(&[], &["empty"]);
    expect_err(
        b"definitely not safetensors",
        &["not a readable safetensors file"],
    );
    expect_err(&good[..good.len() / 2], &["truncated or corrupt"]);
    expect_err(&good[..7], &["truncated or corrupt"]);
    // A file that lacks a tensor, has a wrong shape, a wrong dtype, or NaN.
    let spec = NetSpec::default().dpi;
    let shapes = spec.layers();
    let f16 = |n: usize, v: f32| {
        std::iter::repeat_n(half::f16::from_f32(v).to_le_bytes(), n)
            .flatten()
            .collect::<Vec<u8>>()
    };
    let mut base: Vec<RawTensor> = Vec::new();
    for (i, s) in shapes.iter().enumerate() {
        base.push((
            format!("dpi.layers.{i}.weight"),
            safetensors::Dtype::F16,
            vec![s.m, s.k],
            f16(s.m * s.k, 0.01),
        ));
        base.push((
            format!("dpi.layers.{i}.bias"),
            safetensors::Dtype::F16,
            vec![s.m],
            f16(s.m, 0.0),
        ));
    }
    let build = |edit: &dyn Fn(&mut Vec<RawTensor>)| {
        let mut t = base.clone();
        edit(&mut t);
        let refs: Vec<(&str, safetensors::Dtype, Vec<usize>, Vec<u8>)> = t
            .iter()
            .map(|(n, d, s, b)| (n.as_str(), *d, s.clone(), b.clone()))
            .collect();
        raw_file(&refs)
    };
    // Sanity: the unedited file loads.
    MlpWeights::from_bytes(&build(&|_| {}), Path::new("ok"), "dpi", &spec).unwrap();
    expect_err(
        &build(&|t| t.retain(|x| x.0 != "dpi.layers.2.bias")),
        &["dpi.layers.2.bias", "missing"],
    );
    expect_err(
        &build(&|t| {
            t[2].2 = vec![256, 255];
            t[2].3.truncate(256 * 255 * 2);
        }),
        &["dpi.layers.1.weight", "shape [256, 255]", "[256, 256]"],
    );
    expect_err(
        &build(&|t| {
            t[1].1 = safetensors::Dtype::I16;
        }),
        &["dpi.layers.0.bias", "dtype I16"],
    );
    expect_err(
        &build(&|t| {
            let nan = half::f16::NAN.to_le_bytes();
            t[4].3[20..22].copy_from_slice(&nan);
        }),
        &["dpi.layers.2.weight", "non-finite", "flat index 10"],
    );
    // Through the file system: a missing file is an I/O error naming it.
    let e = MlpWeights::load(Path::new("/nonexistent/dpi.safetensors"), "dpi", &spec)
        .err()
        .unwrap();
    assert!(
        e.to_string().contains("/nonexistent/dpi.safetensors"),
        "{e}"
    );
}

#[test]
fn save_is_atomic_and_loaded_weights_drive_the_kernel() {
    let ctx = common::ctx();
    let spec = NetSpec::default().dpi;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("dpi.safetensors");
    let w = MlpWeights::random(&spec, 3);
    w.save(&path, "dpi", &spec, WeightsDtype::F16).unwrap();
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names.len(), 1, "no temporary file left: {names:?}");
    let loaded = MlpWeights::load(&path, "dpi", &spec).unwrap();
    // The file records the head's light features, so a loader that starts
    // from the head without them gets the spec back.
    let (_, recorded) = MlpWeights::load_head(&path, "dpi", &spec.with_light_sh(0)).unwrap();
    assert_eq!(recorded, spec);
    kernel_matches_reference(&ctx, &spec, &loaded, 70, 4);
}

/// The fused kernel (fp16 storage) on `n` seeded rows against the scalar
/// reference with the same rounding. Tolerance: fp16 activations between
/// the layers, each rounded once to 2^-11; 5e-3 relative (0.5 absolute
/// floor) leaves room for four layers' accumulated rounding.
fn kernel_matches_reference(
    ctx: &nbf::vk::Context,
    spec: &MlpSpec,
    w: &MlpWeights,
    n: usize,
    seed: u64,
) {
    let p = Precision::F16Storage;
    let net = FusedMlp::new(ctx, spec, w, p, false).unwrap();
    let k = spec.input_width();
    let x: Vec<f32> = common::Rng::new(seed)
        .vec(n * k, 1.0)
        .into_iter()
        .map(|v| p.round(v))
        .collect();
    let xr = Rows::upload(ctx, "x", &x, n, k, p).unwrap();
    let yr = Rows::new(ctx, "y", n, 3, p).unwrap();
    ctx.run(|r| net.record(r, &xr, &yr, Items::All)).unwrap();
    let want = reference::mlp(spec, w, &x, n, |v| p.round(v));
    for (g, r) in yr.read(ctx).unwrap().iter().zip(&want) {
        assert!((g - r).abs() <= 5e-3 * r.abs().max(0.5), "{g} vs {r}");
    }
    common::assert_clean(ctx);
}

#[test]
fn a_head_of_other_widths_loads_as_it_was_trained() {
    let ctx = common::ctx();
    let base = NetSpec::default().dpi;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("dpi.safetensors");
    // Odd widths and one layer more than the shipped head: nothing in the
    // loader or the kernel may assume 256 or three layers.
    let spec = base.with_hidden(&[200, 72, 136, 40]).unwrap();
    let w = MlpWeights::random(&spec, 5);
    w.save(&path, "dpi", &spec, WeightsDtype::F16).unwrap();
    let (loaded, got) = MlpWeights::load_head(&path, "dpi", &base.with_light_sh(0)).unwrap();
    assert_eq!(got, spec, "the widths come back from the file's shapes");
    kernel_matches_reference(&ctx, &got, &loaded, 37, 6);

    // A layer wider than the kernels take is refused, naming the file.
    let mut wide = base.clone();
    wide.hidden = vec![MlpSpec::MAX_HIDDEN + 1, 16];
    let bad = dir.path().join("wide.safetensors");
    MlpWeights::random(&wide, 1)
        .save(&bad, "dpi", &wide, WeightsDtype::F16)
        .unwrap();
    let e = MlpWeights::load_head(&bad, "dpi", &base).expect_err("must be refused");
    let msg = e.to_string();
    assert!(
        msg.contains("wide.safetensors") && msg.contains("hidden widths"),
        "{msg}"
    );
    assert!(base.with_hidden(&[]).is_err() && base.with_hidden(&[64, 0]).is_err());
}

#[test]
fn a_head_grown_wider_keeps_its_outputs() {
    let base = NetSpec::default().dpi.with_hidden(&[40, 24, 8]).unwrap();
    let small = MlpWeights::random(&base, 2);
    let wide = base.with_hidden(&[72, 24, 33]).unwrap();
    let grown = small.widened(&base, &wide, 9).unwrap();
    grown.check(&wide).unwrap();
    let n = 29;
    let x = common::Rng::new(8).vec(n * base.input_width(), 1.0);
    let before = reference::mlp(&base, &small, &x, n, |v| v);
    let after = reference::mlp(&wide, &grown, &x, n, |v| v);
    // The new units add exact zeros: only the summation order of the fp32
    // dot products may differ, a few ulps of the largest term.
    for (a, b) in before.iter().zip(&after) {
        assert!((a - b).abs() <= 1e-5 * a.abs().max(1.0), "{a} vs {b}");
    }
    // The new units are live (their incoming weights are not zero), so
    // training can grow them in.
    let (w1, _) = &grown.layers[0];
    let k = wide.input_width();
    assert!(w1[40 * k..].iter().any(|&v| v != 0.0));
    // Narrower, deeper or another output: refused, naming the widths.
    for to in [
        base.with_hidden(&[32, 24, 8]).unwrap(),
        base.with_hidden(&[40, 24, 8, 8]).unwrap(),
    ] {
        let e = small.widened(&base, &to, 1).expect_err("must be refused");
        assert!(e.to_string().contains("cannot grow"), "{e}");
    }
}

#[test]
fn conv_weights_round_trip_and_name_bad_tensors() {
    use nbf::nn::ConvWeights;
    let net = NetSpec::default();
    let dir = tempfile::tempdir().unwrap();
    for (spec, prefix) in [(&net.encoder, "encoder"), (&net.decoder, "decoder")] {
        let w = ConvWeights::random(spec, 2);
        let path = dir.path().join(format!("{prefix}.safetensors"));
        w.save(&path, prefix, spec, WeightsDtype::F32).unwrap();
        let back = ConvWeights::load(&path, prefix, spec).unwrap();
        assert_eq!(back.layers.len(), spec.layers.len());
        for ((w0, b0), (w1, b1)) in w.layers.iter().zip(&back.layers) {
            assert_eq!(w0, w1);
            assert_eq!(b0, b1);
        }
        // The encoder's file does not fit the decoder (transposed shapes differ).
        let other = if prefix == "encoder" {
            &net.decoder
        } else {
            &net.encoder
        };
        let e = ConvWeights::load(&path, prefix, other).expect_err("wrong network");
        assert!(
            e.to_string().contains(&format!("{prefix}.layers.0.weight")),
            "{e}"
        );
    }
}

#[test]
fn fp32_masters_load_beside_the_fp16_weights() {
    use nbf::nn::models::Models;
    let dir = tempfile::tempdir().unwrap();
    // No fp32/: no masters (not an error).
    assert!(Models::load_masters(dir.path()).unwrap().is_none());
    let m = Models::shipped().unwrap();
    let s = &m.spec;
    let fp32 = dir.path().join("fp32");
    std::fs::create_dir_all(&fp32).unwrap();
    // Masters that differ from the fp16 weights below fp16's resolution.
    let nudge = |v: &[f32]| -> Vec<f32> { v.iter().map(|x| x + 1e-6).collect() };
    let mut enc = m.encoder.clone();
    enc.layers[0].0 = nudge(&enc.layers[0].0);
    enc.save(
        &fp32.join("encoder.safetensors"),
        "encoder",
        &s.encoder,
        WeightsDtype::F32,
    )
    .unwrap();
    save_all_but_the_encoder(&m, &fp32, WeightsDtype::F32);
    let back = Models::load_masters(dir.path()).unwrap().expect("masters");
    assert_eq!(back.encoder.layers[0].0, enc.layers[0].0);
    assert_eq!(back.dpi.layers, m.dpi.layers);
    // A master missing is an error naming it.
    std::fs::remove_file(fp32.join("tpi.safetensors")).unwrap();
    let e = Models::load_masters(dir.path()).expect_err("tpi missing");
    assert!(e.to_string().contains("tpi.safetensors"), "{e}");
}

/// An encoder's file records the light normalisation it was trained on;
/// `Models::load` reads it back, a file without it is the mean rule, and an
/// unknown rule is an error naming the file.
#[test]
fn encoder_files_record_their_light_normalisation() {
    use nbf::nn::LightNorm;
    use nbf::nn::models::Models;
    let m = Models::shipped().unwrap();
    let s = &m.spec;
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    save_all_but_the_encoder(&m, d, WeightsDtype::F16);
    let enc = d.join("encoder.safetensors");
    for norm in [LightNorm::PerChannel, LightNorm::Mean] {
        m.encoder
            .save_encoder(&enc, &s.encoder, WeightsDtype::F16, norm)
            .unwrap();
        let back = Models::load(d).unwrap();
        assert_eq!(back.light_norm, norm);
        assert_eq!(back.encoder.layers, m.encoder.layers);
    }
    // No metadata: the mean rule (files written before the rule was recorded).
    m.encoder
        .save(&enc, "encoder", &s.encoder, WeightsDtype::F16)
        .unwrap();
    assert_eq!(Models::load(d).unwrap().light_norm, LightNorm::Mean);
    // An unknown rule.
    m.encoder
        .save_with_metadata(
            &enc,
            "encoder",
            &s.encoder,
            WeightsDtype::F16,
            &[(LightNorm::METADATA_KEY, "luminance")],
        )
        .unwrap();
    let e = Models::load(d).expect_err("unknown rule");
    let msg = e.to_string();
    assert!(
        msg.contains("encoder.safetensors") && msg.contains("luminance"),
        "{msg}"
    );
}

/// The decoder, DPI, TPI and rotation weights of `m` into `dir`.
fn save_all_but_the_encoder(
    m: &nbf::nn::models::Models,
    dir: &std::path::Path,
    dtype: WeightsDtype,
) {
    let s = &m.spec;
    m.decoder
        .save(
            &dir.join("decoder.safetensors"),
            "decoder",
            &s.decoder,
            dtype,
        )
        .unwrap();
    for (w, name, spec) in [
        (&m.dpi, "dpi", &s.dpi),
        (&m.tpi, "tpi", &s.tpi),
        (&m.rotation, "rotation", &s.rotation),
    ] {
        w.save(&dir.join(format!("{name}.safetensors")), name, spec, dtype)
            .unwrap();
    }
}
