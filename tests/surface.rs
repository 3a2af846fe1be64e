//! The surface precompute: latents at surface points equal the CPU chain,
//! the cache key holds no camera but every input of the latents, and the
//! cache is read exactly, resumed from a partial run, and refused when it
//! does not match.
mod common;

use nbf::kernels::Precision;
use nbf::kernels::encoder::Encoder;
use nbf::kernels::reference;
use nbf::kernels::transport::{MapKind, reference_map};
use nbf::nn::{ConvWeights, NetSpec};
use nbf::precompute::surface::{
    SurfacePrecompute, partial_path, precompute_surface, precompute_surface_cached,
    surface_cache_key,
};
use nbf::scene::Scene;
use nbf::scene::surface::SurfacePoints;

/// The built-in box on its ground, edges of at most `max_edge`.
fn box_points(scene: &Scene, max_edge: f32) -> SurfacePoints {
    SurfacePoints::tessellate(scene, Some(max_edge)).unwrap()
}

#[test]
fn surface_latents_match_the_cpu_chain() {
    let ctx = common::ctx();
    let scene = Scene::open("builtin:box").unwrap();
    let surface = box_points(&scene, 1.0);
    let spec = NetSpec::default();
    let weights = ConvWeights::random(&spec.encoder, 3);
    let enc = Encoder::new(&ctx, &spec.encoder, &weights, Precision::F32).unwrap();
    let ok = |_: usize, _: usize, _: u64, _: &[half::f16]| Ok(());
    let (a, stats) = precompute_surface(&ctx, &scene, &surface, &enc, 32, Vec::new(), ok).unwrap();
    assert_eq!(a.index.len(), surface.len());
    assert_eq!(stats.batches, surface.len().div_ceil(32));
    assert!(stats.rays > 0);
    let bvh = scene.bvh();
    let records = nbf::precompute::surface::point_records(&surface, &bvh);
    // Points on the ground beside the box, on its faces and on its top.
    for i in [0, surface.len() / 3, surface.len() / 2, surface.len() - 1] {
        let m = reference_map(&bvh, &records[i], MapKind::Transport, spec.encoder.map_size);
        let flat: Vec<f32> = m.rgb.iter().flatten().copied().collect();
        let want = reference::encoder(&spec.encoder, &weights, &flat, |v| v);
        let rms = (want.iter().map(|v| v * v).sum::<f32>() / want.len() as f32).sqrt();
        // As tests/precompute.rs: fp32 arithmetic (1e-4 of the latents' RMS)
        // and the fp16 store of the latents (2^-11 relative).
        for (j, (g, w)) in a.get(i, 0).iter().zip(&want).enumerate() {
            let g = g.to_f32();
            assert!(
                (g - w).abs() <= 1e-4 * rms + 2f32.powi(-11) * w.abs(),
                "point {i} value {j}: {g} vs {w}"
            );
        }
    }
    common::assert_clean(&ctx);
}

#[test]
fn the_cache_key_holds_no_camera_but_geometry_tessellation_and_weights() {
    let ctx = common::ctx();
    let scene = Scene::open("builtin:box").unwrap();
    let surface = box_points(&scene, 2.0);
    let spec = NetSpec::default();
    let weights = ConvWeights::random(&spec.encoder, 3);
    let enc = Encoder::new(&ctx, &spec.encoder, &weights, Precision::F16Storage).unwrap();
    let key = surface_cache_key(&scene, &surface, &enc, &weights);
    let mut moved = scene.clone();
    moved.camera = moved.camera.with_spec("eye=9:-4:3,fov=20").unwrap();
    assert_eq!(surface_cache_key(&moved, &surface, &enc, &weights), key);
    let finer = SurfacePoints::tessellate(&scene, Some(1.0)).unwrap();
    assert_ne!(surface_cache_key(&scene, &finer, &enc, &weights), key);
    let mut bent = scene.clone();
    bent.mesh.positions[0].z += 0.01;
    let bent_surface = box_points(&bent, 2.0);
    assert_ne!(surface_cache_key(&bent, &bent_surface, &enc, &weights), key);
    let w2 = ConvWeights::random(&spec.encoder, 4);
    assert_ne!(surface_cache_key(&scene, &surface, &enc, &w2), key);
    common::assert_clean(&ctx);
}

#[test]
fn the_cache_is_exact_resumable_and_refuses_what_does_not_match() {
    let ctx = common::ctx();
    let dir = tempfile::tempdir().unwrap();
    let scene = Scene::open("builtin:box").unwrap();
    let surface = box_points(&scene, 2.0);
    let spec = NetSpec::default();
    let weights = ConvWeights::random(&spec.encoder, 5);
    let enc = Encoder::new(&ctx, &spec.encoder, &weights, Precision::F16Storage).unwrap();
    let opts = SurfacePrecompute {
        batch: 16,
        checkpoint_every: std::time::Duration::ZERO,
    };
    // A run into `dir` with `w`, stopped once `stop_after` points are done.
    let run_in = |dir: &std::path::Path, w: &ConvWeights, stop_after: usize| {
        precompute_surface_cached(
            &ctx,
            &scene,
            &surface,
            &enc,
            w,
            &opts,
            Some(dir),
            |done, _, _| {
                if done >= stop_after {
                    Err(nbf::Error::arg("test", "interrupted"))
                } else {
                    Ok(())
                }
            },
        )
    };
    let run = |stop_after: usize| run_in(dir.path(), &weights, stop_after);
    // Interrupted after two batches: an error, the points done kept.
    let e = run(32).unwrap_err();
    assert!(e.to_string().contains("interrupted"), "{e}");
    let key = surface_cache_key(&scene, &surface, &enc, &weights);
    assert!(partial_path(dir.path(), key).exists());
    // Resumed: the remaining batches only, the same latents as one run.
    let (resumed, stats, path) = run(usize::MAX).unwrap();
    assert_eq!(stats.batches, (surface.len() - 32).div_ceil(16));
    assert!(!partial_path(dir.path(), key).exists());
    let path = path.unwrap();
    let fresh = tempfile::tempdir().unwrap();
    let (whole, _, _) = run_in(fresh.path(), &weights, usize::MAX).unwrap();
    assert_eq!(resumed, whole, "a resumed run differs from one run");
    // Read back exactly.
    let (again, s2, _) = run(usize::MAX).unwrap();
    assert!(s2.from_cache);
    assert_eq!(again, whole);
    // A corrupt file is refused (and recomputed), saying why.
    let mut bytes = std::fs::read(&path).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x40;
    std::fs::write(&path, &bytes).unwrap();
    let (redone, s3, _) = run(usize::MAX).unwrap();
    let why = s3.cache_rejected.expect("the corrupt file is named");
    assert!(
        why.contains("checksum") && why.contains(&path.display().to_string()),
        "{why}"
    );
    assert_eq!(redone, whole);
    // Another key's file under this key's name: refused.
    let w2 = ConvWeights::random(&spec.encoder, 6);
    let other = tempfile::tempdir().unwrap();
    let (_, _, other_path) = run_in(other.path(), &w2, usize::MAX).unwrap();
    std::fs::copy(other_path.unwrap(), &path).unwrap();
    let (_, s4, _) = run(usize::MAX).unwrap();
    assert!(
        s4.cache_rejected.is_some_and(|w| w.contains("another key")),
        "a file of another key is used"
    );
    common::assert_clean(&ctx);
}
