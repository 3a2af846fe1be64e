//! Fused MLP kernel vs the scalar reference, on lavapipe with validation.
mod common;

use common::Rng;
use nbf::kernels::dense::Activation;
use nbf::kernels::mlp::{FusedMlp, IndexList, Items, MlpVariant};
use nbf::kernels::reference;
use nbf::kernels::{Precision, Rows};
use nbf::nn::{MlpSpec, MlpWeights, NetSpec};
use nbf::vk::{Context, ContextOptions, LimitsOverride};

fn check_case(ctx: &Context, spec: &MlpSpec, p: Precision, n: usize, split: bool, seed: u64) {
    check_variant(ctx, spec, p, n, split, seed, None);
}

/// One case on the given kernel shape (`None`: the context's), which must
/// be the one that runs.
fn check_variant(
    ctx: &Context,
    spec: &MlpSpec,
    p: Precision,
    n: usize,
    split: bool,
    seed: u64,
    variant: Option<MlpVariant>,
) {
    let round = |v: f32| p.round(v);
    let weights = MlpWeights::random(spec, seed).rounded(round);
    let mut rng = Rng::new(seed + 1);
    let x: Vec<f32> = rng
        .vec(n * spec.input_width(), 1.0)
        .into_iter()
        .map(round)
        .collect();
    let net = match variant {
        None => FusedMlp::new(ctx, spec, &weights, p, split).unwrap(),
        Some(v) => {
            let net = FusedMlp::with_variant(ctx, spec, &weights, p, split, v).unwrap();
            assert_eq!(
                net.variant(),
                v,
                "{} fell back from {}",
                spec.name,
                v.name()
            );
            net
        }
    };
    let yr = Rows::new(ctx, "y", n, spec.output, p).unwrap();
    yr.write(ctx, &vec![777.0; n * spec.output]).unwrap();
    if split {
        let lw = spec.inputs[0];
        let win = spec.input_width();
        // The light latent is the same for every row: use row 0's.
        let light: Vec<f32> = x[..lw].to_vec();
        let mut xs = x.clone();
        for r in 0..n {
            xs[r * win..r * win + lw].copy_from_slice(&light);
        }
        let per_row: Vec<f32> = (0..n)
            .flat_map(|r| xs[r * win + lw..(r + 1) * win].to_vec())
            .collect();
        let zl = Rows::upload(ctx, "z_light", &light, 1, lw, Precision::F32).unwrap();
        let xr = Rows::upload(ctx, "x", &per_row, n, win - lw, p).unwrap();
        ctx.run(|rec| {
            net.record_light(rec, &zl)?;
            net.record(rec, &xr, &yr, Items::All)
        })
        .unwrap();
        compare(
            spec,
            &weights,
            &xs,
            n,
            p,
            &yr.read(ctx).unwrap(),
            net.name(),
        );
    } else {
        let xr = Rows::upload(ctx, "x", &x, n, spec.input_width(), p).unwrap();
        ctx.run(|rec| net.record(rec, &xr, &yr, Items::All))
            .unwrap();
        compare(spec, &weights, &x, n, p, &yr.read(ctx).unwrap(), net.name());
    }
}

fn compare(
    spec: &MlpSpec,
    weights: &MlpWeights,
    x: &[f32],
    n: usize,
    p: Precision,
    got: &[f32],
    name: &str,
) {
    // Hidden activations are stored in the storage precision between layers.
    let hidden_round = |v: f32| p.round(v);
    let want = reference::mlp(spec, weights, x, n, hidden_round);
    let scale = reference::mlp_abs_scale(spec, weights, x, n);
    for i in 0..n * spec.output {
        let tol = common::mlp_tolerance(spec, p, scale[i] as f64, want[i] as f64);
        let err = (got[i] as f64 - want[i] as f64).abs();
        assert!(
            err <= tol,
            "{name} {}: row {} out {}: got {}, want {}, err {err:e} > tol {tol:e}",
            spec.name,
            i / spec.output,
            i % spec.output,
            got[i],
            want[i]
        );
    }
}

fn odd_spec() -> MlpSpec {
    MlpSpec {
        name: "odd",
        inputs: vec![13, 35],
        light_sh: 0,
        hidden: vec![200, 48],
        output: 13,
        hidden_act: Activation::LeakyRelu(0.05),
        output_act: Activation::None,
    }
}

#[test]
fn fused_mlp_matches_reference() {
    let ctx = common::ctx_quick_compile();
    let net = NetSpec::default();
    for p in Precision::ALL {
        check_case(&ctx, &odd_spec(), p, 1003, false, 1);
        check_case(&ctx, &odd_spec(), p, 1003, true, 2);
        let relu = MlpSpec {
            hidden_act: Activation::Relu,
            output_act: Activation::Relu,
            hidden: vec![16],
            ..odd_spec()
        };
        check_case(&ctx, &relu, p, 9, false, 3);
        check_case(&ctx, &net.dpi, p, 517, true, 4);
        // Tiny batches take the small kernel shapes (8 x 1 and 8 x 8 rows per workgroup).
        check_case(&ctx, &odd_spec(), p, 1, false, 11);
        check_case(&ctx, &odd_spec(), p, 100, true, 12);
    }
    common::assert_clean(&ctx);
}

#[test]
fn fused_mlp_default_networks() {
    let ctx = common::ctx_quick_compile();
    let net = NetSpec::default();
    for spec in [&net.dpi, &net.tpi, &net.rotation] {
        check_case(&ctx, spec, Precision::F16Storage, 300, false, 5);
    }
    // The rotation net for one light and for a batch of lights.
    check_case(&ctx, &net.rotation, Precision::F16Storage, 1, false, 7);
    check_case(&ctx, &net.rotation, Precision::F16Storage, 1024, false, 8);
    check_case(&ctx, &net.tpi, Precision::F16Storage, 300, true, 6);
    common::assert_clean(&ctx);
}

/// The workgroup-tiled kernel (every precision) and the cooperative-matrix
/// kernel with emulated matrix operations (fp16 in, fp32 accumulation; the
/// same tolerance holds, its sums being at least as exact as the fp32
/// arithmetic of the fp16-storage case) on the same odd shapes: tiles
/// partly past the last row, widths off every block size, one row.
#[test]
fn tiled_mlp_variants_match_reference() {
    let ctx = common::ctx_quick_compile();
    let net = NetSpec::default();
    let cases = [
        (MlpVariant::Workgroup, Precision::ALL.to_vec()),
        (
            MlpVariant::CoopMatrixEmulated,
            vec![Precision::F16Storage, Precision::F16Arith],
        ),
    ];
    for (v, precisions) in cases {
        for p in precisions {
            check_variant(&ctx, &odd_spec(), p, 1003, false, 21, Some(v));
            check_variant(&ctx, &odd_spec(), p, 1003, true, 22, Some(v));
            check_variant(&ctx, &odd_spec(), p, 1, false, 23, Some(v));
            check_variant(&ctx, &odd_spec(), p, 37, true, 24, Some(v));
            let relu = MlpSpec {
                hidden_act: Activation::Relu,
                output_act: Activation::Relu,
                hidden: vec![16],
                ..odd_spec()
            };
            check_variant(&ctx, &relu, p, 9, false, 25, Some(v));
        }
        check_variant(
            &ctx,
            &net.dpi,
            Precision::F16Storage,
            517,
            true,
            26,
            Some(v),
        );
        check_variant(
            &ctx,
            &net.tpi,
            Precision::F16Storage,
            300,
            true,
            27,
            Some(v),
        );
    }
    // The rotation net (512 wide): the workgroup kernel with a one-light tile.
    check_variant(
        &ctx,
        &net.rotation,
        Precision::F16Storage,
        1,
        false,
        28,
        Some(MlpVariant::Workgroup),
    );
    check_variant(
        &ctx,
        &net.rotation,
        Precision::F32,
        300,
        false,
        29,
        Some(MlpVariant::Workgroup),
    );
    common::assert_clean(&ctx);
}

/// A matrix variant asked for at fp32, or for a network whose tile does not
/// fit the device's shared memory, runs on the next shape and says so.
#[test]
fn tiled_mlp_falls_back_and_refuses_what_the_device_lacks() {
    let ctx = common::ctx_quick_compile();
    let net = NetSpec::default();
    let w = MlpWeights::random(&net.dpi, 1);
    let m = FusedMlp::with_variant(
        &ctx,
        &net.dpi,
        &w,
        Precision::F32,
        true,
        MlpVariant::CoopMatrixEmulated,
    )
    .unwrap();
    assert_eq!(m.variant(), MlpVariant::Workgroup);
    check_variant(&ctx, &net.dpi, Precision::F32, 70, true, 30, None);
    // lavapipe has no VK_NV_cooperative_matrix: a clear refusal, not a crash.
    if ctx.caps().cooperative_matrix.is_empty() {
        let e = FusedMlp::with_variant(
            &ctx,
            &net.dpi,
            &w,
            Precision::F16Storage,
            true,
            MlpVariant::CoopMatrix,
        )
        .err()
        .expect("coopmat without the extension");
        assert!(e.to_string().contains("cooperative_matrix"), "{e}");
    }
    common::assert_clean(&ctx);
}

#[test]
fn indexed_rows_only_touch_listed_rows() {
    indexed_case(&common::ctx_quick_compile());
}

/// With at most 2 workgroups per dispatch, every kernel shape splits its
/// rows (all rows, and indexed rows at aligned index offsets) into several
/// dispatches and still computes each row once: 2,500 rows are 3 dispatches
/// of the invocation kernel (512 rows per workgroup) and dozens of the tiled
/// ones (at most 64 rows per workgroup), the 233 indexed rows several of the
/// tiled ones.
#[test]
fn mlp_splits_work_beyond_the_workgroup_count_limit() {
    let ctx = common::ctx_quick_compile_with(ContextOptions {
        limits_override: LimitsOverride {
            max_workgroup_count: Some([2, 65535, 65535]),
            ..Default::default()
        },
        ..Default::default()
    });
    for v in [
        MlpVariant::Invocation,
        MlpVariant::Workgroup,
        MlpVariant::CoopMatrixEmulated,
    ] {
        check_variant(
            &ctx,
            &odd_spec(),
            Precision::F16Storage,
            1003,
            true,
            40,
            Some(v),
        );
    }
    indexed_case(&ctx);
}

fn indexed_case(ctx: &Context) {
    let spec = odd_spec();
    let p = Precision::F16Storage;
    let weights = MlpWeights::random(&spec, 9).rounded(|v| p.round(v));
    let n = 700;
    let mut rng = Rng::new(10);
    let x: Vec<f32> = rng
        .vec(n * 48, 1.0)
        .into_iter()
        .map(|v| p.round(v))
        .collect();
    // Every third row is "valid", in a shuffled order.
    let mut list: Vec<u32> = (0..n as u32).filter(|i| i % 3 == 1).collect();
    list.reverse();
    list.swap(3, 100);
    let xr = Rows::upload(ctx, "x", &x, n, 48, p).unwrap();
    let idx = IndexList::upload(ctx, &list).unwrap();
    let want = reference::mlp(&spec, &weights, &x, n, |v| v);
    let variants = [
        MlpVariant::Invocation,
        MlpVariant::Workgroup,
        MlpVariant::CoopMatrixEmulated,
    ];
    for v in variants {
        let net = FusedMlp::with_variant(ctx, &spec, &weights, p, false, v).unwrap();
        assert_eq!(net.variant(), v);
        let yr = Rows::new(ctx, "y", n, 13, p).unwrap();
        yr.write(ctx, &vec![777.0; n * 13]).unwrap();
        ctx.run(|rec| net.record(rec, &xr, &yr, Items::Indexed(&idx)))
            .unwrap();
        let got = yr.read(ctx).unwrap();
        for r in 0..n {
            for o in 0..13 {
                let (g, w) = (got[r * 13 + o], want[r * 13 + o]);
                if r % 3 == 1 {
                    assert!(
                        (g - w).abs() <= 2e-3 * w.abs().max(1.0),
                        "{}: row {r} out {o}: {g} vs {w}",
                        v.name()
                    );
                } else {
                    assert_eq!(g, 777.0, "{}: background row {r} was touched", v.name());
                }
            }
        }
    }
    common::assert_clean(ctx);
}
