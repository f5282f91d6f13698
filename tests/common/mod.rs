//! Helpers shared by the whole-flow tests.

use std::process::Command;

/// The `drivetune` binary with its own data folder, so tests never touch the
/// user's logs or memory.
pub fn drivetune(tag: &str) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_drivetune"));
    let dir = std::env::temp_dir().join(format!("drivetune-{tag}-test-{}", std::process::id()));
    c.arg("--data-dir").arg(dir);
    c
}
