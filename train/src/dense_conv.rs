//! The encoder and the decoder trained on the CPU without a tensor graph,
//! the convolutional counterpart of [`super::dense::DenseTrainer`].
//!
//! A convolution gathers each output texel's K×K patch into a row (the
//! octahedral wrap or the zero padding folded into a fixed index, as
//! [`super::TrainConvNet`] does) and multiplies the patch rows by the
//! weights as one (K²·Cin) × Cout matrix; its backward multiplies by the
//! transpose and scatter-adds the patch gradients back onto the input
//! texels. A transposed convolution is the adjoint of that: every input
//! texel's row times a Cin × (K²·Cout) matrix gives its contribution to
//! each of its K² output texels, scatter-added into the output (taps that
//! fall outside the map are dropped: zero padding); its backward gathers.
//! Every product is one `gemm` call into a buffer kept between steps, bias
//! and activation are fused into one pass, and the activation's derivative
//! is read from the stored outputs. The scatters run one map per thread,
//! so no two threads write the same texel.
//!
//! Parameters are kept in PyTorch's layouts (conv `[co][ci][ky][kx]`,
//! transposed `[ci][co][ky][kx]`) so that export, checkpoints and
//! [`nbf::nn::ConvWeights`] need no conversion; the matrices the products
//! read are rebuilt from them at each forward (about 10⁵ values).

use rayon::prelude::*;

use super::dense::{act_slope, act_value, add_in_order, product};
use super::optim::{AdamSettings, LayerState, Layers};
use gemm::Parallelism;
use nbf::kernels::conv::{ConvShape, Padding, wrap_texel};
use nbf::nn::{Activation, ConvNetSpec, ConvWeights};

/// Marks a transposed convolution's tap that lands outside the output.
const OUTSIDE: u32 = u32::MAX;

/// One layer's fixed geometry.
struct LayerPlan {
    shape: ConvShape,
    /// Input and output map sizes (square).
    h: usize,
    out: usize,
    /// Conv: per output texel and tap (out² × K²), the input texel read.
    /// Transposed: per input texel and tap (h² × K²), the output texel
    /// written, or [`OUTSIDE`].
    index: Vec<u32>,
}

impl LayerPlan {
    fn new(l: &ConvShape, h: usize) -> LayerPlan {
        let (k, s, p) = (l.kernel as i64, l.stride as i64, l.pad as i64);
        let hi = h as i64;
        let mut index = Vec::new();
        let out;
        if !l.transposed {
            out = l.out_size(h, h).map_or(0, |o| o.0);
            for oy in 0..out as i64 {
                for ox in 0..out as i64 {
                    for ky in 0..k {
                        for kx in 0..k {
                            let (iy, ix) = (oy * s - p + ky, ox * s - p + kx);
                            let inside = iy >= 0 && ix >= 0 && iy < hi && ix < hi;
                            index.push(match l.padding {
                                Padding::Wrap => {
                                    let (wy, wx) = wrap_texel(iy, ix, hi);
                                    (wy * hi + wx) as u32
                                }
                                Padding::Zero if inside => (iy * hi + ix) as u32,
                                Padding::Zero => OUTSIDE,
                            });
                        }
                    }
                }
            }
        } else {
            // PyTorch's ConvTranspose2d: input texel i with tap k adds to
            // output texel i·s − p + k.
            out = ((hi - 1) * s - 2 * p + k).max(0) as usize;
            let oi = out as i64;
            for iy in 0..hi {
                for ix in 0..hi {
                    for ky in 0..k {
                        for kx in 0..k {
                            let (oy, ox) = (iy * s - p + ky, ix * s - p + kx);
                            let ok = oy >= 0 && ox >= 0 && oy < oi && ox < oi;
                            index.push(if ok { (oy * oi + ox) as u32 } else { OUTSIDE });
                        }
                    }
                }
            }
        }
        LayerPlan {
            shape: *l,
            h,
            out,
            index,
        }
    }

    fn taps(&self) -> usize {
        self.shape.kernel * self.shape.kernel
    }
}

/// μ-law compression of a non-negative map value (negative values clamp
/// to 0), as the encoder's first layer reads its input.
fn mu_law(v: f32, mu: f32) -> f32 {
    (v.max(0.0) * mu).ln_1p() / mu.ln_1p()
}

/// `dst.copy_from_slice(src)` without a library call for the few-channel
/// rows (3 values) that the first and last layers move per tap.
#[inline(always)]
fn copy_small(dst: &mut [f32], src: &[f32]) {
    if dst.len() <= 8 {
        for (d, &s) in dst.iter_mut().zip(src) {
            *d = s;
        }
    } else {
        dst.copy_from_slice(src);
    }
}

/// Maps per partial sum of the gathered backward's weight gradient: the
/// groups are fixed (not one per thread) so that the sum's order, and its
/// bits, do not depend on the thread count; eight maps keep the partials'
/// memory (one weight-sized vector each) small next to the maps'.
const MAPS_PER_PARTIAL: usize = 8;

/// Lanes per accumulator of the gathered path: one AVX-512 register.
const LANES: usize = 16;

/// One map's part of a gathered convolution: the input texel of each output
/// texel's taps, and the channel counts.
#[derive(Clone, Copy)]
struct Gather<'a> {
    index: &'a [u32],
    taps: usize,
    cin: usize,
    cout: usize,
}

/// One map's outputs `ym` (out² × Cout, before the activation) from its
/// input `xm` (h² × Cin) and the weights `wt` laid out (co, tap, ci). Each
/// output channel accumulates 16 input channels in a register across all
/// taps, so the loop body is loads and multiply-adds only.
#[inline(always)]
fn gathered_map_forward(g: Gather, wt: &[f32], xm: &[f32], ym: &mut [f32]) {
    let (index, taps, cin, cout) = (g.index, g.taps, g.cin, g.cout);
    let full = cin - cin % LANES;
    for (yo, idx) in ym.chunks_exact_mut(cout).zip(index.chunks_exact(taps)) {
        for (co, y) in yo.iter_mut().enumerate() {
            let w = &wt[co * taps * cin..][..taps * cin];
            let mut acc = [0f32; LANES];
            let mut rest = 0f32;
            for (t, &texel) in idx.iter().enumerate() {
                if texel == OUTSIDE {
                    continue;
                }
                let x = &xm[texel as usize * cin..][..cin];
                let wtap = &w[t * cin..][..cin];
                for c0 in (0..full).step_by(LANES) {
                    let (xs, ws) = (&x[c0..c0 + LANES], &wtap[c0..c0 + LANES]);
                    for l in 0..LANES {
                        acc[l] += ws[l] * xs[l];
                    }
                }
                for c in full..cin {
                    rest += wtap[c] * x[c];
                }
            }
            *y = acc.iter().sum::<f32>() + rest;
        }
    }
}

/// Output channels per block of the gathered backward.
const CO_BLOCK: usize = 4;

/// One map's weight gradient, added into `gw` (co, tap, ci), from its input
/// `xm` and the gradient `d` at its outputs' pre-activations (out² ×
/// Cout). Per tap and block of 16 input channels, every output channel's
/// sum over the output texels stays in a register, and each input load
/// serves every output channel.
#[inline(always)]
fn gathered_map_backward(g: Gather, xm: &[f32], d: &[f32], gw: &mut [f32]) {
    let mut co0 = 0;
    while co0 < g.cout {
        match g.cout - co0 {
            1 => backward_block::<1>(g, xm, d, gw, co0),
            2 => backward_block::<2>(g, xm, d, gw, co0),
            3 => backward_block::<3>(g, xm, d, gw, co0),
            _ => backward_block::<CO_BLOCK>(g, xm, d, gw, co0),
        }
        co0 += CO_BLOCK.min(g.cout - co0);
    }
}

/// Output channels `co0..co0 + B` of [`gathered_map_backward`].
#[inline(always)]
fn backward_block<const B: usize>(g: Gather, xm: &[f32], d: &[f32], gw: &mut [f32], co0: usize) {
    let (index, taps, cin, cout) = (g.index, g.taps, g.cin, g.cout);
    let full = cin - cin % LANES;
    let out2 = index.len() / taps;
    for t in 0..taps {
        for c0 in (0..full).step_by(LANES) {
            let mut acc = [[0f32; LANES]; B];
            for o in 0..out2 {
                let texel = index[o * taps + t];
                if texel == OUTSIDE {
                    continue;
                }
                let xs = &xm[texel as usize * cin + c0..][..LANES];
                for j in 0..B {
                    let dv = d[o * cout + co0 + j];
                    for l in 0..LANES {
                        acc[j][l] += dv * xs[l];
                    }
                }
            }
            for j in 0..B {
                let gs = &mut gw[((co0 + j) * taps + t) * cin + c0..][..LANES];
                for l in 0..LANES {
                    gs[l] += acc[j][l];
                }
            }
        }
        for c in full..cin {
            let mut acc = [0f32; B];
            for o in 0..out2 {
                let texel = index[o * taps + t];
                if texel != OUTSIDE {
                    for j in 0..B {
                        acc[j] += d[o * cout + co0 + j] * xm[texel as usize * cin + c];
                    }
                }
            }
            for j in 0..B {
                gw[((co0 + j) * taps + t) * cin + c] += acc[j];
            }
        }
    }
}

/// `[outer][a][b]` values as `[outer][b][a]`: the parameters' (co, ci,
/// tap) layout as the gathered path's (co, tap, ci), and its gradient back.
fn swap_inner(v: &[f32], outer: usize, a: usize, b: usize) -> Vec<f32> {
    let mut out = vec![0f32; v.len()];
    for o in 0..outer {
        for i in 0..a {
            for j in 0..b {
                out[(o * b + j) * a + i] = v[(o * a + i) * b + j];
            }
        }
    }
    out
}

/// `$name` calls `$body` compiled for AVX-512 where the CPU has it, as
/// built elsewhere: the crate targets baseline x86-64, whose 4-lane loops
/// leave the gathered path at a fraction of its speed. `$body` is
/// `inline(always)`, so its loops take the wrapper's target features.
macro_rules! wide_lanes {
    ($name:ident => $body:ident ($($arg:ident: $ty:ty),*)) => {
        fn $name($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f")]
                unsafe fn wide($($arg: $ty),*) {
                    $body($($arg),*)
                }
                if std::arch::is_x86_feature_detected!("avx512f") {
                    // SAFETY: the feature was detected on this CPU.
                    return unsafe { wide($($arg),*) };
                }
            }
            $body($($arg),*)
        }
    };
}
wide_lanes!(gathered_forward => gathered_map_forward(g: Gather, wt: &[f32], xm: &[f32], ym: &mut [f32]));
wide_lanes!(gathered_backward => gathered_map_backward(g: Gather, xm: &[f32], d: &[f32], gw: &mut [f32]));

/// A [`ConvNetSpec`]'s parameters, gradients, AdamW moments and the last
/// batch's activations.
pub struct DenseConvNet {
    spec: ConvNetSpec,
    plans: Vec<LayerPlan>,
    /// Parameters, gradients and AdamW moments per layer (w, b).
    state: LayerState,
    /// Per layer, the weights as the product reads them: conv (K²·Cin) ×
    /// Cout, rows (ky, kx, ci); transposed Cin × (K²·Cout), columns
    /// (ky, kx, co). And their gradients in the same layout.
    mats: Vec<Vec<f32>>,
    mat_grads: Vec<Vec<f32>>,
    /// The first layer's input as it read it (μ-law applied): B × h² × Cin.
    input: Vec<f32>,
    /// Conv layers: the gathered patches (B·out² × K²·Cin); transposed
    /// layers: unused.
    patches: Vec<Vec<f32>>,
    /// Every layer's output after its activation (B × out² × Cout).
    acts: Vec<Vec<f32>>,
    /// Scratch: per-tap rows of a transposed layer (B·h² × K²·Cout) or of a
    /// conv's patch gradient (B·out² × K²·Cin).
    cols: Vec<f32>,
    /// The gradient at a layer's output, two buffers in turn; after a
    /// backward with the input's gradient, `delta[0]` holds it.
    delta: [Vec<f32>; 2],
    /// Whether `delta[0]` holds the input's gradient.
    has_input_grad: bool,
    batch: usize,
    /// The maps of the last gathered forward (offsets into its source).
    gathered: Vec<usize>,
    /// The learning rate of the next update.
    pub lr: f64,
    /// AdamW's settings.
    pub adam: AdamSettings,
    /// Updates made.
    pub step: usize,
    parallelism: Parallelism,
}

fn invalid(spec: &ConvNetSpec, why: String) -> nbf::Error {
    nbf::Error::InvalidArgument {
        kernel: format!("{} trainer", spec.name),
        why,
    }
}

impl DenseConvNet {
    /// The trainer at `w`'s parameters, AdamW moments zero, step 0.
    pub fn from_weights(spec: &ConvNetSpec, w: &ConvWeights, lr: f64) -> nbf::Result<Self> {
        if spec.layers.len() != w.layers.len() || spec.layers.is_empty() {
            return Err(invalid(
                spec,
                format!(
                    "{} weight layers for {} layers",
                    w.layers.len(),
                    spec.layers.len()
                ),
            ));
        }
        let sizes = spec.sizes();
        let mut plans = Vec::new();
        for (i, (l, (wl, bl))) in spec.layers.iter().zip(&w.layers).enumerate() {
            let n = l.cout * l.cin * l.kernel * l.kernel;
            if wl.len() != n || bl.len() != l.cout {
                return Err(invalid(
                    spec,
                    format!(
                        "layer {i}: {} weights / {} biases for {:?}",
                        wl.len(),
                        bl.len(),
                        l
                    ),
                ));
            }
            let plan = LayerPlan::new(l, sizes[i]);
            if plan.out == 0 {
                return Err(invalid(spec, format!("layer {i}: an empty output")));
            }
            plans.push(plan);
        }
        let params = w.layers.clone();
        let layers = params.len();
        Ok(DenseConvNet {
            spec: spec.clone(),
            mats: params.iter().map(|(w, _)| vec![0.0; w.len()]).collect(),
            mat_grads: params.iter().map(|(w, _)| vec![0.0; w.len()]).collect(),
            input: Vec::new(),
            patches: vec![Vec::new(); layers],
            acts: vec![Vec::new(); layers],
            cols: Vec::new(),
            delta: [Vec::new(), Vec::new()],
            has_input_grad: false,
            batch: 0,
            gathered: Vec::new(),
            plans,
            state: LayerState::new(params),
            lr,
            adam: AdamSettings::default(),
            step: 0,
            parallelism: Parallelism::Rayon(0),
        })
    }

    pub fn spec(&self) -> &ConvNetSpec {
        &self.spec
    }

    /// One thread for every product (tests against a single-threaded
    /// reference).
    pub fn single_threaded(mut self) -> Self {
        self.parallelism = Parallelism::None;
        self
    }

    pub fn export(&self) -> ConvWeights {
        ConvWeights {
            layers: self.state.params.clone(),
        }
    }

    /// Parameters, and the AdamW moments, per layer (w, b): for checkpoints.
    pub fn params(&self) -> &[(Vec<f32>, Vec<f32>)] {
        &self.state.params
    }
    #[allow(clippy::type_complexity)]
    pub fn moments(&self) -> (&[(Vec<f32>, Vec<f32>)], &[(Vec<f32>, Vec<f32>)]) {
        (&self.state.m, &self.state.v)
    }
    /// Sets parameters and moments (a checkpoint's), checking every length.
    pub fn set_state(&mut self, params: Layers, m: Layers, v: Layers) -> nbf::Result<()> {
        self.state.set(self.spec.name, params, m, v)
    }

    /// Gradients of the last backward, per layer (w, b), PyTorch layout.
    pub fn gradients(&self) -> &[(Vec<f32>, Vec<f32>)] {
        &self.state.grads
    }

    /// The last forward's input as the first layer read it (after the
    /// μ-law where the spec applies it).
    pub fn layer_input(&self) -> &[f32] {
        &self.input
    }

    /// Values per map at the input (h² × Cin) and at the output.
    pub fn input_width(&self) -> usize {
        let p = &self.plans[0];
        p.h * p.h * p.shape.cin
    }
    pub fn output_width(&self) -> usize {
        let p = self.plans.last().expect("non-empty");
        p.out * p.out * p.shape.cout
    }

    /// Rebuilds the product matrices from the parameters.
    fn build_mats(&mut self) {
        for ((plan, (w, _)), mat) in self
            .plans
            .iter()
            .zip(&self.state.params)
            .zip(&mut self.mats)
        {
            for_each_weight(&plan.shape, |torch, m| mat[m] = w[torch]);
        }
    }

    /// The inverse of `build_mats` for the weight gradients.
    fn unpack_grads(&mut self) {
        for ((plan, (gw, _)), mg) in self
            .plans
            .iter()
            .zip(&mut self.state.grads)
            .zip(&self.mat_grads)
        {
            for_each_weight(&plan.shape, |torch, m| gw[torch] = mg[m]);
        }
    }

    /// The network's outputs for `x` (B maps of h² × Cin texels, channels
    /// last), B × out² × Cout, kept for a backward.
    pub fn forward(&mut self, x: &[f32]) -> nbf::Result<&[f32]> {
        let w_in = self.input_width();
        if x.is_empty() || !x.len().is_multiple_of(w_in) {
            return Err(invalid(
                &self.spec,
                format!("{} input values are not maps of {w_in}", x.len()),
            ));
        }
        let bsz = x.len() / w_in;
        self.batch = bsz;
        self.gathered.clear();
        self.has_input_grad = false;
        self.build_mats();
        let par = self.parallelism;
        self.input.resize(x.len(), 0.0);
        match self.plans[0].shape.mu_law {
            Some(mu) => self
                .input
                .par_chunks_mut(4096)
                .zip(x.par_chunks(4096))
                .for_each(|(d, s)| {
                    for (dv, &v) in d.iter_mut().zip(s) {
                        *dv = mu_law(v, mu);
                    }
                }),
            None => self.input.copy_from_slice(x),
        }
        for i in 0..self.plans.len() {
            let plan = &self.plans[i];
            let l = plan.shape;
            let (h, out, taps) = (plan.h, plan.out, plan.taps());
            let (before, after) = self.acts.split_at_mut(i);
            let x_in: &[f32] = if i == 0 { &self.input } else { &before[i - 1] };
            let y = &mut after[0];
            y.resize(bsz * out * out * l.cout, 0.0);
            let mat = &self.mats[i];
            if !l.transposed {
                let kc = taps * l.cin;
                let rows = bsz * out * out;
                let patches = &mut self.patches[i];
                patches.resize(rows * kc, 0.0);
                let shape = (taps, l.cin, out * out, h * h);
                gather_taps(patches, x_in, &plan.index, shape);
                unsafe {
                    // SAFETY: patches rows × kc, mat kc × cout, y rows × cout.
                    product(
                        (rows, l.cout, kc),
                        (y.as_mut_ptr(), l.cout as isize, 1),
                        (patches.as_ptr(), kc as isize, 1),
                        (mat.as_ptr(), l.cout as isize, 1),
                        false,
                        par,
                    );
                }
            } else {
                let kc = taps * l.cout;
                let rows = bsz * h * h;
                self.cols.resize(rows * kc, 0.0);
                unsafe {
                    // SAFETY: x_in rows × cin, mat cin × kc, cols rows × kc.
                    product(
                        (rows, kc, l.cin),
                        (self.cols.as_mut_ptr(), kc as isize, 1),
                        (x_in.as_ptr(), l.cin as isize, 1),
                        (mat.as_ptr(), kc as isize, 1),
                        false,
                        par,
                    );
                }
                let (cols, index, cout) = (&self.cols, &plan.index, l.cout);
                y.par_chunks_mut(out * out * cout)
                    .enumerate()
                    .for_each(|(b, ym)| {
                        ym.fill(0.0);
                        let cm = &cols[b * h * h * kc..][..h * h * kc];
                        for (row, idx) in cm.chunks(kc).zip(index.chunks(taps)) {
                            for (src, &t) in row.chunks(cout).zip(idx) {
                                if t != OUTSIDE {
                                    let d = &mut ym[t as usize * cout..][..cout];
                                    for (dv, &sv) in d.iter_mut().zip(src) {
                                        *dv += sv;
                                    }
                                }
                            }
                        }
                    });
            }
            let (bias, act, cout) = (&self.state.params[i].1, l.act, l.cout);
            y.par_chunks_mut(cout * 256).for_each(|chunk| {
                for row in chunk.chunks_mut(cout) {
                    for (v, &bb) in row.iter_mut().zip(bias) {
                        *v = act_value(act, *v + bb);
                    }
                }
            });
        }
        Ok(self.acts.last().map(|v| &v[..]).unwrap_or(&[]))
    }

    /// Every parameter's gradient for a loss whose gradient with respect to
    /// the last forward's outputs is `d_out`; with `input_grad`, the
    /// gradient with respect to the forward's input `x` too (through the
    /// μ-law where the first layer applies it), read with
    /// [`DenseConvNet::input_gradient`].
    pub fn backward_from(&mut self, d_out: &[f32], input_grad: bool) -> nbf::Result<()> {
        let last = self.plans.len() - 1;
        if !self.gathered.is_empty() {
            return Err(invalid(
                &self.spec,
                "a backward after a gathered forward: use backward_gathered".into(),
            ));
        }
        if self.acts[last].is_empty() || d_out.len() != self.acts[last].len() {
            return Err(invalid(
                &self.spec,
                format!(
                    "an output gradient of {} values after a forward of {}",
                    d_out.len(),
                    self.acts[last].len()
                ),
            ));
        }
        let par = self.parallelism;
        let bsz = self.batch;
        self.has_input_grad = input_grad;
        let [d_cur, d_next] = &mut self.delta;
        let out_act = self.plans[last].shape.act;
        d_cur.clear();
        d_cur.extend(
            d_out
                .iter()
                .zip(&self.acts[last])
                .map(|(&d, &y)| d * act_slope(out_act, y)),
        );
        for i in (0..=last).rev() {
            let plan = &self.plans[i];
            let l = plan.shape;
            let x_in: &[f32] = if i == 0 {
                &self.input
            } else {
                &self.acts[i - 1]
            };
            // Bias: the column sums of δ.
            self.state.grads[i]
                .1
                .copy_from_slice(&column_sums(d_cur, l.cout));
            let need_dx = i > 0 || input_grad;
            let bufs = LayerGrads {
                mat: &self.mats[i],
                mat_grad: &mut self.mat_grads[i],
                d_out: d_cur,
                d_in: need_dx.then_some(&mut *d_next),
                cols: &mut self.cols,
            };
            if l.transposed {
                transposed_backward(plan, bsz, x_in, bufs, par);
            } else {
                conv_backward(plan, bsz, &self.patches[i], bufs, par);
            }
            if need_dx {
                if i > 0 {
                    through_activation(d_next, x_in, self.plans[i - 1].shape.act);
                } else if let Some(mu) = l.mu_law {
                    through_mu_law(d_next, x_in, mu);
                }
                std::mem::swap(d_cur, d_next);
            }
        }
        self.unpack_grads();
        Ok(())
    }

    /// The gradient with respect to the last forward's input (B × h² ×
    /// Cin), after a [`DenseConvNet::backward_from`] asked for it.
    pub fn input_gradient(&self) -> nbf::Result<&[f32]> {
        let d = &self.delta[0];
        if !self.has_input_grad || d.len() != self.batch * self.input_width() {
            return Err(invalid(
                &self.spec,
                "no input gradient: the last backward did not compute it".into(),
            ));
        }
        Ok(d)
    }

    /// Whether the gathered path ([`DenseConvNet::forward_gathered`])
    /// applies: one plain convolution reading its input as it is.
    fn gatherable(&self) -> bool {
        self.plans.len() == 1
            && !self.plans[0].shape.transposed
            && self.plans[0].shape.mu_law.is_none()
    }

    /// The forward of a one-layer convolution on maps read in place:
    /// `maps[j]` is the map at offset `maps[j]·input_width` of `source`.
    /// The outputs (maps.len() × out² × Cout) are kept with the map list for
    /// [`DenseConvNet::backward_gathered`].
    ///
    /// A layer with few output channels on wide inputs (the encoder's last,
    /// 64 → 3) is a skinny product that the patch gather and `gemm` serve
    /// badly (one patch row per output texel, three columns); here each
    /// tap's input channels stay contiguous in the map and every output
    /// channel accumulates them lane by lane, so nothing is copied.
    pub fn forward_gathered(&mut self, source: &[f32], maps: &[usize]) -> nbf::Result<&[f32]> {
        if !self.gatherable() {
            return Err(invalid(
                &self.spec,
                "the gathered forward takes one plain convolution".into(),
            ));
        }
        let w_in = self.input_width();
        if maps.is_empty() || maps.iter().any(|&m| (m + 1) * w_in > source.len()) {
            return Err(invalid(
                &self.spec,
                format!(
                    "{} maps gathered from {} values ({} a map)",
                    maps.len(),
                    source.len(),
                    w_in
                ),
            ));
        }
        let plan = &self.plans[0];
        let l = plan.shape;
        let (taps, cin, cout, out2) = (plan.taps(), l.cin, l.cout, plan.out * plan.out);
        // The weights per output channel, (tap, ci) contiguous.
        let wt = swap_inner(&self.state.params[0].0, cout, cin, taps);
        let g = Gather {
            index: &plan.index,
            taps,
            cin,
            cout,
        };
        let (bias, act) = (&self.state.params[0].1, l.act);
        let y = &mut self.acts[0];
        y.resize(maps.len() * out2 * cout, 0.0);
        y.par_chunks_mut(out2 * cout)
            .zip(maps.par_iter())
            .for_each(|(ym, &m)| {
                gathered_forward(g, &wt, &source[m * w_in..][..w_in], ym);
                for row in ym.chunks_exact_mut(cout) {
                    for (v, &b) in row.iter_mut().zip(bias) {
                        *v = act_value(act, *v + b);
                    }
                }
            });
        self.batch = maps.len();
        self.has_input_grad = false;
        self.gathered.clear();
        self.gathered.extend_from_slice(maps);
        Ok(&self.acts[0])
    }

    /// Every parameter's gradient after a [`DenseConvNet::forward_gathered`]
    /// on the same `source`, for a loss whose gradient at its outputs is
    /// `d_out` (no input gradient: the source is frozen features).
    pub fn backward_gathered(&mut self, source: &[f32], d_out: &[f32]) -> nbf::Result<()> {
        let w_in = self.input_width();
        // A non-empty map list means a gathered forward ran: one plain
        // convolution.
        if self.gathered.is_empty()
            || d_out.len() != self.acts[0].len()
            || self.gathered.iter().any(|&m| (m + 1) * w_in > source.len())
        {
            return Err(invalid(
                &self.spec,
                format!(
                    "a gathered backward of {} values after a forward of {}",
                    d_out.len(),
                    self.acts[0].len()
                ),
            ));
        }
        let plan = &self.plans[0];
        let l = plan.shape;
        let (taps, cin, cout, out2) = (plan.taps(), l.cin, l.cout, plan.out * plan.out);
        let g = Gather {
            index: &plan.index,
            taps,
            cin,
            cout,
        };
        let (act, acts) = (l.act, &self.acts[0]);
        // Per map: δ at the pre-activations, the bias's share, and the
        // weights' gradient as (co, tap, ci) rows; one sum per fixed group
        // of maps, then the groups' sums in order, so that the bits do not
        // depend on how the work was split between threads.
        let partials: Vec<(Vec<f32>, Vec<f32>)> = self
            .gathered
            .par_chunks(MAPS_PER_PARTIAL)
            .enumerate()
            .map(|(gi, group)| {
                let (mut gw, mut gb) = (vec![0f32; cout * taps * cin], vec![0f32; cout]);
                let mut d = Vec::with_capacity(out2 * cout);
                for (k, &m) in group.iter().enumerate() {
                    let j = gi * MAPS_PER_PARTIAL + k;
                    let dm = &d_out[j * out2 * cout..][..out2 * cout];
                    let ym = &acts[j * out2 * cout..][..out2 * cout];
                    d.clear();
                    d.extend(dm.iter().zip(ym).map(|(&dv, &y)| dv * act_slope(act, y)));
                    for row in d.chunks_exact(cout) {
                        gb.iter_mut().zip(row).for_each(|(b, &v)| *b += v);
                    }
                    gathered_backward(g, &source[m * w_in..][..w_in], &d, &mut gw);
                }
                (gw, gb)
            })
            .collect();
        let (mut gw, mut gb) = (vec![0f32; cout * taps * cin], vec![0f32; cout]);
        add_in_order(&mut gw, partials.iter().map(|p| &p.0[..]));
        add_in_order(&mut gb, partials.iter().map(|p| &p.1[..]));
        self.state.grads[0] = (swap_inner(&gw, cout, taps, cin), gb);
        Ok(())
    }

    /// One AdamW update from the last backward's gradients.
    pub fn update(&mut self) {
        self.step += 1;
        self.state.update(self.step, self.lr, &self.adam);
    }
}

/// Column sums of a row-major `rows × cols` matrix, in fixed chunks added
/// in order (the same bits on any thread count).
fn column_sums(m: &[f32], cols: usize) -> Vec<f32> {
    let partials: Vec<Vec<f32>> = m
        .par_chunks(cols * 1024)
        .map(|c| {
            let mut s = vec![0f32; cols];
            for row in c.chunks(cols) {
                for (sv, &d) in s.iter_mut().zip(row) {
                    *sv += d;
                }
            }
            s
        })
        .collect();
    let mut sums = vec![0f32; cols];
    add_in_order(&mut sums, partials.iter().map(|p| &p[..]));
    sums
}

/// Per map, each of its `rows` rows of `taps` taps: the `width` values of
/// the source map's texel at each tap (zeros outside the map); a source
/// map has `texels` texels. A convolution's patches, and a transposed
/// convolution's per-tap rows of the output gradient.
fn gather_taps(
    dst: &mut [f32],
    src: &[f32],
    index: &[u32],
    (taps, width, rows, texels): (usize, usize, usize, usize),
) {
    let kc = taps * width;
    dst.par_chunks_mut(rows * kc)
        .enumerate()
        .for_each(|(b, dm)| {
            let sm = &src[b * texels * width..][..texels * width];
            for (row, idx) in dm.chunks_mut(kc).zip(index.chunks(taps)) {
                for (d, &t) in row.chunks_mut(width).zip(idx) {
                    if t == OUTSIDE {
                        d.fill(0.0);
                    } else {
                        copy_small(d, &sm[t as usize * width..][..width]);
                    }
                }
            }
        });
}

/// Every weight of a layer as (its index in PyTorch's layout, its index in
/// the product matrix `mats` holds: conv (K²·Cin) × Cout with rows (ky, kx,
/// ci); transposed Cin × (K²·Cout) with columns (ky, kx, co)).
fn for_each_weight(l: &ConvShape, mut f: impl FnMut(usize, usize)) {
    let (ci_n, co_n, kk) = (l.cin, l.cout, l.kernel);
    for ci in 0..ci_n {
        for co in 0..co_n {
            for ky in 0..kk {
                for kx in 0..kk {
                    let t = ky * kk + kx;
                    if l.transposed {
                        let torch = ((ci * co_n + co) * kk + ky) * kk + kx;
                        f(torch, ci * (kk * kk * co_n) + t * co_n + co);
                    } else {
                        let torch = ((co * ci_n + ci) * kk + ky) * kk + kx;
                        f(torch, (t * ci_n + ci) * co_n + co);
                    }
                }
            }
        }
    }
}

/// One layer's backward buffers: its weight matrix as the product reads
/// it and that matrix's gradient, the gradient at its output, the
/// gradient at its input when asked for, and scratch.
struct LayerGrads<'a> {
    mat: &'a [f32],
    mat_grad: &'a mut [f32],
    d_out: &'a [f32],
    d_in: Option<&'a mut Vec<f32>>,
    cols: &'a mut Vec<f32>,
}

/// A convolution's backward: the weights' gradient from the forward's
/// patches, and the input's as the patches' gradient scatter-added per map.
fn conv_backward(plan: &LayerPlan, bsz: usize, patches: &[f32], g: LayerGrads, par: Parallelism) {
    let (l, h, out, taps) = (plan.shape, plan.h, plan.out, plan.taps());
    let (cout, kc, rows) = (l.cout, taps * l.cin, bsz * out * out);
    unsafe {
        // SAFETY: patches^T kc × rows, δ rows × cout, mg kc × cout.
        product(
            (kc, cout, rows),
            (g.mat_grad.as_mut_ptr(), cout as isize, 1),
            (patches.as_ptr(), 1, kc as isize),
            (g.d_out.as_ptr(), cout as isize, 1),
            false,
            par,
        );
    }
    let Some(d_next) = g.d_in else {
        return;
    };
    g.cols.resize(rows * kc, 0.0);
    unsafe {
        // SAFETY: δ rows × cout, mat^T cout × kc, cols rows × kc.
        product(
            (rows, kc, cout),
            (g.cols.as_mut_ptr(), kc as isize, 1),
            (g.d_out.as_ptr(), cout as isize, 1),
            (g.mat.as_ptr(), 1, cout as isize),
            false,
            par,
        );
    }
    let (cin, hh) = (l.cin, h * h);
    d_next.resize(bsz * hh * cin, 0.0);
    let (cols, index) = (&*g.cols, &plan.index);
    d_next
        .par_chunks_mut(hh * cin)
        .enumerate()
        .for_each(|(b, dm)| {
            dm.fill(0.0);
            let cm = &cols[b * out * out * kc..][..out * out * kc];
            for (row, idx) in cm.chunks(kc).zip(index.chunks(taps)) {
                for (src, &t) in row.chunks(cin).zip(idx) {
                    if t != OUTSIDE {
                        let d = &mut dm[t as usize * cin..][..cin];
                        for (dv, &sv) in d.iter_mut().zip(src) {
                            *dv += sv;
                        }
                    }
                }
            }
        });
}

/// A transposed convolution's backward: the per-tap rows' gradient (δ
/// gathered at each tap's output texel), then the weights' and the input's
/// gradients as products with it.
fn transposed_backward(
    plan: &LayerPlan,
    bsz: usize,
    x_in: &[f32],
    g: LayerGrads,
    par: Parallelism,
) {
    let (l, h, out, taps) = (plan.shape, plan.h, plan.out, plan.taps());
    let (cout, kc, rows) = (l.cout, taps * l.cout, bsz * h * h);
    g.cols.resize(rows * kc, 0.0);
    gather_taps(g.cols, g.d_out, &plan.index, (taps, cout, h * h, out * out));
    unsafe {
        // SAFETY: x_in^T cin × rows, cols rows × kc, mg cin × kc.
        product(
            (l.cin, kc, rows),
            (g.mat_grad.as_mut_ptr(), kc as isize, 1),
            (x_in.as_ptr(), 1, l.cin as isize),
            (g.cols.as_ptr(), kc as isize, 1),
            false,
            par,
        );
    }
    if let Some(d_next) = g.d_in {
        d_next.resize(rows * l.cin, 0.0);
        unsafe {
            // SAFETY: cols rows × kc, mat^T kc × cin, d_next rows × cin.
            product(
                (rows, l.cin, kc),
                (d_next.as_mut_ptr(), l.cin as isize, 1),
                (g.cols.as_ptr(), kc as isize, 1),
                (g.mat.as_ptr(), 1, kc as isize),
                false,
                par,
            );
        }
    }
}

/// `d` times the activation's derivative at the outputs `y` it produced.
fn through_activation(d: &mut [f32], y: &[f32], act: Activation) {
    d.par_chunks_mut(4096)
        .zip(y.par_chunks(4096))
        .for_each(|(d, y)| {
            for (dv, &yv) in d.iter_mut().zip(y) {
                *dv *= act_slope(act, yv);
            }
        });
}

/// `d` through the μ-law: d/dv ln(1 + μv)/ln(1 + μ) = μ / ((1 + μv) ln(1 +
/// μ)), written with the compressed value c: 1 + μv = (1 + μ)^c. Values
/// v ≤ 0 were clamped: no gradient there.
fn through_mu_law(d: &mut [f32], c: &[f32], mu: f32) {
    let k = mu / mu.ln_1p();
    let lm = mu.ln_1p();
    d.par_chunks_mut(4096)
        .zip(c.par_chunks(4096))
        .for_each(|(d, c)| {
            for (dv, &cv) in d.iter_mut().zip(c) {
                *dv = if cv > 0.0 {
                    *dv * k / (cv * lm).exp()
                } else {
                    0.0
                };
            }
        });
}
