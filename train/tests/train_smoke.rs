//! Smoke training (feature `train`): a small network of the default family
//! on tiny data (procedural lights, transport maps traced from random scenes
//! by the precompute kernels) for a few hundred steps; the loss must fall by
//! a stated factor, and a resumed run continues exactly where it stopped.
#[path = "../../tests/common/mod.rs"]
mod common;

use nbf::nn::LightNorm;
use nbf_train::data::{Rng, procedural_lights, transport_maps};
use nbf_train::product::App;
use nbf_train::run::Pairs;
use nbf_train::run::TrainOptions;
use nbf_train::trainer::{small_spec, train_product};

/// The mean loss of a run's first and last 20 logged steps.
fn first_and_last_losses(log: &[nbf_train::run::LogPoint]) -> (f32, f32) {
    let mean =
        |s: &[nbf_train::run::LogPoint]| s.iter().map(|p| p.loss).sum::<f32>() / s.len() as f32;
    (mean(&log[..20]), mean(&log[log.len() - 20..]))
}

/// A smoke run's options: lr 2e-3, all pairs, no energy term, no TPI head
/// beside, a constant rate.
fn options(
    steps: usize,
    batch: usize,
    seed: u64,
    every: usize,
    out: impl Into<std::path::PathBuf>,
) -> TrainOptions {
    TrainOptions {
        steps,
        batch,
        lr: 2e-3,
        seed,
        every,
        out: out.into(),
        pairs: Pairs::All,
        energy: 0.0,
        with_tpi: false,
        lr_decay: 0.0,
    }
}

/// `lights` procedural lights and `maps` traced transport maps at 32², from
/// `seed`, and the small spec the smoke runs train on them.
fn seeded_scene(
    seed: u64,
    lights: usize,
    maps: usize,
) -> (
    Vec<nbf::sphere::octahedral::SphericalMap>,
    Vec<nbf::sphere::octahedral::SphericalMap>,
    nbf::nn::NetSpec,
) {
    let ctx = common::ctx();
    let n = 32;
    let mut rng = Rng::new(seed);
    let l = procedural_lights(&mut rng, lights, n);
    let t = transport_maps(&ctx, &mut rng, maps, n, None, false).unwrap();
    common::assert_clean(&ctx);
    (l, t, small_spec(n, 8))
}

#[test]
fn loss_falls_and_resume_is_exact() {
    let (lights, transports, spec) = seeded_scene(11, 24, 24);
    let dir = tempfile::tempdir().unwrap();
    let o = options(600, 8, 5, 100, dir.path().join("run"));
    let t0 = std::time::Instant::now();
    let (model, log, _, _) = train_product(
        &spec,
        App::Dpi,
        (&lights, &[&transports[..]]),
        (&lights[..8], &[&transports[..8]]),
        &o,
        |_| {},
    )
    .unwrap();
    let (first, last) = first_and_last_losses(&log);
    println!(
        "600 steps in {:.1} s: loss {first:.4} -> {last:.4}, validation DPI error {:.4} -> {:.4}",
        t0.elapsed().as_secs_f64(),
        log[99].val_dpi,
        log[599].val_dpi
    );
    // Stated factor: the loss falls at least 3x in 600 steps (measured: 5.9x with all pairs, 4.2x diagonal).
    assert!(last * 3.0 < first, "loss {first} -> {last}");

    // The evaluation table runs on the trained model (small held-out set).
    let table = nbf_train::eval::table(&model, &lights[..4], &transports[..4], 2).unwrap();
    println!("{table}");
    for row in [
        "neural D(E(f)) (ours)",
        "neural DPI(z_l, z_t) (ours)",
        "SH, degree 7",
        "Haar, scaling + 31",
        "SG, 16 lobes",
        "(no head) ∫ D(E(l)) · D(E(t))",
        "(no head) ∫ l · D(E(t)), the light exact",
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
        App::Dpi,
        (&lights, &[&transports[..]]),
        (&lights[..8], &[&transports[..8]]),
        &o2,
        |_| {},
    )
    .unwrap();
    let o3 = TrainOptions { steps: 300, ..o2 };
    let (_, rest, step, _) = train_product(
        &spec,
        App::Dpi,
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

    // An annealed joint stage: the same steps as the constant rate until its
    // last half begins, other ones after (the rate falls towards zero).
    let od = TrainOptions {
        out: dir.path().join("annealed"),
        steps: 100,
        lr_decay: 0.5,
        ..o.clone()
    };
    let (_, annealed, _, _) = train_product(
        &spec,
        App::Dpi,
        (&lights, &[&transports[..]]),
        (&lights[..8], &[&transports[..8]]),
        &od,
        |_| {},
    )
    .unwrap();
    let losses = |s: &[nbf_train::run::LogPoint]| s.iter().map(|p| p.loss).collect::<Vec<_>>();
    assert_eq!(losses(&annealed[..51]), losses(&log[..51]));
    assert_ne!(losses(&annealed[51..100]), losses(&log[51..100]));
}

#[test]
fn tpi_loss_falls() {
    use nbf::kernels::transport::MapKind;
    use nbf_train::data::pixel_maps;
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
    let o = options(400, 8, 6, 200, dir.path().to_path_buf());
    let pp = [&px[0][..], &px[1][..]];
    let vp = [&px[0][..8], &px[1][..8]];
    let (_, log, _, _) = train_product(
        &small_spec(n, 8),
        App::Tpi,
        (&lights, &pp),
        (&lights[..8], &vp),
        &o,
        |_| {},
    )
    .unwrap();
    let (first, last) = first_and_last_losses(&log);
    println!("TPI 400 steps: loss {first:.4} -> {last:.4}");
    // Stated factor: the TPI loss falls at least 3x in 400 steps (measured: 6.6x).
    assert!(last * 3.0 < first, "loss {first} -> {last}");
}

#[test]
fn rotation_loss_falls() {
    use nbf::nn::ConvWeights;
    use nbf_train::trainer::train_rotation;
    let n = 32;
    let mut rng = Rng::new(13);
    let lights = procedural_lights(&mut rng, 24, n);
    let spec = small_spec(n, 8);
    // A fixed (random) encoder: the rotation net learns in its latent space.
    let enc = ConvWeights::random(&spec.encoder, 3);
    let dir = tempfile::tempdir().unwrap();
    let o = options(300, 8, 7, 100, dir.path().to_path_buf());
    let (_, log, _) = train_rotation(&spec, &enc, &lights, &lights[..8], &o, |_| {}).unwrap();
    let (first, last) = first_and_last_losses(&log);
    println!(
        "rotation 300 steps: L1 {first:.4} -> {last:.4}, validation {:.4} -> {:.4}",
        log[99].val_dpi, log[299].val_dpi
    );
    // Stated factor: the latent L1 falls at least 3x in 300 steps (measured: 4.3x).
    assert!(last * 3.0 < first, "loss {first} -> {last}");
}

/// The second stage's tables: every (light, pixel) target equals the
/// quadrature of the maps (DPI and TPI), and every mixture light's targets
/// (made by linearity, without quadrature) equal the quadrature of the mixed
/// map, its latent the encoder's output on it.
#[test]
fn latent_tables_match_the_quadrature() {
    use nbf::nn::ConvWeights;
    use nbf::sphere::octahedral::{dpi, tpi};
    use nbf_train::TrainConvNet;
    use nbf_train::latent::{LatentData, encode_all};
    let n = 32;
    let mut rng = Rng::new(21);
    let lights = procedural_lights(&mut rng, 7, n);
    // Any non-negative maps serve as per-pixel maps for the arithmetic.
    let px = procedural_lights(&mut rng, 5, n);
    let px2 = procedural_lights(&mut rng, 5, n);
    let spec = small_spec(n, 8);
    let dev = candle_core::Device::Cpu;
    let enc =
        TrainConvNet::from_weights(&spec.encoder, &ConvWeights::random(&spec.encoder, 4), &dev)
            .unwrap();
    // fp32 sums of 32² positive terms against fp64: 1e-4 relative is ~100x
    // the accumulated rounding and far below any error the loss could see.
    let close = |a: f32, b: f64| ((a as f64) - b).abs() <= 1e-4 * b.abs() + 1e-7;
    // Light rows with the features of SH bands 1-2 (24 numbers) after the latent.
    let d = LatentData::new(&enc, &lights, &[&px[..]], 4, 9, LightNorm::Mean, 2, &dev).unwrap();
    assert_eq!((d.n_lights, d.n_pixels, d.mixes.len()), (11, 5, 4));
    let features = nbf::nn::light_features::LightFeatures::with_degree(2, n);
    assert_eq!(d.lights.dim(1).unwrap(), spec.latent + features.width());
    let t: Vec<Vec<f32>> = d.targets.to_vec2().unwrap();
    for l in 0..7 {
        for p in 0..5 {
            let y = dpi(&lights[l], &px[p]);
            for c in 0..3 {
                assert!(
                    close(t[l * 5 + p][c], y[c]),
                    "DPI ({l},{p}) {c}: {} vs {}",
                    t[l * 5 + p][c],
                    y[c]
                );
            }
        }
    }
    let mixed: Vec<_> = d.mixes.iter().map(|m| m.map(&lights)).collect();
    let z_mix: Vec<Vec<f32>> = encode_all(&enc, &mixed, &dev).unwrap().to_vec2().unwrap();
    let z_all: Vec<Vec<f32>> = d.lights.to_vec2().unwrap();
    let f_mix = features.of(&mixed);
    let f_plain = features.of(&lights);
    for (l, f) in f_plain.iter().enumerate() {
        assert_eq!(&z_all[l][spec.latent..], &f[..], "light {l} features");
    }
    for (k, m) in mixed.iter().enumerate() {
        for (a, b) in z_mix[k].iter().zip(&z_all[7 + k]) {
            assert!(
                (a - b).abs() <= 1e-5 * (1.0 + a.abs()),
                "mixture {k} latent"
            );
        }
        // The features of the mixed map itself (a projection of the same
        // fp32 values: equal up to summation order).
        for (a, b) in f_mix[k].iter().zip(&z_all[7 + k][spec.latent..]) {
            assert!(
                (a - b).abs() <= 1e-5 * (1.0 + a.abs()),
                "mixture {k} features"
            );
        }
        for p in 0..5 {
            let y = dpi(m, &px[p]);
            let row = &t[(7 + k) * 5 + p];
            for c in 0..3 {
                assert!(
                    close(row[c], y[c]),
                    "mixture {k} pixel {p} {c}: {} vs {}",
                    row[c],
                    y[c]
                );
            }
        }
    }
    let d = LatentData::new(
        &enc,
        &lights,
        &[&px[..], &px2[..]],
        0,
        9,
        LightNorm::Mean,
        0,
        &dev,
    )
    .unwrap();
    let t: Vec<Vec<f32>> = d.targets.to_vec2().unwrap();
    for l in 0..7 {
        for p in 0..5 {
            let y = tpi(&lights[l], &px[p], &px2[p]);
            for c in 0..3 {
                assert!(
                    close(t[l * 5 + p][c], y[c]),
                    "TPI ({l},{p}) {c}: {} vs {}",
                    t[l * 5 + p][c],
                    y[c]
                );
            }
        }
    }
}

#[test]
fn latent_head_loss_falls() {
    use nbf::nn::{ConvWeights, MlpWeights};
    use nbf_train::TrainConvNet;
    use nbf_train::latent::{LatentData, train_head};
    let (lights, transports, spec) = seeded_scene(22, 24, 24);
    let dev = candle_core::Device::Cpu;
    let enc =
        TrainConvNet::from_weights(&spec.encoder, &ConvWeights::random(&spec.encoder, 4), &dev)
            .unwrap();
    let mut data = LatentData::new(
        &enc,
        &lights,
        &[&transports[..]],
        16,
        3,
        LightNorm::Mean,
        2,
        &dev,
    )
    .unwrap();
    let mut val = LatentData::new(
        &enc,
        &lights[..8],
        &[&transports[..8]],
        0,
        3,
        LightNorm::Mean,
        2,
        &dev,
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let o = options(300, 64, 8, 100, dir.path().to_path_buf());
    // A head reading light features (bands 1-2) beside the latent.
    let hs = spec.dpi.with_light_sh(2);
    let (net, log, _) = train_head(
        "dpi",
        &hs,
        &MlpWeights::random(&hs, 8),
        &mut data,
        &mut val,
        &o,
        nbf_train::model::HeadLoss::Relative,
        0.5,
        None,
        |_| {},
    )
    .unwrap();
    // The channel gains: the ratio of sums per channel over every pair (the
    // sample asked for exceeds the 40 x 24 pairs), which output c's row
    // carries: scaling the outputs by (1/2, 1, 2) scales the ratios so, and
    // dividing by the ratios brings each to 1 (f32 weights: 1e-5).
    let ratio = |w: &MlpWeights| {
        let net = nbf_train::TrainMlp::from_weights(&hs, w, &dev).unwrap();
        data.channel_ratio(&net, 1 << 20, 1).unwrap()
    };
    let w = net.export().unwrap();
    let r0 = ratio(&w);
    let mut scaled = w.clone();
    scaled.divide_outputs(&[2.0, 1.0, 0.5]);
    let r1 = ratio(&scaled);
    for (c, k) in [0.5, 1.0, 2.0].iter().enumerate() {
        assert!((r1[c] / r0[c] - k).abs() < 1e-4, "{r0:?} {r1:?}");
    }
    scaled.divide_outputs(&r1);
    let r2 = ratio(&scaled);
    println!("channel ratios {r0:?}, scaled {r1:?}, gained {r2:?}");
    assert!(r2.iter().all(|r| (r - 1.0).abs() < 1e-5), "{r2:?}");
    let (first, last) = first_and_last_losses(&log);
    println!(
        "latent DPI head 300 steps: loss {first:.4} -> {last:.4}, validation {:.4} -> {:.4}",
        log[99].val_dpi, log[299].val_dpi
    );
    // Stated factor: the loss falls at least 3x in 300 steps (measured: 7.2x).
    assert!(last * 3.0 < first, "loss {first} -> {last}");
}

/// The two head losses on values worked by hand: per channel,
/// |x − y| / (|y| + 0.01); shared, |x − y| / (mean_c |y| + 0.01).
#[test]
fn head_losses_are_what_they_say() {
    use candle_core::{Device, Tensor};
    use nbf_train::model::HeadLoss;
    let x = Tensor::new(&[[1.0f32, 2.0, 3.0], [0.0, 0.0, 0.0]], &Device::Cpu).unwrap();
    let y = Tensor::new(&[[1.0f32, 1.0, 4.0], [0.99, 0.0, 0.0]], &Device::Cpu).unwrap();
    let v = |l: HeadLoss| l.of(&x, &y).unwrap().to_scalar::<f32>().unwrap() as f64;
    // Row 1: 0, 1/1.01, 1/4.01; row 2: 0.99/1.0, 0, 0.
    let rel = (1.0 / 1.01 + 1.0 / 4.01 + 0.99) / 6.0;
    // Row 1: mean |y| = 2, so (0 + 1 + 1)/2.01; row 2: mean 0.33, 0.99/0.34.
    let shared = (2.0 / 2.01 + 0.99 / 0.34) / 6.0;
    assert!(
        (v(HeadLoss::Relative) - rel).abs() < 1e-6,
        "{}",
        v(HeadLoss::Relative)
    );
    assert!(
        (v(HeadLoss::Shared) - shared).abs() < 1e-6,
        "{}",
        v(HeadLoss::Shared)
    );
    assert_eq!(HeadLoss::parse("shared"), Some(HeadLoss::Shared));
    assert_eq!(HeadLoss::parse("l2"), None);
}

/// The second stage's tables through the cache: shard by shard, the first
/// build computes and writes every matrix, a second reads every one back,
/// and both equal the uncached build to the bit (DPI and TPI, with
/// mixtures). A shard list that does not add up to the maps is refused, and
/// a changed shard (another hash) is computed again while the others are read.
#[test]
fn latent_tables_through_the_cache_equal_the_uncached_ones() {
    use nbf::nn::ConvWeights;
    use nbf_train::TrainConvNet;
    use nbf_train::cache::MatrixCache;
    use nbf_train::data::Shard;
    use nbf_train::latent::{CacheKeys, LatentData};
    let n = 32;
    let mut rng = Rng::new(22);
    let lights = procedural_lights(&mut rng, 7, n);
    let vis = procedural_lights(&mut rng, 5, n);
    let brdf = procedural_lights(&mut rng, 5, n);
    let spec = small_spec(n, 8);
    let dev = candle_core::Device::Cpu;
    let enc =
        TrainConvNet::from_weights(&spec.encoder, &ConvWeights::random(&spec.encoder, 4), &dev)
            .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let cache = MatrixCache::new(dir.path());
    let shard = |len, hash| Shard { len, hash };
    let light_shards = [shard(3, 11), shard(4, 12)];
    let per_pixel = [
        ("visibility", vec![shard(2, 21), shard(3, 22)]),
        ("brdf", vec![shard(5, 31)]),
    ];
    let maps: [&[_]; 2] = [&vis, &brdf];
    let keys = CacheKeys {
        cache: &cache,
        encoder: 5,
        lights: &light_shards,
        per_pixel: &per_pixel,
    };
    let rows = |d: &LatentData| -> (Vec<f32>, Vec<Vec<f32>>, Vec<f32>) {
        (
            d.lights.flatten_all().unwrap().to_vec1().unwrap(),
            d.pixels
                .iter()
                .map(|p| p.flatten_all().unwrap().to_vec1().unwrap())
                .collect(),
            d.targets.flatten_all().unwrap().to_vec1().unwrap(),
        )
    };
    let norm = LightNorm::PerChannel;
    let plain = LatentData::new(&enc, &lights, &maps, 6, 9, norm, 2, &dev).unwrap();
    let first = LatentData::cached(&enc, &lights, &maps, 6, 9, norm, 2, &dev, Some(&keys)).unwrap();
    // Light rows 2 shards, pixel latents 3 shards, targets 2, mixtures 1.
    assert_eq!(cache.counts(), (0, 8));
    let second =
        LatentData::cached(&enc, &lights, &maps, 6, 9, norm, 2, &dev, Some(&keys)).unwrap();
    assert_eq!(cache.counts(), (8, 8));
    assert!(rows(&plain) == rows(&first), "first cached build differs");
    assert!(rows(&plain) == rows(&second), "read-back build differs");
    assert_eq!(plain.n_lights, second.n_lights);
    // One light shard's bytes changed: its rows, its targets and the
    // mixtures (drawn over every light) are computed again.
    let changed = [shard(3, 11), shard(4, 13)];
    let keys2 = CacheKeys {
        lights: &changed,
        ..keys
    };
    LatentData::cached(&enc, &lights, &maps, 6, 9, norm, 2, &dev, Some(&keys2)).unwrap();
    assert_eq!(cache.counts(), (8 + 5, 8 + 3));
    let short = [shard(3, 11), shard(3, 12)];
    let bad = CacheKeys {
        lights: &short,
        ..keys2
    };
    assert!(LatentData::cached(&enc, &lights, &maps, 6, 9, norm, 2, &dev, Some(&bad)).is_err());
}

/// A head trained with the pixels' encoder tail beside it: the tail's
/// latents start as the encoder's, the loss falls, the tail moves, the
/// validation pixels end with the latents of the encoder the stage writes,
/// and a run resumed from its checkpoint ends on the same bits.
#[test]
fn a_head_with_the_pixels_encoder_tail_trains_both_and_resumes_exactly() {
    use nbf::nn::{ConvWeights, MlpWeights};
    use nbf_train::TrainConvNet;
    use nbf_train::latent::{LatentData, PixelTail, encode_all, train_head};
    use nbf_train::tail::EncoderTail;
    let (lights, transports, spec) = seeded_scene(31, 16, 20);
    let dev = candle_core::Device::Cpu;
    let enc_w = ConvWeights::random(&spec.encoder, 6);
    let enc = TrainConvNet::from_weights(&spec.encoder, &enc_w, &dev).unwrap();
    let hs = spec.dpi.clone();
    let (train_t, val_t) = (&transports[..16], &transports[16..]);
    // Per run: the data, its tails on the same maps, and `steps` steps.
    let run = |out: &std::path::Path, steps: usize| {
        let mut data =
            LatentData::new(&enc, &lights, &[train_t], 8, 3, LightNorm::Mean, 0, &dev).unwrap();
        let mut val =
            LatentData::new(&enc, &lights[..4], &[val_t], 0, 3, LightNorm::Mean, 0, &dev).unwrap();
        let tail = |maps: &[nbf::sphere::octahedral::SphericalMap]| {
            let mut t = EncoderTail::new(&spec.encoder, &enc_w, maps.len(), 1, 1e-3).unwrap();
            t.push_maps(0, maps).unwrap();
            t
        };
        let (mut tt, mut tv) = (tail(train_t), tail(val_t));
        let before = data.pixels[0]
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let z0 = tt.all_latents().unwrap();
        data.set_pixel_latents(&z0).unwrap();
        let o = options(steps, 64, 5, 100, out);
        let (net, log, _) = train_head(
            "dpi",
            &hs,
            &MlpWeights::random(&hs, 8),
            &mut data,
            &mut val,
            &o,
            nbf_train::model::HeadLoss::Relative,
            0.0,
            Some(PixelTail {
                train: &mut tt,
                val: &mut tv,
                lr_scale: 0.5,
            }),
            |_| {},
        )
        .unwrap();
        (net.export().unwrap(), tt.weights(), log, before, z0, val)
    };
    let dir = tempfile::tempdir().unwrap();
    let (head, pixels, log, before, z0, val) = run(&dir.path().join("whole"), 300);
    // The tail's latents before any step are the encoder's (the front and
    // the last layer split, the column layout of set_pixel_latents): the
    // same products summed in another order, 1e-5 of latents of order 1.
    let worst = before
        .iter()
        .zip(&z0)
        .map(|(a, b)| (a - b).abs())
        .fold(0f32, f32::max);
    assert!(worst < 1e-5, "tail latents off the encoder's by {worst}");
    let (first, last) = first_and_last_losses(&log);
    println!("DPI head with the encoder tail, 300 steps: loss {first:.4} -> {last:.4}");
    // Stated factor: the loss falls at least 2x in 300 steps.
    assert!(last * 2.0 < first, "loss {first} -> {last}");
    // Only the last layer trained, and it moved.
    let k = enc_w.layers.len();
    assert_eq!(pixels.layers[..k - 1], enc_w.layers[..k - 1]);
    assert_ne!(pixels.layers[k - 1], enc_w.layers[k - 1]);
    // The validation pixels' latents are those of the encoder written out
    // (through the candle graph: 1e-5, as above).
    let own = TrainConvNet::from_weights(&spec.encoder, &pixels, &dev).unwrap();
    let want = encode_all(&own, val_t, &dev).unwrap();
    let got = val.pixels[0].clone();
    let diff = (got - want).unwrap().abs().unwrap().max_all().unwrap();
    let diff = diff.to_scalar::<f32>().unwrap();
    assert!(
        diff < 1e-5,
        "validation latents off the written encoder's by {diff}"
    );
    // Resumed at step 200 (the checkpoint of a run stopped there): the same
    // head and tail to the bit.
    let part = dir.path().join("part");
    run(&part, 200);
    let (head2, pixels2, ..) = run(&part, 300);
    assert_eq!(head2.layers, head.layers, "resumed head diverged");
    assert_eq!(pixels2.layers, pixels.layers, "resumed tail diverged");
    // A head checkpoint without its tail's is refused, not paired with a
    // fresh tail.
    std::fs::remove_file(part.join("dpi-encoder-tail.safetensors")).unwrap();
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| run(&part, 400)));
    assert!(r.is_err(), "a head checkpoint without its tail was resumed");
}
