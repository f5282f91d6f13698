//! Drive-by-wire over CAN: the DBC that defines the messages, and a codec that
//! turns physical signal values into frame bytes and back exactly as the DBC
//! says (bit position, length, byte order, signedness, factor and offset).

mod candump;
mod dbc;
mod integrity;
mod replay;
pub mod transport;

pub use candump::{CandumpError, LoggedFrame, format_line, parse_line};
pub use dbc::{CanFrame, Dbc, DbcError, MessageDef, SignalDef};
pub(crate) use integrity::encode_counted;
pub use integrity::{FrameCheck, FrameFault, RxChecker, checksum};
pub use replay::{ReplayError, ReplayStats, replay};
