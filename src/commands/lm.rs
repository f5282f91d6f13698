//! `drivetune train lm --export FILE`: the fine-tuning examples of the
//! on-board language model, as token ids, for `scripts/train_lm.py`.

use std::io::Write as _;
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use serde_json::json;
use sha2::{Digest, Sha256};

use drivetune::domain::Weather;
use drivetune::eval::dataset::labelled_answer;
use drivetune::eval::read_instructions;
use drivetune::llm::{LlmConfig, LlmPolicy, OutputMode, compact_answer};
use drivetune::policy::{BuiltinModel, Envelope, PolicyInput};
use drivetune::scene::SceneDescription;

#[derive(Args)]
pub struct LmArgs {
    /// Where the examples go (JSONL: prompt and answer token ids).
    #[arg(long, value_name = "FILE")]
    export: PathBuf,
    /// Labelled instruction sets to teach (never the sealed set).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "assets/instructions/train.jsonl"
    )]
    instructions: Vec<PathBuf>,
    /// For the first N examples, also write llama.cpp's greedy answer of the
    /// base model, which the script's forward pass must reproduce (`--check`).
    #[arg(long, default_value_t = 8)]
    greedy: usize,
}

pub fn export(args: LmArgs) -> Result<()> {
    // The examples carry the teacher's matrices, and the teacher is what the
    // binary embeds.
    super::require_built_from_checkout(None, "the export")?;
    let envelope = Envelope::shipped()?;
    let teacher = BuiltinModel::shipped()?;
    let mut cfg = LlmConfig::shipped()?;
    cfg.mode = OutputMode::Compact;
    // The base model's tokens and greedy answers: no adapter.
    cfg.lora = None;
    let path = cfg.model_path();
    let llm = LlmPolicy::open(&path, cfg, envelope.ranges().clone())?;
    let mut text = String::new();
    let mut identity = Sha256::new();
    let mut n = 0usize;
    for file in &args.instructions {
        for ins in read_instructions(file)? {
            // Every weather in turn, so each scenario meets all five.
            let weather = Weather::ALL[n % Weather::ALL.len()];
            let Some((matrix, _)) = labelled_answer(&teacher, &envelope, &ins, weather) else {
                continue;
            };
            let answer = compact_answer(ins.style, &matrix);
            let input = PolicyInput {
                instruction: &ins.text,
                system_message: "",
                frame: None,
                scene_hint: Some(SceneDescription::from_weather(weather)),
                history: &[],
                scenario: Some(ins.scenario),
            };
            let (prompt, answer_ids) = llm
                .example_tokens(&input, &answer)
                .map_err(|e| anyhow::anyhow!("{}: {e}", ins.text))?;
            identity.update(format!("{}|{}\n", joined(&prompt), joined(&answer_ids)));
            let mut line = json!({
                "prompt": prompt, "answer": answer_ids, "text": answer,
                "instruction": ins.text, "scenario": ins.scenario, "style": ins.style,
                "level": ins.level, "weather": weather.to_string(),
            });
            if n < args.greedy {
                let greedy = llm
                    .greedy_tokens(&prompt, 12)
                    .map_err(|e| anyhow::anyhow!("greedy answer: {e}"))?;
                line["llama_greedy"] = json!(greedy);
            }
            text.push_str(&line.to_string());
            text.push('\n');
            n += 1;
        }
    }
    if let Some(parent) = args.export.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("cannot create {}", parent.display()))?;
    }
    std::fs::write(&args.export, text)
        .with_context(|| format!("cannot write {}", args.export.display()))?;
    outln!("{n} examples -> {}", args.export.display());
    // What scripts/train_lm.py records as `drivetune.examples_sha256`.
    outln!("examples sha256 {:x}", identity.finalize());
    Ok(())
}

fn joined(ids: &[i32]) -> String {
    ids.iter().map(i32::to_string).collect::<Vec<_>>().join(",")
}
