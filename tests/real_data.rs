//! The real environment maps of scripts/fetch-data.sh (CC0 HDRIs shipped in Debian's
//! blender-data), fetched by scripts/fetch-data.sh into data/ (CI runs it
//! first). Without data/ these tests say so and pass, except in CI.
use std::path::PathBuf;

use nbf::sphere::envmap::load_equirect;

const MAPS: [&str; 8] = [
    "city",
    "courtyard",
    "forest",
    "interior",
    "night",
    "studio",
    "sunrise",
    "sunset",
];

fn data_dir() -> Option<PathBuf> {
    let d = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("data/envmaps");
    if d.join("city.exr").exists() {
        return Some(d);
    }
    assert!(
        std::env::var_os("CI").is_none(),
        "data/envmaps is missing in CI: run scripts/fetch-data.sh"
    );
    eprintln!("SKIPPED: no data/envmaps (run scripts/fetch-data.sh)");
    None
}

#[test]
fn real_maps_keep_their_energy_within_one_percent() {
    let Some(dir) = data_dir() else { return };
    for name in MAPS {
        let path = dir.join(format!("{name}.exr"));
        let (eq, report) = load_equirect(&path).unwrap_or_else(|e| panic!("{e}"));
        let before = eq.integral();
        let m = eq.to_octahedral(128, 4);
        let after = m.integral();
        let max = eq.rgb.iter().flatten().fold(0f32, |a, &b| a.max(b));
        println!(
            "{name:>9}: {}x{}, max {max:9.1}, {} negative texels clamped, integral RGB {:.3} {:.3} {:.3} -> {:.3} {:.3} {:.3}",
            eq.width,
            eq.height,
            report.negative_clamped,
            before[0],
            before[1],
            before[2],
            after[0],
            after[1],
            after[2]
        );
        for c in 0..3 {
            assert!(
                (after[c] - before[c]).abs() <= 0.01 * before[c].abs(),
                "{name} channel {c}: {} vs {}",
                after[c],
                before[c]
            );
        }
    }
}
