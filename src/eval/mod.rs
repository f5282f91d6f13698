//! Evaluation: per-trip metrics (the paper's Table 1 columns), command and
//! scenario alignment, the driving score, and the `eval drive` experiment.

mod alignment;
mod drive;
mod instructions;
mod metrics;
mod score;

pub use alignment::{command_alignment, more_conservative, param_alignment, style_hit};
pub use drive::{
    run_drive, Decided, DriveContext, DriveOptions, DrivePolicy, DriveReport, FixedPolicy, TableRow, TripRecord,
};
pub use instructions::{parse_instructions, read_instructions, Instruction, InstructionError};
pub use metrics::{jerk, mean_abs, min_ttc, trip_metrics, variance, Metric, TripMetrics};
pub use score::{driving_score, ScoreWeights};
