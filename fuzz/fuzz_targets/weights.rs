//! The weights loader on arbitrary bytes: every network's spec, fp16 and
//! fp32 files alike. Must return Ok or an error, never panic.
#![no_main]
use libfuzzer_sys::fuzz_target;
use nbf::nn::{ConvWeights, MlpWeights, NetSpec};
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let spec = NetSpec::default();
    let p = Path::new("fuzz.safetensors");
    let _ = MlpWeights::from_bytes(data, p, "dpi", &spec.dpi);
    let _ = MlpWeights::head_from_bytes(data, p, "dpi", &spec.dpi);
    let _ = MlpWeights::from_bytes(data, p, "rotation", &spec.rotation);
    let _ = ConvWeights::from_bytes(data, p, "encoder", &spec.encoder);
    let _ = ConvWeights::from_bytes(data, p, "decoder", &spec.decoder);
});
