//! What the benches share.

/// Whether this is a measuring run. `cargo bench` passes `--bench` to a
/// bench binary, `cargo test --all-targets` does not: there each bench runs
/// once at its smallest size, only to check that it still works, so CI
/// does not spend minutes measuring.
pub fn measuring() -> bool {
    std::env::args().any(|a| a == "--bench")
}
