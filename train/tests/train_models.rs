//! The candle training graphs compute what the kernels and the scalar
//! reference compute: a freshly initialised model exported to nbf's weights
//! gives the same outputs in candle, in the reference and on the device.
//! Tolerance: fp32 everywhere; the reference accumulates in f64, candle and
//! the kernels in f32 in other orders: 1e-4 of the outputs' RMS.
#[path = "../../tests/common/mod.rs"]
mod common;

use candle_core::{Device, Tensor};
use nbf::kernels::conv::{ConvInput, ConvOutput};
use nbf::kernels::encoder::Encoder;
use nbf::kernels::mlp::{FusedMlp, Items};
use nbf::kernels::reference;
use nbf::kernels::{Precision, Rows};
use nbf::nn::{ConvWeights, MlpWeights, NetSpec};
use nbf_train::{TrainConvNet, TrainMlp};

fn close(what: &str, got: &[f32], want: &[f32]) {
    assert_eq!(got.len(), want.len(), "{what}");
    let rms = (want.iter().map(|v| v * v).sum::<f32>() / want.len() as f32).sqrt();
    assert!(rms > 0.0, "{what}: all zero");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g - w).abs() <= 1e-4 * rms,
            "{what} value {i}: {g} vs {w} (rms {rms})"
        );
    }
}

#[test]
fn candle_mlps_match_the_reference_and_the_kernels() {
    let ctx = common::ctx();
    let dev = Device::Cpu;
    let net = NetSpec::default();
    let mut rng = common::Rng::new(9);
    for spec in [&net.dpi, &net.tpi, &net.rotation] {
        let m = TrainMlp::from_weights(spec, &MlpWeights::random(spec, 4), &dev).unwrap();
        let w = m.export().unwrap();
        let n = 37;
        let x = rng.vec(n * spec.input_width(), 1.0);
        let xt = Tensor::from_slice(&x, (n, spec.input_width()), &dev).unwrap();
        let got: Vec<f32> = m
            .forward(&xt)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let want = reference::mlp(spec, &w, &x, n, |v| v);
        close(&format!("{} candle vs reference", spec.name), &got, &want);
        let k = FusedMlp::new(&ctx, spec, &w, Precision::F32, false).unwrap();
        let xr = Rows::upload(&ctx, "x", &x, n, spec.input_width(), Precision::F32).unwrap();
        let yr = Rows::new(&ctx, "y", n, spec.output, Precision::F32).unwrap();
        ctx.run(|rec| k.record(rec, &xr, &yr, Items::All)).unwrap();
        close(
            &format!("{} kernel vs candle", spec.name),
            &yr.read(&ctx).unwrap(),
            &got,
        );
    }
    common::assert_clean(&ctx);
}

#[test]
fn candle_encoder_and_decoder_match_the_reference_and_the_kernels() {
    let ctx = common::ctx();
    let dev = Device::Cpu;
    let net = NetSpec::default();
    let mut rng = common::Rng::new(10);
    let b = 2;
    // Encoder: HDR-like positive maps (the μ-law input), NHWC.
    let e = TrainConvNet::from_weights(&net.encoder, &ConvWeights::random(&net.encoder, 6), &dev)
        .unwrap();
    let ew = e.export().unwrap();
    let n = net.encoder.map_size;
    let maps: Vec<f32> = rng
        .vec(b * n * n * 3, 1.0)
        .iter()
        .map(|v| (v * 3.0).exp())
        .collect();
    let mt = Tensor::from_slice(&maps, (b, n, n, 3), &dev).unwrap();
    let z: Vec<f32> = e
        .encode(&mt)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    close(
        "encoder candle vs reference",
        &z,
        &reference::encoder(&net.encoder, &ew, &maps, |v| v),
    );
    let k = Encoder::new(&ctx, &net.encoder, &ew, Precision::F32).unwrap();
    let scratch = k.scratch(&ctx, b).unwrap();
    let xr = Rows::upload(&ctx, "maps", &maps, b * n * n, 3, Precision::F32).unwrap();
    let zr = Rows::new(&ctx, "z", b, net.encoder.output_width(), Precision::F32).unwrap();
    ctx.run(|rec| k.record(rec, &xr, &scratch, &zr)).unwrap();
    close("encoder kernel vs candle", &zr.read(&ctx).unwrap(), &z);

    // Decoder: latents to maps.
    let d = TrainConvNet::from_weights(&net.decoder, &ConvWeights::random(&net.decoder, 7), &dev)
        .unwrap();
    let dw = d.export().unwrap();
    let lat = rng.vec(b * net.latent, 1.0);
    let lt = Tensor::from_slice(&lat, (b, net.latent), &dev).unwrap();
    let out: Vec<f32> = d
        .decode(&lt)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    close(
        "decoder candle vs reference",
        &out,
        &reference::decoder(&net.decoder, &dw, &lat, |v| v),
    );
    let kd = Encoder::new(&ctx, &net.decoder, &dw, Precision::F32).unwrap();
    let scratch = kd.scratch(&ctx, b).unwrap();
    let zin = Rows::upload(&ctx, "z", &lat, b, net.latent, Precision::F32).unwrap();
    let mo = Rows::new(&ctx, "maps", b * n * n, 3, Precision::F32).unwrap();
    ctx.run(|rec| {
        kd.record_io(
            rec,
            ConvInput::Latent(&zin),
            &scratch,
            ConvOutput::Maps(&mo),
            &mut Vec::new(),
        )
    })
    .unwrap();
    close("decoder kernel vs candle", &mo.read(&ctx).unwrap(), &out);
    common::assert_clean(&ctx);
}

#[test]
fn a_run_that_cannot_be_shipped_leaves_the_folder_as_it_was() {
    // `nbf eval --ship DIR` copies the weights and writes DIR's manifest
    // from the run's and its training data's manifests. A run whose manifest
    // names no data, or names data that is not there, is refused before the
    // first file is copied: DIR keeps what it held.
    use nbf_train::stages::{load_run, ship};
    let ctx = common::ctx();
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    std::fs::create_dir_all(&run).unwrap();
    for f in ["encoder", "decoder", "dpi"] {
        let name = format!("{f}.safetensors");
        std::fs::copy(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("..")
                .join("models")
                .join(&name),
            run.join(&name),
        )
        .unwrap();
    }
    let m = load_run(&NetSpec::default(), &run, None).unwrap();
    let out = dir.path().join("out");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("kept.txt"), "before").unwrap();
    let listing = |d: &std::path::Path| {
        let mut v: Vec<String> = std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    };
    for manifest in [
        "{\"steps\":10}".to_string(),
        format!("{{\"data\":\"{}\"}}", dir.path().join("absent").display()),
    ] {
        std::fs::write(run.join("manifest.json"), &manifest).unwrap();
        let e = ship(&ctx, &m, &run, None, &out, "table")
            .unwrap_err()
            .to_string();
        assert!(e.contains("manifest.json"), "{manifest}: {e}");
        assert_eq!(listing(&out), ["kept.txt"], "{manifest}");
    }
    common::assert_clean(&ctx);
}
