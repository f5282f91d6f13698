//! `drivetune train lm --export FILE`: the fine-tuning examples of the
//! on-board language model, as token ids, for `scripts/train_lm.py`, from
//! the pinned taught answers (`--pin` writes them from today's teacher).

use std::io::Write as _;
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use serde_json::json;
use sha2::{Digest, Sha256};

use drivetune::eval::dataset::{read_taught_answers, taught_answers, tuned_corpus};
use drivetune::llm::{LlmConfig, LlmPolicy, OutputMode};
use drivetune::policy::{BuiltinModel, Envelope, PolicyInput};
use drivetune::scene::SceneDescription;

#[derive(Args)]
pub struct LmArgs {
    /// Where the examples go (JSONL: prompt and answer token ids).
    #[arg(long, value_name = "FILE", required_unless_present = "pin")]
    export: Option<PathBuf>,
    /// The answers the shipped adapter was taught (the label's style, the
    /// teacher's matrix), which the export reads.
    #[arg(
        long,
        value_name = "FILE",
        default_value = "assets/llm/taught_answers.jsonl"
    )]
    taught: PathBuf,
    /// Write the taught answers afresh from today's built-in model (the
    /// teacher) before exporting; the adapter must then be retrained.
    #[arg(long)]
    pin: bool,
    /// Labelled instruction sets to teach (never the sealed set); by
    /// default the fine-tune's corpus, `tuned_corpus` in assets/llm/model.toml.
    /// A request that a `measured_sets` file repeats is left out.
    #[arg(long, value_delimiter = ',', value_name = "FILE[,FILE...]")]
    instructions: Vec<PathBuf>,
    /// For the first N examples, also write llama.cpp's greedy answer of the
    /// base model, which the script's forward pass must reproduce (`--check`).
    #[arg(long, default_value_t = 8)]
    greedy: usize,
}

pub fn export(args: LmArgs) -> Result<()> {
    // The prompt (and, with --pin, the teacher) is what the binary embeds.
    super::require_built_from_checkout(None, "the export")?;
    let envelope = Envelope::shipped()?;
    let mut cfg = LlmConfig::shipped()?;
    let files = if args.instructions.is_empty() {
        cfg.tuned_corpus.iter().map(PathBuf::from).collect()
    } else {
        args.instructions.clone()
    };
    let measured: Vec<PathBuf> = cfg.measured_sets.iter().map(PathBuf::from).collect();
    let (corpus, repeats) = tuned_corpus(&files, &measured)?;
    if !repeats.is_empty() {
        outln!(
            "left out {} requests that a measured set ({}) repeats",
            repeats.len(),
            cfg.measured_sets.join(", ")
        );
    }
    if args.pin {
        pin(&args.taught, &corpus, &envelope)?;
    }
    let Some(export) = &args.export else {
        return Ok(());
    };
    let taught = read_taught_answers(&args.taught, &corpus, &envelope)?;
    cfg.mode = OutputMode::Compact;
    // The base model's tokens and greedy answers: no adapter.
    cfg.lora = None;
    let path = cfg.model_path();
    let llm = LlmPolicy::open(&path, cfg, envelope.ranges().clone())?;
    let mut text = String::new();
    let mut identity = Sha256::new();
    for (n, (ins, t)) in corpus.iter().zip(&taught).enumerate() {
        let input = PolicyInput {
            instruction: &ins.text,
            system_message: "",
            frame: None,
            scene_hint: Some(SceneDescription::from_weather(t.weather)),
            history: &[],
            scenario: Some(ins.scenario),
        };
        let (prompt, answer_ids) = llm
            .example_tokens(&input, &t.answer)
            .map_err(|e| anyhow::anyhow!("{}: {e}", ins.text))?;
        identity.update(format!("{}|{}\n", joined(&prompt), joined(&answer_ids)));
        let mut line = json!({
            "prompt": prompt, "answer": answer_ids, "text": t.answer,
            "instruction": ins.text, "scenario": ins.scenario, "style": ins.style,
            "level": ins.level, "weather": t.weather.to_string(),
        });
        if n < args.greedy {
            let greedy = llm
                .greedy_tokens(&prompt, 12)
                .map_err(|e| anyhow::anyhow!("greedy answer: {e}"))?;
            line["llama_greedy"] = json!(greedy);
        }
        text.push_str(&line.to_string());
        text.push('\n');
    }
    if let Some(parent) = export.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("cannot create {}", parent.display()))?;
    }
    std::fs::write(export, text).with_context(|| format!("cannot write {}", export.display()))?;
    outln!("{} examples -> {}", taught.len(), export.display());
    // What scripts/train_lm.py records as `drivetune.examples_sha256`.
    outln!("examples sha256 {:x}", identity.finalize());
    Ok(())
}

/// Today's teacher's answers, written over the pinned ones, with how many
/// of them changed (each one the adapter has not been taught).
fn pin(
    path: &std::path::Path,
    corpus: &[drivetune::eval::Instruction],
    envelope: &Envelope,
) -> Result<()> {
    let teacher = BuiltinModel::shipped()?;
    let fresh = taught_answers(&teacher, envelope, corpus)?;
    let before = read_taught_answers(path, corpus, envelope).ok();
    let mut text = String::new();
    for t in &fresh {
        text.push_str(&serde_json::to_string(t)?);
        text.push('\n');
    }
    std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))?;
    match before {
        Some(before) => {
            let changed = before.iter().zip(&fresh).filter(|(a, b)| a != b).count();
            let then = if changed == 0 {
                ""
            } else {
                " (retrain the adapter)"
            };
            outln!(
                "{changed} of {} taught answers changed -> {}{then}",
                fresh.len(),
                path.display()
            );
        }
        None => outln!("{} taught answers -> {}", fresh.len(), path.display()),
    }
    Ok(())
}

fn joined(ids: &[i32]) -> String {
    ids.iter().map(i32::to_string).collect::<Vec<_>>().join(",")
}
