//! The co-pilot screen (no subcommand) and, without a terminal, the headless
//! demo: the same `Session` deciding, the same simulated car.

use std::io::Write as _;
use std::path::Path;
use std::sync::Arc;

use anyhow::{Result, bail};
use clap::Args;

use drivetune::copilot::{Camera, Passenger, Session, Situation};
use drivetune::eval::{DriveContext, DriveOptions, Instruction, ModelPolicy, run_drive};
use drivetune::onboard::Backend;
use drivetune::policy::Style;
use drivetune::sim::Weather;

use super::memory::MemoryArgs;
use super::parse_weather;

use drivetune::domain::ScenarioKind;

/// The co-pilot screen (no subcommand). Ctrl-T is push-to-talk when the
/// speech model and a microphone are there (see the end of --help); typing
/// always works.
#[derive(Args)]
pub(crate) struct CopilotArgs {
    /// The passenger (profiles/NAME.toml or <data dir>/profiles/NAME.toml).
    #[arg(long, default_value = "demo")]
    user: String,
    /// Scenario the simulated vehicle drives.
    #[arg(long, default_value = "left_turn")]
    scenario: ScenarioKind,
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
    /// (loaded in the background) fine-tuned (`llm`), or zero-shot choosing the style (`llm-style`) or writing the numbers (`llm-full`).
    #[arg(long, default_value = "builtin")]
    model: Backend,
    /// No colours (also when NO_COLOR is set).
    #[arg(long)]
    no_color: bool,
    /// Print the headless demo instead of the screen (also when standard output is not a terminal).
    #[arg(long)]
    headless: bool,
    /// No push-to-talk: neither the microphone nor the speech process is started.
    #[arg(long)]
    no_speech: bool,
    /// Run the control loop at a real-time priority with memory locked (Linux; as far as the
    /// system allows: the monitor's loop line says what it got).
    #[arg(long)]
    realtime: bool,
}

pub(crate) fn run(args: &CopilotArgs, memory: &MemoryArgs, data_dir: &Path) -> Result<()> {
    use std::io::IsTerminal;
    if args.headless || !std::io::stdout().is_terminal() {
        return demo();
    }
    let link = match (&args.can, args.sim) {
        (Some(_), true) => bail!("give either --sim or --can, not both"),
        (Some(l), false) => Some(l.parse::<drivetune::can::transport::LinkSpec>()?),
        (None, _) => None,
    };
    let cfg = drivetune::tui::AppConfig {
        user: args.user.clone(),
        scenario: args.scenario,
        weather: parse_weather(&args.weather)?,
        data_dir: data_dir.to_path_buf(),
        memory: memory.location(data_dir)?,
        embedder: memory.embedder()?,
        link,
        color: !args.no_color && std::env::var_os("NO_COLOR").is_none(),
        frame_rate_hz: 30.0,
        k: 3,
        model: args.model,
        speech: !args.no_speech,
        realtime: args.realtime,
    };
    let rt = tokio::runtime::Runtime::new()?;
    rt.block_on(drivetune::tui::run(cfg))?;
    Ok(())
}

/// Three requests decided by the built-in model through a session that looks
/// through the simulated camera, then every scenario driven with them.
fn demo() -> Result<()> {
    let ctx = DriveContext::shipped()?;
    let model = Arc::new(drivetune::onboard::builtin_model()?);
    outln!("drivetune demo — the built-in model on the simulated RX450h (synthetic camera frames)");
    outln!("({})", model.reader_status());
    outln!(
        "(standard output is not a terminal, so this is the headless demo; in a terminal `drivetune` opens the co-pilot screen)\n"
    );
    let examples = [
        (
            ScenarioKind::Acceleration,
            Weather::Sunny,
            "I'm late for an important meeting.",
            Style::Aggressive,
        ),
        (
            ScenarioKind::LaneChange,
            Weather::Rain,
            "Be gentle when you move over.",
            Style::Conservative,
        ),
        (
            ScenarioKind::LeftTurn,
            Weather::Snow,
            "It's a lovely evening, I want to enjoy the view.",
            Style::Conservative,
        ),
    ];
    let instructions: Vec<Instruction> = examples
        .iter()
        .map(|(s, w, t, st)| Instruction {
            text: t.to_string(),
            scenario: *s,
            style: *st,
            level: 3,
            weather: Some(*w),
            group: None,
        })
        .collect();
    let session = Session::new(
        Passenger::new("demo", "demo"),
        model.clone(),
        ctx.envelope.clone(),
    )
    .with_camera(Camera::simulated());
    let baseline = ctx.envelope.ranges().default_matrix();
    for ins in &instructions {
        let w = ins.weather.unwrap_or(Weather::Sunny);
        let at = Situation::new(Some(ins.scenario), Some(w));
        let d = session
            .decide_with(&ins.text, &at, &baseline, vec![])?
            .policy;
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
        threads: super::eval::threads(),
    };
    let report = run_drive(&ctx, &ModelPolicy::new(model, &ctx.envelope), &opts)?;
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
