//! The latent cache reader on arbitrary bytes. The checksum rejects almost
//! every mutation, so the target also recomputes it over the fuzzer's
//! bytes (when they are long enough) to reach the checks behind it.
#![no_main]
use libfuzzer_sys::fuzz_target;
use nbf::precompute::parse_cache;

fuzz_target!(|data: &[u8]| {
    let p = std::path::Path::new("fuzz.nbflat");
    let _ = parse_cache(data, p, 7);
    if data.len() >= 48 {
        let mut b = data.to_vec();
        b[..8].copy_from_slice(b"NBFLAT\x00\x01");
        let n = b.len();
        let h = nbf::hash::fnv1a_of(&b[..n - 8]);
        b[n - 8..].copy_from_slice(&h.to_le_bytes());
        let key = u64::from_le_bytes(b[8..16].try_into().unwrap());
        if let Ok(l) = parse_cache(&b, p, key) {
            // What a read cache promises: indices inside the image, data sized.
            let px = l.width as u64 * l.height as u64;
            assert!(l.index.iter().all(|&i| (i as u64) < px));
            assert_eq!(l.data.len(), l.index.len() * l.maps_per_pixel() * l.latent);
        }
    }
});
