//! The language-model policy backend with a real model (SmolLM2-135M-Instruct
//! through llama.cpp). Needs `python3 scripts/fetch_models.py smollm2`; CI
//! fetches it and sets DRIVETUNE_REQUIRE_MODELS=1, so there a missing model
//! fails instead of skipping.

mod common;

use std::time::Instant;

use drivetune::eval::read_instructions;
use drivetune::llm::{LlmConfig, LlmPolicy, OutputMode};
use drivetune::policy::{Envelope, PolicyInput, Ranges, decide, system_message};
use drivetune::scene::SceneDescription;
use drivetune::sim::Weather;

fn policy(mode: OutputMode) -> Option<LlmPolicy> {
    let mut cfg = LlmConfig::shipped().unwrap();
    cfg.mode = mode;
    // A parse failure must show, not be covered by the built-in model.
    cfg.fallback_to_builtin = false;
    // Latency is the benchmark's business; here every answer must parse.
    cfg.budget_ms = 60_000;
    let path = common::fetched_model(&cfg.model, "smollm2")?;
    Some(LlmPolicy::open(&path, cfg, Ranges::shipped().unwrap()).expect("SmolLM2 loads"))
}

/// Every answer parses (no fallback), and every decision is inside the envelope.
#[test]
fn smollm2_answers_always_parse_and_stay_in_the_envelope() {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/instructions/dev.jsonl");
    let all = read_instructions(&path).unwrap();
    // Every 23rd line (8): all three levels and scenarios, in CI time.
    let sample: Vec<_> = all.iter().step_by(23).collect();
    let env = Envelope::shipped().unwrap();
    for mode in [OutputMode::Style, OutputMode::Full] {
        let Some(p) = policy(mode) else { return };
        let mut times = vec![];
        for ins in &sample {
            let scenario = Some(ins.scenario.as_str());
            let scene = SceneDescription::from_weather(Weather::Rain);
            let sys = system_message(env.ranges(), "demo", scenario, &scene.text);
            let t = Instant::now();
            let d = decide(
                &p,
                &env,
                &env.ranges().default_matrix(),
                &PolicyInput {
                    instruction: &ins.text,
                    system_message: &sys,
                    frame: None,
                    scene_hint: Some(scene),
                    history: &[],
                    scenario,
                },
            )
            .unwrap_or_else(|e| panic!("{mode:?} '{}': {e}", ins.text));
            times.push(t.elapsed().as_secs_f64());
            eprintln!(
                "{mode:?} {:?} -> {} | {:?}",
                ins.text,
                d.style,
                *p.last_timing.lock().unwrap()
            );
            assert!(env.contains(&d.matrix), "{mode:?}: {:?}", d.matrix);
            assert!(!d.reasoning.is_empty());
        }
        times.sort_by(|a, b| a.total_cmp(b));
        let timing = *p.last_timing.lock().unwrap();
        eprintln!(
            "{mode:?}: {} decisions, median {:.2} s, max {:.2} s; last: {timing:?}",
            times.len(),
            times[times.len() / 2],
            times[times.len() - 1]
        );
    }
}
