//! Smoke training (feature `train`): a small network of the default family
//! on tiny data (procedural lights, transport maps traced from random scenes
//! by the precompute kernels) for a few hundred steps; the loss must fall by
//! a stated factor, and a resumed run continues exactly where it stopped.
#![cfg(feature = "train")]
mod common;

use nbf::nn::train::data::{Rng, procedural_lights, transport_maps};
use nbf::nn::train::trainer::{Head, TrainOptions, small_spec, train_product};

#[test]
fn loss_falls_and_resume_is_exact() {
    let ctx = common::ctx();
    let n = 32;
    let mut rng = Rng::new(11);
    let lights = procedural_lights(&mut rng, 24, n);
    let transports = transport_maps(&ctx, &mut rng, 24, n, None, false).unwrap();
    common::assert_clean(&ctx);
    let spec = small_spec(n, 8);
    let dir = tempfile::tempdir().unwrap();
    let o = TrainOptions {
        steps: 600,
        batch: 8,
        lr: 2e-3,
        seed: 5,
        every: 100,
        out: dir.path().join("run"),
    };
    let t0 = std::time::Instant::now();
    let (model, log, _) = train_product(
        &spec,
        Head::Dpi,
        (&lights, &[&transports[..]]),
        (&lights[..8], &[&transports[..8]]),
        &o,
        |_| {},
    )
    .unwrap();
    let mean = |s: &[nbf::nn::train::trainer::LogPoint]| {
        s.iter().map(|p| p.loss).sum::<f32>() / s.len() as f32
    };
    let (first, last) = (mean(&log[..20]), mean(&log[log.len() - 20..]));
    println!(
        "600 steps in {:.1} s: loss {first:.4} -> {last:.4}, validation DPI error {:.4} -> {:.4}",
        t0.elapsed().as_secs_f64(),
        log[99].val_dpi,
        log[599].val_dpi
    );
    // Stated factor: the loss falls at least 3x in 600 steps (measured: 4.2x).
    assert!(last * 3.0 < first, "loss {first} -> {last}");

    // The training curve plots.
    let png = dir.path().join("curve.png");
    nbf::nn::train::curve::plot(&log, &png).unwrap();
    let img = image::open(&png).unwrap().to_rgb8();
    assert_eq!(img.dimensions(), (800, 480));
    assert!(
        img.pixels().any(|p| p.0 == [255, 150, 60]),
        "the L_DPI series is drawn"
    );

    // The evaluation table runs on the trained model (small held-out set).
    let table = nbf::nn::train::eval::table(&model, &lights[..4], &transports[..4], 2).unwrap();
    println!("{table}");
    for row in [
        "neural (ours)",
        "SH, degree 7",
        "Haar, scaling + 31",
        "SG, 16 lobes",
    ] {
        assert!(table.contains(row), "{table}");
    }

    // Resume: 200 steps, stop, continue to 300 = the first 300 steps in one go.
    let o2 = TrainOptions {
        out: dir.path().join("resumed"),
        steps: 200,
        ..o.clone()
    };
    train_product(
        &spec,
        Head::Dpi,
        (&lights, &[&transports[..]]),
        (&lights[..8], &[&transports[..8]]),
        &o2,
        |_| {},
    )
    .unwrap();
    let o3 = TrainOptions { steps: 300, ..o2 };
    let (_, rest, step) = train_product(
        &spec,
        Head::Dpi,
        (&lights, &[&transports[..]]),
        (&lights[..8], &[&transports[..8]]),
        &o3,
        |_| {},
    )
    .unwrap();
    assert_eq!((rest.len(), step), (100, 300));
    assert_eq!(
        rest.last().unwrap().loss,
        log[299].loss,
        "resumed run diverged"
    );
}

#[test]
fn tpi_loss_falls() {
    use nbf::kernels::transport::MapKind;
    use nbf::nn::train::data::pixel_maps;
    let ctx = common::ctx();
    let n = 32;
    let mut rng = Rng::new(12);
    let lights = procedural_lights(&mut rng, 24, n);
    let px = pixel_maps(
        &ctx,
        &mut rng,
        24,
        n,
        None,
        false,
        &[MapKind::Visibility, MapKind::Brdf],
    )
    .unwrap();
    common::assert_clean(&ctx);
    let dir = tempfile::tempdir().unwrap();
    let o = TrainOptions {
        steps: 400,
        batch: 8,
        lr: 2e-3,
        seed: 6,
        every: 200,
        out: dir.path().to_path_buf(),
    };
    let pp = [&px[0][..], &px[1][..]];
    let vp = [&px[0][..8], &px[1][..8]];
    let (_, log, _) = train_product(
        &small_spec(n, 8),
        Head::Tpi,
        (&lights, &pp),
        (&lights[..8], &vp),
        &o,
        |_| {},
    )
    .unwrap();
    let mean = |s: &[nbf::nn::train::trainer::LogPoint]| {
        s.iter().map(|p| p.loss).sum::<f32>() / s.len() as f32
    };
    let (first, last) = (mean(&log[..20]), mean(&log[log.len() - 20..]));
    println!("TPI 400 steps: loss {first:.4} -> {last:.4}");
    // Stated factor: the TPI loss falls at least 3x in 400 steps (measured: 4.3x).
    assert!(last * 3.0 < first, "loss {first} -> {last}");
}

#[test]
fn rotation_loss_falls() {
    use nbf::nn::ConvWeights;
    use nbf::nn::train::trainer::train_rotation;
    let n = 32;
    let mut rng = Rng::new(13);
    let lights = procedural_lights(&mut rng, 24, n);
    let spec = small_spec(n, 8);
    // A fixed (random) encoder: the rotation net learns in its latent space.
    let enc = ConvWeights::random(&spec.encoder, 3);
    let dir = tempfile::tempdir().unwrap();
    let o = TrainOptions {
        steps: 300,
        batch: 8,
        lr: 2e-3,
        seed: 7,
        every: 100,
        out: dir.path().to_path_buf(),
    };
    let (_, log, _) = train_rotation(&spec, &enc, &lights, &lights[..8], &o, |_| {}).unwrap();
    let mean = |s: &[nbf::nn::train::trainer::LogPoint]| {
        s.iter().map(|p| p.loss).sum::<f32>() / s.len() as f32
    };
    let (first, last) = (mean(&log[..20]), mean(&log[log.len() - 20..]));
    println!(
        "rotation 300 steps: L1 {first:.4} -> {last:.4}, validation {:.4} -> {:.4}",
        log[99].val_dpi, log[299].val_dpi
    );
    // Stated factor: the latent L1 falls at least 3x in 300 steps (measured: 4.3x).
    assert!(last * 3.0 < first, "loss {first} -> {last}");
}
