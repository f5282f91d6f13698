//! Evaluation: per-trip metrics (the paper's Table 1 columns), command and
//! scenario alignment, the driving score, and the `eval drive` experiment.

mod alignment;
mod alignment_eval;
mod drive;
mod instructions;
mod metrics;
mod score;

pub use alignment::{command_alignment, more_conservative, param_alignment, style_hit};
pub use alignment_eval::{
    AlignmentItem, AlignmentReport, FrameSet, ModelPolicy, nearest_style, run_alignment,
};
pub use drive::{
    Decided, DriveContext, DriveOptions, DrivePolicy, DriveReport, FixedPolicy, TableRow,
    TripRecord, run_drive,
};
pub use instructions::{Instruction, InstructionError, parse_instructions, read_instructions};
pub use metrics::{Metric, TripMetrics, jerk, mean_abs, min_ttc, trip_metrics, variance};
pub use score::{ScoreWeights, driving_score};
