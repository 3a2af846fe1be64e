//! The `nbf` binary: the main job, `nbf info`, and clear errors.
use std::process::Command;

fn nbf(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_nbf"))
        .args(args)
        .output()
        .expect("run nbf")
}

#[test]
fn main_job_runs_and_checks_itself() {
    let out = nbf(&["--validation", "run", "--size", "48"]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("per-stage GPU time"), "{stdout}");
    assert!(stdout.contains("background untouched: true"), "{stdout}");
    assert!(stdout.contains("check vs scalar reference"), "{stdout}");
    assert!(!String::from_utf8_lossy(&out.stderr).contains("[vulkan validation]"));
}

#[test]
fn info_lists_device_and_variants() {
    let out = nbf(&["--validation", "info"]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}");
    assert!(!String::from_utf8_lossy(&out.stderr).contains("[vulkan validation]"));
    for needle in [
        "llvmpipe",
        "maxStorageBufferRange",
        "storageBuffer16BitAccess",
        "dense_f16s",
    ] {
        assert!(stdout.contains(needle), "missing {needle:?} in:\n{stdout}");
    }
    let out = nbf(&["--validation", "--precision", "f32", "info"]);
    assert!(String::from_utf8_lossy(&out.stdout).contains("dense_f32"));
}

#[test]
fn unknown_device_and_precision_are_clear_errors() {
    let out = nbf(&["--device", "no-such-gpu", "info"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("no Vulkan device matches") && err.contains("available"),
        "{err}"
    );
    let out = nbf(&["--precision", "f8", "info"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown precision"));
}

#[test]
fn no_vulkan_driver_names_the_package() {
    // Point the loader at no driver at all: the error must say what to install.
    let out = Command::new(env!("CARGO_BIN_EXE_nbf"))
        .arg("run")
        .env("VK_ICD_FILENAMES", "/nonexistent/icd.json")
        .env("VK_DRIVER_FILES", "/nonexistent/icd.json")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("mesa-vulkan-drivers"), "{err}");
}
