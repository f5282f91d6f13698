//! The binary's subcommands, one file each; `main.rs` holds only the clap
//! tree and the dispatch.

use anyhow::Result;

use drivetune::sim::Weather;

pub mod ask;
pub mod can;
pub mod copilot;
pub mod eval;
pub mod lm;
pub mod memory;
pub mod paper;
pub mod scene;
pub mod speech;
pub mod study;
pub mod understanding;
pub mod vehicle;

/// Refuses to go on when the checkout's copy of an asset this command
/// depends on (`None`: every embedded one) differs from what the binary
/// embeds, e.g. a head retrained since the build: the command would
/// measure or export the old one.
pub(crate) fn require_built_from_checkout(only: Option<&[&str]>, doing: &str) -> Result<()> {
    let stale: Vec<&str> = drivetune::assets::stale_in_checkout()
        .into_iter()
        .filter(|path| only.is_none_or(|o| o.contains(path)))
        .collect();
    if stale.is_empty() {
        return Ok(());
    }
    anyhow::bail!(
        "assets/{} changed since this binary was built, and {doing} would use the old one; \
         rebuild (cargo build --release) first",
        stale.join(", assets/")
    )
}

pub(crate) fn parse_weather(w: &str) -> Result<Weather> {
    w.parse::<Weather>().map_err(anyhow::Error::msg)
}
