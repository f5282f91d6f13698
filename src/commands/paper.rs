//! `drivetune eval paper`: the paper's experiments in one run, each figure
//! over several seeds beside the published one; report.md, results.json and
//! SVG figures in one folder.

use std::io::{IsTerminal, Write as _};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;

use super::eval::{open_model, threads};
use drivetune::control::RoadEstimate;
use drivetune::copilot::{Camera, Situation};
use drivetune::domain::ActionMatrix;
use drivetune::domain::ScenarioKind;
use drivetune::eval::{
    AlignmentRow, DriveContext, DriveOptions, DrivePolicy, FidelityRow, Instruction, LatencyRow,
    ModelPolicy, PaperReport, PaperSettings, Provenance, RunSize, SimulatedPassenger, StudyOptions,
    StudySystem, map_on_threads, nearest_style, read_instructions, run_alignment, run_drive,
    run_study, study_tables, table1, trace_figure,
};
use drivetune::llm::OutputMode;
use drivetune::onboard::{Backend, LlmOverrides};
use drivetune::policy::PolicyModel;
use drivetune::sim::{Manoeuvre, TripLog, Weather, run_trip};

#[derive(Args)]
pub(crate) struct PaperArgs {
    /// report.md, results.json and the SVG figures go here (default: <data dir>/paper).
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// A CI-sized subset (a few minutes on 2 cores; assets/eval/paper.toml's [quick]):
    /// checks that everything runs, not the paper's numbers.
    #[arg(long)]
    quick: bool,
    /// Seeds 1..=N instead of the settings' count.
    #[arg(long, value_name = "N")]
    seeds: Option<u64>,
}

/// A path of the checkout (an instruction set, the study's passengers):
/// as given when it exists from here, else under the checkout the binary was
/// built from, so `eval paper` runs from any directory.
fn checkout_path(relative: &str) -> PathBuf {
    let here = PathBuf::from(relative);
    if here.exists() {
        return here;
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join(relative)
}

/// One line per stage on standard error: what runs, then how long it took.
struct Progress {
    stage: usize,
    stages: usize,
    started: Instant,
}

impl Progress {
    fn begin(&mut self, what: &str) {
        self.stage += 1;
        self.started = Instant::now();
        eprintln!("[{}/{}] {what} ...", self.stage, self.stages);
    }
    fn end(&self, summary: &str) {
        eprintln!(
            "[{}/{}] done in {:.1} s: {summary}",
            self.stage,
            self.stages,
            self.started.elapsed().as_secs_f64()
        );
    }
}

fn subset(all: Vec<Instruction>, per_scenario: Option<usize>) -> Vec<Instruction> {
    let Some(n) = per_scenario else { return all };
    let mut out = vec![];
    for k in ScenarioKind::ALL {
        out.extend(all.iter().filter(|i| i.scenario == k).take(n).cloned());
    }
    out
}

fn commit() -> String {
    let git = Command::new("git")
        .args([
            "-C",
            env!("CARGO_MANIFEST_DIR"),
            "rev-parse",
            "--short=12",
            "HEAD",
        ])
        .output();
    let dirty = Command::new("git")
        .args([
            "-C",
            env!("CARGO_MANIFEST_DIR"),
            "status",
            "--porcelain",
            "--untracked-files=no",
        ])
        .output();
    match git {
        Ok(o) if o.status.success() => {
            let hash = String::from_utf8_lossy(&o.stdout).trim().to_string();
            let changed = dirty.is_ok_and(|d| !d.stdout.is_empty());
            if changed {
                format!("{hash} (with uncommitted changes)")
            } else {
                hash
            }
        }
        _ => "unknown (not built from a git checkout)".into(),
    }
}

fn machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_string())
        })
        .unwrap_or_else(|| "an unknown CPU".into());
    format!("{cpu}, {} cores", threads())
}

fn date_utc() -> String {
    Command::new("date")
        .args(["-u", "+%Y-%m-%d %H:%M"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map_or_else(
            || "unknown date".into(),
            |o| String::from_utf8_lossy(&o.stdout).trim().to_string(),
        )
}

/// Times `n` decisions of `policy` over the instructions (cycled), with
/// the stages a language model reports.
fn time_decisions(
    name: &str,
    policy: &dyn DrivePolicy,
    instructions: &[Instruction],
    n: usize,
) -> LatencyRow {
    let (mut times, mut stages, mut fallbacks) = (vec![], vec![], 0);
    for ins in instructions.iter().cycle().take(n) {
        let d = policy.decide(
            Some(ins),
            ins.scenario,
            ins.weather.unwrap_or(Weather::Sunny),
        );
        if let Some(l) = d.latency {
            times.push(l.as_secs_f64() * 1e3);
        }
        if let Some(s) = d.stages {
            stages.push(s);
        }
        fallbacks += usize::from(d.fallback.is_some());
    }
    LatencyRow::measured(name, &times, &stages, fallbacks)
}

/// CommonRoad's single-track model through scripts/commonroad_compare.py, on
/// every manoeuvre with and without equal axle stiffness.
fn fidelity(work: &Path) -> Result<Vec<FidelityRow>, String> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/commonroad_compare.py");
    let probe = Command::new("python3")
        .args([
            "-c",
            "from vehiclemodels.vehicle_dynamics_st import vehicle_dynamics_st",
        ])
        .output();
    if !probe.is_ok_and(|o| o.status.success()) {
        return Err("python3 with commonroad-vehicle-models==3.0.2 is not installed (scripts/setup.sh installs it)".into());
    }
    let params = drivetune::sim::VehicleParams::shipped().map_err(|e| e.to_string())?;
    let specs = drivetune::sim::Manoeuvres::shipped().map_err(|e| e.to_string())?;
    let mut rows = vec![];
    for m in [
        Manoeuvre::StepSteer,
        Manoeuvre::SineSteer,
        Manoeuvre::Braking,
        Manoeuvre::LeftTurn,
    ] {
        for equal in [true, false] {
            let run = drivetune::sim::run_manoeuvre(&params, &specs, m, equal);
            let file = work.join("manoeuvre.json");
            let json = serde_json::to_string(&run).map_err(|e| e.to_string())?;
            std::fs::write(&file, json)
                .map_err(|e| format!("cannot write {}: {e}", file.display()))?;
            let out = Command::new("python3")
                .arg(&script)
                .arg(&file)
                .output()
                .map_err(|e| format!("cannot run {}: {e}", script.display()))?;
            if !out.status.success() {
                return Err(format!(
                    "{} failed on {m:?}: {}",
                    script.display(),
                    String::from_utf8_lossy(&out.stderr).trim()
                ));
            }
            let v: serde_json::Value = serde_json::from_slice(&out.stdout)
                .map_err(|e| format!("the comparison script's answer is not JSON: {e}"))?;
            rows.push(
                FidelityRow::from_comparison(&v)
                    .ok_or_else(|| format!("the comparison script's answer lacks a field: {v}"))?,
            );
        }
    }
    let _ = std::fs::remove_file(work.join("manoeuvre.json"));
    Ok(rows)
}

/// The baseline's trip and the policy's for the traced request, in every weather.
fn traces(
    ctx: &DriveContext,
    policy: &dyn DrivePolicy,
    scenario: ScenarioKind,
    request: &str,
    seed: u64,
) -> Result<Vec<(TripLog, TripLog)>> {
    let sc = ctx
        .scenarios
        .iter()
        .find(|s| s.kind == scenario)
        .with_context(|| format!("no scenario {}", scenario.name()))?;
    let ins = Instruction {
        text: request.to_string(),
        scenario,
        style: drivetune::policy::Style::Moderate,
        level: 1,
        weather: None,
        group: None,
    };
    // Decided in order first; the ten trips are independent, so they share
    // the cores (one at a time they took 61-80 s of a quick run's figures).
    let camera = Camera::simulated();
    let jobs: Vec<(Weather, RoadEstimate, ActionMatrix)> = Weather::ALL
        .into_iter()
        .flat_map(|w| {
            let road = camera.road(&Situation::new(Some(scenario), Some(w)));
            let decided = policy.decide(Some(&ins), scenario, w).matrix;
            [
                (w, road, ctx.envelope.ranges().default_matrix()),
                (w, road, decided),
            ]
        })
        .collect();
    let logs = map_on_threads(&jobs, threads(), |_, &(weather, road, matrix)| {
        run_trip(&ctx.trip_setup(sc, weather, road, matrix, seed))
    });
    let mut logs = logs.into_iter();
    let mut out = vec![];
    while let (Some(baseline), Some(policy)) = (logs.next(), logs.next()) {
        out.push((baseline, policy));
    }
    Ok(out)
}

pub(crate) fn run(args: PaperArgs, data_dir: &Path) -> Result<()> {
    let started = Instant::now();
    let settings = PaperSettings::shipped()?;
    let size: RunSize = if args.quick {
        settings.quick.clone()
    } else {
        settings.full.clone()
    };
    let seeds: Vec<u64> = (1..=args.seeds.unwrap_or(size.seeds).max(1)).collect();
    let out = args.out.clone().unwrap_or_else(|| data_dir.join("paper"));
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let set_path = checkout_path(&size.instructions);
    let instructions = subset(
        read_instructions(&set_path)?,
        size.instructions_per_scenario,
    );
    if instructions.is_empty() {
        bail!("{} holds no instructions", set_path.display());
    }
    let ctx = DriveContext::shipped()?;
    let builtin: Arc<dyn PolicyModel> =
        open_model(Backend::Builtin, &ctx, "auto", LlmOverrides::default())?;
    let policy = ModelPolicy::new(builtin.clone(), &ctx.envelope);
    // The fine-tuned language model, where its files are (never in --quick:
    // its decisions take ~0.5 s each).
    let language_model: Result<Arc<dyn PolicyModel>, String> = if args.quick {
        Err("--quick times the built-in model only".into())
    } else {
        open_model(
            Backend::Llm(OutputMode::Compact),
            &ctx,
            "auto",
            LlmOverrides::default(),
        )
        .map_err(|e| format!("{e:#}"))
    };
    let mut progress = Progress {
        stage: 0,
        stages: 6,
        started: Instant::now(),
    };

    let driven: Vec<Instruction> = instructions
        .iter()
        .step_by(size.table1_every.unwrap_or(1).max(1))
        .cloned()
        .collect();
    progress.begin(&format!(
        "Table 1: {} instructions × 5 weathers, {} seeds",
        driven.len(),
        seeds.len()
    ));
    let mut drives = vec![];
    for &seed in &seeds {
        let opts = DriveOptions {
            scenarios: vec![],
            weathers: vec![],
            instructions: driven.clone(),
            seed,
            threads: threads(),
        };
        drives.push(run_drive(&ctx, &policy, &opts)?);
    }
    let table = table1(&drives);
    progress.end(&format!(
        "{} trips per seed",
        drives.first().map_or(0, |d| d.trips.len())
    ));

    progress.begin("command alignment by directness level");
    let style_of = |ins: &Instruction, m: &drivetune::policy::ActionMatrix| {
        Some(nearest_style(&ctx.envelope, ins.scenario, m))
    };
    let set_name = size.instructions.clone();
    let mut alignment = vec![];
    let mut aligned = |name: &str, p: &dyn DrivePolicy| {
        let r = run_alignment(p, &style_of, &ctx.envelope, &ctx.weights, &instructions);
        alignment.push(AlignmentRow {
            policy: name.to_string(),
            set: set_name.clone(),
            n: r.summary.n,
            command_alignment: r.summary.mean_command_alignment,
            style_hit_by_level: r
                .summary
                .by_level
                .iter()
                .map(|(k, v)| (k.to_string(), v.style_hit_rate))
                .collect(),
            style_hit: r.summary.style_hit_rate,
            fallbacks: r.summary.fallbacks,
        });
    };
    aligned("builtin", &policy);
    let llm_policy = language_model
        .as_ref()
        .ok()
        .map(|m| ModelPolicy::new(m.clone(), &ctx.envelope));
    if let Some(p) = &llm_policy {
        aligned("llm", p);
    }
    progress.end(&format!("{} policies", alignment.len()));

    progress.begin("latency per decision");
    let mut latency = vec![time_decisions(
        "builtin",
        &policy,
        &instructions,
        size.latency_decisions,
    )];
    latency.push(match &llm_policy {
        Some(p) => time_decisions("llm", p, &instructions, size.latency_decisions),
        None => LatencyRow::skipped(
            "llm",
            language_model.as_ref().err().map_or("", String::as_str),
        ),
    });
    progress.end(&format!("{} backends", latency.len()));

    progress.begin("the simulated-passenger study (takeovers, ablation, ratings)");
    let mut passengers = SimulatedPassenger::load_dir(&checkout_path("profiles/study"))?;
    if let Some(n) = size.study_passengers {
        passengers.truncate(n);
    }
    let system = StudySystem {
        model: builtin.clone(),
        envelope: ctx.envelope.clone(),
    };
    let show_bar = std::io::stderr().is_terminal();
    let mut studies = vec![];
    for &seed in &seeds {
        let opts = StudyOptions {
            trips_per_instruction: size.study_trips_per_instruction,
            memory: true,
            seed,
            weather: Weather::Sunny,
            k: 3,
            work_dir: out.join(format!("study-seed-{seed}")),
            threads: threads(),
            progress: Some(Box::new(move |done, total| {
                if show_bar {
                    let mut err = std::io::stderr().lock();
                    let _ = write!(err, "\r    seed {seed}: {done}/{total} trips");
                    if done == total {
                        let _ = writeln!(err);
                    }
                }
            })),
        };
        studies.push(run_study(&passengers, Some(&system), "builtin", &opts)?);
    }
    let (takeover, ablation, ratings) = study_tables(&studies, &settings.paper);
    progress.end(&format!(
        "{} passengers × {} seeds",
        passengers.len(),
        seeds.len()
    ));

    progress.begin("simulator fidelity against CommonRoad's single-track model");
    let (fidelity_rows, fidelity_skipped) = match fidelity(&out) {
        Ok(rows) => (rows, None),
        Err(why) => (vec![], Some(why)),
    };
    progress.end(&format!("{} comparisons", fidelity_rows.len()));

    progress.begin("figures");
    let mut figures = vec![];
    let write = |name: &str, text: &str| -> Result<()> {
        let path = out.join(name);
        std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))
    };
    for k in ScenarioKind::ALL {
        let request = settings.trace.get(k.name()).map_or("", String::as_str);
        let trips = traces(&ctx, &policy, k, request, seeds[0])?;
        let name = format!("trace_{}.svg", k.name());
        write(&name, &trace_figure(k, request, &trips, "builtin"))?;
        figures.push(name);
    }
    let mut report = PaperReport {
        provenance: Provenance {
            commit: commit(),
            machine: machine(),
            date_utc: date_utc(),
            quick: args.quick,
            seeds: seeds.clone(),
            instructions: size.instructions.clone(),
            instructions_used: instructions.len(),
            instructions_driven: driven.len(),
            elapsed_s: 0.0,
        },
        paper: settings.paper.clone(),
        table1: table,
        alignment,
        latency,
        takeover,
        ablation,
        ratings,
        fidelity: fidelity_rows,
        fidelity_skipped,
        figures: vec![],
    };
    for (name, svg) in report.bar_figures() {
        write(&name, &svg)?;
        figures.push(name);
    }
    report.figures = figures;
    progress.end(&format!("{} SVG files", report.figures.len()));

    report.provenance.elapsed_s = started.elapsed().as_secs_f64();
    write("results.json", &serde_json::to_string_pretty(&report)?)?;
    write("report.md", &report.markdown())?;
    println!("{}", report.markdown());
    println!(
        "wrote {} (report.md, results.json, {} figures)",
        out.display(),
        report.figures.len()
    );
    Ok(())
}
