//! The environment map readers (Radiance .hdr by the image crate, OpenEXR
//! by the exr crate, then nbf's checks) on arbitrary bytes; the first byte
//! picks the format.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&pick, rest)) = data.split_first() else {
        return;
    };
    let ext = if pick & 1 == 0 { "hdr" } else { "exr" };
    let p = std::path::Path::new("fuzz.map");
    if let Ok((eq, _)) = nbf::sphere::envmap::load_equirect_bytes(rest, ext, p) {
        assert_eq!(eq.rgb.len(), eq.width * eq.height);
        assert!(eq.rgb.iter().flatten().all(|v| v.is_finite() && *v >= 0.0));
    }
});
