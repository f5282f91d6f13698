//! The binary's subcommands, one file each; `main.rs` holds only the clap
//! tree and the dispatch.

use anyhow::{Result, bail};

use drivetune::sim::{Scenario, Weather};

pub mod ask;
pub mod can;
pub mod copilot;
pub mod eval;
pub mod memory;
pub mod scene;
pub mod speech;
pub mod study;
pub mod understanding;
pub mod vehicle;

pub(crate) fn parse_weather(w: &str) -> Result<Weather> {
    w.parse::<Weather>().map_err(anyhow::Error::msg)
}

pub(crate) fn check_scenario(s: &Option<String>) -> Result<()> {
    match s {
        Some(s) if !Scenario::NAMES.contains(&s.as_str()) => bail!(
            "unknown scenario '{s}' (expected one of {})",
            Scenario::NAMES.join(", ")
        ),
        _ => Ok(()),
    }
}
