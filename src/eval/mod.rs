//! Evaluation: per-trip metrics (the paper's Table 1 columns), command and
//! scenario alignment, the driving score, and the `eval drive` experiment.

mod alignment;
mod alignment_eval;
pub mod dataset;
mod drive;
mod instructions;
mod metrics;
mod passenger;
mod plot;
mod score;
mod stats;
mod study;

pub use alignment::{command_alignment, more_conservative, style_hit};

pub use alignment_eval::AlignmentItem;
pub use alignment_eval::AlignmentReport;
pub use alignment_eval::{ModelPolicy, nearest_style, run_alignment};
pub use drive::Decided;
pub use drive::DriveReport;
pub use drive::TableRow;
pub use drive::TripRecord;
pub use drive::{DriveContext, DriveOptions, DrivePolicy, FixedPolicy, run_drive};
pub use instructions::InstructionError;
pub use instructions::{Instruction, parse_instructions, read_instructions};
pub use metrics::{Metric, TripMetrics, min_ttc, trip_metrics, variance};
pub use passenger::Discomfort;
pub use passenger::PassengerError;
pub use passenger::Phrases;
pub use passenger::SimulatedPassenger;
pub use passenger::StudyInstruction;
pub use passenger::Tolerance;
pub use score::ScoreWeights;
pub use score::driving_score;
pub use stats::Wilcoxon;
pub use study::LevelRates;
pub use study::MetricTest;
pub use study::Ratings;
pub use study::StudyError;
pub use study::StudyTrip;
pub use study::TakeoverRates;
pub use study::{Arm, StudyOptions, StudyReport, StudySystem, run_study};
