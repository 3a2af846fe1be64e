//! Per-point latent refinement (`nbf_train::refine`) and the input-only
//! backward it runs on (`DenseTrainer::rest_gradient`), on odd shapes.

use nbf::kernels::dense::Activation;
use nbf::nn::{MlpSpec, MlpWeights};
use nbf_train::data::Rng;
use nbf_train::dense::{DenseInput, DenseTrainer};
use nbf_train::refine::{RefineInputs, RefineSettings, refine_latents};

fn spec() -> MlpSpec {
    MlpSpec {
        name: "odd",
        inputs: vec![7, 5],
        light_sh: 0,
        hidden: vec![9, 6],
        output: 3,
        hidden_act: Activation::LeakyRelu(0.01),
        output_act: Activation::None,
    }
}

fn values(rng: &mut Rng, n: usize, lo: f32, hi: f32) -> Vec<f32> {
    (0..n).map(|_| rng.range(lo, hi)).collect()
}

/// `rest_gradient` is the derivative of Σ d_out · output with respect to
/// the per-row inputs: against the full backward's `input_gradient` (the
/// same products in another order: 1e-5 of the largest entry is rounding)
/// and against central differences (the network is piecewise linear, so
/// a step of 1e-2 that crosses no kink is exact up to f32 rounding of the
/// outputs, ~1e-5; 2e-3 leaves room for that and fails a wrong slope or a
/// missing layer by orders of magnitude).
#[test]
fn rest_gradient_is_the_derivative_at_the_rows() {
    let spec = spec();
    let mut rng = Rng::new(5);
    let w = MlpWeights::random(&spec, 5);
    let (n, u) = (11, 4);
    let first = values(&mut rng, u * 7, -1.0, 1.0);
    let pick: Vec<u32> = (0..n).map(|_| rng.below(u) as u32).collect();
    let rest = values(&mut rng, n * 5, -1.0, 1.0);
    let d_out = values(&mut rng, n * 3, -1.0, 1.0);
    let mut net = DenseTrainer::from_weights(&spec, &w, 0.0)
        .unwrap()
        .single_threaded();
    let x = DenseInput::Split {
        first: &first,
        pick: &pick,
        rest: &rest,
    };
    net.forward(x).unwrap();
    let mut got = Vec::new();
    net.rest_gradient(x, &d_out, &mut got).unwrap();
    net.backward_from(x, &d_out).unwrap();
    let (mut d_first, mut expect) = (Vec::new(), Vec::new());
    net.input_gradient(x, &mut d_first, &mut expect).unwrap();
    let scale = expect.iter().fold(0f32, |m, v| m.max(v.abs()));
    assert!(scale > 0.0);
    for (i, (g, e)) in got.iter().zip(&expect).enumerate() {
        assert!((g - e).abs() <= 1e-5 * scale, "value {i}: {g} vs {e}");
    }
    let mut objective = |r: &[f32]| -> f64 {
        let x = DenseInput::Split {
            first: &first,
            pick: &pick,
            rest: r,
        };
        let out = net.forward(x).unwrap();
        out.iter().zip(&d_out).map(|(o, d)| (o * d) as f64).sum()
    };
    let h = 1e-2f32;
    for i in 0..rest.len() {
        let (mut up, mut dn) = (rest.clone(), rest.clone());
        up[i] += h;
        dn[i] -= h;
        let fd = (objective(&up) - objective(&dn)) / (2.0 * h as f64);
        assert!(
            (got[i] as f64 - fd).abs() < 2e-3,
            "value {i}: {} vs {fd}",
            got[i]
        );
    }
}

struct Problem {
    weights: MlpWeights,
    light_rows: Vec<f32>,
    targets: Vec<f32>,
    start: Vec<f32>,
}

/// A head, 70 points (two full chunks and a partial one) under 5 rows, the
/// targets the head's outputs at hidden true latents, and starting
/// latents those plus noise.
fn problem() -> Problem {
    let spec = spec();
    let mut rng = Rng::new(9);
    let weights = MlpWeights::random(&spec, 9);
    let (rows, points) = (5, 70);
    let light_rows = values(&mut rng, rows * 7, -1.0, 1.0);
    let truth = values(&mut rng, points * 5, -1.0, 1.0);
    let mut net = DenseTrainer::from_weights(&spec, &weights, 0.0).unwrap();
    let mut targets = vec![0f32; rows * points * 3];
    for r in 0..rows {
        let pick = vec![r as u32; points];
        let x = DenseInput::Split {
            first: &light_rows,
            pick: &pick,
            rest: &truth,
        };
        let out = net.forward(x).unwrap();
        targets[r * points * 3..][..points * 3].copy_from_slice(out);
    }
    let start = truth.iter().map(|t| t + rng.range(-0.3, 0.3)).collect();
    Problem {
        weights,
        light_rows,
        targets,
        start,
    }
}

/// The mean relative error of the head at `z` against the targets.
fn error(p: &Problem, z: &[f32]) -> f64 {
    let spec = spec();
    let mut net = DenseTrainer::from_weights(&spec, &p.weights, 0.0).unwrap();
    let points = z.len() / 5;
    let rows = p.light_rows.len() / 7;
    let mut sum = 0f64;
    for r in 0..rows {
        let pick = vec![r as u32; points];
        let x = DenseInput::Split {
            first: &p.light_rows,
            pick: &pick,
            rest: z,
        };
        let out = net.forward(x).unwrap();
        let t = &p.targets[r * points * 3..][..points * 3];
        sum += out
            .iter()
            .zip(t)
            .map(|(o, y)| ((o - y).abs() / (y.abs() + 0.01)) as f64)
            .sum::<f64>();
    }
    sum / (rows * points * 3) as f64
}

fn refined(p: &Problem, s: &RefineSettings) -> Vec<f32> {
    let spec = spec();
    let input = RefineInputs {
        spec: &spec,
        weights: &p.weights,
        light_rows: &p.light_rows,
        targets: &p.targets,
    };
    let mut z = p.start.clone();
    refine_latents(&input, &mut z, s, &mut |_, _| {}).unwrap();
    z
}

fn settings() -> RefineSettings {
    RefineSettings {
        steps: 150,
        rows_per_step: 3,
        lr: 2e-2,
        ..RefineSettings::default()
    }
}

/// Fitting each point's latent to its own targets through the fixed head
/// lowers the error of the noisy starting latents at least threefold
/// (the targets are reachable: the true latents give zero).
#[test]
fn refinement_fits_each_point_to_its_targets() {
    let p = problem();
    let before = error(&p, &p.start);
    let after = error(&p, &refined(&p, &settings()));
    assert!(after < before / 3.0, "error {before} -> {after}");
}

/// The same latents on one thread and on three (fixed chunks, each on one
/// thread with its own draws), and none moved at 0 steps.
#[test]
fn refinement_is_the_same_on_any_thread_count_and_off_at_zero_steps() {
    let p = problem();
    let on = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| refined(&p, &settings()))
    };
    let one = on(1);
    assert_eq!(one, on(3));
    assert_ne!(one, p.start);
    let off = RefineSettings {
        steps: 0,
        ..settings()
    };
    assert_eq!(refined(&p, &off), p.start);
}

/// Inputs of the wrong sizes are errors naming the sizes, not panics.
#[test]
fn refinement_refuses_mismatched_sizes() {
    let p = problem();
    let spec = spec();
    let short = &p.targets[..p.targets.len() - 3];
    let input = RefineInputs {
        spec: &spec,
        weights: &p.weights,
        light_rows: &p.light_rows,
        targets: short,
    };
    let mut z = p.start.clone();
    let e = refine_latents(&input, &mut z, &settings(), &mut |_, _| {})
        .unwrap_err()
        .to_string();
    assert!(e.contains("targets"), "{e}");
    let mut odd = p.start[..p.start.len() - 1].to_vec();
    let input = RefineInputs {
        targets: &p.targets,
        ..input
    };
    let e = refine_latents(&input, &mut odd, &settings(), &mut |_, _| {})
        .unwrap_err()
        .to_string();
    assert!(e.contains("latent"), "{e}");
}
