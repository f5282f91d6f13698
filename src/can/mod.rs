//! Drive-by-wire over CAN: the DBC that defines the messages, and a codec that
//! turns physical signal values into frame bytes and back exactly as the DBC
//! says (bit position, length, byte order, signedness, factor and offset).

mod candump;
mod dbc;
mod integrity;
mod replay;
pub mod transport;

pub use candump::{format_line, parse_line};

pub use candump::CandumpError;

pub use candump::LoggedFrame;
pub use dbc::CanFrame;
pub use dbc::Dbc;
pub use dbc::DbcError;
pub use dbc::MessageDef;
pub use dbc::SignalDef;
pub use integrity::FrameFault;
pub(crate) use integrity::encode_counted;
pub use integrity::{FrameCheck, RxChecker, checksum};
pub use replay::ReplayError;
pub use replay::ReplayStats;
pub use replay::replay;
