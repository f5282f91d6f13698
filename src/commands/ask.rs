//! `drivetune ask`: one decision through the passenger's co-pilot session,
//! printed (or as JSON), optionally remembered.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::Result;
use clap::Args;

use drivetune::copilot::{Camera, Decision, Passenger, Session, Situation};
use drivetune::eval::DriveContext;
use drivetune::memory::{Presets, Profile};
use drivetune::onboard::{Backend, LlmOverrides, open_language_model};
use drivetune::policy::PolicyModel;
use drivetune::scene::load_frame;

use super::memory::MemoryArgs;
use super::parse_weather;

use drivetune::domain::ScenarioKind;

#[derive(Args)]
pub(crate) struct AskArgs {
    /// What the passenger says, e.g. "I'm late for work".
    text: String,
    /// Camera frame (PNG or JPEG) to read the weather and light from.
    #[arg(long, value_name = "PATH")]
    image: Option<PathBuf>,
    /// acceleration, lane_change or left_turn (scenario-specific style bands).
    #[arg(long)]
    scenario: Option<ScenarioKind>,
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
    /// fine-tuned (`llm`: the style and six numbers), or its base model zero-shot choosing the style (`llm-style`) or writing the six numbers (`llm-full`).
    #[arg(long, default_value = "builtin")]
    model: Backend,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
    /// Also print the system message S the decision was made under.
    #[arg(long)]
    system: bool,
}

pub(crate) fn run(args: AskArgs, memory: &MemoryArgs, data_dir: &Path) -> Result<()> {
    let ctx = DriveContext::shipped()?;
    let builtin = drivetune::onboard::builtin_model()?;
    let reader = builtin.reader_status();
    let profile = Profile::load(&args.user, &data_dir.join("profiles"), &Presets::shipped()?)?;
    // The frame: the picture given, else the simulated camera in the weather
    // named, else none.
    let camera = match (&args.image, &args.weather) {
        (Some(p), _) => Camera::Still(Arc::new(load_frame(p)?)),
        (None, Some(_)) => Camera::simulated(),
        (None, None) => Camera::None,
    };
    let at = Situation::new(
        args.scenario,
        args.weather.as_deref().map(parse_weather).transpose()?,
    );
    let is_llm = args.model != Backend::Builtin;
    let model: Arc<dyn PolicyModel> = match args.model {
        Backend::Builtin => Arc::new(builtin),
        Backend::Llm(mode) => Arc::new(open_language_model(
            mode,
            ctx.envelope.ranges().clone(),
            LlmOverrides::default(),
        )?),
    };
    let rt = tokio::runtime::Runtime::new()?;
    let store = rt.block_on(memory.open(data_dir))?;
    let session = Session::new(
        Passenger::new(&profile.name, &profile.display_name),
        model,
        ctx.envelope.clone(),
    )
    .with_camera(camera)
    .with_memory(Some(Arc::new(store)))
    .with_history_size(args.k);
    let start = profile.start_matrix(ctx.envelope.ranges(), args.scenario);
    let d = rt.block_on(session.decide(&args.text, &at, &start))?;
    let memory_id = if args.remember {
        Some(rt.block_on(session.remember(session.entry_for(&args.text, &d)))?)
    } else {
        None
    };
    // Writes the fleet's store did not take wait in this car's queue: say so.
    let waiting = session.waiting_writes()?;
    if waiting > 0 {
        eprintln!("{}", drivetune::memory::queued_note(waiting));
    }
    tracing::info!(style = %d.policy.style, latency_ms = d.policy.latency.as_secs_f64() * 1e3, "ask");
    if args.json {
        let mut v = serde_json::to_value(&d)?;
        v["model"] = serde_json::Value::String(session.model().name().to_string());
        v["reader"] = serde_json::Value::String(reader);
        if let Some(stages) = session.model().last_stages() {
            v["stages_ms"] = stages;
        }
        v["memory_id"] = serde_json::to_value(&memory_id)?;
        if args.system {
            v["system_message"] = serde_json::Value::String(d.system_message.clone());
        }
        outln!("{v}");
    } else {
        if args.system {
            outln!("{}\n", d.system_message);
        }
        print_decision(&d, (!is_llm).then_some(reader.as_str()));
        if let Some(id) = &memory_id {
            outln!(
                "remembered as {id} (rate it: drivetune memory rate --user {} {id} --rating N)",
                profile.name
            );
        }
    }
    Ok(())
}

fn print_decision(d: &Decision, reader: Option<&str>) {
    let p = &d.policy;
    let m = &p.matrix;
    outln!("{}", p.reasoning);
    if let Some(r) = reader {
        outln!("reader: {r}");
    }
    outln!("scene: {}", p.scene_description.text);
    outln!("style: {}", p.style);
    outln!("matrix: [[Kp {:.3}  Ki {:.3}  Kd {:.3}]", m.kp, m.ki, m.kd);
    outln!(
        "         [W_l {:.3}  W_h {:.3}  W_s {:.3}]]",
        m.w_lat,
        m.w_heading,
        m.w_steer
    );
    for c in &p.clamps {
        outln!(
            "clamp: {} {:?}: proposed {} -> {}",
            c.param,
            c.reason,
            c.proposed,
            c.applied
        );
    }
    outln!("latency: {:.2} ms", p.latency.as_secs_f64() * 1e3);
    if let Some(note) = &d.memory_note {
        outln!("{note}");
    }
    for r in &d.retrieved {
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
}
