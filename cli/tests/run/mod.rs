//! Running the `nbf` binary from the command-line tests.
#![allow(dead_code)]

use std::process::{Command, Output};

/// `nbf ARGS`, its output captured.
pub fn nbf(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_nbf"))
        .args(args)
        .output()
        .expect("run nbf")
}

/// The standard output of a run that succeeded without a validation message.
pub fn ok(out: &Output) -> String {
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    assert!(!stderr.contains("[vulkan validation]"), "{stderr}");
    stdout
}

/// The standard error of a run that failed.
pub fn failed(out: &Output) -> String {
    assert!(
        !out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    String::from_utf8_lossy(&out.stderr).into_owned()
}
