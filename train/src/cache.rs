//! A folder of f32 matrices that the head stage computes from a fixed
//! encoder and fixed data files: the latents of a shard's lights or pixels
//! and a light shard's table of targets. Each file is keyed by a hash of
//! what it is computed from (the encoder's bytes, the shard's bytes, the
//! light rule, the feature degree, the per-pixel shards), so a later pass on
//! the same data — or the other head on the same lights, or a longer light
//! stream that begins with the same shards — reads it back instead of
//! encoding and integrating again. A file that is missing, truncated,
//! corrupt or written for another key is a miss: the matrix is recomputed
//! and the file written again.
//!
//! Layout (little-endian): magic `NBFMAT\0\1`, key (u64), rows (u64),
//! columns (u64), rows × columns f32, then a checksum (u64,
//! [`nbf::hash::fnv1a_words`] of everything before it).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use nbf::error::{Error, Result};
use nbf::hash::fnv1a_words;

const MAGIC: &[u8; 8] = b"NBFMAT\x00\x01";
const HEADER: usize = 32;

/// The matrices of one cache folder, with counts of what was read back.
pub struct MatrixCache {
    dir: PathBuf,
    hits: AtomicUsize,
    misses: AtomicUsize,
}

impl MatrixCache {
    /// The matrices under `dir`/train.
    pub fn new(dir: &Path) -> MatrixCache {
        MatrixCache {
            dir: dir.join("train"),
            hits: AtomicUsize::new(0),
            misses: AtomicUsize::new(0),
        }
    }

    /// The file of matrix `what` (a short name: "light-rows", "targets") under `key`.
    pub fn path(&self, what: &str, key: u64) -> PathBuf {
        self.dir.join(format!("{what}-{key:016x}.nbfmat"))
    }

    /// (read back, computed) since the cache was opened.
    pub fn counts(&self) -> (usize, usize) {
        (
            self.hits.load(Ordering::Relaxed),
            self.misses.load(Ordering::Relaxed),
        )
    }

    /// Adds reads and computations done outside [`MatrixCache::get_or`].
    pub fn count(&self, hits: usize, misses: usize) {
        self.hits.fetch_add(hits, Ordering::Relaxed);
        self.misses.fetch_add(misses, Ordering::Relaxed);
    }

    /// The matrix `what` of `key` with `cols` columns when its file holds one
    /// intact; None otherwise (missing, truncated, corrupt, another key or
    /// shape).
    pub fn read(&self, what: &str, key: u64, cols: usize) -> Option<Vec<f32>> {
        let b = std::fs::read(self.path(what, key)).ok()?;
        parse(&b, key, cols)
    }

    /// Writes the matrix `what` of `key` (rows × `cols`, row-major)
    /// atomically: a temporary file renamed into place, so that a reader
    /// never sees half of one.
    pub fn write(&self, what: &str, key: u64, cols: usize, data: &[f32]) -> Result<()> {
        let path = self.path(what, key);
        std::fs::create_dir_all(&self.dir).map_err(Error::io(&self.dir))?;
        let rows = data.len().checked_div(cols).unwrap_or(0);
        let mut b = Vec::with_capacity(HEADER + 4 * data.len() + 8);
        b.extend_from_slice(MAGIC);
        for v in [key, rows as u64, cols as u64] {
            b.extend_from_slice(&v.to_le_bytes());
        }
        b.extend_from_slice(bytemuck::cast_slice(data));
        let h = fnv1a_words(&b);
        b.extend_from_slice(&h.to_le_bytes());
        let tmp = path.with_extension(format!("tmp{}", std::process::id()));
        std::fs::write(&tmp, &b).map_err(Error::io(&tmp))?;
        std::fs::rename(&tmp, &path).map_err(Error::io(&path))
    }

    /// The cached matrix, or `compute`'s (written to the cache). `compute`
    /// must return a whole number of rows of `cols`.
    pub fn get_or(
        &self,
        what: &str,
        key: u64,
        cols: usize,
        compute: impl FnOnce() -> candle_core::Result<Vec<f32>>,
    ) -> candle_core::Result<Vec<f32>> {
        if let Some(m) = self.read(what, key, cols) {
            self.hits.fetch_add(1, Ordering::Relaxed);
            return Ok(m);
        }
        self.misses.fetch_add(1, Ordering::Relaxed);
        let m = compute()?;
        self.write(what, key, cols, &m)
            .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
        Ok(m)
    }
}

/// The matrix in a cache file's bytes `b` when they hold one of `key` with
/// `cols` columns: every length is checked before it is used.
pub fn parse(b: &[u8], key: u64, cols: usize) -> Option<Vec<f32>> {
    if b.len() < HEADER + 8 || &b[..8] != MAGIC {
        return None;
    }
    let u64_at = |o: usize| u64::from_le_bytes(b[o..o + 8].try_into().expect("8 bytes"));
    let (stored, rows, stored_cols) = (u64_at(8), u64_at(16), u64_at(24));
    let values = rows.checked_mul(stored_cols)?;
    let want = values.checked_mul(4)?.checked_add((HEADER + 8) as u64)?;
    if stored != key || stored_cols != cols as u64 || b.len() as u64 != want {
        return None;
    }
    let end = b.len() - 8;
    if fnv1a_words(&b[..end]).to_le_bytes() != b[end..] {
        return None;
    }
    Some(bytemuck::pod_collect_to_vec(&b[HEADER..end]))
}

/// A cache key: FNV-1a of the parts in order, each part's length first so
/// that ("ab", "c") and ("a", "bc") differ.
pub fn key(parts: &[&[u8]]) -> u64 {
    let mut h = nbf::hash::FNV_OFFSET;
    for p in parts {
        nbf::hash::fnv1a(&mut h, &(p.len() as u64).to_le_bytes());
        nbf::hash::fnv1a(&mut h, p);
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_every_defect_is_a_miss() {
        let d = tempfile::tempdir().unwrap();
        let c = MatrixCache::new(d.path());
        let m: Vec<f32> = (0..12).map(|i| i as f32 * 0.5 - 1.0).collect();
        assert!(c.read("t", 7, 3).is_none());
        let got = c.get_or("t", 7, 3, || Ok(m.clone())).unwrap();
        assert_eq!(got, m);
        assert_eq!(c.counts(), (0, 1));
        let got = c.get_or("t", 7, 3, || panic!("must be read back")).unwrap();
        assert_eq!(got, m);
        assert_eq!(c.counts(), (1, 1));
        // Another key, another width: misses.
        assert!(c.read("t", 8, 3).is_none());
        let b = std::fs::read(c.path("t", 7)).unwrap();
        assert!(parse(&b, 7, 4).is_none());
        assert!(parse(&b, 6, 3).is_none());
        // Truncated anywhere, or any byte flipped: a miss, never a panic.
        for cut in 0..b.len() {
            assert!(parse(&b[..cut], 7, 3).is_none(), "truncated at {cut}");
        }
        for i in 0..b.len() {
            let mut x = b.clone();
            x[i] ^= 0x10;
            assert!(parse(&x, 7, 3).is_none(), "byte {i} flipped");
        }
        assert_eq!(parse(&b, 7, 3).unwrap(), m);
    }

    #[test]
    fn keys_separate_their_parts() {
        assert_ne!(key(&[b"ab", b"c"]), key(&[b"a", b"bc"]));
        assert_eq!(key(&[b"ab", b"c"]), key(&[b"ab", b"c"]));
    }
}
