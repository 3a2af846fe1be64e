//! Shared test helpers: a validated lavapipe context and seeded random data.
#![allow(dead_code)]

use nbf::vk::{Context, ContextOptions};

/// A context with the Khronos validation layer (and synchronization
/// validation) on. Tests call [`assert_clean`] at the end.
pub fn ctx() -> Context {
    ctx_with(ContextOptions::default())
}

pub fn ctx_with(mut opts: ContextOptions) -> Context {
    driver_environment(false);
    opts.validation = true;
    Context::new(&opts).unwrap_or_else(|e| panic!("cannot create a Vulkan context: {e}"))
}

/// [`ctx`] for a test binary whose time goes into compiling pipelines
/// rather than running them: lavapipe is asked to skip LLVM's optimisation
/// passes (`GALLIVM_PERF=nopt`), unless `GALLIVM_PERF` is set already: the
/// kernel tests' dispatches are small, so their time goes into compiling,
/// and unoptimised compiles are several times faster. Either compile is a valid implementation of the
/// same SPIR-V, and the tests' tolerances bound the rounding of any
/// evaluation order Vulkan allows (contracted or not), so both must pass.
/// Mesa reads the variable once, when the process first loads the driver:
/// the first context a test binary creates decides for all of them, so a
/// binary uses this for all of its contexts or for none.
pub fn ctx_quick_compile() -> Context {
    ctx_quick_compile_with(ContextOptions::default())
}

/// [`ctx_with`] under [`ctx_quick_compile`]'s setting.
pub fn ctx_quick_compile_with(opts: ContextOptions) -> Context {
    driver_environment(true);
    ctx_with(opts)
}

/// Sets the driver's environment once per process, before its first
/// context: with `quick`, [`ctx_quick_compile`]'s variable.
fn driver_environment(quick: bool) {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        if quick && std::env::var_os("GALLIVM_PERF").is_none() {
            // SAFETY: only a binary whose contexts all come from
            // `ctx_quick_compile*` gets here, and those wait on this `Once`
            // inside `ctx_with` before `Context::new`: no thread of the
            // process has loaded the Vulkan loader or the driver yet (the C
            // code that reads the environment without std's lock), and
            // std's own readers take that lock.
            unsafe { std::env::set_var("GALLIVM_PERF", "nopt") };
        }
    });
}

/// Fails the test on any validation error or warning.
pub fn assert_clean(ctx: &Context) {
    let v = ctx.validation();
    assert!(
        v.errors() == 0 && v.warnings() == 0,
        "validation reported {} errors and {} warnings:\n{}",
        v.errors(),
        v.warnings(),
        v.messages().join("\n")
    );
}

/// Seeded test data (SplitMix64).
pub struct Rng(nbf::hash::SplitMix64);
impl Rng {
    pub fn new(seed: u64) -> Rng {
        Rng(nbf::hash::SplitMix64(seed))
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }
    /// Uniform in [-1, 1).
    pub fn sym(&mut self) -> f32 {
        self.0.unit() as f32 * 2.0 - 1.0
    }
    pub fn vec(&mut self, n: usize, scale: f32) -> Vec<f32> {
        (0..n).map(|_| self.sym() * scale).collect()
    }
}

/// Tolerance per output, with S the reference chain run on |x|, |W|, |b|
/// (`mlp_abs_scale`): each of L layers adds at most γ_{K+2} relative error
/// on its own sums, and errors of earlier layers pass through later ones
/// scaled by at most |W| (activations are 1-Lipschitz), so the total is
/// bounded by Σ_l (K_l + 3)·u · S.
/// The fp16 variants keep hidden activations in fp16 and the reference
/// rounds them the same way, but a sum that differs by a few u may round to
/// the neighbouring half: up to one fp16 ulp (2^-10 relative) per hidden
/// layer, again passed on scaled by at most |W|: + (L-1)·2^-10·S. The output
/// itself is rounded to fp16: + half an ulp of it.
pub fn mlp_tolerance(
    spec: &nbf::nn::MlpSpec,
    p: nbf::kernels::Precision,
    s: f64,
    want: f64,
) -> f64 {
    use nbf::kernels::Precision;
    let layers = spec.layers();
    let ks: f64 = layers.iter().map(|l| l.k as f64 + 3.0).sum();
    let mut t = ks * p.unit_roundoff() * s;
    if p != Precision::F32 {
        t += (layers.len() - 1) as f64 * 2f64.powi(-10) * s;
        t += want.abs() * 2f64.powi(-11) + 2f64.powi(-25);
    }
    t
}
