//! An MLP trained on the CPU without a tensor graph: forward, backward and
//! AdamW over flat buffers that live as long as the trainer.
//!
//! The heads' steps are small matrix products (a 1024-row batch through
//! 256-wide layers is about one GFLOP forward and backward). Through candle
//! most of a step went to what surrounds the products — a fresh buffer per
//! op, zeroing it, one pass per elementwise op, the graph walk — and the
//! products themselves were about a sixth of it. Here every product is one
//! `gemm` call (the crate candle uses, with its AVX-512 kernels) writing
//! into a buffer kept from the last step, bias and activation are fused in
//! one pass over the result, and the activation's derivative is read from
//! the stored outputs (a LeakyReLU with a positive slope keeps the sign).
//!
//! The numbers are those of [`super::TrainMlp`] with candle's autograd and
//! [`super::trainer::AdamW`] up to summation order (a test compares the
//! gradients and a step), and checkpoints use the same file layout as
//! `trainer::save_params_extra`.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Device, Tensor};
use gemm::Parallelism;
use rayon::prelude::*;

use nbf::kernels::dense::{Activation, DenseShape};
use nbf::nn::{MlpSpec, MlpWeights};

use super::optim::{AdamSettings, LayerState, Layers};

/// The loss the trainer differentiates (mean over every output value).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DenseLoss {
    /// |x − y| (the rotation net's latent L1).
    L1,
    /// |x − y| / (|y| + 0.01) (the paper's DPI/TPI loss).
    Relative,
    /// |x − y| / (mean_c |y| + 0.01): one scale per row shared by its channels.
    SharedRelative,
}

/// The rows a step reads.
#[derive(Clone, Copy, Debug)]
pub enum DenseInput<'a> {
    /// n × input_width, row-major.
    Rows(&'a [f32]),
    /// The first-layer split: the first input segment as `u` distinct rows
    /// (`first`, u × `inputs[0]`) selected per row by `pick`, the remaining
    /// segments as `rest` (n × (input_width − `inputs[0]`)). W·z for the
    /// first segment is computed once per distinct row.
    Split {
        first: &'a [f32],
        pick: &'a [u32],
        rest: &'a [f32],
    },
}

/// An [`MlpSpec`]'s parameters, their gradients and AdamW moments, and the
/// activations of the last batch.
pub struct DenseTrainer {
    spec: MlpSpec,
    shapes: Vec<DenseShape>,
    /// Per layer: m × k row-major (as [`MlpWeights`]), then the m biases;
    /// their gradients and AdamW moments in the same layout.
    state: LayerState,
    /// Outputs of every layer for the last batch (n × m each).
    acts: Vec<Vec<f32>>,
    /// The gradient flowing back into a layer's output, two buffers in turn.
    delta: [Vec<f32>; 2],
    /// The loss's gradient at the output (n × output).
    out_grad: Vec<f32>,
    /// The first layer's term of the split's distinct rows (u × m0), and
    /// the per-distinct-row sums of its gradient.
    light_term: Vec<f32>,
    light_grad: Vec<f32>,
    /// The learning rate of the next update.
    pub lr: f64,
    /// AdamW's settings.
    pub adam: AdamSettings,
    /// Updates made.
    pub step: usize,
    parallelism: Parallelism,
}

fn invalid(spec: &MlpSpec, why: String) -> nbf::Error {
    nbf::Error::InvalidArgument {
        kernel: format!("{} trainer", spec.name),
        why,
    }
}

/// `loss` of `out` against `target` (rows of `c`), its mean over every
/// value; `d_out` gets the loss's gradient with respect to `out`.
pub fn loss_gradient(
    loss: DenseLoss,
    out: &[f32],
    target: &[f32],
    c: usize,
    d_out: &mut [f32],
) -> f32 {
    let count = out.len().max(1) as f32;
    let total = ordered_sum(
        d_out
            .par_chunks_mut(c)
            .zip(out.par_chunks(c))
            .zip(target.par_chunks(c))
            .map(|((d, yr), tr)| {
                let shared = match loss {
                    DenseLoss::SharedRelative => {
                        1.0 / (tr.iter().map(|v| v.abs()).sum::<f32>() / c as f32 + 0.01)
                    }
                    _ => 0.0,
                };
                let mut s = 0f64;
                for ((dv, &o), &t) in d.iter_mut().zip(yr).zip(tr) {
                    let scale = match loss {
                        DenseLoss::L1 => 1.0,
                        DenseLoss::Relative => 1.0 / (t.abs() + 0.01),
                        DenseLoss::SharedRelative => shared,
                    };
                    let e = o - t;
                    s += (e.abs() * scale) as f64;
                    *dv = sign(e) * scale / count;
                }
                s
            }),
    );
    (total / count as f64) as f32
}

/// The neighbour term of a scene bake: for each pair of rows (a, b) of
/// `out` against `target` (rows of `c`), `weight` × |(x_a − y_a) − (x_b − y_b)|
/// / (½(|y_a| + |y_b|) + 0.01) per channel, summed over the pairs and divided
/// by `out.len()` (the scale of [`loss_gradient`]'s mean, so the weight is
/// relative to it). Its gradient is added to `d_out`; returns the term.
pub fn pair_loss_gradient(
    out: &[f32],
    target: &[f32],
    c: usize,
    pairs: &[(usize, usize)],
    weight: f32,
    d_out: &mut [f32],
) -> f32 {
    let count = out.len().max(1) as f32;
    let mut total = 0f64;
    for &(a, b) in pairs {
        for ch in 0..c {
            let (i, j) = (a * c + ch, b * c + ch);
            let e = (out[i] - target[i]) - (out[j] - target[j]);
            let scale = weight / (0.5 * (target[i].abs() + target[j].abs()) + 0.01);
            total += (e.abs() * scale) as f64;
            let g = sign(e) * scale / count;
            d_out[i] += g;
            d_out[j] -= g;
        }
    }
    (total / count as f64) as f32
}

/// The interpolated term of a surface bake: rows of `out` come in threes,
/// the outputs at a triangle's three corners (rows of `c`), and sample j's
/// prediction is their blend by `weights[j]`, the colour a frame
/// interpolates at that position. `weight` × the relative L1 of the blend
/// against `target` (a row of `c` per sample), |x − y| / (|y| + 0.01) as in
/// [`loss_gradient`], its mean over the samples' values; its gradient
/// (each corner gets its weight's share) is written into `d_out` (rows of
/// `out`). Returns the term.
pub fn interpolated_loss_gradient(
    out: &[f32],
    weights: &[[f32; 3]],
    target: &[f32],
    c: usize,
    weight: f32,
    d_out: &mut [f32],
) -> f32 {
    let samples = weights.len();
    let count = (samples * c).max(1) as f32;
    let mut total = 0f64;
    for (j, w) in weights.iter().enumerate() {
        for ch in 0..c {
            let corner = |i: usize| (3 * j + i) * c + ch;
            let blend: f32 = (0..3).map(|i| w[i] * out[corner(i)]).sum();
            let t = target[j * c + ch];
            let scale = weight / (t.abs() + 0.01);
            let e = blend - t;
            total += (e.abs() * scale) as f64;
            let g = sign(e) * scale / count;
            for i in 0..3 {
                d_out[corner(i)] = w[i] * g;
            }
        }
    }
    (total / count as f64) as f32
}

fn sign(e: f32) -> f32 {
    if e > 0.0 {
        1.0
    } else if e < 0.0 {
        -1.0
    } else {
        0.0
    }
}

pub(crate) fn act_value(a: Activation, v: f32) -> f32 {
    match a {
        Activation::None => v,
        Activation::Relu => v.max(0.0),
        Activation::LeakyRelu(s) => {
            if v >= 0.0 {
                v
            } else {
                s * v
            }
        }
    }
}

/// d act / d pre-activation from the activation's output `y` (ReLU: 0 where
/// the output is 0; LeakyReLU with slope s > 0: s where the output is
/// negative).
pub(crate) fn act_slope(a: Activation, y: f32) -> f32 {
    match a {
        Activation::None => 1.0,
        Activation::Relu => {
            if y > 0.0 {
                1.0
            } else {
                0.0
            }
        }
        Activation::LeakyRelu(s) => {
            if y >= 0.0 {
                1.0
            } else {
                s
            }
        }
    }
}

/// dst (m × n) := (accumulate ? dst : 0) + lhs (m × k) · rhs (k × n), each
/// matrix given by a pointer and its (row, column) strides.
///
/// # Safety
/// Every index the strides reach for these extents must lie inside the
/// buffer behind its pointer, and `dst` must not overlap the others.
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn product(
    (m, n, k): (usize, usize, usize),
    dst: (*mut f32, isize, isize),
    lhs: (*const f32, isize, isize),
    rhs: (*const f32, isize, isize),
    accumulate: bool,
    par: Parallelism,
) {
    if m == 0 || n == 0 {
        return;
    }
    // SAFETY: the caller's contract; gemm reads `dst` only when asked to
    // accumulate.
    unsafe {
        gemm::gemm(
            m, n, k, dst.0, dst.2, dst.1, accumulate, lhs.0, lhs.2, lhs.1, rhs.0, rhs.2, rhs.1,
            1.0, 1.0, false, false, false, par,
        )
    }
}

/// The sum of a parallel iterator's values in index order. Rayon's own
/// `sum` and `reduce` combine partial results in an order set by work
/// stealing, so a float sum would round differently with the thread count
/// and the machine's load; collecting first keeps the trainers' results the
/// same bits on every run.
pub(crate) fn ordered_sum<I: IndexedParallelIterator<Item = f64>>(it: I) -> f64 {
    it.collect::<Vec<f64>>().iter().sum()
}

/// Adds `parts` into `dst` one after the other (see [`ordered_sum`]).
pub(crate) fn add_in_order<'a>(dst: &mut [f32], parts: impl IntoIterator<Item = &'a [f32]>) {
    for p in parts {
        dst.iter_mut().zip(p).for_each(|(a, b)| *a += b);
    }
}

impl DenseTrainer {
    /// The trainer at `w`'s parameters, AdamW moments zero, step 0.
    pub fn from_weights(spec: &MlpSpec, w: &MlpWeights, lr: f64) -> nbf::Result<DenseTrainer> {
        let shapes = spec.layers();
        let bad = || {
            invalid(
                spec,
                format!("weights do not match the layers {:?}", spec.widths()),
            )
        };
        if shapes.len() != w.layers.len() {
            return Err(bad());
        }
        for (s, (wl, bl)) in shapes.iter().zip(&w.layers) {
            if wl.len() != s.m * s.k || bl.len() != s.m {
                return Err(bad());
            }
        }
        let params = w.layers.clone();
        Ok(DenseTrainer {
            spec: spec.clone(),
            acts: vec![Vec::new(); shapes.len()],
            delta: [Vec::new(), Vec::new()],
            out_grad: Vec::new(),
            light_term: Vec::new(),
            light_grad: Vec::new(),
            shapes,
            state: LayerState::new(params),
            lr,
            adam: AdamSettings::default(),
            step: 0,
            parallelism: Parallelism::Rayon(0),
        })
    }

    pub fn spec(&self) -> &MlpSpec {
        &self.spec
    }

    /// One thread for every product (tests comparing against a
    /// single-threaded reference; small batches).
    pub fn single_threaded(mut self) -> Self {
        self.parallelism = Parallelism::None;
        self
    }

    pub fn export(&self) -> MlpWeights {
        MlpWeights {
            layers: self.state.params.clone(),
        }
    }

    /// Parameters and AdamW moments per layer (w, b): for checkpoints that
    /// hold this network beside others.
    #[allow(clippy::type_complexity)]
    pub fn state(
        &self,
    ) -> (
        &[(Vec<f32>, Vec<f32>)],
        &[(Vec<f32>, Vec<f32>)],
        &[(Vec<f32>, Vec<f32>)],
    ) {
        (&self.state.params, &self.state.m, &self.state.v)
    }

    /// Sets parameters and moments (a checkpoint's), checking every length.
    pub fn set_state(&mut self, params: Layers, m: Layers, v: Layers) -> nbf::Result<()> {
        self.state.set(self.spec.name, params, m, v)
    }

    /// Gradients of the last [`DenseTrainer::backward`], per layer (w, b).
    pub fn gradients(&self) -> &[(Vec<f32>, Vec<f32>)] {
        &self.state.grads
    }

    fn check_input(&self, x: &DenseInput) -> nbf::Result<usize> {
        let k = self.spec.input_width();
        let k0 = self.spec.inputs[0];
        let bad = |what: String| invalid(&self.spec, what);
        match x {
            DenseInput::Rows(v) => {
                if v.len() % k != 0 {
                    return Err(bad(format!("{} inputs are not rows of {k}", v.len())));
                }
                Ok(v.len() / k)
            }
            DenseInput::Split { first, pick, rest } => {
                let u = first.len() / k0.max(1);
                if first.len() != u * k0 {
                    return Err(bad(format!(
                        "{} first-segment values, not rows of {k0}",
                        first.len()
                    )));
                }
                if rest.len() != pick.len() * (k - k0) {
                    return Err(bad(format!(
                        "{} remaining inputs for {} rows of {}",
                        rest.len(),
                        pick.len(),
                        k - k0
                    )));
                }
                if let Some(&p) = pick.iter().find(|&&p| p as usize >= u) {
                    return Err(bad(format!("pick {p} past the {u} distinct rows")));
                }
                Ok(pick.len())
            }
        }
    }

    /// The network's outputs for `x` (n × output), kept for a backward.
    pub fn forward(&mut self, x: DenseInput) -> nbf::Result<&[f32]> {
        let n = self.check_input(&x)?;
        let par = self.parallelism;
        let k_in = self.spec.input_width();
        let k0 = self.spec.inputs[0];
        for (i, s) in self.shapes.iter().enumerate() {
            let (m, k) = (s.m, s.k);
            let (before, rest) = self.acts.split_at_mut(i);
            let out = &mut rest[0];
            out.resize(n * m, 0.0);
            let (w, b) = &self.state.params[i];
            let dst = (out.as_mut_ptr(), m as isize, 1);
            // W^T as a k × m matrix: element (kk, j) is w[j·k + kk].
            let wt = |col0: usize| (w[col0..].as_ptr(), 1isize, k as isize);
            match (i, &x) {
                (0, DenseInput::Rows(v)) => unsafe {
                    // SAFETY: v is n × k_in (checked), out n × m, w m × k.
                    product(
                        (n, m, k),
                        dst,
                        (v.as_ptr(), k_in as isize, 1),
                        wt(0),
                        false,
                        par,
                    );
                },
                (0, DenseInput::Split { first, pick, rest }) => {
                    let kr = k_in - k0;
                    let u = first.len() / k0.max(1);
                    self.light_term.resize(u * m, 0.0);
                    unsafe {
                        // SAFETY: rest is n × kr and first u × k0 (checked);
                        // the columns k0.. and ..k0 of w are inside it.
                        product(
                            (n, m, kr),
                            dst,
                            (rest.as_ptr(), kr as isize, 1),
                            wt(k0),
                            false,
                            par,
                        );
                        product(
                            (u, m, k0),
                            (self.light_term.as_mut_ptr(), m as isize, 1),
                            (first.as_ptr(), k0 as isize, 1),
                            wt(0),
                            false,
                            Parallelism::None,
                        );
                    }
                    let lt = &self.light_term;
                    out.par_chunks_mut(m)
                        .zip(pick.par_iter())
                        .for_each(|(row, &p)| {
                            let l = &lt[p as usize * m..][..m];
                            for (o, &t) in row.iter_mut().zip(l) {
                                *o += t;
                            }
                        });
                }
                _ => unsafe {
                    let a = &before[i - 1];
                    // SAFETY: the previous layer's output is n × k.
                    product(
                        (n, m, k),
                        dst,
                        (a.as_ptr(), k as isize, 1),
                        wt(0),
                        false,
                        par,
                    );
                },
            }
            let act = s.act;
            out.par_chunks_mut(m).for_each(|row| {
                for (o, &bb) in row.iter_mut().zip(b.iter()) {
                    *o = act_value(act, *o + bb);
                }
            });
        }
        Ok(self.acts.last().map(|v| &v[..]).unwrap_or(&[]))
    }

    /// The loss of the last forward's outputs against `target` (n × output)
    /// and every parameter's gradient; `x` must be the forward's input.
    pub fn backward(&mut self, x: DenseInput, target: &[f32], loss: DenseLoss) -> nbf::Result<f32> {
        let n = self.check_input(&x)?;
        let c = self.spec.output;
        let last = self.shapes.len() - 1;
        if self.acts[last].len() != n * c || target.len() != n * c {
            return Err(invalid(
                &self.spec,
                format!(
                    "backward for {} targets after a forward of {} rows",
                    target.len(),
                    self.acts[last].len() / c.max(1)
                ),
            ));
        }
        // The loss and its gradient at the output, into a buffer kept
        // between steps.
        let mut d_out = std::mem::take(&mut self.out_grad);
        d_out.resize(n * c, 0.0);
        let total = loss_gradient(loss, &self.acts[last], target, c, &mut d_out);
        self.backward_from(x, &d_out)?;
        self.out_grad = d_out;
        Ok(total)
    }

    /// Every parameter's gradient for a loss whose gradient with respect to
    /// the last forward's outputs is `d_out` (n × output): for losses the
    /// caller composes (e.g. on differences of rows).
    pub fn backward_from(&mut self, x: DenseInput, d_out: &[f32]) -> nbf::Result<()> {
        let n = self.output_delta(&x, d_out)?;
        let last = self.shapes.len() - 1;
        let par = self.parallelism;
        let k_in = self.spec.input_width();
        let k0 = self.spec.inputs[0];
        for i in (0..=last).rev() {
            let s = self.shapes[i];
            let (m, k) = (s.m, s.k);
            let [d_cur, d_next] = &mut self.delta;
            let (gw, gb) = &mut self.state.grads[i];
            column_sums(gb, d_cur, m);
            match (i, &x) {
                (0, DenseInput::Rows(v)) => {
                    // SAFETY: v is n × k_in, δ n × m, gw m × k.
                    unsafe { weight_grad(gw, d_cur, (v, k_in), (m, k, n), par) };
                }
                (0, &DenseInput::Split { first, pick, rest }) => {
                    let split = (first, pick, rest);
                    let dims = (m, k0, k_in, n);
                    split_weight_grad(gw, d_cur, split, dims, &mut self.light_grad, par);
                }
                _ => {
                    let a = &self.acts[i - 1];
                    // SAFETY: the previous output is n × k.
                    unsafe { weight_grad(gw, d_cur, (a, k), (m, k, n), par) };
                    let w = &self.state.params[i].0;
                    let act = self.shapes[i - 1].act;
                    delta_through(d_next, d_cur, (w, a, act), (n, k, m), par);
                    std::mem::swap(d_cur, d_next);
                }
            }
        }
        Ok(())
    }

    /// δ at the output into the first δ buffer (`d_out`, n × output, times
    /// the output activation's slope) after checking `x` and `d_out`
    /// against the last forward; the rows n.
    fn output_delta(&mut self, x: &DenseInput, d_out: &[f32]) -> nbf::Result<usize> {
        let n = self.check_input(x)?;
        let c = self.spec.output;
        let last = self.shapes.len() - 1;
        if self.acts[last].len() != n * c || d_out.len() != n * c {
            return Err(invalid(
                &self.spec,
                format!(
                    "an output gradient of {} values after a forward of {} rows",
                    d_out.len(),
                    self.acts[last].len() / c.max(1)
                ),
            ));
        }
        let out_act = self.shapes[last].act;
        let d_cur = &mut self.delta[0];
        d_cur.clear();
        d_cur.extend(
            d_out
                .iter()
                .zip(&self.acts[last])
                .map(|(&d, &o)| d * act_slope(out_act, o)),
        );
        Ok(n)
    }

    /// One AdamW update from the last backward's gradients (the same rule
    /// as [`super::trainer::AdamW`]).
    pub fn update(&mut self) {
        self.step += 1;
        self.state.update(self.step, self.lr, &self.adam);
    }

    /// The gradient of the last backward's loss with respect to the input
    /// rows `x` (the forward's): for `Rows`, `d_rest` gets n × input_width
    /// and `d_first` is emptied; for `Split`, `d_first` gets one row per
    /// distinct first-segment row (u × `inputs[0]`) and `d_rest` n × the
    /// remaining width. For a network feeding this one (the encoder under
    /// the joint stage's head).
    pub fn input_gradient(
        &self,
        x: DenseInput,
        d_first: &mut Vec<f32>,
        d_rest: &mut Vec<f32>,
    ) -> nbf::Result<()> {
        let n = self.check_input(&x)?;
        let s = self.shapes[0];
        let (m, k) = (s.m, s.k);
        let delta = &self.delta[0];
        if delta.len() != n * m {
            return Err(invalid(
                &self.spec,
                format!(
                    "an input gradient for {n} rows after a backward of {}",
                    delta.len() / m.max(1)
                ),
            ));
        }
        let w = &self.state.params[0].0;
        let par = self.parallelism;
        let k0 = self.spec.inputs[0];
        match x {
            DenseInput::Rows(_) => {
                d_first.clear();
                times_weights(d_rest, delta, w, (n, k, m), par);
            }
            DenseInput::Split { first, .. } => {
                let u = first.len() / k0.max(1);
                let kr = k - k0;
                d_rest.resize(n * kr, 0.0);
                d_first.resize(u * k0, 0.0);
                if self.light_grad.len() != u * m {
                    return Err(invalid(
                        &self.spec,
                        "an input gradient of a split input after a backward of rows".into(),
                    ));
                }
                unsafe {
                    // SAFETY: δ n × m and the columns k0.. of w (m × k) into
                    // d_rest n × kr; the per-distinct-row sums of δ (u × m)
                    // and the columns ..k0 of w into d_first u × k0.
                    product(
                        (n, kr, m),
                        (d_rest.as_mut_ptr(), kr as isize, 1),
                        (delta.as_ptr(), m as isize, 1),
                        (w[k0..].as_ptr(), k as isize, 1),
                        false,
                        par,
                    );
                    product(
                        (u, k0, m),
                        (d_first.as_mut_ptr(), k0 as isize, 1),
                        (self.light_grad.as_ptr(), m as isize, 1),
                        (w.as_ptr(), k as isize, 1),
                        false,
                        Parallelism::None,
                    );
                }
            }
        }
        Ok(())
    }

    /// The gradient with respect to the per-row inputs (for `Split`, the
    /// segments after the first; for `Rows`, all of them) of a loss whose
    /// gradient at the last forward's outputs is `d_out`, into `d_rest`
    /// (n × that width): backward through the layers without the weights'
    /// gradients, for inputs fitted with the network fixed.
    pub fn rest_gradient(
        &mut self,
        x: DenseInput,
        d_out: &[f32],
        d_rest: &mut Vec<f32>,
    ) -> nbf::Result<()> {
        let n = self.output_delta(&x, d_out)?;
        let last = self.shapes.len() - 1;
        let par = self.parallelism;
        let [d_cur, d_next] = &mut self.delta;
        for i in (1..=last).rev() {
            let (m, k) = (self.shapes[i].m, self.shapes[i].k);
            let w = &self.state.params[i].0;
            let a = &self.acts[i - 1];
            let act = self.shapes[i - 1].act;
            delta_through(d_next, d_cur, (w, a, act), (n, k, m), par);
            std::mem::swap(d_cur, d_next);
        }
        let (m, k) = (self.shapes[0].m, self.shapes[0].k);
        let k0 = match x {
            DenseInput::Rows(_) => 0,
            DenseInput::Split { .. } => self.spec.inputs[0],
        };
        let kr = k - k0;
        d_rest.resize(n * kr, 0.0);
        let w = &self.state.params[0].0;
        // SAFETY: δ n × m and the columns k0.. of w (m × k) into d_rest n × kr.
        unsafe {
            product(
                (n, kr, m),
                (d_rest.as_mut_ptr(), kr as isize, 1),
                (d_cur.as_ptr(), m as isize, 1),
                (w[k0..].as_ptr(), k as isize, 1),
                false,
                par,
            );
        }
        Ok(())
    }

    /// forward, backward and update: the step's loss (before the update).
    pub fn train_step(
        &mut self,
        x: DenseInput,
        target: &[f32],
        loss: DenseLoss,
    ) -> nbf::Result<f32> {
        self.forward(x)?;
        let l = self.backward(x, target, loss)?;
        self.update();
        Ok(l)
    }

    /// Parameters, AdamW moments, the step, `rng_state` and `extra` into
    /// `path` (through a temporary file and a rename), in the layout of
    /// `trainer::save_params_extra`.
    pub fn save(&self, path: &Path, rng_state: u64, extra: &[f64]) -> candle_core::Result<()> {
        let dev = Device::Cpu;
        let mut t: HashMap<String, Tensor> = HashMap::new();
        if !extra.is_empty() {
            t.insert(
                "extra".into(),
                Tensor::from_slice(extra, extra.len(), &dev)?,
            );
        }
        let mut i = 0;
        for (l, s) in self.shapes.iter().enumerate() {
            for (part, shape) in [(0, vec![s.m, s.k]), (1, vec![s.m])] {
                let pick = |v: &Vec<(Vec<f32>, Vec<f32>)>| -> candle_core::Result<Tensor> {
                    let data = if part == 0 { &v[l].0 } else { &v[l].1 };
                    Tensor::from_slice(data, shape.as_slice(), &dev)
                };
                t.insert(format!("param.{i:03}"), pick(&self.state.params)?);
                t.insert(format!("adam_m.{i:03}"), pick(&self.state.m)?);
                t.insert(format!("adam_v.{i:03}"), pick(&self.state.v)?);
                i += 1;
            }
        }
        t.insert(
            "state".into(),
            Tensor::from_vec(
                vec![self.step as u32, (rng_state >> 32) as u32, rng_state as u32],
                3,
                &dev,
            )?,
        );
        let tmp = path.with_extension("tmp");
        candle_core::safetensors::save(&t, &tmp)?;
        std::fs::rename(&tmp, path)?;
        Ok(())
    }

    /// What [`DenseTrainer::save`] wrote: parameters, moments and step set,
    /// the RNG state and the extra numbers returned.
    pub fn load(&mut self, path: &Path) -> candle_core::Result<(u64, Vec<f64>)> {
        let t = candle_core::safetensors::load(path, &Device::Cpu)?;
        let extra: Vec<f64> = match t.get("extra") {
            Some(e) => e.to_vec1()?,
            None => Vec::new(),
        };
        let get = |k: &str, len: usize| -> candle_core::Result<Vec<f32>> {
            let v: Vec<f32> = t
                .get(k)
                .ok_or_else(|| {
                    candle_core::Error::Msg(format!("{}: no tensor {k}", path.display()))
                })?
                .flatten_all()?
                .to_vec1()?;
            if v.len() != len {
                candle_core::bail!(
                    "{}: {k} has {} values, the model {len}",
                    path.display(),
                    v.len()
                );
            }
            Ok(v)
        };
        let mut i = 0;
        for l in 0..self.shapes.len() {
            for part in 0..2 {
                let len = if part == 0 {
                    self.state.params[l].0.len()
                } else {
                    self.state.params[l].1.len()
                };
                let p = get(&format!("param.{i:03}"), len)?;
                let m = get(&format!("adam_m.{i:03}"), len)?;
                let v = get(&format!("adam_v.{i:03}"), len)?;
                let slot = |x: &mut Vec<(Vec<f32>, Vec<f32>)>, val: Vec<f32>| {
                    if part == 0 {
                        x[l].0 = val
                    } else {
                        x[l].1 = val
                    }
                };
                slot(&mut self.state.params, p);
                slot(&mut self.state.m, m);
                slot(&mut self.state.v, v);
                i += 1;
            }
        }
        let s: Vec<u32> = t
            .get("state")
            .ok_or_else(|| candle_core::Error::Msg(format!("{}: no state", path.display())))?
            .to_vec1()?;
        if s.len() != 3 {
            candle_core::bail!(
                "{}: the state tensor has {} values, not 3",
                path.display(),
                s.len()
            );
        }
        self.step = s[0] as usize;
        Ok((((s[1] as u64) << 32) | s[2] as u64, extra))
    }
}

/// `gb` = the column sums of δ (n × m): the bias gradient.
fn column_sums(gb: &mut [f32], d: &[f32], m: usize) {
    gb.iter_mut().for_each(|v| *v = 0.0);
    for row in d.chunks(m) {
        for (g, &dv) in gb.iter_mut().zip(row) {
            *g += dv;
        }
    }
}

/// `gw` (m × k, starting at its column 0) = δ^T · input, for δ n × m and
/// the input n rows of stride `stride`.
///
/// # Safety
/// `input` holds n rows of `stride` ≥ k values; `d` n × m; `gw` m × k.
unsafe fn weight_grad(
    gw: &mut [f32],
    d: &[f32],
    (input, stride): (&[f32], usize),
    (m, k, n): (usize, usize, usize),
    par: Parallelism,
) {
    // δ^T as an m × n matrix: element (j, r) is δ[r·m + j].
    let dt = (d.as_ptr(), 1isize, m as isize);
    // SAFETY: the caller's contract.
    unsafe {
        product(
            (m, k, n),
            (gw.as_mut_ptr(), k as isize, 1),
            dt,
            (input.as_ptr(), stride as isize, 1),
            false,
            par,
        );
    }
}

/// The first layer's weight gradient under the first-layer split: the
/// columns k0.. from the per-row `rest`, the columns ..k0 from δ summed per
/// distinct first-segment row (into `light_grad`, u × m) times `first`.
fn split_weight_grad(
    gw: &mut [f32],
    d: &[f32],
    (first, pick, rest): (&[f32], &[u32], &[f32]),
    (m, k0, k_in, n): (usize, usize, usize, usize),
    light_grad: &mut Vec<f32>,
    par: Parallelism,
) {
    let k = k_in;
    let kr = k_in - k0;
    let u = first.len() / k0.max(1);
    let dt = (d.as_ptr(), 1isize, m as isize);
    // SAFETY: rest n × kr into the columns k0.. of gw (m × k).
    unsafe {
        product(
            (m, kr, n),
            (gw[k0..].as_mut_ptr(), k as isize, 1),
            dt,
            (rest.as_ptr(), kr as isize, 1),
            false,
            par,
        );
    }
    light_grad.clear();
    light_grad.resize(u * m, 0.0);
    for (row, &p) in d.chunks(m).zip(pick.iter()) {
        let g = &mut light_grad[p as usize * m..][..m];
        for (gv, &dv) in g.iter_mut().zip(row) {
            *gv += dv;
        }
    }
    // SAFETY: light_grad u × m, first u × k0, into the columns ..k0 of gw.
    unsafe {
        product(
            (m, k0, u),
            (gw.as_mut_ptr(), k as isize, 1),
            (light_grad.as_ptr(), 1, m as isize),
            (first.as_ptr(), k0 as isize, 1),
            false,
            Parallelism::None,
        );
    }
}

/// δ for the previous layer: (δ · W) ⊙ act'(its output `a`), for δ n × m,
/// W m × k and `a` n × k.
fn delta_through(
    d_next: &mut Vec<f32>,
    d: &[f32],
    (w, a, act): (&[f32], &[f32], Activation),
    (n, k, m): (usize, usize, usize),
    par: Parallelism,
) {
    times_weights(d_next, d, w, (n, k, m), par);
    d_next
        .par_chunks_mut(k)
        .zip(a.par_chunks(k))
        .for_each(|(dv, av)| {
            for (x, &y) in dv.iter_mut().zip(av) {
                *x *= act_slope(act, y);
            }
        });
}

/// `out` (resized to n × k) = δ (n × m) · W (m × k): the gradient flowing
/// back through a layer's weights.
fn times_weights(
    out: &mut Vec<f32>,
    d: &[f32],
    w: &[f32],
    (n, k, m): (usize, usize, usize),
    par: Parallelism,
) {
    assert!(
        d.len() >= n * m && w.len() >= m * k,
        "δ or W smaller than their shapes"
    );
    out.resize(n * k, 0.0);
    // SAFETY: out n × k, δ n × m and w m × k (sizes checked above).
    unsafe {
        product(
            (n, k, m),
            (out.as_mut_ptr(), k as isize, 1),
            (d.as_ptr(), m as isize, 1),
            (w.as_ptr(), k as isize, 1),
            false,
            par,
        );
    }
}
