//! Convolution kernel vs its scalar reference: wrap padding at every border
//! and corner, odd shapes, μ-law input, latent output, every precision.
mod common;

use common::Rng;
use nbf::kernels::conv::{self, Conv2d, ConvInput, ConvOutput, ConvShape, Padding, wrap_texel};
use nbf::kernels::dense::Activation;
use nbf::kernels::{Precision, Rows};

#[test]
fn wrap_matches_the_continuous_formula() {
    // The wrap of docs/architecture.md ("The sphere") on [0,1]²: u<0 → (−u, 1−v); u>1 → (2−u, 1−v); v<0 → (1−u, −v); v>1 → (1−u, 2−v),
    // applied to texel centres of an n×n map, for every texel within 2 of the border.
    let n = 9i64;
    let wrap_uv = |mut u: f64, mut v: f64| {
        for _ in 0..2 {
            if u < 0.0 {
                (u, v) = (-u, 1.0 - v);
            } else if u > 1.0 {
                (u, v) = (2.0 - u, 1.0 - v);
            }
            if v < 0.0 {
                (u, v) = (1.0 - u, -v);
            } else if v > 1.0 {
                (u, v) = (1.0 - u, 2.0 - v);
            }
        }
        (u, v)
    };
    for iy in -2..n + 2 {
        for ix in -2..n + 2 {
            let (u, v) = wrap_uv((ix as f64 + 0.5) / n as f64, (iy as f64 + 0.5) / n as f64);
            let want = (
                (v * n as f64 - 0.5).round() as i64,
                (u * n as f64 - 0.5).round() as i64,
            );
            assert_eq!(wrap_texel(iy, ix, n), want, "texel ({iy}, {ix})");
        }
    }
    // The four edges and corners go where the octahedron folds them.
    assert_eq!(wrap_texel(3, -1, n), (5, 0));
    assert_eq!(wrap_texel(-1, 3, n), (0, 5));
    assert_eq!(wrap_texel(-1, -1, n), (8, 8));
    assert_eq!(wrap_texel(9, 9, n), (0, 0));
    assert_eq!(wrap_texel(-1, 9, n), (8, 0));
}

struct Case {
    shape: ConvShape,
    h: usize,
    w: usize,
    maps: usize,
    latent: bool,
    input_scale: f32,
}

fn check(ctx: &nbf::vk::Context, p: Precision, c: &Case, seed: u64) {
    let ConvShape {
        cin,
        cout,
        kernel: k,
        ..
    } = c.shape;
    let mut rng = Rng::new(seed);
    let round = |v: Vec<f32>| v.into_iter().map(|x| p.round(x)).collect::<Vec<_>>();
    let a = (6.0 / (cin * k * k) as f32).sqrt();
    let w = round(rng.vec(cout * cin * k * k, a));
    let b = round(rng.vec(cout, 0.2));
    let x: Vec<f32> = if c.shape.mu_law.is_some() {
        // Non-negative radiance over several decades.
        round(
            (0..c.maps * c.h * c.w * cin)
                .map(|_| 10f32.powf(rng.sym() * 3.0) * c.input_scale)
                .collect(),
        )
    } else {
        round(rng.vec(c.maps * c.h * c.w * cin, c.input_scale))
    };
    let layer = Conv2d::new(ctx, c.shape, c.h, c.w, &w, &b, p).unwrap();
    let (ho, wo) = (layer.ho, layer.wo);
    let xr = Rows::upload(ctx, "maps", &x, c.maps * c.h * c.w, cin, p).unwrap();
    let want = conv::reference(&c.shape, c.h, c.w, &x, &w, &b);
    let abs_shape = ConvShape {
        act: Activation::None,
        ..c.shape
    };
    let wa: Vec<f32> = w.iter().map(|v| v.abs()).collect();
    let ba: Vec<f32> = b.iter().map(|v| v.abs()).collect();
    let xa: Vec<f32> = x.iter().map(|v| v.abs()).collect();
    let scale = conv::reference(&abs_shape, c.h, c.w, &xa, &wa, &ba);
    let got = if c.latent {
        let y = Rows::new(ctx, "latents", c.maps, ho * wo * cout, p).unwrap();
        y.write(ctx, &vec![99.0; c.maps * ho * wo * cout]).unwrap();
        ctx.run(|r| layer.record(r, ConvInput::Maps(&xr), ConvOutput::Latent(&y)))
            .unwrap();
        y.read(ctx).unwrap()
    } else {
        let y = Rows::new(ctx, "out", c.maps * ho * wo, cout, p).unwrap();
        y.write(ctx, &vec![99.0; c.maps * ho * wo * cout]).unwrap();
        ctx.run(|r| layer.record(r, ConvInput::Maps(&xr), ConvOutput::Maps(&y)))
            .unwrap();
        y.read(ctx).unwrap()
    };
    // Tolerance as for the dense layer (tests/dense.rs), K = Cin·k·k terms; with
    // μ-law and fp16 arithmetic the compressed input is rounded to fp16 once more,
    // inside the (K+2)·2^-11 bound. fp16 output: + half an ulp.
    let kk = (cin * k * k) as f64;
    let u = if p == Precision::F16Arith {
        2f64.powi(-11)
    } else {
        2f64.powi(-24)
    };
    let mu_extra = if c.shape.mu_law.is_some() && p != Precision::F32 {
        2f64.powi(-11)
    } else {
        0.0
    };
    for i in 0..got.len() {
        let (g, r, s) = (got[i] as f64, want[i] as f64, scale[i] as f64);
        let mut tol = (kk + 2.0) * u * s + mu_extra * s;
        if p != Precision::F32 {
            tol += r.abs() * 2f64.powi(-11) + 2f64.powi(-25);
        }
        assert!(
            (g - r).abs() <= tol,
            "{} {:?} {}x{}: output {i} (pixel {}, channel {}): got {g}, want {r}, tol {tol:e}",
            layer.name(),
            c.shape,
            c.h,
            c.w,
            i / cout,
            i % cout
        );
    }
    common::assert_clean(ctx);
}

fn shape(
    cin: usize,
    cout: usize,
    kernel: usize,
    stride: usize,
    pad: usize,
    padding: Padding,
    act: Activation,
) -> ConvShape {
    ConvShape {
        cin,
        cout,
        kernel,
        stride,
        pad,
        padding,
        act,
        mu_law: None,
        transposed: false,
    }
}

#[test]
fn conv_matches_reference() {
    let ctx = common::ctx_quick_compile();
    let leaky = Activation::LeakyRelu(0.01);
    let cases = [
        // Encoder-like stride-2 layer on an odd square map: every border and corner wraps.
        Case {
            shape: shape(13, 20, 4, 2, 1, Padding::Wrap, leaky),
            h: 9,
            w: 9,
            maps: 3,
            latent: false,
            input_scale: 1.0,
        },
        // Stride 1, 3x3, wrap: every border texel reads wrapped neighbours.
        Case {
            shape: shape(8, 16, 3, 1, 1, Padding::Wrap, Activation::None),
            h: 7,
            w: 7,
            maps: 2,
            latent: false,
            input_scale: 1.0,
        },
        // Non-square 9x7 with zero padding, 13 channels in, 5 out.
        Case {
            shape: shape(13, 5, 3, 1, 1, Padding::Zero, Activation::Relu),
            h: 9,
            w: 7,
            maps: 2,
            latent: false,
            input_scale: 1.0,
        },
        // 1x1 convolution, more than one output block.
        Case {
            shape: shape(5, 40, 1, 1, 0, Padding::Zero, leaky),
            h: 5,
            w: 6,
            maps: 1,
            latent: false,
            input_scale: 1.0,
        },
        // First encoder layer: mu-law compressed HDR input, 3 channels.
        Case {
            shape: ConvShape {
                mu_law: Some(16.0),
                ..shape(3, 32, 4, 2, 1, Padding::Wrap, leaky)
            },
            h: 16,
            w: 16,
            maps: 2,
            latent: false,
            input_scale: 1.0,
        },
        // Last encoder layer: 16x16x8 -> 8x8x3 written as 192-wide latent rows.
        Case {
            shape: shape(8, 3, 4, 2, 1, Padding::Wrap, Activation::None),
            h: 16,
            w: 16,
            maps: 5,
            latent: true,
            input_scale: 1.0,
        },
    ];
    for p in Precision::ALL {
        for (i, c) in cases.iter().enumerate() {
            check(&ctx, p, c, 10 + i as u64);
        }
    }
}

#[test]
fn conv_rejects_bad_shapes() {
    let ctx = common::ctx_quick_compile();
    let s = shape(3, 4, 4, 2, 1, Padding::Wrap, Activation::None);
    let p = Precision::F16Storage;
    assert!(
        Conv2d::new(&ctx, s, 9, 7, &[0.0; 192], &[0.0; 4], p).is_err(),
        "wrap needs a square map"
    );
    assert!(
        Conv2d::new(&ctx, s, 8, 8, &[0.0; 10], &[0.0; 4], p).is_err(),
        "weight count"
    );
    let layer = Conv2d::new(&ctx, s, 8, 8, &[0.1; 192], &[0.0; 4], p).unwrap();
    let x = Rows::new(&ctx, "x", 64, 5, p).unwrap();
    let y = Rows::new(&ctx, "y", 16, 4, p).unwrap();
    let e = layer.record_err(&ctx, &x, &y);
    assert!(e.contains("channels"), "{e}");
    common::assert_clean(&ctx);
}

trait RecordErr {
    fn record_err(&self, ctx: &nbf::vk::Context, x: &Rows, y: &Rows) -> String;
}
impl RecordErr for Conv2d {
    fn record_err(&self, ctx: &nbf::vk::Context, x: &Rows, y: &Rows) -> String {
        ctx.run(|r| self.record(r, ConvInput::Maps(x), ConvOutput::Maps(y)))
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default()
    }
}

#[test]
fn encoder_matches_reference_chain() {
    use nbf::kernels::encoder::Encoder;
    use nbf::kernels::reference;
    use nbf::nn::{ConvWeights, NetSpec};
    let ctx = common::ctx_quick_compile();
    let spec = NetSpec::default().encoder;
    assert_eq!(spec.sizes(), vec![128, 64, 32, 16, 8]);
    assert_eq!(spec.output_width(), 192);
    for p in [Precision::F16Storage, Precision::F32] {
        let w = ConvWeights::random(&spec, 3).rounded(|v| p.round(v));
        let maps = 2;
        let mut rng = Rng::new(4);
        let x: Vec<f32> = (0..maps * 128 * 128 * 3)
            .map(|_| p.round(10f32.powf(rng.sym() * 2.0)))
            .collect();
        let enc = Encoder::new(&ctx, &spec, &w, p).unwrap();
        let scratch = enc.scratch(&ctx, maps).unwrap();
        let xr = Rows::upload(&ctx, "maps", &x, maps * 128 * 128, 3, p).unwrap();
        let z = Rows::new(&ctx, "latents", maps, 192, p).unwrap();
        let prof = ctx.run(|r| enc.record(r, &xr, &scratch, &z)).unwrap();
        assert_eq!(prof.dispatches.len(), 4);
        let got = z.read(&ctx).unwrap();
        let want = reference::encoder(&spec, &w, &x, |v| p.round(v));
        // Four layers of K up to 1024 terms; between layers fp16 storage rounds
        // (and may round to the neighbour, as in tests/mlp.rs): relative to the
        // latents' overall scale, 1 % for fp16 storage, 1e-4 for fp32.
        let rms = (want.iter().map(|v| v * v).sum::<f32>() / want.len() as f32).sqrt();
        let tol = if p == Precision::F32 { 1e-4 } else { 1e-2 } * rms;
        for (i, (g, r)) in got.iter().zip(&want).enumerate() {
            assert!(
                (g - r).abs() <= tol,
                "{p:?} latent value {i}: {g} vs {r} (tol {tol:e})"
            );
        }
        assert_eq!(enc.take_saturated(&ctx).unwrap(), 0);
    }
    common::assert_clean(&ctx);
}

#[test]
fn transposed_conv_matches_reference() {
    let ctx = common::ctx_quick_compile();
    let leaky = Activation::LeakyRelu(0.01);
    let tr = |cin, cout, k, s, pad, act| ConvShape {
        transposed: true,
        ..shape(cin, cout, k, s, pad, Padding::Zero, act)
    };
    for p in Precision::ALL {
        for (i, (sh, h, w, maps, latent_in)) in [
            (tr(13, 5, 4, 2, 1, leaky), 5, 7, 2, false),
            (tr(8, 20, 3, 1, 1, Activation::None), 6, 6, 1, false),
            (tr(16, 8, 4, 2, 0, Activation::Relu), 3, 4, 3, false),
            // The decoder's first layer: 8x8x3 latents -> 16x16x16 maps.
            (tr(3, 16, 4, 2, 1, leaky), 8, 8, 4, true),
        ]
        .into_iter()
        .enumerate()
        {
            let ConvShape {
                cin,
                cout,
                kernel: k,
                ..
            } = sh;
            let mut rng = Rng::new(40 + i as u64);
            let round = |v: Vec<f32>| v.into_iter().map(|x| p.round(x)).collect::<Vec<_>>();
            let wts = round(rng.vec(cin * cout * k * k, (6.0 / (cin * k * k) as f32).sqrt()));
            let b = round(rng.vec(cout, 0.2));
            let x = round(rng.vec(maps * h * w * cin, 1.0));
            let layer = Conv2d::new(&ctx, sh, h, w, &wts, &b, p).unwrap();
            let (ho, wo) = (layer.ho, layer.wo);
            let xr = if latent_in {
                Rows::upload(&ctx, "latents", &x, maps, h * w * cin, p).unwrap()
            } else {
                Rows::upload(&ctx, "maps", &x, maps * h * w, cin, p).unwrap()
            };
            let y = Rows::new(&ctx, "out", maps * ho * wo, cout, p).unwrap();
            let input = if latent_in {
                ConvInput::Latent(&xr)
            } else {
                ConvInput::Maps(&xr)
            };
            ctx.run(|r| layer.record(r, input, ConvOutput::Maps(&y)))
                .unwrap();
            let got = y.read(&ctx).unwrap();
            let want = conv::reference(&sh, h, w, &x, &wts, &b);
            let abs = |v: &[f32]| v.iter().map(|a| a.abs()).collect::<Vec<_>>();
            let scale = conv::reference(
                &ConvShape {
                    act: Activation::None,
                    ..sh
                },
                h,
                w,
                &abs(&x),
                &abs(&wts),
                &abs(&b),
            );
            // As for the forward convolution: (K+2)·u·S with K = Cin·k·k
            // (a transposed tap set is a subset of those), + fp16 output rounding.
            let u = if p == Precision::F16Arith {
                2f64.powi(-11)
            } else {
                2f64.powi(-24)
            };
            let kk = (cin * k * k) as f64;
            for j in 0..got.len() {
                let (g, r, s) = (got[j] as f64, want[j] as f64, scale[j] as f64);
                let mut tol = (kk + 2.0) * u * s;
                if p != Precision::F32 {
                    tol += r.abs() * 2f64.powi(-11) + 2f64.powi(-25);
                }
                assert!(
                    (g - r).abs() <= tol,
                    "{} case {i}: output {j}: got {g}, want {r}, tol {tol:e}",
                    layer.name()
                );
            }
        }
    }
    let bad = ConvShape {
        transposed: true,
        ..shape(3, 4, 4, 2, 1, Padding::Wrap, leaky)
    };
    assert!(Conv2d::new(&ctx, bad, 8, 8, &[0.0; 192], &[0.0; 4], Precision::F32).is_err());
    common::assert_clean(&ctx);
}

#[test]
fn decoder_matches_reference_chain() {
    use nbf::kernels::encoder::Decoder;
    use nbf::kernels::reference;
    use nbf::nn::{ConvWeights, NetSpec};
    let ctx = common::ctx_quick_compile();
    let spec = NetSpec::default().decoder;
    assert_eq!(spec.sizes(), vec![8, 16, 32, 64, 128]);
    for p in [Precision::F16Storage, Precision::F32] {
        let w = ConvWeights::random(&spec, 5).rounded(|v| p.round(v));
        let maps = 2;
        let z: Vec<f32> = Rng::new(6)
            .vec(maps * 192, 1.0)
            .into_iter()
            .map(|v| p.round(v))
            .collect();
        let dec = Decoder::new(&ctx, &spec, &w, p).unwrap();
        let scratch = dec.scratch(&ctx, maps).unwrap();
        let zr = Rows::upload(&ctx, "latents", &z, maps, 192, p).unwrap();
        let out = Rows::new(&ctx, "maps", maps * 128 * 128, 3, p).unwrap();
        ctx.run(|r| {
            dec.record_io(
                r,
                ConvInput::Latent(&zr),
                &scratch,
                ConvOutput::Maps(&out),
                &mut Vec::new(),
            )
        })
        .unwrap();
        let got = out.read(&ctx).unwrap();
        let want = reference::decoder(&spec, &w, &z, |v| p.round(v));
        // As for the encoder chain: relative to the output's RMS.
        let rms = (want.iter().map(|v| v * v).sum::<f32>() / want.len() as f32).sqrt();
        let tol = if p == Precision::F32 { 1e-4 } else { 1e-2 } * rms;
        for (i, (g, r)) in got.iter().zip(&want).enumerate() {
            assert!(
                (g - r).abs() <= tol,
                "{p:?} value {i}: {g} vs {r} (tol {tol:e})"
            );
        }
    }
    common::assert_clean(&ctx);
}

/// A batch beyond the binding limits is split into chunks of whole maps.
#[test]
fn conv_splits_batches_beyond_limits() {
    use nbf::vk::{ContextOptions, LimitsOverride};
    let ctx = common::ctx_quick_compile_with(ContextOptions {
        limits_override: LimitsOverride {
            max_storage_buffer_range: Some(3 * 8 * 8 * 16 * 2), // 3 output maps of 8x8x16 fp16
            max_texel_buffer_elements: Some(5 * 16 * 16),       // 5 input maps of 16x16x8 fp16
            ..Default::default()
        },
        ..Default::default()
    });
    let p = Precision::F16Storage;
    let sh = shape(8, 16, 4, 2, 1, Padding::Wrap, Activation::Relu);
    let maps = 11;
    let mut rng = Rng::new(70);
    let w: Vec<f32> = rng
        .vec(16 * 8 * 16, 0.3)
        .into_iter()
        .map(|v| p.round(v))
        .collect();
    let b: Vec<f32> = rng.vec(16, 0.1).into_iter().map(|v| p.round(v)).collect();
    let x: Vec<f32> = rng
        .vec(maps * 16 * 16 * 8, 1.0)
        .into_iter()
        .map(|v| p.round(v))
        .collect();
    let layer = Conv2d::new(&ctx, sh, 16, 16, &w, &b, p).unwrap();
    let xr = Rows::upload(&ctx, "maps", &x, maps * 256, 8, p).unwrap();
    let y = Rows::new(&ctx, "out", maps * 64, 16, p).unwrap();
    let prof = ctx
        .run(|r| layer.record(r, ConvInput::Maps(&xr), ConvOutput::Maps(&y)))
        .unwrap();
    assert_eq!(prof.dispatches.len(), 4, "11 maps in chunks of 3");
    let got = y.read(&ctx).unwrap();
    let want = conv::reference(&sh, 16, 16, &x, &w, &b);
    for (i, (g, r)) in got.iter().zip(&want).enumerate() {
        // (K+2)·u·S with K = 128 and S ≤ 128·0.3·1 + 0.1 < 40 (
        assert!(
            (g - r).abs() <= 130.0 * 2f32.powi(-24) * 40.0 + r.abs() * 2f32.powi(-11) + 1e-6,
            "{i}: {g} vs {r}"
        );
    }
    common::assert_clean(&ctx);
}
