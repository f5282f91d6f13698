//! Helpers shared by the whole-flow tests (each test binary uses some of them).
#![allow(dead_code)]

use std::process::Command;

/// The `drivetune` binary with its own data folder, so tests never touch the
/// user's logs or memory.
pub fn drivetune(tag: &str) -> Command {
    static SWEPT: std::sync::Once = std::sync::Once::new();
    SWEPT.call_once(|| sweep_stale_data_dirs(&std::env::temp_dir()));
    let mut c = Command::new(env!("CARGO_BIN_EXE_drivetune"));
    let dir = std::env::temp_dir().join(data_dir_name(tag, std::process::id()));
    c.arg("--data-dir").arg(dir);
    c
}

/// The name of the data folder `drivetune(tag)` gives process `pid`; the
/// sweep below reads the pid back out of it.
pub fn data_dir_name(tag: &str, pid: u32) -> String {
    format!("drivetune-{tag}-test-{pid}")
}

/// Removes the data folders `drivetune(tag)` made for test processes that
/// have ended. Why: the folders of one process are shared by its tests, which
/// run on parallel threads, so none of them can remove its folder when done,
/// and a kept CI machine gathered about 14 of them a run. Only where /proc
/// tells which processes live; a folder whose process still runs is kept.
pub fn sweep_stale_data_dirs(dir: &std::path::Path) {
    if !std::path::Path::new("/proc/self").exists() {
        return;
    }
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let name = entry.file_name();
        let Some(pid) = name
            .to_str()
            .and_then(|n| n.strip_prefix("drivetune-"))
            .and_then(|rest| rest.rsplit_once("-test-"))
            .and_then(|(_, pid)| pid.parse::<u32>().ok())
        else {
            continue;
        };
        if pid != std::process::id() && !std::path::Path::new(&format!("/proc/{pid}")).exists() {
            // Another sweeper may have taken it first: nothing to report.
            let _ = std::fs::remove_dir_all(entry.path());
        }
    }
}

/// Runs a command that must succeed and print one JSON object.
pub fn json_output(cmd: &mut Command) -> serde_json::Value {
    serde_json::from_str(&stdout_of(cmd)).expect("stdout is one JSON object")
}

/// Runs a command that must succeed; its standard output.
pub fn stdout_of(cmd: &mut Command) -> String {
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Says a test is skipped because `what` is missing — except where CI sets
/// DRIVETUNE_REQUIRE_MODELS, which fetched everything: there it fails.
pub fn skip_when_missing(what: &str) {
    assert!(
        std::env::var_os("DRIVETUNE_REQUIRE_MODELS").is_none(),
        "{what}, and DRIVETUNE_REQUIRE_MODELS is set"
    );
    eprintln!("SKIPPED: {what}");
}

/// A model file `scripts/fetch_models.py FETCH` puts under models/, when it is there.
pub fn fetched_model(file: &str, fetch: &str) -> Option<std::path::PathBuf> {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("models")
        .join(file);
    if path.exists() {
        return Some(path);
    }
    skip_when_missing(&format!(
        "{} is missing; run `python3 scripts/fetch_models.py {fetch}`",
        path.display()
    ));
    None
}

/// The model tests of one binary take turns. ggml's worker threads spin
/// while they wait for each other, so four whisper/llama runs sharing CI's two
/// cores slowed one another about tenfold (a llama test: 6 s alone, over its
/// 60 s budget beside the other three on CI). Each measures a model, not the
/// scheduler.
static MODEL_CORES: std::sync::Mutex<()> = std::sync::Mutex::new(());

pub fn take_the_cores() -> std::sync::MutexGuard<'static, ()> {
    // A test that failed while holding the cores poisoned nothing it owns.
    MODEL_CORES
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

pub mod seaweed;
