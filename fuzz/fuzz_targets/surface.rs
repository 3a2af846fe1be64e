//! The baked surface file's reader on arbitrary bytes. As for the latent
//! cache, the target also recomputes the checksum over the fuzzer's bytes
//! to reach the checks behind it.
#![no_main]
use libfuzzer_sys::fuzz_target;
use nbf::precompute::surface_file::parse_surface_file;

fuzz_target!(|data: &[u8]| {
    let p = std::path::Path::new("fuzz.nbfsurf");
    let _ = parse_surface_file(data, p);
    if data.len() >= 84 {
        let mut b = data.to_vec();
        b[..8].copy_from_slice(b"NBFSURF\x01");
        let n = b.len();
        let h = nbf::hash::fnv1a_of(&b[..n - 8]);
        b[n - 8..].copy_from_slice(&h.to_le_bytes());
        if let Ok(s) = parse_surface_file(&b, p) {
            // What a read surface promises: indices inside, data sized.
            let points = s.surface.len();
            let m = &s.surface.mesh;
            assert!(m.triangles.iter().flatten().all(|&i| (i as usize) < points));
            assert_eq!(s.latents.data.len(), points * s.latents.latent);
            assert_eq!(s.surface.point_materials.len(), points);
        }
    }
});
