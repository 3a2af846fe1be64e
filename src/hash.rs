//! Hashing and seeded random numbers without a dependency: the same bytes
//! give the same key, the same seed the same numbers, on every machine and
//! run (cache keys, fingerprints, checksums, seeded data and tests).

/// FNV-1a's offset basis: the hash of no bytes.
pub const FNV_OFFSET: u64 = 0xcbf29ce484222325;

/// Adds `bytes` to the FNV-1a (64-bit) hash `h`.
pub fn fnv1a(h: &mut u64, bytes: &[u8]) {
    for &b in bytes {
        *h ^= b as u64;
        *h = h.wrapping_mul(0x100000001b3);
    }
}

/// The FNV-1a (64-bit) hash of `bytes`.
pub fn fnv1a_of(bytes: &[u8]) -> u64 {
    let mut h = FNV_OFFSET;
    fnv1a(&mut h, bytes);
    h
}

/// FNV-1a's step on 8-byte little-endian words (the tail zero-padded, then
/// the length): a checksum of large buffers several times faster than the
/// byte-wise hash, for cache files of hundreds of megabytes. Not FNV-1a's
/// value.
pub fn fnv1a_words(bytes: &[u8]) -> u64 {
    let mut h = FNV_OFFSET;
    let mut words = bytes.chunks_exact(8);
    for w in &mut words {
        h ^= u64::from_le_bytes(w.try_into().expect("8 bytes"));
        h = h.wrapping_mul(0x100000001b3);
    }
    let mut tail = [0u8; 8];
    tail[..words.remainder().len()].copy_from_slice(words.remainder());
    for w in [u64::from_le_bytes(tail), bytes.len() as u64] {
        h ^= w;
        h = h.wrapping_mul(0x100000001b3);
    }
    h
}

/// SplitMix64 (Steele, Lea, Flood 2014): statistically good 64-bit numbers
/// from any seed, one addition and three mixes per number.
#[derive(Clone, Debug)]
pub struct SplitMix64(pub u64);

impl SplitMix64 {
    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E3779B97F4A7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58476D1CE4E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D049BB133111EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1) on a 2⁻²⁴ grid (exact in f32).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 40) as f64 / (1u64 << 24) as f64
    }
}

/// Knuth's MMIX linear congruential generator: the cheapest seeded stream,
/// for test data and benches where quality hardly matters (its high bits
/// only are used).
#[derive(Clone, Debug)]
pub struct Lcg(pub u64);

impl Lcg {
    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        self.0
    }
    /// Uniform in [0, 1) on a 2⁻²⁴ grid (exact in f32).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 40) as f64 / (1u64 << 24) as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_values() {
        // FNV-1a test vectors (the reference's "" and "a").
        assert_eq!(fnv1a_of(b""), 0xcbf29ce484222325);
        assert_eq!(fnv1a_of(b"a"), 0xaf63dc4c8601ec8c);
        // SplitMix64 from seed 0 (the reference implementation's first output).
        assert_eq!(SplitMix64(0).next_u64(), 0xe220a8397b1dcdaf);
        let mut l = Lcg(0);
        assert_eq!(l.next_u64(), 1442695040888963407);
        let u = l.unit();
        assert!((0.0..1.0).contains(&u) && u == (u as f32) as f64);
    }
}
