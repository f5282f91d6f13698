//! The policy side of the paper: the action matrix P, the ranges that define the
//! driving styles, and the safety envelope every matrix passes before a
//! controller sees it.

mod envelope;
mod matrix;
mod ranges;

pub use envelope::{Clamp, ClampReason, Envelope, EnvelopeOutcome};
pub use matrix::{ActionMatrix, Param, ParseMatrixError};
pub use ranges::{Direction, Interval, ParamRange, Ranges, Style};
