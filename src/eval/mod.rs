//! Evaluation: per-trip metrics (the paper's Table 1 columns), command and
//! scenario alignment, the driving score, and the `eval drive` experiment.

mod alignment;
mod alignment_eval;
pub mod dataset;
mod drive;
mod instructions;
mod metrics;
mod paper;
mod passenger;
mod plot;
mod score;
mod stats;
mod study;

pub use alignment::{command_alignment, more_conservative, style_hit};
pub use alignment_eval::{
    AlignmentItem, AlignmentReport, ModelPolicy, nearest_style, run_alignment,
};
pub use drive::{
    Decided, DriveContext, DriveOptions, DrivePolicy, DriveReport, FixedPolicy, TableRow,
    TripRecord, map_on_threads, run_drive,
};
pub use instructions::{
    Instruction, InstructionError, parse_instructions, read_instruction_files, read_instructions,
    reader_corpus, request_key, without_repeats_of,
};
pub use metrics::{Metric, TripMetrics, min_ttc, peak_jerk_of_means, trip_metrics, variance};
pub use paper::{
    AblationRow, AlignmentRow, FidelityRow, LatencyRow, PaperNumbers, PaperReport, PaperSettings,
    Provenance, RatingRow, RunSize, Spread, Table1Row, TakeoverRow, study_tables, table1,
    trace_figure,
};
pub use passenger::{
    Discomfort, PassengerError, Phrases, SimulatedPassenger, StudyInstruction, Tolerance,
};
pub use score::{ScoreWeights, driving_score};
pub use stats::Wilcoxon;
pub use study::{
    Arm, LevelRates, MetricTest, Ratings, StudyError, StudyOptions, StudyReport, StudySystem,
    StudyTrip, TakeoverRates, run_study,
};
