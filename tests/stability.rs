//! Numerical stress: inputs from 1e-6 up to 1e5 (a sun) through the dense
//! layer and the fused MLP in every precision. fp32 accumulation stays within
//! its tolerance; fp16 storage and fp16 arithmetic saturate what fp16 cannot
//! hold, count it, and never write Inf or NaN.
mod common;

use common::Rng;
use nbf::kernels::dense::{self, Activation, Dense, DenseShape};
use nbf::kernels::mlp::{FusedMlp, Items};
use nbf::kernels::reference;
use nbf::kernels::{Precision, Rows};
use nbf::nn::{MlpSpec, MlpWeights};

/// Magnitudes log-uniform in [1e-6, 1e5], random signs.
fn high_dynamic_range(rng: &mut Rng, n: usize) -> Vec<f32> {
    (0..n)
        .map(|_| {
            let e = -6.0 + 11.0 * (rng.sym() * 0.5 + 0.5);
            10f32.powf(e) * rng.sym().signum()
        })
        .collect()
}

fn spec() -> MlpSpec {
    MlpSpec {
        name: "stress",
        inputs: vec![16, 40],
        light_sh: 0,
        hidden: vec![64, 64],
        output: 7,
        hidden_act: Activation::LeakyRelu(0.01),
        output_act: Activation::None,
    }
}

#[test]
fn fp32_accumulation_within_tolerance_across_dynamic_range() {
    let ctx = common::ctx_quick_compile();
    let spec = spec();
    let n = 333;
    let mut rng = Rng::new(1);
    let x = high_dynamic_range(&mut rng, n * 56);
    let w = MlpWeights::random(&spec, 2);
    let want = reference::mlp(&spec, &w, &x, n, |v| v);
    let scale = reference::mlp_abs_scale(&spec, &w, &x, n);
    let net = FusedMlp::new(&ctx, &spec, &w, Precision::F32, false).unwrap();
    let xr = Rows::upload(&ctx, "x", &x, n, 56, Precision::F32).unwrap();
    let yr = Rows::new(&ctx, "y", n, 7, Precision::F32).unwrap();
    ctx.run(|r| net.record(r, &xr, &yr, Items::All)).unwrap();
    let got = yr.read(&ctx).unwrap();
    // Same bound as tests/mlp.rs: Σ_l (K_l + 3)·2^-24 · S.
    let ks: f32 = spec.layers().iter().map(|l| l.k as f32 + 3.0).sum();
    for i in 0..n * 7 {
        let tol = ks * 2f32.powi(-24) * scale[i];
        assert!(
            (got[i] - want[i]).abs() <= tol,
            "out {i}: {} vs {} (tol {tol:e})",
            got[i],
            want[i]
        );
    }
    assert_eq!(net.take_saturated(&ctx).unwrap(), 0);
    common::assert_clean(&ctx);
}

#[test]
fn fp16_variants_saturate_and_report_instead_of_inf() {
    let ctx = common::ctx_quick_compile();
    let spec = spec();
    let n = 333;
    let mut rng = Rng::new(3);
    let x = high_dynamic_range(&mut rng, n * 56);
    let w = MlpWeights::random(&spec, 4);
    for p in [Precision::F16Storage, Precision::F16Arith] {
        let net = FusedMlp::new(&ctx, &spec, &w.rounded(|v| p.round(v)), p, false).unwrap();
        let xr = Rows::new(&ctx, "x", n, 56, p).unwrap();
        let clamped_inputs = xr.write(&ctx, &x).unwrap();
        assert!(
            clamped_inputs > 0,
            "inputs above 65504 exist and are clamped on upload"
        );
        let yr = Rows::new(&ctx, "y", n, 7, p).unwrap();
        ctx.run(|r| net.record(r, &xr, &yr, Items::All)).unwrap();
        let got = yr.read(&ctx).unwrap();
        assert!(
            got.iter().all(|v| v.is_finite()),
            "{p:?}: Inf or NaN in the output"
        );
        let saturated = net.take_saturated(&ctx).unwrap();
        assert!(saturated > 0, "{p:?}: sums beyond 65504 must be reported");
        assert_eq!(
            net.take_saturated(&ctx).unwrap(),
            0,
            "take() resets the counter"
        );
        if p == Precision::F16Storage {
            // fp32 accumulation: the result equals the reference that clamps
            // like the kernel (inputs and hidden activations at ±65504).
            let xc: Vec<f32> = x.iter().map(|&v| p.round(v)).collect();
            let wr = w.rounded(|v| p.round(v));
            let want = reference::mlp(&spec, &wr, &xc, n, |v| p.round(v));
            let scale = reference::mlp_abs_scale(&spec, &wr, &xc, n);
            let ks: f32 = spec.layers().iter().map(|l| l.k as f32 + 3.0).sum();
            for i in 0..n * 7 {
                let wc = p.round(want[i]);
                let tol = ks * 2f32.powi(-24) * scale[i]
                    + 2.0 * 2f32.powi(-10) * scale[i]
                    + wc.abs() * 2f32.powi(-11);
                assert!(
                    (got[i] - wc).abs() <= tol,
                    "out {i}: {} vs {wc} (tol {tol:e})",
                    got[i]
                );
            }
        }
    }
    common::assert_clean(&ctx);
}

#[test]
fn dense_saturates_in_fp16_arithmetic() {
    let ctx = common::ctx_quick_compile();
    let (n, k, m) = (100, 64, 24);
    let shape = DenseShape {
        k,
        m,
        act: Activation::None,
    };
    let mut rng = Rng::new(5);
    // All inputs 60000 with weights of one sign: sums near 64 * 60000 * 0.3.
    let w: Vec<f32> = (0..m * k).map(|_| 0.3 + 0.1 * rng.sym()).collect();
    let b = vec![0.0; m];
    let x = vec![60000.0f32; n * k];
    for p in Precision::ALL {
        let layer = Dense::new(&ctx, shape, &w, &b, p).unwrap();
        let xr = Rows::upload(&ctx, "x", &x, n, k, p).unwrap();
        let yr = Rows::new(&ctx, "y", n, m, p).unwrap();
        layer.run(&ctx, &xr, &yr).unwrap();
        let got = yr.read(&ctx).unwrap();
        assert!(got.iter().all(|v| v.is_finite()), "{p:?}: Inf/NaN written");
        let sat = layer.take_saturated(&ctx).unwrap();
        if p == Precision::F32 {
            let want = dense::reference(&x, n, shape, &w, &b);
            for (g, r) in got.iter().zip(&want) {
                assert!((g - r).abs() <= 1e-5 * r.abs(), "{g} vs {r}");
            }
            assert_eq!(sat, 0);
        } else {
            // Every output (~1.2e6) is beyond fp16: all saturated to 65504.
            assert_eq!(sat as usize, n * m, "{p:?}");
            assert!(got.iter().all(|&v| v == 65504.0), "{p:?}");
        }
    }
    common::assert_clean(&ctx);
}

#[test]
fn non_finite_inputs_are_refused() {
    let ctx = common::ctx_quick_compile();
    for p in Precision::ALL {
        let mut x = vec![1.0f32; 3 * 5];
        x[7] = f32::NAN;
        let e = Rows::upload(&ctx, "latents", &x, 3, 5, p)
            .err()
            .expect("NaN refused");
        let msg = e.to_string();
        assert!(
            msg.contains("latents") && msg.contains("row 1 column 2"),
            "{msg}"
        );
        x[7] = f32::INFINITY;
        assert!(Rows::upload(&ctx, "latents", &x, 3, 5, p).is_err());
    }
    common::assert_clean(&ctx);
}
