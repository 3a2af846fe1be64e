//! The graph-free MLP trainer (feature `train`) against candle's autograd
//! and the AdamW of the candle trainer, on odd shapes: the same loss, the
//! same gradient of every parameter, the same parameters after steps, for
//! full rows and for the first-layer split, for each loss.

use candle_core::{Device, Tensor};
use nbf::kernels::dense::Activation;
use nbf::nn::{MlpSpec, MlpWeights};
use nbf_train::TrainMlp;
use nbf_train::data::Rng;
use nbf_train::dense::{DenseInput, DenseLoss, DenseTrainer};
use nbf_train::model::{l1, relative_l1, shared_relative_l1};
use nbf_train::trainer::AdamW;

fn spec(inputs: Vec<usize>, hidden: Vec<usize>, output: usize) -> MlpSpec {
    MlpSpec {
        name: "odd",
        inputs,
        light_sh: 0,
        hidden,
        output,
        hidden_act: Activation::LeakyRelu(0.01),
        output_act: Activation::None,
    }
}

fn values(rng: &mut Rng, n: usize, scale: f32) -> Vec<f32> {
    (0..n).map(|_| rng.range(-scale, scale)).collect()
}

/// Largest |a − b| over the largest |b| (a scale-free distance).
fn rel_dist(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    let d = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0f32, f32::max);
    let s = b.iter().map(|y| y.abs()).fold(0f32, f32::max).max(1e-30);
    d / s
}

fn candle_loss(loss: DenseLoss, x: &Tensor, y: &Tensor) -> Tensor {
    match loss {
        DenseLoss::L1 => l1(x, y),
        DenseLoss::Relative => relative_l1(x, y),
        DenseLoss::SharedRelative => shared_relative_l1(x, y),
    }
    .unwrap()
}

// f32 throughout on both sides, only the summation order differs (gemm's
// blocking against candle's, our per-row sums): with sums of at most a few
// hundred terms of one sign-mixed magnitude, 1e-4 of the largest entry is
// about 100 ulps of slack and far below any real error (a wrong slope, a
// missing term or a transposed product moves entries by O(1) of the largest).
const TOL: f32 = 1e-4;

fn check(spec: &MlpSpec, n: usize, u: Option<usize>, loss: DenseLoss, seed: u64) {
    let dev = Device::Cpu;
    let mut rng = Rng::new(seed);
    let w = MlpWeights::random(spec, seed);
    let k = spec.input_width();
    let k0 = spec.inputs[0];
    let c = spec.output;
    let target: Vec<f32> = values(&mut rng, n * c, 1.0);
    // Inputs: either full rows or (distinct first rows, picks, the rest).
    let first = u.map(|u| values(&mut rng, u * k0, 1.0));
    let pick: Vec<u32> = u.map_or(Vec::new(), |u| {
        (0..n).map(|_| rng.below(u) as u32).collect()
    });
    let rest = values(&mut rng, n * (k - if u.is_some() { k0 } else { 0 }), 1.0);

    let net = TrainMlp::from_weights(spec, &w, &dev).unwrap();
    let vars = net.vars();
    let mut opt = AdamW::new(&vars, 3e-3).unwrap();
    let mut ours = DenseTrainer::from_weights(spec, &w, 3e-3)
        .unwrap()
        .single_threaded();
    let y = Tensor::from_slice(&target, (n, c), &dev).unwrap();
    for step in 0..3 {
        let (out, x) = match &first {
            Some(f) => {
                let ft = Tensor::from_slice(f, (f.len() / k0, k0), &dev).unwrap();
                let pt = Tensor::from_slice(&pick, n, &dev).unwrap();
                let rt = Tensor::from_slice(&rest, (n, k - k0), &dev).unwrap();
                (
                    net.forward_split(&ft, &pt, &rt).unwrap(),
                    DenseInput::Split {
                        first: f,
                        pick: &pick,
                        rest: &rest,
                    },
                )
            }
            None => {
                let xt = Tensor::from_slice(&rest, (n, k), &dev).unwrap();
                (net.forward(&xt).unwrap(), DenseInput::Rows(&rest))
            }
        };
        let expect_out: Vec<f32> = out.flatten_all().unwrap().to_vec1().unwrap();
        let got_out = ours.forward(x).unwrap().to_vec();
        assert!(
            rel_dist(&got_out, &expect_out) < TOL,
            "{loss:?} step {step}: outputs differ by {}",
            rel_dist(&got_out, &expect_out)
        );
        let lt = candle_loss(loss, &out, &y);
        let expect_loss: f32 = lt.to_scalar().unwrap();
        let got_loss = ours.backward(x, &target, loss).unwrap();
        assert!(
            (got_loss - expect_loss).abs() <= TOL * expect_loss.abs(),
            "{loss:?} step {step}: loss {got_loss} against {expect_loss}"
        );
        let grads = lt.backward().unwrap();
        for (i, (gw, gb)) in ours.gradients().iter().enumerate() {
            let (vw, vb) = &net.layers[i];
            for (name, g, v) in [("w", gw, vw), ("b", gb, vb)] {
                let e: Vec<f32> = grads
                    .get(v.as_tensor())
                    .unwrap()
                    .flatten_all()
                    .unwrap()
                    .to_vec1()
                    .unwrap();
                let d = rel_dist(g, &e);
                assert!(
                    d < TOL,
                    "{loss:?} step {step}: layer {i} {name} gradient off by {d}"
                );
            }
        }
        opt.update(&vars, &grads).unwrap();
        ours.update();
    }
    // After three AdamW steps the parameters agree too (the update divides
    // by sqrt(v): a gradient entry near zero amplifies its rounding, so the
    // check is on the parameters, whose step is bounded by lr).
    let a = ours.export();
    let b = net.export().unwrap();
    for (i, ((wa, ba), (wb, bb))) in a.layers.iter().zip(&b.layers).enumerate() {
        let d = wa
            .iter()
            .chain(ba)
            .zip(wb.iter().chain(bb))
            .map(|(x, y)| (x - y).abs())
            .fold(0f32, f32::max);
        // Three steps of at most lr = 3e-3 each: a sign flip of one update
        // would move a parameter by up to 2·lr; 1e-5 is 0.3 % of one step.
        assert!(
            d < 1e-5,
            "{loss:?}: layer {i} parameters differ by {d} after 3 steps"
        );
    }
    assert_eq!(ours.step, 3);
}

#[test]
fn full_rows_match_candle() {
    let s = spec(vec![13, 6], vec![37, 29], 5);
    for (i, loss) in [
        DenseLoss::L1,
        DenseLoss::Relative,
        DenseLoss::SharedRelative,
    ]
    .into_iter()
    .enumerate()
    {
        check(&s, 41, None, loss, 10 + i as u64);
    }
}

#[test]
fn split_first_layer_matches_candle() {
    let s = spec(vec![11, 17, 4], vec![33, 19, 23], 3);
    for (i, loss) in [
        DenseLoss::Relative,
        DenseLoss::SharedRelative,
        DenseLoss::L1,
    ]
    .into_iter()
    .enumerate()
    {
        check(&s, 53, Some(5), loss, 20 + i as u64);
    }
}

#[test]
fn threaded_equals_single_threaded_within_rounding() {
    // A 1024-row batch at the bake's widths, threaded against one thread:
    // gemm splits the products across threads, so sums may regroup.
    let s = spec(vec![32, 40], vec![64, 64], 3);
    let mut rng = Rng::new(3);
    let w = MlpWeights::random(&s, 3);
    let (n, u) = (1024, 7);
    let first = values(&mut rng, u * 32, 1.0);
    let pick: Vec<u32> = (0..n).map(|_| rng.below(u) as u32).collect();
    let rest = values(&mut rng, n * 40, 1.0);
    let target = values(&mut rng, n * 3, 1.0);
    let x = DenseInput::Split {
        first: &first,
        pick: &pick,
        rest: &rest,
    };
    let mut a = DenseTrainer::from_weights(&s, &w, 1e-3).unwrap();
    let mut b = DenseTrainer::from_weights(&s, &w, 1e-3)
        .unwrap()
        .single_threaded();
    for _ in 0..5 {
        let la = a.train_step(x, &target, DenseLoss::Relative).unwrap();
        let lb = b.train_step(x, &target, DenseLoss::Relative).unwrap();
        assert!((la - lb).abs() <= 1e-5 * lb.abs(), "loss {la} against {lb}");
    }
    let (ea, eb) = (a.export(), b.export());
    for (la, lb) in ea.layers.iter().zip(&eb.layers) {
        assert!(rel_dist(&la.0, &lb.0) < 1e-4);
    }
}

#[test]
fn bad_shapes_are_errors_not_panics() {
    let s = spec(vec![4, 3], vec![8], 2);
    let w = MlpWeights::random(&s, 1);
    let mut t = DenseTrainer::from_weights(&s, &w, 1e-3).unwrap();
    assert!(t.forward(DenseInput::Rows(&[0.0; 10])).is_err());
    let first = [0.0; 8];
    let rest = [0.0; 6];
    let bad_pick = DenseInput::Split {
        first: &first,
        pick: &[0, 2],
        rest: &rest,
    };
    assert!(t.forward(bad_pick).is_err());
    let ok = DenseInput::Rows(&[0.0; 14]);
    t.forward(ok).unwrap();
    assert!(t.backward(ok, &[0.0; 3], DenseLoss::L1).is_err());
    let mut wrong = MlpWeights::random(&s, 1);
    wrong.layers[0].1.pop();
    assert!(DenseTrainer::from_weights(&s, &wrong, 1e-3).is_err());
}

#[test]
fn checkpoint_round_trip_continues_exactly() {
    let s = spec(vec![6, 5], vec![16, 12], 3);
    let w = MlpWeights::random(&s, 9);
    let mut rng = Rng::new(9);
    let x = values(&mut rng, 20 * 11, 1.0);
    let y = values(&mut rng, 20 * 3, 1.0);
    let mut a = DenseTrainer::from_weights(&s, &w, 1e-3).unwrap();
    for _ in 0..4 {
        a.train_step(DenseInput::Rows(&x), &y, DenseLoss::Relative)
            .unwrap();
    }
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("ckpt.safetensors");
    a.save(&p, 0xDEAD_BEEF_1234, &[2.5]).unwrap();
    let mut b = DenseTrainer::from_weights(&s, &w, 1e-3).unwrap();
    let (state, extra) = b.load(&p).unwrap();
    assert_eq!((state, extra, b.step), (0xDEAD_BEEF_1234, vec![2.5], 4));
    for _ in 0..3 {
        let la = a
            .train_step(DenseInput::Rows(&x), &y, DenseLoss::Relative)
            .unwrap();
        let lb = b
            .train_step(DenseInput::Rows(&x), &y, DenseLoss::Relative)
            .unwrap();
        assert_eq!(la.to_bits(), lb.to_bits());
    }
    assert_eq!(a.export().layers, b.export().layers);
    // A checkpoint of another shape is refused.
    let other = spec(vec![6, 5], vec![16, 13], 3);
    let mut c = DenseTrainer::from_weights(&other, &MlpWeights::random(&other, 1), 1e-3).unwrap();
    assert!(c.load(&p).is_err());
}

/// The neighbour term of a scene bake against its definition computed
/// directly, and its gradient against central differences of that
/// definition: at step 1e-3 on values kept 0.05 away from every kink of the
/// |·| (errors of pairs ≥ 0.05 apart), the term is linear over the step, so
/// f32 rounding of sums of a few terms (~1e-6) bounds the difference.
#[test]
fn pair_loss_gradient_is_the_terms_derivative() {
    use nbf_train::dense::pair_loss_gradient;
    let mut rng = Rng::new(7);
    let (n, c) = (9, 3);
    let target = values(&mut rng, n * c, 1.0);
    let mut out = values(&mut rng, n * c, 1.0);
    let pairs = [(0, 5), (2, 3), (7, 1), (4, 8), (6, 0)];
    // Away from the kinks: each pair's error difference at least 0.05 off 0
    // (a row in two pairs can be moved back, so until none is near).
    let near = |o: &[f32]| {
        pairs
            .iter()
            .flat_map(|&(a, b)| (0..c).map(move |ch| (a * c + ch, b * c + ch)))
            .find(|&(i, j)| ((o[i] - target[i]) - (o[j] - target[j])).abs() < 0.05)
    };
    for _ in 0..100 {
        match near(&out) {
            Some((i, _)) => out[i] += 0.1,
            None => break,
        }
    }
    assert!(near(&out).is_none());
    let weight = 2.5;
    let direct = |o: &[f32]| -> f64 {
        let mut s = 0f64;
        for &(a, b) in &pairs {
            for ch in 0..c {
                let (i, j) = (a * c + ch, b * c + ch);
                let e = (o[i] - target[i]) - (o[j] - target[j]);
                s += (weight * e.abs() / (0.5 * (target[i].abs() + target[j].abs()) + 0.01)) as f64;
            }
        }
        s / o.len() as f64
    };
    let mut d = vec![0.5f32; n * c];
    let term = pair_loss_gradient(&out, &target, c, &pairs, weight, &mut d);
    assert!(
        (term as f64 - direct(&out)).abs() < 1e-5,
        "{term} vs {}",
        direct(&out)
    );
    let h = 1e-3f32;
    for i in 0..n * c {
        let (mut up, mut dn) = (out.clone(), out.clone());
        up[i] += h;
        dn[i] -= h;
        let fd = (direct(&up) - direct(&dn)) / (2.0 * h as f64);
        // The gradient is added to what d held (0.5).
        let g = d[i] as f64 - 0.5;
        assert!((g - fd).abs() < 1e-3, "value {i}: {g} vs {fd}");
    }
}

/// The interpolated term of a surface bake against its definition computed
/// directly, and its gradient against central differences of it: at step
/// 1e-3 on blends kept 0.05 away from their targets (the |·| kink), the
/// term is linear over the step, so the f32 rounding of a few products
/// (~1e-6) bounds the difference.
#[test]
fn interpolated_loss_gradient_is_the_terms_derivative() {
    use nbf_train::dense::interpolated_loss_gradient;
    let mut rng = Rng::new(11);
    let (samples, c) = (5, 3);
    let target = values(&mut rng, samples * c, 1.0);
    let mut out = values(&mut rng, 3 * samples * c, 1.0);
    let weights: Vec<[f32; 3]> = (0..samples)
        .map(|_| {
            let (a, b) = (rng.f(), rng.f());
            let s = a.sqrt();
            [1.0 - s, s * (1.0 - b), s * b]
        })
        .collect();
    let blend = |o: &[f32], j: usize, ch: usize| -> f32 {
        (0..3)
            .map(|i| weights[j][i] * o[(3 * j + i) * c + ch])
            .sum()
    };
    // Away from the kinks: move a corner until each blend is 0.05 off.
    for j in 0..samples {
        for ch in 0..c {
            while (blend(&out, j, ch) - target[j * c + ch]).abs() < 0.05 {
                out[(3 * j) * c + ch] += 0.1;
            }
        }
    }
    let weight = 1.5;
    let direct = |o: &[f32]| -> f64 {
        let mut s = 0f64;
        for j in 0..samples {
            for ch in 0..c {
                let t = target[j * c + ch];
                s += (weight * (blend(o, j, ch) - t).abs() / (t.abs() + 0.01)) as f64;
            }
        }
        s / (samples * c) as f64
    };
    let mut d = vec![9.0f32; out.len()];
    let term = interpolated_loss_gradient(&out, &weights, &target, c, weight, &mut d);
    assert!(
        (term as f64 - direct(&out)).abs() < 1e-5,
        "{term} vs {}",
        direct(&out)
    );
    let h = 1e-3f32;
    for i in 0..out.len() {
        let (mut up, mut dn) = (out.clone(), out.clone());
        up[i] += h;
        dn[i] -= h;
        let fd = (direct(&up) - direct(&dn)) / (2.0 * h as f64);
        // Written, not added: the 9.0 that d held is gone.
        assert!(
            (d[i] as f64 - fd).abs() < 1e-3,
            "value {i}: {} vs {fd}",
            d[i]
        );
    }
}
