//! The `drivetune` binary: one CLI, subcommands per box of the paper.

use std::path::{Path, PathBuf};

use anyhow::Result;

/// Standard output that a closed pipe (`drivetune ... | head`) ends quietly
/// instead of panicking.
macro_rules! outln {
    ($($arg:tt)*) => {{
        let _ = writeln!(std::io::stdout(), $($arg)*);
    }};
}
macro_rules! out {
    ($($arg:tt)*) => {{
        let _ = write!(std::io::stdout(), $($arg)*);
    }};
}
use clap::{Parser, Subcommand};

mod commands;
use commands::ask::AskArgs;
use commands::can::CanCommand;
use commands::copilot::CopilotArgs;
use commands::eval::EvalCommand;
use commands::memory::{MemoryArgs, MemoryCommand};
use commands::scene::{DatasetCommand, SceneCommand};
use commands::speech::TranscribeArgs;
use commands::vehicle::{DriveTripArgs, SimCommand};

#[derive(Parser)]
#[command(
    name = "drivetune",
    version,
    about = "In-cabin co-pilot: a passenger's words and the road scene become the PID/MPC parameters of the car (Cui et al., CVPR 2025)",
    long_about = "drivetune turns what a passenger says and what the camera sees into the action matrix \
P = [[Kp Ki Kd],[W_l W_h W_s]] of the car's motion controllers.\n\n\
Run without a subcommand for the demo: the paper's three scenarios driven closed-loop \
on the simulated Lexus RX450h with the baseline matrix."
)]
struct Cli {
    /// Where logs and passenger data live (default: $DRIVETUNE_DATA_DIR, else $XDG_DATA_HOME/drivetune, else ~/.local/share/drivetune).
    #[arg(long, global = true, value_name = "DIR")]
    data_dir: Option<PathBuf>,
    #[command(flatten)]
    memory: MemoryArgs,
    #[command(flatten)]
    copilot: CopilotArgs,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// One decision: instruction (+ camera frame) -> reasoning and action matrix.
    Ask(AskArgs),
    /// Evaluations of the paper's experiments.
    #[command(subcommand)]
    Eval(EvalCommand),
    /// Camera frames: analyse one, or regenerate the synthetic set.
    #[command(subcommand)]
    Scene(SceneCommand),
    /// CAN frames through the drive-by-wire DBC.
    #[command(subcommand)]
    Can(CanCommand),
    /// Headless trip: engage, drive the scenario's route over a CAN link, print the metrics, write the candump log.
    Drive(DriveTripArgs),
    /// Simulators.
    #[command(subcommand)]
    Sim(SimCommand),
    /// A passenger's memory: list, show, search, rate, forget, export, import, reembed.
    #[command(subcommand)]
    Memory(MemoryCommand),
    /// Fine-tuning data for a VLM.
    #[command(subcommand)]
    Dataset(DatasetCommand),
    /// Speech to text: a WAV file (or --mic) through whisper.cpp, as push-to-talk does.
    Transcribe(TranscribeArgs),
    /// Train the project's own models.
    #[command(subcommand)]
    Train(TrainCommand),
}

#[derive(Subcommand)]
enum TrainCommand {
    /// The learned reader's head on the sentence encoder, from assets/instructions/train.jsonl
    /// (deterministic; writes assets/policy/understanding_head.json).
    Understanding(commands::understanding::TrainArgs),
    /// The on-board language model's fine-tuning examples (token ids) for
    /// scripts/train_lm.py, which writes the LoRA adapter.
    Lm(commands::lm::LmArgs),
}

fn data_dir(flag: Option<PathBuf>) -> PathBuf {
    flag.or_else(|| std::env::var_os("DRIVETUNE_DATA_DIR").map(PathBuf::from))
        .or_else(|| std::env::var_os("XDG_DATA_HOME").map(|d| PathBuf::from(d).join("drivetune")))
        .or_else(|| {
            std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".local/share/drivetune"))
        })
        .unwrap_or_else(|| PathBuf::from("data"))
}

/// Logs go to `<data dir>/logs/drivetune.log`, never to the terminal.
fn init_logging(dir: &Path) -> Option<tracing_appender::non_blocking::WorkerGuard> {
    let logs = dir.join("logs");
    std::fs::create_dir_all(&logs).ok()?;
    let appender = tracing_appender::rolling::never(&logs, "drivetune.log");
    let (writer, guard) = tracing_appender::non_blocking(appender);
    let filter = tracing_subscriber::EnvFilter::try_from_env("DRIVETUNE_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(writer)
        .with_ansi(false)
        .try_init()
        .ok()?;
    Some(guard)
}

fn main() -> Result<()> {
    let cli = parse_cli();
    let dir = data_dir(cli.data_dir);
    let _guard = init_logging(&dir);
    match cli.command {
        None => commands::copilot::run(&cli.copilot, &cli.memory, &dir),
        Some(Command::Eval(cmd)) => commands::eval::run(cmd, &dir),
        Some(Command::Train(TrainCommand::Understanding(args))) => {
            commands::understanding::train_understanding(args)
        }
        Some(Command::Train(TrainCommand::Lm(args))) => commands::lm::export(args),
        Some(Command::Ask(args)) => commands::ask::run(args, &cli.memory, &dir),
        Some(Command::Memory(cmd)) => commands::memory::run(cmd, &cli.memory, &dir),
        Some(Command::Dataset(cmd)) => commands::scene::dataset(cmd),
        Some(Command::Scene(cmd)) => commands::scene::scene(cmd),
        Some(Command::Transcribe(args)) => commands::speech::run(args, &dir),
        Some(Command::Can(cmd)) => commands::can::can(cmd),
        Some(Command::Drive(args)) => commands::vehicle::drive_trip(args, &dir),
        Some(Command::Sim(cmd)) => commands::vehicle::sim(cmd),
    }
}

/// The command line; `--help` also says whether this machine has the speech
/// model and a microphone (probed only when help is asked for).
fn parse_cli() -> Cli {
    use clap::{CommandFactory, FromArgMatches};
    let wants_help = std::env::args()
        .skip(1)
        .any(|a| a == "-h" || a == "--help" || a == "help");
    let mut command = Cli::command();
    if wants_help {
        let status = format!(
            "{}\n{}",
            commands::speech::status_line(),
            commands::understanding::help_line()
        );
        command = command
            .after_help(status.clone())
            .mut_subcommand("transcribe", |c| c.after_help(status));
    }
    let matches = command.get_matches();
    Cli::from_arg_matches(&matches).unwrap_or_else(|e| e.exit())
}
