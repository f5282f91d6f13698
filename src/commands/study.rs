//! `drivetune eval study`: the paper's human-in-the-loop experiments with
//! simulated passengers (takeover rate by directness, memory ablation,
//! ratings with a one-sided Wilcoxon test).

use std::io::{IsTerminal, Write as _};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Result, bail};
use clap::Args;

use super::eval::{PolicyArg, model_label, open_model};
use drivetune::eval::{DriveContext, SimulatedPassenger, StudyOptions, StudySystem, run_study};
use drivetune::onboard::LlmOverrides;
use drivetune::policy::PolicyModel;

#[derive(Args)]
pub struct StudyArgs {
    /// A folder of passenger files (*.toml); the shipped seven are in profiles/study/.
    #[arg(long, value_name = "DIR", default_value = "profiles/study")]
    passengers: PathBuf,
    /// The system under test, driven beside the baseline: `builtin`, `llm`, `llm-style`, `llm-full`,
    /// or `baseline` (the baseline alone).
    #[arg(long, default_value = "builtin")]
    policy: PolicyArg,
    /// `on` also drives the system with each passenger's growing memory (the ablation).
    #[arg(long, default_value = "on", value_parser = ["on", "off"])]
    memory: String,
    #[arg(long, default_value_t = 1)]
    trips_per_instruction: usize,
    /// results.json, table.md, trips' candump logs, memories and the SVG plots go here
    /// (default: <data dir>/study).
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    #[arg(long, default_value = "sunny")]
    weather: String,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Passengers driven at once (default: the machine's cores).
    #[arg(long)]
    threads: Option<usize>,
    /// One JSON object on standard output (the table still goes to --out).
    #[arg(long)]
    json: bool,
}

impl StudyArgs {
    pub fn weather(&self) -> &str {
        &self.weather
    }
}

pub fn run(args: StudyArgs, data_dir: &Path, weather: drivetune::sim::Weather) -> Result<()> {
    let passengers = SimulatedPassenger::load_dir(&args.passengers)?;
    let ctx = DriveContext::shipped()?;
    let (model, name): (Option<Arc<dyn PolicyModel>>, String) = match &args.policy {
        PolicyArg::Baseline => (None, "baseline".into()),
        PolicyArg::Model(b, few_shot) => {
            let llm = LlmOverrides {
                budget_ms: None,
                few_shot: *few_shot,
            };
            // The rows say which variant drove, as --policy named it.
            let name = model_label(*b, *few_shot);
            (Some(open_model(*b, &ctx, "auto", llm)?), name)
        }
        PolicyArg::Matrix(..) => {
            bail!("the study drives a model beside the baseline, not a matrix")
        }
    };
    let system = model.map(|model| StudySystem {
        model,
        envelope: ctx.envelope.clone(),
    });
    let out = args.out.clone().unwrap_or_else(|| data_dir.join("study"));
    let show_progress = std::io::stderr().is_terminal();
    let opts = StudyOptions {
        trips_per_instruction: args.trips_per_instruction,
        memory: args.memory == "on",
        seed: args.seed,
        weather,
        k: 3,
        work_dir: out.clone(),
        threads: args
            .threads
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())),
        progress: Some(Box::new(move |done, total| {
            if show_progress || done == total {
                let width = 30;
                let filled = done * width / total.max(1);
                let mut err = std::io::stderr().lock();
                let _ = write!(
                    err,
                    "\r[{}{}] {done}/{total} trips",
                    "#".repeat(filled),
                    ".".repeat(width - filled)
                );
                if done == total {
                    let _ = writeln!(err);
                }
            }
        })),
    };
    let report = run_study(&passengers, system.as_ref(), &name, &opts)?;
    let written = report.write(&out)?;
    if args.json {
        let summary = serde_json::json!({
            "policy": report.policy,
            "passengers": report.passengers,
            "seed": report.seed,
            "trips": report.trips.len(),
            "takeover_rate": report.takeover_rate,
            "ablation": report.ablation,
            "ratings": report.ratings,
            "elapsed_s": report.elapsed_s,
            "out": out.display().to_string(),
        });
        println!("{summary}");
    } else {
        print!("{}", report.markdown());
        println!();
        for p in written {
            println!("wrote {}", p.display());
        }
    }
    Ok(())
}
