//! The policy side of the paper: the action matrix P, the ranges that define the
//! driving styles, and the safety envelope every matrix passes before a
//! controller sees it.

mod builtin;
mod envelope;
pub mod language;
mod model;
mod placement;
mod prompt;
mod ranges;
pub mod understanding;

pub use crate::domain::{ActionMatrix, Param, ParseMatrixError, Style};
pub use builtin::BuiltinModel;
pub use envelope::{Clamp, ClampReason, Envelope, EnvelopeOutcome};
pub(crate) use model::MAX_INSTRUCTION_CHARS;
pub use model::{
    HistoryEntry, Partial, PolicyDecision, PolicyError, PolicyInput, PolicyModel, Proposal, decide,
    decide_streaming,
};
pub use placement::Placement;
pub use prompt::system_message;
pub use ranges::{Direction, Interval, ParamRange, Ranges};
pub use understanding::{SentenceEncoder, Understanding, UnderstandingError};
