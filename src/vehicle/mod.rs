//! The car side of the drive-by-wire link: the safety layer every outgoing
//! command frame passes, and the checks every incoming frame passes.

mod safety;

pub use safety::{
    FrameCheck, FrameFault, RxChecker, SafetyError, SafetyLayer, SafetyLimits, checksum,
};
