//! The shipped weights (models/): they load, and their DPI error on the fixed
//! regression set matches what their manifest recorded (a regression guard),
//! through candle and through the Vulkan kernels alike.
#[path = "../../tests/common/mod.rs"]
mod common;

use nbf::nn::models::Models;

#[test]
fn shipped_weights_load_and_are_finite() {
    let m = Models::shipped().unwrap();
    for (w, b) in m
        .encoder
        .layers
        .iter()
        .chain(&m.decoder.layers)
        .chain(&m.dpi.layers)
        .chain(&m.tpi.layers)
        .chain(&m.rotation.layers)
        .chain(m.pixel_encoder.iter().flat_map(|e| &e.layers))
    {
        assert!(w.iter().chain(b).all(|v| v.is_finite()));
    }
    for key in [
        "regression_dpi_rel_error",
        "regression_tpi_rel_error",
        "regression_rotation_latent_l1",
    ] {
        assert!(
            Models::manifest_value(key).is_some(),
            "{key} missing: {}",
            nbf::nn::models::MANIFEST
        );
    }
}

/// The TPI and rotation heads keep the errors their manifest recorded on
/// their fixed regression sets (candle; same tolerance as the DPI guard).
#[test]
fn shipped_tpi_and_rotation_keep_their_regression_error() {
    use candle_core::Device;
    use nbf_train::data::{regression_set, regression_tpi_set};
    use nbf_train::product::{App, ProductModel};
    use nbf_train::trainer::{rotation_error, validate_with};
    use nbf_train::{TrainConvNet, TrainMlp};
    let ctx = common::ctx();
    let m = Models::shipped().unwrap();
    let dev = Device::Cpu;
    let n = m.spec.encoder.map_size;
    let encoder = TrainConvNet::from_weights(&m.spec.encoder, &m.encoder, &dev).unwrap();
    let model = ProductModel {
        spec: m.spec.clone(),
        head: App::Tpi,
        encoder: encoder.clone(),
        decoder: TrainConvNet::from_weights(&m.spec.decoder, &m.decoder, &dev).unwrap(),
        net: TrainMlp::from_weights(&m.spec.tpi, &m.tpi, &dev).unwrap(),
    };
    // The per-pixel maps through the shipped pixels' encoder, where there is one.
    let pixels = m
        .pixel_encoder
        .as_ref()
        .map(|w| TrainConvNet::from_weights(&m.spec.encoder, w, &dev).unwrap());
    let [l, v, b] = regression_tpi_set(&ctx, n, m.light_norm).unwrap();
    let err = validate_with(&model, pixels.as_ref(), &l, &[&v[..], &b[..]], &dev).unwrap() as f64;
    let want = Models::manifest_value("regression_tpi_rel_error").unwrap();
    assert!(
        (err - want).abs() < 1e-3,
        "regression-set TPI error {err} vs the manifest's {want}"
    );
    let (lights, _) = regression_set(&ctx, n, m.light_norm).unwrap();
    let rot = TrainMlp::from_weights(&m.spec.rotation, &m.rotation, &dev).unwrap();
    let err = rotation_error(&encoder, &rot, &lights).unwrap() as f64;
    let want = Models::manifest_value("regression_rotation_latent_l1").unwrap();
    assert!(
        (err - want).abs() < 1e-3,
        "regression-set rotation latent L1 {err} vs the manifest's {want}"
    );
    common::assert_clean(&ctx);
}

#[test]
fn shipped_weights_keep_their_regression_error() {
    use candle_core::Device;
    use nbf::kernels::encoder::Encoder;
    use nbf::kernels::mlp::{FusedMlp, Items};
    use nbf::kernels::{Precision, Rows};
    use nbf_train::product::{App, ProductModel};
    use nbf_train::trainer::validate_with;
    use nbf_train::{TrainConvNet, TrainMlp, data::regression_set};
    let ctx = common::ctx();
    let m = Models::shipped().unwrap();
    let dev = Device::Cpu;
    let model = ProductModel {
        spec: m.spec.clone(),
        head: App::Dpi,
        encoder: TrainConvNet::from_weights(&m.spec.encoder, &m.encoder, &dev).unwrap(),
        decoder: TrainConvNet::from_weights(&m.spec.decoder, &m.decoder, &dev).unwrap(),
        net: TrainMlp::from_weights(&m.spec.dpi, &m.dpi, &dev).unwrap(),
    };
    let n = m.spec.encoder.map_size;
    let pixels = m
        .pixel_encoder
        .as_ref()
        .map(|w| TrainConvNet::from_weights(&m.spec.encoder, w, &dev).unwrap());
    let (lights, transports) = regression_set(&ctx, n, m.light_norm).unwrap();
    let err =
        validate_with(&model, pixels.as_ref(), &lights, &[&transports[..]], &dev).unwrap() as f64;
    let want = Models::manifest_value("regression_dpi_rel_error").unwrap();
    // Same data, same weights, same code: only float summation order may
    // differ (thread counts): 1e-3 absolute on a relative error.
    assert!(
        (err - want).abs() < 1e-3,
        "regression-set DPI error {err} vs the manifest's {want}"
    );

    // The kernels (fp32) predict what candle predicts on these pairs.
    // The lights through the encoder, the transports through the pixels'.
    let k = lights.len().min(transports.len());
    let encode = |w: &nbf::nn::ConvWeights, maps: &[nbf::sphere::octahedral::SphericalMap]| {
        let x: Vec<f32> = maps[..k]
            .iter()
            .flat_map(|m| m.rgb.iter().flatten().copied())
            .collect();
        let enc = Encoder::new(&ctx, &m.spec.encoder, w, Precision::F32).unwrap();
        let scratch = enc.scratch(&ctx, k).unwrap();
        let xr = Rows::upload(&ctx, "maps", &x, k * n * n, 3, Precision::F32).unwrap();
        let z = Rows::new(&ctx, "z", k, m.spec.latent, Precision::F32).unwrap();
        ctx.run(|rec| enc.record(rec, &xr, &scratch, &z)).unwrap();
        z.read(&ctx).unwrap()
    };
    let zv = [
        encode(&m.encoder, &lights),
        encode(m.pixel_encoder(), &transports),
    ]
    .concat();
    let lw = m.spec.latent;
    // The head's light rows: latent, then the light features it reads.
    let f = nbf::nn::light_features::LightFeatures::new(&m.spec.dpi, n).of(&lights);
    let x: Vec<f32> = (0..k)
        .flat_map(|i| {
            zv[i * lw..(i + 1) * lw]
                .iter()
                .chain(&f[i])
                .chain(&zv[(k + i) * lw..(k + i + 1) * lw])
                .copied()
                .collect::<Vec<_>>()
        })
        .collect();
    let net = FusedMlp::new(&ctx, &m.spec.dpi, &m.dpi, Precision::F32, false).unwrap();
    let xin = Rows::upload(&ctx, "x", &x, k, m.spec.dpi.input_width(), Precision::F32).unwrap();
    let y = Rows::new(&ctx, "y", k, 3, Precision::F32).unwrap();
    ctx.run(|rec| net.record(rec, &xin, &y, Items::All))
        .unwrap();
    let got = y.read(&ctx).unwrap();
    let want = nbf_train::eval::neural_dpi(&model, pixels.as_ref(), &lights, &transports).unwrap();
    for i in 0..k {
        for c in 0..3 {
            let (g, w) = (got[3 * i + c] as f64, want[i][c]);
            assert!(
                (g - w).abs() <= 1e-3 * w.abs().max(0.1),
                "pair {i} channel {c}: kernels {g} vs candle {w}"
            );
        }
    }
    common::assert_clean(&ctx);
}
