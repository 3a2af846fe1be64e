//! Shared test helpers: a validated lavapipe context and seeded random data.
#![allow(dead_code)]

use nbf::vk::{Context, ContextOptions};

/// A context with the Khronos validation layer (and synchronization
/// validation) on. Tests call [`assert_clean`] at the end.
pub fn ctx() -> Context {
    ctx_with(ContextOptions::default())
}

pub fn ctx_with(mut opts: ContextOptions) -> Context {
    opts.validation = true;
    Context::new(&opts).unwrap_or_else(|e| panic!("cannot create a Vulkan context: {e}"))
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
