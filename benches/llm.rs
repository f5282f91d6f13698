//! One decision by SmolLM2-135M-Instruct (the language-model backend) on this
//! machine's cores, in all three output modes (`compact`: the fine-tuned
//! adapter; `style` and `full`: the base model zero-shot): a request in the scenario of the
//! previous one (the cached prompt prefix is reused, as in a trip) and one in
//! another scenario (the scenario's part of S is prefilled again). Prints the
//! process's peak memory. Needs `python3 scripts/fetch_models.py smollm2`;
//! without it, it says so and measures nothing.
//!
//!     cargo bench --bench llm

mod common;

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use drivetune::domain::ScenarioKind;
use drivetune::llm::{LlmConfig, LlmPolicy, OutputMode};
use drivetune::policy::{Envelope, PolicyInput, Ranges, decide, system_message};
use drivetune::scene::SceneDescription;
use drivetune::sim::Weather;

fn peak_rss_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let kb: f64 = status
        .lines()
        .find(|l| l.starts_with("VmHWM:"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()?;
    Some(kb / 1024.0)
}

fn bench(c: &mut Criterion) {
    let env = Envelope::shipped().unwrap();
    let scene = SceneDescription::from_weather(Weather::Rain);
    let mut group = c.benchmark_group("llm_decision");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(30));
    // Under `cargo test` (no `--bench`) only the default mode, to check the
    // bench runs: the zero-shot modes each prefill a ~940-token system
    // message, 14 s apiece on CI's 2 cores.
    let full = common::measuring();
    let modes: &[OutputMode] = if full {
        &[OutputMode::Compact, OutputMode::Style, OutputMode::Full]
    } else {
        &[OutputMode::Compact]
    };
    for &mode in modes {
        let mut cfg = LlmConfig::shipped().unwrap();
        cfg.use_mode(mode);
        cfg.fallback_to_builtin = false;
        cfg.budget_ms = 60_000;
        let path = cfg.model_path();
        if !path.is_file() {
            eprintln!(
                "llm bench: {} missing; run `python3 scripts/fetch_models.py smollm2`",
                path.display()
            );
            return;
        }
        let p = LlmPolicy::open(&path, cfg, Ranges::shipped().unwrap()).unwrap();
        let decide_in = |scenario: ScenarioKind, text: &str| {
            let sys = system_message(env.ranges(), "demo", Some(scenario), &scene.text);
            decide(
                &p,
                &env,
                &env.ranges().default_matrix(),
                &PolicyInput {
                    instruction: text,
                    system_message: &sys,
                    frame: None,
                    scene_hint: Some(scene.clone()),
                    history: &[],
                    scenario: Some(scenario),
                },
            )
            .unwrap()
        };
        let label = format!("{mode:?}").to_lowercase();
        group.bench_function(format!("{label}_same_scenario"), |b| {
            b.iter(|| {
                black_box(decide_in(
                    ScenarioKind::LeftTurn,
                    "take the turn gently please",
                ))
            })
        });
        let mut flip = false;
        group.bench_function(format!("{label}_other_scenario"), |b| {
            b.iter(|| {
                flip = !flip;
                let sc = if flip {
                    ScenarioKind::LaneChange
                } else {
                    ScenarioKind::Acceleration
                };
                black_box(decide_in(sc, "I'm late, hurry up"))
            })
        });
    }
    group.finish();
    if let Some(mb) = peak_rss_mb() {
        println!("llm bench: peak RSS of the process {mb:.0} MB");
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
