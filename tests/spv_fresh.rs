//! spv/ is committed so that users need no glslang; this test rebuilds every
//! module from glsl/ into a temporary folder and fails when a committed .spv
//! differs, is missing, or is left over. CI installs glslang-tools, so there
//! the test always runs; elsewhere, without glslangValidator, it says so and
//! passes only when CI is unset.
use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

fn spv_files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "spv"))
        .map(|p| {
            (
                p.file_name().unwrap().to_string_lossy().into_owned(),
                std::fs::read(&p).unwrap(),
            )
        })
        .collect()
}

#[test]
fn committed_spirv_is_built_from_the_current_glsl() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    if Command::new("glslangValidator")
        .arg("--version")
        .output()
        .is_err()
    {
        assert!(
            std::env::var_os("CI").is_none(),
            "glslangValidator is missing in CI (apt-get install glslang-tools)"
        );
        eprintln!("SKIPPED: glslangValidator not installed, cannot check spv/ against glsl/");
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let out = Command::new("bash")
        .arg(root.join("scripts/build-spv.sh"))
        .arg(tmp.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "build-spv.sh failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let fresh = spv_files(tmp.path());
    let committed = spv_files(&root.join("spv"));
    assert!(!fresh.is_empty());
    let names = |m: &BTreeMap<String, Vec<u8>>| m.keys().cloned().collect::<Vec<_>>();
    assert_eq!(
        names(&committed),
        names(&fresh),
        "spv/ and the modules built from glsl/ differ in names"
    );
    for (name, bytes) in &fresh {
        assert!(
            committed[name] == *bytes,
            "spv/{name} is stale: glsl/ changed without running scripts/build-spv.sh"
        );
    }
}
