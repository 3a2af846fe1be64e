//! The streaming precompute: latents equal the CPU chain (reference maps
//! through the reference encoder), do not depend on the batch size, and the
//! cache is reused, invalidated by a changed key, and never half-read.
mod common;

use nbf::kernels::Precision;
use nbf::kernels::encoder::Encoder;
use nbf::kernels::reference;
use nbf::kernels::transport::reference_map;
use nbf::nn::{ConvWeights, NetSpec};
use nbf::precompute::{
    App, PrecomputeOptions, cache_key, cache_path, precompute, precompute_cached, read_cache,
};
use nbf::scene::Scene;
use nbf::scene::bvh::SceneBvh;

fn opts(target: App, batch: usize) -> PrecomputeOptions {
    PrecomputeOptions {
        width: 9,
        height: 7,
        target,
        batch,
    }
}

#[test]
fn latents_match_the_cpu_chain_for_any_batch_size() {
    let ctx = common::ctx();
    let scene = Scene::open("builtin:sphere").unwrap();
    let spec = NetSpec::default();
    let p = Precision::F32;
    let weights = ConvWeights::random(&spec.encoder, 3);
    let enc = Encoder::new(&ctx, &spec.encoder, &weights, p).unwrap();
    for target in [App::Dpi, App::Tpi] {
        let (a, sa) = precompute(&ctx, &scene, &enc, &opts(target, 64), |_, _, _| {}).unwrap();
        let (b, sb) = precompute(&ctx, &scene, &enc, &opts(target, 5), |_, _, _| {}).unwrap();
        assert!(a.index.len() > 10, "{} valid pixels", a.index.len());
        assert_eq!((sa.batches, sb.batches), (1, a.index.len().div_ceil(5)));
        // The same work in other batches gives the same latents (fp32: exactly
        // the same arithmetic per map).
        assert_eq!(a, b, "{target:?}: latents depend on the batch size");
        assert_eq!(a.data.len(), a.index.len() * a.maps_per_pixel() * 192);
        // Against the CPU chain for a few pixels: maps by CPU traversal, the
        // reference encoder. Tolerance as tests/conv.rs for fp32 (1e-4 of the
        // latents' RMS) plus the fp16 store of the latents (2^-11 relative).
        let bvh = SceneBvh::build(&scene.mesh);
        let g = nbf::precompute::gbuffer::GBuffer::trace(
            &ctx,
            &nbf::kernels::bvh::BvhTracer::from_bvh(&ctx, &bvh).unwrap(),
            &bvh,
            &scene,
            9,
            7,
        )
        .unwrap();
        for i in [0, a.index.len() / 2, a.index.len() - 1] {
            for (k, &kind) in target.kinds().iter().enumerate() {
                let m = reference_map(&bvh, &g.pixels[i], kind, spec.encoder.map_size);
                let flat: Vec<f32> = m.rgb.iter().flatten().copied().collect();
                let want = reference::encoder(&spec.encoder, &weights, &flat, |v| v);
                let got = a.get(i, k);
                let rms = (want.iter().map(|v| v * v).sum::<f32>() / want.len() as f32).sqrt();
                for (j, (g, w)) in got.iter().zip(&want).enumerate() {
                    let g = g.to_f32();
                    assert!(
                        (g - w).abs() <= 1e-4 * rms + 2f32.powi(-11) * w.abs(),
                        "{target:?} pixel {i} latent {k} value {j}: {g} vs {w}"
                    );
                }
            }
        }
    }
    common::assert_clean(&ctx);
}

#[test]
fn cache_is_reused_invalidated_and_never_half_read() {
    let ctx = common::ctx();
    let dir = tempfile::tempdir().unwrap();
    let scene = Scene::open("builtin:box").unwrap();
    let spec = NetSpec::default();
    let weights = ConvWeights::random(&spec.encoder, 4);
    let enc = Encoder::new(&ctx, &spec.encoder, &weights, Precision::F16Storage).unwrap();
    let o = opts(App::Dpi, 16);
    let (first, s1, path) = precompute_cached(
        &ctx,
        &scene,
        &enc,
        &weights,
        &o,
        Some(dir.path()),
        |_, _, _| {},
    )
    .unwrap();
    let path = path.unwrap();
    assert!(!s1.from_cache && path.exists());
    let (again, s2, _) = precompute_cached(
        &ctx,
        &scene,
        &enc,
        &weights,
        &o,
        Some(dir.path()),
        |_, _, _| {},
    )
    .unwrap();
    assert!(s2.from_cache, "the same arguments reuse the cache");
    assert_eq!(first, again);
    // Another key (resolution, weights) is another file.
    let key = cache_key(&scene, &o, &enc, &weights);
    let o2 = PrecomputeOptions {
        width: 8,
        ..o.clone()
    };
    assert_ne!(cache_key(&scene, &o2, &enc, &weights), key);
    let w2 = ConvWeights::random(&spec.encoder, 5);
    assert_ne!(cache_key(&scene, &o, &enc, &w2), key);
    // A truncated file is detected (not half-read), recomputed and rewritten.
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    let e = read_cache(&path, key).unwrap_err().to_string();
    assert!(e.contains("truncated"), "{e}");
    let (re, s3, _) = precompute_cached(
        &ctx,
        &scene,
        &enc,
        &weights,
        &o,
        Some(dir.path()),
        |_, _, _| {},
    )
    .unwrap();
    assert!(!s3.from_cache);
    // The library says why (the CLI warns with it); a first run has nothing.
    let why = s3.cache_rejected.as_deref().unwrap_or_default();
    assert!(why.contains("truncated"), "{why:?}");
    assert!(s1.cache_rejected.is_none() && s2.cache_rejected.is_none());
    assert_eq!(re, first);
    assert_eq!(std::fs::read(&path).unwrap(), bytes, "rewritten whole");
    // One flipped byte fails the checksum.
    let mut bad = bytes.clone();
    let mid = bad.len() / 2;
    bad[mid] ^= 0x40;
    std::fs::write(&path, &bad).unwrap();
    assert!(
        read_cache(&path, key)
            .unwrap_err()
            .to_string()
            .contains("checksum")
    );
    // A file of another key under this name is not taken for this key.
    std::fs::write(&path, &bytes).unwrap();
    assert!(read_cache(&path, key ^ 1).is_err());
    assert!(
        read_cache(&cache_path(dir.path(), key ^ 1), key ^ 1)
            .unwrap()
            .is_none()
    );
    common::assert_clean(&ctx);
}
