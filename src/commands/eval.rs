//! `drivetune eval drive` and `eval alignment`: the paper's Table 1 and the
//! command-alignment figures, for any policy backend.

use std::io::Write as _;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};

use drivetune::domain::ScenarioKind;
use drivetune::eval::{
    DriveContext, DriveOptions, DrivePolicy, FixedPolicy, ModelPolicy, nearest_style,
    read_instructions, run_alignment, run_drive,
};
use drivetune::llm::OutputMode;
use drivetune::onboard::{Backend, LlmOverrides, open_language_model};
use drivetune::policy::{ActionMatrix, PolicyModel};
use drivetune::sim::Weather;

#[derive(Subcommand)]
pub(crate) enum EvalCommand {
    /// Drive every scenario × weather × instruction closed-loop and print the Table-1 metrics.
    Drive(DriveArgs),
    /// Command alignment and style hit rate of a policy on an instruction set.
    Alignment(AlignmentArgs),
    /// The paper's human-in-the-loop experiments with simulated passengers: takeover rate by
    /// directness level, memory ablation, ratings with a one-sided Wilcoxon test, SVG plots.
    Study(super::study::StudyArgs),
    /// Style hit of the lexicon alone, the learned encoder alone and the two combined, by
    /// directness level, on instruction sets (default: dev and sealed) and on Talk2Car's commands.
    Understanding(super::understanding::EvalArgs),
    /// The paper's tables and figures in one run, each of our numbers over several seeds
    /// beside the published one: report.md, results.json and SVG figures in --out.
    Paper(super::paper::PaperArgs),
}

#[derive(Args)]
pub(crate) struct AlignmentArgs {
    /// JSONL instruction files; comma-separate or repeat. With more than one
    /// file or policy the output is one comparison table.
    #[arg(long, value_name = "FILE", value_delimiter = ',', required = true)]
    instructions: Vec<PathBuf>,
    /// `builtin`, `baseline`, `llm` (fine-tuned), `llm-style`, `llm-full` (zero-shot) or a matrix `kp,ki,kd,w_lat,w_heading,w_steer`; repeat the flag to compare several.
    /// A language model's name + `+Kshot` (e.g. `llm-style+3shot`) shows it the K labelled
    /// training requests nearest to each request (few-shot).
    #[arg(long, default_value = "builtin")]
    policy: Vec<PolicyArg>,
    /// Adds every language-model variant after the policies named: zero-shot and few-shot in
    /// the style and the full mode, the fine-tuned model without and with few-shot.
    #[arg(long)]
    llm_variants: bool,
    /// How many labelled examples the few-shot variants of --llm-variants show.
    #[arg(long, default_value_t = 3, value_name = "K")]
    few_shot: usize,
    /// Reads every Nth instruction of each file (1 = all): one value for every file, or one
    /// per file in --instructions' order (e.g. `--every 6,1` for a sixth of the dev set and
    /// the whole sealed set).
    #[arg(long, value_delimiter = ',', value_name = "N")]
    every: Vec<usize>,
    /// For `llm`/`llm-style`/`llm-full`: the decision budget in ms instead of the model config's (to measure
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
pub(crate) struct DriveArgs {
    /// `baseline` (the default matrix), `builtin` (the built-in model), `llm` (the fine-tuned language model of assets/llm/model.toml), `llm-style` / `llm-full` (its base model zero-shot) or a matrix `kp,ki,kd,w_lat,w_heading,w_steer`.
    #[arg(long, default_value = "baseline")]
    policy: PolicyArg,
    /// Scenarios to drive (acceleration, lane_change, left_turn); repeat or comma-separate. Default: all.
    #[arg(long, value_delimiter = ',')]
    scenario: Vec<ScenarioKind>,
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
    /// With `--policy llm|llm-style|llm-full`: the decision budget, ms (default: assets/llm/model.toml).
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

pub(crate) fn threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// What `--policy` names: the default matrix, a model deciding for the
/// passenger, or a literal matrix `kp,ki,kd,w_lat,w_heading,w_steer`.
#[derive(Debug, Clone)]
pub(crate) enum PolicyArg {
    Baseline,
    /// A model, and for a language model how many labelled examples its
    /// prompt shows instead of the config's (`llm-style+3shot`).
    Model(Backend, Option<usize>),
    Matrix(String, ActionMatrix),
}

/// `NAME+Kshot` → (NAME, K); anything else is a name alone.
fn split_shots(s: &str) -> Result<(&str, Option<usize>), String> {
    let Some((name, shots)) = s.split_once('+') else {
        return Ok((s, None));
    };
    let k = shots
        .strip_suffix("shot")
        .and_then(|k| k.parse::<usize>().ok())
        .ok_or_else(|| format!("'{s}': after '+' write the number of examples, e.g. +3shot"))?;
    Ok((name, Some(k)))
}

/// The short name a policy's rows carry, written as `--policy` takes it:
/// the backend's name, and `+Kshot` when examples are shown (the inverse
/// of `split_shots`).
pub(crate) fn model_label(backend: Backend, shots: Option<usize>) -> String {
    match shots {
        Some(k) if k > 0 => format!("{}+{k}shot", backend.name()),
        _ => backend.name().to_string(),
    }
}

impl std::str::FromStr for PolicyArg {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let s = s.trim();
        if s == "baseline" {
            return Ok(PolicyArg::Baseline);
        }
        let (name, shots) = split_shots(s)?;
        if let Ok(b) = name.parse::<Backend>() {
            if shots.is_some() && b == Backend::Builtin {
                return Err(format!("'{s}': few-shot is for the language models"));
            }
            return Ok(PolicyArg::Model(b, shots));
        }
        s.parse::<ActionMatrix>()
            .map(|m| PolicyArg::Matrix(s.to_string(), m))
            .map_err(|e| {
                format!(
                    "'{s}' is neither baseline, builtin, llm, llm-style, llm-full nor a matrix kp,ki,kd,w_lat,w_heading,w_steer ({e})"
                )
            })
    }
}

/// The model `backend` names: the built-in one with the reader asked for,
/// or the language model (with the settings `llm` names replaced).
pub(crate) fn open_model(
    backend: Backend,
    ctx: &DriveContext,
    reader: &str,
    llm: LlmOverrides,
) -> Result<Arc<dyn PolicyModel>> {
    Ok(match backend {
        Backend::Builtin => Arc::new(drivetune::onboard::builtin_model_with(reader_choice(
            reader,
        ))?),
        Backend::Llm(mode) => Arc::new(open_language_model(
            mode,
            ctx.envelope.ranges().clone(),
            llm,
        )?),
    })
}

/// The policy under evaluation: a fixed matrix (checked by the envelope), or
/// a backend deciding through a co-pilot session.
pub(crate) fn policy_by_name(
    policy: &PolicyArg,
    ctx: &DriveContext,
    reader: &str,
    llm_budget_ms: Option<u64>,
) -> Result<Box<dyn DrivePolicy>> {
    Ok(match policy {
        PolicyArg::Baseline => Box::new(FixedPolicy::new(
            "baseline",
            ctx.envelope.ranges().default_matrix(),
            &ctx.envelope,
        )),
        PolicyArg::Model(backend, few_shot) => Box::new(ModelPolicy::new(
            open_model(
                *backend,
                ctx,
                reader,
                LlmOverrides {
                    budget_ms: llm_budget_ms,
                    few_shot: *few_shot,
                },
            )?,
            &ctx.envelope,
        )),
        PolicyArg::Matrix(text, matrix) => {
            if !ctx.envelope.contains(matrix) {
                eprintln!(
                    "note: the given matrix leaves the safety envelope; the envelope clamps it before driving"
                );
            }
            Box::new(FixedPolicy::new(
                &format!("matrix[{text}]"),
                *matrix,
                &ctx.envelope,
            ))
        }
    })
}

fn eval_drive(args: DriveArgs) -> Result<()> {
    let ctx = DriveContext::shipped()?;
    let policy = policy_by_name(&args.policy, &ctx, &args.reader, args.llm_budget_ms)?;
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
        scenarios: args.scenario,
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

/// "2nd", "3rd", "12th", "21st": the set label reads as English for any
/// stride (11, 12 and 13 take "th" whatever their last digit).
fn ordinal(n: usize) -> String {
    let suffix = match (n % 10, n % 100) {
        (_, 11..=13) => "th",
        (1, _) => "st",
        (2, _) => "nd",
        (3, _) => "rd",
        _ => "th",
    };
    format!("{n}{suffix}")
}

fn eval_alignment(args: AlignmentArgs) -> Result<()> {
    let ctx = DriveContext::shipped()?;
    let strides = strides(&args.every, args.instructions.len())?;
    let mut sets = vec![];
    for (file, every) in args.instructions.iter().zip(strides) {
        let instructions: Vec<_> = read_instructions(file)?
            .into_iter()
            .step_by(every)
            .collect();
        if instructions.is_empty() {
            bail!("{} holds no instructions", file.display());
        }
        let name = match every {
            1 => file.display().to_string(),
            n => format!("{} (every {})", file.display(), ordinal(n)),
        };
        sets.push((name, instructions));
    }
    let mut policies = args.policy.clone();
    if args.llm_variants {
        policies.extend(llm_variants(args.few_shot));
    }
    let style_of = |ins: &drivetune::eval::Instruction, m: &ActionMatrix| {
        Some(nearest_style(&ctx.envelope, ins.scenario, m))
    };
    let mut runs = vec![];
    for arg in &policies {
        let policy = policy_by_name(arg, &ctx, &args.reader, args.llm_budget_ms)?;
        for (file, instructions) in &sets {
            let started = std::time::Instant::now();
            let report = run_alignment(
                policy.as_ref(),
                &style_of,
                &ctx.envelope,
                &ctx.weights,
                instructions,
            );
            let per_decision = started.elapsed().as_secs_f64() / instructions.len() as f64;
            runs.push((file.clone(), report, per_decision));
        }
    }
    if let [(_, report, _)] = runs.as_slice() {
        if args.json {
            outln!("{}", serde_json::to_string(report)?);
        } else {
            print_alignment(report);
        }
    } else if args.json {
        let all: Vec<_> = runs
            .iter()
            .map(|(set, report, s)| serde_json::json!({"set": set, "seconds_per_decision": s, "report": report}))
            .collect();
        outln!("{}", serde_json::to_string(&all)?);
    } else {
        outln!(
            "| policy | set | n | command alignment | style hit % (level 1 / 2 / 3) | all | own answers' style hit % | fallbacks | clamped | p50 / p99 ms | s / decision |"
        );
        outln!("|---|---|--:|--:|--:|--:|--:|--:|--:|--:|--:|");
        for (set, r, per_decision) in &runs {
            let s = &r.summary;
            let levels: Vec<String> = s
                .by_level
                .values()
                .map(|l| format!("{:.1}", l.style_hit_rate))
                .collect();
            let own = s
                .own_style_hit_rate
                .map_or("—".into(), |h| format!("{h:.1}"));
            outln!(
                "| {} | {set} | {} | {:.1} | {} | {:.1} | {own} | {} | {} | {:.0} / {:.0} | {per_decision:.3} |",
                r.policy,
                s.n,
                s.mean_command_alignment,
                levels.join(" / "),
                s.style_hit_rate,
                s.fallbacks,
                s.clamped,
                s.latency_p50_ms,
                s.latency_p99_ms,
            );
        }
    }
    Ok(())
}

/// One stride per instruction file: `every` holds none (all lines), one for
/// every file, or one per file.
fn strides(every: &[usize], files: usize) -> Result<Vec<usize>> {
    if every.contains(&0) {
        bail!("--every counts from 1 (every line)");
    }
    Ok(match every {
        [] => vec![1; files],
        [n] => vec![*n; files],
        many if many.len() == files => many.to_vec(),
        many => bail!(
            "--every has {} values for {files} instruction files (give one, or one per file)",
            many.len()
        ),
    })
}

/// The language model in every way it can answer: zero-shot and with `k`
/// labelled examples, in the style and the full mode, and fine-tuned.
fn llm_variants(k: usize) -> Vec<PolicyArg> {
    [OutputMode::Style, OutputMode::Full, OutputMode::Compact]
        .into_iter()
        .flat_map(|mode| {
            [
                PolicyArg::Model(Backend::Llm(mode), Some(0)),
                PolicyArg::Model(Backend::Llm(mode), Some(k)),
            ]
        })
        .collect()
}

/// One policy on one set: by level, the fallbacks, every miss.
fn print_alignment(report: &drivetune::eval::AlignmentReport) {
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
    outln!(
        "{}",
        fallback_line(report.summary.fallbacks, report.items.len())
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
    for i in report.items.iter().filter(|i| i.fallback.is_some()) {
        outln!(
            "fallback: \"{}\": {}",
            i.text,
            i.fallback.as_deref().unwrap_or("")
        );
    }
}

/// How many decisions the policy's own model made, and how many a fallback.
fn fallback_line(fallbacks: usize, n: usize) -> String {
    format!(
        "decided by the policy's own model: {} of {n}; by a fallback: {fallbacks} ({:.1} %)",
        n - fallbacks.min(n),
        100.0 * fallbacks as f64 / n.max(1) as f64
    )
}

pub(crate) fn run(cmd: EvalCommand, data_dir: &std::path::Path) -> Result<()> {
    match cmd {
        EvalCommand::Drive(args) => eval_drive(args),
        EvalCommand::Alignment(args) => eval_alignment(args),
        EvalCommand::Study(args) => {
            let weather = super::parse_weather(args.weather())?;
            super::study::run(args, data_dir, weather)
        }
        EvalCommand::Understanding(args) => super::understanding::eval_understanding(args),
        EvalCommand::Paper(args) => super::paper::run(args, data_dir),
    }
}

#[cfg(test)]
mod tests {
    use super::ordinal;

    #[test]
    fn set_labels_use_english_ordinals() {
        let got: Vec<_> = [1, 2, 3, 4, 11, 12, 13, 21, 22, 23, 100, 101, 111, 112]
            .into_iter()
            .map(ordinal)
            .collect();
        assert_eq!(
            got,
            [
                "1st", "2nd", "3rd", "4th", "11th", "12th", "13th", "21st", "22nd", "23rd",
                "100th", "101st", "111th", "112th"
            ]
        );
    }
}
