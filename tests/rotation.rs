//! The rotation net runs only for lights that moved.
mod common;

use nbf::kernels::Precision;
use nbf::kernels::reference;
use nbf::kernels::rotation::LightRotator;
use nbf::nn::{MlpWeights, NetSpec};
use nbf::sphere::rotation::{axis_angle, to_r6};

#[test]
fn only_moved_lights_are_recomputed() {
    let ctx = common::ctx();
    let spec = NetSpec::default().rotation;
    let p = Precision::F16Storage;
    let weights = MlpWeights::random(&spec, 1).rounded(|v| p.round(v));
    let mut rng = common::Rng::new(2);
    let lights: Vec<Vec<f32>> = (0..5)
        .map(|_| rng.vec(192, 1.0).into_iter().map(|v| p.round(v)).collect())
        .collect();
    let mut rot = LightRotator::new(&ctx, &spec, &weights, p, &lights).unwrap();
    let mut r6: Vec<[f32; 6]> = (0..5)
        .map(|i| to_r6(&axis_angle([1.0, i as f32, 0.5], 0.3 * i as f32)))
        .collect();
    let check = |rot: &LightRotator, r6: &[[f32; 6]]| {
        let got = rot.latents().read(&ctx).unwrap();
        for (i, z) in lights.iter().enumerate() {
            let mut input = z.clone();
            input.extend(r6[i].iter().map(|&v| p.round(v)));
            let want = reference::mlp(&spec, &weights, &input, 1, |v| p.round(v));
            for (j, w) in want.iter().enumerate() {
                let g = got[i * 192 + j];
                assert!(
                    (g - w).abs() <= 5e-3 * w.abs().max(0.5),
                    "light {i} value {j}: {g} vs {w}"
                );
            }
        }
    };
    let mut moved = Vec::new();
    let prof = ctx.run(|rec| {
        moved = rot.record_update(&ctx, rec, &r6)?;
        Ok(())
    });
    prof.unwrap();
    assert_eq!(moved, vec![0, 1, 2, 3, 4]);
    check(&rot, &r6);
    // Nothing moved: nothing recorded.
    let prof = ctx
        .run(|rec| {
            moved = rot.record_update(&ctx, rec, &r6)?;
            Ok(())
        })
        .unwrap();
    assert!(moved.is_empty() && prof.dispatches.is_empty());
    // One light moved: one indexed dispatch, the others keep their latents.
    let before = rot.latents().read(&ctx).unwrap();
    r6[3] = to_r6(&axis_angle([0.0, 1.0, 0.0], 1.1));
    let prof = ctx
        .run(|rec| {
            moved = rot.record_update(&ctx, rec, &r6)?;
            Ok(())
        })
        .unwrap();
    assert_eq!(moved, vec![3]);
    assert_eq!(prof.dispatches.len(), 1);
    let after = rot.latents().read(&ctx).unwrap();
    for i in 0..5 {
        let same = before[i * 192..(i + 1) * 192] == after[i * 192..(i + 1) * 192];
        assert_eq!(same, i != 3, "light {i}");
    }
    check(&rot, &r6);
    common::assert_clean(&ctx);
}
