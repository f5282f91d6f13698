//! The `drivetune` binary: one CLI, subcommands per box of the paper.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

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
use clap::{Args, Parser, Subcommand};

mod commands;
use commands::memory::{MemoryArgs, MemoryCommand};
use commands::speech::TranscribeArgs;

use drivetune::eval::Instruction;
use drivetune::eval::{
    DriveContext, DriveOptions, DrivePolicy, FixedPolicy, FrameSet, ModelPolicy, nearest_style,
    read_instructions, run_alignment, run_drive,
};
use drivetune::policy::{ActionMatrix, BuiltinModel, PolicyInput, Style, decide, system_message};
use drivetune::scene::{SceneDescription, analyse, load_frame, synth};
use drivetune::sim::{Scenario, Weather};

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

/// The co-pilot screen (no subcommand). Ctrl-T is push-to-talk when the
/// speech model and a microphone are there (see the end of --help); typing
/// always works.
#[derive(Args)]
struct CopilotArgs {
    /// The passenger (profiles/NAME.toml or <data dir>/profiles/NAME.toml).
    #[arg(long, default_value = "demo")]
    user: String,
    /// Scenario the simulated vehicle drives.
    #[arg(long, default_value = "left_turn")]
    scenario: String,
    /// Weather of the simulated drive.
    #[arg(long, default_value = "sunny")]
    weather: String,
    /// Vehicle link: udp:HOST:PORT or socketcan:IFACE (default: the simulated vehicle in-process, --sim).
    #[arg(long, value_name = "LINK")]
    can: Option<String>,
    /// The simulated vehicle in-process (the default).
    #[arg(long)]
    sim: bool,
    /// The policy backend: the built-in model, or the language model of assets/llm/model.toml
    /// (loaded in the background) choosing the style (`llm`) or writing the numbers (`llm-full`).
    #[arg(long, default_value = "builtin", value_parser = ["builtin", "llm", "llm-full"])]
    model: String,
    /// No colours (also when NO_COLOR is set).
    #[arg(long)]
    no_color: bool,
    /// Print the headless demo instead of the screen (also when standard output is not a terminal).
    #[arg(long)]
    headless: bool,
    /// No push-to-talk: neither the microphone nor the speech process is started.
    #[arg(long)]
    no_speech: bool,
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
}

#[derive(Subcommand)]
enum DatasetCommand {
    /// Image-instruction-action examples as chat conversations (JSON lines):
    /// system S, user = shipped frame + instruction, assistant = the JSON answer.
    Export {
        #[arg(long)]
        out: PathBuf,
        /// At most this many examples (every frame is covered first).
        #[arg(long, default_value_t = 10_000)]
        n: usize,
        /// Instruction families with their style labels.
        #[arg(long, default_value = "assets/instructions/dev.jsonl")]
        instructions: PathBuf,
        /// `full` (the answer holds the six numbers) or `style`.
        #[arg(long, default_value = "full", value_parser = ["full", "style"])]
        mode: String,
    },
}

#[derive(Args)]
struct DriveTripArgs {
    /// CAN link: udp:HOST:PORT (a `drivetune sim vehicle` elsewhere) or socketcan:IFACE. Default: --sim.
    #[arg(long)]
    can: Option<String>,
    /// Drive the built-in simulated vehicle over an in-process CAN bus (the default).
    #[arg(long)]
    sim: bool,
    #[arg(long, default_value = "left_turn")]
    scenario: String,
    #[arg(long, default_value = "sunny")]
    weather: String,
    /// The action matrix kp,ki,kd,w_lat,w_heading,w_steer (default: the baseline).
    #[arg(long)]
    matrix: Option<String>,
    /// Pace ticks by the simulator's steps instead of the wall clock (co-simulation).
    #[arg(long)]
    lockstep: bool,
    /// Where the candump log goes (default: <data dir>/trips/<scenario>-<unix time>.log).
    #[arg(long)]
    log: Option<PathBuf>,
    #[arg(long)]
    json: bool,
}

#[derive(Subcommand)]
enum SimCommand {
    /// The simulated vehicle as a CAN node: consumes commands, publishes feedback.
    ///
    /// On demand, standard input takes one command a line: `override brake`,
    /// `override accel`, `override steer` (the driver takes that control) or
    /// `release` (the driver lets go).
    Vehicle {
        /// Where to listen, e.g. udp-listen:127.0.0.1:47000.
        #[arg(long)]
        can: String,
        #[arg(long, default_value = "left_turn")]
        scenario: String,
        #[arg(long, default_value = "sunny")]
        weather: String,
        /// Inject a driver brake-pedal override at this time, s.
        #[arg(long)]
        override_at: Option<f64>,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Step no faster than the wall clock (50 Hz), as a real car would.
        #[arg(long)]
        real_time: bool,
        /// Also send a bad-checksum, a stale-counter, a wrong-length and an
        /// unknown-ID frame with every step (fault injection).
        #[arg(long)]
        inject_faults: bool,
    },
}

#[derive(Subcommand)]
enum CanCommand {
    /// candump lines in (LOG or standard input) -> one decoded JSON object per frame out.
    Decode {
        /// DBC file (default: the shipped assets/can/drivetune_dbw.dbc).
        #[arg(long)]
        dbc: Option<PathBuf>,
        log: Option<PathBuf>,
    },
    /// JSON lines {"message": NAME, "signals": {...}} on standard input -> candump lines out.
    Encode {
        #[arg(long)]
        dbc: Option<PathBuf>,
        /// Interface name written into the candump lines.
        #[arg(long, default_value = "can0")]
        interface: String,
    },
    /// Play a candump log (LOG or standard input) onto a CAN link with its recorded timing.
    Replay {
        /// Where the frames go: udp:HOST:PORT or socketcan:IFACE.
        #[arg(long)]
        can: String,
        /// Time scale: 1 = as recorded, 2 = twice as fast, 0 = as fast as the link takes them.
        #[arg(long, default_value_t = 1.0)]
        speed: f64,
        /// Only the frames logged on this interface.
        #[arg(long)]
        interface: Option<String>,
        log: Option<PathBuf>,
    },
}

#[derive(Args)]
struct AskArgs {
    /// What the passenger says, e.g. "I'm late for work".
    text: String,
    /// Camera frame (PNG or JPEG) to read the weather and light from.
    #[arg(long, value_name = "PATH")]
    image: Option<PathBuf>,
    /// acceleration, lane_change or left_turn (scenario-specific style bands).
    #[arg(long)]
    scenario: Option<String>,
    /// The weather when there is no image (sunny, rain, fog, snow, night).
    #[arg(long)]
    weather: Option<String>,
    /// The passenger: their profile (profiles/NAME.toml or <data dir>/profiles/NAME.toml) sets the
    /// starting matrix, and their memory's most similar entries are the decision's history.
    #[arg(long, default_value = "demo")]
    user: String,
    /// Retrieved history entries (top-k by instruction similarity).
    #[arg(long, default_value_t = 3)]
    k: usize,
    /// Store the decision in the passenger's memory (rate it later with `memory rate`).
    #[arg(long)]
    remember: bool,
    /// The policy backend: the built-in model, or the language model of assets/llm/model.toml
    /// choosing the style (`llm`) or writing the six numbers (`llm-full`).
    #[arg(long, default_value = "builtin", value_parser = ["builtin", "llm", "llm-full"])]
    model: String,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
    /// Also print the system message S the decision was made under.
    #[arg(long)]
    system: bool,
}

#[derive(Subcommand)]
enum SceneCommand {
    /// Describe a camera frame with the built-in analyser.
    Analyse {
        path: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// Regenerate the synthetic frames (default: assets/scenes).
    Render {
        #[arg(long, default_value = "assets/scenes")]
        out: PathBuf,
        #[arg(long, default_value_t = 640)]
        width: u32,
        #[arg(long, default_value_t = 360)]
        height: u32,
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
}

#[derive(Subcommand)]
enum EvalCommand {
    /// Drive every scenario × weather × instruction closed-loop and print the Table-1 metrics.
    Drive(DriveArgs),
    /// Command alignment and style hit rate of a policy on an instruction set.
    Alignment(AlignmentArgs),
    /// The paper's human-in-the-loop experiments with simulated passengers: takeover rate by
    /// directness level, memory ablation, ratings with a one-sided Wilcoxon test, SVG plots.
    Study(commands::study::StudyArgs),
    /// Style hit of the lexicon alone, the learned encoder alone and the two combined, by
    /// directness level, on instruction sets (default: dev and sealed) and on Talk2Car's commands.
    Understanding(commands::understanding::EvalArgs),
}

#[derive(Args)]
struct AlignmentArgs {
    /// JSONL instruction file.
    #[arg(long, value_name = "FILE")]
    instructions: PathBuf,
    /// `builtin`, `baseline`, `llm`, `llm-full` or a matrix `kp,ki,kd,w_lat,w_heading,w_steer`.
    #[arg(long, default_value = "builtin")]
    policy: String,
    /// For `llm`/`llm-full`: the decision budget in ms instead of the model config's (to measure
    /// what the model decides, not how often it is late).
    #[arg(long)]
    llm_budget_ms: Option<u64>,
    /// With `builtin`: `auto` reads requests with the lexicon and the learned reader when the
    /// encoder file is there (what the car does); `lexicon` with the lexicon alone.
    #[arg(long, default_value = "auto", value_parser = ["auto", "lexicon"])]
    reader: String,
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct DriveArgs {
    /// `baseline` (the default matrix), `builtin` (the built-in model), `llm` / `llm-full` (the language model of assets/llm/model.toml) or a matrix `kp,ki,kd,w_lat,w_heading,w_steer`.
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
    /// With `--policy llm|llm-full`: the decision budget, ms (default: assets/llm/model.toml).
    #[arg(long, value_name = "MS")]
    llm_budget_ms: Option<u64>,
    /// With `builtin`: `auto` reads requests with the lexicon and the learned reader when the
    /// encoder file is there (what the car does); `lexicon` with the lexicon alone.
    #[arg(long, default_value = "auto", value_parser = ["auto", "lexicon"])]
    reader: String,
}

fn reader_choice(flag: &str) -> drivetune::onboard::ReaderChoice {
    match flag {
        "lexicon" => drivetune::onboard::ReaderChoice::Lexicon,
        _ => drivetune::onboard::ReaderChoice::Auto,
    }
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
        None => copilot(&cli.copilot, &cli.memory, &dir),
        Some(Command::Eval(EvalCommand::Drive(args))) => eval_drive(args),
        Some(Command::Eval(EvalCommand::Alignment(args))) => eval_alignment(args),
        Some(Command::Eval(EvalCommand::Study(args))) => {
            let weather = parse_weather(args.weather())?;
            commands::study::run(args, &dir, weather)
        }
        Some(Command::Eval(EvalCommand::Understanding(args))) => {
            commands::understanding::eval_understanding(args)
        }
        Some(Command::Train(TrainCommand::Understanding(args))) => {
            commands::understanding::train_understanding(args)
        }
        Some(Command::Ask(args)) => ask(args, &cli.memory, &dir),
        Some(Command::Memory(cmd)) => commands::memory::run(cmd, &cli.memory, &dir),
        Some(Command::Dataset(DatasetCommand::Export {
            out,
            n,
            instructions,
            mode,
        })) => dataset_export(&out, n, &instructions, &mode),
        Some(Command::Scene(cmd)) => scene(cmd),
        Some(Command::Transcribe(args)) => commands::speech::run(args, &dir),
        Some(Command::Can(cmd)) => can(cmd),
        Some(Command::Drive(args)) => drive_trip(args, &dir),
        Some(Command::Sim(SimCommand::Vehicle {
            can,
            scenario,
            weather,
            override_at,
            seed,
            real_time,
            inject_faults,
        })) => sim_vehicle(
            &can,
            &scenario,
            &weather,
            SimNodeFlags {
                override_at,
                seed,
                real_time,
                inject_faults,
            },
        ),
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

fn threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

fn copilot(args: &CopilotArgs, memory: &MemoryArgs, data_dir: &Path) -> Result<()> {
    use std::io::IsTerminal;
    if args.headless || !std::io::stdout().is_terminal() {
        return demo();
    }
    check_scenario(&Some(args.scenario.clone()))?;
    let link = match (&args.can, args.sim) {
        (Some(_), true) => bail!("give either --sim or --can, not both"),
        (Some(l), false) => Some(l.parse::<drivetune::can::transport::LinkSpec>()?),
        (None, _) => None,
    };
    let cfg = drivetune::tui::AppConfig {
        user: args.user.clone(),
        scenario: args.scenario.clone(),
        weather: parse_weather(&args.weather)?,
        data_dir: data_dir.to_path_buf(),
        memory_uri: memory.uri(data_dir),
        embedder: memory.embedder()?,
        link,
        color: !args.no_color && std::env::var_os("NO_COLOR").is_none(),
        frame_rate_hz: 30.0,
        k: 3,
        model: args.model.clone(),
        speech: !args.no_speech,
    };
    let rt = tokio::runtime::Runtime::new()?;
    rt.block_on(drivetune::tui::run(cfg))?;
    Ok(())
}

fn demo() -> Result<()> {
    let ctx = DriveContext::shipped()?;
    let model = drivetune::onboard::builtin_model()?;
    outln!("drivetune demo — the built-in model on the simulated RX450h (synthetic camera frames)");
    outln!("({})", model.reader_status());
    outln!(
        "(standard output is not a terminal, so this is the headless demo; in a terminal `drivetune` opens the co-pilot screen)\n"
    );
    let examples = [
        (
            "acceleration",
            Weather::Sunny,
            "I'm late for an important meeting.",
            Style::Aggressive,
        ),
        (
            "lane_change",
            Weather::Rain,
            "Be gentle when you move over.",
            Style::Conservative,
        ),
        (
            "left_turn",
            Weather::Snow,
            "It's a lovely evening, I want to enjoy the view.",
            Style::Conservative,
        ),
    ];
    let instructions: Vec<Instruction> = examples
        .iter()
        .map(|(s, w, t, st)| Instruction {
            text: t.to_string(),
            scenario: s.to_string(),
            style: *st,
            level: 3,
            weather: Some(*w),
            group: None,
        })
        .collect();
    let policy = ModelPolicy {
        model: &model,
        envelope: &ctx.envelope,
        frames: FrameSet::synthetic(),
    };
    for ins in &instructions {
        let w = ins.weather.unwrap_or(Weather::Sunny);
        let frame = policy.frames.get(&ins.scenario, w);
        let seen = frame.map_or_else(|| "no camera frame".to_string(), |f| analyse(f).0.text);
        let system = system_message(ctx.envelope.ranges(), "demo", Some(&ins.scenario), &seen);
        let input = PolicyInput {
            instruction: &ins.text,
            system_message: &system,
            frame,
            scene_hint: None,
            history: &[],
            scenario: Some(&ins.scenario),
        };
        let d = decide(
            &model,
            &ctx.envelope,
            &ctx.envelope.ranges().default_matrix(),
            &input,
        )?;
        outln!(
            "[{} / {}] \"{}\"\n  {}\n  -> {} {}\n",
            ins.scenario,
            w,
            ins.text,
            d.reasoning,
            d.style,
            d.matrix
        );
    }
    let opts = DriveOptions {
        scenarios: vec![],
        weathers: Weather::ALL.to_vec(),
        instructions,
        seed: 1,
        threads: threads(),
    };
    let report = run_drive(&ctx, &policy, &opts)?;
    out!(
        "{}",
        report
            .markdown()
            .split("\n### By weather")
            .next()
            .unwrap_or_default()
    );
    Ok(())
}

/// `baseline`, `builtin` or a literal matrix `kp,ki,kd,w_lat,w_heading,w_steer`.
/// `llm` (style mode) or `llm-full` (the model writes the numbers): the
/// language-model backend with the model named in assets/llm/model.toml.
pub(crate) fn load_llm(
    name: &str,
    ctx: &DriveContext,
    budget_ms: Option<u64>,
) -> Result<Option<drivetune::llm::LlmPolicy>> {
    use drivetune::llm::{LlmConfig, LlmPolicy, OutputMode};
    let mode = match name {
        "llm" => OutputMode::Style,
        "llm-full" => OutputMode::Full,
        _ => return Ok(None),
    };
    let mut cfg = LlmConfig::shipped()?;
    cfg.mode = mode;
    if let Some(b) = budget_ms {
        cfg.budget_ms = b;
    }
    let path = cfg.model_path();
    Ok(Some(LlmPolicy::open(
        &path,
        cfg,
        ctx.envelope.ranges().clone(),
    )?))
}

fn policy_by_name<'a>(
    name: &str,
    ctx: &'a DriveContext,
    builtin: &'a BuiltinModel,
    llm: Option<&'a drivetune::llm::LlmPolicy>,
) -> Result<Box<dyn DrivePolicy + 'a>> {
    if let Some(model) = llm {
        return Ok(Box::new(ModelPolicy {
            model,
            envelope: &ctx.envelope,
            frames: FrameSet::synthetic(),
        }));
    }
    Ok(match name {
        "baseline" => Box::new(FixedPolicy {
            name: "baseline".into(),
            matrix: ctx.envelope.ranges().default_matrix(),
        }),
        "builtin" => Box::new(ModelPolicy {
            model: builtin,
            envelope: &ctx.envelope,
            frames: FrameSet::synthetic(),
        }),
        other => {
            let matrix: ActionMatrix = other.parse().with_context(|| {
                format!(
                    "--policy '{other}' is neither 'baseline', 'builtin', 'llm', 'llm-full' nor a matrix kp,ki,kd,w_lat,w_heading,w_steer"
                )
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
    })
}

fn eval_drive(args: DriveArgs) -> Result<()> {
    let ctx = DriveContext::shipped()?;
    let builtin = drivetune::onboard::builtin_model_with(reader_choice(&args.reader))?;
    let llm = load_llm(&args.policy, &ctx, args.llm_budget_ms)?;
    let policy = policy_by_name(&args.policy, &ctx, &builtin, llm.as_ref())?;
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

fn parse_weather(w: &str) -> Result<Weather> {
    w.parse::<Weather>().map_err(anyhow::Error::msg)
}

fn check_scenario(s: &Option<String>) -> Result<()> {
    match s {
        Some(s) if !Scenario::NAMES.contains(&s.as_str()) => bail!(
            "unknown scenario '{s}' (expected one of {})",
            Scenario::NAMES.join(", ")
        ),
        _ => Ok(()),
    }
}

fn ask(args: AskArgs, memory: &MemoryArgs, data_dir: &Path) -> Result<()> {
    use drivetune::memory::{MemoryEntry, Presets, Profile};
    check_scenario(&args.scenario)?;
    let ctx = DriveContext::shipped()?;
    let model = drivetune::onboard::builtin_model()?;
    let profile = Profile::load(&args.user, &data_dir.join("profiles"), &Presets::shipped()?)?;
    let frame = match &args.image {
        Some(p) => Some(load_frame(p)?),
        None => None,
    };
    let hint = match &args.weather {
        Some(w) => Some(SceneDescription::from_weather(parse_weather(w)?)),
        None => None,
    };
    let scene_text = match (&frame, &hint) {
        (Some(f), _) => analyse(f).0.text,
        (None, Some(h)) => h.text.clone(),
        (None, None) => "no camera frame".to_string(),
    };
    let system = system_message(
        ctx.envelope.ranges(),
        &profile.display_name,
        args.scenario.as_deref(),
        &scene_text,
    );
    let rt = tokio::runtime::Runtime::new()?;
    let store = rt.block_on(memory.open(data_dir))?;
    let retrieved =
        rt.block_on(store.retrieve(&profile.name, &args.text, args.scenario.as_deref(), args.k))?;
    let history: Vec<_> = retrieved.iter().map(|r| r.entry.to_history()).collect();
    let input = PolicyInput {
        instruction: &args.text,
        system_message: &system,
        frame: frame.as_ref(),
        scene_hint: hint,
        history: &history,
        scenario: args.scenario.as_deref(),
    };
    let start = profile.start_matrix(ctx.envelope.ranges(), args.scenario.as_deref());
    let llm = load_llm(&args.model, &ctx, None)?;
    let backend: &dyn drivetune::policy::PolicyModel = match &llm {
        Some(l) => l,
        None => &model,
    };
    let d = decide(backend, &ctx.envelope, &start, &input)?;
    let memory_id = if args.remember {
        let mut e = MemoryEntry::new(
            &args.text,
            &d.scene_description.text,
            d.matrix,
            &d.reasoning,
        );
        e.scenario = args.scenario.clone();
        e.weather = Some(d.scene_description.weather.to_string());
        e.style = Some(d.style.to_string());
        rt.block_on(store.add(&profile.name, std::slice::from_ref(&e)))?;
        Some(e.id)
    } else {
        None
    };
    tracing::info!(style = %d.style, latency_ms = d.latency.as_secs_f64() * 1e3, "ask");
    if args.json {
        let mut v = serde_json::to_value(&d)?;
        v["retrieved"] = serde_json::to_value(&retrieved)?;
        v["model"] = serde_json::Value::String(backend.name().to_string());
        v["reader"] = serde_json::Value::String(model.reader_status());
        if let Some(l) = &llm
            && let Ok(t) = l.last_timing.lock()
        {
            v["stages_ms"] = serde_json::to_value(*t)?;
        }
        v["memory_id"] = serde_json::to_value(&memory_id)?;
        if args.system {
            v["system_message"] = serde_json::Value::String(system.clone());
        }
        outln!("{v}");
    } else {
        if args.system {
            outln!("{system}\n");
        }
        let m = &d.matrix;
        outln!("{}", d.reasoning);
        if llm.is_none() {
            outln!("reader: {}", model.reader_status());
        }
        outln!("scene: {}", d.scene_description.text);
        outln!("style: {}", d.style);
        outln!("matrix: [[Kp {:.3}  Ki {:.3}  Kd {:.3}]", m.kp, m.ki, m.kd);
        outln!(
            "         [W_l {:.3}  W_h {:.3}  W_s {:.3}]]",
            m.w_lat,
            m.w_heading,
            m.w_steer
        );
        for c in &d.clamps {
            outln!(
                "clamp: {} {:?}: proposed {} -> {}",
                c.param,
                c.reason,
                c.proposed,
                c.applied
            );
        }
        outln!("latency: {:.2} ms", d.latency.as_secs_f64() * 1e3);
        for r in &retrieved {
            outln!(
                "remembered ({:.2}): \"{}\" rating {}{}",
                r.similarity,
                r.entry.instruction,
                r.entry.rating.map_or("-".into(), |x| x.to_string()),
                r.entry
                    .feedback
                    .as_deref()
                    .map_or(String::new(), |f| format!(", \"{f}\""))
            );
        }
        if let Some(id) = &memory_id {
            outln!(
                "remembered as {id} (rate it: drivetune memory rate --user {} {id} --rating N)",
                profile.name
            );
        }
    }
    Ok(())
}

fn eval_alignment(args: AlignmentArgs) -> Result<()> {
    let ctx = DriveContext::shipped()?;
    let instructions = read_instructions(&args.instructions)?;
    if instructions.is_empty() {
        bail!("{} holds no instructions", args.instructions.display());
    }
    let builtin = drivetune::onboard::builtin_model_with(reader_choice(&args.reader))?;
    let llm = load_llm(&args.policy, &ctx, args.llm_budget_ms)?;
    let policy = policy_by_name(&args.policy, &ctx, &builtin, llm.as_ref())?;
    let style_of = |ins: &drivetune::eval::Instruction, m: &ActionMatrix| {
        Some(nearest_style(&ctx.envelope, &ins.scenario, m))
    };
    let report = run_alignment(
        policy.as_ref(),
        &style_of,
        &ctx.envelope,
        &ctx.weights,
        &instructions,
    );
    if args.json {
        outln!("{}", serde_json::to_string(&report)?);
    } else {
        outln!("| level | n | command alignment | style hit % | style accuracy % |");
        outln!("|---|--:|--:|--:|--:|");
        for (level, s) in &report.summary.by_level {
            outln!(
                "| {level} | {} | {:.1} | {:.1} | {:.1} |",
                s.n,
                s.mean_command_alignment,
                s.style_hit_rate,
                s.style_accuracy
            );
        }
        let s = &report.summary;
        outln!(
            "| all | {} | {:.1} | {:.1} | {:.1} |",
            s.n,
            s.mean_command_alignment,
            s.style_hit_rate,
            s.style_accuracy
        );
        for i in report.items.iter().filter(|i| !i.style_hit) {
            outln!(
                "miss: [{}] \"{}\" expected {}, got {:?}",
                i.level,
                i.text,
                i.style_expected,
                i.style
            );
        }
    }
    Ok(())
}

fn scene(cmd: SceneCommand) -> Result<()> {
    match cmd {
        SceneCommand::Analyse { path, json } => {
            let frame = load_frame(&path)?;
            let (d, f) = analyse(&frame);
            if json {
                outln!("{}", serde_json::json!({"scene": d, "features": f}));
            } else {
                outln!("{}", d.text);
            }
        }
        SceneCommand::Render {
            out,
            width,
            height,
            seed,
        } => {
            std::fs::create_dir_all(&out)
                .with_context(|| format!("cannot create {}", out.display()))?;
            for s in Scenario::NAMES {
                for w in Weather::ALL {
                    let img = synth::render(s, w, synth::DrawStyle::Shipped, seed, width, height);
                    let path = out.join(format!("synthetic_{s}_{w}.jpg"));
                    img.save(&path)
                        .with_context(|| format!("cannot write {}", path.display()))?;
                }
            }
            outln!(
                "wrote {} synthetic frames to {}",
                Scenario::NAMES.len() * Weather::ALL.len(),
                out.display()
            );
        }
    }
    Ok(())
}

fn dataset_export(out: &Path, n: usize, instructions: &Path, mode: &str) -> Result<()> {
    use drivetune::llm::{OutputMode, dataset};
    let ctx = DriveContext::shipped()?;
    let ins = read_instructions(instructions)?;
    let mode = if mode == "style" {
        OutputMode::Style
    } else {
        OutputMode::Full
    };
    let teacher = BuiltinModel::shipped()?;
    let examples = dataset::examples(
        &dataset::shipped_frames(),
        &ins,
        &teacher,
        &ctx.envelope,
        mode,
        n,
    );
    let mut text = String::new();
    for e in &examples {
        text.push_str(&e.to_string());
        text.push('\n');
    }
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("cannot create {}", parent.display()))?;
    }
    std::fs::write(out, text).with_context(|| format!("cannot write {}", out.display()))?;
    outln!(
        "{} examples ({} frames x the instructions of their scenario{}) -> {}",
        examples.len(),
        dataset::shipped_frames().len(),
        if examples.len() < n {
            "; that is all of them"
        } else {
            ""
        },
        out.display()
    );
    Ok(())
}

fn load_dbc(path: &Option<PathBuf>) -> Result<drivetune::can::Dbc> {
    Ok(match path {
        Some(p) => drivetune::can::Dbc::read(p)?,
        None => drivetune::can::Dbc::shipped()?,
    })
}

fn log_or_stdin(log: &Option<PathBuf>) -> Result<Box<dyn std::io::BufRead>> {
    Ok(match log {
        Some(p) => Box::new(std::io::BufReader::new(
            std::fs::File::open(p).with_context(|| format!("cannot open {}", p.display()))?,
        )),
        None => Box::new(std::io::stdin().lock()),
    })
}

/// Every input line gives one output line: a decoded frame, or an error object
/// naming the line, so nothing is silently dropped.
fn can(cmd: CanCommand) -> Result<()> {
    use std::io::BufRead;
    let mut out = std::io::stdout().lock();
    match cmd {
        CanCommand::Decode { dbc, log } => {
            let dbc = load_dbc(&dbc)?;
            for (n, line) in log_or_stdin(&log)?.lines().enumerate() {
                let line = line?;
                if line.trim().is_empty() {
                    continue;
                }
                let v = match drivetune::can::parse_line(&line) {
                    Ok(lf) => match dbc.decode(&lf.frame) {
                        Ok((m, signals)) => serde_json::json!({
                            "timestamp": lf.timestamp, "interface": lf.interface,
                            "id": lf.frame.id, "message": m.name, "signals": signals,
                        }),
                        Err(e) => {
                            serde_json::json!({"line": n + 1, "id": lf.frame.id, "error": e.to_string()})
                        }
                    },
                    Err(e) => serde_json::json!({"line": n + 1, "error": e.to_string()}),
                };
                writeln!(out, "{v}")?;
            }
        }
        CanCommand::Encode { dbc, interface } => {
            #[derive(serde::Deserialize)]
            struct Request {
                message: String,
                #[serde(default)]
                signals: std::collections::BTreeMap<String, f64>,
                timestamp: Option<f64>,
            }
            let dbc = load_dbc(&dbc)?;
            let mut failed = 0usize;
            for (n, line) in std::io::stdin().lock().lines().enumerate() {
                let line = line?;
                if line.trim().is_empty() {
                    continue;
                }
                let frame = serde_json::from_str::<Request>(&line)
                    .map_err(anyhow::Error::from)
                    .and_then(|r| Ok((r.timestamp, dbc.encode(&r.message, &r.signals)?)));
                match frame {
                    Ok((ts, f)) => writeln!(
                        out,
                        "{}",
                        drivetune::can::format_line(ts.unwrap_or(n as f64 * 0.01), &interface, &f)
                    )?,
                    Err(e) => {
                        failed += 1;
                        eprintln!("line {}: {e}", n + 1);
                    }
                }
            }
            if failed > 0 {
                bail!("{failed} line(s) could not be encoded");
            }
        }
        CanCommand::Replay {
            can,
            speed,
            interface,
            log,
        } => {
            use drivetune::can::transport::{LinkSpec, open};
            if !(speed >= 0.0 && speed.is_finite()) {
                bail!("--speed must be a finite number >= 0, got {speed}");
            }
            let mut link = open(&can.parse::<LinkSpec>()?)?;
            let stats = drivetune::can::replay(
                log_or_stdin(&log)?,
                link.as_mut(),
                speed,
                interface.as_deref(),
            )?;
            for (line, why) in &stats.skipped {
                eprintln!("line {line} skipped: {why}");
            }
            writeln!(
                out,
                "{}",
                serde_json::json!({"sent": stats.sent, "skipped": stats.skipped_total, "span_s": stats.span_s})
            )?;
        }
    }
    Ok(())
}

struct SimNodeFlags {
    override_at: Option<f64>,
    seed: u64,
    real_time: bool,
    inject_faults: bool,
}

fn sim_vehicle(link: &str, scenario: &str, weather: &str, flags: SimNodeFlags) -> Result<()> {
    use drivetune::can::transport::{LinkSpec, open};
    use drivetune::vehicle::{NodeCommand, NodeRunOptions};
    let spec: LinkSpec = link.parse()?;
    let mut link = open(&spec)?;
    let w = parse_weather(weather)?;
    let mut node = drivetune::vehicle::SimVehicleNode::new(
        drivetune::can::Dbc::shipped()?,
        Scenario::by_name(scenario)?,
        drivetune::sim::WeatherTable::shipped()?.get(w),
        drivetune::sim::VehicleParams::shipped()?,
        flags.seed,
    );
    if let Some(t) = flags.override_at {
        node.override_at(t);
    }
    if flags.inject_faults {
        node.inject_faults();
    }
    // Overrides on demand: one command a line on standard input.
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        use std::io::BufRead;
        for line in std::io::stdin().lock().lines().map_while(Result::ok) {
            match line.parse::<NodeCommand>() {
                Ok(cmd) => {
                    if tx.send(cmd).is_err() {
                        break;
                    }
                }
                Err(e) => eprintln!("{e}"),
            }
        }
    });
    eprintln!(
        "simulated vehicle on {} ({scenario}, {w}); waiting for a controller",
        link.describe()
    );
    let node = drivetune::vehicle::run_lockstep(
        node,
        link.as_mut(),
        NodeRunOptions {
            real_time: flags.real_time,
            commands: Some(rx),
            ..NodeRunOptions::default()
        },
    );
    let m =
        drivetune::eval::trip_metrics(&node.trip_log(ActionMatrix::from_fn(|_| f64::NAN), w), None);
    outln!(
        "{}",
        serde_json::json!({"time_s": node.time(), "override_began_s": node.override_began, "metrics": m})
    );
    Ok(())
}

fn drive_trip(args: DriveTripArgs, data_dir: &Path) -> Result<()> {
    use drivetune::can::transport::{LinkSpec, in_process_pair, open};
    use drivetune::vehicle::{Pacing, SafetyLimits, SimVehicleNode, run_lockstep};
    let ctx = DriveContext::shipped()?;
    let scenario = Scenario::by_name(&args.scenario)?;
    let w = parse_weather(&args.weather)?;
    let matrix = match &args.matrix {
        Some(m) => {
            ctx.envelope
                .apply(
                    &ctx.envelope.ranges().default_matrix(),
                    &m.parse::<ActionMatrix>()?,
                )
                .matrix
        }
        None => ctx.envelope.ranges().default_matrix(),
    };
    let dbc = drivetune::can::Dbc::shipped()?;
    let (_tx, rx) = tokio::sync::watch::channel(matrix);
    let mut node_thread = None;
    let link: Box<dyn drivetune::can::transport::CanTransport> = match (&args.can, args.sim) {
        (Some(spec), false) => open(&spec.parse::<LinkSpec>()?)?,
        (Some(_), true) => bail!("give either --sim or --can, not both"),
        (None, _) => {
            let (car, mut vehicle) = in_process_pair();
            let node = SimVehicleNode::new(
                dbc.clone(),
                scenario.clone(),
                ctx.weather.get(w),
                ctx.vehicle.clone(),
                1,
            );
            node_thread = Some(std::thread::spawn(move || {
                run_lockstep(node, &mut vehicle, Default::default())
            }));
            Box::new(car)
        }
    };
    let pacing = if args.lockstep || node_thread.is_some() {
        Pacing::Lockstep {
            timeout: std::time::Duration::from_millis(500),
        }
    } else {
        Pacing::RealTime
    };
    let mut live = ctx
        .live_loop(link, dbc, SafetyLimits::shipped()?, &scenario, rx)
        .with_pacing(pacing);
    let report = live.run(ctx.max_ticks(&scenario));
    drop(live);
    let metrics = match node_thread.map(|h| h.join()) {
        Some(Ok(node)) => Some(drivetune::eval::trip_metrics(
            &node.trip_log(matrix, w),
            None,
        )),
        Some(Err(_)) => bail!("the simulated vehicle thread failed"),
        None => None,
    };
    let log_path = match &args.log {
        Some(p) => p.clone(),
        None => {
            let secs = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs());
            data_dir
                .join("trips")
                .join(format!("{}-{secs}.log", scenario.name))
        }
    };
    if let Some(parent) = log_path.parent() {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("cannot create {}", parent.display()))?;
    }
    std::fs::write(&log_path, report.candump.join("\n") + "\n")
        .with_context(|| format!("cannot write {}", log_path.display()))?;
    let summary = serde_json::json!({
        "end": report.end, "ticks": report.ticks, "takeovers": report.takeovers,
        "watchdog_periods": report.watchdog_periods, "stop_commands": report.stop_commands, "dropped_frames": report.dropped_frames,
        "frames_sent": report.frames_sent, "frames_received": report.frames_received,
        "period_jitter_p99_ms": report.period_jitter_p99_ms, "compute_p99_ms": report.compute_p99_ms,
        "metrics": metrics, "candump_log": log_path.display().to_string(),
    });
    if args.json {
        outln!("{summary}");
    } else {
        outln!("{}", serde_json::to_string_pretty(&summary)?);
    }
    Ok(())
}
