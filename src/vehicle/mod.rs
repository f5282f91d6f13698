//! The car side of the drive-by-wire link: the safety layer every outgoing
//! command frame passes, and the checks every incoming frame passes.

mod live;
mod realtime;
mod safety;

pub use live::{LiveLoop, LiveReport, LoopEnd, Pacing, Takeover, TakeoverKind, Telemetry};
pub(crate) use live::{LoopCommand, WATCHDOG_PERIODS};
pub use realtime::{Jitter, RealtimeSettings, RealtimeStatus, enter as enter_realtime};
pub use safety::{Authority, OverrideRules, SafetyError, SafetyLayer, SafetyLimits, Yields};
