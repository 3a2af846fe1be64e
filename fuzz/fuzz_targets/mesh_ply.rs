//! The PLY loader (ply-rs + nbf's checks and repairs) on arbitrary bytes.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok((m, _)) = nbf::scene::Mesh::from_ply_bytes(data, std::path::Path::new("fuzz.ply")) {
        let nv = m.positions.len() as u32;
        assert!(m.triangles.iter().flatten().all(|&i| i < nv));
        assert!(m.positions.iter().all(|p| p.is_finite()));
        assert_eq!(m.normals.len(), m.positions.len());
    }
});
