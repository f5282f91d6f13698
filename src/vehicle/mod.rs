//! The car side of the drive-by-wire link: the safety layer every outgoing
//! command frame passes, and the checks every incoming frame passes.

mod live;
mod safety;

pub use live::{
    LiveLoop, LiveReport, LoopCommand, LoopEnd, Pacing, STOP_DECEL, Takeover, Telemetry,
    WATCHDOG_PERIODS,
};
pub use safety::{SafetyError, SafetyLayer, SafetyLimits};
