//! Dense layer kernel vs its scalar reference, on lavapipe with validation.
mod common;

use common::Rng;
use nbf::kernels::dense::{self, Activation, Dense, DenseShape, WeightBinding};
use nbf::kernels::{Precision, Rows};
use nbf::vk::{Context, ContextOptions, LimitsOverride};

/// Unit roundoff of the arithmetic type.
struct Case {
    n: usize,
    shape: DenseShape,
    seed: u64,
}

/// Runs one case and checks every output against the reference.
///
/// Tolerance (per output i of row r), with S = Σ_k |w_ik x_rk| + |b_i|:
/// - accumulation: a sum of K products plus the bias in arithmetic with unit
///   roundoff u has error at most γ_{K+2}·S ≈ (K+2)·u·S (Higham, Thm. 3.1;
///   one rounding per product, one per addition, in any order — so the
///   bound holds for the kernel's tiling), activations being 1-Lipschitz;
/// - fp16 storage of y adds half an ulp: |y|·2^-11, plus 2^-25 for subnormals.
///
/// For fp16 arithmetic the worst-case bound is loose ((K+2)·2^-11 ≈ 7 % of S
/// at K = 144), so the mean error is also held to 2·sqrt(K+2)·u·mean(S), the
/// size of a random walk of K+2 roundings: a wrong index or a lost term shows
/// up there even when the worst-case bound would hide it.
fn check(ctx: &Context, p: Precision, c: &Case, specialized: bool) -> Dense {
    let DenseShape { k, m, .. } = c.shape;
    let mut rng = Rng::new(c.seed);
    // He-like scale: weights ~ U(-a, a) with a = sqrt(6/k); inputs O(1).
    let a = (6.0 / k as f32).sqrt();
    let round = |v: Vec<f32>| v.into_iter().map(|x| p.round(x)).collect::<Vec<_>>();
    let w = round(rng.vec(m * k, a));
    let b = round(rng.vec(m, 0.5));
    let x = round(rng.vec(c.n * k, 1.0));
    let layer = if specialized {
        Dense::new(ctx, c.shape, &w, &b, p)
    } else {
        Dense::new_unspecialized(ctx, c.shape, &w, &b, p)
    }
    .unwrap();
    let xr = Rows::upload(ctx, "x", &x, c.n, k, p).unwrap();
    let yr = Rows::new(ctx, "y", c.n, m, p).unwrap();
    // Poison y so that an output the kernel forgets to write is caught.
    yr.write(ctx, &vec![1234.0; c.n * m]).unwrap();
    layer.run(ctx, &xr, &yr).unwrap();
    let got = yr.read(ctx).unwrap();
    let want = dense::reference(&x, c.n, c.shape, &w, &b);
    let scale = dense::abs_scale(&x, c.n, c.shape, &w, &b);
    let u = p.unit_roundoff();
    let (mut sum_err, mut sum_s) = (0f64, 0f64);
    for i in 0..c.n * m {
        let (g, r, s) = (got[i] as f64, want[i] as f64, scale[i] as f64);
        let mut tol = (k as f64 + 2.0) * u * s;
        if p != Precision::F32 {
            tol += r.abs() * 2f64.powi(-11) + 2f64.powi(-25);
        }
        let err = (g - r).abs();
        assert!(
            err <= tol,
            "{} {:?} specialized={specialized}: row {} col {}: got {g}, want {r}, |err| {err:e} > tol {tol:e}",
            layer.name(),
            c.shape,
            i / m,
            i % m
        );
        sum_err += err;
        sum_s += s;
    }
    if p == Precision::F16Arith {
        let n = (c.n * m) as f64;
        let mean_tol = 2.0 * (k as f64 + 2.0).sqrt() * u * sum_s / n;
        assert!(
            sum_err / n <= mean_tol,
            "{}: mean error {:e} above the random-walk bound {mean_tol:e}",
            layer.name(),
            sum_err / n
        );
    }
    // Padding columns of y are zero (the layout contract the next layer relies on).
    let padded = yr.read_padded(ctx).unwrap();
    for r in 0..c.n {
        for col in m..yr.stride {
            assert_eq!(
                padded[r * yr.stride + col],
                0.0,
                "padding of row {r} col {col}"
            );
        }
    }
    layer
}

fn cases() -> Vec<Case> {
    vec![
        // Odd shapes: N not a multiple of the 512-row tile, K=144, M=200.
        Case {
            n: 1003,
            shape: DenseShape {
                k: 144,
                m: 200,
                act: Activation::Relu,
            },
            seed: 1,
        },
        // K not a multiple of 8, M = 13 (one partial output block).
        Case {
            n: 1003,
            shape: DenseShape {
                k: 37,
                m: 13,
                act: Activation::LeakyRelu(0.01),
            },
            seed: 2,
        },
        Case {
            n: 9,
            shape: DenseShape {
                k: 7,
                m: 48,
                act: Activation::None,
            },
            seed: 3,
        },
        Case {
            n: 1,
            shape: DenseShape {
                k: 1,
                m: 1,
                act: Activation::Relu,
            },
            seed: 4,
        },
        Case {
            n: 517,
            shape: DenseShape {
                k: 200,
                m: 48,
                act: Activation::LeakyRelu(0.2),
            },
            seed: 5,
        },
    ]
}

#[test]
fn dense_matches_reference_all_variants() {
    let ctx = common::ctx_quick_compile();
    for p in Precision::ALL {
        for c in cases() {
            let layer = check(&ctx, p, &c, true);
            assert_eq!(layer.weight_binding(), WeightBinding::Texel);
        }
        // The push-constant fallback (spec constant 0) on two shapes.
        for c in cases().into_iter().take(2) {
            check(&ctx, p, &c, false);
        }
    }
    common::assert_clean(&ctx);
}

/// Work beyond the device limits is split, not refused: tiny limits force
/// several dispatches per row chunk and output-block group, vkCmdDispatchBase
/// for workgroup counts, and the storage-buffer weight variant.
#[test]
fn dense_splits_beyond_limits() {
    let ctx = common::ctx_quick_compile_with(ContextOptions {
        limits_override: LimitsOverride {
            max_storage_buffer_range: Some(4096),
            max_texel_buffer_elements: Some(300),
            max_uniform_buffer_range: None,
            max_workgroup_count: Some([1, 1, 1]),
        },
        ..Default::default()
    });
    for p in Precision::ALL {
        let c = Case {
            n: 1003,
            shape: DenseShape {
                k: 37,
                m: 40,
                act: Activation::Relu,
            },
            seed: 7,
        };
        // K8 = 40 rows x 16 outputs of fp16 = 80 texels per block: 3 blocks per dispatch.
        let layer = check(&ctx, p, &c, true);
        assert_eq!(layer.weight_binding(), WeightBinding::Texel);
        // K = 300: one block (608 texels of fp16) exceeds 300 texels -> storage buffer.
        let c = Case {
            n: 70,
            shape: DenseShape {
                k: 300,
                m: 20,
                act: Activation::None,
            },
            seed: 8,
        };
        let ctx2 = common::ctx_quick_compile_with(ContextOptions {
            limits_override: LimitsOverride {
                max_texel_buffer_elements: Some(300),
                max_workgroup_count: Some([1, 1, 1]),
                ..Default::default()
            },
            ..Default::default()
        });
        let layer = check(&ctx2, p, &c, true);
        assert_eq!(layer.weight_binding(), WeightBinding::Storage);
        common::assert_clean(&ctx2);
    }
    // The split is visible in the profile: 1003 rows of 80 bytes (fp16) in
    // 4 KiB storage ranges are chunks of 51 rows, one dispatch each (the 3
    // output blocks of 80 texels fit one 300-texel weight range).
    let p = Precision::F16Storage;
    let shape = DenseShape {
        k: 37,
        m: 40,
        act: Activation::Relu,
    };
    let mut rng = Rng::new(9);
    let layer = Dense::new(&ctx, shape, &rng.vec(40 * 37, 0.3), &rng.vec(40, 0.1), p).unwrap();
    let x = Rows::upload(&ctx, "x", &rng.vec(1003 * 37, 1.0), 1003, 37, p).unwrap();
    let y = Rows::new(&ctx, "y", 1003, 40, p).unwrap();
    let prof = layer.run(&ctx, &x, &y).unwrap();
    let rows_per_chunk = 4096 / y.row_bytes() as usize;
    assert_eq!(prof.dispatches.len(), 1003usize.div_ceil(rows_per_chunk));
    common::assert_clean(&ctx);
}

/// A real buffer beyond lavapipe's 128 MiB maxStorageBufferRange: 9.5M rows of
/// 8 fp16 outputs (152 MB) are written through several bound ranges.
#[test]
fn dense_output_beyond_max_storage_buffer_range() {
    let ctx = common::ctx_quick_compile();
    let lim = *ctx.limits();
    let p = Precision::F16Storage;
    let (k, m) = (8, 8);
    let n = (lim.max_storage_buffer_range / 16 + 1_000_000) as usize;
    let shape = DenseShape {
        k,
        m,
        act: Activation::None,
    };
    let mut rng = Rng::new(11);
    let w: Vec<f32> = rng
        .vec(m * k, 0.5)
        .into_iter()
        .map(|v| p.round(v))
        .collect();
    let b: Vec<f32> = rng.vec(m, 0.5).into_iter().map(|v| p.round(v)).collect();
    // Inputs that identify their row, so a chunk written to the wrong place shows.
    let x: Vec<f32> = (0..n * k)
        .map(|i| p.round(((i / k) % 2048) as f32 / 2048.0 - 0.5 + (i % k) as f32 * 0.01))
        .collect();
    let layer = Dense::new(&ctx, shape, &w, &b, p).unwrap();
    let xr = Rows::upload(&ctx, "x", &x, n, k, p).unwrap();
    let yr = Rows::new(&ctx, "y", n, m, p).unwrap();
    assert!(yr.buffer.size() > lim.max_storage_buffer_range);
    let prof = layer.run(&ctx, &xr, &yr).unwrap();
    assert!(
        prof.dispatches.len() >= 2,
        "expected a split, got {} dispatch(es)",
        prof.dispatches.len()
    );
    let got = yr.read(&ctx).unwrap();
    let want = dense::reference(&x, n, shape, &w, &b);
    let scale = dense::abs_scale(&x, n, shape, &w, &b);
    for i in 0..n * m {
        let tol =
            10.0 * 2f32.powi(-24) * scale[i] + want[i].abs() * 2f32.powi(-11) + 2f32.powi(-25);
        assert!(
            (got[i] - want[i]).abs() <= tol,
            "row {} col {}: {} vs {}",
            i / m,
            i % m,
            got[i],
            want[i]
        );
    }
    common::assert_clean(&ctx);
}

#[test]
fn dense_rejects_bad_arguments() {
    let ctx = common::ctx_quick_compile();
    let p = Precision::F16Storage;
    let shape = DenseShape {
        k: 4,
        m: 3,
        act: Activation::None,
    };
    let err = Dense::new(&ctx, shape, &[0.0; 11], &[0.0; 3], p)
        .err()
        .expect("wrong weight count");
    assert!(err.to_string().contains("weights have 11 values"), "{err}");
    let mut w = vec![0.0; 12];
    w[5] = f32::NAN;
    let err = Dense::new(&ctx, shape, &w, &[0.0; 3], p)
        .err()
        .expect("NaN weight");
    assert!(err.to_string().contains("not finite"), "{err}");
    let layer = Dense::new(&ctx, shape, &[0.1; 12], &[0.0; 3], p).unwrap();
    let x = Rows::new(&ctx, "x", 5, 5, p).unwrap();
    let y = Rows::new(&ctx, "y", 5, 3, p).unwrap();
    let err = layer.run(&ctx, &x, &y).expect_err("shape mismatch");
    assert!(err.to_string().contains("maps 4 -> 3 per row"), "{err}");
    let x32 = Rows::new(&ctx, "x", 5, 4, Precision::F32).unwrap();
    assert!(
        layer.run(&ctx, &x32, &y).is_err(),
        "precision mismatch must be refused"
    );
    common::assert_clean(&ctx);
}
