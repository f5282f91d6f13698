//! Helpers shared by the whole-flow tests (each test binary uses some of them).
#![allow(dead_code)]

use std::process::Command;

/// The `drivetune` binary with its own data folder, so tests never touch the
/// user's logs or memory.
pub fn drivetune(tag: &str) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_drivetune"));
    let dir = std::env::temp_dir().join(format!("drivetune-{tag}-test-{}", std::process::id()));
    c.arg("--data-dir").arg(dir);
    c
}

/// Runs a command that must succeed and print one JSON object.
pub fn json_output(cmd: &mut Command) -> serde_json::Value {
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("stdout is one JSON object")
}
