//! The `drivetune` binary: one CLI, subcommands per box of the paper.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};

use drivetune::eval::{
    DriveContext, DriveOptions, DrivePolicy, FixedPolicy, read_instructions, run_drive,
};
use drivetune::policy::ActionMatrix;
use drivetune::sim::Weather;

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
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// Evaluations of the paper's experiments.
    #[command(subcommand)]
    Eval(EvalCommand),
}

#[derive(Subcommand)]
enum EvalCommand {
    /// Drive every scenario × weather × instruction closed-loop and print the Table-1 metrics.
    Drive(DriveArgs),
}

#[derive(Args)]
struct DriveArgs {
    /// `baseline` (the default matrix) or a matrix `kp,ki,kd,w_lat,w_heading,w_steer`.
    #[arg(long, default_value = "baseline")]
    policy: String,
    /// Scenarios to drive (acceleration, lane_change, left_turn); repeat or comma-separate. Default: all.
    #[arg(long, value_delimiter = ',')]
    scenario: Vec<String>,
    /// Weathers (sunny, rain, fog, snow, night); repeat or comma-separate. Default: all.
    #[arg(long, value_delimiter = ',')]
    weather: Vec<String>,
    /// JSONL instruction file: {"text","scenario","style","level","weather"} per line.
    #[arg(long, value_name = "FILE")]
    instructions: Option<PathBuf>,
    /// Write results.json, trips.csv and table.md to this folder.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    json: bool,
    /// Seed of the sensor noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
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
    let cli = Cli::parse();
    let dir = data_dir(cli.data_dir);
    let _guard = init_logging(&dir);
    match cli.command {
        None => demo(),
        Some(Command::Eval(EvalCommand::Drive(args))) => eval_drive(args),
    }
}

fn threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

fn demo() -> Result<()> {
    let ctx = DriveContext::shipped()?;
    println!(
        "drivetune demo — the paper's three scenarios on the simulated RX450h, baseline matrix, sunny"
    );
    println!(
        "(the interactive co-pilot screen is not built yet; see `drivetune --help` for what is)\n"
    );
    let policy = FixedPolicy {
        name: "baseline".into(),
        matrix: ctx.envelope.ranges().default_matrix(),
    };
    let opts = DriveOptions {
        scenarios: vec![],
        weathers: vec![Weather::Sunny],
        instructions: vec![],
        seed: 1,
        threads: threads(),
    };
    let report = run_drive(&ctx, &policy, &opts)?;
    print!("{}", report.markdown());
    Ok(())
}

fn eval_drive(args: DriveArgs) -> Result<()> {
    let ctx = DriveContext::shipped()?;
    let policy: Box<dyn DrivePolicy> = match args.policy.as_str() {
        "baseline" => Box::new(FixedPolicy {
            name: "baseline".into(),
            matrix: ctx.envelope.ranges().default_matrix(),
        }),
        other => {
            let matrix: ActionMatrix = other.parse().with_context(|| {
                format!("--policy '{other}' is neither 'baseline' nor a matrix kp,ki,kd,w_lat,w_heading,w_steer")
            })?;
            if !ctx.envelope.contains(&matrix) {
                eprintln!(
                    "note: the given matrix leaves the safety envelope; the envelope clamps it before driving"
                );
            }
            Box::new(FixedPolicy {
                name: format!("matrix[{other}]"),
                matrix,
            })
        }
    };
    let weathers = args
        .weather
        .iter()
        .map(|w| w.parse::<Weather>().map_err(anyhow::Error::msg))
        .collect::<Result<Vec<_>>>()?;
    let instructions = match &args.instructions {
        Some(path) => read_instructions(path)?,
        None => vec![],
    };
    if args.instructions.is_some() && instructions.is_empty() {
        bail!("the instruction file holds no instructions");
    }
    let opts = DriveOptions {
        scenarios: args.scenario.clone(),
        weathers,
        instructions,
        seed: args.seed,
        threads: threads(),
    };
    let report = run_drive(&ctx, policy.as_ref(), &opts)?;
    tracing::info!(policy = %report.policy, trips = report.trips.len(), elapsed_s = report.elapsed_s, "eval drive finished");
    if let Some(out) = &args.out {
        std::fs::create_dir_all(out)
            .with_context(|| format!("cannot create output folder {}", out.display()))?;
        let write = |name: &str, text: String| {
            let path = out.join(name);
            std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))
        };
        write("results.json", serde_json::to_string_pretty(&report)?)?;
        write("trips.csv", report.csv())?;
        write("table.md", report.markdown())?;
    }
    let mut stdout = std::io::stdout().lock();
    if args.json {
        writeln!(stdout, "{}", serde_json::to_string(&report)?)?;
    } else {
        write!(stdout, "{}", report.markdown())?;
        writeln!(
            stdout,
            "\n{} trips in {:.1} s",
            report.trips.len(),
            report.elapsed_s
        )?;
    }
    Ok(())
}
