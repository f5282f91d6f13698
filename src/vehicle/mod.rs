//! The car side of the drive-by-wire link: the safety layer every outgoing
//! command frame passes, and the checks every incoming frame passes.

mod live;
mod safety;

pub use live::{LiveLoop, LiveReport, LoopEnd, Pacing, Takeover, Telemetry};
pub(crate) use live::{LoopCommand, WATCHDOG_PERIODS};
pub use safety::{SafetyError, SafetyLayer, SafetyLimits};
