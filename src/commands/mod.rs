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

pub(crate) fn parse_weather(w: &str) -> Result<Weather> {
    w.parse::<Weather>().map_err(anyhow::Error::msg)
}
