//! `drivetune scene` (analyse a frame, render the synthetic set) and
//! `drivetune dataset export` (fine-tuning conversations).

use std::io::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Subcommand;

use drivetune::eval::{DriveContext, read_instructions};
use drivetune::policy::BuiltinModel;
use drivetune::scene::{analyse, load_frame, synth};
use drivetune::sim::Weather;

use drivetune::domain::ScenarioKind;

#[derive(Subcommand)]
pub(crate) enum SceneCommand {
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

pub(crate) fn scene(cmd: SceneCommand) -> Result<()> {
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
            for s in ScenarioKind::ALL {
                for w in Weather::ALL {
                    let img = synth::render(s, w, synth::DrawStyle::Shipped, seed, width, height);
                    let path = out.join(format!("synthetic_{s}_{w}.jpg"));
                    img.save(&path)
                        .with_context(|| format!("cannot write {}", path.display()))?;
                }
            }
            outln!(
                "wrote {} synthetic frames to {}",
                ScenarioKind::ALL.len() * Weather::ALL.len(),
                out.display()
            );
        }
    }
    Ok(())
}

#[derive(Subcommand)]
pub(crate) enum DatasetCommand {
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

fn dataset_export(out: &Path, n: usize, instructions: &Path, mode: &str) -> Result<()> {
    use drivetune::eval::dataset;
    use drivetune::llm::OutputMode;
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

pub(crate) fn dataset(cmd: DatasetCommand) -> Result<()> {
    match cmd {
        DatasetCommand::Export {
            out,
            n,
            instructions,
            mode,
        } => dataset_export(&out, n, &instructions, &mode),
    }
}
