//! The graph-free joint stage (encoder, decoder, head; feature `train`)
//! against the candle graph of the same stage and its AdamW: the same
//! losses, the same gradient of every parameter, the same parameters after
//! steps, for DPI and TPI heads on a small odd-channel spec and for the
//! shared stage (both heads on one encoder); its checkpoint resumes in the
//! candle layout.

use candle_core::Device;
use nbf::nn::MlpWeights;
use nbf::sphere::octahedral::SphericalMap;
use nbf_train::TrainMlp;
use nbf_train::data::Rng;
use nbf_train::joint::JointTrainer;
use nbf_train::product::{App, ProductModel, losses, make_batch, shared_losses};
use nbf_train::run::Pairs;
use nbf_train::trainer::{AdamW, load_checkpoint, small_spec};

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

/// Random non-negative maps with a few bright texels (lights) or values in
/// [0, 1] (per-pixel maps).
fn maps(rng: &mut Rng, k: usize, n: usize, bright: bool) -> Vec<SphericalMap> {
    (0..k)
        .map(|_| {
            let mut m = SphericalMap::zeros(n);
            for t in m.rgb.iter_mut() {
                for v in t.iter_mut() {
                    *v = rng.range(0.0, 1.0);
                    if bright && rng.range(0.0, 1.0) < 0.02 {
                        *v *= 40.0;
                    }
                }
            }
            m
        })
        .collect()
}

// f32 on both sides; only the summation order differs (gemm's blocking and
// our per-map scatters against candle's gather/scatter and matmul). The
// weight gradients of the first conv layer sum over every texel of every
// map (thousands of sign-mixed terms), so the slack is 1e-3 of the largest
// entry, far below a real error (a wrong tap, a transposed kernel or a
// missing gradient path moves entries by O(1) of the largest).
const TOL: f32 = 1e-3;

/// The losses against candle's: f32 sums in another order, 1e-4 relative.
fn assert_losses(got: &[f32], want: &[f32], what: &str) {
    for (g, w) in got.iter().zip(want) {
        assert!(
            (g - w).abs() <= 1e-4 * w.abs().max(1e-3),
            "{what}: loss {g} vs candle {w}"
        );
    }
}

/// The trainer's gradients in candle's parameter order: encoder, decoder,
/// head (then the shared stage's TPI head); w then b per layer.
fn trainer_gradients(t: &JointTrainer) -> Vec<&[f32]> {
    t.encoder
        .gradients()
        .iter()
        .chain(t.decoder.gradients())
        .chain(t.net.gradients())
        .chain(t.tpi.iter().flat_map(|h| h.net.gradients()))
        .flat_map(|(w, b)| [&w[..], &b[..]])
        .collect()
}

/// Every parameter's gradient (`ours`, in `vars`' order) against candle's.
fn assert_gradients(
    vars: &[candle_core::Var],
    grads: &candle_core::backprop::GradStore,
    ours: &[&[f32]],
    what: &str,
) {
    assert_eq!(ours.len(), vars.len());
    for (i, (v, g)) in vars.iter().zip(ours).enumerate() {
        let want: Vec<f32> = grads
            .get(v.as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let d = rel_dist(g, &want);
        assert!(d <= TOL, "{what}: parameter {i}: gradient off by {d}");
    }
}

/// The same parameters, to `TOL`.
fn assert_same_params(a: &[candle_core::Var], b: &[candle_core::Var], what: &str) {
    assert_eq!(a.len(), b.len());
    for (i, (a, b)) in a.iter().zip(b).enumerate() {
        let a: Vec<f32> = a.as_tensor().flatten_all().unwrap().to_vec1().unwrap();
        let b: Vec<f32> = b.as_tensor().flatten_all().unwrap().to_vec1().unwrap();
        let d = rel_dist(&a, &b);
        assert!(d <= TOL, "{what}: parameter {i} off by {d}");
    }
}

/// The small spec on 16×16 maps with odd channel counts in the hidden conv
/// layers as well (5 and 7).
fn odd_spec() -> nbf::nn::NetSpec {
    let mut spec = small_spec(16, 5);
    spec.encoder.layers[1].cout = 7;
    spec.encoder.layers[2].cin = 7;
    spec.decoder.layers[0].cout = 7;
    spec.decoder.layers[1].cin = 7;
    spec
}

fn check(head: App, batch: usize, pairs: Pairs, seed: u64) {
    let dev = Device::Cpu;
    let spec = odd_spec();
    let mut rng = Rng::new(seed);
    let lights = maps(&mut rng, 6, 16, true);
    let pp: Vec<Vec<SphericalMap>> = (0..head.kinds().len())
        .map(|_| maps(&mut rng, 5, 16, false))
        .collect();
    let pp_refs: Vec<&[SphericalMap]> = pp.iter().map(|v| &v[..]).collect();
    let model = ProductModel::new(&spec, head, seed, &dev).unwrap();
    let vars = model.vars();
    let mut opt = AdamW::new(&vars, 2e-3).unwrap();
    let mut ours = JointTrainer::from_model(&model, 2e-3).unwrap();
    for step in 0..3 {
        let li: Vec<usize> = (0..batch).map(|_| rng.below(lights.len())).collect();
        let pi: Vec<usize> = (0..batch).map(|_| rng.below(5)).collect();
        let b = make_batch(&lights, &pp_refs, &li, &pi, pairs, &dev).unwrap();
        let (total, l_ed, l_head) = losses(&model, &b).unwrap();
        let grads = total.backward().unwrap();
        let got = ours.forward(&b).unwrap();
        ours.backward().unwrap();
        let want = [
            total.to_scalar::<f32>().unwrap(),
            l_ed.to_scalar::<f32>().unwrap(),
            l_head.to_scalar::<f32>().unwrap(),
        ];
        let what = format!("{head:?} step {step}");
        assert_losses(&[got.total, got.l_ed, got.l_head], &want, &what);
        assert_gradients(&vars, &grads, &trainer_gradients(&ours), &what);
        opt.update(&vars, &grads).unwrap();
        ours.update();
    }
    // After the steps, the same parameters.
    let after = ours.to_model().unwrap();
    assert_same_params(&after.vars(), &vars, &format!("{head:?} after 3 steps"));
}

#[test]
fn joint_dpi_matches_candle() {
    check(App::Dpi, 3, Pairs::All, 11);
}

#[test]
fn joint_tpi_matches_candle() {
    check(App::Tpi, 3, Pairs::All, 12);
}

#[test]
fn joint_diagonal_pairs_match_candle() {
    check(App::Dpi, 4, Pairs::Diagonal, 13);
}

/// The shared stage (a TPI head beside the DPI head, the encoder on
/// transport, visibility and BRDF maps) against its candle graph
/// ([`shared_losses`]): losses, every gradient, parameters after steps.
#[test]
fn shared_stage_matches_candle() {
    let dev = Device::Cpu;
    let spec = odd_spec();
    let seed = 21;
    let mut rng = Rng::new(seed);
    let lights = maps(&mut rng, 6, 16, true);
    let pp: Vec<Vec<SphericalMap>> = (0..3).map(|_| maps(&mut rng, 5, 16, false)).collect();
    let pp_refs: Vec<&[SphericalMap]> = pp.iter().map(|v| &v[..]).collect();
    let model = ProductModel::new(&spec, App::Dpi, seed, &dev).unwrap();
    let tpi_w = MlpWeights::random(&spec.tpi, seed + 3);
    let tpi = TrainMlp::from_weights(&spec.tpi, &tpi_w, &dev).unwrap();
    let mut vars = model.vars();
    vars.extend(tpi.vars());
    let mut opt = AdamW::new(&vars, 2e-3).unwrap();
    let mut ours = JointTrainer::from_model(&model, 2e-3).unwrap();
    ours.add_tpi_head(&tpi_w, 2e-3).unwrap();
    // A DPI batch (one per-pixel list) is refused by the shared stage.
    let dpi_only = make_batch(&lights, &pp_refs[..1], &[0], &[0], Pairs::All, &dev).unwrap();
    assert!(ours.forward(&dpi_only).is_err());
    for step in 0..3 {
        let li: Vec<usize> = (0..3).map(|_| rng.below(lights.len())).collect();
        let pi: Vec<usize> = (0..3).map(|_| rng.below(5)).collect();
        let b = make_batch(&lights, &pp_refs, &li, &pi, Pairs::All, &dev).unwrap();
        let (total, l_ed, l_dpi, l_tpi) = shared_losses(&model, &tpi, &b).unwrap();
        let grads = total.backward().unwrap();
        let got = ours.forward(&b).unwrap();
        ours.backward().unwrap();
        let want = [total, l_ed, l_dpi, l_tpi].map(|t| t.to_scalar::<f32>().unwrap());
        let what = format!("shared step {step}");
        assert_losses(&[got.total, got.l_ed, got.l_head, got.l_tpi], &want, &what);
        assert!(got.l_tpi > 0.0);
        assert_gradients(&vars, &grads, &trainer_gradients(&ours), &what);
        opt.update(&vars, &grads).unwrap();
        ours.update();
    }
    // After the steps, the same parameters: encoder, decoder, DPI head, then
    // the TPI head.
    let mut after = ours.to_model().unwrap().vars();
    let side = ours.tpi.as_ref().unwrap().net.export();
    after.extend(
        TrainMlp::from_weights(&spec.tpi, &side, &dev)
            .unwrap()
            .vars(),
    );
    assert_same_params(&after, &vars, "shared after 3 steps");
}

/// The shared stage's checkpoint: saved and loaded with the TPI head's
/// parameters, moments and own step; a DPI stage's checkpoint loads into a
/// shared trainer and leaves its TPI head as it was, at step 0.
#[test]
fn shared_checkpoint_resumes_and_continues_a_dpi_stage() {
    let dev = Device::Cpu;
    let spec = small_spec(16, 4);
    let mut rng = Rng::new(8);
    let lights = maps(&mut rng, 4, 16, true);
    let pp: Vec<Vec<SphericalMap>> = (0..3).map(|_| maps(&mut rng, 4, 16, false)).collect();
    let all: Vec<&[SphericalMap]> = pp.iter().map(|v| &v[..]).collect();
    let model = ProductModel::new(&spec, App::Dpi, 3, &dev).unwrap();
    let tpi_w = MlpWeights::random(&spec.tpi, 6);
    let dir = std::env::temp_dir().join(format!("nbf-shared-ckpt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();

    // Two DPI steps, saved; loaded into a shared trainer.
    let mut dpi = JointTrainer::from_model(&model, 1e-3).unwrap();
    for _ in 0..2 {
        let b = make_batch(&lights, &all[..1], &[0, 1], &[2, 3], Pairs::All, &dev).unwrap();
        dpi.train_step(&b).unwrap();
    }
    let dpi_path = dir.join("dpi.safetensors");
    dpi.save(&dpi_path, 77).unwrap();
    let mut shared = JointTrainer::from_model(&model, 1e-3).unwrap();
    shared.add_tpi_head(&tpi_w, 1e-3).unwrap();
    assert_eq!(shared.load(&dpi_path).unwrap(), 77);
    assert_eq!(shared.step(), 2);
    assert_eq!(shared.tpi.as_ref().unwrap().net.step, 0);
    assert_eq!(
        shared.tpi.as_ref().unwrap().net.export().layers,
        tpi_w.layers
    );
    assert_eq!(shared.encoder.export().layers, dpi.encoder.export().layers);

    // A shared step, saved; a fresh shared trainer resumes bit for bit.
    let b = make_batch(&lights, &all, &[1, 2], &[0, 3], Pairs::All, &dev).unwrap();
    shared.train_step(&b).unwrap();
    let path = dir.join("shared.safetensors");
    shared.save(&path, 78).unwrap();
    let mut back = JointTrainer::from_model(&model, 1e-3).unwrap();
    back.add_tpi_head(&MlpWeights::random(&spec.tpi, 99), 1e-3)
        .unwrap();
    assert_eq!(back.load(&path).unwrap(), 78);
    assert_eq!(back.step(), 3);
    assert_eq!(back.tpi.as_ref().unwrap().net.step, 1);
    let b = make_batch(&lights, &all, &[3, 0], &[1, 2], Pairs::All, &dev).unwrap();
    let l1 = shared.train_step(&b).unwrap();
    let l2 = back.train_step(&b).unwrap();
    assert_eq!(l1, l2);
    assert_eq!(
        shared.tpi.as_ref().unwrap().net.export().layers,
        back.tpi.as_ref().unwrap().net.export().layers
    );
    // A shared checkpoint does not load into a DPI-only trainer's state
    // count by mistake: its fourth state number is refused there.
    let mut plain = JointTrainer::from_model(&model, 1e-3).unwrap();
    assert!(plain.load(&path).is_err());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn joint_checkpoint_resumes_in_the_candle_layout() {
    let dev = Device::Cpu;
    let spec = small_spec(16, 4);
    let mut rng = Rng::new(5);
    let lights = maps(&mut rng, 4, 16, true);
    let pp = [maps(&mut rng, 4, 16, false)];
    let pp_refs: Vec<&[SphericalMap]> = pp.iter().map(|v| &v[..]).collect();
    let model = ProductModel::new(&spec, App::Dpi, 3, &dev).unwrap();
    let mut ours = JointTrainer::from_model(&model, 1e-3).unwrap();
    for _ in 0..2 {
        let b = make_batch(&lights, &pp_refs, &[0, 1], &[2, 3], Pairs::All, &dev).unwrap();
        ours.train_step(&b).unwrap();
    }
    let dir = std::env::temp_dir().join(format!("nbf-joint-ckpt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("checkpoint.safetensors");
    ours.save(&path, 0xDEAD_BEEF_0123).unwrap();
    // The candle stage reads it: the same parameters, step and RNG state.
    let fresh = ProductModel::new(&spec, App::Dpi, 99, &dev).unwrap();
    let mut opt = AdamW::new(&fresh.vars(), 1e-3).unwrap();
    let state = load_checkpoint(&path, &fresh, &mut opt).unwrap();
    assert_eq!(state, 0xDEAD_BEEF_0123);
    assert_eq!(opt.step, 2);
    let exported = ours.to_model().unwrap();
    for (a, b) in fresh.vars().iter().zip(exported.vars()) {
        let a: Vec<f32> = a.as_tensor().flatten_all().unwrap().to_vec1().unwrap();
        let b: Vec<f32> = b.as_tensor().flatten_all().unwrap().to_vec1().unwrap();
        assert_eq!(a, b);
    }
    // And the dense stage reads it back with the moments: the next step is
    // the one the saving trainer takes.
    let mut back = JointTrainer::from_model(&fresh, 1e-3).unwrap();
    assert_eq!(back.load(&path).unwrap(), 0xDEAD_BEEF_0123);
    assert_eq!(back.step(), 2);
    let b = make_batch(&lights, &pp_refs, &[3, 0], &[1, 1], Pairs::All, &dev).unwrap();
    let l1 = ours.train_step(&b).unwrap();
    let l2 = back.train_step(&b).unwrap();
    assert_eq!(l1, l2);
    let (p1, p2) = (ours.encoder.export(), back.encoder.export());
    assert_eq!(p1.layers, p2.layers);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The gathered one-layer path (maps read in place, as the bake's encoder
/// tail runs) against the patch-and-gemm path on the same maps copied into
/// one batch: the same outputs and gradients, for wrapped and zero-padded
/// odd shapes, maps repeated and out of order.
#[test]
fn gathered_conv_matches_the_patch_path() {
    use nbf::nn::{Activation, ConvNetSpec, ConvShape, ConvWeights, Padding};
    use nbf_train::dense_conv::DenseConvNet;
    let mut rng = Rng::new(17);
    for (padding, kernel, stride, pad, act) in [
        (Padding::Wrap, 4, 2, 1, Activation::None),
        (Padding::Zero, 3, 2, 1, Activation::LeakyRelu(0.1)),
        (Padding::Wrap, 3, 1, 1, Activation::Relu),
    ] {
        let (h, cin) = (10, 21);
        let cout = 3;
        // The encoder's last layer (plain, no μ-law, 3 outputs), reshaped.
        let last = *nbf::nn::NetSpec::default().encoder.layers.last().unwrap();
        let mut shape: ConvShape = last;
        (shape.cin, shape.cout, shape.kernel, shape.stride) = (cin, cout, kernel, stride);
        (shape.pad, shape.padding, shape.act) = (pad, padding, act);
        let spec = ConvNetSpec {
            name: "odd tail",
            map_size: h,
            layers: vec![shape],
        };
        let w = ConvWeights {
            layers: vec![(
                (0..cout * cin * kernel * kernel)
                    .map(|_| rng.range(-0.5, 0.5))
                    .collect(),
                (0..cout).map(|_| rng.range(-0.2, 0.2)).collect(),
            )],
        };
        let mut patch = DenseConvNet::from_weights(&spec, &w, 1e-3).unwrap();
        let mut gathered = DenseConvNet::from_weights(&spec, &w, 1e-3).unwrap();
        let wi = patch.input_width();
        let source: Vec<f32> = (0..7 * wi).map(|_| rng.range(-1.0, 1.0)).collect();
        let picks = [5usize, 0, 3, 3, 6, 1];
        let batch: Vec<f32> = picks
            .iter()
            .flat_map(|&m| source[m * wi..(m + 1) * wi].iter().copied())
            .collect();
        let y_ref = patch.forward(&batch).unwrap().to_vec();
        let y = gathered.forward_gathered(&source, &picks).unwrap().to_vec();
        // fp32 sums of 21·K² terms in another order: a few ulps of the
        // largest output, far below any indexing error (a whole term).
        assert!(rel_dist(&y, &y_ref) < 1e-5, "{padding:?} forward");
        let d: Vec<f32> = (0..y.len()).map(|_| rng.range(-1.0, 1.0)).collect();
        patch.backward_from(&d, false).unwrap();
        gathered.backward_gathered(&source, &d).unwrap();
        for ((gw, gb), (rw, rb)) in gathered.gradients().iter().zip(patch.gradients()) {
            // Sums over 6 maps × out² texels in another order.
            assert!(rel_dist(gw, rw) < 1e-5, "{padding:?} weight gradient");
            assert!(rel_dist(gb, rb) < 1e-5, "{padding:?} bias gradient");
        }
        // A patch backward after a gathered forward would read stale input.
        assert!(gathered.backward_from(&d, false).is_err());
        assert!(gathered.forward_gathered(&source, &[7]).is_err());
    }
}

/// The pooled energy term is wired into the stage: the other losses are
/// unchanged, the total gains weight × the term, the head's gradients are
/// untouched (the term reads the decoder's maps only) and the decoder's
/// move. Its own gradient is checked against finite differences in the
/// library's unit test.
#[test]
fn joint_energy_term_reaches_the_decoder_only() {
    let dev = Device::Cpu;
    let spec = small_spec(16, 5);
    let mut rng = Rng::new(9);
    let lights = maps(&mut rng, 4, 16, true);
    let pp = [maps(&mut rng, 4, 16, false)];
    let pp_refs: Vec<&[SphericalMap]> = pp.iter().map(|v| &v[..]).collect();
    let model = ProductModel::new(&spec, App::Dpi, 9, &dev).unwrap();
    let b = make_batch(&lights, &pp_refs, &[0, 1, 2], &[1, 2, 3], Pairs::All, &dev).unwrap();
    let run = |w: f32| {
        let mut t = JointTrainer::from_model(&model, 1e-3).unwrap();
        t.energy = w;
        let l = t.forward(&b).unwrap();
        t.backward().unwrap();
        let flat = |g: &[(Vec<f32>, Vec<f32>)]| -> Vec<f32> {
            g.iter()
                .flat_map(|(w, b)| w.iter().chain(b))
                .copied()
                .collect()
        };
        (l, flat(t.net.gradients()), flat(t.decoder.gradients()))
    };
    let (off, head0, dec0) = run(0.0);
    let (on, head1, dec1) = run(0.5);
    assert_eq!(off.l_energy, 0.0);
    assert!(on.l_energy > 0.0);
    assert_eq!((off.l_ed, off.l_head), (on.l_ed, on.l_head));
    let want = 0.05 * on.l_ed + 0.5 * on.l_energy + on.l_head;
    assert!(
        (on.total - want).abs() <= 1e-6 * want,
        "{} vs {want}",
        on.total
    );
    assert_eq!(head0, head1);
    // A random decoder misses these maps' energy by O(1): its gradient
    // moves by far more than rounding.
    assert!(rel_dist(&dec1, &dec0) > 1e-2, "{}", rel_dist(&dec1, &dec0));
}

/// The stage's arithmetic does not depend on how rayon splits the work:
/// every reduction sums fixed chunks in a fixed order, so the same batches
/// give the same bits on one thread and on several (and therefore on reruns
/// of a recipe, whatever else shares the machine).
#[test]
fn joint_steps_are_the_same_bits_on_any_thread_count() {
    let dev = Device::Cpu;
    let spec = small_spec(32, 6);
    let mut rng = Rng::new(21);
    let lights = maps(&mut rng, 12, 32, true);
    let pp: Vec<Vec<SphericalMap>> = (0..3).map(|_| maps(&mut rng, 12, 32, false)).collect();
    let all: Vec<&[SphericalMap]> = pp.iter().map(|v| &v[..]).collect();
    let model = ProductModel::new(&spec, App::Dpi, 5, &dev).unwrap();
    let tpi_w = MlpWeights::random(&spec.tpi, 6);
    let li: Vec<usize> = (0..24).map(|i| (i * 5) % 12).collect();
    let pi: Vec<usize> = (0..24).map(|i| (i * 7 + 3) % 12).collect();
    let batch = make_batch(&lights, &all, &li, &pi, Pairs::All, &dev).unwrap();
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut t = JointTrainer::from_model(&model, 1e-3).unwrap();
            t.add_tpi_head(&tpi_w, 1e-3).unwrap();
            t.energy = 0.1;
            let losses: Vec<_> = (0..3).map(|_| t.train_step(&batch).unwrap()).collect();
            (
                losses,
                t.encoder.export().layers,
                t.decoder.export().layers,
                t.net.export().layers,
                t.tpi.as_ref().unwrap().net.export().layers,
            )
        })
    };
    let one = run(1);
    for threads in [2, 5] {
        let many = run(threads);
        assert_eq!(one.0, many.0, "losses on {threads} threads");
        assert!(one.1 == many.1, "encoder on {threads} threads");
        assert!(one.2 == many.2, "decoder on {threads} threads");
        assert!(one.3 == many.3, "DPI head on {threads} threads");
        assert!(one.4 == many.4, "TPI head on {threads} threads");
    }
}
