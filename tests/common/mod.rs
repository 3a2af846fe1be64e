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

/// SplitMix64: deterministic test data without a dependency.
pub struct Rng(u64);
impl Rng {
    pub fn new(seed: u64) -> Rng {
        Rng(seed)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E3779B97F4A7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58476D1CE4E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D049BB133111EB);
        z ^ (z >> 31)
    }
    /// Uniform in [-1, 1).
    pub fn sym(&mut self) -> f32 {
        ((self.next_u64() >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
    }
    pub fn vec(&mut self, n: usize, scale: f32) -> Vec<f32> {
        (0..n).map(|_| self.sym() * scale).collect()
    }
}
