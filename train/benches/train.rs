//! Training steps on the CPU (feature `train`), all in one run: each MLP
//! head at the shapes its stage trains with, through candle's autograd and
//! through the graph-free `DenseTrainer`, and the joint stage (encoder,
//! decoder and DPI head) through candle and through the graph-free
//! `JointTrainer` (and the shared stage, a TPI head beside, graph-free),
//! the bake's encoder tail (the encoder's last layer) through the patch
//! path and the gathered path, and a step of the surface bake's latent
//! refinement through the full backward and the input-only one. Prints
//! steps/s, the median time of forward, backward and update per step, and
//! the ratios.
//!
//! Run: `cargo bench --features train --bench train` (NBF_BENCH_STEPS sets
//! the timed steps per row, default 20; the candle joint stage times a
//! quarter; NBF_BENCH_ONLY=joint runs the rows whose name holds it).

use std::time::Instant;

use candle_core::{Device, Tensor};
use nbf::nn::{MlpSpec, MlpWeights, NetSpec};
use nbf_train::TrainMlp;
use nbf_train::data::{Rng, procedural_lights};
use nbf_train::dense::{DenseInput, DenseLoss, DenseTrainer};
use nbf_train::joint::JointTrainer;
use nbf_train::model::{l1, relative_l1};
use nbf_train::product::{App, ProductModel, losses, make_batch};
use nbf_train::run::Pairs;
use nbf_train::trainer::AdamW;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Median milliseconds of (forward, backward, update) and of the whole step.
#[derive(Clone, Copy)]
struct Split {
    fwd: f64,
    bwd: f64,
    upd: f64,
    step: f64,
}

fn timed(steps: usize, mut f: impl FnMut() -> (f64, f64, f64)) -> Split {
    for _ in 0..3 {
        f();
    }
    let (mut a, mut b, mut c, mut t) = (vec![], vec![], vec![], vec![]);
    for _ in 0..steps {
        let (x, y, z) = f();
        a.push(x);
        b.push(y);
        c.push(z);
        t.push(x + y + z);
    }
    Split {
        fwd: median(a),
        bwd: median(b),
        upd: median(c),
        step: median(t),
    }
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// One head's shape: `distinct` light rows for the first-layer split (None:
/// full rows, as the second stage and the rotation net train).
struct Case {
    name: &'static str,
    spec: MlpSpec,
    batch: usize,
    distinct: Option<usize>,
    loss: DenseLoss,
}

fn candle_head(c: &Case, steps: usize) -> Split {
    let dev = Device::Cpu;
    let mut rng = Rng::new(1);
    let w = MlpWeights::random(&c.spec, 1);
    let net = TrainMlp::from_weights(&c.spec, &w, &dev).unwrap();
    let vars = net.vars();
    let mut opt = AdamW::new(&vars, 1e-4).unwrap();
    let k = c.spec.input_width();
    let k0 = c.spec.inputs[0];
    let n = c.batch;
    let vals = |rng: &mut Rng, len: usize, shape: (usize, usize)| {
        let v: Vec<f32> = (0..len).map(|_| rng.range(-1.0, 1.0)).collect();
        Tensor::from_vec(v, shape, &dev).unwrap()
    };
    let y = vals(&mut rng, n * c.spec.output, (n, c.spec.output));
    let (first, pick, rest) = match c.distinct {
        Some(u) => (
            Some(vals(&mut rng, u * k0, (u, k0))),
            Some(
                Tensor::from_vec(
                    (0..n).map(|_| rng.below(u) as u32).collect::<Vec<_>>(),
                    n,
                    &dev,
                )
                .unwrap(),
            ),
            vals(&mut rng, n * (k - k0), (n, k - k0)),
        ),
        None => (None, None, vals(&mut rng, n * k, (n, k))),
    };
    timed(steps, || {
        let t = Instant::now();
        let out = match (&first, &pick) {
            (Some(f), Some(p)) => net.forward_split(f, p, &rest).unwrap(),
            _ => net.forward(&rest).unwrap(),
        };
        let loss = match c.loss {
            DenseLoss::L1 => l1(&out, &y).unwrap(),
            _ => relative_l1(&out, &y).unwrap(),
        };
        let _ = loss.to_scalar::<f32>().unwrap();
        let f = ms(t);
        let t = Instant::now();
        let g = loss.backward().unwrap();
        let b = ms(t);
        let t = Instant::now();
        opt.update(&vars, &g).unwrap();
        (f, b, ms(t))
    })
}

fn dense_head(c: &Case, steps: usize) -> Split {
    let mut rng = Rng::new(1);
    let w = MlpWeights::random(&c.spec, 1);
    let mut net = DenseTrainer::from_weights(&c.spec, &w, 1e-4).unwrap();
    let k = c.spec.input_width();
    let k0 = c.spec.inputs[0];
    let n = c.batch;
    let vals = |rng: &mut Rng, len: usize| -> Vec<f32> {
        (0..len).map(|_| rng.range(-1.0, 1.0)).collect()
    };
    let y = vals(&mut rng, n * c.spec.output);
    let (first, pick, rest) = match c.distinct {
        Some(u) => (
            vals(&mut rng, u * k0),
            (0..n).map(|_| rng.below(u) as u32).collect::<Vec<_>>(),
            vals(&mut rng, n * (k - k0)),
        ),
        None => (Vec::new(), Vec::new(), vals(&mut rng, n * k)),
    };
    let x = match c.distinct {
        Some(_) => DenseInput::Split {
            first: &first,
            pick: &pick,
            rest: &rest,
        },
        None => DenseInput::Rows(&rest),
    };
    timed(steps, || {
        let t = Instant::now();
        net.forward(x).unwrap();
        let f = ms(t);
        let t = Instant::now();
        net.backward(x, &y, c.loss).unwrap();
        let b = ms(t);
        let t = Instant::now();
        net.update();
        (f, b, ms(t))
    })
}

fn joint(steps: usize) -> Split {
    let dev = Device::Cpu;
    // The joint stage trains the head without light features (as `nbf train`).
    let spec = NetSpec::default().with_light_sh(0);
    let m = ProductModel::new(&spec, App::Dpi, 1, &dev).unwrap();
    let vars = m.vars();
    let mut opt = AdamW::new(&vars, 1e-4).unwrap();
    let mut rng = Rng::new(2);
    let n = spec.encoder.map_size;
    // Timing does not depend on the maps' content: procedural lights stand
    // in for the transports too. The recipe's shape: 8 lights × 8 pixels,
    // every pair a sample.
    let lights = procedural_lights(&mut rng, 16, n);
    let transports = procedural_lights(&mut rng, 16, n);
    let per_pixel: [&[_]; 1] = [&transports];
    timed(steps, || {
        let t = Instant::now();
        let li: Vec<usize> = (0..8).map(|_| rng.below(16)).collect();
        let pi: Vec<usize> = (0..8).map(|_| rng.below(16)).collect();
        let b = make_batch(&lights, &per_pixel, &li, &pi, Pairs::All, &dev).unwrap();
        let (loss, _, _) = losses(&m, &b).unwrap();
        let _ = loss.to_scalar::<f32>().unwrap();
        let f = ms(t);
        let t = Instant::now();
        let g = loss.backward().unwrap();
        let bw = ms(t);
        let t = Instant::now();
        opt.update(&vars, &g).unwrap();
        (f, bw, ms(t))
    })
}

/// The graph-free joint stage; `shared`: with the TPI head beside the DPI
/// head (`nbf train --with-tpi`), 8 lights and 8 pixels' three maps a step.
fn joint_dense(steps: usize, shared: bool) -> Split {
    let dev = Device::Cpu;
    // The joint stage trains the head without light features (as `nbf train`).
    let spec = NetSpec::default().with_light_sh(0);
    let m = ProductModel::new(&spec, App::Dpi, 1, &dev).unwrap();
    let mut t = JointTrainer::from_model(&m, 1e-4).unwrap();
    if shared {
        t.add_tpi_head(&MlpWeights::random(&spec.tpi, 4), 1e-4)
            .unwrap();
    }
    let mut rng = Rng::new(2);
    let n = spec.encoder.map_size;
    let lights = procedural_lights(&mut rng, 16, n);
    let kinds = if shared { 3 } else { 1 };
    let maps: Vec<_> = (0..kinds)
        .map(|_| procedural_lights(&mut rng, 16, n))
        .collect();
    let per_pixel: Vec<&[_]> = maps.iter().map(|v| &v[..]).collect();
    timed(steps, || {
        let t0 = Instant::now();
        let li: Vec<usize> = (0..8).map(|_| rng.below(16)).collect();
        let pi: Vec<usize> = (0..8).map(|_| rng.below(16)).collect();
        let b = make_batch(&lights, &per_pixel, &li, &pi, Pairs::All, &dev).unwrap();
        t.forward(&b).unwrap();
        let f = ms(t0);
        let t0 = Instant::now();
        t.backward().unwrap();
        let bw = ms(t0);
        let t0 = Instant::now();
        t.update();
        (f, bw, ms(t0))
    })
}

/// The encoder's last layer as the bake's encoder tail trains it: 128 maps
/// of the front's features drawn from a pool, through the patch gather and
/// `gemm` (the batch copied out first, as a caller of `forward` must) or
/// through the gathered path that reads them in place.
fn encoder_tail(steps: usize, gathered: bool) -> Split {
    use nbf::nn::{ConvNetSpec, ConvWeights};
    use nbf_train::dense_conv::DenseConvNet;
    let spec = NetSpec::default();
    let last = spec.encoder.layers.len() - 1;
    let tail = ConvNetSpec {
        name: "encoder tail",
        map_size: spec.encoder.sizes()[last],
        layers: spec.encoder.layers[last..].to_vec(),
    };
    let l = tail.layers[0];
    let mut rng = Rng::new(3);
    let w = ConvWeights {
        layers: vec![(
            (0..l.cout * l.cin * l.kernel * l.kernel)
                .map(|_| rng.range(-0.05, 0.05))
                .collect(),
            vec![0.0; l.cout],
        )],
    };
    let mut net = DenseConvNet::from_weights(&tail, &w, 1e-3).unwrap();
    let wi = net.input_width();
    let pool = 1024;
    let features: Vec<f32> = (0..pool * wi).map(|_| rng.range(0.0, 1.0)).collect();
    let mut batch = Vec::new();
    timed(steps, || {
        let maps: Vec<usize> = (0..128).map(|_| rng.below(pool)).collect();
        let t0 = Instant::now();
        let n = if gathered {
            net.forward_gathered(&features, &maps).unwrap().len()
        } else {
            batch.clear();
            for &m in &maps {
                batch.extend_from_slice(&features[m * wi..(m + 1) * wi]);
            }
            net.forward(&batch).unwrap().len()
        };
        let f = ms(t0);
        let d = vec![1e-3f32; n];
        let t0 = Instant::now();
        if gathered {
            net.backward_gathered(&features, &d).unwrap();
        } else {
            net.backward_from(&d, false).unwrap();
        }
        let bw = ms(t0);
        let t0 = Instant::now();
        net.update();
        (f, bw, ms(t0))
    })
}

/// A refinement step on one chunk as `nbf_train::refine` runs it (32
/// points × 12 of 48 angles through the DPI head, one thread): the full
/// backward and the input gradient after it, or the input-only backward.
fn refine_step(steps: usize, input_only: bool) -> Split {
    let spec = NetSpec::default().dpi;
    let mut rng = Rng::new(3);
    let w = MlpWeights::random(&spec, 3);
    let mut net = DenseTrainer::from_weights(&spec, &w, 0.0)
        .unwrap()
        .single_threaded();
    let (n, u) = (32 * 12, 48);
    let k0 = spec.inputs[0];
    let kr = spec.input_width() - k0;
    let mut vals = |len: usize| -> Vec<f32> { (0..len).map(|_| rng.range(-1.0, 1.0)).collect() };
    let (first, rest, d_out) = (vals(u * k0), vals(n * kr), vals(n * 3));
    let pick: Vec<u32> = (0..n).map(|i| (i % u) as u32).collect();
    let x = DenseInput::Split {
        first: &first,
        pick: &pick,
        rest: &rest,
    };
    let (mut d_first, mut d_rest) = (Vec::new(), Vec::new());
    timed(steps, || {
        let t = Instant::now();
        net.forward(x).unwrap();
        let f = ms(t);
        let t = Instant::now();
        if input_only {
            net.rest_gradient(x, &d_out, &mut d_rest).unwrap();
        } else {
            net.backward_from(x, &d_out).unwrap();
            net.input_gradient(x, &mut d_first, &mut d_rest).unwrap();
        }
        (f, ms(t), 0.0)
    })
}

fn row(name: &str, path: &str, s: Split) {
    println!(
        "{name:<28} {path:<8} {:>9.1} {:>9.2} {:>9.2} {:>9.2} {:>9.2}",
        1e3 / s.step,
        s.step,
        s.fwd,
        s.bwd,
        s.upd
    );
}

fn main() {
    let steps: usize = std::env::var("NBF_BENCH_STEPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20);
    let spec = NetSpec::default();
    let cases = [
        Case {
            name: "dpi bake (split, 1024)",
            spec: spec.dpi.clone(),
            batch: 1024,
            distinct: Some(24),
            loss: DenseLoss::Relative,
        },
        Case {
            name: "tpi bake (split, 1024)",
            spec: spec.tpi.clone(),
            batch: 1024,
            distinct: Some(24),
            loss: DenseLoss::Relative,
        },
        Case {
            name: "dpi/tpi head stage (512)",
            spec: spec.dpi.clone(),
            batch: 512,
            distinct: None,
            loss: DenseLoss::Relative,
        },
        Case {
            name: "rotation (16)",
            spec: spec.rotation.clone(),
            batch: 16,
            distinct: None,
            loss: DenseLoss::L1,
        },
    ];
    println!(
        "threads {} (RAYON_NUM_THREADS), median of {steps} steps",
        rayon::current_num_threads()
    );
    println!(
        "{:<28} {:<8} {:>9} {:>9} {:>9} {:>9} {:>9}",
        "stage (batch)", "path", "steps/s", "step ms", "fwd ms", "bwd ms", "upd ms"
    );
    // NBF_BENCH_ONLY=joint (a part of a stage's name) runs only those rows.
    let only = std::env::var("NBF_BENCH_ONLY").unwrap_or_default();
    for c in cases.iter().filter(|c| c.name.contains(only.as_str())) {
        let a = candle_head(c, steps);
        let b = dense_head(c, steps);
        row(c.name, "candle", a);
        row(c.name, "dense", b);
        println!("{:<28} dense / candle: {:.2}x steps/s", "", a.step / b.step);
    }
    if "encoder tail (128 maps)".contains(only.as_str()) {
        let a = encoder_tail(steps, false);
        let b = encoder_tail(steps, true);
        row("encoder tail (128 maps)", "patch", a);
        row("encoder tail (128 maps)", "gathered", b);
        println!(
            "{:<28} gathered / patch: {:.2}x steps/s",
            "",
            a.step / b.step
        );
    }
    if "latent refinement (384 rows)".contains(only.as_str()) {
        let a = refine_step(steps, false);
        let b = refine_step(steps, true);
        row("latent refinement (384 rows)", "full", a);
        row("latent refinement (384 rows)", "inputs", b);
        println!("{:<28} inputs / full: {:.2}x steps/s", "", a.step / b.step);
    }
    if !"joint E+D+dpi".contains(only.as_str()) {
        return;
    }
    let a = joint((steps / 4).max(3));
    let b = joint_dense(steps, false);
    row("joint E+D+dpi (8x8 pairs)", "candle", a);
    row("joint E+D+dpi (8x8 pairs)", "dense", b);
    println!("{:<28} dense / candle: {:.2}x steps/s", "", a.step / b.step);
    let c = joint_dense(steps, true);
    row("shared E+D+dpi+tpi (8x8)", "dense", c);
    println!(
        "{:<28} shared / joint: {:.2}x step time",
        "",
        c.step / b.step
    );
}
