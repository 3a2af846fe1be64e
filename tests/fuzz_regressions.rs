//! Every input a fuzz target (fuzz/) once crashed on, kept in
//! fuzz/regressions/TARGET/, fed again to the same reader: it must answer
//! with a value or an error, not a panic. (The fuzz runs themselves are in
//! .ci/run: cargo fuzz on the committed seed corpus.)
use std::path::Path;

fn inputs(target: &str) -> Vec<(String, Vec<u8>)> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fuzz/regressions")
        .join(target);
    let Ok(rd) = std::fs::read_dir(&dir) else {
        return Vec::new();
    };
    let mut v: Vec<(String, Vec<u8>)> = rd
        .map(|e| {
            let p = e.unwrap().path();
            (p.display().to_string(), std::fs::read(&p).unwrap())
        })
        .collect();
    v.sort();
    v
}

#[test]
fn meshes_that_crashed_the_parsers() {
    let ply = inputs("mesh_ply");
    assert!(!ply.is_empty(), "the ply-rs header overflow is kept");
    for (name, b) in ply {
        let r = nbf::scene::Mesh::from_ply_bytes(&b, Path::new(&name));
        let e = r.expect_err(&name).to_string();
        assert!(e.contains(&name), "{e}");
        println!("{e}");
    }
    for (name, b) in inputs("mesh_obj") {
        // tobj 4 multiplies a face's normal index unchecked: with overflow
        // checks on it panics (the fuzz run with -a found it); nbf's release
        // builds wrap, and the bounds check after it refuses the index.
        let r = nbf::scene::Mesh::from_obj_bytes(&b, Path::new(&name));
        println!(
            "{name}: {:?}",
            r.as_ref()
                .map(|m| m.0.triangles.len())
                .map_err(|e| e.to_string())
        );
    }
}

#[test]
fn other_readers_regressions() {
    let spec = nbf::nn::NetSpec::default();
    for (name, b) in inputs("weights") {
        let _ = nbf::nn::MlpWeights::from_bytes(&b, Path::new(&name), "dpi", &spec.dpi);
        let _ = nbf::nn::MlpWeights::head_from_bytes(&b, Path::new(&name), "dpi", &spec.dpi);
        let _ = nbf::nn::ConvWeights::from_bytes(&b, Path::new(&name), "encoder", &spec.encoder);
    }
    for (name, b) in inputs("cache") {
        let _ = nbf::precompute::parse_cache(&b, Path::new(&name), 0);
    }
    for (name, b) in inputs("envmap") {
        if let Some((&pick, rest)) = b.split_first() {
            let ext = if pick & 1 == 0 { "hdr" } else { "exr" };
            let _ = nbf::sphere::envmap::load_equirect_bytes(rest, ext, Path::new(&name));
        }
    }
}
