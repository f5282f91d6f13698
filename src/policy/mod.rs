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

pub use crate::domain::{ActionMatrix, Param, Style};

pub use crate::domain::ParseMatrixError;
pub use builtin::BuiltinModel;
pub use envelope::EnvelopeOutcome;
pub use envelope::{Clamp, ClampReason, Envelope};
pub(crate) use model::MAX_INSTRUCTION_CHARS;
pub use model::PolicyError;
pub use model::Proposal;
pub use model::{HistoryEntry, PolicyDecision, PolicyInput, PolicyModel, decide};
pub use placement::Placement;
pub use prompt::system_message;
pub use ranges::Direction;
pub use ranges::Interval;
pub use ranges::ParamRange;
pub use ranges::Ranges;
pub use understanding::UnderstandingError;
pub use understanding::{SentenceEncoder, Understanding};
