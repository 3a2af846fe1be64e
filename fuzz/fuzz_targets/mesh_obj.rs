//! The OBJ loader (tobj + nbf's checks and repairs) on arbitrary bytes.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok((m, _)) = nbf::scene::Mesh::from_obj_bytes(data, std::path::Path::new("fuzz.obj")) {
        // What a loaded mesh promises: indices in range, finite vertices, unit normals.
        let nv = m.positions.len() as u32;
        assert!(m.triangles.iter().flatten().all(|&i| i < nv));
        assert!(m.positions.iter().all(|p| p.is_finite()));
        assert_eq!(m.normals.len(), m.positions.len());
        assert_eq!(m.material_ids.len(), m.triangles.len());
        assert!(m.material_ids.iter().all(|&i| (i as usize) < m.materials.len().max(1)));
    }
});
